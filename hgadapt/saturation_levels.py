"""Numerical saturation levels S >= max |psi| and S_i >= max |phi_i| (end of Section III).

The maxima are taken over

    e in E1 = {e^T P e <= c4},  z in Z,  yR in the reference box,  theta_hat in Omega_delta.

The paper computes them by hand, and its Conclusions call conservative hand
estimates "a potential problem".  Here:

1. a scrambled Sobol cover of the set (``cover_points`` points of the unit cube
   [0,1]^d, mapped onto the set: E1 and a ball Omega_delta are covered through the
   unit ball, points outside it pushed radially onto its surface, so that the
   boundary, where maxima of these functions sit, is well covered);
2. local maximisation from the best cover points of each function, over the cube
   coordinates (a BFGS ascent with forward-difference gradients, then a Hooke-Jeeves
   pattern search from where it stops; both written here, see below);
3. level = (1 + margin) * maximum found (``margin`` default 0.1), rounded *up* to
   ``LEVEL_DIGITS`` significant decimal digits;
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

The same levels on every machine
--------------------------------
The levels are compiled into the controller FMU, so they must not depend on the
CPU that designed it.  An earlier version climbed with scipy's SLSQP and mapped
the covers with numpy: SLSQP's iterations go through OpenBLAS (ddot, daxpy,
dnrm2), whose kernels are chosen per CPU, and the climbs then ended on different
local maxima on different CPUs (Example 1's S was 175.18 on Haswell and Zen kernels,
163.47 on SandyBridge's, 175.08 on Prescott's).  Now every number that reaches the
result is computed by operations whose result IEEE 754 fixes exactly, in an order
fixed by this code:

- the covers: scipy's scrambled Sobol points are integers (XOR of direction
  numbers, scrambled with numpy's PCG64 stream) times 2^-30, which no CPU rounds;
- the map from the cube onto the set is plain Python floats (+, -, *, / and
  ``math.sqrt`` are correctly rounded, each a separate operation that no compiler
  fuses; sums are ``math.fsum``, exactly rounded); psi and phi are the
  :class:`~hgadapt.control_law.ControlLaw`'s own plain floats, point by point (its
  sums are Python's ``sum``, whose algorithm Python 3.12 changed: CPU-independent,
  but a design made under 3.11 may differ from one made under 3.12 before the
  rounding below);
- E1 is mapped through a Cholesky factor of P computed here in plain floats
  (not LAPACK);
- the local climbs work on the unit-cube coordinates, where the set is a box
  (no constraints left to handle): a BFGS ascent (forward differences, a
  projected step, an Armijo line search), fast where the functions are smooth,
  then a Hooke-Jeeves pattern search, which goes on where BFGS stalls (kinks of
  |psi|, bounds, the fold of the cube onto the ball's surface); both written here
  on plain floats and ``math.fsum`` (scipy's optimizers call BLAS or numpy
  reductions, and are not ours to pin down).  On Example 1, whose E1 is so large
  that its sines make |psi| and |phi_i| ripple with many local maxima, this pair
  found higher maxima than SLSQP for the four phi_i (phi_4: 2.586e9 against
  2.451e9) and 0.2 % lower for psi (158.75 against 159.08), in about half the time;
  ties between cover points are broken by their index (no SIMD sort), and the
  global stage is a differential evolution written here on ``random.Random``
  (Mersenne Twister, the same stream on every platform);
- P, c1 and c2, which define E1 and Omega's part of c4, are the same on every
  machine too (:func:`hgadapt.design.lyapunov_solution` solves for P in exact
  rational arithmetic; c1 and c2 are plain-float quadratic forms).

Nothing in the search goes through BLAS, LAPACK or numpy's SIMD loops.  What is
left outside this module's control is the plant's own functions: a plant written
with ``math`` calls the C library (glibc picks FMA or plain versions of sin, exp, ...
by CPU, which agree to within an ulp or so), and one written with numpy's
transcendental ufuncs gets their SIMD versions, which differ by CPU in the last
bits.  The rounding up to ``LEVEL_DIGITS`` significant digits is what keeps such
last-bit differences out of the FMU: a perturbation of a function's last bit
moves a converged maximum by about as much (or, rarely, turns a climb towards
another local maximum), and the rounded level changes only when the unrounded
one lies that close to a rounding boundary, about once in 1e12 levels.  Four
digits cost at most 0.1 % of extra conservatism, next to the 10 % margin.
"""

