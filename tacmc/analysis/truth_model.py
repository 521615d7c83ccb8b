"""Truth model of the transfer-alignment chain, linearised, and the filter's model beside it.

The *truth model* is the linear system that the simulated chain's errors obey (to first
order in the small error quantities, about the ship's deterministic motion of one phase
sample). Its state, per filter epoch t_k (SI units):

    x_t = [δv (3, m/s ENU), φ (3, rad ENU), μ (3, rad slave axes), θ (3, rad slave axes),
           θ̇ (3, rad/s), ε (3, rad/s slave body), ∇ (3, m/s² slave body) | δr (3, m master
           axes: lever-arm survey error, where configured) | ε_gm, ∇_gm (3 + 3: the slave's
           bias instability, first-order Gauss–Markov, where configured) | ε_m (3, rad/s
           master body: the master gyro bias, random constant) | φ_m (3, rad ENU: the master
           INS attitude error) | 1 (the constant that carries deterministic inputs)]

and it obeys, over one filter interval T (the first 21 states with the filter's own
:func:`tacmc.filters.error_model.transition`, on a layout with bias states):

    x_t,k = F_k x_t,k−1 + G_k ξ_k,      z_k = J_k x_t,k−1 + L_k ξ_k        ξ_k ~ N(0, I)

with ξ_k the interval's standardised white noises — the slave's ARW and VRW, the flexure's
driving noise (exact discretisation, :mod:`tacmc.truth.flexure`), the bias-instability
noises, the master's ARW, the master velocity aiding noise, the latency jitter. The same
slave-gyro and flexure noise sits in φ, θ̇ and in that interval's rate measurement (the
truth has the correlation whether the filter declares it or not). The rows of z are the
filter's own channels (:mod:`tacmc.matching`) evaluated on the truth layout, with what the
filter's model leaves out put back:

* velocity: the flexure-induced lever arm (``chain.errors.flexure_lever_arm``: the H columns
  of the ``integrated`` model), the survey error δr, the master's velocity noise, the master
  attitude error through the compensated arm, and — as deterministic inputs on the constant
  state — the uncompensated rigid arm C_m^n(ω_em × r₀) and the latency's velocity change;
* rate: the exact interval means of θ and θ̇ ((θ_k + θ_{k−1})/2 and (θ_k − θ_{k−1})/T, so
  the θ̇ wander inside the interval is the flexure noise itself), the slave's constant and
  Markov gyro bias, the master's gyro bias and noise, and as deterministic inputs the exact
  nonlinear residual of the fixed μ (exp(−[μ×]) ω̄ − ω̄ − [ω̄×]μ, ~½|μ|²|ω|) and of the latency;
* attitude: the master INS attitude error φ_m and the latency's attitude change.

Deterministic quantities (μ's mean, a fixed slave bias, those inputs) are carried through
the *second moment* E[x xᵀ], not the covariance: RMS errors then include the common offset
that a fixed bias gives every realisation, as the Monte Carlo RMS does.

Not modelled (and why it is small for the presets shipped): IMU scale factors and axis
misalignments (zero in the paper's slave, refused otherwise; the master's 1 ppm / 2″ make
~2″ of apparent mounting), quantisation, the O(Ω) Coriolis terms the filter model drops too,
second-order terms in the random parts (½ μ × θ, a few arcseconds), the master rate's
O(h²) extrapolation.

The *filter model* is what :mod:`tacmc.mc.engine` builds per epoch, from the same functions
(error model, tuning, the channels' H, R and cross-covariance), evaluated on the true
kinematics of the phase sample, seen with the master's latency.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from tacmc import chain, matching
from tacmc.filters import error_model, tuning
from tacmc.frames import earth
from tacmc.frames.rotation import attitude_error, dcm_to_quat, exp_so3, quat_to_dcm, skew
from tacmc.matching import attitude, rate, velocity
from tacmc.mc.study import layout_of, validate_study
from tacmc.schema import ConfigError, Study
from tacmc.sensors import imu as sensors
from tacmc.truth import flexure, imu_truth, lever_arm, mounting
from tacmc.units import ARCMIN, DEG

# Error sources, in table order: every initial quantity and every noise of the truth model
# belongs to exactly one (tacmc.analysis.budget)
SOURCES = ("initial_mu", "flexure", "slave_attitude0", "slave_gyro_bias", "slave_arw",
           "slave_accel_bias", "slave_vrw", "lever_arm", "master_gyro_bias", "master_arw",
           "master_velocity", "latency")
CHANNELS = ("velocity", "rate", "attitude")  # the channels the truth model has rows for

_GL3 = (np.array([-np.sqrt(0.6), 0.0, np.sqrt(0.6)]), np.array([5.0, 8.0, 5.0]) / 18.0)


class Params(NamedTuple):
    """The configuration's numbers the analysis is a differentiable function of (SI)."""

    sway_amp: Array  # (3,) rad, [pitch, roll, yaw] (sinusoid sway; unused for a spectrum)
    sway_period: Array  # (3,) s
    lever_arm: Array  # (3,) m, master axes: the surveyed arm (compensated) and the true mean
    lever_arm_sigma: Array  # (3,) m, survey error 1σ
    mu: Array  # (3,) rad, mounting misalignment (mean)
    mu_sigma: Array  # (3,) rad
    flexure_sigma: Array  # (3,) rad
    flexure_tau: Array  # (3,) s
    gyro_bias: Array  # (3,) rad/s, slave: the value (fixed) or 1σ (random_bias)
    accel_bias: Array  # (3,) m/s²
    gyro_arw: Array  # (3,) rad/√s
    accel_vrw: Array  # (3,) (m/s)/√s
    gyro_bi: Array  # (3,) rad/s, slave bias instability (stationary 1σ)
    gyro_bi_tau: Array  # (3,) s
    accel_bi: Array  # (3,) m/s²
    accel_bi_tau: Array  # (3,) s
    master_gyro_bias: Array  # (3,) rad/s, 1σ of the master's constant + instability
    master_gyro_arw: Array  # (3,) rad/√s
    aiding_noise: Array  # () m/s, the master's velocity aiding noise 1σ
    delay: Array  # () s, master-data latency
    delay_jitter: Array  # () s, 1σ
    # (len(TUNING_SCALES),) factors on the filter's tuning (1: as configured), see
    # scaled_tuning: the filter's model only, the truth is not touched
    tuning_scale: Array


