"""The standard loop: controller, plant and reference FMUs of one design, wired and run by the master.

    controller.u  ->  plant.u            (delay d steps, default 0)
    plant.y       ->  controller.y       (additive measurement noise, seeded)
    reference.yr, yr_d1 .. yr_dn  ->  controller.yr, ...
    plant.y_d1 .. y_d(n-1)  ->  controller.y_d1 ...   (state feedback only)

The communication step is the sampling period T (the controller samples at
every step).  The plant may be a third-party co-simulation FMU, given a mapping
of its variable names to y, u (and y_d1 .. for state feedback).

:func:`run_loop` runs one :class:`~hgadapt.cosim.loop_spec.LoopSpec` (plain data: what a
sweep sends to a worker) on the FMUs that :func:`~hgadapt.cosim.provision.ensure_fmus`
provides, and returns the :class:`~hgadapt.cosim.master.CosimRun` with the result in the
core's field names (``time, y, yr, e, u, v, theta_hat_*, e_1.., e_hat_*, v_saturated,
phi_saturated``); :mod:`hgadapt.cosim.metrics` measures it.
"""

from __future__ import annotations

import os

from .._moved import moved
from ..errors import HgadaptError
from ..targets import example_of
from .loop_spec import check_times
from .master import Connection, Master
from .provision import FMUPool, ensure_fmus

__all__ = ["run_loop"]

# What this module held before it was split into loop_spec, provision, closed_loop and metrics
# (and the build front end moved to hgadapt.build): served with a DeprecationWarning (hgadapt._moved).
_MOVED = {"LoopSpec": "hgadapt.cosim.loop_spec", "MAX_STEPS": "hgadapt.cosim.loop_spec",
          "loop_metrics": "hgadapt.cosim.metrics", "METRIC_KEYS": "hgadapt.cosim.metrics",
          "SATURATED_DIVERGED": "hgadapt.cosim.metrics", "SF_TIME_LIMIT": "hgadapt.cosim.metrics",
          "state_feedback_solution": "hgadapt.cosim.metrics", "true_theta": "hgadapt.cosim.metrics",
          "spec_metrics": "hgadapt.cosim.metrics", "FMUInstance": "hgadapt.cosim.fmu",
          "build_target": "hgadapt.build", "NATIVE_KINDS": "hgadapt.build", "KINDS": "hgadapt.targets",
          "RUNTIMES": "hgadapt.targets", "carried_code_id": "hgadapt.targets", "current_code_id": "hgadapt.targets",
          "fmu_file_name": "hgadapt.targets", "is_design_file": "hgadapt.targets", "resolve": "hgadapt.targets"}
__getattr__ = moved(__name__, _MOVED)


def _controller_params(spec, n):
    prm = {"sampling_period": 0.0, "observer_method": spec.method, "state_feedback": spec.mode == "state"}
    prm["allow_unstable_observer"] = True       # the sweep maps the forward-Euler limit: run beyond it
    if spec.epsilon is not None:
        prm["epsilon"] = float(spec.epsilon)
    if spec.observer_start == "consistent":
        if spec.reference_fmu:
            raise HgadaptError("observer_start = 'consistent' needs hgadapt's own reference FMU "
                               "(the initial error is computed from the design's reference); set e_hat0_* instead")
        if spec.plant_fmu:
            raise HgadaptError("observer_start = 'consistent' needs hgadapt's own plant FMU "
                               "(the initial state of a third-party plant is not known); set e_hat0_* instead")
        e0 = example_of(spec.target).initial_error(spec.y0, spec.plant)
        prm.update({f"e_hat0_{i + 1}": float(v) for i, v in enumerate(e0)})
    elif spec.observer_start != "zero":
        raise HgadaptError(f"observer_start must be 'zero' or 'consistent', got {spec.observer_start!r}")
    prm.update(spec.controller)
    return prm


