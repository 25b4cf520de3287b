"""Stage 4, planning (problems P1 and P2): the release state, the tossable workspace built
from it, the intercept on the target's path, and the planner that chains them.

Modules, in dependency order: ``qp_problem`` (the dense QP, its settings, statuses and
assembly helpers), ``qp_ipm`` (the pure-JAX interior point), ``qp_clarabel`` (the Clarabel
backend), ``qp`` (``solve``, and every QP name), ``release_config`` (``ReleaseConfig``,
``ReleaseStatus``), ``release_checks`` (``check_release``), ``release_qp`` (the grasp-keeping
QPs of an SQP iteration), ``release`` (the feasible release state, Algorithm 1),
``reach_bound`` (a certificate that no release reaches a target: an upper bound on the box
speed the joint-velocity limits allow), ``workspace_labels`` (decisive labels: the
certificate, the solver, restarts), ``workspace_model`` (``TossableWorkspace``, Eq. 30),
``workspace`` (how it is learned:
release-solver labels and their GMM, Sec. 5), ``robot_motion`` (the robot's path under a
linear DS, Eq. 35), ``interception`` (intercept and state-to-go, Eq. 32-37),
``planner_kernel`` (``plan_kernel``), ``planner`` (``plan_toss`` / ``replan``), ``placement``
(``plan_place``: the pick-and-place baseline of Sec. 7.3 as a plan). Imports only
from the stages before it (flight, learning, robot) and the utilities.
"""

from jaxtoss.planning import qp_problem, qp_ipm, qp_clarabel, qp  # noqa: I001 (order)
from jaxtoss.planning import release_config, release_checks, release_qp, release  # noqa: I001
from jaxtoss.planning import reach_bound, workspace_labels  # noqa: I001 (order)
from jaxtoss.planning import workspace_model, workspace, robot_motion  # noqa: I001 (order)
from jaxtoss.planning import interception, planner_kernel, planner  # noqa: I001 (order)
from jaxtoss.planning import placement  # noqa: I001 (order)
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
from jaxtoss.planning.placement import PlaceConfig, place_kernel, plan_place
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

__all__ = [
    "qp_problem",
    "qp_ipm",
    "qp_clarabel",
    "qp",
    "release_config",
    "release_checks",
    "release_qp",
    "release",
    "reach_bound",
    "workspace_labels",
    "workspace_model",
    "workspace",
    "robot_motion",
    "interception",
    "planner_kernel",
    "planner",
    "placement",
    "PlaceConfig",
    "place_kernel",
    "plan_place",
    "Intercept",
    "InterceptStatus",
    "RobotMotion",
    "StateToGo",
    "linear_ds_motion",
    "predict_target",
    "select_intercept",
    "state_to_go",
    "PlanCandidates",
    "PlannerConfig",
    "PlanStatus",
    "TossPlan",
    "plan_kernel",
    "plan_toss",
    "replan",
    "ReleaseCheck",
    "ReleaseConfig",
    "ReleaseState",
    "ReleaseStatus",
    "check_release",
    "solve_release",
    "solve_release_batch",
    "TossableWorkspace",
]
