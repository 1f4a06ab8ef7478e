"""The figures of a sweep: metric maps, pass/fail maps and the error against epsilon.

Every figure is built by a function that returns a :class:`matplotlib.figure.Figure`
and saves nothing (:func:`metric_map`, :func:`pass_fail_map`,
:func:`error_vs_epsilon_figure`); thin wrappers save them atomically into the sweep
folder (:func:`heatmaps`, :func:`pass_fail_maps`, :func:`error_vs_epsilon`,
:func:`write_figures`).  The figures carry ``gid`` s on the artists a reader (or a
test) looks for: ``"map"`` (the axes of the cells), ``"legend"`` (the axes below
them that hold the legend), ``"pass_boundary"``, ``"forward_euler_limit"``,
``"cell_value"`` (one text per annotated cell), ``"diverged"``.

Files (``<group>`` names the values of the axes other than epsilon and T in words:
``forward_euler_noise_0p001_delay_0_y0_0``, then ``<param>_<value>`` per plant
parameter; ``.`` is written ``p`` and ``-`` ``m``):

``heatmap_<metric>_<group>.png``
    The metric over (epsilon, T), or (epsilon, alpha = T / epsilon) with ``--alpha``,
    on a log colour scale whose bar names the metric and its unit; each cell
    annotated with its value when the grid is small enough (:data:`MAX_ANNOTATED`);
    diverged runs grey and marked x; the outline of the cells that meet the
    criterion (so the epsilon window of each T row reads off the picture) and the
    forward-Euler limit T = alpha* epsilon (alpha = alpha*) drawn on top.
``pass_fail_<group>.png``
    Each cell coloured by :func:`cell_category` (pass, fail by tolerance, fail by
    saturation, diverged, failed run), with the same outline and limit line.
``error_vs_eps_<metric>_<group>.png``
    For each group of the axes other than noise (``<group>`` without ``noise_``), one
    panel per T (or alpha): the metric against epsilon per noise level, the fitted
    bound and eps* (see :func:`error_vs_epsilon_figure`).
"""

from __future__ import annotations

import math
import os
import re

from ..physical import derivative_unit
from ..targets import example_of
from .verdicts import diverged, group_key, measured, number, panel_measure, panels, passes, shown_metric

__all__ = ["HEATMAP_METRICS", "CATEGORIES", "MAX_ANNOTATED", "metric_units", "metric_label", "cell_category",
           "group_tag", "pass_boundary", "log_ticks", "format_value", "metric_map", "pass_fail_map",
           "error_vs_epsilon_figure", "heatmaps", "pass_fail_maps", "error_vs_epsilon", "write_figures"]

#: The metrics drawn as maps, one PNG each per group.
HEATMAP_METRICS = ("rms_e", "max_e", "peak_u", "sf_distance_y", "sf_rms_distance_y")

#: The categories of the pass/fail map, in legend order, with their colours (Okabe-Ito: readable
#: by colour-blind readers) and the short code written in a cell when it fits.
CATEGORIES = {
    "pass": ("#009E73", "ok"),
    "fail: tolerance": ("#E69F00", "tol"),
    "fail: saturation": ("#56B4E9", "sat"),
    "diverged": ("#D55E00", "div"),
    "failed run": ("#4D4D4D", "fail"),
}

#: Cells are annotated (values, category codes) only on a grid of at most this many
#: (columns, rows): beyond that the text would not fit its cell.
MAX_ANNOTATED = (12, 20)

_DESCRIPTIONS = {
    "rms_e": "rms tracking error after the transient",
    "max_e": "max |e| after the transient",
    "peak_u": "peak |u|",
    "peak_v": "peak |v|",
    "saturated_time": "time with v saturated",
    "saturated_fraction": "fraction of the time with v saturated",
    "theta_error_final": "final |theta_hat - theta|",
    "sf_distance_y": "max |y - y_sf|",
    "sf_distance_theta": "max |theta_hat - theta_hat_sf|",
    "rms_e_sf": "rms error of the state-feedback loop",
    "rms_e_excess": "rms_e - rms_e_sf",
    "sf_rms_distance_y": "rms (y - y_sf) after the transient",
}


