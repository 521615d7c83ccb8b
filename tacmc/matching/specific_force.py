"""Specific-force matching (measured-parameter), slave axes, m/s², from velocity increments
summed over the filter interval T (docs/filter.md, "Specific-force row"):

    z_f = ΣΔv_s/T − f̄_s,   f̄_s = C_m^{s0}(ΣΔv_m/T + a_r₀)
        = (exp(−[α×]) − I) f̄_s + a_δr + ∇ − C_m^{s0} ∇_m + v,   α = μ + θ
        ≈ [f̄_s×](μ + θ) + ∇ + …   (first order at x = 0)

a_r₀ (with lever_arm_compensation, :func:`reference`): the rigid lever arm's acceleration over
the interval and the gravitation's gradient over it. a_δr (with the integrated model): the
flexure-induced arm δr = θ^m × r₀ = −[r₀×] C_{s0}^m θ (master axes,
:mod:`tacmc.truth.lever_arm`), ω̇ × δr + ω × (ω × δr) + 2 ω × δṙ + δr̈ in slave axes:

    θ columns  −C_m^{s0}([ω̇×] + [ω̄×]²)[r₀×]C_{s0}^m,   θ̇ columns  −2 C_m^{s0}[ω̄×][r₀×]C_{s0}^m,

and δr̈ over the interval as the change of θ̇, B(θ̇_k − θ̇_{k−1})/T (B = −C_m^{s0}[r₀×]C_{s0}^m),
θ̇_{k−1} written through the flexure block's inverse transition (:func:`flexure_previous_rate`):
more θ, θ̇ columns, and a noise of the flexure's step noise that R adds
(:func:`flexure_noise`). ∇_m, δA_m (``master_accel_bias_states``): the master's specific-force
error (A − I) f̄^m + ∇_m, with f̄^m the master's measured mean (its own error changes the
product by < 1e-9 m/s²).

The slave's true axes see the master's specific force through C_m^s = exp(−[θ×]) exp(−[μ×])
C_m^{s0} (:mod:`tacmc.truth.mounting`). At the paper's 40′ mounting the second-order part,
½ α × (α × f̄_s), is ≈ 6.6e-4 m/s² (½|α|²g), as large as a slave accelerometer bias:
linearised at x = 0 the filter reads it as ∇. So the row takes the mounting as
exp(−[α×]), exact but for the ½ μ × θ of exp(−[θ×]) exp(−[μ×]) (≈ 1e-4 m/s² at 40′ and 6′,
zero-mean with θ), linearised at the epoch's prior estimate x̂⁻ (``Context.x_prior``) as an
extended KF does: H = ∂h/∂x at x̂⁻, and the channel returns z' = z − h(x̂⁻) + H x̂⁻ with
h'(x) = h(x) − h(x̂⁻) + H x̂⁻, so that a linear filter's innovation z' − H x̂⁻ is z − h(x̂⁻)
and a sigma-point filter's z' − E[h'(x)] is z − E[h(x)]. (Linearised in μ and θ separately,
their columns differ by the estimate's second order, information the row does not hold:
measured, rate_sf with the rigid model, μ_z RMS/σ 5.1 against 1.04.)

R: the accelerometers' white noise over T, the θ̈ × r₀ term's (integrated model), and with
the arm compensated the master body-rate outputs' noise in (ω_k − ω_{k−1})/T × r₀
(:func:`arm_rate_noise`, ≈ 1.4e-3 m/s² for the paper's arm and master).

Shared noise (:func:`noise_cross`): the slave accelerometer's white noise n_a (density q_a)
is in z_f as (1/T)∫n_a and in w_δv = Ĉ∫n_a: C_δv = Ĉ diag(q_a); with the integrated model
the flexure step's noise is in θ, θ̇ and in the θ̈ × r₀ term (C_θ, C_θ̇). Correlations of
0.2–0.7, measured at the truth; the default carries both for vel_sf (``shared_noise=auto``).
No latency row.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from tacmc.frames.rotation import exp_so3, quat_to_dcm, skew
from tacmc.matching.base import Channel, Context, Rows
from tacmc.truth import flexure, lever_arm

# the error-state groups of the master accelerometers' A − I by columns, by name like every
# group a channel reads (tacmc.filters.error_model.MASTER_ACCEL_MATRIX_GROUPS; the filters
# stage comes after matching)
MASTER_ACCEL_MATRIX = ("dA_m_x", "dA_m_y", "dA_m_z")


def reference(out, dt, r0, master_rate, master_rate_prev, c_s0_m, compensate: bool):
    """f̄_s (3,) m/s²: the master's specific force over the interval in slave nominal axes,
    with the rigid lever arm's part removed where ``compensate``: its acceleration averaged
    over the interval for a rate ω(t) linear in time, Δω/T × r₀ + ω̄ × (ω̄ × r₀)
    + Δω × (Δω × r₀)/12 (the last ≈ 4e-4 m/s² in the paper's sway at 10 Hz, with a mean
    along r₀), and the gravitation's gradient over the arm, −C_n^m Γ^n C_m^n r₀
    (≈ 3e-6 s⁻² |r₀|, 5e-5 m/s² at 15 m; :mod:`tacmc.truth.lever_arm`); both are an
    accelerometer bias's size."""
    f_m = out.master_dv / dt
    if compensate:
        w_bar = out.master_dtheta / dt
        c_m_n = quat_to_dcm(out.master_q)
        gamma = lever_arm.gravitation_gradient_n(out.slave_llh)
        dw = master_rate - master_rate_prev
        f_m = (f_m + jnp.cross(dw / dt, r0) + jnp.cross(w_bar, jnp.cross(w_bar, r0))
               + jnp.cross(dw, jnp.cross(dw, r0)) / 12.0
               - c_m_n.T @ (gamma @ (c_m_n @ r0)))
    return c_s0_m.T @ f_m


