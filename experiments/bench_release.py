"""Benchmark: feasible release state (Algorithm 1), single calls and batches.

Rows, all in one process (machines here are noisy: compare ratios within a run):

* median single jitted ``solve_release`` per backend over ``--single`` conveyor targets
  (x 0.6-0.95 m, |y| <= 0.4 m, z 0-0.3 m: the region of the grasp-closure issue), for the
  shipped config, for the paper's rule (no polish, stop at the first state within 5 cm), and
  for the solver of an earlier git revision (``--previous REV``; its states re-checked with
  today's ``check_release``, so a state that lets the grasp drift counts as infeasible);
* the closure of the returned grasps: worst pad-distance error, relative rotation, box
  orientation and spin among the feasible states;
* ``solve_release_batch`` (jax backend, ``--method`` loop on a CPU / vmap on a GPU, or a
  comma list such as ``vmap,queue`` measured one after the other) over
  ``--n`` conveyor targets with ``max_release_spin`` 0.1 (default) and 1.0 (what allowing spin
  buys), and over ``--n`` points of a wider region (x 0.6-1.2, |y| <= 0.6, z 0.25), with the
  success rate, iterations, statuses and landing errors (exact model).

    python experiments/bench_release.py                                  # CPU
    python experiments/bench_release.py --n 100000 --backends jax --single 0   # GPU

On a CPU, single-call latency improves when XLA runs each small op on one thread:
``XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"``.
"""

from __future__ import annotations

import argparse
import collections
import importlib.util
import os
import subprocess
import sys
import tempfile
import time

import jax
import numpy as np

from jaxtoss.planning import release as R

PAPER_RULE = R.ReleaseConfig(polish_iterations=0, accurate_tol=R.ReleaseConfig().landing_tol)
ETA = 0.0224


def conveyor_points(n, seed, x=(0.6, 0.95), y=(-0.4, 0.4), z=(0.0, 0.3)):
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(*x, n), rng.uniform(*y, n), rng.uniform(*z, n)], -1)


def load_previous(rev: str):
    """The release module (``jaxtoss/planning/release.py``) of git revision ``rev``, imported
    as a separate module."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    for where in ("jaxtoss/planning/release.py", "jaxtoss/release.py"):  # after / before the
        got = subprocess.run(["git", "-C", root, "show", f"{rev}:{where}"],  # layout move
                             capture_output=True, text=True)
        if got.returncode == 0:
            break
    else:
        raise SystemExit(f"--previous {rev}: no release module at that revision")
    src = got.stdout
    path = os.path.join(tempfile.mkdtemp(), "release_previous.py")
    with open(path, "w") as f:
        f.write(src)
    spec = importlib.util.spec_from_file_location("release_previous", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["release_previous"] = module
    spec.loader.exec_module(module)
    return module


def closure_of(states, points):
    """Worst closure measures over the states, recomputed by ``check_release``."""
    checks = [R.check_release(s.q, s.dq, p, ETA) for s, p in zip(states, points)]
    feas = np.array([bool(c.feasible) for c in checks])
    worst = {}
    for name in ("pad_distance_error", "pad_rotation_error", "orientation_error", "spin"):
        v = np.abs(np.array([float(getattr(c, name)) for c in checks]))
        worst[name] = float(v.max()) if v.size else float("nan")
    return feas, worst


def single_rows(points, solve, label):
    """Median single-call time, feasibility under today's checks, closure of the grasps."""
    t0 = time.perf_counter()
    jax.block_until_ready(solve(points[0]))
    compile_s = time.perf_counter() - t0
    times, states, its = [], [], []
    for p in points:
        t0 = time.perf_counter()
        out = jax.block_until_ready(solve(p))
        times.append(time.perf_counter() - t0)
        states.append(jax.tree.map(np.asarray, out))
        its.append(int(out.iterations))
    claimed = np.array([bool(s.feasible) for s in states])
    feas, worst = closure_of(states, points)
    errs = np.array([float(s.landing_error) for s in states])[feas]
    return dict(case=label, compile_s=compile_s, median_ms=1e3 * float(np.median(times)),
                claimed=float(claimed.mean()), feasible=float(feas.mean()),
                iterations=float(np.median(its)),
                error_mm=1e3 * float(np.median(errs)) if errs.size else float("nan"),
                distance_mm=1e3 * worst["pad_distance_error"],
                twist_deg=np.degrees(worst["pad_rotation_error"]),
                tilt_deg=np.degrees(worst["orientation_error"]), spin=worst["spin"])


