"""Filters: the alignment filter's error model, tuning and the filter family.

Enters: the error-state transition Φ and process noise Q_d of one filter interval
(:mod:`error_model`, :mod:`tuning`) and the matching measurements, as one
:class:`tacmc.filters.base.EpochModel` per epoch. Leaves: the estimate x̂ and covariance P of
the error state (δv m/s, φ rad, μ rad, θ rad, θ̇ rad/s, options). Primitives:
:mod:`kalman` (predict / update / guards), :mod:`sigma_point` (unscented transforms).

Every module here that defines ``FILTER`` (a :class:`tacmc.filters.base.Filter`) is a filter
— :mod:`kf`, :mod:`fmkf`, :mod:`ukf`, :mod:`ssukf`, :mod:`nnkf` — selected by
``filter.name`` (``conf/filter/<name>.yaml``), its own settings in ``filter.options``. Adding
a filter is one new module here plus one config file; the engine and the generic tests
pick it up from :data:`FILTERS`.
"""

from __future__ import annotations

import dataclasses

from tacmc.filters.base import Filter
from tacmc.registry import discover
from tacmc.schema import ConfigError

_NOT_FILTERS = {"base", "kalman", "sigma_point", "error_model", "tuning"}


FILTERS: dict[str, Filter] = discover(__name__, __path__, "FILTER", Filter, _NOT_FILTERS)


def get(name: str) -> Filter:
    """The filter called ``name``; ConfigError naming the allowed ones otherwise."""
    if name not in FILTERS:
        raise ConfigError(f"filter.name={name!r}: must be one of {sorted(FILTERS)}")
    return FILTERS[name]


def options(f: Filter, given) -> object:
    """``filter.options`` (a mapping) as the filter's Options dataclass, defaults filled in;
    ConfigError for a key the filter does not have."""
    given = dict(given or {})
    names = [fl.name for fl in dataclasses.fields(f.Options)]
    for k in given:
        if k not in names:
            allowed = f"allowed keys: {names}" if names else "it has no options"
            raise ConfigError(f"filter.options.{k}: unknown option of filter {f.name!r}; "
                              f"{allowed}")
    return f.Options(**given)
