/*
 * hg_controller: Khalil's controller as a sampled-data system, in C.
 *
 * The C twin of hgadapt.sampled.SampledController, with the observer
 * (hgadapt.observer.ObserverDiscretization), the control and adaptation laws
 * (hgadapt.control_law.ControlLaw), the smoothed projection (hgadapt.projection) and
 * the clipping to Omega_delta (hgadapt.parameter_set) it runs.  Same operations in the
 * same order as the Python, so that both give the same numbers; the back-to-back tests
 * (tests/test_native_controller.py) hold them to each other.
 *
 * hg_ctrl_sample() computes a sample's outputs without changing the committed state;
 * hg_ctrl_advance() commits it and moves to the next sampling instant.
 */
#ifndef HG_CONTROLLER_H
#define HG_CONTROLLER_H

#include "hg_design.h"

typedef enum { HG_FORWARD_EULER, HG_BACKWARD_EULER, HG_BILINEAR, HG_ZOH } hg_method;

/* Everything fixed for a run: the design with the FMU's parameters applied, T, the observer's matrices. */
/* Plain data only (no pointers): it is part of the FMU state, which may be serialized.  A restored
 * state's configuration is compared with a fresh one field by field (hg_ctrl_config_equal): a new
 * field goes there too. */
typedef struct {
    int n, m, p;
    int state_mode;                       /* 1: state feedback (measured derivatives) */
    double T, epsilon;
    hg_method method;
    double S, S_i[HG_MAX_P];
    double Gamma[HG_MAX_P][HG_MAX_P];
    int adapt[HG_MAX_P], adapt_all;
    double lo_d[HG_MAX_P], hi_d[HG_MAX_P]; /* Omega_delta of the hypercube */
    double F[HG_MAX_N][HG_MAX_N], G0[HG_MAX_N], G1[HG_MAX_N], scale[HG_MAX_N];
    double tpow[HG_MAX_N + 2];            /* T^k / k! */
    double theta_hat0[HG_MAX_P], q0[HG_MAX_N];
} hg_ctrl_config;

/* The committed state between sampling instants, the outputs of the last sample, and the pending sample. */
typedef struct {
    long k;
    double q[HG_MAX_N], theta_hat[HG_MAX_P], z[HG_MAX_N];
    double e1_prev;
    int have_prev;
    long invalid_count;
    double e_hat[HG_MAX_N], v, u;
    int v_saturated, phi_saturated, projecting, measurement_invalid;
    /* outputs held from the last committed sample */
    double held_e_hat[HG_MAX_N], held_v, held_u;
    int held_vs, held_ps, held_pr;
    /* 0: no sample since the last advance; 1: a valid sample; 2: a refused one */
    int pending;
    double pend_q[HG_MAX_N], pend_e1, pend_thdot[HG_MAX_P];
} hg_ctrl_state;

/* Observer matrices F, G0, G1 for r = T / epsilon (ObserverDiscretization.__init__); returns 0, or
 * why they cannot be computed with (the messages: hg_controller_fmu.c, as hgadapt/observer.py): */
#define HG_OBS_SINGULAR (-1)               /* a matrix to invert is singular */
#define HG_OBS_EPSILON (-2)                /* epsilon^(n-1) or epsilon^-(n-1) is not a finite normal number */
#define HG_OBS_RATIO (-3)                  /* T / epsilon is not a finite normal number */
#define HG_OBS_NOT_FINITE (-4)             /* F, G0 or G1 has a non-finite entry */
int hg_observer_matrices(int n, const double *alpha, double epsilon, double T, hg_method method,
                         double F[HG_MAX_N][HG_MAX_N], double *G0, double *G1);

/* observer.epsilon_problem's rule: 1 if the observer of order n can compute with epsilon
 * (finite, > 0, epsilon^(n-1) and epsilon^-(n-1) finite normal numbers), else 0. */
int hg_epsilon_ok(int n, double epsilon);

/* Fill the run configuration (the design's numbers must already be checked); returns
 * hg_observer_matrices' code. */
int hg_ctrl_configure(hg_ctrl_config *c, const hg_controller_design *d, double T, hg_method method,
                      int state_mode, double epsilon, double S, const double *S_i,
                      const double *gamma_diag, const int *adapt, const double *theta_hat0,
                      const double *q0);

void hg_ctrl_reset(const hg_ctrl_config *c, hg_ctrl_state *s);

/* The saturated law at one point: v, theta_dot, and the flags (ControlLaw.evaluate). */
void hg_law_evaluate(const hg_controller_design *d, const hg_ctrl_config *c, const double *e, const double *z, const double *yR,
                     const double *th, double *v, double *thdot, int *vs, int *ps, int *pr);

/* Clip theta (in place) to the nearest point of Omega_delta. */
void hg_omega_clip(const hg_controller_design *d, const hg_ctrl_config *c, double *theta);

/* Sample at t_k: y, yR (n + 1 values), x_meas (n values, state feedback only; may be NULL otherwise). */
void hg_ctrl_sample(const hg_controller_design *d, const hg_ctrl_config *c, hg_ctrl_state *s, double y, const double *yR,
                    const double *x_meas);

void hg_ctrl_advance(const hg_controller_design *d, const hg_ctrl_config *c, hg_ctrl_state *s);

long hg_ctrl_invalid_samples(const hg_ctrl_state *s);

/* Two configurations bit for bit the same, field by field (padding aside). */
int hg_ctrl_config_equal(const hg_ctrl_config *a, const hg_ctrl_config *b);

#endif
