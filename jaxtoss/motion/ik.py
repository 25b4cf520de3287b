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

The QP has 14 unknowns (and the 6 grasp equalities while held) and box bounds only. It is
solved by the dual active-set method of Goldfarb & Idnani (1983) (``_active_set``; each
step solves its KKT system afresh instead of updating their factorisation): from the
minimiser under the equalities alone (one Cholesky solve when free; one LU solve of the
(20, 20) KKT system when held), the most violated bound joins the active set, one at a time,
by steps that keep the active bounds' multipliers non-negative (a bound whose multiplier
would turn negative leaves it). Most ticks no bound is active and the first solve is the
answer; where the bounds bite a few more solves settle it. The result is re-solved from its
final active set and checked against the KKT conditions (bounds met, multipliers
non-negative, to round-off), so it is the QP's optimum; where it does not settle within
``active_set_iterations`` (or the system is singular) the interior point of
``jaxtoss.planning.qp`` solves the tick (the grasp equality then eliminated on the null
space of ``J_rel``, one SVD, as in the release SQP). Measured over the ticks of two
constant-speed episodes (1,983 ticks, 608 of them holding the box): no tick fell back; the
interior point had run on 595 of them before (the exact shortcut then covered only the ticks
with no active bound). ``ik_step`` returns the joint velocity and whether the QP converged (a
failed QP gives the previous command within this tick's bounds: the robot slows down within
its acceleration limits rather than stopping dead).

