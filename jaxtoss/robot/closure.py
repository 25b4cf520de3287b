"""Position-level closure of the bimanual grasp: the pads' pose error, its Jacobian, the
projection onto the grasp manifold and the measures that say whether a state holds the box.

The velocity-level constraint of the paper (Eq. 4, ``J_c dq = 0``) keeps the pads moving as
one rigid body, but integrating joint velocities that respect it only to first order lets the
configuration drift off the grasp. The grasp of a box of width ``b`` (its y edge, see
``jaxtoss.robot.grasp``) fixes the right pad's pose in the left pad's frame:

    p_R = p_L + b z_L,        R_R = R_L R_rel,     R_rel = G_L^T G_R  (``GRASP_ROTATIONS``),

(the right pad lies a box width along the left pad's normal ``z_L``). The *grasp error* is the
world-frame 6-vector

    e_grasp(q) = [p_R - p_L - b z_L;  log(R_R (R_L R_rel)^T)]        (m; rad, axis-angle)

whose time derivative is ``J_rel dq`` with the *relative Jacobian* (6, 14)

    J_rel = [[-J_vL + b S(z_L) J_wL,  J_vR],
             [-J_wL,                  J_wR]],

exact for the position part and to first order in the error for the rotation part. At
``e_grasp = 0`` its null space is that of ``J_c`` (the rigid motions of both pads), so the
SQP and the controller can impose ``J_rel dq = 0`` and still mean Eq. 4. The box's
orientation is the left pad's through the grasp (``R_O = R_L G_L^T``), with error
``e_O = log(R_O R_O^{d T})`` and Jacobian ``J_wL``.

``project_to_grasp`` moves a configuration back onto the manifold ``{e_grasp = 0}`` (and,
optionally, ``{e_O = 0}``) by damped Gauss-Newton steps of least joint motion; ``grasp_measures``
recomputes, from forward kinematics alone, the pads' distance and relative rotation against the
box and the box's orientation against the requested one.

References:
  M. Bombile, A. Billard, Eq. 3-5 (grasp matrix, ``J_o``, ``J_c``), Eq. 15 (the grasp
  constraint of the feasible release state).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxtoss._precision import highest_precision
from jaxtoss.robot.dual_arm import DualArm, ToolKinematics, dual_tool_kinematics
from jaxtoss.robot.grasp import GRASP_ROTATIONS, box_grasp_poses, skew

__all__ = [
    "DEFAULT_HOLD_POSITION",
    "GRASP_IK_TOL",
    "PAPER_BOX_SIZE",
    "GraspMeasures",
    "default_start",
    "grasp_configuration",
    "box_rotation",
    "grasp_error",
    "grasp_measures",
    "project_to_grasp",
    "relative_jacobian",
    "rotation_angle",
    "rotation_error",
    "tool_pose_ik",
]

#: Damping (m^2, rad^2) of the projection's normal equations: keeps a step finite near a
#: singular configuration without changing a regular one.
PROJECTION_DAMPING = 1e-8
#: Relative weight of a joint the projection step would push through its limit.
BLOCKED_WEIGHT = 1e-4


def rotation_error(r, r_des):
    """Axis-angle vector of ``r r_des^T`` (world frame), smooth at zero.

    Args:
      r: (3, 3) rotation.
      r_des: (3, 3) desired rotation.

    Returns:
      (3,) rotation vector taking ``r_des`` to ``r``.
    """
    m = r @ r_des.T
    w = 0.5 * jnp.stack([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])
    s = jnp.sqrt(jnp.sum(w * w) + jnp.finfo(m.dtype).tiny)
    c = jnp.clip(0.5 * (jnp.trace(m) - 1.0), -1.0, 1.0)
    angle = jnp.arctan2(s, c)
    return w * jnp.where(s > 1e-12, angle / s, 1.0)


def rotation_angle(r, r_des):
    """() angle (rad) between two rotations, in [0, pi], accurate near zero and near pi."""
    m = r @ r_des.T
    w = 0.5 * jnp.stack([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])
    return jnp.arctan2(jnp.linalg.norm(w), 0.5 * (jnp.trace(m) - 1.0))


def _relative_rotation(dtype):
    g = jnp.asarray(GRASP_ROTATIONS, dtype)
    return g[0].T @ g[1]


def box_rotation(r_tools):
    """(3, 3) orientation of the held box from the left pad (``R_L G_L^T``).

    Args:
      r_tools: (2, 3, 3) pad orientations, left first.
    """
    return r_tools[0] @ jnp.asarray(GRASP_ROTATIONS[0], r_tools.dtype).T


def grasp_error(r_tools, p_tools, box_width):
    """(6,) the pads' relative pose error against the grasp of a box (see the module).

    Args:
      r_tools: (2, 3, 3) pad orientations, left first.
      p_tools: (2, 3) pad points.
      box_width: () the box's edge between the pads (m).

    Returns:
      ``[p_R - p_L - b z_L; log(R_R (R_L R_rel)^T)]`` in world axes (m; rad).
    """
    r_rel = _relative_rotation(r_tools.dtype)
    e_p = p_tools[1] - p_tools[0] - box_width * r_tools[0][:, 2]
    e_r = rotation_error(r_tools[1], r_tools[0] @ r_rel)
    return jnp.concatenate([e_p, e_r])


def relative_jacobian(tools: ToolKinematics, box_width):
    """(6, 14) ``J_rel``: the rate of ``grasp_error`` along ``dq`` (see the module).

    Args:
      tools: both pads' kinematics at ``q``.
      box_width: () the box's edge between the pads (m).
    """
    j_l, j_r = tools.jacobian[0], tools.jacobian[1]
    z_l = tools.rotation[0][:, 2]
    top = jnp.concatenate([-j_l[:3] + box_width * (skew(z_l) @ j_l[3:]), j_r[:3]], axis=1)
    bottom = jnp.concatenate([-j_l[3:], j_r[3:]], axis=1)
    return jnp.concatenate([top, bottom], axis=0)


def _constraints(robot, q, box_width, r_des):
    tools = dual_tool_kinematics(robot, q)
    e = grasp_error(tools.rotation, tools.position, box_width)
    jac = relative_jacobian(tools, box_width)
    if r_des is not None:
        e_o = rotation_error(box_rotation(tools.rotation), r_des)
        j_o = jnp.concatenate([tools.jacobian[0][3:], jnp.zeros_like(tools.jacobian[1][3:])],
                              axis=1)
        e, jac = jnp.concatenate([e, e_o]), jnp.concatenate([jac, j_o], axis=0)
    return e, jac


@highest_precision
def project_to_grasp(robot: DualArm, q, box_width, release_orientation=None, *,
                     iterations: int = 2, q_min=None, q_max=None):
    """Move ``q`` onto the grasp manifold by least joint motion (Gauss-Newton).

    Each step solves ``min |dq|^2 s.t. J dq = -e`` (damped normal equations) for the stacked
    grasp error (and box-orientation error when ``release_orientation`` is given); the error
    converges quadratically, so two steps take a drift of centimetres to micrometres. With joint
    limits, a joint the step would push through its limit gets a tiny weight (the other
    joints take the correction) and the result is clipped (a state the clip leaves open then
    fails the measures; it is never silently accepted).

    Single instance; batch with ``jax.vmap``.

    Args:
      robot: the dual arm.
      q: (14,) joint angles, left arm first.
      box_width: () the box's edge between the pads (m).
      release_orientation: (3, 3) box orientation to impose too; None: grasp only.
      iterations: static number of Gauss-Newton steps.
      q_min, q_max: (14,) joint limits to clip to; None: no clipping.

    Returns:
      (14,) the projected configuration.
    """
    def weighted_step(e, jac, w):
        wj = w[:, None] * jac.T
        gram = jac @ wj + PROJECTION_DAMPING * jnp.eye(jac.shape[0], dtype=jac.dtype)
        return -wj @ jnp.linalg.solve(gram, e)

    def step(_, q):
        e, jac = _constraints(robot, q, box_width, release_orientation)
        ones = jnp.ones(q.shape, q.dtype)
        dq = weighted_step(e, jac, ones)
        if q_min is not None:
            # Joints the step would push through a limit hardly move; the others take the
            # correction (14 joints against 6-9 constraints), then the result is clipped.
            blocked = (q + dq < q_min) | (q + dq > q_max)
            dq = weighted_step(e, jac, jnp.where(blocked, BLOCKED_WEIGHT, ones))
            return jnp.clip(q + dq, q_min, q_max)
        return q + dq

    return jax.lax.fori_loop(0, iterations, step, q)


class GraspMeasures(NamedTuple):
    """How well a configuration holds the box, from forward kinematics alone.

    Attributes:
      pad_distance_error: () ``|p_R - p_L| - b`` (m; positive: the pads are too far apart).
      pad_rotation_error: () angle between the pads' relative rotation and the grasp's (rad).
      pad_offset_error: () norm of the position part of ``grasp_error`` (m): distance plus
        sliding of one pad along the other's face.
      orientation_error: () angle between the box's orientation and the requested one (rad).
      rotation: (3, 3) the box's orientation.
      position: (3,) the box's centre (midpoint of the pads).
    """

    pad_distance_error: jax.Array
    pad_rotation_error: jax.Array
    pad_offset_error: jax.Array
    orientation_error: jax.Array
    rotation: jax.Array
    position: jax.Array


@highest_precision
def grasp_measures(tools: ToolKinematics, box_width, release_orientation) -> GraspMeasures:
    """The closure of the grasp and the box's orientation at one configuration.

    Single instance; batch with ``jax.vmap``.

    Args:
      tools: both pads' kinematics (``dual_tool_kinematics(robot, q)``).
      box_width: () the box's edge between the pads (m).
      release_orientation: (3, 3) requested box orientation.
    """
    r, p = tools.rotation, tools.position
    r_rel = _relative_rotation(r.dtype)
    r_box = box_rotation(r)
    return GraspMeasures(
        pad_distance_error=jnp.linalg.norm(p[1] - p[0]) - box_width,
        pad_rotation_error=rotation_angle(r[1], r[0] @ r_rel),
        pad_offset_error=jnp.linalg.norm(p[1] - p[0] - box_width * r[0][:, 2]),
        orientation_error=rotation_angle(r_box, release_orientation),
        rotation=r_box,
        position=0.5 * (p[0] + p[1]),
    )


# --------------------------------------------------------------------------------------------
# Configurations that hold the box (inverse kinematics of the grasp).

#: Largest pose error (m or rad) of a grasp IK solution that counts as holding the box. The
#: Gauss-Newton iteration converges to the float32 rounding floor (~1e-6); a residual above
#: this means the pose is out of reach.
GRASP_IK_TOL = 1e-4

#: The paper's box (``reference/setup.md``: 0.26 m cube) and where the default start holds it.
PAPER_BOX_SIZE = (0.26, 0.26, 0.26)
DEFAULT_HOLD_POSITION = (0.45, 0.0, 0.35)

# Elbows bent in front of the robot: a guess from which the grasp IK reaches the box.
_Q_GUESS = (0.6, 0.6, 0.0, -1.6, 0.0, 0.9, 0.0, -0.6, 0.6, 0.0, -1.6, 0.0, 0.9, 0.0)
_IK_STEP = 0.3  # rad, largest joint change of one IK step
_IK_DAMPING = 1e-4


@highest_precision
def tool_pose_ik(robot: DualArm, r_des, p_des, q_guess=None, iterations: int = 100):
    """Joint configuration that puts both pads at given poses (damped least-squares IK).

    Single instance; batch with ``jax.vmap``.

    Args:
      robot: the dual arm.
      r_des: (2, 3, 3) pad orientations, left first (world frame).
      p_des: (2, 3) pad points.
      q_guess: (14,) initial guess; elbows bent in front by default.
      iterations: static Gauss-Newton iterations.

    Returns:
      ``(q (14,), residual ())``: the configuration (within the joint limits) and the largest
      remaining pose error of either pad (m or rad).
    """
    dtype = jnp.result_type(jnp.asarray(p_des), jnp.float32)
    r_des, p_des = jnp.asarray(r_des, dtype), jnp.asarray(p_des, dtype)
    q = jnp.asarray(_Q_GUESS if q_guess is None else q_guess, dtype)
    lo = jnp.concatenate([jnp.asarray(a.q_min, dtype) for a in robot.arms])
    hi = jnp.concatenate([jnp.asarray(a.q_max, dtype) for a in robot.arms])

    def error(q):
        tk = dual_tool_kinematics(robot, q)
        e_p = tk.position - p_des
        e_r = jax.vmap(rotation_error)(tk.rotation, r_des)
        return jnp.concatenate([e_p[0], e_r[0], e_p[1], e_r[1]])

    def step(_, q):
        e, jac = error(q), jax.jacfwd(error)(q)
        dq = jnp.linalg.solve(jac.T @ jac + _IK_DAMPING * jnp.eye(14, dtype=dtype), -jac.T @ e)
        return jnp.clip(q + jnp.clip(dq, -_IK_STEP, _IK_STEP), lo, hi)

    q = jax.lax.fori_loop(0, iterations, step, q)
    return q, jnp.max(jnp.abs(error(q)))


def grasp_configuration(robot: DualArm, object_position, object_rotation=None,
                        box_size=PAPER_BOX_SIZE, q_guess=None, iterations: int = 100):
    """Joint configuration whose pads hold a box at a pose (``tool_pose_ik``).

    Both pads are driven to the poses of ``jaxtoss.robot.box_grasp_poses``, so at convergence
    the grasp is closed exactly (``grasp_error`` = 0) and the box has the requested pose.

    Single instance; batch with ``jax.vmap``.

    Args:
      robot: the dual arm.
      object_position: (3,) box centre (world frame).
      object_rotation: (3, 3) box orientation; identity by default.
      box_size: (3,) box edge lengths (the pads press the y faces).
      q_guess: (14,) initial guess; elbows bent in front by default.
      iterations: static Gauss-Newton iterations.

    Returns:
      ``(q (14,), residual ())`` as ``tool_pose_ik``.
    """
    dtype = jnp.result_type(jnp.asarray(object_position), jnp.float32)
    p_o = jnp.asarray(object_position, dtype)
    r_o = (jnp.eye(3, dtype=dtype) if object_rotation is None
           else jnp.asarray(object_rotation, dtype))
    r_des, p_des = box_grasp_poses(r_o, p_o, jnp.asarray(box_size, dtype))
    return tool_pose_ik(robot, r_des, p_des, q_guess, iterations)


_grasp_configuration_jit = jax.jit(grasp_configuration, static_argnames=("iterations",))


def default_start(robot: DualArm | None = None, box_size=PAPER_BOX_SIZE) -> np.ndarray:
    """(14,) the release solver's default start: the pads hold the box centred at
    ``DEFAULT_HOLD_POSITION`` (0.45, 0, 0.35), level.

    Raises:
      RuntimeError: the grasp IK did not reach the box (residual above ``GRASP_IK_TOL``).
    """
    size = tuple(float(s) for s in np.broadcast_to(np.asarray(box_size, float), (3,)))
    q, res = _default_start(robot if robot is not None else None, size,
                            bool(jax.config.jax_enable_x64))
    if not res < GRASP_IK_TOL:
        raise RuntimeError(f"default_start: grasp IK residual {res:.2e} m/rad "
                           f"(the box {size} cannot be held at {DEFAULT_HOLD_POSITION})")
    return q.copy()


@functools.lru_cache(maxsize=16)
def _default_start_cached(robot_key, size, x64):
    robot = _shipped_robot() if robot_key is None else robot_key
    q, res = _grasp_configuration_jit(robot, jnp.asarray(DEFAULT_HOLD_POSITION),
                                      box_size=jnp.asarray(size))
    return np.asarray(q), float(res)


def _default_start(robot, size, x64):
    if robot is None:
        return _default_start_cached(None, size, x64)
    try:
        return _default_start_cached(robot, size, x64)
    except TypeError:  # an unhashable robot (arrays inside): no cache
        return _default_start_cached.__wrapped__(robot, size, x64)


@functools.lru_cache(maxsize=1)
def _shipped_robot() -> DualArm:
    return DualArm.default()
