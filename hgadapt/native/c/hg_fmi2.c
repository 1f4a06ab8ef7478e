/* hg_fmi2: the FMI 2.0 co-simulation functions of every native hgadapt FMU (see hg_fmi2.h). */
#include "hg_fmi2.h"

#include <float.h>
#include <math.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define STATE_MAGIC 0x48474144u          /* "HGAD" */
#define STATE_VERSION 2u              /* 2: a checksum, every field checked */

/* ------------------------------------------------------------------ logging */

#ifdef HG_FMI3
/* In an FMI 3.0 FMU the componentEnvironment is hg_fmi3.c's record of the host's logMessage callback. */
typedef struct {
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
} hg3_logger;
#endif

void hg_log(hg_instance *inst, fmi2Status status, const char *fmt, ...) {
    if (!inst) return;
    if (status == fmi2Warning) inst->warned = 1;    /* the call says so, whether or not the message is shown */
#ifdef HG_FMI3
    const hg3_logger *to = (const hg3_logger *)inst->cb.componentEnvironment;
    if (!to || !to->log) return;
#else
    if (!inst->cb.logger) return;
#endif
    if (status < fmi2Discard && !inst->logging_on) return;
    char msg[2 * HG_MSG];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
#ifdef HG_FMI3
    /* FMI 3.0's logMessage takes the message as it is, not as a format */
    to->log(to->env, (fmi3Status)status, hg_status_category(status), msg);
#else
    char esc[4 * HG_MSG];
    hg_escape_percent(msg, esc, sizeof esc);   /* the message is a format string to the host's logger */
    inst->cb.logger(inst->cb.componentEnvironment, inst->name, status, hg_status_category(status), esc);
#endif
}

