"""Benchmark: forward kinematics + Jacobians of both arms (tool frames, world frame).

Compares, at the same batch sizes,
  * jaxtoss (``jax.jit``; batched with ``jax.vmap``), float32, on the default JAX device;
  * pytorch-kinematics 0.10 (``SerialChain.jacobian(..., ret_eef_pose=True)`` on the URDFs,
    float32, batched tensors, CPU) - skipped when torch / pytorch_kinematics are missing;
  * MuJoCo C (``mj_kinematics`` + ``mj_comPos`` + ``mj_jac`` for both tool sites of the scene,
    float64) in a Python loop, one thread - skipped when mujoco is missing.

Reports compile time apart from run time (``_common.timed``: the first call, then the median
of the repeats, each waited for). Usage:

    python experiments/bench_kinematics.py                    # CPU
    python experiments/bench_kinematics.py --sizes 1e3 1e4 1e5 1e6 1e7   # e.g. on a GPU

The jaxtoss columns need only jax and jaxtoss (mujoco is imported only for its column, and the
dual arm is built from the built-in parameters when mujoco is absent).
"""

from __future__ import annotations

import argparse
import platform

import jax
import jax.numpy as jnp
import numpy as np
from _common import device_name, timed

LARGE_BATCH = 10**5
"""Batches above this size get fewer timed repeats (each takes long)."""

SMALL_TORCH_BATCH = 10**4
"""pytorch-kinematics batches above this size are timed once."""

Q_RANGE = 1.0
"""Joint angles are drawn uniformly in [-Q_RANGE, Q_RANGE] rad."""


def robot_and_limits():
    from jaxtoss.robot import DEFAULT_BASE_POSITIONS, DEFAULT_LEFT, DEFAULT_RIGHT, DualArm, make_arm

    try:
        robot = DualArm.default()
    except ImportError:  # no mujoco: the same arms from the built-in tables
        robot = DualArm(tuple(make_arm(m, base_position=b) for m, b in zip(
            (DEFAULT_LEFT, DEFAULT_RIGHT), DEFAULT_BASE_POSITIONS, strict=True)))
    return robot


def jax_columns(robot, sizes, latency_calls):
    from jaxtoss.robot import dual_tool_kinematics

    def packed(q):
        k = dual_tool_kinematics(robot, q)
        return jnp.concatenate(
            [k.rotation.reshape(2, 9), k.position, k.jacobian.reshape(2, 42)], axis=1
        )

    rng = np.random.default_rng(0)
    q1 = jax.device_put(jnp.asarray(rng.uniform(-Q_RANGE, Q_RANGE, 14), jnp.float32))
    out = {}
    for name, fn in (("structured", lambda q: dual_tool_kinematics(robot, q)), ("packed", packed)):
        out[f"compile_{name}"], out[f"latency_{name}"] = timed(jax.jit(fn), q1,
                                                               repeats=latency_calls)
    batched = jax.jit(jax.vmap(packed))
    out["batched"] = {}
    for n in sizes:
        try:
            q = jax.device_put(jnp.asarray(rng.uniform(-Q_RANGE, Q_RANGE, (n, 14)), jnp.float32))
            compile_s, run = timed(batched, q, repeats=5 if n <= LARGE_BATCH else 3)
            out["batched"][n] = (n / run, compile_s)
        except (RuntimeError, MemoryError) as err:  # out of memory on a small device
            print(f"jaxtoss batch {n}: skipped ({type(err).__name__})")
    return out


