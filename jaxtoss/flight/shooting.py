"""Minimum-speed release velocities: batched shooting for the quadratic-drag projectile.

For a landing point ``x_bar`` relative to the release point, find the release velocity of
least speed whose trajectory (Eq. 8) descends through ``x_bar`` (Sec. 4.1.2 of Bombile &
Billard). Drag acts along the velocity, so the flight stays in the vertical plane through the
release point and ``x_bar`` (Fig. 4): with ``r = |(x, y)|``, ``phi = atan2(y, x)`` the problem is
planar in ``(r, z)`` and the release velocity is ``v (cos(theta) cos(phi), cos(theta) sin(phi),
sin(theta))``.

Three solvers, all broadcasting over leading batch dimensions (through
``jaxtoss._batching.broadcast_apply`` over single-instance kernels) and jit/vmap compatible:

``ballistic_min_speed``
    The drag-free closed form of Eq. 12 (the paper's initial guess).
``two_stage_release``
    The paper's baseline (Sec. 4.1.2): at the Eq. 12 speed find the angle of maximal reach
    (grid + ``golden_section_max``), then update the speed at that fixed angle with Eq. 13,
    ``v <- v + kappa (r_d - r_l)``. Under drag the maximal-reach angle at the *initial* speed is
    not the optimal angle at the final speed, so this is close to, but not, the minimum.
``min_speed_release``
    Exact: Newton's method on the optimality conditions. Let ``z_c(v, theta)`` be the height at
    which the flight crosses the vertical line ``r = r_d`` (well defined: under drag the
    horizontal speed decays but never reverses). The least speed reaching ``(r_d, z_d)`` solves
    ``min v  s.t.  z_c(v, theta) = z_d``, whose Lagrange conditions are

        F(v, theta) = [z_c(v, theta) - z_d,  d z_c / d theta] = 0,

    i.e. the target lies on the envelope of the speed-``v`` trajectories. ``F`` and its Jacobian
    (second derivatives of ``z_c``) come from jax forward-mode autodiff through the RK4 rollout
    of ``jaxtoss.flight.projectile``. Steps are damped and the solution is verified: it must descend
    through the target plane within ``landing_tol`` of the point, at a speed of at most
    ``max_speed``, else ``converged`` is False.

Settings: each solver takes one frozen settings dataclass as ``config=`` (static under jit):
``ShootingConfig`` for ``min_speed_release`` (served to Hydra as group ``shooting`` by
``jaxtoss.config``, so ``configs/dataset.yaml`` names it and repeats no default) and
``TwoStageConfig`` for the baseline. Their defaults are written there and nowhere else (the
RK4 step and time budget come from ``jaxtoss.flight.projectile``).

Failed items (``converged`` False): no release within the limits reaches the point, so
``velocity``, ``speed`` and ``flight_time`` are ``inf``, ``angle`` is a 0 placeholder and
``landing_error`` is the verified miss distance, ``inf`` where the plane is never reached
(never NaN; ``docs/conventions.md``).

``golden_section_max`` (the one golden-section search of jaxtoss, for every stage
that maximises a scalar on an interval) completes the module; the landing points of the
paper's domain are drawn by ``jaxtoss.flight.sector.sample_sector``.

References:
  M. Bombile, A. Billard, Sec. 4.1.2, Eq. 12-13, Fig. 4-5.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxtoss._batching import broadcast_apply
from jaxtoss._checks import check_array, check_range
from jaxtoss._precision import highest_precision
from jaxtoss.flight.projectile import DEFAULT_MAX_TIME, DEFAULT_STEP, GRAVITY, first_crossing

__all__ = [
    "DEFAULT_LANDING_TOL",
    "DEFAULT_MAX_SPEED",
    "GOLDEN_RATIO",
    "ShootingConfig",
    "ShootingResult",
    "TwoStageConfig",
    "ballistic_min_speed",
    "golden_section_max",
    "min_speed_release",
    "planar_coordinates",
    "release_velocity",
    "two_stage_release",
]

DEFAULT_MAX_SPEED = 15.0
"""Release speeds above this (m/s) count as unreachable."""

DEFAULT_LANDING_TOL = 1e-4
"""Largest accepted distance (m) between a solution's verified landing and the point."""

GOLDEN_RATIO = (math.sqrt(5.0) - 1.0) / 2.0
"""The inverse golden ratio (~0.618) by which a golden-section bracket shrinks per step."""

_HALF_PI = 0.5 * math.pi
_MIN_RADIUS = 1e-6
"""Horizontal distances (m) below this count as straight above or below: no azimuth."""

