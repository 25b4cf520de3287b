"""Interception: where to meet the moving target, and when to start (Sec. 5 end, Sec. 6.2).

Problem P1 of Bombile & Billard. The target (a tray on the conveyor) moves along a rectilinear
path; from estimates of its position ``p`` and velocity ``v`` its future positions are
predicted at constant velocity, ``x^t(t) = p + t v`` (``predict_target``), and its average
speed ``v_bar^t`` is estimated from a window of velocity measurements (``average_speed``,
Sec. 6.2 item 1).

``select_intercept`` (end of Sec. 5): the intercept ``x_I^*`` is the point of the predicted path,
within ``[min_time, horizon]``, of highest tossable likelihood ``P(x | M_toss)`` (Eq. 30); it is
tossable when that likelihood reaches the workspace threshold ``delta_toss``. The path is
sampled on ``n_samples`` times; the best sample is refined by golden-section search on the
bracket of its two neighbours (``jaxtoss.flight.shooting.golden_section_max``, the one
golden-section search of jaxtoss), then polished by Newton steps on the score's time derivative
(jax autodiff), so the answer does not depend on the sampling grid (for a likelihood unimodal
within one grid step around the best sample). Golden section alone stalls at about
``sqrt(eps)`` in time (comparisons of likelihoods near a maximum); the Newton steps bring it
to the rounding level (the accuracy reached is in the tests and ``docs/workspace.md``). The
paper describes the target by a set of points; pass their offsets from the target centre as
``offsets`` and the score is their mean likelihood.

``state_to_go`` (Eq. 32-37): the interception happens at ``t_* = t_r + dt_ff`` (Eq. 33), the
robot taking ``L_r / v_bar^r`` from its start ``t_0`` to the release (Eq. 34-35). The target's
state-to-go, its position when the robot must start, lies a distance
``L_t = v_bar^t (L_r / v_bar^r + dt_ff)`` (Eq. 37) back along its path from ``x_I^*`` (Eq. 36).

``linear_ds_motion`` (``jaxtoss.planning.robot_motion``, re-exported here) estimates the
robot's path length ``L_r`` and average speed ``v_bar^r`` (Sec. 6.2 items 2-3, Eq. 35) from a
stable linear DS to the release position, in closed form.

Settings: ``InterceptConfig`` (the intercept search) and ``MotionEstimateConfig`` (the linear
DS) are the one source of the defaults of ``select_intercept`` and ``linear_ds_motion``
(hashable; static under jit; Hydra structured configs through ``jaxtoss.config``).

Everything is jit-able; bad input yields a status (``InterceptStatus``), never an exception
inside jit and never a NaN. Eager calls check shapes (``ValueError`` naming the argument);
non-finite values become ``INVALID_INPUT`` in both modes. Placeholders of a failed item:
``Intercept`` and ``StateToGo`` hold zeros (finite: the planner computes with them under its
status); a ``RobotMotion`` that never arrives (invalid input) has ``duration = inf`` ("not
reached" is inf) with ``reached`` False.

Batching: ``predict_target`` and ``average_speed`` broadcast over leading batch dimensions
(``jaxtoss._batching``); ``select_intercept``, ``state_to_go`` and ``linear_ds_motion`` are
single instance: batch them with ``jax.vmap``. The ``workspace`` is any object with
``.likelihood(x (..., 3)) -> (...)`` and ``.threshold``
(``jaxtoss.planning.workspace.TossableWorkspace`` or a stand-in); under ``jax.jit`` it must be
a pytree or be closed over.

References:
  M. Bombile, A. Billard, "Bimanual dynamic grabbing and tossing of objects onto a moving
  target", Sec. 5 (Eq. 30 and the choice of the interception point), Sec. 6.2, Eq. 32-37.
"""

from __future__ import annotations

import dataclasses
import enum
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxtoss._batching import broadcast_apply
from jaxtoss._checks import check_array
from jaxtoss._precision import highest_precision
from jaxtoss.flight.shooting import golden_section_max
from jaxtoss.planning.robot_motion import (
    DS_ARRIVAL_TOL,
    DS_GAIN,
    DS_MAX_SPEED,
    DS_MAX_TIME,
    MotionEstimateConfig,
    RobotMotion,
    _float,
    ds_motion_kernel,
    linear_ds_motion,
)
from jaxtoss.status import register

