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
 */
#define _POSIX_C_SOURCE 199309L
#include <dlfcn.h>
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

static void logger(void *env, const char *name, fmi2Status status, const char *category, const char *message, ...) {
    (void)env;
    va_list args;
    va_start(args, message);
    fprintf(stderr, "[%s] status %d %s: ", name ? name : "?", (int)status, category ? category : "");
    vfprintf(stderr, message, args);
    fputc('\n', stderr);
    va_end(args);
}

static void *sym(void *lib, const char *name) {
    void *f = dlsym(lib, name);
    if (!f) {
        fprintf(stderr, "loop_host: missing symbol %s\n", name);
        exit(2);
    }
    return f;
}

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
    for (int i = 0; i < 3; i++) {
        failed |= bad(all[i]->setup(all[i]->c, 0, 0.0, 0.0, 0, 0.0), "fmi2SetupExperiment");
        failed |= bad(all[i]->enterInit(all[i]->c), "fmi2EnterInitializationMode");
    }
    for (int j = 0; j < npp; j++) failed |= bad(plant.setReal(plant.c, &ppv[j], 1, &ppx[j]), "fmi2SetReal (plant)");
    for (int j = 0; j < ncp; j++) failed |= bad(ctrl.setReal(ctrl.c, &cpv[j], 1, &cpx[j]), "fmi2SetReal (controller)");
    for (int i = 0; i < 3; i++) failed |= bad(all[i]->exitInit(all[i]->c), "fmi2ExitInitializationMode");
    double yr[MAXP], y = 0.0, u = 0.0;
    struct timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (long k = 0; k <= nsteps && !failed; k++) {
        double t = k * h;
        failed |= bad(ref.getReal(ref.c, ryr, (size_t)nryr, yr), "fmi2GetReal (reference)");
        failed |= bad(plant.getReal(plant.c, &py, 1, &y), "fmi2GetReal (plant)");
        failed |= bad(ctrl.setReal(ctrl.c, &cy, 1, &y), "fmi2SetReal (controller y)");
        failed |= bad(ctrl.setReal(ctrl.c, cyr, (size_t)ncyr, yr), "fmi2SetReal (controller yr)");
        failed |= bad(ctrl.getReal(ctrl.c, &cu, 1, &u), "fmi2GetReal (controller)");
        failed |= bad(plant.setReal(plant.c, &pu, 1, &u), "fmi2SetReal (plant u)");
        if (every > 0 && k % every == 0) printf("%.17g,%.17g,%.17g,%.17g\n", t, y, yr[0], u);
        if (k == nsteps) break;
        for (int i = 0; i < 3 && !failed; i++) failed |= bad(all[i]->doStep(all[i]->c, t, h, 1), "fmi2DoStep");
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
