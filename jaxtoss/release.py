"""Feasible release state of the dual-arm robot: the bi-level kinematic SQP (Algorithm 1).

Problem P2 of Bombile & Billard (Sec. 4.2-4.4): for a landing point ``x_l`` and an object of
drag parameter eta, find a joint state ``(q, dq)`` of the two arms holding the box that respects
joint position and velocity limits and the rigid grasp (Eq. 15-17) and throws with (near)
minimum speed (Eq. 18). Each iteration ``k``, at the state ``(q_k, dq_k)``:

1. model: object pose ``x_r(q_k)``, ``R_O(q_k)``, ``J_o`` (6, 14), ``J_c`` (12, 14) (Eq. 3-5) and
   ``Jdot dq`` by forward-mode autodiff;
2. the inverse throwing map: ``v_r(x_bar, eta)`` and ``J_vr = dv_r/dx_bar`` at
   ``x_bar = x_l - x_r(q_k)`` (Eq. 9-11);
3. top level (Eq. 20-21): ``dq^f = argmin |J_p dq - v_r|^2 + w_w |J_w dq|^2`` subject to
   ``|dq| <= dq_max`` and the grasp ``J_c dq = 0`` (added here: a release velocity that breaks
   the grasp is not feasible), giving the closest feasible release velocity
   ``xdot^f = J_p dq^f``; the angular term keeps the box from spinning (the paper assumes no
   rotation in flight);
4. task accelerations (Eq. 29): ``xdd_p = gamma xdd_fvr + (1 - gamma) xdd_mvr`` with
   ``xdd_fvr = -K_p (xdot^f - v_r) - K_d J_p dq`` and
   ``xdd_mvr = -K_d (J_p dq + K_p J_r^-1 v_r)``, ``J_r = dv_r/dx_r = -J_vr`` (a damped inverse);
   orientation by a PD law on the axis-angle error between ``R_O`` and ``R_O^d``;
5. bottom level (Eq. 22-28): ``ddq* = argmin sum_i |J_i ddq - (xdd_i - Jdot_i dq)|^2_w`` subject
   to ``J_c ddq = -Jdot_c dq - J_c dq / dt`` (Eq. 23 with a drift correction), the position,
   velocity and stopping-margin bounds of Eq. 24-27 (the margin
   ``Delta q_j = (dq^f_j)^2 / (2 ddq_max_j)`` is dropped for a joint whose box would be empty);
6. update (Eq. 19): ``q += dt dq + dt^2 ddq*``, ``dq += dt ddq*``.

Stopping (Sec. 4.3): a feasible state whose release ``(x_r(q_k), xdot^f)`` lands within
``landing_tol`` of ``x_l`` under the *exact* free-flight model (``jaxtoss.projectile``, not only
the learned map); or the cost of Eq. 18 on a plateau for ``plateau_iterations``; or
``max_iterations``. Beyond the paper, the found release velocity is then corrected by Newton
steps through the differentiable rollout (``throwing_map.refine``) and re-projected onto the
feasible set by the top-level QP, so that feasible releases land within millimetres.

Both QP levels go through ``jaxtoss.qp.solve``: ``backend="clarabel"`` (host callback) or
``"jax"`` (batched interior point; ``solve_release_batch`` vmaps it). The whole solve is one
``lax.while_loop`` compiled once per (backend, config, robot structure).

References:
  M. Bombile, A. Billard, Sec. 4.2-4.4, Eq. 14-29, Algorithm 1.
"""

from __future__ import annotations

import enum
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxtoss import projectile, qp, throwing_map
from jaxtoss._checks import check_array
from jaxtoss.robot import DualArm, box_grasp_poses, dual_grasp_kinematics, dual_tool_kinematics

__all__ = [
    "ReleaseConfig",
    "ReleaseState",
    "ReleaseStatus",
    "status_message",
    "grasp_configuration",
    "default_start",
    "solve_release",
    "solve_release_batch",
]


