"""Co-simulation on fmpy.

The public API (``from hgadapt.cosim import ...``; :data:`__all__`):

- :class:`LoopSpec` (:mod:`~hgadapt.cosim.loop_spec`): one closed-loop run as plain data;
- :func:`run_loop` (:mod:`~hgadapt.cosim.closed_loop`): run it on the FMUs;
- :func:`ensure_fmus`, :class:`FMUPool` (:mod:`~hgadapt.cosim.provision`): the FMUs a loop
  runs, built when missing or stale, and their instances pooled;
- :class:`SweepSpec`, :func:`sweep` (:mod:`~hgadapt.cosim.sweep`): ``hgadapt sweep``.

The modules:

- :mod:`hgadapt.cosim.fmu`: one FMU instance (names resolved once, log messages kept).
- :mod:`hgadapt.cosim.master`: the fixed-step master (zero-delay ordering from the
  FMUs' ModelStructure, delays, noise, clean failure with the partial result).
- :mod:`hgadapt.cosim.loop_spec`: one closed-loop run as plain data (:class:`LoopSpec`).
- :mod:`hgadapt.cosim.provision`: the FMUs a loop runs, built when missing or stale, pooled.
- :mod:`hgadapt.cosim.closed_loop`: the standard controller + plant + reference loop
  of a design, wired and run (:func:`run_loop`).
- :mod:`hgadapt.cosim.metrics`: a run's metrics and the state-feedback benchmark.
- :mod:`hgadapt.cosim.config`: the TOML configuration of ``cosim``, ``sweep``, ``limits`` and ``check``.
- :mod:`hgadapt.cosim.sweep`: ``hgadapt sweep`` over epsilon x T and more;
  :mod:`hgadapt.cosim.verdicts` (a row's verdicts) and :mod:`hgadapt.cosim.sweep_figures`.
- :mod:`hgadapt.cosim.limits`: the measuring side of ``hgadapt limits``.
- :mod:`hgadapt.cosim.workers`: the local worker processes of both (started with Ctrl-C held,
  stopped at once on an interrupt).
- :mod:`hgadapt.cosim.regression`: an FMU replayed through its reference results
  (:mod:`hgadapt.cross_check`) and compared within the tube.
- :mod:`hgadapt.cosim.checks`: ``hgadapt check``'s named checks and their requirements;
  :mod:`hgadapt.cosim.check_report` (JUnit XML, the Markdown table, report.json).

The names are loaded on first use: importing :mod:`hgadapt.cosim` (or one of its
modules) imports neither fmpy nor the builders.  ``hgadapt.cosim.sweep`` is the function
:func:`~hgadapt.cosim.sweep.sweep`; the module's other names import as ``from
hgadapt.cosim.sweep import parse_axis``.
"""

import sys

from .._exports import ExportingPackage, lazy_exports

_EXPORTS = {"LoopSpec": "loop_spec", "run_loop": "closed_loop", "FMUPool": "provision",
            "ensure_fmus": "provision", "SweepSpec": "sweep", "sweep": "sweep"}

__all__ = ["LoopSpec", "run_loop", "FMUPool", "ensure_fmus", "SweepSpec", "sweep"]

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, __all__)

# hgadapt.cosim.sweep is the function (the export), also once the submodule of that name is imported
# (see hgadapt._exports); its module's names: from hgadapt.cosim.sweep import SweepSpec, ...
sys.modules[__name__].__class__ = ExportingPackage
