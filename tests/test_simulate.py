"""Closed-loop episodes on the kinematic backend (``jaxtoss.sim.simulate``).

Compile time rules this file: each distinct Scenario, configuration, batch size or trace
flag compiles the episode program anew (about 30-50 s on a CPU), so every test shares a few
module-scoped runs:

* ``run``: ``Scenario(duration=11.0)`` (constant 0.30 m/s), 4 episodes in one batch of 4,
  ``n_trace=1`` (the batch program, then the trace program for episode 0);
* ``run_batch3``: the same 4 episodes in batches of 3 (the last one padded);
* ``reverse``: a belt reversing for good, 2 episodes, one reversal before the robot starts and
  one while it reaches for the box.

References, independent of the code under test: the box's flight integrated by
``scipy.integrate.solve_ivp`` (``tests/scipy_reference.py``: Eq. 8, drag ``-eta |v| v`` and
g = 9.81, to the landing plane, descending), the tray's motion (0.30 m/s along -y) and the
tray frame written out by hand, the release accuracy computed here in numpy.

Not covered (compile time): ``method="vmap"`` (a vmapped program compiles in over a minute on
a CPU); ``test_vmap_agrees_with_map`` and ``test_vmapped_replan_rule_changes_no_episode`` run it
with ``JAXTOSS_SLOW=1``.

Tolerances are float32's and stated where used.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtoss.flight.objects import TossObject
from jaxtoss.motion import controller as C
from jaxtoss.motion import estimation as E
from jaxtoss.motion.periodic import PeriodicConfig
from jaxtoss.robot import dual_tool_kinematics
from jaxtoss.robot.closure import grasp_error
from jaxtoss.sim import (
    BeltProfile,
    Episodes,
    EpisodeStatus,
    KinematicConfig,
    Scenario,
    prepare_models,
    release_accuracy,
    sample_episode,
    simulate,
)
from jaxtoss.sim import agent as AG

sys.path.insert(0, str(Path(__file__).parent))
import scipy_reference as ref  # noqa: E402

Phase = C.Phase
SCENARIO = Scenario(duration=11.0)  # the paper's constant 0.30 m/s trial, shortened
# Reversal for good at t_e ~ U(1.0, 4.6) s; the robot would start near 3.4 s (key 0: episode
# 0 reverses at 1.38 s, episode 1 at 4.30 s, both checked in the test).
REVERSE = dataclasses.replace(SCENARIO, profile=BeltProfile(kind="reverse",
                                                            event_window=(1.0, 4.6)))
KEY = jax.random.key(0)
N = 4
DT = SCENARIO.control_dt
SPEED = 0.30
BELT = np.array([0.0, -1.0, 0.0])
ETA = SCENARIO.object.eta

FIELDS = [f for f in Episodes._fields if f != "trace"]


def _np(ep: Episodes, name):
    return np.asarray(getattr(ep, name))


@pytest.fixture(scope="module")
def models():
    return prepare_models(SCENARIO)


@pytest.fixture(scope="module")
def run(models) -> Episodes:
    return simulate(SCENARIO, n_episodes=N, batch_size=N, key=KEY, models=models,
                    method="map", n_trace=1)


@pytest.fixture(scope="module")
def run_batch3(models) -> Episodes:
    return simulate(SCENARIO, n_episodes=N, batch_size=3, key=KEY, models=models, method="map")


@pytest.fixture(scope="module")
def reverse(models) -> Episodes:
    # The models depend on the object only: the constant trial's serve.
    return simulate(REVERSE, n_episodes=2, key=KEY, models=models, method="map")


def _tray(t):
    """The tray's surface centre at t (0.30 m/s along -y from (0.75, 2.0, 0.25), no offset)."""
    t = np.asarray(t, float)[..., None]
    return np.asarray(SCENARIO.tray_start) + SPEED * t * BELT


# --------------------------------------------------------------------------------------------
# The constant-speed trial.


