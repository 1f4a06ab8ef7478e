"""The plant FMU: a catalogue (or user) plant's physical state-space model, integrated inside the step.

A thin adapter over :class:`hgadapt.physical.PhysicalPlant`.  Over each
communication step [t_k, t_k + h) the input u is held (the FMU does not
interpolate inputs) and the state is advanced with classical Runge-Kutta steps
of at most ``internal_step`` (N = ceil(h / internal_step) equal steps), so the
plant's own integration error, O(internal_step^4), stays far below the O(h)
error of the sampling.

Interface
---------
input
    ``u``.
outputs
    ``y``; ``y_d1`` .. ``y_d(n-1)`` (the derivatives of y, for state feedback;
    offered when m <= 1, since they need u .. u^(m-1) and only u is an input);
    the physical states (named as in the model; ``state_<name>`` where a name
    is taken, as Example 2's ``y``).  ``y`` and the states do not
    depend on u at a communication point; ``y_d(k)`` does for k >= n - m (the
    relative degree), as ModelStructure declares.
parameters
    the physical parameters of the model; ``y0`` (initial output, the plant at
    rest there); ``internal_step``.

A step whose state turns non-finite is refused (``fmi2Discard``) and the state
stays at the last communication point.  A communication step that needs more than
:data:`MAX_SUBSTEPS` Runge-Kutta substeps is refused at the first ``fmi2DoStep``,
naming h and the cap; a ``y0`` whose state at rest is not finite is refused at
initialization.
"""

from __future__ import annotations

import math

from ..physical import rk4_step
from ..physical import derivative_unit
from .slave import HgadaptSlave
from .source import load_example

__all__ = ["PlantSlave", "MAX_SUBSTEPS"]

# The most Runge-Kutta substeps one communication step may take (HG_MAX_SUBSTEPS of the native plant):
# about a second of work natively, minutes here; a longer step is refused at the first fmi2DoStep.
MAX_SUBSTEPS = 10_000_000


class PlantSlave(HgadaptSlave):
    """Plant FMU adapter; a subclass sets ``data_file``."""

    fmu_kind = "plant"

    kind_title = "physical plant model, plant FMU"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        data = self.data
        ex = load_example(self.resources, data["source"])
        self.physical = ph = ex.physical
        n, m = ex.plant.n, ex.plant.m
        self.n, self.m = n, m
        yu, uu = ph.output_unit, ph.input_unit
        self.add("u", "real", "input", start=0.0, unit=uu, description="plant input u, held over the step")
        self.param_names = list(ph.params)
        for name in self.param_names:
            self.add(name, "real", "parameter", start=float(ph.params[name]), unit="1",
                     description=f"physical parameter {name} of {ph.name}")
        self.add("y0", "real", "parameter", start=0.0, unit=yu,
                 description="initial output; the plant starts at rest there")
        self.add("internal_step", "real", "parameter", start=float(data["internal_step"]), unit="s",
                 description="largest Runge-Kutta step inside a communication step (> 0)")
        params = self.param_names + ["y0"]
        self.add("y", "real", "output", unit=yu, getter=lambda: ph.output(self.xi), depends=[],
                 init_depends=params, description="plant output y")
        self.offer_derivatives = m <= 1
        if self.offer_derivatives:
            for k in range(1, n):
                self.add(f"y_d{k}", "real", "output", unit=derivative_unit(yu, k),
                         getter=lambda k=k: self._io()[k], depends=["u"] if k >= n - m else [],
                         init_depends=None, description=f"derivative {k} of y")
        units = list(ph.state_units) or ["1"] * ph.n_states
        for i, state in enumerate(ph.state_names):
            # A state named like an output (Example 2's y) gets a prefix; the names stay unique.
            name = f"state_{state}" if state in self._meta else state
            self.add(name, "real", "output", unit=units[i], getter=lambda i=i: self.xi[i], depends=[],
                     init_depends=params, description=f"physical state {state}")
        self.xi = list(ph.initial_state(0.0))
        self.prm = dict(ph.params)
        self._config_key = None

    def _io(self):
        z = [self.values["u"]] if self.m else []
        return self.physical.io_state(self.xi, z, self.prm)

    def _check(self):
        for name in self.param_names + ["y0"]:
            v = float(self.values[name])
            if not math.isfinite(v):
                return f"{name} = {v!r} is refused: it must be finite"
        hs = float(self.values["internal_step"])
        if not (math.isfinite(hs) and hs > 0):
            return f"internal_step = {hs!r} is refused: it must be finite and > 0"
        y0 = float(self.values["y0"])
        try:
            rest = [float(v) for v in self.physical.initial_state(y0)]
        except (OverflowError, ValueError, ZeroDivisionError):
            rest = [math.nan]
        if not all(math.isfinite(v) for v in rest):
            return f"y0 = {y0!r} is refused: the plant's state at rest there is not finite"
        return None

    def _first_step(self, h):
        hs = float(self.values["internal_step"])
        substeps = h / hs
        if substeps - 1e-9 <= MAX_SUBSTEPS:
            return None
        return (f"h = {h!r} needs {substeps:.3g} Runge-Kutta substeps of internal_step = {hs!r}, more than the "
                f"cap of {MAX_SUBSTEPS}: use a communication step of at most {MAX_SUBSTEPS * hs!r}, "
                "or a larger internal_step")

    def _reconfigure(self):
        self.prm = {name: float(self.values[name]) for name in self.param_names}
        self.xi = [float(v) for v in self.physical.initial_state(float(self.values["y0"]))]
        self._config_key = self.fixed_key()

    def _configure(self):
        msg = self._check()
        if msg:
            return msg
        self._reconfigure()
        return None

    def _before_get(self):
        if self.phase == "initialization" and self._config_key != self.fixed_key():
            if self._check() is None:
                self._reconfigure()

    def _step(self, t, h):
        n_sub = max(1, math.ceil(h / float(self.values["internal_step"]) - 1e-9))    # <= the cap (_first_step)
        hs = h / n_sub
        u = float(self.values["u"])
        if not math.isfinite(u):
            self.log_error(f"t = {t:.9g}: the input u = {u!r} is not finite; step refused")
            return False
        xi, rhs, prm = self.xi, self.physical.rhs, self.prm
        for _ in range(n_sub):
            xi = rk4_step(rhs, xi, u, prm, hs)
        if not all(math.isfinite(v) for v in xi):
            self.log_error(f"t = {t:.9g}: the plant state became non-finite over [t, t + {h:g}] "
                           f"with u = {u:.6g}; step refused, state kept at t")
            return False
        self.xi = xi
        return True

    def _save(self):
        return {"xi": list(self.xi), "prm": dict(self.prm)}

    def _restore(self, data):
        self.xi = list(data["xi"])
        self.prm = dict(data["prm"])
        self._config_key = self.fixed_key()
