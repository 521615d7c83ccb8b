"""The interface every matching channel implements, and the context it is given.

A channel is one module of :mod:`tacmc.matching` that defines ``CHANNEL``, a
:class:`Channel`. The engine builds one :class:`Context` per filter epoch and asks every
channel of the scheme for its rows; it knows no channel by name.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

from jax import Array


class Context(NamedTuple):
    """What a channel may read at one filter epoch (SI units, frames as named)."""

    lay: object  # tacmc.filters.error_model.Layout of the filter's error state
    out: object  # tacmc.chain.EpochOutput as the filter reads it (slave data Δ̂ late with a
    #              latency state, else as produced)
    dt: float  # filter interval T (s)
    c_s0_m: Array  # (3, 3) nominal mounting C_{s0}^m (slave nominal → master axes)
    r0: Array  # (3,) surveyed lever arm, master axes (m)
    master_rate: Array  # (3,) master body rate at the epoch, master axes (rad/s)
    master_rate_prev: Array  # (3,) the same at the previous epoch (rad/s)
    accel_n: Array  # (3,) the slave's acceleration over the interval, ENU (m/s²)
    c_s_n: Array  # (3, 3) the slave INS's attitude Ĉ_s^n
    f_n: Array  # (3,) specific force, ENU (m/s²)
    compensate: bool  # remove the rigid lever-arm term (filter.lever_arm_compensation)
    integrated: bool  # the integrated flexure + lever-arm model (filter.model=integrated)
    paper_h: bool  # the paper's rate-row H with a φ column (filter.rate_h=paper)
    large: bool  # the large-misalignment measurement function (filter.misalignment=large)
    tuning: object  # tacmc.filters.tuning.Tuning (R per channel, shared noise densities)
    # (n,) the prior estimate x̂⁻ = Φ x̂⁺ of this epoch, where a channel that is nonlinear in
    # the state linearises (None: at x = 0)
    x_prior: Array | None = None
    # the filter's flexure discretisation over T (tacmc.truth.flexure.FlexureDiscrete), made
    # once per study (None: a channel discretises tuning.q.flexure itself)
    flex_disc: object = None
    # (n, n) the last epoch's posterior covariance, where a channel's second-order terms
    # read the state's uncertainty (None: not given)
    p_last: Array | None = None


class Rows(NamedTuple):
    """One channel's measurement at one epoch."""

    z: Array  # (3,) measurement, SI units
    h: Array  # (3, n) rows of H (the Jacobian of hx at x = 0)
    r: Array  # (3,) measurement noise variances, or (3, 3) their covariance
    hx: Callable  # x ↦ h(x): H x, or the nonlinear function of a large-misalignment model


class Channel(NamedTuple):
    name: str  # the key a scheme lists in conf/matching/*.yaml
    measure: Callable[[Context], Rows]
    # (n, 3) C = E[e⁻ vᵀ]: the prior error's covariance with this channel's noise where the
    # slave's own noise is in both (None: independent)
    noise_cross: Callable[[Context], Array] | None = None
    # (3,) ∂z/∂Δ: the row of a master-data latency residual Δ (None: no latency row)
    delay_row: Callable[[Context], Array] | None = None
    # the channel as a delayed-state measurement (filter.rate_h=increment): (layout, slave
    # q_s^n, master q_m^n, C_{s0}^m, state x) ↦ (r (3,), G (3, n)), a residual r ≈ G (x_true
    # − x) + noise evaluated at the state estimate x; the engine measures r at this epoch's
    # prior minus r at the previous epoch's posterior (None: no such form)
    increment: Callable | None = None
    needs_master_imu: bool = False  # reads the master's increments (not from a platform)
    # in increment form: the channels whose data this one already holds, which the engine
    # then leaves out (the rate row's differences of the two INS attitudes hold the attitude
    # row's; counted twice, μ, θ ended 13–50× overconfident, docs/filter.md)
    supersedes_in_increment_form: tuple = ()
    description: str = ""
