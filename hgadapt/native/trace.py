"""A plant's functions as sympy expressions, for code generation.

Two ways in, one result (f0, [f_1 .. f_p], x symbols, z symbols):

- a plant built with :meth:`hgadapt.IOPlant.from_expressions` carries its expressions
  (``plant.source["expressions"]``): they are parsed back;
- a plant written as plain Python functions over ``math`` (``-2.0 * math.sin(x[0])``)
  is *traced*: the functions are called on sympy symbols with ``math`` and the math
  functions they imported mapped to sympy's, with sympy's evaluation off, so that the
  expression keeps the function's operations and their nesting (the generated C then
  computes the same floating-point operations as the Python function).  What cannot be traced (a branch on a
  value, a loop over data, another library) is refused with a
  :class:`~hgadapt.errors.PlantError` naming the function and what to write instead.
"""

from __future__ import annotations

import math
import types

from ..errors import PlantError

__all__ = ["plant_expressions", "trace_function", "sympy_math", "method_expressions", "TraceError",
           "reference_expressions"]


def sympy_math():
    """A stand-in for the ``math`` module whose functions build sympy expressions."""
    import sympy as sp
    names = {
        "sin": sp.sin, "cos": sp.cos, "tan": sp.tan, "asin": sp.asin, "acos": sp.acos, "atan": sp.atan,
        "atan2": sp.atan2, "sinh": sp.sinh, "cosh": sp.cosh, "tanh": sp.tanh, "asinh": sp.asinh,
        "acosh": sp.acosh, "atanh": sp.atanh, "exp": sp.exp, "expm1": lambda a: sp.exp(a) - 1,
        "log": sp.log, "log10": lambda a: sp.log(a, 10), "log2": lambda a: sp.log(a, 2),
        "log1p": lambda a: sp.log(1 + a), "sqrt": sp.sqrt, "pow": sp.Pow, "fabs": sp.Abs,
        "hypot": lambda a, b: sp.sqrt(a * a + b * b), "erf": sp.erf, "erfc": sp.erfc,
        "pi": sp.pi, "e": sp.E, "tau": 2 * sp.pi,
    }
    return types.SimpleNamespace(**names)


def trace_function(fn, args, what):
    """Call ``fn(*args)`` with ``math`` mapped to sympy; returns what it returns.

    The functions of the same module that ``fn`` calls are traced the same way, and
    ``float(...)`` passes a symbolic value through (``initial_state(y0)`` often
    writes ``float(y0)``).

    Parameters
    ----------
    fn : callable
    args : tuple
        sympy symbols, lists or dicts of them.
    what : str
        The function's name for messages (``"f0"``, ``"f"``, ``"rhs"``).
    """
    import sympy as sp
    if getattr(fn, "__code__", None) is None:
        raise PlantError(f"{what} is not a plain Python function ({type(fn).__name__}); write it as a def "
                         "over math, or build the plant with IOPlant.from_expressions")
    traced = _traceable(fn, sympy_math(), {})
    try:
        # Unevaluated, the expression keeps the function's own operations and their nesting,
        # so the C printed from it computes what the Python computes, operation by operation.
        with sp.evaluate(False):
            return traced(*args)
    except TypeError as exc:
        hint = _hint(exc, "x or z")
        raise PlantError(
            f"{what} ({fn.__module__}.{fn.__name__}) cannot be traced into sympy for the native FMU: {hint} "
            f"({type(exc).__name__}: {exc}). Write it with math functions and arithmetic only, use "
            "sympy.Piecewise through IOPlant.from_expressions for a branch, or build with --runtime python") from None
    except (AttributeError, NameError, ValueError, KeyError, IndexError) as exc:
        raise PlantError(
            f"{what} ({fn.__module__}.{fn.__name__}) cannot be traced into sympy for the native FMU "
            f"({type(exc).__name__}: {exc}). Write it with math functions and arithmetic only, or build with "
            "--runtime python") from None


def _hint(exc, on):
    """What a TypeError raised while tracing most likely means (``on``: the traced variables, for the text)."""
    text = str(exc)
    if "super(" in text:
        return "super() (call the base class's method by name instead: Base.method(self, ...))"
    if "truth value" in text or "Relational" in text:
        return f"a branch on a value (if/while/min/max on {on})"
    if "float" in text or "convert" in text or "ufunc" in text:
        return "a call into code that needs numbers (numpy, another library, or a math function not mapped to sympy)"
    return "an operation sympy cannot follow"


class _TracedClass:
    """A class of the traced function's module as the traced code sees it: its methods traced."""

    def __init__(self, cls, sm, memo):
        self._hg_parts = (cls, sm, memo)

    def __getattr__(self, name):
        cls, sm, memo = self._hg_parts
        value = getattr(cls, name)
        return _traceable(value, sm, memo, True) if isinstance(value, types.FunctionType) else value

    def __call__(self, *args, **kwargs):
        return self._hg_parts[0](*args, **kwargs)


class _StateWrite(Exception):
    """A traced method assigned to an attribute of its instance."""


