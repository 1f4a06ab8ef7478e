/*
 * fmu_host: a minimal FMI 2.0 co-simulation host, written for hgadapt's tests.
 *
 * It does what a Modelica- or Simulink-style tool does with a co-simulation
 * FMU, with no Python of its own: dlopen the FMU's shared library, instantiate,
 * set parameters, initialize, step with inputs, read outputs, terminate, free,
 * dlclose, and exit.  A pythonfmu FMU starts its own interpreter inside this
 * process, which is what this host exists to exercise.
 *
 * Usage:
 *   fmu_host DIR IDENTIFIER GUID STEP NSTEPS [options]
 *     DIR          the unzipped FMU (holds binaries/ and resources/)
 *     -p VR=VALUE  set a real parameter before initialization (repeatable)
 *     -i VR=A,W,B  drive real input VR with A*sin(W*t)+B at each communication point
 *     -o VR        print real output VR after every step (repeatable; CSV on stdout)
 *     -r           after the run, fmi2Reset and run again (both runs printed)
 *     -k           keep the library loaded at exit (no dlclose), as many tools do
 *     -L LIBPYTHON dlopen LIBPYTHON with RTLD_GLOBAL first, instead of LD_PRELOAD
 *     -l           instantiate with loggingOn = true (without it only Discard, Error and Fatal
 *                  messages reach the logger, through hgadapt's status shim)
 *     -q           quiet: print only the last row of each run
 *     -t           print the time per step (set inputs + doStep + get outputs) to stderr
 *     -s           after every step, take the FMU's state, serialize it, read it back, set it and
 *                  free both states (the state would be the same: the run must not change); after
 *                  the last step of a run one more state is taken and left to fmi2FreeInstance
 *
 * Exit status: 0 when every call returned fmi2OK (or fmi2Warning), 1 on a
 * failed call, 2 on bad usage or a library that does not load.
 * The FMI types are declared here from the FMI 2.0 standard (section 2.1).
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
typedef void *fmi2ComponentEnvironment;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Boolean;
typedef const char *fmi2String;
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;
typedef void *fmi2FMUstate;
typedef char fmi2Byte;

typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String,
                                   fmi2String, ...);
typedef struct {
    fmi2CallbackLogger logger;
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(fmi2ComponentEnvironment, fmi2Status);
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

typedef fmi2Component (*InstantiateFn)(fmi2String, fmi2Type, fmi2String, fmi2String,
                                       const fmi2CallbackFunctions *, fmi2Boolean, fmi2Boolean);
typedef void (*FreeInstanceFn)(fmi2Component);
typedef fmi2Status (*SetupExperimentFn)(fmi2Component, fmi2Boolean, fmi2Real, fmi2Real,
                                        fmi2Boolean, fmi2Real);
typedef fmi2Status (*ComponentFn)(fmi2Component);
typedef fmi2Status (*RealAccessFn)(fmi2Component, const fmi2ValueReference *, size_t, fmi2Real *);
typedef fmi2Status (*DoStepFn)(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean);
typedef fmi2Status (*StateFn)(fmi2Component, fmi2FMUstate *);           /* Get and Free */
typedef fmi2Status (*SetStateFn)(fmi2Component, fmi2FMUstate);
typedef fmi2Status (*StateSizeFn)(fmi2Component, fmi2FMUstate, size_t *);
typedef fmi2Status (*SerializeFn)(fmi2Component, fmi2FMUstate, fmi2Byte *, size_t);
typedef fmi2Status (*DeSerializeFn)(fmi2Component, const fmi2Byte *, size_t, fmi2FMUstate *);

#define MAXV 64

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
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
        fprintf(stderr, "fmu_host: missing symbol %s\n", name);
        exit(2);
    }
    return f;
}

static int check(fmi2Status s, const char *what) {
    if (s > fmi2Warning) {
        fprintf(stderr, "fmu_host: %s returned status %d\n", what, (int)s);
        return 1;
    }
    return 0;
}

