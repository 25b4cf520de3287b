"""The controller's phases, statuses and settings (``Phase``, ``ControllerStatus``,
``ControllerConfig``); the controller that uses them is ``jaxtoss.motion.controller``, which
re-exports them.

References:
  M. Bombile, A. Billard, "Bimanual dynamic grabbing and tossing of objects onto a moving
  target", Sec. 6 (the phases), reference/motion.md (the authors' gains).
"""

from __future__ import annotations

import dataclasses
import enum
import math

from jaxtoss.motion import adaptation as A
from jaxtoss.motion import ds as D
from jaxtoss.motion.ik import IKConfig
from jaxtoss.status import register

__all__ = ["ControllerConfig", "ControllerStatus", "Phase"]


class Phase(enum.IntEnum):
    """The task's phases (``ControllerState.phase``)."""

    STANDBY = 0
    REACH = 1
    GRAB = 2
    TRANSPORT = 3
    TOSS = 4
    RELEASE = 5
    RETRACT = 6
    DONE = 7


@register({
    "NO_PLAN": "no usable toss plan (no intercept, no feasible release or no feasible stroke): "
    "the robot stays in standby",
    "TARGET_LOST": "the target's estimate is stale or invalid: the robot stays in standby",
    "INVALID_STATE": "the robot's joint state is non-finite or beyond its limits: zero command",
    "RETREATED": "the target left for good: the robot went back to standby, nothing thrown",
    "IK_FAILED": "the differential-IK QP failed: zero command this tick",
})
class ControllerStatus(enum.IntEnum):
    """Why the controller does what it does (codes of ``jaxtoss.status``)."""

    OK = 0
    NO_PLAN = 501
    TARGET_LOST = 502
    INVALID_STATE = 503
    RETREATED = 504
    IK_FAILED = 505


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """Settings of the controller (hashable: static under jit).

    Attributes:
      dt: control period (s; the authors' 200 Hz).
      standby_left, standby_right: (3,) standby pad positions (m; reference/motion.md).
      standby_tilt: rotation of the pads about the world x axis from their grasp orientation
        at standby (rad): -pi/4 is the authors' quaternions, (0.3827, -0.9239, 0, 0) left and
        (0.3827, 0.9239, 0, 0) right (pads facing down, tilted 45 degrees), reachable by
        continuation from the grasp configuration the release solver starts from.
      start_margin: start this much earlier than the predicted robot time, and aim (beta) to
        be at the stroke's start this much before it must start (s): the slack of the
        transport's final convergence.
      give_up_time: time of a receding target (alpha below ``give_up_alpha``) after which the
        robot retreats for good (s).
      give_up_alpha: alpha counted as receding.
      replan_alpha: holding the box before the stroke with alpha below this, the committed
        plan is lost: a new OK plan replaces it (``MotionPlan`` passed in).
      late_tol: a stroke that would start more than this after it is due is not started (it
        would land that much times the tray's speed behind, 3 cm at 0.3 m/s): the plan is
        lost (s).
      transport_gain: gain of the transport DS (1/s; the stiffness of the authors' toss DS).
      transport_speed: speed limit of the transport (m/s; the authors' end-effector limit).
      transport_orientation_gain: orientation gain of the transport (1/s).
      arrive_tol: box within this distance of the stroke's start counts as arrived (m).
      arrive_joint_tol: joints within this of the stroke's first configuration (rad).
      stroke_gain: feedback gain on the stroke's joint reference (1/s).
      done_tol: pads within this of standby end the episode's motion (m).
      limit_tol: a measured joint beyond its position limit by more than this is an invalid
        state (zero command); closer, the IK's bounds send it back inside (rad: a tracking
        overshoot of the limit is not a fault).
      follow_through: for this long after the release the pads follow the free box (its
        planned release velocity, then its fall under gravity) while they open at
        ``open_speed``, then retract (s; 0: retract at once, the default). A friction grasp
        needs it: hands that slow down while they still touch the box drag it with them
        (docs/simulation.md).
      open_speed: speed at which the pads move apart during the follow-through (m/s).
      adaptation: apply beta and alpha (False: beta = 1, alpha = 1, the paper's baseline).
      ik: ``IKConfig``.
      ds: ``DSConfig``.
      adapt: ``AdaptationConfig``.
    """

    dt: float = 0.005
    standby_left: tuple[float, float, float] = (0.35, 0.20, 0.80)
    standby_right: tuple[float, float, float] = (0.35, -0.20, 0.80)
    standby_tilt: float = -math.pi / 4
    start_margin: float = 0.25
    give_up_time: float = 3.0
    give_up_alpha: float = 0.05
    replan_alpha: float = 0.5
    late_tol: float = 0.1
    transport_gain: float = 4.0
    transport_speed: float = 1.15
    transport_orientation_gain: float = 2.0
    arrive_tol: float = 0.005
    arrive_joint_tol: float = 0.05
    stroke_gain: float = 20.0
    done_tol: float = 0.01
    limit_tol: float = 0.02
    follow_through: float = 0.0
    open_speed: float = 0.3
    adaptation: bool = True
    ik: IKConfig = IKConfig()
    ds: D.DSConfig = D.DSConfig()
    adapt: A.AdaptationConfig = A.AdaptationConfig()

    def __post_init__(self):
        for name in ("dt", "give_up_time", "transport_gain", "transport_speed", "arrive_tol",
                     "arrive_joint_tol", "stroke_gain", "done_tol", "limit_tol"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ControllerConfig.{name}: must be > 0, "
                                 f"got {getattr(self, name)!r}")
        for name in ("follow_through", "open_speed"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"ControllerConfig.{name}: must be >= 0, "
                                 f"got {getattr(self, name)!r}")
        if abs(self.ik.dt - self.dt) > 1e-12:
            raise ValueError("ControllerConfig.ik.dt must equal dt")
