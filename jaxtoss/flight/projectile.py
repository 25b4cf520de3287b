"""Free flight of the released object: quadratic-drag projectile (Eq. 6-8).

The object, released at ``x0`` with velocity ``v0``, obeys Eq. 8 of Bombile & Billard::

    d/dt (x, v) = (v, g - eta * |v| * v),     eta = rho_air * c_D * A / (2 m)   (Eq. 7-8)

with ``g = (0, 0, -9.81)``. There is no closed form for eta > 0, so flights are integrated with
classical fixed-step RK4 inside ``lax.scan``. The landing point is where the trajectory first
*descends* through the plane ``z = landing_height``: the scan freezes on the last state above the
plane, and the crossing inside that step is found by Newton's method on the length ``tau`` of a
partial RK4 step. The last Newton update is taken with gradients switched on, so derivatives of
the landing point and time with respect to every float input (release state, eta, plane height)
are the exact implicit-function derivatives of the discrete flight map (Eq. 8 integrated by RK4),
including the dependence through the crossing time.

Layout (``docs/conventions.md``): ``flight_derivative``, ``rk4_step`` (the one RK4 step of the
package) and ``first_crossing`` are single-instance kernels; ``landing`` and ``trajectory``
broadcast over leading batch dimensions through ``jaxtoss._batching.broadcast_apply``;
``fit_eta`` fits one recorded flight. Settings are keyword arguments whose defaults are the
named constants below (``DEFAULT_STEP``, ``DEFAULT_MAX_TIME``, ...); the shooting solver's
``jaxtoss.flight.shooting.ShootingConfig`` takes its ``step`` and ``max_time`` defaults from
them, so no YAML repeats them. "Not reached" is ``inf``: a flight that does not descend
through the plane within ``max_time`` has an infinite landing time and position (and
``reached = False``), never NaN.

The precision follows the inputs (float32 by default, float64 under ``jax_enable_x64``). The
accuracy of the default step against scipy's DOP853 is asserted in ``tests/test_projectile.py``
(float64 and float32 bounds there).

References:
  M. Bombile, A. Billard, "Bimanual dynamic grabbing and tossing of objects onto a moving
  target", Sec. 2.2, Eq. 6-8.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxtoss._batching import broadcast_apply
from jaxtoss._checks import check_array, check_range, is_traced
from jaxtoss._precision import highest_precision
from jaxtoss.flight.objects import AIR_DENSITY

__all__ = [
    "DEFAULT_MAX_TIME",
    "DEFAULT_STEP",
    "FIT_ETA_INIT",
    "FIT_MAX_ITERATIONS",
    "FIT_TOL",
    "GRAVITY",
    "MAX_SUBSTEP",
    "FitResult",
    "Landing",
    "Trajectory",
    "eta_of",
    "first_crossing",
    "fit_eta",
    "flight_derivative",
    "landing",
    "rk4_step",
    "trajectory",
]

GRAVITY = 9.81
"""Magnitude of the gravitational acceleration (m/s^2); gravity points along -z."""

DEFAULT_STEP = 0.02
"""RK4 step (s) of the landing search (its accuracy: ``tests/test_projectile.py``)."""

DEFAULT_MAX_TIME = 3.0
"""Longest flight (s) searched for a landing; longer flights report ``reached = False``."""

MAX_SUBSTEP = 2.5e-3
"""Longest RK4 step (s) ``trajectory`` and ``fit_eta`` choose when ``substeps`` is None."""

_CROSSING_NEWTON_ITERATIONS = 6
"""Gradient-free Newton iterations on the partial step ``tau`` of a crossing. Started at the
step's end the iteration converges monotonically and quadratically (see ``first_crossing``);
six reach float64 round-off from any start inside one RK4 step."""

_STAND_IN_HEIGHT = -1.0
"""Landing-plane height of the stand-in flight (a drop from rest at the origin onto z = -1 m,
about 23 steps of the default 20 ms) that ``landing`` solves for padding rows and, under jit,
for invalid input (its result is cut off or masked): a short flight, so that an early-exit
batch does not run its whole time budget for them."""

_MIN_FIT_SAMPLES = 4
"""``fit_eta`` needs at least this many samples (7 unknowns, 3 coordinates per sample)."""

_MIN_ETA_INIT = 1e-6
"""Floor of ``fit_eta``'s initial eta, so that its softplus-inverse stays finite."""

