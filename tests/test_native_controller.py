"""Back-to-back tests: the native (C) controller against its executable specification, SampledController.

Issue 8, "One source for each equation":

(a) random single samples over the whole parameter space.  ``tests/native/harness.c``
    puts a flat API over ``hg_controller.c`` (sample / advance from a given committed
    state, the observer matrices, the matrix exponential, the law, the clipping to
    Omega_delta); it is compiled per design with the staged sources (the generic C
    without the FMI layer, and the design's generated ``hg_generated.c``) and loaded
    with ctypes.  The same configuration and state are set on a
    :class:`hgadapt.sampled.SampledController`, built from the parameters exactly as
    the Python controller FMU builds it, and every output is compared: all four
    observer methods, output and state feedback, box (Examples 1-3, the pendulum) and
    ball Omega (``tests/native/ball_plant.py``: p = 2, m = 2, math functions, full
    Gamma, g != 0), m = 0, 1, 2, saturation and projection active and inactive (the
    states are drawn so that each happens, and the test asserts it did), NaN and inf
    inputs, a corrected sample at the same instant.  Tolerance: 1e-12 relative
    (``REL``); the C does the same operations in the same order as the Python, so
    the agreement measured is exact (0 ulp) -- the tolerance only leaves room for a
    libm that rounds a transcendental function differently from the one CPython uses.
    Also the refusals where Python raises and C computes inf/NaN (a finite but huge
    measurement overflowing the plant functions, a zero input gain g0 + theta^T g):
    both must refuse the sample alike (these tests found the Python raising, fixed in
    a16ee9b).
(b) closed loops of Examples 1-3 and ``examples/my_plant.py`` over 15 s (Example 1:
    5 s, see LOOPS) with the pythonfmu plant and reference, native controller against
    pythonfmu controller, plus a saturating pendulum run and a state-feedback ZOH run:
    every recorded signal within 1e-9 of its range (measured: identical).

Run with ``-s`` to see the measured agreement (printed at the end of the module).
"""

from __future__ import annotations

import ctypes
import itertools
import math
import random
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from hgadapt import _linalg as la
from hgadapt.design_data import DesignData
from hgadapt.native.build import stage_sources
from hgadapt.native.compiler import find_compiler
from hgadapt.observer import METHODS, ObserverDiscretization, companion_lists
from hgadapt.sampled import SampledController

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
BALL_DESIGN = HERE / "native" / "ball_plant.py"
HARNESS_C = HERE / "native" / "harness.c"
# The generic C the harness needs: the controller and its linear algebra, not the FMI layer.
HARNESS_SOURCES = ["hg_linalg.c", "hg_controller.c", "hg_generated.c"]
DESIGNS = ("example1", "example2", "example3", "pendulum", "ball")
REL = 1e-12          # single samples: relative agreement asked by issue 8
RANGE_REL = 1e-9     # closed loops: agreement relative to each signal's range
METHOD_CODE = {m: i for i, m in enumerate(("forward_euler", "backward_euler", "bilinear", "zoh"))}
MEASURED = {}        # what was measured, printed at the end (pytest -s)


@pytest.fixture(scope="module", autouse=True)
def _print_measured():
    """At the end of the module, print what was measured (visible with pytest -s)."""
    yield
    for key in sorted(MEASURED):
        row = ", ".join(f"{k} {v:.3g}" for k, v in sorted(MEASURED[key].items()))
        print(f"\n[{key}] {row}")


def _record(key, name, value):
    table = MEASURED.setdefault(key, {})
    table[name] = max(table.get(name, 0.0), value)


def rel_diff(a, b):
    """|a - b| / max(|a|, |b|); 0 for equal values and for two NaNs, inf against anything else."""
    a, b = float(a), float(b)
    if a == b or (math.isnan(a) and math.isnan(b)):
        return 0.0
    if math.isnan(a) or math.isnan(b) or math.isinf(a) or math.isinf(b):
        return math.inf
    return abs(a - b) / max(abs(a), abs(b))


# --------------------------------------------------------------------------- the harness
D = ctypes.c_double
I = ctypes.c_int
PD = ctypes.POINTER(D)
PI = ctypes.POINTER(I)


def _darr(values, size=None):
    values = [float(v) for v in values]
    size = max(len(values), 1) if size is None else size
    return (D * size)(*(values + [0.0] * (size - len(values))))


