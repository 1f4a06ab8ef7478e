"""``hgadapt limits``: a design's epsilon limits, predicted first, then measured where the theory holds.

Khalil's results hold "for epsilon small enough": a measurement of the noise-optimal epsilon or
of the peaking slopes means something only inside the range of epsilon where the loop is in the
high-gain regime.  So the measurement first finds that range, then measures inside it, and says
where it ends.

Order of work (:func:`limits`):

1. **Predicted** (before anything runs): from the observer polynomial
   (:func:`hgadapt.limits.predictions`) the forward-Euler limit T / eps < r* (and none for
   backward Euler, bilinear, zoh), the peaking slopes 0, -1, .., -(n-1), the slope 1/n of
   log eps* against log noise, the observer's noise gain c2 and its steady-state error gain
   kappa at the noise runs' ratio T / eps; and the **upper edge of epsilon**
   (:mod:`hgadapt.linear_loop`): the largest epsilon for which the origin-linearised loop,
   sampled at that ratio, is stable.  That edge is a necessary bound (above it the loop cannot be
   in the high-gain regime), not a sufficient one.
2. **Measured** (every run one closed-loop co-simulation of the controller, plant and reference
   FMUs through :func:`hgadapt.cosim.closed_loop.run_loop`, spread over ``workers`` processes; or,
   with ``backend="inprocess"``, the in-process sampled loop :func:`hgadapt.sampled.simulate_sampled`,
   bit-identical to the FMUs):

   - *scan*: noise-free runs over a wide epsilon grid (``scan_eps``, default 0.1 .. 50 eps_d,
     steps of about 1.5x, capped at 3x the predicted edge), T = r eps at the fixed ratio
     ``ratio`` (default r*/2), the observer started at the true error (no peaking), y0 = 0, runs
     of ``stop_noise``.  The error measured is the rms of e_n - e_hat_n after ``transient``.
     **The asymptotic range** (:func:`hgadapt.limits.asymptotic_range`): from the smallest epsilon
     up, the runs that did not fail, did not diverge, never saturated, and whose error / eps stays
     within ``range_factor`` (2) of the smallest epsilon's.  Its upper end is the *measured edge*;
     the first point past it and the reason are reported.  Also measured on the scan: the largest
     epsilon that meets the sweep's default criterion (rms_e less the continuous state-feedback
     loop's rms_e at most 0.01, v saturated at most 1 % of the window, not diverged).
   - *noise*: noise levels placed so that each predicted eps* falls inside the range
     (at 25, 50 and 75 % of its log span, leaving a factor 2 at each end), or the given levels;
     for each, a local grid of 7 epsilons around its predicted eps* (x 2^(k/3), k = -3 .. 3),
     kept inside the range, each run without noise and with as many noise realisations as give
     2000 samples in the window at the grid's largest T, pooled into one rms (over a few hundred
     samples the rms scatters by several per cent and the measured minimum by up to 15 %).  Predicted eps*
     (:func:`hgadapt.limits.eps_star_from_curve`): the minimiser of
     sqrt(err0(eps)^2 + (c2 delta / eps^(n-1))^2), err0 the noise-free error over the same window
     (so c1 = err0 / eps is taken at the eps of the minimum), c2 the observer's noise gain.
     Measured eps*: the local grid's minimum refined in log-log.  c1 is reported at each eps*
     beside its first-principles value kappa(r) rms(e^(n)), e^(n) the n-th derivative of the
     tracking error in the continuous state-feedback run over the same window.
   - *peaking*: y(0) = ``peaking_y0`` (so e_1(0) != 0), e_hat(0) = 0, epsilon over
     ``peaking_eps`` (default 5 points over the range, up to 5 eps_d), T = 0.1 r* eps, runs of
     30 eps; the peak of |e_hat_i| over the first ``peaking_window`` (10) eps of each run, and
     the slope of its log against log eps.  A run whose largest |e_hat_i| comes later is flagged.
   - *limit*: for each T of ``T`` and each method, eps = T / r over a grid of r around r*
     (forward Euler: r* x 0.65, 0.75, .., 1.35, so r* lies half a step from a grid point; the
     others: r* x 1.35, 2, 3); the observer starts at the true initial error, runs of
     ``stop_limit`` (at least 3000 samples).  A run is *stable* when it did not fail, did not
     diverge (:func:`~hgadapt.cosim.metrics.loop_metrics`), its rms tracking error is within 10x
     the best of its row and the largest |e_hat_n| after the transient within 100x the row's
     smallest.  The observed limit is the largest ratio of the stable prefix of a row.

3. One verdict per prediction (:func:`hgadapt.limits.verdicts`): ``agree``, ``DISAGREE`` (a real
   disagreement inside the range) or ``cannot test`` (the prediction cannot be tested inside the
   range: the line gives the range's edge and the reason).

A run that failed (it could not be run at all: it recorded no step) is not a diverged run: it
carries ``diverged`` None and is left out of every verdict, counted apart (``failed``).  A run that
ran and then stopped early (a step refused because its values were no longer finite) blew up: it
is diverged, with the reason kept (``stopped_early``, ``error``).

Outputs in ``out``: ``limits.json``, ``limits.png`` (four panels: stability against T / eps per
method with r*; peaking; error against eps: the scan with its range and the edges, the noise
levels with the quadrature bound and eps* marked; eps* against noise with slope 1/n) and the
printed text (also ``limits.txt``).

Keys of ``limits.json``:

``target``, ``n``, ``m``, ``p``, ``alpha``
    The design.
``backend``
    ``fmu`` or ``inprocess``.
``spec``
    What was run: ``T``, ``methods``, ``noise`` (as given; None: automatic), ``ratio``,
    ``scan_eps``, ``noise_eps`` (as given; None: the local grids), ``peaking_eps`` (as given;
    None: inside the range), ``peaking_y0``, ``peaking_window``, ``range_factor``,
    ``stop_limit``, ``stop_noise``, ``transient``, ``seed``, ``workers``, ``noise_levels_run``,
    ``scan_eps_run``, ``peaking_eps_run``.
``predicted``
    :func:`hgadapt.limits.predictions` (``observer_polynomial``, ``observer_roots``,
    ``forward_euler_r_star``, ``limit_by_method``, ``scan_limit_by_method``,
    ``peaking_exponents``, ``eps_star_exponent``, ``noise_ratio``, ``noise_gain``), plus ``c2``
    (the noise gain of e_hat_n at ``ratio`` for the noise runs' method), ``kappa`` (its
    steady-state error gain), ``c1_first_principles`` (kappa rms(e^(n)) of the state-feedback
    run; None when it could not be run), ``upper_edge`` (``edge``: the largest stable epsilon
    of the linearised loop at ``ratio``, None when none was found in the searched span;
    ``searched``: [lo, hi]; ``spectral_radius``; ``error`` when the plant has no rest point to
    linearise about) and ``eps_star_by_noise`` (noise -> predicted eps*).
``measured.range``
    :func:`hgadapt.limits.asymptotic_range` of the scan (``lo``, ``edge``, ``c1_small``,
    ``first_outside``, ``reason``, ``factor``, ``points``), plus ``scan`` (per scan epsilon:
    ``epsilon``, ``T``, ``est_rms``, ``rms_e``, ``saturated``, ``failed``, ``diverged``,
    ``sweep_pass``), ``sweep_edge`` (the largest scan epsilon meeting the sweep's default
    criterion, None for none), ``sweep_criterion`` (``metric``, ``tolerance``, ``max_saturated``,
    ``rms_e_sf``).
``measured.limit``
    method -> ``rows`` (T -> ``ratios``, ``epsilon``, ``stable``, ``rms_e``, ``late_peak``,
    ``diverged``, ``failed``, ``observer_spectral_radius``, ``last_stable``,
    ``first_unstable``, ``grid_step``), ``observed_limit`` (T/eps: the smallest over the rows of
    the largest ratio of the stable prefix), ``first_unstable``, ``grid_step``, ``max_ratio``,
    ``outside_range`` (the rows' epsilons beyond the range's edge).  Non-finite numbers are
    written as null throughout.
``measured.peaking``
    ``epsilon``, ``inside`` (per epsilon: inside the range), ``window`` (eps units), ``peaks``
    (per i, max |e_hat_i| over the window, per eps), ``late`` (per i, the epsilons whose largest
    |e_hat_i| came after the window), ``slopes`` (per i, over the epsilons inside the range).
``measured.noise``
    ``method``, ``ratio``, ``levels`` (noise -> ``target`` (the eps* it was placed at; None for
    a given level), ``placed_at`` (the scan's prediction that placed the grid), ``epsilon`` (its
    local grid), ``seeds`` (the noise realisations its runs average: enough for 2000 samples in the
    window at the grid's largest T),
    ``est_rms`` and ``est_rms_noise_free`` (each epsilon run with and without the noise over the
    same window), ``predicted`` (eps* from those noise-free runs), ``c1_at_eps_star``, ``rms_e``,
    ``eps_star`` (measured), ``interior``, ``testable`` and ``reason`` when not), ``fit`` (``c1``:
    the geometric mean of err0 / eps, ``c2``: of the noise part sqrt(err^2 - err0^2) eps^(n-1) /
    delta, over the local grids; ``points``), ``c2_predicted``, ``noise_free_slope`` (of log err0 against
    log eps inside the range), ``eps_star_slope`` (over the testable levels with an interior
    minimum; None for fewer than two), ``none_given`` (the levels given were all zero: no eps*
    to measure).
``verdicts``
    A list of ``prediction``, ``predicted``, ``measured``, ``status`` (``agree``,
    ``disagree``, ``untestable``), ``agree`` (True, False, or None when untestable), ``line``.
``agree``
    True when no verdict disagrees.
``counts``
    ``runs``, ``failed``, ``disagree``, ``untestable``.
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
           "OTHER_FACTORS", "PEAKING_WINDOW", "LOCAL_GRID"]

#: Forward-Euler ratios, as multiples of r*: r* sits half a step between 0.95 and 1.05.
FE_FACTORS = (0.65, 0.75, 0.85, 0.95, 1.05, 1.15, 1.25, 1.35)
#: Ratios for the methods predicted to have no limit, as multiples of the forward-Euler r*.
OTHER_FACTORS = (1.35, 2.0, 3.0)
#: The peak of a peaking run is taken over its first PEAKING_WINDOW epsilons.
PEAKING_WINDOW = 10.0
#: The local grid around each predicted eps*: eps* x these.
LOCAL_GRID = tuple(2.0 ** (k / 3.0) for k in range(-3, 4))
#: Samples at least in each noise level's windows, over its realisations (see :func:`_level_seeds`).
NOISE_SAMPLES = 2000
#: Where the automatic noise levels put their predicted eps*: fractions of the log span of the
#: range shrunk by a factor 2 at each end (so the local grid fits).
NOISE_FRACTIONS = (0.25, 0.5, 0.75)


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
        Noise levels (standard deviation on y) [None: placed inside the asymptotic range].
    ratio : float or None
        T / eps of the scan and the noise runs [r*/2].
    noise_method : str
        Discretization of the scan, peaking and noise runs [forward_euler].
    scan_eps : list of float or None
        The noise-free scan's epsilons [0.1 .. 50 eps_d in steps of about 1.5x, capped at 3x the
        predicted upper edge].
    noise_eps : list of float or None
        One epsilon grid for every noise level [None: a local grid around each level's predicted
        eps*, inside the range].
    peaking_eps : list of float or None
        [5 points log-spaced over the range, up to 5 eps_d].
    peaking_y0 : float or None
        Initial output of the peaking runs [0.5].
    range_factor : float
        The asymptotic range allows error / eps within this factor of its small-eps value [2].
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
                 noise=None, ratio=None, noise_method="forward_euler", scan_eps=None, noise_eps=None,
                 peaking_eps=None, peaking_y0=None, range_factor=L.RANGE_FACTOR, stop_limit=3.0, stop_noise=4.0,
                 transient=1.0, design=None, backend="fmu", fmu_dir="build", workers=2, seed=0, runtime=None):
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
        eps_d = self.design_epsilon()
        self.T = [float(v) for v in T] if T is not None else [float(f"{0.1 * eps_d:.6g}")]
        self.methods = list(methods)
        self.noise = None if noise is None else [float(v) for v in noise]
        self.ratio = None if ratio is None else float(ratio)
        self.noise_method = noise_method
        self.scan_eps = None if scan_eps is None else [float(v) for v in scan_eps]
        self.noise_eps = None if noise_eps is None else [float(v) for v in noise_eps]
        self.peaking_eps = None if peaking_eps is None else [float(v) for v in peaking_eps]
        self.peaking_y0 = peaking_y0
        self.range_factor = float(range_factor)
        self.stop_limit, self.stop_noise, self.transient = float(stop_limit), float(stop_noise), float(transient)
        self.workers, self.seed = int(workers), int(seed)
        if runtime is None:
            from ..build import resolve_runtime
            runtime = resolve_runtime(None)[0]
        self.runtime = runtime
        for name, vals in (("T", self.T), ("scan_eps", self.scan_eps), ("noise_eps", self.noise_eps),
                           ("peaking_eps", self.peaking_eps)):
            if vals is not None and (not vals or any(not (math.isfinite(v) and v > 0) for v in vals)):
                raise HgadaptError(f"every {name} must be > 0, got {vals}")
        if self.scan_eps is not None and len(set(self.scan_eps)) < 3:
            raise HgadaptError(f"scan_eps needs at least 3 distinct epsilons to find a range, got {self.scan_eps}")
        if self.noise is not None and any(not (math.isfinite(v) and v >= 0) for v in self.noise):
            raise HgadaptError(f"noise levels must be finite and >= 0, got {self.noise}")
        if self.ratio is not None and not (math.isfinite(self.ratio) and self.ratio > 0):
            raise HgadaptError(f"ratio must be > 0, got {self.ratio}")
        if not (math.isfinite(self.range_factor) and self.range_factor > 1):
            raise HgadaptError(f"range_factor must be a number > 1, got {self.range_factor}")
        if not 0 <= self.transient < min(self.stop_noise, self.stop_limit):
            raise HgadaptError(f"transient {self.transient} must lie in [0, the run length)")

    def design_epsilon(self):
        """eps_d, the epsilon the default grids scale with: the design override's, else the example's."""
        from ..design import DEFAULT_EPSILON
        given = self.design.get("epsilon") or _example(self.target).design_defaults.get("epsilon")
        return float(given or DEFAULT_EPSILON)

    def to_dict(self):
        d = {k: getattr(self, k) for k in ("T", "methods", "noise", "ratio", "noise_method", "scan_eps",
                                          "noise_eps", "peaking_eps", "peaking_y0", "range_factor",
                                          "stop_limit", "stop_noise", "transient", "seed", "workers")}
        d["peaking_window"] = PEAKING_WINDOW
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

    The returned dict has the job's keys and ``failed`` (the run could not be run: it recorded no
    step), ``stopped_early`` (it ran, then a step was refused, its values no longer finite: the loop
    blew up, which counts as diverged), ``error`` (the reason of either), ``diverged`` (None for a
    failed run: it says nothing about stability), ``rms_e``, ``est_rms``
    (rms of e_n - e_hat_n after the transient, None when the true e_n is unknown), ``peaks`` (max
    |e_hat_i| over the run, per i), ``early_peaks`` (the same over the first ``peak_window``
    seconds, when the job gives one), ``late_peak``, ``saturated`` (v saturated at some sample),
    ``saturated_fraction`` and ``wall_s``.  Never raises: a run that cannot be done is ``failed``.
    """
    import numpy as np

    from .metrics import loop_metrics
    t0 = time.perf_counter()
    out = dict(job)
    out.update({"failed": False, "stopped_early": False, "error": "", "diverged": None, "rms_e": None,
                "est_rms": None, "peaks": None, "early_peaks": None, "late_peak": None, "saturated": None,
                "saturated_fraction": None})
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
        if out["failed"] and len(res.data) > 1:
            # It ran, then a step was refused (values no longer finite): the loop blew up, a divergence.
            out["failed"], out["stopped_early"] = False, True
        out["diverged"] = None if out["failed"] else bool(m["diverged"] or out["stopped_early"])
        out["rms_e"] = m["rms_e"] if math.isfinite(m["rms_e"]) else None
        data = res.data
        if len(data):
            out["saturated"] = bool(np.any(data["v_saturated"]))
            sf = m["saturated_fraction"]
            out["saturated_fraction"] = float(sf) if math.isfinite(sf) else None
            names = [f"e_hat_{i + 1}" for i in range(n)]
            out["peaks"] = [float(np.nanmax(np.abs(data[k]))) if k in res.names else None for k in names]
            if job.get("peak_window"):
                early = data["time"] <= job["peak_window"] + 1e-12
                out["early_peaks"] = [float(np.nanmax(np.abs(data[k][early]))) if k in res.names else None
                                      for k in names]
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
        out["failed"], out["error"], out["diverged"] = True, f"{type(exc).__name__}: {exc}", None
    out["wall_s"] = round(time.perf_counter() - t0, 4)
    return out


