"""Rotation primitives: skew, DCM, Euler angles, scalar-first quaternions, SO(3) exp/log.

Conventions (docs/conventions.md, pinned by tests/frames/test_conventions.py):

* ``C_a^b`` (written ``C_ab`` in code as ``c_a_b``) maps a vector's coordinates in frame a to
  frame b: ``v^b = C_a^b v^a``.
* Euler angles ``[pitch θ, roll γ, yaw ψ]`` (rad), order yaw–pitch–roll:
  ``C_b^n = R_z(ψ) R_x(θ) R_y(γ)`` with n = ENU and b = right–forward–up. ψ is positive
  counter-clockwise about up (heading = −ψ measured clockwise from north).
* Quaternions are Hamilton, scalar first ``[q0, q1, q2, q3]``; ``q_b^n`` rotates body
  coordinates into n: ``v^n = q ⊗ v^b ⊗ q*``.
* ``exp_so3(φ)`` is the rotation matrix of rotation vector φ (rad): ``R = exp([φ×])``.

All functions are pure, float64-ready, on arrays whose last axes are the vector's (3,),
the matrix's (3, 3) or the quaternion's (4,); the formulas are those of
:mod:`tacmc.frames.vec`, on components (one implementation of each), with the vectorisable
sin/cos of :mod:`tacmc.frames.sincos`.
"""

from __future__ import annotations

import jax.numpy as jnp

from tacmc.frames import vec
from tacmc.frames.sincos import sincos_inline
from tacmc.frames.vec import Q4, V3


def skew(v):
    """[v×]: the 3×3 matrix with skew(v) @ u == cross(v, u)."""
    return vec.skew(V3.of(v)).arr()


def mv3(c, x):
    """c @ x for a 3×3 c and a 3-vector x, written out: elementwise, so under vmap it
    fuses with its neighbours instead of running as a batched dot (faster on CPU for 3×3)."""
    return jnp.stack([c[i, 0] * x[0] + c[i, 1] * x[1] + c[i, 2] * x[2] for i in range(3)])


def mtv3(c, x):
    """cᵀ @ x for a 3×3 c, written out (see :func:`mv3`)."""
    return jnp.stack([c[0, i] * x[0] + c[1, i] * x[1] + c[2, i] * x[2] for i in range(3)])


def mm3(a, b):
    """a @ b for 3×3 a, b, written out (see :func:`mv3`)."""
    return jnp.stack([jnp.stack([a[i, 0] * b[0, j] + a[i, 1] * b[1, j] + a[i, 2] * b[2, j]
                                 for j in range(3)]) for i in range(3)])


def rot_x(a):
    c, s = jnp.cos(a), jnp.sin(a)
    o, i = jnp.zeros_like(a), jnp.ones_like(a)
    return jnp.stack([jnp.stack([i, o, o]), jnp.stack([o, c, -s]), jnp.stack([o, s, c])])


def rot_y(a):
    c, s = jnp.cos(a), jnp.sin(a)
    o, i = jnp.zeros_like(a), jnp.ones_like(a)
    return jnp.stack([jnp.stack([c, o, s]), jnp.stack([o, i, o]), jnp.stack([-s, o, c])])


def rot_z(a):
    c, s = jnp.cos(a), jnp.sin(a)
    o, i = jnp.zeros_like(a), jnp.ones_like(a)
    return jnp.stack([jnp.stack([c, -s, o]), jnp.stack([s, c, o]), jnp.stack([o, o, i])])


def euler_to_dcm(att):
    """C_b^n from att = [pitch θ, roll γ, yaw ψ] (rad): R_z(ψ) R_x(θ) R_y(γ).

    Written out entry by entry: under vmap this is ~5× faster on CPU than the product of
    the three stacked rotation matrices (tests/frames/test_conventions.py checks it is the same).
    """
    return euler_sincos_to_dcm(*sincos_inline(att))


