"""``hgadapt check``, the FMUs' reference results (FMI Cross-Check files) and ``hgadapt.testing`` (issue 19).

- A checks file with one requirement that holds and one that does not: exit 1, the JUnit XML
  parses, two testcases, one failure whose message holds the measured value and the bound.
- Every FMU's reference files follow the Cross-Check rules, read back with fmpy's readers and
  replay bit-identically through the FMU (same runtime, this machine): controller, plant and
  reference of Examples 1-3, the worked user design and a plant of our own making whose
  reference switches between communication points (tests/plants/square_wave.py).
- A controller rebuilt with another epsilon fails its regression check against the first
  build's files; the native FMUs pass against the pythonfmu FMUs' files within the
  tolerance, and the other way round.
- A check whose run fails is a failed testcase with the run's reason, and the others still
  run; sweep and limits requirements, an untestable verdict failing its check.
- The five-line pytest examples of docs/ci.md pass and fail as the page says.
"""

import json
import os
import re
import shutil
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from hgadapt.cli import main
from hgadapt.cross_check import MAX_BYTES, fmu_interface, reference_files
from hgadapt.cosim.regression import regression
from hgadapt.errors import HgadaptError

from conftest import REPO

OWN_PLANT = os.path.join(REPO, "tests", "plants", "square_wave.py")


def _checks(tmp_path, fmu_dir, text, runtime="python"):
    path = tmp_path / "CHECKS.toml"
    path.write_text(f'target = "example3"\nfmu_dir = "{fmu_dir}"\nruntime = "{runtime}"\n' + textwrap.dedent(text))
    return path


def _junit(path):
    suite = ET.parse(path).getroot().find("testsuite")
    return {tc.get("name"): tc for tc in suite.findall("testcase")}, suite


# ------------------------------------------------------------------------- the headline check
def test_one_requirement_holds_one_does_not(tmp_path, fmu_dir, capsys, monkeypatch):
    summary = tmp_path / "step_summary.md"
    summary.write_text("earlier step\n")
    monkeypatch.setenv("GITHUB_STEP_SUMMARY", str(summary))
    path = _checks(tmp_path, fmu_dir, """
        [checks.tracks]
        kind = "cosim"
        T = 1e-3
        stop = 6
        y0 = 0.45
        max = { rms_e = 0.5, peak_u = 100 }

        [checks.tight]
        kind = "cosim"
        T = 1e-3
        stop = 6
        y0 = 0.45
        max = { rms_e = 1e-4 }
    """)
    code = main(["check", str(path), "--junit", str(tmp_path / "reports" / "junit.xml"), "--out", str(tmp_path / "out")])
    printed = capsys.readouterr().out
    assert code == 1, printed
    cases, suite = _junit(tmp_path / "reports" / "junit.xml")
    assert sorted(cases) == ["tight", "tracks"] and suite.get("tests") == "2" and suite.get("failures") == "1"
    assert cases["tracks"].find("failure") is None
    failure = cases["tight"].find("failure")
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    measured = next(c for c in report["checks"] if c["name"] == "tight")["measured"]["rms_e"]
    assert 1e-4 < measured < 0.5
    assert failure.get("message") == f"rms_e = {measured:.4g} > max 0.0001"
    # the one printed line: check, metric, measured value, bound
    assert f"FAIL tight: rms_e = {measured:.4g} > max 0.0001" in printed.splitlines()
    assert "pass tracks (cosim" in printed
    # the run's folder, as a property and as an attachment
    folder = str(tmp_path / "out" / "tight")
    assert f"[[ATTACHMENT|{folder}]]" in cases["tight"].find("system-out").text
    assert {p.get("name"): p.get("value") for p in cases["tight"].iter("property")}["folder"] == folder
    assert os.path.isfile(os.path.join(folder, "cosim.csv")) and os.path.isfile(os.path.join(folder, "summary.json"))
    # Markdown: in --out, and appended to $GITHUB_STEP_SUMMARY
    table = (tmp_path / "out" / "summary.md").read_text()
    assert "| tight | cosim | **FAILED** |" in table and "| tracks | cosim | passed |" in table
    assert summary.read_text() == "earlier step\n" + table + "\n"
    # the checks run again into the same --out (their folders replaced)
    assert main(["check", str(path), "--out", str(tmp_path / "out")]) == 1


