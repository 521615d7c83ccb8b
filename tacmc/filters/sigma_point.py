"""Sigma-point (unscented) filter primitives on the KF's NamedTuple state.

Two point sets, both given as unit points χ_i (rows, in units of the square root of P) with
mean weights w_m and covariance weights w_c, so that a set for (x̄, P) is
X_i = x̄ + L χ_i with P = L Lᵀ (lower Cholesky factor):

* :func:`scaled` — the scaled unscented transform (Julier 2002; van der Merwe's α, β, κ):
  2n + 1 points, 0 and ±√(n+λ) e_i, λ = α²(n+κ) − n, w_m0 = λ/(n+λ),
  w_c0 = w_m0 + 1 − α² + β, w_i = 1/(2(n+λ)).
* :func:`simplex` — the spherical simplex set (Julier 2003): n + 2 points, w_0 chosen in
  [0, 1), w_i = (1 − w_0)/(n + 1); built up dimension by dimension so that every point but
  the centre lies on one sphere, radius √(n/((n + 1) w_1)), with Σ w_i χ_i = 0 and
  Σ w_i χ_i χ_iᵀ = I (tests/filters/test_sigma_point.py checks both). Same weights for mean and
  covariance.

:func:`predict` passes the points through a process function (additive process noise Q_d),
:func:`update` through a measurement function (additive noise R):

    z̄ = Σ w_m Z_i,  P_zz = Σ w_c (Z_i − z̄)(Z_i − z̄)ᵀ + R,  P_xz = Σ w_c (X_i − x̂)(Z_i − z̄)ᵀ
    K = P_xz P_zz⁻¹,  x̂⁺ = x̂ + K(z − z̄),  P⁺ = P − K P_zz Kᵀ

For linear functions both are the KF's equations exactly (up to round-off), whichever the
set. The measurement points are redrawn from the predicted (x̂⁻, P⁻), so Q_d is in them.

Positive definiteness (the safeguard): P is symmetrised after every step, and its square
root is the Cholesky factor of P; where round-off has made P indefinite (the factor is not
finite), the factor of P with its diagonal raised by ``JITTER`` = 1e-9 relative is used
instead. A P for which that fails too (not finite, or truly indefinite) marks the
realisation diverged, sticky, its estimate frozen (as in :mod:`tacmc.filters.kalman`), and the
engine flags and counts it. (The lift is not applied always: on the strongly correlated P of
transfer alignment — φ, μ and θ nearly collinear — even a 1e-12 relative lift moves the
posterior σ by 1e-7 relative within 30 s, measured, where the exact factor agrees with the
KF to 5e-12.)

Factorisations (on CPU a batch of small Cholesky factorisations is a loop over the batch
calling LAPACK, so their number is much of an epoch's cost). The state is a
:class:`FactoredState`: (x, P, diverged) and ``chol``, the Cholesky factor of P exactly as
:func:`tacmc.filters.linalg.cholesky` gives it (NaN where it fails). The full check after a
step factors the new P (:func:`guard`); that factor is kept with P, frozen with it, and is
the one the next set of points needs: the update's points take the predict check's factor
of P⁻, the next epoch's predict takes the factor of P⁺ — or the engine's, which refactors
where it changes P after the step (the φ reset P ← G P Gᵀ) and takes the NEES from the
factor it carries (:mod:`tacmc.filters.base`). The lifted factor is computed only
when some realisation needs it (:func:`square_root`: in a vmapped batch, once for the
batch, only if some factor is not finite). One epoch then factors P twice (the two checks),
three times with the engine's φ reset, where it took seven; the values are those of
factoring P afresh for every use, bit for bit (tests/filters/test_sigma_point.py).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.custom_batching import custom_vmap

from tacmc.filters import kalman, linalg
from tacmc.filters.kalman import _sym

JITTER = 1e-9  # relative diagonal lift of P when its Cholesky factorisation fails


class SigmaPoints(NamedTuple):
    chi: np.ndarray  # (m, n) unit points
    wm: np.ndarray  # (m,) mean weights
    wc: np.ndarray  # (m,) covariance weights


def scaled(n: int, alpha: float = 1.0, beta: float = 2.0, kappa: float = 0.0) -> SigmaPoints:
    """The 2n + 1 scaled unscented points (see the module docstring)."""
    lam = alpha**2 * (n + kappa) - n
    if n + lam <= 0:
        raise ValueError(f"scaled sigma points: n + λ = α²(n + κ) = {n + lam} must be > 0")
    r = np.sqrt(n + lam)
    chi = np.concatenate([np.zeros((1, n)), r * np.eye(n), -r * np.eye(n)])
    wm = np.full(2 * n + 1, 0.5 / (n + lam))
    wm[0] = lam / (n + lam)
    wc = wm.copy()
    wc[0] = wm[0] + 1.0 - alpha**2 + beta
    return SigmaPoints(chi, wm, wc)


def simplex(n: int, w0: float = 0.0) -> SigmaPoints:
    """The n + 2 spherical simplex points with centre weight ``w0`` ∈ [0, 1)."""
    if not 0.0 <= w0 < 1.0:
        raise ValueError(f"simplex sigma points: w0={w0} must be in [0, 1)")
    w1 = (1.0 - w0) / (n + 1)
    chi = np.zeros((n + 2, n))
    # dimension 1: the centre and two points at ∓1/√(2 w₁)
    chi[1, 0] = -1.0 / np.sqrt(2.0 * w1)
    chi[2, 0] = 1.0 / np.sqrt(2.0 * w1)
    for j in range(2, n + 1):  # extend to dimension j (column j − 1)
        a = 1.0 / np.sqrt(j * (j + 1) * w1)
        chi[1:j + 1, j - 1] = -a
        chi[j + 1, j - 1] = j * a
    w = np.concatenate([[w0], np.full(n + 1, w1)])
    return SigmaPoints(chi, w, w.copy())


class FactoredState(NamedTuple):
    """The unscented filters' state: the KF's, and the Cholesky factor of its P."""

    x: Array  # (n,) state estimate
    p: Array  # (n, n) covariance
    diverged: Array  # () bool, sticky
    chol: Array  # (n, n) linalg.cholesky(p): lower Cholesky factor of P, NaN where it fails


def init(x0, p0) -> FactoredState:
    """The state at (x̂₀, P₀), with P₀'s factor."""
    return FactoredState(x0, p0, jnp.zeros((), dtype=bool), linalg.cholesky(p0))