class Harness:
    """The C controller of one design (tests/native/harness.c) and its Python twin's data."""

    def __init__(self, lib_path, prep):
        lib = ctypes.CDLL(str(lib_path))
        for name in ("hgt_reset", "hgt_step", "hgt_config", "hgt_observer", "hgt_clip", "hgt_law"):
            getattr(lib, name).restype = I
        lib.hgt_expm.restype = None
        self.lib = lib
        lay = (I * 11)()
        lib.hgt_layout(lay)
        (self.N, self.P, self.o_q, self.o_th, self.o_z, self.o_scal, self.o_flags, self.o_ehat, self.o_held,
         self.L, self.la_max) = list(lay)
        dz = (I * 4)()
        lib.hgt_design(dz)
        self.n, self.m, self.p, ball = list(dz)
        self.prep = prep
        self.data = prep.design.data()
        self.plant = prep.design.plant
        self.omega = self.plant.omega
        self.ball = bool(ball)
        assert (self.n, self.m, self.p) == (self.data.n, self.data.m, self.data.p)
        assert self.ball == (self.omega.kind == "ball")

    # -- configuration, the way the controller FMU takes its parameters
    def _cfg_args(self, cfg):
        p = self.p
        head = _darr([METHOD_CODE[cfg["method"]], 1.0 if cfg["mode"] == "state" else 0.0, cfg["T"],
                      cfg["epsilon"], cfg["S"]])
        return (head, _darr(cfg["S_i"], self.P), _darr(cfg["gamma"], self.P),
                (I * self.P)(*([int(bool(a)) for a in cfg["adapt"]] + [0] * (self.P - p))),
                _darr(cfg["theta_hat0"], self.P), _darr(cfg["q0"], self.N))

    def python(self, cfg):
        """The SampledController of ``cfg`` (as hgadapt/fmu/controller.py builds it)."""
        base = self.data
        gamma = [list(row) for row in base.gamma]
        for i in range(self.p):
            gamma[i][i] = cfg["gamma"][i]
        data = DesignData(base.plant, base.K, base.Pb, cfg["S"], cfg["S_i"], gamma, base.alpha, cfg["epsilon"],
                          cfg["adapt"], cfg["theta_hat0"], name=base.name)
        return SampledController(data, cfg["T"], method=cfg["method"], mode=cfg["mode"], q0=cfg["q0"])

    # -- state: the flat layout of harness.c <-> SampledController.get_state()
    def pack(self, st):
        a = [0.0] * self.L
        n, m, p, N = self.n, self.m, self.p, self.N
        a[0] = float(st["k"])
        for i in range(n):
            a[self.o_q + i] = st["q"][i]
            a[self.o_ehat + i] = st["e_hat"][i]
            a[self.o_held + i] = st["held"][0][i]
        for i in range(m):
            a[self.o_z + i] = st["z"][i]
        for i in range(p):
            a[self.o_th + i] = st["theta_hat"][i]
        s = self.o_scal
        a[s:s + 5] = [st["e1_prev"], float(st["_have_prev"]), float(st["_invalid_count"]), st["v"], st["u"]]
        f = self.o_flags
        a[f:f + 4] = [float(st[k]) for k in ("v_saturated", "phi_saturated", "projecting", "measurement_invalid")]
        h = self.o_held + N
        a[h:h + 5] = [float(st["held"][1]), float(st["held"][2])] + [float(b) for b in st["held"][3:6]]
        return _darr(a, self.L)

    def unpack(self, arr):
        a = list(arr)
        n, m, p, N = self.n, self.m, self.p, self.N
        s, f, h = self.o_scal, self.o_flags, self.o_held + N
        return {
            "k": int(a[0]), "q": a[self.o_q:self.o_q + n], "theta_hat": a[self.o_th:self.o_th + p],
            "z": a[self.o_z:self.o_z + m], "e1_prev": a[s], "_have_prev": bool(a[s + 1]),
            "_invalid_count": int(a[s + 2]), "v": a[s + 3], "u": a[s + 4],
            "v_saturated": bool(a[f]), "phi_saturated": bool(a[f + 1]), "projecting": bool(a[f + 2]),
            "measurement_invalid": bool(a[f + 3]), "e_hat": a[self.o_ehat:self.o_ehat + n],
            "held": [a[self.o_held:self.o_held + n], a[h], a[h + 1], bool(a[h + 2]), bool(a[h + 3]),
                     bool(a[h + 4])],
        }

    # -- calls
    def reset(self, cfg):
        out = _darr([], self.L)
        rc = self.lib.hgt_reset(*self._cfg_args(cfg), out)
        return rc, self.unpack(out)

    def step(self, cfg, state, y, yR, x_meas, advance=True, first=None):
        """C: (rc, state after the sample, invalid_samples, state after the advance)."""
        after_s, after_a = _darr([], self.L), _darr([], self.L)
        inv = ctypes.c_long(0)
        xm = None if x_meas is None else _darr(x_meas, self.N)
        if first is None:
            res, y2, yR2, xm2 = 0, 0.0, _darr([0.0] * (self.n + 1)), None
        else:
            res, y2, yR2 = 1, first[0], _darr(first[1])
            xm2 = None if first[2] is None else _darr(first[2], self.N)
        rc = self.lib.hgt_step(*self._cfg_args(cfg), self.pack(state), I(res), D(y2), yR2, xm2, D(y), _darr(yR),
                               xm, I(int(advance)), after_s, ctypes.byref(inv), after_a)
        return rc, self.unpack(after_s), inv.value, (self.unpack(after_a) if advance else None)

    def config(self, cfg):
        n, m = self.n, self.m
        F, G0, G1, sc, tp = _darr([], n * n), _darr([], n), _darr([], n), _darr([], n), _darr([], m + 2)
        rc = self.lib.hgt_config(*self._cfg_args(cfg), F, G0, G1, sc, tp)
        return rc, np.array(list(F)).reshape(n, n), list(G0), list(G1), list(sc), list(tp)

    def observer(self, alpha, epsilon, T, method):
        n = len(alpha)
        F, G0, G1 = _darr([], n * n), _darr([], n), _darr([], n)
        rc = self.lib.hgt_observer(I(n), _darr(alpha), D(epsilon), D(T), I(METHOD_CODE[method]), F, G0, G1)
        return rc, np.array(list(F)).reshape(n, n), list(G0), list(G1)

    def expm(self, A):
        A = np.asarray(A, dtype=float)
        n = A.shape[0]
        E = _darr([], n * n)
        self.lib.hgt_expm(I(n), _darr(A.ravel()), E)
        return np.array(list(E)).reshape(n, n)

    def clip(self, cfg, theta):
        th = _darr(theta, self.P)
        rc = self.lib.hgt_clip(*self._cfg_args(cfg), th)
        assert rc == 0
        return list(th)[:self.p]

    def law(self, cfg, e, z, yR, th):
        out, flags = _darr([], 1 + self.p), (I * 3)()
        rc = self.lib.hgt_law(*self._cfg_args(cfg), _darr(e), _darr(z, self.N), _darr(yR), _darr(th, self.P),
                              out, flags)
        assert rc == 0
        o = list(out)
        return o[0], o[1:1 + self.p], bool(flags[0]), bool(flags[1]), bool(flags[2])