from __future__ import annotations

import heapq
import math
import random
from decimal import ROUND_CEILING, Decimal

from ._linalg import cholesky
from .control_law import ControlLaw

__all__ = ["search_maxima", "round_up", "DEFAULT_MARGIN", "LEVEL_DIGITS"]

DEFAULT_MARGIN = 0.1

LEVEL_DIGITS = 4
"""Significant decimal digits of a computed level; it is rounded up to them (:func:`round_up`)."""

_fsum, _sqrt = math.fsum, math.sqrt


def round_up(x, digits=LEVEL_DIGITS):
    """The float nearest to the smallest decimal of ``digits`` significant digits that is >= x.

    The decimal is computed exactly from the binary x, and rounding it to the nearest
    float cannot go below x (x is itself a float below it), so the result is >= x.
    Zero and non-finite values are returned unchanged.
    """
    x = float(x)
    if x == 0.0 or not math.isfinite(x):
        return x
    d = Decimal(x)
    quantum = Decimal(1).scaleb(d.adjusted() - digits + 1)
    return float(d.quantize(quantum, rounding=ROUND_CEILING))


def _upper_inverse(U):
    """The inverse of an upper-triangular matrix, by back substitution (plain floats)."""
    n = len(U)
    X = [[0.0] * n for _ in range(n)]
    for c in range(n):
        X[c][c] = 1.0 / U[c][c]
        for i in range(c - 1, -1, -1):
            X[i][c] = -_fsum([U[i][k] * X[k][c] for k in range(i + 1, c + 1)]) / U[i][i]
    return X


class _Domain:
    """Maps a point u of the unit cube [0,1]^d onto E1 x Z x YR x Omega_delta (plain floats)."""

    def __init__(self, plant, P, c4, Z, reference):
        self.n, self.m, self.p = n, m, p = plant.n, plant.m, plant.p
        omega = plant.omega
        # e = sqrt(c4) R^-1 w, |w| <= 1, with P = R^T R (R = L^T): e^T P e = c4 |w|^2.
        L = cholesky([[float(v) for v in row] for row in P])
        if L is None:
            raise ValueError("P is not positive definite")
        Rinv = _upper_inverse([[L[j][i] for j in range(n)] for i in range(n)])
        s = _sqrt(float(c4))
        self.E_rows = [[s * Rinv[i][k] for k in range(i, n)] for i in range(n)]   # row i: columns i..n-1
        self.z_lo = [float(v) for v in Z.lower] if m else []
        self.z_w = [float(b) - float(a) for a, b in zip(Z.lower, Z.upper)] if m else []
        self.r_lo = [float(v) for v in reference.lower]
        self.r_w = [float(b) - float(a) for a, b in zip(reference.lower, reference.upper)]
        if omega.kind == "hypercube":
            lo, hi = omega.bounds(enlarged=True)
            self.t_lo = [float(v) for v in lo]
            self.t_w = [float(b) - float(a) for a, b in zip(lo, hi)]
            self.t_radius = None
        else:
            self.t_radius = _sqrt(omega.k + omega.delta)
        self.dim = n + m + (n + 1) + p

    def point(self, u):
        """(e, z, yR, theta_hat), lists of floats, at the cube point u (a sequence of d floats in [0,1])."""
        n, m, p = self.n, self.m, self.p
        w = [2.0 * u[k] - 1.0 for k in range(n)]
        r2 = _fsum([a * a for a in w])
        if r2 > 1.0:                                    # outside the unit ball: onto its surface
            r = _sqrt(r2)
            w = [a / r for a in w]
        e = [_fsum([a * b for a, b in zip(row, w[i:])]) for i, row in enumerate(self.E_rows)]
        z = [a + b * c for a, b, c in zip(self.z_lo, self.z_w, u[n:n + m])]
        k = 2 * n + m + 1
        yR = [a + b * c for a, b, c in zip(self.r_lo, self.r_w, u[n + m:k])]
        if self.t_radius is None:
            th = [a + b * c for a, b, c in zip(self.t_lo, self.t_w, u[k:])]
        else:
            t = [2.0 * u[k + i] - 1.0 for i in range(p)]
            t2 = _fsum([a * a for a in t])
            if t2 > 1.0:
                r = _sqrt(t2)
                t = [a / r for a in t]
            th = [a * self.t_radius for a in t]
        return e, z, yR, th


