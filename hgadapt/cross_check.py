"""Reference results with every FMU, in the FMI Cross-Check format: ``<name>_in.csv``, ``<name>_ref.csv``, ``<name>_ref.opt``.

``hgadapt build`` (:mod:`hgadapt.build`) writes, beside each FMU ``<name>.fmu``, the
files another tool (or :mod:`hgadapt.cosim.regression`) needs to check that the FMU,
run there, computes what it was built to compute:

``<name>_in.csv``
    The FMU's inputs (every input of its modelDescription.xml; none for the
    reference FMU, which has no inputs: no file), one row per communication point.
``<name>_ref.csv``
    Its Real outputs at the same points (first column ``time``).  An FMI 3.0 FMU's are its
    ``Float64`` outputs, its inputs every variable of causality ``input`` (:func:`fmu_interface`):
    the same files, the same text, as its FMI 2.0 twin's.
``<name>_ref.opt``
    ``StartTime``, ``StopTime``, ``StepSize`` (the communication step: the FMU's
    default step) and ``RelTol`` (the tolerance of the comparison, see
    :data:`REL_TOL`), one ``key, value`` line each.

Where the numbers come from.  One closed-loop run of the executable specification,
in-process, no FMU involved (:func:`spec_run`): the Python sampled controller
(:class:`hgadapt.sampled.SampledController`, built from the design data the controller
FMU carries, at its parameters' start values), the physical plant integrated with
the plant FMU's Runge-Kutta steps (``ceil(h / internal_step)`` per communication
step), and the reference advanced as the reference FMU advances it.  The loop is
the master's (no computation delay: y(t_k) and the reference sampled, then u_k).
Every FMU's inputs are that loop's signals at the communication points, so each
FMU is replayed alone, open-loop, through its recorded inputs.

What a row holds: the outputs a host reads right after each ``fmi2DoStep`` and
before it sets the next inputs -- the order in which ``fmpy.simulate_fmu`` (and a
tool that records its outputs at each communication point) runs an FMU:
set the inputs of row k at t_k, ``fmi2DoStep(t_k, h)``, read the outputs at
t_(k+1) (row k+1); row 0 is read after initialization, the inputs of row 0 set
in initialization mode.  So the controller's row k+1 shows the sample taken at t_k
(``v``, ``e_hat_*``; ``u`` when m = 0) beside the state at t_(k+1)
(``theta_hat_*``; ``u = z_1`` when m > 0), as docs/fmus.md describes.

Size.  A run of at most :data:`REF_STEPS` steps (the Cross-Check rules allow 1 MB a
file; fmpy's cross-check flags more than 1000 rows), written with ``repr`` (each
number round-trips exactly, which the bit-for-bit replay needs).  The run covers
the start of the loop: the observer's peaking, the saturation, the first part of
the adaptation -- what a changed epsilon, gain or plant parameter changes first.
"""

from __future__ import annotations

import math
import os
import zipfile
import xml.etree.ElementTree as ET

from .errors import HgadaptError

__all__ = ["spec_run", "run_for", "write_reference_files", "reference_files", "fmu_interface", "FMI3_REAL",
           "REF_STEPS", "REL_TOL", "MAX_BYTES", "SpecRun"]

REF_STEPS = 1000
"""Communication steps of the reference run (fewer when the FMU's stop time comes first)."""

REL_TOL = 1e-6
"""The comparison's tolerance (``RelTol`` in ``_ref.opt``): an output passes when it stays within
RelTol times its largest magnitude over the reference run of the reference (see
:func:`hgadapt.cosim.regression.compare`).  The same runtime on the same machine matches bit for
bit; the native FMUs against the Python specification differ by rounding (the plant's generated C
sums its terms in another order), orders of magnitude below this."""

MAX_BYTES = 1_000_000
"""The Cross-Check rules' limit on a CSV file (1 MB)."""


