"""engine.run_recorded: the record hook's per-epoch outputs beside the study's histories."""

from __future__ import annotations

import numpy as np
import pytest

from tacmc.api import compose
from tacmc.mc import engine

N = 6


@pytest.fixture(scope="module")
def study():
    return compose(["installation=paper", "model=rigid", "chain.duration_s=4",
                    "filter.chunk_s=2"])[1]


def test_the_recorded_run_is_the_studys_run(study):
    """Same realisations as engine.run with the seed (another path: blocks of 16 on the host
    devices, compiled programs with lifted constants), every epoch's record in time order."""
    rec = engine.run_recorded(study, lambda e, gain, x_meas, x_next, err, p_prior: (err, e.z),
                              N, seed=4)
    ref = engine.run(study, N, seed=4, progress=False)
    np.testing.assert_allclose(rec.t_s, ref["t_s"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(rec.hist.err, ref["err"], rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(rec.hist.sigma, ref["sigma"], rtol=1e-9, atol=0)
    err, z = rec.aux
    assert err.shape == (N, 40, ref["err"].shape[-1]) and z.shape[:2] == (N, 40)
    np.testing.assert_allclose(rec.t, 0.1 * np.arange(1, 41), rtol=1e-12)
    # the record at each stored time is the stored error
    every = 40 // len(rec.t_s)
    np.testing.assert_array_equal(err[:, every - 1::every], rec.hist.err)


@pytest.mark.parametrize("chunk", [30, 5])
def test_a_chunk_that_does_not_divide_the_run_or_splits_a_storage_interval_is_refused(
        study, chunk):
    """40 epochs, stored every 10: 30 does not divide the run, 5 splits an interval."""
    with pytest.raises(ValueError, match="must be a multiple"):
        engine.run_recorded(study, lambda *a: a[-1], 2, chunk_epochs=chunk)
