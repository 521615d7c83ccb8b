"""The process a Monte Carlo run needs: one XLA device per CPU, a compilation cache.

Set by the entry points (``python -m tacmc``, its job processes, :func:`tacmc.run`) through
:func:`setup_process`, before JAX computes; importing tacmc does not do it.
"""

import os as _os
import threading as _threading

import jax as _jax

# what setup_process did in this process (None: not called)
PROCESS: dict | None = None

# set when the command was asked to stop (Ctrl-C): the engine stops at its next chunk
_STOP = _threading.Event()


def request_stop() -> None:
    """Ask a running :func:`tacmc.mc.engine.run` to stop: it raises ``KeyboardInterrupt``
    before its next chunk. The command line's Ctrl-C handler calls it, so that an interrupt
    Python drops (one landing in a garbage-collection callback or a finaliser is reported
    as "Exception ignored" and not raised) still ends the run, one chunk later at most."""
    _STOP.set()


def stop_requested() -> bool:
    """Whether :func:`request_stop` was called in this process."""
    return _STOP.is_set()


def _host_cpus() -> int:
    """CPUs this process may run on (the SLURM / cgroup allocation, not the whole node)."""
    try:
        return len(_os.sched_getaffinity(0)) or 1
    except (AttributeError, OSError):  # pragma: no cover - platforms without affinity
        return _os.cpu_count() or 1


def env_int(name: str, default: int, lo: int, hi: int) -> int:
    """The integer environment variable ``name`` (``default`` when unset or empty), checked
    to lie in [lo, hi]; :class:`tacmc.schema.ConfigError` naming it otherwise."""
    from tacmc.schema import ConfigError

    text = _os.environ.get(name, "").strip()
    if not text:
        return default
    try:
        v = int(text)
    except ValueError:
        v = None
    if v is None or not lo <= v <= hi:
        raise ConfigError(f"environment variable {name}={text!r}: must be an integer in "
                          f"[{lo}, {hi}]")
    return v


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
    key = hashlib.sha256(f"{cpu}|{platform.machine()}|{_jax.__version__}".encode()).hexdigest()
    return _os.path.join(_os.path.expanduser("~"), ".cache", "tacmc", "jax",
                         f"{platform.node()}-{key[:12]}")


def _usable(cache_dir: str | None) -> str | None:
    """``cache_dir`` if it is (or can be made) a writable folder; else None, said in one
    line on stderr (JAX would warn about every program it fails to cache)."""
    import sys
    import tempfile

    if not cache_dir:
        return None
    try:
        _os.makedirs(cache_dir, exist_ok=True)
        with tempfile.TemporaryFile(dir=cache_dir):
            pass
    except OSError as e:
        print(f"tacmc: warning: compilation cache {cache_dir}: {e.strerror or e}; running "
              "without it (set TACMC_COMPILATION_CACHE to a writable folder, or 0)",
              file=sys.stderr)
        return None
    return cache_dir


# XLA's CPU code generation as the chain's component-wise loop needs it: 512-bit vectors
# (AVX-512 where the CPU has it), which halve the IMU step's time (docs/speed.md)
CPU_FLAGS = ("--xla_cpu_prefer_vector_width=512",)


def cpu_flags() -> tuple[str, ...]:
    """The XLA CPU flags :func:`setup_process` adds (``TACMC_XLA_CPU_FLAGS=0``: none)."""
    return () if _os.environ.get("TACMC_XLA_CPU_FLAGS", "").strip() == "0" else CPU_FLAGS


