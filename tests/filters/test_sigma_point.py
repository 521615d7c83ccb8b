"""Sigma-point filters and the nonlinear large-misalignment model.

Independent references: the moments the point sets are built to reproduce, NumPy's KF
equations for a linear model, the engine's KF (the unscented filters must equal it on the
linear model), and the simulated chain itself (the nonlinear process and attitude-channel
functions must reproduce the true error state's evolution and the simulated measurement
where the linear model does not).
"""

from __future__ import annotations

# isort: off
import tacmc  # noqa: F401  (x64, device count before JAX starts)
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tacmc import chain
from tacmc.frames import earth
from tacmc.mc import engine
from tacmc.filters import error_model, kalman as kf, linalg, sigma_point
from tacmc.truth import flexure
from tacmc.matching import attitude
from tacmc.schema import ChainConfig, ConfigError, SensorConfig
from tacmc.schema import FilterConfig, Study
from tacmc.frames.rotation import attitude_error, exp_so3, log_so3, quat_to_dcm
from tacmc.units import ARCMIN, DEG
# isort: on


def _random_cov(n, rng):
    a = rng.standard_normal((n, n)) * np.logspace(-6, 0, n)  # widely spread scales
    return a @ a.T + 1e-14 * np.eye(n)


@pytest.mark.parametrize("n", [1, 2, 15, 22])
@pytest.mark.parametrize("kind", ["scaled", "simplex"])
def test_point_sets_reproduce_the_mean_and_covariance_they_are_built_from(n, kind):
    rng = np.random.default_rng(n)
    x, p = rng.standard_normal(n), _random_cov(n, rng)
    sp = sigma_point.scaled(n, 1.0, 2.0, 0.0) if kind == "scaled" \
        else sigma_point.simplex(n, 0.25)
    assert len(sp.wm) == (2 * n + 1 if kind == "scaled" else n + 2)
    pts = np.asarray(sigma_point.points(jnp.asarray(x), jnp.asarray(p), sp))
    mean = sp.wm @ pts
    d = pts - x
    cov_m = (d.T * sp.wm) @ d  # the mean weights' second moment (= P for both sets)
    scale = np.sqrt(np.outer(np.diag(p), np.diag(p)))
    np.testing.assert_allclose(sp.wm.sum(), 1.0, rtol=0, atol=1e-14)
    np.testing.assert_allclose(mean, x, rtol=0, atol=1e-12 * np.sqrt(np.diag(p)).max())
    assert np.max(np.abs(cov_m - p) / scale) < 1e-10
    if kind == "simplex":  # all points but the centre on one sphere of the unit covariance
        r = np.linalg.norm(sp.chi[1:], axis=1)
        np.testing.assert_allclose(r, np.sqrt(n / ((n + 1) * sp.wm[1])), rtol=1e-12)
        np.testing.assert_array_equal(sp.wm, sp.wc)


def test_bad_point_set_parameters_are_refused():
    with pytest.raises(ValueError, match="w0"):
        sigma_point.simplex(3, 1.0)
    with pytest.raises(ValueError, match="n \\+ λ"):
        sigma_point.scaled(3, 1.0, 2.0, -3.0)


def _numpy_kf_step(x, p, a, q, h, r, z):
    x, p = a @ x, a @ p @ a.T + q
    s = h @ p @ h.T + r
    k = p @ h.T @ np.linalg.inv(s)
    return x + k @ (z - h @ x), (np.eye(len(x)) - k @ h) @ p


@pytest.mark.parametrize("kind", ["scaled", "simplex"])
def test_unscented_step_on_a_linear_model_is_the_numpy_kf(kind):
    rng = np.random.default_rng(7)
    n, m = 9, 4
    x, p = rng.standard_normal(n), _random_cov(n, rng)
    a = np.eye(n) + 0.1 * rng.standard_normal((n, n))
    q = _random_cov(n, rng) * 1e-2
    h, r = rng.standard_normal((m, n)), np.diag(rng.uniform(0.1, 1.0, m))
    z = rng.standard_normal(m)
    sp = sigma_point.scaled(n, 0.5, 2.0, 1.0) if kind == "scaled" else sigma_point.simplex(n)
    s = sigma_point.init(jnp.asarray(x), jnp.asarray(p))
    s = sigma_point.predict(s, lambda v: jnp.asarray(a) @ v, jnp.asarray(q), sp)
    s, _ = sigma_point.update(s, jnp.asarray(z), lambda v: jnp.asarray(h) @ v, jnp.asarray(r),
                              sp)
    x_ref, p_ref = _numpy_kf_step(x, p, a, q, h, r, z)
    np.testing.assert_allclose(np.asarray(s.x), x_ref, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.asarray(s.p), p_ref, rtol=1e-9, atol=1e-12)


