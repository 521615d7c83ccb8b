"""Angular-rate matching (measured-parameter), slave axes, rad/s, from angle increments summed
over the filter interval T.

    z_ω = ΣΔθ_s/T − C_m^{s0} ΣΔθ_m/T ≈ [ω̄_s×](μ + θ) + θ̇ + ε
    H_ω = [0, 0, [ω̄_s×], [ω̄_s×], I − ½T[ω̄_s×] | I, 0]   (rate_h = "nominal", derived
          through the nominal mounting: no φ column)
    H_ω = [0, [ω̄_s×], [ω̄_s×], [ω̄_s×], … | …]          (rate_h = "paper", the paper's eq. 4
          H; its φ column is a model of the mapping through the slave's own attitude: keep φ
          open-loop with it, feeding φ back leaves z_ω unchanged and the loop runs away)
    with ω̄_s = C_m^{s0} ΣΔθ_m / T (z_ω sees θ at the interval's mean time, θ − θ̇ T/2).
Latency row: ∂z_ω/∂Δ = C_m^{s0} ω̇_m.

Shared noise: the slave gyro's white noise n_g (density q_g) is in z_ω as (1/T)∫n_g and in
the state as w_φ = −Ĉ∫n_g (and, through the tilt, w_δv = −[f^n×]Ĉ∫n_g(t_k − s)ds); the
flexure's driving noise η (density q_θ) is in z_ω through θ̇_mean − θ̇_k =
−(1/T)∫η(s)(s − t_{k−1})ds and in w_θ̇ ≈ ∫η, w_θ ≈ ∫η(t_k − s)ds. Hence C = E[e⁻ vᵀ]:
C_φ = −Ĉ diag(q_g), C_δv = −[f^n×]Ĉ diag(q_g) T/2, C_θ̇ = −diag(q_θ) T/2, C_θ = −diag(q_θ) T²/6.
"""

from __future__ import annotations

import jax.numpy as jnp

from tacmc.frames.rotation import skew
from tacmc.matching.base import Channel, Context, Rows
from tacmc.truth import flexure


def measure(lay, out, dt, c_s0_m, paper_form: bool):
    """(z (3,), H (3, n)) from one epoch's summed increments (``out``), interval dt (s)."""
    w_s = out.slave_dtheta / dt
    w_ref = c_s0_m.T @ (out.master_dtheta / dt)
    z = w_s - w_ref
    k = skew(w_ref)
    h = jnp.zeros((3, lay.n))
    h = h.at[:, lay.sl("mu")].set(k).at[:, lay.sl("theta")].set(k)
    # z_ω sees θ at the interval's mean time, θ(t) − θ̇ T/2, not at its end
    h = h.at[:, lay.sl("theta_dot")].set(jnp.eye(3) - 0.5 * dt * k)
    if paper_form:
        h = h.at[:, lay.sl("phi")].set(k)
    if lay.has("eps"):
        h = h.at[:, lay.sl("eps")].set(jnp.eye(3))
    return z, h


def noise_cross(lay, tun, c_s_n, f_n, dt):
    """C = E[e⁻ vᵀ] (n×3) of the prior error with the rate channel's noise."""
    c = jnp.zeros((lay.n, 3))
    cq = c_s_n @ jnp.diag(tun.shared_gyro)
    c = c.at[lay.sl("phi")].set(-cq).at[lay.sl("dv")].set(-skew(f_n) @ cq * (dt / 2))
    if tun.flexure_shared:
        q_th = flexure.noise_density(tun.q.flexure)
        c = c.at[lay.sl("theta_dot")].set(-jnp.diag(q_th) * (dt / 2))
        c = c.at[lay.sl("theta")].set(-jnp.diag(q_th) * (dt**2 / 6))
    return c


def _rows(ctx: Context) -> Rows:
    z, h = measure(ctx.lay, ctx.out, ctx.dt, ctx.c_s0_m, ctx.paper_h)
    return Rows(z, h, ctx.tuning.r["rate"], lambda x: h @ x)


def _delay_row(ctx: Context):
    return ctx.c_s0_m.T @ ((ctx.master_rate - ctx.master_rate_prev) / ctx.dt)


CHANNEL = Channel("rate", _rows,
                  noise_cross=lambda ctx: noise_cross(ctx.lay, ctx.tuning, ctx.c_s_n, ctx.f_n,
                                                      ctx.dt),
                  delay_row=_delay_row, needs_master_imu=True,
                  description="slave − mapped master angular rate, slave axes (rad/s)")
