"""How an FMU's adapter script loads the ``hgadapt`` it carries (run by path, before any hgadapt import).

pythonfmu puts the FMU's ``resources/`` first on ``sys.path`` and imports the
adapter script; a plain ``import hgadapt`` there would take whatever
``hgadapt`` the process already has: the host's own, or the copy of an FMU that
ran before and whose folder the host has since removed (fmpy's
``simulate_fmu`` does), whose submodules then cannot be imported at all.  So
each FMU loads its package under a name of its own, ``_hgadapt_<id>``, where
``<id>`` (``resources/hgadapt/_fmu_id.txt``, written by ``hgadapt build``) is a
hash of the package's files: FMUs that carry the same code
share one copy, FMUs that carry different code never do, and the process's own
``hgadapt`` is never touched.  When the folder a shared copy came from has
gone, its package paths are pointed at this FMU's identical files.

This file imports nothing of hgadapt (it is executed standalone by the script).
"""

import hashlib
import importlib
import importlib.util
import os
import sys

PREFIX = "_hgadapt_"


def package_id(pkg_dir):
    """The id ``hgadapt build`` wrote, or (a package not built into an FMU) a hash of its path."""
    try:
        with open(os.path.join(pkg_dir, "_fmu_id.txt"), encoding="utf-8") as fh:
            ident = fh.read().strip()
        if ident.isalnum():
            return ident
    except OSError:
        pass
    return "p" + hashlib.sha256(os.path.abspath(pkg_dir).encode()).hexdigest()[:12]


def _repoint(name, pkg_dir):
    """Point the packages of a loaded copy (its folder gone) at ``pkg_dir``, which holds the same files."""
    for key, mod in list(sys.modules.items()):
        if (key == name or key.startswith(name + ".")) and hasattr(mod, "__path__"):
            folder = os.path.join(pkg_dir, *key.split(".")[1:])
            mod.__path__ = [folder]
            spec = getattr(mod, "__spec__", None)
            if spec is not None and spec.submodule_search_locations is not None:
                spec.submodule_search_locations[:] = [folder]


def load_package(resources):
    """The FMU's own hgadapt package (the module object of ``_hgadapt_<id>``)."""
    pkg_dir = os.path.join(os.path.abspath(resources), "hgadapt")
    name = PREFIX + package_id(pkg_dir)
    pkg = sys.modules.get(name)
    if pkg is not None:
        if not os.path.isdir(list(pkg.__path__)[0]):
            _repoint(name, pkg_dir)
        return pkg
    spec = importlib.util.spec_from_file_location(name, os.path.join(pkg_dir, "__init__.py"),
                                                  submodule_search_locations=[pkg_dir])
    pkg = importlib.util.module_from_spec(spec)
    sys.modules[name] = pkg
    try:
        spec.loader.exec_module(pkg)
    except BaseException:
        del sys.modules[name]
        raise
    return pkg


def slave_class(resources, kind, base):
    """The adapter base class ``base`` of ``hgadapt.fmu.<kind>``, from the FMU whose resources folder is given."""
    pkg = load_package(resources)
    return getattr(importlib.import_module(f"{pkg.__name__}.fmu.{kind}"), base)
