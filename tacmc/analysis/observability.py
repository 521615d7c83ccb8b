"""Observability: how far each state's uncertainty falls, per matching scheme, and which
directions of the state space the measurements leave unobserved.

From the filter's own model alone (its Riccati recursion on the true kinematics of the
motion samples, :mod:`tacmc.analysis.truth_model`), two covariances propagate side by side:
P(t), with the scheme's updates, and Σ(t), the same model without any update (the prior
carried forward with its process noise). Per state:

* σ(t)/σ(0) — the filter's σ against its initial σ (RMS over the motion samples);
* σ(t)/σ_Σ(t) — against what it would be with no measurement at all (a state driven by
  process noise, θ, has σ_Σ at its stationary value: this ratio says how much the
  measurements pin it down now).

Directions: the normalised covariance P̄ = L⁻¹ P L⁻ᵀ with Σ = L Lᵀ has eigenvalues
λ ∈ (0, 1]: 1/λ − 1 is the information the measurements added along that direction, in
units of the unaided uncertainty. λ near 1 is a direction the scheme does not observe; its
eigenvector, mapped back (L v, normalised), says which states it mixes (e.g. μ − θ).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from tacmc.analysis import covariance
from tacmc.analysis import truth_model as tm
from tacmc.filters import kalman

SCHEMES = ("vel", "vel_rate", "vel_att")


class Riccati(NamedTuple):
    sigma: jax.Array  # (T_s, n) filter σ
    sigma_prior: jax.Array  # (T_s, n) σ of the unaided propagation
    p: jax.Array  # (n, n) final P
    s: jax.Array  # (n, n) final Σ


def riccati(su: tm.Setup, mot, prm: tm.Params) -> Riccati:
    """The filter's P and the unaided Σ of one motion sample, stored every store_every."""
    nf = su.flay.n
    k0 = tm.kinematics(su, mot, prm, jnp.zeros(()))
    p0 = covariance.filter_p0(su, k0, prm)

    def epoch(carry, kk):
        p, s = carry
        t = kk * su.dt
        fe = tm.filter_epoch(su, tm.kinematics(su, mot, prm, t), prm)
        prior = kalman.predict(kalman.init(jnp.zeros(nf), p), fe.phi, fe.qd)
        post = kalman.update(prior, jnp.zeros(fe.h.shape[0]), fe.h, fe.r, fe.cross)[0]
        p_new = post.p
        if su.latency:
            p_new = jnp.where(t > su.skip_until, p_new, prior.p)
        s_new = fe.phi @ s @ fe.phi.T + fe.qd
        return (p_new, 0.5 * (s_new + s_new.T)), None

    def block(carry, b):
        carry, _ = jax.lax.scan(epoch, carry, b * su.store_every + 1 + jnp.arange(su.store_every))
        p, s = carry
        return carry, (jnp.sqrt(jnp.diag(p)), jnp.sqrt(jnp.diag(s)))

    (p, s), (sig, sig_s) = jax.lax.scan(block, (p0, p0), jnp.arange(su.n_epochs // su.store_every))
    return Riccati(sig, sig_s, p, s)


def with_scheme(study, scheme: str):
    """The study with matching scheme ``scheme`` (its channels from conf/matching)."""
    return dataclasses.replace(study, filter=dataclasses.replace(study.filter, matching=scheme,
                                                                 channels=[]))


def run(study, schemes=SCHEMES, n_samples: int = 16, seed: int = 0, n_directions: int = 4):
    """(observability.parquet, directions table) of a study for each matching scheme.

    observability: scheme, t_s, quantity, sigma_filter, sigma_ratio (σ/σ(0)),
    sigma_vs_unaided (σ/σ_Σ). directions: scheme, rank, lambda (posterior/unaided variance
    ratio along it), and the direction's components per quantity (unit vector in the
    state's SI units scaled by Σ, i.e. L v normalised)."""
    rows, dirs = [], []
    prm = tm.params_of(study)
    for scheme in schemes:
        st = with_scheme(study, scheme)
        su = tm.setup(st)
        mot = tm.motion_samples(st, n_samples, seed)
        r = jax.jit(jax.vmap(lambda mo, su=su: riccati(su, mo, prm)))(mot)
        sig = np.sqrt((np.asarray(r.sigma) ** 2).mean(axis=0))
        sig_s = np.sqrt((np.asarray(r.sigma_prior) ** 2).mean(axis=0))
        p0 = np.asarray(jax.vmap(lambda mo, su=su: covariance.filter_p0(
            su, tm.kinematics(su, mo, prm, jnp.zeros(())), prm))(mot))
        sig0 = np.sqrt((np.diagonal(p0, axis1=1, axis2=2)).mean(axis=0))
        t_s = (np.arange(sig.shape[0]) + 1) * su.store_every * su.dt
        nq = len(su.quantities)
        rows.append(pd.DataFrame({
            "scheme": scheme, "t_s": np.repeat(t_s, nq),
            "quantity": np.tile(np.asarray(su.quantities, dtype=object), len(t_s)),
            "sigma_filter": sig.reshape(-1), "sigma_ratio": (sig / sig0).reshape(-1),
            "sigma_vs_unaided": (sig / sig_s).reshape(-1)}))
        lam, vec = unobserved(np.asarray(r.p).mean(axis=0), np.asarray(r.s).mean(axis=0))
        for rank in range(min(n_directions, len(lam))):
            d = {"scheme": scheme, "rank": rank, "lambda": float(lam[rank])}
            d.update({q: float(vec[i, rank]) for i, q in enumerate(su.quantities)})
            dirs.append(d)
    return pd.concat(rows, ignore_index=True), pd.DataFrame(dirs)


def unobserved(p: np.ndarray, s: np.ndarray):
    """Eigenvalues λ (descending: least observed first) of P̄ = L⁻¹ P L⁻ᵀ, Σ = L Lᵀ, and the
    directions L v, each normalised to unit length, as columns."""
    lo = np.linalg.cholesky(s)
    pb = np.linalg.solve(lo, np.linalg.solve(lo, p).T)
    lam, v = np.linalg.eigh(0.5 * (pb + pb.T))
    order = np.argsort(lam)[::-1]
    d = lo @ v[:, order]
    return lam[order], d / np.linalg.norm(d, axis=0)


def halving_times(obs: pd.DataFrame) -> pd.DataFrame:
    """Time to halve σ: per quantity (rows, state order) × scheme (columns) the first stored
    time (s) with σ(t)/σ(0) ≤ ½; NaN where σ never halves."""
    cells = {}
    for (scheme, q), g in obs.groupby(["scheme", "quantity"], sort=False):
        hit = g.loc[g["sigma_ratio"] <= 0.5, "t_s"]
        cells.setdefault(scheme, {})[q] = float(hit.iloc[0]) if len(hit) else np.nan
    return pd.DataFrame(cells)
