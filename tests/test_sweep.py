"""Sweeps over epsilon x T: axes, rows written as they come, resume, failures, summary, dask."""

import csv
import json
import os

import numpy as np
import pytest

from hgadapt.cli import main

from conftest import assert_picture
from hgadapt.cosim.sweep import SweepSpec, parse_axis, plan_runs, run_one, summarize, sweep
from hgadapt.errors import HgadaptError


def test_axes():
    assert parse_axis("0.01,0.02") == [0.01, 0.02]
    assert parse_axis("1e-4:1e-2:3") == [1e-4, 1e-3, 1e-2]
    assert parse_axis("zoh,forward_euler", str) == ["zoh", "forward_euler"]
    with pytest.raises(HgadaptError, match="--epsilon '0:1:3'"):
        parse_axis("0:1:3", name="epsilon")
    with pytest.raises(HgadaptError, match="START:STOP:N"):
        parse_axis("a,b", name="T")
    spec = SweepSpec(epsilon=[0.01, 0.02], alpha=[0.1, 0.2], noise=[0, 1e-4])
    runs = plan_runs(spec)
    assert len(runs) == 8 and len({r["run_id"] for r in runs}) == 8
    assert {round(r["T"] / r["epsilon"], 9) for r in runs} == {0.1, 0.2}
    with pytest.raises(HgadaptError, match="not both"):
        SweepSpec(T=[1e-3], alpha=[0.1])
    with pytest.raises(HgadaptError, match="unknown observer method 'rk4'"):
        SweepSpec(T=[1e-3], method=["rk4"])


def _rows(out):
    with open(os.path.join(out, "runs.csv"), newline="") as fh:
        return list(csv.DictReader(fh))


