"""Native plant and reference FMUs, whole native loops, the C closed-loop host, and sweeps through both runtimes."""

import math
import os
import subprocess
import zipfile
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

from hgadapt.cosim.closed_loop import run_loop
from hgadapt.cosim.loop_spec import LoopSpec
from hgadapt.cosim.fmu import FMUInstance
from hgadapt.cosim.sweep import SweepSpec, sweep

from conftest import REPO, TARGETS

ERROR, DISCARD = 3, 2


@pytest.fixture(scope="module")
def fmu_dir(tmp_path_factory):
    """One folder for both runtimes' FMUs (each built on first use by the loop)."""
    return str(tmp_path_factory.mktemp("both_runtimes"))


def _loop(target, runtime, fmu_dir, **kw):
    run, info = run_loop(LoopSpec(target=target, fmu_dir=fmu_dir, runtime=runtime, **kw))
    assert not run.failed, run.report["failure"]
    return run, info


@pytest.mark.parametrize("name, y0, T, stop", [("example3", 0.45, 1e-3, 15.0), ("example2", 1.0, 2e-3, 15.0),
                                              ("pendulum", 0.0, 1e-3, 15.0), ("example1", 0.0, 1e-4, 3.0)])
def test_native_loop_equals_the_python_loop(fmu_dir, name, y0, T, stop):
    """Every FMU native against every FMU pythonfmu: each recorded signal within 1e-9 of its range.
    (Example 1 runs 3 s: at its T = 0.1 ms the pythonfmu loop costs about 10 s per simulated second.)"""
    target = TARGETS[name]
    py, _ = _loop(target, "python", fmu_dir, T=T, stop=stop, y0=y0)
    nat, info = _loop(target, "native", fmu_dir, T=T, stop=stop, y0=y0)
    assert all(p.endswith("_native.fmu") for p in info["paths"].values())
    assert py.result.names == nat.result.names and len(py.result["time"]) == round(stop / T) + 1
    for f in py.result.names:
        a, b = py.result[f], nat.result[f]
        if a.dtype == bool:
            np.testing.assert_array_equal(a, b, err_msg=f)
        else:
            assert np.max(np.abs(a - b)) <= 1e-9 * max(np.ptp(a), 1e-300), f


def _unzipped(path, folder):
    with zipfile.ZipFile(path) as zf:
        zf.extractall(folder)
        md = ET.fromstring(zf.read("modelDescription.xml"))
    vr = {sv.get("name"): sv.get("valueReference") for sv in md.find("ModelVariables")}
    return [str(folder), md.find("CoSimulation").get("modelIdentifier"), md.get("guid")], vr


def test_three_native_fmus_track_in_a_c_closed_loop_with_no_python(fmu_dir, tmp_path):
    """tests/c_host/loop_host.c wires controller, plant and reference as the master does, in C;
    it tracks, and gives the numbers of hgadapt's master on the same FMUs."""
    nat, info = _loop("example3", "native", fmu_dir, T=1e-3, stop=15.0, y0=0.45)
    exe = tmp_path / "loop_host"
    cc = subprocess.run(["cc", "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-o", str(exe),
                         os.path.join(REPO, "tests", "c_host", "loop_host.c"), "-ldl", "-lm"], capture_output=True, text=True)
    assert cc.returncode == 0, cc.stderr
    args, vrs = [], {}
    for kind in ("controller", "plant", "reference"):
        a, vrs[kind] = _unzipped(info["paths"][kind], tmp_path / kind)
        args += a
    c, p, r = vrs["controller"], vrs["plant"], vrs["reference"]
    yr = ["yr", "yr_d1", "yr_d2", "yr_d3"]
    amap = [f"cy={c['y']}", f"cu={c['u']}", "cyr=" + ",".join(c[n] for n in yr), f"py={p['y']}", f"pu={p['u']}",
            "ryr=" + ",".join(r[n] for n in yr), f"pp={p['y0']}:0.45"]
    out = subprocess.run([str(exe), "1e-3", "15000", "10"] + args + amap, capture_output=True, text=True,
                         env={"PATH": "/usr/bin:/bin"}, timeout=120)
    assert out.returncode == 0, out.stderr
    rows = np.array([[float(v) for v in line.split(",")] for line in out.stdout.split()])
    assert rows.shape == (1501, 4)
    t, y, yref, u = rows.T
    late = t >= 10.0
    assert np.max(np.abs(y[late] - yref[late])) < 0.005                       # it tracks
    np.testing.assert_array_equal(y, nat.result["y"][::10])                    # the master's numbers
    np.testing.assert_array_equal(u, nat.result["u"][::10])


