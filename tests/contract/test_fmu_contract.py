"""Issue 10, rules 6-9: the contract of hgadapt's FMUs and of the design tool.

Each test is one case and the behaviour it must have.  In-process tests drive the
adapter classes the way pythonfmu's C layer does; built-FMU tests go through fmpy
(the session fixtures of ``tests/conftest.py``) or a fresh Python process.
"""

import json
import math

import pytest
from fmpy.fmi1 import FMICallException

from fmu_inprocess import Driver

OK, WARNING, DISCARD, ERROR, FATAL = 0, 1, 2, 3, 4


def _ref(n, t=0.0):
    return {nm: 0.1 * math.sin(t + k) for k, nm in enumerate(["yr"] + [f"yr_d{k}" for k in range(1, n + 1)])}


# --------------------------------------------------------------------------------------------
# Rule 8: an unstable forward-Euler observer is refused at the first doStep, unless allowed
# --------------------------------------------------------------------------------------------

def test_rule8_forward_euler_beyond_its_limit_is_refused_at_the_first_step_naming_limit_and_fixes(
        prepared, tmp_path):
    d = Driver(prepared["example3"], "controller", tmp_path).init(epsilon=0.005)
    d.set(y=0.1, **_ref(3))
    assert d.step(0.0, 4e-3) is False                   # T/epsilon = 0.8 >= r* = 1/3
    msg = d.messages(ERROR)[-1]
    assert msg.startswith("doStep refused: forward-Euler observer unstable: T/epsilon = 0.8 >= r* = 0.3333")
    for fix in ("smaller step or sampling_period", "raise epsilon", "backward_euler or bilinear",
                "allow_unstable_observer = true"):
        assert fix in msg
    assert d.get("theta_hat_1", "u") == [d.s.base.theta_hat0[0], 0.0]    # nothing moved
    assert d.step(0.0, 1e-3) is True                    # a stable step size then runs


def test_rule8_a_sampling_period_beyond_the_limit_is_refused_too(prepared, tmp_path):
    d = Driver(prepared["example3"], "controller", tmp_path).init(epsilon=0.005, sampling_period=4e-3)
    assert d.step(0.0, 1e-3) is False
    assert "T/epsilon = 0.8 >= r* = 0.3333" in d.messages(ERROR)[-1]


def test_rule8_allow_unstable_observer_runs_it_with_a_warning(prepared, tmp_path):
    d = Driver(prepared["example3"], "controller", tmp_path).init(epsilon=0.005, allow_unstable_observer=True)
    assert d.step(0.0, 4e-3) is True
    assert d.messages(ERROR) == []
    assert any("forward-Euler observer unstable: T/epsilon = 0.8 >= 0.3333" in m for m in d.messages(WARNING))


@pytest.mark.parametrize("method", ["backward_euler", "bilinear"])
def test_rule8_stable_discretizations_are_not_refused(prepared, tmp_path, method):
    d = Driver(prepared["example3"], "controller", tmp_path).init(epsilon=0.005, observer_method=method)
    assert d.step(0.0, 4e-3) is True
    assert d.messages(ERROR) == [] and d.messages(WARNING) == []


def test_rule8_allow_unstable_observer_is_a_fixed_boolean_parameter_after_state_feedback(prepared, tmp_path):
    from pythonfmu.enums import Fmi2Causality, Fmi2Variability
    from pythonfmu.variables import Boolean
    d = Driver(prepared["example2"], "controller", tmp_path)
    names = [v.name for v in d.s.vars.values()]
    assert names[names.index("state_feedback") + 1] == "allow_unstable_observer"
    var = d.s.vars[d.vr["allow_unstable_observer"]]
    assert isinstance(var, Boolean) and var.start is False
    assert var.causality == Fmi2Causality.parameter and var.variability == Fmi2Variability.fixed
    assert "stability limit" in var.description


def test_rule8_plain_simulate_fmu_at_its_default_output_interval_is_refused_not_diverging(
        built, capfd, monkeypatch):
    """fmpy stops at the refused (fmi2Discard) first step instead of driving e_hat to 1e103."""
    from fmpy import simulate_fmu
    monkeypatch.setenv("HGADAPT_FMU_STDERR", "1")        # hgadapt's master, run before, turns it off
    res = simulate_fmu(built["example3"]["controller"]["path"])
    assert res["time"][-1] == 0.0 and all(abs(v) < 1.0 for v in res["e_hat_1"])
    assert "doStep refused: forward-Euler observer unstable" in capfd.readouterr().err


