"""The reach certificate (jaxtoss.planning.reach_bound, reach_support) and decisive labels
(workspace_labels).

References: scipy's HiGHS LP for the speed bound, the RK4 flight of jaxtoss.flight.projectile
for the drag-free reach, the release solver itself for the certificate.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize as so

from jaxtoss.flight import projectile
from jaxtoss.planning import reach_bound as RB
from jaxtoss.planning import reach_support as RS
from jaxtoss.planning import release
from jaxtoss.planning import workspace_labels as WL
from jaxtoss.planning.release_config import ReleaseStatus
from jaxtoss.robot import DualArm, dual_grasp_kinematics

SPIN, GRASP_TOL = 0.1, 1e-3


@pytest.fixture(scope="module")
def robot():
    return DualArm.default()


@pytest.fixture(scope="module")
def configs(robot):
    cfg = RB.ReachBoundConfig(n_configurations=24)
    q, p = RS.sample_configurations(robot, jax.random.key(3), 24, cfg)
    assert len(q) >= 4
    return q[:4]


def _lp(robot, q, d, spin_box):
    """max d'J_p dq, |dq| <= dq_max, |J_c dq|_inf <= g, |J_w dq|_inf <= spin_box (HiGHS)."""
    gk = dual_grasp_kinematics(robot, jnp.asarray(q))
    jp, jw, jc = (np.asarray(a, float) for a in (gk.jac_o[:3], gk.jac_o[3:], gk.jac_c))
    a_ub = np.vstack([jc, -jc, jw, -jw])
    b_ub = np.r_[np.full(24, GRASP_TOL), np.full(6, spin_box)]
    dq_max = np.asarray(robot.dq_max, float)
    res = so.linprog(-(d @ jp), A_ub=a_ub, b_ub=b_ub, bounds=list(zip(-dq_max, dq_max)))
    assert res.status == 0
    return -res.fun


def test_support_bounds_the_lp(robot, configs):
    """The dual bound lies above the LP optimum (inner spin box of the 2-norm ball) and within
    6 % of the LP with the outer box (which contains the ball)."""
    dirs = RB.directions().reshape(-1, 3)[::23]
    for q in configs:
        h = np.asarray(RS.velocity_support(robot, jnp.asarray(q), jnp.asarray(dirs),
                                           max_release_spin=SPIN, grasp_tol=GRASP_TOL))
        for d, b in zip(dirs, h, strict=True):
            inner = _lp(robot, q, d, SPIN / math.sqrt(3))
            outer = _lp(robot, q, d, SPIN)
            assert b >= inner - 1e-4
            assert b <= outer * 1.06 + 1e-3


def test_support_interpolation_is_an_upper_bound():
    """The sublinear interpolation between grid directions bounds the support function
    c'd + |A d| of a shifted ellipsoid (a convex set's; h(e_z) != h(-e_z)) from above, a very
    flat one (7:1) too, and is tight for a mild one where the elevation grid is dense."""
    rng = np.random.default_rng(0)
    grid = RB.directions()
    shift = np.array([0.05, -0.1, 0.4])  # inside the ellipsoids: h > 0
    for a, worst in ((rng.normal(size=(3, 3)) + 2 * np.eye(3), None),
                     (np.eye(3) + 0.2 * rng.normal(size=(3, 3)), 1.05)):

        def support(d, a=a):
            return d @ shift + np.linalg.norm(d @ a.T, axis=-1)

        speed = support(grid)
        ratios = []
        for _ in range(600):
            d = rng.normal(size=3)
            d /= np.linalg.norm(d)
            th, ph = math.degrees(math.asin(d[2])), math.degrees(math.atan2(d[1], d[0]))
            got, true = RB._interp_speed(speed, th, ph), support(d)
            assert got >= true - 1e-9
            ratio = got / true
            if 0 <= th <= 60:
                ratios.append(ratio)
        if worst is not None:
            assert max(ratios) <= worst
    # the per-bin fine table too (used by certify)
    a = rng.normal(size=(3, 3)) + 2 * np.eye(3)
    speed = grid @ shift + np.linalg.norm(grid @ a.T, axis=-1)
    fine, th = RB._bin_speeds(speed[None])
    for j in range(0, grid.shape[1], 5):
        for k in range(0, len(th), 17):
            for f in np.linspace(0, 1, 5):
                ph = math.radians(-180 + RB.AZIMUTH_STEP * (j + f))
                d = np.array([math.cos(th[k]) * math.cos(ph), math.cos(th[k]) * math.sin(ph),
                              math.sin(th[k])])
                assert fine[0, j, k] >= (d @ shift + np.linalg.norm(a @ d)) * (1 - 1e-6)


