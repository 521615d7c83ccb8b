"""Is a cell's filter honest? Its verdict and its settling time, from the timeseries table.

:func:`honesty_verdict` compares the final ensemble RMS error with the filter's own σ on the
μ, θ and φ axes and checks the mean NEES against its χ² 95 % band; :func:`settling_time` is
the first stored time after which an ensemble RMS curve stays near its final value. Both
work on one cell's rows of the timeseries table (SI values, any unit: only ratios are used).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import pandas as pd

from tacmc import results as R

# the axes the verdict and the settling time look at, in the order they are shown
VERDICT_GROUPS = ("mu", "theta", "phi")
RATIO_BAND = (0.8, 1.25)  # honest final RMS/σ
NEES_T_MIN_S = 20.0  # the NEES is judged from this stored time on
NEES_FRACTION = 0.9  # ... and must lie inside its band at this share of those times
SETTLE_WITHIN = 0.1  # settled: within 10 % of the final RMS
GROSS_NEES = 100.0  # a final mean NEES above this many times its dof: grossly inconsistent
VERDICTS = ("honest", "overconfident", "conservative", "undetermined")

VERDICT_RULE = (
    "honest: the final RMS/σ of every μ, θ and φ axis lies in [0.8, 1.25] and the mean NEES "
    "lies inside its χ² 95 % band at ≥ 90 % of the stored times from 20 s on. "
    "overconfident: some final RMS/σ > 1.25, or the NEES is outside its band at more than "
    "10 % of those times and at least as often above as below it (the filter's σ is too "
    "small), or the final mean NEES exceeds 100 times its degrees of freedom (grossly "
    "inconsistent, at any run length). "
    "conservative: not overconfident, and some final RMS/σ < 0.8 or the NEES is outside "
    "its band mostly below it (σ too large). undetermined: every RMS/σ in [0.8, 1.25] but no "
    "NEES stored from 20 s on, or no RMS/σ at all."
)


class Verdict(NamedTuple):
    verdict: str  # one of VERDICTS
    ratios: dict  # quantity -> final RMS/σ (finite ones only)
    nees: str  # "inside", "above", "below" or "" (not assessed)
    nees_inside: float  # share of the judged times with the NEES inside its band (NaN: none)
    nees_above: float
    nees_below: float
    nees_times: int  # stored times judged
    reason: str  # one line for the report


def _final(rows: pd.DataFrame) -> pd.Series:
    return rows.sort_values("t_s").iloc[-1]


def final_ratios(ts_cell: pd.DataFrame, groups: Sequence[str] = VERDICT_GROUPS) -> dict:
    """``{quantity: final RMS / final σ}`` of the axes of ``groups`` found in one cell's
    timeseries rows, at its last stored time; +inf where σ is 0 but the error is not;
    quantities without a ratio (NaN RMS or σ, no data) are left out."""
    out = {}
    for q, rows in ts_cell.groupby("quantity", sort=False):
        if R.quantity_group(q) not in groups:
            continue
        last = _final(rows)
        rms, sig = float(last["rms"]), float(last["sigma"])
        r = rms / sig if sig != 0 else math.inf if rms > 0 else math.nan
        if not math.isnan(r):
            out[q] = r
    order = {q: i for i, q in enumerate(R.QUANTITIES)}
    return dict(sorted(out.items(), key=lambda kv: order.get(kv[0], len(order))))


def nees_shares(ts_cell: pd.DataFrame, t_min: float = NEES_T_MIN_S) -> tuple:
    """``(inside, above, below, n_times)``: shares of the stored times ``t_s >= t_min`` whose
    mean NEES lies inside / above / below its χ² band ``[nees_lo, nees_hi]``; times without
    a finite NEES or band are not counted. NaN shares and 0 times when nothing is judged."""
    if "nees_mean" not in ts_cell.columns:
        return math.nan, math.nan, math.nan, 0
    per_t = ts_cell.drop_duplicates("t_s")
    t = per_t["t_s"].to_numpy(dtype=float)
    m, lo, hi = (per_t[c].to_numpy(dtype=float) for c in ("nees_mean", "nees_lo", "nees_hi"))
    use = (t >= t_min) & np.isfinite(m) & np.isfinite(lo) & np.isfinite(hi)
    n = int(use.sum())
    if n == 0:
        return math.nan, math.nan, math.nan, 0
    m, lo, hi = m[use], lo[use], hi[use]
    above, below = m > hi, m < lo
    inside = ~above & ~below
    return float(inside.mean()), float(above.mean()), float(below.mean()), n


def final_nees_per_dof(ts_cell: pd.DataFrame) -> float:
    """The mean NEES at the last stored time over its degrees of freedom (NaN when not
    stored): about 1 when the filter's σ describes its errors."""
    if not {"nees_mean", "nees_dof"} <= set(ts_cell.columns) or ts_cell.empty:
        return math.nan
    last = ts_cell.loc[ts_cell["t_s"] == ts_cell["t_s"].max()].iloc[0]
    m, dof = float(last["nees_mean"]), float(last["nees_dof"])
    return m / dof if math.isfinite(m) and dof > 0 else math.nan


