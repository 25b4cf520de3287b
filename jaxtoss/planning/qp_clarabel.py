"""The Clarabel QP backend (``backend="clarabel"`` of ``qp.solve``), the reference solver.

For the QPs of the release-state SQP (Sec. 4.3, Eq. 21-26; the form in
``jaxtoss.planning.qp_problem``).

Clarabel (Goulart & Chen) through ``jax.pure_callback``, callable inside jitted code. The
CSC pattern of the dense problem (upper triangle of ``P``; rows ``A_eq``, ``-I``/``I`` for
the finite lower/upper bounds, ``-A_ineq``/``A_ineq`` for finite inequality sides) is built
once per structure key ``(n, m, p, which bounds are finite)``; the solver object is kept
and later calls only ``update`` the values and solve (no new symbolic factorisation). When
the finiteness pattern changes between calls, another cached entry is built (an LRU of
``PATTERN_CACHE_SIZE`` entries).
Under ``vmap`` the callback uses ``vmap_method="broadcast_all"``: one host call receives
the whole batch (every argument broadcast to the batch shape) and solves the problems one
after another in a Python loop, so vmap is correct but not parallel. Clarabel statuses
are mapped onto :class:`QPStatus` by :func:`status_from_clarabel`. Not differentiable.

Single instance; batch with ``jax.vmap``. The JAX side (residuals, objective) traces its
products at ``HIGHEST`` (``jaxtoss._precision``); Clarabel itself computes in float64.

References:
  M. Bombile, A. Billard, Sec. 4.3, Eq. 19-29, Algorithm 1 (the QPs this module solves).
  P. Goulart, Y. Chen, Clarabel: an interior-point solver for conic programs with quadratic
  objectives, 2024.
"""

from __future__ import annotations

import dataclasses
import functools
import threading

import jax
import jax.numpy as jnp
import numpy as np

from jaxtoss._precision import highest_precision
from jaxtoss.planning.qp_problem import QP, QPSettings, QPSolution, QPStatus, _finish, _valid_input

__all__ = ["PATTERN_CACHE_SIZE", "status_from_clarabel"]

PATTERN_CACHE_SIZE = 64
"""Clarabel structures (CSC patterns with their solver objects) kept, least recently used out."""


_CLARABEL_STATUS = {
    "Unsolved": QPStatus.UNSOLVED,
    "Solved": QPStatus.SOLVED,
    "AlmostSolved": QPStatus.ALMOST_SOLVED,
    "PrimalInfeasible": QPStatus.PRIMAL_INFEASIBLE,
    "DualInfeasible": QPStatus.DUAL_INFEASIBLE,
    "AlmostPrimalInfeasible": QPStatus.ALMOST_PRIMAL_INFEASIBLE,
    "AlmostDualInfeasible": QPStatus.ALMOST_DUAL_INFEASIBLE,
    "MaxIterations": QPStatus.MAX_ITERATIONS,
    "MaxTime": QPStatus.MAX_TIME,
    "InsufficientProgress": QPStatus.INSUFFICIENT_PROGRESS,
    "NumericalError": QPStatus.NUMERICAL_ERROR,
    "CallbackTerminated": QPStatus.UNSOLVED,
}


def status_from_clarabel(status) -> QPStatus:
    """Map a ``clarabel.SolverStatus`` (or its name) onto :class:`QPStatus` (single instance).

    Unknown names map to NUMERICAL_ERROR, so a newer Clarabel cannot report success by accident.
    """
    name = str(status).rsplit(".", 1)[-1]
    return _CLARABEL_STATUS.get(name, QPStatus.NUMERICAL_ERROR)


