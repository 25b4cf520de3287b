"""The dual-arm robot: two ``Arm``s (left first), their tool kinematics and the bimanual grasp.

Frames (``reference/setup.md``, "Frames"): world = dual-arm frame, midway between the bases,
x forward, z up; by default the left arm (base at y = +0.51) is an iiwa 7 and the right one
(y = -0.51) an iiwa 14, both facing +x, tools 0.115 m beyond the flanges. The joint vector is
``q`` (14,), left arm first. ``J_e`` (12, 14) is block-diagonal (Eq. 1); the grasp quantities
``G_o``, ``J_o`` and ``J_c`` are those of Eq. (3)-(4) (see ``jaxtoss.robot.grasp``), with the
object frame at the midpoint of the two tool points.

Methods are pure (jit-able, the ``DualArm`` may be closed over or passed as a pytree); the
eager calls check ``q`` and raise ``ValueError`` naming it. Batch with ``jax.vmap``.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxtoss._precision import highest_precision
from jaxtoss.resources import asset_path
from jaxtoss.robot.arm import DEFAULT_TOOL_LENGTH, Arm, _check_q, chain_kinematics, stack_chains
from jaxtoss.robot.grasp import grasp_jacobians, grasp_matrix, object_pose_from_tools
from jaxtoss.robot.loaders import load_arm_mjcf, load_mjcf_model

__all__ = [
    "DEFAULT_BASE_POSITIONS",
    "DualArm",
    "GraspKinematics",
    "ToolKinematics",
    "dual_grasp_kinematics",
    "dual_tool_kinematics",
]

#: (2, 3) default base positions, left first (reference/setup.md, "Frames").
DEFAULT_BASE_POSITIONS = ((0.0, 0.51, 0.0), (0.0, -0.51, 0.0))


class ToolKinematics(NamedTuple):
    """Both tools' poses and Jacobians, world frame, left first.

    Attributes:
      rotation: (2, 3, 3) tool orientations.
      position: (2, 3) tool points.
      jacobian: (2, 6, 7) per-arm [linear; angular] tool Jacobians.
    """

    rotation: jax.Array
    position: jax.Array
    jacobian: jax.Array


class GraspKinematics(NamedTuple):
    """Everything about the bimanual grasp at one ``q`` (Eq. 3-4).

    Attributes:
      tools: the ``ToolKinematics``.
      object_rotation: (3, 3) object frame orientation.
      object_position: (3,) object frame origin (midpoint of the tool points).
      jac_e: (12, 14) block-diagonal tool Jacobian ``J_e``.
      grasp: (6, 12) grasp matrix ``G_o``.
      jac_o: (6, 14) object Jacobian ``J_o``.
      jac_c: (12, 14) contact-constraint Jacobian ``J_c``.
    """

    tools: ToolKinematics
    object_rotation: jax.Array
    object_position: jax.Array
    jac_e: jax.Array
    grasp: jax.Array
    jac_o: jax.Array
    jac_c: jax.Array


@dataclasses.dataclass(frozen=True)
class DualArm:
    """Two arms, left first (a pytree).

    Attributes:
      arms: ``(left, right)`` ``Arm``s with their bases placed in the world frame.
    """

    arms: tuple[Arm, Arm]

    @property
    def left(self) -> Arm:
        return self.arms[0]

    @property
    def right(self) -> Arm:
        return self.arms[1]

    @property
    def q_min(self) -> np.ndarray:
        """(14,) lower joint limits, left arm first."""
        return np.concatenate([np.asarray(a.q_min) for a in self.arms])

    @property
    def q_max(self) -> np.ndarray:
        """(14,) upper joint limits, left arm first."""
        return np.concatenate([np.asarray(a.q_max) for a in self.arms])

    @property
    def dq_max(self) -> np.ndarray:
        """(14,) joint velocity limits, left arm first."""
        return np.concatenate([np.asarray(a.dq_max) for a in self.arms])

    # -- construction --------------------------------------------------------------------------

    @classmethod
    def default(
        cls,
        left: str = "iiwa7",
        right: str = "iiwa14",
        *,
        base_positions=DEFAULT_BASE_POSITIONS,
        tool_length: float = DEFAULT_TOOL_LENGTH,
    ) -> DualArm:
        """The dual arm of the shipped assets (``assets/iiwa7.xml``, ``assets/iiwa14.xml``).

        Args:
          left: model of the left arm (base at +y), "iiwa7" or "iiwa14".
          right: model of the right arm.
          base_positions: (2, 3) base positions, left first; both bases face +x.
          tool_length: pad distance beyond each flange (m).
        """
        base = np.asarray(base_positions, dtype=np.float64)
        if base.shape != (2, 3):
            raise ValueError(f"base_positions: expected shape (2, 3), got {base.shape}")
        arms = tuple(
            _shipped_arm(model).replace(
                base_position=base[i], tool_length=np.asarray(float(tool_length))
            )
            for i, model in enumerate((left, right))
        )
        return cls(arms)

    @classmethod
    def from_config(cls, cfg: Mapping) -> DualArm:
        """From a mapping like ``configs/robot/default.yaml`` (keys ``left``, ``right``,
        ``base_positions``, ``tool_length``; missing keys take the defaults)."""
        return cls.default(
            cfg.get("left", "iiwa7"),
            cfg.get("right", "iiwa14"),
            base_positions=cfg.get("base_positions", DEFAULT_BASE_POSITIONS),
            tool_length=cfg.get("tool_length", DEFAULT_TOOL_LENGTH),
        )

    @classmethod
    def from_mjcf(cls, source=None, prefixes: tuple[str, str] = ("left/", "right/")) -> DualArm:
        """From a dual-arm scene (default: ``assets/dual_arm_scene.xml``) or its ``MjModel``.

        Args:
          source: MJCF path or ``mujoco.MjModel``; the shipped scene when None.
          prefixes: name prefixes of the left and right arms.
        """
        model = load_mjcf_model(asset_path("dual_arm_scene.xml") if source is None else source)
        return cls(tuple(load_arm_mjcf(model, prefix=p) for p in prefixes))

    # -- kinematics ----------------------------------------------------------------------------

    def tool_kinematics(self, q) -> ToolKinematics:
        """Both tools' poses and Jacobians in the world frame.

        Args:
          q: (14,) joint angles, left arm first.
        """
        return _tool_kinematics_jit(self, _check_q(q, "q", 14))

    def tool_poses(self, q) -> tuple[jax.Array, jax.Array]:
        """Tool frames in the world frame.

        Args:
          q: (14,) joint angles, left arm first.

        Returns:
          ``(R, p)``: (2, 3, 3) and (2, 3), left first.
        """
        k = self.tool_kinematics(q)
        return k.rotation, k.position

    def tool_jacobians(self, q) -> jax.Array:
        """Per-arm tool Jacobians.

        Args:
          q: (14,) joint angles, left arm first.

        Returns:
          (2, 6, 7) [linear; angular] Jacobians in the world frame, left first.
        """
        return self.tool_kinematics(q).jacobian

    def end_effector_jacobian(self, q) -> jax.Array:
        """Block-diagonal ``J_e`` of Eq. (1).

        Args:
          q: (14,) joint angles, left arm first.

        Returns:
          (12, 14) ``[[J_L, 0], [0, J_R]]``.
        """
        return _block_diag(self.tool_kinematics(q).jacobian)

    def grasp_kinematics(self, q) -> GraspKinematics:
        """Tool kinematics, object frame, ``G_o``, ``J_o`` and ``J_c`` at once (Eq. 3-4).

        Args:
          q: (14,) joint angles, left arm first.
        """
        return _grasp_kinematics_jit(self, _check_q(q, "q", 14))

    def object_pose(self, q) -> tuple[jax.Array, jax.Array]:
        """Object frame of the grasp (midpoint of the tool points, see ``grasp``).

        Args:
          q: (14,) joint angles, left arm first.

        Returns:
          ``(R_o, p_o)``: (3, 3) and (3,).
        """
        tools = self.tool_kinematics(q)
        return object_pose_from_tools(tools.rotation, tools.position)

    def grasp_matrix(self, q) -> jax.Array:
        """(6, 12) bimanual grasp matrix ``G_o`` (Eq. 3) at ``q`` (14,)."""
        return self.grasp_kinematics(q).grasp

    def object_jacobian(self, q) -> jax.Array:
        """(6, 14) object Jacobian ``J_o = (G_o^+)^T J_e`` (Eq. 4) at ``q`` (14,)."""
        return self.grasp_kinematics(q).jac_o

    def contact_jacobian(self, q) -> jax.Array:
        """(12, 14) contact Jacobian ``J_c = (I - G_o^+ G_o)^T J_e`` (Eq. 4) at ``q`` (14,)."""
        return self.grasp_kinematics(q).jac_c


jax.tree_util.register_dataclass(DualArm, data_fields=["arms"], meta_fields=[])


@highest_precision
def dual_tool_kinematics(robot: DualArm, q: jax.Array) -> ToolKinematics:
    """Both tools' poses and Jacobians (pure, unchecked; see ``DualArm.tool_kinematics``).

    Args:
      robot: the dual arm.
      q: (14,) joint angles, left arm first.
    """
    q = jnp.reshape(jnp.asarray(q), (2, 7))
    return ToolKinematics(*chain_kinematics(stack_chains(robot.arms), q, tool=True, world=True))


@highest_precision
def dual_grasp_kinematics(robot: DualArm, q: jax.Array) -> GraspKinematics:
    """Grasp kinematics (pure, unchecked; see ``DualArm.grasp_kinematics``).

    Args:
      robot: the dual arm.
      q: (14,) joint angles, left arm first.
    """
    tools = dual_tool_kinematics(robot, q)
    r_o, p_o = object_pose_from_tools(tools.rotation, tools.position)
    jac_e = _block_diag(tools.jacobian)
    grasp = grasp_matrix(tools.position, p_o)
    jac_o, jac_c = grasp_jacobians(grasp, jac_e)
    return GraspKinematics(tools, r_o, p_o, jac_e, grasp, jac_o, jac_c)


_tool_kinematics_jit = jax.jit(dual_tool_kinematics)
_grasp_kinematics_jit = jax.jit(dual_grasp_kinematics)


def _block_diag(jacs: jax.Array) -> jax.Array:
    """(2, 6, 7) -> (12, 14) block diagonal."""
    zero = jnp.zeros_like(jacs[0])
    return jnp.block([[jacs[0], zero], [zero, jacs[1]]])


@functools.lru_cache(maxsize=None)
def _shipped_arm(model: str) -> Arm:
    from jaxtoss.robot.arm import ARM_MODELS

    if model not in ARM_MODELS:
        raise ValueError(f"arm model: expected one of {sorted(ARM_MODELS)}, got {model!r}")
    return load_arm_mjcf(asset_path(f"{model}.xml"))
