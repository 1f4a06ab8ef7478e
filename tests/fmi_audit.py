"""The audit of an FMU's C edge (issue 18): each call a host can get wrong, through ctypes alone.

Used by tests/test_python_fmu_status.py on the native and the pythonfmu FMUs of one design
(both must answer every call the same way), and run as a script under AddressSanitizer
against the status shim::

    python tests/fmi_audit.py FMU_FOLDER OTHER_FMU_FOLDER

(``FMU_FOLDER``: an unzipped FMU; ``OTHER_FMU_FOLDER``: another FMU's, whose states are
foreign to the first).  The script prints one line per case and exits 1 on a mismatch.

A case is a function ``case(audit, run)``: ``run`` drives the normal life of the instance
(set up, initialize, step with inputs), recording every call it makes; the case puts the
calls under audit in between and checks each one with :meth:`Audit.expect`.  Afterwards the
instance is taken to the end of a standard run and its outputs are compared with a twin
that made only ``run``'s calls: a refused call must change nothing.
"""

from __future__ import annotations

import ctypes
import math
import sys
from ctypes import byref, c_char_p, c_double, c_int, c_size_t, c_uint, c_void_p
from pathlib import Path

from fmpy import read_model_description
from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                       fmi2CallbackLoggerTYPE, fmi2StepFinishedTYPE)

OK, WARNING, DISCARD, ERROR, FATAL = 0, 1, 2, 3, 4
NAMES = {OK: "OK", WARNING: "Warning", DISCARD: "Discard", ERROR: "Error", FATAL: "Fatal"}
MODEL_EXCHANGE, CO_SIMULATION = 0, 1
DO_STEP_STATUS, PENDING_STATUS, LAST_SUCCESSFUL_TIME, TERMINATED = 0, 1, 2, 3
STEPS = 12                     # the standard run's length

_libc = ctypes.CDLL(None)
_libc.calloc.restype, _libc.calloc.argtypes = c_void_p, [c_size_t, c_size_t]
_libc.free.argtypes = [c_void_p]
_CALLOC = fmi2CallbackAllocateMemoryTYPE(lambda n, size: _libc.calloc(n, size))
_FREE = fmi2CallbackFreeMemoryTYPE(lambda p: _libc.free(p))

_SIGNATURES = {
    "fmi2Instantiate": (c_void_p, [c_char_p, c_int, c_char_p, c_char_p, c_void_p, c_int, c_int]),
    "fmi2FreeInstance": (None, [c_void_p]),
    "fmi2SetDebugLogging": (c_int, [c_void_p, c_int, c_size_t, c_void_p]),
    "fmi2SetupExperiment": (c_int, [c_void_p, c_int, c_double, c_double, c_int, c_double]),
    "fmi2EnterInitializationMode": (c_int, [c_void_p]),
    "fmi2ExitInitializationMode": (c_int, [c_void_p]),
    "fmi2Terminate": (c_int, [c_void_p]),
    "fmi2Reset": (c_int, [c_void_p]),
    "fmi2GetReal": (c_int, [c_void_p, c_void_p, c_size_t, c_void_p]),
    "fmi2GetInteger": (c_int, [c_void_p, c_void_p, c_size_t, c_void_p]),
    "fmi2GetBoolean": (c_int, [c_void_p, c_void_p, c_size_t, c_void_p]),
    "fmi2GetString": (c_int, [c_void_p, c_void_p, c_size_t, c_void_p]),
    "fmi2SetReal": (c_int, [c_void_p, c_void_p, c_size_t, c_void_p]),
    "fmi2SetInteger": (c_int, [c_void_p, c_void_p, c_size_t, c_void_p]),
    "fmi2SetBoolean": (c_int, [c_void_p, c_void_p, c_size_t, c_void_p]),
    "fmi2SetString": (c_int, [c_void_p, c_void_p, c_size_t, c_void_p]),
    "fmi2GetFMUstate": (c_int, [c_void_p, c_void_p]),
    "fmi2SetFMUstate": (c_int, [c_void_p, c_void_p]),
    "fmi2FreeFMUstate": (c_int, [c_void_p, c_void_p]),
    "fmi2SerializedFMUstateSize": (c_int, [c_void_p, c_void_p, c_void_p]),
    "fmi2SerializeFMUstate": (c_int, [c_void_p, c_void_p, c_void_p, c_size_t]),
    "fmi2DeSerializeFMUstate": (c_int, [c_void_p, c_void_p, c_size_t, c_void_p]),
    "fmi2DoStep": (c_int, [c_void_p, c_double, c_double, c_int]),
    "fmi2CancelStep": (c_int, [c_void_p]),
    "fmi2GetStatus": (c_int, [c_void_p, c_int, c_void_p]),
    "fmi2GetRealStatus": (c_int, [c_void_p, c_int, c_void_p]),
    "fmi2GetIntegerStatus": (c_int, [c_void_p, c_int, c_void_p]),
    "fmi2GetBooleanStatus": (c_int, [c_void_p, c_int, c_void_p]),
    "fmi2GetStringStatus": (c_int, [c_void_p, c_int, c_void_p]),
    "fmi2SetRealInputDerivatives": (c_int, [c_void_p, c_void_p, c_size_t, c_void_p, c_void_p]),
    "fmi2GetRealOutputDerivatives": (c_int, [c_void_p, c_void_p, c_size_t, c_void_p, c_void_p]),
    "fmi2GetDirectionalDerivative": (c_int, [c_void_p, c_void_p, c_size_t, c_void_p, c_size_t, c_void_p,
                                             c_void_p]),
}


