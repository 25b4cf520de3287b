"""The throwing map's GMR coordinates (Sec. 4.1, Eq. 8, 12, Fig. 4): features and targets.

The coordinate changes between a landing point ``x_bar`` relative to the release point, the drag
parameter ``eta`` and the release velocity on one side, and the GMR inputs and outputs of the
inverse throwing map (``jaxtoss.learning.throwing_map_model``) on the other; all exact and
differentiable.

Three parameterisations of the regression are implemented (``PARAMETERISATIONS``); the
comparison is in ``docs/throwing_map.md``:

* ``"cartesian"``: the paper's model, GMR input ``(x, y, z, eta)``, output ``(v_x, v_y, v_z)``.
* ``"planar"``: the planar reduction of Fig. 4, input ``(r, z, eta)`` with
  ``r = |(x, y)|``, output ``(theta, speed)``; the velocity is rebuilt in 3-D with the azimuth
  ``phi = atan2(y, x)``: ``v = speed (cos theta cos phi, cos theta sin phi, sin theta)``.
* ``"similarity"`` (the shipped model): the planar reduction with the scaling of Eq. 8.
  Writing lengths in units of the reach ``rho = |x_bar|`` and times in units of
  ``sqrt(rho / g)`` turns Eq. 8 into ``dv'/dt' = -e_z - (eta rho) |v'| v'``: the
  dimensionless minimum-speed solution depends only on the elevation
  ``alpha = atan2(z, r)`` and the drag number ``s = eta rho``. The GMR input is therefore
  ``(alpha, s)`` (two dimensions instead of three or four) and the outputs are the corrections
  to the drag-free optimum of Eq. 12, which in these variables reads
  ``speed^2 = g (rho + z)`` and ``theta = pi / 4 + alpha / 2``::

      u     = log(speed^2 / (g (rho + z)))          (0 without drag)
      delta = theta - (pi / 4 + alpha / 2)          (0 without drag)

  Both are smooth, small, and vanish on the line ``s = 0``; the release velocity is rebuilt
  from them exactly (azimuth as in ``"planar"``).

Conventions (``docs/conventions.md``): ``features`` and ``targets`` broadcast over leading
batch dimensions through ``jaxtoss._batching.broadcast_apply`` over single-point kernels.

References:
  M. Bombile, A. Billard, "Bimanual dynamic grabbing and tossing of objects onto a moving
  target", Sec. 4.1 (Eq. 8, 12, Fig. 4).
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp

from jaxtoss._batching import broadcast_apply
from jaxtoss.flight.projectile import GRAVITY

__all__ = ["PARAMETERISATIONS", "features", "targets"]

PARAMETERISATIONS = ("similarity", "planar", "cartesian")
"""GMR parameterisations: see the module docstring."""

_TINY = 1e-30
"""Floor of squared lengths under a square root or in a denominator (finite at the origin)."""

_N_IN = {"similarity": 2, "planar": 3, "cartesian": 4}
_N_OUT = {"similarity": 2, "planar": 2, "cartesian": 3}


# --------------------------------------------------------------------------------------------
# Coordinate changes (one point; vmapped at the edge)


def _safe_sqrt(a, floor=_TINY):
    return jnp.sqrt(jnp.maximum(a, floor))


def _polar(x):
    """x: (3,) -> (rho, r, z, alpha, phi), finite for every finite x."""
    r = _safe_sqrt(x[0] ** 2 + x[1] ** 2)
    rho = _safe_sqrt(x[0] ** 2 + x[1] ** 2 + x[2] ** 2)
    return rho, r, x[2], jnp.arctan2(x[2], r), jnp.arctan2(x[1], x[0])


def _features_one(parameterisation, x, eta):
    """x: (3,), eta: () -> (D_in,) raw GMR input."""
    rho, r, z, alpha, _ = _polar(x)
    if parameterisation == "similarity":
        return jnp.stack([alpha, eta * rho])
    if parameterisation == "planar":
        return jnp.stack([r, z, eta])
    return jnp.concatenate([x, eta[None]])


def _targets_one(parameterisation, x, eta, v):
    """x: (3,), eta: (), v: (3,) release velocity -> (D_out,) raw GMR output."""
    if parameterisation == "cartesian":
        return v
    speed = jnp.linalg.norm(v)
    theta = jnp.arctan2(v[2], jnp.hypot(v[0], v[1]))
    if parameterisation == "planar":
        return jnp.stack([theta, speed])
    rho, _, z, alpha, _ = _polar(x)
    u = jnp.log(speed**2 / (GRAVITY * (rho + z)))
    return jnp.stack([u, theta - (0.25 * math.pi + 0.5 * alpha)])


def _decode_one(parameterisation, x, y):
    """x: (3,), y: (D_out,) raw GMR output -> (3,) release velocity."""
    if parameterisation == "cartesian":
        return y
    rho, _, z, alpha, phi = _polar(x)
    if parameterisation == "planar":
        theta, speed = y[0], y[1]
    else:
        speed = _safe_sqrt(GRAVITY * (rho + z)) * jnp.exp(0.5 * y[0])
        theta = 0.25 * math.pi + 0.5 * alpha + y[1]
    c = jnp.cos(theta)
    return speed * jnp.stack([c * jnp.cos(phi), c * jnp.sin(phi), jnp.sin(theta)])


def features(parameterisation: str, relative_landing, eta) -> jax.Array:
    """GMR input of a parameterisation.

    Broadcasts over leading batch dimensions.

    Args:
      parameterisation: one of ``PARAMETERISATIONS``.
      relative_landing: (..., 3) landing point relative to the release point (m).
      eta: (...,) drag parameter (1/m).

    Returns:
      (..., D_in) raw (unstandardised) GMR inputs.
    """
    _check_parameterisation(parameterisation)
    x, eta = _as_arrays(relative_landing, eta)
    kernel = jax.jit(functools.partial(_features_one, parameterisation))
    return broadcast_apply(kernel, (x, eta), (1, 0))


def targets(parameterisation: str, relative_landing, eta, velocity) -> jax.Array:
    """GMR output of a parameterisation (what the training data become).

    Broadcasts over leading batch dimensions.

    Args:
      parameterisation: one of ``PARAMETERISATIONS``.
      relative_landing: (..., 3) landing points (m).
      eta: (...,) drag parameter (1/m).
      velocity: (..., 3) minimum-speed release velocities (m/s).

    Returns:
      (..., D_out) raw GMR outputs.
    """
    _check_parameterisation(parameterisation)
    x, eta = _as_arrays(relative_landing, eta)
    kernel = jax.jit(functools.partial(_targets_one, parameterisation))
    return broadcast_apply(kernel, (x, eta, jnp.asarray(velocity, x.dtype)), (1, 0, 1),
                           fills=(_PAD_POINT, 0.0, _PAD_POINT))



def _check_parameterisation(p):
    if p not in PARAMETERISATIONS:
        raise ValueError(f"parameterisation: expected one of {PARAMETERISATIONS}, got {p!r}")


def _as_arrays(relative_landing, eta):
    """The query's arrays in their common dtype: promotion of the inputs, at least float32."""
    x = jnp.asarray(relative_landing)
    e = jnp.asarray(eta)
    dtype = jnp.result_type(x, e, jnp.float32)
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.result_type(float)
    return x.astype(dtype), e.astype(dtype)


_PAD_POINT = (1.0, 0.0, 0.0)
"""A padding row's landing point (in the domain of every trained map: 1 m along +x)."""