def test_an_indefinite_covariance_marks_the_realisation_diverged():
    sp = sigma_point.simplex(3)
    s = sigma_point.init(jnp.zeros(3), jnp.diag(jnp.array([1.0, -1.0, 1.0])))
    out = sigma_point.predict(s, lambda v: v, jnp.eye(3), sp)
    assert bool(out.diverged)
    np.testing.assert_array_equal(np.asarray(out.x), np.zeros(3))  # frozen, not NaN


def _reference_points(x, p, sp):
    """The points as the filters once spread them: P factored, and its lifted form factored
    too, every time; the lifted factor taken where the plain one is not finite."""
    chol = linalg.cholesky(p)
    lifted = linalg.cholesky(p + jnp.diag(sigma_point.JITTER * jnp.diag(p)))
    chol = jnp.where(jnp.all(jnp.isfinite(chol)), chol, lifted)
    return x + jnp.asarray(sp.chi) @ chol.T


def _reference_guard(old, x, p):
    """(x, P, diverged) after the full check, P factored afresh."""
    x0, p0, div0 = old
    ok = jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(linalg.cholesky(p))) & ~div0
    return jnp.where(ok, x, x0), jnp.where(ok, p, p0), ~ok


def _reference_predict(s, fx, qd, sp):
    pts = _reference_points(s[0], s[1], sp)
    y = jax.vmap(fx)(pts)
    x = jnp.asarray(sp.wm) @ y
    d = y - x
    p = 0.5 * ((d.T * sp.wc) @ d + qd + ((d.T * sp.wc) @ d + qd).T)
    return _reference_guard(s, jnp.where(jnp.all(jnp.isfinite(pts)), x, jnp.nan), p)


def _reference_update(s, z, hx, r, sp):
    x0, p0, _ = s
    pts = _reference_points(x0, p0, sp)
    zs = jax.vmap(hx)(pts)
    z_bar = jnp.asarray(sp.wm) @ zs
    dz, dx = zs - z_bar, pts - x0
    p_zz = (dz.T * sp.wc) @ dz + r
    p_zz = 0.5 * (p_zz + p_zz.T)
    p_xz = (dx.T * sp.wc) @ dz
    # the m × m innovation covariance factorised and solved unrolled, as the filter does
    chol = linalg.cholesky_unrolled(p_zz)
    k = linalg.cho_solve_unrolled(chol, p_xz.T).T
    nu = z - z_bar
    p = p0 - k @ p_zz @ k.T
    w = linalg.solve_lower_unrolled(chol, nu)
    x = jnp.where(jnp.all(jnp.isfinite(pts)), x0 + k @ nu, jnp.nan)
    return _reference_guard(s, x, 0.5 * (p + p.T)), w @ w


def _lanes(n, m, rng):
    """Inputs of 8 realisations: P positive definite (widely spread scales), P that round-off
    made indefinite (an eigenvalue −1e-12: only the lifted factor is finite), P truly
    indefinite (the realisation diverges), and a positive-definite P already diverged."""
    kinds = ["pd", "lift", "pd", "indefinite", "pd", "lift", "diverged", "pd"]
    ps, div = [], []
    for kind in kinds:
        if kind == "lift":
            v, _ = np.linalg.qr(rng.standard_normal((n, n)))
            p = v @ np.diag(np.r_[rng.uniform(0.5, 2.0, n - 1), -1e-12]) @ v.T
            p = 0.5 * (p + p.T)
            assert not np.isfinite(np.asarray(linalg.cholesky(jnp.asarray(p)))).all()
        elif kind == "indefinite":
            p = np.diag(rng.uniform(0.5, 2.0, n)) * np.r_[1.0, -1.0, np.ones(n - 2)]
        else:
            p = _random_cov(n, rng)
        ps.append(p)
        div.append(kind == "diverged")
    x = rng.standard_normal((len(kinds), n)) * 1e-2
    a = np.eye(n) + 0.05 * rng.standard_normal((n, n))
    qd = _random_cov(n, rng) * 1e-3
    h = rng.standard_normal((m, n))
    r = np.diag(rng.uniform(0.1, 1.0, m))
    z = rng.standard_normal((len(kinds), m)) * 1e-2
    # nonlinear: the points' spread matters
    fx = lambda v: jnp.asarray(a) @ v + 0.1 * jnp.sin(v) ** 2  # noqa: E731
    hx = lambda v: jnp.asarray(h) @ v + 0.2 * v[:m] * v[1:m + 1]  # noqa: E731
    return (jnp.asarray(x), jnp.asarray(np.stack(ps)), jnp.asarray(div), fx, jnp.asarray(qd),
            jnp.asarray(z), hx, jnp.asarray(r), kinds)


