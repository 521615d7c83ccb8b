"""Run directories on disk: provenance, atomic writes, the manifest that marks a run
complete, resume checks, and finding complete runs below a path.

A run directory holds ``realisations.parquet``, ``timeseries.parquet`` and, written last,
``manifest.json`` (row counts, sizes, SHA-256 of each file). The manifest is what marks a run
complete: :func:`is_complete` checks it against the files, so a re-run can skip complete
cells. Every Parquet file carries the run's provenance as schema metadata (key ``b"tacmc"``,
JSON; :func:`read_provenance`) and as the constant columns ``tacmc_version``, ``git_rev`` and
``n_realisations``. A killed sweep never leaves a half-written file behind.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import json
import math
import os
import re
import socket
import subprocess
import tempfile
import warnings
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

REALISATIONS_FILE = "realisations.parquet"
TIMESERIES_FILE = "timeseries.parquet"
MANIFEST_FILE = "manifest.json"
MANIFEST_FORMAT = 1
PROVENANCE_KEY = b"tacmc"


# --------------------------------------------------------------------------------------
# Provenance
# --------------------------------------------------------------------------------------


def _git(args: list, cwd: Path) -> str | None:
    try:
        r = subprocess.run(
            ["git", *args], cwd=cwd, capture_output=True, text=True, timeout=10, check=False
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return r.stdout.strip() if r.returncode == 0 else None


def git_revision(path: str | os.PathLike | None = None) -> str:
    """``git rev-parse HEAD`` of the checkout holding the package (or ``path``), with
    ``-dirty`` if tracked files have uncommitted changes; ``"unknown"`` when the package is not
    tracked by a git checkout (e.g. installed into site-packages)."""
    pkg = Path(path) if path is not None else Path(__file__).resolve().parent
    rev = _git(["rev-parse", "HEAD"], pkg)
    if not rev:
        return "unknown"
    # Installed copy inside some unrelated repository (e.g. a venv within a checkout)?
    if path is None and _git(["ls-files", "--error-unmatch", "__init__.py"], pkg) is None:
        return "unknown"
    status = _git(["status", "--porcelain", "--untracked-files=no"], pkg)
    if status is None:
        return rev + "-dirty?"
    return rev + ("-dirty" if status else "")


def provenance(n_realisations: int, wall_time_s: float, extra: Mapping | None = None) -> dict:
    """Provenance of a run: package version, git revision, JAX version/backend/devices, x64,
    N, wall time, creation time (UTC ISO 8601), hostname; ``extra`` (JSON-serialisable; e.g.
    ``config_hash``, the resolved config) is merged in and may not override these keys."""
    import jax

    import tacmc

    if isinstance(n_realisations, bool) or not isinstance(n_realisations, (int, np.integer)):
        raise ValueError(f"n_realisations: expected an int, got {n_realisations!r}")
    if n_realisations < 0:
        raise ValueError(f"n_realisations: expected >= 0, got {n_realisations}")
    wall = float(wall_time_s)
    if not math.isfinite(wall) or wall < 0:
        raise ValueError(f"wall_time_s: expected a finite time >= 0, got {wall_time_s!r}")
    try:
        devices = jax.devices()
        device_kind = devices[0].device_kind if devices else "none"
    except RuntimeError:  # pragma: no cover - backend failed to initialise
        devices, device_kind = [], "none"
    prov = {
        "tacmc_version": tacmc.__version__,
        "git_rev": git_revision(),
        "jax_version": jax.__version__,
        "backend": jax.default_backend(),
        "device_count": len(devices),
        "device_kind": device_kind,
        "x64": bool(jax.config.read("jax_enable_x64")),
        "n_realisations": int(n_realisations),
        "wall_time_s": wall,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "hostname": socket.gethostname(),
    }
    if extra:
        if not isinstance(extra, Mapping):
            raise ValueError(f"extra: expected a dict, got {type(extra).__name__}")
        clash = sorted(set(extra) & set(prov))
        if clash:
            raise ValueError(f"extra: keys {clash} would override standard provenance keys")
        for k, v in extra.items():
            try:
                json.dumps(v)
            except (TypeError, ValueError) as e:
                raise ValueError(f"extra[{k!r}]: not JSON-serialisable: {e}") from e
        prov.update(extra)
    return prov


# --------------------------------------------------------------------------------------
# Atomic I/O
# --------------------------------------------------------------------------------------


def _fsync_dir(d: Path) -> None:
    try:
        fd = os.open(d, os.O_RDONLY)
    except OSError:  # pragma: no cover - e.g. platforms without directory fds
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def _atomic_file(path: str | os.PathLike) -> Iterator:
    """Yield a binary file object on a temp file next to ``path``; on clean exit flush,
    fsync and ``os.replace`` it onto ``path``; on any error remove the temp file."""
    path = Path(path)
    parent = path.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as e:
        raise OSError(
            e.errno, f"cannot write {path}: directory {parent} is not writable ({e.strerror})"
        ) from e
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_dir(parent)


def _read_umask() -> int:
    m = os.umask(0o022)
    os.umask(m)
    return m


_UMASK = _read_umask()  # read once: os.umask is process-wide and not thread-safe


def _json_bytes(obj: Any) -> bytes:
    return (json.dumps(obj, indent=2, sort_keys=True, allow_nan=True) + "\n").encode()


def write_parquet_atomic(
    df: pd.DataFrame, path: str | os.PathLike, provenance: Mapping[str, Any]
) -> Path:
    """Write ``df`` to ``path`` atomically (temp file in the same directory, fsync,
    ``os.replace``): readers see the old file or the new one whole, never a partial one.

    ``provenance`` is stored as JSON in the Parquet schema metadata (key ``b"tacmc"``) and its
    ``tacmc_version``, ``git_rev`` and ``n_realisations`` as constant columns (``df`` itself
    is not modified).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    if not isinstance(df, pd.DataFrame):
        raise ValueError(f"df: expected a pandas DataFrame, got {type(df).__name__}")
    if not isinstance(provenance, Mapping):
        raise ValueError(f"provenance: expected a dict, got {type(provenance).__name__}")
    try:
        meta = json.dumps(dict(provenance), sort_keys=True).encode()
    except (TypeError, ValueError) as e:
        raise ValueError(f"provenance: not JSON-serialisable: {e}") from e
    out = df.copy(deep=False)
    out["tacmc_version"] = str(provenance.get("tacmc_version", "unknown"))
    out["git_rev"] = str(provenance.get("git_rev", "unknown"))
    out["n_realisations"] = np.int64(provenance.get("n_realisations", -1))
    table = pa.Table.from_pandas(out, preserve_index=False)
    table = table.replace_schema_metadata({**(table.schema.metadata or {}), PROVENANCE_KEY: meta})
    path = Path(path)
    with _atomic_file(path) as f:
        pq.write_table(table, f)
    return path


