"""Tossable workspace (Sec. 5): sampling, resumable labelling, Eq. 30 against scipy, delta_toss,
queries under jit/vmap, files, bad input, validation metrics."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import multivariate_normal

from jaxtoss.learning import mixture

from jaxtoss.planning import release
from jaxtoss.planning import workspace as W
from jaxtoss.flight.projectile import eta_of


def _scipy_likelihood(ws, x):
    """Eq. 30 summed component by component with scipy, float64 parameters."""
    g = [np.asarray(a, np.float64) for a in ws.gmm]
    return sum(w * multivariate_normal(m, c).pdf(x) for w, m, c in zip(*g, strict=True))


def _synthetic_labels(n=4000, seed=3):
    """Sector points labelled feasible inside two overlapping ellipsoids (a stand-in region)."""
    x = W.sample_points(n, seed=seed)
    a = np.sum(((x - [0.7, -0.1, 0.3]) / [0.35, 0.45, 0.4]) ** 2, axis=-1) < 1
    b = np.sum(((x - [0.55, 0.3, -0.2]) / [0.25, 0.25, 0.3]) ** 2, axis=-1) < 1
    return x, a | b


@pytest.fixture(scope="module")
def fitted():
    x, feasible = _synthetic_labels()
    ws, res = W.fit_workspace(x, feasible, n_components=(2, 4), n_init=1, pass_fraction=0.99,
                              info={"run": "t"})
    return ws, res, x, feasible


def test_box_eta_is_eq8_for_the_paper_box():
    assert W.BOX_ETA == pytest.approx(float(eta_of(1.9, 1.05, 0.26**2)), rel=1e-6)
    assert W.BOX_ETA == pytest.approx(0.0224, abs=1e-4)


def test_sample_points_fill_the_sector_and_are_prefix_stable():
    x = W.sample_points(20000, seed=0, z_range=(None, None))
    rho = np.linalg.norm(x, axis=-1)
    assert x.shape == (20000, 3)
    assert rho.min() >= W.REACH[0] and rho.max() <= W.REACH[1]
    assert np.max(np.arccos(x[:, 0] / rho)) <= W.HALF_ANGLE + 1e-12
    # Uniform in volume: rho^3 is uniform between the reach bounds cubed.
    u = (rho**3 - W.REACH[0] ** 3) / (W.REACH[1] ** 3 - W.REACH[0] ** 3)
    assert abs(u.mean() - 0.5) < 0.01 and abs(np.mean(u < 0.25) - 0.25) < 0.015
    assert x[:, 2].min() < -1.2  # the paper's whole cone reaches below the floor
    cut = W.sample_points(5000, seed=0)  # default: above the floor
    assert cut[:, 2].min() >= -0.75
    np.testing.assert_array_equal(W.sample_points(10, seed=0), cut[:10])
    np.testing.assert_array_equal(W.sample_points(2 * W.BLOCK + 7, seed=0)[:5000], cut)
    assert not np.array_equal(W.sample_points(10, seed=1), cut[:10])
    shifted = W.sample_points(10, seed=0, center=(0.0, 0.0, 1.0), z_range=(None, None))
    np.testing.assert_allclose(shifted - [0, 0, 1], x[:10])
    with pytest.raises(ValueError, match="z_range"):
        W.sample_points(10, z_range=(2.0, None))


def test_likelihood_matches_scipy_mixture(fitted):
    ws = fitted[0]
    x = fitted[2][:500]
    ref = _scipy_likelihood(ws, x)
    np.testing.assert_allclose(np.asarray(ws.likelihood(x)), ref, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(ws.log_likelihood(x)), np.log(ref), rtol=0,
                               atol=1e-5)
    # Also against mixture.log_prob (the EM's own density) and for a batch shape.
    np.testing.assert_allclose(np.asarray(ws.log_likelihood(x.reshape(5, 100, 3))),
                               np.asarray(mixture.log_prob(ws.gmm, x)).reshape(5, 100),
                               atol=1e-5)


def test_float64_likelihood_matches_scipy_tightly(x64):
    x, feasible = _synthetic_labels(1500, seed=4)
    ws, _ = W.fit_workspace(x, feasible, n_components=2, n_init=1)
    assert ws.dtype == jnp.float64 and ws.threshold.dtype == jnp.float64
    out = ws.likelihood(x[:300])
    assert out.dtype == jnp.float64
    np.testing.assert_allclose(np.asarray(out), _scipy_likelihood(ws, x[:300]), rtol=1e-10)
    # Autodiff (the interception's Newton steps) agrees with central differences.
    p = jnp.asarray([0.7, -0.1, 0.3])
    g = np.asarray(jax.grad(lambda q: ws.likelihood(q))(p))
    h = 1e-6
    fd = [(float(ws.likelihood(p + h * e)) - float(ws.likelihood(p - h * e))) / (2 * h)
          for e in np.eye(3)]
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-6 * np.max(np.abs(g)))


def test_fit_picks_lowest_bic_and_threshold_passes_99_percent(fitted):
    ws, res, x, feasible = fitted
    assert ws.n_components == res.n_components[int(np.argmin(res.bic))]
    passed = np.asarray(ws.is_tossable(x[feasible]))
    assert passed.mean() >= 0.99
    assert passed.mean() < 0.995  # delta is as high as the 99 % rule allows, not lower
    info = ws.info
    assert info["run"] == "t" and info["n_feasible"] == int(feasible.sum())
    assert 0 < info["delta_relative"] < 1
    assert float(ws.eta) == pytest.approx(W.BOX_ETA)


def test_threshold_for_is_the_largest_99_percent_value():
    ll = np.log(np.arange(1.0, 1001.0))[::-1]
    delta = W.threshold_for(ll, 0.99)
    assert np.sum(np.exp(ll) >= delta) == 990  # 11..1000 pass
    assert delta == pytest.approx(11.0, rel=1e-4) and delta < 11.0
    assert W.threshold_for(ll) == pytest.approx(6.0, rel=1e-4)  # default 99.5 %: 6..1000
    assert W.threshold_for(ll, 1.0) == pytest.approx(1.0, rel=1e-4)  # every point passes
    assert W.threshold_for(ll[:50], 0.99) == pytest.approx(951.0, rel=1e-4)  # floor(0.5) = 0
    with pytest.raises(ValueError, match="finite"):
        W.threshold_for([0.0, np.nan])


def test_is_tossable_jit_eager_vmap_agree(fitted):
    ws = fitted[0]
    x = W.sample_points(240, seed=9).reshape(4, 60, 3)
    eager = np.asarray(ws.is_tossable(x))
    assert eager.shape == (4, 60) and eager.any() and not eager.all()
    jitted = jax.jit(lambda w, p: w.is_tossable(p))
    np.testing.assert_array_equal(np.asarray(jitted(ws, x)), eager)
    np.testing.assert_array_equal(np.asarray(jax.vmap(ws.is_tossable)(x.reshape(-1, 3))),
                                  eager.reshape(-1))
    np.testing.assert_array_equal(
        np.asarray(jax.vmap(jax.vmap(ws.is_tossable))(x)), eager)
    single = np.asarray([bool(jitted(ws, p)) for p in x.reshape(-1, 3)[:20]])
    np.testing.assert_array_equal(single, eager.reshape(-1)[:20])
    # The same shapes do not recompile; a workspace with other values but the same
    # structure does not either.
    before = jitted._cache_size()
    jitted(ws._replace(threshold=ws.threshold * 2), x)
    assert jitted._cache_size() == before
    lik = np.asarray(jax.jit(lambda w, p: w.likelihood(p))(ws, x))
    np.testing.assert_array_equal(eager, lik >= float(ws.threshold) * (1 - 1e-6))


def test_non_finite_input_is_not_tossable_never_nan(fitted):
    ws = fitted[0]
    x = np.array([[np.nan, 0, 0], [0.7, np.inf, 0.3], [-np.inf, 0, 0], [0.7, -0.1, 0.3]])
    lik = np.asarray(ws.likelihood(x))
    ll = np.asarray(ws.log_likelihood(x))
    ok = np.asarray(ws.is_tossable(x))
    np.testing.assert_array_equal(lik[:3], 0.0)
    assert np.all(ll[:3] == -np.inf) and not ok[:3].any()
    assert np.isfinite(ll[3]) and lik[3] > 0 and ok[3]
    jitted = np.asarray(jax.jit(lambda w, p: w.likelihood(p))(ws, x))
    assert not np.isnan(jitted).any()
    far = np.asarray(ws.likelihood(np.array([1e30, 0.0, 0.0])))
    assert far == 0.0 and not np.asarray(ws.is_tossable([1e30, 0.0, 0.0]))
    with pytest.raises(ValueError, match="x"):
        ws.likelihood(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="x"):
        ws.is_tossable("abc")


def test_save_load_round_trip(fitted, tmp_path):
    ws = fitted[0]
    path = ws.save(tmp_path / "ws")
    assert path.name == "ws.npz"
    back = W.TossableWorkspace.load(path)
    for a, b in zip(jax.tree.leaves(ws), jax.tree.leaves(back), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert back.info == ws.info and back.n_components == ws.n_components
    x = fitted[2][:50]
    np.testing.assert_array_equal(np.asarray(back.likelihood(x)), np.asarray(ws.likelihood(x)))


def test_missing_and_corrupt_files_raise_naming_the_file(fitted, tmp_path):
    ws = fitted[0]
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        W.TossableWorkspace.load(tmp_path / "nope.npz")
    bad = tmp_path / "corrupt.npz"
    bad.write_bytes(b"not a zip file at all")
    with pytest.raises(ValueError, match="corrupt.npz"):
        W.TossableWorkspace.load(bad)
    gmm_only = mixture.save(tmp_path / "gmm_only.npz", ws.gmm)
    with pytest.raises(ValueError, match="gmm_only.npz.*missing"):
        W.TossableWorkspace.load(gmm_only)
    good = ws.save(tmp_path / "good.npz")
    with np.load(good) as f:
        arrays = dict(f)
    for name, change in (("wrong_format", {"meta": np.asarray(json.dumps({"format": "x"}))}),
                         ("bad_threshold", {"threshold": np.asarray(-1.0)}),
                         ("bad_gmm", {"weights": np.asarray(ws.gmm.weights) * 2})):
        np.savez(tmp_path / f"{name}.npz", **{**arrays, **change})
        with pytest.raises(ValueError, match=f"{name}.npz"):
            W.TossableWorkspace.load(tmp_path / f"{name}.npz")


def test_default_workspace_is_the_paper_box():
    ws = W.TossableWorkspace.default()
    assert float(ws.eta) == pytest.approx(W.BOX_ETA, rel=1e-6)
    assert ws.threshold > 0 and ws.n_components >= 1 and ws.info["fit"]["n_components"]
    assert W.TossableWorkspace.default() is ws  # cached
    ws.check_eta(W.BOX_ETA)
    with pytest.raises(ValueError, match="trained for eta"):
        ws.check_eta(0.1)
    # A point on the conveyor in front of the robot is tossable; one behind it is not.
    ok = np.asarray(ws.is_tossable(np.array([[0.6, 0.0, 0.25], [-1.0, 0.0, 0.25]])))
    assert ok.tolist() == [True, False]


class _StandIn:
    """A cheap labeller: feasible when x < 0.8; counts calls and rows."""

    def __init__(self):
        self.calls, self.rows = 0, []

    def __call__(self, x, eta):
        self.calls += 1
        self.rows.append(len(x))
        f = x[:, 0] < 0.8
        status = np.where(f, 0, int(release.ReleaseStatus.NO_FEASIBLE_VELOCITY))
        return release.ReleaseState(None, None, None, None, None, None, f,
                                    np.where(f, 0.01, 1.0) * eta, np.full(len(x), 7),
                                    status.astype(np.int32), None)


def test_label_resumes_from_chunk_files(tmp_path):
    x = W.sample_points(10, seed=2)
    lines = []
    f = _StandIn()
    first = W.label(x, 0.5, chunk_size=4, out_dir=tmp_path, tag="a", labeller=f,
                    progress=lines.append)
    assert f.calls == 3 and f.rows == [4, 4, 4]  # last chunk padded to 4 rows
    np.testing.assert_array_equal(first.feasible, x[:, 0] < 0.8)
    np.testing.assert_array_equal(first.status, np.where(x[:, 0] < 0.8, 0, 101))
    assert first.points.shape == (10, 3) and not first.heldout.any()
    assert any("points/s" in s and "to go" in s for s in lines)
    assert len(list(tmp_path.glob("chunk_*.npz"))) == 3
    again = W.label(x, 0.5, chunk_size=4, out_dir=tmp_path, tag="a", labeller=f,
                    progress=lines.append)
    assert f.calls == 3 and sum("reusing" in s for s in lines) == 3
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a, b)
    # A deleted chunk and a corrupt chunk are labelled again, and only those.
    files = sorted(tmp_path.glob("chunk_*.npz"))
    files[0].unlink()
    files[1].write_bytes(b"junk")
    W.label(x, 0.5, chunk_size=4, out_dir=tmp_path, tag="a", labeller=f, progress=None)
    assert f.calls == 5
    # Another solver tag or another eta reuses nothing; a longer run reuses the prefix.
    W.label(x, 0.5, chunk_size=4, out_dir=tmp_path, tag="b", labeller=f, progress=None)
    assert f.calls == 8
    longer = W.sample_points(14, seed=2)
    W.label(longer, 0.5, chunk_size=4, out_dir=tmp_path, tag="a", labeller=f, progress=None)
    assert f.calls == 10  # two new chunks (8-11, 12-13); 0-3, 4-7 reused


def test_labelled_set_split_and_files(tmp_path):
    x = W.sample_points(50, seed=1)
    data = W.split(W.label(x, 0.3, chunk_size=16, labeller=_StandIn(), progress=None), 0.2, 0)
    assert data.heldout.sum() == 10
    path = W.save_labels(tmp_path / "labels", data, {"k": 1})
    back, info = W.load_labels(path)
    assert info == {"k": 1} and back.eta == 0.3
    for a, b in zip(data, back, strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(FileNotFoundError, match="none.npz"):
        W.load_labels(tmp_path / "none.npz")


def test_labeller_agrees_with_single_release_solves():
    pts = np.array([[0.5, -0.11, 0.16], [0.81, 0.08, 0.27], [1.18, -0.52, 0.24]])
    data = W.label(pts, W.BOX_ETA, chunk_size=2, progress=None)
    singles = [release.solve_release(p, W.BOX_ETA, backend="jax") for p in pts]
    np.testing.assert_array_equal(data.feasible, [bool(s.feasible) for s in singles])
    np.testing.assert_array_equal(data.status, [int(s.status) for s in singles])
    np.testing.assert_allclose(data.landing_error, [float(s.landing_error) for s in singles],
                               rtol=1e-3, atol=1e-4)
    assert data.feasible.any() and not data.feasible.all()


def test_evaluate_and_roc_against_counts_and_sklearn(fitted):
    from sklearn.metrics import roc_auc_score

    ws, _, _, _ = fitted
    x, feasible = _synthetic_labels(3000, seed=11)  # fresh points: a held-out set
    m = W.evaluate(ws, x, feasible)
    pred = np.asarray(ws.is_tossable(x))
    assert m["recall"] == pytest.approx(np.sum(pred & feasible) / feasible.sum())
    assert m["precision"] == pytest.approx(np.sum(pred & feasible) / pred.sum())
    assert m["n"] == 3000 and m["n_feasible"] == int(feasible.sum())
    ll = np.asarray(ws.log_likelihood(x), np.float64)
    assert m["auc"] == pytest.approx(roc_auc_score(feasible, ll), abs=1e-12)
    fpr, tpr, thr = W.roc_curve(ll, feasible)
    assert (fpr[0], tpr[0], fpr[-1], tpr[-1]) == (0.0, 0.0, 1.0, 1.0)
    assert np.all(np.diff(fpr) >= 0) and np.all(np.diff(tpr) >= 0) and np.all(np.diff(thr) < 0)
    assert m["recall"] > 0.9 and m["auc"] > 0.95


def test_config_file_matches_module_defaults():
    import yaml

    from jaxtoss.resources import config_dir

    cfg = yaml.safe_load((config_dir() / "workspace.yaml").read_text())
    s = cfg["sampling"]
    assert tuple(s["reach"]) == W.REACH and tuple(s["center"]) == W.CENTER
    assert s["half_angle"] == pytest.approx(W.HALF_ANGLE, abs=1e-9)
    assert tuple(s["z_range"]) == W.Z_RANGE
    assert tuple(cfg["n_components"]) == W.N_COMPONENTS
    assert cfg["pass_fraction"] == W.PASS_FRACTION and cfg["eta"] is None
    o = cfg["object"]
    assert o["air_density"] * o["drag_coefficient"] * o["size"] ** 2 / (2 * o["mass"]) == (
        pytest.approx(W.BOX_ETA))