@pytest.fixture(scope="module")
def harnesses(prepared, tmp_path_factory):
    """design key -> Harness: the staged sources of each design compiled with harness.c."""
    from hgadapt.staging import Prepared
    preps = dict(prepared)
    preps["ball"] = Prepared(str(BALL_DESIGN))
    cc = find_compiler()
    root = tmp_path_factory.mktemp("native_harness")
    jobs = {}
    for key in DESIGNS:
        folder = root / key
        stage_sources(preps[key], "controller", folder)
        src = folder / "sources"
        jobs[key] = ([src / s for s in HARNESS_SOURCES] + [HARNESS_C], [src], folder / f"harness_{key}.so")
    with ThreadPoolExecutor(max_workers=len(jobs)) as pool:          # the compiles are subprocesses
        libs = dict(zip(jobs, pool.map(lambda job: cc.compile(*job), jobs.values())))
    out = {key: Harness(libs[key], preps[key]) for key in DESIGNS}
    return out


# --------------------------------------------------------------------------- random cases
def _loguniform(rng, lo, hi):
    return math.exp(rng.uniform(math.log(lo), math.log(hi)))


def random_config(h, rng, method, mode):
    """Parameters over their whole range (theta_hat0 inside Omega, as the FMU demands)."""
    p, n = h.p, h.n
    base = h.data
    eps = _loguniform(rng, 0.002, 0.2)
    # T / epsilon from well inside to far outside forward Euler's stability limit.
    T = eps * _loguniform(rng, 0.01, 5.0)
    gamma = []
    for i in range(p):
        off = sum(abs(base.gamma[i][j]) for j in range(p) if j != i)
        gamma.append(off + _loguniform(rng, 0.05, 50.0))       # diagonally dominant: Gamma stays p.d.
    return {"method": method, "mode": mode, "T": T, "epsilon": eps, "S": _loguniform(rng, 0.1, 200.0),
            "S_i": [_loguniform(rng, 0.01, 100.0) for _ in range(p)], "gamma": gamma,
            "adapt": [rng.random() < 0.8 for _ in range(p)], "theta_hat0": random_theta(h, rng, "inside"),
            "q0": [rng.gauss(0.0, 1.0) * eps ** i for i in range(n)]}


