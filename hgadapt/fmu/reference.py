"""The reference FMU: y_r and its n derivatives, from a sinusoid or a reference model driven by a square wave.

A thin adapter over :class:`hgadapt.reference.Sinusoid` and
:class:`hgadapt.reference.ReferenceModel`.  The sinusoid is evaluated exactly
at each communication point.  The reference model's state is advanced exactly
(its zero-order-hold matrices, computed without numpy) over each step, split at
the square wave's switching times when one falls inside a step; the command is
read at the communication point itself (at a switching time: the new value).
A user's expression reference (``kind: "expression"``,
:class:`hgadapt.reference.ExpressionReference`) is evaluated at each
communication point from the expression strings of its data (y_r and each
derivative), compiled with plain :mod:`math` functions: no sympy at run time.
A user's reference class (``kind: "user"``, see
:func:`hgadapt.reference.reference_data`) is the design file's own: the FMU
runs the design file it carries (as the plant FMU does) and calls the class's
``output(t, [], None)`` at each communication point.

Interface
---------
outputs
    ``yr``, ``yr_d1`` .. ``yr_dn`` (no inputs, so no dependencies).
parameters
    sinusoid: ``amplitude``, ``omega``, ``phase``, ``offset``;
    reference model: ``c_1`` .. ``c_n`` (s^n + c_1 s^(n-1) + ... + c_n, unit DC
    gain), ``amplitude``, ``period`` of the square wave; expression and user
    class: none (the expression is the FMU's, written in its data; the class's
    numbers are the design file's).
"""

from __future__ import annotations

import math

from ..reference import ReferenceModel, Sinusoid, SquareWave, math_functions, user_output
from ..physical import derivative_unit
from .slave import HgadaptSlave
from .source import load_example

__all__ = ["ReferenceSlave"]

# As hg_reference_fmu.c: beyond 2^53 half-periods the square wave's switching times are lost to rounding;
# one communication step may span at most MAX_SWITCHES of them.
MAX_HALF_PERIODS = 2.0 ** 53
MAX_SWITCHES = 60


