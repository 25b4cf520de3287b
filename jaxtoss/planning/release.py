"""Feasible release states of the dual-arm robot (Algorithm 1): the eager fronts.

``solve_release`` solves one landing point, ``solve_release_batch`` many: vmapped
(``method="vmap"``, every member runs as long as the slowest), one after another
(``"loop"``), or through a queue of slots refilled as members finish (``"queue"``,
``jaxtoss.planning.release_queue``). The SQP itself (Sec. 4.2-4.4, Eq. 14-29, and where it
goes beyond the paper) is ``jaxtoss.planning.release_sqp``; the settings and statuses are
``release_config``, the checks ``release_checks``; the public names are re-exported here.

References:
  M. Bombile, A. Billard, Sec. 4.2-4.4, Eq. 14-29, Algorithm 1.
"""

from __future__ import annotations

import collections
import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxtoss._checks import check_array, is_traced
from jaxtoss.learning import throwing_map
from jaxtoss.planning import release_queue
from jaxtoss.planning.release_checks import (
    ReleaseCheck,
    _box_size,
    _check_kernel,  # noqa: F401 (re-exported: release._check_kernel)
    _default_robot,
    check_release,
)
from jaxtoss.planning.release_config import ReleaseConfig, ReleaseStatus
from jaxtoss.planning.release_sqp import ReleaseState, guarded_kernel
from jaxtoss.robot import DualArm
from jaxtoss.robot.closure import PAPER_BOX_SIZE, default_start, grasp_configuration
from jaxtoss.status import status_message

__all__ = [
    "ReleaseCheck",
    "ReleaseConfig",
    "ReleaseState",
    "ReleaseStatus",
    "check_release",
    "status_message",
    "grasp_configuration",
    "default_start",
    "default_method",
    "solve_release",
    "solve_release_batch",
]


@functools.partial(jax.jit, static_argnames=("cfg", "backend"))
def _solve_one(robot, tmap, target, eta, q0, r_des, box_width, cfg, backend):
    return guarded_kernel(robot, tmap, target, eta, q0, r_des, box_width, cfg, backend)


@functools.partial(jax.jit, static_argnames=("cfg", "backend"))
def _solve_many(robot, tmap, target, eta, q0, r_des, box_width, cfg, backend):
    """vmapped solves; ``q0`` (14,) shared or (n, 14) one start per point."""
    fn = functools.partial(guarded_kernel, robot, tmap, cfg=cfg, backend=backend)
    return jax.vmap(lambda t, e, q: fn(t, e, q, r_des, box_width),
                    in_axes=(0, 0, 0 if q0.ndim == 2 else None))(target, eta, q0)


@functools.lru_cache(maxsize=32)
def _sharded_many(cfg, backend):
    """``_solve_many`` with the batch last, one function object per settings (so that
    ``parallel.shard_apply`` compiles once per settings and device set); ``q0`` is (n, 14),
    split with the batch."""
    def fn(robot, tmap, r_des, box_width, target, eta, q0):
        return _solve_many(robot, tmap, target, eta, q0, r_des, box_width, cfg, backend)

    return fn


def _solve_loop(robot, tmap, target, eta, q0, r_des, box_width, cfg, backend):
    """One jitted single solve per point (one compilation for every batch size)."""
    target, eta = np.asarray(target), np.asarray(eta)
    outs = []
    for i in range(target.shape[0]):
        qi = q0[i] if q0.ndim == 2 else q0
        outs.append(_solve_one(robot, tmap, target[i], eta[i], qi, r_des, box_width, cfg,
                               backend))
    return jax.tree.map(lambda *a: jnp.stack(a), *outs)


_PREPARED: collections.OrderedDict = collections.OrderedDict()


def _prepared(robot, tmap, q0, box_size, dtype):
    """``(robot, tmap cast to dtype, q0 as a device array, identity, box width)``, cached per
    object identity.

    A single solve costs a few milliseconds; casting the map's arrays and copying the defaults
    to the device on every call would add about as much again. The cache keeps the objects
    themselves (so ids cannot be reused while an entry lives) and holds 8 entries.
    """
    size = _box_size(box_size)
    key = (id(robot), id(tmap), None if q0 is None else id(q0), size, jnp.dtype(dtype).name)
    hit = _PREPARED.get(key)
    if hit is not None and hit[0] is robot and hit[1] is tmap and hit[2] is q0:
        _PREPARED.move_to_end(key)
        return hit[3]
    q0_arr = default_start(robot, size) if q0 is None else q0
    check_array("q0", q0_arr, last_dims=(14,))
    out = (jax.tree.map(jnp.asarray, robot), tmap.astype(dtype), jnp.asarray(q0_arr, dtype),
           jnp.eye(3, dtype=dtype), jnp.asarray(size[1], dtype))
    if (q0 is None or isinstance(q0, jax.Array)) and not is_traced(q0):  # immutable: safe
        # to cache by identity (a tracer is not: it dies with its trace)
        _PREPARED[key] = (robot, tmap, q0, out)
        while len(_PREPARED) > 8:
            _PREPARED.popitem(last=False)
    return out


