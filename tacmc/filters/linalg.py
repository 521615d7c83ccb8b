"""Cholesky factor and triangular solves of the filters, one matrix per LAPACK call.

``jnp.linalg.cholesky`` and ``jax.scipy.linalg.solve_triangular`` on a batch (every
realisation of a vmapped filter) call LAPACK once for the batch; jaxlib 0.10 then splits the
batch over XLA's intra-op thread pool and waits for the parts (``jax::ParallelBatchMap``).
On a host split into as many devices as the pool has threads (tacmc's default, one device
per core) every thread of the pool can be such a waiting call: the run deadlocks, at 0 % CPU
(seen with 24 states and 128 realisations per device: both pool threads inside
``lapack_dpotrf_ffi`` → ``ParallelBatchMap`` → ``BlockingCounter::Wait``; docs/speed.md).

These functions are those of JAX, each with a batching rule that, on a split host, maps
the unbatched call over the batch (``jax.lax.map``): LAPACK sees one matrix per call,
factorises it on the calling thread and never waits on the pool. With one device the
batched call is kept. The values are the same LAPACK routine's on the same matrix, bit for
bit (tests/filters/test_linalg.py). Differentiated (the covariance
analysis's gradients), each takes JAX's own derivative rule (``jax.custom_jvp``), so forward
and reverse mode work as with the library functions.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.custom_batching import custom_vmap
from jax.scipy.linalg import solve_triangular as _solve_triangular


def _moved(args, batched, axis_size):
    """Every argument with a leading batch axis (broadcast where it has none)."""
    return tuple(a if b else jnp.broadcast_to(a, (axis_size, *jnp.shape(a)))
                 for a, b in zip(args, batched, strict=True))


def split_host() -> bool:
    """Several CPU devices in this process (tacmc's one device per core): the case in which
    the pool's threads can all be waiting in a batched LAPACK call. With one device its
    program holds one pool thread, the batch's parts run on the others, and the batched
    call is kept (it is what the results were computed with before)."""
    return jax.default_backend() == "cpu" and jax.local_device_count() > 1


def _one_per_call(plain):
    """``plain`` with a batching rule that maps the unbatched call over the batch, and
    ``plain``'s own derivative."""

    @custom_vmap
    def mapped(*args):
        return plain(*args)

    @mapped.def_vmap
    def _rule(axis_size, in_batched, *args):
        if not split_host():  # JAX's own batching: a batched call, as without this rule
            axes = tuple(0 if b else None for b in in_batched)
            return jax.vmap(plain, in_axes=axes)(*args), True
        return jax.lax.map(lambda a: mapped(*a), _moved(args, in_batched, axis_size)), True

    @jax.custom_jvp
    def f(*args):
        return mapped(*args)

    @f.defjvp
    def _jvp(primals, tangents):
        return jax.jvp(plain, primals, tangents)

    return f


cholesky = _one_per_call(jnp.linalg.cholesky)
cholesky.__doc__ = """Lower Cholesky factor of a symmetric positive-definite a (n, n); NaN
where it fails, as ``jnp.linalg.cholesky``."""

solve_lower = _one_per_call(lambda l, b: _solve_triangular(l, b, lower=True))
solve_lower.__doc__ = """x with L x = b, L (n, n) lower triangular, b (n,) or (n, k)."""

solve_lower_t = _one_per_call(lambda l, b: _solve_triangular(l, b, lower=True, trans="T"))
solve_lower_t.__doc__ = """x with Lᵀ x = b, L (n, n) lower triangular."""


def cho_solve(l, b):
    """x with (L Lᵀ) x = b from the lower factor L, b (n,) or (n, k)."""
    return solve_lower_t(l, solve_lower(l, b))


def cholesky_unrolled(a):
    """Lower Cholesky factor of a symmetric positive-definite a (…, m, m) in elementwise JAX
    operations, unrolled over the static m (for small m: the NN-aided KF's innovation
    covariance). No LAPACK call, so none that splits a batch over the intra-op pool: the
    training's gradient, vmapped over realisations × epochs inside one program, deadlocks the
    pool with the batched LAPACK call even on one device (both threads of a 2-core host
    waiting in ``ParallelBatchMap``). Equal to :func:`cholesky` to round-off."""
    m = a.shape[-1]
    el = [[None] * m for _ in range(m)]
    for j in range(m):
        d = a[..., j, j] - sum(el[j][k] ** 2 for k in range(j))
        el[j][j] = jnp.sqrt(d)
        for i in range(j + 1, m):
            el[i][j] = (a[..., i, j] - sum(el[i][k] * el[j][k] for k in range(j))) / el[j][j]
    zero = jnp.zeros_like(a[..., 0, 0])
    return jnp.stack([jnp.stack([el[i][j] if j <= i else zero for j in range(m)], axis=-1)
                      for i in range(m)], axis=-2)


def solve_lower_unrolled(l, b):
    """x with L x = b, L (m, m) lower triangular, b (m,) or (m, k): forward substitution
    unrolled over m, elementwise (no LAPACK)."""
    m = l.shape[-1]
    y = []
    for i in range(m):
        y.append((b[i] - sum(l[i, k] * y[k] for k in range(i))) / l[i, i])
    return jnp.stack(y)


def cho_solve_unrolled(l, b):
    """x with (L Lᵀ) x = b, L (m, m) from :func:`cholesky_unrolled`, b (m,) or (m, k):
    forward and back substitution unrolled over m, elementwise (no LAPACK)."""
    m = l.shape[-1]
    y = solve_lower_unrolled(l, b)
    x = [None] * m
    for i in reversed(range(m)):
        x[i] = (y[i] - sum(l[k, i] * x[k] for k in range(i + 1, m))) / l[i, i]
    return jnp.stack(x)
