"""Studies of the filter family that the closing tables quote.

    python experiments/filter_family.py p0 [--setup matched|paper] [--n 256] [--duration 300]
    python experiments/filter_family.py large SWEEP_DIR

``p0``: the initial covariance right and 10× too small (σ × 10^-½), KF against the
fading-memory KF, in the set-up where the model matches the truth (``--setup matched``) or
the paper's case (``--setup paper``): final mean NEES (with its 95 % χ² interval for the
ensemble mean), the fraction of stored times inside it, and the final RMS and σ of φ_z, μ
(arcmin). Writes ``docs/results/fmkf_p0_SETUP.md``.

``large``: reads the sweep of ``python -m tacmc -m installation=paper model=rigid
scenario=moored_large_heading filter=kf,ukf,ssukf filter.feedback=open,closed
mc.n_realisations=1000 chain.duration_s=300 hydra.sweep.dir=SWEEP_DIR`` and writes
``docs/results/large_heading.md``: final RMS and σ of
φ and μ (arcmin), mean NEES, median convergence time of φ_z per filter and feedback.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

# isort: off
import tacmc
import numpy as np
import pandas as pd
from scipy import stats

from tacmc.mc import engine
from tacmc import report
from tacmc.schema import ChainConfig
from tacmc.schema import FilterConfig, Study
from tacmc.units import ARCMIN
# isort: on

tacmc.setup_process()  # one XLA device per core, the compilation cache

OUT = Path(__file__).resolve().parent.parent / "docs" / "results"


def _nees_bounds(dof: int, n: int):
    lo, hi = stats.chi2.ppf([0.025, 0.975], dof * n)
    return lo / n, hi / n


def _matched_chain(duration: float) -> ChainConfig:
    """The model-matches-the-truth set-up of tests/filters/test_filter.py's consistency checks: μ
    drawn from the filter's prior, random-constant slave biases (estimated: 21 states),
    flexure 5′ without its lever arm, navigation-grade master."""
    c = ChainConfig(duration_s=duration)
    c.sensors.master_imu = "master_navigation"
    c.sensors.slave_imu = "paper_slave_random"
    c.errors.mu_arcmin, c.errors.mu_sigma_arcmin = [0.0] * 3, [5.0] * 3
    c.errors.flexure_sigma_arcmin = [5.0] * 3
    c.errors.flexure_lever_arm = False
    return c


def p0_study(n: int, duration: float, setup: str) -> str:
    rows = []
    for scale_name, scale in (("right", 1.0), ("10× too small", 10 ** -0.5)):
        for name in ("kf", "fmkf"):
            chain = _matched_chain(duration) if setup == "matched" else ChainConfig(
                duration_s=duration)
            st = Study(chain, FilterConfig(name=name, matching="vel_rate", p0_sigma_scale=scale,
                                           bias_states=setup == "matched"))
            r = engine.run(st, n, seed=0, progress=False)
            ok = ~r["diverged"]
            q = r["quantities"]
            lo, hi = _nees_bounds(r["dof"], int(ok.sum()))
            mean_nees = r["nees"][ok].mean(axis=0)
            row = {"P₀": scale_name, "filter": name, "n": int(ok.sum()),
                   "final mean NEES": mean_nees[-1], "95 % interval": f"{lo:.1f}–{hi:.1f}",
                   "times inside": float(np.mean((mean_nees > lo) & (mean_nees < hi)))}
            for g in ("phi_z", "mu_x", "mu_y", "mu_z"):
                i = q.index(g)
                row[f"{g} RMS′"] = np.sqrt(np.mean(r["err"][ok, -1, i] ** 2)) / ARCMIN
                row[f"{g} σ′"] = np.sqrt(np.mean(r["sigma"][ok, -1, i] ** 2)) / ARCMIN
            rows.append(row)
            print(row, file=sys.stderr, flush=True)
    df = pd.DataFrame(rows)
    what = ("the model matches the simulated truth (21 states, μ from the prior, no flexure "
            "lever arm, navigation master)" if setup == "matched" else
            "the paper's case (15 states; its model does not match the truth: vel_rate is "
            "inconsistent even with the right P₀)")
    text = (f"## {setup}: {what}\n\n{n} realisations × {duration:g} s, vel_rate. "
            f"`python experiments/filter_family.py p0 --setup {setup} --n {n} "
            f"--duration {duration:g}`\n\n" + report.to_markdown(df, ".3g") + "\n")
    (OUT / f"fmkf_p0_{setup}.md").write_text(text)
    return text


def large_study(sweep: Path) -> str:
    real, ts = report.load([sweep])
    by = ["filter", "filter__feedback"]
    comp = report.comparison_table(real, by)
    keep = ["phi_x", "phi_y", "phi_z", "mu_x", "mu_y", "mu_z"]
    rows = []
    for key, g in comp.groupby(by, sort=False):
        g = g.set_index("quantity")
        row = dict(zip(["filter", "feedback"], key, strict=True))
        row["n"], row["diverged"] = int(g["n"].iloc[0]), int(g["diverged"].iloc[0])
        for q in keep:
            row[f"{q} RMS′"] = g.loc[q, "rms"]
            row[f"{q} σ′"] = g.loc[q, "sigma_rms"]
        row["φ_z conv. s"] = g.loc["phi_z", "conv_median_s"]
        cell = ts
        for c, v in zip(by, key, strict=True):
            cell = cell[cell[c] == v]
        phz = cell[cell["quantity"] == "phi_z"].sort_values("t_s")
        above = phz["rms"].to_numpy() >= 5 * ARCMIN
        t = phz["t_s"].to_numpy()
        row["φ_z RMS < 5′ from s"] = (t[0] if not above.any() else
                                      t[np.nonzero(above)[0][-1] + 1]
                                      if np.nonzero(above)[0][-1] + 1 < len(t) else np.inf)
        if "nees_mean" in cell.columns:
            last = cell[cell["t_s"] == cell["t_s"].max()]
            row["final mean NEES"] = float(last["nees_mean"].dropna().iloc[0])
        rows.append(row)
    df = pd.DataFrame(rows)
    text = ("# Large heading misalignment (±30°): kf, ukf, ssukf, open and closed loop\n\n"
            "```\npython -m tacmc -m installation=paper model=rigid scenario=moored_large_heading "
            "filter=kf,ukf,ssukf "
            "filter.feedback=open,closed mc.n_realisations=1000 chain.duration_s=300 "
            f"hydra.sweep.dir={sweep}\npython experiments/filter_family.py large {sweep}\n```"
            "\n\nFinal RMS error and RMS filter σ (arcmin) at 300 s; conv. = median time "
            "after which a realisation's |φ_z| stays below 1′ (inf: most never did); "
            "'φ_z RMS < 5′ from' = the time after which the ensemble RMS of φ_z stays below "
            "5′ (inf: never); the 95 % interval "
            "of the mean NEES for 15 states and 1000 realisations is about 14.3–15.7.\n\n"
            + report.to_markdown(df, ".3g") + "\n")
    (OUT / "large_heading.md").write_text(text)
    return text


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="study", required=True)
    a1 = sub.add_parser("p0")
    a1.add_argument("--n", type=int, default=256)
    a1.add_argument("--duration", type=float, default=300.0)
    a1.add_argument("--setup", choices=("matched", "paper"), default="matched")
    a2 = sub.add_parser("large")
    a2.add_argument("sweep", type=Path)
    a = ap.parse_args(argv)
    print(p0_study(a.n, a.duration, a.setup) if a.study == "p0" else large_study(a.sweep))
    return 0


if __name__ == "__main__":
    sys.exit(main())
