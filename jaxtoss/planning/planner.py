"""The toss planner: "toss the box onto this moving target" as one library call (Sec. 5-6.2).

Problems P1 and P2 of Bombile & Billard chained, for a target (the tray on the conveyor) at
``p`` moving at ``v``: where to land (the intercept of highest tossable likelihood, Eq. 30),
how to release (Algorithm 1) and when to start (Eq. 33-37); the steps are described in
``jaxtoss.planning.planner_kernel``.

The core, ``plan_kernel``, is a pure JAX function of one target: the candidate search is a
bounded ``lax.while_loop`` inside it, so a user can ``jax.jit`` it and ``jax.vmap`` it over many
targets. ``plan_toss`` is its eager front (input checks, defaults, one compilation per
configuration), ``replan`` warm-starts it from an earlier plan (the release solve seeded with
the planned release configuration, so re-plans at 10 Hz stay close to the plan the robot is
executing). Nothing prints, nothing reads Hydra; ``status_message(plan.status)`` explains a
failure in words.

Modules: ``planner_kernel`` (``plan_kernel``, ``PlannerConfig``, ``PlanStatus``, ``TossPlan``)
and this one, the eager fronts and the plan as JSON-ready data (``plan_summary``) or words
(``describe``); the kernel's names are re-exported here.

References:
  M. Bombile, A. Billard, Sec. 4-6.2 (the plan of ``planner_kernel``: Algorithm 1, Eq. 30,
  Eq. 32-37).
"""

from __future__ import annotations

import collections

import jax
import jax.numpy as jnp
import numpy as np

from jaxtoss._checks import check_array
from jaxtoss.flight.objects import TossObject
from jaxtoss.learning import throwing_map
from jaxtoss.planning import release
from jaxtoss.planning.interception import InterceptConfig, InterceptStatus, MotionEstimateConfig
from jaxtoss.planning.planner_kernel import (
    PlanCandidates,
    PlannerConfig,
    PlanStatus,
    TossPlan,
    _plan_jit,
    plan_kernel,
)
from jaxtoss.planning.release import ReleaseStatus
from jaxtoss.robot import DualArm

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


def _check_target(target_position, target_velocity, kernel: str) -> None:
    """ValueError naming the argument unless both are one (3,) target (``kernel``: what to
    vmap for many)."""
    for name, value in (("target_position", target_position),
                        ("target_velocity", target_velocity)):
        check_array(name, value, last_dims=(3,), finite=False)
        if np.shape(value) != (3,):
            raise ValueError(f"{name}: expected shape (3,), got {np.shape(value)}; for many "
                             f"targets vmap {kernel}")


def _front(target_position, target_velocity, eta, obj, robot, workspace, throwing_map_,
           release_orientation, q0, config):
    _check_target(target_position, target_velocity, "plan_kernel (see jaxtoss.planning.planner)")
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