_PAD_POINT = (1.0, 0.0, 0.0)
"""Relative landing point of the solvers' padding rows: a 1 m level toss (with eta 0), which
converges in a few iterations (the rows are cut off afterwards)."""

_ANGLE_MARGIN = 1e-3
"""Release angles stay this far (rad) from the vertical, where the azimuth is undefined."""

_MIN_SPEED = 1e-3
"""Lowest release speed (m/s) an iterate may take."""

_SPEED_CEILING_FACTOR = 2.0
"""Iterates may exceed ``max_speed`` by this factor before verification rejects them."""

# Newton on the envelope (``_newton_envelope``): step limits, the fallback step where the
# Newton model is not trustworthy, and the convergence tests.
_MAX_SPEED_STEP_FRACTION = 0.5
"""A speed step changes the speed by at most this fraction of it (plus ``_MAX_SPEED_STEP``)."""
_MAX_SPEED_STEP = 0.5
"""Absolute part (m/s) of the largest upward speed step."""
_MAX_ANGLE_STEP = 0.25
"""Largest change of the release angle per iteration (rad)."""
_FALLBACK_SPEED_GAIN = 0.25
"""Fallback step: raise the speed by this fraction of it ..."""
_FALLBACK_SPEED_STEP = 0.1
"""... plus this (m/s) ..."""
_FALLBACK_ANGLE_STEP = 0.1
"""... and climb the crossing height by this angle step (rad)."""
_NEWTON_STEP_TOL_F32 = 2e-6
"""Converged when the last step is below this (relative in speed, absolute in rad), float32."""
_NEWTON_STEP_TOL_F64 = 1e-7
"""The same in float64."""
_HEIGHT_TOL = 1e-4
"""Optimality check of the last iterate: crossing height residual, relative to ``|r| + |z|``."""
_SLOPE_TOL = 1e-3
"""Optimality check of the last iterate: envelope slope ``dz_c/dtheta``, relative likewise."""

# The two-stage baseline.
_KAPPA = 1.0
_ANGLE_GRID = 64
_GOLDEN_ITERATIONS = 30
_SPEED_ITERATIONS = 300


def _require(name, ok, what, value):
    if not ok:
        raise ValueError(f"{name}: expected {what}, got {value!r}")


def _check_positive(cfg, name) -> None:
    value = getattr(cfg, name)
    try:
        number = float(value)
    except (TypeError, ValueError):
        number = math.nan
    _require(name, not isinstance(value, bool) and math.isfinite(number) and number > 0,
             "a positive finite number", value)
    object.__setattr__(cfg, name, number)


def _check_solver_settings(cfg) -> None:
    for name in ("max_speed", "landing_tol", "step", "max_time"):
        _check_positive(cfg, name)
    _require("max_time", cfg.max_time >= cfg.step, f"at least step = {cfg.step}", cfg.max_time)


def _check_count(cfg, name, low=1) -> None:
    value = getattr(cfg, name)
    _require(name, isinstance(value, int | np.integer) and not isinstance(value, bool)
             and value >= low, f"an int >= {low}", value)
    object.__setattr__(cfg, name, int(value))


@dataclasses.dataclass(frozen=True)
class ShootingConfig:
    """Settings of ``min_speed_release`` (hashable: static under jit; the one source of their
    defaults, served to Hydra as group ``shooting`` by ``jaxtoss.config``).

    Attributes:
      max_speed: release speeds above this count as unreachable (m/s).
      max_iterations: Newton iteration budget (a ``while_loop`` that stops when all converged).
      landing_tol: largest accepted distance between the verified landing and the point (m).
      step: RK4 step of the rollouts (s).
      max_time: longest flight considered (s).

    Raises:
      ValueError: a value out of range, naming the field.
    """

    max_speed: float = DEFAULT_MAX_SPEED
    max_iterations: int = 30
    landing_tol: float = DEFAULT_LANDING_TOL
    step: float = DEFAULT_STEP
    max_time: float = DEFAULT_MAX_TIME

    def __post_init__(self):
        _check_solver_settings(self)
        _check_count(self, "max_iterations")


