"""Tier 1: the FMU adapter classes exercised in-process (no FMU built, no C layer)."""

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from fmu_inprocess import Driver
from hgadapt.fmu.build import render_script
from hgadapt.sampled import SampledController

from conftest import REPO

ERROR, WARNING = 3, 1


def yref(t, n, a=0.1):
    return [a * math.sin(t + 0.5 * math.pi * k) for k in range(n + 1)]


def ref_names(n):
    return ["yr"] + [f"yr_d{k}" for k in range(1, n + 1)]


def drive(d, n, ys, h, t0=0.0, outputs=("u", "v", "theta_hat_1", "e_hat_1", "e_hat_2")):
    """Set y and the reference, read the outputs, step; one row of outputs per step."""
    rows = []
    for k, y in enumerate(ys):
        t = t0 + k * h
        d.set(y=y, **dict(zip(ref_names(n), yref(t, n))))
        rows.append(d.get(*outputs))
        assert d.step(t, h)
    return rows


def twin(prep, T, **kw):
    return SampledController(prep.design.data(), T, **kw)


def test_controller_adapter_runs_the_sampled_controller_exactly(prepared, tmp_path):
    prep = prepared["example3"]
    d = Driver(prep, "controller", tmp_path).init()
    h = 1e-3
    ys = 0.45 + 0.1 * np.sin(np.arange(300) * 0.05)
    rows = drive(d, 3, ys, h)
    c = twin(prep, h)
    for k, y in enumerate(ys):
        u, v = c.sample(y, yref(k * h, 3))
        assert rows[k] == [u, v, c.theta_hat[0], c.e_hat[0], c.e_hat[1]]
        c.advance()


def test_resetting_an_input_at_the_same_instant_replaces_the_sample(prepared, tmp_path):
    prep = prepared["example2"]
    h = 1e-3
    d = Driver(prep, "controller", tmp_path).init(observer_method="backward_euler")
    drive(d, 2, [0.1], h)
    d.set(y=5.0, yr=0.0, yr_d1=0.0, yr_d2=0.0)
    first = d.get("v")
    d.set(y=0.2)
    second = d.get("v")
    c = twin(prep, h, method="backward_euler")
    c.step(0.1, yref(0.0, 2))
    assert second == c.sample(0.2, [0.0, 0.0, 0.0])[1] != first


def test_outputs_are_held_between_sampling_instants(prepared, tmp_path):
    prep = prepared["example2"]
    h, N = 2.5e-4, 4
    d = Driver(prep, "controller", tmp_path).init(sampling_period=N * h)
    ys = np.cos(np.arange(200) * 0.01)
    rows = drive(d, 2, ys, h, outputs=("u", "theta_hat_1", "e_hat_2"))
    c = twin(prep, N * h)
    for k in range(len(ys)):
        if k % N == 0:
            u, _ = c.sample(ys[k], yref(k * h, 2))
            expect = [u, c.theta_hat[0], c.e_hat[1]]
            c.advance()
        assert rows[k] == expect


def test_sampling_period_not_a_multiple_of_the_step_is_refused(prepared, tmp_path):
    d = Driver(prepared["example3"], "controller", tmp_path).init(sampling_period=1e-3)
    assert d.step(0.0, 3e-4) is False
    msg = d.messages(ERROR)[-1]
    assert "sampling_period = 0.001 is not a whole multiple" in msg and "h = 0.0003" in msg
    assert d.step(0.0, 2.5e-4) is True        # the instance stays usable


@pytest.mark.parametrize("t, h, words", [
    (1e-3, 0.0, "must be finite and > 0"), (1e-3, -1e-3, "must be finite and > 0"),
    (1e-3, math.nan, "must be finite and > 0"), (1e-3, math.inf, "must be finite and > 0"),
    (0.5, 1e-3, "does not continue the last one"), (1e-3, 2e-3, "differs from the first one"),
    (0.0, math.nan, "does not continue the last one")])      # the communication point is checked first
