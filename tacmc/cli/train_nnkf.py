"""``python -m tacmc.cli.train_nnkf [--out FILE] [--n N] [--val V] [--seed S] [--hidden H]
[--e2e-steps E] [--batch B] [--lr LR] [--weight-decay WD] [--windows F,…] [--eval M]
[hydra overrides…]``: train the NN-aided KF (:mod:`tacmc.filters.nnkf`) end to end,
through the filter.

1. Runs the KF (closed loop, as the studies do) on N + V realisations (mc seed S, distinct
   from the studies' default mc.seed=0), recording per epoch the network's features, Φ, H,
   R, Ĉ_s^n, the KF's prior P and gain, the true error state before and after the
   feedback (:func:`collect`).
2. The covariance schedule: the N runs' prior P, φ in slave axes, averaged per time bin,
   as standard deviations and the Cholesky factor of the correlations
   (:func:`covariance_schedule`).
3. End to end: AdamW through the ``lax.scan`` of the closed loop x⁻ = Φx,
   x⁺ = x⁻ + K_θ(z − Hx⁻), K_θ the KF's gain on the network's P̂⁻, replayed over the
   recorded runs (:func:`replay`), on the estimation error per state in units of the KF's
   RMS error (:func:`e2e_loss`), random batches of B runs, over a curriculum of growing
   windows from t = 0; the network starts at ΔL = 0 (the schedule alone); the V validation
   runs select the parameters (:func:`train_e2e`).
4. Writes the weights file (``.npz``: parameters, normalisation, the covariance schedule,
   the study identity it is valid for) atomically, then runs the KF and the NN-aided KF on
   M fresh realisations (mc.seed=0) and writes ``FILE.eval.json`` with both filters' final
   RMS errors.

``filter=nnkf filter.options.weights=FILE`` then runs it like any filter.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import NamedTuple

import numpy as np

from tacmc.filters.nnkf import (
    FRAMES,
    N_FEATURES,
    features,
    gain_and_posterior,
    identity,
    n_outputs,
    prior_factor,
    rotations,
)
from tacmc.filters.nnkf import setup as nnkf_setup
from tacmc.schema import ConfigError


def recorder(study):
    """The engine's ``record``: per epoch the network's features, Φ, H, R, the cross-
    covariance C (None where the study has none), Ĉ_s^n, the measurement residual
    v = z − H x at the true error state x the rows saw, that x, the true error state after
    the feedback, the KF's gain (n·m), its estimation error and its prior P."""
    t_train = study.chain.duration_s

    def record(e, gain, x_meas, x_next, err, p_prior):
        feat = features(e.t, t_train, e.w_ref, e.f_n, e.c_s_n)
        return (feat, e.phi, e.h, e.r, e.cross, e.c_s_n, e.z - e.h @ x_meas, x_meas, x_next,
                gain.reshape(-1), err, p_prior)

    return record


class Recorded(NamedTuple):
    """KF runs of n realisations × T epochs, as the closed loop needs them (SI).

    With x the true error state the epoch's rows saw and x⁺ the one after the epoch's
    feedback, w_k = x_k − Φ_k x⁺_{k−1} (x⁺_{−1} = 0: the filter starts from x̂ = 0) and
    v_k = z_k − H_k x_k (:func:`replay`)."""

    feat: np.ndarray  # (n, T, 17)
    phi: np.ndarray  # (n, T, s, s)
    h: np.ndarray  # (n, T, m, s)
    r: np.ndarray  # (n, T, m, m)
    cross: np.ndarray | None  # (n, T, s, m) C, or None
    c_s_n: np.ndarray  # (n, T, 3, 3) Ĉ_s^n
    w: np.ndarray  # (n, T, s)
    v: np.ndarray  # (n, T, m)
    p_prior: np.ndarray  # (n, T, s, s) the KF's P⁻
    gain: np.ndarray  # (n, T, s·m) the KF's
    err: np.ndarray  # (n, T, s) the KF's estimation error (after the feedback)
    t: np.ndarray  # (T,) s, the epochs' times

    def runs(self, sl: slice) -> Recorded:
        """These realisations only."""
        return Recorded(*(x[sl] if isinstance(x, np.ndarray) and x.ndim > 1 else x
                          for x in self))