def test_a_check_whose_run_fails_is_a_failure_with_the_reason_and_the_rest_still_run(tmp_path, fmu_dir, capsys):
    # Example 3's plant has xi1' = xi2 + theta xi1^2: from y0 = 5 it escapes to infinity in about 0.2 s
    path = _checks(tmp_path, fmu_dir, """
        [checks.escapes]
        kind = "cosim"
        T = 1e-3
        stop = 2
        y0 = 5.0
        max = { rms_e = 1e9 }

        [checks.after]
        kind = "cosim"
        T = 1e-3
        stop = 2
        max = { rms_e = 1 }
    """)
    code = main(["check", str(path), "--junit", str(tmp_path / "j.xml"), "--out", str(tmp_path / "out")])
    printed = capsys.readouterr().out
    assert code == 1
    cases, _ = _junit(tmp_path / "j.xml")
    failure = cases["escapes"].find("failure")
    assert failure.get("type") == "run failed"
    assert failure.get("message").startswith("the run failed: plant at t = ") and "non-finite" in failure.get("message")
    assert cases["after"].find("failure") is None and "pass after" in printed
    assert os.path.isfile(tmp_path / "out" / "escapes" / "cosim_failed.csv")      # the partial result is kept


def test_a_check_that_cannot_run_as_written_is_an_error_and_the_rest_still_run(tmp_path, fmu_dir, capsys):
    path = _checks(tmp_path, fmu_dir, """
        [checks.typo]
        kind = "cosim"
        T = 1e-3
        stop = 1
        plant = { thetaa = 2.0 }
        max = { rms_e = 1 }

        [checks.after]
        kind = "cosim"
        T = 1e-3
        stop = 1
        max = { rms_e = 1 }
    """)
    code = main(["check", str(path), "--junit", str(tmp_path / "j.xml"), "--out", str(tmp_path / "out")])
    printed = capsys.readouterr().out
    assert code == 2
    cases, suite = _junit(tmp_path / "j.xml")
    error = cases["typo"].find("error")
    assert suite.get("errors") == "1" and error.get("type") == "bad input" and "thetaa" in error.get("message")
    assert [ln for ln in printed.splitlines() if ln.startswith("ERROR typo: bad input: ")]
    assert "pass after" in printed


# ------------------------------------------------------------------------- reference results
CASES = [(t, k) for t in ("example1", "example2", "example3", "pendulum") for k in ("controller", "plant", "reference")]


