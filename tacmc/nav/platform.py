r"""Platform (gimballed) master INS, modelled as truth plus its error characteristics (§4).

A local-level platform INS keeps its stabilised platform p aligned with the navigation
frame n = ENU; its gyros and accelerometers sit on the platform, so their errors are fixed
in n (not in the ship body frame). It outputs attitude (gimbal angles, i.e. ``C_b^p``
taken as ``C_b^n``) and velocity, but **no body angular rate**: with a platform master only
velocity and attitude matching are possible, not rate matching (``HAS_BODY_RATE = False``).

Error state and convention
--------------------------
``x = [φ (3), δv (3)]``, φ = platform drift angles (rad) and δv = velocity error (m/s), both
in n = ENU. φ follows :func:`tacmc.frames.rotation.attitude_error`: the indicated attitude is

    C_b^n,ind = C_n^p C_b^n = (I − [φ×]) C_b^n     (implemented exactly as exp(−[φ×]) C_b^n),

so ``attitude_error(C_ind, C_true) == φ``. The platform p is rotated from n by +φ.

Dynamics (decoupled horizontal Schuler loops, ship-speed transport and earth-rate coupling
neglected — valid for runs ≪ 24 h and for level platforms with ``f^n ≈ [0, 0, g]``)::

    φ̇_E  = −δv_N / R_M + ε_E
    φ̇_N  =  δv_E / R_N + ε_N
    φ̇_U  =  tan(L) δv_E / R_N + ε_U
    δv̇_E = −g φ_N + ∇_E
    δv̇_N =  g φ_E + ∇_N
    δv̇_U =  0                       (vertical channel aided: sea-level / depth constraint)

These are ``φ̇ = δω_in^n + ε`` and ``δv̇ = f^n × φ + ∇`` with ``δω_in^n`` the error of the
commanded (computed) platform rate ``[−v_N/R_M, v_E/R_N, v_E tan L/R_N]`` and
``f^n = [0, 0, g]``. Each horizontal channel is a Schuler oscillator of angular frequency
``ω_s = √(g/R)``, period ``2π√(R/g) ≈ 84.4 min``. A pure initial tilt ``φ_N0`` gives
``φ_N = φ_N0 cos ω_s t``, ``δv_E = −√(gR_N) φ_N0 sin ω_s t``. L = latitude, R_M, R_N the
WGS-84 meridian / prime-vertical radii and g the normal gravity at L (:mod:`tacmc.frames.earth`).

Forcing: ε (rad/s) is the constant **platform drift rate** in n (the rate at which the
platform turns away from n; equal to minus the gyro bias in torquer-loop sign, irrelevant
for a zero-mean draw); ∇ (m/s²) the constant accelerometer bias in n. ``∇_U`` is drawn but
does not enter (vertical channel aided; ``δv_U`` keeps its initial error).

Discretisation (exact for constant ε, ∇): with ``ẋ = A x + B u``, ``u = [ε, ∇]``,
``expm([[A, B], [0, 0]] T) = [[Φ, Γ], [0, I]]``, ``Φ = e^{AT}``, ``Γ = ∫₀ᵀ e^{As} ds B``
(Van Loan), so ``x_{k+1} = Φ x_k + Γ u`` exactly at any step T. :func:`discretise` returns
``[Φ | Γ]`` (6×12), computed once per configuration (latitude, step). The exponential is
evaluated in closed form (each horizontal channel is a harmonic oscillator, φ_U integrates
δv_E): a numerical Padé ``expm`` of this badly scaled matrix (entries g ≈ 9.8 next to
1/R ≈ 1.6e-7) is accurate only normwise, ~1e-10 relative in the small entries, which
accumulates to a visible Schuler phase error over 10⁴–10⁵ steps. With x = ωT,
s = sin x, c = cos x, 1 − c = 2 sin²(x/2), the E channel (φ_N, δv_E; ω = √(g/R_N)) has
``Φ = [[c, s/(ωR_N)], [−g s/ω, c]]``, ``Γ[ε_N, ∇_E] = [[s/ω, (1−c)/g], [−R_N(1−c), s/ω]]``;
the N channel (φ_E, δv_N; ω = √(g/R_M)) ``Φ = [[c, −s/(ωR_M)], [g s/ω, c]]``,
``Γ[ε_E, ∇_N] = [[s/ω, −(1−c)/g], [R_M(1−c), s/ω]]``; the azimuth row is
``φ_U ← φ_U − tan L (1−c) φ_N + tan L s/(ωR_N) δv_E + T ε_U − tan L (x − sin x)/ω ε_N
+ tan L (1−c)/g ∇_E`` (E-channel ω; x − sin x by its series for x < 0.1).

Output noise: white, per output sample: attitude ``φ_out = φ + σ_att n_a`` (rad, n axes),
velocity ``v_ind = v + δv + σ_v n_v`` (m/s).

All functions are pure, float64, jit/vmap-safe; batch over realisations with ``jax.vmap``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from tacmc.frames import earth
from tacmc.frames.rotation import exp_so3
from tacmc.units import ARCSEC, DEG_PER_H, UG

HAS_BODY_RATE = False
MATCHING_SUPPORTED = ("velocity", "attitude")
N_STATE = 6  # [φ (3), δv (3)]
N_FORCING = 6  # [ε (3), ∇ (3)]


class PlatformSpec(NamedTuple):
    """Error characteristics of a platform INS grade (all 1σ of zero-mean normals, n axes).

    gyro_drift:        (3,) platform drift rate ε, rad/s (constant per realisation).
    accel_bias:        (3,) accelerometer bias ∇, m/s² (constant per realisation).
    initial_tilt:      (3,) initial φ = [tilt E, tilt N, azimuth U], rad.
    initial_vel_error: (3,) initial δv, m/s.
    att_noise:         (3,) white attitude output noise, rad per output sample.
    vel_noise:         (3,) white velocity output noise, m/s per output sample.
    """

    gyro_drift: Array
    accel_bias: Array
    initial_tilt: Array
    initial_vel_error: Array
    att_noise: Array
    vel_noise: Array


class PlatformErrors(NamedTuple):
    """Constant errors of one realisation, n = ENU axes.

    gyro_drift: (3,) ε, rad/s.  accel_bias: (3,) ∇, m/s².
    """

    gyro_drift: Array
    accel_bias: Array


class PlatformState(NamedTuple):
    """Error state of one realisation: phi (3,) rad and dv (3,) m/s, n = ENU."""

    phi: Array
    dv: Array


def _v3(x):
    return jnp.asarray(x, dtype=jnp.float64) * jnp.ones(3, dtype=jnp.float64)


def make_spec(gyro_drift, accel_bias, initial_tilt, initial_vel_error, att_noise, vel_noise):
    """PlatformSpec from SI scalars or 3-vectors (scalars broadcast to all three axes)."""
    return PlatformSpec(_v3(gyro_drift), _v3(accel_bias), _v3(initial_tilt),
                        _v3(initial_vel_error), _v3(att_noise), _v3(vel_noise))


def presets() -> dict[str, PlatformSpec]:
    """Named grades.

    * ``platform_navigation``: marine navigation-grade platform: drift 0.005 °/h,
      accelerometer bias 20 µg, initial tilt 5″ (E, N) and azimuth error 30″ (U; an
      assumption — the gyrocompass limit ε_E/(Ω cos L) of an uncalibrated 0.005 °/h east
      drift is ≈ 1.6′ at 45°, calibrated systems do better), initial velocity error
      0.01 m/s, output noise 2″ (attitude) and 0.005 m/s (velocity).
    * ``ideal``: all zero — the output equals truth.
    """
    return {
        "platform_navigation": make_spec(
            gyro_drift=0.005 * DEG_PER_H,
            accel_bias=20.0 * UG,
            initial_tilt=jnp.array([5.0, 5.0, 30.0]) * ARCSEC,
            initial_vel_error=0.01,
            att_noise=2.0 * ARCSEC,
            vel_noise=0.005,
        ),
        "ideal": make_spec(0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    }


def n_init_normals() -> int:
    """Standard normals consumed by :func:`draw`: ε (3), ∇ (3), φ₀ (3), δv₀ (3)."""
    return 12


def n_output_normals() -> int:
    """Standard normals consumed by :func:`output` per sample: attitude (3), velocity (3)."""
    return 6


def draw(spec: PlatformSpec, normals) -> tuple[PlatformErrors, PlatformState]:
    """Errors and initial state of one realisation from 12 standard normals.

    ``normals[0:3]`` → ε, ``[3:6]`` → ∇, ``[6:9]`` → φ₀, ``[9:12]`` → δv₀ (each scaled by
    the spec's 1σ).
    """
    n = jnp.asarray(normals, dtype=jnp.float64)
    errors = PlatformErrors(gyro_drift=spec.gyro_drift * n[0:3],
                            accel_bias=spec.accel_bias * n[3:6])
    state = PlatformState(phi=spec.initial_tilt * n[6:9],
                          dv=spec.initial_vel_error * n[9:12])
    return errors, state


def continuous_model(lat) -> tuple[Array, Array]:
    """(A (6×6), B (6×6)) of ``ẋ = A x + B u``, x = [φ, δv], u = [ε, ∇], at latitude lat (rad).

    Units: φ rad, δv m/s, ε rad/s, ∇ m/s²; R_M, R_N, g from :mod:`tacmc.frames.earth` at h = 0.
    """
    lat = jnp.asarray(lat, dtype=jnp.float64)
    rm, rn = earth.radii(lat)
    g = earth.gravity(jnp.stack([lat, jnp.zeros_like(lat), jnp.zeros_like(lat)]))
    a = jnp.zeros((N_STATE, N_STATE), dtype=jnp.float64)
    a = a.at[0, 4].set(-1.0 / rm)  # φ̇_E = −δv_N / R_M
    a = a.at[1, 3].set(1.0 / rn)  # φ̇_N = δv_E / R_N
    a = a.at[2, 3].set(jnp.tan(lat) / rn)  # φ̇_U = tan L δv_E / R_N
    a = a.at[3, 1].set(-g)  # δv̇_E = −g φ_N
    a = a.at[4, 0].set(g)  # δv̇_N = g φ_E
    b = jnp.diag(jnp.array([1.0, 1.0, 1.0, 1.0, 1.0, 0.0], dtype=jnp.float64))
    return a, b


def _x_minus_sin(x):
    """x − sin x without cancellation (5-term series below 0.1, truncation < 1e-18 relative)."""
    x2 = x * x
    series = x * x2 / 6.0 * (
        1.0 - x2 / 20.0 * (1.0 - x2 / 42.0 * (1.0 - x2 / 72.0 * (1.0 - x2 / 110.0)))
    )
    return jnp.where(x < 0.1, series, x - jnp.sin(x))


def discretise(lat, dt) -> Array:
    """Exact transition ``[Φ | Γ]`` (6×12) over a step dt (s) at latitude lat (rad).

    The top block row of ``expm([[A, B], [0, 0]]·dt)`` (Van Loan) with A, B of
    :func:`continuous_model`: ``Φ = e^{A dt}`` (columns φ, δv) and
    ``Γ = ∫₀^dt e^{As} ds · B`` (columns ε, ∇), evaluated in closed form (module
    docstring), so :func:`step` is exact for constant ε, ∇ at any dt. lat and dt may be
    traced. Compute it once per (lat, dt), outside scans.
    """
    lat = jnp.asarray(lat, dtype=jnp.float64)
    t = jnp.asarray(dt, dtype=jnp.float64)
    rm, rn = earth.radii(lat)
    g = earth.gravity(jnp.stack([lat, jnp.zeros_like(lat), jnp.zeros_like(lat)]))
    tl = jnp.tan(lat)

    def osc(r):
        w = jnp.sqrt(g / r)
        x = w * t
        s, c = jnp.sin(x), jnp.cos(x)
        omc = 2.0 * jnp.sin(0.5 * x) ** 2  # 1 − cos x
        return w, x, s, c, omc

    wn, xn, sn, cn, omcn = osc(rn)  # E channel: φ_N, δv_E
    wm, _, sm, cm, omcm = osc(rm)  # N channel: φ_E, δv_N
    m = jnp.zeros((N_STATE, N_STATE + N_FORCING), dtype=jnp.float64)
    # indices: state φE 0, φN 1, φU 2, vE 3, vN 4, vU 5; forcing εE 6, εN 7, εU 8,
    # ∇E 9, ∇N 10, ∇U 11
    entries = {
        # N channel
        (0, 0): cm, (0, 4): -sm / (wm * rm), (0, 6): sm / wm, (0, 10): -omcm / g,
        (4, 0): g * sm / wm, (4, 4): cm, (4, 6): rm * omcm, (4, 10): sm / wm,
        # E channel
        (1, 1): cn, (1, 3): sn / (wn * rn), (1, 7): sn / wn, (1, 9): omcn / g,
        (3, 1): -g * sn / wn, (3, 3): cn, (3, 7): -rn * omcn, (3, 9): sn / wn,
        # azimuth: φ̇_U = tan L δv_E / R_N + ε_U
        (2, 1): -tl * omcn, (2, 2): jnp.ones_like(t), (2, 3): tl * sn / (wn * rn),
        (2, 7): -tl * _x_minus_sin(xn) / wn, (2, 8): t, (2, 9): tl * omcn / g,
        # vertical (aided): δv_U held
        (5, 5): jnp.ones_like(t),
    }
    rows = jnp.array([k[0] for k in entries])
    cols = jnp.array([k[1] for k in entries])
    vals = jnp.stack([jnp.broadcast_to(v, ()) for v in entries.values()])
    return m.at[rows, cols].set(vals)


def step(disc, errors: PlatformErrors, state: PlatformState, dt=None) -> PlatformState:
    """Propagate the error state by one step: ``x ← Φ x + Γ [ε, ∇]``.

    The step length is the one ``disc`` was computed for (:func:`discretise`); ``dt`` is
    accepted for interface symmetry with the other INS models and is not used.
    """
    del dt
    x = jnp.concatenate([state.phi, state.dv])
    u = jnp.concatenate([errors.gyro_drift, errors.accel_bias])
    x = disc[:, :N_STATE] @ x + disc[:, N_STATE:] @ u
    return PlatformState(phi=x[:3], dv=x[3:])


def output(spec: PlatformSpec, state: PlatformState, c_b_n_true, v_n_true, normals
           ) -> tuple[Array, Array]:
    """Indicated attitude and velocity of the platform INS.

    ``c_b_n_true`` (3×3) true C_b^n of the master body, ``v_n_true`` (3,) true velocity
    (ENU, m/s), ``normals`` (6,) standard normals (attitude 3, velocity 3).
    Returns ``(C_b^n,ind, v_n,ind)``: ``C_ind = exp(−[φ_out×]) C_true`` with
    ``φ_out = φ + att_noise·n[0:3]`` (so ``attitude_error(C_ind, C_true) == φ_out``) and
    ``v_ind = v_true + δv + vel_noise·n[3:6]``. No body rate is output.
    """
    n = jnp.asarray(normals, dtype=jnp.float64)
    phi_out = state.phi + spec.att_noise * n[0:3]
    c_ind = exp_so3(-phi_out) @ jnp.asarray(c_b_n_true, dtype=jnp.float64)
    v_ind = jnp.asarray(v_n_true, dtype=jnp.float64) + state.dv + spec.vel_noise * n[3:6]
    return c_ind, v_ind