def collect(study, n: int, seed: int) -> Recorded:
    """Run the KF of ``study`` on n realisations (mc seed ``seed``); return what they
    recorded (:class:`Recorded`)."""

    from tacmc.mc import engine

    kf_study = replace(study, filter=replace(study.filter, name="kf", options={}))
    run = engine.run_recorded(kf_study, recorder(kf_study), n, seed)
    feat, phi, h, r, cross, c_s_n, v, x_meas, x_next, gain, err, p_prior = run.aux
    w = engine.process_noise(x_meas, x_next, phi)
    return Recorded(feat, phi, h, r, cross, c_s_n, w, v, p_prior, gain, err, run.t)


def time_bins(t, dense_s: float = 10.0, mid_s: float = 60.0, mid_every_s: float = 1.0,
              every_s: float = 5.0):
    """Bins of the epochs at times t (s): one per epoch to ``dense_s``, then ``mid_every_s``
    long to ``mid_s``, then ``every_s`` long. Returns (their first epochs' indices (B,),
    the times from which each applies (B,) s): half an epoch before its first epoch, so
    that the filter's look-up (last start ≤ t) finds it at every epoch of the bin."""
    dt = t[1] - t[0] if len(t) > 1 else t[0]
    starts, j = [], 0
    while j < len(t):
        starts.append(j)
        tj = t[j]
        step = 1 if tj <= dense_s else max(int(round((mid_every_s if tj <= mid_s
                                                      else every_s) / dt)), 1)
        j += step
    starts = np.asarray(starts)
    return starts, t[starts] - 0.5 * dt


def to_frame(p, c_s_n, rot):
    """P (…, s, s) in the schedule's frame (``rot``: :func:`tacmc.filters.nnkf.rotations`):
    x' = T x with T the identity but on the rotated groups, Ĉ_s^nᵀ on an ENU group held in
    slave axes, Ĉ_s^n on a slave-axis group held in ENU (c_s_n (…, 3, 3))."""
    t = np.broadcast_to(np.eye(p.shape[-1]), p.shape).copy()
    for i0, i1, transpose in rot:
        t[..., i0:i1, i0:i1] = c_s_n if transpose else np.swapaxes(c_s_n, -1, -2)
    return t @ p @ np.swapaxes(t, -1, -2)


def covariance_schedule(rec: Recorded, rot, jitter: float = 1e-12):
    """The training runs' mean prior P per time bin (:func:`time_bins`), in the schedule's
    frame (``rot``: :func:`tacmc.filters.nnkf.rotations`):
    (bin times (B,) s, D (B, s) standard deviations, L̄ (B, s, s) lower Cholesky factors of
    the correlation matrices, ``jitter`` added to their diagonal)."""
    starts, times = time_bins(rec.t)
    edges = list(starts) + [len(rec.t)]
    sds, chols = [], []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        pb = to_frame(rec.p_prior[:, a:b], rec.c_s_n[:, a:b], rot).mean(axis=(0, 1))
        sd = np.sqrt(np.diag(pb))
        corr = pb / np.outer(sd, sd)
        chols.append(np.linalg.cholesky(0.5 * (corr + corr.T) + jitter * np.eye(len(sd))))
        sds.append(sd)
    return times, np.stack(sds), np.stack(chols)


def epoch_gains(params, stats, sd, chol, feat, c_s_n, h, r, cross, rot):
    """K (…, s, m) of the NN-aided KF at each epoch: the KF's gain on P̂⁻ = AAᵀ,
    A = :func:`tacmc.filters.nnkf.prior_factor` (leading axes vmapped; sd, chol per epoch,
    broadcast over the leading realisation axis)."""
    import jax

    x_mean, x_std = stats

    def one(sd_, chol_, f_, c_, h_, r_, cr_):
        a = prior_factor(params, x_mean, x_std, sd_, chol_, f_, c_, rot)
        return gain_and_posterior(a, h_, r_, cr_)[0]

    over_t = jax.vmap(one, in_axes=(0, 0, 0, 0, 0, 0, 0 if cross is not None else None))
    if feat.ndim == 2:
        return over_t(sd, chol, feat, c_s_n, h, r, cross)
    return jax.vmap(over_t, in_axes=(None, None, 0, 0, 0, 0,
                                     0 if cross is not None else None))(
        sd, chol, feat, c_s_n, h, r, cross)