def read_provenance(path: str | os.PathLike) -> dict:
    """The provenance dict stored in a Parquet file by :func:`write_parquet_atomic`."""
    import pyarrow.parquet as pq

    meta = pq.read_schema(path).metadata or {}
    if PROVENANCE_KEY not in meta:
        raise ValueError(f"{path}: no tacmc provenance in the Parquet schema metadata")
    return json.loads(meta[PROVENANCE_KEY])


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def write_run(
    run_dir: str | os.PathLike,
    realisations_df: pd.DataFrame,
    timeseries_df: pd.DataFrame,
    provenance: Mapping[str, Any],
) -> dict:
    """Write one cell's results into ``run_dir`` (created if needed).

    Order: any old ``manifest.json`` is removed first (the directory is then not complete),
    then ``realisations.parquet`` and ``timeseries.parquet`` are written atomically, and last
    ``manifest.json`` (atomic): format, creation time, ``config_hash`` (from provenance, if
    any), the provenance, and per file its name, row count, size and SHA-256. Returns the
    paths ``{"realisations", "timeseries", "manifest"}``.
    """
    run_dir = Path(run_dir)
    manifest_path = run_dir / MANIFEST_FILE
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        manifest_path.unlink(missing_ok=True)
    except OSError as e:
        raise OSError(e.errno, f"cannot write run directory {run_dir}: {e.strerror}") from e
    files = {}
    paths = {}
    for key, name, df in (
        ("realisations", REALISATIONS_FILE, realisations_df),
        ("timeseries", TIMESERIES_FILE, timeseries_df),
    ):
        if not isinstance(df, pd.DataFrame):
            raise ValueError(f"{key}_df: expected a pandas DataFrame, got {type(df).__name__}")
        p = write_parquet_atomic(df, run_dir / name, provenance)
        files[key] = {
            "path": name,
            "rows": int(len(df)),
            "bytes": p.stat().st_size,
            "sha256": _sha256(p),
        }
        paths[key] = p
    manifest = {
        "format": MANIFEST_FORMAT,
        "complete": True,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "config_hash": provenance.get("config_hash"),
        "provenance": dict(provenance),
        "files": files,
    }
    with _atomic_file(manifest_path) as f:
        f.write(_json_bytes(manifest))
    paths["manifest"] = manifest_path
    return paths


