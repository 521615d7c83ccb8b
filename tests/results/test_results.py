"""Results layer: tables, statistics, χ² bounds, convergence time, provenance, atomic I/O."""

import json
import math
import os

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from tacmc import results as R
from tacmc.results import storage


def _quantile_linear(values, p):
    """Independent quantile (NumPy's default 'linear' method): h = (n-1)p on the sorted data."""
    v = sorted(values)
    h = (len(v) - 1) * p
    lo = math.floor(h)
    hi = min(lo + 1, len(v) - 1)
    return v[lo] + (h - lo) * (v[hi] - v[lo])


def _tmp_leftovers(d):
    return [p for p in os.listdir(d) if p.endswith(".tmp")]


def _real_df(n=4, q_groups=("mu", "theta"), cell=None, seed=0):
    rng = np.random.default_rng(seed)
    names = R.quantity_names(q_groups)
    q = len(names)
    return R.realisations_table(
        rng.normal(size=(n, q)),
        rng.uniform(0.5, 1.0, size=(n, q)),
        np.where(rng.uniform(size=(n, q)) < 0.2, np.nan, rng.uniform(10, 100, size=(n, q))),
        np.arange(n) % 3 == 2,
        np.arange(n),
        1000 + np.arange(n),
        names,
        cell or {"scenario": "paper", "filter": "kf"},
    )


def _prov(n=4, **extra):
    return R.provenance(n, 1.25, extra or None)


# ---------------------------------------------------------------------------- names


def test_quantity_names_and_groups():
    names = R.quantity_names(["dv", "phi", "mu", "theta", "theta_dot"])
    assert names[:4] == ["dv_x", "dv_y", "dv_z", "phi_x"]
    assert names[-3:] == ["theta_dot_x", "theta_dot_y", "theta_dot_z"]
    assert len(names) == 15 and names == R.QUANTITIES
    assert R.quantity_group("theta_dot_y") == "theta_dot"
    assert R.quantity_group("theta_z") == "theta"
    assert R.quantity_axis("theta_dot_y") == "y"
    with pytest.raises(ValueError, match="groups"):
        R.quantity_names("mu")
    with pytest.raises(ValueError, match="duplicate"):
        R.quantity_names(["mu", "mu"])


# ---------------------------------------------------------------------------- tables


def test_realisations_table_layout_and_parquet_round_trip(tmp_path):
    n, names = 3, ["mu_x", "mu_y"]
    err = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    sig = err / 10
    conv = np.array([[10.0, np.nan], [20.0, 30.0], [np.nan, np.nan]])
    div = np.array([False, False, True])
    cell = {
        "scenario": "paper",
        "matching": "vel_att",
        "lever_arm_compensation": True,
        "delay_s": np.float64(0.05),
        "n_steps": np.int32(7),
    }
    df = R.realisations_table(err, sig, conv, div, [5, 6, 7], 42, names, cell)
    assert list(df.columns[:7]) == list(R.REALISATION_COLUMNS)
    assert len(df) == n * 2
    assert df["quantity"].tolist() == names * n
    assert df["realisation"].tolist() == [5, 5, 6, 6, 7, 7]
    assert (df["seed"] == 42).all()
    np.testing.assert_array_equal(df["final_error"], err.ravel())
    np.testing.assert_array_equal(df["convergence_time_s"], conv.ravel())
    assert df["diverged"].tolist() == [False, False, False, False, True, True]
    assert df["lever_arm_compensation"].dtype == bool
    assert (df["delay_s"] == 0.05).all() and (df["n_steps"] == 7).all()

    path = tmp_path / "r.parquet"
    R.write_parquet_atomic(df, path, _prov(n))
    back = pd.read_parquet(path)
    for c in R.PROVENANCE_COLUMNS:
        assert c in back.columns
    assert (back["n_realisations"] == n).all()
    pd.testing.assert_frame_equal(
        back[df.columns].reset_index(drop=True), df, check_dtype=False, check_exact=True
    )


