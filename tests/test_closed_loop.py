"""The closed loop against the paper's claims, the reference data and the Lyapunov function."""

import os

import numpy as np
import pytest

from hgadapt.sampled import simulate_sampled
from hgadapt.simulate import simulate

from conftest import DATA


def run2(ex2, d2, case, **kw):
    c = ex2.cases[case]
    args = dict(t_end=c["t_end"], y0=c["y0"], theta_hat0=c["theta_hat0"], adapt=c["adapt"],
                params=c["params"])
    args.update(kw)
    return simulate(d2, ex2.physical, ex2.theta, ex2.reference, **args)


@pytest.fixture(scope="module")
def fig3_5(ex2, d2):
    return run2(ex2, d2, "fig3_5")


@pytest.mark.parametrize("case", ["fig1_2", "fig3_5"])
def test_agrees_with_independent_reference(ex2, d2, case):
    """Within 1e-5 of each signal's range (measured: at most 2.3e-6, e_hat_2 of Figs. 1-2; the two
    implementations use different integrators with tolerances near 1e-9)."""
    ref = np.genfromtxt(os.path.join(DATA, f"example2_{case}_ref.csv"), delimiter=",", names=True)
    r = run2(ex2, d2, case, t_eval=ref["time"])
    for ours, theirs in (("y", "y"), ("u", "u"), ("theta_hat_1", "ahat"), ("theta_hat_2", "chat"),
                         ("e_2", "e2"), ("e_hat_2", "e2hat")):
        tol = 1e-5 * np.ptp(ref[theirs])
        assert np.max(np.abs(r[ours] - ref[theirs])) <= tol, ours


def test_fig5_control_saturates_during_peaking_then_leaves_for_good(fig3_5, d2):
    r = fig3_5
    sat = r["v_saturated"]
    assert sat[1]  # saturated at the first step after t = 0
    t_last = r.time[np.nonzero(sat)[0][-1]]
    assert 0.03 < t_last < 0.3
    assert np.allclose(np.abs(r["u"][sat]), d2.S)
    assert not np.any(sat[r.time > t_last])
    # e_hat_2 peaks, e_2 does not.
    w = r.window(0, 0.3)
    assert np.max(np.abs(w["e_hat_2"])) > 20 * np.max(np.abs(w["e_2"]))


def test_tracking_error_becomes_small_and_estimates_converge(fig3_5):
    r = fig3_5
    early = np.max(np.abs(r.window(10, 20)["e"]))  # the response to the first switch of r(t)
    late = np.max(np.abs(r.window(40, 50)["e"]))   # ... and to the switch at t = 40 s
    assert late < 0.01 and late < 0.2 * early, (early, late)
    # The square wave through the reference model is persistently exciting for [a, c].
    assert r.at(50, "theta_hat_1") == pytest.approx(-1.0, abs=0.02)
    assert r.at(50, "theta_hat_2") == pytest.approx(2.0, abs=0.02)


def test_estimates_stay_in_omega_delta(fig3_5, d2):
    lo, hi = d2.plant.omega.bounds(enlarged=True)
    th = np.column_stack([fig3_5["theta_hat_1"], fig3_5["theta_hat_2"]])
    # The continuous projection is exact; what may cross is the solver's error (rtol 1e-7).
    assert np.all(th >= lo - 1e-6) and np.all(th <= hi + 1e-6)
    # c_hat is driven onto the boundary 1.1 - delta during the peaking: the bound is tight.
    assert np.min(th[:, 1]) < lo[1] + 1e-3


def test_lyapunov_function_does_not_increase_under_state_feedback(ex3, d3):
    for y0 in (0.45, 1.0):
        r = simulate(d3, ex3.physical, ex3.theta, ex3.reference, t_end=10, y0=y0, mode="state",
                     theta_hat0=[0.0], rtol=1e-10, atol=1e-12)
        e = np.column_stack([r[f"e_{i}"] for i in (1, 2, 3)])
        tt = r["theta_hat_1"] - ex3.theta[0]
        V = np.einsum("ij,jk,ik->i", e, d3.P, e) + 0.5 * tt ** 2 / d3.gamma[0, 0]
        assert np.max(np.diff(V)) < 1e-7 * V[0]
        assert V[-1] < 0.05 * V[0]
        assert not r["v_saturated"].any()  # the saturation is idle under state feedback from E0


def _distance(of, sf):
    return max(np.max(np.abs(of["y"] - sf["y"])), np.max(np.abs(of["theta_hat_1"] - sf["theta_hat_1"])))


def test_output_feedback_approaches_state_feedback_like_epsilon_example2(ex2, d2):
    """Figs. 1-2 conditions (zero initial conditions, y_r'(0) = 0: no peaking)."""
    kw = dict(t_end=20.0, y0=0.0, theta_hat0=[0.0, 2.0], adapt=[True, False], params={"a": 1.0, "c": 2.0})
    sf = simulate(d2, ex2.physical, ex2.theta, ex2.reference, mode="state", **kw)
    dist = [_distance(simulate(d2, ex2.physical, ex2.theta, ex2.reference, epsilon=eps, **kw), sf)
            for eps in (0.04, 0.02, 0.01, 0.005)]
    ratios = np.array(dist[1:]) / np.array(dist[:-1])
    assert np.all(ratios > 0.4) and np.all(ratios < 0.6), dist


