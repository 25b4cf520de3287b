"""Feasible release state (Algorithm 1): independent checks of what the SQP returns."""

import jax
import numpy as np
import pytest

from jaxtoss import projectile
from jaxtoss import release as R
from jaxtoss.robot import DualArm, box_grasp_poses

ROBOT = DualArm.default()
ETA = 0.0224  # the paper's box


def check_state(out, target):
    """Limits, grasp, kinematics and the landing, recomputed from q and dq alone."""
    q, dq = np.asarray(out.q, float), np.asarray(out.dq, float)
    assert np.all(q >= ROBOT.q_min - 1e-5) and np.all(q <= ROBOT.q_max + 1e-5)
    assert np.all(np.abs(dq) <= ROBOT.dq_max * (1 + 1e-4) + 1e-5)
    with jax.enable_x64(True):
        jc = np.asarray(ROBOT.contact_jacobian(q))
        jo = np.asarray(ROBOT.object_jacobian(q))
        _, p = ROBOT.object_pose(q)
    assert np.max(np.abs(jc @ dq)) < 2e-3  # the pads move as one rigid body
    np.testing.assert_allclose(out.position, p, atol=1e-4)
    np.testing.assert_allclose(out.velocity, jo[:3] @ dq, atol=2e-3)
    land = projectile.landing(np.asarray(p), jo[:3] @ dq, ETA, target[2])
    assert bool(land.reached)
    return float(np.linalg.norm(np.asarray(land.position) - target))


def test_default_start_holds_the_box():
    q = R.default_start()
    rot, pos = ROBOT.tool_poses(q)
    r_des, p_des = box_grasp_poses(np.eye(3), np.array([0.45, 0.0, 0.35]), np.full(3, 0.26))
    np.testing.assert_allclose(pos, p_des, atol=1e-4)
    np.testing.assert_allclose(rot, r_des, atol=1e-3)


def test_clarabel_backend_finds_a_feasible_release():
    target = np.array([0.8, -0.1, 0.25])
    out = R.solve_release(target, ETA, backend="clarabel")
    assert bool(out.feasible), R.status_message(out.status)
    assert int(out.status) == R.ReleaseStatus.FEASIBLE
    err = check_state(out, target)
    assert err <= 0.05 and abs(err - float(out.landing_error)) < 1e-3


def test_jax_backend_batch_and_statuses():
    targets = np.array([[0.8, -0.1, 0.25], [0.72, 0.31, 0.25], [3.5, 0.0, 0.25],
                        [np.nan, 0.0, 0.25]])
    out = R.solve_release_batch(targets, ETA, backend="jax")
    assert out.q.shape == (4, 14)
    np.testing.assert_array_equal(out.feasible, [True, True, False, False])
    for i in (0, 1):
        assert check_state(jax.tree.map(lambda a: a[i], out), targets[i]) <= 0.05
    assert int(out.status[2]) in (R.ReleaseStatus.NO_FEASIBLE_VELOCITY,
                                  R.ReleaseStatus.NOT_CONVERGED, R.ReleaseStatus.OUT_OF_DOMAIN)
    assert int(out.status[3]) == R.ReleaseStatus.INVALID_INPUT
    # eta outside the throwing map's trained range: a status, not an exception.
    bad = R.solve_release_batch(targets[:1], 5.0, backend="jax")
    assert int(bad.status[0]) == R.ReleaseStatus.ETA_OUT_OF_RANGE and not bool(bad.feasible[0])


def test_polish_lands_within_millimetres_and_rescues_points():
    """Beyond the paper: polished candidates land within millimetres where the paper's rule
    (closest feasible velocity to the map's, first feasible state) stops at up to 5 cm."""
    targets = np.array([[0.8, -0.1, 0.25], [0.75, 0.2, 0.25], [0.85, -0.3, 0.25]])
    paper = R.ReleaseConfig(polish_iterations=0, accurate_tol=0.05)
    ours = R.solve_release_batch(targets, ETA)
    base = R.solve_release_batch(targets, ETA, config=paper)
    assert bool(np.all(ours.feasible))
    for i, target in enumerate(targets):
        err = check_state(jax.tree.map(lambda a: a[i], ours), target)
        assert err <= 0.01, err  # accurate_tol = 5 mm, or the best within ``patience``
    assert np.all(np.where(base.feasible, base.landing_error, np.inf)
                  >= np.asarray(ours.landing_error))


