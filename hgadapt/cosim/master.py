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

That is the default ordering, ``gauss-seidel``.  :data:`ORDERINGS` has two more, the
orderings other masters use, so that hgadapt's results can be compared with theirs:

- ``jacobi``: every FMU's outputs are read (at t_k, before any input is set), then every
  input is set from them, then every FMU steps.  A controller whose output depends on
  its input at the same instant then answers with what it computed from y(t_{k-1}): a
  one-period computation delay (``delay=1`` on the control connection gives that
  behaviour under ``gauss-seidel``, on purpose).  No algebraic loop is refused.
- ``jacobi-initial-exchange``: the exchange at t_0 is made as ``gauss-seidel`` makes it
  (the initial values propagated through the connections in dependency order), every
  later one as ``jacobi``.

Under every ordering a recorded row at t_k holds what was read and set at t_k, the
noise of step k is one draw per noisy connection, in the order of the connections, and
Boolean and Integer outputs are read with the Real ones (``jacobi``: before any input
is set; ``gauss-seidel``: after every input was set).

When an FMU returns Discard, Error or Fatal, or an output turns non-finite, the
run stops: the rows recorded so far are kept, every FMU is terminated and freed
as the standard allows (nothing more is called on an FMU that returned Fatal),
and the report says which FMU, at what time, what status, and what it logged.
Warnings and other log messages are kept with the time they arrived.

