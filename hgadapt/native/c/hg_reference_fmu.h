/*
 * hg_reference_fmu: the reference FMU's model, over hg_fmi2.  The C twin of
 * hgadapt/fmu/reference.py: y_r and its n derivatives from a sinusoid (exact at each
 * communication point) or from a reference model driven by a square wave (its state
 * advanced with exact zero-order-hold matrices, split at the switching times).
 */
#ifndef HG_REFERENCE_FMU_H
#define HG_REFERENCE_FMU_H

#include "hg_design.h"

enum { HG_R_AMPLITUDE, HG_R_OMEGA, HG_R_PHASE, HG_R_OFFSET, HG_R_C, HG_R_PERIOD, HG_R_YR };

extern const hg_reference_design HG_REFERENCE_DESIGN;

/* is_hurwitz (hgadapt._linalg): s^n + c_1 s^(n-1) + ... + c_n has every root in the open left half-plane */
int hg_is_hurwitz(int n, const double *c);

#endif
