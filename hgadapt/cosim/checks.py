"""``hgadapt check``: named checks with stated requirements, each a pass or a failure with what was measured.

A CHECKS file (:func:`hgadapt.cosim.config.load_checks`) names the loop, then checks of four kinds:

``cosim``
    One co-simulation (:func:`~hgadapt.cosim.closed_loop.run_loop`) with bounds on its metrics
    (``max`` and ``min`` tables: :data:`~hgadapt.cosim.metrics.METRIC_KEYS` and the sweep's
    :data:`~hgadapt.cosim.sweep.EXTRA_METRICS`, measured after ``transient``, default
    min(5 s, stop / 3) as ``hgadapt cosim``).
``sweep``
    A sweep (:func:`~hgadapt.cosim.sweep.sweep`) with requirements on its summary, in every
    group of its other axes: ``all_pass`` (every run meets the criterion), ``eps_window``
    (``T``, ``contains = [lo, hi]``: the grid epsilons that meet the criterion at that T cover
    [lo, hi] without a hole, from a grid point at or below lo to one at or above hi),
    ``largest_T`` (``epsilon``, ``at_least``: the largest T that meets the criterion at that
    epsilon is at least the bound).
``limits``
    ``hgadapt limits`` (:func:`~hgadapt.cosim.limits.limits`) with the verdicts that must agree
    (``agree``: ``all``, a method's limit by the method's name, or ``upper_edge``,
    ``noise_free_error``, ``peaking``, ``eps_star``, ``eps_star_values``, ``noise_gain``).
    A verdict that comes out *untestable* fails the check: a gate that could not test what it
    was asked to test has not passed (its line, with the reason, is the failure message).  To
    require less, name fewer verdicts.
``regression``
    An FMU against its reference results (:func:`~hgadapt.cosim.regression.regression`):
    ``fmu`` is a kind of the loop (its FMU in ``fmu_dir``, built when missing or stale, as a
    co-simulation builds it) or the path of an FMU; ``files`` the stem of another build's
    files; ``rel_tol`` the tube.

:func:`run_checks` runs every check, each into a folder of its own under ``out`` (the run's
files: ``cosim.csv`` and ``summary.json``; the sweep's folder; ``limits.json``; ``replay.csv``
and ``regression.json``), and returns one :class:`CheckResult` per check.  A check whose run
fails (an FMU refused a step, a run raised) is a failure with the run's reason, never a pass;
the other checks still run.  A check that cannot run for a reason in its input (an FMU
parameter the FMU does not have, missing reference files) is an *error* (bad input), and so is
reported apart.
"""

from __future__ import annotations

import math
import os
import shutil
import time
from dataclasses import dataclass, field

from ..errors import HgadaptError

__all__ = ["CheckResult", "Failure", "run_checks", "run_check", "loop_metrics_of", "bound_failures",
           "regression_checks", "preflight", "check_folders", "exit_status", "MARKER"]

MARKER = ".hgadapt-check"
"""The file that marks a check's folder as hgadapt check's own (only such a folder is replaced)."""


@dataclass
class Failure:
    """One requirement that does not hold: ``what`` (the metric or requirement), ``measured``, ``bound``."""

    what: str
    measured: object
    bound: object
    text: str
    op: str = None          # "<=" or ">=" for a metric's bound

    def to_dict(self):
        return {"what": self.what, "measured": self.measured, "bound": self.bound, "text": self.text, "op": self.op}


@dataclass
class CheckResult:
    """The outcome of one check.

    ``status``: ``passed``, ``failed`` (a requirement does not hold, or the run failed) or
    ``error`` (bad input: the check could not be run as written).  ``failures`` lists the
    requirements that do not hold; ``reason`` why a run failed or could not run;
    ``measured`` what was measured (metric -> value); ``requirements`` what was asked
    (one text each); ``folder`` the check's files.
    """

    name: str
    kind: str
    status: str = "passed"
    failures: list = field(default_factory=list)
    reason: str = None
    measured: dict = field(default_factory=dict)
    requirements: list = field(default_factory=list)
    folder: str = None
    wall_s: float = 0.0

    @property
    def passed(self):
        return self.status == "passed"

    def lines(self):
        """One line per failure: check, metric, measured value, bound (or the run's reason)."""
        if self.status == "passed":
            return []
        if self.reason and not self.failures:
            word = "ERROR" if self.status == "error" else "FAIL"
            return [f"{word} {self.name}: {self.reason}"]
        return [f"FAIL {self.name}: {f.text}" for f in self.failures]

    def to_dict(self):
        return {"name": self.name, "kind": self.kind, "status": self.status, "reason": self.reason,
                "failures": [f.to_dict() for f in self.failures], "measured": self.measured,
                "requirements": self.requirements, "folder": self.folder, "wall_s": self.wall_s}


