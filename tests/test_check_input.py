"""``hgadapt check``: bad input is refused before anything runs, exit 2, one line naming the check and the key.

The fast tier: nothing here runs a co-simulation (each case fails while the CHECKS file is read,
or while the regression checks' files are looked for).
"""

import textwrap
import zipfile

import pytest

from hgadapt.cli import main
from hgadapt.cosim.config import load_checks
from hgadapt.errors import HgadaptError

LOOP = 'target = "example3"\nfmu_dir = "fmus"\n'
SWEEP = '[checks.win]\nkind = "sweep"\nepsilon = [0.01, 0.02, 0.05]\nT = "1e-3,2e-3"\n'


def _write(tmp_path, text):
    path = tmp_path / "CHECKS.toml"
    path.write_text(LOOP + textwrap.dedent(text))
    return path


def _refused(tmp_path, capsys, text, *needles, argv=()):
    path = _write(tmp_path, text)
    code = main(["check", str(path), "--out", str(tmp_path / "out"), *argv])
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1, err
    for needle in needles:
        assert needle in err, (needle, err)
    assert not (tmp_path / "out").exists()          # refused before anything ran or was written
    return err


@pytest.mark.parametrize("text, needles", [
    ('[checks.tracks]\nkind = "cosim"\nmax = { rms_x = 0.01 }\n', ("'tracks'", "max.rms_x", "unknown metric")),
    ('[checks.tracks]\nkind = "cosim"\nmin = { peak_u = "big" }\n', ("'tracks'", "min.peak_u", "must be a number")),
    ('[checks.tracks]\nkind = "cosim"\nmax = { rms_e = nan }\n', ("'tracks'", "max.rms_e", "finite")),
    ('[checks.tracks]\nkind = "cosim"\n', ("'tracks'", "no bound")),
    ('[checks.tracks]\nkind = "cosim"\nmax = { rms_e = 0.01 }\nTT = 1e-3\n', ("'tracks'", "unknown key TT")),
    ('[checks.tracks]\nkind = "cosim"\nmax = { rms_e = 0.01 }\nT = -1e-3\n', ("'tracks'", "T = -0.001")),
    ('[checks.fast]\nkind = "cosimulation"\n', ("'fast'", "kind = 'cosimulation'", "unknown check kind")),
    ('[checks.fast]\nT = 1e-3\n', ("'fast'", "kind is missing")),
    (SWEEP + '[checks.win.require]\neps_window = { T = 3e-3, contains = [0.01, 0.02] }\n',
     ("'win'", "require.eps_window.T = 0.003", "not on the sweep's T grid")),
    (SWEEP + '[checks.win.require]\nlargest_T = { epsilon = 0.03, at_least = 1e-3 }\n',
     ("'win'", "require.largest_T.epsilon = 0.03", "not on the sweep's epsilon grid")),
    (SWEEP + '[checks.win.require]\nlargest_T = { epsilon = 0.01, at_least = "1e-3" }\n',
     ("'win'", "require.largest_T.at_least", "must be a number")),
    (SWEEP + '[checks.win.require]\neps_window = { T = 1e-3, contains = [0.001, 0.02] }\n',
     ("'win'", "require.eps_window.contains", "beyond the sweep's epsilon grid")),
    (SWEEP + '[checks.win.require]\nall_pass = false\n', ("'win'", "no requirement")),
    (SWEEP + '[checks.win.require]\nevery_run = true\n', ("'win'", "unknown key require.every_run")),
    ('[checks.win]\nkind = "sweep"\nepsilon = [0.01]\n[checks.win.require]\nall_pass = true\n',
     ("'win'", "T is missing")),
    ('[checks.lim]\nkind = "limits"\nagree = ["forward_euler", "speed"]\n', ("'lim'", "unknown verdict 'speed'")),
    ('[checks.lim]\nkind = "limits"\nparts = ["limit"]\nagree = ["peaking"]\n', ("'lim'", "'peaking'", "parts")),
    ('[checks.lim]\nkind = "limits"\nmethods = ["zoh"]\nagree = ["forward_euler"]\n', ("'lim'", "'forward_euler'")),
    ('[checks.lim]\nkind = "limits"\n', ("'lim'", "agree is missing")),
    ('[checks.reg]\nkind = "regression"\n', ("'reg'", "fmu is missing")),
    ('[checks.reg]\nkind = "regression"\nfmu = "controller.zip"\n', ("'reg'", "fmu = 'controller.zip'")),
    ('[checks.reg]\nkind = "regression"\nfmu = "nothing_here.fmu"\n', ("'reg'", "no such FMU")),
    ('[checks."a/b"]\nkind = "regression"\nfmu = "controller"\n', ("'a/b'", "names its folder")),
])
def test_bad_input_is_refused_naming_the_check_and_the_key(tmp_path, capsys, text, needles):
    _refused(tmp_path, capsys, text, *needles)


