"""The FMU adapter scripts of the catalogue examples, one file per FMU.

Each script is a thin ``Fmi2Slave`` subclass over :mod:`hgadapt.fmu`; ``hgadapt
build`` copies it into its FMU under its own module name.  The files are the
rendering of :data:`hgadapt.fmu.build.SCRIPT_TEMPLATE` (a test keeps them so).
"""
