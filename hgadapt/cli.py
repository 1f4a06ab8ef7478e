"""The ``hgadapt`` console script.

    hgadapt design EXAMPLE|FILE [--out PATH] [--epsilon EPS] [--compute-levels]
    hgadapt reproduce [--out DIR]
    hgadapt build [TARGET ...] [--out DIR] [--kind KIND ...] [--epsilon EPS] [--runtime python|native]
                  [--platforms linux64,win64,darwin64] [--fmi-version 2|3|2,3] [--real-flags] [--ssp]
    hgadapt cosim TARGET|CONFIG.toml|LOOP.ssp [--epsilon] [--T] [--stop] [--method] [--delay] [--noise] [--ordering]
                  [--out DIR] [--ssp-out LOOP.ssp]
    hgadapt sweep [TARGET] [--epsilon AXIS] [--T AXIS | --alpha AXIS] [--method LIST] [--noise LIST] ...
    hgadapt limits [TARGET] [--T AXIS] [--noise AXIS|auto] [--method LIST] [--ratio R] [--scan AXIS] [--out DIR]
    hgadapt check [CHECKS.toml] [--fmu X.fmu ...] [--junit FILE] [--out DIR]
    hgadapt --version;  --debug (anywhere) shows the traceback of an error

Exit status: 0 the work succeeded; 1 a run failed (its partial results are
written); 2 bad input (one line names the option, key or file and the rule);
130 interrupted (SIGINT or SIGTERM; a sweep prints the command that resumes).

EXAMPLE is a catalogue name (example1, example2, example3).  FILE is a Python
file that defines ``make()`` returning a :class:`hgadapt.examples.Example`
(see ``examples/my_plant.py`` in the repository for a worked one).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import sys

from ._files import atomic_path, out_dir, out_file, write_json
from ._moved import moved
from .cosim.config import SWEEP_SCHEMA, load_config
from .errors import HgadaptError
from .targets import is_design_file, load_example

__all__ = ["main", "load_example", "is_design_file"]

# The configuration's schemas moved to hgadapt.cosim.config: served with a DeprecationWarning (hgadapt._moved).
_MOVED = {"COSIM_SCHEMA": "hgadapt.cosim.config", "PLANT_FMU_SCHEMA": "hgadapt.cosim.config",
          "REFERENCE_FMU_SCHEMA": "hgadapt.cosim.config", "COSIM_KEYS": "hgadapt.cosim.config"}
__getattr__ = moved(__name__, _MOVED)


def _fmt_level(name, value, prov, search, idx):
    line = f"  {name:<6} = {value:12.6g}  ({prov})"
    if search:
        line += (f"   numerical max over the set {search['max_found'][idx]:.6g}, "
                 f"finer-cover check {'passed' if search['check_passed'][idx] else 'FAILED'}")
        if prov == "given" and value < search["max_found"][idx]:
            line += "\n         WARNING: the given level is below the maximum over the set; the saturation can act inside E1"
    return line


def cmd_design(args):
    if args.out:
        out_file(args.out)
    if args.epsilon is not None:
        _positive(args.epsilon, "--epsilon")
    ex = load_example(args.target)
    from .reference import require_reference_set
    require_reference_set(ex)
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
    out_dir(args.out)
    from .reproduce import reproduce
    metrics, _ = reproduce(args.out)
    print(json.dumps({k: v for k, v in metrics.items() if k != "levels"}, indent=2))
    print(f"wrote figures, CSVs, designs and metrics.json to {os.path.abspath(args.out)}")
    return 0


def cmd_build(args):
    from .build import build
    out_dir(args.out)
    if args.epsilon is not None:
        _positive(args.epsilon, "--epsilon")
    targets = args.targets or ["example1", "example2", "example3"]
    overrides = {"epsilon": args.epsilon} if args.epsilon is not None else None
    platforms = tuple(p.strip() for p in args.platforms.split(",") if p.strip()) if args.platforms else ("linux64",)
    versions = _fmi_versions(args.fmi_version)
    needs = {"--fmi-version 3": "the FMI 3.0 FMUs are"} if 3 in versions else {}
    if args.real_flags:
        needs["--real-flags"] = "the Real-flag controller is"
    runtime = _native_only(args.runtime, needs)
    results = []
    for version in versions:
        results += build(targets, args.out, kinds=args.kind or ("controller", "plant", "reference"),
                         design_overrides=overrides, runtime=runtime, platforms=platforms, fmi_version=version,
                         real_flags=args.real_flags)
    ssps = []
    if args.ssp:
        if args.kind or args.real_flags:
            raise HgadaptError("--ssp writes the loop of all three FMUs: leave out --kind and --real-flags")
        if overrides:
            raise HgadaptError("--ssp writes the loop of the FMUs in --out, which carry the design's own epsilon: "
                               "leave out --epsilon (the loop's parameter set states epsilon; hgadapt cosim --epsilon "
                               "--ssp-out writes a loop with another)")
        from .cosim.closed_loop import run_loop
        from .cosim.loop_spec import LoopSpec
        from .cosim.ssp import ssp_from_run
        for target in targets:
            for version in versions:
                # One step of the loop: the wiring and parameters as the master makes them.
                spec = LoopSpec(target=target, fmu_dir=args.out, runtime=runtime, fmi_version=version, stop=None)
                probe = LoopSpec(**dict(spec.to_dict(), stop=_default_step(spec)))
                run, info = run_loop(probe)
                name = _ssp_name(target)
                path = os.path.join(args.out, name + ("_fmi3" if version == 3 else "") + ".ssp")
                ssps.append(ssp_from_run(path, info, name, stop=_default_stop(spec), target=target))
    bad = 0
    for note in dict.fromkeys(r["note"] for r in results if r.get("note")):     # each once, in order
        print(f"hgadapt: note: {note}", file=sys.stderr)
    for r in results:
        probs = r["problems"]
        if probs is None:
            status = "not validated (install fmpy to validate)"
        elif probs:
            bad += 1
            status = f"{len(probs)} problems: " + "; ".join(probs)
        else:
            status = "fmpy validate: 0 problems"
        where = f", {r['runtime']}" + (f" {'/'.join(r['platforms'])}" if r.get("platforms") else "")
        where += f", FMI {r.get('fmi_version', 2)}.0"
        print(f"{r['path']}  ({r['kind']}{where}, model identifier {r['model_identifier']}): {status}")
        if r.get("reference_files"):
            print("  with its reference results: " + ", ".join(os.path.basename(f) for f in r["reference_files"]))
    for path in ssps:
        from .cosim.ssp import validate_ssp
        probs = validate_ssp(path)
        bad += bool(probs)
        print(f"{path}  (SSP 1.0): " + ("; ".join(probs) if probs else "validates against fmpy's SSP schemas"))
    return 1 if bad else 0


def _default_step(spec):
    from .cosim.provision import ensure_fmus
    from fmpy import read_model_description
    path = ensure_fmus(spec.target, spec.fmu_dir, spec.runtime, spec.fmi_version)["controller"]
    return float(read_model_description(path).defaultExperiment.stepSize)


def _default_stop(spec):
    from .cosim.provision import ensure_fmus
    from fmpy import read_model_description
    path = ensure_fmus(spec.target, spec.fmu_dir, spec.runtime, spec.fmi_version)["controller"]
    return float(read_model_description(path).defaultExperiment.stopTime)


def _fmi_versions(text):
    """``--fmi-version``: 2, 3 or a comma list of them (default 2); exit 2 naming the allowed values."""
    from .native.build import FMI_VERSIONS, check_fmi_version
    if text is None:
        return [2]
    items = [t.strip() for t in str(text).split(",") if t.strip()]
    if not items:
        raise HgadaptError(f"--fmi-version {text!r}: choose from {', '.join(map(str, FMI_VERSIONS))} (or a comma list)")
    try:
        return list(dict.fromkeys(check_fmi_version(t) for t in items))
    except HgadaptError as exc:
        raise HgadaptError(f"--fmi-version: {exc}") from None


def _positive(value, name):
    """A number that must be finite and > 0 (refused naming the option or key)."""
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise HgadaptError(f"{name} {value!r}: must be a finite number > 0")
    return value


def _finite(value, name, minimum=None):
    if not (isinstance(value, (int, float)) and math.isfinite(value)) or (minimum is not None and value < minimum):
        rule = "a finite number" + ("" if minimum is None else f" >= {minimum:g}")
        raise HgadaptError(f"{name} {value!r}: must be {rule}")
    return value


def _epsilon_rule(target, values, name):
    """Refuse, before anything runs, an epsilon the target's observer cannot compute with (the one epsilon
    rule: :func:`hgadapt.observer.epsilon_problem`); ``name`` is how the user gave it (--epsilon, a key)."""
    from .observer import epsilon_problem
    from .targets import example_of
    values = [v for v in values if isinstance(v, (int, float)) and not isinstance(v, bool)]
    if not values:
        return
    n = example_of(target).plant.n
    for v in values:
        problem = epsilon_problem(v, n)
        if problem:
            raise HgadaptError(f"{name} {v!r}: {problem}")


def _delay_steps(text):
    """A computation delay: a whole number of steps >= 0 (argparse type of cosim --delay)."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0 and value.is_integer()):
        raise argparse.ArgumentTypeError(f"{text!r}: a delay is a whole number of steps (0, 1, 2, ...) of the "
                                         "sampling period")
    return int(value)