def test_constant_speed_episodes_land_in_the_tray(run):
    np.testing.assert_array_equal(_np(run, "status"), EpisodeStatus.OK)
    assert np.all(_np(run, "in_tray"))
    err = np.linalg.norm(_np(run, "landing_error"), axis=-1)
    assert np.all(err < 0.02), err


def test_landing_is_the_flight_from_the_actual_release(run):
    x_r, v_r = _np(run, "release_position"), _np(run, "release_velocity")
    t_r, t_l = _np(run, "release_time"), _np(run, "landing_time")
    land, tray, err = (_np(run, n) for n in ("landing_position", "tray_position_at_landing",
                                             "landing_error"))
    for i in range(N):
        p, t = ref.landing(x_r[i], v_r[i], ETA, SCENARIO.landing_height)
        assert p is not None
        # float32 against a float64 DOP853 flight: 2e-5 m and 1e-4 s (measured 3e-7 m). The
        # drag moves these ~0.21 s flights' landings by 0.04-0.15 mm: a tolerance of 0.1 mm
        # would not see it missing (checked below).
        np.testing.assert_allclose(land[i], p, atol=2e-5)
        assert float(t_l[i]) == pytest.approx(float(t_r[i]) + t, abs=1e-4)
        # The tray when the box lands, and the error in the tray frame: x across the belt
        # (world x), y along it (world -y) (float32: 1e-5 m).
        np.testing.assert_allclose(tray[i], _tray(t_l[i]), atol=1e-5)
        d = land[i] - tray[i]
        np.testing.assert_allclose(err[i], [d[0], -d[1]], atol=1e-5)
    without_drag = [ref.landing(x_r[i], v_r[i], 0.0, SCENARIO.landing_height)[0]
                    for i in range(N)]
    assert np.max(np.abs(np.asarray(without_drag) - land)) > 1e-4  # 5x the tolerance


