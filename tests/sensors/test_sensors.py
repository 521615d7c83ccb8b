"""Tests of tacmc.sensors.imu: the error model is recovered from simulated IMU data.

The checks are independent of the implementation's internals: they feed known ideal
increments through ``measure`` (jitted, vmapped over realisations, scanned over time, as the
chain does) and estimate each configured error from the outputs the way a calibration lab
would — multi-position rate-table fit, per-step noise std, Allan deviation, autocorrelation.
Every tolerance is derived from the noise of the estimate (stated where used).

Earth numbers: WGS-84 from tacmc.frames.earth at latitude 30°, h = 0: Ω_ie = 7.292115e-5 rad/s,
ω_ie^n = Ω [0, cos L, sin L] (ENU), g^n = [0, 0, −γ], γ(30°) ≈ 9.7933 m/s².
"""

from __future__ import annotations

import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tacmc.frames import earth
from tacmc.frames.rotation import rot_x, rot_y, rot_z
from tacmc.sensors import imu as sensors
from tacmc.units import DEG, DEG_PER_H, UG, G

LLH = jnp.array([30.0 * DEG, 120.0 * DEG, 0.0])
W_IE_N = earth.omega_ie_n(LLH)
G_N = earth.gravity_n(LLH)
GAMMA = float(-G_N[2])

DT = 0.01  # s, 100 Hz
N_INNER = 100  # steps per 1-s block
N_BLOCKS = 3600  # 1 h
UNROLL = 10
TABLE_RATE = 10.0 * DEG  # rad/s; 1 h at 10 °/s = 100 whole turns


def _position(axis: int, up: bool):
    """C_b^n of a 'body axis `axis` points up (or down)' mounting on a level rate table."""
    s = 1.0 if up else -1.0
    if axis == 0:
        return rot_y(jnp.asarray(-s * math.pi / 2))
    if axis == 1:
        return rot_x(jnp.asarray(s * math.pi / 2))
    return jnp.eye(3) if up else rot_y(jnp.asarray(math.pi))


# Seven runs of the same IMU: six rate-table positions (±x, ±y, ±z up, table turning at
# +10 °/s about the vertical) and a static level run at 30° heading (no table rate).
POSITIONS = [(a, u) for a in range(3) for u in (True, False)]
C0 = jnp.stack([_position(a, u) for a, u in POSITIONS] + [rot_z(jnp.asarray(30.0 * DEG))])
RATES = jnp.array([TABLE_RATE] * 6 + [0.0])
STATIC = 6  # index of the static level run


def _key(seed):
    # The test's own RNG. "rbg" compiles in ~0.4 s here against ~3 s for threefry; which
    # generator feeds the model does not matter to these checks.
    return jax.random.key(seed, impl="rbg")


def _key_normals(key, shape):
    return jax.random.normal(key, shape, dtype=jnp.float64)


# ---------------------------------------------------------------- the long rate-table run

@partial(jax.jit, static_argnames=("n_blocks", "n_inner"))
def _table_run(spec, errors, keys, c0s, rates, dt, n_blocks, n_inner):
    """Per run: 1-s block sums of e = measured − ideal (n_blocks, 6), Σ e² (6,), Σ ideal (6,).

    Ideal increments of an IMU on a level rate table turning at Ω_t about up:
    C_b^n(t) = R_z(Ω_t t) C0, Δθ = C_n^b(t_mid) (ω_ie^n + [0, 0, Ω_t]) dt,
    Δv = C_n^b (−g^n) dt (constant: R_z leaves the vertical unchanged).
    """

    def one(key, c0, rate):
        state = sensors.init_state(spec, _key_normals(jax.random.fold_in(key, 0),
                                                      (sensors.n_init_normals(),)))
        dv = c0.T @ (-G_N) * dt
        w_table_b = c0.T @ jnp.array([0.0, 0.0, 1.0]) * rate

        def block(carry, b):
            state, sq, ideal_sum = carry
            z = _key_normals(jax.random.fold_in(key, b + 1), (n_inner, sensors.n_normals()))

            def step(c, inp):
                state, acc, sq, ideal_sum = c
                k, zz = inp
                t = (b * n_inner + k + 0.5) * dt
                dth = (c0.T @ (rot_z(-rate * t) @ W_IE_N) + w_table_b) * dt
                mth, mv, state = sensors.measure(spec, errors, state, dth, dv, dt, zz)
                e = jnp.concatenate([mth - dth, mv - dv])
                ideal = jnp.concatenate([dth, dv])
                return (state, acc + e, sq + e * e, ideal_sum + ideal), None

            init = (state, jnp.zeros(6), sq, ideal_sum)
            (state, acc, sq, ideal_sum), _ = jax.lax.scan(
                step, init, (jnp.arange(n_inner), z), unroll=UNROLL)
            return (state, sq, ideal_sum), acc

        (_, sq, ideal_sum), acc = jax.lax.scan(
            block, (state, jnp.zeros(6), jnp.zeros(6)), jnp.arange(n_blocks))
        return acc, sq, ideal_sum

    return jax.vmap(one)(keys, c0s, rates)


