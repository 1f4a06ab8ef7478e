"""Reference generators giving yR = [y_r, y_r', ..., y_r^(n)].

* :class:`Sinusoid`: y_r = A sin(w t + phase) + offset, derivatives analytic (Example 3: 0.1 sin t).
* :class:`ReferenceModel`: a linear n-th order model with unit DC gain driven by a
  square wave r(t), y_r^(n) = -c_1 y_r^(n-1) - ... - c_n y_r + c_n r(t)
  (Example 2: y_r'' = -2 zeta w y_r' - w^2 y_r + w^2 r, the square wave's amplitude
  and period are parameters; **reconstructed** defaults 1 and 20 s, starting at +1).
* :class:`ExpressionReference`: y_r given as an expression in t (a sympy expression or
  a string, e.g. ``"0.5*sin(t) + 0.3*sin(2.3*t)"``), its n derivatives taken
  symbolically with sympy; evaluated with plain :mod:`math` functions.

Each generator has ``n_states``, ``initial_state()``, ``rhs(t, w)``,
``output(t, w) -> list of n + 1 floats``, ``breakpoints(t0, t1)`` (times where
the input jumps, for the solver) and ``bounds()`` (a Box over yR, an estimate
for the design's reference set).

A design file may define a reference class of its own with that interface (a
*user reference*: ``n_states = 0``, ``initial_state()`` returning ``[]``,
``rhs``, ``output(t, w=(), tc=None)`` returning [y_r .. y_r^(n)] as floats,
``breakpoints``, ``bounds()`` and a JSON-ready ``to_dict()``).
:func:`user_reference_problems` says what such a class lacks,
:func:`reference_data` is what an FMU carries of any reference, and
:func:`outside_reference_set` samples a user reference's outputs as it samples an
:class:`ExpressionReference`'s.
"""

from __future__ import annotations

import math

from . import _linalg as la
from .errors import DesignError
from .sets import Box

__all__ = ["Sinusoid", "ReferenceModel", "SquareWave", "ExpressionReference", "math_functions",
           "outside_reference_set", "require_reference_set", "is_builtin_reference", "user_reference_problems",
           "reference_data", "sampled_extent", "user_output", "DEFAULT_WINDOW", "INTERFACE_TEXT"]

# The time window over which a reference is sampled for its extent (ExpressionReference's default).
DEFAULT_WINDOW = (0.0, 100.0)


def _ipow(x, k):
    """x ** k for a whole k >= 0, infinite where it overflows (as C's pow; Python's ** raises instead)."""
    try:
        return x ** k
    except OverflowError:
        return -math.inf if (x < 0 and k % 2) else math.inf


class Sinusoid:
    """y_r = amplitude sin(omega t + phase) + offset, with n derivatives."""

    n_states = 0

    def __init__(self, n, amplitude=1.0, omega=1.0, phase=0.0, offset=0.0):
        self.n = int(n)
        self.amplitude, self.omega = float(amplitude), float(omega)
        self.phase, self.offset = float(phase), float(offset)

    def initial_state(self):
        return []

    def rhs(self, t, w, tc=None):
        return []

    def output(self, t, w=(), tc=None):
        a, om, ph = self.amplitude, self.omega, self.phase
        s = om * t + ph
        out = []
        for k in range(self.n + 1):
            # d^k/dt^k sin(s) = om^k sin(s + k pi/2)
            out.append(a * _ipow(om, k) * math.sin(s + 0.5 * math.pi * k))
        out[0] += self.offset
        return out

    def breakpoints(self, t0, t1):
        return []

    def bounds(self):
        h = [abs(self.amplitude) * _ipow(abs(self.omega), k) for k in range(self.n + 1)]
        lo = [-v for v in h]
        lo[0] += self.offset
        h[0] += self.offset
        return Box(lo, h)

    def to_dict(self):
        return {"kind": "sinusoid", "n": self.n, "amplitude": self.amplitude, "omega": self.omega,
                "phase": self.phase, "offset": self.offset}


