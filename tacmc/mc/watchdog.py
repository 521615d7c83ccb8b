"""A run that has stopped making progress: noticed, said in one line, and ended.

XLA's CPU runtime can deadlock: the batched LAPACK kernels split their batch over the
intra-op thread pool and wait for it, and on a host split into several devices every pool
thread can end up waiting so (docs/speed.md). The process then waits for the device for
ever at 0 % CPU, and no Python code runs in the thread that waits. :func:`guard` wraps such a
wait: a daemon thread samples the process's CPU time, and when it has advanced by less than
``MIN_CPU_S`` over ``TACMC_STALL_S`` seconds (default 300; 0: no watch) it prints what
happened and ends the process with exit status :data:`STALL_EXIT`
(``MIN_CPU_S``, or 1 % of one CPU over a window shorter than 100 s). Nothing is lost by that:
a cell's tables are written only once it is complete, and the next run of the same command
recomputes the cell that was running and skips the complete ones.

Any computation on the CPU uses CPU: even on a machine loaded many times over, a run gets
far more than ``MIN_CPU_S`` in five minutes, so only a run that has truly stopped is ended.
On a GPU the host waits idle while the device computes: the engine watches CPU runs only.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from contextlib import contextmanager

from tacmc.process import env_int

STALL_EXIT = 5  # exit status of a run ended because it had stopped making progress
MIN_CPU_S = 1.0  # CPU seconds a live run uses, at the least, in a stall window
POLL_S = 5.0  # how often the watch samples the CPU time (s)

_lock = threading.Lock()
_waiting: dict = {}  # label, start of the current window (monotonic s), CPU time then (s)
_thread: threading.Thread | None = None


def stall_seconds() -> int:
    """``TACMC_STALL_S``: seconds without CPU use after which a run is ended (0: never)."""
    return env_int("TACMC_STALL_S", 300, 0, 10**7)


def _message(label: str, idle_s: float) -> str:
    return (f"tacmc: {label}: no CPU used for {idle_s:.0f} s while waiting for the device: "
            "XLA's runtime has stopped (a deadlock of its thread pool, docs/speed.md); "
            f"ended with exit {STALL_EXIT}; complete cells are kept; run the same command "
            "again to finish (with TACMC_HOST_DEVICES=1 if it happens again)")


def _watch(stall_s: float, poll_s: float) -> None:
    min_cpu = min(MIN_CPU_S, 0.01 * stall_s)
    while True:
        time.sleep(poll_s)
        now, cpu = time.monotonic(), time.process_time()
        with _lock:
            if not _waiting:
                continue
            if cpu - _waiting["cpu"] >= min_cpu:  # progress: a new window
                _waiting.update(t=now, cpu=cpu)
                continue
            label, idle = _waiting["label"], now - _waiting["t"]
        if idle >= stall_s:
            sys.stderr.write(_message(label, idle) + "\n")
            sys.stderr.flush()
            os._exit(STALL_EXIT)


@contextmanager
def guard(label: str, stall_s: float | None = None, poll_s: float = POLL_S):
    """Watch the code inside (a wait for device results) for a stall; ``label`` names it in
    the message (e.g. "chunk 3/10"). ``stall_s`` None: :func:`stall_seconds`."""
    global _thread
    stall = stall_seconds() if stall_s is None else stall_s
    if stall <= 0:
        yield
        return
    with _lock:
        _waiting.update(label=label, t=time.monotonic(), cpu=time.process_time())
        if _thread is None:
            _thread = threading.Thread(target=_watch, args=(stall, min(poll_s, stall / 2)),
                                       name="tacmc-watchdog", daemon=True)
            _thread.start()
    try:
        yield
    finally:
        with _lock:
            _waiting.clear()
