/* hg_controller: see hg_controller.h.  Each function names its Python twin. */
#include "hg_controller.h"

#include <float.h>
#include <math.h>
#include <string.h>

#include "hg_linalg.h"

static int normal(double v) { return isfinite(v) && v >= DBL_MIN; }

/* observer.epsilon_problem: epsilon^(n-1) and epsilon^-(n-1) finite normal numbers */
int hg_epsilon_ok(int n, double epsilon) {
    int k = n - 1;
    return isfinite(epsilon) && epsilon > 0 &&
           (k < 1 || (normal(pow(epsilon, (double)k)) && normal(pow(epsilon, (double)-k))));
}

static int observer_finite(int n, double F[HG_MAX_N][HG_MAX_N], const double *G0, const double *G1) {
    for (int i = 0; i < n; i++) {
        if (!isfinite(G0[i]) || !isfinite(G1[i])) return 0;
        for (int j = 0; j < n; j++)
            if (!isfinite(F[i][j])) return 0;
    }
    return 1;
}

static int observer_step_matrices(int n, const double *alpha, double r, hg_method method,
                                  double F[HG_MAX_N][HG_MAX_N], double *G0, double *G1);

/* ObserverDiscretization.__init__ */
int hg_observer_matrices(int n, const double *alpha, double epsilon, double T, hg_method method,
                         double F[HG_MAX_N][HG_MAX_N], double *G0, double *G1) {
    if (!hg_epsilon_ok(n, epsilon)) return HG_OBS_EPSILON;
    double r = T / epsilon;
    if (!normal(r)) return HG_OBS_RATIO;
    int rc = observer_step_matrices(n, alpha, r, method, F, G0, G1);
    if (rc) return rc;
    return observer_finite(n, F, G0, G1) ? 0 : HG_OBS_NOT_FINITE;
}

static int observer_step_matrices(int n, const double *alpha, double r, hg_method method,
                                  double F[HG_MAX_N][HG_MAX_N], double *G0, double *G1) {
    hg_mat A, eye, M, W, P;
    double H[HG_LA_MAX], MH[HG_LA_MAX], v[HG_LA_MAX];
    memset(A, 0, sizeof A);
    for (int i = 0; i < n; i++) {           /* companion_lists */
        for (int j = 0; j < n; j++) eye[i][j] = (i == j) ? 1.0 : 0.0;
        if (i + 1 < n) A[i][i + 1] = 1.0;
        A[i][0] = -alpha[i];
        H[i] = alpha[i];
    }
    for (int i = 0; i < n; i++) G0[i] = G1[i] = 0.0;
    switch (method) {
    case HG_FORWARD_EULER:
        for (int i = 0; i < n; i++) {
            for (int j = 0; j < n; j++) F[i][j] = eye[i][j] + r * A[i][j];
            G1[i] = r * H[i];
        }
        return 0;
    case HG_BACKWARD_EULER:
        for (int i = 0; i < n; i++)
            for (int j = 0; j < n; j++) W[i][j] = eye[i][j] + -r * A[i][j];
        if (hg_solve(n, W, n, eye, M)) return HG_OBS_SINGULAR;
        hg_matvec(n, M, H, MH);
        for (int i = 0; i < n; i++) {
            for (int j = 0; j < n; j++) F[i][j] = M[i][j];
            G0[i] = r * MH[i];
        }
        return 0;
    case HG_BILINEAR:
        for (int i = 0; i < n; i++)
            for (int j = 0; j < n; j++) W[i][j] = eye[i][j] + -0.5 * r * A[i][j];
        if (hg_solve(n, W, n, eye, M)) return HG_OBS_SINGULAR;
        hg_matvec(n, M, H, MH);
        for (int i = 0; i < n; i++)
            for (int j = 0; j < n; j++) W[i][j] = eye[i][j] + 0.5 * r * A[i][j];
        hg_matmul(n, M, W, P);
        for (int i = 0; i < n; i++) {
            for (int j = 0; j < n; j++) F[i][j] = P[i][j];
            G0[i] = G1[i] = 0.5 * r * MH[i];
        }
        return 0;
    case HG_ZOH:
        for (int i = 0; i < n; i++)
            for (int j = 0; j < n; j++) W[i][j] = r * A[i][j];
        hg_expm(n, W, P);
        for (int i = 0; i < n; i++)
            for (int j = 0; j < n; j++) W[i][j] = P[i][j] + -1.0 * eye[i][j];
        hg_matvec(n, W, H, v);
        {
            hg_mat B, X;
            for (int i = 0; i < n; i++) B[i][0] = v[i];
            if (hg_solve(n, A, 1, B, X)) return HG_OBS_SINGULAR;
            for (int i = 0; i < n; i++) G1[i] = X[i][0];
        }
        for (int i = 0; i < n; i++)
            for (int j = 0; j < n; j++) F[i][j] = P[i][j];
        return 0;
    }
    return HG_OBS_SINGULAR;
}

