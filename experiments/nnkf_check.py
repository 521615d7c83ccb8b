"""The NN-aided KF against the KF on fresh realisations of any installation.

    python experiments/nnkf_check.py --matching vel_rate [--weights FILE] [--n 256]
        [--seed 0] [OVERRIDES…]

Runs the KF and ``filter=nnkf`` (the weights file of ``--matching`` by default) with
``model=rigid`` and the overrides (e.g. ``installation=fleet``: μ drawn per realisation,
where the shipped files were trained on the paper's one μ) on the same ``--n``
realisations, and prints per angle the final RMS of both (arcmin) and their ratio, the
diverged counts, and the NN-aided KF's final RMS/σ per angle and mean NEES over its
degrees of freedom.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace

import numpy as np

import tacmc
from tacmc.cli import train_nnkf
from tacmc.mc import engine
from tacmc.units import ARCMIN


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--matching", default="vel_rate")
    ap.add_argument("--weights", help="default: nnkf_weights/<matching>.npz")
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--allow-other-setup", action="store_true",
                    help="run the weights on a setup other than their training one")
    ap.add_argument("overrides", nargs="*")
    a = ap.parse_args(argv)
    tacmc.setup_process()
    _, study = train_nnkf.compose_study(
        ["model=rigid", f"matching={a.matching}", *a.overrides, "filter=kf"])
    weights = a.weights or f"nnkf_weights/{a.matching}.npz"
    res = {}
    for name in ("kf", "nnkf"):
        opts = {"weights": weights, "allow_other_setup": a.allow_other_setup} \
            if name == "nnkf" else {}
        st = replace(study, filter=replace(study.filter, name=name, options=opts))
        res[name] = engine.run(st, a.n, seed=a.seed, progress=False)
    kf, nn = (train_nnkf.final_rms(res[k]) for k in ("kf", "nnkf"))
    print(f"{a.n} realisations × {study.chain.duration_s:.0f} s, mc seed {a.seed}, "
          f"{' '.join(a.overrides) or 'no overrides'}, {a.matching}, weights {weights}")
    angles = [q for q in kf if q.split("_")[0] in ("phi", "mu", "theta") and q.count("_") == 1]
    for q in angles:
        print(f"  {q:8s} kf {kf[q] / ARCMIN:7.3f}   nnkf {nn[q] / ARCMIN:7.3f}   "
              f"ratio {nn[q] / kf[q]:5.2f}")
    r = res["nnkf"]
    print(f"  diverged: kf {int(res['kf']['diverged'].sum())}, nnkf {int(r['diverged'].sum())}")
    ok = ~np.asarray(r["diverged"])
    e, s = r["err"][ok, -1], r["sigma"][ok, -1]
    idx = {q: i for i, q in enumerate(r["quantities"])}
    print("  nnkf final RMS/σ: " + " ".join(
        f"{q} {np.sqrt(np.mean(e[:, idx[q]] ** 2) / np.mean(s[:, idx[q]] ** 2)):.2f}"
        for q in angles))
    print(f"  nnkf final mean NEES / dof: {np.nanmean(r['nees'][ok, -1]) / e.shape[1]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
