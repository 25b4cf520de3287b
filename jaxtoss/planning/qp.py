"""Small dense QPs for the release-state SQP (Sec. 4.3, Eq. 21-26): the form, two solvers.

The problem, built separately from its solution (mink style: tasks contribute ``(P, q)``,
limits contribute bounds)::

    minimize    1/2 x' P x + q' x
    subject to  A_eq x = b_eq                   (e.g. the grasp rows J_c ddq = -J_c dq, Eq. 23)
                lower <= x <= upper             (joint position/velocity limits, Eq. 24-26)
                l_ineq <= A_ineq x <= u_ineq    (optional general rows)

Infinite bounds are allowed (the row is dropped). Multipliers follow one sign convention for
both backends: at the solution

    P x + q + A_eq' y_eq + z + A_ineq' z_ineq = 0,

with ``z > 0`` at an active upper bound and ``z < 0`` at an active lower bound (as in OSQP).

Two solvers behind :func:`solve`:

``backend="jax"``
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

``backend="clarabel"``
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

Tolerances depend on the dtype (``None`` in :class:`QPSettings` picks them):

================  =========  =========
setting           float64    float32
================  =========  =========
``tol``           1e-9       1e-5
``infeas_tol``    1e-8       1e-4
``reg``           1e-11      1e-7
``rank_tol``      1e-10      1e-5
================  =========  =========

``tol`` bounds the primal residual (relative to ``max(1, |C x|)``), the projected dual
residual (relative to the largest gradient term) and the complementarity gap (relative to
``max(1, |objective|)``). ALMOST_SOLVED means the same tests pass with ``tol *
reduced_tol_factor`` when the loop ran out of iterations or hit a numerical failure.
``converged`` is True for SOLVED and ALMOST_SOLVED; ``x`` is meaningful only then. No output
is ever NaN: a failed solve returns its last finite iterate; invalid input (``INVALID_INPUT``:
NaN/inf data, ``lower = +inf`` or ``upper = -inf``) returns zeros for ``x`` and the
multipliers and ``inf`` for ``objective``, ``primal_residual`` and ``dual_residual`` (there is
no solution to measure); a non-finite iterate becomes zeros with ``NUMERICAL_ERROR``.

Batching: every function here is single instance; batch with ``jax.vmap`` (both backends
vmap; ``is_infeasible`` is elementwise). Timings are in ``docs/qp.md``.

Precision: the interior point, the JAX side of the Clarabel wrapper (residuals, objective)
and ``least_squares`` trace every product at ``HIGHEST`` (``jaxtoss._precision``): the GPU's
default TF32 would leave about 3 digits in the Newton systems, far from ``tol``.

References:
  M. Bombile, A. Billard, Sec. 4.3, Eq. 19-29, Algorithm 1 (the QPs this module solves).
  S. Mehrotra, On the implementation of a primal-dual interior point method, SIAM J. Optim.
  2(4), 1992 (predictor-corrector). CVXOPT's ``coneqp`` (initial point). P. Goulart,
  Y. Chen, Clarabel: an interior-point solver for conic programs with quadratic objectives,
  2024 (the reference backend).
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import threading
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxtoss._checks import check_backend, is_traced
from jaxtoss._precision import highest_precision
from jaxtoss.status import register, status_message

__all__ = [
    "PATTERN_CACHE_SIZE",
    "QP",
    "QPSettings",
    "QPSolution",
    "QPStatus",
    "intersect_bounds",
    "is_infeasible",
    "least_squares",
    "make_qp",
    "objective",
    "residuals",
    "solve",
    "status_from_clarabel",
    "status_message",
]


# --------------------------------------------------------------------------------------------
# Problem, settings, solution, status
# --------------------------------------------------------------------------------------------


class QP(NamedTuple):
    """A dense QP ``min 1/2 x'Px + q'x  s.t.  A_eq x = b_eq, lower <= x <= upper,
    l_ineq <= A_ineq x <= u_ineq`` (a pytree; batch it by stacking leaves).

    Attributes:
      P: (n, n) symmetric positive semidefinite Hessian (only its symmetric part is used).
      q: (n,) linear cost.
      A_eq: (m, n) equality rows; m = 0 allowed; may be rank deficient.
      b_eq: (m,) equality right-hand side.
      lower: (n,) lower bounds on x; -inf for none.
      upper: (n,) upper bounds on x; +inf for none.
      A_ineq: (p, n) general inequality rows; p = 0 by default.
      l_ineq: (p,) lower sides; -inf for none.
      u_ineq: (p,) upper sides; +inf for none.
    """

    P: jax.Array
    q: jax.Array
    A_eq: jax.Array
    b_eq: jax.Array
    lower: jax.Array
    upper: jax.Array
    A_ineq: jax.Array
    l_ineq: jax.Array
    u_ineq: jax.Array


@register({
    "UNSOLVED": "not solved",
    "ALMOST_SOLVED": "solved to the reduced tolerance",
    "PRIMAL_INFEASIBLE": "primal infeasible: the constraints admit no point",
    "DUAL_INFEASIBLE": "dual infeasible: the objective is unbounded below",
    "ALMOST_PRIMAL_INFEASIBLE": "primal infeasible to the reduced tolerance",
    "ALMOST_DUAL_INFEASIBLE": "dual infeasible to the reduced tolerance",
    "MAX_ITERATIONS": "iteration budget exhausted",
    "MAX_TIME": "time limit reached",
    "INSUFFICIENT_PROGRESS": "insufficient progress (step length collapsed)",
    "NUMERICAL_ERROR": "numerical error (non-finite iterate or failed factorisation)",
    "INVALID_INPUT": "invalid input (NaN/inf data or impossible bounds)",
})
class QPStatus(enum.IntEnum):
    """Solver status shared by both backends (an ``int32`` in :class:`QPSolution`; codes of
    ``jaxtoss.status``: ``SOLVED`` is ``OK``, 0)."""

    SOLVED = 0
    OK = 0  # alias of SOLVED
    UNSOLVED = 701
    ALMOST_SOLVED = 702
    PRIMAL_INFEASIBLE = 703
    DUAL_INFEASIBLE = 704
    ALMOST_PRIMAL_INFEASIBLE = 705
    ALMOST_DUAL_INFEASIBLE = 706
    MAX_ITERATIONS = 707
    MAX_TIME = 708
    INSUFFICIENT_PROGRESS = 709
    NUMERICAL_ERROR = 710
    INVALID_INPUT = 711


def is_infeasible(status):
    """True where ``status`` says primal infeasible (exact or to the reduced tolerance).

    Broadcasts over leading batch dimensions (elementwise over a status array).
    """
    status = jnp.asarray(status)
    return (status == QPStatus.PRIMAL_INFEASIBLE) | (status == QPStatus.ALMOST_PRIMAL_INFEASIBLE)


DTYPE_DEFAULTS = {
    "float64": {"tol": 1e-9, "infeas_tol": 1e-8, "reg": 1e-11, "rank_tol": 1e-10},
    "float32": {"tol": 1e-5, "infeas_tol": 1e-4, "reg": 1e-7, "rank_tol": 1e-5},
}
"""The tolerances ``QPSettings.resolved`` picks for a ``None`` setting, by dtype (float16 and
bfloat16 take the float32 ones): a few hundred times the dtype's machine epsilon for ``tol``."""

