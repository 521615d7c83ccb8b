"""Sweeps under a real SLURM scheduler (the one-node cluster of ``slurm_cluster.py``) through
the ``tacmc_slurm`` launcher preset: a two-cell sweep whose second job is cancelled mid-cell
(``scancel``) finishes on re-submission with the first cell untouched, every table complete,
no duplicate rows and no partial file — the guarantees of the local launchers. Skipped, with
the reason printed, where the SLURM packages are not installed (``make slurm``)."""

import os
import signal
import subprocess
import sys
import time

import pandas as pd
import pytest
import slurm_cluster

from tacmc import results
from tacmc.results import dataset as gather

N_Q = 15


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    gone = slurm_cluster.missing()
    if gone:
        pytest.skip(f"SLURM is not installed here (missing {', '.join(gone)}): `make slurm` "
                    "installs Debian's slurmctld, slurmd, slurm-client and munge")
    c = slurm_cluster.Cluster(tmp_path_factory.mktemp("slurm"))
    try:
        c.start()
    except (RuntimeError, OSError, subprocess.SubprocessError) as e:
        pytest.skip(f"SLURM is installed but its daemons could not run here: {e}")
    yield c
    c.stop()


def _sweep_cmd(sweep):
    return [sys.executable, "-m", "tacmc", "-m", "hydra/launcher=tacmc_slurm",
            f"hydra.launcher.partition={slurm_cluster.PARTITION}",
            "hydra.launcher.cpus_per_task=1", "hydra.launcher.mem_gb=1",
            "hydra.launcher.timeout_min=10", "model=rigid", "chain.duration_s=4,1200",
            "filter.chunk_s=2",
            "filter.store_every_s=1", "mc.n_realisations=3", "progress=always",
            f"hydra.sweep.dir={sweep}"]


def _job_logs(sweep):
    """{array index: the stderr log of the latest job that ran it} under the sweep's
    submitit folder (one folder per job, ``<array id>_<index>``)."""
    out = {}
    for p in sorted((sweep / ".submitit").glob("*_*/*_log.err"),
                    key=lambda p: int(p.parent.name.split("_")[0])):
        out[int(p.parent.name.rsplit("_", 1)[1])] = p
    return out


def _final_state(cluster, job, timeout_s=30.0) -> str:
    """The job's state in the completion log, once the controller has written it (a job's
    result can reach submitit a moment before its record)."""
    deadline = time.monotonic() + timeout_s
    while job not in cluster.finished() and time.monotonic() < deadline:
        time.sleep(0.5)
    return cluster.finished().get(job, "")


def _progress_lines(path) -> int:
    try:
        return path.read_bytes().count(b"[tacmc] simulated")
    except OSError:
        return 0


def test_a_sweep_under_slurm_survives_a_cancelled_job_and_finishes_on_resubmission(
        cluster, tmp_path):
    sweep = tmp_path / "sweep"
    cmd = _sweep_cmd(sweep)
    t0 = time.perf_counter()
    with open(tmp_path / "first.out", "wb") as out, open(tmp_path / "first.err", "wb") as err:
        p = subprocess.Popen(cmd, cwd=tmp_path, env=cluster.env, stdout=out, stderr=err,
                             start_new_session=True)
        try:
            deadline = time.monotonic() + 300
            log1 = None
            # cell 0 complete and cell 1 a few chunks into its 600: tens of seconds left to
            # cancel it in, even on a loaded machine (with 120 it could finish first)
            while True:
                assert p.poll() is None, (tmp_path / "first.err").read_text()[-3000:]
                assert time.monotonic() < deadline, cluster.jobs()
                log1 = _job_logs(sweep).get(1)
                if (results.is_complete(sweep / "0") and log1 is not None
                        and _progress_lines(log1) >= 3):
                    break
                time.sleep(0.2)
            assert not (sweep / "1" / results.MANIFEST_FILE).exists(), "cell 1 ended too soon"
            job1 = log1.parent.name
            assert (job1, "RUNNING") in cluster.jobs()
            cluster.run("scancel", job1)
            p.wait(timeout=240)  # submitit sees the job CANCELLED and the sweep fails
        finally:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
    first_s = time.perf_counter() - t0
    first_err = (tmp_path / "first.err").read_text()
    assert p.returncode == 1, first_err[-2000:]
    assert "Traceback" not in first_err, first_err[-3000:]
    said = [ln for ln in first_err.splitlines() if ln.startswith("tacmc: sweep job")]
    assert len(said) == 1 and said[0].startswith(
        f"tacmc: sweep job {job1} ended without a result (state CANCELLED"), first_err[-2000:]
    assert "run the same command again" in said[0]
    assert _final_state(cluster, job1).startswith("CANCELLED"), cluster.finished()
    assert results.is_complete(sweep / "0") and not results.is_complete(sweep / "1")
    kept = {f: (sweep / "0" / f).stat().st_mtime_ns
            for f in (results.REALISATIONS_FILE, results.TIMESERIES_FILE, results.MANIFEST_FILE)}

    t0 = time.perf_counter()
    again = subprocess.run(cmd, cwd=tmp_path, env=cluster.env, capture_output=True, text=True,
                           timeout=400)
    print(f"first submission (cancelled): {first_s:.1f} s; re-submission: "
          f"{time.perf_counter() - t0:.1f} s")
    assert again.returncode == 0, again.stderr[-3000:]
    assert {f: (sweep / "0" / f).stat().st_mtime_ns for f in kept} == kept  # not recomputed
    logs = _job_logs(sweep)
    jobs_now = {i: p.parent.name for i, p in logs.items()}
    assert jobs_now[1] != job1  # a new job ran cell 1 ...
    assert _final_state(cluster, jobs_now[1]) == "COMPLETED"  # ... under the scheduler
    assert _final_state(cluster, jobs_now[0]) == "COMPLETED"
    assert f"{sweep / '0'}: complete" in logs[0].with_name(logs[0].name.replace(
        "log.err", "log.out")).read_text()  # the re-submitted cell 0 was skipped
    for d, dur in ((sweep / "0", 4), (sweep / "1", 1200)):
        assert results.is_complete(d)
        real = pd.read_parquet(d / results.REALISATIONS_FILE)
        ts = pd.read_parquet(d / results.TIMESERIES_FILE)
        assert len(real) == 3 * N_Q and not real.duplicated(["realisation", "quantity"]).any()
        assert len(ts) == dur * N_Q and not ts.duplicated(["t_s", "quantity"]).any()
        # the preset's setup line reached the job: one host device per CPU SLURM gave it (1),
        # not one per CPU of the node
        prov = results.read_provenance(d / results.REALISATIONS_FILE)
        assert "xla_force_host_platform_device_count" not in prov["jax_env"]["xla_flags"], prov
    assert [p for p in sweep.rglob("*") if p.name.endswith(".tmp")] == []
    data = gather.read_dataset(sweep / "dataset", "realisations")
    assert len(data) == 2 * 3 * N_Q
    assert not data.duplicated(["run_dir", "realisation", "quantity"]).any()
