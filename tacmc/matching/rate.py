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

Increment form (``rate_h = "increment"``, docs/filter.md): the increments of both IMUs over
the interval, as integrated by the two INSs, measured as the change of the slave's attitude
against master × the estimated mounting,

    r(x̂) = φ-angle(Ĉ_s^n, Ĉ_m^n C_{s0}^m exp([μ̂×]) exp([θ̂×])) − φ̂ ≈ G (x − x̂) − φ_m
    G = [0, I, −D̂ exp(−[θ̂×]) J_r(μ̂), −D̂ J_r(θ̂), 0 | 0, 0],  D̂ = Ĉ_m^n C_{s0}^m exp([μ̂×]) exp([θ̂×])
    ν_k = r_k(x̂⁻_k) − r_{k−1}(x̂⁺_{k−1}) = G_k e⁻_k − G_{k−1} e⁺_{k−1} − (φ_m,k − φ_m,k−1)

The slave gyro's noise is in φ only (the slave's increments are the input of the state's
propagation), the master's over the interval is the noise; the engine eliminates
e⁺_{k−1} = Φ⁻¹(e⁻_k − w_k) (:func:`delayed_state`).
"""

from __future__ import annotations

import jax.numpy as jnp

from tacmc.frames.rotation import attitude_error, exp_so3, quat_to_dcm, right_jacobian, skew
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
    if lay.has("eps_m"):  # z_ω holds − C_m^{s0} ε_m
        h = h.at[:, lay.sl("eps_m")].set(-c_s0_m.T)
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


def increment(lay, slave_q, master_q, c_s0_m, x):
    """(r (3,), G (3, n)): the slave attitude q_s^n against master q_m^n × the mounting
    estimated in x, less x's φ, and its Jacobian in the true state at x (``rate_h=increment``).

    With C_s^n = (I − [φ×])⁻¹Ĉ_s^n, Ĉ_m^n = (I − [φ_m×]) C_m^n and the true mounting
    exp([μ×]) exp([θ×]) = exp([μ̂×]) exp([θ̂×]) exp([b×]), b = exp(−[θ̂×]) J_r(μ̂) δμ
    + J_r(θ̂) δθ to first order: r = (φ − φ̂) − D̂ b − φ_m. Linearised at the estimate, not
    at zero: the ½ α × (α × ω) of a 40′ mounting is ten times the master's noise over an
    interval, the error of the estimate is not."""
    c_s_n = quat_to_dcm(slave_q)
    mu, th = x[lay.sl("mu")], x[lay.sl("theta")]
    e_th = exp_so3(th)
    d = quat_to_dcm(master_q) @ c_s0_m @ exp_so3(mu) @ e_th
    r = attitude_error(c_s_n, d) - x[lay.sl("phi")]
    g = jnp.zeros((3, lay.n))
    g = g.at[:, lay.sl("phi")].set(jnp.eye(3))
    g = g.at[:, lay.sl("mu")].set(-d @ e_th.T @ right_jacobian(mu))
    g = g.at[:, lay.sl("theta")].set(-d @ right_jacobian(th))
    return r, g


def delayed_state(r_now, g_now, r_prev, g_prev, phi, phi_back, qd, r_master, x_prior):
    """The increment-form row as an ordinary measurement of the prior state with noise
    correlated to the process noise (Brown & Hwang's delayed-state measurement).

    ν = r_now − r_prev = G_k e⁻ − G_{k−1} e⁺_{k−1} + n with e⁻ = Φ e⁺_{k−1} + w, hence
    ν = (G_k − A) e⁻ + A w + n, A = G_{k−1} Φ⁻¹: H = G_k − A, R = A Q_d Aᵀ + R_m,
    C = E[e⁻ (A w + n)ᵀ] = Q_d Aᵀ. Returns (z, H, R, C) with z = ν + H x̂⁻, so that a filter's
    z − H x̂⁻ is ν. Exact for the linear model: e⁺_{k−1} and the earlier rows' noise are
    independent of w and n. ``phi_back``: the transition over −T, the approximate Φ⁻¹ that
    :func:`left_solve` refines."""
    a = left_solve(g_prev, phi, phi_back)
    h = g_now - a
    return (r_now - r_prev) + h @ x_prior, h, a @ qd @ a.T + jnp.diag(r_master), qd @ a.T


# refinement sweeps of left_solve: its error shrinks by ε = ‖I − ΦX‖ per sweep, ε ≈ 1.5e-12
# for the default 0.1 s interval and 1.5e-8 at 1 s (the second-order series over −T against
# the inverse of the one over T; the flexure blocks are exact): three leave ε⁴
REFINE_SWEEPS = 3


def left_solve(g, phi, x_inv, sweeps: int = REFINE_SWEEPS):
    """A with A Φ = G (G (m, n), Φ (n, n)) by iterative refinement from an approximate inverse
    X ≈ Φ⁻¹: A₀ = G X, A ← A + (G − A Φ) X. Each sweep is two m × n by n × n products (no
    n × n elimination: the m = 3 rows of an increment row are all that is solved for); the
    error of A shrinks by ‖I − ΦX‖ per sweep."""
    a = g @ x_inv
    for _ in range(sweeps):
        a = a + (g - a @ phi) @ x_inv
    return a


def _rows(ctx: Context) -> Rows:
    z, h = measure(ctx.lay, ctx.out, ctx.dt, ctx.c_s0_m, ctx.paper_h)
    return Rows(z, h, ctx.tuning.r["rate"], lambda x: h @ x)


def _delay_row(ctx: Context):
    return ctx.c_s0_m.T @ ((ctx.master_rate - ctx.master_rate_prev) / ctx.dt)


CHANNEL = Channel("rate", _rows,
                  noise_cross=lambda ctx: noise_cross(ctx.lay, ctx.tuning, ctx.c_s_n, ctx.f_n,
                                                      ctx.dt),
                  delay_row=_delay_row, increment=increment, needs_master_imu=True,
                  supersedes_in_increment_form=("attitude",),
                  description="slave − mapped master angular rate, slave axes (rad/s)")
