"""Co-simulation tests in a user's own pytest suite: a test in about five lines.

::

    from hgadapt.testing import assert_tracks, grid, run_loop

    def test_my_loop_tracks():
        run = run_loop("examples/my_plant.py", T=1e-3, stop=10, y0=0.3)
        assert_tracks(run, rms_e=0.02)

    @grid(epsilon=[0.005, 0.01], T=[1e-3, 2e-3])
    def test_window(epsilon, T):
        run_loop("example3", epsilon=epsilon, T=T, stop=8, max={"rms_e": 0.1})

- :func:`run_loop`: one closed-loop co-simulation (the keywords of
  :class:`~hgadapt.cosim.loop_spec.LoopSpec`) with its metrics, and requirements on them
  (``max`` and ``min``: metric -> bound) asserted when given; a run that fails is an
  AssertionError with the run's reason, never a pass (unless ``allow_failure``).
- :func:`assert_tracks`: the run did not fail, did not diverge, and its tracking error
  (``rms_e``, and any other metric given) is within the bounds.
- :func:`grid`: ``pytest.mark.parametrize`` over epsilon x T, with readable ids.

A failure message says what was expected and what was measured, e.g.
``example3 (T = 0.001, epsilon = 0.005, y0 = 0.45): expected rms_e <= 0.01 after t = 2.67 s,
measured 0.0829``.  The metrics are those of ``hgadapt check``'s cosim checks
(:func:`hgadapt.cosim.checks.loop_metrics_of`).

The pytest plugin (:mod:`hgadapt.testing.plugin`, registered as the ``pytest11`` entry point
``hgadapt``, so pytest loads it wherever hgadapt is installed) adds the options
``--hgadapt-fmus DIR`` (where the FMUs are, built there when missing or stale; default
``build``) and ``--hgadapt-runtime native|python``, and the fixture ``hgadapt_loop``
(:func:`run_loop` with those options).
"""

from __future__ import annotations

import math

__all__ = ["run_loop", "assert_tracks", "grid", "LoopRun", "configure"]

_DEFAULTS = {"fmu_dir": "build", "runtime": None}


def configure(fmu_dir=None, runtime=None):
    """Set the defaults of :func:`run_loop`: the FMU folder and the runtime (the plugin's options)."""
    if fmu_dir is not None:
        _DEFAULTS["fmu_dir"] = str(fmu_dir)
    if runtime is not None:
        _DEFAULTS["runtime"] = runtime


class LoopRun:
    """One co-simulation run by :func:`run_loop`.

    Attributes
    ----------
    result : hgadapt.result.Result
        The recorded signals (``time``, ``y``, ``yr``, ``e``, ``u``, ``v``, ``theta_hat_*``, ...).
    metrics : dict
        Metric -> value (``rms_e``, ``max_e``, ``peak_u``, ``saturated_fraction``,
        ``theta_error_final``, ...; ``transient``: where the window of rms_e and max_e starts).
    report : dict
        The master's report (``status``, ``steps``, ``failure``, ``messages``).
    spec : LoopSpec
    info : dict
        ``T``, ``stop``, ``n``, ``p``, ``paths`` (the FMUs that ran).
    """

    def __init__(self, spec, run, info, metrics):
        self.spec, self.info, self.metrics = spec, info, metrics
        self.result, self.report = run.result, run.report

    @property
    def failed(self):
        return self.report["status"] != "ok"

    def describe(self):
        """The target and what differs from the defaults, for messages: ``example3 (T = 0.001, y0 = 0.45)``."""
        import os
        s = self.spec
        parts = [f"T = {self.info['T']:g}"]
        for key in ("epsilon", "method", "noise", "delay", "y0", "mode"):
            v = getattr(s, key)
            default = {"method": "forward_euler", "noise": 0.0, "delay": 0, "y0": 0.0, "mode": "output"}.get(key)
            if v is not None and v != default:
                parts.append(f"{key} = {v:g}" if isinstance(v, float) else f"{key} = {v}")
        return f"{os.path.basename(str(s.target))} ({', '.join(parts)})"

    def failure_text(self):
        f = self.report.get("failure") or {}
        return (f"the co-simulation failed: {f.get('fmu')} at t = {f.get('time', math.nan):.6g} s "
                f"({f.get('status')}): {f.get('message')}")

    def __repr__(self):
        return f"<LoopRun {self.describe()}: {self.report['status']}, rms_e {self.metrics.get('rms_e')}>"


#: The metrics measured after the transient (the others over the whole run).
_WINDOWED = ("rms_e", "max_e", "saturated_fraction", "rms_e_sf", "rms_e_excess", "sf_rms_distance_y")


def _expected(run, failures):
    t = run.metrics.get("transient")
    lines = []
    for f in failures:
        after = f" after t = {t:.3g} s" if t is not None and f.what in _WINDOWED else ""
        lines.append(f"expected {f.what} {f.op} {f.bound:g}{after}, measured {_num(f.measured)}")
    return f"{run.describe()}: " + "; ".join(lines)


