"""The verdict (is the filter's σ honest?) and the settling time, on constructed timeseries
whose answer is known."""

import math

import numpy as np
import pandas as pd
import pytest

from tacmc import results as R
from tacmc.report import honesty

AXES9 = R.quantity_names(["mu", "theta", "phi"])
T = np.arange(0.0, 61.0)  # 0..60 s: the NEES is judged at the 41 times from 20 s on
LO, HI = 10.0, 20.0


def _ts(ratio=1.0, nees=15.0, t=T, quantities=AXES9, with_nees=True):
    """One cell's timeseries rows: σ decays, the RMS is ``ratio`` × σ at every time
    (``ratio``: a number or {quantity: number}); the mean NEES is ``nees`` (a number or a
    (T,) array) with the band [LO, HI]."""
    sigma = 2.0 ** -(1 + t / 20.0)
    nees = np.broadcast_to(np.asarray(nees, dtype=float), t.shape)
    rows = []
    for i, ti in enumerate(t):
        for q in quantities:
            r = ratio.get(q, 1.0) if isinstance(ratio, dict) else ratio
            row = {"t_s": ti, "quantity": q, "rms": r * sigma[i], "sigma": sigma[i]}
            if with_nees:
                row.update(nees_mean=nees[i], nees_lo=LO, nees_hi=HI, nees_dof=15)
            rows.append(row)
    return pd.DataFrame(rows)


def _nees_with(n_above=0, n_below=0, early=15.0):
    """Mean NEES inside the band except ``n_above`` / ``n_below`` of the times from 20 s on;
    ``early`` before 20 s (not judged)."""
    m = np.where(T < 20.0, early, 15.0)
    judged = np.flatnonzero(T >= 20.0)
    m[judged[:n_above]] = 3 * HI
    m[judged[n_above:n_above + n_below]] = LO / 3
    return m


def test_honest_when_ratios_in_band_and_nees_inside():
    v = honesty.honesty_verdict(_ts())
    assert v.verdict == "honest"
    assert set(v.ratios) == set(AXES9) and all(r == pytest.approx(1.0) for r in v.ratios.values())
    assert (v.nees, v.nees_inside, v.nees_times) == ("inside", 1.0, 41)
    # the band's edges are honest: exactly 0.8 and 1.25 (exact in binary here)
    assert honesty.honesty_verdict(_ts({"mu_x": 0.8, "phi_z": 1.25})).verdict == "honest"


def test_overconfident_from_one_axis_ratio():
    v = honesty.honesty_verdict(_ts({"theta_z": 1.3}))
    assert v.verdict == "overconfident"
    assert v.ratios["theta_z"] == pytest.approx(1.3)
    assert "1.30 (theta_z)" in v.reason
    # overconfident wins over an axis that is conservative at the same time
    assert honesty.honesty_verdict(_ts({"mu_x": 1.5, "mu_y": 0.5})).verdict == "overconfident"
    # other quantities do not count: dv far off, μ, θ, φ honest
    ts = pd.concat([_ts(), _ts(4.0, quantities=["dv_x"])])
    assert honesty.honesty_verdict(ts).verdict == "honest"


def test_conservative_from_ratio():
    v = honesty.honesty_verdict(_ts({"phi_y": 0.7}))
    assert v.verdict == "conservative" and "0.70 (phi_y)" in v.reason


def test_nees_above_band_is_overconfident_below_is_conservative():
    v = honesty.honesty_verdict(_ts(nees=3 * HI))
    assert (v.verdict, v.nees, v.nees_above) == ("overconfident", "above", 1.0)
    v = honesty.honesty_verdict(_ts(nees=LO / 3))
    assert (v.verdict, v.nees, v.nees_below) == ("conservative", "below", 1.0)


