"""The shooting dataset: minimum-speed solutions over a domain of landing points and eta.

The training set of the inverse throwing map (Sec. 4.1.2): ``N`` relative landing points
sampled in a ``Domain`` (a spherical sector about +x and a range of eta), each solved with
``jaxtoss.flight.shooting.min_speed_release`` for ``E`` values of eta. This module owns the
format; ``experiments/make_shooting_dataset.py`` writes it and
``experiments/train_throwing_map.py`` reads it, both through the functions here.

Dataset file (``.npz``, format ``FORMAT``, version ``VERSION``)::

    meta           JSON text: {"format", "version", "domain": {reach, cone_half_angle,
                   eta_range, radial}}
    positions      (N, 3) relative landing points (m)
    eta            (E,) drag parameters (1/m), increasing
    velocity       (E, N, 3) release velocities (m/s)
    speed, angle, flight_time, landing_error    (E, N) float, as in ``ShootingResult``
    converged      (E, N) bool
    iterations     (E, N) int
    config         YAML text of the generating app's configuration ("" if none)

Rows that did not converge follow ``ShootingResult``: ``inf`` velocity, speed and flight time
(older files hold NaN there; both read). Files written before ``meta`` existed (no ``meta``
key) are read too, their domain taken from the YAML ``config`` when it names one.

Parts (what makes a run resumable): one file per eta value, ``part_path(out_dir, i, tag)`` =
``eta_<i>_<tag>.npz`` with the ``FIELDS`` arrays of that eta (shapes without the leading
``E``) and a ``meta`` JSON (``PART_FORMAT``, eta, tag, n_positions); ``tag`` is a hash of the
generating configuration (``config_tag``), so a part is reused only by the same configuration
and ``read_part`` refuses one made otherwise.

Files are written by ``jaxtoss.resources.write_npz`` (atomically: an interrupted run never
leaves a truncated part behind) and read by ``jaxtoss.resources.read_npz``.

Settings: ``Domain`` is a frozen dataclass (the one source of the paper's domain, served to
Hydra as group ``domain`` by ``jaxtoss.config``); ``solve_part`` takes the solver's
``ShootingConfig`` as ``config=``.

References:
  M. Bombile, A. Billard, Sec. 4.1.2 (the training set: reach 0.05-2.5 m, cone 5 pi / 12 about
  the throwing direction, eta in [0, 0.3]).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import pathlib
from collections.abc import Callable, Mapping, Sequence
from typing import NamedTuple

import numpy as np

from jaxtoss.flight.sector import RADIAL_SAMPLINGS, sample_sector
from jaxtoss.flight.shooting import ShootingConfig, min_speed_release
from jaxtoss.resources import read_npz, write_npz

__all__ = [
    "CHUNK_SIZE",
    "FIELDS",
    "FORMAT",
    "PART_FORMAT",
    "VERSION",
    "Domain",
    "ShootingDataset",
    "config_tag",
    "converged_rows",
    "merge",
    "part_path",
    "read",
    "read_part",
    "solve_part",
    "validate",
    "write",
    "write_part",
]

FORMAT = "jaxtoss.shooting_dataset"
"""The ``format`` entry of a dataset file's meta."""

PART_FORMAT = "jaxtoss.shooting_dataset_part"
"""The ``format`` entry of a per-eta part file's meta."""

VERSION = 1
"""Version of the dataset and part formats written here."""

FIELDS = ("velocity", "speed", "angle", "flight_time", "converged", "landing_error",
          "iterations")
"""The per-eta solution arrays (fields of ``ShootingResult``) of a dataset and of a part."""

CHUNK_SIZE = 65536
"""Points per ``min_speed_release`` call of ``solve_part`` (the largest padding bucket of
``jaxtoss._checks.bucket_size`` below which batches are padded to powers of two)."""

_TAG_LENGTH = 10
"""Hex digits of the configuration hash in part names."""

_WHAT = "shooting dataset"
_PART_WHAT = "shooting dataset part"


