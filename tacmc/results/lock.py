"""One run at a time in a cell folder.

:func:`cell_lock` holds an exclusive lock on ``DIR/.tacmc.lock`` (the ``filelock`` package:
``flock`` on POSIX) while a run checks, cleans and writes the cell in ``DIR``. The kernel
drops the lock when its process ends, however it ends (SIGKILL, a node that reboots), so a
stale lock never blocks a later run. Beside it, ``DIR/.tacmc.lock.json`` records who holds
it — pid, host, start time, command — for the one line a second run prints
(:class:`CellBusy`); that record is only read when the lock is taken, never trusted as the
lock itself.
"""

from __future__ import annotations

import contextlib
import datetime
import json
import os
import socket
import sys
from collections.abc import Iterator
from pathlib import Path

LOCK_FILE = ".tacmc.lock"
OWNER_FILE = ".tacmc.lock.json"


class CellBusy(RuntimeError):
    """Another run holds the cell's lock; ``owner`` is its record (may be empty)."""

    def __init__(self, run_dir: Path, owner: dict) -> None:
        self.run_dir, self.owner = run_dir, owner
        if owner:
            who = (f"pid {owner.get('pid')} on host {owner.get('host')}, started "
                   f"{owner.get('started')}: {owner.get('command')}")
        else:
            who = "a run that has just started and not yet said who it is"
        super().__init__(f"{run_dir}: another run is writing this cell ({who}); nothing was "
                         "done here: wait for it to end, or give this run another "
                         "hydra.run.dir / hydra.sweep.dir")


def read_owner(run_dir: str | os.PathLike) -> dict:
    """The record of the run holding (or that last held) the lock of ``run_dir``; {} if none."""
    try:
        owner = json.loads((Path(run_dir) / OWNER_FILE).read_text())
    except (OSError, ValueError):
        return {}
    return owner if isinstance(owner, dict) else {}


def _command() -> str:
    argv = [os.path.basename(sys.argv[0]) if sys.argv else "python", *sys.argv[1:]]
    text = " ".join(argv)
    return text if len(text) <= 300 else text[:297] + "..."


@contextlib.contextmanager
def cell_lock(run_dir: str | os.PathLike) -> Iterator[dict]:
    """Hold the lock of the cell folder ``run_dir`` (created if needed) for the ``with``
    block; yields this run's owner record. Raises :class:`CellBusy` at once when another
    process holds it (no waiting), OSError when the folder cannot be written."""
    import filelock

    from tacmc.results.storage import _atomic_file, _json_bytes

    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    lock = filelock.FileLock(str(run_dir / LOCK_FILE), timeout=0)
    try:
        lock.acquire()
    except filelock.Timeout:
        raise CellBusy(run_dir, read_owner(run_dir)) from None
    owner = {"pid": os.getpid(), "host": socket.gethostname(),
             "started": datetime.datetime.now(datetime.timezone.utc).isoformat(
                 timespec="seconds"),
             "command": _command()}
    try:
        with _atomic_file(run_dir / OWNER_FILE) as f:
            f.write(_json_bytes(owner))
        yield owner
    finally:
        # the record goes first, then the lock: a run that finds the lock free never reads a
        # record of ours. The lock file stays (removing it would let a waiting run lock a
        # file that is no longer the one in the folder).
        if read_owner(run_dir) == owner:
            with contextlib.suppress(OSError):
                (run_dir / OWNER_FILE).unlink()
        lock.release()
