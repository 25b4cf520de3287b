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
``max_iterations``. Beyond the paper, a candidate landing within ``polish_radius`` is
*polished*: Gauss-Newton steps on the exact landing error in joint-velocity space (the landing
point linearised by forward-mode autodiff of the rollout), each one a top-level QP with the same
grasp equality and velocity bounds. The polished release lands within millimetres, and
candidates the paper's rule would reject (the closest feasible velocity to the minimum-speed
one misses by more than the tolerance, but another feasible velocity hits) become feasible, so
the loop also stops earlier. The exact rollout runs only for candidates whose drag-free
landing point lies near that of ``v_r`` (a cheap gate; under ``jit`` without ``vmap`` the
skipped work costs nothing).

Both QP levels go through ``jaxtoss.qp.solve``: ``backend="clarabel"`` (host callback) or
``"jax"`` (batched interior point; ``solve_release_batch`` vmaps it). The whole solve is one
``lax.while_loop`` compiled once per (backend, config, robot structure).

References:
  M. Bombile, A. Billard, Sec. 4.2-4.4, Eq. 14-29, Algorithm 1.
"""

from __future__ import annotations

import collections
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
      qp: ``jaxtoss.qp.QPSettings`` of both levels. An approximate QP step is enough inside
        the SQP (the next iteration corrects it, and the returned state's limits, grasp and
        landing are verified independently), hence the loose ``reduced_tol_factor``.
    """

    dt: float = 0.15
    max_iterations: int = 60
    plateau_iterations: int = 5
    plateau_tol: float = 1e-2
    landing_tol: float = 0.05
    grasp_tol: float = 1e-3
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
    return _grasp_start(_default_robot())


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


class _Candidate(NamedTuple):
    """The release candidate of one SQP iterate: the box at ``q`` released with ``dq``."""

    q: jax.Array  # (14,)
    dq: jax.Array  # (14,)
    position: jax.Array  # (3,) x_r(q)
    velocity: jax.Array  # (3,) J_p dq
    error: jax.Array  # () exact landing error (m); inf: not reached or not checked
    limits: jax.Array  # () joint position and velocity limits hold
    grasp: jax.Array  # () |J_c dq|_inf <= grasp_tol
    qp_ok: jax.Array  # () the top-level QP converged


class _Carry(NamedTuple):
    q: jax.Array
    dq: jax.Array
    it: jax.Array
    cost: jax.Array
    plateau: jax.Array
    done: jax.Array
    qp_failed: jax.Array
    found: jax.Array  # a feasible candidate was seen
    since_found: jax.Array  # iterations since the first feasible candidate
    best_score: jax.Array  # landing error (stop_at_first_feasible) or speed of ``best``
    best: _Candidate  # the best feasible candidate seen
    last: _Candidate  # the latest iterate's candidate


# The rigid grasp fixes the relative twist of the two tools: J_c (12 x 14) has rank 6.
_GRASP_RANK = 6


class _GraspBasis(NamedTuple):
    """One SVD of ``J_c`` per SQP iteration, shared by every QP of that iteration."""

    null: jax.Array  # (14, 8) orthonormal basis of null(J_c): the motions that keep the grasp
    u: jax.Array  # (12, 6) left singular vectors of the range
    s_inv: jax.Array  # (6,) inverted singular values (0 below rtol * s_max)
    v: jax.Array  # (14, 6) right singular vectors of the row space


def _grasp_basis(jac_c, rtol=1e-4) -> _GraspBasis:
    u, s, vt = jnp.linalg.svd(jac_c, full_matrices=True)
    r = _GRASP_RANK
    keep = s[:r] > rtol * s[0]
    s_inv = jnp.where(keep, 1.0 / jnp.where(keep, s[:r], 1.0), 0.0)
    return _GraspBasis(vt[r:].T, u[:, :r], s_inv, vt[:r].T)


def _solve_grasped(P, q, basis: _GraspBasis, lower, upper, cfg: ReleaseConfig, backend,
                   offset=None):
    """``min 1/2 x'Px + q'x`` s.t. ``J_c x = J_c offset`` and ``lower <= x <= upper``.

    The grasp equality is eliminated with the iteration's null-space basis,
    ``x = offset + N z``, so every QP of an iteration shares one SVD and the solver sees 8
    unknowns with 14 two-sided rows ``lower - offset <= N z <= upper - offset`` (an
    equivalent problem: same optimum, no equality rows). Returns ``(x (14,), converged ())``,
    ``x`` zero where the QP failed.
    """
    n_ = basis.null
    off = jnp.zeros(n_.shape[0], n_.dtype) if offset is None else offset
    prob = qp.make_qp(n_.T @ P @ n_, n_.T @ (P @ off + q), A_ineq=n_, l_ineq=lower - off,
                      u_ineq=upper - off)
    sol = qp.solve(prob, backend=backend, settings=cfg.qp)
    return jnp.where(sol.converged, off + n_ @ sol.x, 0.0), sol.converged