class ReleaseStatus(enum.IntEnum):
    """Why a release-state solve ended (``ReleaseState.status``)."""

    FEASIBLE = 0
    NO_FEASIBLE_VELOCITY = 1  # limits keep the achievable velocity from landing on target
    JOINT_LIMITS = 2  # the last state violates joint position or velocity limits
    NOT_CONVERGED = 3  # iteration budget spent while still improving
    GRASP_VIOLATED = 4  # J_c dq too large: the tools would not move as one body
    QP_FAILED = 5  # a QP reported infeasible or a numerical failure
    OUT_OF_DOMAIN = 6  # the relative landing point left the throwing map's trained domain
    ETA_OUT_OF_RANGE = 7  # eta outside the throwing map's trained range
    INVALID_INPUT = 8  # non-finite landing point, eta or start state


_MESSAGES = {
    ReleaseStatus.FEASIBLE: "feasible release state found",
    ReleaseStatus.NO_FEASIBLE_VELOCITY: "no feasible velocity: joint velocity limits keep the "
    "achievable release velocity from landing within tolerance",
    ReleaseStatus.JOINT_LIMITS: "joint limits violated by the final state",
    ReleaseStatus.NOT_CONVERGED: "no convergence within the iteration budget",
    ReleaseStatus.GRASP_VIOLATED: "grasp constraint J_c dq = 0 violated",
    ReleaseStatus.QP_FAILED: "a QP of the SQP failed (infeasible or numerical failure)",
    ReleaseStatus.OUT_OF_DOMAIN: "landing point outside the throwing map's trained domain",
    ReleaseStatus.ETA_OUT_OF_RANGE: "eta outside the throwing map's trained range",
    ReleaseStatus.INVALID_INPUT: "non-finite landing point, eta or start state",
}


def status_message(status) -> str:
    """Text for a ``ReleaseStatus`` code."""
    return _MESSAGES[ReleaseStatus(int(status))]


class ReleaseConfig(NamedTuple):
    """SQP settings (hashable: static under jit). Defaults mirror ``configs/release/default.yaml``.

    Attributes:
      dt: step length of Eq. 19 (s).
      max_iterations: iteration budget.
      plateau_iterations: consecutive iterations of negligible cost change that stop the solve.
      plateau_tol: relative cost change counted as negligible.
      landing_tol: accepted landing error under the exact free-flight model (m).
      grasp_tol: largest accepted ``|J_c dq|_inf`` (m/s).
      gamma: weight of the feasibility task against the minimum-velocity task (Eq. 29).
      kp, kd: gains of Eq. 29 (times identity).
      kp_orientation, kd_orientation: PD gains of the orientation task.
      w_position, w_orientation: weights of the bottom-level tasks (Eq. 22, 28).
      w_angular: top-level weight on the object's angular velocity.
      damping: Tikhonov weight on dq (top) and ddq (bottom).
      pinv_damping: damping of the inverse of ``J_r`` in Eq. 29.
      stop_at_first_feasible: the paper's rule; False runs on to the plateau and returns the
        slowest feasible release seen.
      refine_iterations: Newton steps through the rollout on the final release (0: off).
      qp: ``jaxtoss.qp.QPSettings`` of both levels. An approximate QP step is enough inside
        the SQP (the next iteration corrects it, and the returned state's limits, grasp and
        landing are verified independently), hence the loose ``reduced_tol_factor``.
    """

    dt: float = 0.1
    max_iterations: int = 60
    plateau_iterations: int = 5
    plateau_tol: float = 1e-2
    landing_tol: float = 0.05
    grasp_tol: float = 1e-3
    gamma: float = 0.8
    kp: float = 4.0
    kd: float = 4.0
    kp_orientation: float = 10.0
    kd_orientation: float = 5.0
    w_position: float = 1.0
    w_orientation: float = 0.5
    w_angular: float = 1.0
    damping: float = 1e-4
    pinv_damping: float = 1e-2
    stop_at_first_feasible: bool = True
    refine_iterations: int = 2
    qp: qp.QPSettings = qp.QPSettings(max_iter=50, reduced_tol_factor=1e4)


