"""Sweeps of the closed-loop co-simulation over epsilon x T (and more): where the sampled implementation works.

Each run is one :class:`~hgadapt.cosim.loop_spec.LoopSpec` through the FMUs.
Axes: epsilon; the sampling period T, or alpha = T / epsilon (Dabroom and
Khalil's policy T = alpha epsilon); observer discretization; measurement noise
(seeded); computation delay; initial output y0; plant parameters.

Outputs in the sweep folder:

``runs.csv``
    One row per run, written as runs finish (so an interrupted sweep keeps what it
    did and resumes without redoing it): ``run_id``, the axis values (``epsilon``,
    ``T``, ``alpha``, ``method``, ``noise``, ``delay``, ``y0``, ``param_<name>``),
    ``status`` (ok or failed), ``error``, the metrics of
    :func:`~hgadapt.cosim.metrics.loop_metrics` and ``wall_s``.  A run that failed before
    it measured anything (it could not start, or recorded no step) has ``diverged``
    empty: failed is not diverged (:func:`~hgadapt.cosim.verdicts.measured`).
    The file is hgadapt's alone: a folder holds one sweep, described by ``sweep.json``.
``sweep.json``
    The specification of the sweep and the CSV header.  Running a sweep into a folder
    that holds one resumes it only when everything that defines the runs matches
    (``metric``, ``tolerance`` and ``max_saturated`` may change: the summary is
    recomputed); otherwise it is refused, naming the difference.  A ``runs.csv``
    without a matching ``sweep.json`` is never touched.
``summary.json``
    ``axes``, ``metric``, ``tolerance``, ``max_saturated``, ``forward_euler_alpha_star``,
    ``counts`` (``runs``, ``failed``: stopped early, ``not_measured``: of those, the runs
    that failed before they measured anything, ``diverged``: ran to the end but
    diverged, ``missed``: ran to the end without diverging but missed the tolerance or the
    saturation bound, ``passed``: met the criterion; failed + diverged + missed + passed =
    runs) and, per group of the other axes, the same
    counts, ``eps_window_by_T`` (for each T the epsilons that meet the criterion, their
    min and max), ``largest_T_by_eps`` (with ``--alpha`` also ``eps_window_by_alpha``
    and ``largest_alpha_by_eps``) and, across noise levels, ``smallest_eps_by_noise``
    (the lower limit on epsilon that noise imposes).  The criterion: not diverged,
    metric <= tolerance, and ``saturated_fraction`` <= ``max_saturated``.
    ``figures``: the file names of the figures written (empty without matplotlib).
``heatmap_<metric>_<group>.png``, ``pass_fail_<group>.png``, ``error_vs_eps_<metric>_<group>.png``
    The figures, drawn by :mod:`hgadapt.cosim.sweep_figures` (which describes them);
    ``<group>`` names the other axes' values in words
    (``forward_euler_noise_0p001_delay_0_y0_0``).  The metric maps (rms_e, max_e,
    peak_u, sf_distance_y, sf_rms_distance_y) over (epsilon, T) or (epsilon, alpha),
    with cell values, the metric's unit on the colour bar, the outline of the cells
    that meet the criterion (the epsilon window of each row) and the forward-Euler
    stability limit T = alpha* epsilon of the observer's error dynamics; the pass/fail
    map of each group (pass, fail by tolerance, fail by saturation, diverged, failed
    run) with the same outline and line; and for each group of the axes other than
    noise, one panel per T (or alpha): the metric against epsilon (log-log), one curve
    per noise level, the bound c0 + c1 eps + c2 noise / eps^(n-1) fitted over the
    panel, and eps* (the measured minimiser per noise level) marked.

Predictions beside measurements (``summary.json``, added by :func:`predicted_vs_measured`):

``predicted``
    From the observer polynomial (:func:`hgadapt.limits.predictions`):
    ``forward_euler_r_star``, ``limit_by_method`` (None: no limit),
    ``peaking_exponents``, ``eps_star_exponent`` (1/n, for the error of the
    highest estimate at a fixed T/eps) and ``eps_star_exponent_fixed_T``
    (2/(2n+1): white noise drawn once per sample is averaged over eps/T samples
    at a fixed T); ``upper_edge`` (per group and T or alpha: ``edge``, the top of the
    band of epsilon over which the origin-linearised sampled loop is stable, a necessary
    bound (:func:`hgadapt.linear_loop.upper_edge`), None with a ``note`` when there is none
    to give; ``stable_from``, the band's bottom; ``windows``, the barely stable runs outside it).
``measured``
    One entry per group of the axes other than noise (``group``) and per T or
    alpha (``sampling``: ``T`` or ``alpha`` and its value); from the runs of the
    lowest noise level (``limit_noise``) ``largest_stable_ratio`` (the largest T/eps
    of a run that did not diverge) and ``smallest_diverged_ratio``;
    ``limit_consistent`` (forward Euler: largest stable <= r* <= smallest
    diverged, where both exist; other methods: no run diverged; None when the grid
    says nothing), ``fit`` (c0, c1, c2 of the bound fitted to the metric),
    ``eps_star_by_noise`` (the grid minimum per noise level, refined in log-log),
    ``eps_star_interior`` and ``eps_star_slope`` (of log eps* against log noise,
    over the noise levels > 0 whose minimum lies inside the grid; None for fewer
    than two), ``largest_passing_eps`` (the largest epsilon of the panel that meets
    the criterion) beside ``upper_edge_predicted``, ``not_measured`` (the panel's runs
    left out).
``measured_limit``
    The same limit fields (``limit_noise``, ``largest_stable_ratio``,
    ``smallest_diverged_ratio``, ``limit_consistent``) per group of the axes other
    than noise, over all its T (or alpha) values: what the whole grid says about r*.

The pass criterion (``metric <= tolerance``, not diverged).  The default metric is
``rms_e_excess`` (:data:`DEFAULT_METRIC`): the rms tracking error after the
transient less that of the continuous-time state-feedback loop over the same
window (``rms_e_sf``).  The state-feedback loop carries the same adaptation
transient, so that floor (an rms_e of 5.8e-3 for Example 3 over 3 .. 8 s, which
an absolute tolerance of 0.005 fails at every epsilon) cancels, and so does, mostly,
the lasting effect of the observer's initial kick from e_hat(0) = 0; what
remains is what epsilon, T and the noise do.  Use ``rms_e`` for an absolute
tracking requirement (it includes the floor); ``sf_distance_y`` (the largest
distance from the state-feedback trajectory over the whole run, Theorem 2's
measure, which shrinks like epsilon) or ``sf_rms_distance_y`` (its rms after the
transient) with ``observer_start = consistent``: from e_hat(0) = 0 the observer's
initial kick keeps sf_distance_y at about 0.043 and sf_rms_distance_y over 3 .. 6 s
at about 0.0065 for every epsilon in Example 3.  Without a benchmark (it could not
be computed) the three are None and no run passes them: use ``rms_e`` there.
The error-vs-epsilon figure and ``measured`` use the criterion's metric, with
``rms_e`` in place of ``rms_e_excess`` (which can be negative).

The state-feedback benchmark is computed once per group, in the main process before
the runs start, and kept in the sweep folder (``benchmark/``, :data:`BENCHMARK_FOLDER`),
where the workers read it and a resumed sweep finds it.

Runs spread over local processes (``concurrent.futures``) by default, or over a
dask.distributed cluster given its scheduler address, with no shared file system
needed: :mod:`hgadapt.cosim.shipping` checks the workers' hgadapt and sends them the
FMUs and a design file.  Each worker process keeps one instance per FMU and reuses it
with ``fmi2Reset``.  Local workers ignore
SIGINT, watch their parent and exit when it is gone (also after SIGKILL); on
KeyboardInterrupt the sweep terminates them before it re-raises.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import itertools
import json
import math
import os
import time

from .._moved import moved
from ..errors import HgadaptError
from .verdicts import (DEFAULT_MAX_SATURATED, DEFAULT_TOLERANCE, diverged, group_key, number, panel_measure,
                       panels, passes, shown_metric)
from .verdicts import measured as was_measured
from .workers import sigint_held as _sigint_held
from .workers import stop_pool as _stop_pool
from .workers import worker_init as _worker_init

__all__ = ["parse_axis", "SweepSpec", "plan_runs", "run_one", "sweep", "summarize", "CSV_FIELDS",
           "DEFAULT_METRIC", "EXTRA_METRICS", "benchmark_metrics", "sf_rms_distance", "predicted_vs_measured",
           "done_count"]

# The figures moved to hgadapt.cosim.sweep_figures: served with a DeprecationWarning (hgadapt._moved).
_MOVED = {"heatmaps": "hgadapt.cosim.sweep_figures", "error_vs_epsilon": "hgadapt.cosim.sweep_figures"}
__getattr__ = moved(__name__, _MOVED)

#: The default pass metric: rms_e less the rms_e of the state-feedback benchmark over the same window
#: (see the module docstring for when to use rms_e or sf_distance_y instead).
DEFAULT_METRIC = "rms_e_excess"
#: Metrics the sweep adds to those of :func:`~hgadapt.cosim.metrics.loop_metrics` (see :func:`benchmark_metrics`).
EXTRA_METRICS = ("rms_e_sf", "rms_e_excess", "sf_rms_distance_y")

#: The metrics that compare with the state-feedback benchmark (None without one).
BENCHMARK_METRICS = ("rms_e_sf", "rms_e_excess", "sf_rms_distance_y", "sf_distance_y", "sf_distance_theta")


def parse_axis(text, kind=float, name="axis"):
    """A sweep axis: ``"a,b,c"`` (a list) or ``"START:STOP:N"`` (N log-spaced values, ends included).

    Raises
    ------
    HgadaptError
        Naming the axis, for text that is neither, or a log range that is not positive.
    """
    if isinstance(text, (list, tuple)):
        return [kind(v) for v in text]
    text = str(text).strip()
    try:
        if ":" in text:
            a, b, n = text.split(":")
            a, b, n = float(a), float(b), int(n)
            if n < 1 or a <= 0 or b <= 0:
                raise ValueError
            if n == 1:
                return [kind(a)]
            return [kind(float(f"{a * (b / a) ** (i / (n - 1)):.6g}")) for i in range(n)]
        return [kind(v) for v in text.split(",") if v.strip() != ""]
    except ValueError:
        raise HgadaptError(f"--{name} {text!r}: give a comma list (a,b,c) or START:STOP:N with "
                           "START, STOP > 0 (N values, log-spaced)") from None


class SweepSpec:
    """What to sweep.

    Parameters
    ----------
    target : str
    epsilon : list of float
    T, alpha : list of float
        Give one: the sampling periods, or the ratios T / epsilon.
    method, noise, delay, y0 : lists
    params : dict
        Plant parameter name -> list of values (of the third-party plant's parameters
        with ``plant_fmu``).
    stop, transient : float
        Run length and the start of the window where tracking is measured.
    metric, tolerance : str, float
        What the summary's windows test (runs that did not diverge and have
        metric <= tolerance).  Default metric: :data:`DEFAULT_METRIC`, or ``rms_e``
        with a third-party plant or reference (no state-feedback benchmark there).
    seed : int
    fmu_dir : str
    observer_start : {"zero", "consistent"}
        See :class:`~hgadapt.cosim.loop_spec.LoopSpec`.
    max_saturated : float
        The criterion also needs ``saturated_fraction`` (v saturated after the
        transient) <= this (default 0.01).
    runtime : {"python", "native"} or None
        Which FMUs the runs use (see :class:`~hgadapt.cosim.loop_spec.LoopSpec`); None
        (the default): :func:`hgadapt.build.resolve_runtime`'s choice, native when a C
        compiler is available.
    plant_fmu, reference_fmu : dict or None
        A third-party plant or reference (as in :class:`~hgadapt.cosim.loop_spec.LoopSpec`);
        the controller is the target's.  Its initial state is its own, so ``y0`` stays
        [0.0] (set the FMU's parameter instead, e.g. as a ``params`` axis), and the
        observer starts at zero.
    ordering : {"gauss-seidel", "jacobi", "jacobi-initial-exchange"}
        The master's ordering for every run (see :class:`~hgadapt.cosim.loop_spec.LoopSpec`).
    """

    def __init__(self, target="example3", epsilon=(0.01,), T=None, alpha=None, method=("forward_euler",),
                 noise=(0.0,), delay=(0,), y0=(0.0,), params=None, stop=15.0, transient=5.0,
                 metric=None, tolerance=DEFAULT_TOLERANCE, seed=0, fmu_dir="build", observer_start="zero",
                 max_saturated=DEFAULT_MAX_SATURATED,
                 runtime=None, plant_fmu=None, reference_fmu=None, ordering="gauss-seidel", controller_fmu=None):
        from .master import check_ordering
        self.ordering = check_ordering(ordering)
        if (T is None) == (alpha is None):
            raise HgadaptError("give the sampling axis as T or as alpha (= T / epsilon), not both")
        self.controller_fmu = controller_fmu        # an SSP's controller (hgadapt sweep LOOP.ssp), else the target's
        self.plant_fmu = None if plant_fmu is None else dict(plant_fmu)
        self.reference_fmu = None if reference_fmu is None else dict(reference_fmu)
        third = self.plant_fmu is not None or self.reference_fmu is not None
        if metric is None:
            metric = "rms_e" if third else DEFAULT_METRIC
        elif third and metric in BENCHMARK_METRICS:
            raise HgadaptError(f"--metric {metric}: it compares with the state-feedback benchmark, which a "
                               "third-party plant or reference does not have; use --metric rms_e (or max_e)")
        if self.plant_fmu is not None and [float(v) for v in y0] != [0.0]:
            raise HgadaptError(f"--y0 {list(y0)}: a third-party plant starts from its own initial state; "
                               "sweep its parameter instead (--param NAME=AXIS)")
        if third and observer_start != "zero":
            raise HgadaptError("--observer-start consistent needs hgadapt's own plant and reference FMUs "
                               "(the initial error of a third-party one is not known)")
        self.target, self.fmu_dir = target, fmu_dir
        self.epsilon = [float(v) for v in epsilon]
        self.T = None if T is None else [float(v) for v in T]
        self.alpha = None if alpha is None else [float(v) for v in alpha]
        self.method = list(method)
        self.noise = [float(v) for v in noise]
        self.delay = [int(v) for v in delay]
        self.y0 = [float(v) for v in y0]
        self.params = {k: [float(x) for x in v] for k, v in (params or {}).items()}
        self.stop, self.transient = float(stop), float(transient)
        self.metric, self.tolerance, self.seed = metric, float(tolerance), int(seed)
        if observer_start not in ("zero", "consistent"):
            raise HgadaptError(f"observer_start must be 'zero' or 'consistent', got {observer_start!r}")
        self.observer_start = observer_start
        from ..targets import RUNTIMES
        if runtime is None:
            from ..build import resolve_runtime
            runtime = resolve_runtime(None)[0]
        if runtime not in RUNTIMES:
            raise HgadaptError(f"runtime must be one of {', '.join(RUNTIMES)}, got {runtime!r}")
        self.runtime = runtime
        from ..observer import METHODS
        bad = [m for m in self.method if m not in METHODS]
        if bad:
            raise HgadaptError(f"unknown observer method {bad[0]!r}: choose from {', '.join(METHODS)}")
        for nm, vals in (("epsilon", self.epsilon), ("T", self.T or [1]), ("alpha", self.alpha or [1])):
            if not vals or any(not (math.isfinite(v) and v > 0) for v in vals):
                raise HgadaptError(f"every {nm} must be > 0, got {vals}")
        if any(not (math.isfinite(v) and v >= 0) for v in self.noise) or any(v < 0 for v in self.delay):
            raise HgadaptError(f"--noise {self.noise} and --delay {self.delay}: every value must be finite and >= 0")
        for nm, vals in [("y0", self.y0)] + [(f"param {k}", v) for k, v in self.params.items()]:
            if not vals or any(not math.isfinite(v) for v in vals):
                raise HgadaptError(f"--{nm} {vals}: every value must be finite")
        if not (math.isfinite(self.stop) and self.stop > 0):
            raise HgadaptError(f"--stop {self.stop}: must be finite and > 0")
        if not 0 <= self.transient < self.stop:
            raise HgadaptError(f"--transient {self.transient} must lie in [0, stop = {self.stop})")
        metrics = [k for k in _metric_keys() if k != "diverged"]
        if self.metric not in metrics:
            raise HgadaptError(f"--metric {self.metric!r}: choose one of {', '.join(metrics)}")
        if not (math.isfinite(self.tolerance) and self.tolerance >= 0):
            raise HgadaptError(f"--tolerance {self.tolerance:g}: must be a finite number >= 0 (an upper bound on "
                               f"--metric {self.metric}; tolerance 0 with rms_e_excess asks a run to track as well "
                               "as the state-feedback benchmark)")
        self.max_saturated = float(max_saturated)
        if not (math.isfinite(self.max_saturated) and 0 <= self.max_saturated <= 1):
            raise HgadaptError(f"--max-saturated {self.max_saturated}: must be a fraction in [0, 1]")

    def to_dict(self):
        return {k: getattr(self, k) for k in ("target", "epsilon", "T", "alpha", "method", "noise", "delay",
                                              "y0", "params", "stop", "transient", "metric", "tolerance",
                                              "seed", "observer_start", "max_saturated", "runtime",
                                              "plant_fmu", "reference_fmu", "ordering")}


CSV_FIELDS_HEAD = ["run_id", "epsilon", "T", "alpha", "method", "noise", "delay", "y0"]


def _metric_keys():
    from .metrics import METRIC_KEYS
    return list(METRIC_KEYS) + list(EXTRA_METRICS)


def benchmark_metrics(result, sf, transient):
    """The sweep's metrics against the continuous state-feedback benchmark ``sf`` (keys :data:`EXTRA_METRICS`).

    Over t >= transient, on the run's time grid (the benchmark interpolated):
    ``rms_e_sf`` the benchmark's rms tracking error, ``rms_e_excess`` the run's
    rms_e less it (negative when the run tracks better), ``sf_rms_distance_y`` the
    rms of y - y_sf.  None without a benchmark or rows; inf when the run's values
    are not finite.
    """
    import numpy as np
    out = dict.fromkeys(EXTRA_METRICS)
    if sf is None or len(result.data) == 0:
        return out
    t = result.time
    late = t >= transient - 1e-12
    if not np.any(late):
        return out
    tl = t[late]
    e_sf = np.interp(tl, sf.time, sf["y"]) - np.interp(tl, sf.time, sf["yr"])
    rms_sf = float(np.sqrt(np.mean(e_sf ** 2)))
    with np.errstate(over="ignore", invalid="ignore"):
        rms = float(np.sqrt(np.mean(result["e"][late] ** 2)))
        dy = float(np.sqrt(np.mean((result["y"][late] - np.interp(tl, sf.time, sf["y"])) ** 2)))
    out["rms_e_sf"] = rms_sf
    out["rms_e_excess"] = rms - rms_sf if math.isfinite(rms) else math.inf
    out["sf_rms_distance_y"] = dy if math.isfinite(dy) else math.inf
    return out


def sf_rms_distance(result, sf, transient):
    """rms over t >= transient of y - y_sf (see :func:`benchmark_metrics`)."""
    return benchmark_metrics(result, sf, transient)["sf_rms_distance_y"]


def CSV_FIELDS(param_names):
    return CSV_FIELDS_HEAD + [f"param_{p}" for p in param_names] + ["status", "error"] + _metric_keys() + ["wall_s"]


def plan_runs(spec):
    """Every run of the grid, as plain dicts (with a ``run_id`` that names its values)."""
    names = sorted(spec.params)
    grids = [spec.params[n] for n in names]
    samp = spec.T if spec.T is not None else spec.alpha
    runs = []
    for eps, s, method, noise, delay, y0, *pv in itertools.product(
            spec.epsilon, samp, spec.method, spec.noise, spec.delay, spec.y0, *grids):
        T = s if spec.T is not None else float(f"{s * eps:.9g}")
        run = {"epsilon": eps, "T": T, "alpha": T / eps, "method": method, "noise": noise, "delay": delay,
               "y0": y0, "params": dict(zip(names, pv))}
        what = [spec.target, spec.stop, spec.transient, spec.seed, spec.observer_start, run]
        if spec.plant_fmu or spec.reference_fmu:           # (absent otherwise: the ids of earlier sweeps stay)
            what.append([spec.plant_fmu, spec.reference_fmu])
        if spec.ordering != "gauss-seidel":                 # (absent for the default, as above)
            what.append({"ordering": spec.ordering})
        key = json.dumps(what, sort_keys=True)
        run["run_id"] = hashlib.sha1(key.encode()).hexdigest()[:12]
        runs.append(run)
    return runs


_POOL = None
def run_one(run, common):
    """Run one grid point in this process; returns its CSV row (never raises)."""
    global _POOL
    from .closed_loop import run_loop
    from .loop_spec import LoopSpec
    from .metrics import spec_metrics
    from .provision import FMUPool
    t_start = time.perf_counter()
    row = _row_head(run)
    try:
        if _POOL is None:
            _POOL = FMUPool()
        if common.get("sf_dir"):
            from .metrics import use_benchmark_folder
            use_benchmark_folder(common["sf_dir"])
        plant, plant_fmu = dict(run["params"]), common.get("plant_fmu")
        if plant_fmu:                 # the parameter axes are the third-party plant's
            plant_fmu = dict(plant_fmu, parameters={**plant_fmu.get("parameters", {}), **plant})
            plant = {}
        spec = LoopSpec(target=common["target"], fmu_dir=common["fmu_dir"], epsilon=run["epsilon"], T=run["T"],
                        stop=common["stop"], method=run["method"], delay=run["delay"], noise=run["noise"],
                        seed=common["seed"], y0=run["y0"], plant=plant, record="minimal",
                        observer_start=common.get("observer_start", "zero"), runtime=common.get("runtime"),
                        plant_fmu=plant_fmu, reference_fmu=common.get("reference_fmu"),
                        ordering=common.get("ordering", "gauss-seidel"), controller_fmu=common.get("controller_fmu"))
        res, info = run_loop(spec, _POOL)
        row.update(spec_metrics(spec, res.result, info, common["transient"]))
        sf = None
        if not (spec.plant_fmu or spec.reference_fmu):          # no benchmark for a third-party plant or reference
            from .metrics import state_feedback_solution
            sf = state_feedback_solution(spec.target, spec.y0, spec.plant, info["stop"])
        row.update(benchmark_metrics(res.result, sf, common["transient"]))
        row["status"] = "failed" if res.failed else "ok"
        if res.failed and len(res.result.data) <= 1:
            row["diverged"] = None          # it failed before it measured anything: not a diverged run
        f = res.report["failure"]
        row["error"] = "" if f is None else _failure_text(f)
    except Exception as exc:  # a run that fails is a result, not the end of the sweep
        row = _failed_row(run, f"{type(exc).__name__}: {exc}")
    row["wall_s"] = round(time.perf_counter() - t_start, 4)
    return row


def _failure_text(f):
    """The master's line and what the FMU itself logged (its own reason), on one line."""
    text = f"{f['fmu']} at t = {f['time']:.6g}: {f['message']}"
    said = [m for m in dict.fromkeys(f.get("log") or []) if m and m not in f["message"]]
    if said:
        text += f"; {f['fmu']} logged: " + " | ".join(said)
    return " ".join(text.split())


def _row_head(run):
    """The axis values of a run, as the first columns of its row."""
    row = {k: run[k] for k in CSV_FIELDS_HEAD if k in run}
    row.update({f"param_{k}": v for k, v in run["params"].items()})
    return row


def _failed_row(run, error):
    """The row of a run that produced no metrics (``diverged`` empty: it measured nothing)."""
    row = _row_head(run)
    row.update({k: None for k in _metric_keys()})
    row.update({"diverged": None, "status": "failed", "error": error})
    return row


def _read_done(path):
    if not os.path.isfile(path):
        return {}
    with open(path, newline="") as fh:
        return {r["run_id"]: r for r in csv.DictReader(fh)}


# What defines the runs of a sweep (a folder resumes only when these match); the rest only judges them.
_RUN_KEYS = ("target", "epsilon", "T", "alpha", "method", "noise", "delay", "y0", "params", "stop", "transient",
             "seed", "observer_start", "plant_fmu", "reference_fmu", "ordering")
_RUN_DEFAULTS = {"ordering": "gauss-seidel"}         # a key a sweep.json written before it existed lacks
_SPEC_FORMAT = "hgadapt sweep 1"


def _prepare_folder(spec, out, fields):
    """Check that ``out`` holds this sweep or none; returns the rows already done (run_id -> row).

    Writes ``sweep.json``; drops (rewriting ``runs.csv`` atomically) a last row cut short by a kill.
    """
    from .._files import write_json
    csv_path = os.path.join(out, "runs.csv")
    spec_path = os.path.join(out, "sweep.json")
    now = {"format": _SPEC_FORMAT, "fields": fields, "spec": spec.to_dict()}
    if os.path.isfile(csv_path):
        stored = None
        try:
            with open(spec_path) as fh:
                stored = json.load(fh)
        except (OSError, ValueError):
            pass
        if not isinstance(stored, dict) or stored.get("format") != _SPEC_FORMAT:
            raise HgadaptError(f"--out {out}: its runs.csv was not written by this version of hgadapt sweep "
                               "(no sweep.json describes it); it is left as it is: choose another --out")
        diff = [k for k in _RUN_KEYS if stored["spec"].get(k, _RUN_DEFAULTS.get(k)) != now["spec"].get(k)]
        if diff:
            said = "; ".join(f"{k}: {stored['spec'].get(k)} there, {now['spec'].get(k)} now" for k in diff)
            raise HgadaptError(f"--out {out} holds another sweep ({said}); a folder holds one sweep: "
                               "choose another --out (or run the same sweep again to resume it)")
        with open(csv_path, newline="") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            body = list(reader)
        if header != fields or stored.get("fields") != fields:
            raise HgadaptError(f"--out {out}: runs.csv has other columns than this sweep writes; "
                               "it is left as it is: choose another --out")
        complete = [r for r in body if len(r) == len(fields) and r[fields.index("status")] in ("ok", "failed")]
        if len(complete) != len(body):         # a row cut short (the process was killed while writing)
            from .._files import atomic_path
            with atomic_path(csv_path) as tmp:
                with open(tmp, "w", newline="") as fh:
                    w = csv.writer(fh)
                    w.writerow(fields)
                    w.writerows(complete)
    write_json(spec_path, now)
    return _read_done(csv_path)


def _check_params(spec, paths):
    """Refuse, before running, a --param the plant FMU (ours or the third-party one) does not have."""
    if not spec.params:
        return
    from fmpy import read_model_description
    md = read_model_description(spec.plant_fmu["path"] if spec.plant_fmu else paths["plant"])
    known = {v.name for v in md.modelVariables if v.causality == "parameter"}
    bad = sorted(set(spec.params) - known)
    if bad:
        plant = spec.plant_fmu["path"] if spec.plant_fmu else paths["plant"]
        raise HgadaptError(f"--param {bad[0]}: {os.path.basename(plant)} has no parameter {bad[0]!r}; "
                           f"its parameters: {', '.join(sorted(known))}")


def done_count(spec, out):
    """(rows in ``out``/runs.csv that belong to ``spec``, runs in ``spec``)."""
    runs = plan_runs(spec)
    done = _read_done(os.path.join(out, "runs.csv"))
    return sum(1 for r in runs if r["run_id"] in done), len(runs)


def sweep(spec, out, scheduler=None, workers=2, progress=True, scheduler_timeout=10.0):
    """Run (or resume) a sweep into folder ``out``; returns every row of ``runs.csv`` (dicts, numbers parsed).

    Parameters
    ----------
    spec : SweepSpec
    out : str
    scheduler : str, optional
        ``tcp://host:port`` of a dask.distributed scheduler; default: local processes.
    workers : int
        Local processes (ignored with a scheduler).
    progress : bool
        A tqdm progress bar on standard error.
    scheduler_timeout : float
        Seconds to wait for the scheduler before giving up (HgadaptError).

    Raises
    ------
    HgadaptError
        Before any run: a folder that holds another sweep (or a runs.csv hgadapt did not
        write), a ``--param`` the plant FMU does not have, an unreachable scheduler.
    KeyboardInterrupt
        After the local workers were terminated; the rows written so far stay, and the
        same call resumes.
    """
    from .._files import write_json
    from .provision import ensure_fmus
    os.makedirs(out, exist_ok=True)
    runs = plan_runs(spec)
    fields = CSV_FIELDS(sorted(spec.params))
    csv_path = os.path.join(out, "runs.csv")
    done = _prepare_folder(spec, out, fields)
    if spec.controller_fmu and spec.plant_fmu and spec.reference_fmu:   # an SSP's loop: nothing to build
        paths = {"controller": spec.controller_fmu, "plant": spec.plant_fmu["path"],
                 "reference": spec.reference_fmu["path"]}
    else:
        paths = ensure_fmus(spec.target, spec.fmu_dir, spec.runtime)    # build once, before the workers start
    _check_params(spec, paths)
    todo = [r for r in runs if r["run_id"] not in done]
    common = {"target": spec.target, "fmu_dir": os.path.abspath(spec.fmu_dir), "stop": spec.stop,
              "transient": spec.transient, "seed": spec.seed, "observer_start": spec.observer_start,
              "runtime": spec.runtime, "plant_fmu": spec.plant_fmu, "reference_fmu": spec.reference_fmu,
              "ordering": spec.ordering, "paths": paths, "controller_fmu": spec.controller_fmu}

    def prepare(common):
        """The benchmarks, computed while the workers start (before any run is submitted)."""
        if not (spec.plant_fmu or spec.reference_fmu):
            common = dict(common, sf_dir=_benchmarks(spec, todo, os.path.join(out, BENCHMARK_FOLDER)))
        return common

    if todo:
        _warm_figures()
    new_file = not os.path.isfile(csv_path)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(runs), initial=len(runs) - len(todo), unit="run", desc="sweep")
    try:
        with open(csv_path, "a", newline="") as fh, \
                contextlib.closing(_execute(todo, common, scheduler, workers, scheduler_timeout, prepare)) as results:
            writer = csv.DictWriter(fh, fieldnames=fields, extrasaction="ignore")
            if new_file:
                writer.writeheader()
                fh.flush()
            for row in results:
                writer.writerow(row)
                fh.flush()
                if bar is not None:
                    bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    rows = [_parse(r) for r in _read_done(csv_path).values()]
    summary = summarize(rows, spec)
    summary["fmus"] = dict(paths, **({"plant": spec.plant_fmu["path"]} if spec.plant_fmu else {}),
                           **({"reference": spec.reference_fmu["path"]} if spec.reference_fmu else {}))
    summary.update(predicted_vs_measured(rows, spec))
    write_json(os.path.join(out, "summary.json"), summary)
    try:
        from .sweep_figures import write_figures
        figures = write_figures(rows, spec, out, summary)
    except ImportError:                 # no matplotlib: the rows and the summary are the result
        figures = []
    summary["figures"] = [os.path.basename(f) for f in figures]
    write_json(os.path.join(out, "summary.json"), summary)
    return rows