class SquareWave:
    """r(t) = +amplitude on [0, period/2), -amplitude on [period/2, period), repeated."""

    def __init__(self, amplitude=1.0, period=20.0):
        if not (math.isfinite(period) and period > 0):
            raise DesignError(f"square-wave period must be positive, got {period!r}")
        self.amplitude, self.period = float(amplitude), float(period)

    def __call__(self, t):
        half = 0.5 * self.period
        # A small guard so that t exactly on a switching time counts as after it.
        k = math.floor(t / half + 1e-12)
        return self.amplitude if k % 2 == 0 else -self.amplitude

    def breakpoints(self, t0, t1):
        half = 0.5 * self.period
        k = math.floor(t0 / half) + 1
        out = []
        while k * half < t1:
            out.append(k * half)
            k += 1
        return out


class ReferenceModel:
    """y_r from a linear model with unit DC gain driven by a command r(t).

    Parameters
    ----------
    coefficients : sequence of float, length n
        c_1..c_n of s^n + c_1 s^(n-1) + ... + c_n (Hurwitz).
    command : callable with ``breakpoints``
        r(t), e.g. :class:`SquareWave`.
    """

    def __init__(self, coefficients, command):
        self.c = [float(v) for v in coefficients]
        self.n = len(self.c)
        self.n_states = self.n
        if not la.is_hurwitz(self.c):
            raise DesignError(f"reference model s^n + ... with {self.c} is not Hurwitz")
        self.command = command

    @classmethod
    def second_order(cls, zeta=0.7, omega=1.0, amplitude=1.0, period=20.0):
        """Example 2's reference model y_r'' = -2 zeta w y_r' - w^2 y_r + w^2 r with a square wave."""
        return cls([2.0 * zeta * omega, omega ** 2], SquareWave(amplitude, period))

    def initial_state(self):
        return [0.0] * self.n

    def _top(self, t, w):
        n, c = self.n, self.c
        acc = c[n - 1] * self.command(t)
        for i in range(n):
            acc -= c[n - 1 - i] * w[i]
        return acc

    def rhs(self, t, w, tc=None):
        """w' (``tc``: the time at which to read the command, e.g. inside a solver segment)."""
        return list(w[1:]) + [self._top(t if tc is None else tc, w)]

    def output(self, t, w, tc=None):
        return list(w) + [self._top(t if tc is None else tc, w)]

    def breakpoints(self, t0, t1):
        return self.command.breakpoints(t0, t1)

    @staticmethod
    def advance(w, disc, r):
        """w_{k+1} = Ad w_k + Bd r with ``disc = (Ad, Bd)`` from :meth:`discrete`; plain floats."""
        Ad, Bd = disc
        return [sum(a * b for a, b in zip(row, w)) + bd * r for row, bd in zip(Ad, Bd)]

    def discrete(self, T):
        """Exact zero-order-hold step matrices (Ad, Bd) of the reference state for period T.

        Exact when the command is constant over each step (square-wave switching
        times on multiples of T).  Plain lists (Ad: n rows, Bd: n entries), computed
        without numpy, so the reference FMU can use them:
        w_{k+1} = Ad w_k + Bd r_k.
        """
        n = self.n
        M = [[0.0] * (n + 1) for _ in range(n + 1)]
        for i in range(n - 1):
            M[i][i + 1] = T
        for j in range(n):
            M[n - 1][j] = -self.c[n - 1 - j] * T
        M[n - 1][n] = self.c[-1] * T
        E = la.expm(M)
        return [row[:n] for row in E[:n]], [row[n] for row in E[:n]]

    def bounds(self, t_end=None):
        """A box over yR from a simulated period of the square-wave response, 5 % padded."""
        import numpy as np
        from scipy.integrate import solve_ivp
        per = getattr(self.command, "period", 20.0)
        t_end = 3 * per if t_end is None else t_end
        edges = [0.0] + self.breakpoints(0.0, t_end) + [t_end]
        w0 = np.zeros(self.n)
        outs = []
        for a, b in zip(edges[:-1], edges[1:]):
            tt = np.linspace(a, b, 400)
            tc = 0.5 * (a + b)
            sol = solve_ivp(lambda t, w: self.rhs(t, w, tc), (a, b), w0, t_eval=tt,
                            rtol=1e-9, atol=1e-12)
            for t, w in zip(sol.t, sol.y.T):
                outs.append(self.output(t, w, tc))
            w0 = sol.y[:, -1]
        arr = np.abs(np.array(outs)).max(axis=0) * 1.05
        return Box.symmetric(arr.tolist())

    def to_dict(self):
        d = {"kind": "reference_model", "coefficients": self.c}
        if isinstance(self.command, SquareWave):
            d["command"] = {"kind": "square_wave", "amplitude": self.command.amplitude,
                            "period": self.command.period}
        return d


