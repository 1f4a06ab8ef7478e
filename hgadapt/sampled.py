"""The sampled-data controller: what the controller FMU runs at every sampling instant.

At a sampling instant t_k = k T, with the measurement y_k = y(t_k) and the
reference vector yR_k = [y_r .. y_r^(n)](t_k):

1. e1_k = y_k - y_r(t_k).
2. Observer (output feedback): for k >= 1, q_k = F q_{k-1} + G0 e1_k + G1 e1_{k-1}
   (:class:`hgadapt.observer.ObserverDiscretization`); q_0 is the initial state.
   e_hat_k = [q_1, q_2/eps, ...].  State feedback: e_k = x_k - Y_r(t_k) from the
   measured derivatives.
3. Control and adaptation laws at (e_hat_k, z_k, yR_k, theta_hat_k) through the
   one :class:`hgadapt.control_law.ControlLaw`: v_k = S sat(psi/S), theta_dot_k.
4. Outputs for [t_k, t_{k+1}): v_k held, u_k = z_1(t_k) (m > 0) or v_k (m = 0).
   No computation delay: u on [t_k, t_{k+1}) responds to y(t_k).
5. Advance: theta_hat_{k+1} = clip_{Omega_delta}(theta_hat_k + T theta_dot_k) (a
   forward-Euler step of the smoothed projection, then the nearest point of
   Omega_delta; the clipping is what keeps the estimate in Omega_delta whatever T
   is); z advanced exactly over T with v_k held (the integrator chain is
   polynomial in t).

A measurement or reference that is NaN or infinite is not used: the controller
holds its last outputs (v, the estimates and the flags; u = v when m = 0, and
u = z_1, which keeps integrating the held v, when m > 0), skips the observer and
adaptation updates for that sample, counts it in ``invalid_samples`` and sets
``measurement_invalid`` until a finite sample arrives.  |v| <= S and theta_hat
in Omega_delta hold whatever comes in.

:meth:`SampledController.sample` computes a sample's outputs without changing the
committed state and :meth:`SampledController.advance` commits it, so a master
may set the inputs at one instant more than once.

Per-step code: plain Python floats and lists, no numpy.
"""

from __future__ import annotations

import math

from .errors import DesignError

__all__ = ["SampledController"]


