"""Interception (Sec. 5 end, Sec. 6.2, Eq. 32-37) against closed forms and scipy."""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from jaxtoss.learning.mixture import GMM
from jaxtoss.planning import interception as I
from jaxtoss.planning.interception import InterceptStatus as S
from jaxtoss.planning.workspace import TossableWorkspace


class Blob(NamedTuple):
    """Stand-in tossable workspace: one isotropic Gaussian bump, ``peak exp(-r^2 / 2 s^2)``."""

    center: jax.Array
    sigma: float
    peak: float = 1.0
    threshold: float = 0.15

    def likelihood(self, x):
        r2 = jnp.sum((jnp.asarray(x) - self.center) ** 2, axis=-1)
        return self.peak * jnp.exp(-0.5 * r2 / self.sigma**2)

    def is_tossable(self, x):
        return self.likelihood(x) >= self.threshold


def blob(center, sigma=0.3):
    return Blob(jnp.asarray(center, jnp.result_type(float)), sigma)


TRAY = np.array([0.75, 2.0, 0.25])  # the paper's trials: tray at (0.75, 2, 0.25), -y at 0.3 m/s
BELT = np.array([0.0, -0.3, 0.0])


def closed_form_time(center, p, v):
    """Time of the point of the line p + t v closest to center."""
    return float(np.dot(np.asarray(center) - p, v) / np.dot(v, v))


def test_predict_target_and_average_speed():
    times = np.array([0.0, 0.5, 2.0])
    pred = I.predict_target(TRAY, BELT, times)
    np.testing.assert_allclose(pred, TRAY + times[:, None] * BELT, rtol=1e-6)
    batch = I.predict_target(np.stack([TRAY, -TRAY]), np.stack([BELT, 2 * BELT]), times)
    assert batch.shape == (2, 3, 3)
    np.testing.assert_allclose(batch[1, 2], -TRAY + 4 * BELT, rtol=1e-6)
    window = np.array([[0.0, -0.25, 0.0], [0.0, -0.35, 0.01], [0.02, -0.3, 0.0]])
    speeds = np.linalg.norm(window, axis=-1)
    np.testing.assert_allclose(I.average_speed(window), speeds.mean(), rtol=1e-6)
    w = np.array([1.0, 2.0, 5.0])
    np.testing.assert_allclose(I.average_speed(window, w), (w * speeds).sum() / w.sum(),
                               rtol=1e-6)


def test_predict_and_average_speed_broadcast_like_loops():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(4, 1, 3))
    v = rng.normal(size=(5, 3))
    times = np.linspace(0.0, 2.0, 7)
    out = np.asarray(I.predict_target(p, v, times))
    assert out.shape == (4, 5, 7, 3)
    for i in range(4):
        for j in range(5):
            np.testing.assert_allclose(out[i, j], p[i, 0] + times[:, None] * v[j], rtol=1e-5,
                                       atol=1e-6)
    windows = rng.normal(size=(2, 3, 6, 3))
    w = rng.uniform(0.5, 2.0, size=(3, 6))  # broadcast against the (2,) batch in front
    got = np.asarray(I.average_speed(windows, w))
    assert got.shape == (2, 3)
    for i in range(2):
        for j in range(3):
            speeds = np.linalg.norm(windows[i, j], axis=-1)
            np.testing.assert_allclose(got[i, j], (w[j] * speeds).sum() / w[j].sum(), rtol=1e-5)
    jitted = jax.jit(lambda a: I.average_speed(a))(jnp.asarray(windows))
    np.testing.assert_allclose(jitted, np.asarray(I.average_speed(windows)), rtol=1e-6)
    with pytest.raises(ValueError, match="times"):
        I.predict_target(TRAY, BELT, 1.0)
    with pytest.raises(ValueError, match="velocities"):
        I.average_speed(np.zeros(3))