def random_theta(h, rng, where):
    """A point of Omega ("inside"), of Omega_delta outside Omega ("boundary"), of a box around Omega_delta
    ("anywhere"), or exactly on the boundary of Omega or Omega_delta ("edge")."""
    om = h.omega
    if where == "edge":                 # exactly on the boundary of Omega or of Omega_delta
        if om.kind == "ball":
            th = [0.0] * h.p
            th[rng.randrange(h.p)] = rng.choice([1.0, -1.0]) * math.sqrt(rng.choice([om.k, om.k + om.delta]))
            return th
        return [rng.choice([a, b, a - om.delta, b + om.delta, 0.5 * (a + b)]) for a, b in zip(om.lower, om.upper)]
    if om.kind == "ball":
        d = [rng.gauss(0.0, 1.0) for _ in range(h.p)]
        nd = math.sqrt(sum(v * v for v in d))
        if where == "inside":
            r = math.sqrt(om.k) * rng.random() ** (1.0 / h.p)
        elif where == "boundary":
            r = math.sqrt(om.k + om.delta * rng.uniform(0.001, 1.0))
        else:
            r = math.sqrt(om.k + om.delta) * rng.uniform(0.0, 1.5)
        return [r * v / nd for v in d]
    th = []
    for a, b in zip(om.lower, om.upper):
        if where == "inside":
            th.append(rng.uniform(a, b))
        elif where == "boundary":
            th.append(rng.choice([b + om.delta * rng.uniform(0.001, 1.0), a - om.delta * rng.uniform(0.001, 1.0),
                                  rng.uniform(a, b)]))
        else:
            th.append(rng.uniform(a - 1.5 * om.delta, b + 1.5 * om.delta))
    return th


def _bad(rng):
    return rng.choice([math.nan, math.inf, -math.inf])


def random_case(h, rng, cfg):
    """A committed state and the inputs of one sample; errors from tiny (no saturation) to huge."""
    n, m = h.n, h.m
    eps = cfg["epsilon"]
    big = _loguniform(rng, 1e-4, 1e3)                     # size of the tracking error
    where = rng.choice(["inside", "boundary", "boundary", "anywhere", "edge"])
    held_e = [rng.gauss(0.0, 1.0) for _ in range(n)]
    held_v = rng.uniform(-cfg["S"], cfg["S"])
    z = [rng.gauss(0.0, 1.0) for _ in range(m)]
    flags = [rng.random() < 0.5 for _ in range(3)]
    st = {"k": rng.randrange(0, 10 ** 6), "q": [rng.gauss(0.0, big) * eps ** i for i in range(n)],
          "theta_hat": random_theta(h, rng, where), "z": z, "e1_prev": rng.gauss(0.0, big),
          "_have_prev": rng.random() < 0.8, "_invalid_count": rng.randrange(0, 5), "e_hat": list(held_e),
          "v": held_v, "u": z[0] if m else held_v, "v_saturated": flags[0], "phi_saturated": flags[1],
          "projecting": flags[2], "measurement_invalid": rng.random() < 0.2,
          "held": [list(held_e), held_v, z[0] if m else held_v] + flags}
    yR = [rng.uniform(-1.0, 1.0) for _ in range(n + 1)]
    y = yR[0] + rng.gauss(0.0, big)
    x_meas = [yR[i] + rng.gauss(0.0, big) for i in range(n)]
    x_meas[0] = y
    if rng.random() < 0.08:             # at rest on the reference: e = 0 exactly, so phi = 0
        st["q"] = [0.0] * n
        st["e1_prev"] = 0.0
        y = yR[0]
        x_meas = list(yR[:n])
    r = rng.random()
    if r < 0.06:
        y = _bad(rng)
    elif r < 0.12:
        yR[rng.randrange(n + 1)] = _bad(rng)
    elif r < 0.18:
        x_meas[rng.randrange(n)] = _bad(rng)     # only refused in state feedback
    return st, y, yR, x_meas


def compare_state(key, tag, c, py, stage):
    """Every field of two states: reals within REL, integers and flags exactly."""
    for name in ("k", "_have_prev", "_invalid_count", "v_saturated", "phi_saturated", "projecting",
                 "measurement_invalid"):
        assert c[name] == py[name], f"{tag} {stage}: {name} C {c[name]} Python {py[name]}"
    for name in ("q", "theta_hat", "z", "e_hat"):
        assert len(c[name]) == len(py[name])
        for i, (a, b) in enumerate(zip(c[name], py[name])):
            d = rel_diff(a, b)
            _record(key, f"{name}[{stage}]", d)
            assert d <= REL, f"{tag} {stage}: {name}_{i + 1} C {a!r} Python {b!r} (rel {d:.3g})"
    for name in ("e1_prev", "v", "u"):
        d = rel_diff(c[name], py[name])
        _record(key, f"{name}[{stage}]", d)
        assert d <= REL, f"{tag} {stage}: {name} C {c[name]!r} Python {py[name]!r} (rel {d:.3g})"
    ch, ph = c["held"], py["held"]
    for i, (a, b) in enumerate(zip(ch[0], ph[0])):
        assert rel_diff(a, b) <= REL, f"{tag} {stage}: held e_hat_{i + 1} C {a!r} Python {b!r}"
    for j, name in ((1, "v"), (2, "u")):
        assert rel_diff(ch[j], ph[j]) <= REL, f"{tag} {stage}: held {name} C {ch[j]!r} Python {ph[j]!r}"
    assert [bool(b) for b in ch[3:]] == [bool(b) for b in ph[3:]], f"{tag} {stage}: held flags"


