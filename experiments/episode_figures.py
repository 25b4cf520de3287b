"""Fig. 16-17 and 20-21 of the paper (Sec. 7) from traced kinematic episodes.

One constant-speed episode (``speed``, default the paper's 0.30 m/s) and one episode of the
paper's sinusoidal perturbation run twice from the same key, without and with adaptation
(``jaxtoss.sim.simulate(..., n_trace=1)``). Writes into the Hydra run directory, with copies
in ``docs/figures/``:

``episode_fig16_states.png`` (Fig. 16)
    Positions (x, y, z) and velocities of the object (the box's centre: carried, then its
    exact flight) and of the target (the tray's centre), against time; release and landing
    marked.
``episode_fig17_trajectories.png`` (Fig. 17)
    The 3-D paths of both pads (forward kinematics of the traced joints), the object and the
    target, with the release and landing points.
``episode_fig20_no_adaptation.png``, ``episode_fig21_adaptation.png`` (Fig. 20-21)
    Speed of the pads (their mean), the object and the target, and beta (Eq. 38-39) against
    time, under the perturbation, without (beta = 1) and with adaptation; the landing error
    in the title.

Usage: ``python experiments/episode_figures.py [speed=0.25] [seed=3]``.
"""

from __future__ import annotations

import pathlib

import hydra
import jax
import numpy as np
from _common import save_figure
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from jaxtoss import sim
from jaxtoss.robot import dual_tool_kinematics

FIGURE_DPI = 110


def pad_paths(models, q):
    """(T, 2, 3) both pads' positions along the traced joints (T, 14)."""
    return np.asarray(jax.jit(jax.vmap(lambda qi: dual_tool_kinematics(
        models.robot, qi).position))(q))


def run(scenario, models, key, adaptation):
    """One traced episode: ``(Episodes of one, its trace as numpy)``."""
    ep = sim.simulate(scenario, n_episodes=1, key=key, adaptation=adaptation, models=models,
                      n_trace=1)
    return ep, jax.tree.map(lambda a: np.asarray(a)[0], ep.trace)


def marks(ax, ep):
    for t, style in ((float(ep.release_time[0]), "g--"), (float(ep.landing_time[0]), "m:")):
        if np.isfinite(t):
            ax.axvline(t, color=style[0], ls=style[1:], lw=1)


def fig_states(ep, tr, window):
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(12, 6), sharex=True)
    t = tr.time
    sel = (t >= window[0]) & (t <= window[1])
    for i, c in enumerate("xyz"):
        for row, (obj, tgt, unit) in enumerate(((tr.object_position, tr.target_position, "m"),
                                                (tr.object_velocity, tr.target_velocity,
                                                 "m/s"))):
            ax = axes[row, i]
            ax.plot(t[sel], obj[sel, i], "b", label="object", gid=f"object_{row}_{c}")
            ax.plot(t[sel], tgt[sel, i], "r", label="target", gid=f"target_{row}_{c}")
            marks(ax, ep)
            ax.set_ylabel(f"{'position' if row == 0 else 'velocity'} {c} ({unit})")
            ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("time (s)")
    axes[0, 0].legend()
    err = np.linalg.norm(np.asarray(ep.landing_error[0]))
    fig.suptitle(f"Fig. 16: object and target (release green, landing magenta); landing error "
                 f"{err * 100:.1f} cm")
    fig.tight_layout()
    return fig


def fig_paths(ep, tr, pads, window):
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(8, 7))
    ax = fig.add_subplot(projection="3d")
    t = tr.time
    sel = (t >= window[0]) & (t <= window[1])
    for k, (name, color) in enumerate((("left pad", "c"), ("right pad", "y"))):
        p = pads[sel, k]
        ax.plot(p[:, 0], p[:, 1], p[:, 2], color, label=name, gid=f"pad{k}")
    o, g = tr.object_position[sel], tr.target_position[sel]
    ax.plot(o[:, 0], o[:, 1], o[:, 2], "b", label="object", gid="object")
    ax.plot(g[:, 0], g[:, 1], g[:, 2], "r", label="target", gid="target")
    if np.isfinite(float(ep.release_time[0])):
        x = np.asarray(ep.release_position[0])
        ax.scatter(*x, color="g", s=30, label="release")
    if np.isfinite(float(ep.landing_time[0])):
        x = np.asarray(ep.landing_position[0])
        ax.scatter(*x, color="m", s=30, label="landing")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend()
    ax.set_title("Fig. 17: paths of the pads, the object and the target")
    return fig


def fig_speeds(ep, tr, pads, window, dt, title):
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    t = tr.time
    sel = (t >= window[0]) & (t <= window[1])
    pad_speed = np.linalg.norm(np.gradient(pads.mean(axis=1), dt, axis=0), axis=-1)
    a1.plot(t[sel], pad_speed[sel], "c", label="pads (mean)", gid="pads")
    a1.plot(t[sel], np.linalg.norm(tr.object_velocity, axis=-1)[sel], "b", label="object",
            gid="object")
    a1.plot(t[sel], np.linalg.norm(tr.target_velocity, axis=-1)[sel], "r", label="target",
            gid="target")
    marks(a1, ep)
    a1.set_ylabel("speed (m/s)")
    a1.legend()
    a1.grid(alpha=0.3)
    a2.plot(t[sel], tr.beta[sel], "k", gid="beta")
    a2.set_ylabel("beta")
    a2.set_xlabel("time (s)")
    a2.grid(alpha=0.3)
    err = np.linalg.norm(np.asarray(ep.landing_error[0]))
    landed = np.isfinite(err)
    fig.suptitle(f"{title}; landing error {err * 100:.1f} cm" if landed else
                 f"{title}; status {sim.EpisodeStatus(int(ep.status[0])).name}")
    fig.tight_layout()
    return fig


@hydra.main(config_path="../configs", config_name="episode_figures", version_base=None)
def main(cfg: DictConfig) -> None:
    out = pathlib.Path(HydraConfig.get().runtime.output_dir)
    window = tuple(float(w) for w in cfg.window)
    key = jax.random.key(int(cfg.seed))
    const = sim.Scenario(profile=sim.BeltProfile(speed=float(cfg.speed)))
    models = sim.prepare_models(const)
    ep, tr = run(const, models, key, True)
    pads = pad_paths(models, tr.q)
    f = cfg.figures
    save_figure(fig_states(ep, tr, window), out / f.fig16, cfg.docs_dir, FIGURE_DPI)
    save_figure(fig_paths(ep, tr, pads, window), out / f.fig17, cfg.docs_dir, FIGURE_DPI)
    print(f"constant {cfg.speed} m/s: status {int(ep.status[0])}, landing error "
          f"{np.asarray(ep.landing_error[0])}")
    pert = sim.Scenario(profile=sim.BeltProfile(kind="sinusoid",
                                                speed=float(cfg.sinusoid.speed),
                                                amplitude=float(cfg.sinusoid.amplitude)))
    for adaptation, name, title in ((False, f.fig20, "Fig. 20: without adaptation (beta = 1)"),
                                    (True, f.fig21, "Fig. 21: with adaptation")):
        ep, tr = run(pert, models, key, adaptation)
        pads = pad_paths(models, tr.q)
        save_figure(fig_speeds(ep, tr, pads, window, pert.control_dt, title), out / name,
                    cfg.docs_dir, FIGURE_DPI)
        print(f"sinusoid, adaptation {adaptation}: status {int(ep.status[0])}, landing error "
              f"{np.asarray(ep.landing_error[0])}")
    print(f"wrote the figures to {out}")


if __name__ == "__main__":
    main()
