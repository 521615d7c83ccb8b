"""Standard normals from a counter: the chain's per-step noise, drawn inside the step.

Each realisation has a 64-bit ``stream`` (drawn once from its key, so it depends only on
the seed and the realisation's index). The normal at counter ``(step, slot)`` of that
stream is a pure function of the three integers:

    x(c) = mix(stream ⊕ mix(c · G + D)),  c = step · S + slot (uint64, wrapping)

with ``mix`` the SplitMix64 finaliser (two xor-shift-multiply rounds), G = 2⁶⁴/φ, D a
constant per kind of counter (IMU steps, filter epochs) and S the slots per step. The two
hashes of slots 2m and 2m + 1 give two uniforms u₁ ∈ (0, 1], u₂ ∈ [0, 1) of 53 bits, and
Box–Muller turns them into the pair

    n_{2m} = √(−2 ln u₁) cos 2πu₂,    n_{2m+1} = √(−2 ln u₁) sin 2πu₂.

Everything is integer arithmetic, a square root and polynomials (:func:`log` below, the
sin/cos of :func:`tacmc.frames.sincos.polynomial_sincos`), all of which XLA's CPU code
vectorises and none of which depends on the neighbouring lanes: a realisation's normals are
the same bits in any batch, block or device, and no key is split or folded in the hot loop.

Quality: SplitMix64's finaliser is a bijection of 64-bit words with full avalanche; the
double hash makes the counters of different streams unrelated (no shared sequence whose
windows could overlap). ``tests/frames/test_normals.py`` checks the moments, the
distribution (Kolmogorov–Smirnov), independence of slots, steps and streams, and the
lane-independence of the bits.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from tacmc.frames.sincos import polynomial_sincos

_G = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
# domains of the counters: the IMU steps' normals and the filter epochs' are disjoint
STEP = np.uint64(0x243F6A8885A308D3)
EPOCH = np.uint64(0x13198A2E03707344)
_TWO_M53 = 2.0 ** -53
_LN2 = math.log(2.0)
# ln m = 2 atanh s, s = (m − 1)/(m + 1), |s| ≤ 3 − 2√2: the odd series to s²¹ (next term
# below 1e-18 relative)
_ATANH = tuple(2.0 / (2 * k + 1) for k in range(11))


def mix(x):
    """SplitMix64's finaliser of uint64 words (a bijection)."""
    x = (x ^ (x >> np.uint64(30))) * _M1
    x = (x ^ (x >> np.uint64(27))) * _M2
    return x ^ (x >> np.uint64(31))


def log(x):
    """Natural logarithm of float64 x > 0 (finite, normal) by exponent extraction and the
    atanh series: arithmetic only, vectorisable; within 2 units in the last place of the C
    library's (tests)."""
    bits = jax.lax.bitcast_convert_type(x, jnp.uint64)
    e = (bits >> np.uint64(52)).astype(jnp.int64) - 1023
    m = jax.lax.bitcast_convert_type((bits & np.uint64(0x000FFFFFFFFFFFFF))
                                     | np.uint64(0x3FF0000000000000), jnp.float64)  # [1, 2)
    big = m > math.sqrt(2.0)
    m = jnp.where(big, 0.5 * m, m)
    e = jnp.where(big, e + 1, e)
    s = (m - 1.0) / (m + 1.0)
    z = s * s
    acc = jnp.full_like(z, _ATANH[-1])
    for c in _ATANH[-2::-1]:
        acc = acc * z + c
    return e.astype(jnp.float64) * _LN2 + s * acc


def domain(kind, group: int):
    """The domain constant of group ``group`` (int ≥ 0) of a kind of counter (:data:`STEP`,
    :data:`EPOCH`): each group of normals is its own family, so that drawing one group or
    not never changes another's values."""
    x = (int(kind) + (group + 1) * int(_G)) % 2**64
    x = ((x ^ (x >> 30)) * int(_M1)) % 2**64
    x = ((x ^ (x >> 27)) * int(_M2)) % 2**64
    return np.uint64(x ^ (x >> 31))


def stream(key):
    """A realisation's 64-bit stream from its key (one draw of ``jax.random.bits``)."""
    return jax.random.bits(key, (), jnp.uint64)


def draw(stream_id, counter, n: int, domain=STEP):
    """``n`` standard normals (a tuple of arrays of ``stream_id``'s shape) at ``counter``
    (int, one per step or epoch; slots 0 … n − 1 of it). An odd ``n`` draws one pair more
    and drops its sine."""
    pairs = (n + 1) // 2
    base = counter.astype(jnp.uint64) * np.uint64(2 * pairs)
    out = []
    for m in range(pairs):
        h1 = mix(stream_id ^ mix((base + np.uint64(2 * m)) * _G + domain))
        h2 = mix(stream_id ^ mix((base + np.uint64(2 * m + 1)) * _G + domain))
        u1 = ((h1 >> np.uint64(11)).astype(jnp.float64) + 1.0) * _TWO_M53  # (0, 1]
        u2 = (h2 >> np.uint64(11)).astype(jnp.float64) * _TWO_M53  # [0, 1)
        r = jnp.sqrt(-2.0 * log(u1))
        s, c = polynomial_sincos((2.0 * math.pi) * u2)
        out += [r * c, r * s]
    return tuple(out[:n])
