"""Filter tuning: initial covariance P₀, process noise and measurement noise R.

Two presets:

* ``paper`` — the paper's §7 values: P₀ = diag((0.1 m/s)², (1°)², (1°)², (1°)², (10″/s)²),
  Q = diag((10⁻⁴ g)², (0.1 °/h)², 0, 0, 4β³σ²) with β = 2.146/60 s, σ = 10′ (read as
  continuous densities), R = diag((0.1 m/s)², (0.01 °/h)²); the paper gives no attitude R,
  (1′)² is assumed. Its rate R is ~240× too small in σ for a 0.01 °/√h gyro at 10 Hz.
* ``physical`` — derived from the configured sensors, error factors and filter rate: P₀
  from the priors actually simulated (μ: RMS of nominal and σ; θ, θ̇: flexure stationary
  σ, βσ; φ₀ = Ĉ_s^n(μ + θ₀) with its cross-covariances, since the slave starts from master
  × nominal mounting, plus the variance of a configured initial attitude error
  ``chain.slave_att_error_deg``), Q from the slave's ARW/VRW (constant biases that are not
  states are added as white noise of density b²·τ_b, τ_b = 60 s), flexure from its
  configured σ, τ, and R_ω = (ARW_s² + ARW_m²)/T + q_θ T/3 (the θ̇ wander inside an
  interval), R_v and R_a from the master's output noise with floors of 0.01 m/s and 1″.
  The slave's ARW and VRW, and the θ̇ wander, sit both in the state and in the same
  interval's rate / specific-force measurement: that shared part is declared
  (``shared_*``) so that the KF carries the cross-covariance; treated as independent, the
  filter counts the same noise twice and is overconfident in ε (measured: final RMS/σ of
  ε_x, ε_y 1.2–1.35 with vel_rate, static).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import Array

from tacmc.chain import RATE_NOISE_GAIN
from tacmc.filters.error_model import Layout, NoiseDensities
from tacmc.frames import earth
from tacmc.frames.rotation import skew
from tacmc.nav import platform
from tacmc.sensors import imu as sensors
from tacmc.truth import flexure
from tacmc.units import ARCMIN, ARCSEC, DEG, DEG_PER_H, DEG_PER_SQRT_H, G


class Tuning(NamedTuple):
    p0_diag: Array  # (n,) variances, before the φ cross-terms
    p0_phi_from_mu_theta: bool  # add φ₀ = Ĉ(μ + θ₀) correlations at init
    q: NoiseDensities
    # (3,) measurement noise variances per matching channel (tacmc.matching): velocity
    # (m/s)², rate (rad/s)², attitude rad², specific_force (m/s²)²
    r: dict
    # White noise densities the slave's own sensors put both into the state over an interval
    # and into that interval's rate / specific-force measurement (per slave axis): gyro
    # rad²/s, accelerometer (m/s)²/s. With ``flexure_shared`` the flexure step's noise is
    # likewise shared: the θ̇ wander inside the interval (the q_θ T/3 in R_ω) and the
    # specific-force row's θ̈ × r₀ term, with the flexure process noise.
    # They give the KF's cross-covariance C = E[e⁻ vᵀ] (tacmc.matching: each channel's noise_cross).
    shared_gyro: Array
    shared_accel: Array
    flexure_shared: bool
    # P₀'s arcsecond-level parts of φ₀ (½ Ĉ μ×θ₀; the 0.49″ turn between the two navigation
    # frames): true for every model, resolved only by the increment-form rate row
    # (filter.rate_h=increment), which pins φ − Ĉ(μ + θ) to the master's noise; left out
    # elsewhere, where they move nothing measurable, so that published figures keep their bits
    p0_second_order: bool = False
    # (3, 3) variances of the master gyro's fixed scale-factor (diagonal) and misalignment
    # (off-diagonal) errors, dimensionless²: the increment rate row counts their share of the
    # master's attitude change, C_m^n diag(V Δθ_m²) C_n^m, as noise, and φ_m's Q as its
    # process noise (None: not counted)
    master_gyro_var: Array | None = None
    # (3,) (rad/s)²: variance of the master's body-rate output at an epoch from its gyro's
    # white noise (tacmc.chain.RATE_NOISE_GAIN q/h). The specific-force row's rigid lever-arm
    # acceleration (ω_k − ω_{k−1})/T × r₀ carries it twice (tacmc.matching.specific_force);
    # None: not counted
    master_rate_var: Array | None = None


def _bias_p0(lay: Layout, spec: sensors.ImuSpec):
    g = np.asarray(spec.gyro_bias) ** 2 + np.asarray(spec.gyro_bias_instability) ** 2
    a = np.asarray(spec.accel_bias) ** 2 + np.asarray(spec.accel_bias_instability) ** 2
    return np.maximum(g, (0.01 * DEG_PER_H) ** 2), np.maximum(a, (1e-6 * G) ** 2)


def _extra_p0(lay: Layout, cfg, filt) -> list:
    """P₀ of the lever-arm error states (the survey σ, with a 1 cm floor), of the latency
    residual (the configured latency and its jitter, with a 1 ms floor; Δ̂ starts at 0), of
    the master's gyro bias (its grade's bias and bias instability, 1e-4 °/h floor), of its
    accelerometers' bias (:func:`master_accel_p0`) and matrix error (its scale factor and
    misalignment variances by column), and of its attitude error (0 at the start:
    the chain's master starts at the truth; a 1e-3″ floor keeps P₀ positive definite)."""
    ec = cfg.errors
    out = []
    if lay.has("dr"):
        var = np.asarray(ec.lever_arm_sigma_m, dtype=float) ** 2 + 0.01**2
        out.append(var)
    if lay.has("delay"):
        out.append(np.array([ec.delay_s**2 + ec.delay_jitter_s**2 + 1e-3**2]))
    m = sensors.preset(cfg.sensors.master_imu)
    if lay.has("eps_m"):
        out.append(np.asarray(m.gyro_bias, dtype=float) ** 2
                   + np.asarray(m.gyro_bias_instability, dtype=float) ** 2
                   + (1e-4 * DEG_PER_H) ** 2)
    if lay.has("nabla_m"):
        out.append(master_accel_p0(m))
        v = _matrix_var(m.accel_scale_factor, m.accel_misalignment)
        out += [v[:, j] + 1e-7**2 for j in range(3)]  # δA_m by columns, 0.1 ppm floor
    if lay.has("phi_m"):
        out.append(np.full(3, (1e-3 * ARCSEC) ** 2))
    return out


def master_gyro_q(lay: Layout, cfg):
    """(3,) rad²/s on φ_m, the master gyro's angle random walk, with a 1e-6 °/√h floor
    (None without φ_m states)."""
    if not lay.has("phi_m"):
        return None
    arw = np.asarray(sensors.preset(cfg.sensors.master_imu).gyro_arw, dtype=float)
    return jnp.asarray(np.broadcast_to(np.maximum(arw, 1e-6 * DEG_PER_SQRT_H) ** 2, (3,)))


def _gyro_matrix_var(spec: sensors.ImuSpec) -> Array:
    """(3, 3) variances of a grade's gyro scale factor (diagonal) and misalignment (off the
    diagonal, the six terms of :func:`tacmc.sensors.imu.draw_errors`)."""
    return jnp.asarray(_matrix_var(spec.gyro_scale_factor, spec.gyro_misalignment))


def _matrix_var(scale_factor, misalignment) -> np.ndarray:
    """(3, 3) variances of the entries of I + diag(sf) + M − I (dimensionless²)."""
    sf = np.broadcast_to(np.asarray(scale_factor, dtype=float), (3,))
    mis = np.asarray(misalignment, dtype=float)
    six = np.repeat(mis, 2) if mis.shape == (3,) else np.broadcast_to(mis, (6,))
    v = np.diag(sf**2)
    for (i, j), m in zip(((0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1)), six, strict=True):
        v[i, j] = m**2
    return v


def master_accel_p0(m: sensors.ImuSpec) -> np.ndarray:
    """(3,) (m/s²)²: P₀ of the master accelerometers' bias ∇_m: bias and bias instability,
    1e-6 g floor (their scale factor and misalignment are the δA_m states)."""
    return (np.asarray(m.accel_bias, dtype=float) ** 2
            + np.asarray(m.accel_bias_instability, dtype=float) ** 2 + (1e-6 * G) ** 2)


def master_accel_q(m: sensors.ImuSpec) -> np.ndarray:
    """(3,) (m/s²)²/s: the driving density 2σ²/τ of the master's accelerometer bias
    instability (0 for τ = ∞ or σ = 0)."""
    tau = np.broadcast_to(np.asarray(m.accel_bi_tau, dtype=float), (3,))
    sig = np.broadcast_to(np.asarray(m.accel_bias_instability, dtype=float), (3,))
    return np.where(np.isfinite(tau) & (tau > 0), 2 * sig**2 / np.where(tau > 0, tau, 1.0),
                    0.0)


def att_error_var(cfg) -> np.ndarray:
    """(3,) rad²: variance of the slave's configured initial attitude error φ₀ (ENU)."""
    a = np.asarray(cfg.slave_att_error_deg, dtype=float) * DEG
    return a**2 / 3.0 if cfg.slave_att_error_dist == "uniform" else a**2


def mu_prior_scale2(filt) -> float:
    """``filter.mu_prior_scale``²: the factor on the variance of μ's prior (1 without a
    filter configuration)."""
    return 1.0 if filt is None else float(filt.mu_prior_scale) ** 2


def paper(lay: Layout, cfg, dt: float, filt=None) -> Tuning:
    p0 = [np.full(3, 0.1**2), np.maximum(np.full(3, DEG**2), att_error_var(cfg)),
          np.full(3, DEG**2) * mu_prior_scale2(filt), np.full(3, DEG**2),
          np.full(3, (10 * ARCSEC) ** 2)]
    if lay.has("eps"):
        g, a = _bias_p0(lay, sensors.preset(cfg.sensors.slave_imu))
        p0 += [np.maximum(g, (0.5 * DEG_PER_H) ** 2), np.maximum(a, (5e-4 * G) ** 2)]
    p0 += _extra_p0(lay, cfg, filt)
    q = NoiseDensities(jnp.full(3, (1e-4 * G) ** 2), jnp.full(3, (0.1 * DEG_PER_H) ** 2),
                       flexure.FlexureParams(jnp.full(3, 10 * ARCMIN), jnp.full(3, 60.0)),
                       master_gyro=master_gyro_q(lay, cfg))
    # the paper has no specific-force channel: (1e-4 g)² assumed, like its δv Q
    # the paper treats measurement and process noise as independent: no shared part
    r = {"velocity": jnp.full(3, 0.1**2), "rate": jnp.full(3, (0.01 * DEG_PER_H) ** 2),
         "rate_increment": jnp.full(3, (0.01 * DEG_PER_H * dt) ** 2),
         "attitude": jnp.full(3, ARCMIN**2), "specific_force": jnp.full(3, (1e-4 * G) ** 2)}
    return Tuning(jnp.asarray(np.concatenate(p0)), False, q, r, jnp.zeros(3), jnp.zeros(3),
                  False)


def physical(lay: Layout, cfg, dt: float, filt=None) -> Tuning:
    """``filt``: the :class:`tacmc.mc.engine.FilterConfig` (its model — with ``integrated`` the
    velocity row carries the flexure-induced lever arm, which is then not counted as
    velocity noise — and its lever-arm compensation); None = rigid, compensated."""
    ec = cfg.errors
    integrated = filt is not None and filt.model == "integrated"
    s_spec = sensors.preset(cfg.sensors.slave_imu)
    m_spec = sensors.preset(cfg.sensors.master_imu)
    mu_var = ((np.asarray(ec.mu_arcmin) * ARCMIN) ** 2
              + (np.asarray(ec.mu_sigma_arcmin) * ARCMIN) ** 2) * mu_prior_scale2(filt)
    sig = np.asarray(ec.flexure_sigma_arcmin) * ARCMIN
    tau = np.asarray(ec.flexure_tau_s, dtype=float)
    beta = flexure.BETA_TAU / tau
    floor = (1e-3 * ARCSEC) ** 2  # keeps P₀ positive definite when a prior is exactly zero
    # velocity of the flexure-induced lever arm, r = r₀ + θ×r₀: |θ̇||r₀| (the ω×(θ×r₀)
    # part, ~ω_sway σ |r₀|, with the paper's sway as a representative 0.2 rad/s)
    arm = np.linalg.norm(ec.lever_arm_m)
    flex_arm_v2 = ((beta * sig) ** 2 + (0.2 * sig) ** 2) * arm**2 if ec.flexure_lever_arm \
        else np.zeros(3)
    # δv₀: the slave starts from the master's velocity + the rigid lever-arm velocity
    # φ₀ also holds the turn between the master's navigation frame and the slave's own, at
    # the lever arm's distance: |r₀|/R_e (0.49″ for 15 m)
    fine = filt is not None and filt.rate_h == "increment"
    frame = (np.linalg.norm(ec.lever_arm_m) / earth.A) ** 2 if fine else 0.0
    p0 = [flex_arm_v2 + 1e-3**2, att_error_var(cfg) + frame, mu_var + floor, sig**2 + floor,
          (beta * sig) ** 2 + floor]
    tau_b = 60.0
    gb, ab = _bias_p0(lay, s_spec)
    q_acc = np.asarray(s_spec.accel_vrw) ** 2
    q_gyr = np.asarray(s_spec.gyro_arw) ** 2
    if lay.has("eps"):
        p0 += [gb, ab]
    p0 += _extra_p0(lay, cfg, filt)
    if not lay.has("eps"):
        q_acc = q_acc + ab * tau_b
        q_gyr = q_gyr + gb * tau_b
    q_acc = np.maximum(q_acc, (1e-6 * G) ** 2)
    q_gyr = np.maximum(q_gyr, (1e-4 * DEG_PER_H) ** 2)
    q_flex = 4 * beta**3 * sig**2
    arw2 = np.asarray(s_spec.gyro_arw) ** 2 + np.asarray(m_spec.gyro_arw) ** 2
    r_rate = arw2 / dt + q_flex * dt / 3.0 + (1e-3 * DEG_PER_H) ** 2
    if cfg.master.type == "platform":
        pspec = platform.presets()[cfg.master.platform_grade]
        r_vel = np.asarray(pspec.vel_noise) ** 2 + 0.01**2
        r_att = np.asarray(pspec.att_noise) ** 2 + ARCSEC**2
    else:
        aid = cfg.master.aiding_vel_noise_mps if cfg.master.aiding == "velocity" else 0.0
        # + the flexure lever-arm velocity where the model does not carry it
        r_vel = aid**2 + (np.zeros(3) if integrated else flex_arm_v2) + 1e-4**2
        r_att = np.full(3, ARCSEC**2)
    q = NoiseDensities(jnp.asarray(q_acc), jnp.asarray(q_gyr),
                       flexure.FlexureParams(jnp.asarray(np.maximum(sig, 1e-3 * ARCSEC)),
                                             jnp.asarray(tau)),
                       jnp.asarray(master_accel_q(m_spec)) if lay.has("nabla_m") else None,
                       master_gyro_q(lay, cfg))
    # sf: white accelerometer noise over T, plus, where the model does not carry it
    # (tacmc.matching.specific_force), the flexure lever-arm acceleration β²σ|r₀| (≈ 4e-5
    # m/s² for the paper's case)
    vrw2 = np.asarray(s_spec.accel_vrw) ** 2 + np.asarray(m_spec.accel_vrw) ** 2
    flex_arm_a2 = 0.0 if integrated else (beta**2 * sig * np.linalg.norm(ec.lever_arm_m)) ** 2
    r_sf = vrw2 / dt + flex_arm_a2 + (1e-6 * G) ** 2
    if not lay.has("nabla"):  # a bias that is not a state sits in z_f: count it as noise
        r_sf = r_sf + ab
    # the increment form's noise: the master's gyro over one interval (its attitude change)
    r_inc = np.asarray(m_spec.gyro_arw) ** 2 * dt + (1e-3 * DEG_PER_H * dt) ** 2
    r = {"velocity": jnp.asarray(r_vel), "rate": jnp.asarray(r_rate),
         "rate_increment": jnp.asarray(r_inc),
         "attitude": jnp.asarray(r_att), "specific_force": jnp.asarray(r_sf)}
    rate_var = RATE_NOISE_GAIN * np.asarray(m_spec.gyro_arw, dtype=float) ** 2 \
        * cfg.sensors.imu_rate_hz
    return Tuning(jnp.asarray(np.concatenate(p0)), True, q, r,
                  jnp.asarray(np.asarray(s_spec.gyro_arw, dtype=float) ** 2),
                  jnp.asarray(np.asarray(s_spec.accel_vrw, dtype=float) ** 2), True,
                  p0_second_order=fine,
                  master_gyro_var=(_gyro_matrix_var(m_spec) if fine or lay.has("phi_m")
                                   else None),
                  master_rate_var=jnp.asarray(rate_var))


PRESETS = {"paper": paper, "physical": physical}


def initial_covariance(lay: Layout, t: Tuning, c_s_n) -> Array:
    """P₀ (n×n) at the slave's initial attitude Ĉ_s^n."""
    p = jnp.diag(t.p0_diag)
    if t.p0_phi_from_mu_theta:
        phi, mu, th = lay.sl("phi"), lay.sl("mu"), lay.sl("theta")
        p_mu = jnp.diag(t.p0_diag[mu])
        p_th = jnp.diag(t.p0_diag[th])
        # + the slave's own initial attitude error φ_h (independent of μ, θ), ENU. With it
        # the true φ = log(exp([φ_h×]) exp([Ĉm×])), m = μ + θ₀, ≈ φ_h + J_r(φ_h)⁻¹ Ĉ m: the
        # tilt tied to m is turned by ≈ ½ φ_h × Ĉm, a part of φ not correlated with m of
        # covariance ¼ Σ_k var(φ_h,k) [e_k×] Ĉ P_m Ĉᵀ [e_k×]ᵀ (zero without φ_h; a heading
        # error of ±30° and m ≈ 45′ make it ~7′ of tilt, which a filter that took φ as
        # exactly Ĉm would never learn)
        a = c_s_n @ (p_mu + p_th) @ c_s_n.T
        turned = sum(t.p0_diag[phi][k] * skew(e) @ a @ skew(e).T
                     for k, e in enumerate(jnp.eye(3)))
        # the mounting is the rotation exp([μ×]) exp([θ₀×]) = exp([(μ + θ₀ + ½ μ×θ₀ + …)×]):
        # φ₀ − Ĉ(μ + θ₀) = ½ Ĉ μ×θ₀, uncorrelated with μ and θ₀, of covariance
        # ¼ Ĉ Σ_k var(μ_k) [e_k×] P_θ [e_k×]ᵀ Ĉᵀ (3.5″ for 40′ and 10′: small against the
        # rate row's noise, hundreds of σ where the increment row pins φ − Ĉ(μ + θ))
        p_phi = a + jnp.diag(t.p0_diag[phi]) + 0.25 * turned
        if t.p0_second_order:
            bch = sum(t.p0_diag[mu][k] * skew(e) @ p_th @ skew(e).T
                      for k, e in enumerate(jnp.eye(3)))
            p_phi = p_phi + 0.25 * c_s_n @ bch @ c_s_n.T
        p = p.at[phi, phi].set(p_phi + jnp.eye(3) * (1e-3 * ARCSEC) ** 2)
        p = p.at[phi, mu].set(c_s_n @ p_mu).at[mu, phi].set(p_mu @ c_s_n.T)
        p = p.at[phi, th].set(c_s_n @ p_th).at[th, phi].set(p_th @ c_s_n.T)
    return p
