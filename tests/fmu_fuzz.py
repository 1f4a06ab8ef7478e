"""Random FMI 2.0 and FMI 3.0 call sequences with damaged inputs and damaged states: one generator, any runner.

:func:`generate` turns a seed and an FMU's variables (read from its ``modelDescription.xml`` by
:func:`variables_of`) into a list of calls.  A call is a plain list ``[op, *args]`` of strings,
numbers (NaN and infinities included) and lists; it names variables by value reference and
communication points symbolically (``"next"``: where the FMU's last accepted step ended), so
the same list can be replayed against another build of the same FMU: the native C FMU here
(:mod:`fmu_fuzz_driver`, under AddressSanitizer and UBSan), a pythonfmu FMU by another
runner.  Nothing in a call depends on the runtime's state format: a state is damaged by
byte operations, by replacing the bytes of a value the runner knows (a parameter's value,
the step count) and, optionally, with the checksum of the native format recomputed
(``fix_checksum``, a no-op for other formats).

The ops and their arguments (``vr`` a value reference, ``T`` one of ``"Real"``,
``"Integer"``, ``"Boolean"``, ``"String"``):

- ``["instantiate"]``: free the instance (and its twin) and instantiate anew;
  ``["bad_instantiate", what]`` with what in :data:`BAD_INSTANTIATE`: must return NULL;
- ``["setup", t0, stop_defined, stop]``, ``["enter"]``, ``["exit"]``, ``["terminate"]``,
  ``["reset"]``, ``["debug_logging", on, n_categories, null_categories]``;
- ``["set", T, [[vr, value], ...], damage]`` and ``["get", T, [vr, ...], damage]`` with damage
  None, ``"null_values"`` or ``"null_vrs"``;
- ``["step", t, h]``: t a number, ``"next"`` or ``["next", offset]``; h a number, ``"same"``
  (the first accepted step size, else the sequence's base step) or ``["same", factor]``;
- ``["get_state", slot]``, ``["set_state", slot]``, ``["free_state", slot]``,
  ``["state_size", slot, null_size]``, ``["serialize", slot, short]``,
  ``["deserialize", from_slot, to_slot, damages, fix_checksum]`` (``damages`` below),
  ``["foreign_state", what]`` with what in ``"twin"`` (the twin's state given to the
  instance), ``"bogus"`` (a pointer to bytes no instance made) for set/free/serialize;
- ``["status", kind, null_value]`` with kind in :data:`STATUS_KINDS`;
- ``["unsupported", name]``: fmi2CancelStep, fmi2SetRealInputDerivatives,
  fmi2GetRealOutputDerivatives, fmi2GetDirectionalDerivative.

A damage of serialized state bytes is one of ``["flip", pos, mask]``, ``["zero_from", pos]``,
``["set_f64", pos, value]``, ``["set_i32", pos, value]``, ``["set_i64", pos, value]``
(``pos`` a fraction of the length, aligned down to the value's size), ``["truncate", pos]``,
``["append", count]``, ``["replace_f64", vr, value, which]`` (the runner replaces the
8 bytes of the variable's current value: ``"first"``, ``"last"`` or ``"all"``
occurrences), ``["replace_i64", "steps", value]`` (the accepted step count).

FMI 3.0 (an FMI 3.0 ``modelDescription.xml``: ``info["fmi_version"] == 3``): the same calls, drawn
alike, then put in FMI 3.0 terms (:func:`_Gen.fmi3`; the FMI 2.0 sequence of a seed is unchanged).
The types keep the FMI 2.0 names (``"Real"`` is Float64, ``"Integer"`` Int32, ``"Boolean"`` an
fmi3Boolean, a C bool).  What differs:

- ``["enter", tolerance_defined, tolerance, t0, stop_defined, stop]`` (fmi3EnterInitializationMode
  takes the experiment: an FMI 2.0 ``setup`` becomes an ``enter`` with its times);
- ``set``/``get`` damage also ``"nvalues_more"``, ``"nvalues_less"`` (nValues is not nValueReferences);
- ``["step", t, h, null_output]``: null_output None or the name of one fmi3DoStep output argument
  passed as NULL (:data:`STEP_OUTPUTS`);
- ``["bad_instantiate", what]`` with what in :data:`BAD_INSTANTIATE3` (those in
  :data:`INSTANTIATES3` are allowed, and must give an instance);
- ``["other_type", T, set, [vr, ...], damage]`` with T in :data:`OTHER_TYPES3` (a type the FMU has no
  variable of; damage None, ``"null_values"``, ``"null_vrs"``, ``"nvalues_more"``) in place of FMI 2.0's
  ``status`` calls (FMI 3.0 has none);
- ``["unsupported", name]`` with name in :data:`UNSUPPORTED3`;
- ``["null_args", name]`` with name in :data:`NULL_ARGS3`: a state function (or fmi3GetBinary, or a
  get with no value references) given a NULL pointer, in place of half of FMI 2.0's
  ``foreign_state`` calls.
"""

