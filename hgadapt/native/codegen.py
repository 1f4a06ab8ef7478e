"""The one generated C file of a native FMU (``hg_generated.c``).

What is plant- or design-specific, and only that: the plant's functions f0 and f
(from the sympy expressions of :mod:`hgadapt.native.trace`, through ``sympy.ccode``
with common subexpressions eliminated), the design's numbers, the FMU's variables
(value references, types, causalities, start values: read from the same
``modelDescription.xml`` that goes into the FMU) and the GUID.  The generic C in
``hgadapt/native/c/`` reads them through ``hg_design.h``.
"""

from __future__ import annotations

import re

from ..errors import HgadaptError

__all__ = ["c_double", "c_string", "variables_from_xml", "plant_functions_c", "controller_role",
           "generated_controller", "generated_plant", "generated_reference", "c_function"]

_TYPES = {"Real": "HG_REAL", "Integer": "HG_INTEGER", "Boolean": "HG_BOOLEAN", "String": "HG_STRING"}
_CAUS = {"parameter": "HG_PARAMETER", "input": "HG_INPUT", "output": "HG_OUTPUT"}


def c_double(v):
    """A double as a C literal that reads back exactly (Python's repr is the shortest such)."""
    v = float(v)
    if v != v or v in (float("inf"), float("-inf")):
        raise HgadaptError(f"cannot write the non-finite number {v} into C")
    text = repr(v)
    return text if ("." in text or "e" in text) else text + ".0"


def c_string(text):
    """A C string literal."""
    out = []
    for ch in str(text):
        if ch in '\\"':
            out.append("\\" + ch)
        elif ch == "\n":
            out.append("\\n")
        elif ord(ch) < 32 or ord(ch) > 126:
            out.append("?")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _array(values, fmt=c_double):
    return "{" + ", ".join(fmt(v) for v in values) + "}" if values else "{0}"


def variables_from_xml(root):
    """The ModelVariables of a modelDescription (an ElementTree root) as dicts, in order."""
    out = []
    for sv in root.find("ModelVariables"):
        child = sv[0]
        out.append({"name": sv.get("name"), "vr": int(sv.get("valueReference")), "type": child.tag,
                    "causality": sv.get("causality", "local"), "variability": sv.get("variability"),
                    "start": child.get("start")})
    return out


_INDEXED = [(r"yr_d(\d+)", "HG_C_YR", 0), (r"y_d(\d+)", "HG_C_YD", 0), (r"S_(\d+)", "HG_C_S_I", 1),
            (r"gamma_(\d+)", "HG_C_GAMMA", 1), (r"theta_hat0_(\d+)", "HG_C_THETA_HAT0", 1),
            (r"adapt_(\d+)", "HG_C_ADAPT", 1), (r"e_hat0_(\d+)", "HG_C_E_HAT0", 1),
            (r"theta_hat_(\d+)", "HG_C_THETA_HAT", 1), (r"e_hat_(\d+)", "HG_C_E_HAT", 1)]
_PLAIN = {"y": "HG_C_Y", "yr": "HG_C_YR", "epsilon": "HG_C_EPSILON", "sampling_period": "HG_C_SAMPLING_PERIOD",
          "observer_method": "HG_C_OBSERVER_METHOD", "state_feedback": "HG_C_STATE_FEEDBACK",
          "allow_unstable_observer": "HG_C_ALLOW_UNSTABLE_OBSERVER", "S": "HG_C_S", "u": "HG_C_U",
          "v": "HG_C_V", "v_saturated": "HG_C_V_SATURATED", "phi_saturated": "HG_C_PHI_SATURATED",
          "projecting": "HG_C_PROJECTING", "measurement_invalid": "HG_C_MEASUREMENT_INVALID",
          "invalid_samples": "HG_C_INVALID_SAMPLES"}


def controller_role(name):
    """(role, index) of a controller FMU variable; HgadaptError for a name the C does not know."""
    if name in _PLAIN:
        return _PLAIN[name], 0
    for pattern, role, base in _INDEXED:
        mt = re.fullmatch(pattern, name)
        if mt:
            return role, int(mt.group(1)) - base
    raise HgadaptError(f"the native controller does not implement the variable {name!r} of the Python "
                       "controller FMU; the two runtimes must have the same interface")


def _variable_table(variables, role_of):
    rows = []
    for v in variables:
        role, index = role_of(v["name"])
        start, start_s = "0.0", "NULL"
        if v["start"] is not None:
            if v["type"] == "String":
                start_s = c_string(v["start"])
            elif v["type"] == "Boolean":
                start = "1.0" if v["start"] in ("true", "1") else "0.0"
            else:
                start = c_double(float(v["start"]))
        rows.append(f"    {{{v['vr']}u, {_TYPES[v['type']]}, {_CAUS[v['causality']]}, {role}, {index}, "
                    f"{c_string(v['name'])}, {start}, {start_s}}},")
    return "\n".join(rows)


