"""Analysis of finished runs: load the Parquet tables, compare cells, plot envelopes, report.

``python -m tacmc.report RUN_OR_MULTIRUN_DIR [...] [--out DIR] [--by KEY,KEY] [--unit arcmin]``
reads every complete run (a directory whose ``manifest.json`` validates, see
:func:`tacmc.results.is_complete`) found at or below the given paths — a single run
directory, a Hydra multirun directory, or several — and writes into ``--out``
``report.html`` (one self-contained page: a comparison table with one row per cell and its
verdict, small-multiple plots, the long tables) and ``report.md`` (the same tables, the
plots as PNG files beside it). Times that never came (a convergence, a settling) print as
``never``.

Display units (values are SI in the tables): angles (quantities whose group starts with
``phi``, ``mu`` or ``theta``, except ``theta_dot``) in arcmin by default, ``theta_dot`` in
arcsec/s, ``dv`` in m/s, times in s.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import io
import json
import math
import os
import sys
import warnings
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pandas as pd

from tacmc import results as R
from tacmc.report import paper
from tacmc.report.honesty import (
    NEES_T_MIN_S,
    VERDICT_GROUPS,
    VERDICT_RULE,
    cell_settling,
    honesty_verdict,
)
from tacmc.results.storage import _as_list, find_runs  # noqa: F401  (tacmc.report.find_runs)
from tacmc.units import ARCMIN, ARCSEC, DEG, MRAD

ANGLE_UNITS = {"arcmin": ARCMIN, "arcsec": ARCSEC, "deg": DEG, "mrad": MRAD, "rad": 1.0}
RATE_UNITS = {
    "arcsec/s": ARCSEC,
    "arcmin/s": ARCMIN,
    "deg/s": DEG,
    "deg/h": DEG / 3600.0,
    "mrad/s": MRAD,
    "rad/s": 1.0,
}
COMPARISON_COLUMNS = (
    "quantity",
    "unit",
    "rms",
    "median_abs",
    "p95_abs",
    "sigma_rms",
    "conv_median_s",
    "n_converged",
    "diverged",
    "n",
)
REPORT_FILE = "report.md"
HTML_FILE = "report.html"
NEVER = "never"
# time columns in which inf / NaN means "did not happen": printed as NEVER
TIME_COLUMNS = ("conv_median_s", "settling_s")


# --------------------------------------------------------------------------------------
# Units
# --------------------------------------------------------------------------------------


def display_unit(quantity: str, unit: str = "arcmin", rate_unit: str = "arcsec/s") -> tuple:
    """``(label, factor)`` for showing an SI value of ``quantity``: shown = SI / factor."""
    if unit not in ANGLE_UNITS:
        raise ValueError(f"unit: {unit!r} is not one of {sorted(ANGLE_UNITS)}")
    if rate_unit not in RATE_UNITS:
        raise ValueError(f"rate_unit: {rate_unit!r} is not one of {sorted(RATE_UNITS)}")
    g = R.quantity_group(quantity)
    if g.startswith("theta_dot"):
        return rate_unit, RATE_UNITS[rate_unit]
    if g.startswith(("phi", "mu", "theta")):
        return unit, ANGLE_UNITS[unit]
    if g.startswith("dv"):
        return "m/s", 1.0
    return "SI", 1.0


# --------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------


def _load_runs(runs: Sequence[Path]) -> tuple:
    reals, tss = [], []
    for d in runs:
        real = pd.read_parquet(d / R.REALISATIONS_FILE)
        ts = pd.read_parquet(d / R.TIMESERIES_FILE)
        real["run_dir"] = str(d)
        ts["run_dir"] = str(d)
        reals.append(real)
        tss.append(ts)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # all-NA columns in concat
        return pd.concat(reals, ignore_index=True), pd.concat(tss, ignore_index=True)


class _Collected(NamedTuple):
    real: pd.DataFrame
    ts: pd.DataFrame
    runs: list  # run keys (the ``run_dir`` values), in order
    provenance: dict  # run key -> provenance dict
    labels: dict  # run key -> label for the report, or None (label relative to the root)
    # folders left out, (folder, why): incomplete runs (no manifest, or one that does not
    # match its files), and complete cells below a sweep folder that its latest sweep's record
    # (sweep.json) does not list — those of an earlier sweep into the same folder
    left_out: tuple = ()


def _collect(paths, verify: bool = True) -> _Collected:
    """Runs (directories with a manifest, found at or below the paths) and gathered sweep
    datasets (:mod:`tacmc.gather`) given among ``paths``; a cell found both ways counts once."""
    from tacmc.results import dataset as gather

    paths = _as_list(paths)
    if not paths:
        raise ValueError("paths: no run, multirun or dataset directory given")
    datasets = [p for p in paths if gather.is_dataset(p)]
    others = [p for p in paths if not gather.is_dataset(p)]
    runs, left_out = R.scan_runs(others, verify=verify) if others else ([], [])
    for p in others:  # a sweep folder: only the cells of its latest sweep
        latest = gather.read_sweep_cells(p)
        if latest is None:
            continue
        latest, root = set(latest), Path(p).resolve()
        stale = [d for d in runs if root in d.resolve().parents and d.resolve() not in latest]
        left_out += [(d, f"a cell of an earlier sweep into {p}: its sweep.json (the latest "
                         "sweep's record) does not list it") for d in stale]
        runs = [d for d in runs if d not in stale]
    reals, tss = [], []
    if runs:
        real, ts = _load_runs(runs)
        reals.append(real)
        tss.append(ts)
    keys = [str(d) for d in runs]
    provs = {str(d): R.read_provenance(d / R.REALISATIONS_FILE) for d in runs}
    labels = {str(d): None for d in runs}
    seen = {d.resolve() for d in runs}
    for p in datasets:
        m = gather.read_manifest(p)
        base = p.resolve().parent
        real = gather.read_dataset(p, "realisations")
        ts = gather.read_dataset(p, "timeseries")
        keep = []
        for c in m["cells"]:
            key = str(base / c["run_dir"])
            if Path(key).resolve() in seen:
                continue
            seen.add(Path(key).resolve())
            keep.append(c["run_dir"])
            keys.append(key)
            provs[key] = c["provenance"]
            labels[key] = f"{p.name}/{c['run_dir']}"
        for df, out in ((real, reals), (ts, tss)):
            df = df.loc[df["run_dir"].isin(keep)].reset_index(drop=True)
            df["run_dir"] = [str(base / r) for r in df["run_dir"]]
            out.append(df)
    if not keys:
        more = (f" ({len(left_out)} complete cell(s) of an earlier sweep left out: "
                f"{left_out_line(left_out)})" if left_out else "")
        raise ValueError(f"no complete run found in {[str(p) for p in paths]}{more}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # all-NA columns in concat
        real = pd.concat(reals, ignore_index=True)
        ts = pd.concat(tss, ignore_index=True)
    return _Collected(real, ts, keys, provs, labels, tuple(left_out))


def left_out_line(left_out) -> str:
    """One line naming the folders :func:`_collect` left out, grouped by why."""
    by_why: dict = {}
    for d, why in left_out:
        by_why.setdefault(why, []).append(str(d))
    return "; ".join(f"{len(c)} folder(s), {why}: {', '.join(c[:10])}"
                     + (" ..." if len(c) > 10 else "") for why, c in by_why.items())


def load(paths, verify: bool = True) -> tuple:
    """``(realisations_df, timeseries_df)`` of every complete run found at or below ``paths``
    and of every gathered dataset among them, concatenated; each table keeps its cell
    (config) columns and gains ``run_dir``."""
    c = _collect(paths, verify=verify)
    if c.left_out:
        warnings.warn(f"tacmc.report.load: left out {left_out_line(c.left_out)}",
                      stacklevel=2)
    return c.real, c.ts


def cell_columns(df: pd.DataFrame) -> list:
    """The config (cell) columns of a realisations or timeseries table."""
    return [c for c in df.columns if c not in R.RESERVED_COLUMNS]


def varying_columns(df: pd.DataFrame) -> list:
    """Cell columns whose value differs between rows (the swept keys)."""
    return [c for c in cell_columns(df) if df[c].nunique(dropna=False) > 1]


# --------------------------------------------------------------------------------------
# Comparison table
# --------------------------------------------------------------------------------------


def _check_by(df: pd.DataFrame, by, name: str) -> list:
    if by is None:
        return []
    if isinstance(by, str):
        by = [by]
    by = list(by)
    missing = [c for c in by if c not in df.columns]
    if missing:
        raise ValueError(f"by: columns {missing} not in {name} (cell columns: {cell_columns(df)})")
    return by


def _groups(df: pd.DataFrame, keys: list) -> Iterable:
    if not keys:
        yield (), df
        return
    for k, g in df.groupby(keys, sort=False, dropna=False):
        yield (k if isinstance(k, tuple) else (k,)), g


def _sorted_rows(rows: list, n_keys: int) -> list:
    try:
        return sorted(rows, key=lambda r: tuple(r[:n_keys]))
    except TypeError:  # mixed types / NaN in a key: keep the order of appearance
        return rows


def comparison_table(
    realisations_df: pd.DataFrame,
    by: Sequence[str] | None,
    unit: str = "arcmin",
    rate_unit: str = "arcsec/s",
) -> pd.DataFrame:
    """Per cell (``by`` columns) and quantity: statistics of the final errors.

    Columns: ``by...``, ``quantity``, ``unit``, ``rms`` (final-error RMS), ``median_abs``,
    ``p95_abs`` (median and 95th percentile of |final error|), ``sigma_rms`` (RMS of the final
    filter σ), ``conv_median_s`` (median convergence time; a realisation that never converged
    counts as +inf, so inf — printed ``never`` — means more than half never did),
    ``n_converged``, ``diverged`` (count) and ``n`` (all realisations). Diverged realisations
    are excluded from every statistic but counted. Values in display units (see
    :func:`display_unit`).
    """
    df = realisations_df
    need = [c for c in R.REALISATION_COLUMNS if c not in df.columns]
    if need:
        raise ValueError(f"realisations_df: missing columns {need}")
    by = _check_by(df, by, "realisations_df")
    q_order = {q: i for i, q in enumerate(pd.unique(df["quantity"]))}
    rows = []
    for cell, gc in _groups(df, by):
        for q, g in gc.groupby("quantity", sort=False):
            label, factor = display_unit(q, unit, rate_unit)
            div = g["diverged"].to_numpy(dtype=bool)
            use = g.loc[~div]
            e = use["final_error"].to_numpy(dtype=float)
            e = np.abs(e[np.isfinite(e)]) / factor
            s = use["final_sigma"].to_numpy(dtype=float)
            s = s[np.isfinite(s)] / factor
            c = use["convergence_time_s"].to_numpy(dtype=float)
            c = np.where(np.isnan(c), np.inf, c)
            rows.append(
                [
                    *cell,
                    q_order[q],
                    q,
                    label,
                    float(np.sqrt(np.mean(e**2))) if e.size else math.nan,
                    float(np.median(e)) if e.size else math.nan,
                    float(np.quantile(e, 0.95)) if e.size else math.nan,
                    float(np.sqrt(np.mean(s**2))) if s.size else math.nan,
                    float(np.median(c)) if c.size else math.nan,
                    int(np.isfinite(c).sum()),
                    int(div.sum()),
                    int(len(g)),
                ]
            )
    rows = _sorted_rows(rows, len(by) + 1)
    out = pd.DataFrame(rows, columns=[*by, "_order", *COMPARISON_COLUMNS])
    return out.drop(columns="_order").reset_index(drop=True)


def diverged_table(realisations_df: pd.DataFrame, by: Sequence[str] | None = None,
                   max_listed: int = 50) -> pd.DataFrame:
    """The realisations flagged ``diverged`` (non-finite estimate, covariance no longer
    positive definite), per run: ``by...``, ``run_dir``, ``diverged`` (count), ``n``
    (realisations in the run) and ``realisations`` (their indices, the first ``max_listed``).
    Empty when none diverged."""
    df = realisations_df
    by = _check_by(df, by, "realisations_df")
    run_col = "run_dir" if "run_dir" in df.columns else None
    keys = by + ([run_col] if run_col and run_col not in by else [])
    rows = []
    for key, g in _groups(df, keys):
        per = g.drop_duplicates("realisation")
        div = np.sort(per.loc[per["diverged"].to_numpy(dtype=bool), "realisation"].to_numpy())
        if not div.size:
            continue
        listed = ", ".join(str(int(i)) for i in div[:max_listed])
        if div.size > max_listed:
            listed += f", ... ({div.size - max_listed} more)"
        rows.append([*key, int(div.size), int(len(per)), listed])
    return pd.DataFrame(rows, columns=[*keys, "diverged", "n", "realisations"])


def _fmt(v, floatfmt: str) -> str:
    from tacmc.report.html import fmt_value

    return fmt_value(v, lambda x: format(x, floatfmt))


def _escape(s: str) -> str:
    return s.replace("\\", "\\\\").replace("|", "\\|").replace("\r", " ").replace("\n", " ")


def fmt_time(v, floatfmt: str = ".4g") -> str:
    """A time in s as text: ``"never"`` for inf or NaN (a convergence or settling that did not
    happen), else ``floatfmt``."""
    try:
        x = float(v)
    except (TypeError, ValueError):
        return _fmt(v, floatfmt)
    return NEVER if not math.isfinite(x) else _fmt(x, floatfmt)


def to_markdown(df: pd.DataFrame, floatfmt: str = ".4g", never: Sequence[str] = TIME_COLUMNS
                ) -> str:
    """GitHub-flavoured Markdown table of ``df`` (no index): numeric columns right-aligned,
    floats with ``floatfmt``, NaN/None as empty cells, ``|`` escaped. In the columns named in
    ``never`` (times of convergence or settling) inf and NaN print as ``never``."""
    cols = [str(c) for c in df.columns]
    numeric = [
        pd.api.types.is_numeric_dtype(df[c]) and not pd.api.types.is_bool_dtype(df[c])
        for c in df.columns
    ]
    as_time = [c in set(never) for c in df.columns]
    lines = [
        "| " + " | ".join(_escape(c) for c in cols) + " |",
        "|" + "|".join("---:" if n else ":---" for n in numeric) + "|",
    ]
    for row in df.itertuples(index=False, name=None):
        cells = [fmt_time(v, floatfmt) if t else _fmt(v, floatfmt)
                 for v, t in zip(row, as_time, strict=True)]
        lines.append("| " + " | ".join(_escape(c) for c in cells) + " |")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------
# Plots
# --------------------------------------------------------------------------------------


def _cell_label(by: list, key: tuple) -> str:
    if not by:
        return "all"
    return ", ".join(f"{k}={_fmt(v, '.4g')}" for k, v in zip(by, key, strict=True))


def _cell_units(df: pd.DataFrame, by: list) -> list:
    """``[(key, label, rows)]`` per cell, sorted by key; a cell spread over several runs is
    split per run (its key then ends with the ``run_dir``) so that one line never zigzags
    between runs and one row of a table never mixes them."""
    keys = list(by)
    if "run_dir" in df.columns:
        per_cell = [g["run_dir"].nunique() for _, g in _groups(df, keys)]
        if per_cell and max(per_cell) > 1:
            keys = keys + ["run_dir"]
    out = []
    for key, g in _groups(df, keys):
        label = _cell_label(by, key[: len(by)])
        if len(keys) > len(by):
            label += f" [{Path(str(key[-1])).name}]"
        out.append((key, label, g))
    try:
        out.sort(key=lambda x: x[0])
    except TypeError:
        pass
    return out


def _plot_cells(df: pd.DataFrame, by: list) -> list:
    """``[(label, rows)]`` per cell (see :func:`_cell_units`)."""
    return [(label, g) for _, label, g in _cell_units(df, by)]


def _save_png(fig, path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    with R._atomic_file(path) as f:
        f.write(buf.getvalue())
    return path


def plot_envelopes(
    timeseries_df: pd.DataFrame,
    out_dir,
    by: Sequence[str] | None,
    quantities: Sequence[str] | None = None,
    unit: str = "arcmin",
    rate_unit: str = "arcsec/s",
) -> list:
    """One PNG per quantity group (``envelope_<group>.png``), one subplot per axis: the RMS
    error vs time (solid), the filter σ envelope ±σ (dashed) and the q05–q95 band (shaded) of
    every cell (``by`` columns), one colour per cell. If the table has NEES columns, also
    ``nees.png`` (mean NEES with its χ² bounds per cell). Returns the paths written.

    Uses matplotlib's Agg canvas directly (no pyplot, no global backend switch).
    """
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    df = timeseries_df
    need = [c for c in R.TIMESERIES_COLUMNS if c not in df.columns]
    if need:
        raise ValueError(f"timeseries_df: missing columns {need}")
    by = _check_by(df, by, "timeseries_df")
    all_q = list(pd.unique(df["quantity"]))
    if quantities is None:
        quantities = all_q
    else:
        quantities = [quantities] if isinstance(quantities, str) else list(quantities)
        unknown = [q for q in quantities if q not in all_q]
        if unknown:
            raise ValueError(f"quantities: {unknown} not in the timeseries table")
    groups: dict[str, list] = {}
    for q in quantities:
        groups.setdefault(R.quantity_group(q), []).append(q)
    out_dir = Path(out_dir)
    cells = _plot_cells(df[df["quantity"].isin(quantities)], by)
    colours = [f"C{i % 10}" for i in range(len(cells))]
    style_handles = [
        Line2D([], [], color="k", lw=1.5, label="RMS error"),
        Line2D([], [], color="k", lw=1.0, ls="--", label="±σ (filter)"),
        Patch(facecolor="k", alpha=0.15, label="q05–q95"),
    ]
    paths = []
    for group, qs in groups.items():
        fig = Figure(figsize=(8.0, 2.6 * len(qs) + 0.8), layout="constrained")
        axes = fig.subplots(len(qs), 1, sharex=True, squeeze=False)[:, 0]
        for ax, q in zip(axes, qs, strict=True):
            label, factor = display_unit(q, unit, rate_unit)
            for (clabel, g), colour in zip(cells, colours, strict=True):
                r = g[g["quantity"] == q].sort_values("t_s")
                if r.empty:
                    continue
                t = r["t_s"].to_numpy(dtype=float)
                ax.fill_between(
                    t,
                    r["q05"].to_numpy(dtype=float) / factor,
                    r["q95"].to_numpy(dtype=float) / factor,
                    color=colour,
                    alpha=0.15,
                    lw=0,
                )
                ax.plot(
                    t, r["rms"].to_numpy(dtype=float) / factor, color=colour, lw=1.5, label=clabel
                )
                sig = r["sigma"].to_numpy(dtype=float) / factor
                ax.plot(t, sig, color=colour, lw=1.0, ls="--")
                ax.plot(t, -sig, color=colour, lw=1.0, ls="--")
            ax.axhline(0.0, color="0.6", lw=0.5)
            ax.set_ylabel(f"{q} [{label}]")
            ax.grid(True, alpha=0.3)
        axes[-1].set_xlabel("t [s]")
        handles, labels = axes[0].get_legend_handles_labels()
        axes[0].legend(
            handles + style_handles,
            labels + [h.get_label() for h in style_handles],
            fontsize="small",
            loc="upper right",
        )
        fig.suptitle(f"{group}: RMS error, ±σ and q05–q95 band")
        paths.append(_save_png(fig, out_dir / f"envelope_{group}.png"))

    if "nees_mean" in df.columns and df["nees_mean"].notna().any():
        fig = Figure(figsize=(8.0, 3.6), layout="constrained")
        ax = fig.subplots()
        for (clabel, g), colour in zip(cells, colours, strict=True):
            first_q = g["quantity"].iloc[0]
            r = g[g["quantity"] == first_q].sort_values("t_s")
            if r["nees_mean"].isna().all():
                continue
            t = r["t_s"].to_numpy(dtype=float)
            dof = r["nees_dof"].dropna()
            dof_s = f", dof={int(dof.iloc[0])}" if len(dof) else ""
            ax.plot(
                t, r["nees_mean"].to_numpy(dtype=float), color=colour, lw=1.5, label=clabel + dof_s
            )
            ax.plot(t, r["nees_lo"].to_numpy(dtype=float), color=colour, lw=0.8, ls=":")
            ax.plot(t, r["nees_hi"].to_numpy(dtype=float), color=colour, lw=0.8, ls=":")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("mean NEES [-]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="small", loc="upper right")
        fig.suptitle("Mean NEES with χ² 95 % bounds (dotted)")
        paths.append(_save_png(fig, out_dir / "nees.png"))
    return paths


GROUP_SYMBOLS = {"mu": "μ", "theta": "θ", "phi": "φ", "dv": "δv", "theta_dot": "dθ/dt"}
AXIS_COLOURS = {"x": "C0", "y": "C1", "z": "C2"}
LOG_SPAN = 10.0  # a figure's values spanning more than this factor get a log axis


def _grid(n: int) -> tuple:
    """``(rows, cols)`` of the small multiples for ``n`` cells."""
    cols = 1 if n == 1 else 2 if n in (2, 4) else 3 if n <= 9 else 4
    return -(-n // cols), cols


def _spans_decades(values) -> bool:
    v = np.concatenate([np.ravel(np.asarray(x, dtype=float)) for x in values] or [np.empty(0)])
    v = v[np.isfinite(v) & (v > 0)]
    return bool(v.size) and v.max() / v.min() > LOG_SPAN


def _log_axis(axes) -> None:
    """Log value axis shared by ``axes``, ticks as plain numbers (0.3, 2, 100); which minor
    ticks get a label is matplotlib's choice (none when the axis spans many decades)."""
    from matplotlib.ticker import LogFormatter

    class Plain(LogFormatter):
        def __call__(self, x, pos=None):
            return f"{x:g}" if super().__call__(x, pos) else ""

    axes[0].set_yscale("log")
    axes[0].yaxis.set_major_formatter(Plain(labelOnlyBase=False))
    axes[0].yaxis.set_minor_formatter(Plain(labelOnlyBase=False))
    for ax in axes:
        ax.grid(True, which="minor", alpha=0.12)


