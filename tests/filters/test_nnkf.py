"""NN-aided KF: the fitter, the weights file, the checks that a file fits its study, the
recorded training gains, and a short end-to-end run."""

from __future__ import annotations

import json
from dataclasses import replace

# isort: off
import tacmc  # noqa: F401
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tacmc.mc import engine
from tacmc.filters import nnkf
from tacmc.schema import ChainConfig, ConfigError
from tacmc.schema import FilterConfig, Study
from tacmc.cli import train_nnkf as train
# isort: on


def test_fit_recovers_a_smooth_map():
    """The fitter drives the standardised loss down on a function an MLP can represent."""
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (4000, 3))
    y = np.stack([np.sin(2 * x[:, 0]) * x[:, 1], x[:, 2] ** 2, x[:, 0] + 0.5 * x[:, 1]], 1)
    params, stats, loss = train.fit(x, y, hidden=32, steps=1500, batch=512, lr=1e-2)
    assert loss < 0.01, loss


def _tiny_weights(tmp_path, study, n_out):
    rng = np.random.default_rng(1)
    x = rng.standard_normal((64, nnkf.N_FEATURES))
    y = rng.standard_normal((64, n_out)) * 1e-3
    params, stats, loss = train.fit(x, y, hidden=4, steps=2, batch=8)
    path = tmp_path / "w.npz"
    train.save(path, params, stats, np.array([0.0, 1.0]), np.ones((2, 15)),
              {"identity": nnkf.identity(study), "trained_duration_s": 600.0})
    return path, params, stats


def test_weights_file_round_trip_is_atomic_and_exact(tmp_path):
    study = Study(filter=FilterConfig(matching="vel_rate"))
    path, params, (xm, xs, ym, ys) = _tiny_weights(tmp_path, study, 15 * 6)
    assert [p.name for p in tmp_path.iterdir()] == ["w.npz"]  # no temp file left
    net = nnkf.load(str(path))
    feat = jnp.asarray(np.linspace(-1, 1, nnkf.N_FEATURES))
    h = (np.asarray(feat) - xm) / xs
    for i, (w, b) in enumerate(params):
        h = h @ np.asarray(w) + np.asarray(b)
        h = np.tanh(h) if i < len(params) - 1 else h
    np.testing.assert_allclose(np.asarray(net.gain(feat)), h * ys + ym, rtol=1e-12)
    assert net.meta["identity"]["matching"] == "vel_rate"
    np.testing.assert_array_equal(np.asarray(net.sigma_at(0.5)), np.ones(15))


def test_weights_for_another_filter_or_no_file_are_refused(tmp_path):
    study = Study(filter=FilterConfig(matching="vel_rate"))
    path, *_ = _tiny_weights(tmp_path, study, 15 * 6)
    other = Study(filter=FilterConfig(name="nnkf", matching="vel_att",
                                      options={"weights": str(path)}))
    with pytest.raises(ConfigError, match="trained for matching='vel_rate'"):
        engine.validate_study(other)
    with pytest.raises(ConfigError, match="no such file"):
        engine.validate_study(Study(filter=FilterConfig(name="nnkf",
                                                        options={"weights": str(tmp_path / "x")})))
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ConfigError, match="not a tacmc.filters.nnkf weights file"):
        engine.validate_study(Study(filter=FilterConfig(name="nnkf",
                                                        options={"weights": str(bad)})))


@pytest.fixture(scope="module")
def recorded():
    """Two realisations × 2 s of KF runs recorded for the state recursion (vel_rate)."""
    study = Study(ChainConfig(duration_s=2.0), FilterConfig(matching="vel_rate", chunk_s=2.0))
    return study, train.collect(study, 2, seed=5)


