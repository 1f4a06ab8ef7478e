"""Design computations against the mathematics: Lyapunov equation, poles, c's, levels."""

import numpy as np
import pytest

from hgadapt import Box, DesignError, gain_from_poles
from hgadapt.observer import ObserverDiscretization, forward_euler_limit, observer_poles
from hgadapt.saturation_levels import LEVEL_DIGITS, round_up


def test_P_solves_lyapunov_and_K_places_poles(ex3):
    poles = [-1.0, -2.0 + 1.0j, -2.0 - 1.0j]
    d = ex3.design(K=None, poles=poles, search=False, c4=None)
    Am = d.A_m
    assert np.allclose(d.P @ Am + Am.T @ d.P, -d.Q, atol=1e-10)
    assert np.all(np.linalg.eigvalsh(d.P) > 0)
    assert np.allclose(np.sort_complex(np.linalg.eigvals(Am)), np.sort_complex(np.array(poles)), atol=1e-9)


@pytest.mark.parametrize("poles", [[-1.0], [-1.0, -2.5], [-1.0, -2.0 + 1.0j, -2.0 - 1.0j], [-0.7, -1.3, -3.0, -9.0]])
def test_P_is_the_correctly_rounded_exact_solution_of_the_lyapunov_equation(poles):
    """P is the exact rational solution for the float K and Q, rounded once: sympy solves the same
    equations independently, and P is exactly symmetric (the same P on every machine)."""
    import sympy
    from hgadapt.design import lyapunov_solution
    n = len(poles)
    K = gain_from_poles(poles)
    A = np.diag(np.ones(n - 1), 1)
    A[-1, :] -= K
    Q = np.diag([1.0 + 0.1 * i for i in range(n)])
    P = lyapunov_solution(A, Q)
    S = sympy.Matrix(n, n, lambda i, j: sympy.Symbol(f"p{min(i, j)}{max(i, j)}"))
    Qs = sympy.Matrix(n, n, lambda i, j: sympy.Rational(float(Q[i, j])))
    As = sympy.Matrix(n, n, lambda i, j: sympy.Rational(float(A[i, j])))
    sol = sympy.solve(list(As.T * S + S * As + Qs), list(S.free_symbols), dict=True)[0]
    exact = np.array([[float(S[i, j].subs(sol)) for j in range(n)] for i in range(n)])
    assert np.array_equal(P, exact) and np.array_equal(P, P.T)
    # The residual of a correctly rounded P is at most about 2 n |A| |P| u (u = 1.1e-16: each entry of P
    # off by half an ulp, plus the rounding of the residual's own products and sums, whatever BLAS
    # kernel computes them); 1e-13 |A| |P| leaves a factor of more than 50 for n <= 4.
    assert np.allclose(P @ A + A.T @ P, -Q, rtol=0, atol=1e-13 * np.abs(P).max() * np.abs(A).max())


def test_levels_are_rounded_up_to_the_stated_digits():
    assert round_up(55.01179406) == 55.02 and round_up(7.864112412361498) == 7.865
    assert round_up(55.0) == 55.0 and round_up(9999.5) == 10000.0 and round_up(1.0000000000000002) == 1.001
    assert round_up(1.5916e9 * 1.1) == 1.751e9 and round_up(0.375, 2) == 0.38
    # the float 3.3e-7 lies above the decimal 3.3e-7 (Decimal shows its exact value): up means up
    from decimal import Decimal
    assert Decimal(3.3e-7) > Decimal("3.3e-7") and round_up(3.3e-7, 2) == 3.4e-7
    for x in np.random.default_rng(3).lognormal(0.0, 8.0, 2000):
        r = round_up(x)
        assert x <= r <= x * (1 + 1e-3) and float(f"{r:.4g}") == r


def test_lambda_max_matches_the_eigenvalues():
    from hgadapt._linalg import lambda_max
    rng = np.random.default_rng(5)
    for n in (1, 2, 3, 5):
        X, Y = rng.normal(size=(n, n)), rng.normal(size=(n, n))
        A, B = X @ X.T, Y @ Y.T + n * np.eye(n)
        lam = np.max(np.linalg.eigvals(np.linalg.solve(B, A)).real)
        assert lambda_max(A.tolist(), B.tolist()) == pytest.approx(lam, rel=1e-12)
        assert lambda_max((A - 10 * np.eye(n)).tolist()) == pytest.approx(np.max(np.linalg.eigvalsh(A)) - 10,
                                                                          rel=1e-12, abs=1e-12)


def test_paper_gains_give_paper_poles():
    assert np.allclose(gain_from_poles([-1, -1 + 1j, -1 - 1j]), [2.0, 4.0, 3.0])
    assert np.allclose(gain_from_poles(np.roots([1, 1.4, 1.0])), [1.0, 1.4])


def test_example3_constants_match_paper(d3):
    # c2 = max over theta_hat in Omega_delta = [-0.1, 2.1], theta in Omega = [0, 2] of theta_tilde^2 / (2 Gamma),
    # by brute force on a grid that contains the vertices, against the design's closed form and the paper's 0.2205
    th_hat, th = np.linspace(-0.1, 2.1, 221), np.linspace(0.0, 2.0, 201)
    brute = float(np.max((th_hat[:, None] - th[None, :]) ** 2) / (2 * 10.0))
    assert d3.c2 == pytest.approx(brute, rel=1e-12) and d3.c2 == pytest.approx(0.2205)
    assert d3.c1 + d3.c2 < d3.c3 < d3.c4 == 2.4


