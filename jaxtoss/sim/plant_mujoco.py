"""Physics episodes in MuJoCo C on the host (``simulate(backend="mujoco")``).

One episode is a Python loop over the control ticks (``jaxtoss.sim.physics`` says what a tick
does): the agent runs as **one jitted call per tick** (and a second one, the re-plan, at the
start of each period: a ``lax.cond`` inside the tick's call made every tick 1-2 ms slower on
this CPU), the tracking law, the belt command, the drag and the bookkeeping
run in numpy, and ``mujoco.mj_step`` twice per tick. MuJoCo C stays on the host: a jitted step
that contained it would need a host callback every physics step.

Why the agent's state is packed: the dispatch of a jitted call costs per argument leaf, and the
agent's state has ~110 leaves (the models ~60): passed as pytrees they cost ~3 ms a tick on
this machine, the agent's computation itself well under a millisecond. So the state lives
on the device as one flat buffer per dtype (``jaxtoss._packing.Packing``), donated to the
next tick's call; the models are packed once per episode; the tick's inputs (``q``, ``dq``,
the belt's deviation) go in as one array and its command comes back as one array.

The agent's calls run on the host's CPU device whatever JAX's default device (a GPU's
round trip every tick would cost more than the tick). Episodes of a batch are independent:
``run_episodes`` runs them on ``threads`` host threads (MuJoCo and the jitted calls release
the GIL), each with its own ``MjModel`` copy (the weld's ``eq_data`` and the box geom's
position are written per episode) and ``MjData``.

The mass matrix and bias forces of the tracking law are those MuJoCo computed at the start of
the previous step (one step, 2.5 ms, stale): the same in the MJX plant, so that the two agree.
"""

from __future__ import annotations

import concurrent.futures
import copy
import functools
import threading

import jax
import jax.numpy as jnp
import numpy as np

from jaxtoss._packing import Packing
from jaxtoss.motion import controller as C
from jaxtoss.sim import agent as AG
from jaxtoss.sim import drag as DR
from jaxtoss.sim import episodes as EP
from jaxtoss.sim import physics as PH
from jaxtoss.sim import scenario as S
from jaxtoss.sim import scene as SC
from jaxtoss.sim import tracking as TR

__all__ = ["MujocoPlant", "run_episode", "run_episodes", "stack"]

#: Entries of the tick's output vector: the joint-velocity command (14), then grasped,
#: release, phase.
_OUT_GRASPED, _OUT_RELEASE, _OUT_PHASE = 14, 15, 16


class _Programs:
    """The jitted functions of one (scenario, settings, models layout): built once."""

    def __init__(self, scenario, cfg, n_steps, h, models_packing):
        sc, mp = scenario, models_packing
        dtype = mp.dtypes[0] if mp.dtypes else jnp.float32
        key_impl = jax.random.key_impl(jax.random.key(0))

        def start_tree(models, key):
            k_params, k_meas = jax.random.split(key)
            params = S.sample_episode(sc, k_params, dtype)
            agent = AG.agent_init(models, cfg.agent)
            return agent, jax.random.key_data(k_meas), params

        example = jax.eval_shape(lambda m: start_tree(m, jax.random.key(0)),
                                 mp.treedef.unflatten([jax.ShapeDtypeStruct(s, d) for s, d in
                                                       zip(mp.shapes, mp.dtypes, strict=True)]))
        sp = Packing(example)
        self.models_packing, self.state_packing = mp, sp

        def start(mbuf, key):
            models = mp.unpack(mbuf)
            tree = start_tree(models, key)
            times = jnp.arange(n_steps + 1, dtype=dtype) * h
            tray_pos, tray_vel = jax.vmap(lambda t: S.tray_state(sc, tree[2], t))(times)
            return sp.pack(tree), tray_pos, tray_vel

        def replan(mbuf, sbuf, q):
            models = mp.unpack(mbuf)
            agent, key_data, params = sp.unpack(sbuf)
            t = agent.tick.astype(dtype) * sc.control_dt
            agent = AG.agent_replan(agent, q, t, models, cfg.agent)
            return sp.pack((agent, key_data, params))

        def tick(mbuf, sbuf, x):
            models = mp.unpack(mbuf)
            agent, key_data, params = sp.unpack(sbuf)
            key = jax.random.wrap_key_data(key_data, impl=key_impl)
            q, dq, dev, latency = x[:14], x[14:28], x[28:31], x[31]
            agent, key, cmd = PH.observe_act(sc, models, cfg, params, agent, key, q, dq, dev,
                                             latency)
            out = jnp.concatenate([cmd.dq.astype(dtype), jnp.stack(
                [cmd.grasped, cmd.release, cmd.phase]).astype(dtype)])
            return sp.pack((agent, jax.random.key_data(key), params)), out

        def finish(mbuf, sbuf, mon, box, vel, tray, tray_vel):
            models = mp.unpack(mbuf)
            agent = sp.unpack(sbuf)[0]
            return PH.finish(sc, models, cfg, agent, mon, box, vel, tray, tray_vel)

        def draw(key, perturb, n_noise):
            pert = PH.sample_perturbation(perturb, key, h, dtype)
            steps = jnp.arange(n_noise, dtype=jnp.int32)
            noise = jax.vmap(lambda i: PH.torque_noise(pert, i, key_impl))(steps)
            return pert, noise

        self.draw = jax.jit(draw, static_argnames=("perturb", "n_noise"))
        self.pack_models = jax.jit(mp.pack)
        self.start = jax.jit(start)
        self.replan = jax.jit(replan, donate_argnums=(1,))
        self.tick = jax.jit(tick, donate_argnums=(1,))
        self.finish = jax.jit(finish)
        self.dtype = dtype


