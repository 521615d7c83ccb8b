"""The physical chain against independent references: truth as an inverse pair of the
strapdown, lever arm against finite differences, delay against closed-form truth, batch
invariance, and validation before compute."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tacmc  # noqa: F401  (x64)
from tacmc import chain
from tacmc import schema as config
from tacmc.frames import earth
from tacmc.frames.rotation import attitude_error, quat_to_dcm
from tacmc.mc import batch
from tacmc.truth import imu_truth, motion, mounting
from tacmc.units import ARCMIN, ARCSEC, DEG


def _ideal(**overrides):
    cfg = config.ChainConfig()
    cfg.sensors.master_imu = "ideal"
    cfg.sensors.slave_imu = "ideal"
    cfg.slave_init = "truth"
    cfg.master.aiding = "none"  # free-inertial master: the inverse pair is checked on both INSs
    for k, v in overrides.items():
        obj = cfg
        *path, last = k.split(".")
        for p in path:
            obj = getattr(obj, p)
        setattr(obj, last, v)
    return cfg


def _keys(n, seed=0):
    return jax.vmap(lambda i: jax.random.fold_in(jax.random.key(seed), i))(jnp.arange(n))


def _final_errors(cfg, n=2):
    ch = chain.build(cfg)
    _, out = jax.jit(jax.vmap(lambda k: ch.run(k)))(_keys(n))
    last = jax.tree.map(lambda x: x[:, -1], out)
    att_s = jax.vmap(lambda q, c: attitude_error(quat_to_dcm(q), c))(last.slave_q,
                                                                     last.true_slave_c)
    att_m = jax.vmap(lambda q, c: attitude_error(quat_to_dcm(q), c))(last.master_q,
                                                                     last.true_master_c)
    return (np.abs(att_m).max() / ARCSEC, np.abs(last.master_v - last.true_master_v).max(),
            np.abs(att_s).max() / ARCSEC, np.abs(last.slave_v - last.true_slave_v).max())


def test_ideal_sensors_reproduce_truth_moored_600s():
    """Paper §7 sway, flexure 10′ with flexure-induced lever arm, r = [10, 10, 5] m."""
    att_m, vel_m, att_s, vel_s = _final_errors(_ideal())
    print(f"moored 600 s: master {att_m:.2e}″ {vel_m:.2e} m/s, slave {att_s:.2e}″ "
          f"{vel_s:.2e} m/s")
    assert att_m <= 0.01 and att_s <= 0.01
    assert vel_m <= 1e-3 and vel_s <= 1e-3


def test_ideal_sensors_reproduce_truth_sailing_turn_spectrum_heave():
    cfg = _ideal(**{"motion.kind": "sailing", "motion.speed_mps": 10.0,
                    "motion.course_deg": 30.0, "motion.turn_angle_deg": 90.0,
                    "motion.turn_start_s": 100.0, "motion.turn_duration_s": 60.0,
                    "motion.sway": "spectrum", "motion.heave_amp_m": 1.0,
                    "duration_s": 300.0})
    att_m, vel_m, att_s, vel_s = _final_errors(cfg)
    print(f"sailing+turn 300 s: master {att_m:.2e}″ {vel_m:.2e} m/s, slave {att_s:.2e}″ "
          f"{vel_s:.2e} m/s")
    assert att_m <= 0.01 and att_s <= 0.01
    assert vel_m <= 1e-3 and vel_s <= 1e-3


def _paper_sway(**kw):
    """The paper's §7 sway (fixed phases) as MotionParams; other fields from ``kw``."""
    base = dict(heave_amp=0.0, heave_freq=0.1, heave_phase=0.0, speed=0.0, course0=0.0,
                turn_start=0.0, turn_duration=1.0, turn_angle=0.0,
                llh0=jnp.array([0.5, 2.0, 0.0]))
    base.update(kw)
    return motion.MotionParams(
        sway_amp=jnp.array([[10 * DEG], [12.5 * DEG], [5 * DEG]]),
        sway_freq=jnp.array([[1 / 6], [1 / 12], [1 / 8]]),
        sway_phase=jnp.array([[0.3], [1.1], [2.0]]),
        **{k: jnp.asarray(v, dtype=jnp.float64) for k, v in base.items()})


