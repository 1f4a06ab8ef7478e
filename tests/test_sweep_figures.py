"""The sweep's figures, on hand-made rows: the pass outline, units, ticks, cell values, legend, names, categories."""

import math
import os

import numpy as np
import pytest

from conftest import assert_picture
from hgadapt.cosim import sweep_figures as F
from hgadapt.cosim.sweep import SweepSpec
from hgadapt.cosim.verdicts import passes

EPS = [0.01, 0.02, 0.04]
TS = [1e-4, 1e-3, 1e-2]
ALPHA_STAR = 1 / 3


def row(eps, T, rms_e=1e-3, sat=0.0, diverged=False, status="ok", noise=0.0, delay=0, y0=0.0, **extra):
    """A parsed runs.csv row (the format sweep() returns), with the metrics the figures read.

    A failed run measured nothing (``diverged`` None) unless ``diverged`` says it blew up midway."""
    failed = status != "ok"
    r = {"run_id": f"{eps}_{T}_{noise}", "epsilon": eps, "T": T, "alpha": T / eps, "method": "forward_euler",
         "noise": noise, "delay": delay, "y0": y0, "status": status, "error": "stopped" if failed else "",
         "diverged": diverged if (diverged or not failed) else None, "rms_e": None if failed else rms_e, "max_e": None if failed else 3 * rms_e,
         "peak_u": None if failed else 1.5, "peak_v": None if failed else 4.0,
         "saturated_fraction": None if failed else sat, "sf_distance_y": None if failed else 2 * rms_e,
         "sf_rms_distance_y": None if failed else rms_e / 2, "wall_s": 0.1}
    r.update(extra)
    return r


def spec(**kw):
    args = dict(target="example3", epsilon=EPS, T=TS, metric="rms_e", tolerance=0.01, max_saturated=0.01)
    args.update(kw)
    return SweepSpec(**args)


# Rows i = T index (up), columns j = epsilon index (right).  P: passes; the others fail each in its own way.
PATTERN = [["tol", "P", "P"],
           ["sat", "div", "P"],
           ["P", "failed", "tol"]]


def pattern_rows():
    make = {"P": dict(rms_e=2e-3), "tol": dict(rms_e=0.05), "sat": dict(rms_e=2e-3, sat=0.2),
            "div": dict(rms_e=0.3, diverged=True), "failed": dict(status="failed")}
    return [row(EPS[j], TS[i], **make[PATTERN[i][j]]) for i in range(3) for j in range(3)]


def by_gid(fig, gid):
    return [a for ax in fig.axes for a in ax.get_children() if a.get_gid() == gid]


def the_ax(fig, gid="map"):
    (ax,) = [a for a in fig.axes if a.get_gid() == gid]
    return ax


def test_the_outline_is_exactly_the_edges_between_passing_and_other_cells():
    rows, s = pattern_rows(), spec()
    assert [[passes(r, "rms_e", 0.01, 0.01) for r in rows[3 * i:3 * i + 3]] for i in range(3)] == \
        [[c == "P" for c in line] for line in PATTERN]
    xe, ye = F._edges(EPS), F._edges(TS)
    # By hand: vertical edges (row i, at xe[j]) and horizontal ones (at ye[i], column j); outside counts as failing.
    vertical = {(0, 1), (0, 3), (1, 2), (1, 3), (2, 0), (2, 1)}
    horizontal = {(0, 1), (0, 2), (1, 1), (2, 0), (2, 2), (3, 0)}
    for fig in (F.metric_map(rows, s, "rms_e", ALPHA_STAR, unit="1"), F.pass_fail_map(rows, s, ALPHA_STAR)):
        (outline,) = by_gid(fig, "pass_boundary")
        got_v, got_h = set(), set()
        for (x0, y0), (x1, y1) in outline.get_segments():
            if x0 == x1:
                j, i = int(np.argmin(abs(xe - x0))), int(np.argmin(abs(ye - min(y0, y1))))
                assert x0 == pytest.approx(xe[j]) and sorted([y0, y1]) == pytest.approx([ye[i], ye[i + 1]])
                got_v.add((i, j))
            else:
                assert y0 == y1
                i, j = int(np.argmin(abs(ye - y0))), int(np.argmin(abs(xe - min(x0, x1))))
                assert y0 == pytest.approx(ye[i]) and sorted([x0, x1]) == pytest.approx([xe[j], xe[j + 1]])
                got_h.add((i, j))
        assert len(outline.get_segments()) == len(vertical) + len(horizontal)
        assert got_v == vertical and got_h == horizontal


