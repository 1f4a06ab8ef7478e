"""The pythonfmu FMUs (``hgadapt build --runtime python``) answer every call as the native FMUs do.

pythonfmu 0.7.0's binary returns fmi2OK whenever the Python callback returns, so the
refusals of hgadapt/fmu/slave.py used to reach the host only as logged Errors; and it
trusts every pointer, the calling sequence and every buffer size.  The status shim
(hgadapt/native/c/hg_pyshim.c, put in front of pythonfmu's binary by
hgadapt/native/pyshim.py) answers as the native FMUs do: fmi2Error, fmi2Discard for a
refused step, NULL from fmi2Instantiate for a wrong GUID, with the message delivered even
when the host instantiated with loggingOn = false; NULL pointers, out-of-order calls,
short buffers and foreign state bytes refused before pythonfmu sees them (the audit of
tests/fmi_audit.py, run on the native and the Python FMUs side by side).

The shim is one binary for every FMU (the GUID and the identifier are read when it runs),
compiled once and cached (``<cache>/pyshim``).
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
from hgadapt.native.pyshim import (GUID_FILE, REAL_SUFFIX, SHIM_SOURCE, compile_shim, shim_cache_dir, shim_fmu,
                                   unshimmed_copy)
from hgadapt.sampled import SampledController

import fmi_audit
from conftest import REPO

OK, WARNING, DISCARD, ERROR, FATAL = 0, 1, 2, 3, 4
H = 1e-3


KINDS = ("controller", "plant", "reference")
OTHER = {"controller": "plant", "plant": "controller", "reference": "plant"}    # whose states are foreign


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    """kind -> build record of Example 3's FMUs, built as `hgadapt build --runtime python` does."""
    out = tmp_path_factory.mktemp("pyshim")
    return {r["kind"]: r for r in build_target("example3", str(out), kinds=KINDS, runtime="python")}


@pytest.fixture(scope="module")
def native_fmus(tmp_path_factory):
    """kind -> build record of Example 3's native FMUs (the reference the Python FMUs answer like)."""
    out = tmp_path_factory.mktemp("native")
    return {r["kind"]: r for r in build_target("example3", str(out), kinds=KINDS, runtime="native")}


def _unzip(path, folder):
    with zipfile.ZipFile(path) as zf:
        zf.extractall(folder)
    return folder


@pytest.fixture(scope="module")
def folders(fmus, native_fmus, tmp_path_factory):
    """(runtime, kind) -> the unzipped FMU."""
    root = tmp_path_factory.mktemp("unzipped")
    table = {}
    for runtime, recs in (("python", fmus), ("native", native_fmus)):
        for kind, rec in recs.items():
            table[runtime, kind] = _unzip(rec["path"], root / f"{runtime}_{kind}")
    return table


