"""tacmc benchmark suite (``make bench``): speed, scale, a side-by-side baseline, a roofline.

    python experiments/bench.py [--quick]
        [--cases B1,peer,B2,dispatch,baseline,roofline,scaling,stacking] [--n 1000]
        [--duration 600] [--peer PATH] [--scaling-n 100,1000,10000] [--scaling-t 300,600,1200]
        [--scaling-grid "100:300,600;1000:30,60"] [--repeats 1] [--out bench_results] [--tag X]

Cases (every timed case runs in its own spawned Python process, so that its peak RSS —
``resource.getrusage`` of that process — is its own and compilation state does not leak):

* **B1** — the paper's §7 case, the default ``engine.Study()`` (vel_rate matching, 15-state
  KF, physical tuning), N realisations × T s, 100 Hz IMU, 10 Hz filter. Four programs side
  by side, each on every host device as the engine runs (blocks split over devices, one
  single-device program each, dispatched together): truth (inverse mechanisation, flexure),
  truth + both IMU error models with their RNG, the physical chain (+ both strapdowns and
  the delay line), and the whole study through ``engine.run(histories=False)``. Stage
  figures are differences: strapdowns = chain − (truth + sensors), filter = study − chain.
  Compile time is separate: the stage programs are compiled ahead of time
  (``lower().compile()``, timed); for the study, the time of each chunk is the one
  ``engine.run`` returns (``chunk_wall_s``), and the compile time is the first chunk less
  the median of the others.
* **peer** — an independent hand-written implementation of the same chain (one Numba
  kernel, ``numba_chain.py``), given by ``--peer PATH`` or the environment variable
  ``TACMC_PEER`` (skipped, saying so, when neither is; it needs ``numba``: ``pip install -e
  '.[bench]'``, which ``make bench`` does). Run as it is, in its own process, at B1's N and
  T on as many threads as tacmc has host devices: ``SCRIPT _bench_inner --N N --T T
  --threads K --inner-out FILE`` (a warm-up, then one timed run). Recorded: its timed wall
  and CPU seconds (warm-up excluded), the warm-up, the process's peak RSS and CPU
  (``os.wait4``), its final μ/θ RMS; the script by file name and SHA-256, not by path.
  With B1 selected too, B1's study and the peer alternate (study, peer, study, peer, ...:
  ``--repeats`` pairs, each in its own process, so that both meet the same load), and the
  run ends on a table of the pairs, their medians and tacmc_B1_wall_excluding_compile /
  peer_wall (B1's "run" above over the peer's timed wall), with both final μ/θ RMS.
* **B2** — the study with ``filter.name=ukf`` and ``ssukf``; skipped, with the reason, while
  ``engine.validate_study`` rejects the name.
* **scaling** — the study at every N × T of ``--scaling-n`` × ``--scaling-t``: run time
  (compile excluded), the doubling ratio t(2T)/t(T) and t(10N)/t(N), peak RSS against T.
* **baseline** — the KF alone on identical recorded inputs (Φ, Q_d, z, H, R of the B1
  study, see ``kf_baseline.py``): a per-realisation NumPy loop against tacmc.filters.kalman under
  vmap + scan, and their ratio, measured in the same run.
* **roofline** — FLOPs per filter step by formula and by XLA's cost analysis; achieved
  fraction of the machine's FP64 peak for the KF alone and for the filter stage of B1.
* **dispatch** — both cores: the chain program on every device dispatched serially (as
  ``engine.run`` does) and from one thread per device, alternately, outputs compared bit
  for bit; prints when the serial dispatch loop returns (at once = asynchronous).
* **stacking** — a scan stacking small outputs at doubling lengths stays linear
  (jax-ml/jax#40101: quadratic in jaxlib ≥ 0.11.1).

Every timed region reports wall and CPU seconds (``time.process_time``, all threads) and
the 1-min load average around it: on a shared machine CPU seconds are the steadier figure.

``--quick`` runs every case at small sizes, to check that the suite works (seconds to a
few minutes); the figures it prints are not those of docs/speed.md. Results: ``bench_results/
bench[_quick].json`` (everything, with machine info) and ``bench[_quick].parquet`` (one
row per case × stage), each written atomically (temp file + rename).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULT_TAG = "BENCH_RESULT "


# --------------------------------------------------------------------------- workers
# Each runs in its own process: ``bench.py --worker JSON``; prints one RESULT_TAG line.

def _peak_rss_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


def _stage_fn(ch, stage: str):
    """fn(key) -> a small final state of one realisation for one stage of the chain."""
    import jax
    import jax.numpy as jnp

    import tacmc
    from tacmc.frames import normals
    from tacmc.frames.vec import V3
    from tacmc.sensors import imu as sensors
    from tacmc.truth import flexure, imu_truth

    cfg = ch.cfg
    h = ch.h
    if stage == "chain":  # everything the chain computes stays live (no dead code)
        return lambda k: ch.run(k)
    ec = cfg.errors
    fp = flexure.FlexureParams(jnp.asarray(ec.flexure_sigma_arcmin) * tacmc.units.ARCMIN,
                               jnp.asarray(ec.flexure_tau_s, dtype=jnp.float64))
    disc = flexure.discretise(fp, h)
    m_spec = sensors.preset(cfg.sensors.master_imu)
    s_spec = sensors.preset(cfg.sensors.slave_imu)
    n_imu = sensors.n_normals()

    def fn(key):
        real = ch.draw(key)
        c0 = ch.init(real)
        inst = imu_truth.installation(real.mount, real.lever_arm)
        m_err = sensors.Errors.of(real.master_errors)
        s_err = sensors.Errors.of(real.slave_errors)

        def epoch(carry, j):
            def step(c, _):
                k, node, th, thd, mi, si, acc = c
                if stage == "truth":  # the flexure's normals only
                    z = normals.draw(real.stream, k, 6, normals.domain(normals.STEP, 0))
                else:  # the chain's draw per IMU step
                    z = ch.step_normals(real.stream, k)
                th1, thd1 = flexure.advance(disc, th, thd, z[:6])
                inc = imu_truth.advance(real.motion, inst, ec.flexure_lever_arm, node, k * h,
                                        h, th, thd, th1, thd1)
                if stage == "truth":
                    acc = acc + inc.dtheta_s + inc.dv_s + inc.dtheta_m + inc.dv_m
                else:
                    a, b, mi = sensors.corrupt(m_spec, m_err, mi, inc.dtheta_m, inc.dv_m, h,
                                               z[6:6 + n_imu])
                    c_, d, si = sensors.corrupt(s_spec, s_err, si, inc.dtheta_s, inc.dv_s, h,
                                                z[6 + n_imu:6 + 2 * n_imu])
                    acc = acc + a + b + c_ + d
                return (k + 1, inc.end, th1, thd1, mi, si, acc), None

            return jax.lax.scan(step, carry, None, length=ch.steps_per_epoch)[0], None

        carry = (c0.k, imu_truth.Node.of(c0.node), V3.of(c0.flex.theta),
                 V3.of(c0.flex.theta_dot), sensors.State.of(c0.master_imu),
                 sensors.State.of(c0.slave_imu), V3.of(jnp.zeros(3)))
        return jax.lax.scan(epoch, carry, jnp.arange(ch.n_epochs))[0][-1].arr()

    return fn


def _device_groups(n: int):
    """The engine's split of realisation blocks over the local devices (tacmc.mc.engine.run):
    padded to a multiple of the device count and to at least two blocks per device."""
    import jax
    import numpy as np

    from tacmc.mc import batch

    devices = jax.local_devices()
    ndev = len(devices)
    ids = batch.blocks_for(np.arange(n))
    n_pad = max(-len(ids) % ndev, 2 * ndev - len(ids))
    ids = np.concatenate([ids, ids[-1] + 1 + np.arange(n_pad)])
    return devices, np.split(ids, ndev)


def _dispatch(compiled, args, mode: str):
    """Run one program per device and wait for all. ``serial``: called one after the other
    from this thread, as ``engine.run`` does; on this JAX's CPU backend each call executes
    inline in the calling thread (measured), so the devices run one after the other.
    ``threads``: one calling thread per device, so they run at the same time."""
    import jax

    if mode == "serial":
        t0 = time.perf_counter()
        outs = [c(*x) for c, x in zip(compiled, args, strict=True)]
        _dispatch.returned_s = time.perf_counter() - t0  # the loop returns after the runs
        return jax.block_until_ready(outs)
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(len(compiled)) as pool:
        return list(pool.map(lambda cx: jax.block_until_ready(cx[0](*cx[1])),
                             zip(compiled, args, strict=True)))


def worker_stages(a: dict) -> dict:
    """Truth, truth + sensors and the chain: each compiled AOT per device and run on all
    devices (dispatched as the engine does: serially), ``repeats`` times. With
    ``a["dispatch"]`` = ["serial", "threads"], each repeat runs both modes alternately on the
    same compiled programs and checks that their outputs are bit-identical."""
    import jax
    import jax.numpy as jnp

    from tacmc import chain
    from tacmc import schema as config
    from tacmc.mc import batch, engine

    ch = chain.build(config.ChainConfig(duration_s=a["duration_s"]))
    devices, groups = _device_groups(a["n"])
    base = jax.random.key(a.get("seed", 0))
    out = {}
    for stage in a["stages"]:
        fn = _stage_fn(ch, stage)
        # as many blocks at a time as the study's chunk program advances together
        work = engine.work_blocks(len(groups[0]))
        jitted = jax.jit(lambda k, ids, fn=fn, work=work: batch.map_blocks(fn, k, ids,
                                                                           work=work))
        args = [(jax.device_put(base, d), jax.device_put(jnp.asarray(g, jnp.int64), d))
                for d, g in zip(devices, groups, strict=True)]
        t0 = time.perf_counter()
        # the ids are traced: one program per group size (equal sizes: compiled once per
        # device, the second from the persistent cache)
        compiled = [jitted.lower(*x).compile() for x in args]
        compile_s = time.perf_counter() - t0
        modes = a.get("dispatch", ["serial"])
        times, cpu, res = {m: [] for m in modes}, {m: [] for m in modes}, {}
        returned = []
        for _ in range(a["repeats"]):
            for m in modes:
                t0, c0 = time.perf_counter(), time.process_time()
                res[m] = _dispatch(compiled, args, m)
                times[m].append(time.perf_counter() - t0)
                cpu[m].append(time.process_time() - c0)
                if m == "serial":
                    returned.append(_dispatch.returned_s)
        m0 = modes[0]
        out[stage] = {"compile_s": compile_s, "times_s": times[m0], "cpu_s": cpu[m0],
                      "serial_dispatch_returned_s": returned,
                      "median_s": statistics.median(times[m0]),
                      "median_cpu_s": statistics.median(cpu[m0])}
        if len(modes) > 1:
            import numpy as np

            leaves = [jax.tree.leaves(res[m]) for m in modes]
            out[stage]["modes"] = {m: {"times_s": times[m], "cpu_s": cpu[m],
                                       "median_s": statistics.median(times[m])}
                                   for m in modes}
            out[stage]["bit_identical"] = all(
                np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
                for other in leaves[1:] for x, y in zip(leaves[0], other, strict=True))
    return {"stages": out, "devices": len(devices), "peak_rss_mb": _peak_rss_mb()}


def _final_rms_arcmin(r: dict) -> dict:
    """RMS over the realisations of the final μ and θ errors (arcmin, per axis) of an
    ``engine.run(histories=False)`` result: the figures the peer reports beside its time."""
    import numpy as np

    from tacmc.units import ARCMIN

    fe = np.asarray(r["summary"]["final_error"])
    names = list(r["quantities"])
    out = {}
    for g in ("mu", "theta"):
        cols = [names.index(f"{g}_{ax}") for ax in "xyz" if f"{g}_{ax}" in names]
        out[f"{g}_rms_arcmin"] = (np.sqrt(np.mean(fe[:, cols] ** 2, axis=0)) / ARCMIN).tolist()
    return out


def worker_study(a: dict) -> dict:
    """engine.run(histories=False) of the default study (filter name / sizes from ``a``)."""
    from tacmc import schema as config
    from tacmc.mc import engine

    study = engine.Study(chain=config.ChainConfig(duration_s=a["duration_s"]))
    study.filter.name = a.get("filter", "kf")
    study.filter.chunk_s = a["chunk_s"]
    runs = []
    for _ in range(a["repeats"]):
        r = engine.run(study, a["n"], seed=a.get("seed", 0), progress=True, histories=False)
        runs.append({"wall_s": r["wall_s"], "first_chunk_s": r["first_chunk_s"],
                     **_final_rms_arcmin(r),
                     "setup_s": r["setup_s"], "chunk_s_wall": r["chunk_wall_s"],
                     "chunk_cpu_s": r["chunk_cpu_s"],
                     **engine.split_timings(r),  # compile_s, run_s, run_cpu_s
                     "diverged": int(r["diverged"].sum()), "devices": r["devices"],
                     "n_blocks": r["n_blocks"]})
    return {"runs": runs, "run_s": statistics.median(x["run_s"] for x in runs),
            "run_cpu_s": statistics.median(x["run_cpu_s"] for x in runs),
            "compile_s": runs[0]["compile_s"], "devices": runs[0]["devices"],
            "peak_rss_mb": _peak_rss_mb()}


def worker_baseline(a: dict) -> dict:
    """The KF alone on recorded inputs: NumPy per-realisation loop vs tacmc.filters.kalman
    (vmap+scan, realisations split over the devices), same inputs, same run; plus XLA's FLOP
    count."""
    import jax
    import numpy as np

    sys.path.insert(0, str(HERE))
    import kf_baseline

    t0 = time.perf_counter()
    x0, p0, phis, qds, zs, hs, rs = kf_baseline.record_inputs(a["n_real"], a["duration_s"])
    record_s = time.perf_counter() - t0
    m_real, k_n = phis.shape[:2]
    n, m = phis.shape[-1], zs.shape[-1]
    inp = (x0, p0, phis, qds, zs, hs, rs)
    # NumPy: one realisation after another (what a user would write), over a subset that
    # takes a few seconds
    n_np = min(m_real, a["n_numpy"])
    t_np, c_np = [], []
    for _ in range(a["repeats"]):
        t0, c0 = time.perf_counter(), time.process_time()
        ref = [kf_baseline.numpy_kf(*(v[i] for v in inp)) for i in range(n_np)]
        t_np.append(time.perf_counter() - t0)
        c_np.append(time.process_time() - c0)
    np_steps_s = n_np * k_n / statistics.median(t_np)
    # JAX: the realisations split over the devices, one program each, dispatched together
    devices = jax.local_devices()
    parts = np.array_split(np.arange(m_real), len(devices))
    fn = jax.jit(kf_baseline.jax_kf)
    args = [tuple(jax.device_put(v[idx], d) for v in inp) for idx, d in zip(parts, devices,
                                                                         strict=True)]
    t0 = time.perf_counter()
    compiled = [fn.lower(*x).compile() for x in args]
    compile_s = time.perf_counter() - t0
    t_jx, c_jx = [], []
    for _ in range(a["repeats"]):
        t0, c0 = time.perf_counter(), time.process_time()
        res = jax.block_until_ready([c(*x) for c, x in zip(compiled, args, strict=True)])
        t_jx.append(time.perf_counter() - t0)
        c_jx.append(time.process_time() - c0)
    jx_steps_s = m_real * k_n / statistics.median(t_jx)
    x_jax = np.concatenate([np.asarray(r[0]) for r in res])
    max_rel = max(float(np.max(np.abs(ref[i][0] - x_jax[i])) / np.max(np.abs(ref[i][0])))
                  for i in range(n_np))
    # XLA's count for one step, unbatched
    from tacmc.filters import kalman as kf_mod

    s0 = kf_mod.init(x0[0], p0[0])
    cost = jax.jit(kf_baseline.jax_kf_step).lower(s0, phis[0, 0], qds[0, 0], zs[0, 0],
                                                  hs[0, 0], rs[0, 0]).compile().cost_analysis()
    if isinstance(cost, list):
        cost = cost[0]
    return {"n_state": n, "n_meas": m, "epochs": k_n, "realisations_jax": m_real,
            "realisations_numpy": n_np, "record_s": record_s,
            "numpy_times_s": t_np, "numpy_cpu_s": c_np, "numpy_steps_per_s": np_steps_s,
            "numpy_steps_per_cpu_s": n_np * k_n / statistics.median(c_np),
            "jax_cpu_s": c_jx, "jax_steps_per_cpu_s": m_real * k_n / statistics.median(c_jx),
            "jax_compile_s": compile_s, "jax_times_s": t_jx, "jax_steps_per_s": jx_steps_s,
            "jax_devices": len(devices), "ratio": jx_steps_s / np_steps_s,
            "max_rel_diff_x": max_rel,
            "flops_formula": kf_baseline.flops_per_step(n, m),
            "flops_xla": float(cost.get("flops", float("nan"))),
            "peak_rss_mb": _peak_rss_mb()}


def worker_stacking(a: dict) -> dict:
    import jax
    import jax.numpy as jnp

    out = {}
    for n_s in a["n_steps"]:
        f = jax.jit(lambda x, n_s=n_s: jax.lax.scan(lambda c, _: (c * 0.999 + 1.0, c), x,
                                                    None, length=n_s)[1])
        x = jnp.ones(3)
        jax.block_until_ready(f(x))
        ts = []
        for _ in range(5):
            t0 = time.perf_counter()
            jax.block_until_ready(f(x))
            ts.append(time.perf_counter() - t0)
        out[str(n_s)] = statistics.median(ts)
    v = list(out.values())
    return {"times_s": out, "doubling_ratios": [b / a_ for a_, b in zip(v, v[1:], strict=False)]}


WORKERS = {"stages": worker_stages, "study": worker_study, "baseline": worker_baseline,
           "stacking": worker_stacking}


def _worker_main(spec: str) -> int:
    a = json.loads(spec)
    import tacmc

    tacmc.setup_process()  # one XLA device per core, the compilation cache

    res = WORKERS[a["kind"]](a)
    print(RESULT_TAG + json.dumps(res), flush=True)
    return 0


def spawn(kind: str, **a) -> dict:
    """Run one worker in a fresh process; return its result (or an error entry)."""
    a["kind"] = kind
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--worker",
                        json.dumps(a)], capture_output=True, text=True,
                       env=os.environ.copy())
    for line in p.stdout.splitlines():
        if line.startswith(RESULT_TAG):
            res = json.loads(line[len(RESULT_TAG):])
            res["process_s"] = time.perf_counter() - t0
            # other work on the machine slows a case down: the 1-min load before and after
            res["loadavg_1min"] = [load0, os.getloadavg()[0]]
            return res
    tail = "\n".join(p.stderr.strip().splitlines()[-15:])
    print(f"  worker {kind} failed (rc {p.returncode}):\n{tail}", flush=True)
    return {"error": tail, "returncode": p.returncode}


# --------------------------------------------------------------------------- the peer
# An independent hand-written implementation of the B1 chain (one Numba kernel), run as it
# is: ``SCRIPT _bench_inner --N N --T T --threads K --inner-out FILE`` does a warm-up (JIT
# or its cache), then one timed run, and writes its wall_s, cpu_s and final μ/θ RMS to FILE.

PEER_ENV = "TACMC_PEER"


def peer_script(a) -> tuple[str | None, str]:
    """(the peer script's path, "") or (None, why the peer case is skipped). ``--peer``
    wins over the environment variable; nothing is looked for anywhere else."""
    path = a.peer or os.environ.get(PEER_ENV, "")
    if not path:
        return None, f"skipped: no peer script given (--peer PATH or {PEER_ENV}=PATH)"
    if not Path(path).is_file():
        return None, f"skipped: the peer script {path!r} is not a file"
    import importlib.util

    if importlib.util.find_spec("numba") is None:
        return None, ("skipped: numba is not installed in this environment (the peer needs "
                      "it: pip install -e '.[bench]', as make bench does)")
    return path, ""


def _file_id(path: str) -> dict:
    """The peer as recorded: file name and SHA-256 (its path is the machine's, not kept)."""
    import hashlib

    return {"script": Path(path).name,
            "script_sha256": hashlib.sha256(Path(path).read_bytes()).hexdigest()}


def run_peer(script: str, n: int, t: float, threads: int) -> dict:
    """One run of the peer in a fresh process (in a temporary folder, its working
    directory); returns the peer's own JSON plus the whole process's peak RSS and CPU
    seconds (``os.wait4``: this child's rusage alone), its wall time, and the load average,
    or an error entry with the tail of its output."""
    import tempfile

    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="tacmc_peer_") as tmp:
        out, log_path = Path(tmp) / "peer.json", Path(tmp) / "peer.log"
        cmd = [sys.executable, str(Path(script).resolve()), "_bench_inner", "--N", str(n),
               "--T", repr(float(t)), "--threads", str(threads), "--inner-out", str(out)]
        t0 = time.perf_counter()
        with open(log_path, "w") as log:
            p = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=tmp,
                                 env=os.environ.copy())
            _, status, ru = os.wait4(p.pid, 0)
            p.returncode = os.waitstatus_to_exitcode(status)
        process_s = time.perf_counter() - t0
        text = log_path.read_text(errors="replace")
        res = json.loads(out.read_text()) if p.returncode == 0 and out.is_file() else None
    if res is None:
        tail = "\n".join(text.strip().splitlines()[-15:])
        print(f"  peer failed (rc {p.returncode}):\n{tail}", flush=True)
        return {"error": tail, "returncode": p.returncode}
    asked = {"N": n, "T_s": float(t), "threads": threads}
    got = {k: res.get(k) for k in asked}
    if got != asked:  # a peer that ran something else is no side-by-side figure
        msg = f"the peer ran {got}, not {asked}"
        print(f"  peer: {msg}", flush=True)
        return {"error": msg, "returncode": p.returncode, "peer": res}
    return {"peer": res, "wall_s": res["wall_s"], "cpu_s": res["cpu_s"],
            "compile_s": res.get("warmup_compile_s"),
            "mu_rms_arcmin": res.get("mu_rms"), "theta_rms_arcmin": res.get("theta_rms"),
            "peak_rss_mb": ru.ru_maxrss / 1024.0,  # KiB on Linux
            "process_cpu_s": ru.ru_utime + ru.ru_stime, "process_s": process_s,
            "loadavg_1min": [load0, os.getloadavg()[0]]}


