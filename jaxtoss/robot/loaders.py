"""Build an ``Arm`` from a robot description file: MJCF through mujoco, URDF through
pytorch-kinematics.

Both loaders read the same things: the fixed joint origins of the 7 z-axis revolute joints
(the chain of ``reference/setup.md``, "Arms"), the flange and tool frames, and the position /
velocity / effort limits, and return the same ``Arm`` as :func:`jaxtoss.robot.make_arm` for the
shipped files (to float64 round-off; tested).

* MJCF (``load_arm_mjcf``): joints ``{prefix}joint1..7`` (hinges, axis z, at their body's
  origin), sites ``{prefix}flange`` and ``{prefix}tool``, joint ``actuatorfrcrange`` (or the
  joint's actuator ``ctrlrange`` x gear) for the effort limits, and ``<custom>`` entries
  ``{prefix}dq_max`` (required: MJCF has no velocity limit), ``{prefix}ddq_max`` (optional; the
  built-in assumption otherwise) and the text ``{prefix}model``. Works on a single-arm file and
  on the dual-arm scene (``prefix="left/"``), where the base pose comes from the scene.
* URDF (``load_arm_urdf``, needs the ``urdf`` extra): the URDF must be a serial chain (every
  link has at most one child joint) with exactly 7 revolute joints, all with ``<limit>``
  (lower < upper, velocity, effort). pytorch-kinematics 0.10 parses the file and gives the
  chain and limits; the joint origins are taken in float64 from its parsed URDF, because its
  ``Chain`` stores them after a float32 roll-pitch-yaw conversion (errors ~1e-7).

Errors: a missing file raises ``FileNotFoundError`` and a corrupt one ``ValueError``, both
naming the file; a description that does not fit the model above raises ``ValueError`` saying
what is wrong.
"""

from __future__ import annotations

import os
import pathlib

import numpy as np

from jaxtoss.robot.arm import ARM_MODELS, DEFAULT_TOOL_LENGTH, Arm, rpy_to_matrix

__all__ = ["load_arm_mjcf", "load_arm_urdf", "load_mjcf_model"]

_N = 7
_TOL = 1e-9  # geometric tolerance for "axis is z", "frame has no rotation", ...


