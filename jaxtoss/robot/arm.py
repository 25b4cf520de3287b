"""One 7-joint serial arm (KUKA LBR iiwa 7 or iiwa 14): pytree, forward kinematics, Jacobians.

The chain is the one of ``reference/setup.md`` ("Arms"): joint ``i`` sits at a fixed origin
(translation ``t_i``, rotation ``R_i`` from the URDF ``rpy``) in the frame of link ``i-1`` and
turns about its own z axis, so

    T_i(q) = T_{i-1}(q) [R_i, t_i] Rot_z(q_i),      T_0 = I (the arm's base, link 0),

and the flange frame is link 7's frame shifted by the fixed flange offset ``t_f`` (iiwa 14:
0.045 + 0.0212 m, iiwa 7: 0.045 m along z). The tool frame (a flat pad, ``reference/setup.md``
"End-effector tool") is the flange frame moved ``tool_length`` along the flange z axis, with the
flange's orientation. The Jacobians are the analytic geometric ones, [linear; angular] with the
linear part at the frame's origin: column ``i`` is ``[z_i x (p - o_i); z_i]`` for joint axis
``z_i`` through ``o_i``. They are the per-arm blocks of ``J_e`` in the paper's Eq. (1) and (4).

Everything is a pure function of ``(arm, q)``; the eager entry points check ``q`` and raise
``ValueError`` naming it. jit and vmap are the caller's (the ``Arm`` is a pytree with ``model``
static, so it can be closed over or passed as an argument). The dtype follows ``q``: float32
by default, float64 under ``jax.enable_x64(True)`` with float64 input. The kernels trace any
matrix product at ``HIGHEST`` precision (``jaxtoss._precision``), not the GPU's TF32.

Limits (``reference/setup.md`` "Limits"): position, velocity and effort are KUKA's figures.
``ddq_max`` is **an assumption**: KUKA publishes no joint acceleration limits for the iiwa. We
use 10 rad/s^2 for the heavy axes A1-A4, 15 for A5-A6 and 20 for A7, about what the drives
reach when they go from rest to their velocity limit in 0.1-0.2 s, and in the range used for
iiwa motion planning in the literature. Change them per arm with ``Arm.replace(ddq_max=...)``.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxtoss._checks import check_array, is_traced
from jaxtoss._precision import highest_precision

__all__ = [
    "ARM_MODELS",
    "DEFAULT_TOOL_LENGTH",
    "Arm",
    "ArmKinematics",
    "ChainParams",
    "chain_kinematics",
    "chain_params",
    "flange_kinematics",
    "make_arm",
    "rpy_to_matrix",
    "stack_chains",
    "tool_kinematics",
]

_HALF_PI = np.pi / 2

# reference/setup.md, "Arms": joint origins (xyz, rpy) in the parent link's frame.
_RPY = (
    (0.0, 0.0, 0.0),
    (_HALF_PI, 0.0, np.pi),
    (_HALF_PI, 0.0, np.pi),
    (_HALF_PI, 0.0, 0.0),
    (-_HALF_PI, np.pi, 0.0),
    (_HALF_PI, 0.0, 0.0),
    (-_HALF_PI, np.pi, 0.0),
)
_Q_MAX = (2.9671, 2.0944, 2.9671, 2.0944, 2.9671, 2.0944, 3.0543)
_DDQ_MAX = (10.0, 10.0, 10.0, 10.0, 15.0, 15.0, 20.0)  # assumption, see the module docstring

#: The built-in arm models, from ``reference/setup.md``; the assets are written from these.
ARM_MODELS = {
    "iiwa14": {
        "joint_xyz": (
            (0, 0, 0.1575),
            (0, 0, 0.2025),
            (0, 0.2045, 0),
            (0, 0, 0.2155),
            (0, 0.1845, 0),
            (0, 0, 0.2155),
            (0, 0.081, 0),
        ),
        "joint_rpy": _RPY,
        "flange_xyz": (0, 0, 0.045 + 0.0212),
        "q_max": _Q_MAX,
        "dq_max": (1.4835, 1.4835, 1.7453, 1.3090, 2.2689, 2.3562, 2.3562),
        "ddq_max": _DDQ_MAX,
        "effort_max": (320, 320, 176, 176, 110, 40, 40),
    },
    "iiwa7": {
        "joint_xyz": (
            (0, 0, 0.15),
            (0, 0, 0.19),
            (0, 0.21, 0),
            (0, 0, 0.19),
            (0, 0.21, 0),
            (0, 0.0607, 0.19),
            (0, 0.081, 0.0607),
        ),
        "joint_rpy": _RPY,
        "flange_xyz": (0, 0, 0.045),
        "q_max": _Q_MAX,
        "dq_max": (1.7104, 1.7104, 1.7453, 2.2689, 2.4435, 3.1416, 3.1416),
        "ddq_max": _DDQ_MAX,
        "effort_max": (176, 176, 110, 110, 110, 40, 40),
    },
}

DEFAULT_TOOL_LENGTH = 0.115  # reference/setup.md, "End-effector tool" (authors' simulation)


def rpy_to_matrix(rpy) -> np.ndarray:
    """URDF roll-pitch-yaw to a rotation matrix, ``R = Rz(yaw) Ry(pitch) Rx(roll)``.

    Single instance; batch with ``jax.vmap``.

    Args:
      rpy: (3,) roll, pitch, yaw in radians.

    Returns:
      (3, 3) float64 rotation matrix.
    """
    r, p, y = (float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


class ArmKinematics(NamedTuple):
    """Pose and geometric Jacobian of one frame of one arm.

    Attributes:
      rotation: (3, 3) frame orientation.
      position: (3,) frame origin.
      jacobian: (6, 7) [linear; angular] Jacobian of the frame origin's velocity and the frame's
        angular velocity, in the same frame as ``rotation`` and ``position``.
    """

    rotation: jax.Array
    position: jax.Array
    jacobian: jax.Array


@dataclasses.dataclass(frozen=True)
class Arm:
    """A 7-joint serial arm with z-axis revolute joints (a pytree; ``model`` is static).

    Build one with :func:`make_arm` (built-in parameters) or the loaders in
    ``jaxtoss.robot.loaders`` (MJCF through mujoco, URDF through pytorch-kinematics).

    Attributes:
      model: "iiwa7" or "iiwa14" (static).
      base_position: (3,) base (link 0) origin in the world frame.
      base_rotation: (3, 3) base orientation in the world frame.
      joint_translation: (7, 3) origin of joint i in the frame of link i-1.
      joint_rotation: (7, 3, 3) orientation of joint i's frame (at q_i = 0) in link i-1's frame.
      flange_translation: (3,) flange origin in link 7's frame (same orientation as link 7).
      tool_length: () pad distance beyond the flange along flange z.
      q_min, q_max: (7,) joint position limits (rad).
      dq_max: (7,) joint velocity limits (rad/s).
      ddq_max: (7,) joint acceleration limits (rad/s^2; an assumption, see the module docstring).
      effort_max: (7,) joint torque limits (Nm).
    """

    model: str
    base_position: jax.Array
    base_rotation: jax.Array
    joint_translation: jax.Array
    joint_rotation: jax.Array
    flange_translation: jax.Array
    tool_length: jax.Array
    q_min: jax.Array
    q_max: jax.Array
    dq_max: jax.Array
    ddq_max: jax.Array
    effort_max: jax.Array

    def replace(self, **changes) -> Arm:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    # -- frames in the base frame ------------------------------------------------------------

    def flange_pose(self, q) -> tuple[jax.Array, jax.Array]:
        """Flange frame (end of link 7) in the arm's base frame.

        Single instance; batch with ``jax.vmap``.

        Args:
          q: (7,) joint angles.

        Returns:
          ``(R, p)``: (3, 3) rotation and (3,) position.
        """
        k = _flange_kinematics_jit(self, _check_q(q, "q", 7))
        return k.rotation, k.position

    def flange_jacobian(self, q) -> jax.Array:
        """Geometric Jacobian of the flange frame in the base frame.

        Single instance; batch with ``jax.vmap``.

        Args:
          q: (7,) joint angles.

        Returns:
          (6, 7) [linear velocity of the flange origin; angular velocity].
        """
        return _flange_kinematics_jit(self, _check_q(q, "q", 7)).jacobian

    # -- tool frame in the world frame -------------------------------------------------------

    def tool_pose(self, q) -> tuple[jax.Array, jax.Array]:
        """Tool (pad) frame in the world frame.

        Single instance; batch with ``jax.vmap``.

        Args:
          q: (7,) joint angles.

        Returns:
          ``(R, p)``: (3, 3) rotation and (3,) position.
        """
        k = _tool_kinematics_jit(self, _check_q(q, "q", 7))
        return k.rotation, k.position

    def tool_jacobian(self, q) -> jax.Array:
        """Geometric Jacobian of the tool frame in the world frame.

        Single instance; batch with ``jax.vmap``.

        Args:
          q: (7,) joint angles.

        Returns:
          (6, 7) [linear velocity of the tool point; angular velocity], world axes.
        """
        return _tool_kinematics_jit(self, _check_q(q, "q", 7)).jacobian

    def link_points(self, q) -> jax.Array:
        """Points of the arm's link polyline in the world frame (for drawing).

        Single instance; batch with ``jax.vmap``.

        Args:
          q: (7,) joint angles.

        Returns:
          (10, 3): base, joints 1-7 (frame origins), flange, tool point.
        """
        return _link_points_jit(self, _check_q(q, "q", 7))


jax.tree_util.register_dataclass(
    Arm,
    data_fields=[f.name for f in dataclasses.fields(Arm) if f.name != "model"],
    meta_fields=["model"],
)


def make_arm(
    model: str = "iiwa14",
    *,
    base_position=(0.0, 0.0, 0.0),
    base_rotation=None,
    tool_length: float = DEFAULT_TOOL_LENGTH,
) -> Arm:
    """An ``Arm`` with the built-in parameters of ``reference/setup.md``.

    Args:
      model: "iiwa7" or "iiwa14".
      base_position: (3,) base origin in the world frame.
      base_rotation: (3, 3) base orientation in the world frame; identity when None.
      tool_length: pad distance beyond the flange (m).

    Raises:
      ValueError: unknown model, or a malformed base pose.
    """
    if model not in ARM_MODELS:
        raise ValueError(f"model: expected one of {sorted(ARM_MODELS)}, got {model!r}")
    spec = ARM_MODELS[model]
    q_max = np.asarray(spec["q_max"], dtype=np.float64)
    return Arm(
        model=model,
        base_position=_as_float64("base_position", base_position, (3,)),
        base_rotation=_as_float64(
            "base_rotation", np.eye(3) if base_rotation is None else base_rotation, (3, 3)
        ),
        joint_translation=np.asarray(spec["joint_xyz"], dtype=np.float64),
        joint_rotation=np.stack([rpy_to_matrix(rpy) for rpy in spec["joint_rpy"]]),
        flange_translation=np.asarray(spec["flange_xyz"], dtype=np.float64),
        tool_length=_as_float64("tool_length", tool_length, ()),
        q_min=-q_max,
        q_max=q_max,
        dq_max=np.asarray(spec["dq_max"], dtype=np.float64),
        ddq_max=np.asarray(spec["ddq_max"], dtype=np.float64),
        effort_max=np.asarray(spec["effort_max"], dtype=np.float64),
    )


# -- pure kernels (no checks; jit/vmap-able) ---------------------------------------------------


def _float_dtype(q):
    q = jnp.asarray(q)
    return q.dtype if jnp.issubdtype(q.dtype, jnp.floating) else jnp.result_type(float)


class ChainParams(NamedTuple):
    """The numbers of an ``Arm`` that its kinematics read; leaves may carry a leading axis
    (``stack_chains``) so that both arms of a ``DualArm`` run as one batched computation."""

    base_rotation: jax.Array
    base_position: jax.Array
    joint_translation: jax.Array
    joint_rotation: jax.Array
    flange_translation: jax.Array
    tool_length: jax.Array


def chain_params(arm: Arm) -> ChainParams:
    """The kinematic parameters of ``arm``."""
    return ChainParams(*(getattr(arm, name) for name in ChainParams._fields))


def stack_chains(arms) -> ChainParams:
    """Kinematic parameters of several arms stacked on a leading axis."""
    return jax.tree.map(lambda *x: jnp.stack(x), *(chain_params(a) for a in arms))


def _compose(t: jax.Array, m: jax.Array) -> jax.Array:
    """(..., 3, 4) rigid transforms [R | p]: ``t * m``.

    Written as broadcast products, not ``@``: XLA fuses these into one kernel per joint,
    while each tiny ``dot`` is a kernel launch of its own (slower per call on a CPU;
    docs/robot.md).
    """
    last = jnp.asarray([0.0, 0.0, 0.0, 1.0], t.dtype)
    out = t[..., :, 3:4] * last
    for k in range(3):
        out = out + t[..., :, k : k + 1] * m[..., k : k + 1, :]
    return out


@highest_precision
def chain_kinematics(params: ChainParams, q, *, tool: bool, world: bool) -> ArmKinematics:
    """Pose and geometric Jacobian of the flange or tool frame (pure, unchecked).

    Broadcasts over leading batch dimensions: leaves of ``params`` and ``q`` may carry the
    same leading axes (e.g. two stacked arms, ``stack_chains``).

    Args:
      params: the chain (``chain_params`` / ``stack_chains``).
      q: (..., 7) joint angles.
      tool: the tool frame (else the flange frame).
      world: in the world frame (else the base frame).

    Returns:
      ``ArmKinematics`` with (..., 3, 3), (..., 3), (..., 6, 7) entries.
    """
    dtype = _float_dtype(q)
    q = jnp.asarray(q, dtype)
    p = ChainParams(*(jnp.asarray(x, dtype) for x in params))
    c, s = jnp.cos(q)[..., None], jnp.sin(q)[..., None]  # (..., 7, 1)
    x, y, z = p.joint_rotation[..., 0], p.joint_rotation[..., 1], p.joint_rotation[..., 2]
    # [R_i Rz(q_i) | t_i] for all joints at once: (..., 7, 3, 4)
    local = jnp.stack([x * c + y * s, y * c - x * s, z, p.joint_translation], axis=-1)
    if world:
        frame = jnp.concatenate([p.base_rotation, p.base_position[..., None]], axis=-1)
    else:
        frame = jnp.broadcast_to(jnp.eye(3, 4, dtype=dtype), local.shape[:-3] + (3, 4))
    frames = []
    for i in range(7):
        frame = _compose(frame, local[..., i, :, :])
        frames.append(frame)
    offset = p.flange_translation
    if tool:
        offset = offset + p.tool_length[..., None] * jnp.asarray([0.0, 0.0, 1.0], dtype)
    rot = frame[..., :, :3]
    point = frame[..., :, 3] + jnp.sum(rot * offset[..., None, :], axis=-1)
    axes = jnp.stack([f[..., :, 2] for f in frames], axis=-1)  # (..., 3, 7)
    d = point[..., :, None] - jnp.stack([f[..., :, 3] for f in frames], axis=-1)
    linear = jnp.stack(
        [
            axes[..., 1, :] * d[..., 2, :] - axes[..., 2, :] * d[..., 1, :],
            axes[..., 2, :] * d[..., 0, :] - axes[..., 0, :] * d[..., 2, :],
            axes[..., 0, :] * d[..., 1, :] - axes[..., 1, :] * d[..., 0, :],
        ],
        axis=-2,
    )
    return ArmKinematics(rot, point, jnp.concatenate([linear, axes], axis=-2))


def flange_kinematics(arm: Arm, q) -> ArmKinematics:
    """Flange pose and Jacobian in the base frame (pure, unchecked).

    Single instance; batch with ``jax.vmap``.

    Args:
      arm: the arm.
      q: (7,) joint angles.

    Returns:
      ``ArmKinematics`` with (3, 3), (3,), (6, 7) entries in the base frame.
    """
    return chain_kinematics(chain_params(arm), q, tool=False, world=False)


def tool_kinematics(arm: Arm, q) -> ArmKinematics:
    """Tool pose and Jacobian in the world frame (pure, unchecked).

    Single instance; batch with ``jax.vmap``.

    Args:
      arm: the arm.
      q: (7,) joint angles.

    Returns:
      ``ArmKinematics`` with (3, 3), (3,), (6, 7) entries in the world frame.
    """
    return chain_kinematics(chain_params(arm), q, tool=True, world=True)


# The methods call these: one compiled kernel per model and dtype, so eager calls are fast;
# inside a caller's jit or vmap they simply inline.
_flange_kinematics_jit = jax.jit(flange_kinematics)
_tool_kinematics_jit = jax.jit(tool_kinematics)


# -- eager checks ------------------------------------------------------------------------------


@jax.jit
@highest_precision
def _link_points_jit(arm: Arm, q):
    dtype = _float_dtype(q)
    rot = jnp.asarray(arm.base_rotation, dtype)
    pos = jnp.asarray(arm.base_position, dtype)
    points = [pos]
    for i in range(7):  # joint i's frame is T_{i-1} [R_i Rz(q_i) | t_i]
        c, s = jnp.cos(q[i]), jnp.sin(q[i])
        rz = jnp.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype)
        pos = pos + rot @ jnp.asarray(arm.joint_translation[i], dtype)
        rot = rot @ jnp.asarray(arm.joint_rotation[i], dtype) @ rz
        points.append(pos)
    flange = pos + rot @ jnp.asarray(arm.flange_translation, dtype)
    tool = flange + jnp.asarray(arm.tool_length, dtype) * rot[:, 2]
    return jnp.stack(points + [flange, tool])


def _check_q(q, name: str, n: int):
    """Check a joint vector: exact shape (n,) always (static), finiteness when eager."""
    shape = jnp.shape(q)
    if shape != (n,):
        raise ValueError(
            f"{name}: expected shape ({n},), got {shape}"
            + ("; batch with jax.vmap" if len(shape) > 1 and shape[-1] == n else "")
        )
    if not is_traced(q):
        check_array(name, q, last_dims=(n,))
    return q


def _as_float64(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    check_array(name, value, last_dims=shape)
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
    return arr
