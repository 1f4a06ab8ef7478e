"""Replay :mod:`fmu_fuzz` call sequences (FMI 2.0 or 3.0) against an FMU's shared library, with an untouched twin.

``python fmu_fuzz_driver.py LIB MODEL_DESCRIPTION SEED N_CALLS [RESOURCES]`` (or :func:`run`) loads the
binary with ctypes, instantiates the FMU twice (the instance under test and its twin), and
plays the calls of ``fmu_fuzz.generate(variables_of(MODEL_DESCRIPTION), SEED, N_CALLS)``
on the instance.  A call the instance accepts (OK or Warning) is played on the twin too;
after a call the instance refuses (Error or Discard) the two are compared: every
variable's value (where the FMI calling sequence lets one read them) and the
serialized FMU state, byte for byte.  So "the FMU is unchanged after a refusal" is
checked call by call.  The one refusal that changes the FMU is fmi2ExitInitializationMode's
(refused parameters end initialization all the same, and every step is then refused until
fmi2Reset): the twin gets that call too and must refuse it alike.  What is counted (a JSON object on stdout):

``calls``, ``statuses`` (call count by returned status), ``steps_accepted``, ``longest_run``
(steps since the last reset), ``states_restored``, ``damaged_states_refused`` and
``damaged_states_accepted`` (fmi2DeSerializeFMUstate of damaged bytes), ``refused_without_message``,
``fatal``, ``twin_mismatches``, ``twin_status_mismatches`` (the twin answered an accepted
call otherwise), ``instantiation_mismatches`` (a bad instantiation gave an instance, or an
allowed one none), ``unsupported_not_refused`` (a function the FMU does not provide, or a get or
set of a type it has no variable of, answered otherwise than with Error),
``step_output_mismatches`` (FMI 3.0: fmi3DoStep's output arguments,
:meth:`Runner3.step_outputs_wrong`), ``slowest_call_s`` and ``slowest_call``; each list keeps its
first 20 entries with the call's index and the call.

An FMI 3.0 ``MODEL_DESCRIPTION`` selects :class:`Runner3` (the FMI 3.0 functions,
:class:`Library3`), which plays :mod:`fmu_fuzz`'s FMI 3.0 calls with the same bookkeeping, twin
and checks.  FMI 3.0 has no status functions: the runner reads the FMU's time from the
independent variable, and only on both instances alike (a read may evaluate the outputs, take a
sample and log a warning once, which would set the instance apart from its twin).

Run it in a process of its own when the library is built with sanitizers (the
runtime preloaded: ``LD_PRELOAD=$(cc -print-file-name=libasan.so)``); a sanitizer
report ends that process with a non-zero status.  Any FMI 2.0 co-simulation binary
works: the calls are plain FMI 2.0, the state damage is byte operations (with the
native hgadapt checksum recomputed where the bytes are in that format).
"""

from __future__ import annotations

import ctypes as C
import json
import math
import os
import struct
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import fmu_fuzz  # noqa: E402

OK, WARNING, DISCARD, ERROR, FATAL, PENDING = range(6)
TYPES = ("Real", "Integer", "Boolean", "String")
_CT = {"Real": C.c_double, "Integer": C.c_int, "Boolean": C.c_int, "String": C.c_char_p}

LOGGER = C.CFUNCTYPE(None, C.c_void_p, C.c_char_p, C.c_int, C.c_char_p, C.c_char_p)
ALLOC = C.CFUNCTYPE(C.c_void_p, C.c_size_t, C.c_size_t)
FREE = C.CFUNCTYPE(None, C.c_void_p)


class Callbacks(C.Structure):
    _fields_ = [("logger", LOGGER), ("allocateMemory", ALLOC), ("freeMemory", FREE),
                ("stepFinished", C.c_void_p), ("componentEnvironment", C.c_void_p)]


# The native hgadapt state (hg_fmi2.c): magic "HGAD" little-endian, the checksum at bytes 32..40,
# FNV-1a 64 over every other byte.
NATIVE_MAGIC = struct.pack("<I", 0x48474144)


def native_checksum(blob):
    h = 1469598103934665603
    for part in (blob[:32], blob[40:]):
        for b in part:
            h = ((h ^ b) * 1099511628211) & 0xFFFFFFFFFFFFFFFF
    return h


def fix_checksum(blob):
    """The native format's checksum recomputed (other formats unchanged)."""
    if len(blob) >= 40 and blob[:4] == NATIVE_MAGIC:
        blob = bytearray(blob)
        blob[32:40] = struct.pack("<Q", native_checksum(bytes(blob)))
        return bytes(blob)
    return blob


