"""Main job: ``python -m jaxtoss`` (Hydra app, configs in ``configs/toss.yaml``).

Plans a toss onto the moving target, the whole of problems P1 and P2 of the paper:

1. the intercept: the point of the target's predicted path with the highest tossable
   likelihood (Sec. 5, ``jaxtoss.interception.select_intercept`` on the shipped
   ``TossableWorkspace``);
2. the feasible release state there (Algorithm 1, ``jaxtoss.release.solve_release``): joint
   positions and velocities of both arms, the object's release position and velocity, its
   landing error under the exact free-flight model; compared with the unconstrained
   minimum-speed toss from the same release point (``jaxtoss.shooting``);
3. the robot's path from the pick position to the release (linear DS estimate, Sec. 6.2) and
   the flight time, hence the target's state-to-go: where the tray is when the robot must start
   (Eq. 33-37).

If the release at the best intercept is infeasible (the workspace model is a likelihood, not a
guarantee), the next most likely tossable points of the path are tried (``max_attempts``); if
the robot would start too late, the intercept is searched again no earlier than the robot can
make it. Prints the plan and draws it in 3-D (``plan.png`` in the Hydra run directory).
Override anything the Hydra way, e.g. ``python -m jaxtoss target.velocity=[0,-0.45,0]``.
"""

from __future__ import annotations

import pathlib
import time

import hydra
import numpy as np
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf


def _eta(cfg: DictConfig) -> float:
    from jaxtoss import projectile

    if cfg.eta is not None:
        return float(cfg.eta)
    obj = cfg.object
    return float(projectile.eta_of(obj.mass, obj.drag_coefficient, obj.size**2, obj.air_density))


def _candidates(workspace, position, velocity, t_min, horizon, n):
    """Up to ``n`` tossable times of the path in [t_min, horizon], most likely first."""
    from jaxtoss import interception

    times = np.linspace(t_min, horizon, 401)
    pts = np.asarray(interception.predict_target(position, velocity, times))
    like = np.asarray(workspace.likelihood(pts))
    order = [i for i in np.argsort(-like) if like[i] >= float(workspace.threshold)]
    picked: list[int] = []
    for i in order:  # spread the attempts: at least 0.25 s apart
        if all(abs(times[i] - times[j]) >= 0.25 for j in picked):
            picked.append(i)
        if len(picked) == n:
            break
    return [(float(times[i]), pts[i], float(like[i])) for i in picked]


