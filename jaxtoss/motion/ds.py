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

This module is the coordinated DS (absolute/relative coordinates, ``linear_ds``,
``coordinated_ds``, ``reach_ds``, ``retract_ds``); it re-exports, so that ``ds.<name>`` keeps
working, the gains ``DSConfig`` (``jaxtoss.motion.ds_config``), the SO(3) helpers and the
orientation DS (``jaxtoss.motion.rotations``), ``saturate`` (``jaxtoss.motion._vector``) and
the toss DS (``jaxtoss.motion.toss_ds``).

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
* ``toss_ds`` (the toss, ``ThrowingDS``; module ``jaxtoss.motion.toss_ds``): a modulated DS
  on the *object* position that passes through the release position ``x_r`` with the release
  velocity ``v_r``, not one that stops there; it decays to a stop at ``x_E`` beyond the
  release point (``stop_activation`` tells when to retract).
* ``retract_ds`` (release and retract, go home): coordinated linear DS of both pads to their
  standby poses (``coordinated_ds`` with no modulation).
* ``rigid_pad_twists`` (``jaxtoss.motion.toss_ds``): the pads' twists of a rigidly held
  object (``v_i = v_o + w_o x r_i``), which turn the toss DS's object twist into pad commands
  that satisfy ``J_c dq = 0``.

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

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxtoss.motion._vector import (
    _clean,
    _dtype,
    _finite,
    _norm,
    _sigmoid,
    _unit,
    saturate,
)
from jaxtoss.motion.ds_config import DSConfig, _sync_gain
from jaxtoss.motion.rotations import (
    matrix_to_quat,
    matrix_to_rotvec,
    orientation_ds,
    quat_to_matrix,
    rotation_error,
    rotvec_to_matrix,
    slerp,
)
from jaxtoss.motion.toss_ds import TossMotion, rigid_pad_twists, toss_ds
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
