"""A certificate that no feasible release lands on a target: the reach bound (issue 15).

A release state of Algorithm 1 (Sec. 4.2, Eq. 15-18) is feasible only if ``check_release``
passes: the pads hold the box (grasp closed, box level within ``orientation_tol``), the joint
velocities are within ``dq_max``, the velocity-level grasp ``|J_c dq|_inf <= grasp_tol``, the
box spins at most ``max_release_spin`` and the exact flight (Eq. 8) lands within
``landing_tol`` of the target. This module bounds, from above, how far such a release can
carry the box, so that a target beyond the bound is ``NO_FEASIBLE_VELOCITY`` with certainty,
whatever the solver would do. Three steps, each an upper bound:

1. **Speed in a direction, at one configuration** (``velocity_support``). The box velocity
   ``v = J_p dq`` (Eq. 3-5) of a feasible release satisfies
   ``max_{dq} d'J_p dq  s.t.  |dq_j| <= a_j, |J_c dq|_inf <= g, |J_w dq|_2 <= s`` (an LP with a
   second-order cone row). By weak duality, for *any* multipliers ``mu`` (12,), ``nu`` (3,)

       d'v <= sum_j a_j |(J_p'd - J_c'mu - J_w'nu)_j| + g |mu|_1 + s |nu|_2,

   so every multiplier gives a valid bound; iteratively reweighted least squares (IRLS) picks
   good ones (within ~1 % of the LP optimum, ``tests/test_reach_bound.py`` against scipy's
   HiGHS). ``a``, ``g``, ``s`` are the check's own limits including its round-off slack.
2. **Over the configurations that hold the box near a release position** (``build``):
   configurations are drawn uniformly in the joint box and projected onto the grasp manifold
   with a level (or slightly tilted, up to ``orientation_tol``) box
   (``jaxtoss.robot.closure.project_to_grasp``); those that close the grasp are binned by the
   box position into cubes of ``cell`` metres. The table ``H[cell, theta, phi]`` is the
   largest support over the configurations of the cell *and its 26 neighbours*, times
   ``1 + margin`` (cells without a sample next to one with a sample count as reachable too).
   This step is a sampled maximum, not a proof: the margin is justified by a check on fresh,
   independent configurations (``coverage``: the largest ratio of a fresh configuration's
   support to its cell's table entry, docs/release.md), and by the solver test (no feasible
   release state the solver finds exceeds the bound). Between the grid directions the bound
   is exact math: a support function is sublinear, ``h(a d1 + b d2) <= a h(d1) + b h(d2)`` for
   ``a, b >= 0``.
3. **From speed to reach** (``certify``). Drag acts along the velocity, so the flight stays
   in the vertical plane of its horizontal direction ``phi``; along it the slope obeys
   ``d(dz/dx)/dx = -g / v_x^2`` and drag only lowers ``v_x``, so the height at a horizontal
   distance ``r`` is at most the drag-free one. A release at speed ``<= H`` and elevation
   ``theta`` therefore passes through height ``dz`` (relative) no farther than

       r_+ = (H^2 cos(theta) / g) (sin(theta) + sqrt(sin(theta)^2 - 2 g dz / H^2)),

   increasing in ``H`` and decreasing in ``dz``, for *every* drag parameter ``eta >= 0``. A
   target ``x`` is certified unreachable when, for every reachable cell, the horizontal
   distance from the cell to the disc of radius ``landing_tol`` about ``x`` exceeds the
   largest ``r_+`` over ``theta`` and over the directions from the cell to that disc, with
   ``dz`` the lowest (``x_z - landing_tol - top of the cell``). The reach tables over ``dz``
   are precomputed at load (``_reach``: the largest ``r_+`` on a 1-degree elevation grid, whose
   discretisation error, ~1e-4 of the reach, the margin covers; ``dz`` rounded down), so one
   target costs one pass over the cells.

Steps 1-2 (``velocity_support``, ``sample_configurations``, ``build``, ``coverage``) are in
``jaxtoss.planning.reach_support``; this module holds the table and step 3.

``ReachBound`` is the table (a registered dataclass pytree); ``ReachBound.default(spin)``
loads ``assets/reach_bound.npz`` (one table per spin bound, rebuilt by
``python experiments/make_workspace.py mode=reach_bound`` with the settings
``workspace.labels.reach.*``, see docs/release.md); ``certify`` is the front the labels use,
``ReachBound.speed_bound`` the bound on the box speed along one direction at one position.

References:
  M. Bombile, A. Billard, Sec. 4.1-4.2, Eq. 3-5 (J_o, J_c), Eq. 8 (the flight), Eq. 15-18.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from jaxtoss._checks import check_array, check_range
from jaxtoss.flight.projectile import GRAVITY
from jaxtoss.planning.release_config import ReleaseConfig
from jaxtoss.resources import asset_path, read_npz, write_npz
from jaxtoss.robot.closure import PAPER_BOX_SIZE

__all__ = [
    "ASSET",
    "ELEVATIONS",
    "AZIMUTH_STEP",
    "ReachBound",
    "ReachBoundConfig",
    "certify",
    "load",
    "merge",
    "save_all",
    "directions",
]

ASSET = "reach_bound.npz"
"""The shipped tables (spin bounds 0.1 and 1.0 rad/s), in ``assets/``."""

ELEVATIONS = (-90.0, -60.0, -30.0, 0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 75.0, 90.0)
"""Grid elevations (degrees) of the table: dense where the reach is decided (0-60 degrees)."""

AZIMUTH_STEP = 15.0
"""Grid azimuth step (degrees), over the full circle."""

_FINE_STEP = 1.0  # degrees: the elevation grid on which r_+ is maximised
_DZ_STEP = 0.05  # m: the dz grid of the reach tables (a target uses the grid point below)
_DZ_RANGE = (-3.0, 2.5)  # m: dz below the range: treated as the lowest; above: unreachable
_FORMAT = "jaxtoss.reach_bound"


@dataclasses.dataclass(frozen=True)
class ReachBoundConfig:
    """How the reach table is built (hashable settings).

    Attributes:
      n_configurations: configurations drawn (about 40 % close the grasp).
      cell: edge of the position cells (m).
      margin: relative safety margin on the tabulated speeds (see the module docstring).
      max_release_spin: spin bound the table holds for (rad/s); valid for solver settings
        with a spin bound at most this.
      grasp_tol: velocity-level grasp tolerance (m/s), as ``ReleaseConfig.grasp_tol``.
      orientation_tol: box tilt (rad) the drawn configurations cover, as
        ``ReleaseConfig.orientation_tol``.
      box_width: the box's edge between the pads (m).
      irls_iterations: IRLS steps of ``velocity_support``.
      projection_iterations: Gauss-Newton steps onto the grasp manifold.
      batch: configurations per jitted call.
    """

    n_configurations: int = 60000
    cell: float = 0.1
    margin: float = 0.2
    max_release_spin: float = ReleaseConfig().max_release_spin
    grasp_tol: float = ReleaseConfig().grasp_tol
    orientation_tol: float = ReleaseConfig().orientation_tol
    box_width: float = PAPER_BOX_SIZE[1]
    irls_iterations: int = 30
    projection_iterations: int = 12
    batch: int = 1000

    def __post_init__(self):
        if not int(self.n_configurations) >= 1:
            raise ValueError(f"n_configurations: need >= 1, got {self.n_configurations!r}")
        check_range("cell", self.cell, 1e-3, 10.0)
        check_range("margin", self.margin, 0.0, 10.0)
        check_range("max_release_spin", self.max_release_spin, 0.0, math.inf)


def directions(dtype=np.float64) -> np.ndarray:
    """(n_theta, n_phi, 3) unit directions of the table grid (elevation, azimuth)."""
    th = np.radians(np.asarray(ELEVATIONS))[:, None]
    ph = np.radians(np.arange(-180.0, 180.0, AZIMUTH_STEP))[None, :]
    d = np.stack(np.broadcast_arrays(np.cos(th) * np.cos(ph), np.cos(th) * np.sin(ph),
                                     np.sin(th)), -1)
    return d.astype(dtype)


def _cell_index(p, cell):
    return np.floor(np.asarray(p) / cell).astype(np.int64)



# --------------------------------------------------------------------------------------------
# Step 3: reach and the certificate


@dataclasses.dataclass(frozen=True, eq=False)
class ReachBound:
    """The reach table (a registered pytree; ``build``, ``load``, ``default``).

    Attributes:
      cells: (M, 3) int32 integer cell coordinates ``floor(p / cell)`` of the reachable
        release positions (box centre, world frame).
      speed: (M, n_theta, n_phi) upper bounds of the box speed along the grid directions
        (``directions``) over the configurations of each cell (margin included), m/s.
      cell: () cell edge (m). max_release_spin: the spin bound it holds for (rad/s).
      margin: the relative margin included in ``speed``. n_configurations: how many
        configurations built it.
    """

    cells: np.ndarray
    speed: np.ndarray
    cell: float
    max_release_spin: float
    margin: float
    n_configurations: int

    def save(self, path, prefix: str = "") -> dict:
        """The arrays under ``prefix`` (for ``write_npz``); with a path, also written."""
        s16 = np.asarray(self.speed, np.float32).astype(np.float16)  # rounded up: still bounds
        s16 = np.where(s16.astype(np.float32) < self.speed, np.nextafter(s16, np.float16(np.inf)),
                       s16)
        out = {f"{prefix}cells": self.cells.astype(np.int16), f"{prefix}speed": s16,
               f"{prefix}meta": np.array([self.cell, self.max_release_spin, self.margin,
                                          self.n_configurations], np.float64)}
        if path is not None:
            write_npz(path, {**out, "format": _FORMAT}, compressed=True)
        return out

    @classmethod
    def from_arrays(cls, raw: dict, prefix: str = "") -> ReachBound:
        meta = np.asarray(raw[f"{prefix}meta"], np.float64)
        return cls(np.asarray(raw[f"{prefix}cells"], np.int32),
                   np.asarray(raw[f"{prefix}speed"], np.float32), float(meta[0]),
                   float(meta[1]), float(meta[2]), int(meta[3]))

    @classmethod
    def default(cls, max_release_spin: float = ReleaseConfig().max_release_spin
                ) -> ReachBound | None:
        """The shipped table of the least spin bound >= ``max_release_spin``; None if none."""
        return _default_for(float(max_release_spin))

    def speed_bound(self, position, direction) -> float:
        """Upper bound of the box's release speed along ``direction`` at ``position`` (m/s);
        ``inf`` where the position is not in the table (then nothing is certified there)."""
        i = _row(self, position)
        if i < 0:
            return math.inf
        d = np.asarray(direction, float)
        d = d / np.linalg.norm(d)
        th = math.degrees(math.asin(np.clip(d[2], -1, 1)))
        ph = math.degrees(math.atan2(d[1], d[0]))
        return float(_interp_speed(self.speed[i].astype(np.float64), th, ph))


jax.tree_util.register_dataclass(ReachBound, data_fields=["cells", "speed"],
                                 meta_fields=["cell", "max_release_spin", "margin",
                                              "n_configurations"])


def _row(bound: ReachBound, position) -> int:
    c = _cell_index(np.asarray(position, float).reshape(3), bound.cell)
    hit = np.nonzero(np.all(bound.cells == c, axis=1))[0]
    return int(hit[0]) if hit.size else -1


def _interp_speed(speed, th, ph):
    """Sublinear bound of the support at (elevation th, azimuth ph) in degrees from the grid:
    a conic combination of the neighbouring grid directions (plus a vertical correction)."""
    el = np.asarray(ELEVATIONS)
    i = int(np.clip(np.searchsorted(el, th) - 1, 0, len(el) - 2))
    nphi = speed.shape[1]
    j = int(math.floor((ph + 180.0) / AZIMUTH_STEP)) % nphi
    j2 = (j + 1) % nphi
    dp = math.radians(AZIMUTH_STEP)
    f = math.radians(ph + 180.0 - j * AZIMUTH_STEP)
    alpha, beta = math.sin(dp - f) / math.sin(dp), math.sin(f) / math.sin(dp)
    # d = alpha d_a + beta d_b - (alpha + beta - 1) sin(th) e_z: the last term points down
    # for th >= 0 (the bound at -e_z, elevation -90) and up below the horizon (+e_z)
    vertical = speed[0, 0] if th >= 0 else speed[-1, 0]

    def at(k):  # the bound at grid elevation k, azimuth ph
        t = math.radians(el[k])
        return (alpha * speed[k, j] + beta * speed[k, j2]
                + (alpha + beta - 1.0) * abs(math.sin(t)) * vertical)

    t0, t1, t = math.radians(el[i]), math.radians(el[i + 1]), math.radians(th)
    w0, w1 = math.sin(t1 - t) / math.sin(t1 - t0), math.sin(t - t0) / math.sin(t1 - t0)
    return w0 * at(i) + w1 * at(i + 1)


def _bin_speeds(speed):
    """(M, n_phi, n_fine) for each azimuth bin [phi_j, phi_j+1], an upper bound of the support
    at every azimuth of the bin, on the fine elevation grid (sublinear interpolation)."""
    el = np.radians(np.asarray(ELEVATIONS))
    nxt = np.roll(speed, -1, axis=2)
    half = math.radians(AZIMUTH_STEP) / 2
    kappa = 1.0 / math.cos(half)  # alpha + beta <= 1 / cos(half step) inside a bin
    s = np.sin(np.abs(el))[None, :, None]
    vert = np.where(el[None, :, None] >= 0, speed[:, :1, :1], speed[:, -1:, :1])  # see above
    per_bin = kappa * np.maximum(speed, nxt) + (kappa - 1.0) * s * vert  # (M, n_theta, n_phi)
    fine = np.radians(np.arange(ELEVATIONS[0], ELEVATIONS[-1] + 1e-9, _FINE_STEP))
    i = np.clip(np.searchsorted(el, fine) - 1, 0, len(el) - 2)
    t0, t1 = el[i], el[i + 1]
    w0 = np.sin(t1 - fine) / np.sin(t1 - t0)
    w1 = np.sin(fine - t0) / np.sin(t1 - t0)
    out = w0[None, None, :] * per_bin[:, i, :].transpose(0, 2, 1) + w1[None, None, :] * (
        per_bin[:, i + 1, :].transpose(0, 2, 1))
    return out, fine


def _reach(bound: ReachBound):
    """(M, n_phi, n_dz) the largest drag-free reach r_+ over elevations, per cell, azimuth bin
    and dz grid point (a target uses the grid point at or below its dz: r_+ decreases in dz)."""
    hb, fine = _bin_speeds(bound.speed.astype(np.float64))
    dz = np.arange(_DZ_RANGE[0], _DZ_RANGE[1] + 1e-9, _DZ_STEP)
    out = _reach_jit(jnp.asarray(hb, jnp.float32), jnp.asarray(np.sin(fine), jnp.float32),
                     jnp.asarray(np.cos(fine), jnp.float32), jnp.asarray(dz, jnp.float32))
    return np.moveaxis(np.asarray(out), 0, -1), dz


@jax.jit
def _reach_jit(hb, sn, cs, dz):
    h2 = hb**2

    def one(dz_k):
        disc = h2**2 * sn**2 - 2 * GRAVITY * dz_k * h2
        # disc < 0: this elevation cannot climb to dz; else r_+ (>= 0 when dz <= 0 and the
        # flight starts above; clipped at 0: a target straight below is reached at r = 0)
        r = (h2 * sn + jnp.sqrt(jnp.maximum(disc, 0.0))) * cs / GRAVITY
        return jnp.max(jnp.where(disc >= 0, jnp.maximum(r, 0.0), -jnp.inf), axis=-1)

    return jax.lax.map(one, dz)


_NEAR_BINS = 4  # azimuth bins gathered per cell; wider ranges use the all-azimuth reach


class _Prepared:
    def __init__(self, bound: ReachBound):
        reach, dz = _reach(bound)
        self.reach = jnp.asarray(reach, jnp.float32)  # (M, n_phi, n_dz)
        self.reach_all = jnp.asarray(reach.max(axis=1), jnp.float32)  # (M, n_dz)
        self.dz0, self.ndz = float(dz[0]), len(dz)
        self.lo = jnp.asarray(bound.cells * bound.cell, jnp.float32)
        self.cell = float(bound.cell)


@functools.lru_cache(maxsize=4)
def _prepared(bound_id, bound):
    return _Prepared(bound)


def _certify_one(reach, reach_all, lo, cell, dz0, ndz, x, tol):
    """() bool: no cell's reach covers the disc of radius tol about x (single target)."""
    hi = lo + cell
    gap = jnp.maximum(jnp.maximum(lo[:, :2] - x[:2], x[:2] - hi[:, :2]), 0.0)
    r_lo = jnp.linalg.norm(gap, axis=-1) - tol  # (M,) horizontal distance to the disc
    dz = x[2] - tol - hi[:, 2]  # the lowest target height over the highest release height
    k = jnp.clip(jnp.floor((dz - dz0) / _DZ_STEP).astype(jnp.int32), 0, ndz - 1)
    # azimuths from the cell to the disc: about the direction of the centres, half-width from
    # the cell's half-diagonal and the tolerance over the distance
    v = x[:2] - (lo[:, :2] + cell / 2)
    dist = jnp.linalg.norm(v, axis=-1)
    half = jnp.degrees(jnp.arcsin(jnp.clip((cell / math.sqrt(2.0) + tol)
                                           / jnp.maximum(dist, 1e-9), 0.0, 1.0)))
    phi0 = jnp.degrees(jnp.arctan2(v[:, 1], v[:, 0]))
    nphi = reach.shape[1]
    # bins [phi_j, phi_j+1] meeting [phi0 - half, phi0 + half]: _NEAR_BINS from the first
    first = jnp.floor((phi0 - half + 180.0) / AZIMUTH_STEP).astype(jnp.int32)
    bins = (first[:, None] + jnp.arange(_NEAR_BINS)) % nphi  # (M, B)
    rows = jnp.arange(reach.shape[0])[:, None]
    near = reach[rows, bins, k[:, None]]  # (M, B)
    count = jnp.floor((phi0 + half + 180.0) / AZIMUTH_STEP).astype(jnp.int32) - first + 1
    near = jnp.where(jnp.arange(_NEAR_BINS) < count[:, None], near, -jnp.inf)
    r_plus = jnp.where(count <= _NEAR_BINS, jnp.max(near, axis=1), reach_all[rows[:, 0], k])
    r_plus = jnp.where(dz > _DZ_RANGE[1], -jnp.inf, r_plus)
    return jnp.all(r_lo > r_plus)


