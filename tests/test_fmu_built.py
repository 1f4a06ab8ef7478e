"""Tier 2: the FMUs `hgadapt build` writes, run through fmpy and through a C host of our own."""

import json
import math
import os
import subprocess
import sys
import sysconfig

import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu
from scipy.integrate import solve_ivp

from hgadapt.cosim.fmu import FMUInstance
from hgadapt.sampled import SampledController, simulate_sampled

from conftest import REPO, TARGETS

DISCARD = 2


def yref(t, n, a=0.1):
    return [a * math.sin(t + 0.5 * math.pi * k) for k in range(n + 1)]


def ref_names(n):
    return ["yr"] + [f"yr_d{k}" for k in range(1, n + 1)]


def path(built, name, kind):
    return built[name][kind]["path"]


@pytest.mark.parametrize("name", list(TARGETS))
def test_every_built_fmu_validates_with_zero_problems(built, name):
    assert set(built[name]) == {"controller", "plant", "reference"}
    for kind, r in built[name].items():
        assert os.path.isfile(r["path"])
        assert validate_fmu(r["path"]) == [], r["path"]


def test_controller_alone_through_simulate_fmu(built, prepared):
    """fmpy.simulate_fmu sets the inputs at t_k, steps, then records at t_k+1 before the next inputs:
    its row at t_k+1 holds the sample of t_k (the value applied over the step just ended)."""
    prep = prepared["example3"]
    h, N = 1e-3, 400
    t = np.arange(N + 1) * h
    y = 0.45 + 0.2 * np.sin(3 * t)
    cols = [("time", float), ("y", float)] + [(nm, float) for nm in ref_names(3)]
    signal = np.zeros(N + 1, dtype=cols)
    signal["time"], signal["y"] = t, y
    for k, nm in enumerate(ref_names(3)):
        signal[nm] = [yref(tk, 3)[k] for tk in t]
    out = ["u", "v", "theta_hat_1", "e_hat_1", "e_hat_3", "v_saturated"]
    res = simulate_fmu(path(built, "example3", "controller"), start_time=0.0, stop_time=N * h,
                       output_interval=h, input=signal, output=out)
    assert res["time"][0] == 0.0 and len(res) == N + 1
    c = SampledController(prep.design.data(), h)
    held, state = [], [[c.z[0], c.theta_hat[0]]]
    for k in range(N):
        c.sample(float(y[k]), [float(signal[nm][k]) for nm in ref_names(3)])
        held.append([c.v, c.e_hat[0], c.e_hat[2]])
        c.advance()
        state.append([c.z[0], c.theta_hat[0]])
    got = {nm: np.asarray(res[nm]) for nm in out}
    held = np.array([held[0]] + held)
    state = np.array(state)
    # v and e_hat (input-dependent): row k+1 holds the sample of t_k.  u = z_1 (m = 1) and
    # theta_hat (no input dependency): row k is the controller's state at t_k.
    np.testing.assert_allclose(np.c_[got["v"], got["e_hat_1"], got["e_hat_3"]], held, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.c_[got["u"], got["theta_hat_1"]], state, rtol=1e-12, atol=1e-12)
    assert res["v_saturated"][:60].any()          # the observer's peaking is cut by the saturation
    assert np.all(np.abs(res["v"]) <= prep.design.S)


@pytest.mark.parametrize("name", list(TARGETS))
def test_plant_alone_against_the_continuous_solution(built, prepared, name):
    """The plant's own integration error is far below the error the sampling (u held) makes."""
    ex = prepared[name].example
    ph = ex.physical
    h, N = 1e-3, 2000
    t = np.arange(N + 1) * h
    u = 0.05 * np.sin(2.0 * t)
    signal = np.zeros(N + 1, dtype=[("time", float), ("u", float)])
    signal["time"], signal["u"] = t, u
    res = simulate_fmu(path(built, name, "plant"), start_time=0.0, stop_time=N * h, output_interval=h,
                       input=signal, output=["y"], start_values={"y0": 0.1})
    prm = dict(ph.params)
    x0 = ph.initial_state(0.1)
    # Exact solution with u held over each step (what the FMU is asked to integrate).
    xs, x = [x0], np.array(x0, dtype=float)
    for k in range(N):
        sol = solve_ivp(lambda s, z: ph.rhs(list(z), float(u[k]), prm), (t[k], t[k + 1]), x,
                        rtol=1e-12, atol=1e-14, method="DOP853")
        x = sol.y[:, -1]
        xs.append(list(x))
    y_held = np.array([ph.output(v) for v in xs])
    cont = solve_ivp(lambda s, z: ph.rhs(list(z), 0.05 * math.sin(2.0 * s), prm), (0, N * h), x0,
                     t_eval=t, rtol=1e-12, atol=1e-14, method="DOP853")
    y_cont = np.array([ph.output(v) for v in cont.y.T])
    solver_err = np.max(np.abs(res["y"] - y_held))
    sampling_err = np.max(np.abs(y_held - y_cont))
    assert sampling_err > 0 and solver_err < 1e-3 * sampling_err, (solver_err, sampling_err)


