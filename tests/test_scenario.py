"""Scenarios (``jaxtoss.sim.scenario``): belt profiles, episode draws, the tray's motion, frames.

References are independent of the module: the belt speed of each profile is written out
again here from the paper's formula and the profile's definition, and the tray's position is
its numerical integral (``scipy.integrate.quad``, breakpoints at the events). Tolerances:
float64 runs match the quadrature to 1e-9 m (quad's own error is below 1e-12); float32 runs
to 3e-6 m over 10 s (positions of ~2 m at float32's 1.2e-7 relative). Statistical checks use
fixed keys; their bounds are 4.5 standard errors or more.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import integrate, stats

from jaxtoss.flight.objects import TossObject
from jaxtoss.sim import scenario as sc
from jaxtoss.sim.scenario import BeltProfile, EpisodeParams, Scenario

KINDS = sc.BELT_KINDS
TIMES = np.concatenate([np.linspace(0.0, 10.0, 41), [3.99, 4.61, 5.37, 7.2]])

_tray = jax.jit(sc.tray_state, static_argnums=0)
_sample = jax.jit(sc.sample_episode, static_argnums=(0, 2))
_measure = jax.jit(sc.measure, static_argnums=0)


def _scenario(kind, **profile):
    """A scenario of ``kind`` with a random start offset, the default event window."""
    return Scenario(profile=BeltProfile(kind=kind, **profile), start_offset=(-0.2, 0.3))


def _speed_ref(prof: BeltProfile, p: EpisodeParams, t: float) -> float:
    """The belt speed of the profile's definition (module docstring), written out again."""
    te = float(p.event_time)
    if prof.kind == "constant" or prof.kind == "jump":
        return prof.speed
    if prof.kind == "sinusoid":  # the paper's v_nom + a_pert sin(omega_e t)
        return prof.speed + prof.amplitude * math.sin(float(p.omega) * t)
    if prof.kind == "pull_back":
        return prof.pull_back_speed if te <= t < te + prof.pull_back_duration else prof.speed
    if prof.kind == "reverse":
        return prof.reverse_speed if t >= te else prof.speed
    raise AssertionError(prof.kind)


def _position_ref(s: Scenario, p: EpisodeParams, t: float) -> np.ndarray:
    """Tray position: start + d (offset + integral of the speed + the jump), by quadrature."""
    prof = s.profile
    te = float(p.event_time)
    points = [x for x in (te, te + prof.pull_back_duration) if 0 < x < t]
    dist, _ = integrate.quad(lambda u: _speed_ref(prof, p, u), 0.0, t, points=points or None,
                             limit=200, epsabs=1e-13, epsrel=1e-13)
    if prof.kind == "jump" and t >= te:
        dist += float(p.jump)
    d = np.array(s.belt_direction)
    return np.array(s.tray_start) + d * (float(p.start_offset) + dist)


def _check_against_quadrature(s, p, atol):
    d = np.array(s.belt_direction)
    for t in TIMES:
        pos, vel = _tray(s, p, jnp.asarray(t, p.start_offset.dtype))
        np.testing.assert_allclose(np.asarray(pos), _position_ref(s, p, t), atol=atol, rtol=0,
                                   err_msg=f"{s.profile.kind} position at t = {t}")
        np.testing.assert_allclose(np.asarray(vel), d * _speed_ref(s.profile, p, t),
                                   atol=atol, rtol=0, err_msg=f"{s.profile.kind} velocity at {t}")


# --------------------------------------------------------------------------------------------
# The tray's motion against numerical integration.


@pytest.mark.parametrize("kind", KINDS)
def test_tray_state_is_the_integral_of_the_speed_profile_float64(kind, x64):
    s = _scenario(kind)
    for seed in range(3):
        p = sc.sample_episode(s, jax.random.key(seed))
        assert p.start_offset.dtype == jnp.float64
        _check_against_quadrature(s, p, atol=1e-9)


@pytest.mark.parametrize("kind", KINDS)
def test_tray_state_is_the_integral_of_the_speed_profile_float32(kind):
    s = _scenario(kind)
    p = sc.sample_episode(s, jax.random.key(7), jnp.float32)
    pos, _ = _tray(s, p, jnp.float32(1.0))
    assert pos.dtype == jnp.float32
    _check_against_quadrature(s, p, atol=3e-6)