# Factors on the filter's tuning (tacmc.filters.tuning.Tuning), in this order: process noise
# densities of δv (accelerometer, (m/s)²/s) and φ (gyro, rad²/s); the filter flexure model's
# assumed σ (rad) and correlation time τ (s) — its Φ, its Q and its P₀ of θ, θ̇ follow them;
# measurement noise variances R of the velocity ((m/s)²), rate ((rad/s)², the increment
# form's too) and attitude (rad²) rows. Variances are scaled by the factor, σ and τ by it.
TUNING_SCALES = ("q_accel", "q_gyro", "flexure_sigma", "flexure_tau", "r_velocity", "r_rate",
                 "r_attitude")


def scaled_tuning(tun: tuning.Tuning, lay: error_model.Layout, scale,
                  p0_from_flexure: bool = True) -> tuning.Tuning:
    """The tuning ``tun`` (of layout ``lay``) with the factors ``scale`` (TUNING_SCALES
    order) applied. With ``p0_from_flexure`` (the ``physical`` preset, which derives them
    so) the P₀ of θ and θ̇ (σ², (βσ)², β = BETA_TAU/τ) move with the flexure σ and τ; the
    ``paper`` preset's fixed (1°)², (10″/s)² do not. The rate row's R is not re-derived from
    the flexure (its factor is its own)."""
    s = jnp.asarray(scale)
    fl = tun.q.flexure
    q = error_model.NoiseDensities(tun.q.accel * s[0], tun.q.gyro * s[1],
                                   flexure.FlexureParams(fl.sigma * s[2], fl.tau * s[3]))
    r = dict(tun.r)
    for key, i in (("velocity", 4), ("rate", 5), ("rate_increment", 5), ("attitude", 6)):
        r[key] = r[key] * s[i]
    p0 = jnp.asarray(tun.p0_diag)
    if p0_from_flexure:
        p0 = p0.at[lay.sl("theta")].multiply(s[2] ** 2)
        p0 = p0.at[lay.sl("theta_dot")].multiply((s[2] / s[3]) ** 2)
    return tun._replace(q=q, r=r, p0_diag=p0)


# the Params fields that are configuration keys (tacmc.analysis.sensitivity): field ->
# (key, factor from the key's unit to SI)
PARAM_KEYS = {
    "sway_amp": ("chain.motion.sway_amp_deg", DEG),
    "sway_period": ("chain.motion.sway_period_s", 1.0),
    "lever_arm": ("chain.errors.lever_arm_m", 1.0),
    "lever_arm_sigma": ("chain.errors.lever_arm_sigma_m", 1.0),
    "mu": ("chain.errors.mu_arcmin", ARCMIN),
    "mu_sigma": ("chain.errors.mu_sigma_arcmin", ARCMIN),
    "flexure_sigma": ("chain.errors.flexure_sigma_arcmin", ARCMIN),
    "flexure_tau": ("chain.errors.flexure_tau_s", 1.0),
    "delay": ("chain.errors.delay_s", 1.0),
    "delay_jitter": ("chain.errors.delay_jitter_s", 1.0),
    "aiding_noise": ("chain.master.aiding_vel_noise_mps", 1.0),
}
# sensor-grade numbers (not config keys: they come from the presets), named after the spec
SENSOR_FIELDS = {"gyro_bias": "slave gyro_bias (rad/s)", "accel_bias": "slave accel_bias (m/s²)",
                 "gyro_arw": "slave gyro_arw (rad/√s)", "accel_vrw": "slave accel_vrw ((m/s)/√s)",
                 "master_gyro_arw": "master gyro_arw (rad/√s)",
                 "master_gyro_bias": "master gyro bias 1σ (rad/s)"}