def _run_all(jobs, spec):
    """Run jobs on local processes (fmu backend, ``workers`` > 1) or in this process; results in job order."""
    if not jobs:
        return []
    if spec.backend == "fmu" and spec.workers > 1 and len(jobs) > 1:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        from .workers import sigint_held, stop_pool, worker_init
        ctx = multiprocessing.get_context("spawn")
        # The workers leave Ctrl-C to this process and exit when it is gone (as a sweep's); on an interrupt they
        # are terminated at once, not left to finish the queued jobs.
        with ProcessPoolExecutor(max_workers=spec.workers, mp_context=ctx, initializer=worker_init,
                                 initargs=(os.getpid(),)) as ex:
            try:
                # Longest first (by steps), so the two processes finish together.
                order = sorted(range(len(jobs)), key=lambda k: -jobs[k]["stop"] / jobs[k]["T"])
                with sigint_held():                       # the workers are spawned by the submits
                    futs = {k: ex.submit(run_job, jobs[k]) for k in order}
                return [futs[k].result() for k in range(len(jobs))]
            except BaseException:
                stop_pool(ex)
                raise
    return [run_job(j) for j in jobs]


# --------------------------------------------------------------- measuring
def _base(spec):
    return {"target": spec.target, "backend": spec.backend, "fmu_dir": os.path.abspath(spec.fmu_dir),
            "seed": spec.seed, "design": spec.design, "runtime": spec.runtime}