def test_release_matches_the_plan(run):
    x, v = _np(run, "release_position").astype(float), _np(run, "release_velocity").astype(float)
    xp = _np(run, "planned_release_position").astype(float)
    vp = _np(run, "planned_release_velocity").astype(float)
    pos = np.linalg.norm(x - xp, axis=-1)
    speed = (np.linalg.norm(v, axis=-1) - np.linalg.norm(vp, axis=-1)) / np.linalg.norm(vp,
                                                                                          axis=-1)
    cos = np.sum(v * vp, axis=-1) / (np.linalg.norm(v, axis=-1) * np.linalg.norm(vp, axis=-1))
    angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    # The motion issue's release accuracy: 1 cm, 3 %, 3 degrees.
    assert np.all(pos < 0.01), pos
    assert np.all(np.abs(speed) < 0.03), speed
    assert np.all(angle < 3.0), angle
    # The planned release is a real toss (upwards, over a metre per second).
    assert np.all(vp[:, 2] > 0.3) and np.all(np.linalg.norm(vp, axis=-1) > 0.8)
    acc = release_accuracy(run)
    np.testing.assert_allclose(acc.position_error, pos, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(acc.speed_error_percent, 100 * speed, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(acc.direction_error_deg, angle, atol=1e-3)


def test_same_key_same_episodes_and_another_key_others(run, models):
    again = simulate(SCENARIO, n_episodes=N, batch_size=N, key=KEY, models=models, method="map")
    for name in FIELDS:
        np.testing.assert_array_equal(_np(again, name), _np(run, name), err_msg=name)
    other = simulate(SCENARIO, n_episodes=N, batch_size=N, key=jax.random.key(1), models=models,
                     method="map")
    # The measurement noise differs: so do the estimates, the plans and the releases.
    assert not np.array_equal(_np(other, "release_position"), _np(run, "release_position"))


def test_batch_size_does_not_change_an_episode(run, run_batch3):
    for name in FIELDS:
        np.testing.assert_array_equal(_np(run_batch3, name), _np(run, name), err_msg=name)
    # Nor does n_trace: the batch part of the traced run is the plain run.
    assert run_batch3.trace is None and run.trace is not None


@pytest.mark.skipif(os.environ.get("JAXTOSS_SLOW") != "1",
                    reason="vmap compiles for over a minute on a CPU: JAXTOSS_SLOW=1 runs it")
def test_vmap_agrees_with_map(run, models):
    v = simulate(SCENARIO, n_episodes=N, batch_size=N, key=KEY, models=models, method="vmap")
    # Not bit-identical: the batched kernels round differently, which can move the release
    # by a control tick (measured: 1 tick, 6 mm of release position, 1.4 mm of landing).
    np.testing.assert_array_equal(_np(v, "status"), _np(run, "status"))
    np.testing.assert_allclose(_np(v, "release_time"), _np(run, "release_time"),
                               atol=1.01 * DT)
    np.testing.assert_allclose(_np(v, "landing_error"), _np(run, "landing_error"), atol=5e-3)


def _requests(usable, lost, seed=0):
    rng = np.random.default_rng(seed)
    b = len(usable)
    est = E.TargetEstimate(jnp.asarray(rng.normal(size=(b, 3)), jnp.float32),
                           jnp.asarray(rng.normal(size=(b, 3)), jnp.float32),
                           jnp.asarray(rng.uniform(size=b), jnp.float32),
                           jnp.broadcast_to(jnp.eye(6), (b, 6, 6)), jnp.zeros(b, jnp.int32))
    return AG.ReplanRequest(jnp.asarray(usable), jnp.asarray(lost), est,
                            jnp.asarray(rng.normal(size=(b, 14)), jnp.float32),
                            jnp.asarray(rng.normal(size=(b, 14)), jnp.float32),
                            jnp.asarray(rng.uniform(size=b), jnp.float32))


def _stand_in_plans(r):
    """A pytree of batch-leading arrays from a batch of requests, row by row; rows marked not
    usable give -1 (were they scattered back, the test would see them)."""
    u = r.usable
    a = jnp.where(u[:, None], r.q0 * 2 + r.time[:, None] + r.lost[:, None], -1.0)
    b = jnp.where(u, r.estimate.position.sum(-1) * r.estimate.average_speed, -1.0)
    return a, {"b": b, "n": jnp.where(u, jnp.int32(7), -1)}


@pytest.mark.parametrize("slots", [1, 2, 3, 6])
def test_replan_rounds_plan_the_usable_members_only(slots):
    """``plans_in_rounds`` (``KinematicConfig.replan_slots``): the usable members get the
    whole batch's plans, the others keep their old ones, in any number of rounds (the last
    one padded), jitted."""
    usable = np.array([True, False, True, True, False, True, False])
    lost = np.array([False, False, True, False, True, True, False])
    req = _requests(usable, lost)
    old = (jnp.full((7, 14), 5.0), {"b": jnp.zeros(7), "n": jnp.arange(7, dtype=jnp.int32)})
    full = _stand_in_plans(req)
    got = jax.jit(lambda r, o: AG.plans_in_rounds(r, o, _stand_in_plans, slots))(req, old)
    want = jax.tree.map(lambda f, o: np.where(usable.reshape((7,) + (1,) * (f.ndim - 1)), f, o),
                        full, old)
    for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
        np.testing.assert_array_equal(np.asarray(g), np.asarray(w))
    none = AG.plans_in_rounds(req._replace(usable=jnp.zeros(7, bool)), old, _stand_in_plans,
                              slots)
    for g, o in zip(jax.tree.leaves(none), jax.tree.leaves(old), strict=True):
        np.testing.assert_array_equal(np.asarray(g), np.asarray(o))
    with pytest.raises(ValueError, match="replan_slots"):
        KinematicConfig(replan_slots=-1)


@pytest.mark.skipif(os.environ.get("JAXTOSS_SLOW") != "1",
                    reason="vmap compiles for minutes on a CPU: JAXTOSS_SLOW=1 runs it")
def test_vmapped_replan_rule_changes_no_episode(models, monkeypatch):
    """Under ``jax.vmap`` ``agent_replan`` runs its batching rule (``agent_replan_batch``: a
    re-plan computed only in periods where some member re-plans), with or without rounds of
    ``replan_slots``; member by member the episodes equal those of the plain vmapped
    re-plan (its cond a select: every member planning at every period): the same statuses
    and release ticks, floats to 1e-4 (two programs fuse their arithmetic differently, and
    the stroke's IK carries the last bits into the release: measured 3.2e-5 m/s of release
    velocity, 1.3e-6 m of landing). A pull-back during the transport makes members re-plan
    while carrying the box (the carrying planner's branch)."""
    from jaxtoss.sim import agent as AG
    from jaxtoss.sim import kinematic as K

    scen = dataclasses.replace(SCENARIO, duration=12.0, profile=BeltProfile(
        kind="pull_back", event_window=(3.6, 4.4), pull_back_speed=-0.15,
        pull_back_duration=1.0))
    cfg = KinematicConfig()
    keys = jax.random.split(KEY, 4)

    def batch(cfg):
        return jax.jit(jax.vmap(lambda k: K.episode(scen, models, k, cfg)[0]))(keys)

    ruled = batch(cfg)
    rounds = batch(dataclasses.replace(cfg, replan_slots=1))  # one member a round
    monkeypatch.setattr(AG, "agent_replan", AG._agent_replan_one)
    plain = batch(cfg)
    # Rounds plan sub-batches of another width, whose kernels round differently, and the
    # release solve stops within its tolerance elsewhere on the family of releases that land
    # on the intercept (measured 2026-12-22, one member a round: 1.4 mm and 6.7 mm/s of
    # release state, 0.18 mm of landing position); the decisions (statuses, release ticks)
    # are the same.
    for other, tol in ((plain, None), (rounds, 2e-3)):
        for name in FIELDS:
            a, b = _np(ruled, name), _np(other, name)
            if np.issubdtype(a.dtype, np.floating) and name != "release_time":
                t = 1e-4 if tol is None else (10 * tol if "release" in name else tol)
                np.testing.assert_allclose(a, b, rtol=t, atol=t, err_msg=name)
            else:
                np.testing.assert_array_equal(a, b, err_msg=name)
    # Some member re-planned while carrying: its release came later than the unperturbed one
    # would (about 6 s), or it retreated.
    rt = _np(ruled, "release_time")
    assert np.any(~np.isfinite(rt) | (rt > 6.5))


# --------------------------------------------------------------------------------------------
# The conventions: inf for "does not exist", never NaN.


def _check_conventions(ep: Episodes):
    for name in FIELDS:
        a = _np(ep, name)
        if np.issubdtype(a.dtype, np.floating):
            assert not np.any(np.isnan(a)), name
    released = np.isfinite(_np(ep, "release_time"))
    landed = np.isfinite(_np(ep, "landing_time"))
    assert np.all(landed <= released)
    for name in ("release_position", "release_velocity", "planned_release_position",
                 "planned_release_velocity"):
        a = _np(ep, name)
        np.testing.assert_array_equal(np.all(np.isfinite(a), axis=-1), released, err_msg=name)
        assert np.all(np.isinf(a[~released])), name
    for name in ("landing_position", "tray_position_at_landing", "landing_error"):
        a = _np(ep, name)
        np.testing.assert_array_equal(np.all(np.isfinite(a), axis=-1), landed, err_msg=name)
        assert np.all(np.isinf(a[~landed])), name
    assert not np.any(_np(ep, "in_tray")[~landed])
    assert np.all(np.isinf(_np(ep, "landing_time")[~released]))
    ok = _np(ep, "status") == EpisodeStatus.OK
    np.testing.assert_array_equal(ok, _np(ep, "in_tray"))


def test_episode_fields_follow_the_conventions(run, reverse):
    _check_conventions(run)
    _check_conventions(reverse)
    # A completed toss: everything exists, in order.
    t_r, t_l, cycle = (_np(run, n) for n in ("release_time", "landing_time", "cycle_time"))
    assert np.all(np.isfinite(cycle)) and np.all(cycle > 0)
    assert np.all((0 < t_r) & (t_r < t_l) & (t_l < SCENARIO.duration))
    assert _np(run, "status").dtype == np.int32 and _np(run, "in_tray").dtype == bool


# --------------------------------------------------------------------------------------------
# Event-triggered re-plans (KinematicConfig.replan_tolerance).


def _agent_with_plan(models, cfg, t, plan_time, ahead, offset=(0.0, 0.0, 0.0)):
    """An agent at time ``t`` that has seen 1 s of exact frames of the 0.30 m/s tray and holds
    an OK plan made at ``plan_time`` whose intercept the tray reaches ``ahead`` s after it
    (the intercept point moved by ``offset``)."""
    agent = AG.agent_init(models, cfg)
    times = np.arange(121) / 120.0
    _, est = E.filter_track(times, _tray(times), cfg.estimator, return_state=True)
    intercept = _tray(plan_time + ahead) + np.asarray(offset)
    plan = agent.plan._replace(intercept=agent.plan.intercept._replace(
        position=jnp.asarray(intercept, jnp.float32), time=jnp.float32(ahead)),
        start_time=jnp.float32(ahead - 1.0))  # the robot due to start 1 s before
    return agent._replace(est=est, plan=plan, mplan=agent.mplan._replace(ok=jnp.array(True)),
                          record=agent.record._replace(ever_planned=jnp.array(True),
                                                       plan_time=jnp.float32(plan_time)))


def test_a_due_replan_is_skipped_while_the_plan_still_predicts_the_target(models):
    cfg = KinematicConfig(replan_tolerance=0.003)
    t = 1.0

    def replans(agent, tol=0.003):
        c = dataclasses.replace(cfg, replan_tolerance=tol)
        return bool(AG.replan_request(agent, models.setup.q_standby, t, models, c).usable)

    on_path = _agent_with_plan(models, cfg, t, plan_time=0.5, ahead=2.0)
    assert int(on_path.tick) == 0  # period 0: a re-plan is due
    assert not replans(on_path)  # the estimate at 2.5 s meets the intercept: skipped
    assert replans(on_path, tol=0.0)  # tolerance 0: re-plan whenever due
    # The intercept 1 cm off the path (across or along the belt): the plan is stale.
    for off in [(0.01, 0.0, 0.0), (0.0, 0.01, 0.0)]:
        assert replans(_agent_with_plan(models, cfg, t, 0.5, 2.0, off))
    assert not replans(_agent_with_plan(models, cfg, t, 0.5, 2.0, (0.002, 0.0, 0.0)))
    # The intercept time has passed; no OK plan; not due (period 1 while the start is far).
    assert replans(_agent_with_plan(models, cfg, t, plan_time=-1.5, ahead=2.0))
    assert replans(on_path._replace(mplan=on_path.mplan._replace(ok=jnp.array(False))))
    assert not replans(on_path._replace(tick=jnp.int32(cfg.replan_period)), tol=0.0)
    # Holding the box with the intercept lost: always re-plans.
    lost = on_path._replace(ctrl=on_path.ctrl._replace(phase=jnp.int32(Phase.TRANSPORT),
                                                       alpha=jnp.float32(0.0)))
    assert replans(lost)


def test_the_periodic_predictor_times_a_sinusoidal_belt(models):
    """The paper's sinusoidal perturbation (Sec. 7.2): the constant-velocity timing lands
    centimetres off along and across the belt; the periodic predictor
    (``KinematicConfig.periodic``) times the release from the tray's predicted arrival and
    plans along the fit's mean velocity: within 1 cm (measured 1-2 mm; 4-7 cm without)."""
    sine = dataclasses.replace(SCENARIO, duration=10.0,
                               profile=BeltProfile(kind="sinusoid"))
    keys = jax.random.split(jax.random.key(7), 8)[:1]
    on = KinematicConfig(periodic=PeriodicConfig(enabled=True))
    err_on = np.linalg.norm(_np(simulate(sine, keys=keys, models=models, method="map",
                                         config=on), "landing_error"), axis=-1)
    err_off = np.linalg.norm(_np(simulate(sine, keys=keys, models=models, method="map"),
                                 "landing_error"), axis=-1)
    assert np.all(err_on < 0.01), err_on
    assert np.all(err_off > 0.03), err_off


def test_episodes_count_their_replans(run, reverse):
    for ep in (run, reverse):
        r = _np(ep, "replans")
        assert r.dtype == np.int32 and np.all(r >= 1)
    # At most one a 10 Hz period before the release.
    periods = np.floor(_np(run, "release_time") / (20 * DT)) + 1
    assert np.all(_np(run, "replans") <= periods), (_np(run, "replans"), periods)
    with pytest.raises(ValueError, match="^replan_tolerance:"):
        KinematicConfig(replan_tolerance=float("nan"))


# --------------------------------------------------------------------------------------------
# A belt reversing for good.


def test_reversing_belt_throws_nothing(reverse):
    keys = jax.random.split(KEY, 2)
    t_e = [float(sample_episode(REVERSE, jax.random.split(k)[0]).event_time) for k in keys]
    assert t_e[0] < 2.0 and 4.0 < t_e[1] < 4.6  # before the robot starts; while it reaches
    status = _np(reverse, "status")
    # Reversed before the robot left standby: the planner finds no intercept any more.
    assert status[0] == EpisodeStatus.NO_PLAN
    assert np.isinf(_np(reverse, "cycle_time")[0])  # it never left standby
    # Reversed while it reached for the box: it gave up and went back to standby.
    assert status[1] == EpisodeStatus.RETREATED
    cycle = float(_np(reverse, "cycle_time")[1])
    assert math.isfinite(cycle) and cycle > C.ControllerConfig().give_up_time
    assert np.all(np.isinf(_np(reverse, "release_time")))
    assert np.all(np.isinf(_np(reverse, "landing_position")))
    assert not np.any(_np(reverse, "in_tray"))


# --------------------------------------------------------------------------------------------
# simulate's front.


@pytest.mark.parametrize("kwargs, name", [
    ({"backend": "bogus"}, "backend"),
    ({"backend": "MJX"}, "backend"),
    ({"n_episodes": 0}, "n_episodes"),
    ({"n_episodes": -3}, "n_episodes"),
    ({"n_episodes": 2.0}, "n_episodes"),
    ({"n_episodes": True}, "n_episodes"),
    ({"n_episodes": 2, "n_trace": 3}, "n_trace"),
    ({"n_trace": -1}, "n_trace"),
    ({"config": C.ControllerConfig()}, "config"),
    ({"config": {"replan_period": 20}}, "config"),
    ({"method": "pmap"}, "method"),
    ({"batch_size": 0}, "batch_size"),
    ({"strategy": "throw"}, "strategy"),
    ({"backend": "mujoco", "devices": 1}, "devices"),
    ({"devices": 0}, "devices"),
], ids=lambda x: repr(x) if isinstance(x, dict) else x)
def test_simulate_rejects_bad_input(models, kwargs, name):
    with pytest.raises(ValueError, match=f"^{name}:"):
        simulate(SCENARIO, models=models, **{"n_episodes": 1, **kwargs})


def test_simulate_rejects_a_non_scenario_and_prepare_models_a_wrong_eta():
    with pytest.raises(ValueError, match="^scenario:"):
        simulate("paper", n_episodes=1)
    heavy = dataclasses.replace(SCENARIO, object=TossObject(mass=5.0))
    with pytest.raises(ValueError, match="^workspace:"):
        prepare_models(heavy)
    with pytest.raises(ValueError):
        KinematicConfig(replan_period=0)


# --------------------------------------------------------------------------------------------
# The trace.


def test_trace_shapes_and_times(run):
    tr = run.trace
    t = SCENARIO.n_control_steps
    assert t == 2200  # 11 s at 200 Hz
    np.testing.assert_array_equal(np.asarray(tr.episode), [0])
    shapes = {"time": (1, t), "q": (1, t, 14), "dq": (1, t, 14), "object_position": (1, t, 3),
              "object_velocity": (1, t, 3), "target_position": (1, t, 3),
              "target_velocity": (1, t, 3), "target_estimate": (1, t, 3), "beta": (1, t),
              "alpha": (1, t), "phase": (1, t)}
    for name, shape in shapes.items():
        a = np.asarray(getattr(tr, name))
        assert a.shape == shape, name
        assert not np.any(np.isnan(a)), name
    # float32 of k dt up to 11 s: 1e-5 s.
    np.testing.assert_allclose(np.asarray(tr.time[0]), DT * np.arange(t), atol=1e-5)
    # The tray's true motion (float32: 1e-5 m) at its constant velocity.
    np.testing.assert_allclose(np.asarray(tr.target_position[0]), _tray(tr.time[0]), atol=1e-5)
    np.testing.assert_allclose(np.asarray(tr.target_velocity[0]),
                               np.broadcast_to(SPEED * BELT, (t, 3)), atol=1e-4)


def test_trace_phases_run_in_order(run):
    tr = run.trace
    phase = np.asarray(tr.phase[0])
    time = np.asarray(tr.time[0], float)
    assert phase[0] == Phase.STANDBY and phase[-1] == Phase.DONE
    # Every phase of a completed toss, first reached in order; each change one phase forward,
    # or back from GRAB to REACH (documented: the pads stop closing) (a retreat's jump to
    # RETRACT does not happen here).
    steps = [(int(a), int(b)) for a, b in zip(phase[:-1], phase[1:]) if a != b]
    for a, b in steps:
        assert b == a + 1 or (a, b) == (Phase.GRAB, Phase.REACH), (a, b)
    firsts = [int(np.flatnonzero(phase == p)[0]) for p in Phase]
    assert np.all(np.diff(firsts) > 0)
    assert np.all(phase[firsts[Phase.TRANSPORT]:] >= Phase.TRANSPORT)  # held: no way back
    assert np.all(phase[firsts[Phase.DONE]:] == Phase.DONE)  # final
    assert np.sum(phase == Phase.RELEASE) == 1  # the release is one tick
    # The episode's times are the trace's: the release tick, the cycle from leaving standby
    # to being back (DONE) (float32: 1e-4 s).
    i_rel = int(np.flatnonzero(phase == Phase.RELEASE)[0])
    assert time[i_rel] == pytest.approx(float(run.release_time[0]), abs=1e-4)
    start = time[np.flatnonzero(phase != Phase.STANDBY)[0]]
    done = time[np.flatnonzero(phase == Phase.DONE)[0]]
    assert done - start == pytest.approx(float(run.cycle_time[0]), abs=1e-4)


def _first_tick_of(phase, p):
    return int(np.flatnonzero(phase == p)[0])


def _acceleration_ratio(tr, robot):
    """(T - 1, ) the largest |dq_{k+1} - dq_k| / (dt ddq_max) over the joints, tick k to k+1
    (float32 steps of 1e-7 rad/s: 1e-4 of a limit's 0.05 rad/s)."""
    dq = np.asarray(tr.dq[0], float)
    a_max = np.concatenate([np.asarray(a.ddq_max, float) for a in robot.arms])
    return np.max(np.abs(np.diff(dq, axis=0)) / (DT * a_max), axis=-1)


def test_trace_stop_at_done_within_the_acceleration_limits(run, models):
    phase = np.asarray(run.trace.phase[0])
    done = _first_tick_of(phase, Phase.DONE)
    assert _acceleration_ratio(run.trace, models.robot)[done - 1] <= 1.0 + 1e-4


def test_trace_joint_motion_is_integrated_within_the_limits(run, models):
    tr = run.trace
    q, dq = np.asarray(tr.q[0], float), np.asarray(tr.dq[0], float)
    robot = models.robot
    q_min, q_max, v_max = (np.asarray(getattr(robot, n), float)
                           for n in ("q_min", "q_max", "dq_max"))
    # The kinematic backend integrates the commands exactly: q_{k+1} = q_k + dt dq_k
    # (float32: 1e-6 rad).
    np.testing.assert_allclose(q[1:], q[:-1] + DT * dq[:-1], atol=1e-6)
    np.testing.assert_allclose(q[0], np.asarray(models.setup.q_standby), atol=1e-7)
    assert np.all(q >= q_min) and np.all(q <= q_max)
    assert np.all(np.abs(dq) <= v_max * (1 + 1e-5))
    # The acceleration limits hold but at the grab, the documented impact (the pads'
    # relative velocity vanishes at contact), and at the stop in DONE (a known violation:
    # test_trace_stop_at_done_within_the_acceleration_limits).
    phase = np.asarray(tr.phase[0])
    ratio = _acceleration_ratio(tr, robot)
    grab = _first_tick_of(phase, Phase.TRANSPORT) - 1
    done = _first_tick_of(phase, Phase.DONE) - 1
    mask = np.ones(len(ratio), bool)
    mask[[grab, done]] = False
    assert np.max(ratio[mask]) <= 1.0 + 1e-4
    assert ratio[grab] > 1.0  # the impact is there: the mask hides something real
    np.testing.assert_array_equal(dq[done + 1:], 0.0)  # at rest in DONE
    # The grasp holds while tossing (measured 1.6e-4; 1e-3 asked).
    tossing = (phase == Phase.TOSS) | (phase == Phase.RELEASE)

    def err(qk):
        t = dual_tool_kinematics(robot, qk)
        return grasp_error(t.rotation, t.position, models.setup.box_width)

    e = np.asarray(jax.jit(jax.vmap(err))(jnp.asarray(q[tossing], jnp.float32)))
    assert np.max(np.linalg.norm(e, axis=-1)) < 1e-3


def test_trace_box_is_carried_then_flies(run, models):
    tr = run.trace
    t = np.asarray(tr.time[0], float)
    pos = np.asarray(tr.object_position[0], float)
    vel = np.asarray(tr.object_velocity[0], float)
    t_r, t_l = float(run.release_time[0]), float(run.landing_time[0])
    x_r = np.asarray(run.release_position[0], float)
    v_r = np.asarray(run.release_velocity[0], float)
    # On the pallet until the grasp (the controller's TRANSPORT phase), at rest.
    phase = np.asarray(tr.phase[0])
    grasped = np.cumsum(phase >= Phase.TRANSPORT) > 0
    assert (~grasped).sum() > 20
    np.testing.assert_allclose(pos[~grasped], np.broadcast_to(
        np.asarray(models.setup.box_position, float), ((~grasped).sum(), 3)), atol=1e-6)
    # Carried: the pads' midpoint (float32: 1e-6 m).
    carried = grasped & (t < t_r - 1e-6)
    assert carried.sum() > 20
    pads = np.asarray(jax.jit(jax.vmap(lambda q: dual_tool_kinematics(models.robot, q)
                                       .position))(tr.q[0][carried]), float)
    np.testing.assert_allclose(pos[carried], pads.mean(axis=1), atol=1e-6)
    # Flying: the exact flight from the actual release (scipy, float64; float32: 1e-5 m).
    flying = (t >= t_r - 1e-6) & (t <= t_l)
    assert flying.sum() > 20
    want = ref.trajectory(x_r, v_r, ETA, t[flying] - t_r)
    np.testing.assert_allclose(pos[flying], want, atol=1e-5)
    np.testing.assert_allclose(vel[flying][0], v_r, atol=1e-5)
    # Landed: it stays where it landed, at rest.
    landed = t > t_l
    assert landed.any()
    np.testing.assert_allclose(pos[landed], np.broadcast_to(run.landing_position[0],
                                                            (landed.sum(), 3)), atol=1e-5)
    np.testing.assert_array_equal(vel[landed], 0.0)
