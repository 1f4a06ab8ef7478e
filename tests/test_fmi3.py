"""Native FMI 3.0 FMUs: built from the same C as the FMI 2.0 ones, they validate, run in hgadapt's master
(fmpy's FMU3Slave) and in a plain C host, and give the FMI 2.0 loop's numbers bit for bit.  Their FMI
Cross-Check reference results hold every input and every Float64 output, and ``hgadapt check`` replays
them (inputs from ``_in.csv``) bit for bit; a controller of another epsilon fails against them."""

import ctypes
import json
import math
import os
import shutil
import subprocess
import sys
import zipfile
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

from hgadapt.build import build_target
from hgadapt.cosim.closed_loop import run_loop
from hgadapt.cosim.fmu import FMUInstance
from hgadapt.cosim.loop_spec import LoopSpec
from hgadapt.native import compiler as native_compiler
from hgadapt.native.build import check_exports
from hgadapt.native.fmi3 import TIME_VR

from conftest import REPO, TARGETS

SAN = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g", "-O1"]


@pytest.fixture(scope="module")
def fmi3_dir(tmp_path_factory):
    """One folder with the FMI 3.0 FMUs of the three examples and the worked user design, each with its
    reference results (built once here; the loops build the FMI 2.0 native ones beside them on first use)."""
    out = tmp_path_factory.mktemp("fmi3")
    records = {}
    for key, target in TARGETS.items():
        records[key] = {r["kind"]: r for r in build_target(target, str(out), runtime="native", fmi_version=3)}
    return str(out), records


def _description(path):
    with zipfile.ZipFile(path) as zf:
        return ET.fromstring(zf.read("modelDescription.xml"))


def test_every_fmi3_fmu_validates_and_exports_every_fmi3_function(fmi3_dir):
    _, records = fmi3_dir
    for key, kinds in records.items():
        for kind, r in kinds.items():
            assert r["problems"] == [], (key, kind, r["problems"])
            assert r["fmi_version"] == 3 and r["path"].endswith("_native_fmi3.fmu")
            with zipfile.ZipFile(r["path"]) as zf:
                names = zf.namelist()
                so = f"binaries/x86_64-linux/{r['model_identifier']}.so"
                assert so in names and not any(n.startswith("binaries/linux64") for n in names)
                binary = os.path.join(os.path.dirname(r["path"]), f"{key}_{kind}.so")
                with open(binary, "wb") as fh:
                    fh.write(zf.read(so))
            assert check_exports(binary, "linux64", fmi_version=3) == [], (key, kind)
            assert not any(n.startswith("fmi2") for n in _dynamic_symbols(binary)), (key, kind)


def _dynamic_symbols(binary):
    import lief
    lib = lief.parse(binary)              # kept while its symbols are read
    return {s.name for s in lib.exported_symbols}


def test_the_fmi3_description_is_the_fmi2_one_in_fmi3_terms(fmi3_dir):
    folder, records = fmi3_dir
    path3 = records["example3"]["controller"]["path"]
    md3 = _description(path3)
    path2 = run_loop(LoopSpec(target="example3", fmu_dir=folder, runtime="native", stop=1e-3))[1]["paths"]["controller"]
    md2 = _description(path2)
    assert md3.get("fmiVersion") == "3.0" and md3.get("guid") is None
    token = md3.get("instantiationToken")
    assert token and token != md2.get("guid")                         # a state of one is refused by the other
    assert records["example3"]["controller"]["guid"] == token
    vars2 = {sv.get("name"): sv for sv in md2.find("ModelVariables")}
    vars3 = {v.get("name"): v for v in md3.find("ModelVariables")}
    assert vars3.pop("time").get("causality") == "independent"
    assert vars3["y"].tag == "Float64"
    assert set(vars3) == set(vars2)
    tags = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}
    for name, sv in vars2.items():
        v3 = vars3[name]
        assert v3.tag == tags[sv[0].tag], name
        for a in ("valueReference", "causality", "variability", "initial", "description"):
            assert v3.get(a) == sv.get(a), (name, a)
        start = v3.find("Start").get("value") if v3.tag == "String" else v3.get("start")
        assert start == sv[0].get("start"), name
    index_vr = {i: sv.get("valueReference") for i, sv in enumerate(md2.find("ModelVariables"), start=1)}
    outputs2 = [(index_vr[int(u.get("index"))], " ".join(index_vr[int(d)] for d in u.get("dependencies").split()))
                for u in md2.find("ModelStructure/Outputs")]
    outputs3 = [(o.get("valueReference"), o.get("dependencies")) for o in md3.find("ModelStructure").findall("Output")]
    assert outputs3 == outputs2
    cs = md3.find("CoSimulation")
    assert cs.get("hasEventMode") == "false" and cs.get("canGetAndSetFMUState") == "true"


