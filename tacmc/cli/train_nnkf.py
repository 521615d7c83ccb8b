"""``python -m tacmc.cli.train_nnkf [--out FILE] [--n N] [--val V] [--seed S] [--hidden H]
[--steps K] [--e2e-steps E] [--batch B] [--lr LR] [--weight-decay WD] [--windows F,…]
[--eval M] [hydra overrides…]``: train the NN-aided KF's gain network (:mod:`tacmc.filters.nnkf`)
end to end, through the filter.

1. Runs the KF (closed loop, as the studies do) on N + V realisations (mc seed S, distinct
   from the studies' default mc.seed=0), recording per epoch the network's features, Φ, H,
   the true error state before and after the feedback and the KF's gain (:func:`collect`).
2. Warm start: least squares of the network on the KF's gains in units of their RMS
   schedule s(t) (:func:`fit`, :func:`gain_schedule`).
3. End to end: AdamW through the ``lax.scan`` of the state recursion x⁻ = Φx,
   x⁺ = x⁻ + K_θ(z − Hx⁻), replayed closed loop over the recorded runs (:func:`replay`),
   on the estimation error per state in units of the KF's RMS error (:func:`e2e_loss`),
   random batches of B runs, over a curriculum of growing windows from t = 0; the V
   validation runs select the parameters (:func:`train_e2e`).
4. Writes the weights file (``.npz``: parameters, normalisation, gain scale and σ schedules,
   the study identity it is valid for) atomically, then runs the KF and the NN-aided KF on
   M fresh realisations (mc.seed=0) and writes ``FILE.eval.json`` with both filters' final
   RMS errors.

``filter=nnkf filter.options.weights=FILE`` then runs it like any filter.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import NamedTuple

import numpy as np

from tacmc.filters.nnkf import N_FEATURES, features, identity
from tacmc.schema import ConfigError


def recorder(study):
    """The engine's ``record``: per epoch the network's features, Φ, H, the measurement
    residual v = z − H x at the true error state x the rows saw, that x, the true error
    state after the feedback, the KF's gain (n·m) and its estimation error."""
    t_train = study.chain.duration_s

    def record(e, gain, x_meas, x_next, err):
        feat = features(e.t, t_train, e.w_ref, e.f_n, e.c_s_n)
        return (feat, e.phi, e.h, e.z - e.h @ x_meas, x_meas, x_next, gain.reshape(-1), err)

    return record


class Recorded(NamedTuple):
    """KF runs of n realisations × T epochs, as the state recursion needs them (SI).

    With x the true error state the epoch's rows saw and x⁺ the one after the epoch's
    feedback, w_k = x_k − Φ_k x⁺_{k−1} (x⁺_{−1} = 0: the filter starts from x̂ = 0) and
    v_k = z_k − H_k x_k; any gain sequence K_k then has the estimation error
    e⁻_k = Φ_k e_{k−1} − w_k, e_k = e⁻_k + K_k (v_k − H_k e⁻_k) (e_{−1} = 0), feedback or not
    (:func:`replay`)."""

    feat: np.ndarray  # (n, T, 17)
    phi: np.ndarray  # (n, T, s, s)
    h: np.ndarray  # (n, T, m, s)
    w: np.ndarray  # (n, T, s)
    v: np.ndarray  # (n, T, m)
    gain: np.ndarray  # (n, T, s·m) the KF's
    err: np.ndarray  # (n, T, s) the KF's estimation error (after the feedback)
    t: np.ndarray  # (T,) s, the epochs' times


def collect(study, n: int, seed: int):
    """Run the KF of ``study`` on n realisations (mc seed ``seed``); return
    (:class:`Recorded`, σ time (T_s,), RMS KF σ (T_s, states))."""

    from tacmc.mc import engine

    kf_study = replace(study, filter=replace(study.filter, name="kf", options={}))
    run = engine.run_recorded(kf_study, recorder(kf_study), n, seed)
    feat, phi, h, v, x_meas, x_next, gain, err = run.aux
    w = engine.process_noise(x_meas, x_next, phi)
    sigma = run.hist.sigma  # (n, T_s, states)
    # σ at t is the schedule's last entry ≤ t; t = 0 takes the first stored σ
    rms = np.sqrt((np.concatenate([sigma[:, :1], sigma], axis=1) ** 2).mean(axis=0))
    return Recorded(feat, phi, h, w, v, gain, err, run.t), np.concatenate([[0.0], run.t_s]), rms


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


