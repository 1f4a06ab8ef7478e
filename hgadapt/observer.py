"""The high-gain observer of Khalil (1996), eq. (31), in scaled coordinates, and its discretizations.

Continuous time, with q_i = eps^(i-1) e_hat_i (so that q does not peak):

    eps q_i' = q_{i+1} + alpha_i (e1 - q_1)   (i < n),    eps q_n' = alpha_n (e1 - q_1)

i.e. eps q' = A_o q + H e1 with A_o the companion matrix of
s^n + alpha_1 s^(n-1) + ... + alpha_n and H = alpha.  The estimation-error poles
are the roots of that polynomial divided by eps.

Sampled with period T and r = T / eps, every method below is written as

    q_k = F q_{k-1} + G0 e1_k + G1 e1_{k-1}

(e1_k the sample at t_k).  ``forward_euler`` (the default) and ``zoh`` use only
the previous sample; ``backward_euler`` and ``bilinear`` also the current one.
What was measured about each (spec section 5): forward Euler is stable only for
r < r* (|1 + r lambda_i| < 1 over the eigenvalues of A_o) and its errors shrink like
eps at fixed r; ``zoh`` is stable for every r but is biased: at fixed r its
estimates do not converge as eps -> 0 (the sampled output is treated as a
staircase); backward Euler and bilinear are stable for every r with errors
shrinking like eps.  The matrices are computed once per (eps, T, method) with the
plain-Python :mod:`hgadapt._linalg` (so that the FMU runs without numpy and
scipy; see there why), and the per-step update works on plain floats.  The
design-time helpers (poles, the forward-Euler limit) use numpy.
"""

from __future__ import annotations

import math
import sys
from operator import mul as _mul

from . import _linalg as la
from .errors import DesignError

__all__ = ["METHODS", "companion", "companion_lists", "observer_poles", "forward_euler_limit", "epsilon_problem",
           "ObserverDiscretization", "binomial_alpha", "check_alpha"]

METHODS = ("forward_euler", "backward_euler", "bilinear", "zoh")


def binomial_alpha(n):
    """alpha of (s + 1)^n: [C(n,1), ..., C(n,n)]."""
    return [float(math.comb(n, i)) for i in range(1, n + 1)]


def check_alpha(alpha, n):
    """Validate observer coefficients: n finite numbers making s^n + alpha_1 s^(n-1) + ... Hurwitz."""
    try:
        a = [float(v) for v in alpha]
    except (TypeError, ValueError) as exc:
        raise DesignError(f"observer alpha must be {n} numbers, got {alpha!r}") from exc
    if len(a) != n:
        raise DesignError(f"observer alpha has {len(a)} entries; the observer needs n = {n}")
    if not all(math.isfinite(v) for v in a):
        raise DesignError(f"observer alpha must be finite, got {a}")
    if not la.is_hurwitz(a):
        raise DesignError(
            f"observer polynomial s^{n} + ... with alpha = {a} is not Hurwitz; "
            "choose alpha_i so that every root has a negative real part")
    return a


def companion_lists(alpha):
    """A_o (list of n rows) and H (list) of eps q' = A_o q + H e1; plain floats."""
    n = len(alpha)
    A = [[0.0] * n for _ in range(n)]
    for i in range(n):
        if i + 1 < n:
            A[i][i + 1] = 1.0
        A[i][0] = -float(alpha[i])
    return A, [float(a) for a in alpha]


def companion(alpha):
    """A_o (n x n) and H (n) of eps q' = A_o q + H e1, as numpy arrays."""
    import numpy as np
    A, H = companion_lists(alpha)
    return np.array(A), np.array(H)


def observer_poles(alpha, epsilon):
    """Poles of the continuous estimation error dynamics: eigenvalues of A_o / eps."""
    import numpy as np
    A, _ = companion(alpha)
    return np.linalg.eigvals(A) / epsilon


def forward_euler_limit(alpha):
    """r* = sup{r : |1 + r lambda_i| < 1 for every eigenvalue lambda_i of A_o}.

    For lambda = -a + j b (a > 0), |1 + r lambda|^2 < 1 iff r < 2 a / |lambda|^2.
    Example 2 (s^2 + s + 1): 1.  Example 3 (s^3 + 2 s^2 + 4 s + 3): 1/3.
    Binomial alpha ((s + 1)^n): 2 for every n.

    A root of multiplicity k is computed only to about u^(1/k) (u the unit
    roundoff: 1.2e-4 for the quadruple root of (s + 1)^4), but the mean of its k
    computed copies is accurate to about u; so eigenvalues that lie within that
    distance of each other are replaced by their mean before the formula.
    """
    import numpy as np
    A, _ = companion(alpha)
    lam = _merge_clusters(np.linalg.eigvals(A))
    return float(np.min(-2.0 * lam.real / np.abs(lam) ** 2))


def _merge_clusters(lam):
    """Eigenvalues with each cluster of k within 4 u^(1/k) max(|mean|, 1) of its mean replaced by that mean."""
    import numpy as np
    lam = np.asarray(lam, dtype=complex)
    u = np.finfo(float).eps
    out, left = [], list(lam)
    while left:
        z = left.pop(0)
        group = [z]
        for k in range(len(left) + 1, 0, -1):       # the largest cluster around z that fits its own radius
            near = sorted(left, key=lambda w: abs(w - z))[:k - 1]
            cand = [z] + near
            mean = np.mean(cand)
            if all(abs(w - mean) <= 4.0 * u ** (1.0 / len(cand)) * max(abs(mean), 1.0) for w in cand):
                group = cand
                break
        for w in group[1:]:
            left.remove(w)
        mean = np.mean(group)
        out += [mean] * len(group)
    return np.array(out)


