"""Minimum-speed shooting against closed forms, a scipy angle scan and the exact flight model."""

import math

import jax
import numpy as np
import pytest

import scipy_reference as ref
from jaxtoss.flight import projectile as P
from jaxtoss.flight import shooting as S


def domain_points(n, seed=0):
    """Relative landing points in the paper's domain: reach 0.05-2.5 m, cone 5 pi/12 about +x."""
    rng = np.random.default_rng(seed)
    reach = rng.uniform(0.05, 2.5, n)
    a = np.arccos(rng.uniform(np.cos(5 * np.pi / 12), 1.0, n))
    b = rng.uniform(0, 2 * np.pi, n)
    d = np.stack([np.cos(a), np.sin(a) * np.cos(b), np.sin(a) * np.sin(b)], -1)
    return reach[:, None] * d, rng.uniform(0.0, 0.3, n)


def test_ballistic_closed_form_lands_on_target(x64):
    x, _ = domain_points(50, seed=1)
    out = S.ballistic_min_speed(x)
    r, z = np.hypot(x[:, 0], x[:, 1]), x[:, 2]
    np.testing.assert_allclose(out.speed**2, P.GRAVITY * (z + np.hypot(r, z)), rtol=1e-12)
    land = P.landing(np.zeros(3), out.velocity, 0.0, z)
    np.testing.assert_allclose(land.position, x, atol=1e-9)
    np.testing.assert_allclose(land.time, out.flight_time, atol=1e-9)


def test_drag_free_newton_equals_ballistic(x64):
    x, _ = domain_points(16, seed=2)
    np.testing.assert_allclose(S.min_speed_release(x, 0.0).speed, S.ballistic_min_speed(x).speed,
                               rtol=1e-9)


@pytest.mark.parametrize("point, eta", [((1.2, 0.3, 0.2), 0.05), ((2.3, -0.5, -0.6), 0.3),
                                        ((0.3, 0.1, 0.9), 0.2)])
def test_minimal_against_exhaustive_angle_scan(x64, point, eta):
    speed, theta = ref.min_speed_release(point, eta)
    out = S.min_speed_release(np.array(point), eta)
    assert bool(out.converged)
    assert abs(float(out.speed) / speed - 1) < 1e-6  # issue target: 1e-4 relative
    assert abs(float(out.angle) - theta) < 1e-4
    # ...and strictly better than the drag-free angle at its own least speed.
    assert speed < ref.speed_for_angle(float(S.ballistic_min_speed(np.array(point)).angle),
                                       math.hypot(*point[:2]), point[2], eta)


def test_domain_sample_lands_within_tolerance_float32():
    x, eta = domain_points(256, seed=3)
    out = jax.jit(S.min_speed_release)(x.astype(np.float32), eta.astype(np.float32))
    assert out.speed.dtype == np.float32
    assert bool(out.converged.all())
    # Checked with the 3-D free-flight model, independent of the planar solve.
    land = P.landing(np.zeros(3, np.float32), out.velocity, eta.astype(np.float32),
                     x[:, 2].astype(np.float32))
    err = np.linalg.norm(np.asarray(land.position, float) - x, axis=-1)
    assert np.max(err) < 1e-3 and np.median(err) < 1e-4
    np.testing.assert_allclose(land.time, out.flight_time, rtol=1e-4, atol=1e-5)


def test_float32_agrees_with_float64():
    x, eta = domain_points(64, seed=4)
    f32 = S.min_speed_release(x.astype(np.float32), eta.astype(np.float32))
    with jax.enable_x64(True):
        f64 = S.min_speed_release(x, eta)
    np.testing.assert_allclose(f32.speed, f64.speed, rtol=2e-5)


def test_two_stage_baseline_is_feasible_but_not_below_minimum(x64):
    x, eta = domain_points(32, seed=5)
    exact = S.min_speed_release(x, eta)
    base = S.two_stage_release(x, eta)
    ok = np.asarray(base.converged)
    assert ok.mean() > 0.8
    assert np.all(np.asarray(base.landing_error)[ok] < 1e-4)
    assert np.all(np.asarray(base.speed)[ok] >= np.asarray(exact.speed)[ok] * (1 - 1e-9))


def test_jit_and_vmap_agree_with_eager():
    x, eta = domain_points(8, seed=6)
    x, eta = x.astype(np.float32), eta.astype(np.float32)
    eager = S.min_speed_release(x, eta)
    mapped = jax.vmap(S.min_speed_release)(x, eta)
    np.testing.assert_allclose(eager.velocity, mapped.velocity, rtol=1e-5, atol=1e-6)
    # Broadcasting one point over several eta, batch shape (2, 4).
    grid = S.min_speed_release(x[0], eta.reshape(2, 4))
    assert grid.velocity.shape == (2, 4, 3)
    np.testing.assert_allclose(grid.velocity.reshape(8, 3)[0], eager.velocity[0] * 0 +
                               S.min_speed_release(x[0], eta[0]).velocity, rtol=1e-5)


def test_bad_inputs_get_status_not_nan():
    x = np.array([[1.0, 0, 0.2], [np.nan, 0, 0], [0.0, 0.0, 1.0], [2.4, 0.0, 0.6], [1.0, 0, 0]],
                 np.float32)
    eta = np.array([0.1, 0.1, 0.1, 0.3, -0.1], np.float32)
    out = jax.jit(lambda x, e: S.min_speed_release(x, e, max_speed=6.0))(x, eta)
    # ok; NaN input; straight above; needs more than 6 m/s; negative eta.
    np.testing.assert_array_equal(out.converged, [True, False, False, False, False])
    assert np.all(np.isnan(out.velocity[1:])) and np.all(np.isfinite(out.velocity[0]))
    # Eager: the same inputs raise, naming the argument; unreachable is a status, not an error.
    with pytest.raises(ValueError, match="relative_landing"):
        S.min_speed_release(np.zeros((3, 2)), 0.1)
    with pytest.raises(ValueError, match="relative_landing: 1 non-finite"):
        S.min_speed_release(x[1], 0.1)
    with pytest.raises(ValueError, match="eta"):
        S.min_speed_release(x[0], -0.1)
    assert not bool(S.min_speed_release(x[3], 0.3, max_speed=6.0).converged)
