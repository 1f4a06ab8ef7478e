"""A Duffing oscillator with unknown linear and cubic stiffness: y'' = -theta_1 y - theta_2 y^3 - 0.4 y' + u.

n = 2, m = 0: f0 = -0.4 y', f = [-y, -y^3], g0 = 1, g = [0, 0];
Omega = [0.5, 2] x [0.2, 2], delta = 0.1; theta = [1, 1].  The state-feedback loop is fast
(poles -6, -6), so the observer must be much faster still: the loop leaves the high-gain
regime at an epsilon inside the default grids.
"""

from hgadapt import Box, Hypercube, IOPlant
from hgadapt.examples import Example
from hgadapt.physical import PhysicalPlant
from hgadapt.reference import Sinusoid


def f0(x, z):
    return -0.4 * x[1]


def f(x, z):
    return [-x[0], -x[0] * x[0] * x[0]]


def rhs(xi, u, prm):
    return [xi[1], -prm["k1"] * xi[0] - prm["k3"] * xi[0] ** 3 - 0.4 * xi[1] + u]


def make(k1=1.0, k3=1.0):
    plant = IOPlant(n=2, m=0, f0=f0, f=f, g0=1.0, g=[0.0, 0.0], omega=Hypercube([0.5, 0.2], [2.0, 2.0], 0.1),
                    name="duffing", param_names=("k1", "k3"), source={"file": __file__})
    physical = PhysicalPlant(name="duffing", state_names=("y", "y_dot"), rhs=rhs, output=lambda xi: xi[0],
                             io_state=lambda xi, z, prm: [xi[0], xi[1]], initial_state=lambda y0: [float(y0), 0.0],
                             params={"k1": k1, "k3": k3})
    reference = Sinusoid(2, amplitude=0.5, omega=1.0)
    defaults = dict(poles=[-6.0, -6.0], gamma=[5.0, 5.0], epsilon=0.01, E0=Box.symmetric([0.5, 0.5]),
                    reference=reference.bounds(), theta_hat0=[1.25, 1.1])
    return Example(name="duffing", title="Duffing oscillator with unknown stiffness",
                   citation="hgadapt test plant", plant=plant, physical=physical, theta=[k1, k3],
                   reference=reference, design_defaults=defaults, cases={"tracking": {"y0": 0.0, "t_end": 10.0}})
