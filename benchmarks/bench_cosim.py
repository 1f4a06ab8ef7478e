"""Cost of the co-simulation of Example 3 through its FMUs, and sweep throughput.

    python benchmarks/bench_cosim.py [--fmus DIR] [--quick]

Prints:

- microseconds per co-simulation step of the whole loop (controller, plant and
  reference FMUs, hgadapt's master), recording what a sweep records and everything;
- the master's own time against the sum of the three FMUs' fmi2DoStep times;
- the wall time of a 15 s run at T = 1e-3 and 1e-4 (FMU instances reused with fmi2Reset);
- the throughput of the 10 x 10 sweep epsilon in [0.01, 0.2] x T in [1e-4, 1e-2], 15 s
  each, on 2 local processes (``--quick``: 4 x 4, 6 s each).
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fmus", default=None, help="FMU folder (default: a fresh temporary one)")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    from hgadapt.cosim.closed_loop import FMUPool, LoopSpec, ensure_fmus, run_loop
    from hgadapt.cosim.sweep import SweepSpec, parse_axis, sweep

    tmp = tempfile.mkdtemp(prefix="hgadapt_bench_cosim_")
    fmus = args.fmus or os.path.join(tmp, "fmus")
    t0 = time.perf_counter()
    ensure_fmus("example3", fmus)
    print(f"building the Example 3 FMUs: {time.perf_counter() - t0:.1f} s")
    pool = FMUPool()
    run_loop(LoopSpec(target="example3", fmu_dir=fmus, T=1e-3, stop=1.0), pool)       # warm up
    for record in ("minimal", "full"):
        run, _ = run_loop(LoopSpec(target="example3", fmu_dir=fmus, T=1e-3, stop=15.0, y0=0.45, record=record),
                          pool, timing=True)
        tm = run.report["timing"]
        steps = run.report["steps"]
        loop_us = tm["loop_s"] / steps * 1e6
        fmu_us = {k: v / steps * 1e6 for k, v in tm["do_step_s"].items()}
        gs_us = {k: v / steps * 1e6 for k, v in tm["get_set_s"].items()}
        rest = loop_us - sum(fmu_us.values()) - sum(gs_us.values())
        print(f"whole loop, record={record}: {loop_us:.1f} us/step")
        print("  doStep:  " + ", ".join(f"{k} {v:.1f}" for k, v in fmu_us.items())
              + f" (sum {sum(fmu_us.values()):.1f})")
        print("  get/set: " + ", ".join(f"{k} {v:.1f}" for k, v in gs_us.items())
              + f" (sum {sum(gs_us.values()):.1f}; the controller samples inside them)")
        print(f"  the master's own Python: {rest:.1f} us/step")
    for T in (1e-3, 1e-4):
        t0 = time.perf_counter()
        run, _ = run_loop(LoopSpec(target="example3", fmu_dir=fmus, T=T, stop=15.0, y0=0.45, record="minimal"), pool)
        print(f"15 s run at T = {T:g}: {time.perf_counter() - t0:.2f} s wall ({run.report['steps']} steps, "
              f"{run.report['status']})")
    if args.quick:
        eps, Ts, stop = parse_axis("0.01:0.2:4"), parse_axis("1e-4:1e-2:4"), 6.0
    else:
        eps, Ts, stop = parse_axis("0.01:0.2:10"), parse_axis("1e-4:1e-2:10"), 15.0
    spec = SweepSpec("example3", epsilon=eps, T=Ts, stop=stop, transient=min(5.0, stop / 3), fmu_dir=fmus)
    out = os.path.join(tmp, "sweep")
    t0 = time.perf_counter()
    rows = sweep(spec, out, workers=2, progress=False)
    wall = time.perf_counter() - t0
    print(f"sweep {len(eps)} x {len(Ts)} ({len(rows)} runs, {stop:g} s each) on 2 processes: {wall:.1f} s, "
          f"{len(rows) / wall * 60:.0f} runs/min; compute inside the runs {sum(r['wall_s'] for r in rows):.1f} s")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
