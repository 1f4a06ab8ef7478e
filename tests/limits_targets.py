"""The targets of the limits checks (tests/test_limits.py) and their ``hgadapt limits`` reports.

The reports are the suite's single most expensive input (eight targets, about 200 sampled runs
each, in-process): ``conftest.py`` starts them in two background processes as soon as the
session has collected a test that needs them, so they run beside the tests that come first
and are usually ready when the limits tests ask (:func:`conftest.limits_reports`).
"""

import os

PLANTS = os.path.join(os.path.dirname(__file__), "plants")
#: Every target of the checks: the paper's examples and plants of our own making (tests/plants/README.md).
TARGETS = ["example1", "example2", "example3", "first_order", "duffing", "unknown_gain", "third_order_zero",
           "fourth_order"]
#: Our plants whose high-gain edge lies inside the default grids.
EDGE_INSIDE = ["duffing", "unknown_gain", "third_order_zero", "fourth_order"]


def target(name):
    """The target ``hgadapt limits`` takes for ``name``: a catalogue name or a design file under tests/plants."""
    return name if name.startswith("example") else os.path.join(PLANTS, f"{name}.py")


def report(name):
    """``hgadapt limits`` (all four methods, default grids) of ``name``, in-process: ``(name, report)``."""
    from hgadapt.cosim import limits as CL
    return name, CL.limits(CL.LimitsSpec(target(name), backend="inprocess"))