FIT_ETA_INIT = 0.05
"""``fit_eta``'s default initial guess of eta (1/m), mid-range for boxes (the paper's: 0.022)."""

FIT_MAX_ITERATIONS = 200
"""``fit_eta``'s default L-BFGS iteration budget."""

FIT_TOL = 1e-10
"""``fit_eta``'s default tolerance on the gradient norm of its loss (mean squared residual)."""


class Landing(NamedTuple):
    """Where and when a flight first descends through the landing plane.

    Attributes:
      position: (..., 3) landing point; ``inf`` where not ``reached``.
      time: (...,) flight time from release (s); ``inf`` where not ``reached``.
      reached: (...,) bool, the plane was crossed downwards within the maximum flight time
        (False also for invalid input under jit).
    """

    position: jax.Array
    time: jax.Array
    reached: jax.Array


class Trajectory(NamedTuple):
    """Sampled flight.

    Attributes:
      position: (..., T, 3) positions at the requested times.
      velocity: (..., T, 3) velocities at the requested times.
    """

    position: jax.Array
    velocity: jax.Array


def eta_of(mass, drag_coefficient, area, air_density=AIR_DENSITY):
    """Aerodynamic parameter of Eq. 8, ``eta = rho c_D A / (2 m)`` (1/m).

    Broadcasts over leading batch dimensions (elementwise).

    Args:
      mass: (...,) object mass (kg), positive.
      drag_coefficient: (...,) drag coefficient c_D (about 1.05 for a cube), non-negative.
      area: (...,) cross-sectional area A in the direction of motion (m^2), non-negative.
      air_density: (...,) rho_air (kg/m^3), ``jaxtoss.flight.objects.AIR_DENSITY`` by default.

    Returns:
      (...,) eta in 1/m.

    Raises:
      ValueError: non-finite values, non-positive mass, negative c_D, area or density.
    """
    for name, value in (("mass", mass), ("drag_coefficient", drag_coefficient),
                        ("area", area), ("air_density", air_density)):
        check_array(name, value)
        check_range(name, value, 0.0, math.inf)
    if not is_traced(mass) and np.any(np.asarray(mass) <= 0):
        raise ValueError("mass: must be positive")
    return (jnp.asarray(air_density) * jnp.asarray(drag_coefficient) * jnp.asarray(area)
            / (2.0 * jnp.asarray(mass)))


# --------------------------------------------------------------------------------------------
# Kernels on one flight. ``state`` is (2, d): row 0 position, row 1 velocity, d = 2 (planar
# (r, z), used by jaxtoss.flight.shooting) or d = 3; gravity acts on the last coordinate.


def _safe_norm(v):
    sq = jnp.sum(v * v, axis=-1, keepdims=True)
    pos = sq > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


def flight_derivative(state, eta):
    """Right-hand side of Eq. 8. Single instance; batch with ``jax.vmap``.

    Args:
      state: (2, d) position (row 0) and velocity (row 1); d = 2 (r, z) or 3 (x, y, z).
      eta: () drag parameter (1/m).

    Returns:
      (2, d) time derivative.
    """
    v = state[1]
    gravity = jnp.zeros_like(v).at[-1].set(-GRAVITY)
    return jnp.stack([v, gravity - eta * _safe_norm(v) * v])


