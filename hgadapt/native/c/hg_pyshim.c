/*
 * hg_pyshim: the C edge of a pythonfmu FMU, held to the rules of hgadapt's native FMUs.
 *
 * pythonfmu 0.7.0's binary returns fmi2OK whenever the Python callback returns, even
 * when the slave logged the call as refused; it never checks the GUID; it forwards
 * messages only while the host's debug logging is on; and it trusts every pointer,
 * the calling sequence and the buffer sizes a host gives it (a NULL array, a NULL
 * resource location or fmi2FreeFMUstate(c, NULL) crash the process).  This file is
 * the FMU's binary instead (hgadapt/native/pyshim.py puts pythonfmu's own beside it as
 * <identifier>_pythonfmu.<ext>) and answers each call as hg_fmi2.c does:
 *
 * - one binary for every FMU: the model identifier is this file's own name
 *   (<identifier>.<ext>), the GUID the one pyshim.py copied from modelDescription.xml into
 *   resources/hgadapt_shim_guid.txt, found through the resource location the host gives
 *   fmi2Instantiate (a file: URI of the FMU's resources folder; a NULL, empty, non-file or
 *   missing one is refused);
 * - fmi2Instantiate refuses what hg_fmi2.c refuses (hg_fmi2_rules.h), then loads
 *   pythonfmu's binary (once per process) and instantiates it with loggingOn = true and
 *   a logger of the shim's own;
 * - every call checks its pointers and the calling sequence (the table of
 *   hg_fmi2_rules.h, the state machine of hg_fmi2.c) before pythonfmu sees it: a
 *   refused call is answered here, with a logged message naming the function and the
 *   reason, and the FMU is unchanged;
 * - the shim's logger keeps the worst status logged during the current call and passes
 *   the message on as hg_fmi2.c's hg_log does: Discard, Error and Fatal always, OK and
 *   Warning only while the host's logging is on (and in its categories);
 * - fmi2OK or fmi2Warning with an Error logged during the call becomes fmi2Error
 *   (fmi2DoStep: fmi2Discard), with a Discard logged fmi2Discard for fmi2DoStep
 *   (fmi2Warning elsewhere), with a Warning logged fmi2Warning; fmi2Fatal, returned or
 *   logged, is passed on, and the instance then answers every call with fmi2Error
 *   without calling pythonfmu again (pythonfmu's fmi2FreeInstance crashes after it);
 * - the functions pythonfmu does not implement (the status inquiries, derivatives,
 *   fmi2CancelStep) are answered here as hg_fmi2.c answers them; fmi2GetRealStatus
 *   gives t_start + k h, the time of the last step that was done;
 * - a refused fmi2DoStep (fmi2Discard) makes fmi2GetBooleanStatus(fmi2Terminated) true until
 *   the next step that is done, so that fmpy ends the run instead of retrying for ever;
 * - an FMU state is the shim's own record (the calling-sequence state and the time)
 *   around pythonfmu's, and an instance takes back only the states it made (fmi2FreeInstance
 *   frees the rest); serialized, it is a fixed header (a tag, this FMU's GUID hash, the
 *   record, the payload's length and a checksum over all of it) before pythonfmu's bytes,
 *   so bytes that are not a state of this FMU are refused by fmi2DeSerializeFMUstate, and a
 *   buffer too small for the state by fmi2SerializeFMUstate.
 *
 * Not thread-safe where pythonfmu is not: one instance is not to be called from two
 * threads at once, and the first fmi2Instantiate of the process loads the library.
 */
#if !defined(_WIN32)
#define _GNU_SOURCE 1 /* dladdr (and with it glibc's type-generic strchr and friends: called as (strchr)) */
#endif

#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "hg_fmi2_rules.h"

#if defined(_WIN32)
#include <windows.h>
#define HG_LIB_SUFFIX ".dll"
#else
#include <dlfcn.h>
#include <sys/stat.h>
#if defined(__APPLE__)
#define HG_LIB_SUFFIX ".dylib"
#else
#define HG_LIB_SUFFIX ".so"
#endif
#endif

#define HG_REAL_SUFFIX "_pythonfmu" /* pythonfmu's binary: <identifier>_pythonfmu<suffix> */
#define HG_MSG 1024
#define HG_PATH 4096
#define HG_GUID_MAX 256
#define HG_IDENT_MAX 256
#define HG_GUID_FILE "hgadapt_shim_guid.txt" /* in resources/: the FMU's GUID */

/* ------------------------------------------------------------ pythonfmu's functions */

#define HG_REAL_FUNCTIONS(X)                                                                         \
    X(Instantiate) X(FreeInstance) X(SetupExperiment) X(EnterInitializationMode) X(ExitInitializationMode) \
    X(Terminate) X(Reset) X(GetReal) X(GetInteger) X(GetBoolean) X(GetString) X(SetReal) X(SetInteger)  \
    X(SetBoolean) X(SetString) X(GetFMUstate) X(SetFMUstate) X(FreeFMUstate) X(SerializedFMUstateSize) \
    X(SerializeFMUstate) X(DeSerializeFMUstate) X(DoStep)

typedef struct {
#define HG_FIELD(name) fmi2##name##TYPE *name;
    HG_REAL_FUNCTIONS(HG_FIELD)
#undef HG_FIELD
} hg_real_api;

static hg_real_api REAL;
static int real_loaded = 0;
static const char SELF_MARKER = 0; /* an address inside this library, to find its file */

