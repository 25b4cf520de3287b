"""The physics scene: the dual-arm MJCF made ready for episodes, its indices and the weld.

``physics_model(scenario)`` compiles ``assets/dual_arm_scene.xml`` (``jaxtoss.robot.scene``)
with the scenario's box (size, mass) and tray start, and with the options of the physics plants:

* **Motors**: the 14 arm joints have torque motors within the effort limits of
  ``reference/setup.md`` (their ``ctrlrange``); the tracking law (``jaxtoss.sim.tracking``)
  drives them. The belt is the tray's slide joint with a velocity actuator (kv 2000): the plant
  commands the scenario's belt speed plus a position feedback on the profile's exact path
  (``PhysicsConfig.belt_gain``), so the tray follows the profile, jumps included.
* **Grasp** (``weld_relpose``): the weld equality ``grasp`` (box to the left pad's tool body)
  starts inactive; the plant switches it on (``eq_active``) when the controller holds the box,
  with ``eq_data[3:6]`` the box's position in the tool frame and ``eq_data[6:10]`` its relative
  quaternion, measured at that moment (so switching it on does not move the box: mjx-notes,
  325 mm without), and off at the release.
  The **contact grasp** (``grasp="contact"``, MuJoCo C): no weld; a grip geom ``box_grip``
  (the box's size, no mass, collision bits 4/4) touches the pads and nothing else, so the
  pads' friction (1.5) holds the box while its own geom stays out of reach (below).
* **Pallet**: until the grasp the box is held in place by a second weld, ``pallet`` (box to
  the world at its start pose), switched off when the grasp weld goes on. Why not contact
  with the pallet: the controller's transport starts by turning the held box (its grasp
  orientation is corrected then, up to 0.03 rad) without lifting it first; in contact, the
  box's edge dug into the pallet and the constraint forces (up to 86 N m on the left
  shoulder) threw the left arm off its commands (measured: 1.1 rad/s of wrist error, the box
  dragged 8 cm). A box put back on the pallet (a retreat with the box) is not caught again.
* **Contacts** (``contacts``): ``"minimal"`` (default, both plants) keeps only box-tray (floor
  and rims): 5 box-box pairs, 20 contact slots in MJX instead of 80; the pads do not touch the
  box (the weld holds it), the floor, table, pallet and belt touch nothing (a box that misses
  the tray falls through them, after its landing has been recorded at the landing plane).
  Until the apex of its flight the box's geom is moved out of reach (``GHOST_OFFSET``; its
  inertia is the body's, unchanged): the held box, waiting at the stroke's start low over the belt,
  otherwise met the approaching tray's rim (measured at tray start y = 1.2 m: 12 contacts
  and 200 N m on the left shoulder at t = 2.9 s); that collision is real and belongs to the
  controller's stroke placement, the kinematic plant cannot see it.
  ``"full"``: the scene's own bits (links and pads touch the box; the table, floor and
  belt too).
* **Drag** (``drag``): ``"paper"`` and ``"none"`` keep air density 0 (the plant applies Eq. 7,
  ``jaxtoss.sim.drag``); ``"mujoco"`` sets MuJoCo's fluid (density 1.2; the integrator stays
  ``implicitfast`` on MuJoCo C; MJX refuses ``implicitfast`` with a fluid, and the MJX plant
  refuses the fluid: neither integrator MJX allows with it runs the episodes).

The scene's tray is 0.30 m across the belt and 0.40 m along it, on a slide along the world y
axis: a ``Scenario`` with another tray size or belt direction raises ``ValueError``.

References:
  reference/setup.md (frames, limits, objects); mjx-notes (weld, contacts, drag in MJX).
"""

from __future__ import annotations

import dataclasses
import xml.etree.ElementTree as ET

import jax.numpy as jnp
import numpy as np

