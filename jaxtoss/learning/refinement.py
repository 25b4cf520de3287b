"""Refinement of a release velocity through the differentiable rollout (Eq. 8, Sec. 4.1).

``refine`` corrects a velocity (e.g. ``ThrowingMap.predict``, Eq. 9 / 43) by Newton steps on
the landing error through the differentiable rollout ``jaxtoss.flight.projectile.landing``
(the exact flight model, Eq. 8), so that the release lands within 1 mm. ``refine`` traces its
products at ``HIGHEST`` precision (``jaxtoss._precision``), whatever the caller set.

Conventions (``docs/conventions.md``): ``refine`` broadcasts over leading batch dimensions
through ``jaxtoss._batching.broadcast_apply`` over a single-target kernel; settings are
keyword arguments whose defaults are the named constants of this module. Where a target is
not reached, the landing error is ``inf``, never NaN; the flag says which.

References:
  M. Bombile, A. Billard, "Bimanual dynamic grabbing and tossing of objects onto a moving
  target", Eq. 8 (flight with drag), Sec. 4.1 (the release velocity it corrects).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxtoss._batching import broadcast_apply
from jaxtoss._checks import check_array
from jaxtoss._precision import highest_precision
from jaxtoss.flight.projectile import DEFAULT_MAX_TIME, DEFAULT_STEP, GRAVITY, landing
from jaxtoss.learning.throwing_features import _PAD_POINT

__all__ = ["REFINE_MAX_ITERATIONS", "REFINE_TOL", "RefineResult", "refine"]

REFINE_MAX_ITERATIONS = 3
"""``refine``'s default budget of Newton steps (each one rollout with 2 or 3 tangents)."""

REFINE_TOL = 1e-3
"""``refine``'s default landing error (m) below which a release counts as converged."""

_REFINE_REG = 1e-12
"""Relative Tikhonov term of ``refine``'s 2 x 2 solves (singular Jacobians stay solvable)."""

_REFINE_LIFT = 0.03
"""A velocity below the target plane gets ``v_z`` raised by this fraction of its speed ..."""

_REFINE_LIFT_MARGIN = 1.05
"""... and to at least this factor times the drag-free vertical speed that reaches the plane."""

_REFINE_BACKTRACK = 0.5
"""A rejected Newton step halves the next one."""


# --------------------------------------------------------------------------------------------
# Refinement through the differentiable rollout


class RefineResult(NamedTuple):
    """Result of ``refine``.

    Attributes:
      velocity: (..., 3) corrected release velocity (m/s).
      landing_error: (...,) distance from the landing point to the target (m); inf where the
        target plane is not reached.
      converged: (...,) bool, ``landing_error <= tol``.
    """

    velocity: jax.Array
    landing_error: jax.Array
    converged: jax.Array


def refine(relative_landing, eta, velocity, *, max_iterations: int = REFINE_MAX_ITERATIONS,
           tol: float = REFINE_TOL, mode: str = "horizontal", step: float = DEFAULT_STEP,
           max_time: float = DEFAULT_MAX_TIME) -> RefineResult:
    """Newton steps on the landing error through the differentiable rollout (Eq. 8).

    Broadcasts over leading batch dimensions (a single-target kernel under
    ``jaxtoss._batching.broadcast_apply``); jit/vmap compatible.

    The release is at the origin, the target at ``relative_landing``; the landing point is where
    the flight first descends through the target's plane (``projectile.landing``), and ``e`` is
    its horizontal error (2 equations). ``J = d e / d v`` comes from forward-mode autodiff of
    the rollout. Two updates:

    * ``mode="horizontal"`` (default): solve the 2 x 2 system for ``(v_x, v_y)`` with ``v_z``
      fixed. The flight time to the plane is set mostly by ``v_z``, so the horizontal landing
      point is nearly linear in ``(v_x, v_y)``: well conditioned even for steep throws whose
      apex barely clears the target plane, where changing ``v_z`` moves the landing point
      violently (or loses the plane altogether).
    * ``mode="least_norm"``: the least-norm full-velocity step ``dv = -J^T (J J^T)^-1 e``.

    A step is accepted only when the flight still reaches the plane and the error decreases;
    otherwise its length is halved for the next iteration. A velocity that does not reach the
    plane at all gets ``v_z <- max(v_z + 0.03 |v|, 1.05 sqrt(2 g z))`` per iteration until it
    does (``_REFINE_LIFT``, ``_REFINE_LIFT_MARGIN``). The steps stop as soon as the landing
    error is at most ``tol`` (or after ``max_iterations``).

    Args:
      relative_landing: (..., 3) target relative to the release point (m).
      eta: (...,) drag parameter (1/m).
      velocity: (..., 3) initial release velocity, e.g. ``ThrowingMap.predict`` (m/s).
      max_iterations: static budget of Newton steps (each costs one rollout with 2 or 3
        tangents).
      tol: landing error (m) at which a target counts as converged.
      mode: static, ``"horizontal"`` or ``"least_norm"``.
      step, max_time: rollout settings of ``projectile.landing``.

    Returns:
      ``RefineResult`` with the broadcast batch shape.

    Raises:
      ValueError: in eager mode, wrong shapes, non-finite values, an unknown ``mode`` or a
        ``max_iterations`` below 0.
    """
    if mode not in ("horizontal", "least_norm"):
        raise ValueError(f"mode: expected 'horizontal' or 'least_norm', got {mode!r}")
    if not (isinstance(max_iterations, int | np.integer) and max_iterations >= 0):
        raise ValueError(f"max_iterations: expected an int >= 0, got {max_iterations!r}")
    check_array("relative_landing", relative_landing, last_dims=(3,))
    check_array("velocity", velocity, last_dims=(3,))
    check_array("eta", eta)
    x, v, e = (jnp.asarray(a) for a in (relative_landing, velocity, eta))
    dtype = jnp.result_type(x, v, e, jnp.float32)
    kernel = functools.partial(_refine_kernel, max_iterations=int(max_iterations),
                               n_free=2 if mode == "horizontal" else 3, step=step,
                               max_time=max_time)
    args = (x.astype(dtype), e.astype(dtype), v.astype(dtype), jnp.asarray(tol, dtype))
    return broadcast_apply(kernel, args, (1, 0, 1, 0), fills=(_PAD_POINT, 0.0, (2.5, 0.0, 2.5),
                                                              REFINE_TOL))


