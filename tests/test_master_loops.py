"""The master's two stepping loops (C and Python) and its three orderings: the same results bit for bit.

Each case runs one LoopSpec through the C loop (hgadapt/native/c/hg_loop.c) and through the
generated Python loop and compares every recorded column, the report (status, steps, failure,
messages) and the CosimRun's loop tag.  Short runs (2 s at T = 1 ms) on the session's FMUs.
"""

import os

import numpy as np
import pytest

from hgadapt.cosim.closed_loop import run_loop
from hgadapt.cosim.loop_spec import LoopSpec
from hgadapt.cosim.master import ORDERINGS, AlgebraicLoopError, c_loop_available
from hgadapt.errors import HgadaptError

from conftest import REPO, USER_DESIGN

THIRD_ORDER_ZERO = os.path.join(REPO, "tests", "plants", "third_order_zero.py")     # n = 3, m = 1: z = u

pytestmark = pytest.mark.skipif(not c_loop_available()[0], reason="no C compiler for the C loop")


def both(spec_kw):
    """The run of ``spec_kw`` through the Python loop and through the C loop."""
    runs = [run_loop(LoopSpec(loop=loop, **spec_kw))[0] for loop in ("python", "c")]
    assert [r.loop for r in runs] == ["python", "c"]
    return runs


def assert_same(a, b):
    assert a.result.data.dtype == b.result.data.dtype
    for name in a.result.data.dtype.names:
        np.testing.assert_array_equal(a.result.data[name], b.result.data[name], err_msg=name)
    assert a.report == b.report


@pytest.mark.parametrize("target,runtime", [("example1", "native"), ("example2", "native"), ("example3", "native"),
                                            (USER_DESIGN, "native"), (THIRD_ORDER_ZERO, "native"),
                                            ("example3", "python")])
def test_the_c_loop_equals_the_python_loop_with_delay_and_noise(fmu_dir, target, runtime):
    a, b = both(dict(target=target, fmu_dir=fmu_dir, T=1e-3, stop=2.0, y0=0.2, delay=1, noise=1e-3, seed=5,
                     runtime=runtime))
    assert not a.failed and len(a.result) == 2001
    assert np.any(a.result["y_measured"] != a.result["y"])            # the noise is there
    assert_same(a, b)


@pytest.mark.parametrize("ordering", ORDERINGS)
def test_every_ordering_is_the_same_in_both_loops_with_a_third_party_plant(fmu_dir, third_party, ordering):
    plant = {"path": third_party, "y": "position", "u": "force", "y_d": ["velocity"], "y_depends_on_u": False,
             "parameters": {"a": 1.0, "c": 2.0, "x0": 0.5}}
    a, b = both(dict(target="example2", fmu_dir=fmu_dir, T=1e-3, stop=1.0, plant_fmu=plant, noise=1e-3, delay=2,
                     method="backward_euler", runtime="native", ordering=ordering))
    assert not a.failed and len(a.result) == 1001
    assert_same(a, b)


def test_jacobi_reads_every_output_before_it_sets_an_input(fmu_dir):
    """Backward Euler: the controller's estimate at t_k uses y(t_k).  Under Jacobi it is read before
    y(t_k) is set, so it is the one of t_{k-1} (while the plant still moves alike, the first steps:
    u starts slew-limited); with the initial exchange the row of t_0 is Gauss-Seidel's and every later
    row Jacobi's."""
    kw = dict(target="example3", fmu_dir=fmu_dir, T=1e-3, stop=0.5, y0=0.2, runtime="native", loop="c")
    be = {o: run_loop(LoopSpec(ordering=o, method="backward_euler", **kw))[0].result for o in ORDERINGS}
    gs, jac, jie = be["gauss-seidel"], be["jacobi"], be["jacobi-initial-exchange"]
    np.testing.assert_array_equal(jac["e_hat_1"][1:6], gs["e_hat_1"][0:5])       # one step behind
    assert jac["e_hat_1"][1] == 0.0 != gs["e_hat_1"][1]
    assert not np.array_equal(gs["e_hat_2"], jac["e_hat_2"])
    assert gs["v"][0] != jac["v"][0]
    for name in gs.names:
        assert jie[name][0] == gs[name][0], name                                  # the initial exchange
        np.testing.assert_array_equal(jie[name][1:], jac[name][1:], err_msg=name)


