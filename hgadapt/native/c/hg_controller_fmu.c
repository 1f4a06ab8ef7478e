/* hg_controller_fmu: see hg_controller_fmu.h.  Twin of hgadapt/fmu/controller.py. */
#include "hg_controller_fmu.h"

#include <limits.h>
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

/* The refusals of ObserverDiscretization.__init__ (hgadapt/observer.py), word for word. */
static const char *observer_refusal(ctrl_model *md, int code, double eps, double T, int method) {
    char b1[40], b2[40], b3[40];
    int n = D->n, k = n - 1;
    switch (code) {
    case HG_OBS_EPSILON:
        snprintf(md->why, sizeof md->why, "epsilon = %s is refused: the observer scales its estimates by epsilon^0 .. "
                 "epsilon^-%d (n = %d), which overflow or underflow for it; choose epsilon between %.3g and %.3g",
                 hg_repr(eps, b1, sizeof b1), k, n, pow(2.0, -1022.0 / k), pow(2.0, 1022.0 / k));
        break;
    case HG_OBS_RATIO:
        snprintf(md->why, sizeof md->why, "epsilon = %s is refused for T = %s: T/epsilon = %s is not a finite normal "
                 "number, so the observer cannot be discretized; choose epsilon and the sampling period closer "
                 "together", hg_repr(eps, b1, sizeof b1), hg_repr(T, b2, sizeof b2), hg_repr(T / eps, b3, sizeof b3));
        break;
    case HG_OBS_NOT_FINITE:
        snprintf(md->why, sizeof md->why, "epsilon = %s is refused for T = %s: the %s observer's step matrices are not "
                 "finite (T/epsilon = %s); raise epsilon or shorten the sampling period", hg_repr(eps, b1, sizeof b1),
                 hg_repr(T, b2, sizeof b2), METHODS[method], hg_repr(T / eps, b3, sizeof b3));
        break;
    default:
        snprintf(md->why, sizeof md->why, "the observer's step matrices are singular for T = %s, epsilon = %s",
                 hg_repr(T, b1, sizeof b1), hg_repr(eps, b2, sizeof b2));
    }
    return md->why;
}

/* DesignData's checks (in its order), the sampling period's and the observer's, then the configuration:
 * NULL and cfg filled, or why the numbers are refused.  From the parameters (make_controller) and from
 * a restored state's own configuration (check_config) alike. */