def euler_sincos_to_dcm(s, c):
    """:func:`euler_to_dcm` from s = sin(att), c = cos(att) (each (3,), [pitch, roll, yaw]),
    for callers that already have them."""
    return vec.euler_sincos_to_dcm(V3.of(s), V3.of(c)).arr()


def dcm_to_euler(c_b_n):
    """Inverse of :func:`euler_to_dcm`; pitch in [−π/2, π/2], roll and yaw in (−π, π]."""
    pitch = jnp.arcsin(jnp.clip(c_b_n[2, 1], -1.0, 1.0))
    roll = jnp.arctan2(-c_b_n[2, 0], c_b_n[2, 2])
    yaw = jnp.arctan2(-c_b_n[0, 1], c_b_n[1, 1])
    return jnp.stack([pitch, roll, yaw])


def exp_so3(phi):
    """exp([φ×]) by Rodrigues' formula, with a series near φ = 0 (accurate to 1e-16)."""
    return vec.exp_so3(V3.of(phi)).arr()


def log_so3(r):
    """Rotation vector φ of rotation matrix r (|φ| < π), inverse of :func:`exp_so3`."""
    w = 0.5 * jnp.stack([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    s = jnp.sqrt(w @ w)
    c = 0.5 * (jnp.trace(r) - 1.0)
    t = jnp.arctan2(s, c)
    small = s < 1e-8
    scale = jnp.where(small, 1.0 + s * s / 6.0, t / jnp.where(small, 1.0, s))
    return scale * w


def right_jacobian(phi):
    """J_r(φ): body angular rate ω = J_r(φ) φ̇ of R(t) = exp([φ(t)×]) (Rᵀ Ṙ = [ω×])."""
    return vec.right_jacobian(V3.of(phi)).arr()


def quat_mul(p, q):
    """Hamilton product p ⊗ q, scalar first."""
    return vec.qmul(Q4.of(p), Q4.of(q)).arr()


def quat_conj(q):
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


def quat_normalize(q):
    return q / jnp.sqrt(q @ q)


def rotvec_to_quat(phi):
    """Quaternion of rotation vector φ: [cos(|φ|/2), sin(|φ|/2) φ/|φ|]."""
    return vec.rotvec_to_quat(V3.of(phi)).arr()


def quat_to_dcm(q):
    """C_b^n of q_b^n."""
    return vec.q_to_dcm(Q4.of(q)).arr()


def dcm_to_quat(c):
    """q_b^n of C_b^n (Shepperd's method, branch on the largest diagonal term), q0 ≥ 0."""
    tr = jnp.trace(c)
    d = jnp.stack([tr, c[0, 0], c[1, 1], c[2, 2]])
    i = jnp.argmax(d)
    q_a = jnp.stack([1 + tr, c[2, 1] - c[1, 2], c[0, 2] - c[2, 0], c[1, 0] - c[0, 1]])
    q_b = jnp.stack([c[2, 1] - c[1, 2], 1 + 2 * c[0, 0] - tr, c[0, 1] + c[1, 0],
                     c[0, 2] + c[2, 0]])
    q_c = jnp.stack([c[0, 2] - c[2, 0], c[0, 1] + c[1, 0], 1 + 2 * c[1, 1] - tr,
                     c[1, 2] + c[2, 1]])
    q_d = jnp.stack([c[1, 0] - c[0, 1], c[0, 2] + c[2, 0], c[1, 2] + c[2, 1],
                     1 + 2 * c[2, 2] - tr])
    q = jnp.stack([q_a, q_b, q_c, q_d])[i]
    q = q / jnp.sqrt(q @ q)
    return jnp.where(q[0] < 0, -q, q)


def attitude_error(c_est, c_true):
    """φ-angle of an estimated C_b^n against truth: C_est = (I − [φ×]) C_true, φ in n (rad).

    Exactly: φ = −log(C_est C_trueᵀ); small-angle equal to the textbook φ definition.
    """
    return -log_so3(c_est @ c_true.T)
