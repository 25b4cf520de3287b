"""Steps 1-2 of the reach bound: the box speed a grasp allows, and the table over positions.

``jaxtoss.planning.reach_bound`` has the derivation of the whole certificate and its step 3
(from speed to reach, ``certify``). This module builds its table ``ReachBound``:

1. ``velocity_support``: an upper bound, by weak duality of an LP with a second-order cone
   row, on the box speed ``d'J_p dq`` in a direction at one configuration, under the check's
   joint-velocity, velocity-level grasp and spin limits (IRLS multipliers; every multiplier
   gives a valid bound);
2. ``sample_configurations`` (uniform in the joint box, projected onto the grasp manifold with
   the box level or slightly tilted), ``build`` (per cell of box positions, the largest
   support over the cell and its 26 neighbours, times ``1 + margin``) and ``coverage`` (the
   check of that sampled maximum on fresh configurations).

References:
  M. Bombile, A. Billard, Sec. 4.1-4.2, Eq. 3-5 (J_o, J_c), Eq. 15-18.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxtoss._precision import highest_precision
from jaxtoss.planning.reach_bound import ReachBound, ReachBoundConfig, _cell_index, directions
from jaxtoss.robot import DualArm, dual_grasp_kinematics
from jaxtoss.robot.closure import grasp_measures, project_to_grasp

__all__ = ["build", "coverage", "sample_configurations", "velocity_support"]

_IRLS_FLOOR = 1e-6  # residual floor of the IRLS weights


# --------------------------------------------------------------------------------------------
# Step 1: the LP bound at one configuration (weak duality, IRLS multipliers)


def _limits(robot: DualArm, dtype):
    """(14,) the check's joint-velocity limit with its slack (release_checks._limits_hold)."""
    dq_max = jnp.asarray(np.concatenate([np.asarray(a.dq_max) for a in robot.arms]), dtype)
    return dq_max * (1 + 1e-5) + 1e-6


@highest_precision
def velocity_support(robot: DualArm, q, dirs, *, max_release_spin: float, grasp_tol: float,
                     iterations: int = 30):
    """Upper bounds of ``d'v`` over the feasible release velocities ``v`` at ``q``.

    Single instance; batch with ``jax.vmap``. Every returned value is a weak-duality bound
    (see the module docstring), valid whatever the number of IRLS iterations.

    Args:
      robot: the dual arm.
      q: (14,) a configuration holding the box.
      dirs: (D, 3) directions (any length; the bound scales with it).
      max_release_spin: () bound on the box's angular speed (rad/s), 2-norm as in the check.
      grasp_tol: () bound on ``|J_c dq|_inf`` (m/s).
      iterations: static IRLS steps.

    Returns:
      (D,) the bounds (m/s for unit directions).
    """
    dtype = q.dtype
    gk = dual_grasp_kinematics(robot, q)
    a = _limits(robot, dtype)
    g = jnp.asarray(grasp_tol, dtype)
    s = jnp.asarray(max_release_spin * (1 + 1e-4) + 1e-6, dtype)  # the check's spin slack
    u, _, _ = jnp.linalg.svd(gk.jac_c)
    u6 = u[:, :6]  # J_c has rank 6 on the manifold: multipliers in its range suffice
    b = jnp.concatenate([gk.jac_c.T @ u6, gk.jac_o[3:].T], axis=1)  # (14, 9)
    c = dirs.astype(dtype) @ gk.jac_o[:3]  # (D, 14)
    eye = jnp.eye(9, dtype=dtype)

    def bound(lam):
        r = c - lam @ b.T
        mu = lam[:, :6] @ u6.T
        return (jnp.sum(a * jnp.abs(r), -1) + g * jnp.sum(jnp.abs(mu), -1)
                + s * jnp.linalg.norm(lam[:, 6:], axis=-1))

    def step(carry, eps):
        lam, best = carry
        w = a / jnp.maximum(jnp.abs(c - lam @ b.T), eps)  # (D, 14)
        wn = s / jnp.maximum(jnp.linalg.norm(lam[:, 6:], axis=-1), eps)  # (D,)
        ridge = jnp.concatenate([jnp.full((c.shape[0], 6), _IRLS_FLOOR, dtype),
                                 jnp.repeat(wn[:, None], 3, axis=1)], axis=1)
        m = jnp.einsum("ji,dj,jk->dik", b, w, b) + ridge[:, :, None] * eye
        rhs = jnp.einsum("ji,dj->di", b, w * c)
        lam_new = jnp.linalg.solve(m, rhs[..., None])[..., 0]
        lam_new = jnp.where(jnp.all(jnp.isfinite(lam_new), -1, keepdims=True), lam_new, lam)
        return (lam_new, jnp.minimum(best, bound(lam_new))), None

    def vertex(lam, drop):
        """The L1 optimum is a vertex: 9 residuals vanish. Solve for the 9 smallest of the
        IRLS iterate's weighted residuals, dropping the ``drop`` smallest's ties (a finishing
        step like the simplex method's; any result is again a valid bound)."""
        r = a * jnp.abs(c - lam @ b.T)  # (D, 14)
        order = jnp.argsort(r, axis=-1)[:, drop:drop + 9]  # (D, 9)
        bs = b[order]  # (D, 9, 9)
        cs = jnp.take_along_axis(c, order, axis=-1)
        lam_v = jnp.linalg.solve(bs, cs[..., None])[..., 0]
        ok = jnp.all(jnp.isfinite(lam_v), -1, keepdims=True)
        return jnp.where(ok, lam_v, lam)

    lam0 = jnp.zeros((c.shape[0], 9), dtype)
    # smoothing floor of the weights from 1e-2 down to _IRLS_FLOOR (continuation)
    eps = jnp.maximum(1e-2 * 0.5 ** jnp.arange(iterations, dtype=dtype), _IRLS_FLOOR)
    (lam, best), _ = jax.lax.scan(step, (lam0, bound(lam0)), eps)
    for drop in (0,):
        best = jnp.minimum(best, bound(vertex(lam, drop)))
    return best