def _warm_figures():
    """Import matplotlib and draw one throw-away text (fonts, mathtext) in a thread while the runs go on.

    The figures are drawn once the last run is in; what matplotlib does once per process (about
    half a second here) is then done already.  Without matplotlib nothing happens.
    """
    import threading

    def warm():
        try:
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            from . import sweep_figures  # noqa: F401
        except ImportError:
            return
        fig = Figure(figsize=(1, 1))
        ax = fig.subplots()
        ax.set_yscale("log")
        ax.set_title("$10^{-3}$ 0.5")
        FigureCanvasAgg(fig).draw()

    # Not a daemon: the interpreter waits for it (half a second at most) before it shuts down.  A daemon thread
    # still inside matplotlib's C++ when an interrupted sweep exits is ended by the interpreter's shutdown in a
    # way C++ cannot unwind ("terminate called without an active exception", SIGABRT).
    threading.Thread(target=warm, name="hgadapt-warm-figures", daemon=False).start()


BENCHMARK_FOLDER = "benchmark"
"""The sweep folder's sub-folder of state-feedback benchmarks, one file per group (y0, plant parameters, stop)."""


def _benchmarks(spec, todo, folder):
    """Compute (or find) the state-feedback benchmark of every group of ``todo`` once, in ``folder``.

    A group is what the benchmark depends on (:func:`hgadapt.cosim.metrics.sf_key`): y0, the
    plant parameters and the stop time the run's T makes.  Returns the folder's absolute path,
    where the workers read them (a worker that cannot, on another machine, computes its own).
    """
    from .loop_spec import check_times
    from .metrics import sf_key, store_state_feedback
    keys = set()
    for r in todo:
        try:
            used = check_times(r["T"], spec.stop)[0]
        except HgadaptError:
            continue                   # the run reports it
        keys.add(sf_key(spec.target, r["y0"], r["params"], used))
    for key in sorted(keys):
        store_state_feedback(folder, key)
    return os.path.abspath(folder)


