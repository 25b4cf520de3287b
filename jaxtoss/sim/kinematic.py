"""Closed-loop episodes in kinematic simulation: the agent against a moving tray.

One episode, as one XLA program (``episode``): the plant here, the agent
(``jaxtoss.sim.agent``: the estimator, the 10 Hz re-plans inside jit, the 200 Hz controller)
the same as every backend's. The tray moves along its belt profile (``jaxtoss.sim.scenario``,
exact); motion capture measures it at 120 Hz with noise; the agent's joint-velocity commands
are integrated exactly (``q += dt dq``: piecewise-constant commands). The box is carried
rigidly while grasped (the pads' midpoint); at the agent's release event it leaves with the
velocity the command gives it (``J_o dq``) and flies under the exact model (Eq. 8,
``jaxtoss.flight.projectile.landing``) until its centre reaches the landing plane, the tray
surface plus half the box's height: that is where the box touches down, and where the
planner aims (``PlannerConfig.land_on_surface``).

References:
  M. Bombile, A. Billard, Sec. 6-7 (the controller and its experiments).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxtoss._precision import highest_precision
from jaxtoss.flight import projectile
from jaxtoss.motion import controller as C
from jaxtoss.motion import estimation as E
from jaxtoss.sim import agent as AG
from jaxtoss.sim import episodes as EP
from jaxtoss.sim import scenario as S
from jaxtoss.sim.agent import STRATEGIES, KinematicConfig, Models

__all__ = ["STRATEGIES", "KinematicConfig", "Models", "episode"]

_Record = AG.Record  # the name of earlier versions


class _Carry(NamedTuple):
    q: jax.Array
    agent: AG.AgentState
    key: jax.Array


class _Trace(NamedTuple):
    time: jax.Array
    q: jax.Array
    dq: jax.Array
    object_position: jax.Array
    target_position: jax.Array
    target_estimate: jax.Array
    beta: jax.Array
    alpha: jax.Array
    phase: jax.Array


@highest_precision
def episode(scenario: S.Scenario, models: Models, key, cfg: KinematicConfig, trace: bool = False):
    """One episode (see the module docstring): ``(Episodes of one episode, trace or None)``.

    Single instance; batch with ``jax.vmap`` over ``key`` (or ``lax.map``).

    Args:
      scenario: ``Scenario`` (static).
      models: ``Models``.
      key: PRNG key of the episode.
      cfg: ``KinematicConfig`` (static).
      trace: static; also return per-tick time series (``_Trace`` of length n_ticks).
    """
    dtype = models.q_grasp.dtype
    inf = jnp.asarray(jnp.inf, dtype)
    dt = scenario.control_dt
    n_ticks = scenario.n_control_steps
    period = cfg.replan_period
    n_periods = -(-n_ticks // period)
    k_params, k_meas = jax.random.split(key)
    params = S.sample_episode(scenario, k_params, dtype)
    carry0 = _Carry(models.setup.q_standby, AG.agent_init(models, cfg), k_meas)

    def tick(c: _Carry, _):
        a = c.agent
        t = a.tick.astype(dtype) * dt
        t_frame, new_frame = AG.mocap_frame(scenario, a.tick, dtype)
        key, k = jax.random.split(c.key)
        z = S.measure(scenario, params, t_frame, k)
        a = AG.agent_observe(a, z, t_frame, new_frame, cfg)
        a, cmd = AG.agent_act(a, c.q, jnp.zeros_like(c.q), t, models, cfg)
        out = None
        if trace:
            estimate = E.estimate(a.est, t, cfg.estimator)
            out = _Trace(t, c.q, cmd.dq, cmd.object_position,
                         S.tray_state(scenario, params, t)[0], estimate.position,
                         cmd.beta, cmd.alpha, cmd.phase)
        return _Carry(c.q + dt * cmd.dq, a, key), out

    def one_period(c: _Carry, _):
        t = c.agent.tick.astype(dtype) * dt
        c = c._replace(agent=AG.agent_replan(c.agent, c.q, t, models, cfg))
        return jax.lax.scan(tick, c, None, length=period)

    if trace:
        c, traces = jax.lax.scan(one_period, carry0, None, length=n_periods)
    else:
        # Without a trace the episode ends once the robot is done (DONE is final): a loop
        # over the 10 Hz periods that stops there (outside vmap, the rest is not computed).
        def more(cp):
            c, i = cp
            return (i < n_periods) & (c.agent.ctrl.phase != C.Phase.DONE)

        def period_body(cp):
            c, i = cp
            return one_period(c, None)[0], i + 1

        c, _ = jax.lax.while_loop(more, period_body, (carry0, jnp.int32(0)))
    r, ctrl, mplan = c.agent.record, c.agent.ctrl, c.agent.mplan
    # The flight, once: from the actual release to the landing plane.
    land = projectile.landing(r.release_position, r.release_velocity, models.eta,
                              scenario.landing_height)
    landed = r.released & land.reached
    t_land = jnp.where(landed, r.release_time + land.time, inf)
    tray = jnp.where(landed, S.tray_state(scenario, params, jnp.where(landed, t_land, 0.0))[0],
                     inf)
    land_pos = jnp.where(landed, land.position, inf)
    err = S.tray_plane_coordinates(scenario, land_pos, tray)
    inside = EP.in_tray(err, scenario.tray_size)
    s = EP.EpisodeStatus
    ctrl_status = ctrl.status
    status = jnp.where(
        inside, s.OK,
        jnp.where(landed, s.MISSED_TRAY,
                  jnp.where(ctrl_status == C.ControllerStatus.RETREATED, s.RETREATED,
                            jnp.where(~r.ever_planned | (mplan.ok == 0) & ~r.released,
                                      s.NO_PLAN, s.TIMEOUT))))
    cycle = jnp.where(jnp.isfinite(r.back) & jnp.isfinite(r.started), r.back - r.started, inf)
    ep = EP.Episodes(status.astype(jnp.int32), land_pos, tray, err, inside,
                     jnp.where(r.released, r.release_position, inf),
                     jnp.where(r.released, r.release_velocity, inf),
                     jnp.where(r.released, r.planned_position, inf),
                     jnp.where(r.released, r.planned_velocity, inf),
                     r.release_time, t_land, cycle, replans=r.replans)
    if trace:
        traces = jax.tree.map(lambda a: a.reshape((-1,) + a.shape[2:])[:n_ticks], traces)
        return ep, traces
    return ep, None