class Binary:
    """The linux64 binary of the unzipped FMU in ``folder``, loaded with ctypes."""

    def __init__(self, folder):
        self.folder = Path(folder)
        md = read_model_description(str(self.folder / "modelDescription.xml"))
        self.guid = md.guid
        self.identifier = md.coSimulation.modelIdentifier
        self.h = float(md.defaultExperiment.stepSize)
        self.variables = {v.name: v for v in md.modelVariables}
        self.inputs = [v for v in md.modelVariables if v.causality == "input" and v.type == "Real"]
        self.outputs = [v for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
        self.uri = (self.folder / "resources").resolve().as_uri()
        self.lib = ctypes.CDLL(str(self.folder / "binaries" / "linux64" / f"{self.identifier}.so"))
        for name, (res, args) in _SIGNATURES.items():
            f = getattr(self.lib, name)
            f.restype, f.argtypes = res, args
        self.messages = []
        self._logger = fmi2CallbackLoggerTYPE(self._log)
        self.callbacks = fmi2CallbackFunctions(logger=self._logger, allocateMemory=_CALLOC, freeMemory=_FREE,
                                               stepFinished=fmi2StepFinishedTYPE(), componentEnvironment=None)

    def _log(self, env, name, status, category, message):
        self.messages.append((status, (message or b"").decode("utf-8", "replace").replace("%%", "%")))

    def instantiate(self, name=b"audit", guid=None, uri=None, callbacks=True, fmu_type=CO_SIMULATION,
                    logging=False):
        """fmi2Instantiate; ``uri=False`` passes NULL, ``callbacks=False`` NULL, ``callbacks=None`` no logger."""
        uri = self.uri.encode() if uri is None else (None if uri is False else uri)
        guid = self.guid.encode() if guid is None else guid
        if callbacks is True:
            cb = byref(self.callbacks)
        elif callbacks is None:
            cb = byref(fmi2CallbackFunctions(logger=fmi2CallbackLoggerTYPE(), allocateMemory=_CALLOC,
                                             freeMemory=_FREE, stepFinished=fmi2StepFinishedTYPE(),
                                             componentEnvironment=None))
        else:
            cb = None
        return self.lib.fmi2Instantiate(name, fmu_type, guid, uri, cb, 0, int(logging))

    def __getattr__(self, name):          # fmi2X(c, ...) -> status
        if name.startswith("fmi2"):
            return getattr(self.lib, name)
        raise AttributeError(name)


def vrs(values):
    return (c_uint * len(values))(*values)


def reals(n):
    return (c_double * n)()


class Run:
    """The normal life of one instance: every call it makes is recorded, to be replayed on a twin."""

    def __init__(self, binary, c, parameters=None):
        self.b, self.c = binary, c
        self.parameters = dict(parameters or {})
        self.log = []
        self.k = 0
        self.phase = "instantiated"

    def _do(self, name, *args):
        self.log.append((name, args))
        status = getattr(self, "_" + name)(*args)
        assert status <= WARNING, f"{name}{args} in the standard run returned {NAMES.get(status, status)}"
        return status

    def _setup(self):
        return self.b.fmi2SetupExperiment(self.c, 0, 0.0, 0.0, 0, 0.0)

    def _enter(self):
        self.phase = "initialization"
        status = self.b.fmi2EnterInitializationMode(self.c)
        for name, value in self.parameters.items():
            status = max(status, self.b.fmi2SetReal(self.c, vrs([self.b.variables[name].valueReference]), 1,
                                                    (c_double * 1)(value)))
        return status

    def _exit(self):
        self.phase = "stepping"
        return self.b.fmi2ExitInitializationMode(self.c)

    def _step(self, n):
        status = OK
        for _ in range(n):
            t = self.k * self.b.h
            if self.b.inputs:
                u = [0.1 * (j + 1) * math.sin((j + 2) * t) + 0.05 for j in range(len(self.b.inputs))]
                status = max(status, self.b.fmi2SetReal(self.c, vrs([v.valueReference for v in self.b.inputs]),
                                                        len(u), (c_double * len(u))(*u)))
            status = max(status, self.b.fmi2DoStep(self.c, t, self.b.h, 1))
            self.k += 1
        return status

    def _terminate(self):
        self.phase = "terminated"
        return self.b.fmi2Terminate(self.c)

    def _reset(self):
        self.phase, self.k = "instantiated", 0
        return self.b.fmi2Reset(self.c)

    def setup(self):
        return self._do("setup")

    def enter(self):
        return self._do("enter")

    def exit(self):
        return self._do("exit")

    def step(self, n=1):
        return self._do("step", n)

    def terminate(self):
        return self._do("terminate")

    def reset(self):
        return self._do("reset")

    def start(self, steps=0):
        """Set up, initialize and take ``steps`` steps."""
        self.setup()
        self.enter()
        self.exit()
        if steps:
            self.step(steps)

    def finish(self):
        """Take the instance to the end of a standard run (STEPS steps) from wherever the case left it."""
        if self.phase == "terminated":
            self.reset()
        if self.phase == "instantiated":
            self.setup()
            self.enter()
        if self.phase == "initialization":
            self.exit()
        if self.k < STEPS:
            self.step(STEPS - self.k)

    def outputs(self):
        out = reals(len(self.b.outputs))
        status = self.b.fmi2GetReal(self.c, vrs([v.valueReference for v in self.b.outputs]), len(self.b.outputs), out)
        t = c_double()
        st2 = self.b.fmi2GetRealStatus(self.c, LAST_SUCCESSFUL_TIME, byref(t))
        return status, st2, list(out), t.value

    def replay(self, c):
        twin = Run(self.b, c, self.parameters)
        for name, args in self.log:
            twin._do(name, *args)
        return twin


class Audit:
    """The calls of one case and what they answered."""

    def __init__(self, binary, c, other=None):
        self.b, self.c, self.other = binary, c, other
        self.answers = []            # (label, status)
        self.problems = []

    def expect(self, label, status, wanted, names=None):
        """Record one call's status; a refusal must log a message (naming the function, when given)."""
        self.answers.append((label, status))
        if status != wanted:
            self.problems.append(f"{label}: {NAMES.get(status, status)}, expected {NAMES.get(wanted, wanted)}")
        if status >= DISCARD:
            new = [m for m in self.b.messages[self._mark:] if m[0] >= DISCARD]
            if not new:
                self.problems.append(f"{label}: refused with no message")
            elif names and not any(names.lower() in m[1].lower() for m in new):
                self.problems.append(f"{label}: no message names {names}: {new}")
        self._mark = len(self.b.messages)
        return status

    def mark(self):
        self._mark = len(self.b.messages)

    # ---------------------------------------------------------------- state helpers
    def get_state(self, c=None):
        st = c_void_p()
        status = self.b.fmi2GetFMUstate(c or self.c, byref(st))
        return status, st

    def serialize(self, st, binary=None, c=None):
        b, c = binary or self.b, c or self.c
        n = c_size_t()
        assert b.fmi2SerializedFMUstateSize(c, st, byref(n)) == OK
        buf = ctypes.create_string_buffer(n.value)
        assert b.fmi2SerializeFMUstate(c, st, buf, n.value) == OK
        return buf.raw


# ------------------------------------------------------------------------ cases


def case_calling_sequence(a, run):
    """Out-of-order calls before, during and after initialization (the state machine of hg_fmi2.c)."""
    b, c = a.b, a.c
    out = reals(1)
    ovr = vrs([b.outputs[0].valueReference])
    a.mark()
    a.expect("ExitInitializationMode without Enter", b.fmi2ExitInitializationMode(c), ERROR,
             "ExitInitializationMode")
    a.expect("then doStep", b.fmi2DoStep(c, 0.0, b.h, 1), DISCARD, "doStep")
    a.expect("GetReal before initialization", b.fmi2GetReal(c, ovr, 1, out), ERROR, "GetReal")
    a.expect("Terminate when instantiated", b.fmi2Terminate(c), ERROR, "Terminate")
    st = c_void_p()
    a.expect("GetFMUstate when instantiated", b.fmi2GetFMUstate(c, byref(st)), ERROR, "GetFMUstate")
    run.setup()
    run.enter()
    a.mark()
    a.expect("EnterInitializationMode twice", b.fmi2EnterInitializationMode(c), ERROR, "EnterInitializationMode")
    a.expect("SetupExperiment in initialization", b.fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0), ERROR,
             "SetupExperiment")
    a.expect("Terminate in initialization", b.fmi2Terminate(c), ERROR, "Terminate")
    a.expect("doStep in initialization", b.fmi2DoStep(c, 0.0, b.h, 1), DISCARD, "doStep")
    run.exit()
    run.step(2)
    a.mark()
    a.expect("EnterInitializationMode when stepping", b.fmi2EnterInitializationMode(c), ERROR,
             "EnterInitializationMode")
    a.expect("ExitInitializationMode when stepping", b.fmi2ExitInitializationMode(c), ERROR,
             "ExitInitializationMode")
    a.expect("SetupExperiment when stepping", b.fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0), ERROR,
             "SetupExperiment")
    run.step(2)


