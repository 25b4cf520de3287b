"""Savitzky-Golay fit: a weighted least-squares polynomial of a window of samples, at one time.

The model-free local fit of the target estimator (``jaxtoss.motion.estimation``): Sec. 7's
"velocity information was estimated using a Savitzky-Golay smoother" (the authors' order-3,
10-frame window of the target position). On a regular window with unit weights it equals
``scipy.signal.savgol_filter``; irregular times and missing samples (zero weights) are exact,
the order dropping to the number of samples less one. The window is centred and scaled to
[-1, 1] so the Gram matrix stays well conditioned; its products are traced at HIGHEST matmul
precision (``jaxtoss._precision``). Single instance; batch with ``jax.vmap``.

References:
  A. Savitzky, M. J. E. Golay, "Smoothing and differentiation of data by simplified least
  squares procedures", Anal. Chem. 36 (1964). M. Bombile, A. Billard, "Bimanual dynamic
  grabbing and tossing of objects onto a moving target", Sec. 7 (sensing).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxtoss._checks import is_traced
from jaxtoss._precision import highest_precision

__all__ = ["savgol_fit"]


@highest_precision
def _savgol_fit(times, values, weights, t_eval, order: int):
    """The kernel of ``savgol_fit`` (same arguments and results; unchecked).

    Single instance; batch with ``jax.vmap``.
    """
    times = jnp.asarray(times)
    values = jnp.asarray(values)
    dtype = values.dtype
    w = jnp.asarray(weights, dtype)
    on = w > 0
    n = jnp.sum(on)
    t_eval = jnp.asarray(t_eval, dtype)
    # Centre and scale the window to [-1, 1] for a well-conditioned Gram matrix.
    t_lo = jnp.min(jnp.where(on, times, jnp.inf))
    t_hi = jnp.max(jnp.where(on, times, -jnp.inf))
    centre = jnp.where(n > 0, 0.5 * (t_lo + t_hi), t_eval)
    half = jnp.where(n > 1, 0.5 * (t_hi - t_lo), 1.0)
    half = jnp.where(half > 0, half, 1.0)
    s = jnp.where(on, (times - centre) / half, 0.0)
    powers = jnp.arange(order + 1)
    vander = s[:, None] ** powers  # (W, k)
    gram = vander.T @ (w[:, None] * vander)
    rhs = vander.T @ (w[:, None] * values)
    keep = powers < n  # order drops to n - 1 with n samples
    both = keep[:, None] & keep[None, :]
    gram = jnp.where(both, gram, jnp.eye(order + 1, dtype=dtype))
    rhs = jnp.where(keep[:, None], rhs, 0.0)
    coef = jnp.linalg.solve(gram, rhs)  # (k, D)
    se = (t_eval - centre) / half
    basis = se ** powers
    dbasis = jnp.where(powers > 0, powers * se ** jnp.maximum(powers - 1, 0), 0.0)
    value = basis @ coef
    deriv = (dbasis @ coef) / half
    return value, deriv


_savgol_fit_jit = jax.jit(_savgol_fit, static_argnames="order")


def savgol_fit(times, values, weights, t_eval, order: int):
    """Savitzky-Golay smoothing: weighted least-squares polynomial of a window, at one time.

    On a regular window with unit weights, the value at the last sample equals
    ``scipy.signal.savgol_filter(values, W, order, mode="interp")[-1]`` and the derivative the
    same with ``deriv=1, delta=dt``. Irregular times and zero weights (missing frames) are
    allowed; with ``n`` positive weights the order drops to ``min(order, n - 1)``.

    Args:
      times: (W,) sample times (s); only those with a positive weight are read.
      values: (W, D) samples.
      weights: (W,) non-negative weights (0: not a sample).
      t_eval: () time at which the polynomial is evaluated.
      order: static polynomial order, >= 0.

    Returns:
      ``(value, derivative)``: (D,) polynomial and its time derivative at ``t_eval``; zeros
      when no weight is positive.

    Raises:
      ValueError: (eagerly) inconsistent shapes or a negative order.

    Single instance; batch with ``jax.vmap``.
    """
    if not isinstance(order, int) or order < 0:
        raise ValueError(f"order: expected an int >= 0, got {order!r}")
    if not is_traced(times, values, weights):
        shapes = [np.shape(a) for a in (times, values, weights)]
        n = shapes[0][0] if len(shapes[0]) == 1 else -1
        if n < 1 or len(shapes[1]) != 2 or shapes[1][0] != n or shapes[2] != (n,):
            raise ValueError("times, values, weights: expected shapes (W,), (W, D), (W,), got "
                             + ", ".join(map(str, shapes)))
    return _savgol_fit_jit(times, values, weights, t_eval, order=order)
