"""The controller design: K, P, Gamma, the observer, c1..c4 and the saturation levels.

Section III of Khalil (1996) and ``../shared/spec/khalil1996.md`` sections 2-4.
:func:`design` turns a plant and the designer's choices into a :class:`Design`,
which records for every number whether it was given, defaulted or computed.
"""

from __future__ import annotations

import json
import math
import numbers
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np

from ._linalg import cholesky, is_hurwitz
from .design_data import DesignData, PlantSizes
from .errors import DesignError
from .observer import (binomial_alpha, check_alpha, epsilon_problem, forward_euler_limit,
                       observer_poles)
from .saturation_levels import DEFAULT_MARGIN, search_maxima
from .sets import Box, Ellipsoid, LevelSet

__all__ = ["Design", "design", "gain_from_poles", "lyapunov_solution"]


def lyapunov_solution(A, Q):
    """P with A^T P + P A = -Q, solved exactly from the float entries and rounded once.

    The n(n+1)/2 equations for the entries of the symmetric P are solved by Gaussian
    elimination in rational arithmetic (``fractions.Fraction``: every float is a
    rational number), and each entry of the exact solution is rounded to the nearest
    float.  So P is the correctly rounded solution for the given A and Q, exactly
    symmetric, and the same on every machine (LAPACK's Bartels-Stewart solver, used
    before, differs in the last bits from one CPU's kernels to another's, and P goes
    into the controller FMU as P b).  A few milliseconds for n <= 10.

    Parameters
    ----------
    A : n x n nested sequence or ndarray, Hurwitz (the solution is then unique)
    Q : n x n nested sequence or ndarray, symmetric

    Returns
    -------
    ndarray, n x n
    """
    A = [[Fraction(float(v)) for v in row] for row in np.asarray(A, dtype=float).tolist()]
    Q = np.asarray(Q, dtype=float).tolist()
    n = len(A)
    index = {}
    for i in range(n):
        for j in range(i, n):
            index[(i, j)] = len(index)

    def col(i, j):
        return index[(i, j) if i <= j else (j, i)]

    # Row (i, j): sum_k A[k][i] P[k][j] + sum_k P[i][k] A[k][j] = -Q[i][j]; rows as sparse dicts.
    rows = []
    for (i, j) in index:
        row = {}
        for k in range(n):
            for c, a in ((col(k, j), A[k][i]), (col(i, k), A[k][j])):
                if a:
                    row[c] = row.get(c, 0) + a
        rows.append([{c: a for c, a in row.items() if a}, -Fraction(Q[i][j])])
    remaining = list(range(len(rows)))
    order = []
    for c in range(len(rows)):
        piv = next((r for r in remaining if c in rows[r][0]), None)
        if piv is None:
            raise DesignError("the Lyapunov equation A^T P + P A = -Q has no unique solution "
                              "(A has eigenvalues summing to zero)")
        remaining.remove(piv)
        prow, prhs = rows[piv]
        inv = 1 / prow[c]
        for r in remaining:
            row = rows[r][0]
            f = row.get(c)
            if f:
                f *= inv
                for cc, a in prow.items():
                    v = row.get(cc, 0) - f * a
                    if v:
                        row[cc] = v
                    else:
                        row.pop(cc, None)
                rows[r][1] -= f * prhs
        order.append((c, piv))
    x = [None] * len(rows)
    for c, piv in reversed(order):
        row, rhs = rows[piv]
        x[c] = (rhs - sum(a * x[cc] for cc, a in row.items() if cc != c)) / row[c]
    return np.array([[float(x[col(i, j)]) for j in range(n)] for i in range(n)])


def _inverse(M):
    """M^-1 solved exactly from the float entries (Gauss-Jordan in fractions) and rounded once.

    The same on every machine (LAPACK's inverse is not); for the small Gamma of a design.
    """
    n = len(M)
    A = [[Fraction(float(v)) for v in row] + [Fraction(int(i == j)) for j in range(n)]
         for i, row in enumerate(M)]
    for c in range(n):
        piv = next(r for r in range(c, n) if A[r][c])    # M is positive definite: never None
        A[c], A[piv] = A[piv], A[c]
        inv = 1 / A[c][c]
        A[c] = [a * inv for a in A[c]]
        for r in range(n):
            f = A[r][c]
            if r != c and f:
                A[r] = [a - f * b for a, b in zip(A[r], A[c])]
    return np.array([[float(a) for a in row[n:]] for row in A])


