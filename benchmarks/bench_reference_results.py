"""What the reference results (the FMI Cross-Check files) add to ``hgadapt build``, and what replaying them costs.

    python benchmarks/bench_reference_results.py [--targets example1,example2,example3] [--repeat 3]

For each target, in this process, after one warm-up:

- ``spec run``: the closed-loop run of the executable specification (:func:`hgadapt.cross_check.run_for`,
  1000 steps at the FMUs' default step), best of ``--repeat``;
- ``write``: the three FMUs' files written from it (the CSVs, ``repr`` of every number), best of
  ``--repeat``; and their sizes;
- ``replay``: ``hgadapt check --fmu``'s replay of each FMU through fmpy (python and native runtime);
- ``build``: ``build_target(target, runtime="python", validate=False)`` with and without the reference
  results, alternated, best of ``--repeat`` (wall and process CPU time): the difference is what the
  files add to a warm build.

Prints the load average before and after (the machine is shared; the CPU times are what the load
does not inflate).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)


def best(fn, repeat):
    walls, cpus = [], []
    for _ in range(repeat):
        w, c = time.perf_counter(), time.process_time()
        fn()
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    return min(walls), min(cpus)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--targets", default="example1,example2,example3")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    from hgadapt.build import build_target
    from hgadapt.cosim.provision import ensure_fmus
    from hgadapt.cosim.regression import regression
    from hgadapt.cross_check import reference_files, run_for, write_reference_files
    from hgadapt.staging import Prepared
    print(f"load average before: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    with tempfile.TemporaryDirectory(prefix="bench_refres_") as tmp:
        for target in args.targets.split(","):
            results = build_target(target, tmp, runtime="python", validate=False)          # warm-up, and the FMUs
            prep = Prepared(target)
            run = run_for(prep.example, prep.payload)
            spec = best(lambda: run_for(prep.example, prep.payload), args.repeat)
            write = best(lambda: [write_reference_files(r["path"], r["kind"], run) for r in results], args.repeat)
            sizes = {r["kind"]: [os.path.getsize(f) // 1000 for f in reference_files(r["path"]).values()
                                 if os.path.exists(f)] for r in results}
            print(f"{target}: {run.steps} steps of {run.step:g} s; spec run {spec[0] * 1e3:.0f} ms "
                  f"(CPU {spec[1] * 1e3:.0f} ms), write {write[0] * 1e3:.0f} ms (CPU {write[1] * 1e3:.0f} ms); "
                  f"sizes kB (in, ref, opt): {sizes}")
            native = ensure_fmus(target, tmp, "native")
            for r in results:
                t_py = best(lambda: regression(r["path"]), 1)[0]
                t_nat = best(lambda: regression(native[r["kind"]]), 1)[0]
                print(f"  replay {r['kind']}: python {t_py:.3f} s, native {t_nat:.3f} s")
            walls = {True: [], False: []}
            cpus = {True: [], False: []}
            for _ in range(args.repeat):
                for ref in (False, True):
                    w, c = time.perf_counter(), time.process_time()
                    build_target(target, tmp, runtime="python", validate=False, reference_results=ref)
                    walls[ref].append(time.perf_counter() - w)
                    cpus[ref].append(time.process_time() - c)
            print(f"  warm python build: {min(walls[False]):.2f} s (CPU {min(cpus[False]):.2f} s) without the "
                  f"reference results, {min(walls[True]):.2f} s (CPU {min(cpus[True]):.2f} s) with them: "
                  f"{min(walls[True]) - min(walls[False]):+.2f} s (CPU {min(cpus[True]) - min(cpus[False]):+.2f} s)")
    print(f"load average after: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
