"""Hydra callback of tacmc sweeps (configured in ``conf/config.yaml`` under
``hydra.callbacks``).

* ``on_job_start`` runs in each job's own process (the basic launcher's, or a submitit job's
  on this machine or on a SLURM node) before the job computes: it sets the process up
  (:func:`tacmc.setup_process`: XLA flags for one host device per CPU of the job's own
  allocation, the persistent compilation cache; float64 comes with ``import tacmc``) and
  logs the JAX environment the job got. A job whose JAX had started first is warned about.
* ``on_multirun_end`` gathers the sweep's cells into one Parquet dataset
  (:func:`tacmc.gather.gather`, ``SWEEP_DIR/dataset``). It runs only when every cell
  succeeded; after a failure or a kill, re-run the same command (complete cells are
  skipped) or run ``python -m tacmc.gather SWEEP_DIR``.
"""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path

from hydra.experimental.callback import Callback

log = logging.getLogger("tacmc")


class SweepCallback(Callback):
    def __init__(self, gather: bool = True) -> None:
        self.gather = bool(gather)

    def on_job_start(self, config, **kwargs) -> None:
        import jax

        import tacmc

        # before the job computes anything: one XLA device per CPU of this job's allocation
        done = tacmc.setup_process()
        if not done["applied"]:
            log.warning("JAX had started in this job process before tacmc could split the "
                        "host into %d devices", done["host_devices"])
        log.info("job pid %d: XLA_FLAGS=%r, x64=%s, compilation cache %s", os.getpid(),
                 os.environ.get("XLA_FLAGS", ""), jax.config.read("jax_enable_x64"),
                 jax.config.jax_compilation_cache_dir)

    def on_multirun_end(self, config, **kwargs) -> None:
        if not self.gather:
            return
        from tacmc.results import dataset as gather

        sweep_dir = Path(str(config.hydra.sweep.dir))
        try:
            out = gather.gather(sweep_dir)
        except (ValueError, OSError) as e:
            print(f"tacmc: gathering {sweep_dir} failed: {e}; the cells are intact, run "
                  f"`python -m tacmc.gather {sweep_dir}`", file=sys.stderr)
            return
        m = gather.read_manifest(out)
        keys = ", ".join(p["name"] for p in m["partition_by"]) or "none"
        print(f"tacmc: dataset of {len(m['cells'])} cell(s) -> {out} (partitioned by {keys})")
