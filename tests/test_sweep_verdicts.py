"""Failed is not diverged (issue 18): a run that failed before it measured anything carries ``diverged``
empty and is left out of the windows, the limit and the figures, counted apart.  Hand-made rows (fast tier)."""

import math

import numpy as np

from hgadapt.cosim import sweep_figures as F
from hgadapt.cosim.sweep import SweepSpec, predicted_vs_measured, summarize
from hgadapt.cosim.verdicts import diverged, measured, passes

T = 1e-2
# Example 3's forward-Euler limit r* = 1/3: stable at T/eps = 0.1 and 0.2, a failed run at 0.25 (below r*), a
# diverged run at 1.0 (above r*).
EPS = [0.1, 0.05, 0.04, 0.01]


def _row(eps, status="ok", div=False, rms_e=1e-3, sat=0.0):
    failed_early = status != "ok" and div is None
    return {"run_id": f"{eps}", "epsilon": eps, "T": T, "alpha": T / eps, "method": "forward_euler", "noise": 0.0,
            "delay": 0, "y0": 0.0, "status": status, "error": "stopped" if status != "ok" else "", "diverged": div,
            "rms_e": None if failed_early else rms_e, "max_e": None if failed_early else 3 * rms_e,
            "peak_u": None if failed_early else 1.0, "peak_v": None if failed_early else 2.0,
            "saturated_fraction": None if failed_early else sat, "sf_distance_y": None, "sf_rms_distance_y": None}


def _rows(failed_marked_diverged=False):
    failed = _row(0.04, status="failed", div=True if failed_marked_diverged else None)
    return [_row(0.1), _row(0.05), failed, _row(0.01, div=True, rms_e=1.0, sat=0.9)]


def _spec():
    return SweepSpec("example3", epsilon=EPS, T=[T], metric="rms_e", tolerance=0.01)


def test_measured_reads_the_csv_text_and_an_unmeasured_row_never_passes():
    assert measured({"diverged": "True"}) and measured({"diverged": "False"}) and measured({"diverged": False})
    assert not measured({"diverged": ""}) and not measured({"diverged": None}) and not measured({})
    row = dict(_row(0.04), diverged=None)            # even with a metric inside the tolerance
    assert not diverged(row) and not passes(row, "rms_e", 0.01, 0.01)


def test_a_failed_run_is_left_out_of_the_limit_and_counted_apart():
    s = _spec()
    (lim,) = predicted_vs_measured(_rows(), s)["measured_limit"]
    assert math.isclose(lim["largest_stable_ratio"], 0.2) and lim["smallest_diverged_ratio"] == 1.0
    assert lim["limit_consistent"] is True and lim["not_measured"] == 1
    # read as diverged (before issue 18), the failed run put the limit below r*: "does not bracket r*"
    (old,) = predicted_vs_measured(_rows(failed_marked_diverged=True), s)["measured_limit"]
    assert math.isclose(old["smallest_diverged_ratio"], 0.25) and old["limit_consistent"] is False
    summary = summarize(_rows(), s)
    assert summary["counts"] == {"runs": 4, "failed": 1, "not_measured": 1, "diverged": 1, "missed": 0, "passed": 2}
    # a run to the end that did not diverge but is over the tolerance (or the saturation bound): missed
    rows = _rows() + [_row(0.2, rms_e=0.05), _row(0.3, sat=0.5)]
    counts = summarize(rows, SweepSpec("example3", epsilon=EPS + [0.2, 0.3], T=[T], metric="rms_e",
                                       tolerance=0.01))["counts"]
    assert counts["missed"] == 2 and counts["passed"] == 2
    assert counts["failed"] + counts["diverged"] + counts["missed"] + counts["passed"] == counts["runs"] == 6
    (group,) = summary["groups"]
    assert group["eps_window_by_T"]["0.01"]["eps_ok"] == [0.05, 0.1]
    assert group["not_measured"] == 1


def test_the_figures_draw_a_failed_run_as_failed_never_as_diverged():
    s, rows = _spec(), _rows()
    fig = F.metric_map(rows, s, "rms_e", 1 / 3)
    marks = [a for ax in fig.axes for a in ax.get_children() if a.get_gid() == "diverged"]
    assert len(marks) == 1                                  # the one run that diverged, not the failed one
    assert F.cell_category(rows[2], "rms_e", 0.01, 0.01) == "failed run"
    fig = F.error_vs_epsilon_figure((("method", "forward_euler"),), [(T, rows)], s, 3)
    (ax,) = [a for a in fig.axes if a.lines]
    assert "1 failed run left out" in ax.get_title()
    xs = np.asarray(ax.lines[0].get_xdata(), dtype=float)
    assert 0.04 not in xs                                   # the failed run's epsilon is no point of the curve


def test_a_run_at_the_limit_itself_agrees_with_it():
    """Example 2's r* (alpha = 1, 1) is 1 mathematically and 1.0000000000000002 as computed: a run diverged
    at T/epsilon = 1 exactly sits on the limit, and the measured limit brackets r* all the same; one
    diverged clearly below r* does not."""
    def row(eps, div):
        return dict(_row(eps, div=div, rms_e=1.0 if div else 1e-3), T=0.01, alpha=0.01 / eps)
    spec = SweepSpec("example2", epsilon=[0.02, 0.01], T=[0.01], metric="rms_e", tolerance=0.01)
    (lim,) = predicted_vs_measured([row(0.02, False), row(0.01, True)], spec)["measured_limit"]
    assert lim["smallest_diverged_ratio"] == 1.0 and lim["limit_consistent"] is True
    spec = SweepSpec("example2", epsilon=[0.02, 0.0102], T=[0.01], metric="rms_e", tolerance=0.01)
    (lim,) = predicted_vs_measured([row(0.02, False), row(0.0102, True)], spec)["measured_limit"]
    assert lim["limit_consistent"] is False                 # diverged at T/epsilon = 0.98 < r*