def closed_loop(built, name, *, h, t_end, y0, controller=None, plant=None):
    """Controller, plant and reference FMUs, zero computation delay: y(t_k) -> u on [t_k, t_k+1)."""
    c = FMUInstance(path(built, name, "controller"), "controller")
    p = FMUInstance(path(built, name, "plant"), "plant")
    r = FMUInstance(path(built, name, "reference"), "reference")
    n = len([v for v in c.vr if v.startswith("yr")]) - 1
    try:
        c.initialize(parameters=controller or {})
        p.initialize(parameters=dict(plant or {}, y0=y0))
        r.initialize()
        yr_vr = [r.vr[nm] for nm in ref_names(n)]
        c_in = [c.vr["y"]] + [c.vr[nm] for nm in ref_names(n)]
        c_out = [c.vr["u"], c.vr["v"], c.vr["theta_hat_1"]]
        rows = []
        for k in range(int(round(t_end / h)) + 1):
            t = k * h
            y = p.fmu.getReal([p.vr["y"]])[0]
            yr = r.fmu.getReal(yr_vr)
            c.fmu.setReal(c_in, [y] + yr)
            u, v, th = c.fmu.getReal(c_out)
            rows.append((t, y, yr[0], u, v, th))
            p.fmu.setReal([p.vr["u"]], [u])
            for f in (c, p, r):
                f.fmu.doStep(t, h)
        return np.array(rows)
    finally:
        for f in (c, p, r):
            f.free()


def test_closed_loop_example3_tracks_and_equals_the_in_process_loop(built, prepared):
    ex = prepared["example3"].example
    a = closed_loop(built, "example3", h=1e-3, t_end=14.0, y0=0.45)
    e = a[:, 1] - a[:, 2]
    assert np.max(np.abs(e[a[:, 0] >= 10.0])) < 5e-3
    assert np.all((a[:, 5] >= -0.1) & (a[:, 5] <= 2.1))   # theta_hat stays in Omega_delta = [-0.1, 2.1]
    ref = simulate_sampled(prepared["example3"].design, ex.physical, ex.theta, ex.reference, T=1e-3,
                           t_end=14.0, y0=0.45, substeps=1)
    np.testing.assert_array_equal(ref.data["y"], a[:, 1])
    np.testing.assert_array_equal(ref.data["u"], a[:, 3])


def test_closed_loop_example2_unstable_plant_tracks_the_square_wave(built, prepared):
    """Figs. 3-5: a = -1 (open-loop unstable), c = 2, both adapted, y(0) = 1, c_hat(0) = 1.1."""
    ex = prepared["example2"].example
    a = closed_loop(built, "example2", h=1e-3, t_end=20.0, y0=1.0,
                    controller={"theta_hat0_2": 1.1}, plant={"a": -1.0, "c": 2.0})
    e = a[:, 1] - a[:, 2]
    late = (a[:, 0] > 15.0) & (a[:, 0] < 20.0)
    assert np.max(np.abs(e[late])) < 0.01
    assert np.max(np.abs(a[:, 4])) <= 10.1 + 1e-12
    ref = simulate_sampled(prepared["example2"].design, ex.physical, [-1.0, 2.0], ex.reference, T=1e-3,
                           t_end=20.0, y0=1.0, theta_hat0=[0.0, 1.1], substeps=1,
                           params={"a": -1.0, "c": 2.0})
    np.testing.assert_allclose(ref.data["y"], a[:, 1], rtol=0, atol=1e-12)


def _run_controller(inst, k0, k1, h, record):
    n = 3
    for k in range(k0, k1):
        t = k * h
        inst.set(dict(zip(["y"] + ref_names(n), [0.4 + 0.1 * math.cos(t)] + yref(t, n))))
        record.append(inst.get(["u", "v", "theta_hat_1", "e_hat_2"]))
        inst.fmu.doStep(t, h)


RESTORE_SCRIPT = """
import json, math, sys
from hgadapt.cosim.fmu import FMUInstance
sys.path.insert(0, {tests!r})
from test_fmu_built import _run_controller
inst = FMUInstance({fmu!r}, "fresh")
inst.initialize()
blob = open({blob!r}, "rb").read()
state = inst.fmu.deSerializeFMUstate(blob)
inst.fmu.setFMUstate(state)
rec = []
_run_controller(inst, {k0}, {k1}, {h}, rec)
inst.free()
print(json.dumps(rec))
"""


