"""The verdicts on a sweep's rows, shared by the sweep's summary and its figures.

A row is one run of ``runs.csv`` (numbers as floats or as the CSV's text):

- :func:`number`: a cell as a float (NaN when empty or not a number);
- :func:`diverged`: the run ran to the end but diverged;
- :func:`measured`: the run measured something (it carries a diverged verdict, True or
  False); a run that failed before it measured anything carries ``diverged`` empty and
  is left out of every verdict (windows, limits, fits, figures), counted apart;
- :func:`passes`: the criterion (not diverged, metric <= tolerance, v saturated at
  most ``max_saturated`` of the time after the transient);
- :func:`group_key`, :func:`noise_free_key`: the group of a row (the axes other than
  epsilon and T, with or without noise);
- :func:`panels`, :func:`panel_measure`, :func:`shown_metric`: the panels of the
  error-vs-epsilon measurement (per group without noise and per T or alpha) and
  what is measured on each (the fitted bound, eps* per noise level, its slope).
"""

from __future__ import annotations

import math

__all__ = ["number", "diverged", "measured", "passes", "group_key", "noise_free_key", "panels", "panel_measure",
           "shown_metric", "DEFAULT_TOLERANCE", "DEFAULT_MAX_SATURATED"]

#: The default criterion's bound on the metric, and on the fraction of the window with v saturated.
DEFAULT_TOLERANCE = 0.01
DEFAULT_MAX_SATURATED = 0.01


def number(v):
    """``v`` as a float; NaN when it is None, empty or not a number."""
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def diverged(row):
    """True when the row says the run diverged (``diverged`` True, as a bool or as the CSV's text)."""
    return str(row.get("diverged")) in ("True", "1", "true")


def measured(row):
    """True when the run measured something: ``diverged`` is True or False (as a bool or the CSV's text).

    A run that failed before it measured anything (it could not start, or recorded no step)
    carries ``diverged`` empty: it says nothing about stability or tracking.
    """
    return str(row.get("diverged")) in ("True", "False", "1", "0", "true", "false")


def passes(row, metric, tol, max_saturated=DEFAULT_MAX_SATURATED):
    """The criterion: measured, not diverged, metric <= tol, and v saturated at most ``max_saturated`` of
    the time."""
    sat = number(row.get("saturated_fraction"))
    return measured(row) and not diverged(row) and number(row.get(metric)) <= tol and not sat > max_saturated and sat == sat


def group_key(row, names):
    """The row's group: ((axis, value), ...) for method, noise, delay, y0 and the parameters ``names``."""
    return tuple((k, row.get(k)) for k in ["method", "noise", "delay", "y0"] + [f"param_{n}" for n in names])


def noise_free_key(row, names):
    """:func:`group_key` without noise."""
    return tuple((k, row.get(k)) for k in ["method", "delay", "y0"] + [f"param_{n}" for n in names])


def panels(rows, spec):
    """{(group without noise, sampling value): [rows]}, sampling by T or (with --alpha) alpha."""
    names = sorted(spec.params)
    col = "alpha" if spec.T is None else "T"
    out = {}
    for r in rows:
        s = round(number(r[col]), 12)
        out.setdefault((noise_free_key(r, names), s), []).append(r)
    return col, out


def panel_measure(rs, metric, n):
    """What one panel measures: ``(eps, levels, val, fit, stars, inside, slope)``.

    ``eps`` and ``levels`` the panel's epsilons and noise levels, ``val`` (noise, eps) ->
    the metric (None for a diverged run), ``fit`` the bound c0 + c1 eps + c2 noise /
    eps^(n-1) fitted over the panel (:func:`hgadapt.limits.fit_bound`), ``stars`` and
    ``inside`` eps* per noise level > 0 and whether it lies inside the grid, ``slope`` of
    log eps* against log noise over the interior ones (None for fewer than two).  Runs
    that measured nothing (:func:`measured`) are left out.
    """
    from .. import limits as L
    rs = [r for r in rs if measured(r)]
    eps = sorted({number(r["epsilon"]) for r in rs})
    levels = sorted({number(r["noise"]) for r in rs})
    val = {(number(r["noise"]), number(r["epsilon"])): (None if diverged(r) else number(r.get(metric))) for r in rs}
    fe, fn, fv = [], [], []
    for (nz, e), v in val.items():
        if v is not None and math.isfinite(v) and v > 0:
            fe.append(e), fn.append(nz), fv.append(v)
    fit = L.fit_bound(fe, fn, fv, n, floor=True)
    stars, inside = {}, {}
    for nz in levels:
        if nz <= 0:
            continue
        ys = [val.get((nz, e)) for e in eps]
        s, ok = L.argmin_loglog(eps, [math.nan if v is None else v for v in ys])
        stars[f"{nz:.6g}"], inside[f"{nz:.6g}"] = s, ok
    used = [(float(k), v) for k, v in stars.items() if v is not None and inside[k]]
    slope = L.loglog_slope([a for a, _ in used], [b for _, b in used]) if len(used) >= 2 else None
    return eps, levels, val, fit, stars, inside, slope


def shown_metric(metric):
    """The metric the error-vs-epsilon figure and the fits use (rms_e for the signed rms_e_excess)."""
    return "rms_e" if metric == "rms_e_excess" else metric
