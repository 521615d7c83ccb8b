"""Does a sweep cell that differs only in numbers recompile?

    python experiments/recompile_check.py

Three ``engine.run`` calls of a small study (32 realisations × 4 s, 1 s chunks), each in a
fresh process: A, A again, and B with a lever arm of 10 m + a few mm that no earlier run
used (drawn from the clock, so B is new to the cache every time). Prints each run's
first chunk (compile + run, or load from the persistent cache + run) and how many entries it
added to the compilation cache. A repeat of A loads from the cache; B compiling anew means
the number is a compile-time constant of the program.
"""

from __future__ import annotations

import subprocess
import sys
import time

CHILD = r'''
import glob, json, os, sys
import tacmc
from tacmc import schema as config
from tacmc.mc import engine
arm = float(sys.argv[1])
cache = tacmc.setup_process()["compilation_cache"] or ""
n0 = len(glob.glob(os.path.join(cache, "*")))
s = engine.Study(chain=config.ChainConfig(duration_s=4.0))
s.filter.chunk_s = 1.0
s.chain.errors.lever_arm_m = [arm, 10.0, 5.0]
r = engine.run(s, 32, progress=False, histories=False)
print(json.dumps({"lever_arm_x_m": sys.argv[1], "wall_s": round(r["wall_s"], 2),
                  "first_chunk_s": round(r["first_chunk_s"], 2),
                  "cache_entries_added": len(glob.glob(os.path.join(cache, "*")))
                  - n0}))
'''


def main() -> int:
    fresh = 10.0 + (time.time_ns() // 1000 % 10_000) * 1e-6  # m
    for arm in (10.0, 10.0, fresh):
        p = subprocess.run([sys.executable, "-c", CHILD, str(arm)], capture_output=True,
                           text=True)
        out = p.stdout.strip().splitlines()
        print(out[-1] if out else p.stderr[-800:], flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
