"""The pythonfmu FMUs: one kind of a prepared target built with pythonfmu's builder.

``hgadapt build --runtime python`` (:mod:`hgadapt.build`, which dispatches by runtime)
calls :func:`build_pythonfmu` for each kind of a :class:`hgadapt.staging.Prepared`
target; the C peer is :mod:`hgadapt.native.build`.  Each target gives three FMUs::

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
import shutil
from pathlib import Path

from .._moved import moved
from ..errors import HgadaptError
from ..staging import model_identifier
from ..targets import code_id

__all__ = ["build_pythonfmu", "adapter_script", "render_script", "SCRIPT_TEMPLATE"]

# Names that were here before the build front end (hgadapt.build) and the shared staging
# (hgadapt.staging) moved out; served with a DeprecationWarning (see hgadapt._moved).
_MOVED = {"build": "hgadapt.build", "build_target": "hgadapt.build", "resolve_runtime": "hgadapt.build",
          "NATIVE_KINDS": "hgadapt.build", "Prepared": "hgadapt.staging", "default_step": "hgadapt.staging",
          "validation_problems": "hgadapt.staging", "DEFAULT_INTERNAL_STEP": "hgadapt.staging",
          "fmu_file_name": "hgadapt.targets", "RUNTIMES": "hgadapt.targets", "KINDS": "hgadapt.targets",
          "current_code_id": "hgadapt.targets", "carried_code_id": "hgadapt.targets",
          "native_generation_tool": "hgadapt.targets"}
__getattr__ = moved(__name__, _MOVED)

_BASES = {"controller": "ControllerSlave", "plant": "PlantSlave", "reference": "ReferenceSlave"}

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


def render_script(kind, name, title):
    """The adapter script of one FMU (the text of ``fmu_src/<kind>_<name>.py``)."""
    module = f"{kind}_{name}"
    return SCRIPT_TEMPLATE.format(what=kind.capitalize(), title=title, kind=kind, module=module,
                                  base=_BASES[kind], cls=model_identifier(kind, name))


def _fmu_src_dir():
    import importlib.util
    spec = importlib.util.find_spec("fmu_src")
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(list(spec.submodule_search_locations)[0])


def adapter_script(prep, kind):
    """The adapter script: the committed ``fmu_src`` file of a catalogue example, else the template."""
    src_dir = _fmu_src_dir() if prep.source["kind"] == "example" else None
    committed = src_dir / f"{prep.module(kind)}.py" if src_dir else None
    if committed is not None and committed.is_file():
        return committed.read_text()
    return render_script(kind, prep.name, prep.example.title)


def build_pythonfmu(prep, kind, work, dest):
    """Build the pythonfmu FMU of one kind of a prepared target in the folder ``work``; returns its path there.

    Parameters
    ----------
    prep : hgadapt.staging.Prepared
    kind : {"controller", "plant", "reference"}
    work : path
        A work folder (the FMU is built in ``work/fmu``).
    dest : path
        Where the FMU will go (named in the error message).

    The FMU carries a copy of the ``hgadapt`` package with its code id
    (``hgadapt/_fmu_id.txt``, :func:`hgadapt.targets.code_id`).  It has no status shim
    yet and is not in its place: :func:`hgadapt.build.build_target` does both.

    Raises
    ------
    HgadaptError
        pythonfmu missing, or its builder failed (naming ``dest``).
    """
    try:
        from pythonfmu.builder import FmuBuilder
    except ImportError:
        raise HgadaptError("building FMUs needs pythonfmu: pip install 'hgadapt[fmu]'") from None
    import hgadapt
    pkg_dir = Path(hgadapt.__file__).parent
    module = prep.module(kind)
    tmp = Path(work)
    text = adapter_script(prep, kind)
    pkg_copy = tmp / "hgadapt"                 # beside the script, as in the FMU
    shutil.copytree(pkg_dir, pkg_copy, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "_fmu_id.txt"))
    ident = code_id(pkg_copy)
    (pkg_copy / "_fmu_id.txt").write_text(ident + "\n")
    # The script's module name carries a hash of the code too: pythonfmu imports it by
    # name, and a module of that name left by another FMU must not stand in for it.
    script = tmp / f"{module}_{hashlib.sha256((ident + text).encode()).hexdigest()[:16]}.py"
    script.write_text(text)
    project = [pkg_copy] + prep.stage(kind, tmp / "data")
    try:
        return Path(FmuBuilder.build_FMU(script, dest=tmp / "fmu" / Path(dest).name, project_files=project))
    except Exception as exc:
        raise HgadaptError(f"building {dest} failed: {type(exc).__name__}: {exc}") from exc
