"""FMI 2.0 co-simulation adapters (pythonfmu) over the hgadapt mathematics.

- :mod:`hgadapt.fmu.slave`: the FMI plumbing shared by every hgadapt FMU (units,
  ModelStructure dependencies, the calling-sequence and step checks, state
  save/restore, logging instead of exceptions).
- :mod:`hgadapt.fmu.controller`, :mod:`hgadapt.fmu.plant`,
  :mod:`hgadapt.fmu.reference`: the three kinds of FMU, thin over
  :class:`~hgadapt.sampled.SampledController`, :class:`~hgadapt.physical.PhysicalPlant`
  and the reference generators.
- :mod:`hgadapt.fmu.build`: the pythonfmu FMU of a prepared target (``hgadapt build
  --runtime python``; the front end :mod:`hgadapt.build` dispatches by runtime to it and
  to its C peer :mod:`hgadapt.native.build`).

Everything an FMU runs (this package but :mod:`~hgadapt.fmu.build`) imports
neither numpy nor scipy: a C or C++ host that loads the FMU would crash at exit
otherwise (see :mod:`hgadapt._linalg`).
"""
