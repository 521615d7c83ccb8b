"""Spherical-simplex unscented Kalman filter (n + 2 sigma points,
:func:`tacmc.filters.sigma_point.simplex`): the UKF's model with fewer points, for speed."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tacmc.filters import sigma_point
from tacmc.filters.base import Filter
from tacmc.schema import ConfigError


@dataclass
class Options:
    w0: float = 0.0  # weight of the centre point, in [0, 1)


def validate(study, o: Options, lay) -> None:
    v = o.w0
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
        raise ConfigError(f"filter.options.w0={v!r}: must be a finite number")
    if not 0.0 <= o.w0 < 1.0:
        raise ConfigError(f"filter.options.w0={o.w0}: must be in [0, 1)")
    n = lay.n
    sigma_point.check_reach(study, lay, np.sqrt(n * (n + 1) / ((n + 1) * (1.0 - o.w0))),
                            f"w0={o.w0}", "filter=ukf with a small filter.options.alpha")


def build(study, o: Options, lay):
    return sigma_point.built(sigma_point.simplex(lay.n, o.w0))


FILTER = Filter("ssukf", Options, build, validate, large_misalignment=True,
                description="spherical-simplex unscented KF, n + 2 points")