# The names an expression string may use when evaluated without sympy (math's functions and constants).
_MATH_NAMES = dict({k: getattr(math, k) for k in dir(math) if not k.startswith("_")}, abs=abs)


def math_functions(texts):
    """Plain-``math`` functions of t from expression strings (as :meth:`ExpressionReference.to_dict` writes).

    No sympy: each string is compiled once and evaluated with the :mod:`math`
    module's functions (``sin``, ``cos``, ``exp``, ``pi``, ...) and ``t`` only.
    """
    out = []
    for text in texts:
        code = compile(str(text), "<reference expression>", "eval")
        bad = [nm for nm in code.co_names if nm != "t" and nm not in _MATH_NAMES]
        if bad:
            raise DesignError(f"reference expression {text!r} uses {', '.join(bad)}: only t and math's functions")
        out.append(lambda t, code=code: float(eval(code, {"__builtins__": {}}, dict(_MATH_NAMES, t=t))))
    return out


def _python_printer():
    from sympy.printing.pycode import PythonCodePrinter

    class _Printer(PythonCodePrinter):
        # Every number as the double it is (repr round-trips); sympy's default prints 15 digits.
        def _print_Float(self, expr):
            return repr(float(expr))

    return _Printer({"fully_qualified_modules": False, "standard": "python3"})