@pytest.fixture(params=[True, False], ids=["one_per_call", "batched"])
def split(request, monkeypatch):
    monkeypatch.setattr(linalg, "split_host", lambda: request.param)
    return request.param


@pytest.mark.parametrize("kind", ["scaled", "simplex"])
@pytest.mark.parametrize("batching", ["vmap", "nested_vmap", "unbatched"])
def test_predict_and_update_equal_the_direct_formulas_bit_for_bit(kind, batching, split):
    """The factor kept with P and the lift computed only where needed give exactly what
    factoring P afresh for every set of points gave: x, P, diverged and NIS bit for bit,
    for healthy lanes, lanes that need the lifted factor and lanes that diverge, in a
    batch that needs the lift and in one that does not."""
    n, m = 9, 4
    x, p, div, fx, qd, z, hx, r, kinds = _lanes(n, m, np.random.default_rng(3))
    sp = sigma_point.scaled(n, 0.5, 2.0, 1.0) if kind == "scaled" else sigma_point.simplex(n)

    def ours(x, p, div, z):
        s = sigma_point.init(x, p)._replace(diverged=div)
        prior = sigma_point.predict(s, fx, qd, sp)
        post, nis = sigma_point.update(prior, z, hx, r, sp)
        alone, nis_alone = sigma_point.update(s, z, hx, r, sp)  # the update's own lift
        return prior, post, nis, alone, nis_alone

    def theirs(x, p, div, z):
        prior = _reference_predict((x, p, div), fx, qd, sp)
        post, nis = _reference_update(prior, z, hx, r, sp)
        alone, nis_alone = _reference_update((x, p, div), z, hx, r, sp)
        return prior, post, nis, alone, nis_alone

    def run(f, *args):
        if batching == "vmap":
            return jax.jit(jax.vmap(f))(*args)
        if batching == "nested_vmap":
            two = jax.tree.map(lambda a: a.reshape(2, 4, *a.shape[1:]), args)
            out = jax.jit(jax.vmap(jax.vmap(f)))(*two)
            return jax.tree.map(lambda a: a.reshape(8, *a.shape[2:]), out)
        one = jax.jit(f)
        outs = [one(*(a[i] for a in args)) for i in range(8)]
        return jax.tree.map(lambda *a: jnp.stack(a), *outs)

    k = np.array(kinds)
    mixed = None
    for lanes in (np.arange(8), np.flatnonzero(k == "pd").repeat(2)):  # mixed; none lifted
        args = tuple(a[lanes] for a in (x, p, div, z))
        got, ref = run(ours, *args), run(theirs, *args)
        mixed = got if mixed is None else mixed
        for g, w in ((got[0], ref[0]), (got[1], ref[1]), (got[3], ref[3])):
            for a, b in zip((g.x, g.p, g.diverged), w, strict=True):
                np.testing.assert_array_equal(a, b)
            # the state's factor is its P's, as factored afresh
            np.testing.assert_array_equal(g.chol, jax.vmap(linalg.cholesky)(g.p))
        np.testing.assert_array_equal(got[2], ref[2])
        np.testing.assert_array_equal(got[4], ref[4])
    # what the lanes did: the lifted ones ran, the indefinite one diverged
    assert not np.asarray(mixed[1].diverged)[k == "pd"].any()
    assert not np.asarray(mixed[0].diverged)[k == "lift"].any()
    assert np.asarray(mixed[1].diverged)[(k == "indefinite") | (k == "diverged")].all()