def _usable(r):
    """A run whose numbers can be judged: it ran to the end and did not diverge."""
    return not r["failed"] and r["diverged"] is False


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
    observer that blows up while the saturation holds the plant is caught by the last).  A failed run
    is neither stable nor unstable: None."""
    good = [r for r in rr if _usable(r) and r["rms_e"] is not None and r["late_peak"] is not None
            and math.isfinite(r["late_peak"])]
    best_e = min((r["rms_e"] for r in good), default=math.inf)
    best_p = min((r["late_peak"] for r in good), default=math.inf)
    return [None if r["failed"] else
            (r in good and r["rms_e"] <= 10 * best_e and r["late_peak"] <= 100 * max(best_p, 1e-12)) for r in rr]


def _limit_summary(results, alpha, edge):
    out = {}
    for method in dict.fromkeys(r["method"] for r in results):
        rows, outside = {}, []
        for T in dict.fromkeys(r["T"] for r in results if r["method"] == method):
            rr = sorted((r for r in results if r["method"] == method and r["T"] == T), key=lambda r: r["ratio"])
            stable = _stable(rr)
            judged = [(r["ratio"], s) for r, s in zip(rr, stable) if s is not None]
            last, first, step = L.observed_limit([a for a, _ in judged], [b for _, b in judged])
            rows[f"{T:.6g}"] = {"ratios": [r["ratio"] for r in rr], "epsilon": [r["epsilon"] for r in rr],
                                "stable": stable, "rms_e": [r["rms_e"] for r in rr],
                                "late_peak": [r["late_peak"] for r in rr],
                                "diverged": [r["diverged"] for r in rr], "failed": [r["failed"] for r in rr],
                                "observer_spectral_radius": [L.spectral_radius(alpha, r["ratio"], method) for r in rr],
                                "last_stable": last, "first_unstable": first, "grid_step": step}
            if edge is not None:
                outside += [r["epsilon"] for r in rr if r["epsilon"] > edge]
        lasts = [v["last_stable"] for v in rows.values()]
        firsts = [v["first_unstable"] for v in rows.values() if v["first_unstable"] is not None]
        worst = min(rows.values(), key=lambda v: -1 if v["last_stable"] is None else v["last_stable"])
        out[method] = {"rows": rows, "observed_limit": None if None in lasts else min(lasts),
                       "first_unstable": min(firsts) if firsts else None, "grid_step": worst["grid_step"],
                       "max_ratio": max(max(v["ratios"]) for v in rows.values()),
                       "outside_range": sorted(outside)}
    return out


def _scan_grid(spec, edge_pred):
    if spec.scan_eps is not None:
        return sorted(set(spec.scan_eps))
    eps_d = spec.design_epsilon()
    lo, hi = 0.1 * eps_d, 50 * eps_d
    if edge_pred is not None:
        hi = max(min(hi, 3.0 * edge_pred), 4 * lo)
    count = max(4, int(round(math.log(hi / lo) / math.log(1.5))) + 1)
    return _geom(lo, hi, count)


def _noise_job(spec, ratio, e, nz, kind="noise", level=None, seed=None):
    job = dict(_base(spec), kind=kind, method=spec.noise_method, epsilon=float(e), T=float(f"{ratio * e:.6g}"),
               ratio=ratio, noise=float(nz), y0=0.0, start="consistent", stop=spec.stop_noise,
               transient=spec.transient, level=level)
    if seed is not None:
        job["seed"] = seed
    return job


def _level_seeds(spec, ratio, grid):
    """How many noise realisations one level's runs average: enough that the window's samples over all of them
    reach NOISE_SAMPLES at the grid's largest T.  An rms over a few hundred samples scatters by several per
    cent and moves the measured minimum by up to 15 %; more realisations over the same window (rather than a
    longer window) keep the noise-free part, and so c1, exactly the scan's."""
    if not grid:
        return 1
    samples = (spec.stop_noise - spec.transient) / (ratio * max(grid))
    return max(1, math.ceil(NOISE_SAMPLES / samples))