def setup_process(host_devices: int | None = None, cache: bool = True) -> dict:
    """Prepare this process for tacmc's Monte Carlo runs; call before JAX computes anything.

    * The host CPU is split into one XLA device per CPU this process may use (its affinity,
      e.g. a SLURM allocation), so the engine runs realisations on every core:
      ``host_devices``, else ``TACMC_HOST_DEVICES``, else the CPU count; 1 or 0 leaves
      ``XLA_FLAGS`` alone. A job process (submitit, SLURM, a subprocess) inherits the flags
      its parent built for the parent's CPUs; ``TACMC_XLA_FLAGS_BASE`` keeps the flags as
      they were before tacmc added to them, so every process derives its own count. XLA
      reads the flags when JAX first computes: if that has happened already, the split
      cannot apply and a warning says so.
    * XLA's CPU options of :data:`CPU_FLAGS` (512-bit vectors) are added to ``XLA_FLAGS``
      unless it sets them already; ``TACMC_XLA_CPU_FLAGS=0`` leaves them out.
    * A persistent compilation cache per machine (``~/.cache/tacmc/jax/<host>-<cpu hash>``,
      thresholds 0 so small programs are cached too; a CPU cache is never shared between
      machines); ``TACMC_COMPILATION_CACHE=0`` turns it off, any other value is the
      directory. A cache folder that cannot be written is left out, said in one line. Its
      entries are keyed without the host device, so each program is compiled once for all
      the devices the host is split into (:func:`_one_key_for_all_devices`; without the
      cache every device compiles its own).

    Idempotent; returns what it did (also :func:`state`). A malformed ``TACMC_*`` variable
    raises :class:`tacmc.schema.ConfigError` naming it."""
    global PROCESS
    if PROCESS is not None:
        return PROCESS
    import warnings

    base = _os.environ.setdefault("TACMC_XLA_FLAGS_BASE", _os.environ.get("XLA_FLAGS", ""))
    if host_devices is None:
        # more devices than 4 per CPU only pads a run with dropped realisations
        host_devices = env_int("TACMC_HOST_DEVICES", _host_cpus(), 0, 4 * _host_cpus())
    flags = base
    if host_devices > 1 and "xla_force_host_platform_device_count" not in base:
        flags = f"{base} --xla_force_host_platform_device_count={host_devices}".strip()
    for flag in cpu_flags():
        if flag.split("=")[0] not in base:
            flags = f"{flags} {flag}".strip()
    _os.environ["XLA_FLAGS"] = flags
    cache_dir = _usable(_cache_dir()) if cache else None
    if cache_dir:
        _jax.config.update("jax_compilation_cache_dir", cache_dir)
        _jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
        _jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    backend = _backend()
    shared = bool(cache_dir) and backend == "cpu" and _one_key_for_all_devices()
    applied = True
    if host_devices > 1 and backend == "cpu":
        have = _jax.local_device_count()
        applied = have == host_devices or "xla_force_host_platform_device_count" in base
        if not applied:
            warnings.warn(f"tacmc.setup_process: JAX had started before the host could be "
                          f"split into {host_devices} devices; running on {have} "
                          "(call it before any JAX computation)", stacklevel=2)
    PROCESS = {"host_devices": host_devices, "xla_flags": flags, "applied": applied,
               "compilation_cache": cache_dir, "one_compilation_for_all_devices": shared}
    return PROCESS


def _backend() -> str:
    """JAX's default backend, started here; a backend that cannot start (``JAX_PLATFORMS``
    naming a platform this machine or this JAX lacks) is a
    :class:`tacmc.schema.ConfigError` naming the variable, not JAX's traceback."""
    from tacmc.schema import ConfigError

    try:
        return _jax.default_backend()
    except Exception as e:  # noqa: BLE001 - JAX raises RuntimeError or AssertionError here
        platforms = _os.environ.get("JAX_PLATFORMS", "")
        first = (str(e).strip().splitlines() or [type(e).__name__])[0][:200]
        where = (f"environment variable JAX_PLATFORMS={platforms!r}" if platforms
                 else "JAX's default backend")
        raise ConfigError(f"{where}: JAX cannot start it on this machine "
                          f"({first or type(e).__name__}); available here: "
                          f"{_available_platforms()} (JAX_PLATFORMS=cpu runs on the CPU)"
                          ) from None


def _available_platforms() -> str:
    """The platforms whose JAX plugin is installed, said as a list (cpu always)."""
    import importlib.util

    have = ["cpu"]
    for name, mod in (("cuda", "jax_cuda12_plugin"), ("cuda", "jax_cuda13_plugin"),
                      ("rocm", "jax_rocm60_plugin"), ("tpu", "libtpu")):
        if name not in have and importlib.util.find_spec(mod) is not None:
            have.append(name)
    return ", ".join(have)


def _one_key_for_all_devices() -> bool:
    """Key the persistent compilation cache without the device a program is assigned to,
    so that a program compiled for one host CPU device is loaded, not compiled again, for
    the others. True if done (or done before).

    The engine runs the same single-device program on every device the host is split into;
    JAX's cache key holds the device assignment, so each device compiled its own copy —
    the same machine code, twice the compilation (the default study's two programs: ≈ 40 s
    cold on 2 cores, half of it for the second device). JAX keys GPU programs without it
    (one binary serves every GPU; the assignment is applied when the executable is loaded);
    this applies the same rule to the host CPU, whose devices are one machine. The first
    device compiles and writes the entry, the next read it and load it with their own
    assignment. Results are the same bits (same code; ``tests/mc/test_compile_once.py``).
    Reaches into ``jax._src.cache_key`` (jax is pinned); if that function is not there, the
    cache keeps one entry per device and nothing else changes."""
    try:
        from jax._src import cache_key
    except ImportError:  # pragma: no cover - a jax without this module
        return False
    original = getattr(cache_key, "_hash_serialized_compile_options", None)
    if original is None:  # pragma: no cover - a jax that renamed it
        return False
    if getattr(original, "_tacmc_device_free", False):
        return True

    def device_free(hash_obj, compile_options_obj, strip_device_assignment=False):
        return original(hash_obj, compile_options_obj, strip_device_assignment=True)

    device_free._tacmc_device_free = True
    cache_key._hash_serialized_compile_options = device_free
    return True


def state() -> dict | None:
    """What :func:`setup_process` did in this process (None: not called)."""
    return PROCESS
