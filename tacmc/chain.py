"""The physical chain, one realisation: truth → error factors → IMUs → master and slave INS.

``build(cfg)`` turns a validated :class:`~tacmc.schema.ChainConfig` into a :class:`Chain`
of pure functions closed over the configuration:

* ``draw(key)`` — one realisation's random draws (sway phases, μ, flexure start, sensor
  constants, platform errors) from its key ``fold_in(base_key, i)``;
* ``init(real)`` — the carry at t = 0;
* ``epoch(real, carry, j)`` — advance one filter epoch (``steps_per_epoch`` IMU steps) and
  return the :class:`EpochOutput` a transfer-alignment filter sees at epoch j, with the
  truth beside it;
* ``run(key, record_every)`` — a whole run, recording every ``record_every``-th epoch.

All of them batch with ``jax.vmap`` over keys and scan over time. The IMU-rate loop is
written on components (:mod:`tacmc.frames.vec`: batched, each component one array over
realisations) and draws its noise inside the step from a counter,
``normals(stream, step, slot)`` (:mod:`tacmc.frames.normals`; the epoch's own normals
from ``(stream, epoch, slot)``), so realisation i is bit-identical in any batch and any
chunking of the time axis.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from tacmc.frames import normals
from tacmc.frames.rotation import dcm_to_quat, quat_mul, rotvec_to_quat
from tacmc.frames.vec import V3
from tacmc.nav import platform, strapdown
from tacmc.schema import ChainConfig, validate
from tacmc.sensors import delay
from tacmc.sensors import imu as sensors
from tacmc.truth import flexure, imu_truth, lever_arm, motion, mounting
from tacmc.units import ARCMIN, DEG, MRAD

# The master's body-rate output at an epoch, ω(t_k) ≈ (3Δθ_k − Δθ_{k−1})/(2h), has from a gyro
# white noise of density q (Δθ noise of variance q h per step, independent) the variance
# (3² + 1²)/4 · q/h: RATE_NOISE_GAIN · q / h ((rad/s)², per axis).
RATE_NOISE_GAIN = 2.5

# Stream tags for fold_in: fixed forever, so adding a stream never changes the others.
_TAG_MOTION, _TAG_MU, _TAG_FLEX, _TAG_IMU, _TAG_PLATFORM, _TAG_NOISE, _TAG_ARM, _TAG_ATT = \
    range(8)


class Realisation(NamedTuple):
    motion: motion.MotionParams
    mount: mounting.Mounting
    flex0: flexure.FlexureState
    master_errors: sensors.ImuErrors
    master_imu0: sensors.ImuState
    slave_errors: sensors.ImuErrors
    slave_imu0: sensors.ImuState
    platform_errors: platform.PlatformErrors
    platform0: platform.PlatformState
    stream: Array  # uint64: the realisation's counter stream of per-step and per-epoch normals
    lever_arm: Array  # (3,) m, master axes: the true arm (surveyed lever_arm_m + its error)
    slave_att_error: Array  # (3,) rad, ENU: the slave's initial attitude error φ₀


class Carry(NamedTuple):
    k: Array  # IMU step index (int) of the carry's time t_k
    node: imu_truth.NodeKinematics  # truth at t_k
    flex: flexure.FlexureState
    master_imu: sensors.ImuState
    slave_imu: sensors.ImuState
    master_ins: strapdown.InsState
    slave_ins: strapdown.InsState
    platform: platform.PlatformState
    # master stream [q(4), v(3), ΣΔθ̃_m (3), ω̂_m (3), ΣΔṽ_m (3)] pushed at the IMU rate
    line: delay.DelayLine
    cum_m: Array  # (6,) running sums of the master's measured [Δθ (rad), Δv (m/s)]
    prev_delayed_cum: Array  # (6,) those sums, delayed, at the last epoch
    # slave stream [v + offset (3), ΣΔθ̃_s (3), ΣΔṽ_s (3)] at the IMU rate, for a filter that
    # reads the slave Δ̂ late (a latency state); a 4-row dummy when not built
    slave_line: delay.DelayLine
    cum_s: Array  # (6,) running sums of the slave's measured [Δθ, Δv]
    # (3,) m/s: sum of the velocity corrections fed back into the slave INS, added to the
    # pushed velocity so that a delayed read minus the current offset is corrected like now
    slave_v_offset: Array


class Loop(NamedTuple):
    """The part of :class:`Carry` the IMU-rate loop advances, as components
    (:mod:`tacmc.frames.vec`); the epoch converts to it and back once per filter epoch."""

    k: Array
    node: imu_truth.Node
    theta: V3  # rad, flexure, slave axes
    theta_dot: V3  # rad/s
    master_imu: sensors.State
    slave_imu: sensors.State
    master_ins: strapdown.Ins
    slave_ins: strapdown.Ins
    platform: platform.PlatformState
    line: delay.DelayLine
    cum_m_th: V3  # rad, running sum of the master's measured Δθ
    cum_m_v: V3  # m/s, and of its Δv
    slave_line: delay.DelayLine
    cum_s_th: V3
    cum_s_v: V3


class EpochOutput(NamedTuple):
    """What the filter sees at a filter epoch, and the truth beside it (SI units)."""

    t: Array  # s
    master_q: Array  # (4,) q_m^n of the (delayed) master solution
    master_v: Array  # (3,) m/s, (delayed) master velocity, ENU
    master_dtheta: Array  # (3,) rad, (delayed) master angle increments summed over the epoch
    master_dv: Array  # (3,) m/s, (delayed) master velocity increments summed over the epoch
    master_rate: Array  # (3,) rad/s, (delayed) master body rate at the epoch (NaN: platform)
    slave_q: Array  # (4,) q_s^n of the slave INS
    slave_v: Array  # (3,) m/s
    slave_llh: Array  # (3,)
    slave_dtheta: Array  # (3,) rad, slave measured angle increments summed over the epoch
    slave_dv: Array  # (3,) m/s, slave measured velocity increments summed over the epoch
    slave_rate: Array  # (3,) rad/s, slave body rate at the epoch from its last two increments
    true_master_c: Array  # (3,3) C_m^n
    true_master_v: Array  # (3,)
    true_master_w: Array  # (3,) rad/s ω_im^m at the epoch
    true_slave_c: Array  # (3,3) C_s^{n_s}
    true_slave_v: Array  # (3,)
    true_slave_llh: Array  # (3,)
    theta: Array  # (3,) rad flexure
    theta_dot: Array  # (3,) rad/s
    mu: Array  # (3,) rad
    delay_s: Array  # s, delay applied to this epoch's master data
    # the slave's velocity and summed increments read slave_delay_s late (= the current
    # ones without a slave delay line); velocity corrected as the slave INS is now
    slave_v_delayed: Array
    slave_dtheta_delayed: Array
    slave_dv_delayed: Array


class Chain(NamedTuple):
    cfg: ChainConfig
    h: float  # IMU interval (s)
    steps_per_epoch: int
    n_epochs: int
    draw: Callable
    init: Callable
    epoch: Callable
    run: Callable
    imu_step: Callable  # (Realisation, Carry, normals (n_step,)) -> Carry: one IMU interval
    # (stream, step k) -> the step's n_step standard normals (a tuple; the chain's own draw)
    step_normals: Callable


class ImuLoop(NamedTuple):
    """What one IMU interval of the chain reads of its configuration (built once by
    :func:`build`; arrays are the configuration's numbers, the rest shapes the program)."""

    h: float  # s, IMU interval
    flex_disc: flexure.FlexureDiscrete  # the flexure's exact step over h
    flexure_lever_arm: bool  # the lever arm moves with the flexure
    master_spec: sensors.ImuSpec
    slave_spec: sensors.ImuSpec
    plat_spec: object  # platform.PlatformSpec of the grade (a platform master)
    plat_disc: object  # its discretisation over h
    is_platform: bool  # the master is a platform INS (no body-rate output)
    slaved: bool  # the slave's position is slaved to the master's + the surveyed arm
    r0: Array  # (3,) m, master axes: the surveyed lever arm
    slave_delay_line: bool  # the slave's stream is pushed for a late read (latency state)
    # the step's normals by group, (count, drawn): flexure | master IMU white, Markov |
    # slave IMU white, Markov | platform output (layout of tacmc.sensors.imu.n_normals)
    step_groups: tuple


class Const(NamedTuple):
    """One realisation's constants as the IMU-rate loop reads them (components)."""

    inst: imu_truth.Installation
    master_errors: sensors.Errors
    slave_errors: sensors.Errors

def constants(real: Realisation) -> Const:
    return Const(imu_truth.installation(real.mount, real.lever_arm),
                 sensors.Errors.of(real.master_errors), sensors.Errors.of(real.slave_errors))

def to_loop(c: Carry) -> Loop:
    return Loop(c.k, imu_truth.Node.of(c.node), V3.of(c.flex.theta),
                V3.of(c.flex.theta_dot), sensors.State.of(c.master_imu),
                sensors.State.of(c.slave_imu), strapdown.Ins.of(c.master_ins),
                strapdown.Ins.of(c.slave_ins), c.platform, c.line,
                V3.of(c.cum_m[:3]), V3.of(c.cum_m[3:]), c.slave_line, V3.of(c.cum_s[:3]),
                V3.of(c.cum_s[3:]))

def from_loop(lp: Loop, c: Carry) -> Carry:
    return c._replace(
        k=lp.k, node=lp.node.kinematics(),
        flex=flexure.FlexureState(lp.theta.arr(), lp.theta_dot.arr()),
        master_imu=lp.master_imu.state(), slave_imu=lp.slave_imu.state(),
        master_ins=lp.master_ins.state(), slave_ins=lp.slave_ins.state(),
        platform=lp.platform, line=lp.line,
        cum_m=jnp.concatenate([lp.cum_m_th.arr(), lp.cum_m_v.arr()]),
        slave_line=lp.slave_line,
        cum_s=jnp.concatenate([lp.cum_s_th.arr(), lp.cum_s_v.arr()]))

def step_normals(lm: ImuLoop, stream, k):
    """The n_step standard normals of IMU step k (:mod:`tacmc.frames.normals`), by group;
    a group the configuration does not use (a Markov bias of σ 0, the platform's output
    noise under a strapdown master) is not drawn (zeros), and no group's draws depend on
    whether another is drawn."""
    z = []
    for g, (n, used) in enumerate(lm.step_groups):
        if used:
            z += normals.draw(stream, k, n, normals.domain(normals.STEP, g))
        else:
            z += [jnp.zeros(jnp.shape(stream))] * n
    return z


def loop_step(lm: ImuLoop, real: Realisation, k: Const, c: Loop, slave_v_offset,
              z=None) -> Loop:
    """One IMU interval on components: flexure, truth, both IMUs, master then slave INS,
    delay line. ``z``: the interval's n_step standard normals (a sequence; drawn from
    the realisation's stream at the step when None)."""
    if z is None:
        z = step_normals(lm, real.stream, c.k)
    theta1, theta_dot1 = flexure.advance(lm.flex_disc, c.theta, c.theta_dot, z[0:6])
    inc = imu_truth.advance(real.motion, k.inst, lm.flexure_lever_arm, c.node,
                            c.k * lm.h, lm.h, c.theta, c.theta_dot, theta1, theta_dot1)
    n_imu = sensors.n_normals()
    z_m, z_s = z[6:6 + n_imu], z[6 + n_imu:6 + 2 * n_imu]
    if lm.is_platform:
        z_p = jnp.stack(list(z[6 + 2 * n_imu:]), axis=-1)
        plat = platform.step(lm.plat_disc, real.platform_errors, c.platform)
        c_ind, v_ind = platform.output(lm.plat_spec, plat, inc.end.c_m_n.arr(),
                                       inc.end.v_m.arr(), z_p)
        # no body-rate output: the rate stream is NaN so that any use of it shows
        master_imu, master_ins = c.master_imu, c.master_ins
        nan3 = V3(*(jnp.full_like(x, jnp.nan) for x in c.cum_m_th))
        cum_th, cum_v = nan3, nan3
        sample = jnp.concatenate([dcm_to_quat(c_ind), v_ind, jnp.full(9, jnp.nan)])
        master_llh = inc.end.llh_m  # the platform model carries no position error
    else:
        dth_m, dv_m, master_imu = sensors.corrupt(lm.master_spec, k.master_errors,
                                                  c.master_imu, inc.dtheta_m, inc.dv_m,
                                                  lm.h, z_m)
        master_ins = strapdown.advance(c.master_ins, dth_m, dv_m, lm.h)
        plat = c.platform
        cum_th, cum_v = c.cum_m_th + dth_m, c.cum_m_v + dv_m
        # ω at t_k, O(h²) (its white-noise variance: RATE_NOISE_GAIN q/h for Δθ noise of
        # variance q h)
        rate = (3.0 * dth_m - c.master_ins.dtheta_prev) / (2.0 * lm.h)
        sample = jnp.stack([*master_ins.q, *master_ins.v, *cum_th, *rate, *cum_v],
                           axis=-1)
        master_llh = master_ins.llh
    dth_s, dv_s, slave_imu = sensors.corrupt(lm.slave_spec, k.slave_errors, c.slave_imu,
                                             inc.dtheta_s, inc.dv_s, lm.h, z_s)
    slave_ins = strapdown.advance(c.slave_ins, dth_s, dv_s, lm.h)
    if lm.slaved:  # master position + nominal rigid lever arm
        slave_ins = slave_ins._replace(llh=V3.of(lever_arm.slave_position(
            master_llh.arr(), inc.end.c_m_n.arr(), lm.r0)))
    cum_s_th, cum_s_v, slave_line = c.cum_s_th, c.cum_s_v, c.slave_line
    if lm.slave_delay_line:
        cum_s_th, cum_s_v = cum_s_th + dth_s, cum_s_v + dv_s
        slave_line = delay.push(slave_line, jnp.stack(
            [*(slave_ins.v + slave_v_offset), *cum_s_th, *cum_s_v], axis=-1))
    return Loop(c.k + 1, inc.end, theta1, theta_dot1, master_imu, slave_imu, master_ins,
                slave_ins, plat, delay.push(c.line, sample), cum_th, cum_v, slave_line,
                cum_s_th, cum_s_v)


def _vec(x, unit=1.0):
    return jnp.asarray(x, dtype=jnp.float64) * unit


def build(cfg: ChainConfig, slave_delay_line: bool = False) -> Chain:
    """Validate cfg and close the chain's functions over it."""
    validate(cfg)
    mc, ec, sc = cfg.motion, cfg.errors, cfg.sensors
    h = 1.0 / sc.imu_rate_hz
    m_steps = int(round(sc.imu_rate_hz / cfg.filter_rate_hz))
    n_epochs = int(round(cfg.duration_s * cfg.filter_rate_hz))
    flex_params = flexure.FlexureParams(_vec(ec.flexure_sigma_arcmin, ARCMIN),
                                        _vec(ec.flexure_tau_s))
    flex_disc = flexure.discretise(flex_params, h)
    master_spec = sensors.preset(sc.master_imu)
    slave_spec = sensors.preset(sc.slave_imu)
    plat_spec = platform.presets()[cfg.master.platform_grade]
    is_platform = cfg.master.type == "platform"
    aided = cfg.master.aiding == "velocity" and not is_platform
    plat_disc = platform.discretise(mc.lat_deg * DEG, h)
    r0 = _vec(ec.lever_arm_m)
    c_s0_m = mounting.nominal(_vec(ec.nominal_mounting_deg, DEG))
    capacity = delay.capacity_for(ec.max_delay_s, h)
    # a read Δ̂ late needs the interval before it too: max delay + one filter interval
    slave_capacity = delay.capacity_for(ec.max_delay_s + 1.0 / cfg.filter_rate_hz, h) \
        if slave_delay_line else 4
    n_imu = sensors.n_normals()
    n_plat = platform.n_output_normals()
    # per IMU step: flexure (6) | master IMU | slave IMU | platform output
    n_step = 6 + 2 * n_imu + n_plat
    step_groups = ((6, True),
                   (6, sensors.has_white(master_spec)), (6, sensors.has_markov(master_spec)),
                   (6, sensors.has_white(slave_spec)), (6, sensors.has_markov(slave_spec)),
                   (n_plat, is_platform))
    assert sum(n for n, _ in step_groups) == n_step
    lm = ImuLoop(h, flex_disc, ec.flexure_lever_arm, master_spec, slave_spec, plat_spec,
                 plat_disc, is_platform, cfg.slave_position == "slaved", r0, slave_delay_line,
                 step_groups)

    # The configuration's numbers as arrays made here, before any tracing: a traced function
    # that reads them gets them as constants of its jaxpr, which tacmc.mc.programs passes to the
    # compiled program as arguments (a number read as a Python float would be compiled in).
    heave = (_vec(mc.heave_amp_m), _vec(1.0 / mc.heave_period_s))
    course = (_vec(mc.speed_mps), _vec(mc.course_deg, DEG), _vec(mc.turn_start_s),
              _vec(mc.turn_duration_s), _vec(mc.turn_angle_deg, DEG))
    llh0 = jnp.array([mc.lat_deg * DEG, mc.lon_deg * DEG, mc.height_m])
    delay_s, jitter_s = _vec(ec.delay_s), _vec(ec.delay_jitter_s)
    aiding_noise = _vec(cfg.master.aiding_vel_noise_mps)
    freq_range = _vec(mc.sway_freq_range_hz)  # Hz
    amp_range = _vec(mc.sway_amp_range_mrad, MRAD)  # rad

    def draw_motion(key):
        k_ph, k_f, k_a, k_h = jax.random.split(key, 4)
        if mc.sway == "sinusoid":
            amp = _vec(mc.sway_amp_deg, DEG)[:, None]
            freq = 1.0 / _vec(mc.sway_period_s)[:, None]
        else:
            kk = (3, mc.sway_components)
            lo, hi = freq_range
            freq = jax.random.uniform(k_f, kk, minval=lo, maxval=hi)
            lo, hi = amp_range
            amp = jax.random.uniform(k_a, kk, minval=lo, maxval=hi)
        phase = jax.random.uniform(k_ph, amp.shape, maxval=2 * jnp.pi)
        heave_phase = jax.random.uniform(k_h, (), maxval=2 * jnp.pi)
        if not mc.random_phase:
            phase, heave_phase = jnp.zeros_like(phase), jnp.zeros(())
        return motion.MotionParams(
            sway_amp=amp, sway_freq=freq, sway_phase=phase,
            heave_amp=heave[0], heave_freq=heave[1], heave_phase=heave_phase, speed=course[0],
            course0=course[1], turn_start=course[2], turn_duration=course[3],
            turn_angle=course[4], llh0=llh0)

    def draw(key) -> Realisation:
        mu = _vec(ec.mu_arcmin, ARCMIN) + _vec(ec.mu_sigma_arcmin, ARCMIN) * jax.random.normal(
            jax.random.fold_in(key, _TAG_MU), (3,))
        flex0 = flexure.init(flex_params,
                             jax.random.normal(jax.random.fold_in(key, _TAG_FLEX), (3, 2)))
        z_imu = jax.random.normal(jax.random.fold_in(key, _TAG_IMU),
                                  (2, sensors.n_error_normals() + sensors.n_init_normals()))
        ne = sensors.n_error_normals()
        z_plat = jax.random.normal(jax.random.fold_in(key, _TAG_PLATFORM),
                                   (platform.n_init_normals(),))
        plat_err, plat0 = platform.draw(plat_spec, z_plat)
        return Realisation(
            motion=draw_motion(jax.random.fold_in(key, _TAG_MOTION)),
            mount=mounting.Mounting(c_s0_m, mu),
            flex0=flex0,
            master_errors=sensors.draw_errors(master_spec, z_imu[0, :ne]),
            master_imu0=sensors.init_state(master_spec, z_imu[0, ne:]),
            slave_errors=sensors.draw_errors(slave_spec, z_imu[1, :ne]),
            slave_imu0=sensors.init_state(slave_spec, z_imu[1, ne:]),
            platform_errors=plat_err, platform0=plat0,
            stream=normals.stream(jax.random.fold_in(key, _TAG_NOISE)),
            lever_arm=r0 + _vec(ec.lever_arm_sigma_m) * jax.random.normal(
                jax.random.fold_in(key, _TAG_ARM), (3,)),
            slave_att_error=draw_att_error(jax.random.fold_in(key, _TAG_ATT)))

    def draw_att_error(key):
        scale = _vec(cfg.slave_att_error_deg, DEG)
        if cfg.slave_att_error_dist == "uniform":
            return scale * jax.random.uniform(key, (3,), minval=-1.0, maxval=1.0)
        return scale * jax.random.normal(key, (3,))

    def init(real: Realisation) -> Carry:
        arm = real.lever_arm
        node = imu_truth.first_node(real.motion, real.mount, arm, ec.flexure_lever_arm,
                                    real.flex0.theta, real.flex0.theta_dot)
        master_ins = strapdown.init(node.c_m_n, node.v_m, node.llh_m)
        if cfg.slave_init == "truth":
            st = imu_truth.slave_truth(node, real.mount, arm, ec.flexure_lever_arm,
                                       real.flex0.theta, real.flex0.theta_dot)
            slave_ins = strapdown.init(st.c_s_n, st.v, st.llh)
        else:  # what transfer alignment starts from: master attitude × nominal mounting
            c = node.c_m_n @ real.mount.c_s0_m
            # the slave knows only the surveyed arm r0
            v = lever_arm.slave_velocity_n(node.llh_m, node.c_m_n, node.v_m, node.w_m, r0,
                                           jnp.zeros(3))
            slave_ins = strapdown.init(c, v, lever_arm.slave_position(node.llh_m, node.c_m_n, r0))
        # the initial attitude error on top: Ĉ = exp(−[φ₀×]) C_init (docs/conventions.md §3)
        slave_ins = slave_ins._replace(q=quat_mul(rotvec_to_quat(-real.slave_att_error),
                                                  slave_ins.q))
        zero3 = jnp.zeros(3)
        first = jnp.concatenate([dcm_to_quat(node.c_m_n), node.v_m, zero3, node.w_m, zero3])
        return Carry(jnp.zeros((), jnp.int64), node, real.flex0, real.master_imu0,
                     real.slave_imu0, master_ins, slave_ins, real.platform0,
                     delay.init(first, capacity), jnp.zeros(6), jnp.zeros(6),
                     delay.init(jnp.concatenate([slave_ins.v, jnp.zeros(6)]), slave_capacity),
                     jnp.zeros(6), jnp.zeros(3))

    def imu_step(real: Realisation, c: Carry, z) -> Carry:
        """One IMU interval on arrays (:func:`loop_step`), z the (n_step,) normals."""
        lp = loop_step(lm, real, constants(real), to_loop(c), V3.of(c.slave_v_offset),
                       [z[i] for i in range(n_step)])
        return from_loop(lp, c)

    def epoch(real: Realisation, c: Carry, j, slave_delay_s=0.0) -> tuple[Carry, EpochOutput]:
        """Advance from epoch j to j + 1 and return the output at epoch j + 1.

        ``slave_delay_s``: with a slave delay line, the ``slave_*_delayed`` outputs are read
        this late (s, ≥ 0, may be traced)."""
        # the epoch's own normals: the latency's jitter, the aided master's velocity noise
        jitter, *n_aid = normals.draw(real.stream, jnp.asarray(j), 4,
                                      normals.domain(normals.EPOCH, 0))

        k = constants(real)
        offset = V3.of(c.slave_v_offset)

        def body(cc, _):
            c1, acc_th, acc_v, _ = cc
            c2 = loop_step(lm, real, k, c1, offset)
            return (c2, acc_th + c2.slave_ins.dtheta_prev, acc_v + c2.slave_ins.dv_prev,
                    c1.slave_ins.dtheta_prev), None

        zero = V3(*(jnp.zeros_like(x) for x in offset))
        lp = to_loop(c)
        (lp, sum_th, sum_v, prev_th), _ = jax.lax.scan(
            body, (lp, zero, zero, lp.slave_ins.dtheta_prev), None, length=m_steps)
        c = from_loop(lp, c)
        slave_sum = jnp.concatenate([sum_th.arr(), sum_v.arr()])
        prev_slave_dth = prev_th.arr()
        if aided:  # log/GNSS-aided master: velocity and position held at truth + noise
            c = c._replace(master_ins=c.master_ins._replace(
                v=c.node.v_m + aiding_noise * jnp.stack(n_aid, axis=-1), llh=c.node.llh_m))
        d_s = delay.jittered_delay(delay_s, jitter_s, jitter)
        m = delay.read(c.line, d_s / h)
        st = imu_truth.slave_truth(c.node, real.mount, real.lever_arm, ec.flexure_lever_arm,
                                   c.flex.theta, c.flex.theta_dot)
        master_q = m[0:4] / jnp.sqrt(m[0:4] @ m[0:4])
        delayed_cum = jnp.concatenate([m[7:10], m[13:16]])
        out = EpochOutput(
            t=c.k * h, master_q=master_q, master_v=m[4:7],
            master_dtheta=delayed_cum[:3] - c.prev_delayed_cum[:3],
            master_dv=delayed_cum[3:] - c.prev_delayed_cum[3:], master_rate=m[10:13],
            slave_q=c.slave_ins.q, slave_v=c.slave_ins.v, slave_llh=c.slave_ins.llh,
            slave_dtheta=slave_sum[:3], slave_dv=slave_sum[3:],
            slave_rate=(3.0 * c.slave_ins.dtheta_prev - prev_slave_dth) / (2.0 * h),
            true_master_c=c.node.c_m_n, true_master_v=c.node.v_m, true_master_w=c.node.w_m,
            true_slave_c=st.c_s_n, true_slave_v=st.v, true_slave_llh=st.llh,
            theta=c.flex.theta, theta_dot=c.flex.theta_dot, mu=real.mount.mu, delay_s=d_s,
            slave_v_delayed=c.slave_ins.v, slave_dtheta_delayed=slave_sum[:3],
            slave_dv_delayed=slave_sum[3:])
        if slave_delay_line:
            d = jnp.clip(slave_delay_s / h, 0.0, slave_capacity - 3.0 - m_steps)
            late, early = delay.read(c.slave_line, d), delay.read(c.slave_line, d + m_steps)
            out = out._replace(slave_v_delayed=late[0:3] - c.slave_v_offset,
                               slave_dtheta_delayed=late[3:6] - early[3:6],
                               slave_dv_delayed=late[6:9] - early[6:9])
        return c._replace(prev_delayed_cum=delayed_cum), out

    def run(key, record_every: int | None = None):
        """One realisation over the whole duration; returns (final Carry, EpochOutputs at
        epochs record_every, 2·record_every, …)."""
        every = n_epochs if record_every is None else int(record_every)
        if n_epochs % every:
            raise ValueError(f"record_every={every} must divide the {n_epochs} epochs")
        real = draw(key)
        c0 = init(real)

        def block(c, b):
            def one(cc, j):
                return epoch(real, cc, j)

            c, outs = jax.lax.scan(one, c, b * every + jnp.arange(every))
            return c, jax.tree.map(lambda x: x[-1], outs)

        return jax.lax.scan(block, c0, jnp.arange(n_epochs // every))

    return Chain(cfg, h, m_steps, n_epochs, draw, init, epoch, run, imu_step,
                 functools.partial(step_normals, lm))