def test_state_restores_bit_identically_in_process_and_in_a_fresh_process(built, tmp_path):
    fmu = path(built, "example3", "controller")
    h = 1e-3
    a = FMUInstance(fmu, "a")
    a.initialize(parameters={"epsilon": 0.02, "sampling_period": 2e-3})
    first = []
    _run_controller(a, 0, 151, h, first)
    state = a.fmu.getFMUstate()
    blob = a.fmu.serializeFMUstate(state)
    tail = []
    _run_controller(a, 151, 400, h, tail)
    a.fmu.setFMUstate(state)                        # back in time, same instance
    again = []
    _run_controller(a, 151, 400, h, again)
    assert again == tail
    a.fmu.freeFMUstate(state)
    a.fmu.reset()                                   # fmi2Reset, then the same run from the start
    a.initialize(parameters={"epsilon": 0.02, "sampling_period": 2e-3})
    rerun = []
    _run_controller(a, 0, 400, h, rerun)
    assert rerun == first + tail
    a.free()
    (tmp_path / "state.bin").write_bytes(bytes(blob))
    code = RESTORE_SCRIPT.format(tests=os.path.join(REPO, "tests"), fmu=fmu, blob=str(tmp_path / "state.bin"),
                                 k0=151, k1=400, h=h)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1]) == tail


def test_plant_state_round_trip(built):
    p = FMUInstance(path(built, "example3", "plant"), "p")
    p.initialize(parameters={"y0": 0.3})
    h = 1e-3

    def run(k0, k1):
        out = []
        for k in range(k0, k1):
            p.set({"u": math.sin(k * h)})
            p.fmu.doStep(k * h, h)
            out.append(p.get(["y", "xi2", "xi3"]))
        return out

    run(0, 100)
    s = p.fmu.deSerializeFMUstate(p.fmu.serializeFMUstate(p.fmu.getFMUstate()))
    tail = run(100, 300)
    p.fmu.setFMUstate(s)
    assert run(100, 300) == tail
    p.free()


def test_bad_steps_and_parameters_through_fmpy(built):
    c = FMUInstance(path(built, "example3", "controller"), "c")
    c.initialize()
    with pytest.raises(FMICallException) as err:
        c.fmu.doStep(0.0, 0.0)
    assert err.value.status == DISCARD
    assert any(s == 3 and "step size 0.0 must be finite and > 0" in m for s, m in c.messages)
    c.fmu.doStep(0.0, 1e-3)                            # still usable
    with pytest.raises(FMICallException):
        c.fmu.doStep(0.7, 1e-3)
    assert "does not continue the last one" in c.messages[-1][1]
    c.fmu.reset()
    with pytest.raises(FMICallException) as err:       # the status shim: fmi2Error, as the native FMUs
        c.initialize(parameters={"epsilon": -1.0})
    assert err.value.status == 3
    assert any("epsilon = -1.0 is refused" in m for _, m in c.messages)
    with pytest.raises(FMICallException):
        c.fmu.doStep(0.0, 1e-3)
    c.fmu.reset()
    c.initialize(parameters={"sampling_period": 1e-3})
    with pytest.raises(FMICallException):
        c.fmu.doStep(0.0, 3e-4)
    assert "is not a whole multiple of the communication step" in c.messages[-1][1]
    c.free()


def test_two_controller_fmus_of_different_designs_in_one_process(built, prepared):
    """Each FMU loads its own adapter module and data: each gives its own design's answer."""
    insts = {
        "ex2": (FMUInstance(path(built, "example2", "controller"), "ex2"), prepared["example2"], {}),
        "ex3": (FMUInstance(path(built, "example3", "controller"), "ex3"), prepared["example3"], {}),
        "ex3_eps": (FMUInstance(path(built, "example3", "controller"), "ex3b"), prepared["example3"],
                    {"epsilon": 0.05}),
        "pendulum": (FMUInstance(path(built, "pendulum", "controller"), "pend"), prepared["pendulum"], {}),
    }
    h = 1e-3
    finals = {}
    for key, (inst, prep, params) in insts.items():
        inst.initialize(parameters=params)
    for key, (inst, prep, params) in insts.items():
        n = prep.example.plant.n
        data = prep.design.data()
        twin = SampledController(data, h, epsilon=params.get("epsilon"))
        for k in range(200):
            t = k * h
            y = 0.2 + 0.1 * math.sin(5 * t)
            inst.set(dict(zip(["y"] + ref_names(n), [y] + yref(t, n))))
            got = inst.get(["u", "theta_hat_1"])
            u, _ = twin.sample(y, yref(t, n))
            assert got == [u, twin.theta_hat[0]], key
            twin.advance()
            inst.fmu.doStep(t, h)
        finals[key] = inst.get(["u"])[0]
        inst.free()
    assert len({round(v, 12) for v in finals.values()}) == len(finals)