@highest_precision
def _landing_with_jacobian(x, eta, v, n_free, step, max_time):
    """One target x (3,), eta (), velocity v (3,) -> horizontal error (2,), its Jacobian with
    respect to the first ``n_free`` velocity components (2, n_free), reached ()."""

    def land(v_free):
        lnd = landing(jnp.zeros_like(x), v.at[:n_free].set(v_free), eta, x[2], step=step,
                      max_time=max_time, early_exit=True)
        return lnd.position[:2] - x[:2], lnd.reached

    err, jac, reached = _value_jac_aux(land, v[:n_free])
    return jnp.where(reached, err, 0.0), jnp.where(reached, jac, 0.0), reached


def _value_jac_aux(fn, x):
    """``(fn(x)[0], d fn(x)[0] / dx, fn(x)[1])`` by forward mode (one pass)."""
    def with_value(x):
        value, aux = fn(x)
        return value, (value, aux)

    jac, (value, aux) = jax.jacfwd(with_value, has_aux=True)(x)
    return value, jac, aux


@functools.partial(jax.jit, static_argnames=("max_iterations", "n_free", "step", "max_time"))
@highest_precision
def _refine_kernel(x, eta, v, tol, *, max_iterations, n_free, step, max_time):
    """One target: x (3,), eta (), v (3,), tol () -> ``RefineResult`` of one release."""
    err, jac, reached = _landing_with_jacobian(x, eta, v, n_free, step, max_time)
    dist = jnp.where(reached, jnp.linalg.norm(err), jnp.inf)
    eye2 = jnp.eye(2, dtype=v.dtype)

    def cond(carry):
        _, _, _, reached, dist, _, it = carry
        return (it < max_iterations) & ~(reached & (dist <= tol))

    def body(carry):
        v, err, jac, reached, dist, lam, it = carry
        if n_free == 2:  # J (2 x 2) d(v_x, v_y) = -e
            a = jac + _REFINE_REG * eye2 * jnp.max(jnp.abs(jac))
            dv = jnp.concatenate([-jnp.linalg.solve(a, err), jnp.zeros_like(err[:1])])
        else:  # least norm: dv = -J^T (J J^T)^-1 e
            jjt = jac @ jac.T
            jjt = jjt + _REFINE_REG * eye2 * jnp.trace(jjt)
            dv = -jac.T @ jnp.linalg.solve(jjt, err)
        dv = jnp.where(jnp.all(jnp.isfinite(dv)), dv, 0.0)
        # Below the plane: at least the drag-free vertical speed that reaches it, with margin.
        vz_min = _REFINE_LIFT_MARGIN * jnp.sqrt(2.0 * GRAVITY * jnp.maximum(x[2], 0.0))
        vz_lift = jnp.maximum(v[2] + _REFINE_LIFT * jnp.linalg.norm(v), vz_min)
        cand = jnp.where(reached, v + lam * dv, v.at[2].set(vz_lift))
        c_err, c_jac, c_reached = _landing_with_jacobian(x, eta, cand, n_free, step, max_time)
        c_dist = jnp.where(c_reached, jnp.linalg.norm(c_err), jnp.inf)
        take = c_reached & ((c_dist < dist) | ~reached)
        grow = (~reached) & (~c_reached)  # still below the plane: keep lifting

        def keep(a, b):
            return jnp.where(take, a, b)

        v_next = jnp.where(grow, cand, keep(cand, v))
        return (v_next, keep(c_err, err), keep(c_jac, jac), take | reached,
                keep(c_dist, dist), jnp.where(take | grow, 1.0, _REFINE_BACKTRACK * lam), it + 1)

    carry = (v, err, jac, reached, dist, jnp.ones((), v.dtype), jnp.zeros((), jnp.int32))
    v, _, _, reached, dist, _, _ = jax.lax.while_loop(cond, body, carry)
    return RefineResult(v, dist, reached & (dist <= tol))
