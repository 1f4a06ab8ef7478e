"""Native (C) FMUs: the same FMUs as :mod:`hgadapt.fmu`, with no Python at run time.

- :mod:`~hgadapt.native.trace`: a plant's functions as sympy expressions (from
  ``IOPlant.from_expressions`` or traced from plain ``math`` functions);
- :mod:`~hgadapt.native.codegen`: the one generated C file of an FMU (plant functions,
  design numbers, variables);
- :mod:`~hgadapt.native.compiler`: finding a C compiler (the machine's ``cc`` or the
  ``ziglang`` package) and compiling, also for Windows and macOS;
- :mod:`~hgadapt.native.build`: ``hgadapt build --runtime native`` (the peer of
  :mod:`hgadapt.fmu.build` under the front end :mod:`hgadapt.build`).

The generic C (FMI glue, observer, laws, projection) is in ``hgadapt/native/c/``,
written once and held to the Python by the back-to-back tests.
"""
