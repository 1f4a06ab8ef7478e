/*
 * hg_pyshim: the FMI 2.0 statuses of a pythonfmu FMU, told the way hg_fmi2.c tells them.
 *
 * pythonfmu 0.7.0's binary returns fmi2OK whenever the Python callback returns, even
 * when the slave logged the call as refused (status Error); it never passes the GUID to
 * Python; and it forwards messages to the host only while the host's debug logging is
 * on.  This file is the FMU's binary instead (hgadapt/native/pyshim.py puts pythonfmu's
 * own beside it as <identifier>_pythonfmu.<ext>) and sits between the host and it:
 *
 * - fmi2Instantiate refuses a wrong GUID (HG_PYSHIM_GUID, compiled in), an empty name,
 *   another fmuType and a NULL callback struct or logger, as hg_fmi2.c does; else it
 *   loads pythonfmu's binary (once per process) and instantiates it with loggingOn =
 *   true and a logger of the shim's own;
 * - the shim's logger keeps the worst status logged during the current call and hands
 *   the message on as hg_fmi2.c's hg_log does: Discard, Error and Fatal always,
 *   OK and Warning only while the host's logging is on (and in its categories, when it
 *   named some with fmi2SetDebugLogging, which the shim answers itself);
 * - every other call is passed on; fmi2OK or fmi2Warning with an Error logged during
 *   the call becomes fmi2Error (fmi2DoStep: fmi2Discard, the status of a refused step),
 *   fmi2OK with a Discard logged fmi2Discard for fmi2DoStep (fmi2Warning elsewhere), with
 *   a Warning logged fmi2Warning; fmi2Fatal, returned or logged, is passed on, and the
 *   instance then answers every call with fmi2Error without calling pythonfmu again.
 *
 * Not thread-safe where pythonfmu is not: one instance is not to be called from two
 * threads at once, and the first fmi2Instantiate of the process loads the library.
 */
#if !defined(_WIN32)
#define _GNU_SOURCE 1 /* dladdr */
#endif

#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#if defined(_WIN32)
#include <windows.h>
#define HG_LIB_SUFFIX ".dll"
#else
#include <dlfcn.h>
#if defined(__APPLE__)
#define HG_LIB_SUFFIX ".dylib"
#else
#define HG_LIB_SUFFIX ".so"
#endif
#endif

#ifndef HG_PYSHIM_GUID
#error "compile with -DHG_PYSHIM_GUID=\"{...}\" (the GUID of modelDescription.xml)"
#endif
#ifndef HG_PYSHIM_IDENTIFIER
#error "compile with -DHG_PYSHIM_IDENTIFIER=\"<modelIdentifier>\""
#endif

#define HG_REAL_SUFFIX "_pythonfmu" /* pythonfmu's binary: <identifier>_pythonfmu<suffix> */
#define HG_MSG 1024
#define HG_PATH 4096

/* ------------------------------------------------------------ pythonfmu's functions */

#define HG_REAL_FUNCTIONS(X)                                                                      \
    X(SetDebugLogging) X(Instantiate) X(FreeInstance) X(SetupExperiment) X(EnterInitializationMode) \
    X(ExitInitializationMode) X(Terminate) X(Reset) X(GetReal) X(GetInteger) X(GetBoolean)          \
    X(GetString) X(SetReal) X(SetInteger) X(SetBoolean) X(SetString) X(GetFMUstate) X(SetFMUstate) \
    X(FreeFMUstate) X(SerializedFMUstateSize) X(SerializeFMUstate) X(DeSerializeFMUstate)          \
    X(GetDirectionalDerivative) X(SetRealInputDerivatives) X(GetRealOutputDerivatives) X(DoStep)    \
    X(CancelStep) X(GetStatus) X(GetRealStatus) X(GetIntegerStatus) X(GetBooleanStatus)             \
    X(GetStringStatus)

typedef struct {
#define HG_FIELD(name) fmi2##name##TYPE *name;
    HG_REAL_FUNCTIONS(HG_FIELD)
#undef HG_FIELD
} hg_real_api;

static hg_real_api REAL;
static int real_loaded = 0;
static const char SELF_MARKER = 0; /* an address inside this library, to find its file */