def test_an_algebraic_loop_is_refused_unless_jacobi(fmu_dir, third_party):
    """The third-party plant declares no output dependencies, so its position depends on its force:
    with the controller's u depending on y that is a loop without delay.  Jacobi never reads an
    output after an input was set, so it runs it; the other two orderings refuse it."""
    plant = {"path": third_party, "y": "position", "u": "force", "parameters": {"a": 1.0, "c": 2.0, "x0": 0.5}}
    kw = dict(target="example2", fmu_dir=fmu_dir, T=1e-3, stop=0.2, plant_fmu=plant, runtime="native")
    for ordering in ("gauss-seidel", "jacobi-initial-exchange"):
        with pytest.raises(AlgebraicLoopError, match="algebraic loop through controller, plant, reference"):
            run_loop(LoopSpec(ordering=ordering, **kw))
    a, b = both(dict(kw, ordering="jacobi"))
    assert not a.failed and len(a.result) == 201
    assert_same(a, b)
    with pytest.raises(HgadaptError, match=r"ordering 'sideways': choose one of gauss-seidel, jacobi"):
        LoopSpec(ordering="sideways")
    with pytest.raises(HgadaptError, match="loop 'fortran'"):
        LoopSpec(loop="fortran")


def test_a_step_refused_mid_run_gives_the_same_report_and_rows_from_both_loops(fmu_dir, third_party):
    plant = {"path": third_party, "y": "position", "u": "force", "y_d": ["velocity"], "y_depends_on_u": False,
             "parameters": {"a": 1.0, "c": 2.0, "x0": 0.5, "discard_after": 2.91}}
    a, b = both(dict(target="example2", fmu_dir=fmu_dir, T=1e-2, stop=5.0, plant_fmu=plant, noise=1e-3, delay=1,
                     runtime="native"))
    f = a.report["failure"]
    assert a.failed and f["fmu"] == "plant" and f["status"] == "Discard" and f["function"] == "fmi2DoStep"
    assert abs(f["time"] - 2.91) < 1e-9 and f["log"] == ["refusing the step from t = 2.91: past discard_after"]
    assert len(a.result) == 292 and a.result.time[-1] == f["time"]      # rows up to t = 2.91, kept
    assert_same(a, b)


def test_non_finite_output_and_small_chunks_and_progress_in_the_c_loop(fmu_dir, third_party):
    """A NaN output stops both loops at the same row with the same message; a recording in many chunks
    and the progress calls (every 4096 steps) are the same as in one chunk."""
    plant = {"path": third_party, "y": "position", "u": "force", "y_d": ["velocity"], "y_depends_on_u": False,
             "parameters": {"a": 1.0, "c": 2.0, "x0": 0.5, "nan_after": 0.5}}
    a, b = both(dict(target="example2", fmu_dir=fmu_dir, T=1e-3, stop=2.0, plant_fmu=plant, runtime="native"))
    assert b.report["failure"]["message"] == "output plant.position turned non-finite (nan) at t = 0.5"
    assert len(b.result) == 500
    assert_same(a, b)
    calls = {"python": [], "c": []}
    runs = {}
    for loop in calls:
        spec = LoopSpec(target="example3", fmu_dir=fmu_dir, T=1e-4, stop=1.0, runtime="native", loop=loop,
                        record="minimal")
        runs[loop] = run_loop(spec, progress=lambda k, n, loop=loop: calls[loop].append((k, n)))[0]
    assert calls["c"] == calls["python"] == [(k, 10000) for k in (0, 4096, 8192)]
    assert_same(runs["python"], runs["c"])


