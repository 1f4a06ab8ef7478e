"""A package's names loaded on first use, and kept over its submodules of the same name.

``hgadapt`` and ``hgadapt.cosim`` export names from their modules without importing
them up front (so that ``import hgadapt`` needs neither numpy nor scipy, and
``import hgadapt.cosim`` not fmpy)::

    _EXPORTS = {"design": "design", "Design": "design", ...}     # name -> its module
    __getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, __all__)
    sys.modules[__name__].__class__ = ExportingPackage

When the name is that of its module too (``hgadapt.design``, the function, in the
module ``hgadapt/design.py``; ``hgadapt.cosim.sweep``), importing the submodule makes
the import system bind it as the package's attribute, over the export;
:class:`ExportingPackage` keeps the export (``from hgadapt.cosim import sweep`` is the
function whatever ran before; the module's names stay importable as ``from
hgadapt.cosim.sweep import SweepSpec``).
"""

from __future__ import annotations

import importlib
import sys
import types

__all__ = ["lazy_exports", "ExportingPackage"]


def lazy_exports(package, exports, names):
    """``(__getattr__, __dir__)`` of ``package`` serving ``exports`` (name -> module, relative to it)."""

    def __getattr__(name):
        module = exports.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f".{module}", package), name)
        setattr(sys.modules[package], name, value)
        return value

    def __dir__():
        return list(names)

    return __getattr__, __dir__


class ExportingPackage(types.ModuleType):
    """A package (module class) whose exports win over its submodules of the same name (its ``_EXPORTS``)."""

    def __setattr__(self, name, value):
        exports = self.__dict__.get("_EXPORTS", {})
        if (isinstance(value, types.ModuleType) and exports.get(name) == name
                and value.__name__ == f"{self.__name__}.{name}"):
            if not hasattr(value, name):       # the submodule is still loading: resolve on first use
                return
            value = getattr(value, name)
        super().__setattr__(name, value)
