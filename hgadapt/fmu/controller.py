"""The controller FMU: Khalil's adaptive output-feedback controller as a sampled-data FMI component.

A thin adapter over :class:`hgadapt.sampled.SampledController` (which runs the one
:class:`~hgadapt.control_law.ControlLaw` and the discrete observer); the design's
numbers come from the FMU's data file (:class:`hgadapt.design_data.DesignData`),
the plant's functions from the catalogue or the user's file it names.

Interface (n, m, p of the design)
---------------------------------
inputs
    ``y``; ``yr``, ``yr_d1`` .. ``yr_dn`` (y_r and its n derivatives);
    ``y_d1`` .. ``y_d(n-1)`` (the measured derivatives, used only in state feedback).
outputs
    ``u`` (what the plant receives: v when m = 0, the integrator state z_1 when
    m > 0), ``v`` (= u^(m), saturated at S), ``theta_hat_1`` .. ``theta_hat_p``,
    ``e_hat_1`` .. ``e_hat_n``, the flags ``v_saturated`` (|psi| > S),
    ``phi_saturated`` (some |phi_i| > S_i), ``projecting`` (the projection is
    active), ``measurement_invalid`` (this sample was refused), and the count
    ``invalid_samples``.
parameters
    ``epsilon``; ``sampling_period`` (0: sample at every communication step);
    ``observer_method`` (forward_euler, backward_euler, bilinear, zoh);
    ``state_feedback``; ``allow_unstable_observer`` (false: a forward-Euler
    observer with T/epsilon >= r* is refused at the first ``fmi2DoStep``);
    ``S``, ``S_1`` .. ``S_p``; ``gamma_1`` .. ``gamma_p`` (the
    diagonal of Gamma; off-diagonal entries stay as designed);
    ``theta_hat0_1`` .. ``theta_hat0_p``; ``adapt_1`` .. ``adapt_p``;
    ``e_hat0_1`` .. ``e_hat0_n`` (the observer's initial estimate).

Sampled-data semantics
----------------------
The communication step h is fixed at the first ``fmi2DoStep``; the sampling
period T is ``sampling_period``, or h when it is 0, and must be a whole multiple
N of h (otherwise the first step is refused with a message).  The sampling
instants are the communication points t_k = t_start + k h with k a multiple of N.

At a sampling instant t_j the FMU takes the sample of :class:`SampledController`
from the inputs set at t_j: when an input is set at that instant (again after
each later set, so the last values count), or at ``fmi2DoStep`` if none was.
From then on the outputs that depend on inputs (``v``, ``u`` when m = 0,
``e_hat_*``, the flags) show that sample's values, and they hold until the next
sampling instant.  Before the first input is set at an instant they still show
the previous sample's values (so a master that reads before it sets, as
``fmpy.simulate_fmu`` does, records the values held over the step just ended).
``fmi2DoStep`` at a sampling instant commits the sample: the observer state,
theta_hat (a forward-Euler step of the projection, clipped to Omega_delta) and
z (exactly, with v held) move to t_{j+1}.  The outputs that do not depend on
inputs (``theta_hat_*``, ``u`` when m > 0) show the controller's state at the
latest sampling instant.

So a master that sets y(t_k) and the reference at t_k, then reads u, gets the
control for [t_k, t_k + h) computed from y(t_k): no computation delay.  A Jacobi
master that reads every output before setting any input sees u one sampling
period late when m = 0 (u = v depends on y(t_k)), and on time when m > 0 (u = z_1
is a state).  ModelStructure declares exactly these dependencies; with the plant
FMUs (whose y does not depend on u) there is no algebraic loop.

Measurements that are NaN or infinite are refused sample by sample: the held
outputs stay, ``measurement_invalid`` is set, ``invalid_samples`` counts them,
a warning is logged when a run of them starts and when it ends; theta_hat stays
in Omega_delta and |v| <= S whatever comes in.
"""

