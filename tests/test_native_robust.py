"""Issue 18: a damaged FMU state never crashes a host, fmpy never hangs, no silent wrongs.

The issue's minimal sequences as regression tests (a state zeroed from byte 2896, ``cfg.p = 1000``,
epsilon edited to -1, the step count at LONG_MAX), a state of another instance and design, the end
of endless retries (``fmpy.simulate_fmu`` with its defaults on every FMU of Examples 1-3, both
runtimes, in a bounded wait), the parameters the observer cannot compute with (refused at
initialization with the same message by the native FMU, the Python FMU and the design), the plant's
substep cap and a first sample that cannot be computed.
"""

import json
import math
import os
import struct
import subprocess
import sys

import pytest
from fmpy.fmi1 import FMICallException

from hgadapt.cosim.fmu import FMUInstance
from hgadapt.errors import DesignError
from hgadapt.native.build import build_native

from fmu_fuzz_driver import fix_checksum
from fmu_inprocess import Driver

OK, WARNING, DISCARD, ERROR = 0, 1, 2, 3
EXAMPLES = ("example1", "example2", "example3")
KINDS = ("controller", "plant", "reference")
LONG_MAX = 2 ** 63 - 1


@pytest.fixture(scope="module")
def native(prepared, tmp_path_factory):
    """(kind, example) -> path of the native FMU."""
    out = tmp_path_factory.mktemp("native_robust")
    return {(k, ex): build_native(prepared[ex], k, out, validate=False)["path"] for ex in EXAMPLES for k in KINDS}


def _refused(fn, *args):
    with pytest.raises(FMICallException) as e:
        fn(*args)
    return e.value.status


def _state(c):
    s = c.fmu.getFMUstate()
    blob = bytes(c.fmu.serializeFMUstate(s))
    c.fmu.freeFMUstate(s)
    return blob


def _run(c, k0, k1, h=1e-3):
    rows = []
    for k in range(k0, k1):
        c.set({"y": 0.2 + 0.1 * math.sin(3 * k * h), "yr": 0.1 * math.sin(k * h)})
        rows.append(c.get(["u", "v", "theta_hat_1", "e_hat_1"]))
        c.fmu.doStep(k * h, h)
    return rows


def _refuse_state(c, blob, *expected):
    """`blob` is refused (fmi2Error, a message with every text of `expected`) and the FMU is unchanged."""
    before = _state(c)
    status = _refused(c.fmu.deSerializeFMUstate, blob)
    msg = c.messages[-1]
    assert status == ERROR and msg[0] == ERROR, msg
    for text in expected:
        assert text in msg[1], msg
    assert _state(c) == before
    return msg[1]


# ------------------------------------------------------------------- damaged states


def test_the_issues_damaged_controller_states_are_refused_and_the_fmu_steps_on(native):
    c = FMUInstance(native["controller", "example3"], "c")
    twin = FMUInstance(native["controller", "example3"], "twin")
    for x in (c, twin):
        x.initialize()
        _run(x, 0, 1)
    blob = _state(c)
    assert blob == _state(twin)
    # 1. bytes 2896 to the end zeroed (SIGFPE at k % N with N = 0 before): the checksum; and with the
    #    checksum made to match, the fields
    zeroed = blob[:2896] + bytes(len(blob) - 2896)
    _refuse_state(c, zeroed, "fmi2DeSerializeFMUstate refused: the state is damaged (its checksum")
    _refuse_state(c, fix_checksum(zeroed), "the state is not one this FMU can be in", "the FMU is unchanged")
    # 2. cfg.p = 1000 (a stack-buffer overflow before): the controller's n, m, p (3, 1, 1) follow `configured`
    n_m_p = struct.pack("<iiii", 3, 1, 1, 0)
    assert blob.count(n_m_p) == 1
    at = blob.index(n_m_p)
    p1000 = blob[:at + 8] + struct.pack("<i", 1000) + blob[at + 12:]
    _refuse_state(c, fix_checksum(p1000), "its controller has n, m, p = 3, 1, 1000; the design's are 3, 1, 1")
    # 3. epsilon edited to -1 (accepted before, the controller running on with 0.01): in the parameters, in
    #    the controller's configuration, or in both
    eps = struct.pack("<d", 0.01)
    assert blob.count(eps) >= 2
    minus1 = struct.pack("<d", -1.0)
    first = blob.replace(eps, minus1, 1)
    last = blob[:blob.rindex(eps)] + minus1 + blob[blob.rindex(eps) + 8:]
    for edited in (first, last, blob.replace(eps, minus1)):
        _refuse_state(c, fix_checksum(edited), "the state is not one this FMU can be in")
    assert c.get(["epsilon"]) == [0.01]
    # 4. the step count at LONG_MAX (a signed overflow at the next step before)
    one = struct.pack("<q", 1)
    big = blob.replace(one, struct.pack("<q", LONG_MAX))
    _refuse_state(c, fix_checksum(big), "not within a run")
    # random bytes anywhere, checksum fixed or not: refused, never a crash
    import random
    rnd = random.Random(18)
    for _ in range(200):
        b = bytearray(blob)
        for _ in range(rnd.choice([1, 4, 50])):
            b[rnd.randrange(40, len(b))] = rnd.randrange(256)
        if bytes(b) != blob:
            try:
                c.fmu.freeFMUstate(c.fmu.deSerializeFMUstate(fix_checksum(bytes(b))))
            except FMICallException as e:
                assert e.status == ERROR
    # the FMU is as it was: it steps on exactly like its untouched twin
    assert _run(c, 1, 200) == _run(twin, 1, 200)
    c.free()
    twin.free()


