"""Eager input validation shared by the public entry points, and the checks every stage repeats.

Jitted kernels never raise: they return status flags. The eager wrappers call these helpers
first, so that a user who passes a wrong shape or a NaN gets a ``ValueError`` naming the
argument instead of a silent NaN further down.

The checks that several stages need are written here once: the QP backend
(``check_backend``), eta as a drag parameter (``check_eta``: finite and non-negative, eager)
and eta within a trained range (``eta_in_range``: traceable, for a status inside jit).
"""

from __future__ import annotations

import math

import jax
import numpy as np

BACKENDS = ("jax", "clarabel")
"""QP backends of ``jaxtoss.planning.qp.solve`` (and every solver built on it)."""

ETA_RANGE_SLACK = 1e-9
"""Absolute slack (1/m) of ``eta_in_range``: an eta at a range end stays in after rounding."""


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


SMALLEST_BUCKET = 8
"""Smallest padded batch of ``bucket_size``."""

LARGEST_POWER_OF_TWO_BUCKET = 65536
"""Above this, ``bucket_size`` pads to multiples of it (at most this many wasted rows)."""


def bucket_size(n: int) -> int:
    """Padded batch size for a flat batch of ``n``: few distinct sizes, so few compilations.

    Powers of two from ``SMALLEST_BUCKET`` to ``LARGEST_POWER_OF_TWO_BUCKET``, then multiples
    of the latter.
    """
    if n <= SMALLEST_BUCKET:
        return SMALLEST_BUCKET
    if n <= LARGEST_POWER_OF_TWO_BUCKET:
        return 1 << (n - 1).bit_length()
    return -(-n // LARGEST_POWER_OF_TWO_BUCKET) * LARGEST_POWER_OF_TWO_BUCKET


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


def check_backend(backend, name: str = "backend") -> str:
    """Raise ``ValueError`` naming ``name`` unless ``backend`` is one of ``BACKENDS``."""
    if backend not in BACKENDS:
        raise ValueError(f"{name}: expected {' or '.join(map(repr, BACKENDS))}, got {backend!r}")
    return backend


def check_eta(eta, name: str = "eta"):
    """Eta (Eq. 8, 1/m) must be finite and non-negative: ``ValueError`` naming ``name`` if not;
    no-op on tracers. Returns ``eta`` unchanged."""
    if is_traced(eta):
        return eta
    check_array(name, eta)
    return check_range(name, eta, 0.0, math.inf)


def eta_in_range(eta, eta_range, slack: float = ETA_RANGE_SLACK):
    """Whether ``eta`` lies in ``eta_range = (low, high)`` up to ``slack`` (traceable: a bool
    array of ``eta``'s shape, for a status inside jit). Broadcasts over leading batch
    dimensions (elementwise)."""
    import jax.numpy as jnp

    lo, hi = eta_range
    eta = jnp.asarray(eta)
    return (eta >= lo - slack) & (eta <= hi + slack)


def check_key(key, name: str = "key"):
    """Raise ``TypeError`` naming ``name`` unless ``key`` is a JAX PRNG key (``jax.random.key``
    or a legacy ``jax.random.PRNGKey``); randomness enters the library only through keys."""
    import jax.numpy as jnp

    typed = isinstance(key, jax.Array) and jnp.issubdtype(key.dtype, jax.dtypes.prng_key)
    legacy = (hasattr(key, "shape") and tuple(key.shape) == (2,)
              and jnp.asarray(key).dtype == jnp.uint32)
    if not (typed or legacy):
        raise TypeError(f"{name}: expected a JAX PRNG key (jax.random.key(seed)), got "
                        f"{type(key).__name__} {key!r}")
    return key