def _table_spec():
    """Tactical grade, random constants, quantised; bias instability off (tested apart)."""
    return sensors.preset("tactical")._replace(
        gyro_bias_instability=np.zeros(3), accel_bias_instability=np.zeros(3))


@pytest.fixture(scope="module")
def table_run():
    spec = _table_spec()
    # One IMU: its constants are drawn once and shared by all seven runs.
    errors = sensors.draw_errors(spec, _key_normals(_key(11),
                                                    (sensors.n_error_normals(),)))
    # threefry here: it runs this long scan twice as fast as rbg (which compiles faster).
    keys = jax.random.split(jax.random.key(12), C0.shape[0])
    acc, sq, ideal_sum = _table_run(spec, errors, keys, C0, RATES, DT, N_BLOCKS, N_INNER)
    return spec, errors, np.asarray(acc), np.asarray(sq), np.asarray(ideal_sum)


def _fit(mean_ideal, mean_meas, sigma_mean):
    """Least-squares [M | b] with mean_meas_p = M mean_ideal_p + b; and each term's 1σ."""
    x = np.hstack([mean_ideal, np.ones((mean_ideal.shape[0], 1))])
    coef, *_ = np.linalg.lstsq(x, mean_meas, rcond=None)  # (4, 3): rows M^T and b
    cov = np.linalg.inv(x.T @ x)
    std = np.sqrt(np.diag(cov))[:, None] * sigma_mean[None, :]
    return coef[:3].T, coef[3], std[:3].T, std[3]


def test_table_fit_recovers_matrices_and_biases(table_run):
    spec, errors, acc, _, ideal_sum = table_run
    t_total = N_BLOCKS * N_INNER * DT
    mean_err = acc.sum(axis=1) / t_total  # (7, 6) mean rate / specific-force error
    mean_ideal = ideal_sum / t_total
    mean_meas = mean_ideal + mean_err
    # σ of a run's mean over T: density/√T (quantisation adds < quantum/T, negligible).
    for sl, density, matrix, bias, sf, mis in (
        (slice(0, 3), spec.gyro_arw, errors.gyro_matrix, errors.gyro_bias,
         spec.gyro_scale_factor, spec.gyro_misalignment),
        (slice(3, 6), spec.accel_vrw, errors.accel_matrix, errors.accel_bias,
         spec.accel_scale_factor, spec.accel_misalignment),
    ):
        sigma_mean = np.asarray(density) / math.sqrt(t_total)
        m_hat, b_hat, m_std, b_std = _fit(mean_ideal[:, sl], mean_meas[:, sl], sigma_mean)
        np.testing.assert_array_less(np.abs(m_hat - np.asarray(matrix)), 5 * m_std)
        np.testing.assert_array_less(np.abs(b_hat - np.asarray(bias)), 5 * b_std)
        # The fit resolves the terms to better than 5 % of their configured 1σ.
        assert 5 * m_std.max() < 0.05 * min(float(np.min(sf)), float(np.min(mis)))
    # Scale factor alone, from the up/down pair of each axis (the classical formula).
    for j in range(3):
        up, down = 2 * j, 2 * j + 1
        w = 0.5 * (mean_ideal[up, j] - mean_ideal[down, j])
        sf_hat = (mean_err[up, j] - mean_err[down, j]) / (2 * w)
        sigma = float(spec.gyro_arw[j]) / math.sqrt(2 * t_total) / w
        assert abs(sf_hat - (float(errors.gyro_matrix[j, j]) - 1.0)) < 5 * sigma


