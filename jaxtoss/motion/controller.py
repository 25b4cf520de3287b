"""The dual-arm toss controller (Sec. 6, problem P3): phases, adaptation and IK at 200 Hz.

Each control tick (``controller_step``) maps the robot's joint state, the target's estimate
(``jaxtoss.motion.estimation``) and the latest plan (``MotionPlan``, from
``jaxtoss.planning.plan_toss`` / ``replan`` at 10 Hz) to a joint-velocity command:

============  ==============================================================================
phase         what the arms do
============  ==============================================================================
STANDBY       hold the standby poses (``reference/motion.md``) until the target reaches its
              state-to-go (Eq. 36): the time left before the release is due equals the
              robot's predicted time for reach, transport and stroke
REACH, GRAB   ``ds.reach_ds``: the pads to the pre-grasp points on the box's y faces, then the
              relative motion closes on them (GRAB once closing); attractors blended with
              standby by alpha (Eq. 40-41), speed modulated by beta (Eq. 38-39)
TRANSPORT     the box, held (``J_rel dq = -k e``), carried by a linear DS to the start of the
              toss stroke (``jaxtoss.motion.stroke``), the redundancy steered to the stroke's
              first configuration; it waits there (at rest) until the stroke must start
TOSS          the stroke played forward (joint-space reference with feedback): it passes
              through the planned release state exactly; beta is frozen (the paper's option)
RELEASE       the tick the box leaves the pads, with the planned release velocity
RETRACT       ``ds.retract_ds`` back to standby, within the acceleration limits (after the
              optional follow-through: the pads follow the free box while they open)
DONE          at standby
============  ==============================================================================

Why a joint-space stroke for the toss and not only the task-space toss DS
(``ds.toss_ds``): the release velocity is feasible only in the planned release
configuration, where joints sit at their velocity limits, and reaching it needs the joints'
range and acceleration (Eq. 26-27). The stroke, the release state integrated backwards under
braking within the acceleration limits, is grasp-consistent at every tick and ends exactly in
``(q_r, dq_r)``; a task-space DS through ``x_r`` with ``v_r`` leaves the configuration, hence the
feasibility of the velocity, to the null space.

When the release is due: when the target, at its average speed ``v_bar^t`` (Eq. 37), reaches
the intercept less the flight. With a ``periodic`` model of the belt
(``jaxtoss.motion.periodic``, an option beyond the paper) the target's predicted arrival
``tau`` there sets the speed instead, ``to_go / tau``, in that timing and in beta.

Every phase's desired motion is computed each tick (cheap) and selected; one differential-IK
QP (``jaxtoss.motion.ik``) turns it into joint velocities within the joint position, velocity
and acceleration limits. Statuses (``ControllerStatus``): a stale target estimate, no usable
plan, an invalid robot state or a target that left for good keep the robot in standby (or
bring it back) with zero or retracting commands; nothing non-finite reaches a command.

References:
  M. Bombile, A. Billard, Sec. 6 (Eq. 31, 36, 38-41); reference/motion.md (phases, gains).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxtoss._precision import highest_precision
from jaxtoss.flight.projectile import GRAVITY
from jaxtoss.motion import adaptation as A
from jaxtoss.motion import ds as D
from jaxtoss.motion.controller_config import ControllerConfig, ControllerStatus, Phase
from jaxtoss.motion.estimation import EstimatorStatus, TargetEstimate
from jaxtoss.motion.ik import ik_step
from jaxtoss.motion.periodic import PeriodicModel, arrival_time
from jaxtoss.motion.stroke import Stroke, toss_stroke
from jaxtoss.planning.interception import ds_motion_kernel
from jaxtoss.planning.planner import PlanStatus, TossPlan
from jaxtoss.robot import DualArm, box_grasp_poses, dual_tool_kinematics
from jaxtoss.robot.closure import (
    box_rotation,
    grasp_configuration,
    relative_jacobian,
    tool_pose_ik,
)

__all__ = [
    "Command",
    "ControllerConfig",
    "ControllerSetup",
    "ControllerState",
    "ControllerStatus",
    "MotionPlan",
    "Phase",
    "controller_setup",
    "controller_step",
    "init_controller",
    "motion_plan",
]


class ControllerSetup(NamedTuple):
    """What the controller needs to know of the cell (arrays; ``controller_setup``).

    Attributes:
      q_standby: (14,) standby configuration.
      standby_pads: (2, 3) standby pad positions; standby_rotations: (2, 3, 3).
      q_grasp: (14,) configuration holding the box on the pallet.
      box_position: (3,) the box's centre on the pallet; box_rotation: (3, 3).
      box_width: () the box's edge between the pads (m).
    """

    q_standby: jax.Array
    standby_pads: jax.Array
    standby_rotations: jax.Array
    q_grasp: jax.Array
    box_position: jax.Array
    box_rotation: jax.Array
    box_width: jax.Array


class MotionPlan(NamedTuple):
    """A toss plan as the controller executes it (``motion_plan``).

    Attributes:
      ok: () bool: the plan is OK and its stroke feasible.
      status: () int32 ``PlanStatus`` of the plan.
      intercept: (3,) the tray point of the interception ``x_I`` (m).
      direction: (3,) unit direction of the target's motion when planned.
      flight_time: () planned flight (s).
      q_release, dq_release: (14,) the planned release state.
      release_position, release_velocity: (3,) the box at release (m, m/s).
      stroke: ``Stroke`` ending in the release state.
      transport_time: () predicted time of the transport from the pallet to the stroke (s).
    """

    ok: jax.Array
    status: jax.Array
    intercept: jax.Array
    direction: jax.Array
    flight_time: jax.Array
    q_release: jax.Array
    dq_release: jax.Array
    release_position: jax.Array
    release_velocity: jax.Array
    stroke: Stroke
    transport_time: jax.Array


class ControllerState(NamedTuple):
    """The controller's memory between ticks.

    Attributes:
      phase: () int32 ``Phase``.
      status: () int32 ``ControllerStatus``.
      grasped: () bool, the box is held.
      released: () bool, the box was released (tossed).
      dq_prev: (14,) the previous command.
      beta: ``adaptation.BetaState``.
      alpha: () the last attractor-adaptation factor.
      plan: ``MotionPlan`` committed to when the robot left standby.
      stroke_index: () int32 tick of the stroke.
      receding: () time the target has been receding (s).
      release_time: () time of the release (s; inf before).
      late: () bool, holding the box at the stroke's start after the stroke should have
        begun (by more than ``late_tol``): the committed plan is lost.
    """

    phase: jax.Array
    status: jax.Array
    grasped: jax.Array
    released: jax.Array
    dq_prev: jax.Array
    beta: A.BetaState
    alpha: jax.Array
    plan: MotionPlan
    stroke_index: jax.Array
    receding: jax.Array
    release_time: jax.Array
    late: jax.Array


class Command(NamedTuple):
    """One tick's output.

    Attributes:
      dq: (14,) joint-velocity command (rad/s), always finite, within the limits.
      release: () bool, the box leaves the pads at this tick (with ``J_o dq``).
      grasped: () bool, the box is held during this tick.
      phase, status: () int32.
      beta, alpha: () the adaptation factors of this tick.
      release_due: () time left before the release is due (s; inf when unknown).
      object_position: (3,) the box's centre as held at the measured ``q`` (the pads'
        midpoint, m).
      object_velocity: (3,) the velocity ``J_o dq`` the command gives it (m/s): the release
        velocity at the release tick.
    """

    dq: jax.Array
    release: jax.Array
    grasped: jax.Array
    phase: jax.Array
    status: jax.Array
    beta: jax.Array
    alpha: jax.Array
    release_due: jax.Array
    object_position: jax.Array
    object_velocity: jax.Array


# --------------------------------------------------------------------------------------------
# Set-up and plans.


def _standby_rotations(tilt, dtype):
    """(2, 3, 3) the grasp orientations (rotations about x by +-pi/2) turned by +-tilt."""
    rots = []
    for sign in (1.0, -1.0):
        a = sign * (math.pi / 2 + tilt)
        c, s = math.cos(a), math.sin(a)
        rots.append(np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]))
    return jnp.asarray(np.stack(rots), dtype)


def controller_setup(robot: DualArm, box_size, pick_position, cfg: ControllerConfig =
                     ControllerConfig(), dtype=jnp.float32) -> ControllerSetup:
    """The cell's constants (eager: two inverse-kinematics solves).

    Raises:
      RuntimeError: the standby poses or the grasp on the pallet are out of reach.
    """
    rots = _standby_rotations(cfg.standby_tilt, dtype)
    pads = jnp.asarray([cfg.standby_left, cfg.standby_right], dtype)
    pick = jnp.asarray(pick_position, dtype)
    q_grasp, res = jax.jit(grasp_configuration)(robot, pick, box_size=jnp.asarray(box_size,
                                                                                   dtype))
    if not float(res) < 1e-3:
        raise RuntimeError(f"controller_setup: the box at {pick_position} is out of reach")
    # Standby in the grasp's IK branch (the release solver starts from that grasp, so the
    # planned release configurations are in it too): the IK starts from the grasp, moving
    # the pads there in small steps.
    ik = jax.jit(tool_pose_ik, static_argnames=("iterations",))
    _, grasp_pads = box_grasp_poses(jnp.eye(3, dtype=dtype), pick, jnp.asarray(box_size, dtype))
    grasp_rots = dual_tool_kinematics(robot, q_grasp).rotation
    q_stb = q_grasp
    for frac in np.linspace(0.1, 1.0, 10):
        goal_p = (1 - frac) * grasp_pads + frac * pads
        goal_r = jax.vmap(D.slerp, in_axes=(0, 0, None))(grasp_rots, rots, frac)
        q_stb, res = ik(robot, goal_r, goal_p, q_stb, iterations=60)
    if not float(res) < 1e-4:
        raise RuntimeError(f"controller_setup: standby poses out of reach (IK residual {res})")
    return ControllerSetup(q_stb.astype(dtype), pads, rots, q_grasp.astype(dtype), pick,
                           jnp.eye(3, dtype=dtype), jnp.asarray(box_size[1], dtype))


@highest_precision
def motion_plan(robot: DualArm, plan: TossPlan, setup: ControllerSetup,
                cfg: ControllerConfig = ControllerConfig()) -> MotionPlan:
    """The plan as the controller executes it: the stroke and the transport's duration.

    Single instance; batch with ``jax.vmap``.
    """
    r = plan.release
    dtype = r.q.dtype
    stroke = toss_stroke(robot, r.q, r.dq, setup.box_width, dt=cfg.dt)
    transport = ds_motion_kernel(setup.box_position, stroke.start_position, cfg.transport_gain,
                                 cfg.transport_speed, cfg.arrive_tol, jnp.inf)
    v = plan.target_velocity
    speed = jnp.linalg.norm(v)
    direction = jnp.where(speed > 0, v / jnp.maximum(speed, 1e-30), 0.0)
    ok = (plan.status == PlanStatus.OK) & stroke.ok
    return MotionPlan(ok, plan.status, plan.intercept.position, direction,
                      jnp.where(ok, plan.flight_time, 0.0).astype(dtype), r.q, r.dq,
                      r.position, r.velocity, stroke, transport.duration.astype(dtype))


def init_controller(plan: MotionPlan, q) -> ControllerState:
    """The controller at rest in standby."""
    dtype = q.dtype
    zero = jnp.zeros((), dtype)
    return ControllerState(jnp.int32(Phase.STANDBY), jnp.int32(ControllerStatus.OK),
                           jnp.zeros((), bool), jnp.zeros((), bool), jnp.zeros_like(q),
                           A.init_beta(dtype), jnp.ones((), dtype), plan, jnp.int32(0), zero,
                           jnp.asarray(jnp.inf, dtype), jnp.zeros((), bool))


# --------------------------------------------------------------------------------------------
# The tick.


def _reach_time(pads, setup: ControllerSetup, cfg: ControllerConfig):
    """Predicted time of the reach and grab from the pads' positions (s): the reach DS runs
    at no less than the contact speed (its speed floor), then closes over the approach
    distance at the contact speed."""
    mid = 0.5 * (pads[0] + pads[1])
    distance = jnp.linalg.norm(mid - setup.box_position)
    return (distance + cfg.ds.approach_distance) / cfg.ds.contact_speed


def _limits_ok(robot, q, tol):
    q_min = jnp.concatenate([jnp.asarray(a.q_min, q.dtype) for a in robot.arms])
    q_max = jnp.concatenate([jnp.asarray(a.q_max, q.dtype) for a in robot.arms])
    return jnp.all(q >= q_min - tol) & jnp.all(q <= q_max + tol)


@highest_precision
def controller_step(state: ControllerState, q, dq, estimate: TargetEstimate, plan: MotionPlan,
                    time, robot: DualArm, setup: ControllerSetup,
                    cfg: ControllerConfig = ControllerConfig(),
                    periodic: PeriodicModel | None = None):
    """One control tick (see the module docstring).

    Single instance; batch with ``jax.vmap``.

    Args:
      state: ``ControllerState`` of the previous tick.
      q: (14,) measured joint positions.
      dq: (14,) measured joint velocities (unused by the kinematic law; kept for the physics
        backends' interface).
      estimate: the target's ``TargetEstimate`` at ``time``.
      plan: the latest ``MotionPlan`` (used while in standby; committed when the robot goes).
      time: () current time (s).
      robot: the dual arm.
      setup: ``ControllerSetup``.
      cfg: ``ControllerConfig``.
      periodic: an optional ``jaxtoss.motion.periodic.PeriodicModel`` of the target's motion
        (None: the paper's timing). Where it is ``ok`` and predicts the target's arrival at
        the intercept (``arrival_time``), the effective approach speed ``to_go / tau``
        replaces the average speed ``v_bar^t`` in the release timing and in beta.

    Returns:
      ``(state, Command)``.
    """
    del dq
    dtype = q.dtype
    P = Phase
    inf = jnp.asarray(jnp.inf, dtype)
    valid_q = jnp.all(jnp.isfinite(q)) & _limits_ok(robot, q, cfg.limit_tol)
    q_safe = jnp.where(valid_q, q, setup.q_standby)
    # One forward-kinematics pass per tick (the pads' poses and Jacobians): the box as held
    # follows from it (the pads' midpoint, oriented from the left pad: ``object_pose_from_
    # tools``), and so does its velocity, the mean of the pads' (the first rows of ``J_o =
    # (G^+)^T J_e``: the pads are symmetric about the box's centre).
    tools = dual_tool_kinematics(robot, q_safe)
    pads, rots = tools.position, tools.rotation
    x_box = 0.5 * (pads[0] + pads[1])
    phase = state.phase
    standby = phase == P.STANDBY
    # The plan: the latest one while in standby, the committed one once moving; with the box
    # held before the stroke, a target no longer approaching the committed intercept (it was
    # pulled back, or passed it) lets a new OK plan replace it (the episode re-plans then).
    lost = (phase == P.TRANSPORT) & ((state.alpha < cfg.replan_alpha) | state.late) & plan.ok
    mp = jax.tree.map(lambda a, b: jnp.where(standby | lost, a, b), plan, state.plan)
    est_ok = (estimate.status == EstimatorStatus.OK) & jnp.all(jnp.isfinite(estimate.position))
    x_t = jnp.where(est_ok, estimate.position, 0.0)
    v_t = jnp.where(est_ok, estimate.velocity, 0.0)
    speed_t = jnp.where(est_ok, estimate.average_speed, 0.0)
    # When the release is due: the target reaches the intercept, minus the flight.
    to_go = jnp.dot(mp.intercept - x_t, mp.direction)  # path left along the belt (m)
    if periodic is not None:  # a periodic belt: its predicted arrival sets the speed
        tau = arrival_time(periodic, time, mp.direction, to_go)
        speed_t = jnp.where(est_ok & jnp.isfinite(tau), to_go / jnp.where(
            jnp.isfinite(tau), jnp.maximum(tau, 1e-6), 1.0), speed_t)
    approaching = jnp.dot(v_t, mp.direction) > cfg.adapt.min_target_speed
    due = jnp.where(est_ok & approaching & mp.ok,
                    to_go / jnp.maximum(speed_t, 1e-6) - mp.flight_time, inf)
    alpha = jnp.where(cfg.adaptation & est_ok,
                      A.attractor_adaptation(x_t, v_t, mp.intercept, cfg.adapt), 1.0)
    alpha = jnp.where(est_ok, alpha, 0.0)
    receding = jnp.where(alpha < cfg.give_up_alpha, state.receding + cfg.dt, 0.0)
    t_stroke = mp.stroke.duration
    # Robot's predicted time from here to the release (Eq. 34-35 with the phases).
    t_reach = _reach_time(pads, setup, cfg)
    t_transport = ds_motion_kernel(x_box, mp.stroke.start_position, cfg.transport_gain,
                                   cfg.transport_speed, cfg.arrive_tol, jnp.inf).duration
    robot_time = jnp.where(phase <= P.GRAB, t_reach + mp.transport_time, t_transport) + t_stroke

    # ---- transitions --------------------------------------------------------------------
    gave_up = (receding > cfg.give_up_time) & (phase <= P.TRANSPORT) & ~state.released
    go = standby & mp.ok & est_ok & (due <= robot_time + cfg.start_margin) & (due > 0)
    go &= (alpha > 0.5) & (state.status != ControllerStatus.RETREATED)
    reach = D.reach_ds(pads, rots, setup.box_rotation, setup.box_position, setup.box_width,
                       cfg.ds, standby=setup.standby_pads,
                       standby_rotations=setup.standby_rotations, alpha=alpha)
    in_reach = (phase == P.REACH) | (phase == P.GRAB)
    grab_done = in_reach & reach.contact & (alpha > 0.5)
    stroke = mp.stroke
    q0 = stroke.q[0]
    arrived = ((jnp.linalg.norm(x_box - stroke.start_position) < cfg.arrive_tol)
               & (jnp.max(jnp.abs(q_safe - q0)) < cfg.arrive_joint_tol))
    on_time = due >= t_stroke - cfg.late_tol  # a late stroke would miss: re-plan instead
    toss_now = ((phase == P.TRANSPORT) & arrived & (alpha > 0.5) & on_time
                & (due <= t_stroke + 0.5 * cfg.dt))
    late = (phase == P.TRANSPORT) & ~on_time
    k = jnp.where(phase == P.TOSS, state.stroke_index + 1, 0)
    last = stroke.length - 1
    releasing = ((phase == P.TOSS) & (k >= last)) | (toss_now & (last <= 0))
    # Done at standby, and slow enough that the zero command of DONE is within one tick's
    # acceleration limit (no jump to rest).
    a_max = jnp.concatenate([jnp.asarray(a.ddq_max, dtype) for a in robot.arms])
    stoppable = jnp.all(jnp.abs(state.dq_prev) <= a_max * cfg.dt)
    retract_done = (phase == P.RETRACT) & stoppable & (
        jnp.max(jnp.linalg.norm(pads - setup.standby_pads, axis=-1)) < cfg.done_tol)
    new_phase = phase
    new_phase = jnp.where(go, P.REACH, new_phase)
    new_phase = jnp.where(in_reach & (reach.closing > 0.5), P.GRAB, new_phase)
    new_phase = jnp.where(in_reach & (reach.closing <= 0.5), P.REACH, new_phase)
    new_phase = jnp.where(grab_done, P.TRANSPORT, new_phase)
    new_phase = jnp.where(toss_now, P.TOSS, new_phase)
    new_phase = jnp.where(releasing, P.RELEASE, new_phase)
    new_phase = jnp.where(phase == P.RELEASE, P.RETRACT, new_phase)
    new_phase = jnp.where(retract_done, P.DONE, new_phase)
    # A receding target for good: back to standby (with the box: back to the pallet).
    new_phase = jnp.where(gave_up & (phase <= P.GRAB), P.RETRACT, new_phase)
    grasped = (state.grasped | grab_done) & ~releasing & ~(phase >= P.RELEASE)
    k = jnp.where(new_phase == P.TOSS, jnp.where(phase == P.TOSS, k, 0), 0)
    k = jnp.minimum(k, stroke.q.shape[0] - 1)

    # ---- the desired motion of each phase (all computed, one selected) ---------------------
    mod = A.velocity_modulation(
        state.beta, speed_t, jnp.ones((), dtype),
        jnp.maximum(robot_time - t_stroke, 0.0) + cfg.start_margin,
        to_go, mp.flight_time + t_stroke, jnp.linalg.norm(reach.linear, axis=-1), cfg.adapt,
        released=state.released, freeze=(not cfg.adaptation) | (new_phase >= P.TOSS))
    beta = jnp.where(cfg.adaptation & (new_phase >= P.REACH) & (new_phase <= P.TRANSPORT),
                     mod.beta, 1.0)
    hold = D.retract_ds(pads, rots, setup.standby_pads, setup.standby_rotations, cfg.ds)
    # Transport: the box to the stroke's start (blended with the pallet by alpha).
    r_box = box_rotation(rots)
    # The box's orientation at the stroke's start (a second kinematics pass, only in the
    # transport: one branch only, outside vmap).
    r_s = jax.lax.cond(new_phase == P.TRANSPORT,
                       lambda: box_rotation(dual_tool_kinematics(robot, q0).rotation),
                       lambda: setup.box_rotation)
    target = A.blend_attractor(alpha, stroke.start_position, setup.box_position)
    back = gave_up | (state.status == ControllerStatus.RETREATED)
    target = jnp.where(back, setup.box_position, target)
    v_box = D.linear_ds(x_box, target, cfg.transport_gain, cfg.transport_speed) * beta
    w_box = D.orientation_ds(r_box, jnp.where(alpha > 0.5, r_s, setup.box_rotation),
                             cfg.transport_orientation_gain, cfg.ds.w_max)
    lin, ang = D.rigid_pad_twists(v_box, w_box, x_box, pads)
    # Stroke: the joint reference and its feed-forward.
    q_ref_stroke = stroke.q[k]
    dq_ref_stroke = stroke.dq[k]

    def twist(lin, ang):
        return jnp.concatenate([lin[0], ang[0], lin[1], ang[1]])

    P_ = new_phase
    moving_reach = (P_ == P.REACH) | (P_ == P.GRAB)
    t_des = jnp.where(moving_reach, twist(reach.linear * beta, reach.angular),
                      twist(hold.linear, hold.angular))
    t_des = jnp.where(P_ == P.TRANSPORT, twist(lin, ang), t_des)
    in_toss = (P_ == P.TOSS) | (P_ == P.RELEASE)
    dq_target = jnp.where(P_ == P.RELEASE, mp.dq_release,
                          dq_ref_stroke + cfg.stroke_gain * (q_ref_stroke - q_safe))
    j_e = jnp.concatenate([jnp.concatenate([tools.jacobian[0], jnp.zeros_like(
        tools.jacobian[0])], axis=1), jnp.concatenate([jnp.zeros_like(tools.jacobian[1]),
                                                       tools.jacobian[1]], axis=1)])
    t_des = jnp.where(in_toss, j_e @ dq_target, t_des)
    # Follow-through: the pads go on with the free box's motion (its release velocity, then
    # its fall: gravity) while they open along the line between them, so that no pad slows
    # the box down while it still touches it. Off (the default) it is not compiled at all.
    if cfg.follow_through > 0:
        since = time - state.release_time
        following = (P_ == P.RETRACT) & state.released & (since < cfg.follow_through)
        axis = pads[1] - pads[0]
        axis = axis / jnp.maximum(jnp.linalg.norm(axis), 1e-9)
        v_free = mp.release_velocity - jnp.asarray([0.0, 0.0, GRAVITY], dtype) * jnp.where(
            following, since, 0.0)
        lin_follow = v_free + 0.5 * cfg.open_speed * jnp.stack([-axis, axis])
        t_follow = twist(lin_follow, jnp.zeros_like(lin_follow))
        # The joint velocity nearest the release's that realises it, as the IK's steering,
        # so that steering and task agree.
        dq_follow = mp.dq_release + j_e.T @ jnp.linalg.solve(
            j_e @ j_e.T + 1e-6 * jnp.eye(12, dtype=dtype), t_follow - j_e @ mp.dq_release)
        t_des = jnp.where(following, t_follow, t_des)
    q_ref = jnp.where(moving_reach, setup.q_grasp, setup.q_standby)
    q_ref = jnp.where(P_ == P.TRANSPORT, jnp.where(alpha > 0.5, q0, setup.q_grasp), q_ref)
    q_ref = jnp.where(in_toss, q_ref_stroke, q_ref)
    dq_ff = jnp.where(in_toss, dq_target - cfg.ik.null_gain * (q_ref_stroke - q_safe), 0.0)
    if cfg.follow_through > 0:
        q_ref = jnp.where(following, q_safe, q_ref)
        dq_ff = jnp.where(following, dq_follow, dq_ff)
    held = grasped | (P_ == P.RELEASE)
    # The grab is an impact: the pads' relative velocity vanishes at contact (the
    # acceleration limits of that tick are measured from the rigid part of the motion).
    def rigid_prev():
        jac_rel = relative_jacobian(tools, setup.box_width)
        return state.dq_prev - jnp.linalg.pinv(jac_rel) @ (jac_rel @ state.dq_prev)

    dq_prev = jax.lax.cond(grab_done, rigid_prev, lambda: state.dq_prev)
    idle = (P_ == P.STANDBY) | (P_ == P.DONE)

    def solve(_):
        return ik_step(robot, tools, q_safe, dq_prev, t_des, q_ref, held, setup.box_width,
                       dq_ref=dq_ff, cfg=cfg.ik)

    def rest(_):  # idle: no motion to realise (one branch only, outside vmap)
        return jax.tree.map(jnp.zeros_like, jax.eval_shape(solve, None))._replace(
            ok=jnp.ones((), bool))

    ik = jax.lax.cond(idle | ~valid_q, rest, solve, None)
    cmd = jnp.where(idle | ~valid_q, 0.0, ik.dq)
    # Retreat: before the grasp, standby at once; the box held: to the pallet, then let go.
    placed = back & held & (jnp.linalg.norm(x_box - setup.box_position) < cfg.arrive_tol)
    status = state.status
    status = jnp.where(gave_up, ControllerStatus.RETREATED, status)
    status = jnp.where(standby & ~mp.ok, ControllerStatus.NO_PLAN,
                       jnp.where(standby & (status == ControllerStatus.NO_PLAN) & mp.ok,
                                 ControllerStatus.OK, status))
    lost_target = ~est_ok & (estimate.status != EstimatorStatus.WARMING_UP)
    status = jnp.where(standby & lost_target, ControllerStatus.TARGET_LOST,
                       jnp.where(standby & (status == ControllerStatus.TARGET_LOST) & est_ok,
                                 ControllerStatus.OK, status))
    status = jnp.where(~valid_q, ControllerStatus.INVALID_STATE,
                       jnp.where(status == ControllerStatus.INVALID_STATE, ControllerStatus.OK,
                                 status))
    status = jnp.where(valid_q & ~idle & ~ik.ok, ControllerStatus.IK_FAILED,
                       jnp.where(status == ControllerStatus.IK_FAILED, ControllerStatus.OK,
                                 status))
    new_phase = jnp.where(placed, P.RETRACT, new_phase)
    grasped = grasped & ~placed
    release = (P_ == P.RELEASE) & ~state.released
    new_state = ControllerState(
        phase=new_phase.astype(jnp.int32), status=status.astype(jnp.int32), grasped=grasped,
        released=state.released | release, dq_prev=cmd, beta=mod.state, alpha=alpha,
        plan=mp, stroke_index=k.astype(jnp.int32), receding=receding,
        release_time=jnp.where(release, time, state.release_time), late=late)
    return new_state, Command(cmd, release, held & ~placed, new_phase.astype(jnp.int32),
                              status.astype(jnp.int32), beta, alpha, due, x_box,
                              0.5 * (tools.jacobian[0][:3] @ cmd[:7]
                                     + tools.jacobian[1][:3] @ cmd[7:]))


def box_grasp_pads(setup: ControllerSetup):
    """(2, 3, 3), (2, 3): the pad poses that hold the box on the pallet."""
    return box_grasp_poses(setup.box_rotation, setup.box_position,
                           jnp.full(3, setup.box_width))
