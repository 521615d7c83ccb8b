"""sin and cos evaluated once, as a value XLA does not recompute.

XLA's CPU fusion treats sin and cos as cheap: a sin whose result feeds several fused
loops is recomputed inside each of them. In the truth generator every sin/cos feeds many
(the DCM, the rates, the forces of master and slave), so the compiled program evaluated
each several times (406 sin/cos per IMU step where the program asked for 150, before the
closed form). On CPU :func:`sincos` computes the pair inside a one-trip ``while`` loop
whose trip count XLA cannot see at compile time: a loop's results are materialised, so
each consumer reads the stored values. Elsewhere (GPU: a ``while`` costs a device-to-host
read of its predicate per trip) it is plain ``jnp.sin`` / ``jnp.cos``. The values are those
of ``jnp.sin`` / ``jnp.cos`` either way.

Its derivative is given as a rule (``jax.custom_jvp``: d sin = cos dx, d cos = −sin dx,
with the pair itself from :func:`sincos`), so JAX never differentiates the loop: forward
mode, reverse mode (``jax.grad``, ``jax.vjp``) and their compositions all work.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _sincos_loop(x):
    # i0 is 0 for every x (no float exceeds +inf) but is not a compile-time constant
    i0 = (jnp.ravel(x)[0] > jnp.inf).astype(jnp.int32)
    zero = jnp.zeros_like(x)

    def body(c):
        return c[0] + 1, jnp.sin(x), jnp.cos(x)

    _, s, c = jax.lax.while_loop(lambda c: c[0] < 1, body, (i0, zero, zero))
    return s, c


def _sincos_plain(x):
    return jnp.sin(x), jnp.cos(x)


@jax.custom_jvp
def sincos(x):
    """(sin x, cos x) of an array x (rad), each evaluated once per element."""
    return jax.lax.platform_dependent(x, cpu=_sincos_loop, default=_sincos_plain)


@sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = sincos(x)
    return (s, c), (c * dx, -s * dx)
