"""A second-order plant whose input gain is unknown: y'' = -y - theta_1 y' + theta_2 u.

n = 2, m = 0: f0 = -y, f = [-y', 0], g0 = 0, g = [0, 1]; Omega = [0, 1] x [1, 3], delta = 0.1
(the gain g0 + theta^T g = theta_2 stays >= 0.9 on Omega_delta: Assumption 1); theta = [0.5, 2].
Fast state feedback (poles -5, -5): the high-gain edge lies inside the default grids.
"""

from hgadapt import Box, Hypercube, IOPlant
from hgadapt.examples import Example
from hgadapt.physical import PhysicalPlant
from hgadapt.reference import Sinusoid


def f0(x, z):
    return -x[0]


def f(x, z):
    return [-x[1], 0.0]


def rhs(xi, u, prm):
    return [xi[1], -xi[0] - prm["damping"] * xi[1] + prm["gain"] * u]


def make(damping=0.5, gain=2.0):
    plant = IOPlant(n=2, m=0, f0=f0, f=f, g0=0.0, g=[0.0, 1.0], omega=Hypercube([0.0, 1.0], [1.0, 3.0], 0.1),
                    name="unknown_gain", param_names=("damping", "gain"), source={"file": __file__})
    physical = PhysicalPlant(name="unknown_gain", state_names=("y", "y_dot"), rhs=rhs, output=lambda xi: xi[0],
                             io_state=lambda xi, z, prm: [xi[0], xi[1]], initial_state=lambda y0: [float(y0), 0.0],
                             params={"damping": damping, "gain": gain})
    reference = Sinusoid(2, amplitude=0.5, omega=1.0)
    defaults = dict(poles=[-5.0, -5.0], gamma=[5.0, 5.0], epsilon=0.01, E0=Box.symmetric([0.5, 0.5]),
                    reference=reference.bounds(), theta_hat0=[0.5, 1.5])
    return Example(name="unknown_gain", title="Second-order plant with an unknown input gain",
                   citation="hgadapt test plant", plant=plant, physical=physical, theta=[damping, gain],
                   reference=reference, design_defaults=defaults, cases={"tracking": {"y0": 0.0, "t_end": 10.0}})