def _top_level(gk, basis, v_target, cfg: ReleaseConfig, dq_max, backend):
    """Eq. 20-21: the closest feasible release velocity to ``v_target``."""
    j_p, j_w = gk.jac_o[:3], gk.jac_o[3:]
    n = j_p.shape[1]
    p1, q1 = qp.least_squares(j_p, v_target)
    p2, q2 = qp.least_squares(j_w, jnp.zeros(3, j_p.dtype), jnp.full(3, cfg.w_angular, j_p.dtype))
    dq_f, ok = _solve_grasped(p1 + p2 + 2 * cfg.damping * jnp.eye(n, dtype=j_p.dtype), q1 + q2,
                              basis, -dq_max, dq_max, cfg, backend)
    return dq_f, j_p @ dq_f, ok


def _landing_error(position, velocity, eta, target):
    """Exact landing error (m) of a release, inf where the flight misses the target's plane."""
    land = projectile.landing(position, velocity, eta, target[2], early_exit=True)
    err = jnp.linalg.norm(land.position - target)
    return jnp.where(land.reached, err, jnp.asarray(jnp.inf, err.dtype))


def _ballistic_landing(position, velocity, height):
    """(2,) drag-free landing point on the plane z = height (NaN if the flight cannot reach it)."""
    g = projectile.GRAVITY
    disc = velocity[2] ** 2 + 2.0 * g * (position[2] - height)
    t = (velocity[2] + jnp.sqrt(jnp.where(disc >= 0, disc, jnp.nan))) / g
    return position[:2] + velocity[:2] * t


def _polish(gk, basis, dq0, target, eta, dq_max, cfg: ReleaseConfig, backend):
    """Gauss-Newton on the exact landing error in joint-velocity space (beyond the paper).

    Each step linearises the landing point ``l(J_p dq)`` by forward-mode autodiff of the
    rollout (G = dl_xy/dv) and solves the top-level QP with the landing residual, divided
    by the flight time (velocity units) and weighted by ``polish_weight``, in place of
    ``|J_p dq - v_r|^2``: same grasp
    equality, joint-velocity bounds and angular-velocity term, plus a proximal term
    ``polish_damping |dq - dq_k|^2``. Returns the best ``(dq, J_p dq, error)`` seen (the error
    is checked at every iterate, so a poor step cannot make the result worse).
    """
    j_p, j_w = gk.jac_o[:3], gk.jac_o[3:]
    p = gk.object_position
    dtype = dq0.dtype
    inf = jnp.asarray(jnp.inf, dtype)

    def land_xy(v):
        land = projectile.landing(p, v, eta, target[2], early_exit=True)
        xy = jnp.where(land.reached, land.position[:2], 0.0)
        return xy, (xy, land.reached, land.time)

    def step(carry, _):
        dq_best, err_best, dq, mu = carry
        g, (xy, reached, t) = jax.jacfwd(land_xy, has_aux=True)(j_p @ dq)
        err = jnp.where(reached, jnp.linalg.norm(xy - target[:2]), inf)
        better = err < err_best
        dq_best = jnp.where(better, dq, dq_best)
        err_best = jnp.where(better, err, err_best)
        scale = 1.0 / jnp.maximum(jnp.where(reached, t, 1.0), 0.05)
        a = scale * (g @ j_p)
        b = scale * (g @ (j_p @ dq) + target[:2] - xy)
        p1, q1 = qp.least_squares(a, b, jnp.full(2, cfg.polish_weight, dtype))
        p2, q2 = qp.least_squares(j_w, jnp.zeros(3, dtype), jnp.full(3, cfg.w_angular, dtype))
        p3, q3 = qp.least_squares(jnp.eye(14, dtype=dtype), dq, jnp.full(14, mu, dtype))
        x, ok = _solve_grasped(p1 + p2 + p3 + 2 * cfg.damping * jnp.eye(14, dtype=dtype),
                               q1 + q2 + q3, basis, -dq_max, dq_max, cfg, backend)
        use = reached & ok & jnp.all(jnp.isfinite(x))
        return (dq_best, err_best, jnp.where(use, x, dq_best), mu), None

    mu0 = jnp.asarray(cfg.polish_damping, dtype)
    (dq_best, err_best, dq_try, _), _ = jax.lax.scan(step, (dq0, inf, dq0, mu0), None,
                                                    length=cfg.polish_iterations)
    err_try = _landing_error(p, j_p @ dq_try, eta, target)
    take = err_try < err_best
    dq_out = jnp.where(take, dq_try, dq_best)
    return dq_out, j_p @ dq_out, jnp.minimum(err_try, err_best)