def test_realisations_table_bad_inputs_name_the_argument():
    e = np.zeros((2, 3))
    ok = dict(
        final_error=e,
        final_sigma=e,
        convergence_time_s=e,
        diverged=[False, True],
        realisation=[0, 1],
        seed=[1, 2],
        quantities=["a", "b", "c"],
        cell={},
    )
    R.realisations_table(**ok)
    for key, bad, match in [
        ("final_error", np.zeros(3), "final_error"),
        ("final_sigma", np.zeros((2, 2)), "final_sigma"),
        ("convergence_time_s", np.zeros((3, 3)), "convergence_time_s"),
        ("diverged", [True], "diverged"),
        ("realisation", [0.5, 1], "realisation"),
        ("seed", [1, 2, 3], "seed"),
        ("quantities", ["a", "b"], "quantities"),
        ("quantities", ["a", "a", "b"], "quantities"),
        ("cell", {"sway": [1.0, 2.0]}, "sway"),
        ("cell", {"quantity": "x"}, "quantity"),
    ]:
        with pytest.raises(ValueError, match=match):
            R.realisations_table(**{**ok, key: bad})


def test_timeseries_table_with_nees():
    t = np.array([0.0, 1.0, 2.0])
    names = ["mu_x", "mu_y"]
    stats = {k: np.arange(6.0).reshape(3, 2) + i for i, k in enumerate(R.STAT_KEYS)}
    stats["n_valid"] = np.array([5, 4, 4])
    nees = {"mean": np.array([2.0, 2.1, 1.9]), "lo": 1.0, "hi": np.array([3.0, 3.1, 3.2]), "dof": 2}
    df = R.timeseries_table(t, stats, names, {"filter": "ukf"}, nees=nees)
    assert list(df.columns) == [*R.TIMESERIES_COLUMNS, *R.NEES_COLUMNS, "filter"]
    assert len(df) == 6
    assert df["t_s"].tolist() == [0.0, 0.0, 1.0, 1.0, 2.0, 2.0]
    assert df["quantity"].tolist() == names * 3
    np.testing.assert_array_equal(df["rms"], stats["rms"].ravel())
    assert df["n_valid"].tolist() == [5, 5, 4, 4, 4, 4]
    assert df["nees_mean"].tolist() == [2.0, 2.0, 2.1, 2.1, 1.9, 1.9]
    assert (df["nees_lo"] == 1.0).all() and (df["nees_dof"] == 2).all()
    assert df["nees_hi"].tolist() == [3.0, 3.0, 3.1, 3.1, 3.2, 3.2]
    assert (df["filter"] == "ukf").all()

    no_nees = R.timeseries_table(t, stats, names, {})
    assert "nees_mean" not in no_nees.columns
    with pytest.raises(ValueError, match="sigma"):
        R.timeseries_table(t, {**stats, "sigma": np.zeros((3, 3))}, names, {})
    with pytest.raises(ValueError, match="missing"):
        R.timeseries_table(t, {"mean": stats["mean"]}, names, {})
    with pytest.raises(ValueError, match="nees\\['mean'\\]"):
        R.timeseries_table(t, stats, names, {}, nees={**nees, "mean": np.zeros(2)})


# ---------------------------------------------------------------------------- statistics


def test_ensemble_stats_against_independent_computation():
    rng = np.random.default_rng(1)
    n, t, q = 9, 4, 3
    err = rng.normal(size=(n, t, q))
    sig = rng.uniform(0.1, 2.0, size=(n, t, q))
    valid = np.ones(n, dtype=bool)
    valid[[2, 7]] = False
    err[2] = 1e9  # diverged: must not poison anything
    err[7] = np.nan
    sig[2] = np.inf
    err[0, 1, 2] = np.nan  # a NaN inside a valid realisation: skipped there only
    st = R.ensemble_stats(err, sig, valid, chunk_elems=5)  # force several time chunks
    for k in range(t):
        for j in range(q):
            v = [err[i, k, j] for i in range(n) if valid[i] and not np.isnan(err[i, k, j])]
            s = [sig[i, k, j] for i in range(n) if valid[i]]
            mean = sum(v) / len(v)
            assert st["n_valid"][k, j] == len(v)
            assert st["mean"][k, j] == pytest.approx(mean, rel=1e-12)
            assert st["rms"][k, j] == pytest.approx(math.sqrt(sum(x * x for x in v) / len(v)))
            assert st["std"][k, j] == pytest.approx(
                math.sqrt(sum((x - mean) ** 2 for x in v) / len(v))
            )
            for key, p in (("q05", 0.05), ("q50", 0.5), ("q95", 0.95)):
                assert st[key][k, j] == pytest.approx(_quantile_linear(v, p), rel=1e-12)
            assert st["sigma"][k, j] == pytest.approx(math.sqrt(sum(x * x for x in s) / len(s)))
    assert st["n_valid"][1, 2] == 6
    np.testing.assert_allclose(st["rms"] ** 2, st["mean"] ** 2 + st["std"] ** 2, rtol=1e-12)


