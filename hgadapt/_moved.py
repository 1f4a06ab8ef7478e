"""Old import paths that still work, with a DeprecationWarning naming the new one.

A module whose names moved keeps a table ``_MOVED = {old name: "new.module"}`` (or
``"new.module:new_name"`` when the name changed too) and serves it with::

    __getattr__ = moved(__name__, _MOVED)

The old name is looked up only when old code asks for it (``from old.module import
name`` or ``old.module.name``): the module's own code never imports the new place,
so the table is no import of the module (tests/test_structure.py reads the tables and
checks each alias resolves and warns).  Imports nothing but the standard library: the
FMUs carry and run the modules that use it.
"""

from __future__ import annotations

import importlib
import warnings

__all__ = ["moved"]


def moved(module, table):
    """A module ``__getattr__`` serving ``table`` (old name -> ``"new.module"`` or ``"new.module:new_name"``)."""

    def __getattr__(name):
        target = table.get(name)
        if target is None:
            raise AttributeError(f"module {module!r} has no attribute {name!r}")
        where, _, new = target.partition(":")
        new = new or name
        top = module.split(".")[0]             # an FMU's own copy of the package has a name of its own
        if where.split(".")[0] == "hgadapt" and top != "hgadapt":
            where = top + where[len("hgadapt"):]
        warnings.warn(f"{module}.{name} has moved to {where}.{new}: import it from there "
                      f"({module}.{name} will go in a later release)", DeprecationWarning, stacklevel=2)
        return getattr(importlib.import_module(where), new)

    return __getattr__
