"""The toss DS (Sec. 6.1, Eq. 31, the authors' ``ThrowingDS`` of [4]): the object's flow
through the planned release state, and the pads' twists of a rigidly held object.

* ``toss_ds``: a modulated DS on the *object* position that passes through the release
  position ``x_r`` with the release velocity ``v_r``, not one that stops there. See its
  docstring for the field; in short, with ``e = v_r / |v_r|``, ``s`` the signed distance along
  the release line and ``n`` the offset from it, near the line (a tube of radius
  ``tube_radius``) the flow is ``a(s) e - (|v_r| / L) n``: it moves along the line at
  ``|v_r|`` while the offset decays as ``exp(-travel / L)`` (``L = lookahead``); far from it a
  linear DS goes to the approach point ``x_B = x_r - 0.4 rho e`` behind the release point.
  ``a(s)`` is a saturated linear DS along the line towards the stop point
  ``x_E = x_r + 0.2 rho e``, saturated exactly until just past the release point, so the
  motion decays to a stop at ``x_E`` after the release (``stop_activation`` tells when to
  retract). The blend of the two flows is the modulation ``M(x)`` of Eq. 31; its speed along
  the line is what beta of Eq. 38 scales (``speed``).
* ``rigid_pad_twists``: the pads' twists of a rigidly held object (``v_i = v_o + w_o x r_i``),
  which turn the toss DS's object twist into pad commands that satisfy ``J_c dq = 0``
  (Eq. 4).

Conventions: world frame of ``reference/setup.md``; SI units, radians; rotation matrices act on
column vectors (world from body); pads ``(2, 3)`` left first. Every function is a
single-instance pure kernel, jit- and vmap-safe, float32 and float64 (the computations follow
the inputs' dtype); batch with ``jax.vmap``. Divisions are guarded, so degenerate input (zero
release velocity, a state at the release point) gives finite output; non-finite input gives
zero velocities and ``valid = False``. Gains and limits: ``DSConfig`` (``ds_config``).

References:
  M. Bombile, A. Billard, "Bimanual dynamic grabbing and tossing of objects onto a moving
  target", Sec. 6.1 (Eq. 31) and Sec. 6.3 (Eq. 38, 40). [4]: M. Bombile, A. Billard,
  "Dual-arm control for coordinated fast grabbing and tossing of an object", RA-L 2022.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxtoss.motion._vector import _clean, _dtype, _finite, _norm, _sigmoid, _unit, saturate
from jaxtoss.motion.ds_config import DSConfig, _sync_gain
from jaxtoss.motion.rotations import orientation_ds

__all__ = ["TossMotion", "rigid_pad_twists", "toss_ds"]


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