def test_hgadapt_loop_environment_variable_chooses_the_loop(fmu_dir, monkeypatch):
    kw = dict(target="example3", fmu_dir=fmu_dir, T=1e-3, stop=0.1, runtime="native")
    monkeypatch.setenv("HGADAPT_LOOP", "python")
    assert run_loop(LoopSpec(**kw))[0].loop == "python"
    assert run_loop(LoopSpec(loop="c", **kw))[0].loop == "c"          # asked for by name: that one
    monkeypatch.setenv("HGADAPT_LOOP", "c")
    assert run_loop(LoopSpec(**kw))[0].loop == "c"
    monkeypatch.setenv("HGADAPT_LOOP", "basic")
    with pytest.raises(HgadaptError, match="HGADAPT_LOOP = 'basic': choose one of c, python"):
        run_loop(LoopSpec(**kw))


SANITIZED_RUN = r"""
import ctypes, sys
import numpy as np
import hgadapt.cosim.master as master
from hgadapt.native.loop_lib import loop_library
from hgadapt.cosim.closed_loop import run_loop
from hgadapt.cosim.loop_spec import LoopSpec
lib = ctypes.CDLL(str(loop_library(extra=sys.argv[3].split(), folder=sys.argv[2])))
lib.hg_loop_check.argtypes = lib.hg_loop_run.argtypes = [ctypes.POINTER(master._HgLoop)]
master._C_LIBRARY = (lib, None)
version = int(sys.argv[5])
third = {"path": sys.argv[4], "y": "position", "u": "force", "y_d": ["velocity"], "y_depends_on_u": False,
         "parameters": {"a": 1.0, "c": 2.0, "x0": 0.5, "discard_after": 0.5}}
cases = [dict(target="example3", T=1e-3, stop=0.3, y0=0.2, delay=2, noise=1e-3, record="full"),
         dict(target="example2", T=1e-2, stop=1.0, plant_fmu=third, delay=1, noise=1e-3)]    # refuses a step
if version == 3:                    # and an FMI 3.0 plant that refuses one
    cases.append(dict(target=sys.argv[6], T=1e-2, stop=2.0, y0=0.5, plant={"k3": -50.0}, delay=1, noise=1e-3))
failed = 0
for ordering in master.ORDERINGS:
    for kw in cases:
        runs = [run_loop(LoopSpec(fmu_dir=sys.argv[1], runtime="native", fmi_version=version, ordering=ordering,
                                  loop=loop, **kw))[0] for loop in ("python", "c")]
        assert [r.loop for r in runs] == ["python", "c"]
        for name in runs[0].result.names:
            assert np.array_equal(runs[0].result[name], runs[1].result[name]), name
        assert runs[0].report == runs[1].report
        failed += runs[1].failed
assert failed == (len(cases) - 1) * len(master.ORDERINGS), failed
print("sanitized loop ok")
"""


