"""FMUInstance's prepared calls, and the master's prepared loop: chunked recording, noise stream, columns."""

import ctypes
import math
import os
import random
import re

import numpy as np
import pytest

import hgadapt.cosim.closed_loop as closed_loop
from hgadapt.cosim.closed_loop import run_loop
from hgadapt.cosim.loop_spec import LoopSpec
from hgadapt.cosim.fmu import FMUInstance, PreparedCall, message_count
from hgadapt.cosim.master import Connection, Master
from hgadapt.errors import HgadaptError

from conftest import REPO


def test_prepared_get_and_set_agree_with_get_and_set_by_name(fmu_dir):
    c = FMUInstance(os.path.join(fmu_dir, "controller_example3.fmu"), "prep_c")
    c.initialize()
    inputs = ["y", "yr", "yr_d1", "yr_d2", "yr_d3"]
    setter = c.prepare_set(inputs)
    assert isinstance(setter, PreparedCall) and setter.function == "fmi2SetReal" and len(setter) == 5
    setter.values[:] = [0.2, 0.1, 0.05, 0.0, -0.01]
    assert setter() == 0
    assert c.get(inputs) == [0.2, 0.1, 0.05, 0.0, -0.01]          # what was sent is what the FMU holds
    outputs = ["u", "v", "theta_hat_1", "e_hat_1", "e_hat_2", "e_hat_3"]
    # a prepared get may write into a view of a larger buffer: the values land there, in place
    big = (ctypes.c_double * 10)(*([-7.0] * 10))
    getter = c.prepare_get(outputs, values=(ctypes.c_double * 6).from_buffer(big, 8 * 2))
    assert getter.function == "fmi2GetReal" and list(getter.vr) == [c.vr[n] for n in outputs]
    assert getter() == 0
    assert list(big[2:8]) == c.get(outputs) and big[0] == big[1] == big[8] == big[9] == -7.0
    step = c.prepare_do_step(1e-3)
    for k in range(5):
        step.args[1].value = k * 1e-3                                # the time cell the caller sets
        assert step() == 0
        assert getter() == 0 and list(big[2:8]) == c.get(outputs)
    assert c.do_step(5e-3, 1e-3) == 0
    c.free()


def test_prepared_boolean_and_integer_gets_and_refusals_as_statuses(fmu_dir):
    c = FMUInstance(os.path.join(fmu_dir, "controller_example2.fmu"), "prep_b")
    c.initialize()
    flags = c.prepare_get(["measurement_invalid", "v_saturated"])
    count = c.prepare_get(["invalid_samples"])
    assert flags.function == "fmi2GetBoolean" and count.function == "fmi2GetInteger"
    y = c.prepare_set(["y"])
    y.values[0] = math.nan                                          # a measurement the controller refuses
    assert y() == 0 and c.do_step(0.0, 1e-3) == 1                  # fmi2Warning: the sample was refused
    assert flags() == 0 and count() == 0
    assert list(flags.values) == [int(b) for b in c.get(["measurement_invalid", "v_saturated"])]
    assert flags.values[0] == 1 and count.values[0] == 1 == c.get(["invalid_samples"])[0]
    # a refused step is a status, not an exception, and the instance stays usable
    assert c.do_step(0.7, 1e-3) == 2                               # does not continue the last point
    assert c.do_step(1e-3, 1e-3) == 0
    with pytest.raises(TypeError, match="one FMI type"):
        c.prepare_get(["u", "v_saturated"])
    with pytest.raises(TypeError, match="String"):
        c.prepare_get(["observer_method"])
    with pytest.raises(TypeError, match="ctypes array of 2 c_double"):
        c.prepare_get(["u", "v"], values=(ctypes.c_int * 2)())
    with pytest.raises(KeyError, match="no variable 'w'"):
        c.prepare_set(["y", "w"])
    with pytest.raises(ValueError, match="at least one"):
        c.prepare_get([])
    c.free()


def test_reset_restarts_the_instance_and_empties_its_log(fmu_dir):
    c = FMUInstance(os.path.join(fmu_dir, "controller_example3.fmu"), "prep_r")

    def run():
        c.initialize(parameters={"epsilon": 0.01})
        c.set({"y": 0.3})
        out = []
        for k in range(20):
            assert c.do_step(k * 1e-3, 1e-3) == 0
            out.append(c.get(["u", "theta_hat_1"]))
        return out

    first = run()
    received = message_count()
    assert c.do_step(0.5, 1e-3) == 2 and c.messages                  # refused and logged
    assert message_count() > received
    c.reset()
    assert c.messages == []
    assert run() == first
    c.free()
    c.free()                                                         # safe twice
    assert c.freed and not c.broken