def params_of(study: Study) -> Params:
    """The :class:`Params` of a study, from its configuration and sensor presets."""
    cfg = study.chain
    mc, ec = cfg.motion, cfg.errors
    s = sensors.preset(cfg.sensors.slave_imu)
    m = sensors.preset(cfg.sensors.master_imu)

    def v(x, f=1.0):
        return jnp.asarray(np.asarray(x, dtype=float) * f)

    mg = np.sqrt(np.asarray(m.gyro_bias) ** 2 + np.asarray(m.gyro_bias_instability) ** 2)
    return Params(
        v(mc.sway_amp_deg, DEG), v(mc.sway_period_s), v(ec.lever_arm_m), v(ec.lever_arm_sigma_m),
        v(ec.mu_arcmin, ARCMIN), v(ec.mu_sigma_arcmin, ARCMIN), v(ec.flexure_sigma_arcmin, ARCMIN),
        v(ec.flexure_tau_s), v(s.gyro_bias), v(s.accel_bias), v(s.gyro_arw), v(s.accel_vrw),
        v(s.gyro_bias_instability), v(np.where(np.asarray(s.gyro_bi_tau) > 0, s.gyro_bi_tau, 1.0)),
        v(s.accel_bias_instability),
        v(np.where(np.asarray(s.accel_bi_tau) > 0, s.accel_bi_tau, 1.0)), v(mg), v(m.gyro_arw),
        v(cfg.master.aiding_vel_noise_mps), v(ec.delay_s), v(ec.delay_jitter_s),
        jnp.ones(len(TUNING_SCALES)))


class Setup(NamedTuple):
    """The static structure of one analysis (Python values, not traced)."""

    study: Study
    flay: error_model.Layout  # the filter's layout
    tlay: error_model.Layout  # the truth layout's first block (error_model groups)
    idx: dict  # truth state name -> slice (tlay groups and the extras)
    n_t: int  # truth states
    noise: dict  # noise name -> slice of ξ
    n_xi: int
    channels: tuple  # the scheme's channel names
    dt: float  # filter interval (s)
    n_epochs: int
    store_every: int  # epochs per stored time
    tun: tuning.Tuning  # the filter's configured tuning (Params.tuning_scale scales it)
    c_s0_m: Array  # nominal mounting C_{s0}^m
    compensate: bool
    integrated: bool  # the filter's velocity row carries the flexure lever arm
    flex_lever: bool  # the truth has the flexure lever arm
    paper_h: bool
    with_cross: bool  # the filter carries C = E[e⁻vᵀ]
    latency: bool  # the engine's hold-off of the first updates applies
    skip_until: float  # s
    fixed_bias: bool  # the slave's biases are one value in every realisation
    gyro_gm: bool
    accel_gm: bool
    truth_of: np.ndarray  # (n_f, n_t) E: the truth of each filter state, e = x̂ − E x_t
    quantities: list  # the filter's quantity names
    p0_scale2: float


def _check(study: Study):
    """ConfigError naming what the truth model does not cover."""
    cfg, f = study.chain, study.filter
    if f.lever_arm_states:
        raise ConfigError("filter.lever_arm_states=true: the analysis does not model the "
                          "filter's lever-arm states (the truth's survey error it does); "
                          "allowed: false")
    if f.name != "kf":
        raise ConfigError(f"filter.name={f.name!r}: the analysis models the Kalman filter's "
                          "own gains; allowed: kf")
    chans = matching.scheme_channels(f)
    bad = [c for c in chans if c not in CHANNELS]
    if bad:
        raise ConfigError(f"filter.matching={f.matching!r}: channel(s) {bad} have no truth rows "
                          f"in the analysis; allowed channels: {list(CHANNELS)}")
    checks = [(f.rate_h == "increment", "filter.rate_h='increment'", "nominal or paper"),
              (f.delay_state, "filter.delay_state=true", "false"),
              (f.master_bias_states, "filter.master_bias_states=true", "false"),
              (f.master_accel_bias_states, "filter.master_accel_bias_states=true", "false"),
              (f.master_attitude_states, "filter.master_attitude_states=true", "false"),
              (f.misalignment != "small", f"filter.misalignment={f.misalignment!r}", "small"),
              (cfg.master.type != "strapdown", f"chain.master.type={cfg.master.type!r}",
               "strapdown"),
              (cfg.master.aiding != "velocity", f"chain.master.aiding={cfg.master.aiding!r}",
               "velocity (a free-inertial master's velocity error is not in the truth model)"),
              (cfg.slave_init != "from_master", f"chain.slave_init={cfg.slave_init!r}",
               "from_master"),
              (cfg.slave_att_error_dist != "uniform" and any(cfg.slave_att_error_deg),
               "chain.slave_att_error_dist", "uniform")]
    if any(a > 5.0 for a in cfg.slave_att_error_deg):
        checks.append((True, f"chain.slave_att_error_deg={cfg.slave_att_error_deg}",
                       "at most 5° per axis (the linear model)"))
    for bad_, key, allowed in checks:
        if bad_:
            raise ConfigError(f"{key}: not covered by the analysis's linear truth model; "
                              f"allowed: {allowed}")
    s = sensors.preset(cfg.sensors.slave_imu)
    for name in ("gyro_scale_factor", "accel_scale_factor", "gyro_misalignment",
                 "accel_misalignment", "gyro_quantum", "accel_quantum"):
        if np.any(np.asarray(getattr(s, name)) != 0):
            raise ConfigError(f"chain.sensors.slave_imu={cfg.sensors.slave_imu!r}: its {name} "
                              "is not in the analysis's truth model; allowed: a slave grade "
                              "without scale factor, misalignment and quantisation "
                              "(paper_slave, paper_slave_random, ideal)")