class ReleaseState(NamedTuple):
    """Result of ``solve_release`` (batched leaves from ``solve_release_batch``).

    Attributes:
      q: (14,) release joint positions, left arm first.
      dq: (14,) release joint velocities (the feasible ``dq^f``).
      position: (3,) object release position ``x_r(q)``.
      velocity: (3,) achieved object release velocity ``J_o dq`` (linear part).
      feasible: () bool: joint limits and grasp hold and the release lands within
        ``landing_tol`` of the target under the exact free-flight model.
      landing_error: () distance between the exact landing point and the target (m).
      iterations: () SQP iterations used.
      status: () int32 ``ReleaseStatus``.
    """

    q: jax.Array
    dq: jax.Array
    position: jax.Array
    velocity: jax.Array
    feasible: jax.Array
    landing_error: jax.Array
    iterations: jax.Array
    status: jax.Array


# --------------------------------------------------------------------------------------------
# Start configuration: both pads on the box (inverse kinematics of the grasp).


def _stacked(robot: DualArm, name: str, dtype):
    """(14,) a per-arm limit vector, left arm first (traceable)."""
    return jnp.concatenate([jnp.asarray(getattr(a, name), dtype) for a in robot.arms])


def _rotation_error(r, r_des):
    """Axis-angle vector of ``r r_des^T`` (world frame), stable near zero."""
    m = r @ r_des.T
    w = 0.5 * jnp.stack([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])
    s = jnp.sqrt(jnp.sum(w * w) + 1e-30)
    c = jnp.clip(0.5 * (jnp.trace(m) - 1.0), -1.0, 1.0)
    angle = jnp.arctan2(s, c)
    return w * jnp.where(s > 1e-12, angle / s, 1.0)


def grasp_configuration(robot: DualArm, object_position, object_rotation=None,
                        box_size=(0.26, 0.26, 0.26), q_guess=None, iterations=100):
    """Joint configuration whose pads hold the box at a pose (damped least-squares IK).

    Args:
      robot: the dual arm.
      object_position: (3,) box centre (world frame).
      object_rotation: (3, 3) box orientation; identity by default.
      box_size: (3,) box edge lengths.
      q_guess: (14,) initial guess; elbows bent in front by default.
      iterations: static Gauss-Newton iterations.

    Returns:
      ``(q (14,), residual ())``: the configuration (clipped to the joint limits) and the
      largest remaining pose error (m or rad).
    """
    dtype = jnp.result_type(jnp.asarray(object_position), jnp.float32)
    p_o = jnp.asarray(object_position, dtype)
    r_o = jnp.eye(3, dtype=dtype) if object_rotation is None else jnp.asarray(object_rotation,
                                                                             dtype)
    r_des, p_des = box_grasp_poses(r_o, p_o, jnp.asarray(box_size, dtype))
    if q_guess is None:
        arm = np.array([0.0, 0.6, 0.0, -1.6, 0.0, 0.9, 0.0])
        q_guess = np.concatenate([arm * [1, 1, 1, 1, 1, 1, 1] + [0.6, 0, 0, 0, 0, 0, 0],
                                  arm + [-0.6, 0, 0, 0, 0, 0, 0]])
    q = jnp.asarray(q_guess, dtype)
    lo, hi = _stacked(robot, "q_min", dtype), _stacked(robot, "q_max", dtype)

    def error(q):
        tk = dual_tool_kinematics(robot, q)
        e_p = (tk.position - p_des).reshape(-1)
        e_r = jax.vmap(_rotation_error)(tk.rotation, r_des).reshape(-1)
        return jnp.concatenate([e_p[:3], e_r[:3], e_p[3:], e_r[3:]])

    def step(_, q):
        e, jac = error(q), jax.jacfwd(error)(q)
        dq = jnp.linalg.solve(jac.T @ jac + 1e-4 * jnp.eye(14, dtype=dtype), -jac.T @ e)
        return jnp.clip(q + jnp.clip(dq, -0.3, 0.3), lo, hi)

    q = jax.lax.fori_loop(0, iterations, step, q)
    return q, jnp.max(jnp.abs(error(q)))


@functools.lru_cache(maxsize=2)
def _default_start(x64: bool):
    return _grasp_start(DualArm.default())


