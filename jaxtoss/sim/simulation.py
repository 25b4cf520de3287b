"""``simulate``: episodes of a scenario, batched, on one of the simulation backends.

``simulate(scenario, backend="kinematic", n_episodes=..., key=...)`` draws every episode's
randomness from ``jax.random.split(key, n_episodes)`` (so episode ``i`` is the same whatever
the batch size; ``map`` and ``vmap`` agree up to float32 rounding, which can move a discrete
event such as the release by one tick: measured 5 ms, 6 mm of release position, 1.4 mm of
landing), runs the episodes in batches of ``batch_size`` through one
compiled program per configuration, and returns one ``Episodes``. The batch runs as
``lax.map`` (one episode after the other, each skipping the work it does not need: the CPU
default) or ``vmap`` (all in lock-step: the GPU default). A few episodes (``n_trace``) can be
run again with their per-tick time series, for figures (``Episodes.trace``).

Backends: ``"kinematic"`` (``jaxtoss.sim.kinematic``: commanded joint velocities integrated
exactly, the box carried rigidly, flown by the exact model); ``"mujoco"`` (MuJoCo C on the
host, ``jaxtoss.sim.plant_mujoco``: one episode after the other, the agent jitted per tick)
and ``"mjx"`` (``jaxtoss.sim.plant_mjx``: the batch as one program, ``map`` or ``vmap``),
both in rigid-body physics with the same agent (``jaxtoss.sim.physics``, settings
``PhysicsConfig``; ``docs/simulation.md``). Traces (``n_trace``) are the kinematic backend's.
"""

from __future__ import annotations

import dataclasses
import functools
import time as _time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxtoss import parallel
from jaxtoss.flight import projectile
from jaxtoss.learning.throwing_map import ThrowingMap
from jaxtoss.motion import controller as C
from jaxtoss.planning import release
from jaxtoss.planning.workspace import TossableWorkspace
from jaxtoss.sim import episodes as EP
from jaxtoss.sim import kinematic as K
from jaxtoss.sim import physics as PH
from jaxtoss.sim import scenario as S

__all__ = ["BACKENDS", "METHODS", "prepare_models", "simulate"]

BACKENDS = ("kinematic", "mujoco", "mjx")
METHODS = ("map", "vmap")


def prepare_models(scenario: S.Scenario, config: K.KinematicConfig = K.KinematicConfig(), *,
                   robot=None, workspace=None, throwing_map=None, dtype=None) -> K.Models:
    """The constant inputs of the episodes (eager: the controller's set-up solves two IKs).

    Args:
      scenario: ``Scenario`` (its object gives the box and eta).
      config: ``KinematicConfig`` (the planner's pick position is the pallet grasp).
      robot, workspace, throwing_map: the models; the shipped ones when None.
      dtype: float dtype (JAX's default float when None).

    Raises:
      ValueError: the workspace was trained for another eta than the scenario's object.
    """
    dtype = jnp.zeros(()).dtype if dtype is None else jnp.dtype(dtype)
    obj = scenario.object
    r = release._default_robot() if robot is None else robot
    w = TossableWorkspace.default() if workspace is None else workspace
    t = ThrowingMap.default() if throwing_map is None else throwing_map
    if not abs(float(w.eta) - float(obj.eta)) <= 1e-2 * abs(float(w.eta)):
        raise ValueError(f"workspace: trained for eta = {float(w.eta):.6g} 1/m, the scenario's "
                         f"object has eta = {float(obj.eta):.6g} 1/m")
    size = jnp.asarray(obj.size, dtype)
    setup = C.controller_setup(r, size, config.planner.pick_position, config.controller,
                               dtype=dtype)
    q_grasp = jnp.asarray(release.default_start(r, obj.size), dtype)
    return K.Models(jax.tree.map(jnp.asarray, r), t.astype(dtype), w.astype(dtype), setup,
                    q_grasp, size, jnp.asarray(obj.eta, dtype), jnp.eye(3, dtype=dtype))