class _Pattern:
    """CSC structure of one dense problem shape and finiteness pattern, and a reusable solver."""

    def __init__(self, n, m, fin_l, fin_u, fin_gl, fin_gu, p):
        self.n, self.m, self.p = n, m, p
        self.il, self.iu = np.flatnonzero(fin_l), np.flatnonzero(fin_u)
        self.gl, self.gu = np.flatnonzero(fin_gl), np.flatnonzero(fin_gu)
        # P: upper triangle, column-major (CSC) order: entries (i, j) with i <= j.
        cols = [np.arange(j + 1) for j in range(n)]
        self.P_rows = np.concatenate(cols) if n else np.zeros(0, int)
        self.P_cols = np.repeat(np.arange(n), np.arange(1, n + 1))
        self.P_indptr = np.concatenate([[0], np.cumsum(np.arange(1, n + 1))])
        # A = [A_eq; -I[il]; I[iu]; -G[gl]; G[gu]], dense in the A_eq / G blocks.
        nl, nu, ngl, ngu = len(self.il), len(self.iu), len(self.gl), len(self.gu)
        self.n_rows = m + nl + nu + ngl + ngu
        indices, indptr = [], [0]
        for j in range(n):
            col = [np.arange(m)]
            col.append(m + np.flatnonzero(self.il == j))
            col.append(m + nl + np.flatnonzero(self.iu == j))
            col.append(m + nl + nu + np.arange(ngl))
            col.append(m + nl + nu + ngl + np.arange(ngu))
            col = np.concatenate(col)
            indices.append(col)
            indptr.append(indptr[-1] + len(col))
        self.A_indices = np.concatenate(indices).astype(np.int64) if n else np.zeros(0, np.int64)
        self.A_indptr = np.asarray(indptr, np.int64)
        self.A_cols = np.repeat(np.arange(n), np.diff(self.A_indptr))
        self.lock = threading.Lock()
        self.solver = None
        self.settings_key = None

    def values(self, P, A, G):
        """CSC data vectors of P (upper triangle) and A for this pattern."""
        rows = [A, -np.eye(self.n)[self.il], np.eye(self.n)[self.iu], -G[self.gl], G[self.gu]]
        A_full = np.concatenate(rows, axis=0)
        return P[self.P_rows, self.P_cols], A_full[self.A_indices, self.A_cols]


@functools.lru_cache(maxsize=PATTERN_CACHE_SIZE)
def _pattern(n, m, p, fl, fu, fgl, fgu):
    fl, fu, fgl, fgu = (np.frombuffer(b, bool) for b in (fl, fu, fgl, fgu))
    return _Pattern(n, m, fl, fu, fgl, fgu, p)


def _clarabel_settings(s: QPSettings):
    import clarabel

    st = clarabel.DefaultSettings()
    st.verbose = False
    st.presolve_enable = False  # keeps data updates allowed; we drop infinite rows ourselves
    st.max_iter = int(s.clarabel_max_iterations)
    st.tol_feas = st.tol_gap_abs = st.tol_gap_rel = float(s.tol)
    st.tol_infeas_abs = st.tol_infeas_rel = float(s.infeas_tol)
    return st


def _clarabel_one(P, q, A, b, lo, hi, G, gl, gu, s: QPSettings, s_in: QPSettings):
    """Solve one problem with Clarabel (float64 numpy in); returns (y-stacked solution
    ``[x, y_eq, z, z_ineq]``, status, iterations).

    Rank-deficient equalities are reduced first (SVD, singular values below
    ``s_in.rank_tol * s_max`` dropped, as in the jax backend): Clarabel would otherwise see
    rows that are redundant only up to the input's rounding as independent and nearly
    inconsistent. Dropped directions with a nonzero right-hand side mean PRIMAL_INFEASIBLE.
    """
    import clarabel
    import scipy.sparse as sp

    n, m0, p = q.shape[0], b.shape[0], gl.shape[0]
    m = m0
    if not (np.isfinite(P).all() and np.isfinite(q).all() and np.isfinite(A).all()
            and np.isfinite(b).all() and np.isfinite(G).all()
            and not (np.isnan(lo).any() or np.isnan(hi).any() or np.isnan(gl).any()
                     or np.isnan(gu).any() or (lo == np.inf).any() or (hi == -np.inf).any()
                     or (gl == np.inf).any() or (gu == -np.inf).any())):
        return np.zeros(n + m + n + p), int(QPStatus.INVALID_INPUT), 0
    Ur = None
    if m:
        U, sv, Vt = np.linalg.svd(A)
        keep = sv > s_in.rank_tol * max(sv[0], np.finfo(float).tiny)
        r = int(keep.sum())
        if r < m:
            if np.max(np.abs(U[:, r:].T @ b)) > s_in.tol * max(1.0, np.max(np.abs(b))):
                return np.zeros(n + m + n + p), int(QPStatus.PRIMAL_INFEASIBLE), 0
            Ur = U[:, :r]
            A, b, m = sv[:r, None] * Vt[:r], Ur.T @ b, r
    fl, fu, fgl, fgu = np.isfinite(lo), np.isfinite(hi), np.isfinite(gl), np.isfinite(gu)
    pat = _pattern(n, m, p, fl.tobytes(), fu.tobytes(), fgl.tobytes(), fgu.tobytes())
    Pd, Ad = pat.values(0.5 * (P + P.T), A, G)
    bvec = np.concatenate([b, -lo[pat.il], hi[pat.iu], -gl[pat.gl], gu[pat.gu]])
    key = dataclasses.astuple(s)
    locked = pat.lock.acquire(blocking=False)
    try:
        if locked and pat.solver is not None and pat.settings_key == key:
            pat.solver.update(P=Pd, q=q, A=Ad, b=bvec)
            solver = pat.solver
        else:
            cones = []
            if m:
                cones.append(clarabel.ZeroConeT(m))
            if pat.n_rows - m:
                cones.append(clarabel.NonnegativeConeT(pat.n_rows - m))
            Pm = sp.csc_matrix((Pd, pat.P_rows, pat.P_indptr), shape=(n, n))
            Am = sp.csc_matrix((Ad, pat.A_indices, pat.A_indptr), shape=(pat.n_rows, n))
            solver = clarabel.DefaultSolver(Pm, q, Am, bvec, cones, _clarabel_settings(s))
            if locked:
                pat.solver, pat.settings_key = solver, key
        sol = solver.solve()
    finally:
        if locked:
            pat.lock.release()
    zc = np.asarray(sol.z, float)
    nl, nu, ngl = len(pat.il), len(pat.iu), len(pat.gl)
    z = np.zeros(n)
    z[pat.il] -= zc[m:m + nl]
    z[pat.iu] += zc[m + nl:m + nl + nu]
    zi = np.zeros(p)
    zi[pat.gl] -= zc[m + nl + nu:m + nl + nu + ngl]
    zi[pat.gu] += zc[m + nl + nu + ngl:]
    y = zc[:m] if Ur is None else Ur @ zc[:m]
    out = np.concatenate([np.asarray(sol.x, float), y, z, zi])
    return out, int(status_from_clarabel(sol.status)), int(sol.iterations)