def honesty_verdict(
    ts_cell: pd.DataFrame,
    groups: Sequence[str] = VERDICT_GROUPS,
    band: tuple = RATIO_BAND,
    t_min: float = NEES_T_MIN_S,
    fraction: float = NEES_FRACTION,
) -> Verdict:
    """Whether one cell's filter σ tells the truth about its error.

    ``ts_cell``: the cell's rows of the timeseries table (columns ``t_s``, ``quantity``,
    ``rms``, ``sigma`` and, when stored, ``nees_mean``, ``nees_lo``, ``nees_hi``). The rule,
    with the defaults (``band`` = [0.8, 1.25], ``t_min`` = 20 s, ``fraction`` = 0.9):

    * RMS/σ: the ensemble RMS error over the filter σ at the last stored time, per axis of
      ``groups`` (μ, θ, φ);
    * NEES: at every stored time from ``t_min`` on, whether the mean NEES is inside its χ²
      95 % band, above it or below it; the NEES is *inside* when it is inside at ≥
      ``fraction`` of those times, else *above* if it was above at least as often as below,
      else *below*;
    * **overconfident** if some RMS/σ > 1.25 or the NEES is above (σ too small: the filter
      believes it knows more than it does), or the final mean NEES exceeds ``GROSS_NEES``
      (100) times its dof, at any run length (the reason then starts "grossly
      inconsistent") — this wins over everything else;
    * **conservative** otherwise, if some RMS/σ < 0.8 or the NEES is below (σ too large);
    * **honest** if every RMS/σ lies in [0.8, 1.25] and the NEES is inside;
    * **undetermined** if every RMS/σ lies in the band but no NEES was stored from ``t_min``
      on (a shorter run, or no NEES columns), or if no RMS/σ could be computed.

    Returns a :class:`Verdict` with the ratios, the NEES shares and a one-line reason.
    """
    lo_r, hi_r = band
    ratios = final_ratios(ts_cell, groups)
    inside, above, below, n_t = nees_shares(ts_cell, t_min)
    if n_t == 0:
        nees = ""
    elif inside >= fraction:
        nees = "inside"
    else:
        nees = "above" if above >= below else "below"
    r = np.array(list(ratios.values()), dtype=float)
    high = bool(r.size and r.max() > hi_r)
    low = bool(r.size and r.min() < lo_r)
    gross = final_nees_per_dof(ts_cell)
    if high or nees == "above" or gross > GROSS_NEES:
        verdict = "overconfident"
    elif low or nees == "below":
        verdict = "conservative"
    elif r.size and nees == "inside":
        verdict = "honest"
    else:
        verdict = "undetermined"

    parts = []
    if gross > GROSS_NEES:
        parts.append(f"grossly inconsistent: final mean NEES {gross:.3g} × its dof")
    if r.size:
        lo_q = min(ratios, key=ratios.get)
        hi_q = max(ratios, key=ratios.get)
        parts.append(f"RMS/σ {r.min():.2f} ({lo_q}) to {r.max():.2f} ({hi_q})")
    else:
        parts.append("no RMS/σ")
    if n_t:
        parts.append(f"NEES in band at {100 * inside:.0f} % of {n_t} times ≥ {t_min:g} s"
                     + (f", above at {100 * above:.0f} %" if above else "")
                     + (f", below at {100 * below:.0f} %" if below else ""))
    else:
        parts.append(f"no NEES stored from {t_min:g} s on")
    return Verdict(verdict, ratios, nees, inside, above, below, n_t, "; ".join(parts))


def settling_time(t_s, rms, within: float = SETTLE_WITHIN) -> float:
    """Ensemble settling time: the first stored time after which ``rms`` stays within
    ``within`` (10 %) of its final value, |rms − rms_final| ≤ within · rms_final, to the end.

    ``t_s``: (T,) increasing times; ``rms``: (T,) the ensemble RMS error. NaN ("never") when
    the final value is not finite, or when only the last stored time is within the band (the
    curve never showed that it stays there); a NaN sample counts as outside the band.
    """
    t = np.asarray(t_s, dtype=float)
    x = np.asarray(rms, dtype=float)
    if t.ndim != 1 or x.shape != t.shape:
        raise ValueError(f"t_s, rms: expected two (T,) arrays, got {t.shape} and {x.shape}")
    if t.size == 0 or not math.isfinite(x[-1]):
        return math.nan
    with np.errstate(invalid="ignore"):
        ok = np.abs(x - x[-1]) <= within * abs(x[-1])  # NaN -> False
    stays = np.logical_and.accumulate(ok[::-1])[::-1]  # True iff ok from here to the end
    first = int(np.argmax(stays))  # stays[-1] is True: the final value is within itself
    if first == t.size - 1 and t.size > 1:
        return math.nan
    return float(t[first])


def cell_settling(ts_cell: pd.DataFrame, groups: Sequence[str] = VERDICT_GROUPS) -> tuple:
    """``(seconds, quantity)``: the latest :func:`settling_time` over the axes of ``groups``
    in one cell's timeseries rows, and the axis that gave it; ``(NaN, quantity)`` when some
    axis never settles (the first such axis), ``(NaN, "")`` when none is found."""
    worst_t, worst_q = -math.inf, ""
    for q, rows in ts_cell.groupby("quantity", sort=False):
        if R.quantity_group(q) not in groups:
            continue
        rows = rows.sort_values("t_s")
        s = settling_time(rows["t_s"].to_numpy(dtype=float), rows["rms"].to_numpy(dtype=float))
        if math.isnan(s):
            return math.nan, q
        if s > worst_t:
            worst_t, worst_q = s, q
    return (worst_t, worst_q) if worst_q else (math.nan, "")