def setup(study: Study) -> Setup:
    """The analysis's structure for a validated study (ConfigError where not covered)."""
    validate_study(study)
    _check(study)
    cfg, fc = study.chain, study.filter
    flay = layout_of(fc)
    has_dr = fc.lever_arm_states or any(x > 0 for x in cfg.errors.lever_arm_sigma_m)
    tlay = error_model.layout(True, has_dr, False)
    s = sensors.preset(cfg.sensors.slave_imu)
    gyro_gm = bool(np.any(np.asarray(s.gyro_bias_instability) > 0))
    accel_gm = bool(np.any(np.asarray(s.accel_bias_instability) > 0))
    idx, n = {}, 0
    for g in tlay.groups:
        idx[g] = tlay.sl(g)
    n = tlay.n
    extras = (["eps_gm"] if gyro_gm else []) + (["nabla_gm"] if accel_gm else []) + [
        "eps_m", "phi_m", "one"]
    for g in extras:
        k = 1 if g == "one" else 3
        idx[g] = slice(n, n + k)
        n += k
    noise, m = {}, 0
    for g, k in (("g_s", 3), ("a_s", 3), ("flex", 6), ("g_gm", 3), ("a_gm", 3), ("g_m", 3),
                 ("aid", 3), ("jit", 1)):
        noise[g] = slice(m, m + k)
        m += k
    truth_of = np.zeros((flay.n, n))
    for g in flay.groups:
        fs = flay.sl(g)
        truth_of[fs, idx[g]] = np.eye(fs.stop - fs.start)
        if g == "eps" and gyro_gm:
            truth_of[fs, idx["eps_gm"]] = np.eye(3)
        if g == "nabla" and accel_gm:
            truth_of[fs, idx["nabla_gm"]] = np.eye(3)
    dt = 1.0 / cfg.filter_rate_hz
    tun = tuning.PRESETS[fc.tuning](flay, cfg, dt, fc)
    if fc.shared_noise != "all":
        tun = tun._replace(shared_gyro=jnp.zeros(3), shared_accel=jnp.zeros(3))
    chans = tuple(matching.scheme_channels(fc))
    latency = cfg.errors.delay_s > 0 or cfg.errors.delay_jitter_s > 0
    return Setup(
        study, flay, tlay, idx, n, noise, m, chans, dt,
        int(round(cfg.duration_s * cfg.filter_rate_hz)), int(round(fc.store_every_s / dt)),
        tun,
        mounting.nominal(jnp.asarray(cfg.errors.nominal_mounting_deg, dtype=float) * DEG),
        fc.lever_arm_compensation, fc.model == "integrated", cfg.errors.flexure_lever_arm,
        fc.rate_h == "paper" and "rate" in chans, fc.shared_noise != "none", latency,
        cfg.errors.max_delay_s + dt + 1e-9, not s.random_bias, gyro_gm, accel_gm, truth_of,
        error_model.quantity_names(flay), float(fc.p0_sigma_scale) ** 2)


def filter_tuning(su: Setup, prm: Params) -> tuning.Tuning:
    """The filter's tuning: the configured preset with the factors ``prm.tuning_scale``."""
    name = su.study.filter.tuning  # physical, or physical_scaled (tacmc.analysis.tuned)
    return scaled_tuning(su.tun, su.flay, prm.tuning_scale,
                         name == "physical" or name.startswith("physical_"))


# --------------------------------------------------------------------------------------
# Kinematics of one phase sample
# --------------------------------------------------------------------------------------


def motion_samples(study: Study, n: int, seed: int = 0):
    """``n`` ship motions (a :class:`tacmc.truth.motion.MotionParams` with a leading axis of
    n) drawn as the chain draws a realisation's; the sinusoid sway's random phases are
    replaced by a Halton set in [0, 2π)³ (bases 2, 3, 5; heave phase base 7), which covers
    the phase torus more evenly than n random draws. One sample if the phases are not random."""
    cfg = study.chain
    if not cfg.motion.random_phase:
        n = 1
    ch = chain.build(cfg)
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(seed), i))(jnp.arange(n))
    mot = jax.vmap(lambda k: ch.draw(k).motion)(keys)
    if cfg.motion.random_phase and cfg.motion.sway == "sinusoid":
        h = np.stack([_halton(n, b) for b in (2, 3, 5, 7)], axis=1) * 2 * np.pi
        mot = mot._replace(sway_phase=jnp.asarray(h[:, :3, None]),
                           heave_phase=jnp.asarray(h[:, 3]))
    return mot


