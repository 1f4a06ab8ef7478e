"""A third-order plant with a stable zero (relative degree 2) and an unknown cubic term.

    xi1' = xi2,  xi2' = xi3 + u,  xi3' = -xi3 - theta xi1^3,   y = xi1

so y'' = xi3 + u and y''' = u' - (y'' - u) - theta y^3: n = 3, m = 1, z = u, v = u';
f0 = z - x3, f = [-x1^3], g0 = 1, g = [0]; Omega = [0.5, 1.5], delta = 0.1; theta = 1.
The zero dynamics xi3' = -xi3 - theta y^3 are stable (Assumption 2); on E1 they keep |z| within
the bound Z given below (checked by simulation in the tests, not derived).
"""

from hgadapt import Box, Hypercube, IOPlant
from hgadapt.examples import Example
from hgadapt.physical import PhysicalPlant
from hgadapt.reference import Sinusoid


def f0(x, z):
    return z[0] - x[2]


def f(x, z):
    return [-x[0] * x[0] * x[0]]


def rhs(xi, u, prm):
    return [xi[1], xi[2] + u, -xi[2] - prm["theta"] * xi[0] ** 3]


def io_state(xi, z, prm):
    return [xi[0], xi[1], xi[2] + z[0]]


def make(theta=1.0):
    plant = IOPlant(n=3, m=1, f0=f0, f=f, g0=1.0, g=[0.0], omega=Hypercube([0.5], [1.5], 0.1),
                    name="third_order_zero", param_names=("theta",), source={"file": __file__})
    physical = PhysicalPlant(name="third_order_zero", state_names=("xi1", "xi2", "xi3"), rhs=rhs,
                             output=lambda xi: xi[0], io_state=io_state,
                             initial_state=lambda y0: [float(y0), 0.0, 0.0], params={"theta": theta})
    reference = Sinusoid(3, amplitude=0.2, omega=1.0)
    defaults = dict(poles=[-2.0, -2.0, -2.0], gamma=2.0, epsilon=0.01, E0=Box.symmetric([0.2, 0.2, 0.2]),
                    Z=Box.symmetric([10.0]), reference=reference.bounds(), theta_hat0=[1.0])
    return Example(name="third_order_zero", title="Third-order plant with a stable zero",
                   citation="hgadapt test plant", plant=plant, physical=physical, theta=[theta],
                   reference=reference, design_defaults=defaults, cases={"tracking": {"y0": 0.0, "t_end": 10.0}})
