"""Values that pass the schema's checks yet lie outside what the models are good for.

:func:`check` looks at one cell's configuration after validation and

* raises :class:`tacmc.schema.ConfigError` (one line: the key, its value, why the model is
  invalid there, what to use) where a model is known not to hold — μ or the flexure angle
  tens of degrees when every filter takes them as small angles, the linear small-angle
  error model at an initial attitude error of a right angle or more, a lever arm so long that
  the master's and the slave's navigation frames differ by arcminutes, a delay line longer
  than the run so that the filter never updates;
* returns warnings (one line each) for values no ship shows but the models still compute:
  a lever arm longer than any ship, μ or flexure of degrees, the linear KF at an initial
  attitude error of more than a few degrees (its results are then expected to be
  inconsistent), sway beyond capsizing.

The thresholds are physical, not statistical; each message says which rule fired.
"""

from __future__ import annotations

import math

from tacmc.schema import ConfigError

EARTH_RADIUS_M = 6.378137e6
ARCMIN_PER_DEG = 60.0

# μ and θ enter every filter's model (and the large-misalignment attitude channel) to first
# order: beyond this the model does not hold, below it but above WARN_SMALL_DEG it is poor
REFUSE_SMALL_DEG = 30.0
WARN_SMALL_DEG = 5.0
# the linear (misalignment=small) error model of φ: a right angle is meaningless for it
REFUSE_LINEAR_PHI_DEG = 90.0
# a lever arm: longer than any ship (warn); nav frames apart by > ~5′ (refuse)
WARN_ARM_M = 500.0
REFUSE_ARM_M = 1.0e4
WARN_SWAY_DEG = 45.0  # pitch / roll / yaw sway amplitude beyond capsizing
WARN_HEAVE_M = 30.0
WARN_SPEED_MPS = 30.0  # about 58 kn
# the work of a cell: µs per realisation and IMU step on one core (the default chain in the
# study, docs/speed.md: 0.6–0.8) and per sway harmonic of each axis in that step (its sine,
# cosine and their derivatives: a few multiply-adds each); said above WARN_CORE_HOURS per
# core of this machine; the sway parameters (amplitude, frequency, phase of every harmonic
# of every realisation, float64, held for the whole run) refused beyond MEMORY_SHARE of it
CORE_US_PER_STEP = 0.8
CORE_US_PER_HARMONIC = 0.01
WARN_CORE_HOURS = 2.0
MEMORY_SHARE = 0.5


def _scheme_channels(f) -> list:
    from tacmc import matching

    return list(matching.scheme_channels(f))


def _norm(v) -> float:
    return math.sqrt(sum(float(x) ** 2 for x in v))


def _vec(v) -> str:
    return "[" + ",".join(f"{float(x):g}" for x in v) + "]"