def _halton(n: int, base: int) -> np.ndarray:
    out = np.zeros(n)
    for i in range(n):
        f, r, k = 1.0, 0.0, i + 1
        while k > 0:
            f /= base
            r += f * (k % base)
            k //= base
        out[i] = r
    return out


def with_params(mot, prm: Params, sway_sinusoid: bool):
    """The motion sample with the sway amplitudes and periods of ``prm`` (sinusoid sway)."""
    if not sway_sinusoid:
        return mot
    return mot._replace(sway_amp=prm.sway_amp[:, None], sway_freq=1.0 / prm.sway_period[:, None])


class Kin(NamedTuple):
    """True kinematics at a filter epoch, as the chain produces them (SI, ENU, body axes)."""

    out0: object  # chain.EpochOutput, master data at t (no latency)
    outd: object  # chain.EpochOutput, master data read Δ late (what the filter sees)
    rate0: Array  # (3,) master body rate at t (rad/s)
    rated: Array  # (3,) at t − Δ
    rated_prev: Array  # (3,) at t − T − Δ
    accel_n: Array  # (3,) slave acceleration over the interval, ENU (m/s²)
    f_n: Array  # (3,) slave specific force, ENU (m/s²)
    w_in: Array  # (3,) ω_in^n (rad/s)
    c_s_n: Array  # (3, 3) slave attitude C_s^n (fixed μ, no flexure)
    c_m_n: Array  # (3, 3) C_m^n at t


def _node(mot, t, llh):
    w, _, c, v = imu_truth.master_rates(mot, t, llh)
    return w, c, v


def _mean_rate(mot, t0, t1, llh):
    """(1/T)∫ω_im^m dt over [t0, t1] (3-point Gauss–Legendre; ~1e-12 for sea sway at 10 Hz)."""
    x, w = _GL3
    mid, half = 0.5 * (t0 + t1), 0.5 * (t1 - t0)
    return sum(wi * _node(mot, mid + xi * half, llh)[0] for xi, wi in zip(x, w, strict=True))


def _blank_output():
    return {f: jnp.zeros(4 if f.endswith("_q") else (3, 3) if f.endswith("_c") else 3)
            for f in chain.EpochOutput._fields}


def kinematics(su: Setup, mot, prm: Params, t) -> Kin:
    """The true kinematics of epoch t (s) of one motion sample, and the outputs a filter
    reads from ideal sensors (slave INS on truth, master data Δ = ``prm.delay`` late), with
    the sway amplitudes and periods of ``prm``."""
    mot = with_params(mot, prm, su.study.chain.motion.sway == "sinusoid")
    llh = mot.llh0
    dt = su.dt
    r = prm.lever_arm
    mount = mounting.Mounting(su.c_s0_m, prm.mu)
    c_s_m = mounting.c_s_m(mount, jnp.zeros(3))

    def v_slave(tt):
        w, c, v = _node(mot, tt, llh)
        return lever_arm.slave_velocity_n(llh, c, v, w, r, jnp.zeros(3))

    w0, c0, v0 = _node(mot, t, llh)
    vs, vs_prev = v_slave(t), v_slave(t - dt)
    w_ie, w_en = earth.omega_ie_n(llh), earth.omega_en_n(llh, vs)
    accel = (vs - vs_prev) / dt
    f_n = accel - earth.gravity_n(llh) + jnp.cross(2 * w_ie + w_en, vs)
    wbar = _mean_rate(mot, t - dt, t, llh)
    c_s_n = c0 @ c_s_m
    td = t - prm.delay
    wd, cd, vd = _node(mot, td, llh)
    wd_prev = _node(mot, td - dt, llh)[0]
    wbar_d = _mean_rate(mot, td - dt, td, llh)
    base = _blank_output()
    base.update(t=t, slave_q=dcm_to_quat(c_s_n), slave_v=vs, slave_llh=llh,
                slave_dtheta=c_s_m.T @ wbar * dt, true_master_c=c0, true_slave_c=c_s_n,
                true_master_w=w0, true_slave_v=vs, true_slave_llh=llh, mu=prm.mu,
                slave_v_delayed=vs, slave_dtheta_delayed=c_s_m.T @ wbar * dt)
    out0 = chain.EpochOutput(**{**base, "master_q": dcm_to_quat(c0), "master_v": v0,
                                "master_dtheta": wbar * dt, "master_rate": w0})
    outd = chain.EpochOutput(**{**base, "master_q": dcm_to_quat(cd), "master_v": vd,
                                "master_dtheta": wbar_d * dt, "master_rate": wd})
    return Kin(out0, outd, w0, wd, wd_prev, accel, f_n, w_ie + w_en, c_s_n, c0)


# --------------------------------------------------------------------------------------
# The filter's model at an epoch (what tacmc.mc.engine builds)
# --------------------------------------------------------------------------------------


