"""Strict inputs: every kind of bad value stops ``python -m tacmc`` before any compute with
exit status 2 and one stderr line naming the key and what is allowed, writing nothing.

The cases run through :func:`tacmc.cli.app.entry` in this process (the same preflight as the
command line, without a JAX start-up per case); ``test_cli.py`` runs a few of them as real
subprocesses.
"""

import pytest

from tacmc.cli import app as cli

# (kind, command-line arguments, the key the message names, what it says is allowed)
CASES = [
    ("wrong type: text for a number", "chain.duration_s=abc", "chain.duration_s", "a number"),
    ("wrong type: fraction for an integer", "mc.n_realisations=2.5", "mc.n_realisations",
     "an integer"),
    ("wrong type: not a bool", "filter.lever_arm_compensation=maybe",
     "filter.lever_arm_compensation",
     "true or false"),
    ("wrong type: bool for an integer", "mc.n_realisations=true", "mc.n_realisations",
     "an integer"),
    ("wrong type: text for a vector", "chain.errors.mu_arcmin=abc", "chain.errors.mu_arcmin",
     "a list of numbers"),
    ("wrong type: text inside a vector", "chain.errors.lever_arm_m=[1,a,3]",
     "chain.errors.lever_arm_m[1]", "a list of numbers"),
    ("null", "chain.duration_s=null", "chain.duration_s", "> 0"),
    ("NaN", "chain.duration_s=nan", "chain.duration_s", "finite number > 0"),
    ("infinity", "chain.errors.delay_s=inf", "chain.errors.delay_s", "finite number >= 0"),
    ("negative σ (flexure)", "chain.errors.flexure_sigma_arcmin=[1,-1,1]",
     "chain.errors.flexure_sigma_arcmin[1]", ">= 0"),
    ("negative σ (aiding noise)", "chain.master.aiding_vel_noise_mps=-0.01",
     "chain.master.aiding_vel_noise_mps", ">= 0"),
    ("zero time constant", "chain.errors.flexure_tau_s=[60,0,60]", "chain.errors.flexure_tau_s",
     "> 0"),
    ("vector of the wrong length", "chain.errors.lever_arm_m=[1,2]", "chain.errors.lever_arm_m",
     "list of 3"),
    ("unknown filter (group)", "filter=pf", "filter",
     "['fmkf', 'kf', 'nnkf', 'ssukf', 'ukf']"),
    ("unknown filter (value)", "filter.name=pf", "filter.name",
     "['fmkf', 'kf', 'nnkf', 'ssukf', 'ukf']"),
    ("empty matching set (text)", "filter.matching=", "filter.matching", "'vel_rate'"),
    ("empty matching set (list)", "filter.matching=[]", "filter.matching", "'vel_rate'"),
    ("unknown matching", "matching=vel_speed", "matching", "'vel_att'"),
    ("filter rate not dividing the IMU rate", "chain.filter_rate_hz=30", "chain.filter_rate_hz",
     "[1, 2, 4, 5, 10, 20, 25, 50, 100]"),
    ("filter rate above the IMU rate", "chain.filter_rate_hz=200", "chain.filter_rate_hz",
     "must divide chain.sensors.imu_rate_hz"),
    ("zero IMU rate", "chain.sensors.imu_rate_hz=0", "chain.sensors.imu_rate_hz", "> 0"),
    ("duration not a whole number of epochs", "chain.duration_s=10.05", "chain.duration_s",
     "whole number"),
    ("storage step not a whole number of epochs", "filter.store_every_s=0.15",
     "filter.store_every_s", "whole number"),
    ("chunk not dividing the duration", "filter.chunk_s=7", "filter.chunk_s", "must divide"),
    ("rate matching, platform master (no body rate)", "master=platform matching=vel_rate",
     "filter.matching", "vel or vel_att"),
    ("specific-force matching, platform master", "master=platform matching=rate_sf",
     "filter.matching", "vel or vel_att"),
    ("paper rate H without a rate channel", "filter.rate_h=paper matching=vel_att",
     "filter.rate_h", "filter.rate_h=nominal"),
    ("integrated model without a velocity or specific-force channel",
     "model=integrated matching=rate",
     "filter.model", "model=rigid"),
    ("unknown key (typo)", "chain.duratoin_s=3", "chain.duratoin_s", "'duration_s'"),
    ("unknown key (added with +)", "+chain.foo=1", "chain.foo", "'duration_s'"),
    ("unknown top-level key", "foo=1", "foo", "'chain'"),
    ("schema key deleted", "~chain.duration_s", "chain.duration_s", "set a value"),
    ("unknown sensor preset", "chain.sensors.slave_imu=nope", "chain.sensors.slave_imu",
     "'tactical'"),
    ("unknown mc preset", "mc=nope", "mc", "['default', 'smoke']"),
    ("no realisations", "mc.n_realisations=0", "mc.n_realisations", ">= 1"),
    ("negative seed", "mc.seed=-1", "mc.seed", "[0, 2**63 - 1]"),
    ("seed beyond 64 bits", "mc.seed=18446744073709551616", "mc.seed", "[0, 2**63 - 1]"),
    ("seed key that is not used", "chain.seed=5", "chain.seed", "unknown key"),
    ("unknown filter", "filter.name=ekf", "filter.name", "must be one of ['fmkf', "),
    ("option of another filter", "filter=ukf +filter.options.w0=0.5", "filter.options.w0",
     "allowed keys: ['alpha', 'beta', 'kappa']"),
    ("unknown matching channel", "filter.channels=[velocity,speed]", "filter.channels",
     "['attitude', 'rate', 'specific_force', 'velocity']"),
    ("more realisations than memory holds", "mc.n_realisations=100000000", "mc.n_realisations",
     "at most"),
    ("latitude out of range", "chain.motion.lat_deg=95", "chain.motion.lat_deg", "±89"),
    ("speed while moored", "chain.motion.speed_mps=5", "chain.motion.speed_mps",
     "chain.motion.kind=moored"),
    ("delay beyond the delay line", "chain.errors.delay_s=0.5", "chain.errors.delay_s",
     "chain.errors.max_delay_s"),
    ("convergence threshold zero", "filter.converged_arcmin=0", "filter.converged_arcmin",
     "> 0"),
    ("large-misalignment model with the linear KF", "filter=kf filter.misalignment=large",
     "filter.misalignment", "sigma-point filter"),
    ("sigma points beyond 180° of attitude",
     "filter=ukf chain.slave_att_error_deg=[0,0,90]", "filter.options.alpha",
     "a smaller filter.options.alpha"),
    ("NN-aided KF without its weights file",
     "filter=nnkf filter.options.weights=/nonexistent.npz", "filter.options.weights",
     "python -m tacmc.cli.train_nnkf"),
    ("NN-aided KF weights for another matching",
     "filter=nnkf matching=vel_att filter.options.weights=nnkf_weights/vel_rate.npz",
     "filter.options.weights", "retrain"),
    ("unknown feedback", "filter.feedback=half", "filter.feedback", "['closed', 'open']"),
    ("sweep syntax without -m", "mc.n_realisations=1,2", "mc.n_realisations", "-m"),
    ("empty run directory", "hydra.run.dir=", "hydra.run.dir", "a directory path"),
    ("unparsable override", "chain.duration_s=[1,", "chain.duration_s", "key=value"),
    ("bad value in a later sweep cell", "-m chain.filter_rate_hz=10,30", "chain.filter_rate_hz",
     "sweep cell #1"),
    ("unwritable output directory", "hydra.run.dir={blocked}/run", "hydra.run.dir",
     "not a directory"),
    ("unwritable sweep directory", "-m matching=vel,vel_att hydra.sweep.dir={blocked}/sweep",
     "hydra.sweep.dir", "not a directory"),
    ("sweep cells sharing one folder", "-m mc.seed=1,2,3 hydra.sweep.subdir=cell",
     "hydra.sweep.subdir", "cells #0 (mc.seed=1) and #1 (mc.seed=2) would both write"),
    ("sweep cells sharing a folder by interpolation",
     "-m mc.seed=1,2 chain.duration_s=2,4 hydra.sweep.subdir=d${{chain.duration_s}}",
     "hydra.sweep.subdir", "#0 (mc.seed=1 chain.duration_s=2) and #2 (mc.seed=2 chain"),
    ("a sweep cell in the sweep folder itself", "-m mc.seed=1 hydra.sweep.subdir=.",
     "hydra.sweep.subdir", "holds the sweep folder"),
    ("a sweep cell in the sweep's dataset folder", "-m mc.seed=1,2 hydra.sweep.subdir="
     "dataset/${{hydra.job.num}}", "hydra.sweep.subdir", "dataset folder"),
    ("an empty sweep", "-m mc.seed=range(0,0)", "-m mc.seed=range(0,0): the sweep has no cells",
     "at least one value"),
    ("μ spread beyond the small-angle models", "chain.errors.mu_sigma_arcmin=[800,0,0]",
     "chain.errors.mu_sigma_arcmin", "up to 1800′"),
    # the delay line sized from max_delay_s is part of the memory check
    ("a delay line no memory holds", "chain.errors.max_delay_s=1e7",
     "chain.errors.max_delay_s", "at most about"),
    ("a timeseries table no memory holds", "chain.duration_s=6e8", "filter.store_every_s",
     "at least"),
    ("an output folder name longer than the file system allows",
     "hydra.run.dir={blocked}_x/" + "n" * 300, "hydra.run.dir", "longer than the"),
    ("an output folder that is a dangling symbolic link", "hydra.run.dir={dangling}",
     "hydra.run.dir", "which does not exist"),
    # values the models are known not to hold for
    ("μ of 179°", "chain.errors.mu_arcmin=[0,0,10740]", "chain.errors.mu_arcmin",
     "small angle"),
    ("flexure σ of 10⁴′", "chain.errors.flexure_sigma_arcmin=[1e4,1e4,1e4]",
     "chain.errors.flexure_sigma_arcmin", "up to 1800′"),
    ("lever arm of 10⁶ m", "chain.errors.lever_arm_m=[1e6,0,0]", "chain.errors.lever_arm_m",
     "at most 10000 m"),
    ("linear KF at a right-angle initial attitude error",
     "filter=kf chain.slave_att_error_deg=[0,0,120]", "chain.slave_att_error_deg",
     "filter=ukf"),
    ("a delay line longer than the run", "chain.duration_s=10 filter.chunk_s=10 "
     "chain.errors.delay_s=0.1 chain.errors.max_delay_s=20", "chain.errors.max_delay_s",
     "nothing would be estimated"),
    # --config-dir: the same preflight as the package's own configs
    ("garbage YAML as the primary config of --config-dir",
     "--config-dir={confdir} --config-name=garbage", "{confdir}/garbage.yaml, line 2",
     "not a YAML config"),
    ("garbage YAML in a group of --config-dir", "--config-dir={confdir} scenario=broken",
     "{confdir}/scenario/broken.yaml", "not a YAML config"),
    ("an unknown key in a group file of --config-dir", "--config-dir={confdir} scenario=typo",
     "chain.duratoin_s: unknown key (set in the config file scenario/typo.yaml)",
     "'duration_s'"),
    ("a bad value with --config-dir", "--config-dir={confdir} matching=myvel "
     "chain.duration_s=abc", "chain.duration_s", "a number"),
    ("a bad later sweep cell with --config-dir", "--config-dir={confdir} -m "
     "matching=myvel,vel chain.filter_rate_hz=10,30", "chain.filter_rate_hz", "sweep cell #1"),
    ("no such --config-dir", "--config-dir={confdir}/nope", "--config-dir", "no such directory"),
    ("a primary config of --config-dir without the schema",
     "--config-dir={confdir} --config-name=noschema", "--config-name=noschema",
     "tacmc_schema"),
    ("a primary config of --config-dir that is a list",
     "--config-dir={confdir} --config-name=alist", "--config-name=alist", "YAML mapping"),
    ("master-bias states without a rate row", "filter.master_bias_states=true matching=vel",
     "filter.master_bias_states", "a matching with rate"),
]