@pytest.mark.parametrize("target, kind", CASES)
def test_reference_files_follow_the_cross_check_rules_and_replay_bit_identically(built, target, kind):
    from fmpy import read_model_description
    from fmpy.util import read_csv, read_ref_opt_file
    fmu = built[target][kind]["path"]
    files = reference_files(fmu)
    assert built[target][kind]["reference_files"] == [f for f in (files["in"], files["ref"], files["opt"])
                                                      if kind != "reference" or f != files["in"]]
    md = read_model_description(fmu)
    inputs = [v.name for v in md.modelVariables if v.causality == "input"]
    outputs = [v.name for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    assert (inputs, outputs) == fmu_interface(fmu)
    opts = read_ref_opt_file(files["opt"])
    ref = read_csv(files["ref"], variable_names=outputs)      # fmpy checks every column is an output
    assert list(ref.dtype.names) == ["time"] + outputs
    assert ref["time"][0] == opts["StartTime"] == 0.0 and ref["time"][-1] == opts["StopTime"]
    assert opts["StepSize"] == float(md.defaultExperiment.stepSize)
    assert np.array_equal(np.diff(ref["time"]), np.diff(np.arange(len(ref)) * opts["StepSize"]))
    if inputs:
        inp = read_csv(files["in"], variable_names=inputs)
        assert list(inp.dtype.names) == ["time"] + inputs and np.array_equal(inp["time"], ref["time"])
    else:
        assert not os.path.exists(files["in"])
    for f in files.values():
        if os.path.exists(f):
            assert os.path.getsize(f) <= MAX_BYTES
            assert open(f).readline().startswith('"time"') or f.endswith(".opt")
    rep = regression(fmu, rel_tol=0.0)           # a tube of width zero: bit for bit
    assert rep["passed"] and rep["identical"], rep["message"]
    assert rep["rows"] == len(ref) > 100


def test_the_reference_run_is_the_in_process_sampled_loop(built):
    """The controller's inputs are the closed loop of hgadapt.sampled.simulate_sampled, bit for bit."""
    from fmpy.util import read_csv
    from hgadapt.sampled import simulate_sampled
    from hgadapt.staging import Prepared
    prep = Prepared("example3")
    inp = read_csv(reference_files(built["example3"]["controller"]["path"])["in"])
    T = prep.payload["controller"]["default_step"]
    ex = prep.example
    sim = simulate_sampled(prep.design, ex.physical, ex.theta, ex.reference, T=T, t_end=(len(inp) - 1) * T,
                           y0=0.0, substeps=1)
    assert np.array_equal(sim["y"], inp["y"]) and np.array_equal(sim["yr"], inp["yr"])


def test_native_fmus_pass_against_the_python_fmus_files_and_the_other_way_round(built, fmu_dir):
    from hgadapt.cosim.provision import ensure_fmus
    native = ensure_fmus("example3", fmu_dir, "native")
    for kind in ("controller", "plant", "reference"):
        py = built["example3"][kind]["path"]
        a = regression(native[kind], files=py)
        b = regression(py, files=native[kind])
        assert a["passed"] and b["passed"], (a["message"], b["message"])
        assert not a["failed_run"] and a["rows"] == b["rows"] > 100
        # the files come from the specification, whichever runtime the FMU has
        assert open(reference_files(py)["ref"]).read() == open(reference_files(native[kind])["ref"]).read()


def test_our_own_plant_with_a_reference_switching_between_steps(tmp_path):
    from hgadapt.build import build_target
    from hgadapt.targets import load_example
    ex = load_example(OWN_PLANT)
    for runtime in ("python", "native"):
        for r in build_target(OWN_PLANT, tmp_path, runtime=runtime, validate=False):
            rep = regression(r["path"])
            assert rep["passed"], (r["path"], rep["message"])
            if runtime == "python":
                assert rep["identical"], (r["path"], rep["message"])
    from fmpy.util import read_ref_opt_file
    opts = read_ref_opt_file(reference_files(tmp_path / "reference_user_square_wave.fmu")["opt"])
    switches = ex.reference.breakpoints(0.0, opts["StopTime"])
    assert switches and all(abs(s / opts["StepSize"] - round(s / opts["StepSize"])) > 0.1 for s in switches)


def test_a_controller_rebuilt_with_another_epsilon_fails_its_regression_check(built, tmp_path, capsys):
    from hgadapt.build import build_target
    first = built["example3"]["controller"]["path"]
    (r,) = build_target("example3", tmp_path, kinds=["controller"], design_overrides={"epsilon": 0.02},
                        runtime="python", validate=False)
    rep = regression(r["path"], files=first)
    assert not rep["passed"] and not rep["failed_run"]
    bad = {n for n, s in rep["signals"].items() if s["max_deviation"] > s["tube"]}
    assert {"e_hat_2", "e_hat_3"} <= bad
    # through the command line: against its own files it passes, against the first build's it fails
    assert main(["check", "--fmu", r["path"], "--out", str(tmp_path / "own")]) == 0
    capsys.readouterr()
    path = tmp_path / "CHECKS.toml"
    path.write_text(f'[checks.epsilon_changed]\nkind = "regression"\nfmu = "{r["path"]}"\n'
                    f'files = "{first[:-4]}"\n')
    assert main(["check", str(path), "--junit", str(tmp_path / "j.xml"), "--out", str(tmp_path / "out")]) == 1
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("FAIL epsilon_changed: ")]
    assert lines and all(re.search(r"deviates by \S+ at t = \S+ s > tube \S+ \(RelTol 1e-06", ln) for ln in lines)
    msg = _junit(tmp_path / "j.xml")[0]["epsilon_changed"].find("failure").get("message")
    assert "deviates by" in msg and "> tube" in msg


