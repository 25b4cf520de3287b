"""Target estimation: the tray on the conveyor, seen by motion capture (Sec. 6.2 and 7).

The planner and the controller need the target's position ``x^t``, velocity ``xdot^t`` and
average speed ``v_bar^t``: the state-to-go of Eq. 36-37 walks back from the intercept along
``xdot^t / |xdot^t|`` by ``v_bar^t (L_r / v_bar^r + dt_ff)``, and the velocity modulation of
Eq. 39 scales with ``v_bar^t``. Motion capture gives positions only (120 Hz, 1 mm per axis
here); the controller runs at 200 Hz, so ``estimate`` predicts to any time between frames.

Model. Per axis, a constant-velocity state (position, velocity) driven by white acceleration
of spectral density ``q`` (``process_noise``), the measurement the position with variance
``noise_std^2``: the Kalman filter of ``jaxtoss.motion.kalman`` (closed-form, per-axis 2x2
blocks). Timestamps are the frames' own: irregular spacing and missing frames are exact.
This module is the estimator (the frame-by-frame state machine and its eager front); its
settings and statuses (``EstimatorConfig``, ``EstimatorStatus``) are defined in
``jaxtoss.motion.estimator_config``, its pytrees ``EstimatorState`` and ``TargetEstimate`` in
``jaxtoss.motion.estimator_state``; they are re-exported here, as is ``savgol_fit``.

How Savitzky-Golay and the Kalman filter combine, and why. Sec. 7 says only that "velocity
information was estimated using a Savitzky-Golay smoother and a Kalman filter"; the authors'
controller differentiates the target position with an order-3, 10-frame SG filter and smooths
that derivative with a KF. Here the KF runs on the *raw* positions, and the SG fit is used
where a model-free local fit is the right tool:

* The KF on raw positions is the minimum-variance estimator of this model: at constant speed
  it reaches the Cramer-Rao bound of a straight-line fit (0.87 mm/s per axis after 0.5 s of
  1 mm noise at 120 Hz; measured 0.86 mm/s, ``tests/test_estimation.py``). SG outputs of
  overlapping windows share 9 of their 10 frames; fed to a KF as independent measurements
  they count each frame ten times, so the filter is overconfident and its gain is a tuning
  knob rather than the model's.
* The order-3 SG derivative at the newest frame is noisy: 0.11 m/s per mm of position noise
  (the norm of its 10 coefficients), a third of the belt's 0.3 m/s, so it needs heavy
  smoothing anyway; averaged as they are, its speeds ``|v|`` would overestimate the
  ``v_bar^t`` of Eq. 37 by 0.04 m/s at 0.3 m/s and 0.10 m/s at 0.1 m/s (the noise of the
  other two axes adds to the norm).
* The outlier gate needs a raw innovation with a known covariance: a chi-square test with 3
  degrees of freedom on ``y^T S^-1 y`` (``gate``). An outlier that enters an SG window
  corrupts the next ten outputs instead.
* The SG fit (``savgol_fit``, a weighted least-squares polynomial over the window at any
  time; it equals ``scipy.signal.savgol_filter`` on a regular window; module
  ``jaxtoss.motion.savgol``) serves two purposes.
  (1) Re-acquisition: after ``reacquire_frames`` (N = 8) consecutive gated frames, they are
  fitted by a local straight line (the order-1 SG fit of those N frames). If every frame lies
  within the gate of that line they are a real change, not scattered outliers, and the
  filter restarts from the fit: with its own velocity kept when the line's velocity agrees
  with it within the gate (a tray displaced along the belt: the belt's speed is unchanged),
  else with the line's position and velocity and their least-squares covariance (the belt
  sped up, stopped or reversed). A jump is followed on its 8th frame (58 ms after the first
  displaced one); a speed step of 0.15 m/s leaves the gate within a few frames and is
  re-acquired about 0.1 s after it. (2) ``window_fit``: the authors' order-3, 10-frame SG
  position and velocity of the frames in use, a model-free cross-check of the KF (and for
  figures).

Average speed (Eq. 37): ``v_bar^t`` is "approximated from velocity measurements over a time
window" (Sec. 6.2): here the mean of the filtered speeds ``|v|`` after the frames of the last
``average_window`` seconds (0.5 s), recorded once the filter is out of its warm-up. It equals
the current speed at constant speed, and averages a perturbed belt over the window.

Bad frames never reach the estimate. A frame is skipped (``valid=False``, non-finite position
or time, or a time not after the previous frame's) or gated out, and counted; the status is
WARMING_UP for the first ``warmup_frames`` frames after a (re)start and STALE after
``max_consecutive_misses`` frames (or that long in time) without a used one. Outputs are
always finite: "unknown" is a large finite variance with a status, never NaN.

The process noise trades noise at constant speed for lag under continuous acceleration: the
default ``q = 3e-6 m^2/s^3`` gives 0.5 mm/s of velocity noise at constant speed and leaves
speed *steps* to the re-acquisition; a belt whose speed oscillates (the paper's 1 Hz, 0.15
m/s perturbation) is followed with a lag (velocity error 68 mm/s RMS; 38 and 33 mm/s with
``q`` of 3e-3 and 3e-2, at 6.5 and 15 mm/s of noise at constant speed). ``docs/estimation.md``
has the measurements.

Precision: float32 by default, float64 under ``jax_enable_x64`` (the dtype of the state
follows ``init``'s position or ``dtype``). In float32 keep timestamps small (seconds since the
episode's start): at 1000 s their spacing is 6e-5 s, under 1 % of a frame. The kernels are
traced at HIGHEST matmul precision (``jaxtoss._precision``; only the SG fit has products).

One target per call: batch with ``jax.vmap``. The public functions check their arguments
eagerly (``ValueError`` naming the argument) and jit themselves with the config static; inside
a caller's jit or vmap they are inlined. ``filter_track`` runs a whole track in one
``lax.scan`` (tests, figures).

References:
  M. Bombile, A. Billard, "Bimanual dynamic grabbing and tossing of objects onto a moving
  target", Sec. 6.2 (Eq. 36-37), Sec. 6.3 (Eq. 39), Sec. 7 (sensing). A. Savitzky, M. J. E.
  Golay, "Smoothing and differentiation of data by simplified least squares procedures",
  Anal. Chem. 36 (1964).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxtoss._checks import check_array, is_traced
from jaxtoss._precision import highest_precision
from jaxtoss.motion.estimator_config import (
    UNKNOWN_POSITION_VARIANCE,
    EstimatorConfig,
    EstimatorStatus,
)
from jaxtoss.motion.estimator_state import _C, COUNTERS, EstimatorState, TargetEstimate
from jaxtoss.motion.kalman import _kf_update, _pack, _predict, _reacquire
from jaxtoss.motion.noise import measured_variance, normalized_second_difference
from jaxtoss.motion.savgol import _savgol_fit, savgol_fit

__all__ = [
    "COUNTERS",
    "EstimatorConfig",
    "EstimatorState",
    "EstimatorStatus",
    "TargetEstimate",
    "estimate",
    "filter_track",
    "init",
    "noise_std",
    "savgol_fit",
    "update",
    "window_fit",
]

# --------------------------------------------------------------------------------------------
# Kernels.


def _shift_in(buffer, value, push):
    """Drop the oldest entry and append ``value`` when ``push``."""
    shifted = jnp.concatenate([buffer[1:], jnp.asarray(value, buffer.dtype)[None]], axis=0)
    return jnp.where(push, shifted, buffer)


def _empty_state(config: EstimatorConfig, time, dtype) -> EstimatorState:
    n_buf, n_speed = config.buffer_length, config.speed_buffer_length
    i32 = jnp.int32
    time = jnp.asarray(time, dtype)
    cov = _pack(jnp.full(3, UNKNOWN_POSITION_VARIANCE, dtype), jnp.zeros(3, dtype),
                jnp.full(3, config.initial_velocity_std ** 2, dtype))
    status = jnp.where(jnp.isfinite(time), EstimatorStatus.WARMING_UP,
                       EstimatorStatus.INVALID_INPUT)
    counters = jnp.zeros(len(COUNTERS), i32).at[_C["status"]].set(status)
    return EstimatorState(
        frames=jnp.zeros((n_buf, 4), dtype),
        frame_used=jnp.zeros(n_buf, bool),
        mean=jnp.zeros(6, dtype),
        covariance=cov,
        clock=jnp.stack([jnp.where(jnp.isfinite(time), time, 0.0).astype(dtype),
                         jnp.asarray(-jnp.inf, dtype)]),
        speeds=jnp.zeros((n_speed, 3), dtype),
        counters=counters,
        noise=jnp.full((config.noise_buffer_length, 3), jnp.inf, dtype),
    )


def _noise_variance(noise, config: EstimatorConfig):
    """The measurement-noise variance in use (``jaxtoss.motion.noise``)."""
    r = jnp.asarray(config.noise_std ** 2, noise.dtype)
    if not config.adapt_noise:
        return r
    return measured_variance(noise, r, config.noise_ratio, 4)  # 20 triples


@highest_precision
def _update(state: EstimatorState, measurement, time, valid, config: EstimatorConfig):
    dtype = state.mean.dtype
    i32 = jnp.int32
    q = config.process_noise
    n_re = config.reacquire_frames
    z = jnp.asarray(measurement, dtype)
    t = jnp.asarray(time, dtype)
    finite = (jnp.asarray(valid, bool) & jnp.all(jnp.isfinite(z)) & jnp.isfinite(t)
              & (t > state.last_frame_time))
    t_frame = t
    t = jnp.where(finite, t, state.update_time)

    # The noise: this frame's second difference with the two finite frames before it (the
    # buffer holds them once three have passed), then the variance in use.
    noise = state.noise
    if config.adapt_noise:
        last3 = jnp.concatenate([state.frames[-2:],
                                 jnp.concatenate([t_frame[None], z])[None].astype(dtype)])
        e, ok = normalized_second_difference(last3, 3.0 / config.rate)
        ok = ok & finite & (state.used + state.rejected >= 2)
        noise = _shift_in(noise, e * e, ok)
    r = _noise_variance(noise, config)

    mean_p, cov_p = _predict(state.mean, state.covariance, t - state.update_time, q)
    z = jnp.where(finite, z, mean_p[:3])  # nothing non-finite goes further
    y = z - mean_p[:3]
    nis = jnp.sum(y * y / (cov_p[:, 0, 0] + r))
    gated = state.started & ~(nis <= config.gate)
    start = finite & ~state.started
    accept = finite & state.started & ~gated
    reject = finite & gated
    used_now = start | accept

    mean_u, cov_u = _kf_update(mean_p, cov_p, y, r)
    mean_0 = jnp.concatenate([z, jnp.zeros(3, dtype)])
    cov_0 = _pack(jnp.full(3, r, dtype), jnp.zeros(3, dtype),
                  jnp.full(3, config.initial_velocity_std ** 2, dtype))

    frames = _shift_in(state.frames, jnp.concatenate([t[None], z]), finite)
    frame_times, frame_positions = frames[:, 0], frames[:, 1:]
    frame_used = _shift_in(state.frame_used, used_now, finite)

    n_rejections = state.consecutive_rejections + reject.astype(i32)
    mean_r, cov_r, consistent, _ = _reacquire(
        frame_times[-n_re:], frame_positions[-n_re:], t, mean_p, cov_p, r, config.gate)
    reacq = reject & (n_rejections >= n_re) & consistent
    frame_used = jnp.where(reacq, jnp.arange(frame_used.shape[0]) >= frame_used.shape[0]
                           - n_re, frame_used)

    mean = jnp.where(reacq, mean_r, jnp.where(accept, mean_u,
                                              jnp.where(start, mean_0, state.mean)))
    cov = jnp.where(reacq, cov_r, jnp.where(accept, cov_u,
                                            jnp.where(start, cov_0, state.covariance)))
    fresh = used_now | reacq
    frames_since_start = jnp.where(
        start, 1, jnp.where(reacq, n_re, state.frames_since_start + accept.astype(i32)))
    frames_since_start = frames_since_start.astype(i32)
    consecutive_misses = jnp.where(fresh, 0, state.consecutive_misses + 1).astype(i32)

    push_speed = fresh & (frames_since_start >= config.warmup_frames)
    speed = jnp.sqrt(jnp.sum(mean[3:] ** 2))

    stale = consecutive_misses >= config.max_consecutive_misses
    warming = ~(state.started | start) | (frames_since_start < config.warmup_frames)
    status = jnp.where(stale, EstimatorStatus.STALE,
                       jnp.where(warming, EstimatorStatus.WARMING_UP,
                                 EstimatorStatus.OK)).astype(i32)
    counters = jnp.stack([
        status,
        state.used + used_now.astype(i32) + n_re * reacq.astype(i32),
        state.skipped + (~finite).astype(i32),
        state.rejected + reject.astype(i32) - n_re * reacq.astype(i32),
        state.reacquisitions + reacq.astype(i32),
        frames_since_start,
        consecutive_misses,
        jnp.where(fresh, 0, n_rejections),
    ]).astype(i32)
    return EstimatorState(
        frames=frames,
        frame_used=frame_used,
        mean=mean,
        covariance=cov,
        clock=jnp.stack([jnp.where(fresh, t, state.update_time),
                         jnp.where(finite, t, state.last_frame_time)]),
        speeds=_shift_in(state.speeds, jnp.stack([t, speed, jnp.ones((), dtype)]), push_speed),
        counters=counters,
        noise=noise,
    )


@highest_precision
def _estimate(state: EstimatorState, time, config: EstimatorConfig) -> TargetEstimate:
    dtype = state.mean.dtype
    t = jnp.asarray(time, dtype)
    finite = jnp.isfinite(t)
    t = jnp.where(finite, t, state.update_time)
    dt = t - state.update_time
    mean, cov = _predict(state.mean, state.covariance, dt, config.process_noise)
    velocity = mean[3:]
    w = jnp.where(state.speeds[:, 0] > t - config.average_window, state.speeds[:, 2], 0.0)
    total = jnp.sum(w)
    average = jnp.where(total > 0,
                        jnp.sum(w * state.speeds[:, 1]) / jnp.where(total > 0, total, 1.0),
                        jnp.sqrt(jnp.sum(velocity ** 2)))
    c00, c01, c11 = cov[:, 0, 0], cov[:, 0, 1], cov[:, 1, 1]
    covariance = jnp.block([[jnp.diag(c00), jnp.diag(c01)], [jnp.diag(c01), jnp.diag(c11)]])
    late = dt * config.rate > config.max_consecutive_misses
    status = jnp.where(~finite, EstimatorStatus.INVALID_INPUT,
                       jnp.where(late | (state.status == EstimatorStatus.STALE),
                                 EstimatorStatus.STALE, state.status))
    return TargetEstimate(position=mean[:3], velocity=velocity,
                          average_speed=average.astype(dtype), covariance=covariance,
                          status=jnp.asarray(status, jnp.int32))


# --------------------------------------------------------------------------------------------
# Public API.


def _float_dtype(value):
    if value is not None:
        dt = jnp.asarray(value).dtype
        if jnp.issubdtype(dt, jnp.floating):
            return dt
    return jnp.zeros(()).dtype


def _check_config(config):
    if not isinstance(config, EstimatorConfig):
        raise ValueError(f"config: expected an EstimatorConfig, got {type(config).__name__}")


def _check_shape(name, value, shape):
    if not is_traced(value):
        check_array(name, value, finite=False)
        if np.shape(value) != shape:
            raise ValueError(f"{name}: expected shape {shape}, got {np.shape(value)} "
                             "(one target per call: batch with jax.vmap)")


def _init(config, position, time, dtype):
    state = _empty_state(config, time, dtype)
    if position is None:
        return state
    z = jnp.asarray(position, dtype)
    t = jnp.asarray(time, dtype)
    ok = jnp.all(jnp.isfinite(z)) & jnp.isfinite(t)
    state = _update(state, z, t, True, config)
    status = jnp.where(ok, state.status, EstimatorStatus.INVALID_INPUT)
    return state._replace(counters=state.counters.at[_C["status"]].set(status))


def _window_fit(state, config):
    w = config.sg_window
    times = state.frame_times[-w:]
    used = state.frame_used[-w:]
    any_used = jnp.any(used)
    t_last = jnp.where(any_used, jnp.max(jnp.where(used, times, -jnp.inf)), state.update_time)
    pos, vel = _savgol_fit(times, state.frame_positions[-w:], used.astype(state.mean.dtype),
                           t_last, config.sg_order)
    return (jnp.where(any_used, pos, state.mean[:3]), jnp.where(any_used, vel, state.mean[3:]))


def _filter_track(times, measurements, valid, config, return_state):
    first = jnp.where(jnp.isfinite(times[0]), times[0], 0.0)
    state = _empty_state(config, first, measurements.dtype)

    def step(s, frame):
        t, z, ok = frame
        s = _update(s, z, t, ok, config)
        return s, _estimate(s, t, config)

    final, estimates = jax.lax.scan(step, state, (times, measurements, valid))
    return (estimates, final) if return_state else estimates


# The public functions check eagerly, then call these (jit at the public boundary; inside a
# caller's jit or vmap they are inlined).
_init_jit = jax.jit(_init, static_argnames=("config", "dtype"))
_update_jit = jax.jit(_update, static_argnames="config")
_estimate_jit = jax.jit(_estimate, static_argnames="config")
_window_fit_jit = jax.jit(_window_fit, static_argnames="config")
_filter_track_jit = jax.jit(_filter_track, static_argnames=("config", "return_state"))


def init(config: EstimatorConfig, position=None, time=0.0, *, dtype=None) -> EstimatorState:
    """A fresh estimator, optionally started at a first measured position.

    Args:
      config: ``EstimatorConfig``.
      position: (3,) first measured position (m), or None: the filter starts at the first
        finite frame given to ``update``.
      time: () time of ``position``, or the start of the staleness clock when None (s).
      dtype: float dtype of the state; default that of ``position``, else JAX's default float.

    Returns:
      ``EstimatorState``; status WARMING_UP, or INVALID_INPUT for a non-finite position or
      time (then no frame is used).

    Raises:
      ValueError: (eagerly) a wrong config or shape.

    Single instance; batch with ``jax.vmap``.
    """
    _check_config(config)
    _check_shape("time", time, ())
    if position is not None:
        _check_shape("position", position, (3,))
    dtype = jnp.dtype(dtype) if dtype is not None else _float_dtype(position)
    return _init_jit(config, position, time, dtype=dtype)


def update(state: EstimatorState, measurement, time, config: EstimatorConfig, valid=True
           ) -> EstimatorState:
    """Fold one motion-capture frame into the estimate.

    A frame is *skipped* (counted in ``skipped``, nothing else changes) when ``valid`` is
    False, the measurement or time is not finite, or its time is not after the previous
    finite frame's. The first frame starts the filter. Then a frame is *gated* when its
    normalized innovation squared exceeds ``config.gate``: it is counted in ``rejected``,
    kept in the buffer, and the filter is unchanged, unless it completes
    ``reacquire_frames`` consecutive gated frames on one line: then the filter restarts from
    them (``reacquisitions``). Otherwise the frame updates the Kalman filter.

    Args:
      state: ``EstimatorState``.
      measurement: (3,) measured position (m); may be non-finite (skipped).
      time: () its timestamp (s); irregular spacing is fine.
      config: ``EstimatorConfig`` (static under jit).
      valid: () bool, False for a missing frame.

    Returns:
      The new ``EstimatorState``. Never raises inside jit; no NaN enters the state.

    Raises:
      ValueError: (eagerly) a wrong config or shape.

    Single instance; batch with ``jax.vmap``.
    """
    _check_config(config)
    _check_shape("measurement", measurement, (3,))
    _check_shape("time", time, ())
    return _update_jit(state, measurement, time, valid, config=config)


def estimate(state: EstimatorState, time, config: EstimatorConfig) -> TargetEstimate:
    """The target's position, velocity and average speed predicted to ``time``.

    The Kalman mean and covariance are predicted from the last used frame to ``time`` (the
    controller's clock, 200 Hz, between the 120 Hz frames; a time before the last frame
    predicts backwards). The status is the state's, STALE when ``time`` is more than
    ``max_consecutive_misses / rate`` after the last used frame, INVALID_INPUT for a
    non-finite time (then the estimate is the one at the last used frame).

    Args:
      state: ``EstimatorState``.
      time: () query time (s).
      config: ``EstimatorConfig`` (static under jit).

    Returns:
      ``TargetEstimate``.

    Raises:
      ValueError: (eagerly) a wrong config or shape.

    Single instance; batch with ``jax.vmap``.
    """
    _check_config(config)
    _check_shape("time", time, ())
    return _estimate_jit(state, time, config=config)


def noise_std(state: EstimatorState, config: EstimatorConfig):
    """The measurement noise the filter uses now, standard deviation per axis (m).

    ``config.noise_std`` until the frames show more (``adapt_noise``: a median of group means
    of the squared normalized second differences of the last ``noise_window`` frame triples,
    above the dead band ``noise_ratio``; ``jaxtoss.motion.noise``).

    Args:
      state: ``EstimatorState``.
      config: ``EstimatorConfig`` (static under jit).

    Returns:
      () noise standard deviation (m).

    Single instance; batch with ``jax.vmap``.
    """
    _check_config(config)
    return jnp.sqrt(_noise_variance(state.noise, config))


def window_fit(state: EstimatorState, config: EstimatorConfig):
    """Savitzky-Golay fit of the used frames among the last ``sg_window`` frames.

    Args:
      state: ``EstimatorState``.
      config: ``EstimatorConfig`` (static under jit).

    Returns:
      ``(position, velocity)``: (3,) each, the order-``sg_order`` local polynomial and its
      derivative at the newest used frame of the window; the Kalman mean when it holds none.

    Single instance; batch with ``jax.vmap``.
    """
    _check_config(config)
    return _window_fit_jit(state, config=config)


def filter_track(times, measurements, config: EstimatorConfig, valid=None, *,
                 return_state: bool = False):
    """Run the estimator over a whole track (``lax.scan``): the estimate after each frame.

    Args:
      times: (T,) frame times (s).
      measurements: (T, 3) measured positions (m); non-finite frames are skipped.
      config: ``EstimatorConfig`` (static under jit).
      valid: (T,) bool, False for missing frames; all True if None.
      return_state: static; also return the final ``EstimatorState``.

    Returns:
      ``TargetEstimate`` with a leading (T,) axis, estimated at each frame's time after that
      frame (INVALID_INPUT where that time is not finite); with ``return_state``,
      ``(estimates, final_state)``.

    Raises:
      ValueError: (eagerly) wrong shapes.

    Single track; batch with ``jax.vmap``.
    """
    _check_config(config)
    if not is_traced(times, measurements, valid):
        check_array("times", times, finite=False)
        check_array("measurements", measurements, last_dims=(3,), finite=False)
        shapes = [np.shape(times), np.shape(measurements)]
        shapes += [] if valid is None else [np.shape(valid)]
        n = shapes[0][0] if len(shapes[0]) == 1 else -1
        if n < 1 or shapes[1] != (n, 3) or (valid is not None and shapes[2] != (n,)):
            raise ValueError("times, measurements: expected shapes (T,) and (T, 3) (and (T,) "
                             "for valid), got " + ", ".join(map(str, shapes)))
    dtype = _float_dtype(measurements)
    times = jnp.asarray(times, dtype)
    measurements = jnp.asarray(measurements, dtype)
    valid = jnp.ones(times.shape, bool) if valid is None else jnp.asarray(valid, bool)
    return _filter_track_jit(times, measurements, valid, config=config,
                             return_state=return_state)
