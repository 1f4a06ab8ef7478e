/* hg_controller_fmu: see hg_controller_fmu.h.  Twin of hgadapt/fmu/controller.py. */
#include "hg_controller_fmu.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

#include "hg_controller.h"
#include "hg_fmi2.h"

#define D (&HG_CONTROLLER_DESIGN)

static const char *const METHODS[] = {"forward_euler", "backward_euler", "bilinear", "zoh"};

typedef struct {
    int configured;                       /* a controller exists (ctrl is not None) */
    hg_ctrl_config cfg;
    hg_ctrl_state st;
    long N;                               /* communication steps per sampling period */
    long sampled_at;                      /* step count of the last sample, -1: none */
    int warned;                           /* a run of refused samples was reported */
    double theta_out[HG_MAX_P], u_state_out;
    double out_e_hat[HG_MAX_N], out_v;
    int out_vs, out_ps, out_pr, out_mi;
    long out_invalid;
    char why[HG_MSG];                     /* the last refusal's text */
} ctrl_model;

size_t hg_model_state_size(void) { return sizeof(ctrl_model); }

static ctrl_model *model_of(hg_instance *inst) { return (ctrl_model *)inst->model; }

/* Python's repr of a list of floats: "[0.0, 1.5]". */
static const char *list_repr(const double *v, int count, char *buf, size_t size) {
    size_t used = 0;
    char one[40];
    used += (size_t)snprintf(buf, size, "[");
    for (int i = 0; i < count && used < size; i++)
        used += (size_t)snprintf(buf + used, size - used, "%s%s", i ? ", " : "", hg_repr(v[i], one, sizeof one));
    if (used < size) snprintf(buf + used, size - used, "]");
    return buf;
}

/* check_positive: NULL, or the refusal of `name`. */
static const char *check_positive(ctrl_model *md, const char *name, double v) {
    char b[40];
    if (isfinite(v) && v > 0) return NULL;
    snprintf(md->why, sizeof md->why, "%s = %s is refused: it must be finite and > 0", name, hg_repr(v, b, sizeof b));
    return md->why;
}

static int method_index(const char *name) {
    for (int i = 0; i < 4; i++)
        if (strcmp(name, METHODS[i]) == 0) return i;
    return -1;
}