def _config_dir(root):
    """A user's config folder: a matching of its own, and broken files."""
    conf = root / "myconf"
    (conf / "matching").mkdir(parents=True)
    (conf / "scenario").mkdir()
    (conf / "matching" / "myvel.yaml").write_text(
        "# @package _global_\nfilter:\n  matching: vel\n  channels: [velocity]\n")
    (conf / "scenario" / "broken.yaml").write_text('chain:\n  duration_s: "abc\n')
    (conf / "scenario" / "typo.yaml").write_text("# @package _global_\nchain:\n  duratoin_s: 3\n")
    (conf / "garbage.yaml").write_text("chain: [unclosed\n  x: : :\n")
    (conf / "noschema.yaml").write_text("chain:\n  duration_s: 5\n")
    (conf / "alist.yaml").write_text("- just\n- a list\n")
    return conf


def run_bad(args: str, tmp_path, capsys):
    """Run ``python -m tacmc ARGS`` in-process; return (exit code, stderr lines, files)."""
    blocked = tmp_path / "a_file"
    blocked.write_text("not a directory\n")
    conf = _config_dir(tmp_path)
    dangling = tmp_path / "link"
    dangling.symlink_to(tmp_path / "nowhere")
    argv = args.format(blocked=blocked, confdir=conf, dangling=dangling).split()
    if not any(a.startswith("hydra.run.dir") or a.startswith("hydra.sweep.dir") for a in argv):
        argv.append(f"hydra.{'sweep' if '-m' in argv else 'run'}.dir={tmp_path / 'out'}")
    with pytest.raises(SystemExit) as e:
        cli.entry(argv)
    err = capsys.readouterr().err
    files = sorted(p.name for p in tmp_path.rglob("*")
                   if p not in (blocked, conf, dangling) and conf not in p.parents)
    return e.value.code, err.splitlines(), files


