"""The toss planner's kernel (Sec. 4-6.2): ``plan_kernel``, a pure JAX function of one target.

Problems P1 and P2 of Bombile & Billard chained, for a target (the tray on the conveyor) at
``p`` moving at ``v`` (constant-velocity prediction ``x^t(t) = p + t v``):

1. **Where to land** (end of Sec. 5): the box's centre lands half its height above the tray
   surface, so the path searched is ``p + t v + (0, 0, h/2)``; the intercept is its point of
   highest tossable likelihood (Eq. 30, ``select_intercept``), then up to
   ``max_candidates - 1`` further tossable points of the path, most likely first and at least
   ``candidate_spacing`` seconds apart (the workspace model is a likelihood, not a guarantee).
2. **How to release** (Sec. 4, Algorithm 1): the feasible release state at each candidate in
   turn (``jaxtoss.planning.release``), until one is feasible.
3. **When to start** (Sec. 6.2, Eq. 33-37): the flight time of that release to the landing
   point, the robot's path from ``pick_position`` to the release under the linear DS (Eq. 35,
   ``linear_ds_motion``) and the target's state-to-go. A candidate the robot cannot make in
   time (start time < 0) is skipped; if every feasible candidate of a pass is late, the search
   starts again no earlier than the robot can make it (``max_passes`` passes in all).

The candidate search is a bounded ``lax.while_loop`` inside ``plan_kernel``, so a user can
``jax.jit`` it and ``jax.vmap`` it over many targets. With it: its settings
(``PlannerConfig``), statuses (``PlanStatus``, codes 301-399) and result (``TossPlan``). The
eager fronts (``plan_toss``, ``replan``, ``plan_toss_batch``) and the plan in words are
``jaxtoss.planning.planner``.

References:
  M. Bombile, A. Billard, Sec. 4 (Algorithm 1), Sec. 5 (Eq. 30, choice of the intercept),
  Sec. 6.2 (Eq. 32-37).
"""

from __future__ import annotations

import dataclasses
import enum
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxtoss._precision import highest_precision
from jaxtoss.flight import projectile
from jaxtoss.planning import release_sqp
from jaxtoss.planning.interception import (
    Intercept,
    InterceptConfig,
    InterceptStatus,
    MotionEstimateConfig,
    RobotMotion,
    StateToGo,
    _intercept_kernel,
    _score,
    _state_to_go_kernel,
    ds_motion_kernel,
)
from jaxtoss.planning.release import ReleaseConfig, ReleaseState, ReleaseStatus
from jaxtoss.robot import DualArm
from jaxtoss.status import register

__all__ = [
    "PlanCandidates",
    "PlanStatus",
    "PlannerConfig",
    "TossPlan",
    "plan_kernel",
]