__all__ = [
    "DEFAULT_HORIZON",
    "DEFAULT_NEWTON_ITERATIONS",
    "DEFAULT_REFINE_ITERATIONS",
    "DEFAULT_SAMPLES",
    "DS_ARRIVAL_TOL",
    "DS_GAIN",
    "DS_MAX_SPEED",
    "DS_MAX_TIME",
    "STATIONARY_SPEED",
    "Intercept",
    "InterceptConfig",
    "InterceptStatus",
    "MotionEstimateConfig",
    "RobotMotion",
    "StateToGo",
    "average_speed",
    "ds_motion_kernel",
    "linear_ds_motion",
    "predict_target",
    "select_intercept",
    "state_to_go",
]

DEFAULT_HORIZON = 10.0
"""Prediction horizon (s): the default tray (y = 2.0 m at 0.3 m/s) crosses y = -1 m within it."""

DEFAULT_SAMPLES = 201
"""Samples of the predicted path (before the golden-section refinement)."""

DEFAULT_REFINE_ITERATIONS = 30
"""Golden-section iterations on the best sample's bracket: the bracket shrinks by 0.618 each,
to about 1e-6 of a grid step, below float32 resolution of the time."""

DEFAULT_NEWTON_ITERATIONS = 2
"""Newton steps after the golden section: it leaves ~sqrt(eps) error, two quadratic steps
reach the rounding level."""

STATIONARY_SPEED = 1e-3
"""Target speeds at or below this count as standing still (m/s)."""


@dataclasses.dataclass(frozen=True)
class InterceptConfig:
    """Search of the intercept on the target's path (``select_intercept``; hashable settings).

    Attributes:
      horizon: latest intercept time searched (s).
      min_time: earliest intercept time searched (s).
      n_samples: path samples before the golden-section refinement.
      refine_iterations: golden-section iterations on the best sample's bracket.
      newton_iterations: Newton steps on the likelihood's time derivative after that.
      stationary_speed: slower counts as standing still (m/s).
      robot_origin: (3,) the target recedes when its horizontal distance to this grows (m).
    """

    horizon: float = DEFAULT_HORIZON
    min_time: float = 0.0
    n_samples: int = DEFAULT_SAMPLES
    refine_iterations: int = DEFAULT_REFINE_ITERATIONS
    newton_iterations: int = DEFAULT_NEWTON_ITERATIONS
    stationary_speed: float = STATIONARY_SPEED
    robot_origin: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self):
        object.__setattr__(self, "robot_origin", tuple(float(c) for c in self.robot_origin))
        if len(self.robot_origin) != 3:
            raise ValueError(f"robot_origin: expected 3 numbers, got {self.robot_origin!r}")
        if int(self.n_samples) < 3:
            raise ValueError(f"n_samples: expected at least 3, got {self.n_samples!r}")
        for name in ("refine_iterations", "newton_iterations"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"{name}: expected >= 0, got {getattr(self, name)!r}")
        if not 0 <= self.min_time < self.horizon:
            raise ValueError(f"min_time, horizon: need 0 <= min_time < horizon, got "
                             f"{self.min_time!r}, {self.horizon!r}")


@register({
    "NO_TOSSABLE_POINT": "the target's path never reaches the tossable likelihood threshold "
    "within the horizon",
    "TARGET_STATIONARY": "the target stands still: its current position is the only candidate "
    "(the robot may start at once when it is tossable)",
    "MOVING_AWAY": "the target moves away from the robot with no tossable point ahead",
    "INVALID_INPUT": "non-finite input, or an empty or negative time window or speed",
    "TOO_LATE": "the robot would have had to start in the past",
})
class InterceptStatus(enum.IntEnum):
    """Why an interception plan is or is not usable (``Intercept.status``, ``StateToGo.status``;
    codes of ``jaxtoss.status``)."""

    OK = 0
    NO_TOSSABLE_POINT = 201  # the path within the horizon never reaches the threshold
    TARGET_STATIONARY = 202  # speed below ``stationary_speed``: no path to search, no timing
    MOVING_AWAY = 203  # receding from the robot with no tossable point ahead
    INVALID_INPUT = 204  # non-finite input, or an empty / negative time window or speed
    TOO_LATE = 205  # (state_to_go) the robot would have had to start in the past


