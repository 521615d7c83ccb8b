"""Monte Carlo engine: the physical chain and the filter, all realisations in one program.

``Study`` = a chain configuration + a filter configuration. :func:`run` draws the
realisations in fixed index-aligned blocks (:mod:`tacmc.mc.batch`), each block one ``vmap``,
and advances them through simulated time in chunks of ``chunk_s`` seconds: one jit-compiled
program per chunk length, called in a host loop that prints progress. Per realisation only
decimated histories (every ``store_every_s``) of the estimation error, the filter σ and
NEES leave the program; the chain's per-IMU-step state never does.

Each filter epoch, the engine builds the error model and the scheme's measurements as one
:class:`tacmc.filters.base.EpochModel` (Φ, Q_d, z, H, R from the channels of
:mod:`tacmc.matching`) and hands it to the filter's ``step`` (:mod:`tacmc.filters`); it then
feeds δv and φ back into the slave INS (closed loop) and compares the estimate with truth.
It knows no filter and no channel by name. Blocks of realisations are advanced up to
``WORK_BLOCKS`` at a time (speed only).

Estimation error e = x̂ − x with x the true error state: δv and φ of the slave INS against
truth (after feedback, when closed-loop), μ, θ, θ̇ from the simulation, ε, ∇ the slave's
true gyro / accelerometer bias (constant + Markov) in body axes.
"""

from __future__ import annotations

import sys
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import jax.scipy.linalg
import numpy as np
from tqdm.auto import tqdm

from tacmc import chain, filters, matching, process, results
from tacmc.filters import base, error_model, kalman, linalg, tuning
from tacmc.frames import earth
from tacmc.frames.rotation import (
    attitude_error,
    quat_mul,
    quat_normalize,
    quat_to_dcm,
    right_jacobian,
    rotvec_to_quat,
    skew,
)
from tacmc.matching.rate import delayed_state
from tacmc.mc import batch, programs, watchdog
from tacmc.mc.study import layout_of, validate_study
from tacmc.schema import Study
from tacmc.truth import flexure, mounting
from tacmc.units import ARCMIN, DEG

# Blocks of 16 realisations the chunk program advances together, as one vmap of
# WORK_BLOCKS × 16 lanes (the block stays the unit of reproducibility: results are
# bit-identical for any number of work blocks, tested; 8 against 1: 6.66, 6.76 s against
# 7.41, 7.08 s per 30 s chunk of 1000 realisations, alternated on the idle 2-core machine,
# `python experiments/lanes.py --n 1000 --duration 90 --chunk 30 --work 1,8 --rounds 2`)
WORK_BLOCKS = 8

DELAY_FEEDBACK_S = 1e-3  # σ of the latency residual below which Δ̂ is fed back (s)


class FilterCarry(NamedTuple):
    state: object  # the filter's own state (tacmc.filters.base): x, p, diverged, …
    v_prev: jax.Array  # slave velocity at the previous epoch (m/s) for f^n
    w_prev: jax.Array  # master body rate at the previous epoch (rad/s), for ω̇
    delay_hat: jax.Array  # s: the latency the filter reads its slave data with (0 without)
    # per channel, for the increment form (filter.rate_h=increment): its (r, G) at the last
    # epoch's posterior (tacmc.matching.rate.increment); None for the other channels
    prev: tuple = ()


class Histories(NamedTuple):
    err: jax.Array  # (T_s, n) estimation error
    sigma: jax.Array  # (T_s, n) filter σ
    nees: jax.Array  # (T_s,)
    diverged: jax.Array  # (T_s,) bool


def _truth_state(lay, real, c: chain.Carry, out: chain.EpochOutput, r_hat, delay_residual,
                 dt):
    c_true = out.true_slave_c
    parts = {
        "dv": out.slave_v - out.true_slave_v,
        "phi": attitude_error(quat_to_dcm(out.slave_q), c_true),
        "mu": out.mu, "theta": out.theta, "theta_dot": out.theta_dot,
        "eps": real.slave_errors.gyro_bias + c.slave_imu.gyro_markov,
        "nabla": real.slave_errors.accel_bias + c.slave_imu.accel_markov,
        "dr": real.lever_arm - r_hat,
        "delay": jnp.reshape(delay_residual, (1,)),
        "eps_m": real.master_errors.gyro_bias + c.master_imu.gyro_markov,
        # the master's specific-force error (A − I) f̄^m + ∇_m: its bias, and A − I by columns
        "nabla_m": real.master_errors.accel_bias + c.master_imu.accel_markov,
        **{g: real.master_errors.accel_matrix[:, j] - jnp.eye(3)[:, j]
           for j, g in enumerate(error_model.MASTER_ACCEL_MATRIX_GROUPS)},
        # the master INS's attitude error at the epoch (its solution, not the delayed data)
        "phi_m": attitude_error(quat_to_dcm(c.master_ins.q), out.true_master_c),
    }
    return jnp.concatenate([parts[g] for g in lay.groups])


