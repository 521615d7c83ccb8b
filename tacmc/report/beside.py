"""The analysis tables (:mod:`tacmc.analysis`) beside a run's Monte Carlo results.

For every run directory that also holds analysis tables (``python -m tacmc.analysis ...
hydra.run.dir=<the run>``): from ``covariance.parquet`` the final predicted RMS beside the
Monte Carlo RMS and the filter σ, per quantity; where present, the error budget's largest
shares (with a bar chart), the time to halve σ per matching scheme with a plot of
σ(t)/σ(0) per state and scheme, and the largest elasticities. Angles in arcmin.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd

from tacmc.analysis import observability, output
from tacmc.units import ARCMIN


def _scale(q: str) -> float:
    return 1.0 if q.startswith("dv") else ARCMIN


def tables(run: Path, ts: pd.DataFrame) -> dict:
    """The section's tables of one run (empty where it has no analysis table)."""
    out = {}
    cov = output.read(run, "covariance")
    if cov is not None:
        out["covariance"] = _covariance(run, cov, ts)
    return _rest(out, run, output.read(run, "budget"))


def _covariance(run: Path, cov: pd.DataFrame, ts: pd.DataFrame) -> pd.DataFrame:
    t_end = cov["t_s"].max()
    a = cov[np.isclose(cov["t_s"], t_end)].set_index("quantity")
    mc = ts[(ts["run_dir"] == str(run)) & np.isclose(ts["t_s"], t_end)].set_index("quantity") \
        if "run_dir" in ts else pd.DataFrame()
    rows = []
    for q in a.index:
        s = _scale(q)
        r = {"quantity": q, "rms_predicted": a.loc[q, "rms_predicted"] / s,
             "sigma_filter": a.loc[q, "sigma_filter"] / s}
        if q in mc.index:
            r["rms_monte_carlo"] = mc.loc[q, "rms"] / s
            r["predicted/MC"] = a.loc[q, "rms_predicted"] / mc.loc[q, "rms"]
        rows.append(r)
    return pd.DataFrame(rows)


def _rest(out: dict, run: Path, bud) -> dict:
    if bud is not None:
        b = bud[bud["source"] != "total"]
        b = b[b["quantity"].str.match(r"^(phi|mu|theta)_")]
        out["budget"] = b.pivot(index="source", columns="quantity", values="share").reindex(
            columns=list(dict.fromkeys(b["quantity"])))
    obs = output.read(run, "observability")
    if obs is not None:
        out["halving"] = observability.halving_times(obs).reset_index(names="quantity")
        out["observability"] = obs
    sen = output.read(run, "sensitivity")
    if sen is not None:
        s = sen[(sen["of"] == "rms_predicted") & sen["quantity"].str.match(r"^(phi|mu|theta)_")]
        out["sensitivity"] = s.pivot(index="parameter", columns="quantity",
                                     values="elasticity").reindex(
            index=list(dict.fromkeys(s["parameter"])), columns=list(dict.fromkeys(s["quantity"])))
    return out


def budget_chart(b: pd.DataFrame, path: Path) -> Path:
    """Stacked bars: per quantity the shares of the sources (interaction may be negative)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.6))
    x = np.arange(b.shape[1])
    pos, neg = np.zeros(len(x)), np.zeros(len(x))
    for src, row in b.iterrows():
        v = row.to_numpy(dtype=float)
        if not np.any(np.abs(v) > 1e-3):
            continue
        base = np.where(v >= 0, pos, neg)
        ax.bar(x, v, bottom=base, label=src)
        pos, neg = pos + np.maximum(v, 0), neg + np.minimum(v, 0)
    ax.set_xticks(x, b.columns, rotation=45, ha="right")
    ax.set_ylabel("share of final mean-square error")
    ax.legend(fontsize=7, ncol=2, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def observability_chart(obs: pd.DataFrame, path: Path) -> Path:
    """σ(t)/σ(0) of every state of the filter (log scale), one panel per matching scheme."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    schemes = list(dict.fromkeys(obs["scheme"]))
    fig, axes = plt.subplots(1, len(schemes), figsize=(4.2 * len(schemes), 3.6), sharey=True,
                             squeeze=False)
    groups = {"dv": "-", "phi": "--", "mu": "-.", "theta": ":", "theta_dot": (0, (1, 3))}
    colours = {"x": "C0", "y": "C1", "z": "C2"}
    for ax, sch in zip(axes[0], schemes, strict=True):
        o = obs[obs["scheme"] == sch]
        for q, g in o.groupby("quantity", sort=False):
            grp, _, axis = q.rpartition("_")
            ax.plot(g["t_s"], g["sigma_ratio"], linestyle=groups.get(grp, "-"),
                    color=colours.get(axis, "k"), label=q, lw=1)
        ax.set_yscale("log")
        ax.axhline(0.5, color="grey", lw=0.5)
        ax.set_title(sch)
        ax.set_xlabel("t (s)")
    axes[0][0].set_ylabel("σ(t)/σ(0)")
    axes[0][-1].legend(fontsize=6, ncol=2, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def section(runs, ts: pd.DataFrame, out_dir: Path, label, to_markdown) -> tuple:
    """(Markdown lines, HTML fragments) of the section, empty when no run has an analysis;
    ``label(run)`` names a run, ``to_markdown(df, floatfmt=…)`` writes a Markdown table."""
    from tacmc.report import html as H

    def _fmt(df):
        return to_markdown(df, floatfmt=".3g")

    md, body = [], []
    for run in runs:
        t = tables(Path(run), ts)
        if not t:
            continue
        name = label(run)
        md += [f"## Covariance analysis beside the Monte Carlo: {name}", ""]
        body += [f"<h2>Covariance analysis beside the Monte Carlo: {H.esc(name)}</h2>"]
        if "covariance" in t:
            md += ["Final predicted RMS (truth model + the filter's own gains, "
                   "tacmc.analysis), the Monte Carlo RMS and the filter σ; angles in arcmin, "
                   "dv in m/s, θ̇ in arcmin/s.", "", _fmt(t["covariance"])]
            body += [H.table(t["covariance"])]
        if "budget" in t:
            png = budget_chart(t["budget"], out_dir / f"budget_{len(md)}.png")
            rel = os.path.relpath(png, out_dir).replace(os.sep, "/")
            md += ["Error budget: share of each source in the final mean-square error.", "",
                   _fmt(t["budget"].reset_index()), f"![budget]({rel})", ""]
            body += ["<h3>Error budget</h3>", H.table(t["budget"].reset_index()),
                     H.figure(png.read_bytes(), "budget")]
        if "halving" in t:
            png = observability_chart(t["observability"], out_dir / f"observability_{len(md)}.png")
            rel = os.path.relpath(png, out_dir).replace(os.sep, "/")
            md += ["Time to halve σ (s; blank: never), per matching scheme, and σ(t)/σ(0) "
                   "per state (the filter's own model).", "", _fmt(t["halving"]),
                   f"![observability]({rel})", ""]
            body += ["<h3>Time to halve σ (s)</h3>", H.table(t["halving"]),
                     H.figure(png.read_bytes(), "observability")]
        if "sensitivity" in t:
            md += ["Elasticities ∂ln RMS/∂ln p of the final predicted RMS.", "",
                   _fmt(t["sensitivity"].reset_index())]
            body += ["<h3>Elasticities of the final RMS</h3>",
                     H.table(t["sensitivity"].reset_index())]
    return md, body
