"""Reference generators giving yR = [y_r, y_r', ..., y_r^(n)].

* :class:`Sinusoid`: y_r = A sin(w t + phase) + offset, derivatives analytic (Example 3: 0.1 sin t).
* :class:`ReferenceModel`: a linear n-th order model with unit DC gain driven by a
  square wave r(t), y_r^(n) = -c_1 y_r^(n-1) - ... - c_n y_r + c_n r(t)
  (Example 2: y_r'' = -2 zeta w y_r' - w^2 y_r + w^2 r, the square wave's amplitude
  and period are parameters; **reconstructed** defaults 1 and 20 s, starting at +1).

Each generator has ``n_states``, ``initial_state()``, ``rhs(t, w)``,
``output(t, w) -> list of n + 1 floats``, ``breakpoints(t0, t1)`` (times where
the input jumps, for the solver) and ``bounds()`` (a Box over yR, an estimate
for the design's reference set).
"""

from __future__ import annotations

import math

from . import _linalg as la
from .errors import DesignError
from .sets import Box

__all__ = ["Sinusoid", "ReferenceModel", "SquareWave"]


class Sinusoid:
    """y_r = amplitude sin(omega t + phase) + offset, with n derivatives."""

    n_states = 0

    def __init__(self, n, amplitude=1.0, omega=1.0, phase=0.0, offset=0.0):
        self.n = int(n)
        self.amplitude, self.omega = float(amplitude), float(omega)
        self.phase, self.offset = float(phase), float(offset)

    def initial_state(self):
        return []

    def rhs(self, t, w, tc=None):
        return []

    def output(self, t, w=(), tc=None):
        a, om, ph = self.amplitude, self.omega, self.phase
        s = om * t + ph
        out = []
        for k in range(self.n + 1):
            # d^k/dt^k sin(s) = om^k sin(s + k pi/2)
            out.append(a * om ** k * math.sin(s + 0.5 * math.pi * k))
        out[0] += self.offset
        return out

    def breakpoints(self, t0, t1):
        return []

    def bounds(self):
        h = [abs(self.amplitude) * abs(self.omega) ** k for k in range(self.n + 1)]
        lo = [-v for v in h]
        lo[0] += self.offset
        h[0] += self.offset
        return Box(lo, h)

    def to_dict(self):
        return {"kind": "sinusoid", "n": self.n, "amplitude": self.amplitude, "omega": self.omega,
                "phase": self.phase, "offset": self.offset}


class SquareWave:
    """r(t) = +amplitude on [0, period/2), -amplitude on [period/2, period), repeated."""

    def __init__(self, amplitude=1.0, period=20.0):
        if not (math.isfinite(period) and period > 0):
            raise DesignError(f"square-wave period must be positive, got {period!r}")
        self.amplitude, self.period = float(amplitude), float(period)

    def __call__(self, t):
        half = 0.5 * self.period
        # A small guard so that t exactly on a switching time counts as after it.
        k = math.floor(t / half + 1e-12)
        return self.amplitude if k % 2 == 0 else -self.amplitude

    def breakpoints(self, t0, t1):
        half = 0.5 * self.period
        k = math.floor(t0 / half) + 1
        out = []
        while k * half < t1:
            out.append(k * half)
            k += 1
        return out


class ReferenceModel:
    """y_r from a linear model with unit DC gain driven by a command r(t).

    Parameters
    ----------
    coefficients : sequence of float, length n
        c_1..c_n of s^n + c_1 s^(n-1) + ... + c_n (Hurwitz).
    command : callable with ``breakpoints``
        r(t), e.g. :class:`SquareWave`.
    """

    def __init__(self, coefficients, command):
        self.c = [float(v) for v in coefficients]
        self.n = len(self.c)
        self.n_states = self.n
        if not la.is_hurwitz(self.c):
            raise DesignError(f"reference model s^n + ... with {self.c} is not Hurwitz")
        self.command = command

    @classmethod
    def second_order(cls, zeta=0.7, omega=1.0, amplitude=1.0, period=20.0):
        """Example 2's reference model y_r'' = -2 zeta w y_r' - w^2 y_r + w^2 r with a square wave."""
        return cls([2.0 * zeta * omega, omega ** 2], SquareWave(amplitude, period))

    def initial_state(self):
        return [0.0] * self.n

    def _top(self, t, w):
        n, c = self.n, self.c
        acc = c[n - 1] * self.command(t)
        for i in range(n):
            acc -= c[n - 1 - i] * w[i]
        return acc

    def rhs(self, t, w, tc=None):
        """w' (``tc``: the time at which to read the command, e.g. inside a solver segment)."""
        return list(w[1:]) + [self._top(t if tc is None else tc, w)]

    def output(self, t, w, tc=None):
        return list(w) + [self._top(t if tc is None else tc, w)]

    def breakpoints(self, t0, t1):
        return self.command.breakpoints(t0, t1)

    @staticmethod
    def advance(w, disc, r):
        """w_{k+1} = Ad w_k + Bd r with ``disc = (Ad, Bd)`` from :meth:`discrete`; plain floats."""
        Ad, Bd = disc
        return [sum(a * b for a, b in zip(row, w)) + bd * r for row, bd in zip(Ad, Bd)]

    def discrete(self, T):
        """Exact zero-order-hold step matrices (Ad, Bd) of the reference state for period T.

        Exact when the command is constant over each step (square-wave switching
        times on multiples of T).  Plain lists (Ad: n rows, Bd: n entries), computed
        without numpy, so the reference FMU can use them:
        w_{k+1} = Ad w_k + Bd r_k.
        """
        n = self.n
        M = [[0.0] * (n + 1) for _ in range(n + 1)]
        for i in range(n - 1):
            M[i][i + 1] = T
        for j in range(n):
            M[n - 1][j] = -self.c[n - 1 - j] * T
        M[n - 1][n] = self.c[-1] * T
        E = la.expm(M)
        return [row[:n] for row in E[:n]], [row[n] for row in E[:n]]

    def bounds(self, t_end=None):
        """A box over yR from a simulated period of the square-wave response, 5 % padded."""
        import numpy as np
        from scipy.integrate import solve_ivp
        per = getattr(self.command, "period", 20.0)
        t_end = 3 * per if t_end is None else t_end
        edges = [0.0] + self.breakpoints(0.0, t_end) + [t_end]
        w0 = np.zeros(self.n)
        outs = []
        for a, b in zip(edges[:-1], edges[1:]):
            tt = np.linspace(a, b, 400)
            tc = 0.5 * (a + b)
            sol = solve_ivp(lambda t, w: self.rhs(t, w, tc), (a, b), w0, t_eval=tt,
                            rtol=1e-9, atol=1e-12)
            for t, w in zip(sol.t, sol.y.T):
                outs.append(self.output(t, w, tc))
            w0 = sol.y[:, -1]
        arr = np.abs(np.array(outs)).max(axis=0) * 1.05
        return Box.symmetric(arr.tolist())

    def to_dict(self):
        d = {"kind": "reference_model", "coefficients": self.c}
        if isinstance(self.command, SquareWave):
            d["command"] = {"kind": "square_wave", "amplitude": self.command.amplitude,
                            "period": self.command.period}
        return d