def test_plant_and_reference_states_are_checked_too(native):
    for kind, ex, params in (("plant", "example3", {"y0": 0.3}), ("reference", "example2", {"period": 20.0}),
                             ("reference", "example3", {})):
        c = FMUInstance(native[kind, ex], kind)
        c.initialize(parameters=params)
        for k in range(3):
            c.fmu.doStep(k * 1e-3, 1e-3)
        blob = _state(c)
        three = struct.pack("<q", 3)
        assert three in blob
        _refuse_state(c, fix_checksum(blob.replace(three, struct.pack("<q", LONG_MAX))), "not within a run")
        _refuse_state(c, blob[:-100] + bytes(b ^ 0xFF for b in blob[-100:]), "checksum")
        if kind == "plant":
            # a physical parameter in the state edited away from its parameter's value
            theta = struct.pack("<d", c.get(["theta"])[0])
            edited = blob[:blob.rindex(theta)] + struct.pack("<d", 7.5) + blob[blob.rindex(theta) + 8:]
            _refuse_state(c, fix_checksum(edited), "its plant runs with theta = 7.5")
        else:
            # the generator's amplitude edited away from its parameter's value
            amp = struct.pack("<d", c.get(["amplitude"])[0])
            edited = blob[:blob.rindex(amp)] + struct.pack("<d", 7.5) + blob[blob.rindex(amp) + 8:]
            _refuse_state(c, fix_checksum(edited), "numbers are not the ones its parameters give")
            if ex == "example2":
                # the reference model's step size: its step matrices no longer match
                h = struct.pack("<d", 1e-3)
                _refuse_state(c, fix_checksum(blob.replace(h, struct.pack("<d", 2e-3))),
                              "step matrices are not the ones of its step size")
        state = c.fmu.getFMUstate()
        c.fmu.setFMUstate(state)                      # its own state: accepted
        c.fmu.doStep(3e-3, 1e-3)
        c.free()


def test_a_state_of_another_instance_or_design_is_refused_before_it_is_read(native):
    a = FMUInstance(native["controller", "example3"], "a")
    b = FMUInstance(native["controller", "example2"], "b")
    same = FMUInstance(native["controller", "example3"], "same")
    for x in (a, b, same):
        x.initialize()
        x.fmu.doStep(0.0, 1e-3)
    before = _state(a)
    for other in (b, same):
        assert _refused(a.fmu.setFMUstate, other.fmu.getFMUstate()) == ERROR
        assert "the FMUstate was not made by this instance" in a.messages[-1][1]
        assert "serialize it and deserialize it" in a.messages[-1][1]
    assert _refused(a.fmu.freeFMUstate, b.fmu.getFMUstate()) == ERROR        # and never freed
    # through bytes, the other design is refused by its GUID, the same design's state is accepted
    assert _refused(a.fmu.deSerializeFMUstate, _state(b)) == ERROR
    assert "belongs to another FMU" in a.messages[-1][1] or "bytes" in a.messages[-1][1]
    assert _state(a) == before
    a.fmu.setFMUstate(a.fmu.deSerializeFMUstate(_state(same)))
    for x in (a, b, same):
        x.free()


# -------------------------------------------------------------- no endless retry


