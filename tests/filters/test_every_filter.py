"""Every registered filter through the same checks (the way a solver library runs every
solver through its generic tests): a filter is tested by being registered.

* its config file and its Options agree, and an option it does not have is refused;
* on a linear-Gaussian epoch (random Φ, Q_d, H, R, P, an innovation), a filter that
  propagates a covariance gives the textbook Kalman filter's posterior (NumPy, written out
  here: x⁺ = x⁻ + K(z − Hx⁻), P⁺ = (I − KH)P⁻(I − KH)ᵀ + KRKᵀ) — the unscented filters are
  exact on a linear model;
* a short end-to-end study through the engine is finite, undiverged, with σ > 0.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from omegaconf import OmegaConf

from tacmc import filters
from tacmc.filters.base import EpochModel
from tacmc.mc import engine
from tacmc.mc.study import layout_of
from tacmc.schema import ChainConfig, ConfigError, FilterConfig, Study

CONF = Path(__file__).resolve().parents[2] / "conf" / "filter"
NAMES = sorted(filters.FILTERS)


def _conf(name):
    return OmegaConf.to_container(OmegaConf.load(CONF / f"{name}.yaml"), resolve=False)


def _study(name, duration=2.0):
    c = _conf(name)
    opts = {k: v for k, v in (c.get("options") or {}).items()
            if not (isinstance(v, str) and "${" in v)}
    if name == "nnkf":
        # the shipped file, on the library's default setup (not the one it was trained on)
        opts["weights"], opts["allow_other_setup"] = "nnkf_weights/vel_rate.npz", True
    f = FilterConfig(name=name, options=opts, misalignment=c.get("misalignment", "small"),
                     chunk_s=duration)
    return Study(ChainConfig(duration_s=duration), f)


def test_the_registry_holds_the_paper_family():
    assert {"kf", "fmkf", "ukf", "ssukf", "nnkf"} <= set(NAMES)
    with pytest.raises(ConfigError, match=r"filter.name='ekf': must be one of \["):
        filters.get("ekf")


@pytest.mark.parametrize("name", NAMES)
def test_config_file_and_options_agree(name):
    plugin = filters.FILTERS[name]
    c = _conf(name)
    assert c["name"] == name
    fields = {f.name for f in dataclasses.fields(plugin.Options)}
    assert set(c.get("options") or {}) <= fields, (name, c.get("options"), fields)
    plugin.Options()  # every option has a default
    with pytest.raises(ConfigError, match=rf"filter.options.no_such_option: unknown option "
                                          rf"of filter '{name}'"):
        filters.options(plugin, {"no_such_option": 1.0})


def _linear_epoch(n=15, m=6, seed=0):
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((n, n))
    p = a @ a.T / n + np.eye(n)
    phi = np.eye(n) + 0.05 * rng.standard_normal((n, n))
    b = rng.standard_normal((n, n))
    qd = 0.01 * (b @ b.T / n + np.eye(n))
    h = rng.standard_normal((m, n))
    r = np.diag(rng.uniform(0.5, 2.0, m))
    x = rng.standard_normal(n)
    xp = phi @ x
    pp = phi @ p @ phi.T + qd
    s = h @ pp @ h.T + r
    # a small innovation: the fading-memory factor stays 1 (its NIS gate is not passed)
    z = h @ xp + 0.01 * np.linalg.cholesky(s) @ rng.standard_normal(m)
    return x, p, phi, qd, h, r, z


def _textbook_kf(x, p, phi, qd, h, r, z):
    xp, pp = phi @ x, phi @ p @ phi.T + qd
    k = pp @ h.T @ np.linalg.inv(h @ pp @ h.T + r)
    i_kh = np.eye(len(x)) - k @ h
    return xp + k @ (z - h @ xp), i_kh @ pp @ i_kh.T + k @ r @ k.T


@pytest.mark.parametrize("name", NAMES)
def test_linear_gaussian_epoch_is_the_textbook_kalman_filter(name):
    plugin = filters.FILTERS[name]
    if not plugin.covariance:
        pytest.skip(f"{name} propagates no covariance (its gain is learned): no textbook "
                    "posterior to compare with")
    study = _study(name)
    lay = layout_of(study.filter)
    x, p, phi, qd, h, r, z = _linear_epoch(lay.n)
    built = plugin.build(study, filters.options(plugin, study.filter.options), lay)
    def one(x0, p0):
        e = EpochModel(jnp.asarray(1.0), jnp.asarray(phi), jnp.asarray(qd),
                       lambda v: jnp.asarray(phi) @ v, jnp.asarray(z), jnp.asarray(h),
                       jnp.asarray(r), lambda v: jnp.asarray(h) @ v, None, jnp.zeros(3),
                       jnp.zeros(3), jnp.eye(3))
        return built.step(built.init(x0, p0, len(z)), e)

    out = jax.jit(one)(jnp.asarray(x), jnp.asarray(p))
    x_ref, p_ref = _textbook_kf(x, p, phi, qd, h, r, z)
    np.testing.assert_allclose(np.asarray(out.prior.x), phi @ x, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.asarray(out.posterior.x), x_ref, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(np.asarray(out.posterior.p), p_ref, rtol=1e-8, atol=1e-10)
    assert not bool(out.posterior.diverged)


@pytest.mark.parametrize("name", NAMES)
def test_a_short_study_runs_through_the_engine(name):
    r = engine.run(_study(name), 2, seed=1, progress=False)
    assert r["err"].shape == (2, 2, len(r["quantities"]))
    assert np.all(np.isfinite(r["err"])) and np.all(np.isfinite(r["nees"]))
    assert np.all(r["sigma"] > 0) and not r["diverged"].any()