def _connect(scheduler, timeout):
    try:
        from distributed import Client
    except ImportError:
        raise HgadaptError("--scheduler needs dask.distributed: pip install 'hgadapt[dask]'") from None
    try:
        return Client(scheduler, timeout=f"{float(timeout)}s")
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        raise HgadaptError(f"--scheduler {scheduler}: cannot reach it within {float(timeout):g} s "
                           f"({type(exc).__name__}: {exc})") from None


def _warm_worker():
    """Import what a run needs and load the C loop, in a local worker that has just started."""
    from . import closed_loop, metrics  # noqa: F401
    from .master import c_loop_available
    c_loop_available()


def _execute(todo, common, scheduler, workers, scheduler_timeout=10.0, prepare=None):
    """Yield CSV rows as runs finish, on local processes or on a dask cluster.

    ``prepare(common)``, when given, returns the ``common`` the runs get; it is called once the
    workers are there (local ones are started first and warm up meanwhile), before any run is
    submitted.
    """
    prepare = prepare or (lambda c: c)
    if not todo:
        return
    with contextlib.ExitStack() as stack:
        stop = lambda: None  # noqa: E731
        try:
            if scheduler:
                from distributed import as_completed
                from .shipping import check_workers, run_shipped, ship, unship
                client = stack.enter_context(_connect(scheduler, scheduler_timeout))
                futures = {}
                stop = lambda: client.cancel(list(futures))  # noqa: E731
                check_workers(client)                # the same hgadapt everywhere, else refused
                common = prepare(common)
                shipped, plugin = ship(client, common, common["paths"])   # no shared file system needed
                stack.callback(unship, client, plugin)
                futures.update({client.submit(run_shipped, r, shipped, run_one, _failed_row, pure=False): r
                                for r in todo})
                finished = as_completed(list(futures))
            else:
                import multiprocessing
                from concurrent.futures import ProcessPoolExecutor, as_completed
                ctx = multiprocessing.get_context("spawn")    # fresh interpreters: no inherited FMU libraries
                ex = stack.enter_context(ProcessPoolExecutor(max_workers=max(1, int(workers)), mp_context=ctx,
                                                             initializer=_worker_init, initargs=(os.getpid(),)))
                stop = lambda: _stop_pool(ex)  # noqa: E731
                with _sigint_held():                          # the workers are spawned by the submits
                    for _ in range(max(1, int(workers))):
                        ex.submit(_warm_worker)      # the workers start now, while prepare() computes
                common = prepare(common)
                with _sigint_held():
                    futures = {ex.submit(run_one, r, common): r for r in todo}
                finished = as_completed(futures)
            for fut in finished:
                try:
                    row = fut.result()
                except Exception as exc:         # the worker itself died
                    row = _failed_row(futures[fut], f"worker failed: {type(exc).__name__}: {exc}")
                yield row
        except BaseException:                    # KeyboardInterrupt, SIGTERM, or the consumer closed us
            stop()
            raise


