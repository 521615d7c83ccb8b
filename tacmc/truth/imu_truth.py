"""Inverse mechanisation: ideal master and slave IMU increments from the ship's motion.

For each IMU interval [t_{k−1}, t_k] (length h) the generator returns the ideal angle
increments Δθ = ∫ω_ib^b dt (rad) and velocity increments Δv = ∫f^b dt (m/s) of the master
(body m) and the slave (body s), and the true navigation states of both at t_k.

Master, from the closed-form motion (:mod:`tacmc.truth.motion`) and the ENU mechanisation
(exact by definition of v^n as the ground velocity in the moving ENU frame):

    ω_ib^b = C_n^b (ω_ie^n + ω_en^n) + ω_nb^b,     [ω_nb^b×] = C_n^b Ċ_b^n
    f^b    = C_n^b (v̇^n + (2ω_ie^n + ω_en^n) × v^n − g^n)

Slave: gyro ω_is^s = C_m^s ω_im^m + J_r(θ) θ̇ (:mod:`tacmc.truth.mounting`); accelerometer from
the rigid-body lever-arm relation with flexure (:mod:`tacmc.truth.lever_arm`).

Integration: Simpson's rule on the smooth parts (nodes t_{k−1}, t_{k−½}, t_k; the end node
is carried to the next interval, so two evaluations per step; error h⁵/2880·|∂⁴ω|, ~1e-15 rad
per step for sea sway at 100 Hz). The flexure process is only once differentiable, so its
parts are integrated as exact increments: ∫J_r(θ)θ̇ dt ≈ J_r(θ_½)(θ_k − θ_{k−1}) and
∫C_m^s r̈ dt ≈ C_m^s(t_½)(ṙ_k − ṙ_{k−1}). Position is integrated on the ellipsoid with
Simpson's rule on llh_rate (it enters only the slowly varying earth terms).

Closed form: every node quantity, ω̇_im^m included, is written out analytically from
:func:`tacmc.truth.motion.state` (Euler angles with two derivatives, velocity with one, each
sway/turn/heave/Euler/course sin and cos once per node) and :class:`tacmc.frames.earth.Local`
(sin/cos of latitude and the radii, shared by every earth term, γ and its partials once per
node; one sin/cos of latitude per step, the nodes' by angle addition from it,
:func:`tacmc.frames.earth.local_near`). No AD runs
on the hot path, and the sin/cos come out of :func:`tacmc.frames.sincos.sincos`, so XLA does not
re-evaluate them in every fused loop that reads them. ω̇ is

    ω̇_ib^b = (C_n^b ω_in^n) × ω_nb^b + C_n^b ω̇_in^n + ω̇_nb^b

(from Ċ_b^n = C_b^n [ω_nb^b×]), with ω̇_in^n by the chain rule through laṫ and ḣ of the
given position rate and ω̇_nb^b the derivative of :func:`body_rate`.
``tests/truth/test_truth_closed_form.py`` checks it against the forward-mode-AD generator it
replaced.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from tacmc.frames import earth, vec
from tacmc.frames.vec import M3, V3
from tacmc.truth import lever_arm, motion, mounting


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


class Node(NamedTuple):
    """:class:`NodeKinematics` as components (:mod:`tacmc.frames.vec`): the form the IMU-rate
    loop carries from one interval to the next. Same units and frames."""

    c_m_n: M3
    v_m: V3
    llh_m: V3
    w_m: V3
    f_m: V3
    w_s: V3
    f_s: V3
    c_s_m: M3

    @staticmethod
    def of(n: NodeKinematics) -> Node:
        return Node(M3.of(n.c_m_n), V3.of(n.v_m), V3.of(n.llh_m), V3.of(n.w_m), V3.of(n.f_m),
                    V3.of(n.w_s), V3.of(n.f_s), M3.of(n.c_s_m))

    def kinematics(self) -> NodeKinematics:
        return NodeKinematics(*(f.arr() for f in self))


class Installation(NamedTuple):
    """One realisation's slave installation as components, what every node reads."""

    c_s0_m: M3  # nominal mounting C_{s0}^m
    c_mu_m: M3  # C_{s0}^m exp([μ×]): the mounting with its fixed misalignment
    r0: V3  # m, master axes: the true lever arm without flexure


