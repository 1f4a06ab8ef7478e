"""The README's quick-start sweep (25 runs of Example 3, 2 processes): this tree against an older revision.

    python benchmarks/bench_quickstart.py [--before REV] [--repeats N] [--grid10]

Runs ``hgadapt sweep --out DIR`` exactly as the README's quick start does (the defaults: epsilon
0.005:0.2:5 x T 2e-4:1e-2:5, 10 s each, 2 local processes; ``--grid10``: bench_native.py's
10 x 10 sweep instead, epsilon 0.01:0.2:10 x T 1e-4:1e-2:10, 15 s each) with this tree's hgadapt and with
the one of git revision ``--before`` (default 6c8dafa, before the C stepping loop, the stored
state-feedback benchmark and the cheaper figures), each in a fresh process and into a fresh
folder, turn about, and prints the wall times (best of ``--repeats``) and their ratio.  The FMUs
are built first, by each revision into a folder of its own, and not timed.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
RUN = "import sys; from hgadapt.cli import main; sys.exit(main(sys.argv[1:]))"


def export(rev, dest):
    """The hgadapt package of git revision ``rev`` unpacked into ``dest`` (False when git cannot)."""
    try:
        archive = subprocess.run(["git", "archive", rev, "hgadapt"], capture_output=True, check=True, cwd=REPO).stdout
        subprocess.run(["tar", "-x", "-C", dest], input=archive, check=True)
    except (OSError, subprocess.CalledProcessError):
        return False
    return True


def hgadapt(pythonpath, *args):
    env = dict(os.environ, PYTHONPATH=pythonpath)
    env.pop("HGADAPT_LOOP", None)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", RUN, *args], check=True, env=env, cwd=pythonpath,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", default="6c8dafa")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--grid10", action="store_true")
    args = ap.parse_args(argv)
    grid = (["--epsilon", "0.01:0.2:10", "--T", "1e-4:1e-2:10", "--stop", "15", "--transient", "4"]
            if args.grid10 else [])
    tmp = tempfile.mkdtemp(prefix="hgadapt_bench_quickstart_")
    try:
        old = os.path.join(tmp, "old")
        os.makedirs(old)
        trees = {"this tree": REPO}
        if export(args.before, old):
            trees[args.before] = old
        fmus = {}
        for label, tree in trees.items():
            fmus[label] = os.path.join(tmp, f"fmus_{len(fmus)}")
            hgadapt(tree, "build", "example3", "--out", fmus[label])
        best = {label: float("inf") for label in trees}
        for i in range(args.repeats):
            for label, tree in trees.items():
                out = os.path.join(tmp, f"out_{i}_{label.replace(' ', '_')}")
                best[label] = min(best[label], hgadapt(tree, "sweep", *grid, "--fmus", fmus[label], "--out", out,
                                                       "--no-progress"))
        what = "the 10 x 10 sweep (100 runs of 15 s" if args.grid10 else "README quick-start sweep (25 runs"
        print(f"{what}, 2 processes), wall time, best of {args.repeats}:")
        for label, s in best.items():
            print(f"  {label:12s} {s:6.1f} s")
        if len(best) == 2:
            print(f"  this tree / {args.before} = {best['this tree'] / best[args.before]:.2f}")
        print(f"(Python {sys.version.split()[0]})")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