def _libpython():
    lib = os.path.join(sysconfig.get_config_var("LIBDIR") or "", sysconfig.get_config_var("LDLIBRARY") or "")
    if not os.path.isfile(lib) or not lib.endswith(".so") and ".so." not in lib:
        pytest.fail(f"this Python has no shared libpython ({lib}); a C host needs one to load a pythonfmu FMU")
    return lib


@pytest.fixture(scope="module")
def c_host(tmp_path_factory):
    exe = tmp_path_factory.mktemp("host") / "fmu_host"
    src = os.path.join(REPO, "tests", "c_host", "fmu_host.c")
    out = subprocess.run(["cc", "-O2", "-Wall", "-o", str(exe), src, "-ldl", "-lm"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    return str(exe)


def _host_run(c_host, inst, args):
    env = dict(os.environ, LD_PRELOAD=_libpython())
    env.pop("PYTHONPATH", None)
    cmd = [c_host, inst.unzip_dir, inst.md.coSimulation.modelIdentifier, inst.md.guid] + [str(a) for a in args]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)


def test_controller_and_plant_run_in_a_c_host_and_it_exits_0(built, prepared, c_host):
    """From instantiate to free in a C process (the FMU starts its own interpreter); reset and rerun."""
    h, N = 1e-3, 1500
    ctrl = FMUInstance(path(built, "example3", "controller"), "probe")
    vr = ctrl.vr
    args = [h, N, "-i", f"{vr['y']}=0.2,3,0.4", "-i", f"{vr['yr']}=0.1,1,0", "-o", vr["u"], "-o", vr["v"], "-o", vr["theta_hat_1"], "-r", "-l"]
    out = _host_run(c_host, ctrl, args)
    ctrl.free()
    assert out.returncode == 0, out.stderr[-2000:]
    rows = np.array([[float(v) for v in line.split(",")] for line in out.stdout.split()])
    assert rows.shape == (2 * N, 5)
    run0, run1 = rows[rows[:, 0] == 0], rows[rows[:, 0] == 1]
    np.testing.assert_array_equal(run0, np.c_[np.zeros(N), run1[:, 1:]])     # fmi2Reset reproduces the run
    twin = SampledController(prepared["example3"].design.data(), h)
    expect = []
    for k in range(N):
        t = k * h
        twin.step(0.2 * math.sin(3 * t) + 0.4, [0.1 * math.sin(t), 0.0, 0.0, 0.0])
        expect.append([twin.z[0], twin.v, twin.theta_hat[0]])
    # Read after the step: v held from the sample of t_k; u = z_1 and theta_hat (no input
    # dependency, m = 1) are the controller's state at t_k+1.
    np.testing.assert_allclose(run0[:, 2:], expect, rtol=1e-12, atol=1e-13)
    assert "error" not in out.stderr.lower()

    plant = FMUInstance(path(built, "example3", "plant"), "probe")
    pv = plant.vr
    out = _host_run(c_host, plant, [h, N, "-p", f"{pv['y0']}=0.3", "-i", f"{pv['u']}=0.5,2,0", "-o", pv["y"], "-l"])
    assert out.returncode == 0, out.stderr[-2000:]
    y_host = [float(line.split(",")[2]) for line in out.stdout.split()]
    plant.initialize(parameters={"y0": 0.3})
    y_fmpy = []
    for k in range(N):
        plant.set({"u": 0.5 * math.sin(2 * k * h)})
        plant.fmu.doStep(k * h, h)
        y_fmpy.append(plant.get(["y"])[0])
    plant.free()
    np.testing.assert_array_equal(y_host, y_fmpy)


def test_the_same_fmu_instantiated_again_and_again_in_one_process(built):
    """pythonfmu 0.7.0 over-releases the adapter module's namespace at each instantiation
    (see hgadapt.fmu.slave); without the guard the second instance fails or crashes."""
    fmu = path(built, "example2", "plant")
    first = FMUInstance(fmu, "first")
    alive = [first]
    for i in range(5):
        inst = FMUInstance(fmu, f"again{i}", unzip_dir=first.unzip_dir)
        inst.initialize(parameters={"y0": 0.1 * i})
        inst.set({"u": 1.0})
        inst.fmu.doStep(0.0, 1e-3)
        assert inst.get(["y"])[0] > 0.1 * i
        if i % 2:
            inst.free()
        else:
            alive.append(inst)
    for inst in alive:
        inst.free()
    fresh = FMUInstance(fmu, "after")
    fresh.initialize()
    fresh.free()
