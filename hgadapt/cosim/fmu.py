"""One co-simulation FMU instance on fmpy's ``FMU2Slave``: names resolved once, log messages kept.

The explicit-loop level of fmpy's API, with what a master needs around it:
value references and types resolved once by name, parameters and start values
set in the right FMI state, and every log message the FMU sends (status, text)
kept in :attr:`FMUInstance.messages` instead of printed.  Needs fmpy
(``pip install 'hgadapt[cosim]'``).
"""

from __future__ import annotations

import itertools
import os
import weakref
from ctypes import byref

__all__ = ["FMUInstance", "STATUS_NAMES"]

STATUS_NAMES = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")

# fmpy's logger proxy (which formats the variadic message) keeps one Python callback per
# process, not one per FMU: the last one registered receives every FMU's messages.  So one
# callback serves all instances and hands each message to the instance it names.
_REGISTRY = weakref.WeakValueDictionary()
_COUNTER = itertools.count()
_CALLBACKS = None


def _callbacks():
    global _CALLBACKS
    if _CALLBACKS is None:
        from fmpy.fmi1 import calloc, free
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
        from fmpy.logging import addLoggerProxy

        def on_log(env, name, status, category, message):
            inst = _REGISTRY.get(name.decode("utf-8", "replace") if name else "")
            text = message.decode("utf-8", "replace") if message else ""
            if inst is not None:
                inst.messages.append((int(status), text))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(on_log)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(byref(cb))
        _CALLBACKS = (cb, on_log)          # kept for the life of the process: the C side points here
    return _CALLBACKS[0]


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
    fmu : fmpy.fmi2.FMU2Slave
    md : fmpy.model_description.ModelDescription
    vr : dict
        name -> value reference.
    messages : list of (int, str)
        Log messages received, status first.
    freed, broken : bool
        Freed; unusable (it returned fmi2Fatal, so no FMI call is allowed any more).
    """

    def __init__(self, path, instance_name=None, logging=True, unzip_dir=None):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave

        self.path = str(path)
        self.md = read_model_description(self.path)
        self.unzip_dir = unzip_dir or extract(self.path)
        base = instance_name or self.md.coSimulation.modelIdentifier
        self.name = base if base not in _REGISTRY else f"{base}#{next(_COUNTER)}"
        self.variables = {v.name: v for v in self.md.modelVariables}
        self.vr = {n: v.valueReference for n, v in self.variables.items()}
        self.messages = []
        _REGISTRY[self.name] = self
        if logging:
            # Every message reaches us through the logger: hgadapt's FMUs need not copy errors to stderr.
            os.environ["HGADAPT_FMU_STDERR"] = "0"
        cb = _callbacks()
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzip_dir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier,
                             instanceName=self.name)
        try:
            self.fmu.instantiate(callbacks=cb, loggingOn=logging)
        except Exception as exc:
            said = "; ".join(m for _, m in self.messages) or "no message"
            raise RuntimeError(f"{self.path}: fmi2Instantiate failed ({said})") from exc
        self.freed = False
        self.broken = False     # returned fmi2Fatal (or failed to reset): never call it again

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
        for typ, (vrs, vals) in by_type.items():
            if typ == "Real":
                self.fmu.setReal(vrs, [float(v) for v in vals])
            elif typ in ("Integer", "Enumeration"):
                self.fmu.setInteger(vrs, [int(v) for v in vals])
            elif typ == "Boolean":
                self.fmu.setBoolean(vrs, [bool(v) for v in vals])
            elif typ == "String":
                self.fmu.setString(vrs, [str(v) for v in vals])

    def get(self, names):
        """Values by name (list), in the order given."""
        out = []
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
        self.fmu.setupExperiment(startTime=start_time)
        self.fmu.enterInitializationMode()
        if parameters:
            self.set(parameters)
        if inputs:
            self.set(inputs)
        self.fmu.exitInitializationMode()

    def free(self):
        """Terminate (when possible) and free the instance; safe to call twice."""
        if self.freed:
            return
        try:
            self.fmu.terminate()
        except Exception:
            pass
        self.fmu.freeInstance()
        self.freed = True
