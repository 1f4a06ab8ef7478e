"""The sampled controller on its own: bad measurements, state round trip, the z update."""

import math

import numpy as np
import pytest

from hgadapt import DesignError, SampledController


def drive(ctrl, ys, t0=0.0):
    out = []
    for k, y in enumerate(ys):
        t = t0 + k * ctrl.T
        yR = [0.1 * math.sin(t), 0.1 * math.cos(t), -0.1 * math.sin(t), -0.1 * math.cos(t)]
        out.append(ctrl.step(y, yR))
    return out


def test_nan_measurement_never_reaches_u(d3):
    c = SampledController(d3, 1e-3)
    drive(c, [1.0] * 50)
    v_before, th_before = c.v, list(c.theta_hat)
    out = drive(c, [math.nan, math.inf, -math.inf], t0=50e-3)
    assert all(math.isfinite(u) and math.isfinite(v) for u, v in out)
    assert out[0][1] == v_before and c.measurement_invalid and c.invalid_samples == 3
    assert c.theta_hat == th_before
    drive(c, [1.0] * 5, t0=53e-3)
    assert not c.measurement_invalid


def test_bounded_outputs_whatever_comes_in(d3):
    rng = np.random.default_rng(0)
    c = SampledController(d3, 2e-3)
    ys = rng.normal(0, 1e6, 2000)
    ys[::17] = np.nan
    lo, hi = d3.plant.omega.bounds(enlarged=True)
    for u, v in drive(c, ys):
        assert abs(v) <= d3.S
        assert lo[0] <= c.theta_hat[0] <= hi[0]


def test_state_round_trip_is_bit_identical(d3):
    a = SampledController(d3, 1e-3)
    ys = np.sin(np.arange(400) * 0.01) + 0.5
    drive(a, ys[:200])
    saved = a.get_state()
    first = drive(a, ys[200:], t0=0.2)
    b = SampledController(d3, 1e-3)
    b.set_state(saved)
    second = drive(b, ys[200:], t0=0.2)
    assert first == second
    a.reset()
    assert a.k == 0 and a.theta_hat == d3.theta_hat0


def test_z_update_is_exact_for_held_v(d3):
    c = SampledController(d3, 0.01)
    c.z = [0.5]
    c.v = 2.0
    c.advance()
    assert c.z == pytest.approx([0.5 + 2.0 * 0.01])


def test_refuses_bad_configuration(d3):
    with pytest.raises(DesignError, match="unknown observer discretization"):
        SampledController(d3, 1e-3, method="rk4")
    with pytest.raises(DesignError, match="sampling period T must be positive"):
        SampledController(d3, 0.0)
    with pytest.raises(DesignError, match="outside Omega"):
        SampledController(d3, 1e-3, theta_hat0=[5.0])