@register({
    "NO_INTERCEPT": "no tossable point on the target's predicted path within the horizon "
    "(plan.intercept.status says why: the target stands outside the tossable region, moves "
    "away, or never comes within reach)",
    "NO_FEASIBLE_RELEASE": "the path has tossable points, but no feasible release state at any "
    "of the candidates tried (plan.candidates.release_status says why for each)",
    "TOO_LATE": "the robot cannot reach any tossable point of this path in time",
    "INVALID_INPUT": "non-finite target position or velocity, eta, start configuration or box "
    "size",
    "ETA_OUT_OF_RANGE": "eta outside the throwing map's trained range",
    "BAD_START": "the start configuration q0 does not hold the box",
})
class PlanStatus(enum.IntEnum):
    """Outcome of a toss plan (``TossPlan.status``; codes of ``jaxtoss.status``)."""

    OK = 0
    NO_INTERCEPT = 301
    NO_FEASIBLE_RELEASE = 302
    TOO_LATE = 303
    INVALID_INPUT = 304
    ETA_OUT_OF_RANGE = 305
    BAD_START = 306


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """Settings of ``plan_toss`` (hashable: static under jit).

    Attributes:
      release: ``ReleaseConfig`` of the release solves (Algorithm 1).
      intercept: ``InterceptConfig`` of the intercept search.
      motion: ``MotionEstimateConfig`` of the robot path estimate.
      backend: QP backend of the release solves, ``"jax"`` (the default everywhere) or
        ``"clarabel"``.
      pick_position: (3,) box centre when grasped: the start of the robot's path (m).
      max_candidates: tossable points of the path tried per pass (the intercept first).
      candidate_samples: path samples from which the further candidates are picked.
      candidate_spacing: least time between two candidates (s).
      max_passes: searches in all; a pass after the first starts no earlier than the robot
        could make it in the pass before.
      land_on_surface: aim the box's centre half its height above the target point (the box
        rests on the tray); False aims the centre at the target point itself.
      min_apex_clearance: the box's highest point (drag-free estimate) at least this above
        the landing plane (m): a toss whose apex just grazes the plane misses it under a
        millimetre of release error (the box then comes down at >= 0.6 m/s for 0.02 m).
      level_target: the target moves on a level belt: the vertical component of its
        velocity estimate is dropped before the path is predicted. An estimator's noise
        there, times a horizon of seconds, would lift the intercept off the belt (measured
        in a sinusoid episode: 2.8 cm/s from the Kalman filter, 3.9 s ahead, an intercept
        11 cm above the tray and a landing 8.6 cm off). False: the path ``p + t v`` in 3-D.
    """

    release: ReleaseConfig = ReleaseConfig()
    intercept: InterceptConfig = InterceptConfig()
    motion: MotionEstimateConfig = MotionEstimateConfig()
    backend: str = "jax"
    pick_position: tuple[float, float, float] = (0.45, 0.0, 0.35)
    max_candidates: int = 8
    candidate_samples: int = 401
    candidate_spacing: float = 0.25
    max_passes: int = 2
    land_on_surface: bool = True
    min_apex_clearance: float = 0.02
    level_target: bool = True

    def __post_init__(self):
        if self.backend not in ("jax", "clarabel"):
            raise ValueError(f"backend: expected 'jax' or 'clarabel', got {self.backend!r}")
        for name in ("max_candidates", "candidate_samples", "max_passes"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name}: expected >= 1, got {getattr(self, name)!r}")
        if not self.candidate_spacing >= 0:
            raise ValueError(f"candidate_spacing: expected >= 0, got {self.candidate_spacing!r}")
        if not self.min_apex_clearance >= 0:
            raise ValueError(f"min_apex_clearance: expected >= 0, got "
                             f"{self.min_apex_clearance!r}")


class PlanCandidates(NamedTuple):
    """The intercept candidates of every pass, in the order they were considered.

    Attributes (leading dimension ``max_passes * max_candidates``):
      time: when the target reaches the candidate (s from now).
      landing_position: (., 3) where the box's centre is aimed (m).
      likelihood: tossable likelihood there (Eq. 30).
      release_status: ``ReleaseStatus`` of the release solve (-1: not tried).
      start_time: when the robot would have to start for it (s; inf: not computed).
      tried: bool, a release was solved for it.
      usable: bool, feasible and the robot can make it in time.
    """

    time: jax.Array
    landing_position: jax.Array
    likelihood: jax.Array
    release_status: jax.Array
    start_time: jax.Array
    tried: jax.Array
    usable: jax.Array


class TossPlan(NamedTuple):
    """A toss plan (``plan_toss``, ``replan``, ``plan_kernel``): a pytree of arrays.

    Attributes:
      status: () int32 ``PlanStatus``.
      intercept: ``Intercept`` on the target's path (the tray point: ``position`` is on the
        target's path, ``time`` from now); of the chosen candidate when OK, else the best one.
      landing_position: (3,) where the box's centre lands (the intercept plus half the box's
        height when ``land_on_surface``).
      release: ``ReleaseState`` at the chosen candidate (the last one tried when none is
        usable).
      flight_time: () the release's free flight to the landing (s; inf if it never lands).
      min_speed: () the throwing map's minimum release speed from the same release position
        (m/s): what the joint limits cost in speed.
      motion: ``RobotMotion``: the robot's path from ``pick_position`` to the release (Eq. 35).
      state_to_go: ``StateToGo`` (Eq. 33-37): where the target is when the robot must start.
      start_time: () when the robot must start (s from now; ``state_to_go.start_time``).
      candidates: ``PlanCandidates``.
      target_position, target_velocity: (3,) the estimates the plan was made from.
      eta: () the object's drag parameter (1/m).
    """

    status: jax.Array
    intercept: Intercept
    landing_position: jax.Array
    release: ReleaseState
    flight_time: jax.Array
    min_speed: jax.Array
    motion: RobotMotion
    state_to_go: StateToGo
    start_time: jax.Array
    candidates: PlanCandidates
    target_position: jax.Array
    target_velocity: jax.Array
    eta: jax.Array