def case_after_terminate(a, run):
    """Terminate in any state; initializing again after Terminate; reset brings the instance back."""
    b, c = a.b, a.c
    run.start(3)
    run.terminate()
    out = reals(1)
    ovr = vrs([b.outputs[0].valueReference])
    a.mark()
    a.expect("GetReal after Terminate", b.fmi2GetReal(c, ovr, 1, out), OK)
    a.expect("Terminate twice", b.fmi2Terminate(c), ERROR, "Terminate")
    a.expect("EnterInitializationMode after Terminate", b.fmi2EnterInitializationMode(c), ERROR,
             "EnterInitializationMode")
    a.expect("ExitInitializationMode after Terminate", b.fmi2ExitInitializationMode(c), ERROR,
             "ExitInitializationMode")
    a.expect("SetupExperiment after Terminate", b.fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0), ERROR,
             "SetupExperiment")
    a.expect("doStep after Terminate", b.fmi2DoStep(c, 3 * b.h, b.h, 1), DISCARD, "doStep")
    if b.inputs:
        a.expect("SetReal after Terminate", b.fmi2SetReal(c, vrs([b.inputs[0].valueReference]), 1,
                                                          (c_double * 1)(0.5)), ERROR, "SetReal")
    st = c_void_p()
    a.expect("GetFMUstate after Terminate", b.fmi2GetFMUstate(c, byref(st)), OK)
    a.expect("FreeFMUstate", b.fmi2FreeFMUstate(c, byref(st)), OK)
    run.reset()
    run.start(2)


