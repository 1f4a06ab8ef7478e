/* hg_reference_fmu: see hg_reference_fmu.h.  Twin of hgadapt/fmu/reference.py and hgadapt/reference.py. */
#include "hg_reference_fmu.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

#include "hg_fmi2.h"
#include "hg_linalg.h"

#define D (&HG_REFERENCE_DESIGN)
#define HG_PI 3.141592653589793   /* math.pi */
#define HG_MAX_HALF_PERIODS 9007199254740992.0   /* 2^53: beyond, the switching times are lost to rounding */
#define HG_MAX_SWITCHES 60        /* switching times inside one communication step (edges[] below) */

typedef struct {
    int built;                            /* the parameters were accepted (ReferenceSlave.ref is not None) */
    double amplitude, omega, phase, offset, period;
    double c[HG_MAX_N];
    double w[HG_MAX_N];                   /* reference model state */
    int have_disc;
    double Ad[HG_MAX_N][HG_MAX_N], Bd[HG_MAX_N];
    int cached;                           /* out holds the outputs at step count cache_k */
    long cache_k;
    double out[HG_MAX_N + 1];
    char why[HG_MSG];
} reference_model;

size_t hg_model_state_size(void) { return sizeof(reference_model); }

static reference_model *model_of(hg_instance *inst) { return (reference_model *)inst->model; }

int hg_is_hurwitz(int n, const double *coeffs) {
    double rows[HG_MAX_N + 2][HG_MAX_N + 2];
    double c[HG_MAX_N + 1];
    c[0] = 1.0;
    for (int i = 0; i < n; i++) {
        if (!isfinite(coeffs[i])) return 0;
        c[i + 1] = coeffs[i];
    }
    int width = (n + 1 + 1) / 2;              /* len(c[0::2]) */
    memset(rows, 0, sizeof rows);
    for (int j = 0; 2 * j <= n; j++) rows[0][j] = c[2 * j];
    for (int j = 0; 2 * j + 1 <= n; j++) rows[1][j] = c[2 * j + 1];
    for (int r = 2; r <= n; r++) {            /* n - 1 new rows */
        const double *a = rows[r - 2], *b = rows[r - 1];
        if (b[0] <= 0.0) return 0;
        for (int j = 0; j < width - 1; j++) rows[r][j] = (b[0] * a[j + 1] - a[0] * b[j + 1]) / b[0];
        rows[r][width - 1] = 0.0;
    }
    for (int r = 0; r <= n; r++)
        if (!(rows[r][0] > 0.0)) return 0;
    return 1;
}

/* ReferenceSlave._build: NULL and the numbers in md, or why the parameters are refused. */
static const char *build(hg_instance *inst, reference_model *md) {
    static const char *const SIN_NAMES[] = {"amplitude", "omega", "phase", "offset"};
    static const int SIN_ROLES[] = {HG_R_AMPLITUDE, HG_R_OMEGA, HG_R_PHASE, HG_R_OFFSET};
    char b[40], list[240];
    int n = D->n;
    if (D->kind == 2) return NULL;        /* the expression has no parameters */
    if (D->kind == 0) {
        double v[4];
        for (int i = 0; i < 4; i++) {
            v[i] = hg_real(inst, SIN_ROLES[i], 0);
            if (!isfinite(v[i])) {
                snprintf(md->why, sizeof md->why, "%s = %s is refused: it must be finite", SIN_NAMES[i],
                         hg_repr(v[i], b, sizeof b));
                return md->why;
            }
        }
        md->amplitude = v[0];
        md->omega = v[1];
        md->phase = v[2];
        md->offset = v[3];
        return NULL;
    }
    double period = hg_real(inst, HG_R_PERIOD, 0), amp = hg_real(inst, HG_R_AMPLITUDE, 0);
    char b2[40];
    if (!(isfinite(period) && period > 0)) {
        snprintf(md->why, sizeof md->why, "period = %s is refused: it must be finite and > 0", hg_repr(period, b, sizeof b));
        return md->why;
    }
    double half = 0.5 * period;
    if (!(half > 0)) {
        snprintf(md->why, sizeof md->why, "period = %s is refused: half of it rounds to 0", hg_repr(period, b, sizeof b));
        return md->why;
    }
    if (!(fabs(inst->core.t0) / half < HG_MAX_HALF_PERIODS)) {
        snprintf(md->why, sizeof md->why, "period = %s is refused: the start time t = %s is more than 2^53 half-periods "
                 "of the square wave, whose switching times would be lost to rounding", hg_repr(period, b, sizeof b),
                 hg_repr(inst->core.t0, b2, sizeof b2));
        return md->why;
    }
    if (!isfinite(amp)) {
        snprintf(md->why, sizeof md->why, "amplitude = %s is refused: it must be finite", hg_repr(amp, b, sizeof b));
        return md->why;
    }
    for (int i = 0; i < n; i++) md->c[i] = hg_real(inst, HG_R_C, i);
    if (!hg_is_hurwitz(n, md->c)) {
        size_t used = (size_t)snprintf(list, sizeof list, "[");
        for (int i = 0; i < n && used < sizeof list; i++)
            used += (size_t)snprintf(list + used, sizeof list - used, "%s%s", i ? ", " : "", hg_repr(md->c[i], b, sizeof b));
        if (used < sizeof list) snprintf(list + used, sizeof list - used, "]");
        snprintf(md->why, sizeof md->why, "c_1..c_%d = %s are refused: reference model s^n + ... with %s is not Hurwitz",
                 n, list, list);
        return md->why;
    }
    md->amplitude = amp;
    md->period = period;
    return NULL;
}

