"""The paper's Table 1 study as Monte Carlo statistics, beside the paper's one-run numbers.

    python experiments/table1.py [--n 1000] [--out experiments_out/table1]

Runs two sweeps of the paper's §7 case (moored, vel_rate, KF, 600 s) through the CLI:

1. lever_arm_compensation ∈ {true, false} × rate-H form ∈ {nominal, paper} × tuning ∈
   {paper, physical}, rigid filter model;
2. the integrated flexure + lever-arm model (θ in the velocity row), both lever-arm cases,
   physical tuning;

then writes ``table1.md``: final-error RMS / median / 95th percentile of μ and θ per cell
(arcmin) next to the paper's Table 1, and the per-cell report with error envelopes.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from tacmc import report
from tacmc.report import paper

PAPER = paper.TABLE1  # Table 1, arcmin (tacmc.report.paper)


def sweep(out: Path, n: int, extra: list[str]) -> None:
    cmd = [sys.executable, "-m", "tacmc", "-m", f"mc.n_realisations={n}",
           f"hydra.sweep.dir={out}", *extra]
    print(" ".join(cmd), flush=True)
    subprocess.run(cmd, check=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--out", default="experiments_out/table1")
    ap.add_argument("--skip-run", action="store_true", help="only rebuild the tables")
    a = ap.parse_args(argv)
    out = Path(a.out)
    if not a.skip_run:
        sweep(out / "rigid", a.n, ["installation=paper", "model=rigid",
                                   "filter.lever_arm_compensation=true,false",
                                   "filter.rate_h=nominal,paper", "tuning=paper,physical"])
        sweep(out / "integrated", a.n, ["installation=paper",
                                        "filter.lever_arm_compensation=true,false",
                                        "model=integrated", "tuning=physical"])
    real, _ = report.load([out])
    by = ["model", "rate_h", "tuning", "lever_arm_compensation"]
    table = report.comparison_table(real, by)
    table = table[table["quantity"].str.match(r"^(mu|theta)_[xyz]$")].copy()
    table["paper_table1"] = [PAPER[bool(c)][q] for c, q in
                             zip(table["lever_arm_compensation"], table["quantity"], strict=True)]
    cols = by + ["quantity", "paper_table1", "rms", "median_abs", "p95_abs", "sigma_rms",
                 "conv_median_s", "diverged", "n"]
    md = ["# Paper Table 1 vs Monte Carlo (arcmin)", "",
          f"{int(table['n'].max())} realisations per cell, 600 s, moored §7 case. "
          "`paper_table1`: the paper's single run; `rms`/`median_abs`/`p95_abs`: final "
          "estimation error over realisations; `sigma_rms`: the filter's own σ.", "",
          report.to_markdown(table[cols])]
    (out / "table1.md").write_text("\n".join(md) + "\n")
    report.write_report([out], out / "report", by=by)
    print(out / "table1.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
