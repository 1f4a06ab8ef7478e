"""The package's layering, read from the source (every import, also those inside functions).

Floors, bottom up (:data:`FLOORS`): the mathematics (hgadapt's top-level modules and the
examples); what both FMU builds start from (``hgadapt.staging``); the FMU adapters and their
two builders, peers (``hgadapt.fmu``: pythonfmu, ``hgadapt.native``: C); the build front end
that dispatches between them (``hgadapt.build``); co-simulation (``hgadapt.cosim``, and beside it
``hgadapt.testing``, the helpers of a user's co-simulation tests); the
command line (``hgadapt.cli``).  A module imports only from its own floor or below; no two
modules import each other, directly or through others (no import circle, at module level or
inside functions); nothing imports the command line; the mathematics imports neither pythonfmu
nor fmpy; and no module reaches into fmpy's private attributes.

Not imports, and not read here: a deprecated alias (a module's ``_MOVED`` table, served by
:func:`hgadapt._moved.moved`) names its new place as a string, looked up only when old code asks
for the old name; the tables are checked by their own test below (each alias resolves to its new
place with a DeprecationWarning naming it).  ``hgadapt/__init__.py`` and ``hgadapt/fmu/boot.py``
load modules by name too (lazily; the FMUs' own copy of the package).
"""

import ast
import functools
import importlib
import pathlib
import warnings

import pytest

PKG = pathlib.Path(__file__).resolve().parent.parent / "hgadapt"
FLOORS = {"core": 0, "staging": 1, "fmu": 2, "native": 2, "build": 3, "cosim": 4, "testing": 4, "cli": 5}
# The mathematics' helpers that are not mathematics: reproduction (figures) and target resolution
# sit on the core floor too, since both fmu and cosim use them.
# staging (a target designed into its FMUs' data, the default step, validation) has a floor of its own
# between the mathematics and the two builders: both build from it, and it imports fmpy (validation),
# which the mathematics may not.  build (the front end) sits above both builders, below cosim (which
# builds stale FMUs through it).  testing (helpers and a pytest plugin for a user's co-simulation tests)
# sits on the cosim floor: it runs loops through hgadapt.cosim and, like everything, never the CLI.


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