def rk4_step(state, eta, h):
    """One classical Runge-Kutta step of Eq. 8 (the one RK4 step of jaxtoss).

    Single instance; batch with ``jax.vmap``.

    Args:
      state: (2, d) position and velocity.
      eta: () drag parameter.
      h: () step length (s); may be a traced value (used for partial steps).

    Returns:
      (2, d) state after ``h``.
    """
    k1 = flight_derivative(state, eta)
    k2 = flight_derivative(state + 0.5 * h * k1, eta)
    k3 = flight_derivative(state + 0.5 * h * k2, eta)
    k4 = flight_derivative(state + h * k3, eta)
    return state + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def first_crossing(state0, eta, level, *, axis, descending, step, max_time, early_exit=False):
    """First crossing of ``state[0, axis] = level`` in the given direction.

    Single instance; batch with ``jax.vmap``.

    Integrates with fixed RK4 steps, freezes on the last state before the crossing, then solves
    for the partial step ``tau`` with Newton's method (the last update differentiable).
    With ``early_exit`` the steps run in a ``lax.while_loop`` that stops at the crossing
    (a short toss needs a fraction of the steps of the time budget): same result, forward-mode
    differentiable (jvp, jacfwd), but not reverse-mode (``jax.grad``) differentiable.

    Args:
      state0: (2, d) release state.
      eta: () drag parameter.
      level: () crossing level of coordinate ``axis`` of the position.
      axis: static int, which position coordinate.
      descending: static bool; True: from above ``level`` to at-or-below it; False: upwards.
      step: static float, RK4 step (s).
      max_time: static float, longest flight searched (s).
      early_exit: static bool, stop stepping at the crossing (see above).

    Returns:
      ``(state, time, reached)``: (2, d) state at the crossing, () time, () bool. Where not
      ``reached`` the state and time are those of the last step taken (finite; the callers
      mask them).
    """
    n_steps = math.ceil(max_time / step)
    dtype = state0.dtype
    h = jnp.asarray(step, dtype)
    sign = 1.0 if descending else -1.0

    def side(s):  # > 0 before the crossing, <= 0 at or after it
        return sign * (s[0, axis] - level)

    def hermite_peak(s0, s1):
        # Peak of ``side`` inside a step where its rate turns from + to -, from the cubic
        # Hermite interpolant of the coordinate (error O(h^4), as RK4 itself).
        c0, c1 = sign * (s0[0, axis] - level), sign * (s1[0, axis] - level)
        d0, d1 = sign * s0[1, axis], sign * s1[1, axis]
        u = jnp.clip(d0 / jnp.where(d0 > d1, d0 - d1, 1.0), 0.0, 1.0)
        h00, h10 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u
        h01, h11 = -2 * u**3 + 3 * u**2, u**3 - u**2
        return h00 * c0 + h10 * h * d0 + h01 * c1 + h11 * h * d1

    def body(carry, _):
        s, t, done = carry
        s_next = rk4_step(s, eta, h)
        f0, f1 = side(s), side(s_next)
        cross = (f0 > 0) & (f1 <= 0)
        # A flight that rises above the level and falls back within one step, both ends at or
        # below it (e.g. a steep lob whose apex barely clears the plane).
        touch = (f0 <= 0) & (f1 <= 0) & (sign * s[1, axis] > 0) & (sign * s_next[1, axis] < 0)
        touch &= hermite_peak(s, s_next) > 0
        hit = (~done) & (cross | touch)
        done_next = done | hit
        s = jnp.where(done_next, s, s_next)
        t = jnp.where(done_next, t, t + h)
        return (s, t, done_next), None

    init = (state0, jnp.zeros((), dtype), jnp.zeros((), bool))
    if early_exit:
        def cond(c):
            return (~c[0][2]) & (c[1] < n_steps)

        (s_k, t_k, reached), _ = jax.lax.while_loop(
            cond, lambda c: (body(c[0], None)[0], c[1] + 1), (init, 0))
    else:
        (s_k, t_k, reached), _ = jax.lax.scan(body, init, None, length=n_steps)

    def residual(tau, s_k=s_k, eta=eta, level=level):
        return sign * (rk4_step(s_k, eta, tau)[0, axis] - level)

    # Newton on tau in [0, h]. Descending through a height the residual is concave in tau, so
    # Newton started at the step's end (residual <= 0) converges monotonically to the last,
    # descending root even when the apex lies inside the step. Upwards (the r coordinate of
    # jaxtoss.flight.shooting, monotone) it starts from the linear interpolation of the end points.
    if descending:
        tau = jnp.broadcast_to(h, ())
    else:
        s_ng = jax.lax.stop_gradient(s_k)
        f0 = side(s_ng)
        f1 = side(rk4_step(s_ng, jax.lax.stop_gradient(eta), h))
        tau = jax.lax.stop_gradient(jnp.clip(h * f0 / jnp.where(f0 > f1, f0 - f1, 1.0), 0.0, h))

    def newton(tau, consts=None):
        f, df = jax.jvp(lambda t: residual(t, *(consts or ())), (tau,), (jnp.ones_like(tau),))
        df = jnp.where(jnp.abs(df) > 0, df, 1.0)
        return jnp.clip(tau - f / df, 0.0, h)

    # Iterate on gradient-free copies, so that no tangents are carried through the loop.
    consts = jax.lax.stop_gradient((s_k, eta, level))
    tau = jax.lax.fori_loop(0, _CROSSING_NEWTON_ITERATIONS, lambda _, t: newton(t, consts),
                            tau)
    # Two final, differentiable Newton updates started at the root: the first carries the exact
    # implicit-function derivative d tau / d inputs = -(d f / d inputs) / (d f / d tau), the
    # second makes second derivatives exact as well (jaxtoss.flight.shooting needs Hessians).
    tau = newton(newton(tau))
    return rk4_step(s_k, eta, tau), t_k + tau, reached


