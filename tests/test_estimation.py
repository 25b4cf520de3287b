"""Target estimation (``jaxtoss.motion.estimation``): SG + constant-velocity Kalman filter.

Tolerances: float32 runs are compared with float32 runs (jit/eager, vmap/loop: 1e-5 relative
and absolute, see ``F32``) and with a float64 numpy reference (1e-5 m, 1e-3 m/s); float64 runs
with the float64 references to 1e-9 relative. The statistical checks use fixed ``jax.random``
keys; their bounds sit on the Cramer-Rao bound of a straight-line fit (``_crlb_velocity``).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.signal import savgol_coeffs, savgol_filter

from jaxtoss import status as st
from jaxtoss.motion import estimation as est
from jaxtoss.motion.estimation import EstimatorConfig, EstimatorStatus

CFG = EstimatorConfig()
RATE = CFG.rate
START = np.array([0.75, 2.0, 0.25])  # the paper's tray start (Fig. 16)

N = 300  # frames of every simulated track (2.5 s at 120 Hz): one shape, few compilations
SEEDS = 32

_track = jax.jit(est.filter_track, static_argnames=("config", "return_state"))
_update = jax.jit(est.update, static_argnames="config")
_estimate = jax.jit(est.estimate, static_argnames="config")


@jax.jit
def _batch(keys, t, x):
    """Estimates and final states of one noise draw (1 mm) per key on the true track x."""
    def one(key):
        return est.filter_track(t, x + 1e-3 * jax.random.normal(key, x.shape, x.dtype), CFG,
                                return_state=True)
    return jax.vmap(one)(keys)


def _seeds(key, t, x, n=SEEDS):
    """(estimates, final states) with a leading seed axis, float32."""
    keys = jax.random.split(jax.random.key(key), n)
    return _batch(keys, jnp.asarray(t, jnp.float32), jnp.asarray(x, jnp.float32))


def _noisy(key, positions, std=1e-3):
    positions = jnp.asarray(positions)
    return positions + std * jax.random.normal(key, positions.shape, positions.dtype)


def _line(n, velocity, rate=RATE, start=START):
    """Times (n,) and positions (n, 3) of a tray at constant velocity."""
    t = np.arange(n) / rate
    return t, start + t[:, None] * np.asarray(velocity)


def _crlb_velocity(n, rate=RATE, std=1e-3):
    """Standard deviation of the slope of a least-squares line through n regular samples."""
    dt = 1.0 / rate
    return std / np.sqrt(dt * dt * n * (n * n - 1) / 12.0)


# --------------------------------------------------------------------------------------------
# Constant velocity.


def test_constant_velocity_within_one_percent_after_half_a_second():
    k = 60  # frame 60: 0.5 s at 120 Hz
    v_true = np.array([0.0, -0.3, 0.0])
    e, _ = _seeds(0, *_line(N, v_true))
    v = np.asarray(e.velocity[:, k])
    assert np.all(np.asarray(e.status)[:, k:] == EstimatorStatus.OK)
    speed_err = np.abs(np.linalg.norm(v, axis=1) - 0.3) / 0.3
    assert speed_err.max() <= 0.01, speed_err
    # The average speed (Eq. 37) averages the filtered speeds of the last 0.5 s: at 0.5 s
    # that window still holds the filter's convergence from the warm-up, at 1 s no more.
    avg = np.asarray(e.average_speed[:, 2 * k])
    assert np.abs(avg - 0.3).max() / 0.3 <= 0.01
    vec_err = np.linalg.norm(v - v_true, axis=1) / 0.3
    # RMS of the 3-D error: sqrt(3) x the line-fit bound (0.87 mm/s) is 0.50 % of 0.3 m/s.
    assert np.sqrt(np.mean(vec_err ** 2)) <= 0.007, vec_err
    # and it stays there
    later = np.linalg.norm(np.asarray(e.velocity[:, k:]) - v_true, axis=-1) / 0.3
    assert np.sqrt(np.mean(later ** 2)) <= 0.007


def test_slow_belt_at_the_cramer_rao_bound():
    # 1 % of 0.1 m/s is 1 mm/s, while no estimator beats 0.87 mm/s per axis after 0.5 s of
    # 1 mm noise at 120 Hz (the slope of a least-squares line): per-seed 1 % is out of reach.
    # Checked instead: the along-belt error is at that bound (RMS over seeds, <= 1 %), the
    # estimate is unbiased, and after 1.5 s the average speed's RMS error is 0.5 % (1 % is
    # two standard deviations: the process noise sets the floor, see docs/estimation.md).
    e, _ = _seeds(1, *_line(N, [0.0, -0.1, 0.0]))
    v = np.asarray(e.velocity[:, 60])
    avg = np.asarray(e.average_speed[:, 180])
    bound = _crlb_velocity(61)
    rms = np.sqrt(np.mean((v[:, 1] + 0.1) ** 2))
    assert rms <= 1.15 * bound and rms <= 0.001, (rms, bound)
    assert abs(np.mean(v[:, 1]) + 0.1) <= 3 * bound / np.sqrt(len(v))
    assert np.sqrt(np.mean((avg - 0.1) ** 2)) / 0.1 <= 0.005, avg


# --------------------------------------------------------------------------------------------
# The two parts against references.


@pytest.mark.parametrize("order,window", [(3, 10), (2, 7), (1, 10)])
def test_savgol_part_equals_scipy(order, window):
    dt = 1.0 / RATE
    rng = np.random.default_rng(0)
    values = rng.normal(size=(window, 3)) + np.arange(window)[:, None] * 0.01
    times = 5.0 + np.arange(window) * dt
    ones = np.ones(window)
    pos, vel = est.savgol_fit(times, values, ones, times[-1], order)
    for d, got in ((0, pos), (1, vel)):
        ref = savgol_filter(values, window, order, deriv=d, delta=dt, axis=0, mode="interp")[-1]
        np.testing.assert_allclose(got, ref, rtol=2e-4, atol=2e-4 * (1 if d == 0 else 1 / dt))
    # Evaluated at the centre: the classic SG coefficients.
    mid = (window - 1) // 2
    pos, vel = est.savgol_fit(times, values, ones, times[mid], order)
    np.testing.assert_allclose(pos, savgol_coeffs(window, order, pos=mid, use="dot") @ values,
                               rtol=2e-4, atol=2e-4)
    np.testing.assert_allclose(
        vel, savgol_coeffs(window, order, deriv=1, delta=dt, pos=mid, use="dot") @ values,
        rtol=2e-4, atol=2e-4 / dt)


def test_savgol_irregular_and_missing_samples_equal_polyfit(x64):
    rng = np.random.default_rng(1)
    times = np.cumsum(rng.uniform(0.005, 0.012, size=10))
    values = rng.normal(size=(10, 3))
    weights = np.ones(10)
    weights[[2, 5]] = 0.0
    keep = weights > 0
    for order in (3, 1):
        pos, vel = est.savgol_fit(times, values, weights, times[-1], order)
        for k in range(3):
            c = np.polyfit(times[keep], values[keep, k], order)
            np.testing.assert_allclose(pos[k], np.polyval(c, times[-1]), rtol=1e-9)
            np.testing.assert_allclose(vel[k], np.polyval(np.polyder(c), times[-1]), rtol=1e-9)
    # Three samples: the order drops to 2 (interpolation), two samples: a line.
    for n_on in (3, 2):
        w = np.zeros(10)
        w[-n_on:] = 1.0
        pos, vel = est.savgol_fit(times, values, w, times[-1], 3)
        c = np.polyfit(times[-n_on:], values[-n_on:, 0], n_on - 1)
        np.testing.assert_allclose(pos[0], np.polyval(c, times[-1]), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(vel[0], np.polyval(np.polyder(c), times[-1]), rtol=1e-9)
    pos, vel = est.savgol_fit(times, values, np.zeros(10), times[-1], 3)
    assert np.all(np.asarray(pos) == 0) and np.all(np.asarray(vel) == 0)


def test_window_fit_is_savgol_of_the_last_frames():
    t, x = _line(N, [0.0, -0.3, 0.0])
    z = np.asarray(_noisy(jax.random.key(2), x.astype(np.float32)))
    _, state = _track(jnp.asarray(t, jnp.float32), z, CFG, return_state=True)
    assert np.all(np.asarray(state.frame_used)[-CFG.sg_window:])  # a regular window
    pos, vel = est.window_fit(state, CFG)
    w, o = CFG.sg_window, CFG.sg_order
    dt = 1.0 / RATE
    ref_p = savgol_filter(z[-w:].astype(float), w, o, axis=0, mode="interp")[-1]
    ref_v = savgol_filter(z[-w:].astype(float), w, o, deriv=1, delta=dt, axis=0,
                          mode="interp")[-1]
    np.testing.assert_allclose(pos, ref_p, atol=2e-6)
    np.testing.assert_allclose(vel, ref_v, atol=2e-3)


def _numpy_kf(times, z, cfg):
    """Hand-written 6-state constant-velocity Kalman filter, float64 (the reference)."""
    r, q = cfg.noise_std ** 2, cfg.process_noise
    x = np.concatenate([z[0], np.zeros(3)])
    p = np.diag([r] * 3 + [cfg.initial_velocity_std ** 2] * 3)
    h = np.hstack([np.eye(3), np.zeros((3, 3))])
    means, covs = [x.copy()], [p.copy()]
    for k in range(1, len(times)):
        dt = times[k] - times[k - 1]
        f = np.eye(6)
        f[:3, 3:] = dt * np.eye(3)
        qd = q * np.block([[dt ** 3 / 3 * np.eye(3), dt ** 2 / 2 * np.eye(3)],
                           [dt ** 2 / 2 * np.eye(3), dt * np.eye(3)]])
        x = f @ x
        p = f @ p @ f.T + qd
        s = h @ p @ h.T + r * np.eye(3)
        k_gain = p @ h.T @ np.linalg.inv(s)
        x = x + k_gain @ (z[k] - h @ x)
        p = (np.eye(6) - k_gain @ h) @ p
        means.append(x.copy())
        covs.append(p.copy())
    return np.array(means), np.array(covs)


def _irregular_track(n=N, seed=3):
    rng = np.random.default_rng(seed)
    times = np.cumsum(rng.uniform(0.5, 1.5, size=n) / RATE)
    x = START + times[:, None] * np.array([0.05, -0.3, 0.0])
    return times, x + 1e-3 * rng.normal(size=x.shape)


# The Kalman part alone: no gate (a 99.9 % gate drops a good frame now and then).
NO_GATE = dataclasses.replace(CFG, gate=float("inf"))


def test_kalman_part_equals_numpy_reference_float64(x64):
    times, z = _irregular_track()
    ref_mean, ref_cov = _numpy_kf(times, z, NO_GATE)
    e, state = _track(jnp.asarray(times), jnp.asarray(z), NO_GATE, return_state=True)
    assert e.position.dtype == jnp.float64
    assert int(state.rejected) == 0 and int(state.reacquisitions) == 0
    np.testing.assert_allclose(e.position, ref_mean[:, :3], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(e.velocity, ref_mean[:, 3:], rtol=1e-9, atol=1e-10)
    scale = np.sqrt(np.einsum("kii->ki", ref_cov))
    np.testing.assert_allclose(np.asarray(e.covariance) / scale[:, :, None] / scale[:, None, :],
                               ref_cov / scale[:, :, None] / scale[:, None, :], atol=1e-9)


def test_kalman_part_float32_close_to_reference():
    times, z = _irregular_track()
    ref_mean, _ = _numpy_kf(times, z, NO_GATE)
    e = _track(jnp.asarray(times, jnp.float32), jnp.asarray(z, jnp.float32), NO_GATE)
    assert e.position.dtype == jnp.float32
    np.testing.assert_allclose(e.position, ref_mean[:, :3], atol=1e-5)
    np.testing.assert_allclose(e.velocity[20:], ref_mean[20:, 3:], atol=1e-3)


# --------------------------------------------------------------------------------------------
# Bad frames.


def test_non_finite_missing_and_out_of_order_frames_are_skipped():
    n = N
    t, x = _line(n, [0.0, -0.3, 0.0])
    z = np.asarray(_noisy(jax.random.key(4), x.astype(np.float32))).copy()
    t = t.astype(np.float32).copy()
    valid = np.ones(n, bool)
    z[30] = np.nan
    z[31, 1] = np.inf
    z[50, 0] = -np.inf
    valid[60:63] = False
    t[70] = np.nan
    t[80] = t[79]  # duplicate timestamp
    t[90] = t[88]  # out of order
    bad = 9
    e, state = _track(jnp.asarray(t), jnp.asarray(z), CFG, jnp.asarray(valid),
                      return_state=True)
    assert int(state.skipped) == bad
    assert int(state.used) + int(state.skipped) + int(state.rejected) == n
    for leaf in jax.tree.leaves((e, state)):
        if jnp.issubdtype(leaf.dtype, jnp.floating):
            # -inf only in last_frame_time before the first frame.
            assert np.all(np.isfinite(np.asarray(leaf))), leaf
    status = np.asarray(e.status)
    assert status[70] == EstimatorStatus.INVALID_INPUT  # asked for the estimate at t = NaN
    assert np.all(np.delete(status, 70)[20:] == EstimatorStatus.OK)
    assert abs(float(e.velocity[-1, 1]) + 0.3) <= 0.003
    # Skipping a frame leaves the state as it was, bar the counters and status.
    s0 = est.init(CFG, z[0], t[0])
    s1 = est.update(s0, z[0] * np.nan, 0.01, CFG)
    s2 = est.update(s0, z[0] + 0.01, 0.01, CFG, valid=False)
    for s in (s1, s2):
        for a, b in zip(jax.tree.leaves(s._replace(counters=s0.counters)),
                        jax.tree.leaves(s0)):
            np.testing.assert_array_equal(a, b)
        assert int(s.skipped) == 1


def test_stale_after_too_many_misses_and_recovers():
    n = N
    t, x = _line(n, [0.0, -0.3, 0.0])
    z = np.asarray(_noisy(jax.random.key(5), x.astype(np.float32))).copy()
    misses = CFG.max_consecutive_misses
    z[40:40 + misses] = np.nan
    e = _track(jnp.asarray(t, jnp.float32), jnp.asarray(z), CFG)
    status = np.asarray(e.status)
    assert np.all(status[20:40 + misses - 1] == EstimatorStatus.OK)
    assert status[40 + misses - 1] == EstimatorStatus.STALE
    assert np.all(status[40 + misses:] == EstimatorStatus.OK)
    assert np.all(np.isfinite(np.asarray(e.position)))
    # Time-based: a query long after the last frame is STALE; a non-finite one INVALID_INPUT.
    state = est.init(CFG, z[0], 0.0)
    for k in range(1, 20):
        state = _update(state, z[k], t[k], config=CFG)
    now = float(t[19])
    assert int(_estimate(state, now + 0.01, config=CFG).status) == EstimatorStatus.OK
    late = _estimate(state, now + (misses + 1) / RATE, config=CFG)
    assert int(late.status) == EstimatorStatus.STALE
    bad = _estimate(state, np.nan, config=CFG)
    assert int(bad.status) == EstimatorStatus.INVALID_INPUT
    for leaf in jax.tree.leaves(bad):
        assert np.all(np.isfinite(np.asarray(leaf)))
    np.testing.assert_allclose(bad.position, state.mean[:3])


def test_warming_up_and_invalid_init():
    state = est.init(CFG)
    e = est.estimate(state, 0.0, CFG)
    assert int(e.status) == EstimatorStatus.WARMING_UP
    assert all(np.all(np.isfinite(np.asarray(leaf))) for leaf in jax.tree.leaves(e))
    t, x = _line(12, [0.0, -0.3, 0.0])
    for k in range(12):
        state = _update(state, x[k], t[k], config=CFG)
        expected = EstimatorStatus.OK if k + 1 >= CFG.warmup_frames else \
            EstimatorStatus.WARMING_UP
        assert int(state.status) == expected, k
    bad = est.init(CFG, [np.nan, 0.0, 0.0], 0.0)
    assert int(bad.status) == EstimatorStatus.INVALID_INPUT and int(bad.used) == 0
    assert all(np.all(np.isfinite(np.asarray(leaf))) for leaf in jax.tree.leaves(
        est.estimate(bad, 0.0, CFG)))


# --------------------------------------------------------------------------------------------
# Outliers, jumps, speed changes.


def test_single_outlier_is_rejected_and_counted():
    n = N
    t, x = _line(n, [0.0, -0.3, 0.0])
    z = np.asarray(_noisy(jax.random.key(6), x.astype(np.float32))).copy()
    z[60, 1] += 0.5
    e, state = _track(jnp.asarray(t, jnp.float32), jnp.asarray(z), CFG, return_state=True)
    assert int(state.rejected) == 1 and int(state.reacquisitions) == 0
    # Exactly as if the frame had been missing.
    valid = np.ones(n, bool)
    valid[60] = False
    e_miss = _track(jnp.asarray(t, jnp.float32), jnp.asarray(z), CFG, jnp.asarray(valid))
    np.testing.assert_allclose(e.position[61:], e_miss.position[61:], rtol=0, atol=1e-7)
    np.testing.assert_allclose(e.velocity[61:], e_miss.velocity[61:], rtol=0, atol=1e-7)
    assert abs(float(e.velocity[-1, 1]) + 0.3) <= 0.003


def test_outlier_burst_is_not_taken_for_a_jump():
    n = N
    t, x = _line(n, [0.0, -0.3, 0.0])
    z = np.asarray(_noisy(jax.random.key(7), x.astype(np.float32))).copy()
    burst = slice(60, 60 + 2 * CFG.reacquire_frames)
    z[burst] += np.asarray(0.3 * jax.random.normal(jax.random.key(8), z[burst].shape))
    e, state = _track(jnp.asarray(t, jnp.float32), jnp.asarray(z), CFG, return_state=True)
    assert int(state.reacquisitions) == 0
    assert int(state.rejected) == 2 * CFG.reacquire_frames
    assert np.abs(np.asarray(e.position)[-30:] - x[-30:]).max() <= 0.002



# --------------------------------------------------------------------------------------------
# The measurement noise, measured (jaxtoss.motion.noise).


def _numpy_noise_std(times, z, window, max_gap, group=5):
    """Reference: the median over groups of ``group`` consecutive triples of the mean squared
    normalized second divided difference, over the group mean's median under white noise."""
    e2 = []
    for k in range(2, len(times)):
        h1, h2 = times[k - 1] - times[k - 2], times[k] - times[k - 1]
        if max(h1, h2) > max_gap:
            continue
        w = 2 * np.array([1 / (h1 * (h1 + h2)), -1 / (h1 * h2), 1 / (h2 * (h1 + h2))])
        e2.append((w @ z[k - 2:k + 1] / np.linalg.norm(w)) ** 2)
    e2 = np.asarray(e2[-window:])
    means = e2[len(e2) % group:].reshape(-1, 3 * group).mean(axis=1)
    return np.sqrt(np.sort(means)[(len(means) - 1) // 2] / 0.9165)


@pytest.mark.parametrize("std", [0.005, 0.02])
def test_a_noisier_tracker_than_assumed_is_measured_and_followed(std):
    # 5 and 20 mm of noise against the assumed 1 mm: the fixed-noise filter gates out almost
    # every frame and goes STALE; the measured noise keeps the target (velocity within 3 times
    # the Cramer-Rao bound of a 1 s line fit at the true noise).
    t, x = _line(N, [0.0, -0.3, 0.0])
    z = np.asarray(_noisy(jax.random.key(11), x.astype(np.float32), std))
    tt = jnp.asarray(t, jnp.float32)
    fixed = dataclasses.replace(CFG, adapt_noise=False)
    e0, s0 = _track(tt, jnp.asarray(z), fixed, return_state=True)
    assert int(e0.status[-1]) == EstimatorStatus.STALE and int(s0.rejected) > N // 2
    e, state = _track(tt, jnp.asarray(z), CFG, return_state=True)
    assert np.all(np.asarray(e.status[int(RATE):]) == EstimatorStatus.OK)
    assert int(state.rejected) <= 0.05 * N
    measured = float(est.noise_std(state, CFG))
    ref = _numpy_noise_std(t, z.astype(float), CFG.noise_window, 3.0 / RATE)
    np.testing.assert_allclose(measured, ref, rtol=1e-5)
    assert 0.75 * std <= measured <= 1.25 * std  # 60 triples: ~9% spread
    bound = 3 * _crlb_velocity(int(RATE), std=std)
    assert np.abs(np.asarray(e.velocity[-1]) - [0.0, -0.3, 0.0]).max() <= bound


def test_measured_noise_on_irregular_frames_equals_numpy():
    times, x = _irregular_track()
    rng = np.random.default_rng(5)
    z = x + 0.004 * rng.normal(size=x.shape)  # 4 mm on top of the track's 1 mm
    drop = rng.random(len(times)) < 0.05      # and missing frames (gaps of 2-3 periods)
    valid = ~drop
    _, state = _track(jnp.asarray(times), jnp.asarray(z, jnp.float32), CFG,
                      jnp.asarray(valid), return_state=True)
    ref = _numpy_noise_std(times[valid], z[valid], CFG.noise_window, 3.0 / RATE)
    np.testing.assert_allclose(float(est.noise_std(state, CFG)), ref, rtol=1e-4)


def test_the_assumed_noise_stays_at_the_assumed_level_with_outliers_and_a_jump():
    # At the assumed 1 mm, with 2% outliers of 5 cm (each spoils the three triples that
    # contain it) and a 10 cm jump of the tray, the dead band keeps the fixed-noise filter
    # exactly (the same estimates as adapt_noise=False).
    t, x, _ = _piecewise(N, 1.5, 0.3, 0.3, jump=0.1)
    z = np.asarray(_noisy(jax.random.key(12), x.astype(np.float32))).copy()
    rng = np.random.default_rng(3)
    bad = rng.random(N) < 0.02
    z[bad] += 0.05 * rng.normal(size=(int(bad.sum()), 3)).astype(np.float32)
    tt, zz = jnp.asarray(t, jnp.float32), jnp.asarray(z)
    e, state = _track(tt, zz, CFG, return_state=True)
    e0 = _track(tt, zz, dataclasses.replace(CFG, adapt_noise=False))
    assert float(est.noise_std(state, CFG)) == pytest.approx(CFG.noise_std)
    np.testing.assert_array_equal(np.asarray(e.position), np.asarray(e0.position))
    np.testing.assert_array_equal(np.asarray(e.status), np.asarray(e0.status))


def _piecewise(n, t_switch, v0, v1, jump=0.0):
    """Tray along -y: speed v0 until t_switch, then v1 (m/s), displaced by ``jump`` (m)."""
    t = np.arange(n) / RATE
    after = t >= t_switch
    y = START[1] - np.where(after, v0 * t_switch + v1 * (t - t_switch), v0 * t)
    y = y + np.where(after, jump, 0.0)
    x = np.stack([np.full(n, START[0]), y, np.full(n, START[2])], -1)
    v = np.stack([np.zeros(n), -np.where(after, v1, v0), np.zeros(n)], -1)
    return t, x, v


def test_persistent_jump_is_followed_after_reacquire_frames():
    k_jump = 120
    t, x, v = _piecewise(N, k_jump / RATE, 0.3, 0.3, jump=0.1)
    n_re = CFG.reacquire_frames
    e, s = _seeds(9, t, x)
    pos, vel = np.asarray(e.position), np.asarray(e.velocity)
    n_reacq, n_rej = np.asarray(s.reacquisitions), np.asarray(s.rejected)
    # The N jump frames moved from rejected to used: about as many rejections as with the
    # same noise and no jump (now and then a good frame falls beyond the 99.9 % gate).
    _, s_plain = _seeds(9, *_line(N, [0.0, -0.3, 0.0]))
    assert np.all(n_reacq == 1)
    assert np.all(np.abs(n_rej - np.asarray(s_plain.rejected)) <= 1)
    assert np.all(np.asarray(s.used) + n_rej == N)
    err = np.linalg.norm(pos - x, axis=-1)
    k_follow = k_jump + n_re - 1  # the N-th frame after the jump restarts the filter
    assert np.all(err[:, k_follow - 1] >= 0.09)  # not before
    assert np.all(err[:, k_follow:] <= 0.002)
    # The belt's speed was kept through the jump.
    assert np.abs(vel[:, k_follow:] - v[k_follow:]).max() <= 0.003


@pytest.mark.parametrize("v1,within", [(0.45, 0.01), (-0.3, 0.01)])
def test_velocity_step_is_tracked(v1, within):
    # Belt speeds up 0.3 -> 0.45 m/s, or reverses, at t = 1 s. The innovations leave the gate
    # after a few frames, the frames after the change restart the filter (with a new
    # velocity), then it converges: within 0.01 m/s from 0.3 s after the change, and within
    # 1 % of the new speed from 0.5 s after.
    k_step = 120
    t, x, v = _piecewise(N, k_step / RATE, 0.3, v1)
    e, s = _seeds(10, t, x)
    vel, avg = np.asarray(e.velocity), np.asarray(e.average_speed)
    n_reacq = np.asarray(s.reacquisitions)
    assert np.all(n_reacq >= 1)
    err = np.linalg.norm(vel - v, axis=-1)
    assert err[:, k_step + int(0.3 * RATE):].max() <= within
    assert err[:, k_step + int(0.5 * RATE):].max() <= 0.01 * abs(v1)
    # The average speed of Eq. 37 has moved to the new speed once the window has passed;
    # half a window after the change it is between the two (not the current speed).
    assert np.abs(avg[:, -1] - abs(v1)).max() <= 0.01 * abs(v1)
    if v1 > 0:
        half = avg[:, k_step + int(0.25 * RATE)]
        assert np.all((half > 0.32) & (half < 0.40)), half


def test_average_speed_covers_the_last_window_seconds():
    # Frames stop for 0.4 s while the belt speeds up 0.3 -> 0.45 m/s. 0.35 s after they come
    # back, the 0.5 s window holds only speeds after the change (plus none from the gap),
    # though the buffer still has room for older ones.
    k_gap, k_back = 120, 168
    t, x, v = _piecewise(N, k_gap / RATE, 0.3, 0.45)
    z = np.asarray(_noisy(jax.random.key(14), x.astype(np.float32))).copy()
    valid = np.ones(N, bool)
    valid[k_gap:k_back] = False
    e = _track(jnp.asarray(t, jnp.float32), jnp.asarray(z), CFG, jnp.asarray(valid))
    k = k_back + int(0.35 * RATE)
    assert abs(float(e.average_speed[k]) - 0.45) <= 0.01 * 0.45
    assert abs(float(e.average_speed[k_gap - 1]) - 0.3) <= 0.01 * 0.3


def test_gate_threshold_sets_rejection():
    # The same outlier passes a disabled gate and pollutes the estimate.
    t, x = _line(N, [0.0, -0.3, 0.0])
    z = np.asarray(_noisy(jax.random.key(11), x.astype(np.float32))).copy()
    z[60, 1] += 0.5
    open_gate = dataclasses.replace(CFG, gate=float("inf"))
    e, state = _track(jnp.asarray(t, jnp.float32), jnp.asarray(z), open_gate,
                      return_state=True)
    assert int(state.rejected) == 0
    assert abs(float(e.velocity[61, 1]) + 0.3) > 0.1


# --------------------------------------------------------------------------------------------
# Prediction to the controller's clock.


def test_estimate_predicts_between_frames():
    t, x = _line(N, [0.02, -0.3, 0.0])
    z = np.asarray(_noisy(jax.random.key(12), x.astype(np.float32)))
    _, state = _track(jnp.asarray(t, jnp.float32), jnp.asarray(z), CFG, return_state=True)
    at_frame = est.estimate(state, t[-1], CFG)
    for dt in (0.005, -0.002):  # 200 Hz controller ticks between 120 Hz frames
        e = est.estimate(state, t[-1] + dt, CFG)
        np.testing.assert_allclose(e.position, at_frame.position + dt * at_frame.velocity,
                                   atol=2e-7)
        np.testing.assert_allclose(e.velocity, at_frame.velocity, rtol=1e-6)
        if dt > 0:
            assert np.all(np.diag(e.covariance) >= np.diag(at_frame.covariance))
        np.testing.assert_allclose(e.covariance, np.asarray(e.covariance).T, rtol=1e-6)


# --------------------------------------------------------------------------------------------
# Transformations and dtypes.


def _mixed_frames(n=N, key=13):
    """A NaN frame, an outlier, a jump: every branch of update within 17 frames."""
    t, x = _line(n, [0.0, -0.3, 0.0])
    z = np.asarray(_noisy(jax.random.key(key), x.astype(np.float32))).copy()
    z[2] = np.nan
    z[5, 2] += 0.5
    z[8:] += np.array([0.0, 0.1, 0.0], np.float32)  # a jump, re-acquired at frame 15
    return t.astype(np.float32), z


# float32 runs of the same frames through differently fused programs: the first frames'
# velocities are position differences over 1/120 s, so rounding of ~2 m positions (1e-7 m)
# shows at 1e-5 m/s.
F32 = dict(rtol=1e-5, atol=1e-5)


def test_jit_equals_eager():
    # The public functions jit themselves (static config); disable_jit runs them op by op.
    t, z = _mixed_frames()
    t, z = t[:17], z[:17]
    upd = jax.jit(est.update, static_argnames="config")
    with jax.disable_jit():
        eager = est.init(CFG, z[0], t[0])
        for k in range(1, len(t)):
            eager = est.update(eager, z[k], t[k], CFG)
        e_eager = est.estimate(eager, t[-1] + 0.003, CFG)
    assert isinstance(eager.mean, jax.Array)
    jitted = est.init(CFG, z[0], t[0])
    for k in range(1, len(t)):
        jitted = upd(jitted, z[k], t[k], config=CFG)
    assert int(eager.reacquisitions) == 1 and int(eager.rejected) == 1
    for a, b in zip(jax.tree.leaves(eager), jax.tree.leaves(jitted)):
        np.testing.assert_allclose(a, b, **F32)
    e_jit = jax.jit(est.estimate, static_argnames="config")(jitted, t[-1] + 0.003, config=CFG)
    for a, b in zip(e_eager, e_jit):
        np.testing.assert_allclose(a, b, **F32)
    # filter_track (scan) equals the loop of updates.
    t_full, z_full = _mixed_frames()
    _, s_scan = _track(jnp.asarray(t_full[:17]), jnp.asarray(z_full[:17]), CFG,
                       return_state=True)
    for a, b in zip(jax.tree.leaves(s_scan), jax.tree.leaves(eager)):
        np.testing.assert_allclose(a, b, **F32)


def test_vmap_over_tracks_equals_loop():
    tracks = [_mixed_frames(key=k) for k in range(4)]
    t = np.stack([a for a, _ in tracks])
    z = np.stack([b for _, b in tracks])
    batched = jax.jit(jax.vmap(lambda a, b: est.filter_track(a, b, CFG)))(t, z)
    for i in range(4):
        single = _track(jnp.asarray(t[i]), jnp.asarray(z[i]), CFG)
        for a, b in zip(batched, single):
            np.testing.assert_allclose(a[i], b, **F32)
    # update and estimate themselves vmap over states.
    @jax.jit
    def two_frames(p0, p1):
        states = jax.vmap(lambda p: est.init(CFG, p, 0.0))(p0)
        states = jax.vmap(lambda s, p: est.update(s, p, 1 / RATE, CFG))(states, p1)
        return jax.vmap(lambda s: est.estimate(s, 0.01, CFG))(states)

    es = two_frames(jnp.asarray(z[:, 0]), jnp.asarray(z[:, 1]))
    assert es.position.shape == (4, 3) and es.covariance.shape == (4, 6, 6)


def test_float64():
    t, z = _mixed_frames()
    e32, s32 = _track(jnp.asarray(t, jnp.float32), jnp.asarray(z, jnp.float32), CFG,
                      return_state=True)
    assert e32.position.dtype == jnp.float32
    with jax.enable_x64(True):
        e64, s64 = _track(jnp.asarray(t, jnp.float64), jnp.asarray(z, jnp.float64), CFG,
                          return_state=True)
        for leaf in jax.tree.leaves((e64, s64)):
            assert leaf.dtype in (jnp.float64, jnp.int32, jnp.bool_), leaf.dtype
        assert est.init(CFG, z[0], 0.0, dtype=jnp.float64).mean.dtype == jnp.float64
        assert est.init(CFG, np.asarray(z[0], np.float64)).covariance.dtype == jnp.float64
    np.testing.assert_array_equal(s64.counters, s32.counters)
    assert int(s64.reacquisitions) == 1
    # float32 against float64: positions to 1e-5 m, velocities (differences of ~2 m
    # positions over 1/120 s in the first frames) to 2e-3 m/s, and 1e-4 m/s once converged.
    np.testing.assert_allclose(e64.position, e32.position, atol=1e-5)
    np.testing.assert_allclose(e64.velocity, e32.velocity, atol=2e-3)
    np.testing.assert_allclose(e64.velocity[60:], e32.velocity[60:], atol=1e-4)


# --------------------------------------------------------------------------------------------
# Interface.


def test_statuses_registered():
    assert EstimatorStatus.OK == 0
    for member in EstimatorStatus:
        if member != EstimatorStatus.OK:
            assert 401 <= member <= 499
            assert st.status_name(member) == member.name
            assert st.status_message(member)


def test_config_and_shapes_validated():
    hash(CFG)
    with pytest.raises(ValueError, match="noise_std"):
        EstimatorConfig(noise_std=0.0)
    with pytest.raises(ValueError, match="noise_ratio"):
        EstimatorConfig(noise_ratio=0.5)
    with pytest.raises(ValueError, match="noise_window"):
        EstimatorConfig(noise_window=2)
    with pytest.raises(ValueError, match="noise_window"):
        EstimatorConfig(noise_window=62)
    with pytest.raises(ValueError, match="adapt_noise"):
        EstimatorConfig(adapt_noise="yes")
    with pytest.raises(ValueError, match="sg_window"):
        EstimatorConfig(sg_window=3, sg_order=3)
    with pytest.raises(ValueError, match="reacquire_frames"):
        EstimatorConfig(reacquire_frames=2)
    state = est.init(CFG)
    with pytest.raises(ValueError, match="measurement"):
        est.update(state, np.zeros(2), 0.0, CFG)
    with pytest.raises(ValueError, match="measurement"):
        est.update(state, np.zeros((2, 3)), 0.0, CFG)
    with pytest.raises(ValueError, match="time"):
        est.estimate(state, np.zeros(2), CFG)
    with pytest.raises(ValueError, match="config"):
        est.update(state, np.zeros(3), 0.0, {"rate": 120})
    with pytest.raises(ValueError, match="times, measurements"):
        est.filter_track(np.zeros(5), np.zeros((4, 3)), CFG)
