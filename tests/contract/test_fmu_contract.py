"""Issue 10, rules 6-9: the contract of hgadapt's FMUs and of the design tool.

Each test is one case and the behaviour it must have.  In-process tests drive the
adapter classes the way pythonfmu's C layer does; built-FMU tests go through fmpy
(the session fixtures of ``tests/conftest.py``) or a fresh Python process.
"""

import math

import pytest

from fmu_inprocess import Driver

OK, WARNING, DISCARD, ERROR, FATAL = 0, 1, 2, 3, 4


def _ref(n, t=0.0):
    return {nm: 0.1 * math.sin(t + k) for k, nm in enumerate(["yr"] + [f"yr_d{k}" for k in range(1, n + 1)])}


# --------------------------------------------------------------------------------------------
# Rule 8: an unstable forward-Euler observer is refused at the first doStep, unless allowed
# --------------------------------------------------------------------------------------------

def test_rule8_forward_euler_beyond_its_limit_is_refused_at_the_first_step_naming_limit_and_fixes(
        prepared, tmp_path):
    d = Driver(prepared["example3"], "controller", tmp_path).init(epsilon=0.005)
    d.set(y=0.1, **_ref(3))
    assert d.step(0.0, 4e-3) is False                   # T/epsilon = 0.8 >= r* = 1/3
    msg = d.messages(ERROR)[-1]
    assert msg.startswith("doStep refused: forward-Euler observer unstable: T/epsilon = 0.8 >= r* = 0.3333")
    for fix in ("smaller step or sampling_period", "raise epsilon", "backward_euler or bilinear",
                "allow_unstable_observer = true"):
        assert fix in msg
    assert d.get("theta_hat_1", "u") == [d.s.base.theta_hat0[0], 0.0]    # nothing moved
    assert d.step(0.0, 1e-3) is True                    # a stable step size then runs


def test_rule8_a_sampling_period_beyond_the_limit_is_refused_too(prepared, tmp_path):
    d = Driver(prepared["example3"], "controller", tmp_path).init(epsilon=0.005, sampling_period=4e-3)
    assert d.step(0.0, 1e-3) is False
    assert "T/epsilon = 0.8 >= r* = 0.3333" in d.messages(ERROR)[-1]


def test_rule8_allow_unstable_observer_runs_it_with_a_warning(prepared, tmp_path):
    d = Driver(prepared["example3"], "controller", tmp_path).init(epsilon=0.005, allow_unstable_observer=True)
    assert d.step(0.0, 4e-3) is True
    assert d.messages(ERROR) == []
    assert any("forward-Euler observer unstable: T/epsilon = 0.8 >= 0.3333" in m for m in d.messages(WARNING))


@pytest.mark.parametrize("method", ["backward_euler", "bilinear"])
def test_rule8_stable_discretizations_are_not_refused(prepared, tmp_path, method):
    d = Driver(prepared["example3"], "controller", tmp_path).init(epsilon=0.005, observer_method=method)
    assert d.step(0.0, 4e-3) is True
    assert d.messages(ERROR) == [] and d.messages(WARNING) == []


def test_rule8_allow_unstable_observer_is_a_fixed_boolean_parameter_after_state_feedback(prepared, tmp_path):
    from pythonfmu.enums import Fmi2Causality, Fmi2Variability
    from pythonfmu.variables import Boolean
    d = Driver(prepared["example2"], "controller", tmp_path)
    names = [v.name for v in d.s.vars.values()]
    assert names[names.index("state_feedback") + 1] == "allow_unstable_observer"
    var = d.s.vars[d.vr["allow_unstable_observer"]]
    assert isinstance(var, Boolean) and var.start is False
    assert var.causality == Fmi2Causality.parameter and var.variability == Fmi2Variability.fixed
    assert "stability limit" in var.description


def test_rule8_plain_simulate_fmu_at_its_default_output_interval_is_refused_not_diverging(built, capfd):
    """fmpy stops at the refused (fmi2Discard) first step instead of driving e_hat to 1e103."""
    from fmpy import simulate_fmu
    res = simulate_fmu(built["example3"]["controller"]["path"])
    assert res["time"][-1] == 0.0 and all(abs(v) < 1.0 for v in res["e_hat_1"])
    assert "doStep refused: forward-Euler observer unstable" in capfd.readouterr().err


def test_rule8_the_sweeps_loop_allows_the_unstable_observer(ex3):
    from hgadapt.cosim.closed_loop import LoopSpec, _controller_params
    assert _controller_params(LoopSpec(target="example3"), 3)["allow_unstable_observer"] is True
