"""Configuration schema: the chain, the filter, the Monte Carlo and the command line.

The bottom of the package's import graph: plain dataclasses (they double as Hydra
structured-config schemas, conf/) and :class:`ConfigError`. Keys carry their unit in their
name (``_deg``, ``_arcmin``, ``_s``, ``_m``, ``_hz``); conversion to SI happens once, in
:mod:`tacmc.chain`. :func:`validate` checks the chain and raises :class:`ConfigError` with one
line naming the offending key, its value and what is allowed; the filter and the cross-checks
are validated by :func:`tacmc.mc.study.validate_study`, the command line's extra checks by
:mod:`tacmc.cli.app`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any


class ConfigError(ValueError):
    """A configuration value is invalid; the message names the key."""


# Field metadata of a key whose value names a file the cell reads (e.g. NN weights): the
# file's SHA-256 is part of the cell's identity (tacmc.cli.app.config_hash), so that a
# changed file recomputes the cell although the key's value did not change.
INPUT_FILE = {"input_file": True}
_ROOT = Path(__file__).resolve().parents[1]


def resolve_file(path: str) -> Path:
    """A file named by a config value: the path as given (absolute, or relative to the
    working directory), or else relative to the project root (where shipped files such as
    ``nnkf_weights/`` live), so that runs from any directory find it."""
    p = Path(path)
    if not p.is_absolute() and not p.is_file():
        root = _ROOT / p
        if root.is_file():
            return root
    return p


@dataclass
class MotionConfig:
    """Ship motion (paper §2 and §7)."""

    kind: str = "moored"  # moored | sailing
    lat_deg: float = 30.0
    lon_deg: float = 120.0
    height_m: float = 0.0
    sway: str = "sinusoid"  # sinusoid (paper eq. 2) | spectrum (sum of sinusoids, eq. 1)
    # [pitch, roll, yaw]; the paper's §7 case: pitch 10°/6 s, roll 12.5°/12 s, yaw 5°/8 s
    sway_amp_deg: list[float] = field(default_factory=lambda: [10.0, 12.5, 5.0])
    sway_period_s: list[float] = field(default_factory=lambda: [6.0, 12.0, 8.0])
    sway_components: int = 8  # per axis, spectrum only
    sway_freq_range_hz: list[float] = field(default_factory=lambda: [0.07, 0.22])
    sway_amp_range_mrad: list[float] = field(default_factory=lambda: [5.0, 37.0])
    random_phase: bool = True  # uniform phases per realisation; False: all phases zero
    heave_amp_m: float = 0.0
    heave_period_s: float = 10.0
    speed_mps: float = 0.0  # sailing only
    course_deg: float = 0.0  # counter-clockwise from north (yaw convention)
    turn_angle_deg: float = 0.0  # positive = counter-clockwise (to port)
    turn_start_s: float = 0.0
    turn_duration_s: float = 60.0


@dataclass
class ErrorFactorConfig:
    """Error factors of the slave relative to the master (docs/guide.md, configuration)."""

    nominal_mounting_deg: list[float] = field(default_factory=lambda: [0.0, 0.0, 60.0])
    mu_arcmin: list[float] = field(default_factory=lambda: [20.0, 40.0, 10.0])
    mu_sigma_arcmin: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    flexure_sigma_arcmin: list[float] = field(default_factory=lambda: [10.0, 10.0, 10.0])
    flexure_tau_s: list[float] = field(default_factory=lambda: [60.0, 60.0, 60.0])
    lever_arm_m: list[float] = field(default_factory=lambda: [10.0, 10.0, 5.0])
    # survey error of the lever arm, 1σ per master axis (m): the true arm of a realisation
    # is lever_arm_m + N(0, σ²); the filter compensates with lever_arm_m
    lever_arm_sigma_m: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    flexure_lever_arm: bool = True  # r(t) = r0 + θ×r0 (paper's integrated model)
    delay_s: float = 0.0  # master-to-slave transmission delay
    delay_jitter_s: float = 0.0  # 1σ, per filter epoch
    max_delay_s: float = 0.2  # delay-line capacity


@dataclass
class SensorConfig:
    master_imu: str = "master_navigation"  # a preset of tacmc.sensors.imu
    slave_imu: str = "paper_slave"
    imu_rate_hz: float = 100.0


@dataclass
class MasterConfig:
    type: str = "strapdown"  # strapdown (high-grade SINS) | platform (no body-rate output)
    platform_grade: str = "platform_navigation"  # a preset of tacmc.nav.platform
    # A ship's master INS is aided (log / GNSS): with "velocity" the strapdown master's
    # velocity and position are reset to truth + N(0, σ²) at every filter epoch, so its
    # velocity error stays at σ instead of growing (10 µg → 0.06 m/s in 600 s free-inertial).
    aiding: str = "velocity"  # velocity | none
    aiding_vel_noise_mps: float = 0.01


@dataclass
class ChainConfig:
    motion: MotionConfig = field(default_factory=MotionConfig)
    errors: ErrorFactorConfig = field(default_factory=ErrorFactorConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    master: MasterConfig = field(default_factory=MasterConfig)
    duration_s: float = 600.0
    filter_rate_hz: float = 10.0
    slave_position: str = "free"  # free | slaved (to master position + lever arm)
    slave_init: str = "from_master"  # from_master (master attitude × nominal mounting) | truth
    # the slave's initial attitude error on top of its initialisation, ENU rotation vector
    # [east, north, up] (deg): Ĉ_s^n(0) = exp(−[φ₀×]) C_init; large values (tens of degrees
    # of heading) are the large-misalignment case of the nonlinear filters. ``uniform``:
    # each component uniform in ±value; ``normal``: each N(0, value²)
    slave_att_error_deg: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    slave_att_error_dist: str = "uniform"  # uniform | normal


@dataclass
class FilterConfig:
    """The alignment filter: which one (``name``, a filter of :mod:`tacmc.filters`), its own
    settings (``options``, the filter's Options dataclass), and what every filter shares —
    the error model, the matching scheme, the tuning and the outputs."""

    name: str = "kf"  # kf | fmkf | ukf | ssukf | nnkf (tacmc.filters.FILTERS)
    options: dict[str, Any] = field(default_factory=dict)  # the named filter's own settings
    matching: str = "vel_rate"  # the scheme's name (conf/matching/<name>.yaml)
    # the scheme's channels, in row order (tacmc.matching); empty: those of
    # conf/matching/<matching>.yaml
    channels: list[str] = field(default_factory=list)
    lever_arm_compensation: bool = True  # rigid lever-arm term removed from z_v (and z_f)
    # nominal (no φ column) | paper (the paper's H, φ open-loop) | increment (the change of
    # the slave's attitude against master × estimated mounting: a delayed-state row whose
    # noise is the master's only, docs/filter.md) | auto (increment with master_bias_states
    # where the scheme and the filter allow it, else nominal: tacmc.mc.study.resolved).
    # Beside the increment row the attitude row is not used: it reads the same INS attitudes
    rate_h: str = "nominal"
    # rigid | integrated (flexure-induced lever arm in the velocity row) | auto (integrated
    # where the scheme has a velocity row, else rigid)
    model: str = "rigid"
    # add slave gyro and accelerometer biases (21 states); auto: true, and where the scheme
    # has a specific-force row the master's specific-force error too (tacmc.mc.study.resolved)
    bias_states: Any = False
    lever_arm_states: bool = False  # add the lever-arm error δr (3, master axes, m)
    # add the master-data latency (1, s): the filter reads its slave data Δ̂ late and
    # estimates the residual (channels with a latency row: velocity, rate)
    delay_state: bool = False
    # add the master's gyro bias (3, master axes, rad/s): the rate row's reference drifts with
    # it (the increment row pins the slave's attitude to the master's to arcseconds); auto:
    # true with the increment rate row (tacmc.mc.study.resolved)
    master_bias_states: Any = False
    # add the master's specific-force error (3, master axes, m/s²): the specific-force row's
    # reference carries its accelerometers' bias, scale factor and misalignment; auto: true
    # with the slave's bias states and a specific-force row (tacmc.mc.study.resolved)
    master_accel_bias_states: Any = False
    # add the master INS's own attitude error (3, ENU, rad), driven by its gyro's random walk
    # and, with master_bias_states, its bias: the attitude row compares the slave with that
    # drifting attitude; auto: true where the scheme has an attitude row, the master is a
    # strapdown INS and the rate row is not the increment one, with master_bias_states
    # (tacmc.mc.study.resolved)
    master_attitude_states: Any = False
    feedback: str = "closed"  # closed (δv, φ fed back into the slave INS) | open
    tuning: str = "physical"  # physical | paper
    # carry the cross-covariance of the state noise with the rate / specific-force
    # measurement noise (the slave's own ARW/VRW and the flexure wander are in both):
    # none | flexure (the flexure step's noise only) | all (+ slave ARW, VRW) | auto (all
    # where the scheme has a specific-force row and no rate row, else none:
    # tacmc.mc.study.resolved)
    shared_noise: str = "none"
    store_every_s: float = 1.0  # decimation of the stored histories
    chunk_s: float = 60.0  # simulated time per compiled chunk (progress, memory)
    converged_arcmin: float = 1.0  # |error| of μ, θ, φ below this until the end = converged
    # scale of the initial σ (1 = the tuning's P₀; 0.1 = a P₀ 100× too small, for studies of
    # a wrong prior)
    p0_sigma_scale: float = 1.0
    # scale of the installation misalignment μ's prior σ (1 = the tuning's: physical takes
    # |μ| + its spread, the paper 1°). A fixed μ is one unknown value, not a draw from the
    # prior: a prior as wide as μ itself shrinks the estimate towards zero by P/P₀ and
    # leaves a conditional bias; a wider prior removes it (docs/filter.md)
    mu_prior_scale: float = 1.0
    # error model: small (the linear model) | large (φ composed as a rotation in the process
    # and the attitude channel: large misalignment; filters with large_misalignment only)
    misalignment: str = "small"


@dataclass
class Study:
    """One study cell's physics and filter."""

    chain: ChainConfig = field(default_factory=ChainConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)


@dataclass
class McConfig:
    n_realisations: int = 256
    seed: int = 0  # base key; realisation i uses fold_in(key(seed), i)


@dataclass
class AppConfig:
    """What ``python -m tacmc`` composes (conf/config.yaml)."""

    chain: ChainConfig = field(default_factory=ChainConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    mc: McConfig = field(default_factory=McConfig)
    scenario: str = "moored"  # label of the scenario group, for the tables
    # the progress line (simulated time, realisation-steps/s, ETA): auto (on a terminal
    # only) | always (also into a pipe or a log file) | never; not part of a cell's identity
    progress: str = "auto"


def _fail(key, value, allowed):
    # Keys are named as on the command line (``chain.`` + the path inside ChainConfig).
    raise ConfigError(f"chain.{key}={value!r}: {allowed}")


def _finite(key, v):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        _fail(key, v, "must be a finite number")


def _positive(key, v):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
        _fail(key, v, "must be a finite number > 0")


def _nonneg(key, v):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
        _fail(key, v, "must be a finite number >= 0")


def _vec3(key, v, check=_finite):
    if not isinstance(v, (list, tuple)) or len(v) != 3:
        _fail(key, v, "must be a list of 3 numbers")
    for i, x in enumerate(v):
        check(f"{key}[{i}]", x)


def _choice(key, v, allowed):
    if v not in allowed:
        _fail(key, v, f"must be one of {sorted(allowed)}")


def _pair(key, v, check=_positive):
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        _fail(key, v, "must be a list [low, high]")
    for i, x in enumerate(v):
        check(f"{key}[{i}]", x)
    if v[0] > v[1]:
        _fail(key, v, "low must not exceed high")


def validate(cfg: ChainConfig) -> ChainConfig:
    """Check every value; raise ConfigError naming the first bad key. Returns cfg."""
    from tacmc.nav import platform
    from tacmc.sensors import imu as sensors  # local: presets live with their models

    m = cfg.motion
    _choice("motion.kind", m.kind, {"moored", "sailing"})
    _finite("motion.lat_deg", m.lat_deg)
    if abs(m.lat_deg) >= 89.0:
        _fail("motion.lat_deg", m.lat_deg, "must be within ±89° (ENU mechanisation)")
    _finite("motion.lon_deg", m.lon_deg)
    _finite("motion.height_m", m.height_m)
    _choice("motion.sway", m.sway, {"sinusoid", "spectrum"})
    _vec3("motion.sway_amp_deg", m.sway_amp_deg, _nonneg)
    _vec3("motion.sway_period_s", m.sway_period_s, _positive)
    if isinstance(m.sway_components, bool) or not isinstance(m.sway_components, int) \
            or m.sway_components < 1:
        _fail("motion.sway_components", m.sway_components, "must be an integer >= 1")
    _pair("motion.sway_freq_range_hz", m.sway_freq_range_hz)
    _pair("motion.sway_amp_range_mrad", m.sway_amp_range_mrad, _nonneg)
    _nonneg("motion.heave_amp_m", m.heave_amp_m)
    _positive("motion.heave_period_s", m.heave_period_s)
    _nonneg("motion.speed_mps", m.speed_mps)
    if m.kind == "moored" and m.speed_mps != 0:
        _fail("motion.speed_mps", m.speed_mps, "must be 0 for chain.motion.kind=moored")
    _finite("motion.course_deg", m.course_deg)
    _finite("motion.turn_angle_deg", m.turn_angle_deg)
    _nonneg("motion.turn_start_s", m.turn_start_s)
    _positive("motion.turn_duration_s", m.turn_duration_s)

    e = cfg.errors
    _vec3("errors.nominal_mounting_deg", e.nominal_mounting_deg)
    _vec3("errors.mu_arcmin", e.mu_arcmin)
    _vec3("errors.mu_sigma_arcmin", e.mu_sigma_arcmin, _nonneg)
    _vec3("errors.flexure_sigma_arcmin", e.flexure_sigma_arcmin, _nonneg)
    _vec3("errors.flexure_tau_s", e.flexure_tau_s, _positive)
    _vec3("errors.lever_arm_m", e.lever_arm_m)
    _vec3("errors.lever_arm_sigma_m", e.lever_arm_sigma_m, _nonneg)
    _nonneg("errors.delay_s", e.delay_s)
    _nonneg("errors.delay_jitter_s", e.delay_jitter_s)
    _positive("errors.max_delay_s", e.max_delay_s)
    if e.delay_s + 4 * e.delay_jitter_s > e.max_delay_s:
        _fail("errors.delay_s", e.delay_s,
              f"delay + 4σ jitter must fit chain.errors.max_delay_s={e.max_delay_s}")

    s = cfg.sensors
    _choice("sensors.master_imu", s.master_imu, set(sensors.presets()))
    _choice("sensors.slave_imu", s.slave_imu, set(sensors.presets()))
    _positive("sensors.imu_rate_hz", s.imu_rate_hz)

    _choice("master.type", cfg.master.type, {"strapdown", "platform"})
    _choice("master.platform_grade", cfg.master.platform_grade, set(platform.presets()))
    _choice("master.aiding", cfg.master.aiding, {"velocity", "none"})
    _nonneg("master.aiding_vel_noise_mps", cfg.master.aiding_vel_noise_mps)

    _positive("duration_s", cfg.duration_s)
    _positive("filter_rate_hz", cfg.filter_rate_hz)
    ratio = s.imu_rate_hz / cfg.filter_rate_hz
    if ratio < 1 or abs(ratio - round(ratio)) > 1e-9:
        hint = ""
        if float(s.imu_rate_hz).is_integer() and s.imu_rate_hz <= 100_000:
            rate = int(s.imu_rate_hz)
            divisors = [d for d in range(1, rate + 1) if rate % d == 0]
            hint = f", e.g. one of {divisors[:12]}" + (" ..." if len(divisors) > 12 else "")
        _fail("filter_rate_hz", cfg.filter_rate_hz,
              f"must divide chain.sensors.imu_rate_hz={s.imu_rate_hz} (IMU samples per epoch "
              f"must be a whole number >= 1){hint}")
    epochs = cfg.duration_s * cfg.filter_rate_hz
    if abs(epochs - round(epochs)) > 1e-6 or round(epochs) < 1:
        _fail("duration_s", cfg.duration_s,
              f"must be a whole number (>= 1) of filter epochs at {cfg.filter_rate_hz} Hz")
    _choice("slave_position", cfg.slave_position, {"free", "slaved"})
    _choice("slave_init", cfg.slave_init, {"from_master", "truth"})
    _vec3("slave_att_error_deg", cfg.slave_att_error_deg, _nonneg)
    _choice("slave_att_error_dist", cfg.slave_att_error_dist, {"uniform", "normal"})
    # |φ₀| must stay below 180° (a rotation vector); normal draws reach 4σ
    reach = (1.0 if cfg.slave_att_error_dist == "uniform" else 4.0) * math.sqrt(
        sum(float(x) ** 2 for x in cfg.slave_att_error_deg))
    if reach >= 180.0:
        _fail("slave_att_error_deg", cfg.slave_att_error_deg,
              f"the initial attitude error must stay below 180° (its {'bound' if reach else ''}"
              f" reaches {reach:.0f}° with slave_att_error_dist={cfg.slave_att_error_dist})")
    return cfg


def from_dict(d: dict, cls=ChainConfig):
    """Build a (nested) config dataclass from a plain dict; unknown keys are rejected."""
    names = {f.name: f for f in fields(cls)}
    kwargs = {}
    for k, v in d.items():
        if k not in names:
            raise ConfigError(f"{cls.__name__}: unknown key {k!r}; allowed: {sorted(names)}")
        default = names[k].default_factory() if callable(names[k].default_factory) else None
        if is_dataclass(default) and isinstance(v, dict):
            kwargs[k] = from_dict(v, type(default))
        else:
            kwargs[k] = v
    return cls(**kwargs)
