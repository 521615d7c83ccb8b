"""The command line end to end: a two-cell smoke sweep, the report over it, and bad
configurations that stop before any compute and leave nothing behind."""

import subprocess
import sys
from pathlib import Path

import pandas as pd

from tacmc import results

SMALL = ["chain.duration_s=2", "filter.chunk_s=2", "filter.store_every_s=1",
         "mc.n_realisations=3"]


def _tacmc(*args, cwd):
    return subprocess.run([sys.executable, "-m", "tacmc", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=600)


def test_two_cell_sweep_writes_complete_tables_and_a_report(tmp_path):
    sweep = tmp_path / "multirun"
    p = _tacmc("-m", *SMALL, "matching=vel_rate,vel_att", f"hydra.sweep.dir={sweep}",
               cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    cells = sorted(d for d in sweep.iterdir() if (d / "manifest.json").exists())
    assert len(cells) == 2
    for d in cells:
        assert results.is_complete(d)
        real = pd.read_parquet(d / "realisations.parquet")
        ts = pd.read_parquet(d / "timeseries.parquet")
        assert set(real["realisation"]) == {0, 1, 2}
        assert {"scenario", "matching", "filter", "lever_arm_compensation"} <= set(real)
        assert {"t_s", "mean", "std", "rms", "q05", "q50", "q95", "sigma", "nees_mean",
                "nees_lo", "nees_hi"} <= set(ts)
        prov = results.read_provenance(d / "realisations.parquet")
        assert prov["n_realisations"] == 3 and prov["x64"] is True
    both = pd.concat(pd.read_parquet(d / "realisations.parquet") for d in cells)
    assert set(both["matching"]) == {"vel_rate", "vel_att"}
    rep = subprocess.run([sys.executable, "-m", "tacmc.report", str(sweep), "--out",
                          str(tmp_path / "rep")], capture_output=True, text=True, timeout=300)
    assert rep.returncode == 0, rep.stderr[-2000:]
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "vel_rate" in md and "vel_att" in md
    assert list((tmp_path / "rep").glob("envelope_mu.png"))


def test_bad_values_fail_at_once_naming_the_key_and_write_nothing(tmp_path):
    for arg, key in [("chain.filter_rate_hz=30", "filter_rate_hz"),
                     ("chain.errors.flexure_sigma_arcmin=[1,-1,1]", "flexure_sigma_arcmin"),
                     ("chain.sensors.slave_imu=nope", "slave_imu"),
                     ("matching=vel_rate master=platform", "platform"),
                     ("chain.duration_s=-5", "duration_s")]:
        run_dir = tmp_path / key
        p = _tacmc(*arg.split(), f"hydra.run.dir={run_dir}", cwd=tmp_path)
        assert p.returncode != 0
        assert key in p.stderr, p.stderr[-1500:]
        assert not list(Path(run_dir).glob("*.parquet"))


def test_unknown_key_is_rejected(tmp_path):
    p = _tacmc("chain.duratoin_s=3", f"hydra.run.dir={tmp_path / 'x'}", cwd=tmp_path)
    assert p.returncode != 0 and "duratoin_s" in p.stderr


SHARD_SCRIPT = """
import sys, numpy as np, tacmc, jax
from tacmc import engine
s = engine.Study(); s.chain.duration_s = 2.0; s.filter.chunk_s = 1.0
r = engine.run(s, 20, progress=False)
assert r["devices"] == jax.device_count()
np.save(sys.argv[1], np.concatenate([r["err"].ravel(), r["sigma"].ravel(), r["nees"].ravel()]))
"""


def test_results_do_not_depend_on_device_count(tmp_path):
    """The same study on 1 and on 2 host devices: bit-identical tables."""
    import os

    import numpy as np

    out = {}
    for n in (1, 2):
        f = tmp_path / f"d{n}.npy"
        env = {**os.environ, "TACMC_HOST_DEVICES": str(n)}
        p = subprocess.run([sys.executable, "-c", SHARD_SCRIPT, str(f)], env=env,
                           capture_output=True, text=True, timeout=600)
        assert p.returncode == 0, p.stderr[-2000:]
        out[n] = np.load(f)
    assert np.array_equal(out[1], out[2])
