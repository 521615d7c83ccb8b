"""The fading-memory KF fades the installation's states, not the master's sensor errors.

With the paper's 40′ mounting the first seconds' innovations are large and the fading factor
λ passes its gate. Faded with the rest, the nine weakly observed entries of the master
accelerometers' scale-factor and misalignment matrix (vel_sf) left their prior and took up
the innovations: the mean NEES reached 4396 for 33 dof at 10 s (256 × 600 s, measured).
Unfaded (``tacmc.filters.fmkf.NOT_FADED``) the transient is over by 8 s. Measured here (64 ×
20 s): from 8 s on the mean NEES is at most 103 unfaded, up to 8665 faded."""

from __future__ import annotations

import numpy as np

from tacmc import results
from tacmc.api import compose
from tacmc.mc import engine


def test_fmkf_with_the_masters_accelerometer_matrix_does_not_blow_up_early():
    _, s = compose(["installation=paper", "matching=vel_sf", "filter=fmkf",
                    "chain.duration_s=20", "filter.chunk_s=20"])
    lay = engine.build(s).layout
    assert lay.has("dA_m_x") and lay.has("eps_m") is False
    r = engine.run(s, 64, seed=2, progress=False)
    ns = results.nees_summary(r["nees"], ~r["diverged"], dof=r["dof"])
    t = np.asarray(r["t_s"])
    worst = float(np.max(ns["mean"][t >= 8.0]))
    print("largest mean NEES from 8 s on:", worst, "dof", r["dof"])
    assert worst < 6 * r["dof"], worst
