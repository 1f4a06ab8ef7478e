/*
 * loop_host: a closed loop of three FMI 2.0 co-simulation FMUs (controller, plant, reference)
 * in a C process with no Python, written for hgadapt's tests and benchmarks.
 *
 * At each t_k = k h it does what hgadapt's master does (zero computation delay): read the
 * reference outputs and the plant's y (neither depends on an input), set the controller's
 * y and y_r .. y_r^(n), read the controller's u, set the plant's u, then fmi2DoStep all three.
 *
 * Usage:
 *   loop_host STEP NSTEPS EVERY  CDIR CID CGUID  PDIR PID PGUID  RDIR RID RGUID  MAP
 *     MAP: "cy=VR cu=VR cyr=VR,VR,.. py=VR pu=VR ryr=VR,VR,.." as separate arguments, and
 *     optionally "pp=VR:VALUE" (a plant parameter) and "cp=VR:VALUE" (a controller parameter)
 *   Prints "t,y,yr,u" every EVERY steps (CSV on stdout) and the time per loop step on stderr.
 * Exit status: 0 when every call returned fmi2OK or fmi2Warning, 1 on a failed call, 2 on bad usage.
 *
 * Compiled with -DHG_HOST_FMI3 it is the same loop of three FMI 3.0 FMUs (GUID is then the
 * instantiation token; binaries/x86_64-linux; fmi3EnterInitializationMode, fmi3GetFloat64,
 * fmi3SetFloat64, fmi3DoStep with its output arguments, which it checks).  The FMI types are
 * declared here from the standards.
 */
#define _POSIX_C_SOURCE 199309L
#include <dlfcn.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

typedef void *fmi2Component;
typedef unsigned int fmi2ValueReference;
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef void (*fmi2CallbackLogger)(void *, const char *, fmi2Status, const char *, const char *, ...);
typedef struct {
    fmi2CallbackLogger logger;
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(void *, fmi2Status);
    void *componentEnvironment;
} fmi2CallbackFunctions;

#ifdef HG_HOST_FMI3
#include <stdbool.h>
#include <stdint.h>
/* FMI 3.0 (section 2.2): fmi3Status has fmi2Status's numbers (OK .. Fatal); fmi3Boolean is a bool. */
typedef void (*fmi3LogMessageCallback)(void *, fmi2Status, const char *, const char *);
typedef struct {
    void *lib;
    fmi2Component c;
    fmi2Component (*instantiate)(const char *, const char *, const char *, bool, bool, bool, bool, const uint32_t *,
                                 size_t, void *, fmi3LogMessageCallback, void *);
    void (*freeInstance)(fmi2Component);
    fmi2Status (*enterInit)(fmi2Component, bool, double, double, bool, double);
    fmi2Status (*exitInit)(fmi2Component);
    fmi2Status (*terminate)(fmi2Component);
    fmi2Status (*set64)(fmi2Component, const uint32_t *, size_t, const double *, size_t);
    fmi2Status (*get64)(fmi2Component, const uint32_t *, size_t, double *, size_t);
    fmi2Status (*step3)(fmi2Component, double, double, bool, bool *, bool *, bool *, double *);
} fmu;
#define API "fmi3"
#else
typedef struct {
    void *lib;
    fmi2Component c;
    fmi2Component (*instantiate)(const char *, int, const char *, const char *, const fmi2CallbackFunctions *,
                                 int, int);
    void (*freeInstance)(fmi2Component);
    fmi2Status (*setup)(fmi2Component, int, double, double, int, double);
    fmi2Status (*enterInit)(fmi2Component);
    fmi2Status (*exitInit)(fmi2Component);
    fmi2Status (*terminate)(fmi2Component);
    fmi2Status (*setReal)(fmi2Component, const fmi2ValueReference *, size_t, const double *);
    fmi2Status (*getReal)(fmi2Component, const fmi2ValueReference *, size_t, double *);
    fmi2Status (*doStep)(fmi2Component, double, double, int);
} fmu;
#define API "fmi2"
#endif

#ifndef HG_HOST_FMI3
static void logger(void *env, const char *name, fmi2Status status, const char *category, const char *message, ...) {
    (void)env;
    va_list args;
    va_start(args, message);
    fprintf(stderr, "[%s] status %d %s: ", name ? name : "?", (int)status, category ? category : "");
    vfprintf(stderr, message, args);
    fputc('\n', stderr);
    va_end(args);
}
#endif

static void *sym(void *lib, const char *name) {
    void *f = dlsym(lib, name);
    if (!f) {
        fprintf(stderr, "loop_host: missing symbol %s\n", name);
        exit(2);
    }
    return f;
}

#ifdef HG_HOST_FMI3
static void log_message(void *env, fmi2Status status, const char *category, const char *message) {
    fprintf(stderr, "[%s] status %d %s: %s\n", env ? (const char *)env : "?", (int)status, category ? category : "",
            message ? message : "");
}

