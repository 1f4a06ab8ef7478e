/*
 * hg_fmi2: the FMI 2.0 co-simulation plumbing shared by hgadapt's native FMUs.
 *
 * Written once, for every native FMU, as hgadapt/fmu/slave.py is for the Python ones:
 * - every function checks its instance pointer, its arguments and the calling sequence
 *   (FMI 2.0 section 4.2.4) and answers a bad call with fmi2Error and a logged message
 *   that names the function and the reason; the instance stays as it was;
 * - errors are passed to the host's logger whatever loggingOn says; warnings and
 *   information only with loggingOn;
 * - time is t_start + k h (an integer step count), the step size is fixed by the first
 *   fmi2DoStep, and a communication point that does not continue the last is refused;
 * - parameters (variability fixed) are set before fmi2ExitInitializationMode only;
 *   setting an output or an unknown value reference is refused;
 * - the FMU state is one block of plain data (no pointers), tagged with the FMU's GUID
 *   and a format version and closed by a checksum over all of it; before anything is
 *   copied in, every field is checked against the FMU's own design (hg_model_check_state),
 *   so a foreign, damaged or edited state is refused whole and the FMU stays as it was;
 *   an instance takes back only the FMUstate pointers it handed out itself;
 * - a refused fmi2DoStep returns fmi2Discard and leaves the FMU as it was; every refusal
 *   would recur on an identical retry, so fmi2GetBooleanStatus(fmi2Terminated) is then
 *   fmi2True (a master such as fmpy ends the run instead of retrying forever).
 *
 * A model (hg_controller_fmu.c, ...) implements the hg_model_* functions below; the
 * generated hg_generated.c supplies the variables (hg_design.h).
 */
#ifndef HG_FMI2_H
#define HG_FMI2_H

#include <limits.h>
#include <stddef.h>

#include "fmi2Functions.h"
#ifdef HG_FMI3
#include "hg_fmi3_headers.h"
#endif
#include "hg_design.h"
#include "hg_fmi2_rules.h"   /* hg_phase, the calling sequence, the instantiate checks (shared with hg_pyshim.c) */

/* The FMI 2.0 functions of hg_fmi2.c.  In an FMI 2.0 FMU they are the FMU's own.  In an FMI 3.0 FMU
 * hg_fmi3.c defines HG_FMI3 and includes hg_fmi2.c: the same functions, under the hidden names
 * hg_engine_fmi2*, do the work behind its fmi3* functions (with the same checks, statuses and
 * messages, these naming the FMI 3.0 functions: HG_API in hg_fmi2_rules.h). */
#ifdef HG_FMI3
#define HG_FN(name) hg_engine_##name
#else
#define HG_FN(name) name
#endif

#define HG_MAX_VARS 160
#define HG_MAX_STRINGS 4
#define HG_MAX_ROLES 48
#define HG_MSG 640

/* The largest step count of a run: t_start + k h stays exact in k, and k + 1 never overflows. */
#if LONG_MAX >= 9007199254740992L
#define HG_MAX_STEPS 9007199254740992L    /* 2^53 */
#else
#define HG_MAX_STEPS 2147483646L          /* a 32-bit long (Windows) */
#endif

/* The values of the parameters and inputs (by the variable's position in HG_VARIABLES). */
typedef struct {
    double real[HG_MAX_VARS];
    int integer[HG_MAX_VARS];             /* Integer and Boolean */
    char string[HG_MAX_STRINGS][HG_MAX_STRING];
} hg_values;

/* The part of an instance that fmi2GetFMUstate saves: plain data only. */
typedef struct {
    hg_phase phase;
    double t0, h;                         /* h = 0 until the first fmi2DoStep */
    long k;                               /* communication steps done */
    int refused;                          /* the parameters were refused at fmi2ExitInitializationMode */
    char refused_msg[HG_MSG];
    int inputs_dirty;                     /* an input was set since the last sample */
    int params_dirty;                     /* a parameter was set since the last configuration */
    hg_values values;
} hg_core;

typedef struct hg_instance {
    fmi2CallbackFunctions cb;
    char name[128];
    int logging_on;
    int slot[HG_MAX_ROLES][HG_MAX_P + 1]; /* (role, index) -> position in HG_VARIABLES, -1 if none */
    int string_slot[HG_MAX_VARS];         /* position -> string pool entry */
    int position[HG_MAX_VARS];            /* value reference -> position, -1 if none (vr < HG_MAX_VARS) */
    hg_core core;
    void *model;                          /* hg_model_state_size() bytes of plain data */
    /* not part of the FMU state */
    int step_refused;                     /* the last fmi2DoStep was refused (fmi2Terminated) */
    int warned;                           /* a Warning was logged during the current call (it returns fmi2Warning) */
    void *scratch;                        /* hg_model_state_size() bytes: a copy being checked or kept */
    hg_core saved_core;                   /* the core kept over a first fmi2DoStep */
    void **states;                        /* the FMUstates this instance handed out and not yet freed */
    size_t n_states, cap_states;
} hg_instance;

/* Logging: errors always reach the host's logger, other statuses only with loggingOn. */
void hg_log(hg_instance *inst, fmi2Status status, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 3, 4)))
#endif
    ;

/* A double as Python's repr() writes it (shortest round trip; "1.0", "inf", "nan"). */
const char *hg_repr(double v, char *buf, size_t size);

/* The value of a parameter or input by its model role and index. */
double hg_real(const hg_instance *inst, int role, int index);
int hg_int(const hg_instance *inst, int role, int index);
const char *hg_string(const hg_instance *inst, int role, int index);
int hg_has(const hg_instance *inst, int role, int index);
double hg_time(const hg_instance *inst);  /* t_start + k h */

/* For the state checks: every one of `count` values finite; `count`..`max` - 1 zero (bit for bit). */
int hg_finite(const double *v, int count);
int hg_zero_after(const double *v, int count, int max);
/* a NUL among the `size` bytes of s */
int hg_terminated_string(const char *s, size_t size);

/* What a model implements. */
size_t hg_model_state_size(void);
/* After the values took their start values (instantiate, reset): initial outputs. */
void hg_model_init(hg_instance *inst);
/* At fmi2ExitInitializationMode: NULL, or why the parameters are refused (copied by the caller). */
const char *hg_model_configure(hg_instance *inst);
/* Before outputs are read: bring them up to date with the inputs set so far. */
void hg_model_before_get(hg_instance *inst);
/* At the first fmi2DoStep: NULL to accept the step h, or why it is refused. */
const char *hg_model_first_step(hg_instance *inst, double h);
/* One communication step from t_start + k h; 1, or 0 when refused (the model logged why,
 * and changed nothing but what reading the outputs would have changed). */
int hg_model_step(hg_instance *inst);
/* Whether a state is one this FMU can be in.  `probe` is a copy of the instance whose core and
 * model are the state's (the model a scratch copy: the check may write into it, never log).
 * The core's own fields are already checked.  NULL, or why not (written into msg). */
const char *hg_model_check_state(hg_instance *probe, char *msg, size_t size);
double hg_model_get_real(hg_instance *inst, const hg_variable *var);
int hg_model_get_int(hg_instance *inst, const hg_variable *var);   /* Integer and Boolean outputs */

#endif
