"""Task-space DS of the dual-arm coordination (``jaxtoss.motion.ds``, Eq. 31 and [4]).

Tolerances: float32 unless a test says float64 (``x64`` fixture); the release accuracy asked of
the toss DS is the motion issue's (5 mm, 3 %, 3 degrees at the closest approach).
"""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtoss.motion import ds

CFG = ds.DSConfig()


def _float():
    """The default float dtype: float32, float64 under ``--x64``."""
    return jnp.result_type(float)

EYE = np.eye(3)

# The paper's scene: standby pads (reference/motion.md), the 0.26 m box, a toss of 1.2 m/s.
STANDBY = np.array([[0.35, 0.20, 0.80], [0.35, -0.20, 0.80]])
# Tool z (into the box at the grasp) pointing down and inwards: R_x(+135 deg) for the left pad,
# R_x(-135 deg) for the right one, in the tool-frame convention of jaxtoss.robot.grasp.
STANDBY_R = np.stack([
    np.asarray(ds.rotvec_to_matrix(np.array([math.radians(135.0), 0.0, 0.0]))),
    np.asarray(ds.rotvec_to_matrix(np.array([-math.radians(135.0), 0.0, 0.0]))),
])
BOX_P = np.array([0.45, 0.0, 0.35])
BOX_W = 0.26
X_R = np.array([0.68, 0.0, 0.45])
V_R = 1.2 * np.array([1.0, 0.0, 0.5]) / math.sqrt(1.25)


# Jitted kernels for the checks (eager dispatch is slow); test_jit_equals_eager compares them.
_toss_jit = jax.jit(ds.toss_ds, static_argnames=("cfg",))
_reach_jit = jax.jit(ds.reach_ds, static_argnames=("cfg",))
_retract_jit = jax.jit(ds.retract_ds, static_argnames=("cfg",))


def _rk4(f, x, dt):
    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


@functools.partial(jax.jit, static_argnames=("n", "method", "cfg", "ramp"))
def _toss_path(x0, x_r, v_r, r0, r_r, dt, *, n, method, cfg=CFG, ramp=False):
    """Integrate the toss DS (position and orientation); returns positions, velocities,
    rotations, the DS outputs along the path."""

    def step(carry, _):
        x, r, speed = carry
        spd = speed if ramp else None
        out = ds.toss_ds(x, r, x_r, v_r, r_r, cfg, speed=spd)

        def f(y):
            return ds.toss_ds(y, r, x_r, v_r, r_r, cfg, speed=spd).linear

        x_next = _rk4(f, x, dt) if method == "rk4" else x + dt * out.linear
        r_next = ds.rotvec_to_matrix(dt * out.angular) @ r
        speed_next = 0.9 * speed + 0.1 * jnp.linalg.norm(v_r)
        return (x_next, r_next, speed_next), (x, r, out)

    start = (x0, r0, jnp.asarray(CFG.contact_speed, x0.dtype))
    _, (xs, rs, outs) = jax.lax.scan(step, start, None, length=n)
    return xs, rs, outs


def _closest_approach(xs, point):
    """Closest point of the polyline ``xs`` to ``point``: (distance, point, segment index)."""
    xs = np.asarray(xs, float)
    a, b = xs[:-1], xs[1:]
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", point - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab),
                                                                   1e-300), 0.0, 1.0)
    p = a + t[:, None] * ab
    d = np.linalg.norm(p - point, axis=1)
    i = int(np.argmin(d))
    return float(d[i]), p[i], i


def _release_errors(xs, x_r, v_r, cfg=CFG, speed=None):
    """Closest approach to the release position and the DS velocity there vs v_r."""
    dist, p, i = _closest_approach(xs, x_r)
    v = np.asarray(_toss_jit(p, EYE, x_r, v_r, EYE, cfg, speed=speed).linear, float)
    speed_err = abs(np.linalg.norm(v) / np.linalg.norm(v_r) - 1.0)
    cos = np.dot(v, v_r) / (np.linalg.norm(v) * np.linalg.norm(v_r))
    angle = math.degrees(math.acos(min(1.0, max(-1.0, cos))))
    return dist, speed_err, angle, i


