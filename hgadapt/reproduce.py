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
- ``example1``: ``max_abs_e_last_5s``, ``v_max_abs``, ``saturation_levels``
  (``S``, ``S_i``), ``t_end``
- ``levels``: for Examples 2 and 3 the paper's saturation levels beside the
  numerically computed ones (``paper``, ``computed``, ``max_found``, ``check_passed``)
- ``seconds``: wall time of each case
"""

from __future__ import annotations

import json
import os
import time

import numpy as np

from .examples import get_example
from .simulate import simulate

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
    c = ex1.cases["tracking"]
    t = time.perf_counter()
    results["example1"] = simulate(d1, ex1.physical, ex1.theta, ex1.reference, t_end=c["t_end"],
                                   y0=c["y0"], theta_hat0=c["theta_hat0"],
                                   method=c.get("method", "LSODA"))
    seconds["example1"] = time.perf_counter() - t
    r = results["example1"]
    metrics["example1"] = {"max_abs_e_last_5s": float(np.max(np.abs(r.window(c["t_end"] - 5, c["t_end"])["e"]))),
                           "v_max_abs": float(np.max(np.abs(r["v"]))),
                           "saturation_levels": {"S": d1.S, "S_i": list(d1.S_i)},
                           "t_end": c["t_end"]}
    metrics["levels"] = {"example2": _levels(d2), "example3": _levels(d3)}
    metrics["seconds"] = seconds
    return metrics, results, designs


def _figures(results, designs, out):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def save(fig, name):
        fig.tight_layout()
        fig.savefig(os.path.join(out, name), dpi=110)
        plt.close(fig)

    def panel(ax, res, names, labels, t_range, ylabel, styles=None):
        w = res.window(*t_range)
        for i, (nm, lb) in enumerate(zip(names, labels)):
            ax.plot(w.time, w[nm], styles[i] if styles else "-", label=lb)
        ax.set_xlim(*t_range)
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        if len(names) > 1:
            ax.legend(loc="best", fontsize=8)

    r = results["fig1_2"]
    fig, ax = plt.subplots(2, 1, figsize=(7, 5))
    panel(ax[0], r, ["y", "yr"], ["y", "y_r"], (0, 50), "output", ["-", "--"])
    panel(ax[1], r, ["u"], ["u"], (0, 50), "control u")
    ax[1].set_xlabel("time (s)")
    fig.suptitle("Fig. 1 - Example 2, a = 1, c = 2 known, eps = 0.01, zero initial conditions")
    save(fig, "fig1.png")
    fig, ax = plt.subplots(2, 1, figsize=(7, 5))
    panel(ax[0], r, ["e"], ["e"], (0, 20), "tracking error e = y - y_r")
    panel(ax[1], r, ["theta_hat_1"], ["a_hat"], (0, 20), "a_hat (true a = 1)")
    ax[1].set_xlabel("time (s)")
    fig.suptitle("Fig. 2 - Example 2, a = 1, c = 2 known")
    save(fig, "fig2.png")

    r = results["fig3_5"]
    fig, ax = plt.subplots(2, 1, figsize=(7, 5))
    panel(ax[0], r, ["y", "yr"], ["y", "y_r"], (0, 50), "output", ["-", "--"])
    panel(ax[1], r, ["u"], ["u"], (0, 50), "control u")
    ax[1].set_xlabel("time (s)")
    fig.suptitle("Fig. 3 - Example 2, a = -1, c = 2 unknown, y(0) = 1, c_hat(0) = 1.1")
    save(fig, "fig3.png")
    fig, ax = plt.subplots(3, 1, figsize=(7, 7))
    panel(ax[0], r, ["e"], ["e"], (0, 50), "tracking error e")
    panel(ax[1], r, ["theta_hat_1"], ["a_hat"], (0, 50), "a_hat (true -1)")
    panel(ax[2], r, ["theta_hat_2"], ["c_hat"], (0, 50), "c_hat (true 2)")
    ax[2].set_xlabel("time (s)")
    fig.suptitle("Fig. 4 - Example 2, tracking error and parameter estimates")
    save(fig, "fig4.png")
    fig, ax = plt.subplots(2, 1, figsize=(7, 5))
    panel(ax[0], r, ["u"], ["u"], (0, 0.3), "control u (S = 10.1)")
    panel(ax[1], r, ["e_2", "e_hat_2"], ["e_2", "e_hat_2"], (0, 0.3), "e_2 and its estimate", ["-", "--"])
    ax[1].set_xlabel("time (s)")
    fig.suptitle("Fig. 5 - Example 2, peaking of e_hat_2 while u saturates")
    save(fig, "fig5.png")

    r45, r1 = results["fig6_y0_0p45"], results["fig6_y0_1"]
    fig, ax = plt.subplots(2, 1, figsize=(7, 5))
    ax[0].plot(r45.time, r45["e"], label="y(0) = 0.45")
    ax[0].plot(r1.time, r1["e"], "--", label="y(0) = 1")
    ax[0].set_xlim(0, 14)
    ax[0].set_ylabel("tracking error e")
    ax[0].legend(fontsize=8)
    ax[0].grid(True, alpha=0.3)
    panel(ax[1], r1, ["u"], ["u"], (0, 14), "control u, y(0) = 1")
    ax[1].set_xlabel("time (s)")
    fig.suptitle("Fig. 6 - Example 3, theta = 1, y_r = 0.1 sin t, eps = 0.01")
    save(fig, "fig6.png")
    fig, ax = plt.subplots(2, 1, figsize=(7, 5))
    panel(ax[0], r1, ["v"], ["v"], (0, 0.3), "v = u' (S = 75), 0-0.3 s")
    panel(ax[1], r1, ["v"], ["v"], (0, 14), "v = u', 0-14 s")
    ax[1].set_xlabel("time (s)")
    fig.suptitle("Fig. 7 - Example 3, control of the extended system, y(0) = 1")
    save(fig, "fig7.png")
    rs = results["fig8_state"]
    fig, ax = plt.subplots(2, 1, figsize=(7, 5))
    for a, nm, lab in ((ax[0], "y", "output y"), (ax[1], "u", "control u")):
        a.plot(rs.time, rs[nm], label="state feedback")
        a.plot(r1.time, r1[nm], "--", label="output feedback")
        a.set_xlim(0, 14)
        a.set_ylabel(lab)
        a.grid(True, alpha=0.3)
        a.legend(fontsize=8)
    ax[1].set_xlabel("time (s)")
    fig.suptitle("Fig. 8 - Example 3, state (solid) and output (dashed) feedback, y(0) = 1")
    save(fig, "fig8.png")

    r = results["example1"]
    t_end = r.time[-1]
    fig, ax = plt.subplots(3, 1, figsize=(7, 7))
    panel(ax[0], r, ["y", "yr"], ["y = q1", "y_r"], (0, t_end), "link angle (rad)", ["-", "--"])
    panel(ax[1], r, ["e"], ["e"], (0, t_end), "tracking error (rad)")
    panel(ax[2], r, ["u"], ["u"], (0, t_end), "motor torque u (N m)")
    ax[2].set_xlabel("time (s)")
    fig.suptitle("Example 1 - flexible-joint link, output feedback, computed saturation levels")
    save(fig, "example1.png")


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
        _figures(results, designs, out)
    metrics["seconds"]["total"] = time.perf_counter() - t0
    with open(os.path.join(out, "metrics.json"), "w") as fh:
        json.dump(metrics, fh, indent=2)
    return metrics, results
