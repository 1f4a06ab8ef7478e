"""The TOML configuration of ``hgadapt cosim``, ``sweep`` and ``limits``: read as data, every key checked.

A CONFIG names one closed loop (what :class:`~hgadapt.cosim.loop_spec.LoopSpec` takes):
:data:`COSIM_SCHEMA` lists the keys ``hgadapt cosim CONFIG.toml`` accepts and the type of
each, :data:`SWEEP_SCHEMA` those of a sweep's (which loop; the axes are the command's
options), :data:`PLANT_FMU_SCHEMA` and :data:`REFERENCE_FMU_SCHEMA` the tables of a
third-party plant or reference.  :func:`load_config` reads one, refusing unknown keys
and values of the wrong type with an HgadaptError that names the file, the table and the
key; a third-party FMU's path is relative to the config's folder and must name an FMU.
:func:`load_checks` reads the CHECKS file of ``hgadapt check`` (the loop as a sweep's config
names it, then ``[checks.NAME]`` tables: :data:`CHECK_SCHEMAS`), every requirement checked.
The command line (:mod:`hgadapt.cli`) only parses its options and hands them over.
"""

from __future__ import annotations

import os

from ..errors import HgadaptError
from ..targets import is_design_file

__all__ = ["load_config", "NO_TARGET", "COSIM_SCHEMA", "SWEEP_SCHEMA", "PLANT_FMU_SCHEMA", "REFERENCE_FMU_SCHEMA", "COSIM_KEYS",
           "load_checks", "CHECK_KINDS", "CHECK_SCHEMAS", "CHECKS_SCHEMA", "LIMITS_VERDICTS"]

# What a co-simulation CONFIG may hold, and the type of each value.
COSIM_SCHEMA = {"target": "string", "design_file": "string", "fmu_dir": "string", "epsilon": "number",
                "T": "number", "stop": "number", "method": "string", "delay": "integer", "noise": "number",
                "seed": "integer", "y0": "number", "mode": "string", "record": "string",
                "observer_start": "string", "controller": "parameters", "plant": "parameters",
                "reference": "parameters", "plant_fmu": "table", "reference_fmu": "table", "runtime": "string",
                "ordering": "string", "fmi_version": "integer"}
PLANT_FMU_SCHEMA = {"path": "string", "y": "string", "u": "string", "y_d": "list of strings",
                    "y_depends_on_u": "boolean", "parameters": "parameters"}
REFERENCE_FMU_SCHEMA = {"path": "string", "yr": "list of strings", "parameters": "parameters"}
COSIM_KEYS = tuple(COSIM_SCHEMA)
# A sweep's CONFIG says which loop is swept; the axes are the command's options.
SWEEP_SCHEMA = {k: COSIM_SCHEMA[k] for k in ("target", "design_file", "fmu_dir", "runtime", "plant_fmu",
                                             "reference_fmu", "ordering")}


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


# A co-simulation key in a sweep's config: the sweep's option that says it, or why there is none.
_SWEEP_OPTION = {"epsilon": "--epsilon", "T": "--T", "stop": "--stop", "method": "--method", "noise": "--noise",
                 "delay": "--delay", "seed": "--seed", "y0": "--y0", "plant": "--param NAME=VALUES",
                 "observer_start": "--observer-start"}


def _sweep_keys(data, path):
    """Refuse a co-simulation key in a sweep's config, naming the sweep option that gives it."""
    found = [k for k in data if k in COSIM_SCHEMA and k not in SWEEP_SCHEMA]
    if not found:
        return
    said = [f"{k} ({_SWEEP_OPTION[k]})" for k in found if k in _SWEEP_OPTION]
    none = [k for k in found if k not in _SWEEP_OPTION]
    parts = []
    if said:
        parts.append("give " + ", ".join(said) + " as the sweep's options")
    if none:
        parts.append(f"a sweep does not set {', '.join(none)} (it runs output feedback with the design's controller "
                     "parameters, sweeping epsilon, T and the method; hgadapt cosim takes them)")
    raise HgadaptError(f"config {path}: a sweep's config names the loop only ({', '.join(SWEEP_SCHEMA)}): "
                       + "; ".join(parts))


NO_TARGET = ('no target: name the loop with target = "example3" (a catalogue example: example1, example2, '
             'example3) or design_file = "my_plant.py" (a design file, relative to the config)')
"""The end of the refusal of a config that names no loop (a config never runs example3 unasked)."""


