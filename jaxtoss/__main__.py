"""Main job: ``python -m jaxtoss`` (Hydra app, configs in ``configs/toss.yaml``).

Solves the minimum-speed toss from the release point to the landing point for the default
object, prints release speed, angle, flight time and landing error (checked with the exact
free-flight model), compares with the drag-free solution (Eq. 12) and the paper's two-stage
shooting, and writes the flight as a PNG in the Hydra run directory. Any value can be
overridden the Hydra way, e.g. ``python -m jaxtoss landing_position=[1.2,0.3,0.25] eta=0.1``.
"""

from __future__ import annotations

import pathlib

import hydra
import numpy as np
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig


def plan_toss(cfg: DictConfig) -> dict:
    """Run the toss of ``cfg``; returns the printed quantities (also used by tests)."""
    import jax

    if cfg.x64:
        jax.config.update("jax_enable_x64", True)
    from jaxtoss import projectile, shooting

    release = np.asarray(cfg.release_position, float)
    target = np.asarray(cfg.landing_position, float)
    obj = cfg.object
    eta = (float(cfg.eta) if cfg.eta is not None else
           float(projectile.eta_of(obj.mass, obj.drag_coefficient, obj.size**2, obj.air_density)))
    rel = target - release
    solve = dict(cfg.shooting)
    exact = shooting.min_speed_release(rel, eta, **solve)
    ballistic = shooting.ballistic_min_speed(rel)
    two_stage = shooting.two_stage_release(rel, eta, max_speed=solve["max_speed"],
                                           step=solve["step"], max_time=solve["max_time"])
    if not bool(exact.converged):
        raise SystemExit(f"no toss found: the landing point {target.tolist()} needs more than "
                         f"max_speed={solve['max_speed']} m/s from {release.tolist()} (eta={eta})")
    land = projectile.landing(release, exact.velocity, eta, target[2])
    err = float(np.linalg.norm(np.asarray(land.position) - target))
    drag_free_land = projectile.landing(release, ballistic.velocity, eta, target[2])
    return {
        "eta": eta,
        "release_position": release,
        "landing_position": target,
        "velocity": np.asarray(exact.velocity),
        "speed": float(exact.speed),
        "angle_deg": float(np.degrees(exact.angle)),
        "flight_time": float(exact.flight_time),
        "landing_error": err,
        "iterations": int(exact.iterations),
        "ballistic_speed": float(ballistic.speed),
        "ballistic_miss": float(np.linalg.norm(np.asarray(drag_free_land.position) - target)),
        "two_stage_speed": float(two_stage.speed),
        "two_stage_converged": bool(two_stage.converged),
    }


def plot_toss(result: dict, path: pathlib.Path) -> None:
    """Side and top views of the flight, the release point and the target."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxtoss import projectile

    times = np.linspace(0.0, result["flight_time"], 200)
    traj = np.asarray(projectile.trajectory(result["release_position"], result["velocity"],
                                            result["eta"], times).position)
    p0, pt = result["release_position"], result["landing_position"]
    fig, (side, top) = plt.subplots(1, 2, figsize=(10, 4))
    horiz = np.linalg.norm(traj[:, :2] - p0[:2], axis=-1)
    side.plot(horiz, traj[:, 2], label=f"min-speed flight, eta={result['eta']:.4f} 1/m")
    side.plot([0], [p0[2]], "ko", label="release")
    side.plot([np.linalg.norm(pt[:2] - p0[:2])], [pt[2]], "r*", ms=12, label="target")
    side.set(xlabel="horizontal distance from release (m)", ylabel="z (m)",
             title=f"v = {result['speed']:.3f} m/s at {result['angle_deg']:.1f} deg, "
                   f"t = {result['flight_time']:.3f} s")
    side.axis("equal")
    side.legend(fontsize=8)
    top.plot(traj[:, 0], traj[:, 1])
    top.plot(p0[0], p0[1], "ko")
    top.plot(pt[0], pt[1], "r*", ms=12)
    top.set(xlabel="x (m)", ylabel="y (m)", title="top view")
    top.axis("equal")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


@hydra.main(config_path="pkg://jaxtoss.configs", config_name="toss", version_base="1.3")
def _app(cfg: DictConfig) -> None:
    result = plan_toss(cfg)
    print(f"eta                 {result['eta']:.5f} 1/m")
    print(f"release position    {np.round(result['release_position'], 4).tolist()} m")
    print(f"landing target      {np.round(result['landing_position'], 4).tolist()} m")
    print(f"release velocity    {np.round(result['velocity'], 5).tolist()} m/s")
    print(f"release speed       {result['speed']:.5f} m/s  (Newton iterations: "
          f"{result['iterations']})")
    print(f"release angle       {result['angle_deg']:.3f} deg above horizontal")
    print(f"flight time         {result['flight_time']:.5f} s")
    print(f"landing error       {result['landing_error']:.2e} m (exact free-flight model)")
    print(f"drag-free (Eq. 12)  {result['ballistic_speed']:.5f} m/s, would miss by "
          f"{result['ballistic_miss']:.4f} m")
    print(f"two-stage (paper)   {result['two_stage_speed']:.5f} m/s "
          f"(converged: {result['two_stage_converged']})")
    path = pathlib.Path(HydraConfig.get().runtime.output_dir) / cfg.figure
    plot_toss(result, path)
    print(f"figure              {path}")


def main() -> None:
    """Console entry point (``jaxtoss``)."""
    _app()


if __name__ == "__main__":
    main()
