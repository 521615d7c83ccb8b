"""Sweeps that scale out and lose nothing: the basic and the submitit-local launchers give the
same tables, every sweep ends in one Parquet dataset that pandas, pyarrow and DuckDB read,
a sweep killed mid-cell (SIGKILL) finishes on re-run without recomputing complete cells,
duplicating rows or leaving partial files."""

import json
import os
import signal
import subprocess
import sys
import time
import urllib.parse
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from tacmc import report, results
from tacmc.results import dataset as gather

# the paper's 15-state model: a fixed set of N_Q quantities and columns in every cell
SMALL = ["model=rigid", "chain.duration_s=2", "filter.chunk_s=2", "filter.store_every_s=1",
         "mc.n_realisations=3"]
SWEEP = [*SMALL, "matching=vel_rate,vel_att"]
N_Q = 15  # estimated quantities of the 15-state filter
PROVENANCE_COLUMNS = ["tacmc_version", "git_rev", "n_realisations"]


def _cmd(*args):
    return [sys.executable, "-m", "tacmc", *args]


def _tacmc(*args, cwd):
    return subprocess.run(_cmd(*args), cwd=cwd, capture_output=True, text=True, timeout=600)


def _sweep(root: Path, name: str, *extra) -> dict:
    sweep = root / name
    t0 = time.perf_counter()
    p = _tacmc("-m", *SWEEP, *extra, f"hydra.sweep.dir={sweep}", cwd=root)
    wall = time.perf_counter() - t0
    assert p.returncode == 0, (p.stdout[-2000:], p.stderr[-3000:])
    print(f"{name} sweep: {wall:.1f} s wall")
    return {"dir": sweep, "proc": p, "wall_s": wall}


@pytest.fixture(scope="module")
def basic(tmp_path_factory):
    return _sweep(tmp_path_factory.mktemp("sweeps"), "basic")


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    return _sweep(tmp_path_factory.mktemp("sweeps"), "submitit", "hydra/launcher=tacmc_local")


def _cells(sweep: Path) -> list:
    return sorted(d for d in sweep.iterdir() if (d / results.MANIFEST_FILE).exists())


def _table(cell: Path, name: str) -> pd.DataFrame:
    return pd.read_parquet(cell / name).drop(columns=PROVENANCE_COLUMNS)


def test_basic_sweep_writes_complete_tables_and_a_report(basic, tmp_path):
    cells = _cells(basic["dir"])
    assert [d.name for d in cells] == ["0", "1"]
    for d in cells:
        assert results.is_complete(d)
        real = pd.read_parquet(d / results.REALISATIONS_FILE)
        ts = pd.read_parquet(d / results.TIMESERIES_FILE)
        assert set(real["realisation"]) == {0, 1, 2}
        assert {"scenario", "matching", "filter", "lever_arm_compensation"} <= set(real)
        assert real["chain__duration_s"].dtype == np.float64  # swept keys keep their type
        assert {"t_s", "mean", "std", "rms", "q05", "q50", "q95", "sigma", "nees_mean",
                "nees_lo", "nees_hi"} <= set(ts)
        prov = results.read_provenance(d / results.REALISATIONS_FILE)
        assert prov["n_realisations"] == 3 and prov["x64"] is True and prov["seed"] == 0
    both = pd.concat(pd.read_parquet(d / results.REALISATIONS_FILE) for d in cells)
    assert set(both["matching"]) == {"vel_rate", "vel_att"}
    assert report.main([str(basic["dir"]), "--out", str(tmp_path / "rep")]) == 0
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "vel_rate" in md and "vel_att" in md and "## Diverged realisations" in md
    assert list((tmp_path / "rep").glob("envelope_mu.png"))


def test_submitit_local_sweep_runs_each_cell_in_its_own_jax_process(local):
    cells = _cells(local["dir"])
    assert [d.name for d in cells] == ["0", "1"]
    pids = set()
    for d in cells:
        assert results.is_complete(d)
        prov = results.read_provenance(d / results.REALISATIONS_FILE)
        env = prov["jax_env"]
        assert prov["x64"] is True
        assert prov["device_count"] == len(os.sched_getaffinity(0))
        assert env["host_devices_applied"] is True  # the split reached the job process
        assert env["compilation_cache"], "job process without the persistent compilation cache"
        assert env["one_compilation_for_all_devices"] is True  # one compile for its devices
        pids.add(env["pid"])
    assert len(pids) == 2 and os.getpid() not in pids  # one process per job
    assert list((local["dir"] / ".submitit").rglob("*_log.out"))
    assert "tacmc: dataset of 2 cell(s)" in local["proc"].stdout