def test_recorded_gain_is_the_kfs_and_a_network_run_is_finite(tmp_path, recorded):
    """collect() returns, realisation by realisation and epoch by epoch, the features and
    gain the engine's KF epoch computes; a short nnkf run with a file fitted to those gains
    (with its gain scale schedule) gives finite estimates and the schedule's σ."""
    study, (rec, sigma_t, sigma) = recorded
    assert rec.feat.shape == (2, 20, nnkf.N_FEATURES) and rec.gain.shape == (2, 20, 15 * 6)
    assert rec.phi.shape == (2, 20, 15, 15) and rec.h.shape == (2, 20, 6, 15)
    assert all(np.all(np.isfinite(a)) for a in rec[:-1])
    assert sigma.shape == (3, 15) and sigma_t[0] == 0.0
    # the gain at the first epoch from P⁻ = ΦP₀Φᵀ + Q: same as kf.gain on the engine's P₀
    eng = engine.build(study, record=train.recorder(study))
    real = eng.chain.draw(jax.random.fold_in(jax.random.key(5), 0))
    c0 = eng.chain.init(real)
    c1, out = eng.chain.epoch(real, c0, 0)
    f0 = eng.filter_init(c0)
    *_, (feat, phi, h, v, x_meas, x_next, gain, err) = eng.filter_epoch(real, f0, c1, out)
    np.testing.assert_allclose(np.asarray(feat), rec.feat[0, 0], rtol=1e-12, atol=0)
    np.testing.assert_allclose(np.asarray(gain), rec.gain[0, 0], rtol=1e-12, atol=0)
    # w_0 is the true error state itself (the filter starts from x̂ = 0)
    np.testing.assert_allclose(rec.w[0, 0], np.asarray(x_meas), rtol=1e-12, atol=0)
    # the last sample of realisation 1 is its 20th epoch (the order of the reshape)
    assert np.all(rec.feat[1, :, 0] > 0) and rec.feat[1, -1, 0] == pytest.approx(2.0 / 2.0)
    k_scale = train.gain_schedule(rec)
    scale = np.asarray(nnkf._last_at(k_scale[0], k_scale[1], jnp.asarray(rec.t)))
    x = rec.feat.reshape(-1, nnkf.N_FEATURES)
    y = (rec.gain / np.where(scale > 0, scale, 1.0)).reshape(-1, 90)
    params, stats, _ = train.fit(x, y, hidden=8, steps=50, batch=32)
    path = tmp_path / "w.npz"
    train.save(path, params, stats, sigma_t, sigma,
               {"identity": nnkf.identity(study), "trained_duration_s": 2.0}, k_scale)
    # the filter's gain is the trainer's: network ⊙ the scale at the epoch's time
    net = nnkf.load(str(path))
    np.testing.assert_allclose(
        np.asarray(net.gain(jnp.asarray(rec.feat[0, 7]), rec.t[7])),
        np.asarray(train.gains(params, stats, scale[7], rec.feat[0, 7])), rtol=1e-12)
    st = replace(study, filter=replace(study.filter, name="nnkf", options={"weights": str(path)}))
    r = engine.run(st, 2, seed=9, progress=False)
    assert np.all(np.isfinite(r["err"])) and not r["diverged"].any()
    np.testing.assert_allclose(r["sigma"][:, -1], np.broadcast_to(sigma[-1], (2, 15)))
    meta = json.loads(str(np.load(path)["meta"]))
    assert meta["n_layers"] == 3


def test_replay_with_the_kfs_gains_is_the_engines_closed_loop(recorded):
    """The state recursion replayed over the recorded runs with the KF's own gains gives the
    engine's estimation errors, closed loop with its exact attitude reset, to round-off;
    the linear error recursion (φ − φ̂ for the reset) does not."""
    from tacmc.mc.study import layout_of

    study, (rec, _, _) = recorded
    fb = train.feedback_of(study, layout_of(study.filter))
    assert fb == (slice(0, 3), slice(3, 6))
    k = jnp.asarray(rec.gain.reshape(2, 20, 15, 6))
    e = jax.vmap(lambda *a: train.replay(*a, feedback=fb))(k, rec.phi, rec.h, rec.w, rec.v)
    scale = np.abs(rec.err).max()
    assert np.abs(np.asarray(e) - rec.err).max() < 1e-9 * scale
    lin = jax.vmap(train.replay)(k, rec.phi, rec.h, rec.w, rec.v)
    assert np.abs(np.asarray(lin) - rec.err).max() > 1e-6 * scale


