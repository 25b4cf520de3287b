"""Bimanual grasp of a rigid box: grasp matrix G_o and the constraint Jacobians (Eq. 3-5).

The two contact frames are the tool (pad) frames; wrenches and twists are [linear; angular] in
world axes, the twists' linear parts at the tool points. For contacts at ``p_i`` and the object
frame at ``p_o`` (``r_i = p_i - p_o``), each contact's wrench ``F_i = [f_i; tau_i]`` acts on the
object as ``[f_i; tau_i + r_i x f_i]``, so (Eq. 3)

    [f_o; tau_o] = G_o F_e,     G_o = [G_1 G_2],   G_i = [[I, 0], [S(r_i), I]]  (6 x 12),

and, with ``J_e`` the (12, 14) block-diagonal tool Jacobian, the rigid grasp's kinematic
constraints are (Eq. 4)

    J_o = (G_o^+)^T J_e   (6 x 14):  J_o dq = [dx_o; w_o],
    J_c = (I - G_o^+ G_o)^T J_e   (12 x 14):  J_c dq = 0,

with ``G_o^+ = G_o^T (G_o G_o^T)^-1`` (``G_o`` has full row rank: each ``G_i`` is invertible).
``J_e dq = G_o^T [dx_o; w_o]`` is exactly a rigid motion of both tools with the object, so
``J_c dq = 0`` keeps the tools rigidly spaced and ``J_o`` returns the object's twist; these
define the feasible set of Eq. (5) together with the joint limits. ``G_o^+`` and the
Jacobians' products are traced at ``HIGHEST`` precision (``jaxtoss._precision``).

The grasp of a box of size ``(a, b, c)``: the left pad presses the box's +y face and the right
pad its -y face, each pad's z axis pointing into the box and its x axis along the box's x:
in the box frame the left tool is at ``(0, +b/2, 0)`` with axes (x, y, z) = (x_o, z_o, -y_o),
the right one at ``(0, -b/2, 0)`` with (x_o, -z_o, y_o). The object frame is the midpoint of
the two tool points.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxtoss._precision import highest_precision

__all__ = [
    "GRASP_ROTATIONS",
    "box_grasp_poses",
    "grasp_jacobians",
    "grasp_matrix",
    "grasp_pinv",
    "object_pose_from_tools",
    "skew",
]

#: (2, 3, 3) orientation of the left and right tool frames in the box frame.
GRASP_ROTATIONS = np.array(
    [
        [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]],
        [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]],
    ]
)


def skew(v: jax.Array) -> jax.Array:
    """Cross-product matrix: ``skew(v) @ w == cross(v, w)``.

    Single instance; batch with ``jax.vmap``.

    Args:
      v: (3,) vector.

    Returns:
      (3, 3) skew-symmetric matrix.
    """
    z = jnp.zeros((), v.dtype)
    return jnp.array([[z, -v[2], v[1]], [v[2], z, -v[0]], [-v[1], v[0], z]])


def grasp_matrix(p_contacts: jax.Array, p_object: jax.Array) -> jax.Array:
    """Bimanual grasp matrix G_o of Eq. (3).

    Single instance; batch with ``jax.vmap``.

    Args:
      p_contacts: (2, 3) contact (tool) points, left first, world frame.
      p_object: (3,) object frame origin, world frame.

    Returns:
      (6, 12) ``G_o`` mapping the stacked contact wrenches [f_L; tau_L; f_R; tau_R] to the
      object wrench [f_o; tau_o].
    """
    eye = jnp.eye(3, dtype=p_contacts.dtype)
    zero = jnp.zeros((3, 3), p_contacts.dtype)
    blocks = [
        jnp.block([[eye, zero], [skew(p_contacts[i] - p_object), eye]]) for i in range(2)
    ]
    return jnp.concatenate(blocks, axis=1)


@highest_precision
def grasp_pinv(grasp: jax.Array) -> jax.Array:
    """Right pseudo-inverse ``G^+ = G^T (G G^T)^-1`` of a full-row-rank grasp matrix.

    Single instance; batch with ``jax.vmap``.

    Args:
      grasp: (6, 12) grasp matrix.

    Returns:
      (12, 6) ``G^+`` with ``G G^+ = I``.
    """
    return jnp.linalg.solve(grasp @ grasp.T, grasp).T


@highest_precision
def grasp_jacobians(grasp: jax.Array, jac_e: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Object and contact-constraint Jacobians of Eq. (4).

    Single instance; batch with ``jax.vmap``.

    Args:
      grasp: (6, 12) grasp matrix ``G_o``.
      jac_e: (12, n) stacked tool Jacobians ``J_e`` (world frame, [linear; angular] per tool).

    Returns:
      ``(J_o, J_c)``: (6, n) ``(G^+)^T J_e`` and (12, n) ``(I - G^+ G)^T J_e``.
    """
    pinv = grasp_pinv(grasp)
    jac_o = pinv.T @ jac_e
    jac_c = jac_e - grasp.T @ jac_o  # (I - G^+ G)^T J_e = J_e - G^T (G^+)^T J_e
    return jac_o, jac_c


@highest_precision
def object_pose_from_tools(r_tools: jax.Array, p_tools: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Object frame of a bimanual grasp: at the midpoint of the tool points, oriented from the
    left tool through ``GRASP_ROTATIONS``.

    Single instance; batch with ``jax.vmap``.

    Args:
      r_tools: (2, 3, 3) tool orientations, left first.
      p_tools: (2, 3) tool positions.

    Returns:
      ``(R_o, p_o)``: (3, 3) and (3,).
    """
    offset = jnp.asarray(GRASP_ROTATIONS[0], r_tools.dtype)
    return r_tools[0] @ offset.T, 0.5 * (p_tools[0] + p_tools[1])


@highest_precision
def box_grasp_poses(
    r_object: jax.Array, p_object: jax.Array, size: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Tool poses that hold a box on its two y faces (left pad on +y).

    Single instance; batch with ``jax.vmap``.

    Args:
      r_object: (3, 3) box orientation, world frame.
      p_object: (3,) box centre, world frame.
      size: (3,) box edge lengths along its x, y, z axes.

    Returns:
      ``(R, p)``: (2, 3, 3) and (2, 3) tool poses, left first, world frame.
    """
    r_object = jnp.asarray(r_object)
    dtype = r_object.dtype
    half = 0.5 * jnp.asarray(size, dtype)[1]
    offsets = jnp.stack([r_object[:, 1] * half, -r_object[:, 1] * half])
    rots = r_object @ jnp.asarray(GRASP_ROTATIONS, dtype)
    return rots, jnp.asarray(p_object, dtype) + offsets