def test_same_tables_whatever_the_launcher(basic, local):
    """Same config and seed: bit-identical realisations and timeseries tables from the basic
    launcher (one process, cells in turn) and submitit's local executor (a process per cell,
    cells at once)."""
    for a, b in zip(_cells(basic["dir"]), _cells(local["dir"]), strict=True):
        for name in (results.REALISATIONS_FILE, results.TIMESERIES_FILE):
            pd.testing.assert_frame_equal(_table(a, name), _table(b, name), check_exact=True)


def test_sweep_dataset_is_read_by_pandas_pyarrow_and_duckdb(basic):
    import duckdb
    import pyarrow.dataset as ds

    data = basic["dir"] / gather.DATASET_DIR
    m = gather.read_manifest(data)
    assert [p["name"] for p in m["partition_by"]] == ["matching"]
    assert sorted(p.name for p in (data / "realisations").iterdir()) == \
        ["matching=vel_att", "matching=vel_rate"]
    assert m["tables"]["realisations"]["rows"] == 2 * 3 * N_Q
    cells = {d.name: pd.read_parquet(d / results.REALISATIONS_FILE) for d in _cells(basic["dir"])}

    pdf = pd.read_parquet(data / "realisations")
    assert len(pdf) == 2 * 3 * N_Q
    assert set(pdf["matching"].astype(str)) == {"vel_rate", "vel_att"}
    table = ds.dataset(data / "timeseries", partitioning="hive").to_table()
    assert table.num_rows == 2 * 2 * N_Q and "matching" in table.column_names
    con = duckdb.connect()
    glob = (data / "realisations" / "**" / "*.parquet").as_posix()
    counts = dict(con.execute(
        f"SELECT matching, count(*) FROM read_parquet('{glob}', hive_partitioning = true) "
        "GROUP BY matching").fetchall())
    assert counts == {"vel_rate": 3 * N_Q, "vel_att": 3 * N_Q}

    typed = gather.read_dataset(data, "realisations")
    assert not typed.duplicated(["run_dir", "realisation", "quantity"]).any()
    for rel, cell in cells.items():
        got = typed[typed["run_dir"] == rel].sort_values(["realisation", "quantity"])
        want = cell.sort_values(["realisation", "quantity"])
        for c in ("final_error", "final_sigma", "realisation", "matching"):
            np.testing.assert_array_equal(got[c].to_numpy(), want[c].to_numpy())
    assert report.main([str(data), "--out", str(basic["dir"] / "rep_dataset")]) == 0
    md = (basic["dir"] / "rep_dataset" / "report.md").read_text()
    assert "vel_rate" in md and "vel_att" in md and "dataset/0" in md


def _fake_run(run_dir: Path, cell: dict, n: int = 3, diverged=()) -> None:
    names = results.quantity_names(["mu", "theta"])
    rng = np.random.default_rng(len(str(cell)))
    err = rng.normal(size=(n, 4, len(names)))
    div = np.isin(np.arange(n), diverged)
    err[div] = np.nan
    real = results.realisations_table(err[:, -1], np.ones((n, len(names))),
                                      np.full((n, len(names)), np.nan), div, np.arange(n), 0,
                                      names, cell)
    stats = results.ensemble_stats(err, np.ones_like(err), ~div)
    ts = results.timeseries_table(np.arange(1.0, 5.0), stats, names, cell)
    prov = results.provenance(n, 1.0, {"config_hash": f"h{len(str(cell))}", "seed": 0,
                                       "diverged": int(div.sum())})
    results.write_run(run_dir, real, ts, prov)


