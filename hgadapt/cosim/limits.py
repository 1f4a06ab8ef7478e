"""``hgadapt limits``: a design's epsilon limits, predicted first, then measured beside the predictions.

Order of work (:func:`limits`):

1. **Predicted** (:func:`hgadapt.limits.predictions`, from the observer polynomial
   alone): the forward-Euler limit T / eps < r* (and none for backward Euler,
   bilinear, ZOH), the peaking slopes 0, -1, .., -(n-1) of max|e_hat_i| against eps,
   the slope 1/n of log eps* against log noise, and the observer's noise gain c2 at
   the noise sweep's ratio T / eps.
2. **Measured**, by a small confirming sweep (every run one closed-loop
   co-simulation of the controller, plant and reference FMUs through
   :func:`hgadapt.cosim.closed_loop.run_loop`, spread over ``workers`` processes;
   or, with ``backend="inprocess"``, the in-process sampled loop
   :func:`hgadapt.sampled.simulate_sampled`, bit-identical to the FMUs, which the
   tests use for designs that have no FMUs):

   - *limit*: for each T of ``T`` and each method, eps = T / r over a grid of r
     around r* (forward Euler: r* x 0.65, 0.75, .., 1.35, so r* lies half a step
     from a grid point; the others: r* x 1.35, 2, 3); the observer starts at the
     true initial error (so no peaking kick, which would measure the design's
     saturation levels instead of the discretization), runs of ``stop_limit`` (at
     least 3000 samples).  A run is *stable* when it did not fail, did not
     diverge (:func:`~hgadapt.cosim.metrics.loop_metrics`), its rms tracking
     error is within 10x the best of its row and the largest |e_hat_n| after the
     transient within 100x the row's smallest (an observer that blows up while the
     saturation holds the plant is caught by the last).  The observed limit is the largest
     ratio of the stable prefix of a row (the smallest over the T's);
   - *peaking*: y(0) = ``peaking_y0`` (so e_1(0) != 0), e_hat(0) = 0, eps over
     ``peaking_eps``, T = 0.1 r* eps (forward Euler), runs of 30 eps; the peak
     of |e_hat_i| and the slope of its log against log eps;
   - *noise*: the observer started at the true error (no peaking), T = r eps at the
     fixed ratio ``ratio`` (default r*/2; at a fixed T white noise would be averaged
     over eps / T samples, see :mod:`hgadapt.limits`), eps over ``noise_eps``; the
     error measured is the rms of e_n - e_hat_n (the highest estimate, the one
     Khalil's bound c1 eps + c2 delta / eps^(n-1) is about) after ``transient``.
     First without noise (c1, the slope 1 of the noise-free error), then at each
     noise level; with ``noise=None`` the levels are chosen so that the predicted
     eps* (from the noise-free c1 and the predicted c2) falls at 30, 50 and 70 % of
     the grid's log range.  c1, c2 fitted over all runs; eps* per noise level is the
     grid minimum refined in log-log (:func:`hgadapt.limits.argmin_loglog`), and the
     slope of log eps* against log noise is fitted over the levels whose minimum
     lies inside the grid.  The rms tracking error of the same runs is reported too
     (``measured.noise.tracking``, no verdict): its minimum sits at a smaller eps,
     since the plant filters the estimate's noise and the saturation caps it.

3. One verdict per prediction (:func:`hgadapt.limits.verdicts`).

Outputs in ``out``: ``limits.json``, ``limits.png`` (four panels: stability
against T / eps per method with r*; peaking; error against eps per noise level
with the fitted bound and eps* marked; eps* against noise with slope 1/n) and the
printed text (also ``limits.txt``).

Keys of ``limits.json``:

``target``, ``n``, ``m``, ``p``, ``alpha``
    The design.
``backend``
    ``fmu`` or ``inprocess``.
``spec``
    What was run: ``T``, ``methods``, ``noise`` (as given; None: automatic),
    ``ratio``, ``noise_eps``, ``peaking_eps``, ``peaking_y0``, ``stop_limit``,
    ``stop_noise``, ``transient``, ``seed``, ``workers``.
``predicted``
    :func:`hgadapt.limits.predictions` (``observer_polynomial``, ``observer_roots``,
    ``forward_euler_r_star``, ``limit_by_method``, ``scan_limit_by_method``,
    ``peaking_exponents``, ``eps_star_exponent``, ``noise_ratio``, ``noise_gain``),
    plus ``c2`` (the noise gain of e_hat_n at ``ratio`` for the noise sweep's method)
    and ``eps_star_by_noise`` (from the noise-free c1 and that c2).
``measured.limit``
    method -> ``rows`` (T -> ``ratios``, ``epsilon``, ``stable``, ``rms_e``,
    ``late_peak`` (max |e_hat_n| after the transient), ``diverged``,
    ``observer_spectral_radius`` (of the discrete observer at each ratio),
    ``last_stable``, ``first_unstable``, ``grid_step``), ``observed_limit`` (T/eps:
    the smallest over the rows of the largest ratio of the stable prefix),
    ``first_unstable``, ``grid_step``, ``max_ratio``.  Non-finite numbers are
    written as null throughout.
``measured.peaking``
    ``epsilon``, ``peaks`` (per i, max|e_hat_i| per eps), ``slopes`` (per i).
``measured.noise``
    ``method``, ``ratio``, ``epsilon``, ``noise`` (the levels run, 0 first),
    ``est_rms`` (noise -> rms of e_n - e_hat_n per eps), ``rms_e`` (noise -> rms
    tracking error per eps), ``fit`` (c0 = 0, c1, c2, rms_rel_residual, points),
    ``c2_predicted``, ``noise_free_slope``, ``eps_star_by_noise`` (noise -> measured
    eps*), ``interior`` (noise -> whether the minimum lies inside the grid),
    ``eps_star_bound_by_noise`` (from the fitted c1, c2), ``eps_star_slope``,
    ``tracking`` (``eps_star_by_noise``, ``interior``, ``eps_star_slope`` of the
    tracking error).
``verdicts``
    A list of ``prediction``, ``predicted``, ``measured``, ``agree``, ``line``.
``agree``
    True when every verdict agrees.
``timing``
    ``runs``, ``run_s`` (compute summed over the runs), ``wall_s``.
"""

