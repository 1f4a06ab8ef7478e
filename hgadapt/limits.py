"""What a design's sampled high-gain observer predicts about its limits, and the fits that test it.

Pure mathematics (numpy; no FMI import).  The measuring side is
:mod:`hgadapt.cosim.limits` (``hgadapt limits``); the sweeps use the same fits.

Predictions, from the observer polynomial s^n + alpha_1 s^(n-1) + ... + alpha_n
alone, in r = T / epsilon:

- **Forward-Euler limit.** The forward-Euler observer is stable iff
  |1 + r lambda_i| < 1 for every root lambda_i, i.e. r < r* = min 2 |Re lambda_i| / |lambda_i|^2
  (:func:`hgadapt.observer.forward_euler_limit`; Example 2: 1, Example 3: 1/3).
  Backward Euler (1 / (1 - r lambda)), bilinear ((1 + r lambda/2) / (1 - r lambda/2))
  and the zero-order hold (exp(r lambda)) map the open left half plane into the unit
  disc: no limit (:func:`predicted_limit`; :func:`scan_limit` checks it numerically).
  This is the observer's limit; the loop's own sampling limit (a fast closed loop
  sampled too slowly) is not in it, and a measurement that finds a smaller limit
  is reported as a disagreement.
- **Peaking.** From e_hat(0) != e(0) the estimates peak like
  |e_hat_i| ~ epsilon^-(i-1) (:func:`peaking_exponents`: 0, -1, .., -(n-1)).
- **Noise.**  With measurement noise of size delta the error of the highest
  estimate has two parts: one from the signal, c1 eps, and one from the noise,
  c2 delta / eps^(n-1) (Khalil's high-gain-observer bound).  The tool measures an
  rms, and the two parts are uncorrelated, so they add in quadrature:
  err^2 = (c1 eps)^2 + (c2 delta / eps^(n-1))^2, whose minimiser is
  eps* = (sqrt(n-1) c2 delta / c1)^(1/n) (:func:`eps_star`; the additive bound's
  minimiser ((n-1) c2 delta / c1)^(1/n) is (n-1)^(1/(2n)) too large:
  2^(1/6) = 1.12 for n = 3), so log eps* against log delta has slope 1/n.
  For white noise drawn once per sample at a fixed ratio r, c2 is the observer's
  stationary noise gain (:func:`noise_gain`, the standard deviation of
  eps^(n-1) e_hat_n per unit noise); at a fixed T instead of a fixed r the noise is
  averaged over eps / T samples and the noise term becomes
  c2' delta sqrt(T / eps) / eps^(n-1) (the slope is then 2 / (2n + 1)): measure
  eps* at a fixed ratio.  c1 depends on the signals: to first order it is
  kappa(r) rms(e^(n)), kappa the discrete observer's steady-state error per unit
  eps e^(n) (:func:`observer_error_gain`); it is measured from noise-free runs, at
  the epsilon where it is used (it drifts as epsilon approaches the edge of the
  high-gain regime, :func:`asymptotic_range`), and :func:`eps_star_from_curve`
  minimises the quadrature sum with that measured noise-free curve.

Fits: :func:`fit_bound` (c0 + c1 eps + c2 delta / eps^(n-1), non-negative, in
relative error), :func:`argmin_loglog` (the measured eps* of one noise level: the
grid minimum refined by a parabola in log-log), :func:`loglog_slope`,
:func:`observed_limit` (the largest ratio of the stable prefix of a row).
:func:`verdicts` turns predicted and measured values into one line each.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from .observer import METHODS, ObserverDiscretization, forward_euler_limit

__all__ = ["predicted_limit", "spectral_radius", "scan_limit", "peaking_exponents", "noise_gain", "eps_star",
           "bound", "fit_bound", "loglog_slope", "argmin_loglog", "observed_limit", "predictions",
           "observer_error_gain", "asymptotic_range", "eps_star_from_curve", "noise_for_eps_star", "verdicts",
           "PEAKING_TOL", "SLOPE_TOL", "EPS_STAR_FACTOR", "RANGE_FACTOR"]

#: A measured peaking slope agrees when within this of -(i-1).
PEAKING_TOL = 0.3
#: The slope of log eps* against log noise agrees when within this of 1/n.
SLOPE_TOL = 0.1
#: A measured eps* agrees with the predicted one when within this factor.
EPS_STAR_FACTOR = 1.15


def predicted_limit(alpha, method):
    """The largest stable r = T / eps of the discrete observer: r* for forward Euler, inf for the others."""
    if method not in METHODS:
        raise ValueError(f"unknown observer method {method!r}: choose one of {', '.join(METHODS)}")
    return forward_euler_limit(alpha) if method == "forward_euler" else math.inf


def spectral_radius(alpha, r, method):
    """Largest |eigenvalue| of the discrete observer's F at ratio r (below 1: stable)."""
    return ObserverDiscretization(alpha, 1.0, float(r), method).spectral_radius()


