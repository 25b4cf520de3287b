"""Training and held-out evaluation of the inverse throwing map (Sec. 4.1.2, Eq. 8, 9).

``train`` fits a ``ThrowingMap`` (``jaxtoss.learning.throwing_map_model``) to minimum-speed
shooting solutions (``jaxtoss.flight.shooting``, stored as ``jaxtoss.flight.dataset``
describes): the GMR inputs and outputs (``jaxtoss.learning.throwing_features``) are
standardised (training mean and standard deviation) before EM and BIC selection
(``jaxtoss.learning.em``). ``landing_errors``, ``predict_chunked``, ``metrics`` and
``evaluate`` measure a map against exact solutions, rolling releases out with the exact model
of Eq. 8 (``jaxtoss.flight.projectile.landing``).

Conventions (``docs/conventions.md``): every function here takes one data set. Settings are
keyword arguments whose defaults are the named constants of this module (``train``'s EM
settings are a ``mixture.EMConfig``), so the app's YAML repeats none of them. Where a target
is not reached (``landing_errors``), the value is ``inf``, never NaN.

References:
  M. Bombile, A. Billard, "Bimanual dynamic grabbing and tossing of objects onto a moving
  target", Sec. 4.1.2 (the GMM of Eq. 9 / 43, fitted by EM), Eq. 8 (the rollout).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from jaxtoss._checks import check_array
from jaxtoss.flight.projectile import DEFAULT_MAX_TIME, DEFAULT_STEP, landing
from jaxtoss.learning import mixture
from jaxtoss.learning.throwing_features import (
    _as_arrays,
    _check_parameterisation,
    features,
    targets,
)
from jaxtoss.learning.throwing_map_model import ThrowingMap
from jaxtoss.learning.throwing_map_queries import _predict

__all__ = [
    "DEFAULT_N_COMPONENTS",
    "DEFAULT_PARAMETERISATION",
    "EVAL_CHUNK_SIZE",
    "evaluate",
    "landing_errors",
    "metrics",
    "predict_chunked",
    "train",
]

DEFAULT_PARAMETERISATION = "similarity"
"""``train``'s parameterisation (the shipped model's; ``docs/throwing_map.md`` says why)."""

DEFAULT_N_COMPONENTS = 40
"""``train``'s number of Gaussian components K when none is given."""

EVAL_CHUNK_SIZE = 65536
"""Rows per jitted call of ``landing_errors``, ``predict_chunked`` and ``evaluate``."""


# --------------------------------------------------------------------------------------------
# Training and evaluation


