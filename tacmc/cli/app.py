"""Command line: ``python -m tacmc [key=value ...]`` and ``python -m tacmc -m`` sweeps (Hydra).

Runs one transfer-alignment study cell — the physical chain (truth → error factors →
master/slave IMUs → both INSs) and the alignment filter — for ``mc.n_realisations``
realisations, writes ``realisations.parquet``, ``timeseries.parquet`` and ``manifest.json``
into Hydra's run directory (atomically; the manifest marks the cell complete) and prints a
summary in arcmin.

Before Hydra starts, :func:`preflight` composes the configuration of every cell of the
command (each cell of a sweep, whatever the launcher) and validates it — types, unknown
keys, values, mutually inconsistent settings, the output directory — so that a bad value
stops the command with one line naming the key and what is allowed (exit status 2) before
anything is computed or written. A cell whose directory already holds complete results of
the same configuration (config hash — the resolved config and the SHA-256 of every input
file it names, :func:`config_hash` — seed, number of realisations, row counts; see
:func:`tacmc.results.complete_for`) is skipped, so re-running a killed sweep finishes it; a
skipped cell written by another package version or git revision is kept and said so in one
line (:func:`other_code_note`).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import hashlib
import json
import logging
import os
import sys
import tempfile
import typing
from dataclasses import asdict
from pathlib import Path

import hydra
from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf, open_dict

from tacmc import process
from tacmc.mc.study import resolved, validate_study
from tacmc.schema import AppConfig, ConfigError, McConfig, Study, resolve_file

log = logging.getLogger("tacmc")


ConfigStore.instance().store(name="tacmc_schema", node=AppConfig)

# One chunk of histories (error, σ, NEES of every realisation at the chunk's stored times)
# and the realisations' carried state must fit in this fraction of the machine's memory.
MEMORY_FRACTION = 0.5


# --------------------------------------------------------------------------------------
# Validation of one cell
# --------------------------------------------------------------------------------------


def _schema_fields(cls) -> dict:
    return {f.name: f for f in dataclasses.fields(cls)}


def _schema_at(path: str):
    """The dataclass type (or field type) at a dotted path of :class:`AppConfig`."""
    t = AppConfig
    for part in [p for p in path.split(".") if p]:
        if not dataclasses.is_dataclass(t):
            return None
        hints = typing.get_type_hints(t)
        if part not in hints:
            return None
        t = hints[part]
    return t


def check_keys(node, cls=AppConfig, prefix: str = "") -> None:
    """Reject keys that are not in the schema (``+key=...`` adds them past Hydra's check)."""
    names = _schema_fields(cls)
    hints = typing.get_type_hints(cls)
    for k in node.keys():
        if k not in names:
            where = prefix.rstrip(".") or "the top level"
            raise ConfigError(f"{prefix}{k}: unknown key; allowed keys of {where}: "
                              f"{sorted(names)}")
        sub = node[k]
        if dataclasses.is_dataclass(hints[k]) and isinstance(sub, DictConfig):
            check_keys(sub, hints[k], f"{prefix}{k}.")


def _states(f) -> int:
    """Number of estimated quantities of the filter config ``f``."""
    from tacmc.filters import error_model
    from tacmc.mc.study import layout_of

    return len(error_model.quantity_names(layout_of(f)))


def expected_rows(app: AppConfig) -> dict:
    """Row counts of a cell's tables: realisations × quantities, stored times × quantities."""
    q = _states(app.filter)
    t_s = int(round(app.chain.duration_s / app.filter.store_every_s))
    return {"realisations": app.mc.n_realisations * q, "timeseries": t_s * q}


def _memory_bytes() -> int | None:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):  # pragma: no cover
        return None


# bytes held per stored time and quantity until the timeseries table is written: its
# statistics, the table's numeric and config-key columns, the Parquet encoding
TABLE_BYTES = 400

# the delay lines of one realisation: master data (quaternion, velocity, rates: 16 floats per
# IMU sample), the slave's own line when the latency is estimated (9), each held about three
# times in a scan step (the carry in, the carry out, the updated buffer)
LINE_COPIES = 3


def delay_line_floats(ch, slave_line: bool) -> int:
    """Floats of the delay lines one realisation carries (:func:`tacmc.sensors.delay.capacity_for`
    of ``chain.errors.max_delay_s``, as :func:`tacmc.chain.build` sizes them), copies
    included."""
    from tacmc.sensors import delay

    h = 1.0 / ch.sensors.imu_rate_hz
    master = delay.capacity_for(ch.errors.max_delay_s, h)
    slave = delay.capacity_for(ch.errors.max_delay_s + 1.0 / ch.filter_rate_hz, h) \
        if slave_line else 4
    return LINE_COPIES * (16 * master + 9 * slave)


def _check_mc(mc: McConfig) -> None:
    n = mc.n_realisations
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise ConfigError(f"mc.n_realisations={n!r}: must be an integer >= 1")
    if not isinstance(mc.seed, int) or isinstance(mc.seed, bool) or not 0 <= mc.seed < 2**63:
        # the base key is jax.random.key(seed): a signed 64-bit integer
        raise ConfigError(f"mc.seed={mc.seed!r}: must be an integer in [0, 2**63 - 1]")


