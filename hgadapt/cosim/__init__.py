"""Co-simulation on fmpy.

- :mod:`hgadapt.cosim.fmu`: one FMU instance (names resolved once, log messages kept).
- :mod:`hgadapt.cosim.master`: the fixed-step master (zero-delay ordering from the
  FMUs' ModelStructure, delays, noise, clean failure with the partial result).
- :mod:`hgadapt.cosim.closed_loop`: the standard controller + plant + reference loop
  of a design, and its metrics.
- :mod:`hgadapt.cosim.sweep`: ``hgadapt sweep`` over epsilon x T and more.
"""
