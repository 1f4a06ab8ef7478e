"""The paper's examples as a catalogue of plants with overridable defaults.

``get_example("example2")`` returns an :class:`Example`: the input-output plant,
its physical state-space model, the true parameters, the reference generator
and the design choices of the paper, each overridable::

    ex = get_example("example3", theta=1.2)
    d = ex.design(epsilon=0.005)            # a Design; any design() keyword overrides
"""

from __future__ import annotations

from ..errors import DesignError
from .entry import Example

__all__ = ["Example", "get_example", "EXAMPLES"]


def _registry():
    from . import example1, example2, example3
    return {"example1": example1.make, "example2": example2.make, "example3": example3.make}


EXAMPLES = ("example1", "example2", "example3")


def get_example(name, **overrides):
    """Build a catalogue example; keyword arguments override its physical or reference defaults.

    Raises
    ------
    DesignError
        For an unknown name (the message lists the known ones).
    """
    reg = _registry()
    key = str(name).lower().replace("-", "").replace("_", "")
    key = {"ex1": "example1", "ex2": "example2", "ex3": "example3"}.get(key, key)
    if key not in reg:
        raise DesignError(f"unknown example {name!r}: choose one of {', '.join(EXAMPLES)}")
    return reg[key](**overrides)
