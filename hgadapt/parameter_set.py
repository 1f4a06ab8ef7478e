"""The known compact convex parameter set Omega and its enlargement Omega_delta.

Khalil (1996), Section III: the unknown parameter vector theta lies in a known
compact convex set Omega, a hypercube ``{a_i <= theta_i <= b_i}`` or a ball
``{theta^T theta <= k}``.  Omega_delta enlarges it by ``delta > 0``:
``[a_i - delta, b_i + delta]`` for the hypercube, ``theta^T theta <= k + delta``
for the ball.  The smoothed projection keeps the estimate theta-hat in
Omega_delta.

Construction, ``contains``, ``clip`` and ``to_dict`` are plain Python (they run
inside the FMUs, which avoid numpy); the design-time helpers (``bounds``,
``sample``, ``c2``) use numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import DesignError

__all__ = ["Hypercube", "Ball", "parameter_set_from_dict"]


def _finite_vector(name, values):
    try:
        arr = [float(v) for v in (values if hasattr(values, "__iter__") else [values])]
    except (TypeError, ValueError) as exc:
        raise DesignError(f"{name} must be a sequence of numbers, got {values!r}") from exc
    if not arr:
        raise DesignError(f"{name} must not be empty")
    if not all(math.isfinite(v) for v in arr):
        raise DesignError(f"{name} must be finite, got {arr}")
    return arr


@dataclass(frozen=True)
class Hypercube:
    """Omega = {a_i <= theta_i <= b_i}.

    Parameters
    ----------
    lower, upper : sequence of float, shape (p,)
        The bounds a and b.  ``lower[i] <= upper[i]`` is required.
    delta : float
        The enlargement delta > 0 of Omega_delta.
    """

    lower: tuple
    upper: tuple
    delta: float

    kind = "hypercube"

    def __init__(self, lower, upper, delta):
        lo = _finite_vector("Omega lower bounds", lower)
        hi = _finite_vector("Omega upper bounds", upper)
        if len(lo) != len(hi):
            raise DesignError(
                f"Omega lower and upper bounds differ in length ({len(lo)} and {len(hi)}): "
                "give one bound of each kind per parameter")
        bad = [i for i, (a, b) in enumerate(zip(lo, hi)) if a > b]
        if bad:
            i = bad[0]
            raise DesignError(
                f"Omega: lower bound {lo[i]} exceeds upper bound {hi[i]} for theta_{i + 1}; "
                "swap them")
        _check_delta(delta)
        object.__setattr__(self, "lower", tuple(lo))
        object.__setattr__(self, "upper", tuple(hi))
        object.__setattr__(self, "delta", float(delta))
        d = float(delta)
        object.__setattr__(self, "_lo_d", tuple(a - d for a in lo))   # Omega_delta, for clip
        object.__setattr__(self, "_hi_d", tuple(b + d for b in hi))

    @property
    def p(self):
        """Number of parameters."""
        return len(self.lower)

    def bounds(self, enlarged=True):
        """Lower and upper bounds of Omega_delta (``enlarged``) or Omega, as numpy arrays."""
        import numpy as np
        d = self.delta if enlarged else 0.0
        return np.array(self.lower) - d, np.array(self.upper) + d

    def contains(self, theta, enlarged=False, tol=0.0):
        """True if theta lies in Omega (or Omega_delta when ``enlarged``), within ``tol``."""
        d = (self.delta if enlarged else 0.0) + tol
        th = [float(t) for t in theta]
        return len(th) == self.p and all(a - d <= t <= b + d
                                         for t, a, b in zip(th, self.lower, self.upper))

    def clip(self, theta):
        """Nearest point of Omega_delta to theta (component-wise clipping); plain floats.

        Component-wise clipping never increases any |theta_hat_i - theta_i| for a
        theta in Omega, so with a diagonal Gamma it never increases the parameter
        part of the Lyapunov function.
        """
        return list(map(min, map(max, theta, self._lo_d), self._hi_d))

    def c2(self, gamma_inv):
        """max over theta_hat in Omega_delta, theta in Omega of (1/2) theta_tilde^T Gamma^-1 theta_tilde.

        A convex quadratic attains its maximum over the box of differences at a vertex.
        """
        from ._linalg import quadratic_form         # plain floats: the same c2 on every machine
        G = [[float(a) for a in row] for row in gamma_inv]
        width = [b - a + self.delta for a, b in zip(self.lower, self.upper)]
        best = 0.0
        for signs in _sign_vertices(self.p):
            d = [w * s for w, s in zip(width, signs)]
            best = max(best, 0.5 * quadratic_form(d, G))
        return best

    def sample(self, rng, count, enlarged=True):
        """``count`` points spread over the box (uniform), shape (count, p)."""
        lo, hi = self.bounds(enlarged)
        return lo + (hi - lo) * rng.random((count, self.p))

    def to_dict(self):
        return {"kind": self.kind, "lower": list(self.lower), "upper": list(self.upper),
                "delta": self.delta}


@dataclass(frozen=True)
class Ball:
    """Omega = {theta^T theta <= k}, centred at the origin.

    Parameters
    ----------
    p : int
        Number of parameters.
    k : float
        The squared radius, k > 0.
    delta : float
        Omega_delta = {theta^T theta <= k + delta}.
    """

    p: int
    k: float
    delta: float

    kind = "ball"

    def __init__(self, p, k, delta):
        if int(p) != p or p < 1:
            raise DesignError(f"Ball: the number of parameters p must be a positive integer, got {p!r}")
        if not (math.isfinite(k) and k > 0):
            raise DesignError(f"Ball: the squared radius k must be positive and finite, got {k!r}")
        _check_delta(delta)
        object.__setattr__(self, "p", int(p))
        object.__setattr__(self, "k", float(k))
        object.__setattr__(self, "delta", float(delta))

    def contains(self, theta, enlarged=False, tol=0.0):
        th = [float(t) for t in theta]
        return len(th) == self.p and sum(t * t for t in th) <= self.k + (self.delta if enlarged else 0.0) + tol

    def clip(self, theta):
        """Nearest point of Omega_delta to theta (radial scaling); plain floats."""
        r2 = sum(t * t for t in theta)
        lim = self.k + self.delta
        if r2 <= lim:
            return list(theta)
        s = math.sqrt(lim / r2)
        return [t * s for t in theta]

    def c2(self, gamma_inv):
        """max of (1/2) theta_tilde^T Gamma^-1 theta_tilde: antipodal points on the largest eigenvector."""
        from ._linalg import lambda_max             # bisection, no LAPACK: the same c2 everywhere
        lam = lambda_max([[float(a) for a in row] for row in gamma_inv])
        return 0.5 * lam * (math.sqrt(self.k + self.delta) + math.sqrt(self.k)) ** 2

    def sample(self, rng, count, enlarged=True):
        """``count`` points spread over the ball (uniform in volume), shape (count, p)."""
        import numpy as np
        r = math.sqrt(self.k + (self.delta if enlarged else 0.0))
        d = rng.standard_normal((count, self.p))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        rad = r * rng.random(count) ** (1.0 / self.p)
        return d * rad[:, None]

    def to_dict(self):
        return {"kind": self.kind, "p": self.p, "k": self.k, "delta": self.delta}


def _check_delta(delta):
    try:
        ok = math.isfinite(delta) and delta > 0
    except TypeError:
        ok = False
    if not ok:
        raise DesignError(f"delta (the enlargement of Omega) must be a positive number, got {delta!r}")


def _sign_vertices(p):
    for code in range(2 ** p):
        yield [1.0 if (code >> i) & 1 else -1.0 for i in range(p)]


def parameter_set_from_dict(data):
    """Rebuild a :class:`Hypercube` or :class:`Ball` from its ``to_dict()`` form."""
    kind = data.get("kind")
    if kind == "hypercube":
        return Hypercube(data["lower"], data["upper"], data["delta"])
    if kind == "ball":
        return Ball(data["p"], data["k"], data["delta"])
    raise DesignError(f"unknown parameter set kind {kind!r}: use 'hypercube' or 'ball'")
