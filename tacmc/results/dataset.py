"""One Parquet dataset per sweep: every complete cell's tables, Hive-partitioned by the swept keys.

``python -m tacmc.gather SWEEP_DIR [--out DIR]`` (and, at the end of every multirun, the
Hydra callback :class:`tacmc.cli.sweep.SweepCallback`) writes::

    SWEEP_DIR/dataset/
        dataset.json                              what is in it (written last)
        realisations/<key>=<value>/.../part-<cell>.parquet
        timeseries/<key>=<value>/.../part-<cell>.parquet

The partition keys are the cell (config) columns whose value differs between cells — the
swept keys (``matching``, ``lever_arm_compensation``, ``chain__errors__delay_s``, ...), in
column order; values are written ``true``/``false``, as numbers, or as text, URI-encoded
(``%2F`` for ``/``) so that any value is one path segment. The partition columns live in
the directory names only (the Hive convention); each file keeps every other column, the
cell's provenance in its schema metadata (key ``tacmc``), and gains ``run_dir``, the cell's
directory relative to the sweep. Only complete cells (:func:`tacmc.results.is_complete`)
are gathered; the others are listed under ``incomplete`` in ``dataset.json``. A sweep
records its cells' directories in ``SWEEP_DIR/sweep.json`` as it starts
(:func:`write_sweep_cells`); its end-of-sweep gather takes those only and lists complete
cells of earlier sweeps into the same folder under ``left_out``; a gather by hand takes
every complete cell and lists those the record does not name under ``other_sweeps``.

The dataset is built in a temporary directory next to its place and renamed into it, so a
reader sees the old dataset or the new one, never a half-written one. Only a previous
dataset is ever replaced: an ``--out`` that is or lies inside a run directory, or that holds
anything but a dataset's own files (a folder of the user's, a cell), stops the command with
one line and exit status 2 before anything is touched (:func:`check_out`). Read it with

* :func:`read_dataset` (partition columns with their types: bool, int64, double, string);
* ``pandas.read_parquet("dataset/realisations")`` (partition columns as categories of text);
* ``pyarrow.dataset.dataset("dataset/realisations", partitioning="hive")``;
* DuckDB ``SELECT * FROM read_parquet('dataset/realisations/**/*.parquet',
  hive_partitioning = true)`` (partition columns as VARCHAR unless ``hive_types`` is given).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import shutil
import sys
import urllib.parse
import uuid
import warnings
from pathlib import Path

import numpy as np

from tacmc import results as R
from tacmc.results.storage import find_runs

DATASET_DIR = "dataset"
DATASET_MANIFEST = "dataset.json"
DATASET_FORMAT = 1
SWEEP_FILE = "sweep.json"  # the cell directories of the latest sweep into the folder
TABLES = {"realisations": R.REALISATIONS_FILE, "timeseries": R.TIMESERIES_FILE}
_TYPES = ("bool", "int64", "double", "string")


class UnsafeOutput(ValueError):
    """``out`` holds something a gather would destroy (a cell, a folder of the user's)."""


def is_dataset(path) -> bool:
    return (Path(path) / DATASET_MANIFEST).is_file()


def _stranger(out: Path) -> str | None:
    """Why the existing directory ``out`` is not just a previous dataset (its own
    ``dataset.json`` and the part files it lists), or None when it is one."""
    try:
        m = read_manifest(out)
        listed = {f["path"] for fs in m["files"].values() for f in fs}
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return f"{out} is not a tacmc dataset (no readable {DATASET_MANIFEST})"
    for top, dirs, files in os.walk(out):
        dirs.sort()
        for name in dirs:
            if R.is_run_dir(Path(top) / name):
                return f"{out} holds the run directory {Path(top) / name}"
        for name in sorted(files):
            rel = (Path(top) / name).relative_to(out).as_posix()
            if rel != DATASET_MANIFEST and rel not in listed:
                return f"{out} holds {rel}, which is not part of the dataset"
    return None


def check_out(out) -> None:
    """Raise :class:`UnsafeOutput` (one line) unless writing the dataset at ``out`` loses
    nothing: ``out`` must lie inside no run directory and be absent, an empty directory, or a
    previous dataset holding only its own files."""
    out = Path(out)
    for anc in out.resolve().parents:
        if R.is_run_dir(anc):
            _refuse(out, f"lies inside the run directory {anc}")
    if not out.exists() and not out.is_symlink():
        return
    if not out.is_dir():
        _refuse(out, "exists and is not a directory")
    if R.is_run_dir(out):
        _refuse(out, "is a run directory (a cell of the sweep)")
    if not any(out.iterdir()):
        return
    why = _stranger(out)
    if why:
        _refuse(out, why.removeprefix(f"{out} "))


def _refuse(out: Path, why: str):
    raise UnsafeOutput(f"--out {out}: {why}; allowed: a new or empty folder, or a previous "
                       f"tacmc dataset (its {DATASET_MANIFEST} and part files only), outside "
                       "every run directory")


def read_manifest(path) -> dict:
    with open(Path(path) / DATASET_MANIFEST, "rb") as f:
        return json.loads(f.read())


def _scalar(v):
    if isinstance(v, np.generic):
        v = v.item()
    return v


def _kind(values: list) -> str:
    """The partition column's type: the narrowest of bool, int64, double, string."""
    vals = [v for v in values if v is not None]
    if vals and all(isinstance(v, bool) for v in vals):
        return "bool"
    if vals and all(isinstance(v, int) and not isinstance(v, bool) for v in vals):
        return "int64"
    if vals and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
        return "double"
    return "string"


def _text(v, kind: str) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v) and kind != "double"):
        return "__HIVE_DEFAULT_PARTITION__"
    if isinstance(v, bool):
        return "true" if v else "false"
    if kind == "double":
        return repr(float(v))
    return str(v)


