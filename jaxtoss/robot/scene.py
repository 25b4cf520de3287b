"""The dual-arm MuJoCo scene (``assets/dual_arm_scene.xml``) with a configurable layout.

The shipped scene puts an iiwa 7 on the left (base at y = +0.51) and an iiwa 14 on the right,
the 0.26 m / 1.9 kg box on a pallet and the tray on the conveyor (``reference/setup.md``,
"Frames", "Objects"; details in the scene file's header). ``scene_xml`` rewrites that file for
another choice of arms, base positions or box, and ``load_scene`` compiles it; the arm files
are handed to MuJoCo from ``assets/`` through its virtual file system, so nothing is written.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np

from jaxtoss.resources import asset_path
from jaxtoss.robot.arm import ARM_MODELS
from jaxtoss.robot.dual_arm import DEFAULT_LEFT, DEFAULT_RIGHT

__all__ = ["BOX_REST", "load_scene", "scene_xml"]

SCENE_FILE = "dual_arm_scene.xml"
#: Box centre (x, y) on the pallet and the pallet's top height, as in the scene file.
BOX_REST = (0.42, 0.0, 0.10)


def scene_xml(
    left: str = DEFAULT_LEFT,
    right: str = DEFAULT_RIGHT,
    *,
    base_positions=None,
    box_size=None,
    box_mass: float | None = None,
) -> str:
    """The scene's MJCF text with the given arms, bases and box.

    Args:
      left: model of the left arm (base at +y), "iiwa7" or "iiwa14".
      right: model of the right arm.
      base_positions: (2, 3) base positions, left first; the file's (0, +-0.51, 0) when None.
      box_size: (3,) box edge lengths; the box rests on the pallet. 0.26 m cube when None.
      box_mass: box mass (kg); 1.9 when None.

    Returns:
      MJCF text; compile with ``load_scene`` (it needs the arm files as assets).
    """
    for name, model in (("left", left), ("right", right)):
        if model not in ARM_MODELS:
            raise ValueError(f"{name}: expected one of {sorted(ARM_MODELS)}, got {model!r}")
    root = ET.parse(asset_path(SCENE_FILE)).getroot()
    models = {m.get("name"): m for m in root.iter("model")}
    models["left_arm"].set("file", f"{left}.xml")
    models["right_arm"].set("file", f"{right}.xml")
    frames = {f.get("name"): f for f in root.iter("frame")}
    if base_positions is not None:
        base = np.asarray(base_positions, dtype=float)
        if base.shape != (2, 3):
            raise ValueError(f"base_positions: expected shape (2, 3), got {base.shape}")
        frames["left_base"].set("pos", _fmt(base[0]))
        frames["right_base"].set("pos", _fmt(base[1]))
    box_body = next(b for b in root.iter("body") if b.get("name") == "box")
    box_geom = next(g for g in box_body.iter("geom") if g.get("name") == "box")
    if box_size is not None:
        size = np.asarray(box_size, dtype=float)
        if size.shape != (3,) or np.any(size <= 0):
            raise ValueError(f"box_size: expected 3 positive lengths, got {box_size!r}")
        box_geom.set("size", _fmt(size / 2))
        centre = (BOX_REST[0], BOX_REST[1], BOX_REST[2] + size[2] / 2)
        box_body.set("pos", _fmt(centre))
        key = next(k for k in root.iter("key") if k.get("name") == "start")
        qpos = key.get("qpos").split()
        qpos[14:17] = [repr(float(c)) for c in centre]
        key.set("qpos", " ".join(qpos))
    if box_mass is not None:
        if not box_mass > 0:
            raise ValueError(f"box_mass: expected a positive mass, got {box_mass!r}")
        box_geom.set("mass", repr(float(box_mass)))
    return ET.tostring(root, encoding="unicode")


def load_scene(left: str = DEFAULT_LEFT, right: str = DEFAULT_RIGHT, **kwargs):
    """Compile the scene of ``scene_xml(left, right, **kwargs)`` into a ``mujoco.MjModel``."""
    import mujoco

    xml = scene_xml(left, right, **kwargs)
    assets = {f"{m}.xml": asset_path(f"{m}.xml").read_bytes() for m in {left, right}}
    return mujoco.MjModel.from_xml_string(xml, assets=assets)


def _fmt(values) -> str:
    return " ".join(repr(float(v)) for v in np.ravel(values))
