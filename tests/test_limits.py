"""hgadapt limits: the predictions (pure mathematics), the measurement (in-process sampled loop, which is
bit-identical to the FMUs), a design whose prediction fails, and the command through the FMUs."""

import json
import math
import os
import random

import numpy as np
import pytest

from hgadapt import limits as L
from hgadapt.cosim import limits as CL
from hgadapt.errors import HgadaptError
from hgadapt.observer import ObserverDiscretization

ALPHA = {"example2": [1.0, 1.0], "example3": [2.0, 4.0, 3.0]}

from conftest import assert_picture


# ------------------------------------------------------------- predictions
def test_forward_euler_limit_and_the_other_methods():
    p3 = L.predictions(ALPHA["example3"], 3)
    p2 = L.predictions(ALPHA["example2"], 2)
    assert p3["forward_euler_r_star"] == pytest.approx(1 / 3, rel=1e-9)
    assert p2["forward_euler_r_star"] == pytest.approx(1.0, rel=1e-9)
    for p in (p2, p3):
        r = p["forward_euler_r_star"]
        assert p["scan_limit_by_method"]["forward_euler"] == pytest.approx(r, rel=1e-5)
        for m in ("backward_euler", "bilinear", "zoh"):
            assert p["limit_by_method"][m] is None and p["scan_limit_by_method"][m] is None
    a = ALPHA["example3"]
    assert L.spectral_radius(a, 0.99 / 3, "forward_euler") < 1 < L.spectral_radius(a, 1.01 / 3, "forward_euler")
    assert p3["peaking_exponents"] == [0.0, -1.0, -2.0]
    assert p3["eps_star_exponent"] == pytest.approx(1 / 3)


def test_noise_gain_matches_a_simulated_observer():
    """The stationary noise gain (a Lyapunov equation) against the observer driven by white noise."""
    alpha, r = ALPHA["example3"], 1 / 6
    gain = L.noise_gain(alpha, r)
    obs = ObserverDiscretization(alpha, 1.0, r, "forward_euler")
    rng = random.Random(1)
    q, prev, acc, k0, N = [0.0] * 3, 0.0, np.zeros(3), 2000, 60000
    for k in range(N):
        w = rng.gauss(0.0, 1.0)
        q = obs.step(q, w, prev)
        prev = w
        if k >= k0:
            acc += np.array(q) ** 2
    measured = np.sqrt(acc / (N - k0))
    assert np.allclose(measured, gain, rtol=0.05), (measured, gain)
    assert L.noise_gain(alpha, 0.4) == [math.inf] * 3          # beyond r*: unstable, no stationary gain


def test_eps_star_minimises_the_bound_and_the_fits_recover_it():
    n, c1, c2 = 3, 0.05, 1.2
    grid = np.geomspace(1e-3, 1, 20001)
    for d in (1e-7, 1e-6, 1e-5):
        e = L.eps_star(c1, c2, d, n)
        assert grid[np.argmin(L.bound(grid, d, n, c1, c2, quadrature=True))] == pytest.approx(e, rel=1e-3)
    eps = np.geomspace(0.005, 0.2, 8)
    noise = [0.0, 1e-7, 1e-6, 1e-5]
    E = np.concatenate([eps] * 4)
    D = np.repeat(noise, 8)
    fit = L.fit_bound(E, D, L.bound(E, D, n, c1, c2), n)
    assert fit["c1"] == pytest.approx(c1, rel=1e-6) and fit["c2"] == pytest.approx(c2, rel=1e-6)
    fit0 = L.fit_bound(E, D, L.bound(E, D, n, c1, c2, c0=0.01), n, floor=True)
    assert fit0["c0"] == pytest.approx(0.01, rel=1e-6)
    fq = L.fit_bound(E, D, L.bound(E, D, n, c1, c2, quadrature=True), n, quadrature=True)
    assert fq["c1"] == pytest.approx(c1, rel=1e-6) and fq["c2"] == pytest.approx(c2, rel=1e-6)
    stars = []
    for d in noise[1:]:
        s, inside = L.argmin_loglog(eps, L.bound(eps, d, n, c1, c2, quadrature=True))
        assert inside and s == pytest.approx(L.eps_star(c1, c2, d, n), rel=0.1)
        stars.append(s)
    assert L.loglog_slope(noise[1:], stars) == pytest.approx(1 / n, abs=0.03)
    assert L.argmin_loglog(eps, 1 / eps) == (0.2, False)      # the minimum beyond the grid is flagged