def validate_app(app: AppConfig, study: Study) -> None:
    """Cross-checks beyond :func:`tacmc.mc.engine.validate_study`: settings that would be
    silently ignored or that cannot fit."""
    _check_mc(app.mc)
    f, ch = app.filter, app.chain
    from tacmc import matching
    from tacmc.cli import plausibility

    if app.progress not in ("auto", "always", "never"):
        raise ConfigError(f"progress={app.progress!r}: must be one of ['always', 'auto', "
                          "'never']")

    if f.matching not in matching.schemes():
        # a scheme is a file in conf/matching (a typo here would label one scheme's rows
        # with another name)
        raise ConfigError(f"filter.matching={f.matching!r}: no such matching scheme; allowed: "
                          f"{matching.schemes()} (a new scheme is a file "
                          "conf/matching/<name>.yaml listing its channels)")
    t_s = round(min(f.chunk_s, ch.duration_s) / f.store_every_s)  # stored times per chunk
    nq = _states(f)
    # per realisation: the chunk's histories (×2: device and host copies), the carried
    # chain + filter state (P, Φ-sized work arrays), ~ (20 nq² + 4000) floats, and the delay
    # lines sized from chain.errors.max_delay_s (:func:`delay_line_floats`)
    line = delay_line_floats(ch, f.delay_state)
    per = (t_s * (2 * nq + 2) * 2 + 20 * nq * nq + 4000 + line) * 8
    need = app.mc.n_realisations * per
    have = _memory_bytes()
    if have and need > MEMORY_FRACTION * have and line * 8 * app.mc.n_realisations > need / 2:
        # the delay line is most of it: name the key that sized it
        width = LINE_COPIES * (16 + (9 if f.delay_state else 0)) * 8  # bytes per IMU sample
        room = MEMORY_FRACTION * have / app.mc.n_realisations - (per - line * 8)
        most_s = max(room, 0) / width / ch.sensors.imu_rate_hz
        raise ConfigError(
            f"chain.errors.max_delay_s={ch.errors.max_delay_s:g}: the delay line it sizes "
            f"(max_delay_s × chain.sensors.imu_rate_hz samples per realisation) needs about "
            f"{need / 2**30:.1f} GiB for {app.mc.n_realisations} realisations, more than "
            f"{MEMORY_FRACTION:.0%} of this machine's {have / 2**30:.1f} GiB; allowed: at "
            f"most about {most_s:.3g} s here (it need only exceed chain.errors.delay_s + 4σ "
            "jitter), or fewer mc.n_realisations")
    # the timeseries of the whole run is kept until it is written (statistics of every
    # stored time, then the table: ~TABLE_BYTES per stored time and quantity)
    times = int(round(ch.duration_s / f.store_every_s))
    table = times * nq * TABLE_BYTES
    if have and table > MEMORY_FRACTION * have:
        raise ConfigError(
            f"filter.store_every_s={f.store_every_s:g}: chain.duration_s={ch.duration_s:g} "
            f"gives {times} stored times × {nq} quantities, a timeseries table of about "
            f"{table / 2**30:.1f} GiB, more than {MEMORY_FRACTION:.0%} of this machine's "
            f"{have / 2**30:.1f} GiB; allowed: filter.store_every_s of at least "
            f"{ch.duration_s * nq * TABLE_BYTES / (MEMORY_FRACTION * have):.3g} s here, or a "
            "shorter chain.duration_s")
    if have and need > MEMORY_FRACTION * have:
        raise ConfigError(
            f"mc.n_realisations={app.mc.n_realisations}: one chunk of histories "
            f"({app.mc.n_realisations} realisations × {t_s} stored times) and the carried "
            f"state need about {need / 2**30:.1f} GiB, more than {MEMORY_FRACTION:.0%} of this "
            f"machine's {have / 2**30:.1f} GiB; allowed: at most "
            f"{int(MEMORY_FRACTION * have // per)} realisations at filter.chunk_s="
            f"{f.chunk_s:g} (shorten the chunk, or lower mc.n_realisations)")
    plausibility.check(app)  # values the models are known not to hold for (its warnings:
    # preflight)


def to_study(cfg, validated: dict | None = None) -> tuple[AppConfig, Study]:
    """Plain objects from a Hydra config, validated (ConfigError names the bad key).

    ``validated`` (optional, a dict kept across the cells of one command): the cells already
    validated, by their configuration with ``mc.seed`` set aside — the seed is checked for
    every cell (:func:`_check_mc`) and read by no other check — so a cell that differs from
    an earlier one by its seed only is not validated again."""
    if OmegaConf.get_type(cfg) is not AppConfig:
        raise _not_schema(_config_name())
    check_keys(cfg)
    app = OmegaConf.to_object(cfg)
    _check_mc(app.mc)
    # model=honest's 'auto' values, chosen from the scheme and the filter; the run's
    # manifest and tables record what was chosen
    study = resolved(Study(app.chain, app.filter))
    app = dataclasses.replace(app, filter=study.filter)
    key = None
    if validated is not None:
        key = repr(dataclasses.replace(app, mc=dataclasses.replace(app.mc, seed=0)))
        if key in validated:
            return app, study
    validate_study(study)
    validate_app(app, study)
    if key is not None:
        validated[key] = True
    return app, study


def _config_name() -> str:
    try:
        return str(HydraConfig.get().job.config_name)
    except ValueError:  # pragma: no cover - no Hydra job (the preflight checks first)
        return "config"


def _not_schema(name: str) -> ConfigError:
    return ConfigError(f"--config-name={name}: the primary config is not built on tacmc's "
                       "schema; allowed: a config whose defaults list starts with "
                       "tacmc_schema, as conf/config.yaml's does")


def _declared_files(obj, prefix: str) -> dict:
    """{dotted key: value} of the non-empty fields of the dataclass ``obj`` (and of the
    dataclasses inside it) declared :data:`tacmc.schema.INPUT_FILE`."""
    out = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if f.metadata.get("input_file") and isinstance(v, str) and v:
            out[prefix + f.name] = v
        elif dataclasses.is_dataclass(v):
            out.update(_declared_files(v, f"{prefix}{f.name}."))
    return out


def input_files(app: AppConfig) -> dict:
    """Every file the cell's configuration names — the keys declared
    :data:`tacmc.schema.INPUT_FILE` in the schema and in the selected filter's Options (today
    ``filter.options.weights`` of ``filter=nnkf``) — resolved as the code that reads it
    resolves it (:func:`tacmc.schema.resolve_file`): ``{dotted key: Path}``."""
    from tacmc import filters

    named = _declared_files(app, "")
    opts = filters.options(filters.get(app.filter.name), app.filter.options)
    named.update(_declared_files(opts, "filter.options."))
    return {k: resolve_file(v) for k, v in sorted(named.items())}


def _file_sha256(path: Path) -> str | None:
    try:
        h = hashlib.sha256()
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    except OSError:
        return None
    return h.hexdigest()


def input_digests(app: AppConfig) -> dict:
    """``{dotted key: {"path", "sha256"}}`` of :func:`input_files` (``sha256`` None for a
    file that cannot be read): what the cell's provenance records and its hash covers."""
    return {k: {"path": str(p), "sha256": _file_sha256(p)} for k, p in input_files(app).items()}


def config_hash(app: AppConfig, inputs: dict | None = None) -> str:
    """Identity of a cell: SHA-256 (16 hex digits) of the resolved config and, where the
    config names input files, of their contents (``inputs``, default
    :func:`input_digests`): a file overwritten in place (retrained weights) changes the
    identity although the config does not. A config naming no file hashes as the config
    alone."""
    inputs = input_digests(app) if inputs is None else inputs
    doc = asdict(app)
    doc.pop("progress", None)  # how a run is shown is not what it computes
    if inputs:
        doc = {"config": doc, "inputs": {k: v["sha256"] for k, v in sorted(inputs.items())}}
    config_json = json.dumps(doc, sort_keys=True, default=str)
    return hashlib.sha256(config_json.encode()).hexdigest()[:16]


# --------------------------------------------------------------------------------------
# One cell
# --------------------------------------------------------------------------------------


