"""The Python API: the worked example in docs runs; tacmc.run validates like the command
line; importing tacmc changes no process setting but float64."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_the_worked_example_runs(tmp_path):
    p = subprocess.run([sys.executable, str(ROOT / "docs" / "examples" / "api_example.py"),
                        str(tmp_path / "out")], cwd=ROOT, capture_output=True, text=True,
                       timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "vel_rate: final μ RMS" in p.stdout and "vel_att: final μ RMS" in p.stdout
    assert (tmp_path / "out" / "report" / "report.md").is_file()
    for scheme in ("vel_rate", "vel_att"):
        assert (tmp_path / "out" / scheme / "manifest.json").is_file()


def test_a_bad_override_raises_before_anything_runs(tmp_path):
    import tacmc
    from tacmc.schema import ConfigError

    with pytest.raises(ConfigError, match="chain.duration_s"):
        tacmc.run(["chain.duration_s=-1"], out=tmp_path / "x")
    with pytest.raises(ConfigError, match="key=value"):
        tacmc.run(["matching"], out=tmp_path / "y")
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


IMPORT_ONLY = """
import os, jax
flags = os.environ.get("XLA_FLAGS", "")
import tacmc
assert os.environ.get("XLA_FLAGS", "") == flags, "import tacmc changed XLA_FLAGS"
assert not jax.config.jax_compilation_cache_dir, "import tacmc turned on a cache"
assert jax.config.jax_enable_x64
print(jax.device_count())
"""

LATE = """
import warnings, jax, jax.numpy as jnp
jnp.zeros(1).block_until_ready()          # JAX has started: the split can no longer apply
import tacmc
with warnings.catch_warnings(record=True) as w:
    warnings.simplefilter("always")
    done = tacmc.setup_process(host_devices=2)
assert not done["applied"] and any("before the host could be split" in str(x.message)
                                   for x in w), w
print(jax.device_count())
"""


def test_import_changes_only_float64_and_a_late_split_warns():
    env = {k: v for k, v in os.environ.items()
           if k not in ("XLA_FLAGS", "TACMC_XLA_FLAGS_BASE", "TACMC_HOST_DEVICES")}
    for script in (IMPORT_ONLY, LATE):
        p = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                           text=True, timeout=300)
        assert p.returncode == 0, p.stderr[-2000:]
        assert p.stdout.strip() == "1"


def test_run_takes_the_cell_lock_and_refuses_a_sweep_folder(tmp_path):
    """tacmc.run writes a folder only under the command line's cell lock: while another
    run holds it, the call is refused (CellBusy) and the folder is left as it was; a sweep's
    folder is refused in one line before anything is written."""
    import tacmc
    from tacmc.results.lock import CellBusy, cell_lock
    from tacmc.schema import ConfigError

    held = tmp_path / "held"
    with cell_lock(held):
        before = sorted(p.name for p in held.iterdir())
        with pytest.raises(CellBusy):
            tacmc.run(["chain.duration_s=1", "mc.n_realisations=2"], out=held)
        assert sorted(p.name for p in held.iterdir()) == before
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    (sweep / "sweep.json").write_text("{}")
    with pytest.raises(ConfigError, match=r"^out=.*a sweep folder \(it holds sweep.json\)"):
        tacmc.run(["chain.duration_s=1", "mc.n_realisations=2"], out=sweep)
    assert sorted(p.name for p in sweep.iterdir()) == ["sweep.json"]
