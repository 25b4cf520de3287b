"""Tests of jaxtoss.learning.mixture against independent references.

References used only here: the ``gmr`` package (GMR, Eq. 9), scikit-learn's
``GaussianMixture`` (EM, BIC), scipy's ``multivariate_normal`` (densities) and central finite
differences (Jacobians).
"""

from __future__ import annotations

import pathlib

import gmr
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import multivariate_normal
from sklearn.mixture import GaussianMixture

from jaxtoss.learning import mixture as mx


def _random_gmm(seed: int, k: int, d: int, spread: float = 3.0):
    """A random well-conditioned GMM as float64 numpy arrays."""
    rng = np.random.default_rng(seed)
    means = rng.normal(size=(k, d)) * spread
    a = rng.normal(size=(k, d, d))
    cov = a @ np.swapaxes(a, -1, -2) * 0.3 + 0.2 * np.eye(d)
    w = rng.dirichlet(np.ones(k) * 2.0)
    return w, means, cov


def _jgmm(w, m, c):
    return mx.GMM(jnp.asarray(w), jnp.asarray(m), jnp.asarray(c))


@pytest.fixture(scope="module")
def synthetic():
    """A 4-component mixture in 3-D: train and held-out sets (float64 numpy)."""
    w, m, c = _random_gmm(3, 4, 3, spread=2.5)
    rng = np.random.default_rng(11)
    comp = rng.choice(4, size=6000, p=w)
    chol = np.linalg.cholesky(c)
    x = m[comp] + np.einsum("nij,nj->ni", chol[comp], rng.normal(size=(6000, 3)))
    return x[:4000], x[4000:]


# ----------------------------------------------------------------------------------------------
# Densities and sampling
# ----------------------------------------------------------------------------------------------


def test_log_prob_matches_scipy(x64):
    w, m, c = _random_gmm(0, 5, 4)
    x = np.random.default_rng(1).normal(size=(7, 4)) * 3
    ref = np.log(sum(w[k] * multivariate_normal(m[k], c[k]).pdf(x) for k in range(5)))
    got = np.asarray(mx.log_prob(_jgmm(w, m, c), x))
    np.testing.assert_allclose(got, ref, rtol=1e-12)
    resp = np.asarray(mx.responsibilities(_jgmm(w, m, c), x))
    ref_r = np.stack([w[k] * multivariate_normal(m[k], c[k]).pdf(x) for k in range(5)], -1)
    np.testing.assert_allclose(resp, ref_r / ref_r.sum(-1, keepdims=True), rtol=1e-10, atol=1e-14)


def test_log_prob_batched_shapes_and_far_points():
    w, m, c = _random_gmm(0, 5, 4)
    g = _jgmm(w.astype(np.float32), m.astype(np.float32), c.astype(np.float32))
    x = jnp.ones((2, 3, 4), jnp.float32) * 1e3  # raw densities underflow to 0 here
    lp = mx.log_prob(g, x)
    assert lp.shape == (2, 3) and lp.dtype == jnp.float32
    assert np.all(np.isfinite(np.asarray(lp)))


def test_sample_moments(x64):
    w, m, c = _random_gmm(2, 3, 3)
    x = np.asarray(mx.sample(_jgmm(w, m, c), jax.random.key(0), 200_000))
    assert x.shape == (200_000, 3) and x.dtype == np.float64
    mean = w @ m
    cov = sum(w[k] * (c[k] + np.outer(m[k] - mean, m[k] - mean)) for k in range(3))
    se = np.sqrt(np.diag(cov) / x.shape[0])
    assert np.all(np.abs(x.mean(0) - mean) < 5 * se)
    np.testing.assert_allclose(np.cov(x.T), cov, atol=0.03 * np.max(np.abs(cov)))


# ----------------------------------------------------------------------------------------------
# GMR (Eq. 9) and its Jacobian (Eq. 44-51)
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("in_dims", [(0, 1, 2, 3), (4, 0, 2), (2,)])
def test_regress_matches_gmr_package(x64, in_dims):
    w, m, c = _random_gmm(4, 6, 5)
    x = np.random.default_rng(5).normal(size=(50, len(in_dims))) * 2
    ref = gmr.GMM(6, priors=w, means=m, covariances=c).predict(np.asarray(in_dims), x)
    got = np.asarray(mx.regress(_jgmm(w, m, c), x, in_dims))
    assert got.shape == (50, 5 - len(in_dims))
    np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-9 * np.abs(ref).max())


