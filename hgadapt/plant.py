"""The plant class of Khalil (1996), in input-output form.

    y^(n) = f0(x, z) + theta^T f(x, z) + (g0 + theta^T g) u^(m)

with x = [y, y', ..., y^(n-1)] and z = [u, u', ..., u^(m-1)] (Section I of the
paper; ``../shared/spec/khalil1996.md`` section 1).  The m integrators added at
the input make v = u^(m) the control of the augmented system.

Assumption 1 (g0 + theta^T g != 0 on Omega_delta) is checked here.
Assumption 2 (minimum phase: the zero dynamics are input-to-state stable) cannot
be checked automatically in general; it is the user's responsibility, and it is
what makes the bound Z on z used by the design meaningful.
"""

from __future__ import annotations

import math
import numbers
import random
from dataclasses import dataclass, field
from typing import Callable

from .errors import PlantError
from .parameter_set import Ball, Hypercube

__all__ = ["IOPlant"]


@dataclass(frozen=True)
class IOPlant:
    """A SISO plant in the paper's input-output form.

    Parameters
    ----------
    n : int
        Order of the output equation (relative degree n - m).
    m : int
        Number of input derivatives in the model, 0 <= m < n.
    f0 : callable
        ``f0(x, z) -> float`` with x a list of n floats, z a list of m floats.
    f : callable
        ``f(x, z) -> sequence of p floats`` (the regressor multiplying theta).
    g0 : float
        Known constant part of the input gain.
    g : sequence of float, shape (p,)
        Known constants multiplying theta in the input gain.
    omega : Hypercube or Ball
        The known parameter set Omega and its enlargement delta.
    name : str
        A label used in reports.
    param_names : sequence of str, optional
        Names of theta_1..theta_p for reports and plots (default ``theta_1`` ...).
    source : dict, optional
        Where the functions come from (for instance ``{"example": "example3"}``), so
        that an FMU or a worker process can rebuild the plant.  Informational here.

    Raises
    ------
    PlantError
        On m >= n, wrong lengths, a function that returns the wrong shape or a
        non-finite value at a probe point, or a violation of Assumption 1 somewhere
        on Omega_delta (the message names a point where g0 + theta^T g = 0).
    """

    n: int
    m: int
    f0: Callable
    f: Callable
    g0: float
    g: tuple
    omega: object
    name: str = "plant"
    param_names: tuple = ()
    source: dict = field(default_factory=dict)

    def __post_init__(self):
        n, m = self.n, self.m
        if not (isinstance(n, numbers.Integral) and n >= 1):
            raise PlantError(f"n must be a positive integer (the order of y^(n)), got {n!r}")
        if not (isinstance(m, numbers.Integral) and m >= 0):
            raise PlantError(f"m must be a non-negative integer (the order of u^(m)), got {m!r}")
        if m >= n:
            raise PlantError(
                f"m = {m} >= n = {n}: the paper's class needs relative degree n - m >= 1; "
                "check that n counts the output derivatives and m the input derivatives")
        if not isinstance(self.omega, (Hypercube, Ball)):
            raise PlantError("omega must be a hgadapt Hypercube or Ball (the parameter set Omega)")
        p = self.omega.p
        try:
            g = tuple(float(v) for v in self.g)
        except (TypeError, ValueError) as exc:
            raise PlantError(f"g must be a sequence of p = {p} numbers, got {self.g!r}") from exc
        if len(g) != p:
            raise PlantError(
                f"g has {len(g)} entries but Omega has p = {p} parameters: give one g_i per theta_i")
        if not all(math.isfinite(v) for v in g) or not math.isfinite(float(self.g0)):
            raise PlantError(f"g0 and g must be finite, got g0 = {self.g0!r}, g = {g!r}")
        object.__setattr__(self, "g", g)
        object.__setattr__(self, "g0", float(self.g0))
        names = tuple(self.param_names) or tuple(f"theta_{i + 1}" for i in range(p))
        if len(names) != p:
            raise PlantError(f"param_names has {len(names)} names for p = {p} parameters")
        object.__setattr__(self, "param_names", names)
        if not callable(self.f0) or not callable(self.f):
            raise PlantError("f0 and f must be callables f0(x, z) and f(x, z)")
        self._check_functions()
        self._check_assumption1()

    @property
    def p(self):
        """Number of unknown parameters."""
        return self.omega.p

    # ------------------------------------------------------------------ checks
    def _probe_points(self):
        rng = random.Random(12345)
        pts = [([0.0] * self.n, [0.0] * self.m)]
        for _ in range(4):
            pts.append(([rng.uniform(-1, 1) for _ in range(self.n)],
                        [rng.uniform(-1, 1) for _ in range(self.m)]))
        return pts

    def _check_functions(self):
        p = self.p
        for x, z in self._probe_points():
            where = f"x = {_fmt(x)}, z = {_fmt(z)}"
            try:
                v0 = self.f0(list(x), list(z))
            except Exception as exc:
                raise PlantError(f"f0 raised {type(exc).__name__}: {exc} at {where}") from exc
            try:
                v0 = float(v0)
            except (TypeError, ValueError) as exc:
                raise PlantError(f"f0 must return one number, it returned {v0!r} at {where}") from exc
            if not math.isfinite(v0):
                raise PlantError(f"f0 returned the non-finite value {v0} at {where}")
            try:
                fv = self.f(list(x), list(z))
            except Exception as exc:
                raise PlantError(f"f raised {type(exc).__name__}: {exc} at {where}") from exc
            try:
                fv = [float(v) for v in fv]
            except (TypeError, ValueError) as exc:
                raise PlantError(
                    f"f must return a sequence of p = {p} numbers, it returned {fv!r} at {where}") from exc
            if len(fv) != p:
                raise PlantError(
                    f"f returned {len(fv)} values at {where}, but Omega has p = {p} parameters")
            bad = [i for i, v in enumerate(fv) if not math.isfinite(v)]
            if bad:
                raise PlantError(
                    f"f_{bad[0] + 1} returned the non-finite value {fv[bad[0]]} at {where}")

    def gain_range(self):
        """(min, max) of g0 + theta^T g over Omega_delta, with the minimising and maximising theta."""
        g = list(self.g)
        if isinstance(self.omega, Hypercube):
            d = self.omega.delta
            lo = [a - d for a in self.omega.lower]
            hi = [b + d for b in self.omega.upper]
            th_min = [a if gi >= 0 else b for gi, a, b in zip(g, lo, hi)]
            th_max = [b if gi >= 0 else a for gi, a, b in zip(g, lo, hi)]
        else:
            r = math.sqrt(self.omega.k + self.omega.delta)
            norm = math.sqrt(sum(gi * gi for gi in g))
            direction = [gi / norm if norm > 0 else 0.0 for gi in g]
            th_min = [-r * di for di in direction]
            th_max = [r * di for di in direction]
        dot = lambda th: sum(gi * t for gi, t in zip(g, th))  # noqa: E731
        return (self.g0 + dot(th_min), self.g0 + dot(th_max), th_min, th_max)

    def _check_assumption1(self):
        gmin, gmax, th_min, th_max = self.gain_range()
        if gmin > 0 or gmax < 0:
            return
        # The gain is affine in theta: it vanishes on the segment between th_min and th_max.
        if gmax == gmin:
            zero = th_min
        else:
            s = (0.0 - gmin) / (gmax - gmin)
            zero = [a + s * (b - a) for a, b in zip(th_min, th_max)]
        raise PlantError(
            "Assumption 1 fails: g0 + theta^T g = 0 at theta = "
            f"{_fmt(zero)} in Omega_delta (the gain ranges over [{gmin:.6g}, {gmax:.6g}]); "
            "shrink Omega or delta so that the input gain keeps one sign")

    # ---------------------------------------------------------- constructors
    @classmethod
    def from_expressions(cls, n, m, f0, f, g0, g, omega, *, x=None, z=None, **kwargs):
        """Build a plant from sympy expressions, generating plain-Python functions.

        Parameters
        ----------
        f0 : sympy expression
        f : sequence of sympy expressions, length p
        x, z : sequence of sympy symbols, optional
            The symbols standing for [y .. y^(n-1)] and [u .. u^(m-1)].  By default
            ``x1..xn`` and ``z1..zm``.

        The generated functions use the ``math`` module only (no numpy), so they are
        cheap to call per sampling step.  The expressions are kept on the plant as
        ``source["expressions"]`` (strings) for later code generation.
        """
        import sympy as sp

        xs = list(x) if x is not None else list(sp.symbols(f"x1:{n + 1}"))
        zs = list(z) if z is not None else list(sp.symbols(f"z1:{m + 1}")) if m else []
        if len(xs) != n or len(zs) != m:
            raise PlantError(f"need {n} x symbols and {m} z symbols, got {len(xs)} and {len(zs)}")
        f_list = list(f)
        args = xs + zs
        f0_num = sp.lambdify(args, sp.sympify(f0), modules="math")
        f_num = [sp.lambdify(args, sp.sympify(fi), modules="math") for fi in f_list]

        def f0_fun(xv, zv):
            return f0_num(*xv, *zv)

        def f_fun(xv, zv):
            a = (*xv, *zv)
            return [fi(*a) for fi in f_num]

        source = dict(kwargs.pop("source", {}))
        source["expressions"] = {"f0": str(f0), "f": [str(fi) for fi in f_list],
                                 "x": [str(s) for s in xs], "z": [str(s) for s in zs]}
        return cls(n=n, m=m, f0=f0_fun, f=f_fun, g0=g0, g=g, omega=omega, source=source, **kwargs)

    def to_dict(self):
        """The plant's data (not its functions) for reports."""
        return {"name": self.name, "n": self.n, "m": self.m, "p": self.p, "g0": self.g0,
                "g": list(self.g), "omega": self.omega.to_dict(),
                "param_names": list(self.param_names), "source": self.source}


def _fmt(values):
    return "[" + ", ".join(f"{v:.6g}" for v in values) + "]"