def _delay_axis(text):
    """The delays of a sweep (--delay a,b,c): each a whole number of steps >= 0."""
    values = []
    for item in str(text).split(","):
        if item.strip() == "":
            continue
        try:
            values.append(_delay_steps(item.strip()))
        except argparse.ArgumentTypeError as exc:
            raise HgadaptError(f"--delay {text!r}: {exc}; give a comma list such as 0,1,2") from None
    if not values:
        raise HgadaptError(f"--delay {text!r}: give a comma list of whole numbers of steps, such as 0,1,2")
    return values


def _check_cosim(kw, origin):
    """Refuse bad values before anything runs; ``origin[key]`` is how the user named it (--T or T in FILE)."""
    from .cosim.loop_spec import check_times
    from .observer import METHODS
    name = lambda key: origin.get(key, key)  # noqa: E731
    if kw.get("fmu_dir"):
        out_dir(kw["fmu_dir"], name("fmu_dir"))
    if kw.get("epsilon") is not None:
        _positive(kw["epsilon"], name("epsilon"))
    if kw.get("T") is not None:
        if not (math.isfinite(kw["T"]) and kw["T"] > 0):
            raise HgadaptError(f"{name('T')} {kw['T']!r}: the sampling period must be finite and > 0 (seconds)")
    if kw.get("stop") is not None:
        if not (math.isfinite(kw["stop"]) and kw["stop"] > 0):
            raise HgadaptError(f"{name('stop')} {kw['stop']!r}: the stop time must be finite and > 0 (seconds)")
    if kw.get("T") is not None and kw.get("stop") is not None:
        check_times(kw["T"], kw["stop"])
    for key in ("noise", "delay"):
        if kw.get(key) is not None:
            _finite(kw[key], name(key), 0)
    if kw.get("y0") is not None:
        _finite(kw["y0"], name("y0"))
    for key, allowed in (("method", METHODS), ("mode", ("output", "state")),
                         ("observer_start", ("zero", "consistent")), ("record", ("full", "minimal"))):
        if kw.get(key) is not None and kw[key] not in allowed:
            raise HgadaptError(f"{name(key)} {kw[key]!r}: choose one of {', '.join(allowed)}")
    if kw.get("epsilon") is not None:
        _epsilon_rule(kw["target"], [kw["epsilon"]], name("epsilon"))
    ctrl_eps = (kw.get("controller") or {}).get("epsilon")
    if ctrl_eps is not None:
        _epsilon_rule(kw["target"], [ctrl_eps], origin.get("controller.epsilon", "[controller] epsilon ="))


PROGRESS_AFTER = 1.0
"""Seconds a co-simulation runs before its progress bar shows (on a terminal only)."""