def test_static_run_recovers_constant_bias(table_run):
    spec, errors, acc, _, ideal_sum = table_run
    t_total = N_BLOCKS * N_INNER * DT
    mean_err = acc[STATIC].sum(axis=0) / t_total
    mean_ideal = ideal_sum[STATIC] / t_total
    for sl, density, matrix, bias in (
        (slice(0, 3), spec.gyro_arw, errors.gyro_matrix, errors.gyro_bias),
        (slice(3, 6), spec.accel_vrw, errors.accel_matrix, errors.accel_bias),
    ):
        expected = np.asarray(bias) + (np.asarray(matrix) - np.eye(3)) @ mean_ideal[sl]
        sigma_mean = np.asarray(density) / math.sqrt(t_total)
        np.testing.assert_array_less(np.abs(mean_err[sl] - expected), 5 * sigma_mean)
    # The static level run sees earth rate and gravity: the values the brief states.
    np.testing.assert_allclose(np.linalg.norm(mean_ideal[0:3]), earth.OMEGA_IE, rtol=1e-10)
    np.testing.assert_allclose(mean_ideal[3:6], [0.0, 0.0, GAMMA], atol=1e-12)


def test_white_noise_density_per_step(table_run):
    spec, _, acc, sq, _ = table_run
    n = N_BLOCKS * N_INNER
    mean = acc.sum(axis=1) / n
    std = np.sqrt(sq / n - mean**2)  # (7, 6) per-step increment error std
    # Expected per-step σ² = density² dt + quantum²/6 (carried-residual quantisation adds
    # r_k − r_{k+1}, two independent uniform residuals). Sampling error of a std over
    # 3.6e5 steps is 0.12 %; tolerance 1.5 %.
    for sl, density, quantum in ((slice(0, 3), spec.gyro_arw, spec.gyro_quantum),
                                 (slice(3, 6), spec.accel_vrw, spec.accel_quantum)):
        expected = np.sqrt(np.asarray(density) ** 2 * DT + np.asarray(quantum) ** 2 / 6)
        np.testing.assert_allclose(std[:, sl], np.broadcast_to(expected, (7, 3)), rtol=0.015)
        # ... and the density read back as std/√dt is within 2 % of the spec.
        np.testing.assert_allclose(std[:, sl] / math.sqrt(DT),
                                   np.broadcast_to(density, (7, 3)), rtol=0.02)


def _adev(block_sums, m):
    """Allan deviation at τ = m blocks of 1 s, pooled over runs; block_sums (runs, n, axes)."""
    runs, n, axes = block_sums.shape
    k = n // m
    y = block_sums[:, : k * m].reshape(runs, k, m, axes).sum(axis=2) / m  # rate means
    d = np.diff(y, axis=1)
    return np.sqrt(0.5 * np.mean(d**2, axis=(0, 1)))


def test_allan_deviation_white_noise(table_run):
    spec, _, acc, _, _ = table_run
    for sl, density in ((slice(0, 3), spec.gyro_arw), (slice(3, 6), spec.accel_vrw)):
        density = np.asarray(density)
        a1 = _adev(acc[:, :, sl], 1)
        a10 = _adev(acc[:, :, sl], 10)
        # 7 × 3599 (τ = 1 s) and 7 × 359 (τ = 10 s) differences: ADEV σ ≈ 0.6 % and 1.9 %.
        np.testing.assert_allclose(a1, density, rtol=0.03)
        np.testing.assert_allclose(a10, density / math.sqrt(10.0), rtol=0.08)
        slope = np.log(a10 / a1) / np.log(10.0)
        np.testing.assert_allclose(slope, -0.5, atol=0.04)


# ---------------------------------------------------------------- Gauss-Markov bias

