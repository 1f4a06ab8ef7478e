"""The FMI plumbing shared by hgadapt's FMUs, on top of pythonfmu's ``Fmi2Slave``.

What pythonfmu leaves to the model, and this class supplies once:

- **No exception reaches the C side.**  pythonfmu turns a Python exception in any
  callback into ``fmi2Fatal`` (after which the instance may not be used).  Every
  callback here catches, logs with status ``fmi2Error`` and carries on: a refused
  ``fmi2DoStep`` returns ``fmi2Discard`` (pythonfmu's status for a step that
  returns False) and leaves the instance as it was, so the master may retry or
  terminate cleanly.  pythonfmu 0.7.0 cannot return ``fmi2Error`` from Python
  (a callback that returns is ``fmi2OK``, one that raises is ``fmi2Fatal``), so
  every other refused call logs its Error and changes nothing (a set call with one
  refused value sets none of its values); the status shim the build puts in front
  of pythonfmu's binary (``hgadapt/native/c/hg_pyshim.c``) turns that logged Error
  into ``fmi2Error`` for the host.
- **Calling-sequence and step checks.**  Steps before ``fmi2ExitInitializationMode``,
  a step size that is not finite and > 0, a step size other than the first one
  (the FMUs declare ``canHandleVariableCommunicationStepSize="false"``) and a
  communication point that does not continue the last one are refused with a
  logged message.  Time inside the FMU is ``t_start + k h`` (an integer step
  count), never accumulated.
- **Parameters are checked at ``fmi2ExitInitializationMode``**, by the subclass's
  ``_configure``; a refused value is logged naming the variable, and the
  instance refuses to step (every ``fmi2DoStep`` returns ``fmi2Discard`` with the
  reason) until ``fmi2Reset``.
- **Errors are never silent.**  pythonfmu passes log messages to the host only when
  it instantiated the FMU with ``loggingOn`` (the status shim always instantiates it
  so, and passes errors on whatever the host asked); error messages also go to the
  process's standard error (for an FMU built without the shim), unless the
  environment variable ``HGADAPT_FMU_STDERR`` is ``0`` (hgadapt's own master sets it
  in its processes: it receives every message through the logger).  Setting a fixed parameter after initialization
  is refused and logged; the value is not changed.
- **The model description tells the truth**: units (with their
  ``UnitDefinitions``) and descriptions on every variable, ``ModelStructure``
  output dependencies as the subclass declares them, ``InitialUnknowns`` for
  every calculated output, and the capability flags this class implements
  (``canGetAndSetFMUstate``, ``canSerializeFMUstate``; no variable step; no
  input interpolation).
- **FMU state** holds the parameters, inputs, the step count and the subclass's
  own state (``_save``/``_restore``), as JSON-ready data, so a state serialized in
  one process restores bit-identically in another.  It is tagged (format, version,
  kind, model identifier, GUID); a foreign, malformed or undecodable state is
  refused whole before anything is merged, and a restore that fails is rolled back.

Subclasses register variables with :meth:`HgadaptSlave.add`, and implement
``_configure()``, ``_step(t, h)``, ``_save()`` and ``_restore(data)``, and
optionally ``_first_step(h)`` and ``_before_get()``.
"""

from __future__ import annotations

import json
import math
import os
import re
import sys
from xml.etree.ElementTree import SubElement

from pythonfmu import Fmi2Slave
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability
from pythonfmu.variables import Boolean, Integer, Real, String

from .._moved import moved
from .source import read_data

__all__ = ["HgadaptSlave", "MAX_STEPS"]

# derivative_unit moved to hgadapt.physical: served with a DeprecationWarning (hgadapt._moved).
_MOVED = {"derivative_unit": "hgadapt.physical"}
__getattr__ = moved(__name__, _MOVED)

_KINDS = {"real": Real, "integer": Integer, "boolean": Boolean, "string": String}
_CAUSALITY = {"parameter": Fmi2Causality.parameter, "input": Fmi2Causality.input,
              "output": Fmi2Causality.output}
