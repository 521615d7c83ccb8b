"""The alignment filter against independent references: a textbook NumPy Kalman filter,
closed-form error-model pieces, and the statistical consistency of the whole chain."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tacmc  # noqa: F401  (x64)
from tacmc import results
from tacmc.filters import error_model
from tacmc.filters import kalman as kf
from tacmc.frames.rotation import euler_to_dcm, skew
from tacmc.matching import attitude, rate, specific_force
from tacmc.mc import engine
from tacmc.schema import ConfigError
from tacmc.truth import flexure
from tacmc.units import ARCMIN, DEG


def _numpy_kf(x, p, phi, q, z, h, r):
    """Textbook KF (simple-form covariance update), NumPy, float64."""
    x = phi @ x
    p = phi @ p @ phi.T + q
    s = h @ p @ h.T + r
    k = p @ h.T @ np.linalg.inv(s)
    x = x + k @ (z - h @ x)
    p = (np.eye(len(x)) - k @ h) @ p
    return x, 0.5 * (p + p.T)


def test_joseph_kf_equals_textbook_filter_over_100_steps():
    rng = np.random.default_rng(1)
    n, m = 15, 6
    a = rng.normal(size=(n, n))
    phi = np.eye(n) + 0.05 * a
    q = np.diag(rng.uniform(0.01, 0.1, n))
    r = np.diag(rng.uniform(0.1, 1.0, m))
    h = rng.normal(size=(m, n))
    p0 = np.eye(n)
    xs, ps = np.zeros(n), p0.copy()
    s = kf.init(jnp.zeros(n), jnp.asarray(p0))
    step = jax.jit(lambda s, z: kf.update(kf.predict(s, phi, q), z, h, r)[0])
    for _ in range(100):
        z = rng.normal(size=m)
        xs, ps = _numpy_kf(xs, ps, phi, q, z, h, r)
        s = step(s, jnp.asarray(z))
    np.testing.assert_allclose(np.asarray(s.x), xs, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.asarray(s.p), ps, rtol=1e-9, atol=1e-12)
    assert not bool(s.diverged)


def test_correlated_noise_update_is_consistent_where_the_plain_update_is_not():
    """Shared sensor noise (the slave gyro's ARW is both φ's process noise and the rate
    measurement's noise): simulate the 2-state system φ_k = φ_{k−1} − T(ε + n̄_k),
    z_k = [ε + n̄_k + u_k, φ_k + m_k] (u: independent, the master's share) by Monte Carlo in
    NumPy and compare the filters' P with the empirical error covariance. With the
    cross-covariance C = E[e⁻ vᵀ] = [[0, 0], [−q, 0]] (state [ε, φ], measurements
    [z_ε, z_φ]) the filter is honest; without it, overconfident in ε."""
    rng = np.random.default_rng(7)
    n_mc, steps, t, q, rm = 4000, 300, 0.1, 1.0, 0.05**2
    phi_m = np.array([[1.0, 0.0], [-t, 1.0]])
    qd = np.array([[0.0, 0.0], [0.0, q * t]])
    r = np.diag([1.2 * q / t, rm])  # 0.2 q/T independent (the master's own noise)
    h = np.array([[1.0, 0.0], [0.0, 1.0]])
    c = np.array([[0.0, 0.0], [-q, 0.0]])  # E[w_φ · (n̄ in z_ε)] = −T·(q/T)
    p0 = np.diag([1.0, 1e-6])
    eps = rng.normal(size=n_mc)
    phi = np.zeros(n_mc)
    zs = np.empty((steps, n_mc, 2))
    for k in range(steps):
        nbar = rng.normal(size=n_mc) * np.sqrt(q / t)
        phi = phi - t * (eps + nbar)
        zs[k, :, 0] = eps + nbar + rng.normal(size=n_mc) * np.sqrt(0.2 * q / t)
        zs[k, :, 1] = phi + rng.normal(size=n_mc) * np.sqrt(rm)
    truth = np.stack([eps, phi], axis=1)

    def run(cross):
        def one(z_seq):
            def step(s, z):
                return kf.update(kf.predict(s, phi_m, qd), z, h, r, cross)[0], None
            return jax.lax.scan(step, kf.init(jnp.zeros(2), jnp.asarray(p0)), z_seq)[0]
        return jax.jit(jax.vmap(one, in_axes=1))(jnp.asarray(zs))

    for cross, honest in ((jnp.asarray(c), True), (None, False)):
        s = run(cross)
        e = np.asarray(s.x) - truth
        ratio = np.sqrt(np.mean(e**2, axis=0) / np.diag(np.asarray(s.p[0])))
        if honest:
            np.testing.assert_allclose(ratio, 1.0, atol=0.05)  # 4000 draws: ±2.2 % (1σ)
        else:
            assert ratio[0] > 1.3, ratio  # ε: the shared noise counted twice


def test_correlated_noise_update_equals_the_joint_gaussian_posterior():
    """Same system, 5 steps: the filter's P equals the posterior covariance of x_5 given
    z_1..z_5 computed by conditioning the joint Gaussian of all the draws (no recursion)."""
    t, q, rm, extra, n_k = 0.1, 1.0, 0.05**2, 0.3, 5
    phi_m, qd = np.array([[1.0, 0.0], [-t, 1.0]]), np.array([[0.0, 0.0], [0.0, q * t]])
    r, c = np.diag([q / t + extra, rm]), np.array([[0.0, 0.0], [-q, 0.0]])
    p0 = np.diag([1.0, 1e-6])
    # independent draws: ε, φ₀, n̄_1..K (var q/T), m_1..K (rm), u_1..K (extra)
    var = np.array([1.0, 1e-6] + [q / t] * n_k + [rm] * n_k + [extra] * n_k)

    def x_row(k):  # [ε, φ_k] as combinations of the draws
        a = np.zeros((2, var.size))
        a[0, 0] = a[1, 0 + 1] = 1.0
        a[1, 0] = -t * k
        a[1, 2:2 + k] = -t
        return a

    rows = []
    for k in range(1, n_k + 1):
        z = np.zeros((2, var.size))
        z[0, 0] = z[0, 1 + k] = z[0, 1 + 2 * n_k + k] = 1.0
        z[1] = x_row(k)[1]
        z[1, 1 + n_k + k] = 1.0
        rows.append(z)
    zz, xx, cov = np.vstack(rows), x_row(n_k), np.diag(var)
    pxz = xx @ cov @ zz.T
    post = xx @ cov @ xx.T - pxz @ np.linalg.solve(zz @ cov @ zz.T, pxz.T)
    s = kf.init(jnp.zeros(2), jnp.asarray(p0))
    for _ in range(n_k):
        s = kf.update(kf.predict(s, phi_m, qd), jnp.zeros(2), np.eye(2), r, jnp.asarray(c))[0]
    np.testing.assert_allclose(np.asarray(s.p), post, rtol=1e-9, atol=1e-15)


def test_divergence_is_flagged_sticky_and_freezes_the_estimate():
    s = kf.init(jnp.zeros(2), jnp.eye(2))
    bad = kf.predict(s, jnp.eye(2), -5.0 * jnp.eye(2))  # P := I − 5I, not positive definite
    assert bool(bad.diverged)
    np.testing.assert_array_equal(np.asarray(bad.p), np.eye(2))  # frozen, finite
    later = kf.update(bad, jnp.ones(2), jnp.eye(2), jnp.eye(2))[0]
    assert bool(later.diverged) and np.all(np.isfinite(np.asarray(later.x)))


def test_nees_of_known_error():
    p = jnp.diag(jnp.array([4.0, 9.0]))
    assert float(kf.nees(jnp.array([2.0, 3.0]), p)) == pytest.approx(2.0)


def test_flexure_block_of_transition_is_exact():
    lay = error_model.layout(False)
    params = flexure.FlexureParams(jnp.full(3, 10 * ARCMIN), jnp.array([60.0, 30.0, 10.0]))
    dt = 0.1
    disc = flexure.discretise(params, dt)
    phi = error_model.transition(lay, jnp.zeros(3), jnp.zeros(3), jnp.eye(3), disc, dt)
    th, thd = lay.sl("theta"), lay.sl("theta_dot")
    b = 2.146 / np.array([60.0, 30.0, 10.0])
    e = np.exp(-b * dt)
    np.testing.assert_allclose(np.diag(phi[th, th]), e * (1 + b * dt), rtol=1e-12)
    np.testing.assert_allclose(np.diag(phi[th, thd]), e * dt, rtol=1e-12)
    np.testing.assert_allclose(np.diag(phi[thd, th]), -e * b**2 * dt, rtol=1e-12)


def test_attitude_error_dynamics_against_closed_form_rotation():
    """φ̇ = −ω_in×φ: over a step, Φ_φφ ≈ exp(−[ω_in×]T) to second order."""
    lay = error_model.layout(False)
    w = jnp.array([1e-3, -2e-3, 3e-3])
    disc = flexure.discretise(flexure.FlexureParams(jnp.ones(3) * 1e-3, jnp.ones(3) * 60), 1.0)
    phi = error_model.transition(lay, jnp.zeros(3), w, jnp.eye(3), disc, 1.0)
    ref = jax.scipy.linalg.expm(-skew(w))
    np.testing.assert_allclose(phi[lay.sl("phi"), lay.sl("phi")], ref, atol=1e-8)


def test_rate_row_sign_matches_mounting_convention():
    """z_ω from an exact misaligned slave equals H_ω x to first order."""
    from tacmc import chain as chain_mod
    from tacmc.truth import mounting

    lay = error_model.layout(False)
    mount = mounting.Mounting(mounting.nominal(jnp.array([0.0, 0.0, 60 * DEG])),
                              jnp.array([3.0, -2.0, 1.0]) * ARCMIN)
    theta = jnp.array([1.0, 2.0, -1.5]) * ARCMIN
    w_m = jnp.array([0.05, -0.1, 0.03])
    w_s = mounting.c_s_m(mount, theta).T @ w_m
    t = 0.1
    fields = {f: jnp.zeros(3) for f in chain_mod.EpochOutput._fields}
    out = chain_mod.EpochOutput(**{**fields, "slave_dtheta": w_s * t,
                                   "master_dtheta": w_m * t})
    z, h = rate.measure(lay, out, t, mount.c_s0_m, False)
    x = jnp.zeros(lay.n).at[lay.sl("mu")].set(mount.mu).at[lay.sl("theta")].set(theta)
    np.testing.assert_allclose(z, h @ x, rtol=0.02, atol=1e-9)


def test_attitude_row_sign():
    from tacmc import chain as chain_mod
    from tacmc.frames.rotation import dcm_to_quat, exp_so3

    lay = error_model.layout(False)
    c_s0_m = euler_to_dcm(jnp.array([0.0, 0.0, 60 * DEG]))
    c_m_n = euler_to_dcm(jnp.array([0.1, 0.2, 0.3]))
    alpha = jnp.array([2.0, -3.0, 1.0]) * ARCMIN
    phi = jnp.array([0.5, 1.0, -0.7]) * ARCMIN
    c_true = c_m_n @ c_s0_m @ exp_so3(alpha)
    c_est = exp_so3(-phi) @ c_true
    fields = {f: jnp.zeros(3) for f in chain_mod.EpochOutput._fields}
    out = chain_mod.EpochOutput(**{**fields, "slave_q": dcm_to_quat(c_est),
                                   "master_q": dcm_to_quat(c_m_n)})
    z, h = attitude.measure(lay, out, c_s0_m)
    x = jnp.zeros(lay.n).at[lay.sl("phi")].set(phi).at[lay.sl("mu")].set(alpha)
    np.testing.assert_allclose(z, h @ x, rtol=0.03, atol=1e-8)


def _consistency_study(duration=120.0):
    s = engine.Study()
    c = s.chain
    c.duration_s = duration
    c.sensors.master_imu = "ideal"
    c.sensors.slave_imu = "paper_slave_random"
    c.errors.mu_arcmin = [0.0, 0.0, 0.0]  # μ drawn from the filter's own prior
    c.errors.mu_sigma_arcmin = [5.0, 5.0, 5.0]
    c.errors.flexure_sigma_arcmin = [5.0, 5.0, 5.0]
    c.errors.flexure_lever_arm = False  # the rigid model then matches the simulated truth
    s.filter.bias_states = True
    s.filter.chunk_s = 60.0
    s.filter.store_every_s = 2.0
    return s


def test_filter_matching_the_truth_is_consistent():
    """Physical tuning, a model that matches the simulated physics (velocity matching, 21
    states, navigation-grade master): from 20 s on the mean NEES lies inside its 95 % χ²
    interval at ≥ 80 % of stored times and at the end, and every state's final RMS error
    matches the filter's own σ. Measured: 64 × 300 s (this test) 88 % of the times from
    20 s, final NEES 1.07× its dof, ratios 0.86–1.23; 256 × 300 s 87 % of all stored times,
    ratios 0.90–1.13. The in-band fraction of a 64-realisation ensemble over 300 s is one
    draw of a strongly time-correlated statistic: 80 % separates such a filter from an
    overconfident one (the paper's 15-state model is in band at 0 % of the times)."""
    s = _consistency_study()
    s.chain.sensors.master_imu = "master_navigation"
    s.filter.matching = "vel"
    r = engine.run(s, 64, seed=3, progress=False)
    valid = ~r["diverged"]
    assert valid.all()
    ns = results.nees_summary(r["nees"], valid, dof=r["dof"])
    inside = (ns["mean"] >= ns["lo"]) & (ns["mean"] <= ns["hi"])
    late = r["t_s"] >= 20.0
    assert inside[late].mean() >= 0.8, (inside[late].mean(), ns["mean"])
    assert inside[-1], (ns["lo"][-1], ns["mean"][-1], ns["hi"][-1])
    e, sg = r["err"][:, -1], r["sigma"][:, -1]
    for i, name in enumerate(r["quantities"]):
        ratio = np.sqrt(np.mean(e[:, i] ** 2)) / np.sqrt(np.mean(sg[:, i] ** 2))
        assert 0.75 < ratio < 1.3, (name, ratio)  # 64 draws: ±9 % (1σ) on the RMS


def test_lever_arm_survey_error_is_estimated_honestly():
    """A 0.5 m (1σ per axis) survey error of the lever arm, three lever-arm error states:
    the sway makes them observable through C_m^n[ω_em×]δr; after 120 s the error is below
    2 % of the prior and its RMS matches the filter's σ (vel_rate, 32 realisations)."""
    s = _consistency_study()
    s.chain.sensors.master_imu = "master_navigation"
    s.chain.errors.lever_arm_sigma_m = [0.5, 0.5, 0.5]
    s.filter.lever_arm_states = True
    r = engine.run(s, 32, seed=1, progress=False)
    assert not r["diverged"].any()
    q = r["quantities"]
    for name in ("dr_x", "dr_y", "dr_z"):
        i = q.index(name)
        rms = np.sqrt(np.mean(r["err"][:, -1, i] ** 2))
        sig = np.sqrt(np.mean(r["sigma"][:, -1, i] ** 2))
        assert rms < 0.02 * 0.5, (name, rms)
        assert 0.6 < rms / sig < 1.6, (name, rms, sig)
    with pytest.raises(ConfigError, match="lever_arm_compensation"):
        s.filter.lever_arm_compensation = False
        engine.validate_study(s)


def test_latency_state_estimates_a_20ms_delay_that_otherwise_ruins_mu():
    """Master data 20 ms late. Without a latency state μ is 2–6× worse than the filter's σ
    claims; with it (the filter reads its own slave data Δ̂ late and estimates the residual)
    Δ is found to ≪ 1 ms, honestly, and μ is back within its σ (vel_rate, 32 × 120 s)."""
    s = _consistency_study()
    s.chain.sensors.master_imu = "master_navigation"
    s.chain.errors.delay_s = 0.02

    def mu_ratio(r):
        i = [r["quantities"].index(f"mu_{a}") for a in "xyz"]
        e, sg = r["err"][:, -1, i], r["sigma"][:, -1, i]
        return np.sqrt(np.mean(e**2, axis=0) / np.mean(sg**2, axis=0))

    blind = engine.run(s, 32, seed=1, progress=False)
    assert mu_ratio(blind).max() > 2.0
    s.filter.delay_state = True
    r = engine.run(s, 32, seed=1, progress=False)
    assert not r["diverged"].any()
    i = r["quantities"].index("delay")
    rms = np.sqrt(np.mean(r["err"][:, -1, i] ** 2))
    sig = np.sqrt(np.mean(r["sigma"][:, -1, i] ** 2))
    assert rms < 1e-4 and 0.6 < rms / sig < 1.6, (rms, sig)
    assert mu_ratio(r).max() < 1.4, mu_ratio(r)


def test_overconfident_filter_is_caught_by_nees():
    """The same case with the paper's R (rate noise 240× too small in σ): NEES explodes."""
    s = _consistency_study(40.0)
    s.filter.chunk_s = 40.0
    s.filter.tuning = "paper"
    r = engine.run(s, 16, seed=3, progress=False)
    assert np.nanmean(r["nees"][:, -1]) > 5 * r["dof"]


@pytest.mark.parametrize("key,value,match", [
    ("matching", "vel_speed", "filter.matching"),
    ("tuning", "lucky", "filter.tuning"),
    ("store_every_s", 0.05, "filter.store_every_s"),
    ("chunk_s", -1.0, "filter.chunk_s"),
    ("lever_arm_compensation", "yes", "filter.lever_arm_compensation"),
])
def test_bad_filter_config_fails_before_compute(key, value, match):
    s = engine.Study()
    setattr(s.filter, key, value)
    with pytest.raises(ConfigError, match=match):
        engine.validate_study(s)


def test_rate_matching_with_platform_master_is_rejected():
    s = engine.Study()
    s.chain.master.type = "platform"
    s.filter.matching = "vel_rate"
    with pytest.raises(ConfigError, match="platform"):
        engine.validate_study(s)
    s.filter.matching = "vel_att"
    engine.validate_study(s)


def test_specific_force_row_sign_matches_mounting_convention():
    """z_f from an exactly misaligned slave at rest equals H_f x to first order."""
    from tacmc import chain as chain_mod
    from tacmc.truth import mounting

    lay = error_model.layout(True)
    mount = mounting.Mounting(mounting.nominal(jnp.array([0.0, 0.0, 60 * DEG])),
                              jnp.array([1.0, -2.0, 1.5]) * ARCMIN)
    theta = jnp.array([0.5, 1.0, -0.5]) * ARCMIN
    nabla = jnp.array([1e-3, -2e-3, 5e-4])
    f_m = jnp.array([0.3, -0.2, 9.8])
    f_s = mounting.c_s_m(mount, theta).T @ f_m + nabla
    t = 0.1
    fields = {f: jnp.zeros(3) for f in chain_mod.EpochOutput._fields}
    out = chain_mod.EpochOutput(**{**fields, "slave_dv": f_s * t, "master_dv": f_m * t})
    z, h, _ = specific_force.measure(lay, out, t, mount.c_s0_m, jnp.zeros(3), jnp.zeros(3),
                                     jnp.zeros(3), False)
    x = (jnp.zeros(lay.n).at[lay.sl("mu")].set(mount.mu).at[lay.sl("theta")].set(theta)
         .at[lay.sl("nabla")].set(nabla))
    alpha = float(jnp.linalg.norm(mount.mu + theta))
    # equal up to the second-order mounting term ½|α|² g, which the row linearised at the
    # estimate removes (next test)
    np.testing.assert_allclose(z, h @ x, rtol=0, atol=alpha**2 * 9.8)
    assert float(jnp.linalg.norm(z)) > 20 * alpha**2 * 9.8


def _sf_epoch(mu, theta, theta_dot, nabla, r0, w, w_prev, t=0.1):
    """One epoch's increments of a slave at r₀ + θ^m × r₀ (master axes, θ held over the
    interval) on a level ship at 34° N whose rate goes linearly from ω_prev to ω over it, from
    the truth's own mounting, lever-arm and gravitation functions (tacmc.truth, averaged over
    the interval numerically), and the true error state x."""
    from tacmc import chain as chain_mod
    from tacmc.frames import earth
    from tacmc.truth import lever_arm, mounting

    lay = error_model.layout(True)
    mount = mounting.Mounting(mounting.nominal(jnp.array([0.0, 0.0, 60 * DEG])), mu)
    llh = jnp.array([34.0 * DEG, 120.0 * DEG, 10.0])
    w_dot = (w - w_prev) / t
    f_m = jnp.array([0.3, -0.2, 9.8])
    th_m, thd_m = mounting.flexure_in_master(mount, theta), mounting.flexure_in_master(
        mount, theta_dot)
    r, r_dot = lever_arm.offset(r0, th_m), lever_arm.offset_rate(r0, thd_m)
    tau = (jnp.arange(2000) + 0.5) / 2000  # midpoints over the interval
    arm = jnp.mean(jnp.stack([lever_arm.acceleration(w_prev + (w - w_prev) * a, w_dot, r,
                                                     r_dot) for a in tau]), axis=0)
    # the gravitation's difference over the arm (C_m^n = I: master axes are ENU)
    d_g = earth.c_n_e(llh).T @ (lever_arm.gravitation_e(lever_arm.slave_position(
        llh, jnp.eye(3), r)) - lever_arm.gravitation_e(llh))
    f_s = mounting.c_s_m(mount, theta).T @ (f_m + arm - d_g) + nabla
    fields = {f: jnp.zeros(3) for f in chain_mod.EpochOutput._fields}
    out = chain_mod.EpochOutput(**{**fields, "slave_dv": f_s * t, "master_dv": f_m * t,
                                   "master_dtheta": 0.5 * (w + w_prev) * t,
                                   "master_q": jnp.array([1.0, 0.0, 0.0, 0.0]),
                                   "slave_llh": llh})
    x = (jnp.zeros(lay.n).at[lay.sl("mu")].set(mu).at[lay.sl("theta")].set(theta)
         .at[lay.sl("theta_dot")].set(theta_dot).at[lay.sl("nabla")].set(nabla))
    return lay, out, mount.c_s0_m, x, t


def test_specific_force_row_is_exact_in_a_40_arcmin_mounting_linearised_at_the_estimate():
    """At the paper's 40′ the second-order mounting term is ~6e-4 m/s²: the row linearised at
    an estimate near the truth predicts z to its flexure-arm linearisation only, and its
    innovation is z − h(x̂) (the extended KF's)."""
    mu = jnp.array([20.0, 40.0, 10.0]) * ARCMIN
    theta = jnp.array([3.0, -5.0, 2.0]) * ARCMIN
    theta_dot = jnp.array([2e-5, -1e-5, 3e-5])
    nabla = jnp.array([1e-3, -2e-3, 5e-4])
    r0 = jnp.array([10.0, 10.0, 5.0])
    w, w_prev = jnp.array([0.03, -0.02, 0.01]), jnp.array([0.028, -0.021, 0.012])
    lay, out, c_s0_m, x, t = _sf_epoch(mu, theta, theta_dot, nabla, r0, w, w_prev)
    args = (lay, out, t, c_s0_m, r0, w, w_prev, True, True)
    x_hat = x * 0.9
    z1, h1, hx1 = specific_force.measure(*args, x_lin=x_hat)
    z0, h0, _ = specific_force.measure(*args)
    # the rigid arm is compensated and the mounting exact; what is left is second order in
    # the flexure arm: the mounting α times its acceleration, |α|(|ω̇| + |ω|² + 2|ω||θ̇|/|θ|)
    # |θ| r₀ (a bound, ≈ 1e-5 m/s² here; the residual is ≈ 6e-7)
    alpha = float(jnp.linalg.norm(mu + theta))
    arm2 = alpha * float(jnp.linalg.norm(theta)) * float(jnp.linalg.norm(r0)) * (
        float(jnp.linalg.norm((w - w_prev) / t)) + float(w @ w)
        + 2 * float(jnp.linalg.norm(w)) * float(jnp.linalg.norm(theta_dot))
        / float(jnp.linalg.norm(theta)))
    # and the ½ μ × θ by which exp(−[(μ + θ)×]) differs from exp(−[θ×]) exp(−[μ×])
    bch = 0.5 * float(jnp.linalg.norm(jnp.cross(mu, theta))) * 9.8
    np.testing.assert_allclose(hx1(x) - z1, 0.0, atol=arm2 + bch)
    assert arm2 + bch < 1.5e-4  # against the ½|α|²g ≈ 7e-4 at zero
    # the first-order row at zero misses ½ α×(α×f) ≈ 6e-4 m/s²
    assert float(jnp.max(jnp.abs(h0 @ x - z0))) > 3e-4
    # the linearisation: innovation z' − H x̂ = z − h(x̂), h'(x̂) = H x̂, H = ∂h/∂x
    np.testing.assert_allclose(z1 - h1 @ x_hat, z0 - hx1(x_hat) + (z1 - z0), atol=1e-15)
    np.testing.assert_allclose(hx1(x_hat), h1 @ x_hat, atol=1e-15)
    d = jnp.zeros(lay.n).at[lay.sl("mu")].set(jnp.array([1e-6, -2e-6, 1e-6]))
    np.testing.assert_allclose((hx1(x_hat + d) - hx1(x_hat - d)) / 2, h1 @ d, atol=1e-13)


def test_specific_force_row_without_the_integrated_model_misses_the_flexure_arm():
    """The rigid model's row has no θ̇ column; the flexure-induced arm of a 15 m lever arm at
    sway rates shows as a residual the integrated model's row explains."""
    mu = jnp.array([2.0, 4.0, 1.0]) * ARCMIN
    theta = jnp.array([10.0, -10.0, 5.0]) * ARCMIN
    theta_dot = jnp.array([3e-4, -2e-4, 3e-4])
    r0 = jnp.array([10.0, 10.0, 5.0])
    w, w_prev = jnp.array([0.1, -0.08, 0.05]), jnp.array([0.095, -0.07, 0.052])
    lay, out, c_s0_m, x, t = _sf_epoch(mu, theta, theta_dot, jnp.zeros(3), r0, w, w_prev)
    z_i, _, hx_i = specific_force.measure(lay, out, t, c_s0_m, r0, w, w_prev, True, True,
                                          x_lin=x)
    z_r, _, hx_r = specific_force.measure(lay, out, t, c_s0_m, r0, w, w_prev, True, False,
                                          x_lin=x)
    miss_i = float(jnp.max(jnp.abs(hx_i(x) - z_i)))
    miss_r = float(jnp.max(jnp.abs(hx_r(x) - z_r)))
    # the integrated row leaves only the second order: α and |θ| times the arm's terms, and
    # the ½ μ × θ of the mounting (tacmc.matching.specific_force)
    left = 2e-6 + 0.5 * float(jnp.linalg.norm(jnp.cross(mu, theta))) * 9.8
    assert miss_i < left and miss_r > 50 * left, (miss_i, left, miss_r)


def test_streamed_statistics_equal_those_of_the_full_histories():
    """engine.run(histories=False) reduces each chunk as it arrives (memory bounded by one
    chunk); the numbers equal those computed from the whole histories."""
    s = _consistency_study(6.0)
    s.filter.chunk_s, s.filter.store_every_s = 2.0, 1.0
    full = engine.run(s, 16, seed=2, progress=False)
    streamed = engine.run(s, 16, seed=2, progress=False, histories=False)
    sm = streamed["summary"]
    assert "err" not in streamed
    ref = results.ensemble_stats(full["err"], full["sigma"], ~full["diverged"])
    for k in ref:
        np.testing.assert_array_equal(sm["stats"][k], ref[k])
    np.testing.assert_array_equal(sm["final_error"], full["err"][:, -1])
    thr = engine.converged_threshold(full["quantities"], s.filter.converged_arcmin)
    np.testing.assert_array_equal(sm["convergence_time_s"],
                                  results.convergence_time(full["t_s"], full["err"], thr))
    # the timings the benchmark reads: one per chunk (6 s in 2 s chunks), within the run
    for r in (full, streamed):
        assert len(r["chunk_wall_s"]) == len(r["chunk_cpu_s"]) == 3
        assert r["chunk_wall_s"][0] == r["first_chunk_s"]
        assert 0 <= r["setup_s"] and r["setup_s"] + sum(r["chunk_wall_s"]) <= r["wall_s"]


def test_fading_memory_kf_is_the_kf_at_factor_one_and_recovers_a_too_small_p0():
    """fmkf with options.max_factor=1 is the KF bit for bit; with P₀ 10× too small (σ × 0.316) the
    KF stays overconfident (final NEES 63 for 21 dof) while the fading factor, gated on the
    windowed NIS, brings NEES back to its dof (22; μ_y RMS/σ 2.94 → 0.95) (vel_rate,
    32 × 120 s)."""
    s = _consistency_study(60.0)
    s.chain.sensors.master_imu = "master_navigation"
    base = engine.run(s, 16, seed=4, progress=False)
    s.filter.name, s.filter.options = "fmkf", {"max_factor": 1.0}
    same = engine.run(s, 16, seed=4, progress=False)
    np.testing.assert_array_equal(same["err"], base["err"])
    np.testing.assert_array_equal(same["sigma"], base["sigma"])
    s = _consistency_study(120.0)
    s.chain.sensors.master_imu = "master_navigation"
    s.filter.p0_sigma_scale = 10 ** -0.5
    over = engine.run(s, 32, seed=1, progress=False)
    s.filter.name, s.filter.options = "fmkf", {}
    fm = engine.run(s, 32, seed=1, progress=False)
    dof = base["dof"]
    assert np.nanmean(over["nees"][:, -1]) > 2.0 * dof
    assert np.nanmean(fm["nees"][:, -1]) < 1.3 * dof


@pytest.mark.parametrize("model", ["integrated", "rigid"])
def test_every_model_runs_with_each_tuning(model):
    """A smoke run of each model × tuning (the integrated model's tuning once returned a
    scalar velocity R and failed at trace time)."""
    for tun in ("physical", "paper"):
        s = engine.Study()
        s.chain.duration_s, s.filter.chunk_s = 2.0, 2.0
        s.filter.model, s.filter.tuning = model, tun
        r = engine.run(s, 2, seed=0, progress=False)
        assert np.isfinite(r["err"]).all() and not r["diverged"].any()


@pytest.mark.parametrize("preset", ["physical", "paper"])
def test_mu_prior_scale_widens_only_mu_and_its_phi_correlation(preset):
    """``filter.mu_prior_scale`` k: the μ block of P₀ is k² times the tuning's (physical:
    (|μ| + spread)² per axis, in rad²; the paper: (1°)²), the φ–μ cross-covariance k² times,
    φ's own variance grows by exactly Ĉ(k² − 1)P_μĈᵀ (φ₀ = Ĉ(μ + θ₀) + …), and nothing else
    moves; k = 1 is the tuning bit for bit."""
    from tacmc.filters import tuning

    s = engine.Study()
    s.filter.tuning, s.filter.model, s.filter.bias_states = preset, "rigid", True
    lay = error_model.layout_of(s.filter)
    c_s_n = euler_to_dcm(jnp.array([0.02, -0.01, 1.0]))

    def p0(k):
        s.filter.mu_prior_scale = k
        t = tuning.PRESETS[preset](lay, s.chain, 0.1, s.filter)
        return np.asarray(tuning.initial_covariance(lay, t, c_s_n)), np.asarray(t.p0_diag)

    (p1, d1), (p3, d3) = p0(1.0), p0(3.0)
    mu, phi = lay.sl("mu"), lay.sl("phi")
    want = (np.array([20.0, 40.0, 10.0]) * ARCMIN) ** 2 if preset == "physical" \
        else np.full(3, DEG**2)
    np.testing.assert_allclose(np.diag(p1[mu, mu]), want + (1e-3 * ARCMIN / 60) ** 2 *
                               (preset == "physical"), rtol=1e-12)
    np.testing.assert_allclose(p3[mu, mu], 9.0 * p1[mu, mu], rtol=1e-6)
    np.testing.assert_allclose(d3[mu], 9.0 * d1[mu], rtol=1e-6)
    if preset == "physical":  # the paper's P₀ has no φ–μ correlation
        np.testing.assert_allclose(p3[phi, mu], 9.0 * p1[phi, mu], rtol=1e-6)
        c = np.asarray(c_s_n)
        np.testing.assert_allclose(p3[phi, phi] - p1[phi, phi], c @ (8.0 * p1[mu, mu]) @ c.T,
                                   rtol=1e-6, atol=1e-18)
    rest = np.ones(lay.n, bool)
    rest[mu] = rest[phi] = False
    np.testing.assert_array_equal(p3[np.ix_(rest, rest)], p1[np.ix_(rest, rest)])
    with pytest.raises(ConfigError, match=r"filter.mu_prior_scale"):
        s.filter.mu_prior_scale = 0.0
        from tacmc.mc.study import validate_study

        validate_study(s)
