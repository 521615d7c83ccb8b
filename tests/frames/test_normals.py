"""The counter normals (tacmc.frames.normals) against independent references: NumPy's log,
a NumPy SplitMix64, the normal distribution, and the chain's batch independence."""

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats

from tacmc.frames import normals


def _np_mix(x):
    x = np.asarray(x, dtype=np.uint64)
    with np.errstate(over="ignore"):
        x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def _streams(n, seed=0):
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(seed), i))(jnp.arange(n))
    return jax.vmap(normals.stream)(keys)


def test_log_within_two_ulps_of_numpy():
    x = np.concatenate([np.exp(np.linspace(-745.0, 709.0, 200001)),
                        2.0 ** -53 * np.arange(1, 5000),
                        1.0 - 2.0 ** -53 * np.arange(5000), [1.0, 2.0, 0.5, np.sqrt(2.0)]])
    x = x[(x > 2.3e-308) & np.isfinite(x)]
    got = np.asarray(jax.jit(normals.log)(x))
    ref = np.log(x)
    ulps = np.abs(got - ref) / np.spacing(np.maximum(np.abs(ref), 1e-300))
    assert np.max(ulps[ref != 0]) <= 2.0
    assert np.all(np.abs(got[ref == 0]) < 1e-300)


def test_mix_is_splitmix64():
    x = np.random.default_rng(1).integers(0, 2**63, 1000, dtype=np.uint64)
    x = x * np.uint64(2) + np.uint64(1)
    got = np.asarray(jax.jit(normals.mix)(jnp.asarray(x)))
    assert np.array_equal(got, _np_mix(x))


def test_standard_normal_moments_and_distribution():
    s = _streams(2048)
    z = np.asarray(jax.jit(jax.vmap(lambda s_: jnp.stack(
        [jnp.stack(normals.draw(s_, jnp.int64(k), 12)) for k in range(40)])))(s)).ravel()
    n = z.size  # ≈ 1e6
    assert abs(z.mean()) < 5.0 / np.sqrt(n)
    assert abs(z.var() - 1.0) < 5.0 * np.sqrt(2.0 / n)
    assert abs(stats.skew(z)) < 5.0 * np.sqrt(6.0 / n)
    assert abs(stats.kurtosis(z)) < 5.0 * np.sqrt(24.0 / n)
    assert stats.kstest(z, "norm").pvalue > 1e-3
    # tails: the fraction beyond 4σ as the normal's
    p4 = 2 * stats.norm.sf(4.0)
    assert abs(np.mean(np.abs(z) > 4.0) - p4) < 5.0 * np.sqrt(p4 / n)


def test_slots_steps_streams_and_domains_uncorrelated():
    s = _streams(20000, seed=3)

    def f(s_):
        a = normals.draw(s_, jnp.int64(5), 4)
        b = normals.draw(s_, jnp.int64(6), 4)
        c = normals.draw(s_, jnp.int64(5), 4, normals.domain(normals.STEP, 1))
        d = normals.draw(s_, jnp.int64(5), 4, normals.EPOCH)
        return jnp.stack([*a, *b, *c, *d])

    z = np.asarray(jax.jit(jax.vmap(f))(s))
    r = np.corrcoef(z.T)
    off = r[~np.eye(r.shape[0], dtype=bool)]
    assert np.max(np.abs(off)) < 5.0 / np.sqrt(z.shape[0])
    # neighbouring streams (realisations i, i + 1) too
    assert abs(np.corrcoef(z[:-1, 0], z[1:, 0])[0, 1]) < 5.0 / np.sqrt(z.shape[0])


def test_bits_do_not_depend_on_the_batch():
    s = _streams(1000, seed=7)
    f = jax.jit(jax.vmap(lambda s_, k: jnp.stack(normals.draw(s_, k, 7)), in_axes=(0, None)))
    many = np.asarray(f(s, jnp.int64(123456)))
    for i in (0, 1, 17, 999):
        alone = np.asarray(f(s[i:i + 1], jnp.int64(123456)))
        assert np.array_equal(alone[0], many[i])


def test_first_pair_is_box_muller_of_the_hashes():
    # an independent NumPy evaluation of the documented formula
    s = np.asarray(_streams(64, seed=2))
    k = 9
    got = np.asarray(jax.jit(jax.vmap(lambda s_: jnp.stack(normals.draw(s_, jnp.int64(k), 2))))(
        jnp.asarray(s)))
    g = np.uint64(0x9E3779B97F4A7C15)
    with np.errstate(over="ignore"):
        c1 = (np.uint64(k * 2) + np.uint64(0)) * g + normals.STEP
        c2 = (np.uint64(k * 2) + np.uint64(1)) * g + normals.STEP
    h1, h2 = _np_mix(s ^ _np_mix(c1)), _np_mix(s ^ _np_mix(c2))
    u1 = ((h1 >> np.uint64(11)).astype(np.float64) + 1.0) * 2.0 ** -53
    u2 = (h2 >> np.uint64(11)).astype(np.float64) * 2.0 ** -53
    r = np.sqrt(-2.0 * np.log(u1))
    ref = np.stack([r * np.cos(2 * np.pi * u2), r * np.sin(2 * np.pi * u2)], axis=1)
    np.testing.assert_allclose(got, ref, rtol=1e-14, atol=1e-15)
