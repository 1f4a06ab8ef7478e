/*
 * hg_plant_fmu: the plant FMU's model, over hg_fmi2.  The C twin of hgadapt/fmu/plant.py:
 * the physical model (generated from its Python functions) integrated with classical
 * Runge-Kutta steps of at most internal_step inside each communication step, u held.
 */
#ifndef HG_PLANT_FMU_H
#define HG_PLANT_FMU_H

#include "hg_design.h"

enum { HG_P_U, HG_P_PARAM, HG_P_Y0, HG_P_INTERNAL_STEP, HG_P_Y, HG_P_YD, HG_P_STATE };

extern const hg_plant_design HG_PLANT_DESIGN;

#endif
