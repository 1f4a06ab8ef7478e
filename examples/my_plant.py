"""A worked user design: a pendulum with unknown gravity and damping coefficients.

    y'' = -theta_1 sin y - theta_2 y' + u        (y the angle in rad, u the torque over m L^2)

In the paper's form: n = 2, m = 0, f0 = 0, f = [-sin y, -y'], g0 = 1, g = [0, 0];
Omega = [5, 15] x [0, 1] (theta_1 = g/L for a length between 0.65 m and 2 m), delta = 0.1.

Use it like a catalogue example:

    hgadapt design examples/my_plant.py            # design report, levels computed
    python -c "import runpy; ex = runpy.run_path('examples/my_plant.py')['make'](); print(ex.design().S)"

``make()`` must return a :class:`hgadapt.examples.Example`.
"""

import math

from hgadapt import Box, Hypercube, IOPlant
from hgadapt.examples import Example
from hgadapt.physical import PhysicalPlant
from hgadapt.reference import Sinusoid


def f0(x, z):
    return 0.0


def f(x, z):
    return [-math.sin(x[0]), -x[1]]


def rhs(xi, u, prm):
    return [xi[1], -prm["g_over_L"] * math.sin(xi[0]) - prm["damping"] * xi[1] + u]


def make(g_over_L=9.81, damping=0.3):
    plant = IOPlant(n=2, m=0, f0=f0, f=f, g0=1.0, g=[0.0, 0.0],
                    omega=Hypercube([5.0, 0.0], [15.0, 1.0], 0.1), name="pendulum",
                    param_names=("g_over_L", "damping"), source={"file": __file__})
    physical = PhysicalPlant(name="pendulum", state_names=("angle", "rate"), rhs=rhs,
                             output=lambda xi: xi[0], io_state=lambda xi, z, prm: [xi[0], xi[1]],
                             initial_state=lambda y0: [float(y0), 0.0],
                             params={"g_over_L": g_over_L, "damping": damping},
                             state_units=("rad", "rad/s"), output_unit="rad")
    reference = Sinusoid(2, amplitude=0.5, omega=0.5)
    defaults = dict(poles=[-2.0, -2.0], gamma=[20.0, 5.0], epsilon=0.01,
                    E0=Box.symmetric([0.5, 0.5]), reference=reference.bounds(),
                    theta_hat0=[10.0, 0.5])
    return Example(name="pendulum", title="Pendulum with unknown g/L and damping",
                   citation="worked example of the hgadapt README", plant=plant, physical=physical,
                   theta=[g_over_L, damping], reference=reference, design_defaults=defaults,
                   cases={"tracking": {"y0": 0.0, "t_end": 30.0}})
