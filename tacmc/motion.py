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
generator, :mod:`tacmc.imu_truth`); attitude and velocity are, and their time derivatives
are taken with forward-mode AD, so the inverse mechanisation is exact.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from tacmc.rotation import euler_to_dcm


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