class Library:
    """The FMI 2.0 functions of one binary, with argument types."""

    def __init__(self, path):
        self.lib = lib = C.CDLL(path)
        vp, sz, dbl, i, cp = C.c_void_p, C.c_size_t, C.c_double, C.c_int, C.c_char_p
        pvr = C.POINTER(C.c_uint)
        sig = {
            "fmi2Instantiate": (vp, [cp, i, cp, cp, C.POINTER(Callbacks), i, i]),
            "fmi2FreeInstance": (None, [vp]),
            "fmi2SetDebugLogging": (i, [vp, i, sz, C.POINTER(cp)]),
            "fmi2SetupExperiment": (i, [vp, i, dbl, dbl, i, dbl]),
            "fmi2EnterInitializationMode": (i, [vp]), "fmi2ExitInitializationMode": (i, [vp]),
            "fmi2Terminate": (i, [vp]), "fmi2Reset": (i, [vp]),
            "fmi2DoStep": (i, [vp, dbl, dbl, i]), "fmi2CancelStep": (i, [vp]),
            "fmi2GetFMUstate": (i, [vp, C.POINTER(vp)]), "fmi2SetFMUstate": (i, [vp, vp]),
            "fmi2FreeFMUstate": (i, [vp, C.POINTER(vp)]),
            "fmi2SerializedFMUstateSize": (i, [vp, vp, C.POINTER(sz)]),
            "fmi2SerializeFMUstate": (i, [vp, vp, C.c_char_p, sz]),
            "fmi2DeSerializeFMUstate": (i, [vp, C.c_char_p, sz, C.POINTER(vp)]),
            "fmi2GetStatus": (i, [vp, i, C.POINTER(i)]), "fmi2GetRealStatus": (i, [vp, i, C.POINTER(dbl)]),
            "fmi2GetIntegerStatus": (i, [vp, i, C.POINTER(i)]),
            "fmi2GetBooleanStatus": (i, [vp, i, C.POINTER(i)]),
            "fmi2GetStringStatus": (i, [vp, i, C.POINTER(cp)]),
            "fmi2SetRealInputDerivatives": (i, [vp, pvr, sz, C.POINTER(i), C.POINTER(dbl)]),
            "fmi2GetRealOutputDerivatives": (i, [vp, pvr, sz, C.POINTER(i), C.POINTER(dbl)]),
            "fmi2GetDirectionalDerivative": (i, [vp, pvr, sz, pvr, sz, C.POINTER(dbl), C.POINTER(dbl)]),
        }
        for t in TYPES:
            sig[f"fmi2Get{t}"] = (i, [vp, pvr, sz, C.POINTER(_CT[t])])
            sig[f"fmi2Set{t}"] = (i, [vp, pvr, sz, C.POINTER(_CT[t])])
        for name, (res, args) in sig.items():
            f = getattr(lib, name)
            f.restype, f.argtypes = res, args
            setattr(self, name[4:], f)