def _parse(row):
    """A CSV row with numbers as floats (delay as int), True/False as bools, empty as None."""
    out = {}
    for k, v in row.items():
        if v in ("", None):
            out[k] = None
        elif v in ("True", "False"):
            out[k] = v == "True"
        elif k in ("run_id", "method", "status", "error"):
            out[k] = v
        else:
            try:
                out[k] = int(v) if k == "delay" else float(v)
            except ValueError:
                out[k] = v
    return out


def _counts(rows, metric, tol, max_saturated):
    """runs, failed (stopped early), not_measured (of those, the runs that failed before they measured
    anything: left out of every verdict), diverged (ran to the end but diverged), missed (ran to the end,
    did not diverge, but missed the metric's tolerance or the saturation bound), passed (met the
    criterion): failed + diverged + missed + passed = runs."""
    failed = sum(1 for r in rows if r.get("status") != "ok")
    n_diverged = sum(1 for r in rows if r.get("status") == "ok" and diverged(r))
    passed = sum(1 for r in rows if passes(r, metric, tol, max_saturated))
    return {"runs": len(rows), "failed": failed, "not_measured": sum(1 for r in rows if not was_measured(r)),
            "diverged": n_diverged, "missed": len(rows) - failed - n_diverged - passed, "passed": passed}