def test_gather_partitions_are_typed_path_safe_and_replaced_atomically(tmp_path):
    sweep = tmp_path / "sweep"
    values = [(True, 0.0, "a/b c=d%"), (False, 0.05, "[10,10,5]")]
    for i, (lac, delay, arm) in enumerate(values):
        _fake_run(sweep / str(i), {"scenario": "moored", "lever_arm_compensation": lac,
                                   "chain__errors__delay_s": delay, "lever_arm": arm},
                  diverged=(1,) if i else ())
    (sweep / "2" / ".hydra").mkdir(parents=True)  # a job that never finished
    (sweep / "2" / ".realisations.parquet.abc.tmp").write_bytes(b"partial")
    assert gather.main([str(sweep)]) == 0
    data = sweep / "dataset"
    m = gather.read_manifest(data)
    assert m["partition_by"] == [{"name": "lever_arm_compensation", "type": "bool"},
                                 {"name": "chain__errors__delay_s", "type": "double"},
                                 {"name": "lever_arm", "type": "string"}]
    assert m["incomplete"] == ["2"]
    for f in m["files"]["realisations"]:
        parts = Path(f["path"]).parts
        assert len(parts) == 5  # table / three key=value segments / file
        assert all("=" in p and "/" not in urllib.parse.unquote(p).split("=")[0]
                   for p in parts[1:4])
    df = gather.read_dataset(data, "realisations")
    assert df["lever_arm_compensation"].dtype == bool
    assert df["chain__errors__delay_s"].dtype == np.float64
    got = sorted(set(zip(df["lever_arm_compensation"], df["chain__errors__delay_s"],
                         df["lever_arm"], strict=True)))
    assert got == sorted(values)
    assert int(df["diverged"].sum()) == len(results.quantity_names(["mu", "theta"]))
    md = report.write_report(data, tmp_path / "rep").read_text()
    assert "1 of 6 realisations diverged" in md and "| 1 | 3 | 1 |" in md
    # Gathering again replaces the dataset whole and leaves no temporary directory behind.
    first = (data / gather.DATASET_MANIFEST).read_text()
    gather.gather(sweep)
    assert json.loads((data / gather.DATASET_MANIFEST).read_text())["cells"] == \
        json.loads(first)["cells"]
    assert sorted(p.name for p in sweep.iterdir()) == ["0", "1", "2", "dataset"]




