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
    # cosim of that file runs one loop and says which of its parameter sets
    res = _hg("cosim", str(ssp), "--stop", "0.01", "--no-progress", "--out", str(tmp_path / "c"))
    assert res.returncode == 0, res.stderr
    assert "holds 4 parameter sets of a sweep's points in resources/points/" in res.stderr, res.stderr


@pytest.mark.parametrize("name", ["loop_example2.ssp", "loop_example2_fmi3.ssp"])
def test_sweep_of_the_built_ssp_equals_the_sweep_of_the_target(ssp_build, tmp_path, name):
    """The SSP files hgadapt writes carry the parameters the master sets in every run
    (allow_unstable_observer): a sweep takes them as its loop, and its rows are the target's."""
    out, _ = ssp_build
    axes = ["--epsilon", "0.02,0.05", "--T", "0.002", "--stop", "0.4", "--transient", "0.1", "--workers", "1"]
    a = _hg("sweep", str(out / name), *axes, "--out", str(tmp_path / "ssp"))
    assert a.returncode == 0, a.stderr
    b = _hg("sweep", "example2", "--fmus", str(out), "--runtime", "native", *axes, "--out", str(tmp_path / "t"))
    assert b.returncode == 0, b.stderr
    import csv
    ra, rb = (list(csv.DictReader(open(tmp_path / d / "runs.csv"))) for d in ("ssp", "t"))
    keys = [k for k in ("epsilon", "T", "method", "status", "rms_e", "peak_u") if k in ra[0]]
    assert len(keys) >= 5, ra[0].keys()
    assert len(ra) == len(rb) == 2 and [[r[k] for k in keys] for r in ra] == [[r[k] for k in keys] for r in rb]


def test_an_ssp_of_a_run_with_a_delay_is_refused(ssp_build, tmp_path):
    from hgadapt.errors import HgadaptError
    out, _ = ssp_build
    _, info = run_loop(LoopSpec(target="example2", fmu_dir=str(out), runtime="native", delay=1, stop=0.01))
    with pytest.raises(HgadaptError, match=r"controller.u -> plant.u has noise = 0 or delay = 1"):
        ssp_from_run(str(tmp_path / "d.ssp"), info, "loop_example2")


# ------------------------------------------------------------------ an SSP file as the loop

def test_cosim_of_the_built_ssp_equals_cosim_of_the_target(ssp_build, tmp_path):
    out, _ = ssp_build
    a = _hg("cosim", str(out / "loop_example2.ssp"), "--stop", "2", "--out", str(tmp_path / "ssp"))
    assert a.returncode == 0, a.stderr
    b = _hg("cosim", "example2", "--fmus", str(out), "--runtime", "native", "--stop", "2", "--out", str(tmp_path / "t"))
    assert b.returncode == 0, b.stderr
    import csv
    ra, rb = (list(csv.DictReader(open(tmp_path / d / "cosim.csv"))) for d in ("ssp", "t"))
    assert len(ra) == len(rb) == 2001
    shared = [k for k in ra[0] if k in rb[0]]
    assert {"y", "u", "v", "yr", "theta_hat_1", "e_hat_2", "v_saturated"} <= set(shared)
    assert all(r[k] == s[k] for r, s in zip(ra, rb) for k in shared)         # the same text: bit for bit


