"""The command line's default filter model, ``model=honest``: its ``auto`` values are chosen
from the scheme and the filter (:func:`tacmc.mc.study.resolved`), so every filter × scheme
of the paper's case is a valid cell, and each gets the model the rules name."""

from __future__ import annotations

import dataclasses

import pytest

from tacmc import filters
from tacmc.api import compose
from tacmc.mc.study import resolved, validate_study
from tacmc.schema import ConfigError, Study

SCHEMES = ("vel", "vel_rate", "vel_att", "vel_rate_att", "vel_sf", "rate_sf", "rate", "att")
# the filters that carry P and the noise cross-covariance
CROSS = tuple(n for n, p in filters.FILTERS.items() if p.cross_covariance and p.covariance)


@pytest.mark.parametrize("name", ["kf", "fmkf", "ukf", "ssukf"])
@pytest.mark.parametrize("scheme", SCHEMES)
def test_every_cell_of_the_default_model_is_valid_and_chosen_by_the_rules(name, scheme):
    _, s = compose([f"filter={name}", f"matching={scheme}"])
    f = s.filter
    velocity, rate = scheme.startswith("vel"), "rate" in scheme
    specific_force, attitude = scheme.endswith("sf"), scheme.endswith("att")
    assert f.bias_states is True
    assert f.master_accel_bias_states is specific_force
    assert f.model == ("integrated" if velocity or specific_force else "rigid")
    increment = rate and velocity and name in CROSS
    assert f.rate_h == ("increment" if increment else "nominal")
    # the master's own attitude error, and the bias that drives it, where an attitude row
    # compares the slave with it (a strapdown master); beside the increment row the
    # attitude row is not used, and the increment row models the master's drift itself
    assert f.master_attitude_states is (attitude and not increment)
    assert f.master_bias_states == (increment or attitude)
    assert f.shared_noise == ("all" if specific_force and not rate else "none")
    validate_study(s)


def test_a_platform_master_gets_the_nominal_row():
    _, s = compose(["master=platform", "matching=vel_att"])
    assert (s.filter.rate_h, s.filter.master_bias_states) == ("nominal", False)
    assert s.filter.master_accel_bias_states is False
    assert s.filter.master_attitude_states is False


def test_explicit_values_pass_through_and_auto_is_refused_unresolved():
    _, s = compose(["model=rigid"])
    assert (s.filter.model, s.filter.rate_h, s.filter.bias_states) == ("rigid", "nominal", False)
    assert resolved(s) is s
    raw = Study()
    raw = dataclasses.replace(raw, filter=dataclasses.replace(raw.filter, model="auto"))
    with pytest.raises(ConfigError, match=r"filter.model='auto'.*resolved"):
        validate_study(raw)
    assert resolved(raw).filter.model == "integrated"


@pytest.mark.parametrize("key", ["master_accel_bias_states", "master_bias_states",
                                 "master_attitude_states"])
def test_an_explicit_master_state_choice_beside_the_default_model_is_kept(key):
    """model=honest chooses the master's states by the rules; a user's explicit true or
    false is what runs (it was once overwritten by the rules when the slave's bias states
    or the rate row were chosen)."""
    scheme = {"master_accel_bias_states": "vel_sf", "master_bias_states": "vel_rate",
              "master_attitude_states": "vel_att"}[key]
    chosen = getattr(compose([f"matching={scheme}"])[1].filter, key)
    assert chosen is True  # the rule's choice for this scheme
    _, s = compose([f"matching={scheme}", f"filter.{key}=false"])
    assert getattr(s.filter, key) is False
    assert s.filter.bias_states is True and s.filter.model == "integrated"  # the rest: chosen
    raw = Study()
    raw = dataclasses.replace(raw, filter=dataclasses.replace(raw.filter, **{key: "auto"}))
    with pytest.raises(ConfigError, match=rf"filter.{key}='auto'.*resolved"):
        validate_study(raw)


def test_the_nnkf_weights_say_which_model_they_were_trained_for():
    with pytest.raises(ConfigError, match=r"allowed: model=rigid"):
        compose(["filter=nnkf"])
    study = compose(["filter=nnkf", "model=rigid", "installation=paper"])[1]
    assert study.filter.model == "rigid"


def test_installation_paper_is_one_mounting_and_fleet_draws_it_from_the_prior():
    """installation=paper: the paper's μ in every realisation; installation=fleet (the
    default): μ ~ N(0, σ²) per realisation with σ the paper's magnitudes, which is the prior
    the physical tuning gives the filter (P₀ of μ), checked on 4000 draws."""
    import jax
    import numpy as np

    from tacmc.filters import tuning
    from tacmc.mc import engine
    from tacmc.units import ARCMIN

    paper = np.array([20.0, 40.0, 10.0]) * ARCMIN
    default, fleet = compose([])[1].chain.errors, compose(["installation=fleet"])[1].chain.errors
    assert (default.mu_arcmin, default.mu_sigma_arcmin) == (fleet.mu_arcmin,
                                                          fleet.mu_sigma_arcmin)
    for inst in ("paper", "fleet"):
        _, s = compose([f"installation={inst}"])
        eng = engine.build(s)
        keys = jax.random.split(jax.random.key(5), 4000)
        mu = np.asarray(jax.jit(jax.vmap(lambda k, e=eng: e.chain.draw(k).mount.mu))(keys))
        lay = engine.layout_of(s.filter)
        p0 = np.asarray(tuning.physical(lay, s.chain, 0.1, s.filter).p0_diag)[lay.sl("mu")]
        np.testing.assert_allclose(p0, paper**2, rtol=1e-9)  # the same prior either way
        if inst == "paper":
            np.testing.assert_array_equal(mu, np.broadcast_to(paper, mu.shape))
        else:
            # σ within 6 % (3 standard errors of a std from 4000 draws), mean within 3 σ/√N
            np.testing.assert_allclose(mu.std(axis=0), paper, rtol=0.06)
            assert np.all(np.abs(mu.mean(axis=0)) < 3 * paper / np.sqrt(len(mu)))


def test_the_large_model_takes_the_increment_row_at_a_large_heading_too():
    """ukf on the large-misalignment model: the increment row at the default's initial
    attitude (the 40′ mounting) and at a ±30° heading (measured there: NEES in band at 61 %
    of the times against 0 % with the nominal row, docs/filter.md); an explicit choice is
    kept."""
    assert compose(["filter=ukf"])[1].filter.rate_h == "increment"
    f = compose(["filter=ukf", "scenario=moored_large_heading"])[1].filter
    assert (f.misalignment, f.rate_h, f.master_bias_states) == ("large", "increment", True)
    f = compose(["filter=ukf", "scenario=moored_large_heading",
                 "filter.rate_h=nominal"])[1].filter
    assert f.rate_h == "nominal" and not f.master_bias_states


@pytest.mark.parametrize("overrides, says", [
    (["matching=vel_rate", "filter.master_attitude_states=true"], "attitude row only"),
    (["matching=vel_att", "master=platform", "filter.master_attitude_states=true"],
     "Schuler"),
    (["matching=vel_rate_att", "filter.rate_h=increment", "filter.master_attitude_states=true",
      "filter.master_bias_states=true"], "increment rate row"),
])
def test_master_attitude_states_where_no_row_sees_them_are_refused(overrides, says):
    with pytest.raises(ConfigError, match=rf"master_attitude_states=true.*{says}"):
        validate_study(compose(overrides)[1])
