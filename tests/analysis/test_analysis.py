"""The covariance analysis against a Monte Carlo of the same linear system, the budget's
shares, the gradients against central finite differences, and the analysis's refusals."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tacmc.analysis import budget, covariance, observability
from tacmc.analysis import truth_model as tm
from tacmc.filters import kalman
from tacmc.schema import ChainConfig, ConfigError, FilterConfig, Study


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
    (exact for a linear system)."""
    st, su, mot, prm = small
    mot1 = jax.tree.map(lambda x: x[0], mot)
    w = jnp.ones(len(tm.SOURCES))
    m0, p0 = covariance.initial(su, mot1, prm, w)

    def epoch(p, kk):
        s = covariance.joint_step(su, mot1, prm, w, p, kk)
        return s.p, (s.truth.f, s.truth.g, s.truth.j, s.truth.l_, s.model.phi, s.model.qd,
                     s.model.h, s.model.r)

    _, mats = jax.jit(lambda p: jax.lax.scan(epoch, p, 1 + jnp.arange(su.n_epochs)))(p0)
    pred = np.asarray(covariance.propagate(su, mot1, prm, w).mse[-1])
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
    # the deterministic inputs matter here: without the arm the δv error is far smaller
    assert pred[0] > 100 * float(covariance.propagate(
        su, mot1, prm, w.at[tm.SOURCES.index("lever_arm")].set(0.0)).mse[-1, 0])


def test_budget_shares_sum_to_one(small):
    st, su, mot, prm = small
    df = budget.run(st, n_samples=2)
    parts = df[df.source != "total"]
    sums = parts.groupby("quantity")["share"].sum()
    assert np.allclose(sums.to_numpy(), 1.0, rtol=0, atol=1e-9), sums
    assert set(parts.source) == {*tm.SOURCES, budget.INTERACTION}
    # random sources add: their interaction is zero where no deterministic source acts.
    # With only random sources (fixed biases made random, μ zero, arm compensated) the
    # interaction row is round-off
    rnd = dataclasses.replace(st, filter=dataclasses.replace(st.filter,
                                                             lever_arm_compensation=True))
    rnd = dataclasses.replace(rnd, chain=dataclasses.replace(
        rnd.chain, errors=dataclasses.replace(rnd.chain.errors, mu_arcmin=[0.0, 0.0, 0.0],
                                              mu_sigma_arcmin=[20.0, 40.0, 10.0]),
        sensors=dataclasses.replace(rnd.chain.sensors, slave_imu="paper_slave_random")))
    dr = budget.run(rnd, n_samples=2)
    inter = dr[dr.source == budget.INTERACTION].set_index("quantity")["share"]
    assert np.all(np.abs(inter.to_numpy()) < 1e-9), inter
    # and with the fixed sources the interaction is not round-off for φ
    fixed = parts[(parts.source == budget.INTERACTION) & parts.quantity.str.startswith("phi")]
    assert np.any(np.abs(fixed["share"].to_numpy()) > 1e-3)


def test_gradients_equal_central_differences():
    """jax.grad of a few final predicted RMS and σ against central differences, ≤ 1e-6
    relative, for parameters of the motion, the geometry, the flexure, the sensors and the
    latency."""
    st = _study(duration=2.0, lever_arm_compensation=False)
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
                     ("accel_bias", 0), ("delay", None)):
        v = getattr(prm, field)
        h = 1e-4 * float(jnp.abs(v if i is None else v[i]))
        e = jnp.ones_like(v) if i is None else jnp.zeros_like(v).at[i].set(1.0)
        fd = (float(fj(prm._replace(**{field: v + h * e})))
              - float(fj(prm._replace(**{field: v - h * e})))) / (2 * h)
        g = float(getattr(grad, field) if i is None else getattr(grad, field)[i])
        assert abs(g - fd) <= 1e-6 * abs(fd), (field, i, g, fd)


def test_filter_sigma_is_the_engine_riccati_and_observability_ranks_mu_minus_theta():
    """The observability Riccati is the covariance analysis's filter σ, and with the paper's
    sway the least observed direction mixes μ and θ with opposite signs (their sum is seen
    through the rate row, their difference only through θ's dynamics)."""
    st = _study(duration=4.0)
    su = tm.setup(st)
    mot = tm.motion_samples(st, 2)
    prm = tm.params_of(st)
    obs, dirs = observability.run(st, schemes=("vel_rate",), n_samples=2)
    cov = covariance.analyse(su, prm, mot)
    sig = np.sqrt(np.asarray(cov.sigma2).mean(axis=0))
    got = obs.pivot(index="t_s", columns="quantity", values="sigma_filter")[su.quantities]
    np.testing.assert_allclose(got.to_numpy(), sig, rtol=1e-12)
    d = dirs[dirs["rank"] == 0].iloc[0]
    mu = np.array([d[f"mu_{a}"] for a in "xyz"])
    th = np.array([d[f"theta_{a}"] for a in "xyz"])
    assert np.linalg.norm(mu) > 0.3 and np.linalg.norm(th) > 0.3
    assert mu @ th < -0.5 * np.linalg.norm(mu) * np.linalg.norm(th)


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
