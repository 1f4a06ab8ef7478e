"""The same design on every CPU: levels and P under each OpenBLAS core type (run by hand).

    python benchmarks/design_cpu_independence.py [--core-types Haswell,SandyBridge,Prescott,Zen]

OpenBLAS (the BLAS and LAPACK under numpy and scipy) picks its kernels by CPU, and
``OPENBLAS_CORETYPE`` makes it use another CPU's kernels on this one: the closest this
machine gets to designing on another machine.  For each core type (and the machine's own
choice, ``default``) a fresh interpreter designs Examples 1-3, the worked pendulum of
``examples/my_plant.py`` and five plants of this script's own, with the saturation levels
computed (``S=None, S_i=None``), and reports its levels, K and P b (what goes into the
controller FMU), P, c1 .. c4 and the maxima found.  The parent prints a table, compares
them bit for bit (``float.hex``) and says whether every core type gave identical numbers;
exit status 1 if not.

Not a test: it changes the OpenBLAS setting, which the test suite and CI must not do.
"""

import argparse
import json
import math
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
CORE_TYPES = ("Haswell", "SandyBridge", "Prescott", "Zen")


def own_plants():
    """Plants of this script's making: name -> keyword arguments of hgadapt.design.design."""
    from hgadapt import Ball, Box, Ellipsoid, Hypercube, IOPlant, LevelSet

    plants = {}
    # n = 1, m = 0: y' = -y + theta_1 sin y + theta_2 y^2 + u.
    p1 = IOPlant(n=1, m=0, f0=lambda x, z: -x[0], f=lambda x, z: [math.sin(x[0]), x[0] * x[0]],
                 g0=1.0, g=[0.0, 0.0], omega=Hypercube([-1.0, 0.0], [1.0, 0.5], 0.1), name="first_order")
    plants["first_order (n=1, m=0)"] = dict(plant=p1, K=[2.0], gamma=[5.0, 2.0], alpha=[1.0],
                                            E0=Box.symmetric([0.5]), reference=Box.symmetric([1.0, 0.5]))
    # n = 2, m = 0, Duffing: y'' = -0.2 y' - theta_1 y - theta_2 y^3 + u.
    p2 = IOPlant(n=2, m=0, f0=lambda x, z: -0.2 * x[1], f=lambda x, z: [-x[0], -x[0] ** 3],
                 g0=1.0, g=[0.0, 0.0], omega=Hypercube([0.5, 0.0], [2.0, 1.0], 0.1), name="duffing")
    plants["duffing (n=2, m=0)"] = dict(plant=p2, poles=[-2.0, -2.0], gamma=[10.0, 10.0],
                                        E0=Box.symmetric([0.5, 0.5]), reference=Box.symmetric([1.0, 1.0, 1.0]))
    # n = 2, m = 0, an unknown input gain: y'' = -sin y + theta_1 y' + (1 + theta_2) u.
    p3 = IOPlant(n=2, m=0, f0=lambda x, z: -math.sin(x[0]), f=lambda x, z: [x[1], 0.0],
                 g0=1.0, g=[0.0, 1.0], omega=Hypercube([-1.0, -0.5], [0.0, 0.5], 0.05), name="input_gain")
    plants["input_gain (n=2, m=0, theta in g)"] = dict(
        plant=p3, poles=[-1.5, -2.5], gamma=[5.0, 1.0], E0=Box.symmetric([0.3, 0.3]),
        reference=Box.symmetric([0.5, 0.5, 0.5]))
    # n = 3, m = 1: y''' = u + x_1 x_2 + theta_1 cos x_1 (an integrator in the plant: z = [u]).
    p4 = IOPlant(n=3, m=1, f0=lambda x, z: z[0] + x[0] * x[1], f=lambda x, z: [math.cos(x[0])],
                 g0=1.0, g=[0.0], omega=Hypercube([0.0], [1.0], 0.1), name="third_order")
    plants["third_order (n=3, m=1)"] = dict(plant=p4, poles=[-1.0, -2.0, -3.0], gamma=5.0,
                                            E0=LevelSet(1.0), Z=Box.symmetric([5.0]),
                                            reference=Box.symmetric([0.2, 0.2, 0.2, 0.2]))
    # n = 4, m = 0, a ball Omega and an ellipsoid E0 (c1 and c2 by their eigenvalue bounds):
    # y'''' = theta_1 x_1 x_2 + theta_2 cos x_3 + u.
    p5 = IOPlant(n=4, m=0, f0=lambda x, z: 0.0, f=lambda x, z: [x[0] * x[1], math.cos(x[2])],
                 g0=1.0, g=[0.0, 0.0], omega=Ball(2, 1.0, 0.2), name="fourth_order")
    plants["fourth_order (n=4, m=0, ball)"] = dict(
        plant=p5, poles=[-1.0, -1.5, -2.0, -2.5], gamma=[[4.0, 1.0], [1.0, 3.0]],
        E0=Ellipsoid([[4.0, 1.0, 0.0, 0.0], [1.0, 3.0, 0.5, 0.0], [0.0, 0.5, 2.0, 0.0], [0.0, 0.0, 0.0, 1.0]], 0.1),
        reference=Box.symmetric([0.3, 0.3, 0.3, 0.3, 0.3]))
    return plants


