"""Settings and statuses of the target estimator (Sec. 6.2 and 7): ``EstimatorConfig``,
``EstimatorStatus``.

The estimator itself (the Kalman filter on the raw frames, the Savitzky-Golay re-acquisition,
the average speed of Eq. 37, and why they combine so) is ``jaxtoss.motion.estimation``, which
re-exports these names.

References:
  M. Bombile, A. Billard, Sec. 6.2 (Eq. 36-37), Sec. 7 (sensing).
"""

from __future__ import annotations

import dataclasses
import enum
import math

from jaxtoss import status as _status
from jaxtoss.motion.noise import GROUP

__all__ = ["UNKNOWN_POSITION_VARIANCE", "EstimatorConfig", "EstimatorStatus"]

#: Variance (m^2) reported for the position before any frame was used: a finite placeholder
#: for "unknown" (the status says WARMING_UP).
UNKNOWN_POSITION_VARIANCE = 1.0e6


@_status.register({
    "WARMING_UP": "target estimator warming up: fewer than warmup_frames frames used since it "
                  "(re)started (none at all: the estimate is a placeholder)",
    "STALE": "target estimate stale: no frame used for max_consecutive_misses frames (missing, "
             "non-finite or gated out); the estimate is an extrapolation",
    "INVALID_INPUT": "target estimator: non-finite query time or initial position/time; the "
                     "outputs are the last finite values",
})
class EstimatorStatus(enum.IntEnum):
    """Whether a target estimate can be used (``TargetEstimate.status``, codes 401-499)."""

    OK = 0
    WARMING_UP = 401  # fewer than ``warmup_frames`` frames used since the (re)start
    STALE = 402  # ``max_consecutive_misses`` frames (or that long) without a used frame
    INVALID_INPUT = 403  # non-finite query time, or non-finite ``init`` position/time


@dataclasses.dataclass(frozen=True)
class EstimatorConfig:
    """Settings of the target estimator (hashable: static under jit); the one source of defaults.

    Rate, noise and the SG window and order are those of the issue and of the authors'
    controller (``reference/motion.md``); the rest are this module's choices (module docstring).

    Attributes:
      rate: nominal motion-capture rate (Hz); sets the buffer of the average speed and the time
        after which an estimate is STALE. Timestamps themselves may be irregular.
      noise_std: measurement noise, standard deviation per axis (m).
      sg_window: Savitzky-Golay window (frames), the authors' 10 for the target position.
      sg_order: Savitzky-Golay polynomial order, the authors' 3.
      process_noise: spectral density ``q`` of the white acceleration driving the
        constant-velocity model (m^2/s^3), per axis. Larger tracks speed changes faster and is
        noisier at constant speed (see ``docs/estimation.md``).
      initial_velocity_std: prior standard deviation of the velocity when the filter starts at
        its first frame (m/s); the belt's range is 0.05-1.5 m/s.
      gate: chi-square threshold (3 dof) on a frame's normalized innovation squared; a frame
        beyond it is rejected as an outlier. 16.27 is the 99.9% quantile; ``inf`` disables the
        gate (and re-acquisition).
      reacquire_frames: N; after N consecutive gated frames that lie on one straight line
        within the gate (a real jump or a speed change, not scattered outliers) the filter
        restarts from them; a jump is followed N frames after it.
      average_window: window of the average speed ``v_bar^t`` of Eq. 37 (s).
      warmup_frames: frames used since the (re)start before the status is OK.
      max_consecutive_misses: after this many consecutive frames without a used one (missing,
        non-finite or gated out), or this many frame periods ``1 / rate`` without one, the
        estimate is STALE.
      adapt_noise: measure the noise from the frames (``jaxtoss.motion.noise``) and use it
        where it exceeds ``noise_ratio * noise_std^2``; ``noise_std`` is then the least noise
        assumed. False: ``noise_std`` always (a tracker noisier than it is gated out).
      noise_window: frame triples whose second differences measure the noise (60: 0.5 s; a
        multiple of ``jaxtoss.motion.noise.GROUP`` = 5, at least 20).
      noise_ratio: the dead band of the measured noise variance over ``noise_std^2`` (3: a
        tracker up to 1.7 times noisier than assumed keeps the fixed filter, which gates
        about 13% of its frames there; the measured noise of 60 triples spreads by ~9%, and
        outliers lift it, so a narrower band would switch at the assumed noise).
    """

    rate: float = 120.0
    noise_std: float = 1.0e-3
    sg_window: int = 10
    sg_order: int = 3
    process_noise: float = 3.0e-6
    initial_velocity_std: float = 1.5
    gate: float = 16.27
    reacquire_frames: int = 8
    average_window: float = 0.5
    warmup_frames: int = 10
    max_consecutive_misses: int = 30
    adapt_noise: bool = True
    noise_window: int = 60
    noise_ratio: float = 3.0

    def __post_init__(self):
        def positive(name, allow_inf=False):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0 and (allow_inf or math.isfinite(v))):
                raise ValueError(f"{name}: expected a positive number, got {v!r}")

        for name in ("rate", "noise_std", "process_noise", "initial_velocity_std",
                     "average_window"):
            positive(name)
        if not isinstance(self.adapt_noise, bool):
            raise ValueError(f"adapt_noise: expected a bool, got {self.adapt_noise!r}")
        if not (isinstance(self.noise_ratio, (int, float)) and math.isfinite(self.noise_ratio)
                and self.noise_ratio >= 1):
            raise ValueError(f"noise_ratio: expected a number >= 1, got {self.noise_ratio!r}")
        positive("gate", allow_inf=True)
        for name in ("sg_window", "sg_order", "reacquire_frames", "warmup_frames",
                     "max_consecutive_misses", "noise_window"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool):
                raise ValueError(f"{name}: expected an int, got {v!r}")
        if self.sg_order < 0:
            raise ValueError(f"sg_order: expected >= 0, got {self.sg_order}")
        if self.sg_window < self.sg_order + 1:
            raise ValueError(f"sg_window: expected >= sg_order + 1 = {self.sg_order + 1}, "
                             f"got {self.sg_window}")
        if self.reacquire_frames < 3:
            raise ValueError(f"reacquire_frames: expected >= 3, got {self.reacquire_frames}")
        if self.warmup_frames < 1:
            raise ValueError(f"warmup_frames: expected >= 1, got {self.warmup_frames}")
        if self.noise_window < 20 or self.noise_window % GROUP:
            raise ValueError(f"noise_window: expected a multiple of {GROUP} >= 20, got "
                             f"{self.noise_window}")
        if self.max_consecutive_misses < 1:
            raise ValueError("max_consecutive_misses: expected >= 1, got "
                             f"{self.max_consecutive_misses}")

    @property
    def buffer_length(self) -> int:
        """Frames kept in the ring buffer: the SG window and the re-acquisition frames."""
        return max(self.sg_window, self.reacquire_frames)

    @property
    def noise_buffer_length(self) -> int:
        """Second differences kept for the noise (1 when the noise is not measured)."""
        return self.noise_window if self.adapt_noise else 1

    @property
    def speed_buffer_length(self) -> int:
        """Speeds kept for the average speed: ``average_window`` at ``rate``."""
        return max(1, math.ceil(self.average_window * self.rate - 1e-9))
