"""The native (C) controller FMU as a tool sees it: its files, its interface, its refusals, C hosts.

The numbers it computes are held to the Python controller by tests/test_native_controller.py;
here: what `hgadapt build --runtime native` writes, that it runs with no Python, what it
refuses and how, sanitizers, cross-compilation, and rebuilding from its sources.
"""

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
from fmpy.validation import validate_fmu

from hgadapt.cosim.fmu import FMUInstance
from hgadapt.errors import HgadaptError, PlantError
from hgadapt.native import compiler as native_compiler
from hgadapt.native.build import FMI2_FUNCTIONS, build_native, check_exports, stage_sources
from hgadapt.sampled import SampledController

from conftest import REPO, TARGETS

OK, WARNING, DISCARD, ERROR = 0, 1, 2, 3


@pytest.fixture(scope="module")
def native(prepared, tmp_path_factory):
    """name -> build record of the native controller FMU, for the examples and the pendulum."""
    out = tmp_path_factory.mktemp("native")
    return {name: build_native(prepared[name], "controller", out) for name in TARGETS}


@pytest.fixture(scope="module")
def c_host_native(tmp_path_factory):
    exe = tmp_path_factory.mktemp("host") / "fmu_host"
    src = os.path.join(REPO, "tests", "c_host", "fmu_host.c")
    out = subprocess.run(["cc", "-O2", "-Wall", "-Werror", "-o", str(exe), src, "-ldl", "-lm"],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    return str(exe)


def _unzip(path, folder):
    with zipfile.ZipFile(path) as zf:
        zf.extractall(folder)
    return folder


def _tree(el):
    """An element as (tag, attributes, children), whitespace aside."""
    return el.tag, dict(el.attrib), [_tree(c) for c in el]


def _description(path):
    with zipfile.ZipFile(path) as zf:
        return ET.fromstring(zf.read("modelDescription.xml"))


# ------------------------------------------------------------------ the files


@pytest.mark.parametrize("name", list(TARGETS))
def test_native_fmu_validates_has_no_python_and_links_only_libc_and_libm(native, name):
    import lief
    rec = native[name]
    assert validate_fmu(rec["path"]) == [], rec["path"]
    with zipfile.ZipFile(rec["path"]) as zf:
        names = zf.namelist()
        assert not [n for n in names if n.endswith(".py") or n.startswith("resources/")], names
        ident = rec["model_identifier"]
        assert f"binaries/linux64/{ident}.so" in names
        sources = {n[len("sources/"):] for n in names if n.startswith("sources/")}
        md = ET.fromstring(zf.read("modelDescription.xml"))
        listed = [f.get("name") for f in md.find("CoSimulation").find("SourceFiles")]
        bd = ET.fromstring(zf.read("sources/buildDescription.xml"))
        built_from = [f.get("name") for f in bd.iter("SourceFile")]
        so = zf.read(f"binaries/linux64/{ident}.so")
    assert listed == built_from and set(listed) <= sources and "hg_generated.c" in listed
    assert {"fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"} <= sources
    lib = lief.parse(list(so))
    assert sorted(lib.libraries) == ["libc.so.6", "libm.so.6"]
    assert check_exports_bytes(so) == []


def check_exports_bytes(data):
    import tempfile
    with tempfile.NamedTemporaryFile(suffix=".so") as fh:
        fh.write(data)
        fh.flush()
        return check_exports(fh.name, "linux64")


@pytest.mark.parametrize("name", list(TARGETS))
def test_native_interface_is_the_python_fmus(native, built, name):
    """Variables (every attribute and child), units, ModelStructure, DefaultExperiment and capability flags."""
    nat, py = _description(native[name]["path"]), _description(built[name]["controller"]["path"])

    def variables(md):
        return [(sv.attrib, [(c.tag, c.attrib) for c in sv]) for sv in md.find("ModelVariables")]

    assert variables(nat) == variables(py)
    for tag in ("UnitDefinitions", "ModelStructure", "DefaultExperiment", "LogCategories"):
        a, b = nat.find(tag), py.find(tag)
        assert (a is None) == (b is None), tag
        if a is not None:
            assert _tree(a) == _tree(b), tag
    cs_n, cs_p = dict(nat.find("CoSimulation").attrib), dict(py.find("CoSimulation").attrib)
    assert cs_n.pop("modelIdentifier") == cs_p.pop("modelIdentifier") + "Native"
    assert cs_n.pop("needsExecutionTool") == "false" and cs_p.pop("needsExecutionTool") == "true"
    assert cs_n == cs_p
    assert "native C" in nat.get("generationTool")


def test_fmutool_check_passes(native):
    exe = os.path.join(os.path.dirname(sys.executable), "fmutool")
    out = subprocess.run([exe, "-input", native["example3"]["path"], "-check"], capture_output=True, text=True)
    text = out.stdout + out.stderr
    assert out.returncode == 0, text
    assert "No semantic error" in text and "compliant with FMI-2.0" in text, text


def test_rebuilt_from_its_sources_with_fmpy_it_runs_the_same(native, tmp_path):
    """A tool on another platform compiles sources/ (buildDescription.xml); here fmpy's CMake build."""
    from fmpy.build import build_platform_binary
    rec = native["example3"]
    folder = _unzip(rec["path"], tmp_path / "fmu")
    original = _run_native(rec["path"], 300)
    shutil.rmtree(folder / "binaries")
    (tmp_path / "cmake").mkdir()
    build_platform_binary(folder, build_dir=tmp_path / "cmake")
    assert (folder / "binaries" / "linux64" / (rec["model_identifier"] + ".so")).is_file()
    rebuilt = shutil.make_archive(str(tmp_path / "rebuilt"), "zip", folder)
    os.replace(rebuilt, tmp_path / "rebuilt.fmu")
    np.testing.assert_allclose(_run_native(str(tmp_path / "rebuilt.fmu"), 300), original, rtol=1e-12, atol=1e-12)


def _run_native(path, steps, h=1e-3):
    inst = FMUInstance(path, "run")
    inst.initialize()
    rows = []
    for k in range(steps):
        t = k * h
        inst.set({"y": 0.45 + 0.2 * math.sin(3 * t), "yr": 0.1 * math.sin(t), "yr_d1": 0.1 * math.cos(t)})
        rows.append(inst.get(["u", "v", "theta_hat_1", "e_hat_2"]))
        inst.fmu.doStep(t, h)
    inst.free()
    return np.array(rows)


# ---------------------------------------------------------------- C hosts


def _host(c_host, folder, md, args, env_extra=None, exe=None):
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "PYTHONPATH", "PYTHONHOME")}
    env.update(env_extra or {})
    cmd = [exe or c_host, str(folder), md.find("CoSimulation").get("modelIdentifier"), md.get("guid")]
    return subprocess.run(cmd + [str(a) for a in args], capture_output=True, text=True, env=env, timeout=300)