def _sizes(n, m, p):
    return (n * n, n, m * n, m, n, n, p * n, p, p)


def _clarabel_host(s: QPSettings, s_in: QPSettings, n, m, p, wide, packed):
    """Host side of the callback.

    ``packed`` (..., N) holds every leaf of the QP raveled (one argument: each callback
    argument costs bookkeeping, docs/qp.md); leading dims are the vmap batch
    (``vmap_method='broadcast_all'``), solved one after another. With ``wide`` float64 data
    travel both ways as pairs of uint32: the callback may run on a thread where a
    ``jax.enable_x64`` context is not active, and JAX would then silently round the float64
    arguments to float32 (and reject float64 results).
    """
    packed = np.asarray(packed)
    if wide:
        packed = np.ascontiguousarray(packed).view(np.float64)
    batch = packed.shape[:-1]
    flat = packed.astype(np.float64).reshape((int(np.prod(batch)), packed.shape[-1]))
    cuts = np.cumsum(_sizes(n, m, p))[:-1]
    shapes = ((n, n), (n,), (m, n), (m,), (n,), (n,), (p, n), (p,), (p,))
    res = np.empty((flat.shape[0], 2 * n + m + p + 2))
    for i, row in enumerate(flat):
        parts = [a.reshape(sh) for a, sh in zip(np.split(row, cuts), shapes)]
        sol, status, its = _clarabel_one(*parts, s, s_in)
        res[i, :-2], res[i, -2], res[i, -1] = sol, status, its
    res = res.reshape(batch + res.shape[-1:])
    return res.view(np.uint32) if wide else res.astype(packed.dtype)


@highest_precision
def _solve_clarabel(qp: QP, s: QPSettings) -> QPSolution:
    dtype = qp.q.dtype
    s64 = s.resolved(jnp.float64)  # Clarabel runs in float64 whatever the input dtype
    s_in = s.resolved(dtype)  # redundancy of the equality rows is judged at the input precision
    n, m, p = qp.q.shape[-1], qp.b_eq.shape[-1], qp.l_ineq.shape[-1]
    size = 2 * n + m + p + 2
    packed = jnp.concatenate([jnp.ravel(a) for a in qp])
    wide = dtype == jnp.float64
    if wide:
        packed = jax.lax.bitcast_convert_type(packed, jnp.uint32).reshape(-1)
    out = (jax.ShapeDtypeStruct((2 * size,), jnp.uint32) if wide
           else jax.ShapeDtypeStruct((size,), dtype))
    res = jax.pure_callback(functools.partial(_clarabel_host, s64, s_in, n, m, p, wide), out,
                            packed, vmap_method="broadcast_all")
    if wide:
        res = jax.lax.bitcast_convert_type(res.reshape(size, 2), jnp.float64)
    x, y, z, zi = jnp.split(res[:-2], np.cumsum([n, m, n]))
    status = jnp.round(res[-2]).astype(jnp.int32)
    its = jnp.round(res[-1]).astype(jnp.int32)
    return _finish(qp, x, y, z, zi, status, its, _valid_input(qp))