/* SquareWave.__call__ */
static double command(const reference_model *md, double t) {
    double half = 0.5 * md->period;
    double k = floor(t / half + 1e-12);   /* a whole number below 2^53 (the steps are bounded so) */
    return fmod(k, 2.0) == 0.0 ? md->amplitude : -md->amplitude;
}

/* Sinusoid.output, ReferenceModel.output and ExpressionReference.output */
static void outputs(const reference_model *md, double t, double *out) {
    int n = D->n;
    if (D->kind == 2) {
        D->outputs(t, out);
        return;
    }
    if (D->kind == 0) {
        double s = md->omega * t + md->phase;
        for (int k = 0; k <= n; k++) out[k] = md->amplitude * pow(md->omega, (double)k) * sin(s + 0.5 * HG_PI * k);
        out[0] += md->offset;
        return;
    }
    double acc = md->c[n - 1] * command(md, t);
    for (int i = 0; i < n; i++) acc -= md->c[n - 1 - i] * md->w[i];
    for (int i = 0; i < n; i++) out[i] = md->w[i];
    out[n] = acc;
}

/* ReferenceModel.discrete; 1 if Ad and Bd are finite */
static int discrete(const reference_model *md, double T, double Ad[HG_MAX_N][HG_MAX_N], double *Bd) {
    int n = D->n;
    hg_mat M, E;
    memset(M, 0, sizeof M);
    for (int i = 0; i < n - 1; i++) M[i][i + 1] = T;
    for (int j = 0; j < n; j++) M[n - 1][j] = -md->c[n - 1 - j] * T;
    M[n - 1][n] = md->c[n - 1] * T;
    hg_expm(n + 1, M, E);
    int finite = 1;
    for (int i = 0; i < n; i++) {
        for (int j = 0; j < n; j++) {
            Ad[i][j] = E[i][j];
            if (!isfinite(Ad[i][j])) finite = 0;
        }
        Bd[i] = E[i][n];
        if (!isfinite(Bd[i])) finite = 0;
    }
    return finite;
}

/* ReferenceModel.advance: w (n values) in place */
static void advance(double *w, double Ad[HG_MAX_N][HG_MAX_N], const double *Bd, double r) {
    int n = D->n;
    double next[HG_MAX_N];
    for (int i = 0; i < n; i++) {
        double acc = 0.0;
        for (int j = 0; j < n; j++) acc += Ad[i][j] * w[j];
        next[i] = acc + Bd[i] * r;
    }
    memcpy(w, next, n * sizeof *w);
}

/* ReferenceSlave._step_refusal: NULL if the step h can be taken from t, else why (in md->why) */
static const char *step_refusal(reference_model *md, double t, double h) {
    char b1[40], b2[40], b3[40];
    double half = 0.5 * md->period;
    if (!(h / half <= HG_MAX_SWITCHES)) {
        snprintf(md->why, sizeof md->why, "h = %s spans more than %d switching times of the square-wave command "
                 "(period %s): use a communication step of at most %s", hg_repr(h, b1, sizeof b1), HG_MAX_SWITCHES,
                 hg_repr(md->period, b2, sizeof b2), hg_repr(HG_MAX_SWITCHES * half, b3, sizeof b3));
        return md->why;
    }
    if (!(fabs(t + h) / half < HG_MAX_HALF_PERIODS)) {
        snprintf(md->why, sizeof md->why, "t = %s is more than 2^53 half-periods of the square-wave command (period %s): "
                 "its switching times are lost to rounding", hg_repr(t + h, b1, sizeof b1),
                 hg_repr(md->period, b2, sizeof b2));
        return md->why;
    }
    return NULL;
}

