"""Time the truth generator and save its output, to compare a variant's bits with the base.

    python experiments/truth_bits.py OUT.npy [--lanes 64] [--steps 400]
    python experiments/truth_bits.py --compare A.npy B.npy

Runs ``imu_truth.interval`` vmapped over ``lanes`` realisations of the default chain and
scanned over ``steps`` IMU steps (with a moving flexure), prints ns per realisation-step
(median of 3) and saves every increment. Run it once per variant of the code (e.g. with
``PYTHONPATH`` pointing at a modified copy of ``tacmc``, or with ``XLA_FLAGS`` set), then
``--compare`` says whether two outputs are bit-identical and by how much they differ.
"""

from __future__ import annotations

import argparse
import sys


def run(out: str, lanes: int, steps: int) -> None:
    # isort: off
    import tacmc

    tacmc.setup_process()  # one XLA device per core, the compilation cache
    import statistics
    import time

    import jax
    import jax.numpy as jnp
    import numpy as np

    from tacmc import chain, schema as config
    from tacmc.truth import imu_truth
    # isort: on

    ch = chain.build(config.ChainConfig(duration_s=10.0))
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(0), i))(jnp.arange(lanes))
    reals = jax.vmap(ch.draw)(keys)
    c0 = jax.vmap(ch.init)(reals)
    r0 = jnp.asarray(ch.cfg.errors.lever_arm_m, dtype=jnp.float64)
    z = jnp.zeros(3)

    def one(real, node):
        def st(nd, k):
            th = 1e-4 * jnp.sin(k * ch.h) * jnp.ones(3)
            inc = imu_truth.interval(real.motion, real.mount, r0, True, nd, k * ch.h, ch.h,
                                     th, z, th, z)
            return inc.end, (inc.dtheta_s, inc.dv_s, inc.dtheta_m, inc.dv_m)

        return jax.lax.scan(st, node, jnp.arange(steps))[1]

    g = jax.jit(jax.vmap(one))
    res = jax.block_until_ready(g(reals, c0.node))
    ts = []
    for _ in range(3):
        t0 = time.perf_counter()
        jax.block_until_ready(g(reals, c0.node))
        ts.append(time.perf_counter() - t0)
    print(f"{statistics.median(ts) / (lanes * steps) * 1e9:.0f} ns / realisation-step "
          f"(median of 3, {lanes} lanes × {steps} steps, {jax.device_count()} device(s))")
    np.save(out, np.concatenate([np.asarray(x).ravel() for x in res]))


def compare(a: str, b: str) -> None:
    import numpy as np

    x, y = np.load(a), np.load(b)
    print(f"bit-identical: {np.array_equal(x, y)}; max |a − b| = {np.max(np.abs(x - y)):.3g}; "
          f"{int(np.sum(x != y))} of {x.size} values differ")


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--compare"]:
        compare(argv[1], argv[2])
        return 0
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--lanes", type=int, default=64)
    ap.add_argument("--steps", type=int, default=400)
    a = ap.parse_args(argv)
    run(a.out, a.lanes, a.steps)
    return 0


if __name__ == "__main__":
    sys.exit(main())
