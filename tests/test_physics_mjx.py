"""MJX against MuJoCo C on the same episodes (``jaxtoss.sim.plant_mjx``, ``plant_mujoco``).

Two short closed-loop episodes (tray from y = 1.2 m, 6 s) run once on each backend (module
fixtures: one compiled MJX program, batch 2, ``lax.map``, float32; MuJoCo C in float64 on the
host), and then again on MJX with the keys swapped and with a fault injected into one of them
(``faults``: NaN in the box's velocity, the divergence path), all through that one program.

The reference of the MJX plant is the MuJoCo C plant (an independent implementation of the
physics: C, float64), the tolerance the issue's: landing points within 5 mm.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest

from jaxtoss.sim import physics as PH
from jaxtoss.sim import plant_mjx as PX
from jaxtoss.sim import plant_mujoco as PM
from jaxtoss.sim import simulation as SIM
from jaxtoss.sim.episodes import EpisodeStatus
from jaxtoss.sim.scenario import Scenario

SCENARIO = Scenario(tray_start=(0.75, 1.2, 0.25), duration=6.0)
#: The issue's tolerance between the backends' landing points (m).
LANDING_TOL = 5e-3
#: The control tick of the injected fault (1.25 s: the robot in standby, the box on the pallet).
FAULT_TICK = 250


# The pair of episodes of these tests was written on the solver-only workspace model (the
# ``solver_only_workspace`` fixture). With the shipped model of decisive labels the planner
# picks other intercepts, and one of the two episodes grazes a tray rim on MJX (a landing
# 2.1 cm above the plane, 2.4 cm from MuJoCo C's; with key 1 instead, one releases two ticks
# apart on the two backends; measured 2026-12-22): what these tests compare is the physics of
# the two backends on the same episodes, not the planner's choice of them.


def _pinned_planner(agent):
    """The agent with the planners of the pair of episodes these tests were written on
    (``level_target=False``). With the default, the same keys' plans change, and one of the
    two episodes releases on a tick boundary (MJX one tick before MuJoCo C: 6.7 mm apart at
    the release) and, with the release jitter, grazes a tray rim on MuJoCo C only (first
    contact 1.7 cm above the landing plane; measured 2026-12-21): differences of the
    controller's thresholds and of the rims, not of the physics these tests compare."""
    return dataclasses.replace(
        agent, planner=dataclasses.replace(agent.planner, level_target=False),
        carry_planner=dataclasses.replace(agent.carry_planner, level_target=False))


@pytest.fixture(scope="module")
def setup(solver_only_workspace):
    cfg = PH.PhysicsConfig()
    cfg = dataclasses.replace(cfg, agent=_pinned_planner(cfg.agent))
    models = SIM.prepare_models(SCENARIO, cfg.agent, workspace=solver_only_workspace)
    keys = jax.random.split(jax.random.key(0), 2)
    return cfg, models, keys


@pytest.fixture(scope="module")
def mjx_plant(setup):
    cfg, models, _ = setup
    return PX.MjxPlant(SCENARIO, cfg, models.setup.box_position, models.setup)


@pytest.fixture(scope="module")
def mjx_run(setup, mjx_plant):
    _, models, keys = setup
    return jax.tree.map(np.asarray, PX.run_batch(mjx_plant, models, keys, "map"))


@pytest.fixture(scope="module")
def c_run(setup):
    cfg, models, keys = setup
    plant = PM.MujocoPlant(SCENARIO, cfg, models.setup.box_position)
    return plant, PM.run_episodes(plant, models, keys)


def test_mjx_equals_mujoco_c(mjx_run, c_run):
    ep_x, (_, ep_c) = mjx_run, c_run
    np.testing.assert_array_equal(ep_x.status, ep_c.status)
    np.testing.assert_array_equal(ep_x.rests_in_tray, ep_c.rests_in_tray)
    # the same release tick, the same physical release state within the tracking's spread
    np.testing.assert_allclose(ep_x.release_time, ep_c.release_time, atol=1e-4)
    assert np.abs(ep_x.release_position - ep_c.release_position).max() < 5e-3
    assert np.abs(ep_x.release_velocity - ep_c.release_velocity).max() < 0.03
    gap = np.linalg.norm(ep_x.landing_position - ep_c.landing_position, axis=-1)
    assert gap.max() < LANDING_TOL, gap
    np.testing.assert_allclose(ep_x.energy, ep_c.energy, rtol=0.02)
    np.testing.assert_allclose(ep_x.impact_speed, ep_c.impact_speed, atol=0.05)