from jaxtoss.resources import asset_path
from jaxtoss.robot.dual_arm import DEFAULT_LEFT, DEFAULT_RIGHT
from jaxtoss.robot.scene import scene_xml
from jaxtoss.sim import drag as DR
from jaxtoss.sim import scenario as S

__all__ = ["CONTACTS", "GRASPS", "SceneIds", "physics_model", "scene_ids", "weld_relpose"]

CONTACTS = ("minimal", "full")
#: The scene's tray (across the belt, along it) (m) and belt axis: fixed by the MJCF.
SCENE_TRAY_SIZE = (0.30, 0.40)
#: Geoms that touch nothing under ``contacts="minimal"``.
_MINIMAL_OFF = ("floor", "table", "belt", "pallet")
#: The grasps of the box: the weld equality, or the pads' contacts (friction).
GRASPS = ("weld", "contact")
#: The contact grasp's collision bits of the box's grip geom: it touches the pads (contype 4)
#: and nothing else (not the tray, the links, or the box's own geom).
_GRIP_BITS = ("4", "4")
#: Tray geoms (the landing surface and its rims).
TRAY_GEOMS = ("tray_floor", "tray_rim_px", "tray_rim_nx", "tray_rim_py", "tray_rim_ny")
_TOL = 1e-9
#: Where the box's collision geom is put (in the box's frame): out of reach
#: of the tray, until the apex of its flight (module docstring, "Contacts").
GHOST_OFFSET = (0.0, 0.0, 100.0)


@dataclasses.dataclass(frozen=True)
class SceneIds:
    """Indices into the physics model (Python ints and tuples: static).

    Attributes:
      arm_qpos, arm_dof: (14,) qpos / dof addresses of the arm joints, left arm first.
      arm_actuators: (14,) their motors; belt_actuator: the tray's velocity actuator.
      effort: (14,) the motors' effort limits (N m, their ctrlrange).
      box_body, box_geom, tool_body: ids; box_qpos, box_dof: first address of the free joint.
      tray_qpos, tray_dof: the slide's addresses; tray_geoms: the tray's geoms.
      weld: the grasp equality's id; pallet_weld: the pallet's (box to world).
      grip_geom: the contact grasp's grip geom (-1 with the weld); pad_geoms: (2,) the
        pads, left then right; pad_bodies: (2,) their bodies (the tools).
      box_mass: the box's mass (kg); tray_origin: (3,) the tray body's frame at slide 0.
    """

    arm_qpos: tuple
    arm_dof: tuple
    arm_actuators: tuple
    belt_actuator: int
    effort: tuple
    box_body: int
    box_geom: int
    tool_body: int
    box_qpos: int
    box_dof: int
    tray_qpos: int
    tray_dof: int
    tray_geoms: tuple
    weld: int
    pallet_weld: int
    grip_geom: int
    pad_geoms: tuple
    pad_bodies: tuple
    box_mass: float
    tray_origin: tuple


def _check_scenario(scenario: S.Scenario):
    if not isinstance(scenario, S.Scenario):
        raise ValueError(f"scenario: expected a Scenario, got {type(scenario).__name__}")
    d = scenario.belt_direction
    if abs(d[0]) > _TOL or abs(abs(d[1]) - 1.0) > _TOL:
        raise ValueError(f"scenario.belt_direction: the scene's belt runs along the world y axis,"
                         f" got {d!r}")
    if any(abs(a - b) > _TOL for a, b in zip(scenario.tray_size, SCENE_TRAY_SIZE, strict=True)):
        raise ValueError(f"scenario.tray_size: the scene's tray is {SCENE_TRAY_SIZE} m (across, "
                         f"along the belt), got {scenario.tray_size!r}")