def _rms_cols(res: dict) -> dict:
    """μ/θ RMS (arcmin) as one scalar column per axis, for the Parquet rows."""
    out = {}
    for g in ("mu", "theta"):
        v = res.get(f"{g}_rms_arcmin") or [None] * 3
        out.update({f"{g}_{ax}_rms_arcmin": x for ax, x in zip("xyz", v, strict=True)})
    return out


def _peer_row(res: dict, n: int, t: float, repeat: int, name: str) -> dict:
    return {"case": "peer", "stage": name, "filter": "kf", "n": n, "duration_s": t,
            "compile_s": res["compile_s"], "run_s": res["wall_s"], "run_cpu_s": res["cpu_s"],
            "realisation_steps_per_s": n * t * 100.0 / res["wall_s"],
            "filter_epochs_per_s": n * t * 10.0 / res["wall_s"],
            "peak_rss_mb": res["peak_rss_mb"], "devices": res["peer"].get("threads"),
            "loadavg_1min_end": res["loadavg_1min"][1], "repeat": repeat, **_rms_cols(res)}


def side_by_side(b1: list, peer: list) -> dict:
    """Pairs run one after the other (B1 study, peer, B1 study, peer, ...): each pair's B1
    wall excluding compilation (``run_s``, B1's definition) over the peer's timed wall
    (``wall_s``, its warm-up excluded), and the medians over the pairs in which both ran."""
    pairs = []
    for i, (b, p) in enumerate(zip(b1, peer, strict=True)):
        if "run_s" not in b or "wall_s" not in p:
            continue
        pairs.append({"pair": i + 1, "b1_run_s": b["run_s"], "b1_run_cpu_s": b["run_cpu_s"],
                      "peer_wall_s": p["wall_s"], "peer_cpu_s": p["cpu_s"],
                      "ratio": b["run_s"] / p["wall_s"],
                      "ratio_cpu": b["run_cpu_s"] / p["cpu_s"]})
    out = {"pairs": pairs}
    if pairs:
        med = {k: statistics.median(x[k] for x in pairs)
               for k in ("b1_run_s", "b1_run_cpu_s", "peer_wall_s", "peer_cpu_s", "ratio",
                         "ratio_cpu")}
        out["median"] = med
        out["ratio_of_medians"] = med["b1_run_s"] / med["peer_wall_s"]
    return out


