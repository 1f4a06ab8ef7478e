"""Reproduce the simulations of Khalil (1996), Section VI (Figs. 1-8), plus Example 1.

:func:`reproduce` runs every case, writes PNGs mirroring the paper's figures
(same signals and time windows) and ``metrics.json``, and returns the metrics
and the results so that tests can inspect them.

``metrics.json`` keys (seconds, signals in the paper's units):

- ``fig1_2``: ``ahat_at_20s``, ``max_abs_e_40_50s``
- ``fig3_5``: ``ahat_at_50s``, ``chat_at_50s``, ``u_max_abs_0_0p3s``,
  ``u_saturated_seconds`` (total time with |u| at S over the run),
  ``e2hat_min_0_0p3s``
- ``fig6``: ``max_abs_e_10_14s_y0_0p45``, ``max_abs_e_10_14s_y0_1``
- ``fig7``: ``v_saturation_intervals_0_0p5s`` (maximal intervals in 0-0.5 s with
  |v| at its level; a jump from +S to -S starts a new interval)
- ``fig8``: ``max_abs_y_state_minus_output``
- ``example1``: ``max_abs_e_last_5s``, ``max_abs_e``, ``v_max_abs``, ``saturation_levels``
  (``S``, ``S_i``), ``t_end``, ``observer_start``, and ``with_q0_zero`` (the same three
  error/control figures for the run whose observer starts at q(0) = 0)
- ``levels``: for Examples 2 and 3 the paper's saturation levels beside the
  numerically computed ones (``paper``, ``computed``, ``max_found``, ``check_passed``)
- ``seconds``: wall time of each case
"""

from __future__ import annotations

import os
import time

import numpy as np

from ._files import atomic_path, write_json
from .examples import get_example
from .simulate import consistent_q0, simulate

__all__ = ["reproduce", "saturation_intervals", "saturated_seconds"]


def saturation_intervals(result, t0, t1):
    """Number of maximal intervals in [t0, t1] during which |v| sits at its saturation level."""
    w = result.window(t0, t1)
    s = np.where(w["v_saturated"], np.sign(w["v"]), 0.0)
    count, prev = 0, 0.0
    for val in s:
        if val != 0.0 and val != prev:
            count += 1
        prev = val
    return int(count)


def saturated_seconds(result):
    """Total time with the control saturated, from the recorded grid (left-point rule)."""
    t = result.time
    dt = np.diff(t)
    return float(np.sum(dt[result["v_saturated"][:-1]]))


def _levels(design):
    sr = design.saturation_search or {}
    return {"paper": design.comparison.get("paper"),
            "computed": {"S": sr.get("levels", [None])[0], "S_i": sr.get("levels", [None])[1:]},
            "max_found": sr.get("max_found"), "check_max": sr.get("check_max"),
            "check_passed": sr.get("check_passed"), "margin": sr.get("margin")}


