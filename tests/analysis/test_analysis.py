"""The covariance analysis against a Monte Carlo of the same linear system, the budget's
shares, the gradients against central finite differences, and the analysis's refusals."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tacmc.analysis import budget, covariance, observability, optimise, tuned
from tacmc.analysis import truth_model as tm
from tacmc.filters import kalman, tuning
from tacmc.mc import engine
from tacmc.schema import (
    ChainConfig,
    ConfigError,
    ErrorFactorConfig,
    FilterConfig,
    MasterConfig,
    MotionConfig,
    SensorConfig,
    Study,
)


def _study(duration=4.0, **filt) -> Study:
    cfg = ChainConfig(duration_s=duration)
    f = FilterConfig(channels=["velocity", "rate"], store_every_s=1.0, chunk_s=duration,
                     **filt)
    return Study(cfg, f)


@pytest.fixture(scope="module")
def small():
    """The paper's §7 cell (fixed slave biases, fixed μ, flexure with its lever arm, shared
    gyro noise in φ and the rate row) with the rigid arm left uncompensated, 4 s, two
    motion samples."""
    st = _study(lever_arm_compensation=False)
    su = tm.setup(st)
    return st, su, tm.motion_samples(st, 2), tm.params_of(st)


def test_second_moment_equals_a_monte_carlo_of_the_linear_system(small):
    """Simulate the truth model (x_t ← F x_t + G ξ, z = J x_t + L ξ + d) and run the Kalman
    filter of tacmc.filters.kalman on the simulated z, per realisation: the mean square of
    x̂ − E x_t at the end equals the analysis's within the Monte Carlo's standard error
    (exact for a linear system). The plain linear system: without the linearisation of the
    engine's closed loop about the mean (``extended=False``), which
    test_noise_free_uncompensated_cell_is_the_engines_to_linearisation checks."""
    st, su, mot, prm = small
    mot1 = jax.tree.map(lambda x: x[0], mot)
    w = jnp.ones(len(tm.SOURCES))
    m0, p0 = covariance.initial(su, mot1, prm, w)

    def epoch(p, kk):
        s = covariance.joint_step(su, mot1, prm, w, p, kk)
        return s.p, (s.truth.f, s.truth.g, s.truth.j, s.truth.l_, s.model.phi, s.model.qd,
                     s.model.h, s.model.r)

    @jax.jit
    def both():
        mats = jax.lax.scan(epoch, p0, 1 + jnp.arange(su.n_epochs))[1]
        return mats, covariance.propagate(su, mot1, prm, w, extended=False).mse[-1]

    mats, pred = both()
    pred = np.asarray(pred)
    nt = su.n_t
    one = su.idx["one"].start
    mean = np.asarray(m0[:nt, one])
    cov = np.asarray(m0[:nt, :nt]) - np.outer(mean, mean)
    n = 4000
    rng = np.random.default_rng(1)
    lam, vec = np.linalg.eigh(0.5 * (cov + cov.T))
    lo = vec * np.sqrt(np.maximum(lam, 0.0))  # cov is singular (φ₀ = Ĉ(μ + θ₀), fixed biases)
    xt = mean + rng.standard_normal((n, nt)) @ lo.T
    xt[:, one] = 1.0

    @jax.jit
    def kf_step(state, phi, qd, h, r, z):
        prior = jax.vmap(lambda s: kalman.predict(s, phi, qd))(state)
        return jax.vmap(lambda s, zz: kalman.update(s, zz, h, r)[0])(prior, z)

    state = jax.vmap(lambda _: kalman.init(jnp.zeros(su.flay.n), p0))(jnp.arange(n))
    for k in range(su.n_epochs):
        f, g, j, l_, phi, qd, h, r = (np.asarray(m[k]) for m in mats)
        xi = rng.standard_normal((n, g.shape[1]))
        z = xt @ j.T + xi @ l_.T
        xt = xt @ f.T + xi @ g.T
        state = kf_step(state, phi, qd, h, r, jnp.asarray(z))
    err = np.asarray(state.x) - xt @ su.truth_of.T
    mse = (err**2).mean(axis=0)
    se = (err**2).std(axis=0) / np.sqrt(n)
    z_score = (mse - pred) / se
    assert np.all(np.abs(z_score) < 4.5), dict(zip(su.quantities, np.round(z_score, 2),
                                                    strict=True))
    # the uncompensated arm's deterministic input dominates the velocity error here
    assert np.all(np.abs(err[:, :3].mean(axis=0)) > 5 * err[:, :3].std(axis=0))


def _noise_free(duration, **filt) -> Study:
    """A deterministic cell: ideal sensors, no flexure, no aiding noise, fixed sway phases
    (μ fixed, as configured): one realisation is the mean of every realisation."""
    cfg = ChainConfig(
        duration_s=duration, motion=MotionConfig(random_phase=False),
        sensors=SensorConfig(master_imu="ideal", slave_imu="ideal"),
        errors=ErrorFactorConfig(flexure_sigma_arcmin=[0.0, 0.0, 0.0]),
        master=MasterConfig(aiding_vel_noise_mps=0.0))
    f = FilterConfig(channels=["velocity", "rate"], store_every_s=1.0, chunk_s=duration,
                     **filt)
    return Study(cfg, f)


@pytest.mark.parametrize("compensate", [False, True])
def test_noise_free_uncompensated_cell_is_the_engines_to_linearisation(compensate):
    """Without any random source the Monte Carlo engine's one realisation is the mean, and
    the analysis's predicted mean error of every stored time equals it to linearisation.
    With the arm uncompensated the first update turns the slave INS by degrees (a 1 m/s
    velocity residual against a mm/s δv prior goes into the tilt), and the engine's φ then
    differs from the plain linear system's by arcminutes (the reset's ½ φ̂ × φ, the Φ the
    engine builds from the INS's own f^n, the INS's second-order velocity error): the
    analysis linearised about the mean trajectory has them."""
    st = _noise_free(10.0, lever_arm_compensation=compensate)
    eng = engine.build(st)
    n_store = eng.chain.n_epochs // eng.store_every

    @jax.jit
    def one(key):
        return eng.advance_one(eng.init_one(key), jnp.zeros((), jnp.int64), n_store)[1].err

    err = np.asarray(one(jax.random.fold_in(jax.random.key(0), 0)))
    su = tm.setup(st)
    mot = tm.motion_samples(st, 1)
    prm = tm.params_of(st)
    w = jnp.ones(len(tm.SOURCES))
    ext = np.asarray(jax.jit(lambda: covariance.analyse(su, prm, mot, w))().mean[0])
    lin = np.asarray(jax.jit(lambda: jax.vmap(lambda mo: covariance.propagate(
        su, mo, prm, w, extended=False))(mot))().mean[0])
    q = su.quantities
    arcmin = 2.908882086657216e-4
    for g, tol in (("phi", 0.02 * arcmin), ("mu", 0.002 * arcmin), ("theta", 0.002 * arcmin),
                   ("dv", 2e-4)):
        sl = [q.index(f"{g}_{a}") for a in "xyz"]
        dev = np.abs(ext[:, sl] - err[:, sl]).max()
        assert dev < tol, (g, dev / (1.0 if g == "dv" else arcmin))
    phi = [q.index(f"phi_{a}") for a in "xyz"]
    # the plain linear system misses φ_z by ~3′ uncompensated (its heading, unobserved in
    # 10 s, keeps what the first epochs gave it); compensated the turn is the 40′ mounting's
    lin_dev = np.abs(lin[:, phi] - err[:, phi]).max() / arcmin
    assert (lin_dev > 2.0) if not compensate else (lin_dev < 0.1), lin_dev


def test_budget_of_random_sources_adds_up_and_shares_sum_to_one():
    """With only random sources (the slave's biases drawn per realisation, μ random, the arm
    compensated), the sources' mean-square errors add up to the total (linearity: every
    initial quantity and noise is in exactly one source, none twice), and the shares sum
    to 1."""
    st = _study(duration=3.0)
    st = dataclasses.replace(st, chain=dataclasses.replace(
        st.chain, errors=dataclasses.replace(st.chain.errors, mu_arcmin=[0.0, 0.0, 0.0],
                                             mu_sigma_arcmin=[20.0, 40.0, 10.0]),
        sensors=dataclasses.replace(st.chain.sensors, slave_imu="paper_slave_random")))
    df = budget.run(st, n_samples=2)
    parts = df[df.source != "total"]
    assert set(parts.source) == {*tm.SOURCES, budget.INTERACTION}
    sums = parts.groupby("quantity")["share"].sum()
    assert np.allclose(sums.to_numpy(), 1.0, rtol=0, atol=1e-12), sums
    inter = parts[parts.source == budget.INTERACTION].set_index("quantity")["share"]
    assert np.all(np.abs(inter.to_numpy()) < 1e-9), inter
    # every source that the cell has contributes somewhere
    for src in ("initial_mu", "flexure", "slave_gyro_bias", "slave_arw", "slave_accel_bias",
                "slave_vrw", "master_gyro_bias", "master_arw", "master_velocity"):
        assert parts.loc[parts.source == src, "share"].max() > 1e-12, src


def test_gradients_equal_central_differences():
    """Reverse-mode derivatives (jax.grad) of a few final predicted RMS and σ against
    central differences, ≤ 1e-6 relative, for parameters of the motion, the geometry, the
    flexure, the sensors, the latency and the filter's tuning factors (flexure σ, τ, R of
    the rate row)."""
    st = _study(duration=2.0)
    su = tm.setup(st)
    mot = tm.motion_samples(st, 1)
    prm = tm.params_of(st)._replace(delay=jnp.asarray(0.01))
    iq = [su.quantities.index(q) for q in ("mu_x", "phi_y", "theta_z", "dv_x")]
    w = jnp.ones(len(tm.SOURCES))

    def f(prm):
        h = covariance.analyse(su, prm, mot, w)
        rms = jnp.sqrt(h.mse[:, -1].mean(axis=0))
        sig = jnp.sqrt(h.sigma2[:, -1].mean(axis=0))
        return jnp.sum(jnp.log(rms[jnp.asarray(iq)])) + jnp.log(sig[iq[0]])

    grad = jax.jit(jax.grad(f))(prm)
    fj = jax.jit(f)
    for field, i in (("sway_amp", 0), ("sway_period", 1), ("lever_arm", 2), ("mu", 1),
                     ("flexure_tau", 0), ("flexure_sigma", 2), ("gyro_arw", 1),
                     ("accel_bias", 0), ("delay", None), ("tuning_scale", 2),
                     ("tuning_scale", 3), ("tuning_scale", 5)):
        v = getattr(prm, field)
        p = float(jnp.abs(v if i is None else v[i]))
        e = jnp.ones_like(v) if i is None else jnp.zeros_like(v).at[i].set(1.0)

        def fd_at(h, v=v, e=e, field=field):
            def at(c):
                return float(fj(prm._replace(**{field: v + c * h * e})))
            return (8 * (at(1) - at(-1)) - (at(2) - at(-2))) / (12 * h)

        # fourth-order central differences at five steps; the function's round-off (~1e-11
        # relative: deterministic inputs of 1 m/s beside arcsecond noise) and the stencil's
        # truncation pull opposite ways, so the step is the one where two neighbouring
        # estimates agree best (chosen from the differences alone, not from the derivative)
        est = [fd_at(r * p) for r in (1e-1, 3e-2, 1e-2, 3e-3, 1e-3)]
        k = int(np.argmin([abs(a - b) for a, b in zip(est, est[1:], strict=False)]))
        fd = est[k + 1]
        g = float(getattr(grad, field) if i is None else getattr(grad, field)[i])
        assert abs(fd * p) > 1e-4, (field, i, fd)  # every parameter here moves the function
        assert abs(g - fd) <= 1e-6 * abs(fd), (field, i, g, fd)


def test_sensitivity_reverse_and_forward_modes_agree():
    """The table's derivatives by jax.jacrev and by jax.jvp, for parameters moved one axis
    and all axes at once, agree to round-off; and each moves some output."""
    from tacmc.analysis import sensitivity

    st = _study(duration=1.0)
    params = [p for p in sensitivity.PARAMETERS
              if p[0] in ("chain.motion.sway_amp_deg[0]", "chain.errors.lever_arm_m[2]",
                          "chain.errors.flexure_sigma_arcmin", "slave gyro_bias",
                          "filter tuning " + tm.TUNING_SCALES[2])]
    assert len(params) == 5
    rev = sensitivity.run(st, 1, parameters=params, mode="reverse")
    fwd = sensitivity.run(st, 1, parameters=params, mode="forward")
    np.testing.assert_allclose(rev.value, fwd.value, rtol=1e-10, atol=0)  # two programs
    scale = rev.groupby("parameter").derivative.transform(lambda d: d.abs().max())
    assert (scale > 0).all()
    np.testing.assert_array_less(np.abs(rev.derivative - fwd.derivative), 1e-10 * scale)
    with pytest.raises(ValueError, match="mode"):
        sensitivity.run(st, 1, parameters=params, mode="backward")


def test_observability_finds_mu_minus_theta_the_least_observed_direction():
    """With the paper's sway and vel_rate, μ + θ is seen through the rate row and μ − θ only
    through θ's dynamics: the least observed direction mixes μ and θ with opposite signs,
    and μ's σ falls while the unaided σ does not."""
    st = _study(duration=4.0)
    obs, dirs = observability.run(st, schemes=("vel_rate",), n_samples=2)
    d = dirs[dirs["rank"] == 0].iloc[0]
    mu = np.array([d[f"mu_{a}"] for a in "xyz"])
    th = np.array([d[f"theta_{a}"] for a in "xyz"])
    assert np.linalg.norm(mu) > 0.3 and np.linalg.norm(th) > 0.3
    assert mu @ th < -0.5 * np.linalg.norm(mu) * np.linalg.norm(th)
    assert 0.9 < d["lambda"] <= 1.0 + 1e-9
    last = obs[obs.t_s == obs.t_s.max()].set_index("quantity")
    assert last.loc["mu_y", "sigma_ratio"] < 0.9
    assert last.loc["dv_x", "sigma_vs_unaided"] < 0.5


