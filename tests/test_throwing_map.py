"""Inverse throwing map: shipped model accuracy on fresh shooting solutions, Jacobians against
finite differences and the closed-form GMR chain, jit/vmap, refine, domain flags, files."""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtoss._precision import dot_precisions
from jaxtoss.flight import projectile, shooting
from jaxtoss.learning import mixture
from jaxtoss.learning import throwing_map as T
from jaxtoss.learning import throwing_map_queries as TM
from jaxtoss.resources import asset_path

CONE = 5 * math.pi / 12


def domain_points(n, seed=0, eta_high=0.3):
    """Relative landing points in the trained domain: reach 0.05-2.5 m, cone 5 pi/12 about +x."""
    rng = np.random.default_rng(seed)
    reach = rng.uniform(0.05, 2.5, n)
    a = np.arccos(rng.uniform(math.cos(CONE), 1.0, n))
    b = rng.uniform(0, 2 * np.pi, n)
    d = np.stack([np.cos(a), np.sin(a) * np.cos(b), np.sin(a) * np.sin(b)], -1)
    return (reach[:, None] * d).astype(np.float32), rng.uniform(0.0, eta_high, n).astype(
        np.float32)


@pytest.fixture(scope="module")
def solved():
    """One min_speed_release call: 200 fresh test points + 3 x 600 tiny-training rows."""
    x_test, e_test = domain_points(200, seed=11)
    x_tr, _ = domain_points(600, seed=12)
    etas = np.array([0.0, 0.15, 0.3], np.float32)
    x_hi = np.array([[0.3, 0.1, 0.98]], np.float32)  # a high target: elevation 72 deg
    x_all = np.concatenate([x_test, x_hi, np.tile(x_tr, (3, 1))])
    e_all = np.concatenate([e_test, [0.1], np.repeat(etas, len(x_tr))]).astype(np.float32)
    out = shooting.min_speed_release(x_all, e_all)
    assert bool(np.all(out.converged))
    v = np.asarray(out.velocity)
    return {"x_test": x_test, "e_test": e_test, "v_test": v[:200], "x_hi": x_hi,
            "e_hi": e_all[200:201], "v_hi": v[200:201], "x_tr": x_all[201:], "e_tr": e_all[201:],
            "v_tr": v[201:]}


@pytest.fixture(scope="module")
def tiny(solved):
    tm, _ = T.train(solved["x_tr"], solved["e_tr"], solved["v_tr"], jax.random.key(0),
                    n_components=8, eta_range=(0.0, 0.3), reach_range=(0.05, 2.5),
                    cone_half_angle=CONE, info={"note": "tiny test model"})
    return tm


@pytest.fixture(scope="module")
def shipped():
    return T.ThrowingMap.default()


# ---- the shipped model ----------------------------------------------------------------------


def test_shipped_asset_metadata(shipped):
    path = asset_path("throwing_map.npz")
    assert path.stat().st_size < 1_000_000
    lo, hi = shipped.eta_range
    assert lo <= 0.0 and hi >= 0.2
    assert shipped.parameterisation in T.PARAMETERISATIONS
    info = shipped.info
    assert info["final"]["heldout"]["velocity_rmse"] <= 0.03
    assert "train_config" in info and "per_eta" in info
    assert shipped.reach_range[0] <= 0.05 + 1e-6 and shipped.reach_range[1] >= 2.5 - 1e-6


def test_shipped_accuracy_on_fresh_points(shipped, solved):
    x, e, v = solved["x_test"], solved["e_test"], solved["v_test"]
    pred = np.asarray(shipped.predict(x, e))
    rmse = float(np.sqrt(np.mean(np.sum((pred - v) ** 2, -1))))
    assert rmse <= 0.03
    _, d = T.landing_errors(x, e, pred)
    assert np.mean(d <= 0.05) >= 0.99
    # The exact solutions land on their targets: the error above is the map's.
    _, d_true = T.landing_errors(x, e, v)
    assert np.max(d_true) < 1e-3