def gain_from_poles(poles):
    """K for the chain of integrators so that A - b K has the given poles.

    The characteristic polynomial of A - b K is s^n + k_n s^(n-1) + ... + k_1, so
    K = [c_n, ..., c_1] for s^n + c_1 s^(n-1) + ... + c_n.  It is multiplied out in
    plain floats, a real pole p giving the factor s - p and a conjugate pair
    s^2 - 2 Re(p) s + |p|^2, each coefficient an exactly rounded sum (``math.fsum``):
    K goes into the controller FMU and is the same on every machine (``numpy.poly``
    convolves through BLAS, whose kernels differ by CPU in the last bits).

    Raises
    ------
    DesignError
        If the poles are not closed under conjugation or not in the open left half-plane.
    """
    poles = np.asarray(poles, dtype=complex).reshape(-1).tolist()
    if not poles:
        raise DesignError("no poles given")
    if any(p.real >= 0 for p in poles):
        raise DesignError(f"requested poles {poles} are not all in the open left half-plane")
    lower = [p for p in poles if p.imag < 0.0]
    factors = [[1.0, -p.real] for p in poles if p.imag == 0.0]
    for p in (p for p in poles if p.imag > 0.0):
        dist = [abs(q - p.conjugate()) for q in lower]
        i = min(range(len(lower)), key=dist.__getitem__, default=None)
        if i is not None and dist[i] <= 1e-9 * max(1.0, abs(p)):
            lower.pop(i)
            factors.append([1.0, -2.0 * p.real, p.real * p.real + p.imag * p.imag])
        elif abs(p.imag) <= 1e-9 * max(1.0, abs(p)):      # real up to rounding (np.roots of a double root)
            factors.append([1.0, -p.real])
        else:
            raise DesignError("complex poles must come in conjugate pairs")
    for q in lower:
        if abs(q.imag) > 1e-9 * max(1.0, abs(q)):
            raise DesignError("complex poles must come in conjugate pairs")
        factors.append([1.0, -q.real])
    c = [1.0]
    for f in factors:
        c = [math.fsum([c[i - k] * f[k] for k in range(len(f)) if 0 <= i - k < len(c)])
             for i in range(len(c) + len(f) - 1)]
    return c[1:][::-1]


