"""Minimum-speed shooting against closed forms, a scipy angle scan and the exact flight model."""

import math

import jax
import numpy as np
import pytest
import scipy_reference as ref

from jaxtoss.flight import projectile as P
from jaxtoss.flight import sector as SEC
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
    slow = S.ShootingConfig(max_speed=6.0)
    out = jax.jit(lambda x, e: S.min_speed_release(x, e, config=slow))(x, eta)
    # ok; NaN input; straight above; needs more than 6 m/s; negative eta.
    np.testing.assert_array_equal(out.converged, [True, False, False, False, False])
    # Not reachable: inf velocity, speed and time, never NaN; the angle is a 0 placeholder.
    assert np.all(np.isfinite(out.velocity[0])) and np.isfinite(out.flight_time[0])
    for field in ("velocity", "speed", "flight_time"):
        assert np.all(np.isposinf(np.asarray(getattr(out, field))[1:])), field
    np.testing.assert_array_equal(out.angle[1:], 0.0)
    assert not any(np.any(np.isnan(np.asarray(a))) for a in out)
    # The landing error is inf for invalid input and the measured miss of a verified solve:
    # the fast point (needs more than 6 m/s) was solved and lands on target, yet is refused.
    assert np.all(np.isposinf(np.asarray(out.landing_error)[[1, 2, 4]]))
    assert float(out.landing_error[3]) < 1e-3
    # Eager: the same inputs raise, naming the argument; unreachable is a status, not an error.
    with pytest.raises(ValueError, match="relative_landing"):
        S.min_speed_release(np.zeros((3, 2)), 0.1)
    with pytest.raises(ValueError, match="relative_landing: 1 non-finite"):
        S.min_speed_release(x[1], 0.1)
    with pytest.raises(ValueError, match="eta"):
        S.min_speed_release(x[0], -0.1)
    assert not bool(S.min_speed_release(x[3], 0.3, config=slow).converged)
    assert np.isposinf(S.ballistic_min_speed(np.array([0.0, 0.0, 1.0])).speed)


def test_iteration_limit_and_settings_checks():
    x, eta = domain_points(8, seed=7)
    few = S.min_speed_release(x.astype(np.float32), eta.astype(np.float32),
                              config=S.ShootingConfig(max_iterations=2))
    assert int(np.max(few.iterations)) <= 2 and not bool(np.all(few.converged))
    for bad, name in (({"max_iterations": 0}, "max_iterations"),
                      ({"max_speed": -1.0}, "max_speed"), ({"landing_tol": np.nan}, "landing_tol"),
                      ({"step": 0.1, "max_time": 0.05}, "max_time")):
        with pytest.raises(ValueError, match=name):
            S.ShootingConfig(**bad)
    with pytest.raises(ValueError, match="angle_grid"):
        S.TwoStageConfig(angle_grid=1)
    assert hash(S.ShootingConfig(max_speed=6)) == hash(S.ShootingConfig(max_speed=6.0))


def test_golden_section_max_finds_the_maximum(x64):
    def f(t):
        return -((t - 0.3) ** 2) + 2.0

    t, value = S.golden_section_max(f, 0.0, 1.0, 60)
    # Comparisons of f stall where f is flat to round-off: |t - t*| ~ sqrt(eps).
    assert abs(float(t) - 0.3) < 1e-7 and abs(float(value) - 2.0) < 1e-12
    # Batched with jax.vmap over brackets, one of them not containing the peak (-> its end).
    ts, _ = jax.vmap(lambda lo, hi: S.golden_section_max(f, lo, hi, 60))(
        np.array([0.0, 0.5]), np.array([1.0, 2.0]))
    np.testing.assert_allclose(ts, [0.3, 0.5], atol=1e-7)


def test_sample_sector_covers_the_sector_from_a_key():
    lo, hi, half = 0.05, 2.5, 5 * np.pi / 12
    n = 20000
    x = np.asarray(SEC.sample_sector(jax.random.key(0), n, (lo, hi), half), float)
    rho = np.linalg.norm(x, axis=-1)
    cos_a = x[:, 0] / rho
    assert x.shape == (n, 3) and rho.min() >= lo * (1 - 1e-6) and rho.max() <= hi * (1 + 1e-6)
    assert cos_a.min() >= np.cos(half) - 1e-6
    # Uniform in reach, uniform on the cap (mean of cos), symmetric about +x.
    assert abs(rho.mean() - 0.5 * (lo + hi)) < 4 * (hi - lo) / np.sqrt(12 * n)
    assert abs(cos_a.mean() - 0.5 * (1 + np.cos(half))) < 0.01
    assert abs(x[:, 1].mean()) < 0.02 and abs(x[:, 2].mean()) < 0.02
    # Uniform in volume: rho^3 uniform in [lo^3, hi^3].
    v = np.linalg.norm(np.asarray(SEC.sample_sector(jax.random.key(1), n, (lo, hi), half,
                                                  radial="volume"), float), axis=-1) ** 3
    assert abs(v.mean() - 0.5 * (lo**3 + hi**3)) < 4 * (hi**3 - lo**3) / np.sqrt(12 * n)
    # The key decides: same key, same points; another key, other points.
    again = np.asarray(SEC.sample_sector(jax.random.key(0), n, (lo, hi), half), float)
    np.testing.assert_array_equal(again, x)
    assert not np.allclose(np.asarray(SEC.sample_sector(jax.random.key(2), 4, (lo, hi), half)),
                           x[:4])
    with pytest.raises(ValueError, match="radial"):
        SEC.sample_sector(jax.random.key(0), 4, (lo, hi), half, radial="cube")
    with pytest.raises(ValueError, match="reach"):
        SEC.sample_sector(jax.random.key(0), 4, (hi, lo), half)