class Runner:
    """The instance under test and its twin, and the bookkeeping the symbolic calls need (FMI 2.0;
    :class:`Runner3` is the FMI 3.0 one)."""

    LIBRARY = Library
    CT = _CT
    INSTANTIATES = ()           # the bad_instantiate kinds that must give an instance (FMI 2.0: none)

    def __init__(self, lib_path, info, resources=None):
        self.L = self.LIBRARY(lib_path)
        # an unzipped FMU's binaries/<platform>/<id>.so: its resources/ beside (pythonfmu needs them)
        fmu_root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(lib_path))))
        if resources is None:
            resources = os.path.join(fmu_root, "resources")
        self.resources = self.resource_location(resources)
        self.info = info
        self.guid = info["guid"].encode()
        self.vars = info["variables"]
        self.by_vr = {v["vr"]: v for v in self.vars}
        self.messages = []
        self.callbacks()
        self.bogus = C.create_string_buffer(b"\x00" * 64 + b"not an FMU state" * 4)
        self.comp = [None, None]            # instance under test, twin
        self.slots = [[None] * 8, [None] * 8]
        self.slot_run = [None] * 8          # the bookkeeping (t0, k, h, values) of the state in each slot
        self.new_run()

    def resource_location(self, resources):
        return ("file://" + os.path.abspath(resources)).encode()

    def callbacks(self):
        libc = C.CDLL(None)
        libc.calloc.restype, libc.calloc.argtypes = C.c_void_p, [C.c_size_t, C.c_size_t]
        libc.free.argtypes = [C.c_void_p]
        self._keep = [LOGGER(self._log), ALLOC(lambda n, s: libc.calloc(n, s)), FREE(lambda p: libc.free(p))]
        self.cb = Callbacks(self._keep[0], self._keep[1], self._keep[2], None, None)
        self.cb_nolog = Callbacks(LOGGER(), self._keep[1], self._keep[2], None, None)

    def _log(self, env, name, status, category, message):
        self.messages.append((status, (message or b"").decode("utf-8", "replace")))

    # ---------------------------------------------------------- bookkeeping
    def new_run(self):
        self.t0, self.h, self.k = 0.0, None, 0
        self.values = {v["vr"]: v["start"] for v in self.vars if v["start"] is not None}
        self.base_h = self.info["default_step"]

    def run_state(self):
        return (self.t0, self.k, self.h, dict(self.values))

    def restore_run(self, saved):
        if saved is not None:
            self.t0, self.k, self.h, values = saved
            self.values = dict(values)

    def instantiate(self, which):
        c = self.L.Instantiate(f"fuzz{which}".encode(), 1, self.guid, self.resources, C.byref(self.cb), 0, 0)
        if not c:
            raise RuntimeError(f"fmi2Instantiate failed: {self.messages[-3:]}")
        self.comp[which] = c

    def free(self, which):
        if self.comp[which]:
            for j, s in enumerate(self.slots[which]):
                if s is not None:
                    self.slots[which][j] = None       # freed with the instance
            self.L.FreeInstance(self.comp[which])
            self.comp[which] = None

    def time_of(self, spec):
        nxt = self.t0 + self.k * (self.h or 0.0)
        if spec == "next":
            return nxt
        if isinstance(spec, list):
            return nxt + spec[1]
        return float(spec)

    def step_of(self, spec):
        h = self.h if self.h is not None else self.base_h
        if spec == "same":
            return h
        if isinstance(spec, list):
            return h * spec[1]
        return float(spec)

    # ----------------------------------------------------------------- calls
    def _array(self, typ, values):
        ct = self.CT[typ]
        if typ == "String":
            return (ct * len(values))(*[str(v).encode() for v in values])
        if typ == "Real":
            return (ct * len(values))(*[float(v) for v in values])
        return (ct * len(values))(*[int(v) for v in values])

    def serialized(self, which, slot):
        """The bytes of a state slot (None when the slot is empty or the FMU refuses)."""
        c, s = self.comp[which], self.slots[which][slot]
        if s is None:
            return None
        size = C.c_size_t(0)
        if self.L.SerializedFMUstateSize(c, s, C.byref(size)) > WARNING:
            return None
        buf = C.create_string_buffer(size.value)
        if self.L.SerializeFMUstate(c, s, buf, size.value) > WARNING:
            return None
        return buf.raw

    def damaged(self, blob, damages, fix, values=None, steps=None):
        b = bytearray(blob)
        for d in damages:
            kind = d[0]
            if not b and kind not in ("append",):
                continue
            if kind == "flip":
                b[min(int(d[1] * len(b)), len(b) - 1)] ^= d[2]
            elif kind == "zero_from":
                pos = int(d[1] * len(b))
                b[pos:] = bytes(len(b) - pos)
            elif kind in ("set_f64", "set_i32", "set_i64"):
                fmt, size = {"set_f64": ("<d", 8), "set_i32": ("<i", 4), "set_i64": ("<q", 8)}[kind]
                pos = (int(d[1] * len(b)) // size) * size
                if pos + size <= len(b):
                    b[pos:pos + size] = struct.pack(fmt, d[2])
            elif kind == "truncate":
                del b[int(d[1] * len(b)):]
            elif kind == "append":
                b += bytes(d[1])
            elif kind == "replace_f64":
                old = (values or self.values).get(d[1])
                if isinstance(old, float):
                    b = bytearray(_replace(bytes(b), struct.pack("<d", old), struct.pack("<d", d[2]), d[3]))
            elif kind == "replace_i64":
                b = bytearray(_replace(bytes(b), struct.pack("<q", self.k if steps is None else steps),
                                       struct.pack("<q", d[2]), "all"))
        return fix_checksum(bytes(b)) if fix else bytes(b)

    def transfer(self, c, way, typ, vrs, n, values, damage=None):
        """fmi2Get/Set of one type (``way`` "Get" or "Set")."""
        return getattr(self.L, f"{way}{typ}")(c, vrs, n, values)

    def bad_instantiate(self, what):
        """A bad (or, FMI 3.0, unusual) instantiation; OK when it gave an instance (freed at once)."""
        L = self.L
        guid = b"{not-this-fmus-guid}" if what == "wrong_guid" else None if what == "null_guid" else self.guid
        name = b"" if what == "empty_name" else None if what == "null_name" else b"bad"
        typ = 0 if what == "model_exchange" else 1
        cb = None if what == "null_callbacks" else C.byref(self.cb_nolog if what == "null_logger" else self.cb)
        got = L.Instantiate(name, typ, guid, self.resources, cb, 0, 0)
        if got:
            L.FreeInstance(got)
            return OK
        return ERROR

    def play(self, which, call):
        """Play one call on instance `which` (0: under test, 1: twin); return its status (None: no FMI call)."""
        L, c = self.L, self.comp[which]
        op = call[0]
        if op == "instantiate":
            return None                         # done by the caller on both
        if op == "bad_instantiate":
            return self.bad_instantiate(call[1])
        if c is None:
            return None
        if op == "setup":
            return L.SetupExperiment(c, 0, 0.0, float(call[1]), int(call[2]), float(call[3]))
        if op == "enter":
            return L.EnterInitializationMode(c)
        if op == "exit":
            return L.ExitInitializationMode(c)
        if op == "terminate":
            return L.Terminate(c)
        if op == "reset":
            return L.Reset(c)
        if op == "debug_logging":
            n = call[2]
            cats = None if call[3] else (C.c_char_p * max(n, 1))(*([b"logStatusError"] * max(n, 1)))
            return L.SetDebugLogging(c, int(call[1]), n, cats)
        if op == "set":
            typ, pairs, damage = call[1], call[2], call[3]
            vrs = (C.c_uint * len(pairs))(*[p[0] for p in pairs])
            vals = self._array(typ, [p[1] for p in pairs])
            return self.transfer(c, "Set", typ, None if damage == "null_vrs" else vrs, len(pairs),
                                 None if damage == "null_values" else vals, damage)
        if op == "get":
            typ, vrs_, damage = call[1], call[2], call[3]
            vrs = (C.c_uint * len(vrs_))(*vrs_)
            out = (self.CT[typ] * len(vrs_))()
            return self.transfer(c, "Get", typ, None if damage == "null_vrs" else vrs, len(vrs_),
                                 None if damage == "null_values" else out, damage)
        if op == "step":
            return L.DoStep(c, self.time_of(call[1]), self.step_of(call[2]), 1)
        if op in ("get_state", "set_state", "free_state", "state_size", "serialize"):
            slot = call[1]
            s = self.slots[which][slot]
            if op == "get_state":
                p = C.c_void_p(s)
                st = L.GetFMUstate(c, C.byref(p))
                if st <= WARNING:
                    self.slots[which][slot] = p.value
                return st
            if s is None:
                return None
            if op == "set_state":
                return L.SetFMUstate(c, s)
            if op == "free_state":
                p = C.c_void_p(s)
                st = L.FreeFMUstate(c, C.byref(p))
                if st <= WARNING:
                    self.slots[which][slot] = None
                return st
            if op == "state_size":
                size = C.c_size_t(0)
                return L.SerializedFMUstateSize(c, s, None if call[2] else C.byref(size))
            size = C.c_size_t(0)
            if L.SerializedFMUstateSize(c, s, C.byref(size)) > WARNING:
                return None
            n = max(0, size.value - 1) if call[2] else size.value
            buf = C.create_string_buffer(max(n, 1))
            return L.SerializeFMUstate(c, s, buf, n)
        if op == "deserialize":
            blob = self.serialized(which, call[1])
            if blob is None:
                return None
            saved = self.slot_run[call[1]]
            blob = self.damaged(blob, call[3], call[4], saved and saved[3], saved and saved[1])
            slot = call[2]
            p = C.c_void_p(self.slots[which][slot])
            st = L.DeSerializeFMUstate(c, blob, len(blob), C.byref(p))
            if st <= WARNING:
                self.slots[which][slot] = p.value
            return st
        if op == "foreign_state":
            if call[1] == "twin":
                other = self.slots[1 - which]
                s = next((x for x in other if x is not None), None)
                if s is None:
                    return None
            else:
                s = C.addressof(self.bogus)
            if call[2] == "set":
                return L.SetFMUstate(c, s)
            if call[2] == "free":
                p = C.c_void_p(s)
                return L.FreeFMUstate(c, C.byref(p))
            buf = C.create_string_buffer(64)
            return L.SerializeFMUstate(c, s, buf, 64)
        if op == "status":
            kind, null = call[1], call[2]
            if kind in ("boolean_terminated", "boolean_other"):
                v = C.c_int(0)
                return L.GetBooleanStatus(c, 4 if kind == "boolean_terminated" else 0, None if null else C.byref(v))
            if kind in ("real_last_time", "real_other"):
                v = C.c_double(0)
                return L.GetRealStatus(c, 2 if kind == "real_last_time" else 0, None if null else C.byref(v))
            if kind == "status":
                v = C.c_int(0)
                return L.GetStatus(c, 0, None if null else C.byref(v))
            if kind == "integer":
                v = C.c_int(0)
                return L.GetIntegerStatus(c, 0, None if null else C.byref(v))
            v = C.c_char_p()
            return L.GetStringStatus(c, 0, None if null else C.byref(v))
        if op == "unsupported":
            vr = (C.c_uint * 1)(self.vars[0]["vr"])
            order = (C.c_int * 1)(1)
            val = (C.c_double * 1)(0.0)
            if call[1] == "cancel_step":
                return L.CancelStep(c)
            if call[1] == "set_input_derivatives":
                return L.SetRealInputDerivatives(c, vr, 1, order, val)
            if call[1] == "get_output_derivatives":
                return L.GetRealOutputDerivatives(c, vr, 1, order, val)
            out = (C.c_double * 1)()
            return L.GetDirectionalDerivative(c, vr, 1, vr, 1, val, out)
        raise ValueError(f"unknown op {op!r}")

    def accepted(self, call):
        """The runner's bookkeeping after the instance under test accepted `call`."""
        op = call[0]
        if op == "setup":
            self.t0 = float(call[1])
        elif op == "reset":
            self.new_run()
        elif op == "step":
            if self.h is None:
                self.h = float(call[2])
            self.k += 1
        elif op == "set" and call[3] is None:
            for vr, v in call[2]:
                if vr in self.by_vr and call[1] == "Real":
                    self.values[vr] = float(v)
        elif op == "get_state":
            self.slot_run[call[1]] = self.run_state()
        elif op == "deserialize":
            self.slot_run[call[2]] = self.slot_run[call[1]]
        elif op == "set_state":
            self.restore_run(self.slot_run[call[1]])
            self.resync()

    def step_outputs_wrong(self, call, st):
        """What is wrong with the output arguments of the step just played (FMI 2.0 has none: None)."""
        return None

    def resync(self):
        """After a state was restored: the step count from the FMU's last successful time (a damaged
        state that was accepted may have another; a wrong guess only makes the next steps refused)."""
        t = C.c_double(0.0)
        if self.h and self.L.GetRealStatus(self.comp[0], 2, C.byref(t)) <= WARNING and math.isfinite(t.value):
            self.k = max(0, int(round((t.value - self.t0) / self.h)))

    # ------------------------------------------------------------ the twin
    def observe(self, which):
        """What can be read of an instance: every variable by type, and its serialized state."""
        L, c = self.L, self.comp[which]
        out = []
        for typ in TYPES:
            vs = [v["vr"] for v in self.vars if v["type"] == typ]
            if not vs:
                continue
            vrs = (C.c_uint * len(vs))(*vs)
            vals = (self.CT[typ] * len(vs))()
            st = self.transfer(c, "Get", typ, vrs, len(vs), vals)
            if typ == "Real":
                got = [struct.pack("<d", x) for x in vals]
            elif typ == "String":
                got = [bytes(x or b"") for x in vals]
            else:
                got = list(vals)
            out.append((typ, st, got if st <= WARNING else None))
        p = C.c_void_p(None)
        st = L.GetFMUstate(c, C.byref(p))
        blob = None
        if st <= WARNING:
            size = C.c_size_t(0)
            L.SerializedFMUstateSize(c, p, C.byref(size))
            buf = C.create_string_buffer(size.value)
            L.SerializeFMUstate(c, p, buf, size.value)
            blob = buf.raw
            L.FreeFMUstate(c, C.byref(p))
        out.append(("state", st, blob))
        return out


# ------------------------------------------------------------------------------------------ FMI 3.0
LOGGER3 = C.CFUNCTYPE(None, C.c_void_p, C.c_int, C.c_char_p, C.c_char_p)
_CT3 = {"Real": C.c_double, "Integer": C.c_int32, "Boolean": C.c_bool, "String": C.c_char_p}
_FMI3_NAMES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}
# the argument kinds of the functions the native FMUs refuse (fmu_fuzz.UNSUPPORTED3): "vr" one value
# reference, "n" a count of 1, "p" a pointer to zeroed scratch memory, "b" a bool, "d" a double,
# "u32" a value reference by value
_UNSUPPORTED3_ARGS = {
    "EnterEventMode": "", "EnterStepMode": "", "EnterConfigurationMode": "", "ExitConfigurationMode": "",
    "EvaluateDiscreteStates": "", "EnterContinuousTimeMode": "", "UpdateDiscreteStates": "p p p p p p",
    "GetDirectionalDerivative": "vr n vr n p n p n", "GetAdjointDerivative": "vr n vr n p n p n",
    "GetOutputDerivatives": "vr n p p n", "GetIntervalDecimal": "vr n p p", "GetIntervalFraction": "vr n p p p",
    "GetShiftDecimal": "vr n p", "GetShiftFraction": "vr n p p", "SetIntervalDecimal": "vr n p",
    "SetIntervalFraction": "vr n p p", "SetShiftDecimal": "vr n p", "SetShiftFraction": "vr n p p",
    "GetNumberOfVariableDependencies": "u32 p", "GetVariableDependencies": "u32 p p p p n",
    "CompletedIntegratorStep": "b p p", "SetTime": "d", "SetContinuousStates": "p n",
    "GetContinuousStateDerivatives": "p n", "GetEventIndicators": "p n", "GetContinuousStates": "p n",
    "GetNominalsOfContinuousStates": "p n", "GetNumberOfEventIndicators": "p", "GetNumberOfContinuousStates": "p",
    "ActivateModelPartition": "u32 d"}