# Coarse steps, dt = τ_g/4: the discretisation must be exact for any dt (an Euler step
# would be 14 % off in σ² and 13 % in τ here, far outside the tolerances).
MK_DT = 5.0  # s
MK_STEPS = 4000
MK_REAL = 128
MK_SIGMA_G, MK_TAU_G = 1e-5, 20.0
MK_SIGMA_A, MK_TAU_A = 1e-3, 50.0


@partial(jax.jit, static_argnames=("n_steps",))
def _history_run(spec, errors, keys, dtheta, dv, dt, n_steps):
    """Full per-step histories of measured increments (runs, n_steps, 3) ×2, final state."""

    def one(key):
        state = sensors.init_state(spec, _key_normals(jax.random.fold_in(key, 0),
                                                      (sensors.n_init_normals(),)))
        z = _key_normals(jax.random.fold_in(key, 1), (n_steps, sensors.n_normals()))

        def step(state, inp):
            dth, dvel, zz = inp
            mth, mv, state = sensors.measure(spec, errors, state, dth, dvel, dt, zz)
            return state, (mth, mv)

        state, (mth, mv) = jax.lax.scan(step, state, (dtheta, dv, z))
        return mth, mv, state

    return jax.vmap(one)(keys)


def _markov_spec():
    return sensors.make_spec(
        gyro_bias_instability=MK_SIGMA_G, gyro_bi_tau=MK_TAU_G,
        accel_bias_instability=MK_SIGMA_A, accel_bi_tau=MK_TAU_A)


def _ar1_tolerances(phi, n, lag):
    """5σ of an AR(1)'s sample variance (relative), lag-`lag` autocorrelation (Bartlett)
    and of τ̂ = −dt/ln ρ̂(1) (relative; σ(ρ̂(1)) = √((1−φ²)/n))."""
    var_rel = math.sqrt(2.0 / n * (1 + phi**2) / (1 - phi**2))
    p2k = phi ** (2 * lag)
    rho = math.sqrt(((1 + phi**2) * (1 - p2k) / (1 - phi**2) - 2 * lag * p2k) / n)
    tau_rel = math.sqrt((1 - phi**2) / n) / (phi * abs(math.log(phi)))
    return 5 * var_rel, 5 * rho, 5 * tau_rel


def test_markov_bias_sigma_and_correlation_time():
    spec = _markov_spec()
    sensors.validate(spec)
    errors = sensors.draw_errors(spec, jnp.zeros(sensors.n_error_normals()))
    zeros = jnp.zeros((MK_STEPS, 3))
    keys = jax.random.split(_key(21), MK_REAL)
    mth, mv, _ = _history_run(spec, errors, keys, zeros, zeros, MK_DT, MK_STEPS)
    for hist, sigma, tau in ((mth, MK_SIGMA_G, MK_TAU_G), (mv, MK_SIGMA_A, MK_TAU_A)):
        b = np.asarray(hist) / MK_DT  # the bias read from the outputs, (runs, steps, 3)
        n = b.shape[0] * b.shape[1]
        phi = math.exp(-MK_DT / tau)
        lag = int(round(tau / MK_DT))
        tol_var, tol_rho, tol_tau = _ar1_tolerances(phi, n, lag)
        var = np.mean(b**2, axis=(0, 1))  # known zero mean
        np.testing.assert_allclose(var / sigma**2, 1.0, atol=tol_var)

        def rho(k, b=b, var=var):
            return np.mean(b[:, k:] * b[:, :-k], axis=(0, 1)) / var

        # Autocorrelation at lag τ is 1/e; τ from the lag-1 correlation.
        np.testing.assert_allclose(rho(lag), math.exp(-1.0), atol=tol_rho)
        tau_hat = -MK_DT / np.log(rho(1))
        np.testing.assert_allclose(tau_hat, tau, rtol=tol_tau)
        assert tol_tau < 0.1 and tol_var < 0.1 and tol_rho < 0.05  # the test has teeth