def test_bad_steps_are_refused_and_logged(prepared, tmp_path, t, h, words):
    d = Driver(prepared["example3"], "controller", tmp_path).init()
    assert d.step(0.0, 1e-3)
    before = d.get("theta_hat_1", "u")
    assert d.step(t, h) is False
    assert words in d.messages(ERROR)[-1]
    assert d.get("theta_hat_1", "u") == before
    assert d.step(1e-3, 1e-3) is True


def test_step_before_initialization_is_refused(prepared, tmp_path):
    d = Driver(prepared["example3"], "controller", tmp_path)
    assert d.step(0.0, 1e-3) is False
    assert "call fmi2ExitInitializationMode first" in d.messages(ERROR)[-1]


@pytest.mark.parametrize("params, words", [
    ({"epsilon": 0.0}, "epsilon = 0.0 is refused"), ({"epsilon": -0.01}, "epsilon = -0.01 is refused"),
    ({"S": -1.0}, "S = -1.0 is refused"), ({"S_1": 0.0}, "S_1 = 0.0 is refused"),
    ({"gamma_1": 0.0}, "gamma_1 = 0.0 is refused"), ({"gamma_1": math.nan}, "gamma_1 = nan is refused"),
    ({"theta_hat0_1": 3.0}, "theta_hat0 = [3.0] is refused: it lies outside Omega"),
    ({"observer_method": "rk4"}, "observer_method = 'rk4' is refused"),
    ({"sampling_period": -1e-3}, "sampling_period = -0.001 is refused")])
def test_invalid_parameters_are_refused_by_name(prepared, tmp_path, params, words):
    d = Driver(prepared["example3"], "controller", tmp_path).init(**params)
    assert words in d.messages(ERROR)[-1]
    assert d.step(0.0, 1e-3) is False
    assert words in d.messages(ERROR)[-1]


def test_fixed_parameter_after_initialization_is_refused(prepared, tmp_path):
    d = Driver(prepared["example3"], "controller", tmp_path).init()
    d.set(epsilon=0.5)
    assert "epsilon is a fixed parameter" in d.messages(ERROR)[-1]
    assert d.s.values["epsilon"] == 0.01


def test_non_finite_measurements_never_reach_u(prepared, tmp_path):
    prep = prepared["example3"]
    d = Driver(prep, "controller", tmp_path).init()
    h = 1e-3
    drive(d, 3, [0.3] * 50, h)
    u_held, v_held = d.get("u", "v")
    for k, y in enumerate([math.nan, math.inf, -math.inf]):
        t = (50 + k) * h
        d.set(y=y, **dict(zip(ref_names(3), yref(t, 3))))
        assert d.get("v") == v_held and math.isfinite(d.get("u"))
        assert d.get("measurement_invalid") is True and d.get("invalid_samples") == k + 1
        assert d.step(t, h)
    assert sum("sample refused: a non-finite input" in m for m in d.messages(WARNING)) == 1
    drive(d, 3, [0.3], h, t0=53 * h)
    assert d.get("measurement_invalid") is False
    assert "samples accepted again after 3 refused samples" in d.messages(WARNING)[-1]
    # Garbage of every size: |v| <= S and theta_hat in Omega_delta.
    rng = np.random.default_rng(3)
    ys = rng.normal(0, 1e8, 3000)
    ys[::11] = np.nan
    om = prep.example.plant.omega
    for k, y in enumerate(ys):
        t = (54 + k) * h
        d.set(y=float(y), **dict(zip(ref_names(3), yref(t, 3))))
        v, th = d.get("v", "theta_hat_1")
        assert abs(v) <= prep.design.S and om.lower[0] - om.delta <= th <= om.upper[0] + om.delta
        assert d.step(t, h)