def load_config(path, schema=None, need_target=True):
    """A co-simulation CONFIG (TOML; read as data, never executed) as LoopSpec keywords.

    Every table is checked: unknown keys and values of the wrong type are refused
    (HgadaptError naming the file, the table and the key).  A design file is Python
    code and runs, so it is named explicitly with ``design_file = "x.py"``; ``target``
    names a catalogue example only.  ``schema``: the keys allowed at the top level
    (default :data:`COSIM_SCHEMA`; a sweep's is :data:`SWEEP_SCHEMA`).  ``need_target``:
    refuse a config with neither ``target`` nor ``design_file`` (:data:`NO_TARGET`;
    a CHECKS file, whose checks may each name their own, passes False).
    """
    import tomllib
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except OSError as exc:
        raise HgadaptError(f"cannot read config {path}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise HgadaptError(f"config {path} is not valid TOML: {exc}") from None
    if schema is SWEEP_SCHEMA:
        _sweep_keys(data, path)
    _check_table(data, schema or COSIM_SCHEMA, f"config {path}")
    base = os.path.dirname(os.path.abspath(path))
    from ..targets import RUNTIMES
    if "runtime" in data and data["runtime"] not in RUNTIMES:
        raise HgadaptError(f"config {path}: runtime = {data['runtime']!r}: choose one of {', '.join(RUNTIMES)}")
    if "ordering" in data:
        from .master import ORDERINGS
        if data["ordering"] not in ORDERINGS:
            raise HgadaptError(f"config {path}: ordering = {data['ordering']!r}: choose one of {', '.join(ORDERINGS)}")
    if "fmi_version" in data and data["fmi_version"] not in (2, 3):
        raise HgadaptError(f"config {path}: fmi_version = {data['fmi_version']!r}: choose 2 or 3")
    if "target" in data and "design_file" in data:
        raise HgadaptError(f"config {path}: give target (a catalogue example) or design_file, not both")
    if need_target and "target" not in data and "design_file" not in data:
        raise HgadaptError(f"config {path}: {NO_TARGET}")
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


# ------------------------------------------------------------------ hgadapt check
# A CHECKS file names the loop at its top level (the keys of SWEEP_SCHEMA), then one table per check
# under [checks.NAME], each with a kind and its requirements.  A check may name its own target or
# design_file (the top-level [plant_fmu] and [reference_fmu] then do not apply to it).
CHECK_KINDS = ("cosim", "sweep", "limits", "regression")
CHECKS_SCHEMA = dict(SWEEP_SCHEMA, checks="table")
_OWN_TARGET = {"target": "string", "design_file": "string"}
CHECK_SCHEMAS = {
    "cosim": dict({"kind": "string"}, **_OWN_TARGET,
                  **{k: COSIM_SCHEMA[k] for k in ("epsilon", "T", "stop", "method", "delay", "noise", "seed", "y0",
                                                   "mode", "observer_start", "controller", "plant", "reference")},
                  transient="number", max="table", min="table"),
    "sweep": dict({"kind": "string"}, **_OWN_TARGET, epsilon="axis", T="axis", method="list of strings",
                  noise="axis", delay="list of integers", y0="axis", stop="number", transient="number",
                  metric="string", tolerance="number", max_saturated="number", seed="integer",
                  observer_start="string", workers="integer", require="table"),
    "limits": dict({"kind": "string"}, **_OWN_TARGET, T="axis", methods="list of strings", parts="list of strings",
                   noise="axis", ratio="number", scan_eps="axis", seed="integer", workers="integer",
                   agree="list of strings"),
    "regression": dict({"kind": "string"}, **_OWN_TARGET, fmu="string", files="string", rel_tol="number"),
}
SWEEP_REQUIRE_SCHEMA = {"all_pass": "boolean", "eps_window": "tables", "largest_T": "tables"}
EPS_WINDOW_SCHEMA = {"T": "number", "contains": "list of numbers"}
LARGEST_T_SCHEMA = {"epsilon": "number", "at_least": "number"}
LIMITS_PARTS = ("limit", "peaking", "noise")
#: The verdicts a limits check may require, and the part of ``hgadapt limits`` that gives each
#: (None: the scan, which always runs).  The methods' limits are named by the method.
LIMITS_VERDICTS = {"upper_edge": None, "noise_free_error": None, "peaking": "peaking", "eps_star": "noise",
                   "eps_star_values": "noise", "noise_gain": "noise"}

_CHECK_KINDS_TEXT = {"axis": "a list of numbers or an axis text (a,b,c or START:STOP:N)",
                     "list of numbers": "a list of numbers", "list of integers": "a list of integers",
                     "tables": "a table or a list of tables"}


def _check_typed(value, kind):
    if kind == "axis":
        return isinstance(value, str) or (isinstance(value, list) and all(_typed(v, "number") for v in value))
    if kind == "list of numbers":
        return isinstance(value, list) and all(_typed(v, "number") for v in value)
    if kind == "list of integers":
        return isinstance(value, list) and all(_typed(v, "integer") for v in value)
    if kind == "tables":
        return isinstance(value, dict) or (isinstance(value, list) and all(isinstance(v, dict) for v in value))
    return _typed(value, kind)


def _check_keys(data, schema, where, table=""):
    """Unknown keys and values of the wrong type in one table of a check (one line naming the key).

    ``table``: the table's dotted name inside the check (``require.largest_T``), put before each key.
    """
    dot = f"{table}." if table else ""
    unknown = sorted(set(data) - set(schema))
    if unknown:
        raise HgadaptError(f"{where}: unknown key {dot}{unknown[0]}; known: {', '.join(schema)}")
    for key, kind in schema.items():
        if key in data and not _check_typed(data[key], kind):
            raise HgadaptError(f"{where}: {dot}{key} = {data[key]!r} must be "
                               f"{_CHECK_KINDS_TEXT.get(kind) or _KINDS[kind]}")


def _bound(value, where):
    import math
    if not _typed(value, "number"):
        raise HgadaptError(f"{where} = {value!r}: a bound must be a number")
    if not math.isfinite(value):
        raise HgadaptError(f"{where} = {value!r}: a bound must be a finite number")
    return float(value)


def _axis(value, where, kind=float):
    from .sweep import parse_axis
    try:
        values = parse_axis(value, kind, where)
    except (HgadaptError, ValueError):
        raise HgadaptError(f"{where} = {value!r}: give a list of numbers or an axis text a,b,c or START:STOP:N "
                           "(START, STOP > 0)") from None
    if not values:
        raise HgadaptError(f"{where} = {value!r}: the axis is empty")
    return values


def _on_grid(value, grid, tol=1e-9):
    """The grid value equal to ``value`` (relative tolerance ``tol``), or None."""
    for g in grid:
        if abs(g - value) <= tol * max(abs(g), abs(value)):
            return g
    return None


def _cosim_check(c, where, third):
    from .metrics import METRIC_KEYS
    from .sweep import BENCHMARK_METRICS, EXTRA_METRICS
    known = [k for k in METRIC_KEYS if k != "diverged"] + list(EXTRA_METRICS)
    bounds = {}
    for side in ("max", "min"):
        for metric, value in (c.get(side) or {}).items():
            if metric not in known:
                raise HgadaptError(f"{where}: {side}.{metric}: unknown metric; known: {', '.join(known)}")
            if third and metric in BENCHMARK_METRICS:
                raise HgadaptError(f"{where}: {side}.{metric}: it compares with the state-feedback benchmark, which "
                                   "a third-party plant or reference does not have; bound rms_e or max_e instead")
            bounds.setdefault(side, {})[metric] = _bound(value, f"{where}: {side}.{metric}")
    if not bounds:
        raise HgadaptError(f"{where}: no bound: give [max] or [min] with a metric, e.g. max = {{ rms_e = 0.01 }}")
    c["max"], c["min"] = bounds.get("max", {}), bounds.get("min", {})
    for key in ("T", "stop", "epsilon"):
        if key in c:
            c[key] = _bound(c[key], f"{where}: {key}")
            if c[key] <= 0:
                raise HgadaptError(f"{where}: {key} = {c[key]!r} must be > 0")
    if "transient" in c:
        c["transient"] = _bound(c["transient"], f"{where}: transient")


def _requirement_tables(req, key, schema, where, form):
    """(table, "where: require.KEY[i]") for each table of a sweep requirement, its keys checked, none missing."""
    tables = req.get(key, [])
    for i, t in enumerate(tables):
        name = f"require.{key}" + (f"[{i}]" if len(tables) > 1 else "")
        _check_keys(t, schema, where, name)
        for k in schema:
            if k not in t:
                raise HgadaptError(f"{where}: {name}: {k} is missing ({key} = {form})")
        yield t, f"{where}: {name}"


def _sweep_check(c, where):
    for key, kind in (("epsilon", float), ("T", float), ("noise", float), ("y0", float)):
        if key in c:
            c[key] = _axis(c[key], f"{where}: {key}", kind)
    for key in ("epsilon", "T"):
        if key not in c:
            raise HgadaptError(f"{where}: {key} is missing: a sweep check names its epsilon and T grids")
    req = c.get("require")
    if not req:
        raise HgadaptError(f"{where}: require is missing: give [checks.NAME.require] with all_pass, eps_window "
                           "or largest_T")
    _check_keys(req, SWEEP_REQUIRE_SCHEMA, where, "require")
    for key in ("eps_window", "largest_T"):
        if isinstance(req.get(key), dict):
            req[key] = [req[key]]
    for w, at in _requirement_tables(req, "eps_window", EPS_WINDOW_SCHEMA, where, "{ T = ..., contains = [lo, hi] }"):
        T = _on_grid(_bound(w["T"], f"{at}.T"), c["T"])
        if T is None:
            raise HgadaptError(f"{at}.T = {w['T']!r} is not on the sweep's T grid ({', '.join(f'{v:g}' for v in c['T'])})")
        w["T"] = T
        lo_hi = w["contains"]
        if len(lo_hi) != 2 or not lo_hi[0] <= lo_hi[1]:
            raise HgadaptError(f"{at}.contains = {lo_hi!r}: give [lo, hi] with lo <= hi")
        w["contains"] = [_bound(v, f"{at}.contains") for v in lo_hi]
        if lo_hi[0] < min(c["epsilon"]) * (1 - 1e-9) or lo_hi[1] > max(c["epsilon"]) * (1 + 1e-9):
            raise HgadaptError(f"{at}.contains = {lo_hi!r} reaches beyond the sweep's epsilon grid "
                               f"({min(c['epsilon']):g} .. {max(c['epsilon']):g}): the sweep cannot show it")
    for r, at in _requirement_tables(req, "largest_T", LARGEST_T_SCHEMA, where, "{ epsilon = ..., at_least = ... }"):
        eps = _on_grid(_bound(r["epsilon"], f"{at}.epsilon"), c["epsilon"])
        if eps is None:
            raise HgadaptError(f"{at}.epsilon = {r['epsilon']!r} is not on the sweep's epsilon grid "
                               f"({', '.join(f'{v:g}' for v in c['epsilon'])})")
        r["epsilon"], r["at_least"] = eps, _bound(r["at_least"], f"{at}.at_least")
    if "all_pass" in req and not req["all_pass"]:
        req.pop("all_pass")
    if not any(req.get(k) for k in SWEEP_REQUIRE_SCHEMA):
        raise HgadaptError(f"{where}: require holds no requirement: give all_pass = true, eps_window or largest_T")


def _limits_check(c, where, third):
    from ..observer import METHODS
    if third:
        raise HgadaptError(f"{where}: a limits check needs hgadapt's own plant and reference (the file's "
                           "[plant_fmu] or [reference_fmu] applies to it); give the check its own target")
    for key in ("T", "noise", "scan_eps"):
        if key in c:
            c[key] = _axis(c[key], f"{where}: {key}")
    methods = c.get("methods", list(METHODS))
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise HgadaptError(f"{where}: methods: unknown observer method {bad[0]!r}; known: {', '.join(METHODS)}")
    parts = c.get("parts", list(LIMITS_PARTS))
    bad = [p for p in parts if p not in LIMITS_PARTS]
    if bad:
        raise HgadaptError(f"{where}: parts: unknown part {bad[0]!r}; known: {', '.join(LIMITS_PARTS)}")
    c["methods"], c["parts"] = methods, parts
    agree = c.get("agree")
    if not agree:
        raise HgadaptError(f"{where}: agree is missing: the verdicts that must agree (all, or some of "
                           f"{', '.join(list(LIMITS_VERDICTS) + list(METHODS))})")
    for name in agree:
        if name == "all":
            continue
        if name in METHODS:
            if "limit" not in parts or name not in methods:
                raise HgadaptError(f"{where}: agree names {name!r}, whose limit this check does not measure "
                                   f"(methods = {methods}, parts = {parts})")
            continue
        if name not in LIMITS_VERDICTS:
            raise HgadaptError(f"{where}: agree: unknown verdict {name!r}; known: all, "
                               f"{', '.join(list(LIMITS_VERDICTS) + list(METHODS))}")
        part = LIMITS_VERDICTS[name]
        if part is not None and part not in parts:
            raise HgadaptError(f"{where}: agree names {name!r}, which the part {part!r} measures; add it to parts")


def _regression_check(c, where, base):
    from ..targets import KINDS
    if "fmu" not in c:
        raise HgadaptError(f"{where}: fmu is missing: a kind of the loop ({', '.join(KINDS)}) or the path of an FMU")
    fmu = c["fmu"]
    if fmu not in KINDS:
        if not fmu.endswith(".fmu"):
            raise HgadaptError(f"{where}: fmu = {fmu!r}: give a kind of the loop ({', '.join(KINDS)}) or the "
                               "path of an .fmu file")
        c["fmu"] = fmu if os.path.isabs(fmu) else os.path.join(base, fmu)
    if "files" in c:
        c["files"] = c["files"] if os.path.isabs(c["files"]) else os.path.join(base, c["files"])
    if "rel_tol" in c:
        c["rel_tol"] = _bound(c["rel_tol"], f"{where}: rel_tol")
        if c["rel_tol"] < 0:
            raise HgadaptError(f"{where}: rel_tol = {c['rel_tol']!r} must be >= 0")


def load_checks(path):
    """A CHECKS file (TOML) as ``(loop, checks)``: the loop's keywords and the checks, in file order.

    The top level names the loop as a sweep's config does (:data:`SWEEP_SCHEMA`: ``target``
    or ``design_file``, ``fmu_dir``, ``runtime``, ``[plant_fmu]``, ``[reference_fmu]``); each
    ``[checks.NAME]`` has a ``kind`` (:data:`CHECK_KINDS`) and the keys of its schema
    (:data:`CHECK_SCHEMAS`).  Each check is returned as a dict with ``name``, ``kind``, its
    values checked (axes parsed into lists, requirements into numbers, paths made absolute
    from the file's folder) and ``loop`` (the loop it runs: the file's, or its own target).

    Raises
    ------
    HgadaptError
        One line naming the file, the check and the key: an unknown check kind, an unknown
        key or metric, a bound that is not a number, a sweep requirement naming a T (or an
        epsilon) that is not on the grid, a limits verdict the check does not measure.
    """
    data = load_config(path, CHECKS_SCHEMA, need_target=False)
    base = os.path.dirname(os.path.abspath(path))
    table = data.pop("checks", None)
    if not table:
        raise HgadaptError(f"checks file {path}: no checks: add [checks.NAME] tables with kind = "
                           f"{' | '.join(CHECK_KINDS)}")
    checks = []
    import re
    for name, c in table.items():
        where = f"checks file {path}: check {name!r}"
        if not re.fullmatch(r"[A-Za-z0-9_.-]+", name) or name.startswith("."):
            raise HgadaptError(f"{where}: a check's name names its folder: use letters, digits, _, - and . only")
        if not isinstance(c, dict):
            raise HgadaptError(f"{where}: must be a table [checks.{name}] with a kind")
        kind = c.get("kind")
        if kind is None:
            raise HgadaptError(f"{where}: kind is missing: choose {', '.join(CHECK_KINDS)}")
        if kind not in CHECK_KINDS:
            raise HgadaptError(f"{where}: kind = {kind!r}: unknown check kind; choose {', '.join(CHECK_KINDS)}")
        c = dict(c)
        _check_keys(c, CHECK_SCHEMAS[kind], where)
        loop = {k: v for k, v in data.items()}
        if "target" in c or "design_file" in c:
            if "target" in c and "design_file" in c:
                raise HgadaptError(f"{where}: give target or design_file, not both")
            if "target" in c and is_design_file(c["target"]):
                raise HgadaptError(f"{where}: target = {c['target']!r} names a file; name it with design_file")
            if "design_file" in c:
                df = c.pop("design_file")
                loop["target"] = df if os.path.isabs(df) else os.path.join(base, df)
            else:
                loop["target"] = c.pop("target")
            loop.pop("plant_fmu", None)
            loop.pop("reference_fmu", None)
        third = bool(loop.get("plant_fmu") or loop.get("reference_fmu"))
        if kind == "cosim":
            _cosim_check(c, where, third)
        elif kind == "sweep":
            _sweep_check(c, where)
        elif kind == "limits":
            _limits_check(c, where, third)
        else:
            _regression_check(c, where, base)
        from ..targets import KINDS
        if "target" not in loop and (kind != "regression" or c["fmu"] in KINDS):   # an FMU file needs no loop
            raise HgadaptError(f"{where}: no target: name the loop with target = \"example3\" or design_file = "
                               "\"my_plant.py\", in the check's table or at the top of the file")
        c.pop("kind")
        checks.append({"name": name, "kind": kind, "loop": loop, **c})
    return data, checks
