"""How many 16-realisation blocks the chunk program advances together (engine.run's
``work``): the same study at 1 and at the default, alternated, timing the steady chunks
(compilation excluded) and checking the results are bit-identical.

    python experiments/lanes.py [--n 1000] [--duration 90] [--chunk 30] [--work 1,8] [--rounds 2]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

CHILD = r"""
import json, sys, time, hashlib
import numpy as np
import tacmc
tacmc.setup_process()
from tacmc.mc import engine
from tacmc.schema import ChainConfig, FilterConfig, Study
n, dur, chunk, work = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4])
st = Study(ChainConfig(duration_s=dur), FilterConfig(chunk_s=chunk))
r = engine.run(st, n, seed=0, progress=False, work=work)
digest = hashlib.sha256(np.concatenate([r["err"].ravel(), r["sigma"].ravel()]).tobytes())
print(json.dumps({"work": work, "work_blocks": r["work_blocks"], "wall_s": r["wall_s"],
                  "first_chunk_s": r["first_chunk_s"],
                  "steady_per_chunk_s": engine.typical_chunk_s(r),
                  "digest": digest.hexdigest()[:16]}))
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--duration", type=float, default=90.0)
    ap.add_argument("--chunk", type=float, default=30.0)
    ap.add_argument("--work", default="1,8")
    ap.add_argument("--rounds", type=int, default=2)
    a = ap.parse_args(argv)
    rows = []
    for _ in range(a.rounds):
        for w in (int(x) for x in a.work.split(",")):
            p = subprocess.run([sys.executable, "-c", CHILD, str(a.n), str(a.duration),
                                str(a.chunk), str(w)], capture_output=True, text=True)
            if p.returncode:
                print(p.stderr[-2000:], file=sys.stderr)
                return 1
            rows.append(json.loads(p.stdout.strip().splitlines()[-1]))
            print(json.dumps(rows[-1]), flush=True)
    digests = {r["digest"] for r in rows}
    print(f"bit-identical across work blocks: {len(digests) == 1}")
    return 0 if len(digests) == 1 else 1


if __name__ == "__main__":
    sys.exit(main())