/* Load pythonfmu's binary (beside this one) and its functions: 1, or 0 and why not (into why). */
static int load_real(char *why, size_t size) {
    if (real_loaded) return 1;
    char path[HG_PATH];
#if defined(_WIN32)
    HMODULE self = NULL;
    if (!GetModuleHandleExA(GET_MODULE_HANDLE_EX_FLAG_FROM_ADDRESS | GET_MODULE_HANDLE_EX_FLAG_UNCHANGED_REFCOUNT,
                            &SELF_MARKER, &self) ||
        !GetModuleFileNameA(self, path, (DWORD)sizeof path)) {
        snprintf(why, size, "cannot find this binary's own path (Windows error %lu)", (unsigned long)GetLastError());
        return 0;
    }
    char *slash = (strrchr)(path, '\\');
    char *fwd = (strrchr)(path, '/');
    if (fwd && (!slash || fwd > slash)) slash = fwd;
#else
    Dl_info info;
    if (!dladdr(&SELF_MARKER, &info) || !info.dli_fname) {
        snprintf(why, size, "cannot find this binary's own path (dladdr failed)");
        return 0;
    }
    snprintf(path, sizeof path, "%s", info.dli_fname);
    char *slash = (strrchr)(path, '/');
#endif
    size_t dir = slash ? (size_t)(slash - path) + 1 : 0;
    int n = snprintf(path + dir, sizeof path - dir, "%s%s%s", HG_PYSHIM_IDENTIFIER, HG_REAL_SUFFIX, HG_LIB_SUFFIX);
    if (n < 0 || (size_t)n >= sizeof path - dir) {
        snprintf(why, size, "the path of pythonfmu's binary is too long");
        return 0;
    }
#if defined(_WIN32)
    HMODULE lib = LoadLibraryExA(path, NULL, LOAD_WITH_ALTERED_SEARCH_PATH);
    if (!lib) {
        snprintf(why, size, "cannot load pythonfmu's binary %s (Windows error %lu)", path,
                 (unsigned long)GetLastError());
        return 0;
    }
#define HG_SYMBOL(name) GetProcAddress(lib, name)
#else
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        const char *err = dlerror();
        snprintf(why, size, "cannot load pythonfmu's binary %s: %s", path, err ? err : "dlopen failed");
        return 0;
    }
#define HG_SYMBOL(name) dlsym(lib, name)
#endif
    hg_real_api api;
    /* Each symbol is copied bytewise into its typed pointer: ISO C has no conversion between
     * the object pointer dlsym returns (or the FARPROC of GetProcAddress) and a function pointer. */
#define HG_LOAD(name)                                                                        \
    {                                                                                        \
        const char *hg_name_ = "fmi2" #name;                                                 \
        const char *hg_missing_ = NULL;                                                      \
        HG_LOAD_ONE(name)                                                                    \
        if (hg_missing_) {                                                                   \
            snprintf(why, size, "pythonfmu's binary %s does not export %s", path, hg_missing_); \
            return 0;                                                                        \
        }                                                                                    \
    }
#if defined(_WIN32)
#define HG_LOAD_ONE(name)                                                                    \
    FARPROC hg_p_ = HG_SYMBOL(hg_name_);                                                     \
    if (!hg_p_) hg_missing_ = hg_name_;                                                      \
    else memcpy(&api.name, &hg_p_, sizeof api.name);
#else
#define HG_LOAD_ONE(name)                                                                    \
    void *hg_p_ = HG_SYMBOL(hg_name_);                                                       \
    if (!hg_p_) hg_missing_ = hg_name_;                                                      \
    else memcpy(&api.name, &hg_p_, sizeof api.name);
#endif
    HG_REAL_FUNCTIONS(HG_LOAD)
#undef HG_LOAD
#undef HG_LOAD_ONE
#undef HG_SYMBOL
    REAL = api;
    real_loaded = 1; /* never unloaded: pythonfmu's interpreter lives as long as the process */
    return 1;
}

/* ------------------------------------------------------------------ the instance */

typedef struct {
    fmi2Component real;                /* pythonfmu's instance (NULL until instantiated) */
    fmi2CallbackFunctions host;        /* the host's callbacks */
    fmi2CallbackFunctions mine;        /* what pythonfmu gets: the shim's logger, this instance */
    int logging_on;                    /* the host's loggingOn / fmi2SetDebugLogging */
    size_t n_categories;
    char **categories;                 /* the host's categories (none: all) */
    fmi2Status worst;                  /* the worst status logged during the current call */
    int dead;                          /* pythonfmu returned fmi2Fatal */
    char name[256];
} hg_shim;

static const char *const CATEGORY[] = {"logStatusOK", "logStatusWarning", "logStatusDiscard",
                                       "logStatusError", "logStatusFatal", "logStatusPending"};

static int category_on(const hg_shim *s, const char *category) {
    if (s->n_categories == 0) return 1;
    for (size_t i = 0; i < s->n_categories; i++)
        if (!strcmp(s->categories[i], "logAll") || (category && !strcmp(s->categories[i], category))) return 1;
    return 0;
}