class _Progress:
    """A tqdm bar on standard error that appears once a run has lasted PROGRESS_AFTER seconds."""

    def __init__(self):
        import time
        self.clock = time.monotonic
        self.start = self.clock()
        self.bar = None

    def __call__(self, k, steps):
        if self.bar is None:
            if self.clock() - self.start < PROGRESS_AFTER:
                return
            from tqdm import tqdm
            self.bar = tqdm(total=steps, unit="step", desc="cosim", file=sys.stderr, unit_scale=True)
        self.bar.update(k - self.bar.n)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def cmd_cosim(args):
    import time

    from .cosim.closed_loop import run_loop
    from .cosim.loop_spec import LoopSpec
    from .cosim.metrics import initial_error_check, spec_metrics
    origin = {}
    if args.target.endswith(".toml"):
        kw = load_config(args.target)
        origin = {k: f"config {args.target}: {k} =" for k in kw}
        origin["controller.epsilon"] = f"config {args.target}: [controller] epsilon ="
    elif args.target.endswith(".ssp"):
        from .cosim.ssp import read_loop_ssp, sweep_points
        kw = dict(read_loop_ssp(args.target))
        origin = {k: f"{args.target}: {k} =" for k in kw}
        points = sweep_points(args.target)
        if points:
            print(f"note: {args.target} holds {len(points)} parameter sets of a sweep's points in resources/points/; "
                  "cosim runs the loop with the system's own parameter set (the sweep's first point) and the "
                  "options given", file=sys.stderr)
    else:
        kw = {"target": args.target}
    for key in ("epsilon", "T", "stop", "method", "delay", "noise", "seed", "y0", "mode", "observer_start",
                "ordering", "fmi_version"):
        value = getattr(args, key)
        if value is not None:
            kw[key] = value
            origin[key] = "--" + key.replace("_", "-")
    if args.fmus:
        kw["fmu_dir"] = args.fmus
        origin["fmu_dir"] = "--fmus"
    needs = {f"{origin.get('fmi_version', 'fmi_version')} 3": "the FMI 3.0 FMUs are"} \
        if kw.get("fmi_version") == 3 else {}
    kw["runtime"] = _native_only(args.runtime if args.runtime else kw.get("runtime"), needs)
    _check_cosim(kw, origin)
    spec = LoopSpec(**kw)
    out = args.out or f"cosim_{os.path.splitext(os.path.basename(spec.target))[0]}"
    out_dir(out)
    bar = None
    if sys.stderr.isatty() and not args.no_progress:
        try:
            import tqdm  # noqa: F401
            bar = _Progress()
        except ImportError:
            pass

    def progress(k, steps):
        _stop_if_signalled()           # an interrupt an FMU's callback swallowed ends the run all the same
        if bar is not None:
            bar(k, steps)

    t0 = time.perf_counter()
    try:
        run, info = run_loop(spec, progress=progress)
    except KeyboardInterrupt as exc:
        if not hasattr(exc, "partial"):
            raise
        run, info = exc.partial              # Ctrl-C (or SIGTERM) in the steps: the rows so far are kept
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - t0
    if _SIGNALLED and run.report["status"] == "failed":
        # the interrupt reached a Python FMU's code, which pythonfmu turned into a refused step: the run
        # was interrupted, not failed
        run.report["status"] = "interrupted"
    if info["note"]:
        print(f"note: {info['note']}", file=sys.stderr)
    res = run.result
    start = initial_error_check(spec)
    if start is not None and not start["inside"]:
        e0 = ", ".join(f"{v:.4g}" for v in start["e0"])
        print(f"note: the loop starts outside the design's E0: e(0) = [{e0}] has e'Pe = {start['V0']:.4g} > "
              f"c1 = {start['c1']:.4g}; the saturation levels and the paper's guarantees are made for a start in E0 "
              "(a y0 nearer the reference, or a design with a larger E0)", file=sys.stderr)
    status = run.report["status"]
    interrupted = status == "interrupted"
    # A failed or interrupted run never replaces a good one: its files carry the suffix _failed / _interrupted.
    tag = "_interrupted" if interrupted else "_failed" if run.failed else ""
    csv_name, summary_name = f"cosim{tag}.csv", f"summary{tag}.json"
    # What was computed is written whole: an interrupt now lets the CSV and the summary be finished (a
    # second one stops at once, and leaves them out), and the PNGs are then left out.
    with _Finishing(f"{csv_name} and {summary_name}") as late:
        res.to_csv(os.path.join(out, csv_name))
        metrics = spec_metrics(spec, res, info, min(5.0, info["stop"] / 3))
        summary = {"status": status, "spec": spec.to_dict(), "T": info["T"], "stop": info["stop"],
                   "note": info["note"], "wall_s": wall, "us_per_step": wall / max(run.report["steps"], 1) * 1e6,
                   "metrics": metrics, "initial_error": start, "report": run.report, "fmus": info["paths"]}
        write_json(os.path.join(out, summary_name), summary)
    pngs = "PNGs"
    stopped = bool(late.signalled)          # an interrupt once the run had finished
    try:
        if interrupted or stopped:
            pngs = "no PNGs (interrupted)"
        elif len(res):
            try:
                _cosim_plots(res, info, out, tag)
            except KeyboardInterrupt:
                stopped = True
                pngs = "no PNGs (interrupted)"
        else:
            pngs = "no PNGs (no rows)"
    except ImportError:
        pngs = "no PNGs"
        print("matplotlib is not installed: no PNGs (pip install 'hgadapt[plots]')", file=sys.stderr)
    saturated = (f", v saturated for {metrics['saturated_time']:.4g} s" if metrics.get("saturated_time") else "")
    print(f"co-simulation of {spec.target}: {status}, {run.report['steps']} steps of T = {info['T']:g} s "
          f"in {wall:.2f} s; rms e after the transient {metrics['rms_e']:.4g}, peak |u| {metrics['peak_u']:.4g}"
          f"{saturated}")
    if interrupted:
        print(f"interrupted: {run.report['steps']} steps recorded, up to t = {res.data['time'][-1]:.6g}"
              if len(res) else "interrupted before the first step", file=sys.stderr)
    elif run.failed:
        f = run.report["failure"]
        print(f"FAILED: {f['fmu']} at t = {f['time']:.6g} ({f['status']}): {f['message']}", file=sys.stderr)
        for line in f["log"]:
            print(f"  {f['fmu']} said: {line}", file=sys.stderr)
    print(f"wrote {csv_name}, {summary_name} and {pngs} to {os.path.abspath(out)}")
    if stopped and not interrupted:
        print(f"interrupted after the run had finished: its {csv_name} and {summary_name} are written, "
              "no PNGs", file=sys.stderr)
    if interrupted or stopped:
        return 130
    if args.ssp_out:
        from .cosim.ssp import ssp_from_run
        print(f"wrote {ssp_from_run(args.ssp_out, info, _ssp_name(spec.target), stop=info['stop'], target=spec.target)}")
    return 1 if run.failed else 0