PATTERN_CACHE_SIZE = 64
"""Clarabel structures (CSC patterns with their solver objects) kept, least recently used out."""


@dataclasses.dataclass(frozen=True)
class QPSettings:
    """Solver settings (hashable: a static argument under jit; the one source of the defaults,
    served to Hydra by ``jaxtoss.config``).

    Attributes:
      max_iterations: interior-point iteration budget of the jax backend.
      tol: optimality tolerance; None: ``DTYPE_DEFAULTS`` (1e-9 float64, 1e-5 float32). For
        Clarabel it sets ``tol_feas``, ``tol_gap_abs`` and ``tol_gap_rel`` (Clarabel computes
        in float64).
      infeas_tol: infeasibility-certificate tolerance; None: ``DTYPE_DEFAULTS``.
      reg: static regularisation added to the reduced Hessian; None: ``DTYPE_DEFAULTS``.
      rank_tol: relative singular value below which an equality direction is redundant;
        None: ``DTYPE_DEFAULTS``.
      reduced_tol_factor: ALMOST_SOLVED accepts ``tol * reduced_tol_factor``.
      step_fraction: fraction-to-the-boundary of the interior-point step.
      min_step: a corrector step shorter than this ends with INSUFFICIENT_PROGRESS.
      clarabel_max_iterations: Clarabel's ``max_iter``.

    ``max_iter`` and ``clarabel_max_iter`` are accepted for now as deprecated spellings of
    ``max_iterations`` and ``clarabel_max_iterations`` (a ``DeprecationWarning``); they are
    not fields (not in Hydra, ``repr`` or the hash).
    """

    max_iterations: int = 30
    tol: float | None = None
    infeas_tol: float | None = None
    reg: float | None = None
    rank_tol: float | None = None
    reduced_tol_factor: float = 1e3
    step_fraction: float = 0.99
    min_step: float = 1e-10
    clarabel_max_iterations: int = 100
    max_iter: dataclasses.InitVar[int | None] = None
    clarabel_max_iter: dataclasses.InitVar[int | None] = None

    def __post_init__(self, max_iter, clarabel_max_iter):
        import warnings

        for old, new, value in (("max_iter", "max_iterations", max_iter),
                                ("clarabel_max_iter", "clarabel_max_iterations",
                                 clarabel_max_iter)):
            if value is not None:
                warnings.warn(f"QPSettings({old}=...) is deprecated: use {new}=...",
                              DeprecationWarning, stacklevel=3)
                object.__setattr__(self, new, int(value))
        for name in ("max_iterations", "clarabel_max_iterations"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"{name}: expected >= 0, got {getattr(self, name)!r}")

    def resolved(self, dtype) -> QPSettings:
        """The settings with every ``None`` replaced by the default for ``dtype``."""
        f64 = jnp.dtype(dtype) == jnp.float64
        defaults = DTYPE_DEFAULTS["float64" if f64 else "float32"]
        return dataclasses.replace(
            self, **{k: v for k, v in defaults.items() if getattr(self, k) is None})


