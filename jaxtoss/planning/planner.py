"""The toss planner: "toss the box onto this moving target" as one library call (Sec. 5-6.2).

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

The core, ``plan_kernel``, is a pure JAX function of one target: the candidate search is a
bounded ``lax.while_loop`` inside it, so a user can ``jax.jit`` it and ``jax.vmap`` it over many
targets. ``plan_toss`` is its eager front (input checks, defaults, one compilation per
configuration), ``replan`` warm-starts it from an earlier plan (the release solve seeded with
the planned release configuration, so re-plans at 10 Hz stay close to the plan the robot is
executing). Nothing prints, nothing reads Hydra; ``status_message(plan.status)`` explains a
failure in words.

References:
  M. Bombile, A. Billard, Sec. 4 (Algorithm 1), Sec. 5 (Eq. 30, choice of the intercept),
  Sec. 6.2 (Eq. 32-37).
"""

from __future__ import annotations

import collections
import dataclasses
import enum
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxtoss._checks import check_array
from jaxtoss._precision import highest_precision
from jaxtoss.flight import projectile
from jaxtoss.flight.objects import TossObject
from jaxtoss.learning import throwing_map
from jaxtoss.planning import release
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
    "InterceptConfig",
    "MotionEstimateConfig",
    "PlanCandidates",
    "PlanStatus",
    "PlannerConfig",
    "TossPlan",
    "describe",
    "plan_kernel",
    "plan_summary",
    "plan_toss",
    "plan_toss_batch",
    "replan",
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


