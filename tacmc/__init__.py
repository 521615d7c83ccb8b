"""tacmc: Monte Carlo batch studies of shipboard INS transfer alignment, on JAX.

The folders follow the chain: ``frames`` (rotations, the earth) -> ``truth`` (ship motion,
mounting, flexure, lever arm, inverse mechanisation) -> ``sensors`` (IMU errors, the master
data's delay) -> ``nav`` (master and slave INS) -> ``chain`` (one realisation of all that) ->
``matching`` (measurement channels) -> ``filters`` (error model, tuning, the filter family)
-> ``mc`` (Monte Carlo engine) -> ``results`` / ``report`` (tables, datasets, reports) ->
``cli`` (the commands). ``schema`` holds every configuration dataclass. Frames and signs:
docs/conventions.md.

Importing tacmc sets up the JAX process before JAX starts (XLA flags are read once, at the
first backend use, so Hydra's ``env_set`` would be too late):

* the host CPU is split into one XLA device per core (``TACMC_HOST_DEVICES``, default the
  CPUs this process may use — its affinity, e.g. a SLURM allocation; 0 leaves XLA_FLAGS
  alone) so the engine can shard realisations over them — this only applies if JAX has not
  been imported yet (``JAX_PREIMPORTED`` says whether it had), and is redone in every
  process, a sweep's job processes included, from the flags before tacmc touched them;
* float64 everywhere;
* a persistent compilation cache per machine (``~/.cache/tacmc/jax/<host>-<cpu hash>``,
  thresholds 0 so small programs are cached too; a CPU cache is never shared between
  machines); ``TACMC_COMPILATION_CACHE=0`` turns it off, any other value is the directory.
"""

import os as _os


def _host_cpus() -> int:
    """CPUs this process may run on (the SLURM / cgroup allocation, not the whole node)."""
    try:
        return len(_os.sched_getaffinity(0)) or 1
    except (AttributeError, OSError):  # pragma: no cover - platforms without affinity
        return _os.cpu_count() or 1


# True when something imported JAX before tacmc: the XLA flags below could not apply.
JAX_PREIMPORTED = "jax" in __import__("sys").modules
if not JAX_PREIMPORTED:
    # A job process (submitit, SLURM, a subprocess) inherits the XLA_FLAGS its parent
    # built for the parent's CPUs; TACMC_XLA_FLAGS_BASE keeps the flags as they were before
    # tacmc added to them, so every process derives its device count from its own CPUs.
    _flags = _os.environ.setdefault("TACMC_XLA_FLAGS_BASE", _os.environ.get("XLA_FLAGS", ""))
    _n = int(_os.environ.get("TACMC_HOST_DEVICES") or _host_cpus())  # "" (unset in SLURM)
    if _n > 1 and "xla_force_host_platform_device_count" not in _flags:
        _flags = f"{_flags} --xla_force_host_platform_device_count={_n}".strip()
    _os.environ["XLA_FLAGS"] = _flags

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