class QPSolution(NamedTuple):
    """Result of :func:`solve` (a pytree; batched leaves under vmap).

    Attributes:
      x: (n,) primal solution (meaningful when ``converged``; the last finite iterate
        otherwise, zeros for ``INVALID_INPUT``; never NaN).
      y_eq: (m,) equality multipliers (minimum-norm for redundant rows).
      z: (n,) bound multipliers, ``> 0`` at an active upper and ``< 0`` at an active lower bound.
      z_ineq: (p,) multipliers of the general inequality rows, same convention.
      objective: () ``1/2 x'Px + q'x``; ``inf`` for ``INVALID_INPUT``.
      status: () int32 :class:`QPStatus` code.
      converged: () bool, status is SOLVED or ALMOST_SOLVED.
      iterations: () int32 interior-point iterations used.
      primal_residual: () max violation of equalities, bounds and inequality rows (inf-norm);
        ``inf`` for ``INVALID_INPUT``.
      dual_residual: () ``|P x + q + A_eq' y_eq + z + A_ineq' z_ineq|_inf``; ``inf`` for
        ``INVALID_INPUT``.
    """

    x: jax.Array
    y_eq: jax.Array
    z: jax.Array
    z_ineq: jax.Array
    objective: jax.Array
    status: jax.Array
    converged: jax.Array
    iterations: jax.Array
    primal_residual: jax.Array
    dual_residual: jax.Array


# --------------------------------------------------------------------------------------------
# Building pieces
# --------------------------------------------------------------------------------------------


def make_qp(P, q, *, A_eq=None, b_eq=None, lower=None, upper=None, A_ineq=None, l_ineq=None,
            u_ineq=None) -> QP:
    """Assemble a :class:`QP`, filling what is missing (no rows, infinite bounds).

    Args:
      P: (n, n) Hessian.
      q: (n,) linear cost.
      A_eq: (m, n) equality rows, or None for m = 0.
      b_eq: (m,) right-hand side; None: zeros.
      lower: (n,) lower bounds; None: -inf.
      upper: (n,) upper bounds; None: +inf.
      A_ineq: (p, n) inequality rows, or None for p = 0.
      l_ineq: (p,) lower sides; None: -inf.
      u_ineq: (p,) upper sides; None: +inf.

    Returns:
      The QP, every leaf a JAX array of the common floating dtype.

    Single instance; batch with ``jax.vmap``.
    """
    P = jnp.asarray(P)
    q = jnp.asarray(q)
    dtype = jnp.result_type(P, q, float)
    n = q.shape[-1]

    def arr(v, shape, fill):
        if v is None:
            return jnp.full(shape, fill, dtype)
        return jnp.asarray(v, dtype)

    A_eq = arr(A_eq, (0, n), 0.0)
    A_ineq = arr(A_ineq, (0, n), 0.0)
    m, p = A_eq.shape[-2], A_ineq.shape[-2]
    return QP(
        P.astype(dtype), q.astype(dtype), A_eq, arr(b_eq, (m,), 0.0),
        arr(lower, (n,), -jnp.inf), arr(upper, (n,), jnp.inf),
        A_ineq, arr(l_ineq, (p,), -jnp.inf), arr(u_ineq, (p,), jnp.inf),
    )