def test_sweep_writes_rows_resumes_and_summarizes(fmu_dir, tmp_path):
    out = str(tmp_path / "sw")
    spec = SweepSpec("example3", epsilon=[0.01, 0.05], T=[1e-3, 1e-2], stop=6.0, transient=3.0,
                     tolerance=0.005, fmu_dir=fmu_dir, runtime="python")
    rows = sweep(spec, out, workers=2, progress=False)
    assert len(rows) == 4
    by = {(float(r["epsilon"]), float(r["T"])): r for r in rows}
    # T / epsilon = 1 > alpha* = 1/3: the forward-Euler observer diverges; the run is recorded as failed.
    bad = by[(0.01, 0.01)]
    assert bad["status"] == "failed" and bad["diverged"] is True and "plant at t" in bad["error"]
    for key in [(0.01, 1e-3), (0.05, 1e-3), (0.05, 1e-2)]:
        assert by[key]["status"] == "ok" and by[key]["rms_e"] < 0.005
    summary = json.load(open(os.path.join(out, "summary.json")))
    g = summary["groups"][0]
    assert g["eps_window_by_T"]["0.01"]["eps_ok"] == [0.05]
    assert g["eps_window_by_T"]["0.001"]["eps_ok"] == [0.01, 0.05]
    assert g["largest_T_by_eps"] == {"0.01": 0.001, "0.05": 0.01}
    assert abs(summary["forward_euler_alpha_star"] - 1 / 3) < 1e-12
    group = "forward_euler_noise_0_delay_0_y0_0"
    for metric in ("rms_e", "max_e", "peak_u", "sf_distance_y"):
        assert_picture(os.path.join(out, f"heatmap_{metric}_{group}.png"))
    assert_picture(os.path.join(out, f"pass_fail_{group}.png"))
    assert set(summary["figures"]) == {n for n in os.listdir(out) if n.endswith(".png")}
    assert f"pass_fail_{group}.png" in summary["figures"] and len(summary["figures"]) == 7   # 5 maps, 1, 1
    # Interrupted: lose one row, run again: only that run is redone, the others are kept as they were.
    kept = _rows(out)
    with open(os.path.join(out, "runs.csv"), "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(kept[0]))
        w.writeheader()
        w.writerows(kept[:3])
    again = sweep(spec, out, workers=1, progress=False)
    after = _rows(out)
    assert len(after) == 4 and after[:3] == kept[:3]
    assert {r["run_id"] for r in after} == {r["run_id"] for r in kept}
    assert len(again) == 4


def test_the_predicted_upper_edge_lies_above_the_largest_passing_epsilon_with_the_zoh_observer(fmu_dir, tmp_path,
                                                                                               capsys):
    """The newcomer's sweep, shortened (``hgadapt sweep example3 --epsilon 0.005:0.2:6 --T 1e-4:1e-2:6 --method zoh``
    reported 0.000761 and 0.000534 at its two largest T's, below every epsilon that met the criterion): at those T's
    the largest epsilon of the grid meets the criterion, and the predicted edge, a necessary bound, lies above it
    (the linear loop's barely stable windows near eps = 0.0005 - 0.0008 are listed apart)."""
    out = str(tmp_path / "sw")              # the grid's ends: the edge is searched over 0.0005 .. 2, as there
    code = main(["sweep", "example3", "--epsilon", "0.005,0.2", "--T", "0.00398107,0.01", "--method", "zoh",
                 "--stop", "6", "--transient", "3", "--fmus", fmu_dir, "--runtime", "python", "--out", out,
                 "--no-progress", "--workers", "2"])
    assert code == 0
    text = capsys.readouterr().out
    summary = json.load(open(os.path.join(out, "summary.json")))
    measured = summary["measured"]
    assert len(measured) == 2
    for m in measured:
        assert m["largest_passing_eps"] == pytest.approx(0.2), m
        assert m["upper_edge_predicted"] >= m["largest_passing_eps"], m
    for ue in summary["predicted"]["upper_edge"]:
        assert ue["note"] == "necessary bound" and ue["windows"], ue        # the barely stable windows, listed
    assert ("T = 0.00398107): predicted 0.315 (linearised loop, a necessary bound; barely stable windows outside its "
            "band left out: 0.00076); largest epsilon that meets the criterion 0.2") in text


def test_noise_sets_a_lower_limit_on_epsilon(fmu_dir, tmp_path):
    """Measurement noise is amplified like 1/eps^(n-1): small epsilon stops meeting the tolerance."""
    spec = SweepSpec("example3", epsilon=[0.005, 0.05], T=[5e-4], noise=[0.0, 1e-3], stop=6.0, transient=3.0,
                     tolerance=0.01, fmu_dir=fmu_dir, runtime="python")
    rows = sweep(spec, str(tmp_path / "noise"), workers=2, progress=False)
    summary = summarize(rows, spec)
    by = {(r["epsilon"], r["noise"]): r for r in rows}
    assert float(by[(0.005, 1e-3)]["rms_e"]) > float(by[(0.005, 0.0)]["rms_e"])
    assert summary["smallest_eps_by_noise"]["0"] == 0.005
    assert summary["smallest_eps_by_noise"]["0.001"] == 0.05


def test_a_run_that_raises_is_recorded_not_fatal(fmu_dir):
    run = {"epsilon": 0.01, "T": 1e-3, "alpha": 0.1, "method": "forward_euler", "noise": 0.0, "delay": 0,
           "y0": 0.0, "params": {"no_such_parameter": 1.0}, "run_id": "x"}
    common = {"target": "example3", "fmu_dir": fmu_dir, "stop": 1.0, "transient": 0.5, "seed": 0, "runtime": "python"}
    row = run_one(run, common)
    # failed before it measured anything: not a diverged run (issue 18)
    assert row["status"] == "failed" and row["diverged"] is None and "no_such_parameter" in row["error"]


def test_sweep_on_a_dask_cluster_gives_the_local_answer(fmu_dir, tmp_path):
    from distributed import LocalCluster
    spec = SweepSpec("example3", epsilon=[0.02, 0.05], T=[2e-3], stop=4.0, transient=2.0, fmu_dir=fmu_dir,
                     runtime="python")
    local = sweep(spec, str(tmp_path / "local"), workers=1, progress=False)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        remote = sweep(spec, str(tmp_path / "dask"), scheduler=cluster.scheduler_address, progress=False)
    key = lambda rows: {r["run_id"]: (r["status"], r["rms_e"], r["peak_u"], r["sf_distance_y"]) for r in rows}  # noqa: E731
    assert key(local) == key(remote) and len(remote) == 2


def test_sweep_command(fmu_dir, tmp_path, capsys):
    out = str(tmp_path / "cli")
    code = main(["sweep", "example3", "--epsilon", "0.02,0.05", "--alpha", "0.05", "--stop", "4",
                 "--transient", "2", "--fmus", fmu_dir, "--out", out, "--no-progress", "--workers", "2"])
    assert code == 0
    text = capsys.readouterr().out
    assert "2 runs" in text and "epsilon window" in text and "largest T" in text
    listed = text.split("figures (")[1].splitlines()[1:]
    assert listed[0].strip() == "pass_fail_forward_euler_noise_0_delay_0_y0_0.png"
    assert sorted(x.strip() for x in listed if x.startswith("  ") and x.strip().endswith(".png")) == \
        sorted(json.load(open(os.path.join(out, "summary.json")))["figures"])
    rows = _rows(out)
    assert sorted(float(r["T"]) for r in rows) == [0.001, 0.0025]
    assert main(["sweep", "--T", "1e-3", "--alpha", "0.1", "--out", out]) == 2
    assert "not both" in capsys.readouterr().err


def test_cosim_command_writes_csv_summary_and_plots(fmu_dir, tmp_path, capsys):
    out = str(tmp_path / "c")
    assert main(["cosim", "example2", "--T", "2e-3", "--stop", "5", "--fmus", fmu_dir, "--out", out]) == 0
    for name in ("tracking.png", "control.png", "theta_hat.png", "estimates.png"):
        assert_picture(os.path.join(out, name))
    rows = np.genfromtxt(os.path.join(out, "cosim.csv"), delimiter=",", names=True)
    assert rows.dtype.names[0] == "time" and len(rows) == 2501 and rows["time"][-1] == pytest.approx(5.0)
    summary = json.load(open(os.path.join(out, "summary.json")))
    assert summary["report"]["status"] == "ok" and summary["metrics"]["peak_v"] <= 10.1 + 1e-12
    # A failing run: exit 1, the partial result and the report are written (as *_failed.*).
    out2 = str(tmp_path / "bad")
    assert main(["cosim", "example3", "--epsilon", "0.01", "--T", "0.01", "--fmus", fmu_dir, "--out", out2]) == 1
    err = capsys.readouterr().err
    assert "FAILED: plant at t = 5.66" in err and "became non-finite" in err
    summary = json.load(open(os.path.join(out2, "summary_failed.json")))
    assert summary["report"]["failure"]["status"] == "Discard" and summary["status"] == "failed"
    with open(os.path.join(out2, "cosim_failed.csv")) as fh:
        assert 500 < sum(1 for _ in fh) < 600


def test_cosim_config_is_data(fmu_dir, tmp_path, capsys):
    cfg = tmp_path / "run.toml"
    cfg.write_text(f'target = "example3"\nfmu_dir = "{fmu_dir}"\nT = 1e-3\nstop = 2.0\ny0 = 0.2\n'
                   '[controller]\ntheta_hat0_1 = 0.5\n')
    out = str(tmp_path / "cfg")
    assert main(["cosim", str(cfg), "--out", out]) == 0
    summary = json.load(open(os.path.join(out, "summary.json")))
    assert summary["spec"]["controller"] == {"theta_hat0_1": 0.5} and summary["spec"]["y0"] == 0.2
    with open(os.path.join(out, "cosim.csv")) as fh:
        header = fh.readline().split(",")
        first = dict(zip(header, fh.readline().split(",")))
    assert float(first["theta_hat_1"]) == 0.5
    cfg.write_text('target = "example3"\nepsilom = 0.1\n')
    assert main(["cosim", str(cfg)]) == 2
    assert "unknown keys epsilom" in capsys.readouterr().err
    cfg.write_text('target = "example3"\n[plant_fmu]\npath = "x.fmu"\n')
    assert main(["cosim", str(cfg)]) == 2
    assert "[plant_fmu] needs y, u" in capsys.readouterr().err
