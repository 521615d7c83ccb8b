"""NN-aided KF: the weights file, the checks that a file fits its study, the recorded
training data, the covariance schedule (one realisation's schedule is that run's KF, to
round-off, in the trainer's replay and in the engine), the gradient through the closed
loop, and a short end-to-end training."""

from __future__ import annotations

from dataclasses import replace

# isort: off
import tacmc  # noqa: F401
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tacmc.mc import engine
from tacmc.mc.study import layout_of
from tacmc.filters import nnkf
from tacmc.schema import ChainConfig, ConfigError
from tacmc.schema import FilterConfig, Study
from tacmc.cli import train_nnkf as train
# isort: on

N_STATES = 15  # the default study's rigid model


def _random_params(n_states, hidden=4, seed=1, out_scale=1e-2):
    """The trainer's initial parameters with a random (non-zero) output layer."""
    params = train.init_params(n_states, hidden, seed)
    rng = np.random.default_rng(seed)
    w, b = params[-1]
    params[-1] = (jnp.asarray(out_scale * rng.standard_normal(w.shape)),
                  jnp.asarray(out_scale * rng.standard_normal(b.shape)))
    return params


def _schedule(n_states, n_bins=3, seed=2):
    rng = np.random.default_rng(seed)
    g = rng.standard_normal((n_bins, n_states, n_states))
    corr = g @ np.swapaxes(g, -1, -2) + n_states * np.eye(n_states)
    d = np.sqrt(np.einsum("bii->bi", corr))
    corr = corr / d[:, :, None] / d[:, None, :]
    return (np.arange(n_bins, dtype=float), rng.uniform(1e-4, 1e-2, (n_bins, n_states)),
            np.linalg.cholesky(corr))


def _file(tmp_path, study, n_states=N_STATES, name="w.npz"):
    params = _random_params(n_states)
    stats = (np.zeros(nnkf.N_FEATURES), np.ones(nnkf.N_FEATURES))
    path = tmp_path / name
    train.save(path, params, stats, _schedule(n_states),
               {"identity": nnkf.identity(study), "setup": nnkf.setup(study),
                "trained_duration_s": 600.0})
    return path, params, stats


def test_weights_file_round_trip_is_atomic_and_is_the_documented_factor(tmp_path):
    """The file loads to the parameters saved, no temp file is left, and the filter's P̂⁻
    factor is Tᵀ D (L̄ + ΔL): computed here in NumPy from the saved arrays."""
    study = Study(filter=FilterConfig(matching="vel_rate"))
    path, params, stats = _file(tmp_path, study)
    assert [p.name for p in tmp_path.iterdir()] == ["w.npz"]
    net = nnkf.load(str(path))
    assert net.meta["identity"]["matching"] == "vel_rate" and net.meta["n_layers"] == 3
    rng = np.random.default_rng(3)
    feat = rng.standard_normal(nnkf.N_FEATURES)
    c = np.linalg.qr(rng.standard_normal((3, 3)))[0]
    t, sd, chol = _schedule(N_STATES)
    h = feat.copy()
    for i, (w, b) in enumerate(params):
        h = h @ np.asarray(w) + np.asarray(b)
        h = np.tanh(h) if i < len(params) - 1 else h
    dl = np.zeros((N_STATES, N_STATES))
    dl[np.tril_indices(N_STATES)] = h
    want = sd[1][:, None] * (chol[1] + dl)
    want[3:6] = c @ want[3:6]  # φ rows: slave axes → ENU
    got = net.factor(jnp.asarray(feat), 1.5, jnp.asarray(c), ((3, 6, False),))
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-12, atol=1e-18)


def test_weights_for_another_filter_or_no_file_are_refused(tmp_path):
    study = Study(filter=FilterConfig(matching="vel_rate"))
    path, *_ = _file(tmp_path, study)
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


