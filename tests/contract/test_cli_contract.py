"""The command line's contract (issue 10, rules 1-5, 10, 11): each test is a case and the behaviour it must have.

Exit status: 0 the work succeeded, 1 a run failed (partial results written), 2 bad input
(one line naming the option, key or file and the rule; no traceback), 130 interrupted.
"""

import csv
import json
import os
import signal
import re
import subprocess
import sys
import time

import numpy as np
import pytest

from hgadapt.cli import main
from hgadapt.errors import HgadaptError
from hgadapt.build import resolve_runtime

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
USER_DESIGN = os.path.join(REPO, "examples", "my_plant.py")

# The FMUs cosim and sweep run by default: the native ones where a C compiler is available.
RT = "_native" if resolve_runtime(None)[0] == "native" else ""


def _run(capsys, argv):
    """main(argv) -> (exit status, stdout, stderr); no traceback ever reaches stderr."""
    code = main(argv)
    cap = capsys.readouterr()
    assert "Traceback" not in cap.err
    return code, cap.out, cap.err


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


# ----------------------------------------------------------------------------- rule 1: exit status, messages

COSIM_BAD_INPUT = [
    (["--T", "0"], "--T 0.0: the sampling period must be finite and > 0"),
    (["--T", "-1e-3"], "--T -0.001: the sampling period must be finite and > 0"),   # a negative number, not an option
    (["--T", "nan"], "--T nan: the sampling period must be finite and > 0"),
    (["--stop", "inf"], "--stop inf: the stop time must be finite and > 0"),
    (["--stop", "0"], "--stop 0.0: the stop time must be finite and > 0"),
    (["--T", "1e308"], "not one step; T must be <= stop"),                         # stop: the FMU's default
    (["--T", "0.5", "--stop", "0.1"], "T = 0.5 with stop = 0.1: not one step"),
    (["--T", "1e-3", "--stop", "1e7"], "at most 1,000,000 steps per run"),
    (["--epsilon", "-1"], "--epsilon -1.0: must be a finite number > 0"),
    (["--noise", "nan"], "--noise nan: must be a finite number >= 0"),
    (["--y0", "inf"], "--y0 inf: must be a finite number"),
    (["--method", "rk4"], "--method 'rk4': choose one of"),
    (["--T", "abc"], "argument --T: invalid number value: 'abc'"),
    # issue 18: the epsilon rule before anything runs, a delay in whole steps
    (["--epsilon", "1e308"], "--epsilon 1e+308: epsilon = 1e+308 is refused: the observer scales its estimates"),
    (["--epsilon", "1e-300"], "--epsilon 1e-300: epsilon = 1e-300 is refused"),
    (["--delay", "1.5"], "argument --delay: '1.5': a delay is a whole number of steps"),
    (["--delay", "-1"], "argument --delay: '-1': a delay is a whole number of steps"),
]


@pytest.mark.parametrize("args, message", COSIM_BAD_INPUT, ids=[" ".join(a) for a, _ in COSIM_BAD_INPUT])
def test_cosim_bad_input_exits_2_with_one_line_naming_the_option(fmu_dir, tmp_path, capsys, args, message):
    out = tmp_path / "out"
    code, _, err = _run(capsys, ["cosim", "example3", "--fmus", fmu_dir, "--out", str(out)] + args)
    assert code == 2 and message in err
    assert not out.exists() or not os.listdir(out)          # refused before anything is written


def test_cosim_stop_not_a_whole_number_of_T_says_what_is_used(fmu_dir, tmp_path, capsys):
    code, _, err = _run(capsys, ["cosim", "example3", "--T", "1e-3", "--stop", "0.0504", "--fmus", fmu_dir,
                                 "--out", str(tmp_path / "o")])
    assert code == 0
    assert "stop = 0.0504 is not a whole number of T = 0.001: running 50 steps, to t = 0.05" in err
    summary = json.load(open(tmp_path / "o" / "summary.json"))
    assert summary["stop"] == pytest.approx(0.05) and "running 50 steps" in summary["note"]


def test_out_naming_a_file_is_refused_for_every_command(fmu_dir, tmp_path, capsys):
    f = tmp_path / "a_file"
    f.write_text("keep me")
    for argv in (["cosim", "example3", "--fmus", fmu_dir], ["sweep", "--fmus", fmu_dir], ["build"], ["reproduce"]):
        code, _, err = _run(capsys, argv + ["--out", str(f)])
        assert code == 2 and f"--out {f}: is a file, not a folder" in err, argv
    for argv in (["cosim", "example3"], ["sweep"]):
        code, _, err = _run(capsys, argv + ["--fmus", str(f), "--out", str(tmp_path / "o")])
        assert code == 2 and f"--fmus {f}: is a file, not a folder" in err, argv
    assert f.read_text() == "keep me"