static const char *matrix_refusal(reference_model *md, double h) {
    char b[40];
    snprintf(md->why, sizeof md->why, "h = %s is refused: the reference model's zero-order-hold matrices are not finite "
             "for it; use a shorter communication step", hg_repr(h, b, sizeof b));
    return md->why;
}

void hg_model_init(hg_instance *inst) { model_of(inst)->built = 0; }

const char *hg_model_configure(hg_instance *inst) {
    reference_model *md = model_of(inst);
    const char *why = build(inst, md);
    md->built = why == NULL;
    memset(md->w, 0, sizeof md->w);
    md->have_disc = 0;
    md->cached = 0;
    return why;
}

void hg_model_before_get(hg_instance *inst) { (void)inst; }

/* ReferenceSlave._first_step */
const char *hg_model_first_step(hg_instance *inst, double h) {
    reference_model *md = model_of(inst);
    if (D->kind != 1) return NULL;
    double Ad[HG_MAX_N][HG_MAX_N], Bd[HG_MAX_N];
    const char *why = step_refusal(md, hg_time(inst), h);
    if (why) return why;
    return discrete(md, h, Ad, Bd) ? NULL : matrix_refusal(md, h);
}

/* ReferenceSlave._step: everything computed first, committed only when the whole step is */
int hg_model_step(hg_instance *inst) {
    reference_model *md = model_of(inst);
    if (D->kind != 1) {
        md->cached = 0;
        return 1;
    }
    double t = hg_time(inst), h = inst->core.h, t1 = t + h;
    const char *why = step_refusal(md, t, h);
    if (why) {
        hg_log(inst, fmi2Error, "doStep refused: %s", why);
        return 0;
    }
    double first_Ad[HG_MAX_N][HG_MAX_N] = {{0}}, first_Bd[HG_MAX_N] = {0}, w[HG_MAX_N];
    double (*Ad0)[HG_MAX_N] = md->Ad, *Bd0 = md->Bd;   /* the step's matrices, made at the first step */
    if (!md->have_disc) {
        if (!discrete(md, h, first_Ad, first_Bd)) {
            hg_log(inst, fmi2Error, "doStep refused: %s", matrix_refusal(md, h));
            return 0;
        }
        Ad0 = first_Ad;
        Bd0 = first_Bd;
    }
    memcpy(w, md->w, sizeof w);
    /* breakpoints(t, t + h): the switching times inside the step (at most HG_MAX_SWITCHES + 1) */
    double half = 0.5 * md->period, edges[HG_MAX_SWITCHES + 4];
    int ne = 0;
    edges[ne++] = t;
    for (double k = floor(t / half) + 1; k * half < t1 && ne < HG_MAX_SWITCHES + 2; k++)
        edges[ne++] = k * half;
    edges[ne++] = t1;
    if (ne == 2) {
        advance(w, Ad0, Bd0, command(md, t + 0.5 * h));
    } else {
        for (int i = 0; i + 1 < ne; i++) {
            double a = edges[i], b = edges[i + 1];
            if (!(b > a)) continue;
            double Ad[HG_MAX_N][HG_MAX_N], Bd[HG_MAX_N];
            if (!discrete(md, b - a, Ad, Bd)) {
                hg_log(inst, fmi2Error, "doStep refused: %s", matrix_refusal(md, b - a));
                return 0;
            }
            advance(w, Ad, Bd, command(md, 0.5 * (a + b)));
        }
    }
    if (!md->have_disc) {
        memcpy(md->Ad, first_Ad, sizeof first_Ad);
        memcpy(md->Bd, first_Bd, sizeof first_Bd);
        md->have_disc = 1;
    }
    memcpy(md->w, w, sizeof w);
    md->cached = 0;
    return 1;
}