class ExpressionReference:
    """y_r = expr(t) and its n derivatives, taken symbolically with sympy at construction.

    Parameters
    ----------
    n : int
        Number of derivatives (the plant's order).
    expr : sympy expression or str
        y_r as a function of ``t`` only, e.g. ``"0.5*sin(t) + 0.3*sin(2.3*t)"``.
    t : sympy.Symbol, optional
        The time symbol of ``expr`` (default: the symbol named ``t``).
    window : (float, float)
        The time window sampled by :meth:`bounds` (default 0 to 100 s).

    Each derivative is evaluated per step with plain :mod:`math` functions,
    compiled from the same strings that :meth:`to_dict` writes (for the FMUs,
    which rebuild the reference without sympy; the native FMU gets the
    ``sympy.ccode`` form of the same expressions).  A smooth expression has no
    breakpoints.  Where sympy is not installed (a design file's ``make()`` run
    inside a plant or controller FMU, which never asks its reference) the
    derivation waits for the first use, which then names sympy as missing.
    """

    n_states = 0

    def __init__(self, n, expr, t=None, window=DEFAULT_WINDOW):
        self.n = int(n)
        if self.n < 0:
            raise DesignError(f"reference order n must be >= 0, got {n!r}")
        self.window = (float(window[0]), float(window[1]))
        if not (math.isfinite(self.window[0]) and math.isfinite(self.window[1])
                and self.window[1] > self.window[0]):
            raise DesignError(f"reference window must be finite with t1 > t0, got {window!r}")
        self._source = (expr, t)
        self._funcs = None
        try:
            import sympy  # noqa: F401
        except ImportError:
            # Inside a plant or controller FMU (which never asks its reference) sympy need not be
            # installed: the design file's make() still runs; any use of this object then says so.
            return
        self._derive()

    def _derive(self):
        try:
            import sympy as sp
        except ImportError:
            raise DesignError("ExpressionReference needs sympy (pip install sympy) to take the derivatives") from None
        expr, t = self._source
        tsym = sp.Symbol("t") if t is None else t
        try:
            e = sp.sympify(expr, locals={"t": tsym}) if isinstance(expr, str) else sp.sympify(expr)
        except (sp.SympifyError, SyntaxError, TypeError) as exc:
            raise DesignError(f"reference expression {expr!r} does not parse: {exc}") from None
        extra = sorted(str(s) for s in e.free_symbols if s != tsym)
        if extra:
            raise DesignError(f"reference expression {e} has symbols other than {tsym}: {', '.join(extra)}")
        tt = sp.Symbol("t")
        e = e.xreplace({tsym: tt})
        self.expressions = [e]
        for _ in range(self.n):
            self.expressions.append(sp.diff(self.expressions[-1], tt))
        printer = _python_printer()
        try:
            self.python = [printer.doprint(d) for d in self.expressions]
            self.c = [sp.ccode(d, standard="C99", strict=True) for d in self.expressions]
        except Exception as exc:
            raise DesignError(f"reference expression {e}: a derivative cannot be written with math/C99 "
                              f"functions ({str(exc).splitlines()[0]})") from None
        math_functions(self.python)       # what the Python FMU will compile: refused here, not at run time
        # Per step: plain math functions (lambdify with the printer of the strings to_dict writes).
        funcs = [sp.lambdify(tt, d, modules="math", printer=printer) for d in self.expressions]
        for k, fn in enumerate(funcs):
            v = float(fn(self.window[0]))
            if not math.isfinite(v):
                raise DesignError(f"reference derivative {k} ({self.python[k]}) is {v} at t = {self.window[0]}")
        self._funcs = funcs

    def _ready(self):
        if self._funcs is None:
            self._derive()

    @property
    def expression(self):
        self._ready()
        return self.python[0]

    def initial_state(self):
        return []

    def rhs(self, t, w, tc=None):
        return []

    def output(self, t, w=(), tc=None):
        if self._funcs is None:
            self._derive()
        return [float(fn(t)) for fn in self._funcs]

    def breakpoints(self, t0, t1):
        return []

    def bounds(self, samples=20001, pad=0.05):
        """A box over yR from a dense sample of ``window`` (``samples`` points), padded 5 %.

        Each derivative's [min, max] grows by ``pad`` (5 %) of its largest magnitude on
        both sides; ``pad=0`` gives the sampled extent itself.
        """
        ext = sampled_extent(self.output, self.window, samples)
        lo, hi = ext.lower, ext.upper
        grow = [float(pad) * max(abs(a), abs(b)) for a, b in zip(lo, hi)]
        return Box([a - p for a, p in zip(lo, grow)], [b + p for b, p in zip(hi, grow)])

    def to_dict(self):
        self._ready()
        return {"kind": "expression", "n": self.n, "expression": self.python[0],
                "derivatives": list(self.python), "c": list(self.c), "window": list(self.window)}


def sampled_extent(output, window=DEFAULT_WINDOW, samples=20001):
    """The Box spanned by ``output(t)`` (a list of n + 1 floats) at ``samples`` equally spaced t in ``window``.

    Raises
    ------
    DesignError
        When an entry is not finite, or the number of entries changes, naming the entry and t.
    """
    t0, t1 = float(window[0]), float(window[1])
    lo = hi = None
    for i in range(samples):
        t = t0 + (t1 - t0) * i / (samples - 1)
        v = output(t)
        if lo is None:
            lo, hi = [math.inf] * len(v), [-math.inf] * len(v)
        elif len(v) != len(lo):
            raise DesignError(f"the reference gives {len(v)} entries at t = {t:g} s, {len(lo)} at t = {t0:g} s")
        for k, x in enumerate(v):
            if not math.isfinite(x):
                raise DesignError(f"reference derivative {k} is {x} inside the window {tuple(window)} "
                                  f"(at t = {t:g} s)")
            lo[k], hi[k] = min(lo[k], x), max(hi[k], x)
    return Box(lo, hi)


def is_builtin_reference(reference):
    """True for hgadapt's own generators (:class:`Sinusoid`, :class:`ReferenceModel`, :class:`ExpressionReference`).

    A subclass is a user reference: its own ``output`` is what counts.
    """
    return type(reference) in (Sinusoid, ReferenceModel, ExpressionReference)


