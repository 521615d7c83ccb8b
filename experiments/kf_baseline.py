"""The filter stage on its own, for the benchmark's side-by-side baseline and roofline.

* :func:`numpy_kf` — what a user would otherwise write: a per-realisation Python loop over
  the epochs with NumPy predict / Joseph-form update, doing the same arithmetic as
  :mod:`tacmc.filters.kalman` (symmetrised P, Cholesky of S for the gain, the guard: after predict
  finite with a positive diagonal, after update finite and positive definite — one Cholesky
  of P —, the NIS).
* :func:`jax_kf` — the same filter as tacmc runs it: ``tacmc.filters.kalman.predict`` / ``update``,
  ``vmap`` over realisations, ``lax.scan`` over epochs.
* :func:`record_inputs` — identical inputs for both: Φ_k, Q_k, z_k, H_k, R of the default
  study (vel_rate matching, 15 states, physical tuning) built with the same
  :mod:`tacmc.filters.error_model` / :mod:`tacmc.matching.channels` /
  :mod:`tacmc.filters.tuning` calls as the engine, from the chain's recorded epoch outputs.
  The filter runs open loop on them (no feedback: the recorded chain cannot be corrected),
  so x̂ grows, which changes no cost.
* :func:`flops_per_step` — FLOPs of one predict + update from the matrix sizes.
"""

from __future__ import annotations

import numpy as np


def _sym(p):
    return 0.5 * (p + p.T)


def _healthy(x, p) -> bool:
    if not np.all(np.isfinite(x)):
        return False
    try:
        return bool(np.all(np.isfinite(np.linalg.cholesky(p))))
    except np.linalg.LinAlgError:
        return False


def numpy_kf(x0, p0, phis, qds, zs, hs, rs):
    """One realisation, K epochs: arrays (K, n, n), (K, n, n), (K, m), (K, m, n), (K, m, m).
    Returns (x (K, n), P (K, n, n), NIS (K,), diverged (K,)) after each update."""
    n = x0.shape[0]
    k_n = phis.shape[0]
    xs, ps = np.empty((k_n, n)), np.empty((k_n, n, n))
    nis, div = np.empty(k_n), np.zeros(k_n, dtype=bool)
    x, p, diverged = x0.copy(), p0.copy(), False
    eye = np.eye(n)
    for k in range(k_n):
        phi, h, r = phis[k], hs[k], rs[k]
        # predict
        x1 = phi @ x
        p1 = _sym(phi @ p @ phi.T + qds[k])
        ok = (np.all(np.isfinite(x1)) and np.all(np.isfinite(p1)) and np.all(np.diag(p1) > 0)
              and not diverged)
        if ok:
            x, p = x1, p1
        diverged = not ok
        # Joseph-form update
        nu = zs[k] - h @ x
        pht = p @ h.T
        s = _sym(h @ pht + r)
        gain = np.linalg.solve(s, pht.T).T
        a = eye - gain @ h
        p1 = _sym(a @ p @ a.T + gain @ r @ gain.T)
        x1 = x + gain @ nu
        ok = _healthy(x1, p1) and not diverged
        if ok:
            x, p = x1, p1
        diverged = not ok
        xs[k], ps[k], nis[k], div[k] = x, p, nu @ np.linalg.solve(s, nu), diverged
    return xs, ps, nis, div


def jax_kf(x0, p0, phis, qds, zs, hs, rs):
    """The same as :func:`numpy_kf` with tacmc.filters.kalman, for a batch: leading axis
    realisations. Call under jit. Returns (x, P, NIS, diverged) with shapes (M, K, …)."""
    import jax

    from tacmc.filters import kalman as kf

    def one(x0_, p0_, phis_, qds_, zs_, hs_, rs_):
        def step(s, inp):
            phi, qd, z, h, r = inp
            s = kf.predict(s, phi, qd)
            s, nis = kf.update(s, z, h, r)
            return s, (s.x, s.p, nis, s.diverged)

        return jax.lax.scan(step, kf.init(x0_, p0_), (phis_, qds_, zs_, hs_, rs_))[1]

    return jax.vmap(one)(x0, p0, phis, qds, zs, hs, rs)


def jax_kf_step(s, phi, qd, z, h, r):
    """One predict + update (for XLA's cost analysis)."""
    from tacmc.filters import kalman as kf

    s = kf.predict(s, phi, qd)
    return kf.update(s, z, h, r)


