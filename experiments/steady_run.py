"""The default study at a chosen size, for a sampling profiler (steady chunks only).

    TACMC_HOST_DEVICES=1 perf record -D 15000 -F 499 -o perf.data \\
        python experiments/steady_run.py --n 256 --duration 200
    perf report -i perf.data --sort dso,sym --stdio

Runs ``python -m tacmc installation=paper model=rigid`` (the paper's one installation and
15-state filter model, as B1 of ``make bench``; any ``OVERRIDE`` after it) for ``--n`` realisations
over ``--duration`` s in 10 s chunks, without histories, and prints the set-up (tracing),
the wall time of the first chunk (compilation, or a cache read) and the median of the
others. ``perf record -D`` starts sampling after the delay (ms), so a warm compilation cache
keeps the start-up out of the profile.
"""

from __future__ import annotations

# isort: off
import tacmc
import argparse

from tacmc.api import compose
from tacmc.mc import engine
# isort: on

tacmc.setup_process()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--duration", type=float, default=200.0)
    ap.add_argument("override", nargs="*")
    a = ap.parse_args(argv)
    _, study = compose(["installation=paper", "model=rigid", f"chain.duration_s={a.duration}",
                        "filter.chunk_s=10",
                        *a.override])
    r = engine.run(study, a.n, seed=1, progress=False, histories=False)
    print(f"{a.n} realisations × {a.duration:g} s on {r['devices']} device(s): set-up "
          f"{r['setup_s']:.2f} s, first chunk {r['first_chunk_s']:.2f} s, then "
          f"{engine.typical_chunk_s(r):.3f} s per 10 s chunk (median of the others)")


if __name__ == "__main__":
    main()
