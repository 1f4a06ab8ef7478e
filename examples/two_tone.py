"""A user's reference: the pendulum of my_plant.py tracking a two-tone y_r = 0.5 sin t + 0.3 sin 2.3 t.

The reference is an expression in t (:class:`hgadapt.reference.ExpressionReference`):
its derivatives y_r' and y_r'' are taken symbolically with sympy, and the design's
reference set is the box its bounds() give (a dense sample of 0..100 s, padded 5 %),
so the saturation levels are computed for this reference.

    hgadapt design examples/two_tone.py
    hgadapt build examples/two_tone.py --runtime native      # or --runtime python
"""

import math

from hgadapt import Box, Hypercube, IOPlant
from hgadapt.examples import Example
from hgadapt.physical import PhysicalPlant
from hgadapt.reference import ExpressionReference


def f0(x, z):
    return 0.0


def f(x, z):
    return [-math.sin(x[0]), -x[1]]


def rhs(xi, u, prm):
    return [xi[1], -prm["g_over_L"] * math.sin(xi[0]) - prm["damping"] * xi[1] + u]


def make(g_over_L=9.81, damping=0.3):
    plant = IOPlant(n=2, m=0, f0=f0, f=f, g0=1.0, g=[0.0, 0.0],
                    omega=Hypercube([5.0, 0.0], [15.0, 1.0], 0.1), name="two_tone",
                    param_names=("g_over_L", "damping"), source={"file": __file__})
    physical = PhysicalPlant(name="pendulum", state_names=("angle", "rate"), rhs=rhs,
                             output=lambda xi: xi[0], io_state=lambda xi, z, prm: [xi[0], xi[1]],
                             initial_state=lambda y0: [float(y0), 0.0],
                             params={"g_over_L": g_over_L, "damping": damping},
                             state_units=("rad", "rad/s"), output_unit="rad")
    reference = ExpressionReference(2, "0.5*sin(t) + 0.3*sin(2.3*t)")
    defaults = dict(poles=[-2.0, -2.0], gamma=[20.0, 5.0], epsilon=0.01,
                    E0=Box.symmetric([0.5, 0.5]), reference=reference.bounds(),
                    theta_hat0=[10.0, 0.5])
    return Example(name="two_tone", title="Pendulum tracking a two-tone reference",
                   citation="worked example of the hgadapt docs (user reference)", plant=plant,
                   physical=physical, theta=[g_over_L, damping], reference=reference,
                   design_defaults=defaults, cases={"tracking": {"y0": 0.0, "t_end": 30.0}})