def test_weights_of_the_right_identity_but_wrong_shapes_are_refused(tmp_path):
    """A file trained for this study's filter but for another number of states stops at
    validation (it would otherwise fail deep inside the traced program)."""
    study = Study(filter=FilterConfig(matching="vel_rate"))
    path, *_ = _file(tmp_path, study, n_states=12)
    with pytest.raises(ConfigError, match=r"outputs is 78, this study needs 120"):
        engine.validate_study(Study(filter=FilterConfig(name="nnkf",
                                                        options={"weights": str(path)})))
    good, *_ = _file(tmp_path, study, name="good.npz")
    engine.validate_study(Study(filter=FilterConfig(name="nnkf",
                                                    options={"weights": str(good)})))


@pytest.fixture(scope="module")
def recorded():
    """Two realisations × 2 s of KF runs recorded for the closed loop (vel_rate)."""
    study = Study(ChainConfig(duration_s=2.0), FilterConfig(matching="vel_rate", chunk_s=2.0))
    return study, train.collect(study, 2, seed=5)


def test_recorded_runs_are_the_engines_kf_epochs(recorded):
    """collect() returns, realisation by realisation and epoch by epoch, what the engine's
    KF epoch computes; the KF's own gain is the gain formula on its recorded prior P."""
    study, rec = recorded
    assert rec.feat.shape == (2, 20, nnkf.N_FEATURES) and rec.gain.shape == (2, 20, 15 * 6)
    assert rec.p_prior.shape == (2, 20, 15, 15) and rec.r.shape == (2, 20, 6, 6)
    assert rec.cross is None
    eng = engine.build(study, record=train.recorder(study))
    real = eng.chain.draw(jax.random.fold_in(jax.random.key(5), 0))
    c0 = eng.chain.init(real)
    c1, out = eng.chain.epoch(real, c0, 0)
    f0 = eng.filter_init(c0)
    *_, aux = eng.filter_epoch(real, f0, c1, out)
    feat, gain, x_meas = aux[0], aux[9], aux[7]
    np.testing.assert_allclose(np.asarray(feat), rec.feat[0, 0], rtol=1e-12, atol=0)
    np.testing.assert_allclose(np.asarray(gain), rec.gain[0, 0], rtol=1e-12, atol=0)
    # w_0 is the true error state itself (the filter starts from x̂ = 0)
    np.testing.assert_allclose(rec.w[0, 0], np.asarray(x_meas), rtol=1e-12, atol=0)
    for j in (0, 7, 19):
        a = np.linalg.cholesky(rec.p_prior[1, j])
        k, _ = nnkf.gain_and_posterior(jnp.asarray(a), rec.h[1, j], rec.r[1, j])
        np.testing.assert_allclose(np.asarray(k).reshape(-1), rec.gain[1, j], rtol=1e-7,
                                   atol=1e-9 * np.abs(rec.gain[1, j]).max())


def _own_schedule_file(tmp_path, study, rec, frame):
    """A weights file whose schedule is realisation 0's own prior P, per epoch, in
    ``frame``, and whose network is zero (ΔL = 0)."""
    lay = layout_of(study.filter)
    one = rec.runs(slice(0, 1))
    schedule = train.covariance_schedule(one, nnkf.rotations(lay, frame), jitter=0.0)
    params = train.init_params(lay.n, 4)
    path = tmp_path / "own.npz"
    train.save(path, params, train.feature_stats(rec.feat), schedule,
               {"identity": nnkf.identity(study), "setup": nnkf.setup(study),
                "trained_duration_s": study.chain.duration_s, "frame": frame})
    return path, schedule, params


