"""Benchmarks of the core library: prints figures, asserts nothing.

    python benchmarks/bench_core.py

- wall time of ``hgadapt reproduce`` (all of Figs. 1-8 and Example 1, with figures)
- cost of one sampled-controller step (SampledController.step, plain floats) per example
- cost of the numerical saturation-level search per example
"""

import math
import tempfile
import time

from hgadapt import SampledController
from hgadapt.examples import get_example
from hgadapt.reproduce import reproduce


def per_step_us(name, steps=20000):
    ex = get_example(name)
    d = ex.design(search=False, S=1e3, S_i=[1e6] * ex.plant.p) if name == "example1" else ex.design(search=False)
    c = SampledController(d, 1e-3)
    n = d.n
    yRs = [[0.1 * math.sin(k * 1e-3 + 0.5 * math.pi * j) for j in range(n + 1)] for k in range(steps)]
    ys = [0.1 * math.sin(k * 1e-3) + 0.01 for k in range(steps)]
    t = time.perf_counter()
    for y, yR in zip(ys, yRs):
        c.step(y, yR)
    return (time.perf_counter() - t) / steps * 1e6


def main():
    with tempfile.TemporaryDirectory() as out:
        t = time.perf_counter()
        metrics, _ = reproduce(out)
        total = time.perf_counter() - t
    print(f"reproduce (Figs. 1-8 + Example 1, PNGs and CSVs): {total:.2f} s")
    for k, v in metrics["seconds"].items():
        print(f"  {k:<14} {v:7.3f} s")
    for name in ("example1", "example2", "example3"):
        print(f"{name}: SampledController.step {per_step_us(name):6.2f} us/step")
    for name in ("example1", "example2", "example3"):
        ex = get_example(name)
        t = time.perf_counter()
        ex.design(S=None, S_i=None)
        print(f"{name}: saturation-level search {time.perf_counter() - t:6.2f} s")


if __name__ == "__main__":
    main()