def _inputs(robot, tmap, q0, release_orientation, box_size, dtype):
    robot = _default_robot() if robot is None else robot
    tmap = throwing_map.ThrowingMap.default() if tmap is None else tmap
    robot, tmap, q0, r_des, width = _prepared(robot, tmap, q0, box_size, dtype)
    if release_orientation is not None:
        check_array("release_orientation", release_orientation, last_dims=(3, 3))
        r_des = jnp.asarray(release_orientation, dtype)
    return robot, tmap, q0, r_des, width


def default_method(devices=None) -> str:
    """``solve_release_batch``'s method when none is given: ``"vmap"`` when the batch is split
    over ``devices``, else ``"loop"`` on a CPU and ``"queue"`` on other devices."""
    if devices is not None:
        return "vmap"
    return "loop" if jax.default_backend() == "cpu" else "queue"


def solve_release(landing_position, eta, *, robot: DualArm | None = None, q0=None,
                  release_orientation=None, box_size=PAPER_BOX_SIZE, backend: str = "jax",
                  config: ReleaseConfig = ReleaseConfig(), throwing_map_=None) -> ReleaseState:
    """Feasible release state for one landing point (Algorithm 1), jitted.

    Args:
      landing_position: (3,) desired landing point ``x_l`` of the box's centre (world, m).
      eta: () drag parameter of the object (1/m), within the throwing map's ``eta_range``.
      robot: the dual arm; ``DualArm.default()`` when None.
      q0: (14,) start configuration holding the box; ``default_start(robot, box_size)`` when
        None. A start whose grasp error exceeds ``config.start_tol`` gives ``BAD_START``.
      release_orientation: (3, 3) desired box orientation ``R_O^d``; identity (level) when None.
      box_size: (3,) box edges (m); the pads hold the y faces (width ``box_size[1]``).
      backend: QP backend, ``"jax"`` (the default everywhere) or ``"clarabel"`` (a host
        callback per QP: the reference, several times slower).
      config: ``ReleaseConfig`` (static: one compilation per config and backend).
      throwing_map_: a ``ThrowingMap``; the shipped one when None.

    Returns:
      ``ReleaseState``. Unreachable points, eta out of range, a start that does not hold the
      box and non-finite input give ``feasible`` False and a ``status`` (``ReleaseStatus``)
      saying why; no exception is raised from inside jit.

    Raises:
      ValueError: (eagerly) wrong shapes or an unknown backend.
    """
    if backend not in ("jax", "clarabel"):
        raise ValueError(f"backend: expected 'jax' or 'clarabel', got {backend!r}")
    check_array("landing_position", landing_position, last_dims=(3,), finite=False)
    dtype = jnp.result_type(jnp.asarray(landing_position), jnp.float32)
    robot, tmap, q0, r_des, width = _inputs(robot, throwing_map_, q0, release_orientation,
                                            box_size, dtype)
    if q0.shape != (14,):
        raise ValueError(f"q0: expected (14,), got {tuple(q0.shape)}")
    return _solve_one(robot, tmap, jnp.asarray(landing_position, dtype), jnp.asarray(eta, dtype),
                      q0, r_des, width, config, backend)