def load_arm_mjcf(
    source,
    *,
    prefix: str = "",
    model: str | None = None,
    tool_length: float | None = None,
    base_position=None,
    base_rotation=None,
) -> Arm:
    """An ``Arm`` from an MJCF file (or a compiled ``mujoco.MjModel``).

    Args:
      source: path of the MJCF file, or a ``mujoco.MjModel``.
      prefix: name prefix of the arm's elements (e.g. "left/" in the dual-arm scene).
      model: "iiwa7" or "iiwa14"; read from the text ``{prefix}model`` when None.
      tool_length: pad distance beyond the flange; from the ``{prefix}tool`` site when None.
      base_position: (3,) override of the base position (else the model's, at q = 0).
      base_rotation: (3, 3) override of the base orientation.

    Returns:
      The arm.

    Raises:
      FileNotFoundError: no file at ``source``.
      ValueError: the file does not load, or does not describe a 7-joint z-axis chain.
    """
    import mujoco

    m = load_mjcf_model(source)
    name = "<MjModel>" if isinstance(source, mujoco.MjModel) else str(source)

    def obj_id(kind, label):
        idx = mujoco.mj_name2id(m, kind, prefix + label)
        return None if idx < 0 else idx

    joints = []
    for i in range(1, _N + 1):
        j = obj_id(mujoco.mjtObj.mjOBJ_JOINT, f"joint{i}")
        if j is None:
            raise ValueError(f"{name}: no joint named {prefix}joint{i}")
        if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
            raise ValueError(f"{name}: {prefix}joint{i} is not a hinge")
        if not np.allclose(m.jnt_axis[j], [0, 0, 1], atol=_TOL):
            raise ValueError(f"{name}: {prefix}joint{i} axis must be z, got {m.jnt_axis[j]}")
        if not np.allclose(m.jnt_pos[j], 0, atol=_TOL):
            raise ValueError(f"{name}: {prefix}joint{i} must sit at its body's origin")
        if m.qpos0[m.jnt_qposadr[j]] != 0:
            raise ValueError(f"{name}: {prefix}joint{i} must have ref = 0")
        if not m.jnt_limited[j]:
            raise ValueError(f"{name}: {prefix}joint{i} has no range (position limits)")
        joints.append(j)
    bodies = [int(m.jnt_bodyid[j]) for j in joints]
    for i in range(1, _N):
        _check_serial_mjcf(m, name, bodies[i - 1], bodies[i], f"{prefix}joint{i + 1}")
    base_body = int(m.body_parentid[bodies[0]])

    sites = {}
    for label in ("flange", "tool"):
        s = obj_id(mujoco.mjtObj.mjOBJ_SITE, label)
        if s is None:
            raise ValueError(f"{name}: no site named {prefix}{label}")
        sites[label] = s

    # Frames at q = 0 (the arm's joints at zero, everything else at qpos0).
    data = mujoco.MjData(m)
    data.qpos[:] = m.qpos0
    data.qpos[[m.jnt_qposadr[j] for j in joints]] = 0.0
    mujoco.mj_kinematics(m, data)

    def body_frame(b):
        return data.xmat[b].reshape(3, 3).copy(), data.xpos[b].copy()

    def site_frame(s):
        return data.site_xmat[s].reshape(3, 3).copy(), data.site_xpos[s].copy()

    frames = [body_frame(base_body)] + [body_frame(b) for b in bodies]
    rel = [_relative(frames[i], frames[i + 1]) for i in range(_N)]
    r_flange, t_flange = _relative(frames[-1], site_frame(sites["flange"]))
    if not np.allclose(r_flange, np.eye(3), atol=_TOL):
        raise ValueError(f"{name}: site {prefix}flange must have link 7's orientation")
    length = _tool_offset(name, _relative(site_frame(sites["flange"]), site_frame(sites["tool"])))

    effort = []
    for i, j in enumerate(joints):
        if m.jnt_actfrclimited[j]:
            effort.append(float(m.jnt_actfrcrange[j][1]))
            continue
        acts = [
            a
            for a in range(m.nu)
            if m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT and m.actuator_trnid[a][0] == j
        ]
        if not acts or not m.actuator_ctrllimited[acts[0]]:
            raise ValueError(f"{name}: no effort limit for {prefix}joint{i + 1}")
        effort.append(float(m.actuator_ctrlrange[acts[0]][1] * abs(m.actuator_gear[acts[0]][0])))

    def numeric(label):
        idx = obj_id(mujoco.mjtObj.mjOBJ_NUMERIC, label)
        if idx is None:
            return None
        values = m.numeric_data[m.numeric_adr[idx] : m.numeric_adr[idx] + m.numeric_size[idx]]
        if values.shape != (_N,):
            raise ValueError(f"{name}: custom numeric {prefix}{label} must have 7 values")
        return np.array(values, dtype=np.float64)

    if model is None:
        idx = obj_id(mujoco.mjtObj.mjOBJ_TEXT, "model")
        if idx is None:
            raise ValueError(f"{name}: no custom text {prefix}model; pass model=")
        raw = m.text_data[m.text_adr[idx] : m.text_adr[idx] + m.text_size[idx]]
        model = bytes(raw).rstrip(b"\x00").decode()
    dq_max = numeric("dq_max")
    if dq_max is None:
        raise ValueError(f"{name}: no joint velocity limits (custom numeric {prefix}dq_max)")
    ddq_max = numeric("ddq_max")

    base = frames[0]
    return _assemble(
        name,
        model,
        rel=rel,
        flange=t_flange,
        tool_length=length if tool_length is None else tool_length,
        q_range=np.array([m.jnt_range[j] for j in joints], dtype=np.float64),
        dq_max=dq_max,
        ddq_max=ddq_max,
        effort=np.array(effort),
        base=(base[1] if base_position is None else base_position,
              base[0] if base_rotation is None else base_rotation),
    )


