"""The plant description refuses what does not fit the paper's class, with messages that say where."""

import math

import pytest

from hgadapt import Ball, Hypercube, IOPlant, PlantError

OM = Hypercube([-1.0, 1.0], [1.0, 2.0], 0.1)


def f_ok(x, z):
    return [x[1], 0.0]


def f0_ok(x, z):
    return 0.0


def make(**kw):
    args = dict(n=2, m=0, f0=f0_ok, f=f_ok, g0=0.0, g=[0.0, 1.0], omega=OM)
    args.update(kw)
    return IOPlant(**args)


def test_valid_plant():
    assert make().p == 2


def test_m_not_below_n():
    with pytest.raises(PlantError, match="m = 2 >= n = 2"):
        make(m=2)


def test_wrong_g_length():
    with pytest.raises(PlantError, match="g has 3 entries but Omega has p = 2"):
        make(g=[0.0, 1.0, 2.0])


def test_assumption1_violation_names_a_point():
    with pytest.raises(PlantError, match="Assumption 1 fails") as info:
        make(g=[0.0, 1.0], omega=Hypercube([-1.0, -0.5], [1.0, 2.0], 0.1))
    msg = str(info.value)
    # The named point must indeed make the gain vanish.
    point = [float(v) for v in msg.split("theta = [")[1].split("]")[0].split(",")]
    assert abs(0.0 + point[1]) < 1e-12


def test_assumption1_ball():
    with pytest.raises(PlantError, match="Assumption 1 fails"):
        make(g0=1.0, g=[1.0, 0.0], omega=Ball(2, 1.0, 0.1))
    assert make(g0=2.0, g=[1.0, 0.0], omega=Ball(2, 1.0, 0.1)).p == 2


def test_f_wrong_shape_names_function_and_point():
    with pytest.raises(PlantError, match=r"f returned 3 values at x = \[0, 0\], z = \[\]"):
        make(f=lambda x, z: [1.0, 2.0, 3.0])


def test_f_non_finite_names_component():
    with pytest.raises(PlantError, match=r"f_1 returned the non-finite value inf at x = \[0, 0\]"):
        make(f=lambda x, z: [1.0 / x[0] if x[0] else math.inf, 0.0])


def test_f0_non_finite():
    with pytest.raises(PlantError, match="f0 returned the non-finite value nan"):
        make(f0=lambda x, z: math.nan)


def test_f_raising_is_reported():
    with pytest.raises(PlantError, match="f raised IndexError"):
        make(f=lambda x, z: [x[5], 0.0])


def test_sympy_plant_matches_handwritten():
    import sympy as sp
    from hgadapt.examples import example3
    x1, x2, x3, z1 = sp.symbols("x1 x2 x3 z1")
    p = IOPlant.from_expressions(3, 1, z1 + x1 - x3, [2 * (x1 * x2 + x2 ** 2 + x1 * x3)], 1.0, [0.0],
                                 Hypercube([0.0], [2.0], 0.1), x=[x1, x2, x3], z=[z1])
    for x, z in (([0.3, -0.2, 1.1], [0.5]), ([1.0, 2.0, -3.0], [-1.0])):
        assert p.f0(x, z) == pytest.approx(example3.f0(x, z))
        assert p.f(x, z) == pytest.approx(example3.f(x, z))
    assert "expressions" in p.source