class FilterEpoch(NamedTuple):
    phi: Array  # (n_f, n_f)
    qd: Array  # (n_f, n_f)
    h: Array  # (m, n_f)
    r: Array  # (m, m)
    cross: Array | None  # (n_f, m)


def filter_epoch(su: Setup, k: Kin, prm: Params) -> FilterEpoch:
    """Φ, Q_d, H, R (and C) of the filter at this epoch, from the error model, the tuning
    and the scheme's channels, on the kinematics the filter sees (master data Δ late)."""
    lay, dt = su.flay, su.dt
    tun = filter_tuning(su, prm)
    flex_f = flexure.discretise(tun.q.flexure, dt)
    phi = error_model.transition(lay, k.f_n, k.w_in, k.c_s_n, flex_f, dt)
    qd = error_model.process_noise(lay, tun.q, k.c_s_n, flex_f, dt)
    ctx = matching.Context(lay=lay, out=k.outd, dt=dt, c_s0_m=su.c_s0_m, r0=prm.lever_arm,
                           master_rate=k.rated, master_rate_prev=k.rated_prev,
                           accel_n=k.accel_n, c_s_n=k.c_s_n, f_n=k.f_n,
                           compensate=su.compensate, integrated=su.integrated,
                           paper_h=su.paper_h, large=False, tuning=tun)
    hs, rs, cs = [], [], []
    for name in su.channels:
        chan = matching.CHANNELS[name]
        rows = chan.measure(ctx)
        hs.append(rows.h)
        rs.append(rows.r if rows.r.ndim == 2 else jnp.diag(rows.r))
        if su.with_cross:
            cs.append(chan.noise_cross(ctx) if chan.noise_cross is not None
                      else jnp.zeros((lay.n, 3)))
    return FilterEpoch(phi, qd, jnp.concatenate(hs), jax.scipy.linalg.block_diag(*rs),
                       jnp.concatenate(cs, axis=1) if su.with_cross else None)


# --------------------------------------------------------------------------------------
# The truth model at an epoch
# --------------------------------------------------------------------------------------


class TruthEpoch(NamedTuple):
    f: Array  # (n_t, n_t) F_k
    g: Array  # (n_t, n_xi) G_k
    j: Array  # (m, n_t) J_k (its column "one" holds no input: see d)
    l_: Array  # (m, n_xi) L_k
    d: dict  # source -> (m,) deterministic input of the rows (on the constant state)
    h_now: Array  # (m, n_t) the rows' Jacobian in the truth at this epoch (J = H_now F + H_prev)


def _rows_exact(su: Setup, k: Kin, prm: Params, out, master_rate):
    """z of every channel of the scheme from ideal sensors on the true kinematics (the
    compensation and the latency as the filter applies them): the deterministic part of
    the measurement."""
    zs = []
    for name in su.channels:
        if name == "velocity":
            z, _ = velocity.measure(su.tlay, out, master_rate, prm.lever_arm, su.c_s0_m,
                                    su.compensate, False)
        elif name == "rate":
            z, _ = rate.measure(su.tlay, out, su.dt, su.c_s0_m, False)
        else:
            z, _ = attitude.measure(su.tlay, out, su.c_s0_m, prm.lever_arm)
        zs.append(z)
    return jnp.concatenate(zs)