def test_output_feedback_approaches_state_feedback_like_epsilon_example3(ex3, d3):
    """Example 3 from y(0) = 0: y_r'(0) = 0.1, so e(0) = [0, -0.1, 0].  With the observer started
    at the true error (q(0) = [0, -0.1 eps, 0]) there is no peaking and the distance shrinks like
    eps.  Started at q(0) = 0 it does not (see the next test)."""
    kw = dict(t_end=10.0, y0=0.0, theta_hat0=[0.0])
    sf = simulate(d3, ex3.physical, ex3.theta, ex3.reference, mode="state", **kw)
    dist = [_distance(simulate(d3, ex3.physical, ex3.theta, ex3.reference, epsilon=eps,
                               q0=[0.0, -0.1 * eps, 0.0], **kw), sf)
            for eps in (0.04, 0.02, 0.01, 0.005)]
    ratios = np.array(dist[1:]) / np.array(dist[:-1])
    assert np.all(ratios > 0.4) and np.all(ratios < 0.6), dist


def test_example3_input_integrator_keeps_an_order_one_kick_from_mild_peaking(ex3, d3):
    """With q(0) = 0 the estimate of e_3 peaks like 0.1/eps for a time like eps, below S = 75: v
    is not saturated, and u = z = integral of v takes an O(1) kick that does not vanish with eps.
    Measured: the y distance stays about 0.043 for eps from 0.04 down to 0.005."""
    kw = dict(t_end=5.0, y0=0.0, theta_hat0=[0.0])
    sf = simulate(d3, ex3.physical, ex3.theta, ex3.reference, mode="state", **kw)
    dy = []
    for eps in (0.04, 0.01):
        of = simulate(d3, ex3.physical, ex3.theta, ex3.reference, epsilon=eps, **kw)
        assert not of["v_saturated"].any()
        dy.append(np.max(np.abs(of["y"] - sf["y"])))
    assert dy[1] > 0.9 * dy[0] > 0.03


def test_peaking_kick_on_estimates_is_bounded_by_gamma_S_times_saturation_time(ex2, d2, fig3_5):
    """With y(0) = 1 the distance to state feedback need not shrink: the saturated adaptation law
    moves theta_hat by at most gamma_i * S_i per second while phi is saturated.  Measured here."""
    sf = run2(ex2, d2, "fig3_5", mode="state", t_end=1.0)
    of = run2(ex2, d2, "fig3_5", t_end=1.0)
    t_sat = of.time[np.nonzero(of["phi_saturated"])[0][-1]]
    kick = np.abs(of.at(t_sat, "theta_hat_2") - sf.at(t_sat, "theta_hat_2"))
    bound = d2.gamma[1, 1] * d2.S_i[1] * t_sat
    assert kick <= bound
    assert kick > 0.05  # a real, visible kick: this is why peaking cases do not converge like eps


@pytest.mark.parametrize("method", ["forward_euler", "backward_euler", "bilinear", "zoh"])
def test_sampled_controller_converges_to_continuous_as_T_shrinks(ex2, d2, method):
    """First order in T: halving T halves the largest deviation from the continuous loop.

    Over the first 4 s (the transient, the observer's peak and the adaptation's fast part,
    where the deviation is largest: at t = 2-3 s for every method)."""
    kw = dict(y0=0.0, theta_hat0=[0.0, 1.1], adapt=[True, True], params={"a": -1.0, "c": 2.0})
    t_end = 4.0
    tg = np.arange(0, t_end + 1e-5, 1e-2)
    cont = simulate(d2, ex2.physical, ex2.theta, ex2.reference, t_end=t_end, t_eval=tg, **kw)
    errs = []
    for T in (1e-3, 5e-4, 2.5e-4):
        s = simulate_sampled(d2, ex2.physical, ex2.theta, ex2.reference, T=T, t_end=t_end,
                             method=method, substeps=1, **kw)
        s = s.data[::int(round(1e-2 / T))]
        errs.append(np.max(np.abs(s["y"] - cont["y"])))
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] / errs[0] < 0.35
    assert errs[2] < 5e-4


def test_discrete_update_keeps_estimate_in_omega_delta_for_large_T(ex3, d3):
    """T = 5e-3 made a plain forward-Euler projection step diverge (spec, section 5); clipping holds."""
    s = simulate_sampled(d3, ex3.physical, ex3.theta, ex3.reference, T=5e-3, t_end=5, y0=1.0,
                         method="backward_euler", substeps=5, theta_hat0=[0.0])
    lo, hi = d3.plant.omega.bounds(enlarged=True)
    assert np.all(s["theta_hat_1"] >= lo[0] - 1e-12) and np.all(s["theta_hat_1"] <= hi[0] + 1e-12)
    assert np.all(np.abs(s["v"]) <= d3.S + 1e-12)


def test_failing_plant_keeps_what_was_computed(ex2, d2):
    """A plant function that fails halfway stops the run cleanly with the partial result kept."""
    import dataclasses

    from hgadapt import SimulationError

    def broken_rhs(xi, u, prm):
        if xi[0] > 0.5:
            raise OverflowError("sensor model out of range")
        return ex2.physical.rhs(xi, u, prm)

    plant = dataclasses.replace(ex2.physical, rhs=broken_rhs)
    with pytest.raises(SimulationError, match="OverflowError .* sensor model out of range") as info:
        simulate(d2, plant, ex2.theta, ex2.reference, t_end=20.0, adapt=[True, False])
    part = info.value.partial
    assert part.failed and "sensor model" in part.meta["error"]
    assert 0.5 < part.time[-1] < 20.0 and np.all(np.isfinite(part["y"]))
    assert part["y"].max() <= 0.5 + 1e-6
    with pytest.raises(SimulationError, match="non-finite") as info:
        simulate_sampled(d2, dataclasses.replace(ex2.physical, rhs=lambda xi, u, prm: [xi[1], float("inf")]),
                         ex2.theta, ex2.reference, T=1e-3, t_end=1.0)
    part = info.value.partial
    assert len(part) >= 1 and np.all(np.isfinite(part["y"])) and "non-finite" in part.meta["error"]
