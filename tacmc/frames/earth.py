"""WGS-84 earth model: radii, normal gravity, earth and transport rates, LLH ↔ ECEF.

Position is geodetic ``llh = [lat (rad), lon (rad), h (m)]``; n is the local ENU frame at
that position; e is ECEF. Gravity is the WGS-84 normal gravity (Somigliana on the
ellipsoid, second-order free-air correction in h), pointing along −up: ``g^n = [0, 0, −γ]``.
The same model serves truth and every INS, so ideal sensors reproduce truth exactly.

The functions of llh serve the strapdown and the checks; the truth generator uses
:func:`local` (sin/cos of latitude and the radii once per position) and the ``*_local``
functions of it, which also give the time derivatives of the earth terms in closed form.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from tacmc.frames import vec
from tacmc.frames.sincos import sincos

A = 6378137.0  # semi-major axis (m)
F = 1.0 / 298.257223563  # flattening
E2 = F * (2.0 - F)  # first eccentricity squared
B = A * (1.0 - F)
OMEGA_IE = 7.292115e-5  # earth rate (rad/s)
GM = 3.986004418e14  # m^3/s^2
GAMMA_E = 9.7803253359  # normal gravity at the equator (m/s^2)
K_SOMIGLIANA = 0.00193185265241
M_RATIO = OMEGA_IE**2 * A**2 * B / GM
G0 = 9.80665  # standard gravity, for unit conversion only (m/s^2)


def radii(lat):
    """Meridian R_M and prime-vertical R_N radii of curvature (m)."""
    s2 = jnp.sin(lat) ** 2
    w = jnp.sqrt(1.0 - E2 * s2)
    return A * (1.0 - E2) / w**3, A / w


def gravity(llh):
    """Normal gravity magnitude γ(lat, h) (m/s^2), WGS-84 Somigliana + free-air."""
    lat, h = llh[0], llh[2]
    s2 = jnp.sin(lat) ** 2
    g_surf = GAMMA_E * (1.0 + K_SOMIGLIANA * s2) / jnp.sqrt(1.0 - E2 * s2)
    return g_surf * (1.0 - 2.0 / A * (1.0 + F + M_RATIO - 2.0 * F * s2) * h
                     + 3.0 / A**2 * h * h)


def gravity_n(llh):
    """Gravity vector in n = ENU (m/s^2)."""
    g = gravity(llh)
    return jnp.stack([jnp.zeros_like(g), jnp.zeros_like(g), -g])


def omega_ie_n(llh):
    """Earth rate in n (rad/s)."""
    lat = llh[0]
    return OMEGA_IE * jnp.stack([jnp.zeros_like(lat), jnp.cos(lat), jnp.sin(lat)])


def omega_en_n(llh, v_n):
    """Transport rate of n over e, in n (rad/s), for ground velocity v_n = [vE, vN, vU]."""
    lat, h = llh[0], llh[2]
    rm, rn = radii(lat)
    return jnp.stack(
        [-v_n[1] / (rm + h), v_n[0] / (rn + h), v_n[0] * jnp.tan(lat) / (rn + h)]
    )


def llh_rate(llh, v_n):
    """d/dt [lat, lon, h] for ground velocity v_n (ENU, m/s)."""
    lat, h = llh[0], llh[2]
    rm, rn = radii(lat)
    return jnp.stack([v_n[1] / (rm + h), v_n[0] / ((rn + h) * jnp.cos(lat)), v_n[2]])


def c_n_e(llh):
    """C_n^e: ENU axes at llh expressed in ECEF (columns east, north, up)."""
    lat, lon = llh[0], llh[1]
    sl, cl, so, co = jnp.sin(lat), jnp.cos(lat), jnp.sin(lon), jnp.cos(lon)
    z = jnp.zeros_like(lat)
    return jnp.stack(
        [jnp.stack([-so, -sl * co, cl * co]),
         jnp.stack([co, -sl * so, cl * so]),
         jnp.stack([z, cl, sl])]
    )


def llh_to_ecef(llh):
    """ECEF position (m) of geodetic llh."""
    lat, lon, h = llh[0], llh[1], llh[2]
    _, rn = radii(lat)
    cl = jnp.cos(lat)
    return jnp.stack(
        [(rn + h) * cl * jnp.cos(lon), (rn + h) * cl * jnp.sin(lon),
         (rn * (1.0 - E2) + h) * jnp.sin(lat)]
    )


def ecef_to_llh_near(r_e, llh_guess, iterations: int = 3):
    """Geodetic llh of ECEF point r_e, by Newton steps from a nearby guess.

    Uses the exact Jacobian ∂r^e/∂[lat, lon, h] = C_n^e · [[0, (R_N+h) cos lat, 0],
    [R_M+h, 0, 0], [0, 0, 1]] (columns E, N, U of C_n^e); three steps from a guess within a
    few kilometres converge to machine precision. Differentiable.
    """
    llh = llh_guess
    for _ in range(iterations):
        d_n = c_n_e(llh).T @ (r_e - llh_to_ecef(llh))
        rm, rn = radii(llh[0])
        llh = llh + jnp.stack(
            [d_n[1] / (rm + llh[2]), d_n[0] / ((rn + llh[2]) * jnp.cos(llh[0])), d_n[2]]
        )
    return llh


# ----------------------------------------------------------------- one sin/cos of latitude
# The truth generator evaluates every earth term at the same position, and their time
# derivatives, several times per IMU step. ``local`` computes sin/cos of latitude and the
# radii once; the functions below take it instead of llh (same formulas as above).


class Local(NamedTuple):
    """Earth quantities at one position that share sin/cos of latitude (SI, rad)."""

    sin_lat: Array  # ()
    cos_lat: Array  # ()
    h: Array  # () m, height above the ellipsoid
    w: Array  # () √(1 − e² sin² lat)
    rm: Array  # () m, meridian radius R_M
    rn: Array  # () m, prime-vertical radius R_N


def local(llh) -> Local:
    """:class:`Local` at geodetic llh = [lat rad, lon rad, h m]."""
    lat, h = llh[0], llh[2]
    sl, cl = sincos(lat)
    w = jnp.sqrt(1.0 - E2 * sl**2)
    return Local(sl, cl, h, w, A * (1.0 - E2) / w**3, A / w)


def local_near(base: Local, lat_base, llh) -> Local:
    """:class:`Local` at llh from the one at a nearby latitude lat_base (rad), without a new
    sin/cos: sin/cos(lat_base + δ) by angle addition with the Taylor series of sin δ, cos δ
    (to δ⁵; exact to rounding for |δ| < 1e-3 rad, ~6 km, where the next term is < 2e-21).
    The truth generator's nodes within one IMU step are ~1e-8 rad apart."""
    d = llh[0] - lat_base
    d2 = d * d
    cd = 1.0 - d2 * (0.5 - d2 / 24.0)
    sd = d * (1.0 - d2 * (1.0 / 6.0 - d2 / 120.0))
    sl = base.sin_lat * cd + base.cos_lat * sd
    cl = base.cos_lat * cd - base.sin_lat * sd
    w = jnp.sqrt(1.0 - E2 * sl**2)
    return Local(sl, cl, llh[2], w, A * (1.0 - E2) / w**3, A / w)