def _g(v):
    """A measured value or a bound, printed."""
    if v is None:
        return "none"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_g(x) for x in v) + "]"
    return str(v)


# ----------------------------------------------------------------------------- cosim
def loop_metrics_of(spec, run, info, transient=None, benchmark=True):
    """Every metric a cosim check (and :mod:`hgadapt.testing`) can bound, of one run of ``spec``.

    :func:`~hgadapt.cosim.metrics.loop_metrics` (against the target's true theta) and, with
    ``benchmark``, the distances from the continuous-time state-feedback solution
    (``sf_distance_y``, ``sf_distance_theta``) and :func:`~hgadapt.cosim.sweep.benchmark_metrics`
    (``rms_e_sf``, ``rms_e_excess``, ``sf_rms_distance_y``); over t >= ``transient`` (default
    min(5 s, stop / 3), as ``hgadapt cosim``).  None where a metric has no value (no benchmark
    asked for, none for a third-party plant, or it could not be computed).  The benchmark is a
    continuous-time simulation (seconds; cached per process): ask for it only when bounding one
    of those metrics.
    """
    from .metrics import loop_metrics, state_feedback_solution, true_theta
    from .sweep import BENCHMARK_METRICS, benchmark_metrics
    if transient is None:
        transient = min(5.0, info["stop"] / 3)
    res = run.result
    third = bool(spec.plant_fmu or spec.reference_fmu)
    theta = [math.nan] * info["p"] if spec.plant_fmu else true_theta(spec.target, spec.plant)
    sf = None
    if benchmark and not third and len(res):
        sf = state_feedback_solution(spec.target, spec.y0, spec.plant, info["stop"])
    metrics = loop_metrics(res, theta, info["T"], transient, sf)
    metrics.update(benchmark_metrics(res, sf, transient))
    if sf is None:
        metrics.update(dict.fromkeys(BENCHMARK_METRICS))
    metrics["transient"] = transient
    return metrics


def bound_failures(measured, maximum=None, minimum=None):
    """The bounds that do not hold: a list of :class:`Failure` (a value that is None or NaN never holds)."""
    out = []
    for side, bounds in (("max", maximum or {}), ("min", minimum or {})):
        for metric, bound in bounds.items():
            v = measured.get(metric)
            ok = v is not None and not (isinstance(v, float) and math.isnan(v)) and \
                (v <= bound if side == "max" else v >= bound)
            if not ok:
                rel = ">" if side == "max" else "<"
                word = "at most" if side == "max" else "at least"
                if v is None or (isinstance(v, float) and math.isnan(v)):
                    text = f"{metric} could not be measured (bound: {word} {_g(bound)})"
                else:
                    text = f"{metric} = {_g(v)} {rel} {side} {_g(bound)}"
                out.append(Failure(metric, v, bound, text, "<=" if side == "max" else ">="))
    return out


def _loop_spec(check, loop):
    from .loop_spec import LoopSpec
    kw = {k: check[k] for k in ("epsilon", "T", "stop", "method", "delay", "noise", "seed", "y0", "mode",
                                "observer_start", "controller", "plant", "reference") if k in check}
    for k in ("target", "fmu_dir", "runtime", "plant_fmu", "reference_fmu"):
        if loop.get(k) is not None:
            kw[k] = loop[k]
    return LoopSpec(**kw)


def _run_cosim(check, res, folder):
    from .closed_loop import run_loop
    from .._files import write_json
    spec = _loop_spec(check, check["loop"])
    res.requirements = [f"{m} <= {_g(b)}" for m, b in check["max"].items()] + \
                       [f"{m} >= {_g(b)}" for m, b in check["min"].items()]
    run, info = run_loop(spec)
    from .sweep import BENCHMARK_METRICS
    bounded = set(check["max"]) | set(check["min"])
    metrics = loop_metrics_of(spec, run, info, check.get("transient"), benchmark=bool(bounded & set(BENCHMARK_METRICS)))
    tag = "_failed" if run.failed else ""
    run.result.to_csv(os.path.join(folder, f"cosim{tag}.csv"))
    write_json(os.path.join(folder, f"summary{tag}.json"),
               {"status": run.report["status"], "spec": spec.to_dict(), "T": info["T"], "stop": info["stop"],
                "metrics": metrics, "report": run.report, "fmus": info["paths"]})
    res.measured = {m: metrics.get(m) for m in list(check["max"]) + list(check["min"])}
    if run.failed:
        f = run.report["failure"]
        res.status = "failed"
        res.reason = f"the run failed: {f['fmu']} at t = {f['time']:.6g} ({f['status']}): {f['message']}"
        return
    res.failures = bound_failures(metrics, check["max"], check["min"])