def installation(mount: mounting.Mounting, r0) -> Installation:
    """:class:`Installation` of a mounting and a lever arm r0 ((3,), m, master axes)."""
    c = M3.of(mount.c_s0_m)
    return Installation(c, vec.mm(c, vec.exp_so3(V3.of(mount.mu))), V3.of(r0))


class SlaveTruth(NamedTuple):
    """The slave's true navigation state, in its own ENU frame."""

    llh: Array  # (3,)
    v: Array  # (3,) m/s ground velocity
    c_s_n: Array  # (3,3) C_s^{n_s}


def body_rate(e, e_dot):
    """ω_nb^b (rad/s) of C_b^n = R_z(ψ)R_x(θ)R_y(γ) for Euler [θ, γ, ψ] and their rates.

    ω = R_yᵀ(γ)[R_xᵀ(θ) ψ̇ e_z + θ̇ e_x] + γ̇ e_y (docs/conventions.md §3).
    """
    w, _ = body_rate_and_derivative(V3.of(jnp.sin(e)), V3.of(jnp.cos(e)), V3.of(e_dot),
                                    V3(0.0, 0.0, 0.0))
    return w.arr()


def body_rate_and_derivative(s: V3, c: V3, e_dot: V3, e_ddot: V3) -> tuple[V3, V3]:
    """(ω_nb^b, ω̇_nb^b) (rad/s, rad/s²) from s = sin(e), c = cos(e) of the Euler angles
    e = [θ, γ, ψ] and their first and second derivatives (analytic derivative of
    :func:`body_rate`; only pitch and roll enter)."""
    sp, sr = s.x, s.y
    cp, cr = c.x, c.y
    pd, rd, yd = e_dot
    pdd, rdd, ydd = e_ddot
    w = V3(cr * pd - sr * cp * yd, rd + sp * yd, sr * pd + cr * cp * yd)
    cp_yd = cp * yd
    cp_yd_dot = cp * ydd - sp * pd * yd  # d/dt (cos θ · ψ̇)
    w_dot = V3(cr * pdd - sr * rd * pd - (cr * rd * cp_yd + sr * cp_yd_dot),
               rdd + cp * pd * yd + sp * ydd,
               sr * pdd + cr * rd * pd + (cr * cp_yd_dot - sr * rd * cp_yd))
    return w, w_dot


class _Master(NamedTuple):
    w: V3  # rad/s ω_im^m
    w_dot: V3  # rad/s² ω̇_im^m
    f: V3  # m/s² f^m
    c_m_n: M3  # C_m^n
    v: V3  # m/s v^n
    gamma_n: M3  # s⁻² gravitation gradient Γ^n at the master


def _master(ms: motion.MotionState, loc: earth.Local, llh_dot) -> _Master:
    """The master's ideal rates at one node, closed form (module docstring)."""
    c_m_n = vec.euler_sincos_to_dcm(ms.sin_euler, ms.cos_euler)
    w_nb, w_nb_dot = body_rate_and_derivative(ms.sin_euler, ms.cos_euler, ms.euler_dot,
                                              ms.euler_ddot)
    w_ie, w_en, w_ie_dot, w_en_dot = earth.frame_rates_and_derivatives_local(
        loc, ms.v, ms.v_dot, llh_dot)
    b = vec.mtv(c_m_n, w_ie + w_en)  # ω_in^b
    w = b + w_nb
    w_dot = vec.cross(b, w_nb) + vec.mtv(c_m_n, w_ie_dot + w_en_dot) + w_nb_dot
    g, dg_dlat, dg_dh = earth.gravity_local(loc)
    cor = vec.cross(2.0 * w_ie + w_en, ms.v)
    f_n = V3(ms.v_dot.x + cor.x, ms.v_dot.y + cor.y, ms.v_dot.z + cor.z + g)
    gam = lever_arm.gravitation_gradient_local(loc, g, dg_dlat, dg_dh)
    return _Master(w, w_dot, vec.mtv(c_m_n, f_n), c_m_n, ms.v, gam)