@pytest.mark.parametrize("change, key", [
    ({"name": "ukf", "misalignment": "large"}, "filter.name"),
    ({"rate_h": "increment"}, "filter.rate_h"),
    ({"channels": ["velocity", "specific_force"], "matching": "vel_sf"}, "filter.matching"),
])
def test_what_the_truth_model_does_not_cover_is_refused_naming_the_key(change, key):
    st = _study()
    st = dataclasses.replace(st, filter=dataclasses.replace(st.filter, **change))
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        tm.setup(st)


def test_tuning_factors_change_the_filter_only_and_the_monte_carlo_preset_is_the_same():
    """Params.tuning_scale moves Φ, Q, R, P₀ of the filter and nothing of the truth; the
    preset that ``python -m tacmc.analysis tuned`` registers for the Monte Carlo engine is
    the tuning the analysis uses."""
    st = _study(duration=2.0)
    su = tm.setup(st)
    mot = jax.tree.map(lambda x: x[0], tm.motion_samples(st, 1))
    prm = tm.params_of(st)
    scale = jnp.asarray([3.0, 0.5, 2.0, 0.25, 4.0, 0.1, 7.0])
    prm_s = prm._replace(tuning_scale=scale)
    k = tm.kinematics(su, mot, prm, jnp.asarray(1.0))
    t0, t1 = tm.truth_epoch(su, mot, prm, k), tm.truth_epoch(su, mot, prm_s, k)
    for a, b in zip(t0[:4], t1[:4], strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    f0, f1 = tm.filter_epoch(su, k, prm), tm.filter_epoch(su, k, prm_s)
    for name in ("phi", "qd", "r"):
        assert not np.allclose(getattr(f0, name), getattr(f1, name)), name
    np.testing.assert_allclose(np.diag(f1.r), np.diag(f0.r) * np.asarray([4.0] * 3 + [0.1] * 3))
    name = tuned.register("physical", np.asarray(scale))
    try:
        mc_tun = tuning.PRESETS[name](su.flay, st.chain, su.dt, st.filter)
    finally:
        del tuning.PRESETS[name]
    # the engine, as the analysis's setup, drops the shared densities with shared_noise=none
    mc_tun = mc_tun._replace(shared_gyro=jnp.zeros(3), shared_accel=jnp.zeros(3))
    an_tun = tm.filter_tuning(su, prm_s)
    for a, b in zip(jax.tree.leaves(mc_tun), jax.tree.leaves(an_tun), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-15)
    th = su.flay.sl("theta")
    np.testing.assert_allclose(np.asarray(an_tun.p0_diag[th]),
                               np.asarray(su.tun.p0_diag[th]) * 4.0, rtol=1e-15)


def test_optimise_lowers_the_predicted_rms_it_reports():
    """L-BFGS-B on the tuning factors: the optimum's J is below the configured tuning's,
    and both equal the covariance analysis run with those factors."""
    st = _study(duration=3.0)
    df = optimise.run(st, "dv", n_samples=1, free=["q_accel", "r_velocity"], max_iter=4)
    a = df.attrs
    assert a["optimum"] < 0.95 * a["default"]
    assert df["objective"].iloc[-1] == a["optimum"] and df["optimum"].iloc[-1]
    su = tm.setup(st)
    mot = tm.motion_samples(st, 1)
    prm = tm.params_of(st)
    sl = su.flay.sl("dv")
    for s, want in ((np.ones(7), a["default"]), (None, a["optimum"])):
        if s is None:
            s = np.ones(7)
            for n, v in a["scales"].items():
                s[tm.TUNING_SCALES.index(n)] = v
        h = covariance.analyse(su, prm._replace(tuning_scale=jnp.asarray(s)), mot)
        got = float(np.sqrt(np.asarray(h.mse[:, -1, sl]).mean(axis=0).sum()))
        assert got == pytest.approx(want, rel=1e-10)


def test_tuned_refuses_an_unknown_factor():
    with pytest.raises(SystemExit) as e:
        tuned.parse(["--scale", "q_nothing=2"])
    assert e.value.code == 2
    assert tuned.parse(["--scale", "r_rate=0.5", "chain.duration_s=10"]) == (
        [1.0, 1.0, 1.0, 1.0, 1.0, 0.5, 1.0], ["chain.duration_s=10"])


def test_a_sweep_writes_one_table_per_cell_with_its_columns(tmp_path):
    """``python -m tacmc.analysis covariance -m …``: one covariance.parquet per cell of the
    sweep, each carrying its cell's swept value."""
    import pandas as pd

    root = Path(__file__).resolve().parents[2]
    p = subprocess.run(
        [sys.executable, "-m", "tacmc.analysis", "covariance", "--samples", "1", "-m",
         "chain.duration_s=2", "filter.chunk_s=2", "matching=vel,vel_rate",
         f"hydra.sweep.dir={tmp_path}"], cwd=root, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    tables = sorted(tmp_path.glob("*/covariance.parquet"))
    assert len(tables) == 2, (list(tmp_path.rglob("*")), p.stdout[-2000:])
    got = {}
    for t in tables:
        df = pd.read_parquet(t)
        assert set(df["t_s"]) == {1.0, 2.0}
        got[df["matching"].iloc[0]] = df
    assert set(got) == {"vel", "vel_rate"}
    # velocity matching alone leaves μ less observed than with the rate row
    last = {k: d[(d.t_s == 2.0) & (d.quantity == "mu_z")]["sigma_filter"].iloc[0]
            for k, d in got.items()}
    assert last["vel_rate"] < last["vel"]


def test_report_section_plots_observability_of_a_run_without_covariance(tmp_path):
    """A run directory with observability.parquet only: the report's analysis section has
    the time-to-halve table and the σ(t)/σ(0) plot (one panel per scheme)."""
    import pandas as pd

    from tacmc.report import beside

    t = np.arange(1.0, 11.0)
    rows = []
    for scheme, rate in (("vel", 0.01), ("vel_rate", 0.2)):
        for q in ("phi_z", "mu_z"):
            rows.append(pd.DataFrame({"scheme": scheme, "t_s": t, "quantity": q,
                                      "sigma_filter": np.exp(-rate * t),
                                      "sigma_ratio": np.exp(-rate * t),
                                      "sigma_vs_unaided": np.exp(-rate * t)}))
    pd.concat(rows, ignore_index=True).to_parquet(tmp_path / "observability.parquet")
    got = beside.tables(tmp_path, pd.DataFrame())
    assert "covariance" not in got
    h = got["halving"].set_index("quantity")
    assert h.loc["mu_z", "vel_rate"] == 4.0 and np.isnan(h.loc["mu_z", "vel"])
    md, html = beside.section([tmp_path], pd.DataFrame(), tmp_path / "report", str,
                              lambda df, floatfmt: df.to_string())
    pngs = list((tmp_path / "report").glob("observability_*.png"))
    assert len(pngs) == 1 and pngs[0].stat().st_size > 1000
    assert any("observability" in line for line in md)


def test_the_analysis_says_which_study_it_analyses_when_the_model_is_not_named(capsys):
    """With no model= or installation= the analysis takes the paper's case, not the command
    line's default study: one line on stderr says so and names the keys."""
    from tacmc.analysis.__main__ import with_model

    assert with_model([]) == ["model=rigid", "installation=paper"]
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "model=rigid installation=paper" in err[0]
    assert "model=honest" in err[0] and "outside the truth model" in err[0]
    assert with_model(["model=integrated", "installation=fleet"]) == [
        "model=integrated", "installation=fleet"]
    assert capsys.readouterr().err == ""