_certify_batch = jax.jit(jax.vmap(_certify_one, in_axes=(None,) * 6 + (0, None)),
                         static_argnums=(3, 4, 5))


def certify(bound: ReachBound | None, targets, *, landing_tol: float = ReleaseConfig().landing_tol
            ) -> np.ndarray:
    """Whether no feasible release lands within ``landing_tol`` of each target (certain).

    Valid for any drag parameter ``eta >= 0`` and any solver settings at most as permissive as
    the table's (spin bound, grasp and orientation tolerances). Broadcasts over leading batch
    dimensions.

    Args:
      bound: the ``ReachBound``; None: nothing is certified (all False).
      targets: (..., 3) landing points (world frame, m).
      landing_tol: () the accepted landing error (m).

    Returns:
      (...,) bool numpy array: True where the target is certified unreachable.
    """
    check_array("targets", targets, last_dims=(3,), finite=False)
    x = np.asarray(targets, np.float32)
    if bound is None or x.size == 0:
        return np.zeros(x.shape[:-1], bool)
    prep = _prepared(id(bound), bound)
    flat = x.reshape(-1, 3)
    ok = np.all(np.isfinite(flat), axis=1)
    safe = np.where(ok[:, None], flat, 0.0)
    out = np.concatenate([np.asarray(_certify_batch(
        prep.reach, prep.reach_all, prep.lo, prep.cell, prep.dz0, prep.ndz,
        jnp.asarray(safe[s:s + 1024]), jnp.float32(landing_tol)))
        for s in range(0, len(safe), 1024)])
    return (out & ok).reshape(x.shape[:-1])


