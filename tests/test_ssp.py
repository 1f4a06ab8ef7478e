"""The loop as an SSP file: ``hgadapt build --ssp``, ``cosim/sweep --ssp-out``; it validates against fmpy's SSP
schemas, and fmpy's ``simulate_ssp`` runs it with the numbers of hgadapt's FMUs driven in fmpy's ordering."""

import os
import subprocess
import sys
import zipfile
from xml.etree import ElementTree as ET

import numpy as np
import pytest

from hgadapt.cosim.closed_loop import run_loop
from hgadapt.cosim.fmu import FMUInstance
from hgadapt.cosim.loop_spec import LoopSpec
from hgadapt.cosim.ssp import NS, ssp_from_run, validate_ssp

HG = os.path.join(os.path.dirname(sys.executable), "hgadapt")


def _hg(*args):
    return subprocess.run([HG, *args], capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def ssp_build(tmp_path_factory):
    """``hgadapt build example2 --ssp --fmi-version 2,3`` once: the FMUs and loop_example2[_fmi3].ssp."""
    out = tmp_path_factory.mktemp("ssp_build")
    res = _hg("build", "example2", "--out", str(out), "--ssp", "--fmi-version", "2,3")
    assert res.returncode == 0, res.stderr
    return out, res.stdout


def _ssd(path):
    with zipfile.ZipFile(path) as zf:
        return ET.fromstring(zf.read("SystemStructure.ssd")), zf.namelist(), zf


def test_build_writes_an_ssp_of_the_three_fmus_that_validates(ssp_build):
    out, stdout = ssp_build
    for stem, suffix in (("loop_example2.ssp", "_native.fmu"), ("loop_example2_fmi3.ssp", "_native_fmi3.fmu")):
        path = out / stem
        assert f"{path}  (SSP 1.0): validates against fmpy's SSP schemas" in stdout
        assert validate_ssp(path) == []
        root, names, _ = _ssd(path)
        comps = {c.get("name"): c for c in root.iter(f"{{{NS['ssd']}}}Component")}
        assert set(comps) == {"controller", "plant", "reference"}
        for name, c in comps.items():
            assert c.get("source") == f"resources/{name}_example2{suffix}" and c.get("source") in names
        links = {(c.get("startElement"), c.get("startConnector"), c.get("endElement"), c.get("endConnector"))
                 for c in root.iter(f"{{{NS['ssd']}}}Connection")}
        assert links == {("plant", "y", "controller", "y"), ("controller", "u", "plant", "u"),
                         ("reference", "yr", "controller", "yr"), ("reference", "yr_d1", "controller", "yr_d1"),
                         ("reference", "yr_d2", "controller", "yr_d2")}
        kinds = {(c.get("name"), c.get("kind"), c[0].tag.split("}")[1])
                 for c in comps["controller"].iter(f"{{{NS['ssd']}}}Connector")}
        assert ("y", "input", "Real") in kinds and ("v_saturated", "output", "Boolean") in kinds
        exp = root.find("ssd:DefaultExperiment", NS)
        assert float(exp.get("startTime")) == 0.0 and float(exp.get("stopTime")) > 0
        step = exp.find("ssd:Annotations/ssc:Annotation/Experiment", NS).get("stepSize")
        with zipfile.ZipFile(path) as zf:
            ssv = ET.fromstring(zf.read("resources/loop_example2.ssv"))
        values = {p.get("name"): p[0].get("value") for p in ssv.iter(f"{{{NS['ssv']}}}Parameter")}
        assert values["controller.sampling_period"] == step
        assert values["controller.observer_method"] == "forward_euler" and float(values["controller.epsilon"]) > 0


def _fmpy_ordered(ssp_path, parameters, stop, step):
    """fmpy's simulate_ssp, written out on hgadapt's FMUInstance: every input connector starts at 0.0; each
    step sets a component's inputs, steps it and reads its outputs, component by component; then the
    connections copy outputs to inputs; a row (at the step's start time) holds the values after the step."""
    root, _, _ = _ssd(ssp_path)
    folder = os.path.dirname(ssp_path)
    comps, connectors = [], {}
    with zipfile.ZipFile(ssp_path) as zf:
        for c in root.iter(f"{{{NS['ssd']}}}Component"):
            zf.extract(c.get("source"), folder)
            inst = FMUInstance(os.path.join(folder, c.get("source")), "emu_" + c.get("name"))
            own = {k[len(c.get("name")) + 1:]: v for k, v in parameters.items() if k.startswith(c.get("name") + ".")}
            inst.initialize(parameters=own)
            conns = [(x.get("name"), x.get("kind")) for x in c.iter(f"{{{NS['ssd']}}}Connector")]
            comps.append((c.get("name"), inst, conns))
            for name, _ in conns:
                connectors[f"{c.get('name')}.{name}"] = 0.0
    links = [(f"{c.get('startElement')}.{c.get('startConnector')}", f"{c.get('endElement')}.{c.get('endConnector')}")
             for c in root.iter(f"{{{NS['ssd']}}}Connection")]
    rows, time = [], 0.0
    while time < stop:
        for name, inst, conns in comps:
            ins = {v: connectors[f"{name}.{v}"] for v, kind in conns if kind == "input"}
            inst.set({v: (x != 0.0 if inst.variables[v].type == "Boolean" else x) for v, x in ins.items()})
            assert inst.do_step(time, step) == 0
            outs = [v for v, kind in conns if kind == "output"]
            for v, x in zip(outs, inst.get(outs)):
                connectors[f"{name}.{v}"] = x
        for a, b in links:
            connectors[b] = connectors[a]
        rows.append((time, dict(connectors)))
        time += step
    for _, inst, _ in comps:
        inst.free()
    return rows


def test_fmpy_simulate_ssp_runs_the_ssp_with_the_numbers_of_fmpys_ordering(ssp_build, tmp_path):
    """simulate_ssp on loop_example2.ssp with its own parameter set equals, bit for bit, hgadapt's FMUs driven
    in fmpy's ordering with that set (which is none of hgadapt's three: docs/hosts-and-tools.md).  fmpy
    cannot set a String parameter: the set is applied without observer_method, which is the FMU's start."""
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import read_ssv
    out, _ = ssp_build
    ssp = str(out / "loop_example2.ssp")
    root, _, _ = _ssd(ssp)
    step = float(root.find("ssd:DefaultExperiment/ssd:Annotations/ssc:Annotation/Experiment", NS).get("stepSize"))
    stop = 400 * step
    ps = read_ssv(ssp, resource="resources/loop_example2.ssv")
    strings = [p for p in ps.parameters if p.type == "String"]
    assert [(p.name, p.value) for p in strings] == [("controller.observer_method", "forward_euler")]
    ps.parameters = [p for p in ps.parameters if p.type != "String"]
    got = simulate_ssp(ssp, stop_time=stop, step_size=step, parameter_set=ps)
    (tmp_path / "emu.ssp").write_bytes((out / "loop_example2.ssp").read_bytes())
    want = _fmpy_ordered(str(tmp_path / "emu.ssp"), {p.name: _value(p) for p in ps.parameters}, stop, step)
    assert len(got) == len(want) == 400
    for name in ("plant.y", "controller.u", "controller.v", "reference.yr", "controller.theta_hat_1"):
        assert got[name].tobytes() == np.array([row[name] for _, row in want]).tobytes(), name
    # it is the loop hgadapt runs: from the second row on, y equals hgadapt's Jacobi loop within the
    # effect of fmpy's first step (its inputs start at 0.0, the controller's first output is then held)
    run, _ = run_loop(LoopSpec(target="example2", fmu_dir=str(out), runtime="native", ordering="jacobi", stop=stop))
    assert np.max(np.abs(run.result["y"][1:401] - got["plant.y"])) < 1e-3


def _value(p):
    if p.type == "Real":
        return float(p.value)
    if p.type == "Boolean":
        return p.value == "true"
    return int(p.value) if p.type == "Integer" else p.value


def test_cosim_ssp_out_carries_the_runs_parameters(ssp_build, tmp_path):
    out, _ = ssp_build
    ssp = tmp_path / "loop.ssp"
    res = _hg("cosim", "example2", "--fmus", str(out), "--runtime", "native", "--epsilon", "0.02", "--T", "0.002",
              "--stop", "0.5", "--method", "bilinear", "--out", str(tmp_path / "c"), "--ssp-out", str(ssp))
    assert res.returncode == 0, res.stderr
    assert f"wrote {ssp}" in res.stdout and validate_ssp(ssp) == []
    with zipfile.ZipFile(ssp) as zf:
        ssv = ET.fromstring(zf.read("resources/loop_example2.ssv"))
    values = {p.get("name"): p[0].get("value") for p in ssv.iter(f"{{{NS['ssv']}}}Parameter")}
    assert values["controller.epsilon"] == "0.02" and values["controller.sampling_period"] == "0.002"
    assert values["controller.observer_method"] == "bilinear"
    res = _hg("cosim", "example2", "--fmus", str(out), "--runtime", "native", "--noise", "0.01", "--stop", "0.1",
              "--out", str(tmp_path / "n"), "--ssp-out", str(tmp_path / "noisy.ssp"))
    assert res.returncode == 2 and "SSP connections have neither" in res.stderr
    assert not (tmp_path / "noisy.ssp").exists()


def test_sweep_ssp_out_writes_one_parameter_set_per_point(ssp_build, tmp_path):
    out, _ = ssp_build
    ssp = tmp_path / "sweep.ssp"
    res = _hg("sweep", "example2", "--fmus", str(out), "--runtime", "native", "--epsilon", "0.02,0.05",
              "--T", "0.002", "--method", "forward_euler,zoh", "--stop", "0.4", "--transient", "0.1",
              "--workers", "1", "--out", str(tmp_path / "s"), "--ssp-out", str(ssp))
    assert res.returncode == 0, res.stderr
    assert validate_ssp(ssp) == []
    with zipfile.ZipFile(ssp) as zf:
        points = sorted(n for n in zf.namelist() if n.startswith("resources/points/"))
        sets = [{p.get("name"): p[0].get("value") for p in ET.fromstring(zf.read(n)).iter(f"{{{NS['ssv']}}}Parameter")}
                for n in points]
    assert len(points) == 4
    assert {(s["controller.epsilon"], s["controller.observer_method"]) for s in sets} == {
        ("0.02", "forward_euler"), ("0.02", "zoh"), ("0.05", "forward_euler"), ("0.05", "zoh")}
    import csv
    ids = {r["run_id"] for r in csv.DictReader(open(tmp_path / "s" / "runs.csv"))}
    assert {os.path.basename(n)[:-4] for n in points} == ids


def test_an_ssp_of_a_run_with_a_delay_is_refused(ssp_build, tmp_path):
    from hgadapt.errors import HgadaptError
    out, _ = ssp_build
    _, info = run_loop(LoopSpec(target="example2", fmu_dir=str(out), runtime="native", delay=1, stop=0.01))
    with pytest.raises(HgadaptError, match=r"controller.u -> plant.u has noise = 0 or delay = 1"):
        ssp_from_run(str(tmp_path / "d.ssp"), info, "loop_example2")