def test_a_refused_step_changes_nothing_and_reports_terminated(native):
    from fmpy.fmi2 import fmi2LastSuccessfulTime, fmi2Terminated
    c = FMUInstance(native["controller", "example3"], "c")
    c.initialize(parameters={"sampling_period": 2e-3})
    before = _state(c)
    assert c.fmu.getBooleanStatus(fmi2Terminated) is False
    # not a whole multiple of the sampling period: refused, and so on every retry
    for _ in range(3):
        assert _refused(c.fmu.doStep, 0.0, 3e-3) == DISCARD
        assert "is not a whole multiple of the communication step" in c.messages[-1][1]
        assert c.fmu.getBooleanStatus(fmi2Terminated) is True
        assert c.fmu.getRealStatus(fmi2LastSuccessfulTime) == 0.0
        assert _state(c) == before                  # a refused first step fixes no step size
    c.fmu.doStep(0.0, 1e-3)                          # a master that changes its call may go on
    assert c.fmu.getBooleanStatus(fmi2Terminated) is False
    c.free()


SIMULATE = """
import json, sys, time
from fmpy import simulate_fmu
said = []
t = time.perf_counter()
try:
    r = simulate_fmu(sys.argv[1], logger=lambda c, n, s, cat, m: said.append([s, m.decode()]))
    out = {"end": float(r["time"][-1]), "rows": len(r)}
except Exception as exc:
    out = {"error": f"{type(exc).__name__}: {exc}"}
out["said"] = [m for s, m in said if s >= 2]
print(json.dumps(out))
"""


def _simulate_with_defaults(path):
    env = dict(os.environ, HGADAPT_FMU_STDERR="0")
    run = subprocess.run([sys.executable, "-c", SIMULATE, path], capture_output=True, text=True, timeout=20,
                         env=env)
    assert run.returncode == 0, run.stderr[-2000:]
    return json.loads(run.stdout.strip().splitlines()[-1])


def _check_simulated(kind, ex, got, stop):
    if kind == "controller":
        # fmpy doubles the DefaultExperiment step until the run has at most 1000 steps: beyond the
        # forward-Euler limit, so the first step is refused with the reason and fmpy stops there
        assert got.get("end") == 0.0, got
        assert any(m.startswith("doStep refused: forward-Euler observer unstable") for m in got["said"]), got
    else:
        assert got.get("end", -1) > 0.99 * stop and got["said"] == [], got


@pytest.mark.parametrize("ex", EXAMPLES)
def test_simulate_fmu_with_its_defaults_returns_for_every_native_fmu(native, prepared, ex):
    stop = prepared[ex].payload["controller"]["stop_time"]
    for kind in KINDS:
        _check_simulated(kind, ex, _simulate_with_defaults(native[kind, ex]), stop)


@pytest.mark.parametrize("ex", EXAMPLES)
def test_simulate_fmu_with_its_defaults_returns_for_every_python_fmu(built, prepared, ex):
    stop = prepared[ex].payload["controller"]["stop_time"]
    for kind in KINDS:
        _check_simulated(kind, ex, _simulate_with_defaults(built[ex][kind]["path"]), stop)


@pytest.mark.parametrize("ex", EXAMPLES)
def test_the_default_experiment_step_is_one_every_fmu_accepts(native, prepared, ex):
    step = prepared[ex].payload["controller"]["default_step"]
    assert step <= prepared[ex].payload["controller"]["stop_time"]
    for kind in KINDS:
        c = FMUInstance(native[kind, ex], kind)
        assert c.md.defaultExperiment.stepSize == str(step) or float(c.md.defaultExperiment.stepSize) == step
        c.initialize()
        for k in range(3):
            c.fmu.doStep(k * step, step)
        c.free()


# ----------------------------------------- parameters the discretization cannot compute with


EPSILON_CASES = [(e, m, ts) for e in (5e-324, 1e-300, 1e-154, 1.4e-154, 1.5e-154, 1e-100, 0.01, 6.7e153, 6.8e153,
                                      1e308)
                 for m in ("forward_euler", "zoh", "backward_euler", "bilinear") for ts in (0.0, 1e-3, 1e200, 1e208)]


def _native_init_message(path, params):
    c = FMUInstance(path, "eps")
    try:
        c.initialize(parameters=params)
        return None
    except FMICallException as e:
        assert e.status == ERROR
        return c.messages[-1][1]
    finally:
        c.free()