def _sweep_ssp(path):
    """``hgadapt sweep LOOP.ssp``: the SSP's loop (FMUs, wiring, the plant's and reference's parameters); the
    sweep's axes (--epsilon, --T, --method, ...) replace its epsilon, T and method."""
    from .cosim.ssp import read_loop_ssp
    kw = read_loop_ssp(path)
    if kw.get("controller"):
        raise HgadaptError(f"{path}: sets controller parameters {', '.join(sorted(kw['controller']))}, which a "
                           "sweep does not carry (it sweeps epsilon, T and the method only); run it with hgadapt "
                           "cosim, or leave them out of the SSP's parameter set")
    if kw.get("mode") == "state":
        raise HgadaptError(f"{path}: a state-feedback loop; hgadapt sweep runs output feedback")
    return {k: kw[k] for k in ("target", "controller_fmu", "plant_fmu", "reference_fmu") if k in kw}


def _ssp_name(target):
    """``loop_<name>``: the system name of a target's SSP file."""
    from .targets import example_of, resolve
    return "loop_" + resolve(target, load=example_of)[1]


def _runtime(choice):
    """The runtime of build, cosim and sweep: native when a C compiler is available, unless told."""
    from .build import resolve_runtime
    runtime, note = resolve_runtime(choice)
    if note:
        print(f"hgadapt: note: {note}", file=sys.stderr)
    return runtime


def _native_only(choice, needs):
    """:func:`_runtime`, where ``needs`` (what asked -> what is native only, e.g. {"--real-flags": "the
    Real-flag controller is"}) may ask for native FMUs: native unless told, refused when told python."""
    if needs and choice is None:
        return "native"
    for said, what in needs.items():
        if choice != "native":
            raise HgadaptError(f"{said}: {what} native (C) only; use --runtime native")
    return _runtime(choice)


def _cosim_plots(res, info, out, tag=""):
    n, p = info["n"], info["p"]

    def plot(signals, name, title):
        with atomic_path(os.path.join(out, f"{name}{tag}.png")) as tmp:
            res.plot(signals, path=tmp, title=title)

    plot([("y", "yr")], "tracking", "y and y_r")
    plot(["u", "v"], "control", "control")
    plot([f"theta_hat_{i + 1}" for i in range(p)], "theta_hat", "parameter estimates")
    pairs = [tuple(x for x in (f"e_{i + 1}", f"e_hat_{i + 1}") if x in res.names) for i in range(n)]
    plot([pr for pr in pairs if pr], "estimates", "observer estimates against the true errors")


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
    if args.target.endswith(".ssp"):
        kw = _sweep_ssp(args.target)
    else:
        kw = load_config(args.target, SWEEP_SCHEMA) if args.target.endswith(".toml") else {"target": args.target}
    fmus_name = "--fmus" if args.fmus or "fmu_dir" not in kw else f"config {args.target}: fmu_dir ="
    args.fmus = args.fmus or kw.get("fmu_dir") or "build"
    spec = SweepSpec(kw["target"], epsilon=parse_axis(args.epsilon, name="epsilon"), T=T, alpha=alpha,
                     method=parse_axis(args.method, str, "method"), noise=parse_axis(args.noise, name="noise"),
                     delay=_delay_axis(args.delay), y0=parse_axis(args.y0, name="y0"),
                     params=params, stop=args.stop, transient=args.transient, metric=args.metric,
                     tolerance=args.tolerance, seed=args.seed, fmu_dir=args.fmus,
                     observer_start=args.observer_start, max_saturated=args.max_saturated,
                     runtime=_runtime(args.runtime or kw.get("runtime")), plant_fmu=kw.get("plant_fmu"),
                     reference_fmu=kw.get("reference_fmu"), ordering=args.ordering or kw.get("ordering", "gauss-seidel"),
                     controller_fmu=kw.get("controller_fmu"))
    if args.workers < 1:
        raise HgadaptError(f"--workers {args.workers}: must be >= 1")
    _epsilon_rule(spec.target, spec.epsilon, "--epsilon")
    out_dir(args.fmus, fmus_name)
    from .cosim.loop_spec import check_times
    from .cosim.sweep import plan_runs
    notes = []
    for T in sorted({r["T"] for r in plan_runs(spec)}):
        try:
            used, steps, note = check_times(T, spec.stop)
        except HgadaptError as exc:
            raise HgadaptError(f"--T/--alpha and --stop: {exc}") from None
        if note:
            notes.append((note, T, steps, used))
    if len(notes) == 1:
        print(f"note: {notes[0][0]}", file=sys.stderr)
    elif notes:
        _, T, steps, used = notes[0]
        print(f"note: stop = {spec.stop:g} is not a whole number of T for {len(notes)} sampling periods: each run "
              f"stops at the nearest whole step (T = {T:g}: {steps} steps, to t = {used:.9g})", file=sys.stderr)
    out_dir(args.out)

    def interrupted():
        from .cosim.sweep import done_count
        done, total = done_count(spec, args.out)
        print(f"interrupted: {done} of {total} runs are in {os.path.join(args.out, 'runs.csv')}; resume with: "
              f"hgadapt {shlex.join(args.argv)}", file=sys.stderr)
        return 130

    try:
        rows = sweep(spec, args.out, scheduler=args.scheduler, workers=args.workers,
                     progress=not args.no_progress, scheduler_timeout=args.scheduler_timeout)
    except KeyboardInterrupt:
        return interrupted()
    if _SIGNALLED:                      # an interrupt some library swallowed: still interrupted
        return interrupted()
    with open(os.path.join(args.out, "summary.json")) as fh:
        summary = json.load(fh)
    if args.ssp_out:
        from .cosim.ssp import sweep_ssp
        print(f"wrote {sweep_ssp(args.ssp_out, spec, _ssp_name(spec.target))}")
    c = summary["counts"]
    unmeasured = (f"; {c['not_measured']} before measuring anything, left out of the windows, limits and "
                  "figures") if c.get("not_measured") else ""
    print(f"{c['runs']} runs in {os.path.abspath(args.out)}: {c['failed']} failed (stopped early{unmeasured}), "
          f"{c['diverged']} diverged (ran to the end; |e| too large or v saturated more than half the time), "
          f"{c['missed']} missed the tolerance or the saturation bound, {c['passed']} met the criterion")
    print(f"criterion: not diverged, {summary['metric']} <= {summary['tolerance']:g} and saturated_fraction <= "
          f"{summary['max_saturated']:g}; forward-Euler limit T/epsilon < {summary['forward_euler_alpha_star']:.4g}")
    by_alpha = spec.alpha is not None
    for g in summary["groups"]:
        print("  " + ", ".join(f"{k}={v}" for k, v in g["group"].items()))
        windows = g["eps_window_by_alpha"] if by_alpha else g["eps_window_by_T"]
        for s, w in windows.items():
            win = f"[{w['eps_min']:.4g}, {w['eps_max']:.4g}]" if w["eps_ok"] else "none"
            print(f"    {'alpha' if by_alpha else 'T'} = {s:>10}: epsilon window {win} ({len(w['eps_ok'])} points)")
        for eps, T in g["largest_T_by_eps"].items():
            extra = ""
            if by_alpha and T is not None:
                extra = f" (alpha {g['largest_alpha_by_eps'][eps]:.4g})"
            print(f"    epsilon = {eps:>10}: largest T {'none' if T is None else f'{T:.4g}'}{extra}")
    if len(summary["smallest_eps_by_noise"]) > 1:
        for nz, eps in summary["smallest_eps_by_noise"].items():
            print(f"  noise {nz}: smallest epsilon that meets the criterion: {'none' if eps is None else eps}")
    _print_predictions(summary)
    _print_figures(summary.get("figures", []), args.out)
    if c["runs"] and c["failed"] == c["runs"]:
        first = next((r.get("error") for r in rows if r.get("error")), "")
        print(f"hgadapt: every run failed; the first said: {first}", file=sys.stderr)
        return 1
    return 0