def _peaking_jobs(spec, r_star, y0, grid):
    # The peak comes within a few eps; 30 eps of run, 300 samples per eps (T = 0.1 r* eps).
    jobs = []
    for e in grid:
        T = float(f"{0.1 * r_star * e:.6g}")
        jobs.append(dict(_base(spec), kind="peaking", method=spec.noise_method, epsilon=e, T=T, noise=0.0, y0=y0,
                         start="zero", stop=round(30 * e / T) * T, transient=0.0, peak_window=PEAKING_WINDOW * e))
    return jobs


def _sf_benchmark(spec, d, ex):
    """The continuous state-feedback run of the noise runs' case (y0 = 0): rms_e and rms of e^(n) over the window.

    None when it cannot be run.
    """
    import numpy as np

    from ..simulate import simulate
    try:
        res = simulate(d, ex.physical, ex.theta, ex.reference, t_end=spec.stop_noise, mode="state", y0=0.0)
    except Exception:                 # the benchmark is a comparison, never the end of the measurement
        return None
    if res.failed or len(res.data) < 3:
        return None
    t = res.time
    late = t >= spec.transient - 1e-12
    en = np.gradient(res[f"e_{d.n}"], t)           # e^(n): the derivative of e_n on the solver's fine grid
    return {"rms_e": float(np.sqrt(np.mean(res["e"][late] ** 2))),
            "rms_e_n_derivative": float(np.sqrt(np.mean(en[late] ** 2)))}


def _range_summary(scan, factor, sf):
    from .sweep import DEFAULT_METRIC
    from .verdicts import DEFAULT_MAX_SATURATED, DEFAULT_TOLERANCE
    tolerance, max_saturated = DEFAULT_TOLERANCE, DEFAULT_MAX_SATURATED
    usable = [_usable(r) and not r["saturated"] for r in scan]
    rng = L.asymptotic_range([r["epsilon"] for r in scan], [r["est_rms"] for r in scan], usable, factor)
    table = []
    sweep_edge = None
    for r in scan:
        passed = None
        if sf is not None and not r["failed"]:
            passed = bool(r["diverged"] is False and r["rms_e"] is not None
                          and r["rms_e"] - sf["rms_e"] <= tolerance
                          and (r["saturated_fraction"] or 0.0) <= max_saturated)
            if passed:
                sweep_edge = r["epsilon"] if sweep_edge is None else max(sweep_edge, r["epsilon"])
        table.append({"epsilon": r["epsilon"], "T": r["T"], "est_rms": r["est_rms"], "rms_e": r["rms_e"],
                      "saturated": r["saturated"], "failed": r["failed"], "diverged": r["diverged"],
                      "error": r["error"], "sweep_pass": passed})
    rng.update({"scan": table, "sweep_edge": sweep_edge,
                "sweep_criterion": {"metric": DEFAULT_METRIC, "tolerance": tolerance, "max_saturated": max_saturated,
                                    "rms_e_sf": None if sf is None else sf["rms_e"]}})
    return rng