from __future__ import annotations

import math

from ..design_data import DesignData
from ..errors import DesignError
from ..observer import METHODS
from ..sampled import SampledController
from ..physical import derivative_unit
from .slave import MAX_STEPS, HgadaptSlave
from .source import load_example

__all__ = ["ControllerSlave"]


def _power(x, k):
    """x ** k, inf where it overflows (as C's pow)."""
    try:
        return x ** k
    except OverflowError:
        return math.inf


class ControllerSlave(HgadaptSlave):
    """Controller FMU adapter; a subclass sets ``data_file`` (the JSON in its resources)."""

    fmu_kind = "controller"

    kind_title = "controller FMU, Khalil (1996) adaptive output feedback"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        data = self.data
        self.example = load_example(self.resources, data["source"])
        self.plant = self.example.plant
        d = data["design"]
        self.base = DesignData.from_dict(d, self.plant)
        n, m, p = self.plant.n, self.plant.m, self.plant.p
        self.n, self.m, self.p = n, m, p
        yu, uu = data.get("y_unit", "1"), data.get("u_unit", "1")
        vu = derivative_unit(uu, m)
        names = self.plant.param_names

        # inputs
        self.in_y = "y"
        self.add("y", "real", "input", start=0.0, unit=yu, description="measured plant output y(t_k)")
        yr_names = ["yr"] + [f"yr_d{k}" for k in range(1, n + 1)]
        for k, nm in enumerate(yr_names):
            self.add(nm, "real", "input", start=0.0, unit=derivative_unit(yu, k),
                     description="reference y_r" + (f", derivative {k}" if k else ""))
        yd_names = [f"y_d{k}" for k in range(1, n)]
        for k, nm in enumerate(yd_names, start=1):
            self.add(nm, "real", "input", start=0.0, unit=derivative_unit(yu, k),
                     description=f"measured derivative {k} of y (state-feedback mode only)")
        self.yr_names, self.yd_names = yr_names, yd_names
        all_inputs = ["y"] + yr_names + yd_names
        e_deps = ["y"] + yr_names[:n] + yd_names

        # parameters
        self.add("epsilon", "real", "parameter", start=self.base.epsilon, unit="s",
                 description="high-gain observer parameter epsilon (> 0)")
        self.add("sampling_period", "real", "parameter", start=0.0, unit="s",
                 description="sampling period T (a whole multiple of the communication step; "
                             "0 samples at every communication step)")
        self.add("observer_method", "string", "parameter", start=data.get("method", "forward_euler"),
                 description="observer discretization: " + ", ".join(METHODS))
        self.add("state_feedback", "boolean", "parameter", start=False,
                 description="use the measured derivatives y_d* instead of the observer")
        self.add("allow_unstable_observer", "boolean", "parameter", start=False,
                 description="run a forward-Euler observer with T/epsilon >= its stability limit r* "
                             "(false: the first fmi2DoStep is refused; true: a warning is logged)")
        self.add("S", "real", "parameter", start=self.base.S, unit=vu,
                 description="saturation level of psi: |v| <= S (> 0)")
        for i in range(p):
            self.add(f"S_{i + 1}", "real", "parameter", start=self.base.S_i[i], unit="1/s",
                     description=f"saturation level of phi_{i + 1} ({names[i]}) (> 0)")
        for i in range(p):
            self.add(f"gamma_{i + 1}", "real", "parameter", start=self.base.gamma[i][i], unit="1",
                     description=f"adaptation gain Gamma[{i + 1},{i + 1}] for {names[i]} (> 0)")
        for i in range(p):
            self.add(f"theta_hat0_{i + 1}", "real", "parameter", start=self.base.theta_hat0[i], unit="1",
                     description=f"initial estimate of {names[i]} (inside Omega)")
        for i in range(p):
            self.add(f"adapt_{i + 1}", "boolean", "parameter", start=self.base.adapt[i],
                     description=f"adapt {names[i]} (false: theta_hat_{i + 1} stays at its initial value)")
        for i in range(n):
            self.add(f"e_hat0_{i + 1}", "real", "parameter", start=0.0, unit=derivative_unit(yu, i),
                     description=f"initial observer estimate of e_{i + 1} = y^({i}) - y_r^({i})")

        # outputs
        params = [nm for nm in self.values if nm not in all_inputs]
        self.add("u", "real", "output", unit=uu, getter=self._get_u,
                 depends=all_inputs if m == 0 else [], init_depends=None, discrete=True,
                 description="control input to the plant: v when m = 0, z_1 when m > 0")
        self.add("v", "real", "output", unit=vu, getter=lambda: self.out[1], depends=all_inputs, discrete=True,
                 description="v = u^(m) = S sat(psi / S)")
        for i in range(p):
            self.add(f"theta_hat_{i + 1}", "real", "output", unit="1",
                     getter=lambda i=i: self.theta_out[i], depends=[], init_depends=params, discrete=True,
                     description=f"estimate of {names[i]} (stays in Omega_delta)")
        for i in range(n):
            self.add(f"e_hat_{i + 1}", "real", "output", unit=derivative_unit(yu, i),
                     getter=lambda i=i: self.out[0][i], depends=e_deps, discrete=True,
                     description=f"estimate of e_{i + 1} = y^({i}) - y_r^({i}) (measured error in state feedback)")
        for j, (nm, what) in enumerate((("v_saturated", "|psi| > S: the control saturation is active"),
                                        ("phi_saturated", "some |phi_i| > S_i: the adaptation saturation is active"),
                                        ("projecting", "the parameter projection is active"),
                                        ("measurement_invalid", "this sample was refused (NaN or infinite input)"))):
            self.add(nm, "boolean", "output", getter=lambda j=j: self.out[2 + j], depends=all_inputs,
                     description=what)
        self.add("invalid_samples", "integer", "output", getter=lambda: self.out[6], depends=all_inputs,
                 description="number of refused samples so far")

        self.ctrl = None
        self.N = 1
        self.sampled_at = None
        self.warned = False
        self._config_key = None
        self.theta_out = list(self.base.theta_hat0)
        self.u_state_out = 0.0
        self.out = ([0.0] * n, 0.0, False, False, False, False, 0)

    # ----------------------------------------------------------- configuration
    def _make_controller(self, T):
        """A SampledController from the current parameter values; DesignError names a bad one.

        epsilon, S, the S_i, the gamma_i and theta_hat0 are checked by DesignData; what
        only the FMU has (the method, the sampling period, the observer start) is checked here.
        """
        val = self.values
        p, n = self.p, self.n
        method = val["observer_method"]
        if method not in METHODS:
            raise DesignError(f"observer_method = {method!r} is refused: choose one of {', '.join(METHODS)}")
        ts = float(val["sampling_period"])
        if not (math.isfinite(ts) and ts >= 0.0):
            raise DesignError(f"sampling_period = {ts!r} is refused: it must be >= 0 (0: every step)")
        e0 = [float(val[f"e_hat0_{i + 1}"]) for i in range(n)]
        if not all(math.isfinite(v) for v in e0):
            raise DesignError(f"e_hat0 = {e0} is refused: the initial estimate must be finite")
        gamma = [list(row) for row in self.base.gamma]
        for i in range(p):
            gamma[i][i] = val[f"gamma_{i + 1}"]
        data = DesignData(self.plant, self.base.K, self.base.Pb, val["S"], [val[f"S_{i + 1}"] for i in range(p)],
                          gamma, self.base.alpha, val["epsilon"], [bool(val[f"adapt_{i + 1}"]) for i in range(p)],
                          [val[f"theta_hat0_{i + 1}"] for i in range(p)], name=self.base.name)
        q0 = [e0[i] * _power(data.epsilon, i) for i in range(n)]
        mode = "state" if val["state_feedback"] else "output"
        try:
            ctrl = SampledController(data, T, method=method, mode=mode, q0=q0)
        except OverflowError:      # T ** (m + 1), the exact integrator update (the native FMU checks the same)
            raise DesignError(f"sampling period T = {float(T)!r} is refused: T^{self.m + 1} overflows in the exact "
                              "update of the integrators z") from None
        if not all(math.isfinite(v) for v in q0):
            raise DesignError(f"e_hat0 = {e0} is refused: the observer's initial state e_hat0_i epsilon^(i-1) "
                              f"overflows for epsilon = {data.epsilon!r}; choose a smaller initial estimate")
        return ctrl

    def _period(self):
        ts = float(self.values["sampling_period"])
        if ts > 0:
            return ts
        return self.h if self.h is not None else float(self.data["default_step"])

    def _reconfigure(self):
        self.ctrl = self._make_controller(self._period())
        self._config_key = self.fixed_key()
        c = self.ctrl
        self.theta_out = list(c.theta_hat)
        self.u_state_out = c.z[0] if self.m else 0.0
        self.out = (list(c.e_hat), c.v, False, False, False, False, 0)
        self.sampled_at = None
        self._inputs_dirty = True

    def _configure(self):
        try:
            self._reconfigure()
        except DesignError as exc:
            self.ctrl = None
            return str(exc)
        return None

    def _check_forward_euler(self):
        """None, or the refusal of a forward-Euler observer beyond its stability limit.

        With ``allow_unstable_observer`` the run goes on and a warning is logged instead.
        """
        T, eps = self.ctrl.T, self.ctrl.observer.epsilon
        ratio = T / eps
        lim = self.data.get("forward_euler_limit")
        if not (self.values["observer_method"] == "forward_euler" and lim and ratio >= lim):
            return None
        if self.values["allow_unstable_observer"]:
            self.log_warning(f"forward-Euler observer unstable: T/epsilon = {ratio:.4g} >= {lim:.4g}; "
                             "shorten the sampling period, raise epsilon or choose backward_euler, bilinear or zoh")
            return None
        return (f"forward-Euler observer unstable: T/epsilon = {ratio:.4g} >= r* = {lim:.4g} "
                f"(T = {T:.6g} s, epsilon = {eps:.6g} s): use a smaller step or sampling_period "
                f"(T < {lim * eps:.4g} s), raise epsilon above {T / lim:.4g} s, or set observer_method "
                "to backward_euler or bilinear; allow_unstable_observer = true runs it anyway")

    def _first_step(self, h):
        ts = float(self.values["sampling_period"])
        if ts > 0:
            x = ts / h + 0.5                       # N as the native FMU rounds it (half up)
            if not (math.isfinite(x) and math.floor(x) <= MAX_STEPS):
                return (f"sampling_period = {ts!r} is more than {MAX_STEPS} communication steps of h = {h!r}: "
                        "use a longer communication step or a shorter sampling period")
            N = math.floor(x)
            if N < 1 or abs(N * h - ts) > 1e-9 * ts:
                return (f"sampling_period = {ts!r} is not a whole multiple of the communication step "
                        f"h = {h!r}: use h = sampling_period / N for a whole N >= 1, or sampling_period = 0")
            self.N = N
            return self._check_forward_euler()
        else:
            self.N = 1
            if self.ctrl.T != h:
                # The period was provisional (the default step) until now; nothing was committed yet.
                saved = self.sampled_at
                self.ctrl = self._make_controller(h)
                if saved is not None:
                    self._sample()
            return self._check_forward_euler()

    # ------------------------------------------------------------ sampling
    def _sample(self):
        c, val = self.ctrl, self.values
        yR = [val[nm] for nm in self.yr_names]
        x = [val["y"]] + [val[nm] for nm in self.yd_names] if c.mode == "state" else None
        c.sample(val["y"], yR, x)
        self.out = (c.e_hat, c.v, c.v_saturated, c.phi_saturated, c.projecting,
                    c.measurement_invalid, c.invalid_samples)
        self.sampled_at = self.k
        self._inputs_dirty = False
        if c.measurement_invalid and not self.warned:
            self.warned = True
            self.log_warning(f"t = {self.time():.9g}: sample refused: a non-finite input or control-law value "
                             f"(y = {val['y']!r}, reference {yR}); holding u = {self._get_u():.6g}, "
                             f"v = {c.v:.6g}")
        elif self.warned and not c.measurement_invalid:
            self.warned = False
            self.log_warning(f"t = {self.time():.9g}: samples accepted again after {c.invalid_samples} "
                             "refused samples in all")

    def _get_u(self):
        return self.u_state_out if self.m else self.out[1]

    def _before_get(self):
        if self.phase == "initialization":
            if self._config_key != self.fixed_key():
                try:
                    self._reconfigure()
                except DesignError:
                    self.ctrl = None
                    return
            if self.ctrl is not None and self._inputs_dirty:
                self._sample()
        elif self.phase == "stepping" and not self.refused and self._inputs_dirty:
            if self.k % self.N == 0:
                self._sample()

    def _inputs_finite(self):
        val = self.values
        names = [self.in_y] + self.yr_names + (self.yd_names if self.ctrl.mode == "state" else [])
        return all(math.isfinite(val[nm]) for nm in names)

    def _step(self, t, h):
        if self.k % self.N == 0:
            if self.sampled_at != self.k or self._inputs_dirty:
                self._sample()
            c = self.ctrl
            if c.measurement_invalid and not c._have_prev and self._inputs_finite():
                # No sample accepted yet, and this one refused with finite inputs: the controller cannot
                # compute and would hold u for the whole run (as the native FMU: the step is refused).
                yR = [self.values[nm] for nm in self.yr_names]
                self.log_error(f"doStep refused: t = {self.time():.9g}: the controller cannot compute: no sample "
                               f"was accepted yet and this one, from finite inputs (y = {self.values['y']!r}, "
                               f"reference {yR}), gives a non-finite observer estimate or control law; check "
                               "epsilon, e_hat0 and the plant's functions, or the size of the inputs")
                return False
            self.ctrl.advance()
        if (self.k + 1) % self.N == 0:
            c = self.ctrl
            self.theta_out = list(c.theta_hat)
            self.u_state_out = c.z[0] if self.m else 0.0
        self._inputs_dirty = False
        return True

    # ------------------------------------------------------------------ state
    def _save(self):
        return {"ctrl": None if self.ctrl is None else self.ctrl.get_state(),
                "T": None if self.ctrl is None else self.ctrl.T, "N": self.N,
                "sampled_at": self.sampled_at, "warned": self.warned,
                "theta_out": list(self.theta_out), "u_state_out": self.u_state_out,
                "out": [list(self.out[0])] + list(self.out[1:]), "inputs_dirty": self._inputs_dirty}

    def _restore(self, data):
        if data["ctrl"] is None:
            self.ctrl = None
        else:
            try:
                self.ctrl = self._make_controller(data["T"])
            except DesignError:
                # a state taken before initialization ended, or of a run whose parameters were refused, may
                # hold values the design refuses (set after its controller was made): it restores without a
                # controller, remade at initialization (as the native FMU's); a running state may not
                if self.phase == "stepping" and not self.refused:
                    raise
                self.ctrl, self._config_key = None, None
            else:
                self._config_key = self.fixed_key()
                self.ctrl.set_state(data["ctrl"])
        self.N, self.sampled_at, self.warned = data["N"], data["sampled_at"], data["warned"]
        self.theta_out, self.u_state_out = list(data["theta_out"]), data["u_state_out"]
        out = data["out"]
        self.out = (list(out[0]),) + tuple(out[1:])
        self._inputs_dirty = data["inputs_dirty"]