def _vr(md, name):
    return next(sv.get("valueReference") for sv in md.find("ModelVariables") if sv.get("name") == name)


def _host_rows(out):
    return np.array([[float(v) for v in line.split(",")] for line in out.stdout.split()])


def test_runs_in_a_c_host_with_no_python_and_gives_the_python_controllers_numbers(native, prepared, c_host_native,
                                                                                tmp_path):
    rec = native["example3"]
    md = _description(rec["path"])
    folder = _unzip(rec["path"], tmp_path / "fmu")
    h, N = 1e-3, 1500
    args = [h, N, "-i", f"{_vr(md, 'y')}=0.2,3,0.4", "-i", f"{_vr(md, 'yr')}=0.1,1,0",
            "-o", _vr(md, "u"), "-o", _vr(md, "v"), "-o", _vr(md, "theta_hat_1"), "-r", "-l"]
    out = _host(c_host_native, folder, md, args)
    assert out.returncode == 0, out.stderr[-2000:]
    rows = _host_rows(out)
    run0, run1 = rows[rows[:, 0] == 0], rows[rows[:, 0] == 1]
    np.testing.assert_array_equal(run0[:, 1:], run1[:, 1:])          # fmi2Reset reproduces the run
    twin = SampledController(prepared["example3"].design.data(), h)
    expect = []
    for k in range(N):
        t = k * h
        twin.step(0.2 * math.sin(3 * t) + 0.4, [0.1 * math.sin(t), 0.0, 0.0, 0.0])
        expect.append([twin.z[0], twin.v, twin.theta_hat[0]])
    np.testing.assert_array_equal(run0[:, 2:], np.array(expect))
    assert "status 3" not in out.stderr and "status 4" not in out.stderr