# pythonfmu 0.7.0's C++ loader releases one reference too many to the namespace of the FMU's
# script module each time it instantiates the FMU.  A script with no functions of its own (our
# adapters) then loses its namespace at the first instantiation, and the next instantiation of
# the same FMU in that process fails or crashes.  The adapter scripts hold one extra reference
# (``_namespace = globals()``) and every instance adds one here, so the count never reaches zero.
_PINNED = []

_CAPABILITIES = {"canHandleVariableCommunicationStepSize": "false", "canInterpolateInputs": "false",
                 "canBeInstantiatedOnlyOncePerProcess": "false", "canGetAndSetFMUstate": "true",
                 "canSerializeFMUstate": "true", "needsExecutionTool": "true"}


# The largest step count of a run (as HG_MAX_STEPS of the native FMUs): t_start + k h stays exact in k.
MAX_STEPS = 2 ** 53

STATE_FORMAT = "hgadapt-fmu-state"
STATE_VERSION = 1
_UNDECODABLE = "hgadapt-fmu-state-undecodable"
_PHASES = ("instantiated", "initialization", "stepping", "terminated")


def _read_guid(resources):
    """The GUID in the FMU's modelDescription.xml (beside resources/), or None (not in an FMU)."""
    try:
        path = os.path.join(os.path.dirname(os.path.abspath(resources)), "modelDescription.xml")
        with open(path, encoding="utf-8") as fh:
            head = fh.read(4096)
    except Exception:
        return None
    found = re.search(r'\sguid="([^"]*)"', head)
    return found.group(1) if found else None


