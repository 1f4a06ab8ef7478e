"""The pythonfmu FMUs (``hgadapt build --runtime python``) answer refused calls with fmi2Error.

pythonfmu 0.7.0's binary returns fmi2OK whenever the Python callback returns, so the
refusals of hgadapt/fmu/slave.py used to reach the host only as logged Errors.  The
status shim (hgadapt/native/c/hg_pyshim.c, put in front of pythonfmu's binary by
hgadapt/native/pyshim.py) turns them into the statuses the native FMUs return:
fmi2Error, fmi2Discard for a refused step, NULL from fmi2Instantiate for a wrong GUID,
with the message delivered even when the host instantiated with loggingOn = false.
"""

import math
import os
import signal
import subprocess
import sys
import sysconfig
import textwrap
import zipfile
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from hgadapt.cosim.fmu import FMUInstance
from hgadapt.build import build_target
from hgadapt.native.build import check_exports, fmi_headers_dir
from hgadapt.native.compiler import FLAGS
from hgadapt.native.pyshim import REAL_SUFFIX, SHIM_SOURCE, shim_fmu, unshimmed_copy
from hgadapt.sampled import SampledController

from conftest import REPO

OK, WARNING, DISCARD, ERROR, FATAL = 0, 1, 2, 3, 4
H = 1e-3


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    """kind -> build record of Example 3's controller and plant, built as `hgadapt build --runtime python` does."""
    out = tmp_path_factory.mktemp("pyshim")
    return {r["kind"]: r for r in build_target("example3", str(out), kinds=("controller", "plant"), runtime="python")}