def print_side_by_side(sbs: dict) -> None:
    h = sbs["header"]
    print(f"side by side: B1 study (engine.run, excl. compilation) and the peer "
          f"{h['script']} (timed run, warm-up excl.), {h['n']} × {h['duration_s']:g} s, "
          f"{h['threads']} threads / devices, alternated:")
    print(f"  {'pair':>6s} {'B1 wall':>9s} {'B1 CPU':>9s} {'peer wall':>10s} {'peer CPU':>9s} "
          f"{'B1/peer':>8s} {'(CPU)':>7s}")
    rows = [(str(x["pair"]), x) for x in sbs["pairs"]]
    if "median" in sbs:
        rows.append(("median", sbs["median"]))
    for lab, x in rows:
        print(f"  {lab:>6s} {x['b1_run_s']:8.2f}s {x['b1_run_cpu_s']:8.2f}s "
              f"{x['peer_wall_s']:9.2f}s {x['peer_cpu_s']:8.2f}s {x['ratio']:7.2f}× "
              f"{x['ratio_cpu']:6.2f}×")
    if "median" in sbs:
        print(f"  tacmc_B1_wall_excluding_compile / peer_wall: {sbs['ratio_of_medians']:.2f} "
              f"(ratio of the medians; median of the pairs' ratios "
              f"{sbs['median']['ratio']:.2f})")
    else:
        print("  no pair in which both ran")
    for g, sym in (("mu", "μ"), ("theta", "θ")):
        b, p = h.get(f"b1_{g}_rms_arcmin"), h.get(f"peer_{g}_rms_arcmin")
        if b and p:
            print(f"  final {sym} RMS (arcmin, x y z): tacmc "
                  f"{' '.join(f'{v:.2f}' for v in b)}, peer {' '.join(f'{v:.2f}' for v in p)}")
    print(flush=True)