def test_markov_initial_state_is_stationary():
    spec = _markov_spec()
    z = _key_normals(_key(22), (20000, sensors.n_init_normals()))
    st = jax.vmap(lambda zz: sensors.init_state(spec, zz))(z)
    tol = 5 / math.sqrt(2 * z.shape[0])
    np.testing.assert_allclose(np.std(st.gyro_markov, axis=0) / MK_SIGMA_G, 1.0, atol=tol)
    np.testing.assert_allclose(np.std(st.accel_markov, axis=0) / MK_SIGMA_A, 1.0, atol=tol)
    assert np.all(st.gyro_residual == 0) and np.all(st.accel_residual == 0)


# ---------------------------------------------------------------- quantisation

Q_STEPS = MK_STEPS  # same shapes as the Markov run: _history_run compiles once
Q_REAL = MK_REAL


def _quant_inputs():
    t = jnp.arange(Q_STEPS) * DT
    dtheta = jnp.stack([0.1 * jnp.sin(0.3 * t), 0.05 * jnp.cos(0.2 * t),
                        0.02 + 0.0 * t], axis=1) * DT
    dv = jnp.stack([0.5 * jnp.sin(0.1 * t), 0.0 * t, GAMMA + 0.0 * t], axis=1) * DT
    # strong float64 types: the same compiled _history_run as the Markov run
    return dtheta.astype(jnp.float64), dv.astype(jnp.float64)


def test_quantisation_integer_lsb_and_no_loss():
    base = sensors.preset("tactical")
    spec_q = base._replace(gyro_quantum=np.array([1e-6, 0.0, 2e-6]),
                           accel_quantum=np.array([1e-5, 1e-5, 0.0]))
    spec_u = base._replace(gyro_quantum=np.zeros(3), accel_quantum=np.zeros(3))
    errors = sensors.draw_errors(base, _key_normals(_key(31),
                                                    (sensors.n_error_normals(),)))
    keys = jax.random.split(_key(32), Q_REAL)
    dtheta, dv = _quant_inputs()
    # Same normals for both runs: the only difference is quantisation.
    qth, qv, qstate = _history_run(spec_q, errors, keys, dtheta, dv, DT, Q_STEPS)
    uth, uv, _ = _history_run(spec_u, errors, keys, dtheta, dv, DT, Q_STEPS)
    for q_out, u_out, quantum, residual in (
        (qth, uth, spec_q.gyro_quantum, qstate.gyro_residual),
        (qv, uv, spec_q.accel_quantum, qstate.accel_residual),
    ):
        q_out, u_out, residual = map(np.asarray, (q_out, u_out, residual))
        cq, cu = np.cumsum(q_out, axis=1), np.cumsum(u_out, axis=1)
        for j, qj in enumerate(quantum):
            if qj == 0.0:  # off: bit-identical to the unquantised run
                np.testing.assert_array_equal(q_out[..., j], u_out[..., j])
                assert np.all(residual[:, j] == 0.0)
                continue
            lsb = q_out[..., j] / qj
            np.testing.assert_allclose(lsb, np.round(lsb), atol=1e-6)
            assert np.unique(np.round(lsb)).size > 10  # many levels: not trivially zero
            # Cumulative sums differ by the carried residual, at most half an LSB (slack
            # 1e-4 LSB for the float64 rounding of 4000-term cumulative sums of up to ~400).
            assert np.max(np.abs(cq[..., j] - cu[..., j])) <= (0.5 + 1e-4) * qj
            np.testing.assert_allclose(cu[:, -1, j] - cq[:, -1, j], residual[:, j],
                                       rtol=0, atol=1e-4 * qj)


# ---------------------------------------------------------------- exactness, randomness