def metric_units(target):
    """The unit of each sweep metric for a target, from its physical plant's output and input units.

    Parameters
    ----------
    target : str
        A catalogue name or a design file.

    Returns
    -------
    dict
        Metric name -> unit (``"1"``: dimensionless).  The errors and distances in y carry
        the output's unit, ``peak_u`` the input's, ``peak_v`` that of v = u^(m) (the
        controller FMU's ``v``), ``saturated_time`` s, the fractions and the parameter
        errors 1.
    """
    ex = example_of(target)
    ph = getattr(ex, "physical", None)
    yu = getattr(ph, "output_unit", "1") or "1"
    uu = getattr(ph, "input_unit", "1") or "1"
    vu = derivative_unit(uu, int(getattr(ex.plant, "m", 0)))
    return {"rms_e": yu, "max_e": yu, "peak_u": uu, "peak_v": vu, "saturated_time": "s", "saturated_fraction": "1",
            "theta_error_final": "1", "sf_distance_y": yu, "sf_distance_theta": "1", "rms_e_sf": yu,
            "rms_e_excess": yu, "sf_rms_distance_y": yu}


def metric_label(metric, unit):
    """The colour-bar label: the metric's name, what it is, and its unit in brackets."""
    desc = _DESCRIPTIONS.get(metric)
    return f"{metric}: {desc} [{unit}]" if desc else f"{metric} [{unit}]"


def cell_category(row, metric, tol, max_saturated):
    """The pass/fail category of one run (a key of :data:`CATEGORIES`).

    ``failed run`` when it stopped early (status not ok; a run that failed before it measured
    anything is one, never ``diverged``), ``diverged`` when it ran to the
    end but diverged, ``pass`` when it meets the criterion (:func:`hgadapt.cosim.sweep._ok`),
    otherwise ``fail: saturation`` when v was saturated more than ``max_saturated`` of the
    time after the transient (or that fraction is unknown while the metric passes) and
    ``fail: tolerance`` when the metric exceeds ``tol`` (or is missing).
    """
    if row.get("status") != "ok":
        return "failed run"
    if diverged(row):
        return "diverged"
    if passes(row, metric, tol, max_saturated):
        return "pass"
    sat = number(row.get("saturated_fraction"))
    if sat > max_saturated or number(row.get(metric)) <= tol:
        return "fail: saturation"
    return "fail: tolerance"


def _word(value):
    """An axis value as it reads in a file name: ``0.001`` -> ``0p001``, ``-0.5`` -> ``m0p5``."""
    try:
        text = f"{float(value):g}"
    except (TypeError, ValueError):
        text = str(value)
    text = text.replace("+", "").replace(".", "p").replace("-", "m")
    return re.sub(r"[^0-9A-Za-z_]+", "_", text)


def group_tag(key):
    """The file-name part of a group: the method, then ``<axis>_<value>`` for the other axes.

    Parameters
    ----------
    key : sequence of (str, value)
        The group's axes, as :func:`hgadapt.cosim.sweep._group_key` (``method``,
        ``noise``, ``delay``, ``y0``, ``param_<name>``) or without ``noise``.

    Returns
    -------
    str
        E.g. ``forward_euler_noise_0p001_delay_0_y0_0`` or ``zoh_delay_1_y0_m0p5_theta_1p2``.
    """
    parts = []
    for name, value in key:
        if name == "method":
            parts.append(re.sub(r"[^0-9A-Za-z_]+", "_", str(value)))
        else:
            word = name[len("param_"):] if name.startswith("param_") else name
            parts.append(f"{re.sub(r'[^0-9A-Za-z_]+', '_', word)}_{_word(value)}")
    return "_".join(parts)


def _group_label(key):
    """A group as a title reads it: ``forward_euler, noise 0.001, delay 0, y0 0``."""
    out = []
    for name, value in key:
        try:
            text = f"{float(value):g}"
        except (TypeError, ValueError):
            text = str(value)
        out.append(text if name == "method" else f"{name[6:] if name.startswith('param_') else name} {text}")
    return ", ".join(out)


def format_value(v, digits=3):
    """A cell's value in ``digits`` significant digits, short: ``0.0123``, ``1.2e-5``, ``4.56``."""
    if v is None or not math.isfinite(v):
        return ""
    if v == 0:
        return "0"
    if 1e-3 <= abs(v) < 1e4:
        return f"{v:.{digits}g}"
    mant, exp = f"{v:.{digits - 1}e}".split("e")
    mant = mant.rstrip("0").rstrip(".") if "." in mant else mant
    return f"{mant}e{int(exp)}"


