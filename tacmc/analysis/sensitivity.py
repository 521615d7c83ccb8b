"""Sensitivity: derivatives of each final predicted RMS and filter σ with respect to the
configuration's numbers, by automatic differentiation through the covariance analysis.

The analysis (:func:`tacmc.analysis.covariance.analyse`) is a differentiable function of
:class:`tacmc.analysis.truth_model.Params` (SI units): the ship's sway amplitudes and
periods, the lever arm, μ, the flexure's σ and τ, the latency, the master's aiding noise and
the sensors' noise and bias levels. What moves with them: the motion and geometry seen by
truth *and* filter (Φ, H), and the truth's error levels. What is held: the filter's tuning
(P₀, Q, R are those of the configured values), so a derivative answers "what if the ship /
the installation / the sensor were different and the filter were tuned as it is"; the
rows ``filter tuning <factor>`` are the other way round: the filter's tuning scaled
(:data:`tacmc.analysis.truth_model.TUNING_SCALES`), the truth as it is. The
filter rate is not a continuous parameter (the number of epochs changes) and is left out.

Per parameter p and quantity q: derivative ∂q/∂p (q in rad or m/s, p in SI) and elasticity
∂ln q/∂ln p = (p/q) ∂q/∂p (0 where p = 0). A parameter named ``key[i]`` is one axis of a
configuration key; one named by a sensor field moves all three axes of the preset's value
together. Computed in forward mode by default (``jax.jvp``, one tangent per parameter,
vectorised), or in reverse mode (``mode="reverse"``: ``jax.jacrev``, one ``jax.grad`` pass
per output quantity through the whole analysis, the scan's epochs recomputed per stored
block by ``jax.checkpoint`` so memory does not grow with the run's length); the two agree to
round-off (≤ 1e-10 relative, tests/analysis). With ~30 parameters and ~30 outputs the
forward mode is the cheaper here (docs/analysis.md); reverse mode is the one for a scalar
objective of many parameters. The ship motion's sin/cos carry their own derivative
rule (:func:`tacmc.frames.sincos.sincos`), so neither mode differentiates its loop.

The phase samples average the motion's random phases; a parameter that shifts the phase at
the final time (a sway period: 2π t/P changes by 2π t ΔP/P²) moves every quantity that
oscillates with the sway, so its derivative converges with the number of samples only.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from tacmc.analysis import covariance
from tacmc.analysis import truth_model as tm

# (parameter name, Params field, axis or None = all axes together)
PARAMETERS = (
    *[(f"chain.motion.sway_amp_deg[{i}]", "sway_amp", i) for i in range(3)],
    *[(f"chain.motion.sway_period_s[{i}]", "sway_period", i) for i in range(3)],
    *[(f"chain.errors.lever_arm_m[{i}]", "lever_arm", i) for i in range(3)],
    *[(f"chain.errors.mu_arcmin[{i}]", "mu", i) for i in range(3)],
    ("chain.errors.flexure_sigma_arcmin", "flexure_sigma", None),
    ("chain.errors.flexure_tau_s", "flexure_tau", None),
    ("chain.errors.delay_s", "delay", None),
    ("chain.master.aiding_vel_noise_mps", "aiding_noise", None),
    ("slave gyro_bias", "gyro_bias", None),
    ("slave accel_bias", "accel_bias", None),
    ("slave gyro_arw", "gyro_arw", None),
    ("slave accel_vrw", "accel_vrw", None),
    ("master gyro_arw", "master_gyro_arw", None),
    ("master gyro bias (1σ)", "master_gyro_bias", None),
    # the filter's tuning factors (truth_model.TUNING_SCALES; 1 = as configured)
    *[(f"filter tuning {n}", "tuning_scale", i) for i, n in enumerate(tm.TUNING_SCALES)],
)


def _tangent(prm: tm.Params, field: str, axis) -> tm.Params:
    t = jax.tree.map(jnp.zeros_like, prm)
    v = getattr(prm, field)
    d = jnp.ones_like(v) if axis is None else jnp.zeros_like(v).at[axis].set(1.0)
    return t._replace(**{field: d})


def _value(prm: tm.Params, field: str, axis) -> float:
    v = np.asarray(getattr(prm, field))
    return float(v if v.ndim == 0 else (v[axis] if axis is not None else v.mean()))


def final_function(su: tm.Setup, mot, t_index: int = -1):
    """prm ↦ (predicted RMS (n_q,), filter σ (n_q,)) at stored time ``t_index``, averaged
    over the motion samples ``mot`` as in :func:`tacmc.analysis.covariance.summarise`."""
    w = jnp.ones(len(tm.SOURCES))

    def f(prm):
        h = covariance.analyse(su, prm, mot, w)
        return (jnp.sqrt(h.mse[:, t_index].mean(axis=0)),
                jnp.sqrt(h.sigma2[:, t_index].mean(axis=0)))

    return f


def _reverse(f, prm: tm.Params, params):
    """(rms, σ, d_rms (n_p, n_q), d_σ (n_p, n_q)) by ``jax.jacrev`` of the stacked outputs."""
    def g(p):
        return jnp.concatenate(f(p))

    val, jac = jax.jit(lambda p: (g(p), jax.jacrev(g)(p)))(prm)
    cols = []
    for _, fld, ax in params:
        j = getattr(jac, fld)  # (2 n_q, *field shape)
        if j.ndim == 1:
            cols.append(j)
        elif ax is None:  # every axis moved together: the sum of the partials
            cols.append(j.reshape(j.shape[0], -1).sum(axis=1))
        else:
            cols.append(j[:, ax])
    d = jnp.stack(cols)
    n_q = val.shape[0] // 2
    return val[:n_q], val[n_q:], d[:, :n_q], d[:, n_q:]


def _forward(f, prm: tm.Params, params):
    """The same by ``jax.jvp``, one tangent per parameter."""
    tangents = jax.tree.map(lambda *xs: jnp.stack(xs),
                            *[_tangent(prm, fld, ax) for _, fld, ax in params])
    (rms, sig), (d_rms, d_sig) = jax.jit(jax.vmap(lambda t: jax.jvp(f, (prm,), (t,)),
                                                  out_axes=(None, 0)))(tangents)
    return rms, sig, d_rms, d_sig


MODES = {"reverse": _reverse, "forward": _forward}


def run(study, n_samples: int = 8, seed: int = 0, parameters=PARAMETERS,
        mode: str = "forward") -> pd.DataFrame:
    """sensitivity.parquet: one row per quantity × parameter × output (``of``:
    rms_predicted | sigma_filter), columns quantity, parameter, of, value (q, SI),
    parameter_value (SI), derivative, elasticity. ``mode``: ``forward`` (``jax.jvp``) or
    ``reverse`` (``jax.jacrev``)."""
    if mode not in MODES:
        raise ValueError(f"sensitivity mode {mode!r}: allowed {sorted(MODES)}")
    su = tm.setup(study)
    mot = tm.motion_samples(study, n_samples, seed)
    prm = tm.params_of(study)
    sinus = study.chain.motion.sway == "sinusoid"
    params = [p for p in parameters if sinus or not p[1].startswith("sway")]
    f = final_function(su, mot)
    t0 = time.perf_counter()
    rms, sig, d_rms, d_sig = jax.block_until_ready(MODES[mode](f, prm, params))
    wall = time.perf_counter() - t0
    rows = []
    for j, (name, fld, ax) in enumerate(params):
        pv = _value(prm, fld, ax)
        for of, val, der in (("rms_predicted", rms, d_rms), ("sigma_filter", sig, d_sig)):
            for i, q in enumerate(su.quantities):
                v, d = float(val[i]), float(der[j, i])
                rows.append({"quantity": q, "parameter": name, "of": of, "value": v,
                             "parameter_value": pv, "derivative": d,
                             "elasticity": pv / v * d if v > 0 else np.nan})
    df = pd.DataFrame(rows)
    df.attrs["wall_s"] = wall
    df.attrs["mode"] = mode
    return df
