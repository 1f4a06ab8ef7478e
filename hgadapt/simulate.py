"""Continuous-time closed loop: physical plant + reference generator + controller.

State of the solver: [xi (plant), z (m integrators), q (n, output feedback only),
theta_hat (p), w (reference states)].  Output feedback (``mode="output"``)
uses the high-gain observer's e_hat; state feedback (``mode="state"``) uses the
true x = [y .. y^(n-1)] from the physical state.  Both call the same
:class:`hgadapt.control_law.ControlLaw`.

The observer makes the system stiff as epsilon shrinks (poles ~ 1/epsilon), so
the default solver is LSODA (switching automatically between non-stiff and stiff
methods); any ``scipy.integrate.solve_ivp`` method can be chosen.  The
integration restarts at every jump of the reference command (square wave).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from .errors import SimulationError
from .observer import observer_rhs
from .result import Result

__all__ = ["simulate", "default_time_grid", "signal_names", "consistent_q0", "initial_error", "Recorder"]


def default_time_grid(t_end, fine_until=1.0, fine=1e-3, coarse=1e-2):
    """Every ``fine`` s up to ``fine_until``, every ``coarse`` s after (the reference data's grid)."""
    a = np.arange(0.0, min(fine_until, t_end) + 0.5 * fine, fine)
    if t_end > fine_until:
        b = np.arange(fine_until + coarse, t_end + 0.5 * coarse, coarse)
        a = np.concatenate([a, b])
    return np.round(a, 12)


def signal_names(n, p):
    """Field names of a closed-loop result, in order."""
    return (["time", "y", "yr", "e", "u", "v"] + [f"theta_hat_{i + 1}" for i in range(p)]
            + [f"e_{i + 1}" for i in range(n)] + [f"e_hat_{i + 1}" for i in range(n)]
            + ["v_saturated", "phi_saturated"])


def initial_error(n, m, physical, reference, xi0, z0=None, params=None):
    """The true tracking error e(0) = [y - y_r, .., y^(n-1) - y_r^(n-1)] at t = 0 from a known plant state."""
    prm = dict(physical.params)
    prm.update(params or {})
    z0 = [0.0] * m if z0 is None else list(z0)
    x = physical.io_state(list(xi0), z0, prm)
    yR = reference.output(0.0, reference.initial_state(), 0.0)
    return [x[i] - yR[i] for i in range(n)]


def consistent_q0(design, physical, reference, xi0, z0=None, epsilon=None, params=None):
    """Observer start q(0) = [e_1(0), eps e_2(0), ..., eps^(n-1) e_n(0)] from a known initial state.

    When the plant's initial state is known (a rig at rest, say), starting the
    observer at the true tracking error removes the initial peaking altogether;
    q(0) = 0 (the default) makes e_hat(0) = 0 and lets the observer peak.
    """
    eps = design.epsilon if epsilon is None else float(epsilon)
    e0 = initial_error(design.n, design.m, physical, reference, xi0, z0, params)
    return [e0[i] * eps ** i for i in range(design.n)]


class Recorder:
    """Collects closed-loop signals row by row (fields :func:`signal_names`) into a :class:`Result`."""

    def __init__(self, n, p):
        self.n, self.p = n, p
        self.cols = {k: [] for k in signal_names(n, p)}

    def add(self, t, y, yr, u, v, theta_hat, e_true, e_used, v_saturated, phi_saturated):
        c = self.cols
        c["time"].append(t)
        c["y"].append(y)
        c["yr"].append(yr)
        c["e"].append(y - yr)
        c["u"].append(u)
        c["v"].append(v)
        for i in range(self.p):
            c[f"theta_hat_{i + 1}"].append(theta_hat[i])
        for i in range(self.n):
            c[f"e_{i + 1}"].append(e_true[i])
            c[f"e_hat_{i + 1}"].append(e_used[i])
        c["v_saturated"].append(bool(v_saturated))
        c["phi_saturated"].append(bool(phi_saturated))

    def result(self, meta, error=None):
        """The rows as a Result; with ``error``, record it in the metadata and raise it.

        Raises
        ------
        SimulationError
            When ``error`` is given; its ``partial`` is the result of the rows so far.
        """
        arrays = {k: np.array(v, dtype=bool if k.endswith("saturated") else float)
                  for k, v in self.cols.items()}
        if error:
            meta = dict(meta, error=error)
        result = Result.from_columns(arrays, meta)
        if error:
            raise SimulationError(error, partial=result)
        return result


def simulate(design, physical, theta, reference, *, t_end, mode="output", xi0=None, y0=0.0,
             z0=None, q0=None, theta_hat0=None, epsilon=None, adapt=None, saturate=True,
             t_eval=None, method="LSODA", rtol=1e-7, atol=1e-9, max_step=np.inf, params=None):
    """Simulate the continuous-time closed loop.

    Parameters
    ----------
    design : Design
    physical : PhysicalPlant
    theta : sequence of float, length p
        True parameter values (in the input-output form), recorded in the metadata.
    reference : Sinusoid or ReferenceModel
    t_end : float
        Final time (s).
    mode : {"output", "state"}
    xi0 : sequence of float, optional
        Initial plant state; default ``physical.initial_state(y0)``.
    y0 : float
        Initial output when ``xi0`` is not given.
    z0, q0, theta_hat0 : sequence of float, optional
        Initial integrator, observer (scaled q) and estimate; defaults zeros, zeros,
        ``design.theta_hat0``.
    epsilon : float, optional
        Override the design's epsilon.
    adapt : sequence of bool, optional
        Override which parameters are adapted.
    saturate : bool
        Use the saturated laws (default True, as the paper's output feedback).
    t_eval : array, optional
        Output times; default :func:`default_time_grid`.
    method, rtol, atol, max_step
        Passed to ``scipy.integrate.solve_ivp``.
    params : dict, optional
        Physical parameters overriding ``physical.params``.

    Returns
    -------
    Result
        Fields :func:`signal_names`; ``u`` and ``v`` after saturation.

    Raises
    ------
    SimulationError
        When the solver fails; ``.partial`` holds the Result up to the failure.
    """
    if mode not in ("output", "state"):
        raise ValueError(f"mode must be 'output' or 'state', got {mode!r}")
    if not (math.isfinite(t_end) and t_end > 0):
        raise ValueError(f"t_end must be a positive number of seconds, got {t_end!r}")
    n, m, p = design.n, design.m, design.p
    eps = design.epsilon if epsilon is None else float(epsilon)
    if not (math.isfinite(eps) and eps > 0):
        raise ValueError(f"epsilon must be positive, got {eps!r}")
    law = design.law(saturate=saturate, adapt=adapt)
    alpha = list(design.alpha)
    prm = dict(physical.params)
    prm.update(params or {})
    xi0 = list(physical.initial_state(y0) if xi0 is None else xi0)
    ns = len(xi0)
    z0 = [0.0] * m if z0 is None else [float(v) for v in z0]
    q0 = [0.0] * n if q0 is None else [float(v) for v in q0]
    th0 = list(design.theta_hat0 if theta_hat0 is None else theta_hat0)
    if len(z0) != m or len(q0) != n or len(th0) != p:
        raise ValueError(f"initial conditions: z0 needs {m}, q0 {n}, theta_hat0 {p} entries")
    w0 = list(reference.initial_state())
    use_obs = mode == "output"
    X0 = xi0 + z0 + (q0 if use_obs else []) + th0 + w0
    i_z = ns
    i_q = i_z + m
    i_th = i_q + (n if use_obs else 0)
    i_w = i_th + p
    scale = [eps ** -i for i in range(n)]
    f_rhs, f_out, f_io, ref = physical.rhs, physical.output, physical.io_state, reference

    def evaluate(t, X, tc):
        X = X.tolist() if isinstance(X, np.ndarray) else X
        xi = X[:ns]
        z = X[i_z:i_q]
        th = X[i_th:i_w]
        w = X[i_w:]
        yR = ref.output(t, w, tc)
        x = f_io(xi, z, prm)
        e_true = [x[i] - yR[i] for i in range(n)]
        if use_obs:
            q = X[i_q:i_th]
            e_used = [q[i] * scale[i] for i in range(n)]
        else:
            q = None
            e_used = e_true
        v, thdot, vs, ps, _ = law.evaluate(e_used, z, yR, th)
        return xi, z, q, th, w, yR, x, e_true, e_used, v, thdot, vs, ps

    failure = []

    def rhs(t, X, tc):
        try:
            return _rhs(t, X, tc)
        except Exception as exc:  # a user's function failed: stop cleanly, keep what was computed
            failure.append(f"{type(exc).__name__} in the closed-loop right-hand side at t = {t:g} s: {exc}")
            return [math.nan] * len(X)

    def _rhs(t, X, tc):
        xi, z, q, th, w, yR, x, e_true, e_used, v, thdot, _, _ = evaluate(t, X, tc)
        u = z[0] if m else v
        d = f_rhs(xi, u, prm)
        d = list(d) + z[1:] + [v] if m else list(d)
        if use_obs:
            d += observer_rhs(alpha, eps, q, e_true[0])
        d += thdot
        d += ref.rhs(t, w, tc)
        return d

    t_eval = default_time_grid(t_end) if t_eval is None else np.asarray(t_eval, dtype=float)
    edges = [0.0] + [b for b in ref.breakpoints(0.0, t_end) if 0.0 < b < t_end] + [float(t_end)]
    rows_t, rows_X = [], []
    X = np.array(X0, dtype=float)
    meta = {"mode": mode, "epsilon": eps, "solver": method, "rtol": rtol, "atol": atol,
            "theta": list(theta), "param_names": list(design.plant.param_names),
            "saturate": saturate, "t_end": float(t_end)}
    error = None
    nfev = 0
    for a, b in zip(edges[:-1], edges[1:]):
        tc = 0.5 * (a + b)
        last = b == edges[-1]
        sel = t_eval[(t_eval >= a) & ((t_eval <= b) if last else (t_eval < b))]
        # Always ask for b too, so that the next segment starts from the end state.
        ask = np.append(sel, b) if not len(sel) or sel[-1] < b else sel
        sol = solve_ivp(rhs, (a, b), X, method=method, t_eval=ask, args=(tc,), rtol=rtol,
                        atol=atol, max_step=max_step)
        nfev += sol.nfev
        keep = min(len(sel), sol.t.size)
        bad = np.nonzero(~np.all(np.isfinite(sol.y), axis=0))[0]
        if bad.size:
            keep = min(keep, int(bad[0]))  # a failed evaluation leaves NaN rows: never record them
        rows_t.extend(sol.t[:keep].tolist())
        rows_X.extend(sol.y[:, :keep].T.tolist())
        if failure:
            error = failure[0]
            break
        if sol.status < 0 or sol.t.size < ask.size or not np.all(np.isfinite(sol.y)):
            error = f"solver {method} failed on [{a:g}, {b:g}] s at t = {sol.t[-1] if sol.t.size else a:g} s: {sol.message}"
            break
        X = sol.y[:, -1]
    meta["nfev"] = int(nfev)

    rec = Recorder(n, p)
    for t, Xr in zip(rows_t, rows_X):
        # The command is read at t itself: at a switching time, its new value (the square
        # wave's convention), so that recorded signals at a breakpoint are those after it.
        xi, z, q, th, w, yR, x, e_true, e_used, v, thdot, vs, ps = evaluate(t, Xr, None)
        rec.add(t, f_out(xi), yR[0], z[0] if m else v, v, th, e_true, e_used, vs, ps)
    return rec.result(meta, error)
