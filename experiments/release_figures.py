"""Fig. 10-11 of the paper (Sec. 4.4): ten feasible release states of the dual arm.

For each landing point of ``configs/release_figures.yaml`` (default: ten points on the tray
surface of the conveyor, x 0.70-0.85 m, |y| <= 0.4 m, z 0.25 m) the release state of the
``object`` (group ``object``, ``jaxtoss.OBJECTS``: its box is the grasp's, its eta the flight's)
is solved with ``jaxtoss.planning.release.solve_release`` (Algorithm 1; the library's default
backend unless ``backend=jax`` or ``backend=clarabel``). The robot is the structured config
``robot`` (``jaxtoss.robot.RobotConfig``), the solver ``release`` (``ReleaseConfig``). Writes
into the Hydra run directory, with copies in ``docs/figures/``:

``release_fig10.png`` (Fig. 10)
    The release configurations: both arms' link polylines (forward kinematics of
    ``jaxtoss.robot``: base, the seven joint frames, flange, pad), the object's release
    position (green), release velocity (red arrow), its free flight under drag
    (``jaxtoss.flight.projectile.trajectory``, black) to the landing point (cyan) and the
    solver's ``landing_tol`` circle (magenta); in 3-D, from above and from the side.
``release_fig11.png`` (Fig. 11)
    Release joint positions (top) and velocities (bottom) of the left and right arm against
    their limits (``DualArm.q_min``/``q_max``, red dashed; ``+-dq_max``, black dashed).

Prints a table: landing point, feasible, status, landing error (exact free-flight model),
SQP iterations, release speed, the largest ``|dq_j| / dq_max_j`` and the solve time.

The plotting functions return the figure; their artists carry ``gid`` names (``arm<k>_<i>``,
``flight<k>``, ``tolerance<k>``, ``target<k>``, ``release<k>``, ``<field><k>_<i>``,
``limit_<field>_<i>``) so that tests compare what is drawn with the library.

Usage: ``python experiments/release_figures.py [backend=jax] [landing_points=[[...],...]]``.
"""

from __future__ import annotations

import inspect
import pathlib
import time

import hydra
import jax
import numpy as np
from _common import save_figure, toss_object, use_x64
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from jaxtoss import config as jaxtoss_config

FLIGHT_SAMPLES = 60
"""Points of each drawn flight."""

UNLANDED_FLIGHT = 1.0
"""Seconds of flight drawn for a release that never reaches the landing plane (s)."""

ARROW_SECONDS = 0.25
"""The release velocity is drawn as the displacement it makes in this time (s)."""

CIRCLE_POINTS = 64
"""Points of each drawn tolerance circle."""

FIGURE_DPI = 110


def flight_path(position, velocity, eta, landing_height, n=FLIGHT_SAMPLES):
    """(n, 3) object flight from the release to the landing plane (``UNLANDED_FLIGHT``
    seconds of it if it never lands)."""
    from jaxtoss.flight import projectile

    t_land = float(projectile.landing(position, velocity, eta, landing_height).time)
    times = np.linspace(0.0, t_land if np.isfinite(t_land) else UNLANDED_FLIGHT, n)
    return np.asarray(projectile.trajectory(position, velocity, eta, times).position)


def solve_points(points, eta, *, robot, config, box_size, backend=None):
    """Solve every landing point; returns (states as numpy ``ReleaseState``s, times (s),
    compile-and-first-call time (s)). ``backend`` None: ``solve_release``'s default."""
    from jaxtoss.planning import release

    kw = {} if backend is None else {"backend": backend}

    def solve(p):
        return jax.block_until_ready(release.solve_release(p, eta, robot=robot, config=config,
                                                           box_size=box_size, **kw))

    t0 = time.perf_counter()
    solve(points[0])
    first = time.perf_counter() - t0
    states, times = [], []
    for p in points:
        t0 = time.perf_counter()
        out = solve(p)
        times.append(time.perf_counter() - t0)
        states.append(jax.tree.map(np.asarray, out))
    return states, np.asarray(times), first


def rows_of(points, states, times, robot):
    """One dict per landing point: the quantities of the printed table."""
    from jaxtoss.planning import release

    dq_max = robot.dq_max
    return [{
        "landing_point": np.asarray(p, float),
        "feasible": bool(s.feasible),
        "status": release.ReleaseStatus(int(s.status)).name,
        "landing_error": float(s.landing_error),
        "iterations": int(s.iterations),
        "speed": float(np.linalg.norm(s.velocity)),
        "velocity_ratio": float(np.max(np.abs(s.dq) / dq_max)),
        "solve_s": float(t),
    } for p, s, t in zip(points, states, times, strict=True)]


