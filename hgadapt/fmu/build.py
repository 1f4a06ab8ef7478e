"""``hgadapt build``: designs into controller, plant and reference FMUs (pythonfmu).

For each target (a catalogue example, or a user's design file whose ``make()``
returns a :class:`hgadapt.examples.Example`) this writes three FMUs::

    controller_<name>.fmu   the adaptive controller of the example's default design
    plant_<name>.fmu        the physical plant model
    reference_<name>.fmu    y_r and its derivatives

Each FMU carries in ``resources/``: its adapter script (one module per FMU, with
a name of its own, so several FMUs run side by side in one process), the
``hgadapt`` package, pythonfmu's Python part, one JSON data file (the design's
numbers, the default step, the units, where the plant comes from) and, for a
user's design, a copy of the design file under a module name that includes a
hash of its content.

The adapter scripts of the catalogue examples are ``fmu_src/<kind>_<example>.py``;
a user's design gets the same script, written from :data:`SCRIPT_TEMPLATE`.

Build time (this module) uses numpy and scipy for the design; the FMUs do not.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import shutil
import tempfile
from pathlib import Path

from ..errors import HgadaptError
from ..targets import (KINDS, RUNTIMES, carried_code_id, code_id, current_code_id, fmu_file_name,
                       native_generation_tool, resolve)

__all__ = ["build", "build_target", "Prepared", "fmu_file_name", "resolve_runtime", "RUNTIMES", "NATIVE_KINDS",
           "render_script", "SCRIPT_TEMPLATE", "validation_problems", "KINDS", "default_step", "code_id",
           "current_code_id", "carried_code_id", "native_generation_tool"]

_BASES = {"controller": "ControllerSlave", "plant": "PlantSlave", "reference": "ReferenceSlave"}
_WHAT = {"controller": "Controller", "plant": "Plant", "reference": "Reference"}

SCRIPT_TEMPLATE = '''"""{what} FMU of {title}.

