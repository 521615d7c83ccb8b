"""sin and cos evaluated once, as a value XLA does not recompute, and without the C library.

XLA's CPU fusion treats sin and cos as cheap: a sin whose result feeds several fused
loops is recomputed inside each of them. In the truth generator every sin/cos feeds many
(the DCM, the rates, the forces of master and slave), so the compiled program evaluated
each several times (406 sin/cos per IMU step where the program asked for 150, before the
closed form). On CPU :func:`sincos` computes the pair inside a one-trip ``while`` loop
whose trip count XLA cannot see at compile time: a loop's results are materialised, so
each consumer reads the stored values. Elsewhere (GPU: a ``while`` costs a device-to-host
read of its predicate per trip) it is computed in place.

The pair itself is :func:`polynomial_sincos`: XLA's CPU code calls the C library's float64
``sin`` and ``cos`` one element at a time (≈ 14 % of a steady B1 run's samples went to
them); reduction to ±π/4 and two polynomials are arithmetic that it vectorises. Values are
within 2 units in the last place of the C library's (tests/truth/test_truth_closed_form.py).

Its derivative is given as a rule (``jax.custom_jvp``: d sin = cos dx, d cos = −sin dx,
with the pair itself from :func:`sincos`), so JAX never differentiates the loop: forward
mode, reverse mode (``jax.grad``, ``jax.vjp``) and their compositions all work.
"""

from __future__ import annotations

import math
from decimal import Decimal

import jax
import jax.numpy as jnp
import numpy as np

# π/2 in three parts of 33, 32 and 53 significant bits: k·C1 and k·C2 are exact for
# |k| < 2²⁰, so the reduced argument r = x − k·π/2 is accurate to an ulp of r for
# |x| < 2²⁰·π/2 ≈ 1.6e6 rad (a sway phase reaches that after days); beyond, k·C1 rounds
_PIO2 = Decimal("1.570796326794896619231321691639751442098584699687552910487")
_C1 = float(round(_PIO2 * 2**32) / Decimal(2**32))
_C2 = float(round((_PIO2 - Decimal(_C1)) * 2**65) / Decimal(2**65))
_C3 = float(_PIO2 - Decimal(_C1) - Decimal(_C2))
# Taylor coefficients ±1/n!: on |r| ≤ π/4 the first term left out is below 1e-19
_SIN = tuple((-1.0) ** j / math.factorial(2 * j + 1) for j in range(1, 9))  # r³ … r¹⁷
_COS = tuple((-1.0) ** j / math.factorial(2 * j) for j in range(2, 10))  # r⁴ … r¹⁸


def _horner(z, coefs):
    acc = jnp.full_like(z, coefs[-1])
    for c in coefs[-2::-1]:
        acc = acc * z + c
    return acc


def polynomial_sincos(x):
    """(sin x, cos x) by reduction to |r| ≤ π/4 and polynomials: arithmetic and selects
    only, which XLA's CPU code vectorises (glibc's sin and cos are called one element at a
    time). x in rad; within 2 units in the last place of the C library's sin and cos
    (tested for |x| ≤ 1.5e6 rad: tests/truth/test_truth_closed_form.py)."""
    k = jnp.round(x * (2.0 / np.pi))
    r = ((x - k * _C1) - k * _C2) - k * _C3
    z = r * r
    sr = r + (r * z) * _horner(z, _SIN)
    cr = (1.0 - 0.5 * z) + (z * z) * _horner(z, _COS)
    q = jnp.mod(k, 4.0)
    s = jnp.where(q == 0.0, sr, jnp.where(q == 1.0, cr, jnp.where(q == 2.0, -sr, -cr)))
    c = jnp.where(q == 0.0, cr, jnp.where(q == 1.0, -sr, jnp.where(q == 2.0, -cr, sr)))
    return s, c


def _sincos_loop(x):
    # i0 is 0 for every x (no float exceeds +inf) but is not a compile-time constant
    i0 = (jnp.ravel(x)[0] > jnp.inf).astype(jnp.int32)
    zero = jnp.zeros_like(x)

    def body(c):
        return (c[0] + 1, *polynomial_sincos(x))

    _, s, c = jax.lax.while_loop(lambda c: c[0] < 1, body, (i0, zero, zero))
    return s, c


@jax.custom_jvp
def sincos(x):
    """(sin x, cos x) of an array x (rad), each evaluated once per element."""
    return jax.lax.platform_dependent(x, cpu=_sincos_loop, default=polynomial_sincos)


@sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = sincos(x)
    return (s, c), (c * dx, -s * dx)


@jax.custom_jvp
def sincos_inline(x):
    """(sin x, cos x) of an array x (rad) by :func:`polynomial_sincos`, computed where it is
    used (no loop: the component-wise IMU step calls it per scalar), with the derivative
    rule of :func:`sincos` so that JAX differentiates the pair, not its polynomials and
    quadrant selects."""
    return polynomial_sincos(x)


@sincos_inline.defjvp
def _sincos_inline_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = sincos_inline(x)
    return (s, c), (c * dx, -s * dx)
