"""Free flight (Eq. 6-8) against scipy, closed forms and finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy_reference as ref

from jaxtoss.flight import projectile as P


def random_releases(n, seed=0, max_speed=8.0):
    rng = np.random.default_rng(seed)
    x0 = np.stack([rng.uniform(-0.5, 0.5, n), rng.uniform(-0.5, 0.5, n), rng.uniform(0, 1, n)], -1)
    speed = rng.uniform(0.5, max_speed, n)
    th, ph = rng.uniform(-0.3, 1.4, n), rng.uniform(-1, 1, n)
    v0 = np.stack([speed * np.cos(th) * np.cos(ph), speed * np.cos(th) * np.sin(ph),
                   speed * np.sin(th)], -1)
    h = np.minimum(rng.uniform(-0.75, 0.2, n), x0[:, 2] - 0.05)  # below the release point
    return x0, v0, rng.uniform(0, 0.3, n), h


def test_landing_matches_scipy_float64(x64):
    x0, v0, eta, h = random_releases(40)
    out = P.landing(x0, v0, eta, h)
    assert out.position.dtype == jnp.float64 and bool(out.reached.all())
    for i in range(len(eta)):
        p, t = ref.landing(x0[i], v0[i], eta[i], h[i])
        # Issue target 1e-4 m; the default 20 ms RK4 step gives ~1e-6 m.
        assert np.linalg.norm(np.asarray(out.position[i]) - p) < 1e-5
        assert abs(float(out.time[i]) - t) < 1e-5


def test_landing_float32_accuracy():
    x0, v0, eta, h = random_releases(40, seed=1)
    out = P.landing(x0.astype(np.float32), v0.astype(np.float32), eta.astype(np.float32),
                    h.astype(np.float32))
    assert out.position.dtype == jnp.float32
    p = np.stack([ref.landing(x0[i], v0[i], eta[i], h[i])[0] for i in range(len(eta))])
    # float32: rounding over ~100 RK4 steps, a few micrometres.
    assert np.max(np.linalg.norm(np.asarray(out.position, float) - p, axis=-1)) < 2e-5


def test_drag_free_closed_form(x64):
    x0, v0, _, h = random_releases(20, seed=2)
    out = P.landing(x0, v0, 0.0, h)
    vz, dz = v0[:, 2], x0[:, 2] - h
    t = (vz + np.sqrt(vz**2 + 2 * P.GRAVITY * dz)) / P.GRAVITY
    np.testing.assert_allclose(out.time, t, rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(out.position[:, :2], x0[:, :2] + v0[:, :2] * t[:, None],
                               rtol=1e-10, atol=1e-11)
    times = np.linspace(0.0, 1.0, 11)
    tr = P.trajectory(x0[0], v0[0], 0.0, times)
    expect = x0[0] + v0[0] * times[:, None] - 0.5 * P.GRAVITY * times[:, None] ** 2 * np.eye(3)[2]
    np.testing.assert_allclose(tr.position, expect, atol=1e-12)


def test_trajectory_matches_scipy(x64):
    x0, v0, eta, _ = random_releases(3, seed=3)
    times = np.linspace(0.0, 1.2, 25)
    for i in range(3):
        tr = P.trajectory(x0[i], v0[i], eta[i], times)
        np.testing.assert_allclose(tr.position, ref.trajectory(x0[i], v0[i], eta[i], times),
                                   atol=1e-9)
    # Broadcasting: a (3, 1) batch of releases over two values of eta, times shared.
    both = P.trajectory(x0[:, None], v0[:, None], np.array([eta[0], 0.0]), times)
    assert both.position.shape == (3, 2, 25, 3) and both.velocity.shape == (3, 2, 25, 3)
    for i in range(3):
        for j, e in enumerate((eta[0], 0.0)):
            np.testing.assert_allclose(both.position[i, j],
                                       P.trajectory(x0[i], v0[i], e, times).position, atol=1e-12)


def test_landing_gradients_match_finite_differences(x64):
    x0, v0, eta, h = (np.array([0.1, -0.2, 0.9]), np.array([3.0, 0.8, 2.5]), 0.15, 0.25)

    def f(params):
        out = P.landing(params[:3], params[3:6], params[6], params[7])
        return jnp.concatenate([out.position[:2], out.time[None]])

    p = jnp.asarray(np.concatenate([x0, v0, [eta, h]]))
    jac = jax.jacfwd(f)(p)
    jac_rev = jax.jacrev(f)(p)
    eps = 1e-6
    fd = np.stack([(f(p.at[k].add(eps)) - f(p.at[k].add(-eps))) / (2 * eps) for k in range(8)], 1)
    np.testing.assert_allclose(jac, fd, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(jac_rev, jac, rtol=1e-10, atol=1e-12)


def test_early_exit_equals_full_scan(x64):
    """The while-loop rollout stops at the crossing: same landing and same forward derivatives
    as the fixed-length scan."""
    x0, v0, eta, h = random_releases(24, seed=3)
    full, early = P.landing(x0, v0, eta, h), P.landing(x0, v0, eta, h, early_exit=True)
    np.testing.assert_array_equal(early.reached, full.reached)
    np.testing.assert_allclose(early.position, full.position, atol=1e-12)
    np.testing.assert_allclose(early.time, full.time, atol=1e-12)

    def jac(early_exit):
        def f(v):
            return P.landing(x0[0], v, eta[0], h[0], early_exit=early_exit).position

        return jax.jit(jax.jacfwd(f))(jnp.asarray(v0[0]))

    np.testing.assert_allclose(jac(True), jac(False), atol=1e-10)


def test_jit_and_vmap_agree_with_eager():
    x0, v0, eta, h = random_releases(8, seed=4)
    x0, v0, eta, h = (a.astype(np.float32) for a in (x0, v0, eta, h))
    eager = P.landing(x0, v0, eta, h)
    jitted = jax.jit(P.landing)(x0, v0, eta, h)
    mapped = jax.vmap(P.landing)(x0, v0, eta, h)
    for a, b in ((eager, jitted), (eager, mapped)):
        np.testing.assert_allclose(a.position, b.position, rtol=1e-6, atol=1e-6)
        np.testing.assert_array_equal(a.reached, b.reached)
    # Broadcasting: one release state, a batch of plane heights.
    out = P.landing(x0[0], v0[0], eta[0], np.array([[0.0, -0.1], [-0.2, -0.3]], np.float32))
    assert out.position.shape == (2, 2, 3) and out.time.shape == (2, 2)


def test_unreached_and_invalid_inputs_report_status():
    x0 = np.array([[0.0, 0, 0], [0, 0, 0], [np.nan, 0, 0], [0, 0, 0]], np.float32)
    v0 = np.array([[1.0, 0, 1], [1, 0, 1], [1, 0, 1], [1, 0, 1]], np.float32)
    eta = np.array([0.1, 0.1, 0.1, -0.1], np.float32)
    h = np.array([5.0, -1.0, -1.0, -1.0], np.float32)  # 5 m is above the apex
    out = jax.jit(P.landing)(x0, v0, eta, h)  # inside jit: statuses, not exceptions
    np.testing.assert_array_equal(out.reached, [False, True, False, False])
    # "Not reached" is inf, never NaN (docs/conventions.md), for position and time alike.
    missed = np.array([0, 2, 3])
    assert np.all(np.isposinf(out.position[missed])) and np.all(np.isposinf(out.time[missed]))
    assert np.all(np.isfinite(out.position[1])) and np.isfinite(out.time[1])
    assert not np.any(np.isnan(out.position)) and not np.any(np.isnan(out.time))
    # A flight longer than max_time is not reached either.
    late = P.landing(x0[1], v0[1], 0.0, -100.0, max_time=1.0)
    assert not bool(late.reached) and np.isposinf(late.time)
    # Gradients stay finite on reached entries even when the batch holds unreached ones.
    def reached_sum(v):
        out = P.landing(np.nan_to_num(x0), v, 0.1, h)
        return jnp.sum(jnp.where(out.reached[:, None], out.position, 0.0))

    g = jax.grad(reached_sum)(v0)
    assert np.all(np.isfinite(g)) and np.any(g != 0)


def test_apex_inside_one_step_is_found(x64):
    # A steep lob whose apex clears the plane by 0.3 mm: above it for less than one RK4 step.
    v0 = np.array([0.2838 * 1.0126, 0.0, 1.0547])
    apex = P.landing(np.zeros(3), v0, 0.0, 0.0).time / 2
    top = v0[2] * apex - 0.5 * P.GRAVITY * apex**2
    out = P.landing(np.zeros(3), v0, 0.0, top - 3e-4)
    assert bool(out.reached)
    # Closed form (scipy's event search misses such a short excursion too).
    h = float(top) - 3e-4
    t = (v0[2] + np.sqrt(v0[2] ** 2 - 2 * P.GRAVITY * h)) / P.GRAVITY
    np.testing.assert_allclose(out.time, t, rtol=1e-10)
    np.testing.assert_allclose(out.position, [v0[0] * t, 0.0, h], atol=1e-10)


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match="release_position"):
        P.landing(np.zeros(2), np.ones(3), 0.1, 0.0)
    with pytest.raises(ValueError, match="release_velocity"):
        P.landing(np.zeros(3), np.ones((4, 2)), 0.1, 0.0)
    with pytest.raises(ValueError, match="release_position: 1 non-finite"):
        P.landing(np.array([np.nan, 0.0, 1.0]), np.ones(3), 0.1, 0.0)
    with pytest.raises(ValueError, match="eta"):
        P.landing(np.zeros(3), np.ones(3), -0.1, 0.0)
    with pytest.raises(ValueError, match="landing_height"):
        P.landing(np.zeros(3), np.ones(3), 0.1, np.inf)
    with pytest.raises(ValueError, match="times"):
        P.trajectory(np.zeros(3), np.ones(3), 0.1, np.array([0.2, 0.1]))
    with pytest.raises(ValueError, match="positions"):
        P.fit_eta(np.linspace(0, 1, 10), np.zeros((9, 3)))


def test_eta_of():
    # The paper's box: 0.26 m cube, 1.9 kg, c_D = 1.05 -> about 0.0224 1/m.
    np.testing.assert_allclose(P.eta_of(1.9, 1.05, 0.26**2), 1.2 * 1.05 * 0.26**2 / 3.8, rtol=1e-6)
    assert abs(float(P.eta_of(1.9, 1.05, 0.26**2)) - 0.0224) < 1e-4
    with pytest.raises(ValueError, match="mass"):
        P.eta_of(0.0, 1.05, 0.1)
    with pytest.raises(ValueError, match="area"):
        P.eta_of(1.0, 1.05, np.nan)


@pytest.mark.parametrize("eta_true", [0.1, 0.25])
def test_fit_eta_recovers_drag_from_noisy_flight(eta_true):
    rng = np.random.default_rng(5)
    times = np.arange(0.0, 0.9, 1 / 200)
    x0, v0 = np.array([0.5, 0.0, 1.0]), np.array([4.0, 0.5, 3.0])
    flight = np.asarray(P.trajectory(x0, v0, eta_true, times).position)
    noisy = flight + rng.normal(0.0, 0.002, flight.shape)  # 2 mm position noise
    fit = P.fit_eta(times + 3.0, noisy)  # absolute time stamps: the fit starts at times[0]
    assert abs(float(fit.eta) / eta_true - 1) < 0.02
    np.testing.assert_allclose(fit.release_velocity, v0, atol=0.05)
    np.testing.assert_allclose(fit.release_position, x0, atol=0.005)
    assert float(fit.rms_residual) < 0.005
    # The iteration limit is a limit: a budget of 2 stops after 2 L-BFGS iterations.
    assert int(P.fit_eta(times, noisy, max_iterations=2).iterations) == 2