def _all_finite(tree):
    leaves = jax.tree_util.tree_leaves(tree)
    return all(np.all(np.isfinite(np.asarray(leaf, float))) for leaf in leaves)


# ---------------------------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------------------------


def test_config_defaults_are_the_authors():
    assert (CFG.abs_position_gain, CFG.abs_orientation_gain) == (1.5, 1.0)
    assert (CFG.rel_position_gain, CFG.rel_orientation_gain) == (2.0, 1.0)
    assert (CFG.v_max, CFG.w_max, CFG.reach_speed, CFG.contact_speed) == (1.15, 4.0, 0.85, 0.45)
    assert (CFG.rho, CFG.toss_backoff, CFG.toss_stop, CFG.toss_gain) == (0.12, 0.4, 0.2, 4.0)
    assert (CFG.tube_radius, CFG.stop_range, CFG.tube_slope, CFG.stop_slope) == (
        0.05, 0.02, 300.0, 150.0)
    hash(CFG)  # static under jit


@pytest.mark.parametrize("changes", [
    {"v_max": -1.0}, {"rho": 0.0}, {"lookahead": float("nan")}, {"orientation_sync": -1.0},
    {"contact_speed": 1.0}, {"toss_hold": 0.3}, {"pass_radius": 0.06},
])
def test_config_rejects_bad_values(changes):
    with pytest.raises(ValueError, match="DSConfig"):
        ds.DSConfig(**changes)


# ---------------------------------------------------------------------------------------------
# Rotations, absolute / relative coordinates
# ---------------------------------------------------------------------------------------------


