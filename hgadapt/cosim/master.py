"""A fixed-step co-simulation master on fmpy: named connections, zero-delay ordering, clean failure.

The algorithm, once per communication point t_k = t_start + k h (an integer step
count, so time never drifts):

1. For each FMU, in an order computed once from the connections and the FMUs'
   ModelStructure: read the outputs that depend on no connected input, set its
   connected inputs, read the outputs that do.  A connection with no delay
   carries the value its source has at t_k; so a controller that reads y(t_k)
   answers with u for [t_k, t_k + h) computed from y(t_k): no computation delay.
   A connection with ``delay = d`` carries the value its source had at t_{k-d}
   (the source's value after initialization for k < d); ``noise`` adds seeded
   Gaussian noise of that standard deviation to what it carries.  An algebraic
   loop (a cycle of undelayed connections through outputs that depend on inputs)
   is refused when the master is built.
2. Record the chosen signals (a row at t_k holds the values applied over
   [t_k, t_k + h)).
3. ``fmi2DoStep(t_k, h)`` on every FMU.

A plain Jacobi master, by contrast, reads every output before it sets any input:
a sampled controller FMU then answers with the sample of t_{k-1}, which is a
one-period computation delay.  ``delay=1`` on the control connection gives that
behaviour here, on purpose.

When an FMU returns Discard, Error or Fatal, or an output turns non-finite, the
run stops: the rows recorded so far are kept, every FMU is terminated and freed
as the standard allows (nothing more is called on an FMU that returned Fatal),
and the report says which FMU, at what time, what status, and what it logged.
Warnings and other log messages are kept with the time they arrived.
"""

from __future__ import annotations

import ctypes
import math
import random
from dataclasses import dataclass

from ..errors import HgadaptError

__all__ = ["Connection", "Master", "CosimRun", "AlgebraicLoopError"]

STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")


class AlgebraicLoopError(HgadaptError, ValueError):
    """The connections form a loop through direct feedthrough."""


@dataclass
class Connection:
    """``source`` ("fmu.variable", an output) feeds ``target`` ("fmu.variable", an input).

    Attributes
    ----------
    delay : int
        Communication steps of delay (0: the value of the same instant).
    noise : float
        Standard deviation of additive Gaussian noise (seeded by the master).
    """

    source: str
    target: str
    delay: int = 0
    noise: float = 0.0

    def __post_init__(self):
        for what in (self.source, self.target):
            if what.count(".") < 1:
                raise HgadaptError(f"connection end {what!r} must be 'fmu.variable'")
        if int(self.delay) != self.delay or self.delay < 0:
            raise HgadaptError(f"connection delay must be a whole number of steps >= 0, got {self.delay!r}")
        if not (math.isfinite(self.noise) and self.noise >= 0):
            raise HgadaptError(f"connection noise must be >= 0, got {self.noise!r}")

    @staticmethod
    def split(end):
        fmu, var = end.split(".", 1)
        return fmu, var


def _toposort(nodes, edges):
    """Kahn's algorithm, stable in the order of ``nodes``; None when there is a cycle."""
    indeg = {node: 0 for node in nodes}
    for a in nodes:
        for b in edges.get(a, ()):
            indeg[b] += 1
    ready = [node for node in nodes if indeg[node] == 0]
    order = []
    while ready:
        node = ready.pop(0)
        order.append(node)
        for b in sorted(edges.get(node, ()), key=nodes.index):
            indeg[b] -= 1
            if indeg[b] == 0:
                ready.append(b)
    return order if len(order) == len(nodes) else None


class CosimRun:
    """What one co-simulation produced.

    Attributes
    ----------
    result : hgadapt.result.Result
        The recorded rows (all of them, also when the run failed).
    report : dict
        ``status`` ("ok" or "failed"), ``steps``, ``failure`` (None, or ``fmu``,
        ``time``, ``status``, ``function``, ``message``, ``log``), ``messages`` (every
        log message: ``fmu``, ``time``, ``status``, ``message``).
    """

    def __init__(self, result, report):
        self.result = result
        self.report = report

    @property
    def failed(self):
        return self.report["status"] != "ok"


