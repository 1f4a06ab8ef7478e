/* hg_plant_fmu: see hg_plant_fmu.h.  Twin of hgadapt/fmu/plant.py and hgadapt.physical.rk4_step. */
#include "hg_plant_fmu.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

#include "hg_fmi2.h"

#define D (&HG_PLANT_DESIGN)

/* The most Runge-Kutta substeps one communication step may take (hgadapt/fmu/plant.py MAX_SUBSTEPS):
 * about a second of work natively; a longer step is refused rather than run for minutes. */
#define HG_MAX_SUBSTEPS 10000000

typedef struct {
    double xi[HG_MAX_X];
    double prm[HG_MAX_PRM];
    char why[HG_MSG];
} plant_model;

size_t hg_model_state_size(void) { return sizeof(plant_model); }

static plant_model *model_of(hg_instance *inst) { return (plant_model *)inst->model; }

/* rk4_step */
static void rk4_step(const double *xi, double u, const double *prm, double h, double *out) {
    int N = D->n_states;
    double k1[HG_MAX_X], k2[HG_MAX_X], k3[HG_MAX_X], k4[HG_MAX_X], x[HG_MAX_X];
    D->rhs(xi, u, prm, k1);
    for (int i = 0; i < N; i++) x[i] = xi[i] + 0.5 * h * k1[i];
    D->rhs(x, u, prm, k2);
    for (int i = 0; i < N; i++) x[i] = xi[i] + 0.5 * h * k2[i];
    D->rhs(x, u, prm, k3);
    for (int i = 0; i < N; i++) x[i] = xi[i] + h * k3[i];
    D->rhs(x, u, prm, k4);
    for (int i = 0; i < N; i++) out[i] = xi[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
}

/* PlantSlave._reconfigure */
static void reconfigure(hg_instance *inst) {
    plant_model *md = model_of(inst);
    for (int i = 0; i < D->n_params; i++) md->prm[i] = hg_real(inst, HG_P_PARAM, i);
    D->initial_state(hg_real(inst, HG_P_Y0, 0), md->xi);
    inst->core.params_dirty = 0;
}

/* PlantSlave._check */
static const char *check(hg_instance *inst) {
    plant_model *md = model_of(inst);
    char b[40];
    for (int i = 0; i <= D->n_params; i++) {
        double v = i < D->n_params ? hg_real(inst, HG_P_PARAM, i) : hg_real(inst, HG_P_Y0, 0);
        if (!isfinite(v)) {
            snprintf(md->why, sizeof md->why, "%s = %s is refused: it must be finite",
                     i < D->n_params ? D->param_names[i] : "y0", hg_repr(v, b, sizeof b));
            return md->why;
        }
    }
    double hs = hg_real(inst, HG_P_INTERNAL_STEP, 0);
    if (!(isfinite(hs) && hs > 0)) {
        snprintf(md->why, sizeof md->why, "internal_step = %s is refused: it must be finite and > 0",
                 hg_repr(hs, b, sizeof b));
        return md->why;
    }
    double xi[HG_MAX_X] = {0};
    D->initial_state(hg_real(inst, HG_P_Y0, 0), xi);
    if (!hg_finite(xi, D->n_states)) {
        snprintf(md->why, sizeof md->why, "y0 = %s is refused: the plant's state at rest there is not finite",
                 hg_repr(hg_real(inst, HG_P_Y0, 0), b, sizeof b));
        return md->why;
    }
    return NULL;
}

/* PlantSlave._first_step: the step's substeps within the cap */
static const char *step_refusal(hg_instance *inst, plant_model *md, double h) {
    char b1[40], b2[40], b3[40];
    double hs = hg_real(inst, HG_P_INTERNAL_STEP, 0), substeps = h / hs;
    if (substeps - 1e-9 <= HG_MAX_SUBSTEPS) return NULL;
    snprintf(md->why, sizeof md->why, "h = %s needs %.3g Runge-Kutta substeps of internal_step = %s, more than the "
             "cap of %d: use a communication step of at most %s, or a larger internal_step",
             hg_repr(h, b1, sizeof b1), substeps, hg_repr(hs, b2, sizeof b2), HG_MAX_SUBSTEPS,
             hg_repr(HG_MAX_SUBSTEPS * hs, b3, sizeof b3));
    return md->why;
}

void hg_model_init(hg_instance *inst) {
    plant_model *md = model_of(inst);
    for (int i = 0; i < D->n_params; i++) md->prm[i] = hg_real(inst, HG_P_PARAM, i);
    D->initial_state(0.0, md->xi);
}

const char *hg_model_configure(hg_instance *inst) {
    const char *why = check(inst);
    if (why) return why;
    reconfigure(inst);
    return NULL;
}

void hg_model_before_get(hg_instance *inst) {
    if (inst->core.phase == HG_INITIALIZATION && inst->core.params_dirty && check(inst) == NULL) reconfigure(inst);
}

const char *hg_model_first_step(hg_instance *inst, double h) { return step_refusal(inst, model_of(inst), h); }

int hg_model_step(hg_instance *inst) {
    plant_model *md = model_of(inst);
    char b[40];
    double h = inst->core.h, t = hg_time(inst);
    long n_sub = (long)ceil(h / hg_real(inst, HG_P_INTERNAL_STEP, 0) - 1e-9);   /* <= the cap (first step) */
    if (n_sub < 1) n_sub = 1;
    double hs = h / (double)n_sub;
    double u = hg_real(inst, HG_P_U, 0);
    if (!isfinite(u)) {
        hg_log(inst, fmi2Error, "t = %.9g: the input u = %s is not finite; step refused", t, hg_repr(u, b, sizeof b));
        return 0;
    }
    double xi[HG_MAX_X], next[HG_MAX_X] = {0};
    memcpy(xi, md->xi, sizeof xi);
    for (long s = 0; s < n_sub; s++) {
        rk4_step(xi, u, md->prm, hs, next);
        memcpy(xi, next, D->n_states * sizeof *xi);
    }
    for (int i = 0; i < D->n_states; i++)
        if (!isfinite(xi[i])) {
            hg_log(inst, fmi2Error, "t = %.9g: the plant state became non-finite over [t, t + %g] with u = %.6g; "
                   "step refused, state kept at t", t, h, u);
            return 0;
        }
    memcpy(md->xi, xi, sizeof xi);
    return 1;
}

double hg_model_get_real(hg_instance *inst, const hg_variable *var) {
    plant_model *md = model_of(inst);
    switch (var->role) {
    case HG_P_Y: {
        double y = 0.0;
        D->output(md->xi, &y);
        return y;
    }
    case HG_P_YD: {
        double x[HG_MAX_N] = {0}, z[HG_MAX_N] = {0};
        if (D->m) z[0] = hg_real(inst, HG_P_U, 0);
        D->io_state(md->xi, z, md->prm, x);
        return x[var->index];
    }
    case HG_P_STATE: return md->xi[var->index];
    default: return NAN;
    }
}

int hg_model_get_int(hg_instance *inst, const hg_variable *var) {
    (void)inst;
    (void)var;
    return 0;
}

/* ------------------------------------------------------------ state checks */

const char *hg_model_check_state(hg_instance *probe, char *msg, size_t size) {
    plant_model *md = model_of(probe);
    const hg_core *core = &probe->core;
    if (!hg_terminated_string(md->why, sizeof md->why) || !hg_finite(md->xi, D->n_states) ||
        !hg_zero_after(md->xi, D->n_states, HG_MAX_X) || !hg_finite(md->prm, D->n_params) ||
        !hg_zero_after(md->prm, D->n_params, HG_MAX_PRM)) {
        snprintf(msg, size, "its plant state or parameters are not finite, or beyond the model's size");
        return msg;
    }
    const char *why = check(probe);
    if (core->refused) {
        if (!why || strcmp(why, core->refused_msg) != 0) {
            snprintf(msg, size, "its parameters are not refused as it says");
            return msg;
        }
        return NULL;
    }
    if (core->phase == HG_INITIALIZATION && core->params_dirty) return NULL;   /* not configured yet */
    if (why) {
        snprintf(msg, size, "its parameters are refused: %s", why);
        return msg;
    }
    for (int i = 0; i < D->n_params; i++) {
        double v = hg_real(probe, HG_P_PARAM, i);
        if (memcmp(&v, &md->prm[i], sizeof v) != 0) {
            snprintf(msg, size, "its plant runs with %s = %.17g, not the parameter's value %.17g", D->param_names[i],
                     md->prm[i], v);
            return msg;
        }
    }
    if (core->h > 0 && (why = step_refusal(probe, md, core->h)) != NULL) {
        snprintf(msg, size, "its step is refused: %s", why);
        return msg;
    }
    return NULL;
}
