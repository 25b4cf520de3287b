"""The toss planner (plan_toss, replan, plan_kernel), checked without Hydra against independent
references: scipy's integration of Eq. 8 for the flight, forward kinematics for the release,
the target's path and Eq. 33-37 by hand."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy_reference as ref

from jaxtoss.flight.objects import TossObject
from jaxtoss.learning.mixture import GMM
from jaxtoss.planning import planner as P
from jaxtoss.planning.release import ReleaseStatus, default_start
from jaxtoss.planning.workspace import TossableWorkspace
from jaxtoss.robot import DualArm
from jaxtoss.status import status_message

ROBOT = DualArm.default()
BOX = TossObject.paper_box()
TRAY = np.array([0.75, 2.0, 0.25])
BELT = np.array([0.0, -0.3, 0.0])


@pytest.fixture(scope="module")
def plan():
    return jax.tree.map(np.asarray, P.plan_toss(TRAY, BELT))


def _release_flight(q, dq, eta, height):
    """Release position and velocity from forward kinematics, flight by scipy."""
    with jax.enable_x64(True):
        _, pos = ROBOT.object_pose(np.asarray(q, float))
        vel = np.asarray(ROBOT.object_jacobian(np.asarray(q, float)))[:3] @ np.asarray(dq, float)
    land, t = ref.landing(np.asarray(pos), vel, eta, height)
    return np.asarray(pos), vel, land, t


def test_the_default_plan_lands_on_the_tray_in_time(plan):
    assert int(plan.status) == P.PlanStatus.OK, status_message(plan.status)
    icpt = plan.intercept
    # The intercept lies on the tray's predicted path, the box's centre half its height above.
    np.testing.assert_allclose(icpt.position, TRAY + float(icpt.time) * BELT, atol=1e-5)
    np.testing.assert_allclose(plan.landing_position, icpt.position + [0, 0, BOX.half_height],
                               atol=1e-6)
    assert bool(icpt.tossable) and float(icpt.likelihood) >= float(
        TossableWorkspace.default().threshold)
    # The release lands there under an independent integration of Eq. 8.
    pos, vel, land, t_flight = _release_flight(plan.release.q, plan.release.dq, BOX.eta,
                                               plan.landing_position[2])
    assert land is not None
    assert np.linalg.norm(land - plan.landing_position) <= 0.05
    np.testing.assert_allclose(plan.release.position, pos, atol=1e-4)
    np.testing.assert_allclose(plan.flight_time, t_flight, atol=2e-3)
    # Eq. 33-37: the robot starts, moves, releases; the box flies; the tray arrives.
    go = plan.state_to_go
    np.testing.assert_allclose(float(plan.start_time) + float(go.interception_duration),
                               float(icpt.time), atol=1e-4)
    np.testing.assert_allclose(float(go.interception_duration),
                               float(plan.motion.duration) + float(plan.flight_time), atol=1e-4)
    np.testing.assert_allclose(go.position, TRAY + float(plan.start_time) * BELT, atol=1e-4)
    assert float(plan.start_time) >= 0.0
    # The map's minimum speed from the release point is a lower bound of the planned speed.
    assert float(plan.min_speed) <= np.linalg.norm(plan.release.velocity) * 1.02
    assert status_message(plan.status) == "ok"


def test_jit_and_vmap_over_targets_agree_with_plan_toss():
    targets = np.array([[0.75, 2.0, 0.25], [0.7, 1.6, 0.25], [0.8, 2.3, 0.2]])
    velocities = np.array([[0.0, -0.3, 0.0], [0.0, -0.2, 0.0], [0.0, -0.45, 0.0]])
    ws = TossableWorkspace.default().astype(jnp.float32)
    from jaxtoss.learning.throwing_map import ThrowingMap

    tmap = ThrowingMap.default().astype(jnp.float32)
    q0 = jnp.asarray(default_start(), jnp.float32)
    batched = jax.jit(jax.vmap(
        lambda p, v: P.plan_kernel(ROBOT, tmap, ws, p, v, BOX.eta, q0, jnp.asarray(BOX.size),
                                   jnp.eye(3))))(jnp.asarray(targets, jnp.float32),
                                                 jnp.asarray(velocities, jnp.float32))
    assert batched.release.q.shape == (3, 14)
    for i in range(3):
        one = P.plan_toss(targets[i], velocities[i])
        assert int(one.status) == int(batched.status[i]) == P.PlanStatus.OK
        np.testing.assert_allclose(one.intercept.time, batched.intercept.time[i], atol=1e-4)
        # The same intercept, so the same landing point; the SQP's iterates differ in the
        # last float32 bits under vmap (both sides of each branch are computed), so the two
        # release states may be different feasible ones: each lands on the target (checked
        # by the exact model inside ``feasible``), and they lie close (< 1 cm, measured 4 mm).
        np.testing.assert_allclose(one.landing_position, batched.landing_position[i], atol=1e-4)
        assert bool(one.release.feasible) and bool(batched.release.feasible[i])
        np.testing.assert_allclose(one.release.position, batched.release.position[i], atol=1e-2)


def test_new_targets_do_not_recompile():
    P.plan_toss(TRAY, BELT)
    before = P._plan_jit._cache_size()
    for y in (1.7, 2.2, 2.6):
        P.plan_toss(np.array([0.75, y, 0.25]), np.array([0.0, -0.35, 0.0]))
    assert P._plan_jit._cache_size() == before


def test_replan_warm_starts_from_the_plan(plan):
    moved = TRAY + 0.1 * BELT  # 0.1 s later
    again = P.replan(plan, moved, BELT)
    cold = P.plan_toss(moved, BELT)
    assert int(again.status) == P.PlanStatus.OK
    # Seeded with the planned release configuration: the SQP starts next to its answer.
    assert int(again.release.iterations) <= int(cold.release.iterations)
    assert int(again.release.iterations) <= 3
    np.testing.assert_allclose(again.intercept.time, float(plan.intercept.time) - 0.1,
                               atol=2e-3)
    np.testing.assert_allclose(again.release.position, plan.release.position, atol=0.02)


def _blob_workspace(center, eta=BOX.eta, spread=0.05):
    """A stand-in tossable workspace: one Gaussian blob (tossable near ``center`` only)."""
    gmm = GMM(jnp.ones(1), jnp.asarray([center], jnp.float32),
              jnp.asarray([np.eye(3) * spread**2], jnp.float32))
    return TossableWorkspace.from_gmm(gmm, 1.0, eta)


def test_each_status_has_a_case():
    s = P.PlanStatus
    # A standing tray out of reach, and one moving away: nothing to intercept.
    out = P.plan_toss(TRAY, np.zeros(3))
    assert int(out.status) == s.NO_INTERCEPT and not bool(out.intercept.tossable)
    assert np.isinf(float(out.start_time))
    assert int(P.plan_toss(TRAY, -BELT).status) == s.NO_INTERCEPT
    # Far too fast for the robot: one coherent outcome.
    fast = P.plan_toss(TRAY, np.array([0.0, -5.0, 0.0]))
    assert int(fast.status) == s.TOO_LATE
    assert "in time" in status_message(fast.status)
    assert np.isinf(float(fast.start_time))
    tried = np.asarray(fast.candidates.tried)
    assert tried.any() and not np.asarray(fast.candidates.usable).any()
    # A workspace that calls an unreachable stretch of the path tossable: every release
    # solve there fails.
    far = _blob_workspace([1.6, 0.0, 0.38])
    out = P.plan_toss(np.array([1.6, 1.0, 0.25]), BELT, workspace=far)
    assert int(out.status) == s.NO_FEASIBLE_RELEASE
    statuses = np.asarray(out.candidates.release_status)[np.asarray(out.candidates.tried)]
    assert statuses.size and np.all(statuses != ReleaseStatus.FEASIBLE)
    # Bad input: statuses, finite outputs.
    bad = P.plan_toss(np.array([np.nan, 2.0, 0.25]), BELT)
    assert int(bad.status) == s.INVALID_INPUT
    assert np.all(np.isfinite(np.asarray(bad.release.q)))
    odd = _blob_workspace([0.75, 0.0, 0.38], eta=5.0)
    assert int(P.plan_toss(TRAY, BELT, workspace=odd, eta=5.0).status) == s.ETA_OUT_OF_RANGE
    q_bad = np.asarray(default_start(), np.float32) + 0.3
    assert int(P.plan_toss(TRAY, BELT, q0=q_bad).status) == s.BAD_START


def test_a_standing_tray_in_reach_is_tossed_onto_now():
    out = P.plan_toss(np.array([0.75, 0.0, 0.25]), np.zeros(3))
    assert int(out.status) == P.PlanStatus.OK
    assert float(out.start_time) == 0.0 and float(out.intercept.time) == 0.0
    assert float(out.release.landing_error) <= 0.05


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="target_position"):
        P.plan_toss(np.zeros(2), BELT)
    with pytest.raises(ValueError, match="target_velocity"):
        P.plan_toss(TRAY, np.zeros((2, 3)))
    with pytest.raises(ValueError, match="eta"):
        P.plan_toss(TRAY, BELT, eta=0.05)  # the shipped workspace is the paper box's
    with pytest.raises(ValueError, match="backend"):
        P.PlannerConfig(backend="qpoases")


def test_a_level_target_ignores_the_vertical_velocity_noise():
    """``level_target`` (default): the belt is level, so a vertical velocity estimate (noise)
    does not lift the intercept off it; switched off, the 3-D path does, by ``t v_z``."""
    noisy = BELT + np.array([0.0, 0.0, 0.02])
    level = jax.tree.map(np.asarray, P.plan_toss(TRAY, noisy))
    flat = jax.tree.map(np.asarray, P.plan_toss(TRAY, BELT))
    assert int(level.status) == P.PlanStatus.OK
    np.testing.assert_allclose(level.intercept.position, flat.intercept.position, atol=1e-6)
    np.testing.assert_allclose(level.release.dq, flat.release.dq, atol=1e-5)
    assert abs(float(level.intercept.position[2]) - TRAY[2]) < 1e-6
    tilted = jax.tree.map(np.asarray, P.plan_toss(
        TRAY, noisy, config=P.PlannerConfig(level_target=False)))
    t_i = float(tilted.intercept.time)
    np.testing.assert_allclose(float(tilted.intercept.position[2]), TRAY[2] + 0.02 * t_i,
                               atol=1e-5)
