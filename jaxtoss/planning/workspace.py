"""Tossable workspace of the dual-arm robot (Sec. 5, Eq. 30, Fig. 12-13).

The tossable workspace is the set of landing positions the robot can throw the object to. As in
the paper it is learned in three steps:

1. **Sampling** (``sample_points``): positions uniform in volume in the spherical sector of
   radius 0.2-1.75 m within ``pi/3`` of +x about the dual-arm frame's origin (the midpoint of
   the two bases, setup.md), the paper's 1e5-point dataset. The paper samples the whole cone,
   whose z extends to +-1.52 m; we keep its cone and drop the slab below the floor
   (``z < -0.75`` m: the bases stand on a 0.75 m table, setup.md), where nothing can land.
   The cut is ``z_range`` (``(None, None)`` is the paper's full cone). The sector is
   ``SamplingConfig``. Sampling is by blocks of ``BLOCK`` points, block ``b`` drawn with the
   key ``jax.random.fold_in(key, b)``, so the first ``n`` points are the same for every
   larger ``n``: a larger run reuses every labelled chunk of a smaller one.
2. **Labelling** (``label``): each point is labelled feasible when the release-state solver
   (Algorithm 1, Eq. 23; ``jaxtoss.planning.release.solve_release_batch``) finds a feasible
   release state that lands on it. ``label`` works in chunks, prints progress (rate, time to
   go), and writes each chunk to its own file named by a digest of its points, eta and a
   description of the solver (``tag``: the app puts its settings and source files in it), so
   an interrupted run resumes, and a rerun with a larger ``n`` (same key and chunk size) only
   labels the new points. Any callable with the signature of ``solve_release_batch`` can
   replace the solver (tests use a cheap stand-in); the app uses
   ``workspace_labels.decisive_labeller`` (the reach certificate first, then the solver, then
   restarts of the undecided points; settings ``WorkspaceConfig.labels``).
3. **Model** (``fit_workspace``): a GMM of the feasible points, K chosen by BIC among the
   candidates (the paper found 13), EM initialised by k-means (``jaxtoss.learning.mixture``). A
   position ``x`` is tossable when its likelihood (Eq. 30)

       P(x | M_toss) = sum_k pi_k N(x | mu_k, Sigma_k)

   is at least ``delta_toss``, chosen so that ``pass_fraction`` of the feasible training
   points pass. The paper takes 99 % (and got ``delta_toss = 0.15``); our default,
   ``PASS_FRACTION``, keeps a margin for the recall on *held-out* labels (docs/workspace.md).

``WorkspaceConfig`` holds the settings of the three steps (the sector, the chunk size, the
held-out fraction, the K candidates, the pass fraction): the one source of their defaults,
served to the app ``experiments/make_workspace.py`` as a Hydra structured config.

Held-out validation (``evaluate``, ``roc_curve``): recall (feasible points predicted
tossable), precision (predicted tossable points that are feasible), and the ROC curve and
its area over all thresholds, against solver labels the model was not fitted to.

The model itself (``TossableWorkspace``: Eq. 30, delta_toss, the queries, one model per eta,
its files) is ``jaxtoss.planning.workspace_model``; its names are re-exported here.

References:
  M. Bombile, A. Billard, "Bimanual dynamic grabbing and tossing of objects onto a moving
  target", Sec. 5 (Eq. 23 for the labels, Eq. 30 and the threshold delta_toss, Fig. 12-13).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import pathlib
import time
from collections.abc import Callable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxtoss._checks import check_array, check_eta, check_key, check_range
from jaxtoss.flight.objects import TossObject
from jaxtoss.flight.sector import sample_sector
from jaxtoss.learning import mixture
from jaxtoss.planning.workspace_labels import LabelConfig
from jaxtoss.planning.workspace_model import ETA_MATCH_TOL, TossableWorkspace
from jaxtoss.resources import read_npz, write_npz

__all__ = [
    "BLOCK",
    "BOX_ETA",
    "CENTER",
    "CHUNK_SIZE",
    "ETA_MATCH_TOL",
    "HALF_ANGLE",
    "HELDOUT_FRACTION",
    "N_COMPONENTS",
    "PASS_FRACTION",
    "REACH",
    "THRESHOLD_MARGIN",
    "Z_RANGE",
    "LabelConfig",
    "LabelledSet",
    "SamplingConfig",
    "TossableWorkspace",
    "WorkspaceConfig",
    "evaluate",
    "fit_workspace",
    "label",
    "load_labels",
    "roc_curve",
    "sample_points",
    "save_labels",
    "split",
    "threshold_for",
]

BOX_ETA = TossObject.paper_box().eta
"""eta of the paper's box (Eq. 8): rho_air 1.2 kg/m^3, c_D 1.05, A = 0.26^2 m^2, m = 1.9 kg."""