# --------------------------------------------------------------------------- machine

def machine_info() -> dict:
    """CPU, cores, FP64 peak (with the assumption it rests on), JAX set-up."""
    info = {"python": platform.python_version(), "platform": platform.platform(),
            "hostname": platform.node()}
    flags, model, mhz = set(), platform.processor(), None
    try:
        with open("/proc/cpuinfo") as f:
            for ln in f:
                if ln.startswith("model name"):
                    model = ln.split(":", 1)[1].strip()
                elif ln.startswith("cpu MHz") and mhz is None:
                    mhz = float(ln.split(":", 1)[1])
                elif ln.startswith("flags") and not flags:
                    flags = set(ln.split(":", 1)[1].split())
    except OSError:
        pass
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    width = 8 if "avx512f" in flags else 4 if "avx2" in flags or "avx" in flags else 2
    fma = 2 if "fma" in flags else 1
    units = 2  # assumed: two vector FP pipes per core that each take an FMA
    per_cycle = width * fma * units
    ghz = (mhz or 0.0) / 1e3
    simd = "avx512f" if width == 8 else "avx2" if width == 4 else "sse2"
    info.update({
        "cpu_model": model, "cores": cores, "cpu_mhz": mhz, "simd": simd, "fma": fma == 2,
        "fp64_flops_per_cycle_per_core": per_cycle,
        "fp64_peak_gflops": cores * ghz * per_cycle,
        "peak_assumption": (f"{cores} cores × {ghz:.3f} GHz (cpu MHz, no turbo) × {per_cycle} "
                            f"FP64 FLOP/cycle = {width} lanes ({simd}) × {fma} (FMA) × "
                            f"{units} FMA pipes; a core that splits 512-bit ops into two "
                            f"256-bit halves (AMD Zen 4) reaches half of it"),
    })
    import jax
    import jaxlib

    import tacmc

    # the tacmc that ran (a clean export of a commit, or this checkout), relative to the
    # working directory where it lies below it: a result file holds no machine's path
    here = Path(tacmc.__file__).resolve().parent
    try:
        info["tacmc_path"] = str(here.relative_to(Path.cwd().resolve()))
    except ValueError:
        info["tacmc_path"] = here.name
    info.update({"jax": jax.__version__, "jaxlib": jaxlib.__version__,
                 "backend": jax.default_backend(), "device_count": jax.device_count(),
                 "x64": bool(jax.config.jax_enable_x64),
                 "tacmc_block": int(os.environ.get("TACMC_BLOCK", "16")),
                 "xla_flags": os.environ.get("XLA_FLAGS", "")})
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                             cwd=HERE).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "tacmc"],
                               capture_output=True, text=True, cwd=HERE).stdout.strip()
        info["git_rev"] = rev + ("+dirty" if dirty else "")
    except OSError:
        pass
    return info


