"""Command line: ``python -m tacmc [key=value ...]`` and ``python -m tacmc -m`` sweeps (Hydra).

Runs one transfer-alignment study cell — the physical chain (truth → error factors →
master/slave IMUs → both INSs) and the alignment filter — for ``mc.n_realisations``
realisations, writes ``realisations.parquet``, ``timeseries.parquet`` and ``manifest.json``
into Hydra's run directory (atomically; the manifest marks the cell complete) and prints a
summary in arcmin. The schema (:class:`AppConfig`) rejects unknown keys, and
:func:`tacmc.engine.validate_study` rejects bad values, both before any compute.
"""

from __future__ import annotations

import hashlib
import json
import logging
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

import hydra
from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from omegaconf import OmegaConf

from tacmc.config import ChainConfig, ConfigError
from tacmc.engine import FilterConfig, Study, validate_study

log = logging.getLogger("tacmc")


@dataclass
class McConfig:
    n_realisations: int = 256
    seed: int = 0  # base key; realisation i uses fold_in(key(seed), i)


@dataclass
class AppConfig:
    chain: ChainConfig = field(default_factory=ChainConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    mc: McConfig = field(default_factory=McConfig)
    scenario: str = "moored"  # label of the scenario group, for the tables
    lever_arm_compensation: bool = True  # sweepable at the top level; copied into filter


ConfigStore.instance().store(name="tacmc_schema", node=AppConfig)


def to_study(cfg) -> tuple[AppConfig, Study]:
    """Plain objects from a Hydra config, validated (ConfigError names the bad key)."""
    app = OmegaConf.to_object(cfg)
    n = app.mc.n_realisations
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise ConfigError(f"mc.n_realisations={n!r}: must be an integer >= 1")
    if not isinstance(app.mc.seed, int) or app.mc.seed < 0:
        raise ConfigError(f"mc.seed={app.mc.seed!r}: must be an integer >= 0")
    app.filter.lever_arm_compensation = app.lever_arm_compensation
    study = Study(app.chain, app.filter)
    validate_study(study)
    return app, study


def cell_of(app: AppConfig, swept: dict) -> dict:
    """Config keys recorded as columns of every table row."""
    cell = {"scenario": app.scenario, "matching": app.filter.matching,
            "filter": app.filter.name, "lever_arm_compensation": app.lever_arm_compensation,
            "rate_h": app.filter.rate_h, "model": app.filter.model,
            "tuning": app.filter.tuning, "feedback": app.filter.feedback,
            "master_type": app.chain.master.type, "slave_imu": app.chain.sensors.slave_imu}
    for k, v in swept.items():
        cell.setdefault(k.replace(".", "__"), v)
    return cell


def run(app: AppConfig, study: Study, out_dir: Path, swept: dict | None = None) -> dict:
    """Run the cell and write its tables into ``out_dir``."""

    from tacmc import engine, report, results

    r = engine.run(study, app.mc.n_realisations, app.mc.seed)
    valid = ~r["diverged"]
    q = r["quantities"]
    cell = cell_of(app, swept or {})
    conv = results.convergence_time(
        r["t_s"], r["err"], engine.converged_threshold(q, study.filter.converged_arcmin))
    real_df = results.realisations_table(
        r["err"][:, -1], r["sigma"][:, -1], conv, r["diverged"], r["realisation"],
        app.mc.seed, q, cell)
    stats = results.ensemble_stats(r["err"], r["sigma"], valid)
    nees = results.nees_summary(r["nees"], valid, dof=r["dof"])
    ts_df = results.timeseries_table(r["t_s"], stats, q, cell, nees)
    config_json = json.dumps(asdict(app), sort_keys=True, default=str)
    prov = results.provenance(app.mc.n_realisations, r["wall_s"], {
        "config_hash": hashlib.sha256(config_json.encode()).hexdigest()[:16],
        "first_chunk_s": r["first_chunk_s"], "diverged": int(r["diverged"].sum())})
    results.write_run(out_dir, real_df, ts_df, prov)
    table = report.comparison_table(real_df, by=None)
    keep = table["quantity"].str.match(r"^(mu|theta)_[xyz]$")
    cols = ["quantity", "unit", "rms", "median_abs", "p95_abs", "sigma_rms", "conv_median_s",
            "diverged", "n"]
    print(f"tacmc: {app.scenario}, {app.filter.matching}, {app.filter.name}, lever arm "
          f"{'compensated' if app.lever_arm_compensation else 'not compensated'}: "
          f"{app.mc.n_realisations} realisations × {app.chain.duration_s:g} s in "
          f"{r['wall_s']:.1f} s; final estimation errors:")
    print(report.to_markdown(table.loc[keep, cols]))
    print(f"tables: {out_dir}")
    return r


CONF_DIR = str(Path(__file__).resolve().parent.parent / "conf")


@hydra.main(version_base=None, config_path=CONF_DIR, config_name="config")
def main(cfg) -> None:
    logging.getLogger("jax").setLevel(logging.WARNING)  # not the TPU-probe chatter
    try:
        app, study = to_study(cfg)
    except ConfigError as e:
        print(f"tacmc: bad configuration: {e}", file=sys.stderr)
        sys.exit(2)
    hc = HydraConfig.get()
    swept = {}
    for o in hc.overrides.task:
        k, _, v = o.partition("=")
        swept[k.lstrip("+~")] = v
    run(app, study, Path(hc.runtime.output_dir), swept)
