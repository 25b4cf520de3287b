"""Guarded small-vector helpers of the motion kernels (no equation of their own).

The dtype rule (the computations follow the inputs' dtype, at least float32), the Euclidean
norm and unit vector with zero-safe gradients, the authors' tanh switch, the finiteness guard
and its finite placeholders, the skew matrix, and ``saturate`` (a speed limit that keeps the
direction), shared by ``rotations``, ``ds`` and ``toss_ds`` so that they are written once.
Every function is a single-instance pure kernel, jit- and vmap-safe.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["saturate"]

_TINY = 1e-30  # squared norms below it count as zero (representable in float32)


def _dtype(*xs):
    return jnp.result_type(*[jnp.asarray(x) for x in xs], jnp.float32)


def _norm(v, axis=-1):
    """Euclidean norm with a zero-safe gradient."""
    sq = jnp.sum(v * v, axis=axis)
    safe = jnp.where(sq > _TINY, sq, 1.0)
    return jnp.where(sq > _TINY, jnp.sqrt(safe), 0.0)


def _unit(v, fallback=None):
    """v / |v|, or ``fallback`` (default zeros) where |v| is (almost) zero."""
    n = _norm(v)
    ok = n > 1e-9
    u = v / jnp.where(ok, n, 1.0)[..., None]
    if fallback is None:
        fallback = jnp.zeros_like(v)
    return jnp.where(ok[..., None], u, fallback)


def _sigmoid(z):
    """0.5 (tanh(z) + 1): the authors' smooth switch."""
    return 0.5 * (jnp.tanh(z) + 1.0)


def _finite(*xs):
    ok = jnp.asarray(True)
    for x in xs:
        ok = ok & jnp.all(jnp.isfinite(jnp.asarray(x)))
    return ok


def _clean(x, ok, fill=0.0):
    """x where every input is finite, else a finite placeholder (keeps the kernels NaN-free)."""
    x = jnp.asarray(x)
    return jnp.where(ok, jnp.nan_to_num(x), jnp.asarray(fill, x.dtype))


def _skew(v):
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = jnp.zeros_like(x)
    return jnp.stack(
        [jnp.stack([o, -z, y], -1), jnp.stack([z, o, -x], -1), jnp.stack([-y, x, o], -1)], -2
    )


def saturate(v, limit):
    """Scale ``v`` down (keeping its direction) so that ``|v| <= limit``.

    Args:
      v: (n,) vector.
      limit: () largest norm (``inf``: no limit).

    Returns:
      (n,) ``v * min(1, limit / |v|)``; zeros stay zeros.

    Single instance; batch with ``jax.vmap``.
    """
    v = jnp.asarray(v, _dtype(v))
    limit = jnp.asarray(limit, v.dtype)
    n = _norm(v)
    scale = jnp.where(n > limit, limit / jnp.where(n > 0, n, 1.0), 1.0)
    return v * scale