A thin adapter: the FMI plumbing is hgadapt.fmu.slave, the model hgadapt.fmu.{kind};
``hgadapt build`` writes {module}.json (the model's data) into the FMU's resources.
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
Fmi2Slave = _boot.slave_class(_here, "{kind}", "{base}")

# pythonfmu 0.7.0's loader releases one reference to this module's namespace per instantiation
# too many; this one keeps it alive (see hgadapt.fmu.slave).
_namespace = globals()


class {cls}(Fmi2Slave):
    data_file = "{module}.json"
'''

DEFAULT_INTERNAL_STEP = 1e-3


def _camel(name):
    return "".join(part[:1].upper() + part[1:] for part in re.split(r"[^0-9A-Za-z]+", name) if part)


def render_script(kind, name, title):
    """The adapter script of one FMU (the text of ``fmu_src/<kind>_<name>.py``)."""
    module = f"{kind}_{name}"
    return SCRIPT_TEMPLATE.format(what=_WHAT[kind], title=title, kind=kind, module=module,
                                  base=_BASES[kind], cls=_WHAT[kind] + _camel(name))


def default_step(epsilon, forward_euler_limit):
    """A tenth of the forward-Euler limit T < r* epsilon, rounded down to 1, 2 or 5 times a power of ten."""
    target = 0.1 * min(1.0, forward_euler_limit) * epsilon
    exp = math.floor(math.log10(target))
    for mant in (5.0, 2.0, 1.0):
        if mant * 10.0 ** exp <= target * (1 + 1e-12):
            return float(f"{mant}e{exp}")
    return target


def _fmu_src_dir():
    import importlib.util
    spec = importlib.util.find_spec("fmu_src")
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(list(spec.submodule_search_locations)[0])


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
        from ..design_data import DesignData
        from ..observer import forward_euler_limit

        from ..reference import reference_data, require_reference_set

        ex, name, source, user_file = resolve(target)
        require_reference_set(ex)       # the FMU's saturation levels hold over that set only
        ref_data = reference_data(ex.reference, ex.plant.n)      # a user class: refused here if it cannot run
        self.example, self.source, self.user_file = ex, source, user_file
        self.name = name
        design = ex.design(**(design_overrides or {}))
        self.design = design
        lim = forward_euler_limit(design.alpha)
        step = default_step(design.epsilon, lim)
        stop = float(next(iter(ex.cases.values())).get("t_end", 10.0)) if ex.cases else 10.0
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
        return _WHAT[kind] + _camel(self.name)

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

    def script(self, kind):
        """The adapter script: the committed ``fmu_src`` file of a catalogue example, else the template."""
        src_dir = _fmu_src_dir() if self.source["kind"] == "example" else None
        committed = src_dir / f"{self.module(kind)}.py" if src_dir else None
        if committed is not None and committed.is_file():
            return committed.read_text()
        return render_script(kind, self.name, self.example.title)


NATIVE_KINDS = ("controller", "plant", "reference")


def resolve_runtime(runtime):
    """``native`` or ``python`` for ``runtime`` (``None``/``"auto"``: native when a C compiler is available).

    Returns (runtime, note): ``note`` says why the Python runtime was chosen, or is None.
    """
    if runtime in (None, "auto"):
        import importlib.util

        from ..native.compiler import have_compiler
        missing = [m for m in ("sympy", "pythonfmu", "fmpy") if importlib.util.find_spec(m) is None]
        if missing:
            return "python", (f"the native FMUs are built with {', '.join(missing)}, which is not installed: "
                              "running the Python FMUs (pip install \"hgadapt[native]\")")
        if have_compiler():
            return "native", None
        return "python", ("no C compiler found: running the Python FMUs (pip install \"hgadapt[native]\" "
                          "for the native ones, 5-10 x faster)")
    if runtime not in RUNTIMES:
        raise HgadaptError(f"unknown runtime {runtime!r}: choose from {', '.join(RUNTIMES)}")
    return runtime, None


def validation_problems(path):
    """``fmpy.validate_fmu``'s list of problems of the FMU at ``path``, or None when fmpy is not installed."""
    try:
        from fmpy.validation import validate_fmu
    except ImportError:
        return None
    return validate_fmu(str(path))


def build_target(target, out="build", kinds=KINDS, design_overrides=None, validate=True, runtime="python",
                 platforms=("linux64",)):
    """Build the FMUs of one target.

    Parameters
    ----------
    target : str
        ``example1`` .. ``example3``, or the path of a design file defining ``make()``.
    out : path
        Output folder (created).
    kinds : sequence of {"controller", "plant", "reference"}
    design_overrides : dict, optional
        Keywords of :func:`hgadapt.design.design` (for instance ``epsilon``).
    validate : bool
        Run ``fmpy.validate_fmu`` on each FMU when fmpy is installed.
    runtime : {"python", "native"}
        ``python``: pythonfmu FMUs (need Python in the host); ``native``: C FMUs
        (:mod:`hgadapt.native`), ``<kind>_<name>_native.fmu``.
    platforms : sequence of str
        Native only: ``linux64``, ``win64``, ``darwin64`` (the last two need zig).

    Returns
    -------
    list of dict
        Per FMU: ``path``, ``kind``, ``model_identifier``, ``problems`` (a list, or
        None when fmpy is missing).

    Raises
    ------
    HgadaptError
        When pythonfmu is missing, or the target cannot be designed.
    """
    try:
        from pythonfmu.builder import FmuBuilder
    except ImportError:
        extra = "native" if runtime == "native" else "fmu"
        raise HgadaptError(f"building FMUs needs pythonfmu: pip install 'hgadapt[{extra}]'") from None
    import hgadapt

    bad = [k for k in kinds if k not in KINDS]
    if bad:
        raise HgadaptError(f"unknown FMU kind {bad[0]!r}: choose from {', '.join(KINDS)}")
    if runtime not in RUNTIMES:
        raise HgadaptError(f"unknown runtime {runtime!r}: choose from {', '.join(RUNTIMES)}")
    if runtime == "native":
        from ..native.build import check_platforms
        from ..native.compiler import find_compiler
        check_platforms(platforms)
        compiler = find_compiler(need_cross=any(p != "linux64" for p in platforms))
    elif tuple(platforms) != ("linux64",):
        raise HgadaptError("--platforms is for --runtime native (the Python FMUs carry pythonfmu's binaries)")
    prep = Prepared(target, design_overrides)
    if runtime == "native" and "reference" in kinds:
        from ..native.build import traced_reference
        traced_reference(prep)              # a user reference that cannot be traced: refused before any FMU
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    pkg_dir = Path(hgadapt.__file__).parent
    results = []
    for kind in kinds:
        if runtime == "native" and kind in NATIVE_KINDS:
            from ..native.build import build_native
            results.append(build_native(prep, kind, out, platforms=platforms, compiler=compiler, validate=validate))
            continue
        module = prep.module(kind)
        with tempfile.TemporaryDirectory(prefix="hgadapt_build_") as tmp:
            tmp = Path(tmp)
            text = prep.script(kind)
            pkg_copy = tmp / "hgadapt"                 # beside the script, as in the FMU
            shutil.copytree(pkg_dir, pkg_copy, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "_fmu_id.txt"))
            ident = code_id(pkg_copy)
            (pkg_copy / "_fmu_id.txt").write_text(ident + "\n")
            # The script's module name carries a hash of the code too: pythonfmu imports it by
            # name, and a module of that name left by another FMU must not stand in for it.
            script = tmp / f"{module}_{hashlib.sha256((ident + text).encode()).hexdigest()[:16]}.py"
            script.write_text(text)
            project = [pkg_copy] + prep.stage(kind, tmp / "data")
            dest = out / f"{module}.fmu"
            try:
                built = Path(FmuBuilder.build_FMU(script, dest=tmp / "fmu" / dest.name, project_files=project))
            except Exception as exc:
                raise HgadaptError(f"building {dest} failed: {type(exc).__name__}: {exc}") from exc
            # The status shim (hgadapt/native/pyshim.py): refused calls answer fmi2Error, a wrong GUID
            # is refused.  Shimmed before it reaches --out: a failed shim leaves no FMU there that
            # would pass for a finished one.
            from ..native.pyshim import shim_fmu
            shim = shim_fmu(built)
            path = out / built.name
            part = out / f".{built.name}.{os.getpid()}.part"
            try:
                shutil.copyfile(built, part)
                os.replace(part, path)
            finally:
                if part.exists():
                    part.unlink()
        results.append({"path": str(path), "kind": kind, "model_identifier": prep.class_name(kind),
                        "problems": validation_problems(path) if validate else None, "runtime": "python",
                        "shim": shim, "note": shim["note"]})
    return results


def build(targets=("example1", "example2", "example3"), out="build", **kwargs):
    """:func:`build_target` for each target; returns the concatenated list."""
    results = []
    for t in targets:
        results.extend(build_target(t, out, **kwargs))
    return results
