"""Every registered matching channel through the same checks: a channel is tested by being
registered.

* inverse pair: with ideal sensors, no flexure-induced lever arm and a known slave attitude
  error, the channel's measurement is explained by its rows and the true error state,
  z ≈ H x_true, to first order (the residual is the second-order part, ~|μ + θ| ≈ 1 % here);
* its measurement function hx has H as its Jacobian where the rows linearise, at the prior
  estimate (forward-mode AD); the large-misalignment attitude function at x → 0;
* R > 0, the shapes of z, H and of its cross-covariance and latency rows where it has them.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tacmc import matching
from tacmc.mc import engine
from tacmc.schema import ChainConfig, FilterConfig, Study

NAMES = sorted(matching.CHANNELS)
# first-order models: the residual z − H x_true relative to the largest |z| over the epochs
FIRST_ORDER = 0.03


def _study(name, filt="kf", misalignment="small"):
    ch = ChainConfig(duration_s=2.0, slave_att_error_deg=[0.3, 0.4, 1.5],
                     slave_att_error_dist="normal")
    ch.sensors.master_imu = ch.sensors.slave_imu = "ideal"
    ch.master.aiding = "none"
    ch.errors.flexure_lever_arm = False
    f = FilterConfig(name=filt, matching=name, channels=[name], feedback="open",
                     misalignment=misalignment, chunk_s=2.0,
                     bias_states=True, lever_arm_states=True)
    return Study(ch, f)


def _epochs(study, n=12, at_prior=True):
    eng = engine.build(study)
    key = jax.random.fold_in(jax.random.key(3), 0)
    real = eng.chain.draw(key)
    c = eng.chain.init(real)
    f = eng.filter_init(c)
    step = jax.jit(lambda c, j, d: eng.chain.epoch(real, c, j, d))
    def model(f, out):  # z, H, R and the Jacobian of hx where H is taken
        e = eng.epoch_model(real, f, out)[0]
        # H is the Jacobian where the rows linearise: at the prior estimate Φx̂ (x = 0 for
        # the rows linear in x), or at x → 0 for the large-misalignment attitude function.
        # (A rotation-vector log/exp has no derivative exactly at 0 in floating point.)
        at = e.phi @ f.state.x + 1e-12 if at_prior else jnp.full(eng.layout.n, 1e-9)
        return e.z, e.h, e.r, jax.jacfwd(e.hx)(at)

    model = jax.jit(model)
    filt = jax.jit(lambda f, c, out: eng.filter_epoch(real, f, c, out))
    r_hat = jnp.asarray(study.chain.errors.lever_arm_m, dtype=jnp.float64)
    rows = []
    for j in range(n):
        c, out = step(c, j, f.delay_hat)
        e = model(f, out)
        x_true = engine._truth_state(eng.layout, real, c, out, r_hat, jnp.zeros(()),
                                        eng.dt)
        rows.append((e, x_true))
        f, c, *_ = filt(f, c, out)
    return eng, rows


@pytest.mark.parametrize("name", NAMES)
def test_ideal_sensors_are_explained_by_the_rows(name):
    eng, rows = _epochs(_study(name))
    z = np.array([np.asarray(e[0]) for e, _ in rows[2:]])
    hx = np.array([np.asarray(e[1] @ x) for e, x in rows[2:]])
    scale = np.max(np.abs(z))
    assert scale > 0
    resid = np.max(np.abs(z - hx)) / scale
    assert resid < FIRST_ORDER, (name, resid, scale)


@pytest.mark.parametrize("name", NAMES)
def test_rows_shapes_noise_and_jacobian(name):
    study = _study(name)
    eng, rows = _epochs(study, 3)
    (z, h, r, jac), _ = rows[-1]
    n = eng.layout.n
    assert z.shape == (3,) and h.shape == (3, n) and r.shape == (3, 3)
    assert np.all(np.diag(np.asarray(r)) > 0)
    np.testing.assert_allclose(np.asarray(jac), np.asarray(h), rtol=1e-7, atol=1e-9)
    ch = matching.CHANNELS[name]
    assert ch.delay_row is None or callable(ch.delay_row)
    assert ch.noise_cross is None or callable(ch.noise_cross)


def test_large_misalignment_attitude_function_has_h_as_jacobian():
    study = _study("attitude", filt="ukf", misalignment="large")
    eng, rows = _epochs(study, 3, at_prior=False)
    (z, h, r, jac), _ = rows[-1]
    assert np.max(np.abs(np.asarray(z))) > 1e-3  # a degree-sized attitude error
    # second order at x = 1e-9: ~1e-9
    np.testing.assert_allclose(np.asarray(jac), np.asarray(h), rtol=1e-7, atol=1e-8)


def test_an_unknown_channel_is_refused_not_replaced():
    from tacmc.mc.study import validate_study
    from tacmc.schema import ConfigError

    bad = Study(filter=FilterConfig(matching="mine", channels=["velocity", "speed"]))
    with pytest.raises(ConfigError, match="'speed' .* is no matching channel"):
        validate_study(bad)
    with pytest.raises(ConfigError, match="no such matching scheme"):
        validate_study(Study(filter=FilterConfig(matching="vel_speed")))