def _grasp_start(robot: DualArm):
    q, res = jax.jit(grasp_configuration)(robot, jnp.array([0.45, 0.0, 0.35]))
    return np.asarray(q), float(res)


def default_start(robot: DualArm | None = None) -> np.ndarray:
    """(14,) default start: the pads hold the 0.26 m box centred at (0.45, 0, 0.35).

    Raises:
      RuntimeError: the grasp inverse kinematics did not reach the box (error > 1 mm).
    """
    q, res = (_default_start(bool(jax.config.jax_enable_x64)) if robot is None
              else _grasp_start(robot))
    if not res < 1e-3:
        raise RuntimeError(f"default_start: grasp IK residual {res:.2e} m/rad")
    return q


# --------------------------------------------------------------------------------------------
# One SQP solve.


class _Carry(NamedTuple):
    q: jax.Array
    dq: jax.Array
    it: jax.Array
    cost: jax.Array
    plateau: jax.Array
    done: jax.Array
    qp_failed: jax.Array
    best: tuple  # (q, dq_f, score, found)


def _top_level(gk, v_target, cfg: ReleaseConfig, dq_max, backend):
    """Eq. 20-21: the closest feasible release velocity to ``v_target``."""
    j_p, j_w = gk.jac_o[:3], gk.jac_o[3:]
    n = j_p.shape[1]
    p1, q1 = qp.least_squares(j_p, v_target)
    p2, q2 = qp.least_squares(j_w, jnp.zeros(3, j_p.dtype), jnp.full(3, cfg.w_angular, j_p.dtype))
    prob = qp.make_qp(p1 + p2 + 2 * cfg.damping * jnp.eye(n, dtype=j_p.dtype), q1 + q2,
                      A_eq=gk.jac_c, b_eq=jnp.zeros(gk.jac_c.shape[0], j_p.dtype),
                      lower=-dq_max, upper=dq_max)
    sol = qp.solve(prob, backend=backend, settings=cfg.qp)
    dq_f = jnp.where(sol.converged, sol.x, 0.0)
    return dq_f, j_p @ dq_f, sol.converged