def test_mjx_episodes_rest_in_tray(mjx_run):
    assert np.all(mjx_run.status == EpisodeStatus.OK)
    assert np.all(mjx_run.rests_in_tray)
    assert np.all(np.linalg.norm(mjx_run.landing_error, axis=-1) < 0.04)
    # the simulated landing is the exact flight model's from the actual release
    assert np.all(np.linalg.norm(mjx_run.landing_gap, axis=-1) < 0.01)
    assert np.all(np.isfinite(mjx_run.cycle_time)) and np.all(mjx_run.energy > 0)


def test_same_key_same_outcome(setup, mjx_plant, mjx_run):
    """An episode's outcome is its key's, wherever it stands in the batch."""
    _, models, keys = setup
    swapped = jax.tree.map(np.asarray, PX.run_batch(mjx_plant, models, keys[::-1], "map"))
    for name in ("status", "landing_position", "release_time", "release_velocity", "energy"):
        np.testing.assert_array_equal(getattr(swapped, name), getattr(mjx_run, name)[::-1],
                                      err_msg=name)


def test_diverging_episode_is_flagged_and_its_batch_survives(setup, mjx_plant, mjx_run):
    _, models, keys = setup
    ep = jax.tree.map(np.asarray, PX.run_batch(mjx_plant, models, keys, "map",
                                               faults=np.array([-1, FAULT_TICK])))
    assert ep.status[1] == EpisodeStatus.SIM_DIVERGED
    assert not ep.rests_in_tray[1]
    # no NaN in the outputs of the failed episode: "not reached" is inf
    for name in ("landing_position", "landing_error", "release_position", "energy",
                 "impact_speed", "landing_gap", "cycle_time"):
        assert not np.any(np.isnan(getattr(ep, name)[1])), name
    assert np.all(np.isinf(ep.landing_position[1]))
    # the other episode is untouched
    for name in ("status", "landing_position", "release_velocity", "energy"):
        np.testing.assert_array_equal(getattr(ep, name)[0], getattr(mjx_run, name)[0],
                                      err_msg=name)
    with pytest.raises(ValueError, match="faults"):
        PX.run_batch(mjx_plant, models, keys, "map", faults=np.array([1, 2, 3]))


def test_mujoco_c_diverging_episode_is_flagged(setup, c_run):
    _, models, keys = setup
    plant, _ = c_run
    ep, _ = PM.run_episode(plant, models, keys[1], fault_tick=FAULT_TICK)
    assert int(ep.status) == EpisodeStatus.SIM_DIVERGED
    assert np.all(np.isinf(ep.landing_position)) and not bool(ep.rests_in_tray)


@pytest.mark.parametrize("perturb", [PH.Perturbations(release_jitter=0.005),
                                     PH.Perturbations(eta=0.2, size=0.05, friction=0.3)],
                         ids=["jitter", "eta-size-friction"])
def test_perturbed_episodes_agree_across_backends(setup, perturb):
    """The perturbation draws are data: the compiled MJX program runs them as they are, and
    both backends simulate the same perturbed episodes. (Mass +-10% is left out here: with
    this key's draw one MuJoCo C episode grazes a tray rim, its first contact 2 cm above the
    landing plane, and the MJX one, 2 mm apart at the release, does not: 26 mm apart;
    docs/simulation.md. The mass itself is checked in test_physics.py.)"""
    cfg, models, keys = setup
    perturbed = dataclasses.replace(cfg, perturb=perturb)
    plant_x = PX.MjxPlant(SCENARIO, perturbed, models.setup.box_position, models.setup)
    ep_x = jax.tree.map(np.asarray, PX.run_batch(plant_x, models, keys, "map"))
    plant_c = PM.MujocoPlant(SCENARIO, perturbed, models.setup.box_position)
    ep_c = PM.run_episodes(plant_c, models, keys)
    np.testing.assert_array_equal(ep_x.status, ep_c.status)
    np.testing.assert_allclose(ep_x.release_time, ep_c.release_time, atol=1e-4)
    gap = np.linalg.norm(ep_x.landing_position - ep_c.landing_position, axis=-1)
    assert gap.max() < LANDING_TOL, gap