def test_drag_free_reach_bounds_the_flight():
    """The exact flight with drag (RK4) never lands beyond the drag-free r_+ of its speed."""
    rng = np.random.default_rng(1)
    n = 300
    v = rng.uniform(0.3, 4.0, n)
    th = rng.uniform(-1.2, 1.4, n)
    ph = rng.uniform(-math.pi, math.pi, n)
    vel = np.stack([v * np.cos(th) * np.cos(ph), v * np.cos(th) * np.sin(ph), v * np.sin(th)], 1)
    p = rng.uniform([-0.5, -0.5, 0.0], [0.5, 0.5, 1.0], (n, 3))
    z = rng.uniform(-0.7, 0.8, n)
    eta = rng.uniform(0.0, 0.5, n)
    land = projectile.landing(jnp.asarray(p), jnp.asarray(vel), jnp.asarray(eta),
                              jnp.asarray(z))
    r = np.linalg.norm(np.asarray(land.position)[:, :2] - p[:, :2], axis=1)
    dz = z - p[:, 2]
    disc = v**4 * np.sin(th) ** 2 - 2 * 9.81 * dz * v**2
    reached = np.asarray(land.reached)
    assert reached.sum() > 100
    assert np.all(disc[reached] >= -1e-6)
    r_plus = (v**2 * np.sin(th) + np.sqrt(np.maximum(disc, 0))) * np.cos(th) / 9.81
    assert np.all(r[reached] <= r_plus[reached] + 2e-3)
    # drag shortens the flight: the bound is not an equality except for eta = 0
    assert np.mean(r[reached] < r_plus[reached] - 1e-3) > 0.5


@pytest.fixture(scope="module")
def shipped():
    bound = RB.ReachBound.default(SPIN)
    assert bound is not None, "assets/reach_bound.npz is missing"
    return bound


def test_certify_inputs(shipped):
    x = np.array([[3.0, 0.0, 0.25], [0.6, 0.0, 0.3], [np.nan, 0.0, 0.0]])
    assert RB.certify(shipped, x).tolist() == [True, False, False]
    assert RB.certify(None, x).tolist() == [False, False, False]
    assert RB.certify(shipped, x.reshape(3, 1, 3)).shape == (3, 1)
    with pytest.raises(ValueError):
        RB.certify(shipped, np.zeros((2, 2)))
    # a larger landing tolerance can only certify fewer points
    line = np.stack([np.linspace(1.0, 2.2, 61), np.zeros(61), np.full(61, 0.25)], -1)
    tight, loose = RB.certify(shipped, line), RB.certify(shipped, line, landing_tol=0.3)
    assert np.all(tight >= loose) and tight.sum() > loose.sum()
    # monotone along the line: once certified, farther points are certified too
    first = int(np.argmax(tight))
    assert tight[first:].all()
    assert RB.ReachBound.default(5.0) is None  # no table holds that much spin