def llh_rate_local(loc: Local, v_n) -> vec.V3:
    """:func:`llh_rate` (rad/s, rad/s, m/s) at ``loc`` for ground velocity v_n (ENU, m/s;
    components, :class:`tacmc.frames.vec.V3`, or a (3,) array)."""
    return vec.V3(v_n[1] / (loc.rm + loc.h), v_n[0] / ((loc.rn + loc.h) * loc.cos_lat), v_n[2])


def gravity_local(loc: Local):
    """Normal gravity γ (m/s²) at ``loc`` and its partials ∂γ/∂lat (m/s²/rad), ∂γ/∂h (s⁻²).

    Same model as :func:`gravity`; the partials are its analytic derivatives.
    """
    s2 = loc.sin_lat**2
    h = loc.h
    g_surf = GAMMA_E * (1.0 + K_SOMIGLIANA * s2) / loc.w
    lin = 1.0 + F + M_RATIO - 2.0 * F * s2
    poly = 1.0 - 2.0 / A * lin * h + 3.0 / A**2 * h * h
    dg_surf_ds2 = GAMMA_E * (K_SOMIGLIANA / loc.w
                             + (1.0 + K_SOMIGLIANA * s2) * (0.5 * E2) / loc.w**3)
    dpoly_ds2 = 4.0 * F / A * h
    dg_dlat = 2.0 * loc.sin_lat * loc.cos_lat * (dg_surf_ds2 * poly + g_surf * dpoly_ds2)
    dg_dh = g_surf * (-2.0 / A * lin + 6.0 / A**2 * h)
    return g_surf * poly, dg_dlat, dg_dh


def frame_rates_local(loc: Local, v_n):
    """Earth and transport rates in n (rad/s) for ground velocity v_n (ENU, m/s):
    (ω_ie^n, ω_en^n) as :class:`tacmc.frames.vec.V3`."""
    rn_h = loc.rn + loc.h
    a = v_n[0] / rn_h
    w_ie = vec.V3(jnp.zeros_like(loc.sin_lat), OMEGA_IE * loc.cos_lat, OMEGA_IE * loc.sin_lat)
    return w_ie, vec.V3(-v_n[1] / (loc.rm + loc.h), a, a * (loc.sin_lat / loc.cos_lat))


def frame_rates_and_derivatives_local(loc: Local, v_n, v_dot, llh_dot):
    """Earth and transport rates in n and their time derivatives (rad/s, rad/s²).

    Returns (ω_ie^n, ω_en^n, ω̇_ie^n, ω̇_en^n) as :class:`tacmc.frames.vec.V3` for ground
    velocity v_n, its rate v̇_n (ENU, m/s, m/s²) and the position rate
    llh_dot = [laṫ, loṅ, ḣ] (the derivative follows the point moving at llh_dot; chain rule
    through sin/cos lat and the radii).
    """
    sl, cl = loc.sin_lat, loc.cos_lat
    lat_dot, h_dot = llh_dot[0], llh_dot[2]
    zero = jnp.zeros_like(sl)
    w_ie = vec.V3(zero, OMEGA_IE * cl, OMEGA_IE * sl)
    w_ie_dot = vec.V3(zero, -(OMEGA_IE * lat_dot) * sl, (OMEGA_IE * lat_dot) * cl)
    rm_h, rn_h = loc.rm + loc.h, loc.rn + loc.h
    tan = sl / cl
    # d/dt of R_N = A/w and R_M = A(1 − e²)/w³ through w = √(1 − e² sin² lat)
    q = E2 * sl * cl * lat_dot / loc.w**2  # = −ẇ/w
    rm_h_dot = 3.0 * loc.rm * q + h_dot
    rn_h_dot = loc.rn * q + h_dot
    a = v_n[0] / rn_h
    a_dot = v_dot[0] / rn_h - v_n[0] * rn_h_dot / rn_h**2
    w_en = vec.V3(-v_n[1] / rm_h, a, a * tan)
    w_en_dot = vec.V3(-v_dot[1] / rm_h + v_n[1] * rm_h_dot / rm_h**2, a_dot,
                      a_dot * tan + a * lat_dot / cl**2)
    return w_ie, w_en, w_ie_dot, w_en_dot