def log_ticks(lo, hi, at_least=3):
    """Colour-bar ticks for a log scale over [lo, hi]: at least ``at_least`` of them, all labelled.

    Decades first; when the range holds fewer than ``at_least`` of them, 1, 2, 5 times a
    power of ten, then every integer multiple (the minor ticks, labelled), then values of
    2, 3 or 4 significant digits in steps of 5, 2, 1 in the last digit (so a range under
    a decade still reads); for a range too narrow even for that, ``at_least`` ticks
    geometrically spaced from lo to hi.
    """
    if not (lo > 0 and hi >= lo):
        return []
    inside = lambda t: lo * (1 - 1e-9) <= t <= hi * (1 + 1e-9)  # noqa: E731
    k0, k1 = math.floor(math.log10(lo)), math.floor(math.log10(hi))
    for subs in ((1,), (1, 2, 5), tuple(range(1, 10))):
        ticks = sorted({float(f"{m * 10.0 ** k:.12g}") for k in range(k0 - 1, k1 + 2) for m in subs})
        ticks = [t for t in ticks if inside(t)]
        if len(ticks) >= at_least:
            return ticks
    for digits in (2, 3, 4):
        for step in (5, 2, 1):
            ticks = set()
            for k in range(k0, k1 + 1):                 # within each decade, a step in the last digit
                unit = step * 10.0 ** (k - digits + 1)
                a, b = max(lo, 10.0 ** k), min(hi, 10.0 ** (k + 1))
                ticks |= {float(f"{n * unit:.12g}") for n in range(math.ceil(a / unit - 1e-9),
                                                                     math.floor(b / unit + 1e-9) + 1)}
            ticks = sorted(t for t in ticks if inside(t))
            if len(ticks) >= at_least:
                return ticks
    if hi == lo:
        return [lo]
    return [lo * (hi / lo) ** (i / (at_least - 1)) for i in range(at_least)]


class _Grid:
    """The cells of one group: epsilon across, T (or alpha) up, one row per cell."""

    def __init__(self, rows, spec):
        import numpy as np
        self.use_alpha = spec.T is None
        self.ycol = "alpha" if self.use_alpha else "T"
        coord = lambda v: float(f"{number(v):.6g}")  # noqa: E731  (alpha = T / eps carries rounding)
        self.eps = sorted({coord(r["epsilon"]) for r in rows})
        self.ys = sorted({coord(r[self.ycol]) for r in rows})
        self.cells = {}
        for r in rows:
            self.cells[(self.ys.index(coord(r[self.ycol])), self.eps.index(coord(r["epsilon"])))] = r
        self.shape = (len(self.ys), len(self.eps))
        self.xe, self.ye = _edges(self.eps), _edges(self.ys)
        self.passed = np.zeros(self.shape, dtype=bool)
        self.diverged = np.zeros(self.shape, dtype=bool)
        for (i, j), r in self.cells.items():
            self.passed[i, j] = passes(r, spec.metric, spec.tolerance, spec.max_saturated)
            self.diverged[i, j] = diverged(r)

    def values(self, metric):
        import numpy as np
        Z = np.full(self.shape, np.nan)
        for (i, j), r in self.cells.items():
            Z[i, j] = number(r.get(metric))
        return Z

    def annotate(self):
        return self.shape[1] <= MAX_ANNOTATED[0] and self.shape[0] <= MAX_ANNOTATED[1]


def _edges(v):
    """Cell edges for log-spaced centres ``v`` (midpoints in log, the ends mirrored)."""
    import numpy as np
    v = np.asarray(v, dtype=float)
    if v.size == 1:
        return np.array([v[0] / 1.5, v[0] * 1.5])
    lv = np.log(v)
    mid = 0.5 * (lv[1:] + lv[:-1])
    return np.exp(np.concatenate([[lv[0] - (mid[0] - lv[0])], mid, [lv[-1] + (lv[-1] - mid[-1])]]))


