"""One default runtime for the command line and the library: :func:`hgadapt.build.resolve_runtime`.

Native when a C compiler (and sympy, pythonfmu, fmpy) is there, else python; asked when a
spec is made or a build starts, never at import (nothing is compiled, the compiler module is
not even imported until then).
"""

import subprocess
import sys

import pytest

from hgadapt.build import resolve_runtime
from hgadapt.cosim.limits import LimitsSpec
from hgadapt.cosim.loop_spec import LoopSpec
from hgadapt.cosim.sweep import SweepSpec


@pytest.fixture(params=[True, False], ids=["compiler", "no compiler"])
def compiler(request, monkeypatch):
    """The machine with a C compiler, or (have_compiler patched) without one."""
    from hgadapt.native import compiler as native_compiler
    if not request.param:
        monkeypatch.setattr(native_compiler, "have_compiler", lambda: False)
    return request.param


def test_the_resolver_picks_native_exactly_when_a_compiler_is_there(compiler):
    import importlib.util
    complete = all(importlib.util.find_spec(m) for m in ("sympy", "pythonfmu", "fmpy"))
    runtime, note = resolve_runtime(None)
    assert runtime == ("native" if compiler and complete else "python")
    assert (note is None) == (runtime == "native")
    if not compiler and complete:
        assert "no C compiler found" in note
    assert resolve_runtime("python") == ("python", None) and resolve_runtime("native") == ("native", None)


def test_every_library_default_is_the_resolvers(compiler):
    chosen = resolve_runtime(None)[0]
    assert LoopSpec().runtime == chosen
    assert LoopSpec().to_dict()["runtime"] == chosen
    assert SweepSpec(T=[1e-3]).runtime == chosen
    assert LimitsSpec("example3").runtime == chosen
    # given, it is kept
    assert LoopSpec(runtime="python").runtime == "python" and SweepSpec(T=[1e-3], runtime="native").runtime == "native"


def test_ensure_fmus_and_build_target_default_to_the_resolvers(compiler, monkeypatch, tmp_path):
    from hgadapt import build as front
    from hgadapt.cosim import provision
    chosen = resolve_runtime(None)[0]
    asked = []
    monkeypatch.setattr(provision, "build_target", lambda target, out, kinds, validate, runtime, **kw: asked.append(runtime))
    paths = provision.ensure_fmus("example3", str(tmp_path))
    assert set(asked) == {chosen}
    assert paths["controller"].endswith("controller_example3" + ("_native" if chosen == "native" else "") + ".fmu")
    # build_target: the runtime it dispatches on (stopped before anything is designed or compiled)
    seen = []

    def stop(target, overrides):
        seen.append(target)
        raise RuntimeError("stopped")

    monkeypatch.setattr(front, "Prepared", stop)
    monkeypatch.setattr(front, "resolve_runtime", lambda r: (seen.append(r) or ("python", None)))
    with pytest.raises(RuntimeError, match="stopped"):
        front.build_target("example3", str(tmp_path))
    assert seen == [None, "example3"]


def test_a_bad_runtime_is_refused_by_name():
    from hgadapt.errors import HgadaptError
    with pytest.raises(HgadaptError, match="runtime must be one of python, native, got 'java'"):
        SweepSpec(T=[1e-3], runtime="java")
    with pytest.raises(HgadaptError, match="unknown runtime 'java'"):
        resolve_runtime("java")


def test_importing_the_library_compiles_nothing_and_looks_for_no_compiler():
    code = ("import sys, hgadapt.cosim, hgadapt.cosim.loop_spec, hgadapt.cosim.sweep, hgadapt.cosim.limits, "
            "hgadapt.cosim.provision, hgadapt.build, hgadapt.cli\n"
            "print(sorted(m for m in sys.modules if m.startswith('hgadapt.native')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