class _Failure(Exception):
    def __init__(self, fmu, function, status, message):
        super().__init__(message)
        self.fmu, self.function, self.status, self.message = fmu, function, status, message


class Master:
    """Fixed-step co-simulation of named FMU instances.

    Parameters
    ----------
    fmus : dict
        name -> :class:`hgadapt.cosim.fmu.FMUInstance` (instantiated, not initialized).
    connections : list of Connection
    step : float
        Communication step h (s).
    record : dict
        column name -> "fmu.variable" (Real, Boolean or Integer).
    seed : int
        Seed of the measurement noise.
    independent : iterable of str
        "fmu.variable" outputs to treat as depending on no input, whatever the FMU's
        ModelStructure says (for third-party FMUs that declare no dependencies: a
        physical plant's y does not depend on u at the same instant).

    Raises
    ------
    HgadaptError
        For an unknown FMU or variable, an input fed twice, a non-positive step.
    AlgebraicLoopError
        For a loop of undelayed connections through direct feedthrough.
    """

    def __init__(self, fmus, connections, step, record, seed=0, independent=()):
        if not (math.isfinite(step) and step > 0):
            raise HgadaptError(f"communication step must be finite and > 0, got {step!r}")
        self.fmus = dict(fmus)
        self.connections = list(connections)
        self.step = float(step)
        self.record = dict(record)
        self.seed = seed
        self.independent = set(independent)
        self._plan()

    # ------------------------------------------------------------------ plan
    def _var(self, end, causality=None):
        fmu, var = Connection.split(end)
        if fmu not in self.fmus:
            raise HgadaptError(f"{end!r}: no FMU named {fmu!r} (FMUs: {', '.join(self.fmus)})")
        inst = self.fmus[fmu]
        v = inst.variables.get(var)
        if v is None:
            raise HgadaptError(f"{end!r}: {fmu} has no variable {var!r}; it has {', '.join(sorted(inst.variables))}")
        if causality and v.causality != causality:
            raise HgadaptError(f"{end!r} is a {v.causality}, not an {causality}")
        return fmu, var, v

    def _plan(self):
        fed = {}
        needed = {name: set() for name in self.fmus}             # outputs read at every step
        connected_inputs = {name: set() for name in self.fmus}
        for c in self.connections:
            sf, sv, src = self._var(c.source, "output")
            tf, tv, dst = self._var(c.target, "input")
            if src.type != "Real" or dst.type != "Real":
                raise HgadaptError(f"connection {c.source} -> {c.target}: only Real variables can be connected")
            if c.target in fed:
                raise HgadaptError(f"input {c.target} is fed twice ({fed[c.target]} and {c.source})")
            fed[c.target] = c.source
            needed[sf].add(sv)
            connected_inputs[tf].add(tv)
        rec_other = {name: [] for name in self.fmus}
        for col, end in self.record.items():
            fmu, var, v = self._var(end)
            if v.causality == "input":
                if end not in fed:
                    raise HgadaptError(f"record {col!r}: {end} is an input no connection feeds")
                continue                  # recorded as the value set (noise included)
            if v.type == "Real":
                needed[fmu].add(var)
            else:
                rec_other[fmu].append((col, var, v.type))
        # Which needed outputs depend on a connected input (ModelStructure; no entry: all).
        deps = {}
        for name, inst in self.fmus.items():
            table = {u.variable.name: u.dependencies for u in inst.md.outputs}
            for var in needed[name]:
                if f"{name}.{var}" in self.independent:
                    depends = False
                elif var not in table:        # a parameter or another non-output: no input dependency
                    depends = False
                elif table[var] is None:      # no dependencies given: depends on every input
                    depends = bool(connected_inputs[name])
                else:
                    depends = any(x.name in connected_inputs[name] for x in table[var])
                deps[(name, var)] = depends
        # Nodes: (fmu, "pre") read independent outputs, (fmu, "set") set inputs, (fmu, "post") read the rest.
        nodes = [(n, k) for n in self.fmus for k in ("pre", "set", "post")]
        edges = {node: set() for node in nodes}
        for n in self.fmus:
            edges[(n, "pre")].add((n, "set"))
            edges[(n, "set")].add((n, "post"))
        for c in self.connections:
            if c.delay:
                continue
            sf, sv = Connection.split(c.source)
            tf, _ = Connection.split(c.target)
            edges[(sf, "post" if deps[(sf, sv)] else "pre")].add((tf, "set"))
        order = _toposort(nodes, edges)
        if order is None:
            stuck = sorted(self.fmus)
            raise AlgebraicLoopError(
                f"algebraic loop through {', '.join(stuck)}: outputs that depend on inputs feed each other "
                "without delay; give one connection delay = 1, or, if an FMU declares no output "
                "dependencies but has no direct feedthrough, name those outputs as independent")
        # Read an FMU's independent outputs after its inputs too (one call instead of two)
        # wherever the order allows it.
        early = {n: True for n in self.fmus}
        for n in self.fmus:
            trial = {a: set(b) for a, b in edges.items()}
            for b in trial.pop((n, "pre")):
                if b != (n, "set"):
                    trial[(n, "post")].add(b)
            trial_nodes = [x for x in nodes if x != (n, "pre")]
            if _toposort(trial_nodes, trial) is not None:
                edges, nodes, early[n] = trial, trial_nodes, False
        self.order = _toposort(nodes, edges)
        self.reads = {}
        for n in self.fmus:
            pre = sorted(v for v in needed[n] if not deps[(n, v)]) if early[n] else []
            self.reads[(n, "pre")] = pre
            self.reads[(n, "post")] = sorted(v for v in needed[n] if v not in pre)
        self.sets = {n: [c for c in self.connections if Connection.split(c.target)[0] == n] for n in self.fmus}
        self.rec_other = rec_other

    # ------------------------------------------------------------------- run
    def run(self, stop_time, start_time=0.0, parameters=None, free=True, initialize=True, timing=False,
            progress=None):
        """Initialize every FMU with its parameters, step to ``stop_time``, and return a :class:`CosimRun`.

        Parameters
        ----------
        stop_time, start_time : float
        parameters : dict
            fmu name -> {variable: value}, set in initialization mode.
        free : bool
            Terminate and free the FMUs at the end (False: leave them for ``fmi2Reset`` and reuse).
        initialize : bool
            False when the caller already initialized the FMUs.
        timing : bool
            Also measure the time inside each FMU's fmi2DoStep and its get/set calls
            (report ``timing``: ``do_step_s`` and ``get_set_s``, seconds per FMU, and
            ``loop_s``, the whole stepping loop), for the benchmark.
        progress : callable, optional
            Called as ``progress(k, n_steps)`` every 4096 steps (for a progress bar).
        """
        from ..result import Result

        h, t0 = self.step, float(start_time)
        n_steps = int(round((float(stop_time) - t0) / h))
        if n_steps < 0 or abs(t0 + n_steps * h - stop_time) > 1e-9 * max(1.0, abs(stop_time)):
            raise HgadaptError(f"stop time {stop_time} is not start + a whole number of steps of {h}")
        parameters = parameters or {}
        unknown = set(parameters) - set(self.fmus)
        if unknown:
            raise HgadaptError(f"parameters given for unknown FMUs: {', '.join(sorted(unknown))}")
        rng = random.Random(self.seed)
        cols = {"time": []}
        cols.update({c: [] for c in self.record})
        failure = None
        messages = []
        seen = {n: 0 for n in self.fmus}
        status_of = {n: 0 for n in self.fmus}
        k = -1

        def collect(t):
            for n, inst in self.fmus.items():
                log = inst.messages
                while seen[n] < len(log):
                    st, msg = log[seen[n]]
                    messages.append({"fmu": n, "time": t, "status": STATUS[st] if st < 6 else st, "message": msg})
                    seen[n] += 1

        try:
            if initialize:
                for n, inst in self.fmus.items():
                    try:
                        inst.initialize(t0, parameters=parameters.get(n))
                    except Exception as exc:
                        raise _Failure(n, getattr(exc, "function", "initialize"),
                                       getattr(exc, "status", 3), str(exc)) from None
            collect(t0)
            ops, slots, buffers, rec_real, rec_bool, steppers = self._compile()
            from time import perf_counter as clock
            step_time = {n: 0.0 for n in self.fmus}
            call_time = {n: 0.0 for n in self.fmus}
            loop_start = clock()
            vals = [0.0] * len(slots)
            isfinite = math.isfinite
            gauss = rng.gauss
            time_col = cols["time"]
            rec_cols = [cols[c] for c, _ in rec_real]
            rec_slots = [slot for _, slot in rec_real]
            for k in range(n_steps + 1):
                t = t0 + k * h
                for is_read, fn, comp, vr, count, buf, items, name in ops:
                    if not is_read:                                 # a set: gather what the connections carry
                        for i, (src, ring, noise, tslot) in enumerate(items):
                            x = vals[src] if ring is None else ring[0]
                            if noise:
                                x += gauss(0.0, noise)
                            buf[i] = x
                            vals[tslot] = x
                    if timing:
                        c0 = clock()
                        res = fn(comp, vr, count, buf)
                        call_time[name] += clock() - c0
                    else:
                        res = fn(comp, vr, count, buf)
                    if res > 1:
                        what = "fmi2GetReal" if is_read else "fmi2SetReal"
                        raise _Failure(name, what, res, f"{name}: {what} returned {STATUS[res]}")
                    if is_read:
                        for i, slot in items:
                            x = buf[i]
                            if not isfinite(x):
                                raise _Failure(name, "fmi2GetReal", None,
                                               f"output {slots[slot]} turned non-finite ({x}) at t = {t:.9g}")
                            vals[slot] = x
                for ring, src in buffers:
                    ring.pop(0)
                    ring.append(vals[src])
                time_col.append(t)
                for col, slot in zip(rec_cols, rec_slots):
                    col.append(vals[slot])
                for fn, comp, vr, count, buf, targets, name in rec_bool:
                    res = fn(comp, vr, count, buf)
                    if res > 1:
                        raise _Failure(name, "fmi2GetBoolean", res, f"{name}: fmi2GetBoolean returned {STATUS[res]}")
                    for i, col in targets:
                        cols[col].append(bool(buf[i]))
                if k == n_steps:
                    break
                for name, fn, comp in steppers:
                    if timing:
                        c0 = clock()
                        res = fn(comp, t, h, 1)
                        step_time[name] += clock() - c0
                    else:
                        res = fn(comp, t, h, 1)
                    if res:
                        status_of[name] = max(status_of[name], res)
                        if res > 1:
                            raise _Failure(name, "fmi2DoStep", res, f"{name}: fmi2DoStep(t = {t:.9g}, h = {h:g}) "
                                                                    f"returned {STATUS[res]}")
                if len(messages) < 10000:
                    collect(t)
                if progress is not None and not k & 4095:
                    progress(k, n_steps)
            loop_s = clock() - loop_start
        except _Failure as f:
            if f.status is not None:
                status_of[f.fmu] = f.status
            collect(t0 + max(k, 0) * h)
            fmu_log = [m["message"] for m in messages if m["fmu"] == f.fmu][-5:]
            failure = {"fmu": f.fmu, "time": t0 + max(k, 0) * h, "status": STATUS[f.status]
                       if isinstance(f.status, int) else "non-finite output",
                       "function": f.function, "message": f.message, "log": fmu_log}
            # Rows must have equal length: drop a half-recorded row.
            length = min(len(v) for v in cols.values())
            for key in cols:
                cols[key] = cols[key][:length]
        finally:
            if free or failure:
                self._release(status_of, failure)
        import numpy as np
        arrays = {key: np.asarray(val, dtype=float if (key == "time" or not self._is_bool(key)) else bool)
                  for key, val in cols.items()}
        meta = {"step": h, "start_time": t0, "stop_time": stop_time, "seed": self.seed}
        if failure:
            meta["error"] = failure["message"]
        report = {"status": "failed" if failure else "ok", "steps": max(len(cols["time"]) - 1, 0),
                  "failure": failure, "messages": messages}
        if timing and not failure:
            report["timing"] = {"do_step_s": step_time, "get_set_s": call_time, "loop_s": loop_s}
        return CosimRun(Result.from_columns(arrays, meta), report)

    def _is_bool(self, col):
        end = self.record.get(col)
        if end is None:
            return False
        fmu, var = Connection.split(end)
        return self.fmus[fmu].variables[var].type == "Boolean"

    def _compile(self):
        """The per-step operations with their ctypes functions, value references and buffers."""
        slots = []
        index = {}

        def slot(end):
            if end not in index:
                index[end] = len(slots)
                slots.append(end)
            return index[end]

        fns = {}
        for n, inst in self.fmus.items():
            table = inst.fmu._functions
            fns[n] = (table["fmi2GetReal"], table["fmi2SetReal"], table["fmi2DoStep"], table["fmi2GetBoolean"],
                      inst.fmu.component)
        buffers = []
        rings = {}
        for c in self.connections:
            if c.delay:
                sf, sv = Connection.split(c.source)
                inst = self.fmus[sf]
                try:
                    v0 = float(inst.fmu.getReal([inst.vr[sv]])[0])
                except Exception as exc:
                    raise _Failure(sf, "fmi2GetReal", getattr(exc, "status", 3), str(exc)) from None
                ring = [v0] * int(c.delay)
                rings[id(c)] = ring
                buffers.append((ring, slot(c.source)))
        ops = []
        for n, phase in self.order:
            inst = self.fmus[n]
            get_real, set_real, _, _, comp = fns[n]
            if phase == "set":
                conns = self.sets[n]
                if not conns:
                    continue
                targets = [Connection.split(c.target)[1] for c in conns]
                vr = (ctypes.c_uint * len(targets))(*[inst.vr[v] for v in targets])
                buf = (ctypes.c_double * len(targets))()
                sources = [(slot(c.source), rings.get(id(c)), float(c.noise), slot(c.target)) for c in conns]
                ops.append((False, set_real, comp, vr, len(targets), buf, sources, n))
            else:
                names = self.reads[(n, phase)]
                if not names:
                    continue
                vr = (ctypes.c_uint * len(names))(*[inst.vr[v] for v in names])
                buf = (ctypes.c_double * len(names))()
                ops.append((True, get_real, comp, vr, len(names), buf,
                            [(i, slot(f"{n}.{v}")) for i, v in enumerate(names)], n))
        rec_real = [(col, index[end]) for col, end in self.record.items() if end in index]
        missing = [col for col, end in self.record.items()
                   if end not in index and self.fmus[Connection.split(end)[0]].variables[
                       Connection.split(end)[1]].type == "Real"]
        if missing:
            raise HgadaptError(f"cannot record {missing}: not read in the loop")
        rec_bool = []
        for n, items in self.rec_other.items():
            if not items:
                continue
            bools = [(col, var) for col, var, typ in items if typ == "Boolean"]
            if len(bools) != len(items):
                raise HgadaptError("only Real and Boolean variables can be recorded")
            inst = self.fmus[n]
            vr = (ctypes.c_uint * len(bools))(*[inst.vr[v] for _, v in bools])
            buf = (ctypes.c_int * len(bools))()
            rec_bool.append((fns[n][3], fns[n][4], vr, len(bools), buf,
                             [(i, col) for i, (col, _) in enumerate(bools)], n))
        steppers = [(n, fns[n][2], fns[n][4]) for n in self.fmus]
        return ops, slots, buffers, rec_real, rec_bool, steppers

    def _release(self, status_of, failure):
        """Terminate and free every FMU as the standard allows after its last status."""
        for n, inst in self.fmus.items():
            st = status_of.get(n, 0)
            if st >= 4:          # Fatal: no further call on this FMU is allowed
                inst.freed = True
                inst.broken = True
                continue
            if st == 3:          # Error: only fmi2Reset or fmi2FreeInstance
                try:
                    inst.fmu.fmi2FreeInstance(inst.fmu.component)
                except Exception:
                    pass
                inst.freed = True
                continue
            inst.free()