The loop is prepared once per run (:class:`_Loop`): value references and buffers
through :class:`~hgadapt.cosim.fmu.FMUInstance`'s prepared calls, so that a step makes
one fmi2GetReal or fmi2SetReal per FMU and direction group of the ordering, one
fmi2GetBoolean/fmi2GetInteger per FMU only for recorded flags, and one fmi2DoStep per
FMU; the rows go into the run's one structured result array (the Python loop through a
chunk of ``chunk_rows`` rows, moved there each time it is full).  The steps then run in C
(``hgadapt/native/c/hg_loop.c``, compiled once per machine by
:func:`hgadapt.native.loop_lib.loop_library`), which calls the FMUs' fmi2SetReal,
fmi2GetReal and fmi2DoStep (an FMI 3.0 FMU's fmi3SetFloat64, fmi3GetFloat64 and
fmi3DoStep: the version is the FMU's, so a loop may mix them) through the function
pointers fmpy resolved, in chunks of 4096 steps between which Python reports progress
and Ctrl-C is honoured; or, where no C
compiler is available (a one-line note says so) or ``loop="python"`` is asked, in
straight-line Python generated for the same program.  Both make the same FMI calls in
the same order with the same values, draw the noise from the same stream
(``random.Random(seed).gauss``, in blocks of 1024 steps) and report a failure the same
way: the results are the same bit for bit.
"""

from __future__ import annotations

import ctypes
import math
import random
from dataclasses import dataclass

from ..errors import HgadaptError

__all__ = ["Connection", "Master", "CosimRun", "AlgebraicLoopError", "ORDERINGS", "LOOPS", "check_ordering",
           "check_loop", "c_loop_available"]

STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")

ORDERINGS = ("gauss-seidel", "jacobi", "jacobi-initial-exchange")
"""The master's orderings: how one communication step exchanges values (module docstring)."""
LOOPS = ("c", "python")
"""The stepping loops: C (``hgadapt/native/c/hg_loop.c``) and generated Python; the same results bit for bit."""


def check_ordering(ordering):
    """``ordering`` if it is one of :data:`ORDERINGS`, else an HgadaptError naming them."""
    if ordering not in ORDERINGS:
        raise HgadaptError(f"ordering {ordering!r}: choose one of {', '.join(ORDERINGS)}")
    return ordering


def check_loop(loop):
    """``loop`` if it is None or one of :data:`LOOPS`, else an HgadaptError naming them."""
    if loop is not None and loop not in LOOPS:
        raise HgadaptError(f"loop {loop!r}: choose one of {', '.join(LOOPS)} (or leave it unset: C when it compiles)")
    return loop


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
        ``status`` ("ok", "failed", or "interrupted": see :meth:`Master.run`), ``steps``,
        ``failure`` (None, or ``fmu``, ``time``, ``status``, ``function``, ``message``,
        ``log``; an interrupted run's has ``fmu`` None and ``status`` "interrupted"),
        ``messages`` (every log message: ``fmu``, ``time``, ``status``, ``message``).
    loop : {"c", "python"}
        Which stepping loop ran (the results are the same either way).
    """

    def __init__(self, result, report, loop=None):
        self.result = result
        self.report = report
        self.loop = loop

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
        The Python loop records every value of a step into a chunk of this many rows (at
        most the run's number of rows), whose recorded columns move into the result array
        each time it is full; the C loop writes the result array directly.
    ordering : {"gauss-seidel", "jacobi", "jacobi-initial-exchange"}
        How a step exchanges values (:data:`ORDERINGS`; module docstring).
    loop : {"c", "python"} or None
        Which stepping loop runs: the C one (``hgadapt/native/c/hg_loop.c``) or the generated
        Python one; None: ``$HGADAPT_LOOP`` if set, else C when it compiles here (else Python,
        with a one-line note on standard error, once per process).  Both give the same
        results bit for bit.

    Raises
    ------
    HgadaptError
        For an unknown FMU or variable, an input fed twice, a non-positive step, an
        unknown ordering or loop.
    AlgebraicLoopError
        For a loop of undelayed connections through direct feedthrough (not with
        ``ordering="jacobi"``, which never reads an output after an input was set).
    """

    def __init__(self, fmus, connections, step, record, seed=0, independent=(), chunk_rows=65536,
                 ordering="gauss-seidel", loop=None):
        if not (math.isfinite(step) and step > 0):
            raise HgadaptError(f"communication step must be finite and > 0, got {step!r}")
        self.ordering = check_ordering(ordering)
        self.loop = check_loop(loop)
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
        self.rec_other = rec_other
        self.sets = {n: [c for c in self.connections if Connection.split(c.target)[0] == n] for n in self.fmus}
        if self.ordering == "jacobi":       # every output read before any input is set: no loop to refuse
            self.order = None
            self.reads = {}
            for n in self.fmus:
                self.reads[(n, "pre")] = []
                self.reads[(n, "post")] = sorted(needed[n])
            return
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
                "dependencies but has no direct feedthrough, name those outputs as independent"
                + (" (or use ordering = 'jacobi', which reads every output before it sets any input)"
                   if self.ordering == "gauss-seidel" else
                   " (the initial exchange of 'jacobi-initial-exchange' is ordered as Gauss-Seidel's steps)"))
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

    # ------------------------------------------------------------------- run
    def run(self, stop_time, start_time=0.0, parameters=None, free=True, initialize=True, timing=False,
            progress=None, fields=None):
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
        fields : list of (str, str), optional
            The layout of the result's structured array, as numpy ``(name, dtype)`` pairs:
            ``time`` first, every recorded column (``"?"`` for a Boolean, ``"f8"`` otherwise)
            and, in any order, further fields the caller fills afterwards (zero until then).
            Default: time, then the record's columns.  The C loop writes every row straight
            into this array, allocated once for the whole run, so the run holds its record once.

        Raises
        ------
        KeyboardInterrupt
            Ctrl-C during the steps (honoured between chunks of 4096 steps in the C loop):
            the FMUs are terminated and freed, and the exception's ``run`` attribute is the
            :class:`CosimRun` of the rows recorded so far (report status "interrupted").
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
        stopped = None                     # the KeyboardInterrupt (Ctrl-C, or SIGTERM in the CLI) that ended the run
        messages = []
        seen = {n: 0 for n in self.fmus}
        status_of = {n: 0 for n in self.fmus}
        k = -1
        loop = None
        mode = _choose_loop(self.loop)
        import numpy as np
        dtype = self._dtype(fields)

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
            loop = _Loop(self, n_steps + 1, timing, messages, collect, status_of, progress, mode, dtype)
            try:
                loop_s = loop.run(t0, h, n_steps)
            except KeyboardInterrupt as exc:
                stopped = exc
                t_last = t0 + max(loop.rows - 1, 0) * h
                collect(t_last)
                failure = {"fmu": None, "time": t_last, "status": "interrupted", "function": None,
                           "message": f"interrupted after t = {t_last:.9g} ({max(loop.rows - 1, 0)} steps)",
                           "log": []}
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
        data = loop.result_data(t0, h) if loop is not None else np.zeros(0, dtype=dtype)
        meta = {"step": h, "start_time": t0, "stop_time": stop_time, "seed": self.seed}
        if failure:
            meta["error"] = failure["message"]
        rows = len(data)
        report = {"status": "interrupted" if stopped else "failed" if failure else "ok", "steps": max(rows - 1, 0),
                  "failure": failure, "messages": messages}
        if timing and not failure:
            report["timing"] = {"do_step_s": loop.step_time, "get_set_s": loop.call_time, "loop_s": loop_s}
        out = CosimRun(Result(data, meta), report)
        out.loop = mode
        if stopped is not None:
            stopped.run = out              # what was recorded, for the caller that catches the interrupt
            raise stopped
        return out

    def _dtype(self, fields):
        """The result's dtype: ``fields`` checked against the record, or time and the record's columns."""
        import numpy as np
        own = [("time", "f8")]
        for col, end in self.record.items():
            fmu, var = Connection.split(end)
            own.append((col, "?" if self.fmus[fmu].variables[var].type == "Boolean" else "f8"))
        if fields is None:
            return np.dtype(own)
        dtype = np.dtype(list(fields))
        if dtype.names[0] != "time":
            raise HgadaptError(f"fields: the first must be time, not {dtype.names[0]!r}")
        for col, kind in own:
            if col not in dtype.names or dtype.fields[col][0] != np.dtype(kind):
                raise HgadaptError(f"fields: the recorded column {col!r} needs a field of dtype {np.dtype(kind)}")
        return dtype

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


class _HgIns(ctypes.Structure):
    _fields_ = [("code", ctypes.c_int), ("a", ctypes.c_int), ("b", ctypes.c_int), ("c", ctypes.c_int)]


class _HgCall(ctypes.Structure):
    _fields_ = [("fn", ctypes.c_void_p), ("component", ctypes.c_void_p), ("vr", ctypes.c_void_p),
                ("n", ctypes.c_longlong), ("kind", ctypes.c_int), ("offset", ctypes.c_int), ("fmu", ctypes.c_int),
                ("pad", ctypes.c_int)]


class _HgStep(ctypes.Structure):
    _fields_ = [("fn", ctypes.c_void_p), ("component", ctypes.c_void_p), ("event_handling_needed", ctypes.c_void_p),
                ("terminate_simulation", ctypes.c_void_p), ("early_return", ctypes.c_void_p),
                ("last_successful_time", ctypes.c_void_p), ("version", ctypes.c_int), ("pad", ctypes.c_int)]


class _HgRing(ctypes.Structure):
    _fields_ = [("slot", ctypes.c_int), ("src", ctypes.c_int), ("offset", ctypes.c_int), ("len", ctypes.c_int)]


class _HgRec(ctypes.Structure):
    _fields_ = [("kind", ctypes.c_int), ("src", ctypes.c_int), ("offset", ctypes.c_longlong)]


class _HgLoop(ctypes.Structure):
    """The mirror of ``hg_loop`` in hgadapt/native/c/hg_loop.c (its size is checked when loaded)."""
    _fields_ = ([(name, ctypes.c_void_p) for name in
                 ("body0", "body1", "calls", "rings", "steps", "rec_cols", "V", "R",
                  "NZ", "call_time", "step_time", "rec", "B", "status_of", "BB", "msg_count")]
                + [("t0", ctypes.c_double), ("h", ctypes.c_double)]
                + [(name, ctypes.c_longlong) for name in ("k1", "cap", "nz_len", "stride")]
                + [(name, ctypes.c_int) for name in
                   ("n_body0", "n_body1", "n_calls", "n_rings", "n_fmus", "n_V", "n_R", "n_B", "n_rec",
                    "n_sigma", "timing", "pad")]
                + [(name, ctypes.c_longlong) for name in ("k", "i", "j", "seen")]
                + [(name, ctypes.c_int) for name in ("fail_index", "fail_status", "flags", "checked")])


# Instruction codes, call kinds and return codes of hg_loop.c.
_LOAD, _STORE, _COPY, _NOISE, _CALL = range(5)
_KINDS = {"fmi2GetReal": 0, "fmi2SetReal": 1, "fmi2GetInteger": 2, "fmi2GetBoolean": 3,
          "fmi3GetFloat64": 4, "fmi3SetFloat64": 5, "fmi3GetInt32": 6, "fmi3GetBoolean": 7}
_DONE, _PAUSE, _GROW, _REFILL, _FAIL_CALL, _NONFINITE, _FAIL_STEP = range(7)

_C_LIBRARY = None           # (ctypes library or None, note or None), once per process


def _c_library():
    """The C loop's library, compiled and loaded once per process: (library, None) or (None, why not)."""
    global _C_LIBRARY
    if _C_LIBRARY is None:
        try:
            from ..native.loop_lib import loop_library
            lib = ctypes.CDLL(str(loop_library()))
            lib.hg_loop_check.restype = lib.hg_loop_run.restype = lib.hg_loop_size.restype = ctypes.c_int
            lib.hg_loop_check.argtypes = lib.hg_loop_run.argtypes = [ctypes.POINTER(_HgLoop)]
            if lib.hg_loop_size() != ctypes.sizeof(_HgLoop):
                raise HgadaptError(f"hg_loop.c's structure has {lib.hg_loop_size()} bytes, its mirror "
                                   f"{ctypes.sizeof(_HgLoop)}")
            _C_LIBRARY = (lib, None)
        except (HgadaptError, OSError) as exc:
            _C_LIBRARY = (None, " ".join(str(exc).split()))
    return _C_LIBRARY


def c_loop_available():
    """(True, None) when the C stepping loop compiles and loads here, else (False, the reason)."""
    lib, why = _c_library()
    return lib is not None, why


_NOTED = []


def _fmi3(inst):
    """True for an FMI 3.0 FMU of the loop (its calls and step are the fmi3 ones)."""
    return getattr(inst, "fmi_version", 2) == 3


def _choose_loop(loop):
    """"c" or "python" for a Master's ``loop`` (None: $HGADAPT_LOOP, else C when available).

    Either loop drives FMI 2.0 and FMI 3.0 FMUs (per FMU: a loop may mix them)."""
    import os
    import sys
    if loop is None:
        env = os.environ.get("HGADAPT_LOOP", "").strip()
        if env:
            if env not in LOOPS:
                raise HgadaptError(f"HGADAPT_LOOP = {env!r}: choose one of {', '.join(LOOPS)}")
            loop = env
    if loop == "python":
        return "python"
    ok, why = c_loop_available()
    if ok:
        return "c"
    if loop == "c":
        raise HgadaptError(f"the C stepping loop is not available here ({why}); "
                           "use loop = 'python' or install a C compiler (pip install \"hgadapt[native]\")")
    if not _NOTED:
        _NOTED.append(why)
        print(f"hgadapt: note: the co-simulation master steps in Python (slower), no C loop: {why}", file=sys.stderr)
    return "python"


class _Loop:
    """The stepping loop of one run, prepared once: value buffers, FMI calls, recorder, program.

    Every Real value the loop handles has a slot in one array ``V`` of doubles, laid out per
    FMU: the outputs it reads (those read before its inputs are set first), then the inputs
    it is sent.  Each prepared fmi2GetReal writes straight into the slots of the outputs it
    reads (a contiguous segment), each prepared fmi2SetReal sends a contiguous segment that
    holds the values its inputs receive (gathered from the source slots, noise added), and a
    delayed connection reads from a ring of past source values through a slot of its own.

    One step is a program of instructions (:attr:`bodies`: one for step 0 and one for the
    later steps, the same but for ``jacobi-initial-exchange``): ring loads, copies, noise
    additions, FMI calls, ring stores; then a row is recorded and every FMU stepped.  The
    program runs either in C (``hgadapt/native/c/hg_loop.c``, in chunks: Python allocates the
    recording chunks, draws the noise blocks, collects log messages and reports progress
    between them) or as straight-line Python generated once for it (:attr:`source`).  Both
    make the same FMI calls in the same order with the same values.
    """

    NOISE_BLOCK = 1024          # noise is drawn for this many steps at a time

    def __init__(self, master, total_rows, timing, messages, collect, status_of, progress=None, mode="python",
                 dtype=None):
        import numpy as np
        from time import perf_counter as clock

        from .fmu import message_count

        self.master = master
        self.mode = mode
        self.dtype = dtype if dtype is not None else master._dtype(None)
        self.progress = progress
        self.timing = timing
        fmus = master.fmus
        names_of = list(fmus)
        self.status_of = status_of
        self.step_time = {n: 0.0 for n in fmus}
        self.call_time = {n: 0.0 for n in fmus}
        # ---- slots, per FMU: reads read before its inputs are set, the other reads, its inputs
        slots, index, seg = [], {}, {}
        for n in fmus:
            for phase in ("pre", "post"):
                seg[(n, phase)] = len(slots)
                for v in master.reads[(n, phase)]:
                    index[f"{n}.{v}"] = len(slots)
                    slots.append(f"{n}.{v}")
            seg[(n, "set")] = len(slots)
            for c in master.sets[n]:
                index[c.target] = len(slots)
                slots.append(c.target)
        rings = []                                   # (connection, slot, source slot, initial value)
        for c in master.connections:
            if c.delay:
                sf, sv = Connection.split(c.source)
                try:
                    v0 = float(fmus[sf].get([sv])[0])
                except Exception as exc:
                    raise _Failure(sf, "fmi3GetFloat64" if _fmi3(fmus[sf]) else "fmi2GetReal",
                                   getattr(exc, "status", 3), str(exc)) from None
                rings.append((c, len(slots), index[c.source], v0))
                slots.append(f"{c.source}@-{int(c.delay)}")
        ring_of = {id(c): r for r, (c, *_rest) in enumerate(rings)}
        n_slots = max(len(slots), 1)
        V = (ctypes.c_double * n_slots)()
        self.V = V
        self.slots = slots
        Vn = np.ctypeslib.as_array(V)
        S = memoryview(V).cast("B").cast("d")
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
        self.B = B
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
        # ---- the FMI calls (made once; a program refers to them by index)
        calls, call_index = [], {}                   # (fmu, PreparedCall, start) in order made

        def call(kind, n, names, start):
            key = (kind, n, start, len(names))
            if key not in call_index:
                if kind == "int":
                    buf = (ctypes.c_int * len(names)).from_buffer(B, ctypes.sizeof(ctypes.c_int) * start)
                    pc = fmus[n].prepare_get(names, values=buf)
                else:
                    buf = (ctypes.c_double * len(names)).from_buffer(V, 8 * start)
                    pc = (fmus[n].prepare_set if kind == "set" else fmus[n].prepare_get)(names, values=buf)
                call_index[key] = len(calls)
                calls.append((n, pc, start))
            return call_index[key]

        sigmas = [float(c.noise) for c in master.connections if float(c.noise)]
        noise_of = {id(c): i for i, c in enumerate(c for c in master.connections if float(c.noise))}

        def get(n, phases):
            names = [v for ph in phases for v in master.reads[(n, ph)]]
            return [("call", call("get", n, names, seg[(n, phases[0])]))] if names else []

        def put(n):
            conns = master.sets[n]
            if not conns:
                return []
            start = seg[(n, "set")]
            out = []
            pairs = [(start + i, rings[ring_of[id(c)]][1] if c.delay else index[c.source]) for i, c in enumerate(conns)]
            for dst, src, length in _runs(pairs):
                out.append(("copy", dst, src, length))
            for i, c in enumerate(conns):
                if float(c.noise):
                    out.append(("noise", start + i, noise_of[id(c)]))
            out.append(("call", call("set", n, [Connection.split(c.target)[1] for c in conns], start)))
            return out

        loads = [("load", r) for r in range(len(rings))]
        stores = [("store", r) for r in range(len(rings))]
        flags = [("call", call("int", n, names, start)) for n, names, start in bool_ops]

        def gauss_seidel():
            body = list(loads)
            for n, phase in master.order:
                body += put(n) if phase == "set" else get(n, [phase])
            return body + stores + flags

        def jacobi():
            body = list(loads)
            for n in fmus:
                body += get(n, ["pre", "post"])
            body += flags + stores
            for n in fmus:
                body += put(n)
            return body

        if master.ordering == "gauss-seidel":
            bodies = [gauss_seidel()] * 2
        elif master.ordering == "jacobi":
            bodies = [jacobi()] * 2
        else:
            bodies = [gauss_seidel(), jacobi()]
        self.bodies, self.calls, self.sigmas, self.rings = bodies, calls, sigmas, rings
        self.steppers = names_of
        self._messages, self._collect, self._count = messages, collect, message_count
        self.clock = clock
        self.S = S
        # ---- recorder: chunks of rows
        self.chunk = max(1, min(total_rows, master.chunk_rows))
        self.n_slots, self.n_ints = n_slots, max(n_ints, 1)
        self._buf = None                     # the Python loop's recording chunk, reused
        self.rows = 0                        # rows in self.data
        self._rng = random.Random(master.seed)
        if mode == "c":
            self._prepare_c()
        else:
            self._generate_python(S, Vn, Bn, n_ints, progress)

    # ---- the Python loop: straight-line code generated for the program
    def _generate_python(self, S, Vn, Bn, n_ints, progress):
        from .fmu import message_count
        timing = self.timing
        env = {"S": S, "Vn": Vn, "Bn": Bn, "isfinite": math.isfinite, "_Failure": _Failure,
               "count": message_count}
        tcell = ctypes.c_double()
        env["tcell"] = tcell
        for r, (c, slot, src, v0) in enumerate(self.rings):
            env[f"ring{r}"] = [v0] * int(c.delay)
        for ci, (n, pc, start) in enumerate(self.calls):
            env[f"call{ci}"] = self._timed(pc.call, self.call_time, n) if timing else pc.call

        def emit_body(body):
            lines = []
            emit = lines.append
            for ins in body:
                if ins[0] == "load":
                    c, slot, src, _ = self.rings[ins[1]]
                    emit(f"S[{slot}] = ring{ins[1]}[k % {int(c.delay)}]")
                elif ins[0] == "store":
                    c, slot, src, _ = self.rings[ins[1]]
                    emit(f"ring{ins[1]}[k % {int(c.delay)}] = S[{src}]")
                elif ins[0] == "copy":
                    _, dst, src, length = ins
                    if length == 1:
                        emit(f"S[{dst}] = S[{src}]")
                    else:                            # views made once: a slice copy allocates nothing
                        env[f"to{dst}"], env[f"from{dst}"] = S[dst:dst + length], S[src:src + length]
                        emit(f"to{dst}[:] = from{dst}")
                elif ins[0] == "noise":
                    emit(f"S[{ins[1]}] += nz[j + {ins[2]}]")
                else:
                    ci = ins[1]
                    n, pc, start = self.calls[ci]
                    emit(f"if (r := call{ci}()) > 1: fail({ci}, r)")
                    if pc.function in ("fmi2GetReal", "fmi3GetFloat64"):     # a finite sum: all finite (else look closer)
                        if len(pc.names) == 1:
                            emit(f"if not isfinite(S[{start}]): nonfinite({ci}, {start}, t)")
                        else:
                            env[f"seg{ci}"] = S[start:start + len(pc.names)]
                            emit(f"if not isfinite(sum(seg{ci})): nonfinite({ci}, {start}, t)")
            return lines or ["pass"]

        tail = []
        emit = tail.append
        if self.sigmas:
            emit(f"j += {len(self.sigmas)}")
        emit("if i == cap: rec, recb, i, cap = grow()")
        emit("rec[i] = Vn")
        if n_ints:
            emit("recb[i] = Bn")
        emit("i += 1")
        emit("if k == k1: break")
        emit("tcell.value = t")
        for s, n in enumerate(self.master.fmus):
            fn = self.master.fmus[n].prepare_do_step(self.master.step, tcell)
            env[f"step{s}"] = self._timed(fn, self.step_time, n) if timing else fn
            emit(f"if r := step{s}(): stepped({s}, r, t)")
        emit("if count() != seen: seen = collect_new(t)")
        if progress is not None:                    # a progress bar: every 4096 steps
            env["progress"] = progress
            emit("if not k & 4095: progress(k, k1)")
        env.update(fail=self._fail, nonfinite=self._nonfinite, stepped=self._stepped, grow=self._grow,
                   refill=self._refill, collect_new=self._collect_new)
        bound = sorted(name for name in env if not name.startswith("_"))   # passed as locals: fastest lookup
        pad = "            "
        lines = [f"def steps(k1, t0, h, rec, recb, i, cap, nz, j, *, {', '.join(f'{b}={b}' for b in bound)}):",
                 "    seen = count()",
                 "    k = -1",
                 "    try:",
                 "        for k in range(k1 + 1):",
                 pad + "t = t0 + k * h"]
        if self.sigmas:
            lines += [pad + f"if j == {len(self.sigmas) * self.NOISE_BLOCK}:",
                      pad + "    nz = refill(); j = 0"]
        first, later = self.bodies
        if first is later:
            lines += [pad + line for line in emit_body(first)]
        else:
            lines += [pad + "if k:"] + [pad + "    " + line for line in emit_body(later)]
            lines += [pad + "else:"] + [pad + "    " + line for line in emit_body(first)]
        lines += [pad + line for line in tail]
        lines += ["    except (_Failure, KeyboardInterrupt) as f:",
                  "        f.step, f.rows = k, i",
                  "        raise",
                  "    return rec, recb, i"]
        self.source = "\n".join(lines) + "\n"
        code = compile(self.source, "<hgadapt.cosim.master step loop>", "exec")
        exec(code, env)
        self._steps = env["steps"]

    # ---- the C loop: the same program, as hg_loop.c's structures
    def _prepare_c(self):
        import numpy as np

        from .fmu import message_counter_address
        lib, _ = _c_library()
        self.lib = lib
        fmus = self.master.fmus
        names = list(fmus)
        keep = []                                    # every buffer the structure points into

        def arr(ctype, items):
            a = (ctype * max(len(items), 1))(*items)
            keep.append(a)
            return ctypes.addressof(a)

        def body(instructions):
            out = []
            for ins in instructions:
                code = {"load": _LOAD, "store": _STORE, "copy": _COPY, "noise": _NOISE, "call": _CALL}[ins[0]]
                args = list(ins[1:]) + [0] * (4 - len(ins))
                out.append(_HgIns(code, *args))
            return out, len(out)

        L = _HgLoop()
        b0, L.n_body0 = body(self.bodies[0])
        b1, L.n_body1 = body(self.bodies[1])
        L.body0, L.body1 = arr(_HgIns, b0), arr(_HgIns, b1)
        calls = []
        for n, pc, start in self.calls:
            calls.append(_HgCall(fmus[n].function_address(pc.function), fmus[n].component_address,
                                 ctypes.addressof(pc.vr), len(pc.names), _KINDS[pc.function], start,
                                 names.index(n), 0))
        L.calls, L.n_calls = arr(_HgCall, calls), len(calls)
        offsets, rings = 0, []
        for c, slot, src, v0 in self.rings:
            rings.append(_HgRing(slot, src, offsets, int(c.delay)))
            offsets += int(c.delay)
        R = (ctypes.c_double * max(offsets, 1))()
        for (c, slot, src, v0), ring in zip(self.rings, rings):
            for q in range(ring.len):
                R[ring.offset + q] = v0
        keep.append(R)
        L.rings, L.n_rings, L.R, L.n_R = arr(_HgRing, rings), len(rings), ctypes.addressof(R), max(offsets, 1)
        steps = []
        for n in names:
            inst = fmus[n]
            if _fmi3(inst):                                 # fmi3DoStep writes its outputs into the FMU's cells
                inst.new_step_outputs()                       # new cells, as prepare_do_step makes them
                cells = [ctypes.addressof(c) for c in inst.step_outputs]
                steps.append(_HgStep(inst.function_address("fmi3DoStep"), inst.component_address, *cells, 3, 0))
            else:
                steps.append(_HgStep(inst.function_address("fmi2DoStep"), inst.component_address, None, None, None,
                                     None, 2, 0))
        L.steps = arr(_HgStep, steps)
        keep.append([fmus[n].step_outputs for n in names if _fmi3(fmus[n])])
        L.n_fmus = len(names)
        dtype = self.dtype
        recs = [_HgRec(3, 0, dtype.fields["time"][1])]
        for col in self.master.record:
            offset = dtype.fields[col][1]
            if col in self.int_cols:
                j, typ = self.int_cols[col]
                recs.append(_HgRec(1 if typ == "Boolean" else 2, j, offset))
            else:
                recs.append(_HgRec(0, self.real_cols[col], offset))
        L.rec_cols, L.n_rec = arr(_HgRec, recs), len(recs)
        L.stride = dtype.itemsize
        L.V, L.n_V = ctypes.addressof(self.V), len(self.V)
        L.B, L.n_B = ctypes.addressof(self.B), len(self.B)
        self.BB = (ctypes.c_bool * len(self.B))()           # what fmi3GetBoolean reads (copied into B)
        L.BB = ctypes.addressof(self.BB)
        self.NZ = (ctypes.c_double * max(len(self.sigmas) * self.NOISE_BLOCK, 1))()
        L.NZ, L.n_sigma = ctypes.addressof(self.NZ), len(self.sigmas)
        L.nz_len = len(self.sigmas) * self.NOISE_BLOCK
        self.status_c = (ctypes.c_int * len(names))()
        self.call_c = (ctypes.c_double * len(names))()
        self.step_c = (ctypes.c_double * len(names))()
        L.status_of = ctypes.addressof(self.status_c)
        L.call_time, L.step_time = ctypes.addressof(self.call_c), ctypes.addressof(self.step_c)
        L.timing = int(bool(self.timing))
        L.msg_count = message_counter_address()
        self._keep, self.L = keep, L
        self._np = np

    def _run_c(self, t0, h, n_steps):
        np, L, lib = self._np, self.L, self.lib
        L.t0, L.h, L.k1 = t0, h, n_steps
        self.data = np.zeros(n_steps + 1, dtype=self.dtype)       # every row of the run, filled by C
        L.k, L.i, L.cap, L.rec = 0, 0, len(self.data), self.data.ctypes.data
        L.j = L.nz_len
        L.seen = self._count()
        names = list(self.master.fmus)
        problem = lib.hg_loop_check(ctypes.byref(L))
        if problem:
            raise HgadaptError(f"the C loop refused its program (hg_loop_check code {problem}): "
                               "run with loop='python' and report this")
        try:
            while True:
                code = lib.hg_loop_run(ctypes.byref(L))
                if code == _DONE:
                    return int(L.i)
                if code == _PAUSE:
                    k = int(L.k) - 1
                    if L.flags & 1:
                        L.seen = self._collect_new(t0 + k * h)
                    if L.flags & 2 and self.progress is not None:
                        self.progress(k, n_steps)
                elif code == _REFILL:
                    self.NZ[:] = self._refill()
                    L.j = 0
                else:
                    k = int(L.k)
                    t = t0 + k * h
                    try:
                        if code == _FAIL_CALL:
                            self._fail(L.fail_index, L.fail_status)
                        elif code == _NONFINITE:
                            self._nonfinite(L.fail_index, self.calls[L.fail_index][2], t)
                        elif code == _FAIL_STEP:
                            self._stepped(L.fail_index, L.fail_status, t)
                        raise HgadaptError(f"the C loop stopped with code {code} at step {k}")
                    except _Failure as f:
                        f.step, f.rows = k, int(L.i)
                        raise
        finally:
            for s, n in enumerate(names):
                self.status_of[n] = max(self.status_of[n], self.status_c[s])
                self.call_time[n] += self.call_c[s]
                self.step_time[n] += self.step_c[s]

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
        n, pc, _ = self.calls[ci]
        raise _Failure(n, pc.function, res, f"{n}: {pc.function} returned {_status_name(res)}")

    def _nonfinite(self, ci, start, t):
        n, pc, _ = self.calls[ci]
        for i, x in enumerate(self.S[start:start + len(pc.names)]):
            if not math.isfinite(x):
                raise _Failure(n, pc.function, None,
                               f"output {self.slots[start + i]} turned non-finite ({x}) at t = {t:.9g}")

    def _stepped(self, s, res, t):
        n = self.steppers[s]
        self.status_of[n] = max(self.status_of[n], res)
        if res > 1:
            fn = "fmi3DoStep" if _fmi3(self.master.fmus[n]) else "fmi2DoStep"
            raise _Failure(n, fn, res, f"{n}: {fn}(t = {t:.9g}, h = {self.master.step:g}) returned {_status_name(res)}")

    def _grow(self):
        """The chunk to record into: the full one moved into the run's array first (the first: made)."""
        import numpy as np
        if self._buf is None:
            self._buf = (np.empty((self.chunk, self.n_slots)), np.empty((self.chunk, self.n_ints), dtype=np.intc))
        else:
            self._flush(self.chunk)
        return self._buf[0], self._buf[1], 0, self.chunk

    def _flush(self, n):
        """Move the chunk's first ``n`` rows into :attr:`data` (the recorded columns only), after its rows."""
        import numpy as np
        if not n or self._buf is None:
            return
        real, ints = self._buf[0][:n], self._buf[1][:n]
        a, b = self.rows, self.rows + n
        out = self.data[a:b]
        out["time"] = self._t0 + np.arange(a, b) * self._h
        for col in self.master.record:
            if col in self.int_cols:
                j, typ = self.int_cols[col]
                out[col] = ints[:, j] != 0 if typ == "Boolean" else ints[:, j].astype(float)
            else:
                out[col] = real[:, self.real_cols[col]]
        self.rows = b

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
        if self.mode == "c":
            try:
                self.rows = self._run_c(t0, h, n_steps)
            except (_Failure, KeyboardInterrupt):
                self.rows = int(self.L.i)        # the rows the C loop wrote before it handed back
                raise
            return self.clock() - start
        import numpy as np
        # Every row of the run in one array, as the C loop's (pages untouched stay unallocated);
        # the rows go there one chunk at a time, so the run holds its record once.
        self.data = np.zeros(n_steps + 1, dtype=self.dtype)
        self._t0, self._h = t0, h
        try:
            _, _, i = self._steps(n_steps, t0, h, None, None, 0, 0, [], len(self.sigmas) * self.NOISE_BLOCK)
        except (_Failure, KeyboardInterrupt) as f:
            self._flush(getattr(f, "rows", 0))
            raise
        self._flush(i)
        return self.clock() - start

    def result_data(self, t0, h):
        """The recorded rows as a structured array of :attr:`dtype` (time, the record, the caller's fields):
        a view of the first :attr:`rows` rows of the run's array, which both loops fill as they go."""
        import numpy as np
        data = getattr(self, "data", None)
        return data[:self.rows] if data is not None else np.zeros(0, dtype=self.dtype)
