"""Rotations (SO(3)) and the first-order orientation DS of the task-space motion (Sec. 6.1).

Conversions between rotation matrices, quaternions and rotation vectors (the exponential and
logarithmic maps), the world-frame orientation error ``log(R* R^T)``, geodesic interpolation
(``slerp``: the rotations' part of Eq. 40's attractor blend) and the orientation DS
``w = k log(R* R^T)`` saturated at ``w_max`` (``orientation_ds``), from which every angular
velocity of Eq. 31's DS (``jaxtoss.motion.ds``, ``jaxtoss.motion.toss_ds``) is built.

Conventions: rotation matrices act on column vectors (world from body); quaternions
``(w, x, y, z)``; radians. Every function is a single-instance pure kernel, jit- and
vmap-safe, float32 and float64 (the computations follow the inputs' dtype); batch with
``jax.vmap``. A rotation error of pi gives a finite output (one of the two opposite vectors).

References:
  M. Bombile, A. Billard, "Bimanual dynamic grabbing and tossing of objects onto a moving
  target", Sec. 6.1 (Eq. 31) and Sec. 6.3 (Eq. 38, 40). [4]: M. Bombile, A. Billard,
  "Dual-arm control for coordinated fast grabbing and tossing of an object", RA-L 2022.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxtoss.motion._vector import _dtype, _norm, _skew, _unit, saturate

__all__ = [
    "matrix_to_quat",
    "matrix_to_rotvec",
    "orientation_ds",
    "quat_to_matrix",
    "rotation_error",
    "rotvec_to_matrix",
    "slerp",
]


def quat_to_matrix(q):
    """Rotation matrix of a quaternion.

    Args:
      q: (4,) quaternion ``(w, x, y, z)``; normalised here (zero gives the identity).

    Returns:
      (3, 3) rotation matrix (world from body).

    Single instance; batch with ``jax.vmap``.
    """
    q = jnp.asarray(q, _dtype(q))
    q = _unit(q, jnp.asarray([1.0, 0.0, 0.0, 0.0], q.dtype))
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)]),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)]),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]),
        ]
    )


def matrix_to_quat(r):
    """Quaternion of a rotation matrix (Shepperd's method: stable for every angle).

    Args:
      r: (3, 3) rotation matrix.

    Returns:
      (4,) unit quaternion ``(w, x, y, z)`` with ``w >= 0``.

    Single instance; batch with ``jax.vmap``.
    """
    r = jnp.asarray(r, _dtype(r))
    r00, r01, r02 = r[0, 0], r[0, 1], r[0, 2]
    r10, r11, r12 = r[1, 0], r[1, 1], r[1, 2]
    r20, r21, r22 = r[2, 0], r[2, 1], r[2, 2]
    tr = r00 + r11 + r22

    def half_sqrt(a):
        return 0.5 * jnp.sqrt(jnp.maximum(a, 1e-12))

    w0 = half_sqrt(1.0 + tr)
    qw = jnp.stack([w0, (r21 - r12) / (4 * w0), (r02 - r20) / (4 * w0), (r10 - r01) / (4 * w0)])
    x0 = half_sqrt(1.0 + r00 - r11 - r22)
    qx = jnp.stack([(r21 - r12) / (4 * x0), x0, (r01 + r10) / (4 * x0), (r02 + r20) / (4 * x0)])
    y0 = half_sqrt(1.0 - r00 + r11 - r22)
    qy = jnp.stack([(r02 - r20) / (4 * y0), (r01 + r10) / (4 * y0), y0, (r12 + r21) / (4 * y0)])
    z0 = half_sqrt(1.0 - r00 - r11 + r22)
    qz = jnp.stack([(r10 - r01) / (4 * z0), (r02 + r20) / (4 * z0), (r12 + r21) / (4 * z0), z0])
    k = jnp.argmax(jnp.stack([tr, r00, r11, r22]))
    q = jnp.stack([qw, qx, qy, qz])[k]
    q = _unit(q, jnp.asarray([1.0, 0.0, 0.0, 0.0], q.dtype))
    return jnp.where(q[0] < 0, -q, q)


def rotvec_to_matrix(v):
    """Exponential map: rotation by the angle ``|v|`` about the axis ``v / |v|``.

    Args:
      v: (3,) rotation vector (axis times angle, rad).

    Returns:
      (3, 3) rotation matrix (Rodrigues' formula, series near 0).

    Single instance; batch with ``jax.vmap``.
    """
    v = jnp.asarray(v, _dtype(v))
    t2 = jnp.sum(v * v)
    small = t2 < 1e-6
    t = jnp.sqrt(jnp.where(small, 1.0, t2))
    a = jnp.where(small, 1.0 - t2 / 6.0, jnp.sin(t) / t)
    b = jnp.where(small, 0.5 - t2 / 24.0, (1.0 - jnp.cos(t)) / jnp.where(small, 1.0, t2))
    k = _skew(v)
    return jnp.eye(3, dtype=v.dtype) + a * k + b * (k @ k)


def matrix_to_rotvec(r):
    """Logarithmic map: the rotation vector (axis times angle in [0, pi]) of a rotation.

    Args:
      r: (3, 3) rotation matrix.

    Returns:
      (3,) rotation vector; at exactly pi one of the two opposite vectors.

    Single instance; batch with ``jax.vmap``.
    """
    q = matrix_to_quat(r)
    w, xyz = q[0], q[1:]
    s = _norm(xyz)
    angle = 2.0 * jnp.arctan2(s, w)
    ratio = jnp.where(s > 1e-7, angle / jnp.where(s > 1e-7, s, 1.0), 2.0 / jnp.maximum(w, 0.5))
    return ratio * xyz


def rotation_error(r, r_des):
    """Orientation error from ``r`` to ``r_des`` as a world-frame rotation vector.

    ``log(r_des r^T)``: the angular velocity ``w = k * rotation_error(r, r_des)`` turns ``r``
    towards ``r_des`` along the geodesic (``dr/dt = [w]_x r``).

    Args:
      r: (3, 3) current rotation.
      r_des: (3, 3) desired rotation.

    Returns:
      (3,) rotation vector (rad).

    Single instance; batch with ``jax.vmap``.
    """
    return matrix_to_rotvec(jnp.asarray(r_des) @ jnp.swapaxes(jnp.asarray(r), -1, -2))


def slerp(r0, r1, t):
    """Geodesic interpolation of rotations: ``r0`` at ``t = 0``, ``r1`` at ``t = 1``.

    Args:
      r0: (3, 3) rotation.
      r1: (3, 3) rotation.
      t: () interpolation parameter.

    Returns:
      (3, 3) ``r0 exp(t log(r0^T r1))``.

    Single instance; batch with ``jax.vmap``.
    """
    r0 = jnp.asarray(r0)
    rel = matrix_to_rotvec(jnp.swapaxes(r0, -1, -2) @ jnp.asarray(r1))
    return r0 @ rotvec_to_matrix(jnp.asarray(t, rel.dtype) * rel)


def orientation_ds(r, r_des, gain, w_max=jnp.inf):
    """First-order orientation DS: ``w = gain * log(r_des r^T)``, saturated at ``w_max``.

    Args:
      r: (3, 3) current rotation.
      r_des: (3, 3) attractor rotation.
      gain: () gain (1/s).
      w_max: () angular speed limit (rad/s).

    Returns:
      (3,) angular velocity, world frame (rad/s).

    Single instance; batch with ``jax.vmap``.
    """
    return saturate(gain * rotation_error(r, r_des), w_max)