def test_solver_never_beats_the_bound(shipped):
    """No release state the solver finds feasible exceeds the tabulated speed in its own
    direction at its own position, nor lands on a certified target."""
    rng = np.random.default_rng(5)
    x = np.stack([rng.uniform(0.55, 1.05, 32), rng.uniform(-0.5, 0.5, 32),
                  rng.uniform(-0.1, 0.5, 32)], -1).astype(np.float32)
    res = release.solve_release_batch(x, 0.0224)
    feas = np.asarray(res.feasible)
    assert feas.sum() >= 8
    cert = RB.certify(shipped, x)
    assert not np.any(cert & feas)
    for p, v in zip(np.asarray(res.position)[feas], np.asarray(res.velocity)[feas],
                    strict=True):
        speed = float(np.linalg.norm(v))
        if speed > 1e-3:
            assert speed <= shipped.speed_bound(p, v)


class _Stub(dict):
    __getattr__ = dict.__getitem__


def test_decisive_labeller_stages(shipped):
    """Certified points skip the solver; undecided ones get restarts with the longer budget,
    from other starts; the first decided result is kept."""
    calls = []

    def solve(x, eta, *, config, q0=None, **_):
        calls.append((len(x), config.max_iterations, q0 is None))
        n = len(x)
        # first call: every other point NOT_CONVERGED; restarts decide them
        undecided_now = (np.arange(n) % 2 == 0) if q0 is None else np.zeros(n, bool)
        st = np.where(undecided_now, ReleaseStatus.NOT_CONVERGED, ReleaseStatus.FEASIBLE)
        return _Stub(feasible=st == 0, status=st.astype(np.int32),
                     landing_error=np.where(st == 0, 0.001, np.inf),
                     iterations=np.full(n, 7, np.int32))

    labels = WL.LabelConfig(restarts=2, restart_iterations=99, witness_restarts=0)
    f = WL.decisive_labeller(labels=labels, bound=shipped, solve=solve)
    x = np.array([[3.0, 0, 0.25], [0.6, 0, 0.3], [0.7, 0.1, 0.3], [0.65, -0.1, 0.2],
                  [0.62, 0.0, 0.1]], np.float32)
    out = f(x, 0.0224)
    assert out.certified.tolist() == [True, False, False, False, False]
    assert out.status[0] == ReleaseStatus.NO_FEASIBLE_VELOCITY and out.iterations[0] == 0
    assert calls[0] == (4, release.ReleaseConfig().max_iterations, True)
    assert calls[1] == (2, 99, False) and len(calls) == 2
    assert out.feasible[1:].all() and not WL.undecided(out.status).any()
    assert out.attempts.tolist() == [0, 2, 1, 2, 1] and out.iterations[1] == 14
    # no restarts: the undecided ones stay undecided and are reported as such
    calls.clear()
    out = WL.decisive_labeller(labels=WL.LabelConfig(restarts=0, witness_restarts=0),
                               bound=shipped, solve=solve)(x, 0.0224)
    assert WL.undecided(out.status).sum() == 2 and len(calls) == 1
    with pytest.raises(ValueError):
        WL.LabelConfig(restarts=-1)


def test_witness_order_is_the_lowest_launch_speed_first():
    """Against a brute-force reference: the drag-free minimum launch speed from each pool
    position, sqrt(g (dz + sqrt(dz^2 + r^2))) (the bottom of the speed-angle curve)."""
    rng = np.random.default_rng(1)
    pool = rng.uniform([0.2, -0.5, 0.0], [0.8, 0.5, 1.1], (50, 3))
    targets = rng.uniform([0.6, -1.0, -0.5], [1.6, 1.0, 1.2], (7, 3))
    order = WL.witness_order(targets, pool, 5)
    assert order.shape == (7, 5)
    for t, row in zip(targets, order, strict=True):
        speed = []
        for p in pool:  # the minimum over launch angles, by a fine scan
            d = t - p
            r, dz = math.hypot(d[0], d[1]), d[2]
            th = np.linspace(-1.55, 1.55, 20001)
            denom = 2 * np.cos(th) ** 2 * (r * np.tan(th) - dz)
            v2 = np.where(denom > 0, 9.81 * r ** 2 / np.where(denom > 0, denom, 1), np.inf)
            speed.append(v2.min())
        np.testing.assert_array_equal(row, np.argsort(speed)[:5])
    assert WL.witness_order(targets, pool[:3], 5).shape == (7, 3)


