"""The command line end to end: bad configurations that stop before any compute and leave
nothing behind, and results independent of the device count. Sweeps (launchers, resume,
the dataset) are in test_sweep.py."""

import os
import subprocess
import sys

import pytest


def _tacmc(*args, cwd):
    return subprocess.run([sys.executable, "-m", "tacmc", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=600)


def test_bad_values_fail_at_once_naming_the_key_and_write_nothing(tmp_path):
    """Real command lines (the full table of bad inputs is test_bad_inputs.py): exit 2, one
    stderr line, and not even Hydra's run directory is created."""
    for arg, key in [("chain.filter_rate_hz=30", "chain.filter_rate_hz"),
                     ("chain.duration_s=abc", "chain.duration_s"),
                     ("matching=vel_rate master=platform", "filter.matching"),
                     ("-m chain.duration_s=2,-5", "chain.duration_s"),
                     ("-m mc.seed=1,2,3 hydra.sweep.subdir=cell chain.duration_s=2 "
                      "filter.chunk_s=1 mc.n_realisations=2", "hydra.sweep.subdir")]:
        run_dir = tmp_path / key
        where = "sweep" if arg.startswith("-m") else "run"
        p = _tacmc(*arg.split(), f"hydra.{where}.dir={run_dir}", cwd=tmp_path)
        assert p.returncode == 2, p.stderr[-1500:]
        lines = p.stderr.splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"tacmc: bad configuration: {key}"), lines
        assert not run_dir.exists()
    assert sorted(os.listdir(tmp_path)) == []


def test_unknown_key_is_rejected(tmp_path):
    p = _tacmc("chain.duratoin_s=3", f"hydra.run.dir={tmp_path / 'x'}", cwd=tmp_path)
    assert p.returncode == 2 and "chain.duratoin_s: unknown key" in p.stderr


TINY = ["chain.duration_s=2", "filter.chunk_s=1", "mc.n_realisations=2"]


def _retrain(src, dst, scale: float) -> None:
    """A weights file as a retraining leaves it: same path, same identity, other numbers."""
    import numpy as np

    with np.load(src, allow_pickle=False) as d:
        data = {k: d[k] for k in d.files}
    data["w0"] = data["w0"] * scale
    with open(dst, "wb") as f:
        np.savez(f, **data)


