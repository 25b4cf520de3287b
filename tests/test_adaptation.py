"""Motion adaptation (``jaxtoss.motion.adaptation``): beta of Eq. 39, alpha of Eq. 41, Eq. 40.

The references are Eq. 39 and Eq. 41 written out in numpy; float32 unless a test says float64.
"""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtoss.motion import adaptation as ad
from jaxtoss.motion import ds

CFG = ad.AdaptationConfig()


def _float():
    """The default float dtype: float32, float64 under ``--x64``."""
    return jnp.result_type(float)

STANDBY = np.array([[0.35, 0.20, 0.80], [0.35, -0.20, 0.80]])
BOX_P = np.array([0.45, 0.0, 0.35])
BOX_W = 0.26


def beta_numpy(v_t, v_r, l_r, l_t, t_ff, v_des, beta_max=2.0, v_max=1.5):
    """Eq. 39 by hand, bounded by min(beta_max, v_max / |v_des|) and >= 0."""
    bound = min(beta_max, v_max / max(v_des)) if max(v_des) > 0 else beta_max
    gap = l_t - v_t * t_ff
    if gap <= 0:
        return bound, bound
    beta = (v_t / v_r) * abs(l_r / gap)
    return min(max(beta, 0.0), bound), bound


def alpha_logistic_numpy(x_t, v_t, x_i, a=100.0):
    return 1.0 / (1.0 + math.exp(-a * float(np.dot(x_i - x_t, v_t))))


def alpha_normalized_numpy(x_t, v_t, x_i, a=100.0, tol=0.07):
    d = x_i - x_t
    u = float(np.dot(d / np.linalg.norm(d), v_t))
    return 0.5 * (math.tanh(a * (u - tol)) + 1.0)


# ---------------------------------------------------------------------------------------------
# beta (Eq. 39)
# ---------------------------------------------------------------------------------------------


def test_config():
    assert (CFG.beta_max, CFG.beta_filter, CFG.min_target_speed) == (2.0, 0.1, 0.05)
    assert (CFG.alpha_form, CFG.alpha_steepness, CFG.alpha_tol) == ("normalized", 100.0, 0.07)
    hash(CFG)
    for bad in ({"alpha_form": "sigmoid"}, {"beta_max": 0.0}, {"beta_min": -0.1},
                {"beta_min": 3.0}, {"beta_filter": 0.0}, {"freeze_distance": float("nan")}):
        with pytest.raises(ValueError, match="AdaptationConfig"):
            ad.AdaptationConfig(**bad)


def test_beta_equals_eq39_by_hand():
    rng = np.random.default_rng(0)
    factor = jax.jit(ad.velocity_modulation_factor)
    clipped = inside = 0
    for _ in range(60):
        v_t = rng.uniform(0.1, 0.5)
        v_r = rng.uniform(0.2, 1.0)
        l_r = rng.uniform(0.05, 1.0)
        l_t = rng.uniform(0.2, 2.0)
        t_ff = rng.uniform(0.2, 0.6)
        v_des = rng.uniform(0.2, 1.3, size=2)
        want, bound = beta_numpy(v_t, v_r, l_r, l_t, t_ff, v_des)
        got, got_bound = factor(v_t, v_r, l_r, l_t, t_ff, v_des)
        np.testing.assert_allclose(got, want, rtol=1e-5)
        np.testing.assert_allclose(got_bound, bound, rtol=1e-6)
        clipped += want == bound
        inside += 0 < want < bound
    assert clipped > 5 and inside > 5  # both branches were exercised


def test_beta_bounds():
    f = ad.velocity_modulation_factor
    # fast target, slow robot: the formula wants 10, capped at beta_max = 2
    beta, bound = f(0.5, 0.1, 1.0, 1.0, 0.5, np.array([0.5, 0.5]))
    assert float(beta) == pytest.approx(2.0) and float(bound) == pytest.approx(2.0)
    # the fastest pad sets the speed bound: 1.5 / 1.2 = 1.25
    beta, bound = f(0.5, 0.1, 1.0, 1.0, 0.5, np.array([0.3, 1.2]))
    assert float(beta) == pytest.approx(1.25, rel=1e-6) and float(bound) == pytest.approx(1.25)
    # beta * |v_des| <= v_max
    assert float(beta) * 1.2 <= CFG.v_max * (1 + 1e-6)
    # zero desired speed: the bound is beta_max
    assert float(f(0.5, 0.1, 1.0, 1.0, 0.5, 0.0)[1]) == pytest.approx(2.0)
    # beta >= 0, and beta_min
    assert float(f(0.0, 0.5, 1.0, 1.0, 0.5, 0.5)[0]) == 0.0
    cfg = ad.AdaptationConfig(beta_min=0.5)
    assert float(f(0.0, 0.5, 1.0, 1.0, 0.5, 0.5, cfg)[0]) == pytest.approx(0.5)
    # the speed limit wins over beta_min
    cfg = ad.AdaptationConfig(beta_min=1.0, v_max=1.0)
    assert float(f(0.0, 0.5, 1.0, 1.0, 0.5, 2.0, cfg)[0]) == pytest.approx(0.5)


