"""Co-simulation on fmpy: FMU instances (:mod:`hgadapt.cosim.fmu`); the master and the sweeps build on it."""