def physics_model(scenario: S.Scenario, *, contacts: str = "minimal", drag: str = "paper",
                  box_position=None, left: str = DEFAULT_LEFT, right: str = DEFAULT_RIGHT,
                  fluid_integrator: str = "implicitfast", grasp: str = "weld"):
    """The ``mujoco.MjModel`` of the episodes of ``scenario`` (module docstring).

    ``box_position`` (3,): where the box's centre rests at the start (the controller's pick
    position, ``ControllerSetup.box_position``): the pallet is moved under it (its top at the
    box's bottom); the scene file's place when None. ``fluid_integrator``: the integrator
    with ``drag="mujoco"`` (MuJoCo C keeps the scene's ``implicitfast``; MJX, which refuses
    ``implicitfast`` with a fluid, takes ``"RK4"``). ``grasp``: ``"weld"`` (the grasp
    equality) or ``"contact"`` (a grip geom ``box_grip`` of the box's size and no mass, which
    touches the pads and nothing else, so that the pads' friction can hold the box while its
    own geom stays out of reach until the apex; the pads keep their contacts in both modes).

    Raises:
      ValueError: an unknown option, or a scenario the scene cannot hold.
    """
    import mujoco

    _check_scenario(scenario)
    if contacts not in CONTACTS:
        raise ValueError(f"contacts: expected one of {CONTACTS}, got {contacts!r}")
    if drag not in DR.DRAG_MODELS:
        raise ValueError(f"drag: expected one of {DR.DRAG_MODELS}, got {drag!r}")
    if grasp not in GRASPS:
        raise ValueError(f"grasp: expected one of {GRASPS}, got {grasp!r}")
    obj = scenario.object
    root = ET.fromstring(scene_xml(left, right, box_size=obj.size, box_mass=obj.mass))
    tray = next(b for b in root.iter("body") if b.get("name") == "tray")
    x0, y0, z0 = scenario.tray_start
    tray.set("pos", f"{x0!r} 0 {z0!r}")
    if box_position is not None:
        bx, by, bz = (float(v) for v in np.asarray(box_position, float).reshape(3))
        pallet = next(g for g in root.iter("geom") if g.get("name") == "pallet")
        half = float(pallet.get("size").split()[2])
        pallet.set("pos", f"{bx!r} {by!r} {bz - obj.size[2] / 2 - half!r}")
        box = next(b for b in root.iter("body") if b.get("name") == "box")
        box.set("pos", f"{bx!r} {by!r} {bz!r}")
    centre = next(b for b in root.iter("body") if b.get("name") == "box").get("pos")
    equality = next(root.iter("equality"))
    ET.SubElement(equality, "weld", name="pallet", body1="world", body2="box", active="true",
                  relpose=f"{centre} 1 0 0 0")
    if contacts == "minimal":
        for g in root.iter("geom"):
            if g.get("name") in _MINIMAL_OFF:
                g.set("contype", "0")
                g.set("conaffinity", "0")
            if g.get("name") == "box":
                g.set("conaffinity", "1")
    if grasp == "contact":
        box_body = next(b for b in root.iter("body") if b.get("name") == "box")
        box_geom = next(g for g in box_body.iter("geom") if g.get("name") == "box")
        ET.SubElement(box_body, "geom", name="box_grip", type="box", size=box_geom.get("size"),
                      mass="0", contype=_GRIP_BITS[0], conaffinity=_GRIP_BITS[1],
                      friction=box_geom.get("friction") or "1 0.005 0.0001",
                      solref=box_geom.get("solref") or "0.02 1", rgba="0 0 0 0")
    if drag == "mujoco":
        opt = next(root.iter("option"))
        opt.set("density", repr(DR.AIR_DENSITY))
        # Not Euler: its explicit joint damping made every episode diverge within 0.04 s.
        opt.set("integrator", fluid_integrator)
    xml = ET.tostring(root, encoding="unicode")
    assets = {f"{m}.xml": asset_path(f"{m}.xml").read_bytes() for m in {left, right}}
    model = mujoco.MjModel.from_xml_string(xml, assets=assets)
    # The box's geom is moved at run time (GHOST_OFFSET): its frame must be computed from
    # geom_pos, not taken from the body's.
    model.geom_sameframe[model.geom("box").id] = 0
    return model


