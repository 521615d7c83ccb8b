"""Strapdown INS: quaternion attitude, ENU velocity and geodetic position from increments.

One update per IMU interval h with the angle and velocity increments Δθ_k, Δv_k (rad,
m/s, body axes) and those of the previous interval (the "one-plus-previous sample" form):

    coning     φ = Δθ_k + (1/12) Δθ_{k−1} × Δθ_k
    rotation   ½ Δθ_k × Δv_k + (1/6) Δθ_k × (Δθ_k × Δv_k)
    sculling   (1/12)(Δθ_{k−1} × Δv_k + Δv_{k−1} × Δθ_k)
    velocity   Δv^n = (I − ½[ω_in^n h×]) C_b^n Δv_b + (g^n − (2ω_ie^n + ω_en^n) × v^n) h
    attitude   q_k = q(−ω_in^n h) ⊗ q_{k−1} ⊗ q(φ), normalised every step
    position   llh_k = llh_{k−1} + h · llh_rate(llh_½, (v_{k−1} + v_k)/2)

Earth and transport rates and gravity are taken at the interval's midpoint, extrapolated
from the previous step's velocity change. Without the second-order velocity terms a swaying
IMU shows a rectified vertical drift of mm/s over 600 s (docs/validation.md). The cubic rotation
term (1/6) Δθ×(Δθ×Δv) is the leading part of ½∫α×(α×f)dt that the classical two-sample
formulas drop: under rotation at rate ω their residual is −(1/6)h³ ω×(ω×f) per step, a
rectified 5e-6 m/s² (2.7 mm/s after 600 s) upward for the paper's sway at 100 Hz.

**The increments must be true integrals over the interval**: Δθ_k = ∫ω dt and
Δv_k = ∫f dt over [t_{k−1}, t_k] (body axes), as an IMU outputs them. The coning and
sculling terms above assume exactly that (and a body rate and specific force linear in time
over two intervals). A stream of sampled rates multiplied by h is not such an integral: it
is half an interval late and first-order only, and its error is rectified by the coning and
sculling terms. :func:`increments_from_rates` integrates sampled rates by the trapezoid
rule (exact for rates linear in time); prefer an IMU's own increments.

Alone, without the rest of the chain: :func:`init_euler` starts from Euler angles,
:func:`run` drives the update over an array of increments.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from tacmc.frames import earth, vec
from tacmc.frames.rotation import (
    dcm_to_quat,
    euler_to_dcm,
    quat_to_dcm,
)


class InsState(NamedTuple):
    q: Array  # (4,) q_b^n, scalar first
    v: Array  # (3,) m/s, ground velocity, ENU
    llh: Array  # (3,) [lat rad, lon rad, h m]
    dtheta_prev: Array  # (3,) rad, previous angle increment
    dv_prev: Array  # (3,) m/s, previous velocity increment
    dvn_prev: Array  # (3,) m/s, previous change of v^n (midpoint extrapolation)


def init(c_b_n, v, llh) -> InsState:
    """Start from attitude C_b^n, velocity (ENU, m/s) and position llh."""
    z = jnp.zeros(3, dtype=v.dtype)
    return InsState(dcm_to_quat(c_b_n), v, llh, z, z, z)


def init_euler(att, v, llh) -> InsState:
    """Start from Euler angles att = [pitch θ, roll γ, yaw ψ] (rad; C_b^n = R_z(ψ) R_x(θ) R_y(γ),
    docs/conventions.md), velocity (ENU, m/s) and position llh = [lat rad, lon rad, h m]."""
    att = jnp.asarray(att, dtype=jnp.float64)
    return init(euler_to_dcm(att), jnp.asarray(v, dtype=jnp.float64),
                jnp.asarray(llh, dtype=jnp.float64))


def attitude(state: InsState) -> Array:
    """C_b^n of the solution."""
    return quat_to_dcm(state.q)


class Ins(NamedTuple):
    """:class:`InsState` as components (:mod:`tacmc.frames.vec`), the form the IMU-rate loop
    advances: each field a :class:`~tacmc.frames.vec.Q4` or :class:`~tacmc.frames.vec.V3`
    of arrays (one realisation: scalars; a batch: (N,) arrays). Same units and frames."""

    q: vec.Q4
    v: vec.V3
    llh: vec.V3
    dtheta_prev: vec.V3
    dv_prev: vec.V3
    dvn_prev: vec.V3

    @staticmethod
    def of(state: InsState) -> Ins:
        return Ins(vec.Q4.of(state.q), *(vec.V3.of(a) for a in state[1:]))

    def state(self) -> InsState:
        return InsState(*(f.arr() for f in self))


def advance(s: Ins, dtheta: vec.V3, dv: vec.V3, h) -> Ins:
    """Advance by one IMU interval h (s) with increments Δθ (rad) and Δv (m/s), body axes
    (module docstring); the earth terms at the interval's midpoint from one sin/cos of
    latitude (:func:`tacmc.frames.earth.local` at the start, :func:`~tacmc.frames.earth.
    local_near` at the midpoint)."""
    v_mid = s.v + 0.5 * s.dvn_prev
    loc0 = earth.local(s.llh)
    llh_mid = s.llh + (0.5 * h) * earth.llh_rate_local(loc0, v_mid)
    loc = earth.local_near(loc0, s.llh.x, llh_mid)
    w_ie, w_en = earth.frame_rates_local(loc, v_mid)
    w_in = w_ie + w_en
    rot = vec.cross(dtheta, dv)
    dv_b = (dv + 0.5 * rot + vec.cross(dtheta, rot) / 6.0
            + (vec.cross(s.dtheta_prev, dv) + vec.cross(s.dv_prev, dtheta)) / 12.0)
    phi = dtheta + vec.cross(s.dtheta_prev, dtheta) / 12.0
    dv_n = vec.mv(vec.q_to_dcm(s.q), dv_b)
    dv_sf = dv_n - (0.5 * h) * vec.cross(w_in, dv_n)
    g = earth.gravity_local(loc)[0]
    cor = vec.cross(2.0 * w_ie + w_en, v_mid)
    dvn = dv_sf + vec.V3(-cor.x * h, -cor.y * h, (-g - cor.z) * h)
    v_new = s.v + dvn
    llh_new = s.llh + h * earth.llh_rate_local(loc, 0.5 * (s.v + v_new))
    q_new = vec.qnormalize(vec.qmul(vec.qmul(vec.rotvec_to_quat(-h * w_in), s.q),
                                    vec.rotvec_to_quat(phi)))
    return Ins(q_new, v_new, llh_new, dtheta, dv, dvn)


def step(state: InsState, dtheta, dv, h) -> InsState:
    """:func:`advance` on arrays: Δθ (3,) rad, Δv (3,) m/s over one interval of h s."""
    return advance(Ins.of(state), vec.V3.of(dtheta), vec.V3.of(dv), h).state()


class Trajectory(NamedTuple):
    """The solution after every step of :func:`run` (leading axis: steps)."""

    q: Array  # (K, 4) q_b^n, scalar first
    v: Array  # (K, 3) m/s, ENU
    llh: Array  # (K, 3) [lat rad, lon rad, h m]


def run(state: InsState, dtheta, dv, h) -> tuple[InsState, Trajectory]:
    """Drive :func:`step` over a sequence: ``dtheta`` (K, 3) rad and ``dv`` (K, 3) m/s, the
    body-axis increments of K consecutive IMU intervals of h seconds (true integrals over
    each interval, see the module docstring). Returns the final state and the solution after
    every step. Pure; jit, vmap (over realisations) and grad apply."""
    def one(s, inc):
        s = step(s, inc[0], inc[1], h)
        return s, Trajectory(s.q, s.v, s.llh)

    return jax.lax.scan(one, state, (jnp.asarray(dtheta), jnp.asarray(dv)))


def increments_from_rates(rate, accel, h) -> tuple[Array, Array]:
    """(Δθ (K, 3) rad, Δv (K, 3) m/s) from body rates ``rate`` (K + 1, 3) rad/s and specific
    forces ``accel`` (K + 1, 3) m/s² sampled at the K + 1 ends of K intervals of h seconds,
    by the trapezoid rule: exact for rates linear in time over each interval, second order
    otherwise (error h³ ω̈/12 per interval). Samples at the intervals' *starts* only, or
    rate × h, are first order and half an interval late: do not feed those to :func:`step`.
    The coning and sculling corrections see the sampled motion only: motion faster than the
    sampling (vibration) is lost either way."""
    rate, accel = jnp.asarray(rate), jnp.asarray(accel)
    return 0.5 * h * (rate[1:] + rate[:-1]), 0.5 * h * (accel[1:] + accel[:-1])


def slave_position(state: InsState, llh) -> InsState:
    """Slave the INS position to an external one (e.g. master position + lever arm)."""
    return state._replace(llh=llh)
