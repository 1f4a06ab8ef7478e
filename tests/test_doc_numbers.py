"""The numbers the docs quote as measured, measured again (issue 11: every quoted number has a source).

Each test measures what a page says and checks both sides: the page still quotes the number (as written,
so that an edit of the page that changes it fails here), and the measurement rounds to it (to the digits
quoted; ``about`` claims get the slack they say).  The pages cite these tests with
``<!-- source: tests/test_doc_numbers.py::test_... -->``.  Slow (it runs ``hgadapt reproduce`` and
co-simulations through the built FMUs): integration tier.
"""

import os
import re

import numpy as np
import pytest

from conftest import REPO

NUMBER = re.compile(r"^(-?\d+)(?:\.(\d+))?(?:e(-?\d+))?$")


def page_text(page):
    return open(os.path.join(REPO, page), encoding="utf-8").read()


def half_unit(text):
    """Half a unit in the last digit that ``text`` (a number as the docs write it) states."""
    m = NUMBER.match(text)
    assert m, text
    return 0.5 * 10.0 ** (-len(m.group(2) or "")) * 10.0 ** int(m.group(3) or 0)


def claim(page, text, value, slack=1.0):
    """``page`` quotes the number ``text``, and ``value`` rounds to it (within ``slack`` half-units)."""
    assert re.search(rf"(?<![\w.]){re.escape(text)}(?![\w]|\.\d)", page_text(page)), \
        f"{page} no longer quotes {text}: update this test with the page"
    assert abs(value - float(text)) <= slack * half_unit(text) * (1 + 1e-9), \
        f"{page} quotes {text}; measured {value!r}"


def bound(page, text, value):
    """``page`` quotes ``text`` as a bound (``below 0.095``) and ``value`` is below it."""
    assert re.search(rf"(?<![\w.]){re.escape(text)}(?![\w]|\.\d)", page_text(page)), \
        f"{page} no longer quotes {text}: update this test with the page"
    assert value < float(text), f"{page} quotes a bound {text}; measured {value!r}"


def test_claim_helpers():
    assert half_unit("0.0038") == pytest.approx(5e-5) and half_unit("4.5e5") == pytest.approx(5e3)
    assert half_unit("62") == 0.5


# --- reproduction.md and design.md: `hgadapt reproduce` and the Example 2 runs behind its text ---

@pytest.fixture(scope="module")
def reproduced(reproduction):
    """The metrics of the session's ``hgadapt reproduce`` (its metrics.json) and its folder."""
    out, m = reproduction
    return m, out


@pytest.fixture(scope="module")
def metrics(reproduced):
    return reproduced[0]


@pytest.fixture(scope="module")
def ex2_runs():
    from hgadapt.examples import get_example
    from hgadapt.simulate import simulate
    ex2 = get_example("example2")
    d2 = ex2.design(search=False)

    def run(case, **kw):
        c = ex2.cases[case]
        args = dict(t_end=c["t_end"], y0=c["y0"], theta_hat0=c["theta_hat0"], adapt=c["adapt"], params=c["params"])
        args.update(kw)
        return simulate(d2, ex2.physical, ex2.theta, ex2.reference, **args)
    return ex2, d2, run


R = "docs/reproduction.md"


def test_reproduction_fig5(metrics, ex2_runs):
    ex2, d2, run = ex2_runs
    f = metrics["fig3_5"]
    claim(R, "10.1", f["u_max_abs_0_0p3s"])
    claim(R, "62", 1e3 * f["u_saturated_seconds"])
    claim(R, "-1.003", f["ahat_at_50s"])
    claim(R, "1.995", f["chat_at_50s"])
    w = run("fig3_5").window(0, 0.3)
    claim(R, "55", np.max(np.abs(w["e_hat_2"])), slack=2)        # "peaks at about 55"
    bound(R, "1", np.max(np.abs(w["e_2"])))                         # "e_2 stays below 1"


def test_reproduction_fig7_fig8(metrics):
    claim(R, "9", metrics["fig7"]["v_saturation_intervals_0_0p5s"])
    claim(R, "0.32", metrics["fig8"]["max_abs_y_state_minus_output"])


def test_reproduction_peaking_moves_theta_hat(ex2_runs):
    ex2, d2, run = ex2_runs
    r = run("fig3_5")
    lo, _ = d2.plant.omega.bounds(enlarged=True)
    t_boundary = r.time[np.nonzero(r["theta_hat_2"] < lo[1] + 1e-3)[0][0]]
    bound(R, "3", 1e3 * t_boundary)                                 # c_hat on the boundary "within 3 ms"
    t_sat = r.time[np.nonzero(r["phi_saturated"])[0][-1]]
    claim(R, "6.5", t_sat / d2.epsilon)                             # phi saturated for 6.5 eps
    sf = run("fig3_5", mode="state")
    for eps, text in zip((0.04, 0.02, 0.01, 0.005), ("0.40", "0.16", "0.16", "0.16")):
        claim(R, text, np.max(np.abs(run("fig3_5", epsilon=eps)["y"] - sf["y"])))


def test_reproduction_distance_shrinks_like_epsilon_without_peaking(ex2_runs):
    from hgadapt.simulate import simulate
    ex2, d2, _ = ex2_runs
    kw = dict(t_end=20.0, y0=0.0, theta_hat0=[0.0, 2.0], adapt=[True, False], params={"a": 1.0, "c": 2.0})
    sf = simulate(d2, ex2.physical, ex2.theta, ex2.reference, mode="state", **kw)
    for eps, text in zip((0.04, 0.02, 0.01, 0.005), ("0.0038", "0.0019", "0.00092", "0.00046")):
        of = simulate(d2, ex2.physical, ex2.theta, ex2.reference, epsilon=eps, **kw)
        claim(R, text, np.max(np.abs(of["y"] - sf["y"])))


