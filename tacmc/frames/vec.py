"""3-vectors, 3 × 3 matrices and quaternions as NamedTuples of their components.

The chain's hot loop (one IMU step: truth, sensors, strapdowns) is written on these. Each
component is an array of any shape: a scalar for one realisation, or an (N,) array over
realisations. Every operation is elementwise on the components, so a step written with
them never builds a (…, 3) or (…, 3, 3) array: batched (``jax.vmap`` over realisations, or
called on (N,) arrays directly) each component is one contiguous array over realisations,
the layout XLA's CPU code vectorises (docs/speed.md, "Layout").

* :class:`V3` ``(x, y, z)``: ``+``, ``-``, unary ``-``, ``*`` and ``/`` by a scalar (or a
  component-shaped array); :func:`dot`, :func:`cross`.
* :class:`M3` the nine entries row by row, ``m[i][j]`` = ``M3.e(i, j)``: :func:`mv` (M v),
  :func:`mtv` (Mᵀ v), :func:`mm` (A B), :func:`mt` (Mᵀ).
* :class:`Q4` ``(w, x, y, z)``: a Hamilton quaternion, scalar first (docs/conventions.md):
  :func:`qmul`, :func:`qnormalize`, :func:`q_to_dcm`, :func:`rotvec_to_quat`.

``V3.of(a)`` / ``M3.of(a)`` / ``Q4.of(a)`` take a (…, 3), (…, 3, 3) or (…, 4) array apart
(the component axes moved to the front first, so that each component is one contiguous
array);
``.arr()`` stacks the components back (last axes). Units and frames are the caller's.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from tacmc.frames.sincos import sincos_inline


class V3(NamedTuple):
    """A 3-vector as its components (each an array of the same shape)."""

    x: Array
    y: Array
    z: Array

    def __add__(self, o):
        return V3(self.x + o.x, self.y + o.y, self.z + o.z)

    def __sub__(self, o):
        return V3(self.x - o.x, self.y - o.y, self.z - o.z)

    def __neg__(self):
        return V3(-self.x, -self.y, -self.z)

    def __mul__(self, s):
        return V3(self.x * s, self.y * s, self.z * s)

    __rmul__ = __mul__

    def __truediv__(self, s):
        return V3(self.x / s, self.y / s, self.z / s)

    @staticmethod
    def of(a) -> V3:
        """The components of a (…, 3) array."""
        a = jnp.moveaxis(jnp.asarray(a), -1, 0)
        return V3(a[0], a[1], a[2])

    def arr(self) -> Array:
        """The (…, 3) array."""
        return jnp.stack([self.x, self.y, self.z], axis=-1)


class M3(NamedTuple):
    """A 3 × 3 matrix as its nine entries, row by row (``m01`` = row 0, column 1)."""

    m00: Array
    m01: Array
    m02: Array
    m10: Array
    m11: Array
    m12: Array
    m20: Array
    m21: Array
    m22: Array

    def e(self, i: int, j: int) -> Array:
        """Entry (i, j)."""
        return self[3 * i + j]

    def row(self, i: int) -> V3:
        return V3(self[3 * i], self[3 * i + 1], self[3 * i + 2])

    def col(self, j: int) -> V3:
        return V3(self[j], self[3 + j], self[6 + j])

    @staticmethod
    def of(a) -> M3:
        """The entries of a (…, 3, 3) array."""
        a = jnp.moveaxis(jnp.asarray(a), (-2, -1), (0, 1))
        return M3(*(a[i, j] for i in range(3) for j in range(3)))

    @staticmethod
    def rows(r0: V3, r1: V3, r2: V3) -> M3:
        return M3(*r0, *r1, *r2)

    def arr(self) -> Array:
        """The (…, 3, 3) array."""
        return jnp.stack([jnp.stack(list(self[3 * i:3 * i + 3]), axis=-1) for i in range(3)],
                         axis=-2)


class Q4(NamedTuple):
    """A quaternion, scalar first."""

    w: Array
    x: Array
    y: Array
    z: Array

    @property
    def vec(self) -> V3:
        return V3(self.x, self.y, self.z)

    @staticmethod
    def of(a) -> Q4:
        a = jnp.moveaxis(jnp.asarray(a), -1, 0)
        return Q4(a[0], a[1], a[2], a[3])

    def arr(self) -> Array:
        return jnp.stack([self.w, self.x, self.y, self.z], axis=-1)


def dot(a: V3, b: V3):
    return a.x * b.x + a.y * b.y + a.z * b.z


def cross(a: V3, b: V3) -> V3:
    return V3(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x)


def mv(m: M3, v: V3) -> V3:
    """M v."""
    return V3(m.m00 * v.x + m.m01 * v.y + m.m02 * v.z,
              m.m10 * v.x + m.m11 * v.y + m.m12 * v.z,
              m.m20 * v.x + m.m21 * v.y + m.m22 * v.z)


def mtv(m: M3, v: V3) -> V3:
    """Mᵀ v."""
    return V3(m.m00 * v.x + m.m10 * v.y + m.m20 * v.z,
              m.m01 * v.x + m.m11 * v.y + m.m21 * v.z,
              m.m02 * v.x + m.m12 * v.y + m.m22 * v.z)


def mt(m: M3) -> M3:
    """Mᵀ."""
    return M3(m.m00, m.m10, m.m20, m.m01, m.m11, m.m21, m.m02, m.m12, m.m22)


def mm(a: M3, b: M3) -> M3:
    """A B."""
    return M3(*(a[3 * i] * b[j] + a[3 * i + 1] * b[3 + j] + a[3 * i + 2] * b[6 + j]
                for i in range(3) for j in range(3)))


def identity_plus(a, k: M3, b, k2: M3) -> M3:
    """I + a K + b K₂ (a, b scalars or component-shaped arrays)."""
    one = (0, 4, 8)
    return M3(*((1.0 if i in one else 0.0) + a * k[i] + b * k2[i] for i in range(9)))


def skew(v: V3) -> M3:
    """[v×]."""
    o = jnp.zeros_like(v.x)
    return M3(o, -v.z, v.y, v.z, o, -v.x, -v.y, v.x, o)


def exp_so3(phi: V3) -> M3:
    """exp([φ×]) by Rodrigues' formula with its series below |φ|² = 1e-8 (rad); the sin and
    cos are the vectorisable polynomial pair."""
    t2 = dot(phi, phi)
    small = t2 < 1e-8
    t2s = jnp.where(small, 1.0, t2)
    t = jnp.sqrt(t2s)
    s, c = sincos_inline(t)
    a = jnp.where(small, 1.0 - t2 / 6.0 + t2 * t2 / 120.0, s / t)
    b = jnp.where(small, 0.5 - t2 / 24.0 + t2 * t2 / 720.0, (1.0 - c) / t2s)
    k = skew(phi)
    return identity_plus(a, k, b, mm(k, k))


def right_jacobian(phi: V3) -> M3:
    """J_r(φ): body rate ω = J_r(φ) φ̇ of exp([φ×]) (series below |φ|² = 1e-6)."""
    t2 = dot(phi, phi)
    small = t2 < 1e-6
    t2s = jnp.where(small, 1.0, t2)
    t = jnp.sqrt(t2s)
    s, c = sincos_inline(t)
    a = jnp.where(small, 0.5 - t2 / 24.0, (1.0 - c) / t2s)
    b = jnp.where(small, 1.0 / 6.0 - t2 / 120.0, (t - s) / (t2s * t))
    k = skew(phi)
    return identity_plus(-a, k, b, mm(k, k))


def euler_sincos_to_dcm(s: V3, c: V3) -> M3:
    """C_b^n = R_z(ψ) R_x(θ) R_y(γ) from the sin and cos of the Euler angles
    [pitch θ, roll γ, yaw ψ] (docs/conventions.md)."""
    sp, sr, sy = s
    cp, cr, cy = c
    return M3(cy * cr - sy * sp * sr, -sy * cp, cy * sr + sy * sp * cr,
              sy * cr + cy * sp * sr, cy * cp, sy * sr - cy * sp * cr,
              -cp * sr, sp, cp * cr)


def qmul(p: Q4, q: Q4) -> Q4:
    """Hamilton product p ⊗ q."""
    return Q4(p.w * q.w - p.x * q.x - p.y * q.y - p.z * q.z,
              p.w * q.x + p.x * q.w + p.y * q.z - p.z * q.y,
              p.w * q.y - p.x * q.z + p.y * q.w + p.z * q.x,
              p.w * q.z + p.x * q.y - p.y * q.x + p.z * q.w)


def qnormalize(q: Q4) -> Q4:
    n = jnp.sqrt(q.w * q.w + q.x * q.x + q.y * q.y + q.z * q.z)
    return Q4(q.w / n, q.x / n, q.y / n, q.z / n)


def rotvec_to_quat(phi: V3) -> Q4:
    """[cos(|φ|/2), sin(|φ|/2) φ/|φ|] with its series below |φ|² = 1e-8 (rad)."""
    t2 = dot(phi, phi)
    small = t2 < 1e-8
    t = jnp.sqrt(jnp.where(small, 1.0, t2))
    s, c = sincos_inline(0.5 * t)
    half_sinc = jnp.where(small, 0.5 - t2 / 48.0, s / t)
    w = jnp.where(small, 1.0 - t2 / 8.0 + t2 * t2 / 384.0, c)
    return Q4(w, half_sinc * phi.x, half_sinc * phi.y, half_sinc * phi.z)


def q_to_dcm(q: Q4) -> M3:
    """C_b^n of q_b^n."""
    q0, q1, q2, q3 = q
    return M3(q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3, 2 * (q1 * q2 - q0 * q3),
              2 * (q1 * q3 + q0 * q2),
              2 * (q1 * q2 + q0 * q3), q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3,
              2 * (q2 * q3 - q0 * q1),
              2 * (q1 * q3 - q0 * q2), 2 * (q2 * q3 + q0 * q1),
              q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3)