def test_state_feedback_mode_uses_the_measured_derivatives(prepared, tmp_path):
    prep = prepared["example3"]
    d = Driver(prep, "controller", tmp_path).init(state_feedback=True)
    d.set(y=0.3, y_d1=0.2, y_d2=-0.1, **dict(zip(ref_names(3), yref(0.0, 3))))
    r = yref(0.0, 3)
    assert d.get("e_hat_1", "e_hat_2", "e_hat_3") == [0.3 - r[0], 0.2 - r[1], -0.1 - r[2]]
    c = twin(prep, 2e-4, mode="state")
    assert d.get("v") == c.sample(0.3, r, [0.3, 0.2, -0.1])[1]


def test_state_round_trip_is_bit_identical(prepared, tmp_path):
    prep = prepared["example2"]
    h = 1e-3
    ys = np.sin(np.arange(400) * 0.02) + 0.5
    a = Driver(prep, "controller", tmp_path / "a").init(epsilon=0.02, sampling_period=2e-3)
    drive(a, 2, ys[:201], h)
    blob = a.s._fmu_state_to_bytes(a.s._get_fmu_state())
    first = drive(a, 2, ys[201:], h, t0=201 * h)
    b = Driver(prep, "controller", tmp_path / "b").init()      # other parameters: the state carries them
    b.s._set_fmu_state(b.s._fmu_state_from_bytes(blob))
    assert drive(b, 2, ys[201:], h, t0=201 * h) == first


def _structure(slave):
    root = slave.to_xml()
    names = [sv.get("name") for sv in root.find("ModelVariables")]
    deps = {}
    for u in root.find("ModelStructure").find("Outputs"):
        name = names[int(u.get("index")) - 1]
        dep = u.get("dependencies")
        deps[name] = None if dep is None else sorted(names[int(i) - 1] for i in dep.split())
    return deps


def test_model_structure_declares_the_sampled_dependencies(prepared, tmp_path):
    ex2 = _structure(Driver(prepared["example2"], "controller", tmp_path / "2").s)
    ex3 = _structure(Driver(prepared["example3"], "controller", tmp_path / "3").s)
    inputs3 = sorted(["y", "yr", "yr_d1", "yr_d2", "yr_d3", "y_d1", "y_d2"])
    assert ex3["u"] == [] and ex3["v"] == inputs3 and ex3["theta_hat_1"] == []
    assert ex2["u"] == sorted(["y", "yr", "yr_d1", "yr_d2", "y_d1"])
    assert ex3["e_hat_1"] == sorted(["y", "yr", "yr_d1", "yr_d2", "y_d1", "y_d2"])
    plant3 = _structure(Driver(prepared["example3"], "plant", tmp_path / "p3").s)
    assert plant3["y"] == [] and plant3["y_d1"] == [] and plant3["y_d2"] == ["u"]
    plant2 = _structure(Driver(prepared["example2"], "plant", tmp_path / "p2").s)
    assert plant2["y"] == [] and plant2["y_d1"] == []
    ref = _structure(Driver(prepared["example2"], "reference", tmp_path / "r2").s)
    assert all(v == [] for v in ref.values())


def test_fmu_src_adapters_are_the_template(prepared):
    for key in ("example1", "example2", "example3"):
        prep = prepared[key]
        for kind in ("controller", "plant", "reference"):
            with open(os.path.join(REPO, "fmu_src", f"{kind}_{key}.py")) as fh:
                assert fh.read() == render_script(kind, key, prep.example.title)