# ---- Jacobians ------------------------------------------------------------------------------


def test_jacobian_matches_central_differences(shipped, x64):
    tm = shipped.astype(jnp.float64)
    x, e = domain_points(12, seed=5)
    x, e = x.astype(np.float64), e.astype(np.float64)
    jac = np.asarray(tm.jacobian(x, e))
    h = 1e-6
    fd = np.stack([(np.asarray(tm.predict(x + h * np.eye(3)[j], e))
                    - np.asarray(tm.predict(x - h * np.eye(3)[j], e))) / (2 * h)
                   for j in range(3)], -1)
    np.testing.assert_allclose(jac, fd, rtol=1e-6, atol=1e-6 * np.abs(fd).max())


def random_map(parameterisation, k=5, seed=0):
    """A map from a random (valid) GMM: enough for algebra checks, no EM to compile."""
    d_in, d_out = T._N_IN[parameterisation], T._N_OUT[parameterisation]
    d = d_in + d_out
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(k, d, d)) * 0.5
    cov = a @ np.swapaxes(a, -1, -2) + 0.2 * np.eye(d)
    gmm = mixture.GMM(jnp.asarray(rng.dirichlet(np.ones(k))), jnp.asarray(rng.normal(size=(k, d))),
                      jnp.asarray(cov))
    scaling = (rng.uniform(-0.5, 0.5, d_in), rng.uniform(0.3, 1.0, d_in),
               rng.uniform(-0.1, 0.1, d_out), rng.uniform(0.05, 0.3, d_out))
    if parameterisation == "planar":
        scaling[2][:] = (0.6, 3.0)  # theta, speed
    return T.ThrowingMap.from_gmm(gmm, parameterisation, scaling, eta_range=(0.0, 0.3),
                                  reach_range=(0.05, 2.5), cone_half_angle=CONE)


@pytest.mark.parametrize("parameterisation", T.PARAMETERISATIONS)
def test_jacobian_closed_form_chain_and_autodiff(parameterisation, x64):
    tm = random_map(parameterisation)
    x, e = domain_points(4, seed=6)
    x, e = x.astype(np.float64), e.astype(np.float64)
    jac = np.asarray(tm.jacobian(x, e))
    # 1. autodiff through the whole composition (mixture.regress, no closed form).
    auto = np.asarray(jax.vmap(jax.jacfwd(lambda x, e: T._predict_one(tm, x, e)))(x, e))
    np.testing.assert_allclose(jac, auto, rtol=1e-9, atol=1e-9)
    # 2. by hand: features -> standardise -> mixture's closed-form GMR Jacobian (Eq. 44-51)
    #    -> unstandardise -> velocity.
    def f(x, e):
        return T._features_one(parameterisation, x, e)

    def dec(x, y):
        return T._decode_one(parameterisation, x, y)

    feats = np.asarray(jax.vmap(f)(x, e))
    jf = np.asarray(jax.vmap(jax.jacfwd(f))(x, e))
    zin = (feats - np.asarray(tm.in_loc)) / np.asarray(tm.in_scale)
    jg = np.asarray(mixture.regress_jacobian_closed_form(tm.gmr, zin))
    y = np.asarray(mixture.regress(tm.gmr, zin)) * np.asarray(tm.out_scale) + np.asarray(
        tm.out_loc)
    jy = np.asarray(tm.out_scale)[:, None] * jg / np.asarray(tm.in_scale)[None, :]
    jdx = np.asarray(jax.vmap(jax.jacfwd(dec, 0))(x, y))
    jdy = np.asarray(jax.vmap(jax.jacfwd(dec, 1))(x, y))
    np.testing.assert_allclose(jac, jdx + jdy @ jy @ jf, rtol=1e-9, atol=1e-9)
    # ...and the predicted velocity is the decoded regression.
    np.testing.assert_allclose(tm.predict(x, e), jax.vmap(dec)(x, y), rtol=1e-12)


