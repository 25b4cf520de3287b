"""The pure-JAX QP solver: a primal-dual interior point (the ``backend="jax"`` of ``qp.solve``).

For the QPs of the release-state SQP (Sec. 4.3, Eq. 21-26; the form in
``jaxtoss.planning.qp_problem``).

A pure-JAX primal-dual interior point method (Mehrotra predictor-corrector, infeasible
start) with a fixed iteration budget in a ``lax.while_loop`` that exits as soon as the
iterate is optimal or an infeasibility certificate is found. Equalities are removed
first by one SVD of ``A_eq`` (the pre-projection): ``x = x_p + V w``, where ``w`` moves
only in the numerical null space of ``A_eq`` (singular values below ``rank_tol * s_max``
count as zero). Redundant / rank-deficient rows (the grasp block ``J_c`` has 12 rows of
rank 6) are therefore exact and cost nothing; inconsistent equalities are reported as
PRIMAL_INFEASIBLE before iterating. What remains is an inequality-only QP in ``w`` whose
Newton systems are one dense Cholesky of size ``n`` per iteration (two triangular solves
for predictor and corrector), regularised by ``reg * I``. Infeasibility is detected from
the diverging iterates: normalised duals that certify ``E' z = 0, h' z > 0`` (primal) or a
normalised primal ray with ``P d = 0``, feasible recession and ``q' d < 0`` (dual).
Vmappable (``jax.vmap(solve)``) and jit-able; the loop runs until every batch member is done.
The budget is ``QPSettings.max_iterations``.

Precision: every product is traced at ``HIGHEST`` (``jaxtoss._precision``): the GPU's default
TF32 would leave about 3 digits in the Newton systems, far from ``tol``. Single instance;
batch with ``jax.vmap``.

References:
  M. Bombile, A. Billard, Sec. 4.3, Eq. 19-29, Algorithm 1 (the QPs this module solves).
  S. Mehrotra, On the implementation of a primal-dual interior point method, SIAM J. Optim.
  2(4), 1992 (predictor-corrector). CVXOPT's ``coneqp`` (initial point).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxtoss._precision import highest_precision
from jaxtoss.planning.qp_problem import QP, QPSettings, QPSolution, QPStatus, _finish, _valid_input

__all__ = []


class _Reduced(NamedTuple):
    """The inequality-only QP in null-space coordinates ``w`` (x = x_p + V w), with the two
    sides of every row stacked: ``min 1/2 w'Hw + c'w  s.t.  E w - h >= 0`` on rows ``on``."""

    H: jax.Array  # (n, n), identity on the fixed (row-space) coordinates
    c: jax.Array  # (n,), zero on the fixed coordinates
    E: jax.Array  # (2k, n) = [B; -B], B = [I; A_ineq] V, zero columns on fixed coordinates
    h: jax.Array  # (2k,) = [lower; -upper] - E x_p, zero where absent
    on: jax.Array  # (2k,) 1.0 where the side is finite, else 0.0


class _Iterate(NamedTuple):
    w: jax.Array  # (n,)
    s: jax.Array  # (2k,) slacks, 1 on absent rows
    z: jax.Array  # (2k,) duals, 0 on absent rows


class _Measures(NamedTuple):
    """Residuals of an iterate, shared by the termination tests and the next step. The norms
    are gathered into two stacked reductions (each reduction is one CPU kernel launch)."""

    rp: jax.Array  # (2k,) E w - h - s
    rd: jax.Array  # (n,) H w + c - E'z
    gap: jax.Array  # s'z
    hz: jax.Array  # h'z
    obj: jax.Array  # 1/2 w'Hw + c'w
    cw: jax.Array  # c'w
    n_Hw: jax.Array  # |H w|_inf, and so on
    n_c: jax.Array
    n_Ez: jax.Array
    n_rd: jax.Array
    n_w: jax.Array
    n_rp: jax.Array
    n_Ew: jax.Array
    z_max: jax.Array
    rec: jax.Array  # max over present rows of -(E w): <= 0 when E w >= 0


def _reduce(qp: QP, s: QPSettings):
    """Pre-project the equalities with one SVD; returns (reduced QP, x_p, V, eq data, eq_ok)."""
    n, m = qp.q.shape[0], qp.b_eq.shape[0]
    dtype = qp.q.dtype
    P = 0.5 * (qp.P + qp.P.T)
    C = jnp.concatenate([jnp.eye(n, dtype=dtype), qp.A_ineq])  # (k, n)
    if m:
        U, sv, Vt = jnp.linalg.svd(qp.A_eq, full_matrices=True)
        r0 = min(m, n)
        keep = sv > s.rank_tol * jnp.maximum(sv[0], jnp.finfo(dtype).tiny)
        inv_s = jnp.where(keep, 1.0 / jnp.where(keep, sv, 1.0), 0.0)
        Ur, Vr = U[:, :r0], Vt[:r0]
        x_p = Vr.T @ (inv_s * (Ur.T @ qp.b_eq))
        free = jnp.concatenate([~keep, jnp.ones(n - r0, bool)])
        eq_err = jnp.max(jnp.abs(qp.A_eq @ x_p - qp.b_eq))
        eq_ok = eq_err <= s.tol * jnp.maximum(1.0, jnp.max(jnp.abs(qp.b_eq)))
        V = jnp.where(free[None, :], Vt.T, 0.0)  # null-space basis, padded with zero columns
        H = V.T @ P @ V + jnp.diag(jnp.where(free, 0.0, 1.0).astype(dtype))
        c = V.T @ (P @ x_p + qp.q)
        B = C @ V
        eq = (Ur, Vr, inv_s)
    else:
        x_p, V, eq, eq_ok = jnp.zeros(n, dtype), None, None, jnp.array(True)
        H, c, B = P, qp.q, C
    Cx_p = C @ x_p
    lo = jnp.concatenate([qp.lower, qp.l_ineq]) - Cx_p
    hi = jnp.concatenate([qp.upper, qp.u_ineq]) - Cx_p
    h = jnp.concatenate([lo, -hi])
    on = jnp.isfinite(h)
    red = _Reduced(H, c, jnp.concatenate([B, -B]), jnp.where(on, h, 0.0), on.astype(dtype))
    return red, x_p, V, eq, eq_ok


def _inf(v):
    return jnp.max(jnp.abs(v), initial=0.0)


def _measures(r: _Reduced, it: _Iterate) -> _Measures:
    Ew = r.E @ it.w
    Hw = r.H @ it.w
    Ez = r.E.T @ it.z
    rp = r.on * (Ew - r.h - it.s)
    rd = Hw + r.c - Ez
    n_norms = jnp.max(jnp.abs(jnp.stack([Hw, r.c, Ez, rd, it.w])), axis=1)
    k_norms = jnp.max(jnp.stack([jnp.abs(rp), jnp.abs(Ew), it.z, -r.on * Ew]), axis=1,
                      initial=-jnp.inf)
    gap, hz = jnp.stack([it.s, r.h]) @ it.z
    wHw, cw = jnp.stack([Hw, r.c]) @ it.w
    return _Measures(rp, rd, gap, hz, 0.5 * wHw + cw, cw, *n_norms, *k_norms)


def _optimal(r: _Reduced, e: _Measures, tol):
    p_ok = e.n_rp <= tol * jnp.maximum(1.0, e.n_Ew)
    d_ok = e.n_rd <= tol * jnp.maximum(jnp.maximum(1.0, e.n_Hw), jnp.maximum(e.n_c, e.n_Ez))
    g_ok = e.gap <= tol * jnp.maximum(1.0, jnp.abs(e.obj))
    return p_ok & d_ok & g_ok


def _certificates(r: _Reduced, e: _Measures, tol):
    """(primal infeasible, dual infeasible) from the normalised iterates.

    Primal: every feasible w has E w - h >= 0, so z'(E w - h) >= 0 for z >= 0; a z >= 0 with
    E'z = 0 and h'z > 0 contradicts it. Dual: a ray d with H d = 0, E d >= 0 and c'd < 0
    lowers the objective without bound.
    """
    tiny = jnp.finfo(e.gap.dtype).tiny
    zmax = jnp.maximum(e.z_max, tiny)
    primal = (e.n_Ez <= tol * zmax) & (e.hz > tol * zmax)
    wmax = jnp.maximum(e.n_w, tiny)
    dual = (e.n_Hw <= tol * wmax) & (e.rec <= tol * wmax) & (e.cw < -tol * wmax)
    return primal, dual


def _classify(r: _Reduced, it: _Iterate, e: _Measures, s: QPSettings):
    pinf, dinf = _certificates(r, e, s.infeas_tol)
    st = jnp.where(pinf, QPStatus.PRIMAL_INFEASIBLE,
                   jnp.where(dinf, QPStatus.DUAL_INFEASIBLE, QPStatus.UNSOLVED))
    return jnp.where(_optimal(r, e, s.tol), QPStatus.SOLVED, st).astype(jnp.int32)


def _max_step(v, dv):
    """Largest alpha with v + alpha dv >= 0 (inf if unblocked)."""
    neg = dv < 0
    return jnp.min(jnp.where(neg, -v / jnp.where(neg, dv, -1.0), jnp.inf), initial=jnp.inf)


def _step_length(it: _Iterate, d: _Iterate):
    """Largest step keeping both s and z nonnegative (one reduction)."""
    return _max_step(jnp.concatenate([it.s, it.z]), jnp.concatenate([d.s, d.z]))


def _newton(r: _Reduced, it: _Iterate, L, e: _Measures, rc):
    """Direction (dw, ds, dz) of the linearised KKT system, given the Cholesky factor ``L`` of
    ``H + E' diag(z/s) E + reg I`` and the complementarity target residual ``rc``."""
    rhs = -e.rd - r.E.T @ ((rc + it.z * e.rp) / it.s)
    dw = jax.scipy.linalg.cho_solve((L, True), rhs)
    ds = r.on * (r.E @ dw + e.rp)
    dz = -(rc + it.z * ds) / it.s
    return _Iterate(dw, ds, dz)


