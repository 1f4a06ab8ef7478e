"""A user's reference as an expression in t (ExpressionReference): the library, `hgadapt design`'s check,
and its reference FMU in both runtimes (pythonfmu and native C), alone and in closed loops."""

import math
import os
import zipfile

import numpy as np
import pytest

from hgadapt import Box
from hgadapt.cli import main
from hgadapt.targets import load_example
from hgadapt.cosim.closed_loop import run_loop
from hgadapt.cosim.loop_spec import LoopSpec
from hgadapt.cross_check import reference_files
from hgadapt.cosim.fmu import FMUInstance
from hgadapt.errors import DesignError, HgadaptError
from hgadapt.reference import ExpressionReference, math_functions, outside_reference_set

from conftest import REPO

TWO_TONE = os.path.join(REPO, "examples", "two_tone.py")


def _analytic(t):
    return [0.5 * math.sin(t) + 0.3 * math.sin(2.3 * t),
            0.5 * math.cos(t) + 0.3 * 2.3 * math.cos(2.3 * t),
            -0.5 * math.sin(t) - 0.3 * 2.3 ** 2 * math.sin(2.3 * t)]


def test_expression_reference_takes_its_derivatives_symbolically():
    import sympy as sp
    t = sp.Symbol("tau")
    for ref in (ExpressionReference(2, "0.5*sin(t) + 0.3*sin(2.3*t)"),
                ExpressionReference(2, 0.5 * sp.sin(t) + 0.3 * sp.sin(2.3 * t), t=t)):
        assert ref.n_states == 0 and ref.initial_state() == [] and ref.breakpoints(0.0, 10.0) == []
        for tt in np.linspace(0.0, 20.0, 101):
            np.testing.assert_allclose(ref.output(tt), _analytic(tt), rtol=1e-14, atol=1e-15)
        d = ref.to_dict()
        assert d["kind"] == "expression" and d["n"] == 2 and len(d["derivatives"]) == 3 and len(d["c"]) == 3
        assert d["expression"] == d["derivatives"][0] and "sin(t)" in d["expression"]
        # the FMU's run-time form (math functions from the strings, no sympy) gives the very same numbers
        funcs = math_functions(d["derivatives"])
        for tt in np.linspace(0.0, 20.0, 101):
            assert [f(tt) for f in funcs] == ref.output(tt)


def test_expression_reference_bounds_and_refusals():
    ref = ExpressionReference(2, "0.5*sin(t) + 0.3*sin(2.3*t)")
    ext, box = ref.bounds(pad=0.0), ref.bounds()
    assert ext.dim == 3
    # the sampled extent is close to the true maxima (<= 0.8, 1.19, 2.087) and the default pads it by 5 %
    assert 0.79 < ext.upper[0] <= 0.8 and 1.18 < ext.upper[1] <= 1.19 + 1e-12 and 2.08 < ext.upper[2] <= 2.087
    for k in range(3):
        m = max(abs(ext.lower[k]), abs(ext.upper[k]))
        assert box.upper[k] == pytest.approx(ext.upper[k] + 0.05 * m)
        assert box.lower[k] == pytest.approx(ext.lower[k] - 0.05 * m)
    assert outside_reference_set(ref, box) == []
    lines = outside_reference_set(ref, Box.symmetric([1.0, 1.0, 3.0]))
    assert len(lines) == 1 and lines[0].startswith("y_r^(1) spans [")
    with pytest.raises(DesignError, match="symbols other than t: a"):
        ExpressionReference(1, "a*sin(t)")
    with pytest.raises(DesignError, match="does not parse"):
        ExpressionReference(1, "sin(t")
    with pytest.raises(DesignError, match="cannot be written with math/C99 functions"):
        ExpressionReference(1, "besselj(0, t)")
    with pytest.raises(DesignError, match="only t and math"):
        math_functions(["__import__('os').getcwd()"])


def _design_with_a_narrow_set(tmp_path, capsys, target, box):
    """``hgadapt design`` of ``target`` (accepted), then of a copy whose reference set is ``box`` (refused):
    the copy's path and the refusal's text."""
    assert main(["design", target, "--out", str(tmp_path / "d.json")]) == 0
    narrow = tmp_path / "narrow.py"
    narrow.write_text(open(target).read().replace("reference=reference.bounds()", f"reference={box}"))
    capsys.readouterr()
    assert main(["design", str(narrow), "--out", str(tmp_path / "n.json")]) == 2
    assert not (tmp_path / "n.json").exists()
    err = capsys.readouterr().err
    assert "the reference leaves the design's reference set" in err
    return narrow, err