def test_ideal_preset_is_exact():
    rng = np.random.default_rng(1)
    n = 500
    dtheta = jnp.asarray(rng.normal(0, 1e-3, (n, 3)))
    dv = jnp.asarray(rng.normal(0, 1e-1, (n, 3)))
    z = jnp.asarray(rng.normal(size=(n, sensors.n_normals())))
    f = jax.jit(jax.vmap(sensors.measure, in_axes=(None, None, None, 0, 0, None, 0)))
    for spec in (sensors.preset("ideal"), sensors.preset("ideal")._replace(random_bias=True)):
        errors = sensors.draw_errors(spec, jnp.asarray(rng.normal(
            size=sensors.n_error_normals())))
        state = sensors.init_state(spec, jnp.ones(sensors.n_init_normals()))
        mth, mv, st = f(spec, errors, state, dtheta, dv, DT, z)
        np.testing.assert_array_equal(mth, dtheta)
        np.testing.assert_array_equal(mv, dv)
        for leaf in st:
            assert np.all(np.asarray(leaf) == 0.0)
    # And over a scanned run (state carried).
    spec = sensors.preset("ideal")
    errors = sensors.draw_errors(spec, jnp.zeros(sensors.n_error_normals()))
    mth, mv, _ = _history_run(spec, errors, jax.random.split(_key(3), Q_REAL),
                              *_quant_inputs(), DT, Q_STEPS)
    dtheta, dv = _quant_inputs()
    np.testing.assert_array_equal(mth, np.broadcast_to(dtheta, mth.shape))
    np.testing.assert_array_equal(mv, np.broadcast_to(dv, mv.shape))


def test_random_bias_draws_have_spec_std():
    spec = sensors.preset("tactical")
    assert spec.random_bias is True
    n = 20000
    z = _key_normals(_key(41), (n, sensors.n_error_normals()))
    e = jax.jit(jax.vmap(lambda zz: sensors.draw_errors(spec, zz)))(z)
    tol = 5 / math.sqrt(2 * n)  # relative 5σ of a sample std
    mean_tol = 5 / math.sqrt(n)

    def check(samples, sigma):
        samples, sigma = np.asarray(samples), np.asarray(sigma)
        np.testing.assert_allclose(np.std(samples, axis=0) / sigma, 1.0, atol=tol)
        np.testing.assert_array_less(np.abs(np.mean(samples, axis=0)), mean_tol * sigma)

    check(e.gyro_bias, spec.gyro_bias)
    check(e.accel_bias, spec.accel_bias)
    for mat, sf, mis in ((e.gyro_matrix, spec.gyro_scale_factor, spec.gyro_misalignment),
                         (e.accel_matrix, spec.accel_scale_factor, spec.accel_misalignment)):
        mat = np.asarray(mat)
        check(np.diagonal(mat, axis1=1, axis2=2) - 1.0, sf)
        for i in range(3):
            for j in range(3):
                if i != j:  # (3,) misalignment: row i's σ on both off-diagonals
                    check(mat[:, i, j], mis[i])
    # Independent terms: the two off-diagonals of a row are uncorrelated.
    c = np.corrcoef(np.asarray(e.gyro_matrix)[:, 0, 1], np.asarray(e.gyro_matrix)[:, 0, 2])
    assert abs(c[0, 1]) < mean_tol


def test_fixed_constants_use_spec_values():
    spec = sensors.preset("paper_slave")
    assert spec.random_bias is False
    z = jnp.asarray(np.random.default_rng(5).normal(size=sensors.n_error_normals()))
    e = sensors.draw_errors(spec, z)
    np.testing.assert_allclose(e.gyro_bias, 0.2 * DEG_PER_H, rtol=1e-15)
    np.testing.assert_allclose(e.accel_bias, 3e-4 * G, rtol=1e-15)
    np.testing.assert_array_equal(e.gyro_matrix, np.eye(3))
    np.testing.assert_allclose(spec.gyro_arw, 0.01 * DEG / 60.0, rtol=1e-15)
    np.testing.assert_allclose(spec.accel_vrw, 50 * UG, rtol=1e-15)
    # Fixed misalignment/scale factor land where the docs say: (3,) → row i, (6,) → each.
    s3 = sensors.make_spec(gyro_scale_factor=[1e-4, 2e-4, 3e-4],
                           gyro_misalignment=[1e-3, 2e-3, 3e-3])
    m = np.asarray(sensors.draw_errors(s3, z).gyro_matrix)
    np.testing.assert_allclose(m, [[1 + 1e-4, 1e-3, 1e-3], [2e-3, 1 + 2e-4, 2e-3],
                                   [3e-3, 3e-3, 1 + 3e-4]], rtol=1e-15)
    s6 = sensors.make_spec(accel_misalignment=[1, 2, 3, 4, 5, 6])
    a = np.asarray(sensors.draw_errors(s6, z).accel_matrix)
    np.testing.assert_array_equal(a, [[1, 1, 2], [3, 1, 4], [5, 6, 1]])