# --------------------------------------------------------------------------- cases

def _study_row(case, res, n, t, filt, stage="study"):
    steps = n * t * 100.0
    run_s = res.get("run_s", float("nan"))
    return {"case": case, "stage": stage, "filter": filt, "n": n, "duration_s": t,
            "compile_s": res.get("compile_s"), "run_s": run_s,
            "run_cpu_s": res.get("run_cpu_s"),
            "realisation_steps_per_s": steps / run_s, "filter_epochs_per_s": n * t * 10 / run_s,
            "peak_rss_mb": res.get("peak_rss_mb"), "devices": res.get("devices"),
            "loadavg_1min_end": (res.get("loadavg_1min") or [None, None])[1],
            **_rms_cols((res.get("runs") or [{}])[0])}


def _chunk(a, t: float) -> float:
    """The engine chunk: the largest whole number of seconds ≤ min(--chunk-s, T/4) that
    divides T (≥ 4 chunks when T allows: the first one carries the compilation)."""
    c = max(1, int(min(a.chunk_s, t / 4)))
    while c > 1 and (t / c) % 1:
        c -= 1
    return float(c)


def _merge_studies(sds: list) -> dict:
    """The study results of several processes (one run each) as one, medians over them."""
    bad = [x for x in sds if "error" in x]
    if bad:
        return bad[0]
    runs = [r for x in sds for r in x["runs"]]
    return {"runs": runs, "run_s": statistics.median(x["run_s"] for x in sds),
            "run_cpu_s": statistics.median(x["run_cpu_s"] for x in sds),
            "compile_s": sds[0]["compile_s"], "devices": sds[0]["devices"],
            "peak_rss_mb": max(x["peak_rss_mb"] for x in sds),
            "process_s": sum(x["process_s"] for x in sds), "processes": len(sds),
            "loadavg_1min": [sds[0]["loadavg_1min"][0], sds[-1]["loadavg_1min"][1]]}


def _print_peer_run(i: int, r: dict) -> None:
    if "wall_s" in r:
        print(f"  peer run {i + 1}: wall {r['wall_s']:.2f} s, CPU {r['cpu_s']:.2f} s "
              f"(warm-up {r['compile_s']:.1f} s excluded), peak RSS {r['peak_rss_mb']:.0f} MB",
              flush=True)


def _peer_results(a, rows, report, peer: dict, runs: list) -> None:
    name = Path(peer["path"]).stem
    report["peer"].update({"runs": runs, "n": a.n, "duration_s": a.duration,
                           "threads": peer["threads"]})
    ok = [r for r in runs if "wall_s" in r]
    for i, r in enumerate(runs):
        if "wall_s" in r:
            rows.append(_peer_row(r, a.n, a.duration, i, name))
    if ok:
        report["peer"]["median_wall_s"] = statistics.median(r["wall_s"] for r in ok)
        report["peer"]["median_cpu_s"] = statistics.median(r["cpu_s"] for r in ok)


def case_peer(a, rows, report, peer: dict) -> None:
    """The peer alone (B1 not selected): ``--repeats`` runs, each in its own process."""
    print(f"peer: {report['peer']['script']}, {a.n} realisations × {a.duration:g} s, "
          f"{peer['threads']} threads", flush=True)
    runs = []
    for i in range(a.repeats):
        runs.append(run_peer(peer["path"], a.n, a.duration, peer["threads"]))
        _print_peer_run(i, runs[-1])
    _peer_results(a, rows, report, peer, runs)


def case_b1(a, rows, report, peer: dict | None = None):
    """B1; with ``peer``, its study and the peer alternate (study, peer, study, peer, ...:
    ``--repeats`` pairs, each run in its own process, the study once per process), so that
    both meet the same load, and the pairs' table goes into ``report["side_by_side"]``."""
    peer_rows: list = []  # after B1's own rows
    _case_b1(a, rows, report, peer, peer_rows)
    rows.extend(peer_rows)