def test_a_limit_row_that_fails_below_r_star_disagrees():
    rows = {"0.001": {"ratios": [0.65, 0.75, 0.85, 0.95, 1.05, 1.15], "stable": [False, True, True, True, False, False],
                      "last_stable": None, "first_unstable": 0.65}}
    pred = L.predictions(ALPHA["example2"], 2)
    v = L.verdicts(pred, {"limit": {"forward_euler": {"rows": rows, "observed_limit": None}}}, 2)
    assert not v[0]["agree"] and "unstable at T/eps = 0.65" in v[0]["line"]
    rows["0.001"]["stable"][0] = True
    v = L.verdicts(pred, {"limit": {"forward_euler": {"rows": rows, "observed_limit": 0.95}}}, 2)
    assert v[0]["agree"]
    rows["0.001"]["stable"][5] = True                          # stable beyond r* + one step
    v = L.verdicts(pred, {"limit": {"forward_euler": {"rows": rows, "observed_limit": 0.95}}}, 2)
    assert not v[0]["agree"] and "beyond the predicted limit" in v[0]["line"]


# ------------------------------------------------------ measured (in-process)
from limits_targets import EDGE_INSIDE, TARGETS  # noqa: E402


@pytest.fixture(scope="session")
def reports():
    """``hgadapt limits`` (all four methods, default grids) of every target, in-process, on two background
    processes that the session started when it collected this test (conftest.limits_reports)."""
    from conftest import limits_reports
    return limits_reports()


@pytest.fixture(scope="module", params=["example3", "example2"])
def measured(request, reports):
    return request.param, reports[request.param]


@pytest.mark.parametrize("name", TARGETS)
def test_the_predictions_hold_inside_the_asymptotic_range(reports, name):
    """Issue 16's checks on every target: the slope of log eps* against log noise within 0.1 of 1/n, every eps*
    within 1.15 of its prediction, the peaking slopes within 0.3, and no DISAGREE without its reason."""
    rep = reports[name]
    n = rep["n"]
    v = {x["prediction"]: x for x in rep["verdicts"]}
    rng = rep["measured"]["range"]
    assert rng["edge"] is not None and rng["edge"] > rng["lo"] * 4, rng
    if n >= 2:
        nz = rep["measured"]["noise"]
        used = [lv for lv in nz["levels"].values() if lv["testable"] and lv["interior"]]
        assert len(used) >= 2, nz["levels"]
        assert abs(nz["eps_star_slope"] - 1 / n) <= 0.1, nz["eps_star_slope"]
        for lv in used:
            assert lv["epsilon"][0] >= rng["lo"] and lv["epsilon"][-1] <= rng["edge"]       # inside the range
            assert 1 / 1.15 <= lv["eps_star"] / lv["predicted"] <= 1.15, lv
        assert v["eps* ~ noise^(1/n)"]["status"] == "agree" and v["eps* values"]["status"] == "agree"
    else:
        assert v["eps* ~ noise^(1/n)"]["status"] == "untestable"
        assert "no noise-optimal epsilon" in v["eps* ~ noise^(1/n)"]["line"]
    pk = rep["measured"]["peaking"]
    assert sum(pk["inside"]) >= 2
    for i, s in enumerate(pk["slopes"]):
        assert abs(s - (-i)) <= 0.3, pk["slopes"]
    for x in rep["verdicts"]:
        if x["status"] == "disagree":
            assert "for another reason (" in x["line"], x["line"]        # said why: zoh's bias at a fixed T/eps
        if x["status"] == "untestable":
            assert x["line"].startswith("cannot test: ") and len(x["line"]) > 40
    assert [x["prediction"] for x in rep["verdicts"] if x["status"] == "disagree"] in ([], ["zoh has no limit"])


@pytest.mark.parametrize("name", TARGETS)
def test_the_predicted_upper_edge_lies_above_the_measured_one(reports, name):
    """The origin-linearised loop's edge is a necessary bound: the high-gain range, and the sweep's criterion,
    end at or below it on every target."""
    rep = reports[name]
    pe = rep["predicted"]["upper_edge"]["edge"]
    rng = rep["measured"]["range"]
    assert pe is not None and rng["edge"] <= pe
    assert rng["sweep_edge"] is None or rng["sweep_edge"] <= pe * 1.6      # at most one scan step (1.5x) beyond
    v = {x["prediction"]: x for x in rep["verdicts"]}
    assert v["upper edge of epsilon (necessary)"]["status"] == "agree"


