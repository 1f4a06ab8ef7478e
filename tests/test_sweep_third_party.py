"""A sweep of a third-party plant FMU (``[plant_fmu]`` in the sweep's CONFIG.toml): the target's
controller and reference against another tool's plant, over epsilon x T and the plant's own
parameters; the same numbers as the sweep of hgadapt's own plant of that design."""

import csv
import json

import pytest

from hgadapt.cli import main
from hgadapt.cosim.sweep import SweepSpec, sweep
from hgadapt.errors import HgadaptError


def _mapping(path):
    return {"path": path, "y": "position", "u": "force", "y_d": ["velocity"], "y_depends_on_u": False,
            "parameters": {"a": 1.0, "c": 2.0}}


def test_a_third_party_plant_sweep_refuses_what_it_cannot_measure(third_party):
    m = _mapping(third_party)
    with pytest.raises(HgadaptError, match="--metric rms_e_excess: it compares with the state-feedback benchmark"):
        SweepSpec("example2", T=[2e-3], plant_fmu=m, metric="rms_e_excess")
    with pytest.raises(HgadaptError, match=r"--y0 \[0.5\]: a third-party plant starts from its own initial state"):
        SweepSpec("example2", T=[2e-3], plant_fmu=m, y0=[0.5])
    with pytest.raises(HgadaptError, match="--observer-start consistent needs hgadapt's own plant"):
        SweepSpec("example2", T=[2e-3], plant_fmu=m, observer_start="consistent")
    assert SweepSpec("example2", T=[2e-3], plant_fmu=m).metric == "rms_e"
    assert SweepSpec("example2", T=[2e-3]).metric == "rms_e_excess"


def test_the_third_party_plant_sweep_gives_the_numbers_of_our_own_plant(fmu_dir, third_party, tmp_path):
    """Example 2's plant under other names, x0 swept as its parameter against y0 on ours: rms_e and
    peak_u agree within 1e-7 (RK4 with 10 internal steps against 1), and the run ids differ."""
    common = dict(epsilon=[0.02, 0.05], T=[2e-3], stop=4.0, transient=2.0, fmu_dir=fmu_dir, metric="rms_e",
                  tolerance=0.05, runtime="python")
    theirs = sweep(SweepSpec("example2", plant_fmu=_mapping(third_party), params={"x0": [0.0, 0.5]}, **common),
                   str(tmp_path / "theirs"), workers=1, progress=False)
    ours = sweep(SweepSpec("example2", y0=[0.0, 0.5], **common), str(tmp_path / "ours"), workers=1, progress=False)
    assert len(theirs) == len(ours) == 4
    assert {r["run_id"] for r in theirs}.isdisjoint(r["run_id"] for r in ours)
    key = lambda r, start: (r["epsilon"], start)  # noqa: E731
    a = {key(r, r["param_x0"]): r for r in theirs}
    b = {key(r, r["y0"]): r for r in ours}
    assert a.keys() == b.keys()
    for k in a:
        assert a[k]["status"] == b[k]["status"] == "ok"
        assert a[k]["rms_e"] == pytest.approx(b[k]["rms_e"], abs=1e-7)
        assert a[k]["peak_u"] == pytest.approx(b[k]["peak_u"], abs=1e-7)
        assert a[k]["sf_distance_y"] is None and a[k]["rms_e_excess"] is None      # no benchmark: none shown
        assert b[k]["sf_distance_y"] is not None
    summary = json.load(open(tmp_path / "theirs" / "summary.json"))
    assert summary["fmus"]["plant"] == third_party and summary["metric"] == "rms_e"
    assert summary["counts"]["passed"] == sum(1 for r in theirs if r["rms_e"] <= 0.05 and not r["diverged"])


def _config(tmp_path, text):
    path = tmp_path / "loop.toml"
    path.write_text(text)
    return str(path)


def test_sweep_command_takes_a_config_with_a_third_party_plant(fmu_dir, third_party, tmp_path, capsys):
    plant = f'[plant_fmu]\npath = "{third_party}"\ny = "position"\nu = "force"\ny_d = ["velocity"]\n' \
            'y_depends_on_u = false\n'
    cfg = _config(tmp_path, f'target = "example2"\nfmu_dir = "{fmu_dir}"\n' + plant)
    out = tmp_path / "s"
    argv = ["sweep", cfg, "--epsilon", "0.05", "--T", "2e-3", "--stop", "3", "--transient", "1",
            "--param", "x0=0,0.5", "--tolerance", "0.05", "--workers", "1", "--no-progress", "--out", str(out)]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "2 runs" in text and "rms_e <= 0.05" in text
    with open(out / "runs.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["status"] for r in rows] == ["ok", "ok"] and {r["param_x0"] for r in rows} == {"0.0", "0.5"}
    for extra, said in ((["--metric", "rms_e_excess"], "--metric rms_e_excess: it compares with the state-feedback"),
                        (["--y0", "0.5"], "--y0 [0.5]: a third-party plant starts from its own initial state"),
                        (["--param", "bogus=1,2"], "--param bogus: ThirdPartyPlant.fmu has no parameter 'bogus'")):
        assert main(argv[:-2] + ["--out", str(tmp_path / "bad")] + extra) == 2
        err = capsys.readouterr().err
        assert said in err and "Traceback" not in err
    bad = _config(tmp_path, 'target = "example2"\nepsilon = 0.01\n' + plant)
    assert main(["sweep", bad, "--out", str(tmp_path / "bad2")]) == 2
    assert "give epsilon (--epsilon) as the sweep's options" in capsys.readouterr().err
    bad = _config(tmp_path, 'target = "example2"\nstop = 5\nmode = "state"\n[controller]\ngamma = 2\n' + plant)
    assert main(["sweep", bad, "--out", str(tmp_path / "bad3")]) == 2
    err = capsys.readouterr().err
    assert "give stop (--stop) as the sweep's options; a sweep does not set mode, controller" in err, err
