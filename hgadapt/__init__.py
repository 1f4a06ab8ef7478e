"""hgadapt: Khalil's adaptive output-feedback controller with a high-gain observer.

H. K. Khalil, "Adaptive output feedback control of nonlinear systems represented
by input-output models", IEEE Trans. Automatic Control 41(2), 1996.

The mathematics (plant, design, observer, adaptation, controller, simulation)
uses numpy and scipy only; FMI support lives in ``fmu_src/`` and optional extras.
"""

from .design import Design, design, gain_from_poles
from .errors import DesignError, HgadaptError, PlantError, SimulationError
from .examples import get_example
from .parameter_set import Ball, Hypercube
from .plant import IOPlant
from .result import Result
from .sampled import SampledController
from .sets import Box, Ellipsoid, LevelSet
from .simulate import simulate

__version__ = "0.1.0"

__all__ = ["Design", "design", "gain_from_poles", "DesignError", "HgadaptError", "PlantError",
           "SimulationError", "get_example", "Ball", "Hypercube", "IOPlant", "Result",
           "SampledController", "Box", "Ellipsoid", "LevelSet", "simulate", "__version__"]
