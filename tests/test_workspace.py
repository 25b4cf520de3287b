"""Tossable workspace (Sec. 5): sampling, resumable labelling, Eq. 30 against scipy, delta_toss,
queries under jit/vmap, the pytree, files, bad input, validation metrics."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import multivariate_normal

from jaxtoss.flight.projectile import eta_of
from jaxtoss.learning import mixture
from jaxtoss.planning import release
from jaxtoss.planning import workspace as W


def key(seed):
    return jax.random.key(seed)


def _scipy_likelihood(ws, x):
    """Eq. 30 summed component by component with scipy, float64 parameters."""
    g = [np.asarray(a, np.float64) for a in ws.gmm]
    return sum(w * multivariate_normal(m, c).pdf(x) for w, m, c in zip(*g, strict=True))


def _synthetic_labels(n=4000, seed=3):
    """Sector points labelled feasible inside two overlapping ellipsoids (a stand-in region)."""
    x = W.sample_points(n, key=key(seed))
    a = np.sum(((x - [0.7, -0.1, 0.3]) / [0.35, 0.45, 0.4]) ** 2, axis=-1) < 1
    b = np.sum(((x - [0.55, 0.3, -0.2]) / [0.25, 0.25, 0.3]) ** 2, axis=-1) < 1
    return x, a | b


@pytest.fixture(scope="module")
def fitted():
    x, feasible = _synthetic_labels()
    ws, res = W.fit_workspace(x, feasible, key=key(0), n_components=(2, 4),
                              pass_fraction=0.99, info={"run": "t"})
    return ws, res, x, feasible


def test_box_eta_is_eq8_for_the_paper_box():
    assert W.BOX_ETA == pytest.approx(float(eta_of(1.9, 1.05, 0.26**2)), rel=1e-6)
    assert W.BOX_ETA == pytest.approx(0.0224, abs=1e-4)


def test_sample_points_fill_the_sector_and_are_prefix_stable():
    x = W.sample_points(20000, key=key(0), z_range=(None, None))
    rho = np.linalg.norm(x, axis=-1)
    assert x.shape == (20000, 3)
    assert rho.min() >= W.REACH[0] and rho.max() <= W.REACH[1]
    assert np.max(np.arccos(x[:, 0] / rho)) <= W.HALF_ANGLE + 1e-12
    # Uniform in volume: rho^3 is uniform between the reach bounds cubed.
    u = (rho**3 - W.REACH[0] ** 3) / (W.REACH[1] ** 3 - W.REACH[0] ** 3)
    assert abs(u.mean() - 0.5) < 0.01 and abs(np.mean(u < 0.25) - 0.25) < 0.015
    assert x[:, 2].min() < -1.2  # the paper's whole cone reaches below the floor
    cut = W.sample_points(5000, key=key(0))  # default: above the floor
    assert cut[:, 2].min() >= -0.75
    np.testing.assert_array_equal(W.sample_points(10, key=key(0)), cut[:10])
    np.testing.assert_array_equal(W.sample_points(2 * W.BLOCK + 7, key=key(0))[:5000], cut)
    assert not np.array_equal(W.sample_points(10, key=key(1)), cut[:10])
    shifted = W.sample_points(10, key=key(0), center=(0.0, 0.0, 1.0), z_range=(None, None))
    np.testing.assert_allclose(shifted - [0, 0, 1], x[:10])
    np.testing.assert_array_equal(W.sample_points(10, key=jax.random.PRNGKey(0)), cut[:10])
    with pytest.raises(ValueError, match="z_range"):
        W.sample_points(10, key=key(0), z_range=(2.0, None))
    with pytest.raises(TypeError, match="key"):
        W.sample_points(10, key=0)  # an int seed is refused: randomness enters as a key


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
    ws, _ = W.fit_workspace(x, feasible, key=key(0), n_components=2)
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
    x = W.sample_points(240, key=key(9)).reshape(4, 60, 3)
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
    jitted(ws.replace(threshold=ws.threshold * 2), x)
    assert jitted._cache_size() == before
    lik = np.asarray(jax.jit(lambda w, p: w.likelihood(p))(ws, x))
    np.testing.assert_array_equal(eager, lik >= float(ws.threshold) * (1 - 1e-6))


def test_workspace_is_a_registered_dataclass_pytree(fitted):
    ws = fitted[0]
    assert dataclasses.is_dataclass(ws) and not isinstance(ws, tuple)
    leaves, treedef = jax.tree.flatten(ws)
    assert len(leaves) == len(jax.tree.leaves(ws.gmm)) + len(jax.tree.leaves(ws.factors)) + 2
    assert not any(isinstance(a, str) for a in leaves)  # info_json is static metadata
    back = jax.tree.unflatten(treedef, leaves)
    assert back.info == ws.info and isinstance(back, W.TossableWorkspace)
    with pytest.raises(dataclasses.FrozenInstanceError):
        ws.threshold = 1.0
    x = np.array([[0.7, -0.1, 0.3], [0.55, 0.3, -0.2], [3.0, 0.0, 0.0]])
    eager = np.asarray(ws.log_likelihood(x))
    # jit argument, closed-over constant, vmap over points and over a stack of workspaces.
    as_arg = jax.jit(lambda w, p: w.log_likelihood(p))(ws, x)
    closed = jax.jit(lambda p: ws.log_likelihood(p))(x)
    np.testing.assert_allclose(as_arg, eager, rtol=1e-6)
    np.testing.assert_allclose(closed, eager, rtol=1e-6)
    per_point = jax.vmap(lambda w, p: w.log_likelihood(p), in_axes=(None, 0))(ws, x)
    np.testing.assert_allclose(per_point, eager, rtol=1e-6)
    stacked = jax.tree.map(lambda a, b: jnp.stack([a, b]), ws,
                           ws.replace(threshold=ws.threshold * 1e6))
    flags = jax.vmap(lambda w: w.is_tossable(x))(stacked)
    assert flags.shape == (2, 3)
    np.testing.assert_array_equal(flags[0], np.asarray(ws.is_tossable(x)))
    assert not np.asarray(flags[1]).any()  # an unreachable threshold
    # Other metadata is another static structure: another compilation, the same values.
    other = ws.replace(info={"note": "other"})
    assert other.info == {"note": "other"} and other.n_components == ws.n_components
    np.testing.assert_array_equal(np.asarray(other.log_likelihood(x)), eager)
    cast = ws.astype(jnp.float32)
    assert cast.dtype == jnp.float32 and cast.threshold.dtype == jnp.float32
    assert cast.info_json == ws.info_json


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


def test_save_load_round_trip(fitted, tmp_path, monkeypatch):
    ws = fitted[0]
    path = ws.save(tmp_path / "ws")
    assert path.name == "ws.npz"
    # The write is atomic: a save that fails half way leaves the previous file intact.
    before = path.read_bytes()

    def broken(f, **arrays):
        f.write(b"PK partial")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", broken)
    with pytest.raises(OSError, match="disk full"):
        ws.replace(info={"x": 1}).save(path)
    monkeypatch.undo()
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == [
        "ws.npz"]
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
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[:100])  # a zip cut short
    with pytest.raises(ValueError, match="truncated.npz"):
        W.TossableWorkspace.load(truncated)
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
    with pytest.raises(ValueError, match="eta"):
        W.TossableWorkspace.from_gmm(ws.gmm, 1.0, -0.1)
    with pytest.raises(ValueError, match="threshold"):
        W.TossableWorkspace.from_gmm(ws.gmm, 0.0, W.BOX_ETA)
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
    x = W.sample_points(10, key=key(2))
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
    longer = W.sample_points(14, key=key(2))
    W.label(longer, 0.5, chunk_size=4, out_dir=tmp_path, tag="a", labeller=f, progress=None)
    assert f.calls == 10  # two new chunks (8-11, 12-13); 0-3, 4-7 reused


def test_labelled_set_split_and_files(tmp_path):
    x = W.sample_points(50, key=key(1))
    labelled = W.label(x, 0.3, chunk_size=16, labeller=_StandIn(), progress=None)
    data = W.split(labelled, 0.2, key=key(0))
    assert data.heldout.sum() == 10
    np.testing.assert_array_equal(W.split(labelled, 0.2, key=key(0)).heldout, data.heldout)
    assert not np.array_equal(W.split(labelled, 0.2, key=key(1)).heldout, data.heldout)
    assert W.split(labelled, key=key(0)).heldout.sum() == round(W.HELDOUT_FRACTION * 50)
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
    # Ratios with nothing to count are None (JSON null), never NaN.
    one_class = W.evaluate(ws, x[:50], np.zeros(50, bool))
    assert one_class["recall"] is None and one_class["auc"] is None
    far = W.evaluate(ws, np.full((4, 3), 5.0), np.array([True, False, True, False]))
    assert far["precision"] is None and far["recall"] == 0.0
    json.dumps(far, allow_nan=False)


def test_settings_classes_validate_and_reach_hydra():
    from hydra import compose, initialize_config_module

    from jaxtoss import config

    cfg = W.WorkspaceConfig()
    assert cfg.sampling == W.SamplingConfig() and hash(cfg)
    assert cfg.n_components == W.N_COMPONENTS and cfg.pass_fraction == W.PASS_FRACTION
    with pytest.raises(ValueError, match="z_range"):
        W.SamplingConfig(z_range=(2.0, None))
    with pytest.raises(ValueError, match="reach"):
        W.SamplingConfig(reach=(1.0, 0.5))
    with pytest.raises(ValueError, match="pass_fraction"):
        W.WorkspaceConfig(pass_fraction=1.5)
    # The app's config is composed from the structured config: the YAML holds no sector.
    config.register()
    with initialize_config_module("jaxtoss.configs", version_base="1.3"):
        app = compose("workspace", overrides=["workspace.sampling.z_range=[null,null]",
                                              "workspace.n_components=[4,8]"])
    built = config.build(W.WorkspaceConfig, app.workspace, where="workspace")
    assert built.sampling.z_range == (None, None) and built.n_components == (4, 8)
    assert built.sampling.reach == W.REACH and built.chunk_size == W.CHUNK_SIZE
    assert "sampling" not in app and "pass_fraction" not in app


# --------------------------------------------------------------------------------------------
# The figures of experiments/make_workspace.py: what they draw is what the library computes.


@pytest.fixture(scope="module")
def app():
    import importlib.util
    import pathlib
    import sys

    root = pathlib.Path(__file__).resolve().parents[1]
    sys.path.insert(0, str(root / "experiments"))  # the app imports experiments/_common.py
    try:
        spec = importlib.util.spec_from_file_location("make_workspace",
                                                      root / "experiments" / "make_workspace.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(root / "experiments"))
    return module


@pytest.fixture(scope="module")
def labelled(fitted):
    ws, _, x, feasible = fitted
    data = W.LabelledSet(points=x, eta=W.BOX_ETA, feasible=feasible,
                         status=np.where(feasible, 0, 101).astype(np.int32),
                         landing_error=np.zeros(len(x)), iterations=np.zeros(len(x), np.int32),
                         heldout=np.zeros(len(x), bool), seconds=1.0)
    return ws, W.split(data, 0.25, key=key(3))


def _artist(ax, gid):
    found = [a for a in ax.get_children() if a.get_gid() == gid]
    assert len(found) == 1, gid
    return found[0]


def test_fig12_draws_the_labelled_samples(app, labelled):
    _ws, data = labelled
    fig, drawn = app.samples_figure(data, 500)
    ax = fig.axes[0]
    for name, mask in (("feasible", data.feasible[:500]), ("infeasible", ~data.feasible[:500])):
        pts = np.stack(_artist(ax, name)._offsets3d, -1)
        np.testing.assert_array_equal(pts, data.points[:500][mask])
        np.testing.assert_array_equal(drawn[name], pts)


def test_fig13_draws_the_marginal_mixture_of_scipy(app, labelled):
    ws, data = labelled
    fig, panels = app.contours_figure(ws, data)
    g = [np.asarray(a, np.float64) for a in ws.gmm]
    for panel, (top, bottom) in zip(panels, zip(fig.axes[0:3], fig.axes[3:6], strict=True),
                                    strict=True):
        a, b = panel["dims"]
        grid = np.stack([panel["grid_a"], panel["grid_b"]], -1)
        ref = sum(w * multivariate_normal(m[[a, b]], c[np.ix_([a, b], [a, b])]).pdf(grid)
                  for w, m, c in zip(*g, strict=True))
        np.testing.assert_allclose(panel["density"], ref, rtol=1e-4, atol=1e-6 * ref.max())
        cs = _artist(bottom, f"density{a}{b}")
        assert cs.levels[0] <= ref.min() and cs.levels[-1] >= ref.max()
        assert cs.levels[-2] < ref.max()  # the levels span the density, not another one
        pts = _artist(top, f"points{a}{b}").get_offsets()
        np.testing.assert_array_equal(np.asarray(pts), data.points[data.feasible][:, [a, b]])


def test_tray_plane_draws_eq30_and_delta(app, labelled):
    ws, data = labelled
    fig, drawn = app.tray_plane_figure(ws, data, 0.25)
    ax = fig.axes[0]
    grid = np.stack([drawn["grid_x"], drawn["grid_y"], np.full_like(drawn["grid_x"], 0.25)], -1)
    ref = _scipy_likelihood(ws, grid.reshape(-1, 3)).reshape(grid.shape[:2])
    np.testing.assert_allclose(drawn["likelihood"], ref, rtol=1e-4, atol=1e-7 * ref.max())
    assert list(_artist(ax, "threshold").levels) == pytest.approx([float(ws.threshold)])
    assert _artist(ax, "likelihood").levels[-1] >= ref.max()
    np.testing.assert_array_equal(_artist(ax, "conveyor").get_xdata(), [app.CONVEYOR_X] * 2)
    near = np.abs(data.points[:, 2] - 0.25) < app.TRAY_SLAB
    np.testing.assert_array_equal(_artist(ax, "feasible").get_offsets(),
                                  data.points[near & data.feasible, :2])


def test_roc_figure_draws_sklearn_curve_and_the_operating_point(app, labelled, tmp_path):
    from sklearn.metrics import roc_curve

    ws, data = labelled
    fig, _drawn = app.roc_figure(ws, data)
    ax = fig.axes[0]
    h = data.heldout
    scores = np.log(_scipy_likelihood(ws, data.points[h]))
    fpr, tpr, _ = roc_curve(data.feasible[h], scores, drop_intermediate=False)
    curve = _artist(ax, "roc").get_xydata()
    np.testing.assert_allclose(curve, np.stack([fpr, tpr], -1), atol=1e-12)
    pred = np.exp(scores) >= float(ws.threshold)
    y = data.feasible[h]
    point = _artist(ax, "delta").get_xydata()[0]
    assert point == pytest.approx([np.sum(pred & ~y) / np.sum(~y), np.sum(pred & y) / y.sum()],
                                  abs=1.0 / h.sum())
    # The app writes all four, through the shared save path.
    from omegaconf import OmegaConf

    fcfg = OmegaConf.create({"samples": "a.png", "contours": "b.png", "tray_plane": "c.png",
                             "roc": "d.png", "n_samples": 100, "tray_z": 0.25})
    written = app.figures(ws, data, fcfg, tmp_path, copy_to=tmp_path / "docs")
    assert [p.name for p in written] == ["a.png", "b.png", "c.png", "d.png"]
    assert sorted(p.name for p in (tmp_path / "docs").iterdir()) == ["a.png", "b.png", "c.png",
                                                                     "d.png"]


def test_shipped_model_has_decisive_labels():
    """``assets/tossable_workspace.npz`` (docs/workspace.md): decisive labels (under 2 %
    undecided), the held-out targets met, and the same region as the earlier model of the
    solver's labels alone (``assets/tossable_workspace_solver_only.npz``) on most of the
    sector: the labels differ mostly where that one's were undecided."""
    from jaxtoss.planning.workspace_model import TossableWorkspace
    from jaxtoss.resources import asset_path

    shipped = TossableWorkspace.default()
    solver_only = TossableWorkspace.load(asset_path("tossable_workspace_solver_only.npz"))
    info = shipped.info
    assert info["labelling"]["undecided_fraction"] < 0.02
    assert info["heldout"]["recall"] >= 0.99 and info["heldout"]["precision"] >= 0.9
    old = solver_only.info["labelling"]
    assert (old["statuses"]["NOT_CONVERGED"] + old["statuses"]["QP_FAILED"]) / old["n"] > 0.3
    assert float(shipped.eta) == pytest.approx(float(solver_only.eta), rel=1e-6)
    x = W.sample_points(20000, key=jax.random.key(7))
    a = np.asarray(shipped.is_tossable(x))
    b = np.asarray(solver_only.is_tossable(x))
    assert 0.15 < a.mean() < 0.35 and np.mean(a == b) > 0.95