# ----------------------------------------------------------------------------- sweep
def _group_text(group):
    shown = {k: v for k, v in group.items() if v not in (None, "")}
    return ", ".join(f"{k}={v}" for k, v in shown.items())


def _window_failure(group, w, rows_by_T, T):
    """None, or the Failure of eps_window in one group."""
    lo, hi = w["contains"]
    grid = sorted(rows_by_T)
    below = [e for e in grid if e <= lo * (1 + 1e-12)]
    above = [e for e in grid if e >= hi * (1 - 1e-12)]
    ok_set = {e for e, ok in rows_by_T.items() if ok}
    passing = sorted(ok_set)
    shown = f"[{_g(passing[0])}, {_g(passing[-1])}]" if passing else "none"
    holes = []
    if below and above:
        span = [e for e in grid if below[-1] <= e <= above[0]]
        holes = [e for e in span if e not in ok_set]
        if not holes:
            return None
    where = f" ({_group_text(group)})" if group else ""
    extra = f", failing inside at epsilon {', '.join(_g(e) for e in holes)}" if holes and passing else ""
    return Failure(f"eps_window at T = {_g(T)}", passing, [lo, hi],
                   f"eps_window at T = {_g(T)}{where} = {shown}{extra}; required to contain [{_g(lo)}, {_g(hi)}]")


def _run_sweep(check, res, folder):
    from .sweep import SweepSpec, sweep
    from .verdicts import number, passes
    loop = check["loop"]
    kw = {k: check[k] for k in ("epsilon", "T", "noise", "y0", "stop", "transient", "metric", "tolerance",
                                "max_saturated", "seed", "observer_start", "delay") if k in check}
    if "method" in check:
        kw["method"] = check["method"]
    spec = SweepSpec(loop.get("target", "example3"), fmu_dir=loop.get("fmu_dir") or "build",
                     runtime=loop.get("runtime"), plant_fmu=loop.get("plant_fmu"),
                     reference_fmu=loop.get("reference_fmu"), **kw)
    req = check["require"]
    res.requirements = (["every run meets the criterion"] if req.get("all_pass") else []) + \
        [f"eps_window at T = {_g(w['T'])} contains [{_g(w['contains'][0])}, {_g(w['contains'][1])}]"
         for w in req.get("eps_window", [])] + \
        [f"largest_T at epsilon = {_g(r['epsilon'])} >= {_g(r['at_least'])}" for r in req.get("largest_T", [])]
    rows = sweep(spec, folder, workers=check.get("workers", 2), progress=False)
    import json
    with open(os.path.join(folder, "summary.json")) as fh:
        summary = json.load(fh)
    c = summary["counts"]
    res.measured = {"runs": c["runs"], "passed": c["passed"], "failed": c["failed"], "diverged": c["diverged"],
                    "criterion": f"{summary['metric']} <= {summary['tolerance']:g}, saturated_fraction <= "
                                 f"{summary['max_saturated']:g}"}
    if c["runs"] and c["failed"] == c["runs"]:
        first = next((r.get("error") for r in rows if r.get("error")), "")
        res.status = "failed"
        res.reason = f"every run of the sweep failed; the first said: {first}"
        return
    metric, tol, msat = spec.metric, spec.tolerance, spec.max_saturated
    fails = []
    if req.get("all_pass") and c["passed"] != c["runs"]:
        bad = [r for r in rows if not passes(r, metric, tol, msat)]
        first = bad[0]
        what = "failed" if first.get("status") != "ok" else f"{metric} = {_g(number(first.get(metric)))}"
        fails.append(Failure("all_pass", f"{c['passed']} of {c['runs']}", c["runs"],
                             f"all_pass: {c['passed']} of {c['runs']} runs meet the criterion ({res.measured['criterion']}); "
                             f"the first that does not: epsilon = {_g(number(first['epsilon']))}, T = "
                             f"{_g(number(first['T']))}: {what}"))
    names = sorted(spec.params)
    from .verdicts import group_key
    groups = {}
    for r in rows:
        groups.setdefault(group_key(r, names), []).append(r)
    for key, rs in sorted(groups.items(), key=lambda kv: str(kv[0])):
        group = dict(key) if len(groups) > 1 else {}
        for w in req.get("eps_window", []):
            at_T = {number(r["epsilon"]): passes(r, metric, tol, msat) for r in rs
                    if abs(number(r["T"]) - w["T"]) <= 1e-9 * w["T"]}
            f = _window_failure(group, w, at_T, w["T"])
            if f is not None:
                fails.append(f)
        for q in req.get("largest_T", []):
            good = [number(r["T"]) for r in rs if abs(number(r["epsilon"]) - q["epsilon"]) <= 1e-9 * q["epsilon"]
                    and passes(r, metric, tol, msat)]
            largest = max(good) if good else None
            if largest is None or largest < q["at_least"] * (1 - 1e-12):
                where = f" ({_group_text(group)})" if group else ""
                fails.append(Failure(f"largest_T at epsilon = {_g(q['epsilon'])}", largest, q["at_least"],
                                     f"largest_T at epsilon = {_g(q['epsilon'])}{where} = {_g(largest)} < "
                                     f"at_least {_g(q['at_least'])}"))
    res.failures = fails


