/* hg_plant_fmu: see hg_plant_fmu.h.  Twin of hgadapt/fmu/plant.py and hgadapt.physical.rk4_step. */
#include "hg_plant_fmu.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

#include "hg_fmi2.h"

#define D (&HG_PLANT_DESIGN)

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
    return NULL;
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

const char *hg_model_first_step(hg_instance *inst, double h) {
    (void)inst;
    (void)h;
    return NULL;
}

int hg_model_step(hg_instance *inst) {
    plant_model *md = model_of(inst);
    char b[40];
    double h = inst->core.h, t = hg_time(inst);
    long n_sub = (long)ceil(h / hg_real(inst, HG_P_INTERNAL_STEP, 0) - 1e-9);
    if (n_sub < 1) n_sub = 1;
    double hs = h / (double)n_sub;
    double u = hg_real(inst, HG_P_U, 0);
    if (!isfinite(u)) {
        hg_log(inst, fmi2Error, "t = %.9g: the input u = %s is not finite; step refused", t, hg_repr(u, b, sizeof b));
        return 0;
    }
    double xi[HG_MAX_X], next[HG_MAX_X];
    memcpy(xi, md->xi, sizeof xi);
    for (long s = 0; s < n_sub; s++) {
        rk4_step(xi, u, md->prm, hs, next);
        memcpy(xi, next, sizeof xi);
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