def pk_columns(sizes, latency_calls, max_size):
    try:
        import pytorch_kinematics as pk
        import torch
    except ImportError:
        return None
    from jaxtoss.resources import asset_path

    torch.set_num_threads(max(1, torch.get_num_threads()))
    chains = [
        pk.build_serial_chain_from_urdf(asset_path(f"{m}.urdf").read_text(), "tool")
        for m in ("iiwa7", "iiwa14")
    ]
    rng = np.random.default_rng(0)

    def run(th):
        return [c.jacobian(th[:, 7 * i : 7 * i + 7], ret_eef_pose=True)
                for i, c in enumerate(chains)]

    out = {}
    th1 = torch.tensor(rng.uniform(-Q_RANGE, Q_RANGE, (1, 14)), dtype=torch.float32)
    with torch.no_grad():
        _, out["latency"] = timed(run, th1, repeats=max(50, latency_calls // 20))
        out["batched"] = {}
        for n in sizes:
            if n > max_size:
                continue
            th = torch.tensor(rng.uniform(-Q_RANGE, Q_RANGE, (n, 14)), dtype=torch.float32)
            _, t = timed(run, th, repeats=3 if n <= SMALL_TORCH_BATCH else 1)
            out["batched"][n] = n / t
    return out


def mujoco_columns(sizes, latency_calls, max_size):
    try:
        import mujoco
    except ImportError:
        return None
    from jaxtoss.resources import asset_path

    m = mujoco.MjModel.from_xml_path(str(asset_path("dual_arm_scene.xml")))
    d = mujoco.MjData(m)
    sites = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"{s}/tool") for s in ("left", "right")]
    bodies = [int(m.site_bodyid[s]) for s in sites]
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    d.qpos[:] = m.qpos0

    def one(q):
        d.qpos[:14] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        for s, b in zip(sites, bodies):
            mujoco.mj_jac(m, d, jacp, jacr, d.site_xpos[s], b)

    def loop(qs):
        for q in qs:
            one(q)

    rng = np.random.default_rng(0)
    q1 = rng.uniform(-Q_RANGE, Q_RANGE, 14)
    out = {"latency": timed(one, q1, repeats=latency_calls)[1], "batched": {}}
    for n in sizes:
        if n > max_size:
            continue
        qs = rng.uniform(-Q_RANGE, Q_RANGE, (n, 14))
        out["batched"][n] = n / timed(loop, qs, repeats=1)[1]
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="+", type=float, default=[1e3, 1e4, 1e5, 1e6])
    parser.add_argument("--latency-calls", type=int, default=20000)
    parser.add_argument("--mujoco-max", type=float, default=1e6, help="largest MuJoCo batch")
    parser.add_argument("--pk-max", type=float, default=1e5,
                        help="largest pytorch-kinematics batch (it is slow: docs/robot.md)")
    parser.add_argument("--skip", nargs="*", default=[], choices=["torch", "mujoco"])
    args = parser.parse_args()
    sizes = [int(s) for s in args.sizes]

    robot = robot_and_limits()
    print(f"jax {jax.__version__}, device {device_name()}, "
          f"{platform.processor() or platform.machine()}")
    jx = jax_columns(robot, sizes, args.latency_calls)
    tk = None if "torch" in args.skip else pk_columns(sizes, args.latency_calls, args.pk_max)
    mj = (None if "mujoco" in args.skip
          else mujoco_columns(sizes, args.latency_calls, args.mujoco_max))

    us = 1e6
    print("\nSingle call (batch 1), median latency in microseconds")
    print("| jaxtoss jit (ToolKinematics) | jaxtoss jit (one packed array) | "
          "pytorch-kinematics | MuJoCo C |")
    print("|---|---|---|---|")
    print(f"| {jx['latency_structured'] * us:.1f} | {jx['latency_packed'] * us:.1f} | "
          + (f"{tk['latency'] * us:.1f}" if tk else "n/a") + " | "
          + (f"{mj['latency'] * us:.1f}" if mj else "n/a") + " |")
    print(f"compile: {jx['compile_structured']:.2f} s (structured), "
          f"{jx['compile_packed']:.2f} s (packed)")

    print("\nBatched throughput, evaluations of both arms per second")
    print("| batch | jaxtoss jit(vmap) | compile (s) | pytorch-kinematics | MuJoCo C loop | "
          "jaxtoss / pk | jaxtoss / MuJoCo |")
    print("|---|---|---|---|---|---|---|")
    for n in sizes:
        if n not in jx["batched"]:
            continue
        rate, comp = jx["batched"][n]
        pk_rate = tk["batched"].get(n) if tk else None
        mj_rate = mj["batched"].get(n) if mj else None
        print(f"| {n:.0e} | {rate:.3g} | {comp:.2f} | "
              + (f"{pk_rate:.3g}" if pk_rate else "n/a") + " | "
              + (f"{mj_rate:.3g}" if mj_rate else "n/a") + " | "
              + (f"{rate / pk_rate:.1f}x" if pk_rate else "n/a") + " | "
              + (f"{rate / mj_rate:.1f}x" if mj_rate else "n/a") + " |")


if __name__ == "__main__":
    main()
