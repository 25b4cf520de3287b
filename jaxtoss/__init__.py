"""jaxtoss: a JAX-accelerated, differentiable toss planner for a dual-arm robot.

Implements, then goes beyond, M. Bombile and A. Billard, "Bimanual dynamic grabbing and tossing
of objects onto a moving target". Data flows one way; each module imports only from the stages
before it:

================  ==========================================================================
``projectile``    free flight under quadratic drag (Eq. 6-8): landing point, flight time
``shooting``      minimum-speed release velocities (Sec. 4.1.2, Eq. 12-13), batched
``mixture``       GMM by EM and Gaussian mixture regression (Eq. 9, 43-51)
``throwing_map``  the inverse throwing map: GMR of minimum release velocities (Eq. 9, 43-51)
``robot``         the iiwa 7 / iiwa 14 dual arm: kinematics and grasp constraints (Eq. 3-5)
``qp``            small dense QPs: pure-JAX interior point and Clarabel backends
``release``       the feasible release state: bi-level kinematic SQP (Algorithm 1, Eq. 14-29)
``workspace``     the tossable workspace: solver labels, GMM likelihood (Sec. 5, Eq. 30)
``interception``  intercept on the target's path and the target's state-to-go (Eq. 30, 32-37)
================  ==========================================================================

The shipped files (``assets/``, ``configs/``) are installed as ``jaxtoss.assets`` and
``jaxtoss.configs``; in a checkout ``jaxtoss/assets`` and ``jaxtoss/configs`` link to them.
"""

from jaxtoss import (
    interception,
    mixture,
    projectile,
    qp,
    release,
    robot,
    shooting,
    throwing_map,
    workspace,
)
from jaxtoss.interception import (
    Intercept,
    InterceptStatus,
    RobotMotion,
    StateToGo,
    linear_ds_motion,
    predict_target,
    select_intercept,
    state_to_go,
)
from jaxtoss.mixture import GMM
from jaxtoss.projectile import FitResult, Landing, Trajectory, eta_of, fit_eta, landing, trajectory
from jaxtoss.release import ReleaseConfig, ReleaseState, solve_release, solve_release_batch
from jaxtoss.robot import Arm, DualArm
from jaxtoss.shooting import (
    ShootingResult,
    ballistic_min_speed,
    min_speed_release,
    two_stage_release,
)
from jaxtoss.throwing_map import ThrowingMap, refine
from jaxtoss.workspace import TossableWorkspace

__version__ = "0.1.0"

__all__ = [
    "__version__",
    # modules
    "projectile",
    "shooting",
    "mixture",
    "throwing_map",
    "robot",
    "qp",
    "release",
    "workspace",
    "interception",
    # free flight
    "Landing",
    "Trajectory",
    "FitResult",
    "landing",
    "trajectory",
    "eta_of",
    "fit_eta",
    # shooting
    "ShootingResult",
    "ballistic_min_speed",
    "min_speed_release",
    "two_stage_release",
    # mixture, throwing map, robot, release state
    "GMM",
    "ThrowingMap",
    "refine",
    "Arm",
    "DualArm",
    "ReleaseConfig",
    "ReleaseState",
    "solve_release",
    "solve_release_batch",
    # tossable workspace
    "TossableWorkspace",
    # interception
    "Intercept",
    "InterceptStatus",
    "StateToGo",
    "RobotMotion",
    "predict_target",
    "select_intercept",
    "state_to_go",
    "linear_ds_motion",
]
