"""Feasible release state of the dual-arm robot: the bi-level kinematic SQP (Algorithm 1).

Problem P2 of Bombile & Billard (Sec. 4.2-4.4): for a landing point ``x_l`` and an object of
drag parameter eta, find a joint state ``(q, dq)`` of the two arms holding the box that respects
joint position and velocity limits and the rigid grasp (Eq. 15-17) and throws with (near)
minimum speed (Eq. 18). Each iteration ``k``, at the state ``(q_k, dq_k)``:

0. closure (beyond the paper): ``q_k`` is projected back onto the grasp manifold, the pads at
   the box's width with the grasp's relative rotation and the box at the requested release
   orientation ``R_O^d`` (``jaxtoss.robot.closure.project_to_grasp``: two Gauss-Newton steps of
   least joint motion). Why a projection and not a feedback term ``J_rel dq = -K e`` in the
   bottom-level QP: the update of Eq. 19 is semi-implicit, ``q_{k+1} - q_k = dt dq_{k+1}``, so
   a position correction through ``dq_{k+1}`` contradicts the velocity-level grasp
   ``J_rel dq_{k+1} = 0`` that the release state needs; the projection corrects ``q`` alone,
   exactly (the error falls quadratically to the rounding floor), for two kinematics
   evaluations per iteration;
1. model: object pose ``x_r(q_k)``, ``R_O(q_k)``, ``J_o`` (6, 14), ``J_c`` (12, 14) (Eq. 3-5), the
   relative Jacobian ``J_rel`` (6, 14) of the pads' pose error (``jaxtoss.robot.closure``;
   same null space as ``J_c`` on the manifold) and ``Jdot dq`` by forward-mode autodiff;
2. the inverse throwing map: ``v_r(x_bar, eta)`` and ``J_vr = dv_r/dx_bar`` at
   ``x_bar = x_l - x_r(q_k)`` (Eq. 9-11);
3. top level (Eq. 20-21): ``dq^f = argmin |J_p dq - v_r|^2 + w_w |J_w dq|^2`` subject to
   ``|dq| <= dq_max``, the grasp ``J_rel dq = 0`` (added here: a release velocity that breaks
   the grasp is not feasible) and the spin bound ``|J_w dq|_i <= max_release_spin / sqrt(3)``
   per world axis (a cube inside the ball ``|w| <= max_release_spin``: the paper plans a
   release without rotation), giving the closest feasible release velocity ``xdot^f = J_p dq^f``;
4. task accelerations (Eq. 29): ``xdd_p = gamma xdd_fvr + (1 - gamma) xdd_mvr`` with
   ``xdd_fvr = -K_p (xdot^f - v_r) - K_d J_p dq`` and
   ``xdd_mvr = -K_d (J_p dq + K_p J_r^-1 v_r)``, ``J_r = dv_r/dx_r = -J_vr`` (a damped inverse);
   orientation by a PD law on the axis-angle error between ``R_O`` and ``R_O^d``;
5. bottom level (Eq. 22-28): ``ddq* = argmin sum_i |J_i ddq - (xdd_i - Jdot_i dq)|^2_w`` subject
   to ``J_rel ddq = -Jdot_rel dq - J_rel dq / dt`` (Eq. 23 with a drift correction), the
   position, velocity and stopping-margin bounds of Eq. 24-27 (the margin
   ``Delta q_j = (dq^f_j)^2 / (2 ddq_max_j)`` is dropped for a joint whose box would be empty);
6. update (Eq. 19): ``q += dt dq + dt^2 ddq*``, ``dq += dt ddq*``.

Stopping (Sec. 4.3): a feasible state whose release ``(x_r(q_k), xdot^f)`` lands within
``landing_tol`` of ``x_l`` under the *exact* free-flight model (``jaxtoss.flight.projectile``,
not only the learned map); or the cost of Eq. 18 on a plateau for ``plateau_iterations``; or
``max_iterations``. Beyond the paper, a candidate landing within ``polish_radius`` is
*polished*: Gauss-Newton steps on the exact landing error in joint-velocity space (the landing
point linearised by forward-mode autodiff of the rollout), each one a top-level QP with the same
grasp equality, velocity bounds and spin bound. The polished release lands within millimetres,
and candidates the paper's rule would reject (the closest feasible velocity to the minimum-speed
one misses by more than the tolerance, but another feasible velocity hits) become feasible, so
the loop also stops earlier. The exact rollout runs only for candidates whose drag-free
landing point lies near that of ``v_r`` (a cheap gate; under ``jit`` without ``vmap`` the
skipped work costs nothing).

Feasibility is decided by ``check_release`` from forward kinematics of the returned ``(q, dq)``
alone, independently of the solver's internals: joint limits, the pads' distance (within
``grasp_distance_tol`` of the box width) and relative rotation (``grasp_rotation_tol``), the box
orientation (``orientation_tol``), its spin (``max_release_spin``), the velocity-level grasp
``|J_c dq|`` (``grasp_tol``) and the exact landing (``landing_tol``); the status names the first
check that failed.

Both QP levels go through ``jaxtoss.planning.qp.solve``: ``backend="clarabel"`` (host callback) or
``"jax"`` (batched interior point; ``solve_release_batch`` vmaps it). The whole solve is one
``lax.while_loop`` compiled once per (backend, config, robot structure).

References:
  M. Bombile, A. Billard, Sec. 4.2-4.4, Eq. 14-29, Algorithm 1.
"""

