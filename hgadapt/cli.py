"""The ``hgadapt`` console script.

    hgadapt design EXAMPLE|FILE [--out PATH] [--epsilon EPS] [--compute-levels]
    hgadapt reproduce [--out DIR]
    hgadapt build [TARGET ...] [--out DIR] [--kind KIND ...] [--epsilon EPS]
    hgadapt cosim TARGET|CONFIG.toml [--epsilon] [--T] [--stop] [--method] [--delay] [--noise] [--out DIR]
    hgadapt sweep [TARGET] [--epsilon AXIS] [--T AXIS | --alpha AXIS] [--method LIST] [--noise LIST] ...
    hgadapt limits [TARGET] [--T AXIS] [--noise AXIS|auto] [--method LIST] [--ratio R] [--out DIR]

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

__all__ = ["main", "load_example", "is_design_file"]


def is_design_file(spec):
    """True when ``spec`` names a user's design file rather than a catalogue example."""
    return str(spec).endswith(".py") or os.path.sep in str(spec)


def load_example(spec):
    """A catalogue example by name, or the ``make()`` of a user's Python file."""
    from .examples import EXAMPLES, get_example
    if is_design_file(spec):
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


COSIM_KEYS = ("target", "fmu_dir", "epsilon", "T", "stop", "method", "delay", "noise", "seed", "y0", "mode",
              "record", "observer_start", "controller", "plant", "reference", "plant_fmu")