/* Pass a message to the host: Discard and above always, OK and Warning with logging on (hg_log's rule). */
static void forward(hg_shim *s, const char *name, fmi2Status status, const char *category, const char *msg) {
    if (!s->host.logger) return;
    if (status < fmi2Discard && (!s->logging_on || !category_on(s, category))) return;
    /* The message is a format string to the host's logger: escape every '%'. */
    char esc[2 * HG_MSG + 2];
    size_t j = 0;
    for (size_t i = 0; msg && msg[i] && j + 3 < sizeof esc; i++) {
        if (msg[i] == '%') esc[j++] = '%';
        esc[j++] = msg[i];
    }
    esc[j] = '\0';
    int st = (int)status;
    if (!category) category = CATEGORY[st >= 0 && st <= fmi2Pending ? st : fmi2Error];
    s->host.logger(s->host.componentEnvironment, name ? name : s->name, status, category, esc);
}

static void shim_log(hg_shim *s, fmi2Status status, const char *fmt, ...) {
    char msg[HG_MSG];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    if (status > s->worst) s->worst = status;
    forward(s, s->name, status, NULL, msg);
}

/* The logger pythonfmu calls (its componentEnvironment is the shim's instance).  pythonfmu
 * passes the message text as the format, with no arguments; it is taken as text. */
static void shim_logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                        fmi2String message, ...) {
    hg_shim *s = (hg_shim *)env;
    if (!s) return;
    if (status > s->worst && status <= fmi2Fatal) s->worst = status;
    forward(s, name, status, category, message);
}

static void free_categories(hg_shim *s) {
    for (size_t i = 0; i < s->n_categories; i++) free(s->categories[i]);
    free(s->categories);
    s->categories = NULL;
    s->n_categories = 0;
}

/* Before a call: NULL (no instance) or one that is alive, its worst status reset. */
static hg_shim *begin(fmi2Component c, const char *fn) {
    hg_shim *s = (hg_shim *)c;
    if (!s) return NULL;
    s->worst = fmi2OK;
    if (s->dead) {
        shim_log(s, fmi2Error, "%s refused: this instance returned fmi2Fatal earlier; only fmi2FreeInstance is "
                 "allowed", fn);
        return NULL;
    }
    return s;
}

/* After a call: pythonfmu's status, made to say what was logged. */
static fmi2Status finish(hg_shim *s, fmi2Status status, fmi2Status refused) {
    if (status == fmi2Fatal || s->worst == fmi2Fatal) {     /* returned or logged: the instance is gone */
        s->dead = 1;
        return fmi2Fatal;
    }
    if (status == fmi2OK || status == fmi2Warning) {
        if (s->worst >= fmi2Error) return refused;
        if (s->worst == fmi2Discard) return refused == fmi2Discard ? fmi2Discard : fmi2Warning;
        if (s->worst >= fmi2Warning) return fmi2Warning;
    }
    return status;
}

#define CALL(fn, args) CALL_AS(fn, args, fmi2Error)
#define CALL_AS(fn, args, refused)                                                                       \
    hg_shim *s = begin(c, "fmi2" #fn);                                                                   \
    if (!s) return fmi2Error;                                                                            \
    return finish(s, REAL.fn args, refused)

/* ------------------------------------------------------------ common functions */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    hg_shim *s = begin(c, "fmi2SetDebugLogging");
    if (!s) return fmi2Error;
    if (nCategories > 0 && !categories) {
        shim_log(s, fmi2Error, "fmi2SetDebugLogging refused: categories is NULL");
        return fmi2Error;
    }
    char **copy = nCategories ? (char **)calloc(nCategories, sizeof *copy) : NULL;
    if (nCategories && !copy) {
        shim_log(s, fmi2Error, "fmi2SetDebugLogging: out of memory");
        return fmi2Error;
    }
    for (size_t i = 0; i < nCategories; i++) {
        const char *cat = categories[i] ? categories[i] : "";
        copy[i] = (char *)malloc(strlen(cat) + 1);
        if (!copy[i]) {
            for (size_t k = 0; k < i; k++) free(copy[k]);
            free(copy);
            shim_log(s, fmi2Error, "fmi2SetDebugLogging: out of memory");
            return fmi2Error;
        }
        memcpy(copy[i], cat, strlen(cat) + 1);
    }
    free_categories(s);
    s->categories = copy;
    s->n_categories = nCategories;
    s->logging_on = loggingOn != fmi2False;
    return fmi2OK;   /* pythonfmu's own logging stays on, with no categories */
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    if (!functions || !functions->logger) return NULL; /* nobody to tell */
    hg_shim probe;
    memset(&probe, 0, sizeof probe);
    probe.host = *functions;
    snprintf(probe.name, sizeof probe.name, "%s", instanceName ? instanceName : "?");
    if (!instanceName || !instanceName[0]) {
        shim_log(&probe, fmi2Error, "fmi2Instantiate refused: the instance name is empty");
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        shim_log(&probe, fmi2Error, "fmi2Instantiate refused: %s is a co-simulation FMU (fmuType must be "
                 "fmi2CoSimulation)", HG_PYSHIM_IDENTIFIER);
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, HG_PYSHIM_GUID) != 0) {
        shim_log(&probe, fmi2Error, "fmi2Instantiate refused: GUID %s is not this FMU's (%s); use the "
                 "modelDescription.xml that came with this binary", fmuGUID ? fmuGUID : "(NULL)", HG_PYSHIM_GUID);
        return NULL;
    }
    char why[HG_PATH + 256];
    if (!load_real(why, sizeof why)) {
        shim_log(&probe, fmi2Error, "fmi2Instantiate refused: %s", why);
        return NULL;
    }
    hg_shim *s = (hg_shim *)calloc(1, sizeof *s);
    if (!s) {
        shim_log(&probe, fmi2Error, "fmi2Instantiate: out of memory");
        return NULL;
    }
    *s = probe;
    s->logging_on = loggingOn != fmi2False;
    s->mine = *functions;
    s->mine.logger = shim_logger;
    s->mine.componentEnvironment = s;
    s->real = REAL.Instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation, &s->mine, visible, fmi2True);
    if (!s->real) {
        if (s->worst < fmi2Error)
            shim_log(s, fmi2Error, "fmi2Instantiate: pythonfmu could not instantiate %s", HG_PYSHIM_IDENTIFIER);
        free(s);
        return NULL;
    }
    if (s->worst >= fmi2Error) {   /* instantiated, but the slave's constructor logged an error */
        REAL.FreeInstance(s->real);
        free(s);
        return NULL;
    }
    return s;
}