def test_the_square_root_is_differentiable_as_its_direct_form():
    """Forward and reverse mode through the lazily lifted square root: the derivatives of
    the direct form, which factors the lifted P always."""
    rng = np.random.default_rng(5)
    n = 4
    ps = jnp.asarray(np.stack([_random_cov(n, rng) + np.eye(n) for _ in range(3)]))

    def loss(ps, root):
        return jnp.sum(jax.vmap(lambda p: root(p, linalg.cholesky(p)))(ps) ** 2)

    for mode in (jax.grad, jax.jacfwd):
        g = mode(loss)(ps, sigma_point.square_root)
        ref = mode(loss)(ps, sigma_point._square_root_plain)
        np.testing.assert_allclose(g, ref, rtol=1e-12, atol=1e-14)


def _factorisations(jaxpr, in_cond=False, out=None):
    """(sizes of the unconditional Cholesky factorisations, sizes of those inside a cond)."""
    out = out if out is not None else ([], [])
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "cholesky":
            out[in_cond].append(eqn.invars[0].aval.shape[-1])
        for v in eqn.params.values():
            for sub in (v if isinstance(v, (tuple, list)) else (v,)):
                sub = getattr(sub, "jaxpr", sub)
                if hasattr(sub, "eqns"):
                    _factorisations(sub, in_cond or eqn.primitive.name == "cond", out)
    return out


def test_an_unscented_epoch_factors_its_covariance_twice():
    """One vmapped predict + update: P⁻ and P⁺ factored once each (the checks; the points
    take the kept factors), the lifted P only inside a cond (twice: the predict's and the
    update's points); the m × m innovation covariance is factorised unrolled (no LAPACK
    factorisation)."""
    n, m = 9, 4
    x, p, div, fx, qd, z, hx, r, _ = _lanes(n, m, np.random.default_rng(3))
    sp = sigma_point.simplex(n)

    def step(x, p, z):
        s = sigma_point.predict(sigma_point.init(x, p), fx, qd, sp)
        return sigma_point.update(s, z, hx, r, sp)

    closed = jax.make_jaxpr(jax.vmap(step))(x, p, z)
    always, in_cond = _factorisations(closed.jaxpr)
    assert sorted(always) == [n, n, n]  # P₀ (init), P⁻, P⁺
    assert in_cond == [n, n]


def test_the_engine_keeps_the_factor_with_p_through_its_reset():
    """Through the engine's epochs (the latency hold-off, the φ reset P ← G P Gᵀ of the
    large-misalignment model): the factor the state carries is that of its P as factored
    afresh, and the NEES is the one of that P, bit for bit."""
    ch = ChainConfig(duration_s=1.0)
    ch.errors.delay_s = 0.05  # the first updates held off
    eng = engine.build(Study(ch, FilterConfig(name="ukf", misalignment="large",
                                              chunk_s=1.0)))
    real = eng.chain.draw(jax.random.key(2))
    c = eng.chain.init(real)
    f = eng.filter_init(c)
    step = jax.jit(lambda c, j, d: eng.chain.epoch(real, c, j, d))
    filt = jax.jit(lambda f, c, out: eng.filter_epoch(real, f, c, out))
    check = jax.jit(eng.stored_check)
    afresh = jax.jit(linalg.cholesky)
    nees = jax.jit(kf.nees)
    for j in range(6):
        c, out = step(c, j, f.delay_hat)
        f, c, err, _, _ = filt(f, c, out)
        f, ne = check(f, err)
        s = f.state
        assert not bool(s.diverged)
        np.testing.assert_array_equal(s.chol, afresh(s.p))
        np.testing.assert_array_equal(ne, nees(err, s.p))


def _relative_gap(a, b, sigma):
    return float(np.max(np.abs(a - b) / sigma))


@pytest.mark.parametrize("overrides", [
    {"matching": "vel_rate"},
    # noise shared by the process and the rows: the update's cross-covariance C
    {"matching": "vel_rate", "shared_noise": "all"},
    # the rate row in increment form, a delayed-state row (C = Q_d Aᵀ), beside the
    # integrated model's bias and master-bias states: the default model's set-up
    {"matching": "vel_rate", "model": "integrated", "bias_states": True,
     "master_bias_states": True, "rate_h": "increment"},
])
def test_sigma_point_filters_equal_the_kf_on_the_linear_model(overrides):
    """ukf and ssukf with misalignment=small: the same estimates and σ as the KF (≤ 1e-8
    relative to σ), 20 s of the paper's case, closed loop; with a noise cross-covariance too
    (the unscented update's P_xz + C, P_zz + P_xzᵀP⁻¹C + CᵀP⁻¹P_xz is the KF's for a linear
    row)."""
    runs = {}
    for name in ("kf", "ukf", "ssukf"):
        st = Study(ChainConfig(duration_s=20.0),
                   FilterConfig(name=name, misalignment="small", chunk_s=20.0,
                                store_every_s=0.1, **overrides))
        runs[name] = engine.run(st, 2, seed=3, progress=False)
    ref = runs["kf"]
    for name in ("ukf", "ssukf"):
        r = runs[name]
        assert _relative_gap(r["err"], ref["err"], ref["sigma"]) < 1e-8, name
        assert np.max(np.abs(r["sigma"] / ref["sigma"] - 1)) < 1e-8, name