/* This binary's path, its folder (with the separator) and the model identifier its name gives. */
typedef struct {
    char path[HG_PATH];
    size_t dir;                        /* length of the folder part of path */
    char identifier[HG_IDENT_MAX];
} hg_self;

/* 1, or 0 with why: where this binary is, and its name without the suffix (the model identifier). */
static int find_self(hg_self *self, char *why, size_t size) {
#if defined(_WIN32)
    HMODULE mod = NULL;
    DWORD n = 0;
    if (GetModuleHandleExA(GET_MODULE_HANDLE_EX_FLAG_FROM_ADDRESS | GET_MODULE_HANDLE_EX_FLAG_UNCHANGED_REFCOUNT,
                           &SELF_MARKER, &mod))
        n = GetModuleFileNameA(mod, self->path, (DWORD)sizeof self->path);
    if (n == 0 || n >= sizeof self->path) {
        snprintf(why, size, "cannot find this binary's own path (Windows error %lu)", (unsigned long)GetLastError());
        return 0;
    }
    char *slash = (strrchr)(self->path, '\\');
    char *fwd = (strrchr)(self->path, '/');
    if (fwd && (!slash || fwd > slash)) slash = fwd;
#else
    Dl_info info;
    if (!dladdr(&SELF_MARKER, &info) || !info.dli_fname) {
        snprintf(why, size, "cannot find this binary's own path (dladdr failed)");
        return 0;
    }
    if (strlen(info.dli_fname) >= sizeof self->path) {
        snprintf(why, size, "this binary's path is longer than %d characters", HG_PATH - 1);
        return 0;
    }
    snprintf(self->path, sizeof self->path, "%s", info.dli_fname);
    char *slash = (strrchr)(self->path, '/');
#endif
    self->dir = slash ? (size_t)(slash - self->path) + 1 : 0;
    const char *base = self->path + self->dir;
    size_t len = strlen(base), suffix = strlen(HG_LIB_SUFFIX);
    if (len <= suffix || strcmp(base + len - suffix, HG_LIB_SUFFIX) != 0 || len - suffix >= sizeof self->identifier) {
        snprintf(why, size, "this binary is named %.900s, not <modelIdentifier>%s", base, HG_LIB_SUFFIX);
        return 0;
    }
    memcpy(self->identifier, base, len - suffix);
    self->identifier[len - suffix] = '\0';
    return 1;
}

/* Load pythonfmu's binary (beside this one) and its functions: 1, or 0 and why not (into why). */
static int load_real(const hg_self *self, char *why, size_t size) {
    if (real_loaded) return 1;
    char path[HG_PATH];
    int n = snprintf(path, sizeof path, "%.*s%s%s%s", (int)self->dir, self->path, self->identifier, HG_REAL_SUFFIX,
                     HG_LIB_SUFFIX);
    if (n < 0 || (size_t)n >= sizeof path) {
        snprintf(why, size, "the path of pythonfmu's binary is too long");
        return 0;
    }
#if defined(_WIN32)
    HMODULE lib = LoadLibraryExA(path, NULL, LOAD_WITH_ALTERED_SEARCH_PATH);
    if (!lib) {
        snprintf(why, size, "cannot load pythonfmu's binary %.900s (Windows error %lu)", path,
                 (unsigned long)GetLastError());
        return 0;
    }
#define HG_SYMBOL(name) GetProcAddress(lib, name)
#else
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        const char *err = dlerror();
        snprintf(why, size, "cannot load pythonfmu's binary %.900s: %.900s", path, err ? err : "dlopen failed");
        return 0;
    }
#define HG_SYMBOL(name) dlsym(lib, name)
#endif
    hg_real_api api;
    /* Each symbol is copied bytewise into its typed pointer: ISO C has no conversion between
     * the object pointer dlsym returns (or the FARPROC of GetProcAddress) and a function pointer. */
#define HG_LOAD(name)                                                                           \
    {                                                                                           \
        const char *hg_name_ = "fmi2" #name;                                                    \
        const char *hg_missing_ = NULL;                                                         \
        HG_LOAD_ONE(name)                                                                       \
        if (hg_missing_) {                                                                      \
            snprintf(why, size, "pythonfmu's binary %.900s does not export %s", path, hg_missing_); \
            return 0;                                                                           \
        }                                                                                       \
    }
#if defined(_WIN32)
#define HG_LOAD_ONE(name)                                                                       \
    FARPROC hg_p_ = HG_SYMBOL(hg_name_);                                                        \
    if (!hg_p_) hg_missing_ = hg_name_;                                                         \
    else memcpy(&api.name, &hg_p_, sizeof api.name);
#else
#define HG_LOAD_ONE(name)                                                                       \
    void *hg_p_ = HG_SYMBOL(hg_name_);                                                          \
    if (!hg_p_) hg_missing_ = hg_name_;                                                         \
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

/* ------------------------------------------------------- the resource location */