static int load(fmu *f, const char *dir, const char *ident, const char *token, const char *name) {
    char path[4096], res[4200];
    snprintf(path, sizeof path, "%s/binaries/x86_64-linux/%s.so", dir, ident);
    snprintf(res, sizeof res, "%s/resources/", dir);
    f->lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!f->lib) {
        fprintf(stderr, "loop_host: dlopen failed: %s\n", dlerror());
        return 2;
    }
    *(void **)&f->instantiate = sym(f->lib, "fmi3InstantiateCoSimulation");
    *(void **)&f->freeInstance = sym(f->lib, "fmi3FreeInstance");
    *(void **)&f->enterInit = sym(f->lib, "fmi3EnterInitializationMode");
    *(void **)&f->exitInit = sym(f->lib, "fmi3ExitInitializationMode");
    *(void **)&f->terminate = sym(f->lib, "fmi3Terminate");
    *(void **)&f->set64 = sym(f->lib, "fmi3SetFloat64");
    *(void **)&f->get64 = sym(f->lib, "fmi3GetFloat64");
    *(void **)&f->step3 = sym(f->lib, "fmi3DoStep");
    f->c = f->instantiate(name, token, res, false, false, false, false, NULL, 0, (void *)name, log_message, NULL);
    if (!f->c) {
        fprintf(stderr, "loop_host: fmi3InstantiateCoSimulation of %s returned NULL\n", name);
        return 1;
    }
    return 0;
}

static fmi2Status setup_enter(fmu *f) { return f->enterInit(f->c, false, 0.0, 0.0, false, 0.0); }
static fmi2Status set_real(fmu *f, const fmi2ValueReference *vr, size_t n, const double *v) {
    return f->set64(f->c, vr, n, v, n);
}
static fmi2Status get_real(fmu *f, const fmi2ValueReference *vr, size_t n, double *v) {
    return f->get64(f->c, vr, n, v, n);
}
static fmi2Status do_step(fmu *f, double t, double h) {
    bool event = true, terminate = true, early = true;
    double last = -1.0;
    fmi2Status s = f->step3(f->c, t, h, true, &event, &terminate, &early, &last);
    if (s <= fmi2Warning && (event || terminate || early || fabs(last - (t + h)) > 1e-9 * h)) {
        fprintf(stderr, "loop_host: fmi3DoStep(%.17g, %.17g): event %d, terminate %d, early return %d, "
                "last successful time %.17g\n", t, h, (int)event, (int)terminate, (int)early, last);
        return fmi2Error;
    }
    return s;
}
#else
static fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};

static int load(fmu *f, const char *dir, const char *ident, const char *guid, const char *name) {
    char path[4096], uri[4200];
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", dir, ident);
    snprintf(uri, sizeof uri, "file://%s/resources", dir);
    f->lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!f->lib) {
        fprintf(stderr, "loop_host: dlopen failed: %s\n", dlerror());
        return 2;
    }
    *(void **)&f->instantiate = sym(f->lib, "fmi2Instantiate");
    *(void **)&f->freeInstance = sym(f->lib, "fmi2FreeInstance");
    *(void **)&f->setup = sym(f->lib, "fmi2SetupExperiment");
    *(void **)&f->enterInit = sym(f->lib, "fmi2EnterInitializationMode");
    *(void **)&f->exitInit = sym(f->lib, "fmi2ExitInitializationMode");
    *(void **)&f->terminate = sym(f->lib, "fmi2Terminate");
    *(void **)&f->setReal = sym(f->lib, "fmi2SetReal");
    *(void **)&f->getReal = sym(f->lib, "fmi2GetReal");
    *(void **)&f->doStep = sym(f->lib, "fmi2DoStep");
    f->c = f->instantiate(name, 1, guid, uri, &callbacks, 0, 0);
    if (!f->c) {
        fprintf(stderr, "loop_host: fmi2Instantiate of %s returned NULL\n", name);
        return 1;
    }
    return 0;
}

static fmi2Status setup_enter(fmu *f) {
    fmi2Status s = f->setup(f->c, 0, 0.0, 0.0, 0, 0.0);
    return s > fmi2Warning ? s : f->enterInit(f->c);
}
static fmi2Status set_real(fmu *f, const fmi2ValueReference *vr, size_t n, const double *v) {
    return f->setReal(f->c, vr, n, v);
}
static fmi2Status get_real(fmu *f, const fmi2ValueReference *vr, size_t n, double *v) {
    return f->getReal(f->c, vr, n, v);
}
static fmi2Status do_step(fmu *f, double t, double h) { return f->doStep(f->c, t, h, 1); }
#endif

static int bad(fmi2Status s, const char *what) {
    if (s > fmi2Warning) {
        fprintf(stderr, "loop_host: %s returned status %d\n", what, (int)s);
        return 1;
    }
    return 0;
}

static int parse_list(const char *text, fmi2ValueReference *out, int max) {
    int n = 0;
    const char *p = text;
    while (*p && n < max) {
        out[n++] = (fmi2ValueReference)strtoul(p, (char **)&p, 10);
        if (*p == ',') p++;
        else break;
    }
    return n;
}

