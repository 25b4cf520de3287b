"""Motion adaptation to the moving target (Sec. 6.3): velocity modulation and attractor adaptation.

**Velocity modulation** (Sec. 6.3.1, Eq. 38-39). The DS is sped up or slowed down by a scalar
``beta >= 0`` without changing its paths or its attractor, ``xdot_d = beta M f_n + f_g``
(Eq. 38), with

    beta = (v_t / v_r) | L_r / (L_t - v_t dt_ff) |                                     (39)

``v_t`` the target's average speed, ``v_r`` the robot's average speed along its predicted path,
``L_r`` the robot's remaining path length to the release, ``L_t`` the target's remaining path
to the intercept and ``dt_ff`` the object's flight time. In times: ``beta = t_robot /
t_target`` with ``t_robot = L_r / v_r`` the time the robot needs to reach the release and
``t_target = L_t / v_t - dt_ff`` the time left before the release must happen. It is bounded
by the robot's speed limit, ``beta <= min(beta_max, v_max / |xdot_d|)`` (the fastest pad), and
``beta >= 0``. Guards (no NaN, no inf):

=============================================  =============================================
case                                           beta (before the bounds)
=============================================  =============================================
``L_t - v_t dt_ff <= 0``: the target is late   the upper bound (hurry). The literal ``|.|`` of
(release now and it has already passed)        Eq. 39 would give a finite, even small, value.
``v_r = 0`` and ``L_r > 0``                    the upper bound (the formula's limit)
``v_r = 0`` and ``L_r = 0``                    1 (robot at rest at the release: nothing to do)
``|xdot_d| = 0``                               the bound is ``beta_max``
=============================================  =============================================

``velocity_modulation`` adds what the authors' controller does around it
(``DualArmControl::computeAdaptationFactors`` and ``computeCommands``): beta is low-pass
filtered (``beta <- 0.9 beta + 0.1 beta_39`` per 5 ms cycle) through a small state, and it is
applied only while the target moves faster than 0.05 m/s and before the release; otherwise
the factor is 1 and the filter restarts from 1. It is also frozen at 1 (the paper's suggestion
at the end of Sec. 7.2.2) within ``freeze_distance`` of the release position, so that the
object is released with the planned velocity and its momentum is not changed just before the
release, and whenever the caller passes ``freeze=True`` (the authors force beta = 1 close to
the object before contact, so that the pads hit it at the designed impact speed). The
authors' speed limit for beta is 1.5 m/s (``vMax_`` of ``DualArmControl``), above the DS's
own saturation of 1.15 m/s, so beta can still speed up a saturated DS by 30 %.

Apply beta to the linear velocities of the pads (as the authors do; angular velocities are
left alone). The toss DS's paths do not depend on it (``jaxtoss.motion.ds``).

**Attractor adaptation** (Sec. 6.3.2, Eq. 40-41). Beta cannot reverse the motion, so the
attractor itself moves between the grasp attractor ``x_d`` and a standby one ``x_stb``:

    x* = alpha x_d + (1 - alpha) x_stb                                                 (40)
    alpha = 1 / (1 + exp(-a (x_I - x_t)^T xdot_t))                                     (41)

a target that approaches the intercept ``x_I`` gives alpha -> 1 (go for the box), one that
stops or moves away alpha -> 0 (retract to standby), and alpha = 1/2 at the tie (moving
across). The authors implement the normalised variant

    alpha = 0.5 (tanh(a ((x_I - x_t) / |x_I - x_t| . xdot_t - tol)) + 1),  a = 100,

which is the same sigmoid (``0.5 (tanh(z) + 1) = 1 / (1 + exp(-2 z))``) of the target's speed
*towards* the intercept instead of that speed times the distance. It is the default here
(``alpha_form="normalized"``), for two reasons: (1) it does not fade as the target nears the
intercept: with Eq. 41 literally, at the release the target is only ``v_t dt_ff`` away, e.g.
0.04 m at 0.10 m/s and a flight of 0.4 s, so ``a (x_I - x_t)^T xdot_t = 0.4`` for ``a = 100``
and alpha = 0.6, pulling the attractor 40 % towards standby just when the robot must go
(and the steepness needed depends on the distance, i.e. on the belt speed and the flight
time); (2) the threshold ``tol`` (0.07 m/s, the authors' ``tolAttractor_``) makes a stopped
target (speed 0) retract fully (alpha ~ 1e-6) rather than leave the robot halfway at 1/2,
while the paper's trial speeds (>= 0.10 m/s) give alpha >= 0.997. ``alpha_form="logistic"``
is Eq. 41 as printed. Degenerate inputs: a target exactly at the intercept has no direction,
its approach speed counts as 0; non-finite input gives 0 (standby, the safe side).

Single-instance pure kernels (jit/vmap-safe, float32 and float64); batch with ``jax.vmap``.

References:
  M. Bombile, A. Billard, "Bimanual dynamic grabbing and tossing of objects onto a moving
  target", Sec. 6.3 (Eq. 38-41) and Sec. 7.2; the authors' ``DualArmControl.cpp``
  (epfl-lasa/iam_dual_arm_control).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxtoss.motion.rotations import slerp

__all__ = [
    "AdaptationConfig",
    "BetaState",
    "VelocityModulation",
    "attractor_adaptation",
    "blend_attractor",
    "blend_rotation",
    "init_beta",
    "velocity_modulation",
    "velocity_modulation_factor",
]

_ALPHA_FORMS = ("normalized", "logistic")
_EPS = 1e-9  # lengths (m), speeds (m/s) and times (s) below it count as zero


@dataclasses.dataclass(frozen=True)
class AdaptationConfig:
    """Settings of the adaptation (hashable: static under jit); the one source of defaults.

    Attributes:
      beta_max: upper bound of beta (the authors' 2).
      beta_min: lower bound of beta (>= 0: the paper's stability condition).
      v_max: speed limit of the adapted pads, ``beta |xdot_d| <= v_max`` (m/s; the authors'
        1.5 of ``DualArmControl``, not the DS saturation).
      beta_filter: weight of the new value in the low-pass filter per call (the authors' 0.1;
        1 switches the filter off).
      min_target_speed: beta is applied only while the target is faster than this (m/s).
      freeze_distance: beta is 1 within this distance of the release position (m; 0: never;
        default 0.5 rho = 0.06 m, the region where the authors' toss DS stops applying it).
      alpha_form: ``"normalized"`` (the authors' variant, default) or ``"logistic"`` (Eq. 41).
      alpha_steepness: ``a`` of the normalised form (1/(m/s)).
      alpha_tol: approach speed at which the normalised alpha is 1/2 (m/s).
      alpha_logistic_steepness: ``a`` of Eq. 41 (s/m^2).
    """

    beta_max: float = 2.0
    beta_min: float = 0.0
    v_max: float = 1.5
    beta_filter: float = 0.1
    min_target_speed: float = 0.05
    freeze_distance: float = 0.06
    alpha_form: str = "normalized"
    alpha_steepness: float = 100.0
    alpha_tol: float = 0.07
    alpha_logistic_steepness: float = 100.0

    def __post_init__(self):
        if self.alpha_form not in _ALPHA_FORMS:
            raise ValueError(f"AdaptationConfig.alpha_form: expected one of {_ALPHA_FORMS}, "
                             f"got {self.alpha_form!r}")
        for name in ("beta_max", "v_max", "alpha_steepness", "alpha_logistic_steepness"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"AdaptationConfig.{name}: must be a finite number > 0, "
                                 f"got {value!r}")
        for name in ("beta_min", "min_target_speed", "freeze_distance", "alpha_tol"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"AdaptationConfig.{name}: must be a finite number >= 0, "
                                 f"got {value!r}")
        if self.beta_min > self.beta_max:
            raise ValueError("AdaptationConfig.beta_min: must not exceed beta_max")
        if not 0 < self.beta_filter <= 1:
            raise ValueError(f"AdaptationConfig.beta_filter: must lie in (0, 1], "
                             f"got {self.beta_filter!r}")


class BetaState(NamedTuple):
    """State of the beta filter.

    Attributes:
      beta: () the filtered beta (1 while the modulation is not applied).
    """

    beta: jax.Array


class VelocityModulation(NamedTuple):
    """Result of ``velocity_modulation``.

    Attributes:
      beta: () the factor to apply to the pads' linear velocities (1 when not applied).
      raw: () Eq. 39 with its guards and bounds, before the filter.
      bound: () its upper bound ``min(beta_max, v_max / max |xdot_d|)``.
      applied: () bool, the modulation is active this cycle.
      valid: () bool, False for non-finite input (then beta = 1).
      state: ``BetaState`` for the next cycle.
    """

    beta: jax.Array
    raw: jax.Array
    bound: jax.Array
    applied: jax.Array
    valid: jax.Array
    state: BetaState


def _dtype(*xs):
    return jnp.result_type(*[jnp.asarray(x) for x in xs], jnp.float32)


def _finite(*xs):
    ok = jnp.asarray(True)
    for x in xs:
        ok = ok & jnp.all(jnp.isfinite(jnp.asarray(x)))
    return ok


def init_beta(dtype=jnp.float32) -> BetaState:
    """The beta filter at rest (beta = 1).

    Args:
      dtype: floating dtype of the state.

    Returns:
      ``BetaState``.
    """
    return BetaState(beta=jnp.ones((), dtype))


def velocity_modulation_factor(target_speed, robot_speed, robot_to_go, target_to_go,
                               flight_time, desired_speed, cfg=AdaptationConfig()):
    """Eq. 39 with its guards and bounds (no filter, no gating).

    Args:
      target_speed: () target's average speed ``v_t`` (m/s).
      robot_speed: () robot's average speed along its predicted path ``v_r`` (m/s).
      robot_to_go: () robot's predicted path length to the release ``L_r`` (m).
      target_to_go: () target's path length to the intercept ``L_t`` (m).
      flight_time: () object's flight time ``dt_ff`` (s).
      desired_speed: (k,) or () norms of the desired (unmodulated) linear velocities of the
        pads, ``|xdot_d|`` (m/s); the fastest sets the bound.
      cfg: ``AdaptationConfig``.

    Returns:
      ``(beta, bound)``: () ``clip(beta_39, beta_min, bound)`` (the table of the module
      docstring for the degenerate cases) and () ``bound = min(beta_max, v_max / max
      |xdot_d|)``. Non-finite input gives ``(1, beta_max)``.

    Single instance; batch with ``jax.vmap``.
    """
    args = (target_speed, robot_speed, robot_to_go, target_to_go, flight_time, desired_speed)
    dt = _dtype(*args)
    ok = _finite(*args)
    v_t, v_r, l_r, l_t, t_ff = (
        jnp.where(ok, jnp.nan_to_num(jnp.asarray(a, dt)), 0.0) for a in args[:5])
    v_des = jnp.max(jnp.abs(jnp.where(ok, jnp.nan_to_num(jnp.asarray(desired_speed, dt)), 0.0)))

    bound = jnp.where(v_des > _EPS, jnp.minimum(cfg.beta_max, cfg.v_max / jnp.where(
        v_des > _EPS, v_des, 1.0)), cfg.beta_max)
    gap = l_t - v_t * t_ff
    late = gap <= _EPS
    still = v_r <= _EPS
    ratio = (v_t / jnp.where(still, 1.0, v_r)) * jnp.abs(l_r / jnp.where(late, 1.0, gap))
    raw = jnp.where(late, bound, jnp.where(still, jnp.where(l_r > _EPS, bound, 1.0), ratio))
    beta = jnp.clip(raw, cfg.beta_min, bound)
    return jnp.where(ok, beta, 1.0), jnp.where(ok, bound, cfg.beta_max)


def velocity_modulation(state, target_speed, robot_speed, robot_to_go, target_to_go,
                        flight_time, desired_speed, cfg=AdaptationConfig(), *,
                        release_distance=jnp.inf, released=False, freeze=False):
    """Velocity modulation of one control cycle: Eq. 39, gated and low-pass filtered.

    Applied (``applied``) while the input is finite, the target is faster than
    ``min_target_speed``, the object is not released, ``freeze`` is False and the robot is
    farther than ``freeze_distance`` from the release position; then
    ``beta = (1 - beta_filter) state.beta + beta_filter beta_39``, else ``beta = 1`` and the
    filter restarts from 1.

    Args:
      state: ``BetaState`` of the previous cycle (``init_beta()`` at the start).
      target_speed: () target's average speed ``v_t`` (m/s).
      robot_speed: () robot's average speed along its predicted path ``v_r`` (m/s).
      robot_to_go: () robot's predicted path length to the release ``L_r`` (m).
      target_to_go: () target's path length to the intercept ``L_t`` (m).
      flight_time: () object's flight time ``dt_ff`` (s).
      desired_speed: (k,) or () norms of the pads' unmodulated desired linear velocities (m/s).
      cfg: ``AdaptationConfig``.
      release_distance: () distance of the object (or the pads' mid-point) to the release
        position (m); ``inf`` if unknown.
      released: () bool, the object has been released.
      freeze: () bool, force beta = 1 (e.g. close to the object before contact).

    Returns:
      ``VelocityModulation``.

    Single instance; batch with ``jax.vmap``.
    """
    raw, bound = velocity_modulation_factor(target_speed, robot_speed, robot_to_go,
                                            target_to_go, flight_time, desired_speed, cfg)
    dt = jnp.result_type(raw, state.beta)
    ok = _finite(target_speed, robot_speed, robot_to_go, target_to_go, flight_time,
                 desired_speed, state.beta)
    dist = jnp.asarray(release_distance, dt)
    near = jnp.where(jnp.isnan(dist), False, dist <= cfg.freeze_distance)
    applied = (ok & (jnp.asarray(target_speed, dt) > cfg.min_target_speed)
               & ~jnp.asarray(released, bool) & ~jnp.asarray(freeze, bool) & ~near)
    prev = jnp.where(ok, jnp.nan_to_num(jnp.asarray(state.beta, dt)), 1.0)
    filtered = (1.0 - cfg.beta_filter) * prev + cfg.beta_filter * raw.astype(dt)
    beta = jnp.where(applied, filtered, 1.0).astype(dt)
    return VelocityModulation(beta=beta, raw=raw.astype(dt), bound=bound.astype(dt),
                              applied=applied, valid=ok, state=BetaState(beta=beta))


def attractor_adaptation(target_position, target_velocity, intercept, cfg=AdaptationConfig()):
    """Attractor adaptation factor alpha (Eq. 41, or the authors' normalised form).

    Args:
      target_position: (3,) target position ``x_t`` (m).
      target_velocity: (3,) target velocity ``xdot_t`` (m/s).
      intercept: (3,) intercept point ``x_I`` (m).
      cfg: ``AdaptationConfig`` (``alpha_form``, ``alpha_steepness``, ``alpha_tol``,
        ``alpha_logistic_steepness``).

    Returns:
      () alpha in [0, 1]: -> 1 for a target approaching the intercept, -> 0 for one that
      stops or moves away; 0 for non-finite input.

    Single instance; batch with ``jax.vmap``.
    """
    dt = _dtype(target_position, target_velocity, intercept)
    ok = _finite(target_position, target_velocity, intercept)
    x_t, v_t, x_i = (jnp.where(ok, jnp.nan_to_num(jnp.asarray(a, dt)), 0.0)
                     for a in (target_position, target_velocity, intercept))
    d = x_i - x_t
    if cfg.alpha_form == "normalized":
        sq = jnp.sum(d * d)
        has_dir = sq > _EPS * _EPS
        u = jnp.where(has_dir, jnp.dot(d, v_t) / jnp.sqrt(jnp.where(has_dir, sq, 1.0)), 0.0)
        alpha = 0.5 * (jnp.tanh(cfg.alpha_steepness * (u - cfg.alpha_tol)) + 1.0)
    else:
        alpha = jax.nn.sigmoid(cfg.alpha_logistic_steepness * jnp.dot(d, v_t))
    return jnp.where(ok, alpha, 0.0)


def blend_attractor(alpha, desired, standby):
    """Eq. 40: the adapted attractor ``alpha x_d + (1 - alpha) x_stb``.

    Args:
      alpha: () adaptation factor in [0, 1].
      desired: (...) desired attractor ``x_d`` (e.g. (3,) or the pads' (2, 3)).
      standby: (...) standby attractor ``x_stb``, same shape.

    Returns:
      (...) the blended attractor.

    Single instance; batch with ``jax.vmap``.
    """
    desired, standby = jnp.asarray(desired), jnp.asarray(standby)
    alpha = jnp.asarray(alpha, jnp.result_type(desired, standby))
    return alpha * desired + (1.0 - alpha) * standby


def blend_rotation(alpha, desired, standby):
    """Eq. 40 for a rotation: the geodesic ``slerp(R_stb, R_d, alpha)``.

    Args:
      alpha: () adaptation factor in [0, 1].
      desired: (3, 3) desired rotation.
      standby: (3, 3) standby rotation.

    Returns:
      (3, 3) the blended rotation (``standby`` at 0, ``desired`` at 1).

    Single instance; batch with ``jax.vmap``.
    """
    return slerp(standby, desired, alpha)