def plant_functions_c(name, f0, f, xs, zs):
    """``static void name(const double *x, const double *z, double *f0, double *f)`` (:func:`c_function`)."""
    return c_function(f"static void {name}(const double *x, const double *z, double *f0, double *f)",
                      [(s, f"x[{i}]") for i, s in enumerate(xs)] + [(s, f"z[{i}]") for i, s in enumerate(zs)],
                      [("*f0", f0)] + [(f"f[{i}]", e) for i, e in enumerate(f)])


def c_function(signature, inputs, outputs):
    """A C function computing sympy expressions as they are (no simplification, no cse).

    Parameters
    ----------
    signature : str
        ``static void name(const double *xi, double u, ...)``.
    inputs : list of (sympy.Symbol, str)
        Each symbol and the C expression it is read from (``"xi[0]"``).
    outputs : list of (str, expression)
        The C lvalue (``"dxi[0]"``) and the expression assigned to it.
    """
    import sympy as sp
    names = {sym: sp.Symbol(f"hg_v{i}") for i, (sym, _) in enumerate(inputs)}
    with sp.evaluate(False):
        exprs = [(lv, sp.sympify(e, evaluate=False).xreplace(names)) for lv, e in outputs]
    used = set()
    for _, e in exprs:
        used |= {str(s) for s in e.free_symbols}
    lines = [signature + " {"]
    lines += [f"    (void){name};" for name in re.findall(r"(\w+)\s*(?=[,)])", signature)]
    for sym, src in inputs:
        if str(names[sym]) in used:
            lines.append(f"    const double {names[sym]} = {src};")
    for lv, e in exprs:
        lines.append(f"    {lv} = {sp.ccode(e, standard='C99')};")
    return "\n".join(lines) + "\n}"


def _plant_role(state_names, param_names):
    states = {nm: i for i, nm in enumerate(state_names)}
    params = {nm: i for i, nm in enumerate(param_names)}

    def role(name):
        if name == "u":
            return "HG_P_U", 0
        if name == "y0":
            return "HG_P_Y0", 0
        if name == "internal_step":
            return "HG_P_INTERNAL_STEP", 0
        if name == "y":
            return "HG_P_Y", 0
        if name in params:
            return "HG_P_PARAM", params[name]
        if name in states:
            return "HG_P_STATE", states[name]
        mt = re.fullmatch(r"y_d(\d+)", name)
        if mt:
            return "HG_P_YD", int(mt.group(1))
        raise HgadaptError(f"the native plant does not implement the variable {name!r} of the Python plant FMU")
    return role


def generated_plant(*, guid, identifier, default_step, variables, plant, physical, title, source, version):
    """The text of a plant FMU's hg_generated.c: the physical model traced from its Python functions."""
    import sympy as sp

    from .trace import trace_function
    N, n, m = physical.n_states, plant.n, plant.m
    pnames = list(physical.params)
    if N > 16 or len(pnames) > 32 or n > 10:
        raise HgadaptError(f"the native plant supports at most 16 states and 32 parameters (this one: {N}, "
                           f"{len(pnames)}); build it with --runtime python")
    xi = list(sp.symbols(f"hg_xi1:{N + 1}"))
    u = sp.Symbol("hg_u")
    prm = {nm: sp.Symbol(f"hg_prm_{i}") for i, nm in enumerate(pnames)}
    zs = list(sp.symbols(f"hg_z1:{m + 1}")) if m else []
    y0 = sp.Symbol("hg_y0")
    rhs = list(trace_function(physical.rhs, (list(xi), u, dict(prm)), "rhs"))
    out = trace_function(physical.output, (list(xi),), "output")
    io = list(trace_function(physical.io_state, (list(xi), list(zs), dict(prm)), "io_state"))
    init = list(trace_function(physical.initial_state, (y0,), "initial_state"))
    if len(rhs) != N or len(init) != N or len(io) != n:
        raise HgadaptError(f"the physical model returned {len(rhs)} derivatives, {len(init)} initial states and "
                           f"{len(io)} io states for {N} states and n = {n}")
    xin = [(s, f"xi[{i}]") for i, s in enumerate(xi)]
    prmin = [(prm[nm], f"prm[{i}]") for i, nm in enumerate(pnames)]
    zin = [(s, f"z[{i}]") for i, s in enumerate(zs)]
    state_names = [v["name"] for v in variables if v["causality"] == "output" and v["name"] != "y"
                   and not re.fullmatch(r"y_d\d+", v["name"])]
    funcs = "\n\n".join([
        c_function("static void plant_rhs(const double *xi, double u, const double *prm, double *dxi)",
                   xin + [(u, "u")] + prmin, [(f"dxi[{i}]", e) for i, e in enumerate(rhs)]),
        c_function("static void plant_output(const double *xi, double *y)", xin, [("*y", out)]),
        c_function("static void plant_io_state(const double *xi, const double *z, const double *prm, double *x)",
                   xin + zin + prmin, [(f"x[{i}]", e) for i, e in enumerate(io)]),
        c_function("static void plant_initial_state(double y0, double *xi)", [(y0, "y0")],
                   [(f"xi[{i}]", e) for i, e in enumerate(init)]),
    ])
    return _preamble(title, source, version, "hg_plant_fmu.h", guid, identifier, default_step, variables,
                     _plant_role(state_names, pnames)) + f"""
{_constant_macros(funcs)}
{funcs}

const hg_plant_design HG_PLANT_DESIGN = {{
    .n = {n}, .m = {m}, .n_states = {N}, .n_params = {len(pnames)},
    .rhs = plant_rhs, .output = plant_output, .io_state = plant_io_state, .initial_state = plant_initial_state,
    .param_names = {{{", ".join(c_string(p) for p in pnames) or "NULL"}}},
}};
"""