double hg_model_get_real(hg_instance *inst, const hg_variable *var) {
    reference_model *md = model_of(inst);
    double out[HG_MAX_N + 1];
    if (inst->core.phase != HG_STEPPING || !md->built) {
        /* before the run (or when refused): the initial outputs for the parameters as they stand */
        reference_model probe;
        memset(&probe, 0, sizeof probe);
        if (build(inst, &probe)) return NAN;
        outputs(&probe, inst->core.t0, out);
        return out[var->index];
    }
    if (!md->cached || md->cache_k != inst->core.k) {   /* all n + 1 outputs once per communication point */
        outputs(md, hg_time(inst), md->out);
        md->cache_k = inst->core.k;
        md->cached = 1;
    }
    return md->out[var->index];
}

int hg_model_get_int(hg_instance *inst, const hg_variable *var) {
    (void)inst;
    (void)var;
    return 0;
}

/* ------------------------------------------------------------ state checks */

static int all_zero(const void *p, size_t size) {
    const unsigned char *b = (const unsigned char *)p;
    for (size_t i = 0; i < size; i++)
        if (b[i]) return 0;
    return 1;
}

static int same(const void *a, const void *b, size_t size) { return memcmp(a, b, size) == 0; }

const char *hg_model_check_state(hg_instance *probe, char *msg, size_t size) {
    reference_model *md = model_of(probe);
    const hg_core *core = &probe->core;
    int n = D->n;
    if (core->phase == HG_INITIALIZATION) {
        if (!all_zero(md, sizeof *md)) {
            snprintf(msg, size, "its reference generator was set up before initialization ended");
            return msg;
        }
        return NULL;
    }
    /* the numbers: the ones its parameters give */
    reference_model fresh;
    memset(&fresh, 0, sizeof fresh);
    const char *why = build(probe, &fresh);
    if (md->built != !core->refused || (core->refused && (!why || strcmp(why, core->refused_msg) != 0)) ||
        (!core->refused && why)) {
        snprintf(msg, size, "its reference generator does not match its parameters (%s)",
                 why ? why : "they are accepted");
        return msg;
    }
    if (!same(&fresh.amplitude, &md->amplitude, sizeof fresh.amplitude) || !same(&fresh.omega, &md->omega, sizeof fresh.omega) ||
        !same(&fresh.phase, &md->phase, sizeof fresh.phase) || !same(&fresh.offset, &md->offset, sizeof fresh.offset) ||
        !same(&fresh.period, &md->period, sizeof fresh.period) || !same(fresh.c, md->c, sizeof fresh.c) ||
        !hg_terminated_string(md->why, sizeof md->why)) {
        snprintf(msg, size, "its reference generator's numbers are not the ones its parameters give");
        return msg;
    }
    static const double zero_m[HG_MAX_N][HG_MAX_N];
    static const double zero_v[HG_MAX_N + 1];
    int stepped = core->k > 0;
    if (core->refused || D->kind != 1) {
        if (!same(md->w, zero_v, sizeof md->w) || md->have_disc || !same(md->Ad, zero_m, sizeof md->Ad) ||
            !same(md->Bd, zero_v, sizeof md->Bd)) {
            snprintf(msg, size, "its reference generator has a state it cannot have");
            return msg;
        }
    } else {
        double Ad[HG_MAX_N][HG_MAX_N] = {{0}}, Bd[HG_MAX_N] = {0};
        if (md->have_disc != stepped || !hg_finite(md->w, n) || !hg_zero_after(md->w, n, HG_MAX_N) ||
            !(fabs(hg_time(probe)) / (0.5 * md->period) < HG_MAX_HALF_PERIODS) ||
            (core->h > 0 && step_refusal(&fresh, core->t0, core->h) != NULL)) {
            snprintf(msg, size, "its reference model's state or step is not one of this run");
            return msg;
        }
        if (stepped) discrete(md, core->h, Ad, Bd);
        if (!same(md->Ad, Ad, sizeof Ad) || !same(md->Bd, Bd, sizeof Bd)) {
            snprintf(msg, size, "its reference model's step matrices are not the ones of its step size");
            return msg;
        }
    }
    if ((md->cached != 0 && md->cached != 1) || md->cache_k < 0 || md->cache_k > core->k ||
        (md->cached && (core->refused || md->cache_k != core->k))) {
        snprintf(msg, size, "its cached outputs are not this step's");
        return msg;
    }
    if (md->cached) {
        double out[HG_MAX_N + 1] = {0};
        outputs(md, hg_time(probe), out);
        if (!same(out, md->out, sizeof out)) {
            snprintf(msg, size, "its cached outputs are not the ones of its state");
            return msg;
        }
    }
    return NULL;
}
