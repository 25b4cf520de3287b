"""The checks of a release state (Sec. 4.2, Eq. 15-17): ``check_release`` and ``ReleaseCheck``.

Feasibility is decided by ``check_release`` from forward kinematics of the returned ``(q, dq)``
alone, independently of the solver's internals: joint limits, the pads' distance (within
``grasp_distance_tol`` of the box width) and relative rotation (``grasp_rotation_tol``), the box
orientation (``orientation_tol``), its spin (``max_release_spin``), the velocity-level grasp
``|J_c dq|`` (``grasp_tol``) and the exact landing (``landing_tol``); the status names the first
check that failed.

The checks use nothing of the solver (``jaxtoss.planning.release``): only the robot's limits,
the grasp kinematics (Eq. 3-5, ``jaxtoss.robot``) and the exact free flight
(``jaxtoss.flight.projectile``, Eq. 6-8). Single instance (``_check_kernel``); batch with
``jax.vmap``.

References:
  M. Bombile, A. Billard, Sec. 4.2-4.4, Eq. 14-29, Algorithm 1.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxtoss._checks import check_array
from jaxtoss._precision import highest_precision
from jaxtoss.flight import projectile
from jaxtoss.planning.release_config import ReleaseConfig, ReleaseStatus
from jaxtoss.robot import DualArm, dual_grasp_kinematics
from jaxtoss.robot.closure import PAPER_BOX_SIZE, grasp_measures

__all__ = ["ReleaseCheck", "check_release"]


class ReleaseCheck(NamedTuple):
    """The checks of a release state, recomputed from ``(q, dq)`` by forward kinematics.

    Attributes:
      limits: () bool: joint positions and velocities within their limits.
      grasp_velocity_error: () ``|J_c dq|_inf`` (m/s; Eq. 4, the velocity-level grasp).
      pad_distance_error: () ``|p_R - p_L| - box width`` (m; positive: pads too far apart).
      pad_rotation_error: () angle of the pads' relative rotation from the grasp's (rad).
      orientation_error: () angle of the box from the requested release orientation (rad).
      spin: () the box's angular speed ``|J_w dq|`` (rad/s).
      landing_error: () distance of the exact landing point from the target (m); inf when the
        flight never comes down to the target's height.
      status: () int32 ``ReleaseStatus``: OK, or the first failed check in the order above
        (landing last: ``NO_FEASIBLE_VELOCITY``).
      feasible: () bool: every check passed.
    """

    limits: jax.Array
    grasp_velocity_error: jax.Array
    pad_distance_error: jax.Array
    pad_rotation_error: jax.Array
    orientation_error: jax.Array
    spin: jax.Array
    landing_error: jax.Array
    status: jax.Array
    feasible: jax.Array


# --------------------------------------------------------------------------------------------
# The checks of a release state.


def _stacked(robot: DualArm, name: str, dtype):
    """(14,) a per-arm limit vector, left arm first (traceable)."""
    return jnp.concatenate([jnp.asarray(getattr(a, name), dtype) for a in robot.arms])


def _landing_error(position, velocity, eta, target):
    """Exact landing error (m) of a release, inf where the flight misses the target's plane."""
    land = projectile.landing(position, velocity, eta, target[2], early_exit=True)
    err = jnp.linalg.norm(land.position - target)
    return jnp.where(land.reached, err, jnp.asarray(jnp.inf, err.dtype))


def _limits_hold(robot, q, dq):
    dtype = q.dtype
    q_min, q_max = _stacked(robot, "q_min", dtype), _stacked(robot, "q_max", dtype)
    dq_max = _stacked(robot, "dq_max", dtype)
    return (jnp.all(q >= q_min - 1e-6) & jnp.all(q <= q_max + 1e-6)
            & jnp.all(jnp.abs(dq) <= dq_max * (1 + 1e-5) + 1e-6))


