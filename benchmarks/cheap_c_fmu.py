"""Benchmark helper: a trivially cheap FMI 2.0 co-simulation FMU in C with another FMU's interface.

    python benchmarks/cheap_c_fmu.py SRC.fmu OUT.fmu

:func:`cheap_copy` reads an FMU's modelDescription.xml (variables, value references,
causalities, ModelStructure), keeps it as it is (only the model identifier changes),
and compiles with the machine's C compiler (``cc``) a shared library whose every call
costs next to nothing: values stored by value reference, each Real output a first-order
lag of the mean of the Real inputs (outputs that declare dependencies on inputs are
also recomputed at every fmi2SetReal, so direct feedthrough is real), Booleans and
Integers stored, Strings accepted.  All loops built from such FMUs stay bounded.

The point is to measure the co-simulation master's own cost per step: with these FMUs
the FMUs' share of the loop is a few tens of nanoseconds per call, so what remains is
the master's Python and the ctypes calls it makes.  Needs fmpy (for its FMI headers,
``fmpy/c-code``) and a C compiler.  Not part of hgadapt.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tempfile
import zipfile

C_TEMPLATE = r"""
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

#define NV %(nv)d
static const int REAL_IN[] = {%(real_in)s};      static const int N_REAL_IN = %(n_real_in)d;
static const int STATE_OUT[] = {%(state_out)s};  static const int N_STATE_OUT = %(n_state_out)d;
static const int FEED_OUT[] = {%(feed_out)s};    static const int N_FEED_OUT = %(n_feed_out)d;
static const double REAL_START[NV] = {%(real_start)s};
static const int INT_START[NV] = {%(int_start)s};

typedef struct { double r[NV]; double x[NV]; int i[NV]; double t; } Inst;

static double mean_in(const Inst *c) {
    double s = 0.0; int k;
    for (k = 0; k < N_REAL_IN; k++) s += c->r[REAL_IN[k]];
    return N_REAL_IN ? s / N_REAL_IN : 1.0;
}
static void feed(Inst *c) {
    double m = mean_in(c); int k;
    for (k = 0; k < N_FEED_OUT; k++) c->r[FEED_OUT[k]] = 0.5 * c->x[FEED_OUT[k]] + 0.5 * m;
}
static void start(Inst *c) {
    memcpy(c->r, REAL_START, sizeof c->r); memset(c->x, 0, sizeof c->x);
    memcpy(c->i, INT_START, sizeof c->i); c->t = 0.0;
}