def _axpy(it: _Iterate, alpha, d: _Iterate) -> _Iterate:
    return _Iterate(*(a + alpha * b for a, b in zip(it, d)))


def _initial(r: _Reduced, reg):
    """CVXOPT-style start: w minimises the objective plus ``1/2 |E w - h|^2`` on the present
    rows; then slacks ``s = E w - h`` and duals ``z = -s`` are shifted into the interior."""
    n = r.c.shape[0]
    K = r.H + r.E.T @ (r.on[:, None] * r.E) + reg * jnp.eye(n, dtype=r.c.dtype)
    w = jax.scipy.linalg.cho_solve((jnp.linalg.cholesky(K), True), -r.c + r.E.T @ (r.on * r.h))
    s = r.E @ w - r.h

    def shift(v):
        vmin = jnp.min(jnp.where(r.on > 0, v, jnp.inf), initial=jnp.inf)
        return jnp.where(jnp.isfinite(vmin) & (vmin <= 0), 1.0 - vmin, 0.0)

    z = -s
    s, z = s + shift(s), z + shift(z)
    return _Iterate(w, jnp.where(r.on > 0, s, 1.0), r.on * z)


def _ipm_step(r: _Reduced, it: _Iterate, e: _Measures, s: QPSettings):
    """One Mehrotra predictor-corrector step; returns (new iterate, step length)."""
    n_on = jnp.maximum(jnp.sum(r.on), 1.0)
    mu = e.gap / n_on
    W = it.z / it.s
    K = r.H + r.E.T @ (W[:, None] * r.E) + s.reg * jnp.eye(r.c.shape[0], dtype=r.c.dtype)
    L = jnp.linalg.cholesky(K)
    rc = it.s * it.z  # zero on absent rows (z = 0)
    aff = _newton(r, it, L, e, rc)
    a_aff = jnp.minimum(1.0, _step_length(it, aff))
    mu_aff = (it.s + a_aff * aff.s) @ (it.z + a_aff * aff.z) / n_on
    sigma = jnp.clip((mu_aff / jnp.maximum(mu, jnp.finfo(mu.dtype).tiny)) ** 3, 0.0, 1.0)
    rc = rc + r.on * (aff.s * aff.z - sigma * mu)
    d = _newton(r, it, L, e, rc)
    alpha = jnp.minimum(1.0, s.step_fraction * _step_length(it, d))
    return _axpy(it, alpha, d), alpha


