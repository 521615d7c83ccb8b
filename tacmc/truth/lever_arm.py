"""Lever arm: kinematics of a slave at r(t) from the master, r in master axes (m).

With flexure the lever arm itself moves (the paper's integrated flexure + lever-arm model,
its ref. [7]): r(t) = r₀ + δr(t), δr = θ^m × r₀ with θ^m the flexure in master axes.
Exact rigid-body relations (inertial derivatives, ω = ω_im^m the master's inertial rate):

    r_s = r_m + C_m^e r                                   (positions, ECEF)
    v_s^n = v_m^n + C_m^n (ω_em^m × r + ṙ)                (ground velocity in master's ENU)
    f_s^m = f_m^m + ω̇×r + ω×(ω×r) + 2ω×ṙ + r̈ − C_e^m [G(r_s) − G(r_m)]

G is the gravitation (gravity plus centrifugal) of the earth model; its difference over a
few metres is the gravity gradient, ~3e-6 s⁻² · |r|, kept so that ideal sensors reproduce
the slave's own strapdown exactly. r̈ (white-noise driven under flexure) is integrated by
the caller as an increment of ṙ.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from tacmc.frames import earth, vec


def _cross(a, b):
    """a × b of two (3,) arrays or of two :class:`tacmc.frames.vec.V3`."""
    return vec.cross(a, b) if isinstance(a, vec.V3) else jnp.cross(a, b)


def offset(r0, theta_m):
    """r = r₀ + θ^m × r₀ (m), lever arm with flexure-induced displacement (arrays or
    components, both arguments alike)."""
    return r0 + _cross(theta_m, r0)


def offset_rate(r0, theta_dot_m):
    """ṙ = θ̇^m × r₀ (m/s)."""
    return _cross(theta_dot_m, r0)


def acceleration(w, w_dot, r, r_dot):
    """Lever-arm specific-force terms ω̇×r + ω×(ω×r) + 2ω×ṙ (m/s², master axes), all but r̈."""
    return _cross(w_dot, r) + _cross(w, _cross(w, r)) + 2.0 * _cross(w, r_dot)


def gravitation_e(llh) -> Array:
    """Gravitation G^e = g^e + Ω×(Ω×r^e) (m/s², ECEF) of the normal gravity model at llh."""
    r = earth.llh_to_ecef(llh)
    w = jnp.array([0.0, 0.0, earth.OMEGA_IE])
    return earth.c_n_e(llh) @ earth.gravity_n(llh) + jnp.cross(w, jnp.cross(w, r))


def slave_position(llh_m, c_m_n, r) -> Array:
    """The slave's geodetic llh for a lever arm r (master axes, m), exact (Newton)."""
    c_ne = earth.c_n_e(llh_m)
    d_n = c_m_n @ r
    r_s = earth.llh_to_ecef(llh_m) + c_ne @ d_n
    rm, rn = earth.radii(llh_m[0])
    guess = llh_m + jnp.stack(
        [d_n[1] / (rm + llh_m[2]), d_n[0] / ((rn + llh_m[2]) * jnp.cos(llh_m[0])), d_n[2]]
    )
    return earth.ecef_to_llh_near(r_s, guess, iterations=2)


def slave_velocity_n(llh_m, c_m_n, v_m, w_im_m, r, r_dot) -> Array:
    """v_s in the master's ENU frame (m/s): v_m + C_m^n (ω_em^m × r + ṙ)."""
    w_em_m = w_im_m - c_m_n.T @ earth.omega_ie_n(llh_m)
    return v_m + c_m_n @ (jnp.cross(w_em_m, r) + r_dot)


def gravitation_gradient_n(llh) -> Array:
    """Γ^n = ∂G^n/∂d (s⁻², ENU axes at llh): gradient of gravitation of the normal-gravity
    model for a displacement d from llh, so G(r_s) − G(r_m) = Γ^n d + O(|d|²·3GM/R⁴).

    Gravity −γ(lat, h)·up: columns E, N, U are −γ e_E/(R_N+h),
    −(∂γ/∂lat)/(R_M+h) e_U − γ e_N/(R_M+h), −(∂γ/∂h) e_U; centrifugal adds [Ω^n×]². The
    neglected second-order term is ~3e-10 m/s² for a 20 m lever arm.
    """
    loc = earth.local(llh)
    return gravitation_gradient_local(loc, *earth.gravity_local(loc)).arr()


def gravitation_gradient_local(loc: earth.Local, g, dg_dlat, dg_dh) -> vec.M3:
    """:func:`gravitation_gradient_n` (s⁻²) from ``earth.local`` and
    ``earth.gravity_local`` (γ m/s², ∂γ/∂lat m/s²/rad, ∂γ/∂h s⁻²) at the same position;
    [Ω^n×]² written out for Ω^n = Ω_ie [0, cos lat, sin lat]."""
    rm_h, rn_h = loc.rm + loc.h, loc.rn + loc.h
    y, z = earth.OMEGA_IE * loc.cos_lat, earth.OMEGA_IE * loc.sin_lat
    o = jnp.zeros_like(g)
    return vec.M3(-g / rn_h - (z * z + y * y), o, o,
                  o, -g / rm_h - z * z, y * z,
                  o, -dg_dlat / rm_h + y * z, -dg_dh - y * y)


def gravitation_difference_m(llh_m, llh_s, c_m_n) -> Array:
    """C_e^m [G(r_s) − G(r_m)] (m/s², master axes)."""
    c_e_m = c_m_n.T @ earth.c_n_e(llh_m).T
    return c_e_m @ (gravitation_e(llh_s) - gravitation_e(llh_m))


def frame_rotation(llh_m, llh_s) -> Array:
    """C_{n_m}^{n_s}: the master's ENU axes expressed in the slave's ENU axes."""
    return earth.c_n_e(llh_s).T @ earth.c_n_e(llh_m)