def test_ensemble_stats_known_rms_and_empty():
    # errors ±3 in equal numbers: mean 0, RMS 3 exactly
    err = np.array([3.0, -3.0, 3.0, -3.0, 100.0]).reshape(5, 1, 1)
    valid = np.array([True, True, True, True, False])
    st = R.ensemble_stats(err, np.full_like(err, 2.0), valid)
    assert st["rms"][0, 0] == 3.0 and st["mean"][0, 0] == 0.0 and st["sigma"][0, 0] == 2.0
    none = R.ensemble_stats(err, err, np.zeros(5, dtype=bool))
    assert np.isnan(none["rms"]).all() and (none["n_valid"] == 0).all()
    all_nan = R.ensemble_stats(np.full((3, 2, 1), np.nan), np.ones((3, 2, 1)), None)
    assert np.isnan(all_nan["q50"]).all() and (all_nan["n_valid"] == 0).all()
    with pytest.raises(ValueError, match="sigmas"):
        R.ensemble_stats(err, np.zeros((5, 2, 1)), valid)
    with pytest.raises(ValueError, match="valid"):
        R.ensemble_stats(err, err, np.ones(4, dtype=bool))


def test_nees_bounds_known_values():
    lo, hi = R.nees_bounds(1, 2)
    assert lo == pytest.approx(0.0506, abs=1e-4) and hi == pytest.approx(7.378, abs=1e-3)
    lo, hi = R.nees_bounds(1, 1)
    assert lo == pytest.approx(0.000982, rel=1e-3) and hi == pytest.approx(5.024, rel=1e-3)
    # N = 50, dof = 3: chi2(150) 2.5 % / 97.5 % = 117.98 / 185.80
    lo, hi = R.nees_bounds(50, 3)
    assert lo == pytest.approx(117.98 / 50, rel=1e-3) and hi == pytest.approx(185.80 / 50, rel=1e-3)
    lo99, hi99 = R.nees_bounds(50, 3, alpha=0.01)
    assert lo99 < lo and hi99 > hi
    lo_a, hi_a = R.nees_bounds(np.array([0, 1, 50]), 3)
    assert np.isnan(lo_a[0]) and np.isnan(hi_a[0]) and hi_a[2] == pytest.approx(hi)
    for bad in [
        dict(n_realisations=-1, dof=2),
        dict(n_realisations=1.5, dof=2),
        dict(n_realisations=3, dof=0),
        dict(n_realisations=3, dof=2, alpha=1.0),
    ]:
        with pytest.raises(ValueError):
            R.nees_bounds(**bad)


def test_nees_summary_excludes_diverged():
    nees = np.array([[1.0, 2.0], [3.0, np.nan], [1e6, 1e6]])
    s = R.nees_summary(nees, np.array([True, True, False]), dof=2)
    np.testing.assert_allclose(s["mean"], [2.0, 2.0])
    assert s["n"].tolist() == [2, 1]
    assert s["lo"][0] == pytest.approx(R.nees_bounds(2, 2)[0])
    assert s["hi"][1] == pytest.approx(R.nees_bounds(1, 2)[1])