def _release_kernel(robot, tmap, target, eta, q0, r_des, cfg: ReleaseConfig, backend):
    dtype = q0.dtype
    q_min, q_max = _stacked(robot, "q_min", dtype), _stacked(robot, "q_max", dtype)
    dq_max, ddq_max = _stacked(robot, "dq_max", dtype), _stacked(robot, "ddq_max", dtype)
    dt = jnp.asarray(cfg.dt, dtype)
    eye3 = jnp.eye(3, dtype=dtype)

    def model(q):
        return dual_grasp_kinematics(robot, q)

    def evaluate(gk, q, dq_f, v_f):
        """Exact landing error, limit and grasp checks of a candidate release at ``q``."""
        land = projectile.landing(gk.object_position, v_f, eta, target[2])
        err = jnp.where(land.reached, jnp.linalg.norm(land.position - target), jnp.inf)
        limits = jnp.all(q >= q_min - 1e-6) & jnp.all(q <= q_max + 1e-6)
        limits &= jnp.all(jnp.abs(dq_f) <= dq_max * (1 + 1e-5) + 1e-6)
        grasp = jnp.max(jnp.abs(gk.jac_c @ dq_f)) <= cfg.grasp_tol
        return err, limits, grasp

    def body(c: _Carry) -> _Carry:
        q, dq = c.q, c.dq
        gk = model(q)
        x_bar = target - gk.object_position
        v_r, j_vr = tmap.predict_and_jacobian(x_bar, eta)
        # Top level (Eq. 20-21).
        dq_f, xdot_f, ok1 = _top_level(gk, v_r, cfg, dq_max, backend)
        # Task accelerations (Eq. 29), J_r = dv_r/dx_r = -J_vr (damped inverse).
        j_p, j_w = gk.jac_o[:3], gk.jac_o[3:]
        xdot = j_p @ dq
        j_r = -j_vr
        j_r_inv = j_r.T @ jnp.linalg.inv(j_r @ j_r.T + cfg.pinv_damping * eye3)
        xdd_fvr = -cfg.kp * (xdot_f - v_r) - cfg.kd * xdot
        xdd_mvr = -cfg.kd * (xdot + cfg.kp * (j_r_inv @ v_r))
        xdd_p = cfg.gamma * xdd_fvr + (1.0 - cfg.gamma) * xdd_mvr
        omega = j_w @ dq
        xdd_o = (-cfg.kp_orientation * _rotation_error(gk.object_rotation, r_des)
                 - cfg.kd_orientation * omega)
        # Jdot dq of the object and contact Jacobians (forward-mode autodiff along dq).
        _, jdot_dq_o = jax.jvp(lambda q: model(q).jac_o @ dq, (q,), (dq,))
        _, jdot_dq_c = jax.jvp(lambda q: model(q).jac_c @ dq, (q,), (dq,))
        # Bottom level (Eq. 22-28).
        p1, q1 = qp.least_squares(j_p, xdd_p - jdot_dq_o[:3], jnp.full(3, cfg.w_position, dtype))
        p2, q2 = qp.least_squares(j_w, xdd_o - jdot_dq_o[3:],
                                  jnp.full(3, cfg.w_orientation, dtype))
        base = q + dt * dq
        lo, hi = qp.intersect_bounds(((q_min - base) / dt**2, (q_max - base) / dt**2),
                                     ((-dq_max - dq) / dt, (dq_max - dq) / dt))
        margin = dq_f**2 / (2.0 * ddq_max)  # Eq. 27
        lo26, hi26 = (q_min + margin - base) / dt**2, (q_max - margin - base) / dt**2
        use = jnp.maximum(lo, lo26) <= jnp.minimum(hi, hi26)
        lo = jnp.where(use, jnp.maximum(lo, lo26), lo)
        hi = jnp.where(use, jnp.minimum(hi, hi26), hi)
        # J_c has rank 6 of 12 rows and Jdot_c dq need not lie in its range: project the
        # right-hand side onto range(J_c) so that the equalities stay consistent.
        b_c = -jdot_dq_c - gk.jac_c @ dq / dt
        b_c = gk.jac_c @ (jnp.linalg.pinv(gk.jac_c, rtol=1e-4) @ b_c)
        prob = qp.make_qp(p1 + p2 + 2 * cfg.damping * jnp.eye(14, dtype=dtype), q1 + q2,
                          A_eq=gk.jac_c, b_eq=b_c, lower=lo, upper=hi)
        sol = qp.solve(prob, backend=backend, settings=cfg.qp)
        ddq = jnp.where(sol.converged, sol.x, 0.0)
        # The candidate release of this iterate and the stopping rules.
        err, limits, grasp = evaluate(gk, q, dq_f, xdot_f)
        feasible = ok1 & limits & grasp & (err <= cfg.landing_tol)
        speed = jnp.linalg.norm(xdot_f)
        best_q, best_dq, best_score, found = c.best
        better = feasible & (speed < best_score)
        best = (jnp.where(better, q, best_q), jnp.where(better, dq_f, best_dq),
                jnp.where(better, speed, best_score), found | feasible)
        cost = (jnp.sum(v_r**2) + jnp.sum((xdot_f - v_r) ** 2)
                + jnp.sum(_rotation_error(gk.object_rotation, r_des) ** 2))
        flat = jnp.abs(cost - c.cost) <= cfg.plateau_tol * jnp.maximum(cost, 1.0)
        plateau = jnp.where(flat, c.plateau + 1, 0)
        done = (plateau >= cfg.plateau_iterations) | ~sol.converged | ~ok1
        if cfg.stop_at_first_feasible:
            done |= feasible
        q_new = jnp.where(done, q, base + dt**2 * ddq)
        dq_new = jnp.where(done, dq, dq + dt * ddq)
        return _Carry(q_new, dq_new, c.it + 1, cost, plateau, done,
                      c.qp_failed | ~sol.converged | ~ok1, best)

    def cond(c: _Carry):
        return (~c.done) & (c.it < cfg.max_iterations)

    zeros = jnp.zeros(14, dtype)
    init = _Carry(q0, zeros, jnp.zeros((), jnp.int32), jnp.asarray(jnp.inf, dtype),
                  jnp.zeros((), jnp.int32), jnp.zeros((), bool), jnp.zeros((), bool),
                  (q0, zeros, jnp.asarray(jnp.inf, dtype), jnp.zeros((), bool)))
    c = jax.lax.while_loop(cond, body, init)

    # The returned state: the best feasible one seen, else the last iterate's candidate.
    gk_last = model(c.q)
    v_last, _ = tmap.predict_and_jacobian(target - gk_last.object_position, eta)
    dq_last, _, ok_last = _top_level(gk_last, v_last, cfg, dq_max, backend)
    best_q, best_dq, _, found = c.best
    q = jnp.where(found, best_q, c.q)
    dq_f = jnp.where(found, best_dq, dq_last)
    gk = model(q)
    v_f = gk.jac_o[:3] @ dq_f
    err, limits, grasp = evaluate(gk, q, dq_f, v_f)

    if cfg.refine_iterations:
        # Beyond the paper: Newton on the exact landing error, then back onto the feasible set.
        ref = throwing_map.refine(target - gk.object_position, eta, v_f,
                                  iterations=cfg.refine_iterations)
        dq_r, v_r, ok_r = _top_level(gk, ref.velocity, cfg, dq_max, backend)
        err_r, limits_r, grasp_r = evaluate(gk, q, dq_r, v_r)
        take = ok_r & jnp.all(jnp.isfinite(ref.velocity)) & limits_r & grasp_r & (err_r < err)
        dq_f = jnp.where(take, dq_r, dq_f)
        v_f = jnp.where(take, v_r, v_f)
        err = jnp.where(take, err_r, err)

    in_domain = tmap.in_domain(target - gk.object_position, eta)
    feasible = limits & grasp & (err <= cfg.landing_tol)
    s = ReleaseStatus
    status = jnp.where(
        feasible, s.FEASIBLE,
        jnp.where(~in_domain, s.OUT_OF_DOMAIN,
                  jnp.where((~ok_last | c.qp_failed) & ~found, s.QP_FAILED,
                            jnp.where(~limits, s.JOINT_LIMITS,
                                      jnp.where(~grasp, s.GRASP_VIOLATED,
                                                jnp.where(c.plateau >= cfg.plateau_iterations,
                                                          s.NO_FEASIBLE_VELOCITY,
                                                          s.NOT_CONVERGED))))))
    return ReleaseState(q, dq_f, gk.object_position, v_f, feasible, err, c.it,
                        status.astype(jnp.int32))