def _choice_keys(obj, prefix):
    """(dotted key, object, field) of every text field of a config dataclass tree."""
    import dataclasses

    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            yield from _choice_keys(v, f"{prefix}{f.name}.")
        elif isinstance(v, str):
            yield f"{prefix}{f.name}", obj, f.name


def _every_choice_key():
    from tacmc.schema import Study

    return [k for k, _, _ in _choice_keys(Study(), "")]


@pytest.mark.parametrize("key", _every_choice_key())
def test_every_text_setting_refuses_a_value_it_does_not_know(key):
    """Each text (choice) key of the chain and the filter, set to a value no part of tacmc
    knows, is refused naming that key — whatever key a later schema adds (the table above
    holds the kinds chosen by hand; this covers every choice key of the schema)."""
    from tacmc.mc.study import validate_study
    from tacmc.schema import ConfigError, Study

    study = Study()
    obj, name = next((o, n) for k, o, n in _choice_keys(study, "") if k == key)
    setattr(obj, name, "no_such_choice")
    with pytest.raises(ConfigError) as e:
        validate_study(study)
    assert str(e.value).startswith(f"{key}="), str(e.value)


@pytest.mark.parametrize("kind,args,key,allowed", CASES, ids=[c[0] for c in CASES])
def test_bad_input_stops_with_one_line_naming_key_and_allowed(kind, args, key, allowed,
                                                              tmp_path, capsys):
    code, lines, files = run_bad(args, tmp_path, capsys)
    assert code == 2
    assert len(lines) == 1, lines
    line = lines[0]
    assert line.startswith("tacmc: bad configuration: "), line
    msg = line.removeprefix("tacmc: bad configuration: ")
    assert msg.startswith(key.format(confdir=tmp_path / "myconf")), msg
    assert allowed in msg, msg
    assert files == [], files