def pass_boundary(passed, xe, ye):
    """The outline of the passing cells: every cell edge between a passing and a non-passing cell.

    Parameters
    ----------
    passed : (rows, columns) bool array
        Row i spans ``ye[i] .. ye[i + 1]``, column j ``xe[j] .. xe[j + 1]``.
    xe, ye : sequences of float
        Cell edges (columns + 1 and rows + 1 of them).

    Returns
    -------
    list of ((x0, y0), (x1, y1))
        One segment per edge; outside the grid counts as not passing, so the outline is
        closed.  Each T row's epsilon window [eps_min, eps_max] lies between its vertical
        segments.
    """
    segs = []
    nr, nc = len(passed), len(passed[0]) if len(passed) else 0

    def at(i, j):
        return 0 <= i < nr and 0 <= j < nc and bool(passed[i][j])

    for i in range(nr):
        for j in range(nc + 1):                 # vertical edge left of column j
            if at(i, j - 1) != at(i, j):
                segs.append(((float(xe[j]), float(ye[i])), (float(xe[j]), float(ye[i + 1]))))
    for i in range(nr + 1):
        for j in range(nc):                     # horizontal edge below row i
            if at(i - 1, j) != at(i, j):
                segs.append(((float(xe[j]), float(ye[i])), (float(xe[j + 1]), float(ye[i]))))
    return segs


def _text_colour(rgba):
    """Black or white, whichever reads on a cell of colour ``rgba`` (by its relative luminance)."""
    r, g, b = rgba[:3]
    return "black" if 0.2126 * r + 0.7152 * g + 0.0722 * b > 0.45 else "white"


def _frame(fig, grid, spec, alpha_star, key=(), edges=None):
    """The cell axes and the legend axes below them; the outline, the forward-Euler line and (with
    ``edges``, T or alpha -> epsilon) the predicted upper edge of epsilon drawn.

    Returns (ax, legend_ax, handles).
    """
    import matplotlib.patheffects as pe
    import numpy as np
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D

    gs = fig.add_gridspec(2, 1, height_ratios=[fig.get_figheight() - 0.9, 0.9])
    ax = fig.add_subplot(gs[0])
    ax.set_gid("map")
    lax = fig.add_subplot(gs[1])
    lax.set_gid("legend")
    lax.axis("off")
    xe, ye = grid.xe, grid.ye
    halo_w = [pe.withStroke(linewidth=4.5, foreground="white")]
    outline = LineCollection(pass_boundary(grid.passed, xe, ye), colors="black", linewidths=2.2, zorder=4,
                             path_effects=halo_w, capstyle="projecting")
    outline.set_gid("pass_boundary")
    ax.add_collection(outline)
    halo_k = [pe.withStroke(linewidth=3.5, foreground="black")]
    xx = np.geomspace(xe[0], xe[-1], 50)
    if grid.use_alpha:
        fe, = ax.plot([xe[0], xe[-1]], [alpha_star, alpha_star], color="white", ls="--", lw=1.8, zorder=5,
                      path_effects=halo_k)
        fe_text = f"forward-Euler limit alpha* = {alpha_star:.3g}"
    else:
        fe, = ax.plot(xx, alpha_star * xx, color="white", ls="--", lw=1.8, zorder=5, path_effects=halo_k)
        fe_text = f"forward-Euler limit T = {alpha_star:.3g} epsilon"
    fe.set_gid("forward_euler_limit")
    low, high = (alpha_star, alpha_star) if grid.use_alpha else (alpha_star * xe[0], alpha_star * xe[-1])
    if high < ye[0] or low > ye[-1]:
        fe_text += " (outside the grid)"
    method = dict(key).get("method")
    if method is not None and method != "forward_euler":
        fe_text += f" (for comparison: not {method}'s)"
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlim(xe[0], xe[-1])
    ax.set_ylim(ye[0], ye[-1])
    ax.set_xlabel("epsilon (s)")
    ax.set_ylabel("alpha = T / epsilon" if grid.use_alpha else "T (s)")
    # The grid values as ticks (where they fit): the window reads off directly.
    if len(grid.eps) <= MAX_ANNOTATED[0]:
        ax.set_xticks(grid.eps, [f"{v:.3g}" for v in grid.eps], minor=False)
        ax.set_xticks([], minor=True)
        if len(grid.eps) > 6:
            ax.tick_params(axis="x", labelrotation=45)
    if len(grid.ys) <= MAX_ANNOTATED[1]:
        ax.set_yticks(grid.ys, [f"{v:.3g}" for v in grid.ys], minor=False)
        ax.set_yticks([], minor=True)
    ax.tick_params(labelsize=8)
    handles = [Line2D([], [], color="black", lw=2.2, path_effects=halo_w, label="outline of the cells that pass"),
               Line2D([], [], color="white", ls="--", lw=1.8, path_effects=halo_k, label=fe_text)]
    # The predicted upper edge of each row, drawn across the row's cells as a staircase.
    rows = [(i, _near(edges, v)) for i, v in enumerate(grid.ys)]
    xs, ys = [], []
    for i, e in rows:
        if e is None:
            continue
        xs += [e, e]
        ys += [ye[i], ye[i + 1]]
    if xs:
        halo_edge = [pe.withStroke(linewidth=4.0, foreground="white")]
        edge, = ax.plot(xs, ys, color="#AD1457", ls="-.", lw=2.0, zorder=5, path_effects=halo_edge)
        edge.set_gid("upper_edge")
        text = "predicted upper edge of epsilon (necessary)"
        if all(x > xe[-1] for x in xs):
            text += f": beyond the grid, from {min(xs):.3g}"
        handles.append(Line2D([], [], color="#AD1457", ls="-.", lw=2.0, path_effects=halo_edge, label=text))
    return ax, lax, handles