def test_the_cross_covariance_moves_the_unscented_update():
    """The C terms are not a no-op: with shared noise the ukf's σ is the KF's with C, not
    the ukf's without it (the check above could pass if C were dropped by both)."""
    base = dict(matching="vel_rate", misalignment="small", chunk_s=20.0, store_every_s=0.1)
    runs = {(name, sh): engine.run(Study(ChainConfig(duration_s=20.0),
                                         FilterConfig(name=name, shared_noise=sh, **base)),
                                   2, seed=3, progress=False)["sigma"]
            for name, sh in (("ukf", "none"), ("ukf", "all"), ("kf", "all"))}
    moved = np.max(np.abs(runs["ukf", "all"] / runs["ukf", "none"] - 1))
    assert moved > 1e-3, moved
    assert np.max(np.abs(runs["ukf", "all"] / runs["kf", "all"] - 1)) < 1e-8


def _true_error_history(duration_s=3.0, heading_deg=30.0, tilt_deg=5.0):
    cfg = ChainConfig(duration_s=duration_s,
                      sensors=SensorConfig(master_imu="ideal", slave_imu="ideal"),
                      slave_att_error_deg=[tilt_deg, tilt_deg, heading_deg],
                      slave_att_error_dist="uniform")
    ch = chain.build(cfg)
    _, outs = jax.jit(lambda k: ch.run(k, 1))(jax.random.key(11))
    return cfg, outs


def test_large_misalignment_process_model_reproduces_the_true_error_evolution():
    """Open-loop slave INS with a large initial attitude error and ideal sensors: the true
    [δv, φ] of epoch k+1 from that of epoch k through propagate_large agrees with the
    simulated one far better than through the linear Φ."""
    cfg, outs = _true_error_history()
    lay = error_model.layout(False)
    dt = 1.0 / cfg.filter_rate_hz
    disc = flexure.discretise(flexure.FlexureParams(jnp.full(3, 10 * ARCMIN),
                                                    jnp.full(3, 60.0)), dt)
    phi_true = jax.vmap(lambda q, c: attitude_error(quat_to_dcm(q), c))(outs.slave_q,
                                                                       outs.true_slave_c)
    dv_true = outs.slave_v - outs.true_slave_v
    assert float(jnp.max(jnp.abs(phi_true[:, 2]))) > 5 * DEG  # the case is large

    def one(k):
        v, v_prev, llh = outs.slave_v[k + 1], outs.slave_v[k], outs.slave_llh[k + 1]
        w_in = earth.omega_ie_n(llh) + earth.omega_en_n(llh, v)
        f_n = (v - v_prev) / dt - earth.gravity_n(llh) + jnp.cross(
            2 * earth.omega_ie_n(llh) + earth.omega_en_n(llh, v), v)
        c_s_n = quat_to_dcm(outs.slave_q[k + 1])
        x = jnp.zeros(lay.n).at[lay.sl("dv")].set(dv_true[k]).at[lay.sl("phi")].set(
            phi_true[k])
        phi_m = error_model.transition(lay, f_n, w_in, c_s_n, disc, dt)
        return error_model.propagate_large(lay, x, phi_m, f_n, w_in, c_s_n, dt), phi_m @ x

    ks = jnp.arange(outs.t.shape[0] - 1)
    big, lin = jax.vmap(one)(ks)
    truth = jnp.concatenate([dv_true[1:], phi_true[1:]], axis=1)
    e_big = np.asarray(big[:, :6] - truth)
    e_lin = np.asarray(lin[:, :6] - truth)
    rms = lambda e: np.sqrt(np.mean(e**2, axis=0))  # noqa: E731
    # δv (m/s) and φ (rad) one-step prediction errors
    assert np.all(rms(e_big)[:3] < 0.1 * rms(e_lin)[:3]), (rms(e_big), rms(e_lin))
    assert np.max(rms(e_big)[:3]) < 2e-4  # m/s per 0.1 s step
    assert np.max(rms(e_big)[3:]) < 1e-7  # rad per step (the transport of the axis is exact)