def load_arm_urdf(
    path,
    *,
    model: str | None = None,
    flange_link: str = "flange",
    tool_link: str | None = "tool",
    tool_length: float | None = None,
    base_position=(0.0, 0.0, 0.0),
    base_rotation=None,
    ddq_max=None,
) -> Arm:
    """An ``Arm`` from a serial-chain URDF, through pytorch-kinematics (the ``urdf`` extra).

    Args:
      path: URDF file.
      model: "iiwa7" or "iiwa14"; the URDF's robot name when None.
      flange_link: the link whose frame is the flange (fixed to link 7, same orientation).
      tool_link: link at the pad face; None (or absent from the file) to use ``tool_length``.
      tool_length: pad distance beyond the flange; from ``tool_link`` when None, else the
        default 0.115 m.
      base_position: (3,) base position in the world frame (a URDF has no world placement).
      base_rotation: (3, 3) base orientation in the world frame; identity when None.
      ddq_max: (7,) acceleration limits (URDF has none); the built-in assumption when None.

    Returns:
      The arm.

    Raises:
      FileNotFoundError: no file at ``path``.
      ImportError: pytorch-kinematics is not installed.
      ValueError: a corrupt file, not a serial chain, not 7 z-axis revolute joints, or missing
        joint limits.
    """
    name = str(path)
    _require_file(path)
    try:
        import pytorch_kinematics as pk
        from pytorch_kinematics.urdf_parser_py.urdf import URDF
    except ImportError as err:  # pragma: no cover - depends on the install
        raise ImportError(
            "load_arm_urdf needs pytorch-kinematics: pip install 'jaxtoss[urdf]'"
        ) from err
    text = pathlib.Path(path).read_text()
    try:
        robot = URDF.from_xml_string(text)
        chain = pk.build_chain_from_urdf(text)
    except Exception as err:
        raise ValueError(f"{name}: not a valid URDF: {err}") from err

    # Serial chain: every frame of the tree has at most one child.
    frames, frame = [], chain._root
    while True:
        frames.append(frame)
        if len(frame.children) > 1:
            kids = ", ".join(c.name for c in frame.children)
            raise ValueError(
                f"{name}: not a serial chain: link {frame.name!r} has {len(frame.children)} "
                f"child links ({kids})"
            )
        if not frame.children:
            break
        frame = frame.children[0]
    if len(robot.joints) != len(frames) - 1:
        raise ValueError(f"{name}: not a serial chain: joints outside the tree from the root")
    joint_by_name = {j.name: j for j in robot.joints}
    links = [f.name for f in frames]

    revolute = [f for f in frames[1:] if f.joint.joint_type != "fixed"]
    if len(revolute) != _N or any(joint_by_name[f.joint.name].type != "revolute" for f in revolute):
        kinds = [joint_by_name[f.joint.name].type for f in frames[1:]]
        raise ValueError(f"{name}: expected 7 revolute joints (and fixed ones), got {kinds}")
    q_range, dq_max, effort = [], [], []
    for f in revolute:
        j = joint_by_name[f.joint.name]
        if not np.allclose(j.axis if j.axis is not None else [1, 0, 0], [0, 0, 1], atol=_TOL):
            raise ValueError(f"{name}: joint {j.name!r} axis must be z, got {j.axis}")
        lim = j.limit
        if lim is None or lim.lower is None or lim.upper is None or not lim.lower < lim.upper:
            raise ValueError(
                f"{name}: joint {j.name!r} lacks joint limits (<limit lower= upper= ...>)"
            )
        if not lim.velocity or not lim.effort:
            raise ValueError(
                f"{name}: joint {j.name!r} lacks velocity or effort limits in <limit>"
            )
        q_range.append((lim.lower, lim.upper))
        dq_max.append(lim.velocity)
        effort.append(lim.effort)

    def origin(frame):
        o = joint_by_name[frame.joint.name].origin
        xyz = np.zeros(3) if o is None or o.xyz is None else np.asarray(o.xyz, dtype=np.float64)
        rpy = np.zeros(3) if o is None or o.rpy is None else o.rpy
        return rpy_to_matrix(rpy), xyz

    # Compose fixed joints into the next revolute origin (or the flange / tool offsets).
    rel, acc = [], (np.eye(3), np.zeros(3))
    for f in frames[1:]:
        acc = _compose(acc, origin(f))
        if f.joint.joint_type != "fixed":
            rel.append(acc)
            acc = (np.eye(3), np.zeros(3))
        if len(rel) == _N and f.name == flange_link:
            break
    if flange_link not in links[links.index(revolute[-1].name) :]:
        raise ValueError(f"{name}: no flange link {flange_link!r} after the last joint")
    r_flange, t_flange = acc
    if not np.allclose(r_flange, np.eye(3), atol=_TOL):
        raise ValueError(f"{name}: link {flange_link!r} must have link 7's orientation")
    if tool_length is None:
        if tool_link is not None and tool_link in links[links.index(flange_link) :]:
            acc = (np.eye(3), np.zeros(3))
            for f in frames[links.index(flange_link) + 1 : links.index(tool_link) + 1]:
                acc = _compose(acc, origin(f))
            tool_length = _tool_offset(name, acc)
        else:
            tool_length = DEFAULT_TOOL_LENGTH
    if model is None:
        model = robot.name
    return _assemble(
        name,
        model,
        rel=rel,
        flange=t_flange,
        tool_length=tool_length,
        q_range=np.array(q_range, dtype=np.float64),
        dq_max=np.array(dq_max, dtype=np.float64),
        ddq_max=ddq_max,
        effort=np.array(effort, dtype=np.float64),
        base=(base_position, np.eye(3) if base_rotation is None else base_rotation),
    )