def test_under_address_and_undefined_behaviour_sanitizers_no_report(native, tmp_path):
    """The FMU compiled with -fsanitize=address,undefined, driven by the C host (also instrumented),
    through a run, a reset and a rerun, and through bad calls (the host exits 1 then, with no report)."""
    rec = native["example3"]
    md = _description(rec["path"])
    folder = _unzip(rec["path"], tmp_path / "fmu")
    src = folder / "sources"
    san = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g", "-O1"]
    files = [src / f.get("name") for f in md.find("CoSimulation").find("SourceFiles")]
    lib = folder / "binaries" / "linux64" / (rec["model_identifier"] + ".so")
    cc = subprocess.run(["cc"] + native_compiler.FLAGS + san + ["-shared", "-fPIC", f"-I{src}"]
                        + [str(f) for f in files] + ["-o", str(lib), "-lm"], capture_output=True, text=True)
    assert cc.returncode == 0, cc.stderr
    exe = tmp_path / "host_san"
    cc = subprocess.run(["cc", "-std=c99", "-Wall", "-Werror"] + san + ["-o", str(exe),
                        os.path.join(REPO, "tests", "c_host", "fmu_host.c"), "-ldl", "-lm"], capture_output=True, text=True)
    assert cc.returncode == 0, cc.stderr
    env = {"ASAN_OPTIONS": "detect_leaks=1:abort_on_error=0:exitcode=99", "UBSAN_OPTIONS": "print_stacktrace=1"}
    args = [1e-3, 2000, "-i", f"{_vr(md, 'y')}=0.3,2,0.1", "-o", _vr(md, "u"), "-o", _vr(md, "e_hat_3"), "-r", "-l",
            "-p", f"{_vr(md, 'epsilon')}=0.02"]
    out = _host(None, folder, md, args, env, exe=str(exe))
    assert out.returncode == 0, out.stderr[-3000:]
    assert "runtime error" not in out.stderr and "AddressSanitizer" not in out.stderr
    assert _host_rows(out).shape == (4000, 4)
    bad = _host(None, folder, md, [1e-3, 10, "-p", f"{_vr(md, 'epsilon')}=-1", "-l"], env, exe=str(exe))
    assert bad.returncode == 1, bad.stderr[-3000:]          # refused, reported, no crash and no report
    assert "epsilon = -1.0 is refused" in bad.stderr
    assert "runtime error" not in bad.stderr and "AddressSanitizer" not in bad.stderr


# ----------------------------------------------------------- the refusals