def test_loop_and_vmap_batches_agree():
    targets = np.array([[0.8, -0.1, 0.25], [0.72, 0.31, 0.25], [np.nan, 0.0, 0.25]])
    a = R.solve_release_batch(targets, ETA, method="loop")
    b = R.solve_release_batch(targets, ETA, method="vmap")
    np.testing.assert_array_equal(a.status, b.status)
    # float32: batched and one-at-a-time kernels round differently and a stopping test may
    # flip one iteration earlier or later; the decisions and the accuracy agree.
    assert np.all(np.abs(np.asarray(a.iterations) - np.asarray(b.iterations)) <= 2)
    for out in (a, b):
        for i in (0, 1):
            assert check_state(jax.tree.map(lambda v: v[i], out), targets[i]) <= 0.01
    with pytest.raises(ValueError, match="method"):
        R.solve_release_batch(targets, ETA, method="pmap")


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="landing_position"):
        R.solve_release(np.zeros(2), ETA)
    with pytest.raises(ValueError, match="backend"):
        R.solve_release(np.zeros(3), ETA, backend="qpoases")
    with pytest.raises(ValueError, match="q0"):
        R.solve_release(np.ones(3), ETA, q0=np.zeros(7))
    assert "joint limits" in R.status_message(R.ReleaseStatus.JOINT_LIMITS)


def test_config_file_matches_defaults():
    import yaml

    from jaxtoss.resources import config_dir

    cfg = yaml.safe_load((config_dir() / "release" / "default.yaml").read_text())
    defaults = R.ReleaseConfig()
    assert set(cfg) == set(defaults._fields) - {"qp"}
    for key, value in cfg.items():
        assert getattr(defaults, key) == value, key


@pytest.mark.parametrize("backend", ["jax", "clarabel"])
def test_grasp_elimination_equals_the_equality_constrained_qp(x64, backend):
    """The SQP's QPs eliminate J_c x = J_c x_p on the null space of J_c; Clarabel on the
    original equality-constrained form (Eq. 21-23) must find the same optimum."""
    import jax.numpy as jnp

    from jaxtoss import qp as Q
    from jaxtoss.robot import dual_grasp_kinematics

    rng = np.random.default_rng(11)
    q = jnp.asarray(R.default_start(), jnp.float64) + 0.1 * rng.standard_normal(14)
    gk = dual_grasp_kinematics(ROBOT, q)
    basis = R._grasp_basis(gk.jac_c)
    dq_max = jnp.asarray(ROBOT.dq_max, jnp.float64)
    cfg = R.ReleaseConfig()
    for target, offset in ((np.array([2.0, 0.5, 2.5]), None),  # top level: saturates
                           (np.array([0.3, -0.2, 0.4]), rng.standard_normal(14))):
        p1, q1 = Q.least_squares(gk.jac_o[:3], jnp.asarray(target))
        p2, q2 = Q.least_squares(gk.jac_o[3:], jnp.zeros(3))
        P, c = p1 + p2 + 1e-4 * jnp.eye(14), q1 + q2
        x_p = None if offset is None else 0.05 * jnp.asarray(offset)
        x, ok = R._solve_grasped(P, c, basis, -dq_max, dq_max, cfg, backend, offset=x_p)
        b_eq = jnp.zeros(12) if x_p is None else gk.jac_c @ x_p
        ref = Q.solve(Q.make_qp(P, c, A_eq=gk.jac_c, b_eq=b_eq, lower=-dq_max, upper=dq_max),
                      backend="clarabel")
        assert bool(ok) and bool(ref.converged)
        np.testing.assert_allclose(x, ref.x, atol=1e-6)
        obj = float(0.5 * x @ P @ x + c @ x)
        assert abs(obj - float(ref.objective)) <= 1e-6 * max(1.0, abs(float(ref.objective)))
        assert np.max(np.abs(np.asarray(gk.jac_c @ x - b_eq))) <= 1e-7
        assert np.all(np.abs(np.asarray(x)) <= np.asarray(dq_max) + 1e-7)


def test_float64_solve_matches_the_checks(x64):
    """The whole SQP runs in float64 too (dtype kept); tolerances as in float32."""
    target = np.array([0.75, 0.2, 0.25])
    out = R.solve_release(target, ETA, backend="jax")
    assert out.q.dtype == np.float64 and out.velocity.dtype == np.float64
    assert bool(out.feasible), R.status_message(out.status)
    assert check_state(out, target) <= 0.01