def test_fused_gmr_kernel_equals_mixture(tiny):
    z = np.random.default_rng(0).normal(size=(20, 2)).astype(np.float32)
    v_ref, j_ref = mixture.regress_with_jacobian(tiny.gmr, z)
    v, j = jax.vmap(lambda z: T._gmr_value_jac(tiny.gmr, z))(jnp.asarray(z))
    np.testing.assert_allclose(v, v_ref, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(j, j_ref, rtol=1e-4, atol=1e-4)


def _far_points():
    """Out-of-domain queries: far, behind, too close, too far, too steep, below, extreme."""
    return np.array([[100.0, 0, 0], [-1, 0, 0], [0.01, 0, 0], [3, 0, 0], [0.3, 0, 1.5],
                     [0, 0, -2.0], [1e4, 1e4, 1e4]], np.float32)


def test_product_kernel_float32_accuracy_against_float64(shipped):
    """The batched product kernel (gmr_products) in float32 against the single-point kernel in
    float64, on 2048 domain points. Tolerances (float32): velocity 1e-5 m/s, Jacobian 1e-5 of
    each point's largest entry (measured 1.4e-6 m/s and 3.7e-6; the single-point kernel in
    float32: 1.4e-6 and 1.8e-6)."""
    x, e = domain_points(2048, seed=21)
    assert len(x) >= TM.PRODUCT_MIN_BATCH
    with jax.enable_x64(True):
        tm64 = shipped.astype(jnp.float64)
        v64, j64 = (np.asarray(a) for a in TM._predict_jac_single(
            tm64, jnp.asarray(x, jnp.float64), jnp.asarray(e, jnp.float64)))
        # In float64 both kernels agree to round-off.
        v, j = TM._predict_jac_products(tm64, x.astype(np.float64), e.astype(np.float64))
        np.testing.assert_allclose(v, v64, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(j, j64, rtol=1e-10, atol=1e-10 * np.abs(j64).max())
    tm32 = shipped.astype(jnp.float32)
    v, j = (np.asarray(a, np.float64) for a in TM._predict_jac_products(tm32, x, e))
    assert np.abs(v - v64).max() <= 1e-5
    assert np.max(np.abs(j - j64).max((1, 2)) / np.abs(j64).max((1, 2))) <= 1e-5


@pytest.mark.parametrize("parameterisation", T.PARAMETERISATIONS)
def test_product_kernel_equals_single_point_kernel(parameterisation, x64):
    """Every parameterisation, broadcast leading shapes, value-only and with the Jacobian,
    in and out of the domain: the product path equals the vmapped single-point one."""
    tm = random_map(parameterisation, k=7, seed=3)
    x, _ = domain_points(8 * TM.PRODUCT_MIN_BATCH - 6, seed=22)
    x = np.concatenate([x, _far_points()[:-1]]).reshape(8, -1, 3).astype(np.float64)
    e = np.linspace(0.0, 0.3, x.shape[1])  # (n,), broadcast against x (8, n, 3)
    v0, j0 = TM._predict_jac_single(tm, jnp.asarray(x), jnp.asarray(e))
    v, j = TM._predict_jac_products(tm, jnp.asarray(x), jnp.asarray(e))
    assert v.shape == (8, x.shape[1], 3) and j.shape == (8, x.shape[1], 3, 3)
    np.testing.assert_allclose(v, v0, rtol=1e-10, atol=1e-10)
    # (NaN where the single-point kernel has NaN: straight down, r = 0, for "planar"; same place.)
    np.testing.assert_allclose(j, j0, rtol=1e-9, atol=1e-9 * np.nanmax(np.abs(j0)))
    vp = jax.jit(TM._over_queries_products, static_argnums=3)(tm, jnp.asarray(x),
                                                               jnp.asarray(e), False)
    vs = TM._over_queries(T._predict_one, tm, jnp.asarray(x), jnp.broadcast_to(e, x.shape[:-1]))
    np.testing.assert_allclose(vp, vs, rtol=1e-10, atol=1e-10)


def test_product_kernel_out_of_domain_like_single_point(shipped):
    """Out of the domain (float32): the same finite extrapolations, and NaN exactly where the
    single-point kernel gives NaN (an extreme point; the eager fronts raise there, ``query``
    gives inf)."""
    x, e = domain_points(TM.PRODUCT_MIN_BATCH, seed=23)
    far = _far_points()
    x, e = np.concatenate([x, far]), np.concatenate([e, np.full(len(far), 0.1, np.float32)])
    v0, j0 = (np.asarray(a) for a in TM._predict_jac_single(shipped, x, e))
    v, j = (np.asarray(a) for a in TM._predict_jac_products(shipped, x, e))
    np.testing.assert_array_equal(np.isnan(v), np.isnan(v0))
    np.testing.assert_array_equal(np.isnan(j), np.isnan(j0))
    ok = np.isfinite(v0).all(-1)
    assert ok[:-1].all()
    # In the domain as in the float64 test; far out (100 m) both float32 kernels are 1e-5
    # relative off float64 (7.6e-4 m/s), so there 1e-4 relative.
    n = len(x) - len(far)
    np.testing.assert_allclose(v[:n], v0[:n], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(v[ok], v0[ok], rtol=1e-4, atol=1e-5)
    scale = np.abs(j0[ok]).max((1, 2), keepdims=True)
    np.testing.assert_array_less(np.abs(j[ok] - j0[ok]) / scale, 1e-4)


def test_product_kernel_dispatch_and_precision(monkeypatch):
    """On an accelerator, from PRODUCT_MIN_BATCH queries on, the product kernel runs
    (coefficients and the batch's product), below it and on the CPU the single-point kernel
    (one (K,) x (K, 9) product per query); every product traced at HIGHEST, also under a
    caller's default precision."""
    from jax import lax

    tm = random_map("similarity", k=5, seed=4)
    x, e = domain_points(TM.PRODUCT_MIN_BATCH, seed=24)

    def precisions(n):
        with jax.default_matmul_precision("default"):
            return dot_precisions(jax.make_jaxpr(tm.predict_and_jacobian)(x[:n], e[:n]))

    on_cpu = precisions(TM.PRODUCT_MIN_BATCH)
    # The choice is made when tracing: clear the trace caches around the pretend backend.
    monkeypatch.setattr(TM.jax, "default_backend", lambda: "gpu")
    jax.clear_caches()
    try:
        single, batched = precisions(TM.PRODUCT_MIN_BATCH - 1), precisions(TM.PRODUCT_MIN_BATCH)
    finally:
        monkeypatch.undo()
        jax.clear_caches()
    assert len(single) == len(on_cpu) == 1 and len(batched) >= 3
    assert all(p == (lax.Precision.HIGHEST, lax.Precision.HIGHEST)
               for p in single + batched + on_cpu)


# ---- jit, vmap, dtypes ----------------------------------------------------------------------


def test_jit_vmap_and_broadcasting_agree(shipped):
    x, e = domain_points(7, seed=7)
    v_eager, j_eager = shipped.predict_and_jacobian(x, e)
    v_jit, j_jit = jax.jit(lambda tm, x, e: tm.predict_and_jacobian(x, e))(shipped, x, e)
    v_vmap = jax.vmap(shipped.predict)(x, e)
    j_vmap = jax.vmap(shipped.jacobian)(x, e)
    np.testing.assert_allclose(v_jit, v_eager, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(j_jit, j_eager, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(v_vmap, v_eager, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(j_vmap, j_eager, rtol=1e-5, atol=1e-5)
    # eta broadcasts; a single point gives shape (3,) and (3, 3).
    assert shipped.predict(x.reshape(7, 1, 3), e[:3]).shape == (7, 3, 3)
    assert shipped.jacobian(x[0], e[0]).shape == (3, 3)
    np.testing.assert_allclose(shipped.predict(x[2], e[2]), v_eager[2], rtol=1e-6)


def test_dtypes_and_no_recompile(shipped, x64):
    x, e = domain_points(4, seed=8)
    assert shipped.predict(x, e).dtype == jnp.float32 or shipped.dtype == jnp.float64
    tm64 = shipped.astype(jnp.float64)
    assert tm64.predict(x.astype(np.float64), e.astype(np.float64)).dtype == jnp.float64
    tm32 = shipped.astype(jnp.float32)
    f = jax.jit(lambda x, e: tm32.predict_and_jacobian(x, e))
    assert f(x, e)[1].dtype == jnp.float32
    f(x + 0.01, e)
    assert f._cache_size() == 1


# ---- refine ---------------------------------------------------------------------------------


def test_refine_lands_within_1mm(shipped, solved):
    x, e, v = solved["x_test"][:63], solved["e_test"][:63], solved["v_test"][:63]
    v0 = np.asarray(shipped.predict(x, e))
    # Perturbed starts (3 % speed, some direction error) so that the test can fail, and one
    # high target (elevation 72 deg) from a start too slow to reach its plane at all.
    rng = np.random.default_rng(9)
    v_bad = v0 * (1 + 0.03 * rng.uniform(-1, 1, (len(x), 1))) + 0.02 * rng.normal(size=v0.shape)
    x_hi, e_hi, v_hi = solved["x_hi"], solved["e_hi"], 0.8 * solved["v_hi"]
    xs = np.concatenate([x[:32], x[32:], x_hi])
    es = np.concatenate([e[:32], e[32:], e_hi])
    starts = np.concatenate([v0[:32], v_bad[32:], v_hi])
    _, d_start = T.landing_errors(xs, es, starts)
    assert np.median(d_start[32:]) > 5e-3 and not np.isfinite(d_start[-1])
    res = jax.jit(T.refine, static_argnames=("max_iterations",))(xs, es, starts,
                                                                 max_iterations=4)
    lnd = projectile.landing(np.zeros(3, np.float32), res.velocity, es, xs[:, 2])
    d = np.linalg.norm(np.asarray(lnd.position) - xs, axis=-1)
    assert bool(np.all(res.converged))
    assert np.all(d <= 1e-3)
    np.testing.assert_allclose(res.landing_error, d, atol=1e-6)
    # The correction is small: the refined predictions stay near the exact solutions.
    assert np.max(np.linalg.norm(np.asarray(res.velocity[:32]) - v[:32], axis=-1)) < 0.05


def test_refine_budget_and_early_stop(shipped, solved):
    x, e = solved["x_test"][:8], solved["e_test"][:8]
    v0 = np.asarray(shipped.predict(x, e)) * 1.02
    # No budget: the start comes back, with its own landing error.
    same = T.refine(x, e, v0, max_iterations=0)
    np.testing.assert_array_equal(same.velocity, v0)
    np.testing.assert_allclose(same.landing_error, T.landing_errors(x, e, v0)[1], rtol=1e-5,
                               atol=1e-6)
    # A loose tolerance the starts already meet: nothing to do, nothing changes.
    loose = T.refine(x, e, v0, tol=10.0)
    assert bool(np.all(loose.converged))
    np.testing.assert_array_equal(loose.velocity, v0)
    # Broadcasting: one target, three starting velocities.
    three = T.refine(x[0], e[0], v0[0] * np.array([[1.0], [1.01], [0.99]], np.float32))
    assert three.velocity.shape == (3, 3) and three.landing_error.shape == (3,)
    with pytest.raises(ValueError, match="max_iterations"):
        T.refine(x, e, v0, max_iterations=-1)


# ---- domain and errors ----------------------------------------------------------------------


def test_in_domain_flags(shipped):
    e_hi = shipped.eta_range[1]
    pts = np.array([[1.0, 0.1, 0.2],     # inside
                    [-1.0, 0.0, 0.0],    # behind: outside the cone
                    [0.01, 0.0, 0.0],    # too close
                    [3.0, 0.0, 0.0],     # too far
                    [0.3, 0.0, 1.5],     # too steep (elevation 79 deg)
                    [np.nan, 0.0, 0.0]], np.float32)
    eta = np.array([0.1, 0.1, 0.1, 0.1, 0.1, 0.1], np.float32)
    expect = [True, False, False, False, False, False]
    np.testing.assert_array_equal(shipped.in_domain(pts, eta), expect)
    v, ok = jax.jit(shipped.query)(pts, eta)
    np.testing.assert_array_equal(ok, expect)
    # Out of the domain: the (finite) extrapolation; non-finite input: inf, never NaN.
    assert np.all(np.isfinite(v[:5])) and np.all(np.isposinf(v[5]))
    _, ok = shipped.query(pts[:1], np.array([e_hi + 0.05], np.float32))
    assert not bool(ok[0])
    _, ok = shipped.query(pts[:1], np.array([-0.01], np.float32))
    assert not bool(ok[0])
    _, ok = shipped.query(pts[:1], np.array([np.inf], np.float32))
    assert not bool(ok[0])


def test_eta_range_check(shipped):
    lo, hi = shipped.eta_range
    tol = T.DOMAIN_TOL * max(1.0, abs(hi))
    eta = np.array([lo, hi, hi + 0.5 * tol, hi + 3 * tol, lo - 3 * tol, np.nan, np.inf])
    np.testing.assert_array_equal(shipped.eta_in_range(eta),
                                  [True, True, True, False, False, False, False])
    assert bool(jax.jit(shipped.eta_in_range)(0.5 * (lo + hi)))
    shipped.check_eta(np.array([lo, hi]))
    with pytest.raises(ValueError, match="eta: values must lie in the trained range"):
        shipped.check_eta(hi + 3 * tol)
    with pytest.raises(ValueError, match="eta.*non-finite"):
        shipped.check_eta(np.nan)
    # in_domain and the eager checks use the same rule.
    good = np.array([1.0, 0.1, 0.2], np.float32)
    np.testing.assert_array_equal(shipped.in_domain(good, eta.astype(np.float32)),
                                  shipped.eta_in_range(eta.astype(np.float32)))


def test_eager_errors_name_the_argument(shipped):
    good = np.array([1.0, 0.1, 0.2], np.float32)
    with pytest.raises(ValueError, match="eta"):
        shipped.predict(good, shipped.eta_range[1] + 0.1)
    with pytest.raises(ValueError, match="eta"):
        shipped.jacobian(good, -0.05)
    with pytest.raises(ValueError, match="relative_landing.*outside the trained domain"):
        shipped.predict(np.array([-1.0, 0.0, 0.0]), 0.1)
    with pytest.raises(ValueError, match="relative_landing.*outside the trained domain"):
        shipped.predict_and_jacobian(np.array([[1.0, 0, 0], [0.01, 0, 0]]), 0.1)
    with pytest.raises(ValueError, match="relative_landing.*non-finite"):
        shipped.predict(np.array([np.nan, 0.0, 0.0]), 0.1)
    with pytest.raises(ValueError, match="eta.*non-finite"):
        shipped.predict(good, np.nan)
    with pytest.raises(ValueError, match="relative_landing.*shape"):
        shipped.predict(np.ones(2), 0.1)
    # Inside jit nothing raises: values come back, flags via query.
    v = jax.jit(shipped.predict)(np.array([-1.0, 0.0, 0.0]), 0.1)
    assert v.shape == (3,)


# ---- files ----------------------------------------------------------------------------------


def test_save_load_round_trip(tiny, tmp_path):
    path = tiny.save(tmp_path / "map")
    assert path.name == "map.npz"
    back = T.ThrowingMap.load(path)
    x, e = domain_points(9, seed=10)
    np.testing.assert_allclose(back.predict(x, e), tiny.predict(x, e), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(back.jacobian(x, e), tiny.jacobian(x, e), rtol=1e-4, atol=1e-4)
    assert back.info == tiny.info == {"note": "tiny test model"}
    assert (back.eta_range, back.reach_range, back.cone_half_angle, back.parameterisation) == (
        tiny.eta_range, tiny.reach_range, tiny.cone_half_angle, tiny.parameterisation)
    assert back.n_components == 8


def test_missing_and_corrupt_files(tiny, tmp_path):
    missing = tmp_path / "nope.npz"
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        T.ThrowingMap.load(missing)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"this is not a zip file")
    with pytest.raises(ValueError, match="junk.npz.*not a readable"):
        T.ThrowingMap.load(junk)
    good = tiny.save(tmp_path / "good.npz")
    with np.load(good) as f:
        arrays = {k: f[k] for k in f.files}
    cases = {
        "no_meta": ({k: v for k, v in arrays.items() if k != "meta"}, "missing key.*meta"),
        "no_cov": ({k: v for k, v in arrays.items() if k != "covariances"}, "covariances"),
        "bad_json": ({**arrays, "meta": np.asarray("{not json")}, "bad meta"),
        "bad_format": ({**arrays, "meta": np.asarray(json.dumps({"format": "x"}))}, "format"),
        "nan_mean": ({**arrays, "means": arrays["means"] * np.nan}, "non-finite"),
        "bad_scale": ({**arrays, "in_scale": arrays["in_scale"][:1]}, "in_scale"),
    }
    for name, (content, pattern) in cases.items():
        p = tmp_path / f"{name}.npz"
        np.savez(p, **content)
        with pytest.raises(ValueError, match=f"{name}.npz"):
            T.ThrowingMap.load(p)
        with pytest.raises(ValueError, match=pattern):
            T.ThrowingMap.load(p)


def test_gmm_rebuilt_from_the_regression(tiny):
    again = T.ThrowingMap.from_gmm(tiny.gmm(), tiny.parameterisation,
                                   (tiny.in_loc, tiny.in_scale, tiny.out_loc, tiny.out_scale),
                                   eta_range=tiny.eta_range, reach_range=tiny.reach_range,
                                   cone_half_angle=tiny.cone_half_angle)
    x, e = domain_points(5, seed=13)
    np.testing.assert_allclose(again.predict(x, e), tiny.predict(x, e), rtol=1e-4, atol=1e-4)


# ---- training ------------------------------------------------------------------------------


def test_tiny_training_all_parameterisations(solved, tiny):
    x, e, v = solved["x_test"], solved["e_test"], solved["v_test"]
    m = T.evaluate(tiny, x, e, v)
    assert m["velocity_rmse"] < 0.1 and m["landing_within_0.10"] > 0.9
    assert m["n"] == 200 and set(m) >= {"landing_error_p99", "landing_unreached"}
    for p in ("planar", "cartesian"):
        tm, res = T.train(solved["x_tr"], solved["e_tr"], solved["v_tr"], jax.random.key(0),
                          parameterisation=p, n_components=8)
        assert tm.parameterisation == p and res.n_components == (8,)
        assert tm.reach_range[0] >= 0.05 and tm.eta_range == pytest.approx((0.0, 0.3))  # data
        # Trained on 3 values of eta, the (r, z, eta) and (x, y, z, eta) inputs do not
        # interpolate in eta; (alpha, eta rho) does (eta rho is continuous in the data).
        other = T.metrics(T.predict_chunked(tm, x, e), v)["velocity_rmse"]
        assert m["velocity_rmse"] < 0.2 * other
    with pytest.raises(ValueError, match="parameterisation"):
        T.train(x, e, v, jax.random.key(0), parameterisation="polar")


# ---- the training app's figures -------------------------------------------------------------


@pytest.fixture(scope="module")
def app():
    """experiments/train_throwing_map.py as a module (it imports experiments/_common.py)."""
    import importlib.util
    import pathlib
    import sys

    root = pathlib.Path(__file__).resolve().parents[1] / "experiments"
    sys.path.insert(0, str(root))
    try:
        spec = importlib.util.spec_from_file_location("train_throwing_map",
                                                      root / "train_throwing_map.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(root))
    return module


def _by_gid(ax, gid):
    return [a for a in (*ax.get_lines(), *ax.patches, *ax.collections) if a.get_gid() == gid]


def test_figures_draw_what_the_library_computes(app, tiny, solved, tmp_path):
    x, e, v = solved["x_test"], solved["e_test"], solved["v_test"]
    rows = (x, e, v)
    pred = T.predict_chunked(tiny, x, e)
    err, dist = T.landing_errors(x, e, pred)
    truth = T.landing_errors(x, e, v)
    # Fig. 7: the histograms count exactly the velocity errors of the predictions.
    fig = app.fig7(pred, v)
    for i, ax in enumerate(fig.axes[:3]):
        bars = _by_gid(ax, f"error {'xyz'[i]}")
        counts, _ = np.histogram(pred[:, i] - v[:, i], bins=app.HIST_BINS)
        np.testing.assert_array_equal([b.get_height() for b in bars], counts)
    # Fig. 8: the distribution drawn is that of the landing distances of the predictions.
    fig = app.fig8((err, dist), truth)
    (line,) = _by_gid(fig.axes[2], "GMR distance")
    np.testing.assert_array_equal(line.get_xdata(), np.sort(dist))
    np.testing.assert_allclose(line.get_ydata(), np.arange(1, len(dist) + 1) / len(dist))
    # Fig. 5(b): the GMR curves are the map's speeds along z = 0, the dots the dataset's.
    fig = app.fig5(tiny, rows, np.random.default_rng(0))
    ax = fig.axes[-1]
    etas = np.unique(e)
    for eta in (etas[0], etas[len(etas) // 2], etas[-1]):
        (gmr,) = _by_gid(ax, f"GMR {eta:.6g}")
        q = np.stack([gmr.get_xdata(), 0 * gmr.get_xdata(), 0 * gmr.get_xdata()], -1)
        np.testing.assert_allclose(gmr.get_ydata(),
                                   np.linalg.norm(tiny.predict(q.astype(np.float32), eta), axis=-1),
                                   rtol=1e-6)
        (dots,) = _by_gid(ax, f"physics {eta:.6g}")
        sel = (e == eta) & (np.abs(x[:, 2]) < app.FIG5_PLANE_BAND)
        np.testing.assert_allclose(dots.get_ydata(), np.linalg.norm(v[sel], axis=-1))
    # Fig. 9: the physics flights are the library's trajectories of the exact solutions and
    # end on their targets (checked with projectile.landing, independent of the drawing).
    fig = app.fig9(tiny, rows, np.random.default_rng(1))
    ax = fig.axes[0]
    drawn = [ln for ln in ax.get_lines() if str(ln.get_gid()).endswith("physics")]
    assert len(drawn) == app.FIG9_TRAJECTORIES
    for ln in drawn:
        xs, ys, zs = ln.get_data_3d()
        end = np.array([xs[-1], ys[-1], zs[-1]])
        start_v = np.array([xs[1] - xs[0], ys[1] - ys[0], zs[1] - zs[0]])
        assert np.linalg.norm(start_v) > 0
        k = np.argmin(np.linalg.norm(x - end, axis=-1))  # the target it was aimed at
        assert np.linalg.norm(end - x[k]) < 2e-3
    paths = app.figures(tiny, rows, pred, (err, dist), truth, tmp_path)
    assert [p.name for p in paths] == ["fig5_planar_parameters.png", "fig7_velocity_errors.png",
                                       "fig8_landing_errors.png", "fig9_trajectories.png"]
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in paths)
