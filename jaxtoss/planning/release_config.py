"""Settings and statuses of the release-state SQP (Algorithm 1, Sec. 4.2-4.4).

``ReleaseConfig``: the step, budget, stopping rules, tolerances of the checks, gains and
weights of Eq. 19-29, the polish (beyond the paper) and the QP settings of both levels (the one
source of their defaults, served to Hydra by ``jaxtoss.config``). ``ReleaseStatus``: why a
solve ended (codes 101-199 of ``jaxtoss.status``). The solver is ``jaxtoss.planning.release``,
the checks ``jaxtoss.planning.release_checks``.

References:
  M. Bombile, A. Billard, Sec. 4.2-4.4, Eq. 14-29, Algorithm 1.
"""

from __future__ import annotations

import dataclasses
import enum
import math

from jaxtoss.planning import qp
from jaxtoss.status import register

__all__ = ["ReleaseConfig", "ReleaseStatus"]


@register({
    "NO_FEASIBLE_VELOCITY": "no feasible velocity: joint velocity limits keep the achievable "
    "release velocity from landing within tolerance",
    "JOINT_LIMITS": "joint limits violated by the final state",
    "NOT_CONVERGED": "no convergence within the iteration budget",
    "GRASP_VIOLATED": "velocity-level grasp violated: |J_c dq| over grasp_tol, the pads "
    "would not move as one body",
    "QP_FAILED": "a QP of the SQP failed (infeasible or numerical failure)",
    "OUT_OF_DOMAIN": "landing point outside the throwing map's trained domain",
    "ETA_OUT_OF_RANGE": "eta outside the throwing map's trained range",
    "INVALID_INPUT": "non-finite landing point, eta, start state or box size",
    "GRASP_DISTANCE": "grasp open or squeezed: the pads' distance differs from the box width "
    "by more than grasp_distance_tol",
    "GRASP_ROTATION": "grasp twisted: the pads' relative rotation differs from the grasp's by "
    "more than grasp_rotation_tol",
    "ORIENTATION": "the box's orientation is off the requested release orientation by more "
    "than orientation_tol",
    "SPIN": "the box spins faster than max_release_spin at release",
    "BAD_START": "the start configuration q0 does not hold the box (grasp error over "
    "start_tol)",
    "INTO_PAD": "the release velocity along the grasp axis exceeds max_grasp_axis_speed: the "
    "box would leave the hands through a pad",
})
class ReleaseStatus(enum.IntEnum):
    """Why a release-state solve ended (``ReleaseState.status``; codes of ``jaxtoss.status``)."""

    FEASIBLE = 0  # a release state passing every check of ``check_release``
    OK = 0  # alias of FEASIBLE (every status enum has OK = 0)
    NO_FEASIBLE_VELOCITY = 101  # limits keep the achievable velocity from landing on target
    JOINT_LIMITS = 102  # the last state violates joint position or velocity limits
    NOT_CONVERGED = 103  # iteration budget spent while still improving
    GRASP_VIOLATED = 104  # velocity level: |J_c dq| too large
    QP_FAILED = 105  # a QP reported infeasible or a numerical failure
    OUT_OF_DOMAIN = 106  # the relative landing point left the throwing map's trained domain
    ETA_OUT_OF_RANGE = 107  # eta outside the throwing map's trained range
    INVALID_INPUT = 108  # non-finite landing point, eta, start state or box size
    GRASP_DISTANCE = 109  # position level: the pads' distance is not the box width
    GRASP_ROTATION = 110  # position level: the pads' relative rotation is not the grasp's
    ORIENTATION = 111  # the box is not at the requested release orientation
    SPIN = 112  # the box's angular velocity exceeds max_release_spin
    BAD_START = 113  # q0 does not hold the box
    INTO_PAD = 114  # the box's velocity along the grasp axis exceeds max_grasp_axis_speed