def case_null_pointers(a, run):
    """NULL arrays, NULL out-pointers and NULL states, each refused (or, where FMI allows it, OK)."""
    b, c = a.b, a.c
    run.start(2)
    ovr = vrs([b.outputs[0].valueReference])
    ivr = vrs([(b.inputs or b.outputs)[0].valueReference])
    buf = reals(1)
    a.mark()
    for fn in ("GetReal", "GetInteger", "GetBoolean", "GetString"):
        f = getattr(b, "fmi2" + fn)
        a.expect(f"{fn} with a NULL reference array", f(c, None, 1, buf), ERROR, fn)
        a.expect(f"{fn} with a NULL value array", f(c, ovr, 1, None), ERROR, fn)
    for fn in ("SetReal", "SetInteger", "SetBoolean", "SetString"):
        f = getattr(b, "fmi2" + fn)
        a.expect(f"{fn} with a NULL reference array", f(c, None, 1, buf), ERROR, fn)
        a.expect(f"{fn} with a NULL value array", f(c, ivr, 1, None), ERROR, fn)
    strings = (c_char_p * 1)(None)
    a.expect("SetString with a NULL string", b.fmi2SetString(c, ivr, 1, strings), ERROR, "SetString")
    a.expect("GetReal of no values, NULL arrays", b.fmi2GetReal(c, None, 0, None), OK)
    a.expect("SetReal of no values, NULL arrays", b.fmi2SetReal(c, None, 0, None), OK)
    a.expect("SetDebugLogging with NULL categories", b.fmi2SetDebugLogging(c, 0, 2, None), ERROR, "SetDebugLogging")
    a.expect("GetRealStatus into NULL", b.fmi2GetRealStatus(c, LAST_SUCCESSFUL_TIME, None), DISCARD, "GetRealStatus")
    a.expect("GetBooleanStatus into NULL", b.fmi2GetBooleanStatus(c, TERMINATED, None), DISCARD, "GetBooleanStatus")
    a.expect("GetFMUstate into NULL", b.fmi2GetFMUstate(c, None), ERROR, "GetFMUstate")
    a.expect("SetFMUstate of NULL", b.fmi2SetFMUstate(c, None), ERROR, "SetFMUstate")
    a.expect("FreeFMUstate(c, NULL)", b.fmi2FreeFMUstate(c, None), OK)
    null = c_void_p()
    a.expect("FreeFMUstate of a NULL state", b.fmi2FreeFMUstate(c, byref(null)), OK)
    status, st = a.get_state()
    a.expect("GetFMUstate", status, OK)
    n = c_size_t()
    a.expect("SerializedFMUstateSize into NULL", b.fmi2SerializedFMUstateSize(c, st, None), ERROR,
             "SerializedFMUstateSize")
    a.expect("SerializedFMUstateSize of NULL", b.fmi2SerializedFMUstateSize(c, None, byref(n)), ERROR,
             "SerializedFMUstateSize")
    a.expect("SerializeFMUstate of NULL", b.fmi2SerializeFMUstate(c, None, ctypes.create_string_buffer(64), 64),
             ERROR, "SerializeFMUstate")
    a.expect("SerializeFMUstate into NULL", b.fmi2SerializeFMUstate(c, st, None, 1 << 20), ERROR,
             "SerializeFMUstate")
    a.expect("DeSerializeFMUstate of NULL", b.fmi2DeSerializeFMUstate(c, None, 64, byref(c_void_p())), ERROR,
             "DeSerializeFMUstate")
    raw = a.serialize(st)
    a.expect("DeSerializeFMUstate into NULL", b.fmi2DeSerializeFMUstate(c, raw, len(raw), None), ERROR,
             "DeSerializeFMUstate")
    a.expect("FreeFMUstate", b.fmi2FreeFMUstate(c, byref(st)), OK)
    run.step(2)