def test_every_bad_call_answers_error_with_a_message_and_changes_nothing(native):
    c = FMUInstance(native["example3"]["path"], "c")
    f = c.fmu
    vr = c.vr

    def last():
        return c.messages[-1] if c.messages else (None, "")

    # outputs before initialization: the standard does not allow it
    with pytest.raises(FMICallException) as e:
        f.getReal([vr["u"]])
    assert e.value.status == ERROR and "not allowed in the instantiated state" in last()[1]
    with pytest.raises(FMICallException) as e:
        f.setupExperiment(startTime=float("nan"))
    assert e.value.status == ERROR and "start time nan is not finite" in last()[1]
    c.initialize(parameters={"epsilon": 0.02})
    with pytest.raises(FMICallException) as e:
        f.setReal([vr["epsilon"]], [0.5])
    assert e.value.status == ERROR
    assert last() == (ERROR, "epsilon is a fixed parameter: set it before fmi2ExitInitializationMode "
                             "(the value 0.5 was not used; epsilon stays 0.02)")
    assert c.get(["epsilon"]) == [0.02]
    with pytest.raises(FMICallException) as e:
        f.setReal([vr["u"]], [1.0])
    assert e.value.status == ERROR and "u is an output; it cannot be set" in last()[1]
    with pytest.raises(FMICallException) as e:
        f.getReal([vr["u"], 9999])
    assert e.value.status == ERROR and "fmi2GetReal: unknown value reference 9999" in last()[1]
    with pytest.raises(FMICallException) as e:
        f.setReal([vr["y"], 9999], [0.7, 1.0])
    assert e.value.status == ERROR
    assert c.get(["y"]) == [0.0]                      # the whole call was refused: y not taken either
    with pytest.raises(FMICallException) as e:
        f.getBoolean([vr["u"]])
    assert e.value.status == ERROR and "is a Real variable, not a Boolean" in last()[1]
    with pytest.raises(FMICallException) as e:
        f.enterInitializationMode()
    assert e.value.status == ERROR and "not allowed in the stepping state" in last()[1]
    # refused steps are Discard (as the Python FMU's), the FMU still usable
    with pytest.raises(FMICallException) as e:
        f.doStep(0.0, 0.0)
    assert e.value.status == DISCARD and "step size 0.0 must be finite and > 0" in last()[1]
    f.doStep(0.0, 1e-3)
    with pytest.raises(FMICallException) as e:
        f.doStep(0.7, 1e-3)
    assert e.value.status == DISCARD and "does not continue the last one" in last()[1]
    with pytest.raises(FMICallException) as e:
        f.doStep(1e-3, 2e-3)
    assert e.value.status == DISCARD and "differs from the first one" in last()[1]
    f.doStep(1e-3, 1e-3)
    # a garbage state, a state of another FMU
    state = f.getFMUstate()
    blob = bytes(f.serializeFMUstate(state))
    with pytest.raises(FMICallException) as e:
        f.deSerializeFMUstate(b"\x00" * len(blob))
    assert e.value.status == ERROR and "not an hgadapt FMU state" in last()[1]
    with pytest.raises(FMICallException) as e:
        f.deSerializeFMUstate(blob[:-8])
    assert e.value.status == ERROR and "bytes" in last()[1]
    other = FMUInstance(native["example2"]["path"], "other")
    other.initialize()
    foreign = bytes(other.fmu.serializeFMUstate(other.fmu.getFMUstate()))
    other.free()
    with pytest.raises(FMICallException) as e:
        f.deSerializeFMUstate(foreign)
    assert e.value.status == ERROR and ("another FMU" in last()[1] or "bytes" in last()[1])
    f.freeFMUstate(state)
    c.free()


def test_bad_parameters_are_refused_at_initialization_with_the_python_messages(native):
    cases = [({"epsilon": -1.0}, "epsilon = -1.0 is refused: it must be finite and > 0"),
             ({"S": float("nan")}, "S = nan is refused: it must be finite and > 0"),
             ({"gamma_1": 0.0}, "gamma_1 = 0.0 is refused: it must be finite and > 0"),
             ({"observer_method": "rk4"}, "observer_method = 'rk4' is refused: choose one of forward_euler, "
                                          "backward_euler, bilinear, zoh"),
             ({"sampling_period": -1e-3}, "sampling_period = -0.001 is refused: it must be >= 0 (0: every step)"),
             ({"theta_hat0_1": 3.0}, "theta_hat0 = [3.0] is refused: it lies outside Omega {'kind': 'hypercube', "
                                     "'lower': [0.0], 'upper': [2.0], 'delta': 0.1}; start the estimate inside Omega"),
             ({"e_hat0_2": float("inf")}, "e_hat0 = [0.0, inf, 0.0] is refused: the initial estimate must be finite")]
    for params, text in cases:
        c = FMUInstance(native["example3"]["path"], "bad")
        with pytest.raises(FMICallException) as e:
            c.initialize(parameters=params)
        assert e.value.status == ERROR
        assert c.messages[-1][1] == f"parameters refused: {text}. The FMU will not step; set valid values after fmi2Reset."
        with pytest.raises(FMICallException) as e:
            c.fmu.doStep(0.0, 1e-3)
        assert e.value.status == DISCARD and c.messages[-1][1] == f"doStep refused: {text}"
        c.fmu.reset()                                  # valid values after fmi2Reset: it runs
        c.initialize()
        c.fmu.doStep(0.0, 1e-3)
        c.free()