from __future__ import annotations

import json
import math
import os
import time

from .. import limits as L
from .._files import atomic_path, write_json, write_text
from ..errors import HgadaptError

__all__ = ["LimitsSpec", "limits", "measure", "run_job", "format_report", "plot_report", "FE_FACTORS",
           "OTHER_FACTORS"]

#: Forward-Euler ratios, as multiples of r*: r* sits half a step between 0.95 and 1.05.
FE_FACTORS = (0.65, 0.75, 0.85, 0.95, 1.05, 1.15, 1.25, 1.35)
#: Ratios for the methods predicted to have no limit, as multiples of the forward-Euler r*.
OTHER_FACTORS = (1.35, 2.0, 3.0)


class LimitsSpec:
    """What ``hgadapt limits`` runs (defaults in brackets).

    Parameters
    ----------
    target : str or Example
        A catalogue name or design file (``fmu`` backend), or also an
        :class:`~hgadapt.examples.Example` (``inprocess`` backend only).
    T : list of float
        Sampling periods of the limit rows [0.1 eps_d, eps_d the design's epsilon:
        1e-3 for Examples 2 and 3, 1e-4 for Example 1].
    methods : list of str
        Observer discretizations whose limit is measured [all four].
    noise : list of float or None
        Noise levels (standard deviation on y) [None: chosen from the prediction].
    ratio : float or None
        T / eps of the noise sweep [r*/2].
    noise_method : str
        Discretization of the peaking and noise runs [forward_euler].
    noise_eps, peaking_eps : list of float
        Epsilon grids [8 log-spaced in 0.5 .. 20 eps_d; 5 in 0.5 .. 5 eps_d: for
        eps_d = 0.01, 0.005 .. 0.2 and 0.005 .. 0.05].
    peaking_y0 : float or None
        Initial output of the peaking runs [0.5].
    stop_limit, stop_noise, transient : float
        Run lengths [3 s (at least 3000 samples), 4 s] and the start of the measurement window [1 s].
    design : dict
        Design overrides (``inprocess`` only; the FMUs carry their design).
    backend : {"fmu", "inprocess"}
    fmu_dir : str
    workers : int
    seed : int
    runtime : {"python", "native"} or None
        Which FMUs the ``fmu`` backend runs (see :class:`~hgadapt.cosim.loop_spec.LoopSpec`);
        None (the default): :func:`hgadapt.build.resolve_runtime`'s choice.
    """

    def __init__(self, target="example3", T=None, methods=("forward_euler", "backward_euler", "bilinear", "zoh"),
                 noise=None, ratio=None, noise_method="forward_euler", noise_eps=None, peaking_eps=None,
                 peaking_y0=None, stop_limit=3.0, stop_noise=4.0, transient=1.0, design=None, backend="fmu",
                 fmu_dir="build", workers=2, seed=0, runtime=None):
        from ..observer import METHODS
        if backend not in ("fmu", "inprocess"):
            raise HgadaptError(f"backend must be 'fmu' or 'inprocess', got {backend!r}")
        if backend == "fmu" and not isinstance(target, str):
            raise HgadaptError("the fmu backend needs a target name or design file")
        if backend == "fmu" and design:
            raise HgadaptError("design overrides need the inprocess backend (the FMUs carry their design)")
        bad = [m for m in list(methods) + [noise_method] if m not in METHODS]
        if bad:
            raise HgadaptError(f"unknown observer method {bad[0]!r}: choose from {', '.join(METHODS)}")
        self.target, self.backend, self.fmu_dir = target, backend, fmu_dir
        self.design = dict(design or {})
        eps_d = self.design_epsilon() if T is None or noise_eps is None or peaking_eps is None else None
        self.T = [float(v) for v in T] if T is not None else [float(f"{0.1 * eps_d:.6g}")]
        self.methods = list(methods)
        self.noise = None if noise is None else [float(v) for v in noise]
        self.ratio = None if ratio is None else float(ratio)
        self.noise_method = noise_method
        self.noise_eps = [float(v) for v in (noise_eps if noise_eps is not None else _geom(0.5 * eps_d, 20 * eps_d, 8))]
        self.peaking_eps = [float(v) for v in (peaking_eps if peaking_eps is not None
                                               else _geom(0.5 * eps_d, 5 * eps_d, 5))]
        self.peaking_y0 = peaking_y0
        self.stop_limit, self.stop_noise, self.transient = float(stop_limit), float(stop_noise), float(transient)
        self.workers, self.seed = int(workers), int(seed)
        if runtime is None:
            from ..build import resolve_runtime
            runtime = resolve_runtime(None)[0]
        self.runtime = runtime
        for name, vals in (("T", self.T), ("noise_eps", self.noise_eps), ("peaking_eps", self.peaking_eps)):
            if not vals or any(not (math.isfinite(v) and v > 0) for v in vals):
                raise HgadaptError(f"every {name} must be > 0, got {vals}")
        if self.noise is not None and any(not (math.isfinite(v) and v >= 0) for v in self.noise):
            raise HgadaptError(f"noise levels must be finite and >= 0, got {self.noise}")
        if self.ratio is not None and not (math.isfinite(self.ratio) and self.ratio > 0):
            raise HgadaptError(f"ratio must be > 0, got {self.ratio}")
        if not 0 <= self.transient < min(self.stop_noise, self.stop_limit):
            raise HgadaptError(f"transient {self.transient} must lie in [0, the run length)")

    def design_epsilon(self):
        """eps_d, the epsilon the default grids scale with: the design override's, else the example's."""
        from ..design import DEFAULT_EPSILON
        given = self.design.get("epsilon") or _example(self.target).design_defaults.get("epsilon")
        return float(given or DEFAULT_EPSILON)

    def to_dict(self):
        d = {k: getattr(self, k) for k in ("T", "methods", "noise", "ratio", "noise_method", "noise_eps",
                                          "peaking_eps", "peaking_y0", "stop_limit", "stop_noise", "transient",
                                          "seed", "workers")}
        d["design"] = {k: v for k, v in self.design.items() if isinstance(v, (int, float, str, list, tuple))}
        return d