@pytest.mark.parametrize("name", EDGE_INSIDE)
def test_our_fast_plants_leave_the_high_gain_regime_inside_the_default_grid(reports, name):
    """Where the old fixed grid (0.5 .. 20 eps_d) reached past the edge and the verdicts disagreed, the scan now
    finds the edge inside it and measures below it."""
    rep = reports[name]
    rng = rep["measured"]["range"]
    eps_d = 0.01
    assert rng["first_outside"] is not None and rng["first_outside"] <= 20 * eps_d
    assert rng["reason"]
    assert rep["predicted"]["upper_edge"]["edge"] < 20 * eps_d


def test_c1_beside_its_first_principles_value(reports):
    """c1 (the noise-free error / eps at the range's small end) against kappa(r) rms(e^(n)) of the state-feedback
    run: within 15 % for m = 0, where the sampled loop's e^(n) is the smooth one; for m = 1 the held u adds a
    staircase in y^(n-1) that the formula leaves out (larger measured c1)."""
    for name, rep in reports.items():
        fp, c1 = rep["predicted"]["c1_first_principles"], rep["measured"]["range"]["c1_small"]
        assert fp and c1
        if rep["m"] == 0:
            assert 1 / 1.15 <= c1 / fp <= 1.15, (name, c1, fp)
        else:
            assert 0.8 <= c1 / fp <= 1.6, (name, c1, fp)


def test_default_grids_scale_with_the_designs_epsilon():
    """The limit rows sit at 0.1 eps_d and the scan spans 0.1 .. 50 eps_d (capped at 3x the predicted edge):
    Example 1 (eps_d = 0.001) gets them ten times smaller than Example 3 (eps_d = 0.01)."""
    s3 = CL.LimitsSpec("example3", backend="inprocess")
    assert s3.T == [1e-3] and s3.noise_eps is None and s3.peaking_eps is None
    grid3 = CL._scan_grid(s3, None)
    assert grid3[0] == pytest.approx(1e-3) and grid3[-1] == pytest.approx(0.5)
    assert all(1.4 < b / a < 1.6 for a, b in zip(grid3, grid3[1:]))
    assert CL._scan_grid(s3, 0.05)[-1] == pytest.approx(0.15)            # 3x the predicted edge
    s1 = CL.LimitsSpec("example1", backend="inprocess")
    assert s1.T == [1e-4] and CL._scan_grid(s1, None)[0] == pytest.approx(1e-4)
    assert CL.LimitsSpec("example3", backend="inprocess", design={"epsilon": 0.02}).T == [2e-3]
    assert CL.LimitsSpec("example1", T=[5e-4], backend="inprocess").T == [5e-4]
    with pytest.raises(HgadaptError, match="scan_eps needs at least 3"):
        CL.LimitsSpec("example3", backend="inprocess", scan_eps=[0.01, 0.02])


def test_example1_forward_euler_limit_is_measured_where_predicted(reports):
    """Example 1 (n = 4, r* = 2): its limit row at T = 0.1 eps_d, the observer started at the true error,
    is stable up to 1.7 and unstable from 2.1 on (with the observer started at zero the peaking kick,
    which its saturation levels of order 1e9 let through to u, failed every run of the row).  At 1.9
    = 0.95 r* the observer is stable (spectral radius 0.9) but amplifies the loop's error more than
    the row's 100x criterion allows; the verdict allows the one grid step that is.  (The limit row
    of the default ``hgadapt limits example1``, the session's report.)"""
    rep = reports["example1"]
    row = rep["measured"]["limit"]["forward_euler"]["rows"]["0.0001"]
    assert rep["predicted"]["forward_euler_r_star"] == pytest.approx(2.0, rel=1e-9)
    stable = dict(zip(row["ratios"], row["stable"]))
    assert all(v for r, v in stable.items() if r < 1.8) and not any(v for r, v in stable.items() if r > 2.0)
    assert [v for v in rep["verdicts"] if v["prediction"].startswith("forward_euler")][0]["agree"]


def test_measured_forward_euler_limit_within_one_grid_step(measured):
    name, rep = measured
    r_star = rep["predicted"]["forward_euler_r_star"]
    rec = rep["measured"]["limit"]["forward_euler"]
    (row,) = rec["rows"].values()
    assert row["first_unstable"] is not None
    assert abs(rec["observed_limit"] - r_star) <= row["grid_step"] + 1e-12
    assert all(s == (r < r_star) for r, s in zip(row["ratios"], row["stable"]))
    assert [x for x in rep["verdicts"] if x["prediction"].startswith("forward_euler")][0]["agree"]