def test_reproduction_example3_kick():
    from hgadapt.examples import get_example
    from hgadapt.simulate import simulate
    ex3 = get_example("example3")
    d3 = ex3.design(search=False)
    kw = dict(t_end=5.0, y0=0.0, theta_hat0=[0.0])
    sf = simulate(d3, ex3.physical, ex3.theta, ex3.reference, mode="state", **kw)
    for eps in (0.04, 0.02, 0.01, 0.005):
        of = simulate(d3, ex3.physical, ex3.theta, ex3.reference, epsilon=eps, **kw)
        claim(R, "0.043", np.max(np.abs(of["y"] - sf["y"])), slack=4)   # "about 0.043 for every epsilon"


def test_reproduction_example1(reproduced):
    from hgadapt.examples import get_example
    metrics, out = reproduced
    e1 = metrics["example1"]
    claim(R, "4.5e5", get_example("example1").design(search=False).c2)
    claim(R, "175", e1["saturation_levels"]["S"])
    claim(R, "0.046", e1["v_max_abs"])
    swing = np.genfromtxt(out / "example1_q0_zero.csv", delimiter=",", names=True)["y"].min()
    claim(R, "-7", swing, slack=2)                                  # "the link swings to about -7 rad"
    bound(R, "0.013", e1["with_q0_zero"]["max_abs_e_last_5s"])
    bound(R, "0.095", e1["max_abs_e"])
    bound(R, "0.0015", e1["max_abs_e_last_5s"])


def test_design_levels_table(metrics):
    D = "docs/design.md"
    lv = metrics["levels"]
    e3, e2 = lv["example3"], lv["example2"]
    for text, value in zip(("48.7", "7.15"), e3["max_found"]):
        claim(D, text, value)
    # the computed levels are rounded up to 4 digits, so the page quotes them exactly
    assert (e3["computed"]["S"], e3["computed"]["S_i"]) == (53.55, [7.865])
    assert (e2["computed"]["S"], e2["computed"]["S_i"]) == (15.17, [17.32, 55.02])
    for text in ("53.55", "7.865", "15.17", "17.32", "55.02"):
        claim(D, text, float(text), slack=0.0)
    for text, value in zip(("13.8", "15.7", "50.0"), e2["max_found"]):
        claim(D, text, value)
    assert all(e3["check_passed"]) and all(e2["check_passed"])


# --- fmus.md: the fmpy loop and the DefaultExperiment step ---

def test_fmus_fmpy_loop_tracks():
    """The fmpy loop of docs/fmus.md is bit for bit simulate_sampled with one Runge-Kutta step per period
    (tests/test_fmu_built.py); its largest |e| over the last 4 s of 14."""
    from hgadapt.examples import get_example
    from hgadapt.sampled import simulate_sampled
    ex = get_example("example3")
    r = simulate_sampled(ex.design(epsilon=0.01, search=False), ex.physical, ex.theta, ex.reference, T=1e-3,
                         t_end=14.0, y0=0.45, substeps=1)
    claim("docs/fmus.md", "0.0022", np.max(np.abs(r.window(10.0, 14.0)["e"])))


def test_fmus_default_step(built):
    from fmpy import read_model_description
    for name, text in (("example3", "2e-4"), ("example2", "1e-3")):
        md = read_model_description(built[name]["controller"]["path"])
        assert re.search(rf"{re.escape(text)} s for {name.replace('example', 'Example ')}",
                         page_text("docs/fmus.md"))
        assert float(md.defaultExperiment.stepSize) == pytest.approx(float(text)), name


# --- sweeps.md: Theorem 2's recovery through the FMUs from the consistent observer start ---

def test_sweeps_consistent_start_recovers_state_feedback(built):
    from hgadapt.cosim.closed_loop import run_loop
    from hgadapt.cosim.loop_spec import LoopSpec
    from hgadapt.cosim.metrics import loop_metrics
    from hgadapt.examples import get_example
    from hgadapt.simulate import simulate
    S = "docs/sweeps.md"
    fmu_dir = os.path.dirname(built["example3"]["controller"]["path"])
    ex = get_example("example3")
    sf = simulate(ex.design(search=False), ex.physical, ex.theta, ex.reference, t_end=4.0, mode="state")

    def distance(eps, start):
        run, _ = run_loop(LoopSpec(target="example3", fmu_dir=fmu_dir, epsilon=eps, T=2e-4, stop=4.0,
                                   observer_start=start, record="minimal", runtime="python"))
        return loop_metrics(run.result, ex.theta, 2e-4, 2.0, sf)["sf_distance_y"]
    for eps, text in zip((0.04, 0.02, 0.01, 0.005), ("0.00205", "0.00101", "0.00050", "0.00025")):
        claim(S, text, distance(eps, "consistent"))
    claim(S, "0.044", distance(0.04, "zero"))
    claim(S, "0.043", distance(0.005, "zero"))


# --- cosim.md: Example 1 from the consistent observer start, through the FMUs ---

def test_cosim_example1_consistent_start(built):
    from hgadapt.cosim.closed_loop import run_loop
    from hgadapt.cosim.loop_spec import LoopSpec
    C = "docs/cosim.md"
    fmu_dir = os.path.dirname(built["example1"]["controller"]["path"])
    run, _ = run_loop(LoopSpec(target="example1", fmu_dir=fmu_dir, observer_start="consistent", runtime="python"))
    r = run.result
    t = r["time"]
    assert t[-1] == pytest.approx(30.0)                             # what `hgadapt cosim example1` runs
    bound(C, "0.012", np.max(np.abs(r["e"][t >= 5.0])))
    bound(C, "0.045", np.max(np.abs(r["u"])))