def _geom(a, b, n):
    return [float(f"{a * (b / a) ** (i / (n - 1)):.6g}") for i in range(n)]


# ------------------------------------------------------------------ one run
_POOL = None
_DESIGNS = {}


def _example(target):
    if isinstance(target, str):
        from ..targets import example_of
        return example_of(target)
    return target


def _design(target, overrides):
    key = (id(target) if not isinstance(target, str) else target, json.dumps(overrides, sort_keys=True, default=str))
    if key not in _DESIGNS:
        # search=False: the design's given levels, without the (slow) numerical search that only reports on them.
        _DESIGNS[key] = _example(target).design(**{"search": False, **overrides})
    return _DESIGNS[key]


def run_job(job):
    """Run one case (a plain dict: ``target``, ``backend``, ``epsilon``, ``T``, ``method``, ``noise``, ``seed``,
    ``y0``, ``start`` (zero or consistent), ``stop``, ``transient``, ...); returns its measurements.

    The returned dict has the job's keys and ``failed``, ``error``, ``diverged``,
    ``rms_e``, ``est_rms`` (rms of e_n - e_hat_n after the transient, None when the
    true e_n is unknown), ``peaks`` (max |e_hat_i| over the run, per i) and
    ``wall_s``.  Never raises: a run that cannot be done is ``failed``.
    """
    import numpy as np

    from .metrics import loop_metrics
    t0 = time.perf_counter()
    out = dict(job)
    out.update({"failed": False, "error": "", "diverged": True, "rms_e": None, "est_rms": None, "peaks": None,
                "late_peak": None})
    try:
        ex = _example(job["target"])
        n = ex.plant.n
        if job["backend"] == "fmu":
            global _POOL
            from .closed_loop import run_loop
            from .loop_spec import LoopSpec
            from .provision import FMUPool
            if _POOL is None:
                _POOL = FMUPool()
            spec = LoopSpec(target=job["target"], fmu_dir=job["fmu_dir"], epsilon=job["epsilon"], T=job["T"],
                            stop=job["stop"], method=job["method"], noise=job["noise"], seed=job["seed"],
                            y0=job["y0"], record="full", observer_start=job["start"],
                            runtime=job.get("runtime"))
            run, info = run_loop(spec, _POOL)
            res = run.result
            if run.failed:
                f = run.report["failure"]
                out["failed"], out["error"] = True, f"{f['fmu']} at t = {f['time']:.6g}: {f['message']}"
        else:
            from ..errors import SimulationError
            from ..sampled import simulate_sampled
            from ..simulate import consistent_q0
            d = _design(job["target"], job.get("design") or {})
            xi0 = ex.physical.initial_state(job["y0"])
            q0 = (consistent_q0(d, ex.physical, ex.reference, xi0, epsilon=job["epsilon"])
                  if job["start"] == "consistent" else None)
            substeps = max(1, math.ceil(job["T"] / 1e-3 - 1e-9))     # as the plant FMU (internal_step 1e-3)
            try:
                res = simulate_sampled(d, ex.physical, ex.theta, ex.reference, T=job["T"], t_end=job["stop"],
                                       method=job["method"], epsilon=job["epsilon"], y0=job["y0"], q0=q0,
                                       noise=job["noise"], seed=job["seed"], substeps=substeps)
            except SimulationError as exc:
                res = exc.partial
                out["failed"], out["error"] = True, str(exc)
        with np.errstate(over="ignore", invalid="ignore"):      # an unstable run's huge values are expected
            m = loop_metrics(res, ex.theta, job["T"], job["transient"])
        out["diverged"] = bool(m["diverged"] or out["failed"])
        out["rms_e"] = m["rms_e"] if math.isfinite(m["rms_e"]) else None
        data = res.data
        if len(data):
            out["peaks"] = [float(np.nanmax(np.abs(data[f"e_hat_{i + 1}"]))) if f"e_hat_{i + 1}" in res.names
                            else None for i in range(n)]
            late = data["time"] >= job["transient"] - 1e-12
            if f"e_hat_{n}" in res.names and np.any(late):
                # NaN counts as unbounded: an observer that overflowed is not stable.
                tail = np.nan_to_num(np.abs(data[f"e_hat_{n}"][late]), nan=np.inf)
                out["late_peak"] = float(np.max(tail))
            if f"e_{n}" in res.names and np.any(late):
                dev = data[f"e_{n}"][late] - data[f"e_hat_{n}"][late]
                with np.errstate(over="ignore", invalid="ignore"):
                    v = float(np.sqrt(np.mean(dev ** 2)))
                out["est_rms"] = v if math.isfinite(v) else None
    except Exception as exc:          # one bad case is a result, not the end of the measurement
        out["failed"], out["error"] = True, f"{type(exc).__name__}: {exc}"
    out["wall_s"] = round(time.perf_counter() - t0, 4)
    return out