@pytest.mark.parametrize("n_samples", [11, 64, 201])
def test_intercept_is_the_peak_on_the_path_for_any_grid(n_samples):
    center = np.array([0.75, 0.1234, 0.25])  # on the path, off every sampling grid
    out = I.select_intercept(blob(center), TRAY, BELT, n_samples=n_samples)
    t_star = closed_form_time(center, TRAY, BELT)
    assert int(out.status) == S.OK and bool(out.tossable)
    np.testing.assert_allclose(out.time, t_star, atol=2e-6)
    np.testing.assert_allclose(out.position, center, atol=1e-6)
    np.testing.assert_allclose(out.likelihood, 1.0, atol=1e-6)
    np.testing.assert_allclose(out.direction, [0.0, -1.0, 0.0], atol=1e-7)
    np.testing.assert_allclose(out.distance, 0.3 * float(out.time), rtol=1e-6)
    # Golden section alone stalls at ~sqrt(eps) (likelihood comparisons near the maximum).
    gold = I.select_intercept(blob(center), TRAY, BELT, n_samples=n_samples,
                              newton_iterations=0)
    assert abs(float(gold.time) - t_star) < 2e-3
    # Without refinement the answer is the best grid sample, measurably off the peak.
    raw = I.select_intercept(blob(center), TRAY, BELT, n_samples=n_samples, refine_iterations=0,
                             newton_iterations=0)
    grid = np.linspace(0.0, I.DEFAULT_HORIZON, n_samples)
    np.testing.assert_allclose(raw.time, grid[np.argmin(np.abs(grid - t_star))], atol=1e-5)


def test_intercept_float64_off_path_peak(x64):
    # Peak 0.2 m beside the path: the best point is the projection, the value the closed form.
    center = np.array([0.95, -0.31, 0.25])
    sigma = 0.3
    out = I.select_intercept(blob(center, sigma), TRAY, BELT, n_samples=37)
    assert out.position.dtype == jnp.float64
    t_star = closed_form_time(center, TRAY, BELT)
    np.testing.assert_allclose(out.time, t_star, atol=1e-12)
    np.testing.assert_allclose(out.position, [0.75, -0.31, 0.25], atol=1e-12)
    np.testing.assert_allclose(out.likelihood, np.exp(-0.5 * 0.2**2 / sigma**2), rtol=1e-12)
    assert int(out.status) == S.OK


def test_time_window_bounds_the_intercept():
    center = np.array([0.75, 0.5, 0.25])  # reached at t = 5 s
    early = I.select_intercept(blob(center), TRAY, BELT, horizon=3.0)
    np.testing.assert_allclose(early.time, 3.0, atol=1e-4)  # best point is the window's end
    late = I.select_intercept(blob(center), TRAY, BELT, min_time=6.0)
    np.testing.assert_allclose(late.time, 6.0, atol=1e-4)
    assert bool(early.tossable) == bool(blob(center).is_tossable(early.position))


def test_target_set_of_points_scores_the_mean():
    center = np.array([0.75, 0.0, 0.25])
    corners = np.array([[0.2, 0.15, 0.0], [-0.2, 0.15, 0.0], [0.2, -0.15, 0.0],
                        [-0.2, -0.15, 0.0]])  # the 0.40 x 0.30 m tray
    out = I.select_intercept(blob(center, 0.2), TRAY, BELT, offsets=corners)
    np.testing.assert_allclose(out.position, center, atol=1e-3)  # symmetric: the centre
    np.testing.assert_allclose(out.likelihood, np.exp(-0.5 * 0.25**2 / 0.2**2), rtol=1e-4)
    assert bool(out.tossable)


