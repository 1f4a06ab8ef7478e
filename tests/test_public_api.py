"""The stable public API: what ``hgadapt.cosim`` exports, and the old import paths that still work.

A name that moved stays importable from where it was, with a DeprecationWarning that names its
new place (``_MOVED`` tables, :mod:`hgadapt._moved`; tests/test_structure.py checks every entry).
"""

import importlib
import subprocess
import sys

import pytest

import hgadapt.cosim

COSIM_API = {"LoopSpec": "hgadapt.cosim.loop_spec", "run_loop": "hgadapt.cosim.closed_loop",
             "FMUPool": "hgadapt.cosim.provision", "ensure_fmus": "hgadapt.cosim.provision",
             "SweepSpec": "hgadapt.cosim.sweep", "sweep": "hgadapt.cosim.sweep"}


def test_cosim_all_lists_the_public_api_and_each_name_resolves():
    assert sorted(hgadapt.cosim.__all__) == sorted(COSIM_API)
    for name, module in COSIM_API.items():
        assert getattr(hgadapt.cosim, name) is getattr(importlib.import_module(module), name), name
    assert sorted(dir(hgadapt.cosim)) == sorted(COSIM_API)
    with pytest.raises(AttributeError, match="no attribute 'Sweep'"):
        hgadapt.cosim.Sweep


@pytest.mark.parametrize("first", ["import hgadapt.cosim.sweep", "from hgadapt.cosim.sweep import SweepSpec",
                                   "import hgadapt.cli", "pass"])
def test_cosim_sweep_is_the_function_whatever_was_imported_first(first):
    code = (f"{first}\n"
            "import sys, types\n"
            "from hgadapt.cosim import *\n"
            "import hgadapt.cosim as c\n"
            "assert callable(sweep) and not isinstance(sweep, types.ModuleType), sweep\n"
            "assert c.sweep is sweep is sys.modules['hgadapt.cosim.sweep'].sweep\n"
            "assert LoopSpec.__module__ == 'hgadapt.cosim.loop_spec' and callable(run_loop)\n"
            "assert 'fmpy' not in sys.modules, 'importing the API imports fmpy'\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr


def test_the_old_closed_loop_path_warns_and_names_the_new_one():
    from hgadapt.cosim.loop_spec import LoopSpec as new
    with pytest.warns(DeprecationWarning, match=r"hgadapt\.cosim\.closed_loop\.LoopSpec has moved to "
                                                r"hgadapt\.cosim\.loop_spec\.LoopSpec"):
        from hgadapt.cosim.closed_loop import LoopSpec
    assert LoopSpec is new
    with pytest.warns(DeprecationWarning, match=r"hgadapt\.cosim\.metrics\.loop_metrics"):
        from hgadapt.cosim.closed_loop import loop_metrics   # noqa: F401
    with pytest.warns(DeprecationWarning, match=r"hgadapt\.build\.build_target"):
        from hgadapt.fmu.build import build_target   # noqa: F401
    with pytest.warns(DeprecationWarning, match=r"hgadapt\.cosim\.sweep_figures\.heatmaps"):
        from hgadapt.cosim.sweep import heatmaps   # noqa: F401


def test_a_script_that_makes_warnings_errors_sees_the_move():
    code = "from hgadapt.cosim.closed_loop import LoopSpec\n"
    out = subprocess.run([sys.executable, "-W", "error::DeprecationWarning", "-c", code], capture_output=True,
                         text=True)
    assert out.returncode == 1
    assert "DeprecationWarning: hgadapt.cosim.closed_loop.LoopSpec has moved to hgadapt.cosim.loop_spec.LoopSpec" \
        in out.stderr
    plain = subprocess.run([sys.executable, "-c", code + "print(LoopSpec.__name__)"], capture_output=True, text=True)
    assert plain.returncode == 0 and plain.stdout.strip() == "LoopSpec"


def test_what_still_lives_in_the_old_modules_does_not_warn(recwarn):
    from hgadapt.cosim.closed_loop import run_loop  # noqa: F401
    from hgadapt.cosim.sweep import SweepSpec, sweep  # noqa: F401
    from hgadapt.fmu.build import render_script  # noqa: F401
    assert not [w for w in recwarn if issubclass(w.category, DeprecationWarning)]