class ReferenceSlave(HgadaptSlave):
    """Reference FMU adapter; a subclass sets ``data_file``."""

    fmu_kind = "reference"

    kind_title = "reference y_r and its derivatives, reference FMU"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        data = self.data
        ref = data["reference"]
        self.kind = ref["kind"]
        yu = data.get("y_unit", "1")
        if self.kind == "sinusoid":
            self.n = int(ref["n"])
            for name, what in (("amplitude", "amplitude A of y_r = A sin(omega t + phase) + offset"),
                               ("omega", "angular frequency omega (rad/s)"), ("phase", "phase (rad)"),
                               ("offset", "offset")):
                unit = {"amplitude": yu, "omega": "rad/s", "phase": "rad", "offset": yu}[name]
                self.add(name, "real", "parameter", start=float(ref[name]), unit=unit, description=what)
        elif self.kind == "reference_model":
            self.n = len(ref["coefficients"])
            for i, c in enumerate(ref["coefficients"]):
                self.add(f"c_{i + 1}", "real", "parameter", start=float(c), unit="1",
                         description=f"coefficient c_{i + 1} of s^n + c_1 s^(n-1) + ... + c_n (Hurwitz)")
            cmd = ref["command"]
            self.add("amplitude", "real", "parameter", start=float(cmd["amplitude"]), unit=yu,
                     description="square-wave command amplitude")
            self.add("period", "real", "parameter", start=float(cmd["period"]), unit="s",
                     description="square-wave command period (> 0)")
        elif self.kind == "expression":
            self.n = int(ref["n"])
            self._exprs = math_functions(ref["derivatives"])
            if len(self._exprs) != self.n + 1:
                raise ValueError(f"expression reference: {len(self._exprs)} expressions for n = {self.n}")
        elif self.kind == "user":
            self.n = int(ref["n"])
            self._user = _User(load_example(self.resources, data["source"]).reference, ref)
        else:
            raise ValueError(f"reference kind {self.kind!r} has no FMU adapter: a reference that is not "
                             "hgadapt's own is built as kind 'user' (hgadapt.reference.reference_data)")
        names = ["yr"] + [f"yr_d{k}" for k in range(1, self.n + 1)]
        for k, name in enumerate(names):
            self.add(name, "real", "output", unit=derivative_unit(yu, k), getter=lambda k=k: self._outputs()[k],
                     depends=[], init_depends=None,
                     description="reference y_r" + (f", derivative {k}" if k else ""))
        self.ref = None
        self.w = []
        self._disc = None
        self._cache = (None, None)

    def _build(self):
        v = self.values
        if self.kind == "expression":
            return _Expression(self._exprs)
        if self.kind == "user":
            return self._user
        if self.kind == "sinusoid":
            for name in ("amplitude", "omega", "phase", "offset"):
                if not math.isfinite(float(v[name])):
                    raise ValueError(f"{name} = {v[name]!r} is refused: it must be finite")
            return Sinusoid(self.n, v["amplitude"], v["omega"], v["phase"], v["offset"])
        period = float(v["period"])
        if not (math.isfinite(period) and period > 0):
            raise ValueError(f"period = {period!r} is refused: it must be finite and > 0")
        half = 0.5 * period
        if not half > 0:
            raise ValueError(f"period = {period!r} is refused: half of it rounds to 0")
        if not abs(self.t0) / half < MAX_HALF_PERIODS:
            raise ValueError(f"period = {period!r} is refused: the start time t = {self.t0!r} is more than 2^53 "
                             "half-periods of the square wave, whose switching times would be lost to rounding")
        if not math.isfinite(float(v["amplitude"])):
            raise ValueError(f"amplitude = {v['amplitude']!r} is refused: it must be finite")
        coeffs = [float(v[f"c_{i + 1}"]) for i in range(self.n)]
        try:
            return ReferenceModel(coeffs, SquareWave(float(v["amplitude"]), period))
        except Exception as exc:
            raise ValueError(f"c_1..c_{self.n} = {coeffs} are refused: {exc}") from None

    def _configure(self):
        try:
            self.ref = self._build()
        except ValueError as exc:
            self.ref = None
            return str(exc)
        self.w = list(self.ref.initial_state())
        self._disc = None
        self._cache = (None, None)
        return None

    def _outputs(self):
        if self.phase != "stepping" or self.ref is None:
            # Before the run (or when refused): the initial outputs for the parameters as they stand.
            try:
                ref = self._build()
            except ValueError:
                return [math.nan] * (self.n + 1)
            return ref.output(self.t0, ref.initial_state())
        if self._cache[0] != self.k:
            self._cache = (self.k, self.ref.output(self.time(), self.w))
        return self._cache[1]

    def _step_refusal(self, t, h):
        """None if the step h can be taken from t (reference model), else why (as hg_reference_fmu.c)."""
        period = self.ref.command.period
        half = 0.5 * period
        if not h / half <= MAX_SWITCHES:
            return (f"h = {h!r} spans more than {MAX_SWITCHES} switching times of the square-wave command "
                    f"(period {period!r}): use a communication step of at most {MAX_SWITCHES * half!r}")
        if not abs(t + h) / half < MAX_HALF_PERIODS:
            return (f"t = {t + h!r} is more than 2^53 half-periods of the square-wave command (period {period!r}): "
                    "its switching times are lost to rounding")
        return None

    @staticmethod
    def _finite(disc):
        Ad, Bd = disc
        return all(math.isfinite(v) for row in Ad for v in row) and all(math.isfinite(v) for v in Bd)

    def _matrix_refusal(self, h):
        return (f"h = {h!r} is refused: the reference model's zero-order-hold matrices are not finite for it; "
                "use a shorter communication step")

    def _first_step(self, h):
        if not self.ref.n_states:
            return None
        return self._step_refusal(self.time(), h) or (None if self._finite(self.ref.discrete(h))
                                                      else self._matrix_refusal(h))

    def _step(self, t, h):
        ref = self.ref
        if ref.n_states:
            why = self._step_refusal(t, h)
            if why:
                self.log_error(f"doStep refused: {why}")
                return False
            disc = self._disc if self._disc is not None else ref.discrete(h)
            if not self._finite(disc):
                self.log_error(f"doStep refused: {self._matrix_refusal(h)}")
                return False
            edges = [t] + ref.breakpoints(t, t + h) + [t + h]
            if len(edges) == 2:
                segments = [(disc, ref.command(t + 0.5 * h))]
            else:
                segments = []
                for a, b in zip(edges[:-1], edges[1:]):
                    if b > a:
                        part = ref.discrete(b - a)
                        if not self._finite(part):
                            self.log_error(f"doStep refused: {self._matrix_refusal(b - a)}")
                            return False
                        segments.append((part, ref.command(0.5 * (a + b))))
            w = self.w
            for part, r in segments:
                w = ref.advance(w, part, r)
            self._disc = disc
            self.w = w
        self._cache = (None, None)
        return True

    def _save(self):
        return {"w": list(self.w), "ref": self.ref is not None}

    def _restore(self, data):
        # a state taken before initialization, or of a run whose parameters were refused, has no model to
        # rebuild (its values may be ones _configure refuses): as the controller's state without ctrl
        self.ref = self._build() if data.get("ref", True) else None
        self.w = list(data["w"])
        self._disc = None
        self._cache = (None, None)


class _Expression:
    """The run-time twin of :class:`hgadapt.reference.ExpressionReference` (no sympy): y_r .. y_r^(n) of t."""

    n_states = 0

    def __init__(self, funcs):
        self.funcs = funcs

    def initial_state(self):
        return []

    def output(self, t, w=(), tc=None):
        return [fn(t) for fn in self.funcs]

    def breakpoints(self, t0, t1):
        return []


class _User:
    """A user's reference class from the design file, as the FMU calls it: ``output(t, [], None)`` as floats."""

    n_states = 0

    def __init__(self, reference, data):
        found = type(reference).__qualname__
        if found != data["class"] or getattr(reference, "n_states", None) != 0:
            raise ValueError(f"the design file's reference is {found} (n_states = "
                             f"{getattr(reference, 'n_states', None)!r}), the FMU was built for {data['class']} "
                             "with n_states = 0: build the FMU again")
        self.reference = reference
        self.n = int(data["n"])

    def initial_state(self):
        return []

    def output(self, t, w=(), tc=None):
        v = user_output(self.reference, t)
        if len(v) != self.n + 1:
            raise ValueError(f"{type(self.reference).__name__}.output({t!r}) gave {len(v)} values, "
                             f"not n + 1 = {self.n + 1}")
        return v

    def breakpoints(self, t0, t1):
        return []
