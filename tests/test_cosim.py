"""The co-simulation master and the standard loop, through the built FMUs."""

import math
import os

import numpy as np
import pytest

from hgadapt.cosim.closed_loop import run_loop
from hgadapt.cosim.loop_spec import LoopSpec
from hgadapt.cosim.metrics import loop_metrics
from hgadapt.cosim.fmu import FMUInstance
from hgadapt.cosim.master import AlgebraicLoopError, Connection, Master
from hgadapt.physical import rk4_step
from hgadapt.sampled import SampledController, simulate_sampled
from hgadapt.simulate import simulate



def test_zero_delay_loop_equals_the_in_process_sampled_loop(fmu_dir, prepared):
    for name, y0, T in (("example3", 0.45, 1e-3), ("example2", 1.0, 2e-3)):
        ex = prepared[name].example
        run, info = run_loop(LoopSpec(target=name, fmu_dir=fmu_dir, T=T, stop=3.0, y0=y0, runtime="python"))
        assert not run.failed
        ref = simulate_sampled(prepared[name].design, ex.physical, ex.theta, ex.reference, T=T, t_end=3.0,
                               y0=y0, substeps=max(1, math.ceil(T / 1e-3 - 1e-9)))
        np.testing.assert_allclose(run.result["y"], ref.data["y"], rtol=0, atol=1e-12)
        np.testing.assert_allclose(run.result["u"], ref.data["u"], rtol=0, atol=1e-12)
        np.testing.assert_allclose(run.result["theta_hat_1"], ref.data["theta_hat_1"], rtol=0, atol=1e-12)
        # the true errors come from the plant's y_d outputs
        np.testing.assert_allclose(run.result["e_2"], ref.data["e_2"], rtol=0, atol=1e-12)


def _manual_loop(prep, T, steps, y0, delay):
    """SampledController + RK4 plant in plain Python, u applied `delay` steps late."""
    ex = prep.example
    ph, prm = ex.physical, dict(ex.physical.params)
    c = SampledController(prep.design.data(), T)
    xi = ph.initial_state(y0)
    pending = [0.0] * delay     # the controller's u after initialization is 0 (v = 0, z_1 = 0) either way
    ys = []
    for k in range(steps + 1):
        t = k * T
        y = ph.output(xi)
        ys.append(y)
        u, _ = c.sample(y, ex.reference.output(t, []))
        if delay:
            pending.append(u)
            u = pending.pop(0)
        if k == steps:
            break
        xi = rk4_step(ph.rhs, xi, u, prm, T)
        c.advance()
    return np.array(ys)


def _jacobi(fmu_dir, name, n, T, steps, y0):
    """A plain Jacobi master: every output read before any input is set, then all FMUs step."""
    ctrl = FMUInstance(os.path.join(fmu_dir, f"controller_{name}.fmu"), "c")
    plant = FMUInstance(os.path.join(fmu_dir, f"plant_{name}.fmu"), "p")
    ref = FMUInstance(os.path.join(fmu_dir, f"reference_{name}.fmu"), "r")
    names = ["yr"] + [f"yr_d{k}" for k in range(1, n + 1)]
    ctrl.initialize()
    plant.initialize(parameters={"y0": y0})
    ref.initialize()
    ys = []
    for k in range(steps + 1):
        y, u, yr = plant.get(["y"])[0], ctrl.get(["u"])[0], ref.get(names)
        ys.append(y)
        ctrl.set(dict(zip(["y"] + names, [y] + yr)))
        plant.set({"u": u})
        if k < steps:
            for f in (ctrl, plant, ref):
                f.fmu.doStep(k * T, T)
    for f in (ctrl, plant, ref):
        f.free()
    return np.array(ys)


