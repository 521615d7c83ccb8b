"""Matching: the filter's measurements z = h(x) + v from the two INSs' outputs.

Enters: one filter epoch's outputs of master and slave (:class:`tacmc.chain.EpochOutput`),
read through a :class:`tacmc.matching.base.Context`. Leaves: per channel z (SI units), its
rows of H, its noise variances R, its cross-covariance with the process noise where the
slave's own noise is in both, and its latency row.

Every module here that defines ``CHANNEL`` (a :class:`tacmc.matching.base.Channel`) is a
channel: :mod:`velocity`, :mod:`rate`, :mod:`attitude`, :mod:`specific_force`. A matching
scheme is a list of channels, named in ``conf/matching/<scheme>.yaml`` (``filter.channels``);
adding a channel is one new module here plus its R in :mod:`tacmc.filters.tuning`.
"""

from __future__ import annotations

from pathlib import Path

from tacmc.matching.base import Channel, Context, Rows  # noqa: F401
from tacmc.registry import discover
from tacmc.schema import ConfigError

CHANNELS: dict[str, Channel] = discover(__name__, __path__, "CHANNEL", Channel, {"base"})


SCHEMES_DIR = Path(__file__).resolve().parents[2] / "conf" / "matching"


def schemes() -> list[str]:
    """The schemes defined in conf/matching/."""
    return sorted(p.stem for p in SCHEMES_DIR.glob("*.yaml"))


def scheme_channels(f) -> list[str]:
    """The channel names of a filter configuration: ``filter.channels`` where given (the
    command line always gives them, from conf/matching/<scheme>.yaml), else those of the
    scheme ``filter.matching`` read from that file (Python callers that name only the
    scheme)."""
    if not isinstance(f.matching, str) or not f.matching.isidentifier():
        raise ConfigError(f"filter.matching={f.matching!r}: must name a matching scheme; "
                          f"allowed: {schemes()}")
    path = SCHEMES_DIR / f"{f.matching}.yaml"
    known = None
    if path.is_file():
        from omegaconf import OmegaConf

        known = list(OmegaConf.load(path).channels)
    if f.channels:
        problems = check_scheme(f.matching, f.channels)
        if problems:
            raise ConfigError(problems[0])
        if known is not None and list(f.channels) != known:
            # e.g. filter.matching=vel_att typed instead of the group matching=vel_att: the
            # label would say one scheme and the rows be another's
            raise ConfigError(f"filter.matching={f.matching!r}: the scheme's channels are "
                              f"{known}, but filter.channels={list(f.channels)}; allowed: "
                              f"choose the scheme as a group (matching={f.matching}) or give "
                              "a new scheme name for your own channel list")
        return list(f.channels)
    if known is None:
        raise ConfigError(f"filter.matching={f.matching!r}: no such matching scheme; allowed: "
                          f"{schemes()} (or give filter.channels)")
    return known


def channels_of(names) -> list[Channel]:
    """The channels a scheme lists, in its order (names checked by :func:`check_scheme`)."""
    return [CHANNELS[n] for n in names]


def measured_channels(f) -> tuple[list[Channel], list[str]]:
    """(the channels the filter measures, in the scheme's order; the names of those left out):
    with ``filter.rate_h=increment`` a channel in increment form leaves out the channels
    whose data it already holds (``Channel.supersedes_in_increment_form``)."""
    chans = channels_of(scheme_channels(f))
    left = set()
    if f.rate_h == "increment":
        left = {n for c in chans if c.increment is not None
                for n in c.supersedes_in_increment_form}
    return [c for c in chans if c.name not in left], [c.name for c in chans if c.name in left]


def check_scheme(scheme: str, names) -> list[str]:
    """Problems with a scheme's channel list (empty = fine): unknown or repeated names."""
    problems = []
    if not isinstance(names, (list, tuple)) or not names:
        return [f"filter.channels={names!r}: must be a non-empty list of channels; allowed: "
                f"{sorted(CHANNELS)}"]
    for n in names:
        if n not in CHANNELS:
            problems.append(f"filter.channels: {n!r} (scheme {scheme!r}) is no matching "
                            f"channel; allowed: {sorted(CHANNELS)}")
    if len(set(names)) != len(names):
        problems.append(f"filter.channels={list(names)!r}: a channel is listed twice")
    return problems