from __future__ import annotations

import math
import random
from xml.etree import ElementTree as ET

__all__ = ["variables_of", "generate", "BAD_INSTANTIATE", "STATUS_KINDS", "REAL_DAMAGE", "BAD_INSTANTIATE3",
           "INSTANTIATES3", "OTHER_TYPES3", "UNSUPPORTED3", "STEP_OUTPUTS", "NULL_ARGS3"]

NAN, INF = math.nan, math.inf
# Reals that break code which forgets a case: the epsilon values among them.
REAL_DAMAGE = [NAN, INF, -INF, 0.0, -0.0, -1.0, 5e-324, 1e-300, 1e-154, 1e-12, 1e300, 1e308, -1e308,
               1e6, 2.0 ** 53, 4.9e-324 * 3]
INT_DAMAGE = [0, 1, -1, 2 ** 31 - 1, -2 ** 31, 1000, 7]
BOOL_VALUES = [0, 1, 2, 255]
STRING_VALUES = ["forward_euler", "backward_euler", "bilinear", "zoh", "rk4", "", "x" * 63, "x" * 200,
                 "zoh\n", "%s%n%d"]
I64_DAMAGE = [2 ** 63 - 1, -2 ** 63, -1, 2 ** 53, 2 ** 31, 1000, 0]
I32_DAMAGE = [1000, -1, 0, 2 ** 31 - 1, -2 ** 31, 2, 17]
BAD_INSTANTIATE = ["wrong_guid", "null_guid", "empty_name", "null_name", "model_exchange", "null_callbacks",
                   "null_logger"]
STATUS_KINDS = ["boolean_terminated", "real_last_time", "real_other", "status", "integer", "string",
                "boolean_other"]
UNSUPPORTED = ["cancel_step", "set_input_derivatives", "get_output_derivatives", "directional_derivative"]
BAD_INSTANTIATE3 = ["wrong_token", "null_token", "empty_name", "null_name", "event_mode_used", "required_intermediate",
                    "model_exchange", "scheduled_execution", "null_logger", "early_return_allowed"]
INSTANTIATES3 = ("null_logger", "early_return_allowed")     # allowed by the standard and by the FMU's description
OTHER_TYPES3 = ["Float32", "Int8", "UInt8", "Int16", "UInt16", "UInt32", "Int64", "UInt64", "Binary", "Clock"]
UNSUPPORTED3 = ["EnterEventMode", "EnterStepMode", "EnterConfigurationMode", "ExitConfigurationMode",
                "EvaluateDiscreteStates", "UpdateDiscreteStates", "GetDirectionalDerivative", "GetAdjointDerivative",
                "GetOutputDerivatives", "GetIntervalDecimal", "GetIntervalFraction", "GetShiftDecimal",
                "GetShiftFraction", "SetIntervalDecimal", "SetIntervalFraction", "SetShiftDecimal", "SetShiftFraction",
                "GetNumberOfVariableDependencies", "GetVariableDependencies", "EnterContinuousTimeMode",
                "CompletedIntegratorStep", "SetTime", "SetContinuousStates", "GetContinuousStateDerivatives",
                "GetEventIndicators", "GetContinuousStates", "GetNominalsOfContinuousStates",
                "GetNumberOfEventIndicators", "GetNumberOfContinuousStates", "ActivateModelPartition"]
# the NULL pointer of each: the FMUState pointer (GetFMUState, FreeFMUState: NULL is allowed there, and so is
# a pointer to NULL), the state, the byte array, the size pointer, the value sizes; "no_values": nothing
# to get, with NULL arrays
NULL_ARGS3 = ["GetFMUState", "SetFMUState", "FreeFMUState", "FreeFMUState_of_null", "SerializedFMUStateSize_state",
              "SerializedFMUStateSize_size", "SerializeFMUState_state", "SerializeFMUState_bytes",
              "DeserializeFMUState_bytes", "DeserializeFMUState_state", "GetBinary_sizes", "no_values"]