def cell_of(app: AppConfig, swept: dict) -> dict:
    """Config keys recorded as columns of every table row."""
    cell = {"scenario": app.scenario, "matching": app.filter.matching,
            "filter": app.filter.name, "misalignment": app.filter.misalignment,
            "lever_arm_compensation": app.filter.lever_arm_compensation,
            "rate_h": app.filter.rate_h, "model": app.filter.model,
            "tuning": app.filter.tuning, "feedback": app.filter.feedback,
            "master_type": app.chain.master.type, "slave_imu": app.chain.sensors.slave_imu}
    for k, v in swept.items():
        if k.rsplit(".", 1)[-1] in cell:  # filter.matching, filter.lever_arm_compensation, …
            continue
        cell.setdefault(k.replace(".", "__"), v)
    return cell


def _swept_value(cfg, key: str, text: str):
    """The typed value of an overridden key (float, int, bool, str); the override text for
    a config group (``mc=smoke``) or a list."""
    try:
        v = OmegaConf.select(cfg, key)
    except Exception:  # noqa: BLE001 - e.g. a group name that is no key
        v = None
    return v if isinstance(v, (bool, int, float, str)) else text


def run(app: AppConfig, study: Study, out_dir: Path, swept: dict | None = None,
        inputs: dict | None = None) -> dict:
    """Run the cell and write its tables into ``out_dir``. ``inputs``: the
    :func:`input_digests` the caller checked the cell against (default: taken now)."""

    import numpy as np

    from tacmc import report, results
    from tacmc.mc import engine

    inputs = input_digests(app) if inputs is None else inputs
    # the histories are reduced chunk by chunk inside engine.run: memory is bounded by one
    # chunk whatever the duration
    r = engine.run(study, app.mc.n_realisations, app.mc.seed, progress=app.progress,
                   histories=False)
    q = r["quantities"]
    sm = r.get("summary")
    if sm is None:  # an engine that handed over whole histories: one chunk of them
        acc = results.StreamingSummary(len(r["realisation"]), q, r["dof"],
                                       engine.converged_threshold(
                                           q, study.filter.converged_arcmin))
        acc.add(r["t_s"], r["err"], r["sigma"], r["nees"],
                np.repeat(np.asarray(r["diverged"])[:, None], len(r["t_s"]), axis=1))
        sm = acc.finish()
    r["diverged"] = sm["diverged"]
    cell = cell_of(app, swept or {})
    real_df = results.realisations_table(
        sm["final_error"], sm["final_sigma"], sm["convergence_time_s"], sm["diverged"],
        r["realisation"], app.mc.seed, q, cell)
    ts_df = results.timeseries_table(sm["t_s"], sm["stats"], q, cell, sm["nees"])
    import jax

    diverged = [int(i) for i in r["realisation"][r["diverged"]]]
    gross = gross_inconsistency(sm["nees"])
    prov = results.provenance(app.mc.n_realisations, r["wall_s"], {
        "config_hash": config_hash(app, inputs), "inputs": inputs, "seed": app.mc.seed,
        "first_chunk_s": r["first_chunk_s"], "program_reused": r.get("program_reused"),
        "diverged": len(diverged),
        "diverged_realisations": diverged[:1000],
        "nees_final_per_dof": gross,
        "jax_env": {"xla_flags": os.environ.get("XLA_FLAGS", ""),
                    "compilation_cache": jax.config.jax_compilation_cache_dir,
                    "host_devices_applied": (process.state() or {}).get("applied"),
                    "one_compilation_for_all_devices":
                        (process.state() or {}).get("one_compilation_for_all_devices"),
                    "pid": os.getpid()}})
    results.write_run(out_dir, real_df, ts_df, prov)
    table = report.comparison_table(real_df, by=None)
    keep = table["quantity"].str.match(r"^(mu|theta)_[xyz]$")
    cols = ["quantity", "unit", "rms", "median_abs", "p95_abs", "sigma_rms", "conv_median_s",
            "diverged", "n"]
    print(f"tacmc: {app.scenario}, {app.filter.matching}, {app.filter.name}, lever arm "
          f"{'compensated' if app.filter.lever_arm_compensation else 'not compensated'}: "
          f"{app.mc.n_realisations} realisations × {app.chain.duration_s:g} s in "
          f"{r['wall_s']:.1f} s; final estimation errors:")
    print(report.to_markdown(table.loc[keep, cols]))
    if diverged:
        shown = ", ".join(map(str, diverged[:20])) + (" ..." if len(diverged) > 20 else "")
        print(f"tacmc: {len(diverged)} of {app.mc.n_realisations} realisations diverged "
              f"(non-finite estimate or covariance) and are left out of the statistics: "
              f"{shown}")
    if gross is not None and gross > GROSS_NEES:
        print(f"tacmc: warning: this filter is grossly inconsistent: its mean NEES at the end "
              f"is {gross:.3g} × its {int(np.ravel(sm['nees']['dof'])[-1])} degrees of "
              f"freedom (more than {GROSS_NEES:g} ×; about 1 × when its σ is right): its σ "
              "does not describe its errors and the table above is no alignment result; "
              "check the inputs (a model taken beyond where it holds?)")
    print(f"tables: {out_dir}")
    return r


# a cell whose mean NEES ends above this many times its degrees of freedom is flagged
GROSS_NEES = 100.0


def gross_inconsistency(nees: dict) -> float | None:
    """The mean NEES at the last stored time over its degrees of freedom (None when no
    finite NEES was stored): 1 for a filter whose σ describes its errors."""
    import numpy as np

    mean = np.ravel(np.asarray(nees.get("mean", []), dtype=float))
    dof = np.ravel(np.asarray(nees.get("dof", 1), dtype=float))
    if mean.size == 0 or not np.isfinite(mean[-1]) or dof[-1] <= 0:
        return None
    return float(mean[-1] / dof[-1])


def other_code_note(run_dir: Path) -> str | None:
    """One line when the complete cell in ``run_dir`` was written by another package version
    or git revision than this code's (a revision is compared only where both are known);
    None otherwise. The cell is kept: its identity is its configuration and inputs."""
    import tacmc
    from tacmc import results

    try:
        prov = results.read_manifest(run_dir).get("provenance", {})
    except (OSError, ValueError):
        return None
    then_v, then_rev = prov.get("tacmc_version"), prov.get("git_rev")
    now_v, now_rev = tacmc.__version__, results.git_revision()
    known = {then_rev, now_rev}.isdisjoint({None, "unknown"})
    if then_v == now_v and (not known or then_rev == now_rev):
        return None
    return (f"tacmc: {run_dir}: kept, written by tacmc {then_v} at git revision {then_rev}; "
            f"this is tacmc {now_v} at {now_rev} (delete the folder to recompute it with "
            "this code)")


CONF_DIR = str(Path(__file__).resolve().parents[2] / "conf")


def _bad(msg: str):
    print(f"tacmc: bad configuration: {msg}", file=sys.stderr)
    sys.exit(2)