# --------------------------------------------------------------------------------------------
# Public, broadcasting entry points.


def _result_dtype(*xs):
    return jnp.result_type(*(jnp.asarray(x) for x in xs), jnp.float32)


def landing(release_position, release_velocity, eta, landing_height=0.0, *,
            step=DEFAULT_STEP, max_time=DEFAULT_MAX_TIME, early_exit=False):
    """Landing point and flight time of released objects (Eq. 8).

    Broadcasts over leading batch dimensions.

    Args:
      release_position: (..., 3) release position (m).
      release_velocity: (..., 3) release velocity (m/s).
      eta: (...,) drag parameter (1/m), >= 0.
      landing_height: (...,) height z of the landing plane (m).
      step: RK4 step (s), static.
      max_time: longest flight searched (s), static.
      early_exit: static; stop stepping at the crossing (``lax.while_loop``): faster for short
        flights, forward-mode differentiable only (see ``first_crossing``).

    Returns:
      ``Landing(position (..., 3), time (...,), reached (...,))``, the batch shape being the
      broadcast of the inputs' leading shapes. Where the flight does not descend through the
      plane within ``max_time``, ``reached`` is False and position and time are ``inf``; under
      jit the same holds for non-finite inputs and eta < 0.

    Raises:
      ValueError: in eager mode, wrong trailing shapes, non-finite inputs or eta < 0, naming
        the argument.
    """
    check_array("release_position", release_position, last_dims=(3,))
    check_array("release_velocity", release_velocity, last_dims=(3,))
    check_array("eta", eta)
    check_range("eta", eta, 0.0, math.inf)
    check_array("landing_height", landing_height)
    dtype = _result_dtype(release_position, release_velocity, eta, landing_height)
    args = [jnp.asarray(a, dtype) for a in (release_position, release_velocity, eta,
                                            landing_height)]
    kernel = functools.partial(_landing_kernel, step=step, max_time=max_time,
                               early_exit=early_exit)
    return broadcast_apply(kernel, args, (1, 1, 0, 0), fills=(0.0, 0.0, 0.0, _STAND_IN_HEIGHT))


