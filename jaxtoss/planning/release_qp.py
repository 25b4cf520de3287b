"""The grasp-keeping QPs of one SQP iteration (Algorithm 1): top level and polish.

The grasp fixes the pads' relative twist, ``J_rel dq = 0`` (6 rows of rank 6): one SVD of
``J_rel`` per iteration (``_grasp_basis``) gives the null-space basis in which every QP of that
iteration is solved without equality rows (``_solve_grasped``, through
``jaxtoss.planning.qp.solve``; the bottom level of Eq. 22-28 uses it too). The top level
(Eq. 20-21, ``_top_level``): the closest feasible release velocity ``J_p dq^f`` to the throwing
map's ``v_r``, within the joint-velocity bounds and the spin bound
``|J_w dq|_i <= max_release_spin / sqrt(3)``. The polish (beyond the paper, ``_polish``):
Gauss-Newton steps on the exact landing error in joint-velocity space, each one a top-level QP
with the same constraints.

References:
  M. Bombile, A. Billard, Sec. 4.2-4.4, Eq. 14-29, Algorithm 1.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxtoss.flight import projectile
from jaxtoss.planning import qp
from jaxtoss.planning.release_checks import _landing_error
from jaxtoss.planning.release_config import ReleaseConfig

__all__ = []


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


def _velocity_rows(gk, cfg: ReleaseConfig, dtype):
    """``(rows (r, 14), bound (r,))`` of the release velocity's two-sided rows: the box's
    angular velocity (the spin bound) and, when ``max_grasp_axis_speed`` is finite, its
    linear velocity along the grasp axis (the box's y axis)."""
    rows, bound = gk.jac_o[3:], _spin_bound(cfg, dtype)
    if math.isfinite(cfg.max_grasp_axis_speed):
        axis = gk.object_rotation[:, 1] @ gk.jac_o[:3]
        rows = jnp.concatenate([rows, axis[None]])
        bound = jnp.concatenate([bound, jnp.full(1, cfg.max_grasp_axis_speed, dtype)])
    return rows, bound


def _top_level(gk, basis, v_target, cfg: ReleaseConfig, dq_max, backend):
    """Eq. 20-21: the closest feasible release velocity to ``v_target``."""
    j_p, j_w = gk.jac_o[:3], gk.jac_o[3:]
    n = j_p.shape[1]
    p1, q1 = qp.least_squares(j_p, v_target)
    p2, q2 = qp.least_squares(j_w, jnp.zeros(3, j_p.dtype), jnp.full(3, cfg.w_angular, j_p.dtype))
    rows, bound = _velocity_rows(gk, cfg, j_p.dtype)
    dq_f, ok = _solve_grasped(p1 + p2 + 2 * cfg.damping * jnp.eye(n, dtype=j_p.dtype), q1 + q2,
                              basis, -dq_max, dq_max, cfg, backend, rows=rows,
                              rows_bound=bound)
    return dq_f, j_p @ dq_f, ok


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
    rows, bound = _velocity_rows(gk, cfg, dtype)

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
                               q1 + q2 + q3, basis, -dq_max, dq_max, cfg, backend, rows=rows,
                               rows_bound=bound)
        use = reached & ok & jnp.all(jnp.isfinite(x))
        return (dq_best, err_best, jnp.where(use, x, dq_best), mu), None

    mu0 = jnp.asarray(cfg.polish_damping, dtype)
    (dq_best, err_best, dq_try, _), _ = jax.lax.scan(step, (dq0, inf, dq0, mu0), None,
                                                    length=cfg.polish_iterations)
    err_try = _landing_error(p, j_p @ dq_try, eta, target)
    take = err_try < err_best
    dq_out = jnp.where(take, dq_try, dq_best)
    return dq_out, j_p @ dq_out, jnp.minimum(err_try, err_best)