def mounting_term(f_ref, alpha):
    """(exp(−[α×]) − I) f̄_s (3,) m/s², α = μ + θ: the mounting's part of z_f."""
    return exp_so3(-alpha) @ f_ref - f_ref


def measure(lay, out, dt, c_s0_m, r0, master_rate, master_rate_prev, compensate: bool,
            integrated: bool = False, x_lin=None, flex=None):
    """(z (3,), H (3, n), h) of one epoch, linearised at ``x_lin`` (n,) (None: at x = 0,
    first order, h(x) = H x); master rates now and one interval earlier (rad/s). ``flex``:
    the (p, s) of :func:`flexure_previous_rate` (None: θ̈ × r₀ not modelled)."""
    f_ref = reference(out, dt, r0, master_rate, master_rate_prev, c_s0_m, compensate)
    z = out.slave_dv / dt - f_ref
    w_bar = out.master_dtheta / dt
    w_dot = (master_rate - master_rate_prev) / dt
    rest = jnp.zeros((3, lay.n))  # the rows linear in x: all but the mounting's
    if integrated:  # the flexure-induced arm δr = θ^m × r₀: ω̇×δr + ω×(ω×δr) + 2ω×δṙ
        arm = c_s0_m.T @ (skew(w_dot) + skew(w_bar) @ skew(w_bar)) @ skew(r0) @ c_s0_m
        rest = rest.at[:, lay.sl("theta")].set(-arm)
        rest = rest.at[:, lay.sl("theta_dot")].set(
            -2.0 * c_s0_m.T @ skew(w_bar) @ skew(r0) @ c_s0_m)
    if integrated and flex is not None:  # θ̈^m × r₀ over the interval: B (θ̇_k − θ̇_{k−1})/T
        p, s_ = flex
        b = arm_rate_change(c_s0_m, r0, dt)
        rest = rest.at[:, lay.sl("theta")].add(b * -p)
        rest = rest.at[:, lay.sl("theta_dot")].add(b * (1.0 - s_))
    if lay.has("nabla"):
        rest = rest.at[:, lay.sl("nabla")].set(jnp.eye(3))
    if lay.has("nabla_m"):  # the reference carries the master's specific-force error
        rest = rest.at[:, lay.sl("nabla_m")].set(-c_s0_m.T)
        f_m = out.master_dv / dt  # (A − I) f̄^m: column j of A − I times f̄^m_j
        for j, g in enumerate(MASTER_ACCEL_MATRIX):
            rest = rest.at[:, lay.sl(g)].set(-c_s0_m.T * f_m[j])
    if lay.has("dr"):  # the lever-arm acceleration of δr, ω̇×δr + ω×(ω×δr)
        rest = rest.at[:, lay.sl("dr")].set(
            c_s0_m.T @ (skew(w_dot) + skew(w_bar) @ skew(w_bar)))
    mu, th = lay.sl("mu"), lay.sl("theta")
    if x_lin is None:
        k = skew(f_ref)
        h = rest.at[:, mu].add(k).at[:, th].add(k)
        return z, h, lambda x: h @ x

    def h_of(x):
        return mounting_term(f_ref, x[mu] + x[th]) + rest @ x

    j = jax.jacfwd(mounting_term, argnums=1)(f_ref, x_lin[mu] + x_lin[th])
    h = rest.at[:, mu].add(j).at[:, th].add(j)
    offset = h @ x_lin - h_of(x_lin)
    return z + offset, h, lambda x: h_of(x) + offset


def arm_rate_change(c_s0_m, r0, dt):
    """B/T (3×3, 1/s · m): the interval-mean acceleration θ̈^m × r₀ = −[r₀×]C_{s0}^m θ̈ in slave
    nominal axes per change of θ̇ (slave axes, rad/s) over the interval T."""
    return -(c_s0_m.T @ skew(r0) @ c_s0_m) / dt


def flexure_previous_rate(disc):
    """(p (3,), s (3,)): θ̇_{k−1} = p θ_k + s θ̇_k − (p w_θ + s w_θ̇) per axis, the θ̇ row of the
    inverse of the flexure block's transition ``disc`` (a
    :class:`tacmc.truth.flexure.FlexureDiscrete`; w: the step's noise)."""
    ph = disc.phi
    det = ph[:, 0, 0] * ph[:, 1, 1] - ph[:, 0, 1] * ph[:, 1, 0]
    return -ph[:, 1, 0] / det, ph[:, 0, 0] / det