def python_step(ctrl, st, y, yR, x_meas, first=None):
    """Python: (state after the sample, invalid_samples, state after the advance, (u, v) returned)."""
    ctrl.set_state(st)
    xm = x_meas if ctrl.mode == "state" else None
    if first is not None:
        ctrl.sample(first[0], first[1], first[2] if ctrl.mode == "state" else None)
    uv = ctrl.sample(y, yR, xm)
    after_s = ctrl.get_state()
    inv = ctrl.invalid_samples
    ctrl.advance()
    return after_s, inv, ctrl.get_state(), uv


CASES_PER_CONFIG = 8
CONFIGS = 30


@pytest.mark.parametrize("mode", ["output", "state"])
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("key", DESIGNS)
def test_random_samples(harnesses, key, method, mode):
    """Random configurations and states: one sample and its advance, C against Python."""
    h = harnesses[key]
    rng = random.Random(f"{key}-{method}-{mode}")
    seen = {f: set() for f in ("v_saturated", "phi_saturated", "projecting", "measurement_invalid")}
    count = 0
    for ci in range(CONFIGS):
        cfg = random_config(h, rng, method, mode)
        ctrl = h.python(cfg)
        # the initial state (reset) first
        rc, c0 = h.reset(cfg)
        assert rc == 0
        compare_state(key, f"{key} {method} {mode} config {ci}", c0, ctrl.get_state(), "reset")
        for k in range(CASES_PER_CONFIG):
            st, y, yR, x_meas = random_case(h, rng, cfg)
            first = None
            if rng.random() < 0.15:          # a corrected sample at the same instant
                first = (y + 0.5, [v * 0.9 for v in yR], [v + 0.1 for v in x_meas])
                if rng.random() < 0.3:
                    first = (math.nan,) + first[1:]
            tag = f"{key} {method} {mode} config {ci} case {k}"
            rc, cs, cinv, ca = h.step(cfg, st, y, yR, x_meas if mode == "state" else None, first=first)
            assert rc == 0, f"{tag}: hg_ctrl_configure failed"
            ps, pinv, pa, (pu, pv) = python_step(ctrl, st, y, yR, x_meas, first)
            compare_state(key, tag, cs, ps, "sample")
            assert cinv == pinv, f"{tag}: invalid_samples C {cinv} Python {pinv}"
            assert rel_diff(cs["u"], pu) <= REL and rel_diff(cs["v"], pv) <= REL, f"{tag}: returned (u, v)"
            compare_state(key, tag, ca, pa, "advance")
            # what a sample guarantees whatever comes in
            assert abs(cs["v"]) <= cfg["S"], f"{tag}: |v| > S"
            if not cs["measurement_invalid"] or h.omega.contains(st["theta_hat"], enlarged=True):
                assert h.omega.contains(ca["theta_hat"], enlarged=True, tol=1e-12), f"{tag}: theta_hat off Omega_delta"
            for f in seen:
                seen[f].add(cs[f])
            count += 1
    # the draws must have exercised both sides of every branch
    for f, vals in seen.items():
        assert vals == {False, True}, f"{key} {method} {mode}: {f} was only ever {vals}"
    MEASURED.setdefault(key, {})
    MEASURED[key]["cases"] = MEASURED[key].get("cases", 0) + count


@pytest.mark.parametrize("key", DESIGNS)
def test_sequences(harnesses, key):
    """Runs of 300 samples, C and Python each carrying its own state, so that any difference would accumulate."""
    h = harnesses[key]
    rng = random.Random(f"seq-{key}")
    for method in METHODS:
        for mode in ("output", "state"):
            cfg = random_config(h, rng, method, mode)
            cfg["T"] = cfg["epsilon"] * 0.2
            ctrl = h.python(cfg)
            rc, cst = h.reset(cfg)
            assert rc == 0
            n = h.n
            for k in range(300):
                t = k * cfg["T"]
                yR = [0.3 * math.sin(t + 0.5 * math.pi * i) for i in range(n + 1)]
                y = 0.2 * math.cos(1.3 * t) + 0.1
                x_meas = [y] + [0.2 * math.cos(1.3 * t + 0.5 * math.pi * i) * 1.3 ** i for i in range(1, n)]
                if k % 37 == 5:
                    y = math.nan
                rc, cs, cinv, cst = h.step(cfg, cst, y, yR, x_meas if mode == "state" else None)
                ctrl.sample(y, yR, x_meas if mode == "state" else None)
                ps = ctrl.get_state()
                assert ctrl.invalid_samples == cinv
                ctrl.advance()
                tag = f"{key} {method} {mode} sequence step {k}"
                compare_state(key, tag, cs, ps, "sample")
                compare_state(key, tag, cst, ctrl.get_state(), "advance")


