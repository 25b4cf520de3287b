"""Benchmark: the toss planner as a library call (``plan_toss``, ``replan``, ``plan_kernel``).

Rows, in one process:

* ``plan_toss``: compile + first call, then the median over ``--targets`` new targets (the tray
  anywhere along the belt, 0.1-0.45 m/s): no recompilation, goal <= 20 ms on a CPU;
* ``replan`` at 10 Hz: a tray moving at 0.3 m/s re-planned every 0.1 s from the previous plan
  (release solve seeded with the planned release configuration), goal <= 5 ms on a CPU;
* the same chain as the eager calls the main job made before the planner existed
  (``select_intercept``, ``solve_release``, ``landing``, ``linear_ds_motion``,
  ``state_to_go``; one candidate, one pass): the baseline;
* ``plan_toss_batch`` over ``--batch`` targets in one call (``lax.map`` of ``plan_kernel`` on a
  CPU, ``vmap`` on a GPU): compile, run, plans/s and the statuses.

    python experiments/bench_planner.py                  # CPU
    python experiments/bench_planner.py --batch 100000 --methods vmap   # GPU

On a CPU, single calls are faster with one thread per XLA op:
``XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"``.
"""

from __future__ import annotations

import argparse
import collections
import os
import time

import jax
import numpy as np
from _common import device_name

from jaxtoss.flight import projectile
from jaxtoss.flight.objects import TossObject
from jaxtoss.planning import interception, release
from jaxtoss.planning import planner as P
from jaxtoss.planning.workspace import TossableWorkspace
from jaxtoss.robot import DualArm
from jaxtoss.status import status_name

BOX = TossObject.paper_box()
SPEEDS = (0.1, 0.45)  # m/s, the paper's belt speeds
BELT_Y = (1.2, 2.6)  # m, where the tray may be seen first
RATE = 10.0  # Hz, the paper's re-planning rate


def targets(n, seed):
    rng = np.random.default_rng(seed)
    p = np.stack([rng.uniform(0.65, 0.85, n), rng.uniform(*BELT_Y, n), np.full(n, 0.25)], -1)
    v = np.zeros((n, 3))
    v[:, 1] = -rng.uniform(*SPEEDS, n)
    return p, v


def median_ms(fn, args):
    times = []
    out = None
    for a in args:
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*a))
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times)), out


def baseline(p, v, robot, workspace):
    """The eager chain of the former main job (one candidate, one pass)."""
    icpt = interception.select_intercept(workspace, p + [0, 0, BOX.half_height], v)
    target = np.asarray(icpt.position)
    s = release.solve_release(target, BOX.eta, robot=robot, backend="jax")
    land = projectile.landing(s.position, s.velocity, BOX.eta, target[2])
    motion = interception.linear_ds_motion(np.array(P.PlannerConfig().pick_position),
                                           s.position)
    return interception.state_to_go(icpt, land.time, robot_path_length=motion.path_length,
                                    robot_average_speed=motion.average_speed,
                                    target_average_speed=float(np.linalg.norm(v)))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--targets", type=int, default=20, help="new targets for plan_toss")
    ap.add_argument("--replans", type=int, default=20, help="replans at 10 Hz")
    ap.add_argument("--batch", type=int, default=1000, help="targets of the batched call")
    ap.add_argument("--methods", default="map", help="plan_toss_batch methods: map,vmap")
    args = ap.parse_args()
    print(f"device: {device_name()}, jax {jax.__version__}, "
          f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}")
    robot, workspace = DualArm.default(), TossableWorkspace.default()
    rows = []

    p, v = targets(args.targets + 1, 0)
    t0 = time.perf_counter()
    first = jax.block_until_ready(P.plan_toss(p[0], v[0]))
    compile_s = time.perf_counter() - t0
    before = P._plan_jit._cache_size()
    ms, _ = median_ms(P.plan_toss, list(zip(p[1:], v[1:])))
    assert P._plan_jit._cache_size() == before, "plan_toss recompiled for a new target"
    rows.append(("plan_toss (new targets)", compile_s, ms, "<= 20"))

    belt = np.array([0.0, -0.3, 0.0])
    track = [np.array([0.75, 2.0, 0.25]) + belt * k / RATE for k in range(args.replans + 1)]
    plan = P.plan_toss(track[0], belt)
    times, iters, statuses = [], [], []
    for pos in track[1:]:
        t0 = time.perf_counter()
        plan = jax.block_until_ready(P.replan(plan, pos, belt))
        times.append(time.perf_counter() - t0)
        iters.append(int(plan.release.iterations))
        statuses.append(status_name(plan.status))
    rows.append(("replan at 10 Hz (warm)", float("nan"), 1e3 * float(np.median(times)), "<= 5"))

    t0 = time.perf_counter()
    jax.block_until_ready(baseline(p[0], v[0], robot, workspace))
    base_compile = time.perf_counter() - t0
    base_ms, _ = median_ms(lambda a, b: baseline(a, b, robot, workspace),
                           list(zip(p[1:], v[1:])))
    rows.append(("eager chain of the former main job", base_compile, base_ms, ""))

    print("\n| call | compile+first (s) | median (ms) | goal (ms) |")
    print("|---|---:|---:|---:|")
    for name, c, m, goal in rows:
        print(f"| {name} | {c:.1f} | {m:.2f} | {goal} |")
    print(f"\nplan_toss / former chain: {rows[0][2] / base_ms:.2f}x the time "
          f"(the planner also tries further candidates when one fails)")
    print(f"replan: release iterations median {np.median(iters):.0f} (max {max(iters)}), "
          f"statuses {dict(collections.Counter(statuses))}; first plan "
          f"{status_name(first.status)}")

    if args.batch:
        pb, vb = targets(args.batch, 1)
        print(f"\n| batch ({args.batch} targets, one call) | compile+first (s) | run (s) "
              "| plans/s | statuses |\n|---|---:|---:|---:|---|")
        for method in args.methods.split(","):
            t0 = time.perf_counter()
            jax.block_until_ready(P.plan_toss_batch(pb, vb, method=method))
            c = time.perf_counter() - t0
            t0 = time.perf_counter()
            out = jax.block_until_ready(P.plan_toss_batch(pb, vb, method=method))
            run = time.perf_counter() - t0
            counts = collections.Counter(status_name(s) for s in np.asarray(out.status))
            print(f"| plan_toss_batch, {method} | {c:.1f} | {run:.2f} | {args.batch / run:.0f} "
                  f"| {dict(sorted(counts.items()))} |")

if __name__ == "__main__":
    main()