REACH = (0.2, 1.75)
"""Radius range of the sampled sector (m), Sec. 5."""

HALF_ANGLE = math.pi / 3
"""Half-angle of the sampled cone about +x (rad), Sec. 5."""

CENTER = (0.0, 0.0, 0.0)
"""Apex of the sector: the dual-arm frame's origin, midway between the bases (setup.md)."""

Z_RANGE = (-0.75, None)
"""Kept z range (m): above the floor (setup.md); None: no cut on that side."""

PASS_FRACTION = 0.995
"""Fraction of the feasible training points whose likelihood must reach delta. The paper's
rule is 0.99 on the training points; that falls short of a 0.99 recall on held-out labels
(docs/workspace.md), so we keep a margin of 0.5 %."""

N_COMPONENTS = (8, 12, 13, 16, 20, 24, 28, 32, 40)
"""K candidates of the BIC sweep (the paper's choice, 13, among them)."""

BLOCK = 4096
"""Points per independently keyed sampling block (prefix-stable sampling)."""

CHUNK_SIZE = 256
"""Points per labeller call of ``label`` (and per resumable chunk file)."""

HELDOUT_FRACTION = 0.2
"""Fraction of the labelled points ``split`` holds out of the fit, for validation."""

THRESHOLD_MARGIN = 1e-5
"""Relative margin by which ``threshold_for`` lowers delta below the edge point's likelihood,
so that round-off in a later query of that very point cannot drop it below."""

_LABEL_FIELDS = ("feasible", "status", "landing_error", "iterations")


# --------------------------------------------------------------------------------------------
# Settings (the one source of the defaults; Hydra structured configs through jaxtoss.config)


@dataclasses.dataclass(frozen=True)
class SamplingConfig:
    """The sampled sector of Sec. 5 (world frame; hashable settings).

    Attributes:
      reach: ``(low, high)`` distance from ``center`` (m).
      half_angle: cone half-angle about +x (rad).
      center: (3,) apex of the sector (m).
      z_range: ``(low, high)`` kept world z (m); either may be None (no cut).

    Raises:
      ValueError: bad ``reach``/``half_angle``/``center``, or a ``z_range`` that leaves no
        point of the sector.
    """

    reach: tuple[float, float] = REACH
    half_angle: float = HALF_ANGLE
    center: tuple[float, float, float] = CENTER
    z_range: tuple[float | None, float | None] = Z_RANGE

    def __post_init__(self):
        lo, hi = (float(a) for a in self.reach)
        if not 0 <= lo < hi:
            raise ValueError(f"reach: need 0 <= low < high, got {self.reach!r}")
        check_range("half_angle", self.half_angle, 0.0, math.pi)
        check_array("center", self.center, last_dims=(3,))
        c = tuple(float(v) for v in np.asarray(self.center, float).reshape(3))
        z_range = tuple(None if z is None else float(z) for z in self.z_range)
        if len(z_range) != 2:
            raise ValueError(f"z_range: expected (low, high), got {self.z_range!r}")
        z_lo = -math.inf if z_range[0] is None else z_range[0]
        z_hi = math.inf if z_range[1] is None else z_range[1]
        half = float(self.half_angle)
        sector_z = hi * (1.0 if half >= math.pi / 2 else math.sin(half))
        if not (z_lo < z_hi and z_lo < c[2] + sector_z and z_hi > c[2] - sector_z):
            raise ValueError(f"z_range: {self.z_range!r} leaves no point of the sector "
                             f"(z in [{c[2] - sector_z:.3g}, {c[2] + sector_z:.3g}])")
        for name, value in (("reach", (lo, hi)), ("half_angle", half), ("center", c),
                            ("z_range", z_range)):
            object.__setattr__(self, name, value)


