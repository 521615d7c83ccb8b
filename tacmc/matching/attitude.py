"""Attitude matching (computed-parameter), ENU, rad.

    z_a = φ-angle of Ĉ_s^n against Ĉ_m^n(t − Δt) C_{s0}^m ≈ φ − Ĉ_s^n (μ + θ) − φ_m
    H_a = [0, I, −Ĉ_s^n, −Ĉ_s^n, 0 | 0, 0]
With ``misalignment=large`` the measurement function is :func:`large` (exact in φ). Its noise
is the master's: no cross-covariance; no latency row.
"""

from __future__ import annotations

import jax.numpy as jnp

from tacmc.frames.rotation import attitude_error, exp_so3, log_so3, quat_to_dcm
from tacmc.matching.base import Channel, Context, Rows


def measure(lay, out, c_s0_m):
    """(z (3,), H (3, n)) of one epoch (``out`` an EpochOutput, C_{s0}^m)."""
    c_s_n = quat_to_dcm(out.slave_q)
    ref = quat_to_dcm(out.master_q) @ c_s0_m
    z = attitude_error(c_s_n, ref)
    h = jnp.zeros((3, lay.n))
    h = h.at[:, lay.sl("phi")].set(jnp.eye(3))
    h = h.at[:, lay.sl("mu")].set(-c_s_n).at[:, lay.sl("theta")].set(-c_s_n)
    return z, h


def large(lay, x, c_s_n):
    """The attitude channel's measurement function for a large attitude error φ:

        z_a = log( exp([φ×]) exp(−[(Ĉ_s^n (μ + θ))×]) )

    (C_s^n = exp([φ×]) Ĉ_s^n and the small mounting-plus-flexure rotation M give
    Ĉ_m^n C_{s0}^m Ĉᵀ = exp([φ×]) Ĉ M Ĉᵀ: exact in φ; μ and θ, arcminutes, enter to first
    order, as one rotation. Composing them separately, exp(−[Ĉθ×]) exp(−[Ĉμ×]) as the chain
    does, is exact too, but its second-order difference between μ and θ (~3″) against the
    1″ attitude noise made the unscented filters believe they could tell μ from θ through
    it: μ ended 20–35 % worse than the KF's with σ 10–30 % smaller, measured). Its Jacobian
    at x = 0 is H_a."""
    m = c_s_n @ (x[lay.sl("mu")] + x[lay.sl("theta")])
    return log_so3(exp_so3(x[lay.sl("phi")]) @ exp_so3(-m))


def _rows(ctx: Context) -> Rows:
    z, h = measure(ctx.lay, ctx.out, ctx.c_s0_m)
    if ctx.large:
        def hx(x):
            return large(ctx.lay, x, ctx.c_s_n)
    else:
        def hx(x):
            return h @ x
    return Rows(z, h, ctx.tuning.r["attitude"], hx)


CHANNEL = Channel("attitude", _rows,
                  description="slave attitude against master × nominal mounting, ENU (rad)")
