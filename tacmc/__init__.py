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
* float64 everywhere;
* a persistent compilation cache per machine (``~/.cache/tacmc/jax/<host>-<cpu hash>``,
  thresholds 0 so small programs are cached too; a CPU cache is never shared between
  machines); ``TACMC_COMPILATION_CACHE=0`` turns it off, any other value is the directory.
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


def _cache_dir() -> str | None:
    import hashlib
    import platform

    env = _os.environ.get("TACMC_COMPILATION_CACHE")
    if env == "0":
        return None
    if env:
        return env
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((ln for ln in f if ln.startswith("model name")), "")
    except OSError:
        cpu = platform.processor()
    key = hashlib.sha256(f"{cpu}|{platform.machine()}|{jax.__version__}".encode()).hexdigest()
    return _os.path.join(_os.path.expanduser("~"), ".cache", "tacmc", "jax",
                         f"{platform.node()}-{key[:12]}")


_dir = _cache_dir()
if _dir:
    jax.config.update("jax_compilation_cache_dir", _dir)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

__version__ = "0.1.0"
