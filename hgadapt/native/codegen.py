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
           "generated_controller"]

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


def plant_functions_c(name, f0, f, xs, zs, args=("x", "z"), outs=("f0", "f")):
    """A C function ``void name(const double *x, const double *z, double *f0, double *f)``.

    The expressions are renamed to C identifiers and printed with ``sympy.ccode``
    (C99) as they are: no simplification and no common-subexpression elimination,
    which would change the floating-point operations (a traced function's
    expression keeps its own operations; see :mod:`hgadapt.native.trace`).
    """
    import sympy as sp
    rename = {s: sp.Symbol(f"hg_{args[0]}{i + 1}") for i, s in enumerate(xs)}
    rename.update({s: sp.Symbol(f"hg_{args[1]}{i + 1}") for i, s in enumerate(zs)})
    with sp.evaluate(False):
        exprs = [sp.sympify(e, evaluate=False).xreplace(rename) for e in [f0] + list(f)]
    subs, reduced = [], exprs
    used = set()
    for e in [e for _, e in subs] + reduced:
        used |= {str(s) for s in e.free_symbols}
    lines = [f"static void {name}(const double *{args[0]}, const double *{args[1]}, double *{outs[0]}, "
             f"double *{outs[1]}) {{"]
    for i, s in enumerate(xs):
        if f"hg_{args[0]}{i + 1}" in used:
            lines.append(f"    const double hg_{args[0]}{i + 1} = {args[0]}[{i}];")
    for i, s in enumerate(zs):
        if f"hg_{args[1]}{i + 1}" in used:
            lines.append(f"    const double hg_{args[1]}{i + 1} = {args[1]}[{i}];")
    lines.append(f"    (void){args[0]};")
    lines.append(f"    (void){args[1]};")
    for sym, e in subs:
        lines.append(f"    const double {sym} = {sp.ccode(e, standard='C99')};")
    lines.append(f"    *{outs[0]} = {sp.ccode(reduced[0], standard='C99')};")
    for i, e in enumerate(reduced[1:]):
        lines.append(f"    {outs[1]}[{i}] = {sp.ccode(e, standard='C99')};")
    lines.append("}")
    return "\n".join(lines)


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
    text = _header(title, source, version) + f"""
#include <math.h>
#include <stddef.h>

#include "hg_controller_fmu.h"
#include "hg_design.h"

const char HG_GUID[] = {c_string(guid)};
const char HG_MODEL_IDENTIFIER[] = {c_string(identifier)};
const double HG_DEFAULT_STEP = {c_double(default_step)};

const hg_variable HG_VARIABLES[] = {{
{_variable_table(variables, controller_role)}
}};
const int HG_N_VARIABLES = {len(variables)};

/* f0(x, z) and f(x, z) of the input-output form, x = [y .. y^(n-1)], z = [u .. u^(m-1)] */
{plant_functions_c("plant_functions", f0, f, xs, zs)}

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