class Intercept(NamedTuple):
    """The chosen interception point on the target's path.

    Attributes:
      position: (3,) intercept point ``x_I^*`` (world frame, m); the best point of the path
        even when not ``tossable``; the current position for a stationary target; zeros for
        invalid input.
      time: () time from now at which the target reaches it (s).
      likelihood: () tossable likelihood there (Eq. 30; the mean over ``offsets`` if given).
      tossable: () bool, ``likelihood >= workspace.threshold``.
      status: () int32 ``InterceptStatus``.
      direction: (3,) unit direction of the target's motion (zeros when stationary).
      distance: () path length from the current position to the intercept (m).
    """

    position: jax.Array
    time: jax.Array
    likelihood: jax.Array
    tossable: jax.Array
    status: jax.Array
    direction: jax.Array
    distance: jax.Array


class StateToGo(NamedTuple):
    """When the robot must start so that the object meets the target at ``x_I^*`` (Eq. 33-37).

    Attributes:
      position: (3,) target's state-to-go ``x^t(t_0)``, Eq. 36 (m).
      distance: () path length ``L(x_I^*, x^t(t_0))`` the target covers from ``t_0`` to
        ``t_*``, Eq. 37 (m).
      robot_duration: () robot motion time ``t_r - t_0 = L_r / v_bar^r``, Eq. 34 (s).
      interception_duration: () ``t_* - t_0`` = robot motion + flight time, Eq. 33 (s).
      start_time: () ``t_0`` relative to now (s): when the target, moving at ``v_bar^t``,
        reaches ``position``; negative means too late.
      status: () int32 ``InterceptStatus``: the intercept's own status if not OK, else
        ``INVALID_INPUT`` or ``TOO_LATE`` or ``OK``.
    """

    position: jax.Array
    distance: jax.Array
    robot_duration: jax.Array
    interception_duration: jax.Array
    start_time: jax.Array
    status: jax.Array


# --------------------------------------------------------------------------------------------
# Target prediction (Sec. 5 end, Sec. 6.2 item 1).


def predict_target(position, velocity, times):
    """Future target positions at constant velocity along its path, ``x^t(t) = p + t v``.

    Args:
      position: (..., 3) current target position estimate (m).
      velocity: (..., 3) current target velocity estimate (m/s).
      times: (T,) times from now (s).

    Returns:
      (..., T, 3) predicted positions.

    Broadcasts over leading batch dimensions (of all three arguments).
    """
    check_array("position", position, last_dims=(3,), finite=False)
    check_array("velocity", velocity, last_dims=(3,), finite=False)
    check_array("times", times, finite=False)
    if jnp.ndim(times) < 1:
        raise ValueError(f"times: expected shape (..., T), got {jnp.shape(times)}")
    dtype = _float(position, velocity, times)
    args = [jnp.asarray(a, dtype) for a in (position, velocity, times)]
    return broadcast_apply(_predict_one, args, (1, 1, 1))


def _predict_one(p, v, times):
    """p, v: (3,); times: (T,) -> (T, 3)."""
    return p + times[:, None] * v


def average_speed(velocities, weights=None):
    """Average target speed ``v_bar^t`` over a window of velocity measurements (Sec. 6.2).

    Args:
      velocities: (..., W, 3) velocity measurements of the window (m/s).
      weights: (..., W) non-negative weights (e.g. an exponential forgetting); uniform if None.

    Returns:
      (...,) weighted mean of the measured speeds ``|v_i|`` (m/s).

    Broadcasts over leading batch dimensions.
    """
    check_array("velocities", velocities, last_dims=(3,), finite=False)
    if jnp.ndim(velocities) < 2:
        raise ValueError(f"velocities: expected shape (..., W, 3), got {jnp.shape(velocities)}")
    dtype = _float(velocities)
    vel = jnp.asarray(velocities, dtype)
    if weights is None:
        w = jnp.ones(vel.shape[-2], dtype)
    else:
        check_array("weights", weights, finite=False)
        w = jnp.asarray(weights, dtype)
    return broadcast_apply(_average_speed_one, (vel, w), (2, 1))


