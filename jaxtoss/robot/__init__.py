"""The dual-arm robot: arm kinematics, loaders, the bimanual grasp (Eq. 3-5) and the scene.

Modules, one concept each: ``arm`` (one iiwa: pytree, FK, geometric Jacobians), ``loaders``
(MJCF via mujoco, URDF via pytorch-kinematics), ``grasp`` (G_o, J_o, J_c), ``dual_arm`` (two
arms and their grasp; ``RobotConfig``, the layout's settings), ``closure`` (the grasp at the
position level: the pads' pose error, projection onto the grasp, grasp IK, the measures of a
held box), ``scene`` (the MuJoCo scene with a configurable layout).

The kinematics and grasp functions are single instance (one ``q``); batch them with
``jax.vmap``.
"""

from jaxtoss.robot.arm import (
    ARM_MODELS,
    DEFAULT_TOOL_LENGTH,
    Arm,
    ArmKinematics,
    flange_kinematics,
    make_arm,
    rpy_to_matrix,
    tool_kinematics,
)
from jaxtoss.robot.closure import (
    PAPER_BOX_SIZE,
    GraspMeasures,
    default_start,
    grasp_configuration,
    grasp_error,
    grasp_measures,
    project_to_grasp,
    relative_jacobian,
    tool_pose_ik,
)
from jaxtoss.robot.dual_arm import (
    DEFAULT_BASE_POSITIONS,
    DEFAULT_LEFT,
    DEFAULT_RIGHT,
    DualArm,
    GraspKinematics,
    RobotConfig,
    ToolKinematics,
    dual_grasp_kinematics,
    dual_tool_kinematics,
)
from jaxtoss.robot.grasp import (
    GRASP_ROTATIONS,
    box_grasp_poses,
    grasp_jacobians,
    grasp_matrix,
    grasp_pinv,
    object_pose_from_tools,
    skew,
)
from jaxtoss.robot.loaders import load_arm_mjcf, load_arm_urdf, load_mjcf_model
from jaxtoss.robot.scene import load_scene, scene_xml

__all__ = [
    "ARM_MODELS",
    "DEFAULT_BASE_POSITIONS",
    "DEFAULT_LEFT",
    "DEFAULT_RIGHT",
    "DEFAULT_TOOL_LENGTH",
    "GRASP_ROTATIONS",
    "PAPER_BOX_SIZE",
    "Arm",
    "ArmKinematics",
    "DualArm",
    "GraspKinematics",
    "GraspMeasures",
    "RobotConfig",
    "ToolKinematics",
    "box_grasp_poses",
    "default_start",
    "dual_grasp_kinematics",
    "dual_tool_kinematics",
    "flange_kinematics",
    "grasp_configuration",
    "grasp_error",
    "grasp_jacobians",
    "grasp_matrix",
    "grasp_measures",
    "grasp_pinv",
    "load_arm_mjcf",
    "load_arm_urdf",
    "load_mjcf_model",
    "load_scene",
    "make_arm",
    "object_pose_from_tools",
    "project_to_grasp",
    "relative_jacobian",
    "rpy_to_matrix",
    "scene_xml",
    "skew",
    "tool_kinematics",
    "tool_pose_ik",
]
