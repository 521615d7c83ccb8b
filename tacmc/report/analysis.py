"""Analysis of finished runs: load the Parquet tables, compare cells, plot envelopes, report.

``python -m tacmc.report RUN_OR_MULTIRUN_DIR [...] [--out DIR] [--by KEY,KEY] [--unit arcmin]``
reads every complete run (a directory whose ``manifest.json`` validates, see
:func:`tacmc.results.is_complete`) found at or below the given paths — a single run
directory, a Hydra multirun directory, or several — and writes ``report.md`` with the
comparison table, a provenance summary and the envelope plots (PNG) into ``--out``.

Display units (values are SI in the tables): angles (quantities whose group starts with
``phi``, ``mu`` or ``theta``, except ``theta_dot``) in arcmin by default, ``theta_dot`` in
arcsec/s, ``dv`` in m/s, times in s.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import io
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
from tacmc.results.storage import _as_list, find_runs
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


def _collect(paths, verify: bool = True) -> _Collected:
    """Runs (directories with a manifest, found at or below the paths) and gathered sweep
    datasets (:mod:`tacmc.gather`) given among ``paths``; a cell found both ways counts once."""
    from tacmc.results import dataset as gather

    paths = _as_list(paths)
    if not paths:
        raise ValueError("paths: no run, multirun or dataset directory given")
    datasets = [p for p in paths if gather.is_dataset(p)]
    others = [p for p in paths if not gather.is_dataset(p)]
    runs = find_runs(others, verify=verify) if others else []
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
        raise ValueError(f"no complete run found in {[str(p) for p in paths]}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # all-NA columns in concat
        real = pd.concat(reals, ignore_index=True)
        ts = pd.concat(tss, ignore_index=True)
    return _Collected(real, ts, keys, provs, labels)


def load(paths, verify: bool = True) -> tuple:
    """``(realisations_df, timeseries_df)`` of every complete run found at or below ``paths``
    and of every gathered dataset among them, concatenated; each table keeps its cell
    (config) columns and gains ``run_dir``."""
    c = _collect(paths, verify=verify)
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
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        if math.isnan(v):
            return ""
        return format(float(v), floatfmt)
    try:
        if pd.isna(v):
            return ""
    except (TypeError, ValueError):
        pass
    return str(v)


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


def _plot_cells(df: pd.DataFrame, by: list) -> list:
    """``[(label, rows)]`` per cell; a cell spread over several runs is split per run so that
    one line never zigzags between runs."""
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
    return [(label, g) for _, label, g in out]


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


def write_report(
    paths,
    out_dir,
    by: Sequence[str] | None = None,
    unit: str = "arcmin",
    rate_unit: str = "arcsec/s",
) -> Path:
    """Write ``report.md`` (and the envelope PNGs) into ``out_dir``; returns its path.

    ``by`` defaults to every config column that varies across the runs found.
    """
    col = _collect(paths)
    real, ts = col.real, col.ts
    runs = [Path(k) for k in col.runs]
    if by is None:
        by = varying_columns(real)
    by = _check_by(real, by, "realisations")
    out_dir = Path(out_dir)
    table = comparison_table(real, by, unit=unit, rate_unit=rate_unit)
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
    lines = [
        "# tacmc Monte Carlo report",
        "",
        f"Generated {now} from {len(runs)} run(s) under `{root if root is not None else '.'}`.",
        "",
        f"Cells compared by: {by_s}.",
        "",
        "## Final errors",
        "",
        f"Units: angles (phi, mu, theta) in {unit}, {rate_note}, dv in m/s, times in s. "
        "Statistics over the non-diverged realisations; `diverged` counts the others and `n` "
        "is all realisations. `rms`: RMS of the final error; `median_abs`, `p95_abs`: median "
        "and 95th percentile of |final error|; `sigma_rms`: RMS of the final filter σ; "
        "`conv_median_s`: median convergence time (never: more than half of the realisations "
        "never converged).",
        "",
        to_markdown(table),
        "## Diverged realisations",
        "",
        *_diverged_lines(real, by, col, runs, root),
        "## Runs",
        "",
        to_markdown(prov_df, floatfmt=".4g"),
    ]
    if pngs:
        lines += ["## Envelopes", ""]
        for p in pngs:
            rel = os.path.relpath(p, out_dir).replace(os.sep, "/")
            lines += [f"![{p.stem}]({rel})", ""]
    text = "\n".join(lines).rstrip() + "\n"
    path = out_dir / REPORT_FILE
    with R._atomic_file(path) as f:
        f.write(text.encode("utf-8"))
    return path


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m tacmc.report",
        description="Report (Markdown table, provenance, envelope plots) over tacmc runs.",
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
        path = write_report(args.paths, out, by=by, unit=args.unit, rate_unit=args.rate_unit)
    except (ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(path)
    return 0