def test_convergence_time_synthetic_traces():
    t = np.arange(6) * 10.0
    traces = np.array(
        [
            [5.0, 3.0, 0.5, 0.4, 0.3, 0.2],  # converges at t=20
            [5.0, 0.5, 0.5, 2.0, 0.5, 0.5],  # dips, comes back, converges at t=40
            [5.0, 4.0, 3.0, 2.0, 1.5, 1.1],  # never
            [0.1, 0.1, 0.1, 0.1, 0.1, 0.1],  # always: first stored time
            [5.0, 0.5, 0.5, 0.5, 0.5, 2.0],  # fails at the end: never
            [5.0, 0.5, 0.5, np.nan, 0.5, 0.5],  # NaN counts as not below
            [-5.0, -0.5, -0.5, -0.5, -0.5, -0.5],  # |error|: negative errors converge too
        ]
    )
    err = np.stack([traces, 2 * traces], axis=-1)  # Q=2, second quantity twice as large
    ct = R.convergence_time(t, err, np.array([1.0, 2.0]))
    expected = [20.0, 40.0, np.nan, 0.0, np.nan, 40.0, 10.0]
    np.testing.assert_array_equal(ct[:, 0], expected)
    np.testing.assert_array_equal(ct[:, 1], expected)
    assert ct.shape == (7, 2)
    np.testing.assert_array_equal(R.convergence_time(t, err, 1.0)[:, 0], expected)
    with pytest.raises(ValueError, match="threshold"):
        R.convergence_time(t, err, np.ones(3))
    with pytest.raises(ValueError, match="t_s"):
        R.convergence_time(t[:5], err, 1.0)
    with pytest.raises(ValueError, match="increasing"):
        R.convergence_time(t[::-1], err, 1.0)


# ---------------------------------------------------------------------------- provenance


def test_provenance_fields(tmp_path):
    import jax

    import tacmc

    p = R.provenance(100, 12.5, {"config_hash": "abc123", "config": {"filter": "kf"}})
    assert p["tacmc_version"] == tacmc.__version__
    assert p["jax_version"] == jax.__version__
    assert p["backend"] == jax.default_backend()
    assert p["device_count"] == jax.device_count()
    assert p["x64"] is True
    assert p["n_realisations"] == 100 and p["wall_time_s"] == 12.5
    assert p["config_hash"] == "abc123"
    assert p["created"].endswith("+00:00") and p["hostname"]
    assert isinstance(p["git_rev"], str) and p["git_rev"]
    json.dumps(p)
    assert R.git_revision(tmp_path) == "unknown"  # not a git checkout
    with pytest.raises(ValueError, match="override"):
        R.provenance(1, 1.0, {"backend": "tpu"})
    with pytest.raises(ValueError, match="extra"):
        R.provenance(1, 1.0, {"x": object()})
    with pytest.raises(ValueError, match="n_realisations"):
        R.provenance(-1, 1.0)


# ---------------------------------------------------------------------------- atomic I/O


def test_atomic_write_replaces_whole_and_leaves_no_temp(tmp_path):
    path = tmp_path / "t.parquet"
    big = _real_df(n=50)
    R.write_parquet_atomic(big, path, _prov(50))
    small = _real_df(n=2, seed=3)
    prov = _prov(2, config_hash="h2")
    R.write_parquet_atomic(small, path, prov)
    back = pd.read_parquet(path)
    assert len(back) == len(small)
    np.testing.assert_array_equal(back["final_error"], small["final_error"])
    assert R.read_provenance(path) == prov
    assert (back["git_rev"] == prov["git_rev"]).all()
    assert _tmp_leftovers(tmp_path) == []
    assert "tacmc_version" not in small.columns  # the caller's frame is untouched


def test_crash_at_rename_keeps_old_file_and_no_partial(tmp_path, monkeypatch):
    path = tmp_path / "t.parquet"
    R.write_parquet_atomic(_real_df(n=5), path, _prov(5))
    before = path.read_bytes()

    def boom(src, dst):
        raise OSError("simulated crash")

    monkeypatch.setattr(R.os, "replace", boom)
    with pytest.raises(OSError, match="simulated crash"):
        R.write_parquet_atomic(_real_df(n=7, seed=9), path, _prov(7))
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["t.parquet"]


