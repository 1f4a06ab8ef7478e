"""One co-simulation FMU instance on fmpy's ``FMU2Slave`` or ``FMU3Slave``: names resolved once, log messages kept.

The explicit-loop level of fmpy's API, with what a master needs around it:
value references and types resolved once by name, parameters and start values
set in the right FMI state, and every log message the FMU sends (status, text)
kept in :attr:`FMUInstance.messages` instead of printed.  Needs fmpy
(``pip install 'hgadapt[cosim]'``).

Two levels of value access:

- by name, for setup and tests: :meth:`FMUInstance.set`, :meth:`FMUInstance.get`
  (one FMI call per variable type, conversions on every call);
- prepared, for a master's inner loop: :meth:`FMUInstance.prepare_get` and
  :meth:`FMUInstance.prepare_set` resolve the names, build the value-reference
  array and the value buffer once, and return a :class:`PreparedCall` whose call
  is one fmi2Get*/fmi2Set* through ctypes that allocates nothing and returns the
  fmi2Status as an int (it never raises); :meth:`FMUInstance.prepare_do_step`
  does the same for fmi2DoStep.

The prepared calls go through the FMU's shared library (fmpy's public ``dll`` and
``component``) with ctypes function objects of their own, so nothing here uses
fmpy's private attributes.

FMI 3.0 FMUs (``fmiVersion="3.0"``) run on ``FMU3Slave`` with the same interface, so a
master drives either version alike: their variable types are presented under the FMI
2.0 names (``Float64`` as ``Real``, ``Int32`` as ``Integer``; :attr:`FMUInstance.fmi_types`
keeps FMI 3.0's), ``initialize`` is ``fmi3EnterInitializationMode`` with the start time,
a prepared call is the fmi3Get*/fmi3Set* of the type (with ``nValues``) and a step is
``fmi3DoStep`` (its status returned as for FMI 2.0: fmi3Discard with terminateSimulation
is what fmi2Discard with fmi2Terminated is).  FMI 3.0 Booleans are one byte: a prepared
Boolean get of an FMI 3.0 FMU reads into a buffer of its own and copies into the
caller's int buffer.
"""

from __future__ import annotations

import ctypes
import functools
import itertools
import os
import weakref
from ctypes import byref

__all__ = ["FMUInstance", "PreparedCall", "STATUS_NAMES", "claim_logger", "message_count",
           "message_counter_address"]

STATUS_NAMES = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")

# fmpy's logger proxy (which formats the variadic message) keeps one Python callback per
# process, not one per FMU: the last one registered receives every FMU's messages.  So one
# callback serves all instances and hands each message to the instance it names.  Anyone else
# who registers one (``fmpy.simulate_fmu(logger=...)`` does, and then drops its callback when it
# returns) leaves the proxy pointing at freed memory, and the next message of any FMU in the
# process crashes it.  So :func:`claim_logger` points the proxy back at ours: at every
# instantiation, at the start of every run, and after every fmpy call that registers its own.
_REGISTRY = weakref.WeakValueDictionary()
_COUNTER = itertools.count()
_CALLBACKS = None
# Messages received by every instance of the process, for a cheap "anything new?"; a C counter,
# so that the master's C loop reads it too (message_counter_address).
_RECEIVED = ctypes.c_longlong(0)


def message_count():
    """How many log messages all FMUInstances of this process have received so far."""
    return _RECEIVED.value


def message_counter_address():
    """The address of the C ``long long`` that :func:`message_count` reads (for the master's C loop)."""
    return ctypes.addressof(_RECEIVED)


def _on_log(env, name, status, category, message):
    inst = _REGISTRY.get(name.decode("utf-8", "replace") if name else "")
    text = message.decode("utf-8", "replace") if message else ""
    if inst is not None:
        inst.messages.append((int(status), text))
        _RECEIVED.value += 1


def _callbacks():
    global _CALLBACKS
    if _CALLBACKS is None:
        from fmpy.fmi1 import calloc, free
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
        from fmpy.logging import addLoggerProxy

        cb = fmi2CallbackFunctions()
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        # kept for the life of the process: the C side points here
        _CALLBACKS = (cb, fmi2CallbackLoggerTYPE(_on_log), addLoggerProxy)
        claim_logger()
    return _CALLBACKS[0]