@pytest.mark.parametrize("fmi_version", [2, 3])
def test_the_c_loop_under_address_and_undefined_behaviour_sanitizers(fmu_dir, third_party, tmp_path, fmi_version):
    """hg_loop.c compiled with -fsanitize=address,undefined (the runtime preloaded) runs every ordering,
    with delays, noise, Boolean reads (FMI 3.0: fmi3GetBoolean) and refused steps (a mixed loop whose
    FMI 2.0 third-party plant refuses one; FMI 3.0: also our plant), with no sanitizer report and the
    Python loop's results."""
    import subprocess
    import sys
    for target in ("example3", "example2") + ((DUFFING,) if fmi_version == 3 else ()):            # built
        run_loop(LoopSpec(target=target, fmu_dir=fmu_dir, T=1e-2, stop=0.02, runtime="native",
                          fmi_version=fmi_version))
    libasan = subprocess.run(["cc", "-print-file-name=libasan.so"], capture_output=True, text=True).stdout.strip()
    assert os.path.isfile(libasan), f"no libasan beside cc ({libasan!r})"
    san = "-fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer -g -O1"
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD",)}
    env.update(LD_PRELOAD=libasan, ASAN_OPTIONS="detect_leaks=0:abort_on_error=0:exitcode=99",
               UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1", HGADAPT_CACHE_DIR=str(tmp_path / "cache"))
    out = subprocess.run([sys.executable, "-c", SANITIZED_RUN, fmu_dir, str(tmp_path / "loop"), san, third_party,
                          str(fmi_version), DUFFING], capture_output=True, text=True, env=env, timeout=600)
    assert out.returncode == 0 and "sanitized loop ok" in out.stdout, out.stderr[-3000:]
    assert "runtime error" not in out.stderr and "AddressSanitizer" not in out.stderr, out.stderr[-3000:]


def test_the_c_loop_refuses_a_program_it_has_not_checked():
    import ctypes
    from hgadapt.cosim import master
    lib, _ = master._c_library()
    L = master._HgLoop()
    assert lib.hg_loop_run(ctypes.byref(L)) == -1                 # never checked
    assert lib.hg_loop_check(ctypes.byref(L)) == 2                # h = 0
    L.h = 1e-3
    assert lib.hg_loop_check(ctypes.byref(L)) == 3                # no buffers
    assert lib.hg_loop_run(ctypes.byref(L)) == -1


@pytest.mark.parametrize("name,n,y0", [("example2", 2, 0.5), ("example3", 3, 0.3)])
def test_jacobi_is_the_hand_written_jacobi_loop(fmu_dir, name, n, y0):
    """ordering = "jacobi" in either loop gives the y of test_cosim's plain Jacobi master, bit for bit."""
    from test_cosim import _jacobi
    hand = _jacobi(fmu_dir, name, n, 1e-3, 1000, y0)
    for loop in ("python", "c"):
        run, _ = run_loop(LoopSpec(target=name, fmu_dir=fmu_dir, T=1e-3, stop=1.0, y0=y0, runtime="python",
                                   ordering="jacobi", loop=loop))
        np.testing.assert_array_equal(run.result["y"], hand, err_msg=loop)


def test_ordering_on_the_command_line_and_in_a_config(fmu_dir, tmp_path, capsys):
    import json
    from hgadapt.cli import main
    cfg = tmp_path / "loop.toml"
    cfg.write_text(f'target = "example3"\nfmu_dir = "{fmu_dir}"\nT = 1e-3\nstop = 0.2\nruntime = "native"\n'
                   'ordering = "jacobi"\n')
    assert main(["cosim", str(cfg), "--out", str(tmp_path / "a"), "--no-progress"]) == 0
    assert main(["cosim", str(cfg), "--ordering", "gauss-seidel", "--out", str(tmp_path / "b"), "--no-progress"]) == 0
    specs = [json.loads((tmp_path / d / "summary.json").read_text())["spec"] for d in "ab"]
    assert [s["ordering"] for s in specs] == ["jacobi", "gauss-seidel"]
    capsys.readouterr()
    assert main(["cosim", "example3", "--ordering", "sideways"]) == 2
    assert "argument --ordering: invalid choice: 'sideways'" in capsys.readouterr().err
    cfg.write_text('target = "example3"\nordering = "sideways"\n')
    assert main(["cosim", str(cfg)]) == 2
    assert "ordering = 'sideways': choose one of gauss-seidel, jacobi, jacobi-initial-exchange" in capsys.readouterr().err


def test_ctrl_c_between_chunks_stops_the_c_loop_and_frees_the_fmus(fmu_dir):
    """SIGINT arrives while the C loop steps: Python raises KeyboardInterrupt at the next chunk
    boundary (4096 steps), and the master terminates and frees every FMU on the way out."""
    import signal
    from hgadapt.cosim.fmu import FMUInstance
    from hgadapt.cosim.master import Connection, Master
    from hgadapt.cosim.provision import ensure_fmus
    paths = ensure_fmus("example3", fmu_dir, "native")
    fmus = {n: FMUInstance(p, f"sigint_{n}") for n, p in paths.items()}
    conns = [Connection("plant.y", "controller.y"), Connection("controller.u", "plant.u")]
    conns += [Connection(f"reference.{v}", f"controller.{v}") for v in ("yr", "yr_d1", "yr_d2", "yr_d3")]
    master = Master(fmus, conns, 1e-4, {"y": "plant.y"}, loop="c")
    seen = []

    def progress(k, n):
        seen.append(k)
        if k == 4096:
            signal.raise_signal(signal.SIGINT)      # as Ctrl-C: handled when C hands back to Python
    with pytest.raises(KeyboardInterrupt):
        master.run(100.0, parameters={"plant": {"y0": 0.2}}, progress=progress)
    assert seen == [0, 4096]                          # it stopped at the next chunk boundary
    assert all(f.freed for f in fmus.values())


FALLBACK_RUN = r"""
import sys
from hgadapt.cosim.closed_loop import run_loop
from hgadapt.cosim.loop_spec import LoopSpec
for version in (2, 2, 3):
    run, _ = run_loop(LoopSpec(target="example3", fmu_dir=sys.argv[1], T=1e-3, stop=0.05, runtime="native",
                               fmi_version=version))
    print(run.loop, run.failed)
"""


def test_without_a_compiler_the_python_loop_runs_with_a_one_line_note(fmu_dir, tmp_path):
    import subprocess
    import sys
    for version in (2, 3):                                                                          # built
        run_loop(LoopSpec(target="example3", fmu_dir=fmu_dir, T=1e-3, stop=0.01, runtime="native", fmi_version=version))
    env = dict(os.environ, HGADAPT_CC="no-such-cc", HGADAPT_CACHE_DIR=str(tmp_path / "empty_cache"))
    env.pop("HGADAPT_LOOP", None)
    out = subprocess.run([sys.executable, "-c", FALLBACK_RUN, fmu_dir], capture_output=True, text=True, env=env,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["python", "False"] * 3                 # FMI 3.0 too
    notes = [ln for ln in out.stderr.splitlines() if "steps in Python" in ln]
    assert notes == ["hgadapt: note: the co-simulation master steps in Python (slower), no C loop: "
                     "HGADAPT_CC = 'no-such-cc' is not a command on PATH"], out.stderr


# ------------------------------------------------------------------ FMI 3.0 FMUs in the C loop

DUFFING = os.path.join(REPO, "tests", "plants", "duffing.py")       # k3 < 0: a softening spring that escapes


@pytest.mark.parametrize("target", ["example1", "example2", "example3", USER_DESIGN, THIRD_ORDER_ZERO])
def test_the_fmi3_c_loop_equals_the_fmi3_python_loop_and_the_fmi2_c_loop_with_delay_and_noise(fmu_dir, target):
    """FMI 3.0 FMUs through the C loop (fmi3GetFloat64/SetFloat64/GetBoolean, fmi3DoStep) give the Python
    loop's rows and report bit for bit, and the FMI 2.0 C loop's rows (the same engine behind both versions)."""
    kw = dict(target=target, fmu_dir=fmu_dir, T=1e-3, stop=2.0, y0=0.2, delay=1, noise=1e-3, seed=5, runtime="native")
    a, b = both(dict(kw, fmi_version=3))
    assert not a.failed and len(a.result) == 2001
    assert np.any(a.result["y_measured"] != a.result["y"])            # the noise is there
    assert_same(a, b)
    two, info = run_loop(LoopSpec(loop="c", **kw))
    assert two.loop == "c" and all(p.endswith("_native.fmu") for p in info["paths"].values())
    for name in two.result.names:
        assert two.result[name].tobytes() == b.result[name].tobytes(), name


def test_every_ordering_is_the_same_in_both_loops_with_fmi3_fmus(fmu_dir):
    kw = dict(target="example3", fmu_dir=fmu_dir, T=1e-3, stop=1.0, y0=0.2, delay=2, noise=1e-3, runtime="native",
              fmi_version=3, method="backward_euler")
    for ordering in ORDERINGS:
        a, b = both(dict(kw, ordering=ordering))
        assert not a.failed and len(a.result) == 1001
        assert_same(a, b)


def test_a_loop_mixing_fmi2_and_fmi3_fmus_is_the_same_in_both_loops(fmu_dir, third_party):
    """FMI 3.0 controller and reference with the third-party FMI 2.0 plant (which refuses a step at
    t = 2.91); and FMI 2.0 controller and reference with our FMI 3.0 plant."""
    plant = {"path": third_party, "y": "position", "u": "force", "y_d": ["velocity"], "y_depends_on_u": False,
             "parameters": {"a": 1.0, "c": 2.0, "x0": 0.5, "discard_after": 2.91}}
    kw = dict(target="example2", fmu_dir=fmu_dir, T=1e-2, stop=5.0, noise=1e-3, delay=1, runtime="native")
    a, b = both(dict(kw, plant_fmu=plant, fmi_version=3))
    f = b.report["failure"]
    assert b.failed and f["fmu"] == "plant" and f["status"] == "Discard" and f["function"] == "fmi2DoStep"
    assert abs(f["time"] - 2.91) < 1e-9 and len(b.result) == 292
    assert_same(a, b)
    _, info = run_loop(LoopSpec(target="example2", fmu_dir=fmu_dir, runtime="native", fmi_version=3, stop=1e-2))
    plant3 = {"path": info["paths"]["plant"], "y": "y", "u": "u", "y_d": ["y_d1"], "parameters": {"y0": 0.3}}
    a, b = both(dict(kw, stop=1.0, plant_fmu=plant3))
    assert not a.failed and len(a.result) == 101 and b.result["y"][0] == 0.3
    assert np.any(np.diff(b.result["y"]) != 0)
    assert_same(a, b)


def test_an_fmi3_step_refused_mid_run_gives_the_same_report_and_rows_from_both_loops(fmu_dir):
    """The Duffing plant with a softening spring (k3 = -50) escapes: its fmi3DoStep refuses the step from
    t = 1.69 (fmi3Discard, terminateSimulation true), as the rows and the report of both loops say."""
    a, b = both(dict(target=DUFFING, fmu_dir=fmu_dir, T=1e-2, stop=5.0, y0=0.5, plant={"k3": -50.0}, noise=1e-3,
                     delay=1, runtime="native", fmi_version=3))
    f = b.report["failure"]
    assert b.failed and f["fmu"] == "plant" and f["status"] == "Discard" and f["function"] == "fmi3DoStep"
    assert f["message"] == "plant: fmi3DoStep(t = 1.69, h = 0.01) returned Discard"
    assert abs(f["time"] - 1.69) < 1e-9 and f["log"][-1].startswith("t = 1.69: the plant state became non-finite")
    assert len(b.result) == 170 and b.result.time[-1] == f["time"]      # rows up to t = 1.69, kept
    assert_same(a, b)


def _fmi3_master(fmu_dir, target, n, loop, prefix, step=1e-2):
    from hgadapt.cosim.fmu import FMUInstance
    from hgadapt.cosim.master import Connection, Master
    from hgadapt.cosim.provision import ensure_fmus
    paths = ensure_fmus(target, fmu_dir, "native", 3)
    fmus = {name: FMUInstance(p, f"{prefix}_{name}") for name, p in paths.items()}
    assert all(f.fmi_version == 3 for f in fmus.values())
    conns = [Connection("plant.y", "controller.y"), Connection("controller.u", "plant.u")]
    conns += [Connection(f"reference.{v}", f"controller.{v}") for v in ["yr"] + [f"yr_d{i}" for i in range(1, n + 1)]]
    record = {"y": "plant.y", "u": "controller.u", "v_saturated": "controller.v_saturated",
              "invalid_samples": "controller.invalid_samples"}                 # Float64, Boolean, Int32
    return fmus, Master(fmus, conns, step, record, loop=loop)


def test_the_c_loop_hands_fmi3_step_outputs_to_the_fmus_cells_as_the_python_loop_does(fmu_dir):
    """After the refused step the plant's fmi3DoStep outputs (FMUInstance.step_outputs) say terminateSimulation
    and lastSuccessfulTime = 1.72 in either loop; the controller's say it ended its step at 1.73."""
    cells, runs = {}, {}
    for loop in ("python", "c"):
        fmus, master = _fmi3_master(fmu_dir, DUFFING, 2, loop, f"cells_{loop}")
        assert fmus["controller"].fmi_types["invalid_samples"] == "Int32"
        runs[loop] = run = master.run(5.0, parameters={"plant": {"y0": 0.5, "k3": -50.0}})
        assert run.loop == loop and run.failed and run.report["failure"]["function"] == "fmi3DoStep"
        assert all(f.freed for f in fmus.values())
        cells[loop] = {n: [c.value for c in fmus[n].step_outputs] for n in ("controller", "plant")}
    assert cells["c"] == cells["python"]
    assert_same(runs["python"], runs["c"])
    assert len(runs["c"].result) == 173 and runs["c"].result["v_saturated"].any()     # the Boolean read moves
    assert cells["c"]["plant"] == [False, True, False, pytest.approx(1.72, abs=1e-12)]
    assert cells["c"]["controller"] == [False, False, False, pytest.approx(1.73, abs=1e-12)]


def test_the_c_loop_refuses_an_fmi3_program_with_a_missing_cell_or_a_call_of_the_wrong_version(fmu_dir):
    """hg_loop_check: an FMI 3.0 step without its output cells (code 10), a call made with the other
    version's kind or naming another FMU than its component's (code 7)."""
    import ctypes
    from hgadapt.cosim import master as m
    fmus, master = _fmi3_master(fmu_dir, "example2", 2, "c", "check")
    try:
        for inst in fmus.values():
            inst.initialize(0.0, parameters={"y0": 0.2} if inst is fmus["plant"] else None)
        loop = m._Loop(master, 11, False, [], lambda t: None, {n: 0 for n in fmus}, None, "c")
        L, lib = loop.L, loop.lib
        L.t0, L.h, L.k1, L.cap = 0.0, 1e-2, 10, 11
        assert lib.hg_loop_check(ctypes.byref(L)) == 0
        steps = ctypes.cast(L.steps, ctypes.POINTER(m._HgStep))
        cell, steps[1].terminate_simulation = steps[1].terminate_simulation, None
        assert lib.hg_loop_check(ctypes.byref(L)) == 10
        assert lib.hg_loop_run(ctypes.byref(L)) == -1
        steps[1].terminate_simulation = cell
        calls = ctypes.cast(L.calls, ctypes.POINTER(m._HgCall))
        kinds = [calls[c].kind for c in range(L.n_calls)]
        assert kinds[:2] == [7, 6] and set(kinds[2:]) == {4, 5}           # fmi3GetBoolean, fmi3GetInt32, Float64s
        calls[0].kind -= 4                                             # fmi3GetBoolean -> fmi2GetBoolean
        assert lib.hg_loop_check(ctypes.byref(L)) == 7
        calls[0].kind += 4
        assert lib.hg_loop_check(ctypes.byref(L)) == 0
        fmu, calls[0].fmu = calls[0].fmu, (calls[0].fmu + 1) % L.n_fmus   # another FMU's component
        assert lib.hg_loop_check(ctypes.byref(L)) == 7
        calls[0].fmu = fmu
        assert lib.hg_loop_check(ctypes.byref(L)) == 0
    finally:
        for inst in fmus.values():
            inst.free()


def test_ctrl_c_between_chunks_stops_the_fmi3_c_loop_and_frees_the_fmus(fmu_dir):
    """As for FMI 2.0: SIGINT while the C loop steps FMI 3.0 FMUs stops it at the next chunk boundary,
    and every FMU is terminated and freed."""
    import signal
    fmus, master = _fmi3_master(fmu_dir, "example3", 3, "c", "sigint3", step=1e-4)
    seen = []

    def progress(k, n):
        seen.append(k)
        if k == 4096:
            signal.raise_signal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        master.run(100.0, parameters={"plant": {"y0": 0.2}}, progress=progress)
    assert seen == [0, 4096]
    assert all(f.freed for f in fmus.values())
