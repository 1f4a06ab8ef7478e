/*
 * hg_controller_fmu: the controller FMU's model, over hg_fmi2 (the FMI plumbing) and
 * hg_controller (the sampled controller).  The C twin of hgadapt/fmu/controller.py:
 * the same variables, parameter checks, messages and sampled-data semantics.
 */
#ifndef HG_CONTROLLER_FMU_H
#define HG_CONTROLLER_FMU_H

#include "hg_design.h"

/* Roles of the controller FMU's variables (hg_variable.role); index as the names say. */
enum {
    HG_C_Y, HG_C_YR, HG_C_YD,
    HG_C_EPSILON, HG_C_SAMPLING_PERIOD, HG_C_OBSERVER_METHOD, HG_C_STATE_FEEDBACK,
    HG_C_ALLOW_UNSTABLE_OBSERVER, HG_C_S, HG_C_S_I, HG_C_GAMMA, HG_C_THETA_HAT0, HG_C_ADAPT,
    HG_C_E_HAT0,
    HG_C_U, HG_C_V, HG_C_THETA_HAT, HG_C_E_HAT, HG_C_V_SATURATED, HG_C_PHI_SATURATED,
    HG_C_PROJECTING, HG_C_MEASUREMENT_INVALID, HG_C_INVALID_SAMPLES
};

extern const hg_controller_design HG_CONTROLLER_DESIGN;

#endif
