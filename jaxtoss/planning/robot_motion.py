"""The robot's path to the release under a linear DS (Sec. 6.2 items 2-3, Eq. 34-35).

``linear_ds_motion`` estimates ``L_r`` and ``v_bar^r`` (Sec. 6.2 items 2-3) from a stable
*linear* DS ``xdot = -K (x - x_r)`` from the current position to the release position, with an
optional speed saturation ``|xdot| <= v_max``, in closed form (the paper forward-integrates it;
the closed form is that integral, exactly). This is the approximation the paper describes for
the estimate; the dual-arm modulated DS of Eq. 31 (reach, grab and toss) is a later stage
(motion). Without saturation the path is the straight segment, of length ``|x_0 - x_r| - tol``
up to the stopping distance ``tol``, covered in ``ln(|x_0 - x_r| / tol) / K`` seconds.

Settings: ``MotionEstimateConfig``, the one source of the defaults of ``linear_ds_motion``
(hashable; static under jit; a Hydra structured config through ``jaxtoss.config``). A
non-finite input or a non-positive gain, speed or tolerance never arrives: ``duration`` inf
("not reached" is inf), ``reached`` False, never a NaN. ``linear_ds_motion`` checks shapes
eagerly (``ValueError``); ``ds_motion_kernel`` is its single-instance kernel: batch it with
``jax.vmap``. The planner combines the result with the intercept
(``jaxtoss.planning.interception``: ``state_to_go``, Eq. 33-37).

References:
  M. Bombile, A. Billard, "Bimanual dynamic grabbing and tossing of objects onto a moving
  target", Sec. 6.2 (items 2-3, Eq. 34-35).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxtoss._checks import check_array

__all__ = [
    "DS_ARRIVAL_TOL",
    "DS_GAIN",
    "DS_MAX_SPEED",
    "DS_MAX_TIME",
    "MotionEstimateConfig",
    "RobotMotion",
    "ds_motion_kernel",
    "linear_ds_motion",
]

DS_GAIN = 1.5
"""Gain K of the linear DS (1/s): the authors' absolute-motion gain (reference setup)."""

DS_MAX_SPEED = 1.15
"""Speed saturation of the linear DS (m/s): the authors' maximum end-effector speed."""

DS_ARRIVAL_TOL = 0.01
"""Distance to the release position that counts as arrived (m): a choice (the linear DS only
approaches exponentially; the paper's toss DS passes the release point at speed)."""

DS_MAX_TIME = 10.0
"""Longest robot motion counted as arriving (s), the prediction horizon."""


