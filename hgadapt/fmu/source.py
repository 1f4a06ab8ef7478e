"""Where an FMU finds its model at run time: the data file in its resources and the plant it names.

Every hgadapt FMU carries, in ``resources/``, the ``hgadapt`` package and one JSON
data file (written by :mod:`hgadapt.fmu.build`).  The data's ``source`` names the
plant: a catalogue example (``{"kind": "example", "name": "example3"}``) or a
user's design file copied into the resources under a module name of its own
(``{"kind": "file", "file": "...py", "module": "..."}``), whose ``make()``
returns a :class:`hgadapt.examples.Example`.
"""

from __future__ import annotations

import importlib.util
import json
import os
import sys

__all__ = ["read_data", "load_example"]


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
        module_name = source["module"]
        module = sys.modules.get(module_name)
        if module is None:
            path = os.path.join(resources, source["file"])
            spec = importlib.util.spec_from_file_location(module_name, path)
            module = importlib.util.module_from_spec(spec)
            sys.modules[module_name] = module
            try:
                spec.loader.exec_module(module)
            except BaseException:
                del sys.modules[module_name]
                raise
        return module.make()
    raise ValueError(f"unknown model source {source!r}")
