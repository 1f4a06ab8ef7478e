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

The loop is prepared once per run (:class:`_Loop`): value references and buffers
through :class:`~hgadapt.cosim.fmu.FMUInstance`'s prepared calls, so that a step makes
one fmi2GetReal or fmi2SetReal per FMU and direction group of the ordering, one
fmi2GetBoolean/fmi2GetInteger per FMU only for recorded flags, and one fmi2DoStep per
FMU, all through ctypes on buffers made once; the recording goes into preallocated
arrays (chunks of ``chunk_rows`` rows) and the structured result is built at the end.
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
    chunk_rows : int
        The recording is preallocated in chunks of this many rows (at most the run's
        number of rows), added as the run goes; the result is assembled at the end.

    Raises
    ------
    HgadaptError
        For an unknown FMU or variable, an input fed twice, a non-positive step.
    AlgebraicLoopError
        For a loop of undelayed connections through direct feedthrough.
    """

    def __init__(self, fmus, connections, step, record, seed=0, independent=(), chunk_rows=65536):
        if not (math.isfinite(step) and step > 0):
            raise HgadaptError(f"communication step must be finite and > 0, got {step!r}")
        self.fmus = dict(fmus)
        self.connections = list(connections)
        self.step = float(step)
        self.record = dict(record)
        self.seed = seed
        self.independent = set(independent)
        self.chunk_rows = int(chunk_rows)
        if self.chunk_rows < 1:
            raise HgadaptError(f"chunk_rows must be >= 1, got {chunk_rows!r}")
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
        from .fmu import claim_logger

        claim_logger()          # the FMUs' messages reach this run, whatever registered a logger since
        h, t0 = self.step, float(start_time)
        n_steps = int(round((float(stop_time) - t0) / h))
        if n_steps < 0 or abs(t0 + n_steps * h - stop_time) > 1e-9 * max(1.0, abs(stop_time)):
            raise HgadaptError(f"stop time {stop_time} is not start + a whole number of steps of {h}")
        parameters = parameters or {}
        unknown = set(parameters) - set(self.fmus)
        if unknown:
            raise HgadaptError(f"parameters given for unknown FMUs: {', '.join(sorted(unknown))}")
        failure = None
        messages = []
        seen = {n: 0 for n in self.fmus}
        status_of = {n: 0 for n in self.fmus}
        k = -1
        loop = None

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
            loop = _Loop(self, n_steps + 1, timing, messages, collect, status_of, progress)
            loop_s = loop.run(t0, h, n_steps)
        except _Failure as f:
            k = getattr(f, "step", -1)
            if f.status is not None:
                status_of[f.fmu] = f.status
            collect(t0 + max(k, 0) * h)
            fmu_log = [m["message"] for m in messages if m["fmu"] == f.fmu][-5:]
            failure = {"fmu": f.fmu, "time": t0 + max(k, 0) * h, "status": _status_name(f.status)
                       if isinstance(f.status, int) else "non-finite output",
                       "function": f.function, "message": f.message, "log": fmu_log}
        finally:
            if free or failure:
                self._release(status_of, failure)
        arrays = loop.columns(t0, h) if loop is not None else self._empty_columns()
        meta = {"step": h, "start_time": t0, "stop_time": stop_time, "seed": self.seed}
        if failure:
            meta["error"] = failure["message"]
        rows = len(arrays["time"])
        report = {"status": "failed" if failure else "ok", "steps": max(rows - 1, 0),
                  "failure": failure, "messages": messages}
        if timing and not failure:
            report["timing"] = {"do_step_s": loop.step_time, "get_set_s": loop.call_time, "loop_s": loop_s}
        return CosimRun(Result.from_columns(arrays, meta), report)

    def _empty_columns(self):
        import numpy as np
        arrays = {"time": np.zeros(0)}
        for col, end in self.record.items():
            fmu, var = Connection.split(end)
            arrays[col] = np.zeros(0, dtype=bool if self.fmus[fmu].variables[var].type == "Boolean" else float)
        return arrays

    def _release(self, status_of, failure):
        """Terminate and free every FMU as the standard allows after its last status."""
        for n, inst in self.fmus.items():
            st = status_of.get(n, 0)
            if st >= 4:          # Fatal: no further call on this FMU is allowed
                inst.abandon()
                continue
            if st == 3:          # Error: only fmi2Reset or fmi2FreeInstance
                try:
                    inst.free(terminate=False)
                except Exception:
                    inst.freed = True
                continue
            inst.free()


def _status_name(status):
    return STATUS[status] if 0 <= status < len(STATUS) else str(status)


def _runs(pairs):
    """(dst, src) slot pairs -> [(dst, src, length)] with consecutive dst and src merged."""
    out = []
    for dst, src in pairs:
        if out and out[-1][0] + out[-1][2] == dst and out[-1][1] + out[-1][2] == src:
            out[-1][2] += 1
        else:
            out.append([dst, src, 1])
    return out


class _Loop:
    """The stepping loop of one run, prepared once: value buffers, FMI calls, recorder, generated code.

    Every Real value the loop handles has a slot in one array ``V`` of doubles.  Each
    prepared fmi2GetReal writes straight into the slots of the outputs it reads (a
    contiguous segment), each prepared fmi2SetReal sends a contiguous segment that holds
    the values its inputs receive (gathered from the source slots, noise added), and a
    delayed connection reads from a ring of past source values through a slot of its
    own.  Recording copies ``V`` (and the Boolean/Integer buffer) into a row of
    preallocated arrays that grow by chunks.  The per-step code is generated once as
    straight-line Python for this plan (:attr:`source`), so a step does the FMI calls,
    the copies and the checks and nothing else: no dispatch, no allocation beyond
    Python floats.
    """

    NOISE_BLOCK = 1024          # noise is drawn for this many steps at a time

    def __init__(self, master, total_rows, timing, messages, collect, status_of, progress=None):
        import numpy as np
        from time import perf_counter as clock

        from .fmu import message_count

        self.master = master
        fmus = master.fmus
        self.status_of = status_of
        self.step_time = {n: 0.0 for n in fmus}
        self.call_time = {n: 0.0 for n in fmus}
        # ---- slots: read segments and set segments in the order of the plan
        slots, index, ops = [], {}, []
        for n, phase in master.order:
            if phase == "set":
                conns = master.sets[n]
                if conns:
                    ops.append(["set", n, [Connection.split(c.target)[1] for c in conns], conns])
            else:
                names = master.reads[(n, phase)]
                if names:
                    ops.append(["get", n, list(names), None])
        for op in ops:
            op.append(len(slots))                    # the op's segment starts here
            for v in op[2]:
                index[f"{op[1]}.{v}"] = len(slots)
                slots.append(f"{op[1]}.{v}")
        delays = []
        for c in master.connections:
            if c.delay:
                sf, sv = Connection.split(c.source)
                try:
                    v0 = float(fmus[sf].get([sv])[0])
                except Exception as exc:
                    raise _Failure(sf, "fmi2GetReal", getattr(exc, "status", 3), str(exc)) from None
                delays.append((c, len(slots), [v0] * int(c.delay)))
                slots.append(f"{c.source}@-{int(c.delay)}")
        n_slots = max(len(slots), 1)
        V = (ctypes.c_double * n_slots)()
        self.V = V
        self.slots = slots
        Vn = np.ctypeslib.as_array(V)
        S = memoryview(V).cast("B").cast("d")
        delay_slot = {id(c): (slot, ring) for c, slot, ring in delays}
        # ---- the Boolean and Integer outputs to record, one buffer of ints
        bool_ops, int_cols = [], {}
        n_ints = 0
        for n, items in master.rec_other.items():
            for typ in ("Boolean", "Integer", "Enumeration"):
                names = [var for col, var, t in items if t == typ]
                if names:
                    bool_ops.append((n, names, n_ints))
                    for col, var, t in items:
                        if t == typ:
                            int_cols[col] = (n_ints + names.index(var), typ)
                    n_ints += len(names)
            bad = [f"{col} ({t})" for col, var, t in items if t not in ("Boolean", "Integer", "Enumeration")]
            if bad:
                raise HgadaptError(f"only Real, Boolean and Integer variables can be recorded, not {', '.join(bad)}")
        B = (ctypes.c_int * max(n_ints, 1))()
        Bn = np.ctypeslib.as_array(B)
        # ---- recorded columns
        real_cols = {}
        missing = []
        for col, end in master.record.items():
            if col in int_cols:
                continue
            if end in index:
                real_cols[col] = index[end]
            else:
                missing.append(col)
        if missing:
            raise HgadaptError(f"cannot record {missing}: not read in the loop")
        self.real_cols, self.int_cols = real_cols, int_cols
        # ---- the prepared calls and the generated step code
        env = {"S": S, "Vn": Vn, "Bn": Bn, "isfinite": math.isfinite, "_Failure": _Failure,
               "count": message_count}
        tcell = ctypes.c_double()
        env["tcell"] = tcell
        calls = []                                   # (fmu, PreparedCall) in call order, for failures
        body = []
        emit = body.append
        for c, slot, ring in delays:
            env[f"ring{slot}"] = ring
            emit(f"S[{slot}] = ring{slot}[k % {len(ring)}]")
        sigmas = []
        for kind, n, names, conns, start in ops:
            inst = fmus[n]
            seg = (ctypes.c_double * len(names)).from_buffer(V, 8 * start)
            ci = len(calls)
            if kind == "set":
                pairs = []
                for i, c in enumerate(conns):
                    src = delay_slot[id(c)][0] if c.delay else index[c.source]
                    pairs.append((start + i, src))
                for dst, src, length in _runs(pairs):
                    if length == 1:
                        emit(f"S[{dst}] = S[{src}]")
                    else:                            # views made once: a slice copy allocates nothing
                        env[f"to{dst}"], env[f"from{dst}"] = S[dst:dst + length], S[src:src + length]
                        emit(f"to{dst}[:] = from{dst}")
                for i, c in enumerate(conns):
                    if float(c.noise):
                        emit(f"S[{start + i}] += nz[j]; j += 1")
                        sigmas.append(float(c.noise))
                pc = inst.prepare_set(names, values=seg)
            else:
                pc = inst.prepare_get(names, values=seg)
            calls.append((n, pc))
            env[f"call{ci}"] = self._timed(pc.call, self.call_time, n) if timing else pc.call
            emit(f"if (r := call{ci}()) > 1: fail({ci}, r)")
            if kind == "get":                       # a finite sum: all finite (else look closer)
                if len(names) == 1:
                    emit(f"if not isfinite(S[{start}]): nonfinite({ci}, {start}, t)")
                else:
                    env[f"seg{ci}"] = S[start:start + len(names)]
                    emit(f"if not isfinite(sum(seg{ci})): nonfinite({ci}, {start}, t)")
        for c, slot, ring in delays:
            emit(f"ring{slot}[k % {len(ring)}] = S[{index[c.source]}]")
        for n, names, start in bool_ops:
            seg = (ctypes.c_int * len(names)).from_buffer(B, ctypes.sizeof(ctypes.c_int) * start)
            ci = len(calls)
            pc = fmus[n].prepare_get(names, values=seg)
            calls.append((n, pc))
            env[f"call{ci}"] = self._timed(pc.call, self.call_time, n) if timing else pc.call
            emit(f"if (r := call{ci}()) > 1: fail({ci}, r)")
        emit("if i == cap: rec, recb, i, cap = grow()")
        emit("rec[i] = Vn")
        if n_ints:
            emit("recb[i] = Bn")
        emit("i += 1")
        emit("if k == k1: break")
        emit("tcell.value = t")
        steppers = []
        for s, n in enumerate(fmus):
            fn = fmus[n].prepare_do_step(master.step, tcell)
            steppers.append(n)
            env[f"step{s}"] = self._timed(fn, self.step_time, n) if timing else fn
            emit(f"if r := step{s}(): stepped({s}, r, t)")
        emit("if count() != seen: seen = collect_new(t)")
        if progress is not None:                    # a progress bar: every 4096 steps
            env["progress"] = progress
            emit("if not k & 4095: progress(k, k1)")
        self.calls, self.steppers, self.sigmas = calls, steppers, sigmas
        env.update(fail=self._fail, nonfinite=self._nonfinite, stepped=self._stepped, grow=self._grow,
                   refill=self._refill, collect_new=self._collect_new)
        bound = sorted(name for name in env if not name.startswith("_"))   # passed as locals: fastest lookup
        lines = [f"def steps(k1, t0, h, rec, recb, i, cap, nz, j, *, {', '.join(f'{b}={b}' for b in bound)}):",
                 "    seen = count()",
                 "    k = -1",
                 "    try:",
                 "        for k in range(k1 + 1):",
                 "            t = t0 + k * h"]
        if sigmas:
            lines += [f"            if j == {len(sigmas) * self.NOISE_BLOCK}:",
                      "                nz = refill(); j = 0"]
        lines += ["            " + line for line in body]
        lines += ["    except _Failure as f:",
                  "        f.step, f.rows = k, i",
                  "        raise",
                  "    return rec, recb, i"]
        self.source = "\n".join(lines) + "\n"
        self._messages, self._collect, self._count = messages, collect, message_count
        code = compile(self.source, "<hgadapt.cosim.master step loop>", "exec")
        exec(code, env)
        self._steps = env["steps"]
        self.clock = clock
        self.S = S
        # ---- recorder: chunks of rows
        self.chunk = max(1, min(total_rows, master.chunk_rows))
        self.n_slots, self.n_ints = n_slots, max(n_ints, 1)
        self.chunks = []
        self.rows = 0
        self._rng = random.Random(master.seed)

    @staticmethod
    def _timed(fn, acc, name):
        from time import perf_counter as clock

        def timed():
            c0 = clock()
            res = fn()
            acc[name] += clock() - c0
            return res
        return timed

    # ---- helpers called from the generated code (only on the rare paths, and grow/refill)
    def _fail(self, ci, res):
        n, pc = self.calls[ci]
        raise _Failure(n, pc.function, res, f"{n}: {pc.function} returned {_status_name(res)}")

    def _nonfinite(self, ci, start, t):
        n, pc = self.calls[ci]
        for i, x in enumerate(self.S[start:start + len(pc.names)]):
            if not math.isfinite(x):
                raise _Failure(n, "fmi2GetReal", None,
                               f"output {self.slots[start + i]} turned non-finite ({x}) at t = {t:.9g}")

    def _stepped(self, s, res, t):
        n = self.steppers[s]
        self.status_of[n] = max(self.status_of[n], res)
        if res > 1:
            raise _Failure(n, "fmi2DoStep", res, f"{n}: fmi2DoStep(t = {t:.9g}, h = {self.master.step:g}) "
                                                 f"returned {_status_name(res)}")

    def _grow(self):
        import numpy as np
        rec = np.empty((self.chunk, self.n_slots))
        recb = np.empty((self.chunk, self.n_ints), dtype=np.intc)
        self.chunks.append((rec, recb))
        return rec, recb, 0, self.chunk

    def _refill(self):
        gauss = self._rng.gauss
        return [gauss(0.0, sigma) for _ in range(self.NOISE_BLOCK) for sigma in self.sigmas]

    def _collect_new(self, t):
        if len(self._messages) < 10000:
            self._collect(t)
        return self._count()

    # ---- the run
    def run(self, t0, h, n_steps):
        """Step 0 .. n_steps (recording each row); returns the wall time of the loop (s)."""
        start = self.clock()
        try:
            _, _, i = self._steps(n_steps, t0, h, None, None, 0, 0, [], len(self.sigmas) * self.NOISE_BLOCK)
        except _Failure as f:
            self.rows = max(len(self.chunks) - 1, 0) * self.chunk + getattr(f, "rows", 0)
            raise
        self.rows = max(len(self.chunks) - 1, 0) * self.chunk + i
        return self.clock() - start

    def columns(self, t0, h):
        """The recorded columns (time first, then the master's record order) as 1-D arrays."""
        import numpy as np
        rows = self.rows
        if self.chunks:
            real = np.concatenate([c[0] for c in self.chunks])[:rows]
            ints = np.concatenate([c[1] for c in self.chunks])[:rows]
        else:
            real = np.zeros((0, self.n_slots))
            ints = np.zeros((0, self.n_ints), dtype=np.intc)
        arrays = {"time": t0 + np.arange(rows) * h}
        for col in self.master.record:
            if col in self.int_cols:
                j, typ = self.int_cols[col]
                arrays[col] = ints[:, j] != 0 if typ == "Boolean" else ints[:, j].astype(float)
            else:
                arrays[col] = real[:, self.real_cols[col]].copy()
        return arrays