def case_buffer_sizes(a, run):
    """Serializing into a buffer too small is refused, not a truncated copy; sizes that do not fit are refused."""
    b, c = a.b, a.c
    run.start(3)
    status, st = a.get_state()
    n = c_size_t()
    a.mark()
    a.expect("SerializedFMUstateSize", b.fmi2SerializedFMUstateSize(c, st, byref(n)), OK)
    size = n.value
    buf = ctypes.create_string_buffer(b"\xa5" * (size + 8), size + 8)
    a.expect("SerializeFMUstate into one byte too few", b.fmi2SerializeFMUstate(c, st, buf, size - 1), ERROR,
             "SerializeFMUstate")
    a.expect("SerializeFMUstate into 0 bytes", b.fmi2SerializeFMUstate(c, st, buf, 0), ERROR, "SerializeFMUstate")
    a.expect("SerializeFMUstate into the right size", b.fmi2SerializeFMUstate(c, st, buf, size), OK)
    if buf.raw[size:] != b"\xa5" * 8:
        a.problems.append("SerializeFMUstate wrote past the size it was given")
    raw = buf.raw[:size]
    out = c_void_p()
    a.expect("DeSerializeFMUstate of one byte too few", b.fmi2DeSerializeFMUstate(c, raw, size - 1, byref(out)),
             ERROR, "DeSerializeFMUstate")
    longer = raw + b"\0"
    a.expect("DeSerializeFMUstate of one byte too many", b.fmi2DeSerializeFMUstate(c, longer, size + 1, byref(out)),
             ERROR, "DeSerializeFMUstate")
    a.expect("DeSerializeFMUstate of 0 bytes", b.fmi2DeSerializeFMUstate(c, raw, 0, byref(out)), ERROR,
             "DeSerializeFMUstate")
    a.expect("DeSerializeFMUstate of its own bytes", b.fmi2DeSerializeFMUstate(c, raw, size, byref(out)), OK)
    run.step(2)
    a.expect("SetFMUstate of them", b.fmi2SetFMUstate(c, out), OK)       # back to step 3
    run.k = 3
    if a.serialize(out) != raw:
        a.problems.append("a state read back from its bytes serializes to other bytes")
    a.expect("FreeFMUstate", b.fmi2FreeFMUstate(c, byref(out)), OK)
    a.expect("FreeFMUstate", b.fmi2FreeFMUstate(c, byref(st)), OK)


