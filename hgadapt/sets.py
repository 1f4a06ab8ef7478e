"""Compact sets used by the design: E0 (initial tracking errors), Z (integrator states), the reference set.

A :class:`Box` is a product of intervals; a :class:`LevelSet` is ``{e^T P e <= c}``
in the design's own P (Example 3's E0); an :class:`Ellipsoid` is
``{e^T M e <= r}`` for a user-given positive definite M.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

from .errors import DesignError

__all__ = ["Box", "LevelSet", "Ellipsoid", "set_from_dict"]


@dataclass(frozen=True)
class Box:
    """``{lower_i <= x_i <= upper_i}``.

    Parameters
    ----------
    lower, upper : sequence of float
        Bounds; ``Box.symmetric(h)`` builds ``[-h_i, h_i]``.
    """

    lower: tuple
    upper: tuple

    def __init__(self, lower, upper):
        lo = [float(v) for v in lower]
        hi = [float(v) for v in upper]
        if len(lo) != len(hi):
            raise DesignError(f"box bounds differ in length: {len(lo)} lower and {len(hi)} upper")
        for i, (a, b) in enumerate(zip(lo, hi)):
            if not (math.isfinite(a) and math.isfinite(b)):
                raise DesignError(f"box bounds must be finite, got [{a}, {b}] for entry {i + 1}")
            if a > b:
                raise DesignError(f"box entry {i + 1}: lower bound {a} exceeds upper bound {b}")
        object.__setattr__(self, "lower", tuple(lo))
        object.__setattr__(self, "upper", tuple(hi))

    @classmethod
    def symmetric(cls, half_widths):
        h = [abs(float(v)) for v in half_widths]
        return cls([-v for v in h], h)

    @property
    def dim(self):
        return len(self.lower)

    def vertices(self):
        import numpy as np
        return [np.array(v) for v in itertools.product(*zip(self.lower, self.upper))]

    def max_quadratic(self, P):
        """max of x^T P x over the box (P positive semidefinite: attained at a vertex).

        In plain floats with an exactly rounded sum (:func:`hgadapt._linalg.quadratic_form`),
        so that c1 is the same on every machine.
        """
        from ._linalg import quadratic_form
        P = [[float(a) for a in row] for row in P]
        return max(quadratic_form(v, P) for v in itertools.product(*zip(self.lower, self.upper)))

    def to_dict(self):
        return {"kind": "box", "lower": list(self.lower), "upper": list(self.upper)}


@dataclass(frozen=True)
class LevelSet:
    """``{e^T P e <= c}`` in the design's P."""

    c: float

    def __post_init__(self):
        if not (math.isfinite(self.c) and self.c > 0):
            raise DesignError(f"level-set E0 needs c > 0, got {self.c!r}")

    def max_quadratic(self, P):
        return float(self.c)

    def to_dict(self):
        return {"kind": "level_set", "c": self.c}


@dataclass(frozen=True)
class Ellipsoid:
    """``{e^T M e <= r}``, M symmetric positive definite."""

    M: tuple
    r: float

    def __init__(self, M, r):
        import numpy as np
        Ma = np.asarray(M, dtype=float)
        if Ma.ndim != 2 or Ma.shape[0] != Ma.shape[1]:
            raise DesignError(f"ellipsoid M must be a square matrix, got shape {Ma.shape}")
        if not np.allclose(Ma, Ma.T) or np.min(np.linalg.eigvalsh(Ma)) <= 0:
            raise DesignError("ellipsoid M must be symmetric positive definite")
        if not (math.isfinite(r) and r > 0):
            raise DesignError(f"ellipsoid needs r > 0, got {r!r}")
        object.__setattr__(self, "M", tuple(map(tuple, Ma.tolist())))
        object.__setattr__(self, "r", float(r))

    def max_quadratic(self, P):
        """r * lambda_max(M^-1/2 P M^-1/2) = r * lambda_max(M^-1 P).

        By bisection in plain floats (:func:`hgadapt._linalg.lambda_max`, no LAPACK), so
        that c1 is the same on every machine.
        """
        from ._linalg import lambda_max
        P = [[float(a) for a in row] for row in P]
        return float(self.r * lambda_max(P, [list(row) for row in self.M]))

    def to_dict(self):
        return {"kind": "ellipsoid", "M": [list(r) for r in self.M], "r": self.r}


def set_from_dict(data):
    """Rebuild a set from its ``to_dict()`` form (or from a plain list of half-widths: a symmetric box)."""
    if isinstance(data, (list, tuple)):
        return Box.symmetric(data)
    kind = data.get("kind")
    if kind == "box":
        if "half_widths" in data:
            return Box.symmetric(data["half_widths"])
        return Box(data["lower"], data["upper"])
    if kind == "level_set":
        return LevelSet(float(data["c"]))
    if kind == "ellipsoid":
        return Ellipsoid(data["M"], data["r"])
    raise DesignError(f"unknown set kind {kind!r}: use 'box', 'level_set' or 'ellipsoid'")