def _noise_plan(spec, rng, scan, c2, n, ratio):
    """The noise levels and each one's local grid: {key: {"noise", "target", "predicted", "c1_at_eps_star",
    "epsilon", "testable", "reason"}}."""
    levels = {}
    inside = [p for p in rng["points"] if p["inside"]]
    pts = [(r["epsilon"], r["est_rms"]) for r in scan if any(abs(r["epsilon"] - p["eps"]) < 1e-15 for p in inside)]
    lo, edge = rng["lo"], rng["edge"]
    if n < 2 or lo is None or len(pts) < 2:
        return levels
    xs, ys = [a for a, _ in pts], [b for _, b in pts]

    def c1_at(e):
        return L._loglog_interp(e, xs, ys) / e
    if spec.noise is None:
        a, b = 2.0 * lo, edge / 2.0
        if not b > a:
            return levels
        for f in NOISE_FRACTIONS:
            target = math.exp(math.log(a) + f * (math.log(b) - math.log(a)))
            nz = L.noise_for_eps_star(target, c1_at(target), c2, n)
            if nz:
                levels[f"{nz:.6g}"] = {"noise": nz, "target": target}
    else:
        for nz in spec.noise:
            if nz > 0:
                levels[f"{nz:.6g}"] = {"noise": nz, "target": None}
    for key, lv in levels.items():
        # A first prediction from the scan places the local grid; the prediction itself comes from the
        # noise-free runs on that grid, over the noisy runs' own window (_noise_summary).
        pred, c1 = L.eps_star_from_curve(xs, ys, c2, lv["noise"], n, lo=lo, hi=edge)
        lv["placed_at"] = pred
        if spec.noise_eps is not None:
            grid = sorted(spec.noise_eps)
        elif pred is None:
            grid = []
        else:
            grid = [float(f"{pred * g:.6g}") for g in LOCAL_GRID]
        lv["epsilon"] = [e for e in grid if lo * (1 - 1e-9) <= e <= edge * (1 + 1e-9)]
        lv["outside"] = [e for e in grid if e not in lv["epsilon"]]
        lv["testable"], lv["reason"] = True, None
        if pred is None or pred <= lo * 1.0001 or pred >= edge * 0.9999:
            lv["testable"] = False
            lv["reason"] = (f"its predicted eps* lies at or beyond the asymptotic range [{lo:.3g}, {edge:.3g}]"
                            if pred is not None else "no predicted eps*")
        elif len(lv["epsilon"]) < 5:
            lv["testable"] = False
            lv["reason"] = (f"only {len(lv['epsilon'])} of its grid's epsilons lie inside the asymptotic range "
                            f"[{lo:.3g}, {edge:.3g}]")
    for lv in levels.values():
        lv["seeds"] = _level_seeds(spec, ratio, lv["epsilon"])
    return levels


def _noise_summary(levels, results, rng, n, ratio, method, c2_pred):
    by_key = {}
    for r in results:
        by_key.setdefault((r["level"], r["noise"] > 0), []).append(r)
    lo, edge = rng["lo"], rng["edge"]
    out_levels, c1s, c2s = {}, [], []
    for key, lv in levels.items():
        noisy = _pool_seeds(by_key.get((key, True), []))
        clean = {r["epsilon"]: r for r in by_key.get((key, False), [])}
        est = [r["est_rms"] if _usable(r) and not r["saturated"] else None for r in noisy]
        eps = [r["epsilon"] for r in noisy]
        est0 = [clean[e]["est_rms"] if e in clean and _usable(clean[e]) and not clean[e]["saturated"] else None
                for e in eps]
        s, interior = L.argmin_loglog(eps, [math.nan if v is None else v for v in est]) if eps else (None, False)
        pts = [(e, v) for e, v in zip(eps, est0) if v]
        pred, c1 = (L.eps_star_from_curve([a for a, _ in pts], [b for _, b in pts], c2_pred, lv["noise"], n)
                    if len(pts) >= 2 else (None, None))
        for e, v, v0 in zip(eps, est, est0):
            if v and v0:
                c1s.append(v0 / e)
                if v > v0:           # the noise part, the two adding in quadrature
                    c2s.append(math.sqrt(v * v - v0 * v0) * e ** (n - 1) / lv["noise"])
        item = dict(lv, predicted=pred, c1_at_eps_star=c1, est_rms=est, est_rms_noise_free=est0,
                    rms_e=[r["rms_e"] for r in noisy], failed=[r["failed"] for r in noisy], eps_star=s,
                    interior=bool(interior))
        if item["testable"] and pred is not None and not (eps[0] < pred < eps[-1]):
            item["testable"] = False
            item["reason"] = f"its predicted eps* {pred:.3g} lies at an end of its grid"
        elif item["testable"] and pred is None:
            item["testable"], item["reason"] = False, "too few noise-free runs inside the range to predict eps*"
        out_levels[key] = item
    fit = {"c1": _geomean(c1s), "c2": _geomean(c2s), "points": len(c2s)}
    used = [(lv["noise"], lv["eps_star"]) for lv in out_levels.values()
            if lv["testable"] and lv["interior"] and lv["eps_star"]]
    slope = L.loglog_slope([a for a, _ in used], [b for _, b in used]) if len(used) >= 2 else None
    inside = [(p["eps"], r["est_rms"]) for p, r in zip(rng["points"], rng.get("scan", []))
              if p["inside"] and r["est_rms"]]
    return {"method": method, "ratio": ratio, "levels": out_levels, "fit": fit, "c2_predicted": c2_pred,
            "noise_free_slope": L.loglog_slope([a for a, _ in inside], [b for _, b in inside]) if len(inside) >= 2
            else None, "eps_star_slope": slope, "range": [lo, edge]}


def _pool_seeds(runs):
    """One run per epsilon from the runs of several noise realisations: the rms over all their samples
    (every realisation has the same window); failed, diverged or saturated if any is."""
    by_eps = {}
    for r in runs:
        by_eps.setdefault(r["epsilon"], []).append(r)
    out = []
    for e, rr in sorted(by_eps.items()):
        pooled = dict(rr[0], failed=any(r["failed"] for r in rr), saturated=any(bool(r["saturated"]) for r in rr),
                      diverged=None if any(r["failed"] for r in rr) else any(bool(r["diverged"]) for r in rr),
                      seeds=len(rr))
        for k in ("est_rms", "rms_e"):
            vals = [r[k] for r in rr]
            pooled[k] = None if any(v is None for v in vals) else math.sqrt(sum(v * v for v in vals) / len(vals))
        out.append(pooled)
    return out