from __future__ import annotations

import collections
import dataclasses
import enum
import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxtoss._checks import check_array, is_traced
from jaxtoss._precision import highest_precision
from jaxtoss.flight import projectile
from jaxtoss.learning import throwing_map
from jaxtoss.planning import qp
from jaxtoss.robot import DualArm, dual_grasp_kinematics, dual_tool_kinematics
from jaxtoss.robot.closure import (
    PAPER_BOX_SIZE,
    default_start,
    grasp_configuration,
    grasp_error,
    grasp_measures,
    project_to_grasp,
    relative_jacobian,
    rotation_error,
)
from jaxtoss.status import register, status_message

__all__ = [
    "ReleaseCheck",
    "ReleaseConfig",
    "ReleaseState",
    "ReleaseStatus",
    "check_release",
    "status_message",
    "grasp_configuration",
    "default_start",
    "solve_release",
    "solve_release_batch",
]


@register({
    "NO_FEASIBLE_VELOCITY": "no feasible velocity: joint velocity limits keep the achievable "
    "release velocity from landing within tolerance",
    "JOINT_LIMITS": "joint limits violated by the final state",
    "NOT_CONVERGED": "no convergence within the iteration budget",
    "GRASP_VIOLATED": "velocity-level grasp violated: |J_c dq| over grasp_tol, the pads "
    "would not move as one body",
    "QP_FAILED": "a QP of the SQP failed (infeasible or numerical failure)",
    "OUT_OF_DOMAIN": "landing point outside the throwing map's trained domain",
    "ETA_OUT_OF_RANGE": "eta outside the throwing map's trained range",
    "INVALID_INPUT": "non-finite landing point, eta, start state or box size",
    "GRASP_DISTANCE": "grasp open or squeezed: the pads' distance differs from the box width "
    "by more than grasp_distance_tol",
    "GRASP_ROTATION": "grasp twisted: the pads' relative rotation differs from the grasp's by "
    "more than grasp_rotation_tol",
    "ORIENTATION": "the box's orientation is off the requested release orientation by more "
    "than orientation_tol",
    "SPIN": "the box spins faster than max_release_spin at release",
    "BAD_START": "the start configuration q0 does not hold the box (grasp error over "
    "start_tol)",
})
class ReleaseStatus(enum.IntEnum):
    """Why a release-state solve ended (``ReleaseState.status``; codes of ``jaxtoss.status``)."""

    FEASIBLE = 0  # a release state passing every check of ``check_release``
    OK = 0  # alias of FEASIBLE (every status enum has OK = 0)
    NO_FEASIBLE_VELOCITY = 101  # limits keep the achievable velocity from landing on target
    JOINT_LIMITS = 102  # the last state violates joint position or velocity limits
    NOT_CONVERGED = 103  # iteration budget spent while still improving
    GRASP_VIOLATED = 104  # velocity level: |J_c dq| too large
    QP_FAILED = 105  # a QP reported infeasible or a numerical failure
    OUT_OF_DOMAIN = 106  # the relative landing point left the throwing map's trained domain
    ETA_OUT_OF_RANGE = 107  # eta outside the throwing map's trained range
    INVALID_INPUT = 108  # non-finite landing point, eta, start state or box size
    GRASP_DISTANCE = 109  # position level: the pads' distance is not the box width
    GRASP_ROTATION = 110  # position level: the pads' relative rotation is not the grasp's
    ORIENTATION = 111  # the box is not at the requested release orientation
    SPIN = 112  # the box's angular velocity exceeds max_release_spin
    BAD_START = 113  # q0 does not hold the box