_VALUE_KINDS = {"Real": ("a number", lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)),
                "Integer": ("an integer", lambda v: not isinstance(v, bool) and (isinstance(v, int) or (
                    isinstance(v, float) and v.is_integer()))),
                "Boolean": ("true or false", lambda v: isinstance(v, bool)),
                "String": ("a string", lambda v: isinstance(v, str))}


def controller_parameters(spec, n):
    """The controller FMU's parameters :func:`run_loop` sets for ``spec`` (a plant of order ``n``): a dict.

    What :mod:`hgadapt.cosim.ssp` writes as a sweep point's parameter set.
    """
    return _controller_params(spec, n)


def _check_names(inst, values, what):
    """Refuse, before running, a parameter the FMU does not have, cannot take (an output), or a value of
    another type than the variable's (a string for a Real, a number for a Boolean, ...)."""
    for name, value in values.items():
        var = inst.variables.get(name)
        if var is None or var.causality in ("output", "independent"):
            known = sorted(v.name for v in inst.variables.values() if v.causality == "parameter")
            why = "has no variable" if var is None else "cannot set the output"
            raise HgadaptError(f"{what}: {os.path.basename(inst.path)} {why} {name!r}; "
                               f"its parameters: {', '.join(known) or 'none'}")
        kind = _VALUE_KINDS.get(var.type)
        if kind is not None and not kind[1](value):
            raise HgadaptError(f"{what} {name} = {value!r}: {os.path.basename(inst.path)}'s {name} is a {var.type}; "
                               f"give {kind[0]}")


