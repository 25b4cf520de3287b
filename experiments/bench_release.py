"""Benchmark: feasible release state (Algorithm 1), single calls and batches.

Rows: median single jitted ``solve_release`` per backend over a set of landing points on the
conveyor (x = 0.7-0.9 m, |y| <= 0.4 m, z = 0.25 m, the paper's tray surface); a batched
``solve_release_batch`` (jax backend) over ``--n`` points in a wider region, with the success
rate, the distribution of iterations and statuses and the landing errors (exact model).

    python experiments/bench_release.py --n 256          # CPU
    python experiments/bench_release.py --n 100000       # GPU
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

from jaxtoss import release as R


def conveyor_points(n, seed, x=(0.7, 0.9), y=(-0.4, 0.4)):
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(*x, n), rng.uniform(*y, n), np.full(n, 0.25)], -1)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--single", type=int, default=8, help="points for the single-call rows")
    ap.add_argument("--n", type=int, default=256, help="batch size of the batched row")
    ap.add_argument("--chunk", type=int, default=None)
    ap.add_argument("--backends", default="clarabel,jax")
    args = ap.parse_args()
    dev = jax.devices()[0]
    print(f"device: {dev.device_kind} ({dev.platform}), jax {jax.__version__}")
    eta = 0.0224
    rows = []
    pts = conveyor_points(args.single, 1)
    for backend in args.backends.split(","):
        t0 = time.perf_counter()
        jax.block_until_ready(R.solve_release(pts[0], eta, backend=backend))
        compile_s = time.perf_counter() - t0
        times, feas = [], []
        for p in pts:
            t0 = time.perf_counter()
            out = jax.block_until_ready(R.solve_release(p, eta, backend=backend))
            times.append(time.perf_counter() - t0)
            feas.append(bool(out.feasible))
        rows.append((f"single, {backend}", 1, compile_s, float(np.median(times)),
                     float(np.mean(feas))))
    batch = conveyor_points(args.n, 2, x=(0.6, 1.2), y=(-0.6, 0.6))
    t0 = time.perf_counter()
    out = jax.block_until_ready(R.solve_release_batch(batch[:min(8, args.n)], eta,
                                                      chunk_size=args.chunk))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    out = jax.block_until_ready(R.solve_release_batch(batch, eta, chunk_size=args.chunk))
    run_s = time.perf_counter() - t0
    feas = np.asarray(out.feasible)
    rows.append((f"batch, jax", args.n, compile_s, run_s, float(feas.mean())))
    its = np.asarray(out.iterations)
    err = np.asarray(out.landing_error)
    print(f"\nbatch of {args.n} (x 0.6-1.2, |y| <= 0.6, z 0.25): feasible {feas.mean():.3f}")
    print("iterations: " + ", ".join(f"p{q}={np.percentile(its, q):.0f}"
                                      for q in (10, 50, 90, 100)))
    names = [s.name for s in R.ReleaseStatus]
    counts = np.bincount(np.asarray(out.status), minlength=len(names))
    print("statuses: " + ", ".join(f"{n}={c}" for n, c in zip(names, counts) if c))
    if feas.any():
        e = err[feas]
        print(f"landing error of feasible releases: median {np.median(e) * 1e3:.1f} mm, "
              f"p90 {np.percentile(e, 90) * 1e3:.1f} mm, max {e.max() * 1e3:.1f} mm, "
              f"<= 1 mm: {np.mean(e <= 1e-3):.3f}")
    print("\n| case | batch | compile+first (s) | median / batch time (s) | feasible |")
    print("|---|---:|---:|---:|---:|")
    for name, b, c, r, f in rows:
        print(f"| {name} | {b} | {c:.1f} | {r:.4g} | {f:.3f} |")


if __name__ == "__main__":
    main()
