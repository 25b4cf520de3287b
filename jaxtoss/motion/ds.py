"""Task-space dynamical systems of the dual-arm coordination (Sec. 6.1, Eq. 31, and [4]).

The desired motion of the two end-effectors (the tool pads, left first) is a first-order DS
(Eq. 31)

    xdot = M(x) f_n(x) + f_g(x),      x = [x^L; x^R] in R^6,

a nominal field ``f_n``, a state-dependent modulation ``M`` that shapes it locally, and the
grasping term ``f_g``. As in the authors' controller ([4]; ``DualArmFreeMotionController.cpp``,
``ThrowingDS.cpp`` of epfl-lasa/iam_dual_arm_control) the two pads are coordinated through
their *absolute* and *relative* coordinates

    x_abs = (x^L + x^R) / 2,  x_rel = x^R - x^L,  x^L = x_abs - x_rel / 2,  x^R = x_abs + x_rel / 2

(the same map takes velocities; ``absolute_relative``), and for orientations
``R_rel = R_L^T R_R``, ``R_abs = R_L exp(log(R_rel) / 2)`` (the geodesic midpoint). Every flow
below is built from the saturated linear DS ``linear_ds``: ``xdot = k (x* - x)`` with its speed
clipped to ``[v_floor(d), v_max]`` (``v_floor`` fades linearly to 0 within ``tol`` of the
attractor, so the field stays continuous and converges exponentially there). Angular
velocities come from the first-order orientation DS ``w = k log(R* R^T)`` (world-frame
axis-angle, ``orientation_ds``), saturated at ``w_max``.

Phases, each a pure function of the current state (no memory):

* ``reach_ds`` (reach to grasp, [4]): the absolute motion goes to the box centre, the relative
  one first to the *pre-grasp* width (the pads ``approach_distance`` outside the box's two y
  faces) and, once both pads are aligned with their grasp points across the faces (lateral
  error below ``align_tol``, a smooth switch), to the *grasp* width: the relative motion closes
  on the box and each pad meets its face at ``contact_speed`` (0.45 m/s) along the face normal,
  after travelling at up to ``reach_speed`` (0.85 m/s). This is the authors' coupling of the
  relative attractor to the absolute error (``computeCoordinatedMotion2``: pre-grasp until
  aligned, then grasp) with their speed shaping (nominal speed far away, the impact speed near
  the box) written as speed bounds of the linear DS. Eq. 40's attractor adaptation enters as
  ``alpha``: all attractors are blended with the standby ones,
  ``x* = alpha x_d + (1 - alpha) x_stb`` (the formula of ``adaptation.blend_attractor``; the
  rotations by slerp), so alpha -> 0 retracts the pads to standby and opens them.
* ``toss_ds`` (the toss, ``ThrowingDS``): a modulated DS on the *object* position that passes
  through the release position ``x_r`` with the release velocity ``v_r``, not one that stops
  there. See its docstring for the field; in short, with ``e = v_r / |v_r|``, ``s`` the signed
  distance along the release line and ``n`` the offset from it, near the line (a tube of radius
  ``tube_radius``) the flow is ``a(s) e - (|v_r| / L) n``: it moves along the line at
  ``|v_r|`` while the offset decays as ``exp(-travel / L)`` (``L = lookahead``); far from it a
  linear DS goes to the approach point ``x_B = x_r - 0.4 rho e`` behind the release point.
  ``a(s)`` is a saturated linear DS along the line towards the stop point
  ``x_E = x_r + 0.2 rho e``, saturated exactly until just past the release point, so the
  motion decays to a stop at ``x_E`` after the release (``stop_activation`` tells when to
  retract).
* ``retract_ds`` (release and retract, go home): coordinated linear DS of both pads to their
  standby poses (``coordinated_ds`` with no modulation).
* ``rigid_pad_twists``: the pads' twists of a rigidly held object (``v_i = v_o + w_o x r_i``),
  which turn the toss DS's object twist into pad commands that satisfy ``J_c dq = 0``.

``f_g`` (the grasping force mapped into velocity) is zero here: the kinematic backend holds the
box rigidly (the controller's QP imposes ``J_c dq = 0``); the physics backend may add a squeeze.

Conventions: world frame of ``reference/setup.md``; SI units, radians; rotation matrices act on
column vectors (world from body); quaternions ``(w, x, y, z)``; pads ``(2, 3)`` left first,
the left pad on the box's +y face (``jaxtoss.robot.grasp``). Every function is a single-instance
pure kernel, jit- and vmap-safe, float32 and float64 (the computations follow the inputs'
dtype); batch with ``jax.vmap``. Divisions are guarded, so degenerate input (zero release
velocity, a state at its attractor, coincident points, a rotation error of pi) gives finite
output; non-finite input gives zero velocities and ``valid = False``.

References:
  M. Bombile, A. Billard, "Bimanual dynamic grabbing and tossing of objects onto a moving
  target", Sec. 6.1 (Eq. 31) and Sec. 6.3 (Eq. 38, 40). [4]: M. Bombile, A. Billard,
  "Dual-arm control for coordinated fast grabbing and tossing of an object", RA-L 2022.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxtoss.robot.grasp import GRASP_ROTATIONS

__all__ = [
    "DSConfig",
    "GraspPoints",
    "PadMotion",
    "ReachMotion",
    "TossMotion",
    "absolute_relative",
    "absolute_relative_rotation",
    "coordinated_ds",
    "from_absolute_relative",
    "from_absolute_relative_rotation",
    "grasp_points",
    "linear_ds",
    "matrix_to_quat",
    "matrix_to_rotvec",
    "orientation_ds",
    "quat_to_matrix",
    "reach_ds",
    "retract_ds",
    "rigid_pad_twists",
    "rotation_error",
    "rotvec_to_matrix",
    "saturate",
    "slerp",
    "toss_ds",
]


@dataclasses.dataclass(frozen=True)
class DSConfig:
    """Gains and limits of the task-space DS (hashable: static under jit); the one source of
    defaults (``reference/motion.md``: the authors' ``parameters.yaml`` and ``ThrowingDS``).

    Attributes:
      abs_position_gain: absolute (mid-point) position gain (1/s).
      abs_orientation_gain: absolute orientation gain (1/s).
      rel_position_gain: relative (right minus left) position gain (1/s).
      rel_orientation_gain: relative orientation gain (1/s).
      v_max: end-effector linear speed saturation (m/s).
      w_max: end-effector angular speed saturation (rad/s).
      orientation_sync: the orientation gains are at least ``orientation_sync * speed /
        distance-to-go`` (capped at ``orientation_gain_max``), so the orientation error shrinks
        at least as fast as the position error (as ``distance ** orientation_sync``) and the
        pads arrive aligned (the authors couple the orientation to the position the same way,
        by slerp on the position error); 0 switches it off.
      orientation_gain_max: cap of that synchronised gain (1/s); below 1 / (5 ms) so one
        explicit 200 Hz step never overshoots.
      reach_speed: desired reaching speed, the upper speed bound of the reach (m/s).
      contact_speed: desired impact speed of each pad on its face (m/s).
      approach_distance: the pre-grasp points lie this far outside the faces (m).
      align_tol: lateral misalignment of a pad with its grasp point (across the face normal)
        at which the relative motion switches from pre-grasp to grasp, the centre of a tanh
        switch (m).
      align_slope: slope of that switch (1/m).
      contact_tol: pads within this distance of their grasp points are in contact; within it
        the reach's speed floor fades linearly to zero (m).
      toss_gain: first-order stiffness of the toss DS far from the release line (1/s; the
        authors' settling time of 1 s gives sqrt(16) = 4).
      toss_orientation_gain: orientation gain of the toss (1/s).
      toss_min_speed: lower bound of the speed along the release line (m/s); only a degenerate
        (zero) release velocity reaches it.
      rho: radius of the modulation region around the release point (m).
      toss_backoff: approach point ``x_B`` behind the release point (units of rho).
      toss_stop: stop point ``x_E`` beyond the release point (units of rho).
      toss_hold: distance past the release point still travelled at the full release speed
        (units of rho; 6 mm, one 5 ms tick at 1.2 m/s), so a release triggered on the tick
        after the crossing still gets the planned speed.
      tube_radius: radius of the tube around the release line where the flow follows the line
        (m; the authors' normal range).
      tube_slope: slope of the tube's tanh switch (1/m).
      lookahead: convergence length onto the release line (m): in the tube the offset decays
        as ``exp(-travel / lookahead)``.
      pass_radius: beyond the release point only states this close to the line (those that
        passed through it) keep following the line; others go back to ``x_B`` (m).
      pass_slope: slope of that switch (1/m); steep enough that the line flow is untouched on
        the line (tanh(10) = 1 - 4e-9).
      ahead_slope: slope of the tanh switch at the release plane (1/m; the authors' proximity
        slope).
      stop_range: ``stop_activation`` is 1/2 at this distance from ``x_E`` (m; the authors'
        tangential range).
      stop_slope: slope of ``stop_activation`` (1/m).
    """

    abs_position_gain: float = 1.5
    abs_orientation_gain: float = 1.0
    rel_position_gain: float = 2.0
    rel_orientation_gain: float = 1.0
    v_max: float = 1.15
    w_max: float = 4.0
    orientation_sync: float = 3.0
    orientation_gain_max: float = 50.0
    reach_speed: float = 0.85
    contact_speed: float = 0.45
    approach_distance: float = 0.05
    align_tol: float = 0.02
    align_slope: float = 200.0
    contact_tol: float = 0.005
    toss_gain: float = 4.0
    toss_orientation_gain: float = 4.0
    toss_min_speed: float = 0.05
    rho: float = 0.12
    toss_backoff: float = 0.4
    toss_stop: float = 0.2
    toss_hold: float = 0.05
    tube_radius: float = 0.05
    tube_slope: float = 300.0
    lookahead: float = 0.04
    pass_radius: float = 0.01
    pass_slope: float = 1000.0
    ahead_slope: float = 300.0
    stop_range: float = 0.02
    stop_slope: float = 150.0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"DSConfig.{f.name}: expected a finite number, got {value!r}")
            if f.name == "orientation_sync":
                if value < 0:
                    raise ValueError(f"DSConfig.{f.name}: must be >= 0, got {value}")
            elif value <= 0:
                raise ValueError(f"DSConfig.{f.name}: must be > 0, got {value}")
        if self.contact_speed > self.reach_speed:
            raise ValueError("DSConfig.contact_speed: must not exceed reach_speed")
        if self.toss_hold >= self.toss_stop:
            raise ValueError("DSConfig.toss_hold: must be smaller than toss_stop")
        if self.pass_radius >= self.tube_radius:
            raise ValueError("DSConfig.pass_radius: must be smaller than tube_radius")


# ----------------------------------------------------------------------------------------------
# Results
# ----------------------------------------------------------------------------------------------


class GraspPoints(NamedTuple):
    """Where the pads hold a box on its two y faces (left pad on +y).

    Attributes:
      contact: (2, 3) grasp points, the centres of the +y and -y faces (m).
      pregrasp: (2, 3) pre-grasp points, ``approach_distance`` outside the faces (m).
      normals: (2, 3) outward unit normals of the two faces.
      rotations: (2, 3, 3) pad orientations of the grasp (``jaxtoss.robot.grasp``).
    """

    contact: jax.Array
    pregrasp: jax.Array
    normals: jax.Array
    rotations: jax.Array


class PadMotion(NamedTuple):
    """Desired twists of the two pads (``coordinated_ds``, ``retract_ds``).

    Attributes:
      linear: (2, 3) linear velocities, left first (m/s).
      angular: (2, 3) angular velocities, world frame (rad/s).
      distance: (2,) distance of each pad to its attractor (m).
      valid: () bool, False for non-finite input (then the velocities are zero).
    """

    linear: jax.Array
    angular: jax.Array
    distance: jax.Array
    valid: jax.Array


class ReachMotion(NamedTuple):
    """Desired twists of the reach to grasp (``reach_ds``).

    Attributes:
      linear: (2, 3) linear velocities of the pads, left first (m/s).
      angular: (2, 3) angular velocities, world frame (rad/s).
      closing: () in [0, 1]: 0 while the relative motion aims at the pre-grasp width, 1 once
        it closes on the faces (the grab).
      contact: () bool, both pads within ``contact_tol`` of their grasp points.
      distance: (2,) distance of each pad to its grasp point (m).
      abs_target: (3,) the absolute attractor in use (after Eq. 40's blend) (m).
      rel_target: (3,) the relative attractor in use (after Eq. 40's blend) (m).
      grasp: ``GraspPoints`` of the box.
      valid: () bool, False for non-finite input (then the velocities are zero).
    """

    linear: jax.Array
    angular: jax.Array
    closing: jax.Array
    contact: jax.Array
    distance: jax.Array
    abs_target: jax.Array
    rel_target: jax.Array
    grasp: GraspPoints
    valid: jax.Array


class TossMotion(NamedTuple):
    """Desired twist of the object during the toss (``toss_ds``).

    Attributes:
      linear: (3,) linear velocity of the object (m/s).
      angular: (3,) angular velocity of the object, world frame (rad/s).
      along: () signed distance along the release line from the release point (m); < 0
        before it.
      offset: () distance from the release line (m).
      distance: () distance to the release position (m).
      activation: () in [0, 1], weight of the line-following flow (1 in the tube).
      stop_activation: () in [0, 1], 1 at the stop point ``x_E`` (time to retract).
      passed: () bool, ``along >= 0``.
      valid: () bool, False for non-finite input (then the velocities are zero).
    """

    linear: jax.Array
    angular: jax.Array
    along: jax.Array
    offset: jax.Array
    distance: jax.Array
    activation: jax.Array
    stop_activation: jax.Array
    passed: jax.Array
    valid: jax.Array


# ----------------------------------------------------------------------------------------------
# Small helpers
# ----------------------------------------------------------------------------------------------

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


# ----------------------------------------------------------------------------------------------
# Rotations
# ----------------------------------------------------------------------------------------------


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


# ----------------------------------------------------------------------------------------------
# Absolute / relative coordinates
# ----------------------------------------------------------------------------------------------


def absolute_relative(pads):
    """Absolute (mid-point) and relative (right minus left) coordinates of the two pads.

    Args:
      pads: (2, 3) positions (or linear velocities), left first.

    Returns:
      ``(x_abs, x_rel)``: (3,) ``(x_L + x_R) / 2`` and (3,) ``x_R - x_L``.

    Single instance; batch with ``jax.vmap``.
    """
    pads = jnp.asarray(pads)
    return 0.5 * (pads[0] + pads[1]), pads[1] - pads[0]


def from_absolute_relative(x_abs, x_rel):
    """Inverse of ``absolute_relative``.

    Args:
      x_abs: (3,) absolute coordinate.
      x_rel: (3,) relative coordinate (right minus left).

    Returns:
      (2, 3) ``[x_abs - x_rel / 2, x_abs + x_rel / 2]``, left first.

    Single instance; batch with ``jax.vmap``.
    """
    x_abs, x_rel = jnp.asarray(x_abs), jnp.asarray(x_rel)
    return jnp.stack([x_abs - 0.5 * x_rel, x_abs + 0.5 * x_rel])


def absolute_relative_rotation(rotations):
    """Absolute and relative orientation of the two pads.

    Args:
      rotations: (2, 3, 3) pad rotations, left first.

    Returns:
      ``(r_abs, r_rel)``: (3, 3) the geodesic mid-point ``R_L exp(log(R_rel) / 2)`` and
      (3, 3) ``R_rel = R_L^T R_R`` (the right pad in the left pad's frame).

    Single instance; batch with ``jax.vmap``.
    """
    rotations = jnp.asarray(rotations)
    r_l, r_r = rotations[0], rotations[1]
    r_rel = r_l.T @ r_r
    return r_l @ rotvec_to_matrix(0.5 * matrix_to_rotvec(r_rel)), r_rel


def from_absolute_relative_rotation(r_abs, r_rel):
    """Inverse of ``absolute_relative_rotation``.

    Args:
      r_abs: (3, 3) absolute rotation.
      r_rel: (3, 3) relative rotation ``R_L^T R_R``.

    Returns:
      (2, 3, 3) pad rotations, left first.

    Single instance; batch with ``jax.vmap``.
    """
    r_abs, r_rel = jnp.asarray(r_abs), jnp.asarray(r_rel)
    half = rotvec_to_matrix(0.5 * matrix_to_rotvec(r_rel))
    r_l = r_abs @ half.T
    return jnp.stack([r_l, r_l @ r_rel])


# ----------------------------------------------------------------------------------------------
# Linear DS
# ----------------------------------------------------------------------------------------------


def linear_ds(x, attractor, gain, v_max=jnp.inf, v_min=0.0, tol=1e-3):
    """Linear first-order DS towards an attractor, with speed bounds.

    ``xdot = gain (x* - x)``, its speed clipped to ``[v_floor, v_max]`` where
    ``v_floor = v_min * min(1, d / tol)`` and ``d = |x* - x|``: at least ``v_min`` until
    within ``tol`` of the attractor, then a linear DS of gain ``max(gain, v_min / tol)``, so
    the field is continuous, zero only at the attractor, and ``d`` decreases monotonically
    (exponentially within ``tol``; explicit Euler steps ``dt`` keep that while
    ``dt * max(gain, v_min / tol) < 1``).

    Args:
      x: (n,) current position.
      attractor: (n,) attractor ``x*``.
      gain: () gain (1/s), > 0.
      v_max: () speed limit (m/s).
      v_min: () speed floor away from the attractor (m/s).
      tol: () radius within which the floor fades (m), > 0.

    Returns:
      (n,) velocity (m/s).

    Single instance; batch with ``jax.vmap``.
    """
    x = jnp.asarray(x, _dtype(x, attractor))
    gain, v_max, v_min, tol = (jnp.asarray(a, x.dtype) for a in (gain, v_max, v_min, tol))
    err = jnp.asarray(attractor, x.dtype) - x
    d = _norm(err)
    speed = jnp.clip(gain * d, v_min * jnp.minimum(1.0, d / tol), v_max)
    return _unit(err) * speed


# ----------------------------------------------------------------------------------------------
# Coordinated dual-arm DS (the nominal f_n of Eq. 31)
# ----------------------------------------------------------------------------------------------


def _pad_angular(rotations, r_targets, gain_abs, gain_rel, w_max):
    """Absolute/relative orientation DS written per pad.

    With the pads' errors ``e_i = log(R*_i R_i^T)``, the absolute error ``(e_L + e_R) / 2`` and
    the relative one ``e_R - e_L`` (first order), ``w_abs = k_a (e_L + e_R) / 2`` and
    ``w_rel = k_r (e_R - e_L)`` give ``w_L = w_abs - w_rel / 2``, ``w_R = w_abs + w_rel / 2``
    (per pad ``w_i = k e_i`` when ``k_a = k_r``).
    """
    e = jax.vmap(rotation_error)(rotations, r_targets)
    e_abs = 0.5 * (e[0] + e[1])
    e_rel = e[1] - e[0]
    w_abs = gain_abs * e_abs
    w_rel = gain_rel * e_rel
    w = jnp.stack([w_abs - 0.5 * w_rel, w_abs + 0.5 * w_rel])
    return jax.vmap(lambda v: saturate(v, w_max))(w)


def _sync_gain(cfg, speed, distance):
    """Orientation gain that keeps pace with the position: ``sync * speed / distance``."""
    g = cfg.orientation_sync * speed / jnp.maximum(distance, cfg.contact_tol)
    return jnp.minimum(g, cfg.orientation_gain_max)


def _common_saturation(lin, v_max):
    """Scale both pads by one factor so that the faster one moves at most ``v_max``
    (keeps the coordination: the relative motion is scaled with the absolute one)."""
    top = jnp.max(_norm(lin))
    return lin * jnp.where(top > v_max, v_max / jnp.where(top > 0, top, 1.0), 1.0)


def _coordinated(pads, rotations, abs_target, rel_target, r_targets, cfg, *,
                 abs_floor=0.0, rel_floor=0.0, abs_cap=None, rel_cap=None):
    x_abs, x_rel = absolute_relative(pads)
    abs_cap = cfg.v_max if abs_cap is None else abs_cap
    rel_cap = 2.0 * cfg.v_max if rel_cap is None else rel_cap
    v_abs = linear_ds(x_abs, abs_target, cfg.abs_position_gain, abs_cap, abs_floor,
                      cfg.contact_tol)
    v_rel = linear_ds(x_rel, rel_target, cfg.rel_position_gain, rel_cap, rel_floor,
                      cfg.contact_tol)
    lin = _common_saturation(from_absolute_relative(v_abs, v_rel), cfg.v_max)
    targets = from_absolute_relative(abs_target, rel_target)
    dist = _norm(targets - pads)
    speed = _norm(lin)
    k_sync = jnp.min(_sync_gain(cfg, speed, dist))
    ang = _pad_angular(rotations, r_targets, jnp.maximum(cfg.abs_orientation_gain, k_sync),
                       jnp.maximum(cfg.rel_orientation_gain, k_sync), cfg.w_max)
    return lin, ang, dist


def coordinated_ds(pads, rotations, targets, target_rotations, cfg=DSConfig()):
    """Nominal coordinated DS of the two pads (``f_n`` of Eq. 31, no modulation).

    Linear DS of the absolute coordinate (gain ``abs_position_gain``) and of the relative one
    (gain ``rel_position_gain``) towards those of ``targets``, mapped back to the pads and
    saturated at ``v_max`` by one common factor; orientations by the absolute/relative
    orientation DS (gains ``abs_orientation_gain``, ``rel_orientation_gain``, at least the
    synchronised gain, see ``DSConfig.orientation_sync``), each saturated at ``w_max``.

    Args:
      pads: (2, 3) pad positions, left first (m).
      rotations: (2, 3, 3) pad rotations.
      targets: (2, 3) attractor positions of the pads (m).
      target_rotations: (2, 3, 3) attractor rotations.
      cfg: ``DSConfig``.

    Returns:
      ``PadMotion``.

    Single instance; batch with ``jax.vmap``.
    """
    dt = _dtype(pads, rotations, targets, target_rotations)
    raw = (pads, rotations, targets, target_rotations)
    ok = _finite(*raw)
    pads, targets = (_clean(jnp.asarray(a, dt), ok) for a in (pads, targets))
    eye = jnp.broadcast_to(jnp.eye(3, dtype=dt), (2, 3, 3))
    rotations = jnp.where(ok, jnp.nan_to_num(jnp.asarray(rotations, dt)), eye)
    target_rotations = jnp.where(ok, jnp.nan_to_num(jnp.asarray(target_rotations, dt)), eye)
    a_t, r_t = absolute_relative(targets)
    lin, ang, dist = _coordinated(pads, rotations, a_t, r_t, target_rotations, cfg)
    return PadMotion(linear=jnp.where(ok, lin, 0.0), angular=jnp.where(ok, ang, 0.0),
                     distance=dist, valid=ok)


def retract_ds(pads, rotations, standby, standby_rotations, cfg=DSConfig()):
    """Release-and-retract (and go-home) DS: both pads back to their standby poses.

    ``coordinated_ds`` towards the standby poses: the relative motion opens the pads while the
    absolute one returns (no speed floor: the pads settle exponentially at standby).

    Args:
      pads: (2, 3) pad positions, left first (m).
      rotations: (2, 3, 3) pad rotations.
      standby: (2, 3) standby positions of the pads (m).
      standby_rotations: (2, 3, 3) standby rotations.
      cfg: ``DSConfig``.

    Returns:
      ``PadMotion``.

    Single instance; batch with ``jax.vmap``.
    """
    return coordinated_ds(pads, rotations, standby, standby_rotations, cfg)


# ----------------------------------------------------------------------------------------------
# Reach to grasp
# ----------------------------------------------------------------------------------------------


def grasp_points(box_rotation, box_position, box_width, approach_distance=0.05):
    """Grasp and pre-grasp points of a box held on its two y faces (left pad on +y).

    Args:
      box_rotation: (3, 3) box orientation, world frame.
      box_position: (3,) box centre (m).
      box_width: () box extent along its own y axis (m).
      approach_distance: () pre-grasp offset outwards from the faces (m).

    Returns:
      ``GraspPoints``.

    Single instance; batch with ``jax.vmap``.
    """
    dt = _dtype(box_rotation, box_position, box_width)
    r = jnp.asarray(box_rotation, dt)
    p = jnp.asarray(box_position, dt)
    y = r[:, 1]
    normals = jnp.stack([y, -y])
    contact = p + 0.5 * jnp.asarray(box_width, dt) * normals
    pregrasp = contact + jnp.asarray(approach_distance, dt) * normals
    rots = r @ jnp.asarray(GRASP_ROTATIONS, dt)
    return GraspPoints(contact=contact, pregrasp=pregrasp, normals=normals, rotations=rots)


def reach_ds(pads, rotations, box_rotation, box_position, box_width, cfg=DSConfig(), *,
             standby=None, standby_rotations=None, alpha=1.0):
    """Reach to grasp: pads to the pre-grasp points, then the relative motion closes on the box.

    Absolute coordinate: linear DS to the box centre, speed in
    ``[contact_speed, reach_speed]`` (the floor fading within ``contact_tol``). Relative
    coordinate: linear DS to ``c r_grasp + (1 - c) r_pregrasp`` where ``r = x_R - x_L`` of the
    grasp (resp. pre-grasp) points and the closing switch
    ``c = 0.5 (tanh(align_slope (align_tol - e_lat)) + 1)`` with ``e_lat`` the larger lateral
    misalignment of a pad with its grasp point (the distance across the face normal); while
    closing its speed is at least ``2 c contact_speed`` (each pad ``contact_speed`` on its
    face), at most ``2 reach_speed``. Both pads are then scaled by one factor to ``v_max``.
    Orientations: the absolute/relative orientation DS to the grasp rotations, synchronised
    with the position (``DSConfig.orientation_sync``) so the pads arrive aligned.

    Attractor adaptation (Eq. 40): with ``alpha < 1`` every attractor is
    ``alpha x_d + (1 - alpha) x_stb`` (rotations: ``slerp(R_stb, R_d, alpha)``), the same
    formula as ``adaptation.blend_attractor``; the speed floors are scaled by ``alpha`` (no
    impact at standby). The distance of each pad to its grasp point decreases monotonically
    from starts wider than the pre-grasp width (the standby poses); a start narrower than it
    first opens the pads.

    Args:
      pads: (2, 3) pad positions, left first (m).
      rotations: (2, 3, 3) pad rotations.
      box_rotation: (3, 3) box orientation.
      box_position: (3,) box centre (m).
      box_width: () box extent along its y axis, between the faces the pads press (m).
      cfg: ``DSConfig``.
      standby: (2, 3) standby pad positions (m); needed when ``alpha`` may be below 1.
      standby_rotations: (2, 3, 3) standby pad rotations (default: the grasp rotations).
      alpha: () attractor adaptation factor of Eq. 41 (1: go for the box, 0: standby).

    Returns:
      ``ReachMotion``.

    Single instance; batch with ``jax.vmap``.
    """
    dt = _dtype(pads, rotations, box_rotation, box_position, box_width, alpha)
    ok = _finite(pads, rotations, box_rotation, box_position, box_width, alpha)
    if standby is not None:
        ok = ok & _finite(standby)
    if standby_rotations is not None:
        ok = ok & _finite(standby_rotations)
    eye = jnp.eye(3, dtype=dt)
    pads = _clean(jnp.asarray(pads, dt), ok)
    rotations = jnp.where(ok, jnp.nan_to_num(jnp.asarray(rotations, dt)), eye)
    box_rotation = jnp.where(ok, jnp.nan_to_num(jnp.asarray(box_rotation, dt)), eye)
    box_position = _clean(jnp.asarray(box_position, dt), ok)
    box_width = _clean(jnp.asarray(box_width, dt), ok)
    alpha = jnp.clip(_clean(jnp.asarray(alpha, dt), ok, 1.0), 0.0, 1.0)

    g = grasp_points(box_rotation, box_position, box_width, cfg.approach_distance)
    a_grasp, r_grasp = absolute_relative(g.contact)
    _, r_pre = absolute_relative(g.pregrasp)

    # Closing switch: both pads aligned with their grasp points across the face normals.
    d = pads - g.contact
    lateral = d - jnp.sum(d * g.normals, -1, keepdims=True) * g.normals
    e_lat = jnp.max(_norm(lateral))
    closing = _sigmoid(cfg.align_slope * (cfg.align_tol - e_lat))
    r_des = closing * r_grasp + (1.0 - closing) * r_pre

    # Eq. 40: blend with the standby attractors.
    if standby is None:
        standby = from_absolute_relative(a_grasp, r_des)
    standby = _clean(jnp.asarray(standby, dt), ok)
    a_stb, r_stb = absolute_relative(standby)
    a_t = alpha * a_grasp + (1.0 - alpha) * a_stb
    r_t = alpha * r_des + (1.0 - alpha) * r_stb
    r_targets = g.rotations
    if standby_rotations is not None:
        standby_rotations = jnp.where(ok, jnp.nan_to_num(jnp.asarray(standby_rotations, dt)),
                                      eye)
        r_targets = jax.vmap(slerp, (0, 0, None))(standby_rotations, g.rotations, alpha)

    lin, ang, _ = _coordinated(
        pads, rotations, a_t, r_t, r_targets, cfg,
        abs_floor=alpha * cfg.contact_speed,
        rel_floor=2.0 * alpha * closing * cfg.contact_speed,
        abs_cap=cfg.reach_speed, rel_cap=2.0 * cfg.reach_speed)
    dist = _norm(pads - g.contact)
    return ReachMotion(
        linear=jnp.where(ok, lin, 0.0), angular=jnp.where(ok, ang, 0.0),
        closing=closing, contact=ok & jnp.all(dist <= cfg.contact_tol), distance=dist,
        abs_target=a_t, rel_target=r_t, grasp=g, valid=ok)


# ----------------------------------------------------------------------------------------------
# Toss
# ----------------------------------------------------------------------------------------------


def toss_ds(position, rotation, release_position, release_velocity, release_rotation,
            cfg=DSConfig(), *, speed=None):
    """Toss DS of the object: passes through the release position with the release velocity.

    With ``e = v_r / |v_r|`` (``(1, 0, 0)`` for a zero ``v_r``), ``d = x - x_r``, the signed
    distance along the release line ``s = d . e`` and the offset from it ``n = d - s e``:

    * line flow ``f_line = a(s) e - (V / L) n`` with ``V`` the speed along the line
      (``|v_r|``, or ``speed``), ``L = lookahead`` and ``a(s) = min(V, k_s (s_E - s))``,
      ``k_s = V / (s_E - s_h)``: a linear DS along the line towards the stop point
      ``x_E = x_r + s_E e`` (``s_E = toss_stop rho``), saturated at ``V`` exactly up to
      ``s_h = toss_hold rho`` past the release point. On the line it moves at ``V`` along
      ``e``; off the line the offset decays as ``exp(-travel / L)`` whatever the speed (the
      path is geometric: beta of Eq. 38 does not change it);
    * far flow ``f_far = toss_gain (x_B - x)`` towards the approach point
      ``x_B = x_r - toss_backoff rho e`` behind the release point (the authors' attractor
      "0.4 rho behind");
    * blend ``f = (1 - w) f_far + w f_line`` (the modulation ``M(x)`` of Eq. 31) with
      ``w = tube(|n|) (1 - ahead(s) (1 - line(|n|)))``: the tube of radius ``tube_radius``
      around the line, and past the release plane only states within ``pass_radius`` of the
      line (those that went through the release point) keep following it, others go back
      round through ``x_B``;
    * saturation at ``max(v_max, V)``: the planned release speed, feasible by construction of
      the release state, wins over the generic limit, as in the authors' code (saturation at
      1.15 m/s, then rescaling to ``|v_toss|``).

    Both parts contract the offset (``f . n = -((1 - w) toss_gain + w V / L) |n|^2 < 0``), so
    there is no equilibrium off the line, and on it ``w = 1``: every state ends at ``x_E``,
    and one that starts behind the release point within the tube passes within
    ``|n_0| exp(-|s_0| / L)`` of it (the toss is accurate when the start is several ``L``
    behind the release point), moving at ``V e`` there.

    Why not the authors' form literally: ``ThrowingDS`` builds ``M(x)`` from tanh activations
    around ``x_C = x_r - 0.1 rho e`` that replace the tangential part of a DS aimed at ``x_B``
    by ``v_toss``, mixes 30 % of the unmodulated DS back in, and then forces the speed to a
    low-pass-filtered ``|v_toss|`` everywhere. The field above keeps its two ingredients (an
    attractor behind the release point, and a flow aligned with ``v_toss`` near the line
    through it) but has the properties one can state and test: convergence to the line at a
    known rate, the exact release velocity on it, a bounded speed, and a stop after the
    release. The authors' speed ramp (``|v_toss|`` low-passed 0.9 / 0.1 per 5 ms from the
    contact speed) is available by passing the ramped value as ``speed``.

    Orientation: ``w = k e_R`` towards the release rotation with
    ``k = max(toss_orientation_gain, orientation_sync V / |x - x_r|)`` (capped), so the object
    reaches the release orientation with the position and turns no more at release; saturated
    at ``w_max``.

    Args:
      position: (3,) object position, the pads' mid-point (m).
      rotation: (3, 3) object rotation.
      release_position: (3,) planned release position ``x_r`` (m).
      release_velocity: (3,) planned release velocity ``v_r`` (m/s).
      release_rotation: (3, 3) planned release rotation of the object.
      cfg: ``DSConfig``.
      speed: () speed along the release line before release (m/s); default ``|v_r|``. The
        normal gain scales with it, so the path does not depend on it; pass the authors' ramp
        (low-passed from the contact speed) here.

    Returns:
      ``TossMotion`` (the object twist; ``rigid_pad_twists`` gives the pads').

    Single instance; batch with ``jax.vmap``.
    """
    args = (position, rotation, release_position, release_velocity, release_rotation)
    dt = _dtype(*args) if speed is None else _dtype(*args, speed)
    ok = _finite(*args) if speed is None else _finite(*args, speed)
    eye = jnp.eye(3, dtype=dt)
    x = _clean(jnp.asarray(position, dt), ok)
    x_r = _clean(jnp.asarray(release_position, dt), ok)
    v_r = _clean(jnp.asarray(release_velocity, dt), ok)
    r = jnp.where(ok, jnp.nan_to_num(jnp.asarray(rotation, dt)), eye)
    r_r = jnp.where(ok, jnp.nan_to_num(jnp.asarray(release_rotation, dt)), eye)

    v_norm = _norm(v_r)
    e = _unit(v_r, jnp.asarray([1.0, 0.0, 0.0], dt))
    v_line = v_norm if speed is None else _clean(jnp.asarray(speed, dt), ok)
    v_line = jnp.maximum(v_line, cfg.toss_min_speed)
    v_cap = jnp.maximum(cfg.v_max, v_line)

    rho = cfg.rho
    s_b = -cfg.toss_backoff * rho
    s_e = cfg.toss_stop * rho
    s_h = cfg.toss_hold * rho
    d = x - x_r
    s = jnp.dot(d, e)
    n = d - s * e
    off = _norm(n)

    k_s = v_line / (s_e - s_h)
    a = jnp.minimum(v_line, k_s * (s_e - s))
    f_line = a * e - (v_line / cfg.lookahead) * n
    f_far = cfg.toss_gain * ((x_r + s_b * e) - x)

    tube = _sigmoid(cfg.tube_slope * (cfg.tube_radius - off))
    on_line = _sigmoid(cfg.pass_slope * (cfg.pass_radius - off))
    ahead = _sigmoid(cfg.ahead_slope * s)
    w = tube * (1.0 - ahead * (1.0 - on_line))
    lin = saturate((1.0 - w) * f_far + w * f_line, v_cap)

    dist = _norm(d)
    k_o = jnp.maximum(cfg.toss_orientation_gain, _sync_gain(cfg, v_line, dist))
    ang = orientation_ds(r, r_r, k_o, cfg.w_max)
    stop = _sigmoid(cfg.stop_slope * (cfg.stop_range - _norm(x - (x_r + s_e * e))))
    return TossMotion(
        linear=jnp.where(ok, lin, 0.0), angular=jnp.where(ok, ang, 0.0), along=s, offset=off,
        distance=dist, activation=w, stop_activation=stop, passed=ok & (s >= 0), valid=ok)


def rigid_pad_twists(linear, angular, object_position, pads):
    """Pad twists that move a rigidly held object with the twist ``(v_o, w_o)``.

    ``v_i = v_o + w_o x (x_i - x_o)``, ``w_i = w_o``: the pads keep their places on the object,
    so ``J_c dq = 0`` of the grasp (Eq. 4) is met by these commands.

    Args:
      linear: (3,) object linear velocity (m/s).
      angular: (3,) object angular velocity, world frame (rad/s).
      object_position: (3,) object reference point (m).
      pads: (2, 3) pad positions, left first (m).

    Returns:
      ``(linear, angular)``: (2, 3) and (2, 3) pad twists.

    Single instance; batch with ``jax.vmap``.
    """
    linear, angular = jnp.asarray(linear), jnp.asarray(angular)
    r = jnp.asarray(pads) - jnp.asarray(object_position)
    lin = linear + jnp.cross(jnp.broadcast_to(angular, r.shape), r)
    return lin, jnp.broadcast_to(angular, r.shape)