References:
  M. Bombile, A. Billard, Eq. 1-5 (the dual-arm kinematics and the grasp), Sec. 6.1.
  D. Goldfarb, A. Idnani, A numerically stable dual method for solving strictly convex
  quadratic programs, Mathematical Programming 27 (1983) 1-33.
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
      qp: ``QPSettings`` of the interior point, the fall-back of the active-set method.
      active_set_iterations: largest number of active-set iterations before the fall-back.
    """

    dt: float = 0.005
    w_null: float = 1e-2
    null_gain: float = 4.0
    w_angular: float = 0.1
    damping: float = 1e-6
    grasp_gain: float = 20.0
    max_correction: float = 0.02
    qp: qp.QPSettings = qp.QPSettings(max_iterations=25, reduced_tol_factor=1e3)
    active_set_iterations: int = 42

    def __post_init__(self):
        for name in ("dt", "null_gain", "grasp_gain"):
            if not getattr(self, name) > 0:
                raise ValueError(f"IKConfig.{name}: must be > 0, got {getattr(self, name)!r}")
        for name in ("w_null", "w_angular", "damping"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"IKConfig.{name}: must be >= 0, got {getattr(self, name)!r}")
        if not (isinstance(self.active_set_iterations, int) and self.active_set_iterations >= 1):
            raise ValueError("IKConfig.active_set_iterations: must be an int >= 1, got "
                             f"{self.active_set_iterations!r}")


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


def _solve_active(P, eq, active, sign, top, middle, bottom):
    """The KKT system of ``P`` with the equality rows ``eq`` and the active bounds (the rows
    ``sign_i e_i``): ``P x + eq' l + sum_active sign_i w_i e_i = top``, ``eq x = middle``,
    ``sign_i x_i = bottom_i`` on the active bounds; ``(x, w)`` (w 0 on the inactive ones).

    The active variables are fixed, so it is solved on the free ones: one Cholesky solve of
    the masked ``P`` (n, n) without equalities, one LU solve of (n + m, n + m) with them.
    """
    dtype = P.dtype
    act = active.astype(dtype)
    free = 1.0 - act
    fixed = jnp.where(active, sign * bottom, 0.0)
    p_m = P * free[:, None] * free[None, :] + jnp.diag(act)
    rhs = jnp.where(active, fixed, top - P @ fixed)
    if eq is None:
        x = cho_solve(cho_factor(p_m), rhs)
        force = P @ x
    else:
        m = eq.shape[0]
        e_m = eq * free[None, :]
        sol = jnp.linalg.solve(jnp.block([[p_m, e_m.T], [e_m, jnp.zeros((m, m), dtype)]]),
                               jnp.concatenate([rhs, middle - eq @ fixed]))
        x = sol[:P.shape[0]]
        force = P @ x + eq.T @ sol[P.shape[0]:]
    return x, jnp.where(active, sign * (top - force), 0.0)


def _active_set(P, c, lo, hi, eq=None, b=None, iterations: int = 42):
    """``min 1/2 x'Px + c'x  s.t.  lo <= x <= hi  (and eq x = b)`` by the dual active-set
    method of Goldfarb & Idnani (1983).

    From the minimiser under the equalities alone, the most violated bound is taken into the
    active set one at a time, with steps that keep the active bounds' multipliers
    non-negative (a bound whose multiplier would turn negative leaves the set): every
    iterate is the optimum of the problem with the bounds added so far, so the method ends,
    in at most a few iterations per active bound, at the QP's optimum. Each iteration solves
    the KKT system of the active set (``_solve_active``: on the free variables). The point is then
    re-solved from its final active set and checked: every bound met and every active
    multiplier non-negative, to a round-off tolerance.

    Args:
      P: (n, n) positive definite; c, lo, hi: (n,), ``lo <= hi``.
      eq: (m, n) equality rows of full rank (None: none); b: (m,).
      iterations: static; most iterations (one KKT solve each).

    Returns:
      ``(x, ok)``: x (n,); ok () bool, the optimum was reached and checked.
    """
    n, dtype = P.shape[0], P.dtype
    m = 0 if eq is None else eq.shape[0]
    eps = jnp.finfo(dtype).eps
    bound = jnp.maximum(jnp.max(jnp.abs(lo)), jnp.max(jnp.abs(hi)))
    tol_x = 64 * eps * (1.0 + bound)
    tol = 64 * eps * (1.0 + jnp.max(jnp.abs(P)) + jnp.max(jnp.abs(c)))
    rhs_eq = None if eq is None else b
    zero_eq = None if eq is None else jnp.zeros(m, dtype)
    inf = jnp.asarray(jnp.inf, dtype)
    idx = jnp.arange(n)

    none = jnp.zeros(n, bool)
    ones = jnp.ones(n, dtype)
    x0 = _solve_active(P, eq, none, ones, -c, rhs_eq, jnp.zeros(n, dtype))[0]
    # State: x, multipliers u (n,), active (n,), sign (n,: +1 lower, -1 upper), the bound p
    # being added (-1: none) with its sign and multiplier, iteration, failed.
    state = (x0, jnp.zeros(n, dtype), none, ones, jnp.int32(-1), jnp.ones((), dtype),
             jnp.zeros((), dtype), jnp.int32(0), jnp.zeros((), bool))

    def violation(x, active):
        below, above = lo - x, x - hi
        return below, above, jnp.where(active, -inf, jnp.maximum(below, above))

    def body(st):
        x, u, active, sign, p, ps, up, k, _ = st
        below, above, v = violation(x, active)
        choose = p < 0  # else a partial step dropped a bound: p is added still
        q = jnp.argmax(v).astype(jnp.int32)
        p = jnp.where(choose, q, p)
        ps = jnp.where(choose, jnp.where(below[q] >= above[q], 1.0, -1.0).astype(dtype), ps)
        up = jnp.where(choose, 0.0, up)
        n_p = jnp.where(idx == p, ps, 0.0).astype(dtype)
        z, r = _solve_active(P, eq, active, sign, n_p, zero_eq, jnp.zeros(n, dtype))  # H n_p
        ratio = jnp.where(active & (r > tol), u / jnp.where(r > tol, r, 1.0), inf)
        drop = jnp.argmin(ratio)
        t1 = ratio[drop]
        zn = ps * z[p]
        slack = jnp.where(ps > 0, lo[p] - x[p], x[p] - hi[p])
        t2 = jnp.where(zn > tol, slack / jnp.where(zn > tol, zn, 1.0), inf)
        t = jnp.minimum(t1, t2)
        failed = ~jnp.isfinite(t)  # no step: infeasible (or degenerate)
        full = t2 <= t1
        t_ok = jnp.where(jnp.isfinite(t), t, 0.0)
        x_new = x + jnp.where(jnp.isfinite(t2), t_ok, 0.0) * z
        u_new = jnp.where(active, u - t_ok * r, 0.0)
        up = up + t_ok
        add, rem = full & (idx == p), ~full & (idx == drop)
        active_new = (active | add) & ~rem
        sign_new = jnp.where(add, ps, sign)
        u_new = jnp.where(add, up, jnp.where(rem, 0.0, u_new))
        p_new = jnp.where(full, -1, p).astype(jnp.int32)
        keep = lambda a, b_: jnp.where(failed, a, b_)  # noqa: E731
        return (keep(x, x_new), keep(u, u_new), keep(active, active_new),
                keep(sign, sign_new), keep(p, p_new), ps, up, k + 1, failed)

    def more(st):
        x, active, p, k, failed = st[0], st[2], st[4], st[7], st[8]
        optimal = (p < 0) & (jnp.max(violation(x, active)[2]) <= tol_x)
        return ~optimal & ~failed & (k < iterations)

    x_end, _, active, sign, _, _, _, _, failed = jax.lax.while_loop(more, body, state)

    def polish(_):  # the optimum of the final active set, and its multipliers
        target = jnp.where(sign > 0, lo, -hi)
        return _solve_active(P, eq, active, sign, -c, rhs_eq, jnp.where(active, target, 0.0))

    x, w = jax.lax.cond(jnp.any(active), polish, lambda _: (x_end, jnp.zeros(n, dtype)),
                        None)
    done = ~failed
    feasible = jnp.all(x >= lo - tol_x) & jnp.all(x <= hi + tol_x)
    if eq is not None:
        feasible &= jnp.all(jnp.abs(eq @ x - b) <= tol_x * (1.0 + jnp.max(jnp.abs(b))))
    dual = jnp.all(jnp.where(active, -w, 0.0) >= -tol)
    ok = done & feasible & dual & jnp.all(jnp.isfinite(x))
    return x, ok


def _active_set_or_qp(P, c, lo, hi, eq, b, iterations, qp_solve):
    """The active-set optimum (``_active_set``), or ``qp_solve``'s where the set did not
    settle: ``(dq, ok)`` (under ``jax.vmap`` both run)."""
    x, ok = _active_set(P, c, lo, hi, eq, b, iterations)
    return jax.lax.cond(ok, lambda _: (x, jnp.ones((), bool)), qp_solve, None)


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

        return _active_set_or_qp(P, c, lo, hi, None, None, cfg.active_set_iterations, ipm)

    def held(_):
        jac = relative_jacobian(tools, box_width)
        # The correction rate is capped so that it never asks more than the limits give.
        b = jnp.clip(-cfg.grasp_gain * e, -cfg.max_correction, cfg.max_correction)

        def ipm(_):
            u, s, vt = jnp.linalg.svd(jac, full_matrices=True)
            null = vt[_GRASP_RANK:].T  # (14, 8)
            x_p = vt[:_GRASP_RANK].T @ ((u.T @ b) / s)  # the particular solution pinv(J_rel) b
            p_red, c_red = null.T @ P @ null, null.T @ (P @ x_p + c)
            prob = qp.make_qp(p_red, c_red, A_ineq=null, l_ineq=lo - x_p, u_ineq=hi - x_p)
            sol = qp.solve(prob, backend=backend, settings=cfg.qp)
            # A failed QP: keep the previous motion's rigid part, slowed within the limits.
            fallback = null @ (null.T @ jnp.clip(dq_prev, lo, hi))
            return jnp.where(sol.converged, x_p + null @ sol.x, fallback), sol.converged

        return _active_set_or_qp(P, c, lo, hi, jac, b, cfg.active_set_iterations, ipm)

    dq, ok = jax.lax.cond(grasped, held, free, None)
    # Within this tick's bounds always: the interior point meets them only to its tolerance,
    # and the grasped fallback's projection can leave them (a joint then overshot its
    # position limit, 2 mrad seen in a place episode).
    dq = jnp.clip(dq, lo, hi)
    return IKResult(dq, ok, jnp.where(grasped, e, 0.0))
