"""The closed-loop agent: target estimation, 10 Hz re-plans and the 200 Hz controller.

The agent is everything on the robot's side of an episode, the same for every plant (the
kinematic simulation of ``jaxtoss.sim.kinematic``; the physics backends): it sees the tray
only through motion-capture frames and the robot only through its measured joint state, and
returns joint-velocity commands. A plant drives it, at every control tick ``k`` (200 Hz):

1. ``mocap_frame(scenario, k)``: which 120 Hz motion-capture frame falls in this tick;
2. ``agent_observe``: the estimator (``jaxtoss.motion.estimation``: Savitzky-Golay and a
   constant-velocity Kalman filter) takes the frame's measured tray position, if any (and,
   with ``KinematicConfig.periodic`` on, the periodic predictor of
   ``jaxtoss.motion.periodic`` takes the frames the estimator used, and re-fits);
3. at the start of every period of ``replan_period`` ticks, ``agent_replan``: the toss is
   planned again from the current estimate (``jaxtoss.planning.plan_kernel``, Sec. 5, warm-
   started from the previous plan's release configuration) with its stroke
   (``jaxtoss.motion.controller.motion_plan``);
4. ``agent_act``: the controller (``controller_step``, Sec. 6, Eq. 31, 36, 38-41) maps the
   measured ``(q, dq)`` to a ``Command``, and the release (actual and planned) is recorded.

Where the re-plan runs: inside the episode's program (inside jit), at the 10 Hz boundaries of
the loop, and only while in standby: the robot commits to the plan when it leaves standby
(the paper's adaptation, beta and alpha, then absorbs the target's perturbations), except
while it holds the box before the stroke and the target no longer approaches the committed
intercept (pulled back, or past it): then it re-plans at 10 Hz and takes the first OK plan.
While the start is far (more than ``replan_lookahead`` ahead) it re-plans at 1 Hz only. A
due re-plan is skipped while the plan in force still predicts the target (event-triggered
re-planning): the current estimate, extrapolated to the plan's intercept time, passes within
``replan_tolerance`` of the plan's intercept point (a re-plan from the same path would return
the same toss, and the controller times the release from the current estimate anyway). Why
inside jit: whole batches of episodes run as one program (``jax.vmap`` on a GPU, ``lax.map``
on a CPU, where each episode skips the work it does not need); a host-side re-plan would
stop every episode at every period and serialise them. Under ``jax.vmap`` the re-plan's
``lax.cond`` would become a select (every member planning at every period: 20x slower
episodes); ``agent_replan`` therefore carries a batching rule (``custom_vmap``): vmapped, it
plans for the batch only in periods where some member re-plans (``agent_replan_batch``).

All functions are single-instance and pure (batch with ``jax.vmap`` or ``lax.map``).

References:
  M. Bombile, A. Billard, Sec. 5-7 (planning, the controller and its experiments).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxtoss.motion import controller as C
from jaxtoss.motion import estimation as E
from jaxtoss.motion import periodic as PD
from jaxtoss.planning import placement as PL
from jaxtoss.planning import planner as P
from jaxtoss.planning.interception import InterceptConfig
from jaxtoss.planning.release import ReleaseStatus
from jaxtoss.planning.robot_motion import MotionEstimateConfig
from jaxtoss.robot import dual_grasp_kinematics
from jaxtoss.sim import scenario as S

__all__ = [
    "STRATEGIES",
    "AgentState",
    "KinematicConfig",
    "Models",
    "Record",
    "ReplanRequest",
    "agent_act",
    "agent_init",
    "agent_observe",
    "agent_replan",
    "agent_replan_batch",
    "mocap_frame",
    "plans_in_rounds",
    "replan_commit",
    "replan_plans",
    "replan_request",
]


#: What the agent does with the box (Sec. 7.3): toss it, or place it (the paper's baseline).
STRATEGIES = ("toss", "place")


@dataclasses.dataclass(frozen=True)
class KinematicConfig:
    """Settings of the agent and the episodes (hashable: static under jit).

    Attributes:
      controller: ``ControllerConfig``.
      planner: ``PlannerConfig`` of the re-plans in standby.
      carry_planner: ``PlannerConfig`` of the re-plans with the box in hand (a lost plan):
        the robot's path estimate runs at the transport's gain (``ControllerConfig.
        transport_gain``, 4 1/s), not the reach's slower 1.5, since the box is already held,
        and intercepts no sooner than 1.2 s ahead (transport, stroke and flight take ~0.9 s:
        the plan must leave the robot time to get there).
      estimator: ``EstimatorConfig``.
      periodic: ``PeriodicConfig`` of the periodic belt predictor (off by default: the
        paper's timing). On, while its fit is trusted, the controller times the release from
        the tray's predicted arrival at the intercept (``controller_step``'s ``periodic``)
        and the re-plans predict the path along the fit's mean velocity (less noisy than
        the Kalman filter's); ``docs/motion.md`` has the measurements.
      replan_period: ticks between two re-plans (20: 10 Hz at 200 Hz, the paper's rate).
      replan_lookahead: re-plan every period only while the robot is due to start within
        this time, or has no usable plan (s)...
      slow_replan_every: ... otherwise every this many periods (the target is far: the plan
        cannot change the robot's motion yet; 10: 1 Hz).
      replan_tolerance: a due re-plan in standby is skipped while the current estimate,
        extrapolated at constant velocity to the plan's intercept time, lies within this
        distance of the plan's intercept point (m; 0, the default: re-plan whenever due).
        Measured (docs/benchmarks.md): 3 mm adopts 5 re-plans an episode instead of 6, 5 mm
        3.7, for a mean landing error of 2.3 / 2.8 mm instead of 1.9.
        Re-plans with the box held (a lost intercept) are never skipped.
      strategy: ``"toss"`` (``plan_kernel``) or ``"place"`` (the pick-and-place baseline of
        Sec. 7.3, ``jaxtoss.planning.placement.place_kernel``: the same phases, the box
        carried over the intercept and released at the tray's velocity).
      place: ``PlaceConfig`` of the place strategy.
      replan_slots: under ``jax.vmap``, plan the members that re-plan in a period in rounds
        of this many (gathered, planned, scattered back; as many rounds as needed), so that
        the planner's batched loops run over the members that plan, not over the whole batch
        (0, the default: the whole batch at once). The same decisions member by member;
        the floats within the release solve's tolerance (a sub-batch of another width rounds
        differently: measured 0.18 mm of landing position, 1.4 mm of release position).
    """

    controller: C.ControllerConfig = C.ControllerConfig()
    planner: P.PlannerConfig = P.PlannerConfig()
    carry_planner: P.PlannerConfig = P.PlannerConfig(
        motion=MotionEstimateConfig(gain=4.0), intercept=InterceptConfig(min_time=1.2))
    estimator: E.EstimatorConfig = E.EstimatorConfig()
    periodic: PD.PeriodicConfig = PD.PeriodicConfig()
    replan_period: int = 20
    replan_lookahead: float = 0.5
    slow_replan_every: int = 10
    replan_tolerance: float = 0.0
    strategy: str = "toss"
    place: PL.PlaceConfig = PL.PlaceConfig()
    replan_slots: int = 0

    def __post_init__(self):
        if self.strategy not in STRATEGIES:
            raise ValueError(f"strategy: expected one of {STRATEGIES}, got {self.strategy!r}")
        for name in ("replan_period", "slow_replan_every"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name}: expected >= 1, got {getattr(self, name)!r}")
        if not int(self.replan_slots) >= 0:
            raise ValueError(f"replan_slots: expected >= 0, got {self.replan_slots!r}")
        for name in ("replan_lookahead", "replan_tolerance"):
            if not float(getattr(self, name)) >= 0:  # also refuses nan
                raise ValueError(f"{name}: expected >= 0, got {getattr(self, name)!r}")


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


class Record(NamedTuple):
    """What the agent did, for the episode's outcome (times in s, inf: never).

    Attributes:
      released: () bool, the box was released.
      release_time: () time of the release.
      release_position, release_velocity: (3,) the box at release, as commanded (the pads'
        midpoint at the measured ``q``, ``J_o dq``).
      planned_position, planned_velocity: (3,) the plan's release state at that tick.
      started: () time the robot left standby.
      back: () time it was back at standby (DONE) after leaving.
      ever_planned: () bool, a re-plan ran at least once.
      plan_time: () when the plan in force was made.
      replans: () int32 re-plans adopted (``KinematicConfig.replan_tolerance`` skips some).
    """

    released: jax.Array
    release_time: jax.Array
    release_position: jax.Array
    release_velocity: jax.Array
    planned_position: jax.Array
    planned_velocity: jax.Array
    started: jax.Array
    back: jax.Array
    ever_planned: jax.Array
    plan_time: jax.Array
    replans: jax.Array


class AgentState(NamedTuple):
    """The agent's memory between ticks.

    Attributes:
      tick: () int32 control ticks so far.
      ctrl: ``ControllerState``.
      est: ``EstimatorState``.
      plan: ``TossPlan`` of the last re-plan; mplan: its ``MotionPlan``.
      record: ``Record``.
      belt: ``PeriodicState`` of the periodic predictor; None when it is off.
    """

    tick: jax.Array
    ctrl: C.ControllerState
    est: E.EstimatorState
    plan: P.TossPlan
    mplan: C.MotionPlan
    record: Record
    belt: PD.PeriodicState | None = None


def _plan_from(models: Models, est: E.TargetEstimate, q0, planner, cfg: KinematicConfig,
               start=None):
    if cfg.strategy == "place":
        return PL.place_kernel(models.robot, est.position, est.velocity, models.eta, q0,
                               models.box_size, models.r_des, planner, cfg.place,
                               robot_position=start)
    return P.plan_kernel(models.robot, models.tmap, models.workspace, est.position,
                         est.velocity, models.eta, q0, models.box_size, models.r_des, planner,
                         robot_position=start)


def agent_init(models: Models, cfg: KinematicConfig) -> AgentState:
    """The agent at rest in standby, with a blank plan (not OK: no estimate yet)."""
    dtype = models.q_grasp.dtype
    inf = jnp.asarray(jnp.inf, dtype)
    zero3 = jnp.zeros(3, dtype)
    blank_est = E.TargetEstimate(zero3, zero3, jnp.zeros((), dtype), jnp.zeros((6, 6), dtype),
                                 jnp.int32(0))
    blank_plan = jax.tree.map(jnp.zeros_like, jax.eval_shape(
        lambda e, q: _plan_from(models, e, q, cfg.planner, cfg), blank_est, models.q_grasp))
    blank_plan = blank_plan._replace(status=jnp.int32(P.PlanStatus.NO_INTERCEPT),
                                     release=blank_plan.release._replace(q=models.q_grasp))
    blank_mplan = C.motion_plan(models.robot, blank_plan, models.setup, cfg.controller)
    blank_mplan = blank_mplan._replace(ok=jnp.zeros((), bool))
    ctrl0 = C.init_controller(blank_mplan, models.setup.q_standby)
    est0 = E.init(cfg.estimator, dtype=dtype)
    rec0 = Record(jnp.zeros((), bool), inf, zero3, zero3, zero3, zero3, inf, inf,
                  jnp.zeros((), bool), jnp.zeros((), dtype), jnp.int32(0))
    belt0 = PD.init_periodic(cfg.periodic, dtype) if cfg.periodic.enabled else None
    return AgentState(jnp.int32(0), ctrl0, est0, blank_plan, blank_mplan, rec0, belt0)


def mocap_frame(scenario: S.Scenario, tick, dtype=None):
    """The motion-capture frame of control tick ``tick``: ``(t_frame, new_frame)``.

    The frames of ``(t - dt, t]`` (at most one at 120 Hz / 200 Hz): ``t_frame`` () the time
    of the latest frame at or before the tick (``dtype``, JAX's default float when None),
    ``new_frame`` () bool, it falls in this tick (always at tick 0).
    """
    tick = jnp.asarray(tick, jnp.int32)
    rate_ratio = scenario.measurement_rate / scenario.control_rate
    f_now = jnp.floor(tick * rate_ratio).astype(jnp.int32)
    f_before = jnp.floor((tick - 1) * rate_ratio).astype(jnp.int32)
    dtype = jnp.zeros(()).dtype if dtype is None else dtype
    t_frame = f_now.astype(dtype) / scenario.measurement_rate
    return t_frame, (f_now > f_before) | (tick == 0)


def agent_observe(agent: AgentState, z, t_frame, new_frame, cfg: KinematicConfig) -> AgentState:
    """The estimator takes the frame ``z`` (3,) measured at ``t_frame`` when ``new_frame``."""
    est = jax.lax.cond(new_frame, lambda e: E.update(e, z, t_frame, cfg.estimator),
                       lambda e: e, agent.est)
    if not cfg.periodic.enabled:
        return agent._replace(est=est)
    used = new_frame & (est.used > agent.est.used)  # the estimator took it (not gated out)
    belt = PD.observe(agent.belt, z, t_frame, used, cfg.periodic)
    return agent._replace(est=est, belt=belt)


class ReplanRequest(NamedTuple):
    """Whether and from where one agent re-plans at a period's start (``replan_request``).

    Attributes:
      usable: () bool, the agent re-plans now (and adopts the result).
      lost: () bool, it holds the box before the stroke and lost its intercept: the plan is
        made with ``cfg.carry_planner`` from where the box is.
      estimate: the target's ``TargetEstimate`` at the period's start.
      q0: (14,) the planner's start configuration (the last release's, when usable).
      q: (14,) the measured joints (where the held box is, when ``lost``).
      time: () the period's start (s).
    """

    usable: jax.Array
    lost: jax.Array
    estimate: E.TargetEstimate
    q0: jax.Array
    q: jax.Array
    time: jax.Array


def replan_request(agent: AgentState, q, t, models: Models, cfg: KinematicConfig
                   ) -> ReplanRequest:
    """The re-plan decision of one agent at the start of a period (see the module docstring),
    with the measured joints ``q`` (14,) at time ``t``."""
    ctrl, rec, plan = agent.ctrl, agent.record, agent.plan
    dtype = rec.plan_time.dtype
    estimate = E.estimate(agent.est, t, cfg.estimator)
    if cfg.periodic.enabled:  # a trusted periodic fit: plan along its mean velocity
        model = agent.belt.model
        estimate = estimate._replace(
            velocity=jnp.where(model.ok, model.coef[1], estimate.velocity))
    waiting = ctrl.phase == C.Phase.STANDBY
    # 10 Hz near the start (or without a usable plan), slower while the start is far.
    index = agent.tick // cfg.replan_period
    soon = (~agent.mplan.ok) | (rec.plan_time + plan.start_time - t < cfg.replan_lookahead)
    due = soon | (index % cfg.slow_replan_every == 0)
    # Holding the box before the stroke with the committed intercept lost: re-plan at
    # 10 Hz (the controller adopts an OK plan; ``ControllerConfig.replan_alpha``).
    lost = (ctrl.phase == C.Phase.TRANSPORT) & (
        (ctrl.alpha < cfg.controller.replan_alpha) | ctrl.late)
    # The plan in force still predicts the target: the estimate at the plan's intercept
    # time (constant velocity) passes within replan_tolerance of its intercept point.
    ahead = rec.plan_time + plan.intercept.time - t
    drift = jnp.linalg.norm(estimate.position + estimate.velocity * ahead
                            - plan.intercept.position)
    holds = agent.mplan.ok & rec.ever_planned & (ahead > 0) & (drift <= cfg.replan_tolerance)
    usable = (waiting & due & ~holds | lost) & (estimate.status == E.EstimatorStatus.OK)
    # Warm start from the last plan's release configuration while it holds the box.
    warm = (plan.release.status != ReleaseStatus.BAD_START) & jnp.all(
        jnp.isfinite(plan.release.q)) & rec.ever_planned
    q0 = jnp.where(warm, plan.release.q, models.q_grasp)
    return ReplanRequest(usable, lost, estimate, q0, q, jnp.asarray(t, dtype))


def replan_plans(request: ReplanRequest, models: Models, cfg: KinematicConfig,
                 carrying: bool) -> tuple[P.TossPlan, C.MotionPlan]:
    """The plan and motion plan of a request, with ``cfg.carry_planner`` when ``carrying``
    (static: the box held, its intercept lost), else ``cfg.planner``."""
    planner = cfg.carry_planner if carrying else cfg.planner
    # The robot's path starts at the pallet, or where the box is when it is held.
    start = jnp.where(request.lost,
                      dual_grasp_kinematics(models.robot, request.q).object_position,
                      jnp.asarray(cfg.planner.pick_position, request.q0.dtype))
    new = _plan_from(models, request.estimate, request.q0, planner, cfg, start)
    return new, C.motion_plan(models.robot, new, models.setup, cfg.controller)


def replan_commit(agent: AgentState, request: ReplanRequest, plan: P.TossPlan,
                  mplan: C.MotionPlan) -> AgentState:
    """The agent with the new plans where its request is usable (its old ones elsewhere)."""
    keep = request.usable

    def pick(new, old):
        return jax.tree.map(lambda a, b: jnp.where(keep, a, b), new, old)

    rec = agent.record
    record = rec._replace(ever_planned=rec.ever_planned | keep,
                          plan_time=jnp.where(keep, request.time, rec.plan_time),
                          replans=rec.replans + keep.astype(jnp.int32))
    return agent._replace(plan=pick(plan, agent.plan), mplan=pick(mplan, agent.mplan),
                          record=record)


def _agent_replan_one(agent: AgentState, q, t, models: Models, cfg: KinematicConfig
                      ) -> AgentState:
    req = replan_request(agent, q, t, models, cfg)

    def replan(_):
        return jax.lax.cond(req.lost, lambda: replan_plans(req, models, cfg, True),
                            lambda: replan_plans(req, models, cfg, False))

    plan, mplan = jax.lax.cond(req.usable, replan, lambda _: (agent.plan, agent.mplan), None)
    return replan_commit(agent, req, plan, mplan)


@functools.lru_cache(maxsize=64)
def _agent_replan_fn(cfg: KinematicConfig):
    """``agent_replan`` of one configuration, with its batching rule (``custom_vmap``)."""

    @jax.custom_batching.custom_vmap
    def replan(agent, q, t, models):
        return _agent_replan_one(agent, q, t, models, cfg)

    @replan.def_vmap
    def _batched(axis_size, in_batched, agent, q, t, models):
        def whole(tree, batched):
            return jax.tree.map(lambda a, b: a if b else jnp.broadcast_to(
                a, (axis_size,) + jnp.shape(a)), tree, batched)

        agent, q, t = (whole(a, b) for a, b in zip((agent, q, t), in_batched[:3],
                                                   strict=True))
        if any(jax.tree.leaves(in_batched[3])):  # batched models: member by member
            out = jax.vmap(lambda a, q, t, m: _agent_replan_one(a, q, t, m, cfg))(
                agent, q, t, whole(models, in_batched[3]))
        else:
            out = agent_replan_batch(agent, q, t, models, cfg)
        return out, jax.tree.map(lambda _: True, out)

    return replan


def agent_replan(agent: AgentState, q, t, models: Models, cfg: KinematicConfig) -> AgentState:
    """The 10 Hz re-plan (see the module docstring); call it at the start of every period
    of ``cfg.replan_period`` ticks, with the measured joints ``q`` (14,) at time ``t``.

    Single instance: the planner runs only when the agent re-plans (``lax.cond``). Under
    ``jax.vmap`` (a batch of episodes in lock-step) the cond would become a select, and every
    member would plan at every period; so ``agent_replan`` carries its own batching rule
    (``jax.custom_batching.custom_vmap``): vmapped, it is ``agent_replan_batch``, which plans
    (for the whole batch) only in periods where some member re-plans. The results are the
    same member by member.
    """
    return _agent_replan_fn(cfg)(agent, q, t, models)


def agent_replan_batch(agents: AgentState, q, t, models: Models, cfg: KinematicConfig
                       ) -> AgentState:
    """``agent_replan`` of a batch of agents at the same period's start (batch leading:
    ``q`` (B, 14), ``t`` (B,)), equal to the single agent's re-plan member by member (it is
    what ``jax.vmap(agent_replan)`` runs).

    The conditions are reduced over the batch first: the planner runs (vmapped, for the
    whole batch) only in periods where some member re-plans, and the carrying planner only
    where some member carries the box with its intercept lost. With ``cfg.replan_slots``
    only the members that re-plan are planned, in rounds of that many
    (``plans_in_rounds``).
    """
    req = jax.vmap(lambda a, q, t: replan_request(a, q, t, models, cfg))(agents, q, t)

    def compute_for(r: ReplanRequest):
        def plans(carrying):
            return jax.vmap(lambda x: replan_plans(x, models, cfg, carrying))(r)

        def mixed():
            normal, carried = plans(False), plans(True)
            return jax.tree.map(lambda a, b: jnp.where(_lead(r.lost, a), b, a), normal, carried)

        return jax.lax.cond(jnp.any(r.usable & r.lost), mixed, lambda: plans(False))

    old = (agents.plan, agents.mplan)
    slots = int(cfg.replan_slots)
    if 0 < slots < req.usable.shape[0]:
        def compute():
            return plans_in_rounds(req, old, compute_for, slots)
    else:
        def compute():
            return compute_for(req)

    plan, mplan = jax.lax.cond(jnp.any(req.usable), compute, lambda: old)
    return jax.vmap(replan_commit)(agents, req, plan, mplan)


def _lead(mask, a):
    """``mask`` (B,) shaped to broadcast against ``a`` (B, ...)."""
    return mask.reshape(mask.shape + (1,) * (a.ndim - 1))


def plans_in_rounds(req: ReplanRequest, old, compute_for, slots: int):
    """``compute_for`` of the usable members of ``req`` only, in rounds of ``slots``.

    The usable members (in index order) are gathered ``slots`` at a time, the rows of a round
    beyond them marked not usable, planned by ``compute_for`` (a batch of ``slots`` requests
    -> a pytree of batch-leading arrays), and scattered back into ``old``; a ``while_loop``
    runs ``ceil(usable / slots)`` rounds. Members that do not re-plan keep ``old``.

    Args:
      req: ``ReplanRequest`` of the batch (B leading).
      old: pytree of (B, ...) arrays, what ``compute_for`` returns for the whole batch.
      compute_for: ``f(ReplanRequest of (slots,)) -> pytree like old, of (slots, ...)``.
      slots: members planned per round (static, 1 <= slots).
    """
    usable = req.usable
    b = usable.shape[0]
    n_rounds = -(-b // slots)
    # The usable members first (a stable sort keeps index order); padding indexes past the
    # batch: gathered clamped, dropped at the scatter (no duplicate index in a round).
    order = jnp.argsort(~usable, stable=True).astype(jnp.int32)
    order = jnp.concatenate([order, jnp.full(n_rounds * slots - b, b, jnp.int32)])
    count = jnp.sum(usable.astype(jnp.int32))

    def body(carry):
        i, out = carry
        idx = jax.lax.dynamic_slice(order, (i * slots,), (slots,))
        take = i * slots + jnp.arange(slots) < count
        sub = jax.tree.map(lambda a: a[jnp.minimum(idx, b - 1)], req)
        sub = sub._replace(usable=sub.usable & take, lost=sub.lost & take)
        new = compute_for(sub)

        def put(full, part):
            cur = full[jnp.minimum(idx, b - 1)]
            return full.at[idx].set(jnp.where(_lead(take, part), part, cur), mode="drop")

        return i + 1, jax.tree.map(put, out, new)

    _, out = jax.lax.while_loop(lambda c: c[0] * slots < count, body, (jnp.int32(0), old))
    return out


def agent_act(agent: AgentState, q, dq, t, models: Models, cfg: KinematicConfig):
    """One control tick: ``(AgentState, Command)`` from the measured ``q``, ``dq`` (14,) at
    time ``t``; the release (actual and planned) and the start / return times recorded."""
    estimate = E.estimate(agent.est, t, cfg.estimator)
    periodic = agent.belt.model if cfg.periodic.enabled else None
    state, cmd = C.controller_step(agent.ctrl, q, dq, estimate, agent.mplan, t, models.robot,
                                   models.setup, cfg.controller, periodic)
    r, phase0 = agent.record, agent.ctrl.phase
    rel = cmd.release & ~r.released
    left = (phase0 == C.Phase.STANDBY) & (state.phase != C.Phase.STANDBY)
    home = (state.phase == C.Phase.DONE) & (phase0 != C.Phase.DONE)
    record = Record(
        released=r.released | rel,
        release_time=jnp.where(rel, t, r.release_time),
        release_position=jnp.where(rel, cmd.object_position, r.release_position),
        release_velocity=jnp.where(rel, cmd.object_velocity, r.release_velocity),
        planned_position=jnp.where(rel, state.plan.release_position, r.planned_position),
        planned_velocity=jnp.where(rel, state.plan.release_velocity, r.planned_velocity),
        started=jnp.where(left & jnp.isinf(r.started), t, r.started),
        back=jnp.where(home, t, r.back),
        ever_planned=r.ever_planned, plan_time=r.plan_time, replans=r.replans)
    return agent._replace(tick=agent.tick + 1, ctrl=state, record=record), cmd