@hydra.main(version_base=None, config_path=CONF_DIR, config_name="config")
def main(cfg) -> None:
    import tacmc

    if process.stop_requested():  # a Ctrl-C that Hydra's code between two cells did not let through
        raise KeyboardInterrupt
    tacmc.setup_process()  # no-op where the job's callback or the entry point did it
    logging.getLogger("jax").setLevel(logging.WARNING)  # not the TPU-probe chatter
    try:
        app, study = to_study(cfg)
    except ConfigError as e:
        _bad(str(e))
    hc = HydraConfig.get()
    swept = {}
    for o in hc.overrides.task:
        k, _, v = o.partition("=")
        k = k.lstrip("+~")
        swept[k] = _swept_value(cfg, k, v)
    out_dir = Path(hc.runtime.output_dir)
    from tacmc.results.lock import CellBusy, cell_lock

    try:
        with contextlib.nullcontext() if out_dir.resolve() in _HELD else cell_lock(out_dir):
            _run_cell(app, study, out_dir, swept)
    except (CellBusy, OSError) as e:
        _cannot_write(e)


BUSY_EXIT = 4  # exit status of a run that found its cell folder held by another run


def _cannot_write(e: Exception):
    """Exit for a cell folder this run cannot have: held by another run (one line naming
    it, :data:`BUSY_EXIT`) or not writable (one line, 3)."""
    from tacmc.results.lock import CellBusy

    if isinstance(e, CellBusy):
        print(f"tacmc: {e}", file=sys.stderr)
        sys.exit(BUSY_EXIT)
    print(f"tacmc: cannot write the results: {e}", file=sys.stderr)
    sys.exit(3)


def _run_cell(app: AppConfig, study: Study, out_dir: Path, swept: dict) -> None:
    """Skip the cell in ``out_dir`` when complete for this configuration, else clean and
    compute it (the caller holds the cell's lock)."""
    from tacmc import results

    inputs = input_digests(app)
    h, seed, n = config_hash(app, inputs), app.mc.seed, app.mc.n_realisations
    if results.complete_for(out_dir, h, seed, n, expected_rows(app)):
        print(f"tacmc: {out_dir}: complete (config {h}, seed {seed}, {n} realisations), "
              "skipped")
        note = other_code_note(out_dir)
        if note:
            print(note)
        return
    gone = results.remove_partial(out_dir)
    if gone:
        print(f"tacmc: {out_dir}: removed {len(gone)} partial file(s) of an interrupted run")
    if (out_dir / results.MANIFEST_FILE).exists():
        print(f"tacmc: {out_dir}: results there are incomplete or of another configuration; "
              "recomputing")
    run(app, study, out_dir, swept, inputs)


# --------------------------------------------------------------------------------------
# Preflight: every cell of the command composed and validated before Hydra starts
# --------------------------------------------------------------------------------------


def _describe(t) -> str:
    origin = typing.get_origin(t)
    if origin in (list, tuple):
        (arg,) = typing.get_args(t)[:1] or (float,)
        return f"a list of {_describe(arg).removeprefix('a ').removeprefix('an ')}s"
    return {float: "a number", int: "an integer", bool: "true or false",
            str: "a string"}.get(t, getattr(t, "__name__", str(t)))


def _probe(key: str, t) -> str:
    """What validation allows at ``key``: the message a default config gives for a value
    of the right type but out of range (e.g. ``must be > 0``, ``must be one of [...]``)."""
    probes = {float: [-1.0, 1e9], int: [-1], str: [""]}.get(t, [])
    for value in probes:
        app = AppConfig()
        obj = app
        *path, last = key.split(".")
        try:
            for p in path:
                obj = getattr(obj, p)
            setattr(obj, last, value)
            study = Study(app.chain, app.filter)
            validate_study(study)
            validate_app(app, study)
        except ConfigError as e:
            msg = str(e)
            if msg.startswith(key + "="):
                return msg.split(": ", 1)[1]
        except (AttributeError, TypeError, ValueError):
            return ""
    return ""


def _allowed(key: str) -> str:
    base = key.split("[")[0]
    t = _schema_at(base)
    if t is None:
        return ""
    if dataclasses.is_dataclass(t):
        return f"a group of keys {sorted(_schema_fields(t))}"
    desc = _describe(t)
    extra = _probe(base, t) if "[" not in key else ""
    return f"{desc} — {extra}" if extra else desc


def _first_line(s: str) -> str:
    return next((ln.strip() for ln in str(s).splitlines() if ln.strip()), str(s))


def one_line(exc: BaseException) -> str:
    """One line naming the key and what is allowed, from a Hydra / OmegaConf error."""
    from hydra.errors import MissingConfigException, OverrideParseException

    if isinstance(exc, ConfigError):
        return str(exc)
    if isinstance(exc, MissingConfigException) and exc.missing_cfg_file:
        group, _, option = exc.missing_cfg_file.rpartition("/")
        if group:
            return (f"{group}={option}: no such option of the config group {group!r}; "
                    f"allowed: {sorted(exc.options or [])}")
        return f"--config-name={option}: no such primary config"
    if isinstance(exc, OverrideParseException):
        return f"cannot parse the override ({_first_line(exc)}); allowed: key=value"
    import re

    m = re.match(r"In '([^']+)': \w+ raised while composing config:\n(.*?)\n\s*full_key: (\S+)",
                 str(exc), re.S)
    if m:  # a config file whose content does not fit the schema
        where, what, key = m.groups()
        what = _first_line(what)
        if what.startswith("Key '") and " not in " in what:
            parent = key.rpartition(".")[0]
            t = _schema_at(parent) if parent else AppConfig
            names = sorted(_schema_fields(t)) if dataclasses.is_dataclass(t) else []
            return (f"{key}: unknown key (set in the config file {where}.yaml); allowed keys "
                    f"of {parent or 'the top level'}: {names}")
        return f"{key}: {what} (set in the config file {where}.yaml)"
    cause = exc.__cause__
    key = getattr(cause, "full_key", None)
    text = _first_line(exc)
    if text.startswith("Ambiguous value for argument"):
        arg = text.split("'")[1] if "'" in text else text
        return (f"{arg}: a comma-separated list of values is a sweep and needs -m "
                "(--multirun); a list value is written key=[a,b], a string key='a,b'")
    if key:
        from omegaconf.errors import ConfigAttributeError, ConfigKeyError, ConfigTypeError

        parent = key.rpartition(".")[0]
        if isinstance(cause, (ConfigAttributeError, ConfigKeyError)) and "not in" in str(cause):
            t = _schema_at(parent) if parent else AppConfig
            names = sorted(_schema_fields(t)) if dataclasses.is_dataclass(t) else []
            return (f"{key}: unknown key; allowed keys of {parent or 'the top level'}: "
                    f"{names}")
        if isinstance(cause, ConfigTypeError) and "deletion" in str(cause):
            return f"{key}: a key of the schema cannot be deleted; allowed: set a value"
        allowed = _allowed(key)
        what = _first_line(getattr(cause, "msg", cause))
        return f"{key}: {what}; allowed: {allowed}" if allowed else f"{key}: {what}"
    return text


