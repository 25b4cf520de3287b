"""The motion capture's measurement noise, measured from the frames themselves.

The target estimator's Kalman filter and its outlier gate assume a noise ``noise_std`` per
axis (``EstimatorConfig``). A tracker noisier than assumed breaks both: at 5 mm of real noise
against 1 mm assumed, the normalized innovation of a typical frame is about 75 against the
gate's 16.3, so nearly every frame is gated out, the re-acquisition's line fit is refused for
the same reason, and the estimate stays STALE: no plan is ever made (the sensitivity study's
``scenario.measurement_noise = 0.005`` row, before this module). So the estimator measures the
noise it sees, without a model of the target's motion, and never assumes less than
``noise_std``.

The measurement. Three consecutive frames at times ``t1 < t2 < t3`` (spacings ``h1``, ``h2``)
give the second divided difference ``w . z`` with ``w = 2 (1 / (h1 (h1 + h2)), -1 / (h1
h2), 1 / (h2 (h1 + h2)))``. It is zero for any straight-line motion, so on a belt it is noise
plus ``a`` (the acceleration: under 1 m/s^2 for the paper's perturbation, 0.03 mm at 120 Hz).
Normalized, ``e = w . z / |w|`` has the variance ``sigma^2`` of one frame's noise per axis,
for any spacing. The squares ``e^2`` of the last ``noise_window`` triples (all finite frames,
used by the filter or gated out, so the estimate does not depend on the gate it sets) and
three axes are kept. The noise variance is a median of means: the means of ``e^2`` over groups
of ``GROUP`` = 5 consecutive triples (15 squares each), their median, over the median of a
group mean under pure noise (0.9165: below chi-square's 15 / 15 = 0.9559, because consecutive
triples share frames, so a group holds fewer than 15 independent squares; by simulation of 4e5
groups). A median,
because an outlier frame or a jump of the tray spoils the three triples that contain it (one
or two groups) and must not raise the noise for the next half second; of group means, because
a median over all 180 squares needed a sort that cost ~20 us a frame on a CPU (ten times the
rest of the estimator), and the 12 group means sort in well under one (2.7 us a frame for the
whole estimator with it, 1.2 us without), spreading less (the measured standard deviation
spreads by ~9% over 60 triples, against ~10%). Triples across a gap longer than ``max_gap``
(missing frames: the acceleration term grows with the square of the spacing) are not counted.

The variance in use (``measured_variance``): ``noise_std^2`` while fewer than
``min_samples`` squares are kept or while the measured variance stays under ``ratio`` times
it (a dead band, 3 by default: at the assumed noise the filter is exactly the fixed-noise
filter of ``jaxtoss.motion.kalman``), else the measured variance. The band must hold the
median's spread and what outliers add to it: over 60 triples the measured standard deviation
spreads by about 9% (1st-99th percentile 0.8-1.2 of the truth), and a fraction ``p`` of
outlier frames spoils one or two groups each (2% of frames: the median rises by ~10%).

References:
  M. Bombile, A. Billard, Sec. 7 (sensing: Savitzky-Golay and a Kalman filter on motion
  capture). R. K. Mehra, "On the identification of variances and adaptive Kalman
  filtering", IEEE TAC 15 (1970) (adaptive estimation of the measurement noise).
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["GROUP", "GROUP_MEAN_MEDIAN", "measured_variance", "normalized_second_difference"]

#: Consecutive triples per group mean.
GROUP = 5
#: The median of a group's mean ``e^2`` in units of the noise variance, for white noise on
#: regular frames (Monte Carlo, 4e5 groups of 5 overlapping triples x 3 axes; chi-square's
#: 15 / 15 would be 0.9559 for independent squares).
GROUP_MEAN_MEDIAN = 0.9165


def normalized_second_difference(frames, max_gap):
    """``(e (3,), ok ())``: the normalized second difference of the last three frames.

    Args:
      frames: (L, 4) time and position of the buffered frames, oldest first (L >= 3); the
        last three are used.
      max_gap: largest spacing (s) of a counted triple.

    Returns:
      ``e``, the per-axis second divided difference over its weights' norm (variance: one
      frame's noise variance), and ``ok``: the spacings are positive and at most ``max_gap``.
    """
    t, z = frames[-3:, 0], frames[-3:, 1:]
    h1, h2 = t[1] - t[0], t[2] - t[1]
    ok = (h1 > 0) & (h2 > 0) & (jnp.maximum(h1, h2) <= max_gap)
    h1s, h2s = jnp.where(ok, h1, 1.0), jnp.where(ok, h2, 1.0)
    w = jnp.stack([1.0 / (h1s * (h1s + h2s)), -1.0 / (h1s * h2s), 1.0 / (h2s * (h1s + h2s))])
    e = (w @ z) / jnp.sqrt(jnp.sum(w * w))
    return jnp.where(ok, e, 0.0), ok


def measured_variance(samples, floor, ratio, min_groups):
    """The measurement-noise variance in use, per axis, from the kept squares.

    Args:
      samples: (W, 3) squares ``e^2`` of the last triples, oldest first (``inf`` in empty
        slots); W a multiple of ``GROUP``.
      floor: the assumed variance ``noise_std^2``.
      ratio: the dead band: the measured variance replaces ``floor`` only above ``ratio *
        floor``.
      min_groups: least number of full groups (``GROUP`` triples each) for a measurement.

    Returns:
      () the variance (m^2), ``floor`` or the measured one.
    """
    means = jnp.mean(samples.reshape(-1, GROUP * 3), axis=1)  # inf where a slot is empty
    n = jnp.sum(jnp.isfinite(means))
    ordered = jnp.sort(means)  # the empty groups (inf) last
    median = ordered[jnp.maximum((n - 1) // 2, 0)]
    var = median / GROUP_MEAN_MEDIAN
    use = (n >= min_groups) & (var > ratio * floor)
    return jnp.where(use, var, floor).astype(samples.dtype)