def _print_figures(names, out):
    """The figures a sweep wrote (summary.json ``figures``): the pass/fail maps first, the metric maps, the rest."""
    if not names:
        print("no figures (no rows, or matplotlib is not installed: pip install 'hgadapt[plots]')")
        return
    order = sorted(names, key=lambda n: (not n.startswith("pass_fail_"), not n.startswith("heatmap_"), n))
    print(f"figures ({len(names)}) in {os.path.abspath(out)}:")
    for name in order:
        print(f"  {name}")


def _print_predictions(summary):
    """The sweep's predictions next to what it measured (summary.json: predicted, measured_limit)."""
    pred = summary.get("predicted") or {}
    if not pred:
        return
    r_star = pred.get("forward_euler_r_star")
    print(f"predicted: forward-Euler observer stable for T/epsilon < r* = {r_star:.4g} (backward Euler, bilinear, "
          f"zoh: no limit); e_hat_i peaks like epsilon^{pred.get('peaking_exponents')}; "
          f"noise-optimal epsilon ~ noise^{pred.get('eps_star_exponent', float('nan')):.3g}")
    for m in summary.get("measured_limit", []):
        if m["group"].get("method") != "forward_euler":
            continue
        lo, hi = m["largest_stable_ratio"], m["smallest_diverged_ratio"]
        verdict = {True: "brackets r*", False: "does not bracket r*", None: "cannot tell"}[m["limit_consistent"]]
        group = ", ".join(f"{k}={v}" for k, v in m["group"].items())
        k = m.get("not_measured") or 0
        left = f" ({k} failed run{'s' if k > 1 else ''} left out)" if k else ""
        print(f"measured ({group}): largest stable T/epsilon {'none' if lo is None else f'{lo:.4g}'}, smallest "
              f"diverged {'none' if hi is None else f'{hi:.4g}'}: {verdict}{left}")
    meas = {(str(m["group"]), str(m["sampling"])): m for m in summary.get("measured", [])}
    for e in pred.get("upper_edge") or []:
        m = meas.get((str(e["group"]), str(e["sampling"])), {})
        (col, s), = e["sampling"].items()
        group = ", ".join(f"{k}={v}" for k, v in e["group"].items())
        edge = "none" if e.get("edge") is None else f"{e['edge']:.3g}"
        best = m.get("largest_passing_eps")
        windows = ", ".join(f"{a:.2g}" if a == b else f"{a:.2g}..{b:.2g}" for a, b in e.get("windows") or [])
        aside = "" if e.get("edge") is not None else ": " + e.get("note", "")
        aside += f"; barely stable windows outside its band left out: {windows}" if windows else ""
        print(f"upper edge of epsilon ({group}, {col} = {s:g}): predicted {edge} (linearised loop, a necessary "
              f"bound{aside}); largest epsilon that meets "
              f"the criterion {'none' if best is None else f'{best:.3g}'}")


def _number(text):
    return float(text)


_number.__name__ = "number"


def _integer(text):
    return int(text)


_integer.__name__ = "integer"


def cmd_limits(args):
    from .cosim.limits import LimitsSpec, format_report, limits
    from .cosim.sweep import parse_axis
    noise = None if args.noise in (None, "auto") else parse_axis(args.noise, name="noise")
    spec = LimitsSpec(args.target, T=parse_axis(args.T, name="T") if args.T else None, methods=parse_axis(args.method, str, "method"),
                      noise=noise, ratio=args.ratio,
                      scan_eps=parse_axis(args.scan, name="scan") if args.scan else None,
                      noise_eps=parse_axis(args.epsilon, name="epsilon") if args.epsilon else None,
                      workers=args.workers, fmu_dir=args.fmus, seed=args.seed, runtime=_runtime(args.runtime))
    rep = limits(spec, out=args.out, echo=lambda text: print(text, flush=True))
    print(format_report(rep, predictions=False))
    print(f"wrote limits.json, limits.txt and limits.png to {os.path.abspath(args.out)}")
    return 0


