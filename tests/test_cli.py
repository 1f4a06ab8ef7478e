"""The console script and the reproduction of the paper's figures."""

import json
import os
import subprocess
import sys

import pytest

from hgadapt.cli import main

from conftest import assert_picture

KEYS = {
    "fig1_2": {"ahat_at_20s", "max_abs_e_40_50s"},
    "fig3_5": {"ahat_at_50s", "chat_at_50s", "u_max_abs_0_0p3s", "u_saturated_seconds", "e2hat_min_0_0p3s"},
    "fig6": {"max_abs_e_10_14s_y0_0p45", "max_abs_e_10_14s_y0_1"},
    "fig7": {"v_saturation_intervals_0_0p5s"},
    "fig8": {"max_abs_y_state_minus_output"},
    "example1": {"max_abs_e_last_5s", "v_max_abs", "saturation_levels"},
}


@pytest.fixture(scope="module")
def reproduced(reproduction):
    return reproduction


def test_reproduce_writes_figures_and_metrics(reproduced):
    out, metrics = reproduced
    for name in [f"fig{i}.png" for i in range(1, 9)] + ["example1.png"]:
        assert_picture(out / name)
    import numpy as np
    rows = np.genfromtxt(out / "fig3_5.csv", delimiter=",", names=True)
    assert rows.dtype.names[0] == "time" and len(rows) > 1000 and np.all(np.isfinite(rows["y"]))
    assert len(np.genfromtxt(out / "example1_q0_zero.csv", delimiter=",", names=True)) > 1000
    with open(out / "design_example3.json") as fh:
        assert json.load(fh)["S"] == 75.0
    for group, keys in KEYS.items():
        assert keys <= set(metrics[group]), group


def test_reproduced_numbers_tell_the_papers_story(reproduced):
    _, m = reproduced
    assert m["fig1_2"]["ahat_at_20s"] == pytest.approx(1.0, abs=0.05)
    assert m["fig1_2"]["max_abs_e_40_50s"] < 1e-3
    assert m["fig3_5"]["u_max_abs_0_0p3s"] == pytest.approx(10.1)
    assert 0.01 < m["fig3_5"]["u_saturated_seconds"] < 0.3
    assert m["fig3_5"]["chat_at_50s"] == pytest.approx(2.0, abs=0.02)
    assert m["fig6"]["max_abs_e_10_14s_y0_1"] < 0.01
    # Fig. 7: "four cycles of saturation" = alternating +S/-S intervals.
    assert 7 <= m["fig7"]["v_saturation_intervals_0_0p5s"] <= 10
    assert m["example1"]["max_abs_e_last_5s"] < 0.01
    # Started at the known initial error the observer does not peak; from q(0) = 0 it does, and the
    # conservative levels of this design do not stop the transient (documented in the README).
    assert m["example1"]["max_abs_e"] < 0.2 < m["example1"]["with_q0_zero"]["max_abs_e"]
    assert m["example1"]["v_max_abs"] <= m["example1"]["saturation_levels"]["S"]


def test_design_command_prints_and_writes_report(tmp_path, capsys):
    out = tmp_path / "d.json"
    assert main(["design", "example3", "--out", str(out), "--compute-levels"]) == 0
    text = capsys.readouterr().out
    assert "S      =" in text and "(computed)" in text and "literature" in text
    rep = json.loads(out.read_text())
    assert rep["provenance"]["S"] == "computed" and rep["comparison"]["paper"]["S"] == 75.0


def test_design_command_loads_a_user_file(tmp_path):
    src = os.path.join(os.path.dirname(__file__), "..", "examples", "my_plant.py")
    out = tmp_path / "mine.json"
    assert main(["design", src, "--out", str(out)]) == 0
    assert json.loads(out.read_text())["plant"]["name"] == "pendulum"


def test_unknown_example_is_a_clear_error(capsys):
    assert main(["design", "example9"]) == 2
    assert "unknown example 'example9'" in capsys.readouterr().err


def test_console_script_is_installed():
    """The `hgadapt` console script of this environment (pyproject's [project.scripts]) runs main()."""
    exe = os.path.join(os.path.dirname(sys.executable), "hgadapt")
    assert os.path.isfile(exe), f"no console script beside {sys.executable}: pip install the project"
    res = subprocess.run([exe, "--help"], capture_output=True, text=True)
    assert res.returncode == 0 and "reproduce" in res.stdout and "limits" in res.stdout
    res = subprocess.run([exe, "--version"], capture_output=True, text=True)
    import hgadapt
    assert res.returncode == 0 and res.stdout.strip() == f"hgadapt {hgadapt.__version__}"