def segment(key: str, value, kind: str) -> str:
    """``key=value`` as one path-safe directory name (URI-encoded, as pyarrow and DuckDB
    decode it)."""
    return f"{urllib.parse.quote(key, safe='')}={urllib.parse.quote(_text(value, kind), safe='')}"


def _cell_values(table) -> dict:
    """Cell (config) columns of a cell's table and their (constant) value."""
    out = {}
    for name in table.column_names:
        if name in R.RESERVED_COLUMNS:
            continue
        col = table.column(name)
        out[name] = _scalar(col[0].as_py()) if len(col) else None
    return out


def _rel(run: Path, root: Path) -> str:
    try:
        rel = run.resolve().relative_to(root.resolve()).as_posix()
    except ValueError:
        rel = run.resolve().as_posix().lstrip("/")
    return rel if rel and rel != "." else run.resolve().name


def _candidates(root: Path, skip: list) -> list:
    """Job directories below ``root`` (Hydra's ``.hydra`` or a manifest), datasets skipped."""
    found = set()
    for marker in ("manifest.json", ".hydra"):
        for m in root.rglob(marker):
            d = m.parent
            if any(s == d or s in d.parents for s in skip):
                continue
            found.add(d)
    return sorted(found)


def write_sweep_cells(sweep_dir, cells, overrides) -> Path:
    """Record (atomically) the run directories ``cells`` of the sweep now starting in
    ``sweep_dir`` and its command-line ``overrides``: ``SWEEP_DIR/sweep.json``. Paths below
    the sweep are stored relative to it."""
    root = Path(sweep_dir)
    doc = {"format": DATASET_FORMAT,
           "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
           "overrides": [str(o) for o in overrides],
           "cells": [_rel(Path(c), root) if _below(Path(c), root) else str(Path(c).resolve())
                     for c in cells]}
    path = root / SWEEP_FILE
    with R._atomic_file(path) as f:
        f.write((json.dumps(doc, indent=2) + "\n").encode())
    return path


def read_sweep_cells(sweep_dir) -> list | None:
    """The run directories :func:`write_sweep_cells` recorded for the latest sweep into
    ``sweep_dir`` (absolute), or None when there is no readable record."""
    root = Path(sweep_dir)
    try:
        doc = json.loads((root / SWEEP_FILE).read_bytes())
        return [(root / c).resolve() for c in doc["cells"]]
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _below(d: Path, root: Path) -> bool:
    r = root.resolve()
    return d.resolve() == r or r in d.resolve().parents


def _clean_leftovers(out: Path) -> None:
    for p in out.parent.glob(f".{out.name}.*-*"):
        if p.is_dir() and (p.name.startswith(f".{out.name}.tmp-")
                           or p.name.startswith(f".{out.name}.old-")):
            shutil.rmtree(p, ignore_errors=True)


