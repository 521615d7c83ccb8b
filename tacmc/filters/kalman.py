"""Kalman filter primitives on NamedTuple state: predict (optionally with a fading factor),
Joseph-form update, NEES.

Pure functions for one realisation (batch with vmap). The covariance is symmetrised after
every step. ``diverged`` is sticky: set when P or x stop being finite or P stops being
positive definite; from then on the realisation's estimate is frozen, so it never turns the
ensemble statistics into NaN — the engine excludes and counts it. Predict and update check
the necessary conditions (x and P finite, a positive diagonal: what a propagation
ΦPΦᵀ + Q_d or an update can lose to round-off or a bad Q_d); the full check (P's Cholesky
factor finite: JAX reports a failed factorisation as NaN rather than raising) is the
engine's, at every stored epoch, where the NEES reads the same factor
(:func:`tacmc.mc.engine.build`, ``stored_check``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from tacmc.filters import linalg


class KfState(NamedTuple):
    x: Array  # (n,) state estimate
    p: Array  # (n, n) covariance
    diverged: Array  # () bool, sticky


def init(x0, p0) -> KfState:
    return KfState(x0, p0, jnp.zeros((), dtype=bool))


def _sym(p):
    return 0.5 * (p + p.T)


def healthy_factor(x, chol) -> Array:
    """Finite x, and a finite Cholesky factor of P (P positive definite)."""
    return jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(chol))


def plausible(x, p) -> Array:
    """The necessary conditions for a covariance, without a factorisation: x and P finite,
    diag(P) > 0."""
    return jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(p)) & jnp.all(jnp.diag(p) > 0)


def predict(s: KfState, phi, qd, fading=None) -> KfState:
    """x⁻ = Φx, P⁻ = λ ΦPΦᵀ + Q_d; ``fading`` λ ≥ 1 (None: the plain KF, λ = 1)."""
    x = phi @ s.x
    pp = phi @ s.p @ phi.T
    if fading is not None:
        pp = fading * pp
    p = _sym(pp + qd)
    return freeze(s, x, p, plausible(x, p))


def fading_factor(s: KfState, phi, qd, z, h, r, innov_cov, k, forgetting,
                  max_factor, threshold):
    """Adaptive fading factor of the fading-memory KF (Xia et al.'s suboptimal rule, gated).

    With the innovation ν = z − HΦx of this epoch, its running covariance
    C_k = (1 − d_k) C_{k−1} + d_k ννᵀ, d_k = (1 − b)/(1 − b^{k+1}) (Sage–Husa weights,
    forgetting factor b; C_0 = ν₀ν₀ᵀ), N = C_k − HQ_dHᵀ − R and M = HΦPΦᵀHᵀ, the factor
    is λ = clip(tr N / tr M, 1, max_factor) — but only while the innovations are
    significantly larger than the filter predicts, tr(S⁻¹C_k)/m > ``threshold`` with
    S = M + HQ_dHᵀ + R; otherwise λ = 1. (Ungated, the single-epoch noise of tr N, large
    against tr M when R dominates, keeps λ > 1 half the time and the filter forgets its
    constants: measured, μ 68′ instead of 3′.) ``k``: epochs so far (0-based).
    Returns (λ, C_k).
    """
    nu = z - h @ (phi @ s.x)
    d = (1.0 - forgetting) / (1.0 - forgetting ** (k + 1.0))
    c = (1.0 - d) * innov_cov + d * jnp.outer(nu, nu)
    hqr = h @ qd @ h.T + r
    m_mat = h @ phi @ s.p @ phi.T @ h.T
    s_mat = _sym(m_mat + hqr)
    nis = jnp.trace(linalg.cho_solve_unrolled(linalg.cholesky_unrolled(s_mat), c)) / z.shape[0]
    tr_m = jnp.trace(m_mat)
    ratio = jnp.where(tr_m > 0, jnp.trace(c - hqr) / jnp.where(tr_m > 0, tr_m, 1.0), 1.0)
    lam = jnp.where(nis > threshold, jnp.clip(ratio, 1.0, max_factor), 1.0)
    return lam, c


def gain(p, h, r, c=None) -> tuple[Array, Array]:
    """K = (P Hᵀ + C) S⁻¹ with S = HPHᵀ + R (+ HC + CᵀHᵀ), through the Cholesky factor of S
    (no explicit inverse; S is m × m, m the rows of a scheme, factorised and solved in
    elementwise operations unrolled over m: no LAPACK call per realisation); returns
    (K, lower Cholesky factor of S)."""
    pht = p @ h.T
    if c is not None:
        pht = pht + c
        s_mat = _sym(h @ pht + c.T @ h.T + r)
    else:
        s_mat = _sym(h @ pht + r)
    chol = linalg.cholesky_unrolled(s_mat)
    return linalg.cho_solve_unrolled(chol, pht.T).T, chol


def update(s: KfState, z, h, r, c=None) -> tuple[KfState, Array]:
    """Joseph-form update with measurement z = H x + v, v ~ N(0, R).

    ``c`` (n×m, optional) is the cross-covariance E[e⁻ vᵀ] of the prior error e⁻ = x − x̂⁻
    with the measurement noise: non-zero when the same sensor noise drives the state over
    the last interval and sits in z (e.g. the slave gyro noise in φ and in rate matching;
    Simon, *Optimal State Estimation*, §7.1). Then S = HPHᵀ + R + HC + CᵀHᵀ,
    K = (PHᵀ + C) S⁻¹ and P⁺ = (I−KH)P(I−KH)ᵀ + KRKᵀ − (I−KH)CKᵀ − KCᵀ(I−KH)ᵀ, which is
    the covariance of e⁺ = (I−KH)e⁻ − Kv for any K. ``c=None`` is the ordinary update.

    Returns the new state (checked for the necessary conditions, :func:`plausible`; the
    engine factorises P at the stored epochs) and the normalised innovation squared
    νᵀ S⁻¹ ν.
    """
    nu = z - h @ s.x
    k, chol = gain(s.p, h, r, c)
    # (I−KH)P(I−KH)ᵀ as AP = P − K(HP), then AP − (APHᵀ)Kᵀ: products of rank m, not n × n
    ap = s.p - k @ (h @ s.p)
    p = ap - (ap @ h.T) @ k.T + (k @ r) @ k.T
    if c is not None:
        cross = (c - k @ (h @ c)) @ k.T  # (I−KH) C Kᵀ
        p = p - cross - cross.T
    p = _sym(p)
    x = s.x + k @ nu
    w = linalg.solve_lower_unrolled(chol, nu)
    return freeze(s, x, p, plausible(x, p)), w @ w


def transform_block(p, j, sl: slice):
    """G P Gᵀ for G the identity but for its diagonal block G[sl, sl] = j (k × k): the rows
    and columns of the block transformed, O(k n²) instead of two n × n products."""
    p = p.at[sl, :].set(j @ p[sl, :])
    return p.at[:, sl].set(p[:, sl] @ j.T)


def freeze(old: KfState, x, p, ok) -> KfState:
    """The new (x, P) where ``ok`` and not diverged before; else the old ones, diverged."""
    ok = ok & ~old.diverged
    return KfState(jnp.where(ok, x, old.x), jnp.where(ok, p, old.p), ~ok)


def nees(err, p) -> Array:
    """eᵀ P⁻¹ e for estimation error e = x̂ − x."""
    return nees_factor(err, linalg.cholesky(p))


def nees_factor(err, chol) -> Array:
    """eᵀ P⁻¹ e from the lower Cholesky factor of P."""
    w = linalg.solve_lower(chol, err)
    return w @ w