def plan_toss(cfg: DictConfig) -> dict:
    """Plan the toss of ``cfg``; returns everything printed (also used by the tests)."""
    import jax

    if cfg.x64:
        jax.config.update("jax_enable_x64", True)
    from jaxtoss import interception, projectile, release, shooting
    from jaxtoss.robot import DualArm
    from jaxtoss.workspace import TossableWorkspace

    eta = _eta(cfg)
    robot = DualArm.from_config(cfg.robot)
    workspace = (TossableWorkspace.default() if cfg.workspace is None
                 else TossableWorkspace.load(hydra.utils.to_absolute_path(cfg.workspace)))
    config = release.ReleaseConfig(**OmegaConf.to_container(cfg.release, resolve=True))
    select = OmegaConf.to_container(cfg.interception.select, resolve=True)
    ds = OmegaConf.to_container(cfg.interception.ds, resolve=True)
    p_t = np.asarray(cfg.target.position, float)
    v_t = np.asarray(cfg.target.velocity, float)
    pick = np.asarray(cfg.pick_position, float)
    out = {"eta": eta, "workspace": workspace, "target_position": p_t, "target_velocity": v_t,
           "pick_position": pick, "attempts": []}

    def solve_at(point):
        def once():
            return jax.block_until_ready(release.solve_release(
                point, eta, robot=robot, backend=cfg.backend, config=config))

        t0 = time.perf_counter()
        once()  # compiles on the first call
        t1 = time.perf_counter()
        state = once()
        out.setdefault("compile_s", t1 - t0)
        return jax.tree.map(np.asarray, state), time.perf_counter() - t1

    min_time = float(select.get("min_time", 0.0))
    for _ in range(2):  # a second pass only if the robot would start too late
        select["min_time"] = min_time
        icpt = jax.tree.map(np.asarray, interception.select_intercept(workspace, p_t, v_t,
                                                                     **select))
        out["intercept"] = icpt
        status = interception.InterceptStatus(int(icpt.status))
        if not bool(icpt.tossable):
            out["status"] = f"no intercept: {status.name}"
            return out
        best = (float(icpt.time), icpt.position, float(icpt.likelihood))

        def tries(best=best):
            """The best intercept, then (only if needed) the next most likely points."""
            yield best
            others = _candidates(workspace, p_t, v_t, min_time, float(select["horizon"]),
                                 int(cfg.max_attempts))
            yield from [c for c in others if abs(c[0] - best[0]) >= 0.25][
                :int(cfg.max_attempts) - 1]

        state = None
        for t_i, x_i, like in tries():
            s, solve_s = solve_at(x_i)
            out["attempts"].append({"time": t_i, "position": np.asarray(x_i),
                                    "likelihood": like, "feasible": bool(s.feasible),
                                    "status": release.ReleaseStatus(int(s.status)).name})
            if bool(s.feasible):
                state, out["solve_s"] = s, solve_s
                icpt = icpt._replace(position=np.asarray(x_i, icpt.position.dtype),
                                     time=np.asarray(t_i, icpt.time.dtype),
                                     likelihood=np.asarray(like, icpt.likelihood.dtype),
                                     distance=np.asarray(np.linalg.norm(v_t) * t_i,
                                                         icpt.distance.dtype))
                break
        out["intercept"] = icpt
        if state is None:
            out["status"] = "no feasible release state at the tossable points tried"
            out["release"] = s
            return out
        out["release"] = state
        land = projectile.landing(state.position, state.velocity, eta, icpt.position[2])
        flight_time = float(land.time)
        motion = jax.tree.map(np.asarray, interception.linear_ds_motion(pick, state.position,
                                                                        **ds))
        go = jax.tree.map(np.asarray, interception.state_to_go(
            icpt, flight_time, robot_path_length=motion.path_length,
            robot_average_speed=motion.average_speed,
            target_average_speed=float(np.linalg.norm(v_t))))
        out.update(flight_time=flight_time, motion=motion, state_to_go=go)
        if interception.InterceptStatus(int(go.status)) != interception.InterceptStatus.TOO_LATE:
            break
        min_time = float(go.interception_duration)  # the earliest the robot can make it
    go_status = interception.InterceptStatus(int(out["state_to_go"].status))
    out["status"] = "planned" if go_status == interception.InterceptStatus.OK else (
        f"state-to-go: {go_status.name}")
    # The unconstrained minimum-speed toss from the same release point (what the robot's
    # joint limits cost in speed).
    rel = np.asarray(out["intercept"].position) - state.position
    out["min_speed"] = float(shooting.min_speed_release(rel, eta).speed)
    return out


def _vec(v, digits=3) -> str:
    return "[" + ", ".join(f"{x:.{digits}f}" for x in np.asarray(v, float).ravel()) + "]"


def report(out: dict) -> str:
    """The plan as text."""
    from jaxtoss import interception, release

    lines = [f"target              at {_vec(out['target_position'])} m moving "
             f"{_vec(out['target_velocity'])} m/s; eta {out['eta']:.5f} 1/m "
             f"(workspace trained for {float(out['workspace'].eta):.5f})"]
    icpt = out.get("intercept")
    if icpt is not None:
        lines.append(f"intercept           {_vec(icpt.position)} m in {float(icpt.time):.3f} s, "
                     f"likelihood {float(icpt.likelihood):.3f} "
                     f"({interception.InterceptStatus(int(icpt.status)).name}, "
                     f"tossable {bool(icpt.tossable)})")
    for a in out["attempts"]:
        lines.append(f"  release tried at  {_vec(a['position'])} (t = {a['time']:.2f} s, "
                     f"likelihood {a['likelihood']:.3f}): {a['status']}")
    s = out.get("release")
    if s is not None:
        lines += [
            f"release state       {release.ReleaseStatus(int(s.status)).name}, "
            f"feasible {bool(s.feasible)}, {int(s.iterations)} SQP iterations"
            + (f", solved in {out['solve_s'] * 1e3:.1f} ms (first call with compilation "
               f"{out['compile_s']:.1f} s)" if "solve_s" in out else ""),
            f"  object position   {_vec(s.position)} m",
            f"  object velocity   {_vec(s.velocity)} m/s (speed "
            f"{float(np.linalg.norm(s.velocity)):.3f} m/s"
            + (f"; unconstrained minimum {out['min_speed']:.3f}" if "min_speed" in out else "")
            + ")",
            f"  landing error     {float(s.landing_error) * 1e3:.1f} mm (exact free flight)",
            f"  q left  (rad)     {_vec(s.q[:7])}",
            f"  q right (rad)     {_vec(s.q[7:])}",
            f"  dq left (rad/s)   {_vec(s.dq[:7])}",
            f"  dq right (rad/s)  {_vec(s.dq[7:])}",
        ]
    if "state_to_go" in out:
        go, m = out["state_to_go"], out["motion"]
        lines += [
            f"flight time         {out['flight_time']:.3f} s",
            f"robot path (DS)     {float(m.path_length):.3f} m from {_vec(out['pick_position'])}"
            f" at {float(m.average_speed):.3f} m/s average: {float(go.robot_duration):.3f} s",
            f"state-to-go         tray at {_vec(go.position)} m, {float(go.distance):.3f} m "
            f"before the intercept: start the robot in {float(go.start_time):.3f} s "
            f"({interception.InterceptStatus(int(go.status)).name})",
        ]
    lines.append(f"plan                {out['status']}")
    return "\n".join(lines)


