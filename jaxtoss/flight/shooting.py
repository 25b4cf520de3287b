"""Minimum-speed release velocities: batched shooting for the quadratic-drag projectile.

For a landing point ``x_bar`` relative to the release point, find the release velocity of
least speed whose trajectory (Eq. 8) descends through ``x_bar`` (Sec. 4.1.2 of Bombile &
Billard). Drag acts along the velocity, so the flight stays in the vertical plane through the
release point and ``x_bar`` (Fig. 4): with ``r = |(x, y)|``, ``phi = atan2(y, x)`` the problem is
planar in ``(r, z)`` and the release velocity is ``v (cos(theta) cos(phi), cos(theta) sin(phi),
sin(theta))``.

Three solvers, all batched over leading dimensions and jit/vmap compatible:

``ballistic_min_speed``
    The drag-free closed form of Eq. 12 (the paper's initial guess).
``two_stage_release``
    The paper's baseline (Sec. 4.1.2): at the Eq. 12 speed find the angle of maximal reach
    (grid + golden section), then update the speed at that fixed angle with Eq. 13,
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

References:
  M. Bombile, A. Billard, Sec. 4.1.2, Eq. 12-13, Fig. 4-5.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import functools

from jaxtoss._checks import bucket_size, check_array, check_range, pad_rows
from jaxtoss._precision import highest_precision
from jaxtoss.flight.projectile import DEFAULT_MAX_TIME, DEFAULT_STEP, GRAVITY, first_crossing

__all__ = [
    "ShootingResult",
    "planar_coordinates",
    "release_velocity",
    "ballistic_min_speed",
    "min_speed_release",
    "two_stage_release",
    "DEFAULT_MAX_SPEED",
    "sample_sector",
]

DEFAULT_MAX_SPEED = 15.0
"""Release speeds above this (m/s) count as unreachable."""

_HALF_PI = 0.5 * math.pi
_MIN_RADIUS = 1e-6


class ShootingResult(NamedTuple):
    """A release velocity for a relative landing point.

    Attributes:
      velocity: (..., 3) release velocity (m/s); NaN where not ``converged``.
      speed: (...,) its norm (m/s); NaN where not ``converged``.
      angle: (...,) release angle above the horizontal (rad); NaN where not ``converged``.
      flight_time: (...,) time from release to the landing point (s); NaN where not
        ``converged``.
      converged: (...,) bool: a verified solution (lands within tolerance, speed within the
        limit, finite input).
      landing_error: (...,) distance between where the returned velocity lands (exact
        free-flight model) and the point (m); NaN where the plane is never reached.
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

    Args:
      relative_landing: (..., 3) landing point relative to the release point.

    Returns:
      ``(r, z, phi)``, each (...,): horizontal distance, height, azimuth.
    """
    x, y, z = relative_landing[..., 0], relative_landing[..., 1], relative_landing[..., 2]
    return jnp.hypot(x, y), z, jnp.arctan2(y, x)


def release_velocity(speed, angle, phi):
    """3-D release velocity from planar speed, elevation angle and azimuth.

    Args:
      speed: (...,) release speed. angle: (...,) elevation. phi: (...,) azimuth.

    Returns:
      (..., 3) velocity.
    """
    c = jnp.cos(angle)
    return jnp.stack([speed * c * jnp.cos(phi), speed * c * jnp.sin(phi), speed * jnp.sin(angle)],
                     axis=-1)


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
    return (jnp.where(ok, r, 1.0), jnp.where(ok, z, 0.0), phi, jnp.where(ok, eta, 0.0), ok)


def _prepare(relative_landing, eta):
    check_array("relative_landing", relative_landing, last_dims=(3,))
    check_array("eta", eta)
    check_range("eta", eta, 0.0, math.inf)
    dtype = jnp.result_type(jnp.asarray(relative_landing), jnp.asarray(eta), jnp.float32)
    x = jnp.asarray(relative_landing, dtype)
    eta = jnp.asarray(eta, dtype)
    batch = jnp.broadcast_shapes(x.shape[:-1], eta.shape)
    x = jnp.broadcast_to(x, batch + (3,)).reshape(-1, 3)
    eta = jnp.broadcast_to(eta, batch).reshape(-1)
    return x, eta, batch


def _finish(batch, speed, theta, phi, time, ok, err, iterations=None):
    nan = jnp.nan
    speed = jnp.where(ok, speed, nan)
    theta = jnp.where(ok, theta, nan)
    if iterations is None:
        iterations = jnp.zeros(ok.shape, jnp.int32)
    result = ShootingResult(release_velocity(speed, theta, phi), speed, theta,
                            jnp.where(ok, time, nan), ok, err, iterations.astype(jnp.int32))
    return jax.tree.map(lambda a: a.reshape(batch + a.shape[1:]), result)


def ballistic_min_speed(relative_landing):
    """Least drag-free release speed to a relative landing point (Eq. 12).

    Args:
      relative_landing: (..., 3) landing point minus release point (m).

    Returns:
      ``ShootingResult``; ``flight_time = r / (v cos(theta))``, ``landing_error`` 0. Points with
      ``r = 0`` (straight above or below) or non-finite are not ``converged``.
    """
    x, _, batch = _prepare(relative_landing, 0.0)
    r, z, phi = planar_coordinates(x)
    ok = jnp.all(jnp.isfinite(x), axis=-1) & (r > _MIN_RADIUS)
    rs = jnp.where(ok, r, 1.0)
    zs = jnp.where(ok, z, 0.0)
    speed, theta = _ballistic(rs, zs)
    time = rs / (speed * jnp.cos(theta))
    return _finish(batch, speed, theta, phi, time, ok, jnp.where(ok, 0.0, jnp.nan))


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


def _verify(r, z, speed, theta, eta, ok, landing_tol, max_speed, step, max_time):
    """Check a candidate: it must descend through (r, z) within tolerance, below max_speed."""
    r_l, t, reached = _plane_landing(speed, theta, z, eta, step, max_time)
    err = jnp.where(reached, jnp.abs(r_l - r), jnp.nan)
    ok = ok & reached & (err <= landing_tol) & (speed <= max_speed) & jnp.isfinite(speed)
    return ok, t, err


def min_speed_release(relative_landing, eta, *, max_speed=DEFAULT_MAX_SPEED, iterations=30,
                      landing_tol=1e-4, step=DEFAULT_STEP, max_time=DEFAULT_MAX_TIME):
    """Exact least-speed release velocity under quadratic drag (Newton on the envelope).

    Args:
      relative_landing: (..., 3) landing point minus release point (m).
      eta: (...,) drag parameter (1/m), >= 0.
      max_speed: release speeds above this are reported unreachable (m/s).
      iterations: Newton iteration budget (a ``while_loop`` that stops when all converged).
      landing_tol: largest accepted distance between the verified landing and the point (m).
      step: RK4 step of the rollouts (s).
      max_time: longest flight considered (s).

    Returns:
      ``ShootingResult`` with the batch shape of the broadcast inputs. ``converged`` is False
      for points straight above/below (r = 0), points needing more than ``max_speed``, solves
      that did not verify and, under jit, non-finite input or eta < 0.

    Raises:
      ValueError: in eager mode, a wrong shape, non-finite input or eta < 0, naming the
        argument.
    """
    x, eta, batch = _prepare(relative_landing, eta)
    n = x.shape[0]
    x, eta = pad_rows(bucket_size(n), (x, jnp.array([1.0, 0.0, 0.0])), (eta, 0.0))
    out = _min_speed_flat(x, eta, max_speed=max_speed, iterations=iterations,
                          landing_tol=landing_tol, step=step, max_time=max_time)
    return _finish(batch, *(a[:n] for a in out))


@functools.partial(jax.jit, static_argnames=("iterations", "step", "max_time"))
def _min_speed_flat(x, eta, *, max_speed, iterations, landing_tol, step, max_time):
    def one(x, eta):
        r, z, phi, eta_s, ok = _planar_problem(x, eta)
        speed, theta, ok_n, it = _newton_envelope(r, z, eta_s, iterations, max_speed, step,
                                                  max_time)
        ok, t, err = _verify(r, z, speed, theta, eta_s, ok & ok_n, landing_tol, max_speed, step,
                             max_time)
        return speed, theta, phi, t, ok, err, it

    return jax.vmap(one)(x, eta)


@highest_precision
def _newton_envelope(r, z, eta, iterations, max_speed, step, max_time):
    """Damped Newton on F = [z_c - z_d, dz_c/dtheta] over p = (speed, theta)."""
    dtype = r.dtype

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
        return (~done) & (it < iterations)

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
        fallback = jnp.stack([0.25 * p[0] + 0.1, jnp.clip(0.1 * jnp.sign(f[1]), -0.1, 0.1)])
        delta = jnp.where(good, newton, fallback)
        delta = jnp.stack([jnp.clip(delta[0], -0.5 * p[0], 0.5 * p[0] + 0.5),
                           jnp.clip(delta[1], -0.25, 0.25)])
        p_new = jnp.stack([jnp.clip(p[0] + delta[0], 1e-3, 2.0 * max_speed),
                           jnp.clip(p[1] + delta[1], -_HALF_PI + 1e-3, _HALF_PI - 1e-3)])
        small = (jnp.abs(delta[0]) <= tol * p[0]) & (jnp.abs(delta[1]) <= tol)
        # The optimality check of the last iterate (its Newton step was negligible).
        scale = jnp.maximum(jnp.abs(r) + jnp.abs(z), 1.0)
        ok = good & (vz < 0) & (jnp.abs(f[0]) <= 1e-4 * scale) & (jnp.abs(f[1]) <= 1e-3 * scale)
        return p_new, good & small, it + 1, ok

    v0, th0 = _ballistic(r, z)
    p0 = jnp.stack([v0, th0]).astype(dtype)
    tol = 1e-7 if dtype == jnp.float64 else 2e-6
    init = (p0, jnp.zeros((), bool), jnp.zeros((), jnp.int32), jnp.zeros((), bool))
    p, done, it, ok = jax.lax.while_loop(cond, body, init)
    return p[0], p[1], ok & done, it


def two_stage_release(relative_landing, eta, *, kappa=1.0, angle_grid=64, golden_iterations=30,
                      speed_iterations=300, max_speed=DEFAULT_MAX_SPEED, landing_tol=1e-4,
                      step=DEFAULT_STEP, max_time=DEFAULT_MAX_TIME):
    """The paper's two-stage shooting (Sec. 4.1.2), batched: the documented baseline.

    Stage 1: with the Eq. 12 speed ``v0``, find the angle of maximal reach in the target plane
    ``z = z_d`` (a grid of ``angle_grid`` angles, then golden-section refinement). Stage 2: at
    that angle, iterate Eq. 13, ``v <- v + kappa (r_d - r_l(v))``, until the landing is within
    ``landing_tol``.

    Args:
      relative_landing: (..., 3) landing point minus release point (m).
      eta: (...,) drag parameter (1/m).
      kappa: Eq. 13 update rate (1/s).
      angle_grid: static number of grid angles in stage 1.
      golden_iterations: static golden-section iterations in stage 1.
      speed_iterations: static Eq. 13 iteration budget.
      max_speed, landing_tol, step, max_time: as in ``min_speed_release``.

    Returns:
      ``ShootingResult``.
    """
    x, eta, batch = _prepare(relative_landing, eta)
    n = x.shape[0]
    x, eta = pad_rows(bucket_size(n), (x, jnp.array([1.0, 0.0, 0.0])), (eta, 0.0))
    out = _two_stage_flat(x, eta, kappa=kappa, angle_grid=angle_grid,
                          golden_iterations=golden_iterations, speed_iterations=speed_iterations,
                          max_speed=max_speed, landing_tol=landing_tol, step=step,
                          max_time=max_time)
    return _finish(batch, *(a[:n] for a in out))


@functools.partial(jax.jit, static_argnames=("angle_grid", "golden_iterations",
                                             "speed_iterations", "step", "max_time"))
def _two_stage_flat(x, eta, *, kappa, angle_grid, golden_iterations, speed_iterations, max_speed,
                    landing_tol, step, max_time):
    golden = (math.sqrt(5.0) - 1.0) / 2.0

    def one(x, eta):
        r, z, phi, eta, ok = _planar_problem(x, eta)
        v0, _ = _ballistic(r, z)

        def reach(v, theta):  # horizontal reach in the target plane; 0 if never reached
            r_l, _, reached = _plane_landing(v, theta, z, eta, step, max_time)
            return jnp.where(reached, r_l, 0.0)

        lim = _HALF_PI - 1e-3
        grid = jnp.linspace(-lim, lim, angle_grid, dtype=r.dtype)
        reaches = jax.vmap(lambda th: reach(v0, th))(grid)
        best = jnp.argmax(reaches)
        width = grid[1] - grid[0]
        lo = jnp.maximum(grid[best] - width, -lim)
        hi = jnp.minimum(grid[best] + width, lim)

        def golden_step(_, bounds):
            lo, hi = bounds
            a = hi - golden * (hi - lo)
            b = lo + golden * (hi - lo)
            left = reach(v0, a) >= reach(v0, b)
            return jnp.where(left, lo, a), jnp.where(left, b, hi)

        lo, hi = jax.lax.fori_loop(0, golden_iterations, golden_step, (lo, hi))
        theta = 0.5 * (lo + hi)

        def speed_step(_, v):
            return jnp.clip(v + kappa * (r - reach(v, theta)), 1e-3, 2.0 * max_speed)

        v = jax.lax.fori_loop(0, speed_iterations, speed_step, v0)
        ok, t, err = _verify(r, z, v, theta, eta, ok, landing_tol, max_speed, step, max_time)
        return v, theta, phi, t, ok, err

    return jax.vmap(one)(x, eta)


def sample_sector(n, reach, half_angle, *, radial="uniform", seed=0):
    """Relative landing points in a spherical sector about +x (the domain of Sec. 4.1.2).

    Args:
      n: number of points.
      reach: ``(low, high)`` distance from the release point (m).
      half_angle: cone half-angle about +x (rad); directions are uniform on the spherical cap.
      radial: ``"uniform"`` in reach (even coverage of short tosses) or ``"volume"`` (uniform
        in the sector's volume).
      seed: numpy random seed, or a ``numpy.random.Generator`` to draw from (then the
        caller's stream continues after these draws).

    Returns:
      (n, 3) float64 numpy array.

    Raises:
      ValueError: unknown ``radial``.
    """
    rng = np.random.default_rng(seed)
    lo, hi = reach
    if radial == "volume":
        rho = np.cbrt(rng.uniform(lo**3, hi**3, n))
    elif radial == "uniform":
        rho = rng.uniform(lo, hi, n)
    else:
        raise ValueError(f"radial: expected 'uniform' or 'volume', got {radial!r}")
    a = np.arccos(rng.uniform(np.cos(half_angle), 1.0, n))
    b = rng.uniform(0.0, 2.0 * np.pi, n)
    d = np.stack([np.cos(a), np.sin(a) * np.cos(b), np.sin(a) * np.sin(b)], axis=-1)
    return rho[:, None] * d