SSD = """<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
    xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" version="1.0" name="mine">
  <ssd:System name="mine">
    <ssd:ParameterBindings><ssd:ParameterBinding source="resources/mine.ssv"/></ssd:ParameterBindings>
    <ssd:Elements>
      <ssd:Component name="ctl" source="resources/controller.fmu">
        <ssd:Connectors>
          <ssd:Connector name="y" kind="input"><ssc:{y_type}/></ssd:Connector>
          <ssd:Connector name="yr" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="yr_d1" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="yr_d2" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="u" kind="output"><ssc:Real/></ssd:Connector>
        </ssd:Connectors>
      </ssd:Component>
      <ssd:Component name="cart" source="{plant_source}" type="{plant_type}">
        <ssd:Connectors>
          <ssd:Connector name="force" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="position" kind="{position_kind}"><ssc:Real/></ssd:Connector>
        </ssd:Connectors>
        <ssd:ParameterBindings>
          <ssd:ParameterBinding>
            <ssd:ParameterValues>
              <ssv:ParameterSet xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"
                  version="1.0" name="cart"><ssv:Parameters>
                <ssv:Parameter name="c"><ssv:Real value="2.0"/></ssv:Parameter>
              </ssv:Parameters></ssv:ParameterSet>
            </ssd:ParameterValues>
          </ssd:ParameterBinding>
        </ssd:ParameterBindings>
        {plant_annotation}
      </ssd:Component>
      <ssd:Component name="ref" source="resources/reference.fmu">
        <ssd:Connectors>
          <ssd:Connector name="yr" kind="output"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="yr_d1" kind="output"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="yr_d2" kind="output"><ssc:Real/></ssd:Connector>
        </ssd:Connectors>
      </ssd:Component>
    </ssd:Elements>
    <ssd:Connections>
      <ssd:Connection startElement="cart" startConnector="{plant_y}" endElement="ctl" endConnector="y"/>
      <ssd:Connection startElement="ctl" startConnector="u" endElement="cart" endConnector="force"/>
      <ssd:Connection startElement="ref" startConnector="yr" endElement="ctl" endConnector="yr"/>
      <ssd:Connection startElement="ref" startConnector="yr_d1" endElement="ctl" endConnector="yr_d1"/>
      <ssd:Connection startElement="ref" startConnector="yr_d2" endElement="ctl" endConnector="yr_d2"/>
    </ssd:Connections>
  </ssd:System>
  <ssd:DefaultExperiment startTime="0.0" stopTime="3.0">
    <ssd:Annotations><ssc:Annotation type="org.hgadapt.experiment"><Experiment stepSize="0.002"/></ssc:Annotation>
    </ssd:Annotations>
  </ssd:DefaultExperiment>
</ssd:SystemStructureDescription>
"""

SSV = """<?xml version="1.0" encoding="UTF-8"?>
<ssv:ParameterSet xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" version="1.0" name="mine">
  <ssv:Parameters>
    <ssv:Parameter name="ctl.{eps_name}"><ssv:Real value="0.05"/></ssv:Parameter>
    <ssv:Parameter name="ctl.observer_method"><ssv:String value="bilinear"/></ssv:Parameter>
    <ssv:Parameter name="cart.a"><ssv:Real value="1.0"/></ssv:Parameter>
  </ssv:Parameters>
</ssv:ParameterSet>
"""

PLANT_ANNOTATION = """<ssd:Annotations><ssc:Annotation type="org.hgadapt.loop"><Plant yDependsOnU="false"/>
        </ssc:Annotation></ssd:Annotations>"""


def _hand_ssp(path, fmus, ssd=None, ssv=None, skip_plant=False, **fields):
    f = dict(y_type="Real", plant_source="resources/plant.fmu", plant_type="application/x-fmu-sharedlibrary",
             position_kind="output", plant_y="position", plant_annotation=PLANT_ANNOTATION, eps_name="epsilon")
    f.update(fields)
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("SystemStructure.ssd", ssd if ssd is not None else SSD.format(**f))
        zf.writestr("resources/mine.ssv", ssv if ssv is not None else SSV.format(**f))
        for name, src in fmus.items():
            if not (skip_plant and name == "plant"):
                zf.write(src, f"resources/{name}.fmu")
    return str(path)


@pytest.fixture(scope="module")
def hand_fmus(ssp_build, third_party):
    out, _ = ssp_build
    return {"controller": str(out / "controller_example2_native.fmu"), "plant": third_party,
            "reference": str(out / "reference_example2_native.fmu")}


def test_a_hand_written_ssp_with_a_third_party_plant_equals_the_same_loop_given_as_toml(ssp_build, hand_fmus,
                                                                                     tmp_path):
    out, _ = ssp_build
    ssp = _hand_ssp(tmp_path / "mine.ssp", hand_fmus)
    a = _hg("cosim", ssp, "--out", str(tmp_path / "ssp"))
    assert a.returncode == 0, a.stderr
    toml = tmp_path / "loop.toml"
    toml.write_text(f'target = "example2"\nfmu_dir = "{out}"\nruntime = "native"\nepsilon = 0.05\nT = 0.002\n'
                    f'stop = 3.0\nmethod = "bilinear"\n[plant_fmu]\npath = "{hand_fmus["plant"]}"\ny = "position"\n'
                    'u = "force"\ny_depends_on_u = false\nparameters = {a = 1.0, c = 2.0}\n')
    b = _hg("cosim", str(toml), "--out", str(tmp_path / "toml"))
    assert b.returncode == 0, b.stderr
    assert (tmp_path / "ssp" / "cosim.csv").read_bytes() == (tmp_path / "toml" / "cosim.csv").read_bytes()