def build(study: Study, record=None):
    """Close the engine's functions over a validated study.

    ``record(EpochModel, K, x_meas, x_next, e, P⁻)`` (for
    :func:`tacmc.cli.train_nnkf.collect`; a filter with a ``gain``): ``advance_one`` also
    returns, for every epoch, what it returns from the epoch's model, the filter's gain K
    (n × m) after the prediction, the true error state its measurements saw (before the
    feedback), the true error state after the feedback (the one the next epoch's Φ
    propagates), the estimation error e and the filter's prior covariance P⁻."""
    validate_study(study)
    cfg, fc = study.chain, study.filter
    plugin = filters.get(fc.name)
    lay = layout_of(fc)
    filt = plugin.build(study, filters.options(plugin, fc.options), lay)
    if record is not None and filt.gain is None:
        raise ValueError(f"record needs a filter with a gain (filter.name={fc.name!r})")
    ch = chain.build(cfg, slave_delay_line=fc.delay_state)
    dt = 1.0 / cfg.filter_rate_hz
    tun = tuning.PRESETS[fc.tuning](lay, cfg, dt, fc)
    flex_disc = flexure.discretise(tun.q.flexure, dt)
    flex_back = flexure.discretise(tun.q.flexure, -dt)  # its Φ: the exact inverse of Φ's
    if fc.shared_noise != "all":
        tun = tun._replace(shared_gyro=jnp.zeros(3), shared_accel=jnp.zeros(3))
    # beside the increment rate row the attitude row is left out: it reads the same two INS
    # attitudes, its z_k is z_{k−1} plus that row's difference (docs/filter.md, "The
    # attitude row beside the increment rate row")
    channels = tuple(matching.measured_channels(fc)[0])
    # channels measured in increment form: a delayed-state row (tacmc.matching.rate)
    incr = tuple(fc.rate_h == "increment" and c.increment is not None for c in channels)
    c_s0_m_nominal = mounting.nominal(jnp.asarray(cfg.errors.nominal_mounting_deg,
                                                  dtype=jnp.float64) * DEG)
    r0 = jnp.asarray(cfg.errors.lever_arm_m, dtype=jnp.float64)  # the surveyed arm
    r_surveyed = r0 if fc.lever_arm_compensation else jnp.zeros(3)  # the arm compensated
    # the paper's rate row has a φ column: feeding φ back leaves z_ω unchanged, so φ stays
    # open-loop with it (tacmc.matching.rate)
    paper_h = fc.rate_h == "paper" and any(c.name == "rate" for c in channels)
    feed_phi = fc.feedback == "closed" and not paper_h
    feed_dv = fc.feedback == "closed"
    platform_master = cfg.master.type == "platform"
    n_meas = 3 * len(channels)
    # with a latency, the master's first windows are incomplete: no update until the
    # longest delay the line serves plus one interval has passed
    latency = fc.delay_state or cfg.errors.delay_s > 0 or cfg.errors.delay_jitter_s > 0
    skip_until = cfg.errors.max_delay_s + dt + 1e-9
    large = fc.misalignment == "large"
    # the covariance through the φ reset. Feeding φ̂ back turns the INS by exp([φ̂×]), after
    # which its error is φ' = J_l(φ̂)(φ − φ̂), not φ − φ̂: the first epochs' φ̂ of ~40′ rotate
    # the error by ~½ φ̂, arcseconds. The nonlinear model needs it, and so does the increment
    # rate row, which pins φ − Ĉ(μ + θ) to arcseconds (paper's case: final NEES 26.3 → 23.0
    # for 21 dof, φ_z RMS/σ 1.37 → 1.13; docs/filter.md). Elsewhere it moves nothing
    # measurable and is left out, so that published figures keep their bits.
    reset_jacobian = large or any(incr)
    # numbers as arrays made before tracing: arguments of the compiled program, not constants
    # of it (tacmc.mc.programs)
    p0_scale2 = jnp.asarray(fc.p0_sigma_scale**2)
    delay_s, jit2 = jnp.asarray(cfg.errors.delay_s), jnp.asarray(cfg.errors.delay_jitter_s**2)

    def filter_init(c: chain.Carry) -> FilterCarry:
        p0 = tuning.initial_covariance(lay, tun, quat_to_dcm(c.slave_ins.q))
        if lay.has("dr"):  # the slave starts from the surveyed arm: δv₀ = −C_m^n[ω_em×] δr
            c_m_n = c.node.c_m_n
            w_em = c.node.w_m - c_m_n.T @ earth.omega_ie_n(c.node.llh_m)
            a = -c_m_n @ skew(w_em)
            dv, dr = lay.sl("dv"), lay.sl("dr")
            p_dr = p0[dr, dr]
            p0 = p0.at[dv, dv].add(a @ p_dr @ a.T).at[dv, dr].set(a @ p_dr)
            p0 = p0.at[dr, dv].set(p_dr @ a.T)
        p0 = p0 * p0_scale2
        x0 = jnp.zeros(lay.n)
        # the master's first sample is its initial solution (tacmc.chain: the delay line's)
        prev = tuple(chan.increment(lay, c.slave_ins.q, c.master_ins.q, c_s0_m_nominal, x0)
                     if inc else None for chan, inc in zip(channels, incr, strict=True))
        return FilterCarry(filt.init(x0, p0, n_meas), c.slave_ins.v, c.node.w_m,
                           jnp.zeros(()), prev)

    def epoch_model(real, fcar: FilterCarry, out: chain.EpochOutput):
        """The error model and the scheme's measurements of one epoch."""
        c_s_n = quat_to_dcm(out.slave_q)
        llh, v = out.slave_llh, out.slave_v
        w_ie, w_en = earth.omega_ie_n(llh), earth.omega_en_n(llh, v)
        f_n = (v - fcar.v_prev) / dt - earth.gravity_n(llh) + jnp.cross(2 * w_ie + w_en, v)
        c_m_n = quat_to_dcm(out.master_q)  # read by the master's own states
        phi_m = error_model.transition(lay, f_n, w_ie + w_en, c_s_n, flex_disc, dt, c_m_n)
        # the transition over −T: the approximate Φ⁻¹ the increment rows refine
        phi_back = error_model.transition(lay, f_n, w_ie + w_en, c_s_n, flex_back, -dt,
                                          c_m_n) if any(incr) else None
        qd = error_model.process_noise(lay, tun.q, c_s_n, flex_disc, dt, c_m_n) \
            if plugin.covariance or any(incr) else None
        # the master gyro's scale factor and misalignment times its attitude change over
        # the interval, counted as white noise (ENU, rad²): the increment row's and φ_m's
        gyro_matrix = (c_m_n @ jnp.diag(tun.master_gyro_var @ out.master_dtheta**2) @ c_m_n.T
                       if tun.master_gyro_var is not None else None)
        if qd is not None and lay.has("phi_m") and gyro_matrix is not None:
            # it drives the master's attitude error as much as its random walk at sea (a 2″
            # misalignment at the sway's 0.2 rad/s)
            pm = lay.sl("phi_m")
            qd = qd.at[pm, pm].add(gyro_matrix)
        c_s0_m = real.mount.c_s0_m
        master_rate = c_s0_m @ out.slave_rate if platform_master else out.master_rate
        if lay.has("delay"):  # the slave's data read Δ̂ late: the rows see Δ − Δ̂
            out_m = out._replace(slave_v=out.slave_v_delayed,
                                 slave_dtheta=out.slave_dtheta_delayed,
                                 slave_dv=out.slave_dv_delayed)
        else:
            out_m = out
        x_prior = phi_m @ fcar.state.x
        ctx = matching.Context(lay, out_m, dt, c_s0_m, r0, master_rate, fcar.w_prev,
                               (v - fcar.v_prev) / dt, c_s_n, f_n, fc.lever_arm_compensation,
                               fc.model == "integrated", paper_h, large, tun, x_prior,
                               flex_disc, fcar.state.p)
        with_cross = fc.shared_noise != "none" or any(incr)
        zs, hs, rs, cs, hfuns = [], [], [], [], []
        for chan, inc, prev in zip(channels, incr, fcar.prev, strict=True):
            if inc:  # the delayed-state row, as a row of the prior with correlated noise
                r_now, g_now = chan.increment(lay, out_m.slave_q, out_m.master_q, c_s0_m,
                                              x_prior)
                z, h, r, cc = delayed_state(r_now, g_now, *prev, phi_m, phi_back, qd,
                                            tun.r["rate_increment"], x_prior)
                if lay.has("eps_m"):  # the master's drift over T, −Δφ_m = Ĉ_m^n ε_m T
                    h = h.at[:, lay.sl("eps_m")].set(c_m_n * dt)
                if gyro_matrix is not None:  # its scale factor and misalignment
                    r = r + gyro_matrix
                zs.append(z), hs.append(h), rs.append(r), cs.append(cc)
                hfuns.append(lambda x, h=h: h @ x)
                continue
            rows = chan.measure(ctx)
            h, r = rows.h, rows.r if rows.r.ndim == 2 else jnp.diag(rows.r)
            if lay.has("delay"):
                a = chan.delay_row(ctx)
                h = h.at[:, lay.sl("delay")].set(a[:, None])
                r = r + jnp.diag(jit2 * a**2)
                hfuns.append(lambda x, h=h: h @ x)
            else:
                hfuns.append(rows.hx)
            zs.append(rows.z), hs.append(h), rs.append(r)
            if with_cross:
                cs.append(chan.noise_cross(ctx) if chan.noise_cross is not None
                          and fc.shared_noise != "none" else jnp.zeros((lay.n, 3)))
        if large:
            def fx(x):
                return error_model.propagate_large(lay, x, phi_m, f_n, w_ie + w_en, c_s_n, dt)
        else:
            def fx(x):
                return phi_m @ x
        return base.EpochModel(
            out.t, phi_m, qd, fx, jnp.concatenate(zs), jnp.concatenate(hs),
            jax.scipy.linalg.block_diag(*rs),
            lambda x: jnp.concatenate([hf(x) for hf in hfuns]),
            jnp.concatenate(cs, axis=1) if with_cross else None,
            c_s0_m.T @ master_rate, f_n, c_s_n), master_rate

    def filter_epoch(real, fcar: FilterCarry, c: chain.Carry, out: chain.EpochOutput):
        e_out = out
        e, master_rate = epoch_model(real, fcar, out)
        res = filt.step(fcar.state, e)
        gain = filt.gain(res.prior, e) if record is not None else None
        c_meas = c  # the chain as the epoch's measurements saw it, before the feedback
        # a state that carries the factor of its P (tacmc.filters.base): kept with P below
        factored = base.carries_factor(res.posterior)
        if latency:  # the first master windows reach before t = 0, where it sent nothing
            s = jax.tree.map(lambda a, b: jnp.where(out.t > skip_until, a, b), res.posterior,
                             res.prior)
        else:
            s = res.posterior
        ins = c.slave_ins
        x = s.x
        if feed_dv:
            ins = ins._replace(v=ins.v - x[lay.sl("dv")])
            c = c._replace(slave_v_offset=c.slave_v_offset + x[lay.sl("dv")])
            x = x.at[lay.sl("dv")].set(0.0)
        delay_hat = fcar.delay_hat
        if lay.has("delay"):
            # Δ̂ ← Δ̂ + δΔ̂ once δΔ is known to DELAY_FEEDBACK_S (before that the early,
            # μ-confounded estimates would move the read delay by tens of ms and out of the
            # row's linear range), kept inside the slave delay line's range
            i_d = lay.sl("delay").start
            fb = s.p[i_d, i_d] < DELAY_FEEDBACK_S**2
            new_hat = jnp.clip(delay_hat + x[i_d], 0.0, cfg.errors.max_delay_s)
            x = x.at[i_d].set(jnp.where(fb, x[i_d] - (new_hat - delay_hat), x[i_d]))
            delay_hat = jnp.where(fb, new_hat, delay_hat)
        if feed_phi:
            ins = ins._replace(q=quat_normalize(quat_mul(rotvec_to_quat(x[lay.sl("phi")]),
                                                         ins.q)))
            if reset_jacobian:  # the error after the reset, φ' = J_l(φ̂) (φ − φ̂): P ← G P Gᵀ
                s = s._replace(p=kalman.transform_block(s.p, right_jacobian(x[lay.sl("phi")]).T,
                                                  lay.sl("phi")))
                if factored:  # the factor follows P: the next epoch's sigma points
                    s = s._replace(chol=linalg.cholesky(s.p))
            x = x.at[lay.sl("phi")].set(0.0)
        c = c._replace(slave_ins=ins)
        out = out._replace(slave_v=ins.v, slave_q=ins.q)
        s = s._replace(x=x)
        # the increment rows' residual at this posterior, after the feedback: the next
        # epoch's row differences against it
        prev = tuple(chan.increment(lay, ins.q, e_out.master_q, real.mount.c_s0_m, x)
                     if inc else None
                     for chan, inc in zip(channels, incr, strict=True))
        err = s.x - _truth_state(lay, real, c, out, r_surveyed,
                                 delay_s - delay_hat, dt)
        sigma = jnp.sqrt(jnp.diag(s.p))
        aux = None
        if record is not None:
            # the true error state the epoch's rows measured (before the feedback), and
            # the one the next epoch propagates (after it): x̂ after the reset less e
            truth_meas = _truth_state(lay, real, c_meas, e_out, r_surveyed,
                                      delay_s - fcar.delay_hat, dt)
            aux = record(e, gain, truth_meas, s.x - err, err, res.prior.p)
        return (FilterCarry(s, ins.v, master_rate, delay_hat, prev), c, err, sigma, aux)

    def stored_check(fcar: FilterCarry, err):
        """The full check and the NEES of a stored epoch: P positive definite (its Cholesky
        factor finite; the state's own factor where it carries one), else the realisation
        is marked diverged from here on; eᵀP⁻¹e, NaN for a diverged realisation. Returns
        (the filter carry with the flag, NEES)."""
        s = fcar.state
        chol = s.chol if base.carries_factor(s) else linalg.cholesky(s.p)
        diverged = s.diverged | ~kalman.healthy_factor(s.x, chol)
        ne = jnp.where(diverged, jnp.nan, kalman.nees_factor(err, chol))
        return fcar._replace(state=s._replace(diverged=diverged)), ne

    class Carry(NamedTuple):
        real: chain.Realisation
        chain: chain.Carry
        filt: FilterCarry

    def init_one(key) -> Carry:
        real = ch.draw(key)
        c = ch.init(real)
        return Carry(real, c, filter_init(c))

    every = int(round(fc.store_every_s / dt))

    def advance_one(carry: Carry, j0, n_store: int):
        def one(cc, j):
            c, out = ch.epoch(cc.real, cc.chain, j, cc.filt.delay_hat)
            f, c, err, sig, aux = filter_epoch(cc.real, cc.filt, c, out)
            return Carry(cc.real, c, f), ((err, sig), aux)

        def block(cc, b):
            # every epoch checks the necessary conditions (finite, positive diagonal: the
            # filters' freeze); the stored one also factorises P, for the full check and
            # the NEES
            cc, ((err, sig), aux) = jax.lax.scan(one, cc, j0 + b * every + jnp.arange(every))
            f, ne = stored_check(cc.filt, err[-1])
            last = Histories(err[-1], sig[-1], ne, f.state.diverged)
            return cc._replace(filt=f), ((last, aux) if record is not None else last)

        return jax.lax.scan(block, carry, jnp.arange(n_store))

    return Engine(study, ch, lay, dt, every, init_one, advance_one, filter_init, filter_epoch,
                  stored_check, epoch_model)