def test_design_refuses_a_reference_outside_its_reference_set(tmp_path, capsys):
    _, err = _design_with_a_narrow_set(tmp_path, capsys, TWO_TONE, "Box.symmetric([0.5, 1.5, 2.5])")
    assert "y_r spans [-0.799" in err and "outside the design's reference set [-0.5, 0.5]" in err
    assert "y_r^(1)" not in err and "y_r^(2)" not in err


def test_build_refuses_a_reference_outside_its_reference_set_and_writes_no_fmu(tmp_path, capsys):
    narrow = tmp_path / "narrow.py"
    narrow.write_text(open(TWO_TONE).read().replace("reference=reference.bounds()",
                                                    "reference=Box.symmetric([0.5, 1.5, 2.5])"))
    out = tmp_path / "fmus"
    for runtime in ("python", "native"):
        assert main(["build", str(narrow), "--runtime", runtime, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert "the reference leaves the design's reference set" in err and "y_r spans [-0.799" in err
    assert not out.exists() or os.listdir(out) == []



def _build_both(tmp_path_factory, target, name):
    """The three FMUs of ``target`` in both runtimes, in one new folder (checked there); its path."""
    out = tmp_path_factory.mktemp(name)
    for runtime in ("python", "native"):
        assert main(["build", target, "--runtime", runtime, "--out", str(out)]) == 0
    fmus = sorted(f"{kind}_user_{name}{suffix}.fmu" for kind in ("controller", "plant", "reference")
                  for suffix in ("", "_native"))
    # each FMU with its Cross-Check reference files (an input file where the FMU has inputs)
    beside = [os.path.basename(f) for fmu in fmus for key, f in reference_files(fmu).items()
              if key != "in" or not fmu.startswith("reference_")]
    assert sorted(os.listdir(out)) == sorted(fmus + beside)
    return str(out)


@pytest.fixture(scope="module")
def fmu_dir(tmp_path_factory):
    return _build_both(tmp_path_factory, TWO_TONE, "two_tone")


def test_two_tone_builds_in_both_runtimes(fmu_dir):
    with zipfile.ZipFile(os.path.join(fmu_dir, "reference_user_two_tone_native.fmu")) as zf:
        c = zf.read("sources/hg_generated.c").decode()
    assert "static void reference_outputs(double t, double *out)" in c and ".kind = 2" in c


@pytest.mark.parametrize("t0, h, steps", [(0.0, 1e-3, 20000), (3.7, 7e-3, 3000)])
def test_two_tone_reference_fmus_equal_the_expression(fmu_dir, t0, h, steps):
    """Both runtimes' reference FMUs give ExpressionReference.output at t = t_start + k h."""
    ref = load_example(TWO_TONE).reference
    names = ["yr", "yr_d1", "yr_d2"]
    fmus = [FMUInstance(os.path.join(fmu_dir, f), f) for f in
            ("reference_user_two_tone.fmu", "reference_user_two_tone_native.fmu")]
    for x in fmus:
        x.initialize(start_time=t0)
    worst = 0.0
    for k in range(steps + 1):
        want = ref.output(t0 + k * h)
        for x in fmus:
            got = x.get(names)
            for g, w in zip(got, want):
                worst = max(worst, abs(g - w) / max(abs(w), 1e-300))
                assert abs(g - w) <= 1e-12 * max(abs(w), 1e-300), (x, k, got, want)
        for x in fmus:
            x.fmu.doStep(t0 + k * h, h)
    for x in fmus:
        x.free()
    print(f"worst relative difference {worst:.3g}")


def test_two_tone_closed_loops_track_and_agree_in_both_runtimes(fmu_dir):
    runs = {}
    for runtime in ("python", "native"):
        run, info = run_loop(LoopSpec(target=TWO_TONE, fmu_dir=fmu_dir, runtime=runtime, T=1e-3, stop=30.0))
        assert not run.failed, run.report["failure"]
        assert info["paths"]["reference"].endswith("_native.fmu") == (runtime == "native")
        runs[runtime] = run.result
    py, nat = runs["python"], runs["native"]
    t, y, yr = py["time"], py["y"], py["yr"]
    np.testing.assert_allclose(yr, [_analytic(v)[0] for v in t], rtol=0, atol=1e-14)
    # it tracks the two tones (|y_r| up to 0.8), the error shrinking as the estimates adapt
    err = np.abs(y - yr)
    assert np.max(err[t >= 25.0]) < 0.005
    assert np.max(err[t >= 25.0]) < 0.5 * np.max(err[(t >= 10.0) & (t < 15.0)])
    assert py.names == nat.names
    for f in py.names:
        a, b = py[f], nat[f]
        if a.dtype == bool:
            np.testing.assert_array_equal(a, b, err_msg=f)
        else:
            assert np.max(np.abs(a - b)) <= 1e-9 * max(np.ptp(a), 1e-300), f


def test_without_sympy_the_design_file_still_loads_and_use_says_why(monkeypatch):
    """Inside a plant or controller FMU make() runs but the reference is never asked: no sympy needed."""
    import sys
    monkeypatch.setitem(sys.modules, "sympy", None)
    ref = ExpressionReference(2, "0.5*sin(t)")
    with pytest.raises(DesignError, match="needs sympy"):
        ref.output(0.0)


@pytest.fixture(scope="module")
def third_party_reference(tmp_path_factory):
    from pythonfmu.builder import FmuBuilder
    out = tmp_path_factory.mktemp("third_party_reference")
    return str(FmuBuilder.build_FMU(os.path.join(REPO, "tests", "third_party", "thirdpartyreference.py"), dest=out))


def test_a_third_party_reference_fmu_by_its_variables(fmu_dir, third_party_reference, tmp_path, capsys):
    """[reference_fmu] in the cosim TOML: a reference FMU that is not hgadapt's, named by its variables."""
    from hgadapt.cosim.config import load_config
    cfg = tmp_path / "loop.toml"
    cfg.write_text(f'design_file = "{TWO_TONE}"\nfmu_dir = "{fmu_dir}"\nT = 1e-3\nstop = 10.0\n'
                   f'runtime = "native"\n[reference_fmu]\npath = "{third_party_reference}"\n'
                   'yr = ["pos", "vel", "acc"]\nparameters = {scale = 1.0}\n')
    kw = load_config(str(cfg))
    assert kw["reference_fmu"] == {"path": third_party_reference, "yr": ["pos", "vel", "acc"],
                                   "parameters": {"scale": 1.0}}
    third, info = run_loop(LoopSpec(**kw))
    assert not third.failed, third.report["failure"]
    assert info["paths"]["reference"] == third_party_reference
    ours, _ = run_loop(LoopSpec(target=TWO_TONE, fmu_dir=fmu_dir, T=1e-3, stop=10.0, runtime="native"))
    a, b = third.result, ours.result
    assert a.names == b.names
    # the same reference up to the rounding of its coefficients (0.69, 1.587 written out): the same loop
    for f in ("yr", "yr_d1", "yr_d2", "y", "u", "theta_hat_1", "theta_hat_2"):
        assert np.max(np.abs(a[f] - b[f])) <= 1e-9 * np.ptp(b[f]), f
    # scaled by a parameter of its own
    kw["reference_fmu"]["parameters"] = {"scale": 0.5}
    half, _ = run_loop(LoopSpec(**kw))
    np.testing.assert_allclose(half.result["yr"], 0.5 * a["yr"], rtol=1e-15, atol=1e-15)
    # refusals: the wrong count of names, a name it does not have, a missing key, a [reference] beside it
    with pytest.raises(HgadaptError, match=r"give 3 names"):
        run_loop(LoopSpec(**dict(kw, reference_fmu={"path": third_party_reference, "yr": ["pos", "vel"]})))
    with pytest.raises(HgadaptError, match=r"has no variable 'jerk'"):
        run_loop(LoopSpec(**dict(kw, reference_fmu={"path": third_party_reference, "yr": ["pos", "vel", "jerk"]})))
    with pytest.raises(HgadaptError, match="observer_start = 'consistent' needs hgadapt's own reference FMU"):
        run_loop(LoopSpec(**dict(kw, observer_start="consistent")))
    bad = tmp_path / "bad.toml"
    bad.write_text(f'design_file = "{TWO_TONE}"\n[reference_fmu]\npath = "{third_party_reference}"\n')
    with pytest.raises(HgadaptError, match=r"\[reference_fmu\] needs yr"):
        load_config(str(bad))
    bad.write_text(f'design_file = "{TWO_TONE}"\n[reference]\nscale = 1.0\n[reference_fmu]\n'
                   f'path = "{third_party_reference}"\nyr = ["pos", "vel", "acc"]\n')
    with pytest.raises(HgadaptError, match=r"not \[reference\]"):
        load_config(str(bad))
    bad.write_text(f'design_file = "{TWO_TONE}"\n[reference_fmu]\npath = "{third_party_reference}"\n'
                   'yr = ["pos", "vel", "acc"]\nspeed = 2\n')
    with pytest.raises(HgadaptError, match=r"\[reference_fmu\]: unknown keys speed"):
        load_config(str(bad))
    # and `hgadapt cosim CONFIG` runs it
    capsys.readouterr()
    assert main(["cosim", str(cfg), "--out", str(tmp_path / "out"), "--no-progress"]) == 0


def test_constants_and_other_functions_in_both_runtimes(tmp_path):
    """pi, sqrt(2), exp and a rational: C99 has no M_PI, so the generated C defines the constants it uses."""
    expr = "0.4*sin(pi*t/5) + sqrt(2)*cos(t)*exp(-t/10)/10 + t**2/300"
    src = tmp_path / "consts.py"
    src.write_text(open(TWO_TONE).read().replace('"0.5*sin(t) + 0.3*sin(2.3*t)"', repr(expr)))
    out = tmp_path / "fmus"
    for runtime in ("python", "native"):
        assert main(["build", str(src), "--kind", "reference", "--runtime", runtime, "--out", str(out)]) == 0
    # the FMUs are named after the Example (two_tone), not the file
    with zipfile.ZipFile(out / "reference_user_two_tone_native.fmu") as zf:
        c = zf.read("sources/hg_generated.c").decode()
    assert "#ifndef M_PI" in c and "#ifndef M_SQRT2" in c
    ref = ExpressionReference(2, expr)
    names = ["yr", "yr_d1", "yr_d2"]
    fmus = [FMUInstance(str(out / f), f) for f in ("reference_user_two_tone.fmu", "reference_user_two_tone_native.fmu")]
    for x in fmus:
        x.initialize()
    h, steps = 1e-2, 3000
    want = np.array([ref.output(k * h) for k in range(steps + 1)])
    got = {x: [] for x in fmus}
    for k in range(steps + 1):
        for x in fmus:
            got[x].append(x.get(names))
            x.fmu.doStep(k * h, h)
    for x in fmus:
        x.free()
        g = np.array(got[x])
        scale = np.max(np.abs(want), axis=0)     # relative to each output's size over the run
        assert np.all(np.abs(g - want) <= 1e-12 * scale), (x, np.max(np.abs(g - want) / scale))


# ------------------------------------------------------------------ a user's own reference class (examples/tones.py)

TONES = os.path.join(REPO, "examples", "tones.py")
TONES_NAMES = ["yr", "yr_d1", "yr_d2"]

# Variants of examples/tones.py, each a class of its own in place of Tones (the line that makes the reference).
_MAKE_REF = "reference = Tones(2, "
_VARIANTS = {
    # numpy: runs in Python, cannot be traced into C
    "numpy": '''
import numpy as np


class NumpyTones(Tones):
    def output(self, t, w=(), tc=None):
        k = np.arange(self.n + 1)[:, None]
        a, om, ph = (np.array(v) for v in (self.amplitudes, self.omegas, self.phases))
        y = (a * om ** k * np.sin(om * t + ph + 0.5 * np.pi * k)).sum(axis=1)
        y[0] += self.offset
        return [float(v) for v in y]
''',
    # a branch on t
    "branch": '''

class FadingTones(Tones):
    def output(self, t, w=(), tc=None):
        out = Tones.output(self, t)
        if t > 50.0:
            out = [self.offset] + [0.0] * self.n
        return out
''',
    # internal state
    "state": '''

class FilteredTones(Tones):
    n_states = 2

    def initial_state(self):
        return [0.0, 0.0]
''',
}


def _variant(tmp_path, kind):
    text = open(TONES).read()
    cls = {"numpy": "NumpyTones", "branch": "FadingTones", "state": "FilteredTones"}[kind]
    head, tail = text.split("\ndef f0(", 1)
    text = head + _VARIANTS[kind] + "\n\ndef f0(" + tail
    path = tmp_path / f"tones_{kind}.py"
    path.write_text(text.replace(_MAKE_REF, f"reference = {cls}(2, "))
    return path


def test_the_interface_of_a_user_reference_class_and_what_an_fmu_carries():
    from hgadapt.reference import Sinusoid, is_builtin_reference, reference_data, user_reference_problems
    ex = load_example(TONES)
    ref = ex.reference
    assert not is_builtin_reference(ref) and is_builtin_reference(Sinusoid(2))
    assert user_reference_problems(ref, 2) == []
    assert reference_data(ref, 2) == {"kind": "user", "class": "Tones", "module": type(ref).__module__, "n": 2,
                                      "data": ref.to_dict()}
    assert reference_data(Sinusoid(2, 0.5), 2) == Sinusoid(2, 0.5).to_dict()

    class Bare:
        n_states = 0

        def output(self, t, w=(), tc=None):
            return [math.sin(t), math.cos(t)]

    lines = user_reference_problems(Bare(), 2)
    assert lines == ["Bare has no initial_state(), rhs(), breakpoints(), bounds(), to_dict()"]
    with pytest.raises(DesignError) as info:
        reference_data(Bare(), 2)
    msg = str(info.value)
    assert msg.startswith("the reference class Bare (") and "cannot become an FMU" in msg
    assert "output(t, w=(), tc=None)" in msg and "ExpressionReference" in msg

    class Short(type(ref)):
        def output(self, t, w=(), tc=None):
            return super().output(t)[:2]

    class Raising(type(ref)):
        def output(self, t, w=(), tc=None):
            raise RuntimeError("no data before t = 1")

    class Opaque(type(ref)):
        def to_dict(self):
            return {"kind": "opaque", "f": math.sin}

    class Stateful(type(ref)):
        n_states = 1

    def problems(cls):
        return user_reference_problems(cls(2, [0.4], [0.6]), 2)

    assert problems(Short) == ["Short.output(t) gives 2 values, the plant (n = 2) needs n + 1 = 3: [y_r .. y_r^(n)]"]
    assert problems(Raising) == ["the reference Raising.output(t, w=(), tc=None) raised at t = 0 s: "
                                 "RuntimeError: no data before t = 1"]
    assert len(problems(Opaque)) == 1 and problems(Opaque)[0].startswith("Opaque.to_dict() is not JSON-ready")
    assert problems(Stateful) == ["Stateful has internal state (n_states = 1): an FMU advances only the state of "
                                  "hgadapt's own ReferenceModel (its exact zero-order-hold step), a user class's "
                                  "state it cannot carry"]


def test_design_checks_a_user_class_against_its_reference_set(tmp_path, capsys):
    # Tones spans y_r in about [-0.45, 0.65] (offset 0.1, amplitudes 0.4 + 0.15): a set of +-0.5 is too narrow
    narrow, err = _design_with_a_narrow_set(tmp_path, capsys, TONES, "Box.symmetric([0.5, 1.0, 1.0])")
    assert "y_r spans [-0.4" in err and "over t in [0, 100] s, outside the design's reference set [-0.5, 0.5]" in err
    assert "y_r^(1)" not in err and "y_r^(2)" not in err and "bounds() does not contain" not in err
    text = open(TONES).read()
    # a bounds() that does not bound the class's own outputs: said so
    lying = tmp_path / "lying.py"
    lying.write_text(text.replace("h = [sum(abs(a)", "h = [0.5 * sum(abs(a)"))
    assert main(["design", str(lying), "--out", str(tmp_path / "l.json")]) == 2
    err = capsys.readouterr().err
    assert "y_r spans" in err and "y_r^(1) spans" in err and "y_r^(2) spans" in err
    assert "Tones.bounds() does not contain them either: it must bound the outputs" in err
    # and hgadapt build refuses it in both runtimes, writing nothing
    out = tmp_path / "fmus"
    for runtime in ("python", "native"):
        assert main(["build", str(narrow), "--runtime", runtime, "--out", str(out)]) == 2
        assert "y_r spans [-0.4" in capsys.readouterr().err
    assert not out.exists() or os.listdir(out) == []


@pytest.fixture(scope="module")
def tones_dir(tmp_path_factory):
    return _build_both(tmp_path_factory, TONES, "tones")


def test_a_user_reference_class_builds_in_both_runtimes(tones_dir):
    with zipfile.ZipFile(os.path.join(tones_dir, "reference_user_tones.fmu")) as zf:
        files = zf.namelist()
        data = [f for f in files if f.endswith("reference_user_tones.json")]
        assert len(data) == 1 and any(f.startswith("resources/hgadapt_user_tones_") for f in files)
        import json
        ref = json.loads(zf.read(data[0]))["reference"]
    assert ref["kind"] == "user" and ref["class"] == "Tones" and ref["n"] == 2 and ref["data"]["kind"] == "tones"
    with zipfile.ZipFile(os.path.join(tones_dir, "reference_user_tones_native.fmu")) as zf:
        c = zf.read("sources/hg_generated.c").decode()
        assert not any(f.endswith(".py") for f in zf.namelist())          # no Python in the native FMU
    assert "Tones.output of the design file, traced" in c and ".kind = 2" in c
    assert "static void reference_outputs(double t, double *out)" in c and "sin(" in c and "#define M_PI" in c


def _reference_outputs(paths, reference, t0, h, steps):
    """Each FMU's [yr, yr_d1, yr_d2] at t0 + k h beside reference.output(t0 + k h): the points where they differ."""
    fmus = [FMUInstance(p, os.path.basename(p)) for p in paths]
    for x in fmus:
        x.initialize(start_time=t0)
    differ = {p: [] for p in paths}
    for k in range(steps + 1):
        want = reference.output(t0 + k * h)
        for p, x in zip(paths, fmus):
            got = x.get(TONES_NAMES)
            if got != want:
                differ[p].append((k, got, want))
            x.fmu.doStep(t0 + k * h, h)
    for x in fmus:
        assert x.messages == [] or all(s == 0 for s, _ in x.messages), x.messages
        x.free()
    return differ


@pytest.mark.parametrize("t0, h, steps", [(0.0, 1e-3, 20000), (3.7, 7e-3, 3000)])
def test_the_reference_fmus_give_the_class_output_bit_for_bit(tones_dir, t0, h, steps):
    """Python: the class itself.  Native: the traced C does the Python's operations (its numbers folded as Python
    folds them, then sin of the same doubles through the same libm), so the very same doubles."""
    ref = load_example(TONES).reference
    paths = [os.path.join(tones_dir, f) for f in ("reference_user_tones.fmu", "reference_user_tones_native.fmu")]
    differ = _reference_outputs(paths, ref, t0, h, steps)
    assert differ == {p: [] for p in paths}


def test_the_closed_loops_through_the_fmus_are_the_in_process_simulation(tones_dir):
    """run_loop of the three FMUs against simulate_sampled of the same design (one RK4 step per period, as the
    plant FMU's internal step 1e-3 takes at T = 1e-3).  Python: the same code, so the same numbers.  Native: held
    to 1e-9 of each signal's range, as the other native loops (the C's sums may round otherwise than a Python
    with compensated sum(), 3.12 and later; measured on Python 3.11: bit for bit)."""
    from hgadapt.staging import Prepared
    from hgadapt.sampled import simulate_sampled
    prep = Prepared(TONES)
    ex, T = prep.example, 1e-3
    for runtime, stop in (("python", 10.0), ("native", 30.0)):
        run, info = run_loop(LoopSpec(target=TONES, fmu_dir=tones_dir, runtime=runtime, T=T, stop=stop))
        assert not run.failed, run.report["failure"]
        assert info["paths"]["reference"].endswith("_native.fmu") == (runtime == "native")
        ref = simulate_sampled(prep.design, ex.physical, ex.theta, ex.reference, T=T, t_end=stop, y0=0.0,
                               substeps=1)
        got = run.result
        for f in ("time", "y", "yr", "yr_d1", "yr_d2", "u", "theta_hat_1", "theta_hat_2", "e_1", "e_2"):
            a = got[f]
            b = ref.data[f] if f in ref.data.dtype.names else np.array([ex.reference.output(t)[int(f[-1])]
                                                                         for t in ref.data["time"]])
            assert a.shape == b.shape, f
            if runtime == "python":
                np.testing.assert_array_equal(a, b, err_msg=f)
            else:
                assert np.max(np.abs(a - b)) <= 1e-9 * max(np.ptp(b), 1e-300), f
        t, err = got["time"], np.abs(got["y"] - got["yr"])
        # it tracks: the error of the first 2 s (0.18) falls five-fold by 8-10 s and below 0.005 after 25 s
        assert np.max(err[(t >= 8.0) & (t <= 10.0)]) < 0.2 * np.max(err[t < 2.0])
        if stop >= 30.0:
            assert np.max(err[t >= 25.0]) < 0.005


@pytest.mark.parametrize("kind, reason", [
    ("numpy", "a call into code that needs numbers (numpy, another library, or a math function not mapped to sympy)"),
    ("branch", "a branch on a value (if/while/min/max on t)")])
def test_an_untraceable_class_is_refused_natively_naming_the_fix(tmp_path, capsys, kind, reason):
    src = _variant(tmp_path, kind)
    cls = {"numpy": "NumpyTones", "branch": "FadingTones"}[kind]
    out = tmp_path / "fmus"
    capsys.readouterr()
    assert main(["build", str(src), "--runtime", "native", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"the reference class {cls} cannot become a native FMU: {cls}.output (" in err
    assert f"{cls}.output) cannot be traced into C: {reason}" in err
    assert "hgadapt.reference.ExpressionReference" in err and "--runtime python" in err
    assert not out.exists() or os.listdir(out) == []       # refused before the controller and plant were built


def test_an_untraceable_class_runs_in_the_python_runtime(tmp_path):
    src = _variant(tmp_path, "numpy")
    out = tmp_path / "fmus"
    assert main(["build", str(src), "--kind", "reference", "--runtime", "python", "--out", str(out)]) == 0
    ref = load_example(str(src)).reference
    assert type(ref).__name__ == "NumpyTones"
    path = str(out / "reference_user_tones.fmu")
    assert _reference_outputs([path], ref, 0.0, 1e-2, 3000) == {path: []}
    # the numpy sums are the class's own, not Tones': same values to rounding, so the class really ran
    tones = load_example(TONES).reference
    for t in (0.0, 1.3, 17.0):
        np.testing.assert_allclose(ref.output(t), tones.output(t), rtol=1e-14, atol=1e-15)


def test_a_user_class_with_state_is_refused_in_both_runtimes(tmp_path, capsys):
    src = _variant(tmp_path, "state")
    out = tmp_path / "fmus"
    capsys.readouterr()
    for runtime in ("python", "native"):
        assert main(["build", str(src), "--runtime", runtime, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert "the reference class FilteredTones (" in err and "cannot become an FMU" in err
        assert "FilteredTones has internal state (n_states = 2)" in err and "ExpressionReference" in err
    assert not out.exists() or os.listdir(out) == []
    # the native trace refuses it by itself too, with its reason
    from hgadapt.native.trace import reference_expressions
    with pytest.raises(DesignError, match=r"FilteredTones cannot become a native FMU: it has internal state "
                                          r"\(n_states = 2\).*ExpressionReference"):
        reference_expressions(load_example(str(src)).reference, 2)


def test_traced_plant_code_that_uses_math_pi_compiles(tmp_path):
    """math.pi traces to sympy's pi, which sympy.ccode writes M_PI (POSIX, not C99): the generated file defines
    it, so a plant written with math.pi builds natively (it did not compile before) and steps as the Python."""
    from hgadapt.physical import rk4_step
    old = 'return [xi[1], -prm["k"] * xi[0] - prm["c"] * xi[0] ** 3 - 0.5 * xi[1] + u]'
    new = ('return [xi[1], -prm["k"] * (2.0 / math.pi) * math.atan(0.5 * math.pi * xi[0]) - prm["c"] * xi[0] ** 3 '
           '- 0.5 * xi[1] + u]')
    text = open(TONES).read()
    assert old in text
    src = tmp_path / "soft_spring.py"
    src.write_text(text.replace(old, new))
    out = tmp_path / "fmus"
    assert main(["build", str(src), "--kind", "plant", "--runtime", "native", "--out", str(out)]) == 0
    path = str(out / "plant_user_tones_native.fmu")
    with zipfile.ZipFile(path) as zf:
        assert "#define M_PI 3.141592653589793" in zf.read("sources/hg_generated.c").decode()
    ph = load_example(str(src)).physical
    x = FMUInstance(path, "p")
    x.initialize(parameters={"y0": 0.2})
    xi, prm = ph.initial_state(0.2), dict(ph.params)
    for k in range(300):
        x.set({"u": 0.3})
        assert x.get(["position", "velocity"]) == xi, k        # the same operations, the same libm
        x.fmu.doStep(k * 1e-2, 1e-2)
        for _ in range(10):                                     # internal_step 1e-3
            xi = rk4_step(ph.rhs, xi, 0.3, prm, 1e-3)
    x.free()
