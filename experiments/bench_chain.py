"""Benchmark of the physical chain: truth, sensors and strapdowns, stage by stage.

    python experiments/bench_chain.py [--n 1000] [--duration 600] [--repeats 3]

Times, for N realisations × T s at the IMU rate of the default config (100 Hz), three
nested programs measured side by side in one run: (1) truth + flexure (inverse
mechanisation of master and slave), (2) + both IMU error models (with their RNG),
(3) the whole chain (+ both strapdowns, delay line), each jit-compiled once (compile time
reported separately) and run ``repeats`` times; the median wall time and the
realisation-steps per second (N × T × f_IMU / time) are printed and written to
``bench_results/chain.json``. Only final states leave the device, so memory is bounded.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

# isort: off
import tacmc  # first: sets the host device count and x64 before JAX starts
import jax
import jax.numpy as jnp

from tacmc import batch, chain, config, flexure, imu_truth, sensors
# isort: on


def _stage_fn(ch: chain.Chain, stage: str):
    """fn(key) -> final state of one realisation for a stage of the chain."""
    cfg = ch.cfg
    h = ch.h
    if stage == "chain":
        return lambda k: ch.run(k)[0].slave_ins

    ec = cfg.errors
    fp = flexure.FlexureParams(jnp.asarray(ec.flexure_sigma_arcmin) * tacmc.units.ARCMIN,
                               jnp.asarray(ec.flexure_tau_s, dtype=jnp.float64))
    disc = flexure.discretise(fp, h)
    r0 = jnp.asarray(ec.lever_arm_m, dtype=jnp.float64)
    m_spec = sensors.preset(cfg.sensors.master_imu)
    s_spec = sensors.preset(cfg.sensors.slave_imu)
    n_imu = sensors.n_normals()

    def fn(key):
        real = ch.draw(key)
        c0 = ch.init(real)

        def epoch(carry, j):
            z = jax.random.normal(jax.random.fold_in(real.noise_key, j),
                                  (ch.steps_per_epoch, 6 + 2 * n_imu))

            def step(c, zz):
                k, node, fl, mi, si, acc = c
                fl1 = flexure.step(disc, fl, zz[:6].reshape(3, 2))
                inc = imu_truth.interval(real.motion, real.mount, r0, ec.flexure_lever_arm,
                                         node, k * h, h, fl.theta, fl.theta_dot, fl1.theta,
                                         fl1.theta_dot)
                if stage == "truth":
                    acc = acc + inc.dtheta_s + inc.dv_m
                else:
                    a, b, mi = sensors.measure(m_spec, real.master_errors, mi, inc.dtheta_m,
                                               inc.dv_m, h, zz[6:6 + n_imu])
                    c_, d, si = sensors.measure(s_spec, real.slave_errors, si, inc.dtheta_s,
                                                inc.dv_s, h, zz[6 + n_imu:])
                    acc = acc + a + b + c_ + d
                return (k + 1, inc.end, fl1, mi, si, acc), None

            return jax.lax.scan(step, carry, z)[0], None

        carry = (c0.k, c0.node, c0.flex, c0.master_imu, c0.slave_imu, jnp.zeros(3))
        return jax.lax.scan(epoch, carry, jnp.arange(ch.n_epochs))[0][-1]

    return fn


def scan_stacking_check(n_steps=(30_000, 60_000, 120_000)) -> dict:
    """A scan that stacks a small (24-byte) output per step, at doubling lengths: jaxlib
    ≥ 0.11.1 made this quadratic (DESIGN.md §5); the pinned 0.10.2 must stay linear."""
    out = {}
    for n_s in n_steps:
        f = jax.jit(lambda x, n_s=n_s: jax.lax.scan(lambda c, _: (c * 0.999 + 1.0, c), x,
                                                    None, length=n_s)[1])
        x = jnp.ones(3)
        jax.block_until_ready(f(x))
        t0 = time.perf_counter()
        for _ in range(5):
            jax.block_until_ready(f(x))
        out[n_s] = (time.perf_counter() - t0) / 5
    ks = list(out)
    ratios = [out[b] / out[a] for a, b in zip(ks, ks[1:], strict=False)]
    print("scan stacking, doubling T: " + ", ".join(f"{k}: {v * 1e3:.2f} ms" for k, v in
                                                    out.items())
          + f"; ratios {', '.join(f'{r:.2f}' for r in ratios)} (linear = 2)", flush=True)
    return {"times_s": out, "doubling_ratios": ratios}


def bench(n: int, duration: float, repeats: int) -> dict:
    cfg = config.ChainConfig(duration_s=duration)
    ch = chain.build(cfg)
    steps = n * duration * cfg.sensors.imu_rate_hz
    ids = batch.blocks_for(range(n))
    print(f"block {batch.BLOCK}, {len(ids)} blocks")
    base = jax.random.key(0)
    rows = {}
    for stage in ("truth", "truth+sensors", "chain"):
        fn = _stage_fn(ch, "truth" if stage == "truth" else
                       "sensors" if stage == "truth+sensors" else "chain")
        jitted = jax.jit(lambda k, fn=fn: batch.map_blocks(fn, k, ids))
        t0 = time.perf_counter()
        compiled = jitted.lower(base).compile()
        compile_s = time.perf_counter() - t0
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(base))
            times.append(time.perf_counter() - t0)
        med = statistics.median(times)
        rows[stage] = {"compile_s": compile_s, "median_s": med, "times_s": times,
                       "realisation_steps_per_s": steps / med}
        print(f"{stage:15s} compile {compile_s:6.1f} s  run median {med:7.2f} s "
              f"({steps / med / 1e6:6.2f} M realisation-steps/s)", flush=True)
    # (4) the whole study: chain + 15-state KF at 10 Hz, through the engine (every device)
    from tacmc import engine

    study = engine.Study(chain=config.ChainConfig(duration_s=duration))
    study.filter.chunk_s = min(60.0, duration)
    runs = [engine.run(study, n, progress=False) for _ in range(max(repeats, 1) + 1)]
    r, first = runs[-1], runs[0]
    times = [x["wall_s"] for x in runs[1:]]  # the first run compiles (or loads the cache)
    med = statistics.median(times)
    rows["chain+filter"] = {"median_s": med, "times_s": times, "devices": r["devices"],
                            "first_chunk_s": first["first_chunk_s"],
                            "realisation_steps_per_s": steps / med,
                            "filter_epochs_per_s": n * duration * cfg.filter_rate_hz / med}
    print(f"{'chain+filter':15s} (engine, {r['devices']} device(s)) first run "
          f"{first['wall_s']:6.1f} s, then median {med:7.2f} s ({steps / med / 1e6:6.2f} M "
          f"realisation-steps/s)", flush=True)
    stacking = scan_stacking_check()
    return {"n": n, "duration_s": duration, "imu_rate_hz": cfg.sensors.imu_rate_hz,
            "scan_stacking": stacking,
            "realisation_steps": steps, "devices": jax.device_count(),
            "backend": jax.default_backend(), "jax": jax.__version__,
            "cpu_count": os.cpu_count(), "stages": rows}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000, help="realisations")
    ap.add_argument("--duration", type=float, default=600.0, help="simulated seconds")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default="bench_results/chain.json")
    a = ap.parse_args(argv)
    res = bench(a.n, a.duration, a.repeats)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2))
    print(f"written {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