def _release_kernel(robot, tmap, target, eta, q0, r_des, cfg: ReleaseConfig, backend):
    dtype = q0.dtype
    q_min, q_max = _stacked(robot, "q_min", dtype), _stacked(robot, "q_max", dtype)
    dq_max, ddq_max = _stacked(robot, "dq_max", dtype), _stacked(robot, "ddq_max", dtype)
    dt = jnp.asarray(cfg.dt, dtype)
    eye3 = jnp.eye(3, dtype=dtype)
    inf = jnp.asarray(jnp.inf, dtype)
    # Candidates whose drag-free landing lies this far from the map velocity's are not worth
    # an exact rollout (drag changes the gap by well under a factor of two).
    check_radius = max(cfg.landing_tol, cfg.polish_radius if cfg.polish_iterations else 0.0)

    def model(q):
        return dual_grasp_kinematics(robot, q)

    def landing_error(position, velocity):
        return _landing_error(position, velocity, eta, target)

    def polish(gk, basis, dq0):
        return _polish(gk, basis, dq0, target, eta, dq_max, cfg, backend)

    def candidate(gk, basis, q, v_r):
        """Top level (Eq. 20-21), exact landing check and polish of the iterate at ``q``."""
        dq_f, v_f, qp_ok = _top_level(gk, basis, v_r, cfg, dq_max, backend)
        p = gk.object_position
        gap = jnp.linalg.norm(_ballistic_landing(p, v_f, target[2])
                              - _ballistic_landing(p, v_r, target[2]))
        worth = qp_ok & (gap <= 2.0 * check_radius)  # NaN gap: False
        err = jax.lax.cond(worth, landing_error, lambda *_: inf, p, v_f)
        dq_c, v_c = dq_f, v_f
        if cfg.polish_iterations:
            need = qp_ok & (err <= cfg.polish_radius) & (err > cfg.polish_tol)
            dq_c, v_c, err = jax.lax.cond(need, polish, lambda *_: (dq_f, v_f, err), gk, basis,
                                          dq_f)
        limits = jnp.all(q >= q_min - 1e-6) & jnp.all(q <= q_max + 1e-6)
        limits &= jnp.all(jnp.abs(dq_c) <= dq_max * (1 + 1e-5) + 1e-6)
        grasp = jnp.max(jnp.abs(gk.jac_c @ dq_c)) <= cfg.grasp_tol
        return _Candidate(q, dq_c, p, v_c, err, limits, grasp, qp_ok), v_f

    def bottom_level(gk, gk_dot, basis, q, dq, v_r, j_vr, dq_f, xdot_f):
        """Task accelerations (Eq. 29), the bottom-level QP (Eq. 22-28) and the update (Eq. 19)."""
        j_p, j_w = gk.jac_o[:3], gk.jac_o[3:]
        xdot = j_p @ dq
        j_r = -j_vr  # J_r = dv_r/dx_r (damped inverse below)
        j_r_inv = j_r.T @ jnp.linalg.inv(j_r @ j_r.T + cfg.pinv_damping * eye3)
        xdd_fvr = -cfg.kp * (xdot_f - v_r) - cfg.kd * xdot
        xdd_mvr = -cfg.kd * (xdot + cfg.kp * (j_r_inv @ v_r))
        xdd_p = cfg.gamma * xdd_fvr + (1.0 - cfg.gamma) * xdd_mvr
        xdd_o = (-cfg.kp_orientation * _rotation_error(gk.object_rotation, r_des)
                 - cfg.kd_orientation * (j_w @ dq))
        # Jdot dq of the object and contact Jacobians: the tangent of the kinematics along dq.
        jdot_dq_o, jdot_dq_c = gk_dot.jac_o @ dq, gk_dot.jac_c @ dq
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
        # J_c has rank 6 of 12 rows and Jdot_c dq need not lie in its range: the equality
        # J_c ddq = b_c (Eq. 23 + drift correction) is imposed on its projection onto
        # range(J_c), through the particular solution pinv(J_c) b_c.
        b_c = -jdot_dq_c - gk.jac_c @ dq / dt
        ddq_p = basis.v @ (basis.s_inv * (basis.u.T @ b_c))
        ddq, ok = _solve_grasped(p1 + p2 + 2 * cfg.damping * jnp.eye(14, dtype=dtype), q1 + q2,
                                 basis, lo, hi, cfg, backend, offset=ddq_p)
        q_new = jnp.where(ok, base + dt**2 * ddq, q)
        return q_new, jnp.where(ok, dq + dt * ddq, dq), ok

    def body(c: _Carry) -> _Carry:
        q, dq = c.q, c.dq
        gk, gk_dot = jax.jvp(model, (q,), (dq,))
        v_r, j_vr = tmap.predict_and_jacobian(target - gk.object_position, eta)
        basis = _grasp_basis(gk.jac_c)
        cand, xdot_f = candidate(gk, basis, q, v_r)
        feasible = cand.qp_ok & cand.limits & cand.grasp & (cand.error <= cfg.landing_tol)
        score = (cand.error if cfg.stop_at_first_feasible
                 else jnp.linalg.norm(cand.velocity))
        better = feasible & (score < c.best_score)
        best = jax.tree.map(lambda a, b: jnp.where(better, a, b), cand, c.best)
        cost = (jnp.sum(v_r**2) + jnp.sum((xdot_f - v_r) ** 2)
                + jnp.sum(_rotation_error(gk.object_rotation, r_des) ** 2))
        flat = jnp.abs(cost - c.cost) <= cfg.plateau_tol * jnp.maximum(cost, 1.0)
        plateau = jnp.where(flat, c.plateau + 1, 0)
        done = (plateau >= cfg.plateau_iterations) | ~cand.qp_ok
        found = c.found | feasible
        since = jnp.where(c.found, c.since_found + 1, 0)
        if cfg.stop_at_first_feasible:
            done |= (feasible & (cand.error <= cfg.accurate_tol)) | (found & (since >= cfg.patience))
        q_new, dq_new, ok2 = jax.lax.cond(
            done, lambda *a: (q, dq, jnp.ones((), bool)), bottom_level,
            gk, gk_dot, basis, q, dq, v_r, j_vr, cand.dq, xdot_f)
        return _Carry(q_new, dq_new, c.it + 1, cost, plateau, done | ~ok2,
                      c.qp_failed | ~ok2 | ~cand.qp_ok, found, since,
                      jnp.where(better, score, c.best_score), best, cand)

    def cond(c: _Carry):
        return (~c.done) & (c.it < cfg.max_iterations)

    zeros, no = jnp.zeros(14, dtype), jnp.zeros((), bool)
    blank = _Candidate(q0, zeros, jnp.zeros(3, dtype), jnp.zeros(3, dtype), inf, no, no, no)
    izero = jnp.zeros((), jnp.int32)
    init = _Carry(q0, zeros, izero, inf, izero, no, no, no, izero, inf, blank, blank)
    c = jax.lax.while_loop(cond, body, init)

    # The returned state: the best feasible candidate seen, else the last one.
    out = jax.tree.map(lambda a, b: jnp.where(c.found, a, b), c.best, c.last)
    err = jax.lax.cond(jnp.isinf(out.error), landing_error, lambda *_: out.error,
                       out.position, out.velocity)  # a candidate the gate skipped
    in_domain = tmap.in_domain(target - out.position, eta)
    feasible = out.qp_ok & out.limits & out.grasp & (err <= cfg.landing_tol)
    s = ReleaseStatus
    status = jnp.where(
        feasible, s.FEASIBLE,
        jnp.where(~in_domain, s.OUT_OF_DOMAIN,
                  jnp.where((~out.qp_ok | c.qp_failed) & ~c.found, s.QP_FAILED,
                            jnp.where(~out.limits, s.JOINT_LIMITS,
                                      jnp.where(~out.grasp, s.GRASP_VIOLATED,
                                                jnp.where(c.plateau >= cfg.plateau_iterations,
                                                          s.NO_FEASIBLE_VELOCITY,
                                                          s.NOT_CONVERGED))))))
    return ReleaseState(out.q, out.dq, out.position, out.velocity, feasible, err, c.it,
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


def _solve_loop(robot, tmap, target, eta, q0, r_des, cfg, backend):
    """One jitted single solve per point (one compilation for every batch size)."""
    target, eta = np.asarray(target), np.asarray(eta)
    outs = []
    for i in range(target.shape[0]):
        outs.append(_solve_one(robot, tmap, target[i], eta[i], q0, r_des, cfg, backend))
    return jax.tree.map(lambda *a: jnp.stack(a), *outs)


_PREPARED: collections.OrderedDict = collections.OrderedDict()


def _prepared(robot, tmap, q0, dtype):
    """``(robot, tmap cast to dtype, q0 as a device array)``, cached per object identity.

    A single solve costs a few milliseconds; casting the map's arrays and copying the defaults
    to the device on every call would add about as much again. The cache keeps the objects
    themselves (so ids cannot be reused while an entry lives) and holds 8 entries.
    """
    key = (id(robot), id(tmap), None if q0 is None else id(q0), jnp.dtype(dtype).name)
    hit = _PREPARED.get(key)
    if hit is not None and hit[0] is robot and hit[1] is tmap and hit[2] is q0:
        _PREPARED.move_to_end(key)
        return hit[3]
    q0_arr = default_start(robot) if q0 is None else q0
    check_array("q0", q0_arr, last_dims=(14,))
    out = (jax.tree.map(jnp.asarray, robot), tmap.astype(dtype), jnp.asarray(q0_arr, dtype),
           jnp.eye(3, dtype=dtype))
    if q0 is None or isinstance(q0, jax.Array):  # immutable: safe to cache by identity
        _PREPARED[key] = (robot, tmap, q0, out)
        while len(_PREPARED) > 8:
            _PREPARED.popitem(last=False)
    return out


@functools.lru_cache(maxsize=1)
def _default_robot() -> DualArm:
    return DualArm.default()


def _inputs(robot, tmap, q0, release_orientation, dtype):
    robot = _default_robot() if robot is None else robot
    tmap = throwing_map.ThrowingMap.default() if tmap is None else tmap
    robot, tmap, q0, r_des = _prepared(robot, tmap, q0, dtype)
    if release_orientation is not None:
        check_array("release_orientation", release_orientation, last_dims=(3, 3))
        r_des = jnp.asarray(release_orientation, dtype)
    return robot, tmap, q0, r_des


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
                        chunk_size: int | None = None, method: str | None = None
                        ) -> ReleaseState:
    """``solve_release`` over many landing points and eta (for the tossable workspace).

    Args:
      landing_positions: (N, 3) landing points.
      eta: (N,) or () drag parameters.
      chunk_size: solve in chunks of this many points (memory); None: all at once.
      method: ``"vmap"`` (one vectorised solve: every member runs as many SQP iterations as
        the slowest, and both sides of every branch are computed; the fast choice on a GPU;
        one compilation per chunk shape) or ``"loop"`` (the jitted single solve point after
        point: each stops as soon as it is done and skips untaken branches; the fast choice
        on a CPU, about 1.5x faster than ``"vmap"`` there, and compiled once for every batch
        size). None: ``"loop"`` on a CPU, ``"vmap"`` otherwise.
      Others: as in ``solve_release``; the jax backend is the one that batches on a GPU.

    Returns:
      ``ReleaseState`` with leaves of leading dimension N.

    Raises:
      ValueError: (eagerly) wrong shapes, an unknown backend or method.
    """
    if backend not in ("jax", "clarabel"):
        raise ValueError(f"backend: expected 'jax' or 'clarabel', got {backend!r}")
    if method is None:
        method = "loop" if jax.default_backend() == "cpu" else "vmap"
    if method not in ("vmap", "loop"):
        raise ValueError(f"method: expected 'vmap' or 'loop', got {method!r}")
    check_array("landing_positions", landing_positions, last_dims=(3,), finite=False)
    x = jnp.asarray(landing_positions)
    dtype = jnp.result_type(x, jnp.float32)
    x = x.astype(dtype).reshape(-1, 3)
    e = jnp.broadcast_to(jnp.asarray(eta, dtype), x.shape[:1])
    robot, tmap, q0, r_des = _inputs(robot, throwing_map_, q0, release_orientation, dtype)
    n = x.shape[0]
    chunk = n if chunk_size is None else int(chunk_size)
    solve = _solve_many if method == "vmap" else _solve_loop
    parts = [solve(robot, tmap, x[s:s + chunk], e[s:s + chunk], q0, r_des, config, backend)
             for s in range(0, n, chunk)]
    return jax.tree.map(lambda *a: jnp.concatenate(a), *parts)
