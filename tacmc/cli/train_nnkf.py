"""``python -m tacmc.cli.train_nnkf [--out FILE] [--n N] [--seed S] [--hidden H] [--steps K]
[--eval M] [hydra overrides…]``: train the NN-aided KF's gain network (:mod:`tacmc.filters.nnkf`).

Runs the KF on N realisations (seeds S…, distinct from the studies' default mc.seed=0),
trains the network (Adam, :mod:`optax`) by least squares against the KF's gain recorded
every epoch, writes the weights file (``.npz``: parameters, normalisation, σ schedule and the
study identity it is valid for) atomically, then runs the KF and the NN-aided KF on M fresh
realisations (mc.seed=0) and writes ``FILE.eval.json`` with both filters' final RMS errors.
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

import numpy as np

from tacmc.filters.nnkf import N_FEATURES, features, identity
from tacmc.schema import ConfigError


def recorder(study):
    """The engine's ``record``: per epoch the network's features and the KF's gain (n·m)."""
    t_train = study.chain.duration_s

    def record(e, gain):
        return features(e.t, t_train, e.w_ref, e.f_n, e.c_s_n), gain.reshape(-1)

    return record


def collect(study, n: int, seed: int, every: int = 1):
    """Run the KF of ``study`` on n realisations; return (X (samples, 17), Y (samples,
    n·m), σ time (T_s,), RMS σ (T_s, n)) with every ``every``-th epoch's gain."""
    import jax
    import jax.numpy as jnp

    from tacmc.mc import batch, engine

    kf_study = replace(study, filter=replace(study.filter, name="kf", options={}))
    eng = engine.build(kf_study, record=recorder(kf_study))
    n_epochs = eng.chain.n_epochs
    chunk = min(int(round(kf_study.filter.chunk_s / eng.dt)), n_epochs)
    n_store = chunk // eng.store_every
    keys = jax.vmap(lambda i: batch.realisation_key(jax.random.key(seed), i))(jnp.arange(n))
    carry = jax.jit(jax.vmap(eng.init_one))(keys)
    step = jax.jit(jax.vmap(lambda c, j0: eng.advance_one(c, j0, n_store), in_axes=(0, None)))
    xs, ys, sig = [], [], []
    for k in range(n_epochs // chunk):
        carry, (hist, (feat, gain)) = step(carry, jnp.asarray(k * chunk, dtype=jnp.int64))
        f = np.asarray(feat).reshape(n, -1, N_FEATURES)[:, ::every]
        g = np.asarray(gain).reshape(n, f.shape[1] * every, -1)[:, ::every]
        xs.append(f.reshape(-1, N_FEATURES)), ys.append(g.reshape(-1, g.shape[-1]))
        sig.append(np.asarray(hist.sigma))  # (n, n_store, states)
    sigma = np.concatenate(sig, axis=1)
    t_s = (np.arange(sigma.shape[1]) + 1) * eng.store_every * eng.dt
    # σ at t is the schedule's last entry ≤ t; t = 0 takes the first stored σ
    rms = np.sqrt((np.concatenate([sigma[:, :1], sigma], axis=1) ** 2).mean(axis=0))
    return np.concatenate(xs), np.concatenate(ys), np.concatenate([[0.0], t_s]), rms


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

    def forward(ps, h):
        for i, (w, b) in enumerate(ps):
            h = h @ w + b
            if i < len(ps) - 1:
                h = jnp.tanh(h)
        return h

    def loss(ps, xb, yb):
        return jnp.mean((forward(ps, xb) - yb) ** 2)

    opt = optax.adam(optax.cosine_decay_schedule(lr, steps))
    state = opt.init(params)

    @jax.jit
    def train_step(ps, st, k):
        idx = jax.random.randint(k, (batch,), 0, xn.shape[0])
        val, grads = jax.value_and_grad(loss)(ps, xn[idx], yn[idx])
        upd, st = opt.update(grads, st, ps)
        return optax.apply_updates(ps, upd), st, val

    for i in range(steps):
        params, state, _ = train_step(params, state, jax.random.fold_in(key, i))
    final = float(loss(params, xn, yn))
    return params, (x_mean, x_std, y_mean, y_std), final


def save(path: Path, params, stats, sigma_t, sigma, meta: dict) -> None:
    """Write the weights file atomically (temp file in the same directory, then rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {f"w{i}": np.asarray(w) for i, (w, _) in enumerate(params)}
    arrays |= {f"b{i}": np.asarray(b) for i, (_, b) in enumerate(params)}
    arrays |= dict(zip(("x_mean", "x_std", "y_mean", "y_std"), stats, strict=True))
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tacmc.cli.train_nnkf",
                                 description="Train the NN-aided KF's gain network: run the "
                                 "KF, fit the network, evaluate on fresh runs.")
    tr = ap
    tr.add_argument("--out", default="nnkf_weights/vel_rate.npz", help="weights file")
    tr.add_argument("--n", type=int, default=64, help="training realisations")
    tr.add_argument("--seed", type=int, default=1000, help="training mc seed (≠ studies')")
    tr.add_argument("--every", type=int, default=2, help="keep every k-th epoch's gain")
    tr.add_argument("--hidden", type=int, default=32, help="hidden units per layer")
    tr.add_argument("--steps", type=int, default=4000, help="Adam steps")
    tr.add_argument("--eval", type=int, default=256, help="held-out realisations (seed 0)")
    tr.add_argument("overrides", nargs="*", help="Hydra overrides of the study, as for "
                    "python -m tacmc (the filter is forced to the KF for training)")
    a = ap.parse_args(argv)
    for k in ("n", "every", "hidden", "steps"):
        if getattr(a, k) < 1:
            print(f"tacmc.cli.train_nnkf: --{k}={getattr(a, k)}: must be >= 1", file=sys.stderr)
            return 2
    try:
        app, study = compose_study(a.overrides + ["filter=kf"])
    except ConfigError as e:
        print(f"tacmc.cli.train_nnkf: bad configuration: {e}", file=sys.stderr)
        return 2
    out = Path(a.out)
    t0 = time.perf_counter()
    x, y, sigma_t, sigma = collect(study, a.n, a.seed, a.every)
    t_collect = time.perf_counter() - t0
    params, stats, loss = fit(x, y, a.hidden, a.steps)
    t_fit = time.perf_counter() - t0 - t_collect
    meta = {"identity": identity(study), "trained_duration_s": study.chain.duration_s,
            "n_train": a.n, "train_seed": a.seed, "samples": int(x.shape[0]),
            "hidden": a.hidden, "steps": a.steps, "train_loss": loss,
            "overrides": a.overrides, "collect_s": t_collect, "fit_s": t_fit}
    save(out, params, stats, sigma_t, sigma, meta)
    print(f"tacmc.cli.train_nnkf: {x.shape[0]} gains from {a.n} KF runs ({t_collect:.0f} s), fit "
          f"{a.steps} steps ({t_fit:.0f} s), standardised loss {loss:.4f} → {out}")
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
        Path(str(out) + ".eval.json").write_text(json.dumps(ev, indent=1))
        from tacmc.units import ARCMIN

        print(f"held-out ({a.eval} realisations, mc.seed={app.mc.seed}) final RMS, arcmin:")
        for q in ev["kf"]["final_rms"]:
            if q.split("_")[0] in ("mu", "phi"):
                print(f"  {q:6s} kf {ev['kf']['final_rms'][q] / ARCMIN:7.3f}   nnkf "
                      f"{ev['nnkf']['final_rms'][q] / ARCMIN:7.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