static int hex_digit(char c) {
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

/* The folder a file: URI names (RFC 8089: file:///p, file://localhost/p, file:/p; on Windows also
 * file:///C:/p and file://host/share), decoded, without a trailing separator: 1, or 0 with why. */
static int uri_to_path(const char *uri, char *out, size_t size, char *why, size_t wsize) {
    if (!uri) {
        snprintf(why, wsize, "the resource location is NULL; this FMU runs Python code from its resources folder, "
                 "so the host must pass that folder's file: URI");
        return 0;
    }
    if (!uri[0]) {
        snprintf(why, wsize, "the resource location is empty; this FMU runs Python code from its resources "
                 "folder, so the host must pass that folder's file: URI");
        return 0;
    }
    static const char scheme[] = "file:";
    for (size_t i = 0; i < sizeof scheme - 1; i++) {
        char c = uri[i];
        if (c >= 'A' && c <= 'Z') c = (char)(c - 'A' + 'a');
        if (c != scheme[i]) {
            snprintf(why, wsize, "the resource location %.512s is not a file: URI", uri);
            return 0;
        }
    }
    const char *p = uri + sizeof scheme - 1;
    size_t j = 0;
    if (p[0] == '/' && p[1] == '/') {          /* an authority: empty or localhost is this machine */
        const char *host = p + 2;
        const char *end = (strchr)(host, '/');
        size_t hlen = end ? (size_t)(end - host) : strlen(host);
        if (hlen == 0 || (hlen == 9 && !strncmp(host, "localhost", 9))) {
            p = host + hlen;
        } else {
#if defined(_WIN32)
            if (size < 3) return 0;
            out[j++] = '/';                    /* a UNC path: //host/share/... */
            out[j++] = '/';
            p = host;
#else
            snprintf(why, wsize, "the resource location %.512s names the host %.*s; only local folders can be "
                     "used", uri, (int)(hlen < 200 ? hlen : 200), host);
            return 0;
#endif
        }
    }
    if (j == 0 && p[0] != '/') {
        snprintf(why, wsize, "the resource location %.512s has no absolute path", uri);
        return 0;
    }
    for (; *p; p++) {
        char c = *p;
        if (c == '?' || c == '#') break;
        if (c == '%') {
            int hi = hex_digit(p[1]), lo = hi < 0 ? -1 : hex_digit(p[2]);
            if (hi < 0 || lo < 0 || (hi == 0 && lo == 0)) {
                snprintf(why, wsize, "the resource location %.512s has a malformed %%-escape", uri);
                return 0;
            }
            c = (char)(hi * 16 + lo);
            p += 2;
        }
        if (j + 1 >= size) {
            snprintf(why, wsize, "the resource location is longer than %lu characters", (unsigned long)size - 1);
            return 0;
        }
        out[j++] = c;
    }
    out[j] = '\0';
#if defined(_WIN32)
    /* file:///C:/x gives /C:/x: the drive letter starts the path */
    if (out[0] == '/' && out[1] && out[2] == ':') memmove(out, out + 1, strlen(out));
    for (char *q = out; *q; q++)
        if (*q == '\\') *q = '/';
#endif
    for (size_t len = strlen(out); len > 1 && out[len - 1] == '/'; len--) out[len - 1] = '\0';
    return 1;
}

static int is_folder(const char *path) {
#if defined(_WIN32)
    DWORD a = GetFileAttributesA(path);
    return a != INVALID_FILE_ATTRIBUTES && (a & FILE_ATTRIBUTE_DIRECTORY);
#else
    struct stat st;
    return stat(path, &st) == 0 && S_ISDIR(st.st_mode);
#endif
}

/* The GUID of the FMU, from <resources>/HG_GUID_FILE (its first line; hgadapt/native/pyshim.py writes
 * it from modelDescription.xml, which a host need not unzip: fmpy's simulate_fmu does not): 1, or 0
 * with why. */
static int read_guid(const char *resources, char *guid, size_t size, char *why, size_t wsize) {
    char path[HG_PATH];
    int n = snprintf(path, sizeof path, "%s/%s", resources, HG_GUID_FILE);
    if (n < 0 || (size_t)n >= sizeof path) {
        snprintf(why, wsize, "the path of %s is too long", HG_GUID_FILE);
        return 0;
    }
    FILE *fh = fopen(path, "rb");
    if (!fh) {
        snprintf(why, wsize, "cannot read %.900s: the resource location %.900s is not the resources folder of "
                 "this FMU (or the FMU was unzipped without it)", path, resources);
        return 0;
    }
    size_t got = fread(guid, 1, size - 1, fh);
    fclose(fh);
    guid[got] = '\0';
    guid[strcspn(guid, "\r\n")] = '\0';
    if (!guid[0]) {
        snprintf(why, wsize, "%.900s holds no GUID", path);
        return 0;
    }
    return 1;
}

/* ------------------------------------------------------------------ the instance */

/* What the shim knows of the instance, as hg_fmi2.c keeps it: the calling-sequence state,
 * whether the parameters were refused, and the time t0 + k h. */
typedef struct {
    hg_phase phase;
    int refused;
    double t0, h;                      /* h = 0 until the first step that was done */
    long k;
} hg_seq;

typedef struct {
    fmi2Component real;                /* pythonfmu's instance (NULL until instantiated) */
    fmi2CallbackFunctions host;        /* the host's callbacks */
    fmi2CallbackFunctions mine;        /* what pythonfmu gets: the shim's logger, this instance */
    int logging_on;                    /* the host's loggingOn / fmi2SetDebugLogging */
    size_t n_categories;
    char **categories;                 /* the host's categories (none: all) */
    fmi2Status worst;                  /* the worst status logged during the current call */
    int dead;                          /* pythonfmu returned fmi2Fatal */
    hg_seq seq;
    int step_refused;                  /* the last fmi2DoStep was refused: fmi2Terminated is true */
    void **states;                     /* the FMUstates this instance handed out and not yet freed */
    size_t n_states, cap_states;
    char guid[HG_GUID_MAX];
    unsigned long long guid_hash;
    char identifier[HG_IDENT_MAX];
    char name[256];
} hg_shim;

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
    char esc[2 * HG_MSG + 2];
    hg_escape_percent(msg, esc, sizeof esc);
    if (!category) category = hg_status_category((int)status);
    s->host.logger(s->host.componentEnvironment, name ? name : s->name, status, category, esc);
}

