"""jaxtoss.sim.render: a trace replayed in the MuJoCo scene, offscreen, and written as a GIF.

Uses a synthetic trace (no simulation): the box moves along a line while the arms stay, so
frames must differ exactly where the trace moves something. Skipped only when the machine has
no OpenGL context at all (MuJoCo's EGL through Mesa works on the CPU machines here).
"""

from __future__ import annotations

import os
from typing import NamedTuple

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from jaxtoss.sim import render  # noqa: E402


class _Trace(NamedTuple):
    time: np.ndarray
    q: np.ndarray
    object_position: np.ndarray
    target_position: np.ndarray


def _trace(n=20, move_box=True):
    t = np.linspace(0.0, 1.0, n)[None]
    q = np.zeros((1, n, 14))
    q[0, :, 1] = 0.5
    box = np.tile([0.45, 0.0, 0.35], (1, n, 1))
    if move_box:
        box[0, :, 2] += np.linspace(0.0, 0.4, n)
    tray = np.tile([0.75, 0.5, 0.25], (1, n, 1))
    return _Trace(t, q, box, tray)


@pytest.fixture(scope="module")
def frames():
    try:
        return render.episode_frames(_trace(), 0, fps=2.0, width=96, height=72)
    except RuntimeError as e:
        pytest.skip(f"no OpenGL here: {e}")


def test_frames_follow_the_trace(frames):
    assert frames.shape == (3, 72, 96, 3) and frames.dtype == np.uint8
    assert frames.std() > 5  # a picture, not a blank buffer
    # the box rises: consecutive frames differ; a trace that moves nothing renders the same
    assert np.abs(frames[2].astype(int) - frames[0]).sum() > 0
    still = render.episode_frames(_trace(move_box=False), 0, fps=2.0, width=96, height=72)
    np.testing.assert_array_equal(still[0], still[2])


def test_gif_round_trip(frames, tmp_path):
    from PIL import Image

    path = render.write_animation(frames, tmp_path / "a.gif", fps=2.0)
    with Image.open(path) as im:
        assert im.size == (96, 72) and im.n_frames >= 2


def test_bad_input_is_refused(tmp_path):
    with pytest.raises(ValueError, match="index"):
        render.episode_frames(_trace(), 1)
    with pytest.raises(ValueError, match="trace"):
        render.episode_frames(None, 0)
    with pytest.raises(ValueError, match="width"):
        render.episode_frames(_trace(), 0, width=5000)
    with pytest.raises(ValueError, match="gif or .mp4"):
        render.write_animation(np.zeros((1, 4, 4, 3), np.uint8), tmp_path / "a.png")
    with pytest.raises(ValueError, match="frames"):
        render.write_animation(np.zeros((0, 4, 4, 3), np.uint8), tmp_path / "a.gif")
