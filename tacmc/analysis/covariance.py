"""Covariance analysis: the actual RMS error of every estimated quantity over time, from one
deterministic propagation of the joint second moment of truth and estimate.

With the truth model of :mod:`tacmc.analysis.truth_model` (x_t,k = F x_t,k−1 + G ξ_k,
z_k = J x_t,k−1 + L ξ_k) and the filter's own gain K_k — from the filter's own Riccati
recursion on its own model (:mod:`tacmc.filters.kalman`: predict, gain, Joseph update, the
latency hold-off of the engine) — the estimate obeys x̂_k = (I − K H) Φ x̂_{k−1} + K z_k, so
y = [x_t; x̂] is linear:

    y_k = A_k y_{k−1} + B_k ξ_k,   A = [[F, 0], [K J, (I − K H) Φ]],   B = [[G], [K L]]
    M_k = E[y yᵀ] = A M_{k−1} Aᵀ + B Bᵀ

and the estimation error e = x̂ − E x_t (E picks the truth of each filter state) has
second moment W M Wᵀ, W = [−E, I]; its diagonal is the predicted mean-square error (rad²,
(m/s)², …), the Monte Carlo's RMS² over realisations. The mean error is W M[:, 1] (the
column of the constant state). Closed-loop feedback does not change e in a linear model, so
none is applied. The ship motion's random phases are averaged over the samples of
:func:`tacmc.analysis.truth_model.motion_samples`: mean-square errors average, the filter σ
is averaged as the Monte Carlo averages it (RMS over samples).
"""

from __future__ import annotations

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from tacmc.analysis import truth_model as tm
from tacmc.filters import kalman, tuning
from tacmc.frames.rotation import exp_so3, quat_mul, rotvec_to_quat, skew


class History(NamedTuple):
    """Per stored time (leading axis), per filter quantity (SI units squared)."""

    mse: jax.Array  # (T_s, n_q) E[e²]
    mean: jax.Array  # (T_s, n_q) E[e]
    sigma2: jax.Array  # (T_s, n_q) the filter's P diagonal


def filter_p0(su: tm.Setup, k0: tm.Kin, prm: tm.Params):
    """The filter's P₀ at the slave INS's initial attitude, as the engine sets it (with the
    tuning factors of ``prm``): master attitude × nominal mounting, where the truth has μ."""
    return tuning.initial_covariance(su.flay, tm.filter_tuning(su, prm),
                                     k0.c_m_n @ su.c_s0_m) * su.p0_scale2


class Step(NamedTuple):
    """One epoch of the joint system (the pieces, for checks and budgets)."""

    a: jax.Array  # (n_t + n_f, n_t + n_f) A_k
    b: jax.Array  # (n_t + n_f, n_ξ) B_k
    p: jax.Array  # (n_f, n_f) the filter's P after the epoch
    truth: tm.TruthEpoch  # with the deterministic inputs summed into J's constant column and
    #                       the noises scaled by their sources' weights
    model: tm.FilterEpoch  # the filter's model as the engine builds it (its Riccati's)
    gain: jax.Array  # (n_f, m) K_k (0 while the engine holds updates off)


def feedback_map(su: tm.Setup) -> np.ndarray:
    """S (n_t × n_f): the parts of the estimate the engine feeds back into the slave INS
    (δv; φ unless the paper's rate row keeps it open-loop), in the truth's rows. After the
    reset at epoch k the slave INS's errors are x_t − S x̂ (the analysis's x̂ is the
    estimate without feedback, which equals the engine's accumulated corrections)."""
    fc = su.study.filter
    s = np.zeros((su.n_t, su.flay.n))
    if fc.feedback == "closed":
        groups = ["dv"] if su.paper_h else ["dv", "phi"]
        for g in groups:
            s[su.idx[g], su.flay.sl(g)] = np.eye(3)
    return s