def test_rule8_the_sweeps_loop_allows_the_unstable_observer(ex3):
    from hgadapt.cosim.closed_loop import _controller_params
    from hgadapt.cosim.loop_spec import LoopSpec
    assert _controller_params(LoopSpec(target="example3"), 3)["allow_unstable_observer"] is True


# --------------------------------------------------------------------------------------------
# Rule 6: a refused call is logged as an Error, changes nothing, and never becomes fmi2Fatal
# --------------------------------------------------------------------------------------------

def _running(prepared, tmp_path, kind="controller", name="example3", steps=5, h=1e-3, **params):
    d = Driver(prepared[name], kind, tmp_path / kind, name=kind).init(**params)
    for k in range(steps):
        if kind == "controller":
            d.set(y=0.2 + 0.01 * k, **_ref(prepared[name].example.plant.n, k * h))
        else:
            d.set(u=0.1 * k)
        assert d.step(k * h, h)
    return d


def _snapshot(d):
    return json.dumps(d.s._raw_state(), sort_keys=True)


def test_rule6_setting_a_fixed_parameter_after_initialization_is_refused_and_changes_nothing(prepared, tmp_path):
    d = _running(prepared, tmp_path)
    before = _snapshot(d)
    d.s.set_real([d.vr["epsilon"]], [0.5])
    assert "epsilon is a fixed parameter" in d.messages(ERROR)[-1]
    assert _snapshot(d) == before


def test_rule6_a_set_call_with_one_refused_value_sets_none_of_them(prepared, tmp_path):
    d = _running(prepared, tmp_path)
    before = _snapshot(d)
    d.s.set_real([d.vr["y"], d.vr["epsilon"]], [0.9, 0.5])
    assert d.messages(ERROR)[-1] == "fmi2SetReal refused: none of its 2 values was set"
    assert _snapshot(d) == before


@pytest.mark.parametrize("target", ["u", "theta_hat_1", "v_saturated", "invalid_samples"])
def test_rule6_setting_an_output_is_refused_and_changes_nothing(prepared, tmp_path, target):
    d = _running(prepared, tmp_path)
    before = _snapshot(d)
    var = d.s.vars[d.vr[target]]
    setter = {"Real": d.s.set_real, "Boolean": d.s.set_boolean, "Integer": d.s.set_integer}[type(var).__name__]
    setter([d.vr[target]], [1])
    assert "is not a" in d.messages(ERROR)[-1] and str(d.vr[target]) in d.messages(ERROR)[-1]
    assert _snapshot(d) == before


@pytest.mark.parametrize("getter, bad", [("get_real", None), ("get_integer", 0), ("get_boolean", False),
                                         ("get_string", "")])
def test_rule6_getting_an_unknown_value_reference_is_logged_as_an_error(prepared, tmp_path, getter, bad):
    d = _running(prepared, tmp_path)
    out = getattr(d.s, getter)([10 ** 6])
    assert math.isnan(out[0]) if bad is None else out == [bad]
    assert d.messages(ERROR)[-1].endswith("unknown value reference 1000000")


def test_rule6_setup_experiment_with_a_nan_start_time_is_refused_and_keeps_the_start_time(prepared, tmp_path):
    d = Driver(prepared["example3"], "controller", tmp_path)
    d.s.setup_experiment(2.0)
    d.s.setup_experiment(float("nan"))
    assert d.messages(ERROR)[-1] == "fmi2SetupExperiment refused: start time nan is not finite (the start time stays 2.0)"
    assert d.s.t0 == 2.0


def test_rule6_fmu_states_are_tagged_with_format_kind_model_and_guid(prepared, tmp_path):
    d = _running(prepared, tmp_path)
    state = d.s._get_fmu_state()
    assert {k: state[k] for k in ("format", "version", "kind", "model")} == {
        "format": "hgadapt-fmu-state", "version": 1, "kind": "controller", "model": "ControllerExample3"}
    assert "guid" in state


