"""The dual-arm robot: two ``Arm``s (left first), their tool kinematics and the bimanual grasp.

Frames (``reference/setup.md``, "Frames"): world = dual-arm frame, midway between the bases,
x forward, z up; by default the left arm (base at y = +0.51) is an iiwa 7 and the right one
(y = -0.51) an iiwa 14, both facing +x, tools 0.115 m beyond the flanges. The joint vector is
``q`` (14,), left arm first. ``J_e`` (12, 14) is block-diagonal (Eq. 1); the grasp quantities
``G_o``, ``J_o`` and ``J_c`` are those of Eq. (3)-(4) (see ``jaxtoss.robot.grasp``), with the
object frame at the midpoint of the two tool points.

Methods are pure (jit-able, the ``DualArm`` may be closed over or passed as a pytree); the
eager calls check ``q`` and raise ``ValueError`` naming it. Single instance; batch with
``jax.vmap``.

``RobotConfig`` (the arms and their layout) is the one source of the layout's defaults:
``DualArm.default`` and ``DualArm.from_config`` take them from it, and Hydra apps get it as the
structured config ``robot/default`` (``jaxtoss.config``; keys ``left``, ``right``,
``base_positions``, ``tool_length``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxtoss._precision import highest_precision
from jaxtoss.resources import asset_path
from jaxtoss.robot.arm import (
    ARM_MODELS,
    DEFAULT_TOOL_LENGTH,
    Arm,
    _check_q,
    chain_kinematics,
    stack_chains,
)
from jaxtoss.robot.grasp import grasp_jacobians, grasp_matrix, object_pose_from_tools
from jaxtoss.robot.loaders import load_arm_mjcf, load_mjcf_model

__all__ = [
    "DEFAULT_BASE_POSITIONS",
    "DEFAULT_LEFT",
    "DEFAULT_RIGHT",
    "DualArm",
    "GraspKinematics",
    "RobotConfig",
    "ToolKinematics",
    "dual_grasp_kinematics",
    "dual_tool_kinematics",
]

#: (2, 3) default base positions, left first (reference/setup.md, "Frames").
DEFAULT_BASE_POSITIONS = ((0.0, 0.51, 0.0), (0.0, -0.51, 0.0))
#: The left arm's model (base at +y): a choice, the authors' lab had the iiwa 7 there.
DEFAULT_LEFT = "iiwa7"
#: The right arm's model (base at -y).
DEFAULT_RIGHT = "iiwa14"


@dataclasses.dataclass(frozen=True)
class RobotConfig:
    """The dual arm: which arm is where (hashable settings; the one source of the defaults).

    Attributes:
      left: model of the left arm (base at +y), a key of ``ARM_MODELS``.
      right: model of the right arm (base at -y).
      base_positions: (2, 3) base positions in the world frame, left first; both bases face
        +x. (Typed as a pair of anything: OmegaConf has no nested tuple types; the values are
        checked here.)
      tool_length: pad distance beyond each flange along flange z (m): the authors'
        simulation; 0.175 / 0.195 m on the real arms.

    Raises:
      ValueError: an unknown model, base positions not (2, 3) finite, a negative or
        non-finite tool length; the message names the key.
    """

    left: str = DEFAULT_LEFT
    right: str = DEFAULT_RIGHT
    base_positions: tuple[Any, Any] = DEFAULT_BASE_POSITIONS
    tool_length: float = DEFAULT_TOOL_LENGTH

    def __post_init__(self):
        for name in ("left", "right"):
            if getattr(self, name) not in ARM_MODELS:
                raise ValueError(f"{name}: expected one of {sorted(ARM_MODELS)}, got "
                                 f"{getattr(self, name)!r}")
        try:
            base = tuple(tuple(float(c) for c in row) for row in self.base_positions)
        except (TypeError, ValueError):
            base = ()
        if len(base) != 2 or any(len(row) != 3 for row in base) or not all(
                math.isfinite(c) for row in base for c in row):
            raise ValueError(f"base_positions: expected (2, 3) finite positions (m), got "
                             f"{self.base_positions!r}")
        object.__setattr__(self, "base_positions", base)
        length = float(self.tool_length)
        if not (math.isfinite(length) and length >= 0):
            raise ValueError(f"tool_length: expected a finite length >= 0 (m), got "
                             f"{self.tool_length!r}")
        object.__setattr__(self, "tool_length", length)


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
        left: str = DEFAULT_LEFT,
        right: str = DEFAULT_RIGHT,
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

        Raises:
          ValueError: as ``RobotConfig``.
        """
        return cls.from_config(RobotConfig(left, right, base_positions, tool_length))

    @classmethod
    def from_config(cls, cfg: RobotConfig | Mapping = RobotConfig()) -> DualArm:
        """From a ``RobotConfig`` or a mapping of its keys (``left``, ``right``,
        ``base_positions``, ``tool_length``; missing keys take the defaults), e.g. the Hydra
        node of the structured config ``robot/default``.

        Raises:
          ValueError: an unknown key, or a value ``RobotConfig`` refuses (the message names
            the key).
        """
        if not isinstance(cfg, RobotConfig):
            known = {f.name for f in dataclasses.fields(RobotConfig)}
            unknown = sorted(set(cfg) - known)
            if unknown:
                raise ValueError(f"unknown key(s) {unknown}; expected some of {sorted(known)}")
            cfg = RobotConfig(**{k: cfg[k] for k in cfg})
        base = np.asarray(cfg.base_positions, dtype=np.float64)
        arms = tuple(
            _shipped_arm(model).replace(
                base_position=base[i], tool_length=np.asarray(cfg.tool_length)
            )
            for i, model in enumerate((cfg.left, cfg.right))
        )
        return cls(arms)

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

        Single instance; batch with ``jax.vmap``.

        Args:
          q: (14,) joint angles, left arm first.
        """
        return _tool_kinematics_jit(self, _check_q(q, "q", 14))

    def tool_poses(self, q) -> tuple[jax.Array, jax.Array]:
        """Tool frames in the world frame.

        Single instance; batch with ``jax.vmap``.

        Args:
          q: (14,) joint angles, left arm first.

        Returns:
          ``(R, p)``: (2, 3, 3) and (2, 3), left first.
        """
        k = self.tool_kinematics(q)
        return k.rotation, k.position

    def tool_jacobians(self, q) -> jax.Array:
        """Per-arm tool Jacobians.

        Single instance; batch with ``jax.vmap``.

        Args:
          q: (14,) joint angles, left arm first.

        Returns:
          (2, 6, 7) [linear; angular] Jacobians in the world frame, left first.
        """
        return self.tool_kinematics(q).jacobian

    def end_effector_jacobian(self, q) -> jax.Array:
        """Block-diagonal ``J_e`` of Eq. (1).

        Single instance; batch with ``jax.vmap``.

        Args:
          q: (14,) joint angles, left arm first.

        Returns:
          (12, 14) ``[[J_L, 0], [0, J_R]]``.
        """
        return _block_diag(self.tool_kinematics(q).jacobian)

    def grasp_kinematics(self, q) -> GraspKinematics:
        """Tool kinematics, object frame, ``G_o``, ``J_o`` and ``J_c`` at once (Eq. 3-4).

        Single instance; batch with ``jax.vmap``.

        Args:
          q: (14,) joint angles, left arm first.
        """
        return _grasp_kinematics_jit(self, _check_q(q, "q", 14))

    def object_pose(self, q) -> tuple[jax.Array, jax.Array]:
        """Object frame of the grasp (midpoint of the tool points, see ``grasp``).

        Single instance; batch with ``jax.vmap``.

        Args:
          q: (14,) joint angles, left arm first.

        Returns:
          ``(R_o, p_o)``: (3, 3) and (3,).
        """
        tools = self.tool_kinematics(q)
        return object_pose_from_tools(tools.rotation, tools.position)

    def grasp_matrix(self, q) -> jax.Array:
        """(6, 12) bimanual grasp matrix ``G_o`` (Eq. 3) at ``q`` (14,).

        Single instance; batch with ``jax.vmap``.
        """
        return self.grasp_kinematics(q).grasp

    def object_jacobian(self, q) -> jax.Array:
        """(6, 14) object Jacobian ``J_o = (G_o^+)^T J_e`` (Eq. 4) at ``q`` (14,).

        Single instance; batch with ``jax.vmap``.
        """
        return self.grasp_kinematics(q).jac_o

    def contact_jacobian(self, q) -> jax.Array:
        """(12, 14) contact Jacobian ``J_c = (I - G_o^+ G_o)^T J_e`` (Eq. 4) at ``q`` (14,).

        Single instance; batch with ``jax.vmap``.
        """
        return self.grasp_kinematics(q).jac_c


jax.tree_util.register_dataclass(DualArm, data_fields=["arms"], meta_fields=[])


@highest_precision
def dual_tool_kinematics(robot: DualArm, q: jax.Array) -> ToolKinematics:
    """Both tools' poses and Jacobians (pure, unchecked; see ``DualArm.tool_kinematics``).

    Single instance; batch with ``jax.vmap``.

    Args:
      robot: the dual arm.
      q: (14,) joint angles, left arm first.
    """
    q = jnp.reshape(jnp.asarray(q), (2, 7))
    return ToolKinematics(*chain_kinematics(stack_chains(robot.arms), q, tool=True, world=True))


@highest_precision
def dual_grasp_kinematics(robot: DualArm, q: jax.Array) -> GraspKinematics:
    """Grasp kinematics (pure, unchecked; see ``DualArm.grasp_kinematics``).

    Single instance; batch with ``jax.vmap``.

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


@functools.cache
def _shipped_arm(model: str) -> Arm:
    if model not in ARM_MODELS:
        raise ValueError(f"arm model: expected one of {sorted(ARM_MODELS)}, got {model!r}")
    return load_arm_mjcf(asset_path(f"{model}.xml"))
