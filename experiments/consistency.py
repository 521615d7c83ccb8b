"""Consistency of a filter whose model matches the simulated truth (the issue-3 check).

    python experiments/consistency.py [--n 64] [--duration 300] [--mu 5] [--flexure 5]
        [--matching vel] [--shared-noise none|flexure|all] [--master master_navigation]

21-state KF (bias states), physical tuning, the master grade given (default the navigation-
grade master), the paper's slave grade with its
biases drawn per realisation, μ drawn from the filter's prior (σ = --mu arcmin, zero mean),
flexure σ = --flexure arcmin, rigid lever arm (no flexure-induced arm). Prints the fraction
of stored times at which the mean NEES lies inside its 95 % χ² interval and, per state,
the final RMS error over the RMS filter σ.
"""

from __future__ import annotations

import argparse

import numpy as np

import tacmc
from tacmc import results
from tacmc.mc import engine

tacmc.setup_process()  # one XLA device per core, the compilation cache


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=64)
    ap.add_argument("--duration", type=float, default=300.0)
    ap.add_argument("--mu", type=float, default=5.0, help="μ prior σ, arcmin")
    ap.add_argument("--flexure", type=float, default=5.0, help="flexure σ, arcmin")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--matching", default="vel")
    ap.add_argument("--shared-noise", default="none")
    ap.add_argument("--master", default="master_navigation")
    a = ap.parse_args(argv)
    s = engine.Study()
    c = s.chain
    c.duration_s = a.duration
    c.sensors.master_imu, c.sensors.slave_imu = a.master, "paper_slave_random"
    c.errors.mu_arcmin = [0.0, 0.0, 0.0]
    c.errors.mu_sigma_arcmin = [a.mu] * 3
    c.errors.flexure_sigma_arcmin = [a.flexure] * 3
    c.errors.flexure_lever_arm = False
    s.filter.bias_states = True
    s.filter.matching, s.filter.shared_noise = a.matching, a.shared_noise
    s.filter.chunk_s = min(60.0, a.duration)
    r = engine.run(s, a.n, a.seed, progress=False)
    valid = ~r["diverged"]
    ns = results.nees_summary(r["nees"], valid, dof=r["dof"])
    inside = (ns["mean"] >= ns["lo"]) & (ns["mean"] <= ns["hi"])
    print(f"{a.matching}, shared noise {a.shared_noise}, master {a.master}: "
          f"{a.n} realisations × {a.duration:g} s: mean NEES inside its 95 % interval at "
          f"{inside.mean():.0%} of stored times; final {ns['mean'][-1]:.2f} "
          f"[{ns['lo'][-1]:.2f}, {ns['hi'][-1]:.2f}] for {r['dof']} dof; "
          f"{int((~valid).sum())} diverged")
    e, sg = r["err"][:, -1], r["sigma"][:, -1]
    for i, q in enumerate(r["quantities"]):
        ratio = np.sqrt(np.mean(e[valid, i] ** 2)) / np.sqrt(np.mean(sg[valid, i] ** 2))
        print(f"  {q:12s} final RMS / σ = {ratio:5.2f}")


if __name__ == "__main__":
    main()