@pytest.mark.parametrize("frame", ["slave", "enu"])
def test_one_runs_schedule_replays_and_runs_that_runs_kf(tmp_path, recorded, frame):
    """With the schedule of one realisation's own prior P (per epoch; φ to slave axes and
    back, or μ, θ, θ̇ to ENU and back) and ΔL = 0, the NN-aided KF is that realisation's
    KF: in the trainer's closed-loop replay the estimation errors are the engine's KF's to
    round-off, and the engine's nnkf run gives the KF's errors and σ."""
    study, rec = recorded
    lay = layout_of(study.filter)
    path, schedule, params = _own_schedule_file(tmp_path, study, rec, frame)
    assert len(schedule[0]) == 20  # one bin per epoch in the first 10 s
    one = rec.runs(slice(0, 1))
    sd, chol = train.schedule_at(schedule, one.t)
    stats = train.feature_stats(rec.feat)
    k = train.epoch_gains(params, stats, sd, chol, one.feat, one.c_s_n, one.h, one.r, None,
                          nnkf.rotations(lay, frame))
    fb = train.feedback_of(study, lay)
    e = jax.vmap(lambda *a: train.replay(*a, feedback=fb))(k, one.phi, one.h, one.w, one.v)
    scale = np.abs(one.err).max(axis=(0, 1))
    assert np.all(np.abs(np.asarray(e) - one.err).max(axis=(0, 1)) < 1e-6 * scale)
    st = replace(study, filter=replace(study.filter, name="nnkf",
                                       options={"weights": str(path)}))
    r_nn = engine.run(st, 1, seed=5, progress=False)
    r_kf = engine.run(study, 1, seed=5, progress=False)
    assert not r_nn["diverged"].any()
    per_state = np.abs(r_kf["err"]).max(axis=(0, 1))
    assert np.all(np.abs(r_nn["err"] - r_kf["err"]).max(axis=(0, 1)) < 1e-6 * per_state)
    np.testing.assert_allclose(r_nn["sigma"], r_kf["sigma"], rtol=1e-6)


def test_gradient_through_the_closed_loop_is_central_differences(recorded):
    """jax.grad of the end-to-end loss through the closed-loop scan (the gain formula, the
    unrolled factor, the attitude reset) agrees with central differences along a random
    direction."""
    study, rec = recorded
    lay = layout_of(study.filter)
    sched = train.schedule_at(train.covariance_schedule(rec, nnkf.rotations(lay, "slave")), rec.t)
    norm = np.sqrt(np.mean(rec.err ** 2, axis=0)) + 1e-300
    params = _random_params(lay.n, out_scale=0.05)
    stats = train.feature_stats(rec.feat)
    fb = train.feedback_of(study, lay)
    data = train._batch(rec)
    weight = train.state_weights(lay)

    def loss(ps):
        return train.e2e_loss(ps, stats, sched, norm, weight, data, fb,
                              nnkf.rotations(lay, "slave"))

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
    assert analytic == pytest.approx(numeric, rel=1e-5)


def test_end_to_end_training_reduces_the_loss_on_recorded_runs(recorded):
    """From a schedule three times too wide (ΔL = 0 at the start), AdamW steps through the
    closed loop lower the loss; the parameters returned are those of the best full-length
    validation loss."""
    study, rec = recorded
    lay = layout_of(study.filter)
    rot = nnkf.rotations(lay, "slave")
    sd, chol = train.schedule_at(train.covariance_schedule(rec, rot), rec.t)
    sched = (3.0 * sd, chol)
    norm = np.sqrt(np.mean(rec.err ** 2, axis=0)) + 1e-300
    params = train.init_params(lay.n, 8)
    stats = train.feature_stats(rec.feat)
    fb = train.feedback_of(study, lay)
    weight = train.state_weights(lay)

    def loss(ps):
        return float(train.e2e_loss(ps, stats, sched, norm, weight, train._batch(rec), fb,
                                    nnkf.rotations(lay, "slave")))

    before = loss(params)
    trained, hist = train.train_e2e(rec, params, stats, sched, norm, weight, 40, batch=2,
                                    lr=1e-2, windows=(0.5, 1.0), val=rec, val_every=5,
                                    feedback=fb, rot=nnkf.rotations(lay, "slave"))
    after = loss(trained)
    assert after < before - 0.1, (before, after)
    assert hist[0]["step"] == -1 and hist[0]["val_loss"] == pytest.approx(before, rel=1e-9)
    assert hist[1]["window_s"] == pytest.approx(1.0) and hist[-1]["window_s"] == 2.0
    best = min(r["val_loss"] for r in hist if "val_loss" in r and r["window_s"] == 2.0)
    assert after == pytest.approx(best, rel=1e-9)