def test_measure_traced_dt_and_random_bias_under_jit():
    spec = sensors.preset("tactical")
    z_err = jnp.asarray(np.random.default_rng(6).normal(size=sensors.n_error_normals()))

    @jax.jit
    def f(spec, dt):
        err = sensors.draw_errors(spec, z_err)
        st = sensors.init_state(spec, jnp.zeros(sensors.n_init_normals()))
        return sensors.measure(spec, err, st, jnp.zeros(3), jnp.zeros(3), dt,
                               jnp.zeros(sensors.n_normals()))

    mth, _, st = f(spec, 0.005)  # spec (incl. random_bias) and dt are traced here
    err = sensors.draw_errors(spec, z_err)
    q = spec.gyro_quantum
    np.testing.assert_allclose(mth + st.gyro_residual, err.gyro_bias * 0.005, rtol=1e-12)
    np.testing.assert_allclose(np.round(np.asarray(mth) / q), np.asarray(mth) / q, atol=1e-9)


# ---------------------------------------------------------------- presets and validation

def test_presets_and_unknown_name():
    table = sensors.presets()
    assert {"ideal", "master_navigation", "paper_slave", "tactical"} <= set(table)
    for name, spec in table.items():
        sensors.validate(spec)
        assert all(np.array_equal(a, b)
                   for a, b in zip(sensors.preset(name), spec, strict=True))
        for f in sensors._ARRAY_FIELDS:
            assert isinstance(getattr(spec, f), np.ndarray)  # no JAX backend at import
    m = table["master_navigation"]
    np.testing.assert_allclose(m.gyro_bias, 0.003 * DEG_PER_H)
    np.testing.assert_allclose(m.accel_bias, 10 * UG)
    with pytest.raises(ValueError, match="name") as exc:
        sensors.preset("nope")
    for allowed in ("ideal", "master_navigation", "paper_slave", "tactical"):
        assert allowed in str(exc.value)


@pytest.mark.parametrize(
    "field, value",
    [
        ("gyro_arw", [1e-6, -1e-6, 0.0]),
        ("accel_bias", [0.0, np.nan, 0.0]),
        ("gyro_scale_factor", [np.inf, 0.0, 0.0]),
        ("accel_misalignment", [0.0, 0.0]),
        ("gyro_bi_tau", [3600.0, 0.0, 3600.0]),  # with gyro instability > 0 below
        ("accel_bi_tau", [np.nan, 1.0, 1.0]),
    ],
)
def test_validate_names_the_bad_field(field, value):
    spec = sensors.make_spec(gyro_bias_instability=1e-6, accel_bias_instability=1e-5)
    sensors.validate(spec)
    bad = spec._replace(**{field: np.asarray(value, dtype=float)})
    with pytest.raises(ValueError, match=field):
        sensors.validate(bad)


def test_validate_accepts_zero_tau_without_instability_and_infinite_tau():
    sensors.validate(sensors.make_spec(gyro_bi_tau=0.0, accel_bi_tau=np.inf,
                                       accel_bias_instability=1e-5))
    with pytest.raises(ValueError, match="random_bias"):
        sensors.validate(sensors.make_spec()._replace(random_bias=jnp.asarray(True)))
    with pytest.raises(ValueError, match="gyro_arw_typo"):
        sensors.make_spec(gyro_arw_typo=1.0)


def test_normals_shape_is_checked():
    spec = sensors.preset("ideal")
    errors = sensors.draw_errors(spec, jnp.zeros(sensors.n_error_normals()))
    state = sensors.init_state(spec, jnp.zeros(sensors.n_init_normals()))
    with pytest.raises(ValueError, match="normals"):
        sensors.measure(spec, errors, state, jnp.zeros(3), jnp.zeros(3), DT,
                        jnp.zeros(sensors.n_normals() - 1))
    with pytest.raises(ValueError, match="normals"):
        sensors.draw_errors(spec, jnp.zeros(3))