def scene_ids(model) -> SceneIds:
    """The ``SceneIds`` of a model of ``physics_model``."""
    import mujoco

    names = [f"{side}/joint{i}" for side in ("left", "right") for i in range(1, 8)]
    joints = [model.joint(n).id for n in names]
    acts = [model.actuator(f"{side}/actuator{i}").id for side in ("left", "right")
            for i in range(1, 8)]
    box_joint = model.joint("box").id
    tray_joint = model.joint("tray_slide").id
    weld = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_EQUALITY, "grasp")
    box_body = model.body("box").id
    return SceneIds(
        arm_qpos=tuple(int(model.jnt_qposadr[j]) for j in joints),
        arm_dof=tuple(int(model.jnt_dofadr[j]) for j in joints),
        arm_actuators=tuple(int(a) for a in acts),
        belt_actuator=int(model.actuator("belt").id),
        effort=tuple(float(model.actuator_ctrlrange[a, 1]) for a in acts),
        box_body=int(box_body), box_geom=int(model.geom("box").id),
        tool_body=int(model.body("left/tool").id),
        box_qpos=int(model.jnt_qposadr[box_joint]), box_dof=int(model.jnt_dofadr[box_joint]),
        tray_qpos=int(model.jnt_qposadr[tray_joint]), tray_dof=int(model.jnt_dofadr[tray_joint]),
        tray_geoms=tuple(int(model.geom(n).id) for n in TRAY_GEOMS),
        weld=int(weld),
        pallet_weld=int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_EQUALITY, "pallet")),
        grip_geom=int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "box_grip")),
        pad_geoms=tuple(int(model.geom(f"{side}/pad").id) for side in ("left", "right")),
        pad_bodies=tuple(int(model.body(f"{side}/tool").id) for side in ("left", "right")),
        box_mass=float(model.body_mass[box_body]),
        tray_origin=tuple(float(v) for v in model.body("tray").pos))


def _quat_conj(q, xp):
    return q * xp.asarray([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


def _quat_mul(a, b, xp):
    w1, x1, y1, z1 = a[0], a[1], a[2], a[3]
    w2, x2, y2, z2 = b[0], b[1], b[2], b[3]
    return xp.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
                     w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                     w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def weld_relpose(tool_position, tool_rotation, tool_quat, box_position, box_quat, xp=jnp):
    """The weld's relative pose from the bodies' current poses: ``eq_data[3:10]``.

    Single instance (numpy too: ``xp``).

    Args:
      tool_position: (3,) the tool body's origin; tool_rotation: (3, 3) its rotation;
        tool_quat: (4,) the same rotation as a quaternion (w, x, y, z).
      box_position: (3,), box_quat: (4,) the box body's pose.

    Returns:
      (7,) the box's position in the tool frame, then ``conj(q_tool) q_box``.
    """
    rel = tool_rotation.T @ (box_position - tool_position)
    quat = _quat_mul(_quat_conj(tool_quat, xp), box_quat, xp)
    return xp.concatenate([rel, quat])


def initial_qpos(model, ids: SceneIds, q_arms, box_position, tray_slide) -> np.ndarray:
    """(nq,) the episode's start: arms at ``q_arms`` (14,), the box at ``box_position`` (3,)
    level, the tray's slide at ``tray_slide``."""
    qpos = np.array(model.qpos0, dtype=float)
    qpos[list(ids.arm_qpos)] = np.asarray(q_arms, float)
    qpos[ids.box_qpos:ids.box_qpos + 3] = np.asarray(box_position, float)
    qpos[ids.box_qpos + 3:ids.box_qpos + 7] = (1.0, 0.0, 0.0, 0.0)
    qpos[ids.tray_qpos] = float(tray_slide)
    return qpos
