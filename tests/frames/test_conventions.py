"""Pin every rule of docs/conventions.md with an independent construction."""

import jax.numpy as jnp
import numpy as np
import pytest

import tacmc  # noqa: F401  (x64)
from tacmc.frames import earth
from tacmc.frames.rotation import (
    attitude_error,
    dcm_to_euler,
    dcm_to_quat,
    euler_to_dcm,
    exp_so3,
    quat_mul,
    quat_to_dcm,
    right_jacobian,
    rotvec_to_quat,
    skew,
)
from tacmc.truth import mounting
from tacmc.units import ARCMIN, DEG, DEG_PER_H


def test_enu_and_body_axes_yaw_is_counter_clockwise():
    # Yaw +90 deg: the bow (body y) points west (-x of ENU); starboard (body x) points north.
    c = np.asarray(euler_to_dcm(jnp.array([0.0, 0.0, 90 * DEG])))
    np.testing.assert_allclose(c @ [0, 1, 0], [-1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(c @ [1, 0, 0], [0, 1, 0], atol=1e-15)


def test_pitch_bow_up_and_roll_right_wing_down():
    c = np.asarray(euler_to_dcm(jnp.array([10 * DEG, 0.0, 0.0])))
    assert (c @ [0, 1, 0])[2] > 0  # bow up
    c = np.asarray(euler_to_dcm(jnp.array([0.0, 10 * DEG, 0.0])))
    assert (c @ [1, 0, 0])[2] < 0  # starboard down


def test_euler_order_is_yaw_pitch_roll():
    p, r, y = 0.3, -0.4, 1.2

    def rx(a):
        return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])

    def ry(a):
        return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])

    def rz(a):
        return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])

    np.testing.assert_allclose(euler_to_dcm(jnp.array([p, r, y])), rz(y) @ rx(p) @ ry(r),
                               atol=1e-15)
    np.testing.assert_allclose(dcm_to_euler(euler_to_dcm(jnp.array([p, r, y]))), [p, r, y],
                               atol=1e-14)


def test_quaternion_is_scalar_first_hamilton_rotating_body_to_nav():
    # 90 deg about up: q = [cos45, 0, 0, sin45]; v^n = q v^b q*.
    q = jnp.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])
    v_b = jnp.array([0.0, 1.0, 0.0])
    qv = quat_mul(quat_mul(q, jnp.concatenate([jnp.zeros(1), v_b])), q * jnp.array([1, -1, -1, -1]))
    np.testing.assert_allclose(qv[1:], [-1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(quat_to_dcm(q) @ v_b, [-1, 0, 0], atol=1e-15)
    c = euler_to_dcm(jnp.array([0.2, -0.1, 2.5]))
    np.testing.assert_allclose(quat_to_dcm(dcm_to_quat(c)), c, atol=1e-15)
    np.testing.assert_allclose(quat_to_dcm(rotvec_to_quat(jnp.array([0.1, 0.2, -0.3]))),
                               exp_so3(jnp.array([0.1, 0.2, -0.3])), atol=1e-15)


def test_phi_angle_sign():
    c = euler_to_dcm(jnp.array([0.1, 0.2, 0.3]))
    phi = jnp.array([1e-4, -2e-4, 3e-4])
    c_est = (jnp.eye(3) - skew(phi)) @ c
    np.testing.assert_allclose(attitude_error(c_est, c), phi, rtol=1e-6, atol=1e-12)


def test_mounting_first_order_and_rate_residual_sign():
    mount = mounting.Mounting(mounting.nominal(jnp.array([0, 0, 60 * DEG])),
                              jnp.array([20.0, 40.0, 10.0]) * ARCMIN)
    theta = jnp.array([3.0, -2.0, 5.0]) * ARCMIN
    c_m_s = mounting.c_s_m(mount, theta).T
    alpha = mount.mu + theta
    approx = (jnp.eye(3) - skew(alpha)) @ mount.c_s0_m.T
    assert float(jnp.max(jnp.abs(c_m_s - approx))) < 2 * float(alpha @ alpha)
    w_m = jnp.array([0.1, -0.05, 0.02])
    w_nom = mount.c_s0_m.T @ w_m
    resid = c_m_s @ w_m - w_nom
    # equal to first order: the remainder is O(|α|² |ω|)
    second_order = float(alpha @ alpha) * float(jnp.linalg.norm(w_m))
    np.testing.assert_allclose(resid, jnp.cross(w_nom, alpha), rtol=0, atol=second_order)
    assert float(jnp.linalg.norm(resid)) > 10 * second_order


def test_relative_rate_is_right_jacobian_of_flexure():
    # Finite-difference body rate of exp([θ(t)×]) against J_r(θ) θ̇.
    th0, thd = jnp.array([0.2, -0.1, 0.3]), jnp.array([0.01, 0.02, -0.03])
    dt = 1e-6
    r0, r1 = exp_so3(th0 - 0.5 * dt * thd), exp_so3(th0 + 0.5 * dt * thd)
    k = r0.T @ (r1 - r0) / dt
    w_fd = 0.5 * jnp.array([k[2, 1] - k[1, 2], k[0, 2] - k[2, 0], k[1, 0] - k[0, 1]])
    np.testing.assert_allclose(right_jacobian(th0) @ thd, w_fd, rtol=1e-6, atol=1e-12)


def test_gravity_and_earth_rate_in_enu():
    llh = jnp.array([45 * DEG, 0.0, 0.0])
    g = earth.gravity_n(llh)
    assert g[2] < 0 and abs(float(g[2]) + 9.806) < 2e-3  # WGS-84 at 45 deg ~ 9.8062 m/s^2
    w = earth.omega_ie_n(llh)
    assert w[0] == 0 and w[1] > 0 and w[2] > 0  # north and up components at north latitude
    np.testing.assert_allclose(float(jnp.linalg.norm(w)), 15.041 * DEG_PER_H, rtol=1e-3)


def test_gravity_equator_and_pole_match_wgs84():
    assert float(earth.gravity(jnp.array([0.0, 0.0, 0.0]))) == pytest.approx(9.7803253359)
    assert float(earth.gravity(jnp.array([np.pi / 2, 0.0, 0.0]))) == pytest.approx(
        9.8321849378, rel=1e-9)


def test_llh_ecef_round_trip_and_c_n_e_columns():
    llh = jnp.array([0.6, 2.1, 150.0])
    r = earth.llh_to_ecef(llh)
    back = earth.ecef_to_llh_near(r + 0.0, llh + jnp.array([1e-4, -1e-4, 30.0]))
    np.testing.assert_allclose(back, llh, rtol=0, atol=1e-9)
    # Up column of C_n^e is the ellipsoid normal: moving along it changes h only.
    up = earth.c_n_e(llh)[:, 2]
    moved = earth.ecef_to_llh_near(r + 5.0 * up, llh)
    np.testing.assert_allclose(moved, llh + jnp.array([0.0, 0.0, 5.0]), atol=1e-9)
