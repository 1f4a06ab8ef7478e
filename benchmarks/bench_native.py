"""The native (C) FMUs against the pythonfmu ones and the in-process loop, side by side in one run.

    python benchmarks/bench_native.py [--quick] [--no-sweep]

Prints, for Example 3 (T = 1 ms, y0 = 0.45):

- us per loop step of the whole loop through hgadapt's master with the native FMUs (in the
  master's C loop, and in its Python loop: the old path), with the pythonfmu FMUs, and of the in-process pure-Python loop ``hgadapt.sampled.simulate_sampled``
  (the same controller, plant and reference, no FMI), as slopes between a 3 s and a 12 s run
  (best of 3), CPU time of the process, and their ratios;
- us per loop step of the three native FMUs in the C closed-loop host
  (tests/c_host/loop_host.c: no Python in the process, no recording), 200 000 steps, and the
  master's C loop against it;
- the peak resident memory of a 1e6-step run with the full record (a process of its own);
- the wall time of the 10 x 10 sweep epsilon in [0.01, 0.2] x T in [1e-4, 1e-2], 15 s each, on
  2 local processes, native with the C loop and with the Python loop (the old path), and
  pythonfmu (``--quick``: 4 x 4 runs of 6 s; ``--no-sweep``: skipped).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import zipfile
from xml.etree import ElementTree as ET

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
CLOCK = time.process_time


def slope(run, short=3.0, long=12.0, repeats=3):
    """Seconds per step: (time of a long run - time of a short run) / extra steps, best of ``repeats``."""
    best = float("inf")
    for _ in range(repeats):
        t0 = CLOCK()
        n0 = run(short)
        t1 = CLOCK()
        n1 = run(long)
        t2 = CLOCK()
        best = min(best, ((t2 - t1) - (t1 - t0)) / (n1 - n0))
    return best


def loop_cost(fmu_dir, runtime, loop=None):
    from hgadapt.cosim.closed_loop import run_loop
    from hgadapt.cosim.loop_spec import LoopSpec
    from hgadapt.cosim.provision import FMUPool
    pool = FMUPool()

    def run(stop):
        res, _ = run_loop(LoopSpec(target="example3", fmu_dir=fmu_dir, T=1e-3, stop=stop, y0=0.45, runtime=runtime,
                                   record="minimal", loop=loop), pool)
        assert not res.failed, res.report["failure"]
        return res.report["steps"]
    run(1.0)                      # instances made, FMUs built
    return slope(run)


def inprocess_cost():
    from hgadapt.examples import get_example
    from hgadapt.sampled import simulate_sampled
    ex = get_example("example3")
    d = ex.design(search=False)

    def run(stop):
        r = simulate_sampled(d, ex.physical, ex.theta, ex.reference, T=1e-3, t_end=stop, y0=0.45, substeps=1)
        return len(r.data) - 1
    return slope(run)


def c_host_cost(fmu_dir, tmp, steps=200_000):
    cc = shutil.which("cc")
    if cc is None:
        return None
    exe = os.path.join(tmp, "loop_host")
    subprocess.run([cc, "-O2", "-o", exe, os.path.join(REPO, "tests", "c_host", "loop_host.c"), "-ldl", "-lm"],
                   check=True)
    args, vrs = [], {}
    for kind in ("controller", "plant", "reference"):
        path = os.path.join(fmu_dir, f"{kind}_example3_native.fmu")
        folder = os.path.join(tmp, kind)
        with zipfile.ZipFile(path) as zf:
            zf.extractall(folder)
            md = ET.fromstring(zf.read("modelDescription.xml"))
        args += [folder, md.find("CoSimulation").get("modelIdentifier"), md.get("guid")]
        vrs[kind] = {sv.get("name"): sv.get("valueReference") for sv in md.find("ModelVariables")}
    c, p, r = vrs["controller"], vrs["plant"], vrs["reference"]
    yr = ["yr", "yr_d1", "yr_d2", "yr_d3"]
    amap = [f"cy={c['y']}", f"cu={c['u']}", "cyr=" + ",".join(c[n] for n in yr), f"py={p['y']}", f"pu={p['u']}",
            "ryr=" + ",".join(r[n] for n in yr), f"pp={p['y0']}:0.45"]
    best = float("inf")
    for _ in range(3):
        out = subprocess.run([exe, "1e-3", str(steps), "0"] + args + amap, capture_output=True, text=True, check=True,
                             env={"PATH": "/usr/bin:/bin"})
        best = min(best, float(re.search(r"([0-9.]+) us per loop step", out.stderr).group(1)))
    return best


def sweep_time(fmu_dir, runtime, quick, out, loop=None):
    """Wall time of the 10 x 10 sweep (``loop``: the workers' HGADAPT_LOOP, None: the default, C)."""
    from hgadapt.cosim.sweep import SweepSpec, sweep
    import numpy as np
    k, stop = (4, 6.0) if quick else (10, 15.0)
    spec = SweepSpec("example3", epsilon=list(np.geomspace(0.01, 0.2, k)), T=list(np.geomspace(1e-4, 1e-2, k)),
                     stop=stop, transient=min(4.0, stop / 3), fmu_dir=fmu_dir, runtime=runtime)
    old = os.environ.get("HGADAPT_LOOP")
    if loop:
        os.environ["HGADAPT_LOOP"] = loop        # the spawned workers inherit it
    try:
        t0 = time.perf_counter()
        rows = sweep(spec, out, workers=2, progress=False)
        return time.perf_counter() - t0, len(rows)
    finally:
        os.environ.pop("HGADAPT_LOOP", None)
        if old is not None:
            os.environ["HGADAPT_LOOP"] = old


MEMORY_RUN = """
import resource, sys, time
from hgadapt.cosim.closed_loop import run_loop
from hgadapt.cosim.loop_spec import LoopSpec
t0 = time.perf_counter()
run, _ = run_loop(LoopSpec(target="example3", fmu_dir=sys.argv[1], T=1e-5, stop=10.0, y0=0.45, runtime="native",
                           record="full", loop=sys.argv[2]))
assert not run.failed and len(run.result) == 1_000_001, run.report["failure"]
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, time.perf_counter() - t0, len(run.result.names))
"""


def memory_of_a_long_run(fmu_dir, loop):
    """(peak resident MB, wall s, columns) of a 1e6-step Example 3 run with the full record, in a process of its own."""
    out = subprocess.run([sys.executable, "-c", MEMORY_RUN, fmu_dir, loop], capture_output=True, text=True,
                         check=True)
    mb, wall, cols = out.stdout.split()
    return float(mb), float(wall), int(cols)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--no-sweep", action="store_true")
    args = ap.parse_args(argv)
    from hgadapt.build import build
    tmp = tempfile.mkdtemp(prefix="hgadapt_bench_native_")
    fmu_dir = os.path.join(tmp, "fmus")
    build(["example3"], fmu_dir, validate=False, runtime="python")
    build(["example3"], fmu_dir, validate=False, runtime="native")
    nat = loop_cost(fmu_dir, "native", "c")
    nat_py = loop_cost(fmu_dir, "native", "python")
    py = loop_cost(fmu_dir, "python", "c")
    inproc = inprocess_cost()
    print("Example 3 loop, T = 1 ms, us per loop step (CPU time, slope of 3 s -> 12 s runs, best of 3)")
    print(f"  native FMUs + hgadapt's master, C loop      {nat * 1e6:8.3f}   ({nat / inproc:.3f} x the in-process loop)")
    print(f"  native FMUs + hgadapt's master, Python loop {nat_py * 1e6:8.3f}   (the old path; C loop / this = "
          f"{nat / nat_py:.3f})")
    print(f"  pythonfmu FMUs + hgadapt's master, C loop   {py * 1e6:8.3f}   ({py / inproc:.2f} x the in-process loop)")
    print(f"  in-process simulate_sampled                 {inproc * 1e6:8.3f}")
    host = c_host_cost(fmu_dir, tmp)
    if host is not None:
        print(f"  native FMUs in the C loop host              {host:8.3f}   (tests/c_host/loop_host.c, no Python, "
              "no recording)")
        print(f"  hgadapt's master (C loop, recording) / the C host = {nat * 1e6 / host:.2f}")
    for loop in ("c", "python"):
        mb, wall, cols = memory_of_a_long_run(fmu_dir, loop)
        print(f"1e6 steps (T = 1e-5, 10 s), full record ({cols} columns), {loop} loop: peak resident {mb:.0f} MB, "
              f"{wall:.1f} s wall")
    if not args.no_sweep:
        tn, n = sweep_time(fmu_dir, "native", args.quick, os.path.join(tmp, "sweep_native"), "c")
        to, _ = sweep_time(fmu_dir, "native", args.quick, os.path.join(tmp, "sweep_native_old"), "python")
        tp, _ = sweep_time(fmu_dir, "python", args.quick, os.path.join(tmp, "sweep_python"), "c")
        print(f"sweep of {n} runs on 2 processes: native {tn:.1f} s (C loop), native {to:.1f} s (Python loop, "
              f"the old path; new / old = {tn / to:.2f}), pythonfmu {tp:.1f} s (native / pythonfmu = {tn / tp:.2f})")
    print(f"(Python {sys.version.split()[0]})")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