@dataclasses.dataclass(frozen=True)
class ReleaseConfig:
    """SQP settings (hashable: static under jit; the one source of the defaults, served to
    Hydra by ``jaxtoss.config``).

    Attributes:
      dt: step length of Eq. 19 (s).
      max_iterations: iteration budget.
      plateau_iterations: consecutive iterations of negligible cost change that stop the solve.
      plateau_tol: relative cost change counted as negligible.
      landing_tol: accepted landing error under the exact free-flight model (m).
      grasp_tol: largest accepted ``|J_c dq|_inf`` (m/s).
      grasp_distance_tol: largest accepted ``| |p_R - p_L| - box width |`` (m).
      grasp_rotation_tol: largest accepted angle between the pads' relative rotation and the
        grasp's (rad; 0.5 degree).
      orientation_tol: largest accepted angle between the box's orientation and the requested
        release orientation (rad; 2 degrees).
      max_release_spin: largest accepted angular speed of the box at release (rad/s; the
        paper's no-rotation assumption). Imposed in every top-level QP as
        ``|w_i| <= max_release_spin / sqrt(3)`` per world axis.
      projection_iterations: Gauss-Newton steps onto the grasp manifold per SQP iteration.
      start_tol: largest grasp error ``|e_grasp(q0)|_inf`` (m, rad) of a start configuration
        that counts as holding the box (it is then projected onto the grasp exactly).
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
      qp: ``jaxtoss.planning.qp.QPSettings`` of both levels. An approximate QP step is enough inside
        the SQP (the next iteration corrects it, and the returned state's limits, grasp and
        landing are verified independently), hence the loose ``reduced_tol_factor``.
    """

    dt: float = 0.15
    max_iterations: int = 60
    plateau_iterations: int = 5
    plateau_tol: float = 1e-2
    landing_tol: float = 0.05
    grasp_tol: float = 1e-3
    grasp_distance_tol: float = 1e-3
    grasp_rotation_tol: float = math.radians(0.5)
    orientation_tol: float = math.radians(2.0)
    max_release_spin: float = 0.1
    projection_iterations: int = 2
    start_tol: float = 0.01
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
    qp: qp.QPSettings = qp.QPSettings(max_iterations=50, reduced_tol_factor=1e4)


class ReleaseCheck(NamedTuple):
    """The checks of a release state, recomputed from ``(q, dq)`` by forward kinematics.

    Attributes:
      limits: () bool: joint positions and velocities within their limits.
      grasp_velocity_error: () ``|J_c dq|_inf`` (m/s; Eq. 4, the velocity-level grasp).
      pad_distance_error: () ``|p_R - p_L| - box width`` (m; positive: pads too far apart).
      pad_rotation_error: () angle of the pads' relative rotation from the grasp's (rad).
      orientation_error: () angle of the box from the requested release orientation (rad).
      spin: () the box's angular speed ``|J_w dq|`` (rad/s).
      landing_error: () distance of the exact landing point from the target (m); inf when the
        flight never comes down to the target's height.
      status: () int32 ``ReleaseStatus``: OK, or the first failed check in the order above
        (landing last: ``NO_FEASIBLE_VELOCITY``).
      feasible: () bool: every check passed.
    """

    limits: jax.Array
    grasp_velocity_error: jax.Array
    pad_distance_error: jax.Array
    pad_rotation_error: jax.Array
    orientation_error: jax.Array
    spin: jax.Array
    landing_error: jax.Array
    status: jax.Array
    feasible: jax.Array


class ReleaseState(NamedTuple):
    """Result of ``solve_release`` (batched leaves from ``solve_release_batch``).

    Attributes:
      q: (14,) release joint positions, left arm first.
      dq: (14,) release joint velocities (the feasible ``dq^f``).
      position: (3,) object release position ``x_r(q)`` (box centre, midpoint of the pads).
      velocity: (3,) object release velocity ``J_o dq`` (linear part).
      rotation: (3, 3) the box's orientation at release.
      angular_velocity: (3,) the box's angular velocity at release (rad/s).
      feasible: () bool: ``check.feasible``.
      landing_error: () distance between the exact landing point and the target (m).
      iterations: () SQP iterations used.
      status: () int32 ``ReleaseStatus``.
      check: the ``ReleaseCheck`` of ``(q, dq)``.
    """

    q: jax.Array
    dq: jax.Array
    position: jax.Array
    velocity: jax.Array
    rotation: jax.Array
    angular_velocity: jax.Array
    feasible: jax.Array
    landing_error: jax.Array
    iterations: jax.Array
    status: jax.Array
    check: ReleaseCheck


# --------------------------------------------------------------------------------------------
# The checks of a release state.


def _stacked(robot: DualArm, name: str, dtype):
    """(14,) a per-arm limit vector, left arm first (traceable)."""
    return jnp.concatenate([jnp.asarray(getattr(a, name), dtype) for a in robot.arms])


def _landing_error(position, velocity, eta, target):
    """Exact landing error (m) of a release, inf where the flight misses the target's plane."""
    land = projectile.landing(position, velocity, eta, target[2], early_exit=True)
    err = jnp.linalg.norm(land.position - target)
    return jnp.where(land.reached, err, jnp.asarray(jnp.inf, err.dtype))


def _limits_hold(robot, q, dq):
    dtype = q.dtype
    q_min, q_max = _stacked(robot, "q_min", dtype), _stacked(robot, "q_max", dtype)
    dq_max = _stacked(robot, "dq_max", dtype)
    return (jnp.all(q >= q_min - 1e-6) & jnp.all(q <= q_max + 1e-6)
            & jnp.all(jnp.abs(dq) <= dq_max * (1 + 1e-5) + 1e-6))


