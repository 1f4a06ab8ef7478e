"""hgadapt: Khalil's adaptive output-feedback controller with a high-gain observer.

H. K. Khalil, "Adaptive output feedback control of nonlinear systems represented
by input-output models", IEEE Trans. Automatic Control 41(2), 1996.

The mathematics (plant, design, observer, adaptation, controller, simulation)
uses numpy and scipy only; FMI support lives in :mod:`hgadapt.fmu` and
``fmu_src/``.  The names below are loaded on first use, so that the modules the
FMUs run (the plant, the parameter set, the control law, the observer's
discretization, the sampled controller) import without numpy or scipy.
"""

import importlib
import sys
import types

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


def __getattr__(name):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'hgadapt' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return __all__


class _Package(types.ModuleType):
    """Keeps ``hgadapt.design`` and ``hgadapt.simulate`` the exported functions.

    Importing the submodule ``hgadapt.design`` (``get_example(...).design()`` does)
    makes the import system bind the submodule as the package's attribute
    ``design``, over the function of the same name.  The export wins here, so
    ``from hgadapt import design`` is the function whatever ran before; the
    submodules stay importable as ``from hgadapt.design import Design``.
    """

    def __setattr__(self, name, value):
        if (isinstance(value, types.ModuleType) and _EXPORTS.get(name) == name
                and value.__name__ == f"{__name__}.{name}"):
            if not hasattr(value, name):       # the submodule is still loading: resolve on first use
                return
            value = getattr(value, name)
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
