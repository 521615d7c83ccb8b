"""Inverse mechanisation: ideal master and slave IMU increments from the ship's motion.

For each IMU interval [t_{k−1}, t_k] (length h) the generator returns the ideal angle
increments Δθ = ∫ω_ib^b dt (rad) and velocity increments Δv = ∫f^b dt (m/s) of the master
(body m) and the slave (body s), and the true navigation states of both at t_k.

Master, from the closed-form motion (:mod:`tacmc.motion`) and the ENU mechanisation
(exact by definition of v^n as the ground velocity in the moving ENU frame):

    ω_ib^b = C_n^b (ω_ie^n + ω_en^n) + ω_nb^b,     [ω_nb^b×] = C_n^b Ċ_b^n
    f^b    = C_n^b (v̇^n + (2ω_ie^n + ω_en^n) × v^n − g^n)

Slave: gyro ω_is^s = C_m^s ω_im^m + J_r(θ) θ̇ (:mod:`tacmc.mounting`); accelerometer from
the rigid-body lever-arm relation with flexure (:mod:`tacmc.lever_arm`).

Integration: Simpson's rule on the smooth parts (nodes t_{k−1}, t_{k−½}, t_k; the end node
is carried to the next interval, so two evaluations per step; error h⁵/2880·|∂⁴ω|, ~1e-15 rad
per step for sea sway at 100 Hz). The flexure process is only once differentiable, so its
parts are integrated as exact increments: ∫J_r(θ)θ̇ dt ≈ J_r(θ_½)(θ_k − θ_{k−1}) and
∫C_m^s r̈ dt ≈ C_m^s(t_½)(ṙ_k − ṙ_{k−1}). Position is integrated on the ellipsoid with
Simpson's rule on llh_rate (it enters only the slowly varying earth terms).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from tacmc import earth, lever_arm, motion, mounting
from tacmc.rotation import euler_to_dcm


class NodeKinematics(NamedTuple):
    """True kinematics at one instant: what the increments need (master m, slave s)."""

    c_m_n: Array  # (3,3) C_m^n, master ENU
    v_m: Array  # (3,) m/s, master ground velocity, ENU
    llh_m: Array  # (3,) master position
    w_m: Array  # (3,) rad/s ω_im^m (ideal master gyro rate)
    f_m: Array  # (3,) m/s² f^m (ideal master accelerometer)
    w_s: Array  # (3,) rad/s C_m^s ω_im^m: slave gyro rate except the flexure rate term
    f_s: Array  # (3,) m/s² slave specific force in s axes except the r̈ term
    c_s_m: Array  # (3,3) true C_s^m


class SlaveTruth(NamedTuple):
    """The slave's true navigation state, in its own ENU frame."""

    llh: Array  # (3,)
    v: Array  # (3,) m/s ground velocity
    c_s_n: Array  # (3,3) C_s^{n_s}


def body_rate(e, e_dot):
    """ω_nb^b (rad/s) of C_b^n = R_z(ψ)R_x(θ)R_y(γ) for Euler [θ, γ, ψ] and their rates.

    ω = R_yᵀ(γ)[R_xᵀ(θ) ψ̇ e_z + θ̇ e_x] + γ̇ e_y (docs/conventions.md §3).
    """
    sp, cp = jnp.sin(e[0]), jnp.cos(e[0])
    sr, cr = jnp.sin(e[1]), jnp.cos(e[1])
    pd, rd, yd = e_dot[0], e_dot[1], e_dot[2]
    return jnp.stack([cr * pd - sr * cp * yd, rd + sp * yd, sr * pd + cr * cp * yd])


def master_rates(p: motion.MotionParams, t, llh):
    """(ω_im^m, f^m, C_m^n, v^n) of the ship at time t (s) and position llh."""
    e, e_dot = jax.jvp(lambda s: motion.euler(p, s), (t,), (jnp.ones_like(t),))
    v, v_dot = jax.jvp(lambda s: motion.velocity(p, s), (t,), (jnp.ones_like(t),))
    c = euler_to_dcm(e)
    w_ie = earth.omega_ie_n(llh)
    w_en = earth.omega_en_n(llh, v)
    w_ib = c.T @ (w_ie + w_en) + body_rate(e, e_dot)
    f_n = v_dot + jnp.cross(2.0 * w_ie + w_en, v) - earth.gravity_n(llh)
    return w_ib, c.T @ f_n, c, v


def master_rates_with_derivative(p, t, llh, llh_dot):
    """As :func:`master_rates`, plus ω̇_im^m (rad/s²) by forward-mode AD.

    Near t the position moves as llh + llh_dot (τ − t), which makes the derivative of the
    earth and transport rates exact at t.
    """

    def at(tau):
        w_ib, f_b, c, v = master_rates(p, tau, llh + llh_dot * (tau - t))
        return w_ib, (f_b, c, v)

    w, w_dot, (f, c, v) = jax.jvp(at, (t,), (jnp.ones_like(t),), has_aux=True)
    return w, w_dot, f, c, v