# --------------------------------------------------------------------------------------------
# The kernel.


class _Found(NamedTuple):
    """What one candidate gave (the carry of the search)."""

    intercept: Intercept
    landing: jax.Array
    release: ReleaseState
    flight_time: jax.Array
    motion: RobotMotion
    go: StateToGo


def _candidate_times(workspace, p, v, offset, t_first, min_time, horizon, stationary, cfg):
    """(K,) times of the candidates: ``t_first``, then the most likely tossable samples of the
    path at least ``candidate_spacing`` apart; (K,) bool which of them exist."""
    k = cfg.max_candidates
    times = jnp.linspace(0.0, 1.0, cfg.candidate_samples, dtype=p.dtype) * (horizon - min_time)
    times = times + min_time
    like = _score(workspace, offset[None], (p + offset) + times[:, None] * v)
    ok = (like >= workspace.threshold) & ~stationary
    spacing = jnp.asarray(cfg.candidate_spacing, p.dtype)

    def pick(i, s):
        out, have, mask = s
        j = jnp.argmax(jnp.where(mask, like, -jnp.inf))
        found = mask[j]
        out = out.at[i].set(jnp.where(found, times[j], 0.0))
        have = have.at[i].set(found)
        mask = mask & (jnp.abs(times - times[j]) >= spacing) & found
        return out, have, mask

    out = jnp.zeros(k, p.dtype).at[0].set(t_first)
    have = jnp.zeros(k, bool).at[0].set(True)
    mask = ok & (jnp.abs(times - t_first) >= spacing)
    out, have, _ = jax.lax.fori_loop(1, k, pick, (out, have, mask))
    return out, have


def _plan_inputs(target_position, target_velocity, eta, q0, box_size, level=False):
    """The inputs of a plan in ``q0``'s dtype, checked: ``(p, v, eta, q0, box_size, valid)``,
    finite placeholders where ``valid`` () is False (a non-finite input or a non-positive box
    edge); ``level``: the velocity's vertical component set to 0 (``PlannerConfig.
    level_target``)."""
    dtype = q0.dtype
    p = jnp.asarray(target_position, dtype)
    v = jnp.asarray(target_velocity, dtype)
    if level:
        v = v.at[2].set(0.0)
    eta = jnp.asarray(eta, dtype)
    box_size = jnp.asarray(box_size, dtype)
    valid = (jnp.all(jnp.isfinite(p)) & jnp.all(jnp.isfinite(v)) & jnp.isfinite(eta)
             & jnp.all(jnp.isfinite(q0)) & jnp.all(jnp.isfinite(box_size))
             & jnp.all(box_size > 0))
    return (jnp.where(valid, p, 0.0), jnp.where(valid, v, 0.0), jnp.where(valid, eta, 0.0),
            jnp.where(valid, q0, 0.0), jnp.where(valid, box_size, 0.26), valid)


