"""Feasible release state (Algorithm 1): independent checks of what the SQP returns.

Every returned state is re-checked here from ``(q, dq)`` alone: forward kinematics in float64
(the pads' distance and relative rotation, the box's orientation and spin, ``J_c dq``, the
limits) and the flight integrated by scipy (``tests/scipy_reference.py``), never from the
solver's own flags.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy_reference as ref

from jaxtoss.planning import release as R
from jaxtoss.planning import release_qp as RQ
from jaxtoss.robot import GRASP_ROTATIONS, DualArm, closure

ROBOT = DualArm.default()
ETA = 0.0224  # the paper's box
WIDTH = 0.26
REL = GRASP_ROTATIONS[0].T @ GRASP_ROTATIONS[1]
CFG = R.ReleaseConfig()

# Conveyor targets (x 0.6-0.95 m, |y| <= 0.4 m, z 0-0.3 m) the solver holds feasible, and two
# just out of reach whose best state misses by a few centimetres (a check ten times looser
# than landing_tol would call them feasible).
REACHABLE = np.array([[0.8, -0.1, 0.25], [0.72, 0.31, 0.25], [0.694, 0.033, 0.216],
                      [0.855, 0.118, 0.107], [0.612, 0.12, 0.267], [0.66, -0.09, 0.19]])
NEAR_MISSES = np.array([[0.921, 0.18, 0.208], [0.907, 0.181, 0.3]])


def _at(tree, i):
    """Item i of a batched result."""
    return jax.tree.map(lambda a: a[i], tree)


def _angle(r):
    """Rotation angle (rad) of r, accurate near zero."""
    r = np.asarray(r, float)
    w = 0.5 * np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return float(np.arctan2(np.linalg.norm(w), 0.5 * (np.trace(r) - 1.0)))


def measures(q, dq):
    """Everything ``feasible`` is made of, from forward kinematics in float64."""
    q, dq = np.asarray(q, float), np.asarray(dq, float)
    with jax.enable_x64(True):
        rot, pos = (np.asarray(a) for a in ROBOT.tool_poses(q))
        jc = np.asarray(ROBOT.contact_jacobian(q))
        jo = np.asarray(ROBOT.object_jacobian(q))
    box = rot[0] @ GRASP_ROTATIONS[0].T
    return dict(
        distance=np.linalg.norm(pos[1] - pos[0]) - WIDTH,
        twist=_angle(REL.T @ rot[0].T @ rot[1]),
        orientation=_angle(box),
        spin=np.linalg.norm(jo[3:] @ dq),
        grasp_velocity=np.max(np.abs(jc @ dq)),
        limits=bool(np.all(q >= ROBOT.q_min - 1e-5) and np.all(q <= ROBOT.q_max + 1e-5)
                    and np.all(np.abs(dq) <= ROBOT.dq_max * (1 + 1e-4) + 1e-5)),
        position=0.5 * (pos[0] + pos[1]),
        velocity=jo[:3] @ dq,
    )


def landing_error(m, target):
    """Exact landing error of the release, integrated by scipy (inf if it never comes down)."""
    land, _ = ref.landing(m["position"], m["velocity"], ETA, target[2])
    return math.inf if land is None else float(np.linalg.norm(land - target))


def check_state(out, target, spin=CFG.max_release_spin):
    """A state the solver calls feasible passes every check, recomputed independently."""
    m = measures(out.q, out.dq)
    assert m["limits"]
    assert abs(m["distance"]) <= 1e-3, m["distance"]  # the pads hold the box
    assert m["twist"] <= math.radians(0.5), math.degrees(m["twist"])
    assert m["orientation"] <= math.radians(2.0), math.degrees(m["orientation"])  # level
    assert m["spin"] <= spin * (1 + 1e-3) + 1e-5, m["spin"]
    assert m["grasp_velocity"] <= 1e-3  # the pads move as one rigid body
    np.testing.assert_allclose(out.position, m["position"], atol=1e-4)
    np.testing.assert_allclose(out.velocity, m["velocity"], atol=2e-3)
    err = landing_error(m, target)
    assert err <= 0.05 and abs(err - float(out.landing_error)) < 1e-3, err
    return err


def test_states_hold_the_box_and_land_jax_backend():
    out = R.solve_release_batch(REACHABLE, ETA, backend="jax")
    assert bool(np.all(out.feasible)), [R.status_message(s) for s in out.status]
    errs = [check_state(_at(out, i), t) for i, t in enumerate(REACHABLE)]
    assert np.median(errs) <= 0.005


def test_clarabel_backend_finds_the_same_kind_of_states():
    for target in REACHABLE[:3]:
        out = R.solve_release(target, ETA, backend="clarabel")
        assert bool(out.feasible), R.status_message(out.status)
        assert int(out.status) == R.ReleaseStatus.OK == R.ReleaseStatus.FEASIBLE
        check_state(out, target)


def test_near_misses_are_not_feasible():
    """States that land a few centimetres off are refused (the landing check is not loose)."""
    out = R.solve_release_batch(NEAR_MISSES, ETA)
    for i, target in enumerate(NEAR_MISSES):
        state = _at(out, i)
        m = measures(state.q, state.dq)
        err = landing_error(m, target)
        assert 0.05 < err < 0.3, err  # a near miss, not a wild one
        assert not bool(state.feasible)
        assert int(state.status) in (R.ReleaseStatus.NO_FEASIBLE_VELOCITY,
                                     R.ReleaseStatus.NOT_CONVERGED)
        assert abs(err - float(state.landing_error)) < 1e-3
        assert abs(m["distance"]) <= 1e-3  # the grasp still holds where the toss fails


def test_a_long_run_stays_closed():
    """A run built to drift (never stops early, 150 iterations) still holds the box."""
    cfg = R.ReleaseConfig(stop_at_first_feasible=False, plateau_iterations=10_000,
                          max_iterations=150)
    targets = np.array([[1.1, 0.0, 0.25], [0.8, -0.1, 0.25]])
    out = R.solve_release_batch(targets, ETA, config=cfg)
    assert np.all(np.asarray(out.iterations) == 150)
    for i in range(2):
        m = measures(out.q[i], out.dq[i])
        assert abs(m["distance"]) <= 1e-3 and m["twist"] <= math.radians(0.5)
        assert m["orientation"] <= math.radians(2.0)
    assert bool(out.feasible[1]) and not bool(out.feasible[0])


@pytest.mark.parametrize("spin", [0.1, 0.5])
def test_spin_bound_holds_on_random_targets(spin):
    rng = np.random.default_rng(7)
    targets = np.stack([rng.uniform(0.6, 1.1, 6), rng.uniform(-0.5, 0.5, 6),
                        rng.uniform(0.0, 0.4, 6)], -1)
    out = R.solve_release_batch(targets, ETA, config=R.ReleaseConfig(max_release_spin=spin))
    for i in range(len(targets)):
        m = measures(out.q[i], out.dq[i])
        assert m["spin"] <= spin * (1 + 1e-3) + 1e-5  # every returned state, feasible or not
        np.testing.assert_allclose(np.linalg.norm(out.angular_velocity[i]), m["spin"],
                                   atol=1e-4)


def test_batch_statuses_and_bad_input():
    targets = np.array([[0.8, -0.1, 0.25], [0.72, 0.31, 0.25], [3.5, 0.0, 0.25],
                        [np.nan, 0.0, 0.25]])
    out = R.solve_release_batch(targets, ETA, backend="jax")
    assert out.q.shape == (4, 14) and out.rotation.shape == (4, 3, 3)
    np.testing.assert_array_equal(out.feasible, [True, True, False, False])
    assert int(out.status[2]) in (R.ReleaseStatus.NO_FEASIBLE_VELOCITY,
                                  R.ReleaseStatus.NOT_CONVERGED, R.ReleaseStatus.OUT_OF_DOMAIN)
    assert int(out.status[3]) == R.ReleaseStatus.INVALID_INPUT
    assert np.isinf(out.landing_error[3]) and np.all(np.isfinite(out.q))  # inf, never NaN
    bad = R.solve_release_batch(targets[:1], 5.0, backend="jax")
    assert int(bad.status[0]) == R.ReleaseStatus.ETA_OUT_OF_RANGE and not bool(bad.feasible[0])
    # A start that does not hold the box.
    q_bad = np.asarray(closure.default_start(), np.float32) + 0.2
    out = R.solve_release(targets[0], ETA, q0=jnp.asarray(q_bad), backend="jax")
    assert int(out.status) == R.ReleaseStatus.BAD_START and not bool(out.feasible)
    assert "does not hold the box" in R.status_message(out.status)


# --------------------------------------------------------------------------------------------
# check_release: each check fails on a state built to break it, and only that check.


def _hold(position=(0.5, 0.0, 0.4), rotation=None, box_size=(0.26, 0.26, 0.26)):
    q, res = closure.grasp_configuration(ROBOT, jnp.asarray(position), rotation,
                                         box_size=box_size)
    assert float(res) < closure.GRASP_IK_TOL
    return np.asarray(q)


def _drop_target(q, height=0.25):
    """The landing point of a box released at rest from q (straight down)."""
    _, p = ROBOT.object_pose(q)
    land, _ = ref.landing(np.asarray(p, float), np.zeros(3), ETA, height)
    return land


def _object_twist_dq(q, v, w):
    """Joint velocities that move both pads rigidly with the box at twist (v, w)."""
    gk = ROBOT.grasp_kinematics(q)
    tool_twists = np.asarray(gk.grasp, float).T @ np.concatenate([v, w])
    return np.linalg.lstsq(np.asarray(gk.jac_e, float), tool_twists, rcond=None)[0]


def _status(q, dq, target, **kw):
    out = R.check_release(q, dq, target, ETA, **kw)
    return R.ReleaseStatus(int(out.status)), out


def test_check_release_passes_a_held_box():
    q = _hold()
    status, out = _status(q, np.zeros(14), _drop_target(q))
    assert status == R.ReleaseStatus.OK and bool(out.feasible)
    assert float(out.landing_error) < 1e-4


def test_check_release_grasp_distance():
    q = _hold(box_size=(0.26, 0.2625, 0.26))  # pads 2.5 mm too far apart
    status, out = _status(q, np.zeros(14), _drop_target(q))
    assert status == R.ReleaseStatus.GRASP_DISTANCE
    np.testing.assert_allclose(float(out.pad_distance_error), 2.5e-3, atol=1e-5)
    q = _hold(box_size=(0.26, 0.2592, 0.26))  # 0.8 mm of squeeze: within 1 mm
    assert _status(q, np.zeros(14), _drop_target(q))[0] == R.ReleaseStatus.OK


def test_check_release_grasp_rotation():
    from jaxtoss.robot import box_grasp_poses

    r, p = box_grasp_poses(np.eye(3), np.array([0.5, 0.0, 0.4]), np.full(3, WIDTH))
    c, s = math.cos(math.radians(1.5)), math.sin(math.radians(1.5))
    spin_z = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # about the pad's normal
    r = np.asarray(r).copy()
    r[1] = r[1] @ spin_z
    q, res = closure.tool_pose_ik(ROBOT, r, p)
    assert float(res) < closure.GRASP_IK_TOL
    status, out = _status(np.asarray(q), np.zeros(14), _drop_target(q))
    assert status == R.ReleaseStatus.GRASP_ROTATION
    np.testing.assert_allclose(float(out.pad_rotation_error), math.radians(1.5), atol=1e-4)
    assert abs(float(out.pad_distance_error)) < 1e-5


def test_check_release_orientation():
    c, s = math.cos(math.radians(3.0)), math.sin(math.radians(3.0))
    tilt = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    q = _hold(rotation=jnp.asarray(tilt, jnp.float32))
    status, out = _status(q, np.zeros(14), _drop_target(q))
    assert status == R.ReleaseStatus.ORIENTATION
    np.testing.assert_allclose(float(out.orientation_error), math.radians(3.0), atol=1e-4)
    # The same state is fine when that tilt is what was requested.
    assert _status(q, np.zeros(14), _drop_target(q),
                   release_orientation=tilt)[0] == R.ReleaseStatus.OK


def test_check_release_spin():
    q = _hold()
    dq = _object_twist_dq(q, np.zeros(3), np.array([0.0, 0.0, 0.2]))  # 0.2 rad/s about z
    status, out = _status(q, dq, _drop_target(q))
    assert status == R.ReleaseStatus.SPIN
    np.testing.assert_allclose(float(out.spin), 0.2, rtol=1e-3)
    assert float(out.grasp_velocity_error) < 1e-4  # a rigid motion: the grasp is fine
    dq = _object_twist_dq(q, np.zeros(3), np.array([0.0, 0.0, 0.08]))
    assert _status(q, dq, _drop_target(q))[0] == R.ReleaseStatus.OK



def test_check_release_grasp_axis_speed():
    # A box moving along its y axis (between the pads) leaves the hands through a pad: with a
    # bound on that speed the check says INTO_PAD; off by default (inf), it passes.
    q = _hold()
    dq = _object_twist_dq(q, np.array([0.0, 0.3, 0.0]), np.zeros(3))
    land, _ = ref.landing(np.asarray(ROBOT.object_pose(q)[1], float), np.array([0, 0.3, 0]),
                          ETA, 0.25)
    assert _status(q, dq, land)[0] == R.ReleaseStatus.OK
    bounded = R.ReleaseConfig(max_grasp_axis_speed=0.2)
    assert _status(q, dq, land, config=bounded)[0] == R.ReleaseStatus.INTO_PAD
    dq_x = _object_twist_dq(q, np.array([0.3, 0.0, 0.0]), np.zeros(3))  # across the axis
    land_x, _ = ref.landing(np.asarray(ROBOT.object_pose(q)[1], float), np.array([0.3, 0, 0]),
                            ETA, 0.25)
    assert _status(q, dq_x, land_x, config=bounded)[0] == R.ReleaseStatus.OK


@pytest.mark.parametrize("backend", ["jax", "clarabel"])
def test_grasp_axis_bound_holds_and_the_states_still_land(backend):
    # Beyond the paper (the contact grasp of jaxtoss.sim): the release velocity along the
    # box's y axis is bounded in the top-level QP. Unbounded, these targets' releases move
    # along it at up to ~0.2 m/s; bounded at 0.05 m/s they still land (the solver moves the
    # release position instead), and the bound holds, recomputed by float64 kinematics.
    targets = REACHABLE[[0, 1, 3]]
    free = R.solve_release_batch(targets, ETA, backend=backend)
    bound = 0.05
    cfg = R.ReleaseConfig(max_grasp_axis_speed=bound)
    out = R.solve_release_batch(targets, ETA, backend=backend, config=cfg)
    axis_free = []
    for i, t in enumerate(targets):
        m = measures(out.q[i], out.dq[i])
        with jax.enable_x64(True):
            rot, _ = ROBOT.object_pose(np.asarray(out.q[i], float))
        speed = abs(float(np.asarray(rot)[:, 1] @ m["velocity"]))
        assert speed <= bound * (1 + 1e-3) + 1e-5, speed
        assert bool(out.feasible[i]), R.status_message(out.status[i])
        check_state(_at(out, i), t)
        mf = measures(free.q[i], free.dq[i])
        with jax.enable_x64(True):
            rot_f, _ = ROBOT.object_pose(np.asarray(free.q[i], float))
        axis_free.append(abs(float(np.asarray(rot_f)[:, 1] @ mf["velocity"])))
    assert max(axis_free) > 2 * bound, axis_free  # the bound is not idle on these targets

def test_check_release_velocity_level_grasp():
    q = _hold()
    gk = ROBOT.grasp_kinematics(q)
    z_left = np.asarray(gk.tools.rotation[0])[:, 2]
    twists = np.concatenate([-0.004 * z_left, np.zeros(3), 0.004 * z_left, np.zeros(3)])
    dq = np.linalg.lstsq(np.asarray(gk.jac_e, float), twists, rcond=None)[0]  # pads part
    status, out = _status(q, dq, _drop_target(q))
    assert status == R.ReleaseStatus.GRASP_VIOLATED
    assert 3e-3 < float(out.grasp_velocity_error) < 5e-3


def test_check_release_joint_limits():
    q = _hold()
    gk = ROBOT.grasp_kinematics(q)
    jac = np.concatenate([np.asarray(gk.jac_o, float),
                          np.asarray(closure.relative_jacobian(gk.tools, WIDTH), float)])
    self_motion = np.linalg.svd(jac)[2][-1]  # moves no pad: the arms' redundancy
    i = int(np.argmax(np.abs(self_motion) / ROBOT.dq_max))
    dq = self_motion * 1.05 * ROBOT.dq_max[i] / abs(self_motion[i])
    status, out = _status(q, dq, _drop_target(q))
    assert status == R.ReleaseStatus.JOINT_LIMITS and not bool(out.limits)
    assert _status(q, dq / 1.1, _drop_target(q))[0] == R.ReleaseStatus.OK


def test_check_release_landing():
    q = _hold()
    target = _drop_target(q)
    for offset, expected in ((0.06, R.ReleaseStatus.NO_FEASIBLE_VELOCITY),
                             (0.04, R.ReleaseStatus.OK)):
        status, out = _status(q, np.zeros(14), target + [offset, 0.0, 0.0])
        assert status == expected
        np.testing.assert_allclose(float(out.landing_error), offset, atol=1e-4)


# --------------------------------------------------------------------------------------------
# The SQP's parts and settings.


def test_polish_lands_within_millimetres_and_rescues_points():
    """Beyond the paper: polished candidates land within millimetres where the paper's rule
    (closest feasible velocity to the map's, first feasible state) stops at up to 5 cm."""
    targets = np.array([[0.8, -0.1, 0.25], [0.75, 0.2, 0.25], [0.85, 0.1, 0.25]])
    paper = R.ReleaseConfig(polish_iterations=0, accurate_tol=0.05)
    ours = R.solve_release_batch(targets, ETA)
    base = R.solve_release_batch(targets, ETA, config=paper)
    assert bool(np.all(ours.feasible))
    for i, target in enumerate(targets):
        err = check_state(_at(ours, i), target)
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
            assert check_state(_at(out, i), targets[i]) <= 0.01
    with pytest.raises(ValueError, match="method"):
        R.solve_release_batch(targets, ETA, method="pmap")


def test_queue_equals_one_solve_per_point():
    """``method="queue"``: 2 slots refilled every 3 iterations give each point the solve it
    gets alone (statuses, iterations within the float32 flip of a stopping test, accuracy),
    in the order of the points, bad rows included."""
    targets = np.array([[0.8, -0.1, 0.25], [np.nan, 0.0, 0.25], [0.72, 0.31, 0.25],
                        [3.0, 0.0, 0.25], [0.85, 0.1, 0.2], [0.7, 0.0, 0.1]])
    eta = np.array([ETA, ETA, ETA, ETA, 5.0, ETA])  # row 4: eta beyond the map's range
    a = R.solve_release_batch(targets, eta, method="loop")
    b = R.solve_release_batch(targets, eta, method="queue", slots=2, segment=3)
    np.testing.assert_array_equal(a.status, b.status)
    assert int(b.status[1]) == R.ReleaseStatus.INVALID_INPUT
    assert int(b.status[4]) == R.ReleaseStatus.ETA_OUT_OF_RANGE
    assert np.all(np.abs(np.asarray(a.iterations) - np.asarray(b.iterations)) <= 2)
    assert int(np.asarray(b.iterations).max()) > 3  # solves spanned several segments
    for i in (0, 2, 5):
        assert bool(b.feasible[i]) and check_state(_at(b, i), targets[i]) <= 0.01
    with pytest.raises(ValueError, match="slots"):
        R.solve_release_batch(targets, eta, method="queue", slots=0)
    with pytest.raises(ValueError, match="devices"):
        R.solve_release_batch(targets, eta, method="queue", devices=1)
    assert R.default_method() == "loop" and R.default_method(2) == "vmap"  # CPU; GPU: queue


def test_one_start_per_point_equals_single_solves():
    """``q0`` (n, 14): each point solved from its own start, as ``solve_release`` from it."""
    robot = R._default_robot()
    targets = np.array([[0.8, -0.1, 0.25], [0.72, 0.31, 0.25]])
    starts = np.stack([np.asarray(R.grasp_configuration(robot, np.array(p))[0])
                       for p in ((0.55, 0.0, 0.45), (0.4, 0.15, 0.25))])
    singles = [R.solve_release(t, ETA, q0=q) for t, q in zip(targets, starts, strict=True)]
    assert not np.allclose(singles[0].q, R.solve_release(targets[0], ETA).q, atol=1e-3)
    for method in ("loop", "vmap"):
        out = R.solve_release_batch(targets, ETA, q0=starts, method=method)
        for i, one in enumerate(singles):
            assert int(out.status[i]) == int(one.status)
            assert abs(int(out.iterations[i]) - int(one.iterations)) <= 2
            np.testing.assert_allclose(out.position[i], one.position, atol=2e-3)
    with pytest.raises(ValueError, match="q0"):
        R.solve_release_batch(targets, ETA, q0=starts[:1])
    with pytest.raises(ValueError, match="q0"):
        R.solve_release(targets[0], ETA, q0=starts)


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="landing_position"):
        R.solve_release(np.zeros(2), ETA)
    with pytest.raises(ValueError, match="backend"):
        R.solve_release(np.zeros(3), ETA, backend="qpoases")
    with pytest.raises(ValueError, match="q0"):
        R.solve_release(np.ones(3), ETA, q0=np.zeros(7))
    with pytest.raises(ValueError, match="box_size"):
        R.solve_release(np.ones(3), ETA, box_size=(0.2, 0.2))
    assert "joint limits" in R.status_message(R.ReleaseStatus.JOINT_LIMITS)


