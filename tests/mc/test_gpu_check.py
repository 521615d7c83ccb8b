"""The prepared GPU check (experiments/gpu_check.py) runs here too: on the host CPU its
comparison of the default device against a ``JAX_PLATFORMS=cpu`` child must find the same
bits (same back end, same realisations), so a difference on a GPU is the GPU's."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "experiments"))
import gpu_check  # noqa: E402


def test_the_cpu_reference_reproduces_this_process_bit_for_bit():
    r = gpu_check.compare(16, 2.0, tol=0.0)
    assert r["passed"], r
    assert r["err_over_rms"] == r["sigma_relative"] == r["nees_relative"] == 0.0