_ARG_TYPES = {"vr": C.POINTER(C.c_uint32), "n": C.c_size_t, "p": C.c_void_p, "b": C.c_bool, "d": C.c_double,
              "u32": C.c_uint32}


class Library3:
    """The FMI 3.0 functions of one binary, with argument types.  Those whose arguments are FMI 2.0's
    (the state functions, fmi3Terminate ...) are also bound under the :class:`Library` names, so
    :class:`Runner`'s code plays them for both versions."""

    def __init__(self, path):
        self.lib = lib = C.CDLL(path)
        vp, sz, dbl, i, cp, b = C.c_void_p, C.c_size_t, C.c_double, C.c_int, C.c_char_p, C.c_bool
        pvr, pb = C.POINTER(C.c_uint32), C.POINTER(C.c_bool)
        inst = [cp, cp, cp, b, b]
        sig = {
            "InstantiateCoSimulation": (vp, inst + [b, b, pvr, sz, vp, LOGGER3, vp]),
            "InstantiateModelExchange": (vp, inst + [vp, LOGGER3]),
            "InstantiateScheduledExecution": (vp, inst + [vp, LOGGER3, vp, vp, vp]),
            "FreeInstance": (None, [vp]), "SetDebugLogging": (i, [vp, b, sz, C.POINTER(cp)]),
            "EnterInitializationMode": (i, [vp, b, dbl, dbl, b, dbl]), "ExitInitializationMode": (i, [vp]),
            "Terminate": (i, [vp]), "Reset": (i, [vp]),
            "DoStep": (i, [vp, dbl, dbl, b, pb, pb, pb, C.POINTER(dbl)]),
            "GetFMUState": (i, [vp, C.POINTER(vp)]), "SetFMUState": (i, [vp, vp]),
            "FreeFMUState": (i, [vp, C.POINTER(vp)]),
            "SerializedFMUStateSize": (i, [vp, vp, C.POINTER(sz)]),
            "SerializeFMUState": (i, [vp, vp, C.c_char_p, sz]),
            "DeserializeFMUState": (i, [vp, C.c_char_p, sz, C.POINTER(vp)]),
            "GetBinary": (i, [vp, pvr, sz, vp, vp, sz]), "SetBinary": (i, [vp, pvr, sz, vp, vp, sz]),
            "GetClock": (i, [vp, pvr, sz, vp]), "SetClock": (i, [vp, pvr, sz, vp]),
        }
        for t, name in _FMI3_NAMES.items():
            sig[f"Get{name}"] = (i, [vp, pvr, sz, C.POINTER(_CT3[t]), sz])
            sig[f"Set{name}"] = (i, [vp, pvr, sz, C.POINTER(_CT3[t]), sz])
        for name in fmu_fuzz.OTHER_TYPES3:
            if name not in ("Binary", "Clock"):
                sig[f"Get{name}"] = (i, [vp, pvr, sz, vp, sz])
                sig[f"Set{name}"] = (i, [vp, pvr, sz, vp, sz])
        for name, args in _UNSUPPORTED3_ARGS.items():
            sig[name] = (i, [vp] + [_ARG_TYPES[a] for a in args.split()])
        for name, (res, args) in sig.items():
            f = getattr(lib, "fmi3" + name)
            f.restype, f.argtypes = res, args
            setattr(self, name, f)
        for fmi2, fmi3 in (("GetFMUstate", "GetFMUState"), ("SetFMUstate", "SetFMUState"),
                           ("FreeFMUstate", "FreeFMUState"), ("SerializedFMUstateSize", "SerializedFMUStateSize"),
                           ("SerializeFMUstate", "SerializeFMUState"), ("DeSerializeFMUstate", "DeserializeFMUState")):
            setattr(self, fmi2, getattr(self, fmi3))