_PROGRAMS_LOCK = threading.Lock()


@functools.lru_cache(maxsize=16)
def _programs(scenario, cfg, n_steps, h, models_packing) -> _Programs:
    return _Programs(scenario, cfg, n_steps, h, models_packing)


def _index(idx):
    """A slice for contiguous indices (a view, no copy), else an index array."""
    idx = tuple(int(i) for i in idx)
    if idx == tuple(range(idx[0], idx[0] + len(idx))):
        return slice(idx[0], idx[0] + len(idx))
    return np.asarray(idx)


class MujocoPlant:
    """The MuJoCo C model of a scenario and its indices (build once, run many episodes)."""

    def __init__(self, scenario: S.Scenario, cfg: PH.PhysicsConfig, box_position):
        self.scenario, self.cfg = scenario, cfg
        self.model = SC.physics_model(scenario, contacts=cfg.contacts, drag=cfg.drag,
                                      box_position=box_position, grasp=cfg.grasp)
        self.ids = SC.scene_ids(self.model)
        h = float(self.model.opt.timestep)
        n_sub = scenario.control_dt / h
        if abs(n_sub - round(n_sub)) > 1e-9:
            raise ValueError(f"the physics step {h} s does not divide the control period "
                             f"{scenario.control_dt} s")
        self.h, self.n_sub = h, int(round(n_sub))
        box = self.ids.box_body
        self.box_mass, self.box_inertia = float(self.model.body_mass[box]), \
            self.model.body_inertia[box].copy()
        # The geoms the size and friction perturbations scale, and their nominal values.
        self.sized_geoms = [self.ids.box_geom] + ([self.ids.grip_geom]
                                                  if self.ids.grip_geom >= 0 else [])
        self.box_geom_size = self.model.geom_size[self.sized_geoms].copy()
        self.box_geom_bounds = (self.model.geom_rbound[self.sized_geoms].copy(),
                                self.model.geom_aabb[self.sized_geoms].copy())
        self.rubbing_geoms = [self.ids.box_geom, *self.ids.tray_geoms]
        self.rubbing_friction = self.model.geom_friction[self.rubbing_geoms, 0].copy()

    def programs(self, models: AG.Models) -> _Programs:
        """The jitted agent functions for ``models``' layout (built on first use, shared by
        the plants of the same scenario and compiled settings: the perturbations are data)."""
        n_steps = self.scenario.n_control_steps * self.n_sub
        with _PROGRAMS_LOCK:
            return _programs(self.scenario, self.cfg.compiled_part(), n_steps, self.h,
                             Packing(models))


