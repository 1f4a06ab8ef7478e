"""Cost of ``hgadapt build TARGET --runtime python`` (the three pythonfmu FMUs, with their status shim).

    python benchmarks/bench_build.py [--target example3] [--repeat 3] [--venv DIR] [--zig-cold]

Three situations, each timed as a fresh ``hgadapt build`` process (wall clock, and the CPU
time of the process and its children, which a loaded machine does not inflate):

- ``warm``: this environment, the shim already in hgadapt's cache (one build first warms it);
- ``new venv, cold shim cache``: a virtual environment made for the benchmark (``--venv DIR``
  reuses one), with hgadapt installed from this checkout, and an empty hgadapt cache
  (``HGADAPT_CACHE_DIR``), so the shim is compiled for linux64 (cc) and win64 (zig); zig's
  cache is the machine's one for this zig version, which the new environment's zig shares
  (:func:`hgadapt.native.compiler.zig_environment`); the first of ``--repeat`` runs is the cold
  one, the later ones are warm in that environment;
- with ``--zig-cold``, also an empty zig cache: the first build on a machine, where zig builds
  the Windows C runtime (minutes; once per machine and zig version).

Also prints, from one in-process profile of a warm build, where its time goes.
The virtual environment's installation time (pip) is printed but is not part of the build.
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import io
import json
import os
import pstats
import resource
import shutil
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def timed(cmd, env):
    """(wall s, CPU s of the child and its children) of one run of cmd; raises if it fails."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    res = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if res.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{res.stdout}\n{res.stderr}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def build_cmd(python, target, out):
    return [python, "-m", "hgadapt.cli", "build", target, "--runtime", "python", "--out", out]


def make_venv(folder):
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "venv", folder], check=True)
    py = os.path.join(folder, "bin", "python")
    subprocess.run([py, "-m", "pip", "install", "-q", "-e", f"{REPO}[native]"], check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return py, time.perf_counter() - t0


def row(label, runs):
    walls = [w for w, _ in runs]
    cpus = [c for _, c in runs]
    first = f"{walls[0]:7.2f} s wall {cpus[0]:6.2f} s CPU"
    rest = (f"   later runs: best {min(walls[1:]):.2f} s wall, {min(cpus[1:]):.2f} s CPU" if len(runs) > 1 else "")
    print(f"{label:38s} first {first}{rest}", flush=True)


def profile_warm(target, out):
    """Where a warm build's time goes (in this process: cumulative seconds of the main parts)."""
    from hgadapt.cli import main
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):
        prof.runcall(main, ["build", target, "--runtime", "python", "--out", out])
    total = time.perf_counter() - t0
    stats = pstats.Stats(prof)
    parts = {"design (Prepared: design search, scipy)": ("build.py", "__init__"),
             "pythonfmu's FmuBuilder.build_FMU": ("builder.py", "build_FMU"),
             "status shim (shim_fmu: cached binary, zip rewrite)": ("pyshim.py", "shim_fmu"),
             "fmpy.validate_fmu": ("build.py", "validation_problems")}
    print(f"\nprofile of one warm build in-process ({total:.2f} s under the profiler):")
    for label, (file, fn) in parts.items():
        cum = sum(v[3] for k, v in stats.stats.items() if k[0].endswith(file) and k[2] == fn)
        print(f"  {label:52s} {cum:6.2f} s")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--target", default="example3")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--venv", help="reuse this virtual environment (made and installed if missing)")
    ap.add_argument("--zig-cold", action="store_true", help="also time a build with an empty zig cache")
    args = ap.parse_args(argv)
    from hgadapt.native.compiler import zig_version
    with open("/proc/loadavg") as fh:
        load = fh.read().split()[:3]
    print(f"hgadapt build {args.target} --runtime python; zig {zig_version()}; load average {' '.join(load)} "
          f"on {os.cpu_count()} cores", flush=True)
    tmp = tempfile.mkdtemp(prefix="hgadapt_bench_build_")
    try:
        env = dict(os.environ)
        env.pop("PYTHONPATH", None)
        cmd = build_cmd(sys.executable, args.target, os.path.join(tmp, "warm"))
        timed(cmd, env)                                       # warms the shim cache
        row("warm (this environment)", [timed(cmd, env) for _ in range(args.repeat)])

        venv = args.venv or os.path.join(tmp, "venv")
        if os.path.isfile(os.path.join(venv, "bin", "python")):
            py = os.path.join(venv, "bin", "python")
        else:
            py, secs = make_venv(venv)
            print(f"{'(new venv: python -m venv + pip install)':38s} {secs:7.1f} s, not counted", flush=True)
        # the machine's zig cache for the new environment's zig version (what its builds use by default)
        shared = subprocess.run([py, "-c", "import json; from hgadapt.native.compiler import zig_environment as z; "
                                 "print(json.dumps(z()))"], env=env, capture_output=True, text=True, check=True)
        cold = dict(env, HGADAPT_CACHE_DIR=os.path.join(tmp, "cache-cold"), **json.loads(shared.stdout))
        cmd = build_cmd(py, args.target, os.path.join(tmp, "cold"))
        row("new venv, cold shim cache", [timed(cmd, cold) for _ in range(args.repeat)])

        if args.zig_cold:
            bare = dict(env, HGADAPT_CACHE_DIR=os.path.join(tmp, "cache-zig-cold"))
            for key in ("ZIG_GLOBAL_CACHE_DIR", "ZIG_LOCAL_CACHE_DIR", "ZIG_LIB_DIR"):
                bare.pop(key, None)
            cmd = build_cmd(py, args.target, os.path.join(tmp, "zigcold"))
            row("new venv, cold shim and zig caches", [timed(cmd, bare)])

        profile_warm(args.target, os.path.join(tmp, "profiled"))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
