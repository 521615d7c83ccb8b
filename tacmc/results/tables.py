"""Tidy tables of one run (docs/guide.md, "Output tables"): quantity names, column sets,
the realisations and timeseries tables built from the engine's NumPy arrays (SI units: rad, m/s, s).

* **realisations** — one row per realisation × estimated quantity: final error, final filter
  σ, convergence time (NaN = never), diverged flag, seed, plus one column per config key of
  the cell (scenario, matching, filter, every swept key, ...).
* **timeseries** — one row per stored (decimated) time × quantity: ensemble mean, std, RMS,
  5/50/95 % quantiles of the signed error, the filter σ (RMS over realisations), the number of
  realisations counted, and optionally the mean NEES with its χ² 95 % bounds.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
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