def _checks(gk, q, dq, landing_error, box_width, r_des, robot, cfg: ReleaseConfig):
    """``ReleaseCheck`` from the grasp kinematics ``gk`` at ``q`` and a landing error."""
    m = grasp_measures(gk.tools, box_width, r_des)
    limits = _limits_hold(robot, q, dq)
    grasp_vel = jnp.max(jnp.abs(gk.jac_c @ dq))
    spin = jnp.linalg.norm(gk.jac_o[3:] @ dq)
    s = ReleaseStatus
    fails = (
        (~limits, s.JOINT_LIMITS),
        (~(jnp.abs(m.pad_distance_error) <= cfg.grasp_distance_tol), s.GRASP_DISTANCE),
        (~(m.pad_rotation_error <= cfg.grasp_rotation_tol), s.GRASP_ROTATION),
        (~(grasp_vel <= cfg.grasp_tol), s.GRASP_VIOLATED),
        (~(m.orientation_error <= cfg.orientation_tol), s.ORIENTATION),
        (~(spin <= cfg.max_release_spin * (1 + 1e-4) + 1e-6), s.SPIN),
        (~(landing_error <= cfg.landing_tol), s.NO_FEASIBLE_VELOCITY),
    )
    status = jnp.asarray(s.OK, jnp.int32)
    for failed, code in reversed(fails):  # the first failure in the order above wins
        status = jnp.where(failed, jnp.int32(code), status)
    return ReleaseCheck(limits, grasp_vel, m.pad_distance_error, m.pad_rotation_error,
                        m.orientation_error, spin, landing_error, status, status == s.OK)


@highest_precision
def _check_kernel(robot, q, dq, target, eta, box_width, r_des, cfg):
    gk = dual_grasp_kinematics(robot, q)
    err = _landing_error(gk.object_position, gk.jac_o[:3] @ dq, eta, target)
    return _checks(gk, q, dq, err, box_width, r_des, robot, cfg)


_check_jit = jax.jit(_check_kernel, static_argnames=("cfg",))


def check_release(q, dq, landing_position, eta, *, robot: DualArm | None = None,
                  box_size=PAPER_BOX_SIZE, release_orientation=None,
                  config: ReleaseConfig = ReleaseConfig()) -> ReleaseCheck:
    """Check a release state ``(q, dq)`` from forward kinematics alone (no solver state).

    Single instance (jitted); batch with ``jax.vmap`` over ``release._check_kernel``.

    Args:
      q: (14,) joint positions, left arm first.
      dq: (14,) joint velocities.
      landing_position: (3,) the target the release must land on (m).
      eta: () drag parameter of the object (1/m).
      robot: the dual arm; ``DualArm.default()`` when None.
      box_size: (3,) box edges (m); the pads hold the y faces, so the width is ``box_size[1]``.
      release_orientation: (3, 3) requested box orientation; identity (level) when None.
      config: the tolerances (``ReleaseConfig``).

    Returns:
      ``ReleaseCheck``.
    """
    check_array("q", q, last_dims=(14,))
    check_array("dq", dq, last_dims=(14,))
    check_array("landing_position", landing_position, last_dims=(3,))
    dtype = jnp.result_type(jnp.asarray(q), jnp.float32)
    robot = _default_robot() if robot is None else robot
    r_des = (jnp.eye(3, dtype=dtype) if release_orientation is None
             else jnp.asarray(release_orientation, dtype))
    width = jnp.asarray(_box_size(box_size)[1], dtype)
    return _check_jit(robot, jnp.asarray(q, dtype), jnp.asarray(dq, dtype),
                      jnp.asarray(landing_position, dtype), jnp.asarray(eta, dtype), width,
                      r_des, config)


# --------------------------------------------------------------------------------------------
# One SQP solve.


class _Candidate(NamedTuple):
    """The release candidate of one SQP iterate: the box at ``q`` released with ``dq``."""

    q: jax.Array  # (14,)
    dq: jax.Array  # (14,)
    position: jax.Array  # (3,) x_r(q)
    velocity: jax.Array  # (3,) J_p dq
    check: ReleaseCheck  # landing_error inf: not reached or not checked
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


# The grasp fixes the pads' relative twist: J_rel (6 x 14) has rank 6.
_GRASP_RANK = 6


class _GraspBasis(NamedTuple):
    """One SVD of ``J_rel`` per SQP iteration, shared by every QP of that iteration."""

    null: jax.Array  # (14, 8) orthonormal basis of null(J_rel): the motions that keep the grasp
    u: jax.Array  # (6, 6) left singular vectors of the range
    s_inv: jax.Array  # (6,) inverted singular values (0 below rtol * s_max)
    v: jax.Array  # (14, 6) right singular vectors of the row space


def _grasp_basis(jac, rtol=1e-4) -> _GraspBasis:
    u, s, vt = jnp.linalg.svd(jac, full_matrices=True)
    r = _GRASP_RANK
    keep = s[:r] > rtol * s[0]
    s_inv = jnp.where(keep, 1.0 / jnp.where(keep, s[:r], 1.0), 0.0)
    return _GraspBasis(vt[r:].T, u[:, :r], s_inv, vt[:r].T)


