"""The pick-and-place baseline of Sec. 7.3: a plan that places the box on the moving tray.

The paper compares its toss with the classical strategy: the same phases (standby, reach,
grab, transport, release, retract), with a placing pose instead of a release state: carry the
box over the intercept, move with the tray, release it at (near) zero relative velocity
(``reference/motion.md``; the authors' placing pose (0.70, -0.12, 0.25)). ``place_kernel``
returns that plan as a ``TossPlan``, so the controller, the agent and every plant execute it
unchanged (``KinematicConfig.strategy = "place"``):

1. **Where**: the point of the tray's predicted path ``p + t v`` closest to the placing point
   ``PlaceConfig.point`` (in the horizontal plane), no sooner than ``intercept.min_time``
   (``NO_INTERCEPT`` when the tray gets there only after ``intercept.horizon``); a tray
   standing still is placed on where it is.
2. **The placing state**: the box level (``r_des``), its bottom ``clearance`` above the tray
   surface (above the tray's 0.02 m rims, so the tray passes under it), moving with the tray's
   velocity ``v``: the joints from the grasp IK (``grasp_configuration``, from its default
   guess, or from ``q0`` with ``PlaceConfig.warm_start``), the joint velocities the
   least-norm solution of ``J_o dq = (v, 0)`` and ``J_rel dq = 0`` (Eq. 3-5: the grasp
   kept). The stroke that ends there (``jaxtoss.motion.stroke``) accelerates the held box
   along the belt to the tray's velocity.
3. **The drop**: the box falls ``clearance`` under the exact free flight (Eq. 6-8, drag
   included): it lands on the tray centre after ``flight_time`` (sqrt(2 c / g): 71 ms for
   0.025 m) with the tray's horizontal velocity and ``sqrt(2 g c)`` downwards (0.70 m/s).
   The release position is shifted back by the horizontal drift of the fall, so the
   landing point is the intercept exactly.
4. **When**: the robot's path and the state-to-go as for the toss (Eq. 33-37); when the robot
   cannot make the closest point in time, the place moves downstream to the earliest point it
   can make (``TOO_LATE`` only when that one is out of reach too).

Statuses: ``PlanStatus`` (``NO_FEASIBLE_RELEASE`` with the ``ReleaseStatus`` of the placing
state's checks: ``check_release``'s limits, grasp, orientation and landing; ``JOINT_LIMITS``
also when the grasp IK does not reach the pose). The plan's ``min_speed`` is the release
speed itself and its ``intercept.likelihood`` 0 (the tossable workspace is not used).

References:
  M. Bombile, A. Billard, Sec. 7.3 (the comparison with pick-and-place), Eq. 3-8, 33-37;
  reference/motion.md (the placing pose).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxtoss._checks import check_array
from jaxtoss._precision import highest_precision
from jaxtoss.flight import projectile
from jaxtoss.flight.objects import TossObject
from jaxtoss.planning import planner as P
from jaxtoss.planning.interception import (
    Intercept,
    InterceptStatus,
    _state_to_go_kernel,
    ds_motion_kernel,
)
from jaxtoss.planning.planner_kernel import (
    PlanCandidates,
    PlannerConfig,
    PlanStatus,
    TossPlan,
    _plan_inputs,
)
from jaxtoss.planning.release import ReleaseState, ReleaseStatus, _check_kernel
from jaxtoss.robot import DualArm, dual_grasp_kinematics
from jaxtoss.robot.closure import grasp_configuration, relative_jacobian

__all__ = ["PlaceConfig", "place_kernel", "plan_place"]


@dataclasses.dataclass(frozen=True)
class PlaceConfig:
    """Settings of the place plan (hashable: static under jit).

    Attributes:
      point: (2,) horizontal placing point (m): the intercept is the tray path's point
        closest to it. The authors' placing pose (0.70, -0.12) (reference/motion.md) lies at
        the border of the right arm's reach in this cell at the tray's height (the grasp IK
        stops 0.8 degrees short at y = -0.10); the default is the belt's point between the
        arms.
      clearance: the box's bottom above the tray surface at release (m): above the tray's
        0.02 m rims, so the tray passes under the held box.
      ik_iterations: Gauss-Newton iterations of the grasp IK (static).
      ik_tol: largest pad pose error of the IK that counts as reached (m or rad).
      warm_start: start the grasp IK from ``q0`` (the previous plan's configuration); False
        starts it from the IK's default guess (elbows bent in front), the same placing
        configuration for the same pose whatever came before.
    """

    point: tuple[float, float] = (0.75, 0.0)
    clearance: float = 0.025
    ik_iterations: int = 40
    ik_tol: float = 1e-4
    warm_start: bool = False

    def __post_init__(self):
        if len(self.point) != 2 or not all(np.isfinite(self.point)):
            raise ValueError(f"point: expected 2 finite numbers, got {self.point!r}")
        if not self.clearance > 0:
            raise ValueError(f"clearance: expected > 0, got {self.clearance!r}")
        if int(self.ik_iterations) < 1:
            raise ValueError(f"ik_iterations: expected >= 1, got {self.ik_iterations!r}")
        if not self.ik_tol > 0:
            raise ValueError(f"ik_tol: expected > 0, got {self.ik_tol!r}")


def _placing_state(robot, landing, v, eta, q0, box_size, r_des, clearance, place, rc):
    """The placing state over ``landing`` (3,) (the box centre on the tray) moving at ``v``
    (3,): ``(ReleaseState, flight_time)``."""
    dtype = q0.dtype
    drop = jnp.zeros(3, dtype).at[2].set(clearance)
    t_fall = jnp.sqrt(2.0 * clearance / projectile.GRAVITY)
    v_h = v.at[2].set(0.0)
    x_r = landing + drop - t_fall * v_h
    # One correction for the drag's effect on the fall's horizontal drift (millimetres).
    land = projectile.landing(x_r, v_h, eta, landing[2], early_exit=True)
    x_r = x_r + jnp.where(land.reached, (landing - land.position).at[2].set(0.0), 0.0)
    land = projectile.landing(x_r, v_h, eta, landing[2], early_exit=True)
    q, residual = grasp_configuration(robot, x_r, r_des, box_size,
                                      q_guess=q0 if place.warm_start else None,
                                      iterations=place.ik_iterations)
    gk = dual_grasp_kinematics(robot, q)
    a = jnp.concatenate([gk.jac_o, relative_jacobian(gk.tools, box_size[1])])  # (12, 14)
    b = jnp.concatenate([v_h, jnp.zeros(9, dtype)])
    dq = a.T @ jnp.linalg.solve(a @ a.T + 1e-10 * jnp.eye(12, dtype=dtype), b)
    check = _check_kernel(robot, q, dq, landing, eta, box_size[1], r_des, rc)
    reached = residual <= place.ik_tol
    status = jnp.where(reached, check.status, ReleaseStatus.JOINT_LIMITS).astype(jnp.int32)
    feasible = reached & check.feasible
    rel = ReleaseState(q=q, dq=dq, position=gk.object_position, velocity=gk.jac_o[:3] @ dq,
                       rotation=gk.object_rotation, angular_velocity=gk.jac_o[3:] @ dq,
                       feasible=feasible, landing_error=check.landing_error,
                       iterations=jnp.int32(place.ik_iterations), status=status, check=check)
    return rel, jnp.where(land.reached, land.time, jnp.inf).astype(dtype)


@highest_precision
def place_kernel(robot: DualArm, target_position, target_velocity, eta, q0, box_size, r_des,
                 cfg: PlannerConfig = PlannerConfig(), place: PlaceConfig = PlaceConfig(),
                 robot_position=None) -> TossPlan:
    """The place plan for one target (module docstring): a pure function.

    Single instance; batch with ``jax.vmap``. ``cfg`` and ``place`` are static; of ``cfg``
    it uses ``pick_position``, ``motion``, ``intercept`` (``min_time``, ``horizon``,
    ``stationary_speed``), ``release`` (the checks' tolerances), ``land_on_surface`` and
    ``level_target``.

    Args:
      robot: the dual arm.
      target_position: (3,) the tray's position estimate (centre of its surface, m).
      target_velocity: (3,) its velocity estimate (m/s).
      eta: () the object's drag parameter (1/m).
      q0: (14,) start of the grasp IK (holding the box).
      box_size: (3,) the box's edges (m).
      r_des: (3, 3) the box's orientation while placed (level: identity).
      cfg: ``PlannerConfig``; place: ``PlaceConfig``.
      robot_position: (3,) where the box is now (m); ``cfg.pick_position`` when None.

    Returns:
      ``TossPlan`` (same structure as ``plan_kernel``'s; its candidate table has one row).
    """
    dtype = q0.dtype
    p, v, eta, q0, box_size, valid = _plan_inputs(target_position, target_velocity, eta, q0,
                                                  box_size, cfg.level_target)
    inf = jnp.asarray(jnp.inf, dtype)
    ic, mc = cfg.intercept, cfg.motion
    valid = valid & (eta >= 0)
    eta = jnp.maximum(eta, 0.0)
    height = 0.5 * box_size[2] if cfg.land_on_surface else jnp.zeros((), dtype)
    offset = jnp.zeros(3, dtype).at[2].set(height)
    clearance = jnp.asarray(place.clearance, dtype) + (
        jnp.zeros((), dtype) if cfg.land_on_surface else 0.5 * box_size[2])
    pick = jnp.asarray(cfg.pick_position if robot_position is None else robot_position, dtype)
    speed = jnp.linalg.norm(v)
    stationary = speed < ic.stationary_speed
    direction = jnp.where(stationary, 0.0, v / jnp.maximum(speed, 1e-30))
    point = jnp.asarray(place.point, dtype)
    v_xy = v[:2]
    t_near = jnp.dot(point - p[:2], v_xy) / jnp.maximum(jnp.dot(v_xy, v_xy), 1e-30)
    t_min = jnp.asarray(ic.min_time, dtype)
    horizon = jnp.asarray(ic.horizon, dtype)

    def evaluate(t):
        t = jnp.where(stationary, 0.0, jnp.clip(t, t_min, horizon))
        x_i = p + t * v
        icpt = Intercept(x_i, t, jnp.zeros((), dtype), jnp.ones((), bool),
                         jnp.where(stationary, InterceptStatus.TARGET_STATIONARY,
                                   InterceptStatus.OK).astype(jnp.int32),
                         direction, t * speed)
        landing = x_i + offset
        rel, flight = _placing_state(robot, landing, v, eta, q0, box_size, r_des, clearance,
                                     place, cfg.release)
        motion = ds_motion_kernel(pick, rel.position, mc.gain, mc.max_speed, mc.tol,
                                  mc.max_time)
        go = _state_to_go_kernel(icpt, jnp.where(jnp.isfinite(flight), flight, 0.0),
                                 motion.path_length, motion.average_speed, speed)
        return icpt, landing, rel, flight, motion, go

    first = evaluate(t_near)
    # Too late for the closest point: the earliest point the robot can make (evaluated only
    # then: one branch outside vmap).
    late = first[5].status == InterceptStatus.TOO_LATE
    icpt, landing, rel, flight, motion, go = jax.lax.cond(
        late, lambda: evaluate(jnp.maximum(t_near, first[5].interception_duration + 1e-3)),
        lambda: first)
    in_time = (go.status == InterceptStatus.OK) | (go.status == InterceptStatus.TARGET_STATIONARY)
    usable = rel.feasible & jnp.isfinite(flight) & motion.reached & in_time
    s = PlanStatus
    beyond = ~stationary & (t_near > horizon)  # the tray is not there within the horizon
    usable = usable & ~beyond
    icpt = icpt._replace(tossable=~beyond, status=jnp.where(
        beyond, InterceptStatus.NO_TOSSABLE_POINT, icpt.status).astype(jnp.int32))
    status = jnp.where(~valid, s.INVALID_INPUT,
                       jnp.where(beyond, s.NO_INTERCEPT, jnp.where(usable, s.OK,
                                 jnp.where(~rel.feasible, s.NO_FEASIBLE_RELEASE,
                                           s.TOO_LATE))))
    table = PlanCandidates(icpt.time[None], landing[None], icpt.likelihood[None],
                           rel.status[None], jnp.where(rel.feasible, go.start_time, inf)[None],
                           jnp.ones(1, bool), usable[None])
    return TossPlan(status=status.astype(jnp.int32), intercept=icpt, landing_position=landing,
                    release=rel, flight_time=flight, min_speed=jnp.linalg.norm(rel.velocity),
                    motion=motion, state_to_go=go,
                    start_time=jnp.where(usable, go.start_time, inf), candidates=table,
                    target_position=p, target_velocity=v, eta=eta)


_place_jit = jax.jit(place_kernel, static_argnames=("cfg", "place"))


def plan_place(target_position, target_velocity, *, eta=None, obj: TossObject | None = None,
               robot: DualArm | None = None, q0=None, config: PlannerConfig = PlannerConfig(),
               place: PlaceConfig = PlaceConfig()) -> TossPlan:
    """Plan placing the box on a moving target (the eager front of ``place_kernel``).

    Args:
      target_position: (3,) the tray's position estimate: the centre of its surface (m).
      target_velocity: (3,) its velocity estimate (m/s).
      eta: the object's drag parameter (1/m); ``obj.eta`` when None.
      obj: the ``TossObject``; the paper's box when None.
      robot: the dual arm; ``DualArm.default()`` when None.
      q0: (14,) start of the grasp IK; the default grasp when None.
      config: ``PlannerConfig``; place: ``PlaceConfig``.

    Returns:
      ``TossPlan``; ``status_message(plan.status)`` explains a failure.

    Raises:
      ValueError: wrong shapes.
    """
    P._check_target(target_position, target_velocity, "place_kernel")
    if not isinstance(config, PlannerConfig) or not isinstance(place, PlaceConfig):
        raise TypeError("config, place: expected a PlannerConfig and a PlaceConfig")
    obj = TossObject.paper_box() if obj is None else obj
    dtype = jnp.result_type(jnp.asarray(target_position), jnp.float32)
    robot_, _, _, q_default, size, r_des, _ = P._prepared(robot, None, None, obj, dtype)
    if q0 is None:
        q0 = q_default
    else:
        check_array("q0", q0, last_dims=(14,), finite=False)
        q0 = jnp.asarray(q0, dtype)
    eta = obj.eta if eta is None else eta
    return _place_jit(robot_, jnp.asarray(target_position, dtype),
                      jnp.asarray(target_velocity, dtype), jnp.asarray(eta, dtype), q0, size,
                      r_des, cfg=config, place=place)
