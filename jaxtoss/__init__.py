"""jaxtoss: a JAX-accelerated, differentiable toss planner for a dual-arm robot.

Implements, then goes beyond, M. Bombile and A. Billard, "Bimanual dynamic grabbing and tossing
of objects onto a moving target". The sub-packages are the stages of the pipeline, in the order
data flows; each imports only from the stages before it (``tests/test_package.py`` checks it):

=================  =========================================================================
``flight``         the tossed objects, free flight under quadratic drag (Eq. 6-8), minimum-speed
                   shooting (Sec. 4.1.2, Eq. 12-13)
``learning``       GMM by EM and Gaussian mixture regression; the inverse throwing map
                   (Eq. 9, 43-51)
``robot``          the iiwa 7 / iiwa 14 dual arm: kinematics, the grasp (Eq. 3-5) and its
                   position-level closure
``planning``       small QPs, the feasible release state (Algorithm 1), the tossable
                   workspace (Sec. 5), interception and state-to-go (Eq. 30-37), the planner
``motion``         target estimation, the dual-arm DS (Eq. 31) and its adaptation (Eq. 38-41)
=================  =========================================================================

Utilities without a stage: ``status`` (one status convention), ``resources`` (shipped files).
The most used names are re-exported here (``jaxtoss.plan_toss``, ``jaxtoss.landing``,
``jaxtoss.solve_release``, ...); so are the stage modules under their short names
(``jaxtoss.release`` is ``jaxtoss.planning.release``). The shipped files (``assets/``,
``configs/``) are installed as ``jaxtoss.assets`` and ``jaxtoss.configs``; in a checkout
``jaxtoss/assets`` and ``jaxtoss/configs`` link to them.
"""

from jaxtoss import flight, learning, motion, planning, robot, status  # noqa: I001 (stage order)
from jaxtoss.flight import objects, projectile, shooting
from jaxtoss.flight.objects import OBJECTS, TossObject
from jaxtoss.flight.projectile import (
    FitResult,
    Landing,
    Trajectory,
    eta_of,
    fit_eta,
    landing,
    trajectory,
)
from jaxtoss.flight.shooting import (
    ShootingResult,
    ballistic_min_speed,
    min_speed_release,
    two_stage_release,
)
from jaxtoss.learning import mixture, throwing_map
from jaxtoss.learning.mixture import GMM
from jaxtoss.learning.throwing_map import ThrowingMap, refine
from jaxtoss.planning import interception, planner, qp, release, workspace
from jaxtoss.planning.interception import (
    Intercept,
    InterceptStatus,
    RobotMotion,
    StateToGo,
    linear_ds_motion,
    predict_target,
    select_intercept,
    state_to_go,
)
from jaxtoss.planning.planner import (
    PlanCandidates,
    PlannerConfig,
    PlanStatus,
    TossPlan,
    plan_kernel,
    plan_toss,
    replan,
)
from jaxtoss.planning.release import (
    ReleaseCheck,
    ReleaseConfig,
    ReleaseState,
    ReleaseStatus,
    check_release,
    solve_release,
    solve_release_batch,
)
from jaxtoss.planning.workspace import TossableWorkspace
from jaxtoss.robot import Arm, DualArm
from jaxtoss.status import status_message, status_name

__version__ = "0.1.0"

__all__ = [
    "__version__",
    # stages
    "flight",
    "learning",
    "robot",
    "planning",
    "motion",
    "status",
    # stage modules under their short names
    "objects",
    "projectile",
    "shooting",
    "mixture",
    "throwing_map",
    "qp",
    "release",
    "workspace",
    "interception",
    "planner",
    # statuses
    "status_message",
    "status_name",
    # the planner
    "plan_toss",
    "replan",
    "plan_kernel",
    "PlannerConfig",
    "PlanStatus",
    "PlanCandidates",
    "TossPlan",
    # objects and free flight
    "OBJECTS",
    "TossObject",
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
    # learning, robot, release state
    "GMM",
    "ThrowingMap",
    "refine",
    "Arm",
    "DualArm",
    "ReleaseCheck",
    "ReleaseConfig",
    "ReleaseState",
    "ReleaseStatus",
    "check_release",
    "solve_release",
    "solve_release_batch",
    # tossable workspace and interception
    "TossableWorkspace",
    "Intercept",
    "InterceptStatus",
    "StateToGo",
    "RobotMotion",
    "predict_target",
    "select_intercept",
    "state_to_go",
    "linear_ds_motion",
]
