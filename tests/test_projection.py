"""Properties of the smoothed projection (eqs. 14-15) and of the discrete update."""

import numpy as np
import pytest

from hgadapt import Ball, Hypercube
from hgadapt.projection import make_projection


def _integrate(proj, th0, rng, steps=8000, h=1e-4, scale=5.0):
    """theta' = Proj(theta, phi(t)) with phi random piecewise constant, RK2 steps."""
    th = np.array(th0, dtype=float)
    path = [th.copy()]
    phi = rng.normal(0, scale, th.size)
    for k in range(steps):
        if k % 400 == 0:
            phi = rng.normal(0, scale, th.size)
        k1 = np.array(proj(th.tolist(), phi.tolist())[0])
        k2 = np.array(proj((th + h * k1).tolist(), phi.tolist())[0])
        th = th + 0.5 * h * (k1 + k2)
        path.append(th.copy())
    return np.array(path)


@pytest.mark.parametrize("seed", range(5))
def test_hypercube_projection_keeps_estimate_in_omega_delta(seed):
    rng = np.random.default_rng(seed)
    om = Hypercube([-1.9, 1.1], [1.9, 2.9], 0.1)
    proj = make_projection(om, np.diag([10.0, 3.0]))
    path = _integrate(proj, [0.0, 2.0], rng)
    lo, hi = om.bounds(enlarged=True)
    # RK2 with h = 1e-3 on a Lipschitz field: the tolerance is the integration error.
    assert np.all(path >= lo - 1e-6) and np.all(path <= hi + 1e-6)
    # ... and the estimate does reach beyond Omega, so the test exercises the projection.
    assert np.any(path < np.array(om.lower)) or np.any(path > np.array(om.upper))


@pytest.mark.parametrize("seed", range(5))
def test_ball_projection_keeps_estimate_in_omega_delta(seed):
    rng = np.random.default_rng(seed)
    om = Ball(3, 4.0, 0.5)
    gamma = np.array([[5.0, 1.0, 0.0], [1.0, 4.0, 0.5], [0.0, 0.5, 3.0]])
    proj = make_projection(om, gamma)
    path = _integrate(proj, [0.5, -0.5, 0.2], rng)
    r2 = np.sum(path ** 2, axis=1)
    assert np.max(r2) <= om.k + om.delta + 1e-5
    assert np.max(r2) > om.k


@pytest.mark.parametrize("kind", ["hypercube", "ball"])
def test_projection_does_not_increase_lyapunov(kind):
    """theta_tilde^T Gamma^-1 (Proj - Gamma phi) <= 0 for theta_hat in Omega_delta, theta in Omega."""
    rng = np.random.default_rng(1)
    if kind == "hypercube":
        om = Hypercube([0.0, -1.0, 2.0], [2.0, 1.0, 3.0], 0.2)
        gamma = np.diag([10.0, 2.0, 0.5])
    else:
        om = Ball(3, 2.0, 0.4)
        gamma = np.array([[4.0, 1.0, 0.3], [1.0, 3.0, 0.2], [0.3, 0.2, 2.0]])
    proj = make_projection(om, gamma)
    ginv = np.linalg.inv(gamma)
    th_hat = om.sample(rng, 3000, enlarged=True)
    theta = om.sample(rng, 3000, enlarged=False)
    phi = rng.normal(0, 5, (3000, 3))
    worst = -np.inf
    active = 0
    for a, b, c in zip(th_hat, theta, phi):
        out, flag = proj(a.tolist(), c.tolist())
        pr = np.array(out)
        val = (a - b) @ ginv @ (pr - gamma @ c)
        worst = max(worst, val)
        changed = not np.allclose(pr, gamma @ c)
        assert flag or not changed          # the 'active' flag reports every change
        active += changed
    assert worst <= 1e-9
    assert active > 50  # the projection was active in a good share of the samples


def test_clip_is_nearest_point():
    om = Hypercube([0.0], [2.0], 0.1)
    assert om.clip([5.0]) == [2.1] and om.clip([-3.0]) == [-0.1] and om.clip([1.0]) == [1.0]
    b = Ball(2, 1.0, 0.21)
    c = b.clip([3.0, 4.0])
    assert np.isclose(np.hypot(*c), 1.1) and np.isclose(c[0] / c[1], 0.75)
