"""One catalogue entry: :class:`Example` (the plant, its physical model, the reference, the paper's choices).

In a module of its own so that the entries (``example1`` ..) and the catalogue
(:mod:`hgadapt.examples`, which loads them) both import it and not each other.
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["Example"]


@dataclass
class Example:
    """One catalogue entry.

    Attributes
    ----------
    name : str
    title : str
    citation : str
    plant : IOPlant
    physical : PhysicalPlant
    theta : list of float
        True parameters (input-output form).
    reference : Sinusoid or ReferenceModel
    design_defaults : dict
        Keyword arguments of :func:`hgadapt.design.design`.
    cases : dict
        Named runs (initial conditions, adaptation switches) of the paper's figures.
    """

    name: str
    title: str
    citation: str
    plant: object
    physical: object
    theta: list
    reference: object
    design_defaults: dict
    cases: dict = field(default_factory=dict)
    notes: str = ""

    def initial_error(self, y0, params=None):
        """The true tracking error e(0) = [y - y_r, .., y^(n-1) - y_r^(n-1)] of the physical plant started at
        rest at output ``y0`` (physical parameters ``params`` over the defaults), against the reference."""
        from ..simulate import initial_error
        return initial_error(self.plant.n, self.plant.m, self.physical, self.reference,
                             self.physical.initial_state(float(y0)), params=params)

    def design(self, **overrides):
        """:func:`hgadapt.design.design` with the example's defaults, ``overrides`` winning."""
        from ..design import design as _design  # numpy and scipy: design time only
        kw = dict(self.design_defaults)
        kw.update(overrides)
        return _design(self.plant, **kw)