# ----------------------------------------------------------------------------- limits
def _matches(key, prediction):
    from ..observer import METHODS
    prefixes = {"upper_edge": ("upper edge of epsilon",), "noise_free_error": ("noise-free estimation error",),
                "peaking": ("peaking",), "eps_star": ("eps* ~ noise",), "eps_star_values": ("eps* values",),
                "noise_gain": ("c2 =",)}
    if key in METHODS:
        return prediction.startswith((f"{key} limit", f"{key} has no limit"))
    return prediction.startswith(prefixes[key])


def _run_limits(check, res, folder):
    from .limits import LimitsSpec, limits
    loop = check["loop"]
    kw = {k: check[k] for k in ("T", "methods", "noise", "ratio", "scan_eps", "seed", "workers") if k in check}
    spec = LimitsSpec(loop.get("target", "example3"), fmu_dir=loop.get("fmu_dir") or "build",
                      runtime=loop.get("runtime"), **kw)
    rep = limits(spec, out=folder, parts=tuple(check["parts"]))
    verdicts = rep["verdicts"]
    res.requirements = [f"{a} agrees" for a in check["agree"]]
    res.measured = {v["prediction"]: v["status"] for v in verdicts}
    wanted = []
    for key in check["agree"]:
        if key == "all":
            wanted += [(v["prediction"], v) for v in verdicts]
            continue
        found = [v for v in verdicts if _matches(key, v["prediction"])]
        if not found:
            res.failures.append(Failure(key, None, "agree", f"{key}: limits gave no verdict on it "
                                                            "(untestable: it cannot pass)"))
        wanted += [(key, v) for v in found]
    seen = set()
    for key, v in wanted:
        if id(v) in seen or v["status"] == "agree":
            continue
        seen.add(id(v))                     # a verdict named twice (by "all" and by its name) fails once
        word = "DISAGREE" if v["status"] == "disagree" else "untestable (a gate that cannot test does not pass)"
        res.failures.append(Failure(v["prediction"], v["status"], "agree",
                                    f"{v['prediction']}: {word}: {v['line']}"))
    if rep["counts"]["failed"] and rep["counts"]["failed"] == rep["counts"]["runs"]:
        res.status, res.reason = "failed", f"every one of the {rep['counts']['runs']} limits runs failed"


# ----------------------------------------------------------------------------- regression
def _fmu_of(check):
    """The FMU a regression check runs: a path, or the loop's FMU of that kind (built when missing or stale)."""
    from ..targets import KINDS
    if check["fmu"] not in KINDS:
        if not os.path.isfile(check["fmu"]):
            raise HgadaptError(f"fmu = {check['fmu']}: no such FMU")
        return check["fmu"]
    from .provision import ensure_fmus
    loop = check["loop"]
    paths = ensure_fmus(loop.get("target", "example3"), loop.get("fmu_dir") or "build", loop.get("runtime"))
    return paths[check["fmu"]]


