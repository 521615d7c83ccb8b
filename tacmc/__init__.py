"""tacmc: Monte Carlo batch studies of shipboard INS transfer alignment, on JAX.

The package follows the chain: motion (ship truth) -> mounting/flexure/lever_arm (error
factors) -> imu_truth (inverse mechanisation) -> sensors (error model) -> strapdown /
platform (master and slave INS) -> delay (master data stream) -> matching -> kf ->
engine (Monte Carlo) -> results / report. See docs/conventions.md.

Importing tacmc sets up the JAX process before JAX starts (XLA flags are read once, at the
first backend use, so Hydra's ``env_set`` would be too late):

* the host CPU is split into one XLA device per core (``TACMC_HOST_DEVICES``, default the
  core count; 0 leaves XLA_FLAGS alone) so the engine can shard realisations over them —
  this only applies if JAX has not been imported yet;
* float64 everywhere.
"""

import os as _os

if "jax" not in __import__("sys").modules:
    _n = int(_os.environ.get("TACMC_HOST_DEVICES", str(_os.cpu_count() or 1)))
    _flags = _os.environ.get("XLA_FLAGS", "")
    if _n > 1 and "xla_force_host_platform_device_count" not in _flags:
        _os.environ["XLA_FLAGS"] = f"{_flags} --xla_force_host_platform_device_count={_n}"

import jax  # noqa: E402

# float64 throughout: a float32 latitude resolves only ~0.4 m, and the inverse-pair checks
# need ~1e-9 rad.
jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"
