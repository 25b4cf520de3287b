"""Benchmark: feasible release state (Algorithm 1), single calls and batches.

Rows: median single jitted ``solve_release`` per backend over landing points on the conveyor
(x = 0.7-0.9 m, |y| <= 0.4 m, z = 0.25 m, the paper's tray surface), for the shipped config
and for the paper's rule (no polish, stop at the first state within 5 cm) in the same process;
then ``solve_release_batch`` (jax backend, ``method`` loop on a CPU / vmap on a GPU) over
``--n`` points in a wider region, with the success rate, the distribution of iterations and
statuses and the landing errors (exact model).

    python experiments/bench_release.py --n 256                      # CPU
    python experiments/bench_release.py --n 100000 --backends jax    # GPU (chunks of --chunk)

On a CPU, single-call latency improves when XLA runs each small op on one thread:
``XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"``.
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import numpy as np

from jaxtoss import release as R

PAPER_RULE = R.ReleaseConfig(polish_iterations=0, accurate_tol=R.ReleaseConfig().landing_tol)


def conveyor_points(n, seed, x=(0.7, 0.9), y=(-0.4, 0.4)):
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(*x, n), rng.uniform(*y, n), np.full(n, 0.25)], -1)


def single_rows(points, eta, backend, config, label):
    t0 = time.perf_counter()
    jax.block_until_ready(R.solve_release(points[0], eta, backend=backend, config=config))
    compile_s = time.perf_counter() - t0
    times, feas, its, errs = [], [], [], []
    for p in points:
        t0 = time.perf_counter()
        out = jax.block_until_ready(R.solve_release(p, eta, backend=backend, config=config))
        times.append(time.perf_counter() - t0)
        feas.append(bool(out.feasible))
        its.append(int(out.iterations))
        errs.append(float(out.landing_error))
    errs = np.asarray(errs)[np.asarray(feas)]
    return (f"single, {backend}, {label}", 1, compile_s, float(np.median(times)),
            float(np.mean(feas)), float(np.median(its)),
            float(np.median(errs)) * 1e3 if errs.size else float("nan"))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--single", type=int, default=16, help="points for the single-call rows")
    ap.add_argument("--n", type=int, default=256, help="batch size of the batched row")
    ap.add_argument("--chunk", type=int, default=None)
    ap.add_argument("--method", default=None, help="batch method (default: loop CPU, vmap GPU)")
    ap.add_argument("--backends", default="clarabel,jax")
    ap.add_argument("--no-paper", action="store_true", help="skip the paper-rule rows")
    args = ap.parse_args()
    dev = jax.devices()[0]
    print(f"device: {dev.device_kind} ({dev.platform}), jax {jax.__version__}, "
          f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}")
    eta = 0.0224
    rows = []
    pts = conveyor_points(args.single, 1)
    for backend in args.backends.split(","):
        rows.append(single_rows(pts, eta, backend, R.ReleaseConfig(), "shipped"))
        if not args.no_paper:
            rows.append(single_rows(pts, eta, backend, PAPER_RULE, "paper rule"))
    batch = conveyor_points(args.n, 2, x=(0.6, 1.2), y=(-0.6, 0.6))
    chunk = args.chunk or args.n
    t0 = time.perf_counter()
    jax.block_until_ready(R.solve_release_batch(batch[:chunk], eta, chunk_size=chunk,
                                                method=args.method))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    out = jax.block_until_ready(R.solve_release_batch(batch, eta, chunk_size=chunk,
                                                      method=args.method))
    run_s = time.perf_counter() - t0
    feas = np.asarray(out.feasible)
    its = np.asarray(out.iterations)
    err = np.asarray(out.landing_error)
    rows.append((f"batch, jax, {args.method or 'default'}", args.n, compile_s, run_s,
                 float(feas.mean()), float(np.median(its)),
                 float(np.median(err[feas])) * 1e3 if feas.any() else float("nan")))
    print(f"\nbatch of {args.n} (x 0.6-1.2, |y| <= 0.6, z 0.25): feasible {feas.mean():.3f}, "
          f"{args.n / run_s:.1f} solves/s")
    print("iterations: " + ", ".join(f"p{q}={np.percentile(its, q):.0f}"
                                      for q in (10, 50, 90, 100)))
    names = [s.name for s in R.ReleaseStatus]
    counts = np.bincount(np.asarray(out.status), minlength=len(names))
    print("statuses: " + ", ".join(f"{n}={c}" for n, c in zip(names, counts) if c))
    if feas.any():
        e = err[feas]
        print(f"landing error of feasible releases: median {np.median(e) * 1e3:.1f} mm, "
              f"p90 {np.percentile(e, 90) * 1e3:.1f} mm, max {e.max() * 1e3:.1f} mm, "
              f"<= 5 mm: {np.mean(e <= 5e-3):.3f}")
    print("\n| case | batch | compile+first (s) | median / batch time (s) | feasible "
          "| iterations p50 | error p50 (mm) |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name, b, c, r, f, it, e in rows:
        print(f"| {name} | {b} | {c:.1f} | {r:.4g} | {f:.3f} | {it:.0f} | {e:.1f} |")


if __name__ == "__main__":
    main()