def test_delay_of_one_step_and_what_a_jacobi_master_does(fmu_dir, prepared):
    T, stop = 1e-3, 2.0
    delayed, _ = run_loop(LoopSpec(target="example3", fmu_dir=fmu_dir, T=T, stop=stop, y0=0.3, delay=1,
                                   runtime="python"))
    np.testing.assert_allclose(delayed.result["y"], _manual_loop(prepared["example3"], T, 2000, 0.3, 1),
                               rtol=0, atol=1e-12)
    zero3, _ = run_loop(LoopSpec(target="example3", fmu_dir=fmu_dir, T=T, stop=stop, y0=0.3, runtime="python"))
    assert np.max(np.abs(zero3.result["y"] - delayed.result["y"])) > 1e-6   # the delay changes the loop
    # m = 0 (Example 2): u = v(y(t_k)) depends on y, and a Jacobi master sees it one step late.
    jac2 = _jacobi(fmu_dir, "example2", 2, T, 2000, 0.5)
    delayed2, _ = run_loop(LoopSpec(target="example2", fmu_dir=fmu_dir, T=T, stop=stop, y0=0.5, delay=1,
                                    runtime="python"))
    np.testing.assert_allclose(jac2, delayed2.result["y"], rtol=0, atol=1e-12)
    # m = 1 (Example 3): u = z_1 is a state (no input dependency), so a Jacobi master loses nothing.
    jac3 = _jacobi(fmu_dir, "example3", 3, T, 2000, 0.3)
    np.testing.assert_allclose(jac3, zero3.result["y"], rtol=0, atol=1e-12)


def test_algebraic_loop_is_refused_and_a_delay_breaks_it(fmu_dir):
    a = FMUInstance(os.path.join(fmu_dir, "controller_example2.fmu"), "a")
    b = FMUInstance(os.path.join(fmu_dir, "controller_example2.fmu"), "b", unzip_dir=a.unzip_dir)
    fmus = {"a": a, "b": b}
    conns = [Connection("a.u", "b.y"), Connection("b.u", "a.y")]
    with pytest.raises(AlgebraicLoopError, match="algebraic loop through a, b"):
        Master(fmus, conns, 1e-3, {"ua": "a.u"})
    m = Master(fmus, [Connection("a.u", "b.y", delay=1), Connection("b.u", "a.y")], 1e-3, {"ua": "a.u"})
    run = m.run(0.01)
    assert not run.failed and len(run.result) == 11


@pytest.mark.parametrize("fmi_version", [2, 3])
@pytest.mark.parametrize("loop", ["c", "python"])
def test_a_ctrl_c_keeps_the_rows_recorded_so_far(fmu_dir, loop, fmi_version):
    """A KeyboardInterrupt in the steps (here raised by the progress hook at step 8192, as Ctrl-C is
    honoured between the C loop's chunks) ends the run with the FMUs freed; the interrupt carries the
    rows recorded up to it, the same rows as a run that stopped there by itself."""
    spec = LoopSpec(target="example3", fmu_dir=fmu_dir, T=1e-4, stop=100.0, y0=0.3, noise=1e-3, delay=1,
                    runtime="native", loop=loop, fmi_version=fmi_version)

    def progress(k, n):
        if k == 8192:
            raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt) as caught:
        run_loop(spec, progress=progress)
    run, info = caught.value.partial
    assert run.report["status"] == "interrupted" and run.failed and run.loop == loop
    assert run.report["steps"] == 8192 and len(run.result) == 8193
    f = run.report["failure"]
    assert f["fmu"] is None and f["status"] == "interrupted" and abs(f["time"] - 0.8192) < 1e-12
    short, _ = run_loop(LoopSpec(**dict(spec.to_dict(), stop=0.8192)))
    assert not short.failed
    for name in short.result.data.dtype.names:
        np.testing.assert_array_equal(run.result.data[name], short.result.data[name], err_msg=name)
    assert info["stop"] == 100.0 and info["T"] == 1e-4


def test_failure_stops_cleanly_keeps_the_rows_and_says_who(fmu_dir):
    """Forward Euler beyond its limit (T / eps = 1 > 1/3): the loop diverges and the plant refuses a step."""
    run, info = run_loop(LoopSpec(target="example3", fmu_dir=fmu_dir, epsilon=0.01, T=0.01, stop=15.0,
                                  runtime="python"))
    assert run.failed
    f = run.report["failure"]
    assert f["fmu"] == "plant" and f["status"] == "Discard" and f["function"] == "fmi2DoStep"
    assert any("became non-finite" in line for line in f["log"])
    res = run.result
    assert 0 < len(res) < 1501 and res.failed and "Discard" in res.meta["error"]
    assert np.all(np.isfinite(res["y"])) and abs(res.time[-1] - f["time"]) < 1e-9
    assert any(m["status"] == "Warning" and "forward-Euler observer unstable" in m["message"]
               for m in run.report["messages"])