int hg_ctrl_configure(hg_ctrl_config *c, const hg_controller_design *d, double T, hg_method method,
                      int state_mode, double epsilon, double S, const double *S_i,
                      const double *gamma_diag, const int *adapt, const double *theta_hat0,
                      const double *q0) {
    memset(c, 0, sizeof *c);
    c->n = d->n;
    c->m = d->m;
    c->p = d->p;
    c->state_mode = state_mode;
    c->T = T;
    c->epsilon = epsilon;
    c->method = method;
    c->S = S;
    c->adapt_all = 1;
    for (int i = 0; i < d->p; i++) {
        c->S_i[i] = S_i[i];
        for (int j = 0; j < d->p; j++) c->Gamma[i][j] = d->Gamma[i][j];
        c->Gamma[i][i] = gamma_diag[i];
        c->adapt[i] = adapt[i] != 0;
        if (!c->adapt[i]) c->adapt_all = 0;
        c->theta_hat0[i] = theta_hat0[i];
        c->lo_d[i] = d->lower[i] - d->delta;
        c->hi_d[i] = d->upper[i] + d->delta;
    }
    for (int i = 0; i < d->n; i++) {
        c->q0[i] = q0[i];
        c->scale[i] = pow(epsilon, (double)-i);
    }
    double fact = 1.0;
    for (int k = 0; k < d->m + 2; k++) {
        if (k > 0) fact *= k;
        c->tpow[k] = pow(T, (double)k) / fact;
    }
    return hg_observer_matrices(d->n, d->alpha, epsilon, T, method, c->F, c->G0, c->G1);
}

static void hold_outputs(hg_ctrl_state *s, int n) {
    for (int i = 0; i < n; i++) s->held_e_hat[i] = s->e_hat[i];
    s->held_v = s->v;
    s->held_u = s->u;
    s->held_vs = s->v_saturated;
    s->held_ps = s->phi_saturated;
    s->held_pr = s->projecting;
}

/* SampledController.reset */
void hg_ctrl_reset(const hg_ctrl_config *c, hg_ctrl_state *s) {
    memset(s, 0, sizeof *s);
    for (int i = 0; i < c->n; i++) {
        s->q[i] = c->q0[i];
        s->e_hat[i] = c->q0[i] * c->scale[i];
    }
    for (int i = 0; i < c->p; i++) s->theta_hat[i] = c->theta_hat0[i];
    s->u = c->m ? s->z[0] : 0.0;
    hold_outputs(s, c->n);
}

/* proj_hypercube (eq. 15) and proj_ball (eq. 14) */
static int projection(const hg_controller_design *d, const hg_ctrl_config *c, const double *th, const double *phi, double *out) {
    int p = c->p, active = 0;
    if (!d->omega_ball) {
        for (int i = 0; i < p; i++) {
            double gp = c->Gamma[i][i] * phi[i];
            if (th[i] > d->upper[i] && phi[i] > 0.0) {
                gp *= 1.0 + (d->upper[i] - th[i]) / d->delta;
                active = 1;
            } else if (th[i] < d->lower[i] && phi[i] < 0.0) {
                gp *= 1.0 + (th[i] - d->lower[i]) / d->delta;
                active = 1;
            }
            out[i] = gp;
        }
        return active;
    }
    double r2 = 0.0, th_gphi = 0.0, th_gth = 0.0, gth[HG_MAX_P];
    for (int i = 0; i < p; i++) {
        double acc = 0.0;
        for (int j = 0; j < p; j++) acc += c->Gamma[i][j] * phi[j];
        out[i] = acc;
    }
    for (int i = 0; i < p; i++) r2 += th[i] * th[i];
    for (int i = 0; i < p; i++) th_gphi += th[i] * out[i];
    if (r2 <= d->ball_k || th_gphi <= 0.0) return 0;
    for (int i = 0; i < p; i++) {
        double acc = 0.0;
        for (int j = 0; j < p; j++) acc += c->Gamma[i][j] * th[j];
        gth[i] = acc;
    }
    for (int i = 0; i < p; i++) th_gth += th[i] * gth[i];
    double k = (r2 - d->ball_k) / (d->delta * th_gth) * th_gphi;
    for (int i = 0; i < p; i++) out[i] = out[i] - k * gth[i];
    return 1;
}

