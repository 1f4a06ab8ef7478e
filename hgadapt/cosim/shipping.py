"""A sweep on a dask cluster without a shared file system: the client ships what the runs need.

The workers of a cluster may run on other machines, in other folders, under other users: they
can read neither the client's FMU folder nor its design file.  So, before any run is submitted,

1. :func:`check_workers` asks every worker which hgadapt it runs (version and code id, the
   hash of the package an FMU carries) and refuses, naming the worker, one that differs from
   the client's: its FMUs would be stale there, and a worker never builds one;
2. :func:`ship` sends the bytes of the three FMUs, of a third-party plant or reference FMU,
   and of a design file, keyed by the SHA-256 of their content, in a dask worker plugin
   (:class:`ShippedFiles`, ``Client.register_plugin``): every worker, also one that joins
   later, unpacks them once, when the plugin reaches it, into a folder of its own under its
   temporary directory (``hgadapt-shipped-<uid>/<hash>/``, each file checked against its
   hash and renamed into place whole).  A plugin is no task: the cluster's task list holds
   the runs only, and :func:`unship` removes the plugin when the sweep ends;
3. each task (:func:`run_shipped`) points its run at those copies, forbids any FMU build in
   that process (:func:`hgadapt.cosim.provision.forbid_builds`), and runs it with the sweep's
   ``run_one``.
"""

from __future__ import annotations

import hashlib
import os
import tempfile

from ..errors import HgadaptError
from ..targets import is_design_file

from distributed.diagnostics.plugin import WorkerPlugin

__all__ = ["identity", "check_workers", "ship", "unship", "run_shipped", "shipped_folder", "ShippedFiles",
           "refuse_other_versions"]


class ShippedFiles(WorkerPlugin):
    """A worker plugin that writes the files a sweep needs on each worker, once (see the module docstring)."""

    idempotent = True

    def __init__(self, manifest, data):
        self.manifest, self.data = manifest, data
        self.name = "hgadapt-files-" + os.path.basename(shipped_folder(manifest))

    def setup(self, worker):
        _unpack(self.manifest, self.data)


def identity():
    """What a worker must share with the client: hgadapt's version and code id."""
    import hgadapt
    from ..targets import current_code_id
    return {"version": hgadapt.__version__, "code_id": current_code_id()}


def check_workers(client, mine=None):
    """Refuse a cluster with no worker, or with a worker whose hgadapt differs from this one.

    Raises
    ------
    HgadaptError
        Naming the worker, its version and code id, and this client's.
    """
    mine = mine or identity()
    theirs = client.run(identity)
    if not theirs:
        raise HgadaptError("the dask scheduler has no worker: start one with dask worker SCHEDULER_ADDRESS")
    refuse_other_versions(mine, theirs)
    return theirs


def refuse_other_versions(mine, theirs):
    """HgadaptError naming the first worker (address -> identity) whose hgadapt is not ``mine``."""
    for address, other in sorted(theirs.items()):
        if other != mine:
            raise HgadaptError(
                f"dask worker {address} runs hgadapt {other.get('version')} (code id {other.get('code_id')}), "
                f"this client hgadapt {mine['version']} (code id {mine['code_id']}): install the same hgadapt "
                "on every worker (a worker runs the FMUs the client sends and builds none)")


def _digest(data):
    return hashlib.sha256(data).hexdigest()


def ship(client, common, paths):
    """Send the files the runs need to every worker; returns (common for :func:`run_shipped`, plugin name).

    ``paths``: the controller, plant and reference FMUs of the sweep (``kind -> path``).  A
    third-party plant or reference (``common["plant_fmu"]``, ``["reference_fmu"]``) and a design
    file target are shipped as well.
    """
    files = {f"fmu:{kind}": path for kind, path in paths.items()}
    for key in ("plant_fmu", "reference_fmu"):
        if common.get(key):
            files[key] = common[key]["path"]
    if is_design_file(common["target"]):
        files["design"] = common["target"]
    manifest, data = {}, {}
    for role, path in files.items():
        try:
            with open(path, "rb") as fh:
                content = fh.read()
        except OSError as exc:
            raise HgadaptError(f"cannot read {path} to send it to the dask workers: {exc.strerror}") from None
        digest = _digest(content)
        manifest[role] = (digest, os.path.basename(path))
        data[digest] = content
    plugin = ShippedFiles(manifest, data)
    client.register_plugin(plugin)
    return dict(common, shipped=manifest), plugin.name


def unship(client, name):
    """Remove the plugin :func:`ship` registered (its files stay in the workers' temporary folders)."""
    try:
        client.unregister_worker_plugin(name)
    except Exception:          # the cluster went away, or the plugin with it: nothing left to remove
        pass


def shipped_folder(manifest):
    """The worker's folder for one set of shipped files (named by their hashes)."""
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    key = _digest("\0".join(f"{r}={d}/{n}" for r, (d, n) in sorted(manifest.items())).encode())[:20]
    return os.path.join(tempfile.gettempdir(), f"hgadapt-shipped-{uid}", key)


def _unpack(manifest, blobs=None):
    """Write the shipped files (once per worker) into :func:`shipped_folder`; returns role -> local path.

    Without ``blobs`` only find them (HgadaptError when one is not there)."""
    folder = shipped_folder(manifest)
    os.makedirs(folder, exist_ok=True)
    local = {}
    for role, (digest, name) in manifest.items():
        path = os.path.join(folder, name)
        if not os.path.isfile(path):
            if blobs is None:
                raise HgadaptError(f"{name}, which the client sent, is not on this dask worker ({path})")
            content = blobs[digest]
            if _digest(content) != digest:
                raise HgadaptError(f"{name} arrived damaged on this dask worker (its SHA-256 is not the client's)")
            part = f"{path}.{os.getpid()}.part"
            with open(part, "wb") as fh:
                fh.write(content)
            os.replace(part, path)      # whole or not at all, whichever task of this worker gets there first
        local[role] = path
    return local


def run_shipped(run, common, run_one, failed_row):
    """On a dask worker: run one grid point on the files :class:`ShippedFiles` unpacked; returns its CSV row.

    ``run_one(run, common)`` runs it (:func:`hgadapt.cosim.sweep.run_one`, passed in by the sweep,
    which imports this module); ``failed_row(run, error)`` is the row of a run that cannot start.
    """
    from .provision import forbid_builds
    try:
        local = _unpack(common["shipped"])
    except Exception as exc:           # a run that cannot start is a row, not the end of the sweep
        return failed_row(run, f"{type(exc).__name__}: {exc}")
    forbid_builds("this dask worker runs the FMUs the client sent and builds none")
    c = {k: v for k, v in common.items() if k != "shipped"}
    c["fmu_dir"] = os.path.dirname(local["fmu:controller"])
    if "design" in local:
        c["target"] = local["design"]
    for key in ("plant_fmu", "reference_fmu"):
        if key in local:
            c[key] = dict(common[key], path=local[key])
    if c.get("controller_fmu"):          # an SSP's controller (hgadapt sweep LOOP.ssp): the shipped copy
        c["controller_fmu"] = local["fmu:controller"]
    return run_one(run, c)
