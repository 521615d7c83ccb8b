"""Small batched matrix products on the CPU: XLA's dot against the same products written
elementwise with the realisations as the minor axis (one of issue 13's leads).

    TACMC_HOST_DEVICES=1 python experiments/small_matmul.py

A KF-like covariance step (ΦPΦᵀ, PHᵀ, HPHᵀ, a gain, (I − KH)P(I − KH)ᵀ; 15 states, 6
measurements) scanned 200 times over 128 lanes, once with ``a @ b`` on batch-major arrays
(B, r, c) and once as broadcast-multiply-and-sum on batch-minor arrays (r, c, B), jitted,
alternated three times; prints the largest difference of the results and µs per
lane-step. A measurement (docs/speed.md), not a test.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

B, N, M, STEPS = 128, 15, 6, 200


def step_fn(mm, tr, eye):
    """The scanned covariance step with the product ``mm`` and transpose ``tr``."""

    def run(phi, p, h):
        def body(p, _):
            pp = mm(mm(phi, p), tr(phi))
            pht = mm(pp, tr(h))
            s = mm(h, pht)
            k = mm(pht, tr(s)) * 1e-3
            a = eye - mm(k, h)
            p2 = mm(mm(a, pp), tr(a))
            p2 = 0.5 * (p2 + tr(p2))
            return p2 / jnp.max(jnp.abs(p2)), None

        return jax.lax.scan(body, p, None, length=STEPS)[0]

    return jax.jit(run)


def main() -> None:
    rng = np.random.default_rng(0)
    phi = jnp.asarray(rng.standard_normal((B, N, N)) * 0.1 + np.eye(N))
    p = jnp.asarray(np.repeat(np.eye(N)[None], B, 0))
    h = jnp.asarray(rng.standard_normal((B, M, N)))
    major = step_fn(lambda a, b: a @ b, lambda a: jnp.swapaxes(a, -1, -2), jnp.eye(N))
    minor = step_fn(lambda a, b: (a[:, :, None, :] * b[None, :, :, :]).sum(1),
                    lambda a: jnp.swapaxes(a, 0, 1), jnp.eye(N)[:, :, None])
    args_minor = [jnp.moveaxis(x, 0, -1) for x in (phi, p, h)]
    r_major = major(phi, p, h).block_until_ready()
    r_minor = minor(*args_minor).block_until_ready()
    print("max abs difference", float(jnp.max(jnp.abs(r_major - jnp.moveaxis(r_minor, -1, 0)))))
    for _ in range(3):
        for name, f, a in (("dot, batch-major", major, (phi, p, h)),
                           ("elementwise, batch-minor", minor, args_minor)):
            t = time.perf_counter()
            f(*a).block_until_ready()
            print(f"{name}: {(time.perf_counter() - t) / STEPS / B * 1e6:.3f} µs per lane-step")


if __name__ == "__main__":
    main()