class _SymbolicSelf:
    """The instance a traced method sees: numbers as they are, methods and properties traced too.

    Writing an attribute (internal state) raises :class:`_StateWrite`.
    """

    def __init__(self, obj, sm, memo):
        object.__setattr__(self, "_hg_parts", (obj, sm, memo))

    def __getattr__(self, name):
        obj, sm, memo = object.__getattribute__(self, "_hg_parts")
        for klass in type(obj).__mro__:
            if name in vars(klass):
                attr = vars(klass)[name]
                if name in getattr(obj, "__dict__", {}) and not isinstance(attr, property):
                    break                                   # the instance's own value shadows the class's
                if isinstance(attr, types.FunctionType):
                    return types.MethodType(_traceable(attr, sm, memo, True), self)
                if isinstance(attr, staticmethod) and isinstance(attr.__func__, types.FunctionType):
                    return _traceable(attr.__func__, sm, memo, True)
                if isinstance(attr, classmethod) and isinstance(attr.__func__, types.FunctionType):
                    return types.MethodType(_traceable(attr.__func__, sm, memo, True), type(obj))
                if isinstance(attr, property) and isinstance(attr.fget, types.FunctionType):
                    return _traceable(attr.fget, sm, memo, True)(self)
                break
        value = getattr(obj, name)
        if isinstance(value, types.FunctionType):
            return _traceable(value, sm, memo, True)
        return value

    def __setattr__(self, name, value):
        raise _StateWrite(name)


def method_expressions(obj, method, args, what):
    """Call ``obj.<method>(*args)`` with ``math`` (and the instance's own methods) mapped to sympy.

    The instance's numbers enter as the constants they are; its methods,
    properties and the functions of the class's module are traced the same way.

    Raises
    ------
    TraceError
        Carrying ``hint`` (what could not be traced) and ``detail`` (the exception).
    """
    import sympy as sp
    fn = getattr(type(obj), method, None)
    if not isinstance(fn, types.FunctionType):
        raise TraceError(f"{what} is not a plain Python method", f"{type(fn).__name__}")
    sm, memo = sympy_math(), {}
    traced = _traceable(fn, sm, memo, True)
    try:
        with sp.evaluate(False):
            return traced(_SymbolicSelf(obj, sm, memo), *args)
    except _StateWrite as exc:
        raise TraceError(f"it writes self.{exc.args[0]} (internal state)", f"self.{exc.args[0]} = ...") from None
    except TypeError as exc:
        raise TraceError(_hint(exc, "t"), f"{type(exc).__name__}: {exc}") from None
    except Exception as exc:          # whatever the user's code raises on a symbol: refused, never a traceback
        raise TraceError("an operation sympy cannot follow", f"{type(exc).__name__}: {exc}") from None


class TraceError(Exception):
    """What :func:`method_expressions` could not trace: ``hint`` and ``detail``."""

    def __init__(self, hint, detail):
        super().__init__(f"{hint} ({detail})")
        self.hint, self.detail = hint, detail


def _symbolic_float(value):
    import sympy as sp
    return value if isinstance(value, sp.Basic) else float(value)


def _traceable(fn, sm, memo, classes=False):
    """A copy of ``fn`` whose math (and same-module functions, and float) are the symbolic ones.

    ``classes``: the classes it names are seen through :class:`_TracedClass` too
    (a reference's ``Base.output(self, t)``).
    """
    if fn in memo:
        return memo[fn]
    import builtins

    def swap(val, key=None):
        if val is math:
            return sm
        name = getattr(val, "__name__", key)
        if callable(val) and name and getattr(math, name, None) is val and hasattr(sm, name):
            return getattr(sm, name)
        if isinstance(val, types.FunctionType) and val.__module__ == fn.__module__ and val is not fn:
            return _traceable(val, sm, memo, classes)
        return val

    def swap_global(val, key):
        if classes and isinstance(val, type) and val.__module__ != "builtins":
            return _TracedClass(val, sm, memo)        # Base.method(self, ...) is traced too
        return swap(val, key)

    memo[fn] = fn                     # a function that calls itself back keeps its own (numeric) self
    glb = {key: swap_global(val, key) for key, val in fn.__globals__.items() if key != "__builtins__"}
    base = fn.__globals__.get("__builtins__", builtins)
    bdict = dict(vars(base) if isinstance(base, types.ModuleType) else base)
    bdict["float"] = _symbolic_float
    glb["__builtins__"] = bdict
    cells = None
    if fn.__closure__:
        cells = tuple(types.CellType(swap(c.cell_contents)) if _filled(c) else c for c in fn.__closure__)
    new = types.FunctionType(fn.__code__, glb, fn.__name__, fn.__defaults__, cells)
    memo[fn] = new
    return new


def _filled(cell):
    try:
        cell.cell_contents
    except ValueError:
        return False
    return True


def _as_expr(value, what):
    import sympy as sp
    try:
        return sp.sympify(value, evaluate=False)
    except (sp.SympifyError, TypeError) as exc:
        raise PlantError(f"{what} returned {value!r}, which is not an expression of x and z ({exc})") from None