def test_statuses_standing_receding_never_entering_invalid():
    ws = blob([0.75, 0.0, 0.25], sigma=0.2)
    stand = I.select_intercept(ws, np.array([0.75, 0.1, 0.25]), np.zeros(3))
    assert int(stand.status) == S.TARGET_STATIONARY and bool(stand.tossable)
    np.testing.assert_allclose(stand.position, [0.75, 0.1, 0.25], atol=1e-7)
    assert float(stand.time) == 0.0 and float(stand.distance) == 0.0
    np.testing.assert_array_equal(stand.direction, np.zeros(3))
    far_stand = I.select_intercept(ws, np.array([3.0, 0.0, 0.25]), np.zeros(3))
    assert int(far_stand.status) == S.TARGET_STATIONARY and not bool(far_stand.tossable)

    # Past the region and moving on (+y, away from the robot): nothing ahead.
    away = I.select_intercept(ws, np.array([0.75, 0.8, 0.25]), -BELT)
    assert int(away.status) == S.MOVING_AWAY and not bool(away.tossable)
    np.testing.assert_allclose(away.time, 0.0, atol=1e-6)  # the best is where it is now
    # Inside the region now but receding, and only intercepts after 3 s are possible: it leaves.
    leaving = I.select_intercept(ws, np.array([0.75, 0.05, 0.25]), -BELT, min_time=3.0)
    assert int(leaving.status) == S.MOVING_AWAY
    # The same target may still be intercepted if it can be reached at once: OK.
    assert int(I.select_intercept(ws, np.array([0.75, 0.05, 0.25]), -BELT).status) == S.OK

    # Approaching on a line 0.75 m beside the region: never enters.
    beside = I.select_intercept(ws, np.array([1.5, 2.0, 0.25]), BELT)
    assert int(beside.status) == S.NO_TOSSABLE_POINT and not bool(beside.tossable)
    np.testing.assert_allclose(beside.likelihood, np.exp(-0.5 * 0.75**2 / 0.2**2), rtol=1e-3)

    for p, v, kw in [(np.array([np.nan, 2.0, 0.25]), BELT, {}),
                     (TRAY, np.array([0.0, np.inf, 0.0]), {}),
                     (TRAY, BELT, {"horizon": 0.0}),
                     (TRAY, BELT, {"min_time": -1.0})]:
        bad = I.select_intercept(ws, p, v, **kw)
        assert int(bad.status) == S.INVALID_INPUT and not bool(bad.tossable)
        for leaf in jax.tree.leaves(bad):
            assert np.all(np.isfinite(np.asarray(leaf, float)))


def test_shape_errors_raise_eagerly():
    ws = blob([0.75, 0.0, 0.25])
    with pytest.raises(ValueError, match="target_position"):
        I.select_intercept(ws, np.zeros(2), BELT)
    with pytest.raises(ValueError, match="target_velocity"):
        I.select_intercept(ws, TRAY, np.zeros((2, 3)))
    with pytest.raises(ValueError, match="n_samples"):
        I.select_intercept(ws, TRAY, BELT, n_samples=2)
    with pytest.raises(ValueError, match="offsets"):
        I.select_intercept(ws, TRAY, BELT, offsets=np.zeros(3))
    with pytest.raises(ValueError, match="release_position"):
        I.linear_ds_motion(np.zeros(3), np.zeros(4))


def test_jit_matches_eager_and_does_not_recompile():
    ws = blob([0.75, 0.2, 0.25])
    dtype = jnp.result_type(float)  # float64 under --x64
    tray, belt = jnp.asarray(TRAY, dtype), jnp.asarray(BELT, dtype)
    eager = I.select_intercept(ws, tray, belt)
    out = jax.jit(lambda w, p, v: I.select_intercept(w, p, v))(ws, tray, belt)
    for a, b in zip(eager, out):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    vmapped = jax.vmap(lambda p: I.select_intercept(ws, p, belt))(
        jnp.asarray(np.stack([TRAY, [0.75, 1.0, 0.25], [3.0, 2.0, 0.25]]), dtype))
    np.testing.assert_array_equal(vmapped.status, [S.OK, S.OK, S.NO_TOSSABLE_POINT])
    np.testing.assert_allclose(vmapped.position[1], eager.position, atol=1e-5)
    size = I._intercept_jit._cache_size()
    I.select_intercept(ws, TRAY + 0.01, BELT * 1.1)
    assert I._intercept_jit._cache_size() == size


def hand_intercept(position, distance, direction=(0.0, -1.0, 0.0), status=S.OK):
    return I.Intercept(position=jnp.asarray(position, jnp.float32),
                       time=jnp.float32(distance / 0.3), likelihood=jnp.float32(1.0),
                       tossable=jnp.bool_(True), status=jnp.int32(status),
                       direction=jnp.asarray(direction, jnp.float32),
                       distance=jnp.float32(distance))