def _smooth_flexure(t):
    """A deterministic, smooth θ(t) (slave axes, rad) to exercise the flexure terms."""
    a = jnp.array([8.0, -5.0, 6.0]) * ARCMIN
    w = jnp.array([0.3, 0.5, 0.2])
    return a * jnp.sin(w * t + 0.4)


def test_lever_arm_specific_force_and_rate_against_finite_differences():
    """Slave ideal f and ω (from inverse mechanisation) against finite differences of the
    slave's own true velocity and attitude, through the ENU mechanisation equation."""
    p = _paper_sway(heave_amp=1.0, speed=8.0, course0=0.5, turn_duration=60.0,
                    turn_angle=1.0, llh0=jnp.array([0.5, 2.0, 10.0]))
    mount = mounting.Mounting(mounting.nominal(jnp.array([0.0, 0.0, 60 * DEG])),
                              jnp.array([20.0, 40.0, 10.0]) * ARCMIN)
    r0 = jnp.array([10.0, 10.0, 5.0])
    llh = p.llh0

    def at(t):
        v = motion.velocity(p, t)
        th, thd = jax.jvp(_smooth_flexure, (t,), (jnp.ones_like(t),))
        # the position moves linearly near t (only slow earth terms depend on it)
        return imu_truth.node(p, mount, r0, True, t, llh + earth.llh_rate(llh, v) * (t - 20.0),
                              earth.llh_rate(llh, v), th, thd)

    t, dt = jnp.array(20.0), 1e-4  # central differences: O(dt²) ≈ 1e-10 here
    n0, nm, np_ = at(t), at(t - dt), at(t + dt)
    s0, sm, sp = (imu_truth.slave_truth(n, mount, r0, True, *jax.jvp(_smooth_flexure, (tt,),
                                                                   (1.0,)))
                  for n, tt in ((n0, t), (nm, t - dt), (np_, t + dt)))
    # finite-difference slave acceleration in its own (moving) ENU frame
    v_dot = (sp.v - sm.v) / (2 * dt)
    llh_s, v_s = s0.llh, s0.v
    w_ie, w_en = earth.omega_ie_n(llh_s), earth.omega_en_n(llh_s, v_s)
    f_n = v_dot + jnp.cross(2 * w_ie + w_en, v_s) - earth.gravity_n(llh_s)
    f_fd = s0.c_s_n.T @ f_n
    # the r̈ = θ̈^m × r₀ term is not in node.f_s (the chain integrates it as an increment)
    th_dd = jax.jvp(lambda s: jax.jvp(_smooth_flexure, (s,), (1.0,))[1], (t,), (1.0,))[1]
    f_model = n0.f_s + n0.c_s_m.T @ jnp.cross(mount.c_s0_m @ th_dd, r0)
    np.testing.assert_allclose(f_model, f_fd, rtol=0, atol=1e-7)
    # lever arm visibly matters: the slave's f differs from the rotated master's by far more
    assert float(jnp.linalg.norm(f_model - n0.c_s_m.T @ n0.f_m)) > 1e-2
    # gyro: ω_is^s = C_n^s(ω_ie + ω_en) + ω_ns^s, ω_ns^s from finite differences of C_s^n
    c_dot = (sp.c_s_n - sm.c_s_n) / (2 * dt)
    k = s0.c_s_n.T @ c_dot
    w_ns = 0.5 * jnp.array([k[2, 1] - k[1, 2], k[0, 2] - k[2, 0], k[1, 0] - k[0, 1]])
    w_fd = s0.c_s_n.T @ (w_ie + w_en) + w_ns
    th, thd = jax.jvp(_smooth_flexure, (t,), (1.0,))
    w_model = n0.w_s + mounting.relative_rate(th, thd)
    np.testing.assert_allclose(w_model, w_fd, rtol=0, atol=1e-9)