def test_the_native_fmu_the_python_fmu_and_the_design_refuse_the_same_epsilons_with_one_message(
        native, prepared, tmp_path):
    """Back to back: each (epsilon, method, sampling period) refused by both FMUs alike, with one text."""
    from hgadapt.observer import epsilon_problem
    prep = prepared["example3"]
    refused = 0
    for i, (eps, method, ts) in enumerate(EPSILON_CASES):
        params = {"epsilon": eps, "observer_method": method, "sampling_period": ts}
        nat = _native_init_message(native["controller", "example3"], params)
        d = Driver(prep, "controller", tmp_path / f"d{i}")
        d.init(**params)
        errors = d.messages(ERROR)
        py = errors[-1] if errors else None
        assert nat == py, (eps, method, ts)
        rule = epsilon_problem(eps, 3)
        if rule:
            assert nat == f"parameters refused: {rule}. The FMU will not step; set valid values after fmi2Reset."
        refused += nat is not None
        try:
            prep.example.design(epsilon=eps, search=False)
            assert rule is None, eps
        except DesignError as exc:
            assert str(exc) == rule
    assert 0 < refused < len(EPSILON_CASES)
    # the issue's cases, by name
    zoh = _native_init_message(native["controller", "example3"], {"epsilon": 5e-324, "observer_method": "zoh"})
    assert "epsilon = 5e-324 is refused" in zoh
    assert "epsilon = 1e-300 is refused" in _native_init_message(native["controller", "example3"], {"epsilon": 1e-300})
    ratio = _native_init_message(native["controller", "example3"], {"epsilon": 1e-100, "sampling_period": 1e300})
    assert "epsilon = 1e-100 is refused for T = 1e+300: T/epsilon = inf is not a finite normal number" in ratio
    big = _native_init_message(native["controller", "example3"], {"epsilon": 1e-100, "sampling_period": 1e208})
    assert "epsilon = 1e-100 is refused for T = 1e+208: the forward_euler observer's step matrices are not finite" \
        in big
    tpow = _native_init_message(native["controller", "example3"], {"epsilon": 1e-100, "sampling_period": 1e200,
                                                                    "observer_method": "zoh"})
    assert "sampling period T = 1e+200 is refused: T^2 overflows" in tpow


def test_design_refuses_an_epsilon_the_observer_cannot_compute_with_exit_2_naming_it(tmp_path, capsys):
    from hgadapt.cli import main
    assert main(["design", "example3", "--epsilon", "1e308", "--out", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err
    assert "epsilon = 1e+308 is refused" in err and "choose epsilon between 1.49e-154 and 6.7e+153" in err
    assert "Traceback" not in err and not (tmp_path / "d").exists()


def test_a_first_sample_the_controller_cannot_compute_ends_the_run_in_both_runtimes(native, prepared, tmp_path):
    """No sample accepted yet, and this one, from finite inputs, overflows: an error, not a Warning with OK.
    (State feedback: the first sample's error y - y_r is inf; an observer's first sample uses its start.)"""
    from fmpy.fmi2 import fmi2Terminated
    inputs = {"y": 1e308, "yr": -1e308}
    c = FMUInstance(native["controller", "example3"], "c")
    c.initialize(parameters={"state_feedback": True})
    c.set(inputs)
    assert _refused(c.fmu.doStep, 0.0, 1e-3) == DISCARD
    msg = c.messages[-1]
    assert msg[0] == ERROR and msg[1].startswith("doStep refused: t = 0: the controller cannot compute: no sample")
    assert c.fmu.getBooleanStatus(fmi2Terminated) is True
    d = Driver(prepared["example3"], "controller", tmp_path).init(state_feedback=True)
    d.set(**inputs)
    assert d.step(0.0, 1e-3) is False
    assert d.messages(ERROR)[-1] == msg[1]
    # a non-finite measurement is still refused sample by sample, held, with a warning
    c.set({"y": float("nan"), "yr": 0.0})
    c.fmu.doStep(0.0, 1e-3)
    assert c.get(["measurement_invalid"]) == [True]
    c.free()


# --------------------------------------------------------------------- the plant's cap


def test_the_plant_refuses_a_step_beyond_its_substep_cap_naming_h_and_the_cap(native, prepared, tmp_path):
    p = FMUInstance(native["plant", "example3"], "p")
    p.initialize()
    d = Driver(prepared["example3"], "plant", tmp_path).init()
    for h in (1e6, 1e300):
        assert _refused(p.fmu.doStep, 0.0, h) == DISCARD
        msg = p.messages[-1][1]
        assert f"h = {h!r} needs" in msg and "more than the cap of 10000000" in msg, msg
        assert "use a communication step of at most 10000.0" in msg
        assert d.step(0.0, h) is False and d.messages(ERROR)[-1] == msg        # the Python plant: no hang
    # the communication point first, whatever the step size
    assert _refused(p.fmu.doStep, -1.0, 1e6) == DISCARD
    assert "communication point -1.0 does not continue the last one (expected the start time t = 0.0)" in \
        p.messages[-1][1]
    assert d.step(-1.0, 1e6) is False and d.messages(ERROR)[-1] == p.messages[-1][1]
    p.fmu.doStep(0.0, 1.0)                             # 1000 substeps: within the cap
    assert d.step(0.0, 1.0) is True
    assert p.get(["y"]) == [d.get("y")]
    p.free()