# --------------------------------------------------------------------------------------------
# Step 2: configurations that hold the box, and the table over release positions


def _tilt(key, max_angle, dtype):
    """(3, 3) a rotation by a uniform angle in [0, max_angle] about a random horizontal axis."""
    k1, k2 = jax.random.split(key)
    ang = jax.random.uniform(k1, (), dtype, 0.0, max_angle)
    az = jax.random.uniform(k2, (), dtype, 0.0, 2 * jnp.pi)
    axis = jnp.stack([jnp.cos(az), jnp.sin(az), jnp.zeros((), dtype)])
    k = jnp.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return jnp.eye(3, dtype=dtype) + jnp.sin(ang) * k + (1 - jnp.cos(ang)) * (k @ k)


@highest_precision
def _sample_one(robot, key, box_width, orientation_tol, iterations):
    dtype = jnp.float32 if not jax.config.jax_enable_x64 else jnp.float64
    lo = jnp.concatenate([jnp.asarray(a.q_min, dtype) for a in robot.arms])
    hi = jnp.concatenate([jnp.asarray(a.q_max, dtype) for a in robot.arms])
    k1, k2 = jax.random.split(key)
    q = lo + jax.random.uniform(k1, (14,), dtype) * (hi - lo)
    r_des = _tilt(k2, orientation_tol, dtype)
    q = project_to_grasp(robot, q, box_width, r_des, iterations=iterations, q_min=lo, q_max=hi)
    gk = dual_grasp_kinematics(robot, q)
    m = grasp_measures(gk.tools, box_width, jnp.eye(3, dtype=dtype))
    ok = ((jnp.abs(m.pad_distance_error) <= 1e-4) & (m.pad_rotation_error <= 1e-3)
          & (m.orientation_error <= orientation_tol + 1e-3))
    return q, gk.object_position, ok