def batch_row(points, label, config, method, chunk):
    chunk = chunk or len(points)
    t0 = time.perf_counter()
    jax.block_until_ready(R.solve_release_batch(points[:chunk], ETA, chunk_size=chunk,
                                                method=method, config=config))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    out = jax.block_until_ready(R.solve_release_batch(points, ETA, chunk_size=chunk,
                                                      method=method, config=config))
    run_s = time.perf_counter() - t0
    feas, its = np.asarray(out.feasible), np.asarray(out.iterations)
    err = np.asarray(out.landing_error)[feas]
    counts = collections.Counter(R.ReleaseStatus(int(s)).name for s in np.asarray(out.status))
    print(f"\n{label}: {len(points)} points, feasible {feas.mean():.3f}, "
          f"{len(points) / run_s:.1f} solves/s; iterations "
          + ", ".join(f"p{q}={np.percentile(its, q):.0f}" for q in (10, 50, 90, 100)))
    print("  statuses: " + ", ".join(f"{n}={c}" for n, c in sorted(counts.items())))
    if err.size:
        print(f"  landing error of feasible releases: median {np.median(err) * 1e3:.1f} mm, "
              f"p90 {np.percentile(err, 90) * 1e3:.1f} mm, max {err.max() * 1e3:.1f} mm, "
              f"<= 5 mm: {np.mean(err <= 5e-3):.3f}")
        print(f"  closure of the feasible states: |distance error| max "
              f"{np.abs(np.asarray(out.check.pad_distance_error)[feas]).max() * 1e3:.3f} mm, "
              f"twist max {np.degrees(np.asarray(out.check.pad_rotation_error)[feas].max()):.3f}"
              f" deg, tilt max "
              f"{np.degrees(np.asarray(out.check.orientation_error)[feas].max()):.3f} deg, "
              f"spin max {np.asarray(out.check.spin)[feas].max():.3f} rad/s")
    return dict(case=label, n=len(points), compile_s=compile_s, run_s=run_s,
                feasible=float(feas.mean()), iterations=float(np.median(its)),
                error_mm=1e3 * float(np.median(err)) if err.size else float("nan"))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--single", type=int, default=16, help="points for the single-call rows")
    ap.add_argument("--n", type=int, default=256, help="batch size of the batched rows")
    ap.add_argument("--chunk", type=int, default=None)
    ap.add_argument("--method", default=None,
                    help="batch methods, comma-separated: loop, vmap, queue (default: loop "
                         "CPU, vmap GPU), each in the same process")
    ap.add_argument("--cases", default="conveyor,spin,wide",
                    help="batch rows: conveyor (spin <= 0.1), spin (<= 1.0), wide")
    ap.add_argument("--backends", default="clarabel,jax")
    ap.add_argument("--no-paper", action="store_true", help="skip the paper-rule rows")
    ap.add_argument("--previous", default=None,
                    help="git revision whose release.py runs beside today's (e.g. HEAD~1)")
    args = ap.parse_args()
    dev = jax.devices()[0]
    print(f"device: {dev.device_kind} ({dev.platform}), jax {jax.__version__}, "
          f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}")
    prev = load_previous(args.previous) if args.previous else None
    singles = []
    pts = conveyor_points(args.single, 1)
    for backend in args.backends.split(",") if args.single else ():
        def ours(p, backend=backend, config=R.ReleaseConfig()):
            return R.solve_release(p, ETA, backend=backend, config=config)

        singles.append(single_rows(pts, ours, f"{backend}, shipped"))
        if not args.no_paper:
            singles.append(single_rows(
                pts, lambda p, b=backend: R.solve_release(p, ETA, backend=b, config=PAPER_RULE),
                f"{backend}, paper rule"))
        if prev is not None:
            singles.append(single_rows(
                pts, lambda p, b=backend: prev.solve_release(p, ETA, backend=b),
                f"{backend}, {args.previous}"))
    if singles:
        print("\n| single call | compile+first (s) | median (ms) | claimed feasible "
              "| feasible (checked) | iterations p50 | error p50 (mm) | worst pad distance (mm) "
              "| worst twist (deg) | worst tilt (deg) | worst spin (rad/s) |")
        print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
        for r in singles:
            print(f"| {r['case']} | {r['compile_s']:.1f} | {r['median_ms']:.2f} "
                  f"| {r['claimed']:.3f} | {r['feasible']:.3f} | {r['iterations']:.0f} "
                  f"| {r['error_mm']:.1f} | {r['distance_mm']:.3f} | {r['twist_deg']:.3f} "
                  f"| {r['tilt_deg']:.3f} | {r['spin']:.3f} |")
    batches = []
    conveyor = conveyor_points(args.n, 2)
    wide = conveyor_points(args.n, 3, x=(0.6, 1.2), y=(-0.6, 0.6), z=(0.25, 0.25))
    cases = {"conveyor": (conveyor, "conveyor, spin <= 0.1", R.ReleaseConfig()),
             "spin": (conveyor, "conveyor, spin <= 1.0", R.ReleaseConfig(max_release_spin=1.0)),
             "wide": (wide, "wide region", R.ReleaseConfig())}
    for method in args.method.split(",") if args.method else (None,):
        for case in args.cases.split(","):
            points, label, cfg = cases[case]
            row = batch_row(points, f"{label}, {method or 'default'}", cfg, method, args.chunk)
            batches.append(row)
    print("\n| batch (jax) | points | compile+first (s) | run (s) | solves/s | feasible "
          "| iterations p50 | error p50 (mm) |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for r in batches:
        print(f"| {r['case']} | {r['n']} | {r['compile_s']:.1f} | {r['run_s']:.2f} "
              f"| {r['n'] / r['run_s']:.1f} | {r['feasible']:.3f} | {r['iterations']:.0f} "
              f"| {r['error_mm']:.1f} |")


if __name__ == "__main__":
    main()