class Runner3(Runner):
    """:class:`Runner` for an FMI 3.0 binary: the calls of :mod:`fmu_fuzz`'s FMI 3.0 mode."""

    LIBRARY = Library3
    CT = _CT3
    INSTANTIATES = fmu_fuzz.INSTANTIATES3

    def resource_location(self, resources):
        return (os.path.abspath(resources) + os.sep).encode()        # FMI 3.0: a path, not a URI

    def callbacks(self):
        self.log3 = LOGGER3(lambda env, status, category, message: self._log(env, None, status, category, message))
        self.scratch = C.create_string_buffer(256)
        self.step_outputs = None

    def instantiate(self, which):
        c = self.L.InstantiateCoSimulation(f"fuzz{which}".encode(), self.guid, self.resources, False, False, False,
                                           False, None, 0, None, self.log3, None)
        if not c:
            raise RuntimeError(f"fmi3InstantiateCoSimulation failed: {self.messages[-3:]}")
        self.comp[which] = c

    def bad_instantiate(self, what):
        L = self.L
        token = b"{not-this-fmus-token}" if what == "wrong_token" else None if what == "null_token" else self.guid
        name = b"" if what == "empty_name" else None if what == "null_name" else b"bad"
        log = LOGGER3() if what == "null_logger" else self.log3
        common = (name, token, self.resources, False, False)
        if what == "model_exchange":
            got = L.InstantiateModelExchange(*common, None, log)
        elif what == "scheduled_execution":
            got = L.InstantiateScheduledExecution(*common, None, log, None, None, None)
        else:
            required = (C.c_uint32 * 1)(self.vars[-1]["vr"])
            n = 1 if what == "required_intermediate" else 0
            got = L.InstantiateCoSimulation(*common, what == "event_mode_used", what == "early_return_allowed",
                                            required if n else None, n, None, log, None)
        if got:
            L.FreeInstance(got)
            return OK
        return ERROR

    def transfer(self, c, way, typ, vrs, n, values, damage=None):
        nvalues = n + 1 if damage == "nvalues_more" else max(0, n - 1) if damage == "nvalues_less" else n
        return getattr(self.L, f"{way}{_FMI3_NAMES[typ]}")(c, vrs, n, values, nvalues)

    def fmu_time(self, c):
        """The FMU's time (the independent variable), or None where it cannot be read."""
        time_vr = [v["vr"] for v in self.vars if v["causality"] == "independent"]
        t = C.c_double()
        if not time_vr or self.L.GetFloat64(c, (C.c_uint32 * 1)(time_vr[0]), 1, C.byref(t), 1) > WARNING:
            return None
        return t.value

    def play(self, which, call):
        L, c = self.L, self.comp[which]
        op = call[0]
        if c is None or op not in ("enter", "step", "other_type", "unsupported", "null_args"):
            return super().play(which, call)
        if op == "null_args":
            return self.null_args(c, which, call[1])
        if op == "enter":
            return L.EnterInitializationMode(c, *call[1:])
        if op == "step":
            out = [C.c_bool(True), C.c_bool(True), C.c_bool(True), C.c_double(-123.0)]
            refs = [None if name == call[3] else C.byref(x) for name, x in zip(fmu_fuzz.STEP_OUTPUTS, out)]
            st = L.DoStep(c, call[1], call[2], True, *refs)
            self.step_outputs = [x.value for x in out]
            return st
        if op == "other_type":
            typ, setting, vrs_, damage = call[1:]
            vrs = None if damage == "null_vrs" else (C.c_uint32 * max(len(vrs_), 1))(*vrs_)
            vals = None if damage == "null_values" else self.scratch
            n = len(vrs_)
            nvalues = n + 1 if damage == "nvalues_more" else n
            f = getattr(L, ("Set" if setting else "Get") + typ)
            if typ == "Clock":
                return f(c, vrs, n, vals)
            if typ == "Binary":
                return f(c, vrs, n, self.scratch, vals, nvalues)
            return f(c, vrs, n, vals, nvalues)
        vr = (C.c_uint32 * 1)(self.vars[-1]["vr"])
        arg = {"vr": vr, "n": 1, "p": self.scratch, "b": True, "d": 0.5, "u32": vr[0]}
        return getattr(L, call[1])(c, *[arg[a] for a in _UNSUPPORTED3_ARGS[call[1]].split()])

    def null_args(self, c, which, what):
        """A call with one NULL pointer (fmu_fuzz.NULL_ARGS3); None when it needs a state and there is none."""
        L = self.L
        state = next((s for s in self.slots[which] if s is not None), None)
        size, p, n = C.c_size_t(0), C.c_void_p(None), len(self.bogus)
        if what == "GetFMUState":
            return L.GetFMUState(c, None)
        if what == "FreeFMUState":
            return L.FreeFMUState(c, None)
        if what == "FreeFMUState_of_null":
            return L.FreeFMUState(c, C.byref(p))
        if what == "SetFMUState":
            return L.SetFMUState(c, None)
        if what == "SerializedFMUStateSize_state":
            return L.SerializedFMUStateSize(c, None, C.byref(size))
        if what == "SerializeFMUState_state":
            return L.SerializeFMUState(c, None, self.scratch, len(self.scratch))
        if what == "DeserializeFMUState_bytes":
            return L.DeserializeFMUState(c, None, n, C.byref(p))
        if what == "DeserializeFMUState_state":
            blob = self.serialized(which, self.slots[which].index(state)) if state is not None else None
            return L.DeserializeFMUState(c, blob or self.bogus.raw, len(blob or self.bogus.raw), None)
        if what == "GetBinary_sizes":
            vr = (C.c_uint32 * 1)(self.vars[-1]["vr"])
            return L.GetBinary(c, vr, 1, None, self.scratch, 1)
        if what == "no_values":
            return L.GetFloat64(c, None, 0, None, 0)
        if state is None:
            return None
        if what == "SerializedFMUStateSize_size":
            return L.SerializedFMUStateSize(c, state, None)
        return L.SerializeFMUState(c, state, None, 1 << 20)          # SerializeFMUState_bytes

    def step_outputs_wrong(self, call, st):
        """fmi3DoStep's outputs: no event, no early return; an accepted step ends at t + h (on the FMU's
        grid) and does not ask
        to terminate; a refused one (Discard) says terminateSimulation and the time the FMU stayed at
        (read then on the instance and on its twin alike: a read may evaluate outputs)."""
        if call[3] is not None or self.step_outputs is None:      # refused (NULL outputs): nothing written
            return None
        event, terminate, early, last = self.step_outputs
        wrong = []
        if event or early:
            wrong.append(f"eventHandlingNeeded {event}, earlyReturn {early}")
        if st <= WARNING:
            if terminate:
                wrong.append("terminateSimulation after an accepted step")
            # the FMU's time on its grid t0 + k h, within what it accepts of the communication point
            # (1e-6 h, hg_fmi2.c) and of the step size (1e-9 h) from t + h
            end = call[1] + call[2]
            if not abs(last - end) <= 2e-6 * call[2] + 1e-12 * abs(end):
                wrong.append(f"lastSuccessfulTime {last!r} after a step to {end!r}")
        elif st == DISCARD:
            if not terminate:
                wrong.append("no terminateSimulation after a refused step")
            kept = list(self.messages)          # the step's own messages, checked next
            now = [self.fmu_time(c) for c in self.comp if c is not None][0]
            self.messages[:] = kept
            if now is not None and last != now:
                wrong.append(f"lastSuccessfulTime {last!r}, the FMU is at {now!r}")
        return "; ".join(wrong) or None

    def accepted(self, call):
        if call[0] == "enter":
            self.t0 = float(call[3])
        else:
            super().accepted(call)

    def resync(self):
        """As :meth:`Runner.resync`, from the independent variable; but FMI 3.0 has no side-effect-free
        status functions (a read of time may evaluate the outputs), so the time is read at the next step
        (:meth:`time_of`), on the instance and on its twin alike, after the twin restored its state too."""
        self.pending_resync = True

    def time_of(self, spec):
        if getattr(self, "pending_resync", False):
            self.pending_resync = False
            t = [self.fmu_time(c) for c in self.comp if c is not None][0]
            if self.h and t is not None and math.isfinite(t):
                self.k = max(0, int(round((t - self.t0) / self.h)))
        return super().time_of(spec)


