"""Ship flexure θ(t): an independent second-order Gauss–Markov process per axis
(docs/conventions.md §4; the model and its exact discretisation below).

θ (rad) is the small flexure rotation of the slave mounting, **expressed in slave axes**
(three components, one per slave axis); θ̇ (rad/s) is its rate in the same axes, the term
that enters the slave gyro truth ``ω_s = C_m^s ω_m + θ̇``. Each axis obeys

    θ̈ + 2β θ̇ + β² θ = w,    E[w(t) w(t')] = q δ(t − t'),
    β = 2.146 / τ  (1/s),     q = 4 β³ σ²  (rad²/s³),

with stationary moments ``Var θ = σ²``, ``Var θ̇ = β² σ²``, ``E[θ θ̇] = 0`` and
autocorrelation ``R(Δ) = σ² (1 + β|Δ|) e^(−β|Δ|)``, which equals σ²/e at Δ = τ (hence 2.146).

The per-axis state is ``x = [θ, θ̇]``; the continuous model is ``ẋ = A x + G w`` with
``A = [[0, 1], [−β², −2β]]``, ``G = [0, 1]ᵀ``. The discretisation for a step T is exact:

    Φ   = e^(−βT) [[1 + βT, T], [−β² T, 1 − βT]],
    Q_d = q [[I₂, I₁ − βI₂], [I₁ − βI₂, I₀ − 2βI₁ + β²I₂]],   I_k = ∫₀ᵀ s^k e^(−2βs) ds.

Numerically, Q_d is evaluated in the algebraically identical, cancellation-free form (with
x = βT, y = 2x = aT)

    Q₁₁ = σ² (1 − e^(−y)(1 + y + y²/2))      (series in y for small y: ≈ σ² y³/6),
    Q₁₂ = 2 β σ² x² e^(−y),
    Q₂₂ = β² σ² ((1 − e^(−y)) + e^(−y) y (1 − y/2)),

which is also ``P − Φ P Φᵀ`` for the stationary ``P = diag(σ², β²σ²)``. The textbook closed
forms of I₁, I₂ lose about log10(1/(aT)^(k+1)) digits at small aT (≈ 10 digits for I₂ at
100 Hz with τ = 60 s, aT ≈ 7e-4), and ``Q₁₂ = q(I₁ − βI₂)`` cancels to O(e^(−aT)) for aT ≫ 1;
:func:`integrals` provides I₀, I₁, I₂ in a safe form (power series for aT < 1) for reference
and tests, and the tests pin Q_d against both it and a Van Loan matrix exponential.

Everything is a pure function of NamedTuples of arrays, float64, jit/vmap-safe (no Python
control flow on traced values). Axis index is the leading dimension of size 3. σ = 0 turns
flexure off: ``chol_q`` is exactly zero, and a state started by :func:`init` stays exactly
zero. τ must be positive (also when σ = 0).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

BETA_TAU = 2.146  # β τ: the root of (1 + x) e^(−x) = 1/e, i.e. R(τ) = σ²/e

# Below this aT the series forms are used (and above it the closed forms, which lose at most
# ~1 digit there). 24 series terms reach double precision for y ≤ 1 (1/24! ≈ 1.6e-24).
_SERIES_Y = 1.0
_N_SERIES = 24


class FlexureParams(NamedTuple):
    """Per-axis flexure parameters (slave axes).

    sigma: (3,) rad, stationary 1σ of θ per axis (0 turns that axis off).
    tau:   (3,) s, correlation time per axis (> 0): autocorrelation is σ²/e at lag τ.
    """

    sigma: Array
    tau: Array


class FlexureState(NamedTuple):
    """Flexure state in slave axes.

    theta:     (3,) rad, flexure angle.
    theta_dot: (3,) rad/s, flexure rate.
    """

    theta: Array
    theta_dot: Array


class FlexureDiscrete(NamedTuple):
    """Exact discretisation for one step dt (s), per axis on x = [θ (rad), θ̇ (rad/s)].

    phi:    (3, 2, 2) transition matrices (dimensionless / s / 1/s entries).
    chol_q: (3, 2, 2) lower Cholesky factors of Q_d = E[ν νᵀ] of the step noise ν
            (units of x); exactly zero where σ = 0.
    """

    phi: Array
    chol_q: Array


def beta(params: FlexureParams) -> Array:
    """β = 2.146 / τ (1/s), (3,)."""
    return BETA_TAU / jnp.asarray(params.tau, dtype=jnp.float64)


def noise_density(params: FlexureParams) -> Array:
    """q = 4β³σ² (rad²/s³), (3,): the density of the white noise driving θ̈."""
    return 4.0 * beta(params) ** 3 * jnp.asarray(params.sigma, dtype=jnp.float64) ** 2


def _series(y: Array, k: int) -> Array:
    """S_k(y) = Σ_{m≥0} k! yᵐ/(m+k)! = 1 + y/(k+1) (1 + y/(k+2) (...)), by Horner (y < 1)."""
    acc = jnp.ones_like(y)
    for m in range(k + _N_SERIES, k, -1):
        acc = 1.0 + acc * y / m
    return acc


def _closed_tail(y: Array, k: int) -> Array:
    """1 − e^(−y) Σ_{n<k} yⁿ/n!  (direct form; used for y ≥ 1 only)."""
    partial = jnp.zeros_like(y)
    term = jnp.ones_like(y)
    for n in range(k):
        partial = partial + term
        term = term * y / (n + 1)
    return 1.0 - jnp.exp(-y) * partial


def _exp_tail(y: Array, k: int) -> Array:
    """P(k, y) = 1 − e^(−y) Σ_{n<k} yⁿ/n! (regularised lower incomplete gamma), y ≥ 0.

    Series ``e^(−y) yᵏ/k! S_k(y)`` for y < 1 (no cancellation), direct form otherwise.
    """
    small = y < _SERIES_Y
    ys = jnp.where(small, y, 0.0)
    yl = jnp.where(small, 1.0, y)
    series = jnp.exp(-ys) * ys**k / math.factorial(k) * _series(ys, k)
    return jnp.where(small, series, _closed_tail(yl, k))


def integrals(a: Array, t: Array) -> tuple[Array, Array, Array]:
    """I_k = ∫₀ᵗ s^k e^(−a s) ds for k = 0, 1, 2 (units s^(k+1)), a ≥ 0 (1/s), t ≥ 0 (s).

    Closed forms ``I₀ = (1 − e^(−at))/a``, ``I₁ = (1 − e^(−at)(1 + at))/a²``,
    ``I₂ = (2 − e^(−at)(a²t² + 2at + 2))/a³`` for at ≥ 1; for at < 1 the equivalent
    ``I_k = tᵏ⁺¹ e^(−at) S_{k+1}(at)/(k+1)`` by its power series (exact also for a = 0).
    """
    a = jnp.asarray(a, dtype=jnp.float64)
    t = jnp.asarray(t, dtype=jnp.float64)
    y = a * t
    small = y < _SERIES_Y
    ys = jnp.where(small, y, 0.0)
    yl = jnp.where(small, 1.0, y)
    al = jnp.where(small, 1.0, a)
    out = []
    for k in range(3):
        series = t ** (k + 1) * jnp.exp(-ys) * _series(ys, k + 1) / (k + 1)
        closed = math.factorial(k) * _closed_tail(yl, k + 1) / al ** (k + 1)
        out.append(jnp.where(small, series, closed))
    return out[0], out[1], out[2]


def discretise(params: FlexureParams, dt) -> FlexureDiscrete:
    """Exact Φ and chol(Q_d) for a step dt (s, scalar, may be traced) — see module docstring.

    Q_d = S M S with S = diag(σ, βσ) and the σ-free M = [[f₁, g], [g, f₂]], so
    chol(Q_d) = S chol(M): exactly zero for σ = 0, and no division by σ.
    """
    sigma = jnp.asarray(params.sigma, dtype=jnp.float64)
    b = beta(params)
    t = jnp.asarray(dt, dtype=jnp.float64) * jnp.ones_like(b)
    x = b * t
    y = 2.0 * x
    e = jnp.exp(-x)
    phi = e[..., None, None] * jnp.stack(
        [jnp.stack([1.0 + x, t], -1), jnp.stack([-b * b * t, 1.0 - x], -1)], -2
    )
    ey = jnp.exp(-y)
    f1 = _exp_tail(y, 3)                           # Q₁₁ / σ²
    g = 2.0 * x * x * ey                           # Q₁₂ / (σ · βσ)
    f2 = -jnp.expm1(-y) + ey * y * (1.0 - 0.5 * y)  # Q₂₂ / (βσ)²
    pos = f1 > 0.0
    l11 = jnp.sqrt(f1)
    l21 = jnp.where(pos, g / jnp.where(pos, l11, 1.0), 0.0)
    det = f1 * f2 - g * g
    l22 = jnp.where(pos, jnp.sqrt(jnp.maximum(det, 0.0) / jnp.where(pos, f1, 1.0)),
                    jnp.sqrt(jnp.maximum(f2, 0.0)))
    s1 = sigma
    s2 = b * sigma
    zero = jnp.zeros_like(l11)
    chol = jnp.stack(
        [jnp.stack([s1 * l11, zero], -1), jnp.stack([s2 * l21, s2 * l22], -1)], -2
    )
    return FlexureDiscrete(phi=phi, chol_q=chol)


def process_noise(disc: FlexureDiscrete) -> Array:
    """Q_d = L Lᵀ per axis, (3, 2, 2), from a :class:`FlexureDiscrete`."""
    return disc.chol_q @ jnp.swapaxes(disc.chol_q, -1, -2)


def stationary_cov(params: FlexureParams) -> Array:
    """Stationary covariance of [θ, θ̇] per axis: diag(σ², β²σ²), (3, 2, 2) (rad², rad²/s²)."""
    sigma = jnp.asarray(params.sigma, dtype=jnp.float64)
    b = beta(params)
    v = jnp.stack([sigma**2, (b * sigma) ** 2], -1)
    return v[..., :, None] * jnp.eye(2, dtype=v.dtype)


def init(params: FlexureParams, normals: Array) -> FlexureState:
    """Draw from the stationary distribution: θ = σ n[:, 0], θ̇ = βσ n[:, 1].

    normals: (3, 2) standard normals. Returns a state in slave axes (rad, rad/s).
    """
    sigma = jnp.asarray(params.sigma, dtype=jnp.float64)
    n = jnp.asarray(normals, dtype=jnp.float64)
    return FlexureState(theta=sigma * n[..., 0], theta_dot=beta(params) * sigma * n[..., 1])


def step(disc: FlexureDiscrete, state: FlexureState, normals: Array) -> FlexureState:
    """One exact step: x ← Φ x + chol(Q_d) n per axis. normals: (3, 2) standard normals."""
    xs = jnp.stack([state.theta, state.theta_dot], -1)
    n = jnp.asarray(normals, dtype=jnp.float64)
    new = (jnp.einsum("...ij,...j->...i", disc.phi, xs)
           + jnp.einsum("...ij,...j->...i", disc.chol_q, n))
    return FlexureState(theta=new[..., 0], theta_dot=new[..., 1])


def advance(disc: FlexureDiscrete, theta, theta_dot, normals):
    """:func:`step` on components: θ, θ̇ as :class:`tacmc.frames.vec.V3` (rad, rad/s, slave
    axes), ``normals`` a sequence of 6 standard normals, axis i's pair at 2i, 2i + 1.
    Returns (θ, θ̇) after the step."""
    th, thd = [], []
    for i in range(3):
        x0, x1 = theta[i], theta_dot[i]
        n0, n1 = normals[2 * i], normals[2 * i + 1]
        p, c = disc.phi[i], disc.chol_q[i]
        th.append((p[0, 0] * x0 + p[0, 1] * x1) + (c[0, 0] * n0 + c[0, 1] * n1))
        thd.append((p[1, 0] * x0 + p[1, 1] * x1) + (c[1, 0] * n0 + c[1, 1] * n1))
    return type(theta)(*th), type(theta)(*thd)


def autocorrelation(params: FlexureParams, lag) -> Array:
    """R(lag) = E[θ(t) θ(t+lag)] = σ² (1 + β|lag|) e^(−β|lag|) (rad²), (3,); lag in s."""
    sigma = jnp.asarray(params.sigma, dtype=jnp.float64)
    bl = beta(params) * jnp.abs(jnp.asarray(lag, dtype=jnp.float64))
    return sigma**2 * (1.0 + bl) * jnp.exp(-bl)