@pytest.mark.parametrize("kind", KINDS)
def test_velocity_is_the_derivative_of_position_between_events(kind, x64):
    s = _scenario(kind)
    p = sc.sample_episode(s, jax.random.key(3))
    te = float(p.event_time)
    h = 1e-6
    for t in np.linspace(0.1, 9.9, 50):
        if any(abs(t - e) < 2 * h for e in (te, te + s.profile.pull_back_duration)):
            continue
        dx = (np.asarray(_tray(s, p, t + h)[0]) - np.asarray(_tray(s, p, t - h)[0])) / (2 * h)
        np.testing.assert_allclose(np.asarray(_tray(s, p, t)[1]), dx, atol=1e-6)


def test_events_happen_at_the_drawn_time_with_the_set_sizes(x64):
    """Pull-back, jump and reversal: what the tray does just before and after t_e."""
    eps = 1e-9
    d = np.array(Scenario().belt_direction)
    for kind in ("pull_back", "jump", "reverse"):
        s = _scenario(kind)
        p = sc.sample_episode(s, jax.random.key(11))
        te = float(p.event_time)
        (x0, v0), (x1, v1) = _tray(s, p, te - eps), _tray(s, p, te + eps)
        np.testing.assert_allclose(np.asarray(v0), 0.30 * d, atol=1e-12)
        if kind == "jump":
            np.testing.assert_allclose(np.asarray(x1 - x0), float(p.jump) * d, atol=1e-8)
            assert abs(float(p.jump)) == pytest.approx(0.1)
            np.testing.assert_allclose(np.asarray(v1), 0.30 * d, atol=1e-12)
        else:
            np.testing.assert_allclose(np.asarray(x1 - x0), 0.0, atol=1e-8)
            speed = -0.15 if kind == "pull_back" else -0.30
            np.testing.assert_allclose(np.asarray(v1), speed * d, atol=1e-12)
    s = _scenario("pull_back")
    p = sc.sample_episode(s, jax.random.key(11))
    end = float(p.event_time) + 1.0  # pull_back_duration
    np.testing.assert_allclose(np.asarray(_tray(s, p, end + eps)[1]), 0.30 * d, atol=1e-12)
    s = _scenario("reverse")
    p = sc.sample_episode(s, jax.random.key(11))
    np.testing.assert_allclose(np.asarray(_tray(s, p, 1e3)[1]), -0.30 * d, atol=1e-12)


def test_sinusoid_is_the_papers_formula():
    """v = v_nom + a_pert sin((omega_p + 0.2 rand(omega_p)) t), v_nom 0.30, a_pert 0.15,
    omega_p = 2 pi (Sec. 7.2), rand(omega_p) uniform on [0, omega_p] once per episode."""
    prof = BeltProfile(kind="sinusoid")
    assert (prof.speed, prof.amplitude, prof.omega, prof.omega_spread) == (
        0.30, 0.15, 2 * math.pi, 0.2)
    s = Scenario(profile=prof)
    params = sc.sample_episodes(s, jax.random.key(0), 2000, jnp.float32)
    rand = (np.asarray(params.omega, float) - 2 * math.pi) / 0.2
    assert rand.min() >= -1e-5 and rand.max() <= 2 * math.pi + 1e-5
    assert stats.kstest(rand / (2 * math.pi), "uniform").pvalue > 0.01
    t = np.linspace(0.0, 3.0, 31)
    for i in range(3):
        p = jax.tree.map(lambda a, i=i: a[i], params)
        w = 2 * math.pi + 0.2 * rand[i]
        v = jax.vmap(lambda tt, p=p: _tray(s, p, tt)[1])(jnp.asarray(t, jnp.float32))
        np.testing.assert_allclose(np.asarray(v[:, 1]), -(0.30 + 0.15 * np.sin(w * t)),
                                   atol=5e-6)


# --------------------------------------------------------------------------------------------
# Episode draws.


def test_sample_episode_is_deterministic_per_key_and_differs_across_keys():
    s = _scenario("jump")
    a, b = _sample(s, jax.random.key(5), None), _sample(s, jax.random.key(5), None)
    c = _sample(s, jax.random.key(6), None)
    for x, y in zip(a, b, strict=True):
        assert np.asarray(x) == np.asarray(y)
    assert all(np.asarray(x) != np.asarray(z) for x, z in zip(a[:3], c[:3], strict=True))