@dataclasses.dataclass(frozen=True)
class Domain:
    """What a shooting dataset samples: landing points in a sector, a range of eta (hashable
    settings; the one source of these defaults, served to Hydra as group ``domain``).

    Attributes:
      reach: ``(low, high)`` distance of the landing point from the release point (m).
      cone_half_angle: landing directions lie within this angle of +x (rad).
      eta_range: ``(low, high)`` drag parameter (1/m); the dataset's eta values are evenly
        spaced over it (``etas``).
      radial: one of ``jaxtoss.flight.sector.RADIAL_SAMPLINGS``: ``"uniform"`` in reach
        (even coverage of short tosses) or ``"volume"``.

    Raises:
      ValueError: a value out of range, naming the field.
    """

    reach: tuple[float, float] = (0.05, 2.5)
    cone_half_angle: float = 5.0 * math.pi / 12.0
    eta_range: tuple[float, float] = (0.0, 0.3)
    radial: str = "uniform"

    def __post_init__(self):
        for name in ("reach", "eta_range"):
            value = tuple(float(a) for a in getattr(self, name))
            if len(value) != 2 or not (math.isfinite(value[1]) and 0.0 <= value[0] <= value[1]):
                raise ValueError(f"{name}: expected (low, high) with 0 <= low <= high, got "
                                 f"{getattr(self, name)!r}")
            object.__setattr__(self, name, value)
        cone = float(self.cone_half_angle)
        if not 0.0 <= cone <= math.pi:
            raise ValueError(f"cone_half_angle: expected an angle in [0, pi], got {cone!r}")
        object.__setattr__(self, "cone_half_angle", cone)
        if self.radial not in RADIAL_SAMPLINGS:
            raise ValueError(f"radial: expected one of {RADIAL_SAMPLINGS}, got {self.radial!r}")

    def sample(self, key, n: int, dtype=None):
        """(n, 3) landing points drawn from a JAX PRNG key (``sector.sample_sector``)."""
        return sample_sector(key, n, self.reach, self.cone_half_angle, radial=self.radial,
                             dtype=dtype)

    def etas(self, count: int) -> np.ndarray:
        """(count,) float64 values of eta evenly spaced over ``eta_range`` (ends included)."""
        if not (isinstance(count, int | np.integer) and count >= 1):
            raise ValueError(f"count: expected an int >= 1, got {count!r}")
        return np.linspace(self.eta_range[0], self.eta_range[1], int(count))

    def as_dict(self) -> dict:
        """The domain as JSON-serialisable values (what a dataset's meta stores)."""
        return {"reach": list(self.reach), "cone_half_angle": self.cone_half_angle,
                "eta_range": list(self.eta_range), "radial": self.radial}


class ShootingDataset(NamedTuple):
    """A shooting dataset in memory (numpy arrays; see the module docstring for the file).

    Attributes:
      positions: (N, 3) relative landing points (m).
      eta: (E,) drag parameters (1/m).
      velocity: (E, N, 3) release velocities (m/s).
      speed, angle, flight_time, landing_error: (E, N).
      converged: (E, N) bool.
      iterations: (E, N) int.
      domain: the ``Domain`` sampled, or None when the file does not say.
      config: YAML text of the generating configuration ("" if none).
    """

    positions: np.ndarray
    eta: np.ndarray
    velocity: np.ndarray
    speed: np.ndarray
    angle: np.ndarray
    flight_time: np.ndarray
    converged: np.ndarray
    landing_error: np.ndarray
    iterations: np.ndarray
    domain: Domain | None = None
    config: str = ""


# --------------------------------------------------------------------------------------------
# Files


def config_tag(config_text: str) -> str:
    """Short hash of a configuration's text: parts made with other settings are not reused."""
    return hashlib.sha1(config_text.encode()).hexdigest()[:_TAG_LENGTH]


def part_path(out_dir: str | os.PathLike, index: int, tag: str) -> pathlib.Path:
    """Path of the part of the ``index``-th eta value made with configuration ``tag``."""
    return pathlib.Path(out_dir) / f"eta_{int(index):03d}_{tag}.npz"


def write_part(path: str | os.PathLike, eta: float, tag: str,
               solution: Mapping[str, np.ndarray]) -> pathlib.Path:
    """Write one eta value's solutions (``FIELDS`` arrays over the N positions).

    Raises:
      ValueError: a field is missing or the fields disagree on N.
    """
    missing = [k for k in FIELDS if k not in solution]
    if missing:
        raise ValueError(f"solution: missing field(s) {missing}")
    n = int(np.shape(solution["speed"])[0])
    _check_fields(f"{_PART_WHAT} {str(path)!r}", {k: np.asarray(solution[k]) for k in FIELDS},
                  (n,))
    meta = {"format": PART_FORMAT, "version": VERSION, "eta": float(eta), "tag": tag,
            "n_positions": n}
    return write_npz(path, {"meta": json.dumps(meta, sort_keys=True),
                            **{k: solution[k] for k in FIELDS}})


