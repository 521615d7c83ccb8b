"""Validation of a study cell before any compute: the chain, the filter, the matching
scheme, and the settings that only make sense together.

Every problem raises :class:`tacmc.schema.ConfigError` with one line naming the key, its value
and what is allowed. Filters and channels are checked through their plugins
(:data:`tacmc.filters.FILTERS`, :data:`tacmc.matching.CHANNELS`): an unknown name is an
error, never a fallback.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from tacmc import filters, matching
from tacmc.filters import error_model
from tacmc.schema import ConfigError, Study, validate


def _positive(key, v):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v <= 0:
        raise ConfigError(f"filter.{key}={v!r}: must be a finite number > 0")


def _whole(a, b):  # a / b a whole number, up to floating point
    k = a / b
    return abs(k - round(k)) <= 1e-6


def layout_of(f):
    """The error-state layout of a filter configuration."""
    return error_model.layout_of(f)


def resolved(s: Study) -> Study:
    """The study with the filter keys set to ``auto`` (``model``, ``bias_states``,
    ``master_bias_states``, ``master_accel_bias_states``, ``master_attitude_states``,
    ``rate_h``, ``shared_noise``)
    replaced by the most honest choice the scheme and the filter allow
    (``model=honest``, the command line's default; docs/filter.md, "How honest is each
    set-up"):

    * ``model=auto``: ``integrated`` (the flexure-induced lever arm in the velocity and
      specific-force rows) where the scheme has either channel, else ``rigid``;
    * ``bias_states=auto``: true;
    * ``master_accel_bias_states=auto``: true where the slave's biases are states, the scheme
      has a specific-force channel and the master is a strapdown INS: that row measures the
      slave's accelerometer bias against the master's specific-force error, and with the
      slave's alone it is 5× overconfident in the vertical (docs/filter.md); else false;
    * ``rate_h=auto``: ``increment`` with the master's gyro-bias states
      (``master_bias_states=true``) where the scheme has a rate and a velocity channel
      (with an attitude channel too, vel_rate_att, the engine leaves the attitude row out:
      it reads the same two INS attitudes whose change the increment row measures, and used
      beside it the same data twice left μ and θ 13–50× overconfident; without
      the velocity row, rate_sf, the increment row leaves μ, θ 1.7–5.9× overconfident where
      the nominal row has them right), the master is a strapdown INS and the filter carries
      P and the noise cross-covariance, with no latency state (kf, fmkf, and ukf, ssukf on
      either misalignment model: the row is linearised at the estimate, which the closed
      loop keeps within arcseconds of the truth once the heading is found; measured at the
      default's 40′ mounting and at a ±30° heading, docs/filter.md); else ``nominal``;
    * ``master_attitude_states=auto``: true where the scheme has an attitude channel, the
      master is a strapdown INS and the rate row (if any) is not in increment form (which
      models the master's drift over each interval itself): the
      attitude row compares the slave with the master's own drifting attitude (a random walk
      of ≈ 2″ over 600 s for the navigation grade, against the row's 1″ noise); else false;
    * ``master_bias_states=auto``: true where the rate row is in increment form or the
      master's attitude error is a state (its bias drives it), else false;
    * ``shared_noise=auto``: ``all`` where the scheme has a specific-force row and no rate
      row (vel_sf: the slave accelerometer's noise and the flexure step's are in the row and
      in δv, θ, θ̇ at once, with correlations of 0.2–0.7; carrying them took vel_sf's NEES
      inside its band from 39 % to 64 % of the times), else ``none`` (beside the nominal
      rate row the shared gyro noise makes the filter diverge, rate_sf; the increment row
      carries its own).

    The increment conditions are those under which :func:`validate_study` accepts the form,
    so a resolved study is validated like any other. Other values, an explicit true or false
    included, pass through unchanged."""
    f = s.filter
    keys = ("model", "rate_h", "bias_states", "master_bias_states", "master_accel_bias_states",
            "master_attitude_states", "shared_noise")
    if not any(_auto(getattr(f, k)) for k in keys):
        return s
    names = set(matching.scheme_channels(f))
    changes = {}
    if _auto(f.model):
        changes["model"] = "integrated" if {"velocity", "specific_force"} & names else "rigid"
    if _auto(f.bias_states):
        changes["bias_states"] = True
    if _auto(f.master_accel_bias_states):
        changes["master_accel_bias_states"] = (
            changes.get("bias_states", f.bias_states) is True
            and "specific_force" in names and s.chain.master.type == "strapdown")
    plugin = filters.FILTERS.get(f.name)
    carries = plugin is not None and plugin.cross_covariance and plugin.covariance
    if _auto(f.rate_h):
        fits = (carries and {"rate", "velocity"} <= names
                and s.chain.master.type == "strapdown" and not f.delay_state)
        changes["rate_h"] = "increment" if fits else "nominal"
    if _auto(f.master_attitude_states):
        changes["master_attitude_states"] = (
            "attitude" in names and s.chain.master.type == "strapdown"
            and changes.get("rate_h", f.rate_h) != "increment")
    if _auto(f.master_bias_states):
        changes["master_bias_states"] = (
            changes.get("rate_h", f.rate_h) == "increment"
            or (changes.get("master_attitude_states", f.master_attitude_states) is True
                and s.chain.master.type == "strapdown"))
    if _auto(f.shared_noise):
        changes["shared_noise"] = ("all" if carries and "specific_force" in names
                                   and "rate" not in names else "none")
    return dataclasses.replace(s, filter=dataclasses.replace(f, **changes))


def _auto(v) -> bool:
    return isinstance(v, str) and v == "auto"


def validate_study(s: Study) -> Study:
    """Check the study; returns it. The filter's own options are checked by its plugin."""
    validate(s.chain)
    f = s.filter
    plugin = filters.get(f.name)
    from tacmc.filters import tuning

    allowed = {"misalignment": {"small", "large"},
               "rate_h": {"nominal", "paper", "increment"}, "model": {"rigid", "integrated"},
               "feedback": {"closed", "open"},
               "tuning": set(tuning.PRESETS), "shared_noise": {"none", "flexure", "all"}}
    for key in ("model", "rate_h", "bias_states", "master_bias_states",
                "master_accel_bias_states", "master_attitude_states", "shared_noise"):
        if _auto(getattr(f, key)):
            raise ConfigError(f"filter.{key}='auto': is chosen by tacmc.mc.study.resolved(study) "
                              "(the command line and tacmc.run call it); resolve the study "
                              "first or name the value")
    for key, values in allowed.items():
        if getattr(f, key) not in values:
            raise ConfigError(f"filter.{key}={getattr(f, key)!r}: must be one of "
                              f"{sorted(values)}")
    for key in ("lever_arm_compensation", "bias_states", "lever_arm_states", "delay_state",
                "master_bias_states", "master_accel_bias_states", "master_attitude_states"):
        if not isinstance(getattr(f, key), bool):
            raise ConfigError(f"filter.{key}={getattr(f, key)!r}: must be true or false")
    for key in ("store_every_s", "chunk_s", "converged_arcmin", "p0_sigma_scale",
                "mu_prior_scale"):
        _positive(key, getattr(f, key))
    dt = 1.0 / s.chain.filter_rate_hz
    for key in ("store_every_s", "chunk_s"):
        if not _whole(getattr(f, key), dt):
            raise ConfigError(f"filter.{key}={getattr(f, key)}: must be a whole number of "
                              f"filter intervals ({dt} s)")
    if f.chunk_s < s.chain.duration_s and not _whole(s.chain.duration_s, f.chunk_s):
        raise ConfigError(f"filter.chunk_s={f.chunk_s}: must divide chain.duration_s="
                          f"{s.chain.duration_s}")
    if not _whole(min(f.chunk_s, s.chain.duration_s), f.store_every_s):
        raise ConfigError(f"filter.store_every_s={f.store_every_s}: must divide filter.chunk_s")

    problems = matching.check_scheme(f.matching, matching.scheme_channels(f))
    if problems:
        raise ConfigError(problems[0])
    chans = matching.channels_of(matching.scheme_channels(f))
    names = [c.name for c in chans]
    if s.chain.master.type == "platform":
        need = [c.name for c in chans if c.needs_master_imu]
        if need:
            raise ConfigError(f"filter.matching={f.matching!r}: channel(s) {need} need the "
                              "master's inertial-sensor outputs, which "
                              "chain.master.type='platform' does not provide; use vel or "
                              "vel_att")
    if f.rate_h == "paper" and "rate" not in names:
        raise ConfigError(f"filter.rate_h='paper': the paper's rate-row H needs a rate channel, "
                          f"which filter.matching={f.matching!r} does not have; use "
                          f"filter.rate_h=nominal or a matching with rate")
    if f.rate_h == "increment":
        why = None
        if "rate" not in names:
            why = f"needs a rate channel, which filter.matching={f.matching!r} does not have"
        elif not (plugin.cross_covariance and plugin.covariance):
            why = (f"its row has noise correlated with the process noise, which "
                   f"filter.name={f.name!r} does not carry")
        elif f.delay_state:
            why = "its row has no latency column: needs filter.delay_state=false"
        if why:
            raise ConfigError(f"filter.rate_h='increment': {why}; use filter.rate_h=nominal")
    if f.model == "integrated" and not {"velocity", "specific_force"} & set(names):
        raise ConfigError(f"filter.model='integrated': the integrated flexure + lever-arm model "
                          f"acts on the velocity and specific-force rows, neither of which "
                          f"filter.matching={f.matching!r} has; use model=rigid or a matching "
                          f"with vel or sf")
    if f.master_bias_states and (s.chain.master.type == "platform"
                                 or not ("rate" in names or f.master_attitude_states)):
        raise ConfigError("filter.master_bias_states=true: the master's gyro bias is seen by "
                          "the rate row of a strapdown master, or through its attitude error "
                          "by the attitude row; needs a matching with rate, or "
                          "filter.master_attitude_states=true, and "
                          "chain.master.type=strapdown, or false")
    if f.master_attitude_states:
        why = None
        if "attitude" not in names:
            why = (f"is seen by the attitude row only, which filter.matching={f.matching!r} "
                   "does not have")
        elif s.chain.master.type != "strapdown":
            why = ("models a strapdown master; a platform master's drift follows its Schuler "
                   "loops (chain.master.type=platform)")
        elif f.rate_h == "increment":
            why = ("is modelled by the increment rate row over each interval, and beside "
                   "that row the attitude row is not used (it reads the same INS attitudes); "
                   "use filter.rate_h=nominal")
        if why:
            raise ConfigError(f"filter.master_attitude_states=true: the master's attitude error "
                              f"{why}; or false")
    if f.master_accel_bias_states and "specific_force" not in names:
        raise ConfigError("filter.master_accel_bias_states=true: the master's specific-force "
                          "error is seen by the specific-force row only; needs a matching "
                          f"with sf (filter.matching={f.matching!r} has {names}), or false")
    if f.lever_arm_states and not f.lever_arm_compensation:
        raise ConfigError("filter.lever_arm_states=true: the states estimate the survey error "
                          "of the compensated arm; needs filter.lever_arm_compensation=true")
    no_row = [c.name for c in chans if c.delay_row is None]
    if f.delay_state and no_row:
        rows = sorted(n for n, c in matching.CHANNELS.items() if c.delay_row)
        raise ConfigError(f"filter.delay_state=true: the latency state has rows in the "
                          f"channels {rows} only; filter.matching={f.matching!r} has "
                          f"{no_row}; use vel, vel_rate or rate")
    if f.delay_state and f.feedback != "closed":
        raise ConfigError("filter.delay_state=true: needs filter.feedback=closed (Δ̂ is fed "
                          "back into the filter's own read delay)")
    if f.misalignment == "large" and not plugin.large_misalignment:
        able = sorted(n for n, p in filters.FILTERS.items() if p.large_misalignment)
        raise ConfigError(f"filter.misalignment='large': the nonlinear large-misalignment model "
                          f"needs a filter that runs it (a sigma-point filter), filter.name one of "
                          f"{able} "
                          f"(filter.name={f.name!r} uses the linear model)")
    if f.shared_noise != "none" and not plugin.cross_covariance:
        raise ConfigError(f"filter.shared_noise={f.shared_noise!r}: filter.name={f.name!r} "
                          f"treats process and measurement noise as independent; use "
                          f"filter.shared_noise=none with it")
    opts = filters.options(plugin, f.options)
    if plugin.validate is not None:
        plugin.validate(s, opts, layout_of(f))
    # rate_h=paper with feedback=closed is accepted: φ then stays open-loop (the engine).
    # Lever-arm compensation with a platform master uses the slave's own rate through the
    # nominal mounting (the platform outputs no body rate).
    return s