def claim_logger():
    """Point fmpy's process-wide logger proxy at hgadapt's callback (again).

    Cheap (one C call) and idempotent.  Call it after anything that may have registered
    another callback with ``fmpy.logging.addLoggerProxy``, such as ``fmpy.simulate_fmu``
    with a ``logger``: hgadapt's instances then keep receiving their messages, and no FMU
    of the process calls a callback that Python has freed.
    """
    if _CALLBACKS is None:
        _callbacks()
        return
    cb, logger, add_proxy = _CALLBACKS
    cb.logger = logger          # the proxy reads the callback it forwards to from here ...
    add_proxy(byref(cb))        # ... and puts itself in its place: the FMUs call the proxy


def _fmi3_logger(inst):
    """The logMessage callback of one FMI 3.0 instance (FMI 3.0 passes no instance name: one per instance)."""
    ref = weakref.ref(inst)

    def on_log(env, status, category, message):
        target = ref()
        if target is not None:
            target.messages.append((int(status), message.decode("utf-8", "replace") if message else ""))
            _RECEIVED.value += 1
    return on_log


_CTYPES = {"Real": ctypes.c_double, "Integer": ctypes.c_int, "Enumeration": ctypes.c_int,
           "Boolean": ctypes.c_int}          # fmi2Boolean is an int
_FUNCTION = {"Real": "Real", "Integer": "Integer", "Enumeration": "Integer", "Boolean": "Boolean"}
# FMI 3.0 type -> the FMI 2.0 name it is presented under, and the fmi3 function suffix of each
_AS_FMI2 = {"Float64": "Real", "Int32": "Integer", "Boolean": "Boolean", "String": "String", "Enumeration": "Enumeration"}
_FMI3_FUNCTION = {"Real": "Float64", "Integer": "Int32", "Enumeration": "Int64", "Boolean": "Boolean"}


class PreparedCall:
    """One fmi2Get*/fmi2Set* call on fixed value references and a fixed value buffer.

    Made by :meth:`FMUInstance.prepare_get` / :meth:`FMUInstance.prepare_set`.  Calling it
    makes exactly one FMI call through ctypes (no conversion, nothing allocated) and
    returns the fmi2Status as an int (0 OK .. 4 Fatal); it never raises.  A get writes
    into :attr:`values`; a set sends what :attr:`values` holds.

    Attributes
    ----------
    names : tuple of str
    type : str
        The FMI type of every variable ("Real", "Integer", "Boolean"; Enumeration as Integer).
    function : str
        The FMI function called, e.g. "fmi2GetReal".
    vr : ctypes array of c_uint
        The value references, in the order of ``names``.
    values : ctypes array
        The buffer (c_double for Real, c_int otherwise), one element per name.
    call : callable
        The bare call (no argument, returns the status): what a master's inner loop calls.
    """

    __slots__ = ("names", "type", "function", "vr", "values", "call", "_keep")

    def __init__(self, names, typ, function, vr, values, call, keep):
        self.names, self.type, self.function, self.vr, self.values, self.call = names, typ, function, vr, values, call
        self._keep = keep

    def __call__(self):
        return self.call()

    def __len__(self):
        return len(self.names)

    def __repr__(self):
        return f"PreparedCall({self.function}, {list(self.names)})"


