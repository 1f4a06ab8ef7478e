"""The FMUs a loop runs: built when missing or stale, and instances pooled per process.

An FMU is stale when it carries other code than this process runs (its code id,
:func:`hgadapt.targets.carried_code_id`); :func:`ensure_fmus` rebuilds it with
:func:`hgadapt.build.build_target`.  :class:`FMUPool` keeps instances for reuse
with ``fmi2Reset`` (fmpy's advice for sweeps).
"""

from __future__ import annotations

import os

from ..errors import HgadaptError
from ..build import NATIVE_KINDS, build_target, resolve_runtime
from ..targets import (
    KINDS,
    RUNTIMES,
    carried_code_id,
    current_code_id,
    example_of,
    fmu_file_name,
    resolve,
)
from .fmu import FMUInstance

__all__ = ["ensure_fmus", "FMUPool", "forbid_builds"]

_NO_BUILDS = [None]


def forbid_builds(reason):
    """From now on, in this process, refuse to build an FMU (:func:`ensure_fmus` raises, saying ``reason``).

    A dask worker runs the FMUs its client shipped (:mod:`hgadapt.cosim.shipping`): one missing
    or stale there is an error, not a build.  ``None`` allows builds again.
    """
    _NO_BUILDS[0] = reason


def _names(target):
    """The FMU name of a target (the FMUs are ``<kind>_<name>.fmu``)."""
    return resolve(target, load=example_of)[1]


def _built_by_this_version(path):
    """True when the FMU at ``path`` carries the code this process runs (its code id)."""
    return carried_code_id(path) == current_code_id()


def ensure_fmus(target, fmu_dir="build", runtime=None, fmi_version=2):
    """Paths of the controller, plant and reference FMUs of ``target``, built when missing or stale.

    An FMU counts as stale when it carries other code than this process runs (its
    code id: a hash of the hgadapt package it was built from).  With
    ``runtime = "native"`` the kinds that have a native FMU use it; None (the default):
    :func:`hgadapt.build.resolve_runtime`'s choice, native when a C compiler is available.
    ``fmi_version = 3``: the native FMI 3.0 FMUs (``*_native_fmi3.fmu``; native only).
    """
    if runtime is None:
        runtime = resolve_runtime(None)[0]
    if runtime not in RUNTIMES:
        raise HgadaptError(f"runtime must be one of {', '.join(RUNTIMES)}, got {runtime!r}")
    from ..native.build import check_fmi_version
    fmi_version = check_fmi_version(fmi_version)
    if fmi_version == 3 and runtime != "native":
        raise HgadaptError("the FMI 3.0 FMUs are native (C) only: use runtime = \"native\" with fmi_version = 3")
    name = _names(target)
    runtimes = {k: ("native" if runtime == "native" and k in NATIVE_KINDS else "python") for k in KINDS}
    paths = {k: os.path.join(fmu_dir, fmu_file_name(name, k, rt, fmi_version)) for k, rt in runtimes.items()}
    stale = {}
    for kind, path in paths.items():
        if not (os.path.isfile(path) and _built_by_this_version(path)):
            stale.setdefault(runtimes[kind], []).append(kind)
    if stale and _NO_BUILDS[0]:
        missing = [paths[k] for kinds in stale.values() for k in kinds]
        raise HgadaptError(f"{', '.join(missing)}: missing or built by another hgadapt, and {_NO_BUILDS[0]}")
    for rt, kinds in stale.items():
        build_target(target, fmu_dir, kinds=kinds, validate=False, runtime=rt, fmi_version=fmi_version)
    return paths


class FMUPool:
    """FMU instances kept per process and reused with ``fmi2Reset`` (fmpy's advice for sweeps)."""

    def __init__(self):
        self.free = {}      # path -> instances ready for reuse
        self.unzip = {}     # path -> the folder it was extracted to (extract once per process)

    def acquire(self, path, name):
        """A fresh-state instance of the FMU at ``path``: a pooled one after fmi2Reset, or a new one."""
        stack = self.free.get(path)
        while stack:
            inst = stack.pop()
            try:
                inst.reset()
                return inst
            except Exception:
                inst.broken = True
        inst = FMUInstance(path, name, unzip_dir=self.unzip.get(path))
        self.unzip[path] = inst.unzip_dir
        return inst

    def release(self, path, inst):
        if inst.broken or inst.freed:
            return
        self.free.setdefault(path, []).append(inst)
