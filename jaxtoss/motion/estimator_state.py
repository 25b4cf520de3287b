"""The target estimator's pytrees: its state between frames and the estimate it gives.

``EstimatorState`` (8 arrays: the ring buffer of frames, the Kalman mean and per-axis
covariance of ``jaxtoss.motion.kalman``, the clock, the speeds behind the average speed
``v_bar^t`` of Eq. 37, the counters in the order of ``COUNTERS``, and the squared second
differences behind the measured noise of ``jaxtoss.motion.noise``) and ``TargetEstimate``
(position, velocity, ``v_bar^t`` and covariance of Eq. 36-37 at a query time, with its
``EstimatorStatus`` code). The estimator that fills them is ``jaxtoss.motion.estimation``.

References:
  M. Bombile, A. Billard, "Bimanual dynamic grabbing and tossing of objects onto a moving
  target", Sec. 6.2 (Eq. 36-37), Sec. 7 (sensing).
"""

from __future__ import annotations

from typing import NamedTuple

import jax

__all__ = ["COUNTERS", "EstimatorState", "TargetEstimate"]

#: Order of ``EstimatorState.counters``.
COUNTERS = ("status", "used", "skipped", "rejected", "reacquisitions", "frames_since_start",
            "consecutive_misses", "consecutive_rejections")
_C = {name: i for i, name in enumerate(COUNTERS)}


class EstimatorState(NamedTuple):
    """The estimator between two frames (a pytree of 8 arrays; one target).

    Few leaves, because a jitted call pays for each one; the properties name their parts.

    Attributes:
      frames: (L, 4) time (s) and measured position (m) of the last ``L =
        config.buffer_length`` finite frames, oldest first (0 in empty slots).
      frame_used: (L,) bool, the frame is part of the current track (used by the Kalman
        filter, or re-acquired); the Savitzky-Golay window reads only these.
      mean: (6,) Kalman mean, position then velocity, at ``update_time`` (m, m/s).
      covariance: (3, 2, 2) Kalman covariance of (position, velocity) for each axis; the model
        keeps the axes independent, so this is the (6, 6) covariance without its zeros.
      clock: (2,) ``update_time``, the time of ``mean`` (the last used frame; the ``init``
        time before any), and ``last_frame_time``, the newest finite frame's (-inf before
        any; a frame not after it is skipped).
      speeds: (M, 3) time (s), filtered speed ``|v|`` (m/s) and 1 (0 in empty slots) after
        each used frame past the warm-up, for the last ``M = config.speed_buffer_length``
        such frames.
      counters: (8,) int32, in the order of ``COUNTERS``: ``status`` (``EstimatorStatus``
        after the last frame); ``used`` (frames used in all); ``skipped`` (non-finite,
        ``valid=False``, or not after the previous frame); ``rejected`` (gated out and never
        used: re-acquired frames move from ``rejected`` to ``used``, so ``used + skipped +
        rejected`` is the number of frames passed); ``reacquisitions`` (restarts from
        consistent gated frames); ``frames_since_start`` (used since the (re)start);
        ``consecutive_misses`` (frames since the last used one); ``consecutive_rejections``
        (gated frames since the last used one).
      noise: (W, 3) squared normalized second differences of the last ``W =
        config.noise_buffer_length`` frame triples, per axis (``inf`` in empty slots): the
        measured noise of ``jaxtoss.motion.noise``.
    """

    frames: jax.Array
    frame_used: jax.Array
    mean: jax.Array
    covariance: jax.Array
    clock: jax.Array
    speeds: jax.Array
    counters: jax.Array
    noise: jax.Array

    @property
    def frame_times(self):
        """(L,) times of the buffered frames."""
        return self.frames[..., 0]

    @property
    def frame_positions(self):
        """(L, 3) positions of the buffered frames."""
        return self.frames[..., 1:]

    @property
    def update_time(self):
        """() time of the Kalman mean."""
        return self.clock[..., 0]

    @property
    def last_frame_time(self):
        """() time of the newest finite frame (-inf before any)."""
        return self.clock[..., 1]

    @property
    def started(self):
        """() bool, the filter has used a frame."""
        return self.used > 0

    status = property(lambda self: self.counters[..., _C["status"]],
                      doc="() int32 ``EstimatorStatus`` after the last frame.")
    used = property(lambda self: self.counters[..., _C["used"]], doc="() frames used.")
    skipped = property(lambda self: self.counters[..., _C["skipped"]], doc="() frames skipped.")
    rejected = property(lambda self: self.counters[..., _C["rejected"]],
                        doc="() frames gated out and never used.")
    reacquisitions = property(lambda self: self.counters[..., _C["reacquisitions"]],
                              doc="() restarts from consistent gated frames.")
    frames_since_start = property(lambda self: self.counters[..., _C["frames_since_start"]],
                                  doc="() frames used since the (re)start.")
    consecutive_misses = property(lambda self: self.counters[..., _C["consecutive_misses"]],
                                  doc="() frames since the last used one.")
    consecutive_rejections = property(
        lambda self: self.counters[..., _C["consecutive_rejections"]],
        doc="() gated frames since the last used one.")


class TargetEstimate(NamedTuple):
    """The target's state predicted to a query time.

    Attributes:
      position: (3,) position (m).
      velocity: (3,) velocity (m/s).
      average_speed: () mean of the filtered speeds after the frames of the last
        ``average_window`` seconds, ``v_bar^t`` of Eq. 37 (m/s); the current speed when the
        window holds none.
      covariance: (6, 6) covariance of (position, velocity).
      status: () int32 ``EstimatorStatus``.
    """

    position: jax.Array
    velocity: jax.Array
    average_speed: jax.Array
    covariance: jax.Array
    status: jax.Array
