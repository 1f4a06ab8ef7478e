/* hg_fmi2: the FMI 2.0 co-simulation functions of every native hgadapt FMU (see hg_fmi2.h). */
#include "hg_fmi2.h"

#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define STATE_MAGIC 0x48474144u          /* "HGAD" */
#define STATE_VERSION 1u

/* ------------------------------------------------------------------ logging */

void hg_log(hg_instance *inst, fmi2Status status, const char *fmt, ...) {
    if (!inst || !inst->cb.logger) return;
    if (status < fmi2Discard && !inst->logging_on) return;
    char msg[2 * HG_MSG], esc[4 * HG_MSG];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    hg_escape_percent(msg, esc, sizeof esc);   /* the message is a format string to the host's logger */
    inst->cb.logger(inst->cb.componentEnvironment, inst->name, status, hg_status_category(status), esc);
}

const char *hg_repr(double v, char *buf, size_t size) {
    if (!buf || size < 8) return "?";
    if (isnan(v)) {
        snprintf(buf, size, "nan");
    } else if (isinf(v)) {
        snprintf(buf, size, v > 0 ? "inf" : "-inf");
    } else {
        for (int prec = 1; prec <= 17; prec++) {
            snprintf(buf, size, "%.*g", prec, v);
            if (strtod(buf, NULL) == v) break;
        }
        /* Python writes 1e+16 as 1e+16 but 100.0 as 100.0 and 1e-05 as 1e-05. */
        char *e = strchr(buf, 'e');
        if (!e && !strchr(buf, '.')) {
            size_t len = strlen(buf);
            if (len + 2 < size) memcpy(buf + len, ".0", 3);
        } else if (e && (e[1] == '+' || e[1] == '-') && e[2] == '0' && e[3] != '\0') {
            /* C writes e-05 and Python e-05 too: nothing to do. */
        }
    }
    return buf;
}

/* ----------------------------------------------------------------- values */

static int position_of(const hg_instance *inst, unsigned int vr) {
    if (vr < HG_MAX_VARS) return inst->position[vr];
    for (int i = 0; i < HG_N_VARIABLES; i++)
        if (HG_VARIABLES[i].vr == vr) return i;
    return -1;
}

int hg_has(const hg_instance *inst, int role, int index) {
    return role >= 0 && role < HG_MAX_ROLES && index >= 0 && index <= HG_MAX_P &&
           inst->slot[role][index] >= 0;
}

double hg_real(const hg_instance *inst, int role, int index) {
    return hg_has(inst, role, index) ? inst->core.values.real[inst->slot[role][index]] : NAN;
}

int hg_int(const hg_instance *inst, int role, int index) {
    return hg_has(inst, role, index) ? inst->core.values.integer[inst->slot[role][index]] : 0;
}

const char *hg_string(const hg_instance *inst, int role, int index) {
    if (!hg_has(inst, role, index)) return "";
    return inst->core.values.string[inst->string_slot[inst->slot[role][index]]];
}

double hg_time(const hg_instance *inst) { return inst->core.t0 + (double)inst->core.k * inst->core.h; }

static void start_values(hg_instance *inst) {
    hg_core *c = &inst->core;
    memset(c, 0, sizeof *c);
    c->phase = HG_INSTANTIATED;
    for (int i = 0; i < HG_N_VARIABLES; i++) {
        const hg_variable *v = &HG_VARIABLES[i];
        if (v->causality == HG_OUTPUT) continue;
        if (v->type == HG_REAL) c->values.real[i] = v->start;
        else if (v->type == HG_STRING)
            snprintf(c->values.string[inst->string_slot[i]], HG_MAX_STRING, "%s", v->start_string);
        else c->values.integer[i] = (int)v->start;
    }
    c->params_dirty = 1;
    memset(inst->model, 0, hg_model_state_size());
    hg_model_init(inst);
}

/* ------------------------------------------------------- calling sequence */

