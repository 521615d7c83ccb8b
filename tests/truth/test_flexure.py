"""Flexure: exact 2nd-order Gauss–Markov discretisation (tacmc.truth.flexure)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sla

import tacmc  # noqa: F401  (float64)
from tacmc.truth import flexure as fx

E_INV = math.exp(-1.0)

# jitted once per shape: eager dispatch of the many small ops costs more than compiling
discretise = jax.jit(fx.discretise)
process_noise = jax.jit(fx.process_noise)
integrals = jax.jit(fx.integrals)


def _params(sigma, tau):
    return fx.FlexureParams(sigma=jnp.asarray(sigma, dtype=jnp.float64),
                            tau=jnp.asarray(tau, dtype=jnp.float64))


def _van_loan(b, q, t, doublings=0):
    """Independent reference: Van Loan's block matrix exponential (scipy expm) on
    A = [[0, 1], [−β², −2β]], G = [0, 1]ᵀ for a step t / 2^doublings, then exact doubling
    Φ(2h) = Φ(h)², Q(2h) = Φ(h) Q(h) Φ(h)ᵀ + Q(h) (Van Loan's e^(+βt) blocks lose digits
    when βt ≫ 1)."""
    a = np.array([[0.0, 1.0], [-b * b, -2.0 * b]])
    w = np.array([[0.0, 0.0], [0.0, q]])
    h = t / 2**doublings
    m = np.zeros((4, 4))
    m[:2, :2] = -a
    m[:2, 2:] = w
    m[2:, 2:] = a.T
    e = sla.expm(m * h)
    phi = e[2:, 2:].T
    qd = phi @ e[:2, 2:]
    for _ in range(doublings):
        qd = phi @ qd @ phi.T + qd
        phi = phi @ phi
    return phi, qd


CASES = [  # (τ s, dt s, doublings for the reference)
    (0.4, 0.01, 0),
    (60.0, 0.01, 0),
    (60.0, 1.0, 0),
    (60.0, 0.001, 0),
    (5.0, 0.1, 0),
    (0.4, 1.0, 6),   # βT ≈ 5.4: dt ≫ τ
    (0.4, 10.0, 9),  # βT ≈ 54: Q_d ≈ stationary covariance
]


@pytest.mark.parametrize("tau,dt,doublings", CASES)
def test_discretise_matches_van_loan(tau, dt, doublings):
    sigma = 1.3e-3
    p = _params([sigma] * 3, [tau] * 3)
    d = discretise(p, dt)
    b = 2.146 / tau
    q = 4.0 * b**3 * sigma**2
    phi_ref, q_ref = _van_loan(b, q, dt, doublings)
    qd = np.asarray(process_noise(d))
    # Q_d in units of the stationary 1σ's: |Q_ij| / (σ_i σ_j) with σ_θ = σ, σ_θ̇ = βσ
    s = np.array([sigma, b * sigma])
    norm = np.outer(s, s)
    rel = np.ones((2, 2), dtype=bool)  # elementwise relative check of every entry, except
    if 2.0 * b * dt > 50.0:  # Q₁₂ ∝ e^(−2βT) ≈ 1e-47 below the reference's ~1e-16 resolution
        rel[0, 1] = rel[1, 0] = False
    for ax in range(3):
        np.testing.assert_allclose(np.asarray(d.phi[ax]), phi_ref, rtol=1e-9, atol=0)
        np.testing.assert_allclose(qd[ax][rel], q_ref[rel], rtol=1e-9, atol=0)
        np.testing.assert_allclose(qd[ax] / norm, q_ref / norm, rtol=0, atol=1e-13)
    # chol_q is lower triangular with a positive diagonal
    assert np.all(np.asarray(d.chol_q[:, 0, 1]) == 0.0)
    assert np.all(np.asarray(jnp.diagonal(d.chol_q, axis1=1, axis2=2)) > 0.0)


@pytest.mark.parametrize("tau,dt", [(0.4, 0.01), (60.0, 0.01), (60.0, 1.0), (2.0, 0.93)])
def test_design_integral_form_matches(tau, dt):
    """Q_d = q [[I₂, I₁−βI₂], [I₁−βI₂, I₀−2βI₁+β²I₂]] (tacmc.truth.flexure) with the safe I_k."""
    sigma = 2e-3
    b = 2.146 / tau
    q = 4.0 * b**3 * sigma**2
    i0, i1, i2 = (float(v) for v in integrals(2.0 * b, dt))
    q_design = q * np.array([[i2, i1 - b * i2], [i1 - b * i2, i0 - 2 * b * i1 + b * b * i2]])
    qd = np.asarray(process_noise(discretise(_params([sigma] * 3, [tau] * 3), dt)))[0]
    np.testing.assert_allclose(qd, q_design, rtol=1e-11, atol=0)


def test_integrals_series_and_closed_forms():
    t = 0.7
    i = integrals(0.0, t)  # a = 0: tᵏ⁺¹/(k+1)
    np.testing.assert_allclose([float(v) for v in i], [t, t**2 / 2, t**3 / 3], rtol=1e-15)
    for a in (1e-6, 1e-3, 0.5, 1.0 / t, 3.0, 40.0):
        got = [float(v) for v in integrals(a, t)]
        # reference by high-order Gauss–Legendre quadrature
        x, wq = np.polynomial.legendre.leggauss(60)
        s = 0.5 * t * (x + 1.0)
        ref = [0.5 * t * np.sum(wq * s**k * np.exp(-a * s)) for k in range(3)]
        np.testing.assert_allclose(got, ref, rtol=1e-13)
    # continuity across the series / closed-form switch at aT = 1
    lo = np.array([float(v) for v in integrals((1.0 - 1e-12) / t, t)])
    hi = np.array([float(v) for v in integrals((1.0 + 1e-12) / t, t)])
    np.testing.assert_allclose(lo, hi, rtol=1e-11)


def test_stationary_balance():
    """P = Φ P Φᵀ + Q_d for P = diag(σ², β²σ²), for short and long steps."""
    p = _params([1e-3, 3e-4, 5e-3], [0.4, 60.0, 7.0])
    P = np.asarray(fx.stationary_cov(p))
    b = np.asarray(fx.beta(p))
    np.testing.assert_allclose(b, 2.146 / np.array([0.4, 60.0, 7.0]), rtol=1e-15)
    np.testing.assert_allclose(P[:, 0, 0], np.array([1e-3, 3e-4, 5e-3]) ** 2, rtol=1e-15)
    np.testing.assert_allclose(P[:, 1, 1], (b * [1e-3, 3e-4, 5e-3]) ** 2, rtol=1e-15)
    assert np.all(P[:, 0, 1] == 0.0)
    for dt in (0.001, 0.01, 0.1, 1.0, 30.0):
        d = discretise(p, dt)
        phi = np.asarray(d.phi)
        rhs = phi @ P @ np.swapaxes(phi, 1, 2) + np.asarray(process_noise(d))
        scale = np.sqrt(P[:, [0, 1], [0, 1]])
        np.testing.assert_allclose(rhs / scale[:, :, None] / scale[:, None, :],
                                   P / scale[:, :, None] / scale[:, None, :],
                                   rtol=0, atol=1e-13)


def test_autocorrelation_formula():
    p = _params([1e-3, 2e-3, 0.0], [0.4, 60.0, 1.0])
    r0 = np.asarray(fx.autocorrelation(p, 0.0))
    np.testing.assert_allclose(r0, [1e-6, 4e-6, 0.0], rtol=1e-15)
    rt = np.asarray(fx.autocorrelation(p, -np.asarray(p.tau)))  # per-axis lag τ, even
    np.testing.assert_allclose(rt[:2] / r0[:2], E_INV, rtol=2e-4)
    assert rt[2] == 0.0


def test_euler_is_wrong_where_exact_is_right():
    """Euler (Φ ≈ I + AT, Q ≈ G q Gᵀ T) overstates the per-step θ̇ noise
    Q_d[1,1] by ≈11 % at 100 Hz for τ = 0.4 s (21× at 1 s steps), and its stationary
    Var θ̇ is ≈8.5 % high; the exact discretisation reproduces β²σ²."""
    tau, sigma = 0.4, 1e-3
    b = 2.146 / tau
    q = 4.0 * b**3 * sigma**2
    a = np.array([[0.0, 1.0], [-b * b, -2.0 * b]])
    p = _params([sigma] * 3, [tau] * 3)
    for dt, factor in ((0.01, 1.112), (1.0, 21.46)):
        qe = q * dt
        qx = float(process_noise(discretise(p, dt))[0, 1, 1])
        assert qe / qx == pytest.approx(factor, rel=2e-3)
    dt = 0.01
    d = discretise(p, dt)
    p_euler = sla.solve_discrete_lyapunov(np.eye(2) + a * dt, np.diag([0.0, q * dt]))
    p_exact = sla.solve_discrete_lyapunov(np.asarray(d.phi[0]),
                                          np.asarray(process_noise(d)[0]))
    target = np.diag([sigma**2, (b * sigma) ** 2])
    err_euler = abs(p_euler[1, 1] / target[1, 1] - 1.0)
    err_exact = np.max(np.abs(p_exact[[0, 1], [0, 1]] / target[[0, 1], [0, 1]] - 1.0))
    assert err_euler > 0.08
    assert err_exact < 1e-9


# --- Monte Carlo: 20000 realisations, vmapped over fold_in keys, jitted once ----------------

N_MC = 20000
DT_MC = 0.02
TAU_MC = np.array([1.0, 0.8, 1.5])  # τ/dt = 50, 40, 75 steps (coarse: dt = τ/50 on axis 0)
SIGMA_MC = np.array([1e-3, 2.5e-3, 4e-4])
N_STEPS = 100


@pytest.fixture(scope="module")
def mc():
    p = _params(SIGMA_MC, TAU_MC)
    disc = discretise(p, DT_MC)

    def one(key):
        s0 = fx.init(p, jax.random.normal(jax.random.fold_in(key, 0), (3, 2)))

        def body(s, k):
            s = fx.step(disc, s, jax.random.normal(jax.random.fold_in(key, k), (3, 2)))
            return s, s.theta

        s_end, th = jax.lax.scan(body, s0, jnp.arange(1, N_STEPS + 1))
        return s0, s_end, th

    @jax.jit
    def run(key):
        keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(N_MC))
        return jax.vmap(one)(keys)

    s0, s_end, th = run(jax.random.PRNGKey(20240611))
    return p, jax.tree.map(np.asarray, s0), jax.tree.map(np.asarray, s_end), np.asarray(th)


def _corr(x, y):
    return np.mean(x * y, 0) / (np.std(x, 0) * np.std(y, 0))


def test_mc_init_distribution(mc):
    p, s0, _, _ = mc
    b = np.asarray(fx.beta(p))
    np.testing.assert_allclose(s0.theta.std(0) / SIGMA_MC, 1.0, atol=0.03)
    np.testing.assert_allclose(s0.theta_dot.std(0) / (b * SIGMA_MC), 1.0, atol=0.03)
    assert np.all(np.abs(_corr(s0.theta, s0.theta_dot)) < 0.03)
    c = np.corrcoef(s0.theta.T)  # axes independent
    assert np.all(np.abs(c[np.triu_indices(3, 1)]) < 0.03)


def test_mc_stationary_and_autocorrelation(mc):
    p, s0, s_end, th = mc
    b = np.asarray(fx.beta(p))
    # stays stationary: θ std at every 25th step, θ̇ std at the end
    for k in (24, 49, 74, 99):
        np.testing.assert_allclose(th[:, k].std(0) / SIGMA_MC, 1.0, atol=0.03)
    np.testing.assert_allclose(s_end.theta_dot.std(0) / (b * SIGMA_MC), 1.0, atol=0.03)
    # normalised autocorrelation at lag τ ≈ 1/e (state after n steps is th[:, n − 1])
    lag_steps = np.rint(TAU_MC / DT_MC).astype(int)
    rho_tau = np.array([_corr(s0.theta[:, ax], th[:, lag_steps[ax] - 1, ax])
                        for ax in range(3)])
    np.testing.assert_allclose(rho_tau, E_INV, atol=0.02)
    # and at a few other lags against the closed form, from a later origin as well
    for n in (10, 30, 60):
        rho = _corr(th[:, 19], th[:, 19 + n])
        ref = np.asarray(fx.autocorrelation(p, n * DT_MC)) / SIGMA_MC**2
        # 4.5 standard errors of a sample correlation, (1 − ρ²)/√N
        np.testing.assert_array_less(np.abs(rho - ref), 4.5 * (1.0 - ref**2) / np.sqrt(N_MC))
    c = np.corrcoef(th[:, -1].T)
    assert np.all(np.abs(c[np.triu_indices(3, 1)]) < 0.03)


# --- flexure off, jit / vmap ------------------------------------------------------------------

def test_sigma_zero_stays_exactly_zero():
    p = _params([0.0, 1e-3, 0.0], [0.4, 60.0, 5.0])
    d = discretise(p, 0.01)
    assert np.all(np.isfinite(np.asarray(d.phi))) and np.all(np.isfinite(np.asarray(d.chol_q)))
    assert np.all(np.asarray(d.chol_q)[[0, 2]] == 0.0)
    off = discretise(_params([0.0] * 3, [0.4, 60.0, 5.0]), 1.0)
    assert np.all(np.asarray(off.chol_q) == 0.0)
    assert np.all(np.asarray(fx.stationary_cov(_params([0.0] * 3, [1.0] * 3))) == 0.0)

    key = jax.random.PRNGKey(3)

    @jax.jit
    def sim(key):
        s0 = fx.init(p, jax.random.normal(key, (3, 2)))

        def body(s, k):
            return fx.step(d, s, jax.random.normal(jax.random.fold_in(key, k), (3, 2))), None

        return jax.lax.scan(body, s0, jnp.arange(1, 501))[0]

    s = sim(key)
    th, thd = np.asarray(s.theta), np.asarray(s.theta_dot)
    assert np.all(np.isfinite(th)) and np.all(np.isfinite(thd))
    assert th[0] == 0.0 and th[2] == 0.0 and thd[0] == 0.0 and thd[2] == 0.0
    assert th[1] != 0.0


def test_jit_vmap_over_params_and_traced_dt():
    sig = jnp.array([[1e-3, 2e-3, 0.0], [5e-4, 1e-4, 3e-3]])
    tau = jnp.array([[0.4, 60.0, 1.0], [2.0, 10.0, 0.5]])
    dts = jnp.array([0.01, 0.7])
    batched = jax.jit(jax.vmap(lambda s, t, dt: fx.discretise(fx.FlexureParams(s, t), dt)))(
        sig, tau, dts)
    for i in range(2):
        ref = discretise(fx.FlexureParams(sig[i], tau[i]), float(dts[i]))
        np.testing.assert_allclose(np.asarray(batched.phi[i]), np.asarray(ref.phi), rtol=1e-14)
        np.testing.assert_allclose(np.asarray(batched.chol_q[i]), np.asarray(ref.chol_q),
                                   rtol=1e-14)
    assert batched.phi.shape == (2, 3, 2, 2) and batched.chol_q.dtype == jnp.float64