def format_table(rows) -> str:
    """The printed Markdown table."""
    lines = [("| # | landing point (m) | feasible | status | landing error (mm) | iterations "
             "| speed (m/s) | max abs(dq)/dq_max | solve (ms) |"),
             "|---:|---|---|---|---:|---:|---:|---:|---:|"]
    for i, r in enumerate(rows):
        p = ", ".join(f"{v:.2f}" for v in r["landing_point"])
        lines.append(f"| {i} | ({p}) | {r['feasible']} | {r['status']} | "
                     f"{r['landing_error'] * 1e3:.1f} | {r['iterations']} | {r['speed']:.3f} | "
                     f"{r['velocity_ratio']:.3f} | {r['solve_s'] * 1e3:.1f} |")
    return "\n".join(lines)


def _circle(center, radius, n=CIRCLE_POINTS):
    a = np.linspace(0.0, 2.0 * np.pi, n)
    return np.stack([center[0] + radius * np.cos(a), center[1] + radius * np.sin(a),
                     np.full(n, center[2])], -1)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_configurations(robot, states, targets, eta, *, tolerance_radius):
    """Fig. 10: release configurations, release velocities and flights; 3-D, top, side.

    Args:
      robot: the ``DualArm``.
      states: the ``ReleaseState``s (numpy).
      targets: (N, 3) landing points.
      eta: the object's drag parameter (1/m).
      tolerance_radius: radius of the drawn circle about each target (m), the solver's
        ``landing_tol``.

    Returns:
      The figure (three axes: 3-D, top view x-y, side view x-z).
    """
    plt = _pyplot()

    fig = plt.figure(figsize=(16, 5.5))
    ax3 = fig.add_subplot(1, 3, 1, projection="3d")
    top = fig.add_subplot(1, 3, 2)
    side = fig.add_subplot(1, 3, 3)
    views = ((ax3, (0, 1, 2)), (top, (0, 1)), (side, (0, 2)))
    colors = plt.get_cmap("tab10")
    for k, (s, target) in enumerate(zip(states, targets, strict=True)):
        c = colors(k % 10)
        arms = [np.asarray(arm.link_points(s.q[7 * i:7 * i + 7]))
                for i, arm in enumerate(robot.arms)]
        fl = flight_path(s.position, s.velocity, eta, target[2])
        ring = _circle(target, tolerance_radius)
        arrow = ARROW_SECONDS * np.asarray(s.velocity)  # the displacement in ARROW_SECONDS
        style = "k-" if s.feasible else "k:"
        for ax, idx in views:
            for i, pts in enumerate(arms):
                ax.plot(*pts[:, idx].T, "-o", color=c, lw=1.2, ms=2, alpha=0.7,
                        gid=f"arm{k}_{i}")
            ax.plot(*fl[:, idx].T, style, lw=1, gid=f"flight{k}")
            ax.plot(*ring[:, idx].T, "m-", lw=0.8, gid=f"tolerance{k}")
            ax.plot(*np.asarray(target)[list(idx)], "o", color="c", ms=5, mec="k", mew=0.4,
                    gid=f"target{k}")
            ax.plot(*np.asarray(s.position)[list(idx)], "o", color="limegreen", ms=5,
                    mec="k", mew=0.4, gid=f"release{k}")
            if not s.feasible:
                ax.plot(*np.asarray(target)[list(idx)], "rx", ms=8)
        ax3.quiver(*s.position, *arrow, color="r", lw=1.2)
        for ax, idx in views[1:]:
            ax.annotate("", xy=np.asarray(s.position)[list(idx)] + arrow[list(idx)],
                        xytext=np.asarray(s.position)[list(idx)],
                        arrowprops={"arrowstyle": "->", "color": "r", "lw": 1.2})
    for ax, idx in views:
        bases = np.stack([np.asarray(a.base_position) for a in robot.arms])
        ax.plot(*bases[:, idx].T, "ks", ms=6)
    n_ok = sum(bool(s.feasible) for s in states)
    ax3.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)",
            title=f"{n_ok}/{len(states)} feasible release states (eta = {eta:.4f} 1/m)")
    ax3.set_box_aspect((1.0, 1.6, 1.0))
    top.set(xlabel="x (m)", ylabel="y (m)", title="top view")
    side.set(xlabel="x (m)", ylabel="z (m)", title="side view")
    for ax in (top, side):
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    fig.suptitle("Fig. 10: release configurations (links, green: release position, red: "
                 f"release velocity x {ARROW_SECONDS:g} s), flights (black) to the landing "
                 f"points (cyan), {tolerance_radius:g} m tolerance (magenta)", fontsize=10)
    fig.tight_layout()
    return fig