@pytest.fixture(scope="module")
def binaries(folders):
    """(runtime, kind) -> fmi_audit.Binary: each FMU's linux64 binary, loaded once by ctypes."""
    return {key: fmi_audit.Binary(folder) for key, folder in folders.items()}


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
    """The rewrite keeps every entry but the binaries byte for byte and adds the GUID file; pythonfmu's
    binary moves, unchanged."""
    import pythonfmu
    rec = fmus["controller"]
    raw = unshimmed_copy(rec["path"], tmp_path / "raw.fmu")
    with zipfile.ZipFile(rec["path"]) as a, zipfile.ZipFile(raw) as b:
        shimmed = {n: a.read(n) for n in a.namelist() if REAL_SUFFIX not in n and not n.startswith("binaries/")}
        plain = {n: b.read(n) for n in b.namelist() if not n.startswith("binaries/")}
        guid = ET.fromstring(plain["modelDescription.xml"]).get("guid")
        assert shimmed.pop(GUID_FILE) == (guid + "\n").encode()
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
    mac = compile_shim("darwin64", _zig())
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
    assert _refused(c.fmu.deSerializeFMUstate, foreign) == ERROR
    assert "fmi2DeSerializeFMUstate refused: the state belongs to another FMU" in _last(c)[1]
    assert _refused(c.fmu.deSerializeFMUstate, b"\x00not an FMU state\xff") == ERROR
    assert _last(c)[1] == "fmi2DeSerializeFMUstate refused: the bytes are not an hgadapt FMU state of this format"
    own = bytearray(c.fmu.serializeFMUstate(c.fmu.getFMUstate()))
    own[len(own) // 2] ^= 1                      # one bit of pythonfmu's part: the checksum tells
    assert _refused(c.fmu.deSerializeFMUstate, bytes(own)) == ERROR
    assert "the state is damaged (its checksum does not match)" in _last(c)[1]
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


def test_the_shim_under_address_and_undefined_behaviour_sanitizers_no_report(fmus, folders, tmp_path):
    """The shim compiled with -fsanitize=address,undefined in front of pythonfmu's (uninstrumented)
    binary, driven by the C host (also instrumented) through a run with the FMU state taken,
    serialized, read back, set and freed after every step, a reset and a rerun, a refused
    parameter, and a wrong GUID; then through every call of the audit (tests/fmi_audit.py: NULL
    pointers, out-of-order calls, short buffers, foreign bytes) from a Python process.  ASan's
    runtime must come first in the process, so it is preloaded (before libpython, in the C host).
    In the C host its leak checker runs too, with the interpreter's and pythonfmu's allocations
    suppressed (CPython does not free everything at exit): a leak of the shim's own is reported."""
    rec = fmus["controller"]
    with zipfile.ZipFile(rec["path"]) as zf:
        zf.extractall(tmp_path / "fmu")
        md = ET.fromstring(zf.read("modelDescription.xml"))
    ident, guid = rec["model_identifier"], md.get("guid")
    vr = {sv.get("name"): sv.get("valueReference") for sv in md.find("ModelVariables")}
    san = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g", "-O1"]
    lib = tmp_path / "fmu" / "binaries" / "linux64" / f"{ident}.so"
    cc = subprocess.run(["cc"] + FLAGS + san + ["-shared", "-fPIC", f"-I{fmi_headers_dir()}", f"-I{SHIM_SOURCE.parent}",
                        str(SHIM_SOURCE), "-o", str(lib), "-ldl"], capture_output=True, text=True)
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

    good = run([H, 300, "-i", f"{vr['y']}=0.3,2,0.1", "-o", vr["u"], "-r", "-l", "-s", "-p", f"{vr['epsilon']}=0.02"])
    assert good.returncode == 0 and clean(good), good.stderr[-3000:]
    assert len(good.stdout.split()) == 600
    plain = run([H, 300, "-i", f"{vr['y']}=0.3,2,0.1", "-o", vr["u"], "-r", "-p", f"{vr['epsilon']}=0.02"])
    assert plain.returncode == 0 and plain.stdout == good.stdout      # restoring the state it had changes nothing
    bad = run([H, 10, "-p", f"{vr['epsilon']}=-1"])
    assert bad.returncode == 1 and clean(bad), bad.stderr[-3000:]
    assert "epsilon = -1.0 is refused" in bad.stderr
    wrong = run([H, 10], g="{wrong}")
    assert wrong.returncode == 1 and clean(wrong), wrong.stderr[-3000:]
    assert "is not this FMU's" in wrong.stderr
    # every call of the audit, from Python (no leak check: the interpreter's own allocations)
    penv = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}
    penv.update(LD_PRELOAD=asan, ASAN_OPTIONS="detect_leaks=0:abort_on_error=0:exitcode=99",
                UBSAN_OPTIONS="print_stacktrace=1", HGADAPT_FMU_STDERR="0")
    audit = subprocess.run([sys.executable, os.path.join(REPO, "tests", "fmi_audit.py"), str(tmp_path / "fmu"),
                            str(folders["python", "plant"])], capture_output=True, text=True, env=penv, timeout=600)
    assert audit.returncode == 0 and clean(audit), audit.stdout[-3000:] + audit.stderr[-3000:]
    assert audit.stdout.count(", 0 problems") == len(fmi_audit.CASES), audit.stdout