class _SmallChunks(Master):
    """The master with a recording chunk of 7 rows, so every run spans many chunks."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, chunk_rows=7, **kwargs)


def _same(a, b):
    assert a.result.data.dtype == b.result.data.dtype
    for name in a.result.data.dtype.names:
        np.testing.assert_array_equal(a.result.data[name], b.result.data[name])
    assert a.report == b.report and a.result.meta == b.result.meta


def test_a_recording_longer_than_one_chunk_is_the_same_recording(fmu_dir, third_party, monkeypatch):
    spec = LoopSpec(target="example3", fmu_dir=fmu_dir, T=1e-3, stop=0.5, y0=0.3, delay=1, noise=1e-3, seed=3,
                    runtime="python")
    failing = LoopSpec(target="example2", fmu_dir=fmu_dir, T=1e-3, stop=1.0, plant_fmu={
        "path": third_party, "y": "position", "u": "force", "y_d": ["velocity"], "y_depends_on_u": False,
        "parameters": {"a": 1.0, "c": 2.0, "x0": 0.5, "nan_after": 0.2005}}, runtime="python")
    one = [run_loop(s)[0] for s in (spec, failing)]
    monkeypatch.setattr(closed_loop, "Master", _SmallChunks)
    many = [run_loop(s)[0] for s in (spec, failing)]
    assert len(many[0].result) == 501 and not many[0].failed                 # 72 chunks, the last one partly
    assert many[1].failed and len(many[1].result) == 201                     # failed inside a chunk
    for a, b in zip(one, many):
        _same(a, b)
    with pytest.raises(HgadaptError, match="chunk_rows"):
        Master({}, [], 1e-3, {}, chunk_rows=0)


def test_noise_is_python_random_gauss_in_step_order_across_draw_blocks(fmu_dir):
    """The noise stream is what the master always drew, one random.Random(seed).gauss(0, sigma) per
    step and noisy connection in the order of the plan, now drawn in blocks of 1024 steps."""
    run, _ = run_loop(LoopSpec(target="example3", fmu_dir=fmu_dir, T=1e-3, stop=2.5, y0=0.2, noise=1e-3, seed=7,
                               runtime="python"))
    rng = random.Random(7)
    draws = np.array([rng.gauss(0.0, 1e-3) for _ in range(len(run.result))])
    assert len(run.result) == 2501                                            # three blocks
    np.testing.assert_array_equal(run.result["y_measured"], run.result["y"] + draws)


def test_boolean_and_integer_columns_only_when_asked_and_no_strings(fmu_dir):
    def make(record):
        names = ["controller", "plant", "reference"]
        fmus = {n: FMUInstance(os.path.join(fmu_dir, f"{n}_example2.fmu"), f"cols_{n}") for n in names}
        conns = [Connection("plant.y", "controller.y"), Connection("controller.u", "plant.u")]
        conns += [Connection(f"reference.{v}", f"controller.{v}") for v in ("yr", "yr_d1", "yr_d2")]
        return Master(fmus, conns, 1e-3, record)

    m = make({"y": "plant.y", "v": "controller.v", "sat": "controller.v_saturated",
              "bad": "controller.invalid_samples"})
    S = float(m.fmus["controller"].variables["S"].start)
    run = m.run(0.2, parameters={"plant": {"y0": 1.0}})          # Fig. 5's start: the observer peaks
    assert not run.failed and run.result.names == ("time", "y", "v", "sat", "bad")
    assert run.result["sat"].dtype == bool and run.result["bad"].dtype == float
    np.testing.assert_array_equal(run.result["bad"], 0.0)
    assert np.any(run.result["sat"]) and not np.all(run.result["sat"])
    np.testing.assert_array_equal(run.result["sat"], np.abs(run.result["v"]) >= S)
    np.testing.assert_array_equal(run.result.time, np.arange(201) * 1e-3)
    m = make({"y": "plant.y", "m": "controller.observer_method"})
    with pytest.raises(HgadaptError, match=r"only Real, Boolean and Integer.*m \(String\)"):
        m.run(0.01)
    assert all(f.freed for f in m.fmus.values())


def test_no_module_uses_fmpy_private_attributes():
    pattern = re.compile(r"\._functions\b|\.fmu\._[a-z]|\bfmi2[A-Z]\w*\(\s*\w+\.fmu\.component")
    offenders = []
    for root, _, files in os.walk(os.path.join(REPO, "hgadapt")):
        for f in files:
            if f.endswith(".py"):
                path = os.path.join(root, f)
                with open(path) as fh:
                    for i, line in enumerate(fh, 1):
                        if pattern.search(line):
                            offenders.append(f"{os.path.relpath(path, REPO)}:{i}: {line.strip()}")
    assert offenders == []


@pytest.mark.parametrize("record", ["minimal", "full"])
def test_a_non_finite_output_is_caught_whether_read_alone_or_with_others(fmu_dir, third_party, record):
    """The plant's position is read alone (minimal) or with its velocity (full): either way the run
    stops at the first non-finite value, before anything is set from it."""
    plant = {"path": third_party, "y": "position", "u": "force", "y_d": ["velocity"], "y_depends_on_u": False,
             "parameters": {"a": 1.0, "c": 2.0, "x0": 0.5, "nan_after": 0.5}}
    run, _ = run_loop(LoopSpec(target="example2", fmu_dir=fmu_dir, T=1e-3, stop=2.0, plant_fmu=plant, record=record,
                               runtime="python"))
    f = run.report["failure"]
    assert f["status"] == "non-finite output" and f["time"] == 0.5
    assert f["message"] == "output plant.position turned non-finite (nan) at t = 0.5"
    assert len(run.result) == 500 and np.all(np.isfinite(run.result["y"]))