def test_sample_episode_stays_within_its_ranges():
    n = 2000
    s = Scenario(profile=BeltProfile(kind="jump", event_window=(2.0, 3.5)),
                 start_offset=(-0.2, 0.3))
    p = sc.sample_episodes(s, jax.random.key(1), n)
    off, te, jump = (np.asarray(x, float) for x in (p.start_offset, p.event_time, p.jump))
    assert off.min() >= -0.2 and off.max() <= 0.3
    assert off.min() < -0.19 and off.max() > 0.29  # the whole range is drawn
    assert te.min() >= 2.0 and te.max() <= 3.5 and te.min() < 2.01 and te.max() > 3.49
    assert set(np.round(jump, 6)) == {-0.1, 0.1}
    assert abs(np.mean(jump > 0) - 0.5) < 0.05  # +-1 with probability 1/2 (4.5 sigma)
    # Independent draws: no correlation between the quantities of one key (|r| < 4.5 / sqrt(n)).
    corr = np.corrcoef(np.stack([off, te, np.asarray(p.omega, float), jump]))
    assert np.max(np.abs(corr - np.eye(4))) < 0.1
    # The other settings, a few eager draws each (no compilation per scenario).
    keys = jax.random.split(jax.random.key(2), 4)
    fixed = dataclasses.replace(s, profile=BeltProfile(kind="jump", jump_direction=-1))
    assert all(float(sc.sample_episode(fixed, k).jump) == pytest.approx(-0.1) for k in keys)
    for kind in ("constant", "sinusoid", "pull_back"):
        for k in keys:
            p = sc.sample_episode(_scenario(kind), k)
            assert float(p.jump) == 0.0
            assert np.isinf(float(p.event_time)) == (kind != "pull_back")
    assert all(float(sc.sample_episode(Scenario(), k).start_offset) == 0.0 for k in keys)


def test_each_draw_is_independent_of_the_profile_kind():
    """A key gives the same start offset and frequency under every profile (fold_in draws)."""
    key = jax.random.key(42)
    draws = [sc.sample_episode(_scenario(kind), key) for kind in KINDS]
    for d in draws[1:]:
        assert np.asarray(d.start_offset) == np.asarray(draws[0].start_offset)
        assert np.asarray(d.omega) == np.asarray(draws[0].omega)
    times = {float(d.event_time) for d in draws if np.isfinite(float(d.event_time))}
    assert len(times) == 1


# --------------------------------------------------------------------------------------------
# Measurements.


def test_measurements_have_the_stated_noise():
    n = 4000
    s = Scenario(measurement_noise=2e-3)
    p = sc.sample_episode(s, jax.random.key(0))
    t = jnp.float32(1.5)
    keys = jax.random.split(jax.random.key(9), n)
    z = np.asarray(jax.vmap(lambda k: _measure(s, p, t, k))(keys))
    truth = np.asarray(_tray(s, p, t)[0], float)
    resid = z.astype(float) - truth
    std = resid.std(axis=0, ddof=1)
    # The sample std of n normals has a standard error sigma / sqrt(2 n) (1.1 % here).
    np.testing.assert_allclose(std, 2e-3, rtol=0.05)
    assert np.all(np.abs(resid.mean(axis=0)) < 4.5 * 2e-3 / math.sqrt(n))
    assert np.max(np.abs(np.corrcoef(resid.T) - np.eye(3))) < 0.1  # independent axes
    exact = Scenario(measurement_noise=0.0)
    np.testing.assert_array_equal(np.asarray(_measure(exact, p, t, keys[0])),
                                  np.asarray(_tray(exact, p, t)[0]))
    # One key, one frame: the same noise again; another key, another noise.
    assert np.array_equal(np.asarray(_measure(s, p, t, keys[0])), z[0])
    assert not np.array_equal(z[0], z[1])


def test_non_finite_time_gives_inf_never_nan():
    for kind in KINDS:
        s = _scenario(kind)
        p = sc.sample_episode(s, jax.random.key(0))
        for t in (jnp.inf, -jnp.inf, jnp.nan):
            pos, vel = _tray(s, p, jnp.float32(t))
            assert np.all(np.isposinf(np.asarray(pos))) and np.all(np.isposinf(np.asarray(vel)))
            assert np.all(np.isposinf(np.asarray(_measure(s, p, jnp.float32(t),
                                                          jax.random.key(1)))))


# --------------------------------------------------------------------------------------------
# jit, vmap, precision, static settings.


