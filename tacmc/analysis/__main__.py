"""``python -m tacmc.analysis COMMAND [--samples N] [--seed S] [--mode M] [overrides]``.

COMMAND: ``covariance`` | ``budget`` | ``observability`` | ``sensitivity`` | ``all`` |
``optimise`` (the filter tuning factors minimising the final predicted RMS of the filter
group ``--target`` (default mu), not part of ``all``) | ``tuned`` (``python -m tacmc``, or
with ``--analysis COMMAND`` that analysis, of the filter with ``--scale NAME=FACTOR``
tuning factors: :mod:`tacmc.analysis.tuned`). The
overrides are those of ``python -m tacmc`` (composed by Hydra from conf/, validated by the
same checks; ``-m`` sweeps, ``hydra.run.dir=DIR`` puts the tables beside a Monte Carlo
run's), with ``model=rigid`` (the paper's 15 states) and ``installation=paper`` (its one
μ) unless they name those groups: the command line's default ``model=honest`` is outside the
truth model. ``--samples``: ship-motion
phase samples averaged (default 16; 8 for sensitivity);
``--seed``: their draw (sway frequencies of a spectrum); ``--mode forward|reverse``: how
``sensitivity`` differentiates (default forward, ``jax.jvp``; reverse: ``jax.jacrev``).
Writes the Parquet tables of :mod:`tacmc.analysis.output` and prints a summary (angles in arcmin).
"""

from __future__ import annotations

import sys
import time

import hydra
from hydra.core.hydra_config import HydraConfig

from tacmc.cli import app as cli
from tacmc.schema import ConfigError
from tacmc.units import ARCMIN

COMMANDS = ("covariance", "budget", "observability", "sensitivity", "all", "optimise")
USAGE = ("usage: python -m tacmc.analysis "
         "{covariance|budget|observability|sensitivity|all|optimise|tuned} "
         "[--samples N] [--seed S] [--target GROUP] [--mode forward|reverse] "
         "[key=value ...]")
_ARGS: dict = {}


def _scale(q: str) -> tuple:
    return (1.0, "m/s") if q.startswith("dv") else (ARCMIN, "arcmin") if "dot" not in q \
        else (ARCMIN, "arcmin/s")


def _covariance(study, out, cell, extra, samples, seed):
    from tacmc.analysis import covariance, output

    t0 = time.perf_counter()
    res = covariance.run(study, samples, seed)
    wall = time.perf_counter() - t0
    output.write(out, "covariance", covariance.table(res), cell, wall, extra)
    print(f"tacmc.analysis: covariance, {res.n_samples} motion samples, {wall:.1f} s "
          "(with compilation); final predicted RMS and filter σ:")
    for i, q in enumerate(res.quantities):
        s, u = _scale(q)
        print(f"  {q:12s} rms {res.rms[-1, i] / s:9.4g} {u:8s} σ {res.sigma[-1, i] / s:9.4g}"
              f"  rms/σ {res.rms[-1, i] / res.sigma[-1, i]:.2f}")


def _budget(study, out, cell, extra, samples, seed):
    from tacmc.analysis import budget, output

    t0 = time.perf_counter()
    df = budget.run(study, samples, seed)
    wall = time.perf_counter() - t0
    output.write(out, "budget", df, cell, wall, extra)
    print(f"tacmc.analysis: budget, {wall:.1f} s; largest shares of the final mean-square "
          "error:")
    for q, g in df[~df.source.isin(["total"])].groupby("quantity", sort=False):
        top = g.sort_values("share", ascending=False).head(3)
        print(f"  {q:12s} " + ", ".join(f"{r.source} {r.share:.2f}" for r in top.itertuples()))


def _observability(study, out, cell, extra, samples, seed):
    from tacmc.analysis import observability, output

    t0 = time.perf_counter()
    obs, dirs = observability.run(study, n_samples=samples, seed=seed)
    wall = time.perf_counter() - t0
    output.write(out, "observability", obs, cell, wall, extra)
    output.write(out, "observability_directions", dirs, cell, wall, extra)
    print(f"tacmc.analysis: observability, {wall:.1f} s; time to halve σ (s; NaN: never):")
    print(observability.halving_times(obs).to_string(float_format=lambda v: f"{v:.0f}"))


def _sensitivity(study, out, cell, extra, samples, seed):
    from tacmc.analysis import output, sensitivity

    t0 = time.perf_counter()
    df = sensitivity.run(study, samples, seed, mode=_ARGS["mode"])
    wall = time.perf_counter() - t0
    output.write(out, "sensitivity", df, cell, wall, extra)
    print(f"tacmc.analysis: sensitivity ({_ARGS['mode']} mode), {wall:.1f} s; largest "
          "|elasticity| of the final predicted RMS:")
    r = df[(df["of"] == "rms_predicted") & df.quantity.str.match(r"^(mu|theta|phi)_")]
    for q, g in r.groupby("quantity", sort=False):
        top = g.reindex(g.elasticity.abs().sort_values(ascending=False).index).head(3)
        print(f"  {q:12s} " + ", ".join(f"{t.parameter} {t.elasticity:+.2f}"
                                       for t in top.itertuples()))