@dataclass
class Design(PlantSizes):
    """A complete design for one plant.

    Attributes
    ----------
    plant : IOPlant
    K : list of float, length n
    Q, P : ndarray, n x n
        P P A_m + A_m^T P = -Q with A_m = A - b K.
    gamma : ndarray, p x p
    alpha : list of float, length n
        Observer polynomial s^n + alpha_1 s^(n-1) + ... + alpha_n.
    epsilon : float
    E0, Z, reference : sets
    c1, c2, c3, c4 : float
    S : float
    S_i : list of float, length p
    adapt : list of bool, length p
    theta_hat0 : list of float, length p
        Default initial estimate (must lie in Omega).
    provenance : dict
        For each named number: ``"given"``, ``"default"`` or ``"computed"``.
    saturation_search : dict or None
        The numerical search report (:func:`hgadapt.saturation_levels.search_maxima`).
    """

    plant: object
    K: list
    Q: np.ndarray
    P: np.ndarray
    gamma: np.ndarray
    alpha: list
    epsilon: float
    E0: object
    Z: object
    reference: object
    c1: float
    c2: float
    c3: float
    c4: float
    S: float
    S_i: list
    adapt: list
    theta_hat0: list
    provenance: dict = field(default_factory=dict)
    saturation_search: dict = None
    comparison: dict = field(default_factory=dict)

    @property
    def A_m(self):
        n = self.n
        A = np.diag(np.ones(n - 1), 1)
        A[-1, :] -= np.asarray(self.K)
        return A

    @property
    def Pb(self):
        return np.asarray(self.P)[:, -1].tolist()

    def data(self):
        """The :class:`~hgadapt.design_data.DesignData` (plain numbers) the sampled controller and the FMU use."""
        return DesignData.from_design(self)

    def law(self, saturate=True, adapt=None):
        """The :class:`ControlLaw` of this design (saturated unless ``saturate`` is False)."""
        return self.data().law(saturate, adapt)

    def observer(self, T, method="forward_euler", epsilon=None):
        """The discrete observer for sampling period T."""
        return self.data().observer(T, method, epsilon)

    def lyapunov(self, e, theta_tilde):
        """V = e^T P e + (1/2) theta_tilde^T Gamma^-1 theta_tilde."""
        e = np.asarray(e, dtype=float)
        tt = np.asarray(theta_tilde, dtype=float)
        return float(e @ self.P @ e + 0.5 * tt @ np.linalg.solve(self.gamma, tt))

    def report(self):
        """Every number of the design, with its provenance, as a JSON-ready dict.

        Keys: ``plant``, ``K``, ``closed_loop_poles``, ``Q``, ``P``, ``Gamma``,
        ``observer`` (alpha, epsilon, poles of the scaled error dynamics, forward-Euler
        limit on T/epsilon), ``E0``, ``Z``, ``reference``, ``c1`` .. ``c4``, ``S``,
        ``S_i``, ``adapt``, ``theta_hat0``, ``provenance``, ``saturation_search``,
        ``comparison`` (for instance the paper's levels beside the computed ones).
        """
        poles = np.linalg.eigvals(self.A_m)
        obs = observer_poles(self.alpha, self.epsilon)
        return {
            "plant": self.plant.to_dict(),
            "K": list(self.K),
            "closed_loop_poles": [[float(z.real), float(z.imag)] for z in poles],
            "Q": np.asarray(self.Q).tolist(),
            "P": np.asarray(self.P).tolist(),
            "Gamma": np.asarray(self.gamma).tolist(),
            "observer": {
                "alpha": list(self.alpha),
                "epsilon": self.epsilon,
                "error_poles": [[float(z.real), float(z.imag)] for z in obs],
                "forward_euler_max_T_over_epsilon": forward_euler_limit(self.alpha),
            },
            "E0": self.E0.to_dict(),
            "Z": None if self.Z is None else self.Z.to_dict(),
            "reference": self.reference.to_dict(),
            "c1": self.c1, "c2": self.c2, "c3": self.c3, "c4": self.c4,
            "S": self.S,
            "S_i": list(self.S_i),
            "adapt": list(self.adapt),
            "theta_hat0": list(self.theta_hat0),
            "provenance": dict(self.provenance),
            "saturation_search": self.saturation_search,
            "comparison": dict(self.comparison),
        }

    def to_json(self, path=None):
        from ._files import strict_json
        text = json.dumps(strict_json(self.report()), indent=2, allow_nan=False)
        if path is not None:
            from ._files import write_text
            write_text(path, text + "\n")
        return text


