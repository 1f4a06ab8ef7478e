"""Example 3 of Khalil (1996): a third-order nonlinear plant with zero dynamics.

Based on Kanellakopoulos, Kokotovic and Morse, "Systematic design of adaptive
controllers for feedback linearizable systems", IEEE TAC 36(11), 1991, as used in
Section VI of Khalil (1996):

    xi1' = xi2 + theta xi1^2,  xi2' = u + xi3,  xi3' = -xi3 + y,  y = xi1
    y''' = u' + (u + y - y'') + 2 theta (y y' + y'^2 + y y'')          n = 3, m = 1

z = u, v = u'; f0 = z + x1 - x3, f = [2 (x1 x2 + x2^2 + x1 x3)], g0 = 1, g = [0];
Omega = [0, 2], delta = 0.1, Gamma = 10, K = [2, 4, 3] (poles -1, -1 +- j), P from
Q = I, E0 = {e^T P e <= 2}, c4 = 2.4, |y_r|, |y_r'|, |y_r''| (and y_r''') <= 0.1,
|z| <= 33 on E1 (from the zero dynamics), S = 75, S1 = 25, observer alpha = [2, 4, 3],
eps = 0.01; theta = 1, y_r = 0.1 sin t, theta_hat(0) = 0.
"""

from __future__ import annotations

from ..parameter_set import Hypercube
from ..physical import PhysicalPlant
from ..plant import IOPlant
from ..reference import Sinusoid
from ..sets import Box, LevelSet

PAPER_LEVELS = {"S": 75.0, "S_i": [25.0]}


def f0(x, z):
    return z[0] + x[0] - x[2]


def f(x, z):
    return [2.0 * (x[0] * x[1] + x[1] * x[1] + x[0] * x[2])]


def rhs(xi, u, prm):
    th = prm["theta"]
    return [xi[1] + th * xi[0] * xi[0], u + xi[2], -xi[2] + xi[0]]


def output(xi):
    return xi[0]


def io_state(xi, z, prm):
    th = prm["theta"]
    y1 = xi[1] + th * xi[0] * xi[0]
    return [xi[0], y1, z[0] + xi[2] + 2.0 * th * xi[0] * y1]


def initial_state(y0):
    return [float(y0), 0.0, 0.0]


def make(theta=1.0, amplitude=0.1, omega=1.0):
    from .entry import Example
    plant = IOPlant(n=3, m=1, f0=f0, f=f, g0=1.0, g=[0.0], omega=Hypercube([0.0], [2.0], 0.1),
                    name="example3", param_names=("theta",), source={"example": "example3"})
    physical = PhysicalPlant(name="example3", state_names=("xi1", "xi2", "xi3"), rhs=rhs,
                             output=output, io_state=io_state, initial_state=initial_state,
                             params={"theta": float(theta)})
    reference = Sinusoid(3, amplitude=amplitude, omega=omega)
    defaults = dict(K=[2.0, 4.0, 3.0], Q=None, gamma=10.0, alpha=[2.0, 4.0, 3.0], epsilon=0.01,
                    E0=LevelSet(2.0), c4=2.4, Z=Box.symmetric([33.0]),
                    reference=Box.symmetric([0.1, 0.1, 0.1, 0.1]),
                    S=PAPER_LEVELS["S"], S_i=PAPER_LEVELS["S_i"], theta_hat0=[0.0],
                    comparison={"paper": PAPER_LEVELS})
    cases = {
        "fig6_y0_0p45": {"y0": 0.45, "theta_hat0": [0.0], "t_end": 14.0},
        "fig6_y0_1": {"y0": 1.0, "theta_hat0": [0.0], "t_end": 14.0},
    }
    return Example(name="example3", title="Example 3: Kanellakopoulos-Kokotovic-Morse (1991) third-order plant",
                   citation="I. Kanellakopoulos, P. V. Kokotovic, A. S. Morse, IEEE TAC 36(11), 1991; "
                            "H. K. Khalil, IEEE TAC 41(2), 1996, Section VI",
                   plant=plant, physical=physical, theta=[float(theta)], reference=reference,
                   design_defaults=defaults, cases=cases)