def scan_limit(alpha, method, r_max=100.0, points=120):
    """The smallest r in (1e-3, r_max] with spectral radius >= 1, or None: a numerical check of the prediction.

    A log grid of ``points`` values finds the first unstable one; bisection then
    pins the crossing to a relative 1e-6.
    """
    prev = None
    for r in np.geomspace(1e-3, r_max, points):
        if spectral_radius(alpha, r, method) >= 1.0:
            if prev is None:
                return float(r)
            lo, hi = prev, float(r)
            while hi - lo > 1e-6 * hi:
                mid = 0.5 * (lo + hi)
                lo, hi = (lo, mid) if spectral_radius(alpha, mid, method) >= 1.0 else (mid, hi)
            return hi
        prev = float(r)
    return None


def peaking_exponents(n):
    """Predicted slopes of log max|e_hat_i| against log eps: 0, -1, .., -(n-1)."""
    return [0.0 - i for i in range(n)]


def noise_gain(alpha, r, method="forward_euler"):
    """Stationary standard deviation of q_i = eps^(i-1) e_hat_i for white noise of unit variance per sample.

    The observer q_k = F q_{k-1} + G0 w_k + G1 w_{k-1} driven by white w: the
    impulse response is G0, then F^(k-1) (F G0 + G1), so the covariance is
    G0 G0^T + X with X = F X F^T + b b^T, b = F G0 + G1.  The noise in e_hat_i is
    delta * gain_i / eps^(i-1).  Infinite when the discrete observer is unstable.
    """
    obs = ObserverDiscretization(alpha, 1.0, float(r), method)
    F = np.array(obs.F)
    if obs.spectral_radius() >= 1.0:
        return [math.inf] * obs.n
    G0, G1 = np.array(obs.G0), np.array(obs.G1)
    b = F @ G0 + G1
    n = obs.n
    X = np.linalg.solve(np.eye(n * n) - np.kron(F, F), np.outer(b, b).ravel()).reshape(n, n)
    cov = np.outer(G0, G0) + X
    return [float(math.sqrt(max(v, 0.0))) for v in np.diag(cov)]


def observer_error_gain(alpha, r, method="forward_euler"):
    """kappa(r): the discrete observer's steady-state error of e_hat_n per unit eps e^(n).

    For a measured output whose n-th derivative is constant (e1 = c t^n / n!) the observer's
    error e_n - e_hat_n settles to kappa eps c; a signal whose n-th derivative varies slowly
    against the observer gives an error of about kappa eps e^(n)(t), so the noise-free error's
    c1 is, to first order, kappa rms(e^(n)).  (The lower estimates' errors may grow for such a
    signal, forward Euler's lag of one sample; only the n-th matters here.)

    Computed exactly (eps = 1, T = r): the error eta_k = x(t_k) - q_k obeys
    eta_k = F eta_k-1 + d_k with d_k a polynomial in k; its particular solution is a polynomial
    in k, found by matching coefficients from the top degree down.

    Returns None when the discrete observer is unstable at r, or when the n-th error is not
    constant (zoh's bias: it treats the samples as a staircase).  Well conditioned for the ratios
    ``hgadapt limits`` runs (r of order r*); as r -> 0 the coefficients grow like r^-n and the
    value tends to the continuous observer's alpha_(n-1) / alpha_n, which is the answer there.
    """
    obs = ObserverDiscretization(alpha, 1.0, float(r), method)
    if obs.spectral_radius() >= 1.0:
        return None
    n = obs.n
    F, G0, G1 = np.array(obs.F), np.array(obs.G0), np.array(obs.G1)

    def x_true(t):                  # [e1, e1', .., e1^(n-1)] of e1 = t^n / n!
        return np.array([t ** (n - i) / math.factorial(n - i) for i in range(n)])
    ks = np.arange(n + 1, dtype=float)
    d = np.array([x_true(k * r) - F @ x_true((k - 1) * r) - G0 * x_true(k * r)[0] - G1 * x_true((k - 1) * r)[0]
                  for k in ks])                                     # (n + 1) x n
    V = np.vander(ks, n + 1, increasing=True)
    dc = np.linalg.solve(V, d)                                      # dc[j]: coefficient of k^j
    inv = np.linalg.inv(np.eye(n) - F)
    c = [None] * (n + 1)
    for i in range(n, -1, -1):
        rhs = dc[i] + F @ sum((math.comb(j, i) * (-1) ** (j - i) * c[j] for j in range(i + 1, n + 1)),
                              np.zeros(n))
        c[i] = inv @ rhs
    kappa = float(abs(c[0][-1]))
    if any(abs(c[j][-1]) > 1e-6 * max(kappa, 1e-300) for j in range(1, n + 1)):
        return None
    return kappa