def test_no_cell_passes_no_outline_and_the_forward_euler_line_stays():
    rows = [row(e, T, rms_e=1.0) for e in EPS for T in TS]
    fig = F.metric_map(rows, spec(), "rms_e", ALPHA_STAR, unit="1")
    (outline,) = by_gid(fig, "pass_boundary")
    assert len(outline.get_segments()) == 0
    (fe,) = by_gid(fig, "forward_euler_limit")
    x, y = fe.get_data()
    assert np.allclose(y, ALPHA_STAR * np.asarray(x))


def test_with_alpha_the_forward_euler_limit_is_the_line_alpha_star():
    alphas = [0.1, 0.3, 1.0]
    rows = [row(e, a * e, rms_e=1e-3) for e in EPS for a in alphas]
    fig = F.pass_fail_map(rows, spec(T=None, alpha=alphas), ALPHA_STAR)
    (fe,) = by_gid(fig, "forward_euler_limit")
    assert np.allclose(fe.get_data()[1], ALPHA_STAR)
    assert the_ax(fig).get_ylabel() == "alpha = T / epsilon"
    labels = [t.get_text() for t in the_ax(fig, "legend").get_legend().get_texts()]
    assert "forward-Euler limit alpha* = 0.333" in labels
    below = [row(e, a * e) for e in EPS for a in (0.05, 0.1)]
    fig = F.metric_map(below, spec(T=None, alpha=[0.05, 0.1]), "rms_e", ALPHA_STAR, unit="1")
    labels = [t.get_text() for t in the_ax(fig, "legend").get_legend().get_texts()]
    assert "forward-Euler limit alpha* = 0.333 (outside the grid)" in labels


def test_units_come_from_the_plant():
    u1 = F.metric_units("example1")                   # the physical model: output rad, input N.m, m = 0
    assert (u1["rms_e"], u1["max_e"], u1["sf_distance_y"], u1["sf_rms_distance_y"]) == ("rad",) * 4
    assert (u1["peak_u"], u1["peak_v"], u1["saturated_fraction"], u1["saturated_time"]) == ("N.m", "N.m", "1", "s")
    u3 = F.metric_units("example3")                   # dimensionless, one input integrator: v = u'
    assert u3["rms_e"] == "1" and u3["peak_v"] == "1/s"
    rows = [row(e, T, rms_e=1e-3 * (1 + i)) for i, (e, T) in enumerate((e, T) for e in EPS for T in TS)]
    for metric, unit in (("rms_e", "[rad]"), ("peak_u", "[N.m]")):
        fig = F.metric_map(rows, spec(target="example1"), metric, ALPHA_STAR)
        (mesh,) = [c for c in the_ax(fig).collections if getattr(c, "colorbar", None) is not None]
        label = mesh.colorbar.ax.get_ylabel()
        assert metric in label and unit in label


def labelled_ticks(fig):
    fig.canvas.draw()
    (mesh,) = [c for c in the_ax(fig).collections if getattr(c, "colorbar", None) is not None]
    cb = mesh.colorbar
    lo, hi = cb.norm.vmin, cb.norm.vmax
    return [(t.get_position()[1], t.get_text()) for t in cb.ax.yaxis.get_ticklabels()
            if t.get_text() and lo * (1 - 1e-9) <= t.get_position()[1] <= hi * (1 + 1e-9)]


@pytest.mark.parametrize("lo, hi", [(2.1e-3, 3.4e-3), (1.2e-3, 9.5e-3), (3.68e-3, 3.81e-3), (4.0e-3, 4.0001e-3),
                                    (1e-4, 0.3)])