def load_config(path):
    """A co-simulation CONFIG (TOML; read as data, never executed) as LoopSpec keywords."""
    import tomllib
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except OSError as exc:
        raise HgadaptError(f"cannot read config {path}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise HgadaptError(f"config {path} is not valid TOML: {exc}") from None
    unknown = sorted(set(data) - set(COSIM_KEYS))
    if unknown:
        raise HgadaptError(f"config {path}: unknown keys {', '.join(unknown)}; known: {', '.join(COSIM_KEYS)}")
    pf = data.get("plant_fmu")
    if pf is not None:
        missing = [k for k in ("path", "y", "u") if k not in pf]
        if missing:
            raise HgadaptError(f"config {path}: [plant_fmu] needs {', '.join(missing)} "
                               "(the FMU file and its names for y and u)")
        base = os.path.dirname(os.path.abspath(path))
        pf["path"] = os.path.join(base, pf["path"]) if not os.path.isabs(pf["path"]) else pf["path"]
    return data


def cmd_cosim(args):
    import time

    from .cosim.closed_loop import LoopSpec, run_loop, spec_metrics
    kw = load_config(args.target) if args.target.endswith(".toml") else {"target": args.target}
    for key in ("epsilon", "T", "stop", "method", "delay", "noise", "seed", "y0", "mode", "observer_start"):
        value = getattr(args, key)
        if value is not None:
            kw[key] = value
    if args.fmus:
        kw["fmu_dir"] = args.fmus
    spec = LoopSpec(**kw)
    out = args.out or f"cosim_{os.path.splitext(os.path.basename(spec.target))[0]}"
    os.makedirs(out, exist_ok=True)
    t0 = time.perf_counter()
    run, info = run_loop(spec)
    wall = time.perf_counter() - t0
    res = run.result
    res.to_csv(os.path.join(out, "cosim.csv"))
    metrics = spec_metrics(spec, res, info, min(5.0, info["stop"] / 3))
    summary = {"spec": spec.to_dict(), "T": info["T"], "stop": info["stop"], "wall_s": wall,
               "us_per_step": wall / max(run.report["steps"], 1) * 1e6, "metrics": metrics,
               "report": run.report, "fmus": info["paths"]}
    with open(os.path.join(out, "summary.json"), "w") as fh:
        json.dump(summary, fh, indent=2, default=str)
    try:
        _cosim_plots(res, info, out)
    except ImportError:
        print("matplotlib is not installed: no PNGs (pip install 'hgadapt[plots]')", file=sys.stderr)
    status = run.report["status"]
    print(f"co-simulation of {spec.target}: {status}, {run.report['steps']} steps of T = {info['T']:g} s "
          f"in {wall:.2f} s; rms e after the transient {metrics['rms_e']:.4g}, peak |u| {metrics['peak_u']:.4g}")
    if run.failed:
        f = run.report["failure"]
        print(f"FAILED: {f['fmu']} at t = {f['time']:.6g} ({f['status']}): {f['message']}", file=sys.stderr)
        for line in f["log"]:
            print(f"  {f['fmu']} said: {line}", file=sys.stderr)
    print(f"wrote cosim.csv, summary.json and PNGs to {os.path.abspath(out)}")
    return 1 if run.failed else 0


def _cosim_plots(res, info, out):
    n, p = info["n"], info["p"]
    res.plot([("y", "yr")], path=os.path.join(out, "tracking.png"), title="y and y_r")
    res.plot(["u", "v"], path=os.path.join(out, "control.png"), title="control")
    res.plot([f"theta_hat_{i + 1}" for i in range(p)], path=os.path.join(out, "theta_hat.png"),
             title="parameter estimates")
    pairs = [tuple(x for x in (f"e_{i + 1}", f"e_hat_{i + 1}") if x in res.names) for i in range(n)]
    res.plot([pr for pr in pairs if pr], path=os.path.join(out, "estimates.png"),
             title="observer estimates against the true errors")


def cmd_sweep(args):
    from .cosim.sweep import SweepSpec, parse_axis, sweep
    if args.T is not None and args.alpha is not None:
        raise HgadaptError("give --T or --alpha, not both")
    params = {}
    for item in args.param or []:
        if "=" not in item:
            raise HgadaptError(f"--param {item!r}: write NAME=LIST, e.g. theta=0.8,1,1.2")
        name, values = item.split("=", 1)
        params[name] = parse_axis(values, name=f"param {name}")
    alpha = parse_axis(args.alpha, name="alpha") if args.alpha is not None else None
    T = None if alpha is not None else parse_axis(args.T or "2e-4:1e-2:5", name="T")
    spec = SweepSpec(args.target, epsilon=parse_axis(args.epsilon, name="epsilon"), T=T, alpha=alpha,
                     method=parse_axis(args.method, str, "method"), noise=parse_axis(args.noise, name="noise"),
                     delay=parse_axis(args.delay, int, "delay"), y0=parse_axis(args.y0, name="y0"),
                     params=params, stop=args.stop, transient=args.transient, metric=args.metric,
                     tolerance=args.tolerance, seed=args.seed, fmu_dir=args.fmus,
                     observer_start=args.observer_start)
    rows = sweep(spec, args.out, scheduler=args.scheduler, workers=args.workers, progress=not args.no_progress)
    with open(os.path.join(args.out, "summary.json")) as fh:
        summary = json.load(fh)
    failed = sum(1 for r in rows if r.get("status") != "ok")
    print(f"{len(rows)} runs ({failed} failed or diverged-and-stopped) in {os.path.abspath(args.out)}")
    print(f"criterion: not diverged and {summary['metric']} <= {summary['tolerance']:g}; "
          f"forward-Euler limit T/epsilon < {summary['forward_euler_alpha_star']:.4g}")
    for g in summary["groups"]:
        print("  " + ", ".join(f"{k}={v}" for k, v in g["group"].items()))
        for T, w in g["eps_window_by_T"].items():
            win = f"[{w['eps_min']:.4g}, {w['eps_max']:.4g}]" if w["eps_ok"] else "none"
            print(f"    T = {T:>10}: epsilon window {win} ({len(w['eps_ok'])} points)")
        for eps, T in g["largest_T_by_eps"].items():
            print(f"    epsilon = {eps:>10}: largest T {'none' if T is None else f'{T:.4g}'}")
    if len(summary["smallest_eps_by_noise"]) > 1:
        for nz, eps in summary["smallest_eps_by_noise"].items():
            print(f"  noise {nz}: smallest epsilon meeting the tolerance {eps}")
    return 0


def cmd_limits(args):
    from .cosim.limits import LimitsSpec, format_report, limits
    from .cosim.sweep import parse_axis
    noise = None if args.noise in (None, "auto") else parse_axis(args.noise, name="noise")
    spec = LimitsSpec(args.target, T=parse_axis(args.T, name="T"), methods=parse_axis(args.method, str, "method"),
                      noise=noise, ratio=args.ratio,
                      noise_eps=parse_axis(args.epsilon, name="epsilon") if args.epsilon else None,
                      workers=args.workers, fmu_dir=args.fmus, seed=args.seed)
    rep = limits(spec, out=args.out, echo=lambda text: print(text, flush=True))
    print(format_report(rep, predictions=False))
    print(f"wrote limits.json, limits.txt and limits.png to {os.path.abspath(args.out)}")
    return 0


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
    c = sub.add_parser("cosim", help="co-simulate controller, plant and reference FMUs (needs hgadapt[cosim])")
    c.add_argument("target", help="example1 | example2 | example3 | path/to/plant.py | CONFIG.toml")
    c.add_argument("--epsilon", type=float, help="observer epsilon (default the design's)")
    c.add_argument("--T", type=float, help="sampling period = communication step (default the FMU's)")
    c.add_argument("--stop", type=float, help="stop time (default the FMU's)")
    c.add_argument("--method", help="observer discretization (default forward_euler)")
    c.add_argument("--delay", type=int, help="computation delay in steps (default 0)")
    c.add_argument("--noise", type=float, help="measurement noise standard deviation (default 0)")
    c.add_argument("--seed", type=int, help="noise seed")
    c.add_argument("--y0", type=float, help="initial plant output")
    c.add_argument("--mode", choices=("output", "state"), help="output (observer) or state feedback")
    c.add_argument("--observer-start", dest="observer_start", choices=("zero", "consistent"),
                   help="observer start: e_hat(0) = 0 (default) or the true initial error (no peaking)")
    c.add_argument("--fmus", help="FMU folder (default build/; built there when missing)")
    c.add_argument("--out", help="output folder (default cosim_<target>/)")
    c.set_defaults(func=cmd_cosim)
    w = sub.add_parser("sweep", help="sweep the co-simulation over epsilon x T (needs hgadapt[cosim])")
    w.add_argument("target", nargs="?", default="example3", help="design (default example3)")
    w.add_argument("--epsilon", default="0.005:0.2:5", help="AXIS: a,b,c or START:STOP:N log-spaced")
    w.add_argument("--T", help="sampling periods, AXIS (default 2e-4:1e-2:5)")
    w.add_argument("--alpha", help="T / epsilon instead of T, AXIS (T = alpha epsilon)")
    w.add_argument("--method", default="forward_euler", help="observer discretizations, comma list")
    w.add_argument("--noise", default="0", help="measurement noise levels, AXIS")
    w.add_argument("--delay", default="0", help="computation delays in steps, comma list")
    w.add_argument("--y0", default="0", help="initial outputs, comma list")
    w.add_argument("--param", action="append", help="plant parameter axis NAME=AXIS (repeatable)")
    w.add_argument("--observer-start", dest="observer_start", choices=("zero", "consistent"), default="zero",
                   help="observer start: e_hat(0) = 0 (default) or the true initial error")
    w.add_argument("--stop", type=float, default=10.0, help="run length in s (default 10)")
    w.add_argument("--transient", type=float, default=4.0, help="tracking measured after this time (default 4 s)")
    w.add_argument("--metric", default="rms_e_excess",
                   help="metric the windows test (default rms_e_excess: rms_e less the state-feedback "
                        "benchmark's, so the adaptation floor cancels; rms_e, sf_distance_y, sf_rms_distance_y)")
    w.add_argument("--tolerance", type=float, default=0.005, help="tolerance on the metric (default 0.005)")
    w.add_argument("--seed", type=int, default=0, help="noise seed")
    w.add_argument("--workers", type=int, default=2, help="local processes (default 2)")
    w.add_argument("--scheduler", help="dask.distributed scheduler address, tcp://host:port")
    w.add_argument("--fmus", default="build", help="FMU folder (default build/)")
    w.add_argument("--out", default="sweep", help="output folder (default sweep/)")
    w.add_argument("--no-progress", action="store_true", help="no progress bar")
    w.set_defaults(func=cmd_sweep)
    lm = sub.add_parser("limits", help="a design's epsilon limits: predicted, then measured by a small sweep "
                        "(needs hgadapt[cosim])")
    lm.add_argument("target", nargs="?", default="example3", help="design (default example3)")
    lm.add_argument("--T", default="1e-3", help="sampling periods of the limit rows, AXIS (default 1e-3)")
    lm.add_argument("--noise", default="auto", help="noise levels, AXIS, or auto (default: placed from the "
                    "prediction so that eps* falls inside the epsilon grid)")
    lm.add_argument("--method", default="forward_euler,backward_euler,bilinear,zoh",
                    help="observer discretizations whose limit is measured (default all four)")
    lm.add_argument("--ratio", type=float, help="T / epsilon of the noise sweep (default r*/2)")
    lm.add_argument("--epsilon", help="epsilon grid of the noise sweep, AXIS (default 0.005:0.2:8)")
    lm.add_argument("--seed", type=int, default=0, help="noise seed")
    lm.add_argument("--workers", type=int, default=2, help="local processes (default 2)")
    lm.add_argument("--fmus", default="build", help="FMU folder (default build/)")
    lm.add_argument("--out", default="limits", help="output folder (default limits/)")
    lm.set_defaults(func=cmd_limits)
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
