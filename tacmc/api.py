"""The Python API: a study from a script or a notebook, with the command line's validation.

    import tacmc
    res = tacmc.run(["matching=vel_att", "mc.n_realisations=64", "chain.duration_s=120"])
    res.summary()                  # final μ, θ errors: RMS, median, σ (arcmin)
    res.realisations, res.timeseries   # the tidy tables (pandas, SI units)
    res.report("report_dir")       # report.md and plots
    tacmc.load("multirun/…")       # a run directory, a sweep directory or a dataset

:func:`run` takes the same overrides as ``python -m tacmc`` (composed by Hydra from conf/,
validated by the same checks: a bad key raises :class:`tacmc.schema.ConfigError` naming it)
and writes the same run directory (a temporary one unless ``out`` is given). One cell per
call; a sweep is a loop over calls, or ``python -m tacmc -m``.
"""

from __future__ import annotations

import contextlib
import io
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from tacmc.schema import ConfigError


def compose(overrides=()) -> tuple:
    """``(AppConfig, Study)`` of ``python -m tacmc OVERRIDES``, validated."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from tacmc.cli import app as cli

    overrides = list(overrides)
    for o in overrides:
        if not isinstance(o, str) or "=" not in o:
            raise ConfigError(f"{o!r}: an override is 'key=value' (as on the command line)")
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=cli.CONF_DIR, version_base=None,
                                   job_name="tacmc"):
            try:
                cfg = hydra_compose(config_name="config", overrides=overrides)
            except Exception as e:  # noqa: BLE001 - Hydra / OmegaConf composition errors
                raise ConfigError(cli.one_line(e)) from None
    finally:
        GlobalHydra.instance().clear()
    return cli.to_study(cfg)


@dataclass
class Result:
    """A finished study: one run directory, several (a sweep), or a gathered dataset."""

    path: Path
    realisations: pd.DataFrame = field(repr=False)  # one row per realisation × quantity
    timeseries: pd.DataFrame = field(repr=False)  # one row per stored time × quantity
    provenance: dict = field(repr=False)  # per run directory: version, revision, wall time…

    def summary(self, unit: str = "arcmin") -> pd.DataFrame:
        """Final-error statistics per cell and quantity (angles in ``unit``)."""
        from tacmc import report

        by = report.varying_columns(self.realisations) or None
        return report.comparison_table(self.realisations, by=by, unit=unit)

    def report(self, out_dir) -> Path:
        """Write the Markdown report (and its plots) into ``out_dir``; returns its path."""
        from tacmc import report

        return report.write_report([self.path], out_dir)


def load(path) -> Result:
    """The results at ``path``: a run directory, a sweep (multirun) directory, or a dataset
    written by ``python -m tacmc.gather``. Only complete runs are read; in a sweep folder,
    only the cells of its latest sweep (those its ``sweep.json`` lists: an earlier sweep's
    cells left there are left out, said in a warning)."""
    import warnings

    from tacmc.report.analysis import _collect, left_out_line

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such run, sweep or dataset directory")
    c = _collect([path])
    if c.left_out:
        warnings.warn(f"tacmc.load: left out {left_out_line(c.left_out)}", stacklevel=2)
    return Result(path, c.real, c.ts, c.provenance)


def run(overrides=(), out=None, progress: bool = False, quiet: bool = True) -> Result:
    """Run one study cell, as ``python -m tacmc OVERRIDES`` would, and load its tables.

    ``out``: the run directory (created; a complete run of the same configuration there is
    not recomputed by the command line, but is here — this call always runs); default a new
    temporary directory. A sweep's folder is refused (:class:`ConfigError`), and so is a
    folder another run holds (:class:`tacmc.results.lock.CellBusy`: the command line's cell
    lock, taken here too), before anything is written. ``quiet``: keep the command line's
    summary off stdout. Prepares the process first (:func:`tacmc.setup_process`: one XLA
    device per core, compilation cache), with a warning if JAX had already started."""
    from tacmc.cli import app as cli
    from tacmc.process import setup_process
    from tacmc.results.lock import cell_lock

    setup_process()
    app, study = compose(overrides)
    app.progress = "auto" if progress else "never"
    out = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="tacmc-run-"))
    cli.refuse_sweep_folder("out", out)
    sink = io.StringIO() if quiet else None
    with cell_lock(out):
        with contextlib.redirect_stdout(sink) if quiet else contextlib.nullcontext():
            cli.run(app, study, out)
    return load(out)
