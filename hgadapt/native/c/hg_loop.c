/* hg_loop.c: the stepping loop of hgadapt's co-simulation master (hgadapt/cosim/master.py), in C.
 *
 * The master prepares a loop once (slots, value references, connections, delays, ordering) and
 * hands it here as a program: a list of instructions for step 0 and one for the later steps
 * (the same list unless the ordering is "jacobi-initial-exchange"), the FMI calls they make
 * (function pointers fmpy resolved, the FMU's component, the value references), the delay
 * rings, the recorded slots and the buffers (numpy arrays and ctypes arrays owned by Python).
 * hg_loop_run then steps until something needs Python: a full recording (never, as the master
 * allocates every row of the run), a new block of noise, a log message, a progress/Ctrl-C pause every 4096 steps, a failure, or the end.  The
 * state (k, row, noise position) lives in the hg_loop structure, so a run resumes where it
 * paused.  Each step does, in this order, what the Python loop's generated code does:
 * the instructions, the recording of one row (straight into the fields of the numpy structured
 * array the run's Result will hold), and (unless k is the last step) fmi2DoStep or fmi3DoStep on
 * every FMU; the values and the order of the FMI calls are the same, so the results are the
 * same bit for bit (compiled with -ffp-contract=off: t = t0 + k h and the noise additions are
 * the same IEEE operations as in Python).
 *
 * FMI 2.0 and FMI 3.0 FMUs, per FMU (a loop may mix them), as hgadapt/cosim/fmu.py's prepared
 * calls make them: an FMI 3.0 FMU's calls are fmi3GetFloat64/fmi3SetFloat64 (nValues =
 * nValueReferences: every variable is a scalar), fmi3GetInt32, and fmi3GetBoolean into a buffer
 * of fmi3Booleans (BB, indexed as B) copied into B as 0/1; its step is fmi3DoStep with the
 * FMU's four output cells (Python's FMUInstance.step_outputs, for a look after a refused step).
 * The status is taken as it is returned, as the Python loop takes it (fmi3Status and fmi2Status
 * share the values 0..4): fmi3Discard, with terminateSimulation true or not, is a refused step.
 * earlyReturn is not looked at: the FMUs are instantiated with earlyReturnAllowed false, and the
 * Python loop does not look either.
 *
 * hg_loop_check validates a program before it runs: every slot, ring, call and buffer index
 * within its array, every call with a function, component and value references, of its FMU's
 * FMI version and on its FMU's component, every step with a function and component (FMI 3.0: and its four output cells),
 * every size positive.  hg_loop_run refuses a loop that was not checked.
 */
#define _POSIX_C_SOURCE 199309L   /* clock_gettime */
#include <math.h>
#include <stddef.h>
#include <string.h>
#include <time.h>

#include "fmi2FunctionTypes.h"
#include "hg_fmi3_headers.h"

#if defined(_WIN32)
#define HG_EXPORT __declspec(dllexport)
#else
#define HG_EXPORT __attribute__((visibility("default")))
#endif

/* Instruction codes. */
enum { HG_LOAD = 0, HG_STORE = 1, HG_COPY = 2, HG_NOISE = 3, HG_CALL = 4 };
/* Call kinds. */
enum { HG_GET_REAL = 0, HG_SET_REAL = 1, HG_GET_INTEGER = 2, HG_GET_BOOLEAN = 3,           /* FMI 2.0 */
       HG_GET_FLOAT64 = 4, HG_SET_FLOAT64 = 5, HG_GET_INT32 = 6, HG_GET_BOOLEAN3 = 7 };      /* FMI 3.0 */
/* What hg_loop_run returns. */
enum { HG_DONE = 0, HG_PAUSE = 1, HG_GROW = 2, HG_REFILL = 3, HG_FAIL_CALL = 4, HG_NONFINITE = 5,
       HG_FAIL_STEP = 6, HG_UNCHECKED = -1 };
/* Pause flags (hg_loop.flags). */
#define HG_MESSAGES 1
#define HG_CHUNK 2
#define HG_CHUNK_MASK 4095

typedef struct {
    int code, a, b, c;
} hg_ins;

/* The value references and the Integer buffer are passed to both versions' functions as they are. */
typedef char hg_same_value_reference[sizeof(fmi2ValueReference) == sizeof(fmi3ValueReference) ? 1 : -1];
typedef char hg_same_integer[sizeof(fmi2Integer) == sizeof(fmi3Int32) ? 1 : -1];