def run_episode(plant: MujocoPlant, models: AG.Models, key, trace: bool = False,
                model=None, models_buffer=None, fault_tick: int = -1):
    """One episode (``jaxtoss.sim.physics``): ``(Episodes of one episode (numpy), trace)``.

    ``model``: the ``MjModel`` to step (``plant.model`` when None; give each thread its own
    copy). ``models_buffer``: ``plant.programs(models).pack_models(models)``, when already made.
    ``fault_tick``: a test hook for the divergence path: at that control tick the box's
    velocity is set to NaN (-1: never), as in ``plant_mjx.run_batch``.
    ``trace`` (when asked): dict of per-tick numpy arrays ``time``, ``q``, ``dq``,
    ``dq_command``, ``object_position``, ``object_velocity``, ``target_position``, ``phase``,
    ``box_in_tool`` (the box's centre in the left tool's frame: the grasp's slip),
    ``pad_distance`` (between the pads' centres), ``pad_contacts`` ((2,) bool: the contact
    grasp's grip touches the left, the right pad).
    """
    import mujoco

    sc, cfg, ids = plant.scenario, plant.cfg, plant.ids
    m = plant.model if model is None else model
    h, n_sub, dt = plant.h, plant.n_sub, sc.control_dt
    n_ticks = sc.n_control_steps
    period = cfg.agent.replan_period
    prog = plant.programs(models)
    mbuf = _pack_on_host(prog, models) if models_buffer is None else models_buffer
    sbuf, tray_pos, tray_vel = prog.start(mbuf, jax.device_put(jax.random.key_data(key),
                                                               _host()))
    tray_pos, tray_vel = np.asarray(tray_pos, float), np.asarray(tray_vel, float)
    belt_y, belt_v = tray_pos[:, 1], tray_vel[:, 1]
    perturb = cfg.perturb
    pert, noise = prog.draw(jax.device_put(jax.random.key_data(key), _host()), perturb,
                            n_ticks * n_sub if perturb.torque_noise > 0 else 0)
    pert = jax.tree.map(np.asarray, pert)
    noise = np.asarray(noise, float)
    size_f, friction_f = float(pert.size_factor), float(pert.friction_factor)
    m.body_mass[ids.box_body] = plant.box_mass * float(pert.mass_factor)
    m.body_inertia[ids.box_body] = plant.box_inertia * float(pert.mass_factor) * size_f ** 2
    m.geom_size[plant.sized_geoms] = plant.box_geom_size * size_f
    m.geom_rbound[plant.sized_geoms] = plant.box_geom_bounds[0] * size_f  # the broad phase's
    m.geom_aabb[plant.sized_geoms] = plant.box_geom_bounds[1] * size_f
    m.geom_friction[plant.rubbing_geoms, 0] = plant.rubbing_friction * friction_f
    release_offset = int(pert.release_offset)
    never = n_ticks * n_sub + abs(release_offset) + 1
    release_at = never  # the physics step at which the weld lets go
    setup = models.setup
    d = mujoco.MjData(m)
    d.qpos[:] = SC.initial_qpos(m, ids, np.asarray(setup.q_standby), np.asarray(
        setup.box_position), tray_pos[0, 1])
    d.eq_active[ids.weld] = 0
    d.eq_active[ids.pallet_weld] = 1
    m.geom_pos[ids.box_geom] = SC.GHOST_OFFSET  # no box contact before the release
    mujoco.mj_forward(m, d)
    # Views into MjData (made once: each attribute access builds a new array object).
    qpos, qvel, ctrl, xfrc = d.qpos, d.qvel, d.ctrl, d.xfrc_applied
    qfrc_bias, qfrc_passive = d.qfrc_bias, d.qfrc_passive
    arm_q, arm_v, arm_u = _index(ids.arm_qpos), _index(ids.arm_dof), _index(ids.arm_actuators)
    bq, bv, tq, tv = ids.box_qpos, ids.box_dof, ids.tray_qpos, ids.tray_dof
    box_force = xfrc[ids.box_body, :3]
    effort = np.asarray(ids.effort)
    x0, z0 = sc.tray_start[0], sc.tray_start[2]
    # The drag force of the planner's eta and nominal mass, times the eta factor (physics).
    eta, box_mass = float(models.eta) * float(pert.eta_factor), plant.box_mass
    paper_drag = cfg.drag == "paper"
    landing_height, max_pen = sc.landing_height, cfg.max_penetration
    full_m = np.zeros((m.nv, m.nv))
    mass_view = full_m[arm_v, arm_v] if isinstance(arm_v, slice) else None
    # MuJoCo C resets a state it finds non-finite (and warns): read the warnings.
    bad_warnings = [int(w) for w in (mujoco.mjtWarning.mjWARN_BADQPOS,
                                     mujoco.mjtWarning.mjWARN_BADQVEL,
                                     mujoco.mjtWarning.mjWARN_BADQACC)]
    mon = PH.monitor_init(np.float64, np)
    energy = 0.0
    q_ref = qpos[arm_q].copy()
    dq_prev = np.zeros(14)
    x_in = np.zeros(32, prog.dtype)
    x_in[31] = float(pert.latency)
    cmd_released = False
    phase = int(C.Phase.STANDBY)
    tray_geoms = np.asarray(ids.tray_geoms)
    # The contact grasp (PhysicsConfig.grasp): the pads squeeze the box from the grasp to the
    # release; the box is released when it no longer touches either pad.
    contact_grasp = cfg.grasp == "contact"
    squeezing, letting_go, opening_until = False, False, -1
    open_steps = int(round(cfg.open_time / h))
    pads = np.asarray(ids.pad_geoms)
    jac_l, jac_r = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    grip_rel = np.zeros(3)  # the box in the left tool's frame at the grasp

    def box_in_tool():
        return SC.weld_relpose(d.xpos[ids.tool_body], d.xmat[ids.tool_body].reshape(3, 3),
                               d.xquat[ids.tool_body], d.xpos[ids.box_body],
                               d.xquat[ids.box_body], np)

    def squeeze():
        """(14,) the joint torques of the pads pressing on the box along the line between
        them (``squeeze_force`` each, inward)."""
        p_l, p_r = d.geom_xpos[pads[0]], d.geom_xpos[pads[1]]
        u = p_r - p_l
        u = u / max(float(np.linalg.norm(u)), 1e-9)
        mujoco.mj_jac(m, d, jac_l, None, p_l, ids.pad_bodies[0])
        mujoco.mj_jac(m, d, jac_r, None, p_r, ids.pad_bodies[1])
        f = cfg.squeeze_force * u
        return jac_l[:, arm_v].T @ f - jac_r[:, arm_v].T @ f

    def pad_contacts():
        """(2,) bool: the box's grip geom touches the left, the right pad."""
        nc = d.ncon
        if not nc or ids.grip_geom < 0:
            return np.zeros(2, bool)
        geom = d.contact.geom[:nc]
        grip = (geom == ids.grip_geom).any(axis=1) & (d.contact.dist[:nc] < 0)
        return np.array([bool(np.any(grip & (geom == p).any(axis=1))) for p in pads])

    def touches_pads():
        return bool(pad_contacts().any())
    tr = {k: [] for k in ("time", "q", "dq", "dq_command", "object_position", "object_velocity",
                          "target_position", "phase", "box_in_tool", "pad_distance",
                          "pad_contacts")}

    def tray_now():
        return (np.array([x0, qpos[tq], z0]), np.array([0.0, qvel[tv], 0.0]))

    for k in range(n_ticks):
        t = k * dt
        if k % period == 0:
            if k > 0 and _finished(mon, cmd_released, phase, t, cfg):
                break
            sbuf = prog.replan(mbuf, sbuf, qpos[arm_q].astype(prog.dtype))
        x_in[:14] = qpos[arm_q]
        x_in[14:28] = qvel[arm_v]
        x_in[28:31] = (x0 - tray_pos[k * n_sub, 0], qpos[tq] - belt_y[k * n_sub],
                       z0 - tray_pos[k * n_sub, 2])  # the belt's deviation from the profile
        sbuf, out = prog.tick(mbuf, sbuf, x_in)
        out = np.asarray(out, float)
        dq_cmd = out[:14]
        grasped, release, phase = out[_OUT_GRASPED] > 0.5, out[_OUT_RELEASE] > 0.5, \
            int(round(out[_OUT_PHASE]))
        if trace:
            for name, v in (("time", t), ("q", qpos[arm_q].copy()), ("dq", qvel[arm_v].copy()),
                            ("phase", phase), ("dq_command", dq_cmd),
                            ("object_position", qpos[bq:bq + 3].copy()),
                            ("object_velocity", qvel[bv:bv + 3].copy()),
                            ("target_position", tray_now()[0]),
                            ("box_in_tool", box_in_tool()[:3]),
                            ("pad_distance", float(np.linalg.norm(d.geom_xpos[pads[1]]
                                                                  - d.geom_xpos[pads[0]]))),
                            ("pad_contacts", pad_contacts())):
                tr[name].append(v)
        if grasped and not mon.welded and not mon.released:
            rel = box_in_tool()
            grip_rel = rel[:3].copy()
            if contact_grasp:
                squeezing = True
            else:
                m.eq_data[ids.weld, 3:10] = rel
                d.eq_active[ids.weld] = 1
            d.eq_active[ids.pallet_weld] = 0
            mon = mon._replace(welded=np.True_)
        if k == fault_tick:
            qvel[bv] = np.nan
        in_cycle = phase not in (C.Phase.STANDBY, C.Phase.DONE)
        if release and not cmd_released:
            cmd_released = True
            if mon.welded:
                release_at = (k + 1) * n_sub + release_offset
        for j in range(n_sub):
            i = k * n_sub + j
            if mon.welded and i >= release_at:  # the weld lets go (the box state now)
                if contact_grasp:  # the hands open; the box leaves when it is free
                    squeezing, letting_go, opening_until = False, True, i + open_steps
                else:
                    d.eq_active[ids.weld] = 0
                    mon = mon._replace(
                        welded=np.False_, released=np.True_, release_time=i * h,
                        release_position=qpos[bq:bq + 3].copy(),
                        release_velocity=qvel[bv:bv + 3].copy(),
                        grasp_slip=float(np.linalg.norm(box_in_tool()[:3] - grip_rel)))
                release_at = never
            if letting_go and not touches_pads():
                letting_go = False
                mon = mon._replace(welded=np.False_, released=np.True_, release_time=i * h,
                                   release_position=qpos[bq:bq + 3].copy(),
                                   release_velocity=qvel[bv:bv + 3].copy(),
                                   grasp_slip=float(np.linalg.norm(box_in_tool()[:3]
                                                                   - grip_rel)))
            mujoco.mj_fullM(m, d, full_m)
            mass = mass_view if mass_view is not None else full_m[np.ix_(arm_v, arm_v)]
            qn, dqn = qpos[arm_q], qvel[arm_v]
            tau, q_ref = TR.tracking_torque(mass, qfrc_bias[arm_v] - qfrc_passive[arm_v], qn,
                                            dqn, q_ref, dq_prev, dq_cmd, j / n_sub, dt, effort,
                                            cfg.tracking, np)
            if squeezing or i < opening_until:  # the pads press on the box, or pull apart
                tau = np.clip(tau + (squeeze() if squeezing else -squeeze()), -effort, effort)
            if noise.shape[0]:
                tau = np.clip(tau + noise[i], -effort, effort)
            power = float(np.abs(dqn) @ np.abs(tau))
            ctrl[arm_u] = tau
            ctrl[ids.belt_actuator] = belt_v[i] + cfg.belt_gain * (belt_y[i] - qpos[tq])
            box0, vel0 = qpos[bq:bq + 3].copy(), qvel[bv:bv + 3].copy()
            box_force[:] = DR.paper_drag_force(vel0, box_mass, eta, np) \
                if paper_drag and not mon.welded else 0.0
            mujoco.mj_step(m, d)
            q_ref = TR.reference_step(q_ref, dq_prev, dq_cmd, j / n_sub, (j + 1) / n_sub, dt, np)
            nc = d.ncon
            touching, deepest = False, 0.0
            if nc:
                geom, dist = d.contact.geom[:nc], d.contact.dist[:nc]
                deepest = min(float(dist.min()), 0.0)
                box_pair = (geom == ids.box_geom).any(axis=1)
                tray_pair = np.isin(geom, tray_geoms).any(axis=1)
                touching = bool(np.any(box_pair & tray_pair & (dist < 0)))
            finite = bool(np.isfinite(qpos).all() and np.isfinite(qvel).all()) and \
                all(d.warning[w].number == 0 for w in bad_warnings)
            if mon.solid and not mon.landed:  # in flight: the landing is watched
                tp, tvel = tray_now()
                mon = PH.monitor_step(mon._replace(energy=energy), t + (j + 1) * h, h, box0,
                                      vel0, qpos[bq:bq + 3].copy(), qvel[bv:bv + 3].copy(),
                                      tp, tvel, touching, deepest, finite, power, in_cycle,
                                      landing_height, cfg, np)
                energy = float(mon.energy)
            else:  # monitor_step's result when no landing can happen (cheaper)
                if in_cycle and finite:
                    energy += power * h
                if not finite or deepest < -max_pen:
                    mon = mon._replace(diverged=np.True_)
                if mon.released and qvel[bv + 2] <= 0:
                    mon = mon._replace(solid=np.True_)
            if mon.solid and m.geom_pos[ids.box_geom, 2] != 0.0:
                m.geom_pos[ids.box_geom] = 0.0
            if mon.diverged:
                break
        if mon.diverged:
            break
        if mon.welded and not grasped and release_at == never and not letting_go:
            d.eq_active[ids.weld] = 0  # put back (a retreat)
            squeezing = False
            mon = mon._replace(welded=np.False_)
        dq_prev = dq_cmd
    mon = mon._replace(energy=energy)
    m.geom_pos[ids.box_geom] = 0.0
    m.body_mass[ids.box_body], m.body_inertia[ids.box_body] = plant.box_mass, plant.box_inertia
    m.geom_size[plant.sized_geoms] = plant.box_geom_size
    m.geom_rbound[plant.sized_geoms], m.geom_aabb[plant.sized_geoms] = plant.box_geom_bounds
    m.geom_friction[plant.rubbing_geoms, 0] = plant.rubbing_friction
    box = np.nan_to_num(qpos[bq:bq + 3].copy(), nan=np.inf)
    vel = np.nan_to_num(qvel[bv:bv + 3].copy(), nan=np.inf)
    tp, tvel = tray_now()
    dtype = prog.dtype
    mon_j = jax.tree.map(lambda a: np.asarray(a, dtype) if np.asarray(a).dtype != bool
                         else np.asarray(a), mon)
    ep = prog.finish(mbuf, sbuf, mon_j, *(np.asarray(a, dtype) for a in (box, vel, tp, tvel)))
    ep = jax.tree.map(np.asarray, ep)
    if trace:
        return ep, {k: np.asarray(v) for k, v in tr.items()}
    return ep, None