def _num(v):
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "nothing (the metric has no value for this run)"
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def run_loop(target="example3", *, max=None, min=None, transient=None, benchmark=None, allow_failure=False,
             fmu_dir=None, runtime=None, **loop):
    """Run one closed-loop co-simulation and return a :class:`LoopRun`; assert ``max`` / ``min`` when given.

    Parameters
    ----------
    target : str
        ``example1`` .. ``example3`` or a design file (its FMUs are built when missing or stale).
    max, min : dict, optional
        Metric -> bound: the run must have metric <= bound (``max``) or >= bound (``min``).
        The metrics of :data:`hgadapt.cosim.metrics.METRIC_KEYS` and
        :data:`hgadapt.cosim.sweep.EXTRA_METRICS`.
    transient : float, optional
        The window of rms_e, max_e and saturated_fraction starts here (default min(5 s, stop / 3)).
    benchmark : bool, optional
        Compute the continuous-time state-feedback benchmark (``sf_distance_y`` and the like;
        seconds of simulation).  Default: when ``max`` or ``min`` bounds one of those metrics.
    allow_failure : bool
        Return a run whose co-simulation failed instead of raising AssertionError.
    fmu_dir, runtime : optional
        Default: the plugin's ``--hgadapt-fmus`` and ``--hgadapt-runtime`` (else ``build`` and
        the native runtime when a C compiler is available).
    **loop
        :class:`~hgadapt.cosim.loop_spec.LoopSpec` keywords: ``epsilon``, ``T``, ``stop``,
        ``method``, ``delay``, ``noise``, ``seed``, ``y0``, ``mode``, ``observer_start``,
        ``controller``, ``plant``, ``reference`` (FMU parameters), ``plant_fmu``, ...

    Raises
    ------
    AssertionError
        A bound that does not hold (the message says what was expected and what was measured),
        a run that failed.
    HgadaptError
        Bad input (an unknown metric, a parameter the FMU does not have, ...).
    """
    __tracebackhide__ = True            # pytest shows the test's line, not this helper's
    from ..cosim.checks import bound_failures, loop_metrics_of
    from ..cosim.closed_loop import run_loop as _run
    from ..cosim.loop_spec import LoopSpec
    from ..cosim.metrics import METRIC_KEYS
    from ..cosim.sweep import BENCHMARK_METRICS, EXTRA_METRICS
    from ..errors import HgadaptError
    known = set(METRIC_KEYS) | set(EXTRA_METRICS)
    bounded = set(max or {}) | set(min or {})
    unknown = sorted(bounded - known)
    if unknown:
        raise HgadaptError(f"unknown metric {unknown[0]!r}: choose from {', '.join(sorted(known - {'diverged'}))}")
    if benchmark is None:
        benchmark = bool(bounded & set(BENCHMARK_METRICS))
    spec = LoopSpec(target=target, fmu_dir=fmu_dir or _DEFAULTS["fmu_dir"], runtime=runtime or _DEFAULTS["runtime"],
                    **loop)
    run, info = _run(spec)
    out = LoopRun(spec, run, info, loop_metrics_of(spec, run, info, transient, benchmark=benchmark))
    if out.failed and not allow_failure:
        raise AssertionError(f"{out.describe()}: {out.failure_text()}")
    failures = bound_failures(out.metrics, max, min)
    if failures:
        raise AssertionError(_expected(out, failures))
    return out


def assert_tracks(run, rms_e=0.01, **max_bounds):
    """Assert that ``run`` (a :class:`LoopRun`) tracks: it did not fail or diverge, and rms_e <= ``rms_e``.

    Further keywords bound other metrics from above (``max_e=0.05``, ``peak_u=12``,
    ``saturated_fraction=0.01``).  The AssertionError says what was expected and what was
    measured.
    """
    __tracebackhide__ = True
    from ..cosim.checks import bound_failures
    if run.failed:
        raise AssertionError(f"{run.describe()}: expected a run that tracks; {run.failure_text()}")
    if run.metrics.get("diverged"):
        raise AssertionError(f"{run.describe()}: expected a run that tracks; it diverged (|e| = "
                             f"{_num(run.metrics.get('max_e'))} at most after t = {run.metrics['transient']:.3g} s, "
                             f"v saturated {_num(run.metrics.get('saturated_fraction'))} of the time)")
    bounds = dict(max_bounds, rms_e=rms_e) if rms_e is not None else dict(max_bounds)
    failures = bound_failures(run.metrics, bounds)
    if failures:
        raise AssertionError(_expected(run, failures))


def grid(epsilon, T):
    """``pytest.mark.parametrize("epsilon, T", ...)`` over every (epsilon, T) pair, ids like ``eps0.005-T0.001``."""
    import itertools

    import pytest
    pairs = list(itertools.product([float(e) for e in epsilon], [float(t) for t in T]))
    return pytest.mark.parametrize(("epsilon", "T"), pairs, ids=[f"eps{e:g}-T{t:g}" for e, t in pairs])
