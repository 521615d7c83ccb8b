"""The rate channel's increment form (filter.rate_h=increment): a delayed-state row.

``delayed_state`` turns ν_k = G_k x_k − G_{k−1} x_{k−1} + n_k into a row of the prior with
noise correlated to the process noise; checked here against the posterior of the joint
Gaussian of every draw (no recursion), and in the chain against the nominal row.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from tacmc.filters import kalman as kf
from tacmc.matching.rate import delayed_state


def test_delayed_state_row_equals_the_joint_gaussian_posterior():
    """x_k = Φ x_{k−1} + w_k (4 states, random Φ, Q_d of rank 2), z_k = G_k x_k −
    G_{k−1} x_{k−1} + n_k (2 rows, new G every step): the KF with the row from
    ``delayed_state`` ends with the mean and covariance of x_K given z_1..z_K obtained by
    conditioning the joint Gaussian of x_0, w_1..K, n_1..K directly."""
    rng = np.random.default_rng(3)
    n, m, steps = 4, 2, 6
    phi = np.eye(n) + 0.3 * rng.normal(size=(n, n))
    b = rng.normal(size=(n, 2))
    qd = b @ b.T  # singular, like the mounting's zero process noise
    rn = np.diag([0.05, 0.2])
    p0 = np.diag([1.0, 2.0, 0.5, 1.5])
    gs = [rng.normal(size=(m, n)) for _ in range(steps + 1)]
    # draws: x_0 (n), w_1..K (n each), n_1..K (m each)
    dim = n + steps * n + steps * m
    cov = np.zeros((dim, dim))
    cov[:n, :n] = p0
    for k in range(steps):
        i = n + k * n
        cov[i:i + n, i:i + n] = qd
        j = n + steps * n + k * m
        cov[j:j + m, j:j + m] = rn
    xs = [np.eye(n, dim)]
    for k in range(steps):
        w = np.zeros((n, dim))
        w[:, n + k * n:n + (k + 1) * n] = np.eye(n)
        xs.append(phi @ xs[-1] + w)
    zs = []
    for k in range(1, steps + 1):
        v = np.zeros((m, dim))
        v[:, n + steps * n + (k - 1) * m:n + steps * n + k * m] = np.eye(m)
        zs.append(gs[k] @ xs[k] - gs[k - 1] @ xs[k - 1] + v)
    zz, xx = np.vstack(zs), xs[-1]
    draw = rng.multivariate_normal(np.zeros(dim), cov)
    z_obs = zz @ draw
    pxz = xx @ cov @ zz.T
    szz = zz @ cov @ zz.T
    post_p = xx @ cov @ xx.T - pxz @ np.linalg.solve(szz, pxz.T)
    post_x = pxz @ np.linalg.solve(szz, z_obs)

    # the filter: residuals r = G(x − x̂) + …, so r_k(x̂⁻) − r_{k−1}(x̂⁺) is the innovation
    s = kf.init(jnp.zeros(n), jnp.asarray(p0))
    x_post_prev = np.zeros(n)
    for k in range(1, steps + 1):
        prior = kf.predict(s, jnp.asarray(phi), jnp.asarray(qd))
        x_pr = np.asarray(prior.x)
        nu = z_obs[(k - 1) * m:k * m] - gs[k] @ x_pr + gs[k - 1] @ x_post_prev
        z, h, r, c = delayed_state(jnp.asarray(nu), jnp.asarray(gs[k]), jnp.zeros(m),
                                   jnp.asarray(gs[k - 1]), jnp.asarray(phi),
                                   jnp.asarray(np.linalg.inv(phi)), jnp.asarray(qd),
                                   jnp.asarray(np.diag(rn)), jnp.asarray(x_pr))
        s = kf.update(prior, z, h, r, c)[0]
        x_post_prev = np.asarray(s.x)
    # entries O(1); one (−5e-5) is a cancellation, 2.3e-12 apart on some CPUs: atol at 1e-10
    # of the matrix's scale
    np.testing.assert_allclose(np.asarray(s.p), post_p, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(np.asarray(s.x), post_x, rtol=1e-8, atol=1e-10)


def test_increment_row_keeps_phi_honest_where_the_nominal_row_does_not():
    """The matched study of experiments/consistency.py (21 states, slave biases drawn per
    realisation, no flexure-induced arm), vel_rate, 64 × 120 s: with rate_h=increment every
    φ axis ends with RMS/σ in [0.8, 1.25] (measured 1.07, 1.14, 0.92); the nominal row
    leaves it (φ_z 0.48: the slave gyro noise counted in the rate row as well as in φ).
    64 realisations: ±9 % (1σ) on each ratio."""
    import importlib.util
    from pathlib import Path

    from tacmc.mc import engine

    path = Path(__file__).resolve().parents[2] / "experiments" / "consistency.py"
    spec = importlib.util.spec_from_file_location("consistency", path)
    cons = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cons)
    ratios = {}
    for rate_h in ("increment", "nominal"):
        s = engine.Study()
        c = s.chain
        c.duration_s = 120.0
        c.sensors.slave_imu = "paper_slave_random"
        c.errors.mu_arcmin, c.errors.mu_sigma_arcmin = [0.0] * 3, [5.0] * 3
        c.errors.flexure_sigma_arcmin, c.errors.flexure_lever_arm = [5.0] * 3, False
        s.filter.bias_states, s.filter.rate_h, s.filter.chunk_s = True, rate_h, 60.0
        r = engine.run(s, 64, 0, progress=False)
        assert not r["diverged"].any()
        ratios[rate_h] = cons.measure(r)["ratio"][3:6]
    assert np.all((ratios["increment"] >= 0.8) & (ratios["increment"] <= 1.25)), ratios
    assert np.any((ratios["nominal"] < 0.8) | (ratios["nominal"] > 1.25)), ratios


def test_left_solve_equals_numpy_on_the_transition_matrix():
    """The increment row's A = G Φ⁻¹ comes from iterative refinement of the transition over
    −T (no n × n elimination per realisation): on the transition matrices of the 21-, 24-
    (the default's master bias) and lever-arm models at the paper's sway, at the default
    0.1 s interval and at 1 s, it must equal NumPy's LU solve to round-off."""
    import numpy as np

    from tacmc.filters import error_model
    from tacmc.frames.rotation import euler_to_dcm
    from tacmc.matching.rate import left_solve
    from tacmc.mc.study import layout_of
    from tacmc.schema import FilterConfig
    from tacmc.truth import flexure as fx

    rng = np.random.default_rng(3)
    params = fx.FlexureParams(jnp.full(3, 10 * 2.9e-4), jnp.array([60.0, 30.0, 10.0]))
    for fc in (FilterConfig(bias_states=True), FilterConfig(bias_states=True,
                                                            lever_arm_states=True),
               FilterConfig(bias_states=True, master_bias_states=True)):
        lay = layout_of(fc)
        for dt in (0.1, 1.0):
            flex, back = fx.discretise(params, dt), fx.discretise(params, -dt)
            for _ in range(5):
                f_n = jnp.asarray(rng.normal(0, 1.0, 3) + [0, 0, 9.8])
                w_in = jnp.asarray(rng.normal(0, 1e-4, 3))
                c_s_n = euler_to_dcm(jnp.asarray(rng.normal(0, 0.2, 3)))
                c_m_n = euler_to_dcm(jnp.asarray(rng.normal(0, 0.2, 3)))
                phi = error_model.transition(lay, f_n, w_in, c_s_n, flex, dt, c_m_n)
                x = error_model.transition(lay, f_n, w_in, c_s_n, back, -dt, c_m_n)
                g = jnp.asarray(rng.normal(size=(3, lay.n)))
                got = np.asarray(left_solve(g, phi, x))
                want = np.linalg.solve(np.asarray(phi).T, np.asarray(g).T).T
                assert np.max(np.abs(got - want)) <= 1e-12 * np.max(np.abs(want)), (lay.n, dt)