#define MAXP 16

int main(int argc, char **argv) {
    if (argc < 13) {
        fprintf(stderr, "usage: loop_host STEP NSTEPS EVERY CDIR CID CGUID PDIR PID PGUID RDIR RID RGUID "
                        "cy=VR cu=VR cyr=VR,.. py=VR pu=VR ryr=VR,.. [pp=VR:V] [cp=VR:V]\n");
        return 2;
    }
    double h = atof(argv[1]);
    long nsteps = atol(argv[2]), every = atol(argv[3]);
    fmi2ValueReference cy = 0, cu = 0, py = 0, pu = 0, cyr[MAXP], ryr[MAXP], ppv[MAXP], cpv[MAXP];
    double ppx[MAXP], cpx[MAXP];
    int ncyr = 0, nryr = 0, npp = 0, ncp = 0;
    for (int k = 13; k < argc; k++) {
        const char *a = argv[k];
        if (!strncmp(a, "cy=", 3)) cy = (fmi2ValueReference)atoi(a + 3);
        else if (!strncmp(a, "cu=", 3)) cu = (fmi2ValueReference)atoi(a + 3);
        else if (!strncmp(a, "py=", 3)) py = (fmi2ValueReference)atoi(a + 3);
        else if (!strncmp(a, "pu=", 3)) pu = (fmi2ValueReference)atoi(a + 3);
        else if (!strncmp(a, "cyr=", 4)) ncyr = parse_list(a + 4, cyr, MAXP);
        else if (!strncmp(a, "ryr=", 4)) nryr = parse_list(a + 4, ryr, MAXP);
        else if (!strncmp(a, "pp=", 3) && npp < MAXP && sscanf(a + 3, "%u:%lf", &ppv[npp], &ppx[npp]) == 2) npp++;
        else if (!strncmp(a, "cp=", 3) && ncp < MAXP && sscanf(a + 3, "%u:%lf", &cpv[ncp], &cpx[ncp]) == 2) ncp++;
        else {
            fprintf(stderr, "loop_host: bad argument %s\n", a);
            return 2;
        }
    }
    if (ncyr != nryr || ncyr == 0) {
        fprintf(stderr, "loop_host: cyr and ryr need the same number of value references\n");
        return 2;
    }
    fmu ctrl, plant, ref;
    int rc = load(&ctrl, argv[4], argv[5], argv[6], "controller");
    if (!rc) rc = load(&plant, argv[7], argv[8], argv[9], "plant");
    if (!rc) rc = load(&ref, argv[10], argv[11], argv[12], "reference");
    if (rc) return rc;
    fmu *all[3] = {&ctrl, &plant, &ref};
    int failed = 0;
    for (int i = 0; i < 3; i++) failed |= bad(setup_enter(all[i]), API "EnterInitializationMode");
    for (int j = 0; j < npp; j++) failed |= bad(set_real(&plant, &ppv[j], 1, &ppx[j]), API "SetReal (plant)");
    for (int j = 0; j < ncp; j++) failed |= bad(set_real(&ctrl, &cpv[j], 1, &cpx[j]), API "SetReal (controller)");
    for (int i = 0; i < 3; i++) failed |= bad(all[i]->exitInit(all[i]->c), API "ExitInitializationMode");
    double yr[MAXP], y = 0.0, u = 0.0;
    struct timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (long k = 0; k <= nsteps && !failed; k++) {
        double t = k * h;
        failed |= bad(get_real(&ref, ryr, (size_t)nryr, yr), API "GetReal (reference)");
        failed |= bad(get_real(&plant, &py, 1, &y), API "GetReal (plant)");
        failed |= bad(set_real(&ctrl, &cy, 1, &y), API "SetReal (controller y)");
        failed |= bad(set_real(&ctrl, cyr, (size_t)ncyr, yr), API "SetReal (controller yr)");
        failed |= bad(get_real(&ctrl, &cu, 1, &u), API "GetReal (controller)");
        failed |= bad(set_real(&plant, &pu, 1, &u), API "SetReal (plant u)");
        if (every > 0 && k % every == 0) printf("%.17g,%.17g,%.17g,%.17g\n", t, y, yr[0], u);
        if (k == nsteps) break;
        for (int i = 0; i < 3 && !failed; i++) failed |= bad(do_step(all[i], t, h), API "DoStep");
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    fprintf(stderr, "loop_host: %.4f us per loop step\n",
            ((t1.tv_sec - t0.tv_sec) * 1e9 + (t1.tv_nsec - t0.tv_nsec)) / 1e3 / (double)(nsteps + 1));
    for (int i = 0; i < 3; i++) {
        all[i]->terminate(all[i]->c);
        all[i]->freeInstance(all[i]->c);
        dlclose(all[i]->lib);
    }
    fflush(stdout);
    return failed;
}