def eps_star(c1, c2, noise, n):
    """Minimiser of the rms error sqrt((c1 eps)^2 + (c2 delta / eps^(n-1))^2): (sqrt(n-1) c2 delta / c1)^(1/n).

    None when undefined (n < 2: the noise part does not grow as epsilon shrinks, so the error is
    smallest at the smallest epsilon; or a coefficient that is not positive).
    """
    if n < 2 or not (c1 > 0 and c2 > 0 and noise > 0):
        return None
    return float((math.sqrt(n - 1) * c2 * noise / c1) ** (1.0 / n))


def bound(eps, noise, n, c1, c2, c0=0.0, quadrature=False):
    """The error model: c0 + c1 eps + c2 delta / eps^(n-1), or with ``quadrature`` the rms sum
    sqrt(c0^2 + (c1 eps)^2 + (c2 delta / eps^(n-1))^2) of uncorrelated parts."""
    eps = np.asarray(eps, dtype=float)
    if quadrature:
        return np.sqrt(c0 ** 2 + (c1 * eps) ** 2 + (c2 * noise * eps ** (1 - n)) ** 2)
    return c0 + c1 * eps + c2 * noise * eps ** (1 - n)


def fit_bound(eps, noise, err, n, floor=False, quadrature=False):
    """Fit err ~ c0 + c1 eps + c2 delta / eps^(n-1) with c_k >= 0, least squares in relative error.

    With ``quadrature`` the model is the rms sum err^2 ~ c0^2 + (c1 eps)^2 + (c2 delta / eps^(n-1))^2
    (uncorrelated parts, :func:`bound`), fitted linearly in the squares, in relative error of err^2.

    Parameters
    ----------
    eps, noise, err : sequences of equal length (one entry per run)
    n : int
    floor : bool
        Include the constant c0 (a floor that does not depend on epsilon, such as
        the adaptation transient in a tracking error); otherwise c0 = 0.

    Returns
    -------
    dict
        ``c0``, ``c1``, ``c2``, ``rms_rel_residual`` (root mean square of
        (fit - err) / err) and ``points``; None when fewer than two finite positive points.
    """
    eps = np.asarray(eps, dtype=float)
    noise = np.asarray(noise, dtype=float)
    err = np.asarray(err, dtype=float)
    ok = np.isfinite(eps) & np.isfinite(noise) & np.isfinite(err) & (err > 0) & (eps > 0)
    if np.count_nonzero(ok) < 2:
        return None
    eps, noise, err = eps[ok], noise[ok], err[ok]
    cols = [np.ones_like(eps), eps, noise * eps ** (1 - n)]
    if quadrature:
        cols, err = [c ** 2 for c in cols], err ** 2
    names = ["c0", "c1", "c2"]
    use = [1, 2] if not floor else [0, 1, 2]
    A = np.column_stack([cols[k] / err for k in use])
    y = np.ones_like(err)
    best = None
    # Non-negative least squares by enumerating the active sets (at most 3 unknowns).
    for size in range(len(use), 0, -1):
        for subset in itertools.combinations(range(len(use)), size):
            coef, *_ = np.linalg.lstsq(A[:, subset], y, rcond=None)
            if np.any(coef < 0):
                continue
            res = float(np.sum((A[:, subset] @ coef - y) ** 2))
            if best is None or res < best[0] - 1e-15:
                full = np.zeros(len(use))
                full[list(subset)] = coef
                best = (res, full)
    out = {"c0": 0.0, "c1": 0.0, "c2": 0.0}
    if best is not None:
        for k, c in zip(use, best[1]):
            out[names[k]] = float(math.sqrt(c) if quadrature else c)
        out["rms_rel_residual"] = float(math.sqrt(best[0] / len(err)))
    else:
        out["rms_rel_residual"] = math.nan
    out["points"] = int(len(err))
    return out


