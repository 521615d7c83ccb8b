"""The analysis tables on disk: Parquet files in the run directory, beside the Monte Carlo
tables, with the same provenance and atomic writes (:mod:`tacmc.results.storage`).

Files (SI units: rad, rad/s, m/s, s): ``covariance.parquet``, ``budget.parquet``,
``observability.parquet`` (+ ``observability_directions.parquet``),
``sensitivity.parquet``, ``optimisation.parquet``. Every row carries the cell's
configuration columns (:func:`tacmc.cli.app.cell_of`), so that a table of a sweep
concatenates like the Monte Carlo ones; the provenance (schema metadata) records the
analysis, its motion samples and the cell's config hash.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from tacmc import results

FILES = {"covariance": "covariance.parquet", "budget": "budget.parquet",
         "observability": "observability.parquet",
         "observability_directions": "observability_directions.parquet",
         "sensitivity": "sensitivity.parquet", "optimisation": "optimisation.parquet"}


def write(run_dir, name: str, df: pd.DataFrame, cell: dict, wall_s: float, extra: dict) -> Path:
    """Write table ``name`` (a key of :data:`FILES`) atomically into ``run_dir`` with the
    cell's columns and provenance (``n_realisations`` 0: no Monte Carlo realisation)."""
    out = df.copy()
    for k, v in cell.items():
        if k not in out.columns:
            out[k] = v
    prov = results.provenance(0, max(0.0, float(wall_s)), {"analysis": name, **extra})
    return results.write_parquet_atomic(out, Path(run_dir) / FILES[name], prov)


def read(run_dir, name: str) -> pd.DataFrame | None:
    """The analysis table ``name`` of ``run_dir``, or None where it was not written."""
    p = Path(run_dir) / FILES[name]
    return pd.read_parquet(p) if p.is_file() else None