def test_witness_restarts_start_each_point_from_its_own_pool_member(shipped):
    """Undecided points are solved again, each from the pool configuration of its attempt's
    rank, with the longer budget, before the fixed-position restarts."""
    calls = []

    def solve(x, eta, *, config, q0=None, **_):
        calls.append((np.asarray(x).copy(), config.max_iterations,
                      None if q0 is None else np.asarray(q0).copy()))
        n = len(x)
        if q0 is None:
            st = np.where(np.arange(n) % 2 == 0, ReleaseStatus.NOT_CONVERGED,
                          ReleaseStatus.FEASIBLE)
        else:  # decided on the second witness attempt
            st = np.full(n, ReleaseStatus.NOT_CONVERGED if len(calls) == 2
                         else ReleaseStatus.NO_FEASIBLE_VELOCITY)
        return _Stub(feasible=st == 0, status=st.astype(np.int32),
                     landing_error=np.where(st == 0, 0.001, np.inf),
                     iterations=np.full(n, 7, np.int32))

    labels = WL.LabelConfig(restarts=2, restart_iterations=99, witness_restarts=3,
                            witness_pool=64, certificate=False)
    x = np.array([[0.9, 0, 0.9], [0.6, 0, 0.3], [1.2, 0.3, -0.2], [0.65, -0.1, 0.2]],
                 np.float32)
    out = WL.decisive_labeller(labels=labels, solve=solve)(x, 0.0224)
    q_pool, p_pool = WL.witness_pool(release._default_robot(), labels, 0.26)
    order = WL.witness_order(x[[0, 2]], p_pool, 3)
    assert len(calls) == 3  # first solve, two witness rounds; no fixed restarts needed
    for k in (1, 2):
        xs, its, q0 = calls[k]
        np.testing.assert_array_equal(xs, x[[0, 2]])
        assert its == 99 and q0.shape == (2, 14)
        np.testing.assert_array_equal(q0, q_pool[order[:, k - 1]])
    assert out.status.tolist() == [int(ReleaseStatus.NO_FEASIBLE_VELOCITY), 0,
                                   int(ReleaseStatus.NO_FEASIBLE_VELOCITY), 0]
    assert out.attempts.tolist() == [3, 1, 3, 1]
    with pytest.raises(ValueError, match="witness_restarts"):
        WL.LabelConfig(witness_restarts=-1)


def test_queue_labels_pad_to_the_batch_with_rows_the_solver_skips(shipped):
    """With ``method="queue"`` every solve gets the whole batch's size (one compilation per
    settings), the rows beyond the points NaN; the labels come from the first rows only."""
    seen = []

    def solve(x, eta, *, config, q0=None, method=None, **_):
        x = np.asarray(x)
        seen.append((len(x), int(np.isnan(x[:, 0]).sum()), method))
        st = np.where(np.isnan(x[:, 0]), ReleaseStatus.INVALID_INPUT,
                      np.where(x[:, 0] < 0.7, ReleaseStatus.FEASIBLE,
                               ReleaseStatus.NOT_CONVERGED if q0 is None
                               else ReleaseStatus.NO_FEASIBLE_VELOCITY))
        return _Stub(feasible=st == 0, status=st.astype(np.int32),
                     landing_error=np.where(st == 0, 0.001, np.inf),
                     iterations=np.full(len(x), 5, np.int32))

    labels = WL.LabelConfig(restarts=0, witness_restarts=1, witness_pool=64, certificate=False)
    x = np.array([[0.6, 0, 0.3], [0.8, 0, 0.3], [0.65, 0.1, 0.2], [0.9, -0.1, 0.2]])
    out = WL.decisive_labeller(labels=labels, solve=solve, method="queue")(x, 0.0224)
    assert seen == [(4, 0, "queue"), (4, 2, "queue")]
    assert out.status.tolist() == [0, int(ReleaseStatus.NO_FEASIBLE_VELOCITY), 0,
                                   int(ReleaseStatus.NO_FEASIBLE_VELOCITY)]
    assert out.attempts.tolist() == [1, 2, 1, 2]


