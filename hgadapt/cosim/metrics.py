"""The metrics of one closed-loop run, and the continuous-time state-feedback benchmark.

:func:`loop_metrics` turns a result (core field names) into the sweep's metrics
(:data:`METRIC_KEYS`); :func:`state_feedback_solution` is Theorem 2's benchmark, the
continuous-time state-feedback solution, bounded in time and cached per process;
:func:`spec_metrics` applies both to one :class:`~hgadapt.cosim.loop_spec.LoopSpec`'s run.
"""

from __future__ import annotations

import math

from ..targets import example_of, is_design_file

__all__ = ["loop_metrics", "initial_error_check", "METRIC_KEYS", "SATURATED_DIVERGED", "state_feedback_solution", "true_theta",
           "spec_metrics", "SF_TIME_LIMIT"]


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


_DESIGNS = {}
_SF_FOLDER = [None]


def _design_of(target):
    """The target's design, computed once per process (the benchmark of every group uses it)."""
    if target not in _DESIGNS:
        _DESIGNS[target] = example_of(target).design()
    return _DESIGNS[target]


def sf_key(target, y0, params, stop):
    """What the state-feedback benchmark depends on: (target, y0, sorted plant parameters, stop)."""
    return (target, float(y0), tuple(sorted((k, float(v)) for k, v in params.items())), float(stop))


def sf_file(folder, key):
    """The file (without suffix) that holds the benchmark of ``key`` in a sweep's ``folder``."""
    import hashlib
    import json
    import os
    text = json.dumps([key[0], repr(key[1]), [[k, repr(v)] for k, v in key[2]], repr(key[3])])
    return os.path.join(folder, "sf_" + hashlib.sha1(text.encode()).hexdigest()[:16])


def use_benchmark_folder(folder):
    """Look for state-feedback benchmarks in ``folder`` (a sweep's, see :func:`store_state_feedback`) first."""
    _SF_FOLDER[0] = folder


def _load(folder, key):
    import os

    import numpy as np

    from ..result import Result
    base = sf_file(folder, key)
    if os.path.isfile(base + ".none"):
        return True, None
    try:
        data = np.load(base + ".npy", allow_pickle=False)
    except (OSError, ValueError):
        return False, None
    return True, Result(data, {"benchmark": "state feedback", "key": list(key[:2]) + [list(key[2]), key[3]]})


def store_state_feedback(folder, key):
    """The benchmark of ``key``, from ``folder`` when it is there, else computed and written there.

    Written as ``sf_<hash>.npy`` (the structured array of the Result; ``sf_<hash>.none`` when
    there is no benchmark: it failed or ran out of time), atomically, so that a sweep resumed
    in the same folder reuses it and its workers read it instead of computing it again.
    """
    import os

    import numpy as np

    from .._files import atomic_path
    found, res = _load(folder, key)
    if found:
        _SF_CACHE[key] = res
        return res
    res = state_feedback_solution(*key)
    os.makedirs(folder, exist_ok=True)
    base = sf_file(folder, key)
    if res is None:
        with atomic_path(base + ".none") as tmp:
            with open(tmp, "w") as fh:
                fh.write("no state-feedback benchmark (it failed or ran out of time)\n")
    else:
        with atomic_path(base + ".npy") as tmp:
            with open(tmp, "wb") as fh:
                np.save(fh, res.data, allow_pickle=False)
    return res


def state_feedback_solution(target, y0, params, stop, time_limit=None):
    """The continuous-time state-feedback solution (Theorem 2's benchmark), cached per process.

    None when it fails or takes more than ``time_limit`` seconds (default :data:`SF_TIME_LIMIT`).
    With a benchmark folder (:func:`use_benchmark_folder`) one stored there is read instead of
    computed.  ``params``: a dict, or the sorted pairs of :func:`sf_key`.
    """
    key = sf_key(target, y0, dict(params), stop)
    if key not in _SF_CACHE and _SF_FOLDER[0]:
        found, res = _load(_SF_FOLDER[0], key)
        if found:
            _SF_CACHE[key] = res
    if key not in _SF_CACHE:
        from ..simulate import simulate
        ex = example_of(target)
        prm = dict(ex.physical.params)
        prm.update(dict(params))
        d = _design_of(target)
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


def initial_error_check(spec):
    """Where the loop starts against the design's E0: ``e0`` (the true tracking error e(0) of hgadapt's plant
    at y0, against the reference), ``V0`` = e0' P e0, ``c1`` (max of e' P e over E0) and ``inside``
    (V0 <= c1: the start the saturation levels and the paper's guarantees are made for).  None for a
    third-party plant or reference, or a reference with parameters of its own (e(0) is not known here).
    The design is the one the state-feedback benchmark computes (once per process)."""
    if spec.plant_fmu or spec.reference_fmu or spec.reference:
        return None
    from .._linalg import quadratic_form
    d = _design_of(spec.target)
    e0 = example_of(spec.target).initial_error(spec.y0, spec.plant)
    v0 = quadratic_form([float(v) for v in e0], [[float(a) for a in row] for row in d.P])
    return {"e0": [float(v) for v in e0], "V0": float(v0), "c1": float(d.c1), "inside": bool(v0 <= d.c1)}


def spec_metrics(spec, result, info, transient):
    """:func:`loop_metrics` of one LoopSpec's run: with its target's true theta and state-feedback benchmark.

    For a third-party plant neither is known: theta is NaN and the distances are None.
    """
    if spec.plant_fmu or spec.reference_fmu or len(result) == 0:    # nothing to compare with the benchmark
        theta = [math.nan] * info["p"] if spec.plant_fmu else true_theta(spec.target, spec.plant)
        return loop_metrics(result, theta, info["T"], transient)
    sf = state_feedback_solution(spec.target, spec.y0, spec.plant, info["stop"])
    return loop_metrics(result, true_theta(spec.target, spec.plant), info["T"], transient, sf)