def _reference_role(name):
    plain = {"amplitude": "HG_R_AMPLITUDE", "omega": "HG_R_OMEGA", "phase": "HG_R_PHASE", "offset": "HG_R_OFFSET",
             "period": "HG_R_PERIOD", "yr": "HG_R_YR"}
    if name in plain:
        return plain[name], 0
    for pattern, role, base in ((r"c_(\d+)", "HG_R_C", 1), (r"yr_d(\d+)", "HG_R_YR", 0)):
        mt = re.fullmatch(pattern, name)
        if mt:
            return role, int(mt.group(1)) - base
    raise HgadaptError(f"the native reference does not implement the variable {name!r} of the Python reference FMU")


def _constant_macros(text):
    """``#define``s of the M_PI, M_SQRT2, ... that ``text`` uses (sympy.ccode writes them; POSIX, not C99)."""
    from sympy.printing.c import get_math_macros
    macros = {}
    for value, name in get_math_macros().items():
        if name not in macros and re.search(rf"\b{name}\b", text):
            try:
                macros[name] = c_double(float(value))
            except TypeError:      # sympy lists some twice, once with an unevaluated Sqrt
                pass
    return "".join(f"#ifndef {name}\n#define {name} {v}\n#endif\n" for name, v in sorted(macros.items()))


def generated_reference(*, guid, identifier, default_step, variables, reference, title, source, version,
                        traced=None):
    """The text of a reference FMU's hg_generated.c (the generator's kind and order; its numbers are parameters).

    ``traced``: for a user's reference class (``reference["kind"] == "user"``), the
    (expressions, t) of :func:`hgadapt.native.trace.reference_expressions`, printed
    as the C of y_r .. y_r^(n); the generic C runs it as it runs an expression.
    """
    kinds = {"sinusoid": 0, "reference_model": 1, "expression": 2, "user": 2}
    if reference["kind"] not in kinds:
        raise HgadaptError(f"reference kind {reference['kind']!r} has no native FMU")
    n = (len(reference["coefficients"]) if reference["kind"] == "reference_model" else int(reference["n"]))
    if n > 10:
        raise HgadaptError(f"the native reference supports n <= 10, this one has n = {n}")
    funcs, pointer = "", "NULL"
    if reference["kind"] == "expression":
        # The same expressions as the Python FMU's, printed by sympy.ccode when the design was made.
        exprs = list(reference["c"])
        if len(exprs) != n + 1:
            raise HgadaptError(f"expression reference: {len(exprs)} C expressions for n = {n}")
        body = "\n".join(f"    out[{k}] = {e};" for k, e in enumerate(exprs))
        funcs = _constant_macros("\n".join(exprs))
        funcs += ("\n/* y_r, y_r', ..., y_r^(n) of t: " + reference["expression"].replace("*/", "* /") + " */\n"
                 f"static void reference_outputs(double t, double *out) {{\n{body}\n}}\n")
        pointer = "reference_outputs"
    elif reference["kind"] == "user":
        if traced is None or len(traced[0]) != n + 1:
            raise HgadaptError(f"the user reference {reference['class']}: its output traced into n + 1 = {n + 1} "
                               "expressions is needed (hgadapt.native.trace.reference_expressions)")
        exprs, t = traced
        body = c_function("static void reference_outputs(double t, double *out)", [(t, "t")],
                          [(f"out[{k}]", e) for k, e in enumerate(exprs)])
        funcs = _constant_macros(body)
        funcs += (f"\n/* y_r, y_r', ..., y_r^(n) of t: {c_string(reference['class'])[1:-1]}.output of the design "
                  f"file, traced */\n{body}\n")
        pointer = "reference_outputs"
    return _preamble(title, source, version, "hg_reference_fmu.h", guid, identifier, default_step, variables,
                     _reference_role) + f"""
{funcs}
const hg_reference_design HG_REFERENCE_DESIGN = {{ .kind = {kinds[reference["kind"]]}, .n = {n}, .outputs = {pointer} }};
"""