def _average_speed_one(velocities, weights):
    """velocities: (W, 3); weights: (W,) -> () weighted mean speed."""
    speeds = jnp.linalg.norm(velocities, axis=-1)
    return jnp.sum(weights * speeds) / jnp.sum(weights)


# --------------------------------------------------------------------------------------------
# Intercept selection (Sec. 5 end).


def select_intercept(workspace, target_position, target_velocity, *, horizon=DEFAULT_HORIZON,
                     min_time=0.0, n_samples: int = DEFAULT_SAMPLES,
                     refine_iterations: int = DEFAULT_REFINE_ITERATIONS,
                     newton_iterations: int = DEFAULT_NEWTON_ITERATIONS, offsets=None,
                     stationary_speed=STATIONARY_SPEED, robot_origin=(0.0, 0.0, 0.0)):
    """The point of the target's predicted path with the highest tossable likelihood.

    Single instance; batch with ``jax.vmap`` (the defaults are those of ``InterceptConfig``).

    Args:
      workspace: object with ``.likelihood(x (..., 3)) -> (...)`` and ``.threshold`` (e.g.
        ``jaxtoss.planning.workspace.TossableWorkspace``).
      target_position: (3,) current target position estimate (m).
      target_velocity: (3,) current target velocity estimate (m/s).
      horizon: () latest intercept time searched (s).
      min_time: () earliest intercept time searched (s), e.g. a lower bound of robot motion
        plus flight; ``0 <= min_time < horizon``.
      n_samples: static number of path samples, >= 3.
      refine_iterations: static golden-section iterations on the best sample's bracket.
      newton_iterations: static Newton steps on the score's time derivative after that (jax
        autodiff through ``workspace.likelihood``, which must then be differentiable; a step
        is kept only where the score is concave and the step stays in the bracket). With both
        0 the best sample is returned.
      offsets: (P, 3) points describing the target relative to its centre (e.g. tray corners);
        the score of a path point is their mean likelihood. None: the centre alone.
      stationary_speed: () speeds at or below this count as standing still (m/s).
      robot_origin: (3,) point the target recedes from when its horizontal distance to it
        grows (``MOVING_AWAY``); the dual-arm frame origin by default.

    Returns:
      ``Intercept``. Status: ``INVALID_INPUT`` (non-finite input, bad time window),
      ``TARGET_STATIONARY`` (position = the current one, tossable says if it is tossable),
      ``OK`` (a tossable point was found), ``MOVING_AWAY`` (none, and the target recedes from
      ``robot_origin``), ``NO_TOSSABLE_POINT`` (none, the target not receding). For
      ``INVALID_INPUT`` every field is a finite placeholder (zeros).

    Raises:
      ValueError: (eagerly) wrong shapes, ``n_samples < 3`` or ``refine_iterations < 0``.
    """
    check_array("target_position", target_position, last_dims=(3,), finite=False)
    check_array("target_velocity", target_velocity, last_dims=(3,), finite=False)
    for name, value in (("target_position", target_position),
                        ("target_velocity", target_velocity)):
        if jnp.shape(value) != (3,):
            raise ValueError(f"{name}: expected shape (3,), got {jnp.shape(value)}; "
                             "batch with jax.vmap")
    if offsets is not None:
        check_array("offsets", offsets, last_dims=(3,), finite=False)
        if jnp.ndim(offsets) != 2:
            raise ValueError(f"offsets: expected shape (P, 3), got {jnp.shape(offsets)}")
    if int(n_samples) < 3:
        raise ValueError(f"n_samples: expected at least 3, got {n_samples}")
    for name, value in (("refine_iterations", refine_iterations),
                        ("newton_iterations", newton_iterations)):
        if int(value) < 0:
            raise ValueError(f"{name}: expected >= 0, got {value}")
    dtype = _float(target_position, target_velocity, horizon)
    args = [jnp.asarray(a, dtype) for a in (target_position, target_velocity, horizon, min_time,
                                             stationary_speed, robot_origin)]
    offsets = jnp.zeros((1, 3), dtype) if offsets is None else jnp.asarray(offsets, dtype)
    return _intercept_jit(workspace, *args, offsets, int(n_samples), int(refine_iterations),
                          int(newton_iterations))


