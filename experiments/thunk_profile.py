"""What one IMU step of the chain is to XLA's CPU runtime: its operations, their times.

    python experiments/thunk_profile.py [--lanes 256] [--steps 200] [--layout]

Runs ``chain.imu_step`` (flexure, truth, both IMUs, both strapdowns, the delay line; the
noise given, not drawn) vmapped over ``lanes`` realisations and scanned over ``steps`` IMU
steps, on one host device, jitted once. Then:

- the per-realisation-step wall time (median of 3 timed calls);
- a trace of one call (``jax.profiler``, XLA's per-operation trace events on, set by this
  script): how many operations (thunks) the runtime executes per IMU step, the sum of their
  durations against the call's wall time, and the twenty kinds of operation that take the
  longest (fusions named by XLA after their root: ``concatenate`` fusions build the stacked
  3-vectors, ``while`` the materialised sin/cos);
- with ``--layout``, the same step vmapped with the realisation axis last
  (``in_axes=-1``: every 3-vector a (3, lanes) array), timed beside the first, and the
  largest difference between the two results.
"""

from __future__ import annotations

import os

os.environ["TACMC_XLA_FLAGS_BASE"] = (os.environ.get("TACMC_XLA_FLAGS_BASE", "")
                                      + " --xla_cpu_enable_xprof_traceme=true").strip()

# isort: off
import tacmc
import argparse
import collections
import glob
import gzip
import json
import re
import statistics
import tempfile
import time

import jax
import jax.numpy as jnp

from tacmc import chain, schema as config
# isort: on

tacmc.setup_process(host_devices=1)


def _timed(g, args, repeats=3):
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(g(*args))
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def _trace(g, args):
    with tempfile.TemporaryDirectory() as d:
        jax.profiler.start_trace(d, create_perfetto_trace=True)
        t = time.perf_counter()
        jax.block_until_ready(g(*args))
        wall = time.perf_counter() - t
        jax.profiler.stop_trace()
        path = sorted(glob.glob(os.path.join(d, "**", "*.trace.json.gz"), recursive=True))[-1]
        with gzip.open(path) as f:
            events = json.load(f)
    events = events["traceEvents"] if isinstance(events, dict) else events
    total, count = collections.Counter(), collections.Counter()
    for e in events:
        name = e.get("name", "")
        if e.get("ph") != "X" or name.startswith(("$", "end:")) or "ThunkExecutor" in name \
                or "Pjit" in name or "block_until" in name:
            continue
        kind = re.sub(r"(\.\d+)+$", "", name)
        total[kind] += e.get("dur", 0.0)
        count[kind] += 1
    return wall, total, count


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lanes", type=int, default=256)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--layout", action="store_true")
    a = ap.parse_args(argv)
    ch = chain.build(config.ChainConfig(duration_s=10.0))
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(0), i))(jnp.arange(a.lanes))
    reals = jax.vmap(ch.draw)(keys)
    c0 = jax.vmap(ch.init)(reals)
    n_normals = 6 + 2 * 12 + 6  # flexure, master IMU, slave IMU, platform output (unused)
    z = jax.random.normal(jax.random.key(1), (a.steps, a.lanes, n_normals))

    def scanned(step):
        def run(r, c, zs):
            return jax.lax.scan(lambda cc, zz: (step(r, cc, zz), None), c, zs)[0]
        return jax.jit(run)

    major = scanned(jax.vmap(ch.imu_step))
    out = jax.block_until_ready(major(reals, c0, z))
    per = _timed(major, (reals, c0, z)) / (a.lanes * a.steps) * 1e9
    print(f"chain.imu_step, {a.lanes} lanes × {a.steps} steps, one host device: "
          f"{per:.0f} ns per realisation-step")
    wall, total, count = _trace(major, (reals, c0, z))
    n_ops = sum(count.values())
    busy = sum(total.values()) / 1e6
    print(f"traced call: {wall:.3f} s wall; {n_ops} operations = {n_ops / a.steps:.0f} per "
          f"IMU step, {busy:.3f} s of operation time (on the device's threads together), "
          f"{busy / n_ops * 1e6:.2f} µs per operation on average")
    print(f"{'kind of operation':44s} {'share':>6s} {'per step':>8s} {'µs each':>8s}")
    for kind, us in total.most_common(20):
        print(f"{kind[:44]:44s} {us / 1e6 / busy:6.1%} {count[kind] / a.steps:8.1f} "
              f"{us / count[kind]:8.2f}")
    if a.layout:
        def last(x):
            return jnp.moveaxis(x, 0, -1) if getattr(x, "ndim", 0) > 0 else x

        minor = scanned(jax.vmap(ch.imu_step, in_axes=-1, out_axes=-1))
        args = (jax.tree.map(last, reals), jax.tree.map(last, c0), jnp.moveaxis(z, 1, -1))
        out_m = jax.block_until_ready(minor(*args))
        diff = max(float(jnp.max(jnp.abs(last(x) - y)))
                   for x, y in zip(jax.tree.leaves(out), jax.tree.leaves(out_m), strict=True)
                   if jnp.issubdtype(x.dtype, jnp.floating) and x.ndim > 0)
        for rnd in range(3):
            t_major = _timed(major, (reals, c0, z), 1) / (a.lanes * a.steps) * 1e9
            t_minor = _timed(minor, args, 1) / (a.lanes * a.steps) * 1e9
            print(f"round {rnd + 1}: realisations first {t_major:.0f} ns, realisations last "
                  f"{t_minor:.0f} ns per realisation-step")
        print(f"largest difference of the two results: {diff:.2e}")


if __name__ == "__main__":
    main()
