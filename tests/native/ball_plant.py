"""A test design for the native back-to-back tests: Ball Omega, p = 2, m = 2, math functions.

    y''' = f0(x, z) + theta^T f(x, z) + (g0 + theta^T g) v,   x = [y, y', y''], z = [u, u'], v = u''

with f0 and f plain Python over ``math`` (traced into sympy for the C), Omega the
ball theta^T theta <= 1 (delta = 0.25), g != 0 (so that psi enters phi) and a full
(non-diagonal) Gamma.  Only the controller matters here: the physical plant is a
placeholder with the right sizes, used for no closed loop.
"""

import math

from hgadapt import Ball, Box, IOPlant
from hgadapt.examples import Example
from hgadapt.physical import PhysicalPlant
from hgadapt.reference import Sinusoid


def f0(x, z):
    return -x[0] - 0.5 * x[1] * math.cos(x[2]) + 0.3 * math.sin(z[0]) * z[1] - 0.1 * x[2] ** 3


def f(x, z):
    return [math.sin(x[0]) * math.exp(-0.5 * x[1] * x[1]) + math.atan(x[2]) * z[0],
            math.sqrt(1.0 + x[0] * x[0] + z[1] * z[1]) - math.tanh(x[1]) / (2.0 + math.cos(x[0]))]


def rhs(xi, u, prm):
    return [xi[1], xi[2], -xi[0] - 2.0 * xi[1] - 2.0 * xi[2] + u]


def make():
    plant = IOPlant(n=3, m=2, f0=f0, f=f, g0=2.0, g=[0.5, -0.3], omega=Ball(2, 1.0, 0.25),
                    name="ballplant", param_names=("a", "b"), source={"file": __file__})
    physical = PhysicalPlant(name="ballplant", state_names=("y", "y1", "y2"), rhs=rhs,
                             output=lambda xi: xi[0], io_state=lambda xi, z, prm: [xi[0], xi[1], xi[2]],
                             initial_state=lambda y0: [float(y0), 0.0, 0.0], params={})
    reference = Sinusoid(3, amplitude=0.2, omega=1.0)
    defaults = dict(poles=[-1.0, -2.0, -3.0], gamma=[[4.0, 1.0], [1.0, 3.0]], alpha=[3.0, 3.0, 1.0],
                    epsilon=0.02, E0=Box.symmetric([0.2, 0.2, 0.2]), Z=Box.symmetric([2.0, 2.0]),
                    reference=reference.bounds(), S=40.0, S_i=[15.0, 12.0], theta_hat0=[0.3, -0.4],
                    search=False)
    return Example(name="ballplant", title="Ball-Omega test plant (p = 2, m = 2)",
                   citation="hgadapt tests", plant=plant, physical=physical, theta=[0.5, 0.2],
                   reference=reference, design_defaults=defaults, cases={"t": {"y0": 0.0, "t_end": 5.0}})