static void shim_log(hg_shim *s, fmi2Status status, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 3, 4)))
#endif
    ;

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

/* 1 if the call may go on in the current state; else 0 after logging why. */
static int sequence_ok(hg_shim *s, const char *fn, int phases) {
    char msg[HG_MSG];
    if (hg_sequence_ok(s->seq.phase, phases, fn, msg, sizeof msg)) return 1;
    shim_log(s, fmi2Error, "%s", msg);
    return 0;
}

#define BEGIN(fn)                                                                              \
    hg_shim *s = begin(c, fn);                                                                 \
    if (!s) return fmi2Error

#define NOT_NULL(ptr, fn, what)                                                                \
    if (!(ptr)) {                                                                              \
        shim_log(s, fmi2Error, "%s refused: %s is NULL", fn, what);                            \
        return fmi2Error;                                                                      \
    }

#define ARRAY(ptr, count, fn, what)                                                            \
    if ((count) > 0 && !(ptr)) {                                                               \
        shim_log(s, fmi2Error, "%s refused: %s is NULL", fn, what);                            \
        return fmi2Error;                                                                      \
    }

#define SEQUENCE(fn, phases)                                                                   \
    if (!sequence_ok(s, fn, phases)) return fmi2Error

/* ------------------------------------------------------------ common functions */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    BEGIN("fmi2SetDebugLogging");
    ARRAY(categories, nCategories, "fmi2SetDebugLogging", "categories");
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

static const hg_seq SEQ_START = {HG_INSTANTIATED, 0, 0.0, 0.0, 0};

/* A double in a message: nan and inf by name (as the native FMUs write them), else all its digits. */
static const char *number(double v, char *buf, size_t size) {
    if (isnan(v)) snprintf(buf, size, "nan");
    else if (isinf(v)) snprintf(buf, size, v > 0 ? "inf" : "-inf");
    else snprintf(buf, size, "%.17g", v);
    return buf;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    if (!functions || !functions->logger) return NULL; /* nobody to tell */
    hg_shim *s = (hg_shim *)calloc(1, sizeof *s);
    char why[HG_PATH + 512];
    if (!s) {
        hg_shim probe;
        memset(&probe, 0, sizeof probe);
        probe.host = *functions;
        snprintf(probe.name, sizeof probe.name, "%s", instanceName ? instanceName : "?");
        shim_log(&probe, fmi2Error, "fmi2Instantiate: out of memory");
        return NULL;
    }
    s->host = *functions;
    s->logging_on = loggingOn != fmi2False;
    s->seq = SEQ_START;
    snprintf(s->name, sizeof s->name, "%s", instanceName ? instanceName : "?");
    hg_self self;
    char resources[HG_PATH];
    if (!find_self(&self, why, sizeof why)) goto refused;
    snprintf(s->identifier, sizeof s->identifier, "%s", self.identifier);
    /* the checks that need neither the resources nor pythonfmu come first, as in hg_fmi2.c */
    if (!instanceName || !instanceName[0] || fmuType != fmi2CoSimulation) {
        hg_instantiate_refusal(instanceName, fmuType, fmuGUID, "", s->identifier, why, sizeof why);
        shim_log(s, fmi2Error, "%s", why);
        free(s);
        return NULL;
    }
    if (!uri_to_path(fmuResourceLocation, resources, sizeof resources, why, sizeof why)) goto refused;
    if (!is_folder(resources)) {
        snprintf(why, sizeof why, "the resource location %.900s names no folder (%.900s does not exist or is not "
                 "a folder); pass the file: URI of the unzipped FMU's resources folder", fmuResourceLocation,
                 resources);
        goto refused;
    }
    if ((strstr)(resources, "%20")) {
        snprintf(why, sizeof why, "the resources folder %.900s has \"%%20\" in its path, which pythonfmu reads as a "
                 "space; unzip the FMU elsewhere", resources);
        goto refused;
    }
    if (!read_guid(resources, s->guid, sizeof s->guid, why, sizeof why)) goto refused;
    s->guid_hash = hg_fnv1a(HG_FNV_START, s->guid, strlen(s->guid));
    if (hg_instantiate_refusal(instanceName, fmuType, fmuGUID, s->guid, s->identifier, why, sizeof why)) {
        shim_log(s, fmi2Error, "%s", why);
        free(s);
        return NULL;
    }
    if (!load_real(&self, why, sizeof why)) goto refused;
    /* pythonfmu takes the location apart itself (it drops "file://", or "file:///" on Windows, and
     * decodes only %20): it gets the decoded folder in the one form it reads right. */
    char uri[HG_PATH + 16];
#if defined(_WIN32)
    snprintf(uri, sizeof uri, "file:///%s", resources);
#else
    snprintf(uri, sizeof uri, "file://%s", resources);
#endif
    s->mine = *functions;
    s->mine.logger = shim_logger;
    s->mine.componentEnvironment = s;
    s->real = REAL.Instantiate(instanceName, fmuType, fmuGUID, uri, &s->mine, visible, fmi2True);
    if (!s->real) {
        if (s->worst < fmi2Error) shim_log(s, fmi2Error, "fmi2Instantiate: pythonfmu could not instantiate %s",
                                           s->identifier);
        free(s);
        return NULL;
    }
    if (s->worst >= fmi2Error) {   /* instantiated, but the slave's constructor logged an error */
        REAL.FreeInstance(s->real);
        free(s);
        return NULL;
    }
    s->worst = fmi2OK;
    return s;
refused:
    shim_log(s, fmi2Error, "fmi2Instantiate refused: %s", why);
    free(s);
    return NULL;
}