def _geomean(values):
    return math.exp(sum(math.log(v) for v in values) / len(values)) if values else None


def _peaking_summary(results, n, rng):
    rr = sorted(results, key=lambda r: r["epsilon"])
    eps = [r["epsilon"] for r in rr]
    lo, edge = rng["lo"], rng["edge"]
    inside = [lo is not None and lo * (1 - 1e-9) <= e <= edge * (1 + 1e-9) for e in eps]
    peaks = [[(r["early_peaks"] or [None] * n)[i] if not r["failed"] else None for r in rr] for i in range(n)]
    late = [[r["epsilon"] for r in rr if not r["failed"] and r["peaks"] and r["early_peaks"]
             and r["peaks"][i] is not None and r["early_peaks"][i] is not None
             and r["peaks"][i] > r["early_peaks"][i] * (1 + 1e-9)] for i in range(n)]
    slopes = [L.loglog_slope([e for e, ok in zip(eps, inside) if ok],
                             [math.nan if v is None else v for v, ok in zip(p, inside) if ok]) for p in peaks]
    return {"epsilon": eps, "inside": inside, "window": PEAKING_WINDOW, "y0": rr[0]["y0"] if rr else None,
            "peaks": peaks, "late": late, "slopes": slopes, "failed": [r["epsilon"] for r in rr if r["failed"]]}


def _peaking_grid(spec, rng):
    if spec.peaking_eps is not None:
        return sorted(spec.peaking_eps)
    lo, edge = rng["lo"], rng["edge"]
    if lo is None:
        return []
    hi = min(edge, 5 * spec.design_epsilon())
    if not hi > lo:
        return [lo]
    return _geom(lo, hi, 5)


def predict_edge(loop, ratio, eps_d):
    """The linearised loop's upper edge at ``ratio`` over [1e-2, 1e3] eps_d (:func:`hgadapt.linear_loop.upper_edge`).

    The span starts at 0.01 eps_d: far below, T is so small that the slow modes' eigenvalues lie
    within rounding of 1 and the spectral radius says nothing.
    """
    from ..linear_loop import upper_edge
    lo, hi = 1e-2 * eps_d, 1e3 * eps_d
    e = upper_edge(loop, ratio=ratio, eps_min=lo, eps_max=hi)
    return {"edge": e["edge"], "searched": [lo, hi], "spectral_radius": e["spectral_radius"], "ratio": ratio,
            "method": loop.method, "stable_to_end": e["stable_to_end"], "stable_from": e["stable_from"],
            "necessary": True}


def measure(spec, predicted, parts=("limit", "peaking", "noise")):
    """The confirming sweep; returns ``(measured, results, extra)`` (see the module docstring for the keys).

    ``extra`` holds what the measurement adds to the predictions (``c2``, ``kappa``,
    ``c1_first_principles``, ``eps_star_by_noise``) and the grids run.
    """
    ex = _example(spec.target)
    n = ex.plant.n
    r_star = predicted["forward_euler_r_star"]
    measured, extra = {}, {}
    ratio = spec.ratio if spec.ratio is not None else float(f"{0.5 * r_star:.4g}")
    alpha = predicted["observer_polynomial"][1:]
    c2 = L.noise_gain(alpha, ratio, spec.noise_method)[-1]
    extra["c2"] = c2
    extra["kappa"] = L.observer_error_gain(alpha, ratio, spec.noise_method)
    edge_pred = (predicted.get("upper_edge") or {}).get("edge")
    scan_grid = _scan_grid(spec, edge_pred)
    extra["scan_eps_run"] = scan_grid
    jobs = [_noise_job(spec, ratio, e, 0.0, kind="scan") for e in scan_grid]
    if "limit" in parts:
        jobs += _limit_jobs(spec, r_star)
    results = _run_all(jobs, spec)
    scan = sorted((r for r in results if r["kind"] == "scan"), key=lambda r: r["epsilon"])
    d = _design(spec.target, spec.design)
    sf = _sf_benchmark(spec, d, ex)
    extra["c1_first_principles"] = (extra["kappa"] * sf["rms_e_n_derivative"]
                                    if sf is not None and extra["kappa"] is not None else None)
    rng = _range_summary(scan, spec.range_factor, sf)
    measured["range"] = rng
    jobs = []
    levels = {}
    if "noise" in parts:
        levels = _noise_plan(spec, rng, scan, c2, n, ratio)
        for key, lv in levels.items():
            # Each epsilon with lv["seeds"] noise realisations (the same ones at every epsilon of the level)
            # and once without noise: the noise-free error over the scan's window.
            for k in range(lv["seeds"]):
                jobs += [_noise_job(spec, ratio, e, lv["noise"], level=key, seed=spec.seed + k) for e in lv["epsilon"]]
            jobs += [_noise_job(spec, ratio, e, 0.0, level=key) for e in lv["epsilon"]]
    peak_grid = _peaking_grid(spec, rng) if "peaking" in parts else []
    extra["peaking_eps_run"] = peak_grid
    if peak_grid:
        y0 = spec.peaking_y0 if spec.peaking_y0 is not None else 0.5
        jobs += _peaking_jobs(spec, r_star, y0, peak_grid)
    more = _run_all(jobs, spec)
    results += more
    if "noise" in parts:
        extra["noise_levels"] = [0.0] + [lv["noise"] for lv in levels.values()]
        measured["noise"] = _noise_summary(levels, [r for r in more if r["kind"] == "noise"], rng, n, ratio,
                                           spec.noise_method, c2)
        extra["eps_star_by_noise"] = {k: lv["predicted"] for k, lv in measured["noise"]["levels"].items()}
        measured["noise"]["none_given"] = spec.noise is not None and not any(v > 0 for v in spec.noise)
    if "limit" in parts:
        measured["limit"] = _limit_summary([r for r in results if r["kind"] == "limit"], alpha, rng["edge"])
    if "peaking" in parts:
        measured["peaking"] = _peaking_summary([r for r in more if r["kind"] == "peaking"], n, rng)
    return measured, results, extra


def _alpha(ex):
    from ..observer import binomial_alpha
    return binomial_alpha(ex.plant.n)