def _replace(blob, old, new, which):
    if which == "all":
        return blob.replace(old, new)
    i = blob.find(old) if which == "first" else blob.rfind(old)
    return blob if i < 0 else blob[:i] + new + blob[i + len(old):]


def _short(call):
    text = json.dumps(call, default=repr)
    return text if len(text) < 300 else text[:300] + "..."


def run(lib_path, model_description, seed, n_calls, twin=True, resources=None):
    """Play the sequence of (seed, n_calls) on the library; the counts described in the module docstring.

    ``resources``: the FMU's resources folder (default: ``resources/`` of the unzipped FMU whose
    ``binaries/<platform>/`` holds the library).
    """
    info = fmu_fuzz.variables_of(model_description)
    calls = fmu_fuzz.generate(info, seed, n_calls)
    r = (Runner3 if info["fmi_version"] == 3 else Runner)(lib_path, info, resources)
    r.instantiate(0)
    if twin:
        r.instantiate(1)
    report = {"calls": len(calls), "statuses": {}, "refused_without_message": [], "fatal": [],
              "twin_mismatches": [], "twin_status_mismatches": [], "slowest_call_s": 0.0, "slowest_call": None,
              "steps_accepted": 0, "longest_run": 0, "states_restored": 0, "damaged_states_refused": 0,
              "damaged_states_accepted": 0, "instantiation_mismatches": [], "step_output_mismatches": [],
              "unsupported_not_refused": []}

    def note(key, i, call, extra=None):
        if len(report[key]) < 20:
            report[key].append([i, _short(call)] + ([extra] if extra is not None else []))

    for i, call in enumerate(calls):
        if call[0] == "instantiate":
            for w in (0, 1) if twin else (0,):
                r.free(w)
                r.instantiate(w)
            r.new_run()
            report["statuses"]["OK"] = report["statuses"].get("OK", 0) + 1
            continue
        if call[0] == "step":                   # the symbolic time and step, once for both instances
            call = ["step", r.time_of(call[1]), r.step_of(call[2])] + call[3:]
        del r.messages[:]
        t = time.perf_counter()
        st = r.play(0, call)
        dt = time.perf_counter() - t
        if dt > report["slowest_call_s"]:
            report["slowest_call_s"], report["slowest_call"] = dt, _short(call)
        if st is None:
            continue
        name = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")[st] if 0 <= st <= 5 else str(st)
        report["statuses"][name] = report["statuses"].get(name, 0) + 1
        if st in (FATAL, PENDING) or not 0 <= st <= 5:
            note("fatal", i, call, name)
            continue
        if (call[0] == "unsupported" or (call[0] == "other_type" and call[3])) and st != ERROR:
            note("unsupported_not_refused", i, call, name)
        if call[0] == "bad_instantiate" and (st == OK) != (call[1] in r.INSTANTIATES):
            note("instantiation_mismatches", i, call, name)
        if call[0] == "step":
            wrong = r.step_outputs_wrong(call, st)
            if wrong:
                note("step_output_mismatches", i, call, wrong)
        if st in (DISCARD, ERROR) and call[0] == "exit":
            # refused parameters: initialization still ends (every step is then refused until fmi2Reset,
            # as FMI 2.0 allows after fmi2Error); the twin must refuse them alike
            if not any(s >= DISCARD for s, _ in r.messages):
                note("refused_without_message", i, call)
            if twin:
                st2 = r.play(1, call)
                if st2 != st:
                    note("twin_status_mismatches", i, call, [st, st2])
            continue
        if call[0] == "deserialize":
            report["damaged_states_refused" if st in (DISCARD, ERROR) else "damaged_states_accepted"] += 1
        if st in (DISCARD, ERROR):
            # a refusal: a message, and nothing changed (the twin did not get the call)
            if call[0] != "bad_instantiate" or call[1] not in ("null_callbacks", "null_logger"):
                if not any(s >= DISCARD for s, _ in r.messages):
                    note("refused_without_message", i, call)
            if twin and call[0] != "bad_instantiate":
                a, b = r.observe(0), r.observe(1)
                if a != b:
                    diff = [x[0] for x, y in zip(a, b) if x != y]
                    note("twin_mismatches", i, call, diff)
            continue
        r.accepted(call)
        if call[0] == "step":
            report["steps_accepted"] += 1
            report["longest_run"] = max(report["longest_run"], r.k)
        elif call[0] == "set_state":
            report["states_restored"] += 1
        if twin and call[0] not in ("bad_instantiate",):
            st2 = r.play(1, call)
            if st2 is not None and st2 != st:
                note("twin_status_mismatches", i, call, [st, st2])
    for w in (0, 1):
        r.free(w)
    return report


def main(argv):
    lib, md, seed, n = argv[1], argv[2], int(argv[3]), int(argv[4])
    report = run(lib, md, seed, n, resources=argv[5] if len(argv) > 5 else None)
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
