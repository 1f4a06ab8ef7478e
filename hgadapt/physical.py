"""Physical state-space models of plants, the "truth" the controller is tested against.

A :class:`PhysicalPlant` knows its own state xi, its right-hand side under the
input u and the true parameters, its output y, and the map from (xi, z) to the
input-output coordinates x = [y, y', ..., y^(n-1)] (used by state-feedback mode
and to record the true tracking error).  Per-step code: plain floats.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

__all__ = ["PhysicalPlant", "rk4_step", "derivative_unit"]


def derivative_unit(unit, k):
    """The unit of the k-th time derivative of a signal in ``unit`` ("1" for dimensionless).

    As the FMUs' model descriptions write it: ``rad``, ``rad/s``, ``rad/s2``; ``1/s`` for
    the derivative of a dimensionless signal.
    """
    if k == 0:
        return unit
    power = "" if k == 1 else str(k)
    return f"{unit}/s{power}" if unit != "1" else f"1/s{power}"


@dataclass(frozen=True)
class PhysicalPlant:
    """A plant in its own coordinates.

    Parameters
    ----------
    name : str
    state_names : sequence of str
        Names of xi_1..xi_N (with units in ``state_units``).
    rhs : callable
        ``rhs(xi, u, params) -> list`` of xi'.
    output : callable
        ``output(xi) -> float``: y.
    io_state : callable
        ``io_state(xi, z, params) -> list`` of n floats [y .. y^(n-1)], z the
        integrator states [u .. u^(m-1)].
    initial_state : callable
        ``initial_state(y0) -> list``: a physical state with output y0 at rest.
    params : dict
        Default physical parameter values (overridable per run).
    state_units : sequence of str
    """

    name: str
    state_names: tuple
    rhs: Callable
    output: Callable
    io_state: Callable
    initial_state: Callable
    params: dict = field(default_factory=dict)
    state_units: tuple = ()
    input_unit: str = "1"
    output_unit: str = "1"

    @property
    def n_states(self):
        return len(self.state_names)


def rk4_step(rhs, xi, u, params, h):
    """One classical Runge-Kutta step of xi' = rhs(xi, u, params) with u held; plain floats."""
    k1 = rhs(xi, u, params)
    x2 = [a + 0.5 * h * b for a, b in zip(xi, k1)]
    k2 = rhs(x2, u, params)
    x3 = [a + 0.5 * h * b for a, b in zip(xi, k2)]
    k3 = rhs(x3, u, params)
    x4 = [a + h * b for a, b in zip(xi, k3)]
    k4 = rhs(x4, u, params)
    return [a + h / 6.0 * (b + 2.0 * c + 2.0 * d + e) for a, b, c, d, e in zip(xi, k1, k2, k3, k4)]