@highest_precision
def plan_kernel(robot: DualArm, tmap, workspace, target_position, target_velocity, eta, q0,
                box_size, r_des, cfg: PlannerConfig = PlannerConfig()) -> TossPlan:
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

    Returns:
      ``TossPlan``.
    """
    dtype = q0.dtype
    p = jnp.asarray(target_position, dtype)
    v = jnp.asarray(target_velocity, dtype)
    eta = jnp.asarray(eta, dtype)
    box_size = jnp.asarray(box_size, dtype)
    inf = jnp.asarray(jnp.inf, dtype)
    ic, mc, rc = cfg.intercept, cfg.motion, cfg.release
    valid = (jnp.all(jnp.isfinite(p)) & jnp.all(jnp.isfinite(v)) & jnp.isfinite(eta)
             & jnp.all(jnp.isfinite(q0)) & jnp.all(jnp.isfinite(box_size))
             & jnp.all(box_size > 0))
    lo, hi = tmap.eta_range
    eta_ok = (eta >= lo - 1e-9) & (eta <= hi + 1e-9)
    p = jnp.where(valid, p, 0.0)
    v = jnp.where(valid, v, 0.0)
    eta = jnp.where(valid & eta_ok, eta, jnp.asarray(lo, dtype))
    box_size = jnp.where(valid, box_size, 0.26)
    q0 = jnp.where(valid, q0, 0.0)
    width = box_size[1]
    height = 0.5 * box_size[2] if cfg.land_on_surface else jnp.zeros((), dtype)
    offset = jnp.zeros(3, dtype).at[2].set(height)
    pick = jnp.asarray(cfg.pick_position, dtype)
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
        rel = release._guarded_kernel(robot, tmap, landing, eta, q0, r_des, width, rc,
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


# --------------------------------------------------------------------------------------------
# The eager fronts.


_PREPARED: collections.OrderedDict = collections.OrderedDict()


def _prepared(robot, tmap, workspace, obj: TossObject, dtype):
    """Defaults and casts of the constant inputs, cached per object identity (a plan costs a
    few milliseconds; re-casting the models would cost as much again)."""
    key = (id(robot), id(tmap), id(workspace), obj, jnp.dtype(dtype).name)
    hit = _PREPARED.get(key)
    if hit is not None and hit[0] is robot and hit[1] is tmap and hit[2] is workspace:
        _PREPARED.move_to_end(key)
        return hit[3]
    from jaxtoss.planning.workspace import TossableWorkspace

    r = release._default_robot() if robot is None else robot
    t = throwing_map.ThrowingMap.default() if tmap is None else tmap
    w = TossableWorkspace.default() if workspace is None else workspace
    q0 = jnp.asarray(release.default_start(r, obj.size), dtype)
    out = (jax.tree.map(jnp.asarray, r), t.astype(dtype), w.astype(dtype) if hasattr(w, "astype")
           else w, q0, jnp.asarray(obj.size, dtype), jnp.eye(3, dtype=dtype), float(w.eta))
    _PREPARED[key] = (robot, tmap, workspace, out)
    while len(_PREPARED) > 8:
        _PREPARED.popitem(last=False)
    return out


def _models_for_call(eta, obj, robot, workspace, throwing_map_, release_orientation, dtype):
    """The prepared models of one eager call, eta checked against the workspace's and the
    release orientation checked: ``(robot, tmap, workspace, q0, size, r_des, eta)``."""
    obj = TossObject.paper_box() if obj is None else obj
    eta = obj.eta if eta is None else eta
    robot_, tmap, ws, q0, size, r_des, ws_eta = _prepared(robot, throwing_map_, workspace, obj,
                                                          dtype)
    if not (abs(float(eta) - ws_eta) <= 1e-2 * max(abs(ws_eta), 1e-12)):
        raise ValueError(f"eta: the tossable workspace was trained for eta = {ws_eta:.6g} 1/m, "
                         f"got {float(eta):.6g}; pass the workspace of this object")
    if release_orientation is not None:
        check_array("release_orientation", release_orientation, last_dims=(3, 3))
        r_des = jnp.asarray(release_orientation, dtype)
    return robot_, tmap, ws, q0, size, r_des, eta


def _front(target_position, target_velocity, eta, obj, robot, workspace, throwing_map_,
           release_orientation, q0, config):
    check_array("target_position", target_position, last_dims=(3,), finite=False)
    check_array("target_velocity", target_velocity, last_dims=(3,), finite=False)
    for name, value in (("target_position", target_position),
                        ("target_velocity", target_velocity)):
        if np.shape(value) != (3,):
            raise ValueError(f"{name}: expected shape (3,), got {np.shape(value)}; for many "
                             "targets vmap plan_kernel (see jaxtoss.planning.planner)")
    if not isinstance(config, PlannerConfig):
        raise TypeError(f"config: expected a PlannerConfig, got {type(config).__name__}")
    dtype = jnp.result_type(jnp.asarray(target_position), jnp.float32)
    robot_, tmap, ws, q_default, size, r_des, eta = _models_for_call(
        eta, obj, robot, workspace, throwing_map_, release_orientation, dtype)
    if q0 is None:
        q0 = q_default
    else:
        check_array("q0", q0, last_dims=(14,), finite=False)
        q0 = jnp.asarray(q0, dtype)
    return _plan_jit(robot_, tmap, ws, jnp.asarray(target_position, dtype),
                     jnp.asarray(target_velocity, dtype), jnp.asarray(eta, dtype), q0, size,
                     r_des, cfg=config)


def plan_toss(target_position, target_velocity, *, eta=None, obj: TossObject | None = None,
              robot: DualArm | None = None, workspace=None, throwing_map_=None,
              release_orientation=None, q0=None,
              config: PlannerConfig = PlannerConfig()) -> TossPlan:
    """Plan a toss of the box onto a moving target (the eager front of ``plan_kernel``).

    Compiles once per ``config`` (and dtype); later calls with new targets reuse it. No
    printing, no Hydra.

    Args:
      target_position: (3,) the tray's position estimate: the centre of its surface (m).
      target_velocity: (3,) its velocity estimate (m/s).
      eta: the object's drag parameter (1/m); ``obj.eta`` when None.
      obj: the ``TossObject`` (size for the grasp and the landing height, eta); the paper's
        box when None.
      robot: the dual arm; ``DualArm.default()`` when None.
      workspace: the object's ``TossableWorkspace``; the shipped one when None.
      throwing_map_: a ``ThrowingMap``; the shipped one when None.
      release_orientation: (3, 3) requested box orientation at release; level when None.
      q0: (14,) start configuration of the release solves; the default grasp when None.
      config: ``PlannerConfig``.

    Returns:
      ``TossPlan``; ``status_message(plan.status)`` explains a failure.

    Raises:
      ValueError: wrong shapes, or a workspace trained for another eta.
    """
    return _front(target_position, target_velocity, eta, obj, robot, workspace, throwing_map_,
                  release_orientation, q0, config)


def replan(plan: TossPlan, target_position, target_velocity, *, eta=None,
           obj: TossObject | None = None, robot: DualArm | None = None, workspace=None,
           throwing_map_=None, release_orientation=None,
           config: PlannerConfig = PlannerConfig()) -> TossPlan:
    """Plan again from new target estimates, warm-started from ``plan``.

    The release solves start from the planned release configuration ``plan.release.q`` (when
    it holds the box; else from the default grasp), so a re-plan at 10 Hz finds the release
    next to the one the robot is heading for in a few SQP iterations. Same compiled kernel as
    ``plan_toss``.

    Args:
      plan: an earlier ``TossPlan`` (of the same object and configuration).
      Others: as ``plan_toss``.

    Returns:
      ``TossPlan``.
    """
    q_prev = plan.release.q
    holds = bool(np.all(np.isfinite(np.asarray(q_prev)))) and int(plan.release.status) not in (
        ReleaseStatus.INVALID_INPUT, ReleaseStatus.BAD_START)
    return _front(target_position, target_velocity, eta, obj, robot, workspace, throwing_map_,
                  release_orientation, q_prev if holds else None, config)


def _plan_many(robot, tmap, workspace, p, v, eta, q0, box_size, r_des, cfg, method):
    def one(pv):
        return plan_kernel(robot, tmap, workspace, pv[0], pv[1], eta, q0, box_size, r_des, cfg)

    return jax.lax.map(one, (p, v)) if method == "map" else jax.vmap(one)((p, v))


_plan_many_jit = jax.jit(_plan_many, static_argnames=("cfg", "method"))


def plan_toss_batch(target_positions, target_velocities, *, eta=None,
                    obj: TossObject | None = None, robot: DualArm | None = None, workspace=None,
                    throwing_map_=None, release_orientation=None,
                    config: PlannerConfig = PlannerConfig(), method: str | None = None
                    ) -> TossPlan:
    """``plan_toss`` for many targets in one jitted call.

    Args:
      target_positions: (N, 3) tray positions.
      target_velocities: (N, 3) or (3,) tray velocities.
      method: ``"map"`` (``lax.map``: one plan after the other inside the call, each stopping
        as soon as it is done; the fast choice on a CPU) or ``"vmap"`` (all at once: every
        member runs as long as the slowest; the fast choice on a GPU). None: ``"map"`` on a
        CPU, ``"vmap"`` otherwise.
      Others: as ``plan_toss``.

    Returns:
      ``TossPlan`` with leaves of leading dimension N.
    """
    if method is None:
        method = "map" if jax.default_backend() == "cpu" else "vmap"
    if method not in ("map", "vmap"):
        raise ValueError(f"method: expected 'map' or 'vmap', got {method!r}")
    check_array("target_positions", target_positions, last_dims=(3,), finite=False)
    check_array("target_velocities", target_velocities, last_dims=(3,), finite=False)
    p = np.asarray(target_positions)
    if p.ndim != 2:
        raise ValueError(f"target_positions: expected shape (N, 3), got {p.shape}")
    v = np.broadcast_to(np.asarray(target_velocities), p.shape)
    dtype = jnp.result_type(jnp.asarray(p), jnp.float32)
    robot_, tmap, ws, q0, size, r_des, eta = _models_for_call(
        eta, obj, robot, workspace, throwing_map_, release_orientation, dtype)
    return _plan_many_jit(robot_, tmap, ws, jnp.asarray(p, dtype), jnp.asarray(v, dtype),
                          jnp.asarray(eta, dtype), q0, size, r_des, cfg=config, method=method)


# --------------------------------------------------------------------------------------------
# Reading a plan.


def _vec(v, digits=3) -> str:
    return "[" + ", ".join(f"{x:.{digits}f}" for x in np.asarray(v, float).ravel()) + "]"


def plan_summary(plan: TossPlan) -> dict:
    """A plan as plain Python (JSON-ready): statuses by name, arrays as lists, SI units.

    Only what the outcome makes meaningful: a plan that is not OK carries its status, the
    reason in words and the candidates tried, not a release or a start time.
    """
    from jaxtoss.status import status_message, status_name

    p = jax.tree.map(np.asarray, plan)
    ok = int(p.status) == PlanStatus.OK

    def fl(x):
        return float(x) if np.isfinite(x) else None

    out = {
        "status": status_name(p.status),
        "message": status_message(p.status),
        "target": {"position": p.target_position.tolist(),
                   "velocity": p.target_velocity.tolist()},
        "eta": float(p.eta),
        "candidates": [
            {"time": float(t), "landing_position": x.tolist(), "likelihood": float(lk),
             "release_status": status_name(st) if st >= 0 else None,
             "start_time": fl(s0), "usable": bool(u)}
            for t, x, lk, st, s0, u, tr in zip(p.candidates.time, p.candidates.landing_position,
                                                p.candidates.likelihood,
                                                p.candidates.release_status,
                                                p.candidates.start_time, p.candidates.usable,
                                                p.candidates.tried) if tr],
        "intercept": {"status": status_name(p.intercept.status),
                      "tossable": bool(p.intercept.tossable),
                      "position": p.intercept.position.tolist(),
                      "time": float(p.intercept.time),
                      "likelihood": float(p.intercept.likelihood)},
    }
    if ok:
        r = p.release
        out.update(
            landing_position=p.landing_position.tolist(),
            release={"status": status_name(r.status), "q": r.q.tolist(), "dq": r.dq.tolist(),
                     "position": r.position.tolist(), "velocity": r.velocity.tolist(),
                     "speed": float(np.linalg.norm(r.velocity)),
                     "angular_velocity": r.angular_velocity.tolist(),
                     "landing_error": float(r.landing_error),
                     "iterations": int(r.iterations)},
            min_speed=float(p.min_speed),
            flight_time=float(p.flight_time),
            robot_path={"length": float(p.motion.path_length),
                        "duration": float(p.motion.duration),
                        "average_speed": float(p.motion.average_speed)},
            state_to_go={"position": p.state_to_go.position.tolist(),
                         "distance": float(p.state_to_go.distance),
                         "interception_duration": float(p.state_to_go.interception_duration)},
            start_time=float(p.start_time),
        )
    return out


def describe(plan: TossPlan) -> str:
    """The plan in words, one coherent outcome: the toss when OK, else why there is none."""
    from jaxtoss.status import status_message, status_name

    p = jax.tree.map(np.asarray, plan)
    lines = [f"target              at {_vec(p.target_position)} m moving "
             f"{_vec(p.target_velocity)} m/s; eta {float(p.eta):.5f} 1/m"]
    tried = [i for i in range(len(p.candidates.tried)) if p.candidates.tried[i]]
    for i in tried:
        c = p.candidates
        when = (f"start in {float(c.start_time[i]):.2f} s" if np.isfinite(c.start_time[i])
                else "no start time")
        lines.append(f"  candidate         {_vec(c.landing_position[i])} at t = "
                     f"{float(c.time[i]):.2f} s, likelihood {float(c.likelihood[i]):.3f}: "
                     f"release {status_name(c.release_status[i])}"
                     + (f", {when}" if c.release_status[i] == 0 else "")
                     + (" (chosen)" if c.usable[i] else ""))
    if int(p.status) != PlanStatus.OK:
        lines.append(f"no plan             {status_name(p.status)}: {status_message(p.status)}")
        if not tried:
            lines.append(f"  intercept search  {status_name(p.intercept.status)}: "
                         f"{status_message(p.intercept.status)}")
        return "\n".join(lines)
    r, go, m = p.release, p.state_to_go, p.motion
    standing = int(p.intercept.status) == InterceptStatus.TARGET_STATIONARY
    lines += [
        f"intercept           {_vec(p.intercept.position)} m (tray) in "
        f"{float(p.intercept.time):.3f} s, likelihood {float(p.intercept.likelihood):.3f}; the "
        f"box's centre lands at {_vec(p.landing_position)}",
        f"release             {int(r.iterations)} SQP iterations; box at {_vec(r.position)} m, "
        f"velocity {_vec(r.velocity)} m/s (speed {float(np.linalg.norm(r.velocity)):.3f}; "
        f"least possible from there {float(p.min_speed):.3f})",
        f"  landing error     {float(r.landing_error) * 1e3:.1f} mm (exact free flight); spin "
        f"{float(np.linalg.norm(r.angular_velocity)):.3f} rad/s",
        f"  q left  (rad)     {_vec(r.q[:7])}",
        f"  q right (rad)     {_vec(r.q[7:])}",
        f"  dq left (rad/s)   {_vec(r.dq[:7])}",
        f"  dq right (rad/s)  {_vec(r.dq[7:])}",
        f"flight              {float(p.flight_time):.3f} s",
        f"robot path (DS)     {float(m.path_length):.3f} m at {float(m.average_speed):.3f} m/s "
        f"average: {float(m.duration):.3f} s",
        ("start               now: the target stands still" if standing else
         f"start               in {float(p.start_time):.3f} s, when the tray is at "
         f"{_vec(go.position)} m ({float(go.distance):.3f} m before the intercept)"),
    ]
    return "\n".join(lines)