def read_manifest(run_dir: str | os.PathLike) -> dict:
    """The parsed ``manifest.json`` of a run directory (no validation; see is_complete)."""
    with open(Path(run_dir) / MANIFEST_FILE, "rb") as f:
        return json.loads(f.read())


def is_complete(run_dir: str | os.PathLike, verify_hash: bool = True) -> bool:
    """True iff ``run_dir`` has a valid manifest and every file it lists exists with the
    recorded size and row count (and SHA-256, unless ``verify_hash=False``). Never raises."""
    import pyarrow.parquet as pq

    run_dir = Path(run_dir)
    try:
        m = read_manifest(run_dir)
        if m.get("format") != MANIFEST_FORMAT or m.get("complete") is not True:
            return False
        files = m["files"]
        if set(files) != {"realisations", "timeseries"}:
            return False
        for entry in files.values():
            p = run_dir / entry["path"]
            if p.parent != run_dir or not p.is_file():
                return False
            if p.stat().st_size != entry["bytes"]:
                return False
            if verify_hash and _sha256(p) != entry["sha256"]:
                return False
            if pq.read_metadata(p).num_rows != entry["rows"]:
                return False
    except Exception:  # any unreadable or corrupt state means "not complete"
        return False
    return True


HYDRA_JOB_DIR = ".hydra"  # what Hydra writes into every job's directory


def _is_run_manifest(path: Path) -> bool:
    try:
        m = json.loads(path.read_bytes())
    except (OSError, ValueError):
        return False
    return isinstance(m, dict) and isinstance(m.get("files"), dict) and "format" in m


def is_run_dir(path: str | os.PathLike) -> bool:
    """True iff ``path`` is a run directory (a cell), complete or not: it holds a run
    manifest, one of the two tables, or Hydra's ``.hydra`` job folder (a job that started
    and may not have finished). Never raises."""
    d = Path(path)
    try:
        return (d.is_dir() and ((d / HYDRA_JOB_DIR).is_dir()
                                or (d / REALISATIONS_FILE).exists()
                                or (d / TIMESERIES_FILE).exists()
                                or _is_run_manifest(d / MANIFEST_FILE)))
    except OSError:
        return False


def read_run(run_dir: str | os.PathLike) -> tuple:
    """``(realisations_df, timeseries_df, provenance)`` of a complete run directory."""
    run_dir = Path(run_dir)
    if not is_complete(run_dir, verify_hash=False):
        raise ValueError(f"{run_dir}: not a complete run (missing or inconsistent manifest)")
    real = pd.read_parquet(run_dir / REALISATIONS_FILE)
    ts = pd.read_parquet(run_dir / TIMESERIES_FILE)
    return real, ts, read_provenance(run_dir / REALISATIONS_FILE)


