"""The regression check of one FMU: its Cross-Check inputs replayed through it with fmpy, its outputs against the reference.

:mod:`hgadapt.cross_check` writes, with every FMU ``hgadapt build`` makes, ``<name>_in.csv``,
``<name>_ref.csv`` and ``<name>_ref.opt`` from a closed-loop run of the executable
specification.  :func:`regression` reads them back with fmpy's Cross-Check readers
(``fmpy.util.read_csv``, ``read_ref_opt_file``), runs the FMU with ``fmpy.simulate_fmu`` over
the options' StartTime .. StopTime at StepSize with the inputs (the order every host that
records after each step uses: inputs of t_k set, step, outputs read at t_(k+1)), FMI 2.0 and 3.0
alike, and compares every output the reference holds, at every row (:func:`compare`).  A reference
that holds no output of the FMU (no column but ``time``, or another FMU's columns) is refused by
:func:`read_reference`: a check that compares nothing does not pass.

The tube: an output passes when |y(t_k) - y_ref(t_k)| <= RelTol * max_j |y_ref(t_j)| + AbsTol
at every row k (RelTol from the options file or given; AbsTol the options file's optional
element, else 0), so each signal is measured against its own size.  The FMU that the files
were written for, run on the machine that wrote them, matches bit for bit when it runs the
same code as the specification (the Python FMUs do; so, on this machine, do the native ones:
their C does the same operations in the same order); the report says whether it did
(``identical``).  Another runtime, machine or tool must stay inside the tube.
"""

from __future__ import annotations

import math
import os

from ..cross_check import reference_files
from ..errors import HgadaptError

__all__ = ["regression", "compare", "read_reference"]


def read_reference(fmu_path, files=None):
    """``(inputs or None, reference, options)`` of an FMU, read with fmpy's Cross-Check readers.

    ``files`` is the stem of the files (``<stem>_in.csv`` ...; default the FMU's path without
    ``.fmu``).  Raises HgadaptError naming the missing or unreadable file, and for a reference
    that would compare nothing: no column but ``time``, or a column that is not an output of the FMU.
    """
    from fmpy.util import read_csv, read_ref_opt_file

    from ..cross_check import fmu_interface
    names = reference_files(files if files is not None else fmu_path)
    for key in ("ref", "opt"):
        if not os.path.isfile(names[key]):
            raise HgadaptError(f"{fmu_path}: no reference results: {names[key]} is missing (hgadapt build writes "
                               "them beside each FMU; rebuild it, or name the files of another build)")
    inputs_needed = fmu_interface(fmu_path)[0]
    if inputs_needed and not os.path.isfile(names["in"]):
        raise HgadaptError(f"{fmu_path}: the FMU has inputs ({', '.join(inputs_needed)}) but {names['in']} is missing")
    try:
        opts = read_ref_opt_file(names["opt"])
    except Exception as exc:
        raise HgadaptError(f"{names['opt']}: not a Cross-Check options file ({exc})") from None
    try:
        ref = read_csv(names["ref"])
        inp = read_csv(names["in"]) if inputs_needed else None
    except Exception as exc:
        raise HgadaptError(f"{names['ref']} / {names['in']}: not a Cross-Check CSV file ({exc})") from None
    if ref.dtype.names[0] != "time":
        raise HgadaptError(f"{names['ref']}: the first column must be time, not {ref.dtype.names[0]!r}")
    columns = list(ref.dtype.names[1:])
    if not columns:
        raise HgadaptError(f"{names['ref']} holds no output column (only time), so the check would compare "
                           "nothing, which cannot pass: rebuild the FMU with hgadapt build to rewrite its reference "
                           "results (every Real output), or name the files of a build that holds its outputs")
    outputs = fmu_interface(fmu_path, real_only=False)[1]
    foreign = [nm for nm in columns if nm not in outputs]
    if foreign:
        what = "no column names an" if len(foreign) == len(columns) else f"the column(s) {', '.join(foreign)} name no"
        raise HgadaptError(f"{names['ref']}: {what} output of {os.path.basename(str(fmu_path))} (whose "
                           f"outputs are {', '.join(outputs) or 'none'}): these are another FMU's reference "
                           "results; name the files written with this FMU (hgadapt build writes them beside it)")
    if inp is not None:
        missing = [nm for nm in inputs_needed if nm not in inp.dtype.names]
        if missing:
            raise HgadaptError(f"{names['in']} has no column for the input {', '.join(missing)}")
    return inp, ref, opts


