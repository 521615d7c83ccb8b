"""Design optimisation: the filter tuning that minimises a predicted final RMS error.

The covariance analysis (:mod:`tacmc.analysis.covariance`) is a differentiable function of
the factors on the filter's tuning (``Params.tuning_scale``,
:data:`tacmc.analysis.truth_model.TUNING_SCALES`: Q of δv and φ, the filter flexure model's
σ and τ, R of each row). The objective is the predicted RMS of the error magnitude of one
filter group at the study's final time (``chain.duration_s``),

    J(s) = √(Σ_axes E[e_i²])      (rad for μ, θ, φ; m/s for δv),

averaged over the motion samples as the Monte Carlo averages over realisations. Only the
filter changes with s; the truth (the chain that the Monte Carlo simulates) stays as
configured. J is minimised over u = ln s (the factors stay positive) within
[−ln BOUND, ln BOUND] by L-BFGS-B (scipy) with the exact gradient, computed in forward mode
(one tangent per free factor: the motion's sin/cos refuse reverse mode,
:mod:`tacmc.analysis.sensitivity`).

The optimum is checked by a Monte Carlo of the tuned filter: ``python -m
tacmc.analysis tuned`` runs ``python -m tacmc`` with the factors applied
(docs/analysis.md).
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
from scipy import optimize

from tacmc.analysis import covariance
from tacmc.analysis import truth_model as tm

BOUND = 10.0  # each factor within [1/BOUND, BOUND]
_ROW_OF = {"r_velocity": "velocity", "r_rate": "rate", "r_attitude": "attitude"}


def default_free(su: tm.Setup) -> list:
    """The factors that act on this study's filter: the Q and flexure factors, and the R
    factors of the scheme's rows."""
    return [n for n in tm.TUNING_SCALES if n not in _ROW_OF or _ROW_OF[n] in su.channels]


def objective(su: tm.Setup, mot, prm: tm.Params, group: str, free: list):
    """u (len(free),) = ln of the free factors ↦ J (SI) at the final stored time."""
    if group not in su.flay.groups:
        raise ValueError(f"group {group!r} is not a filter state; one of {su.flay.groups}")
    sl = su.flay.sl(group)
    pos = jnp.asarray([tm.TUNING_SCALES.index(n) for n in free])
    w = jnp.ones(len(tm.SOURCES))

    def f(u):
        scale = prm.tuning_scale.at[pos].set(jnp.exp(u))
        h = covariance.analyse(su, prm._replace(tuning_scale=scale), mot, w)
        return jnp.sqrt(h.mse[:, -1, sl].mean(axis=0).sum())

    return f


def run(study, group: str = "mu", n_samples: int = 8, seed: int = 0, free=None,
        max_iter: int = 30) -> pd.DataFrame:
    """optimisation.parquet: one row per objective evaluation of L-BFGS-B (``iteration``;
    the last row ``optimum``), columns iteration, objective (J, SI), one column per factor
    (``scale_<name>``), gradient norm (∂J/∂u), wall_s. ``attrs``: default J, optimum J,
    the factors, the free set. ``grad_norm``: |∂ln J/∂u|."""
    su = tm.setup(study)
    mot = tm.motion_samples(study, n_samples, seed)
    prm = tm.params_of(study)
    free = list(default_free(su) if free is None else free)
    bad = [n for n in free if n not in tm.TUNING_SCALES]
    if bad:
        raise ValueError(f"unknown tuning factor(s) {bad}; allowed: {list(tm.TUNING_SCALES)}")
    f = objective(su, mot, prm, group, free)
    lf = lambda u: jnp.log(f(u))  # noqa: E731
    fg = jax.jit(lambda u: (lf(u), jax.jacfwd(lf)(u)))
    rows = []
    t0 = time.perf_counter()

    def fun(u):
        v, g = fg(jnp.asarray(u))
        v, g = float(v), np.asarray(g, dtype=float)
        row = {"iteration": len(rows), "objective": float(np.exp(v)),
               "grad_norm": float(np.linalg.norm(g)),
               "wall_s": time.perf_counter() - t0}
        row.update({f"scale_{n}": float(np.exp(x)) for n, x in zip(free, u, strict=True)})
        rows.append(row)
        return v, g

    u0 = np.zeros(len(free))
    lim = np.log(BOUND)
    res = optimize.minimize(fun, u0, jac=True, method="L-BFGS-B",
                            bounds=[(-lim, lim)] * len(free),
                            options={"maxiter": max_iter, "gtol": 1e-9, "ftol": 1e-7})
    fun(res.x)
    df = pd.DataFrame(rows)
    df["optimum"] = False
    df.loc[df.index[-1], "optimum"] = True
    df.attrs.update(default=rows[0]["objective"], optimum=rows[-1]["objective"], group=group,
                    free=free,
                    scales={n: float(np.exp(x)) for n, x in zip(free, res.x, strict=True)},
                    message=str(res.message), wall_s=time.perf_counter() - t0)
    return df