@pytest.mark.parametrize("name", ["example1", "example2", "example3", "pendulum"])
def test_the_fmi3_loop_is_bit_identical_to_the_fmi2_loop_over_15_s(fmi3_dir, name):
    folder, _ = fmi3_dir
    runs = {}
    for version in (2, 3):
        run, info = run_loop(LoopSpec(target=TARGETS[name], fmu_dir=folder, runtime="native", fmi_version=version,
                                      stop=15.0, loop="c"))
        assert not run.failed, run.report["failure"]
        assert run.loop == "c"                                  # both versions in the master's C loop
        assert all(p.endswith("_native_fmi3.fmu" if version == 3 else "_native.fmu") for p in info["paths"].values())
        runs[version] = run.result
    a, b = runs[2], runs[3]
    assert a.names == b.names and a["time"][-1] == pytest.approx(15.0)
    for f in a.names:
        assert a[f].dtype == b[f].dtype and a[f].tobytes() == b[f].tobytes(), f


def _unzip(path, folder):
    with zipfile.ZipFile(path) as zf:
        zf.extractall(folder)
    md = _description(path)
    vr = {v.get("name"): v.get("valueReference") for v in md.find("ModelVariables")}
    return folder, md.find("CoSimulation").get("modelIdentifier"), md.get("instantiationToken"), vr


def _loop_host(tmp_path, flags=()):
    exe = tmp_path / ("loop_host3" + ("_san" if flags else ""))
    cc = subprocess.run(["cc", "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-DHG_HOST_FMI3"] + list(flags)
                        + ["-o", str(exe), os.path.join(REPO, "tests", "c_host", "loop_host.c"), "-ldl", "-lm"],
                        capture_output=True, text=True)
    assert cc.returncode == 0, cc.stderr
    return exe


def _host_args(records, tmp_path):
    args, vrs = [], {}
    for kind in ("controller", "plant", "reference"):
        folder, ident, token, vrs[kind] = _unzip(records[kind]["path"], tmp_path / kind)
        args += [str(folder), ident, token]
    c, p, r = vrs["controller"], vrs["plant"], vrs["reference"]
    yr = ["yr", "yr_d1", "yr_d2", "yr_d3"]
    amap = [f"cy={c['y']}", f"cu={c['u']}", "cyr=" + ",".join(c[n] for n in yr), f"py={p['y']}", f"pu={p['u']}",
            "ryr=" + ",".join(r[n] for n in yr), f"pp={p['y0']}:0.45"]
    return args + amap


def test_three_fmi3_fmus_track_in_a_plain_c_host_with_the_masters_numbers(fmi3_dir, tmp_path):
    """tests/c_host/loop_host.c built for FMI 3.0 (no Python in the process) gives hgadapt's master's numbers."""
    folder, records = fmi3_dir
    run, _ = run_loop(LoopSpec(target="example3", fmu_dir=folder, runtime="native", fmi_version=3, T=1e-3,
                               stop=15.0, y0=0.45))
    assert not run.failed
    exe = _loop_host(tmp_path)
    out = subprocess.run([str(exe), "1e-3", "15000", "10"] + _host_args(records["example3"], tmp_path),
                         capture_output=True, text=True, env={"PATH": "/usr/bin:/bin"}, timeout=120)
    assert out.returncode == 0, out.stderr
    rows = np.array([[float(v) for v in line.split(",")] for line in out.stdout.split()])
    assert rows.shape == (1501, 4)
    t, y, yref, u = rows.T
    assert np.max(np.abs(y[t >= 10.0] - yref[t >= 10.0])) < 0.005                 # it tracks
    np.testing.assert_array_equal(y, run.result["y"][::10])
    np.testing.assert_array_equal(u, run.result["u"][::10])


