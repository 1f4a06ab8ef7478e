"""hgadapt: Khalil's adaptive output-feedback controller with a high-gain observer.

H. K. Khalil, "Adaptive output feedback control of nonlinear systems represented
by input-output models", IEEE Trans. Automatic Control 41(2), 1996.

The mathematics (plant, design, observer, adaptation, controller, simulation)
uses numpy and scipy only; FMI support lives in :mod:`hgadapt.fmu` and
``fmu_src/``.  The names below are loaded on first use, so that the modules the
FMUs run (the plant, the parameter set, the control law, the observer's
discretization, the sampled controller) import without numpy or scipy.
"""

import sys

from ._exports import ExportingPackage, lazy_exports

__version__ = "0.1.0"

_EXPORTS = {
    "Design": "design", "design": "design", "gain_from_poles": "design",
    "DesignError": "errors", "HgadaptError": "errors", "PlantError": "errors",
    "SimulationError": "errors",
    "get_example": "examples",
    "Ball": "parameter_set", "Hypercube": "parameter_set",
    "IOPlant": "plant",
    "Result": "result",
    "SampledController": "sampled",
    "Box": "sets", "Ellipsoid": "sets", "LevelSet": "sets",
    "simulate": "simulate",
}

__all__ = sorted(_EXPORTS) + ["__version__"]


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, __all__)

# Importing the submodule hgadapt.design (get_example(...).design() does) binds it as the package's
# attribute design, over the function of the same name: the export wins (see hgadapt._exports), so
# ``from hgadapt import design`` is the function whatever ran before; the submodules stay importable
# as ``from hgadapt.design import Design``.
sys.modules[__name__].__class__ = ExportingPackage