def sample_configurations(robot: DualArm, key, n: int, config: ReachBoundConfig):
    """Configurations holding the box: uniform in the joint box, projected onto the grasp.

    Returns:
      ``(q (m, 14), position (m, 3))``, the ``m <= n`` that closed the grasp.
    """
    fn = jax.jit(jax.vmap(functools.partial(
        _sample_one, robot, box_width=config.box_width,
        orientation_tol=config.orientation_tol, iterations=config.projection_iterations)))
    q, p, ok = fn(jax.random.split(key, int(n)))
    ok = np.asarray(ok)
    return np.asarray(q)[ok], np.asarray(p)[ok]


def _supports(robot, q, config: ReachBoundConfig):
    """(m, n_theta, n_phi) ``velocity_support`` at the table directions, in batches."""
    dirs = directions().reshape(-1, 3)
    fn = jax.jit(jax.vmap(lambda qq: velocity_support(
        robot, qq, jnp.asarray(dirs, qq.dtype), max_release_spin=config.max_release_spin,
        grasp_tol=config.grasp_tol, iterations=config.irls_iterations)))
    out = [np.asarray(fn(jnp.asarray(q[s:s + config.batch])))
           for s in range(0, len(q), config.batch)]
    shape = directions().shape[:2]
    return np.concatenate(out).reshape((-1,) + shape) if out else np.zeros((0,) + shape)


def _dilated_max(idx, values):
    """Per occupied-or-adjacent cell, the max of ``values`` over the cell's 27 neighbours."""
    table: dict[tuple, np.ndarray] = {}
    offsets = [(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)]
    order = np.lexsort(idx.T[::-1])
    idx, values = idx[order], values[order]
    keys, start = np.unique(idx, axis=0, return_index=True)
    per_cell = np.maximum.reduceat(values, start, axis=0)
    for key, v in zip(map(tuple, keys), per_cell, strict=True):
        for o in offsets:
            k = (key[0] + o[0], key[1] + o[1], key[2] + o[2])
            cur = table.get(k)
            table[k] = v if cur is None else np.maximum(cur, v)
    cells = np.array(sorted(table), np.int64)
    return cells, np.stack([table[tuple(c)] for c in cells])


def build(robot: DualArm | None = None, *, key, config: ReachBoundConfig = ReachBoundConfig(),
          progress=None) -> ReachBound:
    """Build the reach table (step 2 of the module docstring).

    Args:
      robot: the dual arm; ``DualArm.default()`` when None.
      key: JAX PRNG key of the configurations.
      config: ``ReachBoundConfig``.
      progress: called with a line of text per stage; None: silent.

    Returns:
      ``ReachBound``.
    """
    robot = DualArm.default() if robot is None else robot
    say = progress or (lambda _: None)
    q, p = sample_configurations(robot, key, config.n_configurations, config)
    say(f"{len(q)} of {config.n_configurations} configurations close the grasp")
    h = _supports(robot, q, config)
    say(f"supports of {len(q)} configurations x {h.shape[1] * h.shape[2]} directions")
    cells, table = _dilated_max(_cell_index(p, config.cell), h)
    return ReachBound(cells=cells.astype(np.int32), speed=(table * (1 + config.margin)
                                                           ).astype(np.float32),
                      cell=float(config.cell), max_release_spin=float(config.max_release_spin),
                      margin=float(config.margin), n_configurations=int(len(q)))


def coverage(bound: ReachBound, robot: DualArm, key, n: int, config: ReachBoundConfig):
    """Fresh configurations against the table: the ratio of each one's support to its cell's
    tabulated speed (before the margin). Values above 1 would mean the sampled maximum missed.

    Returns:
      ``(ratios (m, n_theta, n_phi), inside (m,))``: ``inside`` False where the fresh
      configuration's cell is not in the table at all (a miss of the reachable set).
    """
    q, p = sample_configurations(robot, key, n, config)
    h = _supports(robot, q, config)
    lookup = {tuple(c): i for i, c in enumerate(bound.cells)}
    idx = _cell_index(p, bound.cell)
    rows = np.array([lookup.get(tuple(c), -1) for c in idx])
    inside = rows >= 0
    base = bound.speed[np.maximum(rows, 0)] / (1 + bound.margin)
    return np.where(inside[:, None, None], h / np.maximum(base, 1e-9), np.inf), inside
