"""Numerical saturation levels S >= max |psi| and S_i >= max |phi_i| (end of Section III).

The maxima are taken over

    e in E1 = {e^T P e <= c4},  z in Z,  yR in the reference box,  theta_hat in Omega_delta.

The paper computes them by hand, and its Conclusions call conservative hand
estimates "a potential problem".  Here:

1. a scrambled Sobol cover of the set (``cover_points`` points; E1 and a ball
   Omega_delta are covered through the unit ball, points outside it pushed
   radially onto its surface, so that the boundary, where maxima of these
   functions sit, is well covered);
2. local maximisation (SLSQP, constraints kept) from the best cover points of
   each function;
3. level = (1 + margin) * maximum found (``margin`` default 0.1);
4. a check on an independent, finer cover (``check_factor`` times more points):
   the check passes when no point of the finer cover exceeds the maximum found
   (to a relative 1e-9).  A failed check means the search missed a peak: the
   search is refined (local climbs from the check's best points, a global
   differential-evolution stage) and checked again on a new independent cover,
   up to ``rounds`` times.  ``check_passed`` says whether the last check passed;
   :func:`hgadapt.design.design` refuses to emit a computed level that failed.

Before the search, the plant functions are evaluated on the cover and their poles
sought (:func:`check_plant_functions`): a function that is non-finite or unbounded
on the set is refused (``PlantError``, naming the function and the point).

The maximum over a cover is a lower bound of the true maximum; the margin is
what turns the found maximum into an upper bound, and the check is the
evidence that the margin is not being used up by a missed peak.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import minimize
from scipy.stats import qmc

from .control_law import ControlLaw

__all__ = ["search_maxima", "DEFAULT_MARGIN"]

DEFAULT_MARGIN = 0.1


class _Domain:
    """Maps a point of the unit cube [0,1]^d onto E1 x Z x YR x Omega_delta, and back for the optimiser."""

    def __init__(self, plant, P, c4, Z, reference):
        self.n, self.m, self.p = plant.n, plant.m, plant.p
        self.omega = plant.omega
        # e = sqrt(c4) R^-1 w, |w| <= 1, with P = R^T R.
        R = np.linalg.cholesky(P).T
        self.E_map = math.sqrt(c4) * np.linalg.inv(R)
        self.z_lo = np.array(Z.lower) if self.m else np.zeros(0)
        self.z_hi = np.array(Z.upper) if self.m else np.zeros(0)
        self.r_lo = np.array(reference.lower)
        self.r_hi = np.array(reference.upper)
        if self.omega.kind == "hypercube":
            self.t_lo, self.t_hi = self.omega.bounds(enlarged=True)
            self.t_radius = None
        else:
            self.t_radius = math.sqrt(self.omega.k + self.omega.delta)
        self.dim = self.n + self.m + (self.n + 1) + self.p

    def split(self, u):
        n, m, p = self.n, self.m, self.p
        return u[:n], u[n:n + m], u[n + m:2 * n + m + 1], u[2 * n + m + 1:]

    def from_cube(self, U):
        """Rows of U in [0,1]^d to optimiser coordinates (unit ball for w, boxes, ...)."""
        out = np.empty_like(U)
        n, m, p = self.n, self.m, self.p
        w = 2.0 * U[:, :n] - 1.0
        norm = np.linalg.norm(w, axis=1, keepdims=True)
        w = np.where(norm > 1.0, w / np.maximum(norm, 1e-300), w)
        out[:, :n] = w
        out[:, n:n + m] = self.z_lo + (self.z_hi - self.z_lo) * U[:, n:n + m]
        k = 2 * n + m + 1
        out[:, n + m:k] = self.r_lo + (self.r_hi - self.r_lo) * U[:, n + m:k]
        if self.t_radius is None:
            out[:, k:] = self.t_lo + (self.t_hi - self.t_lo) * U[:, k:]
        else:
            t = 2.0 * U[:, k:] - 1.0
            tn = np.linalg.norm(t, axis=1, keepdims=True)
            out[:, k:] = np.where(tn > 1.0, t / np.maximum(tn, 1e-300), t) * self.t_radius
        return out

    def point(self, u):
        w, z, yR, th = self.split(u)
        e = self.E_map @ w
        return e.tolist(), list(z), list(yR), list(th)

    def bounds(self):
        n, m = self.n, self.m
        b = [(-1.0, 1.0)] * n
        b += list(zip(self.z_lo, self.z_hi))
        b += list(zip(self.r_lo, self.r_hi))
        if self.t_radius is None:
            b += list(zip(self.t_lo, self.t_hi))
        else:
            b += [(-self.t_radius, self.t_radius)] * self.p
        return b

    def constraints(self):
        n, k = self.n, 2 * self.n + self.m + 1
        cons = [{"type": "ineq", "fun": lambda u: 1.0 - float(u[:n] @ u[:n])}]
        if self.t_radius is not None:
            r2 = self.t_radius ** 2
            cons.append({"type": "ineq", "fun": lambda u: r2 - float(u[k:] @ u[k:])})
        return cons

    def contains(self, u, tol=1e-9):
        w, z, yR, th = self.split(u)
        if w @ w > 1 + tol:
            return False
        lo, hi = zip(*self.bounds())
        return bool(np.all(u >= np.array(lo) - tol) and np.all(u <= np.array(hi) + tol)) and (
            self.t_radius is None or th @ th <= self.t_radius ** 2 * (1 + tol))


def _values(law, dom, U):
    """|psi|, |phi_1| .. |phi_p| at each row of U (optimiser coordinates); shape (N, 1 + p)."""
    out = np.empty((U.shape[0], 1 + dom.p))
    for r, u in enumerate(U):
        psi, phi = law.psi_phi(*dom.point(u))
        out[r, 0] = abs(psi)
        out[r, 1:] = np.abs(phi)
    return out


def _fmt(v):
    return "[" + ", ".join(f"{float(a):.6g}" for a in v) + "]"


def _plant_values(plant, x, z):
    """[f0, f_1 .. f_p] at one point; PlantError names a function that raises or is not a number."""
    from .errors import PlantError
    where = f"x = {_fmt(x)}, z = {_fmt(z)}"
    out = []
    for name, fun in (("f0", plant.f0), ("f", plant.f)):
        try:
            v = fun(list(x), list(z))
            v = [float(v)] if name == "f0" else [float(a) for a in v]
        except Exception as exc:
            raise PlantError(f"{name} raised {type(exc).__name__}: {exc} at {where}, a point of the "
                             "design set E1 x Z x YR") from exc
        out.extend(v)
    return out


def _function_names(p):
    return ["f0"] + [f"f_{i + 1}" for i in range(p)]


def check_plant_functions(plant, dom, U, starts=3, pole=1e-4):
    """Refuse plant functions that are non-finite or unbounded on the design set (PlantError).

    Every point of the cover U is evaluated.  Then 1/|f0| and each 1/|f_i| are minimised
    locally from the largest cover values (near a pole 1/|f| goes smoothly to 0, where |f|
    itself is too steep to climb).  Where the minimum h is so small against its gradient g
    that 1/|f| would reach 0 within h/g < ``pole`` (in the search coordinates, of order 1),
    the function has a pole there: it is called unbounded.  A large but bounded function
    (steep growth towards the boundary, or a high narrow peak) has h/g of order 1 or a zero
    gradient at its peak, and passes.
    """
    from .errors import PlantError
    names = _function_names(plant.p)

    def at(u):
        e, z, yR, _ = dom.point(u)
        return [a + b for a, b in zip(e, yR)], z

    vals = np.empty((U.shape[0], len(names)))
    for r, u in enumerate(U):
        x, z = at(u)
        v = _plant_values(plant, x, z)
        bad = [i for i, a in enumerate(v) if not math.isfinite(a)]
        if bad:
            raise PlantError(f"{names[bad[0]]} = {v[bad[0]]} at x = {_fmt(x)}, z = {_fmt(z)}, a point of the "
                             "design set E1 x Z x YR: the plant functions must be finite there")
        vals[r] = np.abs(v)
    bounds, cons = dom.bounds(), dom.constraints()
    for j, name in enumerate(names):
        def inverse(u, j=j):
            try:
                v = abs(_plant_values(plant, *at(u))[j])
            except PlantError:
                return 0.0                                  # raised at the pole itself
            return 1.0 / v if math.isfinite(v) and v > 0 else (0.0 if v > 0 or v != v else 1e300)
        for idx in np.argsort(-vals[:, j])[:starts]:
            with np.errstate(all="ignore"):
                res = minimize(inverse, U[idx], method="SLSQP", bounds=bounds, constraints=cons,
                               options={"maxiter": 200, "ftol": 1e-15})
            if not dom.contains(res.x):
                continue
            x, z = at(res.x)
            where = f"x = {_fmt(x)}, z = {_fmt(z)}"
            v = _plant_values(plant, x, z)[j]       # raises (naming it) where the function raises
            if not math.isfinite(v):
                raise PlantError(f"{name} = {v} at {where}, a point of the design set E1 x Z x YR: "
                                 "the plant functions must be finite there")
            h0 = inverse(res.x)
            if h0 >= 1e-3:                  # |f| <= 1000 at its largest: no pole climbed here
                continue
            step = max(1e-9, 1e-3 * h0)
            grad = 0.0
            for k in range(len(res.x)):
                du = np.zeros_like(res.x)
                du[k] = step
                grad += ((inverse(res.x + du) - inverse(res.x - du)) / (2 * step)) ** 2
            if h0 < pole * math.sqrt(grad):
                raise PlantError(f"{name} is unbounded on the design set E1 x Z x YR: |{name}| reaches "
                                 f"{abs(v):.3g} near {where} and grows without bound there (a pole); "
                                 "the plant functions must be bounded there")


def _global_max(law, dom, j, seed, maxiter):
    """Differential evolution over the unit cube, mapped onto the set as the covers are; the best point."""
    from scipy.optimize import differential_evolution

    def batch(C):                                   # C: d x S candidates (vectorized DE)
        U = dom.from_cube(np.clip(C.T, 0.0, 1.0))
        v = _values(law, dom, U)[:, j]
        return -np.where(np.isfinite(v), v, 0.0)
    res = differential_evolution(batch, [(0.0, 1.0)] * dom.dim, seed=seed, maxiter=maxiter, popsize=10,
                                 tol=1e-10, polish=False, init="sobol", vectorized=True, updating="deferred")
    return dom.from_cube(np.clip(res.x, 0.0, 1.0)[None, :])[0]


def search_maxima(plant, K, P, c4, Z, reference, *, gamma, margin=DEFAULT_MARGIN,
                  cover_points=4096, check_factor=4, starts=6, seed=0, rounds=3):
    """Numerical maxima of |psi| and |phi_i| over E1 x Z x YR x Omega_delta.

    Parameters
    ----------
    plant : IOPlant
    K : sequence of float, length n
    P : ndarray, n x n
    c4 : float
    Z : Box or None
        Bound on z (required when m > 0).
    reference : Box
        Bounds on [y_r .. y_r^(n)], dimension n + 1.
    gamma : array_like, p x p
        Only needed to build the law object; it does not enter psi or phi.
    margin : float
        Relative safety margin of the levels.
    cover_points : int
        Sobol points of the search cover (rounded up to a power of two).
    check_factor : int
        The check cover has ``check_factor`` times more points, independently scrambled.
    starts : int
        Local maximisations per function.
    seed : int
    rounds : int
        Refinements allowed after a failed check.

    Returns
    -------
    dict
        ``names`` (psi, phi_1..), ``max_found``, ``levels``, ``check_max``,
        ``check_points``, ``cover_points``, ``margin``, ``check_passed`` (list of bool),
        ``check_rounds`` (checks run), ``history`` (per check: its maxima, the maxima found
        so far, the functions that failed), ``argmax`` (e, z, yR, theta_hat at each maximum).
    """
    Pb = np.asarray(P)[:, -1]
    law = ControlLaw(plant, K, Pb, None, None, gamma)
    dom = _Domain(plant, np.asarray(P), c4, Z, reference)
    m_cover = int(math.ceil(math.log2(max(cover_points, 2))))
    U = dom.from_cube(qmc.Sobol(dom.dim, scramble=True, seed=seed).random_base2(m_cover))
    check_plant_functions(plant, dom, U)
    vals = _values(law, dom, U)
    nfun = 1 + plant.p
    best = vals.max(axis=0)
    best_u = [U[int(np.argmax(vals[:, j]))] for j in range(nfun)]

    bounds, cons = dom.bounds(), dom.constraints()

    def objective(j):
        def fun(u):
            psi, phi = law.psi_phi(*dom.point(u))
            v = psi if j == 0 else phi[j - 1]
            return -abs(v) if math.isfinite(v) else 0.0
        return fun

    def climb(j, points):
        fun = objective(j)
        for u0 in points:
            res = minimize(fun, u0, method="SLSQP", bounds=bounds, constraints=cons,
                           options={"maxiter": 200, "ftol": 1e-12})
            if dom.contains(res.x) and -res.fun > best[j]:
                best[j] = -res.fun
                best_u[j] = res.x.copy()

    for j in range(nfun):
        climb(j, U[np.argsort(-vals[:, j])[:starts]])

    # Certification: an independent cover, check_factor times finer, must not exceed the maximum
    # found.  Where it does, the search is refined (local climbs from the check's best points and a
    # global differential-evolution stage) and checked again on a new independent cover.
    m_check = int(math.ceil(math.log2(max(cover_points * check_factor, 2))))
    history = []
    check_max = np.zeros(nfun)
    for r in range(rounds + 1):
        Uc = dom.from_cube(qmc.Sobol(dom.dim, scramble=True, seed=seed + 7919 * (r + 1)).random_base2(m_check))
        cvals = _values(law, dom, Uc)
        check = cvals.max(axis=0)
        check_max = np.maximum(check_max, check)
        failed = [j for j in range(nfun) if not check[j] <= best[j] * (1 + 1e-9)]
        history.append({"check_max": [float(v) for v in check], "max_found": [float(v) for v in best],
                        "failed": [int(j) for j in failed]})
        if not failed or r == rounds:
            break
        for j in failed:
            best[j] = check[j]
            best_u[j] = Uc[int(np.argmax(cvals[:, j]))].copy()
            climb(j, Uc[np.argsort(-cvals[:, j])[:2 * starts]])
            climb(j, [_global_max(law, dom, j, seed + r, maxiter=40 * (r + 1))])
    passed = [j not in history[-1]["failed"] for j in range(nfun)]
    levels = [(1.0 + margin) * float(v) for v in best]
    names = ["psi"] + [f"phi_{i + 1}" for i in range(plant.p)]
    argmax = []
    for j in range(nfun):
        e, z, yR, th = dom.point(best_u[j])
        argmax.append({"e": e, "z": z, "yR": yR, "theta_hat": th})
    return {
        "names": names,
        "max_found": [float(v) for v in best],
        "check_max": [float(v) for v in check_max],
        "levels": levels,
        "margin": float(margin),
        "cover_points": int(2 ** m_cover),
        "check_points": int(2 ** m_check),
        "check_passed": passed,
        "check_rounds": len(history),
        "history": history,
        "argmax": argmax,
    }