def _matrix(name, value, size, diag_from_scalar=True):
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise DesignError(f"{name} must be a number or a {size}x{size} matrix, got {value!r}") from exc
    if arr.ndim == 0 and diag_from_scalar:
        arr = float(arr) * np.eye(size)
    elif arr.ndim == 1 and arr.size == size:
        arr = np.diag(arr)
    if arr.shape != (size, size):
        raise DesignError(f"{name} must be {size}x{size} (or a scalar or a diagonal), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise DesignError(f"{name} must be finite")
    if not np.allclose(arr, arr.T, rtol=1e-12, atol=1e-12):
        raise DesignError(f"{name} must be symmetric")
    if cholesky(arr.tolist()) is None:            # not positive definite (plain floats, no LAPACK)
        raise DesignError(f"{name} must be positive definite (a gain that is not positive), got {arr.tolist()}")
    return arr


DEFAULT_EPSILON = 0.01
"""The observer's epsilon when neither the caller nor the example gives one."""


def design(plant, *, K=None, poles=None, Q=None, gamma=1.0, alpha=None, epsilon=DEFAULT_EPSILON,
           E0, c4=None, c3=None, Z=None, reference, S=None, S_i=None,
           margin=DEFAULT_MARGIN, adapt=None, theta_hat0=None, search=True,
           cover_points=4096, comparison=None):
    """Design Khalil's adaptive output-feedback controller for ``plant``.

    Parameters
    ----------
    plant : IOPlant
    K : sequence of float, length n, optional
        State-feedback gain; give either K or ``poles``.
    poles : sequence of complex, length n, optional
        Requested eigenvalues of A - b K.  Default: all at -1.
    Q : array_like, optional
        Lyapunov weight (default the identity; scalar or diagonal accepted).
    gamma : float, sequence or matrix
        Adaptation gain Gamma (diagonal for a hypercube Omega).
    alpha : sequence of float, length n, optional
        Observer polynomial (default binomial, (s + 1)^n).
    epsilon : float
        Observer parameter.
    E0 : Box, LevelSet or Ellipsoid
        Set of initial tracking errors.
    c4, c3 : float, optional
        Default c4 = 1.1 (c1 + c2); c3 defaults to the midpoint of (c1 + c2, c4).
    Z : Box, optional
        Bound on z over E1 (required when m > 0: it follows from the zero dynamics,
        Assumption 2, which hgadapt does not derive).
    reference : Box
        Bounds on [y_r, y_r', ..., y_r^(n)] (n + 1 entries).
    S, S_i : float and sequence of float, optional
        Saturation levels; computed numerically when not given.
    margin : float
        Safety margin of computed levels (default 0.1, i.e. 10 %).
    adapt : sequence of bool, optional
        Which parameters are adapted (default all).
    theta_hat0 : sequence of float, optional
        Default initial estimate (default the centre of Omega).
    search : bool
        Run the numerical search even for given levels, to report how they compare
        with the maxima over the set (default True).
    comparison : dict, optional
        Literature values to report beside the computed ones.

    Returns
    -------
    Design

    Raises
    ------
    DesignError
        For a K that does not make A - b K Hurwitz, gains that are not positive
        definite, c4 <= c1 + c2, c3 outside (c1 + c2, c4), missing Z for m > 0,
        sets of the wrong dimension, a non-positive epsilon or level, a theta_hat0
        outside Omega.
    """
    n, m, p = plant.n, plant.m, plant.p
    prov = {}
    if K is not None and poles is not None:
        raise DesignError("give K or poles, not both")
    if K is None:
        prov["K"] = "computed" if poles is not None else "default"
        K = gain_from_poles([-1.0] * n if poles is None else poles)
    else:
        prov["K"] = "given"
        try:
            K = [float(k) for k in K]
        except (TypeError, ValueError) as exc:
            raise DesignError(f"K must be {n} numbers, got {K!r}") from exc
        if len(K) != n:
            raise DesignError(f"K has {len(K)} entries; it needs n = {n}")
    A_m = np.diag(np.ones(n - 1), 1)
    A_m[-1, :] -= np.asarray(K)
    if not is_hurwitz(K[::-1]):                 # Routh, plain floats: the same verdict on every machine
        eig = np.linalg.eigvals(A_m)
        raise DesignError(f"A - b K is not Hurwitz with K = {K}: eigenvalues {np.round(eig, 6).tolist()}")

    prov["Q"] = "default" if Q is None else "given"
    Q = _matrix("Q", 1.0 if Q is None else Q, n)
    P = lyapunov_solution(A_m, Q)
    prov["P"] = "computed"

    gamma = _matrix("Gamma", gamma, p)
    prov["Gamma"] = "given"
    if plant.omega.kind == "hypercube" and not np.allclose(gamma, np.diag(np.diag(gamma))):
        raise DesignError("Gamma must be diagonal when Omega is a hypercube (eq. 15)")

    prov["alpha"] = "default" if alpha is None else "given"
    alpha = check_alpha(binomial_alpha(n) if alpha is None else alpha, n)
    if not (isinstance(epsilon, numbers.Real) and math.isfinite(epsilon) and epsilon > 0):
        raise DesignError(f"epsilon must be a positive number, got {epsilon!r}")
    if epsilon_problem(epsilon, n):
        raise DesignError(epsilon_problem(epsilon, n))
    prov["epsilon"] = "given"

    if isinstance(E0, Box):
        if E0.dim != n:
            raise DesignError(f"E0 has dimension {E0.dim}; the tracking error has n = {n} components")
    elif isinstance(E0, Ellipsoid):
        if len(E0.M) != n:
            raise DesignError(f"E0's matrix is {len(E0.M)}x{len(E0.M)}; it must be {n}x{n}")
    elif not isinstance(E0, LevelSet):
        raise DesignError("E0 must be a Box, a LevelSet or an Ellipsoid")
    c1 = E0.max_quadratic(P)
    c2 = plant.omega.c2(_inverse(gamma.tolist()))
    prov["c1"] = prov["c2"] = "computed"
    if c4 is None:
        c4 = 1.1 * (c1 + c2)
        prov["c4"] = "default"
    else:
        prov["c4"] = "given"
        if not c4 > c1 + c2:
            raise DesignError(
                f"c4 = {c4} must exceed c1 + c2 = {c1:.6g} + {c2:.6g} = {c1 + c2:.6g}: "
                "enlarge c4, shrink E0, or raise Gamma")
    if c3 is None:
        c3 = 0.5 * (c1 + c2 + c4)
        prov["c3"] = "default"
    else:
        prov["c3"] = "given"
        if not (c1 + c2 < c3 < c4):
            raise DesignError(f"c3 = {c3} must lie strictly between c1 + c2 = {c1 + c2:.6g} and c4 = {c4}")

    if m > 0:
        if Z is None:
            raise DesignError(
                f"m = {m} > 0: give Z, a bound on z = [u .. u^(m-1)] for e in E1; it follows from "
                "the zero dynamics (Assumption 2), which hgadapt cannot derive automatically")
        if Z.dim != m:
            raise DesignError(f"Z has dimension {Z.dim}; z has m = {m} components")
    elif Z is not None and Z.dim != 0:
        raise DesignError("Z must be omitted when m = 0 (there are no integrators)")
    if not isinstance(reference, Box) or reference.dim != n + 1:
        got = reference.dim if isinstance(reference, Box) else type(reference).__name__
        raise DesignError(f"reference must be a Box over [y_r .. y_r^({n})] ({n + 1} entries), got {got}")

    if adapt is None:
        adapt = [True] * p
    adapt = [bool(a) for a in adapt]
    if len(adapt) != p:
        raise DesignError(f"adapt has {len(adapt)} entries for p = {p} parameters")
    if theta_hat0 is None:
        theta_hat0 = (((np.array(plant.omega.lower) + np.array(plant.omega.upper)) / 2).tolist()
                      if plant.omega.kind == "hypercube" else [0.0] * p)
        prov["theta_hat0"] = "default"
    else:
        theta_hat0 = [float(v) for v in theta_hat0]
        prov["theta_hat0"] = "given"
        if len(theta_hat0) != p:
            raise DesignError(f"theta_hat0 has {len(theta_hat0)} entries for p = {p}")
        if not plant.omega.contains(theta_hat0, tol=1e-12):
            raise DesignError(f"theta_hat0 = {theta_hat0} lies outside Omega: start the estimate inside Omega")

    report = None
    if S is None or S_i is None or search:
        report = search_maxima(plant, K, P, c4, Z, reference, gamma=gamma, margin=margin,
                               cover_points=cover_points)
    if report is not None:
        # A computed level must be certified (rule: never emit a level below the maximum it bounds).
        computed = ([0] if S is None else []) + (list(range(1, p + 1)) if S_i is None else [])
        for j in computed:
            if not report["check_passed"][j]:
                level = "S" if j == 0 else f"S_{j}"
                last = report["history"][-1]
                raise DesignError(
                    f"{level} could not be certified: after {report['check_rounds'] - 1} refinements an "
                    f"independent cover still exceeds the maximum found ({last['check_max'][j]:.6g} > "
                    f"{last['max_found'][j]:.6g}); give {level} by hand or raise cover_points")
    if S is None:
        S = report["levels"][0]
        prov["S"] = "computed"
    else:
        prov["S"] = "given"
    if S_i is None:
        S_i = report["levels"][1:]
        prov["S_i"] = "computed"
    else:
        prov["S_i"] = "given"
    S = float(S)
    S_i = [float(s) for s in S_i]
    if not (math.isfinite(S) and S > 0):
        raise DesignError(f"S must be positive, got {S}")
    if len(S_i) != p or not all(math.isfinite(s) and s > 0 for s in S_i):
        raise DesignError(f"S_i must be {p} positive numbers, got {S_i}")

    return Design(plant=plant, K=list(K), Q=Q, P=P, gamma=gamma, alpha=alpha, epsilon=float(epsilon),
                  E0=E0, Z=Z, reference=reference, c1=float(c1), c2=float(c2), c3=float(c3),
                  c4=float(c4), S=S, S_i=S_i, adapt=adapt, theta_hat0=list(theta_hat0),
                  provenance=prov, saturation_search=report, comparison=dict(comparison or {}))
