"""Scenarios: the tray on the conveyor, its belt-speed profile, its measurement, per episode.

A ``Scenario`` is everything an episode needs to know about the world outside the robot: the
object, where the tray starts, which way and how fast the belt carries it (a ``BeltProfile``),
how the motion capture sees it, how long an episode may last and the control rate.
``Scenario()`` is the paper's constant-speed trial (Sec. 7.1, Fig. 16): the 0.26 m / 1.9 kg
box, the tray from (0.75, 2.0, 0.25) along -y at 0.30 m/s, seen at 120 Hz with 1 mm noise.

The randomness of one episode is drawn once, by ``sample_episode(scenario, key)``, into an
``EpisodeParams`` (start offset of the tray, the sinusoid's frequency, the moment of the
event, the jump's sign); the tray's motion is then a deterministic, closed-form function of
time, ``tray_state(scenario, params, t)``, and ``measure`` adds the motion-capture noise.

Belt profiles (``BeltProfile.kind``), the belt speed ``v(t)`` along the belt direction
``d`` for ``t >= 0``, the episode's running time:

==============  ===========================================================================
kind            speed along the belt (m/s)
==============  ===========================================================================
``constant``    ``v(t) = speed``
``sinusoid``    ``v(t) = speed + amplitude sin(omega_e t)``, ``omega_e = omega +
                omega_spread U(0, omega)``: the paper's ``v_nom + a_pert sin((omega_p + 0.2
                rand(omega_p)) t)`` (Sec. 7.2) with ``v_nom = 0.30``, ``a_pert = 0.15`` m/s,
                ``omega_p = 2 pi``; ``rand(omega_p)`` read as a uniform draw on
                ``[0, omega_p]`` (setup.md writes it ``0.2 rand(2 pi)``), once per episode,
                so ``omega_e`` is uniform on ``[2 pi, 2.4 pi]`` rad/s; no phase (the paper
                has none: ``t`` starts with the episode).
``pull_back``   ``speed``, but ``pull_back_speed`` for ``pull_back_duration`` s from the event
                time ``t_e ~ U(event_window)``: 0 stops the belt, negative pulls the tray back
                (the default, -0.15 m/s for 1 s), above ``speed`` pushes it forward (the
                paper's manual perturbations: "stopping, pulling back, or pushing forward
                the target", Sec. 7.2.2).
``jump``        ``speed``; at ``t_e`` the tray is displaced by ``+-jump_distance`` along the
                belt at once (sign random, or fixed by ``jump_direction``).
``reverse``     ``speed`` until ``t_e``, ``reverse_speed`` (< 0) for good after it.
==============  ===========================================================================

The speed changes of ``pull_back`` and ``reverse`` are steps (an instant change of speed; a
human pulling the tray does it within a few frames) and the jump is a step of position: the
tray's path is their exact integral,

    x(t) = x_0 + d (s_0 + speed t + amplitude 2 sin^2(omega_e t / 2) / omega_e
                    + (v_e - speed) clip(t - t_e, 0, D) + J [t >= t_e])

(``s_0`` the start offset, ``v_e`` and ``D`` the event's speed and duration, ``J`` the signed
jump; ``2 sin^2(x / 2) = 1 - cos x`` without its cancellation in float32), with ``t_e = inf``
("never") for the kinds without an event. The event window's default (4.0, 6.0) s is set on
the default trial: at 0.30 m/s the planner starts the robot at 4.6 s and releases near 6.7 s
(``python -m jaxtoss``: intercept at y = -0.09 m in 6.97 s), so the event falls just before or
while the robot moves, before the release; set it for other speeds.

Random draws: each quantity of ``EpisodeParams`` is drawn from its own
``jax.random.fold_in(key, index)`` (``_DRAW``), whatever the profile kind, so a key gives the
same start offset under every profile and a draw added later (the physics issue's
perturbations) never changes the existing ones. ``sample_episode`` uses its ``key`` up: a
simulator splits an episode's key first (``k_params, k_noise = jax.random.split(key)``) and
draws the measurement noise from the other part.

The tray frame, in which landing errors are given (``tray_plane_coordinates``): origin at the
tray's centre (the tray position is the centre of its surface), ``y`` along the belt
direction ``d``, ``x = z_world x d`` across it: for the default belt (``d = -y_world``) the
tray's ``x`` is the world's ``x``, the paper's tossing direction (its ``e_x``, Fig. 18 and
22), and the tray's ``y`` is the world's ``-y`` (a positive ``y`` error: the box landed ahead
of the tray's centre, downstream). The tray is ``tray_width`` (0.30 m) across the belt and
``tray_length`` (0.40 m) along it: issue 13 reads the 0.30 m as the width the 0.26 m box must
fit across the belt; ``Scenario.tray_size`` gives them in the tray frame's order (x, y).

Measurement rate and noise, and the control rate, describe the world here; the estimator and
the controller have their own settings for what they assume (``EstimatorConfig.rate`` and
``noise_std``): the same numbers by default, kept apart so that a mismatch can be studied.

All kernels are pure, single-instance and jit/vmap-safe (the ``Scenario`` is static: pass it
with ``static_argnums``), in float32 and float64.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxtoss.flight.objects import TossObject

__all__ = [
    "BELT_KINDS",
    "EVENT_KINDS",
    "BeltProfile",
    "EpisodeParams",
    "Scenario",
    "measure",
    "sample_episode",
    "sample_episodes",
    "tray_plane_coordinates",
    "tray_state",
]

#: The belt-speed profiles of ``BeltProfile.kind`` (module docstring).
BELT_KINDS = ("constant", "sinusoid", "pull_back", "jump", "reverse")
#: Kinds with a random event moment drawn from ``event_window``.
EVENT_KINDS = ("pull_back", "jump", "reverse")

#: fold_in index of each random draw of ``sample_episode``: one per quantity, never reused.
_DRAW = {"start_offset": 0, "omega": 1, "event_time": 2, "jump_sign": 3}

#: The paper's angular frequency of the speed perturbation, omega_p = 2 pi rad/s (Sec. 7.2).
PAPER_OMEGA = 2.0 * math.pi
#: Tolerance (unitless) on the vertical component of the normalized belt direction: a belt runs
#: level, so that the tray surface (and the landing plane) stays at one height.
LEVEL_TOL = 1e-9


def _finite(name, value):
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{name}: expected a finite number, got {value!r}")
    return float(value)


def _positive(name, value):
    value = _finite(name, value)
    if value <= 0:
        raise ValueError(f"{name}: expected a positive number, got {value!r}")
    return value


def _non_negative(name, value):
    value = _finite(name, value)
    if value < 0:
        raise ValueError(f"{name}: expected a non-negative number, got {value!r}")
    return value


def _vector(name, value, n):
    try:
        values = tuple(value)
    except TypeError:
        raise ValueError(f"{name}: expected {n} finite numbers, got {value!r}") from None
    if len(values) != n:
        raise ValueError(f"{name}: expected {n} finite numbers, got {value!r}")
    return tuple(_finite(name, v) for v in values)


def _interval(name, value):
    lo, hi = _vector(name, value, 2)
    if lo > hi:
        raise ValueError(f"{name}: expected (low, high) with low <= high, got {value!r}")
    return lo, hi


def _set(obj, name, value):
    object.__setattr__(obj, name, value)


@dataclasses.dataclass(frozen=True)
class BeltProfile:
    """The conveyor's speed over an episode (hashable settings; module docstring's table).

    Attributes:
      kind: one of ``BELT_KINDS``.
      speed: the belt's speed along its direction (m/s, >= 0): the constant speed, the
        sinusoid's nominal ``v_nom``, the speed outside the events (paper: 0.30; trials
        0.10-0.45).
      amplitude: ``a_pert`` of the sinusoid (m/s, >= 0).
      omega: ``omega_p`` of the sinusoid (rad/s, > 0).
      omega_spread: the factor of the random part of the frequency, ``omega_e = omega +
        omega_spread U(0, omega)`` (>= 0; the paper's 0.2; 0: always ``omega``).
      event_window: (earliest, latest) time of the random event of ``pull_back``, ``jump``
        and ``reverse`` (s after the episode's start, 0 <= earliest <= latest), drawn
        uniformly.
      pull_back_speed: the belt's speed during a pull-back (m/s along the belt; 0 stops it,
        negative runs it backwards, above ``speed`` pushes the tray forward).
      pull_back_duration: how long the pull-back lasts (s, > 0).
      jump_distance: the jump's displacement along the belt (m, >= 0).
      jump_direction: 0: the jump's sign is random (+-1 with probability 1/2); +1: always
        downstream (along the belt direction); -1: always upstream.
      reverse_speed: the belt's speed after a reversal (m/s along the belt, <= 0: 0 stops it
        for good).
    """

    kind: str = "constant"
    speed: float = 0.30
    amplitude: float = 0.15
    omega: float = PAPER_OMEGA
    omega_spread: float = 0.2
    event_window: tuple[float, float] = (4.0, 6.0)
    pull_back_speed: float = -0.15
    pull_back_duration: float = 1.0
    jump_distance: float = 0.1
    jump_direction: int = 0
    reverse_speed: float = -0.30

    def __post_init__(self):
        if self.kind not in BELT_KINDS:
            raise ValueError(f"kind: expected one of {BELT_KINDS}, got {self.kind!r}")
        _set(self, "speed", _non_negative("speed", self.speed))
        _set(self, "amplitude", _non_negative("amplitude", self.amplitude))
        _set(self, "omega", _positive("omega", self.omega))
        _set(self, "omega_spread", _non_negative("omega_spread", self.omega_spread))
        lo, hi = _interval("event_window", self.event_window)
        if lo < 0:
            raise ValueError(f"event_window: expected times >= 0, got {self.event_window!r}")
        _set(self, "event_window", (lo, hi))
        _set(self, "pull_back_speed", _finite("pull_back_speed", self.pull_back_speed))
        _set(self, "pull_back_duration", _positive("pull_back_duration",
                                                   self.pull_back_duration))
        _set(self, "jump_distance", _non_negative("jump_distance", self.jump_distance))
        if self.jump_direction not in (-1, 0, 1) or isinstance(self.jump_direction, bool):
            raise ValueError(f"jump_direction: expected -1, 0 or 1, got {self.jump_direction!r}")
        _set(self, "jump_direction", int(self.jump_direction))
        reverse = _finite("reverse_speed", self.reverse_speed)
        if reverse > 0:
            raise ValueError(f"reverse_speed: expected <= 0 (a reversed belt), got {reverse!r}")
        _set(self, "reverse_speed", reverse)

    @property
    def has_event(self) -> bool:
        """The profile has a random event moment (``pull_back``, ``jump``, ``reverse``)."""
        return self.kind in EVENT_KINDS


@dataclasses.dataclass(frozen=True)
class Scenario:
    """The world of an episode (hashable settings: static under jit); ``Scenario()`` is the
    paper's constant-speed trial at 0.30 m/s.

    Attributes:
      object: the tossed box (``TossObject``; the paper's 0.26 m / 1.9 kg box).
      tray_start: (3,) the tray's surface centre at ``t = 0`` before the start offset (m,
        world frame; Fig. 16: (0.75, 2.0, 0.25)).
      belt_direction: (3,) the direction the belt carries the tray, level (z = 0); stored
        normalized (default -y: towards the robot).
      profile: the belt's speed over time (``BeltProfile``).
      start_offset: (low, high) range of the tray's random start offset along the belt
        direction (m, drawn uniformly per episode; positive: further downstream); (0, 0):
        none.
      tray_length: the tray's extent along the belt (m; setup.md: 0.40).
      tray_width: the tray's extent across the belt (m; setup.md: 0.30).
      measurement_rate: motion-capture frame rate (Hz).
      measurement_noise: standard deviation of the measured tray position, per axis (m;
        0: exact).
      duration: longest episode (s); an episode whose box has not landed by then is a
        TIMEOUT. 25 s covers the slowest paper trial (0.10 m/s: the intercept near y =
        -0.1 m is reached after about 21 s, then flight and retraction); shorten it for faster
        belts to save steps.
      control_rate: the controller's rate (Hz; the paper's 200 Hz, 5 ms).
    """

    object: TossObject = TossObject()
    tray_start: tuple[float, float, float] = (0.75, 2.0, 0.25)
    belt_direction: tuple[float, float, float] = (0.0, -1.0, 0.0)
    profile: BeltProfile = BeltProfile()
    start_offset: tuple[float, float] = (0.0, 0.0)
    tray_length: float = 0.40
    tray_width: float = 0.30
    measurement_rate: float = 120.0
    measurement_noise: float = 1.0e-3
    duration: float = 25.0
    control_rate: float = 200.0

    def __post_init__(self):
        if not isinstance(self.object, TossObject):
            raise ValueError(f"object: expected a TossObject, got {type(self.object).__name__}")
        if not isinstance(self.profile, BeltProfile):
            raise ValueError(f"profile: expected a BeltProfile, got "
                             f"{type(self.profile).__name__}")
        _set(self, "tray_start", _vector("tray_start", self.tray_start, 3))
        d = _vector("belt_direction", self.belt_direction, 3)
        norm = math.sqrt(sum(c * c for c in d))
        if norm == 0.0:
            raise ValueError(f"belt_direction: expected a non-zero vector, got {d!r}")
        d = tuple(c / norm for c in d)
        if abs(d[2]) > LEVEL_TOL:
            raise ValueError(f"belt_direction: a belt runs level (z = 0), got {d!r}")
        _set(self, "belt_direction", (d[0], d[1], 0.0))
        _set(self, "start_offset", _interval("start_offset", self.start_offset))
        for name in ("tray_length", "tray_width", "measurement_rate", "duration",
                     "control_rate"):
            _set(self, name, _positive(name, getattr(self, name)))
        _set(self, "measurement_noise", _non_negative("measurement_noise",
                                                      self.measurement_noise))

    @property
    def tray_size(self) -> tuple[float, float]:
        """(width across the belt, length along it) (m): the tray's extents along the tray
        frame's (x, y), the order of ``landing_error`` and ``episodes.in_tray``."""
        return (self.tray_width, self.tray_length)

    @property
    def tray_axes(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """The tray frame's x (across the belt, ``z x d``) and y (along it, ``d``) in the
        world frame."""
        dx, dy, _ = self.belt_direction
        return ((-dy, dx, 0.0), (dx, dy, 0.0))

    @property
    def landing_height(self) -> float:
        """Height of the box's centre when it touches the tray (m): the tray surface plus half
        the box's height (the height the planner aims the centre at)."""
        return self.tray_start[2] + self.object.half_height

    @property
    def control_dt(self) -> float:
        """One control period (s)."""
        return 1.0 / self.control_rate

    @property
    def measurement_dt(self) -> float:
        """One motion-capture period (s)."""
        return 1.0 / self.measurement_rate

    @property
    def n_control_steps(self) -> int:
        """Control steps in ``duration``."""
        return math.ceil(self.duration * self.control_rate - 1e-9)


class EpisodeParams(NamedTuple):
    """The random draws of one episode (() arrays; a leading episode axis when batched).

    Attributes:
      start_offset: the tray's start offset along the belt direction (m).
      omega: the sinusoid's angular frequency ``omega_e`` (rad/s; drawn for every kind, used
        by ``sinusoid`` only).
      event_time: the moment of the pull-back, jump or reversal (s); ``inf`` for the kinds
        without one (``constant``, ``sinusoid``).
      jump: the jump's signed displacement along the belt direction (m); 0 for the other
        kinds.
    """

    start_offset: jax.Array
    omega: jax.Array
    event_time: jax.Array
    jump: jax.Array


def _default_float():
    return jnp.asarray(0.0).dtype


def sample_episode(scenario: Scenario, key: jax.Array, dtype=None) -> EpisodeParams:
    """Draw the randomness of one episode of ``scenario``.

    Single instance; batch with ``jax.vmap`` over keys (or ``sample_episodes``).

    Args:
      scenario: the ``Scenario`` (static).
      key: a JAX PRNG key (``jax.random.key``); used up here (split it first if the episode
        needs other draws).
      dtype: float dtype of the draws; None: the default float (float32, or float64 under
        ``jax_enable_x64``).

    Returns:
      ``EpisodeParams`` of () arrays: deterministic per key, each draw from its own
      ``fold_in`` of the key (module docstring).
    """
    dtype = _default_float() if dtype is None else jnp.dtype(dtype)
    prof = scenario.profile

    def uniform(name, lo, hi):
        u = jax.random.uniform(jax.random.fold_in(key, _DRAW[name]), (), dtype)
        return jnp.asarray(lo, dtype) + jnp.asarray(hi - lo, dtype) * u

    start = uniform("start_offset", *scenario.start_offset)
    omega = uniform("omega", prof.omega, prof.omega * (1.0 + prof.omega_spread))
    if prof.has_event:
        event_time = uniform("event_time", *prof.event_window)
    else:
        event_time = jnp.asarray(jnp.inf, dtype)
    if prof.kind == "jump":
        if prof.jump_direction == 0:
            sign = jax.random.rademacher(jax.random.fold_in(key, _DRAW["jump_sign"]), (),
                                         dtype)
        else:
            sign = jnp.asarray(prof.jump_direction, dtype)
        jump = prof.jump_distance * sign
    else:
        jump = jnp.zeros((), dtype)
    return EpisodeParams(start_offset=start, omega=omega, event_time=event_time, jump=jump)


def sample_episodes(scenario: Scenario, key: jax.Array, n: int, dtype=None) -> EpisodeParams:
    """The draws of ``n`` episodes: episode ``i`` is ``sample_episode(scenario,
    jax.random.split(key, n)[i])``; ``EpisodeParams`` of (n,) arrays (jitted, eager)."""
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise ValueError(f"n: expected a positive int, got {n!r}")
    dtype = _default_float() if dtype is None else jnp.dtype(dtype)
    return _sample_batch(scenario, jax.random.split(key, n), dtype)


def _sample_batch_impl(scenario, keys, dtype):
    return jax.vmap(lambda k: sample_episode(scenario, k, dtype))(keys)


_sample_batch = jax.jit(_sample_batch_impl, static_argnums=(0, 2))


def _event_terms(profile: BeltProfile):
    """(speed during the event, its duration) of the kinds whose speed changes (static)."""
    if profile.kind == "pull_back":
        return profile.pull_back_speed, profile.pull_back_duration
    if profile.kind == "reverse":
        return profile.reverse_speed, math.inf
    return None


def tray_state(scenario: Scenario, params: EpisodeParams, t) -> tuple[jax.Array, jax.Array]:
    """The tray's exact position and velocity at time ``t`` (the closed-form integral of the
    belt's speed profile; module docstring).

    Single instance; batch with ``jax.vmap``.

    Args:
      scenario: the ``Scenario`` (static).
      params: one episode's draws (``sample_episode``).
      t: () time since the episode's start (s). Negative times extend the profile before its
        event; a non-finite time ("not reached") gives ``inf`` position and velocity.

    Returns:
      position: (3,) the tray's surface centre (m, world frame).
      velocity: (3,) its velocity (m/s; a jump moves the tray without a velocity).
    """
    prof = scenario.profile
    dtype = jnp.result_type(t, params.start_offset)
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = _default_float()
    t = jnp.asarray(t, dtype)
    finite = jnp.isfinite(t)
    t = jnp.where(finite, t, 0.0)
    v0 = prof.speed
    s = params.start_offset + v0 * t
    v = jnp.full((), v0, dtype)
    if prof.kind == "sinusoid":
        w = params.omega
        s = s + prof.amplitude * 2.0 * jnp.sin(0.5 * w * t) ** 2 / w
        v = v + prof.amplitude * jnp.sin(w * t)
    event = _event_terms(prof)
    if event is not None:
        v_e, duration = event
        te = params.event_time
        s = s + (v_e - v0) * jnp.clip(t - te, 0.0, duration)
        during = (t >= te) & (t < te + duration)
        v = v + jnp.where(during, v_e - v0, 0.0)
    if prof.kind == "jump":
        s = s + jnp.where(t >= params.event_time, params.jump, 0.0)
    d = jnp.asarray(scenario.belt_direction, dtype)
    position = jnp.asarray(scenario.tray_start, dtype) + d * s
    velocity = d * v
    inf = jnp.full((3,), jnp.inf, dtype)
    return jnp.where(finite, position, inf), jnp.where(finite, velocity, inf)


def measure(scenario: Scenario, params: EpisodeParams, t, key: jax.Array) -> jax.Array:
    """A motion-capture frame of the tray at ``t``: its position plus Gaussian noise of
    ``scenario.measurement_noise`` per axis.

    Single instance; batch with ``jax.vmap``.

    Args:
      scenario: the ``Scenario`` (static).
      params: one episode's draws.
      t: () time of the frame (s).
      key: a JAX PRNG key for this frame's noise.

    Returns:
      (3,) the measured position (m); ``inf`` at a non-finite ``t``.
    """
    position, _ = tray_state(scenario, params, t)
    noise = jax.random.normal(key, (3,), position.dtype)
    return position + scenario.measurement_noise * noise


def tray_plane_coordinates(scenario: Scenario, point, tray_position) -> jax.Array:
    """``point - tray_position`` in the tray frame's plane: (across the belt, along it).

    Elementwise over leading dimensions (plain ``jnp`` broadcasting; jit/vmap-safe).

    Args:
      scenario: the ``Scenario`` (its belt direction sets the frame).
      point: (..., 3) points (m, world frame), e.g. the landing point of the box's centre.
      tray_position: (..., 3) the tray's surface centre at the same moment.

    Returns:
      (..., 2) the horizontal offset in the tray frame (m): ``x`` across the belt, ``y``
      along it (the height difference is dropped); ``inf`` where either point is not
      finite (a box that never landed).
    """
    point = jnp.asarray(point)
    tray_position = jnp.asarray(tray_position)
    dtype = jnp.result_type(point, tray_position, float)
    axes = jnp.asarray(scenario.tray_axes, dtype)  # (2, 3)
    delta = point.astype(dtype) - tray_position.astype(dtype)
    finite = jnp.all(jnp.isfinite(delta), axis=-1, keepdims=True)
    delta = jnp.where(finite, delta, 0.0)
    # Products summed explicitly (no dot: exact float32 on a GPU too, whatever its matmul
    # precision).
    plane = jnp.sum(delta[..., None, :] * axes, axis=-1)
    return jnp.where(finite, plane, jnp.inf)