def reference_files(fmu_path):
    """The three file names of the FMU at ``fmu_path``: dict ``in``, ``ref``, ``opt`` (paths beside it)."""
    stem = str(fmu_path)
    if stem.endswith(".fmu"):
        stem = stem[:-4]
    return {"in": f"{stem}_in.csv", "ref": f"{stem}_ref.csv", "opt": f"{stem}_ref.opt"}


FMI3_REAL = ("Float64", "Float32")
"""The FMI 3.0 variable elements that are the FMI 2.0 ``Real`` outputs' kin (the reference's output columns)."""


def fmu_interface(fmu_path, real_only=True):
    """``(inputs, real_outputs)`` of an FMU: variable names in modelDescription order (read without fmpy).

    ``real_only=False``: every output, whatever its type, in place of the real ones.

    FMI 2.0: the ``ScalarVariable`` elements; an output is real when its type element is ``Real``.
    FMI 3.0: the elements of ``ModelVariables`` (``Float64``, ``Boolean``, ``Int32`` ...); an output
    is real when it is a ``Float64`` or ``Float32``; the ``independent`` variable (``time``) is
    neither.  Every input counts, whatever its type.

    Raises
    ------
    HgadaptError
        When the file is not an FMU with a readable modelDescription.xml, its ``fmiVersion`` is
        neither 2.x nor 3.x, or an FMI 3.0 input or output is an array (a CSV column holds a scalar).
    """
    try:
        with zipfile.ZipFile(fmu_path) as zf:
            root = ET.fromstring(zf.read("modelDescription.xml"))
    except (OSError, KeyError, zipfile.BadZipFile, ET.ParseError) as exc:
        raise HgadaptError(f"{fmu_path}: not an FMU with a readable modelDescription.xml ({exc})") from None
    version = root.get("fmiVersion") or ""
    inputs, outputs = [], []
    if version.startswith("2"):
        for sv in root.iter("ScalarVariable"):
            causality = sv.get("causality")
            if causality == "input":
                inputs.append(sv.get("name"))
            elif causality == "output" and (not real_only or sv.find("Real") is not None):
                outputs.append(sv.get("name"))
    elif version.startswith("3"):
        variables = root.find("ModelVariables")
        for var in (variables if variables is not None else []):
            causality = var.get("causality")
            if causality not in ("input", "output"):
                continue
            if var.find("Dimension") is not None:
                raise HgadaptError(f"{fmu_path}: the {causality} {var.get('name')!r} is an array, which a "
                                   "Cross-Check CSV column cannot hold (reference results cover scalar variables only)")
            if causality == "input":
                inputs.append(var.get("name"))
            elif not real_only or var.tag in FMI3_REAL:
                outputs.append(var.get("name"))
    else:
        raise HgadaptError(f"{fmu_path}: fmiVersion {version!r} in its modelDescription.xml: hgadapt reads "
                           "FMI 2.0 and FMI 3.0 FMUs only")
    return inputs, outputs


class SpecRun:
    """The closed-loop run of the executable specification, as columns.

    Attributes
    ----------
    step : float
        The communication step h.
    steps : int
        Communication steps (rows = steps + 1).
    time : list of float
        t_k = k h (as a host computes it: start time + k h).
    columns : dict
        kind -> {"in": {name: list}, "out": {name: list}}: each FMU's inputs at t_k
        (row k) and its outputs as a host reads them after the step to t_k (row 0: after
        initialization).
    """

    def __init__(self, step, steps, time, columns):
        self.step, self.steps, self.time, self.columns = step, steps, time, columns


def _reference_step(ref, w, t, h, disc):
    """The reference FMU's step: w from t to t + h, split at the command's switching times."""
    edges = [t] + ref.breakpoints(t, t + h) + [t + h]
    if len(edges) == 2:
        return ref.advance(w, disc, ref.command(t + 0.5 * h))
    for a, b in zip(edges[:-1], edges[1:]):
        if b > a:
            w = ref.advance(w, ref.discrete(b - a), ref.command(0.5 * (a + b)))
    return w


