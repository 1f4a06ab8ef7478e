"""Example 1 of Khalil (1996), Section II: a single-link manipulator with a flexible joint.

    I q1'' + M g L sin q1 + k (q1 - q2) = 0,    J q2'' - k (q1 - q2) = u,    y = q1

    y'''' = th1 (y'^2 sin y - y'' cos y) - th2 y'' - th3 sin y + th4 u
    th1 = MgL/I,  th2 = k/I + k/J,  th3 = k MgL/(I J),  th4 = k/(I J)      (n = 4, m = 0)

The paper gives no numbers and no simulation.  The physical values here are
those tabulated for the Quanser rotary flexible-joint module operated in the
vertical plane, as found in public teaching material (link inertia
Jl = 0.0059 kg m^2 -> I, hub inertia Jh = 0.0021 kg m^2 -> J, spring stiffness
Ks = 1.61 N m/rad -> k, link mass 0.403 kg with its centre of mass 0.06 m from the
joint -> MgL = 0.403 * 9.81 * 0.06 N m).  We could not check them against the
manufacturer's manual here; treat them as representative of a laboratory rig,
not as a quotation.  Motor dynamics and friction are left out, as in the paper's model.

The four parameters span five orders of magnitude (th4 is about 1.3e5), so the
model is written in normalised parameters theta_i = th_i / th_i,nominal (the
paper itself notes that parameters may need redefinition to fit its form):
f_i and g_4 carry the nominal values, Omega = [0.8, 1.2]^4 (+-20 % on each) and
delta = 0.02.  Everything else (c1..c4, S, S_i) is produced by the automatic
design; the designer's choices are the poles of A - b K (all at -3), Q = I,
Gamma = diag(0.2, 2e-3, 2e-5, 2e-7), the binomial observer (s + 1)^4 and
eps = 0.001.  The reference is y_r = 0.2 sin t (rad).

What this example teaches (measured, see the README): the regressor entries
differ by orders of magnitude (th4 multiplies u with a nominal 1.3e5), so the
adaptation gains that keep theta_hat' reasonable are tiny, which makes
c2 = max (1/2) theta_tilde^T Gamma^-1 theta_tilde large (about 4.5e5 here), hence
c4 and E1 large, hence computed saturation levels that are far above anything the
loop needs.  The saturation then still bounds v, but it no longer stops the
observer's peaking from kicking theta_hat: this is the "conservative estimates"
problem of the paper's Conclusions, made visible.  A single sinusoid is not
persistently exciting for four parameters, so theta_hat need not converge.
"""

from __future__ import annotations

import math

from ..parameter_set import Hypercube
from ..physical import PhysicalPlant
from ..plant import IOPlant
from ..reference import Sinusoid
from ..sets import Box

PHYSICAL = {"I": 0.0059, "J": 0.0021, "k": 1.61, "MgL": 0.403 * 9.81 * 0.06}


def nominal_theta(I, J, k, MgL):
    """[th1, th2, th3, th4] of the input-output form from the physical values."""
    return [MgL / I, k / I + k / J, k * MgL / (I * J), k / (I * J)]


NOMINAL = nominal_theta(**PHYSICAL)


def f0(x, z):
    return 0.0


def f(x, z):
    y, y1, y2 = x[0], x[1], x[2]
    s, c = math.sin(y), math.cos(y)
    return [NOMINAL[0] * (y1 * y1 * s - y2 * c), -NOMINAL[1] * y2, -NOMINAL[2] * s, 0.0]


def rhs(xi, u, prm):
    q1, w1, q2, w2 = xi
    tau = prm["k"] * (q1 - q2)
    return [w1, -(prm["MgL"] * math.sin(q1) + tau) / prm["I"], w2, (u + tau) / prm["J"]]


def output(xi):
    return xi[0]


def io_state(xi, z, prm):
    q1, w1, q2, w2 = xi
    I, k, MgL = prm["I"], prm["k"], prm["MgL"]
    acc = -(MgL * math.sin(q1) + k * (q1 - q2)) / I
    jerk = -(MgL * math.cos(q1) * w1 + k * (w1 - w2)) / I
    return [q1, w1, acc, jerk]


def rest_state(y0, k, MgL):
    """At rest with y = y0 the spring holds the link against gravity: k (q2 - q1) = MgL sin q1."""
    return [float(y0), 0.0, y0 + MgL * math.sin(y0) / k, 0.0]


def make(I=PHYSICAL["I"], J=PHYSICAL["J"], k=PHYSICAL["k"], MgL=PHYSICAL["MgL"], amplitude=0.2,
         omega=1.0):
    from .entry import Example
    plant = IOPlant(n=4, m=0, f0=f0, f=f, g0=0.0, g=[0.0, 0.0, 0.0, NOMINAL[3]],
                    omega=Hypercube([0.8] * 4, [1.2] * 4, 0.02), name="example1",
                    param_names=("th1_rel", "th2_rel", "th3_rel", "th4_rel"),
                    source={"example": "example1"})
    params = {"I": float(I), "J": float(J), "k": float(k), "MgL": float(MgL)}
    physical = PhysicalPlant(name="example1", state_names=("q1", "q1_d1", "q2", "q2_d1"), rhs=rhs,
                             output=output, io_state=io_state,
                             initial_state=lambda y0: rest_state(y0, params["k"], params["MgL"]),
                             params=params, state_units=("rad", "rad/s", "rad", "rad/s"),
                             input_unit="N.m", output_unit="rad")
    theta = [a / b for a, b in zip(nominal_theta(**params), NOMINAL)]
    reference = Sinusoid(4, amplitude=amplitude, omega=omega)
    defaults = dict(poles=[-3.0] * 4, Q=None, gamma=[0.2, 2e-3, 2e-5, 2e-7], alpha=None, epsilon=0.001,
                    E0=Box.symmetric([0.1, 0.3, 0.3, 0.3]), reference=reference.bounds(),
                    theta_hat0=[1.0, 1.0, 1.0, 1.0])
    # The rig starts at rest at y = 0, so the initial tracking error is known and the observer is
    # started at it ("consistent"); "tracking_q0_zero" is the same run with q(0) = 0 (peaking).
    cases = {"tracking": {"y0": 0.0, "theta_hat0": [1.0] * 4, "t_end": 30.0, "q0": "consistent"},
             "tracking_q0_zero": {"y0": 0.0, "theta_hat0": [1.0] * 4, "t_end": 30.0, "q0": None}}
    return Example(name="example1", title="Example 1: single-link flexible-joint manipulator",
                   citation="H. K. Khalil, IEEE TAC 41(2), 1996, Section II (model); physical values: "
                            "Quanser rotary flexible joint (vertical plane), public teaching material",
                   plant=plant, physical=physical, theta=theta, reference=reference,
                   design_defaults=defaults, cases=cases)