@pytest.mark.parametrize("fields, said", [
    ({"skip_plant": True}, "component 'cart' in SystemStructure.ssd in {ssp}: its FMU resources/plant.fmu is not "
                           "in the SSP file"),
    ({"y_type": "Integer"}, "connector 'ctl.y' in SystemStructure.ssd in {ssp}: type ssc:Integer, but y is a Real "
                            "variable of controller.fmu"),
    ({"position_kind": "input"}, "connector 'cart.position' in SystemStructure.ssd in {ssp}: kind input, but "
                                 "position is an output of plant.fmu"),
    ({"eps_name": "epsilonn"}, "parameter 'ctl.epsilonn' in resources/mine.ssv in {ssp}: the ctl FMU "
                               "(controller.fmu) has no parameter 'epsilonn'"),
    ({"plant_y": "height"}, "connection cart.height -> ctl.y in SystemStructure.ssd in {ssp}: cart has no "
                            "connector 'height'"),
    ({"plant_type": "application/x-ssp-definition"}, "component 'cart' in SystemStructure.ssd in {ssp} is not an "
                                                     "FMU (type application/x-ssp-definition)"),
    ({"ssd": "<ssd:SystemStructureDescription><ssd:System"}, "SystemStructure.ssd in {ssp} is not well-formed XML"),
    ({"ssv": "<ssv:ParameterSet version='1.0' name='x'/>"}, "resources/mine.ssv in {ssp} is not well-formed XML"),
    ({"plant_annotation": ""}, "algebraic loop through"),
])
def test_a_bad_ssp_file_exits_2_naming_the_element_and_the_file(hand_fmus, tmp_path, fields, said):
    ssp = _hand_ssp(tmp_path / "bad.ssp", hand_fmus, **fields)
    res = _hg("cosim", ssp, "--out", str(tmp_path / "out"), "--stop", "0.1")
    assert res.returncode == 2, res.stderr
    assert said.format(ssp=ssp) in res.stderr and "Traceback" not in res.stderr


def test_a_file_that_is_no_zip_archive_is_refused(tmp_path):
    bad = tmp_path / "x.ssp"
    bad.write_text("not a zip")
    res = _hg("cosim", str(bad), "--out", str(tmp_path / "o"))
    assert res.returncode == 2 and f"{bad} is not an SSP file (not a ZIP archive)" in res.stderr


def test_sweep_of_a_hand_written_ssp_equals_the_sweep_of_the_same_loop_given_as_toml(ssp_build, hand_fmus, tmp_path):
    import csv
    out, _ = ssp_build
    ssp = _hand_ssp(tmp_path / "mine.ssp", hand_fmus)
    axes = ["--epsilon", "0.03,0.05", "--T", "0.002", "--stop", "2", "--transient", "1", "--workers", "1",
            "--no-progress"]
    a = _hg("sweep", ssp, *axes, "--out", str(tmp_path / "ssp"))
    assert a.returncode == 0, a.stderr
    toml = tmp_path / "loop.toml"
    toml.write_text(f'target = "example2"\nfmu_dir = "{out}"\nruntime = "native"\n[plant_fmu]\n'
                    f'path = "{hand_fmus["plant"]}"\ny = "position"\nu = "force"\ny_depends_on_u = false\n'
                    'parameters = {a = 1.0, c = 2.0}\n')
    b = _hg("sweep", str(toml), *axes, "--out", str(tmp_path / "toml"))
    assert b.returncode == 0, b.stderr
    ra, rb = (list(csv.DictReader(open(tmp_path / d / "runs.csv"))) for d in ("ssp", "toml"))
    assert len(ra) == len(rb) == 2
    key = lambda r: r["epsilon"]  # noqa: E731
    for r, s in zip(sorted(ra, key=key), sorted(rb, key=key)):
        assert r["status"] == s["status"] == "ok"
        for k in ("rms_e", "max_e", "peak_u", "saturated_fraction"):
            assert r[k] == s[k], k


