"""Main job: ``python -m jaxtoss`` (Hydra app, ``configs/toss.yaml``; ``--help`` for the keys).

A thin wrapper over ``jaxtoss.plan_toss``: it validates the configuration once, plans the toss
of the object onto the moving target (one call: intercept, feasible release state, flight,
robot path, state-to-go), prints the plan (``jaxtoss.planning.planner.describe``), writes it
as ``plan.json`` (``plan_summary``) and draws it as ``plan.png`` in the Hydra run directory.
Exit status: 0 for a plan, 1 when there is none (one line names the cause), 2 for an invalid
configuration (one line names the key).

JAX's persistent compilation cache is on (``compilation_cache``, default
``~/.cache/jaxtoss/jax`` or ``$JAXTOSS_CACHE_DIR``; null turns it off), so a second run with
the same shapes starts in seconds instead of compiling for tens of seconds.
"""

from __future__ import annotations

import json
import logging
import math
import os
import pathlib
import sys
import time

import hydra
import numpy as np
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from jaxtoss import config as _config

_config.register()

#: Compiles shorter than this are not worth a cache entry (s).
_CACHE_MIN_COMPILE_S = 1.0


class ConfigError(ValueError):
    """An invalid value in the job's configuration (the message names the key)."""


def _vector(cfg: DictConfig, key: str) -> np.ndarray:
    value = OmegaConf.select(cfg, key)
    try:
        arr = np.asarray(OmegaConf.to_container(value) if OmegaConf.is_config(value) else value,
                         float)
    except (TypeError, ValueError):
        raise ConfigError(f"{key}: expected 3 numbers, got {value!r}") from None
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ConfigError(f"{key}: expected 3 finite numbers, got {arr.tolist()}")
    return arr


def validate(cfg: DictConfig) -> dict:
    """Every value the job uses, checked before any solve.

    Returns:
      ``dict`` with ``planner`` (``PlannerConfig``), ``object`` (``TossObject``), ``eta``,
      ``position``, ``velocity``, ``robot`` (``DualArm``) and ``workspace`` (or None).

    Raises:
      ConfigError: the first invalid value, with its key.
    """
    from jaxtoss.flight.objects import TossObject
    from jaxtoss.planning.planner import PlannerConfig
    from jaxtoss.robot import DualArm

    try:
        planner = _config.build(PlannerConfig, cfg.planner, where="planner")
        obj = _config.build(TossObject, cfg.object, where="object")
    except ValueError as e:
        raise ConfigError(str(e)) from None
    eta = obj.eta if cfg.eta is None else cfg.eta
    if not isinstance(eta, int | float) or not math.isfinite(eta) or eta < 0:
        raise ConfigError(f"eta: expected a non-negative number (1/m) or null, got {cfg.eta!r}")
    try:
        robot = DualArm.from_config(cfg.robot)
    except (ValueError, TypeError) as e:
        raise ConfigError(f"robot: {e}") from None
    workspace = None
    if cfg.workspace is not None:
        from jaxtoss.planning.workspace import TossableWorkspace

        try:
            workspace = TossableWorkspace.load(hydra.utils.to_absolute_path(cfg.workspace))
        except (FileNotFoundError, ValueError) as e:
            raise ConfigError(f"workspace: {e}") from None
    return dict(planner=planner, object=obj, eta=float(eta), robot=robot, workspace=workspace,
                position=_vector(cfg, "target.position"),
                velocity=_vector(cfg, "target.velocity"))


def enable_compilation_cache(path) -> None:
    """JAX's persistent compilation cache in ``path`` (None: leave it off)."""
    if path is None:
        return
    import jax

    path = pathlib.Path(os.path.expanduser(str(path)))
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", _CACHE_MIN_COMPILE_S)