def _case_b1(a, rows, report, peer, peer_rows):
    n, t = a.n, a.duration
    chunk = _chunk(a, t)
    print(f"B1: {n} realisations × {t:g} s (100 Hz IMU, 10 Hz 15-state KF, vel_rate)",
          flush=True)
    st = spawn("stages", n=n, duration_s=t, repeats=a.repeats,
               stages=["truth", "truth+sensors", "chain"])
    if peer is None:
        sd = spawn("study", n=n, duration_s=t, chunk_s=chunk, repeats=a.repeats)
    else:
        print(f"  study and peer {report['peer']['script']} alternated, {a.repeats} pairs, "
              f"{peer['threads']} threads", flush=True)
        sds, pruns = [], []
        for i in range(a.repeats):
            sds.append(spawn("study", n=n, duration_s=t, chunk_s=chunk, repeats=1))
            if "run_s" in sds[-1]:
                print(f"  study run {i + 1}: {sds[-1]['run_s']:.2f} s excl. compilation, "
                      f"CPU {sds[-1]['run_cpu_s']:.2f} s", flush=True)
            pruns.append(run_peer(peer["path"], n, t, peer["threads"]))
            _print_peer_run(i, pruns[-1])
        sd = _merge_studies(sds)
        _peer_results(a, peer_rows, report, peer, pruns)
        sbs = side_by_side(sds, pruns)
        first = next((r for r in pruns if "wall_s" in r), {})
        sbs["header"] = {"script": report["peer"]["script"], "n": n, "duration_s": t,
                         "threads": peer["threads"],
                         "b1_mu_rms_arcmin": (sd.get("runs") or [{}])[0].get("mu_rms_arcmin"),
                         "b1_theta_rms_arcmin":
                             (sd.get("runs") or [{}])[0].get("theta_rms_arcmin"),
                         "peer_mu_rms_arcmin": first.get("mu_rms_arcmin"),
                         "peer_theta_rms_arcmin": first.get("theta_rms_arcmin")}
        report["side_by_side"] = sbs
    report["B1"] = {"stages": st, "study": sd, "n": n, "duration_s": t, "chunk_s": chunk}
    if "error" in st or "error" in sd:
        return
    steps = n * t * 100.0
    med = {k: v["median_s"] for k, v in st["stages"].items()}
    med["study"] = sd["run_s"]
    cpu = {k: v["median_cpu_s"] for k, v in st["stages"].items()}
    cpu["study"] = sd["run_cpu_s"]
    report["B1"]["parts_cpu_s"] = {
        "truth": cpu["truth"], "sensors (IMU errors + RNG)": cpu["truth+sensors"] - cpu["truth"],
        "strapdowns + delay line": cpu["chain"] - cpu["truth+sensors"],
        "filter (15-state KF, vel_rate)": cpu["study"] - cpu["chain"]}
    parts = {"truth": med["truth"], "sensors (IMU errors + RNG)": med["truth+sensors"]
             - med["truth"], "strapdowns + delay line": med["chain"] - med["truth+sensors"],
             "filter (15-state KF, vel_rate)": med["study"] - med["chain"]}
    for k in ("truth", "truth+sensors", "chain"):
        v = st["stages"][k]
        rows.append({"case": "B1", "stage": k, "filter": "", "n": n, "duration_s": t,
                     "compile_s": v["compile_s"], "run_s": v["median_s"],
                     "run_cpu_s": v["median_cpu_s"],
                     "realisation_steps_per_s": steps / v["median_s"],
                     "filter_epochs_per_s": None, "peak_rss_mb": st["peak_rss_mb"],
                     "devices": st["devices"], "loadavg_1min_end": st["loadavg_1min"][1]})
    row = _study_row("B1", sd, n, t, "kf")
    if "ratio_of_medians" in report.get("side_by_side", {}):
        row["ratio_to_peer"] = report["side_by_side"]["ratio_of_medians"]
    rows.append(row)
    report["B1"]["parts_s"] = parts
    print(f"  {'program':36s} {'compile':>8s} {'run':>9s} {'CPU':>9s} {'M steps/s':>10s}")
    for k in ("truth", "truth+sensors", "chain"):
        v = st["stages"][k]
        print(f"  {k:36s} {v['compile_s']:7.1f}s {v['median_s']:8.2f}s "
              f"{v['median_cpu_s']:8.2f}s {steps / v['median_s'] / 1e6:10.3f}")
    print(f"  {'study (engine.run, histories=False)':36s} {sd['compile_s']:7.1f}s "
          f"{sd['run_s']:8.2f}s {sd['run_cpu_s']:8.2f}s {steps / sd['run_s'] / 1e6:10.3f}   "
          f"peak RSS {sd['peak_rss_mb']:.0f} MB, {sd['devices']} devices")
    print("  by difference (wall; CPU seconds, less sensitive to other load, in the JSON):")
    for k, v in parts.items():
        rate = (n * t * 10 if k.startswith("filter") else steps) / v if v > 0 else float("nan")
        unit = "filter epochs/s" if k.startswith("filter") else "realisation-steps/s"
        print(f"    {k:32s} {v:8.2f} s  {rate / 1e6:8.3f} M {unit}")
    scale = 600.0 / t  # B1 is 1000 × 600 s: a shorter run is scaled in T, not in N
    print(f"  B1 target ≤ 10 s (1000 × 600 s, run, excl. compile): {sd['run_s']:.1f} s for "
          f"{n} × {t:g} s" + (f", ≈ {sd['run_s'] * scale:.0f} s at 600 s" if scale != 1 else ""),
          flush=True)


def case_b2(a, rows, report):
    """The study with the UKF and the spherical-simplex UKF, beside the KF at the same size
    (same run), so that the sigma-point filters' cost is a measured ratio."""
    from tacmc import schema as config
    from tacmc.mc import engine

    n, t = a.n, a.duration
    report["B2"] = {}
    ok = []
    for name in ("ukf", "ssukf"):
        s = engine.Study(chain=config.ChainConfig(duration_s=t))
        s.filter.name = name
        try:
            engine.validate_study(s)
            ok.append(name)
        except config.ConfigError as e:
            msg = f"skipped: engine.validate_study rejects filter.name={name!r} ({e})"
            print(f"B2 {name}: {msg}", flush=True)
            report["B2"][name] = {"skipped": msg}
    if not ok:
        return
    b1 = report.get("B1", {}).get("study")
    names = ok if b1 and "run_s" in b1 else ["kf"] + ok
    if b1 and "run_s" in b1:
        report["B2"]["kf"] = b1
    for name in names:
        print(f"B2 {name}: {n} × {t:g} s", flush=True)
        sd = spawn("study", n=n, duration_s=t, chunk_s=_chunk(a, t), repeats=a.repeats,
                   filter=name)
        report["B2"][name] = sd
        if "error" not in sd:
            rows.append(_study_row("B2", sd, n, t, name))
    ref = report["B2"].get("kf", {})
    for name in ["kf"] + ok:
        sd = report["B2"].get(name, {})
        if "run_s" not in sd:
            continue
        extra = ""
        if "run_s" in ref and name != "kf":
            t_f = ref["run_s"]
            extra = (f", {sd['run_s'] / t_f:.2f}× the KF study; filter stage ≈ "
                     f"{(sd['run_s'] - t_f):.1f} s more than the KF's")
        print(f"  {name:6s} compile {sd['compile_s']:6.1f} s, run {sd['run_s']:8.2f} s "
              f"(CPU {sd['run_cpu_s']:.2f} s), peak RSS {sd['peak_rss_mb']:.0f} MB{extra}",
              flush=True)


def case_dispatch(a, rows, report):
    """Both cores: the chain program on every device, dispatched serially (as engine.run
    does) and from one thread per device, alternately, same compiled programs."""
    n, t = a.dispatch_n, a.dispatch_t
    print(f"dispatch: chain program, {n} realisations × {t:g} s, serial vs one thread per "
          f"device, {max(a.repeats, 3)} alternating repeats", flush=True)
    st = spawn("stages", n=n, duration_s=t, repeats=max(a.repeats, 3), stages=["chain"],
               dispatch=["serial", "threads"])
    report["dispatch"] = st
    if "error" in st:
        return
    v = st["stages"]["chain"]
    steps = n * t * 100.0
    for m, r in v["modes"].items():
        rows.append({"case": "dispatch", "stage": f"chain/{m}", "filter": "", "n": n,
                     "duration_s": t, "compile_s": v["compile_s"], "run_s": r["median_s"],
                     "run_cpu_s": statistics.median(r["cpu_s"]),
                     "realisation_steps_per_s": steps / r["median_s"],
                     "filter_epochs_per_s": None, "peak_rss_mb": st["peak_rss_mb"],
                     "devices": st["devices"], "loadavg_1min_end": st["loadavg_1min"][1]})
        runs = ", ".join(f"{x:.2f}" for x in r["times_s"])
        print(f"  {m:8s} median {r['median_s']:7.2f} s (runs {runs}); "
              f"CPU {statistics.median(r['cpu_s']):.2f} s", flush=True)
    ret = v["serial_dispatch_returned_s"]
    print(f"  serial: the dispatch loop returned after {', '.join(f'{x:.2f}' for x in ret)} s "
          f"of {', '.join(f'{x:.2f}' for x in v['modes']['serial']['times_s'])} s (async "
          f"dispatch would return at once)", flush=True)
    ratio = v["modes"]["serial"]["median_s"] / v["modes"]["threads"]["median_s"]
    print(f"  speed-up {ratio:.2f}×, outputs bit-identical: {v['bit_identical']}", flush=True)
    report["dispatch"]["speedup"] = ratio