class Engine(NamedTuple):
    study: Study
    chain: chain.Chain
    layout: error_model.Layout
    dt: float
    store_every: int
    init_one: object
    advance_one: object
    # the filter alone (benchmarks): filter_init(chain carry) -> FilterCarry;
    # filter_epoch(real, FilterCarry, chain carry, EpochOutput) -> (FilterCarry, chain carry,
    # err, σ, aux); stored_check(FilterCarry, err) -> (FilterCarry, NEES) at a stored epoch
    filter_init: object
    filter_epoch: object
    stored_check: object
    # epoch_model(real, FilterCarry, EpochOutput) -> (tacmc.filters.base.EpochModel, the
    # master rate the rows used): the error model and the scheme's measurements of one epoch
    epoch_model: object


def work_blocks(n_per_device: int, most: int = WORK_BLOCKS) -> int:
    """Blocks advanced together on a device holding ``n_per_device`` blocks: a power of two,
    at most ``most``, and at most half the blocks (so that the loop over groups of blocks
    runs at least twice: XLA inlines a loop of trip count 1 and fuses it differently)."""
    w = 1
    while w * 2 <= min(most, n_per_device // 2):
        w *= 2
    return w


def device_programs(eng: Engine, n_store: int, n_work: int = 1):
    """The two functions :func:`run` compiles for each device (through
    :func:`tacmc.mc.programs.lifted`): ``init_all(base_key, block_ids)`` draws and initialises
    the blocks' realisations; ``chunk(carry, j0)`` advances them from epoch j0 by
    ``n_store × store_every`` epochs, ``n_work`` blocks at a time (their number a multiple of
    it), returning (carry, Histories of the stored epochs)."""

    def init_all(key, local_ids):
        return batch.map_blocks(eng.init_one, key, local_ids)

    def chunk(carry, j0):
        blocked = jax.tree.map(lambda x: x.reshape((-1, batch.BLOCK) + x.shape[1:]), carry)
        fn = jax.vmap(lambda c: eng.advance_one(c, j0, n_store))
        out = jax.lax.map(fn, blocked, batch_size=n_work if n_work > 1 else None)
        return jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), out)

    return init_all, chunk


