"""One compilation serves every host CPU device (``tacmc.process._one_key_for_all_devices``).

Each case runs a small study in a fresh process with its own compilation cache, the host
split into two devices, so that the count of compiled programs can be read off the cache.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np

SCRIPT = r"""
import hashlib, json, sys
import tacmc
done = tacmc.setup_process()
import jax, numpy as np
from tacmc.mc import engine
from tacmc.schema import ChainConfig, FilterConfig, Study
assert jax.local_device_count() == 2, jax.local_devices()
st = Study(ChainConfig(duration_s=2.0), FilterConfig(matching="vel_rate", chunk_s=1.0))
r = engine.run(st, 64, seed=11, progress=False)  # 4 blocks: two on each device
np.save(sys.argv[1], np.concatenate([r["err"].ravel(), r["sigma"].ravel()]))
print(json.dumps({"shared": done["one_compilation_for_all_devices"], "devices": r["devices"]}))
"""


def _run(tmp_path, name, cache):
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "TACMC_XLA_FLAGS_BASE")}
    env.update(TACMC_HOST_DEVICES="2", TACMC_COMPILATION_CACHE=cache)
    out = tmp_path / f"{name}.npy"
    p = subprocess.run([sys.executable, "-c", SCRIPT, str(out)], env=env, capture_output=True,
                       text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout.strip().splitlines()[-1]), np.load(out)


def _programs(cache_dir) -> int:
    """Entries of the engine's programs (init and chunk are both ``evaluate``)."""
    return sum(1 for f in os.listdir(cache_dir) if f.startswith("jit_evaluate"))


def test_each_program_is_compiled_once_for_both_devices_with_the_same_bits(tmp_path):
    cache = tmp_path / "cache"
    info, cold = _run(tmp_path, "cold", str(cache))
    assert info == {"shared": True, "devices": 2}
    # init and chunk, one entry each: the second device loaded the first one's program
    # (one entry per device, 4, when the key holds the device)
    assert _programs(cache) == 2
    _, warm = _run(tmp_path, "warm", str(cache))
    assert _programs(cache) == 2  # the warm run compiled nothing new
    # without a cache each device compiles its own program: an independent compilation
    # for the second device, which the loaded one must match bit for bit
    info_off, alone = _run(tmp_path, "alone", "0")
    assert info_off["shared"] is False
    np.testing.assert_array_equal(cold, alone)
    np.testing.assert_array_equal(warm, alone)
