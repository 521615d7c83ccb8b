"""Consistency of a filter whose model matches the simulated truth (the issue-3 check).

    python experiments/consistency.py [--n 64] [--duration 300] [--mu 5] [--flexure 5]
        [--matching vel] [--shared-noise none|flexure|all] [--rate-h nominal|increment]
        [--master master_navigation] [--default]
    python experiments/consistency.py --cli [OVERRIDE ...] [--n 128] [--duration 300]

21-state KF (bias states), physical tuning, the master grade given (default the navigation-
grade master), the paper's slave grade with its
biases drawn per realisation, μ drawn from the filter's prior (σ = --mu arcmin, zero mean),
flexure σ = --flexure arcmin, rigid lever arm (no flexure-induced arm). Prints the fraction
of stored times at which the mean NEES lies inside its 95 % χ² interval and, per state,
the final RMS error over the RMS filter σ. ``--default``: the default study instead (the
paper's §7 case: fixed slave biases, 15 states, flexure-induced lever arm in the truth),
with only --matching, --shared-noise and --rate-h applied. ``--cli OVERRIDE ...``: the study
of ``python -m tacmc OVERRIDE ...`` (its defaults, then the overrides; only --n, --duration
and --seed apply on top). The NEES share counts the stored times after the first 20 s.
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
    ap.add_argument("--rate-h", default="nominal")
    ap.add_argument("--master", default="master_navigation")
    ap.add_argument("--default", action="store_true", help="the default study (§7 case)")
    ap.add_argument("--cli", nargs="*", metavar="OVERRIDE",
                    help="the study of `python -m tacmc OVERRIDE ...`")
    a = ap.parse_args(argv)
    if a.cli is not None:
        from tacmc.api import compose

        _, s = compose(list(a.cli) + [f"chain.duration_s={a.duration}",
                                      f"filter.chunk_s={min(60.0, a.duration)}"])
        report(engine.run(s, a.n, a.seed, progress=False), a, s,
               "python -m tacmc " + " ".join(a.cli))
        return
    s = engine.Study()
    c = s.chain
    c.duration_s = a.duration
    if not a.default:
        c.sensors.master_imu, c.sensors.slave_imu = a.master, "paper_slave_random"
        c.errors.mu_arcmin = [0.0, 0.0, 0.0]
        c.errors.mu_sigma_arcmin = [a.mu] * 3
        c.errors.flexure_sigma_arcmin = [a.flexure] * 3
        c.errors.flexure_lever_arm = False
        s.filter.bias_states = True
    s.filter.matching, s.filter.shared_noise = a.matching, a.shared_noise
    s.filter.rate_h = a.rate_h
    s.filter.chunk_s = min(60.0, a.duration)
    report(engine.run(s, a.n, a.seed, progress=False), a, s,
           f"{'default study, ' if a.default else ''}{a.matching}, rate_h {a.rate_h}, shared "
           f"noise {a.shared_noise}, master {c.sensors.master_imu}")


def report(r, a, s, label: str) -> None:
    m = measure(r)
    print(f"{label}: {a.n} realisations × "
          f"{a.duration:g} s: mean NEES inside its 95 % interval at {m['inside']:.0%} of "
          f"stored times after 20 s; final {m['nees'][-1]:.2f} [{m['lo'][-1]:.2f}, "
          f"{m['hi'][-1]:.2f}] for {r['dof']} dof; {m['diverged']} diverged")
    for q, ratio, bias in zip(r["quantities"], m["ratio"], m["bias"], strict=True):
        print(f"  {q:12s} final RMS / σ = {ratio:5.2f}   mean error / its standard error = "
              f"{bias:6.1f}")


def measure(r, after_s: float = 20.0) -> dict:
    """From :func:`tacmc.mc.engine.run`'s result: ``ratio`` (per state) the final RMS error
    over the RMS σ, ``bias`` the final mean error over its standard error, ``inside`` the
    share of stored times after ``after_s`` at which the mean NEES lies in its 95 % χ²
    interval, and the NEES series ``nees``, ``lo``, ``hi``."""
    valid = ~r["diverged"]
    ns = results.nees_summary(r["nees"], valid, dof=r["dof"])
    inside = (ns["mean"] >= ns["lo"]) & (ns["mean"] <= ns["hi"])
    e, sg = r["err"][valid, -1], r["sigma"][valid, -1]
    rms = np.sqrt(np.mean(e**2, axis=0))
    return {"ratio": rms / np.sqrt(np.mean(sg**2, axis=0)),
            "bias": e.mean(axis=0) / (e.std(axis=0, ddof=1) / np.sqrt(e.shape[0])),
            "inside": float(inside[r["t_s"] > after_s].mean()), "nees": ns["mean"],
            "lo": ns["lo"], "hi": ns["hi"], "diverged": int((~valid).sum())}


if __name__ == "__main__":
    main()