@pytest.fixture(scope="module")
def c_host(tmp_path_factory):
    exe = tmp_path_factory.mktemp("host") / "fmu_host"
    out = subprocess.run(["cc", "-O2", "-Wall", "-Werror", "-o", str(exe),
                          os.path.join(REPO, "tests", "c_host", "fmu_host.c"), "-ldl", "-lm"],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    return str(exe)


def _libpython():
    lib = os.path.join(sysconfig.get_config_var("LIBDIR") or "", sysconfig.get_config_var("LDLIBRARY") or "")
    if not os.path.isfile(lib) or ".so" not in lib:
        pytest.fail(f"this Python has no shared libpython ({lib}); a C host needs one to load a pythonfmu FMU")
    return lib


def _refused(call, *args):
    """The status of a call that must fail (fmpy raises FMICallException for anything above Warning)."""
    with pytest.raises(FMICallException) as exc:
        call(*args)
    return exc.value.status


def _last(inst):
    return inst.messages[-1] if inst.messages else (None, "")


def _controller(fmus, name, logging=False, epsilon=0.02):
    c = FMUInstance(fmus["controller"]["path"], name, logging=logging)
    c.initialize(parameters={"epsilon": epsilon})
    return c


def _step(c, k0, n):
    """n steps from step k0 with a fixed input signal; returns u after each."""
    us = []
    for k in range(k0, k0 + n):
        t = k * H
        c.set({"y": 0.2 + 0.1 * math.sin(5 * t), "yr": 0.1 * math.sin(t)})
        c.fmu.doStep(t, H)
        us.append(c.get(["u"])[0])
    return us


# ------------------------------------------------------------------ the FMU


def test_the_build_puts_the_shim_in_front_of_pythonfmus_binary_and_validates(fmus):
    for kind, rec in fmus.items():
        ident = rec["model_identifier"]
        assert rec["shim"]["shimmed"] == ["linux64", "win64"] and rec["note"] is None, rec
        assert rec["problems"] == [], rec["problems"]
        with zipfile.ZipFile(rec["path"]) as zf:
            names = set(zf.namelist())
        for plat, ext in (("linux64", ".so"), ("win64", ".dll")):
            assert f"binaries/{plat}/{ident}{ext}" in names and f"binaries/{plat}/{ident}{REAL_SUFFIX}{ext}" in names
    exe = os.path.join(os.path.dirname(sys.executable), "fmutool")
    out = subprocess.run([exe, "-input", fmus["controller"]["path"], "-check"], capture_output=True, text=True)
    text = out.stdout + out.stderr
    assert out.returncode == 0 and "No semantic error" in text and "compliant with FMI-2.0" in text, text


def test_the_model_description_and_pythonfmus_binary_are_unchanged(fmus, tmp_path):
    """The rewrite keeps every entry but the binaries byte for byte; pythonfmu's binary moves, unchanged."""
    import pythonfmu
    rec = fmus["controller"]
    raw = unshimmed_copy(rec["path"], tmp_path / "raw.fmu")
    with zipfile.ZipFile(rec["path"]) as a, zipfile.ZipFile(raw) as b:
        shimmed = {n: a.read(n) for n in a.namelist() if REAL_SUFFIX not in n and not n.startswith("binaries/")}
        plain = {n: b.read(n) for n in b.namelist() if not n.startswith("binaries/")}
        assert shimmed == plain
        real = a.read(f"binaries/linux64/{rec['model_identifier']}{REAL_SUFFIX}.so")
    shipped = os.path.join(os.path.dirname(pythonfmu.__file__), "resources", "binaries", "linux64",
                           "libpythonfmu-export.so")
    with open(shipped, "rb") as fh:
        assert real == fh.read()
    assert validate_fmu(str(raw)) == []


def test_the_cross_compiled_shims_export_every_fmi2_function(fmus, tmp_path):
    rec = fmus["plant"]
    with zipfile.ZipFile(rec["path"]) as zf:
        zf.extractall(tmp_path)
    ident = rec["model_identifier"]
    assert check_exports(tmp_path / "binaries" / "win64" / f"{ident}.dll", "win64") == []
    assert check_exports(tmp_path / "binaries" / "linux64" / f"{ident}.so", "linux64") == []
    # pythonfmu ships no darwin64 binary, so no build makes that shim; it compiles and exports all the same
    from hgadapt.native.compiler import _zig
    from hgadapt.native.pyshim import compile_shim
    mac = compile_shim("{0-1}", ident, "darwin64", tmp_path / f"{ident}.dylib", _zig())
    assert check_exports(mac, "darwin64") == []


def _raw_copy(fmus, tmp_path, name="raw.fmu"):
    return unshimmed_copy(fmus["plant"]["path"], tmp_path / name)


def test_with_no_c_compiler_the_fmu_is_left_unshimmed_with_a_note(fmus, tmp_path, monkeypatch):
    from hgadapt.errors import HgadaptError
    from hgadapt.native import pyshim

    def none():
        raise HgadaptError("no C compiler found")
    monkeypatch.setattr(pyshim, "find_compiler", none)
    raw = _raw_copy(fmus, tmp_path)
    before = raw.read_bytes()
    res = shim_fmu(raw)
    assert res["shimmed"] == [] and res["dropped"] == [] and res["compiler"] is None
    assert res["note"].startswith("no C compiler: the Python FMUs have no status shim")
    assert raw.read_bytes() == before


def test_with_cc_but_no_zig_win64_is_dropped_not_shipped_unshimmed(fmus, tmp_path, monkeypatch):
    from hgadapt.native import pyshim
    from hgadapt.native.compiler import Compiler
    monkeypatch.setattr(pyshim, "_zig", lambda: None)
    monkeypatch.setattr(pyshim, "find_compiler", lambda: Compiler(("cc",), False))
    raw = _raw_copy(fmus, tmp_path)
    res = shim_fmu(raw)
    assert res["shimmed"] == ["linux64"] and res["dropped"] == ["win64"]
    assert "no win64 binary" in res["note"] and "zig" in res["note"]
    with zipfile.ZipFile(raw) as zf:
        assert not [n for n in zf.namelist() if n.startswith("binaries/win64")]
    assert validate_fmu(str(raw)) == []
    inst = FMUInstance(str(raw), "linux_only")        # and it runs, with the shim's statuses
    inst.initialize()
    assert _refused(inst.fmu.getReal, [987654]) == ERROR
    inst.free()


def test_the_build_prints_such_a_note_once(tmp_path, monkeypatch, capsys):
    from hgadapt.cli import main
    from hgadapt.native import pyshim
    monkeypatch.setattr(pyshim, "_zig", lambda: None)
    monkeypatch.setenv("HGADAPT_CC", "cc")
    assert main(["build", "example1", "--runtime", "python", "--kind", "plant", "--kind", "reference",
                 "--out", str(tmp_path)]) == 0
    err = capsys.readouterr().err
    assert err.count("hgadapt: note: the Python FMUs have no win64 binary") == 1, err


# ----------------------------------------------------------- the refusals


def test_fixed_parameter_after_initialization_is_error_and_unchanged(fmus):
    c = _controller(fmus, "fixed")
    assert _refused(c.fmu.setReal, [c.vr["epsilon"]], [0.5]) == ERROR
    assert _last(c) == (ERROR, "epsilon is a fixed parameter: set it before fmi2ExitInitializationMode "
                               "(the value 0.5 was not used; epsilon stays 0.02)")
    assert c.get(["epsilon"]) == [0.02]
    c.free()


def test_setting_an_output_and_unknown_references_are_errors(fmus):
    c = _controller(fmus, "refs")
    assert _refused(c.fmu.setReal, [c.vr["u"]], [1.0]) == ERROR
    assert "is not a real parameter or input" in _last(c)[1]
    assert _refused(c.fmu.getReal, [987654]) == ERROR
    assert _last(c) == (ERROR, "fmi2GetReal: unknown value reference 987654")
    assert _refused(c.fmu.setReal, [987654], [1.0]) == ERROR
    assert _refused(c.fmu.getInteger, [987654]) == ERROR
    assert _refused(c.fmu.setBoolean, [987654], [True]) == ERROR
    # the instance goes on: a good call after the refusals is OK
    c.fmu.doStep(0.0, H)
    assert math.isfinite(c.get(["u"])[0])
    c.free()


def test_setup_experiment_with_a_nan_start_time_is_error(fmus):
    c = FMUInstance(fmus["controller"]["path"], "nan", logging=False)
    assert _refused(c.fmu.setupExperiment, None, float("nan")) == ERROR
    assert "start time nan is not finite" in _last(c)[1]
    c.fmu.setupExperiment(startTime=0.0)       # then a good one is accepted
    c.free(terminate=False)


def test_foreign_and_garbage_states_are_errors_and_change_nothing(fmus):
    plant = FMUInstance(fmus["plant"]["path"], "donor")
    plant.initialize()
    plant.fmu.doStep(0.0, H)
    foreign = plant.fmu.serializeFMUstate(plant.fmu.getFMUstate())
    plant.free()
    c, twin = _controller(fmus, "victim"), _controller(fmus, "twin")
    assert _step(c, 0, 50) == _step(twin, 0, 50)
    state = c.fmu.deSerializeFMUstate(foreign)
    assert _refused(c.fmu.setFMUstate, state) == ERROR
    assert "the state belongs to another FMU" in _last(c)[1]
    garbage = c.fmu.deSerializeFMUstate(b"\x00not an FMU state\xff")
    assert _refused(c.fmu.setFMUstate, garbage) == ERROR
    assert "could not be decoded" in _last(c)[1]
    assert _step(c, 50, 100) == _step(twin, 50, 100)
    c.free()
    twin.free()


def test_invalid_parameters_refuse_exit_initialization_and_then_every_step(fmus):
    c = FMUInstance(fmus["controller"]["path"], "badparam", logging=False)
    c.fmu.setupExperiment(startTime=0.0)
    c.fmu.enterInitializationMode()
    c.set({"epsilon": -1.0})
    assert _refused(c.fmu.exitInitializationMode) == ERROR
    assert _last(c)[1].startswith("parameters refused:") and "epsilon = -1.0 is refused" in _last(c)[1]
    assert c.do_step(0.0, H) == DISCARD
    assert _last(c)[1].startswith("doStep refused:")
    c.free(terminate=False)


def test_a_refused_step_is_discard(fmus):
    c = _controller(fmus, "step")
    assert c.do_step(0.0, H) == OK
    assert c.do_step(0.5, H) == DISCARD
    assert "does not continue the last one" in _last(c)[1]
    assert c.do_step(H, 2 * H) == DISCARD
    assert "differs from the first one" in _last(c)[1]
    assert c.do_step(H, H) == OK
    c.free()


def test_errors_reach_the_logger_with_logging_off_and_warnings_only_with_it_on(fmus):
    c = _controller(fmus, "quiet", logging=False)
    n = len(c.messages)
    assert _refused(c.fmu.setReal, [c.vr["epsilon"]], [0.5]) == ERROR
    assert c.messages[n:] == [(ERROR, "epsilon is a fixed parameter: set it before fmi2ExitInitializationMode "
                                      "(the value 0.5 was not used; epsilon stays 0.02)")]
    # a non-finite measurement: the controller holds u and warns; the call says Warning
    c.set({"y": float("nan")})
    assert c.do_step(0.0, H) == WARNING
    assert [m for m in c.messages if m[0] == WARNING] == []          # not delivered: logging is off
    c.fmu.setDebugLogging(True, [])
    c.set({"y": 0.3})
    assert c.do_step(H, H) == WARNING
    assert c.messages[-1][0] == WARNING and "samples accepted again" in c.messages[-1][1]
    # categories: with logging on only for errors, warnings are held back again
    c.fmu.setDebugLogging(True, ["logStatusError"])
    c.set({"y": float("nan")})
    n = len(c.messages)
    assert c.do_step(2 * H, H) == WARNING and c.messages[n:] == []
    c.free()


def test_a_wrong_guid_is_refused_and_the_message_names_both(fmus, c_host, tmp_path):
    rec = fmus["controller"]
    with zipfile.ZipFile(rec["path"]) as zf:
        zf.extractall(tmp_path)
        guid = ET.fromstring(zf.read("modelDescription.xml")).get("guid")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "LD_PRELOAD")}
    # No libpython is needed: the shim refuses before it loads pythonfmu's binary.
    out = subprocess.run([c_host, str(tmp_path), rec["model_identifier"], "{not-this-one}", "0.001", "3"],
                         capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 1, out.stderr
    assert (f"fmi2Instantiate refused: GUID {{not-this-one}} is not this FMU's ({guid}); use the "
            "modelDescription.xml that came with this binary") in out.stderr
    assert "fmi2Instantiate returned NULL" in out.stderr
    # and through fmpy in this process
    from fmpy.fmi2 import FMU2Slave
    f = FMU2Slave(guid="{wrong}", unzipDirectory=str(tmp_path), modelIdentifier=rec["model_identifier"],
                  instanceName="wrong_guid")
    with pytest.raises(Exception):
        f.instantiate(loggingOn=False)


def test_in_a_c_host_with_logging_off_the_refusal_reaches_the_logger(fmus, c_host, tmp_path):
    rec = fmus["controller"]
    with zipfile.ZipFile(rec["path"]) as zf:
        zf.extractall(tmp_path)
        md = ET.fromstring(zf.read("modelDescription.xml"))
    eps = next(sv.get("valueReference") for sv in md.find("ModelVariables") if sv.get("name") == "epsilon")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}
    env.update(LD_PRELOAD=_libpython(), HGADAPT_FMU_STDERR="0")      # no copy to stderr: only the logger speaks
    out = subprocess.run([c_host, str(tmp_path), rec["model_identifier"], md.get("guid"), "0.001", "3",
                          "-p", f"{eps}=-1"], capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 1, out.stderr
    assert "[host] status 3 logStatusError: parameters refused:" in out.stderr
    assert "fmi2ExitInitializationMode returned status 3" in out.stderr


def test_a_null_instance_is_error_and_the_common_functions_answer_directly(fmus, tmp_path):
    import ctypes
    rec = fmus["controller"]
    with zipfile.ZipFile(rec["path"]) as zf:
        zf.extractall(tmp_path)
    lib = ctypes.CDLL(str(tmp_path / "binaries" / "linux64" / f"{rec['model_identifier']}.so"))
    for name in ("fmi2GetTypesPlatform", "fmi2GetVersion"):
        getattr(lib, name).restype = ctypes.c_char_p
    assert lib.fmi2GetTypesPlatform() == b"default" and lib.fmi2GetVersion() == b"2.0"
    vr, value = (ctypes.c_uint * 1)(0), (ctypes.c_double * 1)()
    assert lib.fmi2DoStep(None, ctypes.c_double(0.0), ctypes.c_double(H), 1) == ERROR
    assert lib.fmi2GetReal(None, vr, ctypes.c_size_t(1), value) == ERROR
    assert lib.fmi2Reset(None) == ERROR
    lib.fmi2FreeInstance(None)                                      # nothing to free, no crash


# ------------------------------------------------------------ the same numbers


def test_a_normal_run_gives_the_same_outputs_with_and_without_the_shim(fmus, tmp_path):
    raw = unshimmed_copy(fmus["controller"]["path"], tmp_path / "raw.fmu")
    a = _controller(fmus, "shimmed", logging=True)
    b = FMUInstance(str(raw), "unshimmed", logging=True)
    b.initialize(parameters={"epsilon": 0.02})
    ua, ub = _step(a, 0, 400), _step(b, 0, 400)
    assert ua == ub and a.messages == [] and b.messages == []
    # and the in-process controller's numbers
    from hgadapt.staging import Prepared
    twin = SampledController(Prepared("example3").design.data(), H, epsilon=0.02)
    expect = []
    for k in range(400):
        t = k * H
        twin.step(0.2 + 0.1 * math.sin(5 * t), [0.1 * math.sin(t), 0.0, 0.0, 0.0])
        expect.append(twin.z[0])
    np.testing.assert_allclose(ua, expect, rtol=1e-12, atol=1e-13)
    a.free()
    b.free()


# ---------------------------------------------------------------- fmi2Fatal

RAISER = textwrap.dedent('''
    from pythonfmu import Fmi2Causality, Fmi2Slave, Real


    class Raiser(Fmi2Slave):
        """Raises in do_step after the first step: pythonfmu answers fmi2Fatal."""

        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.x = 1.0
            self.register_variable(Real("x", causality=Fmi2Causality.output))

        def do_step(self, current_time, step_size):
            if current_time > 0:
                raise RuntimeError("boom")
            return True
''')

DRIVE = textwrap.dedent('''
    import sys
    from fmpy import extract, read_model_description
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import FMU2Slave
    md = read_model_description(sys.argv[1])
    f = FMU2Slave(guid=md.guid, unzipDirectory=extract(sys.argv[1]), modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName="raiser")
    f.instantiate(loggingOn=False)
    f.setupExperiment(startTime=0.0)
    f.enterInitializationMode()
    f.exitInitializationMode()
    f.doStep(0.0, 1.0)
    for call in (lambda: f.doStep(1.0, 1.0), lambda: f.getReal([0]), lambda: f.doStep(1.0, 1.0)):
        try:
            call()
            print("status 0", flush=True)
        except FMICallException as exc:
            print(f"status {exc.status}", flush=True)
    f.freeInstance()
    print("freed", flush=True)
''')


def _said(out):
    """The driver's own lines (fmpy's default logger prints the FMU's messages to stdout too)."""
    return [line for line in out.stdout.splitlines() if line.startswith(("status ", "freed"))]


def test_after_fmi2fatal_the_instance_answers_error_and_is_freed_safely(tmp_path):
    """pythonfmu 0.7.0 keeps its instance after fmi2Fatal, but its fmi2FreeInstance then crashes the
    process (SIGSEGV, measured here on the unshimmed copy); the shim answers every later call with
    fmi2Error without calling pythonfmu, and frees only its own part."""
    from pythonfmu.builder import FmuBuilder
    script = tmp_path / "raiser.py"
    script.write_text(RAISER)
    fmu = FmuBuilder.build_FMU(script, dest=tmp_path)
    assert shim_fmu(fmu)["shimmed"] == ["linux64", "win64"]
    raw = unshimmed_copy(fmu, tmp_path / "raw.fmu")
    drive = tmp_path / "drive.py"
    drive.write_text(DRIVE)
    shimmed = subprocess.run([sys.executable, str(drive), str(fmu)], capture_output=True, text=True, timeout=300)
    assert shimmed.returncode == 0, shimmed.stderr
    assert _said(shimmed) == ["status 4", "status 3", "status 3", "freed"]
    assert "boom" in shimmed.stdout + shimmed.stderr       # the Fatal message reaches the logger, logging off
    assert "refused: this instance returned fmi2Fatal earlier" in shimmed.stdout + shimmed.stderr
    plain = subprocess.run([sys.executable, str(drive), str(raw)], capture_output=True, text=True, timeout=300)
    assert _said(plain) == ["status 4", "status 0", "status 4"]
    assert plain.returncode == -signal.SIGSEGV and "freed" not in plain.stdout


# --------------------------------------------------------------- sanitizers


def test_the_shim_under_address_and_undefined_behaviour_sanitizers_no_report(fmus, tmp_path):
    """The shim compiled with -fsanitize=address,undefined in front of pythonfmu's (uninstrumented)
    binary, driven by the C host (also instrumented) through a run, a reset and a rerun, a refused
    parameter, and a wrong GUID.  ASan's runtime must come first in the process, so it is preloaded
    before libpython.  Its leak checker runs too, with the interpreter's and pythonfmu's allocations
    suppressed (CPython does not free everything at exit): a leak of the shim's own is reported."""
    rec = fmus["controller"]
    with zipfile.ZipFile(rec["path"]) as zf:
        zf.extractall(tmp_path / "fmu")
        md = ET.fromstring(zf.read("modelDescription.xml"))
    ident, guid = rec["model_identifier"], md.get("guid")
    vr = {sv.get("name"): sv.get("valueReference") for sv in md.find("ModelVariables")}
    san = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g", "-O1"]
    lib = tmp_path / "fmu" / "binaries" / "linux64" / f"{ident}.so"
    cc = subprocess.run(["cc"] + FLAGS + san + ["-shared", "-fPIC", f"-I{fmi_headers_dir()}",
                        f'-DHG_PYSHIM_GUID="{guid}"', f'-DHG_PYSHIM_IDENTIFIER="{ident}"', str(SHIM_SOURCE),
                        "-o", str(lib), "-ldl"], capture_output=True, text=True)
    assert cc.returncode == 0, cc.stderr
    exe = tmp_path / "host_san"
    cc = subprocess.run(["cc", "-std=c99", "-Wall", "-Werror"] + san + ["-o", str(exe),
                        os.path.join(REPO, "tests", "c_host", "fmu_host.c"), "-ldl", "-lm"], capture_output=True, text=True)
    assert cc.returncode == 0, cc.stderr
    asan = subprocess.run(["cc", "-print-file-name=libasan.so"], capture_output=True, text=True).stdout.strip()
    assert os.path.isfile(asan), asan
    supp = tmp_path / "lsan.supp"
    supp.write_text("leak:libpython3\nleak:_pythonfmu.so\nleak:_PyObject_Malloc\nleak:_PyMem\nleak:PyMem_\n")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}
    env.update(LD_PRELOAD=f"{asan} {_libpython()}", ASAN_OPTIONS="detect_leaks=1:abort_on_error=0:exitcode=99",
               LSAN_OPTIONS=f"suppressions={supp}", UBSAN_OPTIONS="print_stacktrace=1", HGADAPT_FMU_STDERR="0")

    def run(args, g=guid):
        return subprocess.run([str(exe), str(tmp_path / "fmu"), ident, g] + [str(a) for a in args],
                              capture_output=True, text=True, env=env, timeout=600)

    def clean(out):
        return "runtime error" not in out.stderr and "AddressSanitizer" not in out.stderr \
            and "LeakSanitizer" not in out.stderr

    good = run([H, 300, "-i", f"{vr['y']}=0.3,2,0.1", "-o", vr["u"], "-r", "-l", "-p", f"{vr['epsilon']}=0.02"])
    assert good.returncode == 0 and clean(good), good.stderr[-3000:]
    assert len(good.stdout.split()) == 600
    bad = run([H, 10, "-p", f"{vr['epsilon']}=-1"])
    assert bad.returncode == 1 and clean(bad), bad.stderr[-3000:]
    assert "epsilon = -1.0 is refused" in bad.stderr
    wrong = run([H, 10], g="{wrong}")
    assert wrong.returncode == 1 and clean(wrong), wrong.stderr[-3000:]
    assert "is not this FMU's" in wrong.stderr