@highest_precision
def plan_kernel(robot: DualArm, tmap, workspace, target_position, target_velocity, eta, q0,
                box_size, r_des, cfg: PlannerConfig = PlannerConfig(),
                robot_position=None) -> TossPlan:
    """The toss plan for one target: a pure function (jit it, vmap it over targets).

    Single instance; batch with ``jax.vmap`` over ``target_position``, ``target_velocity``
    (and ``eta``, ``q0`` if they vary). ``cfg`` is static.

    Args:
      robot: the dual arm (a pytree).
      tmap: ``ThrowingMap`` in the dtype of the inputs.
      workspace: ``TossableWorkspace`` of this object.
      target_position: (3,) the tray's position estimate (centre of its surface, m).
      target_velocity: (3,) its velocity estimate (m/s).
      eta: () the object's drag parameter (1/m).
      q0: (14,) start configuration of the release solves (holding the box).
      box_size: (3,) the box's edges (m).
      r_des: (3, 3) requested release orientation of the box.
      cfg: ``PlannerConfig``.
      robot_position: (3,) where the box is now, the start of the robot's path (m; the
        motion stage re-plans with the box already in hand); ``cfg.pick_position`` when None.

    Returns:
      ``TossPlan``.
    """
    dtype = q0.dtype
    p, v, eta, q0, box_size, valid = _plan_inputs(target_position, target_velocity, eta, q0,
                                                  box_size, cfg.level_target)
    inf = jnp.asarray(jnp.inf, dtype)
    ic, mc, rc = cfg.intercept, cfg.motion, cfg.release
    lo, hi = tmap.eta_range
    eta_ok = (eta >= lo - 1e-9) & (eta <= hi + 1e-9)
    eta = jnp.where(valid & eta_ok, eta, jnp.asarray(lo, dtype))
    width = box_size[1]
    height = 0.5 * box_size[2] if cfg.land_on_surface else jnp.zeros((), dtype)
    offset = jnp.zeros(3, dtype).at[2].set(height)
    pick = jnp.asarray(cfg.pick_position if robot_position is None else robot_position, dtype)
    horizon = jnp.asarray(ic.horizon, dtype)
    origin = jnp.asarray(ic.robot_origin, dtype)
    speed = jnp.linalg.norm(v)
    k = cfg.max_candidates
    n_slots = cfg.max_passes * k

    def intercept_from(min_time):
        return _intercept_kernel(workspace, p + offset, v, horizon, min_time,
                                 jnp.asarray(ic.stationary_speed, dtype), origin,
                                 jnp.zeros((1, 3), dtype), ic.n_samples, ic.refine_iterations,
                                 ic.newton_iterations)

    def at_time(icpt: Intercept, t, likelihood):
        """The intercept record of the path point at time t."""
        return icpt._replace(position=p + t * v, time=t, likelihood=likelihood,
                             distance=t * speed)

    def evaluate(icpt: Intercept):
        """Release, flight, robot motion and state-to-go of one candidate."""
        landing = icpt.position + offset
        rel = release_sqp.guarded_kernel(robot, tmap, landing, eta, q0, r_des, width, rc,
                                         cfg.backend)
        land = projectile.landing(rel.position, rel.velocity, eta, landing[2], early_exit=True)
        flight = jnp.where(land.reached, land.time, inf)
        motion = ds_motion_kernel(pick, rel.position, mc.gain, mc.max_speed, mc.tol,
                                  mc.max_time)
        go = _state_to_go_kernel(icpt, jnp.where(land.reached, land.time, 0.0),
                                 motion.path_length, motion.average_speed, speed)
        return _Found(icpt, landing, rel, flight, motion, go)

    class Carry(NamedTuple):
        slot: jax.Array  # next slot of the candidate table
        pass_: jax.Array
        min_time: jax.Array
        done: jax.Array
        found: jax.Array  # a usable candidate
        late: jax.Array  # a feasible but late candidate was seen
        earliest: jax.Array  # least interception duration among the late ones
        best: _Found  # the usable candidate, or the last tried
        first: Intercept  # the first pass's intercept (reported when nothing is tossable)
        table: PlanCandidates

    def one_pass(c: Carry) -> Carry:
        icpt = intercept_from(c.min_time)
        # Report the tray point of the path, not the box centre's.
        icpt = icpt._replace(position=icpt.position - offset)
        stationary = icpt.status == InterceptStatus.TARGET_STATIONARY
        times, have = _candidate_times(workspace, p, v, offset, icpt.time, c.min_time, horizon,
                                       stationary, cfg)
        have = have & icpt.tossable
        first = jax.tree.map(lambda a, b: jnp.where(c.pass_ == 0, a, b), icpt, c.first)

        def inner_cond(s):
            i, found, *_ = s
            return (i < k) & ~found

        def inner(s):
            i, found, late, earliest, best, table = s
            t = times[i]
            like = jnp.where(i == 0, icpt.likelihood,
                             _score(workspace, offset[None], (p + offset + t * v)[None])[0])
            cand = at_time(icpt, t, like)
            res = jax.lax.cond(have[i], evaluate, lambda ic_: best._replace(intercept=ic_),
                               cand)
            vz = jnp.maximum(res.release.velocity[2], 0.0)
            apex = res.release.position[2] + vz * vz / (2.0 * projectile.GRAVITY)
            clear = apex - res.landing[2] >= cfg.min_apex_clearance
            feasible = have[i] & res.release.feasible & clear
            in_time = (res.go.status == InterceptStatus.OK) | (
                res.go.status == InterceptStatus.TARGET_STATIONARY)
            usable = feasible & in_time & res.motion.reached
            is_late = feasible & (res.go.status == InterceptStatus.TOO_LATE)
            slot = c.slot + i
            table = PlanCandidates(
                time=table.time.at[slot].set(t),
                landing_position=table.landing_position.at[slot].set(p + t * v + offset),
                likelihood=table.likelihood.at[slot].set(like),
                release_status=table.release_status.at[slot].set(
                    jnp.where(have[i], res.release.status, -1)),
                start_time=table.start_time.at[slot].set(
                    jnp.where(feasible, res.go.start_time, inf)),
                tried=table.tried.at[slot].set(have[i]),
                usable=table.usable.at[slot].set(usable))
            best = jax.tree.map(lambda a, b: jnp.where(have[i], a, b), res, best)
            earliest = jnp.where(is_late, jnp.minimum(earliest, res.go.interception_duration),
                                 earliest)
            return i + 1, usable, late | is_late, earliest, best, table

        init = (jnp.int32(0), jnp.zeros((), bool), c.late, c.earliest, c.best, c.table)
        _, found, late, earliest, best, table = jax.lax.while_loop(inner_cond, inner, init)
        # Nothing usable: a further pass only when a feasible release was late (the robot
        # needs more time), starting no earlier than it could have made it.
        again = ~found & late & (earliest > c.min_time) & (earliest < horizon)
        done = ~again | (c.pass_ + 1 >= cfg.max_passes)
        return Carry(c.slot + k, c.pass_ + 1, jnp.where(again, earliest, c.min_time), done,
                     found, late, earliest, best, first, table)

    # A blank result for the carry (same structure as ``evaluate``'s).
    blank_icpt = intercept_from(jnp.asarray(ic.min_time, dtype))
    blank = jax.tree.map(jnp.zeros_like, jax.eval_shape(evaluate, blank_icpt))
    blank = blank._replace(flight_time=inf, intercept=blank_icpt)
    table = PlanCandidates(jnp.zeros(n_slots, dtype), jnp.zeros((n_slots, 3), dtype),
                           jnp.zeros(n_slots, dtype), jnp.full(n_slots, -1, jnp.int32),
                           jnp.full(n_slots, jnp.inf, dtype), jnp.zeros(n_slots, bool),
                           jnp.zeros(n_slots, bool))
    no = jnp.zeros((), bool)
    init = Carry(jnp.int32(0), jnp.int32(0), jnp.asarray(ic.min_time, dtype), no, no, no, inf,
                 blank, blank_icpt, table)
    c = jax.lax.while_loop(lambda c: ~c.done, one_pass, init)

    tossable_seen = jnp.any(c.table.tried)
    s = PlanStatus
    release_status = c.best.release.status
    status = jnp.where(
        ~valid, s.INVALID_INPUT,
        jnp.where(~eta_ok, s.ETA_OUT_OF_RANGE,
                  jnp.where(c.found, s.OK,
                            jnp.where(~tossable_seen, s.NO_INTERCEPT,
                                      jnp.where(c.late, s.TOO_LATE,
                                                jnp.where(release_status == ReleaseStatus.BAD_START,
                                                          s.BAD_START,
                                                          s.NO_FEASIBLE_RELEASE))))))
    best = c.best
    intercept = jax.tree.map(lambda a, b: jnp.where(tossable_seen, a, b), best.intercept,
                             c.first)
    v_r = tmap.predict(best.landing - best.release.position, eta)
    return TossPlan(
        status=status.astype(jnp.int32),
        intercept=intercept,
        landing_position=jnp.where(tossable_seen, best.landing, intercept.position + offset),
        release=best.release,
        flight_time=best.flight_time,
        min_speed=jnp.where(tossable_seen, jnp.linalg.norm(v_r), inf),
        motion=best.motion,
        state_to_go=best.go,
        start_time=jnp.where(c.found, best.go.start_time, inf),
        candidates=c.table,
        target_position=p,
        target_velocity=v,
        eta=eta,
    )


_plan_jit = jax.jit(plan_kernel, static_argnames=("cfg",))