def test_a_loop_faster_than_its_observer_is_measured_outside_its_range_and_said_so():
    """Example 2 with a 100 rad/s closed loop and no effective saturation: at T = 5 ms the loop fails at every
    T/eps, also below r* where the observer is stable.  The scan finds why: the loop leaves the high-gain regime
    at an epsilon below the rows', and the linearised loop predicts it; the verdict says it cannot test the
    limit there, naming the range's edge, instead of passing (or blaming the observer)."""
    w = 100.0
    spec = CL.LimitsSpec("example2", backend="inprocess", methods=["forward_euler"], T=[5e-3],
                         design=dict(K=[w * w, 1.4 * w], S=1e9, S_i=[1e9, 1e9], c4=None))
    rep = CL.limits(spec, parts=("limit",))
    (v,) = [x for x in rep["verdicts"] if x["prediction"].startswith("forward_euler")]
    assert v["status"] == "untestable" and v["agree"] is None
    edge = rep["measured"]["range"]["edge"]
    assert f"beyond the range's edge {edge:.3g}" in v["line"] and v["line"].startswith("cannot test: ")
    (row,) = rep["measured"]["limit"]["forward_euler"]["rows"].values()
    assert not any(row["stable"]) and min(row["epsilon"]) > edge
    assert all(q < 1 for r, q in zip(row["ratios"], row["observer_spectral_radius"]) if r < 1)
    assert rep["predicted"]["upper_edge"]["edge"] < min(row["epsilon"])        # the linear loop says it too
    assert "cannot test: forward_euler" in CL.format_report(rep)


# --------------------------------------------------------- through the FMUs
def test_noisy_run_through_the_fmus_is_the_in_process_run(built):
    fmu_dir = os.path.dirname(built["example3"]["controller"]["path"])
    job = {"target": "example3", "fmu_dir": fmu_dir, "seed": 3, "design": {}, "kind": "noise",
           "method": "forward_euler", "epsilon": 0.02, "T": 0.02 / 6, "noise": 1e-4, "y0": 0.0,
           "start": "consistent", "stop": 2.0, "transient": 1.0}
    a = CL.run_job(dict(job, backend="fmu"))
    b = CL.run_job(dict(job, backend="inprocess"))
    assert not a["failed"] and not b["failed"]
    for k in ("rms_e", "est_rms", "late_peak"):
        assert a[k] == b[k], (k, a[k], b[k])


