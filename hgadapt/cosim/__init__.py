"""Co-simulation on fmpy.

- :mod:`hgadapt.cosim.fmu`: one FMU instance (names resolved once, log messages kept).
- :mod:`hgadapt.cosim.master`: the fixed-step master (zero-delay ordering from the
  FMUs' ModelStructure, delays, noise, clean failure with the partial result).
- :mod:`hgadapt.cosim.loop_spec`: one closed-loop run as plain data (:class:`LoopSpec`).
- :mod:`hgadapt.cosim.provision`: the FMUs a loop runs, built when missing or stale, pooled.
- :mod:`hgadapt.cosim.closed_loop`: the standard controller + plant + reference loop
  of a design, wired and run (:func:`run_loop`).
- :mod:`hgadapt.cosim.metrics`: a run's metrics and the state-feedback benchmark.
- :mod:`hgadapt.cosim.sweep`: ``hgadapt sweep`` over epsilon x T and more.
"""