def _from_target(path, module, node):
    """The module a ``from ... import`` statement (``node``) of ``module`` (at ``path``) imports from."""
    if not node.level:
        return node.module
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    base = package.split(".")
    base = base[:len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


@functools.lru_cache(maxsize=None)
def _tree(path, source=None):
    """The parsed file (or ``source`` in its place); each parsed once per test session."""
    return ast.parse(path.read_text() if source is None else source, str(path))


@functools.lru_cache(maxsize=None)
def _imports_cached(path, source, module):
    mod = module or _module_name(path)
    out = []
    for node in ast.walk(_tree(path, source)):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            target = _from_target(path, mod, node)
            out.append((target, node.lineno))
            # "from . import x" and "from hgadapt import cli" may import a submodule
            out += [(f"{target}.{a.name}", node.lineno) for a in node.names]
    return tuple(out)


def _imports(path, source=None, module=None):
    """(imported module, line) for every import in the file, relative ones resolved."""
    return list(_imports_cached(path, source, module))


FILES = sorted(p for p in PKG.rglob("*.py") if "__pycache__" not in p.parts)
MODULES = {_module_name(p) for p in FILES}


def _as_module(target, modules):
    """The hgadapt module an import names: the longest dotted prefix of ``target`` that is a module
    (``hgadapt.cosim.sweep._ok`` -> ``hgadapt.cosim.sweep``); None outside hgadapt."""
    parts = target.split(".")
    for k in range(len(parts), 0, -1):
        name = ".".join(parts[:k])
        if name in modules:
            return name
    return None


def import_graph(sources=None):
    """module -> {imported hgadapt module: first line}, for every module of the package.

    ``sources`` (module -> source text) replaces or adds modules, to try the check on made-up code.
    """
    texts = {_module_name(p): (p, None) for p in FILES}
    for module, text in (sources or {}).items():
        path = PKG.parent / (module.replace(".", "/") + ".py")
        texts[module] = (path, text)
    modules = set(texts)
    graph = {}
    for module, (path, text) in texts.items():
        edges = {}
        for target, line in _imports(path, text, module):
            dep = _as_module(target, modules)
            if dep is not None and dep != module:
                edges.setdefault(dep, line)
        graph[module] = edges
    return graph


def import_cycles(graph):
    """The import circles of ``graph``: one list of modules per circle, in import order (Tarjan's
    strongly connected components; each one that holds more than one module is shown as a path
    through it that returns to its start)."""
    index, low, stack, on, found = {}, {}, [], set(), []
    counter = [0]

    def connect(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(_circle(graph, set(comp)))

    for v in sorted(graph):
        if v not in index:
            connect(v)
    return found


def _circle(graph, comp):
    """A path start -> ... -> start inside the component ``comp`` (breadth first, so a short one)."""
    start = min(comp)
    paths = {start: [start]}
    queue = [start]
    while queue:
        v = queue.pop(0)
        for w in sorted(graph[v]):
            if w == start:
                return paths[v] + [start]
            if w in comp and w not in paths:
                paths[w] = paths[v] + [w]
                queue.append(w)
    raise AssertionError(comp)


def _described(graph, circle):
    return " -> ".join(f"{a} (line {graph[a][b]})" for a, b in zip(circle, circle[1:])) + f" -> {circle[-1]}"


def test_the_package_has_the_files_this_test_reads():
    assert {"hgadapt.cli", "hgadapt.design", "hgadapt.cosim.closed_loop", "hgadapt.fmu.build", "hgadapt.build",
            "hgadapt.staging", "hgadapt.native.build", "hgadapt.cosim.verdicts"} <= MODULES


def test_no_import_circle():
    graph = import_graph()
    circles = import_cycles(graph)
    assert not circles, "import circles: " + "; ".join(_described(graph, c) for c in circles)


def test_the_circle_check_finds_a_made_up_circle():
    # the figures importing the sweep again (the circle there was before cosim/verdicts.py)
    figures = (PKG / "cosim" / "sweep_figures.py").read_text() + "\nfrom .sweep import sweep\n"
    circles = import_cycles(import_graph({"hgadapt.cosim.sweep_figures": figures}))
    assert circles == [["hgadapt.cosim.sweep", "hgadapt.cosim.sweep_figures", "hgadapt.cosim.sweep"]]
    # three modules, one import inside a function, one through "from .. import x"
    made_up = {"hgadapt.cosim.made_a": "from .made_b import f\n",
               "hgadapt.cosim.made_b": "def f():\n    from .. import made_c\n",
               "hgadapt.made_c": "import hgadapt.cosim.made_a.thing\n"}
    graph = import_graph(made_up)
    assert import_cycles(graph) == [["hgadapt.cosim.made_a", "hgadapt.cosim.made_b", "hgadapt.made_c",
                                     "hgadapt.cosim.made_a"]]
    assert "line 2" in _described(graph, import_cycles(graph)[0])
    # a lower module importing a higher one that imports it back: the builders before hgadapt.staging
    native = (PKG / "native" / "build.py").read_text() + "\ndef _v():\n    from ..fmu.build import build_pythonfmu\n"
    fmu = (PKG / "fmu" / "build.py").read_text() + "\nfrom ..native.build import build_native\n"
    circles = import_cycles(import_graph({"hgadapt.native.build": native, "hgadapt.fmu.build": fmu}))
    assert ["hgadapt.fmu.build", "hgadapt.native.build", "hgadapt.fmu.build"] in circles


def test_a_module_imports_only_from_its_floor_or_below():
    bad = [(_module_name(p), t, line) for p in FILES for t, line in _imports(p)
           if t.split(".")[0] == "hgadapt" and t != "hgadapt" and _floor(t) > _floor(_module_name(p))]
    assert not bad, f"imports from a higher floor (module, imported, line): {bad}"


def test_the_two_builders_are_peers_under_the_front_end():
    graph = import_graph()
    for builder in ("hgadapt.fmu.build", "hgadapt.native.build"):
        assert "hgadapt.staging" in graph[builder], builder
        assert "hgadapt.build" not in graph[builder]
    assert "hgadapt.native.build" not in graph["hgadapt.fmu.build"]
    assert "hgadapt.fmu.build" not in graph["hgadapt.native.build"]
    assert {"hgadapt.fmu.build", "hgadapt.native.build", "hgadapt.staging"} <= set(graph["hgadapt.build"])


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
        for node in ast.walk(_tree(p)):
            if (isinstance(node, ast.Attribute) and node.attr in private) or (
                    isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("fmpy")
                    and any(a.name.startswith("_") for a in node.names)):
                bad.append((_module_name(p), node.lineno))
    assert not bad, f"uses of fmpy internals (module, line): {bad}"


def test_no_module_imports_another_modules_private_names():
    """``from .x import _name`` across modules (a private module, ``from . import _linalg``, is fine)."""
    bad = []
    for p in FILES:
        for node in ast.walk(_tree(p)):
            if not isinstance(node, ast.ImportFrom):
                continue
            target = _from_target(p, _module_name(p), node)
            bad += [(_module_name(p), target, a.name, node.lineno) for a in node.names
                    if target.split(".")[0] == "hgadapt" and a.name.startswith("_") and not a.name.startswith("__")
                    and f"{target}.{a.name}" not in MODULES]
    # the status shim cross-compiles with the compiler module's zig (to be made public there)
    allowed = {("hgadapt.native.pyshim", "hgadapt.native.compiler", "_zig")}
    bad = [b for b in bad if b[:3] not in allowed]
    assert not bad, f"private names imported from another module (module, from, name, line): {bad}"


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
    assert _upward("hgadapt.cosim.made_up", "from ..build import build_target\n") == []
    assert _upward("hgadapt.fmu.made_up", "from hgadapt import cli\n") == ["hgadapt.cli"]
    assert _upward("hgadapt.fmu.made_up", "from .. import build\n") == ["hgadapt.build"]
    assert _upward("hgadapt.staging", "from .native.build import build_native\n") == [
        "hgadapt.native.build", "hgadapt.native.build.build_native"]


@functools.lru_cache(maxsize=None)
def _moved_tables():
    """module -> its ``_MOVED`` table (old name -> new place), read from the source."""
    out = {}
    for p in FILES:
        for node in _tree(p).body:
            if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "_MOVED" for t in node.targets):
                out[_module_name(p)] = ast.literal_eval(node.value)
    return out


def test_the_moved_tables_this_test_reads_are_there():
    tables = _moved_tables()
    assert {"hgadapt.cosim.closed_loop", "hgadapt.fmu.build", "hgadapt.cosim.sweep"} <= set(tables)
    assert tables["hgadapt.cosim.closed_loop"]["LoopSpec"] == "hgadapt.cosim.loop_spec"


@pytest.mark.parametrize("module", sorted(_moved_tables()))
def test_every_old_name_resolves_to_its_new_place_with_a_deprecation_warning(module):
    old = importlib.import_module(module)
    for name, target in _moved_tables()[module].items():
        where, _, new = target.partition(":")
        new = new or name
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            value = getattr(old, name)
        assert value is getattr(importlib.import_module(where), new), (module, name)
        messages = [str(w.message) for w in caught if issubclass(w.category, DeprecationWarning)]
        assert len(messages) == 1 and f"{where}.{new}" in messages[0] and f"{module}.{name}" in messages[0], \
            (module, name, messages)
        assert caught[0].filename == __file__       # the warning points at the caller, not at hgadapt
    with pytest.raises(AttributeError, match="no attribute 'no_such_name'"):
        getattr(old, "no_such_name")
