"""An open-loop unstable second-order plant tracking a reference model driven by a fast square wave.

y'' = theta_1 y + theta_2 y' + u.  n = 2, m = 0: f0 = 0, f = [y, y'], g0 = 1, g = [0, 0];
Omega = [0, 2] x [-1, 1], delta = 0.1; theta = [1, -0.5] (a pole in the right half-plane).
The reference is the model s^2 + 3.2 s + 4 driven by a square wave of period 0.3003 s: it
switches every 0.15015 s, between communication points of the default step (1e-3 s), so the
reference FMU splits its steps there (what the Cross-Check reference results must reproduce).
"""

from hgadapt import Box, Hypercube, IOPlant
from hgadapt.examples import Example
from hgadapt.physical import PhysicalPlant
from hgadapt.reference import ReferenceModel, SquareWave


def f0(x, z):
    return 0.0


def f(x, z):
    return [x[0], x[1]]


def rhs(xi, u, prm):
    return [xi[1], prm["a"] * xi[0] + prm["b"] * xi[1] + u]


def make(a=1.0, b=-0.5, period=0.3003):
    plant = IOPlant(n=2, m=0, f0=f0, f=f, g0=1.0, g=[0.0, 0.0], omega=Hypercube([0.0, -1.0], [2.0, 1.0], 0.1),
                    name="square_wave", param_names=("a", "b"), source={"file": __file__})
    physical = PhysicalPlant(name="square_wave", state_names=("y", "y_dot"), rhs=rhs, output=lambda xi: xi[0],
                             io_state=lambda xi, z, prm: [xi[0], xi[1]], initial_state=lambda y0: [float(y0), 0.0],
                             params={"a": a, "b": b})
    reference = ReferenceModel([3.2, 4.0], SquareWave(0.5, period))
    defaults = dict(poles=[-3.0, -3.0], gamma=[2.0, 2.0], epsilon=0.01, E0=Box.symmetric([0.5, 0.5]),
                    reference=Box.symmetric([0.6, 1.5, 4.0]), theta_hat0=[1.5, 0.0])
    return Example(name="square_wave", title="Unstable second-order plant, square-wave reference model",
                   citation="hgadapt test plant", plant=plant, physical=physical, theta=[a, b],
                   reference=reference, design_defaults=defaults, cases={"tracking": {"y0": 0.0, "t_end": 10.0}})