# ------------------------------------------------- the C edge: the audit of issue 18


@pytest.mark.parametrize("kind", KINDS)
def test_every_call_of_the_audit_answers_as_the_native_fmu_does(binaries, kind):
    """Each case of tests/fmi_audit.py (NULL pointers, the calling sequence, buffer sizes, foreign
    bytes, status inquiries, refused parameters) on the native FMU and on the Python FMU of the same
    design: the same status for every call, each refusal with a message naming the function, and
    afterwards the same outputs as an untouched twin (a refused call changes nothing)."""
    for case in fmi_audit.CASES:
        native = fmi_audit.run_case(case, binaries["native", kind], binaries["native", OTHER[kind]])
        python = fmi_audit.run_case(case, binaries["python", kind], binaries["python", OTHER[kind]])
        assert native[1] == [] and python[1] == [], (case.__name__, native[1], python[1])
        assert python[0] == native[0], case.__name__
    assert fmi_audit.case_instantiate(binaries["python", kind]) == fmi_audit.case_instantiate(binaries["native", kind])
    assert not any(ok for _, ok in fmi_audit.case_instantiate(binaries["python", kind]))


def _instantiate(b, uri):
    b.messages.clear()
    c = b.instantiate(b"where", uri=uri)
    return c, (b.messages[-1][1] if b.messages else "")


def test_a_null_empty_or_missing_resource_location_is_refused_with_the_reason(binaries, folders, tmp_path):
    """pythonfmu needs the resources folder (its Python code is there) and crashed on a NULL one; the
    shim refuses each location it cannot use, naming it, before pythonfmu sees it."""
    b = binaries["python", "plant"]
    empty = tmp_path / "empty" / "resources"
    empty.mkdir(parents=True)
    cases = [(False, "fmi2Instantiate refused: the resource location is NULL; this FMU runs Python code"),
             (b"", "fmi2Instantiate refused: the resource location is empty"),
             (b"http://example.com/x/resources", "the resource location http://example.com/x/resources is not a "
                                                 "file: URI"),
             ((tmp_path / "nowhere").as_uri().encode(), "names no folder"),
             (empty.as_uri().encode(), "hgadapt_shim_guid.txt: the resource location " + str(empty) +
              " is not the resources folder of this FMU"),
             (b"file://otherhost/x/resources", "names the host otherhost; only local folders can be used"),
             (b"file:///tmp/%zz", "has a malformed %-escape"),
             (b"file:relative/resources", "has no absolute path")]
    for uri, said in cases:
        c, msg = _instantiate(b, uri)
        assert not c and said in msg, (uri, msg)
    # a native FMU needs no resources: it accepts what the Python FMU must refuse
    native = binaries["native", "plant"]
    c = native.instantiate(b"where", uri=False)
    assert c
    native.fmi2FreeInstance(c)


def test_every_form_of_a_local_file_uri_is_read(binaries, folders, tmp_path):
    """file:/p, file://localhost/p, a trailing slash and a percent-encoded folder name all name the
    same resources folder, and the FMU runs from it."""
    import shutil
    spaced = tmp_path / "a folder with spaces"
    shutil.copytree(folders["python", "plant"], spaced)
    b = binaries["python", "plant"]
    res = str(folders["python", "plant"] / "resources")
    for uri in ("file:" + res, "file://localhost" + res, "file://" + res + "/", (spaced / "resources").as_uri()):
        assert "%20" in uri or " " not in uri
        c, msg = _instantiate(b, uri.encode())
        assert c, (uri, msg)
        run = fmi_audit.Run(b, c)
        run.start(3)
        assert run.outputs()[0] == OK
        b.fmi2FreeInstance(c)


