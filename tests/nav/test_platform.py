"""Tests of tacmc.nav.platform: ideal output = truth, Schuler oscillation against closed form and an
independent scipy integration, linear azimuth drift, output sign convention, jit/vmap."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm as np_expm

import tacmc  # noqa: F401  (float64)
from tacmc.frames import earth
from tacmc.frames.rotation import attitude_error, euler_to_dcm, skew
from tacmc.nav import platform
from tacmc.units import ARCSEC, DEG, DEG_PER_H, UG

LAT = 40.0 * DEG


def ref_constants(lat):
    """R_M, R_N, g from the WGS-84 formulas, independently in NumPy."""
    e2 = earth.E2
    s2 = np.sin(lat) ** 2
    w = np.sqrt(1 - e2 * s2)
    rm, rn = earth.A * (1 - e2) / w**3, earth.A / w
    g = earth.GAMMA_E * (1 + earth.K_SOMIGLIANA * s2) / w
    return rm, rn, g


def ref_rhs(lat, eps, nab):
    """Right-hand side of the documented error ODE, written out independently."""
    rm, rn, g = ref_constants(lat)

    def f(_t, x):
        pe, pn, pu, ve, vn, vu = x
        return [
            -vn / rm + eps[0],
            ve / rn + eps[1],
            np.tan(lat) * ve / rn + eps[2],
            -g * pn + nab[0],
            g * pe + nab[1],
            0.0,
        ]

    return f


@functools.partial(jax.jit, static_argnums=3)
def propagate(disc, errors, state, n):
    """States after 1..n steps."""

    def body(s, _):
        s = platform.step(disc, errors, s)
        return s, jnp.concatenate([s.phi, s.dv])

    _, xs = jax.lax.scan(body, state, None, length=n)
    return xs


def zeros3():
    return jnp.zeros(3)


def test_presets_and_ideal_output_is_truth():
    p = platform.presets()
    assert {"platform_navigation", "ideal"} <= set(p)
    nav = p["platform_navigation"]
    np.testing.assert_allclose(nav.gyro_drift, 0.005 * DEG_PER_H)
    np.testing.assert_allclose(nav.accel_bias, 20 * UG)
    np.testing.assert_allclose(nav.initial_tilt[:2], 5 * ARCSEC)
    np.testing.assert_allclose(nav.att_noise, 2 * ARCSEC)
    assert platform.HAS_BODY_RATE is False
    assert platform.n_init_normals() == 12

    ideal = p["ideal"]
    normals = jax.random.normal(jax.random.key(3), (12,))
    errors, state = platform.draw(ideal, normals)
    disc = platform.discretise(LAT, 1.0)
    xs = propagate(disc, errors, state, 100)
    assert np.all(np.asarray(xs) == 0.0)
    c = euler_to_dcm(jnp.array([0.1, -0.2, 1.0]))
    v = jnp.array([3.0, -4.0, 0.1])
    s = platform.PlatformState(phi=xs[-1, :3], dv=xs[-1, 3:])
    c_ind, v_ind = platform.output(ideal, s, c, v, jnp.ones(6))
    assert np.array_equal(np.asarray(c_ind), np.asarray(c))
    assert np.array_equal(np.asarray(v_ind), np.asarray(v))


def test_discretisation_matches_independent_expm():
    rm, rn, g = ref_constants(LAT)
    a = np.zeros((6, 6))
    a[0, 4], a[1, 3], a[2, 3] = -1 / rm, 1 / rn, np.tan(LAT) / rn
    a[3, 1], a[4, 0] = -g, g
    b = np.diag([1.0, 1, 1, 1, 1, 0])
    for dt in [0.01, 1.0, 60.0]:
        m = np.zeros((12, 12))
        m[:6, :6], m[:6, 6:] = a, b
        ref = np_expm(m * dt)[:6]
        # scipy's Padé expm is accurate normwise only: ~1e-10 relative in the 1/R-sized
        # entries of this badly scaled matrix, hence the loose rtol here and the series
        # check below
        np.testing.assert_allclose(platform.discretise(LAT, dt), ref, rtol=1e-9, atol=1e-20)
    # Taylor series of the small entries (x = ω T ≪ 1), to near machine precision
    dt = 1.0
    d = np.asarray(platform.discretise(LAT, dt))
    xn2, xm2 = g / rn * dt**2, g / rm * dt**2
    tl = np.tan(LAT)
    np.testing.assert_allclose(d[1, 9], dt**2 / (2 * rn) * (1 - xn2 / 12 + xn2**2 / 360),
                               rtol=1e-14)
    np.testing.assert_allclose(d[0, 10], -dt**2 / (2 * rm) * (1 - xm2 / 12 + xm2**2 / 360),
                               rtol=1e-14)
    np.testing.assert_allclose(d[1, 3], dt / rn * (1 - xn2 / 6 + xn2**2 / 120), rtol=1e-14)
    np.testing.assert_allclose(d[2, 7], -tl * g / rn * dt**3 / 6 * (1 - xn2 / 20), rtol=1e-13)
    np.testing.assert_allclose(d[2, 9], tl * dt**2 / (2 * rn) * (1 - xn2 / 12), rtol=1e-13)
    np.testing.assert_allclose(d[2, 1], -tl * xn2 / 2 * (1 - xn2 / 12), rtol=1e-14)


def test_schuler_oscillation_from_initial_tilt():
    """Pure tilt φ_N0: φ_N = φ_N0 cos ω_s t, δv_E = −√(g R_N) φ_N0 sin ω_s t, T ≈ 84.4 min."""
    rm, rn, g = ref_constants(LAT)
    phi_n0, phi_e0 = 5 * ARCSEC, -3 * ARCSEC
    dt, n = 1.0, 3 * 5070  # three Schuler periods
    state = platform.PlatformState(phi=jnp.array([phi_e0, phi_n0, 0.0]), dv=zeros3())
    errors = platform.PlatformErrors(zeros3(), zeros3())
    xs = np.asarray(propagate(platform.discretise(LAT, dt), errors, state, n))
    t = dt * np.arange(1, n + 1)

    ws_n, ws_m = np.sqrt(g / rn), np.sqrt(g / rm)
    period = 2 * np.pi / ws_n
    assert 84.0 * 60 < period < 84.8 * 60
    # closed form (the E channel and the N channel are independent oscillators)
    dve = -np.sqrt(g * rn) * phi_n0 * np.sin(ws_n * t)
    dvn = np.sqrt(g * rm) * phi_e0 * np.sin(ws_m * t)
    np.testing.assert_allclose(xs[:, 1], phi_n0 * np.cos(ws_n * t), rtol=0, atol=1e-9 * phi_n0)
    np.testing.assert_allclose(xs[:, 3], dve, rtol=0, atol=1e-9 * np.abs(dve).max())
    np.testing.assert_allclose(xs[:, 4], dvn, rtol=0, atol=1e-9 * np.abs(dvn).max())
    # zero crossings of δv_E every half period
    s = np.sign(xs[:, 3])
    idx = np.nonzero(s[1:] != s[:-1])[0]
    tz = t[idx] - xs[idx, 3] * dt / (xs[idx + 1, 3] - xs[idx, 3])  # linear interpolation
    np.testing.assert_allclose(np.diff(tz), period / 2, atol=0.05)
    # heading couples through φ̇_U = tan L δv_E / R_N = −tan L φ_N0 ω_s sin ω_s t
    # →  φ_U = tan L φ_N0 (cos ω_s t − 1)
    np.testing.assert_allclose(xs[:, 2], np.tan(LAT) * phi_n0 * (np.cos(ws_n * t) - 1),
                               rtol=0, atol=1e-9 * phi_n0)


@pytest.mark.parametrize(("dt", "n"), [(2.0, 3600), (0.01, 20000)])  # 2 h; 200 s at 100 Hz
def test_against_scipy_solve_ivp_with_forcing(dt, n):
    """All states and all forcing on, against an independent DOP853 integration."""
    eps = np.array([0.01, -0.007, 0.02]) * DEG_PER_H
    nab = np.array([30.0, -20.0, 50.0]) * UG
    x0 = np.array([4 * ARCSEC, -6 * ARCSEC, 40 * ARCSEC, 0.01, -0.02, 0.005])
    t = dt * np.arange(1, n + 1)
    sol = solve_ivp(ref_rhs(LAT, eps, nab), (0.0, t[-1]), x0, method="DOP853",
                    t_eval=t, rtol=1e-13, atol=1e-20)
    assert sol.success
    ref = sol.y.T
    errors = platform.PlatformErrors(jnp.asarray(eps), jnp.asarray(nab))
    state = platform.PlatformState(phi=jnp.asarray(x0[:3]), dv=jnp.asarray(x0[3:]))
    xs = np.asarray(propagate(platform.discretise(LAT, dt), errors, state, n))
    scale = np.abs(ref).max(axis=0)
    rel = np.abs(xs - ref).max(axis=0) / scale
    assert np.all(rel < 1e-8), rel
    # ∇_U does not enter: vertical channel aided
    np.testing.assert_allclose(xs[:, 5], x0[5], rtol=1e-14)


def test_constant_drift_grows_azimuth_linearly():
    eps_u = 0.005 * DEG_PER_H
    errors = platform.PlatformErrors(jnp.array([0.0, 0.0, eps_u]), zeros3())
    state = platform.PlatformState(phi=jnp.array([0.0, 0.0, 10 * ARCSEC]), dv=zeros3())
    dt, n = 10.0, 720  # two hours
    xs = np.asarray(propagate(platform.discretise(LAT, dt), errors, state, n))
    t = dt * np.arange(1, n + 1)
    np.testing.assert_allclose(xs[:, 2], 10 * ARCSEC + eps_u * t, rtol=1e-12)
    assert np.all(xs[:, [0, 1, 3, 4, 5]] == 0.0)


def test_constant_horizontal_drift_and_bias_closed_form():
    """ε_N gives δv_E = −R_N ε_N (1 − cos ω_s t) (mean −R_N ε_N); ∇_E gives
    φ_N = ∇_E (1 − cos ω_s t)/g (oscillating about the tilt ∇_E/g that cancels the bias)."""
    rm, rn, g = ref_constants(LAT)
    ws = np.sqrt(g / rn)
    eps_n, nab_e = 0.005 * DEG_PER_H, 20 * UG
    dt, n = 5.0, 2000
    t = dt * np.arange(1, n + 1)
    xs = np.asarray(propagate(platform.discretise(LAT, dt),
                              platform.PlatformErrors(jnp.array([0.0, eps_n, 0.0]),
                                                      jnp.array([nab_e, 0.0, 0.0])),
                              platform.PlatformState(zeros3(), zeros3()), n))
    # δv̈_E + ω_s² δv_E = −g ε_N, δv_E(0) = 0, δv̇_E(0) = ∇_E
    dve = -rn * eps_n * (1 - np.cos(ws * t)) + nab_e / ws * np.sin(ws * t)
    phin = eps_n / ws * np.sin(ws * t) + nab_e / g * (1 - np.cos(ws * t))
    np.testing.assert_allclose(xs[:, 3], dve, rtol=0, atol=1e-9 * np.abs(dve).max())
    np.testing.assert_allclose(xs[:, 1], phin, rtol=0, atol=1e-9 * np.abs(phin).max())


def test_output_sign_convention():
    c_true = euler_to_dcm(jnp.array([0.05, -0.1, 2.0]))
    v_true = jnp.array([1.0, 2.0, 0.0])
    phi = jnp.array([20.0, -35.0, 60.0]) * ARCSEC
    dv = jnp.array([0.01, -0.02, 0.003])
    spec = platform.presets()["ideal"]
    c_ind, v_ind = platform.output(spec, platform.PlatformState(phi, dv), c_true, v_true,
                                   jnp.zeros(6))
    np.testing.assert_allclose(attitude_error(c_ind, c_true), phi, rtol=1e-9, atol=1e-17)
    # first order: C_ind ≈ (I − [φ×]) C_true
    np.testing.assert_allclose(c_ind, (jnp.eye(3) - skew(phi)) @ c_true,
                               atol=float(phi @ phi))  # second-order remainder
    np.testing.assert_allclose(v_ind, v_true + dv, rtol=0, atol=1e-15)
    # physical meaning: with C_true = I, a platform rotated by +φ_E about east makes a level
    # body read "nose up": C_ind e_N = e_N − φ_E e_U (the pitch angle reads −φ_E ... i.e.
    # the indicated pitch equals −φ_E for this ENU/RFU convention)
    pe = 1e-4
    c_ind0, _ = platform.output(spec, platform.PlatformState(jnp.array([pe, 0.0, 0.0]),
                                                             zeros3()),
                                jnp.eye(3), zeros3(), jnp.zeros(6))
    np.testing.assert_allclose(c_ind0[:, 1], [0.0, np.cos(pe), -np.sin(pe)], atol=1e-15)


def test_output_noise_and_draw_statistics():
    spec = platform.presets()["platform_navigation"]
    nb = 20000
    keys = jax.random.split(jax.random.key(7), nb)
    init = jax.vmap(lambda k: jax.random.normal(k, (12,)))(keys)
    errors, state = jax.vmap(platform.draw, in_axes=(None, 0))(spec, init)
    np.testing.assert_allclose(np.std(errors.gyro_drift, axis=0) / spec.gyro_drift, 1, atol=0.03)
    np.testing.assert_allclose(np.std(state.phi, axis=0) / spec.initial_tilt, 1, atol=0.03)
    zero = platform.PlatformState(jnp.zeros((nb, 3)), jnp.zeros((nb, 3)))
    c = euler_to_dcm(jnp.array([0.1, 0.2, -0.5]))
    out_n = jax.random.normal(jax.random.key(8), (nb, 6))
    c_ind, v_ind = jax.jit(jax.vmap(platform.output, in_axes=(None, 0, None, None, 0)))(
        spec, zero, c, jnp.zeros(3), out_n)
    phi_o = jax.vmap(attitude_error, in_axes=(0, None))(c_ind, c)
    np.testing.assert_allclose(np.std(phi_o, axis=0) / spec.att_noise, 1, atol=0.03)
    np.testing.assert_allclose(np.std(v_ind, axis=0) / spec.vel_noise, 1, atol=0.03)


def test_jit_vmap_discretise_traced_latitude():
    lats = jnp.array([0.0, 30.0, 60.0]) * DEG
    d = jax.jit(jax.vmap(lambda la: platform.discretise(la, 0.01)))(lats)
    for i, la in enumerate(np.asarray(lats)):
        np.testing.assert_allclose(d[i], platform.discretise(float(la), 0.01), rtol=1e-14)


@pytest.mark.parametrize("dt", [0.01, 0.1])
def test_step_composes(dt):
    """Exactness: k steps of dt equal one step of k·dt (constant forcing)."""
    errors = platform.PlatformErrors(jnp.array([1e-7, -2e-7, 3e-7]), jnp.array([1e-4, 2e-4, 0]))
    state = platform.PlatformState(jnp.array([1e-5, -1e-5, 2e-5]), jnp.array([0.01, 0.02, 0.0]))
    k = 100
    xs = propagate(platform.discretise(LAT, dt), errors, state, k)
    one = platform.step(platform.discretise(LAT, k * dt), errors, state)
    np.testing.assert_allclose(xs[-1], jnp.concatenate([one.phi, one.dv]), rtol=1e-11)
