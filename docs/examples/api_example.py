"""tacmc from Python: two matching schemes side by side on a short study, then the tables.

Run from the repository root: ``python docs/examples/api_example.py [OUT_DIR]``
(about a minute on two cores; the test suite runs it).
"""

import sys
from pathlib import Path

import tacmc

out = Path(sys.argv[1] if len(sys.argv) > 1 else "outputs/api_example")
small = ["mc.n_realisations=16", "chain.duration_s=30", "filter.chunk_s=10"]

results = {}
for scheme in ("vel_rate", "vel_att"):
    results[scheme] = tacmc.run([f"matching={scheme}", *small], out=out / scheme)

for scheme, res in results.items():
    table = res.summary()  # final errors per quantity: RMS, median, p95, the filter's σ
    mu = table[table["quantity"].str.startswith("mu_")]
    print(f"{scheme}: final μ RMS (arcmin) "
          + ", ".join(f"{q} {v:.2f}" for q, v in zip(mu["quantity"], mu["rms"], strict=True)))

# the tidy tables themselves (SI units): e.g. the ensemble RMS of μ_x over time
ts = results["vel_rate"].timeseries
mu_x = ts[ts["quantity"] == "mu_x"][["t_s", "rms", "sigma"]]
print(mu_x.tail(3).to_string(index=False))

# a finished run directory (or sweep, or gathered dataset) loads the same way
again = tacmc.load(out / "vel_rate")
assert len(again.realisations) == len(results["vel_rate"].realisations)
print("report:", again.report(out / "report"))