@dataclasses.dataclass(frozen=True)
class TwoStageConfig:
    """Settings of the baseline ``two_stage_release`` (hashable: static under jit).

    Attributes:
      kappa: Eq. 13 update rate (1/s).
      angle_grid: grid angles of stage 1.
      golden_iterations: golden-section iterations of stage 1 (a fixed count).
      speed_iterations: Eq. 13 iterations of stage 2 (a fixed count).
      max_speed, landing_tol, step, max_time: as in ``ShootingConfig``.

    Raises:
      ValueError: a value out of range, naming the field.
    """

    kappa: float = _KAPPA
    angle_grid: int = _ANGLE_GRID
    golden_iterations: int = _GOLDEN_ITERATIONS
    speed_iterations: int = _SPEED_ITERATIONS
    max_speed: float = DEFAULT_MAX_SPEED
    landing_tol: float = DEFAULT_LANDING_TOL
    step: float = DEFAULT_STEP
    max_time: float = DEFAULT_MAX_TIME

    def __post_init__(self):
        _check_solver_settings(self)
        _check_positive(self, "kappa")
        _check_count(self, "angle_grid", 2)
        _check_count(self, "golden_iterations", 0)
        _check_count(self, "speed_iterations", 0)


class ShootingResult(NamedTuple):
    """A release velocity for a relative landing point.

    Attributes:
      velocity: (..., 3) release velocity (m/s); ``inf`` where not ``converged``.
      speed: (...,) its norm (m/s); ``inf`` where not ``converged``.
      angle: (...,) release angle above the horizontal (rad); 0 (a placeholder) where not
        ``converged``.
      flight_time: (...,) time from release to the landing point (s); ``inf`` where not
        ``converged``.
      converged: (...,) bool: a verified solution (lands within tolerance, speed within the
        limit, finite input).
      landing_error: (...,) distance between where the returned velocity lands (exact
        free-flight model) and the point (m); ``inf`` where the plane is never reached or
        the input is invalid.
      iterations: (...,) solver iterations used (0 for closed forms and fixed-budget solvers).
    """

    velocity: jax.Array
    speed: jax.Array
    angle: jax.Array
    flight_time: jax.Array
    converged: jax.Array
    landing_error: jax.Array
    iterations: jax.Array


def planar_coordinates(relative_landing):
    """Cartesian-to-cylindrical reduction of Fig. 4.

    Broadcasts over leading batch dimensions (elementwise).

    Args:
      relative_landing: (..., 3) landing point relative to the release point.

    Returns:
      ``(r, z, phi)``, each (...,): horizontal distance, height, azimuth.
    """
    x, y, z = relative_landing[..., 0], relative_landing[..., 1], relative_landing[..., 2]
    return jnp.hypot(x, y), z, jnp.arctan2(y, x)


def release_velocity(speed, angle, phi):
    """3-D release velocity from planar speed, elevation angle and azimuth.

    Broadcasts over leading batch dimensions (elementwise).

    Args:
      speed: (...,) release speed. angle: (...,) elevation. phi: (...,) azimuth.

    Returns:
      (..., 3) velocity.
    """
    c = jnp.cos(angle)
    return jnp.stack([speed * c * jnp.cos(phi), speed * c * jnp.sin(phi), speed * jnp.sin(angle)],
                     axis=-1)


def golden_section_max(f: Callable, lo, hi, iterations: int):
    """Maximiser of a unimodal ``f`` on ``[lo, hi]`` by golden-section search.

    Single instance; batch with ``jax.vmap``. One evaluation of ``f`` per iteration (two to
    start); the bracket shrinks by ``GOLDEN_RATIO`` per iteration.

    Args:
      f: scalar function of a () argument, traceable.
      lo, hi: () bracket ends, ``lo <= hi``.
      iterations: static number of iterations (a fixed count).

    Returns:
      ``(x, f(x))``: the better of the two interior points of the final bracket and its value.
    """
    a = hi - GOLDEN_RATIO * (hi - lo)
    b = lo + GOLDEN_RATIO * (hi - lo)

    def step(_, s):
        lo, hi, a, b, fa, fb = s
        keep_left = fa >= fb  # the maximum lies in [lo, b]
        new = jnp.where(keep_left, b - GOLDEN_RATIO * (b - lo), a + GOLDEN_RATIO * (hi - a))
        fn = f(new)
        return (jnp.where(keep_left, lo, a), jnp.where(keep_left, b, hi),
                jnp.where(keep_left, new, b), jnp.where(keep_left, a, new),
                jnp.where(keep_left, fn, fb), jnp.where(keep_left, fa, fn))

    _, _, a, b, fa, fb = jax.lax.fori_loop(0, iterations, step, (lo, hi, a, b, f(a), f(b)))
    return jnp.where(fa >= fb, a, b), jnp.maximum(fa, fb)


