"""A sweep cell that differs only in numbers reuses the compiled program (tacmc.mc.programs).

The configuration's numbers reach the engine's programs as arguments; what shapes the
program (rates, durations, chunking, delay-line capacity, model choices, zero against
non-zero delay) stays compiled in. These tests pin which keys are numbers, that a reused
program really computes with the new numbers, and that nothing recompiles.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import fields, is_dataclass

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tacmc import filters
from tacmc import schema as config
from tacmc.mc import engine, programs

# Keys that shape the compiled program, and why (docs/speed.md: "What still recompiles").
STRUCTURAL = {
    "chain.sensors.imu_rate_hz": "IMU steps per epoch (a loop length)",
    "chain.filter_rate_hz": "IMU steps per epoch, filter interval",
    "chain.duration_s": "number of chunks (the host loop), not the program",
    "chain.errors.max_delay_s": "delay-line capacity (an array shape)",
    "filter.store_every_s": "epochs per stored sample (a loop length)",
    "filter.chunk_s": "epochs per chunk (a loop length)",
}

# Keys whose zero (no delay, moored) leaves parts out of the program; non-zero values are
# arguments like any other number.
ZERO_OR_NOT = ("chain.errors.delay_s", "chain.errors.delay_jitter_s", "chain.motion.speed_mps")


def _numbers(obj, prefix=""):
    """(key, value) of every float or list-of-floats field of a config dataclass tree."""
    for f in fields(obj):
        v = getattr(obj, f.name)
        if is_dataclass(v):
            yield from _numbers(v, f"{prefix}{f.name}.")
        elif isinstance(v, dict):  # filter.options
            for k, x in v.items():
                if isinstance(x, float):
                    yield f"{prefix}{f.name}.{k}", x
        elif isinstance(v, float) or (isinstance(v, list) and v
                                      and all(isinstance(x, float) for x in v)):
            yield f"{prefix}{f.name}", v


def _walk(study, key):
    """The config object holding ``key`` (dotted, as on the command line)."""
    obj = study
    for p in key.split(".")[:-1]:
        obj = obj[p] if isinstance(obj, dict) else getattr(obj, p)
    return obj


def _set(study, key, value):
    obj, last = _walk(study, key), key.rsplit(".", 1)[-1]
    if isinstance(obj, dict):
        obj[last] = value
    else:
        setattr(obj, last, value)


def _perturbed(study):
    """Every number that is not structural moved by a few per cent (valid values kept)."""
    s = copy.deepcopy(study)
    for key, v in _numbers(study):
        if key in STRUCTURAL or key.endswith((".forgetting", ".w0")):
            continue
        if key in ZERO_OR_NOT and v == 0.0:  # zero against non-zero shapes the program
            continue
        if key.endswith("lat_deg") or key.endswith("range_hz") or key.endswith("range_mrad"):
            new = [x * 1.02 for x in v] if isinstance(v, list) else v * 1.02
        else:
            new = [x * 1.02 + 0.01 for x in v] if isinstance(v, list) else v * 1.02 + 0.01
        _set(s, key, new)
    opts = s.filter.options
    if "forgetting" in opts:
        opts["forgetting"] = study.filter.options["forgetting"] * 0.99
    if "w0" in opts:
        opts["w0"] = study.filter.options["w0"] + 0.01
    return s


def _structure(study):
    """The structures of the engine's two programs (init and chunk) for a study."""
    init_all, chunk = engine.device_programs(engine.build(study), 2)
    ids = jnp.asarray([0, 1], dtype=jnp.int64)
    carry = jax.eval_shape(init_all, jax.random.key(0), ids)
    a, _ = programs.trace(init_all, jax.random.key(0), ids)
    b, _ = programs.trace(chunk, carry, jnp.zeros((), jnp.int64))
    return programs.structure(a), programs.structure(b)


