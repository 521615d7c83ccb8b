"""WGS-84 earth model: radii, normal gravity, earth and transport rates, LLH ↔ ECEF.

Position is geodetic ``llh = [lat (rad), lon (rad), h (m)]``; n is the local ENU frame at
that position; e is ECEF. Gravity is the WGS-84 normal gravity (Somigliana on the
ellipsoid, second-order free-air correction in h), pointing along −up: ``g^n = [0, 0, −γ]``.
The same model serves truth and every INS, so ideal sensors reproduce truth exactly.
"""

from __future__ import annotations

import jax.numpy as jnp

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