def _ballistic(r, z):
    """Eq. 12: least drag-free speed and its angle to reach (r, z), r > 0."""
    ratio = z / r
    theta = jnp.arctan(ratio + jnp.sqrt(ratio * ratio + 1.0))
    tan = jnp.tan(theta)
    speed = jnp.sqrt(GRAVITY * r * r * (1.0 + tan * tan) / (2.0 * (r * tan - z)))
    return speed, theta


def _planar_problem(x, eta):
    """One problem's planar data with finite stand-ins where it is invalid.

    Returns:
      ``(r, z, phi, eta, ok)``; ``ok`` False for non-finite input, eta < 0 or r = 0.
    """
    r, z, phi = planar_coordinates(x)
    ok = jnp.all(jnp.isfinite(x)) & jnp.isfinite(eta) & (eta >= 0) & (r > _MIN_RADIUS)
    return (jnp.where(ok, r, 1.0), jnp.where(ok, z, 0.0), jnp.where(ok, phi, 0.0),
            jnp.where(ok, eta, 0.0), ok)


def _prepare(relative_landing, eta):
    """Eager checks; the arrays in their common dtype (at least float32)."""
    check_array("relative_landing", relative_landing, last_dims=(3,))
    check_array("eta", eta)
    check_range("eta", eta, 0.0, math.inf)
    dtype = jnp.result_type(jnp.asarray(relative_landing), jnp.asarray(eta), jnp.float32)
    return jnp.asarray(relative_landing, dtype), jnp.asarray(eta, dtype)


def _result(speed, theta, phi, time, ok, err, iterations=None) -> ShootingResult:
    """One item's result; what does not exist where not ``ok`` is inf (angle: 0)."""
    inf = jnp.asarray(jnp.inf, speed.dtype)
    velocity = jnp.where(ok, release_velocity(speed, theta, phi), inf)
    iterations = jnp.zeros((), jnp.int32) if iterations is None else iterations
    return ShootingResult(velocity, jnp.where(ok, speed, inf), jnp.where(ok, theta, 0.0),
                          jnp.where(ok, time, inf), ok, err, iterations.astype(jnp.int32))


def ballistic_min_speed(relative_landing):
    """Least drag-free release speed to a relative landing point (Eq. 12).

    Broadcasts over leading batch dimensions.

    Args:
      relative_landing: (..., 3) landing point minus release point (m).

    Returns:
      ``ShootingResult``; ``flight_time = r / (v cos(theta))``, ``landing_error`` 0. Points with
      ``r = 0`` (straight above or below) or non-finite are not ``converged``.
    """
    x, _ = _prepare(relative_landing, 0.0)
    return broadcast_apply(_ballistic_kernel, (x,), (1,), fills=(_PAD_POINT,))


@jax.jit
def _ballistic_kernel(x):
    """One point (3,) -> ``ShootingResult`` of Eq. 12."""
    r, z, phi, _, ok = _planar_problem(x, jnp.zeros((), x.dtype))
    speed, theta = _ballistic(r, z)
    time = r / (speed * jnp.cos(theta))
    return _result(speed, theta, phi, time, ok, jnp.where(ok, 0.0, jnp.inf).astype(x.dtype))


# --------------------------------------------------------------------------------------------
# Planar flights: state (2, 2) = [[r, z], [v_r, v_z]].


def _planar_state(speed, theta):
    zero = jnp.zeros_like(speed)
    return jnp.stack([jnp.stack([zero, zero]),
                      jnp.stack([speed * jnp.cos(theta), speed * jnp.sin(theta)])])


def _crossing_height(params, r_d, eta, step, max_time):
    """Height and vertical speed where the flight crosses r = r_d; params = (speed, theta)."""
    # early_exit: stop stepping at the crossing (forward-mode differentiable, as used here).
    s, _, reached = first_crossing(_planar_state(params[0], params[1]), eta, r_d, axis=0,
                                   descending=False, step=step, max_time=max_time,
                                   early_exit=True)
    return s[0, 1], (s[1, 1], reached)


def _plane_landing(speed, theta, z_d, eta, step, max_time):
    """Horizontal distance and time where the planar flight descends through z = z_d."""
    s, t, reached = first_crossing(_planar_state(speed, theta), eta, z_d, axis=1,
                                   descending=True, step=step, max_time=max_time,
                                   early_exit=True)
    return s[0, 0], t, reached