def test_rotation_maps_round_trip():
    rng = np.random.default_rng(0)
    axes = rng.normal(size=(40, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([[0.0, 1e-8, 1e-4, 1e-2, math.pi - 1e-3],
                             rng.uniform(0, math.pi - 1e-2, 35)])
    vecs = axes * angles[:, None]
    rs = jax.jit(jax.vmap(ds.rotvec_to_matrix))(vecs)
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", rs, rs), np.broadcast_to(EYE, rs.shape),
                               atol=2e-6)
    np.testing.assert_allclose(jax.jit(jax.vmap(ds.matrix_to_rotvec))(rs), vecs, atol=2e-5)
    q = jax.jit(jax.vmap(ds.matrix_to_quat))(rs)
    assert np.all(np.asarray(q)[:, 0] >= 0)
    np.testing.assert_allclose(jax.jit(jax.vmap(ds.quat_to_matrix))(q), rs, atol=2e-6)
    # exactly pi: either of the two opposite vectors
    r_pi = ds.rotvec_to_matrix(np.array([0.0, math.pi, 0.0]))
    v = np.asarray(ds.matrix_to_rotvec(r_pi))
    np.testing.assert_allclose(np.abs(v), [0.0, math.pi, 0.0], atol=1e-3)
    # quaternion convention (w, x, y, z): 90 deg about z
    np.testing.assert_allclose(ds.quat_to_matrix(np.array([math.cos(math.pi / 4), 0, 0,
                                                           math.sin(math.pi / 4)])),
                               [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-6)


def test_orientation_ds_converges_and_saturates():
    r0 = ds.rotvec_to_matrix(np.array([0.4, -1.2, 2.0]))  # 135 deg away
    r_des = ds.rotvec_to_matrix(np.array([0.0, 0.3, 0.0]))
    dt, gain = 0.005, 3.0

    @jax.jit
    def path(r):
        def step(r, _):
            w = ds.orientation_ds(r, r_des, gain, CFG.w_max)
            err = jnp.linalg.norm(ds.rotation_error(r, r_des))
            return ds.rotvec_to_matrix(dt * w) @ r, (err, jnp.linalg.norm(w))
        return jax.lax.scan(step, r, None, length=600)[1]

    errs, speeds = map(np.asarray, path(r0))
    assert speeds.max() <= CFG.w_max * (1 + 1e-6)
    assert speeds[0] > 0.99 * CFG.w_max  # saturated at the start
    assert np.all(np.diff(errs) <= 1e-6)
    assert errs[-1] < 1e-3
    np.testing.assert_allclose(errs[0], np.linalg.norm(ds.rotation_error(r0, r_des)), rtol=1e-6)


def test_slerp_endpoints_and_midpoint():
    r0 = ds.rotvec_to_matrix(np.array([0.1, 0.2, 0.3]))
    r1 = ds.rotvec_to_matrix(np.array([-0.5, 0.9, 0.2]))
    np.testing.assert_allclose(ds.slerp(r0, r1, 0.0), r0, atol=1e-6)
    np.testing.assert_allclose(ds.slerp(r0, r1, 1.0), r1, atol=1e-6)
    mid = ds.slerp(r0, r1, 0.5)
    a0 = np.linalg.norm(ds.rotation_error(r0, mid))
    a1 = np.linalg.norm(ds.rotation_error(mid, r1))
    np.testing.assert_allclose(a0, a1, rtol=1e-4)
    np.testing.assert_allclose(a0 + a1, np.linalg.norm(ds.rotation_error(r0, r1)), rtol=1e-4)


def test_absolute_relative_round_trip():
    pads = np.array([[0.4, 0.13, 0.3], [0.5, -0.12, 0.4]])
    x_abs, x_rel = ds.absolute_relative(pads)
    np.testing.assert_allclose(x_abs, pads.mean(0), atol=1e-7)
    np.testing.assert_allclose(x_rel, pads[1] - pads[0], atol=1e-7)
    np.testing.assert_allclose(ds.from_absolute_relative(x_abs, x_rel), pads, atol=1e-7)
    rots = np.stack([np.asarray(ds.rotvec_to_matrix(np.array([0.3, -0.2, 1.0]))),
                     np.asarray(ds.rotvec_to_matrix(np.array([-0.7, 0.4, 0.1])))])
    r_abs, r_rel = ds.absolute_relative_rotation(rots)
    np.testing.assert_allclose(r_rel, rots[0].T @ rots[1], atol=1e-6)
    np.testing.assert_allclose(r_abs, ds.slerp(rots[0], rots[1], 0.5), atol=1e-6)
    np.testing.assert_allclose(ds.from_absolute_relative_rotation(r_abs, r_rel), rots, atol=1e-5)


# ---------------------------------------------------------------------------------------------
# Linear DS
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("method,dt", [("euler", 0.005), ("rk4", 0.005)])
@pytest.mark.parametrize("v_min", [0.0, 0.45])
def test_linear_ds_converges_monotonically(method, dt, v_min):
    rng = np.random.default_rng(1)
    target = np.array([0.45, 0.0, 0.35])
    gain, v_max, tol = 1.5, 0.85, CFG.contact_tol

    def f(x):
        return ds.linear_ds(x, target, gain, v_max, v_min, tol)

    @jax.jit
    def path(x0):
        def step(x, _):
            x_next = _rk4(f, x, dt) if method == "rk4" else x + dt * f(x)
            return x_next, (x, f(x))
        return jax.lax.scan(step, x0, None, length=1600)[1]

    starts = [STANDBY[0], target + rng.normal(scale=0.5, size=3), target + 1e-4,
              target + np.array([0.1, 0.0, 0.0]), target + np.array([-1.5, 1.0, 0.5])]
    for x0 in starts:
        xs, vs = map(np.asarray, path(jnp.asarray(x0, _float())))
        d = np.linalg.norm(xs - target, axis=1)
        speeds = np.linalg.norm(vs, axis=1)
        assert np.all(np.diff(d) <= 1e-7), "distance to the attractor must not grow"
        assert d[-1] < 1e-4
        assert speeds.max() <= v_max * (1 + 1e-6)
        far = d > tol
        assert np.all(speeds[far] >= np.minimum(v_min, v_max) * (1 - 1e-5))  # the floor
        floor = v_min * min(1.0, d[0] / tol)
        np.testing.assert_allclose(speeds[0], np.clip(gain * d[0], floor, v_max), rtol=1e-4)


def test_linear_ds_at_attractor_is_zero():
    v = ds.linear_ds(np.zeros(3), np.zeros(3), 1.5, 1.0, 0.45, 1e-3)
    np.testing.assert_array_equal(v, np.zeros(3))
    v = ds.linear_ds(np.zeros(3), np.array([2.0, 0, 0]), 1.5, 1.0)
    np.testing.assert_allclose(v, [1.0, 0, 0], atol=1e-7)  # saturated
    np.testing.assert_allclose(ds.saturate(np.array([3.0, 4.0]), 1.0), [0.6, 0.8], atol=1e-7)


# ---------------------------------------------------------------------------------------------
# Reach to grasp and retract
# ---------------------------------------------------------------------------------------------


@functools.partial(jax.jit, static_argnames=("n", "cfg"))
def _reach_path(pads0, rots0, box_r, box_p, width, standby, standby_r, alpha, dt, *, n,
                cfg=CFG):
    def step(carry, _):
        pads, rots = carry
        out = ds.reach_ds(pads, rots, box_r, box_p, width, cfg, standby=standby,
                          standby_rotations=standby_r, alpha=alpha)
        rots_next = jax.vmap(lambda w, r: ds.rotvec_to_matrix(dt * w) @ r)(out.angular, rots)
        return (pads + dt * out.linear, rots_next), (pads, rots, out)

    return jax.lax.scan(step, (pads0, rots0), None, length=n)[1]


def test_grasp_points():
    r = np.asarray(ds.rotvec_to_matrix(np.array([0.0, 0.0, 0.3])))
    g = ds.grasp_points(r, BOX_P, BOX_W, 0.05)
    np.testing.assert_allclose(g.contact, [BOX_P + 0.13 * r[:, 1], BOX_P - 0.13 * r[:, 1]],
                               atol=1e-7)
    np.testing.assert_allclose(g.pregrasp, [BOX_P + 0.18 * r[:, 1], BOX_P - 0.18 * r[:, 1]],
                               atol=1e-7)
    from jaxtoss.robot.grasp import box_grasp_poses

    rots, pos = box_grasp_poses(r, BOX_P, np.array([BOX_W, BOX_W, BOX_W]))
    np.testing.assert_allclose(g.rotations, rots, atol=1e-7)
    np.testing.assert_allclose(g.contact, pos, atol=1e-7)
    # each pad's z axis points into the box
    np.testing.assert_allclose(np.asarray(g.rotations)[:, :, 2], -np.asarray(g.normals), atol=1e-7)


def test_reach_ds_from_standby_grabs_at_contact_speed():
    dt = 0.005
    pads, rots, out = _reach_path(jnp.asarray(STANDBY, _float()),
                                  jnp.asarray(STANDBY_R, _float()), jnp.eye(3),
                                  jnp.asarray(BOX_P, _float()), BOX_W,
                                  jnp.asarray(STANDBY, _float()),
                                  jnp.asarray(STANDBY_R, _float()), 1.0, dt, n=400)
    dist = np.asarray(out.distance)  # (n, 2) pad to grasp point
    lin = np.asarray(out.linear)
    contact = np.asarray(out.contact)
    assert contact.any()
    k = int(np.argmax(contact))
    assert 0.5 < k * dt < 1.5  # about one second from standby to contact
    # the distance of each pad to its grasp point decreases monotonically and reaches tolerance
    assert np.all(np.diff(dist, axis=0) <= 1e-6)
    assert dist[-1].max() < 1e-4
    speeds = np.linalg.norm(lin, axis=2)
    assert speeds.max() <= CFG.v_max * (1 + 1e-6)
    assert speeds.max() <= CFG.reach_speed + 0.5 * 2 * CFG.reach_speed
    # closing: pre-grasp width first, the grab at the end
    closing = np.asarray(out.closing)
    assert closing[0] < 1e-3 and closing[k] > 0.99
    # impact: 1 cm before contact each pad moves at the contact speed into its face
    j = int(np.argmax(dist.max(1) < 0.01))
    normals = np.asarray(out.grasp.normals[j])
    np.testing.assert_allclose(speeds[j], CFG.contact_speed, rtol=0.02)
    cosines = -np.einsum("ij,ij->i", lin[j], normals) / speeds[j]
    assert np.all(cosines > math.cos(math.radians(3.0)))
    # the pads arrive aligned with the grasp orientation
    err = jax.vmap(ds.rotation_error)(rots[k], out.grasp.rotations[k])
    assert np.degrees(np.linalg.norm(err, axis=1)).max() < 1.0
    assert np.linalg.norm(np.asarray(out.angular), axis=2).max() <= CFG.w_max * (1 + 1e-6)


def test_reach_ds_converges_from_other_starts():
    rng = np.random.default_rng(2)
    box_r = np.asarray(ds.rotvec_to_matrix(np.array([0.0, 0.0, 0.4])))
    box_p = np.array([0.5, 0.05, 0.3])
    for _ in range(4):
        start = STANDBY + rng.uniform(-0.1, 0.1, size=(2, 3))
        start[:, 1] += np.array([0.05, -0.05])  # wider than the pre-grasp width
        _, _, out = _reach_path(jnp.asarray(start, _float()),
                                jnp.asarray(STANDBY_R, _float()),
                                jnp.asarray(box_r, _float()), jnp.asarray(box_p, _float()),
                                BOX_W, jnp.asarray(STANDBY, _float()),
                                jnp.asarray(STANDBY_R, _float()), 1.0, 0.005, n=500)
        dist = np.asarray(out.distance)
        assert np.all(np.diff(dist, axis=0) <= 1e-6)
        assert np.asarray(out.contact).any() and dist[-1].max() < 1e-4


def test_retract_ds_goes_to_standby():
    grasp = ds.grasp_points(EYE, BOX_P, BOX_W)
    pads0 = jnp.asarray(grasp.contact, _float()) + jnp.asarray([0.2, 0.0, 0.1])
    rots0 = jnp.asarray(grasp.rotations, _float())
    standby, standby_r = jnp.asarray(STANDBY, _float()), jnp.asarray(STANDBY_R, _float())
    dt = 0.005

    @jax.jit
    def path(pads, rots):
        def step(carry, _):
            pads, rots = carry
            out = ds.retract_ds(pads, rots, standby, standby_r, CFG)
            rots_next = jax.vmap(lambda w, r: ds.rotvec_to_matrix(dt * w) @ r)(out.angular, rots)
            return (pads + dt * out.linear, rots_next), (pads, out.linear)
        (pads, rots), (ps, vs) = jax.lax.scan(step, (pads, rots), None, length=900)
        return pads, rots, ps, vs

    pads, rots, ps, vs = path(pads0, rots0)
    assert np.linalg.norm(np.asarray(vs), axis=2).max() <= CFG.v_max * (1 + 1e-6)
    dists = np.linalg.norm(np.asarray(ps) - STANDBY, axis=(1, 2))
    assert np.all(np.diff(dists) <= 1e-6)
    assert dists[-1] < 2e-3
    err = jax.vmap(ds.rotation_error)(rots, standby_r)
    assert np.degrees(np.linalg.norm(err, axis=1)).max() < 0.5


# ---------------------------------------------------------------------------------------------
# Toss
# ---------------------------------------------------------------------------------------------


def _toss(x0, x_r=X_R, v_r=V_R, dt=0.001, n=700, method="rk4", r0=EYE, r_r=EYE, ramp=False,
          cfg=CFG, dtype=None):
    dtype = _float() if dtype is None else dtype
    a = [jnp.asarray(v, dtype) for v in (x0, x_r, v_r, r0, r_r)]
    return _toss_path(*a, dt, n=n, method=method, cfg=cfg, ramp=ramp)


@pytest.mark.parametrize("method,dt", [("rk4", 0.001), ("euler", 0.005)])
def test_toss_passes_through_the_release_state(method, dt):
    xs, _, out = _toss(BOX_P, dt=dt, n=int(0.7 / dt), method=method)
    dist, speed_err, angle, i = _release_errors(xs, X_R, V_R)
    assert dist < 0.005 and speed_err < 0.03 and angle < 3.0, (dist, speed_err, angle)
    speeds = np.linalg.norm(np.asarray(out.linear), axis=1)
    assert speeds.max() <= max(CFG.v_max, np.linalg.norm(V_R)) * (1 + 1e-5)
    # the toss does not crawl: full release speed well before the release point
    assert np.all(speeds[i - int(0.05 / dt):i + 1] > 0.99 * np.linalg.norm(V_R))
    # then it stops at x_E = x_r + 0.2 rho e, where stop_activation says "retract"
    x_e = X_R + CFG.toss_stop * CFG.rho * V_R / np.linalg.norm(V_R)
    assert np.linalg.norm(np.asarray(xs[-1]) - x_e) < 1e-3
    assert speeds[-1] < 0.05
    assert float(out.stop_activation[-1]) > 0.95
    assert not bool(out.passed[0]) and bool(out.passed[-1])
    along = np.asarray(out.along)
    assert np.all(np.diff(along) > -1e-6)  # moves forward along the release line


@pytest.mark.parametrize("x0,v_r", [
    (BOX_P + np.array([0.0, 0.04, 0.0]), V_R),                  # 4 cm off the line, in the tube
    (np.array([0.40, 0.10, 0.30]), V_R),                        # outside the tube, far behind
    (BOX_P, 0.85 * np.array([1.0, 0.0, 0.5]) / math.sqrt(1.25)),  # the authors' 0.85 m/s
    (X_R - 0.25 * np.array([0.8, -0.3, 0.52]) + np.array([0.0, 0.0, 0.015]),
     np.array([0.8, -0.3, 0.52])),                             # sideways, 1 m/s
])
def test_toss_passes_from_other_starts(x0, v_r):
    xs, _, out = _toss(x0, v_r=v_r, n=900)
    dist, speed_err, angle, _ = _release_errors(xs, X_R, v_r)
    assert dist < 0.005 and speed_err < 0.03 and angle < 3.0, (dist, speed_err, angle)
    speeds = np.linalg.norm(np.asarray(out.linear), axis=1)
    assert speeds.max() <= max(CFG.v_max, np.linalg.norm(v_r)) * (1 + 1e-5)


def test_toss_with_the_authors_speed_ramp():
    """The speed along the line low-passed from the contact speed (0.9 / 0.1 per 5 ms)."""
    xs, _, out = _toss(BOX_P, dt=0.005, n=140, method="euler", ramp=True)
    dist, _, angle, i = _release_errors(xs, X_R, V_R)
    speed = np.linalg.norm(np.asarray(out.linear[i]))
    assert dist < 0.005 and angle < 3.0
    assert abs(speed / np.linalg.norm(V_R) - 1) < 0.03
    assert np.linalg.norm(np.asarray(out.linear[0])) < 0.5  # starts at the contact speed


def test_toss_negative_control_a_stopping_ds_fails_the_release_test():
    """The pass-through test rejects a DS that merely reaches the release point: the
    unmodulated far field (linear DS to the point behind) and a linear DS to x_r itself."""
    dt = 0.001

    @jax.jit
    def path(x0, attractor):
        def f(y):
            return ds.linear_ds(y, attractor, CFG.toss_gain, CFG.v_max)

        def step(x, _):
            return _rk4(f, x, dt), x
        return jax.lax.scan(step, x0, None, length=700)[1]

    for attractor in (X_R - CFG.toss_backoff * CFG.rho * V_R / np.linalg.norm(V_R), X_R):
        xs = path(jnp.asarray(BOX_P, _float()), jnp.asarray(attractor, _float()))
        dist, p, _ = _closest_approach(np.asarray(xs), X_R)
        v = np.asarray(ds.linear_ds(p, attractor, CFG.toss_gain, CFG.v_max))
        ok = dist < 0.005 and abs(np.linalg.norm(v) / np.linalg.norm(V_R) - 1) < 0.03
        assert not ok


def test_toss_orientation_reaches_the_release_rotation():
    r0 = np.asarray(ds.rotvec_to_matrix(np.array([0.1, -0.2, math.radians(20.0)])))
    r_r = np.asarray(ds.rotvec_to_matrix(np.array([0.0, 0.0, -0.1])))
    xs, rs, out = _toss(BOX_P, r0=r0, r_r=r_r, n=700)
    _, _, _, i = _release_errors(xs, X_R, V_R)
    err = np.degrees(np.linalg.norm(ds.rotation_error(rs[i], r_r)))
    assert err < 0.5
    w = np.linalg.norm(np.asarray(out.angular), axis=1)
    assert w.max() <= CFG.w_max * (1 + 1e-6)
    assert w[i] < 0.1  # hardly turning at release (the plan's zero angular velocity)


def test_rigid_pad_twists_keep_the_grasp():
    rng = np.random.default_rng(3)
    pads = np.array([[0.45, 0.13, 0.35], [0.45, -0.13, 0.35]])
    x_o = pads.mean(0)
    for _ in range(5):
        v, w = rng.normal(size=3), rng.normal(size=3)
        lin, ang = ds.rigid_pad_twists(v, w, x_o, pads)
        rel = pads[1] - pads[0]
        assert abs(np.dot(rel, np.asarray(lin[1] - lin[0]))) < 1e-6  # spacing kept
        np.testing.assert_allclose(np.asarray(lin).mean(0), v, atol=1e-6)
        np.testing.assert_allclose(ang, [w, w], atol=1e-7)
        np.testing.assert_allclose(lin[1] - lin[0], np.cross(w, rel), atol=1e-6)


# ---------------------------------------------------------------------------------------------
# jit, vmap, degenerate input, float64
# ---------------------------------------------------------------------------------------------


def _toss_args(rng):
    return (X_R + rng.normal(scale=0.1, size=3), ds.rotvec_to_matrix(rng.normal(size=3)),
            X_R, V_R * rng.uniform(0.5, 1.5), ds.rotvec_to_matrix(0.2 * rng.normal(size=3)))


def _reach_args(rng):
    return (STANDBY + rng.normal(scale=0.05, size=(2, 3)), STANDBY_R,
            ds.rotvec_to_matrix(np.array([0, 0, rng.uniform(-0.5, 0.5)])),
            BOX_P + rng.normal(scale=0.05, size=3), BOX_W)


def test_jit_equals_eager():
    rng = np.random.default_rng(4)
    cases = [
        (ds.toss_ds, _toss_args(rng), {}),
        (ds.reach_ds, _reach_args(rng), {"standby": STANDBY, "standby_rotations": STANDBY_R,
                                         "alpha": 0.7}),
        (ds.linear_ds, (np.ones(3), np.zeros(3), 1.5, 0.85, 0.45, 0.005), {}),
    ]
    for fn, args, kwargs in cases:
        eager = fn(*args, **kwargs)
        jitted = jax.jit(functools.partial(fn, **kwargs))(*args)
        for a, b in zip(jax.tree_util.tree_leaves(eager), jax.tree_util.tree_leaves(jitted)):
            np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), atol=2e-6,
                                       rtol=1e-5)