def solve_release_batch(landing_positions, eta, *, robot: DualArm | None = None, q0=None,
                        release_orientation=None, box_size=PAPER_BOX_SIZE, backend: str = "jax",
                        config: ReleaseConfig = ReleaseConfig(), throwing_map_=None,
                        chunk_size: int | None = None, method: str | None = None,
                        devices=None, slots: int | None = None,
                        segment: int | None = None) -> ReleaseState:
    """``solve_release`` over many landing points and eta (for the tossable workspace).

    Args:
      landing_positions: (N, 3) landing points.
      eta: (N,) or () drag parameters.
      q0: (14,) one start for every point, or (N, 14) one start per point (the restarts of
        ``workspace_labels``); None: ``default_start``.
      chunk_size: solve in chunks of this many points (memory); None: all at once.
      method: ``"vmap"`` (one vectorised solve: every member runs as many SQP iterations as
        the slowest, and both sides of every branch are computed; the fast choice on a GPU;
        one compilation per chunk shape) or ``"loop"`` (the jitted single solve point after
        point: each stops as soon as it is done and skips untaken branches; the fast choice
        on a CPU, and compiled once for every batch size) or ``"queue"`` (``slots`` solves
        in flight, each slot refilled with the next point when its solve stops, checked
        every ``segment`` iterations: ``jaxtoss.planning.release_queue``; the work follows
        the mean iteration count, not the maximum: 3.5x ``"vmap"`` on an H200 at 1e5; one
        compilation per chunk shape). None: ``default_method(devices)``.
      slots, segment: of ``"queue"``; None: ``release_queue.SLOTS`` and ``SEGMENT``.
      devices: with ``"vmap"`` (else a ``ValueError``), split each chunk over these devices
        (``jaxtoss.parallel.device_list``: an int is the first that many local devices); the
        states equal the one-device ones (``tests/test_parallel.py``).
      Others: as in ``solve_release``; the jax backend is the one that batches on a GPU.

    Returns:
      ``ReleaseState`` with leaves of leading dimension N.

    Raises:
      ValueError: (eagerly) wrong shapes, an unknown backend or method.
    """
    if backend not in ("jax", "clarabel"):
        raise ValueError(f"backend: expected 'jax' or 'clarabel', got {backend!r}")
    method = default_method(devices) if method is None else method
    if method not in ("vmap", "loop", "queue"):
        raise ValueError(f"method: expected 'vmap', 'loop' or 'queue', got {method!r}")
    if devices is not None and method != "vmap":
        raise ValueError(f"devices: a batch is split over devices only with method='vmap', "
                         f"got method={method!r}")
    slots = release_queue.SLOTS if slots is None else slots
    segment = release_queue.SEGMENT if segment is None else segment
    for name, v in (("slots", slots), ("segment", segment)):
        if not (isinstance(v, int | np.integer) and v >= 1):
            raise ValueError(f"{name}: expected an int >= 1, got {v!r}")
    check_array("landing_positions", landing_positions, last_dims=(3,), finite=False)
    x = jnp.asarray(landing_positions)
    dtype = jnp.result_type(x, jnp.float32)
    x = x.astype(dtype).reshape(-1, 3)
    e = jnp.broadcast_to(jnp.asarray(eta, dtype), x.shape[:1])
    robot, tmap, q0, r_des, width = _inputs(robot, throwing_map_, q0, release_orientation,
                                            box_size, dtype)
    n = x.shape[0]
    if q0.ndim not in (1, 2) or (q0.ndim == 2 and q0.shape[0] != n):
        raise ValueError(f"q0: expected (14,) or ({n}, 14), got {tuple(q0.shape)}")
    if n == 0:  # nothing to solve: empty leaves of the right shapes
        one = functools.partial(_solve_one, cfg=config, backend=backend)
        shapes = jax.eval_shape(one, robot, tmap, jnp.zeros(3, dtype), jnp.zeros((), dtype),
                                jnp.zeros(14, dtype), r_des, width)
        return jax.tree.map(lambda a: jnp.zeros((0,) + a.shape, a.dtype), shapes)
    chunk = n if chunk_size is None else int(chunk_size)
    if chunk < 1:
        raise ValueError(f"chunk_size: expected an int >= 1, got {chunk_size!r}")
    if method == "queue":
        parts = [release_queue.solve_queue(
            robot, tmap, x[s:s + chunk], e[s:s + chunk],
            q0[s:s + chunk] if q0.ndim == 2 else q0, r_des, width, config, backend,
            int(slots), int(segment)) for s in range(0, n, chunk)]
    elif method == "vmap" and devices is not None:
        from jaxtoss import parallel  # noqa: PLC0415 (only sharded batches need it)

        fn = _sharded_many(config, backend)
        q_all = jnp.broadcast_to(q0, (n, 14))
        parts = [parallel.shard_apply(fn, (x[s:s + chunk], e[s:s + chunk], q_all[s:s + chunk]),
                                      (robot, tmap, r_des, width), devices=devices)
                 for s in range(0, n, chunk)]
    else:
        solve = _solve_many if method == "vmap" else _solve_loop
        parts = [solve(robot, tmap, x[s:s + chunk], e[s:s + chunk],
                       q0[s:s + chunk] if q0.ndim == 2 else q0, r_des, width, config,
                       backend) for s in range(0, n, chunk)]
    return jax.tree.map(lambda *a: jnp.concatenate(a), *parts)
