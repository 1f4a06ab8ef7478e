"""A user's own reference class: a hardening spring tracking a sum of tones.

    y'' = -theta_1 y - theta_2 y^3 - 0.5 y' + u        (theta_1 the stiffness, theta_2 its cubic part)

In the paper's form: n = 2, m = 0, f0 = -0.5 y', f = [-y, -y^3], g0 = 1, g = [0, 0];
Omega = [0.5, 3] x [0, 2], delta = 0.1.

The reference is the class :class:`Tones` below, not one of hgadapt's: it has the
interface of :class:`hgadapt.reference.Sinusoid` (``n_states = 0``,
``initial_state``, ``rhs``, ``output(t, w=(), tc=None)`` returning
[y_r, y_r', y_r''], ``breakpoints``, ``bounds``, ``to_dict``).  The Python FMU
runs the class itself; the native FMU has its ``output`` traced into C (plain
``math``, a helper of this file, the instance's numbers as constants).

    hgadapt design examples/tones.py
    hgadapt build examples/tones.py --runtime native      # or --runtime python
"""

import math

from hgadapt import Box, Hypercube, IOPlant
from hgadapt.examples import Example
from hgadapt.physical import PhysicalPlant


def tone(amplitude, omega, phase, k, t):
    """d^k/dt^k of amplitude sin(omega t + phase) = amplitude omega^k sin(omega t + phase + k pi/2)."""
    return amplitude * omega ** k * math.sin(omega * t + phase + 0.5 * math.pi * k)


class Tones:
    """y_r = offset + sum_i a_i sin(omega_i t + phase_i), with its n derivatives."""

    n_states = 0

    def __init__(self, n, amplitudes, omegas, phases=None, offset=0.0):
        self.n = int(n)
        self.amplitudes = [float(a) for a in amplitudes]
        self.omegas = [float(w) for w in omegas]
        self.phases = [0.0] * len(self.omegas) if phases is None else [float(p) for p in phases]
        self.offset = float(offset)

    def initial_state(self):
        return []

    def rhs(self, t, w, tc=None):
        return []

    def output(self, t, w=(), tc=None):
        out = []
        for k in range(self.n + 1):
            acc = self.offset if k == 0 else 0.0
            for a, om, ph in zip(self.amplitudes, self.omegas, self.phases):
                acc = acc + tone(a, om, ph, k, t)
            out.append(acc)
        return out

    def breakpoints(self, t0, t1):
        return []

    def bounds(self):
        """|y_r^(k) - offset_k| <= sum_i |a_i| omega_i^k: a box over [y_r .. y_r^(n)]."""
        h = [sum(abs(a) * abs(om) ** k for a, om in zip(self.amplitudes, self.omegas)) for k in range(self.n + 1)]
        lo = [-v for v in h]
        lo[0] += self.offset
        h[0] += self.offset
        return Box(lo, h)

    def to_dict(self):
        return {"kind": "tones", "n": self.n, "amplitudes": self.amplitudes, "omegas": self.omegas,
                "phases": self.phases, "offset": self.offset}


def f0(x, z):
    return -0.5 * x[1]


def f(x, z):
    return [-x[0], -x[0] ** 3]


def rhs(xi, u, prm):
    return [xi[1], -prm["k"] * xi[0] - prm["c"] * xi[0] ** 3 - 0.5 * xi[1] + u]


def make(k=2.0, c=1.0):
    plant = IOPlant(n=2, m=0, f0=f0, f=f, g0=1.0, g=[0.0, 0.0],
                    omega=Hypercube([0.5, 0.0], [3.0, 2.0], 0.1), name="tones",
                    param_names=("k", "c"), source={"file": __file__})
    physical = PhysicalPlant(name="hardening spring", state_names=("position", "velocity"), rhs=rhs,
                             output=lambda xi: xi[0], io_state=lambda xi, z, prm: [xi[0], xi[1]],
                             initial_state=lambda y0: [float(y0), 0.0], params={"k": k, "c": c},
                             state_units=("m", "m/s"), output_unit="m")
    reference = Tones(2, amplitudes=[0.4, 0.15], omegas=[0.6, 1.7], phases=[0.0, 0.5], offset=0.1)
    defaults = dict(poles=[-2.0, -2.0], gamma=[30.0, 30.0], epsilon=0.01,
                    E0=Box.symmetric([0.5, 0.5]), reference=reference.bounds(), theta_hat0=[1.0, 0.5])
    return Example(name="tones", title="Hardening spring tracking a sum of tones (a user reference class)",
                   citation="worked example of the hgadapt docs (user reference class)", plant=plant,
                   physical=physical, theta=[k, c], reference=reference, design_defaults=defaults,
                   cases={"tracking": {"y0": 0.0, "t_end": 30.0}})