def test_native_plant_and_reference_alone_equal_the_python_ones(fmu_dir):
    """Plants under random held inputs, and the square-wave reference model with switches inside steps."""
    _loop("example2", "native", fmu_dir, T=2e-3, stop=0.1)
    _loop("example2", "python", fmu_dir, T=2e-3, stop=0.1)
    _loop("example1", "native", fmu_dir, T=1e-4, stop=0.01)
    _loop("example1", "python", fmu_dir, T=1e-4, stop=0.01)
    rng = np.random.default_rng(1)
    for name, outs in (("example2", ["y", "y_d1", "state_y"]), ("example1", ["y", "y_d1", "y_d2", "y_d3", "q2"])):
        a = FMUInstance(os.path.join(fmu_dir, f"plant_{name}.fmu"), "a")
        b = FMUInstance(os.path.join(fmu_dir, f"plant_{name}_native.fmu"), "b")
        for x in (a, b):
            x.initialize(parameters={"y0": 0.2, "internal_step": 4e-4})
        for k, u in enumerate(rng.normal(0, 2, 800)):
            for x in (a, b):
                x.set({"u": float(u)})
                x.fmu.doStep(k * 1e-3, 1e-3)
            assert a.get(outs) == b.get(outs), (name, k)
        a.free()
        b.free()
    # reference model: h = 3 ms puts the switch at t = 10 s inside a step
    a = FMUInstance(os.path.join(fmu_dir, "reference_example2.fmu"), "a")
    b = FMUInstance(os.path.join(fmu_dir, "reference_example2_native.fmu"), "b")
    names = ["yr", "yr_d1", "yr_d2"]
    for x in (a, b):
        x.initialize(parameters={"period": 20.0, "amplitude": 0.7})
    assert a.get(names) == b.get(names)
    for k in range(int(25 / 3e-3)):
        for x in (a, b):
            x.fmu.doStep(k * 3e-3, 3e-3)
        assert a.get(names) == b.get(names), k
    a.free()
    b.free()


def test_native_plant_and_reference_refuse_what_the_python_ones_refuse(fmu_dir):
    _loop("example3", "native", fmu_dir, T=1e-3, stop=0.01)
    p = FMUInstance(os.path.join(fmu_dir, "plant_example3_native.fmu"), "p")
    for params, text in (({"y0": float("nan")}, "y0 = nan is refused: it must be finite"),
                         ({"theta": float("inf")}, "theta = inf is refused: it must be finite"),
                         ({"internal_step": 0.0}, "internal_step = 0.0 is refused: it must be finite and > 0")):
        with pytest.raises(FMICallException) as e:
            p.initialize(parameters=params)
        assert e.value.status == ERROR and text in p.messages[-1][1]
        p.fmu.reset()
    p.initialize(parameters={"y0": 0.1})
    p.set({"u": float("nan")})
    with pytest.raises(FMICallException) as e:
        p.fmu.doStep(0.0, 1e-3)
    assert e.value.status == DISCARD and "the input u = nan is not finite; step refused" in p.messages[-1][1]
    p.set({"u": 1e300})
    with pytest.raises(FMICallException):
        for k in range(100):
            p.fmu.doStep(k * 1e-3, 1e-3)
    assert "the plant state became non-finite" in p.messages[-1][1]
    assert all(math.isfinite(v) for v in p.get(["y", "xi2", "xi3"]))             # kept at the last good point
    p.free()
    _loop("example2", "native", fmu_dir, T=2e-3, stop=0.01)
    r = FMUInstance(os.path.join(fmu_dir, "reference_example2_native.fmu"), "r")
    for params, text in (({"period": 0.0}, "period = 0.0 is refused: it must be finite and > 0"),
                         ({"c_1": -1.0}, "c_1..c_2 = [-1.0, 1.0] are refused: reference model s^n + ... with "
                                         "[-1.0, 1.0] is not Hurwitz")):
        with pytest.raises(FMICallException) as e:
            r.initialize(parameters=params)
        assert e.value.status == ERROR and text in r.messages[-1][1]
        r.fmu.reset()
    r.free()


def test_one_sweep_through_both_runtimes_gives_the_same_rows(fmu_dir, tmp_path):
    rows = {}
    for rt in ("python", "native"):
        spec = SweepSpec("example3", epsilon=(0.01, 0.05), T=(5e-4, 2e-3), stop=3.0, transient=1.0,
                         fmu_dir=fmu_dir, runtime=rt)
        rows[rt] = sorted(sweep(spec, str(tmp_path / rt), workers=1, progress=False), key=lambda r: r["run_id"])
    assert len(rows["python"]) == len(rows["native"]) == 4
    for a, b in zip(rows["python"], rows["native"]):
        assert a["run_id"] == b["run_id"] and a["status"] == b["status"] == "ok"
        for key, va in a.items():
            if key in ("wall_s", "error"):
                continue
            vb = b[key]
            if isinstance(va, float) and isinstance(vb, float):
                assert abs(va - vb) <= 1e-9 * max(abs(va), 1e-300), key
            else:
                assert va == vb, key


def test_a_native_sweep_finds_the_forward_euler_limit(fmu_dir, tmp_path):
    """T / epsilon < r* = 1/3 for Example 3's observer: 0.2 works, 0.4 does not (through the native FMUs)."""
    spec = SweepSpec("example3", epsilon=(0.01,), T=(2e-3, 4e-3), stop=4.0, transient=2.0, fmu_dir=fmu_dir,
                     runtime="native", tolerance=0.05)
    rows = {r["T"]: r for r in sweep(spec, str(tmp_path / "fe"), workers=1, progress=False)}
    assert rows[2e-3]["status"] == "ok" and not rows[2e-3]["diverged"]
    assert rows[4e-3]["diverged"] or rows[4e-3]["status"] != "ok"