void fmi2FreeInstance(fmi2Component c) {
    hg_shim *s = (hg_shim *)c;
    if (!s) return;
    s->worst = fmi2OK;
    if (!s->dead && s->real) REAL.FreeInstance(s->real);
    free_categories(s);
    free(s);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    CALL(SetupExperiment, (s->real, toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime));
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) { CALL(EnterInitializationMode, (s->real)); }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { CALL(ExitInitializationMode, (s->real)); }
fmi2Status fmi2Terminate(fmi2Component c) { CALL(Terminate, (s->real)); }
fmi2Status fmi2Reset(fmi2Component c) { CALL(Reset, (s->real)); }

/* ------------------------------------------------------------ value transfer */

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    CALL(GetReal, (s->real, vr, nvr, value));
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    CALL(GetInteger, (s->real, vr, nvr, value));
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    CALL(GetBoolean, (s->real, vr, nvr, value));
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    CALL(GetString, (s->real, vr, nvr, value));
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    CALL(SetReal, (s->real, vr, nvr, value));
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    CALL(SetInteger, (s->real, vr, nvr, value));
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    CALL(SetBoolean, (s->real, vr, nvr, value));
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    CALL(SetString, (s->real, vr, nvr, value));
}

/* ------------------------------------------------------------------ stepping */

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    CALL_AS(DoStep, (s->real, currentCommunicationPoint, communicationStepSize, noSetFMUStatePriorToCurrentPoint),
            fmi2Discard);
}

fmi2Status fmi2CancelStep(fmi2Component c) { CALL(CancelStep, (s->real)); }

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status *value) {
    CALL(GetStatus, (s->real, k, value));
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *value) {
    CALL(GetRealStatus, (s->real, k, value));
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer *value) {
    CALL(GetIntegerStatus, (s->real, k, value));
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean *value) {
    CALL(GetBooleanStatus, (s->real, k, value));
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String *value) {
    CALL(GetStringStatus, (s->real, k, value));
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    CALL(SetRealInputDerivatives, (s->real, vr, nvr, order, value));
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    CALL(GetRealOutputDerivatives, (s->real, vr, nvr, order, value));
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    CALL(GetDirectionalDerivative, (s->real, vUnknown_ref, nUnknown, vKnown_ref, nKnown, dvKnown, dvUnknown));
}

/* ----------------------------------------------------------------- FMU state */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) { CALL(GetFMUstate, (s->real, FMUstate)); }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) { CALL(SetFMUstate, (s->real, FMUstate)); }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) { CALL(FreeFMUstate, (s->real, FMUstate)); }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    CALL(SerializedFMUstateSize, (s->real, FMUstate, size));
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    CALL(SerializeFMUstate, (s->real, FMUstate, serializedState, size));
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    CALL(DeSerializeFMUstate, (s->real, serializedState, size, FMUstate));
}