def truth_epoch(su: Setup, mot, prm: Params, k: Kin) -> TruthEpoch:
    """F, G, J, L and the deterministic inputs of the truth model over the interval ending
    at this epoch (module docstring); ``k`` the epoch's :func:`kinematics` of motion sample
    ``mot``."""
    ix, nz, dt, lay = su.idx, su.noise, su.dt, su.tlay
    n, m = su.n_t, 3 * len(su.channels)
    f = jnp.eye(n)
    flex = flexure.discretise(flexure.FlexureParams(prm.flexure_sigma, prm.flexure_tau), dt)
    f = f.at[:lay.n, :lay.n].set(error_model.transition(lay, k.f_n, k.w_in, k.c_s_n, flex, dt))
    if su.gyro_gm:
        a = jnp.exp(-dt / prm.gyro_bi_tau)
        f = f.at[:, ix["eps_gm"]].set(f[:, ix["eps"]]).at[ix["eps_gm"], ix["eps_gm"]].set(
            jnp.diag(a))
    if su.accel_gm:
        a = jnp.exp(-dt / prm.accel_bi_tau)
        f = f.at[:, ix["nabla_gm"]].set(f[:, ix["nabla"]]).at[
            ix["nabla_gm"], ix["nabla_gm"]].set(jnp.diag(a))
    # the master INS attitude: φ̇_m = −C_m^n (ε_m + n_m)
    f = f.at[ix["phi_m"], ix["eps_m"]].set(-k.c_m_n * dt)
    g = jnp.zeros((n, su.n_xi))
    sq = jnp.sqrt(dt)
    g = g.at[ix["phi"], nz["g_s"]].set(-k.c_s_n * (prm.gyro_arw * sq))
    g = g.at[ix["dv"], nz["a_s"]].set(k.c_s_n * (prm.accel_vrw * sq))
    lq = flex.chol_q  # (3, 2, 2) per axis over [θ, θ̇]
    th, thd = ix["theta"], ix["theta_dot"]
    fl = nz["flex"].start
    for i in range(3):
        g = g.at[th.start + i, fl + 2 * i].set(lq[i, 0, 0])
        g = g.at[thd.start + i, fl + 2 * i].set(lq[i, 1, 0])
        g = g.at[thd.start + i, fl + 2 * i + 1].set(lq[i, 1, 1])
    if su.gyro_gm:
        a = jnp.exp(-dt / prm.gyro_bi_tau)
        g = g.at[ix["eps_gm"], nz["g_gm"]].set(jnp.diag(prm.gyro_bi * jnp.sqrt(1 - a * a)))
    if su.accel_gm:
        a = jnp.exp(-dt / prm.accel_bi_tau)
        g = g.at[ix["nabla_gm"], nz["a_gm"]].set(jnp.diag(prm.accel_bi * jnp.sqrt(1 - a * a)))
    g = g.at[ix["phi_m"], nz["g_m"]].set(-k.c_m_n * (prm.master_gyro_arw * sq))

    # rows: z = H_now x_k + H_prev x_{k−1} + D ξ + Σ d
    h_now = jnp.zeros((m, n))
    h_prev = jnp.zeros((m, n))
    dmat = jnp.zeros((m, su.n_xi))
    row = 0
    c_m_s0 = su.c_s0_m.T
    for name in su.channels:
        rs = slice(row, row + 3)
        if name == "velocity":
            _, h = velocity.measure(lay, k.out0, k.rate0, prm.lever_arm, su.c_s0_m,
                                    su.compensate, su.flex_lever)
            h_now = h_now.at[rs, :lay.n].set(h)
            if su.compensate:  # Ĉ_m^n = (I − [φ_m×]) C_m^n in the subtracted arm velocity
                z_unc, _ = velocity.measure(lay, k.out0, k.rate0, prm.lever_arm, su.c_s0_m,
                                            False, False)
                z_cmp, _ = velocity.measure(lay, k.out0, k.rate0, prm.lever_arm, su.c_s0_m,
                                            True, False)
                h_now = h_now.at[rs, ix["phi_m"]].set(-skew(z_unc - z_cmp))
            dmat = dmat.at[rs, nz["aid"]].set(-prm.aiding_noise * jnp.eye(3))
        elif name == "rate":
            _, h = rate.measure(lay, k.out0, dt, su.c_s0_m, False)
            # μ and θ columns: the Jacobians of the exact row exp(−[θ×]) exp(−[μ×]) ω̄ − ω̄
            # at the fixed μ (the nominal-mounting H is 1 % off there, |μ||ω||θ| ≈ the
            # gyro noise per epoch)
            w_s0 = c_m_s0 @ k.out0.master_dtheta / dt
            h_mu, kk = jax.jacfwd(lambda a, b, w=w_s0: exp_so3(-b) @ exp_so3(-a) @ w - w,
                                  argnums=(0, 1))(prm.mu, jnp.zeros(3))
            h = h.at[:, ix["mu"]].set(h_mu)
            h = h.at[:, th].set(0.5 * kk + jnp.eye(3) / dt).at[:, thd].set(0.0)
            h_now = h_now.at[rs, :lay.n].set(h)
            h_prev = h_prev.at[rs, th].set(0.5 * kk - jnp.eye(3) / dt)
            if su.gyro_gm:
                h_now = h_now.at[rs, ix["eps_gm"]].set(jnp.eye(3))
            h_now = h_now.at[rs, ix["eps_m"]].set(-c_m_s0)
            dmat = dmat.at[rs, nz["g_s"]].set(jnp.diag(prm.gyro_arw / sq))
            dmat = dmat.at[rs, nz["g_m"]].set(-c_m_s0 * (prm.master_gyro_arw / sq))
        else:
            _, h = attitude.measure(lay, k.out0, su.c_s0_m)
            # μ and θ columns: the Jacobians of the exact φ-angle of D exp([μ×]) exp([θ×])
            # against D at the fixed μ (½ μ × θ: a few arcseconds, against 1″ of noise)
            dm = quat_to_dcm(k.out0.master_q) @ su.c_s0_m
            h_mu, h_th = jax.jacfwd(
                lambda a, b, d=dm: attitude_error(d @ exp_so3(a) @ exp_so3(b), d),
                argnums=(0, 1))(prm.mu, jnp.zeros(3))
            h = h.at[:, ix["mu"]].set(h_mu).at[:, th].set(h_th)
            h_now = h_now.at[rs, :lay.n].set(h)
            h_now = h_now.at[rs, ix["phi_m"]].set(-jnp.eye(3))
        row += 3
    # deterministic inputs: the exact measurement from ideal sensors, less what the linear
    # rows above already give for the states' means (μ)
    z0 = _rows_exact(su, k, prm, k.out0, k.rate0)
    zd = _rows_exact(su, k, prm, k.outd, k.rated)
    mu_part = h_now[:, ix["mu"]] @ prm.mu
    d_arm = jnp.zeros(m)
    d_mu = z0 - mu_part
    row = 0
    for name in su.channels:
        if name == "velocity":  # the rigid arm left in when not compensated
            d_arm = d_arm.at[row:row + 3].set(z0[row:row + 3])
            d_mu = d_mu.at[row:row + 3].set(0.0)
        row += 3
    d = {"lever_arm": d_arm, "initial_mu": d_mu, "latency": zd - z0}
    # jitter: the rows' sensitivity to the latency, white per epoch
    if su.study.chain.errors.delay_jitter_s > 0:
        def z_of(delay):
            kd = kinematics(su, mot, prm._replace(delay=delay), k.out0.t)
            return _rows_exact(su, kd, prm, kd.outd, kd.rated)

        dz = jax.jvp(z_of, (prm.delay,), (jnp.ones_like(prm.delay),))[1]
        dmat = dmat.at[:, nz["jit"]].set((dz * prm.delay_jitter)[:, None])
    j = h_now @ f + h_prev
    l_ = h_now @ g + dmat
    return TruthEpoch(f, g, j, l_, d, h_now)