def _optimise(study, out, cell, extra, samples, seed):
    from tacmc.analysis import optimise, output

    t0 = time.perf_counter()
    df = optimise.run(study, _ARGS["target"], samples, seed)
    wall = time.perf_counter() - t0
    a = df.attrs
    output.write(out, "optimisation", df, cell, wall, {**extra, "target": a["group"]})
    s, u = _scale(a["group"] + "_x")
    print(f"tacmc.analysis: optimise, {wall:.1f} s, {len(df)} evaluations ({a['message']}); "
          f"predicted final RMS of |{a['group']}|: {a['default'] / s:.4g} {u} (as configured) "
          f"-> {a['optimum'] / s:.4g} {u}; factors:")
    print("  " + " ".join(f"--scale {k}={v:.4g}" for k, v in a["scales"].items()))


RUNNERS = {"covariance": _covariance, "budget": _budget, "observability": _observability,
           "sensitivity": _sensitivity, "optimise": _optimise}


@hydra.main(version_base=None, config_path=cli.CONF_DIR, config_name="config")
def job(cfg) -> None:
    import tacmc
    from tacmc.analysis import truth_model as tm

    try:
        tacmc.setup_process()  # a no-op after main's
        app, study = cli.to_study(cfg)
        tm.setup(study)  # the truth model's coverage, before any compute
    except ConfigError as e:
        print(f"tacmc.analysis: bad configuration: {e}", file=sys.stderr)
        sys.exit(2)
    hc = HydraConfig.get()
    swept = {}
    for o in hc.overrides.task:
        k, _, v = o.partition("=")
        swept[k.lstrip("+~")] = cli._swept_value(cfg, k.lstrip("+~"), v)
    out = hc.runtime.output_dir
    cell = cli.cell_of(app, swept)
    inputs = cli.input_digests(app)
    cmd = _ARGS["command"]
    for name in ([r for r in RUNNERS if r != "optimise"] if cmd == "all" else [cmd]):
        samples = _ARGS["samples"] or (8 if name in ("sensitivity", "optimise") else 16)
        extra = {"config_hash": cli.config_hash(app, inputs), "motion_samples": samples,
                 "motion_seed": _ARGS["seed"], "inputs": inputs}
        try:
            RUNNERS[name](study, out, cell, extra, samples, _ARGS["seed"])
        except OSError as e:
            print(f"tacmc.analysis: cannot write the tables: {e}", file=sys.stderr)
            sys.exit(3)
    print(f"tables: {out}")


def _parse(argv: list) -> list:
    """Take the command and the analysis's own flags off ``argv``; the rest is Hydra's."""
    if not argv or argv[0] not in COMMANDS:
        print(USAGE, file=sys.stderr)
        sys.exit(2)
    _ARGS.update(command=argv[0], samples=None, seed=0, target="mu", mode="forward")
    rest, it = [], iter(argv[1:])
    for a in it:
        if a == "--target":
            _ARGS["target"] = next(it, None) or ""
            if _ARGS["target"] not in ("dv", "phi", "mu", "theta", "theta_dot"):
                print(f"tacmc.analysis: --target {_ARGS['target']!r}: one of dv, phi, mu, "
                      "theta, theta_dot", file=sys.stderr)
                sys.exit(2)
        elif a == "--mode":
            _ARGS["mode"] = next(it, None) or ""
            if _ARGS["mode"] not in ("reverse", "forward"):
                print(f"tacmc.analysis: --mode {_ARGS['mode']!r}: one of forward, reverse",
                      file=sys.stderr)
                sys.exit(2)
        elif a in ("--samples", "--seed"):
            v = next(it, None)
            try:
                n = int(v)
            except (TypeError, ValueError):
                print(f"tacmc.analysis: {a} {v!r}: must be an integer", file=sys.stderr)
                sys.exit(2)
            if a == "--samples" and n < 1:
                print(f"tacmc.analysis: --samples {n}: must be >= 1", file=sys.stderr)
                sys.exit(2)
            _ARGS[a[2:]] = n
        else:
            rest.append(a)
    # the Monte Carlo sweep callback gathers realisation tables, which the analysis has not
    return rest + ["~hydra.callbacks.tacmc"]


PAPER_CASE = ("model=rigid", "installation=paper")


def with_model(overrides: list) -> list:
    """``overrides`` with the paper's case added where they name neither group:
    ``model=rigid``, since the analysis covers the paper's filter models, not the command
    line's default ``model=honest`` (its increment rate row and master-bias states are
    outside the truth model); ``installation=paper``, the paper's one μ, whose figures
    docs/analysis.md publishes (``installation=fleet`` is analysed too: μ's spread enters
    as its initial covariance)."""
    named = {o.partition("=")[0].lstrip("+~") for o in overrides}
    added = [d for d in PAPER_CASE if d.partition("=")[0] not in named]
    if added:
        print(f"tacmc.analysis: analysing with {' '.join(added)} (not the command line's "
              "default: model=honest, its increment rate row and master-bias states, is "
              "outside the truth model; installation=paper is the case docs/analysis.md "
              "publishes); name model= and installation= to choose", file=sys.stderr)
    return [*overrides, *added]


def main(argv=None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "tuned":  # the Monte Carlo (or an analysis) of a tuned filter
        from tacmc.analysis import tuned

        args, analysis = tuned.prepare(argv[1:])
        if analysis is None:
            sys.argv = [sys.argv[0], *with_model(args)]
            cli.entry()
            return
        argv = [analysis, *args]
    rest = _parse(argv)
    import tacmc

    try:
        tacmc.setup_process()  # before Hydra makes the output folder: a refusal leaves none
    except ConfigError as e:
        print(f"tacmc.analysis: bad configuration: {e}", file=sys.stderr)
        sys.exit(2)
    sys.argv = [sys.argv[0], *with_model(rest)]
    job()


if __name__ == "__main__":
    main()
