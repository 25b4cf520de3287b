"""Eager input validation shared by the public entry points.

Jitted kernels never raise: they return status flags. The eager wrappers call these helpers
first, so that a user who passes a wrong shape or a NaN gets a ``ValueError`` naming the
argument instead of a silent NaN further down.
"""

from __future__ import annotations

import jax
import numpy as np


def is_traced(*values) -> bool:
    """True when any value is a JAX tracer (we are inside jit/vmap/grad)."""
    return any(isinstance(v, jax.core.Tracer) for v in values)


def check_array(name: str, value, *, last_dims: tuple[int, ...] = (), finite: bool = True):
    """Validate one argument eagerly; no-op on tracers.

    Args:
      name: the argument's name, used in the error message.
      value: the array-like to check.
      last_dims: required trailing shape, e.g. ``(3,)`` for points.
      finite: require every entry to be finite.

    Returns:
      ``value`` unchanged.

    Raises:
      ValueError: wrong trailing shape, non-numeric, or non-finite entries.
    """
    if is_traced(value):
        return value
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name}: expected a numeric array, got {type(value).__name__}") from err
    if last_dims:
        n = len(last_dims)
        if arr.ndim < n or tuple(arr.shape[-n:]) != tuple(last_dims):
            raise ValueError(
                f"{name}: expected shape (..., {', '.join(map(str, last_dims))}), got {arr.shape}"
            )
    if finite and not np.all(np.isfinite(arr)):
        bad = int(np.size(arr) - np.count_nonzero(np.isfinite(arr)))
        raise ValueError(f"{name}: {bad} non-finite value(s) (NaN or inf)")
    return value


def check_range(name: str, value, low: float, high: float):
    """Raise ``ValueError`` when any entry of ``value`` lies outside ``[low, high]``."""
    if is_traced(value):
        return value
    arr = np.asarray(value, dtype=float)
    if np.any(arr < low) or np.any(arr > high):
        raise ValueError(
            f"{name}: values must lie in [{low}, {high}], got range "
            f"[{float(np.min(arr)):.6g}, {float(np.max(arr)):.6g}]"
        )
    return value


def bucket_size(n: int) -> int:
    """Padded batch size for a flat batch of ``n``: few distinct sizes, so few compilations.

    Powers of two from 8 to 65536, then multiples of 65536.
    """
    if n <= 8:
        return 8
    if n <= 65536:
        return 1 << (n - 1).bit_length()
    return -(-n // 65536) * 65536


def pad_rows(n_pad: int, *arrays_and_fill):
    """Pad each array's leading axis to ``n_pad`` rows with a fill value.

    Args:
      n_pad: target number of rows.
      *arrays_and_fill: pairs ``(array, fill)``; ``fill`` broadcasts to one row.

    Returns:
      The padded arrays, in order.
    """
    import jax.numpy as jnp

    out = []
    for arr, fill in arrays_and_fill:
        extra = n_pad - arr.shape[0]
        if extra:
            row = jnp.broadcast_to(jnp.asarray(fill, arr.dtype), (extra,) + arr.shape[1:])
            arr = jnp.concatenate([arr, row])
        out.append(arr)
    return out