def flops_per_step(n: int, m: int, guard: bool = True) -> dict:
    """FLOPs of one dense predict + Joseph-form update (multiply-add = 2 FLOPs), by term.

    Dense products as :mod:`tacmc.filters.kalman` computes them (no structure exploited); Cholesky
    n³/3; a triangular solve with k right-hand sides m²k. ``guard``: the Cholesky of P that
    the positive-definiteness check does after the update."""
    f = {
        "predict Φx": 2 * n * n,
        "predict ΦPΦᵀ": 4 * n**3,
        "predict +Q, sym": 3 * n * n,
        "update Hx, ν": 2 * m * n + m,
        "update PHᵀ": 2 * n * n * m,
        "update HPHᵀ + R, sym": 2 * m * m * n + 3 * m * m,
        "update chol S": m**3 / 3,
        "update K = PHᵀS⁻¹ (2 tri. solves)": 2 * m * m * n,
        "update I − KH": 2 * n * n * m + n,
        "update APAᵀ": 4 * n**3,
        "update KRKᵀ": 2 * n * m * m + 2 * n * n * m,
        "update +, sym": 3 * n * n,
        "update x + Kν": 2 * n * m + n,
        "update NIS": m * m + 2 * m,
    }
    if guard:
        f["guard chol P (after update)"] = n**3 / 3
    f["total"] = sum(f.values())
    return f


def record_inputs(n_real: int, duration_s: float, seed: int = 0):
    """Φ, Q_d, z, H, R, x₀, P₀ of the default study (vel_rate, rigid, nominal rate H,
    physical tuning), for realisations 0 … n_real−1 over ``duration_s`` of the chain,
    built as :func:`tacmc.mc.engine.build` builds them. Returns NumPy arrays with a leading
    realisation axis."""
    import jax
    import jax.numpy as jnp

    from tacmc import chain
    from tacmc import schema as config
    from tacmc.filters import error_model, tuning
    from tacmc.frames import earth
    from tacmc.frames.rotation import quat_to_dcm
    from tacmc.matching import rate, velocity
    from tacmc.mc import batch
    from tacmc.schema import FilterConfig
    from tacmc.truth import flexure

    cfg = config.ChainConfig(duration_s=duration_s)
    fc = FilterConfig()
    ch = chain.build(cfg)
    lay = error_model.layout(False)
    dt = 1.0 / cfg.filter_rate_hz
    tun = tuning.PRESETS[fc.tuning](lay, cfg, dt, fc)
    flex_disc = flexure.discretise(tun.q.flexure, dt)
    r0 = jnp.asarray(cfg.errors.lever_arm_m, dtype=jnp.float64)

    def one(key):
        real = ch.draw(key)
        c0 = ch.init(real)
        _, outs = ch.run(key, record_every=1)
        c_s0_m = real.mount.c_s0_m
        p0 = tuning.initial_covariance(lay, tun, quat_to_dcm(c0.slave_ins.q))
        v_prev = jnp.concatenate([c0.slave_ins.v[None], outs.slave_v[:-1]])

        def inputs(out, vp):
            c_s_n = quat_to_dcm(out.slave_q)
            llh, v = out.slave_llh, out.slave_v
            w_ie, w_en = earth.omega_ie_n(llh), earth.omega_en_n(llh, v)
            f_n = (v - vp) / dt - earth.gravity_n(llh) + jnp.cross(2 * w_ie + w_en, v)
            phi = error_model.transition(lay, f_n, w_ie + w_en, c_s_n, flex_disc, dt)
            qd = error_model.process_noise(lay, tun.q, c_s_n, flex_disc, dt)
            zv, hv = velocity.measure(lay, out, out.master_rate, r0, c_s0_m, True, False)
            zr, hr = rate.measure(lay, out, dt, c_s0_m, False)
            r = jnp.diag(jnp.concatenate([tun.r["velocity"], tun.r["rate"]]))
            return phi, qd, jnp.concatenate([zv, zr]), jnp.concatenate([hv, hr]), r

        return (jnp.zeros(lay.n), p0) + jax.vmap(inputs)(outs, v_prev)

    res = batch.run_realisations(one, jax.random.key(seed), np.arange(n_real))
    return tuple(np.asarray(a) for a in res)
