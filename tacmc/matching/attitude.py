"""Attitude matching (computed-parameter), ENU, rad.

    z_a = φ-angle of Ĉ_s^n against Ĉ_m^n(t − Δt) C_{s0}^m, less the frame turn ρ
        ≈ φ − Ĉ_s^n (μ + θ) − φ_m − ½ Ĉ_s^n (μ × θ)
    H_a = [0, I, −Ĉ_s^n, −Ĉ_s^n, 0 | … | −I (φ_m)]

φ_m (``master_attitude_states``) is the master INS's own attitude error, ENU: its strapdown
drifts with its gyro's bias and random walk, and the row compares the slave with that
drifted attitude. Without the states the row reads the drift as information.

Two more terms of the measured angle are not the state's first order, and at the paper's case
they are as large as the row's 1″ noise:

* **The frame turn** ρ (:func:`frame_turn`): the slave's navigation frame, at the lever
  arm's distance from the master's, is turned against it by ≈ |r₀|/R_e (0.5″ for 15 m),
  a nearly constant offset that the filter read as information about φ − Ĉ(μ + θ). It is
  known from the surveyed arm and taken out of z. (Measured at the truth, ideal master,
  32 × 30 s: the row's residual 0.32″ RMS, 0.0014″ after; 0.0006″ without an arm.)
* **The mounting's second order.** The chain composes C_s^m = C_{s0}^m exp([μ×]) exp([θ×])
  (:mod:`tacmc.truth.mounting`), so the angle holds ½ Ĉ (μ × θ): ≈ 1.7″ at a 40′ mounting
  and a 5′ flexure, following θ. With μ̂, θ̂ the prior estimate its known part
  ½ Ĉ (μ̂ × θ̂) is taken out of z, and the rest, ½ Ĉ [μ̂×] (θ − θ̂), is counted in R as
  noise with the low-frequency power of the flexure: A P_θθ Aᵀ · 4/(βT) per axis
  (A = ½ Ĉ [μ̂×]; 4/β is the integral of the second-order Markov autocorrelation over its
  variance, so a white R at the filter interval T carries the same information as the
  coloured term; ≈ 1100 for τ = 60 s at 10 Hz). Modelled instead — the row linearised at
  x̂⁻ with its θ column −Ĉ(I + ½[μ̂×]), or with the exact composition's Jacobian, or as a
  second-order EKF — the filter reads μ apart from θ through the ½ μ̂ × θ direction and
  ends 2.7–3.9× overconfident in both (measured, docs/filter.md, "Attitude row").

With ``misalignment=large`` the measurement function is :func:`large`; the same two terms
are treated the same way. Its noise is the master's: no cross-covariance; no latency row.
"""

from __future__ import annotations

import jax.numpy as jnp

from tacmc.frames import earth
from tacmc.frames.rotation import attitude_error, exp_so3, log_so3, quat_to_dcm, skew
from tacmc.matching.base import Channel, Context, Rows
from tacmc.truth import flexure

MASTER_ATT = "phi_m"  # tacmc.filters.error_model.MASTER_ATT_GROUP


def frame_turn(out, r0):
    """(3,) rad, ENU: the turn of the slave's navigation frame against the master's,
    ρ = [−Δr_N/R_M, Δr_E/R_N, Δr_E tan L/R_N] for the arm Δr^n = Ĉ_m^n r₀ between them
    (``out`` an EpochOutput, r₀ master axes, m): a transport rate ω_en over the arm."""
    dr = quat_to_dcm(out.master_q) @ r0
    lat = out.slave_llh[0]
    r_m, r_n = earth.radii(lat)
    return jnp.stack([-dr[1] / r_m, dr[0] / r_n, dr[0] * jnp.tan(lat) / r_n])


def measure(lay, out, c_s0_m, r0=None):
    """(z (3,), H (3, n)) of one epoch (``out`` an EpochOutput, C_{s0}^m; r₀ the surveyed
    arm, master axes (m), whose frame turn is taken out of z; None: not)."""
    c_s_n = quat_to_dcm(out.slave_q)
    ref = quat_to_dcm(out.master_q) @ c_s0_m
    z = attitude_error(c_s_n, ref)
    if r0 is not None:
        z = z - frame_turn(out, r0)
    h = jnp.zeros((3, lay.n))
    h = h.at[:, lay.sl("phi")].set(jnp.eye(3))
    h = h.at[:, lay.sl("mu")].set(-c_s_n).at[:, lay.sl("theta")].set(-c_s_n)
    if lay.has(MASTER_ATT):
        h = h.at[:, lay.sl(MASTER_ATT)].set(-jnp.eye(3))
    return z, h


def second_order(lay, c_s_n, x_prior, p_last, flex, dt):
    """(Δz (3,), R (3, 3)) of the mounting's second order at the prior estimate:
    Δz = −½ Ĉ (μ̂ × θ̂), the part z holds beyond H x, and the noise of the rest,
    A P_θθ Aᵀ scaled per axis by 4/(β_i T) (rad²; A = ½ Ĉ [μ̂×]; ``flex`` the filter's
    :class:`tacmc.truth.flexure.FlexureParams`, T = dt in s)."""
    th = lay.sl("theta")
    a = 0.5 * c_s_n @ skew(x_prior[lay.sl("mu")])
    d = jnp.sqrt(4.0 / (flexure.beta(flex) * dt))
    return -(a @ x_prior[th]), a @ (d[:, None] * p_last[th, th] * d[None, :]) @ a.T


def large(lay, x, c_s_n):
    """The attitude channel's measurement function for a large attitude error φ:

        z_a = log( exp([φ×]) exp(−[(Ĉ_s^n (μ + θ))×]) ) − φ_m

    (C_s^n = exp([φ×]) Ĉ_s^n and the small mounting-plus-flexure rotation M give
    Ĉ_m^n C_{s0}^m Ĉᵀ = exp([φ×]) Ĉ M Ĉᵀ: exact in φ; μ and θ, arcminutes, enter to first
    order, as one rotation. Composing them separately, exp(−[Ĉθ×]) exp(−[Ĉμ×]) as the chain
    does, is exact too, but its second-order difference between μ and θ (~3″) against the
    1″ attitude noise made the unscented filters believe they could tell μ from θ through
    it: μ ended 20–35 % worse than the KF's with σ 10–30 % smaller, measured; the row's
    :func:`second_order` counts it instead). Its Jacobian at x = 0 is H_a."""
    m = c_s_n @ (x[lay.sl("mu")] + x[lay.sl("theta")])
    z = log_so3(exp_so3(x[lay.sl("phi")]) @ exp_so3(-m))
    if lay.has(MASTER_ATT):  # arcseconds: first order
        z = z - x[lay.sl(MASTER_ATT)]
    return z


def _rows(ctx: Context) -> Rows:
    z, h = measure(ctx.lay, ctx.out, ctx.c_s0_m, ctx.r0)
    r = jnp.diag(ctx.tuning.r["attitude"])
    if ctx.x_prior is not None and ctx.p_last is not None:
        dz, r2 = second_order(ctx.lay, ctx.c_s_n, ctx.x_prior, ctx.p_last,
                              ctx.tuning.q.flexure, ctx.dt)
        z, r = z - dz, r + r2
    if ctx.large:
        def hx(x):
            return large(ctx.lay, x, ctx.c_s_n)
    else:
        def hx(x):
            return h @ x
    return Rows(z, h, r, hx)


CHANNEL = Channel("attitude", _rows,
                  description="slave attitude against master × nominal mounting, ENU (rad)")