def test_good_sweep_passes_the_preflight():
    assert cli.preflight(["-m", "matching=vel_rate,vel_att",
                          "filter.lever_arm_compensation=true,false",
                          "hydra/launcher=tacmc_local"]) == 4
    assert cli.preflight(["--info"]) == 0  # Hydra's own commands are left to Hydra
    assert cli.preflight(["--cfg", "job"]) == 1  # validated as the run it prints


def test_sweep_cells_nested_in_one_another_are_refused(tmp_path):
    """A cell writing inside another cell's folder hides it from every later gather (a run
    directory is not searched further): refused like two cells in one folder."""
    from omegaconf import OmegaConf

    master = OmegaConf.create({"hydra": {"sweep": {"dir": str(tmp_path / "s"),
                                                   "subdir": "${x}"}}})
    cells = [(["x=a"], None), (["x=b"], None), (["x=a/b"], None)]
    dirs = [tmp_path / "s" / "a", tmp_path / "s" / "b", tmp_path / "s" / "a" / "b"]
    with pytest.raises(cli.ConfigError, match=r"^hydra.sweep.subdir='\$\{x\}': sweep cell #2 "
                       r"\(x=a/b\) would write .*inside the folder .* of sweep cell #0 \(x=a\)"):
        cli.check_cell_dirs(master, cells, dirs)
    cli.check_cell_dirs(master, cells[:2], dirs[:2])  # side by side: fine