def run_loop(spec, pool=None, timing=False, progress=None):
    """Run one :class:`LoopSpec`; returns ``(CosimRun, info)``.

    ``info`` has ``n``, ``p``, ``T`` (the sampling period = communication step),
    ``stop`` (the one used: a whole number of T), ``note`` (None, or what was
    rounded), ``paths`` (the three FMUs that ran, a third-party plant's
    included), ``connections`` (``(source, target, noise, delay)`` as the master
    connected them) and ``parameters`` (per FMU, what the master set: what an SSP
    file of the loop carries, :mod:`hgadapt.cosim.ssp`).  Failures of the run are in the CosimRun's report, not raised; bad
    specifications (see :func:`check_times`, unknown FMU parameters) raise
    HgadaptError.  ``progress(k, steps)``, when given, is called every few
    thousand steps.  A KeyboardInterrupt during the steps is raised on with
    ``partial``: the ``(CosimRun, info)`` of the rows recorded so far (report
    status "interrupted"; the FMUs are freed).
    """
    if spec.mode not in ("output", "state"):
        raise HgadaptError(f"mode must be 'output' or 'state', got {spec.mode!r}")
    if spec.controller_fmu and spec.plant_fmu and spec.reference_fmu:      # an SSP's loop: nothing to build
        paths = {"controller": spec.controller_fmu, "plant": spec.plant_fmu["path"],
                 "reference": spec.reference_fmu["path"]}
    else:
        paths = ensure_fmus(spec.target, spec.fmu_dir, spec.runtime, getattr(spec, "fmi_version", 2))
        if spec.controller_fmu:
            paths["controller"] = spec.controller_fmu
    own = pool is None
    pool = pool or FMUPool()
    ctrl = pool.acquire(paths["controller"], "controller")
    n = len([v for v in ctrl.vr if v.startswith("yr")]) - 1
    p = len([v for v in ctrl.vr if v.startswith("theta_hat_")])
    T = float(spec.T) if spec.T is not None else float(ctrl.md.defaultExperiment.stepSize)
    stop = float(spec.stop) if spec.stop is not None else float(ctrl.md.defaultExperiment.stopTime)
    try:
        stop, _, note = check_times(T, stop)
    except HgadaptError:
        ctrl.free()
        raise
    third = spec.plant_fmu
    if third:
        plant_path = third["path"]
        try:
            plant = pool.acquire(plant_path, "plant")
        except Exception as exc:          # a file that is no usable FMU is bad input, not a failed run
            ctrl.free()
            raise HgadaptError(f"[plant_fmu] path {plant_path}: cannot load the FMU "
                               f"({type(exc).__name__}: {exc})") from exc
        y_name, u_name = third["y"], third["u"]
        yd_names = list(third.get("y_d", []))
        plant_params = dict(third.get("parameters", {}))
    else:
        plant_path = paths["plant"]
        plant = pool.acquire(plant_path, "plant")
        y_name, u_name = "y", "u"
        yd_names = [f"y_d{k}" for k in range(1, n) if f"y_d{k}" in plant.vr]
        plant_params = {"y0": float(spec.y0)}
        plant_params.update(spec.plant)
    yr_names = ["yr"] + [f"yr_d{k}" for k in range(1, n + 1)]
    ref_names, ref_params, ref_path = list(yr_names), dict(spec.reference), paths["reference"]
    third_ref = spec.reference_fmu
    if third_ref:
        ref_path, ref_names = third_ref["path"], list(third_ref.get("yr", []))
        if len(ref_names) != n + 1:
            for inst in (ctrl, plant):
                inst.free()
            raise HgadaptError(f"[reference_fmu] yr names {ref_names}: the controller takes y_r and {n} derivatives, "
                               f"so give {n + 1} names")
        if spec.reference:
            for inst in (ctrl, plant):
                inst.free()
            raise HgadaptError("give the third-party reference's parameters in [reference_fmu] parameters, "
                               "not in reference")
        ref_params = dict(third_ref.get("parameters", {}))
        try:
            ref = pool.acquire(ref_path, "reference")
        except Exception as exc:          # a file that is no usable FMU is bad input, not a failed run
            for inst in (ctrl, plant):
                inst.free()
            raise HgadaptError(f"[reference_fmu] path {ref_path}: cannot load the FMU "
                               f"({type(exc).__name__}: {exc})") from exc
        unknown = [nm for nm in ref_names if nm not in ref.vr]
        if unknown:
            for inst in (ctrl, plant, ref):
                inst.free()
            raise HgadaptError(f"[reference_fmu] {os.path.basename(ref_path)} has no variable "
                               f"{', '.join(repr(nm) for nm in unknown)}")
    else:
        ref = pool.acquire(ref_path, "reference")
    fmus = {"controller": ctrl, "plant": plant, "reference": ref}
    conns = [Connection(f"plant.{y_name}", "controller.y", noise=float(spec.noise)),
             Connection("controller.u", f"plant.{u_name}", delay=int(spec.delay))]
    conns += [Connection(f"reference.{rn}", f"controller.{nm}") for rn, nm in zip(ref_names, yr_names)]
    if spec.mode == "state":
        if len(yd_names) < n - 1:
            raise HgadaptError(f"state feedback needs y_d1 .. y_d{n - 1} from the plant; it offers {yd_names}")
        conns += [Connection(f"plant.{nm}", f"controller.y_d{k}") for k, nm in enumerate(yd_names, start=1)]
    if spec.record not in ("full", "minimal"):
        raise HgadaptError(f"record must be 'full' or 'minimal', got {spec.record!r}")
    full = spec.record == "full"
    record = {"y": f"plant.{y_name}", "yr": f"reference.{ref_names[0]}", "u": "controller.u", "v": "controller.v"}
    record.update({f"theta_hat_{i + 1}": f"controller.theta_hat_{i + 1}" for i in range(p)})
    if full:
        record.update({f"e_hat_{i + 1}": f"controller.e_hat_{i + 1}" for i in range(n)})
        record.update({nm: f"reference.{rn}" for rn, nm in zip(ref_names[1:], yr_names[1:])})
        record.update({f"y_d{k}": f"plant.{nm}" for k, nm in enumerate(yd_names, start=1)})
        record.update({"y_measured": "controller.y"})
        for flag in ("v_saturated", "phi_saturated", "projecting", "measurement_invalid"):
            record[flag] = f"controller.{flag}"
    params = {"controller": _controller_params(spec, n), "plant": plant_params, "reference": ref_params}
    try:
        _check_names(ctrl, params["controller"], "controller parameter")
        _check_names(plant, plant_params, "plant parameter")
        _check_names(ref, params["reference"], "reference parameter")
        independent = ()
        if third and third.get("y_depends_on_u") is False:
            independent = [f"plant.{y_name}"] + [f"plant.{nm}" for nm in yd_names]
        master = Master(fmus, conns, T, record, seed=spec.seed, independent=independent, ordering=spec.ordering,
                        loop=spec.loop)
        n_yd = len(yd_names) if full else 0
        fields = _fields(master, n, n_yd)
        stopped = None
        try:
            run = master.run(stop, parameters=params, free=own, timing=timing, progress=progress, fields=fields)
        except KeyboardInterrupt as exc:
            if not hasattr(exc, "run"):
                raise
            stopped, run = exc, exc.run       # the master freed the FMUs and kept the rows
    except Exception:
        for inst in fmus.values():
            try:
                inst.free()
            except Exception:
                pass
        raise
    if not own:
        for path, inst in ((paths["controller"], ctrl), (plant_path, plant), (ref_path, ref)):
            pool.release(path, inst)
    S = float(params["controller"].get("S", ctrl.variables["S"].start))
    _fill_errors(run.result.data, n, n_yd, S, "v_saturated" in record)
    run.result.meta.update({"spec": spec.to_dict(), "T": T, "epsilon": params["controller"].get("epsilon")})
    info = {"n": n, "p": p, "T": T, "stop": stop, "note": note,
            "paths": dict(paths, plant=plant_path, reference=ref_path),
            "connections": [(c.source, c.target, float(c.noise), int(c.delay)) for c in conns],
            "parameters": params}
    if stopped is not None:
        stopped.partial = (run, info)          # what run_loop would have returned, up to the interrupt
        raise stopped
    return run, info