/* The states and the table of which call is allowed in which: hg_fmi2_rules.h. */
static int allowed(hg_instance *inst, const char *fn, int phases) {
    char msg[HG_MSG];
    if (hg_sequence_ok(inst->core.phase, phases, fn, msg, sizeof msg)) return 1;
    hg_log(inst, fmi2Error, "%s", msg);
    return 0;
}

#define CHECK_INSTANCE(c, fn)                                                     \
    hg_instance *inst = (hg_instance *)(c);                                       \
    if (!inst) return fmi2Error;                                                  \
    (void)fn

#define CHECK_ARRAY(ptr, count, fn, what)                                         \
    if ((count) > 0 && !(ptr)) {                                                  \
        hg_log(inst, fmi2Error, "%s refused: %s is NULL", fn, what);              \
        return fmi2Error;                                                         \
    }

/* ------------------------------------------------------------ common functions */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    CHECK_INSTANCE(c, "fmi2SetDebugLogging");
    CHECK_ARRAY(categories, nCategories, "fmi2SetDebugLogging", "categories");
    inst->logging_on = loggingOn != fmi2False;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    (void)fmuResourceLocation;
    (void)visible;
    if (!functions || !functions->logger) return NULL;   /* nobody to tell */
    hg_instance probe;
    memset(&probe, 0, sizeof probe);
    probe.cb = *functions;
    snprintf(probe.name, sizeof probe.name, "%s", instanceName ? instanceName : "?");
    char why[2 * HG_MSG];
    if (hg_instantiate_refusal(instanceName, fmuType, fmuGUID, HG_GUID, HG_MODEL_IDENTIFIER, why, sizeof why)) {
        hg_log(&probe, fmi2Error, "%s", why);
        return NULL;
    }
    hg_instance *inst = (hg_instance *)calloc(1, sizeof *inst);
    void *model = calloc(1, hg_model_state_size());
    if (!inst || !model) {
        free(inst);
        free(model);
        hg_log(&probe, fmi2Error, "fmi2Instantiate: out of memory");
        return NULL;
    }
    *inst = probe;
    inst->model = model;
    inst->logging_on = loggingOn != fmi2False;
    for (int r = 0; r < HG_MAX_ROLES; r++)
        for (int i = 0; i <= HG_MAX_P; i++) inst->slot[r][i] = -1;
    int strings = 0;
    for (int i = 0; i < HG_MAX_VARS; i++) inst->position[i] = -1;
    for (int i = 0; i < HG_N_VARIABLES && i < HG_MAX_VARS; i++) {
        if (HG_VARIABLES[i].vr < HG_MAX_VARS) inst->position[HG_VARIABLES[i].vr] = i;
        const hg_variable *v = &HG_VARIABLES[i];
        if (v->role >= 0 && v->role < HG_MAX_ROLES && v->index >= 0 && v->index <= HG_MAX_P)
            inst->slot[v->role][v->index] = i;
        inst->string_slot[i] = (v->type == HG_STRING && strings < HG_MAX_STRINGS) ? strings++ : 0;
    }
    start_values(inst);
    return inst;
}

