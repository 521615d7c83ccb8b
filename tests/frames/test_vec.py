"""Component vectors, matrices and quaternions (tacmc.frames.vec) against NumPy and the
array forms of tacmc.frames.rotation."""

import jax.numpy as jnp
import numpy as np

from tacmc.frames import rotation, vec
from tacmc.frames.vec import M3, Q4, V3

RNG = np.random.default_rng(4)


def _close(a, b, tol=1e-14):
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=tol, atol=tol)


def test_vector_and_matrix_algebra_against_numpy():
    a, b = RNG.normal(size=(5, 3)), RNG.normal(size=(5, 3))
    m, n = RNG.normal(size=(5, 3, 3)), RNG.normal(size=(5, 3, 3))
    va, vb, mm_, nn = V3.of(a), V3.of(b), M3.of(m), M3.of(n)
    _close((va + vb).arr(), a + b)
    _close((va - vb).arr(), a - b)
    _close((-va).arr(), -a)
    _close((2.5 * va).arr(), 2.5 * a)
    _close((va / 4.0).arr(), a / 4.0)
    _close(vec.dot(va, vb), np.sum(a * b, axis=1))
    _close(vec.cross(va, vb).arr(), np.cross(a, b))
    _close(vec.mv(mm_, va).arr(), np.einsum("nij,nj->ni", m, a))
    _close(vec.mtv(mm_, va).arr(), np.einsum("nji,nj->ni", m, a))
    _close(vec.mm(mm_, nn).arr(), m @ n)
    _close(vec.mt(mm_).arr(), np.swapaxes(m, 1, 2))
    _close(vec.skew(va).arr(), np.stack([rotation.skew(x) for x in a]))
    assert M3.of(m).e(1, 2).shape == (5,)
    _close(M3.of(m).row(2).arr(), m[:, 2])
    _close(M3.of(m).col(0).arr(), m[:, :, 0])


def test_rotations_match_the_array_forms():
    for scale in (1e-6, 1e-3, 0.3, 2.5):
        phi = RNG.normal(size=3) * scale
        _close(vec.exp_so3(V3.of(phi)).arr(), rotation.exp_so3(jnp.asarray(phi)), 2e-15)
        _close(vec.right_jacobian(V3.of(phi)).arr(), rotation.right_jacobian(jnp.asarray(phi)),
               2e-15)
        _close(vec.rotvec_to_quat(V3.of(phi)).arr(), rotation.rotvec_to_quat(jnp.asarray(phi)),
               2e-15)
    p, q = RNG.normal(size=4), RNG.normal(size=4)
    _close(vec.qmul(Q4.of(p), Q4.of(q)).arr(), rotation.quat_mul(jnp.asarray(p), jnp.asarray(q)))
    _close(vec.qnormalize(Q4.of(p)).arr(), p / np.linalg.norm(p))
    u = p / np.linalg.norm(p)
    _close(vec.q_to_dcm(Q4.of(u)).arr(), rotation.quat_to_dcm(jnp.asarray(u)))
    e = RNG.uniform(-1.5, 1.5, 3)
    _close(vec.euler_sincos_to_dcm(V3.of(np.sin(e)), V3.of(np.cos(e))).arr(),
           rotation.euler_to_dcm(jnp.asarray(e)))