@pytest.mark.parametrize("args,want", [
    ((0.3, 0.6, 0.5, 0.10, 0.5, 0.8), "bound"),   # target late: L_t < v_t dt_ff
    ((0.3, 0.6, 0.5, 0.15, 0.5, 0.8), "bound"),   # L_t = v_t dt_ff exactly
    ((0.3, 0.0, 0.5, 1.00, 0.5, 0.8), "bound"),   # robot predicted still, path left
    ((0.3, 0.0, 0.0, 1.00, 0.5, 0.8), 1.0),       # robot still at the release
    ((0.3, 0.6, 0.0, 1.00, 0.5, 0.8), 0.0),       # at the release: the formula's 0
    ((0.0, 0.6, 0.5, 1.00, 0.5, 0.8), 0.0),       # target at rest: the formula's 0
    ((np.nan, 0.6, 0.5, 1.0, 0.5, 0.8), 1.0),     # non-finite: neutral
    ((0.3, 0.6, np.inf, 1.0, 0.5, 0.8), 1.0),
])
def test_beta_degenerate_cases(args, want):
    beta, bound = ad.velocity_modulation_factor(*args)
    assert np.isfinite(float(beta)) and np.isfinite(float(bound))
    expected = float(bound) if want == "bound" else want
    assert float(beta) == pytest.approx(expected, abs=1e-6)
    finite = np.all(np.isfinite(args))
    assert float(bound) == pytest.approx(min(2.0, 1.5 / 0.8) if finite else CFG.beta_max)


def _modulate(state, *, v_t=0.3, release_distance=1.0, released=False, freeze=False,
              cfg=CFG):
    return ad.velocity_modulation(state, v_t, 0.6, 0.8, 1.2, 0.4, np.array([0.7, 0.7]), cfg,
                                  release_distance=release_distance, released=released,
                                  freeze=freeze)


def test_velocity_modulation_filters_and_gates():
    raw, _ = beta_numpy(0.3, 0.6, 0.8, 1.2, 0.4, [0.7, 0.7])
    assert raw != pytest.approx(1.0)
    step = jax.jit(_modulate, static_argnames=("cfg",))
    state = ad.init_beta()
    want = 1.0
    for _ in range(30):
        out = step(state)
        want = 0.9 * want + 0.1 * raw  # the authors' low-pass, per 5 ms cycle
        assert bool(out.applied)
        np.testing.assert_allclose(out.beta, want, rtol=1e-5)
        np.testing.assert_allclose(out.raw, raw, rtol=1e-5)
        state = out.state
    assert abs(float(state.beta) - 1.0) > 0.5 * abs(raw - 1.0)
    # not applied: beta = 1 and the filter restarts from 1
    for kwargs in ({"v_t": 0.04}, {"released": True}, {"freeze": True},
                   {"release_distance": 0.05}):
        out = step(state, **kwargs)
        assert not bool(out.applied)
        assert float(out.beta) == 1.0 and float(out.state.beta) == 1.0
    # the freeze distance is an option: 0 never freezes
    out = step(state, release_distance=0.05, cfg=ad.AdaptationConfig(freeze_distance=0.0))
    assert bool(out.applied)
    # no filter
    out = step(ad.init_beta(), cfg=ad.AdaptationConfig(beta_filter=1.0))
    np.testing.assert_allclose(out.beta, raw, rtol=1e-5)
    # non-finite input
    out = ad.velocity_modulation(state, np.nan, 0.6, 0.8, 1.2, 0.4, 0.7)
    assert not bool(out.valid) and not bool(out.applied) and float(out.beta) == 1.0


# ---------------------------------------------------------------------------------------------
# alpha (Eq. 41) and the blended attractor (Eq. 40)
# ---------------------------------------------------------------------------------------------