def refuse_sweep_folder(setting: str, path) -> None:
    """A single run's folder must not be a sweep's: its tables would land at the sweep's top,
    where a folder with tables is a run and its cells are no longer searched (tacmc.load,
    gather, report). ConfigError in one line naming the setting and the marker found."""
    from tacmc.results.dataset import SWEEP_FILE

    p = Path(path)
    marker = next((m for m in (SWEEP_FILE, "multirun.yaml") if (p / m).is_file()), None)
    if marker is not None:
        raise ConfigError(f"{setting}={str(path)!r}: a sweep folder (it holds {marker}); a "
                          "single run there would hide the sweep's cells from tacmc.load, "
                          "gather and report; allowed: a folder of its own")


def _check_output_dir(setting: str, path: str) -> None:
    """The nearest existing ancestor of ``path`` must be a writable directory (a temp file
    is created and removed there: nothing else is written)."""
    if not str(path).strip():
        raise ConfigError(f"{setting}={path!r}: empty (the tables would land in the current "
                          "folder); allowed: a directory path")
    p = Path(path).absolute()
    anc = p

    def exists(q: Path) -> bool:
        try:
            return q.exists()
        except OSError:  # e.g. a name too long to look up
            return False

    while not exists(anc) and anc != anc.parent:
        anc = anc.parent
    reason = None
    try:
        name_max = os.pathconf(anc if anc.is_dir() else anc.parent, "PC_NAME_MAX")
    except (OSError, ValueError):  # pragma: no cover
        name_max = 255
    long = next((part for part in p.parts if len(os.fsencode(part)) > name_max), None)
    dangling = next((q for q in [p, *p.parents] if q.is_symlink() and not exists(q)), None) \
        if long is None else None
    if long is not None:
        reason = f"the name {long[:40]}... is longer than the {name_max} bytes a name may have"
    elif dangling is not None:
        reason = f"{dangling} is a symbolic link to {os.readlink(dangling)}, which does not exist"
    elif not anc.is_dir():
        reason = f"{anc} is not a directory"
    else:
        try:
            with tempfile.TemporaryFile(dir=anc):
                pass
        except OSError as e:
            reason = f"{anc} is not writable ({e.strerror})"
    if reason:
        raise ConfigError(f"{setting}={path!r}: cannot create the output directory: {reason}; "
                          "allowed: a path inside a writable directory")


def _task_config(cfg: DictConfig, in_place: bool = False) -> DictConfig:
    """``cfg`` without its Hydra node: a copy, or ``cfg`` itself with the node removed."""
    task = cfg if in_place else copy.deepcopy(cfg)
    with open_dict(task):
        del task["hydra"]
    return task


def job_output_dir(cfg: DictConfig, num: int | None = None) -> Path:
    """The directory a job of ``cfg`` (a composed config, Hydra node included) writes, as
    Hydra's ``run_job`` computes it: ``hydra.run.dir`` for a single run (``num`` None), else
    ``hydra.sweep.dir``/``hydra.sweep.subdir`` with ``hydra.job.num`` and ``hydra.job.id``
    set to ``num`` (in ``cfg``, whose Hydra node is then read-only) as the basic launcher
    sets them; absolute, symlinks resolved."""
    if num is not None:
        with open_dict(cfg):
            cfg.hydra.job.num = num
            cfg.hydra.job.id = num
    hc = HydraConfig.instance()
    orig = hc.cfg
    # what ${hydra:...} in a directory reads (set_config would deep-copy the config first: a
    # tenth of a second per cell; the resolver only reads it)
    hc.cfg = cfg
    try:
        if num is None:
            where = str(cfg.hydra.run.dir)
        else:
            where = os.path.join(str(cfg.hydra.sweep.dir), str(cfg.hydra.sweep.subdir))
    finally:
        hc.cfg = orig
    return Path(os.path.abspath(where)).resolve()


def _where(i: int, ov: list) -> str:
    return f"#{i} ({' '.join(ov)})" if ov else f"#{i}"


def check_cell_dirs(master: DictConfig, cells: list, dirs: list) -> None:
    """Every cell of a sweep must write a folder of its own: no two cells the same folder or
    one inside the other (the later one overwrites or hides the earlier), none the sweep
    folder or above it (the sweep's dataset would land inside a cell), none the sweep's
    dataset folder. ``cells``: ``[(overrides, cfg)]``; ``dirs``: their :func:`job_output_dir`.
    Raises ConfigError naming the two cells and the folder."""
    from tacmc.results.dataset import DATASET_DIR

    raw = OmegaConf.to_container(master.hydra.sweep, resolve=False).get("subdir")
    key = f"hydra.sweep.subdir={raw!r}"
    allowed = ("allowed: a subdir that differs between the cells and names a folder below "
               "hydra.sweep.dir, e.g. ${hydra.job.num} (the default) or "
               "${hydra.job.override_dirname}")
    sweep = Path(os.path.abspath(str(master.hydra.sweep.dir))).resolve()
    data = sweep / DATASET_DIR
    owner: dict = {}
    for i, d in enumerate(dirs):
        if d == sweep or d in sweep.parents:
            raise ConfigError(f"{key}: sweep cell {_where(i, cells[i][0])} would write into {d}, "
                              f"which holds the sweep folder {sweep} and its dataset; {allowed}")
        if d == data or data in d.parents:
            raise ConfigError(f"{key}: sweep cell {_where(i, cells[i][0])} would write into the "
                              f"sweep's dataset folder {data}; {allowed}")
        if d in owner:
            j = owner[d]
            raise ConfigError(f"{key}: sweep cells {_where(j, cells[j][0])} and "
                              f"{_where(i, cells[i][0])} would both write {d}; {allowed}")
        owner[d] = i
    for i, d in enumerate(dirs):
        j = next((owner[p] for p in d.parents if p in owner), None)
        if j is not None:
            raise ConfigError(f"{key}: sweep cell {_where(i, cells[i][0])} would write {d}, "
                              f"inside the folder {dirs[j]} of sweep cell "
                              f"{_where(j, cells[j][0])}; {allowed}")


# The cell directories the preflight computed for the command this process runs, for the
# sweep callback (tacmc.cli.sweep) to take instead of composing every cell once more.
_PLANNED: dict = {}
# the run directory of a single run, as the preflight resolved it, where it is fixed (no
# ${now:}): the command line holds its lock before Hydra writes its records there
_RUN_DIR: list = []
_HELD: set = set()  # the run folders whose lock this process's entry point holds


