/*
 * harness.c: a flat C API over hg_controller.c for the back-to-back tests
 * (tests/test_native_controller.py loads it with ctypes).
 *
 * Compiled with the generic C (without the FMI layer hg_fmi2.c / hg_controller_fmu.c)
 * and one design's generated hg_generated.c, which provides HG_CONTROLLER_DESIGN.
 *
 * The controller's state travels as a flat array of HGT_STATE_LEN doubles, laid out
 * with the maximum sizes (N = HG_MAX_N, P = HG_MAX_P) so that the Python side can
 * mirror it without knowing the design:
 *
 *   [0]                  k
 *   [1, 1+N)             q
 *   [OFF_TH, +P)         theta_hat
 *   [OFF_Z, +N)          z
 *   OFF_SCAL + 0..4      e1_prev, have_prev, invalid_count, v, u
 *   OFF_FLAGS + 0..3     v_saturated, phi_saturated, projecting, measurement_invalid
 *   [OFF_EHAT, +N)       e_hat
 *   [OFF_HELD, +N)       held e_hat
 *   OFF_HELD + N + 0..4  held v, held u, held v_saturated, phi_saturated, projecting
 *
 * The pending sample is not part of it: hgt_step runs sample (and advance) in one call.
 */
#include <math.h>
#include <stddef.h>
#include <string.h>

#include "hg_controller.h"
#include "hg_linalg.h"

#if defined(__GNUC__)
#define HGT_EXPORT __attribute__((visibility("default")))
#else
#define HGT_EXPORT
#endif

extern const hg_controller_design HG_CONTROLLER_DESIGN;

#define OFF_Q 1
#define OFF_TH (OFF_Q + HG_MAX_N)
#define OFF_Z (OFF_TH + HG_MAX_P)
#define OFF_SCAL (OFF_Z + HG_MAX_N)
#define OFF_FLAGS (OFF_SCAL + 5)
#define OFF_EHAT (OFF_FLAGS + 4)
#define OFF_HELD (OFF_EHAT + HG_MAX_N)
#define HGT_STATE_LEN (OFF_HELD + HG_MAX_N + 5)

HGT_EXPORT int hgt_layout(int *out) {
    out[0] = HG_MAX_N;
    out[1] = HG_MAX_P;
    out[2] = OFF_Q;
    out[3] = OFF_TH;
    out[4] = OFF_Z;
    out[5] = OFF_SCAL;
    out[6] = OFF_FLAGS;
    out[7] = OFF_EHAT;
    out[8] = OFF_HELD;
    out[9] = HGT_STATE_LEN;
    out[10] = HG_LA_MAX;
    return 0;
}

/* n, m, p, omega_ball of the compiled design */
HGT_EXPORT int hgt_design(int *out) {
    const hg_controller_design *d = &HG_CONTROLLER_DESIGN;
    out[0] = d->n;
    out[1] = d->m;
    out[2] = d->p;
    out[3] = d->omega_ball;
    return 0;
}

static void pack(const hg_ctrl_state *s, double *a) {
    int i;
    for (i = 0; i < HGT_STATE_LEN; i++) a[i] = 0.0;
    a[0] = (double)s->k;
    for (i = 0; i < HG_MAX_N; i++) {
        a[OFF_Q + i] = s->q[i];
        a[OFF_Z + i] = s->z[i];
        a[OFF_EHAT + i] = s->e_hat[i];
        a[OFF_HELD + i] = s->held_e_hat[i];
    }
    for (i = 0; i < HG_MAX_P; i++) a[OFF_TH + i] = s->theta_hat[i];
    a[OFF_SCAL + 0] = s->e1_prev;
    a[OFF_SCAL + 1] = s->have_prev;
    a[OFF_SCAL + 2] = (double)s->invalid_count;
    a[OFF_SCAL + 3] = s->v;
    a[OFF_SCAL + 4] = s->u;
    a[OFF_FLAGS + 0] = s->v_saturated;
    a[OFF_FLAGS + 1] = s->phi_saturated;
    a[OFF_FLAGS + 2] = s->projecting;
    a[OFF_FLAGS + 3] = s->measurement_invalid;
    a[OFF_HELD + HG_MAX_N + 0] = s->held_v;
    a[OFF_HELD + HG_MAX_N + 1] = s->held_u;
    a[OFF_HELD + HG_MAX_N + 2] = s->held_vs;
    a[OFF_HELD + HG_MAX_N + 3] = s->held_ps;
    a[OFF_HELD + HG_MAX_N + 4] = s->held_pr;
}