def test_regress_float32_close_to_float64_and_finite_far_away():
    w, m, c = _random_gmm(4, 6, 5)
    with jax.enable_x64(True):
        x = np.concatenate([np.random.default_rng(5).normal(size=(20, 4)), np.full((1, 4), 40.0)])
        ref = np.asarray(mx.regress(_jgmm(w, m, c), x, (0, 1, 2, 3)))
    g32 = _jgmm(*(a.astype(np.float32) for a in (w, m, c)))
    got = mx.regress(g32, x.astype(np.float32), (0, 1, 2, 3))
    assert got.dtype == jnp.float32
    jac = mx.regress_jacobian_closed_form(g32, x.astype(np.float32), (0, 1, 2, 3))
    assert np.all(np.isfinite(np.asarray(jac)))
    np.testing.assert_allclose(np.asarray(got), ref, rtol=2e-3, atol=2e-3 * np.abs(ref).max())


def test_autodiff_jacobian_equals_closed_form_and_fd(x64):
    w, m, c = _random_gmm(6, 7, 6)
    model = mx.condition(_jgmm(w, m, c), (1, 3, 4, 0))
    x = np.random.default_rng(7).normal(size=(9, 4)) * 2
    auto = np.asarray(mx.regress_jacobian(model, x))
    closed = np.asarray(mx.regress_jacobian_closed_form(model, x))
    assert auto.shape == (9, 2, 4)
    np.testing.assert_allclose(closed, auto, rtol=1e-8, atol=1e-10 * np.abs(auto).max())
    eps = 1e-6
    fd = np.stack(
        [
            (np.asarray(mx.regress(model, x + eps * e))
             - np.asarray(mx.regress(model, x - eps * e))) / (2 * eps)
            for e in np.eye(4)
        ],
        axis=-1,
    )
    np.testing.assert_allclose(auto, fd, rtol=1e-5, atol=1e-7 * np.abs(fd).max())
    value, jac = mx.regress_with_jacobian(model, x)
    np.testing.assert_allclose(np.asarray(value), np.asarray(mx.regress(model, x)), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(jac), closed, rtol=1e-12)


def test_condition_gain_is_eq9(x64):
    """The precomputed S^k, c^k and conditional covariance equal the textbook formulas."""
    w, m, c = _random_gmm(8, 3, 5)
    i, o = [3, 1], [0, 2, 4]
    model = mx.condition(_jgmm(w, m, c), i)
    for k in range(3):
        s = c[k][np.ix_(o, i)] @ np.linalg.inv(c[k][np.ix_(i, i)])
        np.testing.assert_allclose(np.asarray(model.gain[k]), s, rtol=1e-10)
        np.testing.assert_allclose(np.asarray(model.offset[k]), m[k, o] - s @ m[k, i], rtol=1e-10)
        cc = c[k][np.ix_(o, o)] - s @ c[k][np.ix_(i, o)]
        np.testing.assert_allclose(np.asarray(model.cond_cov[k]), cc, rtol=1e-10)
    x = np.random.default_rng(0).normal(size=(4, 2))
    marg = mx.marginal(_jgmm(w, m, c), i)
    np.testing.assert_allclose(
        np.asarray(mx.input_log_prob(model, x)), np.asarray(mx.log_prob(marg, x)), rtol=1e-12
    )
    np.testing.assert_allclose(
        np.asarray(mx.input_responsibilities(model, x)),
        np.asarray(mx.responsibilities(marg, x)),
        rtol=1e-10,
    )