def typical_chunk_s(result: dict, key: str = "chunk_wall_s") -> float:
    """Median seconds of the chunks after the first (whose time holds its compilation or
    cache read) of a :func:`run` result; ``key`` ``chunk_wall_s`` or ``chunk_cpu_s``. With a
    single chunk, that chunk's."""
    times = result[key]
    return float(np.median(times[1:] if len(times) > 1 else times))


def split_timings(result: dict) -> dict:
    """Compilation and run of a :func:`run` result (s): ``compile_s`` = the set-up (tracing,
    the initialisation program) + the first chunk − a typical later chunk; ``run_s`` /
    ``run_cpu_s`` = every chunk at that typical time, wall / process CPU. NaN with a single
    chunk (no later chunk to tell the compilation from the run)."""
    wall, cpu = result["chunk_wall_s"], result["chunk_cpu_s"]
    if len(wall) < 2:
        return {"compile_s": float("nan"), "run_s": float("nan"), "run_cpu_s": float("nan")}
    typical, typical_cpu = typical_chunk_s(result), typical_chunk_s(result, "chunk_cpu_s")
    return {"compile_s": result["setup_s"] + wall[0] - typical,
            "run_s": sum(wall[1:]) + typical, "run_cpu_s": sum(cpu[1:]) + typical_cpu}