def plant_expressions(plant):
    """(f0, [f_1 .. f_p], x symbols, z symbols) of an :class:`~hgadapt.plant.IOPlant`.

    Raises
    ------
    PlantError
        When a function cannot be traced (named, with what to write instead), returns
        the wrong number of values, or depends on something other than x and z.
    """
    import sympy as sp
    n, m, p = plant.n, plant.m, plant.p
    exprs = plant.source.get("expressions") if isinstance(plant.source, dict) else None
    if exprs:
        xs = [sp.Symbol(s) for s in exprs["x"]]
        zs = [sp.Symbol(s) for s in exprs["z"]]
        local = {str(s): s for s in xs + zs}
        f0 = sp.sympify(exprs["f0"], locals=local)
        f = [sp.sympify(e, locals=local) for e in exprs["f"]]
    else:
        xs = list(sp.symbols(f"x1:{n + 1}"))
        zs = list(sp.symbols(f"z1:{m + 1}")) if m else []
        f0 = _as_expr(trace_function(plant.f0, (list(xs), list(zs)), "f0"), "f0")
        fv = trace_function(plant.f, (list(xs), list(zs)), "f")
        try:
            fv = list(fv)
        except TypeError:
            raise PlantError(f"f returned {fv!r}; it must return a sequence of p = {p} expressions") from None
        f = [_as_expr(v, f"f_{i + 1}") for i, v in enumerate(fv)]
    if len(f) != p:
        raise PlantError(f"f has {len(f)} entries but the plant has p = {p} parameters")
    allowed = set(xs) | set(zs)
    for what, e in [("f0", f0)] + [(f"f_{i + 1}", e) for i, e in enumerate(f)]:
        extra = e.free_symbols - allowed
        if extra:
            raise PlantError(f"{what} = {e} depends on {sorted(map(str, extra))}, not only on x and z")
    return f0, f, xs, zs


def reference_expressions(reference, n):
    """[y_r, y_r', .., y_r^(n)] of a user's reference class as sympy expressions of ``t``, traced from its output.

    ``reference.output(t, [], None)`` is called on the symbol ``t`` (see
    :func:`method_expressions`): plain ``math``, the class's own methods and
    the functions of its module, the instance's numbers as constants.

    Returns
    -------
    (list of sympy expressions, sympy.Symbol)

    Raises
    ------
    DesignError
        When the class has internal state, or its ``output`` cannot be traced (a
        branch on a value, numpy, writing to the instance, ...) or returns other
        than n + 1 expressions of t: naming the class and method, the reason, and
        the fixes (:class:`~hgadapt.reference.ExpressionReference`, or
        ``--runtime python``).
    """
    import sympy as sp

    from ..errors import DesignError
    cls = type(reference)
    where = f"{cls.__name__}.output ({cls.__module__}.{cls.__qualname__}.output)"
    fix = ("Give y_r as an expression in t with hgadapt.reference.ExpressionReference (its derivatives taken by "
           "sympy, sympy.Piecewise for a branch), or build with --runtime python, which runs the class itself")
    ns = getattr(reference, "n_states", None)
    if ns != 0:
        raise DesignError(f"the reference class {cls.__name__} cannot become a native FMU: it has internal state "
                          f"(n_states = {ns!r}), and the native FMU advances only hgadapt's own ReferenceModel. "
                          "Give y_r as an expression in t with hgadapt.reference.ExpressionReference, or use "
                          "hgadapt.reference.ReferenceModel")
    t = sp.Symbol("t")

    def refuse(reason):
        raise DesignError(f"the reference class {cls.__name__} cannot become a native FMU: {where} cannot be "
                          f"traced into C: {reason}. {fix}")

    try:
        value = method_expressions(reference, "output", (t, [], None), where)
    except TraceError as exc:
        refuse(str(exc))
    try:
        value = list(value)
    except TypeError:
        refuse(f"it returned {value!r}, not a list of n + 1 = {n + 1} expressions")
    if len(value) != n + 1:
        refuse(f"it returned {len(value)} expressions, not n + 1 = {n + 1} ([y_r .. y_r^(n)])")
    exprs = []
    for k, v in enumerate(value):
        try:
            e = sp.sympify(v, evaluate=False)
        except (sp.SympifyError, TypeError) as exc:
            refuse(f"entry {k} is {v!r}, not an expression of t ({exc})")
        extra = e.free_symbols - {t}
        if extra or e.atoms(sp.Function) - e.atoms(*_C_FUNCTIONS()):
            what = sorted(map(str, extra)) or sorted(str(f.func) for f in e.atoms(sp.Function))
            refuse(f"entry {k} = {e} depends on {', '.join(what)}, not only on t and math's functions")
        exprs.append(e)
    return exprs, t


def _C_FUNCTIONS():
    """The sympy functions :func:`sympy_math` maps math's onto (each has a C99 counterpart)."""
    import sympy as sp
    return (sp.sin, sp.cos, sp.tan, sp.asin, sp.acos, sp.atan, sp.atan2, sp.sinh, sp.cosh, sp.tanh, sp.asinh,
            sp.acosh, sp.atanh, sp.exp, sp.log, sp.Abs, sp.erf, sp.erfc)