/* ControllerSlave._make_controller: NULL and cfg filled, or why the parameters are refused. */
static const char *make_controller(hg_instance *inst, double T, hg_ctrl_config *cfg) {
    ctrl_model *md = model_of(inst);
    int n = D->n, p = D->p;
    char b[HG_MSG / 2], b2[40];
    const char *method = hg_string(inst, HG_C_OBSERVER_METHOD, 0);
    int mi = method_index(method);
    if (mi < 0) {
        snprintf(md->why, sizeof md->why, "observer_method = '%s' is refused: choose one of "
                 "forward_euler, backward_euler, bilinear, zoh", method);
        return md->why;
    }
    double ts = hg_real(inst, HG_C_SAMPLING_PERIOD, 0);
    if (!(isfinite(ts) && ts >= 0.0)) {
        snprintf(md->why, sizeof md->why, "sampling_period = %s is refused: it must be >= 0 (0: every step)",
                 hg_repr(ts, b2, sizeof b2));
        return md->why;
    }
    double e0[HG_MAX_N], S_i[HG_MAX_P], gam[HG_MAX_P], th0[HG_MAX_P], q0[HG_MAX_N];
    int adapt[HG_MAX_P];
    int e0_finite = 1;
    for (int i = 0; i < n; i++) {
        e0[i] = hg_real(inst, HG_C_E_HAT0, i);
        if (!isfinite(e0[i])) e0_finite = 0;
    }
    if (!e0_finite) {
        snprintf(md->why, sizeof md->why, "e_hat0 = %s is refused: the initial estimate must be finite",
                 list_repr(e0, n, b, sizeof b));
        return md->why;
    }
    /* DesignData's checks, in its order */
    double S = hg_real(inst, HG_C_S, 0);
    if (check_positive(md, "S", S)) return md->why;
    for (int i = 0; i < p; i++) {
        char name[32];
        snprintf(name, sizeof name, "S_%d", i + 1);
        S_i[i] = hg_real(inst, HG_C_S_I, i);
        if (check_positive(md, name, S_i[i])) return md->why;
    }
    for (int i = 0; i < p; i++) {
        char name[32];
        snprintf(name, sizeof name, "gamma_%d", i + 1);
        gam[i] = hg_real(inst, HG_C_GAMMA, i);
        if (check_positive(md, name, gam[i])) return md->why;
    }
    {   /* Cholesky: Gamma (the design's, with this diagonal) positive definite */
        double L[HG_MAX_P][HG_MAX_P];
        for (int i = 0; i < p; i++)
            for (int j = 0; j <= i; j++) {
                double acc = (i == j) ? gam[i] : D->Gamma[i][j];
                for (int k = 0; k < j; k++) acc -= L[i][k] * L[j][k];
                if (i == j) {
                    if (acc <= 0.0) {
                        snprintf(md->why, sizeof md->why, "Gamma is not positive definite (adaptation gain "
                                 "gamma_%d = %s); every adaptation gain must be > 0", i + 1, hg_repr(gam[i], b2, sizeof b2));
                        return md->why;
                    }
                    L[i][i] = sqrt(acc);
                } else {
                    L[i][j] = acc / L[j][j];
                }
            }
    }
    double eps = hg_real(inst, HG_C_EPSILON, 0);
    if (check_positive(md, "epsilon", eps)) return md->why;
    int th_finite = 1, inside = 1;
    double r2 = 0.0;
    for (int i = 0; i < p; i++) {
        adapt[i] = hg_int(inst, HG_C_ADAPT, i) != 0;
        th0[i] = hg_real(inst, HG_C_THETA_HAT0, i);
        if (!isfinite(th0[i])) th_finite = 0;
        double tol = 1e-12;
        if (!D->omega_ball && !(D->lower[i] - tol <= th0[i] && th0[i] <= D->upper[i] + tol)) inside = 0;
        r2 += th0[i] * th0[i];
    }
    if (!th_finite) {
        snprintf(md->why, sizeof md->why, "theta_hat0 must be finite, got %s", list_repr(th0, p, b, sizeof b));
        return md->why;
    }
    if (D->omega_ball && !(r2 <= D->ball_k + 0.0 + 1e-12)) inside = 0;
    if (!inside) {
        snprintf(md->why, sizeof md->why, "theta_hat0 = %s is refused: it lies outside Omega %s; start the estimate "
                 "inside Omega", list_repr(th0, p, b, sizeof b), D->omega_text);
        return md->why;
    }
    for (int i = 0; i < n; i++) q0[i] = e0[i] * pow(eps, (double)i);
    if (!(isfinite(T) && T > 0)) {
        snprintf(md->why, sizeof md->why, "sampling period T must be positive, got %s", hg_repr(T, b2, sizeof b2));
        return md->why;
    }
    if (hg_ctrl_configure(cfg, D, T, (hg_method)mi, hg_int(inst, HG_C_STATE_FEEDBACK, 0) != 0, eps, S, S_i, gam,
                          adapt, th0, q0)) {
        snprintf(md->why, sizeof md->why, "the observer's step matrices are singular for T = %s, epsilon = %s",
                 hg_repr(T, b2, sizeof b2), hg_repr(eps, b, sizeof b));
        return md->why;
    }
    return NULL;
}

/* ControllerSlave._period */
static double period(hg_instance *inst) {
    double ts = hg_real(inst, HG_C_SAMPLING_PERIOD, 0);
    if (ts > 0) return ts;
    return inst->core.h > 0 ? inst->core.h : HG_DEFAULT_STEP;
}

static void show_state(ctrl_model *md) {
    for (int i = 0; i < md->cfg.p; i++) md->theta_out[i] = md->st.theta_hat[i];
    md->u_state_out = md->cfg.m ? md->st.z[0] : 0.0;
}

