"""Cost of the co-simulation of Example 3 through its FMUs, the master's own share, and sweep throughput.

    python benchmarks/bench_cosim.py [--fmus DIR] [--quick] [--no-sweep] [--before REV]

Prints:

- the master's own cost per step: the Example 3 loop wired as ``hgadapt cosim`` wires
  it, through trivially cheap C FMUs with the same interfaces (``cheap_c_fmu.py``: each
  FMI call costs the FMU a few nanoseconds), so what is left is the master's Python and
  the ctypes calls it makes; the same FMI calls in a bare loop, for the ctypes share;
  and, side by side, the master of git revision ``--before`` (default: the one before
  the prepared loop), when git can show it;
- the same loop through the pythonfmu FMUs, per step, before and after, and split into
  the three doSteps, the get/set calls (the controller samples inside them) and the rest;
- the wall time of a 15 s run at T = 1e-3 and 1e-4 (FMU instances reused with fmi2Reset);
- the throughput of the 10 x 10 sweep epsilon in [0.01, 0.2] x T in [1e-4, 1e-2], 15 s
  each, on 2 local processes (``--quick``: 4 x 4, 6 s each; ``--no-sweep``: skipped).

Per-step costs are slopes: (time of a long run - time of a short run) / (extra steps),
the best of several repeats, so set-up, instantiation and the result's assembly do not
count.  They are CPU time of this process (``time.process_time``; every FMU here runs in
this process and thread), which a machine busy with other work disturbs far less than
wall time; the 15 s runs and the sweep are wall time.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
import types

BEFORE = "9bf532e"          # the master before the prepared loop (issue 9)
HERE = os.path.dirname(os.path.abspath(__file__))
CLOCK = time.process_time


def load_master(rev):
    """hgadapt/cosim/master.py at git revision ``rev`` as a module (None when git cannot show it)."""
    try:
        src = subprocess.run(["git", "show", f"{rev}:hgadapt/cosim/master.py"], capture_output=True, text=True,
                             check=True, cwd=HERE).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    mod = types.ModuleType(f"hgadapt.cosim._master_{rev}")
    mod.__package__ = "hgadapt.cosim"
    sys.modules[mod.__name__] = mod
    exec(compile(src, f"{rev}:hgadapt/cosim/master.py", "exec"), mod.__dict__)
    return mod


def per_step(spec_of, pool, masters, repeats, short=2.0, long=8.0, extra=None):
    """Seconds per step of run_loop with each master (label -> class): the slope between a short and
    a long run, the best of ``repeats``; the masters take turns, so a change of load hits them alike.

    ``extra``: label -> callable(steps) returning seconds per step, measured in the same turns."""
    import hgadapt.cosim.closed_loop as cl
    from hgadapt.cosim.closed_loop import run_loop
    saved = cl.Master
    best = {}
    try:
        for _ in range(repeats):
            for label, master in masters:
                cl.Master = master
                for stop in (short, long):
                    t0 = CLOCK()
                    run, info = run_loop(spec_of(stop), pool)
                    wall = CLOCK() - t0
                    assert not run.failed, run.report["failure"]
                    key = (label, stop)
                    best[key] = min(best.get(key, wall), wall)
            for label, fn in (extra or {}).items():
                best[label] = min(best.get(label, math.inf), fn(int(round((long - short) / info["T"]))))
    finally:
        cl.Master = saved
    out = {label: (best[(label, long)] - best[(label, short)]) / ((long - short) / info["T"])
           for label, _ in masters}
    out.update({label: best[label] for label in (extra or {})})
    return out


def bare_calls(spec):
    """The FMI calls the master makes per step (record as in ``spec``) in a bare loop, on instances of
    their own: returns (callable(steps) -> seconds per step, number of calls per step)."""
    import ctypes

    import hgadapt.cosim.closed_loop as cl
    from hgadapt.cosim.closed_loop import run_loop
    from hgadapt.cosim.provision import FMUPool
    made = {}

    class Keep(cl.Master):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            made["m"] = self

    saved, cl.Master = cl.Master, Keep
    try:
        run_loop(spec, FMUPool())          # the plan of that loop, on FMU instances nobody else uses
    finally:
        cl.Master = saved
    m = made["m"]
    insts = m.fmus
    for inst in insts.values():
        inst.reset()
        inst.initialize()
    calls = []
    for n, phase in m.order:
        if phase == "set":
            if m.sets[n]:
                calls.append(insts[n].prepare_set([c.target.split(".", 1)[1] for c in m.sets[n]]))
        elif m.reads[(n, phase)]:
            calls.append(insts[n].prepare_get(m.reads[(n, phase)]))
    for n, items in m.rec_other.items():
        if items:
            calls.append(insts[n].prepare_get([var for _, var, _ in items]))
    tcell = ctypes.c_double()
    calls += [inst.prepare_do_step(m.step, tcell) for inst in insts.values()]
    calls = [c.call if hasattr(c, "call") else c for c in calls]

    def burst(steps):
        t0 = CLOCK()
        for k in range(steps):
            tcell.value = k * m.step
            for c in calls:
                c()
        return (CLOCK() - t0) / steps
    return burst, len(calls)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fmus", default=None, help="FMU folder (default: a fresh temporary one)")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--no-sweep", action="store_true")
    ap.add_argument("--before", default=BEFORE, help="git revision of the master to compare with ('' : none)")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    sys.path.insert(0, HERE)
    from cheap_c_fmu import cheap_loop_fmus

    import hgadapt.cosim.master as current
    from hgadapt.cosim.closed_loop import run_loop
    from hgadapt.cosim.loop_spec import LoopSpec
    from hgadapt.cosim.provision import FMUPool, ensure_fmus
    from hgadapt.cosim.sweep import SweepSpec, parse_axis, sweep

    tmp = tempfile.mkdtemp(prefix="hgadapt_bench_cosim_")
    fmus = args.fmus or os.path.join(tmp, "fmus")
    t0 = time.perf_counter()
    ensure_fmus("example3", fmus, runtime="python")
    print(f"building the Example 3 FMUs: {time.perf_counter() - t0:.1f} s")
    cheap = os.path.join(tmp, "cheap")
    cheap_loop_fmus(fmus, cheap)
    masters = [("after", current.Master)]          # its default loop: C where it compiles
    old = load_master(args.before) if args.before else None
    if old is not None:
        class Before(old.Master):
            """The old master under today's run_loop, which passes a progress callback and the result's
            layout (``fields``), neither of which it took: the result is copied into that layout.  It
            had one ordering (Gauss-Seidel) and one loop (Python)."""

            def __init__(self, *a, ordering="gauss-seidel", loop=None, **k):
                super().__init__(*a, **k)

            def run(self, *a, progress=None, fields=None, **k):
                run = super().run(*a, **k)
                if fields is not None:
                    import numpy as np
                    data = np.zeros(len(run.result.data), dtype=fields)
                    for name in run.result.data.dtype.names:
                        data[name] = run.result.data[name]
                    run.result.data = data
                return run
        masters.insert(0, (f"before ({args.before})", Before))
    elif args.before:
        print(f"(git cannot show revision {args.before}: no before figures)")

    print("\nthe master's own cost, Example 3 loop through trivially cheap C FMUs, us/step (CPU):")
    pool = FMUPool()
    for record in ("minimal", "full"):
        def spec(stop, record=record):
            return LoopSpec(target="example3", fmu_dir=cheap, T=1e-3, stop=stop, y0=0.45, record=record,
                            runtime="python")
        burst, n_calls = bare_calls(spec(1.0))
        figures = {label: v * 1e6 for label, v in
                   per_step(spec, pool, masters, args.repeats, extra={"calls": burst}).items()}
        calls = figures.pop("calls")
        print(f"  record={record:7s} " + "   ".join(f"{label}: {v:5.2f}" for label, v in figures.items())
              + f"   (the {n_calls} FMI calls alone through ctypes, a bare Python loop: {calls:.2f}; "
              "after steps in C, without ctypes)")

    from fmpy import read_model_description
    for f in sorted(os.listdir(cheap)):          # what ran is what this section names: the cheap copies
        ident = read_model_description(os.path.join(cheap, f)).coSimulation.modelIdentifier
        assert ident.startswith("Cheap"), f"{f} was replaced by {ident}: the cheap figures above are not the master's"

    print("\nthe same loop through the pythonfmu FMUs, us/step (CPU):")
    run_loop(LoopSpec(target="example3", fmu_dir=fmus, T=1e-3, stop=1.0, runtime="python"), pool)       # warm up
    for record in ("minimal", "full"):
        def spec(stop, record=record):
            return LoopSpec(target="example3", fmu_dir=fmus, T=1e-3, stop=stop, y0=0.45, record=record,
                            runtime="python")
        figures = {label: v * 1e6 for label, v in per_step(spec, pool, masters, args.repeats).items()}
        print(f"  record={record:7s} " + "   ".join(f"{label}: {v:5.1f}" for label, v in figures.items()))
        run, _ = run_loop(LoopSpec(target="example3", fmu_dir=fmus, T=1e-3, stop=15.0, y0=0.45, record=record,
                                   runtime="python"),
                          pool, timing=True)
        tm = run.report["timing"]
        steps = run.report["steps"]
        loop_us = tm["loop_s"] / steps * 1e6
        fmu_us = {k: v / steps * 1e6 for k, v in tm["do_step_s"].items()}
        gs_us = {k: v / steps * 1e6 for k, v in tm["get_set_s"].items()}
        rest = loop_us - sum(fmu_us.values()) - sum(gs_us.values())
        print(f"    timed split (after; wall time, and timing adds its own cost): loop {loop_us:.1f}")
        print("      doStep:  " + ", ".join(f"{k} {v:.1f}" for k, v in fmu_us.items())
              + f" (sum {sum(fmu_us.values()):.1f})")
        print("      get/set: " + ", ".join(f"{k} {v:.1f}" for k, v in gs_us.items())
              + f" (sum {sum(gs_us.values()):.1f}; the controller samples inside them)")
        print(f"      the rest (the master's Python and the timing): {rest:.1f}")
    print()
    for T in (1e-3, 1e-4):
        t0 = time.perf_counter()
        run, _ = run_loop(LoopSpec(target="example3", fmu_dir=fmus, T=T, stop=15.0, y0=0.45, record="minimal",
                                   runtime="python"), pool)
        print(f"15 s run at T = {T:g}: {time.perf_counter() - t0:.2f} s wall ({run.report['steps']} steps, "
              f"{run.report['status']})")
    if not args.no_sweep:
        if args.quick:
            eps, Ts, stop = parse_axis("0.01:0.2:4"), parse_axis("1e-4:1e-2:4"), 6.0
        else:
            eps, Ts, stop = parse_axis("0.01:0.2:10"), parse_axis("1e-4:1e-2:10"), 15.0
        spec = SweepSpec("example3", epsilon=eps, T=Ts, stop=stop, transient=min(5.0, stop / 3), fmu_dir=fmus,
                         runtime="python")
        out = os.path.join(tmp, "sweep")
        t0 = time.perf_counter()
        rows = sweep(spec, out, workers=2, progress=False)
        wall = time.perf_counter() - t0
        print(f"sweep {len(eps)} x {len(Ts)} ({len(rows)} runs, {stop:g} s each) on 2 processes: {wall:.1f} s, "
              f"{len(rows) / wall * 60:.0f} runs/min; compute inside the runs {sum(r['wall_s'] for r in rows):.1f} s")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