def _select(root: Path, out: Path, cells) -> dict:
    """Which cells a gather takes: ``runs`` (complete run directories), ``incomplete``,
    ``left_out`` (complete cells below ``root`` not among ``cells``) and ``other_sweeps``
    (gathered cells the latest sweep's record does not list; ``cells`` None only)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # incomplete cells are listed in dataset.json
        try:
            found = find_runs(root)
        except ValueError:  # no complete cell: said below
            found = []
    found = [d for d in found if not _below(d, out)]
    done = {d.resolve() for d in found}
    if cells is None:
        latest = read_sweep_cells(root)
        latest = None if latest is None else set(latest)
        return {"runs": found, "left_out": [],
                "incomplete": [_rel(d, root) for d in _candidates(root, [out.resolve()])
                               if d.resolve() not in done],
                "other_sweeps": [] if latest is None else
                [_rel(d, root) for d in found if d.resolve() not in latest]}
    wanted = [Path(c) for c in cells]
    ok = [d.resolve() in done or R.is_complete(d) for d in wanted]  # outside root: check
    keys = {d.resolve() for d in wanted}
    return {"runs": [d for d, k in zip(wanted, ok, strict=True) if k],
            "incomplete": [_rel(d, root) for d, k in zip(wanted, ok, strict=True) if not k],
            "left_out": [_rel(d, root) for d in found if d.resolve() not in keys],
            "other_sweeps": []}


def gather(sweep_dir, out=None, cells=None) -> Path:
    """Gather the complete cells of ``sweep_dir`` into one dataset (default
    ``sweep_dir/dataset``), replacing an older dataset there atomically. Returns its path.

    ``cells``: the run directories of one sweep (the sweep callback passes those of the
    sweep that just ran); complete cells of the folder that are not among them — those of
    an earlier sweep into the same folder — are left out and listed under ``left_out`` in
    ``dataset.json``. None: every complete cell at or below ``sweep_dir``; those the latest
    sweep's record (``sweep.json``) does not list are listed under ``other_sweeps``.

    Raises :class:`UnsafeOutput` (before touching anything) when ``out`` is anything but a
    new folder or a previous dataset (:func:`check_out`), ValueError if no complete cell is
    found."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = Path(sweep_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such sweep directory")
    out = Path(out) if out is not None else root / DATASET_DIR
    check_out(out)
    _clean_leftovers(out)
    sel = _select(root, out, cells)
    runs, incomplete = sel["runs"], sel["incomplete"]
    if not runs:
        where = [str(c) for c in cells] if cells is not None else [str(root)]
        raise ValueError(f"no complete run found in {where}")

    cells = []
    for d in runs:
        tabs = {k: pq.read_table(d / f) for k, f in TABLES.items()}
        cells.append({"dir": d, "rel": _rel(d, root), "tables": tabs,
                      "values": _cell_values(tabs["realisations"]),
                      "provenance": R.read_provenance(d / R.REALISATIONS_FILE),
                      "manifest": R.read_manifest(d)})
    names = []
    for c in cells:
        names += [k for k in c["values"] if k not in names]
    part = [k for k in names
            if len({json.dumps(c["values"].get(k), sort_keys=True, default=str)
                    for c in cells}) > 1]
    kinds = {k: _kind([c["values"].get(k) for c in cells]) for k in part}

    tmp = out.parent / f".{out.name}.tmp-{uuid.uuid4().hex[:8]}"
    try:
        tmp.mkdir(parents=True)
        files = {k: [] for k in TABLES}
        for key in TABLES:
            tables = []
            for c in cells:
                t = c["tables"][key].drop_columns([k for k in part if k in
                                                   c["tables"][key].column_names])
                t = t.append_column("run_dir", pa.array([c["rel"]] * len(t), pa.string()))
                meta = {k: v for k, v in (t.schema.metadata or {}).items() if k != b"pandas"}
                tables.append(t.replace_schema_metadata(meta))
            schema = pa.unify_schemas([t.schema for t in tables], promote_options="permissive")
            for c, t in zip(cells, tables, strict=True):
                for f in schema:
                    if f.name not in t.column_names:
                        t = t.append_column(f.name, pa.nulls(len(t), f.type))
                t = t.select(schema.names).cast(schema.with_metadata(t.schema.metadata))
                sub = Path(key, *[segment(k, c["values"].get(k), kinds[k]) for k in part])
                name = "part-" + urllib.parse.quote(c["rel"].replace("/", "_"), safe="") \
                    + ".parquet"
                (tmp / sub).mkdir(parents=True, exist_ok=True)
                pq.write_table(t, tmp / sub / name)
                files[key].append({"path": (sub / name).as_posix(), "rows": len(t),
                                   "run_dir": c["rel"]})
        manifest = {
            "format": DATASET_FORMAT,
            "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "source": str(root.resolve()),
            "partition_by": [{"name": k, "type": kinds[k]} for k in part],
            "tables": {k: {"files": len(v), "rows": sum(f["rows"] for f in v)}
                       for k, v in files.items()},
            "files": files,
            "cells": [{"run_dir": c["rel"],
                       "partition": {k: c["values"].get(k) for k in part},
                       "config_hash": c["manifest"].get("config_hash"),
                       "seed": c["provenance"].get("seed"),
                       "n_realisations": c["provenance"].get("n_realisations"),
                       "diverged": c["provenance"].get("diverged"),
                       "rows": {k: c["manifest"]["files"][k]["rows"] for k in TABLES},
                       "provenance": c["provenance"]} for c in cells],
            "incomplete": incomplete,
            "left_out": sel["left_out"],
            "other_sweeps": sel["other_sweeps"],
        }
        with open(tmp / DATASET_MANIFEST, "wb") as f:
            f.write((json.dumps(manifest, indent=2, sort_keys=True, default=str) + "\n")
                    .encode())
            f.flush()
            os.fsync(f.fileno())
        old = None
        if out.exists():
            old = out.parent / f".{out.name}.old-{uuid.uuid4().hex[:8]}"
            os.rename(out, old)
        os.rename(tmp, out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def read_dataset(path, table: str = "realisations", columns=None, filter=None):
    """One table of a gathered dataset as a DataFrame, partition columns typed as recorded
    in ``dataset.json``. ``filter``: a ``pyarrow.dataset`` expression, e.g.
    ``pyarrow.dataset.field("matching") == "vel_att"``."""
    import pyarrow as pa
    import pyarrow.dataset as ds

    if table not in TABLES:
        raise ValueError(f"table: {table!r} is not one of {sorted(TABLES)}")
    path = Path(path)
    m = read_manifest(path)
    listed = [f["path"] for f in m.get("files", {}).get(table, [])]
    missing = [p for p in listed if not (path / p).is_file()]
    if missing:
        raise ValueError(f"{path}: incomplete dataset: {len(missing)} of {len(listed)} "
                         f"{table} part files listed in {DATASET_MANIFEST} are missing (e.g. "
                         f"{missing[0]}); allowed: gather it again, `python -m tacmc.gather "
                         "SWEEP_DIR`")
    types = {"bool": pa.bool_(), "int64": pa.int64(), "double": pa.float64(),
             "string": pa.string()}
    part = None
    if m["partition_by"]:
        part = ds.partitioning(pa.schema([(p["name"], types[p["type"]])
                                          for p in m["partition_by"]]), flavor="hive")
    d = ds.dataset(path / table, format="parquet", partitioning=part)
    return d.to_table(columns=columns, filter=filter).to_pandas()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tacmc.gather",
                                 description="Gather a sweep's cells into one Parquet dataset.")
    ap.add_argument("sweep_dir", help="a Hydra multirun directory (or any directory of runs)")
    ap.add_argument("--out", default=None, help="dataset directory (default SWEEP_DIR/dataset)")
    a = ap.parse_args(argv)
    try:
        out = gather(a.sweep_dir, a.out)
    except KeyboardInterrupt:  # the dataset is built beside its place: nothing was replaced
        print(f"tacmc.gather: interrupted: {a.out or Path(a.sweep_dir) / DATASET_DIR} is as "
              "it was (the dataset is built beside it and renamed into place); run the same "
              "command again", file=sys.stderr)
        return 130
    except (UnsafeOutput, ValueError, FileNotFoundError) as e:  # what the user asked for
        print(f"tacmc.gather: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # the file system failed
        print(f"tacmc.gather: {e}", file=sys.stderr)
        return 1
    m = read_manifest(out)
    keys = ", ".join(p["name"] for p in m["partition_by"]) or "none"
    print(f"tacmc.gather: {len(m['cells'])} cell(s), {m['tables']['realisations']['rows']} "
          f"realisation rows, {m['tables']['timeseries']['rows']} timeseries rows -> {out} "
          f"(partitioned by {keys})")
    for d in m["incomplete"]:
        print(f"tacmc.gather: {d}: incomplete, not gathered (re-run the sweep to finish it)",
              file=sys.stderr)
    if m["other_sweeps"]:
        print(f"tacmc.gather: warning: {len(m['other_sweeps'])} gathered cell(s) were not "
              f"written by the latest sweep into {a.sweep_dir} ({SWEEP_FILE}), the dataset "
              f"mixes sweeps: {', '.join(m['other_sweeps'])}", file=sys.stderr)
    return 0