def test_weights_are_refused_outside_the_setup_they_were_trained_on(tmp_path):
    """The file records the whole setup it was trained on (chain, sensors, installation,
    tuning): another is refused before any compute, in one line naming the file and the
    first key that differs, unless filter.options.allow_other_setup says so; a file that
    records no setup is refused too."""
    import json

    study = Study(filter=FilterConfig(matching="vel_rate"))
    path, _, _ = _file(tmp_path, study)
    ok = Study(filter=FilterConfig(name="nnkf", options={"weights": str(path)}))
    engine.validate_study(ok)
    sway = Study(ChainConfig(), FilterConfig(name="nnkf", options={"weights": str(path)}))
    sway.chain.motion.heave_amp_m = 2.0
    with pytest.raises(ConfigError) as e:
        engine.validate_study(sway)
    msg = str(e.value)
    assert "\n" not in msg and str(path) in msg and "chain.motion.heave_amp_m" in msg, msg
    assert "allow_other_setup=true" in msg
    sway.filter.options["allow_other_setup"] = True
    engine.validate_study(sway)
    # the filter's states are always checked, allowed or not
    other = Study(filter=FilterConfig(name="nnkf", matching="vel_att",
                                      options={"weights": str(path),
                                               "allow_other_setup": True}))
    with pytest.raises(ConfigError, match="trained for matching='vel_rate'"):
        engine.validate_study(other)
    # a file without the record
    with np.load(path, allow_pickle=False) as d:
        data = {k: d[k] for k in d.files}
    meta = json.loads(str(data["meta"]))
    del meta["setup"]
    data["meta"] = np.asarray(json.dumps(meta))
    old = tmp_path / "old.npz"
    np.savez(old, **data)
    with pytest.raises(ConfigError, match="does not record the setup"):
        engine.validate_study(Study(filter=FilterConfig(name="nnkf",
                                                        options={"weights": str(old)})))


def test_the_shipped_weights_run_on_the_paper_installation_only():
    """The shipped files were trained with installation=paper model=rigid: that study
    composes, the command's default installation (the fleet) is refused naming μ."""
    from tacmc.api import compose

    for m in ("vel_rate", "vel_att"):
        compose(["filter=nnkf", "model=rigid", "installation=paper", f"matching={m}"])
        with pytest.raises(ConfigError, match=r"chain\.errors\.mu_arcmin"):
            compose(["filter=nnkf", "model=rigid", f"matching={m}"])
    compose(["filter=nnkf", "model=rigid", "filter.options.allow_other_setup=true"])


@pytest.mark.parametrize("args, says", [
    (["--val", "-1"], "--val=-1: must be an integer >= 0"),
    (["--lr", "nan"], "--lr=nan: must be a finite number > 0"),
    (["--weight-decay", "-1"], "--weight-decay=-1.0: must be a finite number >= 0"),
    (["--eval", "-2"], "--eval=-2: must be an integer >= 0"),
    (["nosuchkey=1"], "nosuchkey: unknown key"),
    (["matching=nosuch"], "no such option of the config group 'matching'"),
    (["chain.duration_s"], "an override is 'key=value'"),
])
def test_the_trainer_refuses_bad_arguments_before_training(args, says, capsys):
    assert train.main(args) == 2
    err = capsys.readouterr().err.strip()
    assert says in err and "\n" not in err, err


def test_the_trainer_checks_its_output_before_training(tmp_path, capsys):
    """--out naming a folder, a place it cannot write, or not a .npz file is refused before
    the runs are recorded; nothing is written."""
    blocked = tmp_path / "file"
    blocked.write_text("x")
    for out, says in ((tmp_path, "is a folder"), (blocked / "w.npz", "cannot write there"),
                      (tmp_path / "w.txt", "ends in .npz")):
        assert train.main(["--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert says in err and "\n" not in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]
