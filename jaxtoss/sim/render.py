"""Pictures of an episode: a traced episode replayed in the dual-arm MuJoCo scene, offscreen.

``episode_frames(trace, i)`` poses the scene (``assets/dual_arm_scene.xml``) at each frame time
from episode ``i`` of an ``Episodes.trace`` (both arms' joint angles, the box's centre, the
tray's position along the belt; the box is drawn level) and renders it with MuJoCo's offscreen
renderer; ``write_animation`` writes the frames as a GIF (Pillow, which matplotlib brings) or
an MP4 (matplotlib's ffmpeg writer, when ``ffmpeg`` is on the path). Any backend's trace
replays: the picture shows the trace, it does not simulate.

OpenGL: MuJoCo picks its GL backend from ``MUJOCO_GL`` when it is first imported (``egl``
headless on a GPU machine or a CPU with Mesa's EGL, ``osmesa`` where that library exists,
``glfw`` with a display). ``gl_backend()`` sets ``egl`` when nothing is set;
``episode_frames`` raises ``RuntimeError`` naming the setting when no context can be made.
"""

from __future__ import annotations

import os
import pathlib

import numpy as np

__all__ = ["episode_frames", "gl_backend", "write_animation"]

ARM_JOINTS = tuple(f"{side}/joint{k}" for side in ("left", "right") for k in range(1, 8))
"""The scene's arm joints in the order of the controller's q (left arm first)."""

DEFAULT_CAMERA = {"lookat": (0.55, 0.0, 0.25), "distance": 2.6, "azimuth": 200.0,
                  "elevation": -22.0}
"""A free camera that sees both arms, the pallet and the belt around the robot."""


def gl_backend() -> str:
    """The GL backend MuJoCo will use: ``MUJOCO_GL``, set to ``egl`` when unset (call before
    the first ``import mujoco`` for it to take effect)."""
    return os.environ.setdefault("MUJOCO_GL", "egl")


def _camera(mujoco, spec):
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    spec = {**DEFAULT_CAMERA, **(spec or {})}
    cam.lookat[:] = spec["lookat"]
    cam.distance, cam.azimuth, cam.elevation = spec["distance"], spec["azimuth"], spec["elevation"]
    return cam


def episode_frames(trace, index: int = 0, *, fps: float = 20.0, width: int = 640,
                   height: int = 480, camera: dict | None = None, follow_tray: bool = True,
                   t_end: float | None = None) -> np.ndarray:
    """(F, height, width, 3) uint8 frames of episode ``index`` of ``trace`` at ``fps``.

    Args:
      trace: ``Episodes.trace`` (``simulate(..., n_trace=k)``); arrays (K, T, ...).
      index: which traced episode (< K).
      fps: frames per second of simulated time.
      width, height: image size (at most the scene's offscreen buffer, 1280 x 960).
      camera: overrides of ``DEFAULT_CAMERA`` (lookat, distance, azimuth, elevation).
      follow_tray: move the tray (the belt's target) as the trace says.
      t_end: last time drawn (s); None: the trace's end.

    Raises:
      ValueError: an index or size out of range, or a trace without the needed series.
      RuntimeError: no OpenGL context (names ``MUJOCO_GL``).
    """
    gl_backend()
    import mujoco

    from jaxtoss.resources import asset_path

    needed = ("time", "q", "object_position", "target_position")
    if trace is None or any(getattr(trace, k, None) is None for k in needed):
        raise ValueError(f"trace: expected an Episodes.trace with {needed}")
    t_all = np.asarray(trace.time, float)
    if not 0 <= int(index) < t_all.shape[0]:
        raise ValueError(f"index: expected 0 <= index < {t_all.shape[0]}, got {index!r}")
    if not (16 <= int(width) <= 1280 and 16 <= int(height) <= 960) or not fps > 0:
        raise ValueError(f"width x height must lie in 16..1280 x 16..960 and fps > 0, got "
                         f"{width} x {height} at {fps}")
    t = t_all[index]
    q = np.asarray(trace.q, float)[index]
    box = np.asarray(trace.object_position, float)[index]
    tray = np.asarray(trace.target_position, float)[index]
    model = mujoco.MjModel.from_xml_path(str(asset_path("dual_arm_scene.xml")))
    data = mujoco.MjData(model)

    def qadr(name):
        return int(model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)])

    arm = np.array([qadr(n) for n in ARM_JOINTS])
    box_adr, tray_adr = qadr("box"), qadr("tray_slide")
    try:
        renderer = mujoco.Renderer(model, int(height), int(width))
    except Exception as err:  # noqa: BLE001 (every GL failure reads the same to the user)
        raise RuntimeError(f"no OpenGL context for offscreen rendering (MUJOCO_GL="
                           f"{os.environ.get('MUJOCO_GL')!r}: try egl, osmesa, or glfw with a "
                           f"display): {err}") from err
    cam = _camera(mujoco, camera)
    end = t[-1] if t_end is None else min(float(t_end), t[-1])
    times = np.arange(t[0], end + 1e-9, 1.0 / float(fps))
    frames = []
    try:
        for tf in times:
            k = min(int(np.searchsorted(t, tf)), len(t) - 1)
            data.qpos[:] = model.qpos0
            data.qpos[arm] = q[k]
            if np.all(np.isfinite(box[k])):
                data.qpos[box_adr:box_adr + 3] = box[k]
                data.qpos[box_adr + 3:box_adr + 7] = (1.0, 0.0, 0.0, 0.0)
            if follow_tray and np.all(np.isfinite(tray[k])):
                data.qpos[tray_adr] = tray[k][1]
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=cam)
            frames.append(renderer.render().copy())
    finally:
        renderer.close()
    return np.stack(frames)


def write_animation(frames, path, fps: float = 20.0) -> pathlib.Path:
    """Write (F, H, W, 3) uint8 frames to ``path``: ``.gif`` (Pillow) or ``.mp4`` (ffmpeg).

    Raises:
      ValueError: another suffix, or no frames.
      RuntimeError: an MP4 without ffmpeg on the path.
    """
    path = pathlib.Path(path)
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[0] == 0 or frames.shape[-1] != 3:
        raise ValueError(f"frames: expected (F, H, W, 3) with F >= 1, got {frames.shape}")
    path.parent.mkdir(parents=True, exist_ok=True)
    suffix = path.suffix.lower()
    if suffix == ".gif":
        from PIL import Image

        images = [Image.fromarray(f) for f in frames]
        images[0].save(path, save_all=True, append_images=images[1:],
                       duration=int(round(1000.0 / fps)), loop=0, optimize=True)
        return path
    if suffix == ".mp4":
        import shutil

        if shutil.which("ffmpeg") is None:
            raise RuntimeError("an MP4 needs ffmpeg on the path; write a .gif instead")
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.animation as animation
        import matplotlib.pyplot as plt

        fig = plt.figure(figsize=(frames.shape[2] / 100, frames.shape[1] / 100), dpi=100)
        ax = fig.add_axes((0, 0, 1, 1))
        ax.axis("off")
        im = ax.imshow(frames[0])
        writer = animation.FFMpegWriter(fps=fps)
        with writer.saving(fig, str(path), dpi=100):
            for f in frames:
                im.set_data(f)
                writer.grab_frame()
        plt.close(fig)
        return path
    raise ValueError(f"path: expected a .gif or .mp4 file, got {path.name!r}")
