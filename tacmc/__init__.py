"""tacmc: Monte Carlo batch studies of shipboard INS transfer alignment, on JAX.

The folders follow the chain: ``frames`` (rotations, the earth) -> ``truth`` (ship motion,
mounting, flexure, lever arm, inverse mechanisation) -> ``sensors`` (IMU errors, the master
data's delay) -> ``nav`` (master and slave INS) -> ``chain`` (one realisation of all that) ->
``matching`` (measurement channels) -> ``filters`` (error model, tuning, the filter family)
-> ``mc`` (Monte Carlo engine) -> ``results`` / ``report`` (tables, datasets, reports) ->
``cli`` (the commands). ``schema`` holds every configuration dataclass. Frames and signs:
docs/conventions.md.

As a library: :func:`run` (a study from the same overrides as ``python -m tacmc``) and
:func:`load` (a run directory, a sweep directory or a gathered dataset) give a
:class:`tacmc.api.Result` with pandas tables (docs/api.md).

What importing tacmc changes in the process: **float64 in JAX** (``jax_enable_x64``), which
the library needs — a float32 latitude resolves only ~0.4 m and the inverse-pair checks need
~1e-9 rad. Nothing else: the host CPU's split into one XLA device per core and the
persistent compilation cache are set by :func:`setup_process`, which the entry points call
(``python -m tacmc``, its job processes, :func:`run`) before JAX starts computing.
"""

import jax as _jax

# float64 throughout: a float32 latitude resolves only ~0.4 m, and the inverse-pair checks
# need ~1e-9 rad
_jax.config.update("jax_enable_x64", True)

from tacmc.process import setup_process  # noqa: E402,F401


def __getattr__(name):  # the library API, imported on first use (it pulls in Hydra)
    if name in ("run", "load", "Result"):
        from tacmc import api

        return getattr(api, name)
    raise AttributeError(f"module 'tacmc' has no attribute {name!r}")


__version__ = "0.1.0"