def test_a_cell_is_recomputed_when_its_weights_file_changes_and_kept_across_code_revisions(
        tmp_path):
    """The identity of a cell covers the files it reads: the same command after the NN
    weights file was overwritten recomputes (new numbers, the new file's SHA-256 in the
    provenance). A complete cell written by other code is kept, and said so in one line."""
    import hashlib
    import json
    from pathlib import Path

    import pandas as pd

    from tacmc import results

    weights, run = tmp_path / "w.npz", tmp_path / "run"
    shipped = Path(__file__).resolve().parents[2] / "nnkf_weights" / "vel_rate.npz"
    _retrain(shipped, weights, 1.0)
    args = ["filter=nnkf", "model=rigid", "installation=paper",
            f"filter.options.weights={weights}", *TINY,
            f"hydra.run.dir={run}"]

    def final_errors():
        real = pd.read_parquet(run / results.REALISATIONS_FILE)
        return real.sort_values(["realisation", "quantity"])["final_error"].to_numpy()

    def sha(path):
        return hashlib.sha256(path.read_bytes()).hexdigest()

    p = _tacmc(*args, cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    first = final_errors()
    m = results.read_manifest(run)
    assert m["provenance"]["inputs"]["filter.options.weights"]["sha256"] == sha(weights)
    # written by other code: kept as it is, one line says so
    m["provenance"]["git_rev"], m["provenance"]["tacmc_version"] = "0" * 40, "0.0.1"
    (run / results.MANIFEST_FILE).write_text(json.dumps(m))
    kept = {f: (run / f).stat().st_mtime_ns for f in (results.REALISATIONS_FILE,
                                                      results.TIMESERIES_FILE)}
    p = _tacmc(*args, cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "complete" in p.stdout and "skipped" in p.stdout
    lines = [ln for ln in p.stdout.splitlines() if "0.0.1" in ln]
    assert len(lines) == 1 and "0" * 40 in lines[0] and "kept" in lines[0], p.stdout
    assert {f: (run / f).stat().st_mtime_ns for f in kept} == kept
    # retrained weights at the same path: recomputed with them
    _retrain(shipped, weights, 1.5)
    p = _tacmc(*args, cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "skipped" not in p.stdout, p.stdout
    assert not (first == final_errors()).all()
    m = results.read_manifest(run)
    assert m["provenance"]["inputs"]["filter.options.weights"]["sha256"] == sha(weights)
    assert m["provenance"]["git_rev"] == results.git_revision()


SHARD_SCRIPT = """
import os, sys, numpy as np, tacmc, jax
from tacmc.mc import engine
tacmc.setup_process()
assert jax.device_count() == int(os.environ["TACMC_HOST_DEVICES"])
s = engine.Study(); s.chain.duration_s = 2.0; s.filter.chunk_s = 1.0
r = engine.run(s, 20, progress=False)
assert r["devices"] == jax.device_count()
np.save(sys.argv[1], np.concatenate([r["err"].ravel(), r["sigma"].ravel(), r["nees"].ravel()]))
"""


def test_results_do_not_depend_on_device_count(tmp_path):
    """The same study on 1 and on 2 host devices: bit-identical tables."""
    import numpy as np

    out = {}
    for n in (1, 2):
        f = tmp_path / f"d{n}.npy"
        env = {**os.environ, "TACMC_HOST_DEVICES": str(n)}
        p = subprocess.run([sys.executable, "-c", SHARD_SCRIPT, str(f)], env=env,
                           capture_output=True, text=True, timeout=600)
        assert p.returncode == 0, p.stderr[-2000:]
        out[n] = np.load(f)
    assert np.array_equal(out[1], out[2])


def test_diverged_realisation_is_flagged_counted_excluded_and_listed(tmp_path, monkeypatch,
                                                                     capsys):
    """A realisation whose filter blew up (NaN estimate) does not poison the statistics: the
    cell completes, the row is flagged, the ensemble counts only the others, the provenance
    counts it, and both the CLI summary and the report list it."""
    import numpy as np
    import pandas as pd
    from omegaconf import OmegaConf

    from tacmc import report, results
    from tacmc.cli import app as cli
    from tacmc.mc import engine

    app_cfg = OmegaConf.structured(cli.AppConfig)
    app_cfg.chain.duration_s, app_cfg.filter.chunk_s, app_cfg.mc.n_realisations = 3.0, 3.0, 4
    app, study = cli.to_study(app_cfg)
    q = [f"{g}_{a}" for g in ("dv", "phi", "mu", "theta", "theta_dot") for a in "xyz"]
    rng = np.random.default_rng(0)
    err = rng.normal(scale=1e-4, size=(4, 3, len(q)))
    err[2, 1:] = np.nan  # realisation 2 diverges after the first stored time
    fake = {"t_s": np.array([1.0, 2.0, 3.0]), "err": err, "sigma": np.full_like(err, 1e-4),
            "nees": np.where(np.isnan(err[..., 0]), np.nan, 15.0),
            "diverged": np.array([False, False, True, False]), "realisation": np.arange(4),
            "quantities": q, "dof": len(q), "wall_s": 0.1, "first_chunk_s": 0.05}
    monkeypatch.setattr(engine, "run", lambda *a, **k: fake)
    cli.run(app, study, tmp_path / "cell")
    out = capsys.readouterr().out
    assert "1 of 4 realisations diverged" in out and "statistics: 2" in out
    real, ts, prov = results.read_run(tmp_path / "cell")
    assert prov["diverged"] == 1 and prov["diverged_realisations"] == [2]
    assert set(real.loc[real["diverged"], "realisation"]) == {2}
    assert (ts["n_valid"] == 3).all() and np.isfinite(ts[["mean", "rms", "q95"]]).all().all()
    assert np.isfinite(ts["nees_mean"]).all()
    want = np.sqrt(np.mean(err[[0, 1, 3], -1, q.index("mu_x")] ** 2))
    got = ts[(ts["quantity"] == "mu_x") & (ts["t_s"] == 3.0)]["rms"].iloc[0]
    assert got == pytest.approx(want, rel=1e-12)
    table = report.comparison_table(real, by=None)
    assert (table["diverged"] == 1).all() and (table["n"] == 4).all()
    md = report.write_report(tmp_path / "cell", tmp_path / "rep").read_text()
    assert "1 of 4 realisations diverged" in md
    div = report.diverged_table(real)
    assert div["realisations"].tolist() == ["2"] and isinstance(div, pd.DataFrame)


def test_summary_prints_never_for_a_convergence_that_did_not_happen(tmp_path, monkeypatch,
                                                                     capsys):
    """The cell's printed table says ``never`` where no realisation converged (the median
    convergence time is +inf inside), not ``inf``; a converged axis prints its time."""
    import numpy as np
    from omegaconf import OmegaConf

    from tacmc.cli import app as cli
    from tacmc.mc import engine
    from tacmc.units import ARCMIN

    app_cfg = OmegaConf.structured(cli.AppConfig)
    app_cfg.chain.duration_s, app_cfg.filter.chunk_s, app_cfg.mc.n_realisations = 3.0, 3.0, 4
    app, study = cli.to_study(app_cfg)
    q = [f"{g}_{a}" for g in ("dv", "phi", "mu", "theta", "theta_dot") for a in "xyz"]
    err = np.full((4, 3, len(q)), 30 * ARCMIN)  # far above the 1′ convergence threshold
    err[:, :, q.index("theta_z")] = 0.1 * ARCMIN  # below it from the first stored time
    fake = {"t_s": np.array([1.0, 2.0, 3.0]), "err": err, "sigma": np.full_like(err, 1e-4),
            "nees": np.full((4, 3), 15.0), "diverged": np.zeros(4, dtype=bool),
            "realisation": np.arange(4), "quantities": q, "dof": len(q), "wall_s": 0.1,
            "first_chunk_s": 0.05}
    monkeypatch.setattr(engine, "run", lambda *a, **k: fake)
    cli.run(app, study, tmp_path / "cell")
    rows = {ln.split(" | ")[0].lstrip("| "): ln.split(" | ")
            for ln in capsys.readouterr().out.splitlines() if ln.startswith("| ")}
    col = rows["quantity"].index("conv_median_s")
    assert [rows[f"mu_{a}"][col] for a in "xyz"] == ["never"] * 3
    assert rows["theta_z"][col] == "1"
    assert not any("inf" in cell for r in rows.values() for cell in r)


@pytest.mark.parametrize("name,value,module", [
    ("TACMC_HOST_DEVICES", "abc", "tacmc"), ("TACMC_HOST_DEVICES", "100000", "tacmc"),
    ("TACMC_BLOCK", "0", "tacmc"), ("TACMC_BLOCK", "sixteen", "tacmc"),
    # a backend this machine lacks (this CPU-only test machine: no CUDA plugin)
    ("JAX_PLATFORMS", "cuda", "tacmc"), ("JAX_PLATFORMS", "cuda", "tacmc.analysis"),
    ("JAX_PLATFORMS", "cuda", "tacmc.cli.train_nnkf")])
def test_a_bad_environment_variable_stops_with_one_line(tmp_path, name, value, module):
    if name == "JAX_PLATFORMS":
        import importlib.util
        if any(importlib.util.find_spec(m) for m in ("jax_cuda12_plugin",
                                                      "jax_cuda13_plugin")):
            pytest.skip("a CUDA plugin is installed here")
    env = {**os.environ, name: value}
    args = ["mc=smoke", f"hydra.run.dir={tmp_path / 'run'}"] \
        if module != "tacmc.cli.train_nnkf" else ["--out", str(tmp_path / "run" / "w.npz")]
    if module == "tacmc.analysis":
        args = ["covariance", *args]
    p = subprocess.run([sys.executable, "-m", module, *args], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 2, p.stderr[-2000:]
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and f"environment variable {name}={value!r}" in lines[0], lines
    assert "Traceback" not in p.stderr and not (tmp_path / "run").exists()


def test_sigint_says_what_was_kept_and_how_to_resume(tmp_path):
    """Ctrl-C during a sweep: one line, exit 130, the finished cell kept, no traceback."""
    import signal
    import time

    from tacmc import results

    sweep = tmp_path / "sweep"
    p = subprocess.Popen([sys.executable, "-m", "tacmc", "-m", "chain.duration_s=4,600",
                          "filter.chunk_s=2", "mc.n_realisations=2", f"hydra.sweep.dir={sweep}"],
                         cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    # cell 0 complete and cell 1 started (Hydra has made its folder): the Ctrl-C lands in it
    while not (results.is_complete(sweep / "0") and (sweep / "1").is_dir()):
        assert p.poll() is None and time.monotonic() < deadline
        time.sleep(0.1)
    time.sleep(1.0)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 130, err[-2000:]
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    assert "tacmc: interrupted: complete cells are kept" in err
    assert results.is_complete(sweep / "0") and not results.is_complete(sweep / "1")


def test_a_grossly_inconsistent_filter_is_flagged_in_the_summary_and_the_report(tmp_path):
    """A prior 1000× too small: the run completes, its summary says in one line that the
    filter is grossly inconsistent (mean NEES ≫ 100× its dof), the provenance records the
    ratio, and the report's verdict says so even for a run too short to judge its NEES."""
    import pandas as pd

    from tacmc import report, results

    d = tmp_path / "run"
    p = _tacmc(*TINY, "filter.p0_sigma_scale=0.001", f"hydra.run.dir={d}", cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    flagged = [ln for ln in p.stdout.splitlines() if "grossly inconsistent" in ln]
    assert len(flagged) == 1 and flagged[0].startswith("tacmc: warning: this filter is "
                                                       "grossly inconsistent"), p.stdout
    prov = results.read_provenance(d / results.REALISATIONS_FILE)
    assert prov["nees_final_per_dof"] > 100
    v = report.honesty_verdict(pd.read_parquet(d / results.TIMESERIES_FILE))
    assert v.verdict == "overconfident" and v.reason.startswith("grossly inconsistent")
    # the same run with its right prior: no flag
    ok = _tacmc(*TINY, f"hydra.run.dir={tmp_path / 'right'}", cwd=tmp_path)
    assert ok.returncode == 0
    assert not [ln for ln in (ok.stdout + ok.stderr).splitlines() if "warning" in ln]


def test_sigterm_says_what_was_kept_and_how_to_resume(tmp_path):
    """SIGTERM (kill, a scheduler's cancel or time limit) during a sweep: one line, exit
    143, the finished cell kept, no traceback; the same command finishes the sweep."""
    import signal
    import time

    from tacmc import results

    sweep = tmp_path / "sweep"
    args = [sys.executable, "-m", "tacmc", "-m", "chain.duration_s=4,60", "filter.chunk_s=2",
            "mc.n_realisations=2", f"hydra.sweep.dir={sweep}"]
    p = subprocess.Popen(args, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    deadline = time.monotonic() + 300
    while not results.is_complete(sweep / "0"):
        assert p.poll() is None and time.monotonic() < deadline
        time.sleep(0.1)
    kept = (sweep / "0" / results.MANIFEST_FILE).stat().st_mtime_ns
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 143, err[-2000:]
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert lines[-1].startswith("tacmc: stopped by SIGTERM: complete cells are kept"), lines
    assert "Traceback" not in err
    assert results.is_complete(sweep / "0") and not results.is_complete(sweep / "1")
    again = subprocess.run(args, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    assert results.is_complete(sweep / "1")
    assert (sweep / "0" / results.MANIFEST_FILE).stat().st_mtime_ns == kept


def test_a_dropped_sigterm_still_ends_the_command_as_terminated(monkeypatch):
    """SIGTERM's handler remembers the signal and asks the engine to stop before it raises:
    when Python drops the raise (it landed in JAX's garbage-collection callback; the command
    once finished its sweep and exited 0), the run stops at its next chunk, the dropped
    exception stays off stderr, and the command ends with the signal's line and status."""
    import types

    from tacmc import process
    from tacmc.cli import app

    monkeypatch.setattr(app, "_TERMINATED", [])
    assert not process.stop_requested()
    reported = []
    monkeypatch.setattr(sys, "__unraisablehook__", reported.append)
    try:
        with pytest.raises(app.Terminated) as t:
            app._terminated(15, None)
        assert t.value.args == ("SIGTERM", 143) and process.stop_requested()
        assert app._TERMINATED == [("SIGTERM", 143)]
        app._unraisable(types.SimpleNamespace(exc_type=app.Terminated, exc_value=t.value,
                                              exc_traceback=None, err_msg=None, object=None))
        assert reported == []
    finally:
        process._STOP.clear()
    with pytest.raises(SystemExit) as e:
        app._stopped_by(*app._TERMINATED[0])
    assert e.value.code == 143


def test_a_dropped_ctrl_c_still_stops_the_run_at_the_next_chunk(monkeypatch):
    """A Ctrl-C that lands in a garbage-collection callback is dropped by Python ("Exception
    ignored"); the handler's stop request ends the engine's run before its next chunk, and
    the command's unraisable hook keeps the dropped one off stderr (nothing else)."""
    import types

    from tacmc import process
    from tacmc.cli import app
    from tacmc.mc import engine
    from tacmc.schema import ChainConfig, FilterConfig, Study

    assert not process.stop_requested()
    try:
        with pytest.raises(KeyboardInterrupt):
            app._interrupt(2, None)  # the handler: the stop request, then the raise
        assert process.stop_requested()
        with pytest.raises(KeyboardInterrupt):  # as if the raise above had been dropped
            engine.run(Study(ChainConfig(duration_s=2.0), FilterConfig(chunk_s=1.0)), 16,
                       progress=False)
    finally:
        process._STOP.clear()

    def args(exc):
        return types.SimpleNamespace(exc_type=type(exc), exc_value=exc, exc_traceback=None,
                                     err_msg=None, object=None)

    reported = []
    monkeypatch.setattr(sys, "__unraisablehook__", reported.append)  # Python's reporter
    process.request_stop()
    try:
        app._unraisable(args(KeyboardInterrupt()))
        assert reported == []
        app._unraisable(other := args(ValueError("not a Ctrl-C")))
        assert reported == [other]
    finally:
        process._STOP.clear()


@pytest.mark.parametrize("flag", ["--help", "-h"])
def test_help_is_tacmcs_own_page(flag, tmp_path):
    """What the command does, the other commands, where results go and the exit statuses;
    not Hydra's generic page; nothing written."""
    p = subprocess.run([sys.executable, "-m", "tacmc", flag], cwd=tmp_path,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    out = p.stdout
    assert "powered by Hydra" not in out and out.startswith("usage: python -m tacmc")
    for says in ("python -m tacmc.report", "python -m tacmc.gather", "python -m tacmc.analysis",
                 "python -m tacmc.cli.train_nnkf", "hydra.run.dir", "Exit status", "--hydra-help"):
        assert says in out, says
    assert list(tmp_path.iterdir()) == []
