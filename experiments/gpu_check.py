"""The GPU check in one command: B1 (the paper's §7 study, vel_rate, 15-state KF) at
N = 100 000 on whatever accelerator JAX sees, and the same realisations against the CPU.

    PYTHONUNBUFFERED=1 python3 experiments/gpu_check.py --out "$OUT"

On a machine with a GPU and a CUDA-enabled JAX nothing else is needed: the engine path
imports none of Hydra's packages. Three steps, each printed as it ends and written to
``OUT/gpu_check.json``:

1. **Same results.** ``--ref-n`` realisations × ``--ref-duration`` s on the default device
   and, in a child process with ``JAX_PLATFORMS=cpu``, on the host CPU: the largest
   difference of the estimation errors, over the ensemble RMS of each quantity at each
   stored time, of σ relative to σ, and of the NEES. The two back ends round differently
   (fused multiply-adds, their own sin/cos), so the figures are small, not zero; the check
   fails above ``--ref-tol``.
2. **Pilot.** N × ``--pilot`` s: compilation (first chunk less a steady one), the steady
   chunk, realisation-steps per second, memory, and the time the full duration would take.
3. **B1 at full size.** N × ``--duration`` s (600 s: the study), run only if the pilot's
   projection fits in ``--budget`` seconds; wall time excluding compilation (the first
   chunk's compilation taken out as in the pilot), final μ and θ RMS.

On the 2-core CPU the same command (``--n 1000 --duration 60``) is a smoke test of the
script; its figures are not the GPU's.
"""

from __future__ import annotations

# isort: off
import tacmc
import argparse
import json
import os
import subprocess
import sys
import time

import jax
import numpy as np

from tacmc.mc import engine
from tacmc.schema import ChainConfig, FilterConfig, Study

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bench  # noqa: E402  (the bench's final-RMS figures)
# isort: on

REFERENCE = r"""
import sys, numpy as np, tacmc
tacmc.setup_process()
sys.path.insert(0, sys.argv[1])
import gpu_check
r = gpu_check.reference_run(int(sys.argv[2]), float(sys.argv[3]))
np.savez(sys.argv[4], **{k: r[k] for k in ("err", "sigma", "nees")})
"""


def study(duration_s: float, chunk_s: float) -> Study:
    """B1's study: the paper's §7 case as ``make bench`` runs it."""
    return Study(chain=ChainConfig(duration_s=duration_s), filter=FilterConfig(chunk_s=chunk_s))


def reference_run(n: int, duration_s: float) -> dict:
    """The realisations both back ends run (seed 0)."""
    return engine.run(study(duration_s, min(10.0, duration_s)), n, seed=0, progress=False)


def compare(n: int, duration_s: float, tol: float) -> dict:
    """Step 1: this process's default device against the host CPU, same realisations."""
    here = reference_run(n, duration_s)
    path = os.path.join(os.environ.get("TMPDIR", "/tmp"), f"tacmc_gpu_check_{os.getpid()}.npz")
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    p = subprocess.run([sys.executable, "-c", REFERENCE, os.path.dirname(__file__), str(n),
                        str(duration_s), path], env=env, capture_output=True, text=True,
                       check=False)
    if p.returncode:
        raise SystemExit(f"the CPU reference failed:\n{p.stderr[-3000:]}")
    with np.load(path) as cpu:
        ref = {k: cpu[k] for k in cpu.files}
    os.remove(path)
    rms = np.sqrt(np.mean(ref["err"] ** 2, axis=0))  # (T, n): ensemble RMS per quantity
    d_err = float(np.max(np.abs(here["err"] - ref["err"]) / rms))
    d_sigma = float(np.max(np.abs(here["sigma"] - ref["sigma"]) / ref["sigma"]))
    d_nees = float(np.max(np.abs(here["nees"] - ref["nees"]) / ref["nees"]))
    worst = max(d_err, d_sigma, d_nees)
    return {"n": n, "duration_s": duration_s, "err_over_rms": d_err,
            "sigma_relative": d_sigma, "nees_relative": d_nees, "tolerance": tol,
            "passed": bool(worst <= tol)}


