/*
 * hg_design: what the generated part of a native hgadapt FMU provides.
 *
 * `hgadapt build --runtime native` writes one file, hg_generated.c, per FMU: the
 * plant-specific functions (generated from sympy expressions), the design's numbers,
 * the FMU's variables (the same value references as the modelDescription.xml it
 * writes beside them) and the GUID.  Everything else is generic and written once.
 */
#ifndef HG_DESIGN_H
#define HG_DESIGN_H

#define HG_MAX_N 10   /* order of the plant (observer size) */
#define HG_MAX_P 16   /* unknown parameters */
#define HG_MAX_X 16   /* physical plant states, reference states */

typedef enum { HG_REAL, HG_INTEGER, HG_BOOLEAN, HG_STRING } hg_type;
typedef enum { HG_PARAMETER, HG_INPUT, HG_OUTPUT } hg_causality;

/* One FMU variable: its value reference, type, causality, and what it is to the model
 * (`role`, a model-specific enumeration, and `index`, e.g. i for theta_hat_{i+1}). */
typedef struct {
    unsigned int vr;
    hg_type type;
    hg_causality causality;
    int role;
    int index;
    const char *name;
    double start;                         /* Real, Integer and Boolean parameters and inputs */
    const char *start_string;             /* String parameters */
} hg_variable;

/* The plant's functions of the input-output form: f0(x, z) and f(x, z) (p values). */
typedef void (*hg_plant_functions)(const double *x, const double *z, double *f0, double *f);

/* The controller's design (hgadapt.design_data.DesignData) and FMU defaults. */
typedef struct {
    int n, m, p;
    double K[HG_MAX_N], Pb[HG_MAX_N];
    double S, S_i[HG_MAX_P];
    double Gamma[HG_MAX_P][HG_MAX_P];
    double alpha[HG_MAX_N];
    double epsilon;
    int adapt[HG_MAX_P];
    double theta_hat0[HG_MAX_P];
    int omega_ball;                       /* 0: hypercube [lower, upper]; 1: ball th^T th <= k */
    double lower[HG_MAX_P], upper[HG_MAX_P];
    double ball_k;
    double delta;
    double g0, g[HG_MAX_P];
    hg_plant_functions functions;
    double forward_euler_limit;           /* r* of the observer polynomial (0: unknown) */
    const char *default_method;
    const char *omega_text;               /* Omega as the Python FMU prints it, for messages */
} hg_controller_design;

#define HG_MAX_PRM 32  /* physical parameters */

/* The physical plant (hgadapt.physical.PhysicalPlant) as generated C. */
typedef struct {
    int n, m, n_states, n_params;
    /* xi' = rhs(xi, u, prm) */
    void (*rhs)(const double *xi, double u, const double *prm, double *dxi);
    /* y = output(xi) */
    void (*output)(const double *xi, double *y);
    /* [y .. y^(n-1)] = io_state(xi, z, prm) */
    void (*io_state)(const double *xi, const double *z, const double *prm, double *x);
    /* the state at rest with output y0 */
    void (*initial_state)(double y0, double *xi);
    const char *param_names[HG_MAX_PRM];
} hg_plant_design;

/* y_r, y_r', ..., y_r^(n) at time t (out: n + 1 values), generated from a user's expression. */
typedef void (*hg_reference_outputs)(double t, double *out);

/* The reference generator (hgadapt.reference.Sinusoid, ReferenceModel with a SquareWave, or
 * ExpressionReference). */
typedef struct {
    int kind;                             /* 0: sinusoid, 1: reference model driven by a square wave,
                                             2: expression in t (outputs) */
    int n;                                /* y_r and n derivatives */
    hg_reference_outputs outputs;         /* kind 2; NULL otherwise */
} hg_reference_design;

/* What every generated file defines. */
extern const char HG_GUID[];
extern const char HG_MODEL_IDENTIFIER[];
extern const double HG_DEFAULT_STEP;
extern const hg_variable HG_VARIABLES[];
extern const int HG_N_VARIABLES;

#endif
