"""The standard loop: controller, plant and reference FMUs of one design, wired and run by the master.

    controller.u  ->  plant.u            (delay d steps, default 0)
    plant.y       ->  controller.y       (additive measurement noise, seeded)
    reference.yr, yr_d1 .. yr_dn  ->  controller.yr, ...
    plant.y_d1 .. y_d(n-1)  ->  controller.y_d1 ...   (state feedback only)

The communication step is the sampling period T (the controller samples at
every step).  The plant may be a third-party co-simulation FMU, given a mapping
of its variable names to y, u (and y_d1 .. for state feedback).

:class:`LoopSpec` is one run, plain data (what a sweep sends to a worker);
:func:`run_loop` runs it and returns the :class:`~hgadapt.cosim.master.CosimRun`
with the result in the core's field names (``time, y, yr, e, u, v,
theta_hat_*, e_1.., e_hat_*, v_saturated, phi_saturated``) and its metrics.
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, field

from ..errors import HgadaptError
from ..fmu.build import NATIVE_KINDS, build_target
from ..targets import (KINDS, RUNTIMES, carried_code_id, current_code_id, example_of, fmu_file_name,
                       is_design_file, resolve)
from .fmu import FMUInstance
from .master import Connection, Master

__all__ = ["LoopSpec", "run_loop", "ensure_fmus", "FMUPool", "loop_metrics", "METRIC_KEYS", "example_of",
           "state_feedback_solution", "true_theta", "spec_metrics", "check_times", "MAX_STEPS"]

MAX_STEPS = 1_000_000
"""The most communication steps one run may take (stop / T): the recorded rows are kept in memory."""


def check_times(T, stop):
    """The stop time actually used and the number of steps, for a sampling period T and a stop time.

    Returns ``(stop_used, steps, note)``: ``note`` is None, or says which stop time is used
    when ``stop`` is not a whole number of T (it is rounded to the nearest one).

    Raises
    ------
    HgadaptError
        For a T or stop that is not finite and > 0, no step at all (T > stop), or more
        than :data:`MAX_STEPS` steps.
    """
    T, stop = float(T), float(stop)
    if not (math.isfinite(T) and T > 0):
        raise HgadaptError(f"T = {T:g}: the sampling period must be finite and > 0 (seconds)")
    if not (math.isfinite(stop) and stop > 0):
        raise HgadaptError(f"stop = {stop:g}: the stop time must be finite and > 0 (seconds)")
    ratio = stop / T
    steps = round(ratio) if math.isfinite(ratio) else math.inf
    if steps < 1:
        raise HgadaptError(f"T = {T:g} with stop = {stop:g}: not one step; T must be <= stop")
    if steps > MAX_STEPS:
        raise HgadaptError(f"stop / T = {ratio:.4g} steps: at most {MAX_STEPS:,} steps per run "
                           "(the rows are kept in memory); use a larger T or a shorter stop")
    used = steps * T
    note = None
    if abs(used - stop) > 1e-9 * max(1.0, stop):
        note = f"stop = {stop:g} is not a whole number of T = {T:g}: running {steps} steps, to t = {used:.9g}"
    return used, steps, note


@dataclass
class LoopSpec:
    """One closed-loop co-simulation.

    Attributes
    ----------
    target : str
        ``example1`` .. ``example3`` or a design file (its FMUs are built when missing).
    fmu_dir : str
        Where the FMUs are (and are built).
    epsilon, T : float
        Observer epsilon and sampling period = communication step (s). None: the
        design's epsilon and the FMU's default step.
    stop : float or None
        Stop time (s); None: the FMU's default.
    method : str
        Observer discretization.
    delay : int
        Steps of computation delay on controller.u -> plant.u.
    noise : float
        Standard deviation of the measurement noise on y.
    seed : int
    y0 : float
        Initial plant output (our plant FMUs start at rest there).
    mode : {"output", "state"}
    controller, plant, reference : dict
        Further FMU parameters (for instance ``theta_hat0_1``, ``theta``).
    plant_fmu : dict or None
        A third-party plant: ``path``, ``y``, ``u``, optional ``y_d`` (list), ``parameters``,
        ``y_depends_on_u`` (default: what its ModelStructure says; false declares y and
        y_d independent of u at the same instant, as for any plant of relative degree >= 1).
    reference_fmu : dict or None
        A third-party reference: ``path``, ``yr`` (its names for y_r, y_r', ..., y_r^(n),
        n + 1 of them), optional ``parameters`` (then ``reference`` must be empty).
    observer_start : {"zero", "consistent"}
        ``zero``: the observer starts at e_hat(0) = 0 (it peaks when e(0) != 0);
        ``consistent``: at the true initial error of our plant FMU started at rest at
        y0 (:func:`hgadapt.simulate.consistent_q0`), which removes the peaking.  Not
        for a third-party plant (its initial state is not known here).
    runtime : {"python", "native"}
        Which FMUs run: the pythonfmu ones or the native C ones (``*_native.fmu``; a kind
        with no native FMU yet runs its Python one).
    record : {"full", "minimal"}
        ``full``: every signal, the true errors e_2.. and all flags; ``minimal`` (what a
        sweep's metrics need, and faster: no Boolean reads): y, yr, u, v, theta_hat;
        ``v_saturated`` is then |v| = S (v sits exactly at +-S when saturated).
    """

    target: str = "example3"
    fmu_dir: str = "build"
    epsilon: float = None
    T: float = None
    stop: float = None
    method: str = "forward_euler"
    delay: int = 0
    noise: float = 0.0
    seed: int = 0
    y0: float = 0.0
    mode: str = "output"
    controller: dict = field(default_factory=dict)
    plant: dict = field(default_factory=dict)
    reference: dict = field(default_factory=dict)
    plant_fmu: dict = None
    reference_fmu: dict = None
    record: str = "full"
    observer_start: str = "zero"
    runtime: str = "python"

    def to_dict(self):
        return asdict(self)


def _names(target):
    """The FMU name of a target (the FMUs are ``<kind>_<name>.fmu``)."""
    return resolve(target, load=example_of)[1]


def _built_by_this_version(path):
    """True when the FMU at ``path`` carries the code this process runs (its code id)."""
    return carried_code_id(path) == current_code_id()


def ensure_fmus(target, fmu_dir="build", runtime="python"):
    """Paths of the controller, plant and reference FMUs of ``target``, built when missing or stale.

    An FMU counts as stale when it carries other code than this process runs (its
    code id: a hash of the hgadapt package it was built from).  With
    ``runtime = "native"`` the kinds that have a native FMU use it.
    """
    if runtime not in RUNTIMES:
        raise HgadaptError(f"runtime must be one of {', '.join(RUNTIMES)}, got {runtime!r}")
    name = _names(target)
    runtimes = {k: ("native" if runtime == "native" and k in NATIVE_KINDS else "python") for k in KINDS}
    paths = {k: os.path.join(fmu_dir, fmu_file_name(name, k, rt)) for k, rt in runtimes.items()}
    stale = {}
    for kind, path in paths.items():
        if not (os.path.isfile(path) and _built_by_this_version(path)):
            stale.setdefault(runtimes[kind], []).append(kind)
    for rt, kinds in stale.items():
        build_target(target, fmu_dir, kinds=kinds, validate=False, runtime=rt)
    return paths


class FMUPool:
    """FMU instances kept per process and reused with ``fmi2Reset`` (fmpy's advice for sweeps)."""

    def __init__(self):
        self.free = {}      # path -> instances ready for reuse
        self.unzip = {}     # path -> the folder it was extracted to (extract once per process)

    def acquire(self, path, name):
        """A fresh-state instance of the FMU at ``path``: a pooled one after fmi2Reset, or a new one."""
        stack = self.free.get(path)
        while stack:
            inst = stack.pop()
            try:
                inst.reset()
                return inst
            except Exception:
                inst.broken = True
        inst = FMUInstance(path, name, unzip_dir=self.unzip.get(path))
        self.unzip[path] = inst.unzip_dir
        return inst

    def release(self, path, inst):
        if inst.broken or inst.freed:
            return
        self.free.setdefault(path, []).append(inst)


def _controller_params(spec, n):
    prm = {"sampling_period": 0.0, "observer_method": spec.method, "state_feedback": spec.mode == "state"}
    prm["allow_unstable_observer"] = True       # the sweep maps the forward-Euler limit: run beyond it
    if spec.epsilon is not None:
        prm["epsilon"] = float(spec.epsilon)
    if spec.observer_start == "consistent":
        if spec.reference_fmu:
            raise HgadaptError("observer_start = 'consistent' needs hgadapt's own reference FMU "
                               "(the initial error is computed from the design's reference); set e_hat0_* instead")
        if spec.plant_fmu:
            raise HgadaptError("observer_start = 'consistent' needs hgadapt's own plant FMU "
                               "(the initial state of a third-party plant is not known); set e_hat0_* instead")
        from ..simulate import initial_error
        ex = example_of(spec.target)
        e0 = initial_error(n, ex.plant.m, ex.physical, ex.reference, ex.physical.initial_state(float(spec.y0)),
                           params=spec.plant)
        prm.update({f"e_hat0_{i + 1}": float(v) for i, v in enumerate(e0)})
    elif spec.observer_start != "zero":
        raise HgadaptError(f"observer_start must be 'zero' or 'consistent', got {spec.observer_start!r}")
    prm.update(spec.controller)
    return prm


def _check_names(inst, values, what):
    """Refuse, before running, a parameter the FMU does not have or cannot take (an output)."""
    for name in values:
        var = inst.variables.get(name)
        if var is None or var.causality in ("output", "independent"):
            known = sorted(v.name for v in inst.variables.values() if v.causality == "parameter")
            why = "has no variable" if var is None else "cannot set the output"
            raise HgadaptError(f"{what}: {os.path.basename(inst.path)} {why} {name!r}; "
                               f"its parameters: {', '.join(known) or 'none'}")


def run_loop(spec, pool=None, timing=False, progress=None):
    """Run one :class:`LoopSpec`; returns ``(CosimRun, info)``.

    ``info`` has ``n``, ``p``, ``T`` (the sampling period = communication step),
    ``stop`` (the one used: a whole number of T), ``note`` (None, or what was
    rounded) and ``paths`` (the three FMUs that ran, a third-party plant's
    included).  Failures of the run are in the CosimRun's report, not raised; bad
    specifications (see :func:`check_times`, unknown FMU parameters) raise
    HgadaptError.  ``progress(k, steps)``, when given, is called every few
    thousand steps.
    """
    if spec.mode not in ("output", "state"):
        raise HgadaptError(f"mode must be 'output' or 'state', got {spec.mode!r}")
    paths = ensure_fmus(spec.target, spec.fmu_dir, spec.runtime)
    own = pool is None
    pool = pool or FMUPool()
    ctrl = pool.acquire(paths["controller"], "controller")
    n = len([v for v in ctrl.vr if v.startswith("yr")]) - 1
    p = len([v for v in ctrl.vr if v.startswith("theta_hat_")])
    T = float(spec.T) if spec.T is not None else float(ctrl.md.defaultExperiment.stepSize)
    stop = float(spec.stop) if spec.stop is not None else float(ctrl.md.defaultExperiment.stopTime)
    try:
        stop, _, note = check_times(T, stop)
    except HgadaptError:
        ctrl.free()
        raise
    third = spec.plant_fmu
    if third:
        plant_path = third["path"]
        try:
            plant = pool.acquire(plant_path, "plant")
        except Exception as exc:          # a file that is no usable FMU is bad input, not a failed run
            ctrl.free()
            raise HgadaptError(f"[plant_fmu] path {plant_path}: cannot load the FMU "
                               f"({type(exc).__name__}: {exc})") from exc
        y_name, u_name = third["y"], third["u"]
        yd_names = list(third.get("y_d", []))
        plant_params = dict(third.get("parameters", {}))
    else:
        plant_path = paths["plant"]
        plant = pool.acquire(plant_path, "plant")
        y_name, u_name = "y", "u"
        yd_names = [f"y_d{k}" for k in range(1, n) if f"y_d{k}" in plant.vr]
        plant_params = {"y0": float(spec.y0)}
        plant_params.update(spec.plant)
    yr_names = ["yr"] + [f"yr_d{k}" for k in range(1, n + 1)]
    ref_names, ref_params, ref_path = list(yr_names), dict(spec.reference), paths["reference"]
    third_ref = spec.reference_fmu
    if third_ref:
        ref_path, ref_names = third_ref["path"], list(third_ref.get("yr", []))
        if len(ref_names) != n + 1:
            for inst in (ctrl, plant):
                inst.free()
            raise HgadaptError(f"[reference_fmu] yr names {ref_names}: the controller takes y_r and {n} derivatives, "
                               f"so give {n + 1} names")
        if spec.reference:
            for inst in (ctrl, plant):
                inst.free()
            raise HgadaptError("give the third-party reference's parameters in [reference_fmu] parameters, "
                               "not in reference")
        ref_params = dict(third_ref.get("parameters", {}))
        try:
            ref = pool.acquire(ref_path, "reference")
        except Exception as exc:          # a file that is no usable FMU is bad input, not a failed run
            for inst in (ctrl, plant):
                inst.free()
            raise HgadaptError(f"[reference_fmu] path {ref_path}: cannot load the FMU "
                               f"({type(exc).__name__}: {exc})") from exc
        unknown = [nm for nm in ref_names if nm not in ref.vr]
        if unknown:
            for inst in (ctrl, plant, ref):
                inst.free()
            raise HgadaptError(f"[reference_fmu] {os.path.basename(ref_path)} has no variable "
                               f"{', '.join(repr(nm) for nm in unknown)}")
    else:
        ref = pool.acquire(ref_path, "reference")
    fmus = {"controller": ctrl, "plant": plant, "reference": ref}
    conns = [Connection(f"plant.{y_name}", "controller.y", noise=float(spec.noise)),
             Connection("controller.u", f"plant.{u_name}", delay=int(spec.delay))]
    conns += [Connection(f"reference.{rn}", f"controller.{nm}") for rn, nm in zip(ref_names, yr_names)]
    if spec.mode == "state":
        if len(yd_names) < n - 1:
            raise HgadaptError(f"state feedback needs y_d1 .. y_d{n - 1} from the plant; it offers {yd_names}")
        conns += [Connection(f"plant.{nm}", f"controller.y_d{k}") for k, nm in enumerate(yd_names, start=1)]
    if spec.record not in ("full", "minimal"):
        raise HgadaptError(f"record must be 'full' or 'minimal', got {spec.record!r}")
    full = spec.record == "full"
    record = {"y": f"plant.{y_name}", "yr": f"reference.{ref_names[0]}", "u": "controller.u", "v": "controller.v"}
    record.update({f"theta_hat_{i + 1}": f"controller.theta_hat_{i + 1}" for i in range(p)})
    if full:
        record.update({f"e_hat_{i + 1}": f"controller.e_hat_{i + 1}" for i in range(n)})
        record.update({nm: f"reference.{rn}" for rn, nm in zip(ref_names[1:], yr_names[1:])})
        record.update({f"y_d{k}": f"plant.{nm}" for k, nm in enumerate(yd_names, start=1)})
        record.update({"y_measured": "controller.y"})
        for flag in ("v_saturated", "phi_saturated", "projecting", "measurement_invalid"):
            record[flag] = f"controller.{flag}"
    params = {"controller": _controller_params(spec, n), "plant": plant_params, "reference": ref_params}
    try:
        _check_names(ctrl, params["controller"], "controller parameter")
        _check_names(plant, plant_params, "plant parameter")
        _check_names(ref, params["reference"], "reference parameter")
        independent = ()
        if third and third.get("y_depends_on_u") is False:
            independent = [f"plant.{y_name}"] + [f"plant.{nm}" for nm in yd_names]
        master = Master(fmus, conns, T, record, seed=spec.seed, independent=independent)
        run = master.run(stop, parameters=params, free=own, timing=timing, progress=progress)
    except Exception:
        for inst in fmus.values():
            try:
                inst.free()
            except Exception:
                pass
        raise
    if not own:
        for path, inst in ((paths["controller"], ctrl), (plant_path, plant), (ref_path, ref)):
            pool.release(path, inst)
    S = float(params["controller"].get("S", ctrl.variables["S"].start))
    run.result = _with_errors(run.result, n, len(yd_names) if full else 0, S)
    run.result.meta.update({"spec": spec.to_dict(), "T": T, "epsilon": params["controller"].get("epsilon")})
    info = {"n": n, "p": p, "T": T, "stop": stop, "note": note,
            "paths": dict(paths, plant=plant_path, reference=ref_path)}
    return run, info


def _with_errors(result, n, n_yd, S):
    """Add e = y - yr, the true errors e_1 .. e_n (where the plant gives y's derivatives), v_saturated."""
    import numpy as np

    from ..result import Result
    d = result.data
    cols = {k: d[k] for k in d.dtype.names}
    cols["e"] = d["y"] - d["yr"]
    cols["e_1"] = cols["e"]
    for k in range(1, min(n, n_yd + 1)):
        cols[f"e_{k + 1}"] = d[f"y_d{k}"] - d[f"yr_d{k}"]
    if "v_saturated" not in cols:
        cols["v_saturated"] = np.abs(d["v"]) >= S * (1.0 - 1e-12)
    order = ["time", "y", "yr", "e", "u", "v"] + [c for c in cols if c.startswith("theta_hat_")]
    order += [f"e_{i + 1}" for i in range(n) if f"e_{i + 1}" in cols]
    order += [c for c in cols if c not in order]
    return Result.from_columns({k: np.asarray(cols[k]) for k in order}, result.meta)


METRIC_KEYS = ("diverged", "rms_e", "max_e", "peak_u", "peak_v", "saturated_time", "saturated_fraction",
               "theta_error_final", "sf_distance_y", "sf_distance_theta")

SATURATED_DIVERGED = 0.5
"""A run whose v is saturated more than this fraction of the time after the transient counts as diverged."""


def loop_metrics(result, theta, T, transient, sf=None, divergence=None, saturated_diverged=SATURATED_DIVERGED):
    """The sweep's metrics of one run (keys :data:`METRIC_KEYS`).

    Parameters
    ----------
    result : Result
        A co-simulation (or simulation) result with the core's field names.
    theta : sequence of float
        True parameters.
    T : float
        Sampling period (the time each saturated sample counts).
    transient : float
        Tracking errors are measured on t >= transient.
    sf : Result, optional
        The continuous-time state-feedback solution (Theorem 2's benchmark); the
        distances are max |y - y_sf| and max ||theta_hat - theta_hat_sf|| over the run.
    divergence : float, optional
        A run diverged when it failed, or when |e| exceeds this after the transient;
        default 1 + 10 max|y_r| (ten times the reference's size, plus one).
    saturated_diverged : float
        A run also diverged when v is saturated more than this fraction of the time
        after the transient (a saturated limit cycle; default 0.5).

    Returns
    -------
    dict
        ``diverged`` (bool), ``rms_e`` and ``max_e`` (after the transient), ``peak_u``,
        ``peak_v``, ``saturated_time`` (s with |psi| > S), ``saturated_fraction`` (the
        fraction of the rows after the transient with v saturated), ``theta_error_final``
        (Euclidean, at the last row), ``sf_distance_y``, ``sf_distance_theta``
        (None without ``sf``).  Values are NaN where the run has no rows.
    """
    import numpy as np
    d = result.data
    out = dict.fromkeys(METRIC_KEYS, math.nan)
    out["diverged"] = bool(result.failed)
    if len(d) == 0:
        out["diverged"] = True
        return out
    t = d["time"]
    late = t >= transient - 1e-12
    e = d["e"][late]
    if e.size:
        out["rms_e"] = float(np.sqrt(np.mean(e ** 2)))
        out["max_e"] = float(np.max(np.abs(e)))
    out["peak_u"] = float(np.max(np.abs(d["u"])))
    out["peak_v"] = float(np.max(np.abs(d["v"])))
    out["saturated_time"] = float(np.count_nonzero(d["v_saturated"]) * T)
    if e.size:
        out["saturated_fraction"] = float(np.count_nonzero(d["v_saturated"][late]) / e.size)
    p = len(theta)
    th = np.array([d[f"theta_hat_{i + 1}"][-1] for i in range(p)])
    out["theta_error_final"] = float(np.linalg.norm(th - np.asarray(theta, dtype=float)))
    if sf is not None:
        ys = np.interp(t, sf.time, sf["y"])
        out["sf_distance_y"] = float(np.max(np.abs(d["y"] - ys)))
        dth = np.zeros_like(t)
        for i in range(p):
            dth += (d[f"theta_hat_{i + 1}"] - np.interp(t, sf.time, sf[f"theta_hat_{i + 1}"])) ** 2
        out["sf_distance_theta"] = float(np.sqrt(np.max(dth)))
    else:
        out["sf_distance_y"] = out["sf_distance_theta"] = None
    if divergence is None:
        divergence = 1.0 + 10.0 * float(np.max(np.abs(d["yr"])))
    if not out["diverged"] and not (math.isfinite(out["max_e"]) and out["max_e"] <= divergence):
        out["diverged"] = True
    if not out["diverged"] and out["saturated_fraction"] > saturated_diverged:
        out["diverged"] = True
    return out


_SF_CACHE = {}
SF_TIME_LIMIT = 20.0
"""Seconds the state-feedback benchmark may take; past that it is abandoned (its distances are None)."""


class _OutOfTime(BaseException):
    """Raised from inside the solver's right-hand side: a BaseException, so that it ends solve_ivp."""


class _Deadline:
    """A physical plant whose functions raise once the wall-clock deadline has passed."""

    def __init__(self, physical, seconds):
        import time
        self._physical, self._clock = physical, time.monotonic
        self._deadline = time.monotonic() + seconds

    def __getattr__(self, name):
        return getattr(self._physical, name)

    def _check(self):
        if self._clock() > self._deadline:
            raise _OutOfTime

    def rhs(self, *args):
        self._check()
        return self._physical.rhs(*args)

    def io_state(self, *args):
        self._check()
        return self._physical.io_state(*args)


def state_feedback_solution(target, y0, params, stop, time_limit=None):
    """The continuous-time state-feedback solution (Theorem 2's benchmark), cached per process.

    None when it fails or takes more than ``time_limit`` seconds (default :data:`SF_TIME_LIMIT`).
    """
    key = (target, y0, tuple(sorted(params.items())), stop)
    if key not in _SF_CACHE:
        from ..simulate import simulate
        ex = example_of(target)
        prm = dict(ex.physical.params)
        prm.update(params)
        d = ex.design()
        limit = SF_TIME_LIMIT if time_limit is None else float(time_limit)
        try:
            res = simulate(d, _Deadline(ex.physical, limit), ex.theta, ex.reference, t_end=stop, mode="state",
                           y0=y0, params=prm)
            _SF_CACHE[key] = None if res.failed else res
        except (Exception, _OutOfTime):
            _SF_CACHE[key] = None
    return _SF_CACHE[key]


def true_theta(target, params):
    """The true parameters (input-output form) of the target with the plant parameters ``params``."""
    ex = example_of(target)
    if params and not is_design_file(target):
        from ..examples import get_example
        try:
            return list(get_example(target, **params).theta)
        except TypeError:
            pass
    return list(ex.theta)


def spec_metrics(spec, result, info, transient):
    """:func:`loop_metrics` of one LoopSpec's run: with its target's true theta and state-feedback benchmark.

    For a third-party plant neither is known: theta is NaN and the distances are None.
    """
    if spec.plant_fmu or spec.reference_fmu or len(result) == 0:    # nothing to compare with the benchmark
        theta = [math.nan] * info["p"] if spec.plant_fmu else true_theta(spec.target, spec.plant)
        return loop_metrics(result, theta, info["T"], transient)
    sf = state_feedback_solution(spec.target, spec.y0, spec.plant, info["stop"])
    return loop_metrics(result, true_theta(spec.target, spec.plant), info["T"], transient, sf)