def case_foreign_bytes(a, run):
    """DeSerialize of bytes that are not a state of this FMU: garbage, zeros, a damaged header, another FMU's."""
    b, c = a.b, a.c
    run.start(2)
    _, st = a.get_state()
    raw = a.serialize(st)
    b.fmi2FreeFMUstate(c, byref(st))
    out = c_void_p()
    a.mark()
    garbage = bytes((37 * i + 11) % 256 for i in range(len(raw)))
    a.expect("DeSerializeFMUstate of garbage", b.fmi2DeSerializeFMUstate(c, garbage, len(garbage), byref(out)), ERROR,
             "DeSerializeFMUstate")
    zeros = bytes(len(raw))
    a.expect("DeSerializeFMUstate of zeros", b.fmi2DeSerializeFMUstate(c, zeros, len(zeros), byref(out)), ERROR,
             "DeSerializeFMUstate")
    for at in (0, 4, 8):
        bad = bytearray(raw)
        bad[at] ^= 0x40
        a.expect(f"DeSerializeFMUstate with byte {at} damaged",
                 b.fmi2DeSerializeFMUstate(c, bytes(bad), len(bad), byref(out)), ERROR, "DeSerializeFMUstate")
    if a.other is not None:
        oc = a.other.instantiate(b"donor")
        donor = Run(a.other, oc)
        donor.start(1)
        ost = c_void_p()
        assert a.other.fmi2GetFMUstate(oc, byref(ost)) == OK
        foreign = a.serialize(ost, a.other, oc)
        a.other.fmi2FreeFMUstate(oc, byref(ost))
        a.other.fmi2FreeInstance(oc)
        a.mark()
        a.expect("DeSerializeFMUstate of another FMU's state",
                 b.fmi2DeSerializeFMUstate(c, foreign, len(foreign), byref(out)), ERROR, "DeSerializeFMUstate")
    if out.value:
        a.problems.append("a refused DeSerializeFMUstate still gave a state")
    run.step(2)