@functools.partial(jax.jit, static_argnames=("step", "max_time", "early_exit"))
def _landing_kernel(x0, v0, eta, z, *, step, max_time, early_exit):
    """One landing: x0, v0 (3,), eta, z () -> ``Landing`` of () leaves (position (3,))."""
    valid = jnp.all(jnp.isfinite(x0)) & jnp.all(jnp.isfinite(v0)) & jnp.isfinite(z)
    valid &= jnp.isfinite(eta) & (eta >= 0)
    # Finite stand-ins where invalid so that no NaN enters the scan or its gradient.
    x0s = jnp.where(valid, x0, 0.0)
    v0s = jnp.where(valid, v0, 0.0)
    etas = jnp.where(valid, eta, 0.0)
    zs = jnp.where(valid, z, _STAND_IN_HEIGHT)
    s, t, reached = first_crossing(jnp.stack([x0s, v0s]), etas, zs, axis=2, descending=True,
                                   step=step, max_time=max_time, early_exit=early_exit)
    ok = reached & valid
    pos = s[0].at[2].set(zs)  # exactly on the plane (the Newton residual is round-off)
    return Landing(jnp.where(ok, pos, jnp.inf), jnp.where(ok, t, jnp.inf), ok)


def trajectory(release_position, release_velocity, eta, times, *, substeps=None):
    """Positions and velocities of the flight at given times after release (Eq. 8).

    Broadcasts over leading batch dimensions (of the release state and eta; the sample times
    are shared). Between consecutive sample times (and from 0 to the first one) the flight is
    integrated with ``substeps`` equal RK4 steps.

    Args:
      release_position: (..., 3) release position (m).
      release_velocity: (..., 3) release velocity (m/s).
      eta: (...,) drag parameter (1/m).
      times: (T,) non-decreasing times since release (s), >= 0.
      substeps: static int, RK4 steps per sample interval. ``None`` chooses the smallest count
        that keeps every step at most ``MAX_SUBSTEP``; that needs concrete ``times`` (pass it
        explicitly under jit).

    Returns:
      ``Trajectory(position (..., T, 3), velocity (..., T, 3))``.

    Raises:
      ValueError: wrong shapes, non-finite or decreasing or negative times (eager), or
        ``substeps=None`` with traced times.
    """
    check_array("release_position", release_position, last_dims=(3,))
    check_array("release_velocity", release_velocity, last_dims=(3,))
    check_array("eta", eta)
    check_array("times", times)
    if not is_traced(times):
        t = np.asarray(times, dtype=float)
        if t.ndim != 1:
            raise ValueError(f"times: expected shape (T,), got {t.shape}")
        if np.any(t < 0) or np.any(np.diff(t) < 0):
            raise ValueError("times: must be non-negative and non-decreasing")
    if substeps is None:
        if is_traced(times):
            raise ValueError("substeps: must be given when times is traced (inside jit)")
        substeps = _substeps_for(np.asarray(times, dtype=float))
    dtype = _result_dtype(release_position, release_velocity, eta, times)
    times = jnp.asarray(times, dtype)
    gaps = jnp.diff(times, prepend=jnp.zeros((1,), dtype))
    args = [jnp.asarray(a, dtype) for a in (release_position, release_velocity, eta)]

    def kernel(x0, v0, eta):
        return _trajectory_kernel(x0, v0, eta, gaps, substeps=int(substeps))

    return broadcast_apply(kernel, args, (1, 1, 0))


def _substeps_for(times: np.ndarray) -> int:
    """RK4 steps per interval so that no step of the intervals of ``times`` exceeds
    ``MAX_SUBSTEP``."""
    gaps = np.diff(np.concatenate([[0.0], times.reshape(-1)]))
    return max(1, math.ceil(float(np.max(gaps, initial=0.0)) / MAX_SUBSTEP))


@functools.partial(jax.jit, static_argnames=("substeps",))
def _trajectory_kernel(x0, v0, eta, gaps, *, substeps):
    """One flight: x0, v0 (3,), eta (), gaps (T,) -> ``Trajectory`` of (T, 3) leaves."""
    def sample(s, gap):
        h = gap / substeps
        s = jax.lax.fori_loop(0, substeps, lambda _, s: rk4_step(s, eta, h), s)
        return s, s

    _, states = jax.lax.scan(sample, jnp.stack([x0, v0]), gaps)
    return Trajectory(states[:, 0], states[:, 1])