def test_the_guid_is_read_from_the_fmus_resources_when_it_runs(folders, tmp_path):
    """One shim binary for every FMU: the GUID it checks is the one in the FMU it sits in, in
    resources/ (a host may unzip only binaries/ and resources/, as fmpy's simulate_fmu does)."""
    import shutil
    copy = shutil.copytree(folders["python", "reference"], tmp_path / "edited")
    old = ET.parse(copy / "modelDescription.xml").getroot().get("guid")
    assert (copy / GUID_FILE).read_text() == old + "\n"
    b = fmi_audit.Binary(copy)
    (copy / GUID_FILE).write_text("{edited-0001}\r\n")
    (copy / "modelDescription.xml").unlink()
    c = b.instantiate(guid=old.encode())
    assert not c and b.messages[-1][1] == (f"fmi2Instantiate refused: GUID {old} is not this FMU's ({{edited-0001}}); "
                                           "use the modelDescription.xml that came with this binary")
    c = b.instantiate(guid=b"{edited-0001}")
    assert c
    run = fmi_audit.Run(b, c)
    run.start(2)
    b.fmi2FreeInstance(c)
    (copy / GUID_FILE).unlink()
    c = b.instantiate(guid=b"{edited-0001}")
    assert not c and "cannot read " + str(copy / GUID_FILE) in b.messages[-1][1]


def test_plain_fmpy_simulate_fmu_runs_a_python_fmu(fmus):
    """fmpy.simulate_fmu unzips only binaries/ and resources/; the shim finds all it needs there."""
    from fmpy import simulate_fmu
    res = simulate_fmu(fmus["reference"]["path"], stop_time=0.01)
    assert len(res) > 10 and np.all(np.isfinite(res["yr"]))


def test_the_shim_is_one_cached_binary_for_every_fmu_and_has_no_guid_in_it(fmus):
    shims = {}
    for kind, rec in fmus.items():
        ident = rec["model_identifier"]
        with zipfile.ZipFile(rec["path"]) as zf:
            guid = ET.fromstring(zf.read("modelDescription.xml")).get("guid")
            for plat, ext in (("linux64", ".so"), ("win64", ".dll")):
                shims[kind, plat] = zf.read(f"binaries/{plat}/{ident}{ext}")
                assert guid.encode() not in shims[kind, plat] and ident.encode() not in shims[kind, plat]
    for plat in ("linux64", "win64"):
        assert len({shims[k, plat] for k in KINDS}) == 1
        cached = list(shim_cache_dir().glob(f"hg_pyshim-{plat}-*"))
        assert shims["plant", plat] in {p.read_bytes() for p in cached}


# -------------------------------------------------------------- the cache