def test_nees_needs_90_percent_of_the_times_from_20_s_on():
    # 4 of 41 judged times out of the band: inside at 37/41 = 90.2 % -> honest
    assert honesty.honesty_verdict(_ts(nees=_nees_with(n_above=4))).verdict == "honest"
    # 5 of 41: 87.8 % -> out; above -> overconfident, below -> conservative
    assert honesty.honesty_verdict(_ts(nees=_nees_with(n_above=5))).verdict == "overconfident"
    assert honesty.honesty_verdict(_ts(nees=_nees_with(n_below=5))).verdict == "conservative"
    # mixed: above wins only when at least as often as below
    assert honesty.honesty_verdict(_ts(nees=_nees_with(3, 3))).verdict == "overconfident"
    assert honesty.honesty_verdict(_ts(nees=_nees_with(2, 4))).verdict == "conservative"
    # the transient before 20 s is not judged
    assert honesty.honesty_verdict(_ts(nees=_nees_with(early=1e4))).verdict == "honest"
    # ... but it is with an earlier start
    assert honesty.honesty_verdict(_ts(nees=_nees_with(early=1e4)), t_min=0.0).verdict == (
        "overconfident")


def test_undetermined_without_nees_from_20_s_on():
    for ts in (_ts(with_nees=False), _ts(t=np.arange(0.0, 5.0))):
        v = honesty.honesty_verdict(ts)
        assert (v.verdict, v.nees, v.nees_times) == ("undetermined", "", 0)
        assert math.isnan(v.nees_inside) and "no NEES stored from 20 s on" in v.reason
    # a ratio out of band still decides, NEES or not
    assert honesty.honesty_verdict(_ts(2.0, with_nees=False)).verdict == "overconfident"
    assert honesty.honesty_verdict(_ts(0.5, t=np.arange(0.0, 5.0))).verdict == "conservative"
    # σ = 0 under a non-zero error is overconfident; NaN σ is left out
    ts = _ts()
    ts.loc[(ts["quantity"] == "mu_x") & (ts["t_s"] == 60.0), "sigma"] = 0.0
    ts.loc[ts["quantity"] == "mu_y", "sigma"] = np.nan
    v = honesty.honesty_verdict(ts)
    assert v.verdict == "overconfident" and v.ratios["mu_x"] == math.inf and "mu_y" not in v.ratios
    assert honesty.honesty_verdict(_ts(quantities=["dv_x"])).verdict == "undetermined"


def test_settling_time_on_constructed_curves():
    t = np.arange(6.0)
    # final 1.0, band [0.9, 1.1]: 1.2 at t=2 is out, 1.05 / 0.95 / 1.0 are in
    assert honesty.settling_time(t, [10, 5, 1.2, 1.05, 0.95, 1.0]) == 3.0
    # leaving the band and coming back restarts it; below the band counts as outside too
    assert honesty.settling_time(t, [1, 1, 2, 1, 1, 1]) == 3.0
    assert honesty.settling_time(t, [1, 1, 0.5, 1, 1, 1]) == 3.0
    assert honesty.settling_time(t, [1.0] * 6) == 0.0
    # within 10 % of the final value, not of the start: a slow drift settles late
    assert honesty.settling_time(t, [1.5, 1.4, 1.3, 1.2, 1.08, 1.0]) == 4.0
    # only the last sample is within: never (NaN); a NaN final value or sample likewise
    assert math.isnan(honesty.settling_time(t, [1, 1, 1, 1, 1, 2]))
    assert math.isnan(honesty.settling_time(t, [1, 1, 1, 1, 1, np.nan]))
    assert honesty.settling_time(t, [1, np.nan, 1, 1, 1, 1]) == 2.0
    assert honesty.settling_time([0.0], [3.0]) == 0.0
    assert honesty.settling_time(t, [10, 5, 1.2, 1.05, 0.95, 1.0], within=0.25) == 2.0
    with pytest.raises(ValueError, match="t_s, rms"):
        honesty.settling_time(t, [1, 2])


def test_cell_settling_is_the_slowest_axis_and_never_wins():
    ts = _ts(t=np.arange(6.0))
    curves = {"mu_x": [10, 5, 1.2, 1.05, 0.95, 1.0], "theta_y": [9, 9, 9, 9, 1.0, 1.0]}
    for q, c in curves.items():
        ts.loc[ts["quantity"] == q, "rms"] = c
    assert honesty.cell_settling(ts) == (4.0, "theta_y")
    ts.loc[ts["quantity"] == "phi_z", "rms"] = [1, 1, 1, 1, 1, 3]
    s, q = honesty.cell_settling(ts)
    assert math.isnan(s) and q == "phi_z"
    assert math.isnan(honesty.cell_settling(_ts(quantities=["dv_x"]))[0])