typedef struct hg_state_ hg_state;   /* an FMUstate of the shim (below) */
static void drop_state(hg_shim *s, hg_state *st);

void fmi2FreeInstance(fmi2Component c) {
    hg_shim *s = (hg_shim *)c;
    if (!s) return;
    s->worst = fmi2OK;
    /* "frees all the allocated memory": the FMUstates the host did not free too (as hg_fmi2.c) */
    while (s->n_states) drop_state(s, (hg_state *)s->states[s->n_states - 1]);
    free(s->states);
    if (!s->dead && s->real) REAL.FreeInstance(s->real);
    free_categories(s);
    free(s);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    BEGIN("fmi2SetupExperiment");
    SEQUENCE("fmi2SetupExperiment", HG_SEQ_SETUP_EXPERIMENT);
    char why[HG_MSG];
    if (hg_setup_refusal(startTime, stopTimeDefined, stopTime, number, why, sizeof why)) {
        shim_log(s, fmi2Error, "%s", why);
        return fmi2Error;
    }
    fmi2Status st = finish(s, REAL.SetupExperiment(s->real, toleranceDefined, tolerance, startTime, stopTimeDefined,
                                                   stopTime), fmi2Error);
    if (st <= fmi2Warning) s->seq.t0 = startTime;
    return st;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    BEGIN("fmi2EnterInitializationMode");
    SEQUENCE("fmi2EnterInitializationMode", HG_SEQ_ENTER_INITIALIZATION);
    fmi2Status st = finish(s, REAL.EnterInitializationMode(s->real), fmi2Error);
    if (!s->dead) s->seq.phase = HG_INITIALIZATION;
    return st;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    BEGIN("fmi2ExitInitializationMode");
    SEQUENCE("fmi2ExitInitializationMode", HG_SEQ_EXIT_INITIALIZATION);
    fmi2Status st = finish(s, REAL.ExitInitializationMode(s->real), fmi2Error);
    if (!s->dead) {
        s->seq.phase = HG_STEPPING;    /* as in hg_fmi2.c: refused parameters leave it stepping, refusing steps */
        s->seq.refused = st >= fmi2Error;
    }
    return st;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    BEGIN("fmi2Terminate");
    SEQUENCE("fmi2Terminate", HG_SEQ_TERMINATE);
    fmi2Status st = finish(s, REAL.Terminate(s->real), fmi2Error);
    if (!s->dead) s->seq.phase = HG_TERMINATED;
    return st;
}

fmi2Status fmi2Reset(fmi2Component c) {
    BEGIN("fmi2Reset");
    fmi2Status st = finish(s, REAL.Reset(s->real), fmi2Error);   /* pythonfmu makes a new slave */
    if (!s->dead) {
        s->seq = SEQ_START;
        s->step_refused = 0;
    }
    return st;
}

/* ------------------------------------------------------------ value transfer */

#define VALUES(FN, REALFN, PHASES, EXTRA)                                                     \
    BEGIN(FN);                                                                                \
    ARRAY(vr, nvr, FN, "the value reference array");                                          \
    ARRAY(value, nvr, FN, "the value array");                                                 \
    SEQUENCE(FN, PHASES);                                                                     \
    EXTRA;                                                                                    \
    return finish(s, REAL.REALFN(s->real, vr, nvr, value), fmi2Error)

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    VALUES("fmi2GetReal", GetReal, HG_SEQ_GET_VALUES, (void)0);
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    VALUES("fmi2GetInteger", GetInteger, HG_SEQ_GET_VALUES, (void)0);
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    VALUES("fmi2GetBoolean", GetBoolean, HG_SEQ_GET_VALUES, (void)0);
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    VALUES("fmi2GetString", GetString, HG_SEQ_GET_VALUES, (void)0);
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    VALUES("fmi2SetReal", SetReal, HG_SEQ_SET_VALUES, (void)0);
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    VALUES("fmi2SetInteger", SetInteger, HG_SEQ_SET_VALUES, (void)0);
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    VALUES("fmi2SetBoolean", SetBoolean, HG_SEQ_SET_VALUES, (void)0);
}

/* A string pythonfmu cannot take (NULL: it crashes; not UTF-8, as FMI 2.0 strings are: Python cannot
 * decode it, pythonfmu answers fmi2Fatal and the instance is lost) or hg_fmi2.c refuses (longer than
 * HG_MAX_STRING - 1 bytes) is refused before pythonfmu sees it. */
static int strings_ok(hg_shim *s, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    for (size_t i = 0; i < nvr; i++) {
        if (!value[i]) {
            shim_log(s, fmi2Error, "fmi2SetString refused: the value for reference %u is NULL", vr[i]);
            return 0;
        }
        if (strlen(value[i]) >= HG_MAX_STRING) {
            shim_log(s, fmi2Error, "fmi2SetString refused: the value for reference %u is longer than %d characters",
                     vr[i], HG_MAX_STRING - 1);
            return 0;
        }
        if (!hg_utf8_ok(value[i])) {
            shim_log(s, fmi2Error, "fmi2SetString refused: the value for reference %u is not UTF-8", vr[i]);
            return 0;
        }
    }
    return 1;
}