typedef union {                   /* the function of a call, by its kind */
    fmi2GetRealTYPE *get_real;
    fmi2SetRealTYPE *set_real;
    fmi2GetIntegerTYPE *get_integer;
    fmi2GetBooleanTYPE *get_boolean;
    fmi3GetFloat64TYPE *get_float64;
    fmi3SetFloat64TYPE *set_float64;
    fmi3GetInt32TYPE *get_int32;
    fmi3GetBooleanTYPE *get_boolean3;
} hg_function;

typedef struct {
    hg_function fn;               /* by kind: fmi2GetReal .. fmi2GetBoolean, fmi3GetFloat64 .. fmi3GetBoolean */
    void *component;
    const fmi2ValueReference *vr;
    long long n;                  /* values */
    int kind, offset, fmu, pad;   /* offset: first slot in V (Real, Float64) or B (Integer, Boolean) */
} hg_call;

typedef union {
    fmi2DoStepTYPE *v2;
    fmi3DoStepTYPE *v3;
} hg_step_function;

typedef struct {                  /* one FMU's step */
    hg_step_function fn;          /* fmi2DoStep (version 2) or fmi3DoStep (version 3) */
    void *component;
    fmi3Boolean *event_handling_needed, *terminate_simulation, *early_return;  /* fmi3DoStep's outputs */
    fmi3Float64 *last_successful_time;
    int version, pad;
} hg_step;

typedef struct {
    int slot, src, offset, len;   /* V[slot] <- R[offset + k % len] <- V[src] */
} hg_ring;

/* A recorded column: what goes to byte ``offset`` of each row (a numpy structured array's field). */
enum { HG_REC_REAL = 0, HG_REC_BOOLEAN = 1, HG_REC_INTEGER = 2, HG_REC_TIME = 3 };
typedef struct {
    int kind, src;                /* REAL: V[src] as a double; BOOLEAN: B[src] != 0 as one byte;
                                     INTEGER: B[src] as a double; TIME: t_k as a double */
    long long offset;
} hg_rec;

typedef struct {
    const hg_ins *body0, *body1;
    const hg_call *calls;
    const hg_ring *rings;
    const hg_step *steps;         /* n_fmus */
    const hg_rec *rec_cols;
    double *V, *R, *NZ, *call_time, *step_time;
    unsigned char *rec;           /* the rows: cap rows of stride bytes */
    int *B, *status_of;
    fmi3Boolean *BB;              /* n_B: what fmi3GetBoolean reads, before it is copied into B */
    const volatile long long *msg_count;
    double t0, h;
    long long k1, cap, nz_len, stride;
    int n_body0, n_body1, n_calls, n_rings, n_fmus, n_V, n_R, n_B, n_rec, n_sigma, timing, pad;
    /* state */
    long long k, i, j, seen;
    int fail_index, fail_status, flags, checked;
} hg_loop;

static int check_body(const hg_loop *L, const hg_ins *body, int n)
{
    int p;
    if (n < 0 || (n > 0 && body == NULL))
        return 0;
    for (p = 0; p < n; p++) {
        const hg_ins *in = &body[p];
        switch (in->code) {
        case HG_LOAD:
        case HG_STORE:
            if (in->a < 0 || in->a >= L->n_rings)
                return 0;
            break;
        case HG_COPY:
            if (in->c < 1 || in->a < 0 || in->b < 0 || in->a > L->n_V - in->c || in->b > L->n_V - in->c)
                return 0;
            break;
        case HG_NOISE:
            if (in->a < 0 || in->a >= L->n_V || in->b < 0 || in->b >= L->n_sigma)
                return 0;
            break;
        case HG_CALL:
            if (in->a < 0 || in->a >= L->n_calls)
                return 0;
            break;
        default:
            return 0;
        }
    }
    return 1;
}