@dataclasses.dataclass(frozen=True)
class MotionEstimateConfig:
    """The linear DS that estimates the robot's path to the release (Sec. 6.2, Eq. 35;
    ``linear_ds_motion``; hashable settings).

    Attributes:
      gain: DS gain K (1/s).
      max_speed: speed saturation (m/s); None for none.
      tol: distance to the release position counted as arrived (m).
      max_time: longest motion counted as arriving (s).
    """

    gain: float = DS_GAIN
    max_speed: float | None = DS_MAX_SPEED
    tol: float = DS_ARRIVAL_TOL
    max_time: float = DS_MAX_TIME

    def __post_init__(self):
        for name in ("gain", "tol", "max_time"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: expected > 0, got {getattr(self, name)!r}")
        if self.max_speed is not None and not self.max_speed > 0:
            raise ValueError(f"max_speed: expected > 0 or None, got {self.max_speed!r}")


class RobotMotion(NamedTuple):
    """Robot path to the release position under the linear DS (Eq. 35, Sec. 6.2 items 2-3).

    Attributes:
      path_length: () ``L(x^r(t_r), x^r(t_0)) = int |xdot| dt`` (m).
      duration: () time to come within ``tol`` of the release position (s); inf when it
        never does (invalid input).
      average_speed: () ``v_bar^r = path_length / duration`` (m/s; 0 when already there or
        never arriving).
      reached: () bool, within ``tol`` before ``max_time`` (and finite input).
    """

    path_length: jax.Array
    duration: jax.Array
    average_speed: jax.Array
    reached: jax.Array


def _float(*xs):
    return jnp.result_type(*(jnp.asarray(x) for x in xs), jnp.float32)


# --------------------------------------------------------------------------------------------
# Robot path length and average speed from a linear DS (Sec. 6.2 items 2-3).


def linear_ds_motion(start_position, release_position, *, gain=DS_GAIN, max_speed=DS_MAX_SPEED,
                     tol=DS_ARRIVAL_TOL, max_time=DS_MAX_TIME):
    """Path length and average speed of ``xdot = -K (x - x_r)`` from ``x_0`` to ``x_r`` (Eq. 35).

    The DS moves the position straight towards ``x_r``; with the speed saturated at
    ``v_max`` the distance ``d`` first falls at ``v_max`` (while ``K d > v_max``), then
    exponentially, ``d(t) = d_s exp(-K t)`` from ``d_s = v_max / K``. The motion ends when
    ``d = tol``; so, exactly (no integration),

        duration = (d_0 - d_s) / v_max + ln(d_s / tol) / K     (d_0 > d_s > tol),
        path length = d_0 - tol,

    and the obvious limits of it otherwise.

    Args:
      start_position: (3,) current robot (object) position ``x^r(t_0)`` (m); for the dual arm the
        absolute position of the two end-effectors (the paper's footnote 7).
      release_position: (3,) release position ``x^r(t_r)`` (m).
      gain: () DS gain K (1/s); ``DS_GAIN`` by default.
      max_speed: () speed saturation (m/s), None for none; ``DS_MAX_SPEED`` by default.
      tol: () distance to the release position that counts as arrived (m), > 0. The linear
        DS approaches ``x_r`` only exponentially, so the duration grows as
        ``ln(|x_0 - x_r| / tol) / K``; ``DS_ARRIVAL_TOL`` by default.
      max_time: () longest motion counted as arriving (s).

    Returns:
      ``RobotMotion``; ``reached`` False when the motion takes longer than ``max_time`` (the
      values are then those of the whole motion). When the input is non-finite or the gain,
      speed or tolerance not positive the robot never arrives: ``duration`` inf,
      ``path_length`` and ``average_speed`` 0, ``reached`` False.

    Single instance; batch with ``jax.vmap`` (``ds_motion_kernel``; the defaults are those of
    ``MotionEstimateConfig``).
    """
    check_array("start_position", start_position, last_dims=(3,), finite=False)
    check_array("release_position", release_position, last_dims=(3,), finite=False)
    dtype = _float(start_position, release_position, gain)
    vmax = math.inf if max_speed is None else max_speed
    args = [jnp.asarray(a, dtype) for a in (start_position, release_position, gain, vmax,
                                             tol, max_time)]
    return _ds_motion_jit(*args)


def ds_motion_kernel(x0, xr, gain, vmax, tol, max_time):
    """The kernel of ``linear_ds_motion`` (pure, traceable; scalars may be Python floats).

    x0, xr: (3,) start and release positions (m); gain, vmax, tol, max_time: () as in
    ``linear_ds_motion`` (``vmax`` inf for no saturation). Single instance; batch with
    ``jax.vmap``.
    """
    dtype = jnp.result_type(x0, jnp.float32)
    vmax = jnp.inf if vmax is None else vmax
    x0, xr = jnp.asarray(x0, dtype), jnp.asarray(xr, dtype)
    gain, vmax, tol, max_time = (jnp.asarray(a, dtype) for a in (gain, vmax, tol, max_time))
    valid = (jnp.all(jnp.isfinite(x0)) & jnp.all(jnp.isfinite(xr)) & jnp.isfinite(gain)
             & (gain > 0) & (vmax > 0) & jnp.isfinite(tol) & (tol > 0))
    gain = jnp.where(valid, gain, 1.0)
    vmax = jnp.where(valid, vmax, 1.0)
    tol = jnp.where(valid, tol, 1.0)
    d0 = jnp.where(valid, jnp.linalg.norm(jnp.where(valid, x0 - xr, 0.0)), 0.0)
    d_s = vmax / gain  # below this distance the DS is no longer saturated
    moving = d0 > tol
    d_lin_end = jnp.maximum(d_s, tol)  # the saturated part ends here
    t_lin = jnp.where(d0 > d_lin_end, (d0 - d_lin_end) / vmax, 0.0)
    d_exp_start = jnp.minimum(d0, d_s)
    t_exp = jnp.where(d_exp_start > tol,
                      jnp.log(jnp.maximum(d_exp_start, tol) / tol) / gain, 0.0)
    duration = jnp.where(moving, t_lin + t_exp, 0.0)
    length = jnp.where(moving, d0 - tol, 0.0)
    speed = jnp.where(duration > 0, length / jnp.where(duration > 0, duration, 1.0), 0.0)
    return RobotMotion(
        path_length=jnp.where(valid, length, 0.0),
        duration=jnp.where(valid, duration, jnp.inf),  # invalid: never arrives
        average_speed=jnp.where(valid, speed, 0.0),
        reached=valid & (duration <= max_time),
    )


_ds_motion_jit = jax.jit(ds_motion_kernel)