@functools.lru_cache(maxsize=16)
def _episodes_fn(scenario, cfg, method):
    """``fn(models, keys) -> Episodes`` of one configuration (one function object per
    configuration: ``parallel.shard_apply`` caches its program per function)."""
    def fn(models, keys):
        return _run(scenario, models, keys, cfg, method, False)[0]

    return fn


@functools.partial(jax.jit, static_argnames=("scenario", "cfg", "method", "trace"))
def _run(scenario, models, keys, cfg, method, trace):
    def one(key):
        return K.episode(scenario, models, key, cfg, trace=trace)

    if method == "vmap":
        return jax.vmap(one)(keys)
    return jax.lax.map(one, keys)


def _object_motion(tr, episodes, models, n_trace, dt):
    """(K, T, 3) positions and velocities of the box in the traced episodes: on the pallet
    until the grasp, carried (the pads' midpoint, velocity by differences) until the release,
    then its exact flight (Eq. 8) up to the landing, where it stays."""
    pos = np.array(tr.object_position, dtype=float)
    phase = np.asarray(tr.phase)
    # Before the grasp the box rests on the pallet.
    held_before = np.cumsum(phase >= C.Phase.TRANSPORT, axis=1) > 0
    on_pallet = ~held_before
    pos = np.where(on_pallet[..., None], np.asarray(models.setup.box_position, float), pos)
    vel = np.gradient(pos, dt, axis=1)
    t = np.asarray(tr.time, dtype=float)
    for i in range(n_trace):
        t_rel = float(episodes.release_time[i])
        if not np.isfinite(t_rel):
            continue
        t_end = float(episodes.landing_time[i])
        after = t[i] >= t_rel
        t_fly = np.minimum(t[i][after], t_end if np.isfinite(t_end) else t[i][-1]) - t_rel
        fl = projectile.trajectory(np.asarray(episodes.release_position[i], float),
                                   np.asarray(episodes.release_velocity[i], float),
                                   float(models.eta), t_fly)
        pos[i, after] = np.asarray(fl.position)
        v = np.asarray(fl.velocity)
        if np.isfinite(t_end):
            v = np.where((t[i][after] >= t_end)[:, None], 0.0, v)
        vel[i, after] = v
    return pos, vel


def _default_method():
    return "vmap" if jax.default_backend() == "gpu" else "map"


