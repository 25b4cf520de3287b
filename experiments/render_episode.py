"""Render one simulated episode of a study to a GIF or an MP4 (MuJoCo's offscreen renderer).

``python experiments/render_episode.py +study=constant_speed`` simulates the study's first
episode again with its time series (``simulate(..., n_trace=...)``), replays it in the dual-arm
scene (``jaxtoss.sim.render.episode_frames``) and writes ``docs/figures/toss.gif``; ``episode``,
``out`` (``.gif`` / ``.mp4``), ``fps``, the size and the camera are in
``configs/render_episode.yaml``. OpenGL comes from ``MUJOCO_GL`` (``egl`` when unset: headless
on a GPU machine or with Mesa's EGL); with no GL the app says so and exits with status 3.
"""

from __future__ import annotations

import os
import pathlib
import sys

os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco

import hydra  # noqa: E402
from omegaconf import DictConfig, OmegaConf  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from _common import ROOT  # noqa: E402
from study import register  # noqa: E402,F401 (registers the study schema)

from jaxtoss import config, studies  # noqa: E402


@hydra.main(config_path="../configs", config_name="render_episode", version_base=None)
def main(cfg: DictConfig) -> None:
    import jax

    from jaxtoss.sim import render, simulate

    if "study" not in cfg:
        print("render_episode.py: choose a study with +study=<name> (configs/study/)",
              file=sys.stderr)
        sys.exit(2)
    study = config.build(studies.Study, cfg.study, where="study")
    setting = studies.resolve(study)
    episode = int(cfg.episode)
    if not 0 <= episode < study.n_episodes:
        print(f"render_episode.py: episode must lie in [0, {study.n_episodes}) for this study",
              file=sys.stderr)
        sys.exit(2)
    print(f"simulating episode {episode} of {study.name} ({setting.labels}) on {cfg.backend}",
          flush=True)
    ep = simulate(setting.scenario, backend=str(cfg.backend), n_episodes=episode + 1,
                  key=jax.random.key(study.seed), adaptation=setting.adaptation,
                  config=setting.kinematic, n_trace=episode + 1)
    err = ep.landing_error[episode]
    print(f"episode {episode}: status {int(ep.status[episode])}, landing error "
          f"({float(err[0]):+.3f}, {float(err[1]):+.3f}) m, in tray {bool(ep.in_tray[episode])}")
    try:
        frames = render.episode_frames(ep.trace, episode, fps=float(cfg.fps), width=int(cfg.width),
                                       height=int(cfg.height),
                                       camera=OmegaConf.to_container(cfg.camera),
                                       t_end=cfg.t_end)
    except RuntimeError as e:
        print(f"render_episode.py: {e}", file=sys.stderr)
        sys.exit(3)
    start = int(round(float(cfg.t_start or 0.0) * float(cfg.fps)))
    frames = frames[start:] if start < len(frames) else frames
    out = pathlib.Path(str(cfg.out))
    out = out if out.is_absolute() else ROOT / out
    render.write_animation(frames, out, fps=float(cfg.fps))
    print(f"wrote {out} ({len(frames)} frames, {frames.shape[2]} x {frames.shape[1]})")


if __name__ == "__main__":
    main()