def check(app) -> list:
    """Warnings (one line each) for the cell ``app`` (an :class:`tacmc.schema.AppConfig`);
    ConfigError where its models are known to be invalid."""
    ch, f = app.chain, app.filter
    e = ch.errors
    warnings = []

    # μ: the fixed part plus 3σ of its spread, as a rotation angle
    mu_deg = (_norm(e.mu_arcmin) + 3.0 * _norm(e.mu_sigma_arcmin)) / ARCMIN_PER_DEG
    # flexure θ: a Gauss–Markov angle of σ per axis, 3σ
    th_deg = 3.0 * _norm(e.flexure_sigma_arcmin) / ARCMIN_PER_DEG
    mu_key, mu_val = ("chain.errors.mu_arcmin", e.mu_arcmin) \
        if _norm(e.mu_arcmin) >= 3.0 * _norm(e.mu_sigma_arcmin) \
        else ("chain.errors.mu_sigma_arcmin", e.mu_sigma_arcmin)
    for key, value, deg, what in (
            (mu_key, _vec(mu_val), mu_deg,
             "the installation misalignment μ (chain.errors.mu_arcmin + 3 "
             "chain.errors.mu_sigma_arcmin)"),
            ("chain.errors.flexure_sigma_arcmin", _vec(e.flexure_sigma_arcmin), th_deg,
             "3σ of the flexure angle θ")):
        if deg > REFUSE_SMALL_DEG:
            raise ConfigError(
                f"{key}={value}: {what} reaches {deg:.3g}°; every filter's model takes it as "
                f"a small angle (first order), invalid beyond {REFUSE_SMALL_DEG:g}°; "
                f"allowed: up to {REFUSE_SMALL_DEG * ARCMIN_PER_DEG:g}′ (a real mounting or "
                "hull flexure is arcminutes)")
        if deg > WARN_SMALL_DEG:
            warnings.append(
                f"{key}={value}: {what} reaches {deg:.3g}°, more than the "
                f"{WARN_SMALL_DEG:g}° where its first-order model still holds well: expect an "
                "inconsistent filter")

    # the slave's initial attitude error φ₀ under the linear error model
    bound = (1.0 if ch.slave_att_error_dist == "uniform" else 3.0) * _norm(ch.slave_att_error_deg)
    if f.misalignment == "small":
        if bound >= REFUSE_LINEAR_PHI_DEG:
            raise ConfigError(
                f"chain.slave_att_error_deg={_vec(ch.slave_att_error_deg)}: an initial slave "
                f"attitude error of up to {bound:.3g}° with filter.misalignment='small', whose "
                f"linear small-angle model of φ is meaningless at {REFUSE_LINEAR_PHI_DEG:g}° or "
                "more; allowed: filter=ukf or filter=ssukf (filter.misalignment=large), or a "
                "smaller error")
        if bound > WARN_SMALL_DEG:
            warnings.append(
                f"chain.slave_att_error_deg={_vec(ch.slave_att_error_deg)}: an initial slave "
                f"attitude error of up to {bound:.3g}° with filter.name={f.name!r} on the "
                f"linear small-angle model (filter.misalignment='small'), which holds to a few "
                "degrees: expect an inconsistent filter (filter=ukf or ssukf runs the "
                "nonlinear model)")

    arm = _norm(e.lever_arm_m) + 3.0 * _norm(e.lever_arm_sigma_m)
    if arm > REFUSE_ARM_M:
        raise ConfigError(
            f"chain.errors.lever_arm_m={_vec(e.lever_arm_m)}: a lever arm of {arm:.3g} m puts "
            f"the slave's navigation frame {arm / EARTH_RADIUS_M * 180 / math.pi * 60:.3g}′ "
            "from the master's, which every filter takes as the same frame; allowed: at most "
            f"{REFUSE_ARM_M:g} m (a ship is at most a few hundred metres)")
    if arm > WARN_ARM_M:
        warnings.append(f"chain.errors.lever_arm_m={_vec(e.lever_arm_m)}: a lever arm of "
                        f"{arm:.3g} m, longer than any ship ({WARN_ARM_M:g} m)")

    latency = f.delay_state or e.delay_s > 0 or e.delay_jitter_s > 0
    dt = 1.0 / ch.filter_rate_hz
    if latency and e.max_delay_s + dt >= ch.duration_s:
        raise ConfigError(
            f"chain.errors.max_delay_s={e.max_delay_s:g}: with a latency the filter makes no "
            f"update before max_delay_s + one filter interval, which is not before the end of "
            f"chain.duration_s={ch.duration_s:g}: nothing would be estimated; allowed: a "
            "max_delay_s a little above chain.errors.delay_s + 4σ jitter, well below the "
            "duration")

    # the specific-force row measures the slave's accelerometer bias against the master's
    # specific-force error, and the flexure-induced arm's acceleration, and shares noise with
    # the state: consistent with all of it in the model (the default, model=honest), not
    # with any left out (measured, KF,
    # the paper's case, 256 × 600 s, docs/filter.md "Specific-force row")
    if "specific_force" in _scheme_channels(f):
        missing = []
        if f.model != "integrated":
            missing.append("filter.model=integrated (the flexure-induced lever arm's "
                           "acceleration: with the rigid model and the bias states the final "
                           "NEES is 357× its dof for vel_sf)")
        if not f.bias_states:
            missing.append("filter.bias_states=true (the slave's fixed accelerometer bias "
                           "then sits in z_f as white noise: final NEES 9.8× its dof, φ RMS/σ "
                           "1.7–3.1 for vel_sf)")
        elif not f.master_accel_bias_states:
            missing.append("filter.master_accel_bias_states=true (the master's specific-force "
                           "error is in the reference: φ_y RMS/σ 1.28, final NEES 1.17× its "
                           "dof for vel_sf)")
        if f.shared_noise != "all" and "rate" not in _scheme_channels(f):
            missing.append("filter.shared_noise=all (the slave accelerometer's and the "
                           "flexure step's noise are in the row and in δv, θ, θ̇ at once: "
                           "without them final NEES 1.07× its dof, in its band at 39 % of "
                           "the times, for vel_sf)")
        if missing:
            warnings.append(
                f"filter.matching={f.matching!r}: the specific-force row is consistent only "
                "with the model of model=honest; this set-up lacks " + "; ".join(missing)
                + ": do not trust its σ")

    # the slave's gyro noise declared shared with the nominal rate row: the row then tells
    # the filter φ's increments almost exactly (correlation ≈ 0.98), P becomes near-singular
    # (measured: rate_sf, the paper's case, 256 × 600 s, every realisation diverged; docs/
    # filter.md "Noise shared by the state and a measurement"). The increment row is the
    # exact form and carries its own.
    if (f.shared_noise == "all" and "rate" in _scheme_channels(f)
            and f.rate_h != "increment"):
        warnings.append(
            f"filter.shared_noise='all' with the {f.rate_h} rate row of "
            f"filter.matching={f.matching!r}: the rate row and φ then share the slave gyro's "
            "noise almost exactly and P becomes near-singular (rate_sf: every realisation "
            "diverged, measured); filter.rate_h=increment models that noise exactly, or use "
            "filter.shared_noise=none")

    # beside the increment rate row the engine leaves the attitude row out: both read the
    # same two INS attitudes, and counted twice μ, θ ended 13–50× overconfident (measured;
    # docs/filter.md "The attitude row beside the increment rate row")
    from tacmc import matching

    left_out = matching.measured_channels(f)[1]
    if left_out:
        warnings.append(
            f"filter.matching={f.matching!r} with filter.rate_h='increment': the "
            f"{', '.join(left_out)} row is not used, it reads the same two INS attitudes "
            "whose change the increment row measures; the filter is the one without it "
            "(filter.rate_h=nominal uses both rows, with φ 1.3–1.8× overconfident)")

    warnings += _work(app)
    m = ch.motion
    if ch.motion.sway == "sinusoid" and max(abs(float(a)) for a in m.sway_amp_deg) > WARN_SWAY_DEG:
        warnings.append(f"chain.motion.sway_amp_deg={_vec(m.sway_amp_deg)}: sway beyond "
                        f"{WARN_SWAY_DEG:g}°, more than a ship survives")
    if abs(m.heave_amp_m) > WARN_HEAVE_M:
        warnings.append(f"chain.motion.heave_amp_m={m.heave_amp_m:g}: heave beyond "
                        f"{WARN_HEAVE_M:g} m")
    if abs(m.speed_mps) > WARN_SPEED_MPS:
        warnings.append(f"chain.motion.speed_mps={m.speed_mps:g}: faster than any ship "
                        f"({WARN_SPEED_MPS:g} m/s)")
    return warnings