def simulate(scenario: S.Scenario | None = None, *, backend: str = "kinematic",
             n_episodes: int = 100, key=None, adaptation: bool = True,
             config: K.KinematicConfig | None = None, models: K.Models | None = None,
             n_trace: int = 0, method: str | None = None, batch_size: int | None = None,
             progress: Callable[[str], None] | None = None,
             physics: PH.PhysicsConfig | None = None, threads: int = 1,
             keys=None, strategy: str | None = None, devices=None) -> EP.Episodes:
    """Simulate ``n_episodes`` episodes of ``scenario`` closed loop.

    Args:
      scenario: ``Scenario``; ``Scenario()`` (the paper's constant 0.30 m/s trial) when None.
      backend: ``"kinematic"``, ``"mujoco"`` or ``"mjx"`` (module docstring).
      n_episodes: episodes (>= 1).
      key: JAX PRNG key (``jax.random.key(0)`` when None); episode ``i`` uses
        ``jax.random.split(key, n_episodes)[i]``.
      adaptation: apply beta and alpha (Eq. 38-41); False is the paper's baseline (beta = 1).
      config: ``KinematicConfig``; its ``controller.adaptation`` is set from ``adaptation``.
      models: ``Models`` from ``prepare_models`` (built, with the shipped models, when None).
      n_trace: the first ``n_trace`` episodes also return their time series (``trace``).
      method: ``"map"`` or ``"vmap"`` (default: vmap on a GPU, map otherwise).
      batch_size: episodes per compiled call (default: all, at most 4096).
      progress: called with one line after each batch (each episode on ``"mujoco"``).
      physics: ``PhysicsConfig`` of the physics backends (its ``agent`` is replaced by
        ``config``); ``PhysicsConfig()`` when None.
      threads: host threads over the episodes of ``backend="mujoco"`` (each its own
        ``MjData`` and model copy; the results do not depend on it).
      keys: (E,) the episodes' own keys instead of ``split(key, n_episodes)`` (a chunk of a
        larger run: ``jax.random.split(key, N)[a:b]``); ``key`` and ``n_episodes`` are then
        not used.
      strategy: ``"toss"`` or ``"place"`` (the pick-and-place baseline of Sec. 7.3: the box
        carried over the tray and released at its velocity); replaces ``config.strategy``
        when given.
      devices: the episodes of a batch split over these devices (``jaxtoss.parallel``: None
        every local device, an int the first that many, or a list; the kinematic and MJX
        backends; the results equal one device's). On a CPU JAX has one device unless
        ``jaxtoss.parallel.use_cpu_cores()`` ran first: then the episodes run on every core.
        MuJoCo C runs on the host: use ``threads``.

    Returns:
      ``Episodes`` over the ``n_episodes`` episodes (its ``trace`` None when ``n_trace`` is 0).

    Raises:
      ValueError: an unknown backend or method, a non-positive count, a wrong type.
    """
    scenario = S.Scenario() if scenario is None else scenario
    if keys is not None:
        if not jax.dtypes.issubdtype(jnp.asarray(keys).dtype, jax.dtypes.prng_key) \
                or jnp.ndim(keys) != 1 or len(keys) < 1:
            raise ValueError("keys: expected a 1-D array of JAX PRNG keys (jax.random.key)")
        n_episodes = int(keys.shape[0])
    if not isinstance(scenario, S.Scenario):
        raise ValueError(f"scenario: expected a Scenario, got {type(scenario).__name__}")
    if backend not in BACKENDS:
        raise ValueError(f"backend: expected one of {BACKENDS}, got {backend!r}")
    if isinstance(n_episodes, bool) or not isinstance(n_episodes, (int, np.integer)) \
            or n_episodes < 1:
        raise ValueError(f"n_episodes: expected an int >= 1, got {n_episodes!r}")
    if isinstance(n_trace, bool) or not isinstance(n_trace, (int, np.integer)) \
            or not 0 <= n_trace <= n_episodes:
        raise ValueError(f"n_trace: expected an int in [0, n_episodes], got {n_trace!r}")
    method = _default_method() if method is None else method
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    config = K.KinematicConfig() if config is None else config
    if not isinstance(config, K.KinematicConfig):
        raise ValueError(f"config: expected a KinematicConfig, got {type(config).__name__}")
    if strategy is not None and strategy != config.strategy:
        if strategy not in K.STRATEGIES:
            raise ValueError(f"strategy: expected one of {K.STRATEGIES}, got {strategy!r}")
        config = dataclasses.replace(config, strategy=strategy)
    if config.controller.adaptation != bool(adaptation):
        config = dataclasses.replace(config, controller=dataclasses.replace(
            config.controller, adaptation=bool(adaptation)))
    batch_size = min(int(n_episodes), 4096) if batch_size is None else int(batch_size)
    if batch_size < 1:
        raise ValueError(f"batch_size: expected >= 1, got {batch_size!r}")
    key = jax.random.key(0) if key is None else key
    models = prepare_models(scenario, config) if models is None else models
    keys = jax.random.split(key, int(n_episodes)) if keys is None else keys
    if devices is not None:
        if backend == "mujoco":
            raise ValueError("devices: the MuJoCo C backend runs on the host; use threads=")
        parallel.device_list(devices)  # ValueError naming devices
    if backend != "kinematic":
        if n_trace:
            raise ValueError("n_trace: traces are the kinematic backend's; expected 0 for "
                             f"backend {backend!r}")
        physics = PH.PhysicsConfig() if physics is None else physics
        if not isinstance(physics, PH.PhysicsConfig):
            raise ValueError(f"physics: expected a PhysicsConfig, got {type(physics).__name__}")
        physics = dataclasses.replace(physics, agent=config)
        if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) \
                or threads < 1:
            raise ValueError(f"threads: expected an int >= 1, got {threads!r}")
        return _simulate_physics(scenario, backend, models, keys, physics, method, batch_size,
                                 progress, int(threads), devices)
    fn = _episodes_fn(scenario, config, method)
    out = _in_batches(lambda chunk: parallel.shard_apply(fn, (chunk,), (models,),
                                                         devices=devices),
                      keys, batch_size, progress)
    if n_trace:
        _, tr = _run(scenario, models, keys[:n_trace], config, method, True)
        pos, vel = _object_motion(tr, out, models, n_trace, scenario.control_dt)
        tvel = np.gradient(np.asarray(tr.target_position), scenario.control_dt, axis=1)
        trace = EP.Trace(jnp.arange(n_trace, dtype=jnp.int32), tr.time, tr.q, tr.dq,
                         pos, vel, tr.target_position, tvel,
                         tr.target_estimate, tr.beta, tr.alpha, tr.phase)
        out = out._replace(trace=jax.tree.map(np.asarray, trace))
    return jax.tree.map(jnp.asarray, out)


