"""Velocity matching (computed-parameter), ENU, m/s.

    z_v = v̂_s − v̂_m(t − Δt) − [Ĉ_m^n (ω̂_em × r₀)]         (bracket: lever_arm_compensation)
        ≈ δv (+ C_m^n(ω_em × r) uncompensated, + flexure lever arm, − master error)
    H_v = [I, 0, 0, H_θ, H_θ̇]; H_θ = −C_m^n[ω×][r₀×]C_{s0}^m, H_θ̇ = −C_m^n[r₀×]C_{s0}^m only
    in the ``integrated`` model (paper's ref. [7]: flexure-induced lever arm r = r₀ + θ^m×r₀,
    its velocity C_m^n(ω×δr + δṙ)); zero otherwise. With lever-arm states,
    H_δr = C_m^n[ω_em×]. Latency row: ∂z_v/∂Δ = a^n, the slave's acceleration.
Its noise is the master's (independent of the slave's state noise): no cross-covariance.
"""

from __future__ import annotations

import jax.numpy as jnp

from tacmc.frames import earth
from tacmc.frames.rotation import quat_to_dcm, skew
from tacmc.matching.base import Channel, Context, Rows


def measure(lay, out, master_rate, r0, c_s0_m, compensate: bool, integrated: bool):
    """(z (3,), H (3, n)) of one epoch: ``out`` an EpochOutput, master rate (rad/s, master
    axes), surveyed arm r₀ (m, master axes), nominal mounting C_{s0}^m."""
    c_m_n = quat_to_dcm(out.master_q)
    z = out.slave_v - out.master_v
    # the lever-arm velocity relative to the earth uses ω_em = ω_im − ω_ie (the earth-rate
    # part, ~1e-3 m/s on 15 m, is not white: it biased the tilt and the gyro-bias states)
    w_em = master_rate - c_m_n.T @ earth.omega_ie_n(out.slave_llh)
    if compensate:
        z = z - c_m_n @ jnp.cross(w_em, r0)
    h = jnp.zeros((3, lay.n))
    h = h.at[:, lay.sl("dv")].set(jnp.eye(3))
    if integrated:
        h = h.at[:, lay.sl("theta")].set(-c_m_n @ skew(w_em) @ skew(r0) @ c_s0_m)
        h = h.at[:, lay.sl("theta_dot")].set(-c_m_n @ skew(r0) @ c_s0_m)
    if lay.has("dr"):  # C_m^n(ω_em × δr): the arm the compensation missed
        h = h.at[:, lay.sl("dr")].set(c_m_n @ skew(w_em))
    return z, h


def _rows(ctx: Context) -> Rows:
    z, h = measure(ctx.lay, ctx.out, ctx.master_rate, ctx.r0, ctx.c_s0_m, ctx.compensate,
                   ctx.integrated)
    return Rows(z, h, ctx.tuning.r["velocity"], lambda x: h @ x)


CHANNEL = Channel("velocity", _rows, delay_row=lambda ctx: ctx.accel_n,
                  description="slave − master velocity, ENU (m/s)")
