"""``python -m tacmc.analysis.compare [--group GROUP] [--t T] DIR [DIR ...]``: the predicted
RMS beside the Monte Carlo RMS of run directories that hold both (``covariance.parquet``
and ``timeseries.parquet`` / ``realisations.parquet``), and, against the first directory,
the paired change of the Monte Carlo RMS.

Per directory and axis of the filter group GROUP (default phi): the Monte Carlo RMS at time
T (default: the final time; ``timeseries.parquet``), the predicted RMS at T, their ratio;
and the magnitude |e| = √(Σ_axes e²): Monte Carlo √(mean over realisations of Σ e²) and
predicted √(Σ E[e²]). Where the directories' Monte Carlo cells share their seed (the same
``mc.seed``: realisation i draws the same noises and errors in both), the change of the
mean-square magnitude against the first directory is paired realisation by realisation;
its standard error (of the ratio of RMS, δ-method) is printed beside it. Angles in arcmin,
δv in m/s. Reads only; writes nothing.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from tacmc.analysis import output
from tacmc.units import ARCMIN


def _unit(group: str):
    return (1.0, "m/s") if group == "dv" else (ARCMIN, "arcmin/s") if group == "theta_dot" \
        else (ARCMIN, "arcmin")


def summary(run: Path, group: str, t_s: float | None = None) -> dict:
    """The predicted and Monte Carlo RMS of ``group``'s axes and magnitude in ``run`` (SI),
    and the per-realisation final Σ e² (only at the final time)."""
    cov = output.read(run, "covariance")
    if cov is None:
        raise FileNotFoundError(f"{run}: no covariance.parquet (python -m tacmc.analysis "
                                f"covariance hydra.run.dir={run})")
    ts = pd.read_parquet(Path(run) / "timeseries.parquet")
    t_end = float(ts["t_s"].max())
    t = t_end if t_s is None else float(t_s)
    qs = [f"{group}_{a}" for a in "xyz"]
    mc = ts[np.isclose(ts["t_s"], t)].set_index("quantity")
    an = cov[np.isclose(cov["t_s"], t)].set_index("quantity")
    if mc.empty or an.empty:
        raise ValueError(f"{run}: no stored time {t} s in both tables")
    out = {"t_s": t, "mc": {q: float(mc.loc[q, "rms"]) for q in qs},
           "pred": {q: float(an.loc[q, "rms_predicted"]) for q in qs},
           "n": int(mc.loc[qs[0], "n_valid"])}
    out["mc_mag"] = float(np.sqrt(sum(v * v for v in out["mc"].values())))
    out["pred_mag"] = float(np.sqrt(sum(v * v for v in out["pred"].values())))
    if np.isclose(t, t_end):
        r = pd.read_parquet(Path(run) / "realisations.parquet")
        r = r[r["quantity"].isin(qs)]
        out["seed"] = int(r["seed"].iloc[0])
        out["e2"] = r.groupby("realisation")["final_error"].apply(
            lambda e: float((e * e).sum()))
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m tacmc.analysis.compare")
    ap.add_argument("dirs", nargs="+", type=Path)
    ap.add_argument("--group", default="phi", choices=("dv", "phi", "mu", "theta",
                                                        "theta_dot"))
    ap.add_argument("--t", type=float, default=None, help="stored time (s); default: final")
    a = ap.parse_args(argv)
    s, u = _unit(a.group)
    try:
        res = [summary(d, a.group, a.t) for d in a.dirs]
    except (OSError, ValueError) as e:
        print(f"tacmc.analysis.compare: {e}", file=sys.stderr)
        sys.exit(2)
    print(f"RMS of {a.group} at t = {res[0]['t_s']:g} s ({u}): Monte Carlo / predicted "
          "(ratio); |e| = √Σ_axes e²")
    base = res[0]
    for d, r in zip(a.dirs, res, strict=True):
        axes = "  ".join(f"{q[-1]} {r['mc'][q] / s:.3f}/{r['pred'][q] / s:.3f} "
                         f"({r['pred'][q] / r['mc'][q]:.3f})" for q in r["mc"])
        line = (f"{d}: N={r['n']}  {axes}  |e| {r['mc_mag'] / s:.3f}/{r['pred_mag'] / s:.3f} "
                f"({r['pred_mag'] / r['mc_mag']:.3f})")
        if r is not base and "e2" in r and "e2" in base and r["seed"] == base["seed"]:
            j = base["e2"].index.intersection(r["e2"].index)
            x, y = base["e2"].loc[j].to_numpy(), r["e2"].loc[j].to_numpy()
            # ratio of RMS √(ȳ/x̄), its standard error over the paired realisations
            ratio = np.sqrt(y.mean() / x.mean())
            g = y / y.mean() - x / x.mean()
            se = 0.5 * ratio * g.std(ddof=1) / np.sqrt(len(j))
            line += (f"  against the first: MC |e| ratio {ratio:.3f} ± {se:.3f} (paired, "
                     f"{len(j)}), predicted {r['pred_mag'] / base['pred_mag']:.3f}")
        print(line)


if __name__ == "__main__":
    main()