def _preamble(title, source, version, model_header, guid, identifier, default_step, variables, role_of):
    """What every hg_generated.c begins with: the header comment, the includes, the GUID, the model
    identifier, the default step and the variable table (hg_design.h)."""
    return _header(title, source, version) + f"""
#include <math.h>
#include <stddef.h>

#include "hg_design.h"
#include "{model_header}"

const char HG_GUID[] = {c_string(guid)};
const char HG_MODEL_IDENTIFIER[] = {c_string(identifier)};
const double HG_DEFAULT_STEP = {c_double(default_step)};

const hg_variable HG_VARIABLES[] = {{
{_variable_table(variables, role_of)}
}};
const int HG_N_VARIABLES = {len(variables)};
"""


def _header(title, source, version):
    return (f"/*\n * Generated by hgadapt {version} for {title}\n * from {source}.\n"
            " * Do not edit: `hgadapt build --runtime native` writes it again.  The generic C beside it\n"
            " * (hg_*.c) is the same in every hgadapt FMU.\n */\n")


def generated_controller(*, guid, identifier, default_step, variables, design, omega, expressions,
                         forward_euler_limit, method, title, source, version):
    """The text of a controller FMU's hg_generated.c.

    Parameters
    ----------
    guid, identifier : str
    default_step : float
    variables : list of dict
        :func:`variables_from_xml` of the FMU's model description.
    design : dict
        :meth:`hgadapt.design_data.DesignData.to_dict`.
    omega : Hypercube or Ball
    expressions : tuple
        :func:`hgadapt.native.trace.plant_expressions` of the plant.
    """
    n, m, p = design["n"], design["m"], design["p"]
    f0, f, xs, zs = expressions
    ball = omega.kind == "ball"
    gamma = ", ".join(_array(row) for row in design["Gamma"])
    g0 = design.get("g0")
    functions = plant_functions_c("plant_functions", f0, f, xs, zs)
    text = _preamble(title, source, version, "hg_controller_fmu.h", guid, identifier, default_step, variables,
                     controller_role) + f"""
{_constant_macros(functions)}
/* f0(x, z) and f(x, z) of the input-output form, x = [y .. y^(n-1)], z = [u .. u^(m-1)] */
{functions}

const hg_controller_design HG_CONTROLLER_DESIGN = {{
    .n = {n}, .m = {m}, .p = {p},
    .K = {_array(design["K"])},
    .Pb = {_array(design["Pb"])},
    .S = {c_double(design["S"])},
    .S_i = {_array(design["S_i"])},
    .Gamma = {{{gamma}}},
    .alpha = {_array(design["alpha"])},
    .epsilon = {c_double(design["epsilon"])},
    .adapt = {_array(design["adapt"], lambda a: "1" if a else "0")},
    .theta_hat0 = {_array(design["theta_hat0"])},
    .omega_ball = {1 if ball else 0},
    .lower = {_array([] if ball else omega.lower)},
    .upper = {_array([] if ball else omega.upper)},
    .ball_k = {c_double(omega.k if ball else 0.0)},
    .delta = {c_double(omega.delta)},
    .g0 = {c_double(g0)},
    .g = {_array(design["g"])},
    .functions = plant_functions,
    .forward_euler_limit = {c_double(forward_euler_limit)},
    .default_method = {c_string(method)},
    .omega_text = {c_string(str(omega.to_dict()))},
}};
"""
    if len(variables) > 160 or sum(v["type"] == "String" for v in variables) > 4:
        raise HgadaptError(f"the native FMU holds at most 160 variables and 4 strings; this one has {len(variables)}")
    if n > 10 or p > 16 or m > 9:
        raise HgadaptError(f"the native controller supports n <= 10, m <= 9, p <= 16 (this plant: n = {n}, "
                           f"m = {m}, p = {p}); build it with --runtime python")
    return text