def _run_all(jobs, spec):
    """Run jobs on local processes (fmu backend, ``workers`` > 1) or in this process; results in job order."""
    if spec.backend == "fmu" and spec.workers > 1 and len(jobs) > 1:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=spec.workers, mp_context=ctx) as ex:
            # Longest first (by steps), so the two processes finish together.
            order = sorted(range(len(jobs)), key=lambda k: -jobs[k]["stop"] / jobs[k]["T"])
            futs = {k: ex.submit(run_job, jobs[k]) for k in order}
            return [futs[k].result() for k in range(len(jobs))]
    return [run_job(j) for j in jobs]


# --------------------------------------------------------------- measuring
def _base(spec):
    return {"target": spec.target, "backend": spec.backend, "fmu_dir": os.path.abspath(spec.fmu_dir),
            "seed": spec.seed, "design": spec.design, "runtime": spec.runtime}


def _limit_jobs(spec, r_star):
    jobs = []
    for method in spec.methods:
        factors = FE_FACTORS if method == "forward_euler" else OTHER_FACTORS
        for T in spec.T:
            for f in factors:
                r = r_star * f
                # At least 3000 samples, so that a growth of 1 % per sample shows.
                stop = max(spec.stop_limit, 3000 * T)
                jobs.append(dict(_base(spec), kind="limit", method=method, T=T, epsilon=T / r, ratio=r, noise=0.0,
                                 y0=0.0, start="consistent", stop=stop, transient=min(spec.transient, 0.4 * stop)))
    return jobs