# -- shared helpers ----------------------------------------------------------------------------


def load_mjcf_model(source):
    """A compiled ``mujoco.MjModel`` from an MJCF path (or the model itself).

    Raises:
      FileNotFoundError: no file at ``source``; ValueError: MuJoCo cannot load it. Both name
      the file.
    """
    import mujoco

    if isinstance(source, mujoco.MjModel):
        return source
    _require_file(source)
    try:
        return mujoco.MjModel.from_xml_path(os.fspath(source))
    except Exception as err:  # mujoco raises ValueError with the parser's message
        raise ValueError(f"{source}: MuJoCo cannot load this MJCF: {err}") from err


def _require_file(path):
    if not pathlib.Path(path).is_file():
        raise FileNotFoundError(f"robot description file not found: {path}")


def _relative(parent, child):
    """Pose of ``child`` in ``parent``; both (R, p) in a common frame."""
    (r0, p0), (r1, p1) = parent, child
    return r0.T @ r1, r0.T @ (p1 - p0)


def _compose(a, b):
    (r0, p0), (r1, p1) = a, b
    return r0 @ r1, p0 + r0 @ p1


def _tool_offset(name, rel) -> float:
    r, p = rel
    if not (np.allclose(r, np.eye(3), atol=_TOL) and np.allclose(p[:2], 0, atol=_TOL)):
        raise ValueError(f"{name}: the tool frame must lie on the flange z axis, unrotated")
    return float(p[2])


def _check_serial_mjcf(m, name, parent_body, body, joint_label):
    b = int(m.body_parentid[body])
    if m.body_jntnum[body] != 1:
        raise ValueError(f"{name}: not a serial chain: {joint_label}'s body has other joints")
    while b != parent_body:
        if b == 0 or m.body_jntnum[b] != 0:
            raise ValueError(f"{name}: not a serial chain at {joint_label}")
        b = int(m.body_parentid[b])


def _assemble(name, model, *, rel, flange, tool_length, q_range, dq_max, ddq_max, effort, base):
    if model not in ARM_MODELS:
        raise ValueError(f"{name}: unknown arm model {model!r}; expected one of "
                         f"{sorted(ARM_MODELS)}")
    ddq = ARM_MODELS[model]["ddq_max"] if ddq_max is None else ddq_max
    return Arm(
        model=model,
        base_position=np.asarray(base[0], dtype=np.float64).reshape(3),
        base_rotation=np.asarray(base[1], dtype=np.float64).reshape(3, 3),
        joint_translation=np.stack([p for _, p in rel]),
        joint_rotation=np.stack([r for r, _ in rel]),
        flange_translation=np.asarray(flange, dtype=np.float64),
        tool_length=np.asarray(float(tool_length), dtype=np.float64),
        q_min=q_range[:, 0].copy(),
        q_max=q_range[:, 1].copy(),
        dq_max=np.asarray(dq_max, dtype=np.float64),
        ddq_max=np.asarray(ddq, dtype=np.float64),
        effort_max=np.asarray(effort, dtype=np.float64),
    )