@highest_precision
def least_squares(J, target, weight=None):
    """The ``(P, q)`` of a weighted least-squares task ``|J x - target|^2_W`` (Eq. 21, 28).

    ``1/2 x'Px + q'x`` equals ``|J x - target|^2_W - target' W target`` exactly (P = 2 J'WJ,
    q = -2 J'W target); tasks add: ``P = P1 + P2``, ``q = q1 + q2``.

    Args:
      J: (k, n) task Jacobian.
      target: (k,) desired task value.
      weight: (k,) diagonal weights W, or None for ones.

    Returns:
      P: (n, n), q: (n,).

    Single instance; batch with ``jax.vmap``.
    """
    J = jnp.asarray(J)
    target = jnp.asarray(target)
    WJ = J if weight is None else jnp.asarray(weight)[:, None] * J
    return 2.0 * J.T @ WJ, -2.0 * WJ.T @ target


def intersect_bounds(*bounds):
    """Intersect box limits: elementwise max of the lowers and min of the uppers.

    Args:
      *bounds: pairs ``(lower (n,), upper (n,))``, e.g. from position and velocity limits.

    Returns:
      (lower (n,), upper (n,)).

    Single instance; batch with ``jax.vmap``.
    """
    lowers, uppers = zip(*bounds)
    return functools.reduce(jnp.maximum, lowers), functools.reduce(jnp.minimum, uppers)


# --------------------------------------------------------------------------------------------
# Shared evaluation
# --------------------------------------------------------------------------------------------


@highest_precision
def objective(qp: QP, x):
    """``1/2 x'Px + q'x`` with the symmetric part of ``P``.

    Args:
      qp: the problem.
      x: (n,) a point.

    Single instance; batch with ``jax.vmap``.
    """
    return 0.5 * x @ (qp.P @ x) + qp.q @ x


def _violation(v, lo, hi):
    if v.shape[-1] == 0:
        return jnp.zeros((), v.dtype)
    return jnp.max(jnp.maximum(jnp.maximum(lo - v, v - hi), 0.0))


@highest_precision
def residuals(qp: QP, x, y_eq, z, z_ineq):
    """Primal and dual residuals (inf-norms) of a candidate solution, in the original problem.

    Args:
      qp: the problem.
      x: (n,) primal point.
      y_eq: (m,) equality multipliers.
      z: (n,) bound multipliers.
      z_ineq: (p,) inequality-row multipliers.

    Returns:
      (primal, dual): primal is the largest violation of equalities, bounds and inequality
      rows; dual is ``|P x + q + A_eq' y_eq + z + A_ineq' z_ineq|_inf``.

    Single instance; batch with ``jax.vmap``.
    """
    Psym = 0.5 * (qp.P + qp.P.T)
    eq = jnp.max(jnp.abs(qp.A_eq @ x - qp.b_eq), initial=0.0)
    primal = jnp.maximum(eq, jnp.maximum(_violation(x, qp.lower, qp.upper),
                                         _violation(qp.A_ineq @ x, qp.l_ineq, qp.u_ineq)))
    grad = Psym @ x + qp.q + qp.A_eq.T @ y_eq + z + qp.A_ineq.T @ z_ineq
    return primal, jnp.max(jnp.abs(grad))