@pytest.mark.parametrize("key", DESIGNS)
def test_law_and_clip(harnesses, key):
    """hg_law_evaluate against ControlLaw.evaluate and hg_omega_clip against Omega.clip, far outside too."""
    h = harnesses[key]
    rng = random.Random(f"law-{key}")
    n, m = h.n, h.m
    flags = set()
    for _ in range(400):
        cfg = random_config(h, rng, "forward_euler", "output")
        law = h.python(cfg).law
        big = _loguniform(rng, 1e-4, 1e3)
        e = [rng.gauss(0.0, big) for _ in range(n)]
        z = [rng.gauss(0.0, 1.0) for _ in range(m)]
        yR = [rng.uniform(-1.0, 1.0) for _ in range(n + 1)]
        th = random_theta(h, rng, rng.choice(["inside", "boundary", "anywhere"]))
        cv, cth, cvs, cps, cpr = h.law(cfg, e, z, yR, th)
        pv, pth, pvs, pps, ppr = law.evaluate(e, z, yR, th)
        assert (cvs, cps, cpr) == (pvs, pps, ppr)
        flags.add((cvs, cps, cpr))
        assert rel_diff(cv, pv) <= REL, (cv, pv)
        _record(key, "law v", rel_diff(cv, pv))
        for a, b in zip(cth, pth):
            assert rel_diff(a, b) <= REL, (cth, pth)
            _record(key, "law theta_dot", rel_diff(a, b))
        far = [t * _loguniform(rng, 0.5, 100.0) + rng.gauss(0.0, 1.0) for t in th]
        ct, pt = h.clip(cfg, far), h.omega.clip(far)
        for a, b in zip(ct, pt):
            assert rel_diff(a, b) <= REL, (far, ct, pt)
            _record(key, "clip", rel_diff(a, b))
        assert h.omega.contains(ct, enlarged=True, tol=1e-12)
    assert {f[2] for f in flags} == {False, True} and {f[0] for f in flags} == {False, True}


@pytest.mark.parametrize("key", DESIGNS)
def test_huge_finite_measurement_is_refused_alike(harnesses, key):
    """A finite but huge y (1e150, 1e200, 1.5e308): both refuse the sample and hold, neither raises.

    SampledController documents that "a non-finite law output (an estimate that
    overflowed) is refused like a bad sample"; the C's plant functions return inf or
    NaN there and hg_ctrl_sample refuses the sample.  The Python plant functions of the
    ball design raise instead (OverflowError from ``x[2] ** 3``, ValueError from
    ``math.sin`` of inf): SampledController.sample must refuse the sample all the same
    (it let the exception out until a16ee9b; then the pythonfmu controller failed the
    step where the native one held its outputs).
    """
    h = harnesses[key]
    d = h.data
    cfg = {"method": None, "mode": "output", "T": d.epsilon * 0.2, "epsilon": d.epsilon, "S": d.S,
           "S_i": list(d.S_i), "gamma": [d.gamma[i][i] for i in range(d.p)], "adapt": list(d.adapt),
           "theta_hat0": list(d.theta_hat0), "q0": [0.0] * d.n}
    yR = [0.0] * (h.n + 1)
    for method, big in itertools.product(METHODS, (1e150, 1e200, 1.5e308)):
        cfg["method"] = method
        ctrl = h.python(cfg)
        rc, cst = h.reset(cfg)
        for k in range(3):
            rc, cs, cinv, cst = h.step(cfg, cst, big, yR, None)
            assert rc == 0
            try:
                ctrl.sample(big, yR)
            except (OverflowError, ValueError) as exc:
                pytest.fail(f"{key} {method} y = {big:g}, sample {k}: Python raised {type(exc).__name__}: {exc}; "
                            f"the C refused the sample (measurement_invalid = {cs['measurement_invalid']})")
            ps, pinv = ctrl.get_state(), ctrl.invalid_samples
            ctrl.advance()
            compare_state(key, f"{key} {method} y = {big:g} sample {k}", cs, ps, "sample")
            compare_state(key, f"{key} {method} y = {big:g} sample {k}", cst, ctrl.get_state(), "advance")
            assert cinv == pinv