@highest_precision
def _score(workspace, offsets, x):
    """(...,) mean likelihood of the target's points at centre positions x (..., 3); finite."""
    lik = jnp.mean(workspace.likelihood(x[..., None, :] + offsets), axis=-1)
    return jnp.where(jnp.isfinite(lik), lik, 0.0)


@highest_precision
def _intercept_kernel(workspace, p, v, horizon, min_time, stationary_speed, origin, offsets,
                      n_samples, refine_iterations, newton_iterations):
    """The kernel of ``select_intercept`` (pure, unchecked; the planner calls it inside its
    jit): p, v, origin (3,); horizon, min_time, stationary_speed (); offsets (P, 3); the three
    counts static Python ints."""
    dtype = p.dtype
    finite = (jnp.all(jnp.isfinite(p)) & jnp.all(jnp.isfinite(v)) & jnp.isfinite(horizon)
              & jnp.isfinite(min_time) & jnp.all(jnp.isfinite(offsets))
              & jnp.all(jnp.isfinite(origin)) & jnp.isfinite(stationary_speed))
    valid = finite & (min_time >= 0) & (horizon > min_time)
    # Finite stand-ins where invalid: nothing below sees a NaN.
    p = jnp.where(valid, p, 0.0)
    v = jnp.where(valid, v, 0.0)
    lo_t = jnp.where(valid, min_time, 0.0)
    hi_t = jnp.where(valid, horizon, 1.0)
    speed = jnp.linalg.norm(v)
    moving = speed > stationary_speed
    direction = jnp.where(moving, v / jnp.where(moving, speed, 1.0), 0.0)

    def score_at(t):
        return _score(workspace, offsets, p + t * v)

    times = jnp.linspace(0.0, 1.0, n_samples, dtype=dtype) * (hi_t - lo_t) + lo_t
    scores = score_at(times[:, None])
    best = jnp.argmax(scores)
    t_best, s_best = times[best], scores[best]
    bracket_lo = times[jnp.maximum(best - 1, 0)]
    bracket_hi = times[jnp.minimum(best + 1, n_samples - 1)]
    if refine_iterations:
        t_ref, s_ref = golden_section_max(score_at, bracket_lo, bracket_hi, refine_iterations)
        better = s_ref > s_best
        t_best = jnp.where(better, t_ref, t_best)
        s_best = jnp.where(better, s_ref, s_best)
    # Newton on the score's derivative: comparisons stall at ~sqrt(eps), the derivative does
    # not. A step is taken only where the score is concave and stays in the bracket.
    d1 = jax.grad(score_at)
    d2 = jax.grad(d1)
    for _ in range(newton_iterations):
        g, h = d1(t_best), d2(t_best)
        t_new = t_best - g / jnp.where(h < 0, h, -1.0)
        ok = (h < 0) & jnp.isfinite(t_new) & (t_new >= bracket_lo) & (t_new <= bracket_hi)
        t_best = jnp.where(ok, t_new, t_best)
    if newton_iterations:
        s_best = score_at(t_best)
    threshold = jnp.asarray(workspace.threshold, dtype)
    # A standing target: its current position is the only candidate.
    t_best = jnp.where(moving, t_best, 0.0)
    s_here = score_at(jnp.zeros((), dtype))
    s_best = jnp.where(moving, s_best, s_here)
    tossable = valid & (s_best >= threshold)
    rel = (p - origin)[:2]
    receding = jnp.dot(rel, v[:2]) > 0
    status = jnp.where(
        ~valid, InterceptStatus.INVALID_INPUT,
        jnp.where(~moving, InterceptStatus.TARGET_STATIONARY,
                  jnp.where(tossable, InterceptStatus.OK,
                            jnp.where(receding, InterceptStatus.MOVING_AWAY,
                                      InterceptStatus.NO_TOSSABLE_POINT)))).astype(jnp.int32)
    zero = jnp.zeros((), dtype)
    return Intercept(
        position=jnp.where(valid, p + t_best * v, 0.0),
        time=jnp.where(valid, t_best, zero),
        likelihood=jnp.where(valid, s_best, zero),
        tossable=tossable,
        status=status,
        direction=direction,
        distance=jnp.where(valid, t_best * speed, zero),
    )


_intercept_jit = jax.jit(_intercept_kernel, static_argnums=(8, 9, 10))