def test_state_to_go_hand_computed():
    # x_I = (0.75, 0.1, 0.25), target 1.9 m before it at 0.3 m/s; robot 0.6 m at 0.3 m/s
    # (2 s), flight 0.5 s: L_t = 0.3 (2 + 0.5) = 0.75 m (Eq. 37), x^t(t_0) = x_I + 0.75 y
    # (Eq. 36), t_0 = (1.9 - 0.75) / 0.3 s from now.
    out = I.select_intercept(blob([0.75, 0.1, 0.25]), TRAY, BELT)
    np.testing.assert_allclose(out.distance, 1.9, atol=1e-3)
    stg = I.state_to_go(hand_intercept([0.75, 0.1, 0.25], 1.9), 0.5, robot_path_length=0.6,
                        robot_average_speed=0.3, target_average_speed=0.3)
    assert int(stg.status) == S.OK
    np.testing.assert_allclose(stg.robot_duration, 2.0, rtol=1e-6)
    np.testing.assert_allclose(stg.interception_duration, 2.5, rtol=1e-6)
    np.testing.assert_allclose(stg.distance, 0.75, rtol=1e-6)
    np.testing.assert_allclose(stg.position, [0.75, 0.85, 0.25], rtol=1e-6)
    np.testing.assert_allclose(stg.start_time, 1.15 / 0.3, rtol=1e-6)
    np.testing.assert_allclose(stg.start_time + stg.interception_duration, 1.9 / 0.3, rtol=1e-6)
    # A slower average speed than the one predicted with: Eq. 37 with v_t = 0.25.
    slow = I.state_to_go(hand_intercept([0.75, 0.1, 0.25], 1.9), 0.5, robot_path_length=0.6,
                         robot_average_speed=0.3, target_average_speed=0.25)
    np.testing.assert_allclose(slow.distance, 0.625, rtol=1e-6)
    np.testing.assert_allclose(slow.position, [0.75, 0.725, 0.25], rtol=1e-6)
    np.testing.assert_allclose(slow.start_time, (1.9 - 0.625) / 0.25, rtol=1e-6)
    # The same plan from the selected intercept.
    real = I.state_to_go(out, 0.5, robot_path_length=0.6, robot_average_speed=0.3,
                         target_average_speed=0.3)
    np.testing.assert_allclose(real.position, [0.75, 0.85, 0.25], atol=1e-3)


def test_state_to_go_statuses():
    kw = {"robot_path_length": 0.6, "robot_average_speed": 0.3, "target_average_speed": 0.3}
    late = I.state_to_go(hand_intercept([0.75, 0.1, 0.25], 0.5), 0.5, **kw)
    assert int(late.status) == S.TOO_LATE and float(late.start_time) < 0
    stand = I.state_to_go(hand_intercept([0.75, 0.1, 0.25], 0.0, (0, 0, 0),
                                         S.TARGET_STATIONARY), 0.5, **kw)
    assert int(stand.status) == S.TARGET_STATIONARY and float(stand.start_time) == 0.0
    np.testing.assert_allclose(stand.position, [0.75, 0.1, 0.25])
    none = I.state_to_go(hand_intercept([0.75, 0.1, 0.25], 1.9, status=S.NO_TOSSABLE_POINT),
                         0.5, **kw)
    assert int(none.status) == S.NO_TOSSABLE_POINT
    for bad in [dict(kw, robot_average_speed=0.0), dict(kw, target_average_speed=np.nan),
                dict(kw, robot_path_length=-1.0)]:
        out = I.state_to_go(hand_intercept([0.75, 0.1, 0.25], 1.9), 0.5, **bad)
        assert int(out.status) == S.INVALID_INPUT
        assert all(np.all(np.isfinite(np.asarray(leaf, float))) for leaf in jax.tree.leaves(out))
    nan_flight = I.state_to_go(hand_intercept([0.75, 0.1, 0.25], 1.9), np.nan, **kw)
    assert int(nan_flight.status) == S.INVALID_INPUT


def saturated_duration(d0, gain, vmax, tol):
    """Analytic arrival time of the saturated linear DS (constant speed, then exponential)."""
    d_switch = vmax / gain
    if d0 <= d_switch:
        return np.log(d0 / tol) / gain
    return (d0 - d_switch) / vmax + np.log(d_switch / tol) / gain


