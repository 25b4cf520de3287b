"""The bi-level kinematic SQP of one feasible release state (Algorithm 1).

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

Also beyond the paper, ``max_grasp_axis_speed`` (off by default) bounds the box's velocity
along its grasp axis (its y axis, between the pads) by one more two-sided row of the top-level
and polish QPs, next to the spin rows, and a check (``INTO_PAD``): flat hands can let the box
go only in directions the leading pad clears (the contact grasp of ``jaxtoss.sim``).

Feasibility is decided by ``check_release`` (``jaxtoss.planning.release_checks``) from
forward kinematics of the returned ``(q, dq)`` alone, independently of the solver's internals;
the status names the first check that failed.

Both QP levels go through ``jaxtoss.planning.qp.solve``: ``backend="clarabel"`` (host callback) or
``"jax"`` (batched interior point; ``solve_release_batch`` vmaps it). The whole solve is one
``lax.while_loop`` compiled once per (backend, config, robot structure).

Modules: ``release_config`` (``ReleaseConfig``, ``ReleaseStatus``), ``release_checks``
(``check_release``, ``ReleaseCheck``), ``release_qp`` (the grasp-keeping QPs: top level and
polish), this one (the SQP loop of one solve, as parts, and its input guard),
``release_queue`` (many solves through a fixed set of slots, refilled as members finish) and
``release`` (the eager fronts ``solve_release`` and ``solve_release_batch``, which re-export
the public names).

References:
  M. Bombile, A. Billard, Sec. 4.2-4.4, Eq. 14-29, Algorithm 1.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxtoss._precision import highest_precision
from jaxtoss.flight import projectile
from jaxtoss.planning import qp
from jaxtoss.planning.release_checks import (
    ReleaseCheck,
    _checks,
    _landing_error,
    _stacked,
)
from jaxtoss.planning.release_config import ReleaseConfig, ReleaseStatus
from jaxtoss.planning.release_qp import _grasp_basis, _polish, _solve_grasped, _top_level
from jaxtoss.robot import dual_grasp_kinematics, dual_tool_kinematics
from jaxtoss.robot.closure import (
    PAPER_BOX_SIZE,
    grasp_error,
    project_to_grasp,
    relative_jacobian,
    rotation_error,
)

__all__ = ["Guard", "ReleaseState", "SQPParts", "guard", "guarded_kernel", "guarded_state",
           "release_kernel", "skipped_state", "sqp_parts"]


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


def _ballistic_landing(position, velocity, height):
    """(2,) drag-free landing point on the plane z = height (NaN if the flight cannot reach it)."""
    g = projectile.GRAVITY
    disc = velocity[2] ** 2 + 2.0 * g * (position[2] - height)
    t = (velocity[2] + jnp.sqrt(jnp.where(disc >= 0, disc, jnp.nan))) / g
    return position[:2] + velocity[:2] * t


class SQPParts(NamedTuple):
    """One solve's loop (``sqp_parts``): ``init(q0) -> carry``, ``cond(carry) -> bool``,
    ``body(carry) -> carry``, ``finish(carry) -> ReleaseState``."""

    init: object
    cond: object
    body: object
    finish: object


class _Model(NamedTuple):
    gk: object  # GraspKinematics
    jac_rel: jax.Array  # (6, 14)


def sqp_parts(robot, tmap, target, eta, r_des, box_width, cfg: ReleaseConfig, backend):
    """The SQP of one solve as ``SQPParts``: ``init(q0)``, ``cond(carry)``, ``body(carry)``,
    ``finish(carry)`` (a ``lax.while_loop`` of ``cond`` and ``body`` from ``init``, then
    ``finish``, is ``release_kernel``; ``release_queue`` drives the same parts per slot)."""
    dtype = jnp.result_type(target)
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

    def init(q0) -> _Carry:
        zeros, no = jnp.zeros(14, dtype), jnp.zeros((), bool)
        zero = jnp.zeros((), dtype)
        blank_check = ReleaseCheck(no, zero, zero, zero, zero, zero, inf,
                                   jnp.asarray(ReleaseStatus.NOT_CONVERGED, jnp.int32), no)
        blank = _Candidate(q0, zeros, jnp.zeros(3, dtype), jnp.zeros(3, dtype), blank_check,
                           no)
        izero = jnp.zeros((), jnp.int32)
        return _Carry(q0, zeros, izero, inf, izero, no, no, no, izero, inf, blank, blank)

    return SQPParts(init, cond, body, functools.partial(_finish, robot, tmap, target, eta,
                                                        r_des, box_width, cfg))


def _finish(robot, tmap, target, eta, r_des, box_width, cfg, c: _Carry) -> ReleaseState:
    """The returned state: the best feasible candidate seen, else the last one; its checks
    recomputed from (q, dq) by forward kinematics alone."""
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
def release_kernel(robot, tmap, target, eta, q0, r_des, box_width, cfg: ReleaseConfig,
                   backend) -> ReleaseState:
    """One solve of Algorithm 1 from ``q0`` (no input checks: ``guarded_kernel`` has them)."""
    parts = sqp_parts(robot, tmap, target, eta, r_des, box_width, cfg, backend)
    return parts.finish(jax.lax.while_loop(parts.cond, parts.body, parts.init(q0)))


class Guard(NamedTuple):
    """The input checks of one solve that must hold inside jit, and safe inputs to run on.

    Attributes:
      run: () bool, every check passed (solve); valid: inputs finite and a positive width;
      eta_ok: eta within the map's range; start_ok: ``q0`` holds the box (``start_tol``);
      target, eta, q0, r_des, box_width: the inputs, replaced by harmless values where a check
        failed (no NaN enters the solve).
    """

    run: jax.Array
    valid: jax.Array
    eta_ok: jax.Array
    start_ok: jax.Array
    target: jax.Array
    eta: jax.Array
    q0: jax.Array
    r_des: jax.Array
    box_width: jax.Array


def guard(robot, tmap, target, eta, q0, r_des, box_width, cfg) -> Guard:
    """``Guard`` of one solve's inputs."""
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
    return Guard(run, valid, eta_ok, start_ok, safe_target, safe_eta, safe_q0, safe_r,
                 safe_width)