def read_part(path: str | os.PathLike, *, eta: float, tag: str,
              n_positions: int) -> dict[str, np.ndarray]:
    """One eta value's solutions from a part written by ``write_part``.

    Raises:
      FileNotFoundError: no such file.
      ValueError: not a readable part, or one made for another eta, configuration or size
        (the message names the file and what differs).
    """
    arrays = read_npz(path, ("meta", *FIELDS), _PART_WHAT)
    where = f"{_PART_WHAT} file {str(path)!r}"
    meta = _meta(arrays.pop("meta"), PART_FORMAT, where)
    for key, want in (("tag", tag), ("n_positions", int(n_positions))):
        if meta.get(key) != want:
            raise ValueError(f"{where}: made with {key} {meta.get(key)!r}, expected {want!r}")
    if not math.isclose(float(meta.get("eta", math.nan)), float(eta), rel_tol=1e-12,
                        abs_tol=1e-15):
        raise ValueError(f"{where}: made for eta {meta.get('eta')!r}, expected {float(eta)!r}")
    _check_fields(where, arrays, (int(n_positions),))
    return arrays


def solve_part(positions, eta: float, *, config: ShootingConfig | None = None,
               chunk_size: int = CHUNK_SIZE,
               progress: Callable[[int], None] | None = None,
               devices=None) -> dict[str, np.ndarray]:
    """Minimum-speed solutions of all positions for one eta, ``chunk_size`` per call.

    Args:
      positions: (N, 3) relative landing points; their dtype is the solve's.
      eta: the drag parameter (1/m).
      config: the solver's settings; None: ``ShootingConfig()``.
      chunk_size: points per ``min_speed_release`` call.
      progress: called with the number of positions solved after every chunk.
      devices: split each chunk over these devices (``min_speed_release``).

    Returns:
      The ``FIELDS`` arrays (numpy), leading dimension N.
    """
    config = ShootingConfig() if config is None else config
    positions = np.asarray(positions)
    n, chunk = len(positions), int(chunk_size)
    if chunk < 1:
        raise ValueError(f"chunk_size: expected an int >= 1, got {chunk_size!r}")
    parts = {k: [] for k in FIELDS}
    for s in range(0, n, chunk):
        x = positions[s:s + chunk]
        res = min_speed_release(x, np.full(len(x), eta, positions.dtype), config=config,
                                devices=devices)
        for k in FIELDS:
            parts[k].append(np.asarray(getattr(res, k)))
        if progress is not None:
            progress(s + len(x))
    return {k: np.concatenate(v) for k, v in parts.items()}


def merge(positions, etas, solutions: Sequence[Mapping[str, np.ndarray]], *,
          domain: Domain | None = None, config: str = "") -> ShootingDataset:
    """A dataset from the positions, the eta values and one solution (part) per eta value.

    Raises:
      ValueError: the parts do not match the positions or the eta values (see ``validate``).
    """
    etas = np.asarray(etas, dtype=float)
    if len(solutions) != len(etas):
        raise ValueError(f"solutions: {len(solutions)} part(s) for {len(etas)} eta value(s)")
    stacked = {k: np.stack([np.asarray(s[k]) for s in solutions]) for k in FIELDS}
    ds = ShootingDataset(np.asarray(positions), etas, domain=domain, config=config, **stacked)
    validate(ds)
    return ds


def write(path: str | os.PathLike, dataset: ShootingDataset) -> pathlib.Path:
    """Write a dataset (validated first). Returns the path written."""
    validate(dataset, str(path))
    meta = {"format": FORMAT, "version": VERSION,
            "domain": dataset.domain.as_dict() if dataset.domain is not None else None}
    arrays = {"meta": json.dumps(meta, sort_keys=True), "positions": dataset.positions,
              "eta": dataset.eta, "config": dataset.config,
              **{k: getattr(dataset, k) for k in FIELDS}}
    return write_npz(path, arrays)


def read(path: str | os.PathLike) -> ShootingDataset:
    """Read and validate a dataset written by ``write`` (or by the app before ``meta``).

    Raises:
      FileNotFoundError: no such file.
      ValueError: not a readable ``.npz``, a missing key, or inconsistent contents; the
        message names the file and what is wrong.
    """
    path = pathlib.Path(path)
    where = f"{_WHAT} file {str(path)!r}"
    arrays = read_npz(path, ("positions", "eta", *FIELDS), _WHAT)
    with np.load(path, allow_pickle=False) as f:
        extra = {k: np.asarray(f[k]) for k in ("meta", "config") if k in f.files}
    config = str(extra["config"]) if "config" in extra else ""
    if "meta" in extra:
        meta = _meta(extra["meta"], FORMAT, where)
        domain = _domain(meta.get("domain"), where)
    else:  # written before the meta entry: the domain, if any, from the app's YAML
        domain = _legacy_domain(config, arrays["eta"])
    ds = ShootingDataset(domain=domain, config=config, **arrays)
    validate(ds, str(path))
    return ds