class SampledController:
    """Khalil's controller as a sampled-data system.

    Parameters
    ----------
    design : Design
    T : float
        Sampling period (s).
    method : str
        Observer discretization (:data:`hgadapt.observer.METHODS`), default forward Euler.
    mode : {"output", "state"}
    epsilon : float, optional
        Override the design's epsilon.
    adapt : sequence of bool, optional
    theta_hat0, z0, q0 : sequence of float, optional
    saturate : bool
    """

    def __init__(self, design, T, method="forward_euler", mode="output", epsilon=None, adapt=None,
                 theta_hat0=None, z0=None, q0=None, saturate=True):
        if mode not in ("output", "state"):
            raise DesignError(f"mode must be 'output' or 'state', got {mode!r}")
        self.design = design
        self.n, self.m, self.p = design.n, design.m, design.p
        self.T = float(T)
        self.mode = mode
        self.method = method
        self.observer = design.observer(self.T, method, epsilon)
        self.law = design.law(saturate=saturate, adapt=adapt)
        self.omega = design.plant.omega
        self._theta_hat0 = [float(v) for v in (design.theta_hat0 if theta_hat0 is None else theta_hat0)]
        if len(self._theta_hat0) != self.p:
            raise DesignError(f"theta_hat0 needs {self.p} entries, got {len(self._theta_hat0)}")
        if not self.omega.contains(self._theta_hat0, tol=1e-12):
            raise DesignError(f"theta_hat0 = {self._theta_hat0} lies outside Omega: start it inside Omega")
        self._z0 = [0.0] * self.m if z0 is None else [float(v) for v in z0]
        self._q0 = [0.0] * self.n if q0 is None else [float(v) for v in q0]
        if len(self._z0) != self.m or len(self._q0) != self.n:
            raise DesignError(f"z0 needs {self.m} and q0 {self.n} entries")
        # Coefficients of the exact z update with v held: z_i(t+T) = sum_j z_j T^(j-i)/(j-i)! + v T^(m-i+1)/(m-i+1)!
        self._tpow = [self.T ** k / math.factorial(k) for k in range(self.m + 2)]
        self.reset()

    # ------------------------------------------------------------------ state
    # Committed state: what the controller holds between sampling instants.
    # sample() computes the outputs of sample k from it and the inputs without
    # changing it (so it can be called again with corrected inputs at the same
    # instant, as an FMU's master may do); advance() commits.
    _STATE_FIELDS = ("k", "q", "theta_hat", "z", "e1_prev", "_have_prev", "_invalid_count",
                     "e_hat", "v", "u", "v_saturated", "phi_saturated", "projecting",
                     "measurement_invalid")

    def reset(self):
        """Back to the initial state (k = 0)."""
        self.k = 0
        self.q = list(self._q0)
        self.theta_hat = list(self._theta_hat0)
        self.z = list(self._z0)
        self.e1_prev = 0.0
        self._have_prev = False
        self._invalid_count = 0
        self.e_hat = self.observer.estimate(self.q)
        self.v = 0.0
        self.u = self.z[0] if self.m else 0.0
        self.v_saturated = False
        self.phi_saturated = False
        self.projecting = False
        self.measurement_invalid = False
        self._held = self._outputs()
        self._pending = None

    def _outputs(self):
        # e_hat is never changed in place (each sample makes a new list), so no copy is needed.
        return (self.e_hat, self.v, self.u, self.v_saturated, self.phi_saturated, self.projecting)

    @property
    def invalid_samples(self):
        """Samples refused so far (NaN or infinite inputs, or a non-finite law output), this one included."""
        pend = self._pending
        return self._invalid_count + (1 if pend is not None and not pend[0] else 0)

    def get_state(self):
        """The complete internal state as a JSON-ready dict (copies)."""
        out = {}
        for k in self._STATE_FIELDS:
            v = getattr(self, k)
            out[k] = list(v) if isinstance(v, list) else v
        out["held"] = [list(self._held[0])] + list(self._held[1:])
        return out

    def set_state(self, state):
        """Restore a state from :meth:`get_state` (a sample in progress is discarded)."""
        for k in self._STATE_FIELDS:
            v = state[k]
            setattr(self, k, list(v) if isinstance(v, list) else v)
        held = state["held"]
        self._held = (list(held[0]),) + tuple(held[1:])
        self._pending = None

    # ------------------------------------------------------------------- step
    def sample(self, y, yR, x_meas=None):
        """Compute the outputs of the sample at t_k; return (u_k, v_k) to hold over [t_k, t_{k+1}).

        Parameters
        ----------
        y : float
            y(t_k).
        yR : sequence of float, length n + 1
            [y_r .. y_r^(n)] at t_k.
        x_meas : sequence of float, length n, optional
            [y, y', .., y^(n-1)] at t_k; required in state-feedback mode.

        The committed state is not changed, so calling it again at the same instant
        (with corrected inputs) gives the outputs for those inputs.  Call
        :meth:`advance` after it to commit and move to t_{k+1}.
        """
        n = self.n
        isfinite = math.isfinite
        valid = isfinite(y) and all(map(isfinite, yR))
        if self.mode == "state":
            if x_meas is None:
                raise DesignError("state-feedback mode needs the measured derivatives x_meas")
            valid = valid and all(map(isfinite, x_meas))
        if valid:
            e1 = y - yR[0]
            if self.mode == "output":
                q = self.observer.step(self.q, e1, self.e1_prev) if self._have_prev else list(self.q)
                e_used = self.observer.estimate(q)
            else:
                q = self.q
                e_used = [x_meas[i] - yR[i] for i in range(n)]
            try:
                v, thdot, vs, ps, pr = self.law.evaluate(e_used, self.z, yR, self.theta_hat)
            except (OverflowError, ValueError, ZeroDivisionError):
                # Python raises where IEEE arithmetic (and the native FMU) gives inf or NaN:
                # x ** 3 overflowing, math.sin(inf), a division by zero.  Same answer: refused.
                v, thdot = math.nan, ()
            # A non-finite law output (an estimate that overflowed) is refused like a bad sample.
            valid = isfinite(v) and all(map(isfinite, thdot))
        if not valid:
            self.measurement_invalid = True
            self._pending = (False,)
            self.e_hat, self.v, _, self.v_saturated, self.phi_saturated, self.projecting = (
                list(self._held[0]),) + self._held[1:]
            self.u = self.z[0] if self.m else self.v
            return self.u, self.v
        self.measurement_invalid = False
        self._pending = (True, q, e1, thdot)
        self.e_hat = e_used
        self.v = v
        self.v_saturated, self.phi_saturated, self.projecting = vs, ps, pr
        self.u = self.z[0] if self.m else v
        return self.u, self.v

    def advance(self):
        """Commit the sample and move the controller's own states from t_k to t_{k+1} with v_k held.

        Without a sample since the last advance (or after a refused one) the
        observer and theta_hat keep their values and z integrates the held v.
        """
        pend = self._pending
        if pend is not None:
            if pend[0]:
                _, q, e1, thdot = pend
                self.q = q
                self.e1_prev = e1
                self._have_prev = True
                T = self.T
                self.theta_hat = self.omega.clip([a + T * b for a, b in zip(self.theta_hat, thdot)])
            else:
                self._invalid_count += 1
        m = self.m
        if m == 1:
            self.z = [self.z[0] + self.v * self.T]
        elif m:
            tp, z, v = self._tpow, self.z, self.v
            self.z = [sum(z[j] * tp[j - i] for j in range(i, m)) + v * tp[m - i] for i in range(m)]
        self.k += 1
        self._pending = None
        self._held = self._outputs()

    def step(self, y, yR, x_meas=None):
        """:meth:`sample` then :meth:`advance`; returns (u_k, v_k)."""
        out = self.sample(y, yR, x_meas)
        self.advance()
        return out