def _tiny_problem(seed=0, b=3, t=25, s=6, m=3):
    """A random stable recursion of s states (δv, φ fed back), m rows, t epochs."""
    rng = np.random.default_rng(seed)
    phi = np.eye(s) + 0.05 * rng.standard_normal((b, t, s, s))
    h = rng.standard_normal((b, t, m, s))
    w = 1e-2 * rng.standard_normal((b, t, s))
    v = 1e-3 * rng.standard_normal((b, t, m))
    feat = rng.standard_normal((b, t, nnkf.N_FEATURES))
    params, stats, _ = train.fit(feat.reshape(-1, nnkf.N_FEATURES),
                                 0.1 * rng.standard_normal((b * t, s * m)), hidden=4,
                                 steps=1, batch=8)
    stats = (stats[0], stats[1], np.zeros(s * m), np.full(s * m, 0.1))
    norm = np.full((t, s), 1e-2)
    return params, stats, np.ones((t, s * m)), norm, np.ones(s), (feat, phi, h, w, v)


def test_gradient_through_the_filter_scan_is_central_differences():
    """jax.grad of the end-to-end loss through the closed-loop scan (the attitude reset
    included) agrees with central finite differences along a random direction."""
    params, stats, k_scale, norm, weight, data = _tiny_problem()
    fb = (slice(0, 3), slice(3, 6))

    def loss(ps):
        return train.e2e_loss(ps, stats, k_scale, norm, weight, data, fb)

    g = jax.grad(loss)(params)
    rng = np.random.default_rng(1)
    d = [(rng.standard_normal(w.shape), rng.standard_normal(b.shape)) for w, b in params]
    analytic = sum(np.sum(np.asarray(gw) * dw) + np.sum(np.asarray(gb) * db)
                   for (gw, gb), (dw, db) in zip(g, d, strict=True))
    eps = 1e-6

    def at(a):
        return float(loss([(w + a * dw, b + a * db)
                           for (w, b), (dw, db) in zip(params, d, strict=True)]))

    numeric = (at(eps) - at(-eps)) / (2 * eps)
    assert abs(analytic) > 1e-3
    assert analytic == pytest.approx(numeric, rel=1e-6)


def test_end_to_end_training_reduces_the_loss_on_recorded_runs(recorded):
    """A few Adam steps through the recursion lower the loss on the recorded set below the
    warm start's, and the best validation parameters are the ones returned."""
    from tacmc.mc.study import layout_of

    study, (rec, sigma_t, sigma) = recorded
    lay = layout_of(study.filter)
    fb = train.feedback_of(study, lay)
    k_scale = train.gain_schedule(rec)
    scale = np.asarray(nnkf._last_at(k_scale[0], k_scale[1], jnp.asarray(rec.t)))
    norm = np.asarray(nnkf._last_at(sigma_t, sigma, jnp.asarray(rec.t)))
    rng = np.random.default_rng(2)
    x = rec.feat.reshape(-1, nnkf.N_FEATURES)
    # a poor warm start: random targets
    params, stats, _ = train.fit(x, rng.standard_normal((x.shape[0], 90)), hidden=8, steps=5,
                                 batch=16)
    weight = train.state_weights(lay)
    data = (rec.feat, rec.phi, rec.h, rec.w, rec.v)

    def loss(ps):
        return float(train.e2e_loss(ps, stats, scale, norm, weight, data, fb))

    before = loss(params)
    trained, hist = train.train_e2e(rec, params, stats, scale, norm, weight, 40, batch=2,
                                    lr=1e-2, windows=(0.5, 1.0), val=rec, val_every=5,
                                    feedback=fb)
    after = loss(trained)
    assert after < before - 0.5, (before, after)
    assert hist[0]["window_s"] == pytest.approx(1.0) and hist[-1]["window_s"] == 2.0
    best = min(r["val_loss"] for r in hist if "val_loss" in r and r["window_s"] == 2.0)
    assert after == pytest.approx(best, rel=1e-9)


def test_weights_of_the_right_identity_but_wrong_shapes_are_refused(tmp_path):
    """A file trained for this study's filter but with a network of the wrong output size
    stops at validation (it would otherwise fail deep inside the traced program)."""
    study = Study(filter=FilterConfig(matching="vel_rate"))
    path, *_ = _tiny_weights(tmp_path, study, 15 * 3)  # gains for 3 rows, not 6
    with pytest.raises(ConfigError, match=r"gains out is 45, this study needs 90"):
        engine.validate_study(Study(filter=FilterConfig(name="nnkf",
                                                        options={"weights": str(path)})))
    (tmp_path / "ok").mkdir()
    good, *_ = _tiny_weights(tmp_path / "ok", study, 15 * 6)
    engine.validate_study(Study(filter=FilterConfig(name="nnkf",
                                                    options={"weights": str(good)})))