def overrides_of(master: DictConfig, which: str = "task") -> list:
    """The command line's ``task`` (or ``hydra``) overrides as typed (interpolations kept)."""
    return [str(o) for o in OmegaConf.to_container(master.hydra.overrides[which],
                                                   resolve=False)]


def _plan_key(master: DictConfig) -> tuple:
    return (tuple(overrides_of(master)), tuple(overrides_of(master, "hydra")),
            str(OmegaConf.to_container(master.hydra.sweep, resolve=False).get("subdir")))


def _remember(master: DictConfig, dirs: list) -> None:
    sweep = Path(os.path.abspath(str(master.hydra.sweep.dir))).resolve()
    _PLANNED.clear()
    _PLANNED[_plan_key(master)] = [d.relative_to(sweep) if sweep in d.parents else d
                                   for d in dirs]


def planned_cell_dirs(master: DictConfig) -> list | None:
    """The run directories the preflight of this process computed for the multirun
    ``master`` (re-anchored at its ``hydra.sweep.dir``, which may hold a later ``${now:}``),
    or None when it computed none for this command."""
    rel = _PLANNED.get(_plan_key(master))
    if rel is None:
        return None
    sweep = Path(os.path.abspath(str(master.hydra.sweep.dir))).resolve()
    return [d if d.is_absolute() else sweep / d for d in rel]


def _is_group(loader, override) -> bool:
    """Whether the override selects a config group (Hydra's own test in its defaults list)."""
    return (not isinstance(override.value(), dict)
            and loader.repository.group_exists(override.key_or_group))


class _Composer:
    """Every cell of a sweep, composed as :meth:`ConfigLoader.load_sweep_config` composes it,
    but the defaults list and the merge of the config files done once per distinct choice of
    config groups: a cell is a copy of its groups' composition with its value overrides
    applied the way Hydra applies them (after the groups, in command-line order), its
    ``hydra.overrides.task`` and ``hydra.job.override_dirname`` set as Hydra sets them. A cell
    that overrides a Hydra key, or whose group choice Hydra would treat otherwise, is composed
    by Hydra itself."""

    def __init__(self, loader, parser, master: DictConfig) -> None:
        self.loader, self.parser, self.master = loader, parser, master
        self.base: dict = {}

    def cell(self, overrides: list) -> DictConfig:
        from hydra._internal.config_loader_impl import ConfigLoaderImpl, get_overrides_dirname

        parsed = self.parser.parse_overrides(overrides)
        if any(o.is_hydra_override() or o.is_sweep_override() for o in parsed):
            return self.loader.load_sweep_config(self.master, list(overrides))
        groups = [o for o in parsed if _is_group(self.loader, o)]
        values = [o for o in parsed if not _is_group(self.loader, o)]
        key = tuple(o.input_line for o in groups)
        if key not in self.base:
            self.base[key] = self.loader.load_sweep_config(self.master, list(key))
        cfg = copy.deepcopy(self.base[key])
        ConfigLoaderImpl._apply_overrides_to_config(values, cfg)
        job = cfg.hydra.job
        with open_dict(cfg.hydra):
            cfg.hydra.overrides.task = [o.input_line for o in parsed]
            job.override_dirname = get_overrides_dirname(
                overrides=parsed, kv_sep=job.config.override_dirname.kv_sep,
                item_sep=job.config.override_dirname.item_sep,
                exclude_keys=job.config.override_dirname.exclude_keys)
        return cfg