def run_recorded(study: Study, record, n_realisations: int, seed: int = 0,
                 chunk_epochs: int | None = None):
    """Run a study on one device with the ``record`` hook of :func:`build`; return a
    :class:`RecordedRun`: the epochs' and the stored times (s), the :class:`Histories` as
    NumPy arrays (N, T_s, …) and what ``record`` returned at every epoch as NumPy arrays
    (N, epochs, …). Realisation i is the one :func:`run` computes with the
    same seed (``batch.realisation_key``); no blocks, no devices, no compilation cache reuse
    across configurations: for diagnostics and training data, not for studies.

    ``chunk_epochs``: epochs per compiled call (the study's ``filter.chunk_s`` by default;
    a multiple of the storage interval that divides the run)."""
    eng = build(study, record=record)
    n_epochs = eng.chain.n_epochs
    if chunk_epochs is None:
        chunk_epochs = min(int(round(study.filter.chunk_s / eng.dt)), n_epochs)
    if chunk_epochs % eng.store_every or n_epochs % chunk_epochs:
        raise ValueError(f"chunk_epochs={chunk_epochs} must be a multiple of the "
                         f"{eng.store_every} epochs between stored times and divide the "
                         f"{n_epochs} epochs of the run")
    n_store = chunk_epochs // eng.store_every
    keys = jax.vmap(lambda i: batch.realisation_key(jax.random.key(seed), i))(
        jnp.arange(n_realisations))
    carry = jax.jit(jax.vmap(eng.init_one))(keys)
    step = jax.jit(jax.vmap(lambda c, j0: eng.advance_one(c, j0, n_store), in_axes=(0, None)))
    hists, auxes = [], []
    for k in range(n_epochs // chunk_epochs):
        carry, (hist, aux) = step(carry, jnp.asarray(k * chunk_epochs, dtype=jnp.int64))
        hists.append(jax.tree.map(np.asarray, hist))
        # (N, n_store, every, …) → (N, chunk_epochs, …)
        auxes.append(jax.tree.map(
            lambda a: np.asarray(a).reshape((n_realisations, -1) + a.shape[3:]), aux))
    hist = jax.tree.map(lambda *a: np.concatenate(a, axis=1), *hists)
    aux = jax.tree.map(lambda *a: np.concatenate(a, axis=1), *auxes)
    t = (np.arange(n_epochs) + 1) * eng.dt
    return RecordedRun(t, t[eng.store_every - 1::eng.store_every], hist, aux)


def process_noise(x_meas, x_next, phi):
    """The true error state's process noise per epoch, w_k = x_k − Φ_k x⁺_{k−1} (x⁺_{−1} = 0:
    the filter starts from x̂ = 0), from what a ``record`` hook returned: ``x_meas`` and
    ``x_next`` (N, epochs, n), ``phi`` (N, epochs, n, n). Returns (N, epochs, n)."""
    prev = np.concatenate([np.zeros_like(x_next[:, :1]), x_next[:, :-1]], axis=1)
    return x_meas - np.einsum("ntij,ntj->nti", phi, prev)


class RecordedRun(NamedTuple):
    t: np.ndarray  # (epochs,) s, the epochs' times
    t_s: np.ndarray  # (T_s,) s, the stored times
    hist: Histories  # err, sigma (N, T_s, states), nees, diverged (N, T_s)
    aux: object  # what the record hook returned, each leaf (N, epochs, …)


def run(study: Study, n_realisations: int, seed: int = 0, progress: bool | str = True,
        histories: bool = True, work: int = WORK_BLOCKS) -> dict:
    """Run a study; return NumPy arrays: t_s (T_s,), err/sigma (N, T_s, n), nees (N, T_s),
    diverged (N,), realisation (N,), plus quantities and the timings: ``setup_s`` (programs
    traced, carries initialised), ``chunk_wall_s`` / ``chunk_cpu_s`` (wall and process CPU
    seconds of each chunk; the first includes its compilation), ``first_chunk_s``,
    ``wall_s``.

    ``histories=False``: the per-realisation histories are not kept; each chunk is reduced
    as it arrives (:class:`tacmc.results.StreamingSummary`), so memory is bounded by one
    chunk whatever the duration, and the result has ``summary`` (its ``finish()``) instead
    of ``err``, ``sigma`` and ``nees``.

    ``work``: at most this many blocks of realisations advanced together per device (speed
    only: the results do not depend on it)."""
    eng = build(study)
    fc = study.filter
    n_epochs = eng.chain.n_epochs
    chunk_epochs = min(int(round(fc.chunk_s / eng.dt)), n_epochs)
    n_chunks = n_epochs // chunk_epochs
    n_store = chunk_epochs // eng.store_every
    idx = np.arange(n_realisations)
    # Blocks are spread over every local device (host CPU devices or GPUs): the block list
    # is padded to a multiple of the device count (and to at least two blocks per device)
    # with the next blocks (real realisations
    # whose results are dropped) and split in contiguous groups, one per device. Each device
    # runs the same single-device program on its group (dispatched asynchronously, so they
    # run concurrently); SPMD partitioning is avoided because it changes XLA's code
    # generation and with it the last bits of the results.
    devices = jax.local_devices()
    ndev = len(devices)
    on_cpu = devices[0].platform == "cpu"
    ids_np = batch.blocks_for(idx)
    # at least two blocks per device: XLA inlines a loop of trip count 1, and the
    # different fusion changes the last bits (measured)
    n_pad = max(-len(ids_np) % ndev, 2 * ndev - len(ids_np))
    # and to a multiple of the work blocks per device
    n_work = work_blocks((len(ids_np) + n_pad) // ndev, work)
    n_pad += -((len(ids_np) + n_pad) // ndev) % n_work * ndev
    ids_np = np.concatenate([ids_np, ids_np[-1] + 1 + np.arange(n_pad)])
    groups = np.split(ids_np, ndev)
    base = jax.random.key(seed)
    t_start = time.perf_counter()

    init_all, chunk = device_programs(eng, n_store, n_work)

    # The configuration's numbers are arguments of the compiled programs (tacmc.mc.programs):
    # a sweep cell that differs from an earlier one only in numbers reuses its program.
    put = jax.device_put
    id_groups = [jnp.asarray(g, dtype=jnp.int64) for g in groups]
    init_prog, init_consts, _ = programs.lifted(init_all, base, id_groups[0])
    carries = [init_prog(put(init_consts, d), put(base, d), put(g, d))
               for d, g in zip(devices, id_groups, strict=True)]
    j_example = jnp.zeros((), dtype=jnp.int64)
    chunk_prog, chunk_consts, reused = programs.lifted(chunk, carries[0], j_example)
    chunk_consts = [put(chunk_consts, d) for d in devices]
    n_traced = programs.traces(chunk_prog.compiled)
    rows = np.searchsorted(ids_np, idx // batch.BLOCK) * batch.BLOCK + idx % batch.BLOCK
    quantities = error_model.quantity_names(eng.layout)
    store_dt = eng.store_every * eng.dt
    hist = []
    summary = None if histories else results.StreamingSummary(
        n_realisations, quantities, eng.layout.n,
        converged_threshold(quantities, fc.converged_arcmin))
    chunk_wall, chunk_cpu = [], []  # per chunk: wall and process CPU seconds
    # simulated seconds, with the rate of realisation-steps (IMU steps × realisations) per
    # wall second; tqdm is silent when stderr is not a terminal (disable=None)
    steps_per_chunk = n_realisations * chunk_epochs * eng.chain.steps_per_epoch
    bar = tqdm(total=n_chunks * chunk_epochs * eng.dt, unit="s", unit_scale=False,
               desc="[tacmc] simulated", file=sys.stderr, disable=_bar_disabled(progress),
               bar_format="{desc} {n:.0f}/{total:.0f} s |{bar}| {elapsed}<{remaining}"
                          "{postfix}", dynamic_ncols=True)
    setup_s = time.perf_counter() - t_start  # programs traced, carries initialised
    for k in range(n_chunks):
        if process.stop_requested():  # a Ctrl-C that Python dropped (tacmc.process)
            raise KeyboardInterrupt
        t0, c0 = time.perf_counter(), time.process_time()
        j0 = jnp.asarray(k * chunk_epochs, dtype=jnp.int64)
        # ends a run the CPU runtime froze (a GPU computes while the host waits idle: no watch)
        with watchdog.guard(f"chunk {k + 1}/{n_chunks}", stall_s=None if on_cpu else 0):
            res = [chunk_prog(k_, c, put(j0, d))
                   for k_, c, d in zip(chunk_consts, carries, devices, strict=True)]
            carries = [r_[0] for r_ in res]
            h = jax.tree.map(lambda *xs: np.concatenate([np.asarray(x) for x in xs]),
                             *[r_[1] for r_ in res])
        if histories:
            hist.append(h)
        else:
            h = Histories(*(getattr(h, f)[rows] for f in Histories._fields))
            summary.add((k * n_store + np.arange(1, n_store + 1)) * store_dt, h.err, h.sigma,
                        h.nees, h.diverged)
        dt_chunk = time.perf_counter() - t0
        chunk_wall.append(dt_chunk)
        chunk_cpu.append(time.process_time() - c0)
        bar.set_postfix_str(f"{steps_per_chunk / dt_chunk / 1e6:.2f} M realisation-steps/s"
                            + (" (incl. compile)" if k == 0 else ""), refresh=False)
        bar.update(chunk_epochs * eng.dt)
    bar.close()
    wall = time.perf_counter() - t_start
    common = {"realisation": idx, "quantities": quantities, "dof": eng.layout.n,
              "wall_s": wall, "first_chunk_s": chunk_wall[0], "n_blocks": len(ids_np),
              "setup_s": setup_s, "chunk_wall_s": chunk_wall, "chunk_cpu_s": chunk_cpu,
              "work_blocks": n_work,
              "devices": ndev,
              # the chunk program came from an earlier cell and was not compiled again
              "program_reused": reused and programs.traces(chunk_prog.compiled) == n_traced}
    if not histories:
        out = summary.finish()
        return {"t_s": out["t_s"], "summary": out, "diverged": out["diverged"], **common}
    cat = Histories(*(np.concatenate([getattr(h, f) for h in hist], axis=1)
                      for f in Histories._fields))
    sel = Histories(*(getattr(cat, f)[rows] for f in Histories._fields))
    t_s = (np.arange(sel.err.shape[1]) + 1) * store_dt
    return {"t_s": t_s, "err": sel.err, "sigma": sel.sigma, "nees": sel.nees,
            "diverged": sel.diverged[:, -1] | ~np.all(np.isfinite(sel.err), axis=(1, 2)),
            **common}


def _bar_disabled(progress) -> bool | None:
    """tqdm's ``disable`` for ``progress``: True / "auto" a bar on a terminal only (None),
    "always" also into a pipe or file, False / "never" none."""
    if progress is True or progress == "auto":
        return None
    return progress != "always"


def converged_threshold(quantities, arcmin: float) -> np.ndarray:
    """Per-quantity convergence thresholds: μ, θ, φ at ``arcmin``; NaN for the others, which
    :func:`tacmc.results.convergence_time` then reports as never (NaN)."""
    th = []
    for q in quantities:
        g = q.rsplit("_", 1)[0]
        th.append(arcmin * ARCMIN if g in ("mu", "theta", "phi") else np.nan)
    return np.asarray(th)
