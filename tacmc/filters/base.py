"""The interface every alignment filter implements, and what the engine gives it per epoch.

A filter is one module of :mod:`tacmc.filters` that defines ``FILTER``, a :class:`Filter`,
plus ``conf/filter/<name>.yaml``. The engine builds one :class:`EpochModel` per filter
epoch (the error model's Φ and Q_d, the matching scheme's z, H, R) and calls the filter's
``step``; it knows no filter by name.

State: any NamedTuple with the fields ``x`` (n,), ``p`` (n, n) and ``diverged`` () bool —
:class:`tacmc.filters.kalman.KfState`, or a filter's own NamedTuple that extends it. The
engine feeds the closed-loop corrections back through ``x`` and reads σ and NEES from ``p``.
A state may also carry ``chol`` (n, n), the lower Cholesky factor of ``p`` exactly as
:func:`tacmc.filters.linalg.cholesky` gives it (NaN where it fails; the unscented filters',
:class:`tacmc.filters.sigma_point.FactoredState`): the engine then refactors where it changes
``p`` after the step (the φ reset) and takes the full check and the NEES of a stored epoch
from ``chol``; otherwise it factorises ``p`` at the stored epochs for both.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

from jax import Array


class EpochModel(NamedTuple):
    """One filter epoch's model of the error state x (SI units; δv m/s ENU, φ rad ENU, μ, θ rad
    slave axes, θ̇ rad/s, options as in :mod:`tacmc.filters.error_model`)."""

    t: Array  # () s since the start
    phi: Array  # (n, n) transition Φ over the interval
    qd: Array | None  # (n, n) process noise Q_d (None for a filter that declares
    #                   ``covariance=False``)
    fx: Callable  # x ↦ f(x): Φ x, or the large-misalignment propagation
    z: Array  # (m,) the scheme's measurements, channels in order
    h: Array  # (m, n) their Jacobian at x = 0
    r: Array  # (m, m) measurement noise covariance
    hx: Callable  # x ↦ h(x)
    cross: Array | None  # (n, m) C = E[e⁻ vᵀ] of the prior error with the measurement noise
    #                      (None: independent, filter.shared_noise=none)
    w_ref: Array  # (3,) master rate in slave nominal axes (rad/s)
    f_n: Array  # (3,) specific force, ENU (m/s²)
    c_s_n: Array  # (3, 3) the slave INS's attitude Ĉ_s^n


class Step(NamedTuple):
    """What a filter's ``step`` returns."""

    prior: Any  # state after the prediction only (kept while master data are held off)
    posterior: Any  # state after the update


def carries_factor(state) -> bool:
    """Whether a filter's state carries ``chol``, the Cholesky factor of its ``p``."""
    return "chol" in getattr(type(state), "_fields", ())


class Built(NamedTuple):
    """A filter closed over one study: pure functions of its state."""

    init: Callable  # (x0 (n,), P0 (n, n), m) -> state
    step: Callable  # (state, EpochModel) -> Step
    # (state after predict, EpochModel) -> K (n, m); for recording gains (None: no gain)
    gain: Callable | None = None


class Filter(NamedTuple):
    name: str  # the value of filter.name, and conf/filter/<name>.yaml
    Options: type  # dataclass of filter.options (its own settings, with defaults)
    build: Callable  # (study, options, layout) -> Built
    # (study, options, layout) -> None; raises tacmc.schema.ConfigError naming the key
    validate: Callable | None = None
    large_misalignment: bool = False  # runs the nonlinear model (filter.misalignment=large)
    cross_covariance: bool = True  # carries C = E[e⁻ vᵀ] (filter.shared_noise != none)
    covariance: bool = True  # propagates P (needs Q_d)
    description: str = ""