def merge(tables: list[ReachBound], max_release_spin: float | None = None) -> ReachBound:
    """One table from several built with other keys (more configurations): the union of
    their cells and, per cell, the largest speed. Tables of a smaller spin bound may join one
    of a larger (a release feasible under the smaller bound is under the larger).

    Raises:
      ValueError: different cell sizes or margins, or a table of a larger spin bound than
        ``max_release_spin`` (default: the largest of the tables).
    """
    spin = max(t.max_release_spin for t in tables) if max_release_spin is None else float(
        max_release_spin)
    if len({t.cell for t in tables}) != 1 or len({t.margin for t in tables}) != 1:
        raise ValueError("merge: the tables need the same cell size and margin")
    if any(t.max_release_spin > spin + 1e-12 for t in tables):
        raise ValueError(f"merge: a table holds for more spin than {spin}")
    rows: dict[tuple, np.ndarray] = {}
    for t in tables:
        for c, v in zip(map(tuple, t.cells), t.speed, strict=True):
            rows[c] = v if c not in rows else np.maximum(rows[c], v)
    cells = np.array(sorted(rows), np.int32)
    return ReachBound(cells, np.stack([rows[tuple(c)] for c in cells]).astype(np.float32),
                      tables[0].cell, spin, tables[0].margin,
                      sum(t.n_configurations for t in tables))


def load(path, spin: float | None = None) -> list[ReachBound]:
    """The tables in a file written by ``save_all`` (all, or the one with that spin bound)."""
    raw = read_npz(pathlib.Path(path), ("format", "prefixes"), "reach-bound")
    with np.load(path) as z:
        tables = [ReachBound.from_arrays(z, p) for p in str(raw["prefixes"]).split(",")]
    return [t for t in tables if spin is None or abs(t.max_release_spin - spin) < 1e-9]


def save_all(path, bounds: list[ReachBound]) -> pathlib.Path:
    """Write several tables (one per spin bound) to one ``.npz``."""
    arrays, prefixes = {}, []
    for i, b in enumerate(bounds):
        prefixes.append(f"t{i}_")
        arrays.update(b.save(None, f"t{i}_"))
    return write_npz(path, {**arrays, "format": _FORMAT, "prefixes": ",".join(prefixes)},
                     compressed=True)


@functools.lru_cache(maxsize=8)
def _default_for(spin: float) -> ReachBound | None:
    try:
        tables = load(asset_path(ASSET))
    except FileNotFoundError:
        return None
    fit = [t for t in tables if t.max_release_spin >= spin - 1e-12]
    return min(fit, key=lambda t: t.max_release_spin) if fit else None