def test_rule6_a_plant_state_given_to_the_controller_is_refused_whole(prepared, tmp_path):
    c = _running(prepared, tmp_path)
    p = _running(prepared, tmp_path, kind="plant")
    before = _snapshot(c)
    c.s._set_fmu_state(p.s._get_fmu_state())
    assert c.messages(ERROR)[-1] == ("fmi2SetFMUstate refused: the state belongs to another FMU (kind 'plant', "
                                     "this FMU's is 'controller'); the FMU is unchanged")
    assert _snapshot(c) == before


def test_rule6_a_state_of_another_design_with_the_same_kind_is_refused(prepared, tmp_path):
    c3 = _running(prepared, tmp_path)
    c2 = _running(prepared, tmp_path / "two", name="example2")
    before = _snapshot(c3)
    c3.s._set_fmu_state(c2.s._get_fmu_state())
    assert "the state belongs to another FMU (model 'ControllerExample2'" in c3.messages(ERROR)[-1]
    assert _snapshot(c3) == before


def test_rule6_a_state_of_another_build_of_the_same_fmu_is_refused_by_guid(prepared, tmp_path):
    c = _running(prepared, tmp_path)
    state = c.s._get_fmu_state()
    c.s.fmu_guid, state["guid"] = "{1}", "{2}"
    before = _snapshot(c)
    c.s._set_fmu_state(state)
    assert "the state belongs to another FMU (guid '{2}', this FMU's is '{1}')" in c.messages(ERROR)[-1]
    assert _snapshot(c) == before


@pytest.mark.parametrize("damage", ["untagged", "values", "time", "model part"])
def test_rule6_a_malformed_state_is_refused_and_the_fmu_is_unchanged(prepared, tmp_path, damage):
    c = _running(prepared, tmp_path)
    state = json.loads(json.dumps(c.s._get_fmu_state()))
    if damage == "untagged":
        del state["format"]
    elif damage == "values":
        state["values"]["bogus"] = 1.0
    elif damage == "time":
        state["k"] = -3
    else:
        state["slave"]["ctrl"] = {"not": "a controller state"}
    for _ in range(3):                          # move on, so that a merge would show
        c.set(y=0.5, **_ref(3))
        assert c.step(c.s.time(), 1e-3)
    before = _snapshot(c)
    c.s._set_fmu_state(state)
    assert c.messages(ERROR)[-1].startswith(("fmi2SetFMUstate refused: ", "fmi2SetFMUstate failed: "))
    assert c.messages(ERROR)[-1].endswith("; the FMU is unchanged")
    assert _snapshot(c) == before


@pytest.mark.parametrize("blob", [b"\x00\xffgarbage", b"[1, 2]", b"{\"format\": \"hgadapt-fmu-state\""])
def test_rule6_garbage_state_bytes_decode_to_a_state_that_is_refused(prepared, tmp_path, blob):
    c = _running(prepared, tmp_path)
    state = type(c.s)._fmu_state_from_bytes(blob)          # what pythonfmu calls: it must not raise
    before = _snapshot(c)
    c.s._set_fmu_state(state)
    assert c.messages(ERROR)[-1].startswith("fmi2SetFMUstate refused: the serialized state could not be decoded")
    assert _snapshot(c) == before


def test_rule6_built_fmu_survives_garbage_state_bytes_and_a_foreign_state(built):
    """Through fmpy: garbage bytes were fmi2Fatal; now the FMU refuses them (fmi2Error, at fmi2DeSerializeFMUstate:
    the status shim's header does not match), logs why and runs on unchanged."""
    from hgadapt.cosim.fmu import FMUInstance
    c = FMUInstance(built["example3"]["controller"]["path"], "c6")
    p = FMUInstance(built["example3"]["plant"]["path"], "p6")
    c.initialize()
    p.initialize()
    h = 1e-3

    def run(k0, k1):
        out = []
        for k in range(k0, k1):
            c.set(dict(y=0.3, **_ref(3, k * h)))
            out.append(c.get(["u", "e_hat_1"]))
            c.fmu.doStep(k * h, h)
        return out

    run(0, 20)
    good = c.fmu.getFMUstate()
    tail = run(20, 40)
    c.fmu.setFMUstate(good)
    with pytest.raises(FMICallException) as err:                 # fmi2Fatal before; fmi2Error, through the shim
        c.fmu.deSerializeFMUstate(b"\x00\xffgarbage")
    assert err.value.status == ERROR
    assert c.messages[-1] == (ERROR, "fmi2DeSerializeFMUstate refused: the bytes are not an hgadapt FMU state "
                                     "of this format")
    with pytest.raises(FMICallException) as err:
        c.fmu.setFMUstate(p.fmu.getFMUstate())                  # a plant's state: was half merged
    assert err.value.status == ERROR
    assert "fmi2SetFMUstate refused: the FMUstate was not made by this instance" in c.messages[-1][1]
    assert run(20, 40) == tail                                  # unchanged by either
    c.free()
    p.free()


