"""A cheap stand-in for ``jaxtoss.sim.simulate`` in the sweep tests (same call signature).

The launcher tests run many short jobs in separate processes; the real episode program takes
30-90 s to compile per process on the 2-core dev machine. This front returns ``Episodes``
whose landing errors are drawn per episode from its key (``jax.random.split(key, n)[i]``, as
``simulate`` does: 2 cm standard deviation across and along the belt) and whose statuses and
tray flags follow from them, so every number the study writes can be recomputed
independently from the same keys. ``simulate_with_strategy`` also takes ``strategy`` (and
fills no energy): a physics-like signature without the physics outputs.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxtoss.sim import episodes as EP

#: Standard deviation of the drawn landing errors (m).
ERROR_STD = 0.02


def landing_errors(key, n: int) -> np.ndarray:
    """(n, 2) the landing errors of episodes 0..n-1 of ``key``."""
    keys = jax.random.split(key, n)
    return np.asarray(jax.vmap(lambda k: ERROR_STD * jax.random.normal(k, (2,)))(keys))


def simulate(scenario, *, backend="kinematic", n_episodes=100, key=None, adaptation=True,
             config=None, models=None, n_trace=0, method=None, batch_size=None,
             progress=None, keys=None):
    key = jax.random.key(0) if key is None else key
    if keys is None:
        err = landing_errors(key, int(n_episodes))
    else:  # the episodes' own keys (a shard of a study): the same draw per key
        err = np.asarray(jax.vmap(lambda k: ERROR_STD * jax.random.normal(k, (2,)))(keys))
        n_episodes = len(err)
    half = np.asarray(scenario.tray_size) / 2
    tray = np.all(np.abs(err) <= half, axis=-1)
    status = np.where(tray, int(EP.EpisodeStatus.OK), int(EP.EpisodeStatus.MISSED_TRAY))
    n = int(n_episodes)
    tray_pos = np.broadcast_to(np.asarray(scenario.tray_start), (n, 3))
    land = tray_pos + np.concatenate([err, np.zeros((n, 1))], axis=-1)
    rel = np.broadcast_to(np.array([0.5, 0.0, 0.8]), (n, 3))
    vel = np.broadcast_to(np.array([1.5, 0.0, 2.0]), (n, 3))
    fields = dict(status=status.astype(np.int32), landing_position=land,
                  tray_position_at_landing=tray_pos, landing_error=err, in_tray=tray,
                  release_position=rel, release_velocity=vel, planned_release_position=rel,
                  planned_release_velocity=vel, release_time=np.full(n, 6.5),
                  landing_time=np.full(n, 7.0), cycle_time=np.full(n, 4.0), trace=None)
    for name in EP.Episodes._fields:  # fields added later to Episodes: "not reached"
        if name not in fields and name not in EP.Episodes._field_defaults:
            fields[name] = np.full(n, np.inf)
    if progress is not None:
        progress(f"{n}/{n} episodes (test simulator)")
    return EP.Episodes(**{k: (None if v is None else jnp.asarray(v)) for k, v in
                          fields.items()})


def simulate_with_strategy(scenario, *, strategy="toss", **kwargs):
    return simulate(scenario, **kwargs)