def plot_plan(plan, robot, workspace, path: pathlib.Path) -> None:
    """3-D view: the target's path, the tossable region at its height, and for a plan both arms
    at release, the flight, the intercept and the state-to-go."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxtoss.flight import projectile
    from jaxtoss.planning import interception
    from jaxtoss.planning.planner import PlanStatus
    from jaxtoss.status import status_name

    p = plan
    ok = int(p.status) == PlanStatus.OK
    fig = plt.figure(figsize=(9, 7))
    ax = fig.add_subplot(projection="3d")
    horizon = max(float(p.intercept.time) * 1.3, 3.0) if ok else 8.0
    path_pts = np.asarray(interception.predict_target(p.target_position, p.target_velocity,
                                                      np.linspace(0, horizon, 60)))
    ax.plot(*path_pts.T, "k--", lw=1, label="target path (predicted)")
    ax.scatter(*p.target_position, c="k", s=30, label="target now")
    grid = tossable_grid(workspace, float(p.landing_position[2]))
    ax.scatter(*grid.T, c="c", s=3, alpha=0.35, label="tossable (box centre height)")
    if ok:
        r = p.release
        for i, arm in enumerate(robot.arms):
            pts = np.asarray(arm.link_points(r.q[7 * i:7 * i + 7]))
            ax.plot(*pts.T, "o-", color=("tab:blue", "tab:orange")[i], ms=3,
                    label=f"{'left' if i == 0 else 'right'} arm ({arm.model}) at release")
        times = np.linspace(0.0, float(p.flight_time), 60)
        flight = np.asarray(projectile.trajectory(r.position, r.velocity, p.eta, times).position)
        ax.plot(*flight.T, "m-", lw=2, label="box flight")
        ax.scatter(*r.position, c="m", s=30, label="release")
        ax.scatter(*p.intercept.position, c="r", marker="*", s=150, label="intercept")
        ax.scatter(*p.state_to_go.position, c="g", marker="s", s=40,
                   label="state-to-go (robot starts)")
    ax.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)",
           title="toss plan" if ok else f"no plan: {status_name(p.status)}")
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


def run(cfg: DictConfig, out_dir: pathlib.Path | None = None) -> tuple[int, dict]:
    """The job without Hydra's runner: ``(exit status, plan summary)``; prints the plan."""
    logging.getLogger("jax._src.xla_bridge").setLevel(logging.WARNING)  # no TPU probe line
    try:
        v = validate(cfg)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2, {"status": "INVALID_CONFIG", "message": str(e)}
    import jax

    if cfg.x64:
        jax.config.update("jax_enable_x64", True)
    enable_compilation_cache(cfg.compilation_cache)
    from jaxtoss.planning.planner import PlanStatus, describe, plan_summary, plan_toss
    from jaxtoss.planning.workspace import TossableWorkspace
    from jaxtoss.status import status_message, status_name

    workspace = v["workspace"] if v["workspace"] is not None else TossableWorkspace.default()
    t0 = time.perf_counter()
    try:
        plan = plan_toss(v["position"], v["velocity"], eta=v["eta"], obj=v["object"],
                         robot=v["robot"], workspace=workspace, config=v["planner"])
        plan = jax.tree.map(np.asarray, jax.block_until_ready(plan))
    except ValueError as e:  # e.g. a workspace trained for another object
        print(f"error: {e}", file=sys.stderr)
        return 2, {"status": "INVALID_CONFIG", "message": str(e)}
    seconds = time.perf_counter() - t0
    print(describe(plan))
    print(f"planned in          {seconds:.2f} s (compilation included on a first run)")
    summary = plan_summary(plan) | {"seconds": seconds, "object": v["object"].name}
    if out_dir is not None:
        (out_dir / cfg.plan_file).write_text(json.dumps(summary, indent=2) + "\n")
        figure = out_dir / cfg.figure
        plot_plan(plan, v["robot"], workspace, figure)
        print(f"written             {out_dir / cfg.plan_file}, {figure}")
    if int(plan.status) != PlanStatus.OK:
        print(f"no plan: {status_name(plan.status)}: {status_message(plan.status)}",
              file=sys.stderr)
        return 1, summary
    return 0, summary


@hydra.main(config_path="pkg://jaxtoss.configs", config_name="toss", version_base="1.3")
def _app(cfg: DictConfig) -> None:
    code, _ = run(cfg, pathlib.Path(HydraConfig.get().runtime.output_dir))
    if code:
        sys.exit(code)


def main() -> None:
    """Console entry point (``jaxtoss``)."""
    _app()


if __name__ == "__main__":
    main()
