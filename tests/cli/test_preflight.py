"""The preflight at scale and at its edges: every cell composed as Hydra composes it, with one
Hydra composition per choice of config groups (not one per cell); warnings for values the
models barely hold for, once per kind."""

import time

import pytest
from omegaconf import OmegaConf

from tacmc.cli import app


def _master_and_loader(argv):
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.types import RunMode

    ctx = initialize_config_dir(config_dir=app.CONF_DIR, version_base=None, job_name="app")
    ctx.__enter__()
    loader = GlobalHydra.instance().config_loader()
    parser = OverridesParser.create(config_loader=loader)
    master = loader.load_configuration("config", argv, RunMode.MULTIRUN)
    return ctx, loader, parser, master


def test_each_cell_is_composed_exactly_as_hydra_composes_it(tmp_path):
    """Group choices, plain values, an added key, a list and an interpolated subdir: each
    cell equals Hydra's own ``load_sweep_config`` of its overrides, Hydra node included."""
    argv = ["matching=vel_rate,vel_att", "filter=kf,ukf", "mc.seed=3,4",
            "chain.errors.lever_arm_m=[1,2,3]", "chain.duration_s=2,4",
            f"hydra.sweep.dir={tmp_path}", "hydra.sweep.subdir=${hydra.job.override_dirname}"]
    ctx, loader, parser, master = _master_and_loader(argv)
    try:
        cells = app.sweep_cells(loader, parser, master)
        assert len(cells) == 16
        for ov, cfg in cells:
            want = loader.load_sweep_config(master, list(ov))
            got_c = OmegaConf.to_container(cfg, resolve=False)
            want_c = OmegaConf.to_container(want, resolve=False)
            assert got_c == want_c, ov
            assert OmegaConf.get_type(cfg) is OmegaConf.get_type(want)
    finally:
        ctx.__exit__(None, None, None)


def test_a_seed_sweep_composes_once_per_choice_of_groups(tmp_path, monkeypatch):
    """60 seeds × 2 matchings: Hydra composes 2 configurations, not 120, and every cell is
    still checked (a bad seed in the last cell is named)."""
    from hydra._internal.config_loader_impl import ConfigLoaderImpl

    calls = []
    orig = ConfigLoaderImpl.load_sweep_config

    def counting(self, master, overrides):
        calls.append(list(overrides))
        return orig(self, master, overrides)

    monkeypatch.setattr(ConfigLoaderImpl, "load_sweep_config", counting)
    argv = ["-m", "mc.seed=range(0,60)", "matching=vel_rate,vel_att",
            f"hydra.sweep.dir={tmp_path / 's'}"]
    t0 = time.perf_counter()
    assert app.preflight(argv) == 120
    print(f"preflight of 120 cells: {time.perf_counter() - t0:.2f} s")
    assert len(calls) == 2, calls
    with pytest.raises(app.ConfigError, match=r"^mc.seed=-1: .*\(sweep cell #3: mc.seed=-1"):
        app.preflight(["-m", "mc.seed=0,1,2,-1", f"hydra.sweep.dir={tmp_path / 't'}"])


def test_implausible_values_warn_once_naming_key_and_cells(tmp_path):
    said = []
    n = app.preflight(["-m", "chain.errors.lever_arm_m=[600,0,0]", "mc.seed=1,2,3",
                       "chain.errors.mu_arcmin=[0,0,20],[0,0,600]",
                       f"hydra.sweep.dir={tmp_path / 's'}"], warn=said.append)
    assert n == 6
    assert len(said) == 2, said
    arm = next(w for w in said if w.startswith("chain.errors.lever_arm_m=[600,0,0]"))
    assert "longer than any ship" in arm and "(sweep cells #0, #1, #2, #3, #4, #5)" in arm
    mu = next(w for w in said if w.startswith("chain.errors.mu_arcmin=[0,0,600]"))
    assert "first-order" in mu and "(sweep cells #1, #3, #5)" in mu  # the last key varies fastest
    said.clear()
    app.preflight(["scenario=moored_large_heading", f"hydra.run.dir={tmp_path / 'r'}"],
                  warn=said.append)
    assert len(said) == 1 and said[0].startswith("chain.slave_att_error_deg=[0,0,30]")
    assert "linear small-angle model" in said[0] and "filter=ukf" in said[0]
    said.clear()
    app.preflight(["scenario=moored_large_heading", "filter=ukf",
                   f"hydra.run.dir={tmp_path / 'r'}"], warn=said.append)
    assert said == []  # the nonlinear model is meant for it
    assert list(tmp_path.iterdir()) == []  # the preflight writes nothing


def test_warnings_are_printed_on_stderr_by_the_command(tmp_path, capsys):
    app.preflight(["chain.errors.lever_arm_m=[0,700,0]", f"hydra.run.dir={tmp_path / 'r'}"])
    err = capsys.readouterr().err.splitlines()
    assert err == ["tacmc: warning: chain.errors.lever_arm_m=[0,700,0]: a lever arm of 700 m, "
                   "longer than any ship (500 m)"]


def test_a_specific_force_row_without_its_states_is_flagged(tmp_path):
    said = []
    run_dir = f"hydra.run.dir={tmp_path / 'r'}"
    for argv in (["matching=vel_sf"], ["matching=rate_sf"],
                 ["model=rigid_bias", "matching=vel_rate"]):
        said.clear()
        app.preflight(argv + [run_dir], warn=said.append)  # model=honest: all three
        assert said == [], (argv, said)
    cases = {("model=rigid_bias", "matching=vel_sf"): ["filter.model=integrated",
                                                      "master_accel_bias_states"],
             ("model=rigid", "matching=rate_sf"): ["filter.model=integrated",
                                                   "filter.bias_states=true"],
             ("model=integrated_bias", "matching=vel_sf"): ["master_accel_bias_states"],
             ("filter.shared_noise=none", "matching=vel_sf"): ["filter.shared_noise=all"]}
    for argv, lacks in cases.items():
        said.clear()
        app.preflight([*argv, run_dir], warn=said.append)
        assert len(said) == 1, (argv, said)
        assert said[0].startswith(f"filter.matching={argv[-1].split('=')[1]!r}: the "
                                  "specific-force row is consistent only with"), said
        for key in lacks:
            assert key in said[0], (argv, key, said)
        assert said[0].endswith("do not trust its σ")


def test_the_attitude_row_left_out_beside_the_increment_row_is_said(tmp_path):
    run_dir = f"hydra.run.dir={tmp_path / 'r'}"
    said = []
    app.preflight(["matching=vel_rate_att", run_dir], warn=said.append)
    assert len(said) == 1 and "the attitude row is not used" in said[0], said
    said.clear()
    app.preflight(["matching=vel_rate_att", "filter.rate_h=nominal", run_dir], warn=said.append)
    assert said == [], said


def test_shared_gyro_noise_beside_the_nominal_rate_row_is_flagged(tmp_path):
    """rate_sf with shared_noise=all diverged in every realisation (measured); the increment
    row, which carries its own cross-covariance, is not flagged."""
    run_dir = f"hydra.run.dir={tmp_path / 'r'}"
    said = []
    app.preflight(["matching=rate_sf", "filter.shared_noise=all", run_dir], warn=said.append)
    assert len(said) == 1 and said[0].startswith("filter.shared_noise='all' with the nominal "
                                                 "rate row"), said
    for argv in (["filter.shared_noise=all"],  # vel_rate: the increment row
                 ["matching=vel_sf"], ["matching=rate_sf"]):
        said.clear()
        app.preflight([*argv, run_dir], warn=said.append)
        assert said == [], (argv, said)