void fmi2FreeInstance(fmi2Component c) {
    hg_instance *inst = (hg_instance *)c;
    if (!inst) return;
    free(inst->model);
    free(inst);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    CHECK_INSTANCE(c, "fmi2SetupExperiment");
    (void)toleranceDefined;
    (void)tolerance;
    char why[HG_MSG];
    if (!allowed(inst, "fmi2SetupExperiment", HG_SEQ_SETUP_EXPERIMENT)) return fmi2Error;
    if (hg_setup_refusal(startTime, stopTimeDefined, stopTime, hg_repr, why, sizeof why)) {
        hg_log(inst, fmi2Error, "%s", why);
        return fmi2Error;
    }
    inst->core.t0 = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    CHECK_INSTANCE(c, "fmi2EnterInitializationMode");
    if (!allowed(inst, "fmi2EnterInitializationMode", HG_SEQ_ENTER_INITIALIZATION)) return fmi2Error;
    inst->core.phase = HG_INITIALIZATION;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    CHECK_INSTANCE(c, "fmi2ExitInitializationMode");
    if (!allowed(inst, "fmi2ExitInitializationMode", HG_SEQ_EXIT_INITIALIZATION)) return fmi2Error;
    inst->core.phase = HG_STEPPING;
    const char *why = hg_model_configure(inst);
    inst->core.params_dirty = 0;
    inst->core.inputs_dirty = 1;   /* the first sample uses the inputs as they stand */
    if (why) {
        inst->core.refused = 1;
        snprintf(inst->core.refused_msg, sizeof inst->core.refused_msg, "%s", why);
        hg_log(inst, fmi2Error, "parameters refused: %s. The FMU will not step; set valid values after fmi2Reset.",
               inst->core.refused_msg);
        return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    CHECK_INSTANCE(c, "fmi2Terminate");
    if (!allowed(inst, "fmi2Terminate", HG_SEQ_TERMINATE)) return fmi2Error;
    inst->core.phase = HG_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    CHECK_INSTANCE(c, "fmi2Reset");
    start_values(inst);
    return fmi2OK;
}

/* ------------------------------------------------------------ value transfer */

static const char *const TYPE_NAME[] = {"Real", "Integer", "Boolean", "String"};

/* The variable of `vr` if it has `type`, else NULL after logging why. */
static const hg_variable *lookup(hg_instance *inst, const char *fn, unsigned int vr, hg_type type, int *pos) {
    int i = position_of(inst, vr);
    if (i < 0) {
        hg_log(inst, fmi2Error, "%s: unknown value reference %u", fn, vr);
        return NULL;
    }
    if (HG_VARIABLES[i].type != type) {
        hg_log(inst, fmi2Error, "%s: value reference %u (%s) is a %s variable, not a %s", fn, vr,
               HG_VARIABLES[i].name, TYPE_NAME[HG_VARIABLES[i].type], TYPE_NAME[type]);
        return NULL;
    }
    *pos = i;
    return &HG_VARIABLES[i];
}

/* The current value of a parameter or input, as the Python FMU writes it in messages. */
static const char *current_text(const hg_instance *inst, const hg_variable *var, int pos, char *buf, size_t size) {
    switch (var->type) {
    case HG_REAL: return hg_repr(inst->core.values.real[pos], buf, size);
    case HG_BOOLEAN: snprintf(buf, size, "%s", inst->core.values.integer[pos] ? "True" : "False"); return buf;
    case HG_INTEGER: snprintf(buf, size, "%d", inst->core.values.integer[pos]); return buf;
    default: snprintf(buf, size, "'%s'", inst->core.values.string[inst->string_slot[pos]]); return buf;
    }
}

/* Why `var` may not be set now: 0 (it may), 1 (an output), 2 (a parameter after initialization). */
static int set_refusal(const hg_instance *inst, const hg_variable *var) {
    if (var->causality == HG_OUTPUT) return 1;
    if (var->causality == HG_PARAMETER && inst->core.phase != HG_INSTANTIATED &&
        inst->core.phase != HG_INITIALIZATION)
        return 2;
    return 0;
}

static void report_refusal(hg_instance *inst, const char *fn, const hg_variable *var, int pos, int why,
                           const char *value_text) {
    char now[HG_MAX_STRING + 8];
    if (why == 1) {
        hg_log(inst, fmi2Error, "%s: %s is an output; it cannot be set", fn, var->name);
    } else {
        hg_log(inst, fmi2Error, "%s is a fixed parameter: set it before fmi2ExitInitializationMode "
               "(the value %s was not used; %s stays %s)", var->name, value_text, var->name,
               current_text(inst, var, pos, now, sizeof now));
    }
}

static void mark_set(hg_instance *inst, const hg_variable *var) {
    if (var->causality == HG_INPUT) inst->core.inputs_dirty = 1;
    else inst->core.params_dirty = 1;
}

/* Every reference is checked before any value is taken: a refused call changes nothing. */
#define SET_BODY(FN, TYPE, STORE, TEXT, PRECHECK)                                            \
    CHECK_INSTANCE(c, FN);                                                                   \
    CHECK_ARRAY(vr, nvr, FN, "the value reference array");                                  \
    CHECK_ARRAY(value, nvr, FN, "the value array");                                          \
    if (!allowed(inst, FN, HG_SEQ_SET_VALUES)) return fmi2Error;                   \
    for (size_t i = 0; i < nvr; i++) {                                                       \
        int pos;                                                                             \
        char text[HG_MAX_STRING + 8];                                                        \
        const hg_variable *var = lookup(inst, FN, vr[i], TYPE, &pos);                        \
        if (!var) return fmi2Error;                                                          \
        PRECHECK;                                                                            \
        int why = set_refusal(inst, var);                                                    \
        if (why) {                                                                           \
            TEXT;                                                                            \
            report_refusal(inst, FN, var, pos, why, text);                                   \
            return fmi2Error;                                                                \
        }                                                                                    \
    }                                                                                        \
    for (size_t i = 0; i < nvr; i++) {                                                       \
        int pos = position_of(inst, vr[i]);                                                        \
        STORE;                                                                               \
        mark_set(inst, &HG_VARIABLES[pos]);                                                  \
    }                                                                                        \
    return fmi2OK

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    SET_BODY("fmi2SetReal", HG_REAL, inst->core.values.real[pos] = value[i],
             hg_repr(value[i], text, sizeof text), (void)0);
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    SET_BODY("fmi2SetInteger", HG_INTEGER, inst->core.values.integer[pos] = value[i],
             snprintf(text, sizeof text, "%d", value[i]), (void)0);
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    SET_BODY("fmi2SetBoolean", HG_BOOLEAN, inst->core.values.integer[pos] = value[i] != fmi2False,
             snprintf(text, sizeof text, "%s", value[i] ? "True" : "False"), (void)0);
}