def _title(what, key, spec):
    """What the map shows, for which group, and the criterion the outline encloses."""
    head = f"{what} ({_group_label(key)})" if key else what
    return (f"{head}\npass: not diverged, {spec.metric} <= {spec.tolerance:g}, "
            f"saturated_fraction <= {spec.max_saturated:g}")


def _legend(lax, handles, ncol):
    """The legend in its own axes below the map (outside the cells), left out of the layout engine.

    At most ``ncol`` columns, fewer (and then a smaller font) where the labels would not fit
    across the figure: no entry is cut at the figure's edge.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.transforms import blended_transform_factory

    fig = lax.figure
    # centred on the figure (the layout moves the axes right of the tick labels), in the legend axes' height
    anchor = dict(bbox_to_anchor=(0.5, 0.5), bbox_transform=blended_transform_factory(fig.transFigure, lax.transAxes))
    canvas = fig.canvas if hasattr(fig.canvas, "get_renderer") else FigureCanvasAgg(fig)
    renderer = canvas.get_renderer()
    width = fig.bbox.width
    leg = None
    for cols, size in [(c, 8) for c in range(ncol, 0, -1)] + [(1, 7), (1, 6)]:
        if leg is not None:
            leg.remove()
        leg = lax.legend(handles=handles, loc="center", ncol=cols, fontsize=size, frameon=False, handlelength=2.2,
                         **anchor)
        leg.set_in_layout(False)
        if leg.get_window_extent(renderer).width <= 0.98 * width:
            break
    return leg


def _figsize(grid):
    nr, nc = grid.shape
    if not grid.annotate():
        return 7.4, 6.0
    return min(11.0, max(7.4, 3.4 + 0.62 * nc)), min(9.5, max(5.6, 2.4 + 0.42 * nr))


def metric_map(rows, spec, metric, alpha_star, key=(), unit=None, edges=None):
    """The map of one metric over one group's (epsilon, T) grid, as a Figure (not saved).

    Parameters
    ----------
    rows : list of dict
        The runs of one group (parsed ``runs.csv`` rows).
    spec : SweepSpec
        The sweep (sampling axis, criterion: ``metric``, ``tolerance``, ``max_saturated``).
    metric : str
        The metric the cells show.
    alpha_star : float
        The forward-Euler limit of T / epsilon.
    key : sequence of (str, value)
        The group (for the title).
    unit : str, optional
        The metric's unit; default from :func:`metric_units` of ``spec.target``.
    edges : dict, optional
        T (or alpha) -> the predicted upper edge of epsilon (summary.json's ``upper_edge``), drawn.

    Returns
    -------
    matplotlib.figure.Figure
        Log colour scale over the finite positive values of runs that did not diverge (at
        least three labelled ticks, see :func:`log_ticks`); diverged cells grey and marked
        x; cell values written (:func:`format_value`, black or white on the cell colour)
        on grids up to :data:`MAX_ANNOTATED`; the outline of the passing cells
        (:func:`pass_boundary`), the forward-Euler limit, and the legend below the axes.
    """
    import matplotlib
    import numpy as np
    from matplotlib.colors import LogNorm
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.ticker import FixedLocator, NullLocator

    if unit is None:
        unit = metric_units(spec.target).get(metric, "1")
    grid = _Grid(rows, spec)
    fig = Figure(figsize=_figsize(grid), layout="constrained")
    ax, lax, handles = _frame(fig, grid, spec, alpha_star, key, edges)
    Z = grid.values(metric)
    shown = np.where(grid.diverged | ~(Z > 0), np.nan, Z)
    finite = shown[np.isfinite(shown)]
    cmap = matplotlib.colormaps["viridis"].with_extremes(bad="0.82")
    norm = None
    if finite.size:
        lo, hi = float(finite.min()), float(finite.max())
        if lo == hi:
            lo, hi = lo / 1.5, hi * 1.5
        norm = LogNorm(vmin=lo, vmax=hi)
    mesh = ax.pcolormesh(grid.xe, grid.ye, np.ma.masked_invalid(shown), norm=norm, cmap=cmap, shading="flat")
    cbar = fig.colorbar(mesh, ax=ax, pad=0.02)
    cbar.set_label(metric_label(metric, unit), fontsize=9)
    if norm is not None:
        ticks = log_ticks(norm.vmin, norm.vmax)
        cbar.ax.yaxis.set_major_locator(FixedLocator(ticks))
        cbar.ax.yaxis.set_minor_locator(NullLocator())
        for digits in range(3, 9):           # as many digits as the labels need to differ
            labels = [format_value(t, digits) for t in ticks]
            if len(set(labels)) == len(labels):
                break
        cbar.ax.set_yticks(ticks, labels)
    cbar.ax.tick_params(labelsize=8)
    digits = 3 if grid.shape[1] <= 6 else 2
    n_div = 0
    for (i, j), r in sorted(grid.cells.items()):
        x, y = float(np.sqrt(grid.xe[j] * grid.xe[j + 1])), float(np.sqrt(grid.ye[i] * grid.ye[i + 1]))
        if grid.diverged[i, j]:
            n_div += 1
            ax.plot([x], [y], "x", color="#B00020", ms=8, mew=2, zorder=3, gid="diverged")
            continue
        v = Z[i, j]
        if grid.annotate() and math.isfinite(v):
            colour = _text_colour(cmap(norm(v)) if norm is not None and v > 0 else cmap.get_bad())
            ax.text(x, y, format_value(float(v), digits), ha="center", va="center", fontsize=7 if digits == 2 else 8,
                    color=colour, zorder=6, gid="cell_value")
    if n_div:
        handles.append(Line2D([], [], ls="", marker="x", color="#B00020", ms=8, mew=2, label="diverged"))
    _legend(lax, handles, ncol=min(len(handles), 3))
    ax.set_title(_title(metric, key, spec), fontsize=9)
    return fig


def pass_fail_map(rows, spec, alpha_star, key=(), edges=None):
    """The pass/fail map of one group's grid, as a Figure (not saved).

    Each cell coloured by :func:`cell_category` (missing runs white), its code written in it
    on grids up to :data:`MAX_ANNOTATED`; the outline of the passing cells and the
    forward-Euler limit as on :func:`metric_map`; a categorical legend below the axes.
    """
    import numpy as np
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    grid = _Grid(rows, spec)
    fig = Figure(figsize=_figsize(grid), layout="constrained")
    ax, lax, handles = _frame(fig, grid, spec, alpha_star, key, edges)
    names = list(CATEGORIES)
    codes = np.full(grid.shape, np.nan)
    for (i, j), r in grid.cells.items():
        codes[i, j] = names.index(cell_category(r, spec.metric, spec.tolerance, spec.max_saturated))
    cmap = ListedColormap([CATEGORIES[c][0] for c in names]).with_extremes(bad="white")
    norm = BoundaryNorm(np.arange(len(names) + 1) - 0.5, len(names))
    mesh = ax.pcolormesh(grid.xe, grid.ye, np.ma.masked_invalid(codes), cmap=cmap, norm=norm, shading="flat",
                         edgecolors="white", linewidth=0.5)
    mesh.set_gid("categories")
    if grid.annotate():
        for (i, j), r in sorted(grid.cells.items()):
            c = names[int(codes[i, j])]
            x, y = float(np.sqrt(grid.xe[j] * grid.xe[j + 1])), float(np.sqrt(grid.ye[i] * grid.ye[i + 1]))
            ax.text(x, y, CATEGORIES[c][1], ha="center", va="center", fontsize=8, zorder=6, gid="cell_category",
                    color=_text_colour(cmap(norm(names.index(c)))))
    present = {names[int(c)] for c in codes[np.isfinite(codes)]}
    cats = [Patch(facecolor=CATEGORIES[c][0], edgecolor="none",
                  label=f"{c} ({CATEGORIES[c][1]})" + ("" if c in present else ": none")) for c in names]
    _legend(lax, cats + handles, ncol=3)
    ax.set_title(_title("pass / fail", key, spec), fontsize=9)
    return fig


def _groups(rows, spec):
    names = sorted(spec.params)
    groups = {}
    for r in rows:
        groups.setdefault(group_key(r, names), []).append(r)
    return sorted(groups.items(), key=lambda kv: str(kv[0]))


def _save(fig, path, dpi=110):
    from .._files import atomic_path
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi)
    return path


def upper_edges(summary):
    """summary.json's predicted upper edges as {group without noise: {T or alpha: epsilon}}."""
    out = {}
    for item in ((summary or {}).get("predicted") or {}).get("upper_edge") or []:
        (s, *_), = [tuple(item["sampling"].values())]
        out.setdefault(tuple(sorted(item["group"].items())), {})[float(s)] = item.get("edge")
    return out


def _near(table, value):
    """table[value] for a float key equal to ``value`` to 6 significant digits (as the grid rounds them)."""
    for k, v in (table or {}).items():
        if abs(k - float(value)) <= 5e-6 * max(abs(k), abs(float(value))):
            return v
    return None


def _edges_of(edges, key):
    return (edges or {}).get(tuple(sorted((k, v) for k, v in key if k != "noise")))


def heatmaps(rows, spec, out, alpha_star, metrics=HEATMAP_METRICS, edges=None):
    """Save one :func:`metric_map` per metric and group into ``out``; returns the paths.

    Files ``heatmap_<metric>_<group>.png`` (see the module docstring); none for a metric
    that no run of the group has a finite value of.
    """
    units = metric_units(spec.target)
    paths = []
    for key, rs in _groups(rows, spec):
        tag = group_tag(key)
        for metric in metrics:
            if not any(math.isfinite(number(r.get(metric))) for r in rs):
                continue        # nothing to draw (the benchmark metrics of a third-party plant)
            fig = metric_map(rs, spec, metric, alpha_star, key=key, unit=units.get(metric, "1"),
                             edges=_edges_of(edges, key))
            paths.append(_save(fig, os.path.join(out, f"heatmap_{metric}_{tag}.png")))
    return paths


def pass_fail_maps(rows, spec, out, alpha_star, edges=None):
    """Save one :func:`pass_fail_map` per group into ``out`` (``pass_fail_<group>.png``); returns the paths."""
    paths = []
    for key, rs in _groups(rows, spec):
        fig = pass_fail_map(rs, spec, alpha_star, key=key, edges=_edges_of(edges, key))
        paths.append(_save(fig, os.path.join(out, f"pass_fail_{group_tag(key)}.png")))
    return paths


def error_vs_epsilon_figure(key, items, spec, n, col="T", edges=None):
    """The error against epsilon of one group of the axes other than noise, as a Figure (not saved).

    Parameters
    ----------
    key : sequence of (str, value)
        The group (without noise).
    items : list of (float, list of dict)
        (T or alpha, the rows of that panel), one panel each.
    spec : SweepSpec
    n : int
        The plant's relative degree (the bound's eps^(n-1)).
    col : {"T", "alpha"}
    edges : dict, optional
        T (or alpha) -> the predicted upper edge of epsilon, drawn as a vertical line.

    Returns
    -------
    matplotlib.figure.Figure
        One panel per T (or alpha): the metric (:func:`hgadapt.cosim.sweep._shown`) against
        epsilon, log-log, one curve per noise level; the bound c0 + c1 eps + c2 noise /
        eps^(n-1) fitted over the panel (dotted) and eps* per noise level (dashed).
    """
    import numpy as np
    from matplotlib.figure import Figure

    from .. import limits as L
    metric = shown_metric(spec.metric)
    items = sorted(items, key=lambda it: it[0])
    k = len(items)
    cols = min(k, 3)
    nrows = (k + cols - 1) // cols
    width, height = max(7.0, 4.2 * cols), 3.6 * nrows + 0.6
    fig = Figure(figsize=(width, height))
    # Fixed margins (inches), not the constrained layout, which costs a second of drawing for this figure.
    fig.subplots_adjust(left=1.1 / width, right=1 - 0.15 / width, bottom=0.55 / height, top=1 - 0.75 / height,
                        wspace=0.55, hspace=0.42)
    axs = fig.subplots(nrows, cols, squeeze=False)
    unit = metric_units(spec.target).get(metric, "1")
    for ax in axs.ravel()[k:]:
        ax.axis("off")
    for ax, (s, rs) in zip(axs.ravel(), items):
        eps, levels, val, fit, stars, inside, slope = panel_measure(rs, metric, n)
        ee = np.geomspace(eps[0], eps[-1], 100) if eps else []
        positive = False
        for nz in levels:
            ys = np.array([np.nan if val.get((nz, e)) is None else val[(nz, e)] for e in eps], dtype=float)
            positive = positive or bool(np.any(np.isfinite(ys) & (ys > 0)))
            line, = ax.plot(eps, ys, "o-", ms=4, lw=1, label=f"noise {nz:g}")
            if fit:
                ax.plot(ee, L.bound(ee, nz, n, fit["c1"], fit["c2"], fit["c0"]), ":", color=line.get_color())
            st = stars.get(f"{nz:.6g}")
            if st:
                ax.axvline(st, color=line.get_color(), ls="--", lw=0.8)
        edge = _near(edges, s)
        if edge is not None and eps and edge <= 10 * eps[-1]:
            ax.axvline(edge, color="#AD1457", ls="-.", lw=1.2, label=f"predicted upper edge {edge:.3g}",
                       gid="upper_edge")
        left_out = sum(1 for r in rs if not measured(r))
        if positive:                  # a log axis needs a positive value (all runs may have failed)
            ax.set_xscale("log")
            ax.set_yscale("log")
        elif not levels:
            ax.text(0.5, 0.5, f"no run measured anything ({left_out} failed)", ha="center", va="center",
                    transform=ax.transAxes)
        else:
            ax.text(0.5, 0.5, f"no positive {metric} to show", ha="center", va="center", transform=ax.transAxes)
        ax.set_xlabel("epsilon (s)")
        ax.set_ylabel(f"{metric} [{unit}]")
        t = f"{col} = {s:g}"
        if left_out:
            t += f"; {left_out} failed run{'s' if left_out > 1 else ''} left out"
        if slope is not None:
            t += f"; eps* slope {slope:.2f} (1/n = {1 / n:.2f})"
        ax.set_title(t, fontsize=8)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.suptitle(f"{metric} against epsilon ({_group_label(key)})\ndotted: fitted c0 + c1 eps + c2 noise/eps^(n-1); "
                 "dashed: eps* per noise level", fontsize=9)
    return fig


def error_vs_epsilon(rows, spec, out, summary=None):
    """Save one :func:`error_vs_epsilon_figure` per group of the axes other than noise; returns the paths.

    Files ``error_vs_eps_<metric>_<group>.png``, written atomically.
    """
    n = example_of(spec.target).plant.n
    metric = shown_metric(spec.metric)
    col, by_panel = panels(rows, spec)
    groups = {}
    for (key, s), rs in by_panel.items():
        groups.setdefault(key, []).append((s, rs))
    paths = []
    edges = upper_edges(summary)
    for key, items in sorted(groups.items(), key=lambda kv: str(kv[0])):
        fig = error_vs_epsilon_figure(key, items, spec, n, col, edges=(edges or {}).get(tuple(sorted(key))))
        paths.append(_save(fig, os.path.join(out, f"error_vs_eps_{metric}_{group_tag(key)}.png"), dpi=100))
    return paths


def write_figures(rows, spec, out, summary):
    """Every figure of a sweep into ``out``: metric maps, pass/fail maps, error against epsilon.

    Returns
    -------
    list of str
        The paths written, in that order (empty without rows).
    """
    if not rows:
        return []
    alpha_star = summary["forward_euler_alpha_star"]
    edges = upper_edges(summary)
    return (heatmaps(rows, spec, out, alpha_star, edges=edges) + pass_fail_maps(rows, spec, out, alpha_star, edges)
            + error_vs_epsilon(rows, spec, out, summary))