static void unpack(const double *a, hg_ctrl_state *s) {
    int i;
    memset(s, 0, sizeof *s);
    s->k = (long)a[0];
    for (i = 0; i < HG_MAX_N; i++) {
        s->q[i] = a[OFF_Q + i];
        s->z[i] = a[OFF_Z + i];
        s->e_hat[i] = a[OFF_EHAT + i];
        s->held_e_hat[i] = a[OFF_HELD + i];
    }
    for (i = 0; i < HG_MAX_P; i++) s->theta_hat[i] = a[OFF_TH + i];
    s->e1_prev = a[OFF_SCAL + 0];
    s->have_prev = a[OFF_SCAL + 1] != 0.0;
    s->invalid_count = (long)a[OFF_SCAL + 2];
    s->v = a[OFF_SCAL + 3];
    s->u = a[OFF_SCAL + 4];
    s->v_saturated = a[OFF_FLAGS + 0] != 0.0;
    s->phi_saturated = a[OFF_FLAGS + 1] != 0.0;
    s->projecting = a[OFF_FLAGS + 2] != 0.0;
    s->measurement_invalid = a[OFF_FLAGS + 3] != 0.0;
    s->held_v = a[OFF_HELD + HG_MAX_N + 0];
    s->held_u = a[OFF_HELD + HG_MAX_N + 1];
    s->held_vs = a[OFF_HELD + HG_MAX_N + 2] != 0.0;
    s->held_ps = a[OFF_HELD + HG_MAX_N + 3] != 0.0;
    s->held_pr = a[OFF_HELD + HG_MAX_N + 4] != 0.0;
    s->pending = 0;
}

/* hg_ctrl_configure with the compiled design; cfg[] = method, state_mode, T, epsilon, S */
static int configure(hg_ctrl_config *c, const double *cfg, const double *S_i, const double *gamma_diag,
                     const int *adapt, const double *theta_hat0, const double *q0) {
    return hg_ctrl_configure(c, &HG_CONTROLLER_DESIGN, cfg[2], (hg_method)(int)cfg[0], (int)cfg[1], cfg[3], cfg[4],
                             S_i, gamma_diag, adapt, theta_hat0, q0);
}

/* The state right after hg_ctrl_reset; returns hg_ctrl_configure's code. */
HGT_EXPORT int hgt_reset(const double *cfg, const double *S_i, const double *gamma_diag, const int *adapt,
                         const double *theta_hat0, const double *q0, double *state_out) {
    hg_ctrl_config c;
    hg_ctrl_state s;
    int rc = configure(&c, cfg, S_i, gamma_diag, adapt, theta_hat0, q0);
    hg_ctrl_reset(&c, &s);
    pack(&s, state_out);
    return rc;
}

/*
 * From the committed state state_in: hg_ctrl_sample(y, yR, x_meas), then the state
 * (with the sample's outputs) into after_sample and hg_ctrl_invalid_samples into
 * *invalid_pending; then, if `advance`, hg_ctrl_advance and the state into
 * after_advance.  `resample` > 0 samples first with the inputs y2 / yR2 / x_meas2
 * (an earlier, corrected set of inputs at the same instant), as a master may do.
 * x_meas may be NULL.  Returns hg_ctrl_configure's code.
 */