@pytest.mark.parametrize("key", DESIGNS)
def test_zero_input_gain_is_refused_alike(harnesses, key):
    """theta_hat with g0 + theta_hat^T g = 0 exactly (only outside Omega_delta, through a set state).

    Python's division raises ZeroDivisionError, C's gives inf or NaN: both refuse the sample.
    The designs with m = 0 and g0 = 0 (Examples 1, 2) and the ball design (g0 = 2, g_1 = 0.5)
    have such a theta_hat; the pendulum and Example 3 (g = 0) have none, and there the test
    checks that.
    """
    h = harnesses[key]
    plant = h.plant
    g0, g = plant.g0, list(plant.g)
    idx = [i for i, gi in enumerate(g) if gi != 0.0]
    if not idx:
        assert g0 != 0.0 and key in ("pendulum", "example3")
        return
    i = idx[-1]
    th = [0.0] * h.p
    th[i] = -g0 / g[i]
    assert g0 + sum(t * gi for t, gi in zip(th, g)) == 0.0
    rng = random.Random(f"zero-gain-{key}")
    for method in METHODS:
        for mode in ("output", "state"):
            cfg = random_config(h, rng, method, mode)
            ctrl = h.python(cfg)
            st, y, yR, x_meas = random_case(h, rng, cfg)
            y = yR[0] + 0.3                              # finite inputs, a non-zero error
            x_meas = [y] + [v + 0.2 for v in yR[1:h.n]]
            st["theta_hat"] = list(th)
            rc, cs, cinv, ca = h.step(cfg, st, y, yR, x_meas if mode == "state" else None)
            assert rc == 0
            ps, pinv, pa, _ = python_step(ctrl, st, y, yR, x_meas)
            tag = f"{key} {method} {mode} zero input gain"
            assert cs["measurement_invalid"] and ps["measurement_invalid"], tag
            compare_state(key, tag, cs, ps, "sample")
            compare_state(key, tag, ca, pa, "advance")
            assert cinv == pinv


# --------------------------------------------------------------------------- observer matrices
ALPHAS = {1: [[1.0], [7.5]], 2: [[1.0, 1.0], [2.0, 1.0], [10.0, 25.0]], 3: [[2.0, 4.0, 3.0], [3.0, 3.0, 1.0]],
          4: [[4.0, 6.0, 4.0, 1.0], [2.6131, 3.4142, 2.6131, 1.0]], 6: [[6.0, 15.0, 20.0, 15.0, 6.0, 1.0]]}


@pytest.mark.parametrize("method", METHODS)
def test_observer_matrices(harnesses, method):
    """F, G0, G1 of hg_observer_matrices against ObserverDiscretization, for several (alpha, epsilon, T)."""
    h = harnesses["example3"]
    rng = random.Random(f"obs-{method}")
    for alphas in ALPHAS.values():
        for alpha in alphas:
            for _ in range(6):
                eps = _loguniform(rng, 1e-4, 0.5)
                T = eps * _loguniform(rng, 1e-3, 20.0)
                rc, F, G0, G1 = h.observer(alpha, eps, T, method)
                assert rc == 0
                obs = ObserverDiscretization(alpha, eps, T, method)
                for got, want, what in ((F, np.array(obs.F), "F"), (np.array(G0), np.array(obs.G0), "G0"),
                                        (np.array(G1), np.array(obs.G1), "G1")):
                    d = max((rel_diff(a, b) for a, b in zip(got.ravel(), want.ravel())), default=0.0)
                    _record(f"observer {method}", what, d)
                    assert d <= REL, f"{method} alpha {alpha} eps {eps} T {T}: {what} differs (rel {d:.3g})"
    # the configured controller carries the same matrices, scale and T^k / k!
    for key in DESIGNS:
        hk = harnesses[key]
        cfg = random_config(hk, rng, method, "output")
        rc, F, G0, G1, scale, tpow = hk.config(cfg)
        obs = hk.python(cfg).observer
        assert rc == 0
        assert F.tolist() == obs.F and G0 == obs.G0 and G1 == obs.G1 and scale == obs.scale
        assert tpow == hk.python(cfg)._tpow


def test_zoh_against_scipy(harnesses):
    """The C matrix exponential against scipy.linalg.expm and the ZOH matrices against their definition."""
    import scipy.linalg
    h = harnesses["example3"]
    rng = np.random.default_rng(8)
    worst = 0.0
    for n, alphas in ALPHAS.items():
        for alpha in alphas:
            A, H = companion_lists(alpha)
            A = np.array(A)
            for r in (1e-3, 0.05, 0.3, 1.0, 3.0, 10.0, 40.0):
                E = h.expm(r * A)
                ref = scipy.linalg.expm(r * A)
                d = np.max(np.abs(E - ref)) / max(1.0, np.max(np.abs(ref)))
                worst = max(worst, d)
                assert d <= 1e-12, f"alpha {alpha} r {r}: expm differs from scipy by {d:.3g}"
                # the same numbers as the Python twin (hgadapt._linalg.expm), bit for bit
                assert E.tolist() == la.expm((r * A).tolist())
                # G1 = A^-1 (e^{rA} - I) H  =  int_0^r e^{sA} ds H
                eps = 0.01
                rc, F, G0, G1 = h.observer(alpha, eps, r * eps, "zoh")
                assert rc == 0
                big = scipy.linalg.expm(np.block([[r * A, r * np.array(H)[:, None]], [np.zeros((1, n + 1))]]))
                assert np.allclose(F, ref, rtol=1e-12, atol=1e-14)
                assert np.allclose(G1, big[:n, n], rtol=1e-10, atol=1e-13)
                assert G0 == [0.0] * n
    # random dense matrices of every size the C allows
    for n in range(1, h.la_max + 1):
        for scale in (0.1, 1.0, 5.0):
            A = rng.standard_normal((n, n)) * scale
            E = h.expm(A)
            ref = scipy.linalg.expm(A)
            d = np.max(np.abs(E - ref)) / max(1.0, np.max(np.abs(ref)))
            worst = max(worst, d)
            assert d <= 1e-12, f"random {n}x{n} scale {scale}: expm differs from scipy by {d:.3g}"
    _record("expm", "max |C - scipy| / max(1, |scipy|)", worst)