def timed(n: int, duration_s: float, chunk_s: float) -> dict:
    """One B1 run without histories: its timings (``engine.split_timings``) and final μ, θ
    RMS (the bench's figures)."""
    st = study(duration_s, chunk_s)
    r = engine.run(st, n, seed=0, progress=False, histories=False)
    steady = engine.typical_chunk_s(r)
    return {"n": n, "duration_s": duration_s, "chunk_s": chunk_s,
            "chunks": len(r["chunk_wall_s"]), "setup_s": r["setup_s"],
            "first_chunk_s": r["first_chunk_s"], "steady_chunk_s": steady,
            **engine.split_timings(r),  # compile_s, run_s (excl. compilation), run_cpu_s
            "realisation_steps_per_s": n * chunk_s * st.chain.sensors.imu_rate_hz / steady,
            "devices": r["devices"], "wall_s": r["wall_s"],
            "diverged": int(np.sum(r["diverged"])), **bench._final_rms_arcmin(r)}


def memory() -> dict:
    """Peak memory of the device, where the back end reports it (GPUs do), and of this
    process on the host."""
    import resource

    out = {"host_peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
    stats = jax.local_devices()[0].memory_stats() or {}
    if "peak_bytes_in_use" in stats:
        out["device_peak_mb"] = stats["peak_bytes_in_use"] / 2**20
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000, help="realisations of B1")
    ap.add_argument("--duration", type=float, default=600.0, help="B1's simulated s")
    ap.add_argument("--chunk", type=float, default=60.0, help="s of simulated time per chunk")
    ap.add_argument("--pilot", type=float, default=120.0, help="the pilot's simulated s")
    ap.add_argument("--budget", type=float, default=300.0,
                    help="run the full duration only if the pilot projects it within this")
    ap.add_argument("--ref-n", type=int, default=64)
    ap.add_argument("--ref-duration", type=float, default=20.0)
    ap.add_argument("--ref-tol", type=float, default=1e-6)
    ap.add_argument("--out", default=None, help="folder for gpu_check.json")
    a = ap.parse_args(argv)
    tacmc.setup_process()  # on a CPU-only machine: one device per core, as the engine runs
    for name in ("n", "ref_n"):
        if getattr(a, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be ≥ 1")
    if not 0 < a.chunk <= a.pilot <= a.duration:
        ap.error("need 0 < --chunk ≤ --pilot ≤ --duration")
    report = {"jax": jax.__version__, "backend": jax.default_backend(),
              "devices": [str(d) for d in jax.local_devices()], "argv": sys.argv[1:]}

    def save():
        print(json.dumps(report, indent=1), flush=True)
        if a.out:
            os.makedirs(a.out, exist_ok=True)
            tmp = os.path.join(a.out, ".gpu_check.json.tmp")
            with open(tmp, "w") as f:
                json.dump(report, f, indent=1)
            os.replace(tmp, os.path.join(a.out, "gpu_check.json"))

    print(f"[gpu_check] jax {jax.__version__} on {report['devices']}", flush=True)
    t0 = time.perf_counter()
    report["same_results"] = compare(a.ref_n, a.ref_duration, a.ref_tol)
    report["same_results"]["wall_s"] = time.perf_counter() - t0
    save()
    report["pilot"] = timed(a.n, a.pilot, a.chunk)
    p = report["pilot"]
    p["projected_full_s"] = p["steady_chunk_s"] * a.duration / a.chunk
    report["memory_after_pilot"] = memory()
    save()
    if a.duration > a.pilot and p["projected_full_s"] + p["setup_s"] <= a.budget:
        report["full"] = timed(a.n, a.duration, a.chunk)
        report["memory_after_full"] = memory()
    elif a.duration > a.pilot:
        report["full"] = {"skipped": f"projected {p['projected_full_s']:.0f} s > --budget "
                                     f"{a.budget:g} s"}
    save()
    if not report["same_results"]["passed"]:
        raise SystemExit("the accelerator's results differ from the CPU's beyond --ref-tol")


if __name__ == "__main__":
    main()