HGT_EXPORT int hgt_step(const double *cfg, const double *S_i, const double *gamma_diag, const int *adapt,
                        const double *theta_hat0, const double *q0, const double *state_in, int resample,
                        double y2, const double *yR2, const double *x_meas2, double y, const double *yR,
                        const double *x_meas, int advance, double *after_sample, long *invalid_pending,
                        double *after_advance) {
    hg_ctrl_config c;
    hg_ctrl_state s;
    int rc = configure(&c, cfg, S_i, gamma_diag, adapt, theta_hat0, q0);
    unpack(state_in, &s);
    if (resample > 0) hg_ctrl_sample(&HG_CONTROLLER_DESIGN, &c, &s, y2, yR2, x_meas2);
    hg_ctrl_sample(&HG_CONTROLLER_DESIGN, &c, &s, y, yR, x_meas);
    pack(&s, after_sample);
    *invalid_pending = hg_ctrl_invalid_samples(&s);
    if (advance) {
        hg_ctrl_advance(&HG_CONTROLLER_DESIGN, &c, &s);
        pack(&s, after_advance);
    }
    return rc;
}

/* hg_ctrl_configure's F, G0, G1, scale and tpow (row-major F, n x n); returns its code. */
HGT_EXPORT int hgt_config(const double *cfg, const double *S_i, const double *gamma_diag, const int *adapt,
                          const double *theta_hat0, const double *q0, double *F, double *G0, double *G1,
                          double *scale, double *tpow) {
    hg_ctrl_config c;
    const hg_controller_design *d = &HG_CONTROLLER_DESIGN;
    int rc = configure(&c, cfg, S_i, gamma_diag, adapt, theta_hat0, q0);
    int i, j;
    for (i = 0; i < d->n; i++) {
        for (j = 0; j < d->n; j++) F[i * d->n + j] = c.F[i][j];
        G0[i] = c.G0[i];
        G1[i] = c.G1[i];
        scale[i] = c.scale[i];
    }
    for (i = 0; i < d->m + 2; i++) tpow[i] = c.tpow[i];
    return rc;
}

/* hg_observer_matrices for any alpha (n <= HG_MAX_N); F row-major. */
HGT_EXPORT int hgt_observer(int n, const double *alpha, double epsilon, double T, int method, double *F,
                            double *G0, double *G1) {
    double Fm[HG_MAX_N][HG_MAX_N];
    int i, j, rc;
    memset(Fm, 0, sizeof Fm);
    rc = hg_observer_matrices(n, alpha, epsilon, T, (hg_method)method, Fm, G0, G1);
    for (i = 0; i < n; i++)
        for (j = 0; j < n; j++) F[i * n + j] = Fm[i][j];
    return rc;
}

/* hg_expm (n <= HG_LA_MAX); A and E row-major. */
HGT_EXPORT void hgt_expm(int n, const double *A, double *E) {
    hg_mat Am, Em;
    int i, j;
    memset(Am, 0, sizeof Am);
    for (i = 0; i < n; i++)
        for (j = 0; j < n; j++) Am[i][j] = A[i * n + j];
    hg_expm(n, Am, Em);
    for (i = 0; i < n; i++)
        for (j = 0; j < n; j++) E[i * n + j] = Em[i][j];
}

/* hg_omega_clip of the compiled design (Omega_delta from cfg as in hgt_step), in place. */
HGT_EXPORT int hgt_clip(const double *cfg, const double *S_i, const double *gamma_diag, const int *adapt,
                        const double *theta_hat0, const double *q0, double *theta) {
    hg_ctrl_config c;
    int rc = configure(&c, cfg, S_i, gamma_diag, adapt, theta_hat0, q0);
    hg_omega_clip(&HG_CONTROLLER_DESIGN, &c, theta);
    return rc;
}

/* hg_law_evaluate at one point: out = v, thdot[p]; flags = vs, ps, pr. */
HGT_EXPORT int hgt_law(const double *cfg, const double *S_i, const double *gamma_diag, const int *adapt,
                       const double *theta_hat0, const double *q0, const double *e, const double *z,
                       const double *yR, const double *th, double *out, int *flags) {
    hg_ctrl_config c;
    int rc = configure(&c, cfg, S_i, gamma_diag, adapt, theta_hat0, q0);
    hg_law_evaluate(&HG_CONTROLLER_DESIGN, &c, e, z, yR, th, &out[0], &out[1], &flags[0], &flags[1], &flags[2]);
    return rc;
}