def initial_moment(su: Setup, k0: Kin, prm: Params, weights) -> Array:
    """E[x_t(0) x_t(0)ᵀ] (n_t × n_t) of the truth at t = 0, each source's part scaled by
    its weight (``weights[SOURCES.index(s)]``, 0 or 1 in the budget)."""
    ix, n = su.idx, su.n_t
    cfg = su.study.chain
    cols, means, vars_, srcs = [], [], [], []

    def add(name_rows, m_vec, v_vec, src):
        for i in range(3):
            col = jnp.zeros(n)
            for rows, mat in name_rows:
                col = col.at[rows].add(mat[:, i])
            cols.append(col)
            means.append(m_vec[i])
            vars_.append(v_vec[i])
            srcs.append(src)

    eye = jnp.eye(3)
    c0 = k0.c_s_n
    # δv₀ = −(flexure lever-arm and survey-error velocity): the slave starts from the
    # surveyed rigid arm
    hv = velocity.measure(su.tlay, k0.out0, k0.rate0, prm.lever_arm, su.c_s0_m, True,
                          su.flex_lever)[1]
    dv = ix["dv"]
    add([(ix["mu"], eye), (ix["phi"], c0)], prm.mu, prm.mu_sigma**2, "initial_mu")
    beta = flexure.BETA_TAU / prm.flexure_tau
    add([(ix["theta"], eye), (ix["phi"], c0), (dv, -hv[:, ix["theta"]])], jnp.zeros(3),
        prm.flexure_sigma**2, "flexure")
    add([(ix["theta_dot"], eye), (dv, -hv[:, ix["theta_dot"]])], jnp.zeros(3),
        (beta * prm.flexure_sigma) ** 2, "flexure")
    add([(ix["phi"], eye)], jnp.zeros(3), jnp.asarray(tuning.att_error_var(cfg)),
        "slave_attitude0")
    fixed = su.fixed_bias
    z3 = jnp.zeros(3)
    add([(ix["eps"], eye)], prm.gyro_bias if fixed else z3, z3 if fixed else prm.gyro_bias**2,
        "slave_gyro_bias")
    add([(ix["nabla"], eye)], prm.accel_bias if fixed else z3,
        z3 if fixed else prm.accel_bias**2, "slave_accel_bias")
    if su.gyro_gm:
        add([(ix["eps_gm"], eye)], z3, prm.gyro_bi**2, "slave_gyro_bias")
    if su.accel_gm:
        add([(ix["nabla_gm"], eye)], z3, prm.accel_bi**2, "slave_accel_bias")
    if "dr" in ix:
        add([(ix["dr"], eye), (dv, -hv[:, ix["dr"]])], z3, prm.lever_arm_sigma**2, "lever_arm")
    add([(ix["eps_m"], eye)], z3, prm.master_gyro_bias**2, "master_gyro_bias")
    s = jnp.stack(cols, axis=1)  # (n_t, n_ζ)
    w = jnp.asarray([weights[SOURCES.index(src)] for src in srcs])
    mvec = jnp.stack(means) * w
    var = jnp.stack(vars_) * w
    one = jnp.zeros(n).at[ix["one"]].set(1.0)
    mean = s @ mvec + one
    return s @ jnp.diag(var) @ s.T + jnp.outer(mean, mean)


def noise_weights(su: Setup, weights) -> Array:
    """(n_ξ,) the weight of each noise's source (budget masks)."""
    src = {"g_s": "slave_arw", "a_s": "slave_vrw", "flex": "flexure", "g_gm": "slave_gyro_bias",
           "a_gm": "slave_accel_bias", "g_m": "master_arw", "aid": "master_velocity",
           "jit": "latency"}
    out = jnp.zeros(su.n_xi)
    for g, sl in su.noise.items():
        out = out.at[sl].set(weights[SOURCES.index(src[g])])
    return out