@dataclasses.dataclass(frozen=True)
class WorkspaceConfig:
    """How the tossable workspace is learned (Sec. 5; hashable settings).

    Attributes:
      sampling: the sector (``sample_points``).
      chunk_size: points per labeller call and chunk file (``label``).
      heldout_fraction: labels kept out of the fit for validation (``split``).
      n_components: K candidates of the BIC sweep (``fit_workspace``).
      pass_fraction: fraction of the feasible training points that pass delta
        (``threshold_for``).
      labels: how labels are made decisive (``workspace_labels.LabelConfig``: the reach
        certificate, restarts of undecided points).
    """

    sampling: SamplingConfig = SamplingConfig()
    chunk_size: int = CHUNK_SIZE
    heldout_fraction: float = HELDOUT_FRACTION
    n_components: tuple[int, ...] = N_COMPONENTS
    pass_fraction: float = PASS_FRACTION
    labels: LabelConfig = LabelConfig()

    def __post_init__(self):
        if not int(self.chunk_size) >= 1:
            raise ValueError(f"chunk_size: need an int >= 1, got {self.chunk_size!r}")
        check_range("heldout_fraction", self.heldout_fraction, 0.0, 1.0 - 1e-12)
        check_range("pass_fraction", self.pass_fraction, 1e-12, 1.0)
        ks = tuple(int(k) for k in self.n_components)
        if not ks or min(ks) < 1:
            raise ValueError(f"n_components: need K >= 1 candidates, got {self.n_components!r}")
        object.__setattr__(self, "n_components", ks)


# --------------------------------------------------------------------------------------------
# Sampling and labelling (the dataset of Sec. 5, Fig. 12)


def _sector_block(key, n: int, reach, half_angle: float) -> np.ndarray:
    """(n, 3) points uniform in volume in the sector about +x, drawn with ``key`` in float32
    whatever the precision mode (the same dataset with and without x64)."""
    return np.asarray(sample_sector(key, n, reach, half_angle, radial="volume",
                                    dtype=jnp.float32), float)