STEP_OUTPUTS = ["eventHandlingNeeded", "terminateSimulation", "earlyReturn", "lastSuccessfulTime"]
# FMI 3.0's variable elements under the FMI 2.0 type names the calls use
FMI3_TYPES = {"Float64": "Real", "Int32": "Integer", "Boolean": "Boolean", "String": "String"}


def variables_of(model_description):
    """The variables of a modelDescription.xml (path or text; FMI 2.0 or 3.0): dicts with name, vr, type
    (FMI 2.0's name: Float64 is ``"Real"``, Int32 ``"Integer"``), causality, variability, start (None
    for outputs), and the DefaultExperiment step, the GUID (FMI 3.0: the instantiation token) and
    ``fmi_version`` (2 or 3)."""
    if "<" in str(model_description):
        root = ET.fromstring(model_description)
    else:
        root = ET.parse(model_description).getroot()
    fmi3 = root.get("fmiVersion", "2.0").startswith("3")
    conv = {"Real": float, "Integer": int, "Boolean": lambda s: int(s in ("true", "1")), "String": str}
    out = []
    for sv in root.find("ModelVariables"):
        if fmi3:
            if sv.tag not in FMI3_TYPES:
                raise ValueError(f"variable {sv.get('name')!r} is a {sv.tag}: the fuzz knows "
                                 f"{', '.join(FMI3_TYPES)} only")
            tag, start = FMI3_TYPES[sv.tag], sv.get("start")
            if start is None and sv.find("Start") is not None:
                start = sv.find("Start").get("value")
        else:
            tag, start = sv[0].tag, sv[0].get("start")
        if start is not None:
            start = conv[tag](start)
        out.append({"name": sv.get("name"), "vr": int(sv.get("valueReference")), "type": tag,
                    "causality": sv.get("causality", "local"), "variability": sv.get("variability"),
                    "start": start})
    de = root.find("DefaultExperiment")
    step = float(de.get("stepSize")) if de is not None and de.get("stepSize") else 1e-3
    return {"variables": out, "default_step": step,
            "guid": root.get("instantiationToken" if fmi3 else "guid"), "fmi_version": 3 if fmi3 else 2}