def test_vmap_equals_loop():
    rng = np.random.default_rng(5)
    for fn, make in ((ds.toss_ds, _toss_args), (ds.reach_ds, _reach_args)):
        items = [make(rng) for _ in range(6)]
        batch = _stack(*items)
        out = jax.jit(jax.vmap(fn))(*batch)
        single = jax.jit(fn)
        for j, item in enumerate(items):
            one = single(*[jnp.asarray(a, _float()) for a in item])
            for a, b in zip(jax.tree_util.tree_leaves(one), jax.tree_util.tree_leaves(out)):
                np.testing.assert_allclose(np.asarray(a, float), np.asarray(b[j], float),
                                           atol=2e-6, rtol=1e-5)


def _stack(*items):
    return [jnp.stack([jnp.asarray(item[k], _float()) for item in items])
            for k in range(len(items[0]))]


def test_degenerate_inputs_give_finite_output():
    zero, r_pi = np.zeros(3), np.asarray(ds.rotvec_to_matrix(np.array([math.pi, 0, 0])))
    eye2 = np.stack([EYE, EYE])
    contact = np.asarray(ds.grasp_points(EYE, BOX_P, BOX_W).contact)
    # toss: zero release velocity; at the release point and pi away; zero speed
    toss = jax.jit(jax.vmap(lambda *a: ds.toss_ds(*a[:5], speed=a[5])))(*_stack(
        (zero, EYE, zero, zero, EYE, 0.0),
        (X_R, r_pi, X_R, V_R, EYE, np.linalg.norm(V_R)),
        (X_R, EYE, X_R, V_R, EYE, 0.0)))
    # reach: coincident pads and a zero box; already at the grasp; alpha = 0 at standby
    reach = jax.jit(jax.vmap(lambda *a: ds.reach_ds(*a[:5], standby=a[5],
                                                    standby_rotations=a[6], alpha=a[7])))(
        *_stack((np.zeros((2, 3)), eye2, EYE, zero, 0.0, np.zeros((2, 3)), eye2, 1.0),
                (contact, np.stack([EYE, r_pi]), EYE, BOX_P, BOX_W, STANDBY, STANDBY_R, 1.0),
                (STANDBY, STANDBY_R, EYE, BOX_P, BOX_W, STANDBY, STANDBY_R, 0.0)))
    # coordinated / retract: at the target; coincident pads with pi orientation errors
    coord = jax.jit(jax.vmap(ds.coordinated_ds))(*_stack(
        (STANDBY, STANDBY_R, STANDBY, STANDBY_R),
        (np.zeros((2, 3)), eye2, np.zeros((2, 3)), np.stack([r_pi, r_pi]))))
    others = jax.jit(lambda: (ds.linear_ds(zero, zero, 1.5, 1.0, 0.45, 0.005),
                              ds.quat_to_matrix(np.zeros(4)), ds.slerp(EYE, r_pi, 0.5),
                              ds.toss_ds(zero, EYE, zero, zero, EYE)))()
    for out in (toss, reach, coord, others):
        assert _all_finite(out)
    np.testing.assert_allclose(reach.linear[2], np.zeros((2, 3)), atol=1e-6)  # at standby
    np.testing.assert_allclose(coord.linear[0], np.zeros((2, 3)), atol=1e-6)
    # zero release velocity: a finite crawl along x (toss_min_speed), never NaN
    np.testing.assert_allclose(toss.linear[0], [CFG.toss_min_speed, 0, 0], atol=1e-7)
    np.testing.assert_allclose(others[3].linear, [CFG.toss_min_speed, 0, 0], atol=1e-7)
    # gradients are finite too (the planner is differentiable)
    g = jax.jit(jax.grad(lambda x: ds.toss_ds(x, EYE, zero, zero, EYE).linear.sum()))(zero)
    assert np.all(np.isfinite(g))
    g = jax.jit(jax.grad(lambda x: ds.linear_ds(x, zero, 1.5, 1.0, 0.45, 0.005).sum()))(zero)
    assert np.all(np.isfinite(g))