def _normal_power(x, k):
    """x ** k is a finite normal number (not inf, not 0, not subnormal)."""
    try:
        v = x ** k
    except OverflowError:
        return False
    return math.isfinite(v) and v >= sys.float_info.min


def epsilon_problem(epsilon, n):
    """None if the observer of order ``n`` can compute with ``epsilon`` (finite and > 0), else why.

    The observer scales its estimates by epsilon^0 .. epsilon^-(n-1) and its start by
    epsilon^0 .. epsilon^(n-1); both extremes must be finite normal numbers, so epsilon
    lies in [2^(-1022/(n-1)), 2^(1022/(n-1))] ([1.49e-154, 6.7e153] for n = 3).  The
    design, the controller and the native FMU (``hg_epsilon_ok`` in hg_controller.c, with
    this message) hold the same rule.
    """
    k = n - 1
    eps = float(epsilon)
    if k < 1 or (_normal_power(eps, k) and _normal_power(eps, -k)):
        return None
    return (f"epsilon = {eps!r} is refused: the observer scales its estimates by epsilon^0 .. epsilon^-{k} "
            f"(n = {n}), which overflow or underflow for it; choose epsilon between "
            f"{2.0 ** (-1022.0 / k):.3g} and {2.0 ** (1022.0 / k):.3g}")


class ObserverDiscretization:
    """The matrices F, G0, G1 of one discretization, and the per-step update.

    Parameters
    ----------
    alpha : sequence of float, length n
    epsilon : float
    T : float
        Sampling period.
    method : str
        One of :data:`METHODS`.
    """

    def __init__(self, alpha, epsilon, T, method="forward_euler"):
        if method not in METHODS:
            raise DesignError(f"unknown observer discretization {method!r}: choose one of {', '.join(METHODS)}")
        if not (math.isfinite(T) and T > 0):
            raise DesignError(f"sampling period T must be positive, got {T!r}")
        if not (math.isfinite(epsilon) and epsilon > 0):
            raise DesignError(f"epsilon must be positive, got {epsilon!r}")
        self.alpha = [float(a) for a in alpha]
        self.n = len(self.alpha)
        self.epsilon = float(epsilon)
        self.T = float(T)
        self.method = method
        problem = epsilon_problem(self.epsilon, self.n)
        if problem:
            raise DesignError(problem)
        self.ratio = self.T / self.epsilon
        T, eps, r = self.T, self.epsilon, self.ratio
        if not (math.isfinite(r) and r >= sys.float_info.min):
            raise DesignError(f"epsilon = {eps!r} is refused for T = {T!r}: T/epsilon = {r!r} is not a finite normal "
                              "number, so the observer cannot be discretized; choose epsilon and the sampling "
                              "period closer together")
        A, H = companion_lists(self.alpha)
        n = self.n
        eye = la.identity(n)
        zero = [0.0] * n
        try:
            if method == "forward_euler":
                F, G0, G1 = la.add(eye, A, r), zero, [r * h for h in H]
            elif method == "backward_euler":
                M = la.solve(la.add(eye, A, -r), eye)
                MH = la.matvec(M, H)
                F, G0, G1 = M, [r * v for v in MH], zero
            elif method == "bilinear":
                M = la.solve(la.add(eye, A, -0.5 * r), eye)
                MH = la.matvec(M, H)
                F = la.matmul(M, la.add(eye, A, 0.5 * r))
                G0 = G1 = [0.5 * r * v for v in MH]
            else:
                Phi = la.expm(la.scale(A, r))
                F, G0 = Phi, zero
                G1 = la.solve(A, la.matvec(la.add(Phi, eye, -1.0), H))
        except ZeroDivisionError:
            raise DesignError(f"the observer's step matrices are singular for T = {T!r}, epsilon = {eps!r}") from None
        if not all(math.isfinite(v) for v in [x for row in F for x in row] + list(G0) + list(G1)):
            raise DesignError(f"epsilon = {eps!r} is refused for T = {T!r}: the {method} observer's step matrices are "
                              f"not finite (T/epsilon = {r!r}); raise epsilon or shorten the sampling period")
        self.F = [list(row) for row in F]
        self.G0 = list(G0)
        self.G1 = list(G1)
        self.scale = [self.epsilon ** -i for i in range(n)]

    def spectral_radius(self):
        """Largest |eigenvalue| of F: below 1 iff the discrete observer is stable (uses numpy)."""
        import numpy as np
        return float(np.max(np.abs(np.linalg.eigvals(np.array(self.F)))))

    def step(self, q, e1_now, e1_prev):
        """q_k from q_{k-1}, e1_k and e1_{k-1}; plain floats."""
        return [sum(map(_mul, Fi, q)) + g0 * e1_now + g1 * e1_prev
                for Fi, g0, g1 in zip(self.F, self.G0, self.G1)]

    def estimate(self, q):
        """e_hat = [q_1, q_2 / eps, ..., q_n / eps^(n-1)]."""
        return list(map(_mul, q, self.scale))


def observer_rhs(alpha, epsilon, q, e1):
    """q' of the continuous observer; plain floats."""
    n = len(alpha)
    err = e1 - q[0]
    inv = 1.0 / epsilon
    out = [(q[i + 1] + alpha[i] * err) * inv for i in range(n - 1)]
    out.append(alpha[n - 1] * err * inv)
    return out