def run_cases():
    """Run every case; returns (metrics dict, dict of Results, dict of designs)."""
    metrics, results, designs, seconds = {}, {}, {}, {}

    ex2 = get_example("example2")
    d2 = ex2.design()
    designs["example2"] = d2
    for case in ("fig1_2", "fig3_5"):
        c = ex2.cases[case]
        t = time.perf_counter()
        results[case] = simulate(d2, ex2.physical, ex2.theta, ex2.reference, t_end=c["t_end"],
                                 y0=c["y0"], theta_hat0=c["theta_hat0"], adapt=c["adapt"],
                                 params=c["params"])
        seconds[case] = time.perf_counter() - t
    r = results["fig1_2"]
    metrics["fig1_2"] = {"ahat_at_20s": r.at(20.0, "theta_hat_1"),
                         "max_abs_e_40_50s": float(np.max(np.abs(r.window(40, 50)["e"])))}
    r = results["fig3_5"]
    w = r.window(0, 0.3)
    metrics["fig3_5"] = {"ahat_at_50s": r.at(50.0, "theta_hat_1"), "chat_at_50s": r.at(50.0, "theta_hat_2"),
                         "u_max_abs_0_0p3s": float(np.max(np.abs(w["u"]))),
                         "u_saturated_seconds": saturated_seconds(r),
                         "e2hat_min_0_0p3s": float(np.min(w["e_hat_2"]))}

    ex3 = get_example("example3")
    d3 = ex3.design()
    designs["example3"] = d3
    for key, y0 in (("fig6_y0_0p45", 0.45), ("fig6_y0_1", 1.0)):
        t = time.perf_counter()
        results[key] = simulate(d3, ex3.physical, ex3.theta, ex3.reference, t_end=14.0, y0=y0,
                                theta_hat0=[0.0])
        seconds[key] = time.perf_counter() - t
    t = time.perf_counter()
    results["fig8_state"] = simulate(d3, ex3.physical, ex3.theta, ex3.reference, t_end=14.0, y0=1.0,
                                     theta_hat0=[0.0], mode="state")
    seconds["fig8_state"] = time.perf_counter() - t
    metrics["fig6"] = {
        "max_abs_e_10_14s_y0_0p45": float(np.max(np.abs(results["fig6_y0_0p45"].window(10, 14)["e"]))),
        "max_abs_e_10_14s_y0_1": float(np.max(np.abs(results["fig6_y0_1"].window(10, 14)["e"]))),
    }
    metrics["fig7"] = {"v_saturation_intervals_0_0p5s": saturation_intervals(results["fig6_y0_1"], 0.0, 0.5)}
    metrics["fig8"] = {"max_abs_y_state_minus_output": float(
        np.max(np.abs(results["fig8_state"]["y"] - results["fig6_y0_1"]["y"])))}

    ex1 = get_example("example1")
    d1 = ex1.design()
    designs["example1"] = d1
    ex1_metrics = {}
    for key in ("tracking", "tracking_q0_zero"):
        c = ex1.cases[key]
        q0 = None
        if c["q0"] == "consistent":
            q0 = consistent_q0(d1, ex1.physical, ex1.reference, ex1.physical.initial_state(c["y0"]))
        t = time.perf_counter()
        name = "example1" if key == "tracking" else "example1_q0_zero"
        r = results[name] = simulate(d1, ex1.physical, ex1.theta, ex1.reference, t_end=c["t_end"],
                                     y0=c["y0"], theta_hat0=c["theta_hat0"], q0=q0)
        seconds[name] = time.perf_counter() - t
        ex1_metrics[key] = {"max_abs_e_last_5s": float(np.max(np.abs(r.window(c["t_end"] - 5, c["t_end"])["e"]))),
                            "max_abs_e": float(np.max(np.abs(r["e"]))),
                            "v_max_abs": float(np.max(np.abs(r["v"])))}
    metrics["example1"] = dict(ex1_metrics["tracking"])
    metrics["example1"].update({"observer_start": "consistent (the rig starts at rest)",
                                "saturation_levels": {"S": d1.S, "S_i": list(d1.S_i)},
                                "t_end": ex1.cases["tracking"]["t_end"],
                                "with_q0_zero": ex1_metrics["tracking_q0_zero"]})
    metrics["levels"] = {"example2": _levels(d2), "example3": _levels(d3)}
    metrics["seconds"] = seconds
    return metrics, results, designs