def _log_quat(q):
    """Rotation vector of a unit quaternion (scalar first), smooth at the identity (its
    derivative too: forward-mode AD runs through it)."""
    w, v = q[0], q[1:]
    s2 = v @ v
    small = s2 < 1e-16
    s = jnp.sqrt(jnp.where(small, 1.0, s2))
    w = jnp.where(w < 0, -w, w)  # the shorter rotation
    v = jnp.where(q[0] < 0, -v, v)
    scale = jnp.where(small, 2.0 / w * (1.0 - s2 / (3.0 * w * w)), 2.0 * jnp.arctan2(s, w) / s)
    return scale * v


def reset_residual(a, b):
    """The slave INS's attitude error after the engine's φ reset, less its linear part.

    The engine turns the INS by the estimate a = φ̂, q ← q(a) ⊗ q, so an error b before
    the reset (Ĉ = exp(−[b×]) C) becomes −log(exp([a×]) exp(−[b×])) = b − a + ½ a × b + …;
    this returns that less (b − a). With the arm left uncompensated the first update turns
    the slave by several degrees (a 1 m/s velocity residual against a mm/s prior is put into
    the tilt through f^n T), and ½ a × b of that against the 40′ mounting is arcminutes."""
    q = quat_mul(rotvec_to_quat(a), rotvec_to_quat(-b))
    return -_log_quat(q) - (b - a)


def velocity_residual(phi, f_n, dt):
    """The slave INS's velocity error over dt from an attitude error φ (f^n in ENU, the
    interval's mean specific force), less its linear part [f^n×]φ dt:
    (exp(−[φ×]) − I + [φ×]) f^n dt ≈ ½ φ × (φ × f^n) dt."""
    return (exp_so3(-phi) - jnp.eye(3) + skew(phi)) @ f_n * dt