#define NO_BAD_STRING                                                                         \
    if (!strings_ok(s, vr, nvr, value)) return fmi2Error

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    VALUES("fmi2SetString", SetString, HG_SEQ_SET_VALUES, NO_BAD_STRING);
}

/* ------------------------------------------------------------------ stepping */

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    hg_shim *s = begin(c, "fmi2DoStep");
    if (!s) return fmi2Error;
    /* refused parameters: the slave refuses every step with their reason, as hg_fmi2.c does */
    if (!s->seq.refused && !(HG_SEQ_DO_STEP & (1 << s->seq.phase))) {
        shim_log(s, fmi2Error, "doStep refused: called in the %s state; call fmi2ExitInitializationMode first",
                 hg_phase_name(s->seq.phase));
        s->step_refused = 1;
        return fmi2Discard;
    }
    fmi2Status raw = REAL.DoStep(s->real, currentCommunicationPoint, communicationStepSize,
                                 noSetFMUStatePriorToCurrentPoint);
    fmi2Status st = finish(s, raw, fmi2Discard);
    if (raw == fmi2OK && !s->dead) {   /* pythonfmu says OK exactly when the slave did the step */
        if (s->seq.h == 0.0) s->seq.h = communicationStepSize;
        s->seq.k++;
    }
    /* A refused step changed nothing and an identical retry would be refused again: until the next
     * step that is done, fmi2Terminated is true, so that a master that asks (fmpy) ends the run
     * instead of retrying for ever (as hg_fmi2.c). */
    s->step_refused = st == fmi2Discard;
    return st;
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    BEGIN("fmi2CancelStep");
    shim_log(s, fmi2Error, "fmi2CancelStep refused: this FMU steps synchronously (canRunAsynchronuously is false)");
    return fmi2Error;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status *value) {
    BEGIN("fmi2GetStatus");
    (void)k;
    (void)value;
    shim_log(s, fmi2Error, "fmi2GetStatus refused: no asynchronous step is pending (fmi2DoStep never returns "
             "fmi2Pending)");
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *value) {
    BEGIN("fmi2GetRealStatus");
    if (k != fmi2LastSuccessfulTime || !value) {
        shim_log(s, fmi2Error, "fmi2GetRealStatus refused: %s", value ? "only fmi2LastSuccessfulTime is available"
                                                                      : "value is NULL");
        return fmi2Discard;
    }
    *value = s->seq.t0 + (double)s->seq.k * s->seq.h;
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer *value) {
    BEGIN("fmi2GetIntegerStatus");
    (void)k;
    (void)value;
    shim_log(s, fmi2Error, "fmi2GetIntegerStatus refused: no integer status is defined");
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean *value) {
    BEGIN("fmi2GetBooleanStatus");
    if (k != fmi2Terminated || !value) {
        shim_log(s, fmi2Error, "fmi2GetBooleanStatus refused: %s", value ? "only fmi2Terminated is available"
                                                                         : "value is NULL");
        return fmi2Discard;
    }
    *value = s->step_refused ? fmi2True : fmi2False;   /* see fmi2DoStep */
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String *value) {
    BEGIN("fmi2GetStringStatus");
    (void)k;
    (void)value;
    shim_log(s, fmi2Error, "fmi2GetStringStatus refused: no asynchronous step is pending");
    return fmi2Discard;
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    BEGIN("fmi2SetRealInputDerivatives");
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    shim_log(s, fmi2Error, "fmi2SetRealInputDerivatives refused: this FMU does not interpolate inputs "
             "(canInterpolateInputs is false)");
    return fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    BEGIN("fmi2GetRealOutputDerivatives");
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    shim_log(s, fmi2Error, "fmi2GetRealOutputDerivatives refused: maxOutputDerivativeOrder is 0");
    return fmi2Error;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    BEGIN("fmi2GetDirectionalDerivative");
    (void)vUnknown_ref;
    (void)nUnknown;
    (void)vKnown_ref;
    (void)nKnown;
    (void)dvKnown;
    (void)dvUnknown;
    shim_log(s, fmi2Error, "fmi2GetDirectionalDerivative refused: providesDirectionalDerivative is false");
    return fmi2Error;
}

/* ----------------------------------------------------------------- FMU state */

#define STATE_MAGIC 0x48475053u        /* "HGPS": an FMU state of the shim, alive */
#define STATE_FREED 0x46524545u        /* "FREE": what a freed one is overwritten with */
#define SERIAL_MAGIC 0x48475053u
#define SERIAL_VERSION 1u
/* The serialized header, little-endian: magic u32, version u32, GUID hash u64, phase u32,
 * refused u32, t0 f64, h f64, k i64, payload length u64, checksum u64 (FNV-1a over the
 * header with the checksum zero, then the payload). */
#define HEADER_SIZE 64
#define CHECKSUM_AT 56

struct hg_state_ {
    uint32_t magic;
    hg_seq seq;                        /* the shim's record at fmi2GetFMUstate */
    fmi2FMUstate real;                 /* pythonfmu's state */
};

