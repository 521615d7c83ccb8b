"""Ship motion truth: sway, heave, course and speed as closed-form functions of time.

The master INS sits at the ship's reference point; its body frame m (right–forward–up:
starboard, bow, mast) has Euler angles ``[pitch, roll, yaw]`` relative to the local ENU
frame (docs/conventions.md):

* sway, per axis i ∈ (pitch, roll, yaw), a sum of sinusoids (paper eq. 1; eq. 2 is the
  one-component case): ``θ_i(t) = Σ_j a_ij sin(2π f_ij t + ψ_ij)`` (rad, Hz, rad);
* course ψ_c(t) (rad, counter-clockwise from north): a constant, plus one turn of angle Δψ
  over ``turn_duration`` starting at ``turn_start`` whose rate follows a raised cosine,
  ``ψ̇_c = Δψ/T (1 − cos 2πs)``, s = (t − t₀)/T ∈ [0, 1], so yaw rate and yaw acceleration
  are continuous (a lever arm then feels no impulse);
* yaw = ψ_c + sway_yaw; the ship does not crab (its track follows its course);
* ground velocity ``v^n = u [−sin ψ_c, cos ψ_c, 0] + [0, 0, ḣ]`` with speed u (m/s) and
  heave ``h(t) = h₀ + A_h sin(2π f_h t + ψ_h)`` (m).

Position is not closed form (the track is integrated on the ellipsoid by the truth
generator, :mod:`tacmc.truth.imu_truth`); attitude and velocity are, and so are their time
derivatives: :func:`state` gives the Euler angles with their first and second derivatives
and the velocity with its first, each sin/cos evaluated once (the sway harmonic
a·sin φ has rate a·ω·cos φ and acceleration −a·ω²·sin φ), so the inverse mechanisation is
exact. The single-quantity functions (:func:`euler`, :func:`velocity`, …) are the same
formulas; the tests check :func:`state` against their forward-mode derivatives.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from tacmc.frames.rotation import euler_to_dcm
from tacmc.frames.sincos import sincos


class MotionParams(NamedTuple):
    """One realisation's ship motion (SI units, rad)."""

    sway_amp: Array  # (3, K) rad, [pitch, roll, yaw] rows
    sway_freq: Array  # (3, K) Hz
    sway_phase: Array  # (3, K) rad
    heave_amp: Array  # () m
    heave_freq: Array  # () Hz
    heave_phase: Array  # () rad
    speed: Array  # () m/s along the course
    course0: Array  # () rad, initial course, counter-clockwise from north
    turn_start: Array  # () s
    turn_duration: Array  # () s (> 0)
    turn_angle: Array  # () rad, positive = counter-clockwise (to port)
    llh0: Array  # (3,) [lat rad, lon rad, h m] at t = 0


def course(p: MotionParams, t) -> Array:
    """Course ψ_c(t) (rad, counter-clockwise from north)."""
    s = jnp.clip((t - p.turn_start) / p.turn_duration, 0.0, 1.0)
    return p.course0 + p.turn_angle * (s - jnp.sin(2.0 * jnp.pi * s) / (2.0 * jnp.pi))


def sway(p: MotionParams, t) -> Array:
    """Sway angles [pitch, roll, yaw] (rad) at time t (s)."""
    return jnp.sum(p.sway_amp * jnp.sin(2.0 * jnp.pi * p.sway_freq * t + p.sway_phase), axis=1)


def heave_rate(p: MotionParams, t) -> Array:
    """Vertical velocity ḣ (m/s)."""
    w = 2.0 * jnp.pi * p.heave_freq
    return p.heave_amp * w * jnp.cos(w * t + p.heave_phase)


def euler(p: MotionParams, t) -> Array:
    """Ship Euler angles [pitch, roll, yaw] (rad) of m relative to ENU."""
    return sway(p, t) + jnp.stack([0.0 * t, 0.0 * t, course(p, t)])


def attitude(p: MotionParams, t) -> Array:
    """C_m^n(t): master body axes in ENU."""
    return euler_to_dcm(euler(p, t))


