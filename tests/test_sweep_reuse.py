"""Sweeps that reuse what they built: FMU instances reset between runs, the state-feedback benchmark
computed once per group and kept in the sweep folder."""

import csv
import os

import numpy as np
import pytest

from hgadapt.cosim import metrics
from hgadapt.cosim.closed_loop import run_loop
from hgadapt.cosim.loop_spec import LoopSpec
from hgadapt.cosim.provision import FMUPool


def _same(a, b):
    assert a.result.data.dtype == b.result.data.dtype
    for name in a.result.data.dtype.names:
        np.testing.assert_array_equal(a.result.data[name], b.result.data[name], err_msg=name)
    assert a.report["status"] == b.report["status"] and a.report["steps"] == b.report["steps"]


@pytest.mark.parametrize("runtime", ["native", "python"])
def test_instances_reset_between_runs_give_the_rows_of_fresh_instances(fmu_dir, third_party, runtime):
    plant = {"path": third_party, "y": "position", "u": "force", "y_d": ["velocity"], "y_depends_on_u": False,
             "parameters": {"a": 1.0, "c": 2.0, "x0": 0.5}}
    specs = [LoopSpec(target="example3", fmu_dir=fmu_dir, T=1e-3, stop=0.5, y0=0.3, noise=1e-3, seed=2,
                      runtime=runtime, record="minimal"),
             LoopSpec(target="example3", fmu_dir=fmu_dir, T=2e-3, stop=0.4, y0=-0.2, epsilon=0.02, delay=1,
                      runtime=runtime, record="minimal"),
             LoopSpec(target="example2", fmu_dir=fmu_dir, T=1e-3, stop=0.3, plant_fmu=plant, runtime=runtime)]
    fresh = [run_loop(s)[0] for s in specs]
    pool = FMUPool()
    first = [run_loop(s, pool)[0] for s in specs]
    held = {path: [id(i) for i in stack] for path, stack in pool.free.items()}
    again = [run_loop(s, pool)[0] for s in reversed(specs)][::-1]
    assert {path: [id(i) for i in stack] for path, stack in pool.free.items()} == held   # the same instances
    assert sum(len(v) for v in held.values()) == 6          # ex3: controller, plant, reference; ex2: the same
    for a, b, c in zip(fresh, first, again):
        _same(a, b)
        _same(a, c)


def _sweep(fmu_dir, out, **kw):
    from hgadapt.cosim.sweep import SweepSpec, sweep
    spec = SweepSpec("example3", epsilon=[0.02, 0.05], T=[1e-3, 3e-3], stop=2.0, transient=1.0, fmu_dir=fmu_dir,
                     runtime="native", **kw)
    return spec, sweep(spec, str(out), workers=1, progress=False)


def test_the_benchmark_is_computed_once_per_group_and_kept_for_a_resumed_sweep(fmu_dir, tmp_path, monkeypatch):
    from hgadapt.cosim.sweep import plan_runs, run_one
    out = tmp_path / "sw"
    spec, rows = _sweep(fmu_dir, out)
    folder = out / "benchmark"
    files = sorted(os.listdir(folder))
    # T = 1e-3 and 3e-3 with stop 2: stops 2.0 and 2.001 (667 steps): two groups
    assert len(files) == 2 and all(f.startswith("sf_") and f.endswith(".npy") for f in files), files
    assert all(r["status"] == "ok" and r["rms_e_sf"] is not None for r in rows)
    # The stored benchmark gives the rows a benchmark computed afresh gives.
    metrics._SF_CACHE.clear()
    metrics.use_benchmark_folder(None)
    common = {"target": "example3", "fmu_dir": os.path.abspath(fmu_dir), "stop": 2.0, "transient": 1.0, "seed": 0,
              "observer_start": "zero", "runtime": "native", "plant_fmu": None, "reference_fmu": None}
    by_id = {r["run_id"]: r for r in rows}
    for run in plan_runs(spec):
        fresh = run_one(run, common)
        for key in ("rms_e", "rms_e_sf", "rms_e_excess", "sf_distance_y", "sf_rms_distance_y"):
            assert float(fresh[key]) == float(by_id[run["run_id"]][key]), key
    # Resumed (a row removed): nothing is computed again here, and the worker reads the stored benchmark:
    # one altered on disk (y shifted by 0.01) shows in the row run again, and only there.
    with open(out / "runs.csv", newline="") as fh:
        body = list(csv.reader(fh))
    with open(out / "runs.csv", "w", newline="") as fh:
        csv.writer(fh).writerows(body[:-1])
    redo = body[-1][0]
    for f in files:
        data = np.load(folder / f)
        data["y"] += 0.01
        np.save(folder / f, data)
    mtimes = {f: os.stat(folder / f).st_mtime_ns for f in files}

    def no_simulation(*a, **k):
        raise AssertionError("the benchmark was computed again")
    import importlib
    monkeypatch.setattr(importlib.import_module("hgadapt.simulate"), "simulate", no_simulation)
    metrics._SF_CACHE.clear()
    _, again = _sweep(fmu_dir, out)
    metrics.use_benchmark_folder(None)
    assert {f: os.stat(folder / f).st_mtime_ns for f in sorted(os.listdir(folder))} == mtimes
    again = {r["run_id"]: r for r in again}
    assert set(again) == set(by_id)
    for rid, row in by_id.items():
        if rid == redo:
            assert again[rid]["rms_e"] == row["rms_e"] and again[rid]["rms_e_sf"] != row["rms_e_sf"]
        else:
            assert {k: v for k, v in again[rid].items() if k != "wall_s"} == \
                {k: v for k, v in row.items() if k != "wall_s"}