/* ControllerSlave._reconfigure: NULL, or why it failed (the controller is then gone). */
static const char *reconfigure(hg_instance *inst) {
    ctrl_model *md = model_of(inst);
    hg_ctrl_config cfg;
    const char *why = make_controller(inst, period(inst), &cfg);
    if (why) {
        md->configured = 0;
        return why;
    }
    md->cfg = cfg;
    hg_ctrl_reset(&md->cfg, &md->st);
    md->configured = 1;
    inst->core.params_dirty = 0;
    show_state(md);
    for (int i = 0; i < D->n; i++) md->out_e_hat[i] = md->st.e_hat[i];
    md->out_v = md->st.v;
    md->out_vs = md->out_ps = md->out_pr = md->out_mi = 0;
    md->out_invalid = 0;
    md->sampled_at = -1;
    inst->core.inputs_dirty = 1;
    return NULL;
}

void hg_model_init(hg_instance *inst) {
    ctrl_model *md = model_of(inst);
    md->configured = 0;
    md->N = 1;
    md->sampled_at = -1;
    md->warned = 0;
    for (int i = 0; i < D->p; i++) md->theta_out[i] = D->theta_hat0[i];
    md->u_state_out = 0.0;
    for (int i = 0; i < D->n; i++) md->out_e_hat[i] = 0.0;
    md->out_v = 0.0;
}

/* forward Euler beyond its limit r*: NULL, or the refusal (a warning when allowed) */
static const char *check_forward_euler(hg_instance *inst) {
    ctrl_model *md = model_of(inst);
    double ratio = md->cfg.T / md->cfg.epsilon, lim = D->forward_euler_limit;
    if (md->cfg.method != HG_FORWARD_EULER || !(lim > 0) || ratio < lim) return NULL;
    if (hg_int(inst, HG_C_ALLOW_UNSTABLE_OBSERVER, 0)) {
        hg_log(inst, fmi2Warning, "forward-Euler observer unstable: T/epsilon = %.4g >= %.4g; shorten the sampling "
               "period, raise epsilon or choose backward_euler, bilinear or zoh", ratio, lim);
        return NULL;
    }
    snprintf(md->why, sizeof md->why, "forward-Euler observer unstable: T/epsilon = %.4g >= r* = %.4g "
             "(T = %.6g s, epsilon = %.6g s): use a smaller step or sampling_period (T < %.4g s), raise epsilon "
             "above %.4g s, or set observer_method to backward_euler or bilinear; allow_unstable_observer = true "
             "runs it anyway", ratio, lim, md->cfg.T, md->cfg.epsilon, lim * md->cfg.epsilon, md->cfg.T / lim);
    return md->why;
}

const char *hg_model_configure(hg_instance *inst) { return reconfigure(inst); }

static double u_out(ctrl_model *md) { return md->cfg.m ? md->u_state_out : md->out_v; }

/* ControllerSlave._sample */
static void take_sample(hg_instance *inst) {
    ctrl_model *md = model_of(inst);
    int n = D->n;
    double yR[HG_MAX_N + 1], x[HG_MAX_N];
    double y = hg_real(inst, HG_C_Y, 0);
    for (int k = 0; k <= n; k++) yR[k] = hg_real(inst, HG_C_YR, k);
    x[0] = y;
    for (int k = 1; k < n; k++) x[k] = hg_real(inst, HG_C_YD, k);
    hg_ctrl_sample(D, &md->cfg, &md->st, y, yR, x);
    for (int i = 0; i < n; i++) md->out_e_hat[i] = md->st.e_hat[i];
    md->out_v = md->st.v;
    md->out_vs = md->st.v_saturated;
    md->out_ps = md->st.phi_saturated;
    md->out_pr = md->st.projecting;
    md->out_mi = md->st.measurement_invalid;
    md->out_invalid = hg_ctrl_invalid_samples(&md->st);
    md->sampled_at = inst->core.k;
    inst->core.inputs_dirty = 0;
    char b1[40], b2[40], b3[40], ref[HG_MSG / 2];
    if (md->st.measurement_invalid && !md->warned) {
        md->warned = 1;
        hg_log(inst, fmi2Warning, "t = %.9g: sample refused: a non-finite input or control-law value (y = %s, "
               "reference %s); holding u = %.6g, v = %.6g", hg_time(inst), hg_repr(y, b1, sizeof b1),
               list_repr(yR, n + 1, ref, sizeof ref), u_out(md), md->st.v);
    } else if (md->warned && !md->st.measurement_invalid) {
        md->warned = 0;
        hg_log(inst, fmi2Warning, "t = %.9g: samples accepted again after %ld refused samples in all",
               hg_time(inst), md->out_invalid);
    }
    (void)b2;
    (void)b3;
}

