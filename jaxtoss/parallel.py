"""Sharding of batched work over the local devices and over the processes of a cluster job.

One layer over ``jax.sharding`` for every batched entry point of jaxtoss (shooting datasets,
release batches, workspace labelling, simulated episodes):

* ``batch_mesh(devices)``: a one-axis ``Mesh`` (axis ``"batch"``) over the given devices (all
  local devices when None).
* ``shard_apply(fn, batched, replicated, devices=None)``: ``fn(*replicated, *batched)``, where
  ``fn`` maps arrays with a leading batch axis to a pytree with the same leading axis (a
  ``jax.vmap`` or ``lax.map`` of a single-instance kernel). The batch is padded to a multiple
  of the device count (the last row repeated), split over the mesh with
  ``NamedSharding(mesh, P("batch"))`` and run through ``jax.shard_map``: each device runs
  ``fn`` on its own shard, with no communication, so a ``while_loop`` inside a vmapped
  kernel stops on each device when *its* members are done (under plain SPMD partitioning
  the loop's predicate would be reduced over all devices at every iteration). For a kernel
  whose members do not interact (all of jaxtoss's), the rows equal the single-device ones
  exactly: the same per-member arithmetic, only on another device.
* Several processes (a multi-node job, or several processes of one host):
  ``initialize_distributed()`` starts ``jax.distributed`` (under SLURM it reads the job's
  environment; elsewhere it takes ``coordinator_address``, ``num_processes`` and
  ``process_id``), and ``process_slice(n)`` is the part of an ``n``-row batch this process
  owns. Each process runs its slice on its local devices with ``shard_apply`` and writes its
  shard of the results; a collect step merges the shards (``merge_shards``). The processes do
  not exchange arrays: batch work needs no collective.

With one device ``shard_apply`` calls ``fn`` directly, so nothing changes for the common case.

* On a CPU, JAX makes one device by default, and an episode batch under ``lax.map`` runs its
  episodes one after the other on one core. ``use_cpu_cores()`` (before any JAX operation)
  gives JAX one CPU device per core, so every ``shard_apply`` (``jaxtoss.sim.simulate`` among
  them) runs one shard per core: kinematic episodes 3x faster on the 2-core dev machine
  (docs/benchmarks.md). The apps call it (``cpu_devices`` in their configs).
"""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

__all__ = ["AXIS", "batch_mesh", "device_list", "initialize_distributed", "merge_shards",
           "process_slice", "shard_apply", "use_cpu_cores"]

AXIS = "batch"
"""The name of the mesh axis that batches are split over."""


def use_cpu_cores(count: int | str | None = None) -> int:
    """Give JAX ``count`` CPU devices (one per core this process may use when None or
    ``"auto"``); the number of CPU devices in use.

    Call it before any JAX operation: JAX fixes its devices when its backends start. Called
    later it changes nothing and says so (a ``RuntimeWarning``).

    Raises:
      ValueError: a count below 1, or not an int, None or "auto".
    """
    import warnings  # noqa: PLC0415 (only here)

    if count is None or count == "auto":
        count = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") \
            else (os.cpu_count() or 1)
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
        raise ValueError(f"cpu_devices: expected an int >= 1, None or 'auto', got {count!r}")
    try:
        jax.config.update("jax_num_cpu_devices", int(count))
    except RuntimeError:
        warnings.warn(f"use_cpu_cores({count}): JAX's backends have started already; it keeps "
                      f"{len(jax.devices('cpu'))} CPU device(s)", RuntimeWarning, stacklevel=2)
    return len(jax.devices("cpu"))


def device_list(devices=None) -> list:
    """The devices to use: ``jax.local_devices()`` when None, else the given ones.

    Args:
      devices: None, an int (the first ``devices`` local devices) or a sequence of devices.

    Raises:
      ValueError: no device, more devices than there are, or a device of another process.
    """
    local = jax.local_devices()
    if devices is None:
        return list(local)
    if isinstance(devices, (int, np.integer)) and not isinstance(devices, bool):
        if not 1 <= int(devices) <= len(local):
            raise ValueError(f"devices: expected 1 to {len(local)} local devices, got {devices}")
        return list(local[:int(devices)])
    out = list(devices)
    if not out:
        raise ValueError("devices: expected at least one device")
    ids = {d.id for d in local}
    foreign = [d for d in out if d.id not in ids]
    if foreign:
        raise ValueError(f"devices: {foreign} are not local to this process "
                         f"(process {jax.process_index()}); use process_slice across processes")
    return out


def batch_mesh(devices=None) -> Mesh:
    """A one-axis mesh (``AXIS``) over ``device_list(devices)``."""
    return Mesh(np.asarray(device_list(devices)), (AXIS,))


@functools.lru_cache(maxsize=64)
def _sharded(fn: Callable, mesh: Mesh, n_replicated: int, n_batched: int):
    specs = (P(),) * n_replicated + (P(AXIS),) * n_batched
    return jax.jit(jax.shard_map(fn, mesh=mesh, in_specs=specs, out_specs=P(AXIS),
                                 check_vma=False))


