"""Where an FMU finds its model at run time: the data file in its resources and the plant it names.

Every hgadapt FMU carries, in ``resources/``, the ``hgadapt`` package and one JSON
data file (written by :mod:`hgadapt.staging`).  The data's ``source`` names the
plant: a catalogue example (``{"kind": "example", "name": "example3"}``) or a
user's design file copied into the resources under a module name of its own
(``{"kind": "file", "file": "...py", "module": "..."}``), whose ``make()``
returns a :class:`hgadapt.examples.Example`.
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import json
import os
import sys

__all__ = ["read_data", "load_example"]

# What a design file imports from hgadapt (numpy-free); loaded before it runs inside an FMU.
_USER_MODULES = ("plant", "parameter_set", "sets", "physical", "reference", "examples")


@contextlib.contextmanager
def _as_hgadapt(root):
    """While a design file runs inside an FMU, ``import hgadapt`` means the FMU's own copy ``root``.

    The file's ``from hgadapt import IOPlant`` then gets the very classes the FMU's
    code checks against; the process's own ``hgadapt`` modules are put back after.
    """
    if root == "hgadapt":
        yield
        return
    for sub in _USER_MODULES:
        importlib.import_module(f"{root}.{sub}")
    saved = {k: m for k, m in sys.modules.items() if k == "hgadapt" or k.startswith("hgadapt.")}
    for k in saved:
        del sys.modules[k]
    for k, m in list(sys.modules.items()):
        if k == root or k.startswith(root + "."):
            sys.modules["hgadapt" + k[len(root):]] = m
    try:
        yield
    finally:
        for k in [k for k in sys.modules if k == "hgadapt" or k.startswith("hgadapt.")]:
            del sys.modules[k]
        sys.modules.update(saved)


def read_data(resources, filename):
    """The FMU's JSON data file, as a dict."""
    with open(os.path.join(resources, filename), encoding="utf-8") as fh:
        return json.load(fh)


def load_example(resources, source):
    """The :class:`~hgadapt.examples.Example` that ``source`` names."""
    kind = source.get("kind")
    if kind == "example":
        from ..examples import get_example
        return get_example(source["name"])
    if kind == "file":
        root = __name__.split(".")[0]              # "hgadapt", or "_hgadapt_<id>" inside an FMU
        module_name = source["module"] + ("" if root == "hgadapt" else root)
        module = sys.modules.get(module_name)
        if module is None:
            path = os.path.join(resources, source["file"])
            spec = importlib.util.spec_from_file_location(module_name, path)
            module = importlib.util.module_from_spec(spec)
            sys.modules[module_name] = module
            try:
                with _as_hgadapt(root):
                    spec.loader.exec_module(module)
            except BaseException:
                del sys.modules[module_name]
                raise
        return module.make()
    raise ValueError(f"unknown model source {source!r}")
