"""A fourth-order chain with unknown nonlinear stiffness and input gain.

    y'''' = -4 y''' - theta_1 sin(y) + theta_2 u

n = 4, m = 0: f0 = -4 x4, f = [-sin x1, 0], g0 = 0, g = [0, 1]; Omega = [0, 2] x [0.5, 1.5],
delta = 0.1; theta = [1, 1].
"""

import math

from hgadapt import Box, Hypercube, IOPlant
from hgadapt.examples import Example
from hgadapt.physical import PhysicalPlant
from hgadapt.reference import Sinusoid


def f0(x, z):
    return -4.0 * x[3]


def f(x, z):
    return [-math.sin(x[0]), 0.0]


def rhs(xi, u, prm):
    return [xi[1], xi[2], xi[3], -4.0 * xi[3] - prm["stiffness"] * math.sin(xi[0]) + prm["gain"] * u]


def make(stiffness=1.0, gain=1.0):
    plant = IOPlant(n=4, m=0, f0=f0, f=f, g0=0.0, g=[0.0, 1.0], omega=Hypercube([0.0, 0.5], [2.0, 1.5], 0.1),
                    name="fourth_order", param_names=("stiffness", "gain"), source={"file": __file__})
    physical = PhysicalPlant(name="fourth_order", state_names=("y", "y1", "y2", "y3"), rhs=rhs,
                             output=lambda xi: xi[0], io_state=lambda xi, z, prm: list(xi[:4]),
                             initial_state=lambda y0: [float(y0), 0.0, 0.0, 0.0],
                             params={"stiffness": stiffness, "gain": gain})
    reference = Sinusoid(4, amplitude=0.3, omega=1.0)
    defaults = dict(poles=[-1.5, -1.5, -1.5, -1.5], gamma=[2.0, 2.0], epsilon=0.01,
                    E0=Box.symmetric([0.2, 0.2, 0.2, 0.2]), reference=reference.bounds(), theta_hat0=[1.0, 1.0])
    return Example(name="fourth_order", title="Fourth-order chain with unknown stiffness and gain",
                   citation="hgadapt test plant", plant=plant, physical=physical, theta=[stiffness, gain],
                   reference=reference, design_defaults=defaults, cases={"tracking": {"y0": 0.0, "t_end": 10.0}})