def shard_apply(fn: Callable, batched: Sequence, replicated: Sequence = (), *, devices=None):
    """``fn(*replicated, *batched)`` with the batch split over ``devices``.

    Args:
      fn: maps ``(*replicated, *batched)`` to a pytree of arrays with the batch leading; each
        member's rows must depend only on that member's rows (true of a vmapped or mapped
        single-instance kernel). A hashable callable: the compiled program is cached per
        ``(fn, mesh)``, so pass the same function object each time (not a fresh lambda).
      batched: arrays (or pytrees of arrays) with a common leading batch size n >= 1.
      replicated: pytrees every device gets whole (models, settings as arrays).
      devices: see ``device_list`` (all local devices when None).

    Returns:
      ``fn``'s output for the n rows, on the first device's memory space as numpy-compatible
      ``jax.Array`` s (gathered).

    Raises:
      ValueError: no batched argument, or batched arguments of different leading sizes.
    """
    batched, replicated = tuple(batched), tuple(replicated)
    if not batched:
        raise ValueError("batched: expected at least one batched argument")
    sizes = {leaf.shape[0] for leaf in jax.tree.leaves(batched)}
    if len(sizes) != 1:
        raise ValueError(f"batched: expected one leading size, got {sorted(sizes)}")
    (n,) = sizes
    devs = device_list(devices)
    if len(devs) == 1:
        with jax.default_device(devs[0]):
            return fn(*replicated, *batched)
    mesh = batch_mesh(devs)
    size = math.ceil(n / len(devs)) * len(devs)

    def pad(a):
        a = jnp.asarray(a)
        if size == n:
            return a
        return jnp.concatenate([a, jnp.broadcast_to(a[-1:], (size - n,) + a.shape[1:])])

    rows = NamedSharding(mesh, P(AXIS))
    whole = NamedSharding(mesh, P())
    batched = jax.tree.map(lambda a: jax.device_put(pad(a), rows), batched)
    replicated = jax.tree.map(lambda a: jax.device_put(jnp.asarray(a), whole), replicated)
    out = _sharded(fn, mesh, len(replicated), len(batched))(*replicated, *batched)
    return jax.tree.map(lambda a: a[:n], out)


def process_slice(n: int, process_index: int | None = None,
                  process_count: int | None = None) -> slice:
    """The rows ``[start, stop)`` of an n-row batch that one process owns (contiguous, sizes
    differ by at most one; the first ``n % count`` processes take one more).

    Args:
      n: rows in the whole batch (>= 0).
      process_index, process_count: default ``jax.process_index()``, ``jax.process_count()``.
    """
    i = jax.process_index() if process_index is None else int(process_index)
    k = jax.process_count() if process_count is None else int(process_count)
    if not (k >= 1 and 0 <= i < k and n >= 0):
        raise ValueError(f"process_slice: expected 0 <= index < count and n >= 0, got "
                         f"index {i}, count {k}, n {n}")
    base, extra = divmod(int(n), k)
    start = i * base + min(i, extra)
    return slice(start, start + base + (1 if i < extra else 0))


def merge_shards(shards: Sequence):
    """Concatenate the per-process shards (pytrees of arrays, in process order) along their
    leading axis: the inverse of taking ``process_slice`` of every process."""
    shards = list(shards)
    if not shards:
        raise ValueError("shards: expected at least one")
    return jax.tree.map(lambda *a: np.concatenate([np.asarray(x) for x in a]), *shards)


def initialize_distributed(coordinator_address: str | None = None,
                           num_processes: int | None = None, process_id: int | None = None,
                           **kwargs) -> bool:
    """Start ``jax.distributed`` when this process is one of several; True if it did.

    Under SLURM (``SLURM_NTASKS`` > 1) JAX reads the coordinator, the count and the rank from
    the job's environment; elsewhere pass them, or set ``JAXTOSS_COORDINATOR``,
    ``JAXTOSS_NUM_PROCESSES`` and ``JAXTOSS_PROCESS_ID``. A single process (none of these,
    or a count of 1) starts nothing and returns False. Call it before any other JAX call.
    """
    env = os.environ
    coordinator_address = coordinator_address or env.get("JAXTOSS_COORDINATOR")
    if num_processes is None and "JAXTOSS_NUM_PROCESSES" in env:
        num_processes = int(env["JAXTOSS_NUM_PROCESSES"])
    if process_id is None and "JAXTOSS_PROCESS_ID" in env:
        process_id = int(env["JAXTOSS_PROCESS_ID"])
    if coordinator_address is not None:
        if num_processes is None or process_id is None:
            raise ValueError("initialize_distributed: a coordinator needs num_processes and "
                             "process_id")
        if int(num_processes) <= 1:
            return False
        jax.distributed.initialize(coordinator_address, int(num_processes), int(process_id),
                                   **kwargs)
        return True
    if int(env.get("SLURM_NTASKS", "1")) > 1:
        jax.distributed.initialize(**kwargs)
        return True
    return False
