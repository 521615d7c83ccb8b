"""Matching channels: measurements z and their rows of H from one filter epoch.

A matching scheme is a tuple of channels; ``SCHEMES`` names the usual ones. Every channel
returns ``(z, H)`` with z in SI units, for the error state of :mod:`tacmc.error_model`.

velocity (computed-parameter matching), ENU, m/s:
    z_v = v̂_s − v̂_m(t − Δt) − [Ĉ_m^n (ω̂_em × r₀)]         (bracket: lever_arm_compensation)
        ≈ δv (+ C_m^n(ω_em × r) uncompensated, + flexure lever arm, − master error)
    H_v = [I, 0, 0, H_θ, H_θ̇]; H_θ = −C_m^n[ω×][r₀×]C_{s0}^m, H_θ̇ = −C_m^n[r₀×]C_{s0}^m only
    in the ``integrated`` model (paper's ref. [7]: flexure-induced lever arm r = r₀ + θ^m×r₀,
    its velocity C_m^n(ω×δr + δṙ)); zero otherwise.

rate (measured-parameter matching), slave axes, rad/s, from angle increments summed over
the filter interval T:
    z_ω = ΣΔθ_s/T − C_m^{s0} ΣΔθ_m/T ≈ [ω̄_s×](μ + θ) + θ̇ + ε
    H_ω = [0, 0, [ω̄_s×], [ω̄_s×], I | I, 0]       (rate_h = "nominal", derived through the
          nominal mounting: no φ column)
    H_ω = [0, [ω̄_s×], [ω̄_s×], [ω̄_s×], I | …]     (rate_h = "paper", the paper's eq. 4 H;
          its φ column is a model of the mapping through the slave's own attitude: keep φ
          open-loop with it, feeding φ back leaves z_ω unchanged and the loop runs away)
    with ω̄_s = C_m^{s0} ΣΔθ_m / T.

attitude (computed-parameter matching), ENU, rad:
    z_a = φ-angle of Ĉ_s^n against Ĉ_m^n(t − Δt) C_{s0}^m ≈ φ − Ĉ_s^n (μ + θ) − φ_m
    H_a = [0, I, −Ĉ_s^n, −Ĉ_s^n, 0 | 0, 0]

specific force (measured-parameter matching), slave axes, m/s², from velocity increments
summed over the interval, the master's mapped through the nominal mounting and, with
lever_arm_compensation, corrected by the rigid lever-arm acceleration over the interval,
(Δω/T)×r₀ + ω̄×(ω̄×r₀) (Δω: change of the master rate over the interval, ω̄ = ΣΔθ_m/T):
    z_f = ΣΔv_s/T − C_m^{s0}(ΣΔv_m/T + [lever-arm term]) ≈ [f̄_s×](μ + θ) + ∇ + …
    H_f = [0, 0, [f̄_s×], [f̄_s×], 0 | 0, I],   f̄_s = C_m^{s0} ΣΔv_m/T
(the flexure-induced lever-arm acceleration and θ̈×r₀ are not modelled: they show as error).

Shared noise (:func:`noise_cross`). The slave gyro's white noise n_g over the interval
(density q_g) is in z_ω as (1/T)∫n_g and in the state as w_φ = −Ĉ∫n_g (and, through the
tilt, w_δv = −[f^n×]Ĉ∫n_g(t_k − s)ds); the accelerometer's n_a is in z_f as (1/T)∫n_a and
in w_δv = Ĉ∫n_a; the flexure's driving noise η (density q_θ) is in z_ω through
θ̇_mean − θ̇_k = −(1/T)∫η(s)(s − t_{k−1})ds and in w_θ̇ ≈ ∫η, w_θ ≈ ∫η(t_k − s)ds. Hence
the cross-covariance of the prior error with each channel's noise, C = E[e⁻ vᵀ]:

    rate:  C_φ = −Ĉ diag(q_g),  C_δv = −[f^n×]Ĉ diag(q_g) T/2,
           C_θ̇ = −diag(q_θ) T/2,  C_θ = −diag(q_θ) T²/6
    sf:    C_δv = Ĉ diag(q_a)
    vel, att: 0 (their noise is the master's, independent of the slave's state noise).
"""

from __future__ import annotations

import jax.numpy as jnp

from tacmc import earth, flexure
from tacmc.error_model import Layout
from tacmc.rotation import attitude_error, exp_so3, log_so3, quat_to_dcm, skew

CHANNELS = ("vel", "rate", "att", "sf")
SCHEMES = {
    "vel": ("vel",),
    "vel_rate": ("vel", "rate"),
    "vel_att": ("vel", "att"),
    "vel_rate_att": ("vel", "rate", "att"),
    "vel_sf": ("vel", "sf"),
    "rate_sf": ("rate", "sf"),
    "rate": ("rate",),
    "att": ("att",),
}


def velocity(lay: Layout, out, master_rate, r0, c_s0_m, compensate: bool, integrated: bool):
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


def rate(lay: Layout, out, dt, c_s0_m, paper_form: bool):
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


def attitude(lay: Layout, out, c_s0_m):
    c_s_n = quat_to_dcm(out.slave_q)
    ref = quat_to_dcm(out.master_q) @ c_s0_m
    z = attitude_error(c_s_n, ref)
    h = jnp.zeros((3, lay.n))
    h = h.at[:, lay.sl("phi")].set(jnp.eye(3))
    h = h.at[:, lay.sl("mu")].set(-c_s_n).at[:, lay.sl("theta")].set(-c_s_n)
    return z, h


def attitude_large(lay: Layout, x, c_s_n):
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


def specific_force(lay: Layout, out, dt, c_s0_m, r0, master_rate, master_rate_prev,
                   compensate: bool):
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


def noise_cross(lay: Layout, channel: str, tun, c_s_n, f_n, dt):
    """C = E[e⁻ vᵀ] (n×3) of the prior error with ``channel``'s measurement noise (see the
    module docstring); ``tun`` a :class:`tacmc.tuning.Tuning`, Ĉ = ``c_s_n``, f^n (m/s²)."""
    c = jnp.zeros((lay.n, 3))
    if channel == "rate":
        cq = c_s_n @ jnp.diag(tun.shared_gyro)
        c = c.at[lay.sl("phi")].set(-cq).at[lay.sl("dv")].set(-skew(f_n) @ cq * (dt / 2))
        if tun.flexure_shared:
            q_th = flexure.noise_density(tun.q.flexure)
            c = c.at[lay.sl("theta_dot")].set(-jnp.diag(q_th) * (dt / 2))
            c = c.at[lay.sl("theta")].set(-jnp.diag(q_th) * (dt**2 / 6))
    elif channel == "sf":
        c = c.at[lay.sl("dv")].set(c_s_n @ jnp.diag(tun.shared_accel))
    return c
