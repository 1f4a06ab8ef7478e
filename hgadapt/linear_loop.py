"""The origin-linearised sampled output-feedback loop, and the upper edge of epsilon it predicts.

Khalil's results hold "for epsilon small enough".  As epsilon grows the observer is no longer much
faster than the loop it serves: the fast loop from the estimation error through the law back into
y^(n) loses its margin, the error stops shrinking like epsilon and the loop finally oscillates.
This module gives that edge a number: the top of the band of epsilon over which the closed loop,
linearised about its equilibrium at the origin (y = y_r = 0, theta_hat = theta) and sampled exactly
as the controller FMU samples it, is stable (:func:`upper_edge`; barely stable windows outside the
band, where T/eps is several, do not count).

The sampled loop, one sampling period T (``hgadapt.sampled``: y sampled at t_k, u held over
[t_k, t_k+1), no computation delay):

    e1_k  = C xi_k                                  (y_r = 0)
    q_k   = F q_k-1 + G0 e1_k + G1 e1_k-1           (the discrete observer, :mod:`hgadapt.observer`)
    v_k   = J_e D q_k + J_z z_k                     (D = diag(eps^-(i-1)): e_hat = D q)
    u_k   = z_1,k (m > 0) or v_k (m = 0)
    xi_k+1 = A_d xi_k + B_d u_k                     (the physical plant, zero-order hold over T)
    z_k+1  = Phi z_k + Gam v_k                      (the controller's exact integrator chain)

with C, A_d, B_d from the physical plant's Jacobians at its equilibrium (central differences of
``output`` and ``rhs``, then the exact zero-order-hold discretization), and J_e, J_z the Jacobians of
the one control law (:class:`hgadapt.control_law.ControlLaw`, unsaturated) at e = 0, yR = 0,
theta_hat = theta.  The state (xi, q, e1, z) of the map is advanced by one matrix M; the loop is
stable iff the spectral radius of M is below 1.

theta_hat is held at theta: at the origin the adaptation's regressor e^T P b vanishes, so it adds
only an eigenvalue at 1 (no excitation, no drift) that says nothing about the fast loop.  The
saturation is inactive at the origin.  Because the real loop runs along the reference, not at the
origin, and saturates, the linear edge is a **necessary** bound: above it the loop cannot be in the
high-gain regime; below it, it need not be (measure it: :mod:`hgadapt.cosim.limits`).

Pure mathematics (numpy, scipy); no FMI import.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm
from scipy.optimize import root

from .errors import DesignError
from .observer import METHODS, ObserverDiscretization

__all__ = ["LinearLoop", "equilibrium", "upper_edge"]


def _jacobian(fun, x0, rel=1e-6):
    """Central-difference Jacobian of fun: R^k -> R^j at x0 (an array of shape (j, k))."""
    x0 = np.asarray(x0, dtype=float)
    f0 = np.atleast_1d(np.asarray(fun(x0), dtype=float))
    J = np.empty((f0.size, x0.size))
    for i in range(x0.size):
        h = rel * max(1.0, abs(x0[i]))
        xp, xm = x0.copy(), x0.copy()
        xp[i] += h
        xm[i] -= h
        J[:, i] = (np.atleast_1d(np.asarray(fun(xp), dtype=float))
                   - np.atleast_1d(np.asarray(fun(xm), dtype=float))) / (2.0 * h)
    return J


def equilibrium(physical, params=None):
    """The physical plant's rest point with y = 0: ``(xi_star, u_star)``.

    Solves rhs(xi, u) = 0, output(xi) = 0 from ``initial_state(0)`` and u = 0.

    Raises
    ------
    DesignError
        When no such rest point is found (the message says where the search ended).
    """
    prm = dict(physical.params)
    prm.update(params or {})
    xi0 = [float(v) for v in physical.initial_state(0.0)]
    N = len(xi0)

    def residual(w):
        xi, u = list(w[:N]), float(w[N])
        return list(physical.rhs(xi, u, prm)) + [physical.output(xi)]
    try:
        sol = root(residual, xi0 + [0.0], method="hybr", options={"xtol": 1e-13})
    except (ArithmeticError, ValueError) as exc:
        raise DesignError(f"the plant has no rest point with y = 0 that hgadapt can find ({exc})") from exc
    res = np.asarray(residual(sol.x), dtype=float)
    scale = max(1.0, float(np.max(np.abs(sol.x))))
    if not (np.all(np.isfinite(sol.x)) and float(np.max(np.abs(res))) <= 1e-9 * scale):
        raise DesignError("the plant has no rest point with y = 0 that hgadapt can find (the search ended at "
                          f"xi = {np.round(sol.x[:N], 6).tolist()}, u = {sol.x[N]:.6g} with residual "
                          f"{float(np.max(np.abs(res))):.3g}); the upper edge of epsilon is not predicted")
    return [float(v) for v in sol.x[:N]], float(sol.x[N])


class LinearLoop:
    """The origin-linearised sampled loop of one design, plant and true theta.

    Parameters
    ----------
    design : Design
    physical : PhysicalPlant
    theta : sequence of float, length p
        True parameters (theta_hat is held there).
    method : str
        Observer discretization.
    params : dict, optional
        Physical parameters overriding the plant's defaults.

    The Jacobians are computed once; :meth:`matrix` and :meth:`spectral_radius` then take any
    (epsilon, T).
    """

    def __init__(self, design, physical, theta, method="forward_euler", params=None):
        if method not in METHODS:
            raise DesignError(f"unknown observer method {method!r}: choose one of {', '.join(METHODS)}")
        self.design, self.physical, self.method = design, physical, method
        self.n, self.m = design.n, design.m
        prm = dict(physical.params)
        prm.update(params or {})
        xi_s, u_s = equilibrium(physical, prm)
        self.xi_star, self.u_star = xi_s, u_s
        N = len(xi_s)
        self.A_p = _jacobian(lambda w: physical.rhs(list(w[:N]), float(w[N]), prm), xi_s + [u_s])
        self.B_p, self.A_p = self.A_p[:, N:], self.A_p[:, :N]
        self.C = _jacobian(lambda xi: [physical.output(list(xi))], xi_s)
        n, m = self.n, self.m
        law = design.law(saturate=False)
        self.z_star = [u_s] + [0.0] * (m - 1) if m else []
        th = [float(t) for t in theta]
        yR = [0.0] * (n + 1)

        def psi(w):
            return [law.psi_phi(list(w[:n]), list(w[n:]), yR, th)[0]]
        J = _jacobian(psi, [0.0] * n + self.z_star)
        self.J_e, self.J_z = J[:, :n], J[:, n:]
        self.v_star = psi(np.array([0.0] * n + self.z_star))[0]
        self.alpha = list(design.alpha)

    def matrix(self, epsilon, T, delay=0):
        """M of the state (xi, q, e1, z, w) over one sampling period.

        ``delay`` d > 0 (whole steps) holds the controller's u for d periods before it reaches
        the plant, as the master's delayed connection controller.u -> plant.u does; w are the d
        values in flight.
        """
        n, m = self.n, self.m
        d = int(delay)
        if d != delay or d < 0:
            raise DesignError(f"delay must be a whole number of steps >= 0, got {delay!r}")
        N = self.A_p.shape[0]
        obs = ObserverDiscretization(self.alpha, float(epsilon), float(T), self.method)
        F, G0, G1 = np.array(obs.F), np.array(obs.G0).reshape(n, 1), np.array(obs.G1).reshape(n, 1)
        Dinv = np.diag([float(epsilon) ** -i for i in range(n)])
        # Exact zero-order hold of the plant: expm of [[A, B], [0, 0]] T.
        aug = np.zeros((N + 1, N + 1))
        aug[:N, :N], aug[:N, N:] = self.A_p, self.B_p
        E = expm(aug * T)
        A_d, B_d = E[:N, :N], E[:N, N:]
        # Exact integrator chain z' = [z_2 .. z_m, v] over T with v held.
        Phi = np.array([[T ** (j - i) / math.factorial(j - i) if j >= i else 0.0 for j in range(m)]
                        for i in range(m)]).reshape(m, m)
        Gam = np.array([[T ** (m - i) / math.factorial(m - i)] for i in range(m)]).reshape(m, 1)
        # Columns: xi (N), q_prev (n), e1_prev (1), z (m), w (d: u_k-1 .. u_k-d).
        size = N + n + 1 + m + d
        ix, iq, ie = slice(0, N), slice(N, N + n), slice(N + n, N + n + 1)
        iz, iw = slice(N + n + 1, N + n + 1 + m), N + n + 1 + m
        Q = np.zeros((n, size))                     # q_k as a function of the state
        Q[:, ix] = G0 @ self.C
        Q[:, iq] = F
        Q[:, ie] = G1
        V = self.J_e @ Dinv @ Q                     # v_k
        V[:, iz] += self.J_z
        U = V.copy() if m == 0 else np.zeros((1, size))
        if m:
            U[0, N + n + 1] = 1.0                   # u_k = z_1
        M = np.zeros((size, size))
        M[ix, ix] = A_d
        if d:
            M[ix, iw + d - 1] += B_d[:, 0]          # the plant gets u_k-d
            M[iw, :] = U[0]                         # w_1 <- u_k
            for j in range(1, d):
                M[iw + j, iw + j - 1] = 1.0         # w_j+1 <- w_j
        else:
            M[ix, :] += B_d @ U
        M[iq, :] = Q
        M[ie, ix] = self.C
        if m:
            M[iz, iz] = Phi
            M[iz, :] += Gam @ V
        return M

    def spectral_radius(self, epsilon, T, delay=0):
        """Largest |eigenvalue| of :meth:`matrix` (inf where the matrix is not finite)."""
        M = self.matrix(epsilon, T, delay)
        if not np.all(np.isfinite(M)):
            return math.inf
        return float(np.max(np.abs(np.linalg.eigvals(M))))

    def stable(self, epsilon, T, delay=0):
        return self.spectral_radius(epsilon, T, delay) < 1.0


def upper_edge(loop, *, ratio=None, T=None, eps_min, eps_max, points=80, rtol=1e-4, delay=0):
    """The top of the linearised loop's stable band in [eps_min, eps_max]: the predicted upper edge of epsilon.

    Exactly one of ``ratio`` (T = ratio * epsilon: the limits' runs) or ``T`` (a fixed sampling
    period: a sweep's row) is given; ``delay`` as in :meth:`LinearLoop.matrix`.  A log grid of
    ``points`` values is split into runs of stable epsilons.  The band is the longest run (of two
    as long, the higher): the high-gain regime, where the loop's eigenvalues are the
    state-feedback loop's and the observer's, spans decades of epsilon.  Its edge is the top of
    that run, pinned to ``rtol`` by bisection between it and the unstable grid point above.

    The stable set need not be one interval.  Where T/eps is several (a fixed T and a small
    epsilon for the zero-order-hold observer, which stays bounded for any T/eps; or a ratio at
    the forward-Euler limit and a large epsilon) the loop's radius swings about 1 and it has
    narrow, barely stable windows (radius within 1e-4 of 1) between unstable bands: Example 3 at
    T = 0.00398 with zoh is stable at eps = 0.00076 alone below its band 0.014 .. 0.315.  Such
    windows are not the high-gain regime and do not set the edge; they are reported in
    ``windows``.  Do not start far below the design's epsilon at a fixed ratio: where T is tiny
    the slow modes' eigenvalues lie within rounding of 1.

    Returns
    -------
    dict
        ``edge`` (the top of the band; None when the band reaches eps_max or no grid point is
        stable), ``stable_from`` (the band's smallest grid epsilon; None if none is stable),
        ``stable_to_end`` (True when the band reaches eps_max), ``windows`` (the other stable
        runs, ``[first, last]`` grid epsilons, lowest first), ``spectral_radius`` (at the edge),
        ``ratio``, ``T``.
    """
    if (ratio is None) == (T is None):
        raise ValueError("give exactly one of ratio and T")
    period = (lambda e: ratio * e) if ratio is not None else (lambda e: T)
    grid = [float(e) for e in np.geomspace(eps_min, eps_max, points)]
    stable = [loop.stable(e, period(e), delay) for e in grid]
    runs, i = [], 0                              # (first, last) grid indices of the stable runs
    while i < len(grid):
        if stable[i]:
            j = i
            while j + 1 < len(grid) and stable[j + 1]:
                j += 1
            runs.append((i, j))
            i = j + 1
        else:
            i += 1
    out = {"edge": None, "stable_from": None, "stable_to_end": False, "windows": [],
           "spectral_radius": None, "ratio": ratio, "T": T}
    if not runs:
        return out
    band = max(range(len(runs)), key=lambda k: (runs[k][1] - runs[k][0], k))
    top_first, top_last = runs[band]
    out["stable_from"] = grid[top_first]
    out["windows"] = [[grid[a], grid[b]] for k, (a, b) in enumerate(runs) if k != band]
    if top_last == len(grid) - 1:
        out["stable_to_end"] = True
        return out
    lo, hi = grid[top_last], grid[top_last + 1]
    while hi - lo > rtol * lo:
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if loop.stable(mid, period(mid), delay) else (lo, mid)
    out["edge"] = lo
    out["spectral_radius"] = loop.spectral_radius(lo, period(lo), delay)
    return out