def velocity(p: MotionParams, t) -> Array:
    """Ground velocity v^n (ENU, m/s) of the ship's reference point."""
    c = course(p, t)
    return jnp.stack([-p.speed * jnp.sin(c), p.speed * jnp.cos(c), heave_rate(p, t)])


def attitude_velocity(p: MotionParams, t):
    """(C_m^n, v^n) at t: the closed-form truth whose derivatives drive the IMU."""
    return attitude(p, t), velocity(p, t)


class MotionState(NamedTuple):
    """The ship's closed-form kinematics at one instant (rad, rad/s, rad/s², m/s, m/s²)."""

    euler: Array  # (3,) [pitch, roll, yaw] of m relative to ENU, rad
    euler_dot: Array  # (3,) rad/s
    euler_ddot: Array  # (3,) rad/s²
    v: Array  # (3,) ground velocity v^n, ENU, m/s
    v_dot: Array  # (3,) dv^n/dt, m/s² (ENU components; not the inertial acceleration)
    sin_euler: Array  # (3,) sin of ``euler``
    cos_euler: Array  # (3,) cos of ``euler``


def state(p: MotionParams, t) -> MotionState:
    """Euler angles, their two derivatives, velocity and its derivative at t (s).

    Same formulas as :func:`euler` and :func:`velocity`, derivatives analytic: each sway
    harmonic's sin and cos, the turn's sin/cos(2πs), the heave's, then those of the Euler
    angles and of the course, once each (:func:`tacmc.frames.sincos.sincos`, two calls). The
    turn's rate Δψ/T (1 − cos 2πs) and acceleration 2πΔψ/T² sin 2πs are zero outside the
    turn (s clipped to [0, 1]).
    """
    w = 2.0 * jnp.pi * p.sway_freq
    arg = w * t + p.sway_phase
    nk = arg.size
    u = (t - p.turn_start) / p.turn_duration
    st = jnp.clip(u, 0.0, 1.0)
    in_turn = (u > 0.0) & (u < 1.0)
    wh = 2.0 * jnp.pi * p.heave_freq
    # stage 1: sway harmonics, the turn's 2πs and the heave phase, one sin/cos each
    sn, cs = sincos(jnp.concatenate([arg.reshape(-1), jnp.stack([2.0 * jnp.pi * st,
                                                                 wh * t + p.heave_phase])]))
    s, c = sn[:nk].reshape(arg.shape), cs[:nk].reshape(arg.shape)
    s_t, c_t, s_h, c_h = sn[nk], cs[nk], sn[nk + 1], cs[nk + 1]
    sway_v = jnp.sum(p.sway_amp * s, axis=1)
    sway_d = jnp.sum(p.sway_amp * w * c, axis=1)
    sway_dd = -jnp.sum(p.sway_amp * (w * w) * s, axis=1)
    # course: raised-cosine turn
    psi = p.course0 + p.turn_angle * (st - s_t / (2.0 * jnp.pi))
    rate = p.turn_angle / p.turn_duration
    psi_d = jnp.where(in_turn, rate * (1.0 - c_t), 0.0)
    psi_dd = jnp.where(in_turn, rate * (2.0 * jnp.pi / p.turn_duration) * s_t, 0.0)
    zero = 0.0 * t
    e = sway_v + jnp.stack([zero, zero, psi])
    e_d = sway_d + jnp.stack([zero, zero, psi_d])
    e_dd = sway_dd + jnp.stack([zero, zero, psi_dd])
    # stage 2: Euler angles and course
    sn2, cs2 = sincos(jnp.concatenate([e, psi[None]]))
    s_c, c_c = sn2[3], cs2[3]
    v = jnp.stack([-p.speed * s_c, p.speed * c_c, p.heave_amp * wh * c_h])
    v_d = jnp.stack([-p.speed * c_c * psi_d, -p.speed * s_c * psi_d,
                     -p.heave_amp * (wh * wh) * s_h])
    return MotionState(e, e_d, e_dd, v, v_d, sn2[:3], cs2[:3])