def sweep_cells(loader, parser, master: DictConfig) -> list:
    """``[(overrides, cfg)]`` of every cell of the multirun ``master`` (its sweeper params
    and task overrides split as the basic sweeper splits them, in job order; each composed
    by :class:`_Composer`); ConfigError naming the cell whose composition fails."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper

    params = [f"{k}={v}" for k, v in (master.hydra.sweeper.get("params") or {}).items()]
    params += overrides_of(master)
    try:
        parsed = parser.parse_overrides(params)
        (batch,) = BasicSweeper.split_arguments(parsed, None)
    except Exception as e:  # noqa: BLE001
        raise ConfigError(one_line(e)) from None
    composer = _Composer(loader, parser, master)
    cells = []
    for i, ov in enumerate(batch):
        try:
            cells.append((list(ov), composer.cell(list(ov))))
        except Exception as e:  # noqa: BLE001
            raise ConfigError(f"{one_line(e)} (sweep cell #{i}: {' '.join(ov)})") from None
    return cells


def _search_path(args):
    """The config search path Hydra builds for ``python -m tacmc`` with these arguments: the
    package's ``conf`` (or ``--config-path``, as Hydra resolves it for :func:`main`), with
    ``--config-dir`` in front. ConfigError for a folder that is not there."""
    from hydra._internal.utils import create_automatic_config_search_path
    from hydra.core.config_search_path import SearchPathQuery

    primary = args.config_path or CONF_DIR
    if args.config_path and os.path.isabs(args.config_path) and not os.path.isdir(primary):
        raise ConfigError(f"--config-path={args.config_path}: no such directory; allowed: the "
                          "folder that holds the primary config")
    path = create_automatic_config_search_path(None, main.__module__, primary)
    if args.config_dir is not None:
        extra = os.path.abspath(args.config_dir)
        if not os.path.isdir(extra):
            raise ConfigError(f"--config-dir={args.config_dir}: no such directory; allowed: a "
                              "folder of config files (conf/-like groups)")
        path.prepend(provider="command-line", path=f"file://{extra}",
                     anchor=SearchPathQuery(provider="schema"))
    return path


def _yaml_problem(exc: BaseException) -> str | None:
    """One line naming the config file and the place where a YAML file does not parse."""
    import yaml

    e = exc
    while e is not None and not isinstance(e, yaml.YAMLError):
        e = e.__cause__ or e.__context__
    if e is None:
        return None
    mark = getattr(e, "problem_mark", None) or getattr(e, "context_mark", None)
    where = f"{mark.name}, line {mark.line + 1}, column {mark.column + 1}" if mark else "?"
    what = getattr(e, "problem", None) or _first_line(e)
    return f"{where}: not a YAML config ({what}); allowed: a YAML mapping of keys"


def preflight(argv: list, warn=None) -> int:
    """Compose and validate every cell that ``argv`` (the command line after ``python -m
    tacmc``) will run — with the config search path of the command (``--config-dir``,
    ``--config-path``, ``--config-name``) — and check the output directories (writable; in a
    sweep, a folder of its own for every cell: :func:`check_cell_dirs`). Raises ConfigError
    (one line) on the first problem; returns the number of cells checked, 0 when Hydra handles
    the command itself (``--help``, ``--cfg``, ``--info``, shell completion).

    Values the models barely hold for (:func:`tacmc.cli.plausibility.check`) are passed to
    ``warn`` (default: printed on stderr), each once with the cells it concerns."""
    from hydra import version
    from hydra._internal.hydra import Hydra
    from hydra._internal.utils import detect_task_name, get_args_parser
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.core.utils import setup_globals
    from hydra.types import RunMode

    from tacmc.cli import plausibility

    try:
        args = get_args_parser().parse_args(argv)
    except SystemExit:  # argparse's own error: let Hydra print it
        return 0
    if (args.help or args.hydra_help or args.info or args.shell_completion
            or args.experimental_rerun):
        return 0
    # --cfg prints the configuration the run would take: validated as the run's, so that it
    # never shows one the run would refuse; no output folder is made or checked
    printing = bool(args.cfg)
    mode = RunMode.MULTIRUN if args.multirun else RunMode.RUN
    GlobalHydra.instance().clear()
    try:
        # as hydra.main sets them up for main(): version base, job name, search path
        version.setbase(None)
        Hydra.create_main_hydra2(task_name=detect_task_name(None, main.__module__),
                                 config_search_path=_search_path(args))
        setup_globals()
        loader = GlobalHydra.instance().config_loader()
        parser = OverridesParser.create(config_loader=loader)
        for arg in args.overrides:
            try:
                parser.parse_overrides([arg])
            except Exception as e:  # noqa: BLE001 - name the override that does not parse
                raise ConfigError(f"{arg}: {one_line(e)}") from None
        try:
            master = loader.load_configuration(args.config_name or "config", args.overrides,
                                               mode)
        except Exception as e:  # noqa: BLE001 - Hydra / OmegaConf composition errors
            msg = _yaml_problem(e) or one_line(e)
            if "must be a DictConfig" in msg:
                msg = (f"--config-name={args.config_name or 'config'}: the primary config is "
                       "not a mapping of keys; allowed: a YAML mapping (as conf/config.yaml)")
            raise ConfigError(msg) from None
        if OmegaConf.get_type(master) is not AppConfig:
            raise _not_schema(args.config_name or "config")
        if mode == RunMode.RUN:
            _RUN_DIR.clear()
            if not printing:
                _check_output_dir("hydra.run.dir", str(master.hydra.run.dir))
                refuse_sweep_folder("hydra.run.dir", str(master.hydra.run.dir))
                raw = str(OmegaConf.to_container(master.hydra.run, resolve=False)["dir"])
                if "${now:" not in raw:
                    _RUN_DIR.append(Path(os.path.abspath(str(master.hydra.run.dir))))
            cells = [([], master)]
        else:
            if not printing:
                _check_output_dir("hydra.sweep.dir", str(master.hydra.sweep.dir))
            try:
                cells = sweep_cells(loader, parser, master)
            except ConfigError as e:
                raise ConfigError(_yaml_problem(e.__context__) or str(e)) from None
            if not cells:
                swept = " ".join(o for o in overrides_of(master) if "range(" in o or "," in o)
                raise ConfigError(f"-m {swept or ''}: the sweep has no cells (an empty range or "
                                  "choice); allowed: at least one value for every swept key")
        validated: dict = {}
        warnings: dict = {}  # message -> the cells it concerns
        dirs, dir_error = [], None
        same: dict = {}  # a cell's whole configuration -> the first cell that has it
        for i, (ov, cfg) in enumerate(cells):
            if mode == RunMode.MULTIRUN and dir_error is None:
                try:
                    dirs.append(job_output_dir(cfg, i))
                except Exception as e:  # noqa: BLE001 - an interpolation that does not resolve
                    dir_error = ConfigError(f"hydra.sweep.subdir: {one_line(e)}")
            try:
                # each cell's config is its own copy, used no further: no copy of it here
                app, _ = to_study(_task_config(cfg, in_place=True), validated)
                for w in plausibility.check(app):
                    warnings.setdefault(w, []).append(i)
            except ConfigError as e:
                where = f" (sweep cell #{i}: {' '.join(ov)})" if ov else ""
                raise ConfigError(f"{e}{where}") from None
            except Exception as e:  # noqa: BLE001 - e.g. a missing mandatory value
                raise ConfigError(one_line(e)) from None
            if mode == RunMode.MULTIRUN:
                whole = json.dumps(asdict(app), sort_keys=True, default=str)
                if whole in same:
                    j = same[whole]
                    raise ConfigError(
                        f"sweep cells {_where(j, cells[j][0])} and {_where(i, ov)} are the "
                        "same study (the same configuration): a sweep computes each cell "
                        "once; allowed: values that differ between the cells")
                same[whole] = i
        if mode == RunMode.MULTIRUN and not printing:
            if dir_error is not None:
                raise dir_error
            check_cell_dirs(master, cells, dirs)
            _remember(master, dirs)
    finally:
        GlobalHydra.instance().clear()
    for w, where in warnings.items():
        if mode == RunMode.MULTIRUN and len(cells) > 1:
            shown = ", ".join(f"#{i}" for i in where[:10]) + (" ..." if len(where) > 10 else "")
            w = f"{w} (sweep cell{'s' if len(where) > 1 else ''} {shown})"
        if warn is None:
            print(f"tacmc: warning: {w}", file=sys.stderr)
        else:
            warn(w)
    return len(cells)


def _interrupt(signum, frame):
    """SIGINT: remember it (:func:`tacmc.process.request_stop`), then raise
    KeyboardInterrupt as Python's own handler does. A Ctrl-C that lands in Hydra's code
    between two cells can be turned into another error (a config-composition error) or lost
    there, and one that lands in a garbage-collection callback or a finaliser is dropped by
    Python: the request makes the engine stop before its next chunk, the next cell stop, and
    the command end as interrupted all the same."""
    process.request_stop()
    raise KeyboardInterrupt


def _unraisable(hook_args):
    """``sys.unraisablehook`` of the command: a Ctrl-C raised where Python cannot raise it
    (a garbage-collection callback, a finaliser) is dropped silently — the engine stops at
    its next chunk instead (:func:`_interrupt`); anything else is reported as usual."""
    if process.stop_requested() and issubclass(hook_args.exc_type,
                                               (KeyboardInterrupt, Terminated)):
        return
    sys.__unraisablehook__(hook_args)


class Terminated(BaseException):
    """A termination signal (name, exit status 128 + its number), raised in the main thread
    so the cell's atomic writes unwind like on Ctrl-C. A BaseException: Hydra lets it by."""


_TERMINATED: list = []  # the (name, exit status) of each termination signal received


