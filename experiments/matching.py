"""Velocity + rate against velocity + attitude matching: accuracy and convergence.

    python experiments/matching.py [--n 1000] [--out experiments_out/matching]
    python experiments/matching.py --runs DIR [DIR ...] --out DIR   # tables from runs made

Runs ``python -m tacmc -m matching=vel_rate,vel_att filter.lever_arm_compensation=true,false`` (the
paper's §7 case, KF, physical tuning, 600 s) and writes ``matching.md``: per cell and
quantity the final-error RMS / median / 95th percentile (arcmin), the filter's σ, the RMS
at 60 s and the **settling time** of the ensemble — the first stored time after which the
RMS error stays within 10 % of its final value (s). (The per-realisation convergence time
of the tables, |error| < filter.converged_arcmin until the end, is `never` for μ and θ here:
they settle at ~4′, set by how fast θ's dynamics separate μ from θ.)
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from tacmc import report
from tacmc.units import ARCMIN

QUANTITIES = ["mu_x", "mu_y", "mu_z", "theta_x", "theta_y", "theta_z", "phi_z"]
BY = ["matching", "lever_arm_compensation"]


def settling_time(t, rms, within=0.1) -> float:
    """First time after which ``rms`` stays within ``within`` of its last value (NaN never)."""
    bad = np.flatnonzero(rms > (1.0 + within) * rms[-1])
    if bad.size == 0:
        return float(t[0])
    return float(t[bad[-1] + 1]) if bad[-1] + 1 < len(t) else float("nan")


def table(paths) -> pd.DataFrame:
    real, ts = report.load(paths)
    rows = report.comparison_table(real, BY)
    rows = rows[rows["quantity"].isin(QUANTITIES)].copy()
    rms60, settle = [], []
    for _, r in rows.iterrows():
        s = ts[(ts["quantity"] == r["quantity"]) & (ts["matching"] == r["matching"])
               & (ts["lever_arm_compensation"] == r["lever_arm_compensation"])]
        s = s.sort_values("t_s")
        t, rms = s["t_s"].to_numpy(), s["rms"].to_numpy()
        rms60.append(rms[np.searchsorted(t, 60.0)] / ARCMIN)
        settle.append(settling_time(t, rms))
    rows["rms_60s"] = rms60
    rows["settling_s"] = settle
    return rows[BY + ["quantity", "rms", "median_abs", "p95_abs", "sigma_rms", "rms_60s",
                      "settling_s", "diverged", "n"]]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--out", default="experiments_out/matching")
    ap.add_argument("--runs", nargs="*", help="build the table from these run/sweep dirs")
    a = ap.parse_args(argv)
    out = Path(a.out)
    paths = a.runs
    if not paths:
        cmd = [sys.executable, "-m", "tacmc", "-m", f"mc.n_realisations={a.n}",
               "installation=paper", "model=rigid", "matching=vel_rate,vel_att",
               "filter.lever_arm_compensation=true,false",
               f"hydra.sweep.dir={out}"]
        print(" ".join(cmd), flush=True)
        subprocess.run(cmd, check=True)
        paths = [out]
    t = table(paths)
    out.mkdir(parents=True, exist_ok=True)
    md = ["# Velocity + rate vs velocity + attitude matching (arcmin; times in s)", "",
          f"{int(t['n'].max())} realisations per cell, the paper's §7 case, 600 s. `rms_60s`: "
          "ensemble RMS error at 60 s; `settling_s`: first time after which the ensemble RMS "
          "stays within 10 % of its final value.", "", report.to_markdown(t)]
    (out / "matching.md").write_text("\n".join(md) + "\n")
    print(out / "matching.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
