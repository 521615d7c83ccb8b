"""The filter's noise model against the noise the simulation actually has, at the truth.

    python experiments/noise_at_truth.py [--n 32] [--duration 30] [--skip 2] [OVERRIDE ...]

Runs ``python -m tacmc OVERRIDE ...`` (its defaults, then the overrides; the KF) through
``engine.run_recorded`` and takes, at every epoch, the true error state the rows measured
(x_k) and the one after the feedback. From them, over realisations and epochs after the
first ``--skip`` seconds:

- the process noise of the true error state, w_k = x_k − Φ_k x⁺_{k−1} (x⁺ the true state
  after the previous epoch's feedback): var(w)/Q per state, and its mean over its spread
  (a state whose Q is zero shows its var(w) instead);
- the rows' noise at the truth, v_k = z_k − h(x_k): var(v)/R per row, its mean, and its
  lag-one autocorrelation (R is white: a differenced noise shows as ≈ −½ of its share);
- where |corr(w, v)| > 0.05 for some pair, the correlation of w with v beside the one the
  filter's cross-covariance C = E[e⁻ vᵀ] implies (zero where it carries none:
  ``filter.shared_noise``).

A noise model that matches the truth gives 1 ± a few % for every ratio and the filter's C
for every correlation; what differs is a term the model lacks.
"""

from __future__ import annotations

# isort: off
import tacmc
import argparse

import jax.numpy as jnp
import numpy as np

from tacmc.api import compose
from tacmc.filters import error_model
from tacmc.mc import engine
# isort: on

tacmc.setup_process(host_devices=1)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=32)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--skip", type=float, default=2.0, help="seconds left out at the start")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("override", nargs="*")
    a = ap.parse_args(argv)
    _, s = compose([f"chain.duration_s={a.duration}", f"filter.chunk_s={a.duration}",
                    *a.override])

    def record(e, gain, x_meas, x_next, err, p_prior):
        c = e.cross if e.cross is not None else jnp.zeros((x_meas.shape[0], e.z.shape[0]))
        return e.z - e.hx(x_meas), x_meas, x_next, e.phi, e.qd, c, e.r

    run = engine.run_recorded(s, record, a.n, seed=a.seed)
    v, x_meas, x_next, phi, qd, cross, r = run.aux
    w = engine.process_noise(x_meas, x_next, phi)
    k0 = int(round(a.skip * s.chain.filter_rate_hz))
    v, w, qd, cross, r = (z[:, k0:] for z in (v, w, qd, cross, r))
    names = error_model.quantity_names(engine.build(s).layout)
    f = s.filter
    print(f"python -m tacmc {' '.join(a.override)}: {a.n} realisations × {a.duration:g} s, "
          f"{f.name}, {f.matching}, model={f.model}, shared_noise={f.shared_noise}, "
          f"{len(names)} states, {v.shape[-1]} rows; epochs after {a.skip:g} s")
    var_w = (w**2).mean(axis=(0, 1))
    q = np.diagonal(qd, axis1=-2, axis2=-1).mean(axis=(0, 1))
    sd_w = np.sqrt(var_w)
    print(f"{'state':12s} {'var(w)/Q':>10s} {'mean/sd':>8s}")
    for i, name in enumerate(names):
        ratio = f"{var_w[i] / q[i]:10.3f}" if q[i] > 0 else f"{'(Q = 0)':>10s}"
        extra = "" if q[i] > 0 else f"  var(w) = {var_w[i]:.3g}"
        print(f"{name:12s} {ratio} {w[..., i].mean() / (sd_w[i] or 1.0):8.3f}{extra}")
    var_v = (v**2).mean(axis=(0, 1))
    sd_v = np.sqrt(var_v)
    lag1 = (v[:, 1:] * v[:, :-1]).mean(axis=(0, 1)) / var_v
    r_diag = np.diagonal(r, axis1=-2, axis2=-1).mean(axis=(0, 1))
    print(f"{'row':5s} {'var(v)/R':>9s} {'mean/sd':>8s} {'lag-1 corr':>10s}")
    for j in range(v.shape[-1]):
        print(f"{j:5d} {var_v[j] / r_diag[j]:9.3f} {v[..., j].mean() / sd_v[j]:8.3f} "
              f"{lag1[j]:10.3f}")
    emp = np.einsum("nti,ntj->ij", w, v) / (w.shape[0] * w.shape[1])
    scale = np.outer(np.where(sd_w > 0, sd_w, np.inf), sd_v)
    corr, model = emp / scale, cross.mean(axis=(0, 1)) / scale
    print("correlation of w with v (row by row), measured | the filter's C")
    for i, name in enumerate(names):
        if np.max(np.abs(corr[i])) > 0.05:
            print(f"{name:12s} {np.array2string(corr[i], precision=3, suppress_small=True)}"
                  f" | {np.array2string(model[i], precision=3, suppress_small=True)}")


if __name__ == "__main__":
    main()