def summarize(rows, spec):
    """Windows of epsilon and largest T that meet the tolerance (see the module docstring for the keys)."""
    from ..observer import forward_euler_limit
    from ..targets import example_of
    ex = example_of(spec.target)
    alpha_star = forward_euler_limit(ex.design_defaults.get("alpha") or [float(math.comb(ex.plant.n, i))
                                                                        for i in range(1, ex.plant.n + 1)])
    names = sorted(spec.params)
    groups = {}
    for r in rows:
        groups.setdefault(group_key(r, names), []).append(r)
    out_groups = []
    metric, tol, msat = spec.metric, spec.tolerance, spec.max_saturated
    for key, rs in sorted(groups.items(), key=lambda kv: str(kv[0])):
        by_T, by_eps = {}, {}
        for r in rs:
            by_T.setdefault(number(r["T"]), []).append(r)
            by_eps.setdefault(number(r["epsilon"]), []).append(r)
        window = {}
        for T, rr in sorted(by_T.items()):
            good = sorted(number(r["epsilon"]) for r in rr if passes(r, metric, tol, msat))
            window[f"{T:.6g}"] = {"eps_ok": good, "eps_min": good[0] if good else None,
                                  "eps_max": good[-1] if good else None}
        largest = {}
        for eps, rr in sorted(by_eps.items()):
            good = sorted(number(r["T"]) for r in rr if passes(r, metric, tol, msat))
            largest[f"{eps:.6g}"] = good[-1] if good else None
        group = {"group": dict(key), **_counts(rs, metric, tol, msat),
                 "eps_window_by_T": window, "largest_T_by_eps": largest}
        if spec.alpha is not None:        # T = alpha epsilon: the windows that mean something are per alpha
            by_alpha = {}
            for r in rs:
                by_alpha.setdefault(f"{number(r['alpha']):.6g}", []).append(r)
            group["eps_window_by_alpha"] = {}
            for a, rr in sorted(by_alpha.items(), key=lambda kv: float(kv[0])):
                good = sorted(number(r["epsilon"]) for r in rr if passes(r, metric, tol, msat))
                group["eps_window_by_alpha"][a] = {"eps_ok": good, "eps_min": good[0] if good else None,
                                                   "eps_max": good[-1] if good else None}
            group["largest_alpha_by_eps"] = {}
            for eps, rr in sorted(by_eps.items()):
                good = sorted(float(f"{number(r['alpha']):.6g}") for r in rr if passes(r, metric, tol, msat))
                group["largest_alpha_by_eps"][f"{eps:.6g}"] = good[-1] if good else None
        out_groups.append(group)
    smallest = {}
    for r in rows:
        if passes(r, metric, tol, msat):
            nz = f"{number(r['noise']):.6g}"
            smallest[nz] = min(smallest.get(nz, math.inf), number(r["epsilon"]))
    for nz in {f"{number(r['noise']):.6g}" for r in rows}:
        smallest.setdefault(nz, None)
    return {"axes": spec.to_dict(), "metric": metric, "tolerance": tol, "max_saturated": msat,
            "forward_euler_alpha_star": alpha_star, "counts": _counts(rows, metric, tol, msat), "groups": out_groups,
            "smallest_eps_by_noise": dict(sorted(smallest.items()))}


