"""Scaling over devices: throughput of the batched kernels on 1, 2, 4, 8 local devices, and
the same work split over processes of one ``jax.distributed`` job.

Kernels (``--kernels``): ``shooting`` (``min_speed_release``, ``--n-shooting`` points),
``labelling`` (``solve_release_batch`` on conveyor targets, the kernel of the workspace
labelling, ``--n-labelling`` points), ``episodes`` (``sim.simulate`` of the default scenario,
``--n-episodes``) and ``em`` (one EM fit, ``learning.em.fit``, of ``--n-em`` synthetic 7-D
points from 40 Gaussians, K = 40, a fixed 20 iterations: its chunks split over the devices and
the statistics summed; compared to 1e-4, the summation order differs). For each device count
``d`` (those of ``--devices`` that exist) it reports the time of one call after a compiling
call, the throughput and the efficiency ``T(1) / (d T(d))``, and checks that the results equal
the one-device results (statuses and flags exactly, floats to 1e-5, iteration counts within
one: XLA vectorises a shard and the whole batch differently, which moves the last bit, and a
Newton stop test at round-off level can then take one more step: 2 of 2,000 shooting points on
the CPU).

    python experiments/bench_parallel.py                                  # all local GPUs
    XLA_FLAGS=--xla_force_host_platform_device_count=4 \\
        python experiments/bench_parallel.py --n-shooting 2000 --kernels shooting  # CPU check
    python experiments/bench_parallel.py --processes 2 --kernels shooting  # jax.distributed

EM is one data set, not a batch of independent rows, so it has no ``--processes`` form (its
processes would have to share one mesh); the others do.

With ``--processes P`` the script starts P copies of itself as the processes of one
``jax.distributed`` job on this host (``JAXTOSS_COORDINATOR`` and friends, as
``jaxtoss.parallel.initialize_distributed`` reads them; on a SLURM cluster the job's
environment gives them), each solving its ``process_slice`` of the batch on its local
devices and writing its shard; the parent merges the shards and compares them with a
single-process run.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import socket
import subprocess
import sys
import tempfile
import time

import numpy as np

KERNELS = ("shooting", "labelling", "episodes", "em")
EM_K, EM_DIM, EM_ITERATIONS = 40, 7, 20


def _inputs(kernel, n, seed=0):
    rng = np.random.default_rng(seed)
    if kernel == "shooting":
        x = rng.uniform([0.4, -0.8, -0.5], [2.5, 0.8, 0.8], (n, 3)).astype(np.float32)
        return x, rng.uniform(0.0, 0.12, n).astype(np.float32)
    if kernel == "labelling":
        return (rng.uniform([0.6, -0.4, 0.0], [0.95, 0.4, 0.3], (n, 3)).astype(np.float32),)
    if kernel == "em":
        centres = rng.normal(0.0, 3.0, (EM_K, EM_DIM))
        x = centres[rng.integers(0, EM_K, n)] + rng.normal(0.0, 1.0, (n, EM_DIM))
        return (x.astype(np.float32),)
    return (n,)


def _call(kernel, args, devices, rows=slice(None)):
    """One call of ``kernel`` on ``args[rows]``; a dict of numpy result fields."""
    import jax

    if kernel == "shooting":
        from jaxtoss.flight import shooting

        x, eta = args
        res = shooting.min_speed_release(x[rows], eta[rows], devices=devices)
        return {k: np.asarray(v) for k, v in res._asdict().items()}
    if kernel == "labelling":
        from jaxtoss.planning import release

        (x,) = args
        res = release.solve_release_batch(x[rows], 0.1, method="vmap", devices=devices)
        return {"status": np.asarray(res.status), "q": np.asarray(res.q),
                "feasible": np.asarray(res.feasible)}
    if kernel == "em":
        from jaxtoss.learning import em

        (x,) = args
        cfg = em.EMConfig(max_iterations=EM_ITERATIONS, tol=0.0)
        gmm, info = em.fit(x[rows], EM_K, jax.random.key(0), config=cfg, devices=devices)
        return {"means": np.asarray(gmm.means), "weights": np.asarray(gmm.weights),
                "log_likelihood": np.asarray(info.log_likelihood)}
    from jaxtoss import sim

    (n,) = args
    keys = np.arange(n)[rows]
    ep = sim.simulate(sim.Scenario(), n_episodes=len(keys), key=jax.random.key(0),
                      method="vmap", devices=devices)
    return {"status": np.asarray(ep.status), "landing_error": np.asarray(ep.landing_error)}


def _same(a, b, tol=1e-5):
    """Equal up to float32 rounding: floats to ``tol``, statuses and flags exactly, iteration
    counts within one (a stop test at round-off level can take one more step)."""
    for k in a:
        x, y = a[k], b[k]
        if k == "iterations":
            if np.max(np.abs(x.astype(int) - y.astype(int)), initial=0) > 1:
                return False
        elif x.dtype.kind in "biu":
            if not np.array_equal(x, y):
                return False
        elif not np.allclose(x, y, rtol=tol, atol=tol, equal_nan=True):
            return False
    return True


def devices_sweep(kernels, counts, sizes):
    import jax

    from jaxtoss import parallel

    local = len(jax.local_devices())
    rows = []
    for kernel in kernels:
        args = _inputs(kernel, sizes[kernel])
        base = None
        for d in [c for c in counts if c <= local]:
            devs = parallel.device_list(d)
            _call(kernel, args, devs)  # compile
            t0 = time.perf_counter()
            out = _call(kernel, args, devs)
            t = time.perf_counter() - t0
            if base is None:
                base = (t, out)
            rows.append({"kernel": kernel, "devices": d, "n": sizes[kernel], "seconds": t,
                         "rate": sizes[kernel] / t, "efficiency": base[0] / (d * t),
                         "equal": _same(out, base[1], 1e-4 if kernel == "em" else 1e-5)})
            r = rows[-1]
            print(f"| {kernel} | {d} | {r['n']} | {t:.3f} | {r['rate']:.4g} | "
                  f"{r['efficiency']:.0%} | {r['equal']} |", flush=True)
    return rows


def process_main(kernel, n, out):
    from jaxtoss import parallel

    parallel.initialize_distributed()
    import jax

    rows = parallel.process_slice(n)
    t0 = time.perf_counter()
    res = _call(kernel, _inputs(kernel, n), None, rows)
    np.savez(out, seconds=time.perf_counter() - t0, index=jax.process_index(), **res)


def processes_sweep(kernel, n, count):
    with socket.socket() as s:
        s.bind(("localhost", 0))
        port = s.getsockname()[1]
    tmp = pathlib.Path(tempfile.mkdtemp())
    procs = []
    for i in range(count):
        env = dict(os.environ, JAXTOSS_COORDINATOR=f"localhost:{port}",
                   JAXTOSS_NUM_PROCESSES=str(count), JAXTOSS_PROCESS_ID=str(i))
        procs.append(subprocess.Popen([sys.executable, __file__, "--worker", kernel, str(n),
                                       str(tmp / f"p{i}.npz")], env=env))
    t0 = time.perf_counter()
    if any(p.wait() for p in procs):
        raise SystemExit("a process of the job failed")
    wall = time.perf_counter() - t0
    from jaxtoss import parallel

    parts = [dict(np.load(tmp / f"p{i}.npz")) for i in range(count)]
    merged = parallel.merge_shards([{k: v for k, v in p.items() if k not in ("seconds", "index")}
                                    for p in parts])
    single = _call(kernel, _inputs(kernel, n), None)
    ok = _same(merged, single)
    solve = ", ".join(f"{float(p['seconds']):.2f}" for p in parts)
    print(f"{count} processes of one jax.distributed job, {kernel} x {n}: wall {wall:.2f} s "
          f"(compile included), per-process solve {solve} s; merged == single: {ok}")
    return ok


def main():
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":
        process_main(sys.argv[2], int(sys.argv[3]), sys.argv[4])
        return
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--kernels", default=",".join(KERNELS))
    p.add_argument("--devices", default="1,2,4,8")
    p.add_argument("--n-shooting", type=int, default=100_000)
    p.add_argument("--n-labelling", type=int, default=100_000)
    p.add_argument("--n-episodes", type=int, default=10_000)
    p.add_argument("--n-em", type=int, default=1_000_000)
    p.add_argument("--processes", type=int, default=0, help="run as P processes instead")
    p.add_argument("--json", help="write the rows here")
    a = p.parse_args()
    kernels = [k for k in a.kernels.split(",") if k]
    sizes = {"shooting": a.n_shooting, "labelling": a.n_labelling, "episodes": a.n_episodes,
             "em": a.n_em}
    if a.processes:
        if "em" in kernels:
            p.error("--processes: the em kernel is one data set (see the docstring)")
        ok = all(processes_sweep(k, sizes[k], a.processes) for k in kernels)
        raise SystemExit(0 if ok else 1)
    import jax

    print(f"# {jax.devices()[0].device_kind} x {len(jax.local_devices())}, jax {jax.__version__}"
          f", {time.strftime('%Y-%m-%d')}")
    print("| kernel | devices | batch | s | per s | efficiency | equal to 1 device |")
    print("|---|---:|---:|---:|---:|---:|---|")
    rows = devices_sweep(kernels, [int(c) for c in a.devices.split(",")], sizes)
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(rows, indent=1))
    if not all(r["equal"] for r in rows):
        raise SystemExit("sharded results differ from one device")


if __name__ == "__main__":
    main()