def compare(result, reference, rel_tol, abs_tol=0.0):
    """Compare ``result`` (a structured array with ``time``) with ``reference`` row by row.

    Returns a dict: ``passed``, ``identical`` (every value equal, bit for bit), ``signals``
    (name -> ``max_deviation``, ``tube``, ``worst_time``, ``scale`` = max |ref|), ``worst``
    (the signal whose deviation is the largest fraction of its tube, or None), ``rows``.
    A result that does not reach every reference time fails (``missing_rows``), and so does a
    comparison of no signal (a reference with no column but time): nothing compared is no pass.
    """
    import numpy as np
    t_ref = np.asarray(reference["time"], dtype=float)
    t_res = np.asarray(result["time"], dtype=float)
    n = min(len(t_ref), len(t_res))
    out = {"rows": int(len(t_ref)), "missing_rows": int(len(t_ref) - n), "signals": {}, "worst": None}
    same_times = bool(np.array_equal(t_res[:n], t_ref[:n]))
    if not same_times:
        bad = int(np.argmax(t_res[:n] != t_ref[:n]))
        out.update(passed=False, identical=False, time_mismatch=float(t_res[bad]))
        return out
    identical = out["missing_rows"] == 0
    worst_ratio = -1.0
    for name in reference.dtype.names[1:]:
        if name not in result.dtype.names:
            raise HgadaptError(f"the FMU has no output {name!r}, which the reference results hold")
        ref = np.asarray(reference[name][:n], dtype=float)
        got = np.asarray(result[name][:n], dtype=float)
        scale = float(np.max(np.abs(reference[name]))) if len(reference) else 0.0
        tube = rel_tol * scale + abs_tol
        with np.errstate(invalid="ignore"):
            dev = np.abs(got - ref)
        dev = np.where(np.isnan(dev), np.inf, dev)
        k = int(np.argmax(dev)) if n else 0
        mx = float(dev[k]) if n else 0.0
        identical = identical and bool(np.array_equal(got, ref))
        out["signals"][name] = {"max_deviation": mx, "tube": tube, "worst_time": float(t_ref[k]) if n else None,
                                "scale": scale}
        ratio = math.inf if mx > tube and tube == 0 else (mx / tube if tube > 0 else 0.0)
        if ratio > worst_ratio:
            worst_ratio, out["worst"] = ratio, name
    # A comparison of no signal shows nothing: it is neither identical nor a pass.
    compared = bool(out["signals"])
    out["identical"] = compared and identical
    out["passed"] = compared and out["missing_rows"] == 0 and all(
        s["max_deviation"] <= s["tube"] for s in out["signals"].values())
    return out


def regression(fmu_path, files=None, rel_tol=None, out=None):
    """Replay an FMU's reference inputs through it (fmpy) and compare with its reference outputs.

    Parameters
    ----------
    fmu_path : path
    files : path, optional
        The stem of the reference files (default: the FMU's own, beside it).
    rel_tol : float, optional
        The tube's RelTol (default the options file's).
    out : path, optional
        A folder to write ``replay.csv`` (what the FMU computed) and ``regression.json`` into.

    Returns
    -------
    dict
        ``passed``, ``identical``, ``failed_run`` (None, or why the replay stopped), the
        fields of :func:`compare`, ``rel_tol``, ``abs_tol``, ``files`` (the three paths),
        ``fmu``, ``message`` (one line: what was measured against what was allowed).

    Raises
    ------
    HgadaptError
        When a reference file is missing or unreadable (bad input, not a failed check).
    """
    from fmpy import simulate_fmu

    from .fmu import claim_logger

    inp, ref, opts = read_reference(fmu_path, files)
    tol = float(opts["RelTol"]) if rel_tol is None else float(rel_tol)
    abs_tol = float(opts.get("AbsTol", 0.0))
    names = list(ref.dtype.names[1:])
    log = []

    def logger(env, instance, status, category, message):
        text = message.decode(errors="replace") if isinstance(message, bytes) else str(message)
        if status >= 2:                      # warning and worse: why a replay stopped
            log.append(text)

    failed = None
    result = None
    try:
        result = simulate_fmu(str(fmu_path), start_time=opts["StartTime"], stop_time=opts["StopTime"],
                              output_interval=opts["StepSize"], input=inp, output=names, logger=logger)
    except Exception as exc:
        failed = f"{type(exc).__name__}: {exc}" + (f" (the FMU said: {log[-1]})" if log else "")
    finally:
        # simulate_fmu registered `logger` as fmpy's process-wide log target and drops it now
        claim_logger()
    report = {"fmu": str(fmu_path), "files": reference_files(files if files is not None else fmu_path),
              "rel_tol": tol, "abs_tol": abs_tol, "failed_run": failed}
    if result is None:
        report.update(passed=False, identical=False, signals={}, worst=None, rows=len(ref),
                      missing_rows=len(ref))
    else:
        report.update(compare(result, ref, tol, abs_tol))
        if report["missing_rows"] and failed is None:
            last = float(result["time"][-1]) if len(result) else float(opts["StartTime"])
            failed = f"the replay stopped at t = {last:.6g} s of {opts['StopTime']:.6g} s" + \
                (f" (the FMU said: {log[-1]})" if log else "")
            report["failed_run"] = failed
    report["message"] = _message(report)
    if out is not None:
        from .._files import write_json
        os.makedirs(out, exist_ok=True)
        if result is not None:
            from fmpy.util import write_csv
            write_csv(os.path.join(out, "replay.csv"), result)
        write_json(os.path.join(out, "regression.json"), report)
    return report


def _message(rep):
    """One line: the worst signal's deviation against its tube (or why nothing could be compared)."""
    if rep.get("failed_run"):
        return f"the replay failed: {rep['failed_run']}"
    if "time_mismatch" in rep:
        return f"the replay's time grid differs from the reference's at t = {rep['time_mismatch']:.9g} s"
    w = rep.get("worst")
    if w is None:
        return ("no output compared: the reference holds no column but time (a check that compares nothing "
                "does not pass; rebuild the FMU's reference results with hgadapt build)")
    s = rep["signals"][w]
    if rep["identical"]:
        return f"bit-identical to the reference ({len(rep['signals'])} outputs, {rep['rows']} rows)"
    verb = "within" if s["max_deviation"] <= s["tube"] else "outside"
    return (f"{w} deviates by {s['max_deviation']:.3g} at t = {s['worst_time']:.6g} s, {verb} the tube "
            f"{s['tube']:.3g} (RelTol {rep['rel_tol']:.3g} x max|{w}| {s['scale']:.3g})")
