"""The default study, ``python -m tacmc`` (``model=honest``, with vel_rate and the KF: the
integrated model with the slave's and the master's gyro biases as states and the increment
rate row, 24 states; ``installation=fleet``, μ drawn per realisation from the filter's
prior): its σ is the error's, checked on a short Monte Carlo (docs/filter.md, "How honest is
each set-up"). With the paper's 15-state model (``model=rigid``) the same check fails by far
(φ RMS/σ 1.7–3.1)."""

from __future__ import annotations

import numpy as np

from tacmc import results
from tacmc.api import compose
from tacmc.mc import engine

N, T = 128, 60.0  # the ratio's standard error ≈ 1/√(2N) = 6 %: the band is ±3σ wide


def test_the_default_study_is_honest():
    _, s = compose([f"chain.duration_s={T}", f"filter.chunk_s={T}"])
    assert s.chain.errors.mu_sigma_arcmin == [20.0, 40.0, 10.0]  # a fleet of installations
    assert s.filter.master_bias_states and s.filter.rate_h == "increment"
    assert s.filter.model == "integrated" and s.filter.bias_states
    # the default is the explicit honest set-up, value for value
    assert s == compose(["model=integrated_bias_master", f"chain.duration_s={T}",
                         f"filter.chunk_s={T}"])[1]
    r = engine.run(s, N, 0, progress=False)
    assert not r["diverged"].any()
    e, sg = r["err"][:, -1], r["sigma"][:, -1]
    ratio = np.sqrt(np.mean(e**2, axis=0) / np.mean(sg**2, axis=0))
    q = list(r["quantities"])
    checked = {n: float(ratio[q.index(n)]) for n in q if n.split("_")[0] in ("phi", "mu")
               or n in ("theta_x", "theta_y", "theta_z")}
    assert len(checked) == 9
    print({k: round(v, 3) for k, v in checked.items()})
    for name, v in checked.items():
        assert 0.8 <= v <= 1.25, (name, v, checked)
    # the mean NEES over the stored times after 20 s: within 10 % of its degrees of freedom
    ns = results.nees_summary(r["nees"], ~r["diverged"], dof=r["dof"])
    late = ns["mean"][r["t_s"] > 20.0]
    print("mean NEES", float(late.mean()), "dof", r["dof"])
    assert abs(late.mean() / r["dof"] - 1.0) < 0.10, (late.mean(), r["dof"])


def test_the_nees_after_the_reset_is_the_one_of_the_reset_p():
    """With the increment row the engine turns P through the φ reset (P ← G P Gᵀ) after the
    update; the NEES it stores is that of the P after the reset, the P whose σ it stores,
    bit for bit (not the update's factor of the P before it)."""
    import jax

    from tacmc.filters import kalman

    _, s = compose(["chain.duration_s=1", "filter.chunk_s=1"])
    assert s.filter.rate_h == "increment"
    eng = engine.build(s)
    real = eng.chain.draw(jax.random.key(2))
    c = eng.chain.init(real)
    f = eng.filter_init(c)
    step = jax.jit(lambda c, j, d: eng.chain.epoch(real, c, j, d))
    filt = jax.jit(lambda f, c, out: eng.filter_epoch(real, f, c, out))
    check = jax.jit(eng.stored_check)
    nees = jax.jit(kalman.nees)
    for j in range(6):
        c, out = step(c, j, f.delay_hat)
        f, c, err, sigma, _ = filt(f, c, out)
        f, ne = check(f, err)
        assert not bool(f.state.diverged)
        np.testing.assert_array_equal(sigma, np.sqrt(np.diag(f.state.p)))
        np.testing.assert_array_equal(ne, nees(err, f.state.p))


def test_the_default_specific_force_cell_is_consistent_axis_by_axis():
    """vel_sf with the default model (24 states: the slave's biases and the master's
    specific-force error, the integrated row linearised at the estimate): every φ, μ, θ, ∇
    RMS/σ near 1 (measured 0.98–1.20 here) and the final mean NEES 1.10× its dof — where the
    row at first order with the 15 rigid states is 7.6× (docs/filter.md, "Specific-force
    row")."""
    t = 120.0
    _, s = compose(["matching=vel_sf", f"chain.duration_s={t}", f"filter.chunk_s={t}"])
    assert s.filter.master_accel_bias_states and s.filter.bias_states
    r = engine.run(s, N, 0, progress=False)
    assert not r["diverged"].any()
    e, sg = r["err"][:, -1], r["sigma"][:, -1]
    ratio = np.sqrt(np.mean(e**2, axis=0) / np.mean(sg**2, axis=0))
    q = list(r["quantities"])
    checked = {n: float(ratio[q.index(n)]) for n in q
               if n.rsplit("_", 1)[0] in ("phi", "mu", "theta", "nabla")}
    assert len(checked) == 12
    # the ratio's standard error is ≈ 6 % at N = 128
    for name, v in checked.items():
        assert 0.75 <= v <= 1.35, (name, v, checked)
    ns = results.nees_summary(r["nees"], ~r["diverged"], dof=r["dof"])
    assert ns["mean"][-1] / r["dof"] < 1.25, (ns["mean"][-1], r["dof"])