def cmd_check(args):
    """Named checks with requirements (hgadapt.cosim.checks): exit 0 all hold, 1 one fails, 2 bad input."""
    from .cosim.check_report import write_reports
    from .cosim.checks import exit_status, preflight, regression_checks, run_checks
    from .cosim.config import load_checks
    if not args.checks and not args.fmu:
        raise HgadaptError("give a CHECKS.toml file, or --fmu X.fmu (repeatable) for the FMU's regression check")
    checks = load_checks(args.checks)[1] if args.checks else []
    checks += regression_checks(args.fmu or [])
    preflight(checks)
    out_dir(args.out)
    if args.junit:
        out_dir(os.path.dirname(os.path.abspath(args.junit)), "--junit")     # its folder made, as pytest does
        out_file(args.junit, "--junit")

    def echo(r):
        if r.passed:
            print(f"pass {r.name} ({r.kind}, {r.wall_s:.2f} s)", flush=True)
        for line in r.lines():
            print(line, flush=True)

    results = run_checks(checks, args.out, echo=echo)
    written = write_reports(results, args.out, junit=args.junit)
    counts = {s: sum(r.status == s for r in results) for s in ("passed", "failed", "error")}
    print(f"{len(results)} checks: {counts['passed']} passed, {counts['failed']} failed, {counts['error']} could "
          f"not run (bad input); wrote {', '.join(os.path.basename(p) for p in written)}; the checks' files are "
          f"in {os.path.abspath(args.out)}")
    return exit_status(results)