class _Gen:
    def __init__(self, info, seed):
        self.r = random.Random(seed)
        self.vars = info["variables"]
        self.default_step = info["default_step"]
        self.settable = [v for v in self.vars if v["causality"] in ("parameter", "input")]
        self.params = [v for v in self.vars if v["causality"] == "parameter"]
        self.inputs = [v for v in self.vars if v["causality"] == "input"]
        self.outputs = [v for v in self.vars if v["causality"] == "output"]
        self.vr_max = max(v["vr"] for v in self.vars if v["causality"] != "independent")
        self.phase = "instantiated"          # the generator's guess, to bias the calls; never checked
        self.slots = 3
        self.is_fmi3 = info.get("fmi_version") == 3
        self.new_base_step()

    def new_base_step(self):
        r = self.r
        self.base_h = r.choice([self.default_step, self.default_step, 1e-3, 2e-3, 5e-4, 1e-2, 0.05])

    # ------------------------------------------------------------- values
    def value(self, var, damaged):
        r, t = self.r, var["type"]
        if t == "Real":
            if damaged:
                return r.choice(REAL_DAMAGE)
            if var["causality"] == "input":
                return r.choice([0.0, 0.1 * math.sin(r.random() * 6.3), r.uniform(-1, 1), 0.3])
            s = var["start"] or 0.0
            if s == 0.0:
                return r.choice([0.0, 0.0, 1e-3, 0.1])
            return s * r.choice([1.0, 1.0, 0.5, 2.0, 1.1, 0.9])
        if t == "Integer":
            return r.choice(INT_DAMAGE) if damaged else (var["start"] or 0)
        if t == "Boolean":
            return r.choice(BOOL_VALUES) if damaged else r.choice([0, 1])
        return r.choice(STRING_VALUES) if damaged else r.choice(STRING_VALUES[:4])

    def pick_vr(self, typ):
        """A value reference to set or get as `typ`: mostly right, sometimes of another type or unknown."""
        r = self.r
        x = r.random()
        same = [v for v in self.vars if v["type"] == typ]
        if x < 0.04:
            return r.choice([self.vr_max + 1, self.vr_max + 1000, 2 ** 31, 2 ** 32 - 1])
        if x < 0.08 or not same:
            return r.choice(self.vars)["vr"]
        return r.choice(same)["vr"]

    # -------------------------------------------------------------- calls
    def set_call(self):
        r = self.r
        if self.phase in ("instantiated", "initialization"):
            pool = self.settable if r.random() < 0.7 else self.params
        else:
            pool = self.inputs if (self.inputs and r.random() < 0.9) else self.settable
        if r.random() < 0.07:
            pool = self.outputs or pool
        var = r.choice(pool or self.vars)
        typ = var["type"]
        pairs = []
        for _ in range(r.choice([1, 1, 1, 2, 3])):
            v = var if not pairs else r.choice([x for x in self.vars if x["type"] == typ] or [var])
            vr = v["vr"] if r.random() < 0.93 else self.pick_vr(typ)
            pairs.append([vr, self.value(v, r.random() < 0.15)])
        damage = r.choice(["null_values", "null_vrs"]) if r.random() < 0.02 else None
        return ["set", typ, pairs, damage]

    def get_call(self):
        r = self.r
        typ = r.choice(["Real", "Real", "Real", "Integer", "Boolean", "String"])
        vrs = [self.pick_vr(typ) for _ in range(r.choice([1, 2, 4, 8]))]
        damage = r.choice(["null_values", "null_vrs"]) if r.random() < 0.02 else None
        return ["get", typ, vrs, damage]

    def step_call(self):
        r = self.r
        if r.random() < 0.88:
            return ["step", "next", "same"]
        t = r.choice(["next", "next", -1.0, NAN, INF, 1e300, 0.0, ["next", 1e-9], ["next", -1e-6],
                      ["next", 1.0], ["next", 1e-15]])
        h = r.choice(["same", 0.0, -1.0, NAN, INF, -INF, 1e300, 1e6, 5e-324, 1e-12, 1.0, 10.0,
                      ["same", 2.0], ["same", 0.5], ["same", 1.0 + 1e-10], ["same", 3.0]])
        return ["step", t, h]

    def state_damage(self):
        r = self.r
        out = []
        for _ in range(r.choice([1, 1, 1, 2, 3])):
            kind = r.choice(["flip", "zero_from", "set_f64", "set_i32", "set_i64", "truncate", "append",
                             "replace_f64", "replace_f64", "replace_i64"])
            pos = r.random()
            if kind == "flip":
                out.append(["flip", pos, 1 << r.randrange(8)])
            elif kind == "zero_from":
                out.append(["zero_from", pos])
            elif kind == "set_f64":
                out.append(["set_f64", pos, r.choice(REAL_DAMAGE)])
            elif kind == "set_i32":
                out.append(["set_i32", pos, r.choice(I32_DAMAGE)])
            elif kind == "set_i64":
                out.append(["set_i64", pos, r.choice(I64_DAMAGE)])
            elif kind == "truncate":
                out.append(["truncate", pos])
            elif kind == "append":
                out.append(["append", r.choice([1, 8, 100])])
            elif kind == "replace_f64":
                var = r.choice([v for v in self.settable if v["type"] == "Real"] or self.vars)
                out.append(["replace_f64", var["vr"], r.choice(REAL_DAMAGE + [-1.0, -1.0]),
                            r.choice(["first", "last", "all"])])
            else:
                out.append(["replace_i64", "steps", r.choice(I64_DAMAGE)])
        return out

    def state_call(self):
        r = self.r
        slot = r.randrange(self.slots)
        x = r.random()
        if x < 0.3:
            return ["get_state", slot]
        if x < 0.5:
            return ["set_state", slot]
        if x < 0.58:
            return ["free_state", slot]
        if x < 0.63:
            return ["state_size", slot, r.random() < 0.2]
        if x < 0.68:
            return ["serialize", slot, r.random() < 0.3]
        if x < 0.95:
            return ["deserialize", slot, r.randrange(self.slots), self.state_damage(),
                    r.random() < 0.7]
        return ["foreign_state", r.choice(["twin", "bogus"]), r.choice(["set", "free", "serialize"])]

    def lifecycle_call(self):
        r = self.r
        ph = self.phase
        if ph == "instantiated":
            c = r.choice([["setup", 0.0, False, 0.0], ["setup", 0.0, True, 10.0], ["enter"], ["enter"]] +
                         ([["setup", r.choice([NAN, INF, -1.0, 1e300, 5.0]), r.random() < 0.5,
                            r.choice([-1.0, 0.0, 1e300, NAN])]] if r.random() < 0.2 else []))
        elif ph == "initialization":
            c = ["exit"]
        elif ph == "stepping":
            c = r.choice([["terminate"], ["reset"]]) if r.random() < 0.5 else ["step", "next", "same"]
        else:
            c = r.choice([["reset"], ["instantiate"]])
        return c

    def any_call(self):
        """A call of any kind, whatever the phase (the out-of-order ones among them)."""
        r = self.r
        x = r.random()
        if x < 0.1:
            return r.choice([["setup", 0.0, False, 0.0], ["enter"], ["exit"], ["terminate"], ["reset"]])
        if x < 0.14:
            return ["bad_instantiate", r.choice(BAD_INSTANTIATE)]
        if x < 0.16:
            return ["instantiate"]
        if x < 0.24:
            return ["status", r.choice(STATUS_KINDS), r.random() < 0.2]
        if x < 0.28:
            return ["unsupported", r.choice(UNSUPPORTED)]
        if x < 0.32:
            return ["debug_logging", r.random() < 0.5, r.choice([0, 0, 2]), r.random() < 0.3]
        if x < 0.55:
            return self.state_call()
        if x < 0.75:
            return self.set_call()
        if x < 0.9:
            return self.get_call()
        return self.step_call()

    def next_call(self):
        r = self.r
        ph = self.phase
        x = r.random()
        if x < 0.15:
            call = self.any_call()
        elif ph in ("instantiated", "initialization"):
            call = r.choice([self.set_call, self.set_call, self.get_call, self.lifecycle_call,
                             self.lifecycle_call, self.state_call])()
        elif ph == "stepping":
            y = r.random()
            call = (self.step_call() if y < 0.45 else self.set_call() if y < 0.65 else self.get_call()
                    if y < 0.8 else self.state_call() if y < 0.95 else self.lifecycle_call())
        else:
            call = r.choice([self.get_call, self.state_call, self.lifecycle_call])()
        if self.is_fmi3:
            call = self.fmi3(call)
        self.track(call)
        return call

    def fmi3(self, call):
        """An FMI 2.0 call in FMI 3.0 terms (the module docstring); extra draws only here."""
        r = self.r
        op = call[0]
        if op in ("setup", "enter"):
            t0, stop_defined, stop = call[1:] if op == "setup" else (0.0, False, 0.0)
            tolerance_defined = r.random() < 0.2
            tolerance = r.choice([1e-6, 0.0, -1.0, NAN, INF]) if tolerance_defined else 0.0
            return ["enter", tolerance_defined, tolerance, t0, stop_defined, stop]
        if op in ("set", "get") and call[3] is None and r.random() < 0.04:
            return call[:3] + [r.choice(["nvalues_more", "nvalues_less"])]
        if op == "step":
            return call + [r.choice(STEP_OUTPUTS) if r.random() < 0.03 else None]
        if op == "bad_instantiate":
            return ["bad_instantiate", r.choice(BAD_INSTANTIATE3)]
        if op == "status":
            vrs = [self.pick_vr("Real") for _ in range(r.choice([0, 1, 1, 2]))]
            damage = r.choice([None, None, None, "null_values", "null_vrs", "nvalues_more"])
            return ["other_type", r.choice(OTHER_TYPES3), r.random() < 0.5, vrs, damage]
        if op == "unsupported":
            return ["unsupported", r.choice(UNSUPPORTED3)]
        if op == "foreign_state" and r.random() < 0.5:
            return ["null_args", r.choice(NULL_ARGS3)]
        return call

    def track(self, call):
        op = call[0]
        if op in ("instantiate", "reset"):
            self.phase = "instantiated"
            self.new_base_step()
        elif op == "enter" and self.phase == "instantiated":
            self.phase = "initialization"
        elif op == "exit" and self.phase == "initialization":
            self.phase = "stepping"
        elif op == "terminate" and self.phase == "stepping":
            self.phase = "terminated"


def generate(info, seed, n_calls):
    """``n_calls`` calls for the FMU described by ``info`` (:func:`variables_of`), from ``seed``.

    The same (info, seed, n_calls) gives the same list, in any process; FMI 3.0 calls for an FMI 3.0
    description (``info["fmi_version"]``).  Every call
    is one FMI call on the instance under test (a runner's bookkeeping, comparisons with
    its twin, and serializing a state to damage it come on top).
    """
    g = _Gen(info, seed)
    return [g.next_call() for _ in range(n_calls)]