def joint_step(su: tm.Setup, mot, prm: tm.Params, weights, p, kk, mean=None) -> Step:
    """Epoch kk (t = kk T) of one motion sample from the filter's P after epoch kk − 1.

    ``mean`` (n_t + n_f,): E[y_{k−1}] of this motion sample. With it the step is the
    engine's closed loop linearised about the mean trajectory (the slave INS's errors after
    the feedback are large where the arm is left uncompensated): the filter's Φ and Q are
    built, as the engine builds them, from the slave INS's own specific force
    (f^n + its velocity error's change over T) and attitude (exp(−[φ×]) C_s^n); the second
    order of the slave's velocity error in φ (:func:`velocity_residual`) and of the φ reset
    (:func:`reset_residual`) enter the truth, linearised about the mean. ``None``: the plain
    linear system about the true kinematics (the linear-algebra check)."""
    nt, nf = su.n_t, su.flay.n
    ny = nt + nf
    ix = su.idx
    one = ix["one"].start
    w = jnp.asarray(weights)
    nw = tm.noise_weights(su, weights)
    t = kk * su.dt
    kin = tm.kinematics(su, mot, prm, t)
    fe_true = tm.filter_epoch(su, kin, prm)
    te = tm.truth_epoch(su, mot, prm, kin)
    d = sum(w[tm.SOURCES.index(s)] * v for s, v in te.d.items())
    te = te._replace(j=te.j.at[:, one].add(d), l_=te.l_ * nw, g=te.g * nw)
    closed = su.study.filter.feedback == "closed"
    if mean is None:
        fe = fe_true
        t_r = jnp.zeros((nt, ny))
    else:
        sm = jnp.asarray(feedback_map(su))
        c_map = jnp.concatenate([jnp.eye(nt), -sm], axis=1)  # y_{k−1} -> the INS's errors
        c_mean = c_map @ mean
        dv, ph = ix["dv"], ix["phi"]
        phi_c = c_mean[ph]
        r_bar = velocity_residual(phi_c, kin.f_n, su.dt)
        r_jac = jax.jacfwd(velocity_residual)(phi_c, kin.f_n, su.dt)
        # the velocity residual on the truth's δv at k, an affine map of y_{k−1}
        t_r = jnp.zeros((nt, ny)).at[dv].set(r_jac @ c_map[ph])
        t_r = t_r.at[dv, one].add(r_bar - r_jac @ phi_c)
        pre = te.f @ c_mean + t_r @ mean  # the INS's errors at k, before the update
        kin_ins = kin._replace(f_n=kin.f_n + (pre[dv] - c_mean[dv]) / su.dt,
                               c_s_n=exp_so3(-pre[ph]) @ kin.c_s_n)
        fe = tm.filter_epoch(su, kin_ins, prm)
    prior = kalman.predict(kalman.init(jnp.zeros(nf), p), fe.phi, fe.qd)
    gain = kalman.gain(prior.p, fe.h, fe.r, fe.cross)[0]
    p_new = kalman.update(prior, jnp.zeros(fe.h.shape[0]), fe.h, fe.r, fe.cross)[0].p
    if su.latency:  # no update while the master's first windows reach before t = 0
        on = t > su.skip_until
        gain = jnp.where(on, gain, 0.0)
        p_new = jnp.where(on, p_new, prior.p)
    # closed loop: the engine's estimate of the fed-back states is zero at every prior, so
    # its Φ acts on the truth's side only: the estimate without feedback propagates with the
    # true kinematics' Φ (which the INS errors follow); open loop: the engine's own Φ
    phi_est = fe_true.phi if closed else fe.phi
    a = jnp.zeros((ny, ny))
    a = a.at[:nt, :nt].set(te.f)
    a = a.at[nt:, :nt].set(gain @ te.j)
    a = a.at[nt:, nt:].set((jnp.eye(nf) - gain @ fe.h) @ phi_est)
    a = a.at[:nt].add(t_r).at[nt:].add(gain @ te.h_now @ t_r)
    b = jnp.concatenate([te.g, gain @ te.l_], axis=0)
    if mean is not None and closed and not su.paper_h:
        # the φ reset: a = φ̂ fed back = x̂_φ,k − [Φ S x̂_{k−1}]_φ, b = the INS's φ before it
        # = x_t,φ,k − [Φ S x̂_{k−1}]_φ; its residual linearised about their means
        ph, fph = ix["phi"], su.flay.sl("phi")
        m_k = a @ mean
        v_ = jnp.zeros((3, ny)).at[:, nt:].set(-(te.f @ sm)[ph])
        u_a = jnp.zeros((3, ny)).at[:, nt + fph.start:nt + fph.stop].set(jnp.eye(3))
        u_b = jnp.zeros((3, ny)).at[:, ph].set(jnp.eye(3))
        a_bar, b_bar = (u_a @ m_k + v_ @ mean), (u_b @ m_k + v_ @ mean)
        res = reset_residual(a_bar, b_bar)
        ja, jb = jax.jacfwd(reset_residual, argnums=(0, 1))(a_bar, b_bar)
        l_now, l_prev = ja @ u_a + jb @ u_b, (ja + jb) @ v_
        e = jnp.zeros((ny, 3)).at[ph].set(jnp.eye(3))
        a = a + e @ (l_now @ a + l_prev)
        a = a.at[ph, one].add(res - ja @ a_bar - jb @ b_bar)
        b = b + e @ (l_now @ b)
    return Step(a, b, p_new, te, fe, gain)


def initial(su: tm.Setup, mot, prm: tm.Params, weights):
    """(M₀ of the joint state (x̂₀ = 0), the filter's P₀) of one motion sample."""
    nt, nf = su.n_t, su.flay.n
    k0 = tm.kinematics(su, mot, prm, jnp.zeros(()))
    m0 = jnp.zeros((nt + nf, nt + nf)).at[:nt, :nt].set(tm.initial_moment(su, k0, prm, weights))
    return m0, filter_p0(su, k0, prm)


