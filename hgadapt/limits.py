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
- **Noise.** With measurement noise of size delta the error of the highest
  estimate is bounded by c1 eps + c2 delta / eps^(n-1) (Khalil's high-gain-observer
  bound); its minimiser is eps* = ((n-1) c2 delta / c1)^(1/n) (:func:`eps_star`),
  so log eps* against log delta has slope 1/n.  For white noise drawn once per
  sample at a fixed ratio r, c2 is the observer's stationary noise gain
  (:func:`noise_gain`, the standard deviation of eps^(n-1) e_hat_n per unit noise);
  at a fixed T instead of a fixed r the noise is averaged over eps / T samples and
  the noise term becomes c2' delta sqrt(T / eps) / eps^(n-1) (the slope is then
  2 / (2n + 1)): measure eps* at a fixed ratio.  c1 depends on the signals (the
  n-th derivative of the tracking error), so it is fitted from noise-free runs.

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
           "auto_noise", "verdicts", "PEAKING_TOL", "SLOPE_TOL", "EPS_STAR_FACTOR"]

#: A measured peaking slope agrees when within this of -(i-1).
PEAKING_TOL = 0.3
#: The slope of log eps* against log noise agrees when within this of 1/n.
SLOPE_TOL = 0.1
#: A measured eps* agrees with the predicted one when within this factor.
EPS_STAR_FACTOR = 1.5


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


def eps_star(c1, c2, noise, n):
    """Minimiser of c1 eps + c2 delta / eps^(n-1): ((n-1) c2 delta / c1)^(1/n) (None when undefined)."""
    if n < 2 or not (c1 > 0 and c2 > 0 and noise > 0):
        return None
    return float(((n - 1) * c2 * noise / c1) ** (1.0 / n))


def bound(eps, noise, n, c1, c2, c0=0.0):
    """c0 + c1 eps + c2 delta / eps^(n-1)."""
    eps = np.asarray(eps, dtype=float)
    return c0 + c1 * eps + c2 * noise * eps ** (1 - n)


