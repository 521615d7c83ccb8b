"""What the chain's noise costs: the normals drawn per filter epoch, and their parts.

    python experiments/rng_cost.py [--lanes 256] [--epochs 500]

``chain.epoch`` draws ``jax.random.normal(fold_in(noise_key, j), (steps_per_epoch,
n_step))``: per IMU step 6 flexure + 12 master IMU + 12 slave IMU + 6 platform-output
normals (the last six only used with a platform master), float64, threefry. Timed the same
way (vmapped over ``lanes`` realisations, scanned over ``epochs`` epochs, jitted once, the
second call timed, median of 3): the draw itself, then its parts — the random bits, the
uniform they give, the inverse-error-function transform to a normal — and two cheaper
draws that would change every realisation's noise (float32 normals; without the unused
platform normals). Prints ns per IMU step of one realisation.
"""

from __future__ import annotations

# isort: off
import tacmc
import argparse
import statistics
import time

import jax
import jax.numpy as jnp

from tacmc import schema as config, chain
# isort: on

tacmc.setup_process()  # one XLA device per core, the compilation cache


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lanes", type=int, default=256)
    ap.add_argument("--epochs", type=int, default=500)
    a = ap.parse_args(argv)
    ch = chain.build(config.ChainConfig(duration_s=10.0))
    m = ch.steps_per_epoch
    n_step = 6 + 2 * 12 + 6
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(0), i))(jnp.arange(a.lanes))

    def bench(name, draw):
        def run(k):
            def st(c, j):
                z = draw(jax.random.fold_in(k, j))
                return c + jnp.sum(z).astype(jnp.float64) * 1e-12, None
            return jax.lax.scan(st, 0.0, jnp.arange(a.epochs))[0]
        g = jax.jit(jax.vmap(run))
        jax.block_until_ready(g(keys))
        ts = []
        for _ in range(3):
            t = time.perf_counter()
            jax.block_until_ready(g(keys))
            ts.append(time.perf_counter() - t)
        per_step = statistics.median(ts) / (a.lanes * a.epochs * m) * 1e9
        print(f"{name:58s} {per_step:8.0f} ns / realisation-step", flush=True)

    shape = (m, n_step)
    print(f"{m} IMU steps per epoch × {n_step} normals, {a.lanes} lanes × {a.epochs} epochs")
    bench("the chain's draw: normal float64", lambda k: jax.random.normal(k, shape))
    bench("  its bits (uint64)", lambda k: jax.random.bits(k, shape, dtype=jnp.uint64))
    bench("  its uniform (float64)", lambda k: jax.random.uniform(k, shape))
    bench("normal float32 (other values)", lambda k: jax.random.normal(k, shape, jnp.float32))
    bench("normal float64 without the 6 platform normals (other values)",
          lambda k: jax.random.normal(k, (m, n_step - 6)))
    bench("nothing (fold_in and the loop)", lambda k: jax.random.key_data(k).astype(jnp.float64))


if __name__ == "__main__":
    main()