@pytest.mark.parametrize("backend", ["jax", "clarabel"])
def test_grasp_elimination_equals_the_equality_constrained_qp(x64, backend):
    """The SQP's QPs eliminate J_rel x = J_rel x_p on the null space of J_rel (with the spin
    rows as general inequalities); Clarabel on the original equality-constrained form
    (Eq. 21-23) must find the same optimum."""
    from jaxtoss.planning import qp as Q

    rng = np.random.default_rng(11)
    q = jnp.asarray(closure.default_start(), jnp.float64) + 0.1 * rng.standard_normal(14)
    gk = ROBOT.grasp_kinematics(q)
    jac_rel = closure.relative_jacobian(gk.tools, WIDTH)
    basis = RQ._grasp_basis(jac_rel)
    dq_max = jnp.asarray(ROBOT.dq_max, jnp.float64)
    cfg = R.ReleaseConfig(qp=Q.QPSettings())  # the QPs' own (tight) tolerances, not the SQP's
    j_w = gk.jac_o[3:]
    spin = jnp.full(3, 0.05)
    for target, offset in ((np.array([2.0, 0.5, 2.5]), None),  # top level: saturates
                           (np.array([0.3, -0.2, 0.4]), rng.standard_normal(14))):
        p1, q1 = Q.least_squares(gk.jac_o[:3], jnp.asarray(target))
        P, c = p1 + 1e-4 * jnp.eye(14), q1
        x_p = None if offset is None else 0.05 * jnp.asarray(offset)
        x, ok = RQ._solve_grasped(P, c, basis, -dq_max, dq_max, cfg, backend, offset=x_p,
                                 rows=j_w, rows_bound=spin)
        b_eq = jnp.zeros(6) if x_p is None else jac_rel @ x_p
        ref_sol = Q.solve(Q.make_qp(P, c, A_eq=jac_rel, b_eq=b_eq, lower=-dq_max, upper=dq_max,
                                    A_ineq=j_w, l_ineq=-spin, u_ineq=spin), backend="clarabel")
        assert bool(ok) and bool(ref_sol.converged)
        # The objective is flat to within the 1e-4 damping along some directions, so x is
        # determined to ~tol / damping (1e-9 / 1e-4); the objective itself to ~tol.
        np.testing.assert_allclose(x, ref_sol.x, atol=1e-5)
        obj = float(0.5 * x @ P @ x + c @ x)
        assert abs(obj - float(ref_sol.objective)) <= 1e-6 * max(1.0, abs(float(ref_sol.objective)))
        assert np.max(np.abs(np.asarray(jac_rel @ x - b_eq))) <= 1e-7
        assert np.all(np.abs(np.asarray(x)) <= np.asarray(dq_max) + 1e-7)
        assert np.all(np.abs(np.asarray(j_w @ x)) <= 0.05 + 1e-7)


