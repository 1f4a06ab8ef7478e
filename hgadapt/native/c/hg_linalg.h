/*
 * hg_linalg: the few dense matrix operations the native FMUs need at initialization
 * (the observer's step matrices, the reference model's zero-order-hold matrices).
 *
 * Each function is the C twin of one function of hgadapt/_linalg.py, written with the
 * same operations in the same order, so that both give the same numbers (the tests hold
 * them to each other and to scipy).  Matrices are row-major, n x n with n <= HG_LA_MAX.
 */
#ifndef HG_LINALG_H
#define HG_LINALG_H

#define HG_LA_MAX 12

typedef double hg_mat[HG_LA_MAX][HG_LA_MAX];

/* X with A X = B (B has `cols` columns), by Gaussian elimination with partial pivoting.
 * Returns 0, or -1 when A is singular to working precision (X is then untouched). */
int hg_solve(int n, hg_mat A, int cols, hg_mat B, hg_mat X);

/* y = A x */
void hg_matvec(int n, hg_mat A, const double *x, double *y);

/* C = A B (C may not alias A or B) */
void hg_matmul(int n, hg_mat A, hg_mat B, hg_mat C);

/* E = exp(A): scaling and squaring with 20 Taylor terms (as hgadapt._linalg.expm); all NaN when A
 * has a non-finite entry (its 1-norm is not finite). */
void hg_expm(int n, hg_mat A, hg_mat E);

#endif
