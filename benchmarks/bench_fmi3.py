"""The FMI 3.0 native FMUs against the FMI 2.0 ones, in hgadapt's master and in the plain C host.

    python benchmarks/bench_fmi3.py [--steps N]

Prints, for Example 3 (its default T and y0 = 0), the us per loop step of:

- the FMI 2.0 loop in the master's C stepping loop, and in its Python stepping loop;
- the FMI 3.0 loop in the master's C stepping loop, and in its Python stepping loop;
- the C closed-loop host (tests/c_host/loop_host.c, no Python), FMI 2.0 and FMI 3.0 (-DHG_HOST_FMI3).

Each figure is the best of 3 runs of N steps (default 75 000, 15 s of Example 3), CPU time of the run.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
import zipfile
from xml.etree import ElementTree as ET

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _master(folder, version, loop, steps):
    from hgadapt.cosim.closed_loop import run_loop
    from hgadapt.cosim.loop_spec import LoopSpec
    from hgadapt.cosim.provision import ensure_fmus
    paths = ensure_fmus("example3", folder, "native", version)
    from fmpy import read_model_description
    T = float(read_model_description(paths["controller"]).defaultExperiment.stepSize)
    spec = LoopSpec(target="example3", fmu_dir=folder, runtime="native", fmi_version=version, loop=loop,
                    T=T, stop=steps * T)
    best = None
    for _ in range(3):
        t0 = time.process_time()
        run, _ = run_loop(spec)
        dt = time.process_time() - t0
        assert not run.failed, run.report["failure"]
        assert run.loop == loop, (run.loop, loop)            # the figure is the loop it names
        best = dt if best is None else min(best, dt)
    return best / steps * 1e6, paths, T


def _host(paths, version, steps, T, work):
    exe = os.path.join(work, f"loop_host{version}")
    flags = ["-DHG_HOST_FMI3"] if version == 3 else []
    subprocess.run(["cc", "-std=c99", "-O2", *flags, "-o", exe, os.path.join(REPO, "tests", "c_host", "loop_host.c"),
                    "-ldl", "-lm"], check=True)
    args, vrs = [], {}
    for kind in ("controller", "plant", "reference"):
        folder = os.path.join(work, f"{kind}{version}")
        with zipfile.ZipFile(paths[kind]) as zf:
            zf.extractall(folder)
            md = ET.fromstring(zf.read("modelDescription.xml"))
        vars_ = md.find("ModelVariables")
        vrs[kind] = {(sv.get("name")): sv.get("valueReference") for sv in vars_}
        args += [folder, md.find("CoSimulation").get("modelIdentifier"),
                 md.get("instantiationToken") if version == 3 else md.get("guid")]
    c, p, r = vrs["controller"], vrs["plant"], vrs["reference"]
    yr = ["yr", "yr_d1", "yr_d2", "yr_d3"]
    amap = [f"cy={c['y']}", f"cu={c['u']}", "cyr=" + ",".join(c[n] for n in yr), f"py={p['y']}", f"pu={p['u']}",
            "ryr=" + ",".join(r[n] for n in yr)]
    best = None
    for _ in range(3):
        out = subprocess.run([exe, repr(T), str(steps), "0"] + args + amap, capture_output=True, text=True,
                             check=True)
        us = float(out.stderr.split("loop_host: ")[-1].split(" us")[0])
        best = us if best is None else min(best, us)
    return best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=75_000)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench_fmi3_") as work:
        fmus = os.path.join(work, "fmus")
        rows = []
        us2c, paths2, T = _master(fmus, 2, "c", args.steps)
        us2p, _, _ = _master(fmus, 2, "python", args.steps)
        us3c, paths3, _ = _master(fmus, 3, "c", args.steps)
        us3p, _, _ = _master(fmus, 3, "python", args.steps)
        rows += [("master, C loop, FMI 2.0", us2c), ("master, Python loop, FMI 2.0", us2p),
                 ("master, C loop, FMI 3.0", us3c), ("master, Python loop, FMI 3.0", us3p)]
        rows += [("C host, FMI 2.0", _host(paths2, 2, args.steps, T, work)),
                 ("C host, FMI 3.0", _host(paths3, 3, args.steps, T, work))]
    print(f"Example 3, T = {T:g} s, {args.steps} steps, best of 3 (us per loop step):")
    for name, us in rows:
        print(f"  {name:32s} {us:8.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