def _physical_memory() -> float:
    """Bytes of physical memory (inf where the system does not say)."""
    import os

    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):  # pragma: no cover - not POSIX
        return math.inf


def _work(app) -> list:
    """The cell's size against this machine: its sway parameters refused where they would
    not fit in memory (ConfigError naming the key), a warning with the estimated time where
    the IMU loop alone takes hours (realisations × duration × IMU rate steps)."""
    from tacmc.process import _host_cpus

    ch, n = app.chain, int(app.mc.n_realisations)
    m = ch.motion
    harmonics = 3 * (int(m.sway_components) if m.sway == "spectrum" else 1)
    sway_bytes = n * harmonics * 3 * 8.0
    memory = _physical_memory()
    if sway_bytes > MEMORY_SHARE * memory:
        raise ConfigError(
            f"chain.motion.sway_components={m.sway_components}: the sway's parameters of "
            f"{n} realisations (mc.n_realisations) take {sway_bytes / 2**30:.3g} GiB, more "
            f"than {MEMORY_SHARE:.0%} of this machine's {memory / 2**30:.3g} GiB; allowed: "
            "fewer components (a ship's sway spectrum needs tens) or fewer realisations "
            "per run")
    steps = n * float(ch.duration_s) * float(ch.sensors.imu_rate_hz)
    core_s = steps * (CORE_US_PER_STEP + harmonics * CORE_US_PER_HARMONIC) * 1e-6
    cores = max(_host_cpus(), 1)
    hours = core_s / cores / 3600.0
    if hours > WARN_CORE_HOURS:
        return [f"mc.n_realisations={n} × chain.duration_s={ch.duration_s:g} × "
                f"chain.sensors.imu_rate_hz={ch.sensors.imu_rate_hz:g}"
                + (f" with chain.motion.sway_components={m.sway_components}"
                   if m.sway == "spectrum" else "")
                + f": {steps:.3g} realisation-steps of the IMU loop, about {hours:.3g} h on "
                f"the {cores} core(s) here (at {CORE_US_PER_STEP:g} µs per realisation-step "
                "and core, the default chain); it runs, and a complete cell is kept if it "
                "is stopped"]
    return []