/* ControlLaw.psi_phi and ControlLaw.evaluate */
void hg_law_evaluate(const hg_controller_design *d, const hg_ctrl_config *c, const double *e, const double *z, const double *yR,
                     const double *th, double *v, double *thdot, int *vs, int *ps, int *pr) {
    int n = c->n, p = c->p;
    double x[HG_MAX_N] = {0}, fv[HG_MAX_P] = {0}, f0 = 0.0, phi[HG_MAX_P] = {0};
    for (int i = 0; i < n; i++) x[i] = e[i] + yR[i];
    d->functions(x, z, &f0, fv);
    double ke = 0.0, thf = 0.0, thg = 0.0, epb = 0.0;
    for (int i = 0; i < n; i++) ke += d->K[i] * e[i];
    for (int i = 0; i < p; i++) thf += th[i] * fv[i];
    for (int i = 0; i < p; i++) thg += th[i] * d->g[i];
    double num = yR[n] - f0 - ke - thf;
    double psi = num / (d->g0 + thg);
    for (int i = 0; i < n; i++) epb += e[i] * d->Pb[i];
    double two_ePb = 2.0 * epb;
    int finite = isfinite(psi);
    for (int i = 0; i < p; i++) {
        phi[i] = two_ePb * (fv[i] + d->g[i] * psi);
        if (!isfinite(phi[i])) finite = 0;
    }
    *vs = *ps = *pr = 0;
    if (!finite) {            /* let NaN through to the caller's checks; never pretend to be saturated */
        *v = psi;
        for (int i = 0; i < p; i++) thdot[i] = NAN;
        return;
    }
    if (psi > c->S || psi < -c->S) {
        psi = psi > 0 ? c->S : -c->S;
        *vs = 1;
    }
    for (int i = 0; i < p; i++)
        if (phi[i] > c->S_i[i] || phi[i] < -c->S_i[i]) {
            phi[i] = phi[i] > 0 ? c->S_i[i] : -c->S_i[i];
            *ps = 1;
        }
    *pr = projection(d, c, th, phi, thdot);
    if (!c->adapt_all)
        for (int i = 0; i < p; i++)
            if (!c->adapt[i]) thdot[i] = 0.0;
    *v = psi;
}

/* Hypercube.clip and Ball.clip */
void hg_omega_clip(const hg_controller_design *d, const hg_ctrl_config *c, double *theta) {
    if (!d->omega_ball) {
        for (int i = 0; i < c->p; i++) {
            if (c->lo_d[i] > theta[i]) theta[i] = c->lo_d[i];
            if (c->hi_d[i] < theta[i]) theta[i] = c->hi_d[i];
        }
        return;
    }
    double r2 = 0.0, lim = d->ball_k + d->delta;
    for (int i = 0; i < c->p; i++) r2 += theta[i] * theta[i];
    if (r2 <= lim) return;
    double s = sqrt(lim / r2);
    for (int i = 0; i < c->p; i++) theta[i] = theta[i] * s;
}

static int all_finite(const double *v, int count) {
    for (int i = 0; i < count; i++)
        if (!isfinite(v[i])) return 0;
    return 1;
}

