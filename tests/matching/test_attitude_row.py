"""The attitude row against the truth (paper's case, vel_att, default model): with the
master's attitude error as states and the frame turn between the two navigation frames
taken out, what is left of z_a − H x at the true error state is round-off; the master's
attitude error follows the model the filter propagates (var(w)/Q ≈ 1: its gyro's random
walk, and its scale factor and misalignment times its attitude change)."""

from __future__ import annotations

import numpy as np
import pytest

from tacmc.api import compose
from tacmc.mc import engine
from tacmc.units import ARCSEC

N, T = 16, 30.0
SKIP = 50  # epochs
# no flexure: the mounting's second-order term ½ Ĉ(μ × θ), which the row counts as noise
# (tacmc.matching.attitude), is then zero
BASE = ["installation=paper", "matching=vel_att", f"chain.duration_s={T}", f"filter.chunk_s={T}",
        "chain.errors.flexure_sigma_arcmin=[0,0,0]"]


def _at_truth(overrides):
    _, s = compose([*BASE, *overrides])

    def record(e, gain, x_meas, x_next, err, p_prior):
        return e.z - e.hx(x_meas), x_meas, x_next, e.phi, e.qd

    v, x_meas, x_next, phi, qd = engine.run_recorded(s, record, N, seed=3).aux
    w = engine.process_noise(x_meas, x_next, phi)
    # from 5 s on: before, the slave's attitude error is still the 40′ mounting's, and the
    # row is first order in it
    return s, v[:, SKIP:, 3:6] / ARCSEC, w[:, SKIP:], qd[:, SKIP:]


def test_with_the_masters_attitude_states_the_row_is_exact_at_the_truth():
    s, v, w, qd = _at_truth([])
    assert s.filter.master_attitude_states is True and s.filter.master_bias_states is True
    rms = np.sqrt((v**2).mean(axis=(0, 1)))
    print("residual at the truth, arcsec:", rms)
    assert np.all(rms < 0.03), rms
    lay = engine.build(s).layout
    pm = lay.sl("phi_m")
    ratio = (w[..., pm] ** 2).mean(axis=(0, 1)) / np.diagonal(qd, axis1=-2, axis2=-1)[
        ..., pm].mean(axis=(0, 1))
    print("var(w)/Q of φ_m:", ratio)
    # 4000 samples per axis (the ratio's sampling error ≈ 2 %); its spread over the axes
    # (0.88–1.17) is the gyro misalignment's share, which follows the sway, counted as white.
    # Without that share (the random walk alone) it is 1.3–2.3
    np.testing.assert_allclose(ratio, 1.0, atol=0.25)


@pytest.mark.parametrize("what", ["master states", "frame turn"])
def test_without_either_part_the_residual_is_the_size_of_the_rows_noise(what, monkeypatch):
    """The same check fails without the master's states (its drift, ≈ 0.5″ over 30 s) or
    without the frame turn (0.3″ for the paper's 15 m arm): the test can tell."""
    if what == "frame turn":
        from tacmc.matching import attitude

        monkeypatch.setattr(attitude, "frame_turn", lambda out, r0: np.zeros(3))
        overrides = []
    else:
        overrides = ["filter.master_attitude_states=false"]
    _, v, _, _ = _at_truth(overrides)
    rms = np.sqrt((v**2).mean(axis=(0, 1)))
    print(what, "left out: residual", rms)
    assert rms.max() > 0.1, rms


def test_beside_the_increment_rate_row_the_attitude_row_is_not_used_twice():
    """vel_rate_att with the default model takes the increment rate row, which differences
    the same two INS attitudes the attitude row reads: the attitude row is left out (used
    beside it, μ and θ ended 13–50× overconfident), so the filter is vel_rate's, the
    honest default, to the bit."""
    runs = {}
    for scheme in ("vel_rate_att", "vel_rate"):
        _, s = compose([f"matching={scheme}", "chain.duration_s=5", "filter.chunk_s=5"])
        assert s.filter.rate_h == "increment" and s.filter.master_attitude_states is False
        runs[scheme] = engine.run(s, 16, seed=1, progress=False)
    a, b = runs["vel_rate_att"], runs["vel_rate"]
    assert a["quantities"] == b["quantities"]
    np.testing.assert_array_equal(a["err"], b["err"])
    np.testing.assert_array_equal(a["sigma"], b["sigma"])
