"""``python -m tacmc.analysis tuned [--scale NAME=FACTOR ...] [--analysis COMMAND [FLAGS]]
[overrides of python -m tacmc]`` (the command line is :mod:`tacmc.analysis.__main__`'s):
the Monte Carlo of a filter whose tuning carries the factors of
:data:`tacmc.analysis.truth_model.TUNING_SCALES` (the check of an optimum of
:mod:`tacmc.analysis.optimise`), or, with ``--analysis``, ``python -m tacmc.analysis
COMMAND`` of that filter (the analysis reads its tuning from the same preset).

It registers the tuning preset ``<base>_scaled`` — the configured preset ``base``
(``filter.tuning``, from the overrides: ``tuning=paper`` or ``filter.tuning=paper``; default
``physical``) with :func:`tacmc.analysis.truth_model.scaled_tuning` applied, the same
function the analysis differentiates — and runs ``python -m tacmc`` in this process with
``filter.tuning=<base>_scaled``. The truth (the simulated chain) is as configured; only the
filter's P₀ (θ, θ̇ with the flexure factors, physical preset), Q and R change. The factors
are written to ``tuning_scale.json`` in the run directory where ``hydra.run.dir`` is given.
In-process launchers only (a submitit job would not see the preset).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from tacmc.analysis import truth_model as tm

USAGE = ("usage: python -m tacmc.analysis tuned [--scale NAME=FACTOR ...] [key=value ...]; "
         f"NAME one of {list(tm.TUNING_SCALES)}, FACTOR > 0")


def parse(argv: list) -> tuple[list, list]:
    """(factors in TUNING_SCALES order, the remaining overrides); SystemExit(2) on a bad
    ``--scale``."""
    scale = [1.0] * len(tm.TUNING_SCALES)
    rest, it = [], iter(argv)
    for a in it:
        if a != "--scale":
            rest.append(a)
            continue
        name, _, v = (next(it, None) or "").partition("=")
        try:
            x = float(v)
        except ValueError:
            x = float("nan")
        if name not in tm.TUNING_SCALES or not x > 0 or x == float("inf"):
            print(f"tacmc.analysis tuned: --scale {name}={v}: {USAGE}", file=sys.stderr)
            sys.exit(2)
        scale[tm.TUNING_SCALES.index(name)] = x
    return scale, rest


def register(base: str, scale) -> str:
    """Register the preset ``<base>_scaled`` in :data:`tacmc.filters.tuning.PRESETS`; its
    name."""
    import numpy as np

    from tacmc.filters import tuning

    fn = tuning.PRESETS[base]
    s = np.asarray(scale, dtype=float)  # NumPy: JAX must not start before the app sets it up

    def scaled(lay, cfg, dt, filt=None):
        return tm.scaled_tuning(fn(lay, cfg, dt, filt), lay, s, base == "physical")

    name = f"{base}_scaled"
    tuning.PRESETS[name] = scaled
    return name


def prepare(argv: list) -> tuple[list, str | None]:
    """Parse ``argv`` (after ``tuned``), register the scaled preset, write
    ``tuning_scale.json`` where ``hydra.run.dir`` is given: (the overrides with
    ``filter.tuning=<base>_scaled``, the ``--analysis`` command or None)."""
    scale, rest = parse(argv)
    base, kept, run_dir, analysis = "physical", [], None, None
    if "--analysis" in rest:
        i = rest.index("--analysis")
        if i + 1 >= len(rest):
            print(f"tacmc.analysis tuned: --analysis needs a command; {USAGE}", file=sys.stderr)
            sys.exit(2)
        analysis = rest[i + 1]
        rest = rest[:i] + rest[i + 2:]
    for a in rest:
        k, _, v = a.partition("=")
        if k in ("tuning", "filter.tuning"):
            base = v
            continue
        if k == "hydra.run.dir":
            run_dir = v
        kept.append(a)
    from tacmc.filters import tuning

    if base not in tuning.PRESETS:
        print(f"tacmc.analysis tuned: tuning={base!r}: one of {sorted(tuning.PRESETS)}",
              file=sys.stderr)
        sys.exit(2)
    name = register(base, scale)
    factors = dict(zip(tm.TUNING_SCALES, scale, strict=True))
    print(f"tacmc.analysis tuned: filter.tuning={name}, factors {factors}")
    if run_dir is not None:
        Path(run_dir).mkdir(parents=True, exist_ok=True)
        Path(run_dir, "tuning_scale.json").write_text(json.dumps(
            {"base": base, "factors": factors}, indent=1) + "\n")
    return [*kept, f"filter.tuning={name}"], analysis
