"""Stage 5, motion generation (problem P3, Sec. 6): the controller that executes a toss plan.

Modules, one concept each, in dependency order: ``estimation`` (the target's Kalman filter
and Savitzky-Golay window, 120 Hz), ``ds`` (the task-space DS of Eq. 31: reach, grab, toss,
retract), ``adaptation`` (beta of Eq. 38-39, alpha of Eq. 40-41), ``ik`` (the differential-IK
QP with joint limits and the grasp equality), ``stroke`` (the toss stroke that ends in the
planned release state), ``controller`` (phases and statuses at 200 Hz). Imports only earlier
stages.
"""

from jaxtoss.motion import adaptation, ds, estimation, ik, stroke  # noqa: I001 (stage order)
from jaxtoss.motion import controller
from jaxtoss.motion.controller import (
    Command,
    ControllerConfig,
    ControllerSetup,
    ControllerState,
    ControllerStatus,
    MotionPlan,
    Phase,
    controller_setup,
    controller_step,
    init_controller,
    motion_plan,
)
from jaxtoss.motion.estimation import EstimatorConfig, EstimatorStatus, TargetEstimate
from jaxtoss.motion.ik import IKConfig, ik_step
from jaxtoss.motion.stroke import Stroke, toss_stroke

__all__ = [
    "Command",
    "ControllerConfig",
    "ControllerSetup",
    "ControllerState",
    "ControllerStatus",
    "EstimatorConfig",
    "EstimatorStatus",
    "IKConfig",
    "MotionPlan",
    "Phase",
    "Stroke",
    "TargetEstimate",
    "adaptation",
    "controller",
    "controller_setup",
    "controller_step",
    "ds",
    "estimation",
    "ik",
    "ik_step",
    "init_controller",
    "motion_plan",
    "stroke",
    "toss_stroke",
]