class FMUInstance:
    """A co-simulation FMU, extracted and instantiated.

    Parameters
    ----------
    path : str
        The ``.fmu`` file.
    instance_name : str, optional
    logging : bool
        ``loggingOn`` at instantiation (pythonfmu delivers messages only when it is on).
        Instance names are made unique in the process (messages are routed by name).
    unzip_dir : str, optional
        An already extracted copy (reuse it across instances to extract once).

    Attributes
    ----------
    fmu : fmpy.fmi2.FMU2Slave or fmpy.fmi3.FMU3Slave
    fmi_version : int
        2 or 3.
    fmi_types : dict
        name -> the variable's type as its FMI version names it (``variables[name].type`` is
        the FMI 2.0 name for both versions).
    md : fmpy.model_description.ModelDescription
    vr : dict
        name -> value reference.
    messages : list of (int, str)
        Log messages received, status first.
    freed, broken : bool
        Freed; unusable (it returned fmi2Fatal, so no FMI call is allowed any more).

    Methods
    -------
    initialize, set, get
        Set-up and access by name.
    prepare_get, prepare_set, prepare_do_step, do_step
        Prepared calls for a master's inner loop: one FMI call each, the status returned.
    reset, free, abandon
        fmi2Reset (log emptied); terminate and free (``terminate=False`` after fmi2Error);
        give up without a call (after fmi2Fatal).
    """

    def __init__(self, path, instance_name=None, logging=True, unzip_dir=None):
        from fmpy import extract, read_model_description

        self.path = str(path)
        self.md = read_model_description(self.path)
        self.fmi_version = 3 if str(self.md.fmiVersion).startswith("3") else 2
        self.unzip_dir = unzip_dir or extract(self.path)
        base = instance_name or self.md.coSimulation.modelIdentifier
        self.name = base if base not in _REGISTRY else f"{base}#{next(_COUNTER)}"
        self.variables = {v.name: v for v in self.md.modelVariables}
        self.fmi_types = {n: v.type for n, v in self.variables.items()}
        if self.fmi_version == 3:
            for v in self.variables.values():       # this instance's own description: presented as FMI 2.0 names
                v.type = _AS_FMI2.get(v.type, v.type)
        self.vr = {n: v.valueReference for n, v in self.variables.items()}
        self.messages = []
        _REGISTRY[self.name] = self
        if logging:
            # Every message reaches us through the logger: hgadapt's FMUs need not copy errors to stderr.
            os.environ["HGADAPT_FMU_STDERR"] = "0"
        kwargs = dict(guid=self.md.guid, unzipDirectory=self.unzip_dir,
                      modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=self.name)
        try:
            if self.fmi_version == 3:
                from fmpy.fmi3 import FMU3Slave
                self.fmu = FMU3Slave(**kwargs)
                self.fmu.instantiate(loggingOn=logging, logMessage=_fmi3_logger(self))
            else:
                from fmpy.fmi2 import FMU2Slave
                self.fmu = FMU2Slave(**kwargs)
                cb = _callbacks()
                claim_logger()
                self.fmu.instantiate(callbacks=cb, loggingOn=logging)
        except Exception as exc:
            said = "; ".join(m for _, m in self.messages) or "no message"
            what = "fmi3InstantiateCoSimulation" if self.fmi_version == 3 else "fmi2Instantiate"
            raise RuntimeError(f"{self.path}: {what} failed ({said})") from exc
        self.freed = False
        self.broken = False     # returned fmi2Fatal (or failed to reset): never call it again
        self._do_step = None

    # ---------------------------------------------------------------- values
    def _variable(self, name):
        var = self.variables.get(name)
        if var is None:
            raise KeyError(f"{self.name} has no variable {name!r}; it has {', '.join(sorted(self.vr))}")
        return var

    def set(self, values):
        """Set variables by name (dict), dispatching on their FMI type."""
        by_type = {}
        for name, value in values.items():
            var = self._variable(name)
            by_type.setdefault(var.type, ([], []))
            by_type[var.type][0].append(var.valueReference)
            by_type[var.type][1].append(value)
        if self.fmi_version == 3:
            self._set3(by_type)
            return
        for typ, (vrs, vals) in by_type.items():
            if typ == "Real":
                self.fmu.setReal(vrs, [float(v) for v in vals])
            elif typ in ("Integer", "Enumeration"):
                self.fmu.setInteger(vrs, [int(v) for v in vals])
            elif typ == "Boolean":
                self.fmu.setBoolean(vrs, [bool(v) for v in vals])
            elif typ == "String":
                self.fmu.setString(vrs, [str(v) for v in vals])

    def _set3(self, by_type):
        for typ, (vrs, vals) in by_type.items():
            if typ == "Real":
                self.fmu.setFloat64(vrs, [float(v) for v in vals])
            elif typ == "Integer":
                self.fmu.setInt32(vrs, [int(v) for v in vals])
            elif typ == "Enumeration":
                self.fmu.setInt64(vrs, [int(v) for v in vals])
            elif typ == "Boolean":
                self.fmu.setBoolean(vrs, [bool(v) for v in vals])
            elif typ == "String":
                self.fmu.setString(vrs, [str(v) for v in vals])

    # ------------------------------------------------------- prepared calls
    def _c_function(self, name):
        """A ctypes function object of our own for ``name`` (restype int, no argtypes: the
        prepared calls pass ctypes objects only, which is the fastest way through ctypes)."""
        fn = self.fmu.dll[name]          # a new function object; fmpy's own are left as they are
        fn.restype = ctypes.c_int
        return fn

    def _prepare(self, names, values, direction):
        names = tuple(names)
        if not names:
            raise ValueError(f"{self.name}: prepare_{direction} needs at least one variable")
        variables = [self._variable(n) for n in names]
        types = {_FUNCTION.get(v.type) for v in variables}
        if None in types:
            bad = [n for n, v in zip(names, variables) if v.type not in _FUNCTION]
            raise TypeError(f"{self.name}: {', '.join(bad)}: String variables have no prepared {direction}")
        if len(types) != 1:
            raise TypeError(f"{self.name}: one prepared {direction} takes variables of one FMI type, "
                            f"got {', '.join(f'{n} ({v.type})' for n, v in zip(names, variables))}")
        typ = types.pop()
        ctype = _CTYPES[typ]
        n = len(names)
        if values is None:
            values = (ctype * n)()
        elif getattr(values, "_type_", None) is not ctype or len(values) != n:
            raise TypeError(f"{self.name}: the buffer of a prepared {direction} of {n} {typ} values "
                            f"must be a ctypes array of {n} {ctype.__name__}")
        vr = (ctypes.c_uint * n)(*[v.valueReference for v in variables])
        component = ctypes.c_void_p(self.fmu.component)
        count = ctypes.c_size_t(n)
        if self.fmi_version == 3:
            function = f"fmi3{direction.capitalize()}{_FMI3_FUNCTION[typ]}"
            fn = self._c_function(function)
            if typ == "Boolean":                 # fmi3Boolean is a bool: through a buffer of its own
                own = (ctypes.c_bool * n)()
                if direction == "get":
                    def call(fn=fn, own=own, values=values):
                        status = fn(component, vr, count, own, count)
                        values[:] = own[:]
                        return status
                else:
                    def call(fn=fn, own=own, values=values):
                        own[:] = [bool(x) for x in values]
                        return fn(component, vr, count, own, count)
                return PreparedCall(names, typ, function, vr, values, call, (component, count, own))
            if typ == "Enumeration":
                raise TypeError(f"{self.name}: FMI 3.0 Enumeration variables (Int64) have no prepared {direction}")
            call = functools.partial(fn, component, vr, count, values, count)
            return PreparedCall(names, typ, function, vr, values, call, (component, count))
        function = f"fmi2{direction.capitalize()}{typ}"
        call = functools.partial(self._c_function(function), component, vr, count, values)
        return PreparedCall(names, typ, function, vr, values, call, (component, count))

    def function_address(self, name):
        """The address of the FMU's exported function ``name`` (e.g. "fmi2DoStep"), for a C caller."""
        return ctypes.cast(self.fmu.dll[name], ctypes.c_void_p).value

    @property
    def component_address(self):
        """The fmi2Component of the instance, as an int (for a C caller)."""
        return int(self.fmu.component)

    def prepare_get(self, names, values=None):
        """A :class:`PreparedCall` that reads ``names`` (one FMI type) into a buffer in one fmi2Get* call.

        ``values``: the buffer to read into (a ctypes array of the type's C type and of
        ``len(names)`` elements, for instance a view into a larger array made with
        ``from_buffer``); default a new one.  Valid until the instance is freed.
        """
        return self._prepare(names, values, "get")

    def prepare_set(self, names, values=None):
        """A :class:`PreparedCall` that sets ``names`` (one FMI type) from a buffer in one fmi2Set* call.

        Fill :attr:`PreparedCall.values`, then call it.  ``values`` as for :meth:`prepare_get`.
        """
        return self._prepare(names, values, "set")

    def prepare_do_step(self, step, time=None):
        """A callable without arguments that makes one ``fmi2DoStep(time.value, step, fmi2True)``.

        ``time`` is a ``ctypes.c_double`` the caller sets before each call (share one among
        the FMUs a master steps together); default a new one, reachable as the callable's
        ``args[1]``.  Returns the fmi2Status as an int; never raises.
        """
        time = ctypes.c_double() if time is None else time
        if not isinstance(time, ctypes.c_double):
            raise TypeError("prepare_do_step: time must be a ctypes.c_double")
        if self.fmi_version == 3:
            return functools.partial(self._c_function("fmi3DoStep"), ctypes.c_void_p(self.fmu.component), time,
                                     ctypes.c_double(float(step)), ctypes.c_bool(True), *self.new_step_outputs())
        return functools.partial(self._c_function("fmi2DoStep"), ctypes.c_void_p(self.fmu.component), time,
                                 ctypes.c_double(float(step)), ctypes.c_int(1))

    def new_step_outputs(self):
        """New cells for fmi3DoStep's four output arguments (eventHandlingNeeded, terminateSimulation, earlyReturn,
        lastSuccessfulTime), kept as :attr:`step_outputs` for a look after a refused step; returns pointers to them."""
        cells = (ctypes.c_bool(), ctypes.c_bool(), ctypes.c_bool(), ctypes.c_double())
        self.step_outputs = cells
        return tuple(ctypes.pointer(c) for c in cells)

    def do_step(self, time, step):
        """One ``fmi2DoStep(time, step, fmi2True)`` (FMI 3.0: ``fmi3DoStep``); returns the status as an int
        (never raises)."""
        if self.fmi_version == 3:
            if self._do_step is None:
                self._do_step = (self._c_function("fmi3DoStep"), self.new_step_outputs())
            fn, outs = self._do_step
            return fn(ctypes.c_void_p(self.fmu.component), ctypes.c_double(float(time)),
                      ctypes.c_double(float(step)), ctypes.c_bool(True), *outs)
        if self._do_step is None:
            self._do_step = self._c_function("fmi2DoStep")
        return self._do_step(ctypes.c_void_p(self.fmu.component), ctypes.c_double(float(time)),
                             ctypes.c_double(float(step)), ctypes.c_int(1))

    def reset(self):
        """``fmi2Reset``: back to the state after instantiation, and the message log emptied.

        Raises (fmpy's ``FMICallException``, with ``status``) when the FMU refuses.
        """
        self.fmu.reset()
        self.messages.clear()

    def get(self, names):
        """Values by name (list), in the order given."""
        out = []
        if self.fmi_version == 3:
            get = {"Real": self.fmu.getFloat64, "Integer": self.fmu.getInt32, "Enumeration": self.fmu.getInt64,
                   "Boolean": self.fmu.getBoolean, "String": self.fmu.getString}
            for name in names:
                var = self._variable(name)
                value = get[var.type]([var.valueReference])[0]
                out.append(bool(value) if var.type == "Boolean" else value)
            return out
        for name in names:
            var = self._variable(name)
            if var.type == "Real":
                out.append(self.fmu.getReal([var.valueReference])[0])
            elif var.type == "Boolean":
                out.append(bool(self.fmu.getBoolean([var.valueReference])[0]))
            elif var.type == "String":
                out.append(self.fmu.getString([var.valueReference])[0])
            else:
                out.append(self.fmu.getInteger([var.valueReference])[0])
        return out

    # ------------------------------------------------------------- lifecycle
    def initialize(self, start_time=0.0, parameters=None, inputs=None):
        """setupExperiment, the parameters and inputs in initialization mode, exitInitializationMode."""
        if self.fmi_version == 3:
            self.fmu.enterInitializationMode(startTime=start_time)
        else:
            self.fmu.setupExperiment(startTime=start_time)
            self.fmu.enterInitializationMode()
        if parameters:
            self.set(parameters)
        if inputs:
            self.set(inputs)
        self.fmu.exitInitializationMode()

    def free(self, terminate=True):
        """Terminate (when possible, and unless ``terminate`` is false) and free the instance.

        Safe to call twice.  After fmi2Error the standard allows only fmi2Reset or
        fmi2FreeInstance: pass ``terminate=False`` then.  After fmi2Fatal no call at all is
        allowed: use :meth:`abandon` instead.
        """
        if self.freed:
            return
        if terminate:
            try:
                self.fmu.terminate()
            except Exception:
                pass
        self.fmu.freeInstance()
        self.freed = True

    def abandon(self):
        """Mark the instance unusable without calling it (after fmi2Fatal nothing may be called)."""
        self.freed = True
        self.broken = True