def _stable(rr):
    """Stability of the runs of one row: not failed, not diverged, the rms tracking error within 10x the
    row's best, and the last estimate's peak after the transient within 100x the row's smallest (an
    observer that blows up while the saturation holds the plant is caught by the last)."""
    good = [r for r in rr if not r["diverged"] and r["rms_e"] is not None and r["late_peak"] is not None
            and math.isfinite(r["late_peak"])]
    best_e = min((r["rms_e"] for r in good), default=math.inf)
    best_p = min((r["late_peak"] for r in good), default=math.inf)
    return [r in good and r["rms_e"] <= 10 * best_e and r["late_peak"] <= 100 * max(best_p, 1e-12) for r in rr]


def _limit_summary(results, alpha):
    out = {}
    for method in dict.fromkeys(r["method"] for r in results):
        rows = {}
        for T in dict.fromkeys(r["T"] for r in results if r["method"] == method):
            rr = sorted((r for r in results if r["method"] == method and r["T"] == T), key=lambda r: r["ratio"])
            stable = _stable(rr)
            last, first, step = L.observed_limit([r["ratio"] for r in rr], stable)
            rows[f"{T:.6g}"] = {"ratios": [r["ratio"] for r in rr], "epsilon": [r["epsilon"] for r in rr],
                                "stable": stable, "rms_e": [r["rms_e"] for r in rr],
                                "late_peak": [r["late_peak"] for r in rr],
                                "diverged": [r["diverged"] for r in rr],
                                "observer_spectral_radius": [L.spectral_radius(alpha, r["ratio"], method) for r in rr],
                                "last_stable": last, "first_unstable": first, "grid_step": step}
        lasts = [v["last_stable"] for v in rows.values()]
        firsts = [v["first_unstable"] for v in rows.values() if v["first_unstable"] is not None]
        worst = min(rows.values(), key=lambda v: -1 if v["last_stable"] is None else v["last_stable"])
        out[method] = {"rows": rows, "observed_limit": None if None in lasts else min(lasts),
                       "first_unstable": min(firsts) if firsts else None, "grid_step": worst["grid_step"],
                       "max_ratio": max(max(v["ratios"]) for v in rows.values())}
    return out


def _peaking_jobs(spec, r_star, y0):
    # The peak comes within a few eps; 30 eps of run, 300 samples per eps (T = 0.1 r* eps).
    jobs = []
    for e in spec.peaking_eps:
        T = float(f"{0.1 * r_star * e:.6g}")
        jobs.append(dict(_base(spec), kind="peaking", method=spec.noise_method, epsilon=e, T=T, noise=0.0, y0=y0,
                         start="zero", stop=round(30 * e / T) * T, transient=0.0))
    return jobs


def _noise_jobs(spec, ratio, levels):
    return [dict(_base(spec), kind="noise", method=spec.noise_method, epsilon=e, T=float(f"{ratio * e:.6g}"),
                 ratio=ratio, noise=nz, y0=0.0, start="consistent", stop=spec.stop_noise, transient=spec.transient)
            for nz in levels for e in spec.noise_eps]


def _noise_summary(results, n, ratio, method, c2_pred):
    levels = list(dict.fromkeys(r["noise"] for r in results))
    eps = sorted(dict.fromkeys(r["epsilon"] for r in results))
    table = {nz: {r["epsilon"]: r for r in results if r["noise"] == nz} for nz in levels}
    est = {f"{nz:.6g}": [table[nz][e]["est_rms"] for e in eps] for nz in levels}
    trk = {f"{nz:.6g}": [table[nz][e]["rms_e"] for e in eps] for nz in levels}
    fe, fn, fv = [], [], []
    for nz in levels:
        for e in eps:
            v = table[nz][e]["est_rms"]
            if v is not None and not table[nz][e]["diverged"]:
                fe.append(e), fn.append(nz), fv.append(v)
    fit = L.fit_bound(fe, fn, fv, n)
    clean = est.get(f"{0.0:.6g}")
    out = {"method": method, "ratio": ratio, "epsilon": eps, "noise": levels, "est_rms": est, "rms_e": trk,
           "fit": fit, "c2_predicted": c2_pred,
           "noise_free_slope": L.loglog_slope(eps, clean) if clean else None}
    for key, data in (("est", est), ("trk", trk)):
        stars, interior = {}, {}
        for nz in levels:
            if nz <= 0:
                continue
            vals = [v if v is not None and not table[nz][e]["diverged"] else None for e, v in zip(eps, data[f"{nz:.6g}"])]
            s, inside = L.argmin_loglog(eps, [math.nan if v is None else v for v in vals])
            stars[f"{nz:.6g}"], interior[f"{nz:.6g}"] = s, inside
        used = [(float(k), v) for k, v in stars.items() if v is not None and interior[k]]
        slope = L.loglog_slope([a for a, _ in used], [b for _, b in used]) if len(used) >= 2 else None
        if key == "est":
            out.update({"eps_star_by_noise": stars, "interior": interior, "eps_star_slope": slope})
            if fit:
                out["eps_star_bound_by_noise"] = {k: L.eps_star(fit["c1"], fit["c2"], float(k), n) for k in stars}
        else:
            out["tracking"] = {"eps_star_by_noise": stars, "interior": interior, "eps_star_slope": slope}
    return out