def test_forward_euler_beyond_its_limit_is_refused_at_the_first_step_unless_allowed(native):
    c = FMUInstance(native["example3"]["path"], "fe")
    c.initialize(parameters={"epsilon": 0.01, "sampling_period": 0.01})
    with pytest.raises(FMICallException) as e:
        c.fmu.doStep(0.0, 0.01)
    assert e.value.status == DISCARD
    msg = c.messages[-1][1]
    assert msg == ("doStep refused: forward-Euler observer unstable: T/epsilon = 1 >= r* = 0.3333 (T = 0.01 s, "
                   "epsilon = 0.01 s): use a smaller step or sampling_period (T < 0.003333 s), raise epsilon above "
                   "0.03 s, or set observer_method to backward_euler or bilinear; allow_unstable_observer = true "
                   "runs it anyway")
    c.free()
    c = FMUInstance(native["example3"]["path"], "be")
    c.initialize(parameters={"epsilon": 0.01, "sampling_period": 0.01, "observer_method": "backward_euler"})
    c.fmu.doStep(0.0, 0.01)
    c.free()


def test_nan_and_inf_measurements_are_held_counted_and_reported(native):
    c = FMUInstance(native["example2"]["path"], "nan")
    c.initialize()
    h = 1e-3
    for k in range(50):
        c.set({"y": 0.1 * math.sin(k * h)})
        c.fmu.doStep(k * h, h)
    held = c.get(["u", "v", "theta_hat_1"])
    for k, bad in enumerate([float("nan"), float("inf"), -float("inf")], start=50):
        c.set({"y": bad})
        got = c.get(["u", "v", "theta_hat_1"])
        assert got == held and c.get(["measurement_invalid"]) == [True]
        c.fmu.doStep(k * h, h)
    assert c.get(["invalid_samples"]) == [3]
    assert any("sample refused: a non-finite input" in m for _, m in c.messages)
    c.set({"y": 0.0})
    assert c.get(["measurement_invalid"]) == [False]
    assert any("samples accepted again after 3 refused samples" in m for _, m in c.messages)
    c.free()


def test_wrong_guid_and_model_exchange_are_refused(native, tmp_path):
    import ctypes
    rec = native["example3"]
    folder = _unzip(rec["path"], tmp_path / "fmu")
    lib = ctypes.CDLL(str(folder / "binaries" / "linux64" / (rec["model_identifier"] + ".so")))
    got = []
    Logger = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p)

    def log(env, name, status, category, message):
        got.append((status, message.decode()))

    cb_log = Logger(log)

    class Callbacks(ctypes.Structure):
        _fields_ = [("logger", Logger), ("allocateMemory", ctypes.c_void_p), ("freeMemory", ctypes.c_void_p),
                    ("stepFinished", ctypes.c_void_p), ("componentEnvironment", ctypes.c_void_p)]

    cbs = Callbacks(cb_log, None, None, None, None)
    lib.fmi2Instantiate.restype = ctypes.c_void_p
    lib.fmi2Instantiate.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p,
                                    ctypes.POINTER(Callbacks), ctypes.c_int, ctypes.c_int]
    assert lib.fmi2Instantiate(b"x", 1, b"{not-the-guid}", b"", ctypes.byref(cbs), 0, 0) is None
    assert got[-1][0] == ERROR and "GUID {not-the-guid} is not this FMU's" in got[-1][1]
    assert lib.fmi2Instantiate(b"x", 0, rec["guid"].encode(), b"", ctypes.byref(cbs), 0, 0) is None
    assert "co-simulation FMU" in got[-1][1]
    comp = lib.fmi2Instantiate(b"x", 1, rec["guid"].encode(), b"", ctypes.byref(cbs), 0, 0)
    assert comp
    lib.fmi2DoStep.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int]
    assert lib.fmi2DoStep(comp, 0.0, 1e-3, 1) == DISCARD            # before initialization
    assert "call fmi2ExitInitializationMode first" in got[-1][1]
    assert lib.fmi2DoStep(None, 0.0, 1e-3, 1) == ERROR              # no instance: no crash
    lib.fmi2FreeInstance.argtypes = [ctypes.c_void_p]
    lib.fmi2FreeInstance(comp)