def _solve_grasped(P, q, basis: _GraspBasis, lower, upper, cfg: ReleaseConfig, backend,
                   offset=None, rows=None, rows_bound=None):
    """``min 1/2 x'Px + q'x`` s.t. ``J x = J offset``, ``lower <= x <= upper`` and
    ``|rows x| <= rows_bound``.

    The grasp equality is eliminated with the iteration's null-space basis,
    ``x = offset + N z``, so every QP of an iteration shares one SVD and the solver sees 8
    unknowns with 14 two-sided rows ``lower - offset <= N z <= upper - offset`` (plus the
    optional general rows): an equivalent problem, same optimum, no equality rows. Returns
    ``(x (14,), converged ())``, ``x`` zero where the QP failed.
    """
    n_ = basis.null
    off = jnp.zeros(n_.shape[0], n_.dtype) if offset is None else offset
    a, lo, hi = n_, lower - off, upper - off
    if rows is not None:
        a = jnp.concatenate([a, rows @ n_])
        lo = jnp.concatenate([lo, -rows_bound - rows @ off])
        hi = jnp.concatenate([hi, rows_bound - rows @ off])
    prob = qp.make_qp(n_.T @ P @ n_, n_.T @ (P @ off + q), A_ineq=a, l_ineq=lo, u_ineq=hi)
    sol = qp.solve(prob, backend=backend, settings=cfg.qp)
    return jnp.where(sol.converged, off + n_ @ sol.x, 0.0), sol.converged


def _spin_bound(cfg: ReleaseConfig, dtype):
    """(3,) per-axis bound of the box's angular velocity (a cube inside the spin ball)."""
    return jnp.full(3, cfg.max_release_spin / math.sqrt(3.0), dtype)


