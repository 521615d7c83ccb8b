"""The stall watch (tacmc.mc.watchdog): a wait that uses no CPU for TACMC_STALL_S seconds
ends the process with one line and exit 5; a wait that computes is left alone."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from tacmc.mc import watchdog
from tacmc.schema import ConfigError

SCRIPT = """
import time
from tacmc.mc import watchdog
with watchdog.guard("chunk 2/3", poll_s=0.2):
    if {busy}:
        t = time.monotonic()
        while time.monotonic() - t < 4.0:  # computing: CPU time advances
            sum(i * i for i in range(10000))
    else:
        time.sleep(30)  # a wait that uses no CPU, as a deadlocked runtime's
print("finished")
"""


def _run(busy: bool):
    env = {**os.environ, "TACMC_STALL_S": "2"}
    return subprocess.run([sys.executable, "-c", SCRIPT.format(busy=busy)], env=env,
                          capture_output=True, text=True, timeout=60)


def test_a_wait_without_cpu_is_ended_with_one_line():
    p = _run(busy=False)
    assert p.returncode == watchdog.STALL_EXIT, p.stderr[-2000:]
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("tacmc: chunk 2/3: no CPU used for")
    assert "finished" not in p.stdout


def test_a_wait_that_computes_is_not_ended():
    p = _run(busy=True)
    assert p.returncode == 0 and p.stdout.strip() == "finished", p.stderr[-2000:]


def test_stall_setting_is_validated(monkeypatch):
    monkeypatch.setenv("TACMC_STALL_S", "soon")
    with pytest.raises(ConfigError, match="TACMC_STALL_S"):
        watchdog.stall_seconds()
    monkeypatch.setenv("TACMC_STALL_S", "0")
    assert watchdog.stall_seconds() == 0