def test_alpha_equals_eq41_by_hand():
    rng = np.random.default_rng(1)
    logistic = ad.AdaptationConfig(alpha_form="logistic")
    f_norm = jax.jit(ad.attractor_adaptation)
    f_log = jax.jit(functools.partial(ad.attractor_adaptation, cfg=logistic))
    for _ in range(40):
        x_t = np.array([0.75, rng.uniform(-0.5, 2.0), 0.25])
        x_i = np.array([0.75, rng.uniform(-0.5, 1.0), 0.25]) + rng.normal(scale=0.02, size=3)
        v_t = np.array([0.0, rng.uniform(-0.45, 0.45), 0.0]) + rng.normal(scale=0.01, size=3)
        np.testing.assert_allclose(f_norm(x_t, v_t, x_i), alpha_normalized_numpy(x_t, v_t, x_i),
                                   atol=2e-6)
        np.testing.assert_allclose(f_log(x_t, v_t, x_i), alpha_logistic_numpy(x_t, v_t, x_i),
                                   atol=2e-6)


@pytest.mark.parametrize("form", ["normalized", "logistic"])
def test_alpha_limits_and_tie(form):
    cfg = ad.AdaptationConfig(alpha_form=form)
    x_i = np.array([0.75, 0.3, 0.25])
    x_t = np.array([0.75, 2.0, 0.25])
    towards, away, across = np.array([0, -0.3, 0]), np.array([0, 0.3, 0]), np.array([0.3, 0, 0])
    assert float(ad.attractor_adaptation(x_t, towards, x_i, cfg)) > 0.999
    assert float(ad.attractor_adaptation(x_t, away, x_i, cfg)) < 1e-3
    # the tie: moving across (the paper's form; the normalised one with tol = 0) ...
    tie = ad.AdaptationConfig(alpha_form=form, alpha_tol=0.0)
    assert float(ad.attractor_adaptation(x_t, across, x_i, tie)) == pytest.approx(0.5, abs=1e-6)
    # ... and the normalised form's tie is an approach speed of tol
    if form == "normalized":
        v = np.array([0.0, -CFG.alpha_tol, 0.0])
        assert float(ad.attractor_adaptation(x_t, v, x_i, cfg)) == pytest.approx(0.5, abs=1e-5)
        # a stopped target retracts the robot fully
        assert float(ad.attractor_adaptation(x_t, np.zeros(3), x_i, cfg)) < 1e-5


def test_alpha_normalized_does_not_fade_near_the_intercept():
    """Why the normalised form is the default: 4 cm from the intercept at 0.10 m/s."""
    x_i = np.array([0.75, 0.3, 0.25])
    x_t = x_i + np.array([0.0, 0.04, 0.0])
    v = np.array([0.0, -0.10, 0.0])
    paper = float(ad.attractor_adaptation(x_t, v, x_i, ad.AdaptationConfig(alpha_form="logistic")))
    assert paper == pytest.approx(1.0 / (1.0 + math.exp(-0.4)), rel=1e-5)  # 0.6
    assert float(ad.attractor_adaptation(x_t, v, x_i)) > 0.997


def test_alpha_degenerate_input():
    x = np.array([0.75, 0.3, 0.25])
    for form in ("normalized", "logistic"):
        cfg = ad.AdaptationConfig(alpha_form=form)
        a = float(ad.attractor_adaptation(x, np.array([0, -0.3, 0]), x, cfg))  # at the intercept
        assert np.isfinite(a) and 0.0 <= a <= 1.0
        assert float(ad.attractor_adaptation(np.array([np.nan, 0, 0]), np.zeros(3), x, cfg)) == 0.0
        assert np.isfinite(float(ad.attractor_adaptation(x, np.zeros(3), x, cfg)))


def test_blend_attractor_is_eq40():
    x_d = np.array([[0.45, 0.13, 0.35], [0.45, -0.13, 0.35]])
    for alpha in (0.0, 0.3, 1.0):
        np.testing.assert_allclose(ad.blend_attractor(alpha, x_d, STANDBY),
                                   alpha * x_d + (1 - alpha) * STANDBY, atol=1e-7)
    r_d = ds.rotvec_to_matrix(np.array([0.0, 0.0, 0.6]))
    r_s = ds.rotvec_to_matrix(np.array([2.0, 0.0, 0.0]))
    np.testing.assert_allclose(ad.blend_rotation(1.0, r_d, r_s), r_d, atol=1e-6)
    np.testing.assert_allclose(ad.blend_rotation(0.0, r_d, r_s), r_s, atol=1e-6)
    half = ad.blend_rotation(0.5, r_d, r_s)
    np.testing.assert_allclose(np.linalg.norm(ds.rotation_error(r_s, half)),
                               0.5 * np.linalg.norm(ds.rotation_error(r_s, r_d)), rtol=1e-5)