@pytest.mark.parametrize("swept", ["mc.seed=1,1", "filter=kf,kf matching=vel,vel_rate"])
def test_the_same_cell_twice_in_a_sweep_is_refused(swept, tmp_path):
    """Two cells with the same whole configuration would compute the same study twice and
    put every realisation twice in the sweep's dataset: refused at the preflight, naming
    both cells; nothing is written."""
    with pytest.raises(cli.ConfigError, match=r"^sweep cells #\d .* and #\d .* are the same "
                                              r"study") as e:
        cli.preflight(["-m", *swept.split(), "chain.duration_s=1",
                       f"hydra.sweep.dir={tmp_path / 's'}"])
    assert "\n" not in str(e.value) and not (tmp_path / "s").exists()
    assert cli.preflight(["-m", "mc.seed=1,2", "chain.duration_s=1",
                          f"hydra.sweep.dir={tmp_path / 's'}"]) == 2


@pytest.mark.parametrize("marker", ["sweep.json", "multirun.yaml"])
def test_a_single_run_into_a_sweep_folder_is_refused(marker, tmp_path):
    """hydra.run.dir naming a sweep's folder would put a run's tables at the sweep's top,
    after which tacmc.load, gather and report see a run, not the sweep's cells."""
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    (sweep / marker).write_text("{}")
    with pytest.raises(cli.ConfigError, match=rf"^hydra.run.dir=.*a sweep folder \(it holds "
                                              rf"{marker}\)") as e:
        cli.preflight(["chain.duration_s=1", f"hydra.run.dir={sweep}"])
    assert "\n" not in str(e.value) and sorted(p.name for p in sweep.iterdir()) == [marker]


def test_the_preflight_bounds_the_work_and_the_sway_memory(tmp_path):
    """A sway spectrum of 10⁷ components per axis would need its parameters in memory for
    every realisation (172 GiB at 256): refused naming the key; an IMU loop of hours is
    said with its estimate before it runs (it used to start and sit at 0 %)."""
    with pytest.raises(cli.ConfigError, match=r"^chain.motion.sway_components=10000000: the "
                                              r"sway's parameters of 256 realisations"):
        cli.preflight(["chain.motion.sway=spectrum", "chain.motion.sway_components=10000000",
                       f"hydra.run.dir={tmp_path / 'r'}"])
    said = []
    # 1024 × 6000 s × 100 kHz: 6e11 realisation-steps, hours on any machine of < 60 cores
    assert cli.preflight(["chain.sensors.imu_rate_hz=100000", "mc.n_realisations=1024",
                          "chain.duration_s=6000", f"hydra.run.dir={tmp_path / 'r'}"],
                         warn=said.append) == 1
    hours = [w for w in said if "realisation-steps of the IMU loop" in w]
    assert len(hours) == 1 and "chain.sensors.imu_rate_hz=100000" in hours[0], said
    assert not (tmp_path / "r").exists()
    said.clear()
    cli.preflight([f"hydra.run.dir={tmp_path / 'r'}"], warn=said.append)  # the default
    assert not any("IMU loop" in w for w in said), said


def test_cfg_job_is_validated_as_the_run_is(tmp_path):
    """--cfg job printed a configuration the run would refuse (a NaN duration) with exit 0:
    it is validated as the run's, and makes no output folder."""
    with pytest.raises(cli.ConfigError, match=r"^chain.duration_s=nan: must be a finite"):
        cli.preflight(["--cfg", "job", "chain.duration_s=nan",
                       f"hydra.run.dir={tmp_path / 'r'}"])
    assert cli.preflight(["--cfg", "job", "mc.n_realisations=3",
                          f"hydra.run.dir={tmp_path / 'r'}"]) == 1
    assert not (tmp_path / "r").exists()
