"""Targets: a catalogue name or a design file, resolved to its Example, its FMU names and what its FMUs carry.

One module for what the builders (:mod:`hgadapt.build`), the co-simulation
(:mod:`hgadapt.cosim`) and the command line all need to know about a target, below
all of them (it imports none of them):

- :func:`is_design_file`, :func:`load_example` and the cached :func:`example_of`;
- :func:`resolve`: the Example, the FMU name (``example3``, or ``user_<name>`` for a
  design file), where the FMUs find the plant, the design file;
- :func:`fmu_file_name`: ``<kind>_<name>.fmu`` (pythonfmu) or ``<kind>_<name>_native.fmu``;
- :func:`code_id`, :func:`current_code_id`, :func:`carried_code_id`,
  :func:`native_generation_tool`: which hgadapt code an FMU file was built from, so that a
  stale FMU (built from other code) is rebuilt.

A design file is Python code and runs when it is loaded (and the FMUs of a user design
carry and run it).
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import os
import re
import shutil
import tempfile
from pathlib import Path

from .errors import HgadaptError

__all__ = ["is_design_file", "load_example", "example_of", "resolve", "fmu_file_name", "KINDS", "RUNTIMES",
           "code_id", "current_code_id", "carried_code_id", "native_generation_tool"]

KINDS = ("controller", "plant", "reference")
RUNTIMES = ("python", "native")


def is_design_file(spec):
    """True when ``spec`` names a user's design file rather than a catalogue example."""
    return str(spec).endswith(".py") or os.path.sep in str(spec)


def load_example(spec):
    """A catalogue example by name, or the ``make()`` of a user's Python file (which runs).

    Raises
    ------
    HgadaptError
        An unknown name, a missing file, a file with a syntax error (file and line), a
        file that raises when run, no ``make()``, or a ``make()`` that does not return an
        :class:`hgadapt.examples.Example`.
    """
    from .examples import EXAMPLES, Example, get_example
    if is_design_file(spec):
        if not os.path.isfile(spec):
            raise HgadaptError(f"design file {spec!r} does not exist")
        name = "hgadapt_user_" + os.path.splitext(os.path.basename(spec))[0]
        mod_spec = importlib.util.spec_from_file_location(name, spec)
        if mod_spec is None:
            raise HgadaptError(f"design file {spec}: not a Python file (name it x.py)")
        module = importlib.util.module_from_spec(mod_spec)
        try:
            mod_spec.loader.exec_module(module)
        except SyntaxError as exc:
            raise HgadaptError(f"design file {spec}: syntax error at line {exc.lineno}: {exc.msg}") from exc
        except Exception as exc:
            raise HgadaptError(f"design file {spec} raised {type(exc).__name__} when run: {exc}") from exc
        if not callable(getattr(module, "make", None)):
            raise HgadaptError(f"{spec} must define make() returning a hgadapt.examples.Example")
        try:
            ex = module.make()
        except HgadaptError:
            raise
        except Exception as exc:
            raise HgadaptError(f"design file {spec}: make() raised {type(exc).__name__}: {exc}") from exc
        if not isinstance(ex, Example):
            raise HgadaptError(f"design file {spec}: make() returned {type(ex).__name__}, "
                               "not a hgadapt.examples.Example")
        return ex
    if spec not in EXAMPLES and not spec.lower().startswith("ex"):
        raise HgadaptError(f"unknown example {spec!r}: choose one of {', '.join(EXAMPLES)} or give a .py file")
    return get_example(spec)


@functools.lru_cache(maxsize=32)
def _cached_example(target, mtime):
    return load_example(target)


def example_of(target):
    """The Example of a target, loaded once per process (a design file again when it changed)."""
    mtime = os.path.getmtime(target) if is_design_file(target) and os.path.isfile(target) else None
    return _cached_example(target, mtime)


def resolve(target, load=None):
    """(Example, FMU name, source dict, user file path or None); ``load`` loads the example.

    The FMU name is the example's (``example3``) or ``user_<name>`` for a design file;
    ``source`` tells a Python FMU where to find the plant.
    """
    ex = (load or load_example)(target)
    if is_design_file(target):
        path = Path(target).resolve()
        digest = hashlib.sha256(path.read_bytes()).hexdigest()[:10]
        name = re.sub(r"[^0-9A-Za-z_]+", "_", ex.name).strip("_").lower() or "user"
        module = f"hgadapt_user_{name}_{digest}"
        return ex, f"user_{name}", {"kind": "file", "file": module + ".py", "module": module}, path
    return ex, ex.name, {"kind": "example", "name": ex.name}, None


def fmu_file_name(name, kind, runtime="python", fmi_version=2):
    """The file name of an FMU: ``<kind>_<name>.fmu`` (Python), ``<kind>_<name>_native.fmu`` (C),
    ``<kind>_<name>_native_fmi3.fmu`` (C, FMI 3.0)."""
    if runtime == "python":
        return f"{kind}_{name}.fmu"
    return f"{kind}_{name}_native{'_fmi3' if int(fmi_version) == 3 else ''}.fmu"


def code_id(pkg_dir):
    """A hash of the hgadapt package an FMU carries (every file, by relative path and content)."""
    h = hashlib.sha256()
    pkg_dir = Path(pkg_dir)
    for f in sorted(p for p in pkg_dir.rglob("*") if p.is_file()):
        h.update(f.relative_to(pkg_dir).as_posix().encode("utf-8") + b"\0")
        h.update(f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


@functools.lru_cache(maxsize=1)
def current_code_id():
    """:func:`code_id` of the hgadapt package this process runs (what a fresh build would carry)."""
    import hgadapt
    with tempfile.TemporaryDirectory(prefix="hgadapt_id_") as tmp:
        copy = Path(tmp) / "hgadapt"
        shutil.copytree(Path(hgadapt.__file__).parent, copy,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "_fmu_id.txt"))
        return code_id(copy)


def native_generation_tool():
    """The ``generationTool`` of a native FMU built by this code: the version and :func:`current_code_id`."""
    import hgadapt
    return f"hgadapt {hgadapt.__version__} (native C, code {current_code_id()})"


def carried_code_id(fmu_path):
    """The code id an FMU file carries, or None (built before ids, or not an FMU).

    A Python FMU carries it in ``resources/hgadapt/_fmu_id.txt``, a native one in the
    ``generationTool`` of its model description (:func:`native_generation_tool`).
    """
    import zipfile
    from xml.etree import ElementTree as ET
    try:
        with zipfile.ZipFile(fmu_path) as zf:
            if "resources/hgadapt/_fmu_id.txt" in zf.namelist():
                return zf.read("resources/hgadapt/_fmu_id.txt").decode("utf-8").strip()
            tool = ET.fromstring(zf.read("modelDescription.xml")).get("generationTool", "")
            mt = re.search(r"\(native C, code ([0-9a-f]+)\)", tool)
            return mt.group(1) if mt else None
    except (KeyError, OSError, ValueError, zipfile.BadZipFile, ET.ParseError):
        return None