def test_the_cache_folder_follows_the_environment(monkeypatch, tmp_path):
    from hgadapt.native.compiler import cache_root
    monkeypatch.delenv("HGADAPT_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_root() == str(tmp_path / "xdg" / "hgadapt")
    monkeypatch.setenv("HGADAPT_CACHE_DIR", str(tmp_path / "mine"))
    assert cache_root() == str(tmp_path / "mine") and shim_cache_dir() == tmp_path / "mine" / "pyshim"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.delenv("HGADAPT_CACHE_DIR")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache_root() == str(tmp_path / "home" / ".cache" / "hgadapt")


def test_the_shim_is_compiled_once_and_a_cached_one_needs_no_compiler(fmus, monkeypatch, tmp_path):
    from hgadapt.native import pyshim
    from hgadapt.native.compiler import Compiler
    monkeypatch.setenv("HGADAPT_CACHE_DIR", str(tmp_path / "cache"))
    cc = Compiler(("cc",), False)
    calls = []
    compile_ = Compiler.compile

    def counting(self, *args, **kwargs):
        calls.append(kwargs.get("platform"))
        return compile_(self, *args, **kwargs)
    monkeypatch.setattr(Compiler, "compile", counting)
    first = compile_shim("linux64", cc)
    assert calls == ["linux64"] and first.parent == tmp_path / "cache" / "pyshim"
    assert compile_shim("linux64", cc) == first and calls == ["linux64"]
    assert [p.name for p in first.parent.iterdir()] == [first.name]           # no half-written leftovers
    # a shim FMU built now compiles nothing for linux64: the binary comes from the cache
    monkeypatch.setattr(pyshim, "_zig", lambda: None)
    monkeypatch.setattr(pyshim, "find_compiler", lambda: cc)
    raw = _raw_copy(fmus, tmp_path)
    assert shim_fmu(raw)["shimmed"] == ["linux64"] and calls == ["linux64"]
    with zipfile.ZipFile(raw) as zf:
        assert zf.read(f"binaries/linux64/{fmus['plant']['model_identifier']}.so") == first.read_bytes()
    # another shim source is another entry
    edited = tmp_path / "hg_pyshim.c"
    edited.write_text(SHIM_SOURCE.read_text() + "\n/* edited */\n")
    monkeypatch.setattr(pyshim, "SHIM_SOURCE", edited)
    other = compile_shim("linux64", cc)
    assert other != first and calls == ["linux64", "linux64"]


def test_builds_side_by_side_fill_the_cache_whole(monkeypatch, tmp_path):
    """Four builds compiling the same shim at once into an empty cache: each gets a whole binary,
    one entry remains, and no temporary file is left."""
    from concurrent.futures import ThreadPoolExecutor
    from hgadapt.native.compiler import Compiler
    monkeypatch.setenv("HGADAPT_CACHE_DIR", str(tmp_path / "cache"))
    cc = Compiler(("cc",), False)
    with ThreadPoolExecutor(max_workers=4) as pool:
        paths = list(pool.map(lambda _: compile_shim("linux64", cc), range(4)))
    assert len(set(paths)) == 1
    assert [p.name for p in paths[0].parent.iterdir()] == [paths[0].name]
    assert check_exports(paths[0], "linux64") == []


def test_every_zig_installation_of_one_version_compiles_with_one_library_folder(monkeypatch, tmp_path):
    """zig keys its cache by the path of its library folder: two installations of one version get
    the same path (hard links to the first one's files, which outlive it) and the same cache."""
    from concurrent.futures import ThreadPoolExecutor
    from hgadapt.native import compiler
    monkeypatch.setenv("HGADAPT_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("ZIG_LIB_DIR", raising=False)
    installs = []
    for name in ("venv1", "venv2"):
        lib = tmp_path / name / "ziglang" / "lib"
        (lib / "std").mkdir(parents=True)
        (lib / "std" / "std.zig").write_text("// std\n")
        (lib / "libc").mkdir()
        (lib / "libc" / "crt.c").write_text("int x;\n")
        installs.append(lib)
    monkeypatch.setattr(compiler, "zig_version", lambda: "9.9.9")
    monkeypatch.setattr(compiler, "_zig_lib", lambda: str(installs[0]))
    with ThreadPoolExecutor(max_workers=3) as pool:         # three builds at once, one folder made
        envs = list(pool.map(lambda _: compiler.zig_environment(), range(3)))
    folder = tmp_path / "cache" / "zig-9.9.9"
    assert all(e == envs[0] for e in envs)
    assert envs[0] == {"ZIG_GLOBAL_CACHE_DIR": str(folder / "cache"), "ZIG_LOCAL_CACHE_DIR": str(folder / "local"),
                       "ZIG_LIB_DIR": str(folder / "lib")}
    assert sorted(p.name for p in folder.iterdir()) == ["lib"]
    assert (folder / "lib" / "libc" / "crt.c").read_text() == "int x;\n"
    assert os.path.samefile(folder / "lib" / "std" / "std.zig", installs[0] / "std" / "std.zig")
    monkeypatch.setattr(compiler, "_zig_lib", lambda: str(installs[1]))
    assert compiler.zig_environment() == envs[0]            # the second installation: the same paths
    import shutil
    shutil.rmtree(tmp_path / "venv1")                       # the first environment removed: still whole
    assert (folder / "lib" / "std" / "std.zig").read_text() == "// std\n"
    monkeypatch.setenv("ZIG_LIB_DIR", str(installs[1]))     # the caller's choice is kept
    assert "ZIG_LIB_DIR" not in compiler.zig_environment()


def test_a_string_that_is_not_utf8_is_refused_not_fatal(binaries):
    """pythonfmu cannot decode such a string and answers fmi2Fatal (the instance is lost); the shim
    refuses it with fmi2Error and the FMU goes on."""
    import ctypes
    b = binaries["python", "controller"]
    c = b.instantiate(b"utf8")
    run = fmi_audit.Run(b, c)
    run.setup()
    run.enter()
    vr = fmi_audit.vrs([b.variables["observer_method"].valueReference])
    assert b.fmi2SetString(c, vr, 1, (ctypes.c_char_p * 1)(b"zoh\xff")) == ERROR
    assert b.messages[-1][1] == (f"fmi2SetString refused: the value for reference {vr[0]} is not UTF-8")
    run.exit()
    run.step(3)
    assert run.outputs()[0] == OK
    b.fmi2FreeInstance(c)


def test_a_refused_step_asks_the_master_to_end_the_run_until_a_step_is_done(binaries):
    """A refused fmi2DoStep (fmi2Discard) changed nothing, and the same call would be refused again:
    fmi2Terminated is true until a step is done, after fmi2Reset or fmi2SetFMUstate false again
    (the rule of the hardened hg_fmi2.c), so that fmpy ends the run instead of retrying for ever."""
    import ctypes
    b = binaries["python", "plant"]
    c = b.instantiate(b"ends")
    run = fmi_audit.Run(b, c)
    run.start(2)

    def terminated():
        v = ctypes.c_int(-1)
        assert b.fmi2GetBooleanStatus(c, fmi_audit.TERMINATED, ctypes.byref(v)) == OK
        return v.value
    assert terminated() == 0
    st = ctypes.c_void_p()
    assert b.fmi2GetFMUstate(c, ctypes.byref(st)) == OK
    assert b.fmi2DoStep(c, 9 * b.h, b.h, 1) == DISCARD and terminated() == 1
    assert b.fmi2DoStep(c, 9 * b.h, b.h, 1) == DISCARD and terminated() == 1
    run.step(1)
    assert terminated() == 0
    assert b.fmi2DoStep(c, 0.0, 2 * b.h, 1) == DISCARD and terminated() == 1
    assert b.fmi2SetFMUstate(c, st) == OK and terminated() == 0
    assert b.fmi2DoStep(c, 0.0, b.h, 1) == DISCARD and terminated() == 1
    assert b.fmi2Reset(c) == OK and terminated() == 0
    assert b.fmi2FreeFMUstate(c, ctypes.byref(st)) == OK
    b.fmi2FreeInstance(c)


def test_an_instance_takes_back_only_the_states_it_made(binaries):
    """As the hardened hg_fmi2.c: another instance's FMUstate pointer is refused (never read) by every
    state call; serialized and deserialized, the state moves; a state the host does not free is freed
    by fmi2FreeInstance (the ASan test's C host leaves one per run, with the leak checker on)."""
    import ctypes
    b = binaries["python", "controller"]
    one, two = b.instantiate(b"one"), b.instantiate(b"two")
    r1, r2 = fmi_audit.Run(b, one), fmi_audit.Run(b, two)
    r1.start(3)
    r2.start(1)
    st = ctypes.c_void_p()
    assert b.fmi2GetFMUstate(one, ctypes.byref(st)) == OK
    said = ("the FMUstate was not made by this instance (by its fmi2GetFMUstate or fmi2DeSerializeFMUstate), "
            "or was freed; to move a state between instances, serialize it and deserialize it in the other")
    n = ctypes.c_size_t()
    for name, call in [("fmi2SetFMUstate", lambda: b.fmi2SetFMUstate(two, st)),
                       ("fmi2FreeFMUstate", lambda: b.fmi2FreeFMUstate(two, ctypes.byref(st))),
                       ("fmi2SerializedFMUstateSize", lambda: b.fmi2SerializedFMUstateSize(two, st, ctypes.byref(n))),
                       ("fmi2SerializeFMUstate", lambda: b.fmi2SerializeFMUstate(two, st, ctypes.create_string_buffer(9),
                                                                                 9)),
                       ("fmi2GetFMUstate", lambda: b.fmi2GetFMUstate(two, ctypes.byref(st)))]:
        assert call() == ERROR and b.messages[-1][1] == f"{name} refused: {said}", name
    audit = fmi_audit.Audit(b, one)
    raw = audit.serialize(st)
    moved = ctypes.c_void_p()
    assert b.fmi2DeSerializeFMUstate(two, raw, len(raw), ctypes.byref(moved)) == OK
    assert b.fmi2SetFMUstate(two, moved) == OK
    r2.k = 3
    r1.finish()
    r2.finish()
    assert r1.outputs() == r2.outputs()                      # two continues from one's state
    assert b.fmi2FreeFMUstate(one, ctypes.byref(st)) == OK
    assert b.fmi2FreeFMUstate(one, ctypes.byref(st)) == OK   # *st is NULL now: nothing to free
    b.fmi2FreeInstance(one)
    b.fmi2FreeInstance(two)                                  # frees `moved`, which the host left


# ------------------------------------------------------------------ issue 18: both runtimes answer alike

@pytest.mark.parametrize("runtime", ["python", "native"])
def test_a_refused_get_computes_nothing_and_a_warning_is_the_calls_status(fmus, native_fmus, runtime):
    """A get with an unknown value reference is refused before the outputs are brought up to date (the
    Python FMU sampled first, so the step after it no longer warned); a call that logs a Warning returns
    fmi2Warning with logging off too (the native FMU returned fmi2OK)."""
    recs = fmus if runtime == "python" else native_fmus
    c = FMUInstance(recs["controller"]["path"], f"refused_get_{runtime}", logging=False)
    c.initialize(parameters={"epsilon": 0.02})
    c.set({"y": float("nan")})
    assert _refused(c.fmu.getReal, [c.vr["u"], 99999]) == ERROR
    assert "unknown value reference 99999" in _last(c)[1]
    assert c.do_step(0.0, H) == WARNING             # the refused sample is this step's, and it says so
    c.set({"y": 0.3})
    assert c.do_step(H, H) == WARNING               # samples accepted again: a Warning
    assert c.do_step(2 * H, H) == OK
    c.free()


@pytest.mark.parametrize("runtime", ["python", "native"])
def test_a_state_taken_in_initialization_with_values_the_design_refuses_restores(fmus, native_fmus, runtime):
    """Values may be anything until fmi2ExitInitializationMode: a state taken then is a state of this FMU
    and restores (the Python controller rebuilt its controller from them and refused the state)."""
    recs = fmus if runtime == "python" else native_fmus
    c = FMUInstance(recs["controller"]["path"], f"init_state_{runtime}", logging=False)
    c.fmu.setupExperiment(startTime=0.0)
    c.fmu.enterInitializationMode()
    c.get(["u"])                                    # the outputs of the values so far (a controller made)
    c.fmu.setReal([c.vr["gamma_1"]], [-math.inf])   # refused only when initialization ends
    state = c.fmu.getFMUstate()
    c.fmu.setReal([c.vr["gamma_1"]], [10.0])
    c.fmu.setFMUstate(state)                        # raises on a refusal
    assert c.get(["gamma_1"]) == [-math.inf]
    assert _refused(c.fmu.exitInitializationMode) == ERROR
    assert "gamma_1 = -inf is refused" in _last(c)[1]
    c.fmu.freeFMUstate(state)
    c.free(terminate=False)