def test_lever_arm_acceleration_closed_form_rigid():
    """Without flexure: C_s^m f_s − f_m = ω̇×r + ω×(ω×r) up to the gravity gradient."""
    p = _paper_sway()
    mount = mounting.Mounting(mounting.nominal(jnp.zeros(3)), jnp.zeros(3))
    r = jnp.array([10.0, 10.0, 5.0])
    t = jnp.array(3.0)
    z = jnp.zeros(3)
    n = imu_truth.node(p, mount, r, False, t, p.llh0, z, z, z)
    w = n.w_m
    w_dot = jax.jvp(lambda s: imu_truth.node(p, mount, r, False, s, p.llh0, z, z, z).w_m,
                    (t,), (1.0,))[1]
    expected = jnp.cross(w_dot, r) + jnp.cross(w, jnp.cross(w, r))
    np.testing.assert_allclose(n.f_s - n.f_m, expected, rtol=0, atol=1e-4)  # gradient ~3e-5
    assert float(jnp.linalg.norm(expected)) > 0.05


def test_delayed_master_stream_equals_truth_at_t_minus_delay():
    cfg = _ideal(**{"errors.delay_s": 0.05, "duration_s": 20.0})
    ch = chain.build(cfg)
    _, out = jax.jit(lambda k: ch.run(k, 1))(_keys(1)[0])
    real = ch.draw(_keys(1)[0])
    t_late = out.t - 0.05
    c_true = jax.vmap(lambda t: motion.attitude(real.motion, t))(t_late)
    v_true = jax.vmap(lambda t: motion.velocity(real.motion, t))(t_late)
    err = jax.vmap(lambda q, c: attitude_error(quat_to_dcm(q), c))(out.master_q, c_true)
    assert float(jnp.abs(err[1:]).max()) < 0.01 * ARCSEC
    assert float(jnp.abs(out.master_v[1:] - v_true[1:]).max()) < 1e-6
    # and the undelayed truth differs by the sway motion over 50 ms: far more than that
    err0 = jax.vmap(lambda q, c: attitude_error(quat_to_dcm(q), c))(out.master_q,
                                                                    out.true_master_c)
    assert float(jnp.abs(err0).max()) > 100 * ARCSEC


def test_batch_invariance_one_vs_1000():
    """Realisation i is bit-identical alone or in a batch of 1000 (all error sources on)."""
    cfg = config.ChainConfig(duration_s=0.2)
    cfg.errors.delay_s, cfg.errors.delay_jitter_s = 0.02, 0.005
    cfg.errors.mu_sigma_arcmin = [5.0, 5.0, 5.0]
    cfg.sensors.slave_imu = "tactical"
    cfg.motion.sway = "spectrum"
    ch = chain.build(cfg)

    def fn(k):
        return ch.run(k, 1)[1]

    base = jax.random.key(7)
    many = batch.run_realisations(fn, base, np.arange(1000))
    for i in (0, 437, 999):
        alone = batch.run_realisations(fn, base, [i])
        for a, b in zip(jax.tree.leaves(alone), jax.tree.leaves(many), strict=True):
            assert np.array_equal(np.asarray(a[0]), np.asarray(b[i]), equal_nan=True)
    # and distinct realisations really differ
    assert not np.array_equal(np.asarray(many.slave_v[0]), np.asarray(many.slave_v[1]))


def test_platform_master_has_no_rate_output_and_carries_its_errors():
    cfg = config.ChainConfig(duration_s=2.0)
    cfg.master.type = "platform"
    ch = chain.build(cfg)
    _, out = jax.jit(lambda k: ch.run(k, 10))(_keys(1)[0])
    assert np.all(np.isnan(np.asarray(out.master_dtheta)))
    err = jax.vmap(lambda q, c: attitude_error(quat_to_dcm(q), c))(out.master_q,
                                                                   out.true_master_c)
    assert 0 < float(jnp.abs(err).max()) < 5 * ARCMIN


