"""Hydra callback of tacmc sweeps (configured in ``conf/config.yaml`` under
``hydra.callbacks``).

* ``on_job_start`` runs in each job's own process (the basic launcher's, or a submitit job's
  on this machine or on a SLURM node) before the job computes: it sets the process up
  (:func:`tacmc.setup_process`: XLA flags for one host device per CPU of the job's own
  allocation, the persistent compilation cache; float64 comes with ``import tacmc``) and
  logs the JAX environment the job got. A job whose JAX had started first is warned about.
* ``on_multirun_start`` (in the process that launches the sweep) works out the run
  directory of every cell of the sweep, as the launcher will (:func:`tacmc.cli.app.sweep_cells`,
  :func:`tacmc.cli.app.job_output_dir`), and records them in ``SWEEP_DIR/sweep.json``.
* ``on_multirun_end`` gathers those cells — and only those: complete cells an earlier sweep
  left in a re-used folder are left out, named in one warning line — into one Parquet
  dataset (:func:`tacmc.gather.gather`, ``SWEEP_DIR/dataset``). It runs only when every cell
  succeeded; after a failure or a kill, re-run the same command (complete cells are
  skipped) or run ``python -m tacmc.gather SWEEP_DIR``, which gathers every complete cell of
  the folder and warns about those ``sweep.json`` does not list.
"""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path

from hydra.experimental.callback import Callback

log = logging.getLogger("tacmc")


def planned_cell_dirs(config) -> list:
    """The run directory of every cell of the multirun ``config`` (the sweep's master config,
    as callbacks get it), in job order: those the preflight of this process computed, else
    composed with the config loader of the running Hydra."""
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.override_parser.overrides_parser import OverridesParser

    from tacmc.cli import app

    dirs = app.planned_cell_dirs(config)
    if dirs is not None:
        return dirs
    loader = GlobalHydra.instance().config_loader()
    parser = OverridesParser.create(config_loader=loader)
    cells = app.sweep_cells(loader, parser, config)
    return [app.job_output_dir(cfg, i) for i, (_, cfg) in enumerate(cells)]


class SweepCallback(Callback):
    def __init__(self, gather: bool = True) -> None:
        self.gather = bool(gather)
        self.cells: list | None = None  # this sweep's run directories (on_multirun_start)

    def on_multirun_start(self, config, **kwargs) -> None:
        from tacmc.cli import app
        from tacmc.results import dataset as gather

        sweep_dir = Path(str(config.hydra.sweep.dir))
        try:
            self.cells = planned_cell_dirs(config)
            gather.write_sweep_cells(sweep_dir, self.cells, app.overrides_of(config))
        except Exception as e:  # noqa: BLE001 - the sweep itself must not fail for this
            self.cells = None
            print(f"tacmc: cannot record the cells of this sweep ({e}); its dataset will "
                  f"hold every complete cell in {sweep_dir}", file=sys.stderr)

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
            out = gather.gather(sweep_dir, cells=self.cells)
        except (ValueError, OSError) as e:
            print(f"tacmc: gathering {sweep_dir} failed: {e}; the cells are intact, run "
                  f"`python -m tacmc.gather {sweep_dir}`", file=sys.stderr)
            return
        m = gather.read_manifest(out)
        keys = ", ".join(p["name"] for p in m["partition_by"]) or "none"
        print(f"tacmc: dataset of {len(m['cells'])} cell(s) -> {out} (partitioned by {keys})")
        if m["left_out"]:
            print(f"tacmc: warning: {len(m['left_out'])} complete cell(s) in {sweep_dir} are "
                  "not of this sweep (an earlier sweep into the same folder) and were left "
                  f"out of the dataset: {', '.join(m['left_out'])}", file=sys.stderr)
