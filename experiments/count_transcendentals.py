"""Where the truth generator's time goes: transcendental evaluations per IMU step.

    python experiments/count_transcendentals.py [--lanes 256] [--steps 2000]

Counts sin / cos / tan / sqrt / exp elements in one ``imu_truth.interval`` (one
realisation, one IMU step: two nodes of closed-form kinematics; before the closed form,
two nodes of 2nd-order forward-mode AD) in the program JAX hands to XLA (lowered
StableHLO) and in the program XLA compiled (after fusion, which recomputes a shared
operand inside every fusion that uses it, unless it comes out of a loop, as
``tacmc.frames.sincos`` makes it; ops inside a loop body count once), and times each function
alone per element (vmapped over ``lanes``, scanned over ``steps``) so that count × cost
can be set against the measured truth cost (``experiments/profile_chain.py``).
"""

from __future__ import annotations

# isort: off
import tacmc
import argparse
import collections
import re
import time

import jax
import jax.numpy as jnp

from tacmc import chain, schema as config
from tacmc.truth import imu_truth
# isort: on

tacmc.setup_process()  # one XLA device per core, the compilation cache

OPS = ("sine", "cosine", "tan", "sqrt", "rsqrt", "exponential", "atan2")


def _size(dims: str) -> int:
    n = 1
    for d in re.split(r"[x,]", dims):
        if d.strip():
            n *= int(d)
    return n


def count(text: str, lowered: bool) -> collections.Counter:
    c = collections.Counter()
    for ln in text.splitlines():
        if lowered:
            m = re.search(r"stablehlo\.(\w+) .*: (?:\(?)tensor<([0-9x]*?)x?f64>", ln)
        else:
            m = re.search(r"= f64\[([0-9,]*)\][^ ]* (\w+)\(", ln)
            m = m and (m.group(2), m.group(1))
            if m and m[0] in OPS:
                c[m[0]] += _size(m[1])
            continue
        if m and m.group(1) in OPS:
            c[m.group(1)] += _size(m.group(2))
    return c


def per_element_ns(fn, lanes: int, steps: int) -> float:
    def run(x):
        return jax.lax.scan(lambda c, _: (fn(c) * 0.5 + 0.1, None), x, None, length=steps)[0]

    g = jax.jit(run)
    x = jnp.linspace(0.1, 1.0, lanes * 30).reshape(lanes, 30)
    jax.block_until_ready(g(x))
    t0 = time.perf_counter()
    jax.block_until_ready(g(x))
    return (time.perf_counter() - t0) / (steps * lanes * 30) * 1e9


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lanes", type=int, default=256)
    ap.add_argument("--steps", type=int, default=2000)
    a = ap.parse_args(argv)
    ch = chain.build(config.ChainConfig(duration_s=10.0))
    real = ch.draw(jax.random.key(0))
    c0 = ch.init(real)
    r0 = jnp.asarray(ch.cfg.errors.lever_arm_m, dtype=jnp.float64)
    z = jnp.zeros(3)

    def interval(real, node, t):
        return imu_truth.interval(real.motion, real.mount, r0, True, node, t, ch.h, z, z, z, z)

    low = jax.jit(interval).lower(real, c0.node, 0.5)
    n_low, n_opt = count(low.as_text(), True), count(low.compile().as_text(), False)
    cost = {"sine": per_element_ns(jnp.sin, a.lanes, a.steps),
            "cosine": per_element_ns(jnp.cos, a.lanes, a.steps),
            "sqrt": per_element_ns(jnp.sqrt, a.lanes, a.steps),
            "exponential": per_element_ns(jnp.exp, a.lanes, a.steps),
            "multiply": per_element_ns(lambda x: x * 1.0000001, a.lanes, a.steps)}
    print("per IMU step and realisation (one imu_truth.interval):")
    print(f"  {'op':12s} {'lowered':>8s} {'compiled':>9s} {'ns/elem':>8s} {'compiled ns':>12s}")
    total = 0.0
    for op in OPS:
        if n_low[op] or n_opt[op]:
            ns = cost.get(op, float("nan"))
            est = n_opt[op] * ns
            total += est if est == est else 0.0
            print(f"  {op:12s} {n_low[op]:8d} {n_opt[op]:9d} {ns:8.2f} {est:12.0f}")
    print(f"  multiply (for scale): {cost['multiply']:.2f} ns/elem")
    print(f"  transcendentals in the compiled program ≈ {total:.0f} ns per realisation-step")


if __name__ == "__main__":
    main()
