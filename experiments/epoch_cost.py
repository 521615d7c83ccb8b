"""µs per realisation-epoch of the study's epoch on one device: the whole epoch (the chain's
10 IMU steps and its epoch work, the filter, the stored statistics) or the chain alone.

    TACMC_HOST_DEVICES=1 taskset -c 1 python experiments/epoch_cost.py [--lanes 128]
        [--epochs 100] [--part study|chain] [--repeats 3] [OVERRIDES ...]

``OVERRIDES`` compose the study as ``python -m tacmc OVERRIDES`` does (the default study
when none). The engine's ``advance_one`` (or the chain's epoch, scanned) is vmapped over
``lanes`` realisations, jitted once, and called ``repeats`` times; prints the minimum.
A measurement (docs/speed.md), not a test.
"""

from __future__ import annotations

# isort: off
import tacmc
import argparse
import time

import jax
import jax.numpy as jnp

from tacmc import api
from tacmc.mc import batch, engine
# isort: on


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lanes", type=int, default=128)
    ap.add_argument("--epochs", type=int, default=100)
    ap.add_argument("--part", choices=("study", "chain"), default="study")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("overrides", nargs="*")
    a = ap.parse_args(argv)
    tacmc.setup_process()
    _, st = api.compose(a.overrides)
    eng = engine.build(st)
    every = eng.store_every
    n_store = max(a.epochs // every, 1)
    keys = jax.vmap(lambda i: batch.realisation_key(jax.random.key(0), i))(
        jnp.arange(a.lanes))
    carry = jax.jit(jax.vmap(eng.init_one))(keys)
    ch = eng.chain
    if a.part == "chain":
        def adv(cc, j0):
            def one(c, j):
                c2, out = ch.epoch(cc.real, c, j, cc.filt.delay_hat)
                return c2, out.t
            return jax.lax.scan(one, cc.chain, j0 + jnp.arange(n_store * every))
    else:
        def adv(cc, j0):
            return eng.advance_one(cc, j0, n_store)
    f = jax.jit(jax.vmap(adv, in_axes=(0, None)))
    t0 = time.perf_counter()
    jax.block_until_ready(f(carry, jnp.int64(0)))
    first = time.perf_counter() - t0
    times = []
    for _ in range(a.repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(f(carry, jnp.int64(0)))
        times.append(time.perf_counter() - t0)
    per = min(times) / (a.lanes * n_store * every) * 1e6
    print(f"{a.part} ({' '.join(a.overrides) or 'the default study'}), {a.lanes} lanes, "
          f"{n_store * every} epochs: {per:.2f} µs per realisation-epoch (minimum of "
          f"{a.repeats}; compilation and first call {first:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