# ------------------------------------------------------- predicted beside measured
def predicted_vs_measured(rows, spec):
    """``predicted`` and ``measured`` for summary.json (keys in the module docstring)."""
    from .. import limits as L
    from ..targets import example_of
    ex = example_of(spec.target)
    n = ex.plant.n
    alpha = ex.design_defaults.get("alpha") or [float(math.comb(n, i)) for i in range(1, n + 1)]
    p = L.predictions(alpha, n, spec.method)
    predicted = {"forward_euler_r_star": p["forward_euler_r_star"], "limit_by_method": p["limit_by_method"],
                 "peaking_exponents": p["peaking_exponents"], "eps_star_exponent": 1.0 / n,
                 "eps_star_exponent_fixed_T": 2.0 / (2 * n + 1)}
    col, by_panel = panels(rows, spec)

    def limit(rs, method):
        quiet = min(number(r["noise"]) for r in rs)          # the limit from the least noisy runs only
        rq = [r for r in rs if number(r["noise"]) == quiet and was_measured(r)]     # a failed run says nothing
        ratios_ok = [number(r["T"]) / number(r["epsilon"]) for r in rq if not diverged(r)]
        ratios_bad = [number(r["T"]) / number(r["epsilon"]) for r in rq if diverged(r)]
        r_pred = p["limit_by_method"].get(method)
        lo = max(ratios_ok) if ratios_ok else None
        hi = min(ratios_bad) if ratios_bad else None
        if r_pred is None:
            consistent = not ratios_bad if ratios_ok or ratios_bad else None
        else:
            # r* comes from the observer's eigenvalues, a few ulps off (2.0000000000000004 for alpha = 2, 1):
            # a run at T/epsilon = r* itself is marginal, and either verdict there agrees with it
            below, above = r_pred * (1 + 1e-9), r_pred * (1 - 1e-9)
            if lo is None or hi is None:
                consistent = None if (lo is None or lo <= below) and (hi is None or hi >= above) else False
            else:
                consistent = lo <= below and hi >= above
        return quiet, lo, hi, consistent

    by_group = {}
    for (key, s), rs in by_panel.items():
        by_group.setdefault(key, []).extend(rs)
    measured_limit = []
    for key, rs in sorted(by_group.items(), key=lambda kv: str(kv[0])):
        quiet, lo, hi, consistent = limit(rs, dict(key).get("method"))
        measured_limit.append({"group": dict(key), "limit_noise": quiet, "largest_stable_ratio": lo,
                               "smallest_diverged_ratio": hi, "limit_consistent": consistent,
                               "not_measured": sum(1 for r in rs if not was_measured(r))})
    measured = []
    edges = _upper_edges(by_panel, spec, col)
    predicted["upper_edge"] = [{"group": dict(key), "sampling": {col: s}, **edges[(key, s)]}
                               for (key, s) in sorted(by_panel, key=str)]
    for (key, s), rs in sorted(by_panel.items(), key=lambda kv: str(kv[0])):
        quiet, lo, hi, consistent = limit(rs, dict(key).get("method"))
        _, _, _, fit, stars, inside, slope = panel_measure(rs, shown_metric(spec.metric), n)
        passing = [number(r["epsilon"]) for r in rs if passes(r, spec.metric, spec.tolerance, spec.max_saturated)]
        measured.append({"group": dict(key), "sampling": {col: s}, "metric": shown_metric(spec.metric), "limit_noise": quiet,
                         "largest_stable_ratio": lo, "smallest_diverged_ratio": hi, "limit_consistent": consistent,
                         "fit": fit, "eps_star_by_noise": stars, "eps_star_interior": inside,
                         "eps_star_slope": slope, "largest_passing_eps": max(passing) if passing else None,
                         "not_measured": sum(1 for r in rs if not was_measured(r)),
                         "upper_edge_predicted": edges[(key, s)]["edge"]})
    return {"predicted": predicted, "measured": measured, "measured_limit": measured_limit}