def designs():
    """name -> a function that designs it with computed levels."""
    import runpy

    from hgadapt.design import design
    from hgadapt.examples import get_example
    out = {name: (lambda name=name: get_example(name).design(S=None, S_i=None))
           for name in ("example1", "example2", "example3")}
    pendulum = runpy.run_path(os.path.join(HERE, "..", "examples", "my_plant.py"))["make"]
    out["pendulum (examples/my_plant.py)"] = lambda: pendulum().design(S=None, S_i=None)
    for name, kw in own_plants().items():
        kw = dict(kw)
        plant = kw.pop("plant")
        out[name] = lambda plant=plant, kw=kw: design(plant, S=None, S_i=None, **kw)
    return out


def child():
    rows = {}
    for name, make in designs().items():
        t = time.perf_counter()
        d = make()
        rows[name] = {
            "levels": [float(d.S)] + [float(s) for s in d.S_i],
            "max_found": d.saturation_search["max_found"],
            "check_passed": d.saturation_search["check_passed"],
            "Pb": d.Pb,
            "K": list(d.K),
            "P": d.P.tolist(),
            "c": [d.c1, d.c2, d.c3, d.c4],
            "seconds": time.perf_counter() - t,
        }
    json.dump(rows, sys.stdout)


def bits(v):
    return [float(a).hex() for a in v]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--core-types", default=",".join(CORE_TYPES),
                    help="comma-separated OPENBLAS_CORETYPE values (default: %(default)s)")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        child()
        return 0
    cores = ["default"] + [c for c in args.core_types.split(",") if c]
    results = {}
    for core in cores:
        env = dict(os.environ)
        env.pop("OPENBLAS_CORETYPE", None)
        if core != "default":
            env["OPENBLAS_CORETYPE"] = core
        t = time.perf_counter()
        proc = subprocess.run([sys.executable, os.path.abspath(__file__), "--child"], env=env,
                              capture_output=True, text=True)
        if proc.returncode != 0:
            print(f"{core}: the designs failed:\n{proc.stderr}", file=sys.stderr)
            return 1
        results[core] = json.loads(proc.stdout)
        print(f"OPENBLAS_CORETYPE={core}: {len(results[core])} designs in {time.perf_counter() - t:.1f} s",
              flush=True)
    same = True
    ref = results[cores[0]]
    for name in ref:
        print(f"\n{name}")
        print(f"  {'core type':<12} {'S, S_1 .. S_p (the FMU levels)':<48} certified  search s")
        for core in cores:
            r = results[core][name]
            levels = ", ".join(f"{v:.10g}" for v in r["levels"])
            print(f"  {core:<12} {levels:<48} {str(all(r['check_passed'])):<10} {r['seconds']:6.2f}")
        P = ref[name]["P"]
        print("  K   (default):", ", ".join(repr(v) for v in ref[name]["K"]))
        print("  P b (default):", ", ".join(repr(v) for v in ref[name]["Pb"]))
        print("  P   (default):", json.dumps(P))
        print("  c1..c4 (default):", ", ".join(repr(v) for v in ref[name]["c"]))
        for key in ("levels", "K", "Pb", "c", "max_found"):
            vals = {core: bits(results[core][name][key]) for core in cores}
            differ = [core for core in cores if vals[core] != vals[cores[0]]]
            if differ:
                same = False
                print(f"  DIFFERENT {key} under {', '.join(differ)}:")
                for core in cores:
                    print(f"    {core:<12} {results[core][name][key]}")
        Ps = {core: [bits(row) for row in results[core][name]["P"]] for core in cores}
        if any(Ps[core] != Ps[cores[0]] for core in cores):
            same = False
            print("  DIFFERENT P")
    print()
    if same:
        print(f"IDENTICAL: levels, K, P, c1..c4 and the maxima found are bit for bit the same under "
              f"{', '.join(cores)} for all {len(ref)} designs")
        return 0
    print("NOT IDENTICAL: see DIFFERENT above")
    return 1


if __name__ == "__main__":
    sys.exit(main())
