"""The dense QP of the release-state SQP (Sec. 4.3, Eq. 21-26): problem, settings, statuses.

The problem ``QP`` (``min 1/2 x'Px + q'x`` s.t. ``A_eq x = b_eq`` (the grasp rows
``J_c ddq = -J_c dq``, Eq. 23), ``lower <= x <= upper`` (joint limits, Eq. 24-26),
``l_ineq <= A_ineq x <= u_ineq``), built separately from its solution (mink style): tasks
contribute ``(P, q)`` through ``least_squares`` (Eq. 21, 28), limits contribute bounds
(``intersect_bounds``), ``make_qp`` fills what is missing. The settings ``QPSettings`` (with
the dtype-dependent tolerances ``DTYPE_DEFAULTS``), the statuses ``QPStatus`` (codes 701-799),
the result ``QPSolution``, and what both solvers share: ``objective``, ``residuals`` (in the
original problem, with the multiplier convention of ``jaxtoss.planning.qp``), the finiteness
check of the data and the record every solve returns (nothing non-finite leaves a solver).
The solvers are ``qp_ipm`` (pure JAX) and ``qp_clarabel``; the entry point ``qp.solve``.

Single instance; batch with ``jax.vmap``. Products are traced at ``HIGHEST``
(``jaxtoss._precision``).

References:
  M. Bombile, A. Billard, Sec. 4.3, Eq. 19-29, Algorithm 1 (the QPs this module solves).
"""

from __future__ import annotations

import dataclasses
import enum
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxtoss._precision import highest_precision
from jaxtoss.status import register

__all__ = [
    "DTYPE_DEFAULTS",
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