def guard(old: FactoredState, x, p) -> FactoredState:
    """:func:`tacmc.filters.kalman.freeze` with the full check (x finite, the Cholesky factor
    of P finite), keeping the check's factor with the P it is the factor of: the new P's, or
    where the realisation is frozen the old P's."""
    chol = linalg.cholesky(p)
    f = kalman.freeze(old, x, p, kalman.healthy_factor(x, chol))
    return FactoredState(f.x, f.p, f.diverged, jnp.where(f.diverged, old.chol, chol))


def _lifted(p) -> Array:
    """Cholesky factor of P with its diagonal raised by ``JITTER`` relative (the fallback)."""
    return linalg.cholesky(p + jnp.diag(JITTER * jnp.diag(p)))


def _square_root_plain(p, chol) -> Array:
    """What :func:`square_root` computes, written directly: it factors the lifted P always.
    (Its derivative rule, and the definition the batched form is tested against.)"""
    return jnp.where(jnp.all(jnp.isfinite(chol)), chol, _lifted(p))


@custom_vmap
def _square_roots(p, chol) -> Array:
    """:func:`square_root` of a batch (b, n, n) of P and their factors: the lifted factors
    are computed only if some factor of the batch is not finite, and replace those."""
    ok = jnp.all(jnp.isfinite(chol), axis=(-2, -1))  # (b,)
    lifted = jax.lax.cond(jnp.all(ok), lambda: chol, lambda: jax.vmap(_lifted)(p))
    return jnp.where(ok[:, None, None], chol, lifted)


@_square_roots.def_vmap
def _square_roots_rule(axis_size, in_batched, p, chol):
    """Under vmap (a batch of batches): one flat batch, so that the lift is decided once
    for all of it (a lax.cond on a vmapped predicate would run both branches)."""
    p, chol = (a if b else jnp.broadcast_to(a, (axis_size, *a.shape))
               for a, b in zip((p, chol), in_batched, strict=True))
    flat = _square_roots(p.reshape(-1, *p.shape[2:]), chol.reshape(-1, *chol.shape[2:]))
    return flat.reshape(chol.shape), True


@jax.custom_jvp
def square_root(p, chol) -> Array:
    """The square root L of P (n, n) the points are spread with, from its Cholesky factor
    ``chol``: ``chol`` where it is finite, else the factor of P with its diagonal lifted by
    ``JITTER`` relative (NaN where that fails too). Vmapped, the lifted factor is computed
    only when some realisation needs it."""
    return _square_roots(p[None], chol[None])[0]


@square_root.defjvp
def _square_root_jvp(primals, tangents):
    return jax.jvp(_square_root_plain, primals, tangents)


def spread(x, root, sp: SigmaPoints) -> Array:
    """(m, n) sigma points x + L χ_i of (x, P) from a square root L of P (L Lᵀ = P)."""
    return x + jnp.asarray(sp.chi) @ root.T


def points(x, p, sp: SigmaPoints) -> Array:
    """(m, n) sigma points of (x, P), factoring P: x + L χ_i."""
    return spread(x, square_root(p, linalg.cholesky(p)), sp)