def test_large_misalignment_attitude_channel_reproduces_the_simulated_measurement():
    cfg, outs = _true_error_history()
    lay = error_model.layout(False)
    c_s0_m = chain.build(cfg).draw(jax.random.key(11)).mount.c_s0_m

    def one(k):
        out = jax.tree.map(lambda a: a[k], outs)
        z, h = attitude.measure(lay, out, c_s0_m)
        c_s_n = quat_to_dcm(out.slave_q)
        phi = attitude_error(c_s_n, out.true_slave_c)
        x = jnp.zeros(lay.n).at[lay.sl("phi")].set(phi).at[lay.sl("mu")].set(out.mu)
        x = x.at[lay.sl("theta")].set(out.theta)
        # the master's own (tiny, integration) attitude error composes on the left
        phi_m = attitude_error(quat_to_dcm(out.master_q), out.true_master_c)
        z_big = log_so3(exp_so3(-phi_m) @ exp_so3(attitude.large(lay, x, c_s_n)))
        return z, z_big, h @ x - phi_m

    z, z_big, z_lin = jax.vmap(one)(jnp.arange(outs.t.shape[0]))
    gap_big = float(jnp.max(jnp.abs(z - z_big)))
    gap_lin = float(jnp.max(jnp.abs(z - z_lin)))
    # what is left: μ and θ composed as one rotation (their second-order cross term,
    # ½|μ||θ| ≈ 0.06′ here) and the slave's own navigation frame (true_slave_c is C_s^{n_s}
    # at the slave's position, rotated against the master's by |r|/R_e = 0.49″)
    assert gap_big < 0.15 * ARCMIN, gap_big / ARCMIN
    assert gap_lin > 1.0 * ARCMIN, gap_lin / ARCMIN  # the small-angle H is arcminutes off


def test_large_model_needs_a_sigma_point_filter():
    with pytest.raises(ConfigError, match="misalignment='large'"):
        engine.validate_study(Study(filter=FilterConfig(name="kf", misalignment="large")))
    with pytest.raises(ConfigError, match="options.w0"):
        engine.validate_study(Study(filter=FilterConfig(name="ssukf", options={"w0": 1.0})))
    with pytest.raises(ConfigError, match="slave_att_error_deg"):
        engine.validate_study(Study(chain=ChainConfig(slave_att_error_deg=[0, 0, 200.0])))
    # ±90° heading: σ 52°, the 2n+1 points at 3.87σ would pass 180°
    wide = ChainConfig(slave_att_error_deg=[0, 0, 90.0])
    with pytest.raises(ConfigError, match="reach 201°"):
        engine.validate_study(Study(wide, FilterConfig(name="ukf", misalignment="large")))
    engine.validate_study(Study(wide, FilterConfig(name="ukf", misalignment="large",
                                                   options={"alpha": 0.5})))


def test_open_loop_large_heading_error_defeats_the_linear_kf_not_the_ukf():
    """Heading known to ±30°, open loop (the error state carries the whole misalignment):
    after 30 s the KF on the linear model is ~30′ off in heading while claiming ~15′, the
    UKF on the nonlinear model is ~5′ off and within its σ (measured: 31′ vs 4.9′ over 16
    realisations; 30.5′ vs 2.9′ at 120 s)."""
    out = {}
    for name, mis in (("kf", "small"), ("ukf", "large")):
        st = Study(ChainConfig(duration_s=30.0, slave_att_error_deg=[0, 0, 30.0]),
                   FilterConfig(name=name, misalignment=mis, feedback="open", chunk_s=30.0))
        r = engine.run(st, 16, seed=0, progress=False)
        i = r["quantities"].index("phi_z")
        assert not r["diverged"].any()
        out[name] = (np.sqrt(np.mean(r["err"][:, -1, i] ** 2)),
                     np.sqrt(np.mean(r["sigma"][:, -1, i] ** 2)))
    (e_kf, s_kf), (e_ukf, s_ukf) = out["kf"], out["ukf"]
    assert e_ukf < 0.3 * e_kf, (e_ukf / ARCMIN, e_kf / ARCMIN)
    assert e_kf > 1.5 * s_kf  # the KF is overconfident
    assert e_ukf < 1.0 * s_ukf  # the UKF is not