def test_noisy_chain_runs_finite_and_slave_starts_from_master_times_mounting():
    cfg = config.ChainConfig(duration_s=1.0)
    ch = chain.build(cfg)
    real = ch.draw(_keys(1)[0])
    c0 = ch.init(real)
    # slave starts at master × nominal mounting: its φ-angle error is +(μ + θ(0)), s axes
    c_s_n = imu_truth.slave_truth(c0.node, real.mount, jnp.array(cfg.errors.lever_arm_m), True,
                                  real.flex0.theta, real.flex0.theta_dot).c_s_n
    phi_n = attitude_error(quat_to_dcm(c0.slave_ins.q), c_s_n)
    phi_s = c_s_n.T @ phi_n
    np.testing.assert_allclose(phi_s, real.mount.mu + real.flex0.theta, rtol=0.02, atol=1e-6)
    _, out = jax.jit(lambda k: ch.run(k, 1))(_keys(1)[0])
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(out))


BAD = [
    ("duration_s", -1.0), ("duration_s", 0.0), ("filter_rate_hz", 30.0),
    ("sensors.imu_rate_hz", 0.0), ("errors.flexure_sigma_arcmin", [10.0, -1.0, 10.0]),
    ("sensors.slave_imu", "nope"), ("master.type", "gimbal"), ("motion.kind", "drifting"),
    ("errors.delay_s", float("nan")), ("errors.flexure_tau_s", [60.0, 0.0, 60.0]),
    ("motion.sway_period_s", [6.0, 12.0]), ("errors.delay_s", 5.0),
    ("master.platform_grade", "unknown"), ("slave_position", "glued"),
    ("master.aiding", "gps"), ("master.aiding_vel_noise_mps", -0.1),
]


@pytest.mark.parametrize("key,value", BAD)
def test_bad_input_fails_at_once_naming_the_parameter(key, value):
    cfg = config.ChainConfig()
    obj = cfg
    *path, last = key.split(".")
    for p in path:
        obj = getattr(obj, p)
    setattr(obj, last, value)
    with pytest.raises(config.ConfigError, match=key.replace(".", r"\.").split("[")[0]):
        chain.build(cfg)


def test_unknown_key_rejected():
    with pytest.raises(config.ConfigError, match="duration"):
        config.from_dict({"duratoin_s": 3.0})
    with pytest.raises(config.ConfigError, match="mu_arcmn"):
        config.from_dict({"errors": {"mu_arcmn": [1, 2, 3]}})
    cfg = config.from_dict({"errors": {"lever_arm_m": [1.0, 2.0, 3.0]}, "duration_s": 60.0})
    assert cfg.errors.lever_arm_m == [1.0, 2.0, 3.0] and dataclasses.is_dataclass(cfg.errors)



def test_gravity_gradient_matches_exact_gravitation_difference():
    """Γ^n d (used per IMU step) against the exact G(r_s) − G(r_m) of the earth model."""
    from tacmc.truth import lever_arm

    llh = jnp.array([0.6, 2.0, 30.0])
    c_m_n = jnp.eye(3)
    for d in (jnp.array([10.0, 10.0, 5.0]), jnp.array([-15.0, 3.0, -8.0])):
        llh_s = lever_arm.slave_position(llh, c_m_n, d)
        exact = lever_arm.gravitation_difference_m(llh, llh_s, c_m_n)
        linear = lever_arm.gravitation_gradient_n(llh) @ d
        assert float(jnp.linalg.norm(exact)) > 1e-5  # the gradient term is real (~3e-5)
        np.testing.assert_allclose(linear, exact, rtol=0, atol=1e-9)
