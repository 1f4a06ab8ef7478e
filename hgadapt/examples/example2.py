"""Example 2 of Khalil (1996): a second-order linear plant with two unknown parameters.

Based on Astrom and Wittenmark, *Adaptive Control* (Addison-Wesley, 1989),
Example 4.8, as used in Section VI of Khalil (1996):

    y'' = -a y' + c u,   theta = [a, c],   -1.9 <= a <= 1.9,  1.1 <= c <= 2.9,  delta = 0.1

In the paper's form: n = 2, m = 0, f0 = 0, f = [-y', 0], g0 = 0, g = [0, 1].
Reference model y_r'' = -2 zeta w y_r' - w^2 y_r + w^2 r(t), zeta = 0.7, w = 1,
r a square wave (**reconstructed**: amplitude 1, period 20 s, starting at +1).
Design: K = [w^2, 2 zeta w] = [1, 1.4], P from Q = I (**reconstructed**: the
paper's matrix is lost in the scan), Gamma = 10 I, E0 = {|e1| <= 1, |e2| <= 1},
c4 = 4.8, S = 10.1, S1 = 10, S2 = 32.2 (the paper's hand-computed levels for
|y_r'| <= 1.5, |y_r''| <= 1.5), observer alpha = [1, 1], eps = 0.01.
"""

from __future__ import annotations

from ..parameter_set import Hypercube
from ..physical import PhysicalPlant
from ..plant import IOPlant
from ..reference import ReferenceModel
from ..sets import Box

PAPER_LEVELS = {"S": 10.1, "S_i": [10.0, 32.2]}


def f0(x, z):
    return 0.0


def f(x, z):
    return [-x[1], 0.0]


def rhs(xi, u, prm):
    return [xi[1], -prm["a"] * xi[1] + prm["c"] * u]


def output(xi):
    return xi[0]


def io_state(xi, z, prm):
    return [xi[0], xi[1]]


def initial_state(y0):
    return [float(y0), 0.0]


def make(a=1.0, c=2.0, zeta=0.7, omega=1.0, amplitude=1.0, period=20.0):
    from .entry import Example
    plant = IOPlant(n=2, m=0, f0=f0, f=f, g0=0.0, g=[0.0, 1.0],
                    omega=Hypercube([-1.9, 1.1], [1.9, 2.9], 0.1), name="example2",
                    param_names=("a", "c"), source={"example": "example2"})
    physical = PhysicalPlant(name="example2", state_names=("y", "y_d1"), rhs=rhs, output=output,
                             io_state=io_state, initial_state=initial_state,
                             params={"a": float(a), "c": float(c)}, state_units=("1", "1/s"))
    reference = ReferenceModel.second_order(zeta, omega, amplitude, period)
    defaults = dict(K=[omega ** 2, 2 * zeta * omega], Q=None, gamma=10.0, alpha=[1.0, 1.0],
                    epsilon=0.01, E0=Box.symmetric([1.0, 1.0]), c4=4.8,
                    reference=Box.symmetric([1.5, 1.5, 1.5]),
                    S=PAPER_LEVELS["S"], S_i=PAPER_LEVELS["S_i"], theta_hat0=[0.0, 2.0],
                    comparison={"paper": PAPER_LEVELS})
    cases = {
        "fig1_2": {"params": {"a": 1.0, "c": 2.0}, "y0": 0.0, "theta_hat0": [0.0, 2.0],
                   "adapt": [True, False], "t_end": 50.0},
        "fig3_5": {"params": {"a": -1.0, "c": 2.0}, "y0": 1.0, "theta_hat0": [0.0, 1.1],
                   "adapt": [True, True], "t_end": 50.0},
    }
    return Example(name="example2", title="Example 2: y'' = -a y' + c u (Astrom & Wittenmark Ex. 4.8)",
                   citation="K. J. Astrom and B. Wittenmark, Adaptive Control, 1989, Example 4.8; "
                            "H. K. Khalil, IEEE TAC 41(2), 1996, Section VI",
                   plant=plant, physical=physical, theta=[float(a), float(c)], reference=reference,
                   design_defaults=defaults, cases=cases)