def gain_schedule(rec: Recorded, dense_s: float = 10.0, every_s: float = 1.0):
    """The KF's RMS gain per entry over realisations and time bins: (bin start times (B,),
    scale (B, s·m)); one bin per epoch for the first ``dense_s`` s, then ``every_s`` bins."""
    dt = rec.t[1] - rec.t[0] if len(rec.t) > 1 else rec.t[0]
    n_dense = min(int(round(dense_s / dt)), len(rec.t))
    per = max(int(round(every_s / dt)), 1)
    starts = list(range(n_dense)) + list(range(n_dense, len(rec.t), per))
    edges = starts + [len(rec.t)]
    g2 = rec.gain ** 2
    scale = np.stack([np.sqrt(g2[:, a:b].mean(axis=(0, 1)))
                      for a, b in zip(edges[:-1], edges[1:], strict=True)])
    # the lookup (last start ≤ t) is by time: epoch j is at t = (j + 1) dt
    return (np.asarray(starts) + 1) * dt - 0.5 * dt, scale


def mlp(ps, h):
    """The network on standardised inputs: tanh hidden layers, a linear output."""
    import jax.numpy as jnp

    for i, (w, b) in enumerate(ps):
        h = h @ w + b
        if i < len(ps) - 1:
            h = jnp.tanh(h)
    return h


def gains(params, stats, k_scale, feat):
    """K (…, T, s·m) of the network for features (…, T, 17) with the gain scale (T, s·m) of
    their epochs: (MLP(standardised features) · y_std + y_mean) ⊙ scale."""
    x_mean, x_std, y_mean, y_std = stats
    return (mlp(params, (feat - x_mean) / x_std) * y_std + y_mean) * k_scale


def state_weights(lay) -> np.ndarray:
    """Per-state weight of the end-to-end loss: φ and μ, what the studies report, twice the
    others."""
    return np.concatenate([np.full(3 if g != "delay" else 1,
                                   2.0 if g in ("phi", "mu") else 1.0) for g in lay.groups])


def e2e_loss(params, stats, k_scale, norm, weight, batch, feedback=None):
    """Σ_i weight_i · log mean_{realisations, epochs} (e_i / σ_i(t))²: the state recursion's
    estimation error over the recorded realisations ``batch`` (feat, Φ, H, w, v), each
    state in units of a scale at that time (``norm`` (T, s): the trainer uses the KF's RMS
    error over the training runs, so that 0 is the KF's accuracy). The log of each state's
    mean square makes a relative improvement count the same for every state, and keeps the
    gradient bounded where a candidate gain makes the recursion grow. ``feedback``: as for
    :func:`replay`."""
    import jax
    import jax.numpy as jnp

    feat, phi, h, w, v = batch
    b, t, s, m = h.shape[0], h.shape[1], h.shape[3], h.shape[2]
    k = gains(params, stats, k_scale, feat).reshape(b, t, s, m)
    e = jax.vmap(lambda *z: replay(*z, feedback=feedback))(k, phi, h, w, v)
    ms = jnp.mean((e / norm) ** 2, axis=(0, 1))
    return jnp.sum(weight * jnp.log(ms)) / jnp.sum(weight)


