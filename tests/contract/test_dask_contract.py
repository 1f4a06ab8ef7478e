"""Rule 4 of the reliability contract on a dask cluster: Ctrl-C on a sweep that runs on
``--scheduler`` prints one line with the command that resumes, exits 130, and leaves the
cluster with none of the sweep's tasks (the cluster and its workers are the user's: they stay)."""

import os
import signal
import subprocess
import sys
import time



def _tasks(client):
    return client.run_on_scheduler(lambda dask_scheduler: len(dask_scheduler.tasks))


def test_ctrl_c_on_a_dask_sweep_prints_the_resume_line_and_cancels_its_tasks(fmu_dir, tmp_path):
    from distributed import Client, LocalCluster
    out = tmp_path / "s"
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster.scheduler_address) as client:
        argv = ["sweep", "example3", "--epsilon", "0.01,0.02,0.03,0.04,0.05,0.06", "--T", "1e-4", "--stop", "100",
                "--scheduler", cluster.scheduler_address, "--no-progress", "--fmus", fmu_dir, "--out", str(out)]
        proc = subprocess.Popen([sys.executable, "-m", "hgadapt.cli"] + argv, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, start_new_session=True)
        try:
            # bounded waits that hold under load: the first sweep may build the native FMUs first
            deadline = time.monotonic() + 180
            while not (any(client.processing().values()) and _tasks(client) == 6) and time.monotonic() < deadline \
                    and proc.poll() is None:
                time.sleep(0.1)
            assert any(client.processing().values()) and _tasks(client) == 6, \
                f"the sweep's 6 runs did not reach the cluster (exit status {proc.poll()})"
            os.killpg(proc.pid, signal.SIGINT)       # Ctrl-C reaches the sweep's process group, not the cluster
            _, err = proc.communicate(timeout=120)
        finally:
            if proc.poll() is None:                  # a failed wait: leave nothing behind
                os.killpg(proc.pid, signal.SIGKILL)
                proc.communicate()
        assert proc.returncode == 130 and "Traceback" not in err, err
        lines = [ln for ln in err.splitlines() if ln.strip()]
        import csv
        with open(out / "runs.csv", newline="") as fh:
            reader = csv.DictReader(fh)
            rows = list(reader)
        assert reader.fieldnames[0] == "run_id" and all(None not in r.values() for r in rows)   # no half row
        assert len(rows) < 6 and len(lines) == 1 and lines[0].startswith(f"interrupted: {len(rows)} of 6 runs are in"), err
        assert f"resume with: hgadapt {' '.join(argv)}" in lines[0]
        deadline = time.monotonic() + 60
        while _tasks(client) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert _tasks(client) == 0                   # nothing of the sweep queued or kept on the cluster
        assert len(client.scheduler_info()["workers"]) == 2      # and the user's workers are still there
