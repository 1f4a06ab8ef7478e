"""Plant FMU of Example 2: y'' = -a y' + c u (Astrom & Wittenmark Ex. 4.8).

A thin adapter: the FMI plumbing is hgadapt.fmu.slave, the model hgadapt.fmu.plant;
``hgadapt build`` writes plant_example2.json (the model's data) into the FMU's resources.
"""

import importlib.util as _util
import os as _os
import sys as _sys

# The FMU runs the hgadapt it carries, under a name of its own (see hgadapt/fmu/boot.py).  pythonfmu
# runs this code again at each instantiation, where __file__ may name the folder of an earlier
# copy of this FMU that the host has removed; pythonfmu has just put this copy first on sys.path.
_here = _os.path.dirname(_os.path.abspath(__file__))
_here = _here if _os.path.isdir(_here) else _sys.path[0]
_spec = _util.spec_from_file_location("_hgadapt_fmu_boot", _os.path.join(_here, "hgadapt", "fmu", "boot.py"))
_boot = _util.module_from_spec(_spec)
_spec.loader.exec_module(_boot)
Fmi2Slave = _boot.slave_class(_here, "plant", "PlantSlave")

# pythonfmu 0.7.0's loader releases one reference to this module's namespace per instantiation
# too many; this one keeps it alive (see hgadapt.fmu.slave).
_namespace = globals()


class PlantExample2(Fmi2Slave):
    data_file = "plant_example2.json"