def test_a_file_without_checks_and_a_loop_key_it_does_not_know(tmp_path, capsys):
    _refused(tmp_path, capsys, "", "no checks")
    _refused(tmp_path, capsys, 'epsilon = 0.01\n[checks.a]\nkind = "regression"\nfmu = "plant"\n', "unknown keys epsilon")


def test_a_benchmark_metric_with_a_third_party_plant_is_refused(tmp_path, capsys):
    fmu = tmp_path / "third.fmu"
    with zipfile.ZipFile(fmu, "w") as zf:
        zf.writestr("modelDescription.xml", "<fmiModelDescription/>")
    text = ('[plant_fmu]\npath = "third.fmu"\ny = "x"\nu = "f"\n'
            '[checks.tracks]\nkind = "cosim"\nmax = { sf_distance_y = 0.1 }\n')
    _refused(tmp_path, capsys, text, "'tracks'", "max.sf_distance_y", "state-feedback benchmark")
    # a check with its own target leaves the file's third-party plant behind: accepted
    ok = _write(tmp_path, text.replace('kind = "cosim"', 'kind = "cosim"\ntarget = "example2"'))
    (check,) = load_checks(str(ok))[1]
    assert check["loop"]["target"] == "example2" and "plant_fmu" not in check["loop"]


def _fake_fmu(path, inputs=("u",)):
    """A zip with a modelDescription.xml (enough for the reference-file lookup)."""
    variables = "".join(f'<ScalarVariable name="{nm}" valueReference="{i}" causality="input"><Real start="0"/>'
                        "</ScalarVariable>" for i, nm in enumerate(inputs))
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("modelDescription.xml", f"<fmiModelDescription fmiVersion=\"2.0\"><ModelVariables>{variables}"
                                            "</ModelVariables>"
                                            "</fmiModelDescription>")
    return path