def validate(dataset: ShootingDataset, name: str = "") -> None:
    """Check shapes, dtypes and values of a dataset.

    Raises:
      ValueError: naming the file (``name``) and the offending array.
    """
    where = f"{_WHAT} file {name!r}" if name else _WHAT
    pos, eta = np.asarray(dataset.positions), np.asarray(dataset.eta)
    if pos.ndim != 2 or pos.shape[1] != 3 or len(pos) < 1:
        raise ValueError(f"{where}: positions has shape {pos.shape}, expected (N, 3), N >= 1")
    if eta.ndim != 1 or len(eta) < 1:
        raise ValueError(f"{where}: eta has shape {eta.shape}, expected (E,), E >= 1")
    for key, a in (("positions", pos), ("eta", eta)):
        if not np.issubdtype(a.dtype, np.floating) or not np.all(np.isfinite(a)):
            raise ValueError(f"{where}: {key} must be finite floating-point values")
    if np.any(eta < 0):
        raise ValueError(f"{where}: eta must be >= 0")
    _check_fields(where, {k: np.asarray(getattr(dataset, k)) for k in FIELDS},
                  (len(eta), len(pos)))


def converged_rows(dataset: ShootingDataset, index=None, dtype=None):
    """The converged (landing point, eta, velocity) rows of the positions ``index``.

    Args:
      dataset: the dataset.
      index: (M,) position indices (e.g. a train/held-out split); None: all positions.
      dtype: of the result; None: that of the positions.

    Returns:
      ``(relative_landing (R, 3), eta (R,), velocity (R, 3))``, eta-major order, R the
      converged rows among ``E x M``.
    """
    index = np.arange(len(dataset.positions)) if index is None else np.asarray(index)
    dtype = dataset.positions.dtype if dtype is None else dtype
    e = len(dataset.eta)
    x = np.broadcast_to(dataset.positions[index], (e, len(index), 3))
    eta = np.broadcast_to(dataset.eta[:, None], (e, len(index)))
    ok = dataset.converged[:, index]
    return (x[ok].astype(dtype), eta[ok].astype(dtype),
            dataset.velocity[:, index][ok].astype(dtype))


# --------------------------------------------------------------------------------------------
# Helpers


def _meta(raw, fmt: str, where: str) -> dict:
    try:
        meta = json.loads(str(raw))
    except ValueError as err:
        raise ValueError(f"{where}: bad meta entry ({err})") from None
    meta = meta if isinstance(meta, dict) else {}
    if meta.get("format") != fmt:
        raise ValueError(f"{where}: format is {meta.get('format')!r}, expected {fmt!r}")
    if meta.get("version") != VERSION:
        raise ValueError(f"{where}: version {meta.get('version')!r}, this jaxtoss reads "
                         f"{VERSION}")
    return meta


def _domain(node, where: str) -> Domain | None:
    if node is None:
        return None
    try:
        return Domain(**node)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{where}: bad domain in meta ({err})") from None


def _legacy_domain(config: str, eta) -> Domain | None:
    """The domain named by the YAML config of a file written before ``meta``, if complete."""
    if not config:
        return None
    import yaml

    try:
        cfg = yaml.safe_load(config)
        return Domain(reach=tuple(cfg["reach"]), cone_half_angle=cfg["cone_half_angle"],
                      eta_range=(float(np.min(eta)), float(np.max(eta))),
                      radial=cfg.get("radial_sampling", "uniform"))
    except (yaml.YAMLError, KeyError, TypeError, ValueError):
        return None


def _check_fields(where: str, fields: Mapping[str, np.ndarray], lead: tuple[int, ...]) -> None:
    """Shapes and dtypes of the ``FIELDS`` arrays with leading shape ``lead``; converged
    solutions must be finite."""
    for key in FIELDS:
        a = fields[key]
        want = lead + ((3,) if key == "velocity" else ())
        if a.shape != want:
            raise ValueError(f"{where}: {key} has shape {a.shape}, expected {want}")
        kind = (np.bool_ if key == "converged" else np.integer if key == "iterations"
                else np.floating)
        if not np.issubdtype(a.dtype, kind):
            raise ValueError(f"{where}: {key} has dtype {a.dtype}, expected {kind.__name__}")
    ok = fields["converged"]
    for key in ("velocity", "speed", "flight_time", "landing_error"):
        if not np.all(np.isfinite(fields[key][ok])):
            raise ValueError(f"{where}: {key} has non-finite values in converged rows")
