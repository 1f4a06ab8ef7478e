"""The observer discretizations: the facts recorded in the spec (section 5), measured here again.

e1 = sin t, Example 3's polynomial s^3 + 2 s^2 + 4 s + 3, T = 0.1 eps; the error of
e_hat_3 (an estimate of e1'' = -sin t) over t in [2, 3] s.
"""

import math

import pytest

from hgadapt.observer import ObserverDiscretization, observer_rhs

ALPHA = [2.0, 4.0, 3.0]
EPS = (0.01, 0.003, 0.001)


def e_hat3_error(method, eps, ratio=0.1):
    T = ratio * eps
    ob = ObserverDiscretization(ALPHA, eps, T, method)
    q, prev, worst = [0.0, 0.0, 0.0], 0.0, 0.0
    for k in range(int(round(3.0 / T)) + 1):
        t = k * T
        e1 = math.sin(t)
        if k:
            q = ob.step(q, e1, prev)
        prev = e1
        if t >= 2.0:
            worst = max(worst, abs(ob.estimate(q)[2] + math.sin(t)))
    return worst


@pytest.mark.parametrize("method", ["forward_euler", "backward_euler", "bilinear"])
def test_errors_shrink_like_epsilon_at_fixed_ratio(method):
    errs = [e_hat3_error(method, e) for e in EPS]
    for (e_a, err_a), (e_b, err_b) in zip(zip(EPS, errs), zip(EPS[1:], errs[1:])):
        assert err_b / err_a == pytest.approx(e_b / e_a, rel=0.1)
    assert errs[0] < 0.02


def test_forward_euler_matches_recorded_values():
    errs = [e_hat3_error("forward_euler", e) for e in EPS]
    for got, want in zip(errs, (0.012, 0.0036, 0.0012)):
        assert got == pytest.approx(want, rel=0.05)


def test_zoh_is_biased_and_does_not_converge_at_fixed_ratio():
    errs = [e_hat3_error("zoh", e) for e in EPS]
    for got, want in zip(errs, (0.23, 0.80, 2.4)):
        assert got == pytest.approx(want, rel=0.05)
    assert errs[0] < errs[1] < errs[2]


def test_zoh_converges_as_T_shrinks_at_fixed_epsilon():
    errs = [e_hat3_error("zoh", 0.01, ratio=r) for r in (0.1, 0.01, 0.001)]
    # The bias goes away as T -> 0; what is left is the continuous observer's own O(eps) error.
    assert errs[0] > 10 * errs[1]
    assert errs[1] < 0.02 and errs[2] < 0.02
    assert errs[2] == pytest.approx(e_hat3_error("forward_euler", 0.01, ratio=0.001), rel=0.1)


def test_discrete_steps_approach_continuous_observer():
    """One forward-Euler step equals q + T q' of the continuous observer."""
    ob = ObserverDiscretization(ALPHA, 0.01, 1e-4, "forward_euler")
    q = [0.3, -0.2, 0.1]
    dq = observer_rhs(ALPHA, 0.01, q, 0.5)
    assert ob.step(q, 0.0, 0.5) == pytest.approx([a + 1e-4 * b for a, b in zip(q, dq)])


@pytest.mark.parametrize("n", range(1, 9))
def test_forward_euler_limit_of_binomial_alpha_is_two_to_machine_precision(n):
    """(s + 1)^n has one root of multiplicity n, which eigvals finds only to about u^(1/n) (r* was
    1.9997 for n = 4); the limit |1 - r| < 1 is r* = 2 exactly, and discrete poles 1 - r at r* +- 1e-9
    sit inside and outside the unit circle."""
    import numpy as np

    from hgadapt.observer import binomial_alpha, companion, forward_euler_limit
    r = forward_euler_limit(binomial_alpha(n))
    assert r == pytest.approx(2.0, rel=1e-13)
    A, _ = companion(binomial_alpha(n))
    assert max(abs(np.poly(A)[1:] - np.poly([-1.0] * n)[1:])) < 1e-12


@pytest.mark.parametrize("roots", [[-1.0, -1.01], [-1.0, -1.001, -1.002], [-0.999, -1.001], [-1 + 2j, -1 - 2j, -3.0]])
def test_forward_euler_limit_of_close_but_distinct_roots_is_not_merged(roots):
    import numpy as np

    from hgadapt.observer import forward_euler_limit
    lam = np.array(roots, dtype=complex)
    exact = float(np.min(-2.0 * lam.real / np.abs(lam) ** 2))
    assert forward_euler_limit(np.real(np.poly(lam))[1:]) == pytest.approx(exact, rel=1e-8)