def train(relative_landing, eta, velocity, key, *,
          parameterisation: str = DEFAULT_PARAMETERISATION,
          n_components: int | Sequence[int] = DEFAULT_N_COMPONENTS, eta_range=None,
          reach_range=None, cone_half_angle=None, info=None,
          em: mixture.EMConfig | None = None,
          devices=None) -> tuple[ThrowingMap, mixture.BICResult]:
    """Fit a throwing map to minimum-speed solutions (EM on standardised GMR data).

    One data set (not batched).

    Args:
      relative_landing: (M, 3) landing points relative to the release point (m).
      eta: (M,) drag parameter of each row (1/m).
      velocity: (M, 3) minimum-speed release velocities (m/s).
      key: PRNG key of EM's k-means++ seeding.
      parameterisation: one of ``PARAMETERISATIONS``.
      n_components: K, or a sequence of K tried by ``mixture.select_bic`` (lowest BIC kept).
      eta_range, reach_range: trained domain ``(low, high)``; default: the data's range.
      cone_half_angle: trained cone about +x (rad); default: the data's widest direction.
      info: dict stored in the model (training configuration, metrics).
      em: EM settings of ``mixture.select_bic``; None: ``mixture.EMConfig()``.
      devices: split every EM fit's data over these devices (``mixture.fit``); None: the
        default device.

    Returns:
      ``(ThrowingMap, mixture.BICResult)``.
    """
    _check_parameterisation(parameterisation)
    check_array("relative_landing", relative_landing, last_dims=(3,))
    check_array("eta", eta)
    check_array("velocity", velocity, last_dims=(3,))
    x = np.asarray(relative_landing)
    e = np.asarray(eta)
    f = np.asarray(features(parameterisation, x, e))
    t = np.asarray(targets(parameterisation, x, e, velocity))
    data = np.concatenate([f, t], axis=-1)
    loc, scale = data.mean(axis=0), data.std(axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    std = ((data - loc) / scale).astype(x.dtype)
    cands = (n_components,) if isinstance(n_components, int | np.integer) else n_components
    gmm, res = mixture.select_bic(std, cands, key, config=em, devices=devices)
    d_in = f.shape[-1]
    rho = np.linalg.norm(x, axis=-1)
    if eta_range is None:
        eta_range = (float(e.min()), float(e.max()))
    if reach_range is None:
        reach_range = (float(rho.min()), float(rho.max()))
    if cone_half_angle is None:
        cone_half_angle = float(np.max(np.arccos(np.clip(x[:, 0] / rho, -1, 1))))
    scaling = (loc[:d_in], scale[:d_in], loc[d_in:], scale[d_in:])
    tm = ThrowingMap.from_gmm(gmm, parameterisation, scaling, eta_range=eta_range,
                              reach_range=reach_range, cone_half_angle=cone_half_angle,
                              info=info)
    return tm, res


def landing_errors(relative_landing, eta, velocity, *, chunk_size=EVAL_CHUNK_SIZE,
                   step=DEFAULT_STEP, max_time=DEFAULT_MAX_TIME) -> tuple[np.ndarray, np.ndarray]:
    """Landing error of releases from the origin onto the target's plane (exact model, Eq. 8).

    One data set (rows, not batched), in chunks.

    Args:
      relative_landing: (M, 3) targets (m). eta: (M,) drag parameter. velocity: (M, 3).
      chunk_size: rows per call of ``projectile.landing``.

    Returns:
      ``(error (M, 3) landing point minus target, inf where the plane is not reached;
      distance (M,))``.
    """
    x = np.asarray(relative_landing)
    e = np.broadcast_to(np.asarray(eta), x.shape[:1])
    v = np.asarray(velocity)
    out = []
    for s in range(0, len(x), chunk_size):
        sl = slice(s, s + chunk_size)
        lnd = landing(np.zeros_like(x[sl]), v[sl], e[sl], x[sl, 2], step=step, max_time=max_time)
        out.append(np.where(np.asarray(lnd.reached)[:, None], np.asarray(lnd.position) - x[sl],
                            np.inf))
    err = np.concatenate(out) if out else np.zeros((0, 3))
    return err, np.linalg.norm(err, axis=-1)


def predict_chunked(tm: ThrowingMap, relative_landing, eta, *,
                    chunk_size: int = EVAL_CHUNK_SIZE):
    """``tm.predict`` without domain checks, in chunks (for large evaluation sets).

    One data set (rows, not batched).

    Args:
      tm: the map. relative_landing: (M, 3). eta: (M,). chunk_size: rows per jitted call.

    Returns:
      (M, 3) numpy array of predicted velocities.
    """
    x = np.asarray(relative_landing)
    e = np.broadcast_to(np.asarray(eta), x.shape[:1])
    out = [np.asarray(_predict(tm, *_as_arrays(x[s:s + chunk_size], e[s:s + chunk_size])))
           for s in range(0, len(x), chunk_size)]
    return np.concatenate(out) if out else np.zeros((0, 3), x.dtype)


def metrics(predicted, velocity, landing_distance=None) -> dict:
    """Accuracy summary of predicted against exact release velocities.

    One data set (rows, not batched).

    Args:
      predicted: (M, 3) predicted velocities (m/s).
      velocity: (M, 3) exact minimum-speed velocities (m/s).
      landing_distance: (M,) optional landing distances of the predicted releases (m; inf
        where the plane is not reached), from ``landing_errors``.

    Returns:
      dict with ``n``, ``velocity_rmse`` (RMS of the error norm, m/s), ``velocity_rmse_xyz``,
      ``velocity_error_p99``, ``velocity_error_max``, ``relative_speed_error_max``; with
      ``landing_distance`` also ``landing_within_0.05``, ``landing_within_0.10``,
      ``landing_error_p50/p90/p99/p999``, ``landing_error_max`` (m) and ``landing_unreached``
      (fraction).
    """
    pred, v = np.asarray(predicted), np.asarray(velocity)
    dv = pred - v
    norm = np.linalg.norm(dv, axis=-1)
    out = {
        "n": len(v),
        "velocity_rmse": float(np.sqrt(np.mean(norm**2))),
        "velocity_rmse_xyz": [float(a) for a in np.sqrt(np.mean(dv**2, axis=0))],
        "velocity_error_p99": float(np.percentile(norm, 99)),
        "velocity_error_max": float(norm.max()),
        "relative_speed_error_max": float(np.max(np.abs(
            np.linalg.norm(pred, axis=-1) / np.linalg.norm(v, axis=-1) - 1))),
    }
    if landing_distance is not None:
        d = np.asarray(landing_distance)
        out.update({
            "landing_within_0.05": float(np.mean(d <= 0.05)),
            "landing_within_0.10": float(np.mean(d <= 0.10)),
            # "higher": an order statistic, so that unreached (inf) rows give inf, not NaN.
            **{f"landing_error_p{n}": float(np.percentile(d, q, method="higher"))
               for n, q in (("50", 50), ("90", 90), ("99", 99), ("999", 99.9))},
            "landing_error_max": float(np.max(d)),
            "landing_unreached": float(np.mean(~np.isfinite(d))),
        })
    return out


def evaluate(tm: ThrowingMap, relative_landing, eta, velocity, *, landing: bool = True,
             chunk_size: int = EVAL_CHUNK_SIZE) -> dict:
    """Held-out metrics of a map against exact minimum-speed solutions.

    One data set (rows, not batched).

    Args:
      tm: the map.
      relative_landing: (M, 3) landing points (m).
      eta: (M,) drag parameter (1/m).
      velocity: (M, 3) exact minimum-speed release velocities (m/s).
      landing: also roll the predicted releases out with the exact model (``landing_errors``).
      chunk_size: rows per jitted call.

    Returns:
      The dict of ``metrics``.
    """
    pred = predict_chunked(tm, relative_landing, eta, chunk_size=chunk_size)
    d = (landing_errors(relative_landing, eta, pred, chunk_size=chunk_size)[1] if landing
         else None)
    return metrics(pred, velocity, d)