void hg_model_before_get(hg_instance *inst) {
    ctrl_model *md = model_of(inst);
    if (inst->core.phase == HG_INITIALIZATION) {
        if (inst->core.params_dirty && reconfigure(inst)) return;
        if (md->configured && inst->core.inputs_dirty) take_sample(inst);
    } else if (inst->core.phase == HG_STEPPING && !inst->core.refused && inst->core.inputs_dirty) {
        if (inst->core.k % md->N == 0) take_sample(inst);
    }
}

/* ControllerSlave._first_step */
const char *hg_model_first_step(hg_instance *inst, double h) {
    ctrl_model *md = model_of(inst);
    char b1[40], b2[40];
    double ts = hg_real(inst, HG_C_SAMPLING_PERIOD, 0);
    if (ts > 0) {
        long N = (long)floor(ts / h + 0.5);
        if (N < 1 || fabs((double)N * h - ts) > 1e-9 * ts) {
            snprintf(md->why, sizeof md->why, "sampling_period = %s is not a whole multiple of the communication "
                     "step h = %s: use h = sampling_period / N for a whole N >= 1, or sampling_period = 0",
                     hg_repr(ts, b1, sizeof b1), hg_repr(h, b2, sizeof b2));
            return md->why;
        }
        md->N = N;
        return check_forward_euler(inst);
    }
    md->N = 1;
    if (md->cfg.T != h) {
        /* The period was provisional (the default step) until now; nothing was committed yet. */
        long saved = md->sampled_at;
        hg_ctrl_config cfg;
        const char *why = make_controller(inst, h, &cfg);
        if (why) return why;
        md->cfg = cfg;
        hg_ctrl_reset(&md->cfg, &md->st);
        if (saved >= 0) take_sample(inst);
    }
    return check_forward_euler(inst);
}

/* ControllerSlave._step */
int hg_model_step(hg_instance *inst) {
    ctrl_model *md = model_of(inst);
    long k = inst->core.k;
    if (k % md->N == 0) {
        if (md->sampled_at != k || inst->core.inputs_dirty) take_sample(inst);
        hg_ctrl_advance(D, &md->cfg, &md->st);
    }
    if ((k + 1) % md->N == 0) show_state(md);
    inst->core.inputs_dirty = 0;
    return 1;
}

double hg_model_get_real(hg_instance *inst, const hg_variable *var) {
    ctrl_model *md = model_of(inst);
    switch (var->role) {
    case HG_C_U: return u_out(md);
    case HG_C_V: return md->out_v;
    case HG_C_THETA_HAT: return md->theta_out[var->index];
    case HG_C_E_HAT: return md->out_e_hat[var->index];
    default: return NAN;
    }
}

int hg_model_get_int(hg_instance *inst, const hg_variable *var) {
    ctrl_model *md = model_of(inst);
    switch (var->role) {
    case HG_C_V_SATURATED: return md->out_vs;
    case HG_C_PHI_SATURATED: return md->out_ps;
    case HG_C_PROJECTING: return md->out_pr;
    case HG_C_MEASUREMENT_INVALID: return md->out_mi;
    case HG_C_INVALID_SAMPLES: return (int)md->out_invalid;
    default: return 0;
    }
}