def test_limits_command_through_the_fmus(built, tmp_path, capsys):
    from hgadapt.cli import main
    fmu_dir = os.path.dirname(built["example2"]["controller"]["path"])
    out = tmp_path / "lim"
    rc = main(["limits", "example2", "--method", "forward_euler,bilinear", "--epsilon", "0.02:0.4:5",
               "--noise", "1e-4,1e-3", "--workers", "1", "--fmus", fmu_dir, "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert text.index("predicted (from the observer polynomial)") < text.index("measured:") < text.index("verdicts:")
    rep = json.loads((out / "limits.json").read_text())
    for key in ("target", "n", "m", "p", "alpha", "backend", "spec", "predicted", "measured", "verdicts", "agree",
                "timing"):
        assert key in rep
    assert rep["backend"] == "fmu" and rep["spec"]["noise_levels_run"] == [0.0, 1e-4, 1e-3]
    assert set(rep["measured"]["limit"]) == {"forward_euler", "bilinear"}
    v = {x["prediction"]: x for x in rep["verdicts"]}
    assert v["forward_euler limit T/eps < r*"]["agree"] and v["bilinear has no limit"]["agree"]
    assert v["peaking max|e_hat_i| ~ eps^-(i-1)"]["agree"]
    assert all(x["line"] in text for x in rep["verdicts"])
    assert_picture(out / "limits.png")
    assert (out / "limits.txt").read_text().count("\n") > 5


# ------------------------------------------------------------------ sweeps
def _rows(n, c0, c1, c2, eps, noise, T=1e-3, diverged=()):
    rows = []
    for nz in noise:
        for e in eps:
            rows.append({"epsilon": e, "T": T, "alpha": T / e, "method": "forward_euler", "noise": nz, "delay": 0,
                         "y0": 0.0, "diverged": (e, nz) in diverged, "status": "ok",
                         "rms_e": float(L.bound(e, nz, n, c1, c2, c0))})
    return rows


def test_sweep_summary_states_predictions_beside_measurements():
    from hgadapt.cosim.sweep import SweepSpec, predicted_vs_measured
    eps = list(np.geomspace(0.002, 0.2, 12))
    noise = [0.0, 1e-7, 1e-6, 1e-5]
    spec = SweepSpec("example3", epsilon=eps, T=[1e-3], noise=noise)
    rows = _rows(3, 1e-3, 0.02, 1.0, eps, noise, diverged={(0.002, 0.0)})   # T/eps = 0.5 > r*: diverged
    out = predicted_vs_measured(rows, spec)
    assert out["predicted"]["forward_euler_r_star"] == pytest.approx(1 / 3)
    assert out["predicted"]["eps_star_exponent"] == pytest.approx(1 / 3)
    (m,) = out["measured"]
    assert m["smallest_diverged_ratio"] == pytest.approx(0.5) and m["largest_stable_ratio"] < 1 / 3
    assert m["limit_consistent"] is True
    assert m["fit"]["c0"] == pytest.approx(1e-3, rel=1e-3) and m["fit"]["c2"] == pytest.approx(1.0, rel=1e-3)
    assert abs(m["eps_star_slope"] - 1 / 3) < 0.05
    # The upper edge at this T: the origin-linearised loop's, which the limit rows of Example 3 bracket too.
    (ue,) = out["predicted"]["upper_edge"]
    assert ue["sampling"] == {"T": 1e-3} and ue["note"] == "necessary bound"
    from hgadapt.examples import get_example
    from hgadapt.linear_loop import LinearLoop
    ex = get_example("example3")
    loop = LinearLoop(ex.design(S=1.0, S_i=[1.0], search=False), ex.physical, ex.theta)
    assert loop.stable(0.99 * ue["edge"], 1e-3) and not loop.stable(1.01 * ue["edge"], 1e-3)
    assert m["upper_edge_predicted"] == ue["edge"] and m["largest_passing_eps"] is None     # no rms_e_excess: none passes
    rows = _rows(3, 1e-3, 0.02, 1.0, eps, noise, diverged={(0.1, 0.0)})     # T/eps = 0.01 diverged: not the limit
    (m,) = predicted_vs_measured(rows, spec)["measured"]
    assert m["limit_consistent"] is False
    # With --alpha each panel holds one ratio; the group-level entry brackets r* across them.
    spec = SweepSpec("example3", epsilon=eps, alpha=[0.2, 0.5], noise=[0.0])
    rows = [dict(r, T=a * r["epsilon"], alpha=a, diverged=a > 1 / 3)
            for a in (0.2, 0.5) for r in _rows(3, 1e-3, 0.02, 1.0, eps, [0.0])]
    out = predicted_vs_measured(rows, spec)
    assert [m["limit_consistent"] for m in out["measured"]] == [None, None]
    (g,) = out["measured_limit"]
    assert g["limit_consistent"] is True and g["largest_stable_ratio"] == pytest.approx(0.2)


def test_default_sweep_criterion_is_not_failed_by_the_adaptation_floor(built, tmp_path):
    """Issue 12's case: Example 3 over 3 .. 8 s from the consistent observer start has rms_e above 0.005 (the
    adaptation transient, shared with state feedback), so rms_e fails at every epsilon; the default metric
    (distance from the state-feedback trajectory) passes, and the sweep writes the error-vs-epsilon figure."""
    from hgadapt.cosim.sweep import DEFAULT_METRIC, SweepSpec, sweep
    fmu_dir = os.path.dirname(built["example3"]["controller"]["path"])
    spec = SweepSpec("example3", epsilon=[0.02], T=[1e-3], noise=[0.0, 1e-3], stop=8.0, transient=3.0,
                     tolerance=0.005, observer_start="consistent", fmu_dir=fmu_dir, runtime="python")
    assert spec.metric == DEFAULT_METRIC == "rms_e_excess"
    out = tmp_path / "sw"
    rows = sweep(spec, str(out), workers=1, progress=False)
    assert len(rows) == 2 and all(r["status"] == "ok" for r in rows)
    assert all(r["rms_e"] > 0.005 for r in rows)                    # the floor that has nothing to do with epsilon
    assert all(r["rms_e_excess"] < 0.005 and r["rms_e_sf"] > 0.005 for r in rows)   # the benchmark has it too
    assert all(r["sf_rms_distance_y"] < 0.005 for r in rows)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["metric"] == "rms_e_excess"
    assert summary["smallest_eps_by_noise"] == {"0": 0.02, "0.001": 0.02}
    assert summary["predicted"]["forward_euler_r_star"] == pytest.approx(1 / 3)
    (m,) = summary["measured"]
    assert m["limit_consistent"] is None and m["largest_stable_ratio"] == pytest.approx(0.05)
    assert_picture(out / "error_vs_eps_rms_e_forward_euler_delay_0_y0_0.png")


def test_without_noise_there_is_no_eps_star_verdict():
    """Noise levels given as 0 only: the noise-free error's verdict, and nothing on eps*; one level: no slope,
    said so (cannot test), not passed."""
    pred = L.predictions(ALPHA["example2"], 2, ())
    rng = L.asymptotic_range([0.001, 0.002, 0.004, 0.008], [1e-4, 2e-4, 4e-4, 8e-4], [True] * 4)
    nz = {"levels": {}, "none_given": True, "noise_free_slope": 1.0, "fit": None, "c2_predicted": 0.78}
    assert [v["prediction"] for v in L.verdicts(pred, {"noise": nz, "range": rng}, 2)] == [
        "noise-free estimation error ~ eps"]                       # no upper edge predicted: no verdict on it
    lv = {"noise": 1e-4, "target": None, "predicted": 0.003, "c1_at_eps_star": 0.1, "epsilon": [0.001, 0.008],
          "testable": True, "reason": None, "eps_star": 0.0031, "interior": True}
    nz.update(none_given=False, levels={"0.0001": lv}, eps_star_slope=None)
    v = {x["prediction"]: x for x in L.verdicts(pred, {"noise": nz, "range": rng}, 2)}
    assert v["eps* ~ noise^(1/n)"]["status"] == "untestable" and v["eps* ~ noise^(1/n)"]["agree"] is None
    assert v["eps* values"]["status"] == "agree"
    assert L.verdicts(pred, {"noise": dict(nz, levels={}), "range": rng}, 2)[0]["line"].startswith(
        "cannot test: no noise level could be placed")


# ----------------------------------------------------------------- the docs' table
def _g(v, spec=".3g"):
    return "none" if v is None else format(v, spec)


def limits_table(reports):
    """docs/sweeps.md's table of every target's predicted beside measured values (3 significant digits)."""
    head = ["| target | n, m | upper edge: predicted | range measured | sweep criterion up to | slope of log eps* "
            "(1/n) | eps* measured / predicted | peaking slopes | c1 measured / kappa rms(e^(n)) | verdicts |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    rows = []
    for name in TARGETS:
        rep = reports[name]
        n, rng = rep["n"], rep["measured"]["range"]
        nz = rep["measured"].get("noise") or {}
        used = [lv for lv in (nz.get("levels") or {}).values() if lv["testable"] and lv["interior"]]
        ratios = ", ".join(f"{lv['eps_star'] / lv['predicted']:.3f}" for lv in used) or "n = 1: none"
        slope = f"{nz['eps_star_slope']:.3f} ({1 / n:.3f})" if nz.get("eps_star_slope") is not None else "n = 1: none"
        counts = {}
        for v in rep["verdicts"]:
            counts[v["status"]] = counts.get(v["status"], 0) + 1
        verdicts = ", ".join(f"{counts[k]} {w}" for k, w in (("agree", "agree"), ("disagree", "DISAGREE"),
                                                            ("untestable", "cannot test")) if counts.get(k))
        rows.append(f"| {name} | {n}, {rep['m']} | {_g(rep['predicted']['upper_edge']['edge'])} | "
                    f"{_g(rng['lo'])} .. {_g(rng['edge'])} | {_g(rng['sweep_edge'])} | {slope} | {ratios} | "
                    + ", ".join(f"{s:.2f}" for s in rep["measured"]["peaking"]["slopes"])
                    + f" | {_g(rng['c1_small'])} / {_g(rep['predicted']['c1_first_principles'])} | {verdicts} |")
    return head + rows


def test_the_docs_table_is_what_limits_measures(reports):
    path = os.path.join(os.path.dirname(__file__), os.pardir, "docs", "sweeps.md")
    text = open(path).read()
    start, end = "<!-- limits-table: start -->\n", "<!-- limits-table: end -->"
    assert start in text and end in text
    shown = text[text.index(start) + len(start):text.index(end)].strip().splitlines()
    expected = limits_table(reports)
    assert shown == expected, "docs/sweeps.md's table should read:\n" + "\n".join(expected)
