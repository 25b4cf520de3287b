"""Closed-loop episodes in kinematic simulation: the controller against a moving tray.

One episode, as one XLA program (``episode``): the tray moves along its belt profile
(``jaxtoss.sim.scenario``); motion capture measures it at 120 Hz with noise; the estimator
(``jaxtoss.motion.estimation``) tracks it; at 10 Hz, while the robot waits in standby, the
toss is planned again from the current estimate (``jaxtoss.planning.plan_kernel``, warm-started
from the previous plan's release configuration, and its stroke, ``motion_plan``); at 200 Hz the
controller (``jaxtoss.motion.controller``) commands joint velocities, which the simulation
integrates exactly (``q += dt dq``: piecewise-constant commands). The box is carried rigidly
while grasped (the pads' midpoint); at the controller's release event it leaves with the
velocity the command gives it (``J_o dq``) and flies under the exact model (Eq. 8,
``jaxtoss.flight.projectile.landing``) until its centre reaches the landing plane, the tray
surface plus half the box's height: that is where the box touches down, and where the
planner aims (``PlannerConfig.land_on_surface``).

Where the re-plan runs: inside the episode's program, at the 10 Hz boundaries of the loop,
and only while in standby: the robot commits to the plan when it leaves standby (the paper's
adaptation, beta and alpha, then absorbs the target's perturbations), except while it holds
the box before the stroke and the target no longer approaches the committed intercept (pulled
back, or past it): then it re-plans at 10 Hz and takes the first OK plan. Keeping it inside
jit lets whole batches of episodes run as one program (``jax.vmap`` on a GPU, ``lax.map`` on
a CPU, where each episode skips the work it does not need); a host-side re-plan would
serialise the episodes.

References:
  M. Bombile, A. Billard, Sec. 6-7 (the controller and its experiments).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxtoss._precision import highest_precision
from jaxtoss.flight import projectile
from jaxtoss.motion import controller as C
from jaxtoss.motion import estimation as E
from jaxtoss.planning import planner as P
from jaxtoss.planning.interception import InterceptConfig
from jaxtoss.planning.release import ReleaseStatus
from jaxtoss.planning.robot_motion import MotionEstimateConfig
from jaxtoss.robot import dual_grasp_kinematics
from jaxtoss.sim import episodes as EP
from jaxtoss.sim import scenario as S

__all__ = ["KinematicConfig", "Models", "episode"]


@dataclasses.dataclass(frozen=True)
class KinematicConfig:
    """Settings of the kinematic episodes (hashable: static under jit).

    Attributes:
      controller: ``ControllerConfig``.
      planner: ``PlannerConfig`` of the re-plans in standby.
      carry_planner: ``PlannerConfig`` of the re-plans with the box in hand (a lost plan):
        the robot's path estimate runs at the transport's gain (``ControllerConfig.
        transport_gain``, 4 1/s), not the reach's slower 1.5, since the box is already held,
        and intercepts no sooner than 1.2 s ahead (transport, stroke and flight take ~0.9 s:
        the plan must leave the robot time to get there).
      estimator: ``EstimatorConfig``.
      replan_period: ticks between two re-plans (20: 10 Hz at 200 Hz, the paper's rate).
      replan_lookahead: re-plan every period only while the robot is due to start within
        this time, or has no usable plan (s)...
      slow_replan_every: ... otherwise every this many periods (the target is far: the plan
        cannot change the robot's motion yet; 10: 1 Hz).
    """

    controller: C.ControllerConfig = C.ControllerConfig()
    planner: P.PlannerConfig = P.PlannerConfig()
    carry_planner: P.PlannerConfig = P.PlannerConfig(
        motion=MotionEstimateConfig(gain=4.0), intercept=InterceptConfig(min_time=1.2))
    estimator: E.EstimatorConfig = E.EstimatorConfig()
    replan_period: int = 20
    replan_lookahead: float = 0.5
    slow_replan_every: int = 10

    def __post_init__(self):
        for name in ("replan_period", "slow_replan_every"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name}: expected >= 1, got {getattr(self, name)!r}")
        if not self.replan_lookahead >= 0:
            raise ValueError(f"replan_lookahead: expected >= 0, got {self.replan_lookahead!r}")


class Models(NamedTuple):
    """The constant inputs of an episode (pytrees, built once by the front)."""

    robot: object  # DualArm
    tmap: object  # ThrowingMap
    workspace: object  # TossableWorkspace
    setup: C.ControllerSetup
    q_grasp: jax.Array  # (14,) start of the first release solve
    box_size: jax.Array  # (3,)
    eta: jax.Array  # ()
    r_des: jax.Array  # (3, 3)


class _Record(NamedTuple):
    released: jax.Array
    release_time: jax.Array
    release_position: jax.Array
    release_velocity: jax.Array
    planned_position: jax.Array
    planned_velocity: jax.Array
    started: jax.Array  # time the robot left standby (inf: never)
    back: jax.Array  # time it was back at standby after leaving (inf: never)
    ever_planned: jax.Array
    plan_time: jax.Array  # when the plan in force was made (s)


class _Carry(NamedTuple):
    tick: jax.Array
    q: jax.Array
    ctrl: C.ControllerState
    est: E.EstimatorState
    plan: P.TossPlan
    mplan: C.MotionPlan
    record: _Record
    key: jax.Array


class _Trace(NamedTuple):
    time: jax.Array
    q: jax.Array
    dq: jax.Array
    object_position: jax.Array
    target_position: jax.Array
    target_estimate: jax.Array
    beta: jax.Array
    alpha: jax.Array
    phase: jax.Array


@highest_precision
def episode(scenario: S.Scenario, models: Models, key, cfg: KinematicConfig, trace: bool = False):
    """One episode (see the module docstring): ``(Episodes of one episode, trace or None)``.

    Single instance; batch with ``jax.vmap`` over ``key`` (or ``lax.map``).

    Args:
      scenario: ``Scenario`` (static).
      models: ``Models``.
      key: PRNG key of the episode.
      cfg: ``KinematicConfig`` (static).
      trace: static; also return per-tick time series (``_Trace`` of length n_ticks).
    """
    dtype = models.q_grasp.dtype
    inf = jnp.asarray(jnp.inf, dtype)
    dt = scenario.control_dt
    n_ticks = scenario.n_control_steps
    period = cfg.replan_period
    n_periods = -(-n_ticks // period)
    rate_ratio = scenario.measurement_rate / scenario.control_rate
    k_params, k_meas = jax.random.split(key)
    params = S.sample_episode(scenario, k_params, dtype)
    robot, setup = models.robot, models.setup
    ccfg = cfg.controller

    def plan_from(est: E.TargetEstimate, q0, start=None, planner=cfg.planner):
        return P.plan_kernel(robot, models.tmap, models.workspace, est.position, est.velocity,
                             models.eta, q0, models.box_size, models.r_des, planner,
                             robot_position=start)

    def tray_at(t):
        return S.tray_state(scenario, params, t)[0]

    # A blank plan to start from (no estimate yet: its status is not OK).
    zero3 = jnp.zeros(3, dtype)
    blank_plan = jax.tree.map(jnp.zeros_like, jax.eval_shape(plan_from, E.TargetEstimate(
        zero3, zero3, jnp.zeros((), dtype), jnp.zeros((6, 6), dtype), jnp.int32(0)),
        models.q_grasp))
    blank_plan = blank_plan._replace(status=jnp.int32(P.PlanStatus.NO_INTERCEPT),
                                     release=blank_plan.release._replace(q=models.q_grasp))
    blank_mplan = C.motion_plan(robot, blank_plan, setup, ccfg)
    blank_mplan = blank_mplan._replace(ok=jnp.zeros((), bool))
    q_init = setup.q_standby
    ctrl0 = C.init_controller(blank_mplan, q_init)
    est0 = E.init(cfg.estimator, dtype=dtype)
    rec0 = _Record(jnp.zeros((), bool), inf, zero3, zero3, zero3, zero3, inf, inf,
                   jnp.zeros((), bool), jnp.zeros((), dtype))
    carry0 = _Carry(jnp.int32(0), q_init, ctrl0, est0, blank_plan, blank_mplan, rec0, k_meas)

    def tick(c: _Carry, _):
        t = c.tick.astype(dtype) * dt
        # Motion capture: the frames of (t - dt, t] (at most one at 120 Hz / 200 Hz).
        f_now = jnp.floor(c.tick * rate_ratio).astype(jnp.int32)
        f_before = jnp.floor((c.tick - 1) * rate_ratio).astype(jnp.int32)
        t_frame = f_now.astype(dtype) / scenario.measurement_rate
        new_frame = (f_now > f_before) | (c.tick == 0)
        key, k = jax.random.split(c.key)
        z = S.measure(scenario, params, t_frame, k)
        est = jax.lax.cond(new_frame, lambda e: E.update(e, z, t_frame, cfg.estimator),
                           lambda e: e, c.est)
        estimate = E.estimate(est, t, cfg.estimator)
        state, cmd = C.controller_step(c.ctrl, c.q, jnp.zeros_like(c.q), estimate, c.mplan, t,
                                       robot, setup, ccfg)
        r = c.record
        rel = cmd.release & ~r.released
        v_box = cmd.object_velocity  # the kinematics of this tick, from the controller
        left = (c.ctrl.phase == C.Phase.STANDBY) & (state.phase != C.Phase.STANDBY)
        home = (state.phase == C.Phase.DONE) & (c.ctrl.phase != C.Phase.DONE)
        record = _Record(
            released=r.released | rel,
            release_time=jnp.where(rel, t, r.release_time),
            release_position=jnp.where(rel, cmd.object_position, r.release_position),
            release_velocity=jnp.where(rel, v_box, r.release_velocity),
            planned_position=jnp.where(rel, state.plan.release_position, r.planned_position),
            planned_velocity=jnp.where(rel, state.plan.release_velocity, r.planned_velocity),
            started=jnp.where(left & jnp.isinf(r.started), t, r.started),
            back=jnp.where(home, t, r.back),
            ever_planned=r.ever_planned, plan_time=r.plan_time)
        out = None
        if trace:
            out = _Trace(t, c.q, cmd.dq, cmd.object_position, tray_at(t), estimate.position,
                         cmd.beta, cmd.alpha, cmd.phase)
        return _Carry(c.tick + 1, c.q + dt * cmd.dq, state, est, c.plan, c.mplan, record,
                      key), out

    def one_period(c: _Carry, _):
        t = c.tick.astype(dtype) * dt
        estimate = E.estimate(c.est, t, cfg.estimator)
        waiting = c.ctrl.phase == C.Phase.STANDBY
        # 10 Hz near the start (or without a usable plan), slower while the start is far.
        index = c.tick // cfg.replan_period
        soon = (~c.mplan.ok) | (c.record.plan_time + c.plan.start_time - t
                                < cfg.replan_lookahead)
        due = soon | (index % cfg.slow_replan_every == 0)
        # Holding the box before the stroke with the committed intercept lost: re-plan at
        # 10 Hz (the controller adopts an OK plan; ``ControllerConfig.replan_alpha``).
        lost = (c.ctrl.phase == C.Phase.TRANSPORT) & (
            (c.ctrl.alpha < cfg.controller.replan_alpha) | c.ctrl.late)
        usable = (waiting & due | lost) & (estimate.status == E.EstimatorStatus.OK)
        # Warm start from the last plan's release configuration while it holds the box.
        warm = (c.plan.release.status != ReleaseStatus.BAD_START) & jnp.all(
            jnp.isfinite(c.plan.release.q)) & c.record.ever_planned
        q0 = jnp.where(warm, c.plan.release.q, models.q_grasp)

        # The robot's path starts at the pallet, or where the box is when it is held.
        start = jnp.where(lost, dual_grasp_kinematics(robot, c.q).object_position,
                          jnp.asarray(cfg.planner.pick_position, dtype))

        def replan(_):
            new = jax.lax.cond(lost, lambda: plan_from(estimate, q0, start, cfg.carry_planner),
                               lambda: plan_from(estimate, q0, start))
            return new, C.motion_plan(robot, new, setup, ccfg)

        plan, mplan = jax.lax.cond(usable, replan, lambda _: (c.plan, c.mplan), None)
        record = c.record._replace(ever_planned=c.record.ever_planned | usable,
                                   plan_time=jnp.where(usable, t, c.record.plan_time))
        c = c._replace(plan=plan, mplan=mplan, record=record)
        return jax.lax.scan(tick, c, None, length=period)

    if trace:
        c, traces = jax.lax.scan(one_period, carry0, None, length=n_periods)
    else:
        # Without a trace the episode ends once the robot is done (DONE is final): a loop
        # over the 10 Hz periods that stops there (outside vmap, the rest is not computed).
        def more(cp):
            c, i = cp
            return (i < n_periods) & (c.ctrl.phase != C.Phase.DONE)

        def period_body(cp):
            c, i = cp
            return one_period(c, None)[0], i + 1

        c, _ = jax.lax.while_loop(more, period_body, (carry0, jnp.int32(0)))
    r = c.record
    # The flight, once: from the actual release to the landing plane.
    land = projectile.landing(r.release_position, r.release_velocity, models.eta,
                              scenario.landing_height)
    landed = r.released & land.reached
    t_land = jnp.where(landed, r.release_time + land.time, inf)
    tray = jnp.where(landed, S.tray_state(scenario, params, jnp.where(landed, t_land, 0.0))[0],
                     inf)
    land_pos = jnp.where(landed, land.position, inf)
    err = S.tray_plane_coordinates(scenario, land_pos, tray)
    inside = EP.in_tray(err, scenario.tray_size)
    s = EP.EpisodeStatus
    ctrl_status = c.ctrl.status
    status = jnp.where(
        inside, s.OK,
        jnp.where(landed, s.MISSED_TRAY,
                  jnp.where(ctrl_status == C.ControllerStatus.RETREATED, s.RETREATED,
                            jnp.where(~r.ever_planned | (c.mplan.ok == 0) & ~r.released,
                                      s.NO_PLAN, s.TIMEOUT))))
    cycle = jnp.where(jnp.isfinite(r.back) & jnp.isfinite(r.started), r.back - r.started, inf)
    ep = EP.Episodes(status.astype(jnp.int32), land_pos, tray, err, inside,
                     jnp.where(r.released, r.release_position, inf),
                     jnp.where(r.released, r.release_velocity, inf),
                     jnp.where(r.released, r.planned_position, inf),
                     jnp.where(r.released, r.planned_velocity, inf),
                     r.release_time, t_land, cycle)
    if trace:
        traces = jax.tree.map(lambda a: a.reshape((-1,) + a.shape[2:])[:n_ticks], traces)
        return ep, traces
    return ep, None