def flexure_noise(disc, dt, c_s0_m, r0):
    """R (3×3, (m/s²)²) of the θ̈ × r₀ row's noise n = (B/T)(p w_θ + s w_θ̇), w the flexure
    step's noise. n is correlated with the prior error's θ, θ̇ (it is their step noise):
    :func:`noise_cross` gives that C where ``shared_noise`` carries the flexure's."""
    p, s_ = flexure_previous_rate(disc)
    q = flexure.process_noise(disc)  # (3, 2, 2)
    b = arm_rate_change(c_s0_m, r0, dt)
    var = p**2 * q[:, 0, 0] + 2 * p * s_ * q[:, 0, 1] + s_**2 * q[:, 1, 1]
    return b @ jnp.diag(var) @ b.T


def arm_rate_noise(rate_var, dt, c_s0_m, r0):
    """R (3×3, (m/s²)²) of the rigid arm's angular-acceleration term (ω_k − ω_{k−1})/T × r₀
    of :func:`reference` from the noise of the master's body-rate outputs (variance
    ``rate_var`` (3,) (rad/s)² each, master axes, independent epoch to epoch): in slave
    nominal axes C_m^{s0}[r₀×] diag(2 var) [r₀×]ᵀ C_{s0}^m / T². ≈ 1.4e-3 m/s² with the
    navigation-grade master and the paper's 15 m arm, as large as the slave accelerometer's
    noise in R. Successive epochs share ω_{k−1}, so the term is a moving average (lag-one
    correlation −½ of its variance) that R counts as white."""
    a = c_s0_m.T @ skew(r0)
    return (a * (2.0 * rate_var)) @ a.T / dt**2


def noise_cross(lay, tun, c_s_n, flex_arm=None):
    """C = E[e⁻ vᵀ] (n×3) of the prior error with the specific-force channel's noise: the
    slave accelerometer's white noise, in δv and in z_f; and with ``flex_arm`` = (disc, b)
    (the integrated model's θ̈ × r₀ term, :func:`flexure_noise`; ``b`` of
    :func:`arm_rate_change`) and ``tun.flexure_shared``, the flexure step's noise w, in θ, θ̇
    and in the row as b (p w_θ + s w_θ̇) per axis: C_θ = (p q_θθ + s q_θθ̇) bᵀ,
    C_θ̇ = (p q_θθ̇ + s q_θ̇θ̇) bᵀ (q the step's covariance per axis). Beside a rate row the
    same w is also in that row's θ̇ wander, so the two rows' noises are correlated with each
    other, which the block-diagonal R does not hold (rate_sf)."""
    c = jnp.zeros((lay.n, 3)).at[lay.sl("dv")].set(c_s_n @ jnp.diag(tun.shared_accel))
    if flex_arm is not None and tun.flexure_shared:
        disc, b = flex_arm
        p, s_ = flexure_previous_rate(disc)
        q = flexure.process_noise(disc)  # (3, 2, 2)
        c = c.at[lay.sl("theta")].set((p * q[:, 0, 0] + s_ * q[:, 0, 1])[:, None] * b.T)
        c = c.at[lay.sl("theta_dot")].set((p * q[:, 0, 1] + s_ * q[:, 1, 1])[:, None] * b.T)
    return c


def _flex_arm(ctx: Context):
    """(disc, b) of the θ̈ × r₀ term where the row models it (integrated model), else None."""
    if not ctx.integrated:
        return None
    disc = ctx.flex_disc if ctx.flex_disc is not None else flexure.discretise(
        ctx.tuning.q.flexure, ctx.dt)
    return disc, arm_rate_change(ctx.c_s0_m, ctx.r0, ctx.dt)


def _rows(ctx: Context) -> Rows:
    r = jnp.diag(ctx.tuning.r["specific_force"])
    flex = None
    arm = _flex_arm(ctx)
    if arm is not None:
        disc, _ = arm
        flex = flexure_previous_rate(disc)
        r = r + flexure_noise(disc, ctx.dt, ctx.c_s0_m, ctx.r0)
    if ctx.compensate and ctx.tuning.master_rate_var is not None:
        r = r + arm_rate_noise(ctx.tuning.master_rate_var, ctx.dt, ctx.c_s0_m, ctx.r0)
    z, h, hx = measure(ctx.lay, ctx.out, ctx.dt, ctx.c_s0_m, ctx.r0, ctx.master_rate,
                       ctx.master_rate_prev, ctx.compensate, ctx.integrated, ctx.x_prior,
                       flex)
    return Rows(z, h, r, hx)


CHANNEL = Channel("specific_force", _rows,
                  noise_cross=lambda ctx: noise_cross(ctx.lay, ctx.tuning, ctx.c_s_n,
                                                      _flex_arm(ctx)),
                  needs_master_imu=True,
                  description="slave − mapped master specific force, slave axes (m/s²)")
