"""The filters' Cholesky and triangular solves equal JAX's batched ones bit for bit, under
one and two levels of vmap, in the one-matrix-per-call form of a split host and in the
batched form of one device, and keep their NaN on failure."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.scipy.linalg import cho_solve, solve_triangular

from tacmc.filters import linalg


def _spd(rng, shape, n):
    a = rng.standard_normal((*shape, n, n))
    return a @ np.swapaxes(a, -1, -2) + n * np.eye(n)


@pytest.fixture(params=[True, False], ids=["one_per_call", "batched"])
def split(request, monkeypatch):
    monkeypatch.setattr(linalg, "split_host", lambda: request.param)
    return request.param


def test_batched_equals_jax_bit_for_bit(split):
    rng = np.random.default_rng(0)
    p = jnp.asarray(_spd(rng, (4, 16), 24))
    b = jnp.asarray(rng.standard_normal((4, 16, 24)))
    bm = jnp.asarray(rng.standard_normal((4, 16, 24, 6)))
    twice = lambda f: jax.jit(jax.vmap(jax.vmap(f)))  # noqa: E731
    ref_l = twice(jnp.linalg.cholesky)(p)
    np.testing.assert_array_equal(twice(linalg.cholesky)(p), ref_l)
    np.testing.assert_array_equal(twice(linalg.solve_lower)(ref_l, b),
                                  twice(lambda l, x: solve_triangular(l, x, lower=True))(ref_l, b))
    np.testing.assert_array_equal(twice(linalg.cho_solve)(ref_l, bm),
                                  twice(lambda l, x: cho_solve((l, True), x))(ref_l, bm))
    # one side batched only (a shared factor), and unbatched. JAX's reference is then one
    # solve with many right-hand sides, whose rounding depends on the CPU's BLAS kernel:
    # equal bit for bit on some machines, ≤ 5.6e-17 apart (4e-14 relative) on others
    shared = jax.jit(jax.vmap(linalg.solve_lower, in_axes=(None, 0)))(ref_l[0, 0], b[0])
    np.testing.assert_allclose(
        shared, jax.vmap(lambda x: solve_triangular(ref_l[0, 0], x, lower=True))(b[0]),
        rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(ref_l[0, 0] @ ref_l[0, 0].T, p[0, 0], rtol=1e-12)


def test_a_matrix_that_is_not_positive_definite_gives_nan(split):
    bad = jnp.asarray(np.diag([1.0, -1.0, 2.0]))
    out = jax.jit(jax.vmap(linalg.cholesky))(jnp.stack([bad, jnp.eye(3)]))
    assert not np.isfinite(np.asarray(out[0])).all()
    np.testing.assert_array_equal(out[1], np.eye(3))


def test_derivatives_are_jaxs_in_both_modes(split):
    rng = np.random.default_rng(1)
    p = jnp.asarray(_spd(rng, (3,), 5))
    b = jnp.asarray(rng.standard_normal((3, 5)))

    def ours(p, b):
        return jnp.sum(jax.vmap(lambda q, c: linalg.cho_solve(linalg.cholesky(q), c))(p, b))

    def theirs(p, b):
        return jnp.sum(jax.vmap(lambda q, c: cho_solve((jnp.linalg.cholesky(q), True), c))(p, b))

    for mode in (jax.grad, jax.jacfwd):
        g1 = mode(ours, argnums=(0, 1))(p, b)
        g2 = mode(theirs, argnums=(0, 1))(p, b)
        for a, c in zip(g1, g2, strict=True):
            np.testing.assert_allclose(a, c, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("m", [1, 2, 6, 9])
def test_unrolled_factor_and_solve_are_numpys(m):
    """The elementwise (unrolled) Cholesky factor and solve agree with NumPy's LAPACK ones
    on random symmetric positive-definite matrices, batched and not."""
    rng = np.random.default_rng(m)
    g = rng.standard_normal((5, m, m))
    a = g @ np.swapaxes(g, -1, -2) + 0.1 * np.eye(m)
    b = rng.standard_normal((m, 4))
    want = np.linalg.cholesky(a)
    np.testing.assert_allclose(np.asarray(linalg.cholesky_unrolled(jnp.asarray(a))), want,
                               rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.asarray(linalg.cholesky_unrolled(jnp.asarray(a[0]))),
                               want[0], rtol=1e-10, atol=1e-12)
    x = linalg.cho_solve_unrolled(jnp.asarray(want[0]), jnp.asarray(b))
    np.testing.assert_allclose(np.asarray(x), np.linalg.solve(a[0], b), rtol=1e-9, atol=1e-12)