def _terminated(signum, frame):
    """SIGTERM (kill, scancel, a job's time limit), SIGHUP: remember it and ask the engine to
    stop (:func:`tacmc.process.request_stop`), then raise :class:`Terminated`. One that lands
    in a garbage-collection callback is dropped by Python, as a Ctrl-C can be
    (:func:`_interrupt`): the engine then stops before its next chunk, and the command ends
    as terminated all the same (it once finished the sweep and exited 0)."""
    import signal

    t = Terminated(signal.Signals(signum).name, 128 + signum)
    _TERMINATED.append(t.args)
    process.request_stop()
    raise t


def _stopped_by(name: str, status: int):
    print(f"tacmc: stopped by {name}: complete cells are kept (each with its manifest.json); "
          "the cell that was running wrote no partial table; run the same command again to "
          "finish", file=sys.stderr)
    sys.exit(status)


def failure_line(exc: BaseException) -> str:
    """One line for an error that stopped the command after the preflight: a sweep job that
    ended without a result (cancelled, killed, timed out, failed) names the job, its state
    and its log, and says how to finish the sweep; anything else names the error."""
    import re

    text = str(exc)
    if type(exc).__name__ in ("UncompletedJobError", "FailedJobError"):
        m = re.search(r"Job (\S+) \(task: \d+\) with path (\S+)", text)
        state = re.search(r"\(state: ([^)]*)\)", text)
        job = m.group(1) if m else "?"
        log = (str(Path(m.group(2)).parent) + "/") if m else "the sweep's .submitit folder"
        how = f"state {state.group(1)}" if state else _first_line(text)[:200]
        return (f"tacmc: sweep job {job} ended without a result ({how}; its logs: {log}); "
                "complete cells are kept (each with its manifest.json), no partial table "
                "counts: run the same command again to finish the sweep")
    return (f"tacmc: stopped by {type(exc).__name__}: {_first_line(text)[:300]} (complete "
            "cells are kept; HYDRA_FULL_ERROR=1 shows the traceback)")


HELP = """\
usage: python -m tacmc [KEY=VALUE ...]             one study cell
       python -m tacmc -m KEY=A,B [KEY=C,D ...]    a sweep: every combination, one cell each

Monte Carlo of shipboard INS transfer alignment: the ship's sway and flexure, the master's
and the slave's IMUs with every error factor, both strapdowns, the matching scheme and the
alignment filter, for many realisations at once. Without overrides it runs the default
study (the paper's moored case over a fleet of installations, velocity + angular-rate
matching, the Kalman filter, 256 realisations x 600 s) and prints the final errors of mu
and theta in arcmin.

Overrides are Hydra's KEY=VALUE (groups: scenario, sensors, master, installation, filter,
matching, model, tuning, mc), e.g.
  python -m tacmc installation=paper mc.n_realisations=1000
  python -m tacmc -m filter=kf,ukf matching=vel_rate,vel_att
Every key, with units and defaults: docs/guide.md ("Configuration reference").

Results: one cell's tables (realisations.parquet, timeseries.parquet, manifest.json) in
hydra.run.dir (default outputs/DATE/TIME); a sweep's cells below hydra.sweep.dir (default
multirun/DATE/TIME), gathered into SWEEP_DIR/dataset. A complete cell is not computed
again; an interrupted one is.

The other commands:
  python -m tacmc.report DIR [DIR ...] [--out OUT]   report.md and report.html over results
  python -m tacmc.gather SWEEP_DIR [--out DIR]       one dataset of a sweep's cells
  python -m tacmc.analysis covariance|budget|observability|sensitivity|optimise [KEY=VALUE ...]
  python -m tacmc.cli.train_nnkf [--out FILE.npz] [KEY=VALUE ...]   the NN-aided KF's weights

Exit status: 0 done (or every cell already complete); 1 a failure (said in one line);
2 a bad configuration or environment variable (nothing computed, nothing written); 3 the
results cannot be written; 4 the cell folder is held by another run; 130 interrupted
(Ctrl-C); 128 + N stopped by signal N (SIGTERM: 143). Complete cells are always kept.

Hydra's own options: --hydra-help; the composed configuration: --cfg job.
"""


def entry(argv: list | None = None) -> None:
    """``python -m tacmc``: preflight, then Hydra (``--help``/``-h``: tacmc's own page)."""
    args = sys.argv[1:] if argv is None else list(argv)
    if "--help" in args or "-h" in args:
        print(HELP, end="")
        sys.exit(0)
    logging.getLogger("jax").setLevel(logging.WARNING)
    import tacmc

    try:
        tacmc.setup_process()  # before JAX starts: the host's devices, the compilation cache
        from tacmc.mc import batch, watchdog  # noqa: F401  (TACMC_BLOCK, TACMC_STALL_S checked first)

        watchdog.stall_seconds()

        preflight(sys.argv[1:] if argv is None else list(argv))
    except ConfigError as e:
        _bad(str(e))
    if argv is None:
        # Hydra prints an error that escapes the app (a failed or cancelled launcher job, a
        # bug) as a traceback unless HYDRA_FULL_ERROR is set, when it raises it instead: set,
        # tacmc says it in one line here — unless the user asked for the traceback
        full = os.environ.get("HYDRA_FULL_ERROR", "").strip() not in ("", "0")
        os.environ["HYDRA_FULL_ERROR"] = "1"
        import signal

        for sig in (signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, _terminated)
        signal.signal(signal.SIGINT, _interrupt)
        sys.unraisablehook = _unraisable
        interrupted = ("tacmc: interrupted: complete cells are kept (each with its "
                       "manifest.json); the cell that was running wrote no partial table; run "
                       "the same command again to finish")
        from tacmc.results.lock import CellBusy, cell_lock

        held = contextlib.ExitStack()
        if _RUN_DIR:  # a fixed run folder: its lock before Hydra writes anything there
            try:
                held.enter_context(cell_lock(_RUN_DIR[0]))
                _HELD.add(_RUN_DIR[0].resolve())
            except (CellBusy, OSError) as e:
                _cannot_write(e)
        try:
            with held:
                main()
            if _TERMINATED:
                _stopped_by(*_TERMINATED[0])
            if process.stop_requested():
                print(interrupted, file=sys.stderr)
                sys.exit(130)
        except Terminated as t:
            _stopped_by(*t.args)
        except Exception as e:  # noqa: BLE001
            if _TERMINATED:  # a termination, dropped, then the engine's stop at its chunk
                _stopped_by(*_TERMINATED[0])
            if process.stop_requested():  # the Ctrl-C, wrapped by the code it landed in
                print(interrupted, file=sys.stderr)
                sys.exit(130)
            if full:
                raise
            print(failure_line(e), file=sys.stderr)
            sys.exit(1)
        except KeyboardInterrupt:
            if _TERMINATED:
                _stopped_by(*_TERMINATED[0])
            print(interrupted, file=sys.stderr)
            sys.exit(130)