_LOGGER_SCRIPT = r"""
import gc, glob, os, sys
import fmpy
from hgadapt.cosim import LoopSpec, run_loop
fmu_dir, runtime = sys.argv[1], sys.argv[2]
spec = dict(target="example3", fmu_dir=fmu_dir, epsilon=0.01, T=0.01, runtime=runtime)
run_loop(LoopSpec(stop=0.1, **spec))                    # hgadapt's instances registered their logger
reference = [p for p in glob.glob(os.path.join(fmu_dir, "reference_example3*.fmu"))
             if p.endswith("_native.fmu") == (runtime == "native")][0]
heard = []
fmpy.simulate_fmu(reference, stop_time=0.01, logger=lambda *a: heard.append(a))   # registers its own ...
gc.collect()                                            # ... and drops it when it returns
run, _ = run_loop(LoopSpec(stop=15.0, **spec))          # the plant logs as it fails: to whom?
assert run.failed and run.report["failure"]["fmu"] == "plant", run.report.get("failure")
assert any("became non-finite" in line for line in run.report["failure"]["log"]), run.report["failure"]
print("messages heard:", len(run.report["failure"]["log"]))
"""


@pytest.mark.parametrize("runtime", ["native", "python"])
def test_a_logger_that_fmpy_registered_and_dropped_does_not_take_the_messages(fmu_dir, runtime, tmp_path):
    """fmpy.simulate_fmu(logger=...) repoints fmpy's process-wide logger proxy at a callback it then
    frees; an FMU that logs afterwards crashed the process (SIGSEGV in the CI run of 2026-12-18).
    hgadapt points the proxy back at its own callback, so the failing plant's messages still arrive."""
    import subprocess
    import sys
    script = tmp_path / "logger_after_fmpy.py"
    script.write_text(_LOGGER_SCRIPT)
    proc = subprocess.run([sys.executable, str(script), fmu_dir, runtime], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, f"exit {proc.returncode}\n{proc.stdout}\n{proc.stderr[-3000:]}"
    assert "messages heard:" in proc.stdout


def test_third_party_plant_by_mapping_and_a_non_finite_output(fmu_dir, prepared, third_party):
    mapping = {"path": third_party, "y": "position", "u": "force", "y_d": ["velocity"],
               "parameters": {"a": 1.0, "c": 2.0, "x0": 0.5}}
    with pytest.raises(AlgebraicLoopError):       # it declares no dependencies: y might depend on u
        run_loop(LoopSpec(target="example2", fmu_dir=fmu_dir, T=1e-3, stop=1.0, plant_fmu=mapping, runtime="python"))
    mapping["y_depends_on_u"] = False
    run, _ = run_loop(LoopSpec(target="example2", fmu_dir=fmu_dir, T=1e-3, stop=5.0, plant_fmu=mapping,
                               runtime="python"))
    ours, _ = run_loop(LoopSpec(target="example2", fmu_dir=fmu_dir, T=1e-3, stop=5.0, y0=0.5, runtime="python"))
    assert not run.failed
    assert np.max(np.abs(run.result["y"] - ours.result["y"])) < 1e-8     # RK4 with 10 vs 1 internal steps
    mapping["parameters"]["nan_after"] = 0.5
    run, _ = run_loop(LoopSpec(target="example2", fmu_dir=fmu_dir, T=1e-3, stop=5.0, plant_fmu=mapping,
                               runtime="python"))
    f = run.report["failure"]
    assert run.failed and f["fmu"] == "plant" and f["status"] == "non-finite output"
    assert "plant.position turned non-finite" in f["message"]
    assert len(run.result) == 500 and np.all(np.isfinite(run.result["y"]))
    # Fatal: the master stops, calls nothing more on that FMU, and frees the others.
    mapping["parameters"].update({"nan_after": 1e300, "fatal_after": 0.2})
    run, _ = run_loop(LoopSpec(target="example2", fmu_dir=fmu_dir, T=1e-3, stop=5.0, plant_fmu=mapping,
                               runtime="python"))
    f = run.report["failure"]
    assert run.failed and f["fmu"] == "plant" and f["status"] == "Fatal"
    assert any("gave up" in line for line in f["log"])
    assert len(run.result) == 200


def test_noise_is_seeded_and_reaches_only_the_measurement(fmu_dir):
    spec = dict(target="example3", fmu_dir=fmu_dir, T=1e-3, stop=1.0, y0=0.2, noise=1e-3)
    a, _ = run_loop(LoopSpec(seed=1, **spec, runtime="python"))
    b, _ = run_loop(LoopSpec(seed=1, **spec, runtime="python"))
    c, _ = run_loop(LoopSpec(seed=2, **spec, runtime="python"))
    np.testing.assert_array_equal(a.result["u"], b.result["u"])
    assert np.max(np.abs(a.result["u"] - c.result["u"])) > 0
    d = a.result["y_measured"] - a.result["y"]
    assert 0.5e-3 < np.std(d) < 2e-3


@pytest.mark.parametrize("method", ["forward_euler", "backward_euler", "bilinear", "zoh"])
def test_cosim_converges_to_the_continuous_output_feedback_solution(fmu_dir, prepared, method):
    """Example 2 from rest (no peaking), eps = 0.05: the error against the continuous loop falls with T."""
    prep = prepared["example2"]
    ex = prep.example
    stop = 6.0
    cont = simulate(prep.design, ex.physical, ex.theta, ex.reference, t_end=stop, epsilon=0.05,
                    rtol=1e-10, atol=1e-12, t_eval=np.arange(0, 6001) * 1e-3)
    errs = []
    for T in (4e-3, 2e-3, 1e-3):
        run, _ = run_loop(LoopSpec(target="example2", fmu_dir=fmu_dir, epsilon=0.05, T=T, stop=stop,
                                   method=method, record="minimal", runtime="python"))
        y_c = np.interp(run.result.time, cont.time, cont["y"])
        errs.append(np.max(np.abs(run.result["y"] - y_c)))
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 0.7 * errs[1] and errs[1] < 0.7 * errs[0]       # about first order in T


def test_loop_metrics(fmu_dir, prepared):
    ex = prepared["example3"].example
    run, info = run_loop(LoopSpec(target="example3", fmu_dir=fmu_dir, T=1e-3, stop=6.0, y0=0.45, runtime="python"))
    sf = simulate(prepared["example3"].design, ex.physical, ex.theta, ex.reference, t_end=6.0, mode="state", y0=0.45)
    m = loop_metrics(run.result, ex.theta, 1e-3, 3.0, sf)
    late = run.result.time >= 3.0
    assert m["max_e"] == pytest.approx(np.max(np.abs(run.result["e"][late])))
    assert m["peak_v"] <= prepared["example3"].design.S + 1e-12 and not m["diverged"]
    assert m["saturated_time"] == pytest.approx(1e-3 * np.count_nonzero(run.result["v_saturated"]))
    assert 0 < m["sf_distance_y"] < 0.5


def test_observer_started_at_the_true_error_removes_the_kick(fmu_dir, prepared, third_party):
    """Example 3 from y(0) = 0: q(0) = 0 against e_2(0) = -0.1 kicks the loop for every epsilon;
    started at the true initial error the distance to state feedback shrinks with epsilon."""
    ex = prepared["example3"].example
    sf = simulate(prepared["example3"].design, ex.physical, ex.theta, ex.reference, t_end=4.0, mode="state")
    dist = {}
    for start in ("zero", "consistent"):
        for eps in (0.02, 0.01):
            run, _ = run_loop(LoopSpec(target="example3", fmu_dir=fmu_dir, epsilon=eps, T=2e-4, stop=4.0,
                                       observer_start=start, record="minimal", runtime="python"))
            dist[(start, eps)] = loop_metrics(run.result, ex.theta, 2e-4, 2.0, sf)["sf_distance_y"]
    assert dist[("zero", 0.01)] > 0.03 and dist[("zero", 0.02)] > 0.03
    assert dist[("consistent", 0.01)] < 0.6 * dist[("consistent", 0.02)] < 0.01
    with pytest.raises(Exception, match="needs hgadapt's own plant FMU"):
        run_loop(LoopSpec(target="example2", fmu_dir=fmu_dir, observer_start="consistent",
                          plant_fmu={"path": third_party, "y": "position", "u": "force"}, runtime="python"))