class HgadaptSlave(Fmi2Slave):
    """Base of the hgadapt FMUs (see the module docstring for what it guarantees).

    A subclass (the adapter script's class) sets ``data_file``, the JSON file in the
    FMU's resources; its contents are :attr:`data` (with ``title``, ``stop_time``
    and ``default_step``, which give the description and the DefaultExperiment).
    """

    data_file = None
    fmu_kind = "fmu"
    author = "hgadapt"
    kind_title = "FMU"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.data = read_data(self.resources, self.data_file)
        self.description = f"{self.data['title']}: {self.kind_title} (hgadapt)"
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=self.data["stop_time"],
                                                    step_size=self.data["default_step"])
        module = sys.modules.get(type(self).__module__)
        if module is not None:
            _PINNED.append(vars(module))
        self.values = {}            # parameters and inputs, by name
        self._meta = {}             # name -> (kind, causality, unit, depends, init_depends)
        self._real_get, self._real_set = {}, {}
        self._int_get, self._bool_get, self._str_get = {}, {}, {}
        self._other_set = {}
        self._settable = {}         # vr -> (name, kind) of every parameter and input
        self._fixed = set()
        self._inputs = set()
        self._real_inputs = {}      # vr -> name: the fast path of fmi2SetReal
        self.phase = "instantiated"
        self.t0 = 0.0
        self.k = 0
        self.h = None
        self.refused = None
        self._inputs_dirty = False
        self.fmu_guid = _read_guid(self.resources)   # pythonfmu's self.guid is the build-time one

    # --------------------------------------------------------------- variables
    def add(self, name, kind, causality, *, start=None, unit=None, description, getter=None,
            depends=None, init_depends=None, discrete=False):
        """Register one variable.

        Parameters
        ----------
        name : str
        kind : {"real", "integer", "boolean", "string"}
        causality : {"parameter", "input", "output"}
        start : value, required for parameters and inputs
        unit : str, optional (Real only)
        description : str
        getter : callable, required for outputs
        depends : list of str or None
            Outputs only: the inputs this output depends on at a communication
            point (ModelStructure/Outputs); ``[]`` for none, None for all.
        init_depends : list of str or None
            Outputs only: the inputs and parameters its initial value depends on
            (ModelStructure/InitialUnknowns); None for all.
        discrete : bool
            Real outputs only: the value changes only at communication points
            (a sampled, held signal) rather than continuously.
        """
        cls = _KINDS[kind]
        caus = _CAUSALITY[causality]
        if causality == "output":
            var = cls(name, causality=caus, variability=Fmi2Variability.discrete
                      if (kind != "real" or discrete) else Fmi2Variability.continuous,
                      initial=Fmi2Initial.calculated,
                      description=description, getter=getter)
        else:
            self.values[name] = start
            variability = (Fmi2Variability.fixed if causality == "parameter"
                           else (Fmi2Variability.continuous if kind == "real" else Fmi2Variability.discrete))
            var = cls(name, causality=caus, variability=variability, start=start,
                      description=description, getter=lambda n=name: self.values[n],
                      setter=lambda v, n=name: self._set_value(n, v))
            if causality == "parameter":
                self._fixed.add(name)
            else:
                self._inputs.add(name)
        self.register_variable(var, nested=False)
        vr = var.value_reference
        if causality == "input" and kind == "real":
            self._real_inputs[vr] = name
        if causality != "output":
            self._settable[vr] = (name, kind)
        self._meta[name] = (kind, causality, unit, depends, init_depends)
        if kind == "real":
            self._real_get[vr] = var.getter
            if causality != "output":
                self._real_set[vr] = var.setter
        else:
            {"integer": self._int_get, "boolean": self._bool_get, "string": self._str_get}[kind][vr] = var.getter
            if causality != "output":
                self._other_set[vr] = var.setter
        return vr

    def fixed_key(self):
        """The fixed parameters' values, to tell whether a configuration is still current."""
        return tuple(v for k, v in self.values.items() if k in self._fixed)

    def _refusal(self, name, value):
        """Why setting ``name`` to ``value`` now is refused, or None."""
        if name in self._fixed and self.phase not in ("instantiated", "initialization"):
            return (f"{name} is a fixed parameter: set it before fmi2ExitInitializationMode "
                    f"(the value {value!r} was not used; {name} stays {self.values[name]!r})")
        return None

    def _set_value(self, name, value):
        msg = self._refusal(name, value)
        if msg:
            self.log_error(msg)
            return
        self.values[name] = value
        if name in self._inputs:
            self._inputs_dirty = True

    def _set_checked(self, vrs, values, kind, what, not_settable):
        """Set every value of one fmi2Set* call, or none of them: a refused call changes nothing."""
        vrs, values = list(vrs), list(values)
        todo, refused = [], []
        for vr, v in zip(vrs, values):
            entry = self._settable.get(vr)
            if entry is None or entry[1] != kind:
                refused.append(f"{what}: value reference {vr} {not_settable}")
                continue
            msg = self._refusal(entry[0], v)
            if msg:
                refused.append(msg)
            else:
                todo.append((entry[0], v))
        if refused:
            for msg in refused:
                self.log_error(msg)
            if todo:
                self.log_error(f"{what} refused: none of its {len(vrs)} values was set")
            return
        for name, v in todo:
            self.values[name] = v
            if name in self._inputs:
                self._inputs_dirty = True

    # ----------------------------------------------------------------- logging
    def log_error(self, msg):
        # pythonfmu delivers log messages only to a host that enabled logging; errors also go
        # to the process's standard error so that a refused call is never silent.
        self.log(msg, Fmi2Status.error)
        if os.environ.get("HGADAPT_FMU_STDERR", "1") != "0":
            try:
                sys.stderr.write(f"[{self.instance_name}] error: {msg}\n")
            except Exception:
                pass

    def log_warning(self, msg):
        self.log(msg, Fmi2Status.warning)

    # --------------------------------------------------------- value transfer
    def set_real(self, vrs, values):
        inputs, vals = self._real_inputs, self.values
        try:
            names = [inputs.get(vr) for vr in vrs]
            if None not in names:             # inputs only: no checks needed, the common case
                for name, v in zip(names, values):
                    vals[name] = v
                if names:
                    self._inputs_dirty = True
                return
            self._set_checked(vrs, values, "real", "fmi2SetReal", "is not a real parameter or input")
        except Exception as exc:  # never let an exception become fmi2Fatal
            self.log_error(f"fmi2SetReal failed: {type(exc).__name__}: {exc}")

    def _set_other(self, vrs, values, kind, what):
        try:
            self._set_checked(vrs, values, kind, what, "is not a settable variable of that type")
        except Exception as exc:
            self.log_error(f"{what} failed: {type(exc).__name__}: {exc}")

    def set_integer(self, vrs, values):
        self._set_other(vrs, [int(v) for v in values], "integer", "fmi2SetInteger")

    def set_boolean(self, vrs, values):
        self._set_other(vrs, [bool(v) for v in values], "boolean", "fmi2SetBoolean")

    def set_string(self, vrs, values):
        self._set_other(vrs, [str(v) for v in values], "string", "fmi2SetString")

    def _unknown_reference(self, vr, what):
        """Why ``vr`` cannot be read by ``what`` (fmi2GetReal, ...), worded as the native FMUs word it."""
        var = getattr(self, "vars", {}).get(vr)
        if var is None:
            return f"{what}: unknown value reference {vr}"
        return (f"{what}: value reference {vr} ({var.name}) is a {type(var).__name__} variable, "
                f"not a {what[len('fmi2Get'):]}")

    def _get(self, table, vrs, convert, bad, what):
        unknown = [vr for vr in vrs if vr not in table]
        if unknown:                           # refused before anything is computed: the FMU is unchanged
            self.log_error(self._unknown_reference(unknown[0], what))      # the first, as the native FMUs
            return [bad] * len(vrs)
        try:
            self._before_get()
        except Exception as exc:
            self.log_error(f"{what}: could not update the outputs: {type(exc).__name__}: {exc}")
        try:
            return [convert(table[vr]()) for vr in vrs]
        except Exception:
            pass                              # find and report the bad reference, one by one
        out = []
        for vr in vrs:
            g = table.get(vr)
            if g is None:
                self.log_error(f"{what}: unknown value reference {vr}")
                out.append(bad)
                continue
            try:
                out.append(convert(g()))
            except Exception as exc:
                self.log_error(f"{what}: value reference {vr}: {type(exc).__name__}: {exc}")
                out.append(bad)
        return out

    def get_real(self, vrs):
        return self._get(self._real_get, vrs, float, math.nan, "fmi2GetReal")

    def get_integer(self, vrs):
        return self._get(self._int_get, vrs, int, 0, "fmi2GetInteger")

    def get_boolean(self, vrs):
        return self._get(self._bool_get, vrs, bool, False, "fmi2GetBoolean")

    def get_string(self, vrs):
        return self._get(self._str_get, vrs, str, "", "fmi2GetString")

    def _before_get(self):
        """Hook: bring the outputs up to date with the inputs set so far."""

    # -------------------------------------------------------------- lifecycle
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        try:
            t0 = float(start_time)
            if not math.isfinite(t0):
                self.log_error(f"fmi2SetupExperiment refused: start time {start_time!r} is not finite "
                               f"(the start time stays {self.t0!r})")
                return
            self.t0 = t0
        except Exception as exc:
            self.log_error(f"fmi2SetupExperiment: {type(exc).__name__}: {exc}")

    def enter_initialization_mode(self):
        self.phase = "initialization"

    def exit_initialization_mode(self):
        self.phase = "stepping"
        try:
            self.refused = self._configure()
        except Exception as exc:
            self.refused = f"{type(exc).__name__}: {exc}"
        if self.refused:
            self.log_error(f"parameters refused: {self.refused}. The FMU will not step; set valid "
                           "values after fmi2Reset.")
        # The first sample uses the inputs as they stand (their start values if none was set).
        self._inputs_dirty = True

    def terminate(self):
        self.phase = "terminated"

    def do_step(self, current_time, step_size):
        h_before = self.h
        try:
            if self.refused:
                self.log_error(f"doStep refused: {self.refused}")
                return False
            if self.phase != "stepping":
                self.log_error(f"doStep refused: called in the {self.phase} state; call "
                               "fmi2ExitInitializationMode first")
                return False
            # The communication point first: it does not depend on the new step size (as hg_fmi2.c).
            first = self.h is None
            expected = self.time()
            t = float(current_time)
            tol = 1e-12 * abs(expected) if first else 1e-6 * self.h + 1e-12 * abs(expected)
            if not abs(t - expected) <= tol:
                where = (f"the start time t = {expected!r}" if first
                         else f"t = {expected!r} after {self.k} steps of {self.h!r}")
                self.log_error(f"doStep refused: communication point {current_time!r} does not continue "
                               f"the last one (expected {where})")
                return False
            h = float(step_size)
            if not (math.isfinite(h) and h > 0.0):
                self.log_error(f"doStep refused: communication step size {step_size!r} must be finite and > 0")
                return False
            backup = None
            if first:
                # a refused first step changes nothing, the model's part included (as hg_fmi2.c keeps and
                # puts back its state): the first sample it took, a warning flag, the controller remade
                backup = self._raw_state()
                msg = self._first_step(h)
                if msg:
                    self._apply_state(backup)
                    self.log_error(f"doStep refused: {msg}")
                    return False
                self.h = h
            elif abs(h - self.h) > 1e-9 * self.h:
                self.log_error(f"doStep refused: step size {h!r} differs from the first one, {self.h!r}; "
                               "this FMU needs a fixed communication step "
                               "(canHandleVariableCommunicationStepSize is false)")
                return False
            if self.k >= MAX_STEPS or not math.isfinite(self.t0 + (self.k + 1) * self.h):
                self.log_error(f"doStep refused: the run has reached its end: {self.k} steps of {self.h!r} from "
                               f"t = {self.t0!r} (at most {MAX_STEPS} steps, ending at a finite time)")
                if first:
                    self._apply_state(backup)
                return False
            ok = self._step(expected, self.h)
            if ok:
                self.k += 1
            elif first:
                self._apply_state(backup)     # a refused first step fixes no step size and takes no sample
            return bool(ok)
        except Exception as exc:
            self.h = h_before
            self.log_error(f"doStep failed at t = {current_time!r}: {type(exc).__name__}: {exc}")
            return False

    def _first_step(self, h):
        """Hook: accept (return None) or refuse (return a message) the communication step h."""
        return None

    def time(self):
        """The current communication point t_start + k h."""
        return self.t0 + self.k * (self.h or 0.0)

    # ------------------------------------------------------------------ state
    def _state_tag(self):
        return {"format": STATE_FORMAT, "version": STATE_VERSION, "kind": self.fmu_kind,
                "model": type(self).__name__, "guid": self.fmu_guid}

    def _raw_state(self):
        return {"values": dict(self.values), "phase": self.phase, "t0": self.t0, "k": self.k,
                "h": self.h, "refused": self.refused, "slave": self._save()}

    def _get_fmu_state(self):
        try:
            return dict(self._state_tag(), **self._raw_state())
        except Exception as exc:
            self.log_error(f"fmi2GetFMUstate failed: {type(exc).__name__}: {exc}")
            return {}

    def _state_problem(self, state):
        """Why ``state`` is not a state of this FMU (checked whole, before anything is merged), or None."""
        if not isinstance(state, dict):
            return f"not an FMU state of this FMU (a {type(state).__name__})"
        if state.get("format") == _UNDECODABLE:
            return f"the serialized state could not be decoded ({state.get('reason')})"
        if state.get("format") != STATE_FORMAT or state.get("version") != STATE_VERSION:
            return (f"not an hgadapt FMU state of format {STATE_FORMAT!r} version {STATE_VERSION} "
                    f"(format {state.get('format')!r}, version {state.get('version')!r})")
        mine = self._state_tag()
        for key in ("kind", "model", "guid"):
            if key == "guid" and (mine["guid"] is None or state.get("guid") is None):
                continue
            if state.get(key) != mine[key]:
                return (f"the state belongs to another FMU ({key} {state.get(key)!r}, this FMU's is "
                        f"{mine[key]!r})")
        values = state.get("values")
        if not isinstance(values, dict) or set(values) != set(self.values):
            return "the state's variables are not this FMU's"
        if state.get("phase") not in _PHASES:
            return f"the state's phase {state.get('phase')!r} is unknown"
        k, h, t0 = state.get("k"), state.get("h"), state.get("t0")
        if not (isinstance(k, int) and k >= 0 and isinstance(t0, (int, float)) and math.isfinite(t0)
                and (h is None or (isinstance(h, (int, float)) and math.isfinite(h) and h > 0))):
            return "the state's time (t0, k, h) is malformed"
        if not isinstance(state.get("slave"), dict):
            return "the state's model part is missing"
        return None

    def _apply_state(self, state):
        self.values = {k: state["values"][k] for k in self.values}      # this FMU's order
        self.phase, self.t0, self.k, self.h = state["phase"], float(state["t0"]), state["k"], state["h"]
        self.refused = state["refused"]
        self._restore(state["slave"])

    def _set_fmu_state(self, state):
        try:
            if not state:
                self.log_error("fmi2SetFMUstate: empty state (its fmi2GetFMUstate had failed)")
                return
            problem = self._state_problem(state)
            if problem:
                self.log_error(f"fmi2SetFMUstate refused: {problem}; the FMU is unchanged")
                return
            backup = self._raw_state()
            try:
                self._apply_state(state)
            except Exception as exc:
                self._apply_state(backup)
                self.log_error(f"fmi2SetFMUstate failed: {type(exc).__name__}: {exc}; the FMU is unchanged")
        except Exception as exc:
            self.log_error(f"fmi2SetFMUstate failed: {type(exc).__name__}: {exc}")

    @staticmethod
    def _fmu_state_from_bytes(state):
        # pythonfmu calls this on the class (no instance to log to) and turns an exception into
        # fmi2Fatal; undecodable bytes become a marker that fmi2SetFMUstate refuses and names.
        try:
            data = json.loads(bytes(state).decode("utf-8"))
            if isinstance(data, dict):
                return data
            reason = f"a JSON {type(data).__name__}, not an object"
        except Exception as exc:
            reason = f"{type(exc).__name__}: {exc}"
        return {"format": _UNDECODABLE, "reason": reason[:200]}

    def _save(self):
        return {}

    def _restore(self, data):
        pass

    # ------------------------------------------------------- model description
    def to_xml(self, model_options=dict()):
        root = super().to_xml(model_options)
        cs = root.find("CoSimulation")
        for key, value in _CAPABILITIES.items():
            cs.set(key, value)
        index = {}
        units = []
        for i, sv in enumerate(root.find("ModelVariables")):
            name = sv.get("name")
            index[name] = i + 1
            unit = self._meta[name][2]
            real = sv[0]
            if real.tag == "Real" and real.get("start") is not None and name in self.values:
                # pythonfmu writes 16 significant digits, which does not always read back as the same
                # double (0.23720580000000002 became 0.2372058); repr is the shortest text that does.
                real.set("start", repr(float(self.values[name])))
            if unit:
                sv[0].set("unit", unit)
                if unit not in units:
                    units.append(unit)
        if units:
            ud = root.makeelement("UnitDefinitions", {})
            for u in units:
                SubElement(ud, "Unit", {"name": u})
            root.insert(list(root).index(cs) + 1, ud)
        structure = root.find("ModelStructure")
        for child in list(structure):
            structure.remove(child)
        outputs = [n for n, m in self._meta.items() if m[1] == "output"]
        if outputs:
            out_el = SubElement(structure, "Outputs")
            init_el = SubElement(structure, "InitialUnknowns")
            for name in outputs:
                _, _, _, dep, init_dep = self._meta[name]
                attrib = {"index": str(index[name])}
                if dep is not None:
                    attrib["dependencies"] = " ".join(str(index[d]) for d in dep)
                SubElement(out_el, "Unknown", attrib)
                attrib = {"index": str(index[name])}
                if init_dep is not None:
                    attrib["dependencies"] = " ".join(str(index[d]) for d in init_dep)
                SubElement(init_el, "Unknown", attrib)
        return root