def predict(s: FactoredState, fx, qd, sp: SigmaPoints) -> FactoredState:
    """x̂⁻ = Σ w_m f(X_i), P⁻ = Σ w_c (f(X_i) − x̂⁻)(…)ᵀ + Q_d; ``fx`` maps (n,) → (n,).
    The points are spread with the state's factor of P."""
    pts = spread(s.x, square_root(s.p, s.chol), sp)
    y = jax.vmap(fx)(pts)
    wm, wc = jnp.asarray(sp.wm), jnp.asarray(sp.wc)
    x = wm @ y
    d = y - x
    p = _sym((d.T * wc) @ d + qd)
    ok = jnp.all(jnp.isfinite(pts))  # a P whose Cholesky failed gives NaN points
    return guard(s, jnp.where(ok, x, jnp.nan), p)


def update(s: FactoredState, z, hx, r, sp: SigmaPoints, c=None) -> tuple[FactoredState, Array]:
    """Unscented update with z = h(x) + v, v ~ N(0, R) (R an (m, m) matrix); ``hx`` maps
    (n,) → (m,). The points are spread with the state's factor of P (the predict check's,
    of P⁻). Returns the new state and the normalised innovation squared
    (z − z̄)ᵀ P_zz⁻¹ (z − z̄).

    ``c`` (n, m): C = E[e⁻ vᵀ], the noise's cross-covariance with the prior error (a row
    sharing the process noise, or a delayed-state row). v is then jointly Gaussian with x,
    v = Cᵀ P⁻¹ (x − x̂) + v⊥, so Cov(h(x), v) = P_xzᵀ P⁻¹ C and

        P_xz ← P_xz + C,   P_zz ← P_zz + P_xzᵀ P⁻¹ C + Cᵀ P⁻¹ P_xz

    (P_xz, P_zz of the points before the change): for a linear h, P_xzᵀ P⁻¹ = H and these
    are the KF's P H ᵀ + C and H P Hᵀ + R + H C + Cᵀ Hᵀ."""
    root = square_root(s.p, s.chol)
    pts = spread(s.x, root, sp)
    zs = jax.vmap(hx)(pts)
    wm, wc = jnp.asarray(sp.wm), jnp.asarray(sp.wc)
    z_bar = wm @ zs
    dz = zs - z_bar
    dx = pts - s.x
    p_zz = (dz.T * wc) @ dz + r
    p_xz = (dx.T * wc) @ dz
    if c is not None:
        hc = p_xz.T @ linalg.cho_solve(root, c)  # Cov(h(x), v), (m, m)
        p_zz = p_zz + hc + hc.T
        p_xz = p_xz + c
    p_zz = _sym(p_zz)
    chol = linalg.cholesky_unrolled(p_zz)  # m × m: elementwise, no LAPACK call
    k = linalg.cho_solve_unrolled(chol, p_xz.T).T
    nu = z - z_bar
    x = s.x + k @ nu
    p = _sym(s.p - k @ p_zz @ k.T)
    w = linalg.solve_lower_unrolled(chol, nu)
    ok = jnp.all(jnp.isfinite(pts))  # a P whose Cholesky failed gives NaN points
    return guard(s, jnp.where(ok, x, jnp.nan), p), w @ w


def built(sp: SigmaPoints):
    """The unscented filter's init and step for a point set (shared by ukf and ssukf):
    the process through ``EpochModel.fx``, the scheme's measurement through ``hx``."""
    from tacmc.filters.base import Built, Step

    def start(x0, p0, m):
        return init(x0, p0)

    def step(s: FactoredState, e) -> Step:
        prior = predict(s, e.fx, e.qd, sp)
        post, _ = update(prior, e.z, e.hx, e.r, sp, e.cross)
        return Step(prior, post)

    return Built(start, step)


def check_reach(study, lay, radius: float, key: str, remedy: str) -> None:
    """With the large-misalignment model the points' attitude parts are rotation vectors:
    ``radius`` (in σ) × the largest prior attitude σ must stay below 180°."""
    import numpy as np

    from tacmc.filters import tuning
    from tacmc.schema import ConfigError

    f = study.filter
    if f.misalignment != "large":
        return
    sigma_att = float(np.sqrt(np.max(tuning.att_error_var(study.chain)))) * f.p0_sigma_scale
    reach = np.degrees(radius * sigma_att)
    if reach >= 180.0:
        raise ConfigError(f"filter.options.{key}: the sigma points reach {reach:.0f}° of "
                          f"attitude error ({radius:.2f} σ × {np.degrees(sigma_att):.1f}°), "
                          f"beyond the rotation-vector range of 180°; allowed: {remedy} or a "
                          "smaller chain.slave_att_error_deg")