/* 0 when the loop is consistent (and marks it checked), else a positive code naming the first problem. */
HG_EXPORT int hg_loop_check(hg_loop *L)
{
    int c;
    if (L == NULL)
        return 1;
    L->checked = 0;
    if (!(L->h > 0) || !isfinite(L->h) || !isfinite(L->t0) || L->k1 < 0)
        return 2;
    if (L->n_V < 1 || L->V == NULL || L->n_B < 1 || L->B == NULL || L->BB == NULL || L->n_fmus < 1
        || L->steps == NULL || L->status_of == NULL || L->msg_count == NULL)
        return 3;
    if (!check_body(L, L->body0, L->n_body0) || !check_body(L, L->body1, L->n_body1))
        return 4;
    if (L->n_calls < 0 || (L->n_calls > 0 && L->calls == NULL))
        return 5;
    for (c = 0; c < L->n_fmus; c++) {
        const hg_step *st = &L->steps[c];
        if (st->fn.v2 == NULL || st->component == NULL || (st->version != 2 && st->version != 3))
            return 10;
        if (st->version == 3 && (st->event_handling_needed == NULL || st->terminate_simulation == NULL
                                 || st->early_return == NULL || st->last_successful_time == NULL))
            return 10;
    }
    for (c = 0; c < L->n_calls; c++) {
        const hg_call *call = &L->calls[c];
        int real = call->kind == HG_GET_REAL || call->kind == HG_SET_REAL || call->kind == HG_GET_FLOAT64
                   || call->kind == HG_SET_FLOAT64;
        long long size = real ? L->n_V : L->n_B;
        if (call->fn.get_real == NULL || call->component == NULL || call->vr == NULL || call->n < 1)
            return 6;
        if (call->kind < HG_GET_REAL || call->kind > HG_GET_BOOLEAN3 || call->offset < 0
            || call->offset > size - call->n || call->fmu < 0 || call->fmu >= L->n_fmus)
            return 7;
        if ((call->kind >= HG_GET_FLOAT64) != (L->steps[call->fmu].version == 3)
            || call->component != L->steps[call->fmu].component)
            return 7;             /* a call of the other FMI version than its FMU's, or of another FMU */
    }
    if (L->n_rings < 0 || (L->n_rings > 0 && (L->rings == NULL || L->R == NULL)))
        return 8;
    for (c = 0; c < L->n_rings; c++) {
        const hg_ring *r = &L->rings[c];
        if (r->slot < 0 || r->slot >= L->n_V || r->src < 0 || r->src >= L->n_V || r->len < 1 || r->offset < 0
            || r->offset > L->n_R - r->len)
            return 9;
    }
    if (L->n_rec < 0 || (L->n_rec > 0 && L->rec_cols == NULL) || L->stride < 1)
        return 11;
    for (c = 0; c < L->n_rec; c++) {
        const hg_rec *r = &L->rec_cols[c];
        long long size = r->kind == HG_REC_BOOLEAN ? 1 : (long long)sizeof(double);
        if (r->kind < HG_REC_REAL || r->kind > HG_REC_TIME || r->offset < 0 || r->offset > L->stride - size)
            return 12;
        if ((r->kind == HG_REC_REAL && (r->src < 0 || r->src >= L->n_V))
            || ((r->kind == HG_REC_BOOLEAN || r->kind == HG_REC_INTEGER) && (r->src < 0 || r->src >= L->n_B)))
            return 12;
    }
    if (L->n_sigma < 0 || (L->n_sigma > 0 && L->nz_len < L->n_sigma) || L->cap < 0)
        return 13;
    if (L->timing && (L->call_time == NULL || L->step_time == NULL))
        return 14;
    L->checked = 1;
    return 0;
}

static double now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static int call_fmi(hg_loop *L, int c)
{
    const hg_call *call = &L->calls[c];
    size_t n = (size_t)call->n;
    double t = L->timing ? now() : 0.0;
    int r;
    switch (call->kind) {
    case HG_GET_REAL:
        r = (int)call->fn.get_real((fmi2Component)call->component, call->vr, n, L->V + call->offset);
        break;
    case HG_SET_REAL:
        r = (int)call->fn.set_real((fmi2Component)call->component, call->vr, n, L->V + call->offset);
        break;
    case HG_GET_INTEGER:
        r = (int)call->fn.get_integer((fmi2Component)call->component, call->vr, n, L->B + call->offset);
        break;
    case HG_GET_BOOLEAN:
        r = (int)call->fn.get_boolean((fmi2Component)call->component, call->vr, n, L->B + call->offset);
        break;
    case HG_GET_FLOAT64:
        r = (int)call->fn.get_float64((fmi3Instance)call->component, (const fmi3ValueReference *)call->vr, n,
                                      L->V + call->offset, n);
        break;
    case HG_SET_FLOAT64:
        r = (int)call->fn.set_float64((fmi3Instance)call->component, (const fmi3ValueReference *)call->vr, n,
                                      L->V + call->offset, n);
        break;
    case HG_GET_INT32:
        r = (int)call->fn.get_int32((fmi3Instance)call->component, (const fmi3ValueReference *)call->vr, n,
                                    (fmi3Int32 *)(L->B + call->offset), n);
        break;
    default: {                    /* fmi3GetBoolean: into BB, then B as 0/1 (as the Python prepared call copies) */
        size_t q;
        r = (int)call->fn.get_boolean3((fmi3Instance)call->component, (const fmi3ValueReference *)call->vr, n,
                                       L->BB + call->offset, n);
        for (q = 0; q < n; q++)
            L->B[(size_t)call->offset + q] = L->BB[(size_t)call->offset + q] ? 1 : 0;
        break;
    }
    }
    if (L->timing)
        L->call_time[call->fmu] += now() - t;
    return r;
}