const char *hg_repr(double v, char *buf, size_t size) {
    if (!buf || size < 32) return "?";
    if (isnan(v)) {
        snprintf(buf, size, "nan");
        return buf;
    }
    if (isinf(v)) {
        snprintf(buf, size, v > 0 ? "inf" : "-inf");
        return buf;
    }
    /* the shortest digits that read back as v, as d.ddde+XX */
    char sci[40];
    for (int prec = 1; prec <= 17; prec++) {
        snprintf(sci, sizeof sci, "%.*e", prec - 1, v);
        if (strtod(sci, NULL) == v) break;
    }
    const char *p = sci;
    int neg = *p == '-';
    if (neg) p++;
    char digits[24];
    int nd = 0;
    for (; *p && *p != 'e'; p++)
        if (*p >= '0' && *p <= '9' && nd < 20) digits[nd++] = *p;
    while (nd > 1 && digits[nd - 1] == '0') nd--;         /* 1.50e+00 -> digits 15 */
    digits[nd] = '\0';
    int e = *p == 'e' ? atoi(p + 1) : 0;
    char out[64];
    size_t j = 0;
    if (neg) out[j++] = '-';
    if (-4 <= e && e < 16) {                              /* Python's repr: fixed notation here */
        if (e < 0) {
            out[j++] = '0';
            out[j++] = '.';
            for (int k = 0; k < -e - 1; k++) out[j++] = '0';
            for (int k = 0; k < nd; k++) out[j++] = digits[k];
        } else {
            for (int k = 0; k <= e; k++) out[j++] = k < nd ? digits[k] : '0';
            out[j++] = '.';
            if (nd > e + 1)
                for (int k = e + 1; k < nd; k++) out[j++] = digits[k];
            else
                out[j++] = '0';
        }
        out[j] = '\0';
    } else {                                              /* 1e+16, 1.5e-05 */
        out[j++] = digits[0];
        if (nd > 1) {
            out[j++] = '.';
            for (int k = 1; k < nd; k++) out[j++] = digits[k];
        }
        out[j] = '\0';
        snprintf(out + j, sizeof out - j, "e%c%02d", e < 0 ? '-' : '+', e < 0 ? -e : e);
    }
    snprintf(buf, size, "%s", out);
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

int hg_finite(const double *v, int count) {
    for (int i = 0; i < count; i++)
        if (!isfinite(v[i])) return 0;
    return 1;
}

int hg_zero_after(const double *v, int count, int max) {
    static const double zero = 0.0;
    for (int i = count; i < max; i++)
        if (memcmp(&v[i], &zero, sizeof zero) != 0) return 0;
    return 1;
}

int hg_terminated_string(const char *s, size_t size) { return memchr(s, '\0', size) != NULL; }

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
    inst->warned = 0;                                                             \
    (void)fn

/* The status of a call that did its work: fmi2Warning when it logged a Warning (FMI 2.0: the model called
 * the logger and the environment is expected to show the message), else fmi2OK. */
#define DONE(inst) ((inst)->warned ? fmi2Warning : fmi2OK)

#define CHECK_ARRAY(ptr, count, fn, what)                                         \
    if ((count) > 0 && !(ptr)) {                                                  \
        hg_log(inst, fmi2Error, "%s refused: %s is NULL", fn, what);              \
        return fmi2Error;                                                         \
    }

/* ------------------------------------------------------------ common functions */

#ifndef HG_FMI3
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
#endif

fmi2Status HG_FN(fmi2SetDebugLogging)(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    CHECK_INSTANCE(c, HG_API("fmi2SetDebugLogging", "fmi3SetDebugLogging"));
    CHECK_ARRAY(categories, nCategories, HG_API("fmi2SetDebugLogging", "fmi3SetDebugLogging"), "categories");
    inst->logging_on = loggingOn != fmi2False;
    return fmi2OK;
}

fmi2Component HG_FN(fmi2Instantiate)(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    (void)fmuResourceLocation;
    (void)visible;
#ifdef HG_FMI3
    if (!functions) return NULL;                         /* hg_fmi3.c passes its logger record, whose callback may be NULL */
#else
    if (!functions || !functions->logger) return NULL;   /* nobody to tell */
#endif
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
    void *scratch = calloc(1, hg_model_state_size());
    if (!inst || !model || !scratch) {
        free(inst);
        free(model);
        free(scratch);
        hg_log(&probe, fmi2Error, HG_API("fmi2Instantiate", "fmi3InstantiateCoSimulation") ": out of memory");
        return NULL;
    }
    *inst = probe;
    inst->model = model;
    inst->scratch = scratch;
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

void HG_FN(fmi2FreeInstance)(fmi2Component c) {
    hg_instance *inst = (hg_instance *)c;
    if (!inst) return;
    /* "frees all the allocated memory": the FMUstates the host did not free too */
    for (size_t i = 0; i < inst->n_states; i++) free(inst->states[i]);
    free(inst->states);
    free(inst->scratch);
    free(inst->model);
    free(inst);
}

fmi2Status HG_FN(fmi2SetupExperiment)(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    CHECK_INSTANCE(c, HG_API("fmi2SetupExperiment", "fmi3EnterInitializationMode"));
    (void)toleranceDefined;
    (void)tolerance;
    char why[HG_MSG];
    if (!allowed(inst, HG_API("fmi2SetupExperiment", "fmi3EnterInitializationMode"), HG_SEQ_SETUP_EXPERIMENT)) return fmi2Error;
    if (hg_setup_refusal(startTime, stopTimeDefined, stopTime, hg_repr, why, sizeof why)) {
        hg_log(inst, fmi2Error, "%s", why);
        return fmi2Error;
    }
    inst->core.t0 = startTime;
    return fmi2OK;
}

fmi2Status HG_FN(fmi2EnterInitializationMode)(fmi2Component c) {
    CHECK_INSTANCE(c, HG_API("fmi2EnterInitializationMode", "fmi3EnterInitializationMode"));
    if (!allowed(inst, HG_API("fmi2EnterInitializationMode", "fmi3EnterInitializationMode"), HG_SEQ_ENTER_INITIALIZATION)) return fmi2Error;
    inst->core.phase = HG_INITIALIZATION;
    return fmi2OK;
}

fmi2Status HG_FN(fmi2ExitInitializationMode)(fmi2Component c) {
    CHECK_INSTANCE(c, HG_API("fmi2ExitInitializationMode", "fmi3ExitInitializationMode"));
    if (!allowed(inst, HG_API("fmi2ExitInitializationMode", "fmi3ExitInitializationMode"), HG_SEQ_EXIT_INITIALIZATION)) return fmi2Error;
    inst->core.phase = HG_STEPPING;
    const char *why = hg_model_configure(inst);
    inst->core.params_dirty = 0;
    inst->core.inputs_dirty = 1;   /* the first sample uses the inputs as they stand */
    if (why) {
        inst->core.refused = 1;
        snprintf(inst->core.refused_msg, sizeof inst->core.refused_msg, "%s", why);
        hg_log(inst, fmi2Error, "parameters refused: %s. The FMU will not step; set valid values after " HG_API("fmi2Reset", "fmi3Reset") ".",
               inst->core.refused_msg);
        return fmi2Error;
    }
    return DONE(inst);
}

fmi2Status HG_FN(fmi2Terminate)(fmi2Component c) {
    CHECK_INSTANCE(c, HG_API("fmi2Terminate", "fmi3Terminate"));
    if (!allowed(inst, HG_API("fmi2Terminate", "fmi3Terminate"), HG_SEQ_TERMINATE)) return fmi2Error;
    inst->core.phase = HG_TERMINATED;
    return fmi2OK;
}

fmi2Status HG_FN(fmi2Reset)(fmi2Component c) {
    CHECK_INSTANCE(c, HG_API("fmi2Reset", "fmi3Reset"));
    start_values(inst);
    inst->step_refused = 0;
    return fmi2OK;
}

/* ------------------------------------------------------------ value transfer */

static const char *const TYPE_NAME[] = {HG_API("Real", "Float64"), HG_API("Integer", "Int32"), "Boolean", "String"};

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
        hg_log(inst, fmi2Error, "%s is a fixed parameter: set it before " HG_API("fmi2ExitInitializationMode", "fmi3ExitInitializationMode") " "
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

fmi2Status HG_FN(fmi2SetReal)(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    SET_BODY(HG_API("fmi2SetReal", "fmi3SetFloat64"), HG_REAL, inst->core.values.real[pos] = value[i],
             hg_repr(value[i], text, sizeof text), (void)0);
}

fmi2Status HG_FN(fmi2SetInteger)(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    SET_BODY(HG_API("fmi2SetInteger", "fmi3SetInt32"), HG_INTEGER, inst->core.values.integer[pos] = value[i],
             snprintf(text, sizeof text, "%d", value[i]), (void)0);
}

fmi2Status HG_FN(fmi2SetBoolean)(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    SET_BODY(HG_API("fmi2SetBoolean", "fmi3SetBoolean"), HG_BOOLEAN, inst->core.values.integer[pos] = value[i] != fmi2False,
             snprintf(text, sizeof text, "%s", value[i] ? "True" : "False"), (void)0);
}

static int string_ok(hg_instance *inst, const char *s, unsigned int vr) {
    if (!s) {
        hg_log(inst, fmi2Error, HG_API("fmi2SetString", "fmi3SetString") " refused: the value for reference %u is NULL", vr);
        return 0;
    }
    if (strlen(s) >= HG_MAX_STRING) {
        hg_log(inst, fmi2Error, HG_API("fmi2SetString", "fmi3SetString") " refused: the value for reference %u is longer than %d characters",
               vr, HG_MAX_STRING - 1);
        return 0;
    }
    return 1;
}

fmi2Status HG_FN(fmi2SetString)(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    SET_BODY(HG_API("fmi2SetString", "fmi3SetString"), HG_STRING,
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
    return DONE(inst)

fmi2Status HG_FN(fmi2GetReal)(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    GET_BODY(HG_API("fmi2GetReal", "fmi3GetFloat64"), HG_REAL, value[i] = value_of_real(inst, var, pos));
}

fmi2Status HG_FN(fmi2GetInteger)(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    GET_BODY(HG_API("fmi2GetInteger", "fmi3GetInt32"), HG_INTEGER, value[i] = value_of_int(inst, var, pos));
}

fmi2Status HG_FN(fmi2GetBoolean)(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    GET_BODY(HG_API("fmi2GetBoolean", "fmi3GetBoolean"), HG_BOOLEAN, value[i] = value_of_int(inst, var, pos) ? fmi2True : fmi2False);
}

fmi2Status HG_FN(fmi2GetString)(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    GET_BODY(HG_API("fmi2GetString", "fmi3GetString"), HG_STRING, value[i] = inst->core.values.string[inst->string_slot[pos]]);
}

/* ------------------------------------------------------------------ stepping */

/* A refused step changes nothing, and an identical retry would be refused again: it returns
 * fmi2Discard and, until the next accepted step, fmi2GetBooleanStatus(fmi2Terminated) is fmi2True.
 * Why Discard with Terminated and not fmi2Error: FMI 2.0 (4.2.3) lets a master that gets fmi2Discard
 * ask fmi2Terminated whether the slave wants the simulation to end, and fmpy's simulate_fmu does
 * exactly that: with fmi2True it records the last successful time, calls fmi2Terminate and returns
 * its result (the Error message naming the reason is in the log); with fmi2False it retries the same
 * step for ever, which is what hung.  fmi2Error would make fmpy raise instead, and would leave the
 * instance unusable by the standard (only Reset, SetFMUstate or FreeInstance after it), although the
 * call changed nothing.  The pythonfmu runtime answers a refused step the same way (Discard, then
 * Terminated true), so both runtimes end a run alike.  hgadapt's own master stops on either. */
static fmi2Status refuse_step(hg_instance *inst) {
    inst->step_refused = 1;
    return fmi2Discard;
}

/* The core and the model as they were before a first step that is then refused. */
static void keep(hg_instance *inst) {
    inst->saved_core = inst->core;
    memcpy(inst->scratch, inst->model, hg_model_state_size());
}

static void put_back(hg_instance *inst) {
    inst->core = inst->saved_core;
    memcpy(inst->model, inst->scratch, hg_model_state_size());
}

fmi2Status HG_FN(fmi2DoStep)(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    CHECK_INSTANCE(c, HG_API("fmi2DoStep", "fmi3DoStep"));
    (void)noSetFMUStatePriorToCurrentPoint;
    hg_core *core = &inst->core;
    char b1[40], b2[40], b3[40], why[HG_MSG];
    if (core->refused) {
        hg_log(inst, fmi2Error, "doStep refused: %s", core->refused_msg);
        return refuse_step(inst);
    }
    if (!(HG_SEQ_DO_STEP & (1 << core->phase))) {
        hg_log(inst, fmi2Error, "doStep refused: called in the %s state; call " HG_API("fmi2ExitInitializationMode", "fmi3ExitInitializationMode") " first",
               hg_phase_name(core->phase));
        return refuse_step(inst);
    }
    /* The communication point first: it does not depend on the new step size. */
    int first = core->h == 0.0;
    double expected = hg_time(inst);
    double t = currentCommunicationPoint;
    double tol = first ? 1e-12 * fabs(expected) : 1e-6 * core->h + 1e-12 * fabs(expected);
    if (!(fabs(t - expected) <= tol)) {
        if (first)
            hg_log(inst, fmi2Error, "doStep refused: communication point %s does not continue the last one "
                   "(expected the start time t = %s)", hg_repr(t, b1, sizeof b1), hg_repr(expected, b2, sizeof b2));
        else
            hg_log(inst, fmi2Error, "doStep refused: communication point %s does not continue the last one "
                   "(expected t = %s after %ld steps of %s)", hg_repr(t, b1, sizeof b1),
                   hg_repr(expected, b2, sizeof b2), core->k, hg_repr(core->h, b3, sizeof b3));
        return refuse_step(inst);
    }
    double h = communicationStepSize;
    if (!(isfinite(h) && h > 0.0)) {
        hg_log(inst, fmi2Error, "doStep refused: communication step size %s must be finite and > 0",
               hg_repr(h, b1, sizeof b1));
        return refuse_step(inst);
    }
    if (first) {
        keep(inst);
        const char *model_why = hg_model_first_step(inst, h);
        if (model_why) {
            snprintf(why, sizeof why, "%s", model_why);
            put_back(inst);
            hg_log(inst, fmi2Error, "doStep refused: %s", why);
            return refuse_step(inst);
        }
        core->h = h;
    } else if (fabs(h - core->h) > 1e-9 * core->h) {
        hg_log(inst, fmi2Error, "doStep refused: step size %s differs from the first one, %s; this FMU needs a fixed "
               "communication step (canHandleVariableCommunicationStepSize is false)",
               hg_repr(h, b1, sizeof b1), hg_repr(core->h, b2, sizeof b2));
        return refuse_step(inst);
    }
    double end = core->t0 + (double)(core->k + 1) * core->h;
    if (core->k >= HG_MAX_STEPS || !isfinite(end)) {
        if (first) put_back(inst);
        hg_log(inst, fmi2Error, "doStep refused: the run has reached its end: %ld steps of %s from t = %s (at most %ld "
               "steps, ending at a finite time)", core->k, hg_repr(first ? h : core->h, b1, sizeof b1),
               hg_repr(core->t0, b2, sizeof b2), (long)HG_MAX_STEPS);
        return refuse_step(inst);
    }
    if (!hg_model_step(inst)) {
        if (first) put_back(inst);
        return refuse_step(inst);
    }
    core->k++;
    inst->step_refused = 0;
    return DONE(inst);
}

#ifndef HG_FMI3   /* FMI 2.0 only: hg_fmi3.c answers these functions' FMI 3.0 peers itself */
fmi2Status HG_FN(fmi2CancelStep)(fmi2Component c) {
    CHECK_INSTANCE(c, "fmi2CancelStep");
    hg_log(inst, fmi2Error, "fmi2CancelStep refused: this FMU steps synchronously (canRunAsynchronuously is false)");
    return fmi2Error;
}

fmi2Status HG_FN(fmi2GetStatus)(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    CHECK_INSTANCE(c, "fmi2GetStatus");
    (void)s;
    (void)value;
    hg_log(inst, fmi2Error, "fmi2GetStatus refused: no asynchronous step is pending (fmi2DoStep never returns fmi2Pending)");
    return fmi2Discard;
}

fmi2Status HG_FN(fmi2GetRealStatus)(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    CHECK_INSTANCE(c, "fmi2GetRealStatus");
    if (s != fmi2LastSuccessfulTime || !value) {
        hg_log(inst, fmi2Error, "fmi2GetRealStatus refused: only fmi2LastSuccessfulTime is available");
        return fmi2Discard;
    }
    *value = hg_time(inst);
    return fmi2OK;
}

fmi2Status HG_FN(fmi2GetIntegerStatus)(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    CHECK_INSTANCE(c, "fmi2GetIntegerStatus");
    (void)s;
    (void)value;
    hg_log(inst, fmi2Error, "fmi2GetIntegerStatus refused: no integer status is defined");
    return fmi2Discard;
}

fmi2Status HG_FN(fmi2GetBooleanStatus)(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    CHECK_INSTANCE(c, "fmi2GetBooleanStatus");
    if (s != fmi2Terminated || !value) {
        hg_log(inst, fmi2Error, "fmi2GetBooleanStatus refused: only fmi2Terminated is available");
        return fmi2Discard;
    }
    *value = inst->step_refused ? fmi2True : fmi2False;   /* see refuse_step */
    return fmi2OK;
}

fmi2Status HG_FN(fmi2GetStringStatus)(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    CHECK_INSTANCE(c, "fmi2GetStringStatus");
    (void)s;
    (void)value;
    hg_log(inst, fmi2Error, "fmi2GetStringStatus refused: no asynchronous step is pending");
    return fmi2Discard;
}

fmi2Status HG_FN(fmi2SetRealInputDerivatives)(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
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

fmi2Status HG_FN(fmi2GetRealOutputDerivatives)(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    CHECK_INSTANCE(c, "fmi2GetRealOutputDerivatives");
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    hg_log(inst, fmi2Error, "fmi2GetRealOutputDerivatives refused: maxOutputDerivativeOrder is 0");
    return fmi2Error;
}

fmi2Status HG_FN(fmi2GetDirectionalDerivative)(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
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
#endif

/* ----------------------------------------------------------------- FMU state */

/* A state is [header | core | model]; the checksum covers every byte but its own. */
typedef struct {
    uint32_t magic, version;
    uint64_t guid_hash;
    uint64_t core_size, model_size;
    uint64_t checksum;
} state_header;

#define FNV_OFFSET 1469598103934665603ull
#define FNV_PRIME 1099511628211ull

static uint64_t fnv1a(uint64_t h, const unsigned char *p, size_t n) {
    for (size_t i = 0; i < n; i++) h = (h ^ p[i]) * FNV_PRIME;
    return h;
}

static uint64_t guid_hash(void) { return fnv1a(FNV_OFFSET, (const unsigned char *)HG_GUID, strlen(HG_GUID)); }

static size_t state_size(void) { return sizeof(state_header) + sizeof(hg_core) + hg_model_state_size(); }

static uint64_t checksum(const unsigned char *blob) {
    uint64_t h = fnv1a(FNV_OFFSET, blob, offsetof(state_header, checksum));
    return fnv1a(h, blob + sizeof(state_header), state_size() - sizeof(state_header));
}

static void state_write(const hg_instance *inst, unsigned char *out) {
    state_header hd = {STATE_MAGIC, STATE_VERSION, guid_hash(), sizeof(hg_core), hg_model_state_size(), 0};
    memcpy(out, &hd, sizeof hd);
    memcpy(out + sizeof hd, &inst->core, sizeof(hg_core));
    memcpy(out + sizeof hd + sizeof(hg_core), inst->model, hg_model_state_size());
    hd.checksum = checksum(out);
    memcpy(out, &hd, sizeof hd);
}

/* The core's own fields: NULL, or what is wrong (in msg). */
static const char *core_problem(const hg_instance *inst, const hg_core *c, char *msg, size_t size) {
    char b1[40], b2[40];
    if (c->phase != HG_INITIALIZATION && c->phase != HG_STEPPING && c->phase != HG_TERMINATED) {
        /* fmi2GetFMUstate is not allowed in the instantiated state: no state has that phase */
        snprintf(msg, size, "its phase (%d) is not one a state is taken in", (int)c->phase);
        return msg;
    }
    if (!isfinite(c->t0)) {
        snprintf(msg, size, "its start time %s is not finite", hg_repr(c->t0, b1, sizeof b1));
        return msg;
    }
    if (!(c->h == 0.0 || (isfinite(c->h) && c->h > 0.0))) {
        snprintf(msg, size, "its step size %s is neither 0 (no step yet) nor finite and > 0", hg_repr(c->h, b1, sizeof b1));
        return msg;
    }
    if (c->k < 0 || c->k > HG_MAX_STEPS || (c->h == 0.0 && c->k != 0) ||
        !isfinite(c->t0 + (double)c->k * c->h)) {
        snprintf(msg, size, "its step count %ld (of %s from t = %s) is not within a run of at most %ld steps", c->k,
                 hg_repr(c->h, b1, sizeof b1), hg_repr(c->t0, b2, sizeof b2), (long)HG_MAX_STEPS);
        return msg;
    }
    if ((c->refused != 0 && c->refused != 1) || (c->inputs_dirty != 0 && c->inputs_dirty != 1) ||
        (c->params_dirty != 0 && c->params_dirty != 1)) {
        snprintf(msg, size, "a flag of it is neither 0 nor 1");
        return msg;
    }
    if (!hg_terminated_string(c->refused_msg, sizeof c->refused_msg) ||
        (c->refused ? c->refused_msg[0] == '\0' : c->refused_msg[0] != '\0')) {
        snprintf(msg, size, "its refusal message does not match its refusal flag");
        return msg;
    }
    if (c->phase == HG_INITIALIZATION && (c->h != 0.0 || c->refused)) {
        snprintf(msg, size, "it is in initialization but has stepped or refused its parameters");
        return msg;
    }
    if (c->phase != HG_INITIALIZATION && (c->params_dirty || (c->refused && c->h != 0.0))) {
        snprintf(msg, size, "it is past initialization with unconfigured parameters or a refused run that stepped");
        return msg;
    }
    /* the values: Booleans 0 or 1, strings terminated, every slot of no parameter or input zero */
    static const double zero = 0.0;
    int strings_used[HG_MAX_STRINGS] = {0};
    for (int i = 0; i < HG_MAX_VARS; i++) {
        const hg_variable *v = i < HG_N_VARIABLES ? &HG_VARIABLES[i] : NULL;
        int settable = v && v->causality != HG_OUTPUT;
        if (!(settable && v->type == HG_REAL) && memcmp(&c->values.real[i], &zero, sizeof zero) != 0) {
            snprintf(msg, size, "it has a Real value in slot %d, which holds none", i);
            return msg;
        }
        int is_int = settable && (v->type == HG_INTEGER || v->type == HG_BOOLEAN);
        if ((!is_int && c->values.integer[i] != 0) ||
            (is_int && v->type == HG_BOOLEAN && c->values.integer[i] != 0 && c->values.integer[i] != 1)) {
            snprintf(msg, size, "its value in slot %d is not a valid %s", i, is_int ? "Boolean" : "empty slot");
            return msg;
        }
        if (settable && v->type == HG_STRING) strings_used[inst->string_slot[i]] = 1;
    }
    for (int j = 0; j < HG_MAX_STRINGS; j++) {
        if (!hg_terminated_string(c->values.string[j], HG_MAX_STRING) || (!strings_used[j] && c->values.string[j][0])) {
            snprintf(msg, size, "its string value %d is not terminated or not a variable's", j);
            return msg;
        }
    }
    return NULL;
}

/* 1 if `in` (size bytes) is a state this FMU can be in, else 0 after logging why.  Nothing is copied. */
static int state_check(hg_instance *inst, const char *fn, const unsigned char *in, size_t size) {
    state_header hd;
    char msg[HG_MSG];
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
        hg_log(inst, fmi2Error, "%s refused: the state belongs to another FMU (" HG_API("GUID", "instantiation token") " differs from %s)", fn, HG_GUID);
        return 0;
    }
    if (hd.checksum != checksum(in)) {
        hg_log(inst, fmi2Error, "%s refused: the state is damaged (its checksum does not match its bytes); "
               "the FMU is unchanged", fn);
        return 0;
    }
    hg_instance *probe = (hg_instance *)malloc(sizeof *probe);
    if (!probe) {
        hg_log(inst, fmi2Error, "%s: out of memory", fn);
        return 0;
    }
    memcpy(probe, inst, sizeof *probe);
    memcpy(&probe->core, in + sizeof hd, sizeof(hg_core));
    memcpy(inst->scratch, in + sizeof hd + sizeof(hg_core), hg_model_state_size());
    probe->model = inst->scratch;
    probe->cb.logger = NULL;              /* the check never logs */
    probe->states = NULL;
    probe->n_states = probe->cap_states = 0;
    const char *why = core_problem(inst, &probe->core, msg, sizeof msg);
    if (!why) why = hg_model_check_state(probe, msg, sizeof msg);
    free(probe);
    if (why) {
        hg_log(inst, fmi2Error, "%s refused: the state is not one this FMU can be in: %s; the FMU is unchanged", fn, why);
        return 0;
    }
    return 1;
}

static void state_read(hg_instance *inst, const unsigned char *in) {
    memcpy(&inst->core, in + sizeof(state_header), sizeof(hg_core));
    memcpy(inst->model, in + sizeof(state_header) + sizeof(hg_core), hg_model_state_size());
    inst->step_refused = 0;
}

/* The FMUstates of this instance: it takes back only pointers it handed out. */
static int own_state(const hg_instance *inst, const void *s) {
    for (size_t i = 0; i < inst->n_states; i++)
        if (inst->states[i] == s) return 1;
    return 0;
}

static int remember_state(hg_instance *inst, void *s) {
    if (inst->n_states == inst->cap_states) {
        size_t cap = inst->cap_states ? 2 * inst->cap_states : 8;
        void **grown = (void **)realloc(inst->states, cap * sizeof *grown);
        if (!grown) return 0;
        inst->states = grown;
        inst->cap_states = cap;
    }
    inst->states[inst->n_states++] = s;
    return 1;
}

static void forget_state(hg_instance *inst, const void *s) {
    for (size_t i = 0; i < inst->n_states; i++)
        if (inst->states[i] == s) {
            inst->states[i] = inst->states[--inst->n_states];
            return;
        }
}

static int check_own(hg_instance *inst, const char *fn, const void *s) {
    if (own_state(inst, s)) return 1;
    hg_log(inst, fmi2Error, "%s refused: the " HG_API("FMUstate", "FMUState") " was not made by this instance (by its " HG_API("fmi2GetFMUstate", "fmi3GetFMUState") " or "
           HG_API("fmi2DeSerializeFMUstate", "fmi3DeserializeFMUState") "), or was freed; to move a state between instances, serialize it and "
           "deserialize it in the other", fn);
    return 0;
}

/* A new FMUstate (when *FMUstate is NULL) or the instance's own one to overwrite; NULL after logging why. */
static unsigned char *state_blob(hg_instance *inst, const char *fn, fmi2FMUstate *FMUstate) {
    if (*FMUstate) return check_own(inst, fn, *FMUstate) ? (unsigned char *)*FMUstate : NULL;
    unsigned char *blob = (unsigned char *)malloc(state_size());
    if (!blob || !remember_state(inst, blob)) {
        free(blob);
        hg_log(inst, fmi2Error, "%s: out of memory", fn);
        return NULL;
    }
    return blob;
}

fmi2Status HG_FN(fmi2GetFMUstate)(fmi2Component c, fmi2FMUstate *FMUstate) {
    CHECK_INSTANCE(c, HG_API("fmi2GetFMUstate", "fmi3GetFMUState"));
    CHECK_ARRAY(FMUstate, 1, HG_API("fmi2GetFMUstate", "fmi3GetFMUState"), "the state pointer");
    if (!allowed(inst, HG_API("fmi2GetFMUstate", "fmi3GetFMUState"), HG_SEQ_GET_FMU_STATE)) return fmi2Error;
    unsigned char *blob = state_blob(inst, HG_API("fmi2GetFMUstate", "fmi3GetFMUState"), FMUstate);
    if (!blob) return fmi2Error;
    state_write(inst, blob);
    *FMUstate = blob;
    return fmi2OK;
}

fmi2Status HG_FN(fmi2SetFMUstate)(fmi2Component c, fmi2FMUstate FMUstate) {
    CHECK_INSTANCE(c, HG_API("fmi2SetFMUstate", "fmi3SetFMUState"));
    CHECK_ARRAY(FMUstate, 1, HG_API("fmi2SetFMUstate", "fmi3SetFMUState"), "the state");
    if (!allowed(inst, HG_API("fmi2SetFMUstate", "fmi3SetFMUState"), HG_SEQ_SET_FMU_STATE)) return fmi2Error;
    if (!check_own(inst, HG_API("fmi2SetFMUstate", "fmi3SetFMUState"), FMUstate)) return fmi2Error;
    if (!state_check(inst, HG_API("fmi2SetFMUstate", "fmi3SetFMUState"), (const unsigned char *)FMUstate, state_size())) return fmi2Error;
    state_read(inst, (const unsigned char *)FMUstate);
    return fmi2OK;
}

fmi2Status HG_FN(fmi2FreeFMUstate)(fmi2Component c, fmi2FMUstate *FMUstate) {
    CHECK_INSTANCE(c, HG_API("fmi2FreeFMUstate", "fmi3FreeFMUState"));
    if (!FMUstate || !*FMUstate) return fmi2OK;    /* nothing to free */
    if (!check_own(inst, HG_API("fmi2FreeFMUstate", "fmi3FreeFMUState"), *FMUstate)) return fmi2Error;
    forget_state(inst, *FMUstate);
    free(*FMUstate);
    *FMUstate = NULL;
    return fmi2OK;
}

fmi2Status HG_FN(fmi2SerializedFMUstateSize)(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    CHECK_INSTANCE(c, HG_API("fmi2SerializedFMUstateSize", "fmi3SerializedFMUStateSize"));
    CHECK_ARRAY(FMUstate, 1, HG_API("fmi2SerializedFMUstateSize", "fmi3SerializedFMUStateSize"), "the state");
    CHECK_ARRAY(size, 1, HG_API("fmi2SerializedFMUstateSize", "fmi3SerializedFMUStateSize"), "the size pointer");
    if (!check_own(inst, HG_API("fmi2SerializedFMUstateSize", "fmi3SerializedFMUStateSize"), FMUstate)) return fmi2Error;
    *size = state_size();
    return fmi2OK;
}

fmi2Status HG_FN(fmi2SerializeFMUstate)(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    CHECK_INSTANCE(c, HG_API("fmi2SerializeFMUstate", "fmi3SerializeFMUState"));
    CHECK_ARRAY(FMUstate, 1, HG_API("fmi2SerializeFMUstate", "fmi3SerializeFMUState"), "the state");
    CHECK_ARRAY(serializedState, 1, HG_API("fmi2SerializeFMUstate", "fmi3SerializeFMUState"), "the byte array");
    if (!check_own(inst, HG_API("fmi2SerializeFMUstate", "fmi3SerializeFMUState"), FMUstate)) return fmi2Error;
    if (size < state_size()) {
        hg_log(inst, fmi2Error, HG_API("fmi2SerializeFMUstate", "fmi3SerializeFMUState") " refused: %lu bytes given, the state needs %lu",
               (unsigned long)size, (unsigned long)state_size());
        return fmi2Error;
    }
    memcpy(serializedState, FMUstate, state_size());
    return fmi2OK;
}

fmi2Status HG_FN(fmi2DeSerializeFMUstate)(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    CHECK_INSTANCE(c, HG_API("fmi2DeSerializeFMUstate", "fmi3DeserializeFMUState"));
    CHECK_ARRAY(serializedState, 1, HG_API("fmi2DeSerializeFMUstate", "fmi3DeserializeFMUState"), "the byte array");
    CHECK_ARRAY(FMUstate, 1, HG_API("fmi2DeSerializeFMUstate", "fmi3DeserializeFMUState"), "the state pointer");
    if (*FMUstate && !check_own(inst, HG_API("fmi2DeSerializeFMUstate", "fmi3DeserializeFMUState"), *FMUstate)) return fmi2Error;
    if (!state_check(inst, HG_API("fmi2DeSerializeFMUstate", "fmi3DeserializeFMUState"), (const unsigned char *)serializedState, size))
        return fmi2Error;
    unsigned char *blob = state_blob(inst, HG_API("fmi2DeSerializeFMUstate", "fmi3DeserializeFMUState"), FMUstate);
    if (!blob) return fmi2Error;
    memcpy(blob, serializedState, state_size());
    *FMUstate = blob;
    return fmi2OK;
}
