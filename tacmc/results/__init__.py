"""Results: what leaves the Monte Carlo engine, as tables on disk.

Enters: the engine's NumPy arrays (SI units: rad, m/s, s) — per-realisation histories or a
streamed summary — and the cell's configuration keys. Leaves: a run directory with
``realisations.parquet``, ``timeseries.parquet`` and ``manifest.json`` (atomic writes, the
manifest written last marks the run complete), and for a sweep one Hive-partitioned dataset.

* :mod:`tacmc.results.tables` — quantity names, column sets, the two tidy tables;
* :mod:`tacmc.results.statistics` — ensemble statistics, NEES bounds, convergence time,
  the streaming reducer;
* :mod:`tacmc.results.storage` — provenance, atomic writes, manifests, resume checks,
  finding complete runs;
* :mod:`tacmc.results.dataset` — a sweep's cells gathered into one dataset
  (``python -m tacmc.gather``).
"""

import os  # noqa: F401  (tests patch results.os.replace: the storage layer's os)

from tacmc.results.statistics import (  # noqa: F401
    StreamingSummary,
    convergence_time,
    ensemble_stats,
    nees_bounds,
    nees_summary,
)
from tacmc.results.storage import (  # noqa: F401
    MANIFEST_FILE,
    MANIFEST_FORMAT,
    PROVENANCE_KEY,
    REALISATIONS_FILE,
    TIMESERIES_FILE,
    _atomic_file,
    complete_for,
    find_runs,
    git_revision,
    is_complete,
    is_run_dir,
    partial_files,
    provenance,
    read_manifest,
    read_provenance,
    read_run,
    remove_partial,
    scan_runs,
    write_parquet_atomic,
    write_run,
)
from tacmc.results.tables import (  # noqa: F401
    AXES,
    NEES_COLUMNS,
    PROVENANCE_COLUMNS,
    QUANTITIES,
    QUANTITY_GROUPS,
    REALISATION_COLUMNS,
    RESERVED_COLUMNS,
    STAT_KEYS,
    TIMESERIES_COLUMNS,
    quantity_axis,
    quantity_group,
    quantity_names,
    realisations_table,
    timeseries_table,
)
