"""The origin-linearised sampled loop and the predictions of hgadapt limits that need no co-simulation.

The linear loop is held to the executable specification: the sampled controller and the physical
plant (hgadapt.sampled.simulate_sampled), started a hair away from the origin with a zero reference,
decay below the predicted upper edge of epsilon and grow above it, on plants of our own making as
well as the paper's.
"""

import math
import os
import random

import numpy as np
import pytest

from hgadapt import limits as L
from hgadapt.errors import DesignError, SimulationError
from hgadapt.linear_loop import LinearLoop, equilibrium, upper_edge
from hgadapt.observer import ObserverDiscretization
from hgadapt.reference import Sinusoid
from hgadapt.sampled import simulate_sampled
from hgadapt.targets import example_of

PLANTS = os.path.join(os.path.dirname(__file__), "plants")


def _target(name):
    return name if name.startswith("example") else os.path.join(PLANTS, f"{name}.py")


def _design(ex):
    # The linearisation needs no saturation levels: given ones spare the level search.
    return ex.design(S=1e6, S_i=[1e6] * ex.plant.p, search=False)


def _amplitude(ex, d, eps, T, t_end, method="forward_euler"):
    """The sampled loop started at y0 = 1e-6 with a zero reference: max |e1| over the first and the last tenth."""
    zero = Sinusoid(d.n, amplitude=0.0)
    res = simulate_sampled(d, ex.physical, ex.theta, zero, T=T, t_end=t_end, method=method, epsilon=eps, y0=1e-6,
                           theta_hat0=ex.theta, substeps=20)
    e = np.abs(res["e"])
    k = max(2, len(e) // 10)
    return float(np.max(e[:k])), float(np.max(e[-k:]))


@pytest.mark.parametrize("name", ["duffing", "third_order_zero", "example3"])
def test_below_the_predicted_edge_the_sampled_loop_decays_and_above_it_grows(name):
    ex = example_of(_target(name))
    d = _design(ex)
    ratio = 0.5 * L.predictions(d.alpha, d.n, ())["forward_euler_r_star"]
    loop = LinearLoop(d, ex.physical, ex.theta)
    edge = upper_edge(loop, ratio=ratio, eps_min=1e-3, eps_max=10.0)["edge"]
    assert edge is not None
    for factor, grows in ((0.8, False), (1.25, True)):
        eps = factor * edge
        rho = loop.spectral_radius(eps, ratio * eps)
        assert (rho > 1) == grows
        steps = int(math.ceil(math.log(1e3) / abs(math.log(rho))))      # a factor 1e3 either way
        first, last = _amplitude(ex, d, eps, ratio * eps, steps * ratio * eps)
        if grows:
            assert last > 30 * first, (name, factor, first, last)
        else:
            assert last < first / 30, (name, factor, first, last)


def test_the_linear_loop_matrix_steps_like_the_sampled_loop_at_small_amplitude():
    """M run from the state the sampled loop starts in (xi = initial_state(a), q = 0, e1_prev = 0, z = 0: with
    forward Euler the controller's unstepped first sample is M's too) gives the sampled loop's e1 at every
    sample, to first order in the amplitude a (the plant's y^2 terms are second order)."""
    ex = example_of(_target("example3"))
    d = _design(ex)
    loop = LinearLoop(d, ex.physical, ex.theta)
    eps, T = 0.05, 0.05 / 6
    M = loop.matrix(eps, T)
    for a in (1e-4, 1e-5):
        res = simulate_sampled(d, ex.physical, ex.theta, Sinusoid(3, amplitude=0.0), T=T, t_end=40 * T,
                               epsilon=eps, y0=a, theta_hat0=ex.theta, substeps=50)
        x = np.zeros(M.shape[0])
        x[:3] = ex.physical.initial_state(a)
        pred = []
        for _ in range(len(res["e"])):
            pred.append(x[0])
            x = M @ x
        assert np.max(np.abs(res["e"] - pred)) < 1e-3 * a, (a, np.max(np.abs(res["e"] - pred)))
        assert np.max(np.abs(np.diff(pred))) > 1e-2 * a          # it moved: the comparison means something


def test_the_edge_at_a_fixed_T_lies_above_the_forward_euler_floor_and_grows_with_the_loop_slower():
    """At a fixed T the forward-Euler observer needs eps > T / r*; the linear loop is stable from there up to its
    edge.  A slower state-feedback loop (poles -1 instead of -6) has a larger edge (or none up to eps = 10)."""
    ex = example_of(_target("duffing"))
    fast = LinearLoop(_design(ex), ex.physical, ex.theta)
    slow = LinearLoop(ex.design(poles=[-1.0, -1.0], S=1e6, S_i=[1e6, 1e6], search=False), ex.physical, ex.theta)
    r_star = L.predictions([2.0, 1.0], 2, ())["forward_euler_r_star"]
    T = 1e-3
    e_fast = upper_edge(fast, T=T, eps_min=1e-5, eps_max=10.0)
    e_slow = upper_edge(slow, T=T, eps_min=1e-5, eps_max=10.0)
    assert T / r_star < e_fast["stable_from"] < 1.2 * T / r_star
    assert e_slow["edge"] is None or e_fast["edge"] < e_slow["edge"]
    assert slow.stable(2 * e_fast["edge"], T)
    assert fast.stable(0.5 * e_fast["edge"], T) and not fast.stable(1.1 * e_fast["edge"], T)


def _decays(ex, d, eps, T, method, steps):
    """Whether the sampled loop, started at y0 = 1e-6 with a zero reference, shrinks 30-fold over ``steps`` periods."""
    try:
        first, last = _amplitude(ex, d, eps, T, steps * T, method)
    except SimulationError:                                   # it blew up: it did not decay
        return False
    return math.isfinite(last) and last < first / 30


def _nothing_stable_above(loop, edge, T, eps_max):
    """The epsilons of a fine grid (not the search's) above ``edge`` at which the linear loop is stable."""
    return [float(e) for e in np.geomspace(edge, eps_max, 397)[1:] if loop.stable(e, T)]


@pytest.mark.integration          # sampled-loop runs on fine grids: the slow tier
@pytest.mark.parametrize("T, smallest_decaying", [(0.00398107, 0.02187), (0.01, 0.04573)])
def test_at_a_fixed_T_the_zoh_edge_lies_above_every_epsilon_at_which_the_sampled_loop_decays(T, smallest_decaying):
    """Example 3 with the zero-order-hold observer, the sweep of ``--epsilon 0.005:0.2:6`` (searched a decade beyond
    it each way, as the sweep does): where T/eps is several the linear loop has barely stable windows (0.00076 at
    T = 0.00398, spectral radius 0.99993) between unstable bands, below its stable band up to about 0.3.  The edge is
    the top of that band: the sampled loop decays at every epsilon of the grid up to it (the sweep met its criterion
    up to 0.2 too), every epsilon above it is unstable, and just above it the sampled loop grows."""
    ex = example_of("example3")
    d = _design(ex)
    loop = LinearLoop(d, ex.physical, ex.theta, method="zoh")
    grid = [float(e) for e in np.geomspace(0.005, 0.2, 6)]
    res = upper_edge(loop, T=T, eps_min=grid[0] / 10, eps_max=grid[-1] * 10)
    edge = res["edge"]
    assert edge is not None and res["windows"]                       # the windows are there, and reported
    assert all(hi < res["stable_from"] for _, hi in res["windows"])
    decaying = [e for e in grid if _decays(ex, d, e, T, "zoh", 3000)]
    assert grid[-1] in decaying and decaying == grid[-len(decaying):]         # 0.2 decays; the small ones do not
    assert decaying[0] == pytest.approx(smallest_decaying, rel=1e-3)          # the sweep's criterion: from here too
    if T < 0.005:                                                             # the figures docs/sweeps.md gives
        assert [[round(a, 5), round(b, 5)] for a, b in res["windows"]] == [[0.00076, 0.00076]]
        assert round(res["stable_from"], 3) == 0.014 and round(edge, 3) == 0.315
    assert max(decaying) <= edge, (edge, decaying)
    assert _nothing_stable_above(loop, edge, T, grid[-1] * 10) == []
    assert not _decays(ex, d, 1.25 * edge, T, "zoh", 3000)


@pytest.mark.integration          # sampled-loop runs on fine grids: the slow tier
def test_barely_stable_windows_below_the_band_do_not_set_the_edge_on_a_plant_of_our_own():
    """The third-order plant with a zero, slowed (poles -1) and given Example 3's observer polynomial
    s^3 + 2 s^2 + 4 s + 3 (its complex roots make the zoh loop's radius swing about 1 where T/eps is several):
    at T = 0.01 it is stable at a few isolated epsilons near 0.0005 - 0.0008, then from 0.027 to its edge.  The edge
    is the band's top: the sampled loop decays at 0.8 x it and grows at 1.25 x it, and nothing above it is stable."""
    ex = example_of(_target("third_order_zero"))
    d = ex.design(poles=[-1.0] * 3, alpha=[2.0, 4.0, 3.0], S=1e6, S_i=[1e6], search=False)
    loop = LinearLoop(d, ex.physical, ex.theta, method="zoh")
    T = 0.01
    res = upper_edge(loop, T=T, eps_min=T / 50, eps_max=10.0)
    edge = res["edge"]
    assert edge is not None and res["windows"] and res["stable_from"] > 10 * res["windows"][-1][1]
    assert _nothing_stable_above(loop, edge, T, 10.0) == []
    assert _decays(ex, d, 0.8 * edge, T, "zoh", 4000) and not _decays(ex, d, 1.25 * edge, T, "zoh", 4000)
    assert all(loop.stable(e, T) for e in np.geomspace(res["stable_from"], edge, 20))   # one band up to the edge


def test_a_barely_stable_window_above_the_band_does_not_set_the_edge_either():
    """Example 1 at T/eps = 1 (its forward-Euler limit r*): the loop is stable from the bottom of the span up to
    0.0107 and, alone above, at eps = T = 1 (radius 0.99995).  The edge is the band's top, not 'stable up to the end
    of the span': the sampled loop decays at 0.8 x it and grows at 1.25 x it."""
    ex = example_of("example1")
    d = _design(ex)
    loop = LinearLoop(d, ex.physical, ex.theta)
    res = upper_edge(loop, ratio=1.0, eps_min=1e-5, eps_max=1.0)
    edge = res["edge"]
    assert edge is not None and not res["stable_to_end"] and res["windows"] == [[1.0, 1.0]]
    assert 1 - 1e-4 < loop.spectral_radius(1.0, 1.0) < 1
    for factor, grows in ((0.8, False), (1.25, True)):
        eps = factor * edge
        rho = loop.spectral_radius(eps, eps)
        assert (rho > 1) == grows
        steps = int(math.ceil(math.log(1e3) / abs(math.log(rho))))
        first, last = _amplitude(ex, d, eps, eps, steps * eps)
        assert (last > 30 * first) if grows else (last < first / 30), (factor, first, last)


@pytest.mark.integration          # sampled-loop runs on fine grids: the slow tier
def test_example3s_scan_meets_the_criterion_above_the_edge_only_because_its_runs_are_short():
    """The limits table gives Example 3 'sweep criterion up to 0.33' above its predicted edge 0.287 (T/eps = 0.1667,
    forward Euler).  The scan's runs last 4 s (rms after 1.6 s, the observer started at the true error); at
    eps = 0.33 the loop is unstable (radius 1.022 a step, growth 0.40/s) but has not yet left the reference by then;
    over 10 - 20 s its rms error is 3."""
    from hgadapt.simulate import consistent_q0
    ex = example_of("example3")
    d = ex.design()
    loop = LinearLoop(d, ex.physical, ex.theta)
    r, eps = 0.1667, 0.33
    assert round(upper_edge(loop, ratio=r, eps_min=1e-4, eps_max=10.0)["edge"], 3) == 0.287
    rho = loop.spectral_radius(eps, r * eps)
    assert round(rho, 3) == 1.022 and round(math.log(rho) / (r * eps), 2) == 0.40
    q0 = consistent_q0(d, ex.physical, ex.reference, ex.physical.initial_state(0.0), epsilon=eps)
    res = simulate_sampled(d, ex.physical, ex.theta, ex.reference, T=r * eps, t_end=20.0, epsilon=eps, q0=q0)
    e = np.asarray(res["e"])
    t = np.arange(len(e)) * r * eps

    def rms(a, b):
        return float(np.sqrt(np.mean(e[(t >= a) & (t < b)] ** 2)))
    assert rms(1.6, 4.0) < 0.05 and rms(10.0, 20.0) > 1.0, (rms(1.6, 4.0), rms(10.0, 20.0))


def test_a_delayed_control_lowers_the_edge():
    ex = example_of(_target("duffing"))
    loop = LinearLoop(_design(ex), ex.physical, ex.theta)
    e0 = upper_edge(loop, ratio=1.0, eps_min=1e-4, eps_max=10.0)["edge"]
    e1 = upper_edge(loop, ratio=1.0, eps_min=1e-4, eps_max=10.0, delay=1)["edge"]
    assert e1 < e0
    with pytest.raises(DesignError, match="whole number of steps"):
        loop.matrix(0.01, 0.01, delay=0.5)


def test_a_plant_without_a_rest_point_at_y_zero_is_refused_naming_it():
    from hgadapt.physical import PhysicalPlant
    p = PhysicalPlant(name="drift", state_names=("y",), rhs=lambda xi, u, prm: [1.0], output=lambda xi: xi[0],
                      io_state=lambda xi, z, prm: [xi[0]], initial_state=lambda y0: [y0])
    with pytest.raises(DesignError, match="no rest point with y = 0"):
        equilibrium(p)


# ---------------------------------------------------------------- the observer's gains
@pytest.mark.parametrize("alpha, r", [([2.0, 1.0], 1.0), ([1.0, 1.0], 0.5), ([2.0, 4.0, 3.0], 1 / 6),
                                      ([3.0, 3.0, 1.0], 1.0), ([4.0, 6.0, 4.0, 1.0], 1.0)])
@pytest.mark.parametrize("method", ["forward_euler", "backward_euler", "bilinear"])
def test_the_steady_state_error_gain_is_what_the_observer_does_on_a_polynomial(alpha, r, method):
    n = len(alpha)
    kappa = L.observer_error_gain(alpha, r, method)
    eps, c = 1.0, 3.0                 # eps = 1: the simulation itself stays well conditioned
    obs = ObserverDiscretization(alpha, eps, r * eps, method)
    q, prev = [0.0] * n, 0.0
    T = r * eps
    errs = []
    for k in range(1, 600):
        t = k * T
        e1 = c * t ** n / math.factorial(n)
        q = obs.step(q, e1, prev)
        prev = e1
        errs.append(c * t - obs.estimate(q)[-1])              # e_n = e1^(n-1) = c t
    assert errs[-1] == pytest.approx(errs[-2], rel=1e-6)      # settled
    assert abs(errs[-1]) == pytest.approx(kappa * eps * c, rel=1e-6)


def test_the_error_gain_tends_to_the_continuous_observers_alpha_n_minus_1_over_alpha_n():
    for alpha in ([2.0, 1.0], [2.0, 4.0, 3.0], [4.0, 6.0, 4.0, 1.0]):
        for method in ("forward_euler", "backward_euler", "bilinear"):      # first order in r: within 2 r
            assert L.observer_error_gain(alpha, 1e-2, method) == pytest.approx(alpha[-2] / alpha[-1], rel=2e-2)
    assert L.observer_error_gain([2.0, 4.0, 3.0], 0.4) is None       # beyond r*: unstable
    assert L.observer_error_gain([2.0, 1.0], 0.5, "zoh") is None      # biased: the error grows


def test_the_quadrature_eps_star_minimises_the_rms_and_the_additive_one_is_too_large():
    rng = random.Random(4)
    for _ in range(20):
        n = rng.choice([2, 3, 4])
        c1, c2, d = rng.uniform(0.01, 1), rng.uniform(0.5, 5), 10 ** rng.uniform(-9, -4)
        grid = np.geomspace(1e-5, 10, 200001)
        rms = L.bound(grid, d, n, c1, c2, quadrature=True)
        e = L.eps_star(c1, c2, d, n)
        assert grid[np.argmin(rms)] == pytest.approx(e, rel=1e-3)
        additive = ((n - 1) * c2 * d / c1) ** (1 / n)
        assert additive / e == pytest.approx((n - 1) ** (1 / (2 * n)), rel=1e-12)
    assert L.eps_star(0.1, 1.0, 1e-6, 1) is None


def test_eps_star_from_a_measured_curve_follows_a_drifting_c1():
    """With c1 constant the curve minimiser is the formula's; with c1 falling as eps grows it moves up, as the
    rms of the two parts does."""
    n, c2, d = 2, 1.4, 1e-7
    eps = np.geomspace(1e-3, 0.05, 15)
    e_const, c1 = L.eps_star_from_curve(eps, 0.01 * eps, c2, d, n)
    assert e_const == pytest.approx(L.eps_star(0.01, c2, d, n), rel=2e-3) and c1 == pytest.approx(0.01, rel=1e-9)
    falling = 0.01 * eps * (eps / 1e-3) ** -0.2
    e_fall, _ = L.eps_star_from_curve(eps, falling, c2, d, n)
    brute = eps_grid = np.geomspace(1e-3, 0.05, 100001)
    c1_b = 0.01 * (eps_grid / 1e-3) ** -0.2
    brute = eps_grid[np.argmin(np.hypot(c1_b * eps_grid, c2 * d / eps_grid))]
    assert e_fall > e_const and e_fall == pytest.approx(brute, rel=2e-3)
    assert L.noise_for_eps_star(0.004, 0.01, c2, n) == pytest.approx(float(f"{0.01 * 0.004 ** 2 / c2:.2g}"))


def test_the_asymptotic_range_is_the_longest_run_within_the_factor():
    eps = [1e-4, 2e-4, 4e-4, 8e-4, 1.6e-3, 3.2e-3, 6.4e-3, 1.28e-2]
    c1 = [3.0, 0.4, 0.38, 0.36, 0.5, 0.75, 0.9, 40.0]           # a rounding floor below, the edge above
    err = [a * e for a, e in zip(c1, eps)]
    rng = L.asymptotic_range(eps, err, [True] * 8)
    assert rng["lo"] == 2e-4 and rng["edge"] == 3.2e-3 and rng["first_outside"] == 6.4e-3
    assert "2.25 x" in rng["reason"] and rng["below"] == [1e-4] and "word length" in rng["below_reason"]
    usable = [True] * 8
    usable[4] = False                                           # a saturated run ends the range there
    rng = L.asymptotic_range(eps, err, usable)
    assert rng["edge"] == 8e-4 and rng["reason"].startswith("the run failed, diverged or saturated")
    assert L.asymptotic_range(eps, err, [False] * 8)["edge"] is None
