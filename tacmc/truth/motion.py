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
from tacmc.frames.sincos import sincos_inline
from tacmc.frames.vec import V3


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
    """The ship's closed-form kinematics at one instant (rad, rad/s, rad/s², m/s, m/s²), as
    components (:class:`tacmc.frames.vec.V3`)."""

    euler: V3  # [pitch, roll, yaw] of m relative to ENU, rad
    euler_dot: V3  # rad/s
    euler_ddot: V3  # rad/s²
    v: V3  # ground velocity v^n, ENU, m/s
    v_dot: V3  # dv^n/dt, m/s² (ENU components; not the inertial acceleration)
    sin_euler: V3  # sin of ``euler``
    cos_euler: V3  # cos of ``euler``


def _sway_axis(amp, freq, phase, t):
    """One axis's Σ a sin(ωt + ψ), Σ aω cos, −Σ aω² sin over its K harmonics ((K,) arrays,
    or scalars under ``vmap``): written out term by term for K ≤ 16, so that batched each
    term is one array over realisations; a reduction over the last axis above that."""
    w = 2.0 * jnp.pi * freq
    k = amp.shape[-1]
    if k <= 16:
        acc = None
        for j in range(k):
            sn, cs = sincos_inline(w[..., j] * t + phase[..., j])
            a, wj = amp[..., j], w[..., j]
            term = (a * sn, (a * wj) * cs, -(a * (wj * wj)) * sn)
            acc = term if acc is None else tuple(x + y for x, y in zip(acc, term, strict=True))
        return acc
    sn, cs = sincos_inline(w * t + phase)
    return (jnp.sum(amp * sn, axis=-1), jnp.sum(amp * w * cs, axis=-1),
            -jnp.sum(amp * (w * w) * sn, axis=-1))


def state(p: MotionParams, t) -> MotionState:
    """Euler angles, their two derivatives, velocity and its derivative at t (s).

    Same formulas as :func:`euler` and :func:`velocity`, derivatives analytic: each sway
    harmonic's sin and cos, the turn's sin/cos(2πs), the heave's, then those of the Euler
    angles and of the course, once each (the vectorisable
    :func:`tacmc.frames.sincos.sincos_inline`). The turn's rate Δψ/T (1 − cos 2πs) and
    acceleration 2πΔψ/T² sin 2πs are zero outside the turn (s clipped to [0, 1]).
    """
    sway = [_sway_axis(p.sway_amp[..., i, :], p.sway_freq[..., i, :], p.sway_phase[..., i, :],
                       t) for i in range(3)]
    u = (t - p.turn_start) / p.turn_duration
    st = jnp.clip(u, 0.0, 1.0)
    in_turn = (u > 0.0) & (u < 1.0)
    wh = 2.0 * jnp.pi * p.heave_freq
    s_t, c_t = sincos_inline(2.0 * jnp.pi * st)
    s_h, c_h = sincos_inline(wh * t + p.heave_phase)
    # course: raised-cosine turn
    psi = p.course0 + p.turn_angle * (st - s_t / (2.0 * jnp.pi))
    rate = p.turn_angle / p.turn_duration
    psi_d = jnp.where(in_turn, rate * (1.0 - c_t), 0.0)
    psi_dd = jnp.where(in_turn, rate * (2.0 * jnp.pi / p.turn_duration) * s_t, 0.0)
    e = V3(sway[0][0], sway[1][0], sway[2][0] + psi)
    e_d = V3(sway[0][1], sway[1][1], sway[2][1] + psi_d)
    e_dd = V3(sway[0][2], sway[1][2], sway[2][2] + psi_dd)
    sc = [sincos_inline(a) for a in (*e, psi)]
    s_c, c_c = sc[3]
    v = V3(-p.speed * s_c, p.speed * c_c, p.heave_amp * wh * c_h)
    v_d = V3(-p.speed * c_c * psi_d, -p.speed * s_c * psi_d, -p.heave_amp * (wh * wh) * s_h)
    return MotionState(e, e_d, e_dd, v, v_d, V3(*(x[0] for x in sc[:3])),
                       V3(*(x[1] for x in sc[:3])))