def case_scaling(a, rows, report):
    ns = [int(x) for x in a.scaling_n.split(",")]
    ts = [float(x) for x in a.scaling_t.split(",")]
    cells = [(n, t) for n in ns for t in ts]
    if a.scaling_grid:  # "N:T,T,T;N:T,T" — per-N durations (full grids are long)
        cells = [(int(n_), float(t_)) for part in a.scaling_grid.split(";")
                 for n_, ts_ in [part.split(":")] for t_ in ts_.split(",")]
        ns = sorted({c[0] for c in cells})
        ts = sorted({c[1] for c in cells})
    print(f"scaling: cells {cells} (engine.run, histories=False)", flush=True)
    grid = {}
    # one chunk length per N (that of its shortest T): the same compiled program at every
    # T, so that peak memory and time compare like with like (longer T = more chunks)
    chunk_of = {n: _chunk(a, min(t for n_, t in cells if n_ == n)) for n in ns}
    for n, t in cells:
        if True:
            sd = spawn("study", n=n, duration_s=t, chunk_s=chunk_of[n], repeats=1)
            grid[(n, t)] = sd
            if "error" in sd:
                continue
            rows.append(_study_row("scaling", sd, n, t, "kf"))
            print(f"  N {n:6d} T {t:7g} s: run {sd['run_s']:8.2f} s, CPU {sd['run_cpu_s']:8.2f} s "
                  f"(compile "
                  f"{sd['compile_s']:5.1f} s), {n * t * 100 / sd['run_s'] / 1e6:6.3f} M "
                  f"realisation-steps/s, peak RSS {sd['peak_rss_mb']:7.0f} MB", flush=True)
    ratios_t, ratios_n = {}, {}
    for n in ns:
        tn = sorted(t for n_, t in grid if n_ == n)
        for t0, t1 in zip(tn, tn[1:], strict=False):
            a0, a1 = grid[(n, t0)], grid[(n, t1)]
            if "run_s" in a0 and "run_s" in a1:  # time per doubling of T (wall; CPU-s)
                ratios_t[f"N={n} T {t0:g}->{t1:g}"] = a1["run_s"] / a0["run_s"] * (t0 / t1) * 2
                ratios_t[f"N={n} T {t0:g}->{t1:g} (CPU)"] = (
                    a1["run_cpu_s"] / a0["run_cpu_s"] * (t0 / t1) * 2)
    for t in ts:
        nt = sorted(n_ for n_, t_ in grid if t_ == t)
        for n0, n1 in zip(nt, nt[1:], strict=False):
            a0, a1 = grid[(n0, t)], grid[(n1, t)]
            if "run_s" in a0 and "run_s" in a1:
                ratios_n[f"T={t:g} N {n0}->{n1}"] = a1["run_s"] / a0["run_s"]
                ratios_n[f"T={t:g} N {n0}->{n1} (CPU)"] = a1["run_cpu_s"] / a0["run_cpu_s"]
    for k, v in ratios_t.items():
        print(f"  doubling ratio (time per 2× T) {k}: {v:.2f} (target ≤ 2.2)")
    for k, v in ratios_n.items():
        print(f"  ratio {k}: {v:.2f}")
    report["scaling"] = {"grid": [{"n": n, "duration_s": t, **v} for (n, t), v in grid.items()],
                         "doubling_ratio_T": ratios_t, "ratio_N": ratios_n}


def case_baseline(a, rows, report, machine):
    print(f"baseline: KF alone on recorded inputs, {a.baseline_n} realisations × "
          f"{a.baseline_t:g} s, NumPy loop over {a.baseline_numpy_n} of them", flush=True)
    b = spawn("baseline", n_real=a.baseline_n, duration_s=a.baseline_t,
              n_numpy=a.baseline_numpy_n, repeats=max(a.repeats, 3))
    report["baseline"] = b
    if "error" in b:
        return
    fl = b["flops_formula"]["total"]
    peak = machine["fp64_peak_gflops"] * 1e9
    for impl, key in (("numpy-loop", "numpy_steps_per_s"),
                      ("tacmc.filters.kalman vmap+scan", "jax_steps_per_s")):
        rows.append({"case": "baseline", "stage": impl, "filter": "kf",
                     "n": b["realisations_numpy" if impl == "numpy-loop" else "realisations_jax"],
                     "duration_s": a.baseline_t, "compile_s": b["jax_compile_s"] if
                     impl != "numpy-loop" else None, "run_s": None,
                     "realisation_steps_per_s": None, "filter_epochs_per_s": b[key],
                     "peak_rss_mb": b["peak_rss_mb"], "devices": b["jax_devices"]})
    print(f"  NumPy per-realisation loop : {b['numpy_steps_per_s'] / 1e3:9.1f} k filter steps/s "
          f"({b['numpy_steps_per_cpu_s'] / 1e3:.1f} k per CPU-s)")
    print(f"  tacmc.filters.kalman per CPU-s         : {b['jax_steps_per_cpu_s'] / 1e3:9.1f} k "
          f"(ratio {b['jax_steps_per_cpu_s'] / b['numpy_steps_per_cpu_s']:.0f}× per CPU-s)")
    print(f"  tacmc.filters.kalman, vmap+scan, {b['jax_devices']} dev: "
          f"{b['jax_steps_per_s'] / 1e3:9.1f} k "
          f"filter steps/s   ratio {b['ratio']:.0f}×  (max rel. diff of x̂ "
          f"{b['max_rel_diff_x']:.1e})", flush=True)
    report["baseline"]["fraction_of_peak_kf"] = b["jax_steps_per_s"] * fl / peak


