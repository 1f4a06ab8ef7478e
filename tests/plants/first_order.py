"""A first-order plant with an unknown nonlinear drift: y' = theta sin(y) + u.

n = 1, m = 0: f0 = 0, f = [sin y], g0 = 1, g = [0]; Omega = [0, 2], delta = 0.1; theta = 1.2.
The observer only filters y (there is no derivative to estimate): noise adds a floor that does
not grow as epsilon shrinks, so there is no noise-optimal epsilon.
"""

import math

from hgadapt import Box, Hypercube, IOPlant
from hgadapt.examples import Example
from hgadapt.physical import PhysicalPlant
from hgadapt.reference import Sinusoid


def f0(x, z):
    return 0.0


def f(x, z):
    return [math.sin(x[0])]


def rhs(xi, u, prm):
    return [prm["theta"] * math.sin(xi[0]) + u]


def make(theta=1.2):
    plant = IOPlant(n=1, m=0, f0=f0, f=f, g0=1.0, g=[0.0], omega=Hypercube([0.0], [2.0], 0.1),
                    name="first_order", param_names=("theta",), source={"file": __file__})
    physical = PhysicalPlant(name="first_order", state_names=("y",), rhs=rhs, output=lambda xi: xi[0],
                             io_state=lambda xi, z, prm: [xi[0]], initial_state=lambda y0: [float(y0)],
                             params={"theta": theta})
    reference = Sinusoid(1, amplitude=0.5, omega=1.0)
    defaults = dict(poles=[-2.0], gamma=5.0, epsilon=0.01, E0=Box.symmetric([0.5]),
                    reference=reference.bounds(), theta_hat0=[1.0])
    return Example(name="first_order", title="First-order plant y' = theta sin y + u",
                   citation="hgadapt test plant", plant=plant, physical=physical, theta=[theta],
                   reference=reference, design_defaults=defaults, cases={"tracking": {"y0": 0.0, "t_end": 10.0}})