@functools.lru_cache(maxsize=8)
def _plant(backend, scenario, physics, box_position, setup_key):
    """The physics plant of a configuration (cached: the MJX model is built once)."""
    from jaxtoss.sim import plant_mjx, plant_mujoco

    if backend == "mujoco":
        return plant_mujoco.MujocoPlant(scenario, physics, box_position)
    return plant_mjx.MjxPlant(scenario, physics, box_position, _SetupQ(setup_key))


class _SetupQ:
    def __init__(self, q):
        self.q_standby = np.asarray(q)


def _simulate_physics(scenario, backend, models, keys, physics, method, batch_size, progress,
                      threads, devices):
    from jaxtoss.sim import plant_mjx, plant_mujoco

    box = tuple(float(v) for v in np.asarray(models.setup.box_position))
    q_standby = tuple(float(v) for v in np.asarray(models.setup.q_standby))
    plant = _plant(backend, scenario, physics, box, q_standby)
    n_episodes = keys.shape[0]
    t0 = _time.perf_counter()
    if backend == "mujoco":
        def report(done):
            if progress is not None:
                rate = done / max(_time.perf_counter() - t0, 1e-9) * 60
                progress(f"{done}/{n_episodes} episodes, {rate:.1f} per minute")

        out = plant_mujoco.run_episodes(plant, models, keys, threads=threads, progress=report)
        return jax.tree.map(jnp.asarray, out)
    out = _in_batches(lambda chunk: plant_mjx.run_batch(plant, models, chunk, method,
                                                        devices=devices),
                      keys, batch_size, progress)
    return jax.tree.map(jnp.asarray, out)


def _in_batches(run, keys, batch_size, progress):
    """``run(keys)`` over the keys in batches of ``batch_size`` (the last one padded: one
    compiled size), concatenated; ``progress`` gets a line after each batch."""
    n_episodes = keys.shape[0]
    parts, t0 = [], _time.perf_counter()
    for start in range(0, n_episodes, batch_size):
        chunk = keys[start:start + batch_size]
        n = chunk.shape[0]
        if n < batch_size and start > 0:
            chunk = jnp.concatenate([chunk, jnp.broadcast_to(chunk[-1:], (batch_size - n,))])
        ep = run(chunk)
        parts.append(jax.tree.map(lambda a, n=n: np.asarray(a)[:n], ep))
        if progress is not None:
            done = start + n
            rate = done / max(_time.perf_counter() - t0, 1e-9) * 60
            progress(f"{done}/{n_episodes} episodes, {rate:.1f} per minute")
    return EP.concatenate_episodes(parts) if len(parts) > 1 else parts[0]