static const char *configure_from(ctrl_model *md, int mi, int state_mode, double S, const double *S_i,
                                  const double *gam, double eps, const int *adapt, const double *th0,
                                  const double *q0, double T, hg_ctrl_config *cfg) {
    int p = D->p;
    char b[HG_MSG / 2], b2[40];
    if (check_positive(md, "S", S)) return md->why;
    for (int i = 0; i < p; i++) {
        char name[32];
        snprintf(name, sizeof name, "S_%d", i + 1);
        if (check_positive(md, name, S_i[i])) return md->why;
    }
    for (int i = 0; i < p; i++) {
        char name[32];
        snprintf(name, sizeof name, "gamma_%d", i + 1);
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
    if (check_positive(md, "epsilon", eps)) return md->why;
    int th_finite = 1, inside = 1;
    double r2 = 0.0;
    for (int i = 0; i < p; i++) {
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
    if (!(isfinite(T) && T > 0)) {
        snprintf(md->why, sizeof md->why, "sampling period T must be positive, got %s", hg_repr(T, b2, sizeof b2));
        return md->why;
    }
    int code = hg_ctrl_configure(cfg, D, T, (hg_method)mi, state_mode, eps, S, S_i, gam, adapt, th0, q0);
    if (code) return observer_refusal(md, code, eps, T, mi);
    if (!hg_finite(cfg->tpow, D->m + 2)) {
        snprintf(md->why, sizeof md->why, "sampling period T = %s is refused: T^%d overflows in the exact update of "
                 "the integrators z", hg_repr(T, b2, sizeof b2), D->m + 1);
        return md->why;
    }
    return NULL;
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
    for (int i = 0; i < p; i++) {
        S_i[i] = hg_real(inst, HG_C_S_I, i);
        gam[i] = hg_real(inst, HG_C_GAMMA, i);
        adapt[i] = hg_int(inst, HG_C_ADAPT, i) != 0;
        th0[i] = hg_real(inst, HG_C_THETA_HAT0, i);
    }
    double eps = hg_real(inst, HG_C_EPSILON, 0);
    for (int i = 0; i < n; i++) q0[i] = e0[i] * pow(eps, (double)i);
    const char *why = configure_from(md, mi, hg_int(inst, HG_C_STATE_FEEDBACK, 0) != 0, hg_real(inst, HG_C_S, 0),
                                     S_i, gam, eps, adapt, th0, q0, T, cfg);
    if (why) return why;
    if (!hg_finite(q0, n)) {
        snprintf(md->why, sizeof md->why, "e_hat0 = %s is refused: the observer's initial state e_hat0_i "
                 "epsilon^(i-1) overflows for epsilon = %s; choose a smaller initial estimate",
                 list_repr(e0, n, b, sizeof b), hg_repr(eps, b2, sizeof b2));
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
    memcpy(&md->cfg, &cfg, sizeof cfg);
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
        double Nd = floor(ts / h + 0.5);
        if (!(Nd <= (double)HG_MAX_STEPS)) {
            snprintf(md->why, sizeof md->why, "sampling_period = %s is more than %ld communication steps of h = %s: "
                     "use a longer communication step or a shorter sampling period", hg_repr(ts, b1, sizeof b1),
                     (long)HG_MAX_STEPS, hg_repr(h, b2, sizeof b2));
            return md->why;
        }
        long N = (long)Nd;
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
        memcpy(&md->cfg, &cfg, sizeof cfg);
        hg_ctrl_reset(&md->cfg, &md->st);
        if (saved >= 0) take_sample(inst);
    }
    return check_forward_euler(inst);
}

/* ControllerSlave._inputs_finite: y, the reference and (state feedback) the measured derivatives */
static int inputs_finite(hg_instance *inst) {
    int n = D->n;
    if (!isfinite(hg_real(inst, HG_C_Y, 0))) return 0;
    for (int k = 0; k <= n; k++)
        if (!isfinite(hg_real(inst, HG_C_YR, k))) return 0;
    if (model_of(inst)->cfg.state_mode)
        for (int k = 1; k < n; k++)
            if (!isfinite(hg_real(inst, HG_C_YD, k))) return 0;
    return 1;
}

/* ControllerSlave._step */
int hg_model_step(hg_instance *inst) {
    ctrl_model *md = model_of(inst);
    long k = inst->core.k;
    if (k % md->N == 0) {
        if (md->sampled_at != k || inst->core.inputs_dirty) take_sample(inst);
        if (md->st.measurement_invalid && !md->st.have_prev && inputs_finite(inst)) {
            /* No sample accepted yet, and this one refused with finite inputs: the controller cannot compute
             * (its parameters, or inputs so large that the law overflows), and would hold u for the whole
             * run as a Warning.  The step is refused instead (it would be on every retry). */
            char b[40], ref[HG_MSG / 2];
            double yR[HG_MAX_N + 1];
            for (int i = 0; i <= D->n; i++) yR[i] = hg_real(inst, HG_C_YR, i);
            hg_log(inst, fmi2Error, "doStep refused: t = %.9g: the controller cannot compute: no sample was "
                   "accepted yet and this one, from finite inputs (y = %s, reference %s), gives a non-finite "
                   "observer estimate or control law; check epsilon, e_hat0 and the plant's functions, or the "
                   "size of the inputs", hg_time(inst), hg_repr(hg_real(inst, HG_C_Y, 0), b, sizeof b),
                   list_repr(yR, D->n + 1, ref, sizeof ref));
            return 0;
        }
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
    /* a controller built with real_flags (hgadapt build --real-flags) has its flags as Real outputs: 0 or 1,
     * and the count of refused samples */
    case HG_C_V_SATURATED:
    case HG_C_PHI_SATURATED:
    case HG_C_PROJECTING:
    case HG_C_MEASUREMENT_INVALID: return (double)hg_model_get_int(inst, var);
    case HG_C_INVALID_SAMPLES: return (double)md->out_invalid;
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
    case HG_C_INVALID_SAMPLES: return md->out_invalid > INT_MAX ? INT_MAX : (int)md->out_invalid;
    default: return 0;
    }
}

/* ------------------------------------------------------------ state checks */

static int flag(int v) { return v == 0 || v == 1; }

static int all_zero(const void *p, size_t size) {
    const unsigned char *b = (const unsigned char *)p;
    for (size_t i = 0; i < size; i++)
        if (b[i]) return 0;
    return 1;
}

/* A configuration this FMU builds: every number passes the parameter checks, and the configuration
 * built from them again is this one, bit for bit (which also holds n, m, p to the design's). */
static const char *check_config(ctrl_model *md, const hg_ctrl_config *c, char *msg, size_t size) {
    double gam[HG_MAX_P];
    int adapt[HG_MAX_P];
    if (c->n != D->n || c->m != D->m || c->p != D->p) {
        snprintf(msg, size, "its controller has n, m, p = %d, %d, %d; the design's are %d, %d, %d", c->n, c->m, c->p,
                 D->n, D->m, D->p);
        return msg;
    }
    if ((unsigned)c->method > HG_ZOH || !flag(c->state_mode) || !hg_finite(c->q0, D->n)) {
        snprintf(msg, size, "its controller's method, mode or observer start is not one this FMU builds");
        return msg;
    }
    for (int i = 0; i < D->p; i++) {
        gam[i] = c->Gamma[i][i];
        adapt[i] = c->adapt[i];
        if (!flag(adapt[i])) {
            snprintf(msg, size, "its controller's adapt_%d is %d, neither 0 nor 1", i + 1, adapt[i]);
            return msg;
        }
    }
    hg_ctrl_config again;
    const char *why = configure_from(md, (int)c->method, c->state_mode, c->S, c->S_i, gam, c->epsilon, adapt,
                                     c->theta_hat0, c->q0, c->T, &again);
    if (why) {
        snprintf(msg, size, "its controller's configuration is refused: %s", why);
        return msg;
    }
    if (!hg_ctrl_config_equal(c, &again)) {
        snprintf(msg, size, "its controller's configuration is not the one its numbers give");
        return msg;
    }
    return NULL;
}

static int in_omega_delta(const hg_ctrl_config *c, const double *th) {
    double tol = 1e-12;
    if (!hg_finite(th, c->p)) return 0;
    if (!D->omega_ball) {
        for (int i = 0; i < c->p; i++)
            if (!(c->lo_d[i] - tol <= th[i] && th[i] <= c->hi_d[i] + tol)) return 0;
        return 1;
    }
    double r2 = 0.0;
    for (int i = 0; i < c->p; i++) r2 += th[i] * th[i];
    return r2 <= (D->ball_k + D->delta) * (1.0 + 1e-12) + tol;
}

/* The controller's committed state and held outputs, against its configuration and the step count. */
static const char *check_ctrl_state(const ctrl_model *md, const hg_core *core, char *msg, size_t size) {
    const hg_ctrl_config *c = &md->cfg;
    const hg_ctrl_state *s = &md->st;
    int n = D->n, m = D->m, p = D->p;
    long advances = core->phase == HG_INITIALIZATION ? 0 : core->k / md->N + (core->k % md->N != 0);
    if (s->k != advances) {
        snprintf(msg, size, "its controller has made %ld sampling steps, not the %ld of %ld communication steps",
                 s->k, advances, core->k);
        return msg;
    }
    int flags_ok = flag(s->have_prev) && (s->pending == 0 || s->pending == 1 || s->pending == 2) &&
                   flag(s->v_saturated) && flag(s->phi_saturated) && flag(s->projecting) &&
                   flag(s->measurement_invalid) && flag(s->held_vs) && flag(s->held_ps) && flag(s->held_pr);
    if (!flags_ok || (s->have_prev && s->k < 1) || s->invalid_count < 0 || s->invalid_count > s->k ||
        (s->pending && md->sampled_at != core->k)) {
        snprintf(msg, size, "its controller's flags or counters are not consistent");
        return msg;
    }
    int finite = hg_finite(s->q, n) && hg_finite(s->z, m) && isfinite(s->e1_prev) && hg_finite(s->e_hat, n) &&
                 isfinite(s->u) && hg_finite(s->held_e_hat, n) && isfinite(s->held_u) &&
                 fabs(s->v) <= c->S && fabs(s->held_v) <= c->S &&
                 (s->pending != 1 || (hg_finite(s->pend_q, n) && isfinite(s->pend_e1) && hg_finite(s->pend_thdot, p)));
    int zero = hg_zero_after(s->q, n, HG_MAX_N) && hg_zero_after(s->theta_hat, p, HG_MAX_P) &&
               hg_zero_after(s->z, m, HG_MAX_N) && hg_zero_after(s->e_hat, n, HG_MAX_N) &&
               hg_zero_after(s->held_e_hat, n, HG_MAX_N) && hg_zero_after(s->pend_q, n, HG_MAX_N) &&
               hg_zero_after(s->pend_thdot, p, HG_MAX_P);
    if (!finite || !zero || !in_omega_delta(c, s->theta_hat)) {
        snprintf(msg, size, "its controller's state has a non-finite value, |v| > S, theta_hat outside Omega_delta "
                 "or a value beyond the design's size");
        return msg;
    }
    return NULL;
}

const char *hg_model_check_state(hg_instance *probe, char *msg, size_t size) {
    ctrl_model *md = model_of(probe);
    const hg_core *core = &probe->core;
    int n = D->n, p = D->p;
    /* the model's own fields */
    if (!flag(md->configured) || !flag(md->warned) || !flag(md->out_vs) || !flag(md->out_ps) || !flag(md->out_pr) ||
        !flag(md->out_mi) || !hg_terminated_string(md->why, sizeof md->why)) {
        snprintf(msg, size, "a flag of its controller is neither 0 nor 1");
        return msg;
    }
    if (!hg_finite(md->theta_out, p) || !isfinite(md->u_state_out) || !hg_finite(md->out_e_hat, n) ||
        !isfinite(md->out_v) || !hg_zero_after(md->theta_out, p, HG_MAX_P) ||
        !hg_zero_after(md->out_e_hat, n, HG_MAX_N)) {
        snprintf(msg, size, "an output of its controller is not finite or beyond the design's size");
        return msg;
    }
    /* the sampling: N steps per period, the last sample at a sampling instant of this run */
    double ts = hg_real(probe, HG_C_SAMPLING_PERIOD, 0);
    long N_expected = 1;
    if (core->h > 0 && ts > 0) {
        double Nd = floor(ts / core->h + 0.5);
        N_expected = Nd >= 1 && Nd <= (double)HG_MAX_STEPS ? (long)Nd : -1;
    }
    int N_ok = core->phase == HG_INITIALIZATION ? md->N == 1
             : core->h > 0 ? (N_expected >= 1 && md->N == N_expected) : (md->N >= 1 && md->N <= HG_MAX_STEPS);
    if (!N_ok || md->sampled_at < -1 || md->sampled_at > core->k ||
        (md->sampled_at >= 0 && md->sampled_at % md->N != 0)) {
        snprintf(msg, size, "its sampling (%ld steps a period, last sample at step %ld of %ld) is not this run's",
                 md->N, md->sampled_at, core->k);
        return msg;
    }
    if (md->out_invalid < 0 || md->out_invalid > core->k + 1) {
        snprintf(msg, size, "its count of refused samples (%ld) exceeds the samples taken", md->out_invalid);
        return msg;
    }
    /* configured: a controller exists exactly when the run has one */
    if (core->phase != HG_INITIALIZATION && md->configured != !core->refused) {
        snprintf(msg, size, "it %s a controller but its parameters were %s", md->configured ? "has" : "has no",
                 core->refused ? "refused" : "accepted");
        return msg;
    }
    if (core->refused) {
        /* the parameters must be refused as the state says (with the period of a run that never stepped) */
        hg_ctrl_config cfg;
        const char *why = make_controller(probe, ts > 0 ? ts : HG_DEFAULT_STEP, &cfg);
        if (!why || strcmp(why, core->refused_msg) != 0) {
            snprintf(msg, size, "its parameters are not refused as it says");
            return msg;
        }
        return NULL;
    }
    /* the configuration: all zero (never made), or one this FMU builds */
    if (!(all_zero(&md->cfg, sizeof md->cfg) && !md->configured)) {
        const char *why = check_config(md, &md->cfg, msg, size);
        if (why) return why;
    }
    if (!md->configured) return NULL;     /* nothing of a controller is used before one is made */
    if (!core->params_dirty) {
        /* made from these parameters, with this run's sampling period */
        double T = md->cfg.T;
        if ((ts > 0 && T != ts) || (ts == 0 && core->h > 0 && T != core->h)) {
            snprintf(msg, size, "its controller's sampling period %.17g is not this run's", T);
            return msg;
        }
        hg_ctrl_config cfg;
        const char *why = make_controller(probe, T, &cfg);
        if (why) {
            snprintf(msg, size, "its parameters are refused: %s", why);
            return msg;
        }
        if (!hg_ctrl_config_equal(&cfg, &md->cfg)) {
            snprintf(msg, size, "its controller's configuration is not the one its parameters give");
            return msg;
        }
    }
    return check_ctrl_state(md, core, msg, size);
}