def skipped_state(like: ReleaseState, q0) -> ReleaseState:
    """Nothing solved: the start state, no iterations, landing error inf (``like``'s shapes)."""
    blank = jax.tree.map(jnp.zeros_like, like)
    inf = jnp.asarray(jnp.inf, q0.dtype)
    return blank._replace(q=q0, rotation=jnp.eye(3, dtype=q0.dtype), landing_error=inf,
                          check=blank.check._replace(landing_error=inf))


def guarded_state(g: Guard, out: ReleaseState) -> ReleaseState:
    """``out`` with the statuses of failed input checks (``INVALID_INPUT``,
    ``ETA_OUT_OF_RANGE``, ``BAD_START``) and nothing feasible where the solve did not run."""
    status = jnp.where(~g.valid, ReleaseStatus.INVALID_INPUT,
                       jnp.where(~g.eta_ok, ReleaseStatus.ETA_OUT_OF_RANGE,
                                 jnp.where(~g.start_ok, ReleaseStatus.BAD_START, out.status)))
    inf = jnp.asarray(jnp.inf, out.landing_error.dtype)
    status = status.astype(jnp.int32)
    run = g.run
    return out._replace(feasible=out.feasible & run, status=status,
                        landing_error=jnp.where(run, out.landing_error, inf),
                        check=out.check._replace(
                            feasible=out.check.feasible & run,
                            landing_error=jnp.where(run, out.check.landing_error, inf),
                            status=jnp.where(run, out.check.status, status)))


@highest_precision
def guarded_kernel(robot, tmap, target, eta, q0, r_des, box_width, cfg, backend):
    """``release_kernel`` behind the input checks (statuses, no exceptions)."""
    g = guard(robot, tmap, target, eta, q0, r_des, box_width, cfg)
    kernel = functools.partial(release_kernel, cfg=cfg, backend=backend)

    def skipped(*a):
        return skipped_state(jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype),
                                          jax.eval_shape(kernel, *a)), g.q0)

    out = jax.lax.cond(g.run, kernel, skipped, robot, tmap, g.target, g.eta, g.q0, g.r_des,
                       g.box_width)
    return guarded_state(g, out)