def test_crash_while_writing_leaves_no_partial(tmp_path, monkeypatch):
    path = tmp_path / "new.parquet"

    def half_write(table, where, **kw):
        where.write(b"PAR1 partial")
        raise KeyboardInterrupt  # e.g. the sweep is killed mid-write

    monkeypatch.setattr(pq, "write_table", half_write)
    with pytest.raises(KeyboardInterrupt):
        R.write_parquet_atomic(_real_df(), path, _prov())
    assert os.listdir(tmp_path) == []


def test_unwritable_directory_names_the_path(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    target = blocker / "sub" / "t.parquet"
    with pytest.raises(OSError, match="t.parquet"):
        R.write_parquet_atomic(_real_df(), target, _prov())
    with pytest.raises(OSError, match="sub"):
        R.write_run(blocker / "sub", _real_df(), _real_df(), _prov())
    assert sorted(os.listdir(tmp_path)) == ["file"]
    with pytest.raises(ValueError, match="df"):
        R.write_parquet_atomic({"a": [1]}, tmp_path / "x.parquet", _prov())
    with pytest.raises(ValueError, match="provenance"):
        R.write_parquet_atomic(_real_df(), tmp_path / "x.parquet", {"bad": object()})
    assert sorted(os.listdir(tmp_path)) == ["file"]


def _write_small_run(run_dir):
    names = R.quantity_names(["mu"])
    real = _real_df(n=4, q_groups=["mu"])
    err = np.random.default_rng(0).normal(size=(4, 3, 3))
    stats = R.ensemble_stats(err, np.ones_like(err), np.ones(4, dtype=bool))
    ts = R.timeseries_table([0.0, 1.0, 2.0], stats, names, {"scenario": "paper"})
    return R.write_run(run_dir, real, ts, _prov(4, config_hash="cafe")), real, ts


def test_write_run_manifest_and_is_complete(tmp_path):
    run = tmp_path / "run"
    paths, real, ts = _write_small_run(run)
    assert set(paths) == {"realisations", "timeseries", "manifest"}
    assert R.is_complete(run) and R.is_complete(run, verify_hash=False)
    m = json.loads((run / "manifest.json").read_text())
    assert m["config_hash"] == "cafe"
    assert m["files"]["realisations"]["rows"] == len(real)
    assert m["files"]["timeseries"]["rows"] == len(ts)
    assert m["files"]["timeseries"]["bytes"] == (run / "timeseries.parquet").stat().st_size
    assert len(m["files"]["realisations"]["sha256"]) == 64
    r2, t2, prov = R.read_run(run)
    assert len(r2) == len(real) and len(t2) == len(ts) and prov["config_hash"] == "cafe"
    assert _tmp_leftovers(run) == []


def test_complete_for_is_the_identity_of_a_cell(tmp_path):
    """What a re-run skips on: a complete manifest with this config hash, seed, number of
    realisations and row counts; anything else is recomputed."""
    run = tmp_path / "run"
    R.write_run(run, _real_df(n=4), _real_df(n=2), _prov(4, config_hash="cafe", seed=7))
    rows = {"realisations": len(_real_df(n=4)), "timeseries": len(_real_df(n=2))}
    assert R.complete_for(run, "cafe", 7, 4, rows)
    assert R.complete_for(run, "cafe", 7, 4)
    assert not R.complete_for(run, "beef", 7, 4, rows)  # another configuration
    assert not R.complete_for(run, "cafe", 8, 4, rows)  # another seed
    assert not R.complete_for(run, "cafe", 7, 5, rows)  # another n
    assert not R.complete_for(run, "cafe", 7, 4, {**rows, "timeseries": 1})
    assert not R.complete_for(tmp_path / "none", "cafe", 7, 4)


def test_partial_files_are_found_and_removed(tmp_path):
    run = tmp_path / "run"
    _write_small_run(run)
    (run / ".realisations.parquet.x1.tmp").write_bytes(b"partial")
    (run / ".manifest.json.x2.tmp").write_bytes(b"{")
    assert [p.name for p in R.partial_files(run)] == [".manifest.json.x2.tmp",
                                                      ".realisations.parquet.x1.tmp"]
    assert len(R.remove_partial(run)) == 2 and R.partial_files(run) == []
    assert R.is_complete(run)  # the complete files are untouched
    assert R.partial_files(tmp_path / "none") == []


@pytest.mark.parametrize("damage", ["truncate", "missing", "flip", "no_manifest", "bad_json"])
def test_is_complete_false_when_damaged(tmp_path, damage):
    run = tmp_path / "run"
    _write_small_run(run)
    f = run / "timeseries.parquet"
    if damage == "truncate":
        data = f.read_bytes()
        f.write_bytes(data[: len(data) // 2])
    elif damage == "missing":
        f.unlink()
    elif damage == "flip":
        data = bytearray(f.read_bytes())
        data[len(data) // 2] ^= 0xFF
        f.write_bytes(bytes(data))
    elif damage == "no_manifest":
        (run / "manifest.json").unlink()
    else:
        (run / "manifest.json").write_text("{not json")
    assert not R.is_complete(run)
    if damage != "flip":  # a same-size flip is caught by the hash only (read_run skips it)
        with pytest.raises(ValueError, match="not a complete run"):
            R.read_run(run)


def test_rewrite_interrupted_is_not_complete(tmp_path, monkeypatch):
    run = tmp_path / "run"
    _write_small_run(run)
    real_write = R.write_parquet_atomic

    def fail_on_timeseries(df, path, prov):
        if os.path.basename(path) == R.TIMESERIES_FILE:
            raise OSError("killed")
        return real_write(df, path, prov)

    monkeypatch.setattr(storage, "write_parquet_atomic", fail_on_timeseries)  # write_run's
    with pytest.raises(OSError, match="killed"):
        _write_small_run(run)
    assert not (run / "manifest.json").exists()
    assert not R.is_complete(run)
    assert _tmp_leftovers(run) == []


def test_streaming_summary_equals_the_full_history_reference():
    """Chunk by chunk (3 uneven chunks) = the whole-history functions, where nothing
    diverges; convergence times included (trailing runs across chunk borders)."""
    rng = np.random.default_rng(5)
    n, nt, q = 40, 23, 4
    err = rng.normal(size=(n, nt, q)) * np.linspace(2.0, 0.1, nt)[None, :, None]
    sig = np.abs(rng.normal(size=(n, nt, q)))
    nees = rng.chisquare(q, size=(n, nt))
    t = np.arange(1, nt + 1) * 0.5
    thr = np.array([0.5, 1.0, np.nan, 0.2])
    acc = R.StreamingSummary(n, ["a_x", "a_y", "a_z", "b_x"], q, thr)
    for sl in (slice(0, 5), slice(5, 17), slice(17, nt)):
        acc.add(t[sl], err[:, sl], sig[:, sl], nees[:, sl], np.zeros((n, sl.stop - sl.start),
                                                                     dtype=bool))
    out = acc.finish()
    np.testing.assert_array_equal(out["t_s"], t)
    ref = R.ensemble_stats(err, sig)
    for k in ref:
        np.testing.assert_allclose(out["stats"][k], ref[k], rtol=1e-12)
    ref_nees = R.nees_summary(nees, dof=q)
    for k in ("mean", "lo", "hi", "n"):
        np.testing.assert_allclose(out["nees"][k], ref_nees[k], rtol=1e-12)
    np.testing.assert_array_equal(out["convergence_time_s"], R.convergence_time(t, err, thr))
    np.testing.assert_array_equal(out["final_error"], err[:, -1])
    assert not out["diverged"].any()


def test_streaming_summary_drops_a_realisation_from_the_chunk_where_it_diverges():
    n, q = 5, 2
    err = np.ones((n, 6, q)) * 0.1
    err[3, 4:] = np.nan
    flag = np.zeros((n, 6), dtype=bool)
    flag[3, 4:] = True
    acc = R.StreamingSummary(n, ["a_x", "a_y"], q, 1.0)
    for sl in (slice(0, 3), slice(3, 6)):
        acc.add(np.arange(sl.start, sl.stop) + 1.0, err[:, sl], err[:, sl], np.ones((n, 3)),
                flag[:, sl])
    out = acc.finish()
    assert out["diverged"].tolist() == [False, False, False, True, False]
    assert out["stats"]["n_valid"][:3].min() == 5 and out["stats"]["n_valid"][3:].max() == 4
    assert np.isfinite(out["stats"]["rms"]).all()