def test_design_command_warns_when_given_levels_are_below_the_maxima(tmp_path, capsys):
    """Example 2's hand levels with the reconstructed P (Q = I) do not cover E1: say so."""
    assert main(["design", "example2", "--out", str(tmp_path / "d.json")]) == 0
    text = capsys.readouterr().out
    assert text.count("WARNING: the given level is below the maximum") == 3
    assert main(["design", "example3", "--out", str(tmp_path / "d3.json")]) == 0
    assert "WARNING" not in capsys.readouterr().out


def test_build_command_writes_valid_fmus(tmp_path, capsys):
    user = os.path.join(os.path.dirname(os.path.dirname(__file__)), "examples", "my_plant.py")
    assert main(["build", "example2", user, "--kind", "controller", "--out", str(tmp_path / "py"),
                 "--runtime", "python"]) == 0
    out = capsys.readouterr().out
    stems = ["controller_example2", "controller_user_pendulum"]
    # each FMU with its reference results beside it (hgadapt/cross_check.py)
    assert sorted(os.listdir(tmp_path / "py")) == sorted(f"{s}{x}" for s in stems
                                                         for x in (".fmu", "_in.csv", "_ref.csv", "_ref.opt"))
    assert out.count("fmpy validate: 0 problems") == 2
    # ... and the output names them, under the FMU's line
    lines = out.splitlines()
    for stem in stems:
        at = next(i for i, ln in enumerate(lines) if ln.startswith(str(tmp_path / "py" / stem) + ".fmu  ("))
        assert lines[at + 1] == f"  with its reference results: {stem}_in.csv, {stem}_ref.csv, {stem}_ref.opt"
    # the default, with a C compiler on this machine: native FMUs
    assert main(["build", "example2", "--out", str(tmp_path / "c")]) == 0
    out = capsys.readouterr().out
    assert sorted(n for n in os.listdir(tmp_path / "c") if n.endswith(".fmu")) == [
        "controller_example2_native.fmu", "plant_example2_native.fmu", "reference_example2_native.fmu"]
    assert out.count("fmpy validate: 0 problems") == 3 and out.count(", native linux64,") == 3


def test_build_command_names_a_bad_target(tmp_path, capsys):
    assert main(["build", "example9", "--out", str(tmp_path)]) == 2
    assert "unknown example 'example9'" in capsys.readouterr().err
    assert main(["build", "no/such/plant.py", "--out", str(tmp_path)]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_cosim_says_when_the_loop_starts_outside_the_designs_E0(fmu_dir, tmp_path, capsys):
    """Example 3's E0 gives c1 = 2: y0 = 0.45 starts inside (e'Pe = 0.62), y0 = 3 outside (e(0) = [3, 8.9, 54]),
    which the note and summary.json say; the loop then runs as asked."""
    common = ["cosim", "example3", "--stop", "0.2", "--fmus", fmu_dir, "--runtime", "native", "--no-progress"]
    assert main(common + ["--y0", "0.45", "--out", str(tmp_path / "in")]) == 0
    assert "outside the design's E0" not in capsys.readouterr().err
    start = json.loads((tmp_path / "in" / "summary.json").read_text())["initial_error"]
    assert start["inside"] and start["c1"] == 2.0 and abs(start["V0"] - 0.6195757078125) < 1e-12
    main(common + ["--y0", "3", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert "note: the loop starts outside the design's E0: e(0) = [3, 8.9, 54] has e'Pe = 1774 > c1 = 2" in err, err
    summary = next((tmp_path / "out").glob("summary*.json"))
    start = json.loads(summary.read_text())["initial_error"]
    assert not start["inside"] and start["e0"] == [3.0, 8.9, 54.0]


def test_cosim_says_how_long_v_was_saturated(fmu_dir, tmp_path, capsys):
    """Peaking at a small epsilon saturates v (|psi| > S) for a while: the summary line says for how long, as
    summary.json's saturated_time; a run that never saturates says nothing of it."""
    common = ["cosim", "example3", "--stop", "0.2", "--y0", "0.45", "--fmus", fmu_dir, "--runtime", "native",
              "--no-progress"]
    assert main(common + ["--epsilon", "0.001", "--T", "1e-4", "--out", str(tmp_path / "s")]) == 0
    out = capsys.readouterr().out
    t_sat = json.loads((tmp_path / "s" / "summary.json").read_text())["metrics"]["saturated_time"]
    assert t_sat > 0 and f", v saturated for {t_sat:.4g} s" in out, out
    assert main(common[:4] + ["--y0", "0", "--observer-start", "consistent"] + common[6:]
                + ["--out", str(tmp_path / "n")]) == 0                  # no peaking: never saturated
    assert "saturated" not in capsys.readouterr().out
    assert json.loads((tmp_path / "n" / "summary.json").read_text())["metrics"]["saturated_time"] == 0
