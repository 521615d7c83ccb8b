"""Per-step cost of each filter of the family, on identical recorded inputs.

    python experiments/filter_cost.py [--n 256] [--duration 60] [--repeats 5]
                                      [--filters kf,fmkf,ukf,ssukf,nnkf] [--matching vel_rate]

The chain is run once (N realisations × T s) and its epoch outputs recorded; each filter's
epoch function (:attr:`tacmc.mc.engine.Engine.filter_epoch`: Φ, Q, the matching channels, the
filter's predict + update, feedback, and the truth comparison and NEES the engine stores) is
then replayed over the same outputs, vmapped over realisations and scanned over epochs,
jit-compiled once (compile time separate), timed ``repeats`` times. Printed and written to
``bench_results/filter_cost.json``: median wall time, µs per realisation-step, the ratio to
the KF, and XLA's FLOP count per realisation-step (``cost_analysis``, which counts the
scanned epoch body once: its count over the n vmapped realisations, divided by n).

The replay holds the chain carry at its initial value (the feedback a filter applies to the
slave INS is computed and discarded), so every filter does exactly its real work on
identical inputs; the estimates themselves are not meaningful here.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

# isort: off
import tacmc
import jax
import jax.numpy as jnp

from tacmc.mc import batch, engine
from tacmc.schema import ChainConfig
from tacmc.schema import FilterConfig, Study
# isort: on

tacmc.setup_process()  # one XLA device per core, the compilation cache

SIGMA_POINT_MODEL = {"ukf": "large", "ssukf": "large"}


def record(study: Study, n: int):
    eng = engine.build(replace(study, filter=replace(study.filter, name="kf")))
    ch = eng.chain
    keys = jax.vmap(lambda i: batch.realisation_key(jax.random.key(0), i))(jnp.arange(n))

    @jax.jit
    def go(keys):
        def one(key):
            real = ch.draw(key)
            c0 = ch.init(real)
            _, outs = jax.lax.scan(lambda c, j: ch.epoch(real, c, j), c0,
                                   jnp.arange(ch.n_epochs))
            return real, c0, outs

        return jax.vmap(one)(keys)

    return go(keys)


def replay_fn(eng):
    def one(real, c0, outs):
        def step(f, out):
            f, _, err, sig, _ = eng.filter_epoch(real, f, c0, out)
            return f, err

        f, err = jax.lax.scan(step, eng.filter_init(c0), outs)
        return f.state.x, eng.stored_check(f, err[-1])[1]

    return jax.jit(jax.vmap(one))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--filters", default="kf,fmkf,ukf,ssukf,nnkf")
    ap.add_argument("--matching", default="vel_rate")
    ap.add_argument("--nnkf-weights", default="nnkf_weights/vel_rate.npz")
    ap.add_argument("--out", default="bench_results/filter_cost.json")
    ap.add_argument("--study", default=None,
                    help="the study of `python -m tacmc OVERRIDES` instead of the library's "
                         "default (comma-separated overrides; '' for the command's default)")
    a = ap.parse_args(argv)
    if a.study is not None:
        from tacmc import api
        ovr = [o for o in a.study.split(",") if o]
        _, base = api.compose(ovr + [f"chain.duration_s={a.duration}"])
        base = replace(base, filter=replace(base.filter, chunk_s=a.duration))
    else:
        base = Study(ChainConfig(duration_s=a.duration),
                     FilterConfig(matching=a.matching, chunk_s=a.duration))
    t0 = time.perf_counter()
    real, c0, outs = jax.block_until_ready(record(base, a.n))
    print(f"recorded {a.n} × {a.duration:g} s of chain outputs in "
          f"{time.perf_counter() - t0:.1f} s", file=sys.stderr)
    steps = a.n * int(round(a.duration * base.chain.filter_rate_hz))
    rows = []
    for name in a.filters.split(","):
        opts = {"weights": a.nnkf_weights} if name == "nnkf" else {}
        st = replace(base, filter=replace(base.filter, name=name, options=opts,
                                          misalignment=SIGMA_POINT_MODEL.get(name, "small")))
        eng = engine.build(st)
        fn = replay_fn(eng)
        t0 = time.perf_counter()
        lowered = fn.lower(real, c0, outs)
        compiled = lowered.compile()
        compile_s = time.perf_counter() - t0
        cost = compiled.cost_analysis()
        cost = cost[0] if isinstance(cost, (list, tuple)) else cost
        flops = float(cost.get("flops", float("nan"))) if cost else float("nan")
        times = []
        for _ in range(a.repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(real, c0, outs))
            times.append(time.perf_counter() - t0)
        med = statistics.median(times)
        rows.append({"filter": name, "misalignment": st.filter.misalignment,
                     "states": eng.layout.n, "median_s": med, "compile_s": compile_s,
                     # XLA counts a scan body once: its FLOPs are one epoch of all n
                     "us_per_step": 1e6 * med / steps, "xla_flops_per_step": flops / a.n,
                     "times_s": times})
    kf_us = next((r["us_per_step"] for r in rows if r["filter"] == "kf"), float("nan"))
    print(f"{'filter':7s} {'model':6s} {'µs/step':>8s} {'× kf':>6s} {'FLOP/step':>10s} "
          f"{'compile s':>9s}")
    for r in rows:
        r["ratio_to_kf"] = r["us_per_step"] / kf_us
        print(f"{r['filter']:7s} {r['misalignment']:6s} {r['us_per_step']:8.2f} "
              f"{r['ratio_to_kf']:6.2f} {r['xla_flops_per_step']:10.0f} {r['compile_s']:9.1f}")
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    doc = {"command": "python experiments/filter_cost.py " + " ".join(argv or sys.argv[1:]),
           "n": a.n, "duration_s": a.duration, "matching": a.matching, "steps": steps,
           "devices": len(jax.local_devices()), "cpu_count": os.cpu_count(), "rows": rows}
    fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp")
    with os.fdopen(fd, "w") as fh:
        json.dump(doc, fh, indent=1)
    os.replace(tmp, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
