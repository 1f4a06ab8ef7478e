"""The ``hgadapt`` console script.

    hgadapt design EXAMPLE|FILE [--out PATH] [--epsilon EPS] [--compute-levels]
    hgadapt reproduce [--out DIR]
    hgadapt build [TARGET ...] [--out DIR] [--kind KIND ...] [--epsilon EPS]

EXAMPLE is a catalogue name (example1, example2, example3).  FILE is a Python
file that defines ``make()`` returning a :class:`hgadapt.examples.Example`
(see ``examples/my_plant.py`` in the repository for a worked one).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys

from .errors import HgadaptError

__all__ = ["main", "load_example"]


def load_example(spec):
    """A catalogue example by name, or the ``make()`` of a user's Python file."""
    from .examples import EXAMPLES, get_example
    if spec.endswith(".py") or os.path.sep in spec:
        if not os.path.isfile(spec):
            raise HgadaptError(f"design file {spec!r} does not exist")
        name = "hgadapt_user_" + os.path.splitext(os.path.basename(spec))[0]
        mod_spec = importlib.util.spec_from_file_location(name, spec)
        module = importlib.util.module_from_spec(mod_spec)
        mod_spec.loader.exec_module(module)
        if not hasattr(module, "make"):
            raise HgadaptError(f"{spec} must define make() returning a hgadapt.examples.Example")
        return module.make()
    if spec not in EXAMPLES and not spec.lower().startswith("ex"):
        raise HgadaptError(f"unknown example {spec!r}: choose one of {', '.join(EXAMPLES)} or give a .py file")
    return get_example(spec)


def _fmt_level(name, value, prov, search, idx):
    line = f"  {name:<6} = {value:12.6g}  ({prov})"
    if search:
        line += (f"   numerical max over the set {search['max_found'][idx]:.6g}, "
                 f"finer-cover check {'passed' if search['check_passed'][idx] else 'FAILED'}")
        if prov == "given" and value < search["max_found"][idx]:
            line += "\n         WARNING: the given level is below the maximum over the set; the saturation can act inside E1"
    return line


def cmd_design(args):
    ex = load_example(args.target)
    overrides = {}
    if args.epsilon is not None:
        overrides["epsilon"] = args.epsilon
    if args.compute_levels:
        overrides["S"] = None
        overrides["S_i"] = None
    d = ex.design(**overrides)
    rep = d.report()
    prov = rep["provenance"]
    print(f"Design for {ex.title}")
    print(f"  n = {d.n}, m = {d.m}, p = {d.p}; Omega: {rep['plant']['omega']}")
    print(f"  K      = {d.K}  ({prov['K']}); closed-loop poles {[complex(*z) for z in rep['closed_loop_poles']]}")
    print(f"  Q      = {rep['Q']}  ({prov['Q']})")
    print(f"  P      = {rep['P']}  (computed: P A_m + A_m^T P = -Q)")
    print(f"  Gamma  = {rep['Gamma']}  ({prov['Gamma']})")
    obs = rep["observer"]
    print(f"  observer alpha = {obs['alpha']} ({prov['alpha']}), epsilon = {obs['epsilon']}; "
          f"forward-Euler limit T/epsilon < {obs['forward_euler_max_T_over_epsilon']:.6g}")
    for k in ("c1", "c2", "c3", "c4"):
        print(f"  {k:<6} = {rep[k]:12.6g}  ({prov[k]})")
    s = rep["saturation_search"]
    print(_fmt_level("S", d.S, prov["S"], s, 0))
    for i, v in enumerate(d.S_i):
        print(_fmt_level(f"S_{i + 1}", v, prov["S_i"], s, i + 1))
    if s:
        print(f"  computed levels (margin {s['margin']:.0%}): S = {s['levels'][0]:.6g}, "
              f"S_i = {[round(v, 6) for v in s['levels'][1:]]}")
    if rep["comparison"]:
        print(f"  literature: {rep['comparison']}")
    out = args.out or f"design_{ex.name}.json"
    d.to_json(out)
    print(f"wrote {out}")
    return 0


def cmd_reproduce(args):
    from .reproduce import reproduce
    metrics, _ = reproduce(args.out)
    print(json.dumps({k: v for k, v in metrics.items() if k != "levels"}, indent=2))
    print(f"wrote figures, CSVs, designs and metrics.json to {os.path.abspath(args.out)}")
    return 0


def cmd_build(args):
    from .fmu.build import build
    targets = args.targets or ["example1", "example2", "example3"]
    overrides = {"epsilon": args.epsilon} if args.epsilon is not None else None
    results = build(targets, args.out, kinds=args.kind or ("controller", "plant", "reference"),
                    design_overrides=overrides)
    bad = 0
    for r in results:
        probs = r["problems"]
        if probs is None:
            status = "not validated (install fmpy to validate)"
        elif probs:
            bad += 1
            status = f"{len(probs)} problems: " + "; ".join(probs)
        else:
            status = "fmpy validate: 0 problems"
        print(f"{r['path']}  ({r['kind']}, model identifier {r['model_identifier']}): {status}")
    return 1 if bad else 0


def build_parser():
    p = argparse.ArgumentParser(prog="hgadapt", description="Khalil's adaptive output-feedback controller with a high-gain observer")
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("design", help="print and write (JSON) a design report")
    d.add_argument("target", help="example1 | example2 | example3 | path/to/plant.py")
    d.add_argument("--out", help="JSON file to write (default design_<name>.json)")
    d.add_argument("--epsilon", type=float, help="observer epsilon")
    d.add_argument("--compute-levels", action="store_true",
                   help="use the numerically computed saturation levels instead of given ones")
    d.set_defaults(func=cmd_design)
    r = sub.add_parser("reproduce", help="rerun the paper's Figs. 1-8 and Example 1")
    r.add_argument("--out", default="results", help="output folder (default results/)")
    r.set_defaults(func=cmd_reproduce)
    b = sub.add_parser("build", help="build controller, plant and reference FMUs (needs hgadapt[fmu])")
    b.add_argument("targets", nargs="*", help="example1 | example2 | example3 | path/to/plant.py "
                   "(default: the three examples)")
    b.add_argument("--out", default="build", help="output folder (default build/)")
    b.add_argument("--kind", action="append", choices=("controller", "plant", "reference"),
                   help="build only this kind (repeatable; default all three)")
    b.add_argument("--epsilon", type=float, help="observer epsilon of the design (default the example's)")
    b.set_defaults(func=cmd_build)
    return p


def main(argv=None):
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (HgadaptError, ValueError) as exc:
        print(f"hgadapt: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