# ---- the shooting dataset (jaxtoss.flight.dataset) ------------------------------------------


def _tiny_dataset(n=5, etas=(0.0, 0.3)):
    from jaxtoss.flight import dataset as D

    x, _ = domain_points(n, seed=8)
    x = x.astype(np.float32)
    parts = [D.solve_part(x, e, chunk_size=3) for e in etas]  # two chunks per eta
    return D, x, parts


def test_dataset_round_trip_parts_and_rows(tmp_path):
    D, x, parts = _tiny_dataset()
    # The solutions are min_speed_release's, chunking or not.
    whole = S.min_speed_release(x, np.full(len(x), 0.3, np.float32))
    np.testing.assert_allclose(parts[1]["velocity"], whole.velocity, rtol=1e-6)
    domain = D.Domain(eta_range=(0.0, 0.3))
    ds = D.merge(x, [0.0, 0.3], parts, domain=domain, config="n_positions: 5\n")
    path = D.write(tmp_path / "ds", ds)
    assert path.name == "ds.npz" and not list(tmp_path.glob("*.tmp"))
    back = D.read(path)
    assert back.domain == domain and back.config == "n_positions: 5\n"
    for field in ("positions", "eta", *D.FIELDS):
        np.testing.assert_array_equal(getattr(back, field), getattr(ds, field))
    xs, es, vs = D.converged_rows(back, index=[1, 3])
    assert xs.shape == (4, 3) and xs.dtype == np.float32
    np.testing.assert_allclose(es, [0.0, 0.0, 0.3, 0.3], rtol=1e-7)
    np.testing.assert_array_equal(vs[2:], back.velocity[1, [1, 3]])
    # Parts: reused only by the same eta, configuration and size.
    tag = D.config_tag("n_positions: 5\n")
    part = D.write_part(D.part_path(tmp_path, 1, tag), 0.3, tag, parts[1])
    got = D.read_part(part, eta=0.3, tag=tag, n_positions=5)
    np.testing.assert_array_equal(got["speed"], parts[1]["speed"])
    for kw, what in (({"eta": 0.2, "tag": tag, "n_positions": 5}, "eta"),
                     ({"eta": 0.3, "tag": "other", "n_positions": 5}, "tag"),
                     ({"eta": 0.3, "tag": tag, "n_positions": 6}, "n_positions")):
        with pytest.raises(ValueError, match=f"{part.name}.*{what}"):
            D.read_part(part, **kw)


def test_dataset_errors_name_the_file_and_the_array(tmp_path):
    D, x, parts = _tiny_dataset(n=4, etas=(0.1,))
    ds = D.merge(x, [0.1], parts)
    good = D.write(tmp_path / "good.npz", ds)
    with np.load(good) as f:
        arrays = {k: f[k] for k in f.files}
    bad_velocity = arrays["velocity"].copy()
    bad_velocity[0, 0, 0] = np.nan  # a converged row
    cases = {
        "short": ({**arrays, "speed": arrays["speed"][:, :3]}, "speed has shape"),
        "nan": ({**arrays, "velocity": bad_velocity}, "velocity has non-finite"),
        "flags": ({**arrays, "converged": arrays["converged"].astype(float)}, "converged"),
        "meta": ({**arrays, "meta": np.asarray('{"format": "other"}')}, "format"),
        "eta": ({**arrays, "eta": -arrays["eta"]}, "eta must be >= 0"),
    }
    for name, (content, message) in cases.items():
        p = tmp_path / f"{name}.npz"
        np.savez(p, **content)
        with pytest.raises(ValueError, match=message) as err:
            D.read(p)
        assert str(p) in str(err.value)
    missing = tmp_path / "missing.npz"
    np.savez(missing, **{k: v for k, v in arrays.items() if k != "angle"})
    with pytest.raises(ValueError, match="missing key"):
        D.read(missing)
    with pytest.raises(FileNotFoundError):
        D.read(tmp_path / "nope.npz")
    # Files written before the meta entry: read, the domain from the app's YAML.
    legacy = tmp_path / "legacy.npz"
    yaml_text = "reach: [0.1, 2.0]\ncone_half_angle: 1.0\nradial_sampling: volume\n"
    np.savez(legacy, **{**{k: v for k, v in arrays.items() if k != "meta"},
                        "config": np.asarray(yaml_text)})
    old = D.read(legacy)
    assert old.domain == D.Domain(reach=(0.1, 2.0), cone_half_angle=1.0,
                                  eta_range=(0.1, 0.1), radial="volume")


def test_dataset_settings_reach_hydra_from_the_code():
    """Groups "shooting" and "domain" are ShootingConfig and Domain (no YAML copy)."""
    from hydra import compose, initialize_config_module

    from jaxtoss import config
    from jaxtoss.flight import dataset as D

    config.register()
    with initialize_config_module("jaxtoss.configs", version_base="1.3"):
        plain = compose("dataset")
        tuned = compose("dataset", overrides=["shooting.max_speed=12", "domain.reach=[0.1,2.0]"])
        with pytest.raises(Exception, match="iterations"):
            compose("dataset", overrides=["shooting.iterations=5"])  # the old spelling
    assert config.build(S.ShootingConfig, plain.shooting) == S.ShootingConfig()
    assert config.build(D.Domain, plain.domain) == D.Domain()
    assert config.build(S.ShootingConfig, tuned.shooting).max_speed == 12.0
    assert config.build(D.Domain, tuned.domain).reach == (0.1, 2.0)
    with pytest.raises(ValueError, match="domain: radial"):
        config.build(D.Domain, {**plain.domain, "radial": "cube"}, where="domain")
    np.testing.assert_allclose(D.Domain().etas(3), [0.0, 0.15, 0.3])