def simulate_sampled(design, physical, theta, reference, *, T, t_end, method="forward_euler",
                     mode="output", y0=0.0, xi0=None, theta_hat0=None, epsilon=None, adapt=None,
                     substeps=10, params=None, noise=0.0, seed=0, q0=None):
    """Sampled-data closed loop without FMI: :class:`SampledController` + the physical plant.

    The plant is integrated over each sampling period with ``substeps`` classical
    Runge-Kutta steps, u held; the reference is evaluated at the sampling instants
    (a :class:`~hgadapt.reference.ReferenceModel` is advanced with its exact
    zero-order-hold matrices, exact when its command switches on the grid).
    This is the in-process twin of the FMU co-simulation, used to check the
    sampled implementation against the continuous one.

    ``noise`` (standard deviation) adds Gaussian noise to the y the controller
    samples, drawn as the co-simulation master draws it (``random.Random(seed)``,
    one ``gauss(0, noise)`` per sample), so a noisy run is the same as through the
    FMUs; the recorded ``y`` is the plant's.  ``q0`` is the observer's initial state
    (default 0; :func:`hgadapt.simulate.consistent_q0` gives the true initial error).

    Returns
    -------
    Result
        One row per sampling instant t_k = k T (fields as :func:`hgadapt.simulate.signal_names`).

    Raises
    ------
    SimulationError
        When the plant state turns non-finite; ``.partial`` holds the rows recorded so far.
    """
    from .physical import rk4_step
    from .simulate import Recorder

    import random

    ctrl = SampledController(design, T, method=method, mode=mode, epsilon=epsilon, adapt=adapt,
                             theta_hat0=theta_hat0, q0=q0)
    noise = float(noise)
    gauss = random.Random(seed).gauss
    prm = dict(physical.params)
    prm.update(params or {})
    xi = list(physical.initial_state(y0) if xi0 is None else xi0)
    steps = int(round(t_end / T))
    n, p = design.n, design.p
    w = list(reference.initial_state())
    disc = reference.discrete(T) if reference.n_states else None
    h = T / substeps
    rec = Recorder(n, p)
    error = None
    for k in range(steps + 1):
        t = k * T
        tc = t + 0.5 * T
        if not all(math.isfinite(s) for s in xi):
            # As in the continuous simulator: a non-finite row is reported, never recorded.
            error = f"plant state became non-finite at t = {t:g} s"
            break
        yR = reference.output(t, w, tc if disc is not None else None)
        y = physical.output(xi)
        x = physical.io_state(xi, ctrl.z, prm)
        u, v = ctrl.sample(y + gauss(0.0, noise) if noise else y, yR, x if mode == "state" else None)
        rec.add(t, y, yR[0], u, v, ctrl.theta_hat, [x[i] - yR[i] for i in range(n)], ctrl.e_hat,
                ctrl.v_saturated, ctrl.phi_saturated)
        if k == steps:
            break
        # u is held on [t_k, t_k+1): with m > 0 the plant sees z_1(t_k) held (zero-order hold).
        try:
            for _ in range(substeps):
                xi = rk4_step(physical.rhs, xi, u, prm, h)
        except (OverflowError, ValueError, ZeroDivisionError) as exc:
            # Python raises where IEEE arithmetic (and the native plant FMU) gives inf or NaN: the same end.
            error = f"plant state became non-finite over [{t:g}, {t + T:g}] s ({type(exc).__name__}: {exc})"
            break
        ctrl.advance()
        if disc is not None:
            w = reference.advance(w, disc, reference.command(tc))
    meta = {"mode": mode, "T": T, "method": method, "epsilon": ctrl.observer.epsilon,
            "theta": list(theta), "param_names": list(design.plant.param_names), "substeps": substeps}
    return rec.result(meta, error)