def propagate(su: tm.Setup, mot, prm: tm.Params, weights, extended: bool = True) -> History:
    """The joint second moment of one motion sample, stored every ``store_every`` epochs.

    ``weights`` (len(SOURCES),): each error source's scale (1: all of them; one-hot: that
    source alone, :mod:`tacmc.analysis.budget`). ``extended``: the engine's closed loop
    linearised about the mean of the motion sample (:func:`joint_step`); False: the plain
    linear system."""
    nf = su.flay.n
    one = su.idx["one"].start
    e_mat = jnp.asarray(su.truth_of)
    w_mat = jnp.concatenate([-e_mat, jnp.eye(nf)], axis=1)

    def epoch(carry, kk):
        m, p = carry
        st = joint_step(su, mot, prm, weights, p, kk, m[:, one] if extended else None)
        m = st.a @ m @ st.a.T + st.b @ st.b.T
        return (0.5 * (m + m.T), st.p), None

    @jax.checkpoint
    def block(carry, b):
        ks = b * su.store_every + 1 + jnp.arange(su.store_every)
        carry, _ = jax.lax.scan(epoch, carry, ks)
        m, p = carry
        s = w_mat @ m @ w_mat.T
        return carry, History(jnp.diag(s), w_mat @ m[:, one], jnp.diag(p))

    n_store = su.n_epochs // su.store_every
    _, hist = jax.lax.scan(block, initial(su, mot, prm, weights), jnp.arange(n_store))
    return hist


def analyse(su: tm.Setup, prm: tm.Params, mot, weights=None) -> History:
    """:func:`propagate` for every motion sample (leading axis of ``mot``): History with a
    leading sample axis."""
    if weights is None:
        weights = jnp.ones(len(tm.SOURCES))
    return jax.vmap(lambda mo: propagate(su, mo, prm, weights))(mot)


def compiled(su: tm.Setup):
    """``analyse`` compiled for this setup: (params, motion samples, weights) -> History."""
    return jax.jit(lambda prm, mot, w: analyse(su, prm, mot, w))


class Result(NamedTuple):
    t_s: np.ndarray  # (T_s,)
    quantities: list
    rms: np.ndarray  # (T_s, n_q) predicted RMS over samples (√ of the mean of E[e²])
    sigma: np.ndarray  # (T_s, n_q) filter σ, RMS over samples
    mean: np.ndarray  # (T_s, n_q) predicted mean error, averaged over samples
    rms_se: np.ndarray  # (T_s, n_q) standard error of ``rms`` from the spread over samples
    n_samples: int
    wall_s: float


def summarise(su: tm.Setup, hist: History, wall_s: float = float("nan")) -> Result:
    """Average a sampled History over its samples."""
    mse = np.asarray(hist.mse)
    n = mse.shape[0]
    ms = mse.mean(axis=0)
    rms = np.sqrt(ms)
    # δ-method: se(√m) = se(m) / (2√m)
    se = mse.std(axis=0, ddof=1) / np.sqrt(n) / (2 * np.maximum(rms, 1e-300)) if n > 1 \
        else np.full_like(rms, np.nan)
    t_s = (np.arange(mse.shape[1]) + 1) * su.store_every * su.dt
    return Result(t_s, su.quantities, rms, np.sqrt(np.asarray(hist.sigma2).mean(axis=0)),
                  np.asarray(hist.mean).mean(axis=0), se, n, wall_s)


def run(study, n_samples: int = 16, seed: int = 0) -> Result:
    """The covariance analysis of a study: setup, motion samples, propagation, average."""
    su = tm.setup(study)
    mot = tm.motion_samples(study, n_samples, seed)
    prm = tm.params_of(study)
    t0 = time.perf_counter()
    hist = jax.block_until_ready(compiled(su)(prm, mot, jnp.ones(len(tm.SOURCES))))
    return summarise(su, hist, time.perf_counter() - t0)


def table(res: Result) -> pd.DataFrame:
    """covariance.parquet: one row per stored time × quantity (SI units): t_s, quantity,
    rms_predicted, sigma_filter, mean_predicted, rms_sample_se."""
    nt, nq = res.rms.shape
    return pd.DataFrame({
        "t_s": np.repeat(res.t_s, nq),
        "quantity": np.tile(np.asarray(res.quantities, dtype=object), nt),
        "rms_predicted": res.rms.reshape(-1),
        "sigma_filter": res.sigma.reshape(-1),
        "mean_predicted": res.mean.reshape(-1),
        "rms_sample_se": res.rms_se.reshape(-1),
    })
