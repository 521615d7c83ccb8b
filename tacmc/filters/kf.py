"""Kalman filter: P⁻ = ΦPΦᵀ + Q_d, Joseph-form update with the measurement-noise
cross-covariance C where declared (:mod:`tacmc.filters.kalman`)."""

from __future__ import annotations

from dataclasses import dataclass

from tacmc.filters import kalman
from tacmc.filters.base import Built, EpochModel, Filter, Step


@dataclass
class Options:
    """The KF has no settings of its own."""


def build(study, opts: Options, lay) -> Built:
    def init(x0, p0, m):
        return kalman.init(x0, p0)

    def step(s: kalman.KfState, e: EpochModel) -> Step:
        prior = kalman.predict(s, e.phi, e.qd)
        post, _ = kalman.update(prior, e.z, e.h, e.r, e.cross)
        return Step(prior, post)

    def gain(prior: kalman.KfState, e: EpochModel):
        return kalman.gain(prior.p, e.h, e.r, e.cross)[0]

    return Built(init, step, gain)


FILTER = Filter("kf", Options, build, description="Kalman filter, Joseph-form update")
