"""Blocks advanced together (SIMD lanes) change the speed, never the results: realisation i
is bit-identical whether its block runs alone or with others in one vmap."""

from __future__ import annotations

import numpy as np
import pytest

from tacmc.mc import engine
from tacmc.schema import ChainConfig, FilterConfig, Study


def test_work_blocks_policy():
    assert [engine.work_blocks(n) for n in (1, 2, 3, 4, 5, 8, 16, 17, 64)] == \
        [1, 1, 1, 2, 2, 4, 8, 8, 8]
    assert engine.work_blocks(64, most=1) == 1


@pytest.mark.parametrize("name,matching", [("kf", "vel_rate"), ("ukf", "vel_att")])
def test_results_do_not_depend_on_the_work_blocks(name, matching):
    st = Study(ChainConfig(duration_s=3.0),
               FilterConfig(name=name, matching=matching, chunk_s=1.0,
                            misalignment="large" if name == "ukf" else "small"))
    one = engine.run(st, 80, seed=5, progress=False, work=1)  # 5 blocks, one at a time
    many = engine.run(st, 80, seed=5, progress=False)  # two at a time (padded to 6)
    assert one["work_blocks"] == 1 and many["work_blocks"] >= 2
    for k in ("err", "sigma", "nees"):
        np.testing.assert_array_equal(one[k], many[k])