def _figures(results, out):
    """One PNG per paper figure.  Each panel: (time window, y label, [(result, field, label, style)])."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r12, r35 = results["fig1_2"], results["fig3_5"]
    r45, r1, rs = results["fig6_y0_0p45"], results["fig6_y0_1"], results["fig8_state"]
    r_ex1, r_q0 = results["example1"], results["example1_q0_zero"]
    t1 = float(r_ex1.time[-1])
    sf_of = lambda nm: [(rs, nm, "state feedback", "-"), (r1, nm, "output feedback", "--")]
    figures = [
        ("fig1.png", "Fig. 1 - Example 2, a = 1, c = 2 known, eps = 0.01, zero initial conditions", [
            ((0, 50), "output", [(r12, "y", "y", "-"), (r12, "yr", "y_r", "--")]),
            ((0, 50), "control u", [(r12, "u", "u", "-")])]),
        ("fig2.png", "Fig. 2 - Example 2, a = 1, c = 2 known", [
            ((0, 20), "tracking error e = y - y_r", [(r12, "e", "e", "-")]),
            ((0, 20), "a_hat (true a = 1)", [(r12, "theta_hat_1", "a_hat", "-")])]),
        ("fig3.png", "Fig. 3 - Example 2, a = -1, c = 2 unknown, y(0) = 1, c_hat(0) = 1.1", [
            ((0, 50), "output", [(r35, "y", "y", "-"), (r35, "yr", "y_r", "--")]),
            ((0, 50), "control u", [(r35, "u", "u", "-")])]),
        ("fig4.png", "Fig. 4 - Example 2, tracking error and parameter estimates", [
            ((0, 50), "tracking error e", [(r35, "e", "e", "-")]),
            ((0, 50), "a_hat (true -1)", [(r35, "theta_hat_1", "a_hat", "-")]),
            ((0, 50), "c_hat (true 2)", [(r35, "theta_hat_2", "c_hat", "-")])]),
        ("fig5.png", "Fig. 5 - Example 2, peaking of e_hat_2 while u saturates", [
            ((0, 0.3), "control u (S = 10.1)", [(r35, "u", "u", "-")]),
            ((0, 0.3), "e_2 and its estimate", [(r35, "e_2", "e_2", "-"), (r35, "e_hat_2", "e_hat_2", "--")])]),
        ("fig6.png", "Fig. 6 - Example 3, theta = 1, y_r = 0.1 sin t, eps = 0.01", [
            ((0, 14), "tracking error e", [(r45, "e", "y(0) = 0.45", "-"), (r1, "e", "y(0) = 1", "--")]),
            ((0, 14), "control u, y(0) = 1", [(r1, "u", "u", "-")])]),
        ("fig7.png", "Fig. 7 - Example 3, control of the extended system, y(0) = 1", [
            ((0, 0.3), "v = u' (S = 75), 0-0.3 s", [(r1, "v", "v", "-")]),
            ((0, 14), "v = u', 0-14 s", [(r1, "v", "v", "-")])]),
        ("fig8.png", "Fig. 8 - Example 3, state (solid) and output (dashed) feedback, y(0) = 1", [
            ((0, 14), "output y", sf_of("y")), ((0, 14), "control u", sf_of("u"))]),
        ("example1.png", "Example 1 - flexible-joint link, output feedback, computed saturation levels", [
            ((0, t1), "link angle (rad)", [(r_ex1, "y", "y, observer started at e(0)", "-"),
                                           (r_ex1, "yr", "y_r", "--")]),
            ((0, t1), "tracking error (rad)", [(r_ex1, "e", "observer started at e(0)", "-")]),
            ((0, t1), "motor torque u (N m)", [(r_ex1, "u", "u", "-")]),
            ((0, t1), "tracking error (rad)", [(r_q0, "e", "observer started at q(0) = 0 (peaking)", "-")])]),
    ]
    for name, title, panels in figures:
        fig, axes = plt.subplots(len(panels), 1, figsize=(7, 2.4 * len(panels) + 0.4), squeeze=False)
        for ax, (t_range, ylabel, lines) in zip(axes[:, 0], panels):
            for res, field, label, style in lines:
                w = res.window(*t_range)
                ax.plot(w.time, w[field], style, label=label)
            ax.set_xlim(*t_range)
            ax.set_ylabel(ylabel)
            ax.grid(True, alpha=0.3)
            if len(lines) > 1 or lines[0][2] != lines[0][1]:
                ax.legend(loc="best", fontsize=8)
        axes[-1, 0].set_xlabel("time (s)")
        fig.suptitle(title)
        fig.tight_layout()
        with atomic_path(os.path.join(out, name)) as tmp:
            fig.savefig(tmp, dpi=110)
        plt.close(fig)


def reproduce(out="results", figures=True):
    """Run the paper's cases, write PNGs and ``metrics.json`` into ``out``.

    Returns
    -------
    metrics : dict
    results : dict of Result
    """
    os.makedirs(out, exist_ok=True)
    t0 = time.perf_counter()
    metrics, results, designs = run_cases()
    for name, d in designs.items():
        d.to_json(os.path.join(out, f"design_{name}.json"))
    for name, r in results.items():
        r.to_csv(os.path.join(out, f"{name}.csv"))
    if figures:
        _figures(results, out)
    metrics["seconds"]["total"] = time.perf_counter() - t0
    write_json(os.path.join(out, "metrics.json"), metrics)
    return metrics, results