def plot_plan(out: dict, robot, path: pathlib.Path) -> None:
    """3-D view: both arms at release, the flight, the tray's path, intercept, state-to-go and
    the tossable region on the tray plane."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxtoss import interception, projectile

    fig = plt.figure(figsize=(9, 7))
    ax = fig.add_subplot(projection="3d")
    p_t, v_t = out["target_position"], out["target_velocity"]
    icpt = out.get("intercept")
    horizon = max(float(icpt.time) * 1.3, 1.0) if icpt is not None else 5.0
    path_pts = np.asarray(interception.predict_target(p_t, v_t, np.linspace(0, horizon, 50)))
    ax.plot(*path_pts.T, "k--", lw=1, label="target path (predicted)")
    ax.scatter(*p_t, c="k", s=30, label="target now")
    if out.get("tossable_grid") is not None:
        g = out["tossable_grid"]
        ax.scatter(*g.T, c="c", s=3, alpha=0.35, label="tossable at the tray's height")
    s = out.get("release")
    if s is not None:
        for i, arm in enumerate(robot.arms):
            pts = np.asarray(arm.link_points(s.q[7 * i:7 * i + 7]))
            ax.plot(*pts.T, "o-", color=("tab:blue", "tab:orange")[i], ms=3,
                    label=f"{'left' if i == 0 else 'right'} arm ({arm.model}) at release")
        if "flight_time" in out:
            times = np.linspace(0.0, out["flight_time"], 60)
            fl = np.asarray(projectile.trajectory(s.position, s.velocity, out["eta"],
                                                  times).position)
            ax.plot(*fl.T, "m-", lw=2, label="object flight")
        ax.scatter(*s.position, c="m", s=30, label="release")
    if icpt is not None:
        ax.scatter(*icpt.position, c="r", marker="*", s=150, label="intercept")
    if "state_to_go" in out:
        ax.scatter(*out["state_to_go"].position, c="g", marker="s", s=40,
                   label="state-to-go (robot starts)")
    ax.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)", title=f"toss plan: {out['status']}")
    ax.set(xlim=(-0.1, 1.3), ylim=(-1.0, 2.2), zlim=(0.0, 1.3))
    ax.set_box_aspect((1.4, 3.2, 1.3))  # equal scales
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def tossable_grid(workspace, height, n=60) -> np.ndarray:
    """(M, 3) grid points of the plane z = height that the workspace calls tossable."""
    x, y = np.meshgrid(np.linspace(0.0, 1.8, n), np.linspace(-1.8, 1.8, 2 * n))
    pts = np.stack([x.ravel(), y.ravel(), np.full(x.size, height)], -1)
    return pts[np.asarray(workspace.is_tossable(pts))]


@hydra.main(config_path="pkg://jaxtoss.configs", config_name="toss", version_base="1.3")
def _app(cfg: DictConfig) -> None:
    from jaxtoss.robot import DualArm

    out = plan_toss(cfg)
    print(report(out))
    out["tossable_grid"] = tossable_grid(out["workspace"], float(cfg.target.position[2]))
    path = pathlib.Path(HydraConfig.get().runtime.output_dir) / cfg.figure
    plot_plan(out, DualArm.from_config(cfg.robot), path)
    print(f"figure              {path}")


def main() -> None:
    """Console entry point (``jaxtoss``)."""
    _app()


if __name__ == "__main__":
    main()