def test_a_reference_that_compares_no_output_is_refused_not_passed(built, tmp_path, capsys):
    """A check that compares no signal shows nothing: a reference of time alone (what FMI 3.0 builds wrote
    before fmu_interface read FMI 3.0), or of another FMU's outputs, is bad input naming the fix (exit 2)."""
    from hgadapt.cosim.regression import compare
    from fmpy.util import read_csv
    src = built["example3"]["reference"]["path"]
    fmu = str(tmp_path / "r.fmu")
    shutil.copyfile(src, fmu)
    mine, theirs = reference_files(fmu), reference_files(src)
    shutil.copyfile(theirs["opt"], mine["opt"])
    rows = open(theirs["ref"]).read().splitlines()
    with open(mine["ref"], "w") as fh:                      # the time column alone
        fh.write("\n".join(['"time"'] + [r.split(",")[0] for r in rows[1:]]) + "\n")
    assert main(["check", "--fmu", fmu, "--out", str(tmp_path / "c1")]) == 2
    err = capsys.readouterr().err
    assert "holds no output column (only time)" in err and "cannot pass" in err and "rebuild" in err, err
    with pytest.raises(HgadaptError, match="holds no output column"):
        regression(fmu)
    assert compare(read_csv(mine["ref"]), read_csv(mine["ref"]), 1e-6)["passed"] is False
    # the plant's files beside the reference FMU: no column is one of its outputs
    plant = reference_files(built["example3"]["plant"]["path"])
    shutil.copyfile(plant["ref"], mine["ref"])
    assert main(["check", "--fmu", fmu, "--out", str(tmp_path / "c2")]) == 2
    err = capsys.readouterr().err
    assert "no column names an output of r.fmu (whose outputs are yr," in err and "another FMU's" in err, err
    # one foreign column among the FMU's own: named
    with open(mine["ref"], "w") as fh:
        fh.write("\n".join([rows[0].replace('"yr_d1"', '"zz"')] + rows[1:]) + "\n")
    with pytest.raises(HgadaptError, match="the column.s. zz name no output of r.fmu"):
        regression(fmu)


# ------------------------------------------------------------------------- sweep and limits checks
def test_sweep_requirements_one_holds_one_does_not(tmp_path, fmu_dir, capsys):
    path = _checks(tmp_path, fmu_dir, """
        [checks.window]
        kind = "sweep"
        epsilon = [0.01, 0.03]
        T = [1e-3]
        stop = 2
        transient = 1
        metric = "rms_e"
        tolerance = 0.05
        workers = 1
        [checks.window.require]
        all_pass = true
        eps_window = { T = 1e-3, contains = [0.01, 0.03] }
        largest_T = { epsilon = 0.01, at_least = 2e-3 }
    """)
    code = main(["check", str(path), "--junit", str(tmp_path / "j.xml"), "--out", str(tmp_path / "out")])
    printed = capsys.readouterr().out
    report = json.loads((tmp_path / "out" / "report.json").read_text())["checks"][0]
    assert code == 1 and report["measured"]["passed"] == report["measured"]["runs"] == 2, printed
    assert [f["what"] for f in report["failures"]] == ["largest_T at epsilon = 0.01"]
    assert "FAIL window: largest_T at epsilon = 0.01 = 0.001 < at_least 0.002" in printed.splitlines()
    assert os.path.isfile(tmp_path / "out" / "window" / "runs.csv")


def test_a_limits_check_requires_its_verdicts_to_agree(tmp_path, fmu_dir, capsys):
    path = _checks(tmp_path, fmu_dir, """
        [checks.fe_limit]
        kind = "limits"
        methods = ["forward_euler"]
        parts = ["limit"]
        scan_eps = [0.001, 0.003, 0.01, 0.03, 0.1]
        agree = ["forward_euler", "upper_edge", "noise_free_error"]
    """, runtime="native")
    code = main(["check", str(path), "--out", str(tmp_path / "out")])
    printed = capsys.readouterr().out
    report = json.loads((tmp_path / "out" / "report.json").read_text())["checks"][0]
    assert code == 0, printed
    assert set(report["measured"].values()) == {"agree"} and len(report["measured"]) == 3
    assert os.path.isfile(tmp_path / "out" / "fe_limit" / "limits.json")