def _verify(r, z, speed, theta, eta, valid, ok, cfg):
    """Check a candidate of a ``valid`` problem (``ok``: its solver accepted it): it must
    descend through (r, z) within tolerance, below max_speed.

    Returns ``(ok, time, err)``; ``err`` is inf where the plane is never reached or the
    problem is invalid.
    """
    r_l, t, reached = _plane_landing(speed, theta, z, eta, cfg.step, cfg.max_time)
    err = jnp.where(reached & valid, jnp.abs(r_l - r), jnp.inf)
    ok = valid & ok & reached & (err <= cfg.landing_tol) & (speed <= cfg.max_speed)
    return ok & jnp.isfinite(speed), t, err


def min_speed_release(relative_landing, eta, *, config: ShootingConfig = ShootingConfig(),
                      devices=None):
    """Exact least-speed release velocity under quadratic drag (Newton on the envelope).

    Broadcasts over leading batch dimensions.

    Args:
      relative_landing: (..., 3) landing point minus release point (m).
      eta: (...,) drag parameter (1/m), >= 0.
      config: ``ShootingConfig`` (static: one compilation per config).
      devices: split the batch over these devices (``jaxtoss.parallel.device_list``: None
        is the default device alone, an int the first that many local devices); the results
        equal the single-device ones.

    Returns:
      ``ShootingResult`` with the batch shape of the broadcast inputs. ``converged`` is False
      for points straight above/below (r = 0), points needing more than ``max_speed``, solves
      that did not verify and, under jit, non-finite input or eta < 0.

    Raises:
      ValueError: in eager mode, a wrong shape, non-finite input or eta < 0, naming the
        argument.
    """
    x, eta = _prepare(relative_landing, eta)
    kernel = functools.partial(_min_speed_kernel, config=config)
    return broadcast_apply(kernel, (x, eta), (1, 0), fills=(_PAD_POINT, 0.0), devices=devices)


@functools.partial(jax.jit, static_argnames=("config",))
def _min_speed_kernel(x, eta, *, config: ShootingConfig) -> ShootingResult:
    """One point (3,) and eta () -> ``ShootingResult`` (Newton on the envelope, verified)."""
    r, z, phi, eta, valid = _planar_problem(x, eta)
    speed, theta, ok, it = _newton_envelope(r, z, eta, config)
    ok, t, err = _verify(r, z, speed, theta, eta, valid, ok, config)
    return _result(speed, theta, phi, t, ok, err, it)


@highest_precision
def _newton_envelope(r, z, eta, cfg: ShootingConfig):
    """Damped Newton on F = [z_c - z_d, dz_c/dtheta] over p = (speed, theta)."""
    dtype = r.dtype
    step, max_time = cfg.step, cfg.max_time
    e_theta = jnp.array([0.0, 1.0], dtype)

    def height_and_slope(p):  # (z_c, dz_c/dtheta), with (v_z, reached) as aux
        def height(p):
            zc, (vz, reached) = _crossing_height(p, r, eta, step, max_time)
            return zc, (vz, reached)

        zc, slope, aux = jax.jvp(height, (p,), (e_theta,), has_aux=True)
        return jnp.stack([zc, slope]), aux

    def derivatives(p):
        # Forward over forward: F-like values and their 2x2 Jacobian in one pass.
        def with_value(p):
            value, aux = height_and_slope(p)
            return value, (value, aux)

        jac, (value, (vz, reached)) = jax.jacfwd(with_value, has_aux=True)(p)
        return value, jac, vz, reached

    def cond(carry):
        done, it = carry[1], carry[2]
        return (~done) & (it < cfg.max_iterations)

    def body(carry):
        p, _, it, _ = carry
        value, jac, vz, reached = derivatives(p)
        f = value - jnp.stack([z, jnp.zeros_like(z)])
        det = jac[0, 0] * jac[1, 1] - jac[0, 1] * jac[1, 0]
        good = reached & (jac[1, 1] < 0) & (jnp.abs(det) > 0) & (jac[0, 0] > 0)
        det = jnp.where(good, det, 1.0)
        newton = -jnp.stack([jac[1, 1] * f[0] - jac[0, 1] * f[1],
                             -jac[1, 0] * f[0] + jac[0, 0] * f[1]]) / det
        # Fallback where the Newton model is not trustworthy (not concave in theta, or the
        # vertical line not reached): raise the speed and climb the height in theta.
        fallback = jnp.stack([_FALLBACK_SPEED_GAIN * p[0] + _FALLBACK_SPEED_STEP,
                              _FALLBACK_ANGLE_STEP * jnp.sign(f[1])])
        delta = jnp.where(good, newton, fallback)
        delta = jnp.stack([
            jnp.clip(delta[0], -_MAX_SPEED_STEP_FRACTION * p[0],
                     _MAX_SPEED_STEP_FRACTION * p[0] + _MAX_SPEED_STEP),
            jnp.clip(delta[1], -_MAX_ANGLE_STEP, _MAX_ANGLE_STEP)])
        p_new = jnp.stack([
            jnp.clip(p[0] + delta[0], _MIN_SPEED, _SPEED_CEILING_FACTOR * cfg.max_speed),
            jnp.clip(p[1] + delta[1], -_HALF_PI + _ANGLE_MARGIN, _HALF_PI - _ANGLE_MARGIN)])
        small = (jnp.abs(delta[0]) <= tol * p[0]) & (jnp.abs(delta[1]) <= tol)
        # The optimality check of the last iterate (its Newton step was negligible).
        scale = jnp.maximum(jnp.abs(r) + jnp.abs(z), 1.0)
        ok = (good & (vz < 0) & (jnp.abs(f[0]) <= _HEIGHT_TOL * scale)
              & (jnp.abs(f[1]) <= _SLOPE_TOL * scale))
        return p_new, good & small, it + 1, ok

    v0, th0 = _ballistic(r, z)
    p0 = jnp.stack([v0, th0]).astype(dtype)
    tol = _NEWTON_STEP_TOL_F64 if dtype == jnp.float64 else _NEWTON_STEP_TOL_F32
    init = (p0, jnp.zeros((), bool), jnp.zeros((), jnp.int32), jnp.zeros((), bool))
    p, done, it, ok = jax.lax.while_loop(cond, body, init)
    return p[0], p[1], ok & done, it


