"""The place plan (the pick-and-place baseline of Sec. 7.3) and place episodes.

References: the flight by scipy (``scipy_reference``), the box pose and velocity by forward
kinematics of the returned joints in float64 (the kinematics are checked against MuJoCo in
``test_robot``), the timing by Eq. 33-37 written out here.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy_reference as ref

from jaxtoss import sim
from jaxtoss.flight.objects import TossObject
from jaxtoss.planning import placement as PL
from jaxtoss.planning import planner as P
from jaxtoss.planning.interception import InterceptStatus
from jaxtoss.planning.release import ReleaseStatus
from jaxtoss.robot import DualArm
from jaxtoss.status import status_message

ROBOT = DualArm.default()
BOX = TossObject.paper_box()
TRAY = np.array([0.75, 2.0, 0.25])
PLACE = PL.PlaceConfig()


@pytest.mark.parametrize("speed, y0", [(0.1, 0.8), (0.3, 2.0), (0.45, 2.0)])
def test_the_place_plan_puts_the_box_down_on_the_tray_at_its_velocity(speed, y0):
    belt = np.array([0.0, -speed, 0.0])
    tray = TRAY.copy()
    tray[1] = y0
    plan = jax.tree.map(np.asarray, PL.plan_place(tray, belt))
    assert int(plan.status) == P.PlanStatus.OK, status_message(plan.status)
    icpt = plan.intercept
    # The intercept: the tray path's point closest to the placing point (y = 0 here).
    np.testing.assert_allclose(icpt.position, tray + float(icpt.time) * belt, atol=1e-5)
    np.testing.assert_allclose(icpt.position[:2], PLACE.point, atol=1e-5)
    np.testing.assert_allclose(plan.landing_position, icpt.position + [0, 0, BOX.half_height],
                               atol=1e-6)
    # The placing state from forward kinematics of the returned joints (float64): the box
    # level, its bottom `clearance` above the tray, moving with the tray, the grasp kept.
    with jax.enable_x64(True):
        q, dq = np.asarray(plan.release.q, float), np.asarray(plan.release.dq, float)
        rot, pos = ROBOT.object_pose(q)
        jac_o = np.asarray(ROBOT.object_jacobian(q))
    vel, spin = jac_o[:3] @ dq, jac_o[3:] @ dq
    np.testing.assert_allclose(vel, belt, atol=2e-4)
    assert np.linalg.norm(spin) < 1e-3
    np.testing.assert_allclose(np.asarray(rot), np.eye(3), atol=2e-3)
    assert abs(pos[2] - BOX.half_height - TRAY[2] - PLACE.clearance) < 2e-4
    assert bool(plan.release.check.feasible) and int(plan.release.status) == ReleaseStatus.OK
    # The drop, integrated by scipy, lands on the intercept when the tray is there.
    land, t_fall = ref.landing(np.asarray(pos), vel, BOX.eta, plan.landing_position[2])
    assert np.linalg.norm(land - plan.landing_position) < 1e-3
    np.testing.assert_allclose(plan.flight_time, t_fall, atol=1e-3)
    np.testing.assert_allclose(t_fall, np.sqrt(2 * PLACE.clearance / 9.81), rtol=1e-2)
    # Eq. 33-37: start, move, release, drop; the tray arrives.
    go = plan.state_to_go
    np.testing.assert_allclose(float(plan.start_time) + float(go.interception_duration),
                               float(icpt.time), atol=1e-4)
    np.testing.assert_allclose(float(go.interception_duration),
                               float(plan.motion.duration) + float(plan.flight_time), atol=1e-4)
    assert float(plan.start_time) >= 0.0


def test_jit_and_vmap_agree_with_plan_place():
    targets = np.array([[0.75, 2.0, 0.25], [0.75, 1.5, 0.25], [0.75, 2.4, 0.25]])
    velocities = np.array([[0.0, -0.3, 0.0], [0.0, -0.2, 0.0], [0.0, -0.45, 0.0]])
    robot, _, _, q0, size, r_des, _ = P._prepared(None, None, None, BOX, jnp.float32)
    batched = jax.jit(jax.vmap(
        lambda p, v: PL.place_kernel(robot, p, v, BOX.eta, q0, size, r_des)))(
            jnp.asarray(targets, jnp.float32), jnp.asarray(velocities, jnp.float32))
    for i in range(3):
        one = PL.plan_place(targets[i], velocities[i])
        assert int(batched.status[i]) == int(one.status) == P.PlanStatus.OK
        np.testing.assert_allclose(batched.release.q[i], one.release.q, atol=1e-4)
        np.testing.assert_allclose(batched.start_time[i], one.start_time, atol=1e-4)


def test_float64_matches_float32(x64):
    belt = np.array([0.0, -0.3, 0.0])
    plan64 = PL.plan_place(TRAY, belt)
    assert plan64.release.q.dtype == jnp.float64
    assert int(plan64.status) == P.PlanStatus.OK
    with jax.enable_x64(False):
        plan32 = PL.plan_place(np.float32(TRAY), np.float32(belt))
    np.testing.assert_allclose(plan64.release.position, plan32.release.position, atol=1e-4)
    np.testing.assert_allclose(plan64.start_time, plan32.start_time, atol=1e-3)
    # float64 holds the velocity to the solver's rounding floor.
    np.testing.assert_allclose(plan64.release.velocity, belt, atol=1e-9)


def test_bad_input_and_out_of_reach_get_statuses():
    s = P.PlanStatus
    bad = PL.plan_place([np.nan, 2.0, 0.25], [0.0, -0.3, 0.0])
    assert int(bad.status) == s.INVALID_INPUT
    assert all(np.all(np.isfinite(np.asarray(x))) for x in
               (bad.release.q, bad.release.dq, bad.landing_position))
    # The tray reaches the placing point only after the horizon (10 s): no intercept.
    slow = PL.plan_place(TRAY, [0.0, -0.1, 0.0])
    assert int(slow.status) == s.NO_INTERCEPT
    assert int(slow.intercept.status) == InterceptStatus.NO_TOSSABLE_POINT
    # A belt out of the arms' reach: no feasible placing state.
    far = PL.plan_place([1.6, 2.0, 0.25], [0.0, -0.3, 0.0])
    assert int(far.status) == s.NO_FEASIBLE_RELEASE
    assert int(far.release.status) != ReleaseStatus.OK
    # A stroke the robot cannot make any more: placed further down the belt, or too late.
    near = PL.plan_place([0.75, 0.3, 0.25], [0.0, -0.3, 0.0])
    assert int(near.status) in (s.OK, s.TOO_LATE, s.NO_FEASIBLE_RELEASE)
    if int(near.status) == s.OK:
        assert float(near.intercept.position[1]) < 0.0 and float(near.start_time) >= 0.0
    for kwargs in ({"clearance": 0.0}, {"point": (0.7,)}, {"ik_iterations": 0},
                   {"ik_tol": -1.0}):
        with pytest.raises(ValueError):
            PL.PlaceConfig(**kwargs)
    with pytest.raises(ValueError, match="target_position"):
        PL.plan_place(np.zeros((2, 3)), [0.0, -0.3, 0.0])
    with pytest.raises(ValueError, match="strategy"):
        sim.KinematicConfig(strategy="throw")


def test_place_episodes_land_softly_in_the_tray():
    """Closed loop, kinematic plant: the box is released over the tray at its velocity."""
    scenario = sim.Scenario()
    ep = sim.simulate(scenario, n_episodes=2, strategy="place", key=jax.random.key(3))
    assert np.all(np.asarray(ep.status) == sim.EpisodeStatus.OK)
    assert np.all(np.linalg.norm(np.asarray(ep.landing_error), axis=-1) < 0.01)
    v_rel = np.asarray(ep.release_velocity) - np.array([0.0, -scenario.profile.speed, 0.0])
    assert np.all(np.linalg.norm(v_rel, axis=-1) < 0.05)
    z_rel = np.asarray(ep.release_position)[:, 2] - (TRAY[2] + BOX.half_height)
    assert np.all(np.abs(z_rel - PLACE.clearance) < 0.01)
    assert np.all(np.isfinite(np.asarray(ep.cycle_time)))
    # The strategy is the agent's: the same through the config.
    cfg = dataclasses.replace(sim.KinematicConfig(), strategy="place")
    again = sim.simulate(scenario, n_episodes=2, config=cfg, key=jax.random.key(3))
    np.testing.assert_array_equal(np.asarray(again.landing_error), np.asarray(ep.landing_error))
