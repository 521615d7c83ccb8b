"""Unscented Kalman filter, scaled sigma points (2n + 1; :func:`tacmc.filters.sigma_point.scaled`),
on the nonlinear large-misalignment model (φ composed as a rotation,
:func:`tacmc.filters.error_model.propagate_large`) or, with ``misalignment=small``, on the
linear model, where it equals the KF."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tacmc.filters import sigma_point
from tacmc.filters.base import Filter
from tacmc.schema import ConfigError


@dataclass
class Options:
    alpha: float = 1.0  # spread α of the points (> 0)
    beta: float = 2.0  # prior knowledge β (2 = Gaussian; >= 0)
    kappa: float = 0.0  # secondary scaling κ (n + κ > 0)


def validate(study, o: Options, lay) -> None:
    for key in ("alpha", "beta", "kappa"):
        v = getattr(o, key)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
            raise ConfigError(f"filter.options.{key}={v!r}: must be a finite number")
    if o.alpha <= 0 or o.beta < 0:
        raise ConfigError(f"filter.options.alpha={o.alpha}, filter.options.beta={o.beta}: "
                          "need α > 0 and β >= 0")
    if lay.n + o.kappa <= 0:
        raise ConfigError(f"filter.options.kappa={o.kappa}: n + κ must be > 0 ({lay.n} "
                          "states)")
    sigma_point.check_reach(study, lay, o.alpha * np.sqrt(lay.n + o.kappa),
                            f"alpha={o.alpha}", "a smaller filter.options.alpha")


def build(study, o: Options, lay):
    return sigma_point.built(sigma_point.scaled(lay.n, o.alpha, o.beta, o.kappa))


FILTER = Filter("ukf", Options, build, validate, large_misalignment=True,
                description="unscented KF, 2n + 1 scaled points")