# --------------------------------------------------------------------------------------------
# Rule 7: plain fmpy scripts run several different hgadapt FMUs one after another
# --------------------------------------------------------------------------------------------

SEQUENCE_SCRIPT = """
import sys
from fmpy import simulate_fmu
for path, h in {runs!r}:
    res = simulate_fmu(path, stop_time=20 * h, output_interval=h)
    assert len(res) == 21, (path, len(res))
    print("ran", path.rsplit("/", 1)[-1])
print("hgadapt imported:", "hgadapt" in sys.modules)
"""


def _fresh_python(code, cwd):
    import os
    import subprocess
    import sys
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    return subprocess.run([sys.executable, "-I", "-c", code], capture_output=True, text=True, cwd=cwd,
                          env=env, timeout=300)


def test_rule7_several_different_fmus_run_one_after_another_in_a_fresh_process(built, tmp_path):
    """fmpy removes each FMU's folder after its run; the next FMU must not need the one before."""
    runs = [(built[name][kind]["path"], 1e-3) for name, kind in (
        ("example3", "controller"), ("example3", "plant"), ("example3", "reference"), ("example2", "controller"),
        ("pendulum", "controller"), ("pendulum", "plant"), ("example1", "plant"), ("example3", "controller"))]
    out = _fresh_python(SEQUENCE_SCRIPT.format(runs=runs), tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.count("ran ") == len(runs)
    assert "hgadapt imported: False" in out.stdout          # each FMU used its own copy, not "hgadapt"


def _variant(src, dest, old, new):
    """A copy of the FMU ``src`` whose carried hgadapt differs (``old`` replaced by ``new`` in slave.py)."""
    import hashlib
    import zipfile
    from hgadapt.targets import code_id
    folder = dest.with_suffix("")
    with zipfile.ZipFile(src) as z:
        z.extractall(folder)
    res = folder / "resources"
    slave = res / "hgadapt" / "fmu" / "slave.py"
    text = slave.read_text()
    assert old in text
    slave.write_text(text.replace(old, new))
    ident = code_id(res / "hgadapt")
    (res / "hgadapt" / "_fmu_id.txt").write_text(ident + "\n")
    module = (res / "slavemodule.txt").read_text().strip()
    script = (res / f"{module}.py").read_text()
    new_module = module.rsplit("_", 1)[0] + "_" + hashlib.sha256((ident + script).encode()).hexdigest()[:16]
    (res / f"{module}.py").rename(res / f"{new_module}.py")
    (res / "slavemodule.txt").write_text(new_module)
    with zipfile.ZipFile(dest, "w") as z:
        for f in sorted(folder.rglob("*")):
            if f.is_file():
                z.write(f, f.relative_to(folder).as_posix())
    return str(dest)


VARIANT_SCRIPT = """
import hgadapt.fmu.slave                 # the host has an hgadapt of its own, with the original text
from hgadapt.cosim.fmu import FMUInstance
for path in {paths!r}:
    inst = FMUInstance(path)
    inst.initialize()
    try:
        inst.fmu.doStep(0.0, 0.0)
    except Exception:
        pass
    print([m for s, m in inst.messages if "step size 0.0" in m][-1])
    inst.free()
"""


def test_rule7_each_fmu_runs_the_code_it_carries_not_the_hosts_or_another_fmus(built, tmp_path):
    a = built["example3"]["controller"]["path"]
    b = _variant(a, tmp_path / "variant.fmu", "doStep refused: communication step size",
                 "doStep REFUSED BY VARIANT: communication step size")
    import os
    out = _fresh_python("import sys; sys.path.insert(0, {!r})\n".format(os.getcwd()) +
                        VARIANT_SCRIPT.format(paths=[a, b, a, b]), tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    lines = out.stdout.strip().splitlines()
    assert [line.startswith("doStep REFUSED BY VARIANT") for line in lines] == [False, True, False, True]


# --------------------------------------------------------------------------------------------
# Rule 9: the design tool never emits an uncertified level
# --------------------------------------------------------------------------------------------

def _brute_force_maxima(d, e_pts, r_pts, t_pts, z_pts=5):
    """max |psi|, |phi_i| over a dense grid of E1 x Z x YR x Omega_delta, from the paper's formulas in numpy.

    Independent of hgadapt's search and control law: its own cover of the ellipsoid E1
    (a grid of its bounding box, filtered), its own psi and phi.  psi and phi are affine
    in y_r^(n), so that coordinate takes only the two ends of its interval.
    """
    import itertools

    import numpy as np
    plant, n, m, p = d.plant, d.plant.n, d.plant.m, d.plant.p
    P = np.asarray(d.P)
    half = np.sqrt(d.c4 * np.diag(np.linalg.inv(P)))
    axes = np.meshgrid(*[np.linspace(-h, h, e_pts) for h in half], indexing="ij")
    E = np.stack([a.ravel() for a in axes], axis=1)
    E = E[np.einsum("ki,ij,kj->k", E, P, E) <= d.c4 * (1 + 1e-12)]
    r_lo, r_hi = np.asarray(d.reference.lower), np.asarray(d.reference.upper)
    r_axes = [np.linspace(r_lo[i], r_hi[i], r_pts) for i in range(n)] + [np.array([r_lo[n], r_hi[n]])]
    z_axes = [np.linspace(d.Z.lower[i], d.Z.upper[i], z_pts) for i in range(m)] if m else []
    t_lo, t_hi = plant.omega.bounds(enlarged=True)
    t_axes = [np.linspace(t_lo[i], t_hi[i], t_pts) for i in range(p)]
    K, Pb = np.asarray(d.K), P[:, -1]
    best = np.zeros(1 + p)
    for rest in itertools.product(*r_axes, *z_axes, *t_axes):
        yR, z, th = rest[:n + 1], list(rest[n + 1:n + 1 + m]), rest[n + 1 + m:]
        x = [E[:, i] + yR[i] for i in range(n)]
        fv = [np.broadcast_to(np.asarray(v, float), E.shape[:1]) for v in plant.f(x, z)]
        f0 = np.broadcast_to(np.asarray(plant.f0(x, z), float), E.shape[:1])
        psi = (yR[n] - f0 - E @ K - sum(t * f for t, f in zip(th, fv))) / (
            plant.g0 + sum(t * g for t, g in zip(th, plant.g)))
        two_ePb = 2.0 * (E @ Pb)
        phi = [two_ePb * (f + g * psi) for f, g in zip(fv, plant.g)]
        best = np.maximum(best, [np.abs(psi).max()] + [np.abs(ph).max() for ph in phi])
    return best


def _small_plant(f, omega=None):
    from hgadapt import Box, Hypercube, IOPlant
    from hgadapt.design import design
    plant = IOPlant(n=1, m=0, f0=lambda x, z: 0.0, f=f, g0=1.0, g=[0.5],
                    omega=omega or Hypercube([-1.0], [1.0], 0.1), name="small")
    return lambda **kw: design(plant, K=[2.0], gamma=10.0, alpha=[1.0], epsilon=0.01, E0=Box.symmetric([0.5]),
                               c4=1.0, reference=Box.symmetric([1.0, 1.0]), **kw)


@pytest.mark.parametrize("case", ["example2", "example3", "quadratic", "cubic"])
def test_rule9_the_search_finds_at_least_the_brute_force_maximum_of_a_dense_grid(case):
    from hgadapt.examples import get_example
    if case.startswith("example"):
        d = get_example(case).design(S=None, S_i=None)
        grid = dict(example2=dict(e_pts=41, r_pts=7, t_pts=9), example3=dict(e_pts=21, r_pts=4, t_pts=5))[case]
    else:
        f = {"quadratic": lambda x, z: [x[0] * x[0]], "cubic": lambda x, z: [x[0] * x[0] * x[0] - x[0]]}[case]
        d = _small_plant(f)(S=None, S_i=None)
        grid = dict(e_pts=201, r_pts=41, t_pts=41)
    sr = d.saturation_search
    brute = _brute_force_maxima(d, **grid)
    assert all(sr["check_passed"])
    for found, level, b in zip(sr["max_found"], [d.S] + d.S_i, brute):
        assert found >= b * (1 - 1e-9)              # no peak of the grid was missed
        assert found <= 1.1 * b                     # and the grid is dense enough to say so
        assert level >= found


def test_rule9_example2_computes_a_certified_S_2_at_the_true_maximum(capsys, tmp_path):
    from hgadapt.cli import main
    assert main(["design", "example2", "--compute-levels", "--out", str(tmp_path / "d.json")]) == 0
    out = capsys.readouterr().out
    assert "FAILED" not in out
    rep = json.loads((tmp_path / "d.json").read_text())
    assert rep["saturation_search"]["max_found"][2] >= 50.0
    assert rep["S_i"][1] >= 1.1 * 50.0


def _hat_plant():
    """A plant whose psi has a peak that the search cover cannot see and the first check cover hits.

    n = 1, f_1 = 1, g_1 = 0 and f0 a top hat: H on a narrow interval around x*, 0 elsewhere, so
    psi = y_r' - f0(x) - 2 e - theta_hat.  Off the hat |psi| <= 1 + 4 + 1.1 = 6.1 (a corner of the
    set); on it |psi| > H - 6.1.  x* is the x of the point of the (independent) check cover farthest
    from every point of the search cover, and the hat is half that gap wide, so no search cover
    point lies on it.  The covers are exact dyadic points and the search plain floats, so all this
    holds on every machine, whichever local maxima a CPU's arithmetic would favour.

    Returns (make, check_max): ``make(**kw)`` designs it; ``check_max`` is max |psi| over the check cover.
    """
    import bisect
    import importlib

    from hgadapt import Box, Hypercube, IOPlant
    from hgadapt import saturation_levels as sl
    design_module = importlib.import_module("hgadapt.design")     # the module (hgadapt.design is the function)
    hat = {"x": 0.0, "r": -1.0, "H": 1000.0}
    plant = IOPlant(n=1, m=0, f0=lambda x, z: hat["H"] if abs(x[0] - hat["x"]) < hat["r"] else 0.0,
                    f=lambda x, z: [1.0], g0=1.0, g=[0.0], omega=Hypercube([-1.0], [1.0], 0.1), name="hat")

    def make(**kw):
        return design_module.design(plant, K=[2.0], gamma=10.0, alpha=[1.0], epsilon=0.01,
                                    E0=Box.symmetric([0.5]), c4=1.0, reference=Box.symmetric([1.0, 1.0]), **kw)
    d0 = make(S=1.0, S_i=[1.0], search=False)
    dom = sl._Domain(plant, d0.P, d0.c4, None, d0.reference)
    search = sorted(e[0] + yR[0] for e, _, yR, _ in map(dom.point, sl._cover(dom.dim, 12, 0)))
    check = [dom.point(u) for u in sl._cover(dom.dim, 14, sl._check_seed(0, 0))]

    def gap(x):
        i = bisect.bisect(search, x)
        return min(abs(x - search[k]) for k in (i - 1, i) if 0 <= k < len(search))
    hat["x"] = max((e[0] + yR[0] for e, _, yR, _ in check), key=gap)
    hat["r"] = 0.5 * gap(hat["x"])
    assert hat["r"] > 0 and not any(abs(x - hat["x"]) < hat["r"] for x in search)
    law = d0.law(saturate=False)
    check_max = max(abs(law.psi_phi(*pt)[0]) for pt in check)
    assert check_max > hat["H"] - 6.1
    return make, check_max


def test_rule9_a_level_that_cannot_be_certified_is_an_error_naming_it(monkeypatch):
    """The hat plant's peak, with the refinement disabled: the maximum found, 6.1, shows that the
    climbs did not land on the hat either, and the check's value names the miss."""
    import functools
    import importlib

    from hgadapt.errors import DesignError
    design_module = importlib.import_module("hgadapt.design")
    make, check_max = _hat_plant()
    monkeypatch.setattr(design_module, "search_maxima", functools.partial(design_module.search_maxima, rounds=0))
    with pytest.raises(DesignError) as err:
        make(S=None, S_i=None)
    assert str(err.value) == (f"S could not be certified: after 0 refinements an independent cover still "
                              f"exceeds the maximum found ({check_max:.6g} > 6.1); give S by hand or raise "
                              "cover_points")
    d = make(S=5.0, S_i=[1.0])                  # given levels are reported with their check, never refused
    assert d.saturation_search["check_passed"] == [False, True] and d.S == 5.0
    assert d.saturation_search["check_max"][0] == check_max and d.saturation_search["max_found"][0] == 6.1


def test_rule9_the_refinement_climbs_a_peak_the_check_found_and_certifies_it():
    """The same missed peak with the refinement on: the climbs from the check's best points (and the
    differential evolution) climb on the hat above every value the check saw, and a new independent
    cover certifies that maximum."""
    make, check_max = _hat_plant()
    d = make(S=None, S_i=None)
    s = d.saturation_search
    assert all(s["check_passed"]) and s["check_rounds"] == 2 and s["history"][0]["failed"] == [0]
    assert s["history"][0]["max_found"][0] == 6.1 and s["max_found"][0] >= check_max
    assert s["max_found"][0] <= 1000.0 + 6.1 and d.S >= 1.1 * s["max_found"][0]


def test_rule9_an_unbounded_plant_function_is_refused_naming_it_and_the_point():
    from hgadapt.errors import PlantError
    make = _small_plant(lambda x, z: [1.0 / (x[0] - 0.3)])
    with pytest.raises(PlantError, match=r"^f_1 is unbounded on the design set E1 x Z x YR: \|f_1\| reaches "
                                         r"\S+ near x = \[0\.3\d*\]"):
        make(S=None, S_i=None)


def test_rule9_a_plant_function_that_is_nan_inside_the_design_set_is_refused_naming_it_and_the_point():
    from hgadapt.errors import PlantError
    make = _small_plant(lambda x, z: [x[0] if abs(x[0]) <= 1.5 else math.nan])     # |y| reaches 3 in the set
    with pytest.raises(PlantError, match=r"^f_1 = nan at x = \[-?[\d.]+\], z = \[\], a point of the design set"):
        make(S=None, S_i=None)


def test_rule9_the_cli_refuses_an_unbounded_plant_with_exit_2(tmp_path, capsys):
    from hgadapt.cli import main
    src = tmp_path / "pole.py"
    src.write_text(
        "from hgadapt import Box, Hypercube, IOPlant\n"
        "from hgadapt.examples import get_example\n"
        "def make():\n"
        "    ex = get_example('example2')\n"
        "    ex.plant = IOPlant(n=2, m=0, f0=lambda x, z: 0.0, f=lambda x, z: [1.0 / (x[0] - 0.3), 0.0],\n"
        "                       g0=0.0, g=[0.0, 1.0], omega=ex.plant.omega, name='pole')\n"
        "    return ex\n")
    assert main(["design", str(src), "--compute-levels", "--out", str(tmp_path / "d.json")]) == 2
    assert "f_1 is unbounded on the design set" in capsys.readouterr().err
    assert not (tmp_path / "d.json").exists()


@pytest.mark.parametrize("f", [lambda x, z: [math.exp(3.0 * x[0])], lambda x, z: [1.0 / (x[0] * x[0] + 1e-4)]],
                         ids=["steep_growth", "high_narrow_peak"])
def test_rule9_a_steep_or_peaked_but_bounded_plant_function_is_accepted(f):
    d = _small_plant(f)(S=None, S_i=None)
    assert all(d.saturation_search["check_passed"]) and math.isfinite(d.S)


def test_rule7_an_fmu_says_which_code_it_carries(built, tmp_path):
    """A tool can tell an FMU built from this very hgadapt from an older build of the same version."""
    from hgadapt.targets import carried_code_id, current_code_id
    ids = {carried_code_id(built[name][kind]["path"]) for name in built for kind in built[name]}
    assert ids == {current_code_id()}
    assert carried_code_id(tmp_path / "missing.fmu") is None
