"""The toss stroke: a joint-space motion from rest that ends exactly in the planned release state.

The release velocity of a plan (``jaxtoss.planning.release``) is feasible only in the planned
configuration: the joint velocities of the release state sit at their limits. A task-space
DS that passes the release point at the release velocity cannot by itself bring the arms into
that configuration within the acceleration limits. The stroke does: integrate the release
state ``(q_r, dq_r)`` *backwards in time* under braking within the acceleration limits,

    dq_{k-1} = dq_k (1 - dt gamma_k),   gamma_k = eta min_j ddq_max_j / |dq_k,j|,
    q_{k-1}  = project(q_k - dt dq_{k-1}),

(``project``: back onto the grasp, ``jaxtoss.robot.closure.project_to_grasp``; the box's
orientation is left to the motion: the release may spin the box, up to
``max_release_spin``, and forcing it level along the stroke would put that spin into one tick),
until the arms are at rest. Played forwards, the
stroke accelerates from rest at ``q_s`` through grasp-consistent configurations and reaches
``(q_r, dq_r)`` exactly, with every joint's acceleration within ``eta ddq_max``: this is the
toss of the dual-arm DS made exact in joint space. The stroke's commands are the chords
``dq_k = (q_{k+1} - q_k) / dt`` (exact for the explicit 200 Hz integration) and the release
tick's command is ``dq_r``. The Eq. 26-27 margin of the release solver (a joint has room
``dq^2 / (2 ddq_max)`` to accelerate) is what keeps the stroke within the position limits;
``Stroke.ok`` says whether it did.

References:
  M. Bombile, A. Billard, Sec. 4.3 (Eq. 26-27, the motion range to reach the release
  velocity), Sec. 6 (the toss of the dual-arm controller).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxtoss._precision import highest_precision
from jaxtoss.robot import DualArm, dual_grasp_kinematics
from jaxtoss.robot.closure import project_to_grasp

__all__ = ["Stroke", "toss_stroke"]

#: Fraction of the acceleration limits the stroke uses (the rest absorbs the projection).
STROKE_ACCELERATION_FRACTION = 0.8
#: Longest stroke (ticks): 0.8 s at 200 Hz, above the 0.4 s a joint at 3.14 rad/s needs.
STROKE_TICKS = 160


class Stroke(NamedTuple):
    """A toss stroke, forward in time (index 0 at rest, ``length - 1`` the release).

    Attributes:
      q: (K, 14) configurations of the ticks (padded with the release state).
      dq: (K, 14) commands of the ticks (``dq[length - 1] = dq_r``).
      length: () int32 ticks from the start at rest to the release, included.
      duration: () time from the start to the release (s).
      start_position: (3,) the box's centre at the start (m).
      ok: () bool: at rest within ``K`` ticks and within the position limits.
    """

    q: jax.Array
    dq: jax.Array
    length: jax.Array
    duration: jax.Array
    start_position: jax.Array
    ok: jax.Array


@highest_precision
def toss_stroke(robot: DualArm, q_release, dq_release, box_width, *, dt: float = 0.005,
                ticks: int = STROKE_TICKS,
                fraction: float = STROKE_ACCELERATION_FRACTION) -> Stroke:
    """The stroke that ends in the release state ``(q_release, dq_release)``.

    Single instance; batch with ``jax.vmap``.

    Args:
      robot: the dual arm.
      q_release: (14,) planned release configuration (holding the box).
      dq_release: (14,) planned release joint velocities.
      box_width: () the held box's width (m).
      dt: control period (s).
      ticks: static length of the arrays (the longest stroke).
      fraction: fraction of the acceleration limits used.

    Returns:
      ``Stroke``.
    """
    dtype = q_release.dtype
    a_max = jnp.concatenate([jnp.asarray(a.ddq_max, dtype) for a in robot.arms])
    q_min = jnp.concatenate([jnp.asarray(a.q_min, dtype) for a in robot.arms])
    q_max = jnp.concatenate([jnp.asarray(a.q_max, dtype) for a in robot.arms])

    def back(carry, _):
        q, v = carry
        ratio = jnp.max(jnp.abs(v) / a_max)  # s: the time to stop at the full limits
        moving = ratio > 0
        gamma = fraction / jnp.maximum(ratio, 1e-30)
        scale = jnp.clip(1.0 - dt * gamma, 0.0, 1.0)
        q_prev = project_to_grasp(robot, q - dt * scale * v, box_width, None, iterations=2)
        v_prev = (q - q_prev) / dt  # the chord: what the forward tick commands
        stop = scale <= 0  # the last braking tick: at rest before it
        q_prev = jnp.where(moving & ~stop, q_prev, q)
        v_prev = jnp.where(moving & ~stop, v_prev, 0.0)
        return (q_prev, v_prev), (q_prev, v_prev, moving)

    (_, _), (qs, vs, moving) = jax.lax.scan(back, (q_release, dq_release), None,
                                            length=ticks - 1)
    # Backward samples: 0 = release, i = i ticks before. Moving steps form a prefix.
    n_back = jnp.sum(moving.astype(jnp.int32))  # ticks from rest to the release
    q_all = jnp.concatenate([q_release[None], qs])
    v_all = jnp.concatenate([dq_release[None], vs])
    idx = jnp.clip(n_back - jnp.arange(ticks), 0, ticks - 1)
    q_fwd, v_fwd = q_all[idx], v_all[idx]
    length = n_back + 1
    at_rest = n_back < ticks - 1
    inside = jnp.all((q_all >= q_min - 1e-6) & (q_all <= q_max + 1e-6))
    start = dual_grasp_kinematics(robot, q_fwd[0]).object_position
    return Stroke(q_fwd, v_fwd, length.astype(jnp.int32), n_back.astype(dtype) * dt, start,
                  at_rest & inside & jnp.all(jnp.isfinite(q_all)))