def test_jit_equals_eager_and_vmap_equals_loop():
    s = _scenario("pull_back")
    keys = jax.random.split(jax.random.key(3), 6)
    eager = [sc.sample_episode(s, k) for k in keys]
    batch = jax.vmap(lambda k: sc.sample_episode(s, k))(keys)
    assert jax.tree.map(lambda x: x.shape, batch) == EpisodeParams((6,), (6,), (6,), (6,))
    for i, e in enumerate(eager):
        for a, b, c in zip(e, _sample(s, keys[i], None), batch, strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
            np.testing.assert_array_equal(np.asarray(a), np.asarray(c[i]))
    batch_n = sc.sample_episodes(s, jax.random.key(3), 6)
    for a, b in zip(batch, batch_n, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    t = jnp.linspace(0.0, 8.0, 6)
    pos, vel = jax.vmap(lambda q, tt: sc.tray_state(s, q, tt))(batch, t)
    for i, e in enumerate(eager):
        pe, ve = sc.tray_state(s, e, t[i])
        pj, vj = _tray(s, e, t[i])
        np.testing.assert_allclose(np.asarray(pos[i]), np.asarray(pe), rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(np.asarray(pj), np.asarray(pe), rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(np.asarray(vel[i]), np.asarray(ve), rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(np.asarray(vj), np.asarray(ve), rtol=1e-6, atol=1e-7)
        mk = jax.random.key(i)
        np.testing.assert_allclose(np.asarray(_measure(s, e, t[i], mk)),
                                   np.asarray(sc.measure(s, e, t[i], mk)), rtol=1e-6, atol=1e-7)


def test_float64_end_to_end(x64):
    s = _scenario("sinusoid")
    p = sc.sample_episodes(s, jax.random.key(0), 4)
    assert all(x.dtype == jnp.float64 for x in p)
    pos, vel = jax.vmap(lambda q: _tray(s, q, 2.5))(p)
    z = jax.vmap(lambda q: _measure(s, q, 2.5, jax.random.key(0)))(p)
    assert pos.dtype == vel.dtype == z.dtype == jnp.float64
    p32 = sc.sample_episode(s, jax.random.key(0), jnp.float32)
    assert _tray(s, p32, jnp.float32(2.5))[0].dtype == jnp.float32


def test_scenario_is_hashable_and_static_under_jit():
    traces = []

    def f(s, t):
        traces.append(1)
        return sc.tray_state(s, sc.sample_episode(s, jax.random.key(0)), t)[0]

    g = jax.jit(f, static_argnums=0)
    a, b = Scenario(), Scenario(profile=BeltProfile())
    assert a == b and hash(a) == hash(b)
    g(a, 1.0)
    g(b, 2.0)
    assert len(traces) == 1
    g(Scenario(profile=BeltProfile(speed=0.1)), 1.0)
    assert len(traces) == 2


# --------------------------------------------------------------------------------------------
# Defaults, frames, validation.


def test_default_scenario_is_the_papers_constant_speed_trial():
    s = Scenario()
    assert s.profile.kind == "constant" and s.profile.speed == 0.30
    assert s.object == TossObject.paper_box()
    assert s.tray_start == (0.75, 2.0, 0.25) and s.belt_direction == (0.0, -1.0, 0.0)
    assert (s.tray_length, s.tray_width) == (0.40, 0.30) and s.tray_size == (0.30, 0.40)
    assert (s.measurement_rate, s.measurement_noise, s.control_rate) == (120.0, 1e-3, 200.0)
    assert s.start_offset == (0.0, 0.0)
    assert s.landing_height == pytest.approx(0.25 + 0.13)
    assert s.n_control_steps == 5000 and s.control_dt == 0.005
    p = sc.sample_episode(s, jax.random.key(0))
    pos, vel = sc.tray_state(s, p, 2.0)
    np.testing.assert_allclose(np.asarray(pos), [0.75, 1.4, 0.25], atol=1e-6)  # Fig. 16
    np.testing.assert_allclose(np.asarray(vel), [0.0, -0.3, 0.0], atol=1e-7)


def test_tray_plane_coordinates():
    s = Scenario()
    assert s.tray_axes == ((1.0, 0.0, 0.0), (0.0, -1.0, 0.0))
    e = sc.tray_plane_coordinates(s, [0.80, 1.0, 0.38], [0.75, 1.1, 0.25])
    np.testing.assert_allclose(np.asarray(e), [0.05, 0.1], atol=1e-7)  # across, along
    other = Scenario(belt_direction=(3.0, 4.0, 0.0))
    assert other.belt_direction == pytest.approx((0.6, 0.8, 0.0))
    # Along the belt d = (0.6, 0.8): 1 m along d is (0, 1); 1 m along z x d = (-0.8, 0.6) is (1, 0).
    pts = np.array([[0.6, 0.8, 0.0], [-0.8, 0.6, 0.2]])
    np.testing.assert_allclose(np.asarray(sc.tray_plane_coordinates(other, pts, np.zeros(3))),
                               [[0.0, 1.0], [1.0, 0.0]], atol=1e-7)
    # A box that never landed: inf, not NaN (inf - inf).
    got = np.asarray(sc.tray_plane_coordinates(s, np.full((2, 3), np.inf), np.full(3, np.inf)))
    assert np.all(np.isposinf(got))
    jitted = jax.jit(sc.tray_plane_coordinates, static_argnums=0)(s, pts, np.zeros(3))
    np.testing.assert_allclose(np.asarray(jitted),
                               np.asarray(sc.tray_plane_coordinates(s, pts, np.zeros(3))))


@pytest.mark.parametrize("kwargs, field", [
    ({"kind": "square"}, "kind"),
    ({"speed": -0.1}, "speed"),
    ({"speed": math.nan}, "speed"),
    ({"speed": "fast"}, "speed"),
    ({"amplitude": -0.15}, "amplitude"),
    ({"omega": 0.0}, "omega"),
    ({"omega_spread": -0.2}, "omega_spread"),
    ({"event_window": (5.0, 4.0)}, "event_window"),
    ({"event_window": (-1.0, 4.0)}, "event_window"),
    ({"event_window": (1.0,)}, "event_window"),
    ({"pull_back_speed": math.inf}, "pull_back_speed"),
    ({"pull_back_duration": 0.0}, "pull_back_duration"),
    ({"jump_distance": -0.1}, "jump_distance"),
    ({"jump_direction": 2}, "jump_direction"),
    ({"jump_direction": True}, "jump_direction"),
    ({"reverse_speed": 0.3}, "reverse_speed"),
])
def test_belt_profile_validation_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=f"^{field}:"):
        BeltProfile(**kwargs)


@pytest.mark.parametrize("kwargs, field", [
    ({"object": "box"}, "object"),
    ({"profile": "constant"}, "profile"),
    ({"tray_start": (0.75, 2.0)}, "tray_start"),
    ({"tray_start": (0.75, math.nan, 0.25)}, "tray_start"),
    ({"belt_direction": (0.0, 0.0, 0.0)}, "belt_direction"),
    ({"belt_direction": (0.0, -1.0, 0.1)}, "belt_direction"),
    ({"start_offset": (0.2, -0.2)}, "start_offset"),
    ({"start_offset": 0.1}, "start_offset"),
    ({"tray_length": 0.0}, "tray_length"),
    ({"tray_width": -0.3}, "tray_width"),
    ({"measurement_rate": 0.0}, "measurement_rate"),
    ({"measurement_noise": -1e-3}, "measurement_noise"),
    ({"duration": math.inf}, "duration"),
    ({"control_rate": -200.0}, "control_rate"),
])
def test_scenario_validation_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=f"^{field}:"):
        Scenario(**kwargs)
    with pytest.raises(ValueError, match="^n:"):
        sc.sample_episodes(Scenario(), jax.random.key(0), 0)


def test_scenario_is_a_hydra_structured_config():
    """``jaxtoss.config`` twins it (nested object and profile) and builds it back."""
    from omegaconf import OmegaConf

    from jaxtoss import config

    twin = OmegaConf.structured(config.schema(Scenario))
    node = OmegaConf.merge(twin, OmegaConf.from_dotlist(
        ["profile.kind=sinusoid", "start_offset=[-0.1,0.1]", "object.mass=2.0"]))
    s = config.build(Scenario, node)
    assert s == Scenario(profile=BeltProfile(kind="sinusoid"), start_offset=(-0.1, 0.1),
                         object=TossObject(mass=2.0))
    assert config.build(Scenario, twin) == Scenario()
    with pytest.raises(ValueError, match="profile: kind:"):
        config.build(Scenario, {"profile": {"kind": "square"}})