def test_reach_ds_blends_its_attractors_by_eq40():
    eye = np.eye(3)
    rots = np.stack([eye, eye])
    g = ds.grasp_points(eye, BOX_P, BOX_W)
    pads = np.asarray(g.contact) + np.array([[0.0, 0.3, 0.3], [0.0, -0.3, 0.3]])
    reach = jax.jit(ds.reach_ds)
    ref = reach(pads, rots, eye, BOX_P, BOX_W)  # alpha = 1: the grasp attractors
    for alpha in (0.0, 0.3, 0.8):
        m = reach(pads, rots, eye, BOX_P, BOX_W, standby=STANDBY, alpha=alpha)
        stb_abs, stb_rel = ds.absolute_relative(STANDBY)
        np.testing.assert_allclose(m.abs_target, ad.blend_attractor(alpha, ref.abs_target, stb_abs),
                                   atol=1e-6)
        np.testing.assert_allclose(m.rel_target, ad.blend_attractor(alpha, ref.rel_target, stb_rel),
                                   atol=1e-6)


def test_alpha_zero_retracts_the_reach_to_standby():
    """A target that stops (alpha -> 0) sends the reaching pads back to standby."""
    eye = jnp.eye(3)
    alpha = ad.attractor_adaptation(np.array([0.75, 1.0, 0.25]), np.zeros(3),
                                    np.array([0.75, 0.3, 0.25]))
    assert float(alpha) < 1e-5
    g = ds.grasp_points(np.eye(3), BOX_P, BOX_W)
    pads0 = jnp.asarray(g.pregrasp, _float()) + jnp.asarray([0.0, 0.0, 0.1])
    rots0 = jnp.stack([eye, eye])
    dt = 0.005

    @jax.jit
    def path(pads, rots):
        def step(carry, _):
            pads, rots = carry
            out = ds.reach_ds(pads, rots, eye, jnp.asarray(BOX_P, _float()), BOX_W,
                              standby=jnp.asarray(STANDBY, _float()), alpha=alpha)
            return (pads + dt * out.linear, rots), pads
        return jax.lax.scan(step, (pads, rots), None, length=1200)[1]

    ps = np.asarray(path(pads0, rots0))
    d = np.linalg.norm(ps - STANDBY, axis=(1, 2))
    assert np.all(np.diff(d) <= 1e-6) and d[-1] < 1e-3


# ---------------------------------------------------------------------------------------------
# jit, vmap, float64
# ---------------------------------------------------------------------------------------------


def test_jit_vmap_and_float64(x64):
    rng = np.random.default_rng(2)
    n = 5
    args = [rng.uniform(0.1, 0.5, n), rng.uniform(0.2, 1.0, n), rng.uniform(0.05, 1.0, n),
            rng.uniform(0.2, 2.0, n), rng.uniform(0.2, 0.6, n), rng.uniform(0.2, 1.3, (n, 2))]
    args = [jnp.asarray(a, jnp.float64) for a in args]
    state = ad.BetaState(beta=jnp.ones(n, jnp.float64))
    batched = jax.jit(jax.vmap(ad.velocity_modulation))(state, *args)
    assert batched.beta.dtype == jnp.float64
    for i in range(n):
        one = ad.velocity_modulation(ad.init_beta(jnp.float64), *[a[i] for a in args])
        want, _ = beta_numpy(*[float(a[i]) for a in args[:5]], np.asarray(args[5][i]))
        np.testing.assert_allclose(one.raw, want, rtol=1e-12)
        np.testing.assert_allclose(batched.beta[i], one.beta, rtol=1e-12)
    x_t = jnp.asarray(rng.normal(size=(n, 3)), jnp.float64)
    v_t = jnp.asarray(rng.normal(scale=0.3, size=(n, 3)), jnp.float64)
    x_i = jnp.asarray(rng.normal(size=(n, 3)), jnp.float64)
    for form in ("normalized", "logistic"):
        cfg = ad.AdaptationConfig(alpha_form=form)
        f = functools.partial(ad.attractor_adaptation, cfg=cfg)
        batched = jax.jit(jax.vmap(f))(x_t, v_t, x_i)
        assert batched.dtype == jnp.float64
        ref = alpha_normalized_numpy if form == "normalized" else alpha_logistic_numpy
        for i in range(n):
            np.testing.assert_allclose(batched[i], f(x_t[i], v_t[i], x_i[i]), rtol=1e-12)
            np.testing.assert_allclose(batched[i], ref(np.asarray(x_t[i]), np.asarray(v_t[i]),
                                                       np.asarray(x_i[i])), atol=1e-12)