def limits(spec, out=None, parts=("limit", "peaking", "noise"), echo=None):
    """Predict, measure, compare; write ``limits.json``, ``limits.png``, ``limits.txt`` into ``out`` (if given).

    Returns the report (the keys of ``limits.json``).  ``echo`` (a callable) gets
    the predictions' text before the sweep starts.
    """
    from ..errors import DesignError
    from ..linear_loop import LinearLoop
    t0 = time.perf_counter()
    ex = _example(spec.target)
    if spec.backend == "fmu":
        from .provision import ensure_fmus
        ensure_fmus(spec.target, spec.fmu_dir, spec.runtime)
    d = _design(spec.target, spec.design)
    alpha = list(d.alpha)
    n = ex.plant.n
    r_star = L.predictions(alpha, n, ())["forward_euler_r_star"]
    ratio = spec.ratio if spec.ratio is not None else float(f"{0.5 * r_star:.4g}")
    predicted = L.predictions(alpha, n, sorted(set(spec.methods) | {spec.noise_method}), ratio)
    try:
        loop = LinearLoop(d, ex.physical, ex.theta, method=spec.noise_method)
        predicted["upper_edge"] = predict_edge(loop, ratio, spec.design_epsilon())
    except DesignError as exc:
        predicted["upper_edge"] = {"edge": None, "error": str(exc), "ratio": ratio, "method": spec.noise_method}
    report = {"target": spec.target if isinstance(spec.target, str) else getattr(spec.target, "name", "design"),
              "n": n, "m": ex.plant.m, "p": ex.plant.p, "alpha": alpha, "backend": spec.backend,
              "spec": spec.to_dict(), "predicted": predicted}
    if echo is not None:
        echo("\n".join(_prediction_lines(report)))
    measured, results, extra = measure(spec, predicted, parts)
    for k in ("c2", "kappa", "c1_first_principles"):
        predicted[k] = extra.get(k)
    predicted["eps_star_by_noise"] = extra.get("eps_star_by_noise", {})
    for k in ("noise_levels", "scan_eps_run", "peaking_eps_run"):
        report["spec"][k if k != "noise_levels" else "noise_levels_run"] = extra.get(k)
    report["measured"] = measured
    report["verdicts"] = L.verdicts(predicted, measured, n)
    report["agree"] = not any(v["status"] == "disagree" for v in report["verdicts"])
    report["counts"] = {"runs": len(results), "failed": sum(1 for r in results if r["failed"]),
                        "disagree": sum(1 for v in report["verdicts"] if v["status"] == "disagree"),
                        "untestable": sum(1 for v in report["verdicts"] if v["status"] == "untestable")}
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
    lines.append(f"  noise: eps* = (sqrt(n-1) c2 delta / c1)^(1/n) (the rms adds the two parts in quadrature), "
                 f"slope of log eps* vs log delta = 1/n = {1 / n:.4g}; c2 at T/eps = {p.get('noise_ratio')}: "
                 + ", ".join(f"{m} {g[-1]:.3g}" for m, g in p.get("noise_gain", {}).items()))
    ue = p.get("upper_edge") or {}
    if ue.get("edge") is not None:
        lines.append(f"  upper edge of epsilon: the origin-linearised loop at T/eps = {ue['ratio']} ({ue['method']}) is "
                     f"stable for eps < {ue['edge']:.4g} (a necessary bound: the high-gain regime ends at or below it)")
    elif ue.get("error"):
        lines.append(f"  upper edge of epsilon: not predicted ({ue['error']})")
    elif ue:
        lines.append(f"  upper edge of epsilon: the linearised loop is "
                     f"{'stable' if ue.get('stable_to_end') else 'unstable'} over the whole span searched "
                     f"({ue['searched'][0]:.3g} .. {ue['searched'][1]:.3g})")
    return lines


def format_report(rep, predictions=True):
    """The report as text: predictions (unless ``predictions=False``), measured beside predicted, verdicts."""
    lines = _prediction_lines(rep) if predictions else []
    meas = rep.get("measured", {})
    lines.append("measured:")
    rng = meas.get("range")
    if rng:
        marks = " ".join(f"{p['eps']:.3g}{'' if p['inside'] else 'x'}" for p in rng["points"])
        lines.append(f"  scan (noise-free, T/eps = {(rep['predicted'].get('upper_edge') or {}).get('ratio')}): "
                     f"eps {marks}  (x: outside the asymptotic range)")
        if rng["edge"] is None:
            lines.append(f"  asymptotic range: none (the smallest epsilon already fails: {rng['reason']})")
        else:
            past = (f"; at {rng['first_outside']:.3g}: {rng['reason']}" if rng["first_outside"] is not None
                    else "; it reaches the end of the scan")
            lines.append(f"  asymptotic range (error / eps within {rng['factor']:g} x of {_f(rng['c1_small'], '.3g')}): "
                         f"eps {rng['lo']:.3g} .. {rng['edge']:.3g}{past}")
        ue = rep["predicted"].get("upper_edge") or {}
        lines.append(f"  upper edge: predicted (linearised) {_f(ue.get('edge'), '.3g')}, measured (range) "
                     f"{_f(rng['edge'], '.3g')}, largest eps meeting the sweep's criterion "
                     f"{_f(rng.get('sweep_edge'), '.3g')}")
    for m, rec in (meas.get("limit") or {}).items():
        for T, row in rec["rows"].items():
            marks = " ".join(f"{r:.3g}{'' if s else ('?' if s is None else 'x')}"
                             for r, s in zip(row["ratios"], row["stable"]))
            lines.append(f"  {m}, T = {T}: T/eps {marks}  (x: unstable, ?: failed); stable up to {_f(row['last_stable'])}")
    pk = meas.get("peaking")
    if pk:
        lines.append(f"  peaking (y0 = {pk['y0']}, max over the first {pk['window']:g} eps; eps "
                     f"{', '.join(f'{e:g}' for e in pk['epsilon'])}): slopes "
                     + ", ".join(f"e_hat_{i + 1} {_f(s, '.3f')}" for i, s in enumerate(pk["slopes"])))
    nz = meas.get("noise")
    if nz:
        fit = nz.get("fit") or {}
        lines.append(f"  noise ({nz['method']}, T/eps = {nz['ratio']}): error of e_hat_{rep['n']}; fitted c1 = "
                     f"{_f(fit.get('c1'), '.3g')}, c2 = {_f(fit.get('c2'), '.3g')} (predicted "
                     f"{_f(nz.get('c2_predicted'), '.3g')}); c1 first principles kappa rms(e^({rep['n']})) = "
                     f"{_f(rep['predicted'].get('c1_first_principles'), '.3g')}; noise-free slope "
                     f"{_f(nz.get('noise_free_slope'), '.3f')}")
        for k, lv in nz["levels"].items():
            state = "" if lv["testable"] else f" (cannot test: {lv['reason']})"
            lines.append(f"    noise {k}: eps* measured {_f(lv['eps_star'], '.3g')}"
                         f"{'' if lv['interior'] else ' (grid end)'}, predicted {_f(lv['predicted'], '.3g')} "
                         f"(c1 there {_f(lv['c1_at_eps_star'], '.3g')}){state}")
        lines.append(f"    slope of log eps* vs log noise: {_f(nz['eps_star_slope'], '.3f')}")
    lines.append("verdicts:")
    lines += [f"  {v['line']}" for v in rep.get("verdicts", [])]
    t = rep.get("timing")
    if t:
        lines.append(f"{t['runs']} runs ({rep.get('counts', {}).get('failed', 0)} failed), {t['run_s']:.1f} s of "
                     f"compute, {t['wall_s']:.1f} s wall ({rep['backend']} backend)")
    return "\n".join(lines)