def test_jit_vmap_grad_agree_with_eager(x64):
    w, m, c = _random_gmm(9, 4, 4)
    g = _jgmm(w, m, c)
    x = np.random.default_rng(1).normal(size=(2, 3, 2))
    eager = np.asarray(mx.regress(g, x, (0, 2)))
    assert eager.shape == (2, 3, 2)
    jitted = jax.jit(lambda g, x: mx.regress(mx.condition(g, (0, 2)), x))(g, x)
    np.testing.assert_allclose(np.asarray(jitted), eager, rtol=1e-12)
    model = mx.condition(g, (0, 2))
    vm = jax.vmap(jax.vmap(lambda q: mx.regress(model, q)))(jnp.asarray(x))
    np.testing.assert_allclose(np.asarray(vm), eager, rtol=1e-12)
    # grad-of-vmap vs vmap-of-grad of a scalar of the regression
    def f(q):
        return jnp.sum(mx.regress(model, q) ** 2)

    xf = jnp.asarray(x.reshape(-1, 2))
    g1 = jax.grad(lambda xs: jnp.sum(jax.vmap(f)(xs)))(xf)
    g2 = jax.vmap(jax.grad(f))(xf)
    np.testing.assert_allclose(np.asarray(g1), np.asarray(g2), rtol=1e-12)
    j = np.asarray(mx.regress_jacobian(model, x))
    np.testing.assert_allclose(
        np.asarray(g2), np.einsum("no,noi->ni", 2 * eager.reshape(-1, 2), j.reshape(-1, 2, 2))
    )


def test_no_recompile_on_second_call():
    w, m, c = _random_gmm(9, 4, 4)
    model = mx.condition(_jgmm(*(a.astype(np.float32) for a in (w, m, c))), (0, 1))
    x = np.zeros((5, 2), np.float32)
    mx.regress(model, x)
    before = mx._regress._cache_size()
    mx.regress(model, x + 1)
    assert mx._regress._cache_size() == before


# ----------------------------------------------------------------------------------------------
# EM
# ----------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def fitted(synthetic):
    with jax.enable_x64(True):
        gmm, info = mx.fit(synthetic[0], 4, jax.random.key(0), config=mx.EMConfig(n_init=2))
        gmm = mx.GMM(*(np.asarray(a) for a in gmm))
        info = mx.FitInfo(*(np.asarray(a) for a in info))
    return gmm, info


def test_em_reaches_sklearn_heldout_loglik(synthetic, fitted):
    train, test = synthetic
    gmm, info = fitted
    em = mx.EMConfig()
    assert bool(info.converged) and 1 <= int(info.n_iter) <= em.max_iterations
    sk = GaussianMixture(4, tol=em.tol, reg_covar=em.reg_covar, random_state=0).fit(train)
    with jax.enable_x64(True):
        ours_test = float(jnp.mean(mx.log_prob(mx.GMM(*map(jnp.asarray, gmm)), test)))
        ours_train = float(jnp.mean(mx.log_prob(mx.GMM(*map(jnp.asarray, gmm)), train)))
    assert ours_test >= sk.score(test) - 5e-3
    np.testing.assert_allclose(float(info.log_likelihood), ours_train, rtol=1e-10)
    np.testing.assert_allclose(float(np.sum(gmm.weights)), 1.0, rtol=1e-12)


@pytest.fixture(scope="module")
def init4(synthetic):
    with jax.enable_x64(True):
        return mx.GMM(*(np.asarray(a) for a in mx.initialize(synthetic[0], 4, jax.random.key(3))))


