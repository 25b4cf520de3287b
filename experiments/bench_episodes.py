"""Benchmark: the controller tick and closed-loop kinematic episodes.

Rows, in one process:

* ``controller_step``: one jitted tick from Python (the paper's budget 5 ms; goal <= 200 us on
  a CPU), in standby (no IK) and while tossing (the IK QP with the grasp), median of
  ``--repeats`` calls; then the same ticks through ``jaxtoss.motion.ControllerTick`` (packed
  state and command: the call a robot's loop makes);
* ``plan_kernel + motion_plan``: one re-plan as the episode makes it at 10 Hz (jitted);
* the target estimator per 120 Hz frame (``filter_track`` over 600 frames, jitted), with the
  measured noise (``adapt_noise``, the default) and without;
* episodes of ``Scenario()`` (the paper's constant 0.30 m/s trial) through ``simulate``:
  compile + first batch, then ``--episodes`` per batch, as episodes per minute, per method
  (``map`` on a CPU, ``vmap`` on a GPU by default); goal >= 1,000 per minute on a CPU and
  >= 1e5 per minute on one GPU. On a CPU the batch runs on one JAX device per core
  (``jaxtoss.parallel.use_cpu_cores``; ``--cpu-devices 1``: one device, one core), and
  ``--replan-tolerance`` sets ``KinematicConfig.replan_tolerance`` (m); ``--replan-slots 0,512``
  runs the vmapped batch once per ``KinematicConfig.replan_slots`` value.

    python experiments/bench_episodes.py                              # CPU
    python experiments/bench_episodes.py --episodes 20000 --methods vmap   # GPU
    python experiments/bench_episodes.py --episodes 0                      # the rows only
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np
from _common import device_name

from jaxtoss import parallel, sim
from jaxtoss.motion import controller as C
from jaxtoss.motion import estimation as E
from jaxtoss.motion.tick import ControllerTick
from jaxtoss.planning import planner as P


def median_us(fn, *args, repeats):
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e6


def tick_rows(models, cfg, repeats):
    """Median times of one jitted tick in standby and in the toss stroke (us)."""
    robot, setup = models.robot, models.setup
    p, v = jnp.asarray([0.75, 0.6, 0.25]), jnp.asarray([0.0, -0.3, 0.0])
    plan = jax.jit(P.plan_kernel, static_argnames="cfg")(
        robot, models.tmap, models.workspace, p, v, models.eta, models.q_grasp,
        models.box_size, models.r_des, cfg=cfg.planner)
    mplan = jax.jit(C.motion_plan, static_argnames="cfg")(robot, plan, setup,
                                                          cfg=cfg.controller)
    est = E.TargetEstimate(p, v, jnp.asarray(0.3), jnp.eye(6) * 1e-6, jnp.int32(0))
    step = jax.jit(C.controller_step, static_argnames="cfg")
    rows = []
    state = C.init_controller(mplan, setup.q_standby)
    rows.append(("controller_step, standby", median_us(
        step, state, setup.q_standby, jnp.zeros(14), est, mplan, jnp.asarray(0.0), robot, setup,
        cfg.controller, repeats=repeats)))
    k = int(mplan.stroke.length) // 2
    q = mplan.stroke.q[k]
    toss = state._replace(phase=jnp.int32(C.Phase.TOSS), grasped=jnp.asarray(True),
                          stroke_index=jnp.int32(k - 1), plan=mplan,
                          dq_prev=mplan.stroke.dq[k - 1])
    rows.append(("controller_step, toss stroke (IK QP)", median_us(
        step, toss, q, jnp.zeros(14), est, mplan, jnp.asarray(0.0), robot, setup,
        cfg.controller, repeats=repeats)))
    # The same ticks through ControllerTick: packed state and command, numpy q and dq in, the
    # command read back on the host (a robot loop's whole call). The toss state is packed
    # again for each call (the call donates it), outside the timed part.
    tick = ControllerTick(robot, setup, cfg.controller)
    tick.init(mplan, setup.q_standby)
    zeros = np.zeros(14, np.float32)
    for name, st, qq in (("standby", state, setup.q_standby), ("toss stroke (IK QP)", toss, q)):
        qq = np.asarray(qq)
        times = []
        for i in range(repeats + 1):
            buf = jax.block_until_ready(tick.pack(st))
            t0 = time.perf_counter()
            _, out = tick(buf, qq, zeros, est, mplan, 0.0)
            ControllerTick.command(out)
            if i:
                times.append(time.perf_counter() - t0)
        rows.append((f"ControllerTick (packed), {name}, command on the host",
                     statistics.median(times) * 1e6))

    def replan(p):
        new = P.plan_kernel(robot, models.tmap, models.workspace, p, v, models.eta,
                            plan.release.q, models.box_size, models.r_des, cfg.planner)
        return C.motion_plan(robot, new, setup, cfg.controller)

    rows.append(("re-plan (plan_kernel + motion_plan, warm)", median_us(
        jax.jit(replan), p + jnp.asarray([0.0, -0.03, 0.0]), repeats=max(repeats // 10, 5))))

    n = 600  # 5 s of motion capture
    times = jnp.arange(n, dtype=jnp.float32) / 120.0
    track = p + times[:, None] * v + 1e-3 * jax.random.normal(jax.random.key(0), (n, 3))
    for adapt in (True, False):
        ecfg = dataclasses.replace(cfg.estimator, adapt_noise=adapt)
        run = jax.jit(lambda t, z, ecfg=ecfg: E.filter_track(t, z, ecfg).position)
        rows.append((f"estimator per frame (filter_track of {n}), adapt_noise={adapt}",
                     median_us(run, times, track, repeats=max(repeats // 10, 5)) / n))
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=64, help="episodes per timed batch")
    ap.add_argument("--methods", default=None, help="comma-separated of map,vmap")
    ap.add_argument("--repeats", type=int, default=200, help="timed calls per tick row")
    ap.add_argument("--no-ticks", action="store_true", help="skip the tick rows")
    ap.add_argument("--cpu-devices", default="auto",
                    help="JAX CPU devices: 'auto' (one per core) or a count")
    ap.add_argument("--replan-tolerance", type=float, default=0.0,
                    help="KinematicConfig.replan_tolerance (m)")
    ap.add_argument("--replan-slots", default="0",
                    help="KinematicConfig.replan_slots under vmap (0: the whole batch); "
                         "comma-separated: one row each")
    args = ap.parse_args()
    cores = parallel.use_cpu_cores(args.cpu_devices if args.cpu_devices == "auto"
                                   else int(args.cpu_devices))
    methods = (args.methods or ("vmap" if jax.default_backend() == "gpu" else "map")).split(",")
    scenario = sim.Scenario()
    cfg = sim.KinematicConfig(replan_tolerance=args.replan_tolerance)
    models = sim.prepare_models(scenario, cfg)
    print(f"device: {device_name()}, jax {jax.__version__}, "
          f"{jnp.zeros(()).dtype}, scenario duration {scenario.duration} s, "
          f"{len(jax.local_devices())} device(s) ({cores} CPU), replan_tolerance "
          f"{cfg.replan_tolerance} m")
    print("| case | value |")
    print("|---|---:|")
    if not args.no_ticks:
        for name, us in tick_rows(models, cfg, args.repeats):
            print(f"| {name} | {us:.3g} us |", flush=True)
    slot_list = [int(v) for v in args.replan_slots.split(",")]
    runs = [(m, k) for m in methods for k in (slot_list if m == "vmap" else [0])]
    for method, slots in runs if args.episodes > 0 else ():
        run_cfg = dataclasses.replace(cfg, replan_slots=slots)
        name = method + (f", replan_slots {slots}" if slots else "")
        t0 = time.perf_counter()
        ep = sim.simulate(scenario, n_episodes=args.episodes, key=jax.random.key(0),
                          models=models, method=method, config=run_cfg)
        jax.block_until_ready(ep.status)
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        ep = sim.simulate(scenario, n_episodes=args.episodes, key=jax.random.key(1),
                          models=models, method=method, config=run_cfg)
        jax.block_until_ready(ep.status)
        seconds = time.perf_counter() - t0
        ok = float(np.mean(np.asarray(ep.status) == 0))
        replans = float(np.mean(np.asarray(ep.replans)))
        err = float(np.mean(np.linalg.norm(np.asarray(ep.landing_error), axis=-1)[
            np.asarray(ep.status) == 0])) if ok else float("nan")
        print(f"| episodes, {name}, compile + first batch of {args.episodes} | {first:.1f} s |")
        print(f"| episodes, {name}, batch of {args.episodes} | {seconds:.2f} s = "
              f"**{args.episodes / seconds * 60:.0f} per minute** (OK {ok:.2f}, mean error "
              f"{err * 1e3:.2f} mm, {replans:.2f} re-plans an episode) |", flush=True)


if __name__ == "__main__":
    main()
