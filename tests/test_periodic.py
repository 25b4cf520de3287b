"""The periodic belt predictor (``jaxtoss.motion.periodic``), against independent references.

References: the belt's closed form (the paper's sinusoid, ``v = 0.30 + 0.15 sin(w t)``), a
float64 nonlinear least-squares fit of (P1) by ``scipy.optimize.least_squares`` (all nine
parameters and ``w`` at once, no grid), and ``scipy.optimize.brentq`` for the arrival time.
Tolerances: float32, 1 mm noise: the fitted ``w`` within 0.05 rad/s of the truth and of the
scipy fit, predictions 1 s ahead within 3 mm of the truth and 1 mm of the scipy fit; the
arrival within 1e-4 s of brentq on the model's own displacement (float32) and 1e-9 s
(float64); jit and vmap equal the eager calls to 1e-5 (float32: the solves' rounding).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq, least_squares

from jaxtoss.motion import periodic as PD
from jaxtoss.motion.periodic import PeriodicConfig

CFG = PeriodicConfig(enabled=True)
RATE = 120.0
DIRECTION = np.array([0.0, -1.0, 0.0])  # the belt runs towards the robot (-y)


def _belt(kind, omega=2.0 * np.pi * 1.05):
    """Closed-form tray positions (t) -> (n, 3) of a belt profile."""
    def pos(t):
        t = np.asarray(t, float)
        if kind == "sinusoid":
            s = 0.30 * t + 0.15 * 2.0 * np.sin(0.5 * omega * t) ** 2 / omega
        elif kind == "constant":
            s = 0.30 * t
        else:  # pulled back at -0.15 m/s for 1 s from t = 2.2 s
            s = 0.30 * t - 0.45 * np.clip(t - 2.2, 0.0, 1.0)
        return np.stack([np.full_like(t, 0.75), 2.0 - s, np.full_like(t, 0.25)], -1)
    return pos


def _frames(pos, t_end, seed=0, noise=1e-3):
    t = np.arange(0.0, t_end, 1.0 / RATE)
    z = pos(t) + noise * np.random.default_rng(seed).standard_normal((t.size, 3))
    return t, z


_observe = jax.jit(lambda st, z, t, v: PD.observe(st, z, t, v, CFG))


def _state(t, z, dtype=jnp.float32, valid=None):
    st = PD.init_periodic(CFG, dtype)
    valid = np.ones(t.size, bool) if valid is None else valid
    for ti, zi, vi in zip(t, z, valid, strict=True):
        st = _observe(st, jnp.asarray(zi, dtype), jnp.asarray(ti, dtype), jnp.asarray(vi))
    return st


def _scipy_fit(samples):
    """(P1) by float64 nonlinear least squares from a rough start (no grid)."""
    t = samples[:, 0] - samples[-1, 0]
    z = samples[:, 1:]

    def resid(p):
        c, v, a, b = p[:3], p[3:6], p[6:9], p[9:12]
        w = p[12]
        model = c + v * t[:, None] + a * np.cos(w * t)[:, None] + b * np.sin(w * t)[:, None]
        return (model - z).ravel()

    slope = np.polyfit(t, z, 1)
    start = np.concatenate([slope[1], slope[0], np.zeros(6), [6.5]])
    start[6:9] = 0.01
    return least_squares(resid, start, xtol=1e-12, ftol=1e-12).x


@pytest.mark.parametrize("omega", [2.0 * np.pi, 2.2 * np.pi, 2.4 * np.pi])
def test_fit_recovers_a_sinusoidal_belt(omega):
    pos = _belt("sinusoid", omega)
    t, z = _frames(pos, 4.0, seed=int(omega * 10))
    st = _state(t, z)
    m = st.model
    assert bool(m.ok)
    assert abs(float(m.omega) - omega) < 0.05
    ref = _scipy_fit(np.asarray(st.samples, float))
    assert abs(float(m.omega) - ref[12]) < 0.05
    now = float(st.samples[-1, 0])
    for ahead in (0.3, 1.0):
        pred = np.asarray(PD.displacement(m, now, ahead), float)
        true = pos(now + ahead) - pos(now)
        assert np.max(np.abs(pred - true)) < 3e-3, (ahead, pred, true)
        s0, s1 = 0.0, ahead
        ref_disp = (ref[3:6] * (s1 - s0)
                    + ref[6:9] * (np.cos(ref[12] * s1) - np.cos(ref[12] * s0))
                    + ref[9:12] * (np.sin(ref[12] * s1) - np.sin(ref[12] * s0)))
        assert np.max(np.abs(pred - ref_disp)) < 1e-3
    # The residual is the noise's (1 mm per axis), and the amplitude the belt's 0.15 / w.
    assert 0.7e-3 < float(m.rms) < 1.3e-3
    assert abs(float(m.amplitude) - 0.15 / omega) < 2e-3


@pytest.mark.parametrize("kind", ["constant", "pull_back"])
def test_a_belt_that_is_not_periodic_is_not_trusted(kind):
    t, z = _frames(_belt(kind), 3.6, seed=3)
    m = _state(t, z).model
    assert not bool(m.ok)
    if kind == "constant":
        assert float(m.amplitude) < CFG.min_amplitude  # noise-sized
    else:
        assert float(m.rms) > CFG.max_rms  # a sinusoid leaves millimetres
    assert np.isinf(float(PD.arrival_time(m, t[-1], DIRECTION, 0.3)))


def test_a_fit_that_leaves_more_than_max_rms_is_not_trusted():
    # A sinusoidal belt measured with 6 mm noise: periodic, but its residual is above 3 mm.
    t, z = _frames(_belt("sinusoid"), 3.0, seed=4, noise=6e-3)
    m = _state(t, z).model
    assert float(m.rms) > CFG.max_rms and not bool(m.ok)
    assert float(m.amplitude) > CFG.min_amplitude


def test_a_window_not_yet_full_is_not_trusted():
    t, z = _frames(_belt("sinusoid"), 1.5)
    st = _state(t, z)
    assert int(st.count) < CFG.samples and not bool(st.model.ok)


def test_observe_keeps_frames_at_its_rate_and_skips_bad_ones():
    t, z = _frames(_belt("sinusoid"), 1.0)
    z[5] = np.nan
    valid = np.ones(t.size, bool)
    valid[9:13] = False  # e.g. gated out by the estimator
    st = _state(t, z, valid=valid)
    kept = np.asarray(st.samples)[-int(st.count):]
    assert np.all(np.isfinite(kept))
    gaps = np.diff(kept[:, 0])
    assert np.all(gaps >= 1.0 / CFG.rate - 1e-3)
    assert not np.any((kept[:, 0] > 8.5 / RATE) & (kept[:, 0] < 12.5 / RATE))
    assert 5.0 / RATE not in kept[:, 0]
    # Every kept sample is a measured frame, unchanged.
    idx = np.rint(kept[:, 0] * RATE).astype(int)
    np.testing.assert_allclose(kept[:, 1:], z[idx], atol=1e-6)


def _model_displacement(m, time, tau, direction):
    c = np.asarray(m.coef, float) @ direction
    w, s0 = float(m.omega), float(time) - float(m.t_ref)
    s1 = s0 + tau
    return (c[1] * tau + c[2] * (np.cos(w * s1) - np.cos(w * s0))
            + c[3] * (np.sin(w * s1) - np.sin(w * s0)))


@pytest.mark.parametrize("x64", [False, True])
def test_arrival_time_is_the_root_of_the_displacement(x64):
    with jax.enable_x64(x64):
        dtype = jnp.float64 if x64 else jnp.float32
        t, z = _frames(_belt("sinusoid"), 3.0, seed=5)
        st = _state(t, z, dtype)
        m = st.model
        assert bool(m.ok)
        tol = 1e-9 if x64 else 1e-4
        for extra in (0.0, 0.4, 1.3):
            now = t[-1] + extra
            for dist in (0.02, 0.15, 0.6):
                tau = float(PD.arrival_time(m, jnp.asarray(now, dtype),
                                            jnp.asarray(DIRECTION, dtype), dist))
                ref = brentq(lambda h, d=dist, n=now: _model_displacement(m, n, h, DIRECTION)
                             - d, 1e-9, 20.0, xtol=1e-14)
                assert abs(tau - ref) < tol, (extra, dist, tau, ref)


def test_arrival_time_refuses_what_it_cannot_predict():
    t, z = _frames(_belt("sinusoid"), 3.0, seed=6)
    m = _state(t, z).model
    now = t[-1]
    assert np.isfinite(float(PD.arrival_time(m, now, DIRECTION, 0.2)))
    for dist in (0.0, -0.1, np.nan, np.inf):
        assert np.isinf(float(PD.arrival_time(m, now, DIRECTION, dist))), dist
    assert np.isinf(float(PD.arrival_time(m, np.nan, DIRECTION, 0.2)))
    # Against the belt (it never arrives) and across it (no speed along it).
    assert np.isinf(float(PD.arrival_time(m, now, -DIRECTION, 0.2)))
    assert np.isinf(float(PD.arrival_time(m, now, np.array([1.0, 0.0, 0.0]), 0.2)))
    # A belt that may stop within a period: the speed amplitude above the mean speed.
    slow = m._replace(coef=m.coef.at[2:].multiply(3.0))
    assert np.isinf(float(PD.arrival_time(slow, now, DIRECTION, 0.2)))
    assert np.isinf(float(PD.arrival_time(m._replace(ok=jnp.zeros((), bool)), now,
                                          DIRECTION, 0.2)))


def test_jit_and_vmap_agree_with_the_eager_calls():
    tracks = [_frames(_belt("sinusoid", w), 2.5, seed=i)
              for i, w in enumerate((6.3, 6.9, 7.4))]
    states = [_state(t, z) for t, z in tracks]
    batch = jax.tree.map(lambda *a: jnp.stack(a), *states)
    fitted = jax.jit(jax.vmap(lambda s: PD.fit_periodic(s, CFG)))(batch)
    now = jnp.asarray([t[-1] for t, _ in tracks], jnp.float32)
    taus = jax.jit(jax.vmap(lambda m, n: PD.arrival_time(m, n, DIRECTION, 0.25)))(fitted, now)
    for i, st in enumerate(states):
        eager = PD.fit_periodic(st, CFG)
        assert bool(eager.ok) == bool(fitted.ok[i]) and bool(eager.ok)
        np.testing.assert_allclose(np.asarray(fitted.coef[i]), np.asarray(eager.coef),
                                   rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(float(fitted.omega[i]), float(st.model.omega), rtol=1e-5)
        np.testing.assert_allclose(float(taus[i]), float(PD.arrival_time(
            eager, now[i], DIRECTION, 0.25)), rtol=1e-5)


def test_settings_are_checked():
    for bad in (dict(window=0.0), dict(rate=-1.0), dict(omega_min=0.0),
                dict(omega_max=2.0), dict(n_omega=4), dict(min_amplitude=-1.0),
                dict(max_rms=float("nan")), dict(min_speed=0.0), dict(window=0.2)):
        with pytest.raises(ValueError):
            PeriodicConfig(**bad)
    assert PeriodicConfig().samples == 60 and not PeriodicConfig().enabled