def _tree(root: Path) -> dict:
    """Every file below ``root`` with its bytes (what a refused command must leave as is)."""
    return {p.relative_to(root).as_posix(): p.read_bytes()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_gather_replaces_only_its_own_dataset_and_never_a_cell_or_a_user_folder(
        tmp_path, capsys):
    """``--out`` at a cell, inside a cell, at a folder of the user's, at the sweep itself, at
    a file, or at a dataset something else was put into (a cell, a report): exit 2, one
    line, every file kept. A new folder, an empty one or a previous dataset is written /
    replaced."""
    sweep = tmp_path / "sweep"
    for i in range(2):
        _fake_run(sweep / str(i), {"scenario": "moored", "matching": f"m{i}"})
        (sweep / str(i) / ".hydra").mkdir()
        (sweep / str(i) / ".hydra" / "overrides.yaml").write_text(f"- matching=m{i}\n")
    (sweep / "notes").mkdir()
    (sweep / "notes" / "todo.txt").write_text("rerun with 1000 realisations\n")
    (sweep / "readme.txt").write_text("two cells\n")
    odd, noted = tmp_path / "odd", tmp_path / "noted"  # datasets something was put into
    for d in (odd, noted):
        gather.gather(sweep, d)
    _fake_run(odd / "cell", {"scenario": "x"})
    (noted / "report.md").write_text("# findings\n")
    before = _tree(tmp_path)
    for out, what in [(sweep / "0", "is a run directory"),
                      (sweep / "notes", "not a tacmc dataset"),
                      (sweep, "not a tacmc dataset"),
                      (sweep / "0" / "dataset", "inside the run directory"),
                      (sweep / "1" / ".hydra", "inside the run directory"),
                      (sweep / "readme.txt", "not a directory"),
                      (odd, "holds the run directory"),
                      (noted, "not part of the dataset")]:
        code = gather.main([str(sweep), "--out", str(out)])
        err = capsys.readouterr().err.splitlines()
        assert code == 2, (out, err)
        assert len(err) == 1 and err[0].startswith("tacmc.gather: --out") and what in err[0], err
        assert "allowed" in err[0]
        assert _tree(tmp_path) == before, out
        assert sorted(p.name for p in tmp_path.iterdir()) == ["noted", "odd", "sweep"]
        assert [p.name for p in sweep.iterdir() if p.name.startswith(".")] == []
    (tmp_path / "empty").mkdir()
    for out in (tmp_path / "new" / "data", tmp_path / "empty", tmp_path / "empty"):
        assert gather.main([str(sweep), "--out", str(out)]) == 0  # the last one replaces
        m = gather.read_manifest(out)
        assert sorted(c["run_dir"] for c in m["cells"]) == ["0", "1"]
        assert m["tables"]["realisations"]["rows"] == 2 * 3 * 6
    assert {f"sweep/{k}": v for k, v in _tree(sweep).items()} == \
        {k: v for k, v in before.items() if k.startswith("sweep/")}  # nothing written there



TINY = ["model=rigid", "chain.duration_s=2", "filter.chunk_s=1", "mc.n_realisations=2"]


def test_a_reused_sweep_folder_gathers_only_the_cells_of_the_sweep_that_ran(tmp_path, capsys):
    """``-m mc.seed=1,2`` then ``-m mc.seed=3`` into one folder: the second sweep's dataset
    holds its one cell (seed 3), leaves the first sweep's cell 1 (seed 2) out with one line
    naming it, and deletes nothing; gathering the folder by hand takes both complete cells
    and says which one the latest sweep did not write."""
    sweep = tmp_path / "sweep"
    for seeds in ("1,2", "3"):
        p = _tacmc("-m", f"mc.seed={seeds}", *TINY, f"hydra.sweep.dir={sweep}", cwd=tmp_path)
        assert p.returncode == 0, p.stderr[-3000:]
    data = gather.read_dataset(sweep / "dataset", "realisations")
    assert sorted(set(data["seed"])) == [3] and len(data) == 2 * N_Q
    assert set(data["run_dir"]) == {"0"}
    warn = [ln for ln in p.stderr.splitlines() if "left out" in ln]
    assert len(warn) == 1 and warn[0].endswith(": 1"), p.stderr[-2000:]
    assert results.is_complete(sweep / "1")
    assert sorted(set(pd.read_parquet(sweep / "1" / results.REALISATIONS_FILE)["seed"])) == [2]
    capsys.readouterr()
    assert gather.main([str(sweep)]) == 0
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "latest sweep" in err[0] and err[0].endswith(": 1"), err
    data = gather.read_dataset(sweep / "dataset", "realisations")
    assert sorted(set(data["seed"])) == [2, 3] and len(data) == 2 * 2 * N_Q
    # the loader and the report read the sweep folder as its latest sweep, and say what
    # they left out (the earlier sweep's cell 1)
    import tacmc
    from tacmc import report

    with pytest.warns(UserWarning, match=r"left out 1 folder\(s\), a cell of an earlier sweep "
                                         r"into .*sweep.json.*: .*sweep/1$"):
        loaded = tacmc.load(sweep)
    assert sorted(set(loaded.realisations["seed"])) == [3]
    capsys.readouterr()
    assert report.main([str(sweep), "--out", str(tmp_path / "rep")]) == 0
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("tacmc.report: left out 1 folder(s), a cell "
                                               "of an earlier sweep"), err
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "Left out: 1 folder(s), a cell of an earlier sweep" in md and "from 1 run(s)" in md



def test_the_sweep_callback_knows_each_cells_folder_with_or_without_the_preflight(tmp_path):
    """The folders the callback records for the sweep are the ones Hydra's jobs write: from
    the preflight of the same process, or composed anew when no preflight ran."""
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.types import RunMode

    from tacmc.cli import app
    from tacmc.cli import sweep as callback

    argv = ["-m", "mc.seed=1,2", "matching=vel,vel_att", "hydra.sweep.subdir=s${mc.seed}/"
            "${hydra.job.num}", f"hydra.sweep.dir={tmp_path / 'S'}"]
    want = [tmp_path / "S" / f"s{seed}" / str(i)
            for i, seed in enumerate((1, 1, 2, 2))]
    assert app.preflight(argv) == 4
    with initialize_config_dir(config_dir=app.CONF_DIR, version_base=None):
        master = GlobalHydra.instance().config_loader().load_configuration(
            "config", argv[1:], RunMode.MULTIRUN)
        assert callback.planned_cell_dirs(master) == want  # the preflight's
        app._PLANNED.clear()
        assert callback.planned_cell_dirs(master) == want  # composed here
    assert list(tmp_path.iterdir()) == []


def _progress_lines(path: Path) -> int:
    return path.read_bytes().count(b"[tacmc] simulated")


def test_sigkill_mid_cell_then_resume(tmp_path):
    """Kill a sweep (SIGKILL, whole process group) while cell 1 computes, leave the debris of
    a write cut short, re-run the same command: cell 0 is skipped, cell 1 recomputed, every
    table complete, no duplicate rows, no partial file."""
    sweep = tmp_path / "sweep"
    args = _cmd("-m", "model=rigid", "chain.duration_s=10,60", "filter.chunk_s=2",
                "filter.store_every_s=1",
                "mc.n_realisations=3", f"hydra.sweep.dir={sweep}", "progress=always")
    err = tmp_path / "first.err"
    with open(tmp_path / "first.out", "wb") as out, open(err, "wb") as errf:
        p = subprocess.Popen(args, cwd=tmp_path, stdout=out, stderr=errf,
                             start_new_session=True)
        try:
            deadline = time.monotonic() + 300
            while not results.is_complete(sweep / "0"):
                assert p.poll() is None, err.read_text()[-2000:]
                assert time.monotonic() < deadline
                time.sleep(0.05)
            n0 = _progress_lines(err)
            while _progress_lines(err) < n0 + 3:  # cell 1: its first line, two chunks
                assert p.poll() is None, err.read_text()[-2000:]
                assert time.monotonic() < deadline
                time.sleep(0.05)
            assert not (sweep / "1" / results.MANIFEST_FILE).exists(), "cell 1 ended too soon"
        finally:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    assert p.returncode == -signal.SIGKILL
    assert not results.is_complete(sweep / "1")
    kept = {f: (sweep / "0" / f).stat().st_mtime_ns
            for f in (results.REALISATIONS_FILE, results.TIMESERIES_FILE, results.MANIFEST_FILE)}
    # what a kill inside a write leaves: a temp file, and a table without its manifest
    (sweep / "1" / ".realisations.parquet.k1ll3d.tmp").write_bytes(b"PAR1 half a table")
    (sweep / "1" / results.TIMESERIES_FILE).write_bytes(b"PAR1 truncated")

    t0 = time.perf_counter()
    again = subprocess.run(args, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    print(f"resume: {time.perf_counter() - t0:.1f} s wall")
    assert again.returncode == 0, again.stderr[-3000:]
    assert f"{sweep / '0'}: complete" in again.stdout and "skipped" in again.stdout
    assert f"{sweep / '1'}: removed 1 partial file" in again.stdout
    assert {f: (sweep / "0" / f).stat().st_mtime_ns for f in kept} == kept  # not recomputed
    for d, dur in ((sweep / "0", 10), (sweep / "1", 60)):
        assert results.is_complete(d)
        real = pd.read_parquet(d / results.REALISATIONS_FILE)
        ts = pd.read_parquet(d / results.TIMESERIES_FILE)
        assert len(real) == 3 * N_Q and not real.duplicated(["realisation", "quantity"]).any()
        assert len(ts) == dur * N_Q and not ts.duplicated(["t_s", "quantity"]).any()
        assert sorted(ts["t_s"].unique()) == list(np.arange(1.0, dur + 1))
    leftovers = [p for p in sweep.rglob("*") if p.name.endswith(".tmp") or ".tmp-" in p.name]
    assert leftovers == []
    data = gather.read_dataset(sweep / "dataset", "realisations")
    assert len(data) == 2 * 3 * N_Q
    assert not data.duplicated(["run_dir", "realisation", "quantity"]).any()


def test_each_process_derives_its_own_device_count(tmp_path):
    """A job process inherits its parent's XLA_FLAGS (built for the parent's CPUs); tacmc
    rebuilds them from the flags before tacmc touched them and this process's CPUs."""
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=7",
           "TACMC_XLA_FLAGS_BASE": ""}
    env.pop("TACMC_HOST_DEVICES", None)
    script = "import tacmc, jax; tacmc.setup_process(); print(jax.device_count())"
    p = subprocess.run([sys.executable, "-c", script],
                       env=env, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    assert int(p.stdout.split()[-1]) == len(os.sched_getaffinity(0))


def test_a_dataset_with_a_missing_part_file_is_named_not_a_traceback(tmp_path, capsys):
    """A part file gone from a gathered dataset: reading it says which, and the report
    stops with that one line instead of an IndexError."""
    sweep = tmp_path / "sweep"
    for i in range(2):
        _fake_run(sweep / str(i), {"scenario": "moored", "matching": f"m{i}"})
    assert gather.main([str(sweep)]) == 0
    data = sweep / "dataset"
    part = next(iter(sorted((data / "realisations").rglob("*.parquet"))))
    part.unlink()
    with pytest.raises(ValueError, match=r"incomplete dataset: 1 of 2 realisations part files"):
        gather.read_dataset(data, "realisations")
    capsys.readouterr()
    assert report.main([str(data), "--out", str(tmp_path / "rep")]) == 1
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and "incomplete dataset" in err[0], err

