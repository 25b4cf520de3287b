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
    A pure-JAX primal-dual interior point method (Mehrotra predictor-corrector), the
    equalities pre-projected by one SVD; vmappable and jit-able (``qp_ipm``).

``backend="clarabel"``
    Clarabel (Goulart & Chen) through ``jax.pure_callback``, callable inside jitted code, its
    CSC patterns and solvers cached (``qp_clarabel``). Not differentiable.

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

Modules: ``qp_problem`` (the problem, settings, statuses, solution and the assembly
helpers), ``qp_ipm`` (the interior point), ``qp_clarabel`` (the Clarabel backend) and this
one, the entry point ``solve``; every name of those modules' ``__all__`` is re-exported here.

References:
  M. Bombile, A. Billard, Sec. 4.3, Eq. 19-29, Algorithm 1 (the QPs this module solves).
  S. Mehrotra, On the implementation of a primal-dual interior point method, SIAM J. Optim.
  2(4), 1992 (predictor-corrector). CVXOPT's ``coneqp`` (initial point). P. Goulart,
  Y. Chen, Clarabel: an interior-point solver for conic programs with quadratic objectives,
  2024 (the reference backend).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxtoss._checks import check_backend, is_traced
from jaxtoss.planning.qp_clarabel import PATTERN_CACHE_SIZE, _solve_clarabel, status_from_clarabel
from jaxtoss.planning.qp_ipm import _solve_jax
from jaxtoss.planning.qp_problem import DTYPE_DEFAULTS as DTYPE_DEFAULTS
from jaxtoss.planning.qp_problem import (
    QP,
    QPSettings,
    QPSolution,
    QPStatus,
    intersect_bounds,
    is_infeasible,
    least_squares,
    make_qp,
    objective,
    residuals,
)
from jaxtoss.status import status_message

__all__ = [
    # the problem, its settings and statuses (qp_problem)
    "QP", "QPSettings", "QPSolution", "QPStatus", "intersect_bounds", "is_infeasible",
    "least_squares", "make_qp", "objective", "residuals",
    # the Clarabel backend (qp_clarabel), the entry point and the status messages
    "PATTERN_CACHE_SIZE", "solve", "status_from_clarabel", "status_message",
]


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