@dataclasses.dataclass(frozen=True)
class ReleaseConfig:
    """SQP settings (hashable: static under jit; the one source of the defaults, served to
    Hydra by ``jaxtoss.config``).

    Attributes:
      dt: step length of Eq. 19 (s).
      max_iterations: iteration budget.
      plateau_iterations: consecutive iterations of negligible cost change that stop the solve.
      plateau_tol: relative cost change counted as negligible.
      landing_tol: accepted landing error under the exact free-flight model (m).
      grasp_tol: largest accepted ``|J_c dq|_inf`` (m/s).
      grasp_distance_tol: largest accepted ``| |p_R - p_L| - box width |`` (m).
      grasp_rotation_tol: largest accepted angle between the pads' relative rotation and the
        grasp's (rad; 0.5 degree).
      orientation_tol: largest accepted angle between the box's orientation and the requested
        release orientation (rad; 2 degrees).
      max_release_spin: largest accepted angular speed of the box at release (rad/s; the
        paper's no-rotation assumption). Imposed in every top-level QP as
        ``|w_i| <= max_release_spin / sqrt(3)`` per world axis.
      projection_iterations: Gauss-Newton steps onto the grasp manifold per SQP iteration.
      start_tol: largest grasp error ``|e_grasp(q0)|_inf`` (m, rad) of a start configuration
        that counts as holding the box (it is then projected onto the grasp exactly).
      gamma: weight of the feasibility task against the minimum-velocity task (Eq. 29).
      kp, kd: gains of Eq. 29 (times identity).
      kp_orientation, kd_orientation: PD gains of the orientation task.
      w_position, w_orientation: weights of the bottom-level tasks (Eq. 22, 28).
      w_angular: top-level weight on the object's angular velocity.
      damping: Tikhonov weight on dq (top) and ddq (bottom).
      pinv_damping: damping of the inverse of ``J_r`` in Eq. 29.
      stop_at_first_feasible: the paper's rule, made precise: stop at the first feasible
        candidate landing within ``accurate_tol``; a feasible one landing between
        ``accurate_tol`` and ``landing_tol`` lets the loop run on for at most ``patience``
        iterations, and the most accurate feasible candidate is returned
        (``accurate_tol = landing_tol`` is the paper's rule exactly). False runs on to the
        plateau and returns the slowest feasible release seen.
      accurate_tol: landing error (m) that stops the loop at once (see above).
      patience: iterations the loop may run on after its first feasible candidate.
      polish_iterations: Gauss-Newton steps on the exact landing error of a candidate within
        ``polish_radius`` of the target (beyond the paper; 0: off).
      polish_radius: largest landing error (m) of a candidate that gets polished.
      polish_tol: landing error (m) below which a candidate is left as it is.
      polish_damping: proximal weight of a polish step.
      polish_weight: weight of the landing residual against the angular-velocity term.
      max_grasp_axis_speed: largest accepted speed of the box along the grasp axis (the
        box's y axis, between the pads) at release (m/s; beyond the paper). Flat hands can
        release a box only in directions the leading pad clears: a velocity along the axis
        carries the box into a pad (the contact grasp of ``jaxtoss.sim``, docs/simulation.md).
        A row of the top-level QP and a check (``INTO_PAD``); ``inf`` (default): off, as the
        shipped workspace was labelled.
      qp: ``jaxtoss.planning.qp.QPSettings`` of both levels. An approximate QP step is enough inside
        the SQP (the next iteration corrects it, and the returned state's limits, grasp and
        landing are verified independently), hence the loose ``reduced_tol_factor``.
    """

    dt: float = 0.15
    max_iterations: int = 60
    plateau_iterations: int = 5
    plateau_tol: float = 1e-2
    landing_tol: float = 0.05
    grasp_tol: float = 1e-3
    grasp_distance_tol: float = 1e-3
    grasp_rotation_tol: float = math.radians(0.5)
    orientation_tol: float = math.radians(2.0)
    max_release_spin: float = 0.1
    projection_iterations: int = 2
    start_tol: float = 0.01
    gamma: float = 0.8
    kp: float = 6.0
    kd: float = 6.0
    kp_orientation: float = 10.0
    kd_orientation: float = 5.0
    w_position: float = 1.0
    w_orientation: float = 0.5
    w_angular: float = 1.0
    damping: float = 1e-4
    pinv_damping: float = 1e-2
    stop_at_first_feasible: bool = True
    accurate_tol: float = 0.005
    patience: int = 6
    polish_iterations: int = 2
    polish_radius: float = 0.25
    polish_tol: float = 0.002
    polish_damping: float = 1e-3
    polish_weight: float = 100.0
    max_grasp_axis_speed: float = math.inf
    qp: qp.QPSettings = qp.QPSettings(max_iterations=50, reduced_tol_factor=1e4)
