"""Cholesky factor and triangular solves of the filters, one matrix per LAPACK call.

``jnp.linalg.cholesky`` and ``jax.scipy.linalg.solve_triangular`` on a batch (every
realisation of a vmapped filter) call LAPACK once for the batch; jaxlib 0.10 then splits the
batch over XLA's intra-op thread pool and waits for the parts (``jax::ParallelBatchMap``).
On a host split into as many devices as the pool has threads (tacmc's default, one device
per core) every thread of the pool can be such a waiting call: the run deadlocks, at 0 % CPU
(seen with 24 states and 128 realisations per device: both pool threads inside
``lapack_dpotrf_ffi`` → ``ParallelBatchMap`` → ``BlockingCounter::Wait``; docs/speed.md).

These functions are those of JAX, each with a batching rule that maps the unbatched call
over the batch (``jax.lax.map``): LAPACK sees one matrix per call, factorises it on the
calling thread and never waits on the pool. The values are the same LAPACK routine's on
the same matrix, bit for bit (tests/filters/test_linalg.py).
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


@custom_vmap
def cholesky(a):
    """Lower Cholesky factor of a symmetric positive-definite a (n, n); NaN where it fails,
    as ``jnp.linalg.cholesky``."""
    return jnp.linalg.cholesky(a)


@cholesky.def_vmap
def _cholesky_vmap(axis_size, in_batched, a):
    return jax.lax.map(cholesky, a), True


@custom_vmap
def solve_lower(l, b):
    """x with L x = b, L (n, n) lower triangular, b (n,) or (n, k)."""
    return _solve_triangular(l, b, lower=True)


@solve_lower.def_vmap
def _solve_lower_vmap(axis_size, in_batched, l, b):
    l, b = _moved((l, b), in_batched, axis_size)
    return jax.lax.map(lambda lb: solve_lower(*lb), (l, b)), True


def cho_solve(l, b):
    """x with (L Lᵀ) x = b from the lower factor L, b (n,) or (n, k)."""
    return solve_lower_t(l, solve_lower(l, b))


@custom_vmap
def solve_lower_t(l, b):
    """x with Lᵀ x = b, L (n, n) lower triangular."""
    return _solve_triangular(l, b, lower=True, trans="T")


@solve_lower_t.def_vmap
def _solve_lower_t_vmap(axis_size, in_batched, l, b):
    l, b = _moved((l, b), in_batched, axis_size)
    return jax.lax.map(lambda lb: solve_lower_t(*lb), (l, b)), True
