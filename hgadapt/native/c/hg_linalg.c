/* hg_linalg: see hg_linalg.h.  The Python twin is hgadapt/_linalg.py. */
#include "hg_linalg.h"

#include <math.h>
#include <string.h>

void hg_matvec(int n, hg_mat A, const double *x, double *y) {
    for (int i = 0; i < n; i++) {
        double acc = 0.0;
        for (int j = 0; j < n; j++) acc += A[i][j] * x[j];
        y[i] = acc;
    }
}

void hg_matmul(int n, hg_mat A, hg_mat B, hg_mat C) {
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) {
            double acc = 0.0;
            for (int k = 0; k < n; k++) acc += A[i][k] * B[k][j];
            C[i][j] = acc;
        }
}

int hg_solve(int n, hg_mat A, int cols, hg_mat B, hg_mat X) {
    double M[HG_LA_MAX][2 * HG_LA_MAX];
    int width = n + cols;
    for (int i = 0; i < n; i++) {
        for (int j = 0; j < n; j++) M[i][j] = A[i][j];
        for (int j = 0; j < cols; j++) M[i][n + j] = B[i][j];
    }
    for (int col = 0; col < n; col++) {
        int piv = col;
        for (int r = col + 1; r < n; r++)       /* the first largest, as Python's max() */
            if (fabs(M[r][col]) > fabs(M[piv][col])) piv = r;
        if (M[piv][col] == 0.0) return -1;
        if (piv != col) {
            double tmp[2 * HG_LA_MAX];
            memcpy(tmp, M[col], sizeof tmp);
            memcpy(M[col], M[piv], sizeof tmp);
            memcpy(M[piv], tmp, sizeof tmp);
        }
        double inv = 1.0 / M[col][col];
        for (int r = col + 1; r < n; r++) {
            double f = M[r][col] * inv;
            if (f != 0.0)
                for (int c = col; c < width; c++) M[r][c] -= f * M[col][c];
        }
    }
    for (int r = n - 1; r >= 0; r--)
        for (int c = 0; c < cols; c++) {
            double acc = M[r][n + c];
            for (int k = r + 1; k < n; k++) acc -= M[r][k] * X[k][c];
            X[r][c] = acc / M[r][r];
        }
    return 0;
}

void hg_expm(int n, hg_mat A, hg_mat E) {
    double nrm = 0.0;                      /* 1-norm: the largest absolute column sum */
    for (int j = 0; j < n; j++) {
        double s = 0.0;
        for (int i = 0; i < n; i++) s += fabs(A[i][j]);
        if (j == 0 || s > nrm) nrm = s;
    }
    if (!isfinite(nrm)) {                  /* no scaling brings it into range: as _linalg.expm, all NaN */
        for (int i = 0; i < n; i++)
            for (int j = 0; j < n; j++) E[i][j] = NAN;
        return;
    }
    int s = 0;
    if (nrm > 0.5) s = (int)ceil(log2(nrm / 0.5));   /* at most 1025 for a finite norm */
    double sc = pow(2.0, (double)-s);
    hg_mat As, term, prod;
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) {
            As[i][j] = sc * A[i][j];
            E[i][j] = term[i][j] = (i == j) ? 1.0 : 0.0;
        }
    for (int k = 1; k <= 20; k++) {
        hg_matmul(n, term, As, prod);
        double inv = 1.0 / k;
        for (int i = 0; i < n; i++)
            for (int j = 0; j < n; j++) {
                term[i][j] = inv * prod[i][j];
                E[i][j] = E[i][j] + 1.0 * term[i][j];
            }
    }
    for (int q = 0; q < s; q++) {
        hg_matmul(n, E, E, prod);
        memcpy(E, prod, sizeof(hg_mat));
    }
}
