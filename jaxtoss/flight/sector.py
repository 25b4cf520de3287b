"""Landing points of the paper's domain: a spherical sector about +x (Sec. 4.1.2).

The throwing map is learned over relative landing points ``x_l - x_r`` within a reach range
and a cone about the forward direction; ``sample_sector`` draws them from a JAX PRNG key,
uniform in reach or in the sector's volume (the tossable workspace's samples, Sec. 5).

References:
  M. Bombile, A. Billard, Sec. 4.1.2 (the domain of the map), Sec. 5 (the sampled sector).
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["RADIAL_SAMPLINGS", "sample_sector"]

RADIAL_SAMPLINGS = ("uniform", "volume")
"""``sample_sector``'s distributions of the reach: uniform in reach, or in the volume."""


def _require(name, ok, what, value):
    if not ok:
        raise ValueError(f"{name}: expected {what}, got {value!r}")


def sample_sector(key, n: int, reach, half_angle, *, radial: str = "uniform", dtype=None):
    """Relative landing points in a spherical sector about +x (the domain of Sec. 4.1.2).

    Not batched (one draw of ``n`` points).

    Args:
      key: a JAX PRNG key (``jax.random.key``).
      n: number of points.
      reach: ``(low, high)`` distance from the release point (m), ``0 <= low <= high``.
      half_angle: cone half-angle about +x (rad) in ``[0, pi]``; directions are uniform on the
        spherical cap.
      radial: one of ``RADIAL_SAMPLINGS``: ``"uniform"`` in reach (even coverage of short
        tosses) or ``"volume"`` (uniform in the sector's volume).
      dtype: floating dtype of the result; None: float32 (float64 under ``jax_enable_x64``).

    Returns:
      (n, 3) ``jax.Array``.

    Raises:
      ValueError: unknown ``radial``, a negative ``n``, or a bad ``reach`` or ``half_angle``.
    """
    if radial not in RADIAL_SAMPLINGS:
        raise ValueError(f"radial: expected one of {RADIAL_SAMPLINGS}, got {radial!r}")
    _require("n", isinstance(n, int | np.integer) and not isinstance(n, bool) and n >= 0,
             "an int >= 0", n)
    lo, hi = (float(a) for a in reach)
    _require("reach", math.isfinite(hi) and 0.0 <= lo <= hi, "(low, high) with 0 <= low <= high",
             reach)
    _require("half_angle", 0.0 <= float(half_angle) <= math.pi, "an angle in [0, pi]",
             half_angle)
    dtype = jnp.dtype(jnp.result_type(float) if dtype is None else dtype)
    return _sample_sector(key, lo, hi, math.cos(float(half_angle)), n=int(n), radial=radial,
                          dtype=dtype)


@functools.partial(jax.jit, static_argnames=("n", "radial", "dtype"))
def _sample_sector(key, lo, hi, cos_half, *, n, radial, dtype):
    k_r, k_a, k_b = jax.random.split(key, 3)
    u = jax.random.uniform(k_r, (n,), dtype)
    if radial == "volume":
        rho = jnp.cbrt(lo**3 + u * (hi**3 - lo**3))
    else:
        rho = lo + u * (hi - lo)
    a = jnp.arccos(jax.random.uniform(k_a, (n,), dtype, minval=cos_half, maxval=1.0))
    b = jax.random.uniform(k_b, (n,), dtype, minval=0.0, maxval=2.0 * math.pi)
    d = jnp.stack([jnp.cos(a), jnp.sin(a) * jnp.cos(b), jnp.sin(a) * jnp.sin(b)], axis=-1)
    return rho[:, None] * d
