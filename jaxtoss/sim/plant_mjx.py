"""Physics episodes in MJX (``simulate(backend="mjx")``): the whole batch as one XLA program.

One episode is a ``lax.while_loop`` over the agent's re-plan periods (it stops at the first
period boundary where the episode is over, as the MuJoCo C plant checks it), each period a
``lax.scan`` over its control ticks, each tick a ``lax.scan`` over its physics steps
(``mjx.step``); the agent (``jaxtoss.sim.agent``), the tracking law, the drag and the
bookkeeping (``jaxtoss.sim.physics``) are the same functions as in the MuJoCo C plant, here
traced. The batch is ``jax.vmap`` (GPU: all episodes in lock-step, the loop runs until the
last is over) or ``lax.map`` (CPU: one after the other). Per episode, the weld's relative pose
lives in the carry (``eq_data``, written at the grasp) and the model is stepped as
``mx.replace(eq_data=...)``; ``eq_active`` is a bool array (mjx-notes: ints break the carry).

Divergence: a non-finite state or a contact deeper than ``PhysicsConfig.max_penetration``
marks the episode ``SIM_DIVERGED``; it stops at the next period boundary, its NaNs stay in
its own lane of the batch (MJX has no warnings to read).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from jaxtoss import parallel
from jaxtoss._precision import highest_precision
from jaxtoss.motion import controller as C
from jaxtoss.sim import agent as AG
from jaxtoss.sim import drag as DR
from jaxtoss.sim import physics as PH
from jaxtoss.sim import scenario as S
from jaxtoss.sim import scene as SC
from jaxtoss.sim import tracking as TR

__all__ = ["MjxPlant", "run_batch"]


class MjxPlant:
    """The MJX model of a scenario, its indices and a start state (build once)."""

    def __init__(self, scenario: S.Scenario, cfg: PH.PhysicsConfig, box_position, setup):
        import mujoco
        from mujoco import mjx

        if cfg.grasp != "weld":
            raise ValueError(f"grasp: the MJX plant holds the box by the weld only, got "
                             f"{cfg.grasp!r} (the contact grasp runs on backend='mujoco')")
        if cfg.drag == "mujoco":
            # MJX takes a fluid only with Euler or RK4: Euler diverged in every episode within
            # 0.04 s, and with RK4 the closed loop retreats at its first motion (NO_PLAN at
            # 3.1 s, in MuJoCo C with RK4 as well; measured 2026-12-21, docs/simulation.md).
            raise ValueError("drag: the MJX plant cannot run MuJoCo's fluid ('mujoco'): "
                             "neither integrator MJX allows with it (Euler, RK4) runs the "
                             "episode; use backend='mujoco' (implicitfast) for drag='mujoco'")
        self.scenario, self.cfg = scenario, cfg
        model = SC.physics_model(scenario, contacts=cfg.contacts, drag=cfg.drag,
                                 box_position=box_position, fluid_integrator="RK4")
        self.model = model
        self.ids = SC.scene_ids(model)
        h = float(model.opt.timestep)
        n_sub = scenario.control_dt / h
        if abs(n_sub - round(n_sub)) > 1e-9:
            raise ValueError(f"the physics step {h} s does not divide the control period "
                             f"{scenario.control_dt} s")
        self.h, self.n_sub = h, int(round(n_sub))
        import numpy as np

        d = mujoco.MjData(model)
        d.qpos[:] = SC.initial_qpos(model, self.ids, np.asarray(setup.q_standby),
                                    np.asarray(box_position), scenario.tray_start[1])
        mujoco.mj_forward(model, d)
        self.mx = mjx.put_model(model)
        self.d0 = mjx.put_data(model, d)


@highest_precision
def _episode(plant_static, mx, d0, models: AG.Models, key, fault_tick,
             pert: PH.EpisodePerturbation):
    from mujoco import mjx

    sc, cfg, ids, n_sub, h = plant_static
    dtype = models.q_grasp.dtype
    dt = sc.control_dt
    period = cfg.agent.replan_period
    n_periods = -(-sc.n_control_steps // period)
    arm_q, arm_v = jnp.asarray(ids.arm_qpos), jnp.asarray(ids.arm_dof)
    arm_u = jnp.asarray(ids.arm_actuators)
    bq, bv, tq, tv = ids.box_qpos, ids.box_dof, ids.tray_qpos, ids.tray_dof
    effort = jnp.asarray(ids.effort, dtype)
    x0, z0 = sc.tray_start[0], sc.tray_start[2]
    tray_geoms = jnp.asarray(ids.tray_geoms)

    key_impl = jax.random.key_impl(key)
    box = ids.box_body
    rubbing = jnp.asarray([ids.box_geom, *ids.tray_geoms])
    mx = mx.replace(
        body_mass=jnp.asarray(mx.body_mass).at[box].multiply(pert.mass_factor),
        body_inertia=jnp.asarray(mx.body_inertia).at[box].multiply(
            pert.mass_factor * pert.size_factor ** 2),
        geom_size=jnp.asarray(mx.geom_size).at[ids.box_geom].multiply(pert.size_factor),
        geom_rbound=jnp.asarray(mx.geom_rbound).at[ids.box_geom].multiply(pert.size_factor),
        geom_aabb=jnp.asarray(mx.geom_aabb).at[ids.box_geom].multiply(pert.size_factor),
        geom_friction=jnp.asarray(mx.geom_friction).at[rubbing, 0].multiply(
            pert.friction_factor))
    never = jnp.int32(sc.n_control_steps * n_sub + 1000)  # no release pending
    k_params, k_meas = jax.random.split(key)
    params = S.sample_episode(sc, k_params, dtype)
    agent = AG.agent_init(models, cfg.agent)
    y0 = S.tray_state(sc, params, jnp.zeros((), dtype))[0][1]
    d = d0.replace(qpos=d0.qpos.at[tq].set(y0))
    d = mjx.forward(mx, d)
    mon = PH.monitor_init(dtype)
    carry0 = (d, agent, k_meas, mon, d.qpos[arm_q].astype(dtype), jnp.zeros(14, dtype),
              mx.eq_data, jnp.zeros((), bool), jnp.int32(C.Phase.STANDBY), never)

    def tray_now(d):
        tp = jnp.stack([jnp.asarray(x0, dtype), d.qpos[tq].astype(dtype),
                        jnp.asarray(z0, dtype)])
        tvel = jnp.zeros(3, dtype).at[1].set(d.qvel[tv].astype(dtype))
        return tp, tvel

    def substep(c, j, k, dq_prev, dq_cmd, in_cycle):
        d, mon, q_ref, eq, release_at = c
        i = k * n_sub + j
        # The weld lets go at the release step (the box's state now is the release state).
        let_go = mon.welded & (i >= release_at)
        rel_now = SC.weld_relpose(d.xpos[ids.tool_body], d.xmat[ids.tool_body].reshape(3, 3),
                                  d.xquat[ids.tool_body], d.xpos[ids.box_body],
                                  d.xquat[ids.box_body])
        slip = jnp.sqrt(jnp.sum((rel_now[:3] - eq[ids.weld, 3:6]) ** 2)).astype(dtype)
        mon = mon._replace(
            grasp_slip=jnp.where(let_go, slip, mon.grasp_slip),
            welded=mon.welded & ~let_go, released=mon.released | let_go,
            release_time=jnp.where(let_go, i.astype(dtype) * h, mon.release_time),
            release_position=jnp.where(let_go, d.qpos[bq:bq + 3].astype(dtype),
                                       mon.release_position),
            release_velocity=jnp.where(let_go, d.qvel[bv:bv + 3].astype(dtype),
                                       mon.release_velocity))
        release_at = jnp.where(let_go, never, release_at)
        d = d.replace(eq_active=d.eq_active.at[ids.weld].set(mon.welded))
        t0 = i.astype(dtype) * h
        s = j.astype(dtype) / n_sub
        full = mjx.full_m(mx, d)
        mass = full[arm_v][:, arm_v].astype(dtype)
        bias = (d.qfrc_bias[arm_v] - d.qfrc_passive[arm_v]).astype(dtype)
        qn, dqn = d.qpos[arm_q].astype(dtype), d.qvel[arm_v].astype(dtype)
        tau, q_ref = TR.tracking_torque(mass, bias, qn, dqn, q_ref, dq_prev, dq_cmd, s, dt,
                                        effort, cfg.tracking)
        tau = jnp.clip(tau + PH.torque_noise(pert, i, key_impl), -effort, effort)
        pos_ref, vel_ref = S.tray_state(sc, params, t0)
        belt = vel_ref[1] + cfg.belt_gain * (pos_ref[1] - d.qpos[tq])
        ctrl = d.ctrl.at[arm_u].set(tau).at[ids.belt_actuator].set(belt)
        box0, vel0 = d.qpos[bq:bq + 3].astype(dtype), d.qvel[bv:bv + 3].astype(dtype)
        force = DR.paper_drag_force(vel0, ids.box_mass, models.eta * pert.eta_factor)
        on = (cfg.drag == "paper") & ~mon.welded
        xfrc = d.xfrc_applied.at[ids.box_body, :3].set(jnp.where(on, force, 0.0))
        gpos = jnp.where(mon.solid, mx.geom_pos,
                         mx.geom_pos.at[ids.box_geom].set(jnp.asarray(SC.GHOST_OFFSET)))
        d = mjx.step(mx.replace(eq_data=eq, geom_pos=gpos),
                     d.replace(ctrl=ctrl, xfrc_applied=xfrc))
        q_ref = TR.reference_step(q_ref, dq_prev, dq_cmd, s, s + 1.0 / n_sub, dt)
        con = d._impl.contact
        box_pair = jnp.any(con.geom == ids.box_geom, axis=1)
        tray_pair = jnp.any(jnp.isin(con.geom, tray_geoms), axis=1)
        touching = jnp.any(box_pair & tray_pair & (con.dist < 0))
        deepest = jnp.minimum(jnp.min(con.dist, initial=0.0), 0.0)
        finite = jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))
        power = jnp.sum(jnp.abs(dqn) * jnp.abs(tau))
        tp, tvel = tray_now(d)
        mon = PH.monitor_step(mon, t0 + h, h, box0, vel0, d.qpos[bq:bq + 3].astype(dtype),
                              d.qvel[bv:bv + 3].astype(dtype), tp, tvel, touching, deepest,
                              finite, power, in_cycle, sc.landing_height, cfg)
        return (d, mon, q_ref, eq, release_at), None

    def tick(c, _):
        d, agent, key, mon, q_ref, dq_prev, eq, cmd_released, _phase, release_at = c
        k = agent.tick
        d = d.replace(qvel=jnp.where(k == fault_tick, d.qvel.at[bv].set(jnp.nan), d.qvel))
        t = k.astype(dtype) * dt
        q, dq = d.qpos[arm_q].astype(dtype), d.qvel[arm_v].astype(dtype)
        tp, _ = tray_now(d)
        dev = tp - S.tray_state(sc, params, t)[0]
        agent, key, cmd = PH.observe_act(sc, models, cfg, params, agent, key, q, dq, dev,
                                         pert.latency)
        grab = cmd.grasped & ~mon.welded & ~mon.released
        rel = SC.weld_relpose(d.xpos[ids.tool_body], d.xmat[ids.tool_body].reshape(3, 3),
                              d.xquat[ids.tool_body], d.xpos[ids.box_body],
                              d.xquat[ids.box_body])
        eq = jnp.where(grab, eq.at[ids.weld, 3:10].set(rel.astype(eq.dtype)), eq)
        mon = mon._replace(welded=mon.welded | grab)
        d = d.replace(eq_active=d.eq_active.at[ids.weld].set(mon.welded).at[
            ids.pallet_weld].set(d.eq_active[ids.pallet_weld] & ~grab))
        in_cycle = (cmd.phase != C.Phase.STANDBY) & (cmd.phase != C.Phase.DONE)
        rel_now = cmd.release & ~cmd_released
        release_at = jnp.where(rel_now & mon.welded, (k + 1) * n_sub + pert.release_offset,
                               release_at)
        (d, mon, q_ref, eq, release_at), _ = jax.lax.scan(
            lambda cc, j: substep(cc, j, k, dq_prev, cmd.dq, in_cycle),
            (d, mon, q_ref, eq, release_at), jnp.arange(n_sub, dtype=jnp.int32))
        put_back = mon.welded & ~cmd.grasped & (release_at == never)
        mon = mon._replace(welded=mon.welded & ~put_back)
        d = d.replace(eq_active=d.eq_active.at[ids.weld].set(mon.welded))
        return (d, agent, key, mon, q_ref, cmd.dq, eq, cmd_released | rel_now,
                cmd.phase.astype(jnp.int32), release_at), None

    def finished(c):
        d, agent, key, mon, q_ref, dq_prev, eq, cmd_released, phase, _ = c
        t = agent.tick.astype(dtype) * dt
        lost = mon.released & ~mon.landed & (t > mon.release_time + cfg.max_flight)
        settled = mon.landed & (t >= mon.landing_time + cfg.settle_time)
        done = (phase == C.Phase.DONE) & (~cmd_released | settled)
        return mon.diverged | lost | done

    def more(ci):
        c, i = ci
        return (i < n_periods) & ((i == 0) | ~finished(c))

    def one_period(ci):
        c, i = ci
        d, agent = c[0], c[1]
        q = d.qpos[arm_q].astype(dtype)
        agent = AG.agent_replan(agent, q, agent.tick.astype(dtype) * dt, models, cfg.agent)
        c = (d, agent) + c[2:]
        c, _ = jax.lax.scan(tick, c, None, length=period)
        return c, i + 1

    c, _ = jax.lax.while_loop(more, one_period, (carry0, jnp.int32(0)))
    d, agent, mon = c[0], c[1], c[3]
    box = jnp.nan_to_num(d.qpos[bq:bq + 3].astype(dtype), nan=jnp.inf)
    vel = jnp.nan_to_num(d.qvel[bv:bv + 3].astype(dtype), nan=jnp.inf)
    tp, tvel = tray_now(d)
    return PH.finish(sc, models, cfg, agent, mon, box, vel, tp, tvel)


@functools.partial(jax.jit, static_argnames=("plant_static", "method"))
def _run(plant_static, mx, d0, models, keys, faults, perts, method):
    def one(args):
        return _episode(plant_static, mx, d0, models, *args)

    if method == "vmap":
        return jax.vmap(one)((keys, faults, perts))
    return jax.lax.map(one, (keys, faults, perts))


@functools.partial(jax.jit, static_argnames=("perturb", "h", "dtype"))
def _draw(keys, perturb, h, dtype):
    return jax.vmap(lambda k: PH.sample_perturbation(perturb, k, h, dtype))(keys)


@functools.lru_cache(maxsize=16)
def _episodes_fn(plant_static, method):
    """``fn(mx, d0, models, keys, faults, perts)`` of one plant and method (one function
    object each: ``parallel.shard_apply`` caches its program per function)."""
    def fn(mx, d0, models, keys, faults, perts):
        return _run(plant_static, mx, d0, models, keys, faults, perts, method)

    return fn


def run_batch(plant: MjxPlant, models: AG.Models, keys, method: str = "map", faults=None,
              devices=None):
    """``Episodes`` of the episodes of ``keys`` (E,) (one compiled program per plant, method
    and batch size), split over ``devices`` (``jaxtoss.parallel.shard_apply``) when given.

    ``faults``: (E,) int, a test hook for the divergence path: at that control tick the
    episode's box velocity is set to NaN (-1, the default: never).
    """
    static = (plant.scenario, plant.cfg.compiled_part(), plant.ids, plant.n_sub, plant.h)
    n = keys.shape[0]
    faults = jnp.full((n,), -1, jnp.int32) if faults is None else jnp.asarray(faults, jnp.int32)
    if faults.shape != (n,):
        raise ValueError(f"faults: expected shape ({n},), got {faults.shape}")
    perts = _draw(keys, plant.cfg.perturb, plant.h, models.q_grasp.dtype)
    if devices is None:
        return _run(static, plant.mx, plant.d0, models, keys, faults, perts, method)
    return parallel.shard_apply(_episodes_fn(static, method), (keys, faults, perts),
                                (plant.mx, plant.d0, models), devices=devices)