def replay(k, phi, h, w, v, feedback=None):
    """Posterior estimation errors (T, s) of x⁻ = Φx, x⁺ = x⁻ + K(z − Hx⁻) with gains k
    (T, s, m) over one recorded realisation (:class:`Recorded`), as a ``lax.scan``.

    ``feedback``: None (open loop: the error recursion e⁻ = Φe − w, e = e⁻ + K(v − He⁻)), or
    the slices (δv, φ) the engine feeds back into the slave INS after each update. Then the
    scan carries the true error state X beside the estimate, as the closed loop has them:
    X ← ΦX + w, z = HX + v, the update, then δv ← δv − δv̂ and the attitude reset
    Ĉ ← exp([φ̂×])Ĉ, i.e. φ ← −log(exp([φ̂×]) exp(−[φ×])) — exact where the linear form
    φ − φ̂ is off by ½ φ̂ × φ, an error that the early, strongly correlated updates of
    attitude matching amplify to the size of the KF's own error."""
    import jax
    import jax.numpy as jnp

    from tacmc.frames.rotation import exp_so3, log_so3

    n = phi.shape[-1]
    if feedback is None:
        def one(e, inp):
            k_, phi_, h_, w_, v_ = inp
            em = phi_ @ e - w_
            e = em + k_ @ (v_ - h_ @ em)
            return e, e

        return jax.lax.scan(one, jnp.zeros(n), (k, phi, h, w, v))[1]
    dv, ph = feedback

    def one_closed(carry, inp):
        x_hat, x_true = carry
        k_, phi_, h_, w_, v_ = inp
        xp = phi_ @ x_hat
        xt = phi_ @ x_true + w_
        x_hat = xp + k_ @ (h_ @ (xt - xp) + v_)
        if dv is not None:
            xt = xt.at[dv].add(-x_hat[dv])
            x_hat = x_hat.at[dv].set(0.0)
        if ph is not None:
            xt = xt.at[ph].set(-log_so3(exp_so3(x_hat[ph]) @ exp_so3(-xt[ph])))
            x_hat = x_hat.at[ph].set(0.0)
        return (x_hat, xt), x_hat - xt

    return jax.lax.scan(one_closed, (jnp.zeros(n), jnp.zeros(n)), (k, phi, h, w, v))[1]


def feedback_of(study, lay):
    """The (δv, φ) slices the engine feeds back for ``study``'s filter (None: that part is
    not fed back); None when nothing is (open loop)."""
    fc = study.filter
    from tacmc import matching

    rate = any(c.name == "rate" for c in matching.channels_of(matching.scheme_channels(fc)))
    feed_phi = fc.feedback == "closed" and not (fc.rate_h == "paper" and rate)
    if fc.feedback != "closed":
        return None
    return (lay.sl("dv"), lay.sl("phi") if feed_phi else None)


def state_weights(lay) -> np.ndarray:
    """Per-state weight of the end-to-end loss: φ and μ, what the studies report, twice the
    others."""
    return np.concatenate([np.full(3 if g != "delay" else 1,
                                   2.0 if g in ("phi", "mu") else 1.0) for g in lay.groups])


def init_params(n_states: int, hidden: int = 32, seed: int = 0):
    """The network's parameters: 17 → hidden → hidden → n(n+1)/2, tanh, Glorot-scaled
    normal hidden weights, the output layer zero (ΔL = 0: the schedule alone)."""
    import jax
    import jax.numpy as jnp

    sizes = [N_FEATURES, hidden, hidden, n_outputs(n_states)]
    key = jax.random.key(seed)
    params = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        key, k = jax.random.split(key)
        w = (jax.random.normal(k, (a, b)) * np.sqrt(1.0 / a) if i < len(sizes) - 2
             else jnp.zeros((a, b)))
        params.append((w, jnp.zeros(b)))
    return params