def _run_regression(check, res, folder):
    from .regression import regression
    fmu = _fmu_of(check)
    rep = regression(fmu, files=check.get("files"), rel_tol=check.get("rel_tol"), out=folder)
    tol = rep["rel_tol"]
    res.requirements = [f"every output of {os.path.basename(fmu)} within RelTol {tol:g} x its largest |value| "
                        f"of {os.path.basename(rep['files']['ref'])}"]
    w = rep.get("worst")
    res.measured = {"fmu": fmu, "identical": rep["identical"], "worst": w,
                    "max_deviation": rep["signals"][w]["max_deviation"] if w else None,
                    "tube": rep["signals"][w]["tube"] if w else None}
    if rep["failed_run"]:
        res.status, res.reason = "failed", rep["message"]
        return
    if not rep["passed"]:
        if "time_mismatch" in rep or not rep["signals"]:
            res.status, res.reason = "failed", rep["message"]
            return
        res.failures = [Failure(name, s["max_deviation"], s["tube"],
                                f"{name} deviates by {_g(s['max_deviation'])} at t = {s['worst_time']:.6g} s > tube "
                                f"{_g(s['tube'])} (RelTol {tol:g} x max|{name}| {_g(s['scale'])})")
                        for name, s in rep["signals"].items() if s["max_deviation"] > s["tube"]]


_RUNNERS = {"cosim": _run_cosim, "sweep": _run_sweep, "limits": _run_limits, "regression": _run_regression}


def _fresh_folder(path):
    """An empty folder at ``path`` for one check's files; an old one is replaced only if hgadapt check wrote it."""
    if os.path.exists(path):
        if not os.path.isfile(os.path.join(path, MARKER)):
            raise HgadaptError(f"{path} exists and was not written by hgadapt check: choose another --out "
                               "(a check's folder is replaced on every run)")
        shutil.rmtree(path)
    os.makedirs(path)
    with open(os.path.join(path, MARKER), "w") as fh:
        fh.write("written by hgadapt check; replaced on the next run\n")
    return path


def check_folders(checks, out):
    """Refuse, before anything runs, an ``out`` whose check folders hold files hgadapt check did not write."""
    for c in checks:
        path = os.path.join(out, c["name"])
        if os.path.exists(path) and not os.path.isfile(os.path.join(path, MARKER)):
            raise HgadaptError(f"--out {out}: {path} exists and was not written by hgadapt check: choose "
                               "another --out (a check's folder is replaced on every run)")


def regression_checks(fmus):
    """The regression checks of ``hgadapt check --fmu X.fmu``: one per FMU, named after its file."""
    out = []
    for path in fmus:
        name = os.path.basename(str(path))
        name = name[:-4] if name.endswith(".fmu") else name
        out.append({"name": f"regression-{name}", "kind": "regression", "loop": {}, "fmu": os.path.abspath(path)})
    return out


def preflight(checks):
    """Refuse, before anything runs, what can be seen to be bad input (HgadaptError, one line).

    Two checks of one name; a regression check's FMU given by path that is missing, or whose
    reference files are missing or unreadable (naming the file).
    """
    from ..targets import KINDS
    seen = set()
    for c in checks:
        if c["name"] in seen:
            raise HgadaptError(f"two checks are named {c['name']!r} (each check's name names its folder)")
        seen.add(c["name"])
        if c["kind"] == "regression" and c["fmu"] not in KINDS:
            from .regression import read_reference
            if not os.path.isfile(c["fmu"]):
                raise HgadaptError(f"check {c['name']!r}: fmu = {c['fmu']}: no such FMU")
            read_reference(c["fmu"], c.get("files"))


def run_check(check, out):
    """Run one check (a dict of :func:`~hgadapt.cosim.config.load_checks`) into ``out/<name>``; never raises."""
    res = CheckResult(check["name"], check["kind"])
    t0 = time.perf_counter()
    try:
        res.folder = _fresh_folder(os.path.abspath(os.path.join(out, check["name"])))
        _RUNNERS[check["kind"]](check, res, res.folder)
    except HgadaptError as exc:
        res.status, res.reason = "error", f"bad input: {exc}"
    except KeyboardInterrupt:
        raise
    except Exception as exc:          # a run that raised: a failed check with the reason, never a pass
        res.status, res.reason = "failed", f"the run raised {type(exc).__name__}: {exc}"
    if res.status == "passed" and res.failures:
        res.status = "failed"
    res.wall_s = time.perf_counter() - t0
    return res


def run_checks(checks, out, echo=None):
    """Run every check, in order, each into ``out/<name>``; returns the list of :class:`CheckResult`.

    ``echo(result)``, when given, is called after each check.
    """
    os.makedirs(out, exist_ok=True)
    check_folders(checks, out)
    results = []
    for c in checks:
        r = run_check(c, out)
        results.append(r)
        if echo is not None:
            echo(r)
    return results


def exit_status(results):
    """0 when every check passed, 2 when one could not run as written (bad input), else 1."""
    if any(r.status == "error" for r in results):
        return 2
    return 1 if any(r.status != "passed" for r in results) else 0
