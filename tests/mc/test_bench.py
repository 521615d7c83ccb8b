"""The benchmark's NumPy per-realisation KF (the side-by-side baseline) is the same filter
as tacmc.filters.kalman: equal estimates, covariances and NIS on identical inputs. The peer
case runs a given script, reads what it writes, and is skipped, saying why, without one."""

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "experiments"))
import bench  # noqa: E402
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


# ------------------------------------------------------------------ the peer case (bench.py)
FAKE_PEER = '''
import argparse, json, sys
ap = argparse.ArgumentParser()
ap.add_argument("cmd"); ap.add_argument("--N", type=int); ap.add_argument("--T", type=float)
ap.add_argument("--threads", type=int); ap.add_argument("--inner-out")
a = ap.parse_args()
if a.N == 13:
    print("the peer fell over"); sys.exit(3)
held = bytearray(120 * 2**20)  # the process's peak RSS is the child's: >= 120 MB
held[::4096] = b"x" * len(held[::4096])
json.dump({"N": a.N + (a.N == 11), "T_s": a.T, "threads": a.threads, "wall_s": 1.5,
           "cpu_s": 2.9, "warmup_compile_s": 0.7, "mu_rms": [4.3, 4.2, 4.2],
           "theta_rms": [4.4, 4.3, 4.3]}, open(a.inner_out, "w"))
'''


def test_peer_case_is_skipped_naming_both_ways_to_give_it(monkeypatch, tmp_path):
    monkeypatch.delenv(bench.PEER_ENV, raising=False)
    path, why = bench.peer_script(argparse.Namespace(peer=None))
    assert path is None and "--peer" in why and "TACMC_PEER" in why
    missing = str(tmp_path / "nowhere.py")
    monkeypatch.setenv(bench.PEER_ENV, missing)
    path, why = bench.peer_script(argparse.Namespace(peer=None))
    assert path is None and missing in why


def test_peer_run_reads_its_json_and_its_own_peak_rss(tmp_path):
    script = tmp_path / "fake_peer.py"
    script.write_text(FAKE_PEER)
    r = bench.run_peer(str(script), 16, 5.0, 2)
    assert (r["wall_s"], r["cpu_s"], r["compile_s"]) == (1.5, 2.9, 0.7)
    assert r["mu_rms_arcmin"] == [4.3, 4.2, 4.2] and r["theta_rms_arcmin"][0] == 4.4
    assert r["peak_rss_mb"] >= 120 and r["process_cpu_s"] > 0
    row = bench._peer_row(r, 16, 5.0, 0, "fake_peer")
    assert row["run_s"] == 1.5 and row["devices"] == 2 and row["mu_y_rms_arcmin"] == 4.2
    other = bench.run_peer(str(script), 11, 5.0, 2)  # answers for another N: no figure
    assert "error" in other and "wall_s" not in other
    failed = bench.run_peer(str(script), 13, 5.0, 2)
    assert failed["returncode"] == 3 and "fell over" in failed["error"]


def test_side_by_side_pairs_medians_and_ratio():
    b1 = [{"run_s": 10.0, "run_cpu_s": 20.0}, {"error": "x"}, {"run_s": 14.0, "run_cpu_s": 26.0},
          {"run_s": 12.0, "run_cpu_s": 22.0}]
    peer = [{"wall_s": 2.0, "cpu_s": 4.0}, {"wall_s": 9.0, "cpu_s": 9.0},
            {"wall_s": 4.0, "cpu_s": 8.0}, {"error": "y"}]
    s = bench.side_by_side(b1, peer)
    assert [p["pair"] for p in s["pairs"]] == [1, 3]  # only pairs in which both ran
    assert s["median"]["b1_run_s"] == 12.0 and s["median"]["peer_wall_s"] == 3.0
    assert s["ratio_of_medians"] == 4.0 and s["median"]["ratio"] == 4.25
