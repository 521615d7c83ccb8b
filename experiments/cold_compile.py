"""Cold and warm start of the default study: what a first run on a machine pays to compile.

    python experiments/cold_compile.py --rounds 2
    python experiments/cold_compile.py --rounds 2 --checkout . --checkout ../other   # A/B

For each round and each checkout (its package first on the path; alternated), a fresh
process runs ``python -m tacmc``'s default study (256 realisations, 30 s in 10 s chunks,
no histories) with an empty compilation cache, then a second process with the cache it
left. Prints the set-up (tracing, the initialisation program) and the first chunk's wall
time of each, their sum, and the engine programs' entries in the cache (one per program
when every host device loads the same compiled program, one per program and device when
each compiles its own). The cold sum minus the warm sum is the compilation's own cost.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

CHILD = r"""
import json, tacmc
tacmc.setup_process()
from tacmc.api import compose
from tacmc.mc import engine
_, study = compose(["chain.duration_s=30", "filter.chunk_s=10"])
r = engine.run(study, 256, seed=0, progress=False, histories=False)
print(json.dumps({"setup_s": r["setup_s"], "first_chunk_s": r["first_chunk_s"],
                  "typical_chunk_s": engine.typical_chunk_s(r), "devices": r["devices"]}))
"""


def start(checkout: str, cache: str) -> dict:
    env = dict(os.environ, TACMC_COMPILATION_CACHE=cache,
               PYTHONPATH=os.pathsep.join([os.path.abspath(checkout),
                                           os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    # run in the checkout: ``python -c`` puts the working directory first on the path
    p = subprocess.run([sys.executable, "-c", CHILD], env=env, capture_output=True, text=True,
                       check=False, cwd=checkout)
    if p.returncode:
        raise SystemExit(f"{checkout}: the child failed:\n{p.stderr[-3000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--checkout", action="append", default=None,
                    help="a source tree to time (repeatable; default: this one)")
    a = ap.parse_args(argv)
    checkouts = a.checkout or [os.path.dirname(os.path.dirname(os.path.abspath(__file__)))]
    for k in range(a.rounds):
        for co in checkouts:
            with tempfile.TemporaryDirectory(prefix="tacmc-cold-") as cache:
                cold = start(co, cache)
                entries = sum(f.startswith("jit_evaluate") for f in os.listdir(cache))
                warm = start(co, cache)
            line = [f"round {k + 1} {co}:"]
            for name, r in (("cold", cold), ("warm", warm)):
                line.append(f"{name} set-up {r['setup_s']:.1f} s + first chunk "
                            f"{r['first_chunk_s']:.1f} s = "
                            f"{r['setup_s'] + r['first_chunk_s']:.1f} s;")
            line.append(f"steady chunk {warm['typical_chunk_s']:.2f} s; "
                        f"{entries} program entries; {cold['devices']} devices")
            print(" ".join(line), flush=True)


if __name__ == "__main__":
    main()