const char* fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char* fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) { return fmi2OK; }
fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String loc,
                              const fmi2CallbackFunctions* f, fmi2Boolean vis, fmi2Boolean log) {
    Inst *c = (Inst*)calloc(1, sizeof(Inst)); if (c) start(c); return c;
}
void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0, fmi2Boolean sd, fmi2Real t1) {
    ((Inst*)c)->t = t0; return fmi2OK;
}
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { feed((Inst*)c); return fmi2OK; }
fmi2Status fmi2Terminate(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) { start((Inst*)c); return fmi2OK; }
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    size_t k; for (k = 0; k < n; k++) { if (vr[k] >= NV) return fmi2Error; v[k] = ((Inst*)c)->r[vr[k]]; } return fmi2OK;
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    size_t k; for (k = 0; k < n; k++) { if (vr[k] >= NV) return fmi2Error; v[k] = ((Inst*)c)->i[vr[k]]; } return fmi2OK;
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    return fmi2GetInteger(c, vr, n, v);
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    size_t k; for (k = 0; k < n; k++) v[k] = ""; return fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    size_t k; for (k = 0; k < n; k++) { if (vr[k] >= NV) return fmi2Error; ((Inst*)c)->r[vr[k]] = v[k]; }
    feed((Inst*)c); return fmi2OK;
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    size_t k; for (k = 0; k < n; k++) { if (vr[k] >= NV) return fmi2Error; ((Inst*)c)->i[vr[k]] = v[k]; } return fmi2OK;
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {
    return fmi2SetInteger(c, vr, n, v);
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) { return fmi2OK; }
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate* s) { return fmi2Error; }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { return fmi2Error; }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate* s) { return fmi2Error; }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t* n) { return fmi2Error; }
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) { return fmi2Error; }
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate* s) { return fmi2Error; }
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference a[], size_t na,
        const fmi2ValueReference b[], size_t nb, const fmi2Real dv[], fmi2Real d[]) { return fmi2Error; }
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
        const fmi2Integer o[], const fmi2Real v[]) { return fmi2Error; }
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
        const fmi2Integer o[], fmi2Real v[]) { return fmi2Error; }
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean nsp) {
    Inst *s = (Inst*)c; double m = mean_in(s); int k;
    for (k = 0; k < N_STATE_OUT; k++) { double *x = &s->r[STATE_OUT[k]]; *x = 0.9 * *x + 0.1 * m; }
    for (k = 0; k < N_FEED_OUT; k++) { double *x = &s->x[FEED_OUT[k]]; *x = 0.9 * *x + 0.1 * m; }
    feed(s); s->t = t + h; return fmi2OK;
}
fmi2Status fmi2CancelStep(fmi2Component c) { return fmi2Error; }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status* v) { return fmi2Error; }
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real* v) { return fmi2Error; }
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer* v) { return fmi2Error; }
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean* v) { return fmi2Error; }
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String* v) { return fmi2Error; }
"""


def _headers():
    import fmpy
    return os.path.join(os.path.dirname(fmpy.__file__), "c-code")


def cheap_copy(src, dst, prefix="Cheap"):
    """Write ``dst``: an FMU with ``src``'s modelDescription.xml and a trivial C implementation.

    Resources named ``*.json`` and the code id ``resources/hgadapt/_fmu_id.txt`` are copied
    too (hgadapt's staleness check reads the id: without it the copy would count as stale
    and be rebuilt as the real FMU).
    Returns ``dst``.
    """
    from fmpy import read_model_description

    md = read_model_description(src)
    ident = md.coSimulation.modelIdentifier
    new_ident = prefix + ident
    nv = max(v.valueReference for v in md.modelVariables) + 1
    real_start, int_start = [0.0] * nv, [0] * nv
    real_in, state_out, feed_out = [], [], []
    deps = {u.variable.name: u.dependencies for u in md.outputs}
    for v in md.modelVariables:
        vr = v.valueReference
        if v.type == "Real":
            real_start[vr] = float(v.start) if v.start is not None else 0.0
            if v.causality == "input":
                real_in.append(vr)
            elif v.causality == "output":
                d = deps.get(v.name)
                (feed_out if d is None or len(d) else state_out).append(vr)
        elif v.type in ("Integer", "Boolean", "Enumeration") and v.start is not None:
            int_start[vr] = int(v.start in ("true", True)) if v.type == "Boolean" else int(v.start)

    def arr(xs):
        return ", ".join(repr(x) for x in xs) or "0"

    code = C_TEMPLATE % {"nv": nv, "real_in": arr(real_in), "n_real_in": len(real_in),
                         "state_out": arr(state_out), "n_state_out": len(state_out),
                         "feed_out": arr(feed_out), "n_feed_out": len(feed_out),
                         "real_start": arr(real_start), "int_start": arr(int_start)}
    work = tempfile.mkdtemp(prefix="cheap_fmu_")
    try:
        with open(os.path.join(work, "fmu.c"), "w") as f:
            f.write(code)
        os.makedirs(os.path.join(work, "binaries", "linux64"))
        lib = os.path.join(work, "binaries", "linux64", new_ident + ".so")
        subprocess.run(["cc", "-O2", "-shared", "-fPIC", f"-I{_headers()}", "-o", lib,
                        os.path.join(work, "fmu.c")], check=True)
        with zipfile.ZipFile(src) as zf:
            xml = zf.read("modelDescription.xml").decode("utf-8")
            resources = {n: zf.read(n) for n in zf.namelist()
                         if n.startswith("resources/") and (n.endswith(".json") or n.endswith("/_fmu_id.txt"))}
        xml = re.sub(r'modelIdentifier="[^"]*"', f'modelIdentifier="{new_ident}"', xml)
        xml = xml.replace("needsExecutionTool=\"true\"", "needsExecutionTool=\"false\"")
        with zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.writestr("modelDescription.xml", xml)
            zf.write(lib, f"binaries/linux64/{new_ident}.so")
            zf.write(os.path.join(work, "fmu.c"), "sources/fmu.c")
            for name, blob in resources.items():
                zf.writestr(name, blob)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return dst


def cheap_loop_fmus(fmu_dir, out_dir, name="example3"):
    """Cheap copies of ``fmu_dir``'s controller, plant and reference FMUs of ``name``, in ``out_dir``."""
    os.makedirs(out_dir, exist_ok=True)
    return {kind: cheap_copy(os.path.join(fmu_dir, f"{kind}_{name}.fmu"), os.path.join(out_dir, f"{kind}_{name}.fmu"))
            for kind in ("controller", "plant", "reference")}


if __name__ == "__main__":
    print(cheap_copy(sys.argv[1], sys.argv[2]))
