"""What both runtimes' FMU builds start from: a target designed into the data of its FMUs.

``hgadapt build`` (:mod:`hgadapt.build`) hands one :class:`Prepared` target to the
pythonfmu builder (:mod:`hgadapt.fmu.build`) or the C builder
(:mod:`hgadapt.native.build`); both read from it:

- the data of each FMU (:attr:`Prepared.payload`: the design's numbers, the default
  step, the units, where the plant comes from), staged into a folder as the FMU's JSON
  data file (:meth:`Prepared.stage`);
- the names: the FMU's module (``<kind>_<name>``) and model identifier
  (:func:`model_identifier`);
- :func:`default_step`, a tenth of the forward-Euler limit;
- :func:`validation_problems`: fmpy's verdict on a finished FMU.

Both builders write a finished FMU beside its place in the output folder and rename
it there (:func:`hgadapt._files.atomic_path`); which code an FMU carries (its code
id) is :mod:`hgadapt.targets`'.  Below both builders: this module imports neither.
"""

from __future__ import annotations

import json
import math
import re
import shutil
from pathlib import Path

from .targets import resolve

__all__ = ["Prepared", "default_step", "model_identifier", "validation_problems", "DEFAULT_INTERNAL_STEP"]

DEFAULT_INTERNAL_STEP = 1e-3
"""The plant FMU's default internal RK4 step (s)."""

_WHAT = {"controller": "Controller", "plant": "Plant", "reference": "Reference"}


def _camel(name):
    return "".join(part[:1].upper() + part[1:] for part in re.split(r"[^0-9A-Za-z]+", name) if part)


def model_identifier(kind, name):
    """The model identifier (and adapter class name) of the Python FMU: ``ControllerExample3``, ``PlantUserMyPlant``."""
    return _WHAT[kind] + _camel(name)


def default_step(epsilon, forward_euler_limit):
    """A tenth of the forward-Euler limit T < r* epsilon, rounded down to 1, 2 or 5 times a power of ten."""
    target = 0.1 * min(1.0, forward_euler_limit) * epsilon
    exp = math.floor(math.log10(target))
    for mant in (5.0, 2.0, 1.0):
        if mant * 10.0 ** exp <= target * (1 + 1e-12):
            return float(f"{mant}e{exp}")
    return target


def validation_problems(path):
    """``fmpy.validate_fmu``'s list of problems of the FMU at ``path``, or None when fmpy is not installed."""
    try:
        from fmpy.validation import validate_fmu
    except ImportError:
        return None
    return validate_fmu(str(path))


class Prepared:
    """One target, designed: the data of its three FMUs.

    Attributes
    ----------
    example : Example
    name : str
        ``example3``, or ``user_<name>`` for a design file.
    source : dict
        Where the FMUs find the plant (see :mod:`hgadapt.fmu.source`).
    user_file : Path or None
    payload : dict
        kind -> the JSON data of that FMU.
    """

    def __init__(self, target, design_overrides=None):
        import hgadapt

        from .design_data import DesignData
        from .observer import forward_euler_limit
        from .reference import reference_data, require_reference_set

        ex, name, source, user_file = resolve(target)
        require_reference_set(ex)       # the FMU's saturation levels hold over that set only
        ref_data = reference_data(ex.reference, ex.plant.n)      # a user class: refused here if it cannot run
        self.example, self.source, self.user_file = ex, source, user_file
        self.name = name
        design = ex.design(**(design_overrides or {}))
        self.design = design
        lim = forward_euler_limit(design.alpha)
        stop = float(next(iter(ex.cases.values())).get("t_end", 10.0)) if ex.cases else 10.0
        # the DefaultExperiment step: one every FMU accepts, so never longer than the run
        step = min(default_step(design.epsilon, lim), stop)
        ph = ex.physical
        common = {"hgadapt_version": hgadapt.__version__, "title": ex.title, "source": source,
                  "default_step": step, "stop_time": stop, "y_unit": ph.output_unit,
                  "u_unit": ph.input_unit}
        self.payload = {
            "controller": dict(common, kind="controller", design=DesignData.from_design(design).to_dict(),
                               forward_euler_limit=lim, method="forward_euler"),
            "plant": dict(common, kind="plant", internal_step=DEFAULT_INTERNAL_STEP),
            "reference": dict(common, kind="reference", reference=ref_data),
        }

    def module(self, kind):
        return f"{kind}_{self.name}"

    def class_name(self, kind):
        return model_identifier(kind, self.name)

    def stage(self, kind, folder):
        """Write the data file (and a user's design file) of one FMU into ``folder``; return their paths."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        data_file = folder / f"{self.module(kind)}.json"
        data_file.write_text(json.dumps(self.payload[kind], indent=2) + "\n")
        staged = [data_file]
        if self.user_file is not None:
            copied = folder / self.source["file"]
            shutil.copy2(self.user_file, copied)
            staged.append(copied)
        return staged
