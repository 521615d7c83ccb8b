"""Specific-force matching (measured-parameter), slave axes, m/s², from velocity increments
summed over the interval, the master's mapped through the nominal mounting and, with
lever_arm_compensation, corrected by the rigid lever-arm acceleration over the interval,
(Δω/T)×r₀ + ω̄×(ω̄×r₀) (Δω: change of the master rate over the interval, ω̄ = ΣΔθ_m/T):

    z_f = ΣΔv_s/T − C_m^{s0}(ΣΔv_m/T + [lever-arm term]) ≈ [f̄_s×](μ + θ) + ∇ + …
    H_f = [0, 0, [f̄_s×], [f̄_s×], 0 | 0, I],   f̄_s = C_m^{s0} ΣΔv_m/T
(the flexure-induced lever-arm acceleration and θ̈×r₀ are not modelled: they show as error).

Shared noise: the slave accelerometer's white noise n_a (density q_a) is in z_f as
(1/T)∫n_a and in w_δv = Ĉ∫n_a: C_δv = Ĉ diag(q_a). No latency row.
"""

from __future__ import annotations

import jax.numpy as jnp

from tacmc.frames.rotation import skew
from tacmc.matching.base import Channel, Context, Rows


def measure(lay, out, dt, c_s0_m, r0, master_rate, master_rate_prev, compensate: bool):
    """(z (3,), H (3, n)) of one epoch; master rates now and one interval earlier (rad/s)."""
    f_m = out.master_dv / dt
    if compensate:
        w_bar = out.master_dtheta / dt
        f_m = f_m + jnp.cross((master_rate - master_rate_prev) / dt, r0) + jnp.cross(
            w_bar, jnp.cross(w_bar, r0))
    f_ref = c_s0_m.T @ f_m
    z = out.slave_dv / dt - f_ref
    k = skew(f_ref)
    h = jnp.zeros((3, lay.n))
    h = h.at[:, lay.sl("mu")].set(k).at[:, lay.sl("theta")].set(k)
    if lay.has("nabla"):
        h = h.at[:, lay.sl("nabla")].set(jnp.eye(3))
    if lay.has("dr"):  # the lever-arm acceleration of δr, ω̇×δr + ω×(ω×δr)
        w_bar = out.master_dtheta / dt
        w_dot = (master_rate - master_rate_prev) / dt
        h = h.at[:, lay.sl("dr")].set(c_s0_m.T @ (skew(w_dot) + skew(w_bar) @ skew(w_bar)))
    return z, h


def noise_cross(lay, tun, c_s_n):
    """C = E[e⁻ vᵀ] (n×3) of the prior error with the specific-force channel's noise."""
    return jnp.zeros((lay.n, 3)).at[lay.sl("dv")].set(c_s_n @ jnp.diag(tun.shared_accel))


def _rows(ctx: Context) -> Rows:
    z, h = measure(ctx.lay, ctx.out, ctx.dt, ctx.c_s0_m, ctx.r0, ctx.master_rate,
                   ctx.master_rate_prev, ctx.compensate)
    return Rows(z, h, ctx.tuning.r["specific_force"], lambda x: h @ x)


CHANNEL = Channel("specific_force", _rows,
                  noise_cross=lambda ctx: noise_cross(ctx.lay, ctx.tuning, ctx.c_s_n),
                  needs_master_imu=True,
                  description="slave − mapped master specific force, slave axes (m/s²)")