_INTERFACE = ("initial_state", "rhs", "output", "breakpoints", "bounds", "to_dict")

INTERFACE_TEXT = ("n_states = 0, initial_state() -> [], rhs(t, w, tc=None) -> [], output(t, w=(), tc=None) -> "
                  "[y_r, y_r', .., y_r^(n)] as floats, breakpoints(t0, t1) -> [], bounds() -> a Box over them and "
                  "a JSON-ready to_dict() (as hgadapt.reference.Sinusoid)")


def _class_name(reference):
    cls = type(reference)
    return f"{cls.__name__} ({cls.__module__})"


def user_output(reference, t):
    """A user reference's ``output(t, [], None)`` (as the simulators call it), as a list of floats.

    Raises
    ------
    DesignError
        Naming the class, t and what went wrong (it raised, or returned something else than numbers).
    """
    name = type(reference).__name__
    try:
        v = reference.output(t, [], None)
    except Exception as exc:
        raise DesignError(f"the reference {name}.output(t, w=(), tc=None) raised at t = {t:g} s: "
                          f"{type(exc).__name__}: {exc}") from None
    try:
        return [float(x) for x in v]
    except (TypeError, ValueError):
        raise DesignError(f"the reference {name}.output(t) returned {v!r} at t = {t:g} s: "
                          "it must be a list of n + 1 numbers [y_r .. y_r^(n)]") from None


def _window(reference):
    w = getattr(reference, "window", DEFAULT_WINDOW)
    try:
        t0, t1 = float(w[0]), float(w[1])
    except (TypeError, ValueError, IndexError):
        t0 = t1 = math.nan
    if not (math.isfinite(t0) and math.isfinite(t1) and t1 > t0):
        raise DesignError(f"the reference {type(reference).__name__}.window = {w!r}: it must be (t0, t1), finite, "
                          "t1 > t0 (the time window its outputs are sampled over)")
    return t0, t1


def user_reference_problems(reference, n):
    """What a user reference class lacks to run in hgadapt's FMUs: a list of lines, empty when nothing.

    Checks the interface (see :data:`INTERFACE_TEXT`), that it has no internal
    state, and that ``output`` at the start of its window gives n + 1 finite
    numbers and ``to_dict()`` is JSON-ready.
    """
    import json
    name = type(reference).__name__
    missing = [m for m in _INTERFACE if not callable(getattr(reference, m, None))]
    ns = getattr(reference, "n_states", None)
    out = []
    if missing:
        out.append(f"{name} has no {', '.join(m + '()' for m in missing)}")
    if not isinstance(ns, int) or isinstance(ns, bool) or ns < 0:
        out.append(f"{name}.n_states = {ns!r}: it must be 0 (y_r a function of t only)")
    elif ns:
        out.append(f"{name} has internal state (n_states = {ns}): an FMU advances only the state of hgadapt's "
                   "own ReferenceModel (its exact zero-order-hold step), a user class's state it cannot carry")
    if out:
        return out
    try:
        w0 = list(reference.initial_state())
    except Exception as exc:
        return [f"{name}.initial_state() raised {type(exc).__name__}: {exc}"]
    if w0:
        out.append(f"{name}.initial_state() returned {w0!r}: with n_states = 0 it must be []")
    try:
        t0 = _window(reference)[0]
        v = user_output(reference, t0)
    except DesignError as exc:
        out.append(str(exc))
    else:
        if len(v) != n + 1:
            out.append(f"{name}.output(t) gives {len(v)} values, the plant (n = {n}) needs n + 1 = {n + 1}: "
                       "[y_r .. y_r^(n)]")
        elif not all(math.isfinite(x) for x in v):
            out.append(f"{name}.output({t0:g}) = {v}: not all finite")
    try:
        json.dumps(reference.to_dict(), allow_nan=False)
    except Exception as exc:
        out.append(f"{name}.to_dict() is not JSON-ready data ({type(exc).__name__}: {exc})")
    return out