def master_rates(p: motion.MotionParams, t, llh):
    """(ω_im^m, f^m, C_m^n, v^n) of the ship at time t (s) and position llh
    (rad/s, m/s², –, m/s)."""
    m = _master(motion.state(p, t), earth.local(llh), V3(0.0, 0.0, 0.0))
    return m.w.arr(), m.f.arr(), m.c_m_n.arr(), m.v.arr()


def master_rates_with_derivative(p, t, llh, llh_dot):
    """As :func:`master_rates`, plus ω̇_im^m (rad/s²), closed form; returns (ω, ω̇, f, C, v).

    The position moves at llh_dot near t (the earth and transport rates' derivatives follow
    it).
    """
    m = _master(motion.state(p, t), earth.local(llh), V3.of(llh_dot))
    return m.w.arr(), m.w_dot.arr(), m.f.arr(), m.c_m_n.arr(), m.v.arr()


def lever_arm_of(mount, r0, flex_lever: bool, theta, theta_dot):
    """(r, ṙ) in master axes (m, m/s) for flexure θ, θ̇ (arrays)."""
    if not flex_lever:
        return r0, jnp.zeros(3, dtype=r0.dtype)
    return (lever_arm.offset(r0, mounting.flexure_in_master(mount, theta)),
            lever_arm.offset_rate(r0, mounting.flexure_in_master(mount, theta_dot)))


def _arm(inst: Installation, flex_lever: bool, theta: V3, theta_dot: V3) -> tuple[V3, V3]:
    """:func:`lever_arm_of` on components."""
    if not flex_lever:
        return inst.r0, V3(*(jnp.zeros_like(x) for x in inst.r0))
    return (lever_arm.offset(inst.r0, vec.mv(inst.c_s0_m, theta)),
            lever_arm.offset_rate(inst.r0, vec.mv(inst.c_s0_m, theta_dot)))


def node(p, mount: mounting.Mounting, r0, flex_lever: bool, t, llh, llh_dot, theta, theta_dot):
    """True kinematics of master and slave at time t (s) for flexure θ, θ̇ (slave axes),
    the master at llh moving at llh_dot (rad/s, rad/s, m/s); arrays in, arrays out."""
    return _node(motion.state(p, t), earth.local(llh), V3.of(llh), V3.of(llh_dot),
                 installation(mount, r0), flex_lever, V3.of(theta),
                 V3.of(theta_dot)).kinematics()


def _node(ms, loc, llh: V3, llh_dot: V3, inst: Installation, flex_lever: bool, theta: V3,
          theta_dot: V3) -> Node:
    """:func:`node` from the motion state and the earth terms at llh (computed once)."""
    m = _master(ms, loc, llh_dot)
    c_s_m = vec.mm(inst.c_mu_m, vec.exp_so3(theta))
    r, r_dot = _arm(inst, flex_lever, theta, theta_dot)
    d_g = vec.mtv(m.c_m_n, vec.mv(m.gamma_n, vec.mv(m.c_m_n, r)))
    f_s = vec.mtv(c_s_m, m.f + lever_arm.acceleration(m.w, m.w_dot, r, r_dot) - d_g)
    return Node(m.c_m_n, m.v, llh, m.w, m.f, vec.mtv(c_s_m, m.w), f_s, c_s_m)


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


class Step(NamedTuple):
    """:class:`Increments` as components (:func:`advance`)."""

    dtheta_m: V3  # rad
    dv_m: V3  # m/s
    dtheta_s: V3  # rad
    dv_s: V3  # m/s
    end: Node


