"""Decisive labels of the tossable workspace (Sec. 5, Eq. 23; issue 15).

A label of ``jaxtoss.planning.workspace.label`` should say tossable or not, with a reason.
The release-state solver alone (Algorithm 1) leaves points undecided: ``NOT_CONVERGED`` (the
budget ran out while still improving) and ``QP_FAILED`` (a QP broke down) say nothing about
the target. ``decisive_labeller`` labels in four stages:

1. **certificate** (``jaxtoss.planning.reach_bound.certify``): a target that no feasible
   release can reach (the joint-velocity limits bound the box speed, drag only shortens the
   flight) is ``NO_FEASIBLE_VELOCITY`` with certainty, without solving (``iterations`` 0);
2. **solver**: ``solve_release_batch`` with the given settings on the rest;
3. **witness restarts**, for the undecided points only: the solver again, each point from
   its own start, with the longer budget ``restart_iterations``. The starts come from a pool
   of ``witness_pool`` configurations that hold the box level (drawn as the reach bound draws
   its configurations, ``reach_support.sample_configurations``); attempt ``k`` of a point
   starts from the pool member with the ``k``-th lowest drag-free minimum launch speed to it,
   ``v^2 = g (dz + sqrt(dz^2 + r^2))`` from the held box (the configurations the certificate
   has to allow: the box held high or far forward, where the default start's local solver
   never goes);
4. **restarts** at fixed positions, for what is still undecided: the box held at
   ``LabelConfig.restart_positions``, level, through the grasp IK ``grasp_configuration``,
   with the same longer budget. With a batched method (``vmap``, ``queue``) all of them run
   in one solve and are kept in order, so that the slowest member's budget is paid once.

A point keeps the first decided result (``iterations`` adds up over the attempts). What
stays undecided is counted by the caller (the statuses are kept).

The settings are ``LabelConfig``, nested in ``WorkspaceConfig.labels`` (the Hydra group
``workspace``: ``workspace.labels.restarts=...``).

References:
  M. Bombile, A. Billard, Sec. 5 (Eq. 23 for the labels), Algorithm 1.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import NamedTuple

import jax
import numpy as np

from jaxtoss.planning import reach_bound, reach_support
from jaxtoss.planning.release_config import ReleaseConfig, ReleaseStatus
from jaxtoss.robot.closure import PAPER_BOX_SIZE

__all__ = ["UNDECIDED", "DecisiveLabels", "LabelConfig", "decisive_labeller", "undecided",
           "witness_order", "witness_pool"]

UNDECIDED = (int(ReleaseStatus.NOT_CONVERGED), int(ReleaseStatus.QP_FAILED))
"""Statuses that say nothing about the target: the solver did not finish."""

RESTART_POSITIONS = (0.55, 0.0, 0.45, 0.4, 0.15, 0.25, 0.4, -0.15, 0.25, 0.5, 0.0, 0.6)
"""Box centres (m) of the restart configurations, flat ``x, y, z, x, y, z, ...`` (a Hydra
list of floats): about the default start (0.45, 0, 0.35), forward-up, to either side low, and
high (the release region of the conveyor tosses)."""


@dataclasses.dataclass(frozen=True)
class LabelConfig:
    """How labels are made decisive (hashable settings).

    Attributes:
      certificate: use the reach bound first (``reach_bound.certify``).
      restarts: at most this many extra solves of an undecided point (0: none).
      restart_iterations: ``max_iterations`` of the restarts.
      restart_positions: box centres (m) of the restart starts, flat ``(x, y, z, ...)``,
        tried in order (cycled).
      witness_restarts: at most this many solves of an undecided point from its own pool
        starts (0: none), before the fixed-position restarts.
      witness_pool: configurations drawn for the pool (about 40 % hold the box).
      witness_seed: PRNG seed of the pool.
      reach: how the reach table is built (``reach_bound.ReachBoundConfig``; the shipped one
        is ``assets/reach_bound.npz``).
    """

    certificate: bool = True
    restarts: int = 4
    restart_iterations: int = 150
    restart_positions: tuple[float, ...] = RESTART_POSITIONS
    witness_restarts: int = 4
    witness_pool: int = 4000
    witness_seed: int = 0
    reach: reach_bound.ReachBoundConfig = reach_bound.ReachBoundConfig()

    def __post_init__(self):
        if not int(self.restarts) >= 0:
            raise ValueError(f"restarts: need an int >= 0, got {self.restarts!r}")
        if not int(self.witness_restarts) >= 0:
            raise ValueError(f"witness_restarts: need an int >= 0, got "
                             f"{self.witness_restarts!r}")
        if self.witness_restarts and not int(self.witness_pool) >= 1:
            raise ValueError(f"witness_pool: need >= 1, got {self.witness_pool!r}")
        if not int(self.restart_iterations) >= 1:
            raise ValueError(f"restart_iterations: need >= 1, got {self.restart_iterations!r}")
        pos = tuple(float(v) for v in self.restart_positions)
        if len(pos) % 3 or (self.restarts and not pos):
            raise ValueError(f"restart_positions: need x, y, z triples, got "
                             f"{self.restart_positions!r}")
        object.__setattr__(self, "restart_positions", pos)

    @property
    def starts(self) -> tuple[tuple[float, float, float], ...]:
        """The restart box centres as (x, y, z) triples."""
        p = self.restart_positions
        return tuple(tuple(p[i:i + 3]) for i in range(0, len(p), 3))


class DecisiveLabels(NamedTuple):
    """Labels of one batch (the attributes ``workspace.label`` stores, and two more).

    Attributes:
      feasible, status, landing_error, iterations: (n,) as in ``ReleaseState``;
        ``iterations`` 0 with ``NO_FEASIBLE_VELOCITY`` marks a certified point.
      certified: (n,) bool, decided by the reach bound.
      attempts: (n,) int32 solves spent (0 for certified points).
    """

    feasible: np.ndarray
    status: np.ndarray
    landing_error: np.ndarray
    iterations: np.ndarray
    certified: np.ndarray
    attempts: np.ndarray


def undecided(status) -> np.ndarray:
    """(n,) bool: the statuses that leave a label undecided (``UNDECIDED``)."""
    return np.isin(np.asarray(status), UNDECIDED)


def witness_pool(robot, labels: LabelConfig, box_width: float):
    """The pool of the witness restarts: ``(q (m, 14), box centre (m, 3))``, level grasps."""
    cfg = dataclasses.replace(labels.reach, n_configurations=int(labels.witness_pool),
                              orientation_tol=0.0, box_width=float(box_width))
    return reach_support.sample_configurations(
        robot, jax.random.key(int(labels.witness_seed)), int(labels.witness_pool), cfg)


def witness_order(targets, positions, k: int) -> np.ndarray:
    """(n, k) indices into the pool: per target, the ``k`` box positions with the lowest
    drag-free minimum launch speed ``g (dz + sqrt(dz^2 + r^2))`` to it, lowest first."""
    t = np.asarray(targets, np.float64)[:, None, :]
    p = np.asarray(positions, np.float64)[None, :, :]
    dz = t[..., 2] - p[..., 2]
    v2 = dz + np.sqrt(dz ** 2 + np.sum((t[..., :2] - p[..., :2]) ** 2, -1))
    k = min(int(k), v2.shape[1])
    part = np.argpartition(v2, k - 1, axis=1)[:, :k]
    return np.take_along_axis(part, np.argsort(np.take_along_axis(v2, part, 1), 1), 1)


def decisive_labeller(config: ReleaseConfig = ReleaseConfig(),
                      labels: LabelConfig = LabelConfig(), *, backend: str = "jax",
                      box_size=PAPER_BOX_SIZE, robot=None, bound=None, solve=None,
                      progress: Callable[[str], None] | None = None, **kwargs):
    """A labeller for ``workspace.label``: certificate, solver, restarts (see the module).

    Args:
      config: the solver's ``ReleaseConfig`` (restarts only raise ``max_iterations``).
      labels: ``LabelConfig``.
      backend, box_size, robot, kwargs: passed to ``solve_release_batch``.
      bound: a ``reach_bound.ReachBound``; None: the shipped table for the config's spin
        bound (none when the config is more permissive than every shipped table).
      solve: a stand-in for ``solve_release_batch`` (tests); None: the solver.
      progress: called with one line per stage of a call (points solved, decided, seconds,
        iterations of the decided ones); None: silent.

    Returns:
      ``f(points (n, 3), eta) -> DecisiveLabels``.
    """
    from jaxtoss.planning import release

    solve = release.solve_release_batch if solve is None else solve
    if labels.certificate and bound is None:
        bound = reach_bound.ReachBound.default(config.max_release_spin)
    use_bound = labels.certificate and bound is not None and (
        bound.max_release_spin >= config.max_release_spin - 1e-12)
    longer = dataclasses.replace(config, max_iterations=max(int(labels.restart_iterations),
                                                            config.max_iterations))
    starts, pool = [], []
    method = kwargs.get("method") or release.default_method(kwargs.get("devices"))
    pad = method == "vmap"
    fill = method == "queue"  # pad to the batch's size with NaN rows (done at once)

    def start(k):
        while len(starts) <= k:
            pos = labels.starts[len(starts) % len(labels.starts)]
            q, res = release.grasp_configuration(
                robot if robot is not None else release._default_robot(), np.asarray(pos),
                box_size=box_size)
            starts.append(np.asarray(q) if float(res) < 1e-4 else None)
        return starts[k]

    def witnesses():
        if not pool:
            pool.append(witness_pool(robot if robot is not None else release._default_robot(),
                                     labels, np.asarray(box_size, np.float64)[1]))
        return pool[0]

    def labeller(points, eta):
        x = np.asarray(points)
        n = len(x)
        cert = (reach_bound.certify(bound, x, landing_tol=config.landing_tol) if use_bound
                else np.zeros(n, bool))
        feasible = np.zeros(n, bool)
        status = np.full(n, int(ReleaseStatus.NO_FEASIBLE_VELOCITY), np.int32)
        err = np.full(n, np.inf)
        its = np.zeros(n, np.int32)
        attempts = np.zeros(n, np.int32)

        def solve_rows(idx, q0, cfg):
            """Solves of the points ``idx`` from ``q0`` ((14,) or (len(idx), 14))."""
            k = len(idx)
            m = k
            if pad:  # a vmapped solve compiles per batch size: pad to a power of two
                m = min(max(n, k), 1 << max(k - 1, 0).bit_length())
            elif fill:  # one compilation per settings: the queue skips invalid rows at once
                m = max(n, k)
            pts = np.concatenate([x[idx], np.full((m - k, 3), np.nan if fill else 0.0)])
            if pad:
                pts[k:] = x[idx[0]]
            if q0 is not None and np.ndim(q0) == 2:
                q0 = np.concatenate([q0, np.repeat(q0[:1], m - k, 0)])
            res = solve(pts, eta, config=cfg, backend=backend, box_size=box_size,
                        robot=robot, q0=q0, **kwargs)
            return m, tuple(np.asarray(getattr(res, f))[:k] for f in
                            ("feasible", "status", "landing_error", "iterations"))

        def commit(idx, rows, stage, t0, m):
            f, st, e, it = rows
            feasible[idx], status[idx], err[idx] = f, st, e
            its[idx] += it.astype(np.int32)
            attempts[idx] += 1
            if progress is not None:
                done = ~undecided(st)
                q = (np.percentile(it[done], [50, 90, 100]).astype(int).tolist()
                     if done.any() else "-")
                progress(f"{stage}: {len(idx)} points (batch {m}), decided {int(done.sum())}, "
                         f"{time.perf_counter() - t0:.2f} s, iterations of the decided "
                         f"p50/p90/max {q}")

        def run(idx, q0, cfg, stage):
            t0 = time.perf_counter()
            m, rows = solve_rows(idx, q0, cfg)
            commit(idx, rows, stage, t0, m)

        todo = np.nonzero(~cert)[0]
        if todo.size:
            run(todo, None, config, "solver")
        todo = np.nonzero(~cert & undecided(status))[0]
        if todo.size and labels.witness_restarts:
            q_pool, p_pool = witnesses()
            order = witness_order(x[todo], p_pool, labels.witness_restarts) if len(p_pool) \
                else np.zeros((len(todo), 0), int)
            for k in range(order.shape[1]):
                left = undecided(status[todo])
                if not left.any():
                    break
                run(todo[left], q_pool[order[left, k]], longer, f"witness {k + 1}")
        todo = np.nonzero(~cert & undecided(status))[0]
        fixed = [(k, q) for k in range(int(labels.restarts)) if todo.size
                 and (q := start(k)) is not None]
        if (pad or fill) and len(fixed) > 1:
            # Batched methods: every fixed restart of every undecided point in one solve (a
            # batched solve costs its slowest member's iterations, paid once instead of per
            # restart), then kept in restart order as the sequential restarts would keep them:
            # the same labels, iterations and attempts (tests/test_reach_bound.py).
            t0 = time.perf_counter()
            idx = np.tile(todo, len(fixed))
            q0 = np.repeat(np.stack([q for _, q in fixed]), len(todo), axis=0)
            m, rows = solve_rows(idx, q0, longer)
            for j, (k, _) in enumerate(fixed):
                sl = slice(j * len(todo), (j + 1) * len(todo))
                left = undecided(status[todo])
                if left.any():
                    commit(todo[left], tuple(r[sl][left] for r in rows),
                           f"restart {k + 1} (of one batch of {len(idx)})", t0, m)
        else:
            for k, q0 in fixed:
                todo = np.nonzero(~cert & undecided(status))[0]
                if not todo.size:
                    break
                run(todo, q0, longer, f"restart {k + 1}")
        return DecisiveLabels(feasible, status, err, its, cert, attempts)

    return labeller
