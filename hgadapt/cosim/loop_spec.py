"""One closed-loop co-simulation as plain data: :class:`LoopSpec`, and the check of its times.

A LoopSpec is what a sweep sends to a worker and what ``hgadapt cosim`` builds from
its options; :func:`hgadapt.cosim.closed_loop.run_loop` runs it.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

from ..errors import HgadaptError

__all__ = ["LoopSpec", "check_times", "MAX_STEPS"]

MAX_STEPS = 1_000_000
"""The most communication steps one run may take (stop / T): the recorded rows are kept in memory."""


def check_times(T, stop):
    """The stop time actually used and the number of steps, for a sampling period T and a stop time.

    Returns ``(stop_used, steps, note)``: ``note`` is None, or says which stop time is used
    when ``stop`` is not a whole number of T (it is rounded to the nearest one).

    Raises
    ------
    HgadaptError
        For a T or stop that is not finite and > 0, no step at all (T > stop), or more
        than :data:`MAX_STEPS` steps.
    """
    T, stop = float(T), float(stop)
    if not (math.isfinite(T) and T > 0):
        raise HgadaptError(f"T = {T:g}: the sampling period must be finite and > 0 (seconds)")
    if not (math.isfinite(stop) and stop > 0):
        raise HgadaptError(f"stop = {stop:g}: the stop time must be finite and > 0 (seconds)")
    ratio = stop / T
    steps = round(ratio) if math.isfinite(ratio) else math.inf
    if steps < 1:
        raise HgadaptError(f"T = {T:g} with stop = {stop:g}: not one step; T must be <= stop")
    if steps > MAX_STEPS:
        raise HgadaptError(f"stop / T = {ratio:.4g} steps: at most {MAX_STEPS:,} steps per run "
                           "(the rows are kept in memory); use a larger T or a shorter stop")
    used = steps * T
    note = None
    if abs(used - stop) > 1e-9 * max(1.0, stop):
        note = f"stop = {stop:g} is not a whole number of T = {T:g}: running {steps} steps, to t = {used:.9g}"
    return used, steps, note


@dataclass
class LoopSpec:
    """One closed-loop co-simulation.

    Attributes
    ----------
    target : str
        ``example1`` .. ``example3`` or a design file (its FMUs are built when missing).
    fmu_dir : str
        Where the FMUs are (and are built).
    epsilon, T : float
        Observer epsilon and sampling period = communication step (s). None: the
        design's epsilon and the FMU's default step.
    stop : float or None
        Stop time (s); None: the FMU's default.
    method : str
        Observer discretization.
    delay : int
        Steps of computation delay on controller.u -> plant.u.
    noise : float
        Standard deviation of the measurement noise on y.
    seed : int
    y0 : float
        Initial plant output (our plant FMUs start at rest there).
    mode : {"output", "state"}
    controller, plant, reference : dict
        Further FMU parameters (for instance ``theta_hat0_1``, ``theta``).
    plant_fmu : dict or None
        A third-party plant: ``path``, ``y``, ``u``, optional ``y_d`` (list), ``parameters``,
        ``y_depends_on_u`` (default: what its ModelStructure says; false declares y and
        y_d independent of u at the same instant, as for any plant of relative degree >= 1).
    reference_fmu : dict or None
        A third-party reference: ``path``, ``yr`` (its names for y_r, y_r', ..., y_r^(n),
        n + 1 of them), optional ``parameters`` (then ``reference`` must be empty).
    observer_start : {"zero", "consistent"}
        ``zero``: the observer starts at e_hat(0) = 0 (it peaks when e(0) != 0);
        ``consistent``: at the true initial error of our plant FMU started at rest at
        y0 (:func:`hgadapt.simulate.consistent_q0`), which removes the peaking.  Not
        for a third-party plant (its initial state is not known here).
    runtime : {"python", "native"} or None
        Which FMUs run: the pythonfmu ones or the native C ones (``*_native.fmu``; a kind
        with no native FMU yet runs its Python one).  None (the default) is resolved when
        the LoopSpec is made, by :func:`hgadapt.build.resolve_runtime` (the command line's
        choice too): native when a C compiler is available, else python.
    controller_fmu : str or None
        A controller FMU to run instead of the target's (``hgadapt cosim LOOP.ssp``: the SSP's); with
        ``plant_fmu`` and ``reference_fmu`` given too, no FMU of the target is built.
    fmi_version : {2, 3}
        Which FMI version the native FMUs are (3: ``*_native_fmi3.fmu``, native runtime only).
    record : {"full", "minimal"}
        ``full``: every signal, the true errors e_2.. and all flags; ``minimal`` (what a
        sweep's metrics need, and faster: no Boolean reads): y, yr, u, v, theta_hat;
        ``v_saturated`` is then |v| = S (v sits exactly at +-S when saturated).
    ordering : {"gauss-seidel", "jacobi", "jacobi-initial-exchange"}
        How the master exchanges values at each step (:data:`hgadapt.cosim.master.ORDERINGS`):
        ``gauss-seidel`` (the default) sets each input from its source's value at the same
        instant, in dependency order, so the controller answers y(t_k) with u for
        [t_k, t_k + T); ``jacobi`` reads every output before it sets any input (the
        controller's answer reaches the plant one step later, as in a plain Jacobi master);
        ``jacobi-initial-exchange`` makes the first step's exchange as Gauss-Seidel does and
        every later one as Jacobi does.
    loop : {"c", "python"} or None
        Which stepping loop runs the steps (the results are the same bit for bit): C
        (``hgadapt/native/c/hg_loop.c``, compiled once per machine) or Python; None:
        ``$HGADAPT_LOOP`` if set, else C when it compiles here.
    """

    target: str = "example3"
    fmu_dir: str = "build"
    epsilon: float = None
    T: float = None
    stop: float = None
    method: str = "forward_euler"
    delay: int = 0
    noise: float = 0.0
    seed: int = 0
    y0: float = 0.0
    mode: str = "output"
    controller: dict = field(default_factory=dict)
    plant: dict = field(default_factory=dict)
    reference: dict = field(default_factory=dict)
    plant_fmu: dict = None
    reference_fmu: dict = None
    record: str = "full"
    observer_start: str = "zero"
    runtime: str = None
    fmi_version: int = 2
    controller_fmu: str = None
    ordering: str = "gauss-seidel"
    loop: str = None

    def __post_init__(self):
        from .master import check_loop, check_ordering
        check_ordering(self.ordering)
        check_loop(self.loop)
        if self.runtime is None:
            from ..build import resolve_runtime
            self.runtime = resolve_runtime(None)[0]

    def to_dict(self):
        return asdict(self)
