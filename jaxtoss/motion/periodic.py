"""Periodic prediction of the target's motion: a sinusoid fitted to its recent positions.

An extension beyond the paper. Sec. 6.2 predicts the target at constant velocity and times the
release with its windowed average speed ``v_bar^t`` (Eq. 37, 39). A belt whose speed
oscillates (the perturbation of Sec. 7.2, ``v = v_nom + a_pert sin(omega_p t)``) moves the tray
up to ``2 a_pert / omega_p`` (4.8 cm for the paper's 0.15 m/s at 2 pi rad/s) off that line
within one stroke and flight, and that is the landing error left along the belt
(``docs/simulation.md``). When the recent positions are periodic, this module predicts them:

    x(t) = c + v s + a cos(w s) + b sin(w s),      s = t - t_ref,                       (P1)

``c, v, a, b`` in R^3 (one frequency ``w`` for the three axes), ``t_ref`` the newest sample's
time. **Fit** (``fit_periodic``, variable projection): for each ``w`` of a grid on
``[omega_min, omega_max]``, (P1) is linear in ``(c, v, a, b)`` and solved by least squares over
the window; the ``w`` of least residual is refined by the vertex of the parabola through the
residuals of its two neighbours and solved once more. **Trust** (``PeriodicModel.ok``): the
window is full, the best ``w`` lies inside the grid (not on its ends), the position amplitude
``sqrt(|a|^2 + |b|^2)`` reaches ``min_amplitude`` (a constant belt gives noise-sized
amplitudes), the RMS residual per axis stays within ``max_rms`` (a belt that stops or is pulled
back is not periodic: its fit leaves millimetres to centimetres), the speed along the mean
velocity never falls below ``min_speed`` (no stop or reversal within a period), and everything
is finite. A model that is not
trusted is not used: the caller falls back to the constant-velocity prediction of the paper.

**Arrival** (``arrival_time``): the time ``tau`` after ``time`` at which the target has moved
``distance`` along the unit ``direction``, ``d . (x(time + tau) - x(time)) = distance``. It is
solved when the model's speed along ``d`` stays above ``min_speed`` (``v_d - w |(a_d, b_d)|``:
then the displacement increases strictly and the root is unique, bracketed by the fastest and
the slowest speed), by Newton steps kept inside that bracket; otherwise ``inf`` (not predicted).
The controller turns it into the effective approach speed ``distance / tau``, which replaces
``v_bar^t`` in the release timing and in beta (``jaxtoss.motion.controller``).

The samples are the motion-capture frames the target estimator accepted (outliers gated by it),
kept at ``rate`` (Hz) over the last ``window`` seconds (``observe``): 60 samples by default, so
a fit is about 48 small least-squares solves. Its products are traced at HIGHEST matmul
precision (``jaxtoss._precision``). Single-instance kernels; batch with ``jax.vmap``. Settings
in ``PeriodicConfig`` (hashable, static under jit; off by default, so the paper's estimator is
the default).

References:
  M. Bombile, A. Billard, "Bimanual dynamic grabbing and tossing of objects onto a moving
  target", Sec. 6.2 (the constant-velocity prediction this replaces), Sec. 7.2 (the sinusoidal
  perturbation). G. Golub, V. Pereyra, "Separable nonlinear least squares: the variable
  projection method and its applications", Inverse Problems 19 (2003).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxtoss._precision import highest_precision

__all__ = ["PeriodicConfig", "PeriodicModel", "PeriodicState", "arrival_time", "displacement",
           "fit_periodic", "init_periodic", "observe"]

#: Newton steps of ``arrival_time`` (each doubles the digits; the bracket keeps them safe).
NEWTON_STEPS = 8


@dataclasses.dataclass(frozen=True)
class PeriodicConfig:
    """Settings of the periodic predictor (hashable; static under jit).

    Attributes:
      enabled: use it (``jaxtoss.sim.KinematicConfig.periodic``); False: the paper's
        constant-velocity prediction, and no periodic state is kept.
      window: seconds of samples a fit reads (2 s: two periods of the paper's 1 Hz).
      rate: samples kept per second (Hz; frames closer than ``1 / rate`` are not kept).
      omega_min, omega_max: the frequency grid's range (rad/s, 0 < min < max).
      n_omega: grid points (>= 5).
      min_amplitude: the smallest position amplitude trusted (m).
      max_rms: the largest RMS residual per axis trusted (m).
      min_speed: the slowest speed trusted along the model's mean velocity (m/s, > 0): a belt
        that may stop or reverse within a period is not predicted (its arrival is not unique).
    """

    enabled: bool = False
    window: float = 2.0
    rate: float = 30.0
    omega_min: float = 3.0
    omega_max: float = 12.0
    n_omega: int = 48
    min_amplitude: float = 3.0e-3
    max_rms: float = 3.0e-3
    min_speed: float = 0.02

    def __post_init__(self):
        for name in ("window", "rate", "omega_min", "max_rms", "min_speed"):
            if not float(getattr(self, name)) > 0:  # also refuses nan
                raise ValueError(f"{name}: expected > 0, got {getattr(self, name)!r}")
        if not float(self.omega_max) > float(self.omega_min):
            raise ValueError(f"omega_max: expected > omega_min = {self.omega_min}, got "
                             f"{self.omega_max!r}")
        if int(self.n_omega) < 5:
            raise ValueError(f"n_omega: expected >= 5, got {self.n_omega!r}")
        if not float(self.min_amplitude) >= 0:
            raise ValueError(f"min_amplitude: expected >= 0, got {self.min_amplitude!r}")
        if self.samples < 8:
            raise ValueError(f"window * rate: expected >= 8 samples, got {self.samples}")

    @property
    def samples(self) -> int:
        """Samples a full window holds."""
        return max(1, math.ceil(float(self.window) * float(self.rate) - 1e-9))


class PeriodicModel(NamedTuple):
    """A fitted (P1) (one target).

    Attributes:
      ok: () bool, trusted (see the module docstring); only then use it.
      omega: () ``w`` (rad/s).
      t_ref: () the time origin of (P1) (s).
      coef: (4, 3) ``c, v, a, b`` of (P1) (m, m/s, m, m).
      rms: () RMS residual per axis of the fit (m; inf before a fit).
    """

    ok: jax.Array
    omega: jax.Array
    t_ref: jax.Array
    coef: jax.Array
    rms: jax.Array

    @property
    def amplitude(self):
        """() position amplitude ``sqrt(|a|^2 + |b|^2)`` (m)."""
        return jnp.sqrt(jnp.sum(self.coef[..., 2:, :] ** 2, axis=(-2, -1)))


class PeriodicState(NamedTuple):
    """The predictor between two frames (one target).

    Attributes:
      samples: (N, 4) time (s) and position (m) of the last ``N = config.samples`` kept
        frames, oldest first (0 in empty slots).
      count: () int32 frames kept in all (the window is full once ``count >= N``).
      model: ``PeriodicModel`` fitted after the last kept frame.
    """

    samples: jax.Array
    count: jax.Array
    model: PeriodicModel


def _blank_model(dtype) -> PeriodicModel:
    zero = jnp.zeros((), dtype)
    return PeriodicModel(jnp.zeros((), bool), zero, zero, jnp.zeros((4, 3), dtype),
                         jnp.asarray(jnp.inf, dtype))


def init_periodic(config: PeriodicConfig, dtype=jnp.float32) -> PeriodicState:
    """The predictor with no samples (its model not ``ok``)."""
    return PeriodicState(jnp.zeros((config.samples, 4), dtype), jnp.int32(0),
                         _blank_model(dtype))


def _basis(s, omega):
    """(..., 4) the regressors of (P1) at times ``s`` since ``t_ref``."""
    ws = omega * s
    return jnp.stack([jnp.ones_like(s), s, jnp.cos(ws), jnp.sin(ws)], axis=-1)


def _solve(s, z, w, omega):
    """Least squares of (P1) at one ``omega``: ``(coef (4, 3), residual sum of squares)``.

    The regressors are scaled (time by the window's span) so the Gram matrix stays well
    conditioned in float32; a tiny ridge keeps a degenerate window finite.
    """
    dtype = z.dtype
    span = jnp.maximum(jnp.max(jnp.abs(s) * w), jnp.asarray(1e-3, dtype))
    x = _basis(s, omega) * jnp.ones(4, dtype).at[1].set(1.0 / span)
    gram = x.T @ (w[:, None] * x) + 1e-9 * jnp.sum(w) * jnp.eye(4, dtype=dtype)
    coef = jnp.linalg.solve(gram, x.T @ (w[:, None] * z))
    resid = x @ coef - z
    coef = coef.at[1].divide(span)
    return coef, jnp.sum(w[:, None] * resid ** 2)


@highest_precision
def fit_periodic(state: PeriodicState, config: PeriodicConfig) -> PeriodicModel:
    """(P1) fitted to the state's samples (see the module docstring).

    Single instance; batch with ``jax.vmap``.

    Args:
      state: ``PeriodicState`` (its ``model`` is ignored).
      config: ``PeriodicConfig``.

    Returns:
      ``PeriodicModel``; ``ok`` False when the fit is not trusted (too few samples, no
      interior frequency, amplitude below ``min_amplitude``, residual above ``max_rms``, a
      speed along the mean velocity that may fall below ``min_speed``).
    """
    samples = state.samples
    dtype = samples.dtype
    n = config.samples
    filled = jnp.arange(n) >= n - jnp.minimum(state.count, n)  # newest last
    w = filled.astype(dtype)
    t_ref = samples[-1, 0]
    s = jnp.where(filled, samples[:, 0] - t_ref, 0.0)
    z = jnp.where(filled[:, None], samples[:, 1:], 0.0)
    grid = jnp.linspace(config.omega_min, config.omega_max, config.n_omega, dtype=dtype)
    coefs, rss = jax.vmap(lambda om: _solve(s, z, w, om))(grid)
    i = jnp.argmin(jnp.where(jnp.isfinite(rss), rss, jnp.inf))
    interior = (i > 0) & (i < config.n_omega - 1)
    j = jnp.clip(i, 1, config.n_omega - 2)
    r0, r1, r2 = rss[j - 1], rss[j], rss[j + 1]
    curv = r0 - 2.0 * r1 + r2
    step = grid[1] - grid[0]
    shift = jnp.where(curv > 0, 0.5 * (r0 - r2) / jnp.where(curv > 0, curv, 1.0), 0.0)
    omega = grid[j] + jnp.clip(shift, -1.0, 1.0) * step
    coef, rss_star = _solve(s, z, w, omega)
    # The refined frequency is kept only when it fits at least as well as the grid's best.
    better = rss_star <= rss[i]
    omega = jnp.where(better, omega, grid[i])
    coef = jnp.where(better, coef, coefs[i])
    rss_best = jnp.minimum(rss_star, rss[i])
    rms = jnp.sqrt(rss_best / jnp.maximum(3.0 * jnp.sum(w), 1.0))
    model = PeriodicModel(jnp.zeros((), bool), omega, t_ref, coef, rms)
    # Along its mean velocity the target never slows below min_speed (no reversal).
    speed = jnp.linalg.norm(coef[1])
    heading = coef[1] / jnp.maximum(speed, 1e-12)
    slowest = speed - omega * jnp.linalg.norm(coef[2:] @ heading)
    ok = ((state.count >= n) & interior & (model.amplitude >= config.min_amplitude)
          & (rms <= config.max_rms) & (slowest >= config.min_speed)
          & jnp.all(jnp.isfinite(coef)) & jnp.isfinite(omega))
    return model._replace(ok=ok)


def observe(state: PeriodicState, measurement, time, valid, config: PeriodicConfig
            ) -> PeriodicState:
    """The state after a frame: kept when ``valid`` (the estimator used it), finite, and
    at least ``1 / config.rate`` after the last kept one (within 1 ms); then re-fitted.

    Single instance; batch with ``jax.vmap`` (vmapped, the fit's ``lax.cond`` runs every
    member's fit in every call).

    Args:
      state: ``PeriodicState``.
      measurement: (3,) measured position (m).
      time: () its time (s).
      valid: () bool, the frame is to be considered (the estimator accepted it).
      config: ``PeriodicConfig``.
    """
    dtype = state.samples.dtype
    z = jnp.asarray(measurement, dtype)
    t = jnp.asarray(time, dtype)
    last = jnp.where(state.count > 0, state.samples[-1, 0], -jnp.inf)
    keep = (valid & jnp.all(jnp.isfinite(z)) & jnp.isfinite(t)
            & (t >= last + 1.0 / config.rate - 1e-3))

    def push(st):
        row = jnp.concatenate([t[None], z])
        samples = jnp.concatenate([st.samples[1:], row[None]], axis=0)
        st = PeriodicState(samples, st.count + 1, st.model)
        return st._replace(model=fit_periodic(st, config))

    return jax.lax.cond(keep, push, lambda st: st, state)


def displacement(model: PeriodicModel, time, horizon):
    """(..., 3) the target's predicted displacement ``x(time + horizon) - x(time)`` by (P1).

    Single instance (one model, one ``time``); ``horizon`` (...,) may hold several times
    ahead (s).
    """
    s0 = jnp.asarray(time) - model.t_ref
    s1 = s0 + jnp.asarray(horizon)
    db = _basis(s1, model.omega) - _basis(s0, model.omega)
    return db @ model.coef


def arrival_time(model: PeriodicModel, time, direction, distance,
                 min_speed=PeriodicConfig.min_speed):
    """() seconds after ``time`` at which (P1) has moved ``distance`` (m, () > 0) along the
    unit ``direction`` (3,); ``inf`` where not predicted: the model not ``ok``, a
    ``distance <= 0`` or non-finite, or a speed along ``direction`` that may fall below
    ``min_speed`` (m/s, ``PeriodicConfig.min_speed``).

    Single instance; batch with ``jax.vmap``. Newton steps inside the bracket of the fastest
    and slowest speeds (``NEWTON_STEPS``): the root to rounding for the belt speeds here.
    """
    c = model.coef @ jnp.asarray(direction, model.coef.dtype)  # (4,) along the direction
    dtype = c.dtype
    distance = jnp.asarray(distance, dtype)
    omega = model.omega
    wave = omega * jnp.sqrt(c[2] ** 2 + c[3] ** 2)  # speed amplitude along d
    v_lo, v_hi = c[1] - wave, c[1] + wave
    usable = (model.ok & (v_lo >= min_speed) & (distance > 0)
              & jnp.isfinite(distance) & jnp.isfinite(time))
    v_lo = jnp.where(usable, v_lo, 1.0)
    v_hi = jnp.where(usable, v_hi, 1.0)
    d_safe = jnp.where(usable, distance, 1.0)
    s0 = jnp.where(usable, jnp.asarray(time, dtype) - model.t_ref, 0.0)
    lo, hi = d_safe / v_hi, d_safe / v_lo

    def along(tau):
        s = s0 + tau
        ws, w0 = omega * s, omega * s0
        pos = (c[1] * tau + c[2] * (jnp.cos(ws) - jnp.cos(w0))
               + c[3] * (jnp.sin(ws) - jnp.sin(w0)))
        vel = c[1] + omega * (c[3] * jnp.cos(ws) - c[2] * jnp.sin(ws))
        return pos - d_safe, vel

    def newton(_, tau):
        f, df = along(tau)
        return jnp.clip(tau - f / jnp.maximum(df, min_speed), lo, hi)

    tau = jax.lax.fori_loop(0, NEWTON_STEPS, newton, d_safe / c[1].clip(v_lo, v_hi))
    return jnp.where(usable, tau, jnp.inf)