def test_an_untestable_or_disagreeing_verdict_fails_its_check(tmp_path, monkeypatch):
    """The policy: only agree passes; untestable fails (a gate that could not test has not passed)."""
    import hgadapt.cosim.limits as cl
    from hgadapt.cosim.checks import run_check

    def fake(verdicts):
        def limits(spec, out=None, parts=(), echo=None):
            return {"verdicts": [{"prediction": p, "status": s, "line": f"{s}: because"} for p, s in verdicts],
                    "counts": {"runs": 3, "failed": 0}}
        return limits

    check = {"name": "lim", "kind": "limits", "loop": {"target": "example3", "runtime": "python"},
             "methods": ["forward_euler", "zoh"], "parts": ["limit", "noise"],
             "agree": ["forward_euler", "upper_edge", "eps_star"]}
    base = [("forward_euler limit T/eps < r*", "agree"), ("upper edge of epsilon (necessary)", "agree"),
            ("eps* ~ noise^(1/n)", "agree"), ("zoh has no limit", "disagree")]
    monkeypatch.setattr(cl, "limits", fake(base))
    assert run_check(check, tmp_path).status == "passed"       # zoh disagrees, but it is not required
    monkeypatch.setattr(cl, "limits", fake(base[:2] + [("eps* ~ noise^(1/n)", "untestable")]))
    res = run_check(check, tmp_path)
    assert res.status == "failed" and res.failures[0].what == "eps* ~ noise^(1/n)"
    assert "untestable" in res.failures[0].text and "because" in res.failures[0].text
    monkeypatch.setattr(cl, "limits", fake(base[:1]))               # no verdict on two of the three
    res = run_check(check, tmp_path)
    assert res.status == "failed" and {f.what for f in res.failures} == {"upper_edge", "eps_star"}
    monkeypatch.setattr(cl, "limits", fake(base))
    res = run_check(dict(check, agree=["all"]), tmp_path)
    assert res.status == "failed" and [f.what for f in res.failures] == ["zoh has no limit"]


# ------------------------------------------------------------------------- hgadapt.testing
def test_run_loop_says_what_was_expected_and_what_was_measured(fmu_dir):
    from hgadapt.testing import assert_tracks, run_loop
    run = run_loop("example3", T=1e-3, stop=6, y0=0.45, fmu_dir=fmu_dir, runtime="python")
    assert_tracks(run, rms_e=0.5)
    with pytest.raises(AssertionError) as info:
        assert_tracks(run, rms_e=1e-4)
    assert str(info.value) == (f"example3 (T = 0.001, y0 = 0.45): expected rms_e <= 0.0001 after t = 2 s, "
                               f"measured {run.metrics['rms_e']:.4g}")
    with pytest.raises(AssertionError, match=r"expected peak_u >= 1000, measured \d"):
        run_loop("example3", T=1e-3, stop=1, fmu_dir=fmu_dir, runtime="python", min={"peak_u": 1000})
    with pytest.raises(AssertionError, match=r"the co-simulation failed: plant at t = 0.2"):
        run_loop("example3", T=1e-3, stop=1, y0=5.0, fmu_dir=fmu_dir, runtime="python")
    escaped = run_loop("example3", T=1e-3, stop=1, y0=5.0, fmu_dir=fmu_dir, runtime="python", allow_failure=True)
    with pytest.raises(AssertionError, match="expected a run that tracks; the co-simulation failed"):
        assert_tracks(escaped)


def _pytest_examples():
    """(name, code, claim) of docs/ci.md's pytest examples: the block after ``<!-- pytest: passes|fails -->``."""
    text = open(os.path.join(REPO, "docs", "ci.md"), encoding="utf-8").read()
    found = re.findall(r"<!-- pytest: (passes|fails)(?:, says: (.*?))? -->\s*\n```python\n(.*?)^```", text, re.S | re.M)
    return [(f"example{i}", code, claim, says) for i, (claim, says, code) in enumerate(found)]