def test_em_from_same_init_matches_sklearn_step_for_step(x64, synthetic, init4):
    """Same start, same criterion: same iterations and parameters (also checks chunking)."""
    train = synthetic[0]
    kw = {"tol": 1e-6, "reg_covar": 1e-6}
    em = mx.EMConfig(max_iterations=50, chunk_size=1000, **kw)  # 4 chunks
    gmm, info = mx.fit_from(train, init4, config=em)
    sk = GaussianMixture(
        4,
        init_params="random_from_data",
        weights_init=init4.weights,
        means_init=init4.means,
        precisions_init=np.linalg.inv(init4.covariances),
        random_state=0,
        max_iter=em.max_iterations,
        **kw,
    ).fit(train)
    assert int(info.n_iter) == sk.n_iter_
    np.testing.assert_allclose(float(info.log_likelihood), sk.score(train), rtol=1e-9)
    np.testing.assert_allclose(np.asarray(gmm.means), sk.means_, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(np.asarray(gmm.covariances), sk.covariances_, rtol=1e-6, atol=1e-8)


def test_em_max_iterations_and_float32(synthetic, fitted, init4):
    train = synthetic[0].astype(np.float32)
    gmm, info = mx.fit(train, 4, jax.random.key(0), config=mx.EMConfig(n_init=2))
    assert gmm.means.dtype == jnp.float32 and info.log_likelihood.dtype == jnp.float32
    np.testing.assert_allclose(float(info.log_likelihood), float(fitted[1].log_likelihood),
                               atol=1e-3)
    init32 = mx.GMM(*(a.astype(np.float32) for a in init4))
    _, info1 = mx.fit_from(train, init32, config=mx.EMConfig(max_iterations=1))
    assert int(info1.n_iter) == 1 and not bool(info1.converged)


def test_em_empty_components_stay_finite():
    # 3 distinct points repeated, 6 components: some components must end up empty.
    x = np.repeat(np.array([[0.0, 0.0], [5.0, 5.0], [0.0, 9.0]], np.float32), 30, axis=0)
    gmm, info = mx.fit(x, 6, jax.random.key(1),
                       config=mx.EMConfig(max_iterations=20, chunk_size=32))
    for a in gmm:
        assert np.all(np.isfinite(np.asarray(a)))
    assert np.isfinite(float(info.log_likelihood))
    np.testing.assert_allclose(float(jnp.sum(gmm.weights)), 1.0, rtol=1e-5)


def test_sample_weights_equal_repeated_rows(x64, synthetic, init4):
    train = synthetic[0]
    rep = np.ones(len(train))
    rep[:800] = 2.0
    a, ia = mx.fit_from(train, init4, sample_weight=rep)
    b, ib = mx.fit_from(np.concatenate([train, train[:800]]), init4)
    assert int(ia.n_iter) == int(ib.n_iter)
    np.testing.assert_allclose(np.asarray(a.means), np.asarray(b.means), rtol=1e-8)
    np.testing.assert_allclose(float(ia.log_likelihood), float(ib.log_likelihood), rtol=1e-10)


# ----------------------------------------------------------------------------------------------
# BIC
# ----------------------------------------------------------------------------------------------


def test_select_bic_picks_true_k_and_matches_sklearn_bic(x64):
    w, m, c = _random_gmm(12, 3, 2, spread=6.0)
    rng = np.random.default_rng(2)
    comp = rng.choice(3, size=1500, p=w)
    x = m[comp] + np.einsum("nij,nj->ni", np.linalg.cholesky(c)[comp], rng.normal(size=(1500, 2)))
    best, res = mx.select_bic(x, [2, 3, 4], jax.random.key(0),
                              config=mx.EMConfig(max_iterations=100))
    assert res.n_components[res.best_index] == 3 and best.means.shape == (3, 2)
    assert res.bic.shape == (3,) and len(res.gmms) == 3
    for k, g, b in zip(res.n_components, res.gmms, res.bic, strict=True):
        sk = GaussianMixture(k)
        sk.weights_, sk.means_, sk.covariances_ = (np.asarray(a) for a in g)
        sk.precisions_cholesky_ = np.linalg.cholesky(np.linalg.inv(sk.covariances_))
        np.testing.assert_allclose(b, sk.bic(x), rtol=1e-9)
        np.testing.assert_allclose(float(mx.bic(g, x)), sk.bic(x), rtol=1e-9)


# ----------------------------------------------------------------------------------------------
# Files and bad input
# ----------------------------------------------------------------------------------------------


def test_save_load_round_trip(tmp_path, x64):
    g = _jgmm(*_random_gmm(1, 3, 4))
    path = mx.save(tmp_path / "model", g)
    assert path.name == "model.npz"
    back = mx.load(path)
    for a, b in zip(g, back, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def _write(path: pathlib.Path, **arrays):
    np.savez(path, **arrays)
    return path


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda d: d.pop("covariances"), "missing key"),
        (lambda d: d.update(means=d["means"][:, :2]), "bad shapes"),
        (lambda d: d.update(weights=d["weights"] * 0.5), "sum to 1"),
        (lambda d: d["means"].__setitem__((0, 0), np.nan), "non-finite"),
        (lambda d: d["covariances"].__setitem__(0, -np.eye(4)), "positive-definite"),
        (lambda d: d["covariances"].__setitem__((1, 0, 1), 50.0), "not symmetric"),
    ],
)
def test_load_corrupt_files_name_file_and_problem(tmp_path, change, message):
    w, m, c = _random_gmm(1, 3, 4)
    arrays = {"weights": w, "means": m, "covariances": c}
    change(arrays)
    path = _write(tmp_path / "bad.npz", **arrays)
    with pytest.raises(ValueError, match=message) as err:
        mx.load(path)
    assert str(path) in str(err.value)