def _guarded_kernel(robot, tmap, target, eta, q0, r_des, cfg, backend):
    """The kernel behind input checks that must hold inside jit (statuses, no exceptions)."""
    valid = jnp.all(jnp.isfinite(target)) & jnp.isfinite(eta) & jnp.all(jnp.isfinite(q0))
    lo, hi = tmap.eta_range
    eta_ok = (eta >= lo - 1e-9) & (eta <= hi + 1e-9)
    safe_target = jnp.where(valid, target, jnp.array([1.0, 0.0, 0.25], target.dtype))
    safe_eta = jnp.where(valid & eta_ok, eta, jnp.asarray(lo, eta.dtype))
    safe_q0 = jnp.where(valid, q0, jnp.zeros_like(q0))
    out = _release_kernel(robot, tmap, safe_target, safe_eta, safe_q0, r_des, cfg, backend)
    bad = ~valid | ~eta_ok
    status = jnp.where(~valid, ReleaseStatus.INVALID_INPUT,
                       jnp.where(~eta_ok, ReleaseStatus.ETA_OUT_OF_RANGE, out.status))
    return out._replace(feasible=out.feasible & ~bad, status=status.astype(jnp.int32),
                        landing_error=jnp.where(bad, jnp.nan, out.landing_error))


@functools.partial(jax.jit, static_argnames=("cfg", "backend"))
def _solve_one(robot, tmap, target, eta, q0, r_des, cfg, backend):
    return _guarded_kernel(robot, tmap, target, eta, q0, r_des, cfg, backend)