def _small_multiples(n: int, panel=(4.2, 2.7)):
    from matplotlib.figure import Figure

    rows, cols = _grid(n)
    fig = Figure(figsize=(panel[0] * cols + 0.4, panel[1] * rows + 1.1), layout="constrained")
    axes = fig.subplots(rows, cols, sharex=True, sharey=True, squeeze=False).ravel()
    for ax in axes[n:]:
        ax.set_visible(False)
    return fig, axes[:n], cols


def _label_outer(axes, cols: int, n: int, xlabel: str, ylabel: str) -> None:
    for i, ax in enumerate(axes):
        if i % cols == 0:
            ax.set_ylabel(ylabel)
        # the bottom panel of each column carries the time axis (the last row may be short)
        if i + cols >= n:
            ax.set_xlabel(xlabel)
            ax.tick_params(labelbottom=True)


def _panel_title(ax, label: str) -> None:
    import textwrap

    ax.set_title(textwrap.fill(label, 46), fontsize=9)


def plot_cells(
    timeseries_df: pd.DataFrame,
    out_dir,
    by: Sequence[str] | None,
    groups: Sequence[str] | None = None,
    unit: str = "arcmin",
    rate_unit: str = "arcsec/s",
    nees_t_min: float = NEES_T_MIN_S,
) -> list:
    """Small multiples, one panel per cell (``by`` columns) on shared axes: for each quantity
    group (μ, θ, φ first, then the others found; ``groups`` picks) ``cells_<group>.png`` with
    the ensemble RMS error (solid) and the filter σ (dashed) of each axis in that axis' colour
    — the RMS is ≥ 0, so of the ±σ envelope its upper half σ is the one to compare it with —
    and, when the table has NEES columns, ``cells_nees.png`` with the mean NEES and its χ²
    95 % band per cell, the time from which the verdict judges it dotted. A figure whose
    positive values span more than a decade has a log value axis; the legend sits below the
    panels, outside the data. Returns the paths written.
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    df = timeseries_df
    need = [c for c in R.TIMESERIES_COLUMNS if c not in df.columns]
    if need:
        raise ValueError(f"timeseries_df: missing columns {need}")
    by = _check_by(df, by, "timeseries_df")
    found = list(dict.fromkeys(R.quantity_group(q) for q in pd.unique(df["quantity"])))
    if groups is None:
        groups = [g for g in VERDICT_GROUPS if g in found] + [
            g for g in found if g not in VERDICT_GROUPS]
    else:
        groups = [groups] if isinstance(groups, str) else list(groups)
        unknown = [g for g in groups if g not in found]
        if unknown:
            raise ValueError(f"groups: {unknown} not in the timeseries table (found {found})")
    out_dir = Path(out_dir)
    cells = _cell_units(df, by)
    n = len(cells)
    paths = []
    for group in groups:
        fig, axes, cols = _small_multiples(n)
        seen, label = [], "SI"
        for ax, (_, clabel, g) in zip(axes, cells, strict=True):
            gq = g[g["quantity"].map(R.quantity_group) == group]
            for q, r in gq.groupby("quantity", sort=False):
                label, factor = display_unit(q, unit, rate_unit)
                r = r.sort_values("t_s")
                t = r["t_s"].to_numpy(dtype=float)
                rms = r["rms"].to_numpy(dtype=float) / factor
                sig = r["sigma"].to_numpy(dtype=float) / factor
                colour = AXIS_COLOURS.get(R.quantity_axis(q), "C3")
                ax.plot(t, rms, color=colour, lw=1.6)
                ax.plot(t, sig, color=colour, lw=1.1, ls="--")
                seen += [rms, sig]
            if gq.empty:
                ax.text(0.5, 0.5, "not estimated", transform=ax.transAxes, ha="center",
                        va="center", color="0.4")
            ax.grid(True, which="major", alpha=0.3)
            _panel_title(ax, clabel)
        if _spans_decades(seen):
            _log_axis(axes)
        else:
            axes[0].set_ylim(bottom=0.0)
        sym = GROUP_SYMBOLS.get(group, group)
        _label_outer(axes, cols, n, "t [s]", f"{sym} [{label}]")
        handles = [Line2D([], [], color=c, lw=1.6, label=f"{sym}$_{a}$")
                   for a, c in AXIS_COLOURS.items()]
        handles += [Line2D([], [], color="k", lw=1.6, label="ensemble RMS error"),
                    Line2D([], [], color="k", lw=1.1, ls="--", label="filter σ (RMS)")]
        fig.legend(handles=handles, loc="outside lower center", ncols=len(handles),
                   fontsize="small", frameon=False)
        fig.suptitle(f"{sym} ({group}): ensemble RMS error and filter σ per axis, one panel "
                     "per cell")
        paths.append(_save_png(fig, out_dir / f"cells_{group}.png"))

    if "nees_mean" in df.columns and df["nees_mean"].notna().any():
        fig, axes, cols = _small_multiples(n)
        seen, dofs = [], set()
        t_max = -math.inf
        for ax, (_, clabel, g) in zip(axes, cells, strict=True):
            r = g.drop_duplicates("t_s").sort_values("t_s")
            t = r["t_s"].to_numpy(dtype=float)
            m = r["nees_mean"].to_numpy(dtype=float)
            lo = r["nees_lo"].to_numpy(dtype=float)
            hi = r["nees_hi"].to_numpy(dtype=float)
            if np.isfinite(m).any():
                ax.fill_between(t, lo, hi, color="C2", alpha=0.22, lw=0)
                ax.plot(t, m, color="k", lw=1.5)
                seen += [m, lo, hi]
                dofs |= set(int(d) for d in r["nees_dof"].dropna())
                t_max = max(t_max, float(np.nanmax(t)))
            else:
                ax.text(0.5, 0.5, "no NEES stored", transform=ax.transAxes, ha="center",
                        va="center", color="0.4")
            ax.grid(True, alpha=0.3)
            _panel_title(ax, clabel)
        if t_max >= nees_t_min:
            for ax in axes:
                ax.axvline(nees_t_min, color="0.35", lw=1.0, ls=":")
        if _spans_decades(seen):
            _log_axis(axes)
        dof_s = f", dof {', '.join(map(str, sorted(dofs)))}" if dofs else ""
        _label_outer(axes, cols, n, "t [s]", "mean NEES [-]")
        handles = [Line2D([], [], color="k", lw=1.5, label=f"mean NEES{dof_s}"),
                   Patch(facecolor="C2", alpha=0.22, label="χ² 95 % band"),
                   Line2D([], [], color="0.35", lw=1.0, ls=":",
                          label=f"verdict judges from {nees_t_min:g} s")]
        fig.legend(handles=handles, loc="outside lower center", ncols=len(handles),
                   fontsize="small", frameon=False)
        fig.suptitle("Mean NEES over the realisations with its χ² 95 % band, one panel per cell")
        paths.append(_save_png(fig, out_dir / "cells_nees.png"))
    return paths


# --------------------------------------------------------------------------------------
# One row per cell: what a user decides with
# --------------------------------------------------------------------------------------


def _verdict_quantities(ts: pd.DataFrame) -> list:
    """The μ, θ, φ axes found in the table, in that order (group-major)."""
    have = set(pd.unique(ts["quantity"]))
    return [q for q in R.quantity_names(VERDICT_GROUPS) if q in have]


def cell_summary(
    realisations_df: pd.DataFrame,
    timeseries_df: pd.DataFrame,
    by: Sequence[str] | None,
    wall_time_s: dict | None = None,
    unit: str = "arcmin",
) -> pd.DataFrame:
    """One row per cell (``by`` columns; a cell spread over several runs gives one row per
    run, with a ``run`` column): the numbers to choose a configuration with.

    Columns: ``by...``, then for each μ, θ, φ axis found ``<q>_rms`` (ensemble RMS error at
    the last stored time) and ``<q>_sigma`` (the filter σ, RMS over realisations, there), in
    ``unit``; ``verdict`` with its ``reason`` (:func:`honesty_verdict`), ``ratio_min`` /
    ``ratio_max`` (of final RMS/σ), ``nees_in_band`` (share of the stored times from 20 s on
    with the mean NEES inside its χ² band), ``diverged`` and ``n`` (realisations),
    ``settling_s`` and ``settling_quantity`` (:func:`cell_settling`: the latest ensemble
    settling time over those axes, NaN = never) and ``wall_time_s`` (summed over the cell's
    runs, from ``wall_time_s``: run_dir -> seconds, e.g. from provenance).
    """
    real, ts = realisations_df, timeseries_df
    by = _check_by(ts, by, "timeseries_df")
    _check_by(real, by, "realisations_df")
    qs = _verdict_quantities(ts)
    real_by_key = dict(_groups(real, by))
    rows = []
    for key, _, g in _cell_units(ts, by):
        row = dict(zip(by, key[: len(by)], strict=True))
        runs = list(pd.unique(g["run_dir"])) if "run_dir" in g.columns else []
        if len(key) > len(by):
            row["run"] = Path(str(key[-1])).name
        if runs and "run_dir" in real.columns:
            rr = real.loc[real["run_dir"].isin(runs)]
        else:
            rr = real_by_key.get(tuple(key[: len(by)]), real.iloc[:0])
        cell = {c: rr[c].iloc[0] for c in cell_columns(rr)} if len(rr) else {}
        published = paper.table1(cell)
        for q in qs:
            _, factor = display_unit(q, unit)
            r = g[g["quantity"] == q]
            last = r.sort_values("t_s").iloc[-1] if len(r) else None
            row[f"{q}_rms"] = math.nan if last is None else float(last["rms"]) / factor
            row[f"{q}_sigma"] = math.nan if last is None else float(last["sigma"]) / factor
            # the paper's one run where the cell is the paper's (arcmin)
            row[f"{q}_paper"] = (published[q] * ARCMIN / factor
                                 if published and q in published else math.nan)
        v = honesty_verdict(g)
        ratios = list(v.ratios.values())
        row["verdict"] = v.verdict
        row["reason"] = v.reason
        row["ratio_min"] = min(ratios) if ratios else math.nan
        row["ratio_max"] = max(ratios) if ratios else math.nan
        row["nees_in_band"] = v.nees_inside
        keys = [c for c in ("run_dir", "realisation") if c in rr.columns]
        per = rr.drop_duplicates(keys) if keys else rr
        row["diverged"] = int(per["diverged"].to_numpy(dtype=bool).sum())
        row["n"] = int(len(per))
        row["settling_s"], row["settling_quantity"] = cell_settling(g)
        walls = [(wall_time_s or {}).get(str(d)) for d in runs]
        walls = [float(w) for w in walls if w is not None and w == w]
        row["wall_time_s"] = sum(walls) if walls else math.nan
        rows.append(row)
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------------------
# Report
# --------------------------------------------------------------------------------------

_PROV_FIELDS = (
    "n_realisations",
    "wall_time_s",
    "backend",
    "device_count",
    "x64",
    "git_rev",
    "tacmc_version",
    "jax_version",
    "created",
)


def _shown(root: Path) -> str:
    """The runs' common directory as the report names it: relative to the working directory
    where it lies inside it (a report names no machine's paths), else its own name."""
    try:
        return root.relative_to(Path.cwd().resolve()).as_posix() or "."
    except ValueError:
        return root.name


def _run_label(run: Path, root: Path | None) -> str:
    if root is not None:
        try:
            rel = run.resolve().relative_to(root)
            return str(rel) if str(rel) != "." else run.name
        except ValueError:
            pass
    return str(run)


def _diverged_lines(real, by, col, runs, root) -> list:
    div = diverged_table(real, by)
    n_all = int(real.drop_duplicates(["run_dir", "realisation"]).shape[0])
    if div.empty:
        return [f"None: all {n_all} realisations kept a finite estimate and a positive definite "
                "covariance.", ""]
    label = {k: col.labels[k] or _run_label(r, root) for k, r in zip(col.runs, runs, strict=True)}
    div.insert(len(by), "run", [label.get(k, k) for k in div.pop("run_dir")])
    return [f"{int(div['diverged'].sum())} of {n_all} realisations diverged (non-finite "
            "estimate or covariance no longer positive definite). They are counted here and in "
            "`diverged` above, and excluded from every statistic, envelope and NEES.", "",
            to_markdown(div)]


def _summary_markdown(summary: pd.DataFrame, by: list, qs: list) -> str:
    """The per-cell table as Markdown: ``rms / σ`` per axis, 3 significant digits."""
    from tacmc.report import html as H

    keys = by + (["run"] if "run" in summary.columns else [])
    out = pd.DataFrame({k: summary[k] for k in keys})
    for q in qs:
        out[f"{q} rms / σ"] = [f"{H.fmt_sig(a)} / {H.fmt_sig(b)}"
                               for a, b in zip(summary[f"{q}_rms"], summary[f"{q}_sigma"],
                                               strict=True)]
    out["verdict"] = summary["verdict"]
    out["diverged"] = [f"{int(d)} / {int(n)}" for d, n in zip(summary["diverged"],
                                                               summary["n"], strict=True)]
    out["settling_s"] = [H.fmt_seconds(v) for v in summary["settling_s"]]
    out["wall_time_s"] = [H.fmt_sig(v) for v in summary["wall_time_s"]]
    return to_markdown(out, never=())


def _short_revs(prov_df: pd.DataFrame) -> pd.DataFrame:
    """``git_rev`` cut to 12 hex digits (keeping ``-dirty``), so the table fits a screen."""
    if "git_rev" not in prov_df.columns:
        return prov_df
    def short(r):
        r = str(r)
        return r[:12] + ("-dirty" if r.endswith("-dirty") else "")
    return prov_df.assign(git_rev=[short(r) for r in prov_df["git_rev"]])


def _cells_caption(group: str, unit: str, rate_unit: str) -> str:
    if group == "nees":
        return ("Mean NEES over the realisations (solid) and its χ² 95 % band (shaded) per "
                "cell; the verdict judges it from the dotted time on.")
    label, _ = display_unit(f"{group}_x", unit, rate_unit)
    return (f"{GROUP_SYMBOLS.get(group, group)} in {label}: ensemble RMS error (solid) and "
            "the filter's σ (dashed, RMS over realisations) of each axis in one colour, one "
            "panel per cell on shared axes. The RMS is never negative, so the σ line is the "
            "upper half of the ±σ envelope; honest filters keep the two together.")


REPORT_MARKER = ".tacmc-report.json"  # says a folder is a report's (what, when, from where)


def check_report_dir(out_dir) -> None:
    """A report writes only into a new or empty folder or a report's own (its marker, or
    nothing but a report's files): never over files of someone else's. ValueError in one
    line naming the folder and a file that is not a report's."""
    out_dir = Path(out_dir)
    if not out_dir.exists():
        return
    if not out_dir.is_dir():
        raise ValueError(f"--out {out_dir}: not a folder")
    if (out_dir / REPORT_MARKER).is_file():
        return
    from tacmc.results.lock import LOCK_FILE, OWNER_FILE

    ours = {REPORT_FILE, HTML_FILE, LOCK_FILE, OWNER_FILE}
    other = sorted(p.name for p in out_dir.iterdir()
                   if p.name not in ours and not (p.is_file() and p.suffix == ".png"))
    if other:
        raise ValueError(f"--out {out_dir}: a folder that is not a tacmc report's (it holds "
                         f"{other[0]}{' and more' if len(other) > 1 else ''}); nothing was "
                         "written: give --out a new folder or a report's")


def write_report(
    paths,
    out_dir,
    by: Sequence[str] | None = None,
    unit: str = "arcmin",
    rate_unit: str = "arcsec/s",
    collected: _Collected | None = None,
) -> Path:
    """Write ``report.md`` and ``report.html`` (with the PNGs they show) into ``out_dir``;
    returns the path of ``report.md``. ``collected``: the runs of ``paths`` as
    :func:`_collect` read them, where the caller has them already.

    The folder must be new, empty or a report's (:func:`check_report_dir`), and is written
    under its lock (:func:`tacmc.results.lock.cell_lock`): a second report into it while one
    is being written is refused (ValueError), touching nothing; the finished folder holds
    :data:`REPORT_MARKER`.
    """
    from tacmc.results.lock import CellBusy, cell_lock

    out_dir = Path(out_dir)
    check_report_dir(out_dir)
    col = collected if collected is not None else _collect(paths)
    if collected is None and col.left_out:  # the caller that read them says it otherwise
        warnings.warn(f"tacmc.report: left out {left_out_line(col.left_out)}", stacklevel=2)
    try:
        with cell_lock(out_dir):
            check_report_dir(out_dir)  # as it is now that it is ours
            # an earlier report's files go first: no figure of it is left beside this one's
            for old in [*out_dir.glob("*.png"), out_dir / REPORT_FILE, out_dir / HTML_FILE,
                        out_dir / REPORT_MARKER]:
                old.unlink(missing_ok=True)
            path = _write_report(paths, out_dir, by, unit, rate_unit, col)
            with R._atomic_file(out_dir / REPORT_MARKER) as f:
                f.write((json.dumps({"kind": "tacmc report", "report": REPORT_FILE,
                                     "paths": [str(p) for p in _as_list(paths)]},
                                    indent=1) + "\n").encode())
            return path
    except CellBusy as e:
        who = e.owner.get("command", "a report that has just started") if e.owner else \
            "a report that has just started"
        raise ValueError(f"--out {out_dir}: another report is being written there ({who}); "
                         "nothing was done: wait for it, or give --out another folder"
                         ) from None


def _write_report(paths, out_dir: Path, by, unit: str, rate_unit: str,
                  col: _Collected) -> Path:
    """:func:`write_report`'s work, under the folder's lock.

    ``report.html`` is one self-contained page (figures embedded, CSS inline, no script):
    first the comparison table, one row per cell (:func:`cell_summary`), then the small
    multiples (:func:`plot_cells`), then the long tables. ``by`` defaults to every config
    column that varies across the runs found.
    """
    from tacmc.report import html as H

    real, ts = col.real, col.ts
    runs = [Path(k) for k in col.runs]
    if by is None:
        by = varying_columns(real)
    by = _check_by(real, by, "realisations")
    out_dir = Path(out_dir)
    table = comparison_table(real, by, unit=unit, rate_unit=rate_unit)
    walls = {k: col.provenance[k].get("wall_time_s") for k in col.runs}
    summary = cell_summary(real, ts, by, wall_time_s=walls, unit=unit)
    qs = _verdict_quantities(ts)
    cell_pngs = plot_cells(ts, out_dir, by, unit=unit, rate_unit=rate_unit)
    pngs = plot_envelopes(ts, out_dir, by, unit=unit, rate_unit=rate_unit)

    # Runs are labelled relative to the common directory of the paths given (e.g. the
    # multirun directory); a path that is itself a run is labelled by its own name.
    try:
        root = Path(os.path.commonpath([p.resolve() for p in _as_list(paths)]))
    except ValueError:
        root = None
    if root is not None and any(r.resolve() == root for r in runs):
        root = root.parent
    prov_rows = []
    for key, run in zip(col.runs, runs, strict=True):
        prov = col.provenance[key]
        first = real.loc[real["run_dir"] == key].iloc[0]
        row = {c: first[c] for c in by}
        row["run"] = col.labels[key] or _run_label(run, root)
        for k in _PROV_FIELDS:
            v = prov.get(k)
            row[k] = "" if v is None else v
        prov_rows.append(row)
    prov_df = pd.DataFrame(prov_rows)
    if "wall_time_s" in prov_df:
        prov_df["wall_time_s"] = pd.to_numeric(prov_df["wall_time_s"], errors="coerce")

    now = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    by_s = ", ".join(f"`{c}`" for c in by) if by else "(nothing varies: one cell)"
    rate_note = f"theta_dot in {rate_unit}"
    where = _shown(root) if root is not None else "."
    cells_note = (
        f"One row per cell. Final ensemble RMS error / filter σ (RMS over realisations) at the "
        f"last stored time, in {unit}; `settling_s`: the latest, over the μ, θ, φ axes, "
        "ensemble settling time (first stored time after which the RMS stays within 10 % of "
        "its final value; never: it did not settle before the end); `wall_time_s`: the "
        "cell's run time (provenance).")
    final_note = (
        f"Units: angles (phi, mu, theta) in {unit}, {rate_note}, dv in m/s, times in s. "
        "Statistics over the non-diverged realisations; `diverged` counts the others and `n` "
        "is all realisations. `rms`: RMS of the final error; `median_abs`, `p95_abs`: median "
        "and 95th percentile of |final error|; `sigma_rms`: RMS of the final filter σ; "
        "`conv_median_s`: median convergence time (never: more than half of the realisations "
        "never converged).")
    lines = [
        "# tacmc Monte Carlo report",
        "",
        f"Generated {now} from {len(runs)} run(s) under `{where}`.",
        "",
        *([f"Left out: {left_out_line(col.left_out)}.", ""] if col.left_out else []),
        f"Cells compared by: {by_s}. The same report as one page: "
        f"[{HTML_FILE}]({HTML_FILE}).",
        "",
        "## Cells",
        "",
        cells_note,
        "",
        _summary_markdown(summary, by, qs),
        f"Verdict — {VERDICT_RULE}",
        "",
        "## Final errors",
        "",
        final_note,
        "",
        to_markdown(table),
        "## Diverged realisations",
        "",
        *_diverged_lines(real, by, col, runs, root),
        "## Runs",
        "",
        to_markdown(prov_df, floatfmt=".4g"),
    ]
    if cell_pngs:
        lines += ["## Cells over time", ""]
        for p in cell_pngs:
            rel = os.path.relpath(p, out_dir).replace(os.sep, "/")
            lines += [f"![{p.stem}]({rel})", ""]
    if pngs:
        lines += ["## Envelopes", ""]
        for p in pngs:
            rel = os.path.relpath(p, out_dir).replace(os.sep, "/")
            lines += [f"![{p.stem}]({rel})", ""]
    # the analysis tables (tacmc.analysis) of runs that have them, beside their results
    from tacmc.report import beside

    beside_md, beside_html = beside.section(
        col.runs, ts, out_dir, lambda k: col.labels[k] or _run_label(Path(k), root),
        to_markdown)
    lines += beside_md
    text = "\n".join(lines).rstrip() + "\n"
    path = out_dir / REPORT_FILE
    with R._atomic_file(path) as f:
        f.write(text.encode("utf-8"))

    # the same report as one self-contained page
    div = diverged_table(real, by)
    if not div.empty:
        label = {k: col.labels[k] or _run_label(r, root)
                 for k, r in zip(col.runs, runs, strict=True)}
        div.insert(len(by), "run", [label.get(k, k) for k in div.pop("run_dir")])
    n_all = int(real.drop_duplicates(["run_dir", "realisation"]).shape[0])
    body = [
        "<h1>tacmc Monte Carlo report</h1>",
        f'<p class="meta">Generated {H.esc(now)} from {len(runs)} run(s) under '
        f"<code>{H.esc(where)}</code>; cells compared by "
        + (", ".join(f"<code>{H.esc(c)}</code>" for c in by) if by
           else "nothing (one cell)") + f"; {n_all} realisations in all.</p>",
        *([f'<p class="meta">Left out: {H.esc(left_out_line(col.left_out))}.</p>']
          if col.left_out else []),
        "<h2>Comparison</h2>",
        f"<p>One row per cell. Per μ, θ, φ axis: the final ensemble RMS error (bold) over the "
        f"filter σ (RMS over realisations) at the last stored time, in {H.esc(unit)}; a cell "
        "is tinted red where RMS/σ &gt; 1.25 and amber where RMS/σ &lt; 0.8. "
        "<i>settling</i>: the latest ensemble settling time over those axes (first stored "
        "time after which the RMS stays within 10 % of its final value; <i>never</i>: it did "
        "not settle before the end), with the axis that set it; <i>wall time</i>: the run "
        "time from provenance.</p>",
        H.comparison(summary, by, qs, unit),
        f'<p class="rule"><b>Verdict.</b> {H.esc(VERDICT_RULE)}</p>',
        "<h2>Over time</h2>",
    ]
    for p in cell_pngs:
        group = p.stem.removeprefix("cells_")
        body.append(H.figure(p.read_bytes(), p.stem,
                             H.esc(_cells_caption(group, unit, rate_unit))))
    body += [
        "<h2>Tables</h2>",
        "<h3>Final errors, every quantity</h3>",
        f"<p>{H.esc(final_note).replace('`', '')}</p>",
        H.table(table, times=TIME_COLUMNS),
        "<h3>Diverged realisations</h3>",
        (H.table(div) if not div.empty else
         f"<p>None: all {n_all} realisations kept a finite estimate and a positive definite "
         "covariance.</p>"),
        "<h3>Runs</h3>",
        H.table(_short_revs(prov_df)),
    ]
    if pngs:
        body.append("<details><summary>Envelopes: every cell overlaid, with the q05–q95 "
                    "band of the signed error</summary>")
        body += [H.figure(p.read_bytes(), p.stem) for p in pngs]
        body.append("</details>")
    body += beside_html
    page = H.document("tacmc Monte Carlo report", body)
    with R._atomic_file(out_dir / HTML_FILE) as f:
        f.write(page.encode("utf-8"))
    return path


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m tacmc.report",
        description="Report (report.md and a self-contained report.html: comparison table, "
        "verdicts, provenance, plots) over tacmc runs.",
    )
    parser.add_argument("paths", nargs="+", help="run directories or Hydra multirun directories")
    parser.add_argument("--out", default=None, help="output directory (default: FIRST/report)")
    parser.add_argument(
        "--by", default=None, help="comma-separated config columns (default: those that vary)"
    )
    parser.add_argument("--unit", default="arcmin", choices=sorted(ANGLE_UNITS))
    parser.add_argument("--rate-unit", default="arcsec/s", choices=sorted(RATE_UNITS))
    args = parser.parse_args(argv)
    out = Path(args.out) if args.out else Path(args.paths[0]) / "report"
    by = [c.strip() for c in args.by.split(",") if c.strip()] if args.by is not None else None
    try:
        col = _collect(args.paths)
        path = write_report(args.paths, out, by=by, unit=args.unit, rate_unit=args.rate_unit,
                            collected=col)
    except KeyboardInterrupt:
        print(f"tacmc.report: interrupted: the report in {out} is not complete (no "
              f"{REPORT_MARKER}); run the same command again", file=sys.stderr)
        return 130
    except (ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    if col.left_out:
        print(f"tacmc.report: left out {left_out_line(col.left_out)}", file=sys.stderr)
    print(path)
    return 0