static void put_u32(unsigned char *p, uint32_t v) {
    for (int i = 0; i < 4; i++) p[i] = (unsigned char)(v >> (8 * i));
}
static void put_u64(unsigned char *p, uint64_t v) {
    for (int i = 0; i < 8; i++) p[i] = (unsigned char)(v >> (8 * i));
}
static uint32_t get_u32(const unsigned char *p) {
    uint32_t v = 0;
    for (int i = 0; i < 4; i++) v |= (uint32_t)p[i] << (8 * i);
    return v;
}
static uint64_t get_u64(const unsigned char *p) {
    uint64_t v = 0;
    for (int i = 0; i < 8; i++) v |= (uint64_t)p[i] << (8 * i);
    return v;
}
static uint64_t bits_of(double d) {
    uint64_t v;
    memcpy(&v, &d, sizeof v);
    return v;
}
static double double_of(uint64_t v) {
    double d;
    memcpy(&d, &v, sizeof d);
    return d;
}

static unsigned long long checksum(const unsigned char *header, const unsigned char *payload, size_t n) {
    unsigned char h[HEADER_SIZE];
    memcpy(h, header, HEADER_SIZE);
    memset(h + CHECKSUM_AT, 0, 8);
    return hg_fnv1a(hg_fnv1a(HG_FNV_START, h, HEADER_SIZE), payload, n);
}

/* The FMUstates of an instance: it takes back only pointers it handed out (as hg_fmi2.c), so a
 * pointer it did not make is never read. */
static int is_own(const hg_shim *s, const void *p) {
    for (size_t i = 0; i < s->n_states; i++)
        if (s->states[i] == p) return 1;
    return 0;
}

static hg_state *own_state(hg_shim *s, const char *fn, fmi2FMUstate state) {
    if (is_own(s, state)) return (hg_state *)state;
    shim_log(s, fmi2Error, "%s refused: the FMUstate was not made by this instance (by its fmi2GetFMUstate or "
             "fmi2DeSerializeFMUstate), or was freed; to move a state between instances, serialize it and "
             "deserialize it in the other", fn);
    return NULL;
}

/* A new FMUstate of this instance, remembered (NULL when out of memory). */
static hg_state *new_state(hg_shim *s) {
    if (s->n_states == s->cap_states) {
        size_t cap = s->cap_states ? 2 * s->cap_states : 8;
        void **grown = (void **)realloc(s->states, cap * sizeof *grown);
        if (!grown) return NULL;
        s->states = grown;
        s->cap_states = cap;
    }
    hg_state *st = (hg_state *)calloc(1, sizeof *st);
    if (st) s->states[s->n_states++] = st;
    return st;
}

static void drop_state(hg_shim *s, hg_state *st) {
    for (size_t i = 0; i < s->n_states; i++)
        if (s->states[i] == st) {
            s->states[i] = s->states[--s->n_states];
            break;
        }
    if (st->real && !s->dead) REAL.FreeFMUstate(s->real, &st->real);
    st->magic = STATE_FREED;
    free(st);
}

static int seq_valid(const hg_seq *q) {
    return (unsigned)q->phase <= HG_TERMINATED && (q->refused == 0 || q->refused == 1) && isfinite(q->t0) &&
           isfinite(q->h) && q->h >= 0.0 && q->k >= 0 && (q->h > 0.0 || q->k == 0);
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    BEGIN("fmi2GetFMUstate");
    NOT_NULL(FMUstate, "fmi2GetFMUstate", "the state pointer");
    SEQUENCE("fmi2GetFMUstate", HG_SEQ_GET_FMU_STATE);
    hg_state *st = NULL;
    if (*FMUstate && !(st = own_state(s, "fmi2GetFMUstate", *FMUstate))) return fmi2Error;
    fmi2FMUstate real = NULL;
    fmi2Status status = finish(s, REAL.GetFMUstate(s->real, &real), fmi2Error);
    if (status >= fmi2Error) {
        if (real && !s->dead) REAL.FreeFMUstate(s->real, &real);
        return status;
    }
    if (!st) {
        st = new_state(s);
        if (!st) {
            REAL.FreeFMUstate(s->real, &real);
            shim_log(s, fmi2Error, "fmi2GetFMUstate: out of memory");
            return fmi2Error;
        }
    } else if (st->real) {
        REAL.FreeFMUstate(s->real, &st->real);   /* the state is overwritten: pythonfmu's old one goes */
    }
    st->magic = STATE_MAGIC;
    st->seq = s->seq;
    st->real = real;
    *FMUstate = st;
    return status;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    BEGIN("fmi2SetFMUstate");
    NOT_NULL(FMUstate, "fmi2SetFMUstate", "the state");
    SEQUENCE("fmi2SetFMUstate", HG_SEQ_SET_FMU_STATE);
    hg_state *st = own_state(s, "fmi2SetFMUstate", FMUstate);
    if (!st) return fmi2Error;
    fmi2Status status = finish(s, REAL.SetFMUstate(s->real, st->real), fmi2Error);
    if (status <= fmi2Warning) {
        s->seq = st->seq;
        s->step_refused = 0;
    }
    return status;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    BEGIN("fmi2FreeFMUstate");
    if (!FMUstate || !*FMUstate) return fmi2OK;   /* nothing to free, as in hg_fmi2.c */
    hg_state *st = own_state(s, "fmi2FreeFMUstate", *FMUstate);
    if (!st) return fmi2Error;
    drop_state(s, st);
    *FMUstate = NULL;
    return fmi2OK;
}