def lever_arm_of(mount, r0, flex_lever: bool, theta, theta_dot):
    """(r, ṙ) in master axes (m, m/s) for flexure θ, θ̇."""
    if not flex_lever:
        return r0, jnp.zeros(3, dtype=r0.dtype)
    return (lever_arm.offset(r0, mounting.flexure_in_master(mount, theta)),
            lever_arm.offset_rate(r0, mounting.flexure_in_master(mount, theta_dot)))


def node(p, mount: mounting.Mounting, r0, flex_lever: bool, t, llh, llh_dot, theta, theta_dot):
    """True kinematics of master and slave at time t (s) for flexure θ, θ̇ (slave axes)."""
    w, w_dot, f, c_m_n, v_m = master_rates_with_derivative(p, t, llh, llh_dot)
    c_s_m = mounting.c_s_m(mount, theta)
    c_m_s = c_s_m.T
    r, r_dot = lever_arm_of(mount, r0, flex_lever, theta, theta_dot)
    d_g = c_m_n.T @ (lever_arm.gravitation_gradient_n(llh) @ (c_m_n @ r))
    f_s = c_m_s @ (f + lever_arm.acceleration(w, w_dot, r, r_dot) - d_g)
    return NodeKinematics(c_m_n, v_m, llh, w, f, c_m_s @ w, f_s, c_s_m)


def slave_truth(n: NodeKinematics, mount, r0, flex_lever: bool, theta, theta_dot) -> SlaveTruth:
    """The slave's position, velocity and attitude in its own ENU frame, exactly (ECEF)."""
    r, r_dot = lever_arm_of(mount, r0, flex_lever, theta, theta_dot)
    llh_s = lever_arm.slave_position(n.llh_m, n.c_m_n, r)
    c_nm_ns = lever_arm.frame_rotation(n.llh_m, llh_s)
    v_s = c_nm_ns @ lever_arm.slave_velocity_n(n.llh_m, n.c_m_n, n.v_m, n.w_m, r, r_dot)
    return SlaveTruth(llh_s, v_s, c_nm_ns @ n.c_m_n @ n.c_s_m)


class Increments(NamedTuple):
    """Ideal IMU output over one interval and the truth at its end."""

    dtheta_m: Array  # (3,) rad
    dv_m: Array  # (3,) m/s
    dtheta_s: Array  # (3,) rad
    dv_s: Array  # (3,) m/s
    end: NodeKinematics


def interval(p, mount, r0, flex_lever: bool, start: NodeKinematics, t0, h,
             theta0, theta_dot0, theta1, theta_dot1) -> Increments:
    """Ideal increments over [t0, t0 + h] given the start node and the flexure at both ends.

    ``start`` must be the node at t0 (carried from the previous interval).
    """
    llh0 = start.llh_m
    rate0 = earth.llh_rate(llh0, start.v_m)
    # Flexure at the midpoint: cubic Hermite from both ends (θ is C¹).
    theta_h = 0.5 * (theta0 + theta1) + h * (theta_dot0 - theta_dot1) / 8.0
    theta_dot_h = 0.5 * (theta_dot0 + theta_dot1)
    llh_h = llh0 + 0.5 * h * rate0
    v_h = motion.velocity(p, t0 + 0.5 * h)
    rate_h = earth.llh_rate(llh_h, v_h)
    mid = node(p, mount, r0, flex_lever, t0 + 0.5 * h, llh_h, rate_h, theta_h, theta_dot_h)
    llh_pred = llh0 + h * rate_h
    v1 = motion.velocity(p, t0 + h)
    rate1 = earth.llh_rate(llh_pred, v1)
    llh1 = llh0 + h / 6.0 * (rate0 + 4.0 * rate_h + rate1)
    end = node(p, mount, r0, flex_lever, t0 + h, llh1, earth.llh_rate(llh1, v1),
               theta1, theta_dot1)

    def simpson(a, b, c):
        return h / 6.0 * (a + 4.0 * b + c)

    dtheta_m = simpson(start.w_m, mid.w_m, end.w_m)
    dv_m = simpson(start.f_m, mid.f_m, end.f_m)
    dtheta_s = simpson(start.w_s, mid.w_s, end.w_s) + mounting.relative_rate(
        theta_h, theta1 - theta0
    )
    dv_s = simpson(start.f_s, mid.f_s, end.f_s)
    if flex_lever:
        d_theta_dot_m = mounting.flexure_in_master(mount, theta_dot1 - theta_dot0)
        dv_s = dv_s + mid.c_s_m.T @ lever_arm.offset_rate(r0, d_theta_dot_m)
    return Increments(dtheta_m, dv_m, dtheta_s, dv_s, end)


def first_node(p, mount, r0, flex_lever: bool, theta, theta_dot) -> NodeKinematics:
    """Truth at t = 0."""
    t = jnp.zeros(())
    llh = p.llh0
    return node(p, mount, r0, flex_lever, t, llh, earth.llh_rate(llh, motion.velocity(p, t)),
                theta, theta_dot)