def case_status_inquiries(a, run):
    """The status inquiries, derivatives and asynchronous calls this FMU does not offer; the last successful time."""
    b, c = a.b, a.c
    run.start(3)
    a.mark()
    s = c_int(-1)
    a.expect("GetBooleanStatus(Terminated)", b.fmi2GetBooleanStatus(c, TERMINATED, byref(s)), OK)
    if s.value != 0:
        a.problems.append(f"GetBooleanStatus(Terminated) gave {s.value} after steps that were all done")
    t = c_double(-1.0)
    a.expect("GetRealStatus(LastSuccessfulTime)", b.fmi2GetRealStatus(c, LAST_SUCCESSFUL_TIME, byref(t)), OK)
    if t.value != 3 * b.h:
        a.problems.append(f"LastSuccessfulTime after 3 steps is {t.value!r}, not {3 * b.h!r}")
    a.expect("doStep at a wrong time", b.fmi2DoStep(c, 7 * b.h, b.h, 1), DISCARD, "doStep")
    a.expect("GetRealStatus(LastSuccessfulTime) after it", b.fmi2GetRealStatus(c, LAST_SUCCESSFUL_TIME, byref(t)), OK)
    if t.value != 3 * b.h:
        a.problems.append(f"LastSuccessfulTime after a refused step is {t.value!r}, not {3 * b.h!r}")
    a.expect("GetRealStatus(DoStepStatus)", b.fmi2GetRealStatus(c, DO_STEP_STATUS, byref(t)), DISCARD,
             "GetRealStatus")
    a.expect("GetStatus", b.fmi2GetStatus(c, DO_STEP_STATUS, byref(s)), DISCARD, "GetStatus")
    a.expect("GetIntegerStatus", b.fmi2GetIntegerStatus(c, DO_STEP_STATUS, byref(s)), DISCARD, "GetIntegerStatus")
    p = c_char_p()
    a.expect("GetStringStatus", b.fmi2GetStringStatus(c, PENDING_STATUS, byref(p)), DISCARD, "GetStringStatus")
    a.expect("GetBooleanStatus(DoStepStatus)", b.fmi2GetBooleanStatus(c, DO_STEP_STATUS, byref(s)), DISCARD,
             "GetBooleanStatus")
    a.expect("CancelStep", b.fmi2CancelStep(c), ERROR, "CancelStep")
    vr, order, value = vrs([0]), (c_int * 1)(1), reals(1)
    a.expect("SetRealInputDerivatives", b.fmi2SetRealInputDerivatives(c, vr, 1, order, value), ERROR,
             "SetRealInputDerivatives")
    a.expect("GetRealOutputDerivatives", b.fmi2GetRealOutputDerivatives(c, vr, 1, order, value), ERROR,
             "GetRealOutputDerivatives")
    a.expect("GetDirectionalDerivative", b.fmi2GetDirectionalDerivative(c, vr, 1, vr, 1, value, reals(1)), ERROR,
             "GetDirectionalDerivative")
    run.step(2)


def case_setup_arguments(a, run):
    """fmi2SetupExperiment's arguments: a start time that is not finite, a stop time before the start."""
    b, c = a.b, a.c
    a.mark()
    a.expect("SetupExperiment with start time nan", b.fmi2SetupExperiment(c, 0, 0.0, math.nan, 0, 0.0), ERROR,
             "SetupExperiment")
    a.expect("SetupExperiment with start time inf", b.fmi2SetupExperiment(c, 0, 0.0, math.inf, 0, 0.0), ERROR,
             "SetupExperiment")
    a.expect("SetupExperiment with stop before start", b.fmi2SetupExperiment(c, 0, 0.0, 1.0, 1, 0.5), ERROR,
             "SetupExperiment")
    run.start(2)