def scipy_motion(x0, xr, gain, vmax, tol):
    """Reference: solve_ivp (DOP853) on (x, s) with ds/dt = |xdot|, stopped at |x - xr| = tol."""
    def rhs(_, y):
        xdot = -gain * (y[:3] - xr)
        n = np.linalg.norm(xdot)
        xdot = xdot * min(1.0, vmax / n) if n > 0 else xdot
        return np.concatenate([xdot, [np.linalg.norm(xdot)]])

    def arrive(_, y):
        return np.linalg.norm(y[:3] - xr) - tol

    arrive.terminal = True
    sol = solve_ivp(rhs, (0.0, 30.0), np.concatenate([x0, [0.0]]), method="DOP853",
                    rtol=1e-11, atol=1e-12, events=arrive)
    return sol.y_events[0][0][3], sol.t_events[0][0]


def test_linear_ds_path_length_closed_form_and_scipy(x64):
    x0, xr = np.array([0.35, 0.0, 0.80]), np.array([0.68, 0.0, 0.37])  # standby -> release
    d0, gain, tol = np.linalg.norm(x0 - xr), 1.5, 0.01
    free = I.linear_ds_motion(x0, xr, gain=gain, max_speed=None, tol=tol)
    assert bool(free.reached)
    np.testing.assert_allclose(free.path_length, d0 - tol, rtol=1e-10)  # straight path
    np.testing.assert_allclose(free.duration, np.log(d0 / tol) / gain, atol=1e-5)
    np.testing.assert_allclose(free.average_speed, free.path_length / free.duration, rtol=1e-12)
    # Saturated (the authors' 1.15 m/s) from further away: the speed is capped for a while.
    x_far = np.array([0.0, 0.5, 1.2])
    vmax = 0.4
    sat = I.linear_ds_motion(x_far, xr, gain=gain, max_speed=vmax, tol=tol)
    d_far = np.linalg.norm(x_far - xr)
    assert d_far > vmax / gain  # the cap is active
    np.testing.assert_allclose(sat.path_length, d_far - tol, rtol=1e-10)
    np.testing.assert_allclose(sat.duration, saturated_duration(d_far, gain, vmax, tol),
                               atol=1e-4)
    length, time = scipy_motion(x_far, xr, gain, vmax, tol)
    np.testing.assert_allclose(sat.path_length, length, rtol=1e-8)
    np.testing.assert_allclose(sat.duration, time, atol=1e-4)
    length, time = scipy_motion(x0, xr, gain, np.inf, tol)
    np.testing.assert_allclose(free.duration, time, atol=1e-5)