def _fields(master, n, n_yd):
    """The result's layout: the master's columns, with e = y - yr, the true errors e_1 .. and
    v_saturated where they are computed (:func:`_fill_errors`), in the order of the CSV.

    Given to the master, which allocates it once for the run (the C loop records into it), so
    a long run holds its record once."""
    kinds = {"time": "f8"}
    for col, end in master.record.items():
        fmu, var = Connection.split(end)
        kinds[col] = "?" if master.fmus[fmu].variables[var].type == "Boolean" else "f8"
    kinds["e"] = kinds["e_1"] = "f8"
    for k in range(1, min(n, n_yd + 1)):
        kinds[f"e_{k + 1}"] = "f8"
    kinds.setdefault("v_saturated", "?")
    order = ["time", "y", "yr", "e", "u", "v"] + [c for c in kinds if c.startswith("theta_hat_")]
    order += [f"e_{i + 1}" for i in range(n) if f"e_{i + 1}" in kinds]
    order += [c for c in kinds if c not in order]
    return [(c, kinds[c]) for c in order]


def _fill_errors(data, n, n_yd, S, v_saturated_recorded):
    """e = y - yr, the true errors e_1 .. e_n (where the plant gives y's derivatives) and, when it was
    not recorded, v_saturated (|v| at S), written into the fields :func:`_fields` made for them."""
    import numpy as np
    np.subtract(data["y"], data["yr"], out=data["e"])
    data["e_1"] = data["e"]
    for k in range(1, min(n, n_yd + 1)):
        np.subtract(data[f"y_d{k}"], data[f"yr_d{k}"], out=data[f"e_{k + 1}"])
    if not v_saturated_recorded:
        np.greater_equal(np.abs(data["v"]), S * (1.0 - 1e-12), out=data["v_saturated"])
