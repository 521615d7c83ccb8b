"""Where the physical chain's time goes: each piece alone, per realisation-step.

    python experiments/profile_chain.py [--lanes 512] [--steps 1000]

Each piece runs vmapped over ``lanes`` realisations and scanned over ``steps`` steps, jitted
once; the second call is timed. Prints ns per evaluation (one realisation, one step).
"""

from __future__ import annotations

# isort: off
import tacmc
import argparse
import time

import jax
import jax.numpy as jnp

from tacmc import chain, schema as config
from tacmc.truth import imu_truth, lever_arm, motion, mounting
from tacmc.sensors import imu as sensors
from tacmc.nav import strapdown
from tacmc.frames.rotation import euler_to_dcm
# isort: on

tacmc.setup_process()  # one XLA device per core, the compilation cache


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lanes", type=int, default=512)
    ap.add_argument("--steps", type=int, default=1000)
    a = ap.parse_args(argv)
    ch = chain.build(config.ChainConfig(duration_s=10.0))
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(0), i))(jnp.arange(a.lanes))
    reals = jax.vmap(ch.draw)(keys)
    c0 = jax.vmap(ch.init)(reals)
    r0 = jnp.array([10.0, 10.0, 5.0])
    z = jnp.zeros(3)
    llh = jnp.array([0.5, 2.0, 0.0])
    spec = sensors.preset("paper_slave")

    def bench(name, f):
        def run(real, c0_):
            def st(c, k):
                out = f(real, c0_, k * 0.01, c)
                return c + 1e-12 * sum(jnp.sum(o) for o in jax.tree.leaves(out)), None
            return jax.lax.scan(st, jnp.zeros(()), jnp.arange(a.steps))[0]
        g = jax.jit(jax.vmap(run))
        jax.block_until_ready(g(reals, c0))
        t = time.perf_counter()
        jax.block_until_ready(g(reals, c0))
        dt = time.perf_counter() - t
        print(f"{name:34s} {dt / (a.lanes * a.steps) * 1e9:8.0f} ns / realisation-step")

    bench("Euler angles (sway sum)", lambda r, c0_, t, c: motion.euler(r.motion, t + c))
    bench("DCM from Euler", lambda r, c0_, t, c: euler_to_dcm(motion.euler(r.motion, t + c)))
    bench("master rates (ω, f)", lambda r, c0_, t, c: imu_truth.master_rates(
        r.motion, t + c, llh + c))
    bench("master rates + ω̇", lambda r, c0_, t, c:
          imu_truth.master_rates_with_derivative(r.motion, t + c, llh + c, z))
    bench("C_s^m (mounting, flexure)", lambda r, c0_, t, c: mounting.c_s_m(r.mount, z + c))
    bench("gravity gradient", lambda r, c0_, t, c: lever_arm.gravitation_gradient_n(llh + c))
    bench("truth node (master + slave)", lambda r, c0_, t, c: imu_truth.node(
        r.motion, r.mount, r0, True, t + c, llh + c, z, z + c, z))
    bench("truth interval (2 nodes, Simpson)", lambda r, c0_, t, c: imu_truth.interval(
        r.motion, r.mount, r0, True, c0_.node, t + c, 0.01, z, z, z, z).dv_s)
    bench("the step's normals (counter)", lambda r, c0_, t, c: jnp.stack(ch.step_normals(
        r.stream, (t * 100).astype(jnp.int64))) + c)
    bench("IMU error model (one IMU)", lambda r, c0_, t, c: sensors.measure(
        spec, r.slave_errors, c0_.slave_imu, z + c, z + c, 0.01, jnp.zeros(12) + c)[0])
    bench("strapdown step (one INS)", lambda r, c0_, t, c: strapdown.step(
        c0_.slave_ins, jnp.full(3, 1e-4) + c, jnp.array([0, 0, 0.098]), 0.01).v)


if __name__ == "__main__":
    main()
