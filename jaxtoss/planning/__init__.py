"""Stage 4, planning (problems P1 and P2): the release state, the tossable workspace built
from it, the intercept on the target's path, and the planner that chains them.

Modules, in dependency order: ``qp`` (small dense QPs, pure-JAX interior point and Clarabel),
``release`` (the feasible release state, Algorithm 1), ``workspace`` (the tossable workspace:
release-solver labels and their GMM, Sec. 5, Eq. 30), ``interception`` (intercept and
state-to-go, Eq. 32-37), ``planner`` (``plan_toss`` / ``replan``). Imports only from the stages
before it (flight, learning, robot) and the utilities.
"""

from jaxtoss.planning import qp, release, workspace, interception, planner  # noqa: I001 (order)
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

__all__ = [
    "qp",
    "release",
    "workspace",
    "interception",
    "planner",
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