def _cover(dim, m, seed):
    """2^m scrambled Sobol points of [0,1]^dim as lists of floats (integers times 2^-30: exact)."""
    from scipy.stats import qmc
    return qmc.Sobol(dim, scramble=True, seed=seed).random_base2(m).tolist()


def _check_seed(seed, r):
    """The seed of round r's check cover, independent of the search cover's."""
    return seed + 7919 * (r + 1)


def _top(values, k):
    """Indices of the k largest values, ties broken by the lower index (the same on every machine)."""
    return heapq.nlargest(k, range(len(values)), key=values.__getitem__)


def _abs_values(law, pt):
    """[|psi|, |phi_1| .. |phi_p|] at one point; a value that is not finite counts as +inf."""
    psi, phi = law.psi_phi(*pt)
    out = [abs(psi)] + [abs(v) for v in phi]
    return [v if v < math.inf else math.inf for v in out]      # NaN and inf -> inf


def _clip(t):
    return 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)


def _dot(a, b):
    return _fsum([x * y for x, y in zip(a, b)])


def _quasi_newton(fun, u0, f0, max_iter=200, fd=2.0 ** -24):
    """BFGS ascent of fun over [0,1]^d from u0 (fun(u0) = f0), forward-difference gradients.

    Bounds by projection: a coordinate at a bound whose gradient points outwards is held
    there for the step, and the step is clipped to the cube; a backtracking (Armijo)
    line search; the inverse-Hessian estimate is restarted when it stops giving an ascent
    direction.  Plain floats, sums by ``math.fsum``: deterministic.  Returns (u, fun(u)).
    """
    d = len(u0)

    def grad(x, fx):
        g = []
        for i in range(d):
            h = fd if x[i] + fd <= 1.0 else -fd
            y = list(x)
            y[i] = x[i] + h
            g.append((fun(y) - fx) / h)
        return g

    x, fx = list(u0), f0
    g = grad(x, fx)
    H = None                                            # inverse Hessian of -fun; None: steepest ascent
    for _ in range(max_iter):
        free = [not ((a <= 0.0 and b < 0.0) or (a >= 1.0 and b > 0.0)) for a, b in zip(x, g)]
        gf = [b if f else 0.0 for b, f in zip(g, free)]
        p = gf
        if H is not None:
            p = [_dot(H[i], gf) if free[i] else 0.0 for i in range(d)]
            if not _dot(p, gf) > 0.0:
                H, p = None, gf
        pmax = max(abs(a) for a in p)
        if pmax == 0.0:
            break
        t = 1.0 if H is not None else 0.1 / pmax        # a first step of at most 0.1 in the cube
        while True:
            y = [_clip(a + t * b) for a, b in zip(x, p)]
            fy = fun(y)
            s = [a - b for a, b in zip(y, x)]
            if fy > fx and fy >= fx + 1e-4 * _dot(g, s):
                break
            t *= 0.5
            if t * pmax < 1e-12:
                return x, fx
        gy = grad(y, fy)
        q = [a - b for a, b in zip(g, gy)]              # gradient change of -fun
        sq = _dot(s, q)
        if sq > 1e-12 * _sqrt(_dot(s, s) * _dot(q, q)):
            if H is None:
                H = [[sq / _dot(q, q) if i == j else 0.0 for j in range(d)] for i in range(d)]
            Hq = [_dot(row, q) for row in H]
            r = 1.0 / sq
            c = (1.0 + _dot(q, Hq) * r) * r
            H = [[H[i][j] + c * s[i] * s[j] - r * (Hq[i] * s[j] + s[i] * Hq[j]) for j in range(d)]
                 for i in range(d)]
        done = max(abs(a) for a in s) < 1e-10 or fy - fx <= 1e-15 * abs(fy)
        x, fx, g = y, fy, gy
        if done:
            break
    return x, fx