def _checks(gk, q, dq, landing_error, box_width, r_des, robot, cfg: ReleaseConfig):
    """``ReleaseCheck`` from the grasp kinematics ``gk`` at ``q`` and a landing error."""
    m = grasp_measures(gk.tools, box_width, r_des)
    limits = _limits_hold(robot, q, dq)
    grasp_vel = jnp.max(jnp.abs(gk.jac_c @ dq))
    spin = jnp.linalg.norm(gk.jac_o[3:] @ dq)
    axis_speed = jnp.abs(gk.object_rotation[:, 1] @ (gk.jac_o[:3] @ dq))
    s = ReleaseStatus
    fails = (
        (~limits, s.JOINT_LIMITS),
        (~(jnp.abs(m.pad_distance_error) <= cfg.grasp_distance_tol), s.GRASP_DISTANCE),
        (~(m.pad_rotation_error <= cfg.grasp_rotation_tol), s.GRASP_ROTATION),
        (~(grasp_vel <= cfg.grasp_tol), s.GRASP_VIOLATED),
        (~(m.orientation_error <= cfg.orientation_tol), s.ORIENTATION),
        (~(spin <= cfg.max_release_spin * (1 + 1e-4) + 1e-6), s.SPIN),
        (~(axis_speed <= cfg.max_grasp_axis_speed * (1 + 1e-4) + 1e-6), s.INTO_PAD),
        (~(landing_error <= cfg.landing_tol), s.NO_FEASIBLE_VELOCITY),
    )
    status = jnp.asarray(s.OK, jnp.int32)
    for failed, code in reversed(fails):  # the first failure in the order above wins
        status = jnp.where(failed, jnp.int32(code), status)
    return ReleaseCheck(limits, grasp_vel, m.pad_distance_error, m.pad_rotation_error,
                        m.orientation_error, spin, landing_error, status, status == s.OK)


@highest_precision
def _check_kernel(robot, q, dq, target, eta, box_width, r_des, cfg):
    gk = dual_grasp_kinematics(robot, q)
    err = _landing_error(gk.object_position, gk.jac_o[:3] @ dq, eta, target)
    return _checks(gk, q, dq, err, box_width, r_des, robot, cfg)


_check_jit = jax.jit(_check_kernel, static_argnames=("cfg",))


def check_release(q, dq, landing_position, eta, *, robot: DualArm | None = None,
                  box_size=PAPER_BOX_SIZE, release_orientation=None,
                  config: ReleaseConfig = ReleaseConfig()) -> ReleaseCheck:
    """Check a release state ``(q, dq)`` from forward kinematics alone (no solver state).

    Single instance (jitted); batch with ``jax.vmap`` over ``release._check_kernel``.

    Args:
      q: (14,) joint positions, left arm first.
      dq: (14,) joint velocities.
      landing_position: (3,) the target the release must land on (m).
      eta: () drag parameter of the object (1/m).
      robot: the dual arm; ``DualArm.default()`` when None.
      box_size: (3,) box edges (m); the pads hold the y faces, so the width is ``box_size[1]``.
      release_orientation: (3, 3) requested box orientation; identity (level) when None.
      config: the tolerances (``ReleaseConfig``).

    Returns:
      ``ReleaseCheck``.
    """
    check_array("q", q, last_dims=(14,))
    check_array("dq", dq, last_dims=(14,))
    check_array("landing_position", landing_position, last_dims=(3,))
    dtype = jnp.result_type(jnp.asarray(q), jnp.float32)
    robot = _default_robot() if robot is None else robot
    r_des = (jnp.eye(3, dtype=dtype) if release_orientation is None
             else jnp.asarray(release_orientation, dtype))
    width = jnp.asarray(_box_size(box_size)[1], dtype)
    return _check_jit(robot, jnp.asarray(q, dtype), jnp.asarray(dq, dtype),
                      jnp.asarray(landing_position, dtype), jnp.asarray(eta, dtype), width,
                      r_des, config)


def _box_size(box_size) -> tuple[float, float, float]:
    """(3,) box edges as floats; a scalar means a cube."""
    arr = np.asarray(box_size, float)
    if arr.shape == ():
        arr = np.full(3, float(arr))
    if arr.shape != (3,) or not np.all(np.isfinite(arr)) or not np.all(arr > 0):
        raise ValueError(f"box_size: expected 3 positive finite edges (m), got {box_size!r}")
    return tuple(float(s) for s in arr)


@functools.lru_cache(maxsize=1)
def _default_robot() -> DualArm:
    return DualArm.default()