def test_non_finite_input_gives_zero_velocity_and_invalid():
    nan3 = np.array([np.nan, 0.0, 0.0])
    t = _toss_jit(nan3, EYE, X_R, V_R, EYE)
    r = _reach_jit(np.stack([nan3, nan3]), STANDBY_R, EYE, BOX_P, BOX_W)
    c = _retract_jit(STANDBY, STANDBY_R, np.full((2, 3), np.inf), STANDBY_R)
    for out in (t, r, c):
        assert not bool(out.valid)
        assert _all_finite(out)
        np.testing.assert_array_equal(out.linear, np.zeros_like(out.linear))
        np.testing.assert_array_equal(out.angular, np.zeros_like(out.angular))
    assert bool(_toss_jit(BOX_P, EYE, X_R, V_R, EYE).valid)


def test_float64(x64):
    xs, _, out = _toss(BOX_P, dt=0.002, n=350, method="euler", dtype=jnp.float64)
    assert xs.dtype == jnp.float64 and out.linear.dtype == jnp.float64
    dist, speed_err, angle, _ = _release_errors(xs, X_R, V_R)
    assert dist < 1e-4 and speed_err < 1e-3 and angle < 0.1
    m = _reach_jit(*[jnp.asarray(a, jnp.float64) for a in _reach_args(np.random.default_rng(6))])
    assert m.linear.dtype == jnp.float64 and m.angular.dtype == jnp.float64
    v = ds.rotvec_to_matrix(jnp.asarray([1e-9, 0.0, 0.0], jnp.float64))
    np.testing.assert_allclose(ds.matrix_to_rotvec(v), [1e-9, 0, 0], atol=1e-18, rtol=1e-9)