def _peaking_summary(results, n):
    rr = sorted(results, key=lambda r: r["epsilon"])
    eps = [r["epsilon"] for r in rr]
    peaks = [[(r["peaks"] or [None] * n)[i] for r in rr] for i in range(n)]
    slopes = [L.loglog_slope(eps, [math.nan if v is None else v for v in p]) for p in peaks]
    return {"epsilon": eps, "y0": rr[0]["y0"] if rr else None, "peaks": peaks, "slopes": slopes}


def measure(spec, predicted, parts=("limit", "peaking", "noise")):
    """The confirming sweep; returns ``(measured, results, extra)`` (see the module docstring for the keys).

    ``extra`` holds what the noise sweep added to the predictions (``c2``,
    ``eps_star_by_noise``) and the noise levels run.
    """
    ex = _example(spec.target)
    n = ex.plant.n
    r_star = predicted["forward_euler_r_star"]
    measured, extra, results = {}, {}, []
    jobs = []
    if "limit" in parts:
        jobs += _limit_jobs(spec, r_star)
    if "peaking" in parts:
        y0 = spec.peaking_y0 if spec.peaking_y0 is not None else 0.5
        jobs += _peaking_jobs(spec, r_star, y0)
    ratio = spec.ratio if spec.ratio is not None else float(f"{0.5 * r_star:.4g}")
    c2 = L.noise_gain(ex.design_defaults.get("alpha") or _alpha(ex), ratio, spec.noise_method)[-1]
    extra["c2"] = c2
    noise_given = spec.noise is not None
    if "noise" in parts:
        levels = [0.0] + [v for v in (spec.noise or []) if v > 0]
        jobs += _noise_jobs(spec, ratio, levels if noise_given else [0.0])
    results = _run_all(jobs, spec)
    if "noise" in parts:
        clean = [r for r in results if r["kind"] == "noise" and r["noise"] == 0.0]
        e = [r["epsilon"] for r in clean if r["est_rms"] is not None and not r["diverged"]]
        v = [r["est_rms"] for r in clean if r["est_rms"] is not None and not r["diverged"]]
        c1 = math.exp(sum(math.log(b / a) for a, b in zip(e, v)) / len(e)) if e else math.nan
        extra["c1_noise_free"] = c1
        if not noise_given:
            levels = [0.0] + L.auto_noise(c1, c2, n, min(spec.noise_eps), max(spec.noise_eps))
            results += _run_all(_noise_jobs(spec, ratio, levels[1:]), spec)
        extra["noise_levels"] = levels
        extra["eps_star_by_noise"] = {f"{nz:.6g}": L.eps_star(c1, c2, nz, n) for nz in levels if nz > 0}
        measured["noise"] = _noise_summary([r for r in results if r["kind"] == "noise"], n, ratio,
                                           spec.noise_method, c2)
    if "limit" in parts:
        measured["limit"] = _limit_summary([r for r in results if r["kind"] == "limit"],
                                           predicted["observer_polynomial"][1:])
    if "peaking" in parts:
        measured["peaking"] = _peaking_summary([r for r in results if r["kind"] == "peaking"], n)
    return measured, results, extra


def _alpha(ex):
    from ..observer import binomial_alpha
    return binomial_alpha(ex.plant.n)


def limits(spec, out=None, parts=("limit", "peaking", "noise"), echo=None):
    """Predict, measure, compare; write ``limits.json``, ``limits.png``, ``limits.txt`` into ``out`` (if given).

    Returns the report (the keys of ``limits.json``).  ``echo`` (a callable) gets
    the predictions' text before the sweep starts.
    """
    t0 = time.perf_counter()
    ex = _example(spec.target)
    if spec.backend == "fmu":
        from .provision import ensure_fmus
        ensure_fmus(spec.target, spec.fmu_dir, spec.runtime)
    d = _design(spec.target, spec.design) if spec.backend == "inprocess" else None
    alpha = list(d.alpha) if d is not None else list(ex.design_defaults.get("alpha") or _alpha(ex))
    n = ex.plant.n
    r_star = L.predictions(alpha, n, ())["forward_euler_r_star"]
    ratio = spec.ratio if spec.ratio is not None else float(f"{0.5 * r_star:.4g}")
    predicted = L.predictions(alpha, n, sorted(set(spec.methods) | {spec.noise_method}), ratio)
    report = {"target": spec.target if isinstance(spec.target, str) else getattr(spec.target, "name", "design"),
              "n": n, "m": ex.plant.m, "p": ex.plant.p, "alpha": alpha, "backend": spec.backend,
              "spec": spec.to_dict(), "predicted": predicted}
    if echo is not None:
        echo("\n".join(_prediction_lines(report)))
    measured, results, extra = measure(spec, predicted, parts)
    predicted["c2"] = extra.get("c2")
    predicted["eps_star_by_noise"] = extra.get("eps_star_by_noise", {})
    report["spec"]["noise_levels_run"] = extra.get("noise_levels")
    report["measured"] = measured
    report["verdicts"] = L.verdicts(predicted, measured, n)
    report["agree"] = all(v["agree"] for v in report["verdicts"])
    report["timing"] = {"runs": len(results), "run_s": round(sum(r["wall_s"] for r in results), 3),
                        "wall_s": round(time.perf_counter() - t0, 3)}
    if out:
        os.makedirs(out, exist_ok=True)
        write_json(os.path.join(out, "limits.json"), report)
        write_text(os.path.join(out, "limits.txt"), format_report(report) + "\n")
        try:
            plot_report(report, os.path.join(out, "limits.png"))
        except ImportError:
            pass
    return report