def reference_data(reference, n):
    """What a reference FMU carries of ``reference`` (the ``reference`` of its JSON data).

    hgadapt's own generators: their ``to_dict()`` (the FMU rebuilds them from it).
    A user reference class: ``{"kind": "user", "class": ..., "module": ..., "n": n,
    "data": to_dict()}``; the Python FMU runs the class from the design file it
    carries, the native one has its ``output`` traced into C.

    Raises
    ------
    DesignError
        For a user class that lacks part of the interface or has internal state
        (:func:`user_reference_problems`), naming the class, what it lacks and the
        fix; for a :class:`ReferenceModel` driven by a command other than a
        :class:`SquareWave`.
    """
    if is_builtin_reference(reference):
        if isinstance(reference, ReferenceModel) and not isinstance(reference.command, SquareWave):
            raise DesignError(f"the reference model's command {type(reference.command).__name__} has no FMU: "
                              "the reference FMUs drive a ReferenceModel with a SquareWave only")
        return reference.to_dict()
    problems = user_reference_problems(reference, n)
    if problems:
        raise DesignError(f"the reference class {_class_name(reference)} cannot become an FMU:\n  "
                          + "\n  ".join(problems)
                          + f"\n  a user reference needs {INTERFACE_TEXT}; or give y_r as an expression in t with "
                          "hgadapt.reference.ExpressionReference")
    cls = type(reference)
    return {"kind": "user", "class": cls.__qualname__, "module": cls.__module__, "n": int(n),
            "data": reference.to_dict()}


def outside_reference_set(reference, box):
    """Where a reference leaves the design's reference set: a list of lines, empty if inside.

    The reference's extent is compared with ``box`` (the design's reference Box
    over [y_r .. y_r^(n)]), entry by entry.  The extent is the sampled values
    themselves (20001 points of the reference's time window, by default 0 to
    100 s): :meth:`ExpressionReference.bounds` with ``pad=0``, and for a user
    reference class (no internal state) its ``output(t)`` sampled the same way
    over its ``window`` attribute if it has one.  hgadapt's sinusoid and
    reference model, and a user class with internal state, give no lines.
    """
    if not isinstance(box, Box):
        return []
    user = not is_builtin_reference(reference)
    if isinstance(reference, ExpressionReference) and not user:
        window = reference.window
        ext = reference.bounds(pad=0.0)
    elif user and getattr(reference, "n_states", None) == 0:
        window = _window(reference)
        ext = sampled_extent(lambda t: user_output(reference, t), window)
    else:
        return []
    if box.dim != ext.dim:
        return [f"the reference has {ext.dim} entries (y_r .. y_r^({ext.dim - 1})), the design's reference set "
                f"{box.dim}"]
    out = []
    for k, (a, b, lo, hi) in enumerate(zip(ext.lower, ext.upper, box.lower, box.upper)):
        if a < lo or b > hi:
            what = "y_r" if k == 0 else f"y_r^({k})"
            out.append(f"{what} spans [{a:.6g}, {b:.6g}] over t in [{window[0]:g}, "
                       f"{window[1]:g}] s, outside the design's reference set [{lo:.6g}, {hi:.6g}]")
    if out and user:
        try:
            own = reference.bounds()
        except Exception:
            own = None
        if isinstance(own, Box) and own.dim == ext.dim and not all(
                lo <= a and b <= hi for a, b, lo, hi in zip(ext.lower, ext.upper, own.lower, own.upper)):
            out.append(f"{type(reference).__name__}.bounds() does not contain them either: it must bound "
                       "the outputs")
    return out


def require_reference_set(example):
    """Refuse an example whose reference leaves its design's reference set.

    The saturation levels hold over the design's reference set
    (``design_defaults['reference']``); a reference outside it would let the
    saturation act inside the domain of interest.

    Raises
    ------
    DesignError
        Naming each derivative that leaves the set, its span and the set's.
    """
    outside = outside_reference_set(example.reference, example.design_defaults.get("reference"))
    if outside:
        raise DesignError("the reference leaves the design's reference set (design_defaults['reference']), "
                          "for which the saturation levels are computed:\n  " + "\n  ".join(outside)
                          + "\n  widen the set, e.g. reference=<your reference>.bounds()")