/* SampledController.sample */
void hg_ctrl_sample(const hg_controller_design *d, const hg_ctrl_config *c, hg_ctrl_state *s, double y, const double *yR,
                    const double *x_meas) {
    int n = c->n, p = c->p;
    double q[HG_MAX_N] = {0}, e_used[HG_MAX_N] = {0}, v = 0.0, thdot[HG_MAX_P] = {0}, e1 = 0.0;
    int vs = 0, ps = 0, pr = 0;
    int valid = isfinite(y) && all_finite(yR, n + 1);
    if (c->state_mode) valid = valid && x_meas != NULL && all_finite(x_meas, n);
    if (valid) {
        e1 = y - yR[0];
        if (!c->state_mode) {
            if (s->have_prev) {
                for (int i = 0; i < n; i++) {
                    double acc = 0.0;
                    for (int j = 0; j < n; j++) acc += c->F[i][j] * s->q[j];
                    q[i] = acc + c->G0[i] * e1 + c->G1[i] * s->e1_prev;
                }
            } else {
                for (int i = 0; i < n; i++) q[i] = s->q[i];
            }
            for (int i = 0; i < n; i++) e_used[i] = q[i] * c->scale[i];
        } else {
            for (int i = 0; i < n; i++) {
                q[i] = s->q[i];
                e_used[i] = x_meas[i] - yR[i];
            }
        }
        hg_law_evaluate(d, c, e_used, s->z, yR, s->theta_hat, &v, thdot, &vs, &ps, &pr);
        valid = isfinite(v) && all_finite(thdot, p);
    }
    if (!valid) {
        s->measurement_invalid = 1;
        s->pending = 2;
        for (int i = 0; i < n; i++) s->e_hat[i] = s->held_e_hat[i];
        s->v = s->held_v;
        s->v_saturated = s->held_vs;
        s->phi_saturated = s->held_ps;
        s->projecting = s->held_pr;
        s->u = c->m ? s->z[0] : s->v;
        return;
    }
    s->measurement_invalid = 0;
    s->pending = 1;
    for (int i = 0; i < n; i++) {
        s->pend_q[i] = q[i];
        s->e_hat[i] = e_used[i];
    }
    s->pend_e1 = e1;
    for (int i = 0; i < p; i++) s->pend_thdot[i] = thdot[i];
    s->v = v;
    s->v_saturated = vs;
    s->phi_saturated = ps;
    s->projecting = pr;
    s->u = c->m ? s->z[0] : v;
}

/* SampledController.advance */
void hg_ctrl_advance(const hg_controller_design *d, const hg_ctrl_config *c, hg_ctrl_state *s) {
    int n = c->n, m = c->m, p = c->p;
    if (s->pending == 1) {
        for (int i = 0; i < n; i++) s->q[i] = s->pend_q[i];
        s->e1_prev = s->pend_e1;
        s->have_prev = 1;
        for (int i = 0; i < p; i++) s->theta_hat[i] = s->theta_hat[i] + c->T * s->pend_thdot[i];
        hg_omega_clip(d, c, s->theta_hat);
    } else if (s->pending == 2) {
        s->invalid_count++;
    }
    if (m == 1) {
        s->z[0] = s->z[0] + s->v * c->T;
    } else if (m > 1) {
        double z[HG_MAX_N];
        for (int i = 0; i < m; i++) {
            double acc = 0.0;
            for (int j = i; j < m; j++) acc += s->z[j] * c->tpow[j - i];
            z[i] = acc + s->v * c->tpow[m - i];
        }
        for (int i = 0; i < m; i++) s->z[i] = z[i];
    }
    s->k++;
    s->pending = 0;
    hold_outputs(s, n);
}

long hg_ctrl_invalid_samples(const hg_ctrl_state *s) {
    return s->invalid_count + (s->pending == 2 ? 1 : 0);
}

int hg_ctrl_config_equal(const hg_ctrl_config *a, const hg_ctrl_config *b) {
#define HG_SAME(f) (memcmp(&a->f, &b->f, sizeof a->f) == 0)
    return HG_SAME(n) && HG_SAME(m) && HG_SAME(p) && HG_SAME(state_mode) && HG_SAME(T) && HG_SAME(epsilon) &&
           HG_SAME(method) && HG_SAME(S) && HG_SAME(S_i) && HG_SAME(Gamma) && HG_SAME(adapt) && HG_SAME(adapt_all) &&
           HG_SAME(lo_d) && HG_SAME(hi_d) && HG_SAME(F) && HG_SAME(G0) && HG_SAME(G1) && HG_SAME(scale) &&
           HG_SAME(tpow) && HG_SAME(theta_hat0) && HG_SAME(q0);
#undef HG_SAME
}