def case_roofline(a, report, machine):
    b = report.get("baseline", {})
    if "flops_formula" not in b:
        sys.path.insert(0, str(HERE))
        import kf_baseline

        b = {"flops_formula": kf_baseline.flops_per_step(15, 6)}
    ff = b["flops_formula"]
    peak = machine["fp64_peak_gflops"] * 1e9
    out = {"flops_per_step_formula": ff["total"], "flops_per_step_xla": b.get("flops_xla"),
           "peak_flops": peak, "peak_assumption": machine["peak_assumption"]}
    print("roofline: FLOPs per filter step (15 states, 6 measurements, dense, Joseph form)")
    for k, v in ff.items():
        if k != "total":
            print(f"    {k:36s} {v:8.0f}")
    print(f"    {'total (formula)':36s} {ff['total']:8.0f}   XLA cost analysis: "
          f"{b.get('flops_xla', float('nan')):.0f}")
    print(f"  FP64 peak {peak / 1e9:.1f} GFLOP/s: {machine['peak_assumption']}")
    if "jax_steps_per_s" in b:
        f_kf = b["jax_steps_per_s"] * ff["total"] / peak
        out["fraction_kf_alone"] = f_kf
        print(f"  KF alone (tacmc.filters.kalman vmap+scan): "
              f"{b['jax_steps_per_s'] * ff['total'] / 1e9:.2f} "
              f"GFLOP/s = {100 * f_kf:.2f} % of peak")
    b1 = report.get("B1", {})
    if "parts_s" in b1:
        t_f = b1["parts_s"]["filter (15-state KF, vel_rate)"]
        eps = b1["n"] * b1["duration_s"] * 10 / t_f if t_f > 0 else float("nan")
        f_st = eps * ff["total"] / peak
        out["fraction_filter_stage_B1"] = f_st
        print(f"  filter stage of B1 (study − chain): {eps / 1e3:.0f} k epochs/s = "
              f"{100 * f_st:.2f} % of peak (target ≥ 20 %)")
    report["roofline"] = out


def _write_atomic(path: Path, data: bytes):
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def write_results(out_dir: Path, stem: str, report: dict, rows: list, machine: dict):
    import io

    import pandas as pd

    out_dir.mkdir(parents=True, exist_ok=True)
    _write_atomic(out_dir / f"{stem}.json",
                  json.dumps(report, indent=2, default=str).encode())
    df = pd.DataFrame(rows)
    for k in ("cpu_model", "cores", "fp64_peak_gflops", "jax", "jaxlib", "device_count",
              "tacmc_block", "git_rev"):
        df[k] = machine.get(k)
    df["timestamp_utc"] = report["timestamp_utc"]
    df["loadavg_1min_start"] = report["loadavg_1min_start"]
    df["command"] = report["command"]
    buf = io.BytesIO()
    df.to_parquet(buf, index=False)
    _write_atomic(out_dir / f"{stem}.parquet", buf.getvalue())
    print(f"written {out_dir / stem}.json, .parquet")


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--worker"]:
        return _worker_main(argv[1])
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes: check the suite works")
    ap.add_argument("--cases",
                    default="B1,peer,B2,dispatch,baseline,roofline,scaling,stacking")
    ap.add_argument("--peer", default=None, help=f"the peer script (default: ${PEER_ENV}); "
                    "run at B1's --n and --duration, alternated with B1's study")
    ap.add_argument("--dispatch-n", type=int, default=None, help="(256) dispatch case N")
    ap.add_argument("--dispatch-t", type=float, default=None, help="(60) dispatch case T")
    ap.add_argument("--n", type=int, default=None, help="B1/B2 realisations (1000)")
    ap.add_argument("--duration", type=float, default=None, help="B1/B2 seconds (600)")
    ap.add_argument("--chunk-s", type=float, default=60.0, help="engine chunk (s)")
    ap.add_argument("--scaling-n", default=None, help="(100,1000,10000)")
    ap.add_argument("--scaling-t", default=None, help="(300,600,1200)")
    ap.add_argument("--scaling-grid", default="", help='per-N durations, "100:300,600;1000:30,60"'
                    ' (overrides --scaling-n/-t)')
    ap.add_argument("--baseline-n", type=int, default=None, help="(64) JAX realisations")
    ap.add_argument("--baseline-numpy-n", type=int, default=None, help="(8) NumPy loop")
    ap.add_argument("--baseline-t", type=float, default=None, help="(60) s of inputs")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--out", default="bench_results")
    ap.add_argument("--tag", default="", help="results file bench[_quick][_TAG].json")
    a = ap.parse_args(argv)
    q = a.quick
    defaults = {"n": 64 if q else 1000, "duration": 20.0 if q else 600.0,
                "scaling_n": "32,64" if q else "100,1000,10000",
                "scaling_t": "10,20,40" if q else "300,600,1200",
                "baseline_n": 32 if q else 64, "baseline_numpy_n": 4 if q else 8,
                "baseline_t": 20.0 if q else 60.0,
                "dispatch_n": 64 if q else 256, "dispatch_t": 10.0 if q else 60.0}
    for k, v in defaults.items():
        if getattr(a, k) is None:
            setattr(a, k, v)
    cases = [c.strip() for c in a.cases.split(",") if c.strip()]
    unknown = set(cases) - {"B1", "peer", "B2", "scaling", "baseline", "roofline", "stacking",
                            "dispatch"}
    if unknown:
        ap.error(f"unknown cases {sorted(unknown)}")
    import tacmc

    tacmc.setup_process()  # one XLA device per core, the compilation cache

    machine = machine_info()
    print(f"{machine['cpu_model']}, {machine['cores']} cores, jax {machine['jax']}, "
          f"{machine['device_count']} devices, block {machine['tacmc_block']}", flush=True)
    peer_path, why = peer_script(a) if "peer" in cases else (None, "")
    # the peer's path is this machine's: kept out of the results (file name and hash only)
    args = {**vars(a), "peer": Path(a.peer).name if a.peer else None}
    command = [Path(x).name if x == a.peer else
               f"--peer={Path(x[7:]).name}" if x.startswith("--peer=") else x for x in argv]
    report = {"timestamp_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
              "command": "python experiments/bench.py " + " ".join(command),
              "machine": machine, "quick": q, "args": args,
              "loadavg_1min_start": os.getloadavg()[0]}
    rows: list = []
    t0 = time.perf_counter()
    peer = None
    if "peer" in cases:
        if peer_path is None:
            print(f"peer: {why}", flush=True)
            report["peer"] = {"skipped": why}
        else:  # as many threads as tacmc has host devices
            report["peer"] = _file_id(peer_path)
            peer = {"path": peer_path, "threads": machine["device_count"]}
    if "B1" in cases:
        case_b1(a, rows, report, peer)
    elif peer is not None:
        case_peer(a, rows, report, peer)
    if "B2" in cases:
        case_b2(a, rows, report)
    if "baseline" in cases:
        case_baseline(a, rows, report, machine)
    if "roofline" in cases:
        case_roofline(a, report, machine)
    if "dispatch" in cases:
        case_dispatch(a, rows, report)
    if "scaling" in cases:
        case_scaling(a, rows, report)
    if "stacking" in cases:
        s = spawn("stacking", n_steps=[30_000, 60_000, 120_000])
        report["stacking"] = s
        if "times_s" in s:
            print("scan stacking, doubling T: " + ", ".join(
                f"{k}: {v * 1e3:.2f} ms" for k, v in s["times_s"].items())
                + f"; ratios {', '.join(f'{r:.2f}' for r in s['doubling_ratios'])} "
                  "(linear = 2)", flush=True)
    if "side_by_side" in report:  # last, so that it is the figure the run ends on
        print_side_by_side(report["side_by_side"])
    report["total_s"] = time.perf_counter() - t0
    stem = ("bench_quick" if q else "bench") + (f"_{a.tag}" if a.tag else "")
    write_results(Path(a.out), stem, report, rows, machine)
    return 0


if __name__ == "__main__":
    sys.exit(main())