static int string_ok(hg_instance *inst, const char *s, unsigned int vr) {
    if (!s) {
        hg_log(inst, fmi2Error, "fmi2SetString refused: the value for reference %u is NULL", vr);
        return 0;
    }
    if (strlen(s) >= HG_MAX_STRING) {
        hg_log(inst, fmi2Error, "fmi2SetString refused: the value for reference %u is longer than %d characters",
               vr, HG_MAX_STRING - 1);
        return 0;
    }
    return 1;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    SET_BODY("fmi2SetString", HG_STRING,
             snprintf(inst->core.values.string[inst->string_slot[pos]], HG_MAX_STRING, "%s", value[i]),
             snprintf(text, sizeof text, "'%s'", value[i]),
             if (!string_ok(inst, value[i], vr[i])) return fmi2Error);
}

static int gettable(hg_instance *inst, const char *fn) {
    return allowed(inst, fn, HG_SEQ_GET_VALUES);
}

static double value_of_real(hg_instance *inst, const hg_variable *var, int pos) {
    return var->causality == HG_OUTPUT ? hg_model_get_real(inst, var) : inst->core.values.real[pos];
}

static int value_of_int(hg_instance *inst, const hg_variable *var, int pos) {
    return var->causality == HG_OUTPUT ? hg_model_get_int(inst, var) : inst->core.values.integer[pos];
}