def _pattern(fun, u0, f0, h=0.0625, h_min=2.0 ** -30, max_evals=4000):
    """Hooke-Jeeves pattern search for a local maximum of fun over [0,1]^d, from u0 (fun(u0) = f0).

    Exploratory moves of +-h along each coordinate in turn (clipped to the cube), a
    pattern move along the last successful displacement, h halved when no move
    improves, down to ``h_min``.  Only comparisons of function values and sums of
    the current point with powers of two: deterministic.  Returns (u, fun(u)).
    """
    d = len(u0)
    count = [0]

    def f(u):
        count[0] += 1
        return fun(u)

    def explore(base, fb):
        y, fy = list(base), fb
        for i in range(d):
            old = y[i]
            for t in (old + h, old - h):
                t = _clip(t)
                if t == old:
                    continue
                y[i] = t
                ft = f(y)
                if ft > fy:
                    fy = ft
                    break
                y[i] = old
        return y, fy

    x, fx = list(u0), f0
    while h >= h_min and count[0] < max_evals:
        y, fy = explore(x, fx)
        if not fy > fx:
            h *= 0.5
            continue
        while count[0] < max_evals:                     # pattern moves while they pay
            z = [_clip(2.0 * a - b) for a, b in zip(y, x)]
            x, fx = y, fy
            y, fy = explore(z, f(z))
            if not fy > fx:
                break
    return x, fx


def _ascend(fun, u0, f0):
    """A local maximum of fun over [0,1]^d near u0: BFGS, then a pattern search from its end.

    The quasi-Newton ascent is fast where the function is smooth; the pattern search,
    started with steps of 2^-12, goes on where it stops early (kinks, bounds, the fold
    of the cube onto the ball's surface).  Returns (u, fun(u)).
    """
    u, fu = _quasi_newton(fun, u0, f0)
    return _pattern(fun, u, fu, h=2.0 ** -12, max_evals=1000)


def _evolve(fun, d, seed, generations, popsize=10, crossover=0.7):
    """Differential evolution (best/1/bin, dithered F in [0.5, 1)) maximising fun over [0,1]^d.

    Plain floats and ``random.Random(seed)``: the same population on every machine.
    Returns the best point and its value.
    """
    rng = random.Random(seed)
    size = max(5, popsize * d)
    pop = [[rng.random() for _ in range(d)] for _ in range(size)]
    fit = [fun(x) for x in pop]
    for _ in range(generations):
        b = max(range(size), key=fit.__getitem__)
        best = pop[b]
        F = 0.5 + 0.5 * rng.random()
        trials = []
        for i in range(size):
            r1 = rng.randrange(size)
            while r1 == i:
                r1 = rng.randrange(size)
            r2 = rng.randrange(size)
            while r2 == i or r2 == r1:
                r2 = rng.randrange(size)
            a, c, x = pop[r1], pop[r2], pop[i]
            jr = rng.randrange(d)
            t = [best[k] + F * (a[k] - c[k]) if (k == jr or rng.random() < crossover) else x[k]
                 for k in range(d)]
            trials.append([0.0 if v < 0.0 else (1.0 if v > 1.0 else v) for v in t])
        for i, t in enumerate(trials):
            ft = fun(t)
            if ft >= fit[i]:
                pop[i], fit[i] = t, ft
    b = max(range(size), key=fit.__getitem__)
    return pop[b], fit[b]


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