/* The size of pythonfmu's serialization of st (0 after logging why it failed). */
static size_t payload_size(hg_shim *s, hg_state *st, fmi2Status *status) {
    size_t n = 0;
    *status = finish(s, REAL.SerializedFMUstateSize(s->real, st->real, &n), fmi2Error);
    return *status <= fmi2Warning ? n : 0;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    BEGIN("fmi2SerializedFMUstateSize");
    NOT_NULL(FMUstate, "fmi2SerializedFMUstateSize", "the state");
    NOT_NULL(size, "fmi2SerializedFMUstateSize", "the size pointer");
    hg_state *st = own_state(s, "fmi2SerializedFMUstateSize", FMUstate);
    if (!st) return fmi2Error;
    fmi2Status status;
    size_t n = payload_size(s, st, &status);
    if (status <= fmi2Warning) *size = HEADER_SIZE + n;
    return status;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    BEGIN("fmi2SerializeFMUstate");
    NOT_NULL(FMUstate, "fmi2SerializeFMUstate", "the state");
    NOT_NULL(serializedState, "fmi2SerializeFMUstate", "the byte array");
    hg_state *st = own_state(s, "fmi2SerializeFMUstate", FMUstate);
    if (!st) return fmi2Error;
    fmi2Status status;
    size_t n = payload_size(s, st, &status);
    if (status > fmi2Warning) return status;
    if (size < HEADER_SIZE + n) {
        shim_log(s, fmi2Error, "fmi2SerializeFMUstate refused: %lu bytes given, the state needs %lu",
                 (unsigned long)size, (unsigned long)(HEADER_SIZE + n));
        return fmi2Error;
    }
    unsigned char *out = (unsigned char *)serializedState;
    fmi2Status status2 = finish(s, REAL.SerializeFMUstate(s->real, st->real, serializedState + HEADER_SIZE, n),
                                fmi2Error);
    if (status2 > fmi2Warning) return status2;
    put_u32(out, SERIAL_MAGIC);
    put_u32(out + 4, SERIAL_VERSION);
    put_u64(out + 8, s->guid_hash);
    put_u32(out + 16, (uint32_t)st->seq.phase);
    put_u32(out + 20, (uint32_t)st->seq.refused);
    put_u64(out + 24, bits_of(st->seq.t0));
    put_u64(out + 32, bits_of(st->seq.h));
    put_u64(out + 40, (uint64_t)(int64_t)st->seq.k);
    put_u64(out + 48, (uint64_t)n);
    put_u64(out + CHECKSUM_AT, checksum(out, out + HEADER_SIZE, n));
    return status > status2 ? status : status2;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    BEGIN("fmi2DeSerializeFMUstate");
    NOT_NULL(serializedState, "fmi2DeSerializeFMUstate", "the byte array");
    NOT_NULL(FMUstate, "fmi2DeSerializeFMUstate", "the state pointer");
    const unsigned char *in = (const unsigned char *)serializedState;
    const char *fn = "fmi2DeSerializeFMUstate";
    if (size < HEADER_SIZE || get_u32(in) != SERIAL_MAGIC || get_u32(in + 4) != SERIAL_VERSION) {
        shim_log(s, fmi2Error, "%s refused: the bytes are not an hgadapt FMU state of this format", fn);
        return fmi2Error;
    }
    if (get_u64(in + 8) != s->guid_hash) {
        shim_log(s, fmi2Error, "%s refused: the state belongs to another FMU (GUID differs from %s)", fn, s->guid);
        return fmi2Error;
    }
    uint64_t n = get_u64(in + 48);
    if (n != size - HEADER_SIZE) {
        shim_log(s, fmi2Error, "%s refused: the state has %lu bytes, its header says %lu", fn, (unsigned long)size,
                 (unsigned long)(HEADER_SIZE + n));
        return fmi2Error;
    }
    if (get_u64(in + CHECKSUM_AT) != checksum(in, in + HEADER_SIZE, (size_t)n)) {
        shim_log(s, fmi2Error, "%s refused: the state is damaged (its checksum does not match)", fn);
        return fmi2Error;
    }
    hg_seq seq;
    uint32_t phase = get_u32(in + 16), refused = get_u32(in + 20);
    seq.phase = phase <= HG_TERMINATED ? (hg_phase)phase : HG_INSTANTIATED;
    seq.refused = (int)(refused & 1u);
    seq.t0 = double_of(get_u64(in + 24));
    seq.h = double_of(get_u64(in + 32));
    int64_t k = (int64_t)get_u64(in + 40);
    seq.k = (long)k;
    if (phase > HG_TERMINATED || refused > 1 || k < 0 || (int64_t)seq.k != k || !seq_valid(&seq)) {
        shim_log(s, fmi2Error, "%s refused: the state is damaged", fn);
        return fmi2Error;
    }
    hg_state *st = NULL;
    if (*FMUstate && !(st = own_state(s, fn, *FMUstate))) return fmi2Error;
    fmi2FMUstate real = NULL;
    fmi2Status status = finish(s, REAL.DeSerializeFMUstate(s->real, serializedState + HEADER_SIZE, (size_t)n, &real),
                               fmi2Error);
    if (status > fmi2Warning) {
        if (real && !s->dead) REAL.FreeFMUstate(s->real, &real);
        return status;
    }
    if (!st) {
        st = new_state(s);
        if (!st) {
            REAL.FreeFMUstate(s->real, &real);
            shim_log(s, fmi2Error, "%s: out of memory", fn);
            return fmi2Error;
        }
    } else if (st->real) {
        REAL.FreeFMUstate(s->real, &st->real);
    }
    st->magic = STATE_MAGIC;
    st->seq = seq;
    st->real = real;
    *FMUstate = st;
    return status;
}