@highest_precision
def _solve_jax(qp: QP, s: QPSettings) -> QPSolution:
    s = s.resolved(qp.q.dtype)
    valid = _valid_input(qp)
    # Sanitise so that invalid data cannot poison the arithmetic (the result is discarded).
    safe = QP(*(jnp.where(valid, a, jnp.zeros_like(a)) for a in qp))
    r, x_p, V, eq, eq_ok = _reduce(safe, s)
    it0 = _initial(r, s.reg)
    e0 = _measures(r, it0)
    st0 = jnp.where(~valid, QPStatus.INVALID_INPUT,
                    jnp.where(~eq_ok, QPStatus.PRIMAL_INFEASIBLE, _classify(r, it0, e0, s)))

    def cond(carry):
        _, _, k, status = carry
        return (status == QPStatus.UNSOLVED) & (k < s.max_iterations)

    def body(carry):
        it, e, k, status = carry
        new, alpha = _ipm_step(r, it, e, s)
        new_e = _measures(r, new)
        # NaN/inf anywhere in w, s or z reaches one of these (gap = s'z covers s and z)
        ok = jnp.isfinite(new_e.gap + new_e.n_w + new_e.n_rp + new_e.n_Ez)
        status = jnp.where(ok, _classify(r, new, new_e, s), QPStatus.NUMERICAL_ERROR)
        status = jnp.where((status == QPStatus.UNSOLVED) & (alpha < s.min_step),
                           QPStatus.INSUFFICIENT_PROGRESS, status)
        it, e = jax.tree.map(lambda a, b: jnp.where(ok, a, b), (new, new_e), (it, e))
        return it, e, k + 1, status.astype(jnp.int32)

    carry = (it0, e0, jnp.int32(0), st0.astype(jnp.int32))
    it, e, k, status = jax.lax.while_loop(cond, body, carry)
    status = jnp.where(status == QPStatus.UNSOLVED, QPStatus.MAX_ITERATIONS, status)
    soft = ((status == QPStatus.MAX_ITERATIONS) | (status == QPStatus.NUMERICAL_ERROR)
            | (status == QPStatus.INSUFFICIENT_PROGRESS))
    status = jnp.where(soft & _optimal(r, e, s.tol * s.reduced_tol_factor),
                       QPStatus.ALMOST_SOLVED, status)

    x = x_p + (it.w if V is None else V @ it.w)
    k2 = it.z.shape[0] // 2
    zc = it.z[k2:] - it.z[:k2]  # upper minus lower side
    n = qp.q.shape[0]
    z, z_ineq = zc[:n], zc[n:]
    if eq is not None:
        Ur, Vr, inv_s = eq
        g = 0.5 * (safe.P + safe.P.T) @ x + safe.q + z + safe.A_ineq.T @ z_ineq
        y = -(Ur @ (inv_s * (Vr @ g)))
    else:
        y = jnp.zeros(0, x.dtype)
    return _finish(qp, x, y, z, z_ineq, status, k, valid)