def _f(v, spec=".4g"):
    return "none" if v is None else format(v, spec)


def _prediction_lines(rep):
    p = rep["predicted"]
    n = rep["n"]
    poly = " + ".join(f"{c:g} s^{n - i}" if n - i > 0 else f"{c:g}" for i, c in enumerate(p["observer_polynomial"]))
    lines = [f"limits of {rep['target']} (n = {n}, m = {rep['m']}), observer polynomial {poly}",
             "predicted (from the observer polynomial):",
             f"  forward Euler stable for T/eps < r* = {p['forward_euler_r_star']:.4g}"]
    for m, lim in p["limit_by_method"].items():
        if m != "forward_euler":
            lines.append(f"  {m}: no limit on T/eps{' (Dabroom and Khalil recommend it)' if m == 'bilinear' else ''} (numerical scan to 100: "
                         f"{'none found' if p['scan_limit_by_method'][m] is None else p['scan_limit_by_method'][m]})")
    lines.append("  peaking: max|e_hat_i| ~ eps^" + ", ".join(f"{e:g}" for e in p["peaking_exponents"]))
    lines.append(f"  noise: eps* = ((n-1) c2 delta / c1)^(1/n), slope of log eps* vs log delta = 1/n = {1 / n:.4g}; "
                 f"c2 at T/eps = {p.get('noise_ratio')}: " + ", ".join(f"{m} {g[-1]:.3g}" for m, g in p.get("noise_gain", {}).items()))
    return lines


def format_report(rep, predictions=True):
    """The report as text: predictions (unless ``predictions=False``), measured beside predicted, verdicts."""
    lines = _prediction_lines(rep) if predictions else []
    meas = rep.get("measured", {})
    lines.append("measured:")
    for m, rec in (meas.get("limit") or {}).items():
        for T, row in rec["rows"].items():
            marks = " ".join(f"{r:.3g}{'' if s else 'x'}" for r, s in zip(row["ratios"], row["stable"]))
            lines.append(f"  {m}, T = {T}: T/eps {marks}  (x: unstable); stable up to {_f(row['last_stable'])}")
    pk = meas.get("peaking")
    if pk:
        lines.append(f"  peaking (y0 = {pk['y0']}, eps {', '.join(f'{e:g}' for e in pk['epsilon'])}): slopes "
                     + ", ".join(f"e_hat_{i + 1} {_f(s, '.3f')}" for i, s in enumerate(pk["slopes"])))
    nz = meas.get("noise")
    if nz:
        fit = nz.get("fit") or {}
        lines.append(f"  noise ({nz['method']}, T/eps = {nz['ratio']}): error of e_hat_{rep['n']}; fitted c1 = "
                     f"{_f(fit.get('c1'), '.3g')}, c2 = {_f(fit.get('c2'), '.3g')} (predicted {_f(nz.get('c2_predicted'), '.3g')}); "
                     f"noise-free slope {_f(nz.get('noise_free_slope'), '.3f')}")
        pred = rep["predicted"].get("eps_star_by_noise", {})
        for k, v in nz["eps_star_by_noise"].items():
            lines.append(f"    noise {k}: eps* measured {_f(v, '.3g')}{'' if nz['interior'][k] else ' (grid end)'}, "
                         f"predicted {_f(pred.get(k), '.3g')}, from the fitted bound "
                         f"{_f((nz.get('eps_star_bound_by_noise') or {}).get(k), '.3g')}; tracking error's minimum at "
                         f"{_f(nz['tracking']['eps_star_by_noise'].get(k), '.3g')}"
                         f"{'' if nz['tracking']['interior'].get(k) else ' (grid end)'}")
        lines.append(f"    slope of log eps* vs log noise: {_f(nz['eps_star_slope'], '.3f')} "
                     f"(tracking error: {_f(nz['tracking']['eps_star_slope'], '.3f')})")
    lines.append("verdicts:")
    lines += [f"  {v['line']}" for v in rep.get("verdicts", [])]
    t = rep.get("timing")
    if t:
        lines.append(f"{t['runs']} runs, {t['run_s']:.1f} s of compute, {t['wall_s']:.1f} s wall "
                     f"({rep['backend']} backend)")
    return "\n".join(lines)