# --------------------------------------------------------------------------------------------
# State-to-go (Sec. 6.2, Eq. 32-37).


def state_to_go(intercept: Intercept, flight_time, *, robot_path_length, robot_average_speed,
                target_average_speed):
    """The target's state-to-go: where it is when the robot must start (Eq. 33-37).

    Single instance; batch with ``jax.vmap``.

    Args:
      intercept: the ``Intercept`` of ``select_intercept`` (its ``position`` is ``x_I^*``, its
        ``direction`` the target's direction of motion, its ``distance`` the path length from
        the target's current position).
      flight_time: () free-flight time ``dt_ff`` from release to ``x_I^*`` (s), e.g.
        ``jaxtoss.flight.projectile.landing(release.position, release.velocity, eta, x_I[2]).time``.
      robot_path_length: () robot path length ``L_r`` from its start to the release (m), Eq. 35
        (``linear_ds_motion(...).path_length``).
      robot_average_speed: () robot average speed ``v_bar^r`` on that path (m/s), > 0 unless
        ``robot_path_length`` is 0.
      target_average_speed: () target average speed ``v_bar^t`` (m/s; ``average_speed``).

    Returns:
      ``StateToGo``; ``start_time = (intercept.distance - distance) / v_bar^t``, which equals
      ``intercept.time - interception_duration`` when ``v_bar^t`` is the speed the intercept was
      predicted with. For a stationary target (status ``TARGET_STATIONARY``) the robot may start
      now: ``position`` is the intercept, ``distance`` and ``start_time`` are 0. Non-finite or
      negative inputs give ``INVALID_INPUT`` (zeros, never NaN); ``start_time < 0`` gives
      ``TOO_LATE``.
    """
    for name, value in (("flight_time", flight_time), ("robot_path_length", robot_path_length),
                        ("robot_average_speed", robot_average_speed),
                        ("target_average_speed", target_average_speed)):
        check_array(name, value, finite=False)
    dtype = jnp.result_type(intercept.position, jnp.float32)
    args = [jnp.asarray(a, dtype) for a in (flight_time, robot_path_length, robot_average_speed,
                                             target_average_speed)]
    return _state_to_go_jit(intercept, *args)


def _state_to_go_kernel(intercept, flight_time, path_length, robot_speed, target_speed):
    """The kernel of ``state_to_go`` (pure, unchecked; scalars () of one dtype)."""
    finite = (jnp.isfinite(flight_time) & jnp.isfinite(path_length) & jnp.isfinite(robot_speed)
              & jnp.isfinite(target_speed))
    valid = (finite & (flight_time >= 0) & (path_length >= 0) & (target_speed >= 0)
             & ((robot_speed > 0) | (path_length == 0)))
    flight_time = jnp.where(valid, flight_time, 0.0)
    path_length = jnp.where(valid, path_length, 0.0)
    robot_speed = jnp.where(valid & (robot_speed > 0), robot_speed, 1.0)
    target_speed = jnp.where(valid, target_speed, 0.0)
    status_in = intercept.status
    stationary = status_in == InterceptStatus.TARGET_STATIONARY
    robot_duration = path_length / robot_speed  # Eq. 34, first term
    duration = robot_duration + flight_time  # Eq. 33-34: t_* - t_0
    moving = ~stationary & (target_speed > 0)
    distance = jnp.where(moving, target_speed * duration, 0.0)  # Eq. 37
    position = intercept.position - intercept.direction * distance  # Eq. 36
    start = jnp.where(moving, (intercept.distance - distance)
                      / jnp.where(moving, target_speed, 1.0), 0.0)
    status = jnp.where(
        (status_in != InterceptStatus.OK) & ~stationary, status_in,
        jnp.where(~valid | (~stationary & ~moving), InterceptStatus.INVALID_INPUT,
                  jnp.where(start < 0, InterceptStatus.TOO_LATE, status_in))).astype(jnp.int32)
    return StateToGo(
        position=jnp.where(valid, position, 0.0),
        distance=jnp.where(valid, distance, 0.0),
        robot_duration=jnp.where(valid, robot_duration, 0.0),
        interception_duration=jnp.where(valid, duration, 0.0),
        start_time=jnp.where(valid, start, 0.0),
        status=status,
    )


_state_to_go_jit = jax.jit(_state_to_go_kernel)
