"""A sweep on a dask cluster that shares no files with the client.

The scheduler and the workers are processes of their own (``dask scheduler``, ``dask worker``)
started in another working directory with another HOME; the client's FMU folder is deleted as
soon as the files were sent, and a design file is named by a path relative to the client's
working directory, which the workers cannot resolve.  The rows must be the local sweep's.
"""

import os
import shutil
import subprocess
import sys
import time

import pytest

from hgadapt.cosim.sweep import SweepSpec, sweep
from hgadapt.errors import HgadaptError

from conftest import USER_DESIGN

distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    root = tmp_path_factory.mktemp("cluster")
    home, cwd = root / "home", root / "elsewhere"
    home.mkdir()
    cwd.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("HGADAPT_CACHE_DIR", "XDG_CACHE_HOME", "PYTHONPATH")}
    env["HOME"] = str(home)
    sched_file = root / "scheduler.json"
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--scheduler-file",
                               str(sched_file), "--port", "0", "--no-dashboard"], cwd=cwd, env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        deadline = time.monotonic() + 60
        while not sched_file.is_file() and time.monotonic() < deadline:
            time.sleep(0.2)
        procs.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", "--scheduler-file",
                                       str(sched_file), "--nworkers", "2", "--nthreads", "1", "--no-dashboard",
                                       "--local-directory", str(root / "worker-space")], cwd=cwd, env=env,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        client = distributed.Client(scheduler_file=str(sched_file), timeout="30s")
        client.wait_for_workers(2, timeout=60)
        address = client.scheduler.address
        client.close()
        yield address
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()


def _key(rows):
    return {(r["epsilon"], r["T"]): (r["status"], r["rms_e"], r["peak_u"], r["rms_e_excess"], r["sf_distance_y"]) for r in rows}


def _deleting_after_shipping(monkeypatch, folder):
    import importlib
    shipping = importlib.import_module("hgadapt.cosim.shipping")
    original = shipping.ship

    def ship_then_delete(client, common, paths):
        out = original(client, common, paths)
        shutil.rmtree(folder)                     # gone before any run starts
        return out
    monkeypatch.setattr(shipping, "ship", ship_then_delete)


def _client_copy(fmu_dir, target, dest):
    from hgadapt.cosim.provision import ensure_fmus
    paths = ensure_fmus(target, fmu_dir, "native")
    dest.mkdir()
    for p in paths.values():
        shutil.copy2(p, dest)


@pytest.mark.parametrize("design", [False, True])
def test_a_sweep_on_workers_that_share_no_files_with_the_client(fmu_dir, cluster, tmp_path, monkeypatch, design):
    target = USER_DESIGN if design else "example3"
    kw = dict(epsilon=[0.02, 0.05], T=[2e-3], stop=2.0, transient=1.0, runtime="native")
    local = sweep(SweepSpec(target, fmu_dir=fmu_dir, **kw), str(tmp_path / "local"), workers=1, progress=False)
    client_fmus = tmp_path / "client_fmus"
    _client_copy(fmu_dir, target, client_fmus)
    if design:                                    # a path relative to the client's working directory
        monkeypatch.chdir(tmp_path)
        shutil.copy2(USER_DESIGN, tmp_path / "my_design.py")
        target = "my_design.py"
    _deleting_after_shipping(monkeypatch, client_fmus)
    remote = sweep(SweepSpec(target, fmu_dir=str(client_fmus), **kw), str(tmp_path / "dask"), scheduler=cluster,
                   progress=False)
    assert not client_fmus.exists()
    assert all(r["status"] == "ok" for r in remote), [r["error"] for r in remote]
    assert _key(remote) == _key(local) and len(remote) == 2


def test_a_worker_with_another_hgadapt_is_refused(cluster):
    from hgadapt.cosim.shipping import check_workers, identity, refuse_other_versions
    with distributed.Client(cluster, timeout="30s") as client:
        mine = identity()
        theirs = check_workers(client)
        assert len(theirs) == 2 and all(v == mine for v in theirs.values())
        with pytest.raises(HgadaptError, match=r"dask worker tcp://\S+ runs hgadapt 0\.1\.0 \(code id \w+\), this "
                                               r"client hgadapt 9\.9 \(code id other\): install the same hgadapt"):
            check_workers(client, mine={"version": "9.9", "code_id": "other"})
    with pytest.raises(HgadaptError, match="dask worker tcp://w:1 runs hgadapt 0.0.1"):
        refuse_other_versions(mine, {"tcp://w:1": {"version": "0.0.1", "code_id": mine["code_id"]}})