def test_the_fmi3_controller_under_address_and_undefined_behaviour_sanitizers(fmi3_dir, tmp_path):
    """The FMI 3.0 controller compiled from its sources/ with -fsanitize=address,undefined (warnings as
    errors), in the instrumented C host's loop: no report, the same numbers as the plain build."""
    _, records = fmi3_dir
    rec = records["example3"]
    args = _host_args(rec, tmp_path)
    plain = subprocess.run([str(_loop_host(tmp_path)), "1e-3", "2000", "10"] + args, capture_output=True, text=True,
                           timeout=120)
    assert plain.returncode == 0, plain.stderr
    src = tmp_path / "controller" / "sources"
    files = [src / f.get("name") for f in ET.parse(src / "buildDescription.xml").getroot().iter("SourceFile")]
    lib = tmp_path / "controller" / "binaries" / "x86_64-linux" / (rec["controller"]["model_identifier"] + ".so")
    cc = subprocess.run(["cc"] + native_compiler.FLAGS + SAN + ["-shared", "-fPIC", f"-I{src}"]
                        + [str(f) for f in files] + ["-o", str(lib), "-lm"], capture_output=True, text=True)
    assert cc.returncode == 0, cc.stderr
    env = {"PATH": "/usr/bin:/bin", "ASAN_OPTIONS": "detect_leaks=1:abort_on_error=0:exitcode=99",
           "UBSAN_OPTIONS": "print_stacktrace=1"}
    out = subprocess.run([str(_loop_host(tmp_path, SAN)), "1e-3", "2000", "10"] + args, capture_output=True,
                         text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "runtime error" not in out.stderr and "AddressSanitizer" not in out.stderr
    assert out.stdout == plain.stdout


def _run_controller(path, steps, h=1e-3):
    inst = FMUInstance(path, "run")
    inst.initialize()
    rows = []
    for k in range(steps):
        t = k * h
        inst.set({"y": 0.2 * math.sin(3 * t) + 0.4, "yr": 0.1 * math.sin(t)})
        rows.append(inst.get(["u", "v", "theta_hat_1", "e_hat_2"]))
        assert inst.do_step(t, h) == 0
    inst.free()
    return np.array(rows)


def test_an_fmi3_fmu_rebuilt_from_its_sources_with_fmpys_builder_gives_the_same_numbers(fmi3_dir, tmp_path):
    from fmpy.build import build_platform_binary
    _, records = fmi3_dir
    rec = records["pendulum"]["controller"]
    folder = tmp_path / "fmu"
    _unzip(rec["path"], folder)
    original = _run_controller(rec["path"], 300)
    shutil.rmtree(folder / "binaries")
    (tmp_path / "cmake").mkdir()
    build_platform_binary(str(folder), build_dir=tmp_path / "cmake")
    assert (folder / "binaries" / "x86_64-linux" / (rec["model_identifier"] + ".so")).is_file()
    rebuilt = shutil.make_archive(str(tmp_path / "rebuilt"), "zip", folder)
    os.replace(rebuilt, tmp_path / "rebuilt.fmu")
    np.testing.assert_array_equal(_run_controller(str(tmp_path / "rebuilt.fmu"), 300), original)


# ------------------------------------------------------------------ the refusals, in FMI 3.0 words


def test_bad_fmi3_calls_are_refused_with_messages_naming_the_fmi3_functions(fmi3_dir):
    _, records = fmi3_dir
    c = FMUInstance(records["example3"]["controller"]["path"], "c3")
    f, vr = c.fmu, c.vr
    assert c.fmi_version == 3 and c.fmi_types["v_saturated"] == "Boolean" and c.variables["u"].type == "Real"

    def said():
        return c.messages[-1][1] if c.messages else ""

    with pytest.raises(FMICallException):
        f.getFloat64([vr["u"]])                           # before initialization
    assert said() == "fmi3GetFloat64 refused: not allowed in the instantiated state"
    c.initialize()
    with pytest.raises(FMICallException):
        f.getFloat64([vr["v_saturated"]])
    assert said() == "fmi3GetFloat64: value reference 26 (v_saturated) is a Boolean variable, not a Float64"
    with pytest.raises(FMICallException):
        f.getInt8([vr["u"]])
    assert said() == ("fmi3GetInt8: value reference 20 (u) is a Float64 variable, not an Int8 (this FMU has no "
                      "Int8 variables)")
    with pytest.raises(FMICallException):
        f.setFloat64([vr["epsilon"]], [0.5])
    assert said().startswith("epsilon is a fixed parameter: set it before fmi3ExitInitializationMode")
    with pytest.raises(FMICallException):
        f.setFloat64([TIME_VR], [1.0])
    assert "(time) is the independent variable" in said()
    assert f.getFloat64([TIME_VR, vr["u"]])[0] == 0.0
    # nValues must be nValueReferences (every variable is a scalar)
    fn = f.dll.fmi3GetFloat64
    fn.restype = ctypes.c_int
    refs, values = (ctypes.c_uint32 * 1)(vr["u"]), (ctypes.c_double * 2)()
    assert fn(ctypes.c_void_p(f.component), refs, ctypes.c_size_t(1), values, ctypes.c_size_t(2)) == 3
    assert said() == "fmi3GetFloat64 refused: 2 values for 1 value references (every variable of this FMU is a scalar)"
    with pytest.raises(FMICallException):
        f.enterEventMode()
    assert said() == "fmi3EnterEventMode refused: this FMU has no event mode (hasEventMode is false)"
    # a step that does not continue the last is Discard with terminateSimulation, and changes nothing
    assert c.do_step(5.0, 1e-3) == 2                                   # fmi3Discard
    assert [cell.value for cell in c.step_outputs] == [False, True, False, 0.0]
    assert said().startswith("doStep refused: communication point 5.0 does not continue the last one")
    assert c.do_step(0.0, 1e-3) == 0
    assert [cell.value for cell in c.step_outputs] == [False, False, False, 1e-3]
    c.free()


def test_fmi3_states_round_trip_and_an_fmi2_state_is_refused(fmi3_dir):
    folder, records = fmi3_dir
    c = FMUInstance(records["example3"]["controller"]["path"], "s3")
    c.initialize()
    f = c.fmu
    for k in range(5):
        c.set({"y": 0.1 * k})
        assert c.do_step(k * 1e-3, 1e-3) == 0
    state = f.getFMUState()
    blob = f.serializeFMUState(state)
    ahead = []
    for k in range(5, 10):
        c.set({"y": 0.1 * k})
        assert c.do_step(k * 1e-3, 1e-3) == 0
        ahead.append(c.get(["u", "theta_hat_1"]))
    f.setFMUState(f.deserializeFMUState(blob))
    again = []
    for k in range(5, 10):
        c.set({"y": 0.1 * k})
        assert c.do_step(k * 1e-3, 1e-3) == 0
        again.append(c.get(["u", "theta_hat_1"]))
    assert again == ahead
    path2 = run_loop(LoopSpec(target="example3", fmu_dir=folder, runtime="native", stop=1e-3))[1]["paths"]["controller"]
    c2 = FMUInstance(path2, "s2")
    c2.initialize()
    blob2 = c2.fmu.serializeFMUstate(c2.fmu.getFMUstate())
    assert len(blob2) == len(blob)                                   # the same layout: only the token tells
    with pytest.raises(FMICallException):
        f.deserializeFMUState(blob2)
    assert "the state belongs to another FMU (instantiation token differs from" in c.messages[-1][1]
    c.free()
    c2.free()


def test_fmi3_instantiation_refuses_event_mode_and_a_wrong_token(fmi3_dir):
    from fmpy import extract
    from fmpy.fmi3 import FMU3Slave
    _, records = fmi3_dir
    path = records["example2"]["plant"]["path"]
    md = _description(path)
    got = []

    def log(env, status, category, message):
        got.append((status, message.decode()))

    unzip = extract(path)
    ident = md.find("CoSimulation").get("modelIdentifier")
    fmu = FMU3Slave(guid=md.get("instantiationToken"), unzipDirectory=unzip, modelIdentifier=ident, instanceName="p")
    with pytest.raises(Exception):
        fmu.instantiate(eventModeUsed=True, logMessage=log)
    assert got[-1] == (3, "fmi3InstantiateCoSimulation refused: eventModeUsed is true, but this FMU has no event "
                          "mode (hasEventMode is false)")
    fmu = FMU3Slave(guid="{not-this-one}", unzipDirectory=unzip, modelIdentifier=ident, instanceName="p")
    with pytest.raises(Exception):
        fmu.instantiate(logMessage=log)
    assert got[-1][1].startswith("fmi3InstantiateCoSimulation refused: instantiation token {not-this-one} is not "
                                 "this FMU's")


def test_build_refuses_an_unknown_fmi_version_naming_the_allowed_ones(tmp_path):
    exe = os.path.join(os.path.dirname(sys.executable), "hgadapt")
    res = subprocess.run([exe, "build", "example2", "--out", str(tmp_path), "--fmi-version", "4"],
                         capture_output=True, text=True)
    assert res.returncode == 2
    assert "--fmi-version: unknown FMI version '4': choose from 2, 3" in res.stderr
    assert not list(tmp_path.iterdir())
    res = subprocess.run([exe, "build", "example2", "--out", str(tmp_path), "--fmi-version", "3",
                          "--runtime", "python"], capture_output=True, text=True)
    assert res.returncode == 2 and "FMI 3.0 FMUs are native (C) only" in res.stderr


def _libasan():
    out = subprocess.run(["cc", "-print-file-name=libasan.so"], capture_output=True, text=True).stdout.strip()
    assert os.path.isfile(out), f"no libasan beside cc ({out!r})"
    return out


def test_bad_fmi3_calls_under_address_and_undefined_behaviour_sanitizers(fmi3_dir, tmp_path):
    """tests/fmi3_bad_calls.py (ctypes only) on the controller compiled from its sources/ with the
    sanitizers, their runtime preloaded: every refusal answered as it should be, with a message, and no
    sanitizer report (nor a leak in the FMU's own code)."""
    _, records = fmi3_dir
    rec = records["example3"]["controller"]
    folder, ident, token, vr = _unzip(rec["path"], tmp_path / "fmu")
    assert (vr["u"], vr["v_saturated"]) == ("20", "26")        # the driver's value references
    src = folder / "sources"
    files = [src / f.get("name") for f in ET.parse(src / "buildDescription.xml").getroot().iter("SourceFile")]
    lib = tmp_path / "san.so"
    cc = subprocess.run(["cc"] + native_compiler.FLAGS + SAN + ["-shared", "-fPIC", f"-I{src}"]
                        + [str(f) for f in files] + ["-o", str(lib), "-lm"], capture_output=True, text=True)
    assert cc.returncode == 0, cc.stderr
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "PYTHONPATH")}
    env.update(LD_PRELOAD=_libasan(), ASAN_OPTIONS="detect_leaks=1:abort_on_error=0:exitcode=99",
               UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1")
    out = subprocess.run([sys.executable, os.path.join(REPO, "tests", "fmi3_bad_calls.py"), str(lib), token,
                          str(folder / "resources")], capture_output=True, text=True, env=env, timeout=300)
    fmu_leaks = [b for b in out.stderr.split("\n\n") if "leak of" in b and ("/sources/hg_" in b or " in fmi3" in b)]
    assert not fmu_leaks and "runtime error" not in out.stderr and "ERROR: AddressSanitizer" not in out.stderr, \
        out.stderr[-3000:]
    import json
    got = json.loads(out.stdout)
    results = dict(got["results"])
    want = {"instantiate": 0, "get before init": 3, "enter init": 0, "exit init": 0, "get Boolean as Float64": 3,
            "nValues": 3, "get Int8": 3, "set time": 3, "get time and u": 0, "get Boolean": 0, "step from 5": 2,
            "step NULL outputs": 3, "step": 0, "get state": 0, "state size": 0, "serialize": 0,
            "deserialize damaged": 3, "deserialize": 0, "set state": 0, "free state": 0, "free state 2": 0,
            "event mode": 3, "get clock": 3, "update discrete states": 3, "terminate": 0, "reset": 0,
            "instantiate with event mode": 3, "instantiate with another token": 3}
    assert results == want
    assert got["terminate"] is True
    said = [m for s, m in got["messages"] if s >= 2]
    assert len(said) == sum(1 for v in want.values() if v >= 2)           # every refusal says why
    assert any("the state is damaged" in m for m in said)
    assert any(m.startswith("fmi3GetClock: value reference 20 (u) is a Float64 variable, not a Clock") for m in said)


def test_an_fmi3_fmus_messages_reach_the_master_as_it_runs(fmi3_dir):
    """A warning the FMI 3.0 controller logs in the run (a forward-Euler observer beyond its stability
    limit, allowed) is in the run's report, and counted as received (what tells the master to look)."""
    from hgadapt.cosim.fmu import message_count
    folder, _ = fmi3_dir
    before = message_count()
    run, _ = run_loop(LoopSpec(target="example2", fmu_dir=folder, runtime="native", fmi_version=3, epsilon=1e-3,
                               T=2e-3, stop=0.02))
    assert message_count() > before
    said = [m for m in run.report["messages"] if "forward-Euler observer unstable" in str(m)]
    assert said, run.report["messages"]


# ------------------------------------------------------------------------- reference results (FMI Cross-Check)
@pytest.mark.parametrize("name", ["example3", "pendulum"])
@pytest.mark.parametrize("kind", ["controller", "plant", "reference"])
def test_fmi3_fmus_get_reference_files_with_every_input_and_float64_output(fmi3_dir, built, name, kind):
    """The FMI 3.0 FMU's files hold its inputs and Float64 outputs (time, the independent variable, is
    neither), the files its FMI 2.0 twin gets (``built``: the pythonfmu FMUs), and it replays them bit for bit."""
    from fmpy import read_model_description
    from fmpy.util import read_csv
    from hgadapt.cosim.regression import regression
    from hgadapt.cross_check import reference_files
    record = fmi3_dir[1][name][kind]
    fmu = record["path"]
    files = reference_files(fmu)
    md = read_model_description(fmu)
    inputs = [v.name for v in md.modelVariables if v.causality == "input"]
    outputs = [v.name for v in md.modelVariables if v.causality == "output" and v.type == "Float64"]
    assert outputs and (inputs or kind == "reference")
    assert "time" not in inputs + outputs
    assert record["reference_files"] == [f for f in (files["in"], files["ref"], files["opt"])
                                         if inputs or f != files["in"]]
    ref = read_csv(files["ref"], variable_names=outputs)
    assert list(ref.dtype.names) == ["time"] + outputs and len(ref) > 100
    if inputs:
        inp = read_csv(files["in"], variable_names=inputs)
        assert list(inp.dtype.names) == ["time"] + inputs and np.array_equal(inp["time"], ref["time"])
    else:
        assert not os.path.exists(files["in"])
    # the FMI 2.0 FMU's files (its inputs and Real outputs), the same text
    twin = reference_files(built[name][kind]["path"])
    for key in ("in", "ref", "opt"):
        assert os.path.exists(files[key]) == os.path.exists(twin[key]), key
        if os.path.exists(twin[key]):
            assert open(files[key]).read() == open(twin[key]).read(), key
    rep = regression(fmu, rel_tol=0.0)           # a tube of width zero: bit for bit
    assert rep["passed"] and rep["identical"] and not rep["failed_run"], rep["message"]
    assert set(rep["signals"]) == set(outputs) and rep["rows"] == len(ref)


def test_hgadapt_check_of_fmi3_fmus_against_their_own_files_passes_with_their_signals_compared(fmi3_dir, tmp_path):
    """Each FMI 3.0 FMU against its own files passes, bit for bit, with its signals compared (the bug: a
    pass with worst = None, max_deviation = None had compared nothing)."""
    import json

    from hgadapt.cli import main
    records = fmi3_dir[1]
    fmus = [records[name][kind]["path"] for name in ("example3", "pendulum")
            for kind in ("controller", "plant", "reference")]
    args = ["check", "--out", str(tmp_path / "own")]
    for f in fmus:
        args += ["--fmu", f]
    assert main(args) == 0
    report = json.loads((tmp_path / "own" / "report.json").read_text())
    assert len(report["checks"]) == len(fmus)
    for c in report["checks"]:
        m = c["measured"]
        assert c["status"] == "passed" and m["identical"] is True, c
        assert m["worst"] and m["max_deviation"] == 0.0 and m["tube"] > 0, c


def test_an_fmi3_controller_of_another_epsilon_beside_the_default_designs_files_fails(fmi3_dir, tmp_path, capsys):
    """The controller built with epsilon 0.05, put beside the default design's files, fails on the
    observer's outputs (as the FMI 2.0 one does)."""
    import json

    from hgadapt.cli import main
    from hgadapt.cross_check import reference_files
    records = fmi3_dir[1]
    swap = tmp_path / "swap"
    swap.mkdir()
    (r,) = build_target("example3", str(swap), kinds=["controller"], design_overrides={"epsilon": 0.05},
                        runtime="native", fmi_version=3, validate=False, reference_results=False)
    first = reference_files(records["example3"]["controller"]["path"])
    for key, path in reference_files(r["path"]).items():
        if os.path.exists(first[key]):                      # the three files (test above)
            shutil.copyfile(first[key], path)
    assert main(["check", "--fmu", r["path"], "--out", str(tmp_path / "swapped")]) == 1
    printed = capsys.readouterr().out
    bad = {ln.split(": ")[1].split()[0] for ln in printed.splitlines() if ln.startswith("FAIL ")}
    assert {"v", "e_hat_2", "e_hat_3"} <= bad, printed
    (c,) = json.loads((tmp_path / "swapped" / "report.json").read_text())["checks"]
    assert c["status"] == "failed" and c["measured"]["max_deviation"] > c["measured"]["tube"]


def test_cosim_runs_the_fmi3_fmus_from_the_command_line_and_a_config(fmi3_dir, tmp_path):
    """``hgadapt cosim --fmi-version 3`` (and ``fmi_version = 3`` in a TOML file) runs the FMI 3.0 FMUs:
    the same CSV text as the FMI 2.0 run; a version there is none of, or FMI 3.0 with the Python runtime,
    is refused naming the option."""
    fmi3_dir = fmi3_dir[0]                       # (folder, what the build wrote)
    from hgadapt.cli import main
    common = ["example3", "--stop", "0.5", "--fmus", str(fmi3_dir), "--no-progress"]
    assert main(["cosim", *common, "--out", str(tmp_path / "v2")]) == 0
    assert main(["cosim", *common, "--fmi-version", "3", "--out", str(tmp_path / "v3")]) == 0
    config = tmp_path / "loop.toml"
    config.write_text(f'target = "example3"\nstop = 0.5\nfmu_dir = "{fmi3_dir}"\nfmi_version = 3\n')
    assert main(["cosim", str(config), "--no-progress", "--out", str(tmp_path / "toml")]) == 0
    summary = json.loads((tmp_path / "v3" / "summary.json").read_text())
    assert all(p.endswith("_native_fmi3.fmu") for p in summary["fmus"].values()), summary["fmus"]
    text = (tmp_path / "v2" / "cosim.csv").read_text()
    assert len(text.splitlines()) == 2502                  # the header and 2500 steps of T = 2e-4 from 0
    assert (tmp_path / "v3" / "cosim.csv").read_text() == text == (tmp_path / "toml" / "cosim.csv").read_text()
    assert main(["cosim", *common, "--fmi-version", "3", "--runtime", "python", "--out", str(tmp_path / "x")]) == 2
    config.write_text('target = "example3"\nfmi_version = 4\n')
    assert main(["cosim", str(config), "--out", str(tmp_path / "y")]) == 2