class FitResult(NamedTuple):
    """Identified free-flight parameters of one recorded flight.

    Attributes:
      eta: () identified drag parameter (1/m).
      release_position: (3,) position at the first sample time.
      release_velocity: (3,) velocity at the first sample time.
      rms_residual: () root-mean-square position residual of the fit (m).
      iterations: () optimiser iterations used.
    """

    eta: jax.Array
    release_position: jax.Array
    release_velocity: jax.Array
    rms_residual: jax.Array
    iterations: jax.Array


def fit_eta(times, positions, *, eta_init=FIT_ETA_INIT, max_iterations=FIT_MAX_ITERATIONS,
            tol=FIT_TOL, substeps=None):
    """Identify eta and the release state from one recorded, noisy flight.

    Single instance (one flight; eager: the initial guess is fitted with numpy).

    Least squares on the positions, ``min sum_i |x(t_i; x0, v0, eta) - p_i|^2``, by gradient
    descent through the differentiable rollout (``optax.lbfgs`` with its zoom line search).
    The initial guess of ``(x0, v0)`` comes from a quadratic polynomial fit of the samples, eta
    is optimised as ``softplus`` of a free variable so that it stays positive.

    Args:
      times: (T,) increasing sample times (s); the release state is fitted at ``times[0]``.
      positions: (T, 3) measured positions (m), T >= 4.
      eta_init: initial guess of eta (1/m).
      max_iterations: optimiser iteration budget.
      tol: stop when the gradient norm of the mean squared residual falls below this.
      substeps: RK4 steps per sample interval, as in ``trajectory``.

    Returns:
      ``FitResult``.

    Raises:
      ValueError: wrong shapes, non-finite samples, fewer than 4 samples, non-increasing times.
    """
    check_array("times", times)
    check_array("positions", positions, last_dims=(3,))
    t = np.asarray(times, dtype=float)
    p = np.asarray(positions, dtype=float)
    if t.ndim != 1 or p.shape != (t.shape[0], 3):
        raise ValueError(f"positions: expected shape ({t.shape[0]}, 3) for {t.shape} times, "
                         f"got {p.shape}")
    if t.shape[0] < _MIN_FIT_SAMPLES:
        raise ValueError(f"times: need at least {_MIN_FIT_SAMPLES} samples to identify eta")
    if np.any(np.diff(t) <= 0):
        raise ValueError("times: must be strictly increasing")
    rel_t = t - t[0]
    if substeps is None:
        substeps = _substeps_for(rel_t)
    coef = np.polyfit(rel_t, p, 2)  # (3, 3): rows t^2, t, 1
    dtype = _result_dtype(positions)
    params0 = {
        "x0": jnp.asarray(coef[2], dtype),
        "v0": jnp.asarray(coef[1], dtype),
        "raw_eta": jnp.asarray(np.log(np.expm1(max(eta_init, _MIN_ETA_INIT))), dtype),
    }
    rel_t = jnp.asarray(rel_t, dtype)
    target = jnp.asarray(p, dtype)
    n = target.shape[0]

    def loss(params):
        eta = jax.nn.softplus(params["raw_eta"])
        traj = trajectory(params["x0"], params["v0"], eta, rel_t, substeps=substeps)
        return jnp.sum((traj.position - target) ** 2) / n

    solver = optax.lbfgs()
    value_and_grad = optax.value_and_grad_from_state(loss)

    @jax.jit
    @highest_precision
    def run(params):
        def step(carry):
            params, state, _, it = carry
            value, grad = value_and_grad(params, state=state)
            updates, state = solver.update(grad, state, params, value=value, grad=grad,
                                           value_fn=loss)
            params = optax.apply_updates(params, updates)
            return params, state, optax.tree.norm(grad), it + 1

        def cond(carry):
            _, _, gnorm, it = carry
            return (it < max_iterations) & (gnorm > tol)

        init = (params, solver.init(params), jnp.asarray(jnp.inf, dtype), jnp.zeros((), int))
        params, _, _, it = jax.lax.while_loop(cond, step, init)
        return params, it

    params, it = run(params0)
    rms = jnp.sqrt(loss(params))
    return FitResult(jax.nn.softplus(params["raw_eta"]), params["x0"], params["v0"], rms, it)