# --------------------------------------------------------------------------- closed loops
PENDULUM = str(REPO / "examples" / "my_plant.py")
# key -> (target, LoopSpec keywords).  Example 1 runs 5 s, not 15: its default step is
# 1e-4 s (150001 steps in 15 s) and the pythonfmu plant and reference make a 15 s loop
# take about 45 s per runtime (measured: 46.7 s python, 44.9 s native controller; 5 s:
# 14.9 s and 17.4 s).  The last two runs add what the paper's cases do not reach:
# saturation of v and phi with the projection active (the pendulum started at 1 rad
# with the observer at zero peaks), and state feedback with the ZOH observer method.
LOOPS = {"example1": ("example1", dict(stop=5.0)),
         "example2": ("example2", dict(stop=15.0)),
         "example3": ("example3", dict(stop=15.0)),
         "pendulum": (PENDULUM, dict(stop=15.0)),
         "pendulum_saturating": (PENDULUM, dict(stop=15.0, y0=1.0, method="backward_euler")),
         "example2_state_zoh": ("example2", dict(stop=15.0, y0=1.0, method="zoh", mode="state"))}
MUST_SEE = {"pendulum_saturating": ("v_saturated", "phi_saturated", "projecting"), "example1": ("projecting",),
            "example3": ("projecting",)}


@pytest.fixture(scope="module")
def loop_dir(tmp_path_factory):
    return str(tmp_path_factory.mktemp("native_loop_fmus"))


@pytest.mark.parametrize("key", list(LOOPS))
def test_closed_loop_native_equals_python(loop_dir, key, monkeypatch):
    """Loops (15 s; Example 1 5 s) with the pythonfmu plant and reference: every signal within 1e-9 of its range.

    ``runtime="native"`` runs every kind that has a native FMU natively; the plant and
    the reference have one too, so NATIVE_KINDS is narrowed to the controller here:
    the loops differ only in the controller, the thing under test.
    """
    import hgadapt.cosim.provision as provision
    from hgadapt.cosim.closed_loop import run_loop
    from hgadapt.cosim.loop_spec import LoopSpec
    monkeypatch.setattr(provision, "NATIVE_KINDS", ("controller",))     # where ensure_fmus reads it
    runs = {}
    for runtime in ("python", "native"):
        t0 = time.perf_counter()
        target, kw = LOOPS[key]
        run, info = run_loop(LoopSpec(target, fmu_dir=loop_dir, runtime=runtime, **kw))
        _record(f"loop {key}", f"seconds {runtime} (incl. build)", time.perf_counter() - t0)
        assert not run.result.failed, f"{key} {runtime}: {run.result.error}"
        runs[runtime] = run
        paths = info["paths"]
        assert paths["controller"].endswith("_native.fmu") == (runtime == "native")
        assert not paths["plant"].endswith("_native.fmu") and not paths["reference"].endswith("_native.fmu")
    a, b = runs["python"].result.data, runs["native"].result.data
    assert a.dtype.names == b.dtype.names
    stop = LOOPS[key][1]["stop"]
    assert len(a) == len(b) and len(a) >= int(stop / info["T"])
    assert abs(float(a["time"][-1]) - stop) < 1e-9
    worst = 0.0
    for name in a.dtype.names:
        x, y = np.asarray(a[name], dtype=float), np.asarray(b[name], dtype=float)
        rng_ = float(np.max(x) - np.min(x))
        dev = float(np.max(np.abs(x - y)))
        rel = dev / rng_ if rng_ > 0 else (0.0 if dev == 0 else math.inf)
        _record(f"loop {key}", name, rel)
        worst = max(worst, rel)
        assert dev <= RANGE_REL * rng_, f"{key}: {name} differs by {dev:.3g} (range {rng_:.3g})"
    # the loop did something worth comparing: the estimate moved
    assert any(np.ptp(a[f"theta_hat_{i + 1}"]) > 0 for i in range(info["p"]))
    for flag in ("v_saturated", "phi_saturated", "projecting", "measurement_invalid"):
        _record(f"loop {key}", f"samples with {flag}", float(np.count_nonzero(a[flag])))
    for flag in MUST_SEE.get(key, ()):
        assert np.any(a[flag]), f"{key}: {flag} never set; the loop no longer exercises it"
    _record(f"loop {key}", "worst signal / range", worst)
