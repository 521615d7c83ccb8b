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


def test_recorded_gain_is_the_kfs_and_a_network_run_is_finite(tmp_path):
    """collect() returns, realisation by realisation and epoch by epoch, the features and
    gain the engine's KF epoch computes; a short nnkf run with a file fitted to those gains
    gives finite estimates and the schedule's σ."""
    study = Study(ChainConfig(duration_s=2.0), FilterConfig(matching="vel_rate", chunk_s=2.0))
    x, y, sigma_t, sigma = train.collect(study, 2, seed=5, every=1)
    assert x.shape == (2 * 20, nnkf.N_FEATURES) and y.shape == (2 * 20, 15 * 6)
    assert np.all(np.isfinite(x)) and np.all(np.isfinite(y))
    assert sigma.shape == (3, 15) and sigma_t[0] == 0.0
    # the gain at the first epoch from P⁻ = ΦP₀Φᵀ + Q: same as kf.gain on the engine's P₀
    eng = engine.build(study, record=train.recorder(study))
    real = eng.chain.draw(jax.random.fold_in(jax.random.key(5), 0))
    c0 = eng.chain.init(real)
    c1, out = eng.chain.epoch(real, c0, 0)
    f0 = eng.filter_init(c0)
    *_, (feat, gain) = eng.filter_epoch(real, f0, c1, out)
    np.testing.assert_allclose(np.asarray(feat), x[0], rtol=1e-12, atol=0)
    np.testing.assert_allclose(np.asarray(gain), y[0], rtol=1e-12, atol=0)
    # the last sample of realisation 1 is its 20th epoch (the order of the reshape)
    assert np.all(x[20:, 0] > 0) and x[39, 0] == pytest.approx(2.0 / 2.0)
    params, stats, _ = train.fit(x, y, hidden=8, steps=50, batch=32)
    path = tmp_path / "w.npz"
    train.save(path, params, stats, sigma_t, sigma,
              {"identity": nnkf.identity(study), "trained_duration_s": 2.0})
    st = replace(study, filter=replace(study.filter, name="nnkf", options={"weights": str(path)}))
    r = engine.run(st, 2, seed=9, progress=False)
    assert np.all(np.isfinite(r["err"])) and not r["diverged"].any()
    np.testing.assert_allclose(r["sigma"][:, -1], np.broadcast_to(sigma[-1], (2, 15)))
    meta = json.loads(str(np.load(path)["meta"]))
    assert meta["n_layers"] == 3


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