def advance(p, inst: Installation, flex_lever: bool, start: Node, t0, h, theta0: V3,
            theta_dot0: V3, theta1: V3, theta_dot1: V3) -> Step:
    """Ideal increments over [t0, t0 + h] (s) on components, given the start node (the one
    at t0, carried from the previous interval) and the flexure at both ends (rad, rad/s,
    slave axes)."""
    llh0 = start.llh_m
    loc_0 = earth.local(llh0)  # the step's one sin/cos of latitude: the others are near it
    rate0 = earth.llh_rate_local(loc_0, start.v_m)
    # Flexure at the midpoint: cubic Hermite from both ends (θ is C¹).
    theta_h = 0.5 * (theta0 + theta1) + (h / 8.0) * (theta_dot0 - theta_dot1)
    theta_dot_h = 0.5 * (theta_dot0 + theta_dot1)
    llh_h = llh0 + (0.5 * h) * rate0
    ms_h = motion.state(p, t0 + 0.5 * h)
    loc_h = earth.local_near(loc_0, llh0.x, llh_h)
    rate_h = earth.llh_rate_local(loc_h, ms_h.v)
    mid = _node(ms_h, loc_h, llh_h, rate_h, inst, flex_lever, theta_h, theta_dot_h)
    llh_pred = llh0 + h * rate_h
    ms_1 = motion.state(p, t0 + h)
    rate1 = earth.llh_rate_local(earth.local_near(loc_0, llh0.x, llh_pred), ms_1.v)
    llh1 = llh0 + (h / 6.0) * (rate0 + 4.0 * rate_h + rate1)
    loc_1 = earth.local_near(loc_0, llh0.x, llh1)
    end = _node(ms_1, loc_1, llh1, earth.llh_rate_local(loc_1, ms_1.v), inst, flex_lever,
                theta1, theta_dot1)

    def simpson(a, b, c):
        return (h / 6.0) * (a + 4.0 * b + c)

    dtheta_m = simpson(start.w_m, mid.w_m, end.w_m)
    dv_m = simpson(start.f_m, mid.f_m, end.f_m)
    # ∫ J_r(θ) θ̇ dt ≈ J_r(θ_½)(θ_k − θ_{k−1}): the slave's rate relative to the master
    dtheta_s = simpson(start.w_s, mid.w_s, end.w_s) + vec.mv(vec.right_jacobian(theta_h),
                                                             theta1 - theta0)
    dv_s = simpson(start.f_s, mid.f_s, end.f_s)
    if flex_lever:
        d_theta_dot_m = vec.mv(inst.c_s0_m, theta_dot1 - theta_dot0)
        dv_s = dv_s + vec.mtv(mid.c_s_m, lever_arm.offset_rate(inst.r0, d_theta_dot_m))
    return Step(dtheta_m, dv_m, dtheta_s, dv_s, end)


def interval(p, mount, r0, flex_lever: bool, start: NodeKinematics, t0, h,
             theta0, theta_dot0, theta1, theta_dot1) -> Increments:
    """:func:`advance` on arrays: ideal increments over [t0, t0 + h] given the start node (at
    t0) and the flexure at both ends ((3,) arrays)."""
    st = advance(p, installation(mount, r0), flex_lever, Node.of(start), t0, h,
                 *(V3.of(x) for x in (theta0, theta_dot0, theta1, theta_dot1)))
    return Increments(st.dtheta_m.arr(), st.dv_m.arr(), st.dtheta_s.arr(), st.dv_s.arr(),
                      st.end.kinematics())


def first_node(p, mount, r0, flex_lever: bool, theta, theta_dot) -> NodeKinematics:
    """Truth at t = 0 (arrays)."""
    ms = motion.state(p, jnp.zeros(()))
    loc = earth.local(p.llh0)
    return _node(ms, loc, V3.of(p.llh0), earth.llh_rate_local(loc, ms.v),
                 installation(mount, r0), flex_lever, V3.of(theta),
                 V3.of(theta_dot)).kinematics()