def partial_files(run_dir: str | os.PathLike) -> list:
    """Leftovers of an interrupted write in ``run_dir``: the temp files of
    :func:`_atomic_file` (``.<name>.<random>.tmp``). Never part of a complete run."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        return []
    return sorted(p for p in run_dir.glob(".*.tmp") if p.is_file())


def remove_partial(run_dir: str | os.PathLike) -> list:
    """Delete :func:`partial_files` of ``run_dir``; returns the paths removed."""
    gone = []
    for p in partial_files(run_dir):
        with contextlib.suppress(FileNotFoundError):
            p.unlink()
            gone.append(p)
    return gone


def complete_for(
    run_dir: str | os.PathLike,
    config_hash: str,
    seed: int,
    n_realisations: int,
    rows: Mapping[str, int] | None = None,
) -> bool:
    """True iff ``run_dir`` holds the complete results of exactly this cell: a valid manifest
    (:func:`is_complete`, SHA-256 checked) whose config hash, seed and number of realisations
    are the ones given and, if ``rows`` (``{"realisations": n, "timeseries": n}``) is given,
    whose tables have those row counts. What a re-run of a sweep uses to skip a cell."""
    if not is_complete(run_dir):
        return False
    try:
        m = read_manifest(run_dir)
        prov = m.get("provenance", {})
        if m.get("config_hash") != config_hash or prov.get("config_hash") != config_hash:
            return False
        if prov.get("seed") != seed or prov.get("n_realisations") != n_realisations:
            return False
        if rows is not None:
            return all(m["files"][k]["rows"] == v for k, v in rows.items())
    except (KeyError, TypeError, AttributeError):
        return False
    return True


# --------------------------------------------------------------------------------------
# Finding runs
# --------------------------------------------------------------------------------------


def _natural_key(p: Path):
    return [int(s) if s.isdigit() else s for s in re.split(r"(\d+)", str(p))]


def _as_list(paths) -> list:
    if isinstance(paths, (str, os.PathLike)):
        return [Path(paths)]
    return [Path(p) for p in paths]


def scan_runs(paths, verify: bool = True) -> tuple[list, list]:
    """(complete run directories, skipped) at or below ``paths`` (a run dir, a multirun
    dir, or a list); ``skipped``: ``(directory, reason)`` of every folder that holds a run's
    table or manifest but is not a complete run (its manifest missing, or not matching its
    files). A directory with a ``manifest.json`` is a run and is not searched further; any
    other directory is searched recursively (Hydra multirun layout). Raises
    FileNotFoundError for a missing path."""
    paths = _as_list(paths)
    if not paths:
        raise ValueError("paths: no run or multirun directory given")
    runs: list[Path] = []
    skipped: list = []
    for p in paths:
        if not p.is_dir():
            raise FileNotFoundError(f"{p}: no such run or multirun directory")
        if (p / MANIFEST_FILE).exists():
            candidates = [p]
        else:
            candidates = sorted((m.parent for m in p.rglob(MANIFEST_FILE)), key=_natural_key)
            tables = {t.parent for name in (REALISATIONS_FILE, TIMESERIES_FILE)
                      for t in p.rglob(name)}
            runs_above = set(candidates)
            skipped += [(d, "incomplete: no manifest.json (a run stopped before it finished)")
                        for d in sorted(tables - runs_above, key=_natural_key)
                        if not any(a in runs_above for a in d.parents)]
        for d in candidates:
            if is_complete(d, verify_hash=verify):
                runs.append(d)
            else:
                skipped.append((d, "incomplete: its manifest does not match its files "
                                   "(corrupt or half-written)"))
    seen, unique = set(), []
    for d in runs:
        key = d.resolve()
        if key not in seen:
            seen.add(key)
            unique.append(d)
    return unique, skipped


def find_runs(paths, verify: bool = True) -> list:
    """Complete run directories at or below ``paths`` (a run dir, a multirun dir, or a list):
    :func:`scan_runs`, each skipped folder said in a warning. Raises FileNotFoundError for
    a missing path and ValueError if no complete run is found.
    """
    runs, skipped = scan_runs(paths, verify)
    for d, why in skipped:
        warnings.warn(f"{d}: run skipped ({why})", stacklevel=2)
    if not runs:
        raise ValueError(f"no complete run found in {[str(p) for p in _as_list(paths)]}")
    return runs