# ------------------------------------------------------------------ other tools' SSP readers

def _jie(out, **kw):
    run, _ = run_loop(LoopSpec(target="example2", fmu_dir=str(out), runtime="native",
                               ordering="jacobi-initial-exchange", **kw))
    assert not run.failed
    return run.result


def test_libcosimpy_runs_the_ssp_as_hgadapt_does_with_jacobi_and_an_initial_exchange(ssp_build, tmp_path):
    """libcosim reads the SSP (the components' parameter sets applied: here epsilon = 0.02 and the
    bilinear observer) and gives y and u of hgadapt's loop in jacobi-initial-exchange, to 0 difference."""
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimObserver import CosimObserver
    out, _ = ssp_build
    ssp = tmp_path / "eps.ssp"
    res = _hg("cosim", "example2", "--fmus", str(out), "--runtime", "native", "--epsilon", "0.02", "--method",
              "bilinear", "--stop", "1", "--ordering", "jacobi-initial-exchange", "--out", str(tmp_path / "c"),
              "--ssp-out", str(ssp))
    assert res.returncode == 0, res.stderr
    steps, h = 1000, 1e-3
    ex = CosimExecution.from_ssp_file(str(ssp), step_size=int(round(h * 1e9)))
    obs = CosimObserver.create_time_series(buffer_size=5 * steps)
    ex.add_observer(obs)
    got = {}
    for comp, var in (("plant", "y"), ("controller", "u")):
        i = ex.slave_index_from_instance_name(comp)
        vr = {v.name.decode(): v.reference for v in ex.slave_variables(i)}[var]
        assert obs.start_time_series(i, vr, CosimVariableType.REAL)
        got[var] = (i, vr)
    assert ex.step(steps)
    want = _jie(out, epsilon=0.02, method="bilinear", stop=1.0)
    for var, (i, vr) in got.items():
        t_ns, step_no, values = obs.time_series_real_samples(i, vr, 0, steps + 1)    # (returns steps of them)
        assert list(step_no) == list(range(steps))
        assert np.asarray(values).tobytes() == want[var][:steps].tobytes(), var
    assert _jie(out, stop=1.0)["y"][:steps].tobytes() != want["y"][:steps].tobytes()   # the parameters count


def test_fmucontainer_makes_a_container_fmu_of_the_ssp_that_fmpy_runs_as_hgadapt_does(ssp_build, tmp_path):
    """fmu-manipulation-toolbox's fmucontainer turns the SSP into one container FMU; fmpy runs it and gets
    y and u of hgadapt's loop in jacobi-initial-exchange, to 0 difference.  The container does not apply
    SSP parameter sets (its SSP reader takes FMUs and connections): this SSP has the FMUs' own values."""
    from pathlib import Path
    from fmpy import simulate_fmu
    from fmu_manipulation_toolbox.assembly import Assembly
    out, _ = ssp_build
    folder = tmp_path / "container"
    folder.mkdir()
    (folder / "loop_example2.ssp").write_bytes((out / "loop_example2.ssp").read_bytes())
    Assembly("loop_example2.ssp", fmu_directory=Path(folder), default_step_size=1e-3).make_fmu()
    r = simulate_fmu(str(folder / "loop_example2.fmu"), stop_time=2.0, output_interval=1e-3, step_size=1e-3)
    want = _jie(out, stop=2.0)
    assert len(r) == len(want["y"]) == 2001
    assert r["plant_example2_native.y"].tobytes() == want["y"].tobytes()
    assert r["controller_example2_native.u"].tobytes() == want["u"].tobytes()


def test_the_fmi3_ssp_runs_as_the_loop_with_the_fmi2_ssps_numbers(ssp_build, tmp_path):
    out, _ = ssp_build
    for stem in ("loop_example2", "loop_example2_fmi3"):
        res = _hg("cosim", str(out / f"{stem}.ssp"), "--stop", "1", "--out", str(tmp_path / stem))
        assert res.returncode == 0, res.stderr
    assert (tmp_path / "loop_example2" / "cosim.csv").read_bytes() == \
        (tmp_path / "loop_example2_fmi3" / "cosim.csv").read_bytes()
    summary = __import__("json").load(open(tmp_path / "loop_example2_fmi3" / "summary.json"))
    assert summary["fmus"]["controller"].endswith("controller_example2_native_fmi3.fmu")