#define GET_BODY(FN, TYPE, LOAD)                                                             \
    CHECK_INSTANCE(c, FN);                                                                   \
    CHECK_ARRAY(vr, nvr, FN, "the value reference array");                                   \
    CHECK_ARRAY(value, nvr, FN, "the value array");                                          \
    if (!gettable(inst, FN)) return fmi2Error;                                               \
    for (size_t i = 0; i < nvr; i++) {                                                       \
        int pos;                                                                             \
        if (!lookup(inst, FN, vr[i], TYPE, &pos)) return fmi2Error;                          \
    }                                                                                        \
    hg_model_before_get(inst);                                                               \
    for (size_t i = 0; i < nvr; i++) {                                                       \
        int pos = position_of(inst, vr[i]);                                                        \
        const hg_variable *var = &HG_VARIABLES[pos];                                         \
        (void)var;                                                                           \
        LOAD;                                                                                \
    }                                                                                        \
    return fmi2OK

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    GET_BODY("fmi2GetReal", HG_REAL, value[i] = value_of_real(inst, var, pos));
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    GET_BODY("fmi2GetInteger", HG_INTEGER, value[i] = value_of_int(inst, var, pos));
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    GET_BODY("fmi2GetBoolean", HG_BOOLEAN, value[i] = value_of_int(inst, var, pos) ? fmi2True : fmi2False);
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    GET_BODY("fmi2GetString", HG_STRING, value[i] = inst->core.values.string[inst->string_slot[pos]]);
}

/* ------------------------------------------------------------------ stepping */

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    CHECK_INSTANCE(c, "fmi2DoStep");
    (void)noSetFMUStatePriorToCurrentPoint;
    hg_core *core = &inst->core;
    char b1[40], b2[40], b3[40];
    if (core->refused) {
        hg_log(inst, fmi2Error, "doStep refused: %s", core->refused_msg);
        return fmi2Discard;
    }
    if (!(HG_SEQ_DO_STEP & (1 << core->phase))) {
        hg_log(inst, fmi2Error, "doStep refused: called in the %s state; call fmi2ExitInitializationMode first",
               hg_phase_name(core->phase));
        return fmi2Discard;
    }
    double h = communicationStepSize;
    if (!(isfinite(h) && h > 0.0)) {
        hg_log(inst, fmi2Error, "doStep refused: communication step size %s must be finite and > 0",
               hg_repr(h, b1, sizeof b1));
        return fmi2Discard;
    }
    if (core->h == 0.0) {
        const char *why = hg_model_first_step(inst, h);
        if (why) {
            hg_log(inst, fmi2Error, "doStep refused: %s", why);
            return fmi2Discard;
        }
        core->h = h;
    } else if (fabs(h - core->h) > 1e-9 * core->h) {
        hg_log(inst, fmi2Error, "doStep refused: step size %s differs from the first one, %s; this FMU needs a fixed "
               "communication step (canHandleVariableCommunicationStepSize is false)",
               hg_repr(h, b1, sizeof b1), hg_repr(core->h, b2, sizeof b2));
        return fmi2Discard;
    }
    double expected = core->t0 + (double)core->k * core->h;
    double t = currentCommunicationPoint;
    if (!(fabs(t - expected) <= 1e-6 * core->h + 1e-12 * fabs(expected))) {
        hg_log(inst, fmi2Error, "doStep refused: communication point %s does not continue the last one "
               "(expected t = %s after %ld steps of %s)", hg_repr(t, b1, sizeof b1),
               hg_repr(expected, b2, sizeof b2), core->k, hg_repr(core->h, b3, sizeof b3));
        return fmi2Discard;
    }
    if (!hg_model_step(inst)) return fmi2Discard;
    core->k++;
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    CHECK_INSTANCE(c, "fmi2CancelStep");
    hg_log(inst, fmi2Error, "fmi2CancelStep refused: this FMU steps synchronously (canRunAsynchronuously is false)");
    return fmi2Error;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    CHECK_INSTANCE(c, "fmi2GetStatus");
    (void)s;
    (void)value;
    hg_log(inst, fmi2Error, "fmi2GetStatus refused: no asynchronous step is pending (fmi2DoStep never returns fmi2Pending)");
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    CHECK_INSTANCE(c, "fmi2GetRealStatus");
    if (s != fmi2LastSuccessfulTime || !value) {
        hg_log(inst, fmi2Error, "fmi2GetRealStatus refused: only fmi2LastSuccessfulTime is available");
        return fmi2Discard;
    }
    *value = hg_time(inst);
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    CHECK_INSTANCE(c, "fmi2GetIntegerStatus");
    (void)s;
    (void)value;
    hg_log(inst, fmi2Error, "fmi2GetIntegerStatus refused: no integer status is defined");
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    CHECK_INSTANCE(c, "fmi2GetBooleanStatus");
    if (s != fmi2Terminated || !value) {
        hg_log(inst, fmi2Error, "fmi2GetBooleanStatus refused: only fmi2Terminated is available");
        return fmi2Discard;
    }
    *value = fmi2False;   /* the FMU never asks to end the simulation */
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    CHECK_INSTANCE(c, "fmi2GetStringStatus");
    (void)s;
    (void)value;
    hg_log(inst, fmi2Error, "fmi2GetStringStatus refused: no asynchronous step is pending");
    return fmi2Discard;
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    CHECK_INSTANCE(c, "fmi2SetRealInputDerivatives");
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    hg_log(inst, fmi2Error, "fmi2SetRealInputDerivatives refused: this FMU does not interpolate inputs "
           "(canInterpolateInputs is false)");
    return fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    CHECK_INSTANCE(c, "fmi2GetRealOutputDerivatives");
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    hg_log(inst, fmi2Error, "fmi2GetRealOutputDerivatives refused: maxOutputDerivativeOrder is 0");
    return fmi2Error;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    CHECK_INSTANCE(c, "fmi2GetDirectionalDerivative");
    (void)vUnknown_ref;
    (void)nUnknown;
    (void)vKnown_ref;
    (void)nKnown;
    (void)dvKnown;
    (void)dvUnknown;
    hg_log(inst, fmi2Error, "fmi2GetDirectionalDerivative refused: providesDirectionalDerivative is false");
    return fmi2Error;
}

