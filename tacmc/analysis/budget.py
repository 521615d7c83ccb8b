"""Error budget: each error source's part of each final mean-square error.

The truth model is linear in its sources (:data:`tacmc.analysis.truth_model.SOURCES`: each
initial quantity and each noise belongs to one), so the covariance analysis run with one
source alone (the others' initial moments, noises and deterministic inputs scaled to zero)
gives that source's mean-square error E[e²]_s. Random sources are independent and their
parts add. Deterministic sources — a fixed slave bias, μ's mean, the uncompensated arm, a
latency — give every realisation the same error m_s, and E[(Σ m_s)²] ≠ Σ m_s²: what is left,
total − Σ_s E[e²]_s, is the row ``interaction`` (the cross terms 2 m_s m_r of the
deterministic sources, averaged over the motion samples; zero when every source is random).
Shares are E[e²]_s / total and, with that row, sum to 1 to round-off.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from tacmc.analysis import covariance
from tacmc.analysis import truth_model as tm

INTERACTION = "interaction"


def run(study, n_samples: int = 16, seed: int = 0, t_s: float | None = None) -> pd.DataFrame:
    """budget.parquet of a study at time ``t_s`` (default: the end): one row per quantity ×
    source (and ``interaction``, and ``total``), columns quantity, source, variance (SI
    units², E[e²]), share, rms_alone (√variance)."""
    su = tm.setup(study)
    mot = tm.motion_samples(study, n_samples, seed)
    prm = tm.params_of(study)
    ns = len(tm.SOURCES)
    weights = jnp.concatenate([jnp.eye(ns), jnp.ones((1, ns))])
    t0 = time.perf_counter()
    fn = jax.jit(jax.vmap(lambda w: covariance.analyse(su, prm, mot, w).mse, in_axes=0))
    mse = np.asarray(jax.block_until_ready(fn(weights)))  # (ns + 1, samples, T_s, n_q)
    wall = time.perf_counter() - t0
    times = (np.arange(mse.shape[2]) + 1) * su.store_every * su.dt
    i = len(times) - 1 if t_s is None else int(np.argmin(np.abs(times - t_s)))
    per = mse[:, :, i, :].mean(axis=1)  # (ns + 1, n_q)
    return table(su.quantities, per[:ns], per[ns], float(times[i]), wall)


def table(quantities, per_source, total, t_s: float, wall_s: float = float("nan")
          ) -> pd.DataFrame:
    """The budget rows from per-source (n_sources, n_q) and total (n_q,) mean-square errors."""
    rows = []
    for q, name in enumerate(quantities):
        tot = float(total[q])
        parts = [float(v) for v in per_source[:, q]]
        inter = tot - sum(parts)
        for src, v in [*zip(tm.SOURCES, parts, strict=True), (INTERACTION, inter),
                       ("total", tot)]:
            rows.append({"quantity": name, "source": src, "variance": v,
                         "share": v / tot if tot > 0 else np.nan,
                         "rms_alone": np.sqrt(v) if v >= 0 else np.nan, "t_s": t_s})
    df = pd.DataFrame(rows)
    df.attrs["wall_s"] = wall_s
    return df
