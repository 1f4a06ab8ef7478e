"""The TOML configuration of ``hgadapt cosim``, ``sweep`` and ``limits``: read as data, every key checked.

A CONFIG names one closed loop (what :class:`~hgadapt.cosim.loop_spec.LoopSpec` takes):
:data:`COSIM_SCHEMA` lists the keys ``hgadapt cosim CONFIG.toml`` accepts and the type of
each, :data:`SWEEP_SCHEMA` those of a sweep's (which loop; the axes are the command's
options), :data:`PLANT_FMU_SCHEMA` and :data:`REFERENCE_FMU_SCHEMA` the tables of a
third-party plant or reference.  :func:`load_config` reads one, refusing unknown keys
and values of the wrong type with an HgadaptError that names the file, the table and the
key; a third-party FMU's path is relative to the config's folder and must name an FMU.
The command line (:mod:`hgadapt.cli`) only parses its options and hands them over.
"""

from __future__ import annotations

import os

from ..errors import HgadaptError
from ..targets import is_design_file

__all__ = ["load_config", "COSIM_SCHEMA", "SWEEP_SCHEMA", "PLANT_FMU_SCHEMA", "REFERENCE_FMU_SCHEMA", "COSIM_KEYS"]

# What a co-simulation CONFIG may hold, and the type of each value.
COSIM_SCHEMA = {"target": "string", "design_file": "string", "fmu_dir": "string", "epsilon": "number",
                "T": "number", "stop": "number", "method": "string", "delay": "integer", "noise": "number",
                "seed": "integer", "y0": "number", "mode": "string", "record": "string",
                "observer_start": "string", "controller": "parameters", "plant": "parameters",
                "reference": "parameters", "plant_fmu": "table", "reference_fmu": "table", "runtime": "string"}
PLANT_FMU_SCHEMA = {"path": "string", "y": "string", "u": "string", "y_d": "list of strings",
                    "y_depends_on_u": "boolean", "parameters": "parameters"}
REFERENCE_FMU_SCHEMA = {"path": "string", "yr": "list of strings", "parameters": "parameters"}
COSIM_KEYS = tuple(COSIM_SCHEMA)
# A sweep's CONFIG says which loop is swept; the axes are the command's options.
SWEEP_SCHEMA = {k: COSIM_SCHEMA[k] for k in ("target", "design_file", "fmu_dir", "runtime", "plant_fmu",
                                             "reference_fmu")}


_KINDS = {"string": "a string", "number": "a number", "integer": "an integer", "boolean": "true or false",
          "list of strings": "a list of strings", "table": "a table",
          "parameters": "a table of parameter values (numbers, booleans, strings)"}


def _typed(value, kind):
    if kind == "string":
        return isinstance(value, str)
    if kind == "number":
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if kind == "integer":
        return isinstance(value, int) and not isinstance(value, bool)
    if kind == "boolean":
        return isinstance(value, bool)
    if kind == "list of strings":
        return isinstance(value, list) and all(isinstance(v, str) for v in value)
    if kind == "table":
        return isinstance(value, dict)
    if kind == "parameters":       # FMU parameters: names to numbers, booleans or strings
        return isinstance(value, dict) and all(isinstance(v, (int, float, bool, str)) for v in value.values())
    raise AssertionError(kind)


def _check_table(data, schema, where):
    unknown = sorted(set(data) - set(schema))
    if unknown:
        raise HgadaptError(f"{where}: unknown keys {', '.join(unknown)}; "
                           f"known: {', '.join(schema)}")
    for key, kind in schema.items():
        if key in data and not _typed(data[key], kind):
            raise HgadaptError(f"{where}: {key} = {data[key]!r} must be {_KINDS[kind]}")


def _fmu_file(given, base, where):
    """The path of a third-party FMU named in a config (relative to the config's folder), checked to be an FMU."""
    import zipfile
    full = os.path.join(base, given) if not os.path.isabs(given) else given
    if not os.path.isfile(full):
        raise HgadaptError(f"{where} path {given!r} does not exist ({full})")
    try:
        with zipfile.ZipFile(full) as zf:
            zf.getinfo("modelDescription.xml")
    except (zipfile.BadZipFile, KeyError, OSError):
        raise HgadaptError(f"{where} path {given!r} is not an FMU (a zip archive with modelDescription.xml)") from None
    return full


def load_config(path, schema=None):
    """A co-simulation CONFIG (TOML; read as data, never executed) as LoopSpec keywords.

    Every table is checked: unknown keys and values of the wrong type are refused
    (HgadaptError naming the file, the table and the key).  A design file is Python
    code and runs, so it is named explicitly with ``design_file = "x.py"``; ``target``
    names a catalogue example only.  ``schema``: the keys allowed at the top level
    (default :data:`COSIM_SCHEMA`; a sweep's is :data:`SWEEP_SCHEMA`).
    """
    import tomllib
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except OSError as exc:
        raise HgadaptError(f"cannot read config {path}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise HgadaptError(f"config {path} is not valid TOML: {exc}") from None
    _check_table(data, schema or COSIM_SCHEMA, f"config {path}")
    base = os.path.dirname(os.path.abspath(path))
    from ..targets import RUNTIMES
    if "runtime" in data and data["runtime"] not in RUNTIMES:
        raise HgadaptError(f"config {path}: runtime = {data['runtime']!r}: choose one of {', '.join(RUNTIMES)}")
    if "target" in data and "design_file" in data:
        raise HgadaptError(f"config {path}: give target (a catalogue example) or design_file, not both")
    if "target" in data and is_design_file(data["target"]):
        raise HgadaptError(f"config {path}: target = {data['target']!r} names a file; a design file is Python "
                           f"code and runs, so name it with design_file = {data['target']!r}")
    if "design_file" in data:
        df = data.pop("design_file")
        data["target"] = df if os.path.isabs(df) else os.path.join(base, df)
    pf = data.get("plant_fmu")
    if pf is not None:
        _check_table(pf, PLANT_FMU_SCHEMA, f"config {path}: [plant_fmu]")
        missing = [k for k in ("path", "y", "u") if k not in pf]
        if missing:
            raise HgadaptError(f"config {path}: [plant_fmu] needs {', '.join(missing)} "
                               "(the FMU file and its names for y and u)")
        pf["path"] = _fmu_file(pf["path"], base, f"config {path}: [plant_fmu]")
    rf = data.get("reference_fmu")
    if rf is not None:
        _check_table(rf, REFERENCE_FMU_SCHEMA, f"config {path}: [reference_fmu]")
        missing = [k for k in ("path", "yr") if k not in rf]
        if missing:
            raise HgadaptError(f"config {path}: [reference_fmu] needs {', '.join(missing)} "
                               "(the FMU file and its names for y_r, y_r', ..., y_r^(n))")
        if "reference" in data:
            raise HgadaptError(f"config {path}: give the third-party reference's parameters in "
                               "[reference_fmu] parameters, not [reference]")
        rf["path"] = _fmu_file(rf["path"], base, f"config {path}: [reference_fmu]")
    return data
