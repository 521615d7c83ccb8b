"""The specific-force row's R against the noise its residual actually has.

At the true error state x (the engine's record hook gives it per epoch) the residual
z − h(x) of the vel_sf rows is the measurement noise alone, so its variance per axis must be
the diagonal of R (SI units: m/s² for the specific-force rows). With the paper's 15 m lever
arm compensated, that noise has three parts: the accelerometers' white noise, the flexure
arm's θ̈ over the interval (integrated model) and the master body-rate outputs' noise in the
arm's angular acceleration (ω_k − ω_{k−1})/T × r₀ (``specific_force.arm_rate_noise``, ≈ 1.4e-3
m/s², which R lacked: the residual's variance was 1.8× R on the y and z axes). A differenced
noise has lag-one correlation −½ of its variance; the test checks that too, as the
signature of where the term comes from.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from tacmc.api import compose
from tacmc.mc import engine

N, T = 32, 30.0


def _residuals(overrides):
    _, s = compose(["installation=paper", "matching=vel_sf", f"chain.duration_s={T}",
                    f"filter.chunk_s={T}", *overrides])

    def record(e, gain, x_meas, x_next, err, p_prior):
        return e.z - e.hx(x_meas), jnp.diag(e.r)

    aux = engine.run_recorded(s, record, N, seed=3).aux
    res, r_diag = (a[:, 10:, 3:] for a in aux)
    return res, r_diag


def test_the_specific_force_residual_at_the_truth_has_the_variance_r_gives_it():
    res, r_diag = _residuals([])
    ratio = (res**2).mean(axis=(0, 1)) / r_diag.mean(axis=(0, 1))
    print("residual variance / R:", ratio)
    # ~9000 samples per axis: the ratio's standard error is ≈ 2 %
    np.testing.assert_allclose(ratio, 1.0, atol=0.08)
    assert np.all(np.abs(res.mean(axis=(0, 1))) < 1e-4)  # no systematic part (m/s²)


def test_without_the_lever_arm_the_residual_is_white():
    """No arm, no arm terms: what is left is the accelerometers' white noise, uncorrelated
    from one epoch to the next; with the arm, the lag-one correlation of the differenced
    rate noise shows (−0.1 to −0.2 on the axes across r₀)."""
    res, _ = _residuals(["chain.errors.lever_arm_m=[0,0,0]"])
    lag1 = (res[:, 1:] * res[:, :-1]).mean(axis=(0, 1)) / (res**2).mean(axis=(0, 1))
    assert np.all(np.abs(lag1) < 0.05), lag1
    res, _ = _residuals([])
    lag1 = (res[:, 1:] * res[:, :-1]).mean(axis=(0, 1)) / (res**2).mean(axis=(0, 1))
    assert lag1.min() < -0.08, lag1


def test_the_noise_the_row_shares_with_the_state_is_the_cross_covariance_the_filter_carries():
    """The row's noise at the truth against the true error state's process noise over the
    same interval, w_k = x_k − Φ x_{k−1}: their correlation is 0.2–0.7 for δv (the slave
    accelerometer's noise, in δv and in z_f) and for θ, θ̇ (the flexure step's noise, in
    them and in the θ̈ × r₀ term), and E[w vᵀ] must be the C = E[e⁻ vᵀ] the filter carries
    (vel_sf's default, shared_noise=auto → all). Compared in correlation units; the
    sampling error of ~9000 pairs is ≈ 0.01."""
    _, s = compose(["installation=paper", "matching=vel_sf", f"chain.duration_s={T}",
                    f"filter.chunk_s={T}"])
    assert s.filter.shared_noise == "all"

    def record(e, gain, x_meas, x_next, err, p_prior):
        return e.z - e.hx(x_meas), x_meas, x_next, e.phi, e.cross

    v, x_meas, x_next, phi, cross = engine.run_recorded(s, record, N, seed=3).aux
    w = engine.process_noise(x_meas, x_next, phi)[:, 10:]
    v, cross = v[:, 10:, 3:], cross[:, 10:, :, 3:]  # the specific-force rows
    emp = np.einsum("nti,ntj->ij", w, v) / (w.shape[0] * w.shape[1])
    scale = np.outer(np.sqrt((w**2).mean(axis=(0, 1))), np.sqrt((v**2).mean(axis=(0, 1))))
    lay = engine.build(s).layout
    rows = np.r_[lay.sl("dv"), lay.sl("theta"), lay.sl("theta_dot")]
    corr_emp = emp[rows] / scale[rows]
    corr_model = cross.mean(axis=(0, 1))[rows] / scale[rows]
    print("empirical:\n", corr_emp.round(3), "\nmodel:\n", corr_model.round(3))
    assert np.abs(corr_emp).max() > 0.5  # strongly shared, so the check means something
    np.testing.assert_allclose(corr_model, corr_emp, atol=0.04)


def test_the_masters_specific_force_error_follows_the_model_the_filter_propagates():
    """∇_m (the master accelerometers' bias) changes by its bias instability's Q, and its
    scale factor and misalignment, δA_m, are constants: at the truth var(w)/Q of ∇_m is ≈ 1
    and δA_m's w is zero. With (A − I) f̄^m lumped into one 3-state error, as before the δA_m
    states, the sway's turning f̄^m made its per-epoch change 76–119× the Q (measured)."""
    _, s = compose(["installation=paper", "matching=vel_sf", f"chain.duration_s={T}",
                    f"filter.chunk_s={T}"])

    def record(e, gain, x_meas, x_next, err, p_prior):
        return x_meas, x_next, e.phi, e.qd

    x_meas, x_next, phi, qd = engine.run_recorded(s, record, N, seed=3).aux
    w = engine.process_noise(x_meas, x_next, phi)[:, 10:]
    lay = engine.build(s).layout
    nm = lay.sl("nabla_m")
    q = np.diagonal(qd[:, 10:], axis1=-2, axis2=-1)[..., nm].mean(axis=(0, 1))
    ratio = (w[..., nm] ** 2).mean(axis=(0, 1)) / q
    print("var(w)/Q of ∇_m:", ratio)
    # ~9000 samples per axis (≈ 2 % sampling error); measured 0.96–1.02
    np.testing.assert_allclose(ratio, 1.0, atol=0.15)
    for g in ("dA_m_x", "dA_m_y", "dA_m_z"):
        w_g = w[..., lay.sl(g)]
        assert np.all(np.abs(w_g) < 1e-15), (g, np.abs(w_g).max())
