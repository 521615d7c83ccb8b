"""Fading-memory adaptive Kalman filter: P⁻ = λ ΦPΦᵀ + Q_d with λ ≥ 1 from the innovations
(:func:`tacmc.filters.kalman.fading_factor`), for a wrong initial covariance;
``options.max_factor=1`` makes it the plain KF. The master's error states (:data:`NOT_FADED`)
are not faded: P⁻ = D ΦPΦᵀ D + Q_d with D = √λ on the others."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import Array

from tacmc.filters import error_model, kalman
from tacmc.filters.base import Built, EpochModel, Filter, Step
from tacmc.schema import ConfigError


@dataclass
class Options:
    forgetting: float = 0.95  # forgetting factor b of the innovation covariance, in (0, 1)
    max_factor: float = 10.0  # largest fading factor λ (>= 1; 1 = the plain KF)
    threshold: float = 2.0  # windowed mean NIS per dof above which λ may exceed 1


class State(NamedTuple):
    x: Array  # (n,)
    p: Array  # (n, n)
    diverged: Array  # () bool, sticky
    innov_cov: Array  # (m, m) running innovation covariance
    k: Array  # () epochs filtered so far


def validate(study, o: Options, lay) -> None:
    for key in ("forgetting", "max_factor", "threshold"):
        v = getattr(o, key)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
            raise ConfigError(f"filter.options.{key}={v!r}: must be a finite number")
    if not 0.0 < o.forgetting < 1.0:
        raise ConfigError(f"filter.options.forgetting={o.forgetting!r}: must be a number in "
                          "(0, 1)")
    if o.max_factor < 1.0:
        raise ConfigError(f"filter.options.max_factor={o.max_factor!r}: must be >= 1 (1 = the "
                          "plain KF)")
    if o.threshold <= 0:
        raise ConfigError(f"filter.options.threshold={o.threshold!r}: must be a finite "
                          "number > 0")


# the master's error states: its gyro bias, accelerometer bias and matrix, attitude error.
# Their priors are its grade's, not the installation's guess that fading is for, and the
# rows see them only in sums with the slave's: faded with the rest, the nine weakly seen
# entries of the accelerometer matrix left their prior in the first seconds' large
# innovations and took them up (fmkf × vel_sf: mean NEES 4396 at 10 s, docs/filter.md)
NOT_FADED = (error_model.MASTER_BIAS_GROUP, error_model.MASTER_ACCEL_GROUP,
             *error_model.MASTER_ACCEL_MATRIX_GROUPS, error_model.MASTER_ATT_GROUP)


def build(study, o: Options, lay) -> Built:
    # arrays made before tracing: arguments of the compiled program, not constants of it
    fading = tuple(jnp.asarray(float(v)) for v in (o.forgetting, o.max_factor, o.threshold))
    kept = [g for g in lay.groups if g in NOT_FADED]
    faded = np.ones(lay.n, dtype=bool)
    for g in kept:
        faded[lay.sl(g)] = False

    def init(x0, p0, m):
        s = kalman.init(x0, p0)
        return State(s.x, s.p, s.diverged, jnp.zeros((m, m)), jnp.zeros(()))

    def step(s: State, e: EpochModel) -> Step:
        ks = kalman.KfState(s.x, s.p, s.diverged)
        lam, innov_cov = kalman.fading_factor(ks, e.phi, e.qd, e.z, e.h, e.r, s.innov_cov,
                                              s.k, *fading)
        if kept:  # P⁻ = D ΦPΦᵀ D + Q_d, D = √λ on the faded states and 1 on the master's
            d = jnp.where(faded, jnp.sqrt(lam), 1.0)
            lam = jnp.outer(d, d)
        prior = kalman.predict(ks, e.phi, e.qd, lam)
        post, _ = kalman.update(prior, e.z, e.h, e.r, e.cross)
        k = s.k + 1.0
        return Step(State(*prior, innov_cov, k), State(*post, innov_cov, k))

    return Built(init, step)


FILTER = Filter("fmkf", Options, build, validate,
                description="fading-memory adaptive KF (Xia's fading factor, gated)")