def _study(name="kf", sailing=False, spectrum=False):
    s = engine.Study(chain=config.ChainConfig(duration_s=2.0))
    s.filter.chunk_s = 1.0
    s.filter.name = name
    # the filter's options spelled out, so that their numbers are perturbed too
    s.filter.options = dataclasses.asdict(filters.options(filters.get(name), {}))
    if spectrum:
        s.chain.motion.sway = "spectrum"
    if filters.get(name).large_misalignment:
        s.filter.misalignment = "large"
        if "alpha" in s.filter.options:
            s.filter.options["alpha"] = 0.5
    if sailing:
        m, e = s.chain.motion, s.chain.errors
        m.kind, m.speed_mps, m.heave_amp_m, m.turn_angle_deg, m.turn_start_s = \
            "sailing", 5.0, 1.0, 30.0, 1.0
        e.delay_s, e.delay_jitter_s, e.mu_sigma_arcmin = 0.05, 0.005, [1.0, 1.0, 1.0]
        e.lever_arm_sigma_m = [0.01, 0.01, 0.01]
        s.chain.master.aiding = "velocity"
        s.chain.slave_att_error_deg = [1.0, 1.0, 5.0]
    return s


@pytest.mark.parametrize("name,sailing,spectrum", [("kf", False, False), ("fmkf", True, False),
                                                   ("ukf", True, True), ("ssukf", False, False)])
def test_every_number_is_an_argument_of_the_program(name, sailing, spectrum):
    base = _study(name, sailing, spectrum)
    moved = _perturbed(base)
    assert engine.validate_study(moved)
    ref = _structure(base)
    if _structure(moved) == ref:
        return
    baked = []  # name the keys that are compiled in
    for key, _ in _numbers(base):
        one = copy.deepcopy(base)
        _set(one, key, copy.deepcopy(getattr(_walk(moved, key), key.rsplit(".", 1)[-1])))
        if _structure(one) != ref:
            baked.append(key)
    pytest.fail(f"compiled in as constants (a sweep over them recompiles): {baked}")


def test_a_structural_key_changes_the_program():
    """The comparison can fail: a delay-line capacity is an array shape."""
    base = _study()
    other = copy.deepcopy(base)
    other.chain.errors.max_delay_s = 0.3
    assert _structure(other) != _structure(base)


def test_a_reused_program_computes_with_the_new_numbers():
    """Cell B run after cell A (A's compiled program, B's numbers) equals B run alone, bit
    for bit, and differs from A; the program is compiled once for both."""
    a = _study()
    a.chain.duration_s = 1.0
    b = copy.deepcopy(a)
    b.chain.errors.lever_arm_m = [12.0, 8.0, 5.0]
    b.chain.errors.mu_arcmin = [10.0, -30.0, 5.0]
    b.chain.motion.sway_amp_deg = [8.0, 10.0, 4.0]
    programs._CACHE.clear()
    ra = engine.run(a, 16, progress=False)
    assert len(programs._CACHE) == 2 and not ra["program_reused"]  # init and chunk
    jitted = list(programs._CACHE.values())
    rb = engine.run(b, 16, progress=False)
    assert list(programs._CACHE.values()) == jitted and rb["program_reused"]  # served B
    assert all(programs.traces(p) == 1 for p in jitted)  # each traced and compiled once
    programs._CACHE.clear()
    rb_alone = engine.run(b, 16, progress=False)
    np.testing.assert_array_equal(rb["err"], rb_alone["err"])
    np.testing.assert_array_equal(rb["sigma"], rb_alone["sigma"])
    assert np.max(np.abs(rb["err"] - ra["err"])) > 1e-6


def test_constants_inside_a_nested_jit_are_compiled_in_and_keyed_by_value():
    """A jax.jit inside the traced function keeps its constants in its own sub-program: they
    must make a different program, never a reused one computing with stale numbers."""
    def make(v):
        a = jnp.asarray([v, 2.0, 3.0])
        inner = jax.jit(lambda x: x * a)
        return lambda x: inner(x) + 1.0

    programs._CACHE.clear()
    x = jnp.ones(3)
    p1, c1, reused1 = programs.lifted(make(1.0), x)
    p2, c2, reused2 = programs.lifted(make(5.0), x)
    assert not reused1 and not reused2
    np.testing.assert_array_equal(p2(c2, x), [6.0, 3.0, 4.0])
    p3, c3, reused3 = programs.lifted(make(5.0), x)
    assert reused3
    np.testing.assert_array_equal(p3(c3, x), [6.0, 3.0, 4.0])