/* ----------------------------------------------------------------- FMU state */

typedef struct {
    uint32_t magic, version;
    uint64_t guid_hash;
    uint64_t core_size, model_size;
} state_header;

static uint64_t guid_hash(void) {
    uint64_t h = 1469598103934665603ull;   /* FNV-1a */
    for (const char *p = HG_GUID; *p; p++) h = (h ^ (unsigned char)*p) * 1099511628211ull;
    return h;
}

static size_t state_size(void) { return sizeof(state_header) + sizeof(hg_core) + hg_model_state_size(); }

static void state_write(const hg_instance *inst, unsigned char *out) {
    state_header hd = {STATE_MAGIC, STATE_VERSION, guid_hash(), sizeof(hg_core), hg_model_state_size()};
    memcpy(out, &hd, sizeof hd);
    memcpy(out + sizeof hd, &inst->core, sizeof(hg_core));
    memcpy(out + sizeof hd + sizeof(hg_core), inst->model, hg_model_state_size());
}

/* 1 if `in` (size bytes) is a state of this FMU, else 0 after logging why. */
static int state_check(hg_instance *inst, const char *fn, const unsigned char *in, size_t size) {
    state_header hd;
    if (size != state_size()) {
        hg_log(inst, fmi2Error, "%s refused: the state has %lu bytes, a state of %s has %lu", fn,
               (unsigned long)size, HG_MODEL_IDENTIFIER, (unsigned long)state_size());
        return 0;
    }
    memcpy(&hd, in, sizeof hd);
    if (hd.magic != STATE_MAGIC || hd.version != STATE_VERSION || hd.core_size != sizeof(hg_core) ||
        hd.model_size != hg_model_state_size()) {
        hg_log(inst, fmi2Error, "%s refused: the bytes are not an hgadapt FMU state of this format", fn);
        return 0;
    }
    if (hd.guid_hash != guid_hash()) {
        hg_log(inst, fmi2Error, "%s refused: the state belongs to another FMU (GUID differs from %s)", fn, HG_GUID);
        return 0;
    }
    hg_core core;
    memcpy(&core, in + sizeof hd, sizeof core);
    if ((unsigned)core.phase > HG_TERMINATED || core.k < 0 || !(core.h >= 0.0) || !isfinite(core.t0)) {
        hg_log(inst, fmi2Error, "%s refused: the state is damaged", fn);
        return 0;
    }
    return 1;
}

