"""Results layer of the Monte Carlo engine: tidy tables, statistics, provenance, atomic I/O.

The engine hands over NumPy arrays (SI units: rad, m/s, s); this module turns them into two
tidy tables (DESIGN.md §6) and writes them so that a killed sweep never leaves a half-written
file behind:

* **realisations** — one row per realisation × estimated quantity: final error, final filter
  σ, convergence time (NaN = never), diverged flag, seed, plus one column per config key of
  the cell (scenario, matching, filter, every swept key, ...).
* **timeseries** — one row per stored (decimated) time × quantity: ensemble mean, std, RMS,
  5/50/95 % quantiles of the signed error, the filter σ (RMS over realisations), the number of
  realisations counted, and optionally the mean NEES with its χ² 95 % bounds.

A run directory holds ``realisations.parquet``, ``timeseries.parquet`` and, written last,
``manifest.json`` (row counts, sizes, SHA-256 of each file). The manifest is what marks a run
complete: :func:`is_complete` checks it against the files, so a re-run can skip complete
cells. Every Parquet file carries the run's provenance as schema metadata (key ``b"tacmc"``,
JSON; :func:`read_provenance`) and as the constant columns ``tacmc_version``, ``git_rev`` and
``n_realisations``.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import json
import math
import os
import socket
import subprocess
import tempfile
import warnings
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

AXES = ("x", "y", "z")
# The estimated state of the transfer-alignment filter, in state order (3 axes each).
QUANTITY_GROUPS = ("dv", "phi", "mu", "theta", "theta_dot")

REALISATION_COLUMNS = (
    "realisation",
    "seed",
    "quantity",
    "final_error",
    "final_sigma",
    "convergence_time_s",
    "diverged",
)
STAT_KEYS = ("mean", "std", "rms", "q05", "q50", "q95", "sigma")
NEES_COLUMNS = ("nees_mean", "nees_lo", "nees_hi", "nees_dof")
TIMESERIES_COLUMNS = ("t_s", "quantity", *STAT_KEYS, "n_valid")
PROVENANCE_COLUMNS = ("tacmc_version", "git_rev", "n_realisations")
# Columns that are never config (cell) columns; ``run_dir`` is added by tacmc.report.load.
RESERVED_COLUMNS = frozenset(
    REALISATION_COLUMNS + TIMESERIES_COLUMNS + NEES_COLUMNS + PROVENANCE_COLUMNS + ("run_dir",)
)

REALISATIONS_FILE = "realisations.parquet"
TIMESERIES_FILE = "timeseries.parquet"
MANIFEST_FILE = "manifest.json"
MANIFEST_FORMAT = 1
PROVENANCE_KEY = b"tacmc"


# --------------------------------------------------------------------------------------
# Quantity names
# --------------------------------------------------------------------------------------


def quantity_names(groups: Sequence[str] = QUANTITY_GROUPS, axes: Sequence[str] = AXES) -> list:
    """Names of the estimated quantities, group-major: ``["dv_x", "dv_y", "dv_z", "phi_x", ...]``.

    ``groups`` is an ordered list of 3-axis groups such as ``["dv", "phi", "mu", "theta",
    "theta_dot"]``.
    """
    if isinstance(groups, str):
        raise ValueError(f"groups must be a list of group names, not the string {groups!r}")
    groups = list(groups)
    for g in groups:
        if not isinstance(g, str) or not g:
            raise ValueError(f"groups: each group must be a non-empty string, got {g!r}")
    if len(set(groups)) != len(groups):
        raise ValueError(f"groups: duplicate group names in {groups}")
    return [f"{g}_{a}" for g in groups for a in axes]


QUANTITIES = quantity_names(QUANTITY_GROUPS)


def quantity_group(name: str) -> str:
    """``"theta_dot_x" -> "theta_dot"``; a name without an axis suffix is its own group."""
    head, sep, tail = name.rpartition("_")
    return head if sep and tail in AXES else name


def quantity_axis(name: str) -> str:
    """``"theta_dot_x" -> "x"``; ``""`` for a name without an axis suffix."""
    head, sep, tail = name.rpartition("_")
    return tail if sep and tail in AXES else ""


# --------------------------------------------------------------------------------------
# Validation helpers
# --------------------------------------------------------------------------------------


def _array(name: str, x: Any, ndim: int, dtype=float) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=dtype)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name}: cannot convert to a {np.dtype(dtype).name} array: {e}") from e
    if a.ndim != ndim:
        raise ValueError(f"{name}: expected a {ndim}-D array, got shape {a.shape}")
    return a


def _expect_shape(name: str, a: np.ndarray, shape: tuple) -> None:
    if a.shape != tuple(shape):
        raise ValueError(f"{name}: expected shape {tuple(shape)}, got {a.shape}")


def _int_array(name: str, x: Any, shape: tuple) -> np.ndarray:
    a = np.asarray(x)
    if a.ndim == 0 and len(shape) == 1:
        a = np.full(shape, a)
    if a.dtype.kind not in "iub":
        if a.dtype.kind == "f" and np.all(np.isfinite(a)) and np.all(a == np.round(a)):
            a = a.astype(np.int64)
        else:
            raise ValueError(f"{name}: expected integers, got dtype {a.dtype}")
    if a.dtype.kind == "u" and a.size and a.max() > np.iinfo(np.int64).max:
        raise ValueError(f"{name}: values exceed the int64 range")
    _expect_shape(name, a, shape)
    return a.astype(np.int64)


def _check_quantities(quantities: Sequence[str], q: int, name: str = "quantities") -> list:
    if isinstance(quantities, str):
        raise ValueError(f"{name}: expected a list of names, not the string {quantities!r}")
    quantities = list(quantities)
    if len(quantities) != q:
        raise ValueError(f"{name}: {len(quantities)} names for {q} quantities (last axis)")
    for s in quantities:
        if not isinstance(s, str) or not s:
            raise ValueError(f"{name}: each name must be a non-empty string, got {s!r}")
    if len(set(quantities)) != len(quantities):
        raise ValueError(f"{name}: duplicate names in {quantities}")
    return quantities


def _check_cell(cell: Mapping[str, Any] | None) -> dict:
    """Config keys of the cell as plain Python scalars (str, bool, int, float)."""
    if cell is None:
        return {}
    if not isinstance(cell, Mapping):
        raise ValueError(f"cell: expected a dict of config keys, got {type(cell).__name__}")
    out = {}
    for k, v in cell.items():
        if not isinstance(k, str) or not k:
            raise ValueError(f"cell: keys must be non-empty strings, got {k!r}")
        if k in RESERVED_COLUMNS:
            raise ValueError(f"cell: key {k!r} clashes with a reserved column name")
        if isinstance(v, np.generic):
            v = v.item()
        if not isinstance(v, (str, bool, int, float)):
            raise ValueError(
                f"cell[{k!r}]: value {v!r} ({type(v).__name__}) is not a scalar "
                "(str, bool, int, float); store e.g. str(value) or one column per element"
            )
        out[k] = v
    return out


def _add_cell_columns(df: pd.DataFrame, cell: dict) -> pd.DataFrame:
    for k, v in cell.items():
        df[k] = v
    return df


# --------------------------------------------------------------------------------------
# Tables
# --------------------------------------------------------------------------------------


def realisations_table(
    final_error,
    final_sigma,
    convergence_time_s,
    diverged,
    realisation,
    seed,
    quantities: Sequence[str],
    cell: Mapping[str, Any] | None = None,
) -> pd.DataFrame:
    """Tidy per-realisation table, one row per realisation × quantity (realisation-major).

    ``final_error``, ``final_sigma``, ``convergence_time_s``: (N, Q) arrays (SI; NaN
    convergence time = never converged). ``diverged``: (N,) bool. ``realisation``: (N,) int
    indices. ``seed``: (N,) int or one int for all. ``quantities``: Q names. ``cell``: config
    keys of the cell, scalar values, one constant column each.
    """
    err = _array("final_error", final_error, 2)
    n, q = err.shape
    sig = _array("final_sigma", final_sigma, 2)
    _expect_shape("final_sigma", sig, (n, q))
    conv = _array("convergence_time_s", convergence_time_s, 2)
    _expect_shape("convergence_time_s", conv, (n, q))
    div = np.asarray(diverged)
    if div.dtype.kind not in "bui" or (div.dtype.kind != "b" and not np.isin(div, (0, 1)).all()):
        raise ValueError(f"diverged: expected booleans, got dtype {div.dtype}")
    _expect_shape("diverged", div, (n,))
    real = _int_array("realisation", realisation, (n,))
    seeds = _int_array("seed", seed, (n,))
    names = _check_quantities(quantities, q)
    cell = _check_cell(cell)

    df = pd.DataFrame(
        {
            "realisation": np.repeat(real, q),
            "seed": np.repeat(seeds, q),
            "quantity": np.tile(np.asarray(names, dtype=object), n),
            "final_error": err.ravel(),
            "final_sigma": sig.ravel(),
            "convergence_time_s": conv.ravel(),
            "diverged": np.repeat(div.astype(bool), q),
        }
    )
    return _add_cell_columns(df, cell)


def _per_time(name: str, x: Any, t: int, dtype=float) -> np.ndarray:
    a = np.asarray(x, dtype=dtype)
    if a.ndim == 0:
        return np.full(t, a)
    if a.shape != (t,):
        raise ValueError(f"{name}: expected a scalar or shape ({t},), got {a.shape}")
    return a


def timeseries_table(
    t_s,
    stats: Mapping[str, Any],
    quantities: Sequence[str],
    cell: Mapping[str, Any] | None = None,
    nees: Mapping[str, Any] | None = None,
) -> pd.DataFrame:
    """Tidy per-time table, one row per stored time × quantity (time-major).

    ``t_s``: (T,) stored times. ``stats``: ``mean, std, rms, q05, q50, q95, sigma`` as (T, Q)
    arrays (as returned by :func:`ensemble_stats`) and ``n_valid``, the realisations counted
    (a scalar, (T,) or (T, Q)). ``nees`` (optional): ``mean`` (T,), ``lo``/``hi`` (χ² 95 %
    bounds of the mean NEES, scalars or (T,)) and ``dof``; added as the same per-time values
    on every quantity row.
    """
    t = _array("t_s", t_s, 1)
    nt = t.shape[0]
    if not isinstance(stats, Mapping):
        raise ValueError(f"stats: expected a dict of arrays, got {type(stats).__name__}")
    missing = [k for k in (*STAT_KEYS, "n_valid") if k not in stats]
    if missing:
        raise ValueError(f"stats: missing keys {missing}")
    cols = {}
    q = None
    for k in STAT_KEYS:
        a = _array(f"stats[{k!r}]", stats[k], 2)
        if q is None:
            q = a.shape[1]
        _expect_shape(f"stats[{k!r}]", a, (nt, q))
        cols[k] = a.ravel()
    names = _check_quantities(quantities, q)
    nv = np.asarray(stats["n_valid"])
    try:
        nv = np.broadcast_to(nv if nv.ndim != 1 else nv[:, None], (nt, q))
    except ValueError:
        raise ValueError(
            f"stats['n_valid']: expected a scalar, ({nt},) or ({nt}, {q}), got {nv.shape}"
        ) from None
    cell = _check_cell(cell)

    df = pd.DataFrame(
        {
            "t_s": np.repeat(t, q),
            "quantity": np.tile(np.asarray(names, dtype=object), nt),
            **cols,
            "n_valid": _int_array("stats['n_valid']", nv, (nt, q)).ravel(),
        }
    )
    if nees is not None:
        if not isinstance(nees, Mapping):
            raise ValueError(f"nees: expected a dict, got {type(nees).__name__}")
        missing = [k for k in ("mean", "lo", "hi", "dof") if k not in nees]
        if missing:
            raise ValueError(f"nees: missing keys {missing}")
        m = _array("nees['mean']", nees["mean"], 1)
        _expect_shape("nees['mean']", m, (nt,))
        lo = _per_time("nees['lo']", nees["lo"], nt)
        hi = _per_time("nees['hi']", nees["hi"], nt)
        dof = _int_array("nees['dof']", _per_time("nees['dof']", nees["dof"], nt), (nt,))
        df["nees_mean"] = np.repeat(m, q)
        df["nees_lo"] = np.repeat(lo, q)
        df["nees_hi"] = np.repeat(hi, q)
        df["nees_dof"] = np.repeat(dof, q)
    return _add_cell_columns(df, cell)


# --------------------------------------------------------------------------------------
# Statistics
# --------------------------------------------------------------------------------------


def ensemble_stats(errors, sigmas, valid=None, *, chunk_elems: int = 1 << 24) -> dict:
    """Ensemble statistics over the valid realisations (NumPy reference implementation).

    ``errors``, ``sigmas``: (N, T, Q) estimation errors and filter σ; ``valid``: (N,) bool,
    False for diverged realisations, which are left out entirely. NaN entries of valid
    realisations are skipped per element. Returns (T, Q) arrays ``mean``, ``std`` (population,
    ddof=0, so ``rms² = mean² + std²``), ``rms``, ``q05``, ``q50``, ``q95`` (quantiles of the
    signed error, linear interpolation), ``sigma`` (RMS of the filter σ) and ``n_valid``
    (number of finite errors counted, int). Elements with no data are NaN (n_valid 0).
    Work is done in slices of the time axis of at most ``chunk_elems`` elements.
    """
    err = _array("errors", errors, 3)
    n, nt, q = err.shape
    sig = _array("sigmas", sigmas, 3)
    _expect_shape("sigmas", sig, (n, nt, q))
    if valid is None:
        valid = np.ones(n, dtype=bool)
    v = np.asarray(valid)
    if v.dtype.kind != "b":
        raise ValueError(f"valid: expected booleans, got dtype {v.dtype}")
    _expect_shape("valid", v, (n,))

    out = {k: np.full((nt, q), np.nan) for k in STAT_KEYS}
    out["n_valid"] = np.zeros((nt, q), dtype=np.int64)
    idx = np.flatnonzero(v)
    if idx.size == 0 or nt == 0 or q == 0:
        return out
    step = max(1, int(chunk_elems) // max(1, idx.size * q))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN slices -> NaN
        for t0 in range(0, nt, step):
            sl = slice(t0, min(nt, t0 + step))
            e = err[idx, sl, :]
            s = sig[idx, sl, :]
            out["n_valid"][sl] = np.sum(np.isfinite(e), axis=0)
            out["mean"][sl] = np.nanmean(e, axis=0)
            out["std"][sl] = np.nanstd(e, axis=0)
            out["rms"][sl] = np.sqrt(np.nanmean(e * e, axis=0))
            qs = np.nanquantile(e, [0.05, 0.5, 0.95], axis=0)
            out["q05"][sl], out["q50"][sl], out["q95"][sl] = qs
            out["sigma"][sl] = np.sqrt(np.nanmean(s * s, axis=0))
    return out


def nees_bounds(n_realisations, dof, alpha: float = 0.05):
    """Two-sided (1 − α) χ² interval of the *mean* NEES over N realisations.

    With N independent NEES values each χ²(dof), N·mean is χ²(N·dof), so the bounds are
    ``chi2.ppf(α/2, N·dof)/N`` and ``chi2.ppf(1 − α/2, N·dof)/N``. ``n_realisations`` may be an
    array (e.g. the per-time count of valid realisations); the bounds then have its shape.
    N = 0 gives NaN bounds. Example: N=1, dof=2 → (0.0506, 7.378).
    """
    from scipy.stats import chi2

    n = np.asarray(n_realisations)
    if n.dtype.kind not in "iuf" or np.any(n < 0) or np.any(n != np.round(n)):
        raise ValueError(f"n_realisations: expected integers >= 0, got {n_realisations!r}")
    if not (isinstance(dof, (int, np.integer)) and dof >= 1):
        raise ValueError(f"dof: expected an integer >= 1, got {dof!r}")
    if not (0.0 < float(alpha) < 1.0):
        raise ValueError(f"alpha: expected 0 < alpha < 1, got {alpha!r}")
    n = n.astype(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        safe = np.where(n > 0, n, np.nan)
        lo = chi2.ppf(alpha / 2, safe * dof) / safe
        hi = chi2.ppf(1 - alpha / 2, safe * dof) / safe
    if lo.ndim == 0:
        return float(lo), float(hi)
    return lo, hi


def nees_summary(nees, valid=None, dof: int = 1, alpha: float = 0.05) -> dict:
    """Mean NEES over the valid realisations with its χ² bounds, ready for ``timeseries_table``.

    ``nees``: (N, T) per-realisation NEES; ``valid``: (N,) bool. NaN entries are skipped; the
    bounds use the per-time count of realisations averaged. Returns ``mean, lo, hi`` (T,),
    ``dof`` and ``n`` (T,).
    """
    x = _array("nees", nees, 2)
    n, nt = x.shape
    v = np.ones(n, dtype=bool) if valid is None else np.asarray(valid)
    if v.dtype.kind != "b":
        raise ValueError(f"valid: expected booleans, got dtype {v.dtype}")
    _expect_shape("valid", v, (n,))
    x = x[v]
    cnt = np.sum(np.isfinite(x), axis=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        mean = np.nanmean(x, axis=0) if x.shape[0] else np.full(nt, np.nan)
    lo, hi = nees_bounds(cnt, dof, alpha)
    return {"mean": mean, "lo": np.asarray(lo), "hi": np.asarray(hi), "dof": int(dof), "n": cnt}


def convergence_time(t_s, error, threshold) -> np.ndarray:
    """First stored time after which |error| stays below ``threshold`` until the end.

    ``t_s``: (T,) increasing times; ``error``: (N, T, Q); ``threshold``: (Q,) or a scalar.
    Returns (N, Q) times in the units of ``t_s``; NaN where the last stored sample is not
    below threshold (never converged). A NaN error counts as not below threshold; a NaN
    threshold marks a quantity whose convergence is not assessed (all NaN).
    """
    t = _array("t_s", t_s, 1)
    err = _array("error", error, 3)
    n, nt, q = err.shape
    _expect_shape("t_s", t, (nt,))
    if nt > 1 and not np.all(np.diff(t) > 0):
        raise ValueError("t_s: times must be strictly increasing")
    thr = np.asarray(threshold, dtype=float)
    if thr.ndim == 0:
        thr = np.full(q, thr)
    _expect_shape("threshold", thr, (q,))
    if np.any(thr < 0):
        raise ValueError("threshold: expected values >= 0 (or NaN: not assessed)")
    with np.errstate(invalid="ignore"):
        below = np.abs(err) < thr  # NaN error or NaN threshold -> False
    # stays[:, k, :] is True iff below for every j >= k: a suffix of True along time.
    stays = np.flip(np.logical_and.accumulate(np.flip(below, axis=1), axis=1), axis=1)
    count = stays.sum(axis=1)  # length of the trailing run
    first = nt - count
    out = np.full((n, q), np.nan)
    ok = count > 0
    out[ok] = t[first[ok]]
    return out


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


class StreamingSummary:
    """The run's statistics built chunk by chunk, so memory does not grow with duration.

    Feed each chunk of stored times with :meth:`add`; :meth:`finish` returns what the tables
    need: ``t_s``, ``stats`` (as :func:`ensemble_stats`), ``nees`` (as :func:`nees_summary`),
    per-realisation ``final_error``, ``final_sigma``, ``convergence_time_s`` (as
    :func:`convergence_time`) and ``diverged``. Only (N, Q) running state and the per-time
    (T, Q) statistics are kept.

    A realisation counts in a chunk's statistics unless it has diverged by the end of that
    chunk (diverged = the filter's sticky flag or a non-finite error so far); the full-history
    path instead leaves a realisation that diverges at any time out of every time. Without
    divergence both give the same numbers (``tests/test_results.py``).
    """

    def __init__(self, n: int, quantities: Sequence[str], dof: int, threshold):
        self.quantities = list(quantities)
        q = len(self.quantities)
        self.dof = int(dof)
        thr = np.asarray(threshold, dtype=float)
        self.threshold = np.full(q, thr) if thr.ndim == 0 else thr
        _expect_shape("threshold", self.threshold, (q,))
        self.diverged = np.zeros(n, dtype=bool)
        self.last_bad = np.full((n, q), -1, dtype=np.int64)  # last stored index not below
        self.final_error = np.full((n, q), np.nan)
        self.final_sigma = np.full((n, q), np.nan)
        self.t, self.stats, self.nees = [], [], []
        self.n_t = 0

    def add(self, t_s, errors, sigmas, nees, diverged) -> None:
        """One chunk: ``t_s`` (T,), ``errors``/``sigmas`` (N, T, Q), ``nees`` (N, T),
        ``diverged`` (N, T) bool, the filter's flag at each stored time."""
        err = _array("errors", errors, 3)
        self.diverged |= np.asarray(diverged)[:, -1] | ~np.all(np.isfinite(err), axis=(1, 2))
        valid = ~self.diverged
        self.stats.append(ensemble_stats(err, sigmas, valid))
        self.nees.append(nees_summary(nees, valid, self.dof))
        with np.errstate(invalid="ignore"):
            bad = ~(np.abs(err) < self.threshold)  # NaN error or threshold: not below
        nt = err.shape[1]
        last = nt - 1 - np.argmax(bad[:, ::-1, :], axis=1)
        self.last_bad = np.where(bad.any(axis=1), self.n_t + last, self.last_bad)
        self.final_error, self.final_sigma = err[:, -1], np.asarray(sigmas)[:, -1]
        self.t.append(np.asarray(t_s, dtype=float))
        self.n_t += nt

    def finish(self) -> dict:
        t = np.concatenate(self.t)
        stats = {k: np.concatenate([s[k] for s in self.stats]) for k in self.stats[0]}
        nees = {k: np.concatenate([np.atleast_1d(s[k]) for s in self.nees])
                for k in ("mean", "lo", "hi", "n")}
        nees["dof"] = self.dof
        first = self.last_bad + 1
        conv = np.full(first.shape, np.nan)
        ok = first < self.n_t
        conv[ok] = t[first[ok]]
        return {"t_s": t, "stats": stats, "nees": nees, "final_error": self.final_error,
                "final_sigma": self.final_sigma, "convergence_time_s": conv,
                "diverged": self.diverged.copy()}