class _Parser(argparse.ArgumentParser):
    """argparse with a usage error on one line (the rule of every bad input), not the usage block."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")

    def parse_args(self, args=None, namespace=None):
        ns, extra = self.parse_known_args(args, namespace)
        if extra:                      # named by the command they were given to, whose help lists its options
            commands = getattr(self, "commands", None)
            where = commands.choices.get(getattr(ns, "command", None), self) if commands else self
            where.error(f"unrecognized arguments: {' '.join(extra)}")
        return ns


def build_parser():
    from .cosim.master import ORDERINGS
    from . import __version__
    p = _Parser(prog="hgadapt", description="Khalil's adaptive output-feedback controller with a high-gain observer",
                                epilog="Exit status: 0 success, 1 a run failed (partial results written), "
                                       "2 bad input, 130 interrupted.")
    p.add_argument("--version", action="version", version=f"hgadapt {__version__}")
    p.add_argument("--debug", action="store_true", help="show the traceback of an error (accepted anywhere)")
    sub = p.add_subparsers(dest="command", required=True)
    p.commands = sub
    d = sub.add_parser("design", help="print and write (JSON) a design report")
    d.add_argument("target", help="example1 | example2 | example3 | path/to/plant.py")
    d.add_argument("--out", help="JSON file to write (default design_<name>.json)")
    d.add_argument("--epsilon", type=_number, help="observer epsilon")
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
    b.add_argument("--epsilon", type=_number, help="observer epsilon of the design (default the example's)")
    b.add_argument("--runtime", choices=("native", "python"),
                   help="native: C FMUs, *_native.fmu, that need nothing installed in the host (built with the "
                        "machine's cc or pip install 'hgadapt[native]'); python: pythonfmu FMUs (the host needs "
                        "Python 3). Default native when a C compiler is available")
    b.add_argument("--platforms", help="native only: comma list of linux64, win64, darwin64 "
                   "(default linux64; win64 and darwin64 are cross-compiled with zig)")
    b.add_argument("--fmi-version", dest="fmi_version",
                   help="2 (default), 3 or 2,3: FMI 3.0 writes *_native_fmi3.fmu from the same C (native only)")
    b.add_argument("--ssp", action="store_true",
                   help="also write loop_<name>.ssp per target (and FMI version): the three FMUs connected as "
                        "hgadapt's master connects them, the design's parameter set, the default experiment")
    b.add_argument("--real-flags", dest="real_flags", action="store_true",
                   help="the controller's Boolean and Integer outputs as Real outputs (1.0/0.0), "
                        "controller_*_native_realflags.fmu, for masters that read every output as Real (native only)")
    b.set_defaults(func=cmd_build)
    c = sub.add_parser("cosim", help="co-simulate controller, plant and reference FMUs (needs hgadapt[cosim])")
    c.add_argument("target", help="example1 | example2 | example3 | path/to/plant.py | CONFIG.toml")
    c.add_argument("--epsilon", type=_number, help="observer epsilon (default the design's)")
    c.add_argument("--T", type=_number, help="sampling period = communication step (default the FMU's)")
    c.add_argument("--stop", type=_number, help="stop time (default the FMU's)")
    c.add_argument("--method", help="observer discretization (default forward_euler)")
    c.add_argument("--delay", type=_delay_steps, help="computation delay, a whole number of steps (default 0)")
    c.add_argument("--noise", type=_number, help="measurement noise standard deviation (default 0)")
    c.add_argument("--seed", type=_integer, help="noise seed")
    c.add_argument("--y0", type=_number, help="initial plant output")
    c.add_argument("--mode", choices=("output", "state"), help="output (observer) or state feedback")
    c.add_argument("--observer-start", dest="observer_start", choices=("zero", "consistent"),
                   help="observer start: e_hat(0) = 0 (default) or the true initial error (no peaking)")
    c.add_argument("--ordering", choices=ORDERINGS,
                   help="how a step exchanges values: gauss-seidel (default: the controller answers y(t_k) within "
                        "the step), jacobi (every output read before any input is set), jacobi-initial-exchange "
                        "(the first step as gauss-seidel, the rest as jacobi)")
    c.add_argument("--fmus", help="FMU folder (default build/; built there when missing)")
    c.add_argument("--runtime", choices=("native", "python"),
                   help="native (C) or python (pythonfmu) FMUs (default native when a C compiler is available)")
    c.add_argument("--fmi-version", dest="fmi_version", type=int, choices=(2, 3),
                   help="the FMUs' FMI version: 2 (default) or 3 (native FMUs: *_native_fmi3.fmu)")
    c.add_argument("--out", help="output folder (default cosim_<target>/)")
    c.add_argument("--ssp-out", dest="ssp_out", help="also write the loop as an SSP file (FMUs, connections, the "
                   "parameter set, the default experiment) to SSP_OUT (loop_<name>.ssp)")
    c.add_argument("--no-progress", action="store_true", help="no progress bar (shown on a terminal for long runs)")
    c.set_defaults(func=cmd_cosim)
    w = sub.add_parser("sweep", help="sweep the co-simulation over epsilon x T (needs hgadapt[cosim])")
    w.add_argument("target", nargs="?", default="example3",
                   help="example1 | example2 | example3 | path/to/plant.py | CONFIG.toml (which loop: target or "
                        "design_file, plant_fmu, reference_fmu, fmu_dir, runtime) (default example3)")
    w.add_argument("--epsilon", default="0.005:0.2:5", help="AXIS: a,b,c or START:STOP:N log-spaced")
    w.add_argument("--T", help="sampling periods, AXIS (default 2e-4:1e-2:5)")
    w.add_argument("--alpha", help="T / epsilon instead of T, AXIS (T = alpha epsilon)")
    w.add_argument("--method", default="forward_euler", help="observer discretizations, comma list")
    w.add_argument("--noise", default="0", help="measurement noise levels, AXIS")
    w.add_argument("--delay", default="0", help="computation delays, whole numbers of steps, comma list")
    w.add_argument("--y0", default="0", help="initial outputs, comma list")
    w.add_argument("--param", action="append", help="plant parameter axis NAME=AXIS (repeatable)")
    w.add_argument("--observer-start", dest="observer_start", choices=("zero", "consistent"), default="zero",
                   help="observer start: e_hat(0) = 0 (default) or the true initial error")
    w.add_argument("--stop", type=_number, default=10.0, help="run length in s (default 10)")
    w.add_argument("--transient", type=_number, default=4.0, help="tracking measured after this time (default 4 s)")
    w.add_argument("--metric",
                   help="metric the windows test (default rms_e_excess: rms_e less the state-feedback "
                        "benchmark's, so the adaptation floor cancels; rms_e, the default with a third-party "
                        "plant or reference; sf_distance_y, sf_rms_distance_y)")
    w.add_argument("--tolerance", type=_number, default=0.005, help="tolerance on the metric (default 0.005)")
    w.add_argument("--max-saturated", dest="max_saturated", type=_number, default=0.01,
                   help="a run meets the criterion only if v is saturated at most this fraction of the time "
                        "after the transient (default 0.01)")
    w.add_argument("--seed", type=_integer, default=0, help="noise seed")
    w.add_argument("--workers", type=_integer, default=2, help="local processes (default 2)")
    w.add_argument("--scheduler", help="dask.distributed scheduler address, tcp://host:port")
    w.add_argument("--scheduler-timeout", dest="scheduler_timeout", type=_number, default=10.0,
                   help="seconds to wait for the scheduler (default 10)")
    w.add_argument("--ssp-out", dest="ssp_out", help="also write the loop as an SSP file with one parameter set "
                   "(.ssv) per point, to SSP_OUT (loop_<name>.ssp)")
    w.add_argument("--ordering", choices=ORDERINGS,
                   help="the master's ordering of every run: gauss-seidel (default), jacobi, jacobi-initial-exchange")
    w.add_argument("--fmus", help="FMU folder (default the config's fmu_dir, else build/)")
    w.add_argument("--runtime", choices=("native", "python"),
                   help="native (C) or python (pythonfmu) FMUs (default native when a C compiler is available)")
    w.add_argument("--out", default="sweep", help="output folder (default sweep/)")
    w.add_argument("--no-progress", action="store_true", help="no progress bar")
    w.set_defaults(func=cmd_sweep)
    lm = sub.add_parser("limits", help="a design's epsilon limits: predicted, then measured by a small sweep "
                        "(needs hgadapt[cosim])")
    lm.add_argument("target", nargs="?", default="example3", help="design (default example3)")
    lm.add_argument("--T", help="sampling periods of the limit rows, AXIS (default 0.1 eps_d, eps_d the "
                    "design's epsilon: 1e-3 for Example 3)")
    lm.add_argument("--noise", default="auto", help="noise levels, AXIS, or auto (default: placed so that each "
                    "predicted eps* falls inside the asymptotic range the noise-free scan finds)")
    lm.add_argument("--method", default="forward_euler,backward_euler,bilinear,zoh",
                    help="observer discretizations whose limit is measured (default all four)")
    lm.add_argument("--ratio", type=float, help="T / epsilon of the scan and the noise runs (default r*/2)")
    lm.add_argument("--scan", help="epsilon grid of the noise-free scan that finds the asymptotic range, AXIS "
                    "(default 0.1 eps_d .. 50 eps_d in steps of about 1.5x, capped at 3x the predicted upper edge)")
    lm.add_argument("--epsilon", help="one epsilon grid for every noise level, AXIS (default: a local grid of 7 "
                    "around each level's predicted eps*, inside the range)")
    lm.add_argument("--seed", type=int, default=0, help="noise seed")
    lm.add_argument("--workers", type=int, default=2, help="local processes (default 2)")
    lm.add_argument("--fmus", default="build", help="FMU folder (default build/)")
    lm.add_argument("--out", default="limits", help="output folder (default limits/)")
    lm.add_argument("--runtime", choices=("native", "python"),
                    help="native (C) or python (pythonfmu) FMUs (default native when a C compiler is available)")
    lm.set_defaults(func=cmd_limits)
    ck = sub.add_parser("check", help="run named checks with requirements (co-simulations, sweeps, limits, an FMU "
                        "against its reference results); exit 1 when one fails (needs hgadapt[cosim])")
    ck.add_argument("checks", nargs="?", help="CHECKS.toml: the loop (target or design_file, fmu_dir, runtime, "
                    "[plant_fmu], [reference_fmu]), then [checks.NAME] tables with kind = cosim | sweep | limits | "
                    "regression and their requirements (docs/ci.md)")
    ck.add_argument("--fmu", action="append", help="an FMU's regression check against the reference results "
                    "hgadapt build wrote beside it (repeatable)")
    ck.add_argument("--junit", help="write a JUnit XML report (one testcase per check) to this file")
    ck.add_argument("--out", default="check", help="folder for each check's files, report.json and summary.md "
                    "(default check/)")
    ck.set_defaults(func=cmd_check)
    return p


def _join_negative_numbers(parser, argv):
    """``--T -1e-3`` as ``--T=-1e-3``: argparse takes a value that starts with '-' for an option."""
    flags = set()
    for action in _all_actions(parser):
        if action.nargs == 0:
            flags.update(action.option_strings)
    out = []
    i = 0
    while i < len(argv):
        tok = argv[i]
        nxt = argv[i + 1] if i + 1 < len(argv) else None
        if (tok.startswith("--") and "=" not in tok and tok not in flags and nxt is not None
                and nxt.startswith("-") and _is_number(nxt)):
            out.append(f"{tok}={nxt}")
            i += 2
            continue
        out.append(tok)
        i += 1
    return out


def _all_actions(parser):
    for action in parser._actions:
        yield action
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield from _all_actions(sub)


def _is_number(text):
    """A number, or a sweep axis of numbers (``-0.5,0.5``, ``-1:1:3``)."""
    try:
        for part in text.replace(":", ",").split(","):
            float(part)
        return True
    except ValueError:
        return False


_SIGNALLED = []
"""The SIGINT or SIGTERM received during the command :func:`main` runs (empty: none)."""


def _on_signal(signum, frame):
    _SIGNALLED.append(signum)
    raise KeyboardInterrupt


class _Interrupts:
    """SIGINT and SIGTERM raise KeyboardInterrupt in the main thread and are remembered, while a command runs.

    Remembered because a KeyboardInterrupt can be swallowed on its way up: raised inside a ctypes
    callback (fmpy's logger: printed and ignored), or inside a Python FMU's code, which pythonfmu's C
    side turns into a status.  :func:`main` then still exits 130, and a co-simulation's progress hook
    stops the run (:func:`_stop_if_signalled`).
    """

    def __enter__(self):
        import signal
        import threading
        del _SIGNALLED[:]
        self.old = None
        # The handler can run inside a finalizer or a weakref callback (matplotlib's transforms have them),
        # where Python prints the KeyboardInterrupt as "Exception ignored in ..." with a traceback and goes on.
        # It is remembered (the command ends with 130): nothing to print.
        self.unraisable = sys.unraisablehook

        def unraisable(info, default=self.unraisable):
            if not (_SIGNALLED and isinstance(info.exc_value, KeyboardInterrupt)):
                default(info)
        sys.unraisablehook = unraisable
        if threading.current_thread() is threading.main_thread():
            # a signal the process was started ignoring (a background job's SIGINT) stays ignored
            self.old = {sig: signal.signal(sig, _on_signal) for sig in (signal.SIGINT, signal.SIGTERM)
                        if signal.getsignal(sig) is not signal.SIG_IGN}
        return self

    def __exit__(self, *exc):
        import signal
        sys.unraisablehook = self.unraisable
        for sig, handler in (self.old or {}).items():
            # interrupted: the command ends with 130 now, and a late repeat of the signal must not turn that
            # into a KeyboardInterrupt at the top level (or death by the signal while Python shuts down)
            signal.signal(sig, signal.SIG_IGN if _SIGNALLED else handler)
        return False


class _Finishing:
    """While the block runs, a first SIGINT or SIGTERM is noted (:attr:`signalled`; the command ends with
    130 after the block) and says what is being finished; a second one interrupts at once."""

    def __init__(self, what):
        self.what = what
        self.signalled = []
        self.old = {}

    def _on(self, signum, frame):
        if self.signalled:
            _on_signal(signum, frame)          # raises KeyboardInterrupt
        self.signalled.append(signum)
        _SIGNALLED.append(signum)
        print(f"hgadapt: interrupt: finishing {self.what} first (interrupt again to stop at once)",
              file=sys.stderr, flush=True)

    def __enter__(self):
        import signal
        import threading
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                if signal.getsignal(sig) is not signal.SIG_IGN:
                    self.old[sig] = signal.signal(sig, self._on)
        return self

    def __exit__(self, *exc):
        import signal
        for sig, handler in self.old.items():
            signal.signal(sig, handler)
        return False


def _stop_if_signalled(k=None, steps=None):
    """Raise KeyboardInterrupt when a signal arrived (a progress hook: the master calls it every 4096 steps)."""
    if _SIGNALLED:
        raise KeyboardInterrupt


def main(argv=None):
    """The console script; returns the exit status (0 success, 1 a run failed, 2 bad input, 130 interrupted).

    SIGINT and SIGTERM end any command with 130, in every phase (see :class:`_Interrupts`).
    """
    try:
        with _Interrupts():
            code = _main(argv)
    except KeyboardInterrupt:           # it arrived after the command ended, before the handlers were restored
        code = None
    if _SIGNALLED and code != 130:
        print("hgadapt: interrupted", file=sys.stderr)
        return 130
    return code


def _main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    argv = [a for a in argv if a != "--debug"]
    parser = build_parser()
    try:
        args = parser.parse_args(_join_negative_numbers(parser, argv))
    except SystemExit as exc:          # argparse: --help, --version (0) or a usage error (2)
        return exc.code if isinstance(exc.code, int) else 2
    args.argv = argv
    try:
        return args.func(args)
    except (HgadaptError, ValueError) as exc:
        if debug:
            raise
        print(f"hgadapt: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if debug:
            raise
        print("hgadapt: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        if debug:
            raise
        print(f"hgadapt: internal error: {type(exc).__name__}: {exc} (run with --debug for the traceback)",
              file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