def spec_run(example, design_data, step, steps, internal_step):
    """Run the executable specification's closed loop at the FMUs' start values; return a :class:`SpecRun`.

    Parameters
    ----------
    example : Example
        The target (its plant, physical model and reference).
    design_data : dict
        The controller FMU's design (:meth:`hgadapt.design_data.DesignData.to_dict`).
    step : float
        The communication step h (the FMUs' default step); the sampling period too.
    steps : int
    internal_step : float
        The plant FMU's largest Runge-Kutta step.

    The plant's columns are ``y``, ``y_d1`` .. ``y_d(n-1)`` (m <= 1, as the plant FMU offers
    them) and each physical state under its name and as ``state_<name>`` (the plant FMU's name
    for a state named like another variable); the writer takes the ones the FMU has.

    Raises
    ------
    HgadaptError
        When the plant state turns non-finite (a design whose loop does not hold at its defaults).
    """
    from .design_data import DesignData
    from .physical import rk4_step
    from .sampled import SampledController

    plant, ph, ref = example.plant, example.physical, example.reference
    n, m, p = plant.n, plant.m, plant.p
    data = DesignData.from_dict(design_data, plant)
    ctrl = SampledController(data, step, method="forward_euler", mode="output", q0=[0.0] * n)
    prm = {k: float(v) for k, v in ph.params.items()}
    xi = [float(v) for v in ph.initial_state(0.0)]
    n_sub = max(1, math.ceil(step / float(internal_step) - 1e-9))
    hs = step / n_sub
    n_states = getattr(ref, "n_states", 0)
    w = list(ref.initial_state()) if n_states else []
    disc = ref.discrete(step) if n_states else None

    def ref_output(t, w):
        # As the reference FMU asks it (a user's class too): output(t, w, None), as floats.
        return [float(v) for v in ref.output(t, w, None)]
    yr_names = ["yr"] + [f"yr_d{k}" for k in range(1, n + 1)]
    yd_names = [f"y_d{k}" for k in range(1, n)]

    def plant_io(xi, u):
        # The plant FMU's y_d use its input u as z_1 (offered for m <= 1 only).
        return ph.io_state(xi, [u] if m == 1 else ([] if m == 0 else list(ctrl.z)), prm)

    def plant_row(xi, u):
        row = {"y": ph.output(xi)}
        if m <= 1:
            io = plant_io(xi, u)
            row.update({nm: io[i + 1] for i, nm in enumerate(yd_names)})
        for i, s in enumerate(ph.state_names):
            row[s] = row[f"state_{s}"] = xi[i]
        return row

    def controller_row(theta_hat, z1):
        row = {"u": z1 if m else ctrl.v, "v": ctrl.v}
        row.update({f"theta_hat_{i + 1}": theta_hat[i] for i in range(p)})
        row.update({f"e_hat_{i + 1}": ctrl.e_hat[i] for i in range(n)})
        return row

    cols = {k: {"in": {}, "out": {}} for k in ("controller", "plant", "reference")}

    def add(kind, part, row):
        for name, value in row.items():
            cols[kind][part].setdefault(name, []).append(float(value))

    times = []
    u_prev = 0.0
    for k in range(steps + 1):
        t = 0.0 + k * step
        times.append(t)
        yR = ref_output(t, w)
        y = ph.output(xi)
        if k:
            # Row k >= 1: what each FMU shows after the step to t_k, before the inputs of t_k are set.
            add("plant", "out", plant_row(xi, u_prev))
            add("controller", "out", controller_row(ctrl.theta_hat, ctrl.z[0] if m else None))
        add("reference", "out", dict(zip(yr_names, yR)))
        theta_k, z1_k = list(ctrl.theta_hat), (ctrl.z[0] if m else None)
        inputs = {"y": y}
        inputs.update(zip(yr_names, yR))
        io = plant_io(xi, u_prev)
        inputs.update({nm: io[i + 1] for i, nm in enumerate(yd_names)})
        u, _ = ctrl.sample(y, yR)
        if k == 0:
            # Row 0 is read after initialization, the inputs of row 0 set in initialization mode.
            add("plant", "out", plant_row(xi, u))
            add("controller", "out", controller_row(theta_k, z1_k))
        add("controller", "in", inputs)
        add("plant", "in", {"u": u})
        if k == steps:
            break
        for _ in range(n_sub):
            xi = rk4_step(ph.rhs, xi, u, prm, hs)
        if not all(math.isfinite(v) for v in xi):
            raise HgadaptError(f"the reference run of {example.name} blew up at t = {t:g} s: the plant state "
                               "became non-finite (a design whose loop does not hold at its own defaults)")
        ctrl.advance()
        if n_states:
            w = _reference_step(ref, w, t, step, disc)
        u_prev = u
    return SpecRun(step, steps, times, cols)


