"""Stage 5, motion generation (problem P3, Sec. 6): the controller that executes a toss plan.

Modules, one concept each, in dependency order: ``savgol`` (the Savitzky-Golay window fit),
``kalman`` (the target's constant-velocity Kalman filter), ``noise`` (the measurement noise
measured from the frames), ``estimator_state`` (the estimator's pytrees), ``estimation`` (the
target estimator, 120 Hz frames), ``periodic`` (a sinusoid fitted to the target's recent
positions: the arrival of a periodically perturbed belt, beyond the paper), ``rotations``
(SO(3) maps and the orientation DS),
``ds_config`` (the DS gains), ``toss_ds`` (the toss DS through the release state), ``ds`` (the
coordinated task-space DS of Eq. 31: reach, grab, retract; re-exports the toss DS),
``adaptation`` (beta of Eq. 38-39, alpha of Eq. 40-41), ``ik`` (the differential-IK QP with
joint limits and the grasp equality), ``stroke`` (the toss stroke that ends in the planned
release state), ``controller_config`` (the phases, statuses and settings), ``controller`` (the
tick at 200 Hz), ``tick`` (``ControllerTick``: that tick as one cheap call for a loop driven
from Python). Imports only earlier stages.
"""

from jaxtoss.motion import savgol, kalman, noise, estimator_state, estimation  # noqa: I001 (order)
from jaxtoss.motion import periodic  # noqa: I001 (stage order)
from jaxtoss.motion import rotations, ds_config, toss_ds, ds  # noqa: I001 (stage order)
from jaxtoss.motion import adaptation, ik, stroke  # noqa: I001 (stage order)
from jaxtoss.motion import controller_config, controller, tick  # noqa: I001 (stage order)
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
from jaxtoss.motion.periodic import PeriodicConfig, PeriodicModel
from jaxtoss.motion.stroke import Stroke, toss_stroke
from jaxtoss.motion.tick import ControllerTick

__all__ = [
    "Command",
    "ControllerConfig",
    "ControllerSetup",
    "ControllerState",
    "ControllerStatus",
    "ControllerTick",
    "EstimatorConfig",
    "EstimatorStatus",
    "IKConfig",
    "MotionPlan",
    "PeriodicConfig",
    "PeriodicModel",
    "Phase",
    "Stroke",
    "TargetEstimate",
    "adaptation",
    "controller",
    "controller_config",
    "controller_setup",
    "controller_step",
    "ds",
    "ds_config",
    "estimation",
    "estimator_state",
    "ik",
    "ik_step",
    "init_controller",
    "kalman",
    "motion_plan",
    "noise",
    "periodic",
    "rotations",
    "savgol",
    "stroke",
    "tick",
    "toss_ds",
    "toss_stroke",
]