def test_c1_of_box_is_vertex_maximum(d2):
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, (20000, 2))
    vals = np.einsum("ij,jk,ik->i", pts, d2.P, pts)
    assert vals.max() <= d2.c1 + 1e-12
    assert d2.c1 == pytest.approx(max(v @ d2.P @ v for v in np.array([[1, 1], [1, -1]])))


def test_c2_brute_force(d2):
    om = d2.plant.omega
    rng = np.random.default_rng(0)
    a = om.sample(rng, 20000, enlarged=True)
    b = om.sample(rng, 20000, enlarged=False)
    ginv = np.linalg.inv(d2.gamma)
    vals = 0.5 * np.einsum("ij,jk,ik->i", a - b, ginv, a - b)
    assert vals.max() <= d2.c2 + 1e-12
    assert vals.max() > 0.9 * d2.c2


@pytest.mark.parametrize("eps", [0.1, 0.01, 0.001])
def test_observer_poles_scale_with_one_over_epsilon(eps):
    alpha = [2.0, 4.0, 3.0]
    base = np.sort_complex(np.roots([1.0] + alpha))
    assert np.allclose(np.sort_complex(observer_poles(alpha, eps)), base / eps)


def test_forward_euler_limits_and_stability():
    assert forward_euler_limit([2.0, 4.0, 3.0]) == pytest.approx(1.0 / 3.0)
    assert forward_euler_limit([1.0, 1.0]) == pytest.approx(1.0)
    for alpha, lim in (([2.0, 4.0, 3.0], 1 / 3), ([1.0, 1.0], 1.0)):
        eps = 0.01
        inside = ObserverDiscretization(alpha, eps, 0.95 * lim * eps, "forward_euler")
        outside = ObserverDiscretization(alpha, eps, 1.05 * lim * eps, "forward_euler")
        assert inside.spectral_radius() < 1 < outside.spectral_radius()
        for m in ("backward_euler", "bilinear", "zoh"):
            assert ObserverDiscretization(alpha, eps, 20 * lim * eps, m).spectral_radius() < 1


def test_computed_levels_bound_the_functions_on_random_points(ex3):
    d = ex3.design(S=None, S_i=None)
    s = d.saturation_search
    assert all(s["check_passed"])
    # level = 1.1 x the maximum found, rounded up to LEVEL_DIGITS significant digits (at most 1e-3 more)
    assert s["max_found"][0] >= s["check_max"][0] and d.provenance["S"] == "computed"
    assert d.S == round_up(1.1 * s["max_found"][0], LEVEL_DIGITS) and s["level_digits"] == LEVEL_DIGITS == 4
    assert 1.1 * s["max_found"][0] <= d.S <= 1.1 * s["max_found"][0] * (1 + 1e-3)
    # Independent random points over E1 x Z x YR x Omega_delta never exceed the found maxima.
    rng = np.random.default_rng(7)
    R = np.linalg.cholesky(d.P).T
    law = d.law(saturate=False)
    worst = np.zeros(2)
    for _ in range(3000):
        w = rng.normal(size=3)
        w *= rng.random() ** (1 / 3) / np.linalg.norm(w)
        e = np.sqrt(d.c4) * np.linalg.solve(R, w)
        assert e @ d.P @ e <= d.c4 * (1 + 1e-9)
        psi, phi = law.psi_phi(e.tolist(), [rng.uniform(-33, 33)], rng.uniform(-0.1, 0.1, 4).tolist(),
                               [rng.uniform(-0.1, 2.1)])
        worst = np.maximum(worst, [abs(psi), abs(phi[0])])
    assert np.all(worst <= np.array(s["max_found"]) * (1 + 1e-9))
    # The paper's hand-computed levels (75, 25) are conservative with respect to the maxima.
    assert s["max_found"][0] < 75 and s["max_found"][1] < 25


def test_design_refuses_bad_choices(ex3, ex2):
    with pytest.raises(DesignError, match="not Hurwitz"):
        ex3.design(K=[1.0, -1.0, 1.0], search=False)
    with pytest.raises(DesignError, match="c4 = 2.0 must exceed c1 \\+ c2"):
        ex3.design(c4=2.0, search=False)
    with pytest.raises(DesignError, match="Gamma must be positive definite"):
        ex3.design(gamma=-1.0, search=False)
    with pytest.raises(DesignError, match="epsilon must be a positive"):
        ex3.design(epsilon=0.0, search=False)
    with pytest.raises(DesignError, match="give Z"):
        ex3.design(Z=None, search=False)
    with pytest.raises(DesignError, match="outside Omega"):
        ex3.design(theta_hat0=[3.0], search=False)
    with pytest.raises(DesignError, match="S must be positive"):
        ex2.design(S=-1.0, search=False)
    with pytest.raises(DesignError, match="observer polynomial .* not Hurwitz"):
        ex2.design(alpha=[-1.0, 1.0], search=False)
    with pytest.raises(DesignError, match="E0 has dimension 3"):
        ex2.design(E0=Box.symmetric([1, 1, 1]), search=False)


def test_report_lists_every_number_with_provenance(ex3):
    d = ex3.design()
    rep = d.report()
    for key in ("K", "P", "Q", "Gamma", "c1", "c2", "c3", "c4", "S", "S_i", "observer", "saturation_search"):
        assert key in rep
    assert rep["provenance"]["S"] == "given" and rep["provenance"]["P"] == "computed"
    assert rep["comparison"]["paper"] == {"S": 75.0, "S_i": [25.0]}
