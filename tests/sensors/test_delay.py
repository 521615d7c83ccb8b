"""Tests of tacmc.sensors.delay: exact integer-sample reads, cubic-interpolation error bound,
jit+vmap over a batch, jitter statistics and validation errors."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tacmc  # noqa: F401  (float64)
from tacmc.frames.rotation import quat_mul, rotvec_to_quat
from tacmc.sensors import delay
from tacmc.units import DEG

DT = 0.01  # 100 Hz master IMU rate
N = 400  # samples pushed (4 s)

# master "truth": per-channel sinusoids x_i(t) = A_i sin(2π t / T_i + ψ_i)
AMP = np.array([0.3, 1.5, -2.0])
PER = np.array([6.0, 8.0, 12.0])
PSI = np.array([0.3, 1.1, -0.7])


def sinus(t):
    t = np.asarray(t, dtype=np.float64)[..., None]
    return AMP * np.sin(2 * np.pi * t / PER + PSI)


SINUS_D4 = np.abs(AMP) * (2 * np.pi / PER) ** 4  # max |x''''| per channel
SINUS_D2 = np.abs(AMP) * (2 * np.pi / PER) ** 2  # max |x''| per channel

# swaying attitude of the paper's §7 case: pitch 10°/6 s, roll 12.5°/12 s, yaw 5°/8 s
SWAY_AMP = jnp.array([10.0, 12.5, 5.0]) * DEG
SWAY_PER = jnp.array([6.0, 12.0, 8.0])
SWAY_PSI = jnp.array([0.2, 1.0, 2.0])
YAW0 = 60.0 * DEG


def sway_quat(t):
    """q_b^n of the swaying ship: R_z(ψ) R_x(θ) R_y(γ) as a smooth product of quaternions."""
    att = SWAY_AMP * jnp.sin(2 * jnp.pi * t / SWAY_PER + SWAY_PSI)
    z = jnp.zeros_like(t)
    qz = rotvec_to_quat(jnp.stack([z, z, att[2] + YAW0]))
    qx = rotvec_to_quat(jnp.stack([att[0], z, z]))
    qy = rotvec_to_quat(jnp.stack([z, att[1], z]))
    return quat_mul(quat_mul(qz, qx), qy)


sway_quats = jax.jit(jax.vmap(sway_quat))


def sway_quat_d4_max(t0, t1):
    """max over [t0, t1] of |d⁴q/dt⁴| per component: central 4th difference, step 2 ms.

    Truncation O(δ² q⁽⁶⁾) and rounding 16 eps/δ⁴ ≈ 1e-4 are far below the 2 % margin
    the test adds.
    """
    d = 2e-3
    q = np.asarray(sway_quats(jnp.arange(t0 - 2 * d, t1 + 2.5 * d, d)))
    d4 = (q[:-4] - 4 * q[1:-3] + 6 * q[2:-2] - 4 * q[3:-1] + q[4:]) / d**4
    return np.max(np.abs(d4), axis=0)


@functools.partial(jax.jit, static_argnums=1)
def _fill(samples, capacity):
    line = delay.init(samples[0], capacity)

    def body(line, s):
        return delay.push(line, s), None

    line, _ = jax.lax.scan(body, line, samples[1:])
    return line


def fill(samples, capacity):
    """A delay line after pushing all of ``samples`` (n, d) in order."""
    return _fill(jnp.asarray(samples), capacity)


def test_capacity_for():
    assert delay.capacity_for(0.05, DT) == 5 + 3
    assert delay.capacity_for(0.037, DT) == 4 + 3
    assert delay.capacity_for(0.0, DT) == 3
    # float quotients just off an integer are snapped: 0.07/0.01 = 7.000000000000001,
    # 0.29/0.01 = 28.999999999999996
    assert delay.capacity_for(0.07, DT) == 7 + 3
    assert delay.capacity_for(0.29, DT) == 29 + 3
    delay.validate(0.05, 0.0, DT, delay.capacity_for(0.05, DT))
    delay.validate(0.037, 0.0, DT, delay.capacity_for(0.037, DT))


@pytest.mark.parametrize("delay_s", [0.0, 0.01, 0.05, 0.12])
def test_integer_delay_is_bitwise_exact(delay_s):
    t = np.arange(N) * DT
    x = sinus(t)
    cap = delay.capacity_for(0.2, DT)
    line = fill(x, cap)
    k = round(delay_s / DT)
    got = np.asarray(jax.jit(delay.read)(line, delay_s / DT))
    assert np.array_equal(got, x[N - 1 - k])  # bitwise
    # a delay within the snap tolerance of an integer also reads bitwise
    got2 = np.asarray(delay.read(line, k + 1e-11))
    assert np.array_equal(got2, x[N - 1 - k])


def test_integer_delay_quaternion_bitwise():
    t = jnp.arange(N) * DT
    q = sway_quats(t)
    line = fill(q, delay.capacity_for(0.05, DT))
    got = delay.read(line, 0.05 / DT)
    assert np.array_equal(np.asarray(got), np.asarray(q[N - 1 - 5]))


def test_fractional_delay_sinusoid_within_cubic_bound():
    t = np.arange(N) * DT
    x = sinus(t)
    line = fill(x, delay.capacity_for(0.2, DT))
    bound = 3.0 / 128.0 * DT**4 * SINUS_D4  # (3/128) h⁴ max|x''''|
    worst = np.zeros(3)
    for delay_s in [0.037, 0.0115, 0.105, 0.0199, 0.15]:
        got = np.asarray(delay.read(line, delay_s / DT))
        want = sinus(t[-1] - delay_s)
        err = np.abs(got - want)
        worst = np.maximum(worst, err / bound)
        assert np.all(err <= bound * (1 + 1e-6) + 1e-15), (delay_s, err, bound)
    # the interpolation is genuinely cubic: far better than linear would be
    assert np.all(worst > 1e-3)


def test_fractional_delay_below_one_sample_linear_bound():
    t = np.arange(N) * DT
    x = sinus(t)
    line = fill(x, delay.capacity_for(0.05, DT))
    for f in [0.25, 0.5, 0.9]:
        got = np.asarray(delay.read(line, f))
        want = sinus(t[-1] - f * DT)
        assert np.all(np.abs(got - want) <= DT**2 * SINUS_D2 / 8 + 1e-15)


def test_fractional_delay_quaternion_within_cubic_bound():
    t = jnp.arange(N) * DT
    q = sway_quats(t)
    line = fill(q, delay.capacity_for(0.05, DT))
    q4max = sway_quat_d4_max(float(t[-1]) - 0.1, float(t[-1]))  # the interpolated window
    assert np.all(q4max > 1e-3)
    bound = 3.0 / 128.0 * DT**4 * q4max * 1.02 + 1e-16
    for delay_s in [0.037, 0.023, 0.0449]:
        got = np.asarray(delay.read(line, delay_s / DT))
        want = np.asarray(sway_quat(t[-1] - delay_s))
        assert np.all(np.abs(got - want) <= bound), (delay_s, np.abs(got - want), bound)


def test_jit_vmap_scan_batch():
    """A batch of realisations (different phases, delays), pushing and reading in a scan."""
    nb, steps = 8, 300
    rng = np.random.default_rng(1)
    phases = rng.uniform(0, 2 * np.pi, size=(nb, 3))
    delays_s = np.array([0.05, 0.037, 0.0, 0.013, 0.1, 0.071, 0.02, 0.0995])
    cap = delay.capacity_for(0.1, DT)
    t = np.arange(steps) * DT
    x = AMP * np.sin(2 * np.pi * t[None, :, None] / PER + phases[:, None, :])  # (nb, T, 3)

    def run(xs, delay_samples):
        line = delay.init(xs[0], cap)

        def body(line, s):
            line = delay.push(line, s)
            return line, delay.read(line, delay_samples)

        _, out = jax.lax.scan(body, line, xs[1:])
        return out

    out = np.asarray(jax.jit(jax.vmap(run))(jnp.asarray(x), jnp.asarray(delays_s / DT)))
    bound = 3.0 / 128.0 * DT**4 * SINUS_D4 + DT**2 * SINUS_D2 / 8  # cubic or linear
    k0 = 20  # past the start-up (held initial sample)
    for b in range(nb):
        tk = t[1:][k0:]
        want = AMP * np.sin(2 * np.pi * (tk[:, None] - delays_s[b]) / PER + phases[b])
        got = out[b, k0:]
        assert np.all(np.abs(got - want) <= bound + 1e-14)
        if delays_s[b] == 0.05 or delays_s[b] == 0.0:
            k = round(delays_s[b] / DT)
            assert np.array_equal(got, x[b, 1 + k0 - k: steps - k])
    # before enough samples, reads hold the initial sample
    assert np.array_equal(out[0, 0], x[0, 0])


def test_jitter_statistics():
    normals = jax.random.normal(jax.random.key(0), (200_000,), dtype=jnp.float64)
    d = np.asarray(jax.jit(jax.vmap(lambda n: delay.jittered_delay(0.05, 0.002, n)))(normals))
    assert abs(d.mean() - 0.05) < 5 * 0.002 / np.sqrt(d.size)
    assert abs(d.std() / 0.002 - 1.0) < 0.01
    # clipped at zero: never negative
    d0 = np.asarray(delay.jittered_delay(0.001, 0.01, normals[:1000]))
    assert d0.min() == 0.0 and np.all(d0 >= 0.0)
    assert float(delay.jittered_delay(0.03, 0.0, 1.7)) == 0.03


@pytest.mark.parametrize(
    ("args", "name"),
    [
        ((-0.01, 0.0, DT, 10), "delay_s"),
        ((float("nan"), 0.0, DT, 10), "delay_s"),
        ((0.01, -0.001, DT, 10), "jitter_s"),
        ((0.01, float("nan"), DT, 10), "jitter_s"),
        ((0.01, 0.0, 0.0, 10), "dt"),
        ((0.01, 0.0, float("nan"), 10), "dt"),
        ((0.01, 0.0, DT, 2), "capacity"),
        ((0.01, 0.0, DT, 4.0), "capacity"),
        ((0.08, 0.0, DT, 10), "delay_s"),  # 10 samples serve up to 7·dt
        ((0.05, 0.01, DT, 10), "jitter_s"),  # 0.05 + 5·0.01 > 0.07
    ],
)
def test_validate_errors(args, name):
    with pytest.raises(ValueError, match=name):
        delay.validate(*args)


def test_validate_ok_and_arrays():
    delay.validate(0.07, 0.0, DT, 10)
    delay.validate(np.array([0.01, 0.05]), np.array([0.001, 0.002]), DT, 10)
    with pytest.raises(ValueError, match="delay_s"):
        delay.validate(np.array([0.01, -0.05]), 0.0, DT, 10)


def test_read_clips_beyond_capacity():
    t = np.arange(N) * DT
    x = sinus(t)
    cap = delay.capacity_for(0.05, DT)
    line = fill(x, cap)
    assert np.array_equal(np.asarray(delay.read(line, 50.0)), x[N - 1 - (cap - 3)])
    assert np.array_equal(np.asarray(delay.read(line, -3.0)), x[N - 1])