@pytest.mark.parametrize("method", ["queue", "vmap"])
def test_batched_fixed_restarts_keep_the_sequential_labels(method):
    """With a batched method the fixed restarts of all undecided points run as one solve; the
    labels, summed iterations and attempts equal the sequential restarts' (``loop``), with a
    stand-in solver whose outcome depends on the point and the start."""
    calls = []

    def solve(x, eta, *, config, q0=None, method=None, **_):
        x = np.asarray(x, np.float64)
        calls.append(len(x))
        q = np.zeros((len(x), 14)) if q0 is None else np.broadcast_to(q0, (len(x), 14))
        code = np.floor(1e3 * np.abs(x[:, 0] + 3 * x[:, 1] + 7 * q[:, 0] + 11 * q[:, 3]))
        code = np.where(np.isfinite(code), code, 0).astype(int)
        st = np.where(code % 4 == 0, ReleaseStatus.FEASIBLE,
                      np.where(code % 4 == 3, ReleaseStatus.NO_FEASIBLE_VELOCITY,
                               ReleaseStatus.NOT_CONVERGED))
        if q0 is None:
            st = np.where(code % 5 < 4, ReleaseStatus.NOT_CONVERGED, st)
        st = np.where(np.isnan(x[:, 0]), ReleaseStatus.INVALID_INPUT, st)
        return _Stub(feasible=st == 0, status=st.astype(np.int32),
                     landing_error=np.where(st == 0, 0.001, np.inf),
                     iterations=(code % 17 + 1).astype(np.int32))

    labels = WL.LabelConfig(restarts=4, witness_restarts=0, certificate=False)
    x = np.random.default_rng(3).uniform([0.5, -0.4, 0.1], [0.9, 0.4, 0.5], (40, 3))
    seq = WL.decisive_labeller(labels=labels, solve=solve, method="loop")(x, 0.0224)
    n_seq = len(calls)
    calls.clear()
    batched = WL.decisive_labeller(labels=labels, solve=solve, method=method)(x, 0.0224)
    assert n_seq == 5 and len(calls) == 2  # solver + four restarts, or solver + one batch
    assert WL.undecided(seq.status).any() and (seq.attempts == 5).any()
    for f in ("feasible", "status", "landing_error", "iterations", "attempts"):
        np.testing.assert_array_equal(getattr(batched, f), getattr(seq, f), err_msg=f)


def test_witness_restarts_decide_band_points_the_default_start_leaves_open():
    """The real solver on sector points between the solver's farthest feasible release and
    the certificate's bound (radius 1.0-1.6 m): from the default start it stops undecided
    (NOT_CONVERGED), from the witness starts it decides them (docs/workspace.md: 14.3 % ->
    1.15 % undecided on 2,000 sector points)."""
    x = np.array([[0.968, 0.242, 0.876], [1.34, -0.018, -0.318], [1.591, -0.136, -0.616]])
    base = WL.LabelConfig(restarts=0, witness_restarts=0)
    before = WL.decisive_labeller(labels=base)(x, 0.0224)
    after = WL.decisive_labeller(labels=WL.LabelConfig(restarts=0, witness_restarts=4))(
        x, 0.0224)
    assert not before.certified.any() and not after.certified.any()
    assert WL.undecided(before.status).sum() >= 2
    assert not WL.undecided(after.status).any()
    assert (after.attempts >= 2).sum() >= 2  # decided by a witness solve, not the first one