@functools.partial(jax.jit, static_argnames=("cfg", "backend"))
def _solve_many(robot, tmap, target, eta, q0, r_des, cfg, backend):
    fn = functools.partial(_guarded_kernel, robot, tmap, cfg=cfg, backend=backend)
    return jax.vmap(lambda t, e: fn(t, e, q0, r_des))(target, eta)


def _inputs(robot, tmap, q0, release_orientation, dtype):
    robot = DualArm.default() if robot is None else robot
    tmap = throwing_map.ThrowingMap.default() if tmap is None else tmap
    q0 = default_start(robot) if q0 is None else q0
    check_array("q0", q0, last_dims=(14,))
    r_des = np.eye(3) if release_orientation is None else release_orientation
    check_array("release_orientation", r_des, last_dims=(3, 3))
    return robot, tmap.astype(dtype), jnp.asarray(q0, dtype), jnp.asarray(r_des, dtype)


def solve_release(landing_position, eta, *, robot: DualArm | None = None, q0=None,
                  release_orientation=None, backend: str = "clarabel",
                  config: ReleaseConfig = ReleaseConfig(), throwing_map_=None) -> ReleaseState:
    """Feasible release state for one landing point (Algorithm 1), jitted.

    Args:
      landing_position: (3,) desired landing point ``x_l`` (world frame, m).
      eta: () drag parameter of the object (1/m), within the throwing map's ``eta_range``.
      robot: the dual arm; ``DualArm.default()`` when None.
      q0: (14,) start configuration holding the box; ``default_start(robot)`` when None.
      release_orientation: (3, 3) desired object orientation ``R_O^d``; identity when None.
      backend: QP backend, ``"clarabel"`` or ``"jax"``.
      config: ``ReleaseConfig`` (static: one compilation per config and backend).
      throwing_map_: a ``ThrowingMap``; the shipped one when None.

    Returns:
      ``ReleaseState``. Unreachable points, eta out of range and non-finite input give
      ``feasible`` False and a ``status`` (``ReleaseStatus``) saying why; no exception is raised
      from inside jit.

    Raises:
      ValueError: (eagerly) wrong shapes or an unknown backend.
    """
    if backend not in ("jax", "clarabel"):
        raise ValueError(f"backend: expected 'jax' or 'clarabel', got {backend!r}")
    check_array("landing_position", landing_position, last_dims=(3,), finite=False)
    dtype = jnp.result_type(jnp.asarray(landing_position), jnp.float32)
    robot, tmap, q0, r_des = _inputs(robot, throwing_map_, q0, release_orientation, dtype)
    return _solve_one(robot, tmap, jnp.asarray(landing_position, dtype), jnp.asarray(eta, dtype),
                      q0, r_des, config, backend)


def solve_release_batch(landing_positions, eta, *, robot: DualArm | None = None, q0=None,
                        release_orientation=None, backend: str = "jax",
                        config: ReleaseConfig = ReleaseConfig(), throwing_map_=None,
                        chunk_size: int | None = None) -> ReleaseState:
    """``solve_release`` vmapped over landing points and eta (for the tossable workspace).

    Args:
      landing_positions: (N, 3) landing points.
      eta: (N,) or () drag parameters.
      chunk_size: solve in chunks of this many points (memory); None: all at once.
      Others: as in ``solve_release``; the jax backend is the one that batches on a GPU.

    Returns:
      ``ReleaseState`` with leaves of leading dimension N.
    """
    check_array("landing_positions", landing_positions, last_dims=(3,), finite=False)
    x = jnp.asarray(landing_positions)
    dtype = jnp.result_type(x, jnp.float32)
    x = x.astype(dtype).reshape(-1, 3)
    e = jnp.broadcast_to(jnp.asarray(eta, dtype), x.shape[:1])
    robot, tmap, q0, r_des = _inputs(robot, throwing_map_, q0, release_orientation, dtype)
    n = x.shape[0]
    chunk = n if chunk_size is None else int(chunk_size)
    parts = [_solve_many(robot, tmap, x[s:s + chunk], e[s:s + chunk], q0, r_des, config, backend)
             for s in range(0, n, chunk)]
    return jax.tree.map(lambda *a: jnp.concatenate(a), *parts)