def case_refused_parameters(a, run):
    """Parameters refused at ExitInitializationMode: every step refused until Reset, Terminate allowed."""
    b, c = a.b, a.c
    bad = {"epsilon": -1.0} if "epsilon" in b.variables else {"internal_step": -1.0} \
        if "internal_step" in b.variables else None
    if bad is None:
        return
    name, value = next(iter(bad.items()))
    b.fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0)
    b.fmi2EnterInitializationMode(c)
    a.mark()
    a.expect(f"SetReal {name} = {value}", b.fmi2SetReal(c, vrs([b.variables[name].valueReference]), 1,
                                                        (c_double * 1)(value)), OK)
    a.expect("ExitInitializationMode", b.fmi2ExitInitializationMode(c), ERROR)
    a.expect("doStep", b.fmi2DoStep(c, 0.0, b.h, 1), DISCARD, "doStep")
    a.expect("Terminate", b.fmi2Terminate(c), OK)
    a.expect("doStep after Terminate", b.fmi2DoStep(c, 0.0, b.h, 1), DISCARD, "doStep")
    run.reset()
    run.start(2)


def case_strings(a, run):
    """A String value longer than the FMUs hold is refused whole (the parameter keeps its value)."""
    b, c = a.b, a.c
    string = next((v for v in b.variables.values() if v.type == "String" and v.causality == "parameter"), None)
    if string is None:
        return
    run.setup()
    run.enter()
    a.mark()
    long = (c_char_p * 1)(b"x" * 64)
    a.expect("SetString of 64 characters", b.fmi2SetString(c, vrs([string.valueReference]), 1, long), ERROR,
             "SetString")
    got = (c_char_p * 1)()
    a.expect("GetString of it", b.fmi2GetString(c, vrs([string.valueReference]), 1, got), OK)
    if got[0] != (string.start or "").encode():
        a.problems.append(f"{string.name} became {got[0]!r} after a refused SetString")
    run.exit()
    run.step(2)


CASES = [case_calling_sequence, case_after_terminate, case_null_pointers, case_buffer_sizes, case_foreign_bytes,
         case_status_inquiries, case_setup_arguments, case_refused_parameters, case_strings]


def run_case(case, binary, other=None):
    """Run one case on a fresh instance and its twin; returns (answers, problems)."""
    binary.messages.clear()
    c = binary.instantiate(b"audited")
    assert c, f"fmi2Instantiate failed: {binary.messages}"
    a = Audit(binary, c, other)
    a.mark()
    run = Run(binary, c)
    case(a, run)
    tc = binary.instantiate(b"twin")
    twin = run.replay(tc)              # the normal calls only
    run.finish()
    twin.finish()
    mine, theirs = run.outputs(), twin.outputs()
    if mine != theirs:
        a.problems.append(f"after the refusals the outputs differ from an untouched twin: {mine} vs {theirs}")
    binary.fmi2FreeInstance(c)
    binary.fmi2FreeInstance(tc)
    return a.answers, a.problems


def case_instantiate(binary):
    """fmi2Instantiate's refusals: NULL callbacks or logger, empty name, Model Exchange, a wrong or NULL GUID."""
    answers = []
    for label, kwargs in [("NULL callbacks", {"callbacks": False}), ("no logger", {"callbacks": None}),
                          ("empty name", {"name": b""}), ("NULL name", {"name": None}),
                          ("Model Exchange", {"fmu_type": MODEL_EXCHANGE}), ("wrong GUID", {"guid": b"{wrong}"}),
                          ("NULL GUID", {"guid": None, "_null_guid": True})]:
        kwargs = dict(kwargs)
        if kwargs.pop("_null_guid", False):
            c = binary.lib.fmi2Instantiate(b"x", CO_SIMULATION, None, binary.uri.encode(), byref(binary.callbacks), 0, 0)
        else:
            c = binary.instantiate(**kwargs)
        answers.append((label, bool(c)))
        if c:
            binary.fmi2FreeInstance(c)
    return answers


def main(argv):
    folder, other = argv[1], argv[2]
    b, o = Binary(folder), Binary(other)
    failed = 0
    for case in CASES:
        answers, problems = run_case(case, b, o)
        print(f"{case.__name__}: {len(answers)} calls, {len(problems)} problems", flush=True)
        for p in problems:
            print("  " + p, flush=True)
        failed |= bool(problems)
    inst = case_instantiate(b)
    print(f"case_instantiate: {inst}", flush=True)
    failed |= any(ok for _, ok in inst)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