int main(int argc, char **argv) {
    if (argc < 6) {
        fprintf(stderr, "usage: fmu_host DIR IDENTIFIER GUID STEP NSTEPS [-p VR=V] [-i VR=A,W,B] [-o VR] [-r] [-k] [-l] [-q] [-t] [-s] [-L LIBPYTHON]\n");
        return 2;
    }
    const char *dir = argv[1], *ident = argv[2], *guid = argv[3];
    double h = atof(argv[4]);
    long nsteps = atol(argv[5]);
    fmi2ValueReference pvr[MAXV], ivr[MAXV], ovr[MAXV];
    double pval[MAXV], ia[MAXV], iw[MAXV], ib[MAXV];
    int np = 0, ni = 0, no = 0, rerun = 0, keep = 0, logging = 0, quiet = 0, timing = 0, states = 0;
    const char *libpython = NULL;
    for (int k = 6; k < argc; k++) {
        if (!strcmp(argv[k], "-r")) {
            rerun = 1;
        } else if (!strcmp(argv[k], "-k")) {
            keep = 1;
        } else if (!strcmp(argv[k], "-l")) {
            logging = 1;
        } else if (!strcmp(argv[k], "-q")) {
            quiet = 1;
        } else if (!strcmp(argv[k], "-t")) {
            timing = 1;
        } else if (!strcmp(argv[k], "-s")) {
            states = 1;
        } else if (k + 1 < argc && !strcmp(argv[k], "-L")) {
            libpython = argv[++k];
        } else if (k + 1 < argc && !strcmp(argv[k], "-p") && np < MAXV) {
            if (sscanf(argv[++k], "%u=%lf", &pvr[np], &pval[np]) != 2) return 2;
            np++;
        } else if (k + 1 < argc && !strcmp(argv[k], "-i") && ni < MAXV) {
            if (sscanf(argv[++k], "%u=%lf,%lf,%lf", &ivr[ni], &ia[ni], &iw[ni], &ib[ni]) != 4) return 2;
            ni++;
        } else if (k + 1 < argc && !strcmp(argv[k], "-o") && no < MAXV) {
            ovr[no++] = (fmi2ValueReference)strtoul(argv[++k], NULL, 10);
        } else {
            fprintf(stderr, "fmu_host: bad argument %s\n", argv[k]);
            return 2;
        }
    }

    char path[4096], uri[4200];
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", dir, ident);
    snprintf(uri, sizeof uri, "file://%s/resources", dir);
    if (libpython && !dlopen(libpython, RTLD_NOW | RTLD_GLOBAL)) {
        fprintf(stderr, "fmu_host: dlopen of %s failed: %s\n", libpython, dlerror());
        return 2;
    }
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "fmu_host: dlopen failed: %s\n", dlerror());
        return 2;
    }
    InstantiateFn instantiate = (InstantiateFn)sym(lib, "fmi2Instantiate");
    FreeInstanceFn freeInstance = (FreeInstanceFn)sym(lib, "fmi2FreeInstance");
    SetupExperimentFn setup = (SetupExperimentFn)sym(lib, "fmi2SetupExperiment");
    ComponentFn enterInit = (ComponentFn)sym(lib, "fmi2EnterInitializationMode");
    ComponentFn exitInit = (ComponentFn)sym(lib, "fmi2ExitInitializationMode");
    ComponentFn terminate = (ComponentFn)sym(lib, "fmi2Terminate");
    ComponentFn reset = (ComponentFn)sym(lib, "fmi2Reset");
    RealAccessFn setReal = (RealAccessFn)sym(lib, "fmi2SetReal");
    RealAccessFn getReal = (RealAccessFn)sym(lib, "fmi2GetReal");
    DoStepFn doStep = (DoStepFn)sym(lib, "fmi2DoStep");
    StateFn getState = (StateFn)sym(lib, "fmi2GetFMUstate");
    StateFn freeState = (StateFn)sym(lib, "fmi2FreeFMUstate");
    SetStateFn setState = (SetStateFn)sym(lib, "fmi2SetFMUstate");
    StateSizeFn stateSize = (StateSizeFn)sym(lib, "fmi2SerializedFMUstateSize");
    SerializeFn serialize = (SerializeFn)sym(lib, "fmi2SerializeFMUstate");
    DeSerializeFn deserialize = (DeSerializeFn)sym(lib, "fmi2DeSerializeFMUstate");

    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c = instantiate("host", fmi2CoSimulation, guid, uri, &cb, 0, logging);
    if (!c) {
        fprintf(stderr, "fmu_host: fmi2Instantiate returned NULL\n");
        return 1;
    }
    int failed = 0;
    double out[MAXV], in[MAXV];
    for (int run = 0; run <= rerun && !failed; run++) {
        if (run > 0) failed |= check(reset(c), "fmi2Reset");
        failed |= check(setup(c, 0, 0.0, 0.0, 0, 0.0), "fmi2SetupExperiment");
        failed |= check(enterInit(c), "fmi2EnterInitializationMode");
        for (int j = 0; j < np; j++) failed |= check(setReal(c, &pvr[j], 1, &pval[j]), "fmi2SetReal");
        failed |= check(exitInit(c), "fmi2ExitInitializationMode");
        struct timespec t_start, t_end;
        clock_gettime(CLOCK_MONOTONIC, &t_start);
        for (long k = 0; k < nsteps && !failed; k++) {
            double t = k * h; /* integer step count: time never drifts */
            for (int j = 0; j < ni; j++) in[j] = ia[j] * sin(iw[j] * t) + ib[j];
            if (ni) failed |= check(setReal(c, ivr, (size_t)ni, in), "fmi2SetReal");
            failed |= check(doStep(c, t, h, 1), "fmi2DoStep");
            if (states && !failed) {
                fmi2FMUstate s1 = NULL, s2 = NULL;
                size_t n = 0;
                failed |= check(getState(c, &s1), "fmi2GetFMUstate");
                failed |= check(stateSize(c, s1, &n), "fmi2SerializedFMUstateSize");
                fmi2Byte *bytes = (fmi2Byte *)malloc(n ? n : 1);
                if (!bytes) return 2;
                failed |= check(serialize(c, s1, bytes, n), "fmi2SerializeFMUstate");
                failed |= check(deserialize(c, bytes, n, &s2), "fmi2DeSerializeFMUstate");
                failed |= check(getState(c, &s1), "fmi2GetFMUstate (into the state it gave)");
                failed |= check(setState(c, s2), "fmi2SetFMUstate");
                free(bytes);
                failed |= check(freeState(c, &s1), "fmi2FreeFMUstate");
                failed |= check(freeState(c, &s2), "fmi2FreeFMUstate");
                fmi2FMUstate left = NULL;
                if (k + 1 == nsteps) failed |= check(getState(c, &left), "fmi2GetFMUstate (left unfreed)");
            }
            if (no) failed |= check(getReal(c, ovr, (size_t)no, out), "fmi2GetReal");
            if (quiet && k + 1 < nsteps) continue;
            printf("%d,%.17g", run, (k + 1) * h);
            for (int j = 0; j < no; j++) printf(",%.17g", out[j]);
            printf("\n");
        }
        clock_gettime(CLOCK_MONOTONIC, &t_end);
        if (timing && nsteps > 0)
            fprintf(stderr, "fmu_host: %.4f us per step\n",
                    ((t_end.tv_sec - t_start.tv_sec) * 1e9 + (t_end.tv_nsec - t_start.tv_nsec)) / 1e3 / nsteps);
        failed |= check(terminate(c), "fmi2Terminate");
    }
    freeInstance(c);
    if (!keep) dlclose(lib);
    fflush(stdout);
    return failed;
}
