"""The pytest plugin of :mod:`hgadapt.testing` (entry point ``pytest11``: ``hgadapt``).

Options: ``--hgadapt-fmus DIR`` (the FMU folder of :func:`hgadapt.testing.run_loop`; FMUs are
built there when missing or stale; default ``build``), ``--hgadapt-runtime native|python``.
Fixture: ``hgadapt_loop``, :func:`hgadapt.testing.run_loop` with those options.
"""

from __future__ import annotations

import pytest


def pytest_addoption(parser):
    group = parser.getgroup("hgadapt", "hgadapt co-simulation tests")
    group.addoption("--hgadapt-fmus", dest="hgadapt_fmus", default=None,
                    help="folder of the FMUs hgadapt.testing.run_loop runs (built there when missing or stale; "
                         "default build/)")
    group.addoption("--hgadapt-runtime", dest="hgadapt_runtime", default=None, choices=("native", "python"),
                    help="native (C) or python (pythonfmu) FMUs (default native when a C compiler is available)")


def pytest_configure(config):
    fmus, runtime = config.getoption("hgadapt_fmus"), config.getoption("hgadapt_runtime")
    if fmus is not None or runtime is not None:
        from . import configure
        configure(fmu_dir=fmus, runtime=runtime)


@pytest.fixture
def hgadapt_loop():
    """:func:`hgadapt.testing.run_loop`, with the session's ``--hgadapt-fmus`` and ``--hgadapt-runtime``."""
    from . import run_loop
    return run_loop
