"""Command line: ``python -m tacmc [key=value ...]`` (Hydra).

Runs the physical chain (truth → error factors → master/slave IMUs → both INSs) for
``mc.n_realisations`` realisations of the configured case, writes one tidy Parquet table
of per-realisation final values into Hydra's run directory and prints a summary in
arcmin. The schema (:class:`AppConfig`) rejects unknown keys; :func:`tacmc.config.validate`
rejects bad values, both before any compute.
"""

from __future__ import annotations

import logging
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import OmegaConf

from tacmc.config import ChainConfig, ConfigError, validate

log = logging.getLogger("tacmc")


@dataclass
class McConfig:
    n_realisations: int = 256
    seed: int = 0  # base key; realisation i uses fold_in(key(seed), i)


@dataclass
class AppConfig:
    chain: ChainConfig = field(default_factory=ChainConfig)
    mc: McConfig = field(default_factory=McConfig)


ConfigStore.instance().store(name="tacmc_schema", node=AppConfig)


def _to_objects(cfg) -> AppConfig:
    app = OmegaConf.to_object(cfg)
    if not isinstance(app.mc.n_realisations, int) or isinstance(app.mc.n_realisations, bool) \
            or app.mc.n_realisations < 1:
        raise ConfigError(f"mc.n_realisations={app.mc.n_realisations!r}: must be an integer >= 1")
    if not isinstance(app.mc.seed, int) or app.mc.seed < 0:
        raise ConfigError(f"mc.seed={app.mc.seed!r}: must be an integer >= 0")
    validate(app.chain)
    return app


def run(app: AppConfig, out_dir: Path) -> dict:
    """Run the chain study of ``app`` and write its table into ``out_dir``."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    import pandas as pd

    from tacmc import batch, chain, results
    from tacmc.rotation import attitude_error, quat_to_dcm
    from tacmc.units import ARCMIN

    ch = chain.build(app.chain)
    n = app.mc.n_realisations
    t0 = time.perf_counter()

    def final(key):
        out = ch.run(key)[1]
        last = jax.tree.map(lambda x: x[-1], out)
        phi = attitude_error(quat_to_dcm(last.slave_q), last.true_slave_c)
        return {
            "phi": last.true_slave_c.T @ phi,  # slave attitude error, slave axes
            "mu": last.mu, "theta": last.theta,
            "dv": last.slave_v - last.true_slave_v,
            "master_phi": attitude_error(quat_to_dcm(last.master_q), last.true_master_c),
        }

    vals = batch.run_realisations(final, jax.random.key(app.mc.seed), np.arange(n))
    vals = jax.tree.map(np.asarray, vals)
    wall = time.perf_counter() - t0
    rows = []
    for group, arr in vals.items():
        for ax, name in enumerate("xyz"):
            rows.append(pd.DataFrame({"realisation": np.arange(n), "seed": app.mc.seed,
                                      "quantity": f"{group}_{name}",
                                      "final_value": arr[:, ax]}))
    df = pd.concat(rows, ignore_index=True)
    df["scenario"] = app.chain.motion.kind
    df["master_type"] = app.chain.master.type
    prov = results.provenance(n, wall, {"job": "chain"})
    results.write_parquet_atomic(df, out_dir / "chain_final.parquet", prov)
    summary = df.groupby("quantity")["final_value"].agg(
        rms=lambda x: float(np.sqrt(np.mean(np.square(x)))),
        q95=lambda x: float(np.quantile(np.abs(x), 0.95)))
    angles = ~summary.index.str.startswith("dv")
    summary.loc[angles] = summary.loc[angles] / ARCMIN
    del jnp
    print(f"tacmc chain: {n} realisations × {app.chain.duration_s:g} s in {wall:.1f} s "
          f"({jax.default_backend()}, {jax.device_count()} device(s))")
    print("final values at the end of the run (angles arcmin, dv m/s):")
    print(summary.to_string(float_format=lambda x: f"{x:10.4f}"))
    print(f"table: {out_dir / 'chain_final.parquet'}")
    return {"wall_time_s": wall, "n": n}


CONF_DIR = str(Path(__file__).resolve().parent.parent / "conf")


@hydra.main(version_base=None, config_path=CONF_DIR, config_name="config")
def main(cfg) -> None:
    try:
        app = _to_objects(cfg)
    except ConfigError as e:
        print(f"tacmc: bad configuration: {e}", file=sys.stderr)
        sys.exit(2)
    logging.getLogger("jax").setLevel(logging.WARNING)  # not the TPU-probe chatter
    out_dir = Path(hydra.core.hydra_config.HydraConfig.get().runtime.output_dir)
    run(app, out_dir)