def test_load_missing_and_garbage_files(tmp_path):
    missing = tmp_path / "nope.npz"
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        mx.load(missing)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"this is not a zip file")
    with pytest.raises(ValueError, match="not a readable") as err:
        mx.load(garbage)
    assert str(garbage) in str(err.value)


def test_bad_input_errors_name_the_argument():
    g = _jgmm(*(a.astype(np.float32) for a in _random_gmm(1, 3, 4)))
    key = jax.random.key(0)
    bad_data = np.ones((10, 2))
    bad_data[3, 1] = np.nan
    cases = [
        (lambda: mx.fit(bad_data, 2, key), "data"),
        (lambda: mx.fit(np.ones(10), 2, key), "data"),
        (lambda: mx.fit(np.ones((5, 2)), 6, key), "n_components"),
        (lambda: mx.EMConfig(max_iterations=0), "max_iterations"),
        (lambda: mx.EMConfig(kmeans_iterations=-1), "kmeans_iterations"),
        (lambda: mx.EMConfig(tol=-1.0), "tol"),
        (lambda: mx.EMConfig(reg_covar=float("nan")), "reg_covar"),
        (lambda: mx.fit(np.ones((5, 2)), 2, key, sample_weight=np.ones(4)), "sample_weight"),
        (lambda: mx.fit_from(np.ones((5, 3)), g), "data"),
        (lambda: mx.log_prob(g, np.ones((2, 3))), "x"),
        (lambda: mx.regress(g, np.ones((2, 3)), (0, 1)), "x_in"),
        (lambda: mx.regress(g, np.ones((2, 2)), (0, 0)), "in_dims"),
        (lambda: mx.regress(g, np.ones((2, 2)), (0, 7)), "in_dims"),
        (lambda: mx.condition(g, (0, 1, 2, 3)), "in_dims"),
        (lambda: mx.regress(g, np.ones((2, 2))), "in_dims"),
        (lambda: mx.regress(mx.condition(g, (0, 1)), np.ones((2, 2)), (0, 1)), "in_dims"),
        (lambda: mx.select_bic(np.ones((5, 2)), [], key), "candidates"),
    ]
    for fn, name in cases:
        with pytest.raises(ValueError, match=name):
            fn()
    # Wrong types are TypeErrors, naming the argument.
    with pytest.raises(TypeError, match="gmm"):
        mx.log_prob(g[:2], np.ones((2, 4)))
    with pytest.raises(TypeError, match="config"):
        mx.fit(np.ones((5, 2)), 2, key, config={"max_iterations": 3})


def test_em_settings_reach_hydra_from_the_code():
    """Group ``mixture`` is EMConfig itself (no YAML copy): defaults, overrides, refusals."""
    from hydra import compose, initialize_config_module

    from jaxtoss import config

    config.register()
    with initialize_config_module("jaxtoss.configs", version_base="1.3"):
        plain = compose("throwing_map")
        tuned = compose("throwing_map", overrides=["mixture.max_iterations=7",
                                                   "mixture.kmeans_iterations=3"])
        with pytest.raises(Exception, match="max_iter"):
            compose("throwing_map", overrides=["mixture.max_iter=7"])  # the old spelling
    assert config.build(mx.EMConfig, plain.mixture) == mx.EMConfig()
    assert config.build(mx.EMConfig, tuned.mixture) == mx.EMConfig(max_iterations=7,
                                                                    kmeans_iterations=3)
    with pytest.raises(ValueError, match="mixture: tol"):
        config.build(mx.EMConfig, {**plain.mixture, "tol": -1.0}, where="mixture")


def test_all_names_exist():
    for name in mx.__all__:
        assert hasattr(mx, name), name
