"""The benchmark's NumPy per-realisation KF (the side-by-side baseline) is the same filter
as tacmc.filters.kalman: equal estimates, covariances and NIS on identical inputs."""

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "experiments"))
import kf_baseline  # noqa: E402

from tacmc.filters import error_model
from tacmc.frames.rotation import euler_to_dcm, skew  # noqa: E402
from tacmc.truth import flexure  # noqa: E402
from tacmc.units import ARCMIN, DEG, DEG_PER_H  # noqa: E402


def _inputs(n_real=2, k_n=120, dt=0.1, seed=1):
    """Φ, Q_d of the 15-state model along a swaying attitude; vel + rate rows of H."""
    rng = np.random.default_rng(seed)
    lay = error_model.layout(False)
    fd = flexure.discretise(flexure.FlexureParams(jnp.full(3, 10 * ARCMIN), jnp.full(3, 60.0)),
                            dt)
    q = error_model.NoiseDensities(jnp.full(3, 1e-8), jnp.full(3, (0.01 * DEG_PER_H) ** 2),
                                   flexure.FlexureParams(jnp.full(3, 10 * ARCMIN),
                                                         jnp.full(3, 60.0)))
    out = {k: [] for k in ("phi", "qd", "z", "h", "r")}
    for _ in range(n_real):
        for k in range(k_n):
            t = k * dt
            e = np.array([0.17 * np.sin(t), 0.2 * np.sin(0.5 * t), 1.0 + 0.08 * np.sin(0.8 * t)])
            c = euler_to_dcm(jnp.asarray(e))
            f_n = jnp.array([0.1, -0.2, 9.8]) + 0.05 * rng.standard_normal(3)
            w = jnp.asarray(0.1 * rng.standard_normal(3))
            out["phi"].append(error_model.transition(lay, f_n, w * 1e-3, c, fd, dt))
            out["qd"].append(error_model.process_noise(lay, q, c, fd, dt))
            h = np.zeros((6, 15))
            h[:3, :3] = np.eye(3)
            h[3:, 6:9] = h[3:, 9:12] = np.asarray(skew(w))
            h[3:, 12:15] = np.eye(3)
            out["h"].append(h)
            out["z"].append(np.concatenate([0.01 * rng.standard_normal(3),
                                            1e-6 * rng.standard_normal(3)]))
            out["r"].append(np.diag([1e-4] * 3 + [1e-11] * 3))
    arr = {k: np.asarray(v).reshape((n_real, k_n) + np.asarray(v[0]).shape)
           for k, v in out.items()}
    p0 = np.diag([0.01] * 3 + [DEG**2] * 9 + [(1e-4) ** 2] * 3)
    return (np.zeros((n_real, 15)), np.broadcast_to(p0, (n_real, 15, 15)).copy(), arr["phi"],
            arr["qd"], arr["z"], arr["h"], arr["r"])


def test_numpy_loop_kf_equals_tacmc_kf():
    inp = _inputs()
    x_j, p_j, nis_j, div_j = (np.asarray(a) for a in jax.jit(kf_baseline.jax_kf)(*inp))
    for i in range(inp[0].shape[0]):
        x, p, nis, div = kf_baseline.numpy_kf(*(a[i] for a in inp))
        assert not div.any() and not div_j[i].any()
        np.testing.assert_allclose(x, x_j[i], rtol=1e-10, atol=1e-10 * np.abs(x).max())
        for k in (0, 50, 119):
            np.testing.assert_allclose(p[k], p_j[i, k], rtol=1e-10,
                                       atol=1e-10 * np.abs(np.diag(p[k])).max())
        np.testing.assert_allclose(nis, nis_j[i], rtol=1e-8)


def test_flop_count_of_the_15_state_vel_rate_kf():
    f = kf_baseline.flops_per_step(15, 6)
    # dense: 8n³ (ΦPΦᵀ, APAᵀ) dominates; ~40 kFLOP/step (docs: DESIGN §5)
    assert 8 * 15**3 < f["total"] < 45_000