def train_e2e(rec: Recorded, params, stats, k_scale, norm, weight, steps, batch: int = 16,
              lr: float = 1e-3, windows=(1.0,), seed: int = 0, val: Recorded | None = None,
              val_every: int = 50, log=None, feedback=None, weight_decay: float = 0.0):
    """AdamW (:mod:`optax`, gradient norm clipped at 1, decoupled weight decay
    ``weight_decay``) on :func:`e2e_loss`, through the scan
    of the state recursion, over random batches of recorded realisations. ``windows``: the
    curriculum, fractions of the run trained on in turn (each over an equal share of the
    steps: the first fraction's epochs, from the start). With ``val``, the parameters of the
    lowest full-length validation loss are returned; returns (params, history).
    ``feedback``: as for :func:`replay`."""
    import jax
    import jax.numpy as jnp
    import optax

    opt = optax.chain(optax.clip_by_global_norm(1.0),
                      optax.adamw(optax.cosine_decay_schedule(lr, steps, alpha=0.1),
                                  weight_decay=weight_decay))
    state = opt.init(params)
    n_real, n_t = rec.phi.shape[0], rec.phi.shape[1]
    data = tuple(jnp.asarray(a) for a in (rec.feat, rec.phi, rec.h, rec.w, rec.v))
    k_scale, norm, weight = jnp.asarray(k_scale), jnp.asarray(norm), jnp.asarray(weight)
    grad_fns = {}

    def grad_fn(n_e):
        if n_e not in grad_fns:
            # the recorded data are arguments, not constants folded into the program
            def step(ps, st, idx, data, k_scale, norm, weight):
                bt = tuple(a[idx, :n_e] for a in data)
                val_, g = jax.value_and_grad(e2e_loss)(ps, stats, k_scale[:n_e], norm[:n_e],
                                                       weight, bt, feedback)
                upd, st = opt.update(g, st, ps)
                return optax.apply_updates(ps, upd), st, val_
            grad_fns[n_e] = jax.jit(step)
        return grad_fns[n_e]

    if val is not None:
        vdata = tuple(jnp.asarray(a) for a in (val.feat, val.phi, val.h, val.w, val.v))
        val_fn = jax.jit(lambda ps, d, k, nm, wt: e2e_loss(ps, stats, k, nm, wt, d, feedback))

        def val_loss(ps):
            return val_fn(ps, vdata, k_scale, norm, weight)
    key = jax.random.key(seed)
    best, best_loss, hist = params, np.inf, []
    for i in range(steps):
        frac = windows[min(i * len(windows) // steps, len(windows) - 1)]
        n_e = max(int(round(frac * n_t)), 1)
        idx = jax.random.choice(jax.random.fold_in(key, i), n_real, (min(batch, n_real),),
                                replace=False)
        params, state, loss = grad_fn(n_e)(params, state, idx, data, k_scale, norm, weight)
        row = {"step": i, "window_s": float(rec.t[n_e - 1]), "loss": float(loss)}
        if val is not None and (i % val_every == val_every - 1 or i == steps - 1):
            vl = float(val_loss(params))
            row["val_loss"] = vl
            if n_e == n_t and np.isfinite(vl) and vl < best_loss:
                best, best_loss = params, vl
        hist.append(row)
        if log is not None:
            log(row)
    if val is None or not np.isfinite(best_loss):
        best = params
    return best, hist


def fit(x, y, hidden: int = 32, steps: int = 4000, batch: int = 4096, lr: float = 3e-3,
        seed: int = 0):
    """Least-squares fit of the gain network on standardised data; returns (params, stats,
    final training loss)."""
    import jax
    import jax.numpy as jnp
    import optax

    x_mean, x_std = x.mean(0), x.std(0) + 1e-12
    y_mean, y_std = y.mean(0), y.std(0) + 1e-30
    xn = jnp.asarray((x - x_mean) / x_std)
    yn = jnp.asarray((y - y_mean) / y_std)
    sizes = [x.shape[1], hidden, hidden, y.shape[1]]
    key = jax.random.key(seed)
    params = []
    for a, b in zip(sizes[:-1], sizes[1:], strict=True):
        key, k = jax.random.split(key)
        params.append((jax.random.normal(k, (a, b)) * np.sqrt(1.0 / a), jnp.zeros(b)))

    def loss(ps, xb, yb):
        return jnp.mean((mlp(ps, xb) - yb) ** 2)

    opt = optax.adam(optax.cosine_decay_schedule(lr, steps))
    state = opt.init(params)

    @jax.jit
    def train_step(ps, st, k, xn, yn):  # the data as arguments, not folded constants
        idx = jax.random.randint(k, (batch,), 0, xn.shape[0])
        val, grads = jax.value_and_grad(loss)(ps, xn[idx], yn[idx])
        upd, st = opt.update(grads, st, ps)
        return optax.apply_updates(ps, upd), st, val

    for i in range(steps):
        params, state, _ = train_step(params, state, jax.random.fold_in(key, i), xn, yn)
    final = float(loss(params, xn, yn))
    return params, (x_mean, x_std, y_mean, y_std), final


def save(path: Path, params, stats, sigma_t, sigma, meta: dict, k_scale=None) -> None:
    """Write the weights file atomically (temp file in the same directory, then rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {f"w{i}": np.asarray(w) for i, (w, _) in enumerate(params)}
    arrays |= {f"b{i}": np.asarray(b) for i, (_, b) in enumerate(params)}
    arrays |= dict(zip(("x_mean", "x_std", "y_mean", "y_std"), stats, strict=True))
    if k_scale is not None:  # (bin start times (B,), gain scale (B, n·m))
        arrays |= {"k_scale_t": np.asarray(k_scale[0]), "k_scale": np.asarray(k_scale[1])}
    meta = dict(meta, n_layers=len(params))
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        with open(tmp, "wb") as fh:
            np.savez(fh, sigma_t=sigma_t, sigma=sigma, meta=np.asarray(json.dumps(meta)),
                     **arrays)
        os.chmod(tmp, 0o644)  # mkstemp makes it owner-only
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def compose_study(overrides: list):
    """The study of ``python -m tacmc OVERRIDES`` (composed and validated by Hydra)."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from tacmc.cli import app as cli

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=cli.CONF_DIR, version_base=None, job_name="nnkf"):
        cfg = compose(config_name="config", overrides=list(overrides))
    GlobalHydra.instance().clear()
    return cli.to_study(cfg)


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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tacmc.cli.train_nnkf",
                                 description="Train the NN-aided KF's gain network end to end "
                                 "through the filter's state recursion on recorded KF runs, "
                                 "evaluate on fresh runs.")
    tr = ap
    tr.add_argument("--out", default="nnkf_weights/vel_rate.npz", help="weights file")
    tr.add_argument("--n", type=int, default=64, help="training realisations")
    tr.add_argument("--val", type=int, default=16, help="validation realisations (the next "
                    "ones of the training seed; they select the parameters)")
    tr.add_argument("--seed", type=int, default=1000, help="training mc seed (≠ studies')")
    tr.add_argument("--every", type=int, default=2, help="warm start: every k-th epoch")
    tr.add_argument("--hidden", type=int, default=32, help="hidden units per layer")
    tr.add_argument("--steps", type=int, default=2000, help="warm-start Adam steps "
                    "(least squares on the KF's gains in scale units)")
    tr.add_argument("--e2e-steps", type=int, default=600, help="end-to-end Adam steps")
    tr.add_argument("--batch", type=int, default=16, help="realisations per end-to-end step")
    tr.add_argument("--lr", type=float, default=1e-3, help="end-to-end learning rate")
    tr.add_argument("--weight-decay", type=float, default=1e-4, help="AdamW weight decay")
    tr.add_argument("--warm-scale", type=float, default=1.0, help="the warm start's gains "
                    "× this (< 1: damped)")
    tr.add_argument("--windows", default="0.05,0.2,0.5,1",
                    help="curriculum: fractions of the run, trained on in turn")
    tr.add_argument("--eval", type=int, default=256, help="held-out realisations (seed 0)")
    tr.add_argument("overrides", nargs="*", help="Hydra overrides of the study, as for "
                    "python -m tacmc (the filter is forced to the KF for training)")
    a = ap.parse_args(argv)
    for k in ("n", "every", "hidden", "steps", "batch"):
        if getattr(a, k) < 1:
            print(f"tacmc.cli.train_nnkf: --{k}={getattr(a, k)}: must be >= 1", file=sys.stderr)
            return 2
    try:
        windows = tuple(float(w) for w in a.windows.split(","))
        if not windows or not all(0 < w <= 1 for w in windows) or windows[-1] != 1:
            raise ValueError
    except ValueError:
        print(f"tacmc.cli.train_nnkf: --windows={a.windows!r}: must be fractions in (0, 1], "
              "comma-separated, the last 1", file=sys.stderr)
        return 2
    try:
        app, study = compose_study(a.overrides + ["filter=kf"])
        from tacmc.mc.study import layout_of

        lay = layout_of(study.filter)
        e = study.chain.errors
        if study.filter.misalignment == "large" or e.delay_s > 0 or e.delay_jitter_s > 0 \
                or study.filter.delay_state:
            raise ConfigError("the state recursion of tacmc.filters.nnkf is trained for the "
                              "small-misalignment model without latency; allowed: "
                              "filter.misalignment=small, no delay")
    except ConfigError as e:
        print(f"tacmc.cli.train_nnkf: bad configuration: {e}", file=sys.stderr)
        return 2
    import jax.numpy as jnp

    out = Path(a.out)
    t0 = time.perf_counter()
    rec_all, sigma_t, sigma = collect(study, a.n + a.val, a.seed)
    rec = Recorded(*(x[:a.n] if x.ndim > 1 else x for x in rec_all))
    val = Recorded(*(x[a.n:] if x.ndim > 1 else x for x in rec_all)) if a.val else None
    del rec_all
    t_collect = time.perf_counter() - t0
    n_s, m = rec.h.shape[3], rec.h.shape[2]
    k_scale = gain_schedule(rec)
    from tacmc.filters.nnkf import _last_at

    scale_t = np.asarray(_last_at(k_scale[0], k_scale[1], jnp.asarray(rec.t)))  # (T, s·m)
    # each state at each epoch in units of the KF's RMS error there (training runs)
    norm = np.sqrt(np.mean(rec.err ** 2, axis=0)) + 1e-300  # (T, s)
    # warm start: least squares on the KF's gains in units of the scale schedule
    x = rec.feat[:, ::a.every].reshape(-1, N_FEATURES)
    y = (rec.gain / np.where(scale_t > 0, scale_t, 1.0))[:, ::a.every].reshape(-1, n_s * m)
    params, stats, ls_loss = fit(x, y, a.hidden, a.steps)
    # a damped warm start (the network's gains × warm_scale) where the fitted gains alone
    # make the loop grow too fast for the gradient to recover
    stats = (stats[0], stats[1], stats[2] * a.warm_scale, stats[3] * a.warm_scale)
    del x, y
    t_fit = time.perf_counter() - t0 - t_collect
    fb = feedback_of(study, lay)
    weight = state_weights(lay)
    tail = max(int(round(10.0 / (rec.t[1] - rec.t[0]))), 1) if len(rec.t) > 1 else 1

    def report(tag, ps):
        if val is None:
            return {}
        import jax

        k = gains(ps, stats, jnp.asarray(scale_t), jnp.asarray(val.feat))
        ev = jax.jit(jax.vmap(lambda *z: replay(*z, feedback=fb)))(
            k.reshape(val.h.shape[:2] + (n_s, m)), val.phi, val.h, val.w, val.v)
        rel = kf_relative(ev, val.err, tail)
        names = error_model.quantity_names(lay)
        print(f"  {tag}: validation RMS / KF's, last 10 s: " + " ".join(
            f"{q} {r:.2f}" for q, r in zip(names, rel, strict=True)
            if q.split("_")[0] in ("phi", "mu", "theta") and q.count("_") == 1), flush=True)
        return dict(zip(names, map(float, rel), strict=True))

    from tacmc.filters import error_model

    rel_ls = report("warm start", params)

    def log(row):
        if row["step"] % 50 == 0 or "val_loss" in row:
            print(f"  step {row['step']:5d} window {row['window_s']:6.1f} s loss "
                  f"{row['loss']:8.4f}" + (f" val {row['val_loss']:8.4f}" if "val_loss" in row
                                           else ""), flush=True)

    params, hist = train_e2e(rec, params, stats, scale_t, norm, weight, a.e2e_steps,
                             a.batch, a.lr, windows, val=val, log=log, feedback=fb,
                             weight_decay=a.weight_decay)
    t_e2e = time.perf_counter() - t0 - t_collect - t_fit
    rel_e2e = report("end to end", params)
    meta = {"identity": identity(study), "trained_duration_s": study.chain.duration_s,
            "training": "end-to-end through the state recursion (warm start: least squares "
                        "on the KF's gains in scale units)",
            "n_train": a.n, "n_val": a.val, "train_seed": a.seed, "hidden": a.hidden,
            "steps": a.steps, "e2e_steps": a.e2e_steps, "batch": a.batch, "lr": a.lr,
            "weight_decay": a.weight_decay, "warm_scale": a.warm_scale,
            "windows": list(windows), "warm_start_loss": ls_loss,
            "final_loss": hist[-1]["loss"] if hist else None,
            "val_loss": min((r["val_loss"] for r in hist if "val_loss" in r
                             and r["window_s"] == float(rec.t[-1])), default=None),
            "val_rel_warm_start": rel_ls, "val_rel": rel_e2e,
            "overrides": a.overrides, "collect_s": t_collect, "fit_s": t_fit, "e2e_s": t_e2e}
    save(out, params, stats, sigma_t, sigma, meta, k_scale)
    print(f"tacmc.cli.train_nnkf: {a.n} + {a.val} KF runs ({t_collect:.0f} s), warm start "
          f"{a.steps} steps ({t_fit:.0f} s), end to end {a.e2e_steps} steps ({t_e2e:.0f} s) "
          f"→ {out}", flush=True)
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


if __name__ == "__main__":
    sys.exit(main())