def test_state_round_trip_and_reset_are_bit_identical(native, tmp_path):
    c = FMUInstance(native["example3"]["path"], "st")
    c.initialize(parameters={"epsilon": 0.02, "sampling_period": 2e-3})
    h = 1e-3

    def run(k0, k1):
        rows = []
        for k in range(k0, k1):
            t = k * h
            c.set({"y": 0.3 + 0.1 * math.sin(4 * t), "yr": 0.1 * math.sin(t)})
            rows.append(c.get(["u", "v", "theta_hat_1", "e_hat_3"]))
            c.fmu.doStep(t, h)
        return rows

    first = run(0, 151)
    state = c.fmu.getFMUstate()
    blob = bytes(c.fmu.serializeFMUstate(state))
    tail = run(151, 400)
    c.fmu.setFMUstate(state)
    assert run(151, 400) == tail
    c.fmu.setFMUstate(c.fmu.deSerializeFMUstate(blob))
    assert run(151, 400) == tail
    c.fmu.reset()
    c.initialize(parameters={"epsilon": 0.02, "sampling_period": 2e-3})
    assert run(0, 400) == first + tail
    c.free()
    # and in a fresh process (no pointers in the state)
    (tmp_path / "state.bin").write_bytes(blob)
    code = f"""
import json, math
from hgadapt.cosim.fmu import FMUInstance
c = FMUInstance({native['example3']['path']!r}, "fresh")
c.initialize(parameters={{"epsilon": 0.02, "sampling_period": 2e-3}})
c.fmu.setFMUstate(c.fmu.deSerializeFMUstate(open({str(tmp_path / 'state.bin')!r}, "rb").read()))
rows = []
for k in range(151, 400):
    t = k * {h!r}
    c.set({{"y": 0.3 + 0.1 * math.sin(4 * t), "yr": 0.1 * math.sin(t)}})
    rows.append(c.get(["u", "v", "theta_hat_1", "e_hat_3"]))
    c.fmu.doStep(t, {h!r})
print(json.dumps(rows))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert out.returncode == 0, out.stderr
    import json
    assert json.loads(out.stdout.strip().splitlines()[-1]) == tail


# ------------------------------------------------------------- the build


def test_without_any_c_compiler_the_build_names_the_fix(prepared, tmp_path, monkeypatch):
    monkeypatch.setattr(native_compiler.shutil, "which", lambda name: None)
    monkeypatch.setattr(native_compiler, "_zig", lambda: None)
    monkeypatch.delenv("HGADAPT_CC", raising=False)
    with pytest.raises(HgadaptError) as e:
        build_native(prepared["example3"], "controller", tmp_path)
    assert 'pip install "hgadapt[native]"' in str(e.value)
    assert list(tmp_path.iterdir()) == []


def test_a_failed_compile_shows_the_compilers_message_and_leaves_nothing(prepared, tmp_path, monkeypatch):
    from hgadapt.native import codegen
    real = codegen.generated_controller
    monkeypatch.setattr(codegen, "generated_controller", lambda **kw: real(**kw) + "\nthis is not C;\n")
    with pytest.raises(HgadaptError) as e:
        build_native(prepared["example3"], "controller", tmp_path)
    assert "the C compiler" in str(e.value) and "error" in str(e.value)
    assert [p.name for p in tmp_path.iterdir()] == []


def test_a_plant_that_cannot_be_traced_is_refused_naming_the_function():
    from hgadapt import Hypercube, IOPlant
    from hgadapt.native.trace import plant_expressions

    def f(x, z):
        return [x[0] if x[0] > 0 else -x[0]]

    plant = IOPlant(n=2, m=0, f0=lambda x, z: 0.0, f=f, g0=1.0, g=[0.0], omega=Hypercube([0.0], [1.0], 0.1))
    with pytest.raises(PlantError) as e:
        plant_expressions(plant)
    assert "f (" in str(e.value) and "a branch on a value" in str(e.value) and "Piecewise" in str(e.value)


def test_plain_math_functions_trace_into_the_same_expressions():
    """from math import sin and math.sin, numbers and constants: traced as written."""
    import sympy as sp
    from math import cos, sin

    from hgadapt import Hypercube, IOPlant
    from hgadapt.native.trace import plant_expressions

    def f(x, z):
        return [-2.0 * math.sin(x[0]) - cos(x[0]) * x[1], sin(x[1]) * math.pi]

    plant = IOPlant(n=2, m=0, f0=lambda x, z: 0.5 * x[1], f=f, g0=1.0, g=[0.0, 0.0],
                    omega=Hypercube([0.0, 0.0], [1.0, 1.0], 0.1))
    f0, fv, xs, zs = plant_expressions(plant)
    pt = {xs[0]: 0.3, xs[1]: -0.7}
    assert float(f0.subs(pt)) == plant.f0([0.3, -0.7], [])
    assert [float(sp.N(e.subs(pt), 17)) for e in fv] == pytest.approx(plant.f([0.3, -0.7], []), rel=1e-15)


def test_cross_compiled_windows_and_macos_binaries_export_the_fmi_functions(prepared, tmp_path):
    """With zig: one FMU with linux64, win64 and darwin64 binaries (these two cannot run here)."""
    rec = build_native(prepared["example2"], "controller", tmp_path, platforms=("linux64", "win64", "darwin64"),
                       compiler=native_compiler.find_compiler(need_cross=True))
    assert validate_fmu(rec["path"]) == []
    folder = _unzip(rec["path"], tmp_path / "fmu")
    ident = rec["model_identifier"]
    for plat, ext in (("linux64", ".so"), ("win64", ".dll"), ("darwin64", ".dylib")):
        binary = folder / "binaries" / plat / (ident + ext)
        assert check_exports(binary, plat) == [], plat
        assert sorted(p.name for p in binary.parent.iterdir()) == [ident + ext]
    # the check can fail: a library without the FMI functions
    src = tmp_path / "empty.c"
    src.write_text("int hg_nothing(void) { return 0; }\n")
    z = native_compiler.find_compiler(need_cross=True)
    dll = z.compile([src], [], tmp_path / "empty.dll", platform="win64")
    assert check_exports(dll, "win64") == list(FMI2_FUNCTIONS)


def test_stage_sources_writes_what_a_tool_needs(prepared, tmp_path):
    guid = stage_sources(prepared["pendulum"], "controller", tmp_path)
    md = ET.parse(tmp_path / "modelDescription.xml").getroot()
    assert md.get("guid") == guid
    text = (tmp_path / "sources" / "hg_generated.c").read_text()
    assert "Generated by hgadapt" in text and "my_plant.py" in text and "sin(hg_v0)" in text
    assert guid == stage_sources(prepared["pendulum"], "controller", tmp_path / "again")    # reproducible


def test_unchanged_c_is_compiled_once_and_copied_after(tmp_path, monkeypatch):
    """The compile cache: the second compile of the same source, flags and headers makes no compiler call
    (here the compiler is then a program that always fails); a changed header or source compiles again;
    HGADAPT_COMPILE_CACHE=0 compiles every time."""
    import dataclasses
    monkeypatch.setenv("HGADAPT_CACHE_DIR", str(tmp_path / "cache"))
    inc = tmp_path / "inc"
    inc.mkdir()
    (inc / "k.h").write_text("#define HG_K 3\n")
    src = tmp_path / "lib.c"
    src.write_text('#include "k.h"\nint hg_k(void);\nint hg_k(void) { return HG_K; }\n')
    cc = native_compiler.find_compiler()
    first = cc.compile([src], [inc], tmp_path / "one.so")
    cached = list((tmp_path / "cache" / "native").iterdir())
    assert len(cached) == 1 and cached[0].read_bytes() == first.read_bytes()
    broken = dataclasses.replace(cc, argv=("false",), zig=False)
    same = cc.identity()
    monkeypatch.setattr(native_compiler, "compiler_identity", lambda argv, zig: same)     # "the same compiler"
    again = broken.compile([src], [inc], tmp_path / "two.so")
    assert again.read_bytes() == first.read_bytes()
    (inc / "k.h").write_text("#define HG_K 4\n")
    with pytest.raises(HgadaptError, match="the C compiler .* failed"):
        broken.compile([src], [inc], tmp_path / "three.so")
    (inc / "k.h").write_text("#define HG_K 3\n")
    monkeypatch.setenv("HGADAPT_COMPILE_CACHE", "0")
    with pytest.raises(HgadaptError, match="the C compiler .* failed"):
        broken.compile([src], [inc], tmp_path / "four.so")