def sample_points(n: int, *, key, reach=REACH, half_angle: float = HALF_ANGLE, center=CENTER,
                  z_range=Z_RANGE) -> np.ndarray:
    """Positions uniform in volume in the sector of Sec. 5 (world frame).

    Points are drawn in blocks of ``BLOCK``; block ``b`` uses the key
    ``jax.random.fold_in(key, b)`` (its rejection rounds ``fold_in`` once more) and
    ``sector.sample_sector(radial="volume")`` in float32, rejecting points outside
    ``z_range``. The first ``n`` points are therefore the same for every larger ``n``, and the
    same with and without x64.

    Args:
      n: number of points.
      key: a JAX PRNG key (``jax.random.key(seed)``).
      reach, half_angle, center, z_range: the sector, as in ``SamplingConfig``.

    Returns:
      (n, 3) float64 positions.

    Raises:
      ValueError: negative ``n``, or a bad sector (``SamplingConfig``).
      TypeError: ``key`` is not a PRNG key.
    """
    if not (isinstance(n, int | np.integer) and n >= 0):
        raise ValueError(f"n: need an int >= 0, got {n!r}")
    check_key(key)
    s = SamplingConfig(reach, half_angle, center, z_range)
    c = np.asarray(s.center)
    z_lo = -math.inf if s.z_range[0] is None else s.z_range[0]
    z_hi = math.inf if s.z_range[1] is None else s.z_range[1]
    blocks = []
    for b in range(-(-int(n) // BLOCK)):
        block_key = jax.random.fold_in(key, b)
        kept, count, attempt = [], 0, 0
        while count < BLOCK:
            x = _sector_block(jax.random.fold_in(block_key, attempt), BLOCK, s.reach,
                              s.half_angle) + c
            x = x[(x[:, 2] >= z_lo) & (x[:, 2] <= z_hi)]
            kept.append(x)
            count += len(x)
            attempt += 1
        blocks.append(np.concatenate(kept)[:BLOCK])
    return np.concatenate(blocks)[:n] if blocks else np.zeros((0, 3))


class LabelledSet(NamedTuple):
    """Solver labels of sampled positions (the dataset of Fig. 12).

    Attributes:
      points: (N, 3) positions (world frame, m).
      eta: () drag parameter of the object (1/m).
      feasible: (N,) bool, a feasible release state lands on the point.
      status: (N,) int32 ``jaxtoss.planning.release.ReleaseStatus``.
      landing_error: (N,) landing error of the solver's release (m; inf where it never lands).
      iterations: (N,) int32 SQP iterations.
      heldout: (N,) bool, the held-out validation split (all False before ``split``).
      seconds: () wall time spent labelling, summed over the chunks (first includes compile).
    """

    points: np.ndarray
    eta: float
    feasible: np.ndarray
    status: np.ndarray
    landing_error: np.ndarray
    iterations: np.ndarray
    heldout: np.ndarray
    seconds: float


def _chunk_digest(points: np.ndarray, eta: float, tag: str) -> str:
    h = hashlib.sha1(np.ascontiguousarray(points, np.float64).tobytes())
    h.update(f"|{float(eta)!r}|{tag}".encode())
    return h.hexdigest()[:16]


def _read_chunk(path: pathlib.Path, n: int):
    """The label arrays and seconds of a chunk file, or None when unreadable or inconsistent."""
    try:
        out = read_npz(path, _LABEL_FIELDS + ("seconds",), "label chunk")
    except (FileNotFoundError, ValueError):
        return None
    if any(out[k].shape != (n,) for k in _LABEL_FIELDS):
        return None
    return out


def label(points, eta: float, *, chunk_size: int = CHUNK_SIZE, out_dir=None, tag: str = "",
          labeller: Callable | None = None, progress: Callable[[str], None] | None = print,
          ) -> LabelledSet:
    """Label positions with the release-state solver, in resumable chunks (Sec. 5).

    Every chunk of ``chunk_size`` points is solved by one call of ``labeller`` (the last chunk
    is padded to ``chunk_size`` by repeating its first point, so that a jitted solver compiles
    once). With ``out_dir``, a chunk is written to ``out_dir/chunk_<digest>.npz`` as soon as
    it is done (atomically, ``jaxtoss.resources.write_npz``), the digest covering the chunk's
    points, ``eta`` and ``tag``; an existing readable file with that name is reused instead of
    solving again.

    Args:
      points: (N, 3) positions (world frame, m), e.g. from ``sample_points``.
      eta: () drag parameter of the object (1/m).
      chunk_size: points per labeller call.
      out_dir: folder of the chunk files; None: nothing written, nothing reused.
      tag: text describing the labeller's settings (solver config, backend, dtype); chunk
        files are reused only when it matches.
      labeller: ``f(points (n, 3), eta) -> obj`` with attributes ``feasible``, ``status``,
        ``landing_error``, ``iterations`` of shape (n,) (a ``ReleaseState`` qualifies);
        default ``jaxtoss.planning.release.solve_release_batch`` with its defaults.
      progress: called with one line per chunk (rate in points/s, time to go); None: silent.

    Returns:
      ``LabelledSet`` with ``heldout`` all False.

    Raises:
      ValueError: eagerly, wrong shapes, non-finite points, a negative or non-finite eta,
        ``chunk_size < 1``.
    """
    check_array("points", points, last_dims=(3,))
    check_eta(eta)
    x = np.asarray(points, float).reshape(-1, 3)
    if not (isinstance(chunk_size, int | np.integer) and chunk_size >= 1):
        raise ValueError(f"chunk_size: need an int >= 1, got {chunk_size!r}")
    if labeller is None:
        from jaxtoss.planning.release import solve_release_batch as labeller
    say = progress or (lambda _: None)
    folder = None if out_dir is None else pathlib.Path(out_dir)
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
    n, chunk = len(x), int(chunk_size)
    n_chunks = -(-n // chunk)
    parts = {k: [] for k in _LABEL_FIELDS}
    seconds, done = 0.0, 0
    runs = []  # (points, seconds) of every chunk solved in this call
    dtype = np.float64 if jax.config.jax_enable_x64 else np.float32
    for i, s in enumerate(range(0, n, chunk)):
        pts = x[s:s + chunk]
        m = len(pts)
        path = None if folder is None else folder / f"chunk_{_chunk_digest(pts, eta, tag)}.npz"
        got = None if path is None or not path.is_file() else _read_chunk(path, m)
        fresh = got is None
        if not fresh:
            say(f"[{i + 1}/{n_chunks}] reusing {path.name}")
        else:
            padded = np.concatenate([pts, np.repeat(pts[:1], chunk - m, axis=0)])
            t0 = time.perf_counter()
            res = labeller(padded.astype(dtype), eta)
            got = {k: np.asarray(getattr(res, k))[:m] for k in _LABEL_FIELDS}
            got["seconds"] = np.asarray(time.perf_counter() - t0)
            runs.append((m, float(got["seconds"])))
            if path is not None:
                write_npz(path, dict(points=pts, eta=float(eta), tag=tag, **got))
        for k in _LABEL_FIELDS:
            parts[k].append(got[k])
        seconds += float(got["seconds"])
        done += m
        if fresh:
            # Rate without the first solved chunk (it includes compilation) once there are more.
            steady = runs[1:] or runs
            rate = sum(r[0] for r in steady) / max(sum(r[1] for r in steady), 1e-12)
            feas = float(np.mean(np.concatenate(parts["feasible"])))
            say(f"[{i + 1}/{n_chunks}] {done}/{n} points, {rate:.1f} points/s, "
                f"to go {(n - done) / rate:,.0f} s, feasible so far {feas:.3f}")
    arrays = {k: (np.concatenate(v) if v else np.zeros(0)) for k, v in parts.items()}
    return LabelledSet(
        points=x, eta=float(eta), feasible=arrays["feasible"].astype(bool),
        status=arrays["status"].astype(np.int32), landing_error=arrays["landing_error"],
        iterations=arrays["iterations"].astype(np.int32), heldout=np.zeros(n, bool),
        seconds=seconds)


def split(data: LabelledSet, heldout_fraction: float = HELDOUT_FRACTION, *, key) -> LabelledSet:
    """Mark a random ``heldout_fraction`` of the points as held out (validation split).

    Args:
      data: the labelled set.
      heldout_fraction: in [0, 1).
      key: a JAX PRNG key of the permutation.

    Returns:
      ``data`` with ``heldout`` (N,) set.
    """
    check_range("heldout_fraction", heldout_fraction, 0.0, 1.0 - 1e-12)
    check_key(key)
    n = len(data.points)
    perm = np.asarray(jax.random.permutation(key, n))
    heldout = np.zeros(n, bool)
    heldout[perm[:round(heldout_fraction * n)]] = True
    return data._replace(heldout=heldout)


def save_labels(path, data: LabelledSet, info: dict | None = None) -> pathlib.Path:
    """Write a labelled set to ``.npz`` (its fields plus ``info`` as JSON). Returns the path."""
    return write_npz(path, {**data._asdict(), "info": json.dumps(info or {})})


def load_labels(path) -> tuple[LabelledSet, dict]:
    """Read a labelled set written by ``save_labels``.

    Returns:
      ``(LabelledSet, info dict)``.

    Raises:
      FileNotFoundError: the file does not exist (the message names it).
      ValueError: unreadable, missing fields or inconsistent shapes (the message names it).
    """
    path = pathlib.Path(path)
    raw = read_npz(path, LabelledSet._fields + ("info",), "labelled-set")
    try:
        info = json.loads(str(raw.pop("info")))
    except ValueError as err:
        raise ValueError(f"labelled-set file {str(path)!r}: bad info entry ({err})") from err
    n = raw["points"].shape[0] if raw["points"].ndim else -1
    if raw["points"].shape != (n, 3) or any(
            raw[k].shape != (n,) for k in _LABEL_FIELDS + ("heldout",)):
        raise ValueError(f"labelled-set file {str(path)!r}: inconsistent shapes "
                         f"{ {k: v.shape for k, v in raw.items()} }")
    data = LabelledSet(points=raw["points"], eta=float(raw["eta"]),
                       feasible=raw["feasible"].astype(bool), status=raw["status"],
                       landing_error=raw["landing_error"], iterations=raw["iterations"],
                       heldout=raw["heldout"].astype(bool), seconds=float(raw["seconds"]))
    return data, info


# --------------------------------------------------------------------------------------------
# Fitting and validation


def threshold_for(log_likelihoods, pass_fraction: float = PASS_FRACTION) -> float:
    """delta such that at least ``pass_fraction`` of the given points have likelihood >= delta.

    The largest such value is the likelihood of the ``floor((1 - pass_fraction) N)``-th
    smallest point; it is lowered by the relative ``THRESHOLD_MARGIN`` so that round-off in a
    later query of that very point cannot drop it below.

    Args:
      log_likelihoods: (N,) log-likelihoods of the feasible training points, N >= 1.
      pass_fraction: in (0, 1].

    Returns:
      delta (1/m^3), a float.
    """
    check_range("pass_fraction", pass_fraction, 1e-12, 1.0)
    ll = np.sort(np.asarray(log_likelihoods, np.float64).reshape(-1))
    if ll.size == 0 or not np.all(np.isfinite(ll)):
        raise ValueError("log_likelihoods: need at least one value, all finite")
    # floor of (1 - f) N, robust to f N landing a hair below an integer in floating point
    m = min(math.floor((1.0 - pass_fraction) * ll.size + _FLOOR_SLACK), ll.size - 1)
    edge = ll[m]
    return float(math.exp(edge - THRESHOLD_MARGIN * max(1.0, abs(edge))))


_FLOOR_SLACK = 1e-9


def fit_workspace(points, feasible, *, key, eta: float = BOX_ETA,
                  n_components: int | Sequence[int] = N_COMPONENTS,
                  pass_fraction: float = PASS_FRACTION, info: dict | None = None,
                  em_config: mixture.EMConfig | None = None, devices=None,
                  ) -> tuple[TossableWorkspace, mixture.BICResult]:
    """Fit the tossable workspace: GMM of the feasible points (BIC over K) and delta (Sec. 5).

    Args:
      points: (N, 3) labelled positions (world frame, m).
      feasible: (N,) bool solver labels; only the feasible points are fitted.
      eta: the object's drag parameter (1/m), stored in the model.
      key: JAX PRNG key of EM's k-means++ initialisation (split over the K candidates).
      n_components: K, or the K candidates of ``mixture.select_bic`` (lowest BIC kept).
      pass_fraction: fraction of the feasible points that must pass (``threshold_for``).
      info: dict stored in the model; ``delta_relative`` (delta over the largest training
        likelihood), ``n_feasible`` and the BIC sweep are added.
      em_config: ``mixture.EMConfig`` of every EM fit; None: its defaults.
      devices: split every EM fit's data over these devices (``mixture.fit``); None: the
        default device.

    Returns:
      ``(TossableWorkspace, mixture.BICResult)``; the model's dtype is the data's (float32,
      or float64 under x64).

    Raises:
      ValueError: wrong shapes, non-finite points, fewer feasible points than the largest K.
      TypeError: ``key`` is not a PRNG key.
    """
    check_array("points", points, last_dims=(3,))
    check_key(key)
    x = np.asarray(points)
    f = np.asarray(feasible)
    if x.ndim != 2 or f.shape != (x.shape[0],) or f.dtype != bool:
        raise ValueError(f"points (N, 3) and feasible (N,) bool needed, got {x.shape} and "
                         f"{f.shape} {f.dtype}")
    dtype = np.float64 if jax.config.jax_enable_x64 else np.float32
    data = x[f].astype(dtype)
    cands = ((int(n_components),) if isinstance(n_components, int | np.integer)
             else tuple(int(k) for k in n_components))
    if len(data) < max(cands):
        raise ValueError(f"feasible: {len(data)} feasible points, fewer than K = {max(cands)}")
    gmm, res = mixture.select_bic(data, cands, key, config=em_config, devices=devices)
    ws = TossableWorkspace.from_gmm(gmm, 1.0, eta)
    ll = np.asarray(ws.log_likelihood(data), np.float64)
    delta = threshold_for(ll, pass_fraction)
    out = dict(info or {})
    out.update(n_feasible=len(data), n_components=ws.n_components, delta=delta,
               delta_relative=float(delta / np.exp(ll.max())), pass_fraction=pass_fraction,
               likelihood_max_train=float(np.exp(ll.max())),
               bic={str(k): float(b) for k, b in zip(res.n_components, res.bic, strict=True)})
    return TossableWorkspace.from_gmm(gmm, delta, eta, out), res


def roc_curve(scores, positive) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ROC curve of the rule ``score >= t`` over every threshold ``t``.

    Args:
      scores: (N,) scores, higher = more likely positive (e.g. log-likelihoods; ``-inf`` ok).
      positive: (N,) bool true labels.

    Returns:
      ``(false_positive_rate (M,), true_positive_rate (M,), thresholds (M,))``, from the
      strictest threshold (``+inf``: nothing passes) to the loosest (everything passes).
    """
    s = np.asarray(scores, np.float64).reshape(-1)
    y = np.asarray(positive, bool).reshape(-1)
    if s.shape != y.shape:
        raise ValueError(f"scores {s.shape} and positive {y.shape} must have the same shape")
    order = np.argsort(-s, kind="stable")
    s, y = s[order], y[order]
    last = np.r_[np.nonzero(np.diff(s))[0], s.size - 1] if s.size else np.zeros(0, int)
    tp = np.cumsum(y)[last]
    fp = np.cumsum(~y)[last]
    n_pos, n_neg = max(int(y.sum()), 1), max(int((~y).sum()), 1)
    return (np.r_[0.0, fp / n_neg], np.r_[0.0, tp / n_pos], np.r_[np.inf, s[last]])


def evaluate(ws: TossableWorkspace, points, feasible) -> dict:
    """``is_tossable`` against solver labels (held-out validation).

    Args:
      ws: the workspace.
      points: (N, 3) positions. feasible: (N,) bool solver labels.

    Returns:
      dict with ``n``, ``n_feasible``, ``recall`` (feasible points predicted tossable),
      ``precision`` (predicted tossable points that are feasible), ``accuracy``,
      ``false_positive_rate``, ``predicted_fraction`` and ``auc`` (area under the ROC curve
      of the log-likelihood). A ratio with nothing to count (no feasible point for the
      recall, none predicted for the precision, a single class for the AUC, no point at all)
      is None (JSON null), never NaN.
    """
    check_array("points", points, last_dims=(3,), finite=False)
    y = np.asarray(feasible, bool).reshape(-1)
    x = np.asarray(points).reshape(-1, 3)
    if x.shape[0] != y.size:
        raise ValueError(f"points give {x.shape[0]} positions, feasible has shape {y.shape}")
    ll = np.asarray(ws.log_likelihood(x), np.float64)
    pred = np.asarray(ws.is_tossable(x))
    tp = int(np.sum(pred & y))
    fpr, tpr, _ = roc_curve(ll, y)
    both = y.any() and (~y).any()
    return {
        "n": int(y.size),
        "n_feasible": int(y.sum()),
        "recall": float(tp / y.sum()) if y.any() else None,
        "precision": float(tp / pred.sum()) if pred.any() else None,
        "accuracy": float(np.mean(pred == y)) if y.size else None,
        "false_positive_rate": float(np.sum(pred & ~y) / (~y).sum()) if (~y).any() else None,
        "predicted_fraction": float(np.mean(pred)) if y.size else None,
        "auc": float(np.trapezoid(tpr, fpr)) if both else None,
    }