/* One step's instructions; HG_DONE (0) when they all went through, else the failure code. */
static int run_body(hg_loop *L, const hg_ins *body, int n, long long k, long long jb)
{
    int p;
    for (p = 0; p < n; p++) {
        const hg_ins *in = &body[p];
        switch (in->code) {
        case HG_LOAD: {
            const hg_ring *r = &L->rings[in->a];
            L->V[r->slot] = L->R[r->offset + (int)(k % r->len)];
            break;
        }
        case HG_STORE: {
            const hg_ring *r = &L->rings[in->a];
            L->R[r->offset + (int)(k % r->len)] = L->V[r->src];
            break;
        }
        case HG_COPY:
            memcpy(L->V + in->a, L->V + in->b, sizeof(double) * (size_t)in->c);
            break;
        case HG_NOISE:
            L->V[in->a] += L->NZ[jb + in->b];
            break;
        default: {
            const hg_call *call = &L->calls[in->a];
            int r = call_fmi(L, in->a);
            if (r > fmi2Warning) {
                L->fail_index = in->a;
                L->fail_status = r;
                return HG_FAIL_CALL;
            }
            if (call->kind == HG_GET_REAL || call->kind == HG_GET_FLOAT64) {
                long long q;
                for (q = 0; q < call->n; q++) {
                    if (!isfinite(L->V[call->offset + q])) {
                        L->fail_index = in->a;
                        L->fail_status = 0;
                        return HG_NONFINITE;
                    }
                }
            }
            break;
        }
        }
    }
    return HG_DONE;
}

/* Step from L->k on, until the run ends, fails or needs Python (see the return codes above). */
HG_EXPORT int hg_loop_run(hg_loop *L)
{
    if (L == NULL || !L->checked)
        return HG_UNCHECKED;
    L->flags = 0;
    for (;;) {
        long long k = L->k, jb = L->j, q;
        double t = L->t0 + (double)k * L->h;
        int s, r;
        if (L->n_sigma > 0 && L->j == L->nz_len)
            return HG_REFILL;
        if (L->i == L->cap || L->rec == NULL)
            return HG_GROW;
        r = k == 0 ? run_body(L, L->body0, L->n_body0, k, jb) : run_body(L, L->body1, L->n_body1, k, jb);
        if (r != HG_DONE)
            return r;
        L->j += L->n_sigma;
        {
            unsigned char *row = L->rec + L->i * L->stride;
            for (q = 0; q < L->n_rec; q++) {
                const hg_rec *c = &L->rec_cols[q];
                double v;
                if (c->kind == HG_REC_BOOLEAN) {
                    row[c->offset] = (unsigned char)(L->B[c->src] != 0);
                    continue;
                }
                v = c->kind == HG_REC_REAL ? L->V[c->src] : c->kind == HG_REC_INTEGER ? (double)L->B[c->src] : t;
                memcpy(row + c->offset, &v, sizeof v);
            }
        }
        L->i++;
        if (k == L->k1)
            return HG_DONE;
        for (s = 0; s < L->n_fmus; s++) {
            const hg_step *st = &L->steps[s];
            double t1 = L->timing ? now() : 0.0;
            if (st->version == 3)
                r = (int)st->fn.v3((fmi3Instance)st->component, t, L->h, fmi3True, st->event_handling_needed,
                                   st->terminate_simulation, st->early_return, st->last_successful_time);
            else
                r = (int)st->fn.v2((fmi2Component)st->component, t, L->h, fmi2True);
            if (L->timing)
                L->step_time[s] += now() - t1;
            if (r) {
                if (r > L->status_of[s])
                    L->status_of[s] = r;
                if (r > fmi2Warning) {
                    L->fail_index = s;
                    L->fail_status = r;
                    return HG_FAIL_STEP;
                }
            }
        }
        L->k = k + 1;
        if (*L->msg_count != L->seen)
            L->flags |= HG_MESSAGES;
        if (!(k & HG_CHUNK_MASK))
            L->flags |= HG_CHUNK;
        if (L->flags)
            return HG_PAUSE;
    }
}

/* The size of hg_loop, for the Python side to check its mirror of the structure. */
HG_EXPORT int hg_loop_size(void)
{
    return (int)sizeof(hg_loop);
}