def _upper_edges(panels, spec, col):
    """{(group, sampling): {"edge", "note", ...}}: the top of the origin-linearised loop's stable band per panel.

    :mod:`hgadapt.linear_loop` at the panel's T (or T = alpha epsilon), method, delay and plant
    parameters, searched over a decade beyond the grid each way (``searched``): ``edge``, the band's
    ``stable_from`` and the barely stable ``windows`` outside it (:func:`~hgadapt.linear_loop.upper_edge`).
    A necessary bound: the loop cannot be in the high-gain regime above it.  None, with the reason, for another tool's plant (no model
    to linearise) or a plant without a rest point at y = 0.
    """
    from ..errors import DesignError
    from ..linear_loop import LinearLoop, upper_edge
    from ..targets import example_of
    from .metrics import true_theta
    out = {}
    if spec.plant_fmu or spec.reference_fmu:
        return {k: {"edge": None, "note": "the plant or reference is another tool's FMU: no model to linearise"}
                for k in panels}
    ex = example_of(spec.target)
    # The linearisation needs no saturation levels: given ones spare the (slow) level search.
    d = ex.design(S=1.0, S_i=[1.0] * ex.plant.p, search=False)
    loops = {}
    for (key, s), rs in panels.items():
        kd = dict(key)
        params = {k[len("param_"):]: number(v) for k, v in kd.items() if k.startswith("param_") and v not in (None, "")}
        eps = [number(r["epsilon"]) for r in rs]
        lk = (kd.get("method"), tuple(sorted(params.items())))
        try:
            if lk not in loops:
                loops[lk] = LinearLoop(d, ex.physical, true_theta(spec.target, params), method=kd.get("method"),
                                       params=params)
            kw = {"ratio": s} if col == "alpha" else {"T": s}
            e = upper_edge(loops[lk], eps_min=min(eps) / 10, eps_max=max(eps) * 10, delay=int(number(kd.get("delay") or 0)),
                           **kw)
            note = ("stable over the whole span searched" if e["stable_to_end"] else
                    "unstable over the whole span searched" if e["edge"] is None else "necessary bound")
            out[(key, s)] = {"edge": e["edge"], "note": note, "searched": [min(eps) / 10, max(eps) * 10],
                             "stable_from": e["stable_from"], "windows": e["windows"]}
        except DesignError as exc:
            out[(key, s)] = {"edge": None, "note": str(exc)}
    return out