def test_a_log_colour_bar_has_at_least_three_labelled_ticks(lo, hi):
    values = np.geomspace(lo, hi, 9)
    rows = [row(EPS[k % 3], TS[k // 3], rms_e=float(values[k])) for k in range(9)]
    ticks = labelled_ticks(F.metric_map(rows, spec(), "rms_e", ALPHA_STAR, unit="1"))
    assert len(ticks) >= 3, ticks
    assert len({text for _, text in ticks}) == len(ticks)        # distinct labels


def test_cells_carry_their_values_readable_on_their_colour():
    values = [[0.0123, 0.5, 1.234e-5], [2.0, 7.77e-4, 0.0456], [1e-3, 0.333, 12.5]]
    want = [["0.0123", "0.5", "1.23e-5"], ["2", "7.77e-4", "0.0456"], ["0.001", "0.333", "12.5"]]
    rows = [row(EPS[j], TS[i], rms_e=values[i][j]) for i in range(3) for j in range(3)]
    rows[4]["diverged"] = True                          # the middle cell: diverged, marked x, no value
    fig = F.metric_map(rows, spec(), "rms_e", ALPHA_STAR, unit="1")
    xe, ye = F._edges(EPS), F._edges(TS)
    got = {}
    for t in by_gid(fig, "cell_value"):
        x, y = t.get_position()
        j, i = int(np.searchsorted(xe, x)) - 1, int(np.searchsorted(ye, y)) - 1
        got[(i, j)] = t
    assert {k: t.get_text() for k, t in got.items()} == {(i, j): want[i][j] for i in range(3) for j in range(3)
                                                        if (i, j) != (1, 1)}
    assert len(by_gid(fig, "diverged")) == 1
    assert got[(0, 2)].get_color() == "white"           # the smallest value: the darkest viridis
    assert got[(2, 2)].get_color() == "black"           # the largest: yellow


def test_a_dense_grid_is_not_annotated():
    eps = list(np.geomspace(1e-3, 0.2, 13))          # 13 columns: too dense to write in; 12 are written
    rows = [row(e, T, rms_e=1e-3 * (1 + k)) for k, e in enumerate(eps) for T in TS]
    s = spec(epsilon=eps)
    assert by_gid(F.metric_map(rows, s, "rms_e", ALPHA_STAR, unit="1"), "cell_value") == []
    assert by_gid(F.pass_fail_map(rows, s, ALPHA_STAR), "cell_category") == []
    few = [r for r in rows if r["epsilon"] in eps[:12]]
    assert len(by_gid(F.metric_map(few, spec(epsilon=eps[:12]), "rms_e", ALPHA_STAR, unit="1"), "cell_value")) \
        == len(few)


@pytest.mark.parametrize("kind", ["metric", "pass_fail"])
def test_the_legend_lies_outside_the_cells_and_inside_the_figure(kind):
    rows = pattern_rows()
    fig = (F.metric_map(rows, spec(), "rms_e", ALPHA_STAR, unit="1") if kind == "metric"
           else F.pass_fail_map(rows, spec(), ALPHA_STAR))
    fig.canvas.draw()
    legend = the_ax(fig, "legend").get_legend()
    assert legend is not None and the_ax(fig).get_legend() is None
    box, data = legend.get_window_extent(), the_ax(fig).get_window_extent()
    assert not box.overlaps(data), (box, data)
    assert fig.bbox.x0 <= box.x0 and box.x1 <= fig.bbox.x1 and fig.bbox.y0 <= box.y0   # not cut off
    labels = [t.get_text() for t in legend.get_texts()]
    assert any("outline" in t for t in labels) and any("forward-Euler" in t for t in labels)
    if kind == "pass_fail":
        assert all(any(t.startswith(c) for t in labels) for c in F.CATEGORIES)


def test_pass_fail_categories_follow_the_criterion():
    rows, s = pattern_rows(), spec()
    names = {"P": "pass", "tol": "fail: tolerance", "sat": "fail: saturation", "div": "diverged",
             "failed": "failed run"}
    for k, r in enumerate(rows):
        cat = F.cell_category(r, s.metric, s.tolerance, s.max_saturated)
        assert cat == names[PATTERN[k // 3][k % 3]]
        assert (cat == "pass") == passes(r, s.metric, s.tolerance, s.max_saturated)
    # Saturated and above the tolerance: the saturation is named; an unknown saturation with a good metric too.
    assert F.cell_category(row(0.01, 1e-3, rms_e=0.5, sat=0.3), "rms_e", 0.01, 0.01) == "fail: saturation"
    assert F.cell_category(row(0.01, 1e-3, rms_e=1e-3, sat=None), "rms_e", 0.01, 0.01) == "fail: saturation"
    assert F.cell_category(row(0.01, 1e-3, sf_rms_distance_y=None), "sf_rms_distance_y", 0.01, 0.01) \
        == "fail: tolerance"                             # no benchmark: no run passes it
    fig = F.pass_fail_map(rows, s, ALPHA_STAR)
    (mesh,) = by_gid(fig, "categories")
    codes = np.asarray(mesh.get_array()).reshape(3, 3)
    order = list(F.CATEGORIES)
    assert [[order[int(c)] for c in line] for line in codes] == [[names[c] for c in line] for line in PATTERN]
    texts = sorted(t.get_text() for t in by_gid(fig, "cell_category"))
    assert texts == sorted(F.CATEGORIES[names[c]][1] for line in PATTERN for c in line)


def test_file_names_say_the_axes_in_words(tmp_path):
    rows = [row(e, T, noise=nz, y0=-0.5) for e in EPS for T in TS for nz in (0.0, 1e-3)]
    s = spec(noise=[0.0, 1e-3], y0=[-0.5])
    paths = F.heatmaps(rows, s, str(tmp_path), ALPHA_STAR, metrics=("rms_e",)) + \
        F.pass_fail_maps(rows, s, str(tmp_path), ALPHA_STAR)
    names = sorted(os.path.basename(p) for p in paths)
    assert names == ["heatmap_rms_e_forward_euler_noise_0_delay_0_y0_m0p5.png",
                     "heatmap_rms_e_forward_euler_noise_0p001_delay_0_y0_m0p5.png",
                     "pass_fail_forward_euler_noise_0_delay_0_y0_m0p5.png",
                     "pass_fail_forward_euler_noise_0p001_delay_0_y0_m0p5.png"]
    for p in paths:
        assert all(w in os.path.basename(p) for w in ("noise_", "delay_", "y0_"))
    assert_picture(paths[0])
    assert_picture(paths[-1])
    key = (("method", "zoh"), ("noise", 1e-5), ("delay", 1), ("y0", 0.25), ("param_theta", 1.2))
    assert F.group_tag(key) == "zoh_noise_1em05_delay_1_y0_0p25_theta_1p2"
    assert sorted(os.listdir(tmp_path)) == names          # nothing left behind (the saves are atomic)


def test_error_vs_epsilon_is_saved_atomically(tmp_path, monkeypatch):
    import contextlib

    import hgadapt._files as files
    used = []
    real = files.atomic_path

    @contextlib.contextmanager
    def spy(path):
        with real(path) as tmp:
            used.append((path, tmp))
            yield tmp
            assert os.path.isfile(tmp) and not os.path.exists(path)
    monkeypatch.setattr(files, "atomic_path", spy)
    rows = [row(e, 1e-4, noise=nz, rms_e=1e-3 * (1 + nz * 1e3 / e) + 1e-2 * e) for e in EPS for nz in (0.0, 1e-3)]
    paths = F.error_vs_epsilon(rows, spec(T=[1e-4], noise=[0.0, 1e-3]), str(tmp_path))
    assert [os.path.basename(p) for p in paths] == ["error_vs_eps_rms_e_forward_euler_delay_0_y0_0.png"]
    assert [p for p, _ in used] == paths
    assert_picture(paths[0])
    fig = F.error_vs_epsilon_figure((("method", "forward_euler"),), [(1e-4, rows)], spec(T=[1e-4]), 3)
    (ax,) = [a for a in fig.axes if a.lines]
    assert ax.get_ylabel() == "rms_e [1]" and ax.get_xscale() == "log"


def test_format_value_and_log_ticks():
    assert [F.format_value(v) for v in (0.0123, 1.234e-5, 2.0, 0.0, 12345.0, -0.5)] == \
        ["0.0123", "1.23e-5", "2", "0", "1.23e4", "-0.5"]
    assert F.format_value(math.nan) == "" and F.format_value(0.012345, 2) == "0.012"
    assert F.log_ticks(1e-4, 1.0) == pytest.approx([1e-4, 1e-3, 1e-2, 0.1, 1.0])
    assert F.log_ticks(1.2e-3, 9.5e-3) == pytest.approx([2e-3, 3e-3, 4e-3, 5e-3, 6e-3, 7e-3, 8e-3, 9e-3])
    assert F.log_ticks(3.68e-3, 3.81e-3) == pytest.approx([3.7e-3, 3.75e-3, 3.8e-3])      # a third digit
    t = F.log_ticks(4.0e-3, 4.0001e-3)                   # too narrow for round values: lo, middle, hi
    assert len(t) == 3 and t[0] == pytest.approx(4e-3) and t[-1] == pytest.approx(4.0001e-3)


def test_the_predicted_upper_edge_is_drawn_across_each_row_at_its_epsilon():
    """summary.json's predicted.upper_edge (per group and T) becomes a staircase on the maps: across each row's
    cells at that row's edge; none without a prediction; named in the legend, also when beyond the grid."""
    rows = pattern_rows()
    group = {"method": "forward_euler", "delay": 0, "y0": 0.0}
    summary = {"predicted": {"upper_edge": [{"group": group, "sampling": {"T": T}, "edge": e}
                                            for T, e in zip(TS, (0.03, 0.025, None))]}}
    edges = F.upper_edges(summary)
    for fig in (F.metric_map(rows, spec(), "rms_e", ALPHA_STAR, unit="1", edges=F._edges_of(edges, (("method", "forward_euler"), ("noise", 0.0), ("delay", 0), ("y0", 0.0)))),
                F.pass_fail_map(rows, spec(), ALPHA_STAR, edges=edges[tuple(sorted(group.items()))])):
        (line,) = by_gid(fig, "upper_edge")
        x, y = line.get_data()
        assert list(x) == [0.03, 0.03, 0.025, 0.025]                  # the third row has no prediction
        ye = F._edges(TS)
        assert np.allclose(y, [ye[0], ye[1], ye[1], ye[2]])
        labels = [t.get_text() for t in the_ax(fig, "legend").get_legend().get_texts()]
        assert "predicted upper edge of epsilon (necessary)" in labels
    far = {1e-4: 5.0, 1e-3: 5.0, 1e-2: 4.0}
    labels = [t.get_text() for t in the_ax(F.pass_fail_map(rows, spec(), ALPHA_STAR, edges=far), "legend")
              .get_legend().get_texts()]
    assert "predicted upper edge of epsilon (necessary): beyond the grid, from 4" in labels
    assert by_gid(F.pass_fail_map(rows, spec(), ALPHA_STAR), "upper_edge") == []


def test_the_legend_fits_across_the_figure():
    """Every category and the longest label (an edge beyond the grid): the legend, as drawn in the saved
    figure, lies within the figure's width (it lost its last column at the right edge before)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    rows = pattern_rows()
    far = {1e-4: 5.0, 1e-3: 5.0, 1e-2: 4.0}
    near = {1e-4: 0.03, 1e-3: 0.025, 1e-2: 0.02}
    for fig in (F.pass_fail_map(rows, spec(), ALPHA_STAR, edges=far), F.pass_fail_map(rows, spec(), ALPHA_STAR, edges=near),
                F.metric_map(rows, spec(), "rms_e", ALPHA_STAR, unit="1", edges=far)):
        canvas = FigureCanvasAgg(fig)
        canvas.draw()
        leg = the_ax(fig, "legend").get_legend()
        box = leg.get_window_extent(canvas.get_renderer())
        assert 0 <= box.x0 and box.x1 <= fig.bbox.width, (box, fig.bbox)
        assert 0 <= box.y0 and box.y1 <= fig.bbox.height, (box, fig.bbox)
        texts = [t.get_text() for t in leg.get_texts()]
        assert any(t.startswith("predicted upper edge of epsilon (necessary)") for t in texts)
