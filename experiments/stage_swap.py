"""How much of the chain a stage costs: the chain with that stage swapped for a trivial one.

    TACMC_HOST_DEVICES=1 python experiments/stage_swap.py MODE [--blocks 32] [--duration 20]

MODE: ``base`` (the chain as it is), ``nodelay`` (``delay.push`` leaves the line as it is),
``nostrap`` (both INS steps replaced by v += Δv: no attitude, earth terms or position),
``neither``. The physical chain only (``chain.run``, no filter), ``--blocks`` × 16
realisations × ``--duration`` s on one device, jitted once, the median of 3 timed calls.
Run the modes alternately, one process at a time: the swap changes what XLA compiles, so
only differences well above the spread between repeats mean anything.
"""

from __future__ import annotations

# isort: off
import tacmc
import argparse
import statistics
import time

import jax
import jax.numpy as jnp

from tacmc.mc import batch
from tacmc import chain, schema as config
from tacmc.sensors import delay
from tacmc.nav import strapdown
# isort: on

tacmc.setup_process()  # one XLA device per core, the compilation cache


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=("base", "nodelay", "nostrap", "neither"))
    ap.add_argument("--blocks", type=int, default=32)
    ap.add_argument("--duration", type=float, default=20.0)
    a = ap.parse_args(argv)
    if a.mode in ("nodelay", "neither"):
        delay.push = lambda line, sample: line
    if a.mode in ("nostrap", "neither"):
        strapdown.step = lambda s, dtheta, dv, h: s._replace(v=s.v + dv, dtheta_prev=dtheta,
                                                             dv_prev=dv)
    ch = chain.build(config.ChainConfig(duration_s=a.duration))

    def final(key):
        c, _ = ch.run(key)
        return c.slave_ins.v, c.master_ins.q

    f = jax.jit(lambda k: batch.map_blocks(final, k, jnp.arange(a.blocks)))
    jax.block_until_ready(f(jax.random.key(0)))
    ts = []
    for _ in range(3):
        t = time.perf_counter()
        jax.block_until_ready(f(jax.random.key(0)))
        ts.append(time.perf_counter() - t)
    print(f"{a.mode:8s} {a.blocks * batch.BLOCK} × {a.duration:g} s chain, "
          f"{len(jax.devices())} device(s): median {statistics.median(ts):.3f} s "
          f"(runs {', '.join(f'{x:.3f}' for x in ts)})")


if __name__ == "__main__":
    main()