def _top_level(gk, basis, v_target, cfg: ReleaseConfig, dq_max, backend):
    """Eq. 20-21: the closest feasible release velocity to ``v_target``."""
    j_p, j_w = gk.jac_o[:3], gk.jac_o[3:]
    n = j_p.shape[1]
    p1, q1 = qp.least_squares(j_p, v_target)
    p2, q2 = qp.least_squares(j_w, jnp.zeros(3, j_p.dtype), jnp.full(3, cfg.w_angular, j_p.dtype))
    dq_f, ok = _solve_grasped(p1 + p2 + 2 * cfg.damping * jnp.eye(n, dtype=j_p.dtype), q1 + q2,
                              basis, -dq_max, dq_max, cfg, backend, rows=j_w,
                              rows_bound=_spin_bound(cfg, j_p.dtype))
    return dq_f, j_p @ dq_f, ok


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
    ``|J_p dq - v_r|^2``: same grasp equality, joint-velocity bounds, spin bound and
    angular-velocity term, plus a proximal term ``polish_damping |dq - dq_k|^2``. Returns the
    best ``(dq, J_p dq, error)`` seen (the error is checked at every iterate, so a poor step
    cannot make the result worse).
    """
    j_p, j_w = gk.jac_o[:3], gk.jac_o[3:]
    p = gk.object_position
    dtype = dq0.dtype
    inf = jnp.asarray(jnp.inf, dtype)
    spin = _spin_bound(cfg, dtype)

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
                               q1 + q2 + q3, basis, -dq_max, dq_max, cfg, backend, rows=j_w,
                               rows_bound=spin)
        use = reached & ok & jnp.all(jnp.isfinite(x))
        return (dq_best, err_best, jnp.where(use, x, dq_best), mu), None

    mu0 = jnp.asarray(cfg.polish_damping, dtype)
    (dq_best, err_best, dq_try, _), _ = jax.lax.scan(step, (dq0, inf, dq0, mu0), None,
                                                    length=cfg.polish_iterations)
    err_try = _landing_error(p, j_p @ dq_try, eta, target)
    take = err_try < err_best
    dq_out = jnp.where(take, dq_try, dq_best)
    return dq_out, j_p @ dq_out, jnp.minimum(err_try, err_best)


class _Model(NamedTuple):
    gk: object  # GraspKinematics
    jac_rel: jax.Array  # (6, 14)


@highest_precision
def _release_kernel(robot, tmap, target, eta, q0, r_des, box_width, cfg: ReleaseConfig,
                    backend):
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
        gk = dual_grasp_kinematics(robot, q)
        return _Model(gk, relative_jacobian(gk.tools, box_width))

    def project(q):
        return project_to_grasp(robot, q, box_width, r_des,
                                iterations=cfg.projection_iterations, q_min=q_min, q_max=q_max)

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
        check = _checks(gk, q, dq_c, err, box_width, r_des, robot, cfg)
        return _Candidate(q, dq_c, p, v_c, check, qp_ok), v_f

    def bottom_level(m: _Model, m_dot: _Model, basis, q, dq, v_r, j_vr, dq_f, xdot_f):
        """Task accelerations (Eq. 29), the bottom-level QP (Eq. 22-28) and the update (Eq. 19)."""
        gk, gk_dot = m.gk, m_dot.gk
        j_p, j_w = gk.jac_o[:3], gk.jac_o[3:]
        xdot = j_p @ dq
        j_r = -j_vr  # J_r = dv_r/dx_r (damped inverse below)
        j_r_inv = j_r.T @ jnp.linalg.inv(j_r @ j_r.T + cfg.pinv_damping * eye3)
        xdd_fvr = -cfg.kp * (xdot_f - v_r) - cfg.kd * xdot
        xdd_mvr = -cfg.kd * (xdot + cfg.kp * (j_r_inv @ v_r))
        xdd_p = cfg.gamma * xdd_fvr + (1.0 - cfg.gamma) * xdd_mvr
        xdd_o = (-cfg.kp_orientation * rotation_error(gk.object_rotation, r_des)
                 - cfg.kd_orientation * (j_w @ dq))
        # Jdot dq of the object and relative Jacobians: the tangent of the kinematics along dq.
        jdot_dq_o, jdot_dq_rel = gk_dot.jac_o @ dq, m_dot.jac_rel @ dq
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
        # The grasp at the acceleration level (Eq. 23 with J_rel, plus a correction of the
        # velocity drift), imposed through the particular solution pinv(J_rel) b.
        b_c = -jdot_dq_rel - m.jac_rel @ dq / dt
        ddq_p = basis.v @ (basis.s_inv * (basis.u.T @ b_c))
        ddq, ok = _solve_grasped(p1 + p2 + 2 * cfg.damping * jnp.eye(14, dtype=dtype), q1 + q2,
                                 basis, lo, hi, cfg, backend, offset=ddq_p)
        q_new = jnp.where(ok, base + dt**2 * ddq, q)
        return q_new, jnp.where(ok, dq + dt * ddq, dq), ok

    def body(c: _Carry) -> _Carry:
        q = project(c.q)  # step 0: back onto the grasp manifold
        dq = c.dq
        m, m_dot = jax.jvp(model, (q,), (dq,))
        gk = m.gk
        v_r, j_vr = tmap.predict_and_jacobian(target - gk.object_position, eta)
        basis = _grasp_basis(m.jac_rel)
        cand, xdot_f = candidate(gk, basis, q, v_r)
        feasible = cand.qp_ok & cand.check.feasible
        score = (cand.check.landing_error if cfg.stop_at_first_feasible
                 else jnp.linalg.norm(cand.velocity))
        better = feasible & (score < c.best_score)
        best = jax.tree.map(lambda a, b: jnp.where(better, a, b), cand, c.best)
        cost = (jnp.sum(v_r**2) + jnp.sum((xdot_f - v_r) ** 2)
                + jnp.sum(rotation_error(gk.object_rotation, r_des) ** 2))
        flat = jnp.abs(cost - c.cost) <= cfg.plateau_tol * jnp.maximum(cost, 1.0)
        plateau = jnp.where(flat, c.plateau + 1, 0)
        done = (plateau >= cfg.plateau_iterations) | ~cand.qp_ok
        found = c.found | feasible
        since = jnp.where(c.found, c.since_found + 1, 0)
        if cfg.stop_at_first_feasible:
            done |= ((feasible & (cand.check.landing_error <= cfg.accurate_tol))
                     | (found & (since >= cfg.patience)))
        q_new, dq_new, ok2 = jax.lax.cond(
            done, lambda *a: (q, dq, jnp.ones((), bool)), bottom_level,
            m, m_dot, basis, q, dq, v_r, j_vr, cand.dq, xdot_f)
        return _Carry(q_new, dq_new, c.it + 1, cost, plateau, done | ~ok2,
                      c.qp_failed | ~ok2 | ~cand.qp_ok, found, since,
                      jnp.where(better, score, c.best_score), best, cand)

    def cond(c: _Carry):
        return (~c.done) & (c.it < cfg.max_iterations)

    zeros, no = jnp.zeros(14, dtype), jnp.zeros((), bool)
    zero = jnp.zeros((), dtype)
    blank_check = ReleaseCheck(no, zero, zero, zero, zero, zero, inf,
                               jnp.asarray(ReleaseStatus.NOT_CONVERGED, jnp.int32), no)
    blank = _Candidate(q0, zeros, jnp.zeros(3, dtype), jnp.zeros(3, dtype), blank_check, no)
    izero = jnp.zeros((), jnp.int32)
    init = _Carry(q0, zeros, izero, inf, izero, no, no, no, izero, inf, blank, blank)
    c = jax.lax.while_loop(cond, body, init)

    # The returned state: the best feasible candidate seen, else the last one; its checks
    # recomputed from (q, dq) by forward kinematics alone.
    out = jax.tree.map(lambda a, b: jnp.where(c.found, a, b), c.best, c.last)
    gk = dual_grasp_kinematics(robot, out.q)
    err = jax.lax.cond(jnp.isinf(out.check.landing_error),
                       lambda: _landing_error(gk.object_position, gk.jac_o[:3] @ out.dq, eta,
                                              target),
                       lambda: out.check.landing_error)  # a candidate the gate skipped
    check = _checks(gk, out.q, out.dq, err, box_width, r_des, robot, cfg)
    in_domain = tmap.in_domain(target - gk.object_position, eta)
    s = ReleaseStatus
    status = jnp.where(
        check.feasible, s.OK,
        jnp.where(~in_domain, s.OUT_OF_DOMAIN,
                  jnp.where((~out.qp_ok | c.qp_failed) & ~c.found, s.QP_FAILED,
                            jnp.where(check.status != s.NO_FEASIBLE_VELOCITY, check.status,
                                      jnp.where(c.plateau >= cfg.plateau_iterations,
                                                s.NO_FEASIBLE_VELOCITY, s.NOT_CONVERGED)))))
    return ReleaseState(out.q, out.dq, gk.object_position, gk.jac_o[:3] @ out.dq,
                        gk.object_rotation, gk.jac_o[3:] @ out.dq, check.feasible,
                        check.landing_error, c.it, status.astype(jnp.int32), check)


@highest_precision
def _guarded_kernel(robot, tmap, target, eta, q0, r_des, box_width, cfg, backend):
    """The kernel behind input checks that must hold inside jit (statuses, no exceptions)."""
    valid = (jnp.all(jnp.isfinite(target)) & jnp.isfinite(eta) & jnp.all(jnp.isfinite(q0))
             & jnp.isfinite(box_width) & (box_width > 0) & jnp.all(jnp.isfinite(r_des)))
    lo, hi = tmap.eta_range
    eta_ok = (eta >= lo - 1e-9) & (eta <= hi + 1e-9)
    safe_width = jnp.where(valid, box_width, jnp.asarray(PAPER_BOX_SIZE[1], box_width.dtype))
    safe_q0 = jnp.where(valid, q0, jnp.zeros_like(q0))
    tools = dual_tool_kinematics(robot, safe_q0)
    start_ok = jnp.max(jnp.abs(grasp_error(tools.rotation, tools.position, safe_width))) <= (
        cfg.start_tol)
    run = valid & eta_ok & start_ok
    safe_target = jnp.where(run, target, jnp.array([1.0, 0.0, 0.25], target.dtype))
    safe_eta = jnp.where(run, eta, jnp.asarray(lo, eta.dtype))
    safe_r = jnp.where(valid, r_des, jnp.eye(3, dtype=r_des.dtype))
    kernel = functools.partial(_release_kernel, cfg=cfg, backend=backend)

    def skipped(*a):  # nothing to solve: the start state, no iterations, landing inf
        shape = jax.eval_shape(kernel, *a)
        blank = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shape)
        inf = jnp.asarray(jnp.inf, safe_q0.dtype)
        return blank._replace(q=safe_q0, rotation=jnp.eye(3, dtype=safe_q0.dtype),
                              landing_error=inf,
                              check=blank.check._replace(landing_error=inf))

    out = jax.lax.cond(run, kernel, skipped, robot, tmap, safe_target, safe_eta, safe_q0,
                       safe_r, safe_width)
    status = jnp.where(~valid, ReleaseStatus.INVALID_INPUT,
                       jnp.where(~eta_ok, ReleaseStatus.ETA_OUT_OF_RANGE,
                                 jnp.where(~start_ok, ReleaseStatus.BAD_START, out.status)))
    inf = jnp.asarray(jnp.inf, out.landing_error.dtype)
    status = status.astype(jnp.int32)
    return out._replace(feasible=out.feasible & run, status=status,
                        landing_error=jnp.where(run, out.landing_error, inf),
                        check=out.check._replace(
                            feasible=out.check.feasible & run,
                            landing_error=jnp.where(run, out.check.landing_error, inf),
                            status=jnp.where(run, out.check.status, status)))


@functools.partial(jax.jit, static_argnames=("cfg", "backend"))
def _solve_one(robot, tmap, target, eta, q0, r_des, box_width, cfg, backend):
    return _guarded_kernel(robot, tmap, target, eta, q0, r_des, box_width, cfg, backend)


@functools.partial(jax.jit, static_argnames=("cfg", "backend"))
def _solve_many(robot, tmap, target, eta, q0, r_des, box_width, cfg, backend):
    fn = functools.partial(_guarded_kernel, robot, tmap, cfg=cfg, backend=backend)
    return jax.vmap(lambda t, e: fn(t, e, q0, r_des, box_width))(target, eta)


def _solve_loop(robot, tmap, target, eta, q0, r_des, box_width, cfg, backend):
    """One jitted single solve per point (one compilation for every batch size)."""
    target, eta = np.asarray(target), np.asarray(eta)
    outs = []
    for i in range(target.shape[0]):
        outs.append(_solve_one(robot, tmap, target[i], eta[i], q0, r_des, box_width, cfg,
                               backend))
    return jax.tree.map(lambda *a: jnp.stack(a), *outs)


_PREPARED: collections.OrderedDict = collections.OrderedDict()


def _box_size(box_size) -> tuple[float, float, float]:
    """(3,) box edges as floats; a scalar means a cube."""
    arr = np.asarray(box_size, float)
    if arr.shape == ():
        arr = np.full(3, float(arr))
    if arr.shape != (3,) or not np.all(np.isfinite(arr)) or not np.all(arr > 0):
        raise ValueError(f"box_size: expected 3 positive finite edges (m), got {box_size!r}")
    return tuple(float(s) for s in arr)


def _prepared(robot, tmap, q0, box_size, dtype):
    """``(robot, tmap cast to dtype, q0 as a device array, identity, box width)``, cached per
    object identity.

    A single solve costs a few milliseconds; casting the map's arrays and copying the defaults
    to the device on every call would add about as much again. The cache keeps the objects
    themselves (so ids cannot be reused while an entry lives) and holds 8 entries.
    """
    size = _box_size(box_size)
    key = (id(robot), id(tmap), None if q0 is None else id(q0), size, jnp.dtype(dtype).name)
    hit = _PREPARED.get(key)
    if hit is not None and hit[0] is robot and hit[1] is tmap and hit[2] is q0:
        _PREPARED.move_to_end(key)
        return hit[3]
    q0_arr = default_start(robot, size) if q0 is None else q0
    check_array("q0", q0_arr, last_dims=(14,))
    out = (jax.tree.map(jnp.asarray, robot), tmap.astype(dtype), jnp.asarray(q0_arr, dtype),
           jnp.eye(3, dtype=dtype), jnp.asarray(size[1], dtype))
    if (q0 is None or isinstance(q0, jax.Array)) and not is_traced(q0):  # immutable: safe
        # to cache by identity (a tracer is not: it dies with its trace)
        _PREPARED[key] = (robot, tmap, q0, out)
        while len(_PREPARED) > 8:
            _PREPARED.popitem(last=False)
    return out


@functools.lru_cache(maxsize=1)
def _default_robot() -> DualArm:
    return DualArm.default()


def _inputs(robot, tmap, q0, release_orientation, box_size, dtype):
    robot = _default_robot() if robot is None else robot
    tmap = throwing_map.ThrowingMap.default() if tmap is None else tmap
    robot, tmap, q0, r_des, width = _prepared(robot, tmap, q0, box_size, dtype)
    if release_orientation is not None:
        check_array("release_orientation", release_orientation, last_dims=(3, 3))
        r_des = jnp.asarray(release_orientation, dtype)
    return robot, tmap, q0, r_des, width


def solve_release(landing_position, eta, *, robot: DualArm | None = None, q0=None,
                  release_orientation=None, box_size=PAPER_BOX_SIZE, backend: str = "jax",
                  config: ReleaseConfig = ReleaseConfig(), throwing_map_=None) -> ReleaseState:
    """Feasible release state for one landing point (Algorithm 1), jitted.

    Args:
      landing_position: (3,) desired landing point ``x_l`` of the box's centre (world, m).
      eta: () drag parameter of the object (1/m), within the throwing map's ``eta_range``.
      robot: the dual arm; ``DualArm.default()`` when None.
      q0: (14,) start configuration holding the box; ``default_start(robot, box_size)`` when
        None. A start whose grasp error exceeds ``config.start_tol`` gives ``BAD_START``.
      release_orientation: (3, 3) desired box orientation ``R_O^d``; identity (level) when None.
      box_size: (3,) box edges (m); the pads hold the y faces (width ``box_size[1]``).
      backend: QP backend, ``"jax"`` (the default everywhere) or ``"clarabel"`` (a host
        callback per QP: the reference, several times slower).
      config: ``ReleaseConfig`` (static: one compilation per config and backend).
      throwing_map_: a ``ThrowingMap``; the shipped one when None.

    Returns:
      ``ReleaseState``. Unreachable points, eta out of range, a start that does not hold the
      box and non-finite input give ``feasible`` False and a ``status`` (``ReleaseStatus``)
      saying why; no exception is raised from inside jit.

    Raises:
      ValueError: (eagerly) wrong shapes or an unknown backend.
    """
    if backend not in ("jax", "clarabel"):
        raise ValueError(f"backend: expected 'jax' or 'clarabel', got {backend!r}")
    check_array("landing_position", landing_position, last_dims=(3,), finite=False)
    dtype = jnp.result_type(jnp.asarray(landing_position), jnp.float32)
    robot, tmap, q0, r_des, width = _inputs(robot, throwing_map_, q0, release_orientation,
                                            box_size, dtype)
    return _solve_one(robot, tmap, jnp.asarray(landing_position, dtype), jnp.asarray(eta, dtype),
                      q0, r_des, width, config, backend)


def solve_release_batch(landing_positions, eta, *, robot: DualArm | None = None, q0=None,
                        release_orientation=None, box_size=PAPER_BOX_SIZE, backend: str = "jax",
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
        on a CPU, and compiled once for every batch size). None: ``"loop"`` on a CPU,
        ``"vmap"`` otherwise.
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
    robot, tmap, q0, r_des, width = _inputs(robot, throwing_map_, q0, release_orientation,
                                            box_size, dtype)
    n = x.shape[0]
    chunk = n if chunk_size is None else int(chunk_size)
    solve = _solve_many if method == "vmap" else _solve_loop
    parts = [solve(robot, tmap, x[s:s + chunk], e[s:s + chunk], q0, r_des, width, config,
                   backend) for s in range(0, n, chunk)]
    return jax.tree.map(lambda *a: jnp.concatenate(a), *parts)
