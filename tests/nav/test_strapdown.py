"""Strapdown used alone: the sequence driver, the start from Euler angles, the helper from
sampled rates to increments, and a closed-form inverse pair (a stationary, level IMU whose
exact increments are the earth rate and the reaction to gravity)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from tacmc.frames import earth
from tacmc.frames.rotation import dcm_to_euler, euler_to_dcm, quat_to_dcm
from tacmc.nav import strapdown
from tacmc.units import DEG


def test_init_from_euler_angles_is_the_dcm_start():
    att = jnp.array([2.0, -3.0, 60.0]) * DEG
    s = strapdown.init_euler(att, [0.0, 0.0, 0.0], [30 * DEG, 120 * DEG, 0.0])
    ref = strapdown.init(euler_to_dcm(att), jnp.zeros(3), jnp.array([30 * DEG, 120 * DEG, 0]))
    np.testing.assert_array_equal(np.asarray(s.q), np.asarray(ref.q))
    np.testing.assert_allclose(np.asarray(dcm_to_euler(quat_to_dcm(s.q))), np.asarray(att),
                               atol=1e-14)


def test_run_is_the_step_loop():
    rng = np.random.default_rng(0)
    dth, dv = rng.normal(0, 1e-3, (50, 3)), rng.normal(0, 1e-2, (50, 3)) + [0, 0, 0.098]
    s0 = strapdown.init_euler([0.01, 0.02, 1.0], [1.0, 2.0, 0.0], [0.5, 2.0, 10.0])
    final, traj = jax.jit(strapdown.run, static_argnums=3)(s0, dth, dv, 0.01)
    s = s0
    for k in range(50):
        s = strapdown.step(s, jnp.asarray(dth[k]), jnp.asarray(dv[k]), 0.01)
        np.testing.assert_allclose(np.asarray(traj.v[k]), np.asarray(s.v), rtol=1e-13,
                                   atol=1e-15)
    np.testing.assert_allclose(np.asarray(final.q), np.asarray(s.q), rtol=1e-13, atol=1e-15)
    assert traj.q.shape == (50, 4) and traj.llh.shape == (50, 3)


def test_trapezoid_increments_are_exact_for_linear_rates():
    h, k = 0.01, 200
    t = np.arange(k + 1) * h
    a, b = np.array([0.1, -0.2, 0.05]), np.array([0.3, 0.1, -0.4])
    rate = a + np.outer(t, b)  # ω(t) = a + b t: ∫ over [t_k, t_k+1] = a h + b (t²/2)|
    exact = a * h + 0.5 * np.outer(t[1:] ** 2 - t[:-1] ** 2, b)
    dth, dv = strapdown.increments_from_rates(rate, rate, h)
    np.testing.assert_allclose(np.asarray(dth), exact, rtol=1e-12, atol=1e-17)
    # rate × h at the interval's start (what the docstring warns against) is b h²/2 off
    rect = rate[:-1] * h
    np.testing.assert_allclose(exact - rect, np.broadcast_to(0.5 * b * h**2, exact.shape),
                               rtol=1e-9)


def test_stationary_level_imu_stays_put():
    """Inverse pair, closed form: at rest on the earth, level and north-pointing, the body
    sees ω_ie^n and the reaction to gravity; 600 s of those exact increments at 100 Hz keep
    the solution at rest (measured: velocity 2e-10 m/s, attitude 1e-9″, height 6e-8 m)."""
    lat, h, n = 30 * DEG, 0.01, 60_000
    llh = jnp.array([lat, 120 * DEG, 0.0])
    c_b_n = jnp.eye(3)  # level, yaw 0 (body forward = north, right = east)
    w_b = c_b_n.T @ earth.omega_ie_n(llh)
    f_b = c_b_n.T @ (-earth.gravity_n(llh))
    s0 = strapdown.init(c_b_n, jnp.zeros(3), llh)
    final, _ = jax.jit(strapdown.run, static_argnums=3)(
        s0, jnp.tile(w_b * h, (n, 1)), jnp.tile(f_b * h, (n, 1)), h)
    assert float(jnp.max(jnp.abs(final.v))) < 1e-8
    att_err = np.asarray(dcm_to_euler(quat_to_dcm(final.q)))
    assert np.max(np.abs(att_err)) < 1e-6 * DEG / 3600
    assert abs(float(final.llh[2])) < 1e-6
