"""Differential inverse kinematics of the dual arm: desired pad twists -> joint velocities.

One QP per control tick (200 Hz), solved with ``jaxtoss.planning.qp``:

    min_dq   |J_e dq - t_des|^2 + w_null |dq - dq_null|^2 + eps |dq|^2
    s.t.     lo <= dq <= hi,
             J_rel dq = -k_grasp e_grasp                              (while the box is held)

* ``t_des`` (12,): the pads' desired twists [v_L; w_L; v_R; w_R] from the task-space DS
  (``jaxtoss.motion.ds``), weighted per pad;
* ``dq_null = dq_ref + k_null (q_ref - q)``: the redundancy is steered towards a reference
  joint state (the planned release configuration, a stroke sample, the standby pose), so the
  arms arrive in the configuration where the planned release velocity is feasible;
* the bounds combine the joint velocity limits, the position limits reached within one tick
  (``(q_max - q) / dt``) and the acceleration limits (``dq_prev +- ddq_max dt``); where they
  contradict (a joint already beyond its limit) the position bound wins, so the command
  always moves a joint back inside;
* the grasp (Eq. 15, 23 at the velocity level) uses the relative Jacobian of
  ``jaxtoss.robot.closure`` with a proportional correction of the pads' pose error: exact
  rigid motion of the pads plus a first-order pull back onto the grasp manifold (the
  explicit 200 Hz integration leaves an O(dt^2) drift per tick, which the feedback removes).
  The equality is eliminated on the null space of ``J_rel`` (one SVD), as in the release SQP.

The QP has 14 unknowns when free and 8 when grasped. Most ticks no bound is active: the
unconstrained minimiser (one Cholesky solve) is then the QP's exact solution and the interior
point runs only on the ticks where it leaves the bounds. ``ik_step`` returns the joint velocity
and whether the QP converged (a failed QP gives the previous command within this tick's
bounds: the robot slows down within its acceleration limits rather than stopping dead).

References:
  M. Bombile, A. Billard, Eq. 1-5 (the dual-arm kinematics and the grasp), Sec. 6.1.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.linalg import cho_factor, cho_solve

from jaxtoss._precision import highest_precision
from jaxtoss.planning import qp
from jaxtoss.robot import DualArm, ToolKinematics
from jaxtoss.robot.closure import grasp_error, relative_jacobian

__all__ = ["IKConfig", "IKResult", "ik_step", "joint_bounds"]

# The grasp fixes 6 of the 14 joint-velocity directions (J_rel has rank 6).
_GRASP_RANK = 6


@dataclasses.dataclass(frozen=True)
class IKConfig:
    """Settings of the differential IK (hashable: static under jit).

    Attributes:
      dt: control period (s; the authors' 200 Hz).
      w_null: weight of the joint-space steering against the task twist.
      null_gain: gain of the steering towards the reference configuration (1/s).
      w_angular: weight of the pads' angular velocities against their linear ones (m^2).
      damping: Tikhonov weight on dq.
      grasp_gain: proportional gain of the pads' pose correction while grasped (1/s).
      max_correction: largest correction rate of the pads' pose error (m/s, rad/s).
      qp: ``QPSettings`` of the tick's QP.
    """

    dt: float = 0.005
    w_null: float = 1e-2
    null_gain: float = 4.0
    w_angular: float = 0.1
    damping: float = 1e-6
    grasp_gain: float = 20.0
    max_correction: float = 0.02
    qp: qp.QPSettings = qp.QPSettings(max_iterations=25, reduced_tol_factor=1e3)

    def __post_init__(self):
        for name in ("dt", "null_gain", "grasp_gain"):
            if not getattr(self, name) > 0:
                raise ValueError(f"IKConfig.{name}: must be > 0, got {getattr(self, name)!r}")
        for name in ("w_null", "w_angular", "damping"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"IKConfig.{name}: must be >= 0, got {getattr(self, name)!r}")


class IKResult(NamedTuple):
    """One tick of differential IK.

    Attributes:
      dq: (14,) joint velocity command, within this tick's bounds (``joint_bounds``; where
        the QP failed: the previous command clipped to them, and its rigid part when
        grasped: a slow-down, never a jump).
      ok: () bool, the QP converged.
      grasp_error: (6,) the pads' pose error against the grasp at ``q`` (zeros when free).
    """

    dq: jax.Array
    ok: jax.Array
    grasp_error: jax.Array


def _stacked(robot: DualArm, name: str, dtype):
    return jnp.concatenate([jnp.asarray(getattr(a, name), dtype) for a in robot.arms])


def joint_bounds(robot: DualArm, q, dq_prev, dt):
    """(lo, hi), (14,) each: the joint velocities allowed this tick by the velocity, position
    and acceleration limits; where they contradict, the position limits win (a joint beyond a
    limit is always sent back inside)."""
    dtype = q.dtype
    q_min, q_max = _stacked(robot, "q_min", dtype), _stacked(robot, "q_max", dtype)
    v_max, a_max = _stacked(robot, "dq_max", dtype), _stacked(robot, "ddq_max", dtype)
    pos_lo, pos_hi = (q_min - q) / dt, (q_max - q) / dt
    lo = jnp.maximum(jnp.maximum(-v_max, pos_lo), dq_prev - a_max * dt)
    hi = jnp.minimum(jnp.minimum(v_max, pos_hi), dq_prev + a_max * dt)
    # Contradictions: keep the position side (with the velocity limit), drop the acceleration.
    lo2 = jnp.maximum(-v_max, pos_lo)
    hi2 = jnp.minimum(v_max, pos_hi)
    bad = lo > hi
    lo, hi = jnp.where(bad, lo2, lo), jnp.where(bad, hi2, hi)
    bad = lo > hi  # beyond a limit by more than one tick at full speed: move back at full speed
    mid = jnp.clip(0.5 * (pos_lo + pos_hi), -v_max, v_max)
    return jnp.where(bad, mid, lo), jnp.where(bad, mid, hi)


def _interior_or_qp(P, c, to_dq, lo, hi, qp_solve):
    """The QP's solution when no bound is active, else ``qp_solve``'s: ``(dq, ok)``.

    The unconstrained minimiser ``-P^-1 c`` (one Cholesky solve; ``P`` is positive definite:
    the steering and damping terms) is the QP's exact solution whenever its joint velocities
    ``to_dq(x)`` lie within ``[lo, hi]`` (the KKT conditions hold with zero multipliers); only
    the ticks where a bound is active pay for the interior point (under ``jax.vmap`` both
    branches run).
    """
    x = -cho_solve(cho_factor(P), c)
    dq = to_dq(x)
    inside = jnp.all(jnp.isfinite(dq)) & jnp.all(dq >= lo) & jnp.all(dq <= hi)
    return jax.lax.cond(inside, lambda _: (dq, jnp.ones((), bool)), qp_solve, None)


@highest_precision
def ik_step(robot: DualArm, tools: ToolKinematics, q, dq_prev, twist, q_ref, grasped,
            box_width, dq_ref=None, weights=None, cfg: IKConfig = IKConfig(),
            backend: str = "jax") -> IKResult:
    """Joint velocities that realise the pads' desired twists (see the module docstring).

    Single instance; batch with ``jax.vmap``.

    Args:
      robot: the dual arm.
      tools: both pads' kinematics at ``q`` (``dual_tool_kinematics``).
      q: (14,) joint positions.
      dq_prev: (14,) the previous tick's command (for the acceleration limits).
      twist: (12,) desired [v_L; w_L; v_R; w_R] (m/s, rad/s, world frame).
      q_ref: (14,) configuration the redundancy is steered towards.
      grasped: () bool, impose the grasp equality.
      box_width: () width of the held box (m).
      dq_ref: (14,) feed-forward joint velocity of the steering (zeros when None).
      weights: (2,) weights of the left and right pads' twists (ones when None).
      cfg: ``IKConfig``.
      backend: QP backend.

    Returns:
      ``IKResult``.
    """
    dtype = q.dtype
    n = q.shape[0]
    eye = jnp.eye(n, dtype=dtype)
    j = jnp.concatenate([tools.jacobian[0], jnp.zeros_like(tools.jacobian[0])], axis=1)
    j = jnp.concatenate([j, jnp.concatenate([jnp.zeros_like(tools.jacobian[1]),
                                             tools.jacobian[1]], axis=1)], axis=0)  # (12, 14)
    w = jnp.ones(2, dtype) if weights is None else jnp.asarray(weights, dtype)
    row_w = jnp.concatenate([jnp.full(3, w[0]), jnp.full(3, w[0] * cfg.w_angular),
                             jnp.full(3, w[1]), jnp.full(3, w[1] * cfg.w_angular)])
    dq_null = (jnp.zeros(n, dtype) if dq_ref is None else dq_ref) + cfg.null_gain * (q_ref - q)
    p_task, c_task = qp.least_squares(j, twist, row_w)
    p_null, c_null = qp.least_squares(eye, dq_null, jnp.full(n, cfg.w_null, dtype))
    P = p_task + p_null + 2.0 * cfg.damping * eye
    c = c_task + c_null
    lo, hi = joint_bounds(robot, q, dq_prev, cfg.dt)
    e = grasp_error(tools.rotation, tools.position, box_width)

    def free(_):
        def ipm(_):
            sol = qp.solve(qp.make_qp(P, c, lower=lo, upper=hi), backend=backend,
                           settings=cfg.qp)
            return jnp.where(sol.converged, sol.x, jnp.clip(dq_prev, lo, hi)), sol.converged

        return _interior_or_qp(P, c, lambda x: x, lo, hi, ipm)

    def held(_):
        jac = relative_jacobian(tools, box_width)
        u, s, vt = jnp.linalg.svd(jac, full_matrices=True)
        null = vt[_GRASP_RANK:].T  # (14, 8)
        # The correction rate is capped so that it never asks more than the limits give.
        b = jnp.clip(-cfg.grasp_gain * e, -cfg.max_correction, cfg.max_correction)
        x_p = vt[:_GRASP_RANK].T @ ((u.T @ b) / s)  # the particular solution pinv(J_rel) b
        p_red, c_red = null.T @ P @ null, null.T @ (P @ x_p + c)

        def ipm(_):
            prob = qp.make_qp(p_red, c_red, A_ineq=null, l_ineq=lo - x_p, u_ineq=hi - x_p)
            sol = qp.solve(prob, backend=backend, settings=cfg.qp)
            # A failed QP: keep the previous motion's rigid part, slowed within the limits.
            fallback = null @ (null.T @ jnp.clip(dq_prev, lo, hi))
            return jnp.where(sol.converged, x_p + null @ sol.x, fallback), sol.converged

        return _interior_or_qp(p_red, c_red, lambda y: x_p + null @ y, lo, hi, ipm)

    dq, ok = jax.lax.cond(grasped, held, free, None)
    # Within this tick's bounds always: the interior point meets them only to its tolerance,
    # and the grasped fallback's projection can leave them (a joint then overshot its
    # position limit, 2 mrad seen in a place episode).
    dq = jnp.clip(dq, lo, hi)
    return IKResult(dq, ok, jnp.where(grasped, e, 0.0))