def test_float64_solve_matches_the_checks(x64):
    """The whole SQP runs in float64 too (dtype kept); tolerances as in float32."""
    target = np.array([0.75, 0.2, 0.25])
    out = R.solve_release(target, ETA, backend="jax")
    assert out.q.dtype == np.float64 and out.velocity.dtype == np.float64
    assert bool(out.feasible), R.status_message(out.status)
    assert check_state(out, target) <= 0.01


def test_release_speed_is_the_minimum_where_the_limits_allow_it():
    """Eq. 18 from above: where the minimum-speed velocity from the returned release point is
    within the robot's reach (the top-level QP attains it, no joint at its velocity limit),
    the release speed is within 2% of that minimum (scipy-free: shooting's exact Newton)."""
    from jaxtoss.flight import shooting
    from jaxtoss.robot import dual_grasp_kinematics

    targets = np.array([[0.51, -0.052, 0.044], [0.521, 0.044, -0.004], [0.596, -0.129, -0.022],
                        [0.557, -0.147, 0.039], [0.613, -0.028, -0.025], [0.608, 0.066, -0.06]])
    out = R.solve_release_batch(targets, ETA)
    dq_max = jnp.asarray(ROBOT.dq_max, jnp.float32)
    attained = 0
    for i, target in enumerate(targets):
        assert bool(out.feasible[i])
        least = shooting.min_speed_release(target - np.asarray(out.position[i]), ETA)
        gk = dual_grasp_kinematics(ROBOT, jnp.asarray(out.q[i]))
        basis = RQ._grasp_basis(closure.relative_jacobian(gk.tools, WIDTH))
        dq, v, ok = RQ._top_level(gk, basis, jnp.asarray(least.velocity, jnp.float32), CFG,
                                 dq_max, "jax")
        free = (bool(ok) and float(jnp.linalg.norm(v - least.velocity)) < 5e-3
                and float(jnp.max(jnp.abs(dq) / dq_max)) < 0.999)
        speed = float(np.linalg.norm(out.velocity[i]))
        assert speed >= 0.97 * float(least.speed)  # a lower bound holds everywhere
        if free:
            attained += 1
            assert speed <= 1.02 * float(least.speed), (target, speed, float(least.speed))
    assert attained >= 3  # the test exercises the claim