def plot_report(rep, path):
    """Four panels: limit, peaking, error against eps per noise level with the bound, eps* against noise."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    n = rep["n"]
    pred, meas = rep["predicted"], rep.get("measured", {})
    fig, axs = plt.subplots(2, 2, figsize=(11, 8.5))
    ax = axs[0, 0]
    methods = list((meas.get("limit") or {}).keys())
    for k, m in enumerate(methods):
        for T, row in meas["limit"][m]["rows"].items():
            r = np.array(row["ratios"])
            s = np.array(row["stable"])
            ax.plot(r[s], np.full(s.sum(), k), "go", ms=6)
            ax.plot(r[~s], np.full((~s).sum(), k), "rx", ms=8, mew=2)
    ax.axvline(pred["forward_euler_r_star"], color="k", ls="--", label=f"predicted r* = {pred['forward_euler_r_star']:.3g}")
    ax.set_yticks(range(len(methods)), methods)
    ax.set_xscale("log")
    ax.set_xlabel("T / epsilon")
    ax.set_title("stability (o stable, x unstable)", fontsize=9)
    ax.legend(fontsize=8)
    ax = axs[0, 1]
    pk = meas.get("peaking")
    if pk:
        e = np.array(pk["epsilon"])
        for i, (p, s) in enumerate(zip(pk["peaks"], pk["slopes"])):
            p = np.array([np.nan if v is None else v for v in p], dtype=float)
            line, = ax.plot(e, p, "o-", label=f"e_hat_{i + 1}: slope {_f(s, '.2f')} (pred. {-i})")
            ax.plot(e, p[0] * (e / e[0]) ** (-i), ":", color=line.get_color())
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.legend(fontsize=8)
    ax.set_xlabel("epsilon")
    ax.set_title("peaking: max |e_hat_i| (dotted: predicted slope)", fontsize=9)
    ax = axs[1, 0]
    nz = meas.get("noise")
    if nz:
        e = np.array(nz["epsilon"])
        ee = np.geomspace(e[0], e[-1], 100)
        fit = nz.get("fit") or {}
        for k, vals in nz["est_rms"].items():
            v = np.array([np.nan if x is None else x for x in vals], dtype=float)
            line, = ax.plot(e, v, "o", label=f"noise {k}")
            if fit:
                ax.plot(ee, L.bound(ee, float(k), n, fit["c1"], fit["c2"]), "-", color=line.get_color(), lw=1)
            s = nz["eps_star_by_noise"].get(k)
            if s:
                ax.axvline(s, color=line.get_color(), ls=":", lw=1)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.legend(fontsize=7)
    ax.set_xlabel("epsilon")
    ax.set_ylabel(f"rms(e_{n} - e_hat_{n})")
    ax.set_title("error against epsilon, fitted c1 eps + c2 noise / eps^(n-1), eps* dotted", fontsize=9)
    ax = axs[1, 1]
    if nz:
        ks = [k for k, v in nz["eps_star_by_noise"].items() if v]
        x = np.array([float(k) for k in ks])
        y = np.array([nz["eps_star_by_noise"][k] for k in ks])
        inside = np.array([nz["interior"][k] for k in ks], dtype=bool)
        if x.size:
            ax.plot(x[inside], y[inside], "ko", label=f"measured (slope {_f(nz['eps_star_slope'], '.3f')})")
            ax.plot(x[~inside], y[~inside], "k^", mfc="w", label="at a grid end")
            pe = rep["predicted"].get("eps_star_by_noise", {})
            yp = np.array([pe.get(k) or np.nan for k in ks], dtype=float)
            ax.plot(x, yp, "b--", label=f"predicted (slope 1/n = {1 / n:.3f})")
            ax.set_xscale("log")
            ax.set_yscale("log")
        ax.legend(fontsize=8)
    ax.set_xlabel("noise (standard deviation)")
    ax.set_ylabel("eps*")
    ax.set_title("noise-optimal epsilon", fontsize=9)
    fig.suptitle(f"hgadapt limits {rep['target']}: " + ("all predictions agree" if rep.get("agree") else
                                                        "some predictions DISAGREE"), fontsize=10)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)
    return path