def test_design_out_in_a_missing_folder_is_refused_before_designing(tmp_path, capsys):
    code, _, err = _run(capsys, ["design", "example3", "--out", str(tmp_path / "nodir" / "x.json")])
    assert code == 2 and "the folder" in err and "nodir does not exist" in err


def test_design_file_with_a_syntax_error_names_file_and_line(tmp_path, capsys):
    bad = tmp_path / "bad.py"
    bad.write_text("def make():\n    return (\n")
    code, _, err = _run(capsys, ["design", str(bad)])
    assert code == 2 and f"design file {bad}: syntax error at line" in err
    bad.write_text("raise RuntimeError('boom')\n")
    code, _, err = _run(capsys, ["design", str(bad)])
    assert code == 2 and "raised RuntimeError when run: boom" in err
    bad.write_text("def make():\n    return 42\n")
    code, _, err = _run(capsys, ["design", str(bad)])
    assert code == 2 and "make() returned int, not a hgadapt.examples.Example" in err


def test_debug_shows_the_traceback(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("def make(:\n")
    with pytest.raises(HgadaptError, match="syntax error"):
        main(["design", str(bad), "--debug"])
    res = subprocess.run([sys.executable, "-m", "hgadapt.cli", "--debug", "design", str(bad)],
                         capture_output=True, text=True)
    assert res.returncode != 0 and "Traceback" in res.stderr


def test_version(capsys):
    import hgadapt
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"hgadapt {hgadapt.__version__}"


def test_usage_errors_exit_2_without_traceback(capsys):
    code, _, err = _run(capsys, ["cosim"])
    assert code == 2 and "the following arguments are required: target" in err


# ----------------------------------------------------------------------------- rule 1/2: the TOML file

def _config(tmp_path, fmu_dir, text):
    cfg = tmp_path / "run.toml"
    top = text.split("[")[0]
    defaults = "".join(f"{k} = {v}\n" for k, v in (("T", "1e-3"), ("stop", "0.1")) if f"{k} =" not in top)
    cfg.write_text(f'fmu_dir = "{fmu_dir}"\n' + defaults + text)
    return str(cfg)


TOML_BAD = [
    ('target = "example3"\nepsilon = [0.01, 0.02]\n', "epsilon = [0.01, 0.02] must be a number"),
    ('target = "example3"\ndelay = 1.5\n', "delay = 1.5 must be an integer"),
    ('target = "example3"\nmode = 1\n', "mode = 1 must be a string"),
    ('target = "example3"\n[controller]\ntheta_hat0_1 = [0.5]\n',
     "controller = {'theta_hat0_1': [0.5]} must be a table of parameter values"),
    ('target = "example3"\n[controller]\nthetahat0_1 = 0.5\n',
     f"controller parameter: controller_example3{RT}.fmu has no variable 'thetahat0_1'"),
    ('target = "example3"\n[plant]\nthetaa = 0.5\n', f"plant parameter: plant_example3{RT}.fmu has no variable 'thetaa'"),
    ('target = "example3"\n[reference]\nu = 0.5\n', f"reference parameter: reference_example3{RT}.fmu has no variable 'u'"),
    ('target = "example3"\n[controller]\nu = 0.5\n', "cannot set the output 'u'"),
    ('target = "example3"\n[plant_fmu]\npath = "nowhere.fmu"\ny = "y"\nu = "u"\n',
     "[plant_fmu] path 'nowhere.fmu' does not exist"),
    ('target = "example3"\n[plant_fmu]\npath = "corrupt.fmu"\ny = "y"\nu = "u"\n',
     "[plant_fmu] path 'corrupt.fmu' is not an FMU"),
    ('target = "example3"\n[plant_fmu]\npath = "broken.fmu"\ny = "y"\nu = "u"\ny_depends_on_u = false\n',
     "broken.fmu: cannot load the FMU (XMLSyntaxError"),
    ('target = "example3"\n[plant_fmu]\npath = "corrupt.fmu"\ny = "y"\nu = "u"\nparamters = { a = 1.0 }\n',
     "[plant_fmu]: unknown keys paramters"),
    ('target = "example3"\n[plant_fmu]\npath = "corrupt.fmu"\ny = "y"\nu = "u"\ny_d = "v"\n',
     "y_d = 'v' must be a list of strings"),
    (f'target = "{USER_DESIGN}"\n', "names a file; a design file is Python code and runs, so name it with design_file"),
    ('target = "example3"\nT = 0.0\n', "run.toml: T = 0.0: the sampling period must be finite and > 0"),
    ('target = "example3"\nstop = 1e9\n', "at most 1,000,000 steps per run"),
    ('target = "example3"\ndesign_file = "x.py"\n', "give target (a catalogue example) or design_file, not both"),
    # issue 18: no silent example3; parameter values typed against the FMU's variables; the epsilon rule
    ('epsilon = 0.01\n', 'run.toml: no target: name the loop with target = "example3"'),
    ('target = "example3"\n[controller]\nepsilon = "x"\n',
     f"controller parameter epsilon = 'x': controller_example3{RT}.fmu's epsilon is a Real; give a number"),
    ('target = "example3"\n[controller]\nstate_feedback = 1\n', "state_feedback is a Boolean; give true or false"),
    ('target = "example3"\n[controller]\nobserver_method = 2.0\n', "observer_method is a String; give a string"),
    ('target = "example3"\n[plant]\ny0 = true\n', "plant parameter y0 = True"),
    ('target = "example3"\n[controller]\nepsilon = 1e308\n',
     "run.toml: [controller] epsilon = 1e+308: epsilon = 1e+308 is refused"),
    ('target = "example3"\nepsilon = 5e-324\n', "run.toml: epsilon = 5e-324: epsilon = 5e-324 is refused"),
]


@pytest.mark.parametrize("text, message", TOML_BAD, ids=[m[:40] for _, m in TOML_BAD])
def test_toml_wrong_types_and_unknown_keys_in_every_table_exit_2(fmu_dir, tmp_path, capsys, text, message):
    (tmp_path / "corrupt.fmu").write_text("not a zip")
    import zipfile
    with zipfile.ZipFile(tmp_path / "broken.fmu", "w") as zf:
        zf.writestr("modelDescription.xml", "<garbage")
    code, _, err = _run(capsys, ["cosim", _config(tmp_path, fmu_dir, text), "--out", str(tmp_path / "o")])
    assert code == 2 and message in err


def test_toml_design_file_is_named_explicitly_and_runs(fmu_dir, tmp_path, capsys):
    cfg = _config(tmp_path, fmu_dir, f'design_file = "{USER_DESIGN}"\n')
    code, out, _ = _run(capsys, ["cosim", cfg, "--out", str(tmp_path / "o")])
    assert code == 0 and f"co-simulation of {USER_DESIGN}: ok" in out


def test_toml_unknown_parameter_of_a_third_party_plant_is_refused(fmu_dir, third_party, tmp_path, capsys):
    cfg = _config(tmp_path, fmu_dir, f'target = "example2"\n[plant_fmu]\npath = "{third_party}"\ny = "position"\n'
                                     'u = "force"\ny_depends_on_u = false\nparameters = { a = 1.0, cc = 2.0 }\n')
    code, _, err = _run(capsys, ["cosim", cfg, "--out", str(tmp_path / "o")])
    assert code == 2 and "plant parameter: " in err and "has no variable 'cc'" in err


def test_cosim_summary_names_the_third_party_plant_that_ran(fmu_dir, third_party, tmp_path, capsys):
    cfg = _config(tmp_path, fmu_dir, f'target = "example2"\n[plant_fmu]\npath = "{third_party}"\ny = "position"\n'
                                     'u = "force"\ny_depends_on_u = false\nparameters = { a = 1.0, c = 2.0 }\n')
    code, _, _ = _run(capsys, ["cosim", cfg, "--out", str(tmp_path / "o")])
    assert code == 0
    fmus = json.load(open(tmp_path / "o" / "summary.json"))["fmus"]
    assert fmus["plant"] == third_party and fmus["controller"].endswith(f"controller_example2{RT}.fmu")


# ----------------------------------------------------------------------------- rule 3: nothing lost (cosim)

def test_a_failed_cosim_run_never_replaces_a_good_result(fmu_dir, tmp_path, capsys):
    out = str(tmp_path / "R")
    assert _run(capsys, ["cosim", "example3", "--T", "1e-3", "--stop", "1", "--fmus", fmu_dir, "--out", out])[0] == 0
    good = {n: open(os.path.join(out, n), "rb").read() for n in os.listdir(out)}
    assert {"cosim.csv", "summary.json", "tracking.png", "control.png", "theta_hat.png", "estimates.png"} <= set(good)
    # bad input: refused before running, nothing written
    assert _run(capsys, ["cosim", "example3", "--epsilon=-1", "--fmus", fmu_dir, "--out", out])[0] == 2
    assert sorted(os.listdir(out)) == sorted(good)
    # a run that fails (forward Euler beyond its limit): exit 1, partial results under *_failed names
    code, out_text, _ = _run(capsys, ["cosim", "example3", "--epsilon", "0.01", "--T", "0.01", "--stop", "6",
                                      "--fmus", fmu_dir, "--out", out])
    assert code == 1 and "wrote cosim_failed.csv, summary_failed.json" in out_text
    for name, data in good.items():
        assert open(os.path.join(out, name), "rb").read() == data, name
    failed = json.load(open(os.path.join(out, "summary_failed.json")))
    assert failed["status"] == "failed" and len(_rows(os.path.join(out, "cosim_failed.csv"))) > 500
    assert os.path.getsize(os.path.join(out, "tracking_failed.png")) > 1000
    assert not [n for n in os.listdir(out) if ".tmp" in n]            # no temporary file left behind


def test_atomic_write_keeps_the_old_file_when_writing_fails(tmp_path):
    from hgadapt._files import atomic_path
    target = tmp_path / "x.json"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(str(target)) as tmp:
            open(tmp, "w").write("half")
            raise RuntimeError
    assert target.read_text() == "old" and os.listdir(tmp_path) == ["x.json"]


# ----------------------------------------------------------------------------- rule 5: long work

def test_cosim_shows_progress_on_a_terminal_only(fmu_dir, tmp_path, capsys, monkeypatch):
    import io

    import hgadapt.cli as cli

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    argv = ["cosim", "example3", "--T", "1e-3", "--stop", "2", "--fmus", fmu_dir, "--out", str(tmp_path / "o")]
    assert main(argv) == 0
    assert "step" not in capsys.readouterr().err          # not a terminal: no bar
    term = Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    monkeypatch.setattr(cli, "PROGRESS_AFTER", 0.0)
    assert main(argv) == 0
    assert "cosim:" in term.getvalue() and "step" in term.getvalue()


def test_state_feedback_benchmark_is_bounded_in_time(monkeypatch):
    import hgadapt.cosim.metrics as cl
    t0 = time.monotonic()
    assert cl.state_feedback_solution("example3", 1e308, {}, 10.0, time_limit=1.0) is None   # hung before
    assert time.monotonic() - t0 < 15


# ----------------------------------------------------------------------------- rule 2/3/10: sweeps

def _sweep(fmu_dir, out, *extra):
    return ["sweep", "example3", "--epsilon", "0.05", "--T", "2e-3", "--stop", "2", "--transient", "1",
            "--metric", "rms_e", "--workers", "1", "--no-progress", "--fmus", fmu_dir, "--out", str(out)] + list(extra)


SWEEP_BAD_INPUT = [
    (["--metric", "bogus"], "--metric 'bogus': choose one of rms_e"),
    (["--tolerance", "nan"], "--tolerance nan: must be a finite number"),
    (["--tolerance", "-1"], "--tolerance -1: must be a finite number >= 0"),
    (["--delay", "1.5"], "--delay '1.5': '1.5': a delay is a whole number of steps"),
    (["--delay", "0,x"], "--delay '0,x': 'x': a delay is a whole number of steps"),
    (["--epsilon", "0.05,1e308"], "--epsilon 1e+308: epsilon = 1e+308 is refused"),
    (["--noise", "nan"], "every value must be finite and >= 0"),
    (["--param", "bogus=1,2"], f"--param bogus: plant_example3{RT}.fmu has no parameter 'bogus'"),
    (["--max-saturated", "2"], "--max-saturated 2.0: must be a fraction in [0, 1]"),
    (["--workers", "0"], "--workers 0: must be >= 1"),
    (["--stop", "1e7"], "--T/--alpha and --stop: stop / T = 5e+09 steps: at most 1,000,000 steps per run"),
    (["--y0", "-0.5,inf"], "--y0 [-0.5, inf]: every value must be finite"),     # a list starting with a minus
    (["--scheduler", "tcp://127.0.0.1:9", "--scheduler-timeout", "1"],
     "--scheduler tcp://127.0.0.1:9: cannot reach it within 1 s"),
]


@pytest.mark.parametrize("args, message", SWEEP_BAD_INPUT, ids=[a[0] for a, _ in SWEEP_BAD_INPUT])
def test_sweep_bad_input_is_refused_before_running(fmu_dir, tmp_path, capsys, args, message):
    code, _, err = _run(capsys, _sweep(fmu_dir, tmp_path / "s", *args))
    assert code == 2 and message in err
    assert not (tmp_path / "s" / "runs.csv").exists() or not _rows(tmp_path / "s" / "runs.csv")


def test_sweep_stop_not_a_whole_number_of_T_says_what_is_used(fmu_dir, tmp_path, capsys):
    argv = ["sweep", "--T", "3e-3", "--stop", "10", "--fmus", fmu_dir, "--out", str(tmp_path / "s")]
    _, _, err = _run(capsys, argv + ["--param", "bogus=1"])          # (then refused: no run is needed here)
    assert "note: stop = 10 is not a whole number of T = 0.003: running 3333 steps, to t = 9.999" in err
    _, _, err = _run(capsys, argv[:2] + ["3e-3,7e-3"] + argv[3:] + ["--param", "bogus=1"])
    assert "not a whole number of T for 2 sampling periods: each run stops at the nearest whole step" in err


def test_sweep_in_which_every_run_failed_exits_1_and_rows_keep_the_fmus_reason(fmu_dir, tmp_path, capsys):
    # T / epsilon = 1, beyond the forward-Euler limit 1/3: the plant's state turns non-finite at t = 5.66 s
    code, out, err = _run(capsys, ["sweep", "example3", "--epsilon", "0.01", "--T", "0.01", "--stop", "6",
                                   "--transient", "3", "--workers", "1", "--no-progress", "--fmus", fmu_dir,
                                   "--out", str(tmp_path / "s")])
    assert code == 1 and "every run failed" in err
    assert "1 runs in" in out and "1 failed (stopped early), 0 diverged" in out
    row, = _rows(tmp_path / "s" / "runs.csv")
    assert row["status"] == "failed" and "plant at t = 5.66" in row["error"]
    assert "plant logged:" in row["error"] and "non-finite" in row["error"].split("plant logged:")[1]


def test_a_run_that_failed_before_it_measured_anything_is_not_diverged(fmu_dir, tmp_path, capsys):
    """Issue 18: failed is not diverged.  The plant refuses internal_step = -1 at initialization: that run
    carries diverged empty and is left out of the windows and the limit, counted apart."""
    out = tmp_path / "s"
    code, text, _ = _run(capsys, _sweep(fmu_dir, out, "--param", "internal_step=1e-3,-1"))
    assert code == 0                                            # one run of two failed: not every run
    rows = {r["param_internal_step"]: r for r in _rows(out / "runs.csv")}
    bad, good = rows["-1.0"], rows["0.001"]
    assert bad["status"] == "failed" and bad["diverged"] == "" and "internal_step = -1.0 is refused" in bad["error"]
    assert good["status"] == "ok" and good["diverged"] == "False"
    summary = json.load(open(out / "summary.json"))
    c = summary["counts"]
    assert {k: c[k] for k in ("runs", "failed", "not_measured", "diverged")} == {"runs": 2, "failed": 1,
                                                                              "not_measured": 1, "diverged": 0}
    assert c["missed"] + c["passed"] == 1                       # the good run: met the criterion or missed it
    lim = {m["group"]["param_internal_step"]: m for m in summary["measured_limit"]}
    assert lim[-1.0]["smallest_diverged_ratio"] is None and lim[-1.0]["not_measured"] == 1
    assert lim[-1.0]["limit_consistent"] is None                # cannot tell, never "does not bracket r*"
    assert "1 failed (stopped early; 1 before measuring anything, left out of the windows" in text
    assert "smallest diverged none: cannot tell (1 failed run left out)" in text


def test_a_sweep_folder_holds_one_sweep(fmu_dir, tmp_path, capsys):
    out = tmp_path / "s"
    assert _run(capsys, _sweep(fmu_dir, out, "--param", "theta=1.0"))[0] == 0
    before = (out / "runs.csv").read_bytes()
    # another specification into the same folder: refused, the difference named, nothing appended
    code, _, err = _run(capsys, _sweep(fmu_dir, out))
    assert code == 2 and f"--out {out} holds another sweep (params: {{'theta': [1.0]}} there, {{}} now)" in err
    code, _, err = _run(capsys, _sweep(fmu_dir, out, "--param", "theta=1.0", "--stop", "3"))
    assert code == 2 and "stop: 2.0 there, 3.0 now" in err
    assert (out / "runs.csv").read_bytes() == before
    # the same runs judged by another tolerance: allowed, nothing rerun, the summary recomputed
    code, text, _ = _run(capsys, _sweep(fmu_dir, out, "--param", "theta=1.0", "--tolerance", "1e-9"))
    assert code == 0 and "0 met the criterion" in text and (out / "runs.csv").read_bytes() == before
    # a row cut short by a kill is dropped and its run redone
    rows = _rows(out / "runs.csv")
    with open(out / "runs.csv", "a") as fh:
        fh.write(rows[0]["run_id"][:6])
    assert _run(capsys, _sweep(fmu_dir, out, "--param", "theta=1.0"))[0] == 0
    assert len(_rows(out / "runs.csv")) == 1


def test_a_runs_csv_hgadapt_did_not_write_is_never_touched(fmu_dir, tmp_path, capsys):
    out = tmp_path / "s"
    out.mkdir()
    (out / "runs.csv").write_text("a,b\n1,2\n")
    code, _, err = _run(capsys, _sweep(fmu_dir, out))
    assert code == 2 and "its runs.csv was not written by this version of hgadapt sweep" in err
    assert (out / "runs.csv").read_text() == "a,b\n1,2\n" and not (out / "sweep.json").exists()


def _spec(**kw):
    from hgadapt.cosim.sweep import SweepSpec
    # rms_e: these rows carry it (the default metric, rms_e_excess, needs the state-feedback benchmark too)
    return SweepSpec("example3", **dict({"epsilon": [0.01, 0.02], "T": [1e-3], "tolerance": 0.01, "metric": "rms_e"},
                                        **kw))


def _row(eps, T, status="ok", diverged=False, rms=0.001, sat=0.0):
    return {"run_id": f"{eps}-{T}", "epsilon": eps, "T": T, "alpha": T / eps, "method": "forward_euler",
            "noise": 0.0, "delay": 0, "y0": 0.0, "status": status, "diverged": diverged, "rms_e": rms,
            "saturated_fraction": sat}


def test_summary_counts_failed_and_diverged_runs_separately():
    from hgadapt.cosim.sweep import summarize
    rows = [_row(0.01, 1e-3, "failed", True, None, None), _row(0.02, 1e-3, diverged=True, rms=3.2),
            _row(0.03, 1e-3, diverged=True, rms=2.0), _row(0.04, 1e-3, diverged=True), _row(0.05, 1e-3)]
    s = summarize(rows, _spec(epsilon=[0.01, 0.02, 0.03, 0.04, 0.05]))
    assert s["counts"] == {"runs": 5, "failed": 1, "not_measured": 0, "diverged": 3, "missed": 0,
                           "passed": 1}                                                     # it blew up midway
    assert {k: s["groups"][0][k] for k in ("runs", "failed", "not_measured", "diverged", "missed", "passed")} == \
        s["counts"]


def test_saturated_limit_cycle_is_diverged_and_saturation_fails_the_criterion():
    import numpy as np

    from hgadapt.cosim.metrics import loop_metrics
    from hgadapt.result import Result
    t = np.arange(0, 10, 1e-2)
    cols = {"time": t, "y": 0.5 * np.sin(t), "yr": np.zeros_like(t), "e": 0.5 * np.sin(t), "u": np.ones_like(t),
            "v": np.ones_like(t), "theta_hat_1": np.zeros_like(t), "v_saturated": np.ones_like(t, dtype=bool)}
    m = loop_metrics(Result.from_columns(cols, {}), [0.0], 1e-2, 4.0)
    assert m["saturated_fraction"] == 1.0 and m["diverged"] is True      # |e| is small: only saturation says it
    cols["v_saturated"] = t < 4.0                                        # saturated during the transient only
    m = loop_metrics(Result.from_columns(cols, {}), [0.0], 1e-2, 4.0)
    assert m["saturated_fraction"] == 0.0 and m["diverged"] is False
    # a run saturated 76 % of the time after the transient does not meet the criterion, whatever its rms
    from hgadapt.cosim.sweep import summarize
    rows = [_row(0.01, 1e-3, sat=0.76), _row(0.02, 1e-3, sat=0.005)]
    assert summarize(rows, _spec())["groups"][0]["eps_window_by_T"]["0.001"]["eps_ok"] == [0.02]
    assert summarize(rows, _spec(max_saturated=0.8))["groups"][0]["eps_window_by_T"]["0.001"]["eps_ok"] == [0.01, 0.02]


def test_alpha_sweep_is_summarised_by_alpha():
    from hgadapt.cosim.sweep import summarize
    rows = [_row(0.01, 5e-4), _row(0.02, 1e-3), _row(0.01, 1e-3, diverged=True), _row(0.02, 2e-3)]
    g = summarize(rows, _spec(T=None, alpha=[0.05, 0.1]))["groups"][0]
    assert g["eps_window_by_alpha"]["0.05"]["eps_ok"] == [0.01, 0.02]
    assert g["eps_window_by_alpha"]["0.1"]["eps_ok"] == [0.02]
    assert g["largest_alpha_by_eps"] == {"0.01": 0.05, "0.02": 0.1}


# ----------------------------------------------------------------------------- rule 4: no orphans

def _children(pid):
    kids = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as fh:
                    fields = fh.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                kids.append(int(entry))
    return kids


def _running_an_fmu(pid):
    """The process has an FMU's shared library loaded (a worker inside a run)."""
    try:
        with open(f"/proc/{pid}/maps") as fh:
            return "binaries/linux64" in fh.read()
    except OSError:
        return False


def _alive(pid):
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _wait_for(what, condition, proc, seconds):
    """Poll ``condition`` every 0.1 s for at most ``seconds`` (a bounded wait that holds under load); fail naming
    ``what`` if the process ended first or the time ran out."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if condition():
            return
        if proc.poll() is not None:
            break
        time.sleep(0.1)
    raise AssertionError(f"{what} (exit status {proc.poll()})")


#: The environment of a command whose runs must last: the Python stepping loop (about 4 us a step; the C
#: loop runs 1,000,000 steps in well under a second, which a poll every 0.1 s may miss on an idle machine).
SLOW_LOOP = dict(os.environ, HGADAPT_LOOP="python")


def _interrupt_when(proc, what, condition, seconds, settle=0.0, before=None, signals=1):
    """Wait (bounded) until ``condition``, call ``before``, send SIGINT to the process group after ``settle``
    seconds (``signals`` times, 0.3 s apart), and return its standard error; on a failed wait, leave nothing
    behind."""
    try:
        _wait_for(what, condition, proc, seconds)
        if before is not None:
            before()
        time.sleep(settle)
        for k in range(signals):
            if k:
                time.sleep(0.3)
            os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    return err


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL], ids=["SIGINT", "SIGTERM", "SIGKILL"])
def test_killing_a_sweep_leaves_no_worker_alive(fmu_dir, tmp_path, sig):
    out = tmp_path / "s"
    # 1,000,000 steps a run (the most a run may take) in the Python loop: each lasts seconds even on an idle machine, so the
    # signal comes while the workers are inside their runs, however slowly the machine reaches that point
    argv = ["sweep", "example3", "--epsilon", "0.01,0.02,0.03,0.04,0.05,0.06", "--T", "1e-4", "--stop", "100",
            "--workers", "2", "--no-progress", "--fmus", fmu_dir, "--out", str(out)]
    proc = subprocess.Popen([sys.executable, "-m", "hgadapt.cli"] + argv, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True, env=SLOW_LOOP)
    try:
        # ready: both workers inside a run (an FMU's library loaded); bounded, and failing if the sweep ended
        _wait_for("the workers did not start", lambda: sum(map(_running_an_fmu, _children(proc.pid))) >= 2,
                  proc, 180)
        kids = _children(proc.pid)                   # the 2 workers, inside a run, and the resource tracker
        assert len(kids) >= 3 and sum(map(_running_an_fmu, kids)) == 2, "the workers did not start"
        if sig == signal.SIGINT:
            os.killpg(proc.pid, sig)              # Ctrl-C reaches the whole foreground process group
        else:
            os.kill(proc.pid, sig)
        out_text, err = proc.communicate(timeout=120)    # returns only when nobody holds the output pipes any more
    finally:
        if proc.poll() is None:                       # a failed wait: leave nothing behind
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    deadline = time.monotonic() + 30
    while any(_alive(k) for k in kids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [k for k in kids if _alive(k)]
    if sig != signal.SIGKILL:
        assert proc.returncode == 130 and "Traceback" not in err, err
        lines = [ln for ln in err.splitlines() if ln.strip()]
        done = len(_rows(out / "runs.csv"))
        assert len(lines) == 1 and lines[0].startswith(f"interrupted: {done} of 6 runs are in"), err
        assert done < 6 and f"resume with: hgadapt {' '.join(argv)}" in lines[0]


@pytest.mark.parametrize("phase", ["design", "runs", "figures"])
def test_sigint_exits_130_in_every_phase_of_a_sweep(fmu_dir, tmp_path, phase):
    """Issue 18: Ctrl-C while the loop is designed and checked, while the runs run, and while the figures are
    drawn: exit 130 and one line naming what is kept and the command that resumes."""
    out = tmp_path / "s"
    runs, env = 2, None
    argv = ["sweep", "example3", "--epsilon", "0.02,0.05", "--T", "2e-3", "--stop", "2", "--transient", "1",
            "--workers", "2", "--no-progress", "--fmus", fmu_dir, "--out", str(out)]
    if phase == "runs":
        # The runs phase must last long enough to be caught: 40 runs of 20,000 steps in the Python stepping
        # loop (about 0.1 s each; the C loop would finish them all within a few polls).
        runs, env = 40, SLOW_LOOP
        argv[2:8] = ["--epsilon", "0.01:0.05:40", "--T", "2e-4", "--stop", "4"]
    proc = subprocess.Popen([sys.executable, "-m", "hgadapt.cli"] + argv, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True, env=env)
    if phase == "design":             # the folder is prepared (sweep.json) before the workers start
        err = _interrupt_when(proc, "the sweep did not start", lambda: (out / "sweep.json").exists(), 120)
    elif phase == "runs":
        err = _interrupt_when(proc, "the workers did not start",
                              lambda: any(map(_running_an_fmu, _children(proc.pid))), 120)
    else:                             # the summary is written before the figures, which take seconds to draw
        err = _interrupt_when(proc, "the sweep did not reach its summary", lambda: (out / "summary.json").exists(),
                              180)
    assert proc.returncode == 130 and "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    done = len(_rows(out / "runs.csv")) if (out / "runs.csv").exists() else 0
    assert len(lines) == 1 and lines[0].startswith(f"interrupted: {done} of {runs} runs are in"), err
    if phase == "figures":
        assert done == 2
    if phase == "runs":
        assert done < runs                           # interrupted while runs were still to do


@pytest.mark.parametrize("runtime", ["native", "python"])
def test_sigint_in_the_middle_of_a_cosim_exits_130(fmu_dir, tmp_path, runtime):
    """Issue 18: the FMUs run in this process; an interrupt that lands in a Python FMU's code (which pythonfmu's
    C side turns into a status) or in fmpy's logger callback (ctypes ignores it) still ends with 130."""
    argv = ["cosim", "example3", "--T", "1e-4", "--stop", "100", "--runtime", runtime, "--fmus", fmu_dir,
            "--no-progress", "--out", str(tmp_path / "c")]
    proc = subprocess.Popen([sys.executable, "-m", "hgadapt.cli"] + argv, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True, env=SLOW_LOOP)
    # inside the run: 1,000,000 steps of the Python loop take far longer than the second waited
    err = _interrupt_when(proc, "the FMUs did not load", lambda: _running_an_fmu(proc.pid), 180, settle=1.0)
    assert proc.returncode == 130 and "Traceback" not in err, err
    # what was recorded up to the interrupt is written, under names that never replace a finished run's
    last = re.fullmatch(r"interrupted: (\d+) steps recorded, up to t = (\S+)", err.strip().splitlines()[-1])
    assert last, err
    steps = int(last.group(1))
    assert sorted(os.listdir(tmp_path / "c")) == ["cosim_interrupted.csv", "summary_interrupted.json"]
    summary = json.loads((tmp_path / "c" / "summary_interrupted.json").read_text())
    assert summary["status"] == "interrupted" and summary["report"]["steps"] == steps > 0
    time_col = np.loadtxt(tmp_path / "c" / "cosim_interrupted.csv", delimiter=",", skiprows=1, usecols=0)
    assert len(time_col) == steps + 1
    np.testing.assert_allclose(time_col, np.arange(steps + 1) * 1e-4, rtol=0, atol=1e-9)
    assert abs(time_col[-1] - float(last.group(2))) < 1e-5