def plot_joint_states(robot, states):
    """Fig. 11: release joint positions (top) and velocities (bottom) against their limits.

    Returns:
      The figure (2 x 2 axes: rows q, dq; columns left, right arm).
    """
    plt = _pyplot()

    fig, axes = plt.subplots(2, 2, figsize=(12, 7.6), sharex=True)
    colors = plt.get_cmap("tab10")
    joints = np.arange(1, 8)
    n = len(states)
    offsets = (np.arange(n) - 0.5 * (n - 1)) * (0.6 / max(n, 1))
    for i, arm in enumerate(robot.arms):
        for row, (field, lo, hi, lim_style) in enumerate((
                ("q", np.asarray(arm.q_min), np.asarray(arm.q_max), "r--"),
                ("dq", -np.asarray(arm.dq_max), np.asarray(arm.dq_max), "k--"))):
            ax = axes[row, i]
            for j in range(7):
                for bound in (lo[j], hi[j]):
                    ax.plot([joints[j] - 0.4, joints[j] + 0.4], [bound, bound], lim_style, lw=1.2,
                            gid=f"limit_{field}_{i}")
            for k, s in enumerate(states):
                vals = np.asarray(getattr(s, field))[7 * i:7 * i + 7]
                ax.plot(joints + offsets[k], vals, "o" if s.feasible else "x",
                        color=colors(k % 10), ms=5, label=f"#{k}" if (row, i) == (0, 0) else None,
                        gid=f"{field}{k}_{i}")
            ax.axhline(0.0, color="0.7", lw=0.6)
            unit = "rad" if field == "q" else "rad/s"
            side = "left" if i == 0 else "right"
            ax.set(ylabel=f"{field} ({unit})", title=f"{side} arm ({arm.model}): joint "
                   f"{'positions' if field == 'q' else 'velocities'}")
            ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set(xlabel="joint", xticks=joints)
    fig.legend(*axes[0, 0].get_legend_handles_labels(), loc="lower center", ncol=10,
               fontsize=8, title="landing point (table row)", title_fontsize=8)
    fig.suptitle("Fig. 11: joint-space release states (o: feasible, x: not) and limits (red "
                 "dashed: position, black dashed: velocity)", fontsize=10)
    fig.tight_layout(rect=(0.0, 0.07, 1.0, 1.0))
    return fig


def run(cfg: DictConfig) -> dict:
    """Solve, print and plot the release states of ``cfg``; returns the table rows and paths."""
    use_x64(cfg.x64)
    from jaxtoss.planning import release
    from jaxtoss.robot import DualArm

    obj = toss_object(cfg.object)
    eta = float(obj.eta if cfg.eta is None else cfg.eta)
    robot = DualArm.from_config(cfg.robot)
    config = jaxtoss_config.build(release.ReleaseConfig, cfg.release, where="release")
    backend = cfg.backend or inspect.signature(release.solve_release).parameters["backend"].default
    points = np.asarray(OmegaConf.to_container(cfg.landing_points), float).reshape(-1, 3)
    states, times, first = solve_points(points, eta, robot=robot, backend=backend,
                                        config=config, box_size=obj.size)
    rows = rows_of(points, states, times, robot)
    print(f"{obj.name}, eta = {eta:.5f} 1/m, backend {backend}, compile + first call "
          f"{first:.1f} s, median solve {np.median(times) * 1e3:.1f} ms")
    print(format_table(rows))
    ok = [r for r in rows if r["feasible"]]
    print(f"feasible: {len(ok)}/{len(rows)}" + (
        f"; landing error of the feasible: max {max(r['landing_error'] for r in ok) * 1e3:.1f}"
        f" mm; at a joint velocity limit (>= 99%): "
        f"{sum(r['velocity_ratio'] >= 0.99 for r in ok)}" if ok else ""))
    out = pathlib.Path(HydraConfig.get().runtime.output_dir)
    docs = pathlib.Path(hydra.utils.to_absolute_path(cfg.docs_dir)) if cfg.docs_dir else None
    figs = ((plot_configurations(robot, states, points, eta,
                                 tolerance_radius=config.landing_tol), cfg.fig10),
            (plot_joint_states(robot, states), cfg.fig11))
    paths = [save_figure(fig, out / name, copy_to=docs, dpi=FIGURE_DPI) for fig, name in figs]
    for p in paths:
        print(f"figure {p}")
    return {"eta": eta, "rows": rows, "paths": paths, "compile_s": first, "backend": backend}


jaxtoss_config.register()  # the settings classes as structured configs (release, robot, ...)


@hydra.main(config_path="pkg://jaxtoss.configs", config_name="release_figures",
            version_base="1.3")
def main(cfg: DictConfig) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