def loglog_slope(x, y):
    """Least-squares slope of log y against log x over the finite positive pairs (None for fewer than 2)."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    ok = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
    if np.count_nonzero(ok) < 2 or np.ptp(np.log(x[ok])) == 0:
        return None
    return float(np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)[0])


def argmin_loglog(eps, err):
    """The measured minimiser of err over an epsilon grid: ``(eps_star, interior)``.

    The grid minimum, refined by the vertex of a parabola through it and its two
    neighbours in (log eps, log err) (kept within the neighbours).  ``interior`` is
    False when the minimum lies at an end of the grid (then eps_star is that end:
    the true minimiser lies beyond it).  (None, False) without finite points.
    """
    eps = np.asarray(eps, dtype=float)
    err = np.asarray(err, dtype=float)
    ok = np.isfinite(err) & (err > 0)
    if not np.any(ok):
        return None, False
    order = np.argsort(eps)
    eps, err, ok = eps[order], err[order], ok[order]
    idx = np.flatnonzero(ok)
    eps, err = eps[idx], err[idx]
    k = int(np.argmin(err))
    if k == 0 or k == len(err) - 1:
        return float(eps[k]), False
    x = np.log(eps[k - 1:k + 2])
    y = np.log(err[k - 1:k + 2])
    a, b, _ = np.polyfit(x, y, 2)
    if a <= 0:
        return float(eps[k]), True
    xv = min(max(-b / (2 * a), x[0]), x[2])
    return float(math.exp(xv)), True


def observed_limit(ratios, stable):
    """Of one row (a T, a method): ``(last_stable, first_unstable, step)`` over ascending ratios.

    last_stable is the largest ratio of the stable prefix (None when the smallest
    already fails), first_unstable the ratio after it (None when every run is
    stable), step the grid step between them (or the last step of the grid).
    """
    pairs = sorted(zip((float(r) for r in ratios), stable))
    rs = [r for r, _ in pairs]
    last, first = None, None
    for r, s in pairs:
        if s:
            last = r
        else:
            first = r
            break
    if len(rs) < 2:
        step = None
    elif first is not None and last is not None:
        step = first - last
    elif first is not None:
        step = rs[1] - rs[0]
    else:
        step = rs[-1] - rs[-2]
    return last, first, step


def predictions(alpha, n, methods=METHODS, ratio=None):
    """Everything predicted from the observer polynomial before anything runs.

    Returns
    -------
    dict
        ``observer_polynomial`` ([1, alpha_1, .., alpha_n]), ``observer_roots``
        ([re, im] pairs), ``forward_euler_r_star``, ``limit_by_method`` (method ->
        largest stable T/eps, None for no limit), ``scan_limit_by_method`` (the
        numerical check: first r up to 100 with spectral radius >= 1, None for none),
        ``peaking_exponents``, ``eps_star_exponent`` (1/n) and, when ``ratio`` is
        given, ``noise_ratio`` and ``noise_gain`` (method -> gains of q_1 .. q_n at
        that ratio; c2 of the bound is the last).
    """
    alpha = [float(a) for a in alpha]
    roots = np.roots([1.0] + alpha)
    out = {"observer_polynomial": [1.0] + alpha,
           "observer_roots": [[float(z.real), float(z.imag)] for z in sorted(roots, key=lambda z: (z.real, z.imag))],
           "forward_euler_r_star": forward_euler_limit(alpha),
           "limit_by_method": {}, "scan_limit_by_method": {},
           "peaking_exponents": peaking_exponents(n), "eps_star_exponent": 1.0 / n}
    for m in methods:
        lim = predicted_limit(alpha, m)
        out["limit_by_method"][m] = None if math.isinf(lim) else lim
        out["scan_limit_by_method"][m] = scan_limit(alpha, m)
    if ratio is not None:
        out["noise_ratio"] = float(ratio)
        out["noise_gain"] = {m: noise_gain(alpha, ratio, m) for m in methods}
    return out


#: The asymptotic (high-gain) range: the noise-free error of e_hat_n over epsilon stays within this
#: factor of its small-epsilon value.
RANGE_FACTOR = 2.0


def asymptotic_range(eps, err, usable, factor=None):
    """Where a noise-free scan is in the high-gain regime: error / eps within ``factor`` of its small-eps value.

    The range is the longest run of consecutive scan points (ties: the one at smaller epsilon),
    each usable, whose error / eps stays within ``factor`` of the run's first (smallest-epsilon)
    point.  Above it the loop leaves the high-gain regime; below it, if anything lies below, the
    error has stopped shrinking like epsilon for another reason (for n >= 3 at tiny epsilon, the
    rounding of e_hat_n = q_n / eps^(n-1): finite word length).

    Parameters
    ----------
    eps, err : sequences of float
        The scan's epsilons and the noise-free rms error of e_hat_n at each.
    usable : sequence of bool
        The run did not fail, did not diverge and never saturated in its window.
    factor : float
        Default :data:`RANGE_FACTOR`.

    Returns
    -------
    dict
        ``lo``, ``edge`` (the smallest and largest epsilon of the range), ``c1_small`` (error /
        eps at ``lo``), ``first_outside`` (the first scan point past the edge, None when the range
        reaches the end of the scan), ``reason`` (why that point is outside, in words),
        ``below`` (the scan points below ``lo``) and ``below_reason``, ``factor``, ``points``
        (per scan point: eps, c1 = error / eps, inside).  ``lo`` and ``edge`` are None when no
        point is usable.
    """
    factor = RANGE_FACTOR if factor is None else float(factor)
    rows = sorted(zip((float(e) for e in eps), err, usable), key=lambda r: r[0])
    c1s = [v / e if (ok and v is not None and math.isfinite(v) and v > 0) else None for e, v, ok in rows]
    best = None
    for i, ref in enumerate(c1s):
        if ref is None:
            continue
        j = i
        while j + 1 < len(rows) and c1s[j + 1] is not None and ref / factor <= c1s[j + 1] <= ref * factor:
            j += 1
        if best is None or j - i > best[1] - best[0]:
            best = (i, j)
    out = {"lo": None, "edge": None, "c1_small": None, "first_outside": None, "reason": None,
           "below": [], "below_reason": None, "factor": factor, "points": []}

    def why(k, ref):
        e, v, ok = rows[k]
        if not ok:
            return "the run failed, diverged or saturated"
        if c1s[k] is None:
            return "no finite error"
        return (f"error / eps = {c1s[k]:.3g} is {c1s[k] / ref:.3g} x the range's small-eps value {ref:.3g} "
                f"(the range allows {factor:g} x)")
    if best is not None:
        i, j = best
        ref = c1s[i]
        out.update(lo=rows[i][0], edge=rows[j][0], c1_small=ref)
        if j + 1 < len(rows):
            out["first_outside"], out["reason"] = rows[j + 1][0], why(j + 1, ref)
        if i > 0:
            out["below"] = [r[0] for r in rows[:i]]
            out["below_reason"] = why(i - 1, ref) + (": below the range the error no longer shrinks like "
                                                      "epsilon (finite word length, or another floor)")
    else:
        out["reason"] = "no scan point is usable (every run failed, diverged or saturated)"
    for k, (e, _, _) in enumerate(rows):
        out["points"].append({"eps": e, "c1": c1s[k],
                              "inside": best is not None and best[0] <= k <= best[1]})
    return out


def _loglog_interp(x, xs, ys):
    """ys(x) by linear interpolation in log-log (held constant beyond the ends)."""
    return float(np.exp(np.interp(math.log(x), np.log(xs), np.log(ys))))


def eps_star_from_curve(eps, err0, c2, noise, n, lo=None, hi=None):
    """The minimiser of sqrt(err0(eps)^2 + (c2 delta / eps^(n-1))^2) with err0 the measured noise-free error.

    err0 is interpolated in log-log between the given points, so c1 = err0 / eps is taken where
    the minimum lies rather than averaged over a grid.  ``lo``, ``hi`` bound the search (default
    the points' range).  Returns ``(eps_star, c1_at_eps_star)``, or (None, None) for n < 2 or no
    positive points.
    """
    pts = sorted((float(e), float(v)) for e, v in zip(eps, err0) if v is not None and v > 0 and math.isfinite(v))
    if n < 2 or not pts or not (c2 > 0 and noise > 0):
        return None, None
    xs, ys = [p[0] for p in pts], [p[1] for p in pts]
    lo = xs[0] if lo is None else lo
    hi = xs[-1] if hi is None else hi
    grid = np.geomspace(lo, hi, 2001)
    total = [math.hypot(_loglog_interp(e, xs, ys), c2 * noise * e ** (1 - n)) for e in grid]
    e = float(grid[int(np.argmin(total))])
    return e, _loglog_interp(e, xs, ys) / e


def noise_for_eps_star(target, c1, c2, n):
    """The noise level delta whose eps* (quadrature minimiser, c1 taken at ``target``) is ``target``.

    delta = c1 target^n / (sqrt(n-1) c2), rounded to 2 significant digits; None when undefined.
    """
    if n < 2 or not (c1 > 0 and c2 > 0 and math.isfinite(c2)):
        return None
    return float(f"{c1 * target ** n / (math.sqrt(n - 1) * c2):.2g}")


def _fmt(v, spec=".4g"):
    return "none" if v is None else ("inf" if isinstance(v, float) and math.isinf(v) else format(v, spec))


def verdicts(predicted, measured, n):
    """One verdict per prediction: dicts with ``prediction``, ``predicted``, ``measured``, ``status``, ``agree``, ``line``.

    ``status`` is ``agree``, ``disagree`` or ``untestable`` (``agree`` True, False, None): a
    prediction that cannot be tested inside the asymptotic range says so, with the range's edge
    and the reason; only a disagreement measured inside the range is a disagreement.

    ``measured`` has the shape :func:`hgadapt.cosim.limits.measure` returns (``range``,
    ``limit``, ``peaking``, ``noise``; each may be missing).  The rules:

    - upper edge: the origin-linearised loop's edge is a necessary bound, so it agrees when the
      measured range ends at or below it (within one scan step), and disagrees when the loop is
      measured inside the range beyond it;
    - limits: every run of every row (a T) is compared with its prediction (stable iff T/eps <
      r*; for the methods without a limit, stable everywhere); runs within one grid step of r*
      are not judged, nor failed runs.  A loop that fails below r* (its own sampling limit)
      disagrees.  Rows run at an epsilon beyond the range's edge are untestable there;
    - peaking: over the epsilons inside the range, agree when every slope is within
      :data:`PEAKING_TOL` of -(i-1) (fewer than two epsilons inside: untestable);
    - noise: agree when the slope of log eps* against log delta is within :data:`SLOPE_TOL` of 1/n
      over the testable levels whose minimum lies inside their grid; each measured eps* within
      :data:`EPS_STAR_FACTOR` of the predicted one; the noise-free error's slope over the range
      within :data:`PEAKING_TOL` of 1; the fitted c2 within a factor 2 of the noise gain.  For
      n = 1 there is no noise-optimal epsilon (untestable, with the reason).
    """
    out = []

    def add(pred, p, m, status, line):
        word = {"agree": "agree", "disagree": "DISAGREE", "untestable": "cannot test"}[status]
        out.append({"prediction": pred, "predicted": p, "measured": m, "status": status,
                    "agree": {"agree": True, "disagree": False, "untestable": None}[status],
                    "line": f"{word}: {line}"})

    def judge(ok):
        return "agree" if ok else "disagree"

    rng = measured.get("range") or {}
    lo, edge = rng.get("lo"), rng.get("edge")
    where = (f"the asymptotic range is eps {lo:.3g} .. {edge:.3g}" if edge is not None
             else "there is no asymptotic range (the smallest scanned epsilon is already outside it)")
    if rng and "upper_edge" in predicted:
        ue = predicted.get("upper_edge") or {}
        pe = ue.get("edge")
        past = rng.get("first_outside")
        if ue.get("error"):
            add("upper edge of epsilon", None, edge, "untestable", f"upper edge not predicted: {ue['error']}")
        elif edge is None:
            add("upper edge of epsilon", pe, None, "untestable",
                f"upper edge predicted {_fmt(pe, '.3g')}; {where}: {rng.get('reason')}")
        elif pe is None:
            add("upper edge of epsilon", None, edge, "untestable",
                f"the linearised loop is stable over the whole span searched; measured range ends at {edge:.3g}"
                + (f" ({rng.get('reason')} at {past:.3g})" if past is not None else " (the end of the scan)"))
        else:
            # The measured edge is a grid point; the loop leaves the range somewhere before the next one.
            ok = edge <= pe * (1 + 1e-9)
            text = (f"predicted (origin-linearised loop, a necessary bound) stable for eps < {pe:.3g}; measured: "
                    + where + (f", left at {past:.3g} ({rng.get('reason')})" if past is not None
                               else ", to the end of the scan")
                    + (f"; the sweep's criterion holds up to {rng['sweep_edge']:.3g}" if rng.get("sweep_edge") else "")
                    + ("" if ok else "; the loop is in the high-gain regime beyond the linearised loop's edge"))
            add("upper edge of epsilon (necessary)", pe, edge, judge(ok), text)
    lim = measured.get("limit") or {}
    for method, rec in lim.items():
        r_pred = predicted["limit_by_method"].get(method)
        cut = math.inf if r_pred is None else r_pred
        wrong, parts = [], []
        for T, row in rec["rows"].items():
            rs, st = row["ratios"], row["stable"]
            step = min(np.diff(sorted(rs))) if len(rs) > 1 else 0.0
            rho = row.get("observer_spectral_radius") or [None] * len(rs)
            epss = row.get("epsilon") or [None] * len(rs)
            for r, s, q, e in zip(rs, st, rho, epss):
                if s is None or abs(r - cut) <= step + 1e-12:
                    continue                       # failed, or within one grid step of r*: either is consistent
                if edge is not None and e is not None and e > edge:
                    continue                       # outside the asymptotic range: not judged
                if bool(s) != (r < cut):
                    wrong.append((T, r, s, q))
            parts.append(f"T = {T}: stable up to {_fmt(row['last_stable'])}, first unstable "
                         f"{_fmt(row['first_unstable'])}")
        text = "; ".join(parts)
        outside = rec.get("outside_range") or []
        if outside:
            text += (f"; {len(outside)} runs at eps up to {max(outside):.3g} lie beyond the range's edge "
                     f"{edge:.3g} and are not judged")
        beyond = [(T, r) for T, r, s, q in wrong if s]
        below = [(T, r, q) for T, r, s, q in wrong if not s]
        if beyond:
            text += "; stable beyond the predicted limit at T/eps = " + ", ".join(f"{r:.3g}" for _, r in beyond)
        if below:
            qs = [q for _, _, q in below if q is not None]
            text += ("; unstable at T/eps = " + ", ".join(f"{r:.3g}" for _, r, _ in below)
                     + " where the observer is stable"
                     + (f" (spectral radius {min(qs):.3f} .. {max(qs):.3f})" if qs else "")
                     + ": the loop fails for another reason ("
                     + ("the bias of zoh's estimates at a fixed T/eps" if method == "zoh" else
                        "the loop's own sampling limit, or an observer too slow for the loop") + ")")
        judged = sum(1 for row in rec["rows"].values() for s in row["stable"] if s is not None) - len(outside)
        status = judge(not wrong) if judged > 0 else "untestable"
        if judged <= 0:
            text += f"; no run could be judged ({where})"
        if r_pred is not None:
            add(f"{method} limit T/eps < r*", r_pred, rec.get("observed_limit"), status,
                f"{method}: predicted stable iff T/eps < {r_pred:.4g}; measured {text}")
        else:
            add(f"{method} has no limit", None, rec.get("first_unstable"), status,
                f"{method}: predicted no limit on T/eps; measured up to T/eps = {_fmt(rec.get('max_ratio'), '.3g')}: {text}")
    pk = measured.get("peaking")
    if pk:
        slopes = pk.get("slopes") or []
        pred = predicted["peaking_exponents"]
        inside = sum(1 for v in pk.get("inside", []) if v)
        pairs = ", ".join(f"e_hat_{i + 1}: {_fmt(s, '.3f')} (predicted {p:g})" for i, (s, p) in enumerate(zip(slopes, pred)))
        late = [f"e_hat_{i + 1} at eps {', '.join(f'{e:.3g}' for e in eps)}"
                for i, eps in enumerate(pk.get("late") or []) if eps]
        note = ("; largest later than the first " + f"{pk.get('window', 0):g} eps (flagged): " + "; ".join(late)) if late else ""
        if inside < 2:
            add("peaking max|e_hat_i| ~ eps^-(i-1)", pred, slopes, "untestable",
                f"peaking: {inside} of the peaking epsilons lie inside the range ({where}); a slope needs two{note}")
        else:
            ok = len(slopes) == len(pred) and all(s is not None and abs(s - p) <= PEAKING_TOL
                                                  for s, p in zip(slopes, pred))
            add("peaking max|e_hat_i| ~ eps^-(i-1)", pred, slopes, judge(ok),
                f"peaking slopes inside the range ({inside} epsilons, max over the first {pk.get('window', 0):g} eps) "
                f"{pairs}; tolerance {PEAKING_TOL}{note}")
    nz = measured.get("noise")
    if nz is not None:
        levels = nz.get("levels") or {}
        if nz.get("none_given"):
            pass                                   # no noise was run: nothing to say on eps*
        elif n < 2:
            add("eps* ~ noise^(1/n)", None, None, "untestable",
                "n = 1: the estimate's noise does not grow as epsilon shrinks, so the error is smallest at the "
                "smallest epsilon: there is no noise-optimal epsilon to measure")
        elif not levels:
            add("eps* ~ noise^(1/n)", 1.0 / n, None, "untestable",
                f"no noise level could be placed: {where}, too narrow for a local grid (x/÷ 2) around an eps*")
        else:
            s = nz.get("eps_star_slope")
            usable = {k: lv for k, lv in levels.items() if lv["testable"] and lv["interior"] and lv["eps_star"]}
            skipped = [f"noise {k}: {lv['reason'] or 'its minimum lies at an end of its grid'}"
                       for k, lv in levels.items() if k not in usable]
            stars = ", ".join(f"{k}: {_fmt(lv['eps_star'], '.3g')}" for k, lv in usable.items())
            fit = nz.get("fit") or {}
            tail = ("; not used: " + "; ".join(skipped)) if skipped else ""
            if s is None:
                add("eps* ~ noise^(1/n)", 1.0 / n, None, "untestable",
                    f"fewer than two noise levels have a minimum inside the range ({where}){tail}")
            else:
                add("eps* ~ noise^(1/n)", 1.0 / n, s, judge(abs(s - 1.0 / n) <= SLOPE_TOL),
                    f"slope of log eps* vs log noise {s:.3f} (predicted 1/n = {1.0 / n:.3f}, tolerance {SLOPE_TOL}); "
                    f"eps* by noise {stars}; fitted c1 = {_fmt(fit.get('c1'), '.3g')}, c2 = {_fmt(fit.get('c2'), '.3g')}"
                    f"{tail}")
            if usable:
                worst = max(max(lv["eps_star"] / lv["predicted"], lv["predicted"] / lv["eps_star"])
                            for lv in usable.values())
                add("eps* values", {k: lv["predicted"] for k, lv in usable.items()},
                    {k: lv["eps_star"] for k, lv in usable.items()}, judge(worst <= EPS_STAR_FACTOR),
                    "eps* measured / predicted (quadrature minimiser with the noise-free error taken at eps*, and "
                    "the noise gain): " + ", ".join(f"{k}: {lv['eps_star']:.3g} / {lv['predicted']:.3g}"
                                                    for k, lv in usable.items())
                    + f"; agree within a factor {EPS_STAR_FACTOR:g}")
        c2p, c2m = nz.get("c2_predicted"), (nz.get("fit") or {}).get("c2")
        if n >= 2 and c2p and c2m and levels:
            ratio = c2m / c2p
            add("c2 = observer noise gain", c2p, c2m, judge(0.5 <= ratio <= 2.0),
                f"fitted c2 = {c2m:.3g} (inside the range) against the observer's noise gain {c2p:.3g} "
                f"(ratio {ratio:.2f}, agree within 2x)")
    if rng and rng.get("points"):
        s0 = (nz or {}).get("noise_free_slope") if nz is not None else None
        if s0 is None:
            pts = [(p["eps"], p["c1"] * p["eps"]) for p in rng["points"] if p["inside"] and p["c1"]]
            s0 = loglog_slope([a for a, _ in pts], [b for _, b in pts]) if len(pts) >= 2 else None
        if s0 is not None:
            add("noise-free estimation error ~ eps", 1.0, s0, judge(abs(s0 - 1.0) <= PEAKING_TOL),
                f"inside the range the noise-free error of e_hat_{n} grows like eps^{s0:.3f} (predicted eps^1, "
                f"tolerance {PEAKING_TOL}); c1 = error / eps: {_fmt(rng.get('c1_small'), '.3g')} at the smallest "
                f"eps, first principles kappa rms(e^({n})) = {_fmt(predicted.get('c1_first_principles'), '.3g')}")
        elif edge is None:
            add("noise-free estimation error ~ eps", 1.0, None, "untestable", f"{where}: {rng.get('reason')}")
    return out