def two_stage_release(relative_landing, eta, *, config: TwoStageConfig = TwoStageConfig(),
                      devices=None):
    """The paper's two-stage shooting (Sec. 4.1.2), batched: the documented baseline.

    Broadcasts over leading batch dimensions.

    Stage 1: with the Eq. 12 speed ``v0``, find the angle of maximal reach in the target plane
    ``z = z_d`` (a grid of ``angle_grid`` angles, then ``golden_section_max``). Stage 2: at
    that angle, iterate Eq. 13, ``v <- v + kappa (r_d - r_l(v))``, ``speed_iterations`` times;
    the result is verified as in ``min_speed_release``.

    Args:
      relative_landing: (..., 3) landing point minus release point (m).
      eta: (...,) drag parameter (1/m).
      config: ``TwoStageConfig`` (static).
      devices: as in ``min_speed_release``.

    Returns:
      ``ShootingResult``.
    """
    x, eta = _prepare(relative_landing, eta)
    kernel = functools.partial(_two_stage_kernel, config=config)
    return broadcast_apply(kernel, (x, eta), (1, 0), fills=(_PAD_POINT, 0.0), devices=devices)


@functools.partial(jax.jit, static_argnames=("config",))
def _two_stage_kernel(x, eta, *, config: TwoStageConfig) -> ShootingResult:
    """One point (3,) and eta () -> ``ShootingResult`` of the two-stage baseline."""
    cfg = config
    r, z, phi, eta, valid = _planar_problem(x, eta)
    v0, _ = _ballistic(r, z)

    def reach(v, theta):  # horizontal reach in the target plane; 0 if never reached
        r_l, _, reached = _plane_landing(v, theta, z, eta, cfg.step, cfg.max_time)
        return jnp.where(reached, r_l, 0.0)

    lim = _HALF_PI - _ANGLE_MARGIN
    grid = jnp.linspace(-lim, lim, cfg.angle_grid, dtype=r.dtype)
    reaches = jax.vmap(lambda th: reach(v0, th))(grid)
    best = jnp.argmax(reaches)
    width = grid[1] - grid[0]
    lo = jnp.maximum(grid[best] - width, -lim)
    hi = jnp.minimum(grid[best] + width, lim)
    theta, _ = golden_section_max(lambda th: reach(v0, th), lo, hi, cfg.golden_iterations)

    def speed_step(_, v):
        return jnp.clip(v + cfg.kappa * (r - reach(v, theta)), _MIN_SPEED,
                        _SPEED_CEILING_FACTOR * cfg.max_speed)

    v = jax.lax.fori_loop(0, cfg.speed_iterations, speed_step, v0)
    ok, t, err = _verify(r, z, v, theta, eta, valid, True, cfg)
    return _result(v, theta, phi, t, ok, err)
