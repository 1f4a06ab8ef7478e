"""Small dense linear algebra on plain Python lists, for the code that runs inside an FMU.

Why this exists: a pythonfmu FMU loaded by a C or C++ host starts its own Python
interpreter and finalizes it when the library is unloaded.  Measured here
(``tests/c_host``): an FMU that imports scipy finishes its work and then crashes the
host in ``Py_FinalizeEx`` (scipy's ``_uarray`` module frees memory twice), so the
host exits with SIGSEGV instead of 0.  The controller, plant and reference FMUs
therefore run without numpy and scipy, and the few matrix computations they need
at initialization (the observer's step matrices, the reference model's
zero-order-hold matrices) are done here, for the observer's small sizes
(n <= 10).  The same functions serve the in-process library, so there is one
implementation of each discretization; the tests check them against scipy.
The design uses the quadratic forms, the Cholesky factor and ``lambda_max`` for
numbers that must be the same on every machine (c1, c2, the map onto E1), which
BLAS and LAPACK, whose kernels are chosen per CPU, are not.

Matrices are lists of rows; vectors are lists.
"""

from __future__ import annotations

import math

__all__ = ["identity", "matmul", "matvec", "add", "scale", "solve", "expm", "is_hurwitz",
           "norm1", "quadratic_form", "cholesky", "lambda_max"]


def identity(n):
    return [[1.0 if i == j else 0.0 for j in range(n)] for i in range(n)]


def add(A, B, b=1.0):
    """A + b B."""
    return [[a + b * c for a, c in zip(ra, rb)] for ra, rb in zip(A, B)]


def scale(A, s):
    return [[s * a for a in row] for row in A]


def matmul(A, B):
    cols = list(zip(*B))
    return [[sum(a * b for a, b in zip(row, col)) for col in cols] for row in A]


def matvec(A, x):
    return [sum(a * b for a, b in zip(row, x)) for row in A]


def norm1(A):
    """Largest absolute column sum."""
    return max(sum(abs(row[j]) for row in A) for j in range(len(A[0])))


def solve(A, B):
    """X with A X = B, by Gaussian elimination with partial pivoting.

    ``B`` may be a vector (list of floats) or a matrix (list of rows).

    Raises
    ------
    ZeroDivisionError
        When A is singular to working precision.
    """
    n = len(A)
    vector = not isinstance(B[0], list)
    M = [list(map(float, A[i])) + ([float(B[i])] if vector else list(map(float, B[i])))
         for i in range(n)]
    width = len(M[0])
    for col in range(n):
        piv = max(range(col, n), key=lambda r: abs(M[r][col]))
        if M[piv][col] == 0.0:
            raise ZeroDivisionError("singular matrix")
        M[col], M[piv] = M[piv], M[col]
        inv = 1.0 / M[col][col]
        for r in range(col + 1, n):
            f = M[r][col] * inv
            if f != 0.0:
                Mr, Mc = M[r], M[col]
                for c in range(col, width):
                    Mr[c] -= f * Mc[c]
    X = [[0.0] * (width - n) for _ in range(n)]
    for r in range(n - 1, -1, -1):
        for c in range(width - n):
            acc = M[r][n + c]
            for k in range(r + 1, n):
                acc -= M[r][k] * X[k][c]
            X[r][c] = acc / M[r][r]
    return [row[0] for row in X] if vector else X


def expm(A):
    """Matrix exponential by scaling and squaring with a truncated Taylor series.

    The matrix is scaled by 2^-s so that its 1-norm is at most 1/2; 20 Taylor
    terms then leave a relative truncation error below 1e-25, and s squarings
    bring it back.  Accurate to a few ulps times 2^s for the observer's and the
    reference model's small, well-scaled matrices (checked against scipy in the tests).
    """
    n = len(A)
    nrm = norm1(A)
    if not math.isfinite(nrm):                  # no scaling brings it into range (as hg_linalg.c)
        return [[math.nan] * n for _ in range(n)]
    s = 0
    if nrm > 0.5:
        s = int(math.ceil(math.log2(nrm / 0.5)))
    As = scale(A, 2.0 ** -s)
    E = identity(n)
    term = identity(n)
    for k in range(1, 21):
        term = scale(matmul(term, As), 1.0 / k)
        E = add(E, term)
    for _ in range(s):
        E = matmul(E, E)
    return E


def is_hurwitz(coefficients):
    """True if s^n + c_1 s^(n-1) + ... + c_n has every root in the open left half-plane.

    Routh's criterion: every entry of the first column of the Routh array is
    positive (a zero entry means a root on or right of the imaginary axis).
    """
    c = [1.0] + [float(v) for v in coefficients]
    n = len(c) - 1
    if any(not math.isfinite(v) for v in c):
        return False
    rows = [c[0::2], c[1::2]]
    width = len(rows[0])
    rows[1] = rows[1] + [0.0] * (width - len(rows[1]))
    for _ in range(n - 1):
        a, b = rows[-2], rows[-1]
        if b[0] <= 0.0:
            return False
        new = [(b[0] * a[j + 1] - a[0] * b[j + 1]) / b[0] for j in range(width - 1)] + [0.0]
        rows.append(new)
    return all(r[0] > 0.0 for r in rows[:n + 1])


def quadratic_form(v, M):
    """v^T M v, every product rounded once and the sum exactly rounded (math.fsum).

    The design uses it (c1, c2) instead of numpy's ``v @ M @ v``, which goes through
    BLAS and differs in the last bits from one CPU's kernels to another's.
    """
    return math.fsum(a * m * b for a, row in zip(v, M) for m, b in zip(row, v))


def cholesky(M):
    """Lower-triangular L with M = L L^T (plain floats, exactly rounded sums); None unless M is
    positive definite (a pivot that is not > 0)."""
    n = len(M)
    L = [[0.0] * n for _ in range(n)]
    for i in range(n):
        for j in range(i + 1):
            acc = math.fsum([M[i][j]] + [-L[i][k] * L[j][k] for k in range(j)])
            if i == j:
                if not acc > 0.0:
                    return None
                L[i][i] = math.sqrt(acc)
            else:
                L[i][j] = acc / L[j][j]
    return L


def lambda_max(A, B=None):
    """The largest lambda with A v = lambda B v (A symmetric, B symmetric positive definite).

    B defaults to the identity (the largest eigenvalue of A).  Bisection on lambda:
    lambda B - A is positive definite exactly when lambda exceeds the largest
    eigenvalue, and that is decided by a Cholesky factorization in plain floats.  The
    bisection runs until the bracket has no float inside; the upper end is returned.
    Deterministic (no LAPACK), to within a few ulps times the conditioning of B.
    """
    n = len(A)
    B = identity(n) if B is None else B

    def above(s):
        return cholesky([[s * b - a for a, b in zip(ra, rb)] for ra, rb in zip(A, B)]) is not None

    hi = 1.0
    while not above(hi):
        hi *= 2.0
        if not math.isfinite(hi):
            raise ValueError("lambda_max: no finite upper bound (A or B not finite or B not positive definite)")
    lo = 0.0
    if above(lo):
        lo = -1.0
        while above(lo):
            lo *= 2.0
    while True:
        mid = 0.5 * (lo + hi)
        if not lo < mid < hi:
            return hi
        if above(mid):
            hi = mid
        else:
            lo = mid