def plot_report(rep, path):
    """Four panels: limit, peaking, error against eps (scan, range, edges, noise levels), eps* against noise."""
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
            s = np.array([bool(v) for v in row["stable"]])
            f = np.array([v is None for v in row["stable"]])
            ax.plot(r[s], np.full(s.sum(), k), "go", ms=6)
            ax.plot(r[~s & ~f], np.full((~s & ~f).sum(), k), "rx", ms=8, mew=2)
            ax.plot(r[f], np.full(f.sum(), k), "k?", ms=8) if f.any() else None
    ax.axvline(pred["forward_euler_r_star"], color="k", ls="--", label=f"predicted r* = {pred['forward_euler_r_star']:.3g}")
    ax.set_yticks(range(len(methods)), methods)
    ax.set_xscale("log")
    ax.set_xlabel("T / epsilon")
    ax.set_title("stability (o stable, x unstable)", fontsize=9)
    ax.legend(fontsize=8)
    ax = axs[0, 1]
    pk = meas.get("peaking")
    if pk and pk["epsilon"]:
        e = np.array(pk["epsilon"])
        for i, (p, s) in enumerate(zip(pk["peaks"], pk["slopes"])):
            p = np.array([np.nan if v is None else v for v in p], dtype=float)
            line, = ax.plot(e, p, "o-", label=f"e_hat_{i + 1}: slope {_f(s, '.2f')} (pred. {-i})")
            ax.plot(e, p[0] * (e / e[0]) ** (-i), ":", color=line.get_color())
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.legend(fontsize=8)
    ax.set_xlabel("epsilon")
    ax.set_title(f"peaking: max |e_hat_i| over the first {PEAKING_WINDOW:g} eps (dotted: predicted slope)", fontsize=9)
    ax = axs[1, 0]
    rng = meas.get("range")
    nz = meas.get("noise")
    if rng and rng.get("scan"):
        se = np.array([r["epsilon"] for r in rng["scan"]])
        sv = np.array([np.nan if r["est_rms"] is None else r["est_rms"] for r in rng["scan"]], dtype=float)
        ins = np.array([p["inside"] for p in rng["points"]], dtype=bool)
        ax.plot(se, sv, "k-", lw=0.8)
        ax.plot(se[ins], sv[ins], "ko", ms=4, label="noise-free scan (inside the range)")
        ax.plot(se[~ins], sv[~ins], "kx", ms=6, label="outside the range")
        if rng["edge"] is not None:
            ax.axvspan(rng["lo"], rng["edge"], color="0.9", zorder=0, label="asymptotic range")
        ue = pred.get("upper_edge") or {}
        if ue.get("edge"):
            ax.axvline(ue["edge"], color="r", ls="--", lw=1, label=f"predicted upper edge {ue['edge']:.3g}")
        if rng.get("sweep_edge"):
            ax.axvline(rng["sweep_edge"], color="b", ls=":", lw=1, label=f"sweep criterion met up to {rng['sweep_edge']:.3g}")
    if nz:
        fit = nz.get("fit") or {}
        for k, lv in nz["levels"].items():
            e = np.array(lv["epsilon"], dtype=float)
            if not e.size:
                continue
            v = np.array([np.nan if x is None else x for x in lv["est_rms"]], dtype=float)
            line, = ax.plot(e, v, "o", ms=4, label=f"noise {k}")
            if fit:
                ee = np.geomspace(e[0], e[-1], 50)
                ax.plot(ee, L.bound(ee, lv["noise"], n, fit["c1"], fit["c2"], quadrature=True), "-",
                        color=line.get_color(), lw=1)
            if lv["eps_star"]:
                ax.axvline(lv["eps_star"], color=line.get_color(), ls=":", lw=1)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.legend(fontsize=6)
    ax.set_xlabel("epsilon")
    ax.set_ylabel(f"rms(e_{n} - e_hat_{n})")
    ax.set_title("error against epsilon: the range, the edges, the noise levels (quadrature bound, eps* dotted)",
                 fontsize=8)
    ax = axs[1, 1]
    if nz:
        ks = [k for k, lv in nz["levels"].items() if lv["eps_star"]]
        x = np.array([nz["levels"][k]["noise"] for k in ks], dtype=float)
        y = np.array([nz["levels"][k]["eps_star"] for k in ks], dtype=float)
        ok = np.array([nz["levels"][k]["interior"] and nz["levels"][k]["testable"] for k in ks], dtype=bool)
        if x.size:
            ax.plot(x[ok], y[ok], "ko", label=f"measured (slope {_f(nz['eps_star_slope'], '.3f')})")
            ax.plot(x[~ok], y[~ok], "k^", mfc="w", label="at a grid end or not testable")
            yp = np.array([nz["levels"][k]["predicted"] or np.nan for k in ks], dtype=float)
            ax.plot(x, yp, "b--", label=f"predicted (slope about 1/n = {1 / n:.3f})")
            ax.set_xscale("log")
            ax.set_yscale("log")
        ax.legend(fontsize=8)
    ax.set_xlabel("noise (standard deviation)")
    ax.set_ylabel("eps*")
    ax.set_title("noise-optimal epsilon", fontsize=9)
    c = rep.get("counts", {})
    fig.suptitle(f"hgadapt limits {rep['target']}: " + ("no prediction disagrees" if rep.get("agree") else
                                                        "some predictions DISAGREE")
                 + (f" ({c.get('untestable')} cannot be tested)" if c.get("untestable") else ""), fontsize=10)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)
    return path