def test_reference_adapter_matches_the_continuous_reference(prepared, tmp_path):
    from scipy.integrate import solve_ivp
    prep = prepared["example2"]
    d = Driver(prep, "reference", tmp_path).init()
    ref = prep.example.reference
    h = 1e-2
    rows = []
    for k in range(2500):             # 0 .. 25 s: two switches of the square wave
        rows.append(d.get("yr", "yr_d1", "yr_d2"))
        assert d.step(k * h, h)
    times = np.arange(2500) * h
    edges = [0.0] + ref.breakpoints(0.0, 25.0) + [25.0]
    w = np.zeros(2)
    expect = []
    for a, b in zip(edges[:-1], edges[1:]):
        tc = 0.5 * (a + b)
        sel = times[(times >= a) & (times < b)]
        sol = solve_ivp(lambda t, x: ref.rhs(t, x, tc), (a, b), w, t_eval=sel, rtol=1e-12, atol=1e-14)
        expect += [ref.output(t, x) for t, x in zip(sol.t, sol.y.T)]
        w = solve_ivp(lambda t, x: ref.rhs(t, x, tc), (a, b), w, rtol=1e-12, atol=1e-14).y[:, -1]
    assert np.max(np.abs(np.array(rows) - np.array(expect))) < 1e-8


def test_the_fmus_run_without_numpy_or_scipy(prepared, tmp_path):
    """What runs inside an FMU must not import numpy or scipy (a C host would crash at exit)."""
    staged = {}
    for key, prep in prepared.items():
        for kind in ("controller", "plant", "reference"):
            folder = tmp_path / f"{kind}_{key}"
            prep.stage(kind, folder)
            staged[f"{kind}_{key}"] = [kind, str(folder), prep.class_name(kind), f"{prep.module(kind)}.json"]
    code = f"""
import json, sys
sys.modules["numpy"] = None      # any import of numpy or scipy now raises ImportError
sys.modules["scipy"] = None
from hgadapt.fmu.controller import ControllerSlave
from hgadapt.fmu.plant import PlantSlave
from hgadapt.fmu.reference import ReferenceSlave
bases = {{"controller": ControllerSlave, "plant": PlantSlave, "reference": ReferenceSlave}}
for key, (kind, folder, cls, data) in json.loads({json.dumps(json.dumps(staged))}).items():
    s = type(cls, (bases[kind],), {{"data_file": data}})(instance_name=key, resources=folder)
    s.setup_experiment(0.0); s.enter_initialization_mode(); s.exit_initialization_mode()
    assert s.refused is None, s.refused
    for k in range(20):
        assert s.do_step(k * 1e-3, 1e-3), [m.msg for m in s.log_queue]
    s.get_real(list(s._real_get))
print("ok")
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_plant_adapter_refuses_a_bad_internal_step_and_a_diverging_step(prepared, tmp_path):
    d = Driver(prepared["example3"], "plant", tmp_path / "a").init(internal_step=0.0)
    assert "internal_step = 0.0 is refused" in d.messages(ERROR)[-1]
    assert d.step(0.0, 1e-3) is False
    # Example 3 open loop escapes in finite time (xi1' = xi2 + theta xi1^2): the step that
    # overflows is refused and the state stays at the last communication point.
    d = Driver(prepared["example3"], "plant", tmp_path / "b").init(y0=50.0)
    h, k = 0.01, 0
    while d.step(k * h, h):
        k += 1
        assert k < 10000
    assert "became non-finite" in d.messages(ERROR)[-1]
    y = d.get("y")
    assert math.isfinite(y) and d.s.k == k
    d.set(u=math.nan)
    assert d.step(k * h, h) is False and "is not finite" in d.messages(ERROR)[-1]


def test_plant_adapter_matches_the_in_process_plant(prepared, tmp_path):
    from hgadapt.physical import rk4_step
    ex = prepared["example1"].example
    d = Driver(prepared["example1"], "plant", tmp_path).init(y0=0.2, internal_step=2.5e-4)
    ph, prm = ex.physical, dict(ex.physical.params)
    xi = ph.initial_state(0.2)
    h = 1e-3
    for k in range(500):
        u = 0.01 * math.sin(3 * k * h)
        d.set(u=u)
        assert d.step(k * h, h)
        for _ in range(4):
            xi = rk4_step(ph.rhs, xi, u, prm, h / 4)
        assert d.get("y") == ph.output(xi)
    assert d.get(*ph.state_names) == xi