def feature_stats(feat: np.ndarray):
    """(mean, std) of the features over realisations and epochs: the input standardisation."""
    x = feat.reshape(-1, feat.shape[-1])
    return x.mean(0), x.std(0) + 1e-12


def e2e_loss(params, stats, sched, norm, weight, batch, feedback=None, rot=(),
             from_epoch: int = 0, worse: float = 0.0):
    """Σ_i weight_i · mean_t log mean_{realisations} (e_i(t) / σ_i(t))² / Σ_i weight_i: the
    closed loop's estimation error over the recorded realisations ``batch`` (feat, Ĉ_s^n, Φ,
    H, R, C, w, v) with the NN-aided KF's gains (``sched``: D (T, s) and L̄ (T, s, s) at
    each epoch), each state in units of a scale at that time (``norm`` (T, s): the trainer
    uses the KF's RMS error over the training runs, so that 0 is the KF's accuracy). The log
    at each epoch puts every state and every time on the same footing: a mean of the
    squares over the run would be the early epochs' alone, where the errors are largest
    relative to the KF's, and training on it trades the final accuracy for them. The log
    also keeps the gradient bounded where a candidate gain makes the loop grow. Only the
    epochs from ``from_epoch`` on count (the whole run is replayed). A state whose mean log
    is above 0 (less accurate than the KF) counts 1 + ``worse`` times: the loss trades no
    state's accuracy below the KF's for another's above it. ``feedback``: as for
    :func:`replay`."""
    import jax
    import jax.numpy as jnp

    feat, c_s_n, phi, h, r, cross, w, v = batch
    k = epoch_gains(params, stats, sched[0], sched[1], feat, c_s_n, h, r, cross, rot)
    e = jax.vmap(lambda *z: replay(*z, feedback=feedback))(k, phi, h, w, v)
    ms = jnp.mean((e / norm) ** 2, axis=0)[from_epoch:]  # (T, s) over the realisations
    per_state = jnp.mean(jnp.log(ms), axis=0)
    per_state = per_state + worse * jnp.maximum(per_state, 0.0)
    return jnp.sum(weight * per_state) / jnp.sum(weight)


def _batch(rec: Recorded):
    """What :func:`e2e_loss` reads of recorded runs, as JAX arrays."""
    import jax.numpy as jnp

    return tuple(None if a is None else jnp.asarray(a)
                 for a in (rec.feat, rec.c_s_n, rec.phi, rec.h, rec.r, rec.cross, rec.w, rec.v))