def check_plant_functions(plant, dom, U, starts=3, pole=1e-4, points=None):
    """Refuse plant functions that are non-finite or unbounded on the design set (PlantError).

    Every point of the cover U (cube points; ``points`` their images, if already mapped)
    is evaluated.  Then 1/|f0| and each 1/|f_i| are minimised locally (the pattern search
    of the levels) from the largest cover values (near a pole 1/|f| goes smoothly to 0,
    where |f| itself is too steep to climb).  Where the minimum h is so small against its
    gradient g that 1/|f| would reach 0 within h/g < ``pole`` (in the cube coordinates, of
    order 1), the function has a pole there: it is called unbounded.  A large but bounded
    function (steep growth towards the boundary, or a high narrow peak) has h/g of order 1
    or a zero gradient at its peak, and passes.
    """
    from .errors import PlantError
    names = _function_names(plant.p)

    def at(u):
        e, z, yR, _ = dom.point(u)
        return [a + b for a, b in zip(e, yR)], z

    cols = [[] for _ in names]
    for pt in (points if points is not None else map(dom.point, U)):
        e, z, yR, _ = pt
        x = [a + b for a, b in zip(e, yR)]
        v = _plant_values(plant, x, z)
        for i, a in enumerate(v):
            if not math.isfinite(a):
                raise PlantError(f"{names[i]} = {a} at x = {_fmt(x)}, z = {_fmt(z)}, a point of the "
                                 "design set E1 x Z x YR: the plant functions must be finite there")
            cols[i].append(abs(a))
    for j, name in enumerate(names):
        def inverse(u, j=j):
            try:
                v = abs(_plant_values(plant, *at(u))[j])
            except PlantError:
                return 0.0                                  # raised at the pole itself
            return 1.0 / v if math.isfinite(v) and v > 0 else (0.0 if v > 0 or v != v else 1e300)

        def neg_inverse(u, inverse=inverse):
            return -inverse(u)
        for idx in _top(cols[j], starts):
            u, _ = _ascend(neg_inverse, U[idx], neg_inverse(U[idx]))
            x, z = at(u)
            where = f"x = {_fmt(x)}, z = {_fmt(z)}"
            v = _plant_values(plant, x, z)[j]       # raises (naming it) where the function raises
            if not math.isfinite(v):
                raise PlantError(f"{name} = {v} at {where}, a point of the design set E1 x Z x YR: "
                                 "the plant functions must be finite there")
            h0 = inverse(u)
            if h0 >= 1e-3:                  # |f| <= 1000 at its largest: no pole climbed here
                continue
            step = max(1e-9, 1e-3 * h0)
            grad2 = []
            for k in range(len(u)):
                up, dn = list(u), list(u)
                up[k], dn[k] = min(1.0, u[k] + step), max(0.0, u[k] - step)
                grad2.append(((inverse(up) - inverse(dn)) / (up[k] - dn[k])) ** 2)
            if h0 < pole * _sqrt(_fsum(grad2)):
                raise PlantError(f"{name} is unbounded on the design set E1 x Z x YR: |{name}| reaches "
                                 f"{abs(v):.3g} near {where} and grows without bound there (a pole); "
                                 "the plant functions must be bounded there")