def _finish(qp: QP, x, y_eq, z, z_ineq, status, iterations, valid) -> QPSolution:
    """The solution record; nothing non-finite leaves the solver (see the module docstring)."""
    finite = (jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(y_eq)) & jnp.all(jnp.isfinite(z))
              & jnp.all(jnp.isfinite(z_ineq)))
    keep = valid & finite
    x, y_eq, z, z_ineq = (jnp.where(keep, a, jnp.zeros_like(a)) for a in (x, y_eq, z, z_ineq))
    claimed = (status == QPStatus.SOLVED) | (status == QPStatus.ALMOST_SOLVED)
    status = jnp.where(valid & ~finite & claimed, QPStatus.NUMERICAL_ERROR,
                       status).astype(jnp.int32)
    # Residuals and objective of invalid data do not exist: inf (the data may hold NaN).
    safe = QP(*(jnp.where(valid, a, jnp.zeros_like(a)) for a in qp))
    primal, dual = residuals(safe, x, y_eq, z, z_ineq)
    inf = jnp.asarray(jnp.inf, x.dtype)
    return QPSolution(
        x=x, y_eq=y_eq, z=z, z_ineq=z_ineq,
        objective=jnp.where(valid, objective(safe, x), inf),
        status=status,
        converged=(status == QPStatus.SOLVED) | (status == QPStatus.ALMOST_SOLVED),
        iterations=iterations.astype(jnp.int32),
        primal_residual=jnp.where(valid, primal, inf), dual_residual=jnp.where(valid, dual, inf),
    )


def _valid_input(qp: QP):
    """Scalar bool: data finite, bounds not NaN and not impossible (lower=+inf, upper=-inf)."""
    ok = jnp.array(True)
    for a in (qp.P, qp.q, qp.A_eq, qp.b_eq, qp.A_ineq):
        ok &= jnp.all(jnp.isfinite(a))
    for lo, hi in ((qp.lower, qp.upper), (qp.l_ineq, qp.u_ineq)):
        ok &= ~jnp.any(jnp.isnan(lo) | jnp.isnan(hi) | (lo == jnp.inf) | (hi == -jnp.inf))
    return ok


# --------------------------------------------------------------------------------------------
# Pure-JAX interior point
# --------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------
# Clarabel through pure_callback
# --------------------------------------------------------------------------------------------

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


# --------------------------------------------------------------------------------------------
# Entry point
# --------------------------------------------------------------------------------------------


def _check_shapes(qp: QP):
    n = np.shape(qp.q)
    if len(n) != 1:
        raise ValueError(f"q: expected shape (n,), got {n}")
    n = n[0]
    m = np.shape(qp.b_eq)
    p = np.shape(qp.l_ineq)
    if len(m) != 1:
        raise ValueError(f"b_eq: expected shape (m,), got {m}")
    if len(p) != 1:
        raise ValueError(f"l_ineq: expected shape (p,), got {p}")
    m, p = m[0], p[0]
    want = {"P": (n, n), "A_eq": (m, n), "lower": (n,), "upper": (n,), "A_ineq": (p, n),
            "u_ineq": (p,)}
    for name, shape in want.items():
        got = tuple(np.shape(getattr(qp, name)))
        if got != shape:
            raise ValueError(f"{name}: expected shape {shape}, got {got}")
    for name in QP._fields:
        if not jnp.issubdtype(jnp.result_type(getattr(qp, name)), jnp.inexact):
            raise ValueError(f"{name}: expected a floating-point array")


@functools.partial(jax.jit, static_argnames=("backend", "settings"))
def _solve(qp: QP, backend: str, settings: QPSettings) -> QPSolution:
    dtype = jnp.result_type(*qp, float)
    qp = QP(*(jnp.asarray(a, dtype) for a in qp))
    if backend == "jax":
        return _solve_jax(qp, settings)
    return _solve_clarabel(qp, settings)


def solve(qp: QP, *, backend: str = "jax", settings: QPSettings = QPSettings()) -> QPSolution:
    """Solve one dense QP; jit- and vmap-compatible for both backends.

    Single instance; batch with ``jax.vmap`` (``jax.vmap(solve)``).

    Args:
      qp: the problem (one instance). Leaves are cast to their common floating dtype.
      backend: ``"jax"`` (pure-JAX interior point) or ``"clarabel"`` (host callback).
      settings: :class:`QPSettings` (static; hashed for the jit cache).

    Returns:
      A :class:`QPSolution`; never raises on bad data: non-finite input gives INVALID_INPUT
      (``x`` zeros, ``objective`` and residuals ``inf``), and no output is NaN.

    Raises:
      ValueError: (eagerly only) inconsistent shapes, naming the argument, or unknown backend.
    """
    check_backend(backend)
    if not isinstance(qp, QP):
        # the house rule (docs/conventions.md): eager fronts raise ValueError naming the argument
        raise ValueError(f"qp: expected a QP, got {type(qp).__name__}")  # noqa: TRY004
    if not is_traced(*qp):
        _check_shapes(qp)
    return _solve(qp, backend, settings)
