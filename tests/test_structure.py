"""The package's layering, read from the source (every import, also those inside functions).

Floors, bottom up: the mathematics (hgadapt's top-level modules and the examples), the FMU
adapters and native builds (``hgadapt.fmu``, ``hgadapt.native``), co-simulation
(``hgadapt.cosim``), the command line (``hgadapt.cli``).  A module imports only from its own
floor or below; nothing imports the command line; the mathematics imports neither pythonfmu nor
fmpy; and no module reaches into fmpy's private attributes.
"""

import ast
import pathlib

PKG = pathlib.Path(__file__).resolve().parent.parent / "hgadapt"
FLOORS = {"core": 0, "fmu": 1, "native": 1, "cosim": 2, "cli": 3}
# The mathematics' helpers that are not mathematics: reproduction (figures) and target resolution
# sit on the core floor too, since both fmu and cosim use them.


def _module_name(path):
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _floor(module):
    parts = module.split(".")
    if len(parts) >= 2 and parts[1] in FLOORS:
        return FLOORS[parts[1]]
    return FLOORS["core"]


def _imports(path, source=None, module=None):
    """(imported module, line) for every import in the file, relative ones resolved."""
    mod = module or _module_name(path)
    package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    tree = ast.parse(path.read_text() if source is None else source, str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module
            out.append((target, node.lineno))
            # "from . import x" and "from hgadapt import cli" may import a submodule
            out += [(f"{target}.{a.name}", node.lineno) for a in node.names]
    return out


FILES = sorted(p for p in PKG.rglob("*.py") if "__pycache__" not in p.parts)


def test_the_package_has_the_files_this_test_reads():
    names = {_module_name(p) for p in FILES}
    assert {"hgadapt.cli", "hgadapt.design", "hgadapt.cosim.closed_loop", "hgadapt.fmu.build"} <= names


def test_a_module_imports_only_from_its_floor_or_below():
    bad = [(_module_name(p), t, line) for p in FILES for t, line in _imports(p)
           if t.split(".")[0] == "hgadapt" and t != "hgadapt" and _floor(t) > _floor(_module_name(p))]
    assert not bad, f"imports from a higher floor (module, imported, line): {bad}"


def test_nothing_imports_the_command_line():
    bad = [(_module_name(p), line) for p in FILES if _module_name(p) != "hgadapt.cli"
           for t, line in _imports(p) if t == "hgadapt.cli" or t.startswith("hgadapt.cli.")]
    assert not bad, f"modules that import the CLI (module, line): {bad}"


def test_the_mathematics_imports_neither_pythonfmu_nor_fmpy():
    bad = [(_module_name(p), t, line) for p in FILES if _floor(_module_name(p)) == 0
           for t, line in _imports(p) if t.split(".")[0] in ("pythonfmu", "fmpy")]
    assert not bad, f"core modules importing an FMI package (module, imported, line): {bad}"


def test_no_module_uses_fmpys_private_attributes():
    private = {"_functions", "_fmi2Function", "_fmi2Functions", "_preamble", "_log_fmi_args"}
    bad = []
    for p in FILES:
        tree = ast.parse(p.read_text())
        bad += [(_module_name(p), node.lineno) for node in ast.walk(tree)
                if isinstance(node, ast.Attribute) and node.attr in private]
        bad += [(_module_name(p), node.lineno) for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)
                and node.module and node.module.startswith("fmpy") and any(a.name.startswith("_") for a in node.names)]
    assert not bad, f"uses of fmpy internals (module, line): {bad}"


def _upward(module, source):
    path = PKG / (module.split(".", 1)[1].replace(".", "/") + ".py")
    return [t for t, _ in _imports(path, source, module)
            if t.split(".")[0] == "hgadapt" and t != "hgadapt" and _floor(t) > _floor(module)]


def test_the_layering_check_sees_an_upward_import_also_inside_a_function():
    source = ("from ..design import design\n"
              "def f():\n"
              "    from ..cosim.sweep import sweep\n"
              "    from .. import cli\n")
    assert _upward("hgadapt.fmu.made_up", source) == ["hgadapt.cosim.sweep", "hgadapt.cosim.sweep.sweep", "hgadapt.cli"]
    assert _upward("hgadapt.cosim.made_up", "from ..fmu.build import build_target\n") == []
    assert _upward("hgadapt.fmu.made_up", "from hgadapt import cli\n") == ["hgadapt.cli"]