def search_maxima(plant, K, P, c4, Z, reference, *, gamma, margin=DEFAULT_MARGIN,
                  cover_points=4096, check_factor=4, starts=6, seed=0, rounds=3, digits=LEVEL_DIGITS):
    """Numerical maxima of |psi| and |phi_i| over E1 x Z x YR x Omega_delta.

    Parameters
    ----------
    plant : IOPlant
    K : sequence of float, length n
    P : n x n nested sequence or ndarray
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
    digits : int
        Significant digits the levels are rounded up to (:data:`LEVEL_DIGITS`).

    Returns
    -------
    dict
        ``names`` (psi, phi_1..), ``max_found``, ``levels``, ``level_digits``, ``check_max``,
        ``check_points``, ``cover_points``, ``margin``, ``check_passed`` (list of bool),
        ``check_rounds`` (checks run), ``history`` (per check: its maxima, the maxima found
        so far, the functions that failed), ``argmax`` (e, z, yR, theta_hat at each maximum).
    """
    P = [[float(v) for v in row] for row in P]
    law = ControlLaw(plant, K, [row[-1] for row in P], None, None, gamma)
    dom = _Domain(plant, P, c4, Z, reference)
    m_cover = int(math.ceil(math.log2(max(cover_points, 2))))
    U = _cover(dom.dim, m_cover, seed)
    points = [dom.point(u) for u in U]
    check_plant_functions(plant, dom, U, points=points)
    nfun = 1 + plant.p
    cols = list(zip(*(_abs_values(law, pt) for pt in points)))
    best = [max(c) for c in cols]
    best_u = [U[c.index(b)] for c, b in zip(cols, best)]

    def objective(j):
        def fun(u):
            psi, phi = law.psi_phi(*dom.point(u))
            v = abs(psi if j == 0 else phi[j - 1])
            return v if v < math.inf else 0.0           # NaN and inf: no climb towards them
        return fun

    def climb(j, starts_u):
        fun = objective(j)
        for u0 in starts_u:
            u, fu = _ascend(fun, u0, fun(u0))
            if fu > best[j]:
                best[j], best_u[j] = fu, u

    for j in range(nfun):
        climb(j, [U[i] for i in _top(cols[j], starts)])

    # Certification: an independent cover, check_factor times finer, must not exceed the maximum
    # found.  Where it does, the search is refined (local climbs from the check's best points and a
    # global differential-evolution stage) and checked again on a new independent cover.
    m_check = int(math.ceil(math.log2(max(cover_points * check_factor, 2))))
    history = []
    check_max = [0.0] * nfun
    for r in range(rounds + 1):
        Uc = _cover(dom.dim, m_check, _check_seed(seed, r))
        ccols = list(zip(*(_abs_values(law, dom.point(u)) for u in Uc)))
        check = [max(c) for c in ccols]
        check_max = [max(a, b) for a, b in zip(check_max, check)]
        failed = [j for j in range(nfun) if not check[j] <= best[j] * (1 + 1e-9)]
        history.append({"check_max": list(check), "max_found": list(best), "failed": failed})
        if not failed or r == rounds:
            break
        for j in failed:
            best[j] = check[j]
            best_u[j] = Uc[ccols[j].index(check[j])]
            climb(j, [Uc[i] for i in _top(ccols[j], 2 * starts)])
            u, _ = _evolve(objective(j), dom.dim, seed + r, generations=40 * (r + 1))
            climb(j, [u])
    passed = [j not in history[-1]["failed"] for j in range(nfun)]
    levels = [round_up((1.0 + margin) * v, digits) for v in best]
    names = ["psi"] + [f"phi_{i + 1}" for i in range(plant.p)]
    argmax = []
    for j in range(nfun):
        e, z, yR, th = dom.point(best_u[j])
        argmax.append({"e": e, "z": z, "yR": yR, "theta_hat": th})
    return {
        "names": names,
        "max_found": list(best),
        "check_max": list(check_max),
        "levels": levels,
        "level_digits": int(digits),
        "margin": float(margin),
        "cover_points": int(2 ** m_cover),
        "check_points": int(2 ** m_check),
        "check_passed": passed,
        "check_rounds": len(history),
        "history": history,
        "argmax": argmax,
    }