def test_an_fmu_without_reference_files_is_bad_input_naming_the_missing_file(tmp_path, capsys):
    fmu = _fake_fmu(tmp_path / "plant_mine.fmu")
    code = main(["check", "--fmu", str(fmu), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert "plant_mine_ref.csv is missing" in err
    (tmp_path / "plant_mine_ref.csv").write_text('"time","y"\n0.0,1.0\n1.0,2.0\n')
    (tmp_path / "plant_mine_ref.opt").write_text("StartTime, 0.0\nStopTime, 1.0\nStepSize, 0.5\nRelTol, 1e-6\n")
    code = main(["check", "--fmu", str(fmu), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "plant_mine_in.csv is missing" in err and "inputs (u)" in err


def test_an_fmu_of_neither_fmi_version_is_bad_input_naming_the_versions_read(tmp_path, capsys):
    fmu = _fake_fmu(tmp_path / "plant_mine.fmu")
    with zipfile.ZipFile(fmu, "w") as zf:
        zf.writestr("modelDescription.xml", '<fmiModelDescription fmiVersion="1.0"><ModelVariables/>'
                                            "</fmiModelDescription>")
    (tmp_path / "plant_mine_ref.csv").write_text('"time","y"\n0.0,1.0\n1.0,2.0\n')
    (tmp_path / "plant_mine_ref.opt").write_text("StartTime, 0.0\nStopTime, 1.0\nStepSize, 0.5\nRelTol, 1e-6\n")
    assert main(["check", "--fmu", str(fmu), "--out", str(tmp_path / "out")]) == 2
    assert "fmiVersion '1.0' in its modelDescription.xml: hgadapt reads FMI 2.0 and FMI 3.0 FMUs only" in \
        capsys.readouterr().err


def test_check_needs_a_file_or_an_fmu(tmp_path, capsys):
    assert main(["check", "--out", str(tmp_path / "out")]) == 2
    assert "give a CHECKS.toml file, or --fmu" in capsys.readouterr().err


def test_the_checks_are_read_in_file_order_with_their_requirements(tmp_path):
    path = _write(tmp_path, SWEEP + '[checks.win.require]\nall_pass = true\neps_window = { T = 0.002, contains = '
                  '[0.01, 0.03] }\n[checks.tracks]\nkind = "cosim"\ndesign_file = "mine.py"\nmax = { rms_e = 1 }\n'
                  'min = { peak_u = 0 }\n')
    loop, checks = load_checks(str(path))
    assert loop["target"] == "example3" and [c["name"] for c in checks] == ["win", "tracks"]
    win, tracks = checks
    assert win["T"] == [1e-3, 2e-3] and win["require"]["eps_window"] == [{"T": 2e-3, "contains": [0.01, 0.03]}]
    assert tracks["max"] == {"rms_e": 1.0} and tracks["min"] == {"peak_u": 0.0}
    assert tracks["loop"]["target"] == str(tmp_path / "mine.py")      # relative to the checks file


def test_a_folder_hgadapt_check_did_not_write_is_not_replaced(tmp_path, capsys):
    path = _write(tmp_path, '[checks.reg]\nkind = "regression"\nfmu = "controller"\n')
    (tmp_path / "out" / "reg").mkdir(parents=True)
    (tmp_path / "out" / "reg" / "mine.txt").write_text("keep me")
    assert main(["check", str(path), "--out", str(tmp_path / "out")]) == 2
    assert "not written by hgadapt check" in capsys.readouterr().err
    assert (tmp_path / "out" / "reg" / "mine.txt").read_text() == "keep me"


def test_load_checks_raises_hgadapt_error(tmp_path):
    with pytest.raises(HgadaptError, match=r"check 'x': kind = 'nope'"):
        load_checks(str(_write(tmp_path, '[checks.x]\nkind = "nope"\n')))


def test_the_projects_ci_runs_the_readme_test_command_and_the_checks_of_the_three_examples():
    import os
    import re

    from conftest import REPO
    run = open(os.path.join(REPO, ".ci", "run")).read()
    readme = open(os.path.join(REPO, "README.md")).read()
    (test_command,) = [c for c in re.findall(r"^```bash\n(.*?)\n```", readme, re.S | re.M) if "pytest" in c]
    assert test_command + " || status=$?" in run.splitlines()
    assert ".venv/bin/hgadapt check .ci/checks.toml --junit .ci/out/hgadapt-check.xml --out .ci/out/check" in run
    loop, checks = load_checks(os.path.join(REPO, ".ci", "checks.toml"))
    assert loop["runtime"] == "native"
    targets = {c["loop"]["target"] for c in checks}
    assert targets == {"example1", "example2", "example3"}
    for ex in targets:
        kinds = {c["fmu"] for c in checks if c["kind"] == "regression" and c["loop"]["target"] == ex}
        assert kinds == {"controller", "plant", "reference"}, ex
        assert any(c["kind"] == "cosim" and c["loop"]["target"] == ex for c in checks), ex


def test_out_naming_a_file_and_junit_naming_a_folder_are_refused(tmp_path, capsys):
    path = _write(tmp_path, '[checks.reg]\nkind = "regression"\nfmu = "controller"\n')
    f = tmp_path / "a_file"
    f.write_text("keep me")
    assert main(["check", str(path), "--out", str(f)]) == 2
    assert f"--out {f}: is a file, not a folder" in capsys.readouterr().err
    assert main(["check", str(path), "--out", str(tmp_path / "o"), "--junit", str(tmp_path)]) == 2
    assert f"--junit {tmp_path}: is a folder; name a file" in capsys.readouterr().err
    assert f.read_text() == "keep me"


def test_a_check_without_a_target_is_refused_naming_target_and_design_file(tmp_path, capsys):
    """Issue 18: no loop is chosen silently (before, a file without a target ran example3)."""
    path = tmp_path / "CHECKS.toml"
    path.write_text('fmu_dir = "fmus"\n[checks.reg]\nkind = "regression"\nfmu = "plant"\n')
    code = main(["check", str(path), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    assert "check 'reg': no target: name the loop with target = \"example3\" or design_file" in err
    assert not (tmp_path / "out").exists()
    # a check naming its own target needs none at the top
    path.write_text('fmu_dir = "fmus"\n[checks.reg]\nkind = "regression"\ntarget = "example2"\nfmu = "plant"\n')
    (check,) = load_checks(str(path))[1]
    assert check["loop"]["target"] == "example2"


def test_a_config_without_a_target_is_refused(tmp_path):
    from hgadapt.cosim.config import SWEEP_SCHEMA, load_config
    path = tmp_path / "run.toml"
    path.write_text('fmu_dir = "fmus"\n')
    for schema in (None, SWEEP_SCHEMA):
        with pytest.raises(HgadaptError, match="no target: name the loop with target = \"example3\""):
            load_config(str(path), schema)


def test_a_regression_check_of_an_fmu_file_needs_no_target(tmp_path):
    path = tmp_path / "CHECKS.toml"
    path.write_text('[checks.reg]\nkind = "regression"\nfmu = "mine.fmu"\n')
    (check,) = load_checks(str(path))[1]
    assert check["fmu"] == str(tmp_path / "mine.fmu") and "target" not in check["loop"]
