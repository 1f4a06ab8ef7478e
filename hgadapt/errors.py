"""Exceptions of hgadapt.

They subclass built-in exceptions so that callers can catch them the usual way:
a wrong dimension or value is a ``ValueError``.
"""

__all__ = ["HgadaptError", "PlantError", "DesignError", "SimulationError"]


class HgadaptError(Exception):
    """Base class of every error raised on purpose by hgadapt."""


class PlantError(HgadaptError, ValueError):
    """A plant description that does not fit the paper's class (wrong n, m, shapes, Assumption 1)."""


class DesignError(HgadaptError, ValueError):
    """A design choice that cannot work (a non-Hurwitz K, c4 <= c1 + c2, a negative gain, ...)."""


class SimulationError(HgadaptError, RuntimeError):
    """A simulation that could not finish.  ``partial`` holds what was computed before the failure."""

    def __init__(self, message, partial=None):
        super().__init__(message)
        self.partial = partial
