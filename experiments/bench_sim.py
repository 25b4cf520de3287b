"""Benchmark: physics episodes, MuJoCo C on the host's CPUs and MJX (issue 13, goal 6).

Rows, in one process, of the short physics scenario (tray from y = ``--tray-y``, ``--duration``
s; the paper's 0.26 m / 1.9 kg box at 0.30 m/s):

* MuJoCo C (``simulate(backend="mujoco")``): episodes per minute and physics steps per second
  for each thread count of ``--threads`` (threads over episodes); the first episode (the
  agent's compilation) is not timed;
* MJX (``simulate(backend="mjx")``): for each batch size of ``--mjx-batch``, compile + first
  batch, then a second batch timed: env-steps per second (the physics steps of every episode
  up to its own end, ``Episodes.sim_time``, over the wall time) and episodes per minute;
  ``vmap`` on a GPU, ``lax.map`` on a CPU (``--method``).

Goals (issue 13): >= 1e4 full episodes in <= 10 min on one GPU, MJX >= 20x the host's MuJoCo C.

    python experiments/bench_sim.py                                        # this CPU
    python experiments/bench_sim.py --mjx-batch 1000,10000 --threads 1,16  # a GPU host
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
from _common import device_name

from jaxtoss import sim
from jaxtoss.sim import physics as PH
from jaxtoss.sim import scene as SC


def _ints(text):
    return [int(v) for v in text.split(",") if v]


def row(name, value):
    print(f"| {name} | {value} |", flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--mujoco-episodes", type=int, default=4, help="timed MuJoCo C episodes")
    ap.add_argument("--threads", default="1", help="comma-separated MuJoCo C thread counts")
    ap.add_argument("--mjx-batch", default="2", help="comma-separated MJX batch sizes (0: none)")
    ap.add_argument("--method", default=None, help="MJX batch method: map or vmap")
    ap.add_argument("--tray-y", type=float, default=1.2, help="tray start along the belt (m)")
    ap.add_argument("--duration", type=float, default=6.0, help="episode length limit (s)")
    args = ap.parse_args()
    scenario = sim.Scenario(tray_start=(0.75, args.tray_y, 0.25), duration=args.duration)
    cfg = sim.KinematicConfig()
    physics = PH.PhysicsConfig()
    models = sim.prepare_models(scenario, cfg)
    h = float(SC.physics_model(scenario).opt.timestep)  # the scene's physics step
    print(f"device: {device_name()}, {os.cpu_count()} CPUs, jax {jax.__version__}, "
          f"{jnp.zeros(()).dtype}, tray from y = {args.tray_y} m, limit {args.duration} s")
    print("| case | value |")
    print("|---|---:|")

    def run(backend, n, key, **kw):
        t0 = time.perf_counter()
        ep = sim.simulate(scenario, backend=backend, n_episodes=n, key=jax.random.key(key),
                          models=models, config=cfg, physics=physics, **kw)
        jax.block_until_ready(ep.status)
        return ep, time.perf_counter() - t0

    if args.mujoco_episodes > 0:
        _, first = run("mujoco", 1, 100)
        row("MuJoCo C, first episode (agent compile)", f"{first:.1f} s")
        for threads in _ints(args.threads):
            ep, s = run("mujoco", args.mujoco_episodes, 1, threads=threads)
            steps = float(np.sum(ep.sim_time)) / h
            ok = float(np.mean(np.asarray(ep.rests_in_tray)))
            row(f"MuJoCo C, {threads} thread(s), {args.mujoco_episodes} episodes",
                f"{s / args.mujoco_episodes:.2f} s each = **{args.mujoco_episodes / s * 60:.1f} "
                f"per minute**, {steps / s:,.0f} steps/s (rest in tray {ok:.2f})")
    for batch in _ints(args.mjx_batch):
        if batch <= 0:
            continue
        kw = {"method": args.method, "batch_size": batch}
        _, first = run("mjx", batch, 0, **kw)
        row(f"MJX, compile + first batch of {batch}", f"{first:.1f} s")
        ep, s = run("mjx", batch, 1, **kw)
        steps = float(np.sum(ep.sim_time)) / h
        ok = float(np.mean(np.asarray(ep.rests_in_tray)))
        div = int(np.sum(np.asarray(ep.status) == sim.EpisodeStatus.SIM_DIVERGED))
        row(f"MJX, batch of {batch}", f"{s:.1f} s: **{steps / s:,.0f} env-steps/s**, "
            f"**{batch / s * 60:,.0f} episodes per minute** (rest in tray {ok:.2f}, "
            f"diverged {div})")


if __name__ == "__main__":
    main()
