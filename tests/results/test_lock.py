"""One run at a time in a cell folder: a second run into a folder another run is writing
stops at once with one line naming that run, and writes nothing; a lock whose process died
(SIGKILL) blocks nothing."""

import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from tacmc import results
from tacmc.results import lock

SMALL = ["chain.duration_s=2", "filter.chunk_s=2", "filter.store_every_s=1",
         "mc.n_realisations=3"]

# a process that takes the lock of a folder, says so, and holds it until killed
HOLDER = """
import sys, time
from tacmc.results.lock import cell_lock
with cell_lock(sys.argv[1]):
    print("held", flush=True)
    time.sleep(600)
"""


def _hold(run_dir):
    p = subprocess.Popen([sys.executable, "-c", HOLDER, str(run_dir)], stdout=subprocess.PIPE,
                         text=True)
    assert p.stdout.readline().strip() == "held"
    return p


def test_a_second_lock_names_the_holder_and_the_first_is_released(tmp_path):
    d = tmp_path / "cell"
    with lock.cell_lock(d) as me:
        assert me["pid"] == os.getpid() and me["host"] == socket.gethostname()
        with pytest.raises(lock.CellBusy) as e:
            with lock.cell_lock(d):
                pass
        msg = str(e.value)
        assert f"pid {os.getpid()} on host {socket.gethostname()}, started {me['started']}" in msg
        assert msg.startswith(f"{d}: another run is writing this cell")
    assert not (d / lock.OWNER_FILE).exists()  # the record goes with the lock
    with lock.cell_lock(d):  # free again
        pass


def test_a_lock_of_a_killed_process_does_not_block(tmp_path):
    d = tmp_path / "cell"
    p = _hold(d)
    with pytest.raises(lock.CellBusy, match=f"pid {p.pid} "):
        with lock.cell_lock(d):
            pass
    p.send_signal(signal.SIGKILL)
    p.wait()
    assert lock.read_owner(d)["pid"] == p.pid  # its record is left behind ...
    with lock.cell_lock(d) as me:  # ... and does not block: the kernel dropped its lock
        assert lock.read_owner(d) == me


def test_a_run_into_a_folder_another_run_holds_stops_with_one_line(tmp_path):
    """The real command: exit status 4, one stderr line naming the other run's pid, host
    and start, no table written, nothing of the other run's removed."""
    d = tmp_path / "run"
    d.mkdir()
    other = d / ".realisations.parquet.x1y2.tmp"  # the holder's table being written
    other.write_bytes(b"PAR1 being written")
    holder = _hold(d)
    try:
        owner = lock.read_owner(d)
        t0 = time.perf_counter()
        p = subprocess.run([sys.executable, "-m", "tacmc", *SMALL, f"hydra.run.dir={d}"],
                           cwd=tmp_path, capture_output=True, text=True, timeout=300)
        print(f"second run stopped after {time.perf_counter() - t0:.1f} s")
    finally:
        holder.kill()
        holder.wait()
    assert p.returncode == 4, (p.stdout[-2000:], p.stderr[-2000:])
    err = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(err) == 1, err
    assert err[0].startswith(f"tacmc: {d}: another run is writing this cell (pid {holder.pid} "
                             f"on host {owner['host']}, started {owner['started']}")
    assert "Traceback" not in p.stderr
    assert other.exists()  # the other run's temp file is not taken for debris
    assert not (d / results.MANIFEST_FILE).exists() and not (d / results.REALISATIONS_FILE).exists()


def test_a_refused_run_leaves_the_folders_records_as_they_were(tmp_path):
    """The run stopped by the lock (exit 4) used to let Hydra rewrite the folder's
    .hydra/config.yaml and overrides.yaml and append to its log first: a complete cell's
    own record then described a run that never happened. The lock is now taken before
    Hydra writes anything: every file of the folder is byte-identical afterwards."""
    d = tmp_path / "run"
    p = subprocess.run([sys.executable, "-m", "tacmc", *SMALL, f"hydra.run.dir={d}"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    before = {f.relative_to(d): f.read_bytes() for f in d.rglob("*") if f.is_file()}
    assert any(str(f).startswith(".hydra") for f in before)
    holder = _hold(d)
    try:
        p = subprocess.run([sys.executable, "-m", "tacmc", *SMALL, "mc.seed=5",
                            f"hydra.run.dir={d}"], cwd=tmp_path, capture_output=True,
                           text=True, timeout=300)
    finally:
        holder.kill()
        holder.wait()
    assert p.returncode == 4, p.stderr[-2000:]
    after = {f.relative_to(d): f.read_bytes() for f in d.rglob("*") if f.is_file()}
    ignore = {lock.LOCK_FILE, lock.OWNER_FILE}  # the holder's own record
    assert {k: v for k, v in after.items() if str(k) not in ignore} == \
        {k: v for k, v in before.items() if str(k) not in ignore}