def _literal(v):
    """A number as the Cross-Check rules want it (a C floating-point literal), exactly (repr round-trips)."""
    if not math.isfinite(v):
        raise HgadaptError(f"the reference run produced {v!r}, which a Cross-Check CSV cannot hold")
    return repr(float(v))


def _csv_text(time, columns, names):
    lines = [",".join(['"time"'] + [f'"{nm}"' for nm in names])]
    cols = [columns[nm] for nm in names]
    for k, t in enumerate(time):
        lines.append(",".join([_literal(t)] + [_literal(c[k]) for c in cols]))
    return "\n".join(lines) + "\n"


def write_reference_files(fmu_path, kind, run, rel_tol=REL_TOL):
    """Write ``<name>_in.csv`` (when the FMU has inputs), ``<name>_ref.csv`` and ``<name>_ref.opt`` beside it.

    Returns the paths written.  The columns are the FMU's own (its modelDescription.xml):
    every input, every Real output.  Each file is written atomically and is at most
    :data:`MAX_BYTES`; a run too long for that is cut to the rows that fit.

    Raises
    ------
    HgadaptError
        When the FMU has a variable the run does not know (an FMU of another design).
    """
    from ._files import write_text
    inputs, outputs = fmu_interface(fmu_path)
    part = run.columns[kind]
    missing = [nm for nm in inputs if nm not in part["in"]] + [nm for nm in outputs if nm not in part["out"]]
    if missing:
        raise HgadaptError(f"{os.path.basename(str(fmu_path))}: the reference run has no {', '.join(missing)}")
    rows = run.steps + 1
    while True:
        time = run.time[:rows]
        texts = {"ref": _csv_text(time, {k: v[:rows] for k, v in part["out"].items()}, outputs)}
        if inputs:
            texts["in"] = _csv_text(time, {k: v[:rows] for k, v in part["in"].items()}, inputs)
        size = max(len(t) for t in texts.values())
        if size <= MAX_BYTES:
            break
        rows = max(2, int(rows * MAX_BYTES / size * 0.98))
    files = reference_files(fmu_path)
    texts["opt"] = (f"StartTime, {_literal(time[0])}\nStopTime, {_literal(time[-1])}\n"
                    f"StepSize, {_literal(run.step)}\nRelTol, {_literal(rel_tol)}\n")
    written = []
    for key in ("in", "ref", "opt"):
        if key in texts:
            write_text(files[key], texts[key])
            written.append(files[key])
        elif os.path.exists(files[key]):
            os.remove(files[key])          # a stale input file of an FMU that has no inputs now
    return written


def run_for(example, payload, steps=None):
    """:func:`spec_run` at the FMUs' defaults, from their data (``payload``: kind -> the FMU's JSON data).

    The step is the FMUs' default step; ``steps`` (default :data:`REF_STEPS`, fewer when the
    FMUs' stop time comes first).
    """
    c = payload["controller"]
    step = float(c["default_step"])
    if steps is None:
        steps = max(1, min(REF_STEPS, int(round(float(c["stop_time"]) / step))))
    return spec_run(example, c["design"], step, steps, float(payload["plant"]["internal_step"]))