def fit_bound(eps, noise, err, n, floor=False):
    """Fit err ~ c0 + c1 eps + c2 delta / eps^(n-1) with c_k >= 0, least squares in relative error.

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
            out[names[k]] = float(c)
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


def auto_noise(c1, c2, n, eps_lo, eps_hi, fractions=(0.3, 0.5, 0.7)):
    """Noise levels whose predicted eps* sits at the given log-fractions of [eps_lo, eps_hi].

    delta = c1 eps*^n / ((n-1) c2), the inverse of :func:`eps_star`; rounded to 2
    significant digits.  Empty when c1 or c2 is not positive.
    """
    if n < 2 or not (c1 > 0 and c2 > 0 and math.isfinite(c2)):
        return []
    out = []
    for f in fractions:
        e = math.exp(math.log(eps_lo) + f * (math.log(eps_hi) - math.log(eps_lo)))
        out.append(float(f"{c1 * e ** n / ((n - 1) * c2):.2g}"))
    return out


def _fmt(v, spec=".4g"):
    return "none" if v is None else ("inf" if isinstance(v, float) and math.isinf(v) else format(v, spec))


def verdicts(predicted, measured, n):
    """One verdict per prediction: dicts with ``prediction``, ``predicted``, ``measured``, ``agree``, ``line``.

    ``measured`` has the shape :func:`hgadapt.cosim.limits.measure` returns
    (``limit``, ``peaking``, ``noise``; each may be missing).  The rules:

    - limits: every run of every row (a T) is compared with its prediction (stable
      iff T/eps < r*; for the methods without a limit, stable everywhere); runs
      within one grid step of r* are not judged.  So the verdict agrees when the
      measured limit lies within one grid step of r* and nothing else in the row
      fails; a loop that fails below r* (its own sampling limit) disagrees;
    - peaking: agree when every measured slope is within :data:`PEAKING_TOL` of -(i-1);
    - noise: agree when the slope of log eps* against log delta is within
      :data:`SLOPE_TOL` of 1/n (over the noise levels whose minimum lies inside the grid);
      the eps* values when each is within :data:`EPS_STAR_FACTOR` of
      ((n-1) c2 delta / c1)^(1/n) with c1 from the noise-free runs and c2 the
      observer's noise gain; the noise-free error's slope when within
      :data:`PEAKING_TOL` of 1; the fitted c2 when within a factor 2 of the noise gain.
    """
    out = []

    def add(pred, p, m, ok, line):
        out.append({"prediction": pred, "predicted": p, "measured": m, "agree": bool(ok),
                    "line": f"{'agree' if ok else 'DISAGREE'}: {line}"})

    lim = measured.get("limit") or {}
    for method, rec in lim.items():
        r_pred = predicted["limit_by_method"].get(method)
        cut = math.inf if r_pred is None else r_pred
        wrong, parts = [], []
        for T, row in rec["rows"].items():
            rs, st = row["ratios"], row["stable"]
            step = min(np.diff(sorted(rs))) if len(rs) > 1 else 0.0
            rho = row.get("observer_spectral_radius") or [None] * len(rs)
            for r, s, q in zip(rs, st, rho):
                if abs(r - cut) <= step + 1e-12:
                    continue                       # within one grid step of r*: either is consistent
                if bool(s) != (r < cut):
                    wrong.append((T, r, s, q))
            parts.append(f"T = {T}: stable up to {_fmt(row['last_stable'])}, first unstable "
                         f"{_fmt(row['first_unstable'])}")
        ok = not wrong
        text = "; ".join(parts)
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
        if r_pred is not None:
            add(f"{method} limit T/eps < r*", r_pred, rec.get("observed_limit"), ok,
                f"{method}: predicted stable iff T/eps < {r_pred:.4g}; measured {text}")
        else:
            add(f"{method} has no limit", None, rec.get("first_unstable"), ok,
                f"{method}: predicted no limit on T/eps; measured up to T/eps = {_fmt(rec.get('max_ratio'), '.3g')}: {text}")
    pk = measured.get("peaking")
    if pk:
        slopes = pk.get("slopes") or []
        pred = predicted["peaking_exponents"]
        ok = len(slopes) == len(pred) and all(s is not None and abs(s - p) <= PEAKING_TOL
                                              for s, p in zip(slopes, pred))
        pairs = ", ".join(f"e_hat_{i + 1}: {_fmt(s, '.3f')} (predicted {p:g})" for i, (s, p) in enumerate(zip(slopes, pred)))
        add("peaking max|e_hat_i| ~ eps^-(i-1)", pred, slopes, ok, f"peaking slopes {pairs}; tolerance {PEAKING_TOL}")
    nz = measured.get("noise")
    if nz and not any(v > 0 for v in nz.get("noise", [])):
        nz = dict(nz, eps_star_by_noise={}, skip_eps_star=True)       # no noise was run: nothing to say on eps*
    if nz:
        s = nz.get("eps_star_slope")
        ok = s is not None and abs(s - 1.0 / n) <= SLOPE_TOL
        skip = nz.get("skip_eps_star")
        stars = ", ".join(f"{k}: {_fmt(v, '.3g')}" for k, v in (nz.get("eps_star_by_noise") or {}).items())
        fit = nz.get("fit") or {}
        if not skip:
            add("eps* ~ noise^(1/n)", 1.0 / n, s, ok,
                f"slope of log eps* vs log noise {_fmt(s, '.3f')} (predicted 1/n = {1.0 / n:.3f}, tolerance {SLOPE_TOL}); "
                f"eps* by noise {stars}; fitted c1 = {_fmt(fit.get('c1'), '.3g')}, c2 = {_fmt(fit.get('c2'), '.3g')}")
        pe = predicted.get("eps_star_by_noise") or {}
        pairs = [(k, v, pe.get(k)) for k, v in (nz.get("eps_star_by_noise") or {}).items()
                 if v and pe.get(k) and (nz.get("interior") or {}).get(k)]
        if pairs:
            worst = max(max(v / p, p / v) for _, v, p in pairs)
            add("eps* values", {k: p for k, _, p in pairs}, {k: v for k, v, _ in pairs}, worst <= EPS_STAR_FACTOR,
                "eps* measured / predicted (from the noise-free c1 and the noise gain): "
                + ", ".join(f"{k}: {v:.3g} / {p:.3g}" for k, v, p in pairs)
                + f"; agree within a factor {EPS_STAR_FACTOR:g}")
        s0 = nz.get("noise_free_slope")
        if s0 is not None:
            ok0 = abs(s0 - 1.0) <= PEAKING_TOL
            add("noise-free estimation error ~ eps", 1.0, s0, ok0,
                f"without noise the error of e_hat_{n} grows like eps^{s0:.3f} (predicted eps^1, tolerance {PEAKING_TOL})")
        c2p, c2m = nz.get("c2_predicted"), fit.get("c2")
        if c2p and c2m and not skip:
            ratio = c2m / c2p
            okc = 0.5 <= ratio <= 2.0
            add("c2 = observer noise gain", c2p, c2m, okc,
                f"fitted c2 = {c2m:.3g} against the observer's noise gain {c2p:.3g} (ratio {ratio:.2f}, agree within 2x)")
    return out