@pytest.mark.parametrize("signals", [1, 2])
def test_an_interrupt_while_a_finished_cosim_writes_its_results(fmu_dir, tmp_path, signals):
    """The run has finished and its CSV is being written: one interrupt lets the CSV and the summary be
    finished (whole) and leaves out the PNGs; a second one stops at once and leaves nothing half written.
    Both exit 130."""
    out = tmp_path / "c"
    argv = ["cosim", "example3", "--T", "1e-4", "--stop", "30", "--runtime", "native", "--fmus", fmu_dir,
            "--no-progress", "--out", str(out)]
    proc = subprocess.Popen([sys.executable, "-m", "hgadapt.cli"] + argv, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    err = _interrupt_when(proc, "the CSV was not being written",
                          lambda: out.is_dir() and any(n.endswith(".tmp.csv") for n in os.listdir(out)), 180,
                          signals=signals)
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert "finishing cosim.csv and summary.json first" in err, err
    if signals == 1:
        assert sorted(os.listdir(out)) == ["cosim.csv", "summary.json"], os.listdir(out)
        assert json.loads((out / "summary.json").read_text())["report"]["steps"] == 300000
        with open(out / "cosim.csv") as fh:
            assert sum(1 for _ in fh) == 300002                   # the header and every row
        assert err.strip().splitlines()[-1].startswith("interrupted after the run had finished"), err
    else:
        assert os.listdir(out) == [], os.listdir(out)            # no half-written file left behind
        assert err.strip().splitlines()[-1] == "hgadapt: interrupted", err


@pytest.mark.parametrize("argv", [["limits", "example3", "--no-progres"], ["sweep", "example3", "stray"],
                                  ["design", "example3", "--epsilon", "0.01", "--bogus", "1"]])
def test_an_unknown_argument_names_the_command_whose_help_lists_the_options(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"hgadapt {argv[0]}: error: unrecognized arguments: ")
    assert err[0].endswith(f"(see hgadapt {argv[0]} --help)"), err


def test_sigint_in_the_middle_of_limits_exits_130_and_leaves_no_worker(fmu_dir, tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "hgadapt.cli", "limits", "example3", "--fmus", fmu_dir, "--out",
                             str(tmp_path / "l")], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    kids = []
    err = _interrupt_when(proc, "the workers did not start", lambda: any(map(_running_an_fmu, _children(proc.pid))),
                          180, before=lambda: kids.extend(_children(proc.pid)))
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert err.strip().splitlines()[-1] == "hgadapt: interrupted", err
    deadline = time.monotonic() + 30
    while any(_alive(k) for k in kids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [k for k in kids if _alive(k)]


# ----------------------------------------------------------------------------- rule 11: small ones

def test_from_hgadapt_import_design_stays_the_function():
    code = ("from hgadapt import get_example, simulate\n"
            "get_example('example3').design(search=False)\n"
            "import hgadapt.cosim.closed_loop\n"
            "from hgadapt import design, simulate as sim2\n"
            "assert callable(design) and design.__name__ == 'design', design\n"
            "assert callable(sim2) and sim2 is simulate, sim2\n"
            "from hgadapt.design import Design\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


def test_setuptools_build_tree_is_not_the_fmu_folder():
    """pip install . must not leave build/lib and build/bdist.* in build/ (checked by hand with a scratch venv)."""
    res = subprocess.run([sys.executable, "-c",
                          "from setuptools.dist import Distribution\n"
                          "d = Distribution(); d.parse_config_files()\n"
                          "b = d.get_command_obj('build'); b.ensure_finalized()\n"
                          "w = d.get_command_obj('bdist'); w.ensure_finalized()\n"
                          "print(b.build_base); print(b.build_lib); print(w.bdist_base)"],
                         cwd=REPO, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    for path in res.stdout.split():
        assert not os.path.normpath(path).split(os.sep)[0] == "build", path