def test_linear_ds_edge_cases():
    xr = np.array([0.68, 0.0, 0.37])
    here = I.linear_ds_motion(xr, xr)
    assert bool(here.reached) and float(here.path_length) == 0.0
    assert float(here.duration) == 0.0 and float(here.average_speed) == 0.0
    short = I.linear_ds_motion(np.zeros(3), xr, max_time=0.5)
    full = I.linear_ds_motion(np.zeros(3), xr)
    assert not bool(short.reached) and bool(full.reached)
    assert float(full.duration) > 0.5  # the whole motion, flagged as too long
    np.testing.assert_allclose(short.duration, full.duration, rtol=1e-6)
    for bad in [{"start_position": np.array([np.nan, 0, 0])}, {"gain": 0.0},
                {"tol": -1.0}]:
        kw = {"start_position": np.zeros(3), "release_position": xr} | bad
        out = I.linear_ds_motion(**kw)
        assert not bool(out.reached) and float(out.path_length) == 0.0
        assert float(out.average_speed) == 0.0
        assert float(out.duration) == np.inf  # never arrives: "not reached" is inf
    jitted = jax.jit(lambda a, b: I.linear_ds_motion(a, b))(jnp.zeros(3), jnp.asarray(xr))
    eager = I.linear_ds_motion(np.zeros(3), xr)
    for a, b in zip(eager, jitted):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_on_a_tossable_workspace_built_from_a_gmm():
    # Two anisotropic components, the stronger one off the belt line: the best point of the
    # path is not a component mean, and only a brute force knows it.
    rot = np.array([[np.cos(0.6), -np.sin(0.6), 0.0], [np.sin(0.6), np.cos(0.6), 0.0],
                    [0.0, 0.0, 1.0]])
    cov = np.stack([rot @ np.diag([0.08, 0.02, 0.03]) @ rot.T, np.diag([0.05, 0.1, 0.04])])
    gmm = GMM(np.array([0.7, 0.3], np.float32),
              np.array([[0.9, 0.2, 0.4], [0.6, -0.5, 0.2]], np.float32), cov.astype(np.float32))
    ws = TossableWorkspace.from_gmm(gmm, threshold=1.0, eta=0.0224)
    out = I.select_intercept(ws, TRAY, BELT, n_samples=51)
    times = np.linspace(0.0, I.DEFAULT_HORIZON, 20001)
    dense = np.asarray(ws.likelihood(TRAY + times[:, None] * BELT))
    assert int(out.status) == S.OK and bool(out.tossable) == bool(ws.is_tossable(out.position))
    assert float(out.likelihood) >= dense.max() * (1 - 1e-6)
    assert abs(float(out.time) - times[np.argmax(dense)]) <= times[1]
    jitted = jax.jit(lambda w, p: I.select_intercept(w, p, jnp.asarray(BELT, jnp.float32)))(
        ws, jnp.asarray(TRAY, jnp.float32))
    np.testing.assert_allclose(jitted.position, out.position, atol=1e-6)
    # A batch of targets through vmap, the workspace closed over and passed as an argument.
    starts = jnp.asarray(np.stack([TRAY, TRAY + [0.1, 0.5, 0.0]]), jnp.float32)
    belt = jnp.asarray(BELT, jnp.float32)
    closed = jax.vmap(lambda p: I.select_intercept(ws, p, belt, n_samples=51))(starts)
    passed = jax.jit(jax.vmap(lambda w, p: I.select_intercept(w, p, belt, n_samples=51),
                              in_axes=(None, 0)))(ws, starts)
    np.testing.assert_allclose(closed.position[0], out.position, atol=1e-5)
    np.testing.assert_allclose(passed.time, closed.time, atol=1e-5)


def test_configs_hold_the_defaults_and_refuse_bad_values():
    import inspect

    icfg, mcfg = I.InterceptConfig(), I.MotionEstimateConfig()
    params = inspect.signature(I.select_intercept).parameters
    for name in ("horizon", "min_time", "n_samples", "refine_iterations", "newton_iterations",
                 "stationary_speed"):
        assert params[name].default == getattr(icfg, name), name
    params = inspect.signature(I.linear_ds_motion).parameters
    for name in ("gain", "max_speed", "tol", "max_time"):
        assert params[name].default == getattr(mcfg, name), name
    hash(icfg), hash(mcfg)  # static under jit
    for bad in ({"n_samples": 2}, {"min_time": 5.0, "horizon": 4.0}, {"robot_origin": (0, 0)}):
        with pytest.raises(ValueError):
            I.InterceptConfig(**bad)
    with pytest.raises(ValueError, match="tol"):
        I.MotionEstimateConfig(tol=0.0)
    # The kernel takes max_speed=None (no saturation) as the config allows.
    free = I.ds_motion_kernel(jnp.zeros(3), jnp.ones(3), 1.5, None, 0.01, 10.0)
    np.testing.assert_allclose(free.path_length, np.sqrt(3) - 0.01, rtol=1e-6)


def test_default_tray_on_the_shipped_workspace():
    from jaxtoss.planning.workspace import TossableWorkspace

    ws = TossableWorkspace.default()
    out = I.select_intercept(ws, TRAY, BELT)
    assert int(out.status) == S.OK and bool(out.tossable)
    # on the belt
    np.testing.assert_allclose(np.asarray(out.position)[[0, 2]], TRAY[[0, 2]], atol=1e-6)
    assert bool(ws.is_tossable(out.position))
    # Independent brute force: no point of a 20x finer grid of the path scores higher.
    times = np.linspace(0.0, I.DEFAULT_HORIZON, 4001)
    dense = np.asarray(ws.likelihood(TRAY + times[:, None] * BELT))
    assert float(out.likelihood) >= dense.max() * (1 - 1e-5)
    assert abs(float(out.time) - times[np.argmax(dense)]) <= times[1]