def run_episodes(plant: MujocoPlant, models: AG.Models, keys, threads: int = 1,
                 progress=None) -> EP.Episodes:
    """The episodes of ``keys`` (E,), on ``threads`` host threads: ``Episodes`` (numpy).

    ``progress``: called with the count of finished episodes after each one.
    """
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ValueError(f"threads: expected an int >= 1, got {threads!r}")
    mbuf = _pack_on_host(plant.programs(models), models)
    n = int(keys.shape[0])
    local = threading.local()
    done = [0]
    lock = threading.Lock()

    def one(i):
        if not hasattr(local, "model"):
            local.model = copy.copy(plant.model)
        ep, _ = run_episode(plant, models, keys[i], model=local.model, models_buffer=mbuf)
        with lock:
            done[0] += 1
            if progress is not None:
                progress(done[0])
        return ep

    if threads == 1:
        parts = [one(i) for i in range(n)]
    else:
        with concurrent.futures.ThreadPoolExecutor(threads) as pool:
            parts = list(pool.map(one, range(n)))
    return stack(parts)


def _host():
    """The host's CPU device: the agent's per-tick calls run there, beside MuJoCo C (on a GPU
    machine a round trip to the GPU every tick would cost more than the tick)."""
    return jax.devices("cpu")[0]


def _pack_on_host(prog: _Programs, models: AG.Models):
    """The models' buffers, committed to the host's CPU (so the agent's calls run there)."""
    return prog.pack_models(jax.device_put(models, _host()))


def _finished(mon, cmd_released, phase, t, cfg: PH.PhysicsConfig) -> bool:
    """The episode is over (checked at the period boundaries, as in the MJX plant)."""
    if mon.diverged:
        return True
    if mon.released and not mon.landed and t > float(mon.release_time) + cfg.max_flight:
        return True
    if phase != C.Phase.DONE:
        return False
    return (not cmd_released) or (bool(mon.landed) and t >= float(mon.landing_time)
                                  + cfg.settle_time)


def stack(parts) -> EP.Episodes:
    """Episodes of single episodes stacked along a new leading axis."""
    return jax.tree.map(lambda *a: np.stack(a), *parts)