def train_e2e(rec: Recorded, params, stats, sched, norm, weight, steps, batch: int = 16,
              lr: float = 1e-3, windows=(1.0,), seed: int = 0, val: Recorded | None = None,
              val_every: int = 50, log=None, feedback=None, weight_decay: float = 0.0,
              rot=(), tail: float = 1.0, worse: float = 0.0):
    """AdamW (:mod:`optax`, gradient norm clipped at 1, decoupled weight decay
    ``weight_decay``) on :func:`e2e_loss`, through the scan of the closed loop, over random
    batches of recorded realisations. ``windows``: the curriculum, fractions of the run
    trained on in turn (each over an equal share of the steps: the first fraction's epochs,
    from the start). With ``val``, the parameters of the lowest full-length validation loss
    are returned (the starting ones included); returns (params, history). ``tail``: the
    loss counts the last fraction ``tail`` of each window's epochs; ``worse``: as for
    :func:`e2e_loss`. ``feedback``: as for :func:`replay`."""
    import jax
    import jax.numpy as jnp
    import optax

    opt = optax.chain(optax.clip_by_global_norm(1.0),
                      optax.adamw(optax.cosine_decay_schedule(lr, max(steps, 1), alpha=0.1),
                                  weight_decay=weight_decay))
    state = opt.init(params)
    n_real, n_t = rec.phi.shape[0], rec.phi.shape[1]
    data = _batch(rec)
    sched = tuple(jnp.asarray(a) for a in sched)
    norm, weight = jnp.asarray(norm), jnp.asarray(weight)
    grad_fns = {}

    def grad_fn(n_e):
        if n_e not in grad_fns:
            # the recorded data are arguments, not constants folded into the program
            def step(ps, st, idx, data, sched, norm, weight):
                bt = tuple(None if a is None else a[idx, :n_e] for a in data)
                val_, g = jax.value_and_grad(e2e_loss)(
                    ps, stats, tuple(a[:n_e] for a in sched), norm[:n_e], weight, bt,
                    feedback, rot, int(n_e * (1.0 - tail)), worse)
                upd, st = opt.update(g, st, ps)
                return optax.apply_updates(ps, upd), st, val_
            grad_fns[n_e] = jax.jit(step)
        return grad_fns[n_e]

    best, best_loss, hist = params, np.inf, []
    if val is not None:
        vdata = _batch(val)
        val_fn = jax.jit(lambda ps, d, sc, nm, wt: e2e_loss(ps, stats, sc, nm, wt, d,
                                                            feedback, rot,
                                                            int(n_t * (1.0 - tail)), worse))

        def val_loss(ps):
            return float(val_fn(ps, vdata, sched, norm, weight))
        best_loss = val_loss(params)
        hist.append({"step": -1, "window_s": float(rec.t[-1]), "loss": np.nan,
                     "val_loss": best_loss})
        if log is not None:
            log(hist[-1])
    key = jax.random.key(seed)
    for i in range(steps):
        frac = windows[min(i * len(windows) // steps, len(windows) - 1)]
        n_e = max(int(round(frac * n_t)), 1)
        idx = jax.random.choice(jax.random.fold_in(key, i), n_real, (min(batch, n_real),),
                                replace=False)
        params, state, loss = grad_fn(n_e)(params, state, idx, data, sched, norm, weight)
        row = {"step": i, "window_s": float(rec.t[n_e - 1]), "loss": float(loss)}
        if val is not None and (i % val_every == val_every - 1 or i == steps - 1):
            vl = val_loss(params)
            row["val_loss"] = vl
            if n_e == n_t and np.isfinite(vl) and vl < best_loss:
                best, best_loss = params, vl
        hist.append(row)
        if log is not None:
            log(row)
    if val is None or not np.isfinite(best_loss):
        best = params
    return best, hist


def save(path: Path, params, stats, schedule, meta: dict) -> None:
    """Write the weights file atomically (temp file in the same directory, then rename):
    the parameters, the input standardisation ``stats`` (mean, std), the covariance
    ``schedule`` (bin times, D, L̄) and ``meta``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {f"w{i}": np.asarray(w) for i, (w, _) in enumerate(params)}
    arrays |= {f"b{i}": np.asarray(b) for i, (_, b) in enumerate(params)}
    arrays |= dict(zip(("x_mean", "x_std"), map(np.asarray, stats), strict=True))
    arrays |= dict(zip(("p_t", "p_sd", "p_chol"), map(np.asarray, schedule), strict=True))
    meta = dict(meta, n_layers=len(params))
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        with open(tmp, "wb") as fh:
            np.savez(fh, meta=np.asarray(json.dumps(meta)), **arrays)
        os.chmod(tmp, 0o644)  # mkstemp makes it owner-only
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def schedule_at(schedule, t):
    """The covariance schedule's (D (T, s), L̄ (T, s, s)) at the epochs' times t (T,) s."""
    from tacmc.filters.nnkf import _last_at

    times, sd, chol = schedule
    import jax.numpy as jnp

    return (np.asarray(_last_at(times, sd, jnp.asarray(t))),
            np.asarray(_last_at(times, chol, jnp.asarray(t))))


def compose_study(overrides: list):
    """``(AppConfig, Study)`` of ``python -m tacmc OVERRIDES``, validated as the command
    validates it (:func:`tacmc.api.compose`: an unknown key, group option or malformed
    override is a :class:`tacmc.schema.ConfigError`)."""
    from tacmc import api

    return api.compose(overrides)


def writable_target(out: Path) -> None:
    """Refuse, before any training, a weights path that names a folder or a place this
    process cannot write (its folder is made if missing)."""
    if out.is_dir():
        raise ConfigError(f"--out={str(out)!r}: is a folder; allowed: a file path ending "
                          "in .npz")
    if out.suffix != ".npz":
        raise ConfigError(f"--out={str(out)!r}: a weights file ends in .npz")
    blocker = next((a for a in out.parents if a.exists()), None)
    if blocker is not None and not blocker.is_dir():
        raise ConfigError(f"--out={str(out)!r}: cannot write there ({blocker} is a file, not "
                          "a folder)")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.", suffix=".probe")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise ConfigError(f"--out={str(out)!r}: cannot write there "
                          f"({e.strerror or e})") from None


def final_rms(res: dict) -> dict:
    """Final-time RMS error per quantity over the valid realisations (SI units)."""
    ok = ~np.asarray(res["diverged"])
    e = res["err"][ok, -1]
    return {q: float(np.sqrt(np.mean(e[:, i] ** 2))) for i, q in enumerate(res["quantities"])}


def kf_relative(e, err, tail: int):
    """Per state, the RMS over realisations and the last ``tail`` epochs of the errors e
    (n, T, s) over that of the KF's err: what the held-out check compares, on a replay."""
    a = np.sqrt(np.mean(np.asarray(e)[:, -tail:] ** 2, axis=(0, 1)))
    return a / np.sqrt(np.mean(err[:, -tail:] ** 2, axis=(0, 1)))


def argument_problem(a) -> tuple | str:
    """The curriculum's windows (fractions of the run) of the parsed arguments ``a``, or the
    one line saying what is wrong with them: counts below their bound, a non-finite or
    negative rate, weight or decay, a tail or window outside (0, 1]."""
    bounds = {"n": (1, "an integer >= 1"), "hidden": (1, "an integer >= 1"),
              "batch": (1, "an integer >= 1"), "val": (0, "an integer >= 0"),
              "eval": (0, "an integer >= 0"), "e2e_steps": (0, "an integer >= 0"),
              "seed": (0, "an integer >= 0")}
    for k, (lo, what) in bounds.items():
        if getattr(a, k) < lo:
            return f"--{k.replace('_', '-')}={getattr(a, k)}: must be {what}"
    for k, positive in (("lr", True), ("weight_decay", False), ("worse", False)):
        v = getattr(a, k)
        if not math.isfinite(v) or v < 0 or (positive and v == 0):
            return (f"--{k.replace('_', '-')}={v}: must be a finite number "
                    f"{'> 0' if positive else '>= 0'}")
    if not 0 < a.tail <= 1:
        return f"--tail={a.tail}: must be in (0, 1]"
    try:
        windows = tuple(float(w) for w in a.windows.split(","))
        if not windows or not all(0 < w <= 1 for w in windows) or windows[-1] != 1:
            raise ValueError
    except ValueError:
        return (f"--windows={a.windows!r}: must be fractions in (0, 1], comma-separated, the "
                "last 1")
    return windows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tacmc.cli.train_nnkf",
                                 description="Train the NN-aided KF end to end through the "
                                 "filter's closed loop on recorded KF runs, evaluate on fresh "
                                 "runs.")
    tr = ap
    tr.add_argument("--out", default=None, help="weights file (default: "
                    "nnkf_weights/<matching>.npz, the file filter=nnkf reads for the scheme)")
    tr.add_argument("--n", type=int, default=64, help="training realisations")
    tr.add_argument("--val", type=int, default=16, help="validation realisations (the next "
                    "ones of the training seed; they select the parameters)")
    tr.add_argument("--seed", type=int, default=1000, help="training mc seed (≠ studies')")
    tr.add_argument("--hidden", type=int, default=32, help="hidden units per layer")
    tr.add_argument("--frame", default="slave", choices=tuple(FRAMES),
                    help="the covariance schedule's frame: slave (φ in slave axes) or enu "
                    "(μ, θ, θ̇ in ENU)")
    tr.add_argument("--e2e-steps", type=int, default=300, help="end-to-end AdamW steps")
    tr.add_argument("--batch", type=int, default=16, help="realisations per end-to-end step")
    tr.add_argument("--lr", type=float, default=3e-4, help="end-to-end learning rate")
    tr.add_argument("--weight-decay", type=float, default=1e-4, help="AdamW weight decay")
    tr.add_argument("--windows", default="1",
                    help="curriculum: fractions of the run, trained on in turn, from t = 0")
    tr.add_argument("--tail", type=float, default=0.5,
                    help="the loss counts the last fraction of each window's epochs")
    tr.add_argument("--worse", type=float, default=4.0,
                    help="extra weight of a state's loss where it is less accurate than the KF")
    tr.add_argument("--eval", type=int, default=256, help="held-out realisations (seed 0)")
    tr.add_argument("overrides", nargs="*", help="Hydra overrides of the study, as for "
                    "python -m tacmc (the filter is forced to the KF for training)")
    a = ap.parse_args(argv)
    windows = argument_problem(a)
    if isinstance(windows, str):
        print(f"tacmc.cli.train_nnkf: {windows}", file=sys.stderr)
        return 2
    try:
        app, study = compose_study(a.overrides + ["filter=kf"])
        from tacmc.mc.study import layout_of

        lay = layout_of(study.filter)
        e = study.chain.errors
        if study.filter.misalignment == "large" or e.delay_s > 0 or e.delay_jitter_s > 0 \
                or study.filter.delay_state:
            raise ConfigError("the closed loop of tacmc.filters.nnkf is trained for the "
                              "small-misalignment model without latency; allowed: "
                              "filter.misalignment=small, no delay")
        out = Path(a.out) if a.out else Path("nnkf_weights") / f"{study.filter.matching}.npz"
        writable_target(out)
    except ConfigError as e:
        print(f"tacmc.cli.train_nnkf: bad configuration: {e}", file=sys.stderr)
        return 2
    from tacmc.filters import error_model

    print(f"tacmc.cli.train_nnkf: training for matching={study.filter.matching}, "
          f"writing {out}", flush=True)
    t0 = time.perf_counter()
    rec_all = collect(study, a.n + a.val, a.seed)
    rec = rec_all.runs(slice(0, a.n))
    val = rec_all.runs(slice(a.n, None)) if a.val else None
    del rec_all
    t_collect = time.perf_counter() - t0
    rot = rotations(lay, a.frame)
    schedule = covariance_schedule(rec, rot)
    sched_t = schedule_at(schedule, rec.t)
    # each state at each epoch in units of the KF's RMS error there (training runs)
    norm = np.sqrt(np.mean(rec.err ** 2, axis=0)) + 1e-300  # (T, s)
    stats = feature_stats(rec.feat)
    params = init_params(lay.n, a.hidden)
    fb = feedback_of(study, lay)
    weight = state_weights(lay)
    tail = max(int(round(10.0 / (rec.t[1] - rec.t[0]))), 1) if len(rec.t) > 1 else 1
    names = error_model.quantity_names(lay)

    def report(tag, ps):
        if val is None:
            return {}
        import jax

        k = epoch_gains(ps, stats, *sched_t, val.feat, val.c_s_n, val.h, val.r, val.cross,
                        rot)
        ev = jax.jit(jax.vmap(lambda *z: replay(*z, feedback=fb)))(k, val.phi, val.h, val.w,
                                                                    val.v)
        rel = kf_relative(ev, val.err, tail)
        print(f"  {tag}: validation RMS / KF's, last 10 s: " + " ".join(
            f"{q} {r:.2f}" for q, r in zip(names, rel, strict=True)
            if q.split("_")[0] in ("phi", "mu", "theta") and q.count("_") == 1), flush=True)
        return dict(zip(names, map(float, rel), strict=True))

    rel_start = report("schedule alone (ΔL = 0)", params)
    t_sched = time.perf_counter() - t0 - t_collect

    def log(row):
        if row["step"] % 50 == 0 or "val_loss" in row:
            loss = "" if not np.isfinite(row["loss"]) else f" loss {row['loss']:8.4f}"
            print(f"  step {row['step']:5d} window {row['window_s']:6.1f} s{loss}"
                  + (f" val {row['val_loss']:8.4f}" if "val_loss" in row else ""), flush=True)

    params, hist = train_e2e(rec, params, stats, sched_t, norm, weight, a.e2e_steps,
                             a.batch, a.lr, windows, val=val, log=log, feedback=fb,
                             weight_decay=a.weight_decay, rot=rot, tail=a.tail,
                             worse=a.worse)
    t_e2e = time.perf_counter() - t0 - t_collect - t_sched
    rel_e2e = report("end to end", params)
    full = [r for r in hist if "val_loss" in r and r["window_s"] == float(rec.t[-1])]
    meta = {"identity": identity(study), "setup": nnkf_setup(study),
            "trained_duration_s": study.chain.duration_s,
            "training": "end-to-end through the closed loop (the network's ΔL starts at 0: "
                        "the covariance schedule alone)",
            "frame": a.frame, "n_train": a.n, "n_val": a.val, "train_seed": a.seed,
            "hidden": a.hidden,
            "e2e_steps": a.e2e_steps, "batch": a.batch, "lr": a.lr,
            "weight_decay": a.weight_decay, "windows": list(windows), "tail": a.tail,
            "worse": a.worse,
            "final_loss": hist[-1]["loss"] if hist else None,
            "val_loss_start": full[0]["val_loss"] if full else None,
            "val_loss": min((r["val_loss"] for r in full), default=None),
            "val_rel_start": rel_start, "val_rel": rel_e2e,
            "overrides": a.overrides, "collect_s": t_collect, "e2e_s": t_e2e}
    save(out, params, stats, schedule, meta)
    print(f"tacmc.cli.train_nnkf: {a.n} + {a.val} KF runs ({t_collect:.0f} s), end to end "
          f"{a.e2e_steps} steps ({t_e2e:.0f} s) → {out}", flush=True)
    if a.eval:
        from tacmc.mc import engine

        ev = {}
        for name in ("kf", "nnkf"):
            opts = {"weights": str(out)} if name == "nnkf" else {}
            st = replace(study, filter=replace(study.filter, name=name, options=opts))
            r = engine.run(st, a.eval, seed=app.mc.seed, progress=False)
            ev[name] = {"final_rms": final_rms(r), "diverged": int(r["diverged"].sum()),
                        "wall_s": r["wall_s"]}
        ev["meta"] = meta
        ev["n_eval"], ev["eval_seed"] = a.eval, app.mc.seed
        ev["command"] = "python -m tacmc.cli.train_nnkf " + " ".join(
            argv if argv is not None else sys.argv[1:])
        Path(str(out) + ".eval.json").write_text(json.dumps(ev, indent=1))
        from tacmc.units import ARCMIN

        print(f"held-out ({a.eval} realisations, mc.seed={app.mc.seed}) final RMS, arcmin:")
        for q in ev["kf"]["final_rms"]:
            if q.split("_")[0] in ("mu", "phi", "theta") and q.count("_") == 1:
                k_, n_ = ev["kf"]["final_rms"][q], ev["nnkf"]["final_rms"][q]
                print(f"  {q:8s} kf {k_ / ARCMIN:7.3f}   nnkf {n_ / ARCMIN:7.3f}   "
                      f"ratio {n_ / k_:5.2f}")
        print(f"  diverged: kf {ev['kf']['diverged']}, nnkf {ev['nnkf']['diverged']}")
    return 0


def entry() -> int:
    """``python -m tacmc.cli.train_nnkf``: the process set up as for a study (one XLA
    device per core, the compilation cache; a JAX backend that cannot start is one line),
    then :func:`main`."""
    import tacmc

    try:
        tacmc.setup_process()
    except ConfigError as e:
        print(f"tacmc.cli.train_nnkf: bad configuration: {e}", file=sys.stderr)
        return 2
    return main()


if __name__ == "__main__":
    sys.exit(entry())
