"""Physics episodes: what both plants (MuJoCo C, MJX) share: settings, bookkeeping, outcome.

An episode in rigid-body physics runs the same agent as the kinematic plant
(``jaxtoss.sim.agent``: estimator, 10 Hz re-plan, 200 Hz controller) against the scene of
``jaxtoss.sim.scene``; at each control tick ``k`` (5 ms):

1. at the start of each ``replan_period`` the agent re-plans (``agent_replan``) from the
   measured joints;
2. motion capture sees the *physical* tray (the exact profile at the frame's time plus the
   belt's tracking deviation now, plus noise: ``observe_act``); the agent acts on the measured
   ``(q, dq)`` and gives a joint-velocity command;
3. the weld is switched on the tick the controller holds the box (``Command.grasped``), with
   the relative pose measured then, and off after the tick of the release (``Command.release``:
   the ramp of ``jaxtoss.sim.tracking`` reaches the release velocity at the tick's end);
4. two physics steps of 2.5 ms: the tracking torques, the belt's velocity command, the paper's
   drag on the free box (``jaxtoss.sim.drag``), the step, and the bookkeeping (``Monitor``):
   the physical release state, the landing, Eq. 42's energy, divergence.

**The contact grasp** (``PhysicsConfig.grasp="contact"``, MuJoCo C only): instead of the weld,
from the grasp tick the pads press on the box's grip geom (``jaxtoss.sim.scene``) with
``squeeze_force`` each, a joint torque ``J_L^T f - J_R^T f`` (``f`` along the line between the
pads) added to the tracking law's; friction holds the box. At the release the squeeze turns
into the same force pulling the pads apart for ``open_time`` (the velocity command still holds
the grasp width), and the box is released at the first step it touches neither pad. Both
grasps record how far the box moved in the left pad's frame from the grasp to the release
(``Monitor.grasp_slip``, ``Episodes.grasp_slip``).

**Contacts of the box** are on from the apex of its flight (``Monitor.solid``; before, its geom
is out of reach: ``jaxtoss.sim.scene.GHOST_OFFSET``): the planner's releases put the box low
over the belt, above the intercept, with its bottom below the tray's rims (e.g. centre at
z = 0.368 m, bottom 0.238 m, rims up to 0.27 m), so in contact the released box would meet
the tray at once; the held box waiting at the stroke's start meets the approaching tray too.
Both are real collisions of the planned motion (the kinematic plant cannot see them); they
are left out here and reported (docs/simulation.md).

**Landing** (``Episodes.landing_position``): the box's centre at its first contact with the
tray (floor or rim: any contact of the box with a tray geom) after the apex, or where it
crosses the landing plane (the tray surface plus half the box's height, ``Scenario.
landing_height``) if that comes first, interpolated within the step. A level box touches the
tray floor exactly when its centre crosses that plane, so for a box landing flat in the tray
both are the same point and equal the kinematic plant's; a box tilted in flight touches
earlier with an edge (its centre higher); a box missing the tray is scored at the plane.
The planner aims the centre at that same plane (``PlannerConfig.land_on_surface``).

**Rest** (``Episodes.rests_in_tray``): at the episode's end (``settle_time`` after the landing,
once the robot is back in standby) the box's centre lies over the tray, at the landing
height within ``rest_height_tol`` (flat on the tray floor, not on a rim) and moves relative
to the tray slower than ``rest_speed``.

**Perturbations** (``Perturbations``, each its own switch, 0: off), drawn per episode from
its key (``sample_perturbation``, each quantity from its own ``fold_in`` of the key, apart
from the scenario's draws): the box's mass (factor ``U(1 - mass, 1 + mass)``, inertia scaled
alike; the drag *force* stays the planner's, so the drag deceleration scales as 1 / mass);
the simulated drag's eta against the planner's (factor ``U(1 - eta, 1 + eta)``); the
release's timing (the weld let go ``U(-j, j)`` s from the controller's release, rounded to
physics steps: the tracking ramp reaches the release velocity at the tick's end, so the box
leaves earlier or later than planned); white noise on every motor torque at every physics
step (N m; then clipped to the effort limits); a motion-capture latency (each frame shows
the tray as it was ``latency`` s earlier; fixed, not drawn, so that a sensitivity table reads
as a delay); the box's size (factor ``U(1 - size, 1 + size)`` on every edge, inertia with its
square; the planner keeps the nominal box); the sliding friction of the box and the tray
(factor ``U(1 - friction, 1 + friction)``). The plants take the draws as data
(``EpisodePerturbation``): switching a perturbation compiles nothing again. The belt
profile's own randomness is the scenario's.

**Divergence**: a non-finite state, a contact deeper than ``max_penetration`` or (MuJoCo C)
a simulator warning stops the episode with ``SIM_DIVERGED``; the others of its batch go on.

The bookkeeping functions take numpy or jax arrays (``xp``), so that both plants share them.

References:
  M. Bombile, A. Billard, Sec. 6-7, Eq. 7-8, 42.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxtoss.flight import projectile
from jaxtoss.motion import controller as C
from jaxtoss.sim import agent as AG
from jaxtoss.sim import drag as DR
from jaxtoss.sim import episodes as EP
from jaxtoss.sim import scenario as S
from jaxtoss.sim import scene as SC
from jaxtoss.sim.tracking import TrackingConfig

__all__ = ["EpisodePerturbation", "Monitor", "Perturbations", "PhysicsConfig", "finish",
           "monitor_init", "monitor_step", "observe_act", "sample_perturbation"]

#: fold_in indices of the perturbation draws on an episode's key (apart from the scenario's
#: ``split``): one per quantity, never reused.
_PERTURB_DRAW = {"mass": 1001, "eta": 1002, "release": 1003, "torque_noise": 1004,
                 "size": 1005, "friction": 1006}


def _positive(name, v):
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
        raise ValueError(f"{name}: expected a positive number, got {v!r}")


def _non_negative(name, v):
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
        raise ValueError(f"{name}: expected a number >= 0, got {v!r}")


@dataclasses.dataclass(frozen=True)
class Perturbations:
    """Per-episode perturbations of the physics (module docstring); 0 switches one off.

    Attributes:
      mass: half-range of the box's mass factor (issue 13: 0.10 for +-10%; < 1).
      eta: half-range of the simulated drag's eta factor against the planner's (0.20; < 1).
      release_jitter: half-range of the release's timing error (s; 0.005 for +-5 ms).
      torque_noise: standard deviation of the motor torque noise, per joint and step (N m).
      latency: the motion capture's delay (s; fixed).
      size: half-range of the box's size factor (all edges alike; its inertia scales with
        the square, its mass is ``mass``'s). The planner and the controller keep the nominal
        box (the grasp width, the landing height): the size acts in the contacts with the
        tray and the rest; the rest's height check (``rest_height_tol``, 1 cm) holds for
        factors within about +-7%. < 1.
      friction: half-range of the factor on the sliding friction of the box and the tray
        (MuJoCo takes the larger of two geoms' frictions, so both are scaled). < 1.
    """

    mass: float = 0.0
    eta: float = 0.0
    release_jitter: float = 0.0
    torque_noise: float = 0.0
    latency: float = 0.0
    size: float = 0.0
    friction: float = 0.0

    def __post_init__(self):
        for name in ("mass", "eta", "release_jitter", "torque_noise", "latency", "size",
                     "friction"):
            _non_negative(name, getattr(self, name))
        for name in ("mass", "eta", "size", "friction"):
            if getattr(self, name) >= 1.0:
                raise ValueError(f"{name}: expected a half-range below 1, got "
                                 f"{getattr(self, name)!r}")


class EpisodePerturbation(NamedTuple):
    """One episode's draws of the ``Perturbations`` (() arrays unless said).

    Attributes:
      mass_factor: the box's mass (and inertia) over the nominal.
      eta_factor: the simulated drag's eta over the planner's.
      release_offset: () int32, physics steps between the controller's release and the
        weld's (negative: earlier).
      latency: the motion capture's delay (s).
      torque_noise: the torque noise's standard deviation (N m).
      noise_key: (2,) uint32 key data of the torque noise (step ``i``: ``fold_in(key, i)``).
      size_factor: the box's edges over the nominal.
      friction_factor: the box's and the tray's sliding friction over the nominal.
    """

    mass_factor: jax.Array
    eta_factor: jax.Array
    release_offset: jax.Array
    latency: jax.Array
    torque_noise: jax.Array
    noise_key: jax.Array
    size_factor: jax.Array
    friction_factor: jax.Array


def sample_perturbation(p: Perturbations, key, h: float, dtype=None) -> EpisodePerturbation:
    """The draws of one episode (``key``: the episode's key; ``h``: the physics step, s).

    Single instance; batch with ``jax.vmap`` over keys. Deterministic per key; a switch that
    is off gives the nominal value (factor 1, offset 0) whatever the key.
    """
    dtype = jnp.zeros(()).dtype if dtype is None else jnp.dtype(dtype)

    def sym(name):  # U(-1, 1)
        u = jax.random.uniform(jax.random.fold_in(key, _PERTURB_DRAW[name]), (), dtype)
        return 2.0 * u - 1.0

    offset = jnp.round(p.release_jitter * sym("release") / h).astype(jnp.int32)
    return EpisodePerturbation(
        mass_factor=1.0 + p.mass * sym("mass"), eta_factor=1.0 + p.eta * sym("eta"),
        release_offset=offset, latency=jnp.asarray(p.latency, dtype),
        torque_noise=jnp.asarray(p.torque_noise, dtype),
        noise_key=jax.random.key_data(jax.random.fold_in(key, _PERTURB_DRAW["torque_noise"])),
        size_factor=1.0 + p.size * sym("size"), friction_factor=1.0 + p.friction * sym("friction"))


def torque_noise(pert: EpisodePerturbation, step, impl=None):
    """(14,) the torque noise of physics step ``step`` (N m): ``N(0, torque_noise^2)``."""
    key = jax.random.wrap_key_data(pert.noise_key, impl=impl)
    return pert.torque_noise * jax.random.normal(jax.random.fold_in(key, step), (14,),
                                                 pert.torque_noise.dtype)


@dataclasses.dataclass(frozen=True)
class PhysicsConfig:
    """Settings of the physics episodes (hashable: static under jit).

    Attributes:
      agent: ``KinematicConfig`` of the agent (the same as the kinematic plant's).
      tracking: ``TrackingConfig`` of the joint law.
      contacts: ``"minimal"`` or ``"full"`` (``jaxtoss.sim.scene``).
      drag: ``"paper"`` (Eq. 7 as an external force), ``"mujoco"`` (MuJoCo's fluid) or
        ``"none"``.
      belt_gain: position feedback of the belt's velocity command on the profile's path (1/s).
      settle_time: how long after the landing the rest is judged (s).
      rest_speed: the box at rest: slower than this relative to the tray (m/s).
      rest_height_tol: ... and its centre this close to the landing height (m).
      max_penetration: a contact deeper than this is a diverged simulation (m).
      max_flight: a released box not landed after this long ends the episode (s).
      perturb: ``Perturbations`` (all off by default).
      grasp: ``"weld"`` (the grasp equality, both plants) or ``"contact"`` (MuJoCo C only:
        the pads squeeze the box and friction holds it; module docstring).
      squeeze_force: the contact grasp's squeeze, per pad, along the line between the pads
        (N); at the release the same force pulls the pads apart for ``open_time`` (s), so
        that the velocity command's grasp width does not close them on the box again.
    """

    agent: AG.KinematicConfig = AG.KinematicConfig()
    tracking: TrackingConfig = TrackingConfig()
    contacts: str = "minimal"
    drag: str = "paper"
    belt_gain: float = 20.0
    settle_time: float = 1.0
    rest_speed: float = 0.05
    rest_height_tol: float = 0.01
    max_penetration: float = 0.05
    max_flight: float = 3.0
    perturb: Perturbations = Perturbations()
    grasp: str = "weld"
    squeeze_force: float = 150.0
    open_time: float = 0.15

    def __post_init__(self):
        if not isinstance(self.agent, AG.KinematicConfig):
            raise ValueError(f"agent: expected a KinematicConfig, got {type(self.agent).__name__}")
        if not isinstance(self.tracking, TrackingConfig):
            raise ValueError(f"tracking: expected a TrackingConfig, got "
                             f"{type(self.tracking).__name__}")
        if self.contacts not in SC.CONTACTS:
            raise ValueError(f"contacts: expected one of {SC.CONTACTS}, got {self.contacts!r}")
        if self.drag not in DR.DRAG_MODELS:
            raise ValueError(f"drag: expected one of {DR.DRAG_MODELS}, got {self.drag!r}")
        if not isinstance(self.perturb, Perturbations):
            raise ValueError(f"perturb: expected Perturbations, got "
                             f"{type(self.perturb).__name__}")
        if self.grasp not in SC.GRASPS:
            raise ValueError(f"grasp: expected one of {SC.GRASPS}, got {self.grasp!r}")
        for name in ("belt_gain", "settle_time", "rest_speed", "rest_height_tol",
                     "max_penetration", "max_flight", "squeeze_force", "open_time"):
            _positive(name, getattr(self, name))

    def compiled_part(self) -> PhysicsConfig:
        """The settings the plants' programs depend on (the perturbations are data)."""
        return dataclasses.replace(self, perturb=Perturbations())


def observe_act(scenario: S.Scenario, models: AG.Models, cfg: PhysicsConfig, params,
                agent: AG.AgentState, key, q, dq, tray_deviation, latency=0.0):
    """Steps 2 of the module docstring for one tick: ``(agent, key, Command)``.

    Single instance (jit it). ``tray_deviation`` (3,): the physical tray minus the profile's
    exact position now (the belt's tracking error), added to the frame; ``latency`` (): the
    frame shows the tray that many seconds before its time stamp.
    """
    dtype = q.dtype
    t_frame, new = AG.mocap_frame(scenario, agent.tick, dtype)
    key, k = jax.random.split(key)
    z = S.measure(scenario, params, t_frame - latency, k) + tray_deviation
    agent = AG.agent_observe(agent, z, t_frame, new, cfg.agent)
    t = agent.tick.astype(dtype) * scenario.control_dt
    agent, cmd = AG.agent_act(agent, q, dq, t, models, cfg.agent)
    return agent, key, cmd


class Monitor(NamedTuple):
    """The plant's record of the physics (() or (3,) arrays; times in s, inf: never).

    Attributes:
      welded: the box is held: the weld is on (or, with the contact grasp, the pads squeeze
        it or are letting it go); released: the box left the hand after the controller's
        release.
      release_time, release_position, release_velocity: the box's state then.
      landed: the box landed (``landing_*``: its centre, time, the tray then).
      landing_time, landing_position, tray_at_landing: see the module docstring.
      impact_speed: the box's speed relative to the tray just before the landing (m/s).
      energy: Eq. 42 so far (J).
      diverged: a non-finite state or a too deep contact was seen.
      solid: the box's geom takes part in contacts (from the apex of its flight on).
      grasp_slip: how far the box moved in the left pad's frame from the grasp to the release
        (m; inf before a release).
    """

    welded: object
    released: object
    release_time: object
    release_position: object
    release_velocity: object
    landed: object
    landing_time: object
    landing_position: object
    tray_at_landing: object
    impact_speed: object
    energy: object
    diverged: object
    solid: object
    grasp_slip: object


def monitor_init(dtype, xp=jnp) -> Monitor:
    """A blank ``Monitor``."""
    inf = xp.asarray(math.inf, dtype)
    inf3 = xp.full((3,), math.inf, dtype)
    false = xp.asarray(False)
    return Monitor(false, false, inf, inf3, inf3, false, inf, inf3, inf3, inf,
                   xp.asarray(0.0, dtype), false, false, inf)


def monitor_step(mon: Monitor, t1, h, box0, vel0, box1, vel1, tray1, tray_vel1, touching,
                 deepest, finite, power, in_cycle, landing_height, cfg: PhysicsConfig,
                 xp=jnp) -> Monitor:
    """The bookkeeping of one physics step from ``t1 - h`` to ``t1``.

    Args:
      mon: ``Monitor`` before the step.
      t1: () time after the step; h: () the step (s).
      box0, vel0: (3,) the box's centre and velocity before the step; box1, vel1: after.
      tray1, tray_vel1: (3,) the tray's surface centre and velocity after the step.
      touching: () bool, a contact of the box with a tray geom after the step.
      deepest: () the deepest contact's distance (m, negative: penetration).
      finite: () bool, the state is finite.
      power: () ``sum_i |dq_i| |tau_i|`` during the step (W); in_cycle: () bool, the robot
        is between leaving standby and its return (Eq. 42's T_c).
      landing_height: the landing plane's height (m).
      cfg: ``PhysicsConfig``.
      xp: ``numpy`` or ``jax.numpy``.
    """
    touching, finite, in_cycle = (xp.asarray(a, bool) for a in (touching, finite, in_cycle))
    flying = xp.asarray(mon.solid, bool) & ~xp.asarray(mon.landed, bool)
    crossed = (box1[2] <= landing_height) & (box0[2] > landing_height)
    hit = flying & (touching | crossed)
    frac = xp.where(crossed, (box0[2] - landing_height) /
                    xp.where(crossed, box0[2] - box1[2], 1.0), 1.0)
    frac = xp.clip(frac, 0.0, 1.0)
    position = box0 + frac * (box1 - box0)
    t_hit = t1 - (1.0 - frac) * h
    tray_hit = tray1 - (1.0 - frac) * h * tray_vel1
    rel = vel0 - tray_vel1
    speed = xp.sqrt(xp.sum(rel * rel))
    bad = ~finite | (deepest < -cfg.max_penetration)
    return mon._replace(
        landed=mon.landed | hit,
        landing_time=xp.where(hit, t_hit, mon.landing_time),
        landing_position=xp.where(hit, position, mon.landing_position),
        tray_at_landing=xp.where(hit, tray_hit, mon.tray_at_landing),
        impact_speed=xp.where(hit, speed, mon.impact_speed),
        energy=mon.energy + xp.where(in_cycle & finite, power * h, 0.0),
        diverged=mon.diverged | bad,
        solid=xp.asarray(mon.solid, bool) | (xp.asarray(mon.released, bool) & (vel1[2] <= 0)))


def finish(scenario: S.Scenario, models: AG.Models, cfg: PhysicsConfig, agent: AG.AgentState,
           mon: Monitor, box_end, box_vel_end, tray_end, tray_vel_end) -> EP.Episodes:
    """The ``Episodes`` of one physics episode (jnp; single instance) from the agent's
    record, the ``Monitor`` and the final state of the box and the tray (3,) each."""
    dtype = box_end.dtype
    inf = jnp.asarray(jnp.inf, dtype)
    r = agent.record
    landed = mon.landed & ~mon.diverged
    land_pos = jnp.where(landed, mon.landing_position, inf)
    tray = jnp.where(landed, mon.tray_at_landing, inf)
    err = S.tray_plane_coordinates(scenario, land_pos, tray)
    inside = EP.in_tray(err, scenario.tray_size)
    # At rest in the tray at the end (module docstring).
    e_end = S.tray_plane_coordinates(scenario, box_end, tray_end)
    over = EP.in_tray(e_end, scenario.tray_size)
    flat = jnp.abs(box_end[2] - scenario.landing_height) <= cfg.rest_height_tol
    rel = box_vel_end - tray_vel_end
    slow = jnp.sqrt(jnp.sum(rel * rel)) <= cfg.rest_speed
    rests = landed & over & flat & slow
    s = EP.EpisodeStatus
    status = jnp.where(
        inside, s.OK,
        jnp.where(landed, s.MISSED_TRAY,
                  jnp.where(agent.ctrl.status == C.ControllerStatus.RETREATED, s.RETREATED,
                            jnp.where(~r.ever_planned | (agent.mplan.ok == 0) & ~r.released,
                                      s.NO_PLAN, s.TIMEOUT))))
    status = jnp.where(mon.diverged, s.SIM_DIVERGED, status)
    rel_ok = mon.released & ~mon.diverged
    x_r = jnp.where(rel_ok, mon.release_position, inf)
    v_r = jnp.where(rel_ok, mon.release_velocity, inf)
    model = projectile.landing(jnp.where(rel_ok, x_r, 0.0), jnp.where(rel_ok, v_r, 0.0),
                               models.eta, scenario.landing_height)
    gap = jnp.where(landed & model.reached, land_pos - model.position, inf)
    cycle = jnp.where(jnp.isfinite(r.back) & jnp.isfinite(r.started), r.back - r.started, inf)
    energy = jnp.where(jnp.isfinite(r.started) & ~mon.diverged, mon.energy, inf)
    return EP.Episodes(
        status.astype(jnp.int32), land_pos, tray, err, inside, x_r, v_r,
        jnp.where(r.released, r.planned_position, inf),
        jnp.where(r.released, r.planned_velocity, inf),
        jnp.where(rel_ok, mon.release_time, inf), jnp.where(landed, mon.landing_time, inf),
        cycle, None, rests, jnp.where(landed, mon.impact_speed, inf), gap, energy,
        agent.tick.astype(dtype) * scenario.control_dt,
        jnp.where(rel_ok, mon.grasp_slip, inf).astype(dtype), r.replans)