static void state_read(hg_instance *inst, const unsigned char *in) {
    memcpy(&inst->core, in + sizeof(state_header), sizeof(hg_core));
    memcpy(inst->model, in + sizeof(state_header) + sizeof(hg_core), hg_model_state_size());
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    CHECK_INSTANCE(c, "fmi2GetFMUstate");
    CHECK_ARRAY(FMUstate, 1, "fmi2GetFMUstate", "the state pointer");
    if (!allowed(inst, "fmi2GetFMUstate", HG_SEQ_GET_FMU_STATE)) return fmi2Error;
    unsigned char *blob = (unsigned char *)(*FMUstate ? *FMUstate : malloc(state_size()));
    if (!blob) {
        hg_log(inst, fmi2Error, "fmi2GetFMUstate: out of memory");
        return fmi2Error;
    }
    state_write(inst, blob);
    *FMUstate = blob;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    CHECK_INSTANCE(c, "fmi2SetFMUstate");
    CHECK_ARRAY(FMUstate, 1, "fmi2SetFMUstate", "the state");
    if (!allowed(inst, "fmi2SetFMUstate", HG_SEQ_SET_FMU_STATE)) return fmi2Error;
    if (!state_check(inst, "fmi2SetFMUstate", (const unsigned char *)FMUstate, state_size())) return fmi2Error;
    state_read(inst, (const unsigned char *)FMUstate);
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    CHECK_INSTANCE(c, "fmi2FreeFMUstate");
    if (FMUstate) {
        free(*FMUstate);
        *FMUstate = NULL;
    }
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    CHECK_INSTANCE(c, "fmi2SerializedFMUstateSize");
    CHECK_ARRAY(FMUstate, 1, "fmi2SerializedFMUstateSize", "the state");
    CHECK_ARRAY(size, 1, "fmi2SerializedFMUstateSize", "the size pointer");
    *size = state_size();
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    CHECK_INSTANCE(c, "fmi2SerializeFMUstate");
    CHECK_ARRAY(FMUstate, 1, "fmi2SerializeFMUstate", "the state");
    CHECK_ARRAY(serializedState, 1, "fmi2SerializeFMUstate", "the byte array");
    if (size < state_size()) {
        hg_log(inst, fmi2Error, "fmi2SerializeFMUstate refused: %lu bytes given, the state needs %lu",
               (unsigned long)size, (unsigned long)state_size());
        return fmi2Error;
    }
    memcpy(serializedState, FMUstate, state_size());
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    CHECK_INSTANCE(c, "fmi2DeSerializeFMUstate");
    CHECK_ARRAY(serializedState, 1, "fmi2DeSerializeFMUstate", "the byte array");
    CHECK_ARRAY(FMUstate, 1, "fmi2DeSerializeFMUstate", "the state pointer");
    if (!state_check(inst, "fmi2DeSerializeFMUstate", (const unsigned char *)serializedState, size))
        return fmi2Error;
    unsigned char *blob = (unsigned char *)(*FMUstate ? *FMUstate : malloc(state_size()));
    if (!blob) {
        hg_log(inst, fmi2Error, "fmi2DeSerializeFMUstate: out of memory");
        return fmi2Error;
    }
    memcpy(blob, serializedState, state_size());
    *FMUstate = blob;
    return fmi2OK;
}