def test_docs_have_pytest_examples_of_five_lines_or_so():
    examples = _pytest_examples()
    assert {claim for _, _, claim, _ in examples} == {"passes", "fails"}
    for _, code, _, _ in examples:
        assert len([ln for ln in code.splitlines() if ln.strip()]) <= 8


@pytest.mark.parametrize("name, code, claim, says", _pytest_examples())
def test_the_pytest_examples_of_docs_ci_pass_and_fail_as_they_claim(tmp_path, fmu_dir, name, code, claim, says):
    (tmp_path / f"test_{name}.py").write_text(code)
    for sub in ("examples", "tests"):
        os.symlink(os.path.join(REPO, sub), tmp_path / sub)
    out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", f"test_{name}.py",
                          "--hgadapt-fmus", fmu_dir, "--hgadapt-runtime", "python"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=600)
    printed = out.stdout + out.stderr
    assert out.returncode == (0 if claim == "passes" else 1), printed[-4000:]
    if claim == "fails":
        assert re.search(r"\d+ failed", printed) and "AssertionError" in printed
        assert says and re.search(says, printed), printed[-4000:]
    else:
        assert re.search(r"\d+ passed", printed) and "failed" not in printed


def test_the_pytest_plugin_is_registered_as_an_entry_point():
    from importlib.metadata import entry_points
    (ep,) = [e for e in entry_points(group="pytest11") if e.name == "hgadapt"]
    assert ep.value == "hgadapt.testing.plugin"


def test_the_ci_jobs_of_docs_ci_run_the_commands_the_docs_test_runs():
    """Every command of the GitHub and GitLab jobs but the install is in a shell block that tests/test_docs.py runs."""
    from test_docs import blocks
    text = open(os.path.join(REPO, "docs", "ci.md"), encoding="utf-8").read()
    jobs = re.findall(r"^```yaml\n(.*?)^```", text, re.S | re.M)
    assert len(jobs) == 2
    commands = [c.strip() for job in jobs for c in re.findall(r"^\s*(?:- run:|-)\s+(\.venv/bin/\S.*|python3 .*)$", job, re.M)]
    run = "\n".join(blocks("docs/ci.md", "bash"))
    tested = [c for c in commands if "pip install" not in c]
    assert len(tested) == 4 and all(c in run for c in tested), (tested, run)
    assert all("examples/checks.toml --junit reports/hgadapt-check.xml" in job for job in jobs)
    assert "reports/hgadapt-check.xml" in jobs[0].split("action-junit-report")[1]
    assert "junit: reports/hgadapt-check.xml" in jobs[1]


def test_the_checks_file_shown_in_docs_ci_is_examples_checks_toml():
    text = open(os.path.join(REPO, "docs", "ci.md"), encoding="utf-8").read()
    (shown,) = re.findall(r"^```toml\n(.*?)^```", text, re.S | re.M)
    assert shown == open(os.path.join(REPO, "examples", "checks.toml"), encoding="utf-8").read()


def test_docs_quote_the_reference_run_as_written():
    from hgadapt.cross_check import REF_STEPS, REL_TOL
    text = " ".join(open(os.path.join(REPO, "docs", "hosts-and-tools.md"), encoding="utf-8").read().split())
    assert f"over the first {REF_STEPS} steps" in text
    assert float(re.search(r"`RelTol` is (\S+)\)", text).group(1)) == REL_TOL
    assert MAX_BYTES == 1_000_000 and "at most 1 MB" in text


def test_a_specification_run_that_raises_leaves_the_fmus_and_says_why(tmp_path, monkeypatch):
    import hgadapt.cross_check as cc
    from hgadapt.build import build_target

    def broken(example, payload, steps=None):
        raise ZeroDivisionError("float division by zero")
    monkeypatch.setattr(cc, "run_for", broken)
    (r,) = build_target("example2", tmp_path, kinds=["reference"], runtime="python", validate=False)
    assert os.path.isfile(r["path"]) and r["reference_files"] == []
    assert r["note"] == ("no reference results for example2: the run raised ZeroDivisionError: float division "
                         "by zero")
