"""The catalogue's physical models agree with their input-output forms (the paper's derivations)."""

import numpy as np
import pytest

from hgadapt.examples import get_example


@pytest.mark.parametrize("name", ["example1", "example2", "example3"])
def test_io_form_matches_physical_model(name):
    """d/dt io_state(xi, z) = [x_2 .. x_n, f0 + theta^T f + (g0 + theta^T g) v] along the physical flow."""
    ex = get_example(name)
    plant, phys, prm = ex.plant, ex.physical, ex.physical.params
    rng = np.random.default_rng(3)
    h = 1e-6
    for _ in range(20):
        xi = rng.uniform(-1, 1, phys.n_states)
        z = rng.uniform(-1, 1, plant.m)
        v = float(rng.uniform(-1, 1))
        u = z[0] if plant.m else v
        dxi = np.array(phys.rhs(xi.tolist(), u, prm))
        dz = np.append(z[1:], v) if plant.m else np.zeros(0)

        def io(s):
            return np.array(phys.io_state((xi + s * dxi).tolist(), (z + s * dz).tolist(), prm))

        x = io(0.0)
        dx = (io(h) - io(-h)) / (2 * h)
        th = np.array(ex.theta)
        yn = (plant.f0(x.tolist(), z.tolist()) + th @ np.array(plant.f(x.tolist(), z.tolist()))
              + (plant.g0 + th @ np.array(plant.g)) * v)
        scale = max(1.0, float(np.max(np.abs(dx))))
        assert np.allclose(dx[:-1], x[1:], rtol=1e-6, atol=1e-6 * scale)
        assert dx[-1] == pytest.approx(yn, rel=1e-5, abs=1e-5 * scale)


def test_overrides_reach_the_physical_model():
    ex = get_example("example2", a=-0.5, c=2.5)
    assert ex.physical.params == {"a": -0.5, "c": 2.5} and ex.theta == [-0.5, 2.5]
    ex1 = get_example("example1", MgL=0.3)
    assert ex1.theta[0] != pytest.approx(1.0) and ex1.theta[3] == pytest.approx(1.0)
