"""Learned inverse throwing map (Sec. 4.1, Eq. 9-12, 43-51): landing point and eta -> velocity.

``ThrowingMap`` predicts the minimum-speed release velocity ``v_r(x_bar, eta)`` (Eq. 9 / 43) for
a landing point ``x_bar`` relative to the release point, and its Jacobian ``dv_r / dx_bar``
(the ``J_vr`` of Eq. 11; Appendix 9.1). It is a Gaussian mixture regression (GMR,
``jaxtoss.learning.mixture``) trained on minimum-speed shooting solutions
(``jaxtoss.flight.shooting``, stored as ``jaxtoss.flight.dataset`` describes).

Three parameterisations of the regression are implemented (``PARAMETERISATIONS``); the
comparison is in ``docs/throwing_map.md``:

* ``"cartesian"``: the paper's model, GMR input ``(x, y, z, eta)``, output ``(v_x, v_y, v_z)``.
* ``"planar"``: the planar reduction of Fig. 4, input ``(r, z, eta)`` with
  ``r = |(x, y)|``, output ``(theta, speed)``; the velocity is rebuilt in 3-D with the azimuth
  ``phi = atan2(y, x)``: ``v = speed (cos theta cos phi, cos theta sin phi, sin theta)``.
* ``"similarity"`` (the shipped model): the planar reduction with the scaling of Eq. 8.
  Writing lengths in units of the reach ``rho = |x_bar|`` and times in units of
  ``sqrt(rho / g)`` turns Eq. 8 into ``dv'/dt' = -e_z - (eta rho) |v'| v'``: the
  dimensionless minimum-speed solution depends only on the elevation
  ``alpha = atan2(z, r)`` and the drag number ``s = eta rho``. The GMR input is therefore
  ``(alpha, s)`` (two dimensions instead of three or four) and the outputs are the corrections
  to the drag-free optimum of Eq. 12, which in these variables reads
  ``speed^2 = g (rho + z)`` and ``theta = pi / 4 + alpha / 2``::

      u     = log(speed^2 / (g (rho + z)))          (0 without drag)
      delta = theta - (pi / 4 + alpha / 2)          (0 without drag)

  Both are smooth, small, and vanish on the line ``s = 0``; the release velocity is rebuilt
  from them exactly (azimuth as in ``"planar"``).

In every case the GMR inputs and outputs are standardised (training mean and standard
deviation) before EM, and the GMR Jacobian (closed form, Eq. 44-51) is chained with the
autodiff Jacobians of the (exact) coordinate changes. The query kernels and ``refine`` trace
their products at ``HIGHEST`` precision (``jaxtoss._precision``), whatever the caller set.

Domain: ``in_domain`` holds where inputs are finite, eta lies in ``eta_range``, the reach in
``reach_range`` and the direction within ``cone_half_angle`` of +x (tolerance ``DOMAIN_TOL``
relative). Jitted code gets values everywhere plus the flag (``query``); the eager helpers
(``predict``, ``jacobian``, ``predict_and_jacobian`` called with concrete arrays) raise
``ValueError`` naming the offending argument. We do not add an input-likelihood test: in the
similarity variables the training data cover the whole rectangle
``alpha in [-cone, cone]`` x ``s in [0, eta_max rho_max]`` that the explicit checks admit.

``refine`` corrects a velocity by Newton steps on the landing error through the differentiable
rollout ``jaxtoss.flight.projectile.landing`` (least-norm update of the full velocity), so that the
release lands within 1 mm.

Conventions (``docs/conventions.md``): the queries (``predict``, ``jacobian``,
``predict_and_jacobian``, ``query``, ``in_domain``), ``features``, ``targets`` and ``refine``
broadcast over leading batch dimensions through ``jaxtoss._batching.broadcast_apply`` over
single-point kernels; ``train``, ``evaluate`` and friends take one data set. Settings are
keyword arguments whose defaults are the named constants of this module (``train``'s EM
settings are a ``mixture.EMConfig``), so the app's YAML repeats none of them. Where a query
does not exist (non-finite input to ``query``) or a target is not reached (``landing_errors``,
``refine``), the value is ``inf``, never NaN; the flags say which.

References:
  M. Bombile, A. Billard, "Bimanual dynamic grabbing and tossing of objects onto a moving
  target", Sec. 4.1 (Eq. 9-12, Fig. 4), Eq. 43 (eta-parameterised GMR), Appendix 9.1 (Eq. 44-51).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import pathlib
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxtoss._batching import broadcast_apply
from jaxtoss._checks import check_array, is_traced
from jaxtoss._precision import highest_precision
from jaxtoss.flight.projectile import DEFAULT_MAX_TIME, DEFAULT_STEP, GRAVITY, landing
from jaxtoss.learning import mixture
from jaxtoss.resources import read_npz, write_npz

__all__ = [
    "DEFAULT_N_COMPONENTS",
    "DEFAULT_PARAMETERISATION",
    "DOMAIN_TOL",
    "EVAL_CHUNK_SIZE",
    "PARAMETERISATIONS",
    "REFINE_MAX_ITERATIONS",
    "REFINE_TOL",
    "RefineResult",
    "ThrowingMap",
    "evaluate",
    "features",
    "landing_errors",
    "metrics",
    "predict_chunked",
    "refine",
    "targets",
    "train",
]

PARAMETERISATIONS = ("similarity", "planar", "cartesian")
"""GMR parameterisations: see the module docstring."""

DEFAULT_PARAMETERISATION = "similarity"
"""``train``'s parameterisation (the shipped model's; ``docs/throwing_map.md`` says why)."""

DEFAULT_N_COMPONENTS = 40
"""``train``'s number of Gaussian components K when none is given."""

DOMAIN_TOL = 1e-6
"""Relative tolerance of the domain checks (eta, reach, cone)."""

EVAL_CHUNK_SIZE = 65536
"""Rows per jitted call of ``landing_errors``, ``predict_chunked`` and ``evaluate``."""

REFINE_MAX_ITERATIONS = 3
"""``refine``'s default budget of Newton steps (each one rollout with 2 or 3 tangents)."""

REFINE_TOL = 1e-3
"""``refine``'s default landing error (m) below which a release counts as converged."""

_TINY = 1e-30
"""Floor of squared lengths under a square root or in a denominator (finite at the origin)."""

_MIN_LOG_WEIGHT = -80.0
"""Floor of a component's log-weight relative to the largest log-normaliser in the fused GMR
sums: a query far from every component (out of domain) stays finite instead of 0 / 0."""

_REFINE_REG = 1e-12
"""Relative Tikhonov term of ``refine``'s 2 x 2 solves (singular Jacobians stay solvable)."""

_REFINE_LIFT = 0.03
"""A velocity below the target plane gets ``v_z`` raised by this fraction of its speed ..."""

_REFINE_LIFT_MARGIN = 1.05
"""... and to at least this factor times the drag-free vertical speed that reaches the plane."""

_REFINE_BACKTRACK = 0.5
"""A rejected Newton step halves the next one."""

_FORMAT = "jaxtoss.throwing_map"  # the file format's name (kept when the module moved)
_VERSION = 1
_ARRAY_KEYS = ("in_loc", "in_scale", "out_loc", "out_scale")
_N_IN = {"similarity": 2, "planar": 3, "cartesian": 4}
_N_OUT = {"similarity": 2, "planar": 2, "cartesian": 3}


# --------------------------------------------------------------------------------------------
# Coordinate changes (one point; vmapped at the edge)


def _safe_sqrt(a, floor=_TINY):
    return jnp.sqrt(jnp.maximum(a, floor))


def _polar(x):
    """x: (3,) -> (rho, r, z, alpha, phi), finite for every finite x."""
    r = _safe_sqrt(x[0] ** 2 + x[1] ** 2)
    rho = _safe_sqrt(x[0] ** 2 + x[1] ** 2 + x[2] ** 2)
    return rho, r, x[2], jnp.arctan2(x[2], r), jnp.arctan2(x[1], x[0])


def _features_one(parameterisation, x, eta):
    """x: (3,), eta: () -> (D_in,) raw GMR input."""
    rho, r, z, alpha, _ = _polar(x)
    if parameterisation == "similarity":
        return jnp.stack([alpha, eta * rho])
    if parameterisation == "planar":
        return jnp.stack([r, z, eta])
    return jnp.concatenate([x, eta[None]])


def _targets_one(parameterisation, x, eta, v):
    """x: (3,), eta: (), v: (3,) release velocity -> (D_out,) raw GMR output."""
    if parameterisation == "cartesian":
        return v
    speed = jnp.linalg.norm(v)
    theta = jnp.arctan2(v[2], jnp.hypot(v[0], v[1]))
    if parameterisation == "planar":
        return jnp.stack([theta, speed])
    rho, _, z, alpha, _ = _polar(x)
    u = jnp.log(speed**2 / (GRAVITY * (rho + z)))
    return jnp.stack([u, theta - (0.25 * math.pi + 0.5 * alpha)])


def _decode_one(parameterisation, x, y):
    """x: (3,), y: (D_out,) raw GMR output -> (3,) release velocity."""
    if parameterisation == "cartesian":
        return y
    rho, _, z, alpha, phi = _polar(x)
    if parameterisation == "planar":
        theta, speed = y[0], y[1]
    else:
        speed = _safe_sqrt(GRAVITY * (rho + z)) * jnp.exp(0.5 * y[0])
        theta = 0.25 * math.pi + 0.5 * alpha + y[1]
    c = jnp.cos(theta)
    return speed * jnp.stack([c * jnp.cos(phi), c * jnp.sin(phi), jnp.sin(theta)])


def features(parameterisation: str, relative_landing, eta) -> jax.Array:
    """GMR input of a parameterisation.

    Broadcasts over leading batch dimensions.

    Args:
      parameterisation: one of ``PARAMETERISATIONS``.
      relative_landing: (..., 3) landing point relative to the release point (m).
      eta: (...,) drag parameter (1/m).

    Returns:
      (..., D_in) raw (unstandardised) GMR inputs.
    """
    _check_parameterisation(parameterisation)
    x, eta = _as_arrays(relative_landing, eta)
    kernel = jax.jit(functools.partial(_features_one, parameterisation))
    return broadcast_apply(kernel, (x, eta), (1, 0))


def targets(parameterisation: str, relative_landing, eta, velocity) -> jax.Array:
    """GMR output of a parameterisation (what the training data become).

    Broadcasts over leading batch dimensions.

    Args:
      parameterisation: one of ``PARAMETERISATIONS``.
      relative_landing: (..., 3) landing points (m).
      eta: (...,) drag parameter (1/m).
      velocity: (..., 3) minimum-speed release velocities (m/s).

    Returns:
      (..., D_out) raw GMR outputs.
    """
    _check_parameterisation(parameterisation)
    x, eta = _as_arrays(relative_landing, eta)
    kernel = jax.jit(functools.partial(_targets_one, parameterisation))
    return broadcast_apply(kernel, (x, eta, jnp.asarray(velocity, x.dtype)), (1, 0, 1),
                           fills=(_PAD_POINT, 0.0, _PAD_POINT))


# --------------------------------------------------------------------------------------------
# The model


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["gmr", "joint", "in_loc", "in_scale", "out_loc", "out_scale"],
    meta_fields=["parameterisation", "eta_range", "reach_range", "cone_half_angle", "info_json"],
)
@dataclasses.dataclass(frozen=True)
class ThrowingMap:
    """A trained inverse throwing map; a pytree (arrays are leaves, the rest is static).

    Attributes:
      gmr: the ``mixture.GMRModel`` over standardised inputs and outputs.
      joint: the fitted ``mixture.GMM`` it was conditioned from (kept for ``save``).
      in_loc: (D_in,) mean of the raw GMR inputs (training data).
      in_scale: (D_in,) standard deviation of the raw GMR inputs.
      out_loc: (D_out,) mean of the raw GMR outputs.
      out_scale: (D_out,) standard deviation of the raw GMR outputs.
      parameterisation: static, one of ``PARAMETERISATIONS``.
      eta_range: static ``(low, high)``, the trained range of eta (1/m).
      reach_range: static ``(low, high)``, the trained range of ``|x_bar|`` (m).
      cone_half_angle: static, trained directions lie within this angle of +x (rad).
      info_json: static JSON text: training configuration and held-out metrics.
    """

    gmr: mixture.GMRModel
    joint: mixture.GMM
    in_loc: jax.Array
    in_scale: jax.Array
    out_loc: jax.Array
    out_scale: jax.Array
    parameterisation: str
    eta_range: tuple[float, float]
    reach_range: tuple[float, float]
    cone_half_angle: float
    info_json: str = "{}"

    # ---- construction and files ------------------------------------------------------------

    @classmethod
    def from_gmm(cls, gmm: mixture.GMM, parameterisation: str, scaling, *, eta_range,
                 reach_range, cone_half_angle, info=None) -> ThrowingMap:
        """Build a map from a GMM over standardised ``[inputs, outputs]``.

        Args:
          gmm: GMM with D = D_in + D_out dimensions, inputs first.
          parameterisation: one of ``PARAMETERISATIONS``.
          scaling: ``(in_loc (D_in,), in_scale (D_in,), out_loc (D_out,), out_scale (D_out,))``.
          eta_range, reach_range: ``(low, high)`` of the trained domain.
          cone_half_angle: trained cone half angle about +x (rad).
          info: JSON-serialisable dict (training configuration, metrics).
        """
        _check_parameterisation(parameterisation)
        d_in, d_out = _N_IN[parameterisation], _N_OUT[parameterisation]
        if gmm.means.shape[-1] != d_in + d_out:
            raise ValueError(f"gmm: {parameterisation!r} needs D = {d_in + d_out}, "
                             f"got {gmm.means.shape[-1]}")
        dtype = gmm.means.dtype
        scaling = tuple(jnp.asarray(a, dtype) for a in scaling)
        for name, a, d in zip(_ARRAY_KEYS, scaling, (d_in, d_in, d_out, d_out), strict=True):
            if a.shape != (d,):
                raise ValueError(f"scaling: {name} must have shape ({d},), got {a.shape}")
        gmm = mixture.GMM(*(jnp.asarray(a) for a in gmm))
        return cls(mixture.condition(gmm, tuple(range(d_in))), gmm, *scaling,
                   parameterisation=parameterisation,
                   eta_range=(float(eta_range[0]), float(eta_range[1])),
                   reach_range=(float(reach_range[0]), float(reach_range[1])),
                   cone_half_angle=float(cone_half_angle),
                   info_json=json.dumps(info or {}, sort_keys=True))

    @classmethod
    def default(cls) -> ThrowingMap:
        """The model shipped in ``assets/throwing_map.npz`` (cached; float64 under x64)."""
        return _default(bool(jax.config.jax_enable_x64))

    @classmethod
    def load(cls, path: str | os.PathLike) -> ThrowingMap:
        """Read a map written by ``save``.

        Raises:
          FileNotFoundError: the file does not exist (the message names it).
          ValueError: not a readable ``.npz``, not a throwing-map file, missing or malformed
            entries, or an invalid GMM; the message names the file and what is wrong.
        """
        path = pathlib.Path(path)
        name = str(path)
        arrays = read_npz(path, ("meta",) + _ARRAY_KEYS, "throwing-map")
        meta_text = str(arrays.pop("meta"))
        try:
            meta = json.loads(meta_text)
            if meta.get("format") != _FORMAT:
                raise ValueError(f"format is {meta.get('format')!r}, expected {_FORMAT!r}")
            p = meta["parameterisation"]
            _check_parameterisation(p)
            eta_range = tuple(float(a) for a in meta["eta_range"])
            reach_range = tuple(float(a) for a in meta["reach_range"])
            cone = float(meta["cone_half_angle"])
            if len(eta_range) != 2 or len(reach_range) != 2 or not eta_range[0] <= eta_range[1]:
                raise ValueError("eta_range and reach_range must be (low, high)")
        except (ValueError, KeyError, TypeError) as err:
            raise ValueError(f"throwing-map file {name!r}: bad meta entry ({err!r})") from err
        gmm = mixture.load(path)  # validates the GMM; its errors name the file
        d_in, d_out = _N_IN[p], _N_OUT[p]
        for k, d in zip(_ARRAY_KEYS, (d_in, d_in, d_out, d_out), strict=True):
            a = arrays[k]
            if a.shape != (d,) or not np.all(np.isfinite(a)):
                raise ValueError(f"throwing-map file {name!r}: {k} must be {d} finite values, "
                                 f"got shape {a.shape}")
        if not (np.all(arrays["in_scale"] > 0) and np.all(arrays["out_scale"] > 0)):
            raise ValueError(f"throwing-map file {name!r}: scales must be positive")
        if gmm.means.shape[-1] != d_in + d_out:
            raise ValueError(f"throwing-map file {name!r}: GMM has D = {gmm.means.shape[-1]}, "
                             f"{p!r} needs {d_in + d_out}")
        scaling = tuple(arrays[k] for k in _ARRAY_KEYS)
        return cls.from_gmm(gmm, p, scaling, eta_range=eta_range, reach_range=reach_range,
                            cone_half_angle=cone, info=meta.get("info", {}))

    def save(self, path: str | os.PathLike) -> pathlib.Path:
        """Write the map to ``.npz`` (GMM, scaling, domain, info as JSON; atomically, through
        ``jaxtoss.resources.write_npz``). Returns the path."""
        meta = {"format": _FORMAT, "version": _VERSION, "parameterisation": self.parameterisation,
                "eta_range": list(self.eta_range), "reach_range": list(self.reach_range),
                "cone_half_angle": self.cone_half_angle, "info": self.info}
        gmm = self.gmm()
        return write_npz(path, {"weights": gmm.weights, "means": gmm.means,
                                "covariances": gmm.covariances, "meta": json.dumps(meta),
                                **{k: getattr(self, k) for k in _ARRAY_KEYS}})

    def gmm(self) -> mixture.GMM:
        """The joint GMM over standardised ``[inputs, outputs]`` (what ``save`` writes)."""
        return self.joint

    def astype(self, dtype) -> ThrowingMap:
        """The same map with every array cast to ``dtype``."""
        return jax.tree.map(lambda a: jnp.asarray(a, dtype), self)

    # ---- properties ------------------------------------------------------------------------

    @property
    def info(self) -> dict:
        """Training configuration and held-out metrics (parsed ``info_json``)."""
        return json.loads(self.info_json)

    @property
    def n_components(self) -> int:
        """Number of Gaussian components K."""
        return int(self.gmr.gain.shape[0])

    @property
    def dtype(self):
        """Floating dtype of the parameters."""
        return self.in_loc.dtype

    # ---- queries ---------------------------------------------------------------------------

    def eta_in_range(self, eta) -> jax.Array:
        """Whether eta lies in the trained ``eta_range`` (tolerance ``DOMAIN_TOL`` relative):
        the one eta-range check of jaxtoss (the release solver and the planner use it).

        Broadcasts over leading batch dimensions (elementwise); jit-compatible, never raises.

        Args:
          eta: (...,) drag parameter (1/m).

        Returns:
          (...,) bool, False for non-finite eta.
        """
        lo, hi = self.eta_range
        tol = DOMAIN_TOL * max(1.0, abs(hi))
        eta = jnp.asarray(eta)
        return jnp.isfinite(eta) & (eta >= lo - tol) & (eta <= hi + tol)

    def check_eta(self, eta) -> None:
        """Raise ``ValueError`` naming ``eta`` when it is non-finite or outside ``eta_range``
        (``eta_in_range``); a no-op on traced values."""
        if is_traced(eta):
            return
        check_array("eta", eta)
        if not np.all(np.asarray(self.eta_in_range(np.asarray(eta, dtype=float)))):
            e = np.asarray(eta, dtype=float)
            lo, hi = self.eta_range
            raise ValueError(f"eta: values must lie in the trained range [{lo:g}, {hi:g}] 1/m, "
                             f"got [{float(e.min()):.6g}, {float(e.max()):.6g}]")

    def in_domain(self, relative_landing, eta) -> jax.Array:
        """Whether queries lie in the trained domain (jit-compatible; never raises on values).

        Broadcasts over leading batch dimensions.

        Args:
          relative_landing: (..., 3) landing points relative to the release point (m).
          eta: (...,) drag parameter (1/m).

        Returns:
          (...,) bool: finite, eta in ``eta_range``, reach in ``reach_range`` and direction
          within ``cone_half_angle`` of +x (each with relative tolerance ``DOMAIN_TOL``).
        """
        x, e = _as_arrays(relative_landing, eta)
        return _in_domain(self, x, e)

    def check(self, relative_landing, eta) -> None:
        """Raise ``ValueError`` (naming the argument) for queries outside the trained domain.

        A no-op on traced values (inside jit use ``query`` or ``in_domain``).
        """
        if is_traced(relative_landing, eta):
            return
        check_array("relative_landing", relative_landing, last_dims=(3,))
        self.check_eta(eta)
        x = np.asarray(relative_landing, dtype=float)
        ok = np.asarray(self.in_domain(x, np.clip(np.asarray(eta, dtype=float),
                                                  *self.eta_range)))
        if not np.all(ok):
            bad = x.reshape(-1, 3)[~np.broadcast_to(ok, np.broadcast_shapes(
                ok.shape, x.shape[:-1])).reshape(-1)][0]
            raise ValueError(
                f"relative_landing: {int(np.size(ok) - np.count_nonzero(ok))} point(s) outside "
                f"the trained domain (reach in [{self.reach_range[0]:g}, "
                f"{self.reach_range[1]:g}] m, within {self.cone_half_angle:.6g} rad of +x), "
                f"e.g. {bad.tolist()}")

    def predict(self, relative_landing, eta) -> jax.Array:
        """Release velocity ``v_r(x_bar, eta)`` (Eq. 9 / 43).

        Broadcasts over leading batch dimensions.

        Args:
          relative_landing: (..., 3) landing point minus release point (m).
          eta: (...,) drag parameter (1/m); broadcasts against the leading shape.

        Returns:
          (..., 3) release velocity (m/s).

        Raises:
          ValueError: in eager mode, wrong shapes, non-finite values, eta out of
            ``eta_range`` or points out of the trained domain (under jit: no check; use
            ``query`` for the flag).
        """
        self.check(relative_landing, eta)
        x, e = _as_arrays(relative_landing, eta)
        return _predict(self, x, e)

    def jacobian(self, relative_landing, eta) -> jax.Array:
        """``dv_r / dx_bar`` (``J_vr`` of Eq. 11), shape (..., 3, 3); rows v, columns x_bar.

        Broadcasts over leading batch dimensions. Same arguments and errors as ``predict``.
        """
        return self.predict_and_jacobian(relative_landing, eta)[1]

    def predict_and_jacobian(self, relative_landing, eta) -> tuple[jax.Array, jax.Array]:
        """``(predict (..., 3), jacobian (..., 3, 3))`` in one pass (what an optimiser wants).

        Broadcasts over leading batch dimensions. The GMR Jacobian is the closed form of
        Eq. 44-51 (``mixture.regress_with_jacobian``), chained with the autodiff Jacobians of
        the coordinate changes. Same arguments and errors as ``predict``.
        """
        self.check(relative_landing, eta)
        x, e = _as_arrays(relative_landing, eta)
        return _predict_jac(self, x, e)

    def query(self, relative_landing, eta) -> tuple[jax.Array, jax.Array]:
        """``(velocity (..., 3), in_domain (...,))``; never raises on values (jit-friendly).

        Broadcasts over leading batch dimensions. Out of the domain the velocity is the
        model's extrapolation (finite); for non-finite input it is ``inf`` (no query exists).
        """
        check_array("relative_landing", relative_landing, last_dims=(3,), finite=False)
        x, e = _as_arrays(relative_landing, eta)
        return _query(self, x, e)


@functools.lru_cache(maxsize=2)
def _default(x64: bool) -> ThrowingMap:
    from jaxtoss.resources import asset_path

    return ThrowingMap.load(asset_path("throwing_map.npz"))


def _check_parameterisation(p):
    if p not in PARAMETERISATIONS:
        raise ValueError(f"parameterisation: expected one of {PARAMETERISATIONS}, got {p!r}")


def _as_arrays(relative_landing, eta):
    """The query's arrays in their common dtype: promotion of the inputs, at least float32."""
    x = jnp.asarray(relative_landing)
    e = jnp.asarray(eta)
    dtype = jnp.result_type(x, e, jnp.float32)
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.result_type(float)
    return x.astype(dtype), e.astype(dtype)


_PAD_POINT = (1.0, 0.0, 0.0)
"""A padding row's landing point (in the domain of every trained map: 1 m along +x)."""


# --------------------------------------------------------------------------------------------
# Kernels (one point, then vmapped)


def _dot_last(a, b):
    """``sum_j a[..., j] b[..., j]`` unrolled: elementwise only, so that it fuses (XLA:CPU)."""
    out = a[..., 0] * b[..., 0]
    for j in range(1, a.shape[-1]):
        out = out + a[..., j] * b[..., j]
    return out


def _matmul(a, b):
    """(m, n) @ (n, p) for tiny matrices, unrolled."""
    return _dot_last(a[:, None, :], jnp.swapaxes(b, 0, 1)[None, :, :])


@highest_precision
def _gmr_sums(g: mixture.GMRModel, x, with_jacobian: bool):
    """Normalised sums over the components at one point x (D_in,) for Eq. 9 and Eq. 44-51.

    Written for single-query latency: the small contractions are unrolled (elementwise), the
    softmax of Eq. 46 is folded into *one* weighted reduction over the K components of
    ``[1, mu^k, g^k, mu^k (g^k)^T + S^k]``; XLA:CPU then runs a handful of kernels instead of
    dozens (checked against ``mixture.regress_with_jacobian`` in the tests).
    """
    xc = x - g.center
    whiten = g.inputs.whiten  # (K, D_in, D_in)
    z = _dot_last(whiten, xc) - g.whitened_mean  # (K, D_in)
    logit = g.inputs.log_norm - 0.5 * _dot_last(z, z)  # log(alpha^k N^k), Eq. 46
    mu = _dot_last(g.gain, xc) + g.offset_at_center  # (K, D_out), c^k + S^k x (Eq. 44)
    k = mu.shape[0]
    cols = [jnp.ones_like(logit)[:, None], mu]
    if with_jacobian:
        grad = -_dot_last(jnp.swapaxes(whiten, -1, -2), z[:, None, :])  # -Sigma^-1 (x - mu)
        cols += [grad, (mu[:, :, None] * grad[:, None, :] + g.gain).reshape(k, -1)]
    # Shift by the largest log-normaliser (a constant, >= every logit) instead of the running
    # max, which would cost two more reductions; the floor keeps a query far from every
    # component (out of domain) finite instead of 0 / 0.
    w = jnp.exp(jnp.maximum(logit - jnp.max(g.inputs.log_norm), _MIN_LOG_WEIGHT))
    sums = jnp.sum(w[:, None] * jnp.concatenate(cols, axis=-1), axis=0)
    return sums[1:] / sums[0]


@highest_precision
def _gmr_value_jac(g: mixture.GMRModel, x):
    """Eq. 9 and its closed-form Jacobian (Eq. 44-51, log domain) at one point x (D_in,)."""
    d_out, d_in = g.gain.shape[-2:]
    s = _gmr_sums(g, x, True)
    value, h_grad = s[:d_out], s[d_out:d_out + d_in]
    # dh^k/dx = h^k (g^k - sum_j h^j g^j) (Eq. 47 divided through by D).
    jac = s[d_out + d_in:].reshape(d_out, d_in) - value[:, None] * h_grad[None, :]
    return value, jac


@highest_precision
def _predict_one(tm: ThrowingMap, x, eta):
    p = tm.parameterisation
    z = (_features_one(p, x, eta) - tm.in_loc) / tm.in_scale
    y = _gmr_sums(tm.gmr, z, False) * tm.out_scale + tm.out_loc
    return _decode_one(p, x, y)


@highest_precision
def _predict_jac_one(tm: ThrowingMap, x, eta):
    p = tm.parameterisation
    if p == "similarity":
        return _predict_jac_similarity(tm, x, eta)
    f, jf = _value_and_jacfwd(lambda x: _features_one(p, x, eta), x)
    y, jy = _gmr_value_jac(tm.gmr, (f - tm.in_loc) / tm.in_scale)
    y = y * tm.out_scale + tm.out_loc
    jy = jy * (tm.out_scale[:, None] / tm.in_scale[None, :])
    v, jdx = _value_and_jacfwd(lambda x: _decode_one(p, x, y), x)
    jdy = jax.jacfwd(lambda y: _decode_one(p, x, y))(y)
    return v, jdx + _matmul(jdy, _matmul(jy, jf))


@highest_precision
def _predict_jac_similarity(tm: ThrowingMap, x, eta):
    """``_predict_jac_one`` for "similarity" with the coordinate Jacobians written out.

    Same values as the generic path (autodiff of the coordinate changes; a test compares them),
    in fewer XLA kernels. With ``rho = |x|``, ``r = |(x, y)|``, ``alpha = atan2(z, r)``,
    ``phi = atan2(y, x)``, ``S = sqrt(g (rho + z)) exp(u / 2)``, ``theta = pi/4 + alpha/2 +
    delta`` and ``v = S d(theta, phi)``::

        dv = d dS + S d_theta dtheta + S d_phi dphi,
        dS = S ((e_rho + e_z) / (2 (rho + z)) + du / 2),  dtheta = dalpha / 2 + ddelta.
    """
    rho, r, z, alpha, phi = _polar(x)
    s = eta * rho
    y, jy = _gmr_value_jac(tm.gmr, (jnp.stack([alpha, s]) - tm.in_loc) / tm.in_scale)
    u, delta = y * tm.out_scale + tm.out_loc
    jy = jy * (tm.out_scale[:, None] / tm.in_scale[None, :])  # d(u, delta) / d(alpha, s)
    rho2 = rho * rho
    e_rho = x / rho
    d_alpha = jnp.stack([-z * x[0] / (r * rho2), -z * x[1] / (r * rho2), r / rho2])
    d_s = eta * e_rho
    d_u = jy[0, 0] * d_alpha + jy[0, 1] * d_s
    d_delta = jy[1, 0] * d_alpha + jy[1, 1] * d_s
    r2 = r * r
    d_phi = jnp.stack([-x[1] / r2, x[0] / r2, jnp.zeros_like(r)])
    rz = jnp.maximum(rho + z, _TINY)
    speed = _safe_sqrt(GRAVITY * rz) * jnp.exp(0.5 * u)
    d_speed = speed * (0.5 * (e_rho + jnp.array([0.0, 0.0, 1.0], x.dtype)) / rz + 0.5 * d_u)
    theta = 0.25 * math.pi + 0.5 * alpha + delta
    d_theta = 0.5 * d_alpha + d_delta
    ct, st, cp, sp = jnp.cos(theta), jnp.sin(theta), jnp.cos(phi), jnp.sin(phi)
    direction = jnp.stack([ct * cp, ct * sp, st])
    dir_theta = jnp.stack([-st * cp, -st * sp, ct])
    dir_phi = jnp.stack([-ct * sp, ct * cp, jnp.zeros_like(ct)])
    jac = (direction[:, None] * d_speed[None, :]
           + speed * (dir_theta[:, None] * d_theta[None, :] + dir_phi[:, None] * d_phi[None, :]))
    return speed * direction, jac


def _value_and_jacfwd(fn, x):
    return fn(x), jax.jacfwd(fn)(x)


def _in_domain_one(tm: ThrowingMap, x, eta):
    ok = jnp.all(jnp.isfinite(x)) & tm.eta_in_range(eta)
    rho = jnp.sqrt(jnp.sum(x * x))
    r_lo, r_hi = tm.reach_range
    ok &= (rho >= r_lo * (1 - DOMAIN_TOL)) & (rho <= r_hi * (1 + DOMAIN_TOL))
    ok &= x[0] >= rho * (math.cos(tm.cone_half_angle) - DOMAIN_TOL)
    return ok


def _cast(tm: ThrowingMap, dtype) -> ThrowingMap:
    return tm if tm.dtype == dtype else tm.astype(dtype)


def _over_queries(kernel, tm: ThrowingMap, x, eta):
    """A single-point kernel of (tm, x (3,), eta ()) over the queries' leading dimensions, the
    map cast to the queries' precision (never below its own)."""
    tm = _cast(tm, jnp.result_type(tm.dtype, x.dtype))
    args = (x.astype(tm.dtype), eta.astype(tm.dtype))
    return broadcast_apply(functools.partial(kernel, tm), args, (1, 0))


@jax.jit
def _predict(tm, x, eta):
    return _over_queries(_predict_one, tm, x, eta)


@jax.jit
def _predict_jac(tm, x, eta):
    return _over_queries(_predict_jac_one, tm, x, eta)


@jax.jit
def _in_domain(tm, x, eta):
    return broadcast_apply(functools.partial(_in_domain_one, tm), (x, eta), (1, 0))


def _query_one(tm: ThrowingMap, x, eta):
    finite = jnp.all(jnp.isfinite(x)) & jnp.isfinite(eta)
    v = _predict_one(tm, jnp.where(finite, x, jnp.asarray(_PAD_POINT, x.dtype)),
                     jnp.where(finite, eta, 0.0))
    return jnp.where(finite, v, jnp.inf), _in_domain_one(tm, x, eta)


@jax.jit
def _query(tm, x, eta):
    return _over_queries(_query_one, tm, x, eta)


# --------------------------------------------------------------------------------------------
# Training and evaluation


def train(relative_landing, eta, velocity, key, *,
          parameterisation: str = DEFAULT_PARAMETERISATION,
          n_components: int | Sequence[int] = DEFAULT_N_COMPONENTS, eta_range=None,
          reach_range=None, cone_half_angle=None, info=None,
          em: mixture.EMConfig | None = None) -> tuple[ThrowingMap, mixture.BICResult]:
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
    gmm, res = mixture.select_bic(std, cands, key, config=em)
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


# --------------------------------------------------------------------------------------------
# Refinement through the differentiable rollout


class RefineResult(NamedTuple):
    """Result of ``refine``.

    Attributes:
      velocity: (..., 3) corrected release velocity (m/s).
      landing_error: (...,) distance from the landing point to the target (m); inf where the
        target plane is not reached.
      converged: (...,) bool, ``landing_error <= tol``.
    """

    velocity: jax.Array
    landing_error: jax.Array
    converged: jax.Array


def refine(relative_landing, eta, velocity, *, max_iterations: int = REFINE_MAX_ITERATIONS,
           tol: float = REFINE_TOL, mode: str = "horizontal", step: float = DEFAULT_STEP,
           max_time: float = DEFAULT_MAX_TIME) -> RefineResult:
    """Newton steps on the landing error through the differentiable rollout (Eq. 8).

    Broadcasts over leading batch dimensions (a single-target kernel under
    ``jaxtoss._batching.broadcast_apply``); jit/vmap compatible.

    The release is at the origin, the target at ``relative_landing``; the landing point is where
    the flight first descends through the target's plane (``projectile.landing``), and ``e`` is
    its horizontal error (2 equations). ``J = d e / d v`` comes from forward-mode autodiff of
    the rollout. Two updates:

    * ``mode="horizontal"`` (default): solve the 2 x 2 system for ``(v_x, v_y)`` with ``v_z``
      fixed. The flight time to the plane is set mostly by ``v_z``, so the horizontal landing
      point is nearly linear in ``(v_x, v_y)``: well conditioned even for steep throws whose
      apex barely clears the target plane, where changing ``v_z`` moves the landing point
      violently (or loses the plane altogether).
    * ``mode="least_norm"``: the least-norm full-velocity step ``dv = -J^T (J J^T)^-1 e``.

    A step is accepted only when the flight still reaches the plane and the error decreases;
    otherwise its length is halved for the next iteration. A velocity that does not reach the
    plane at all gets ``v_z <- max(v_z + 0.03 |v|, 1.05 sqrt(2 g z))`` per iteration until it
    does (``_REFINE_LIFT``, ``_REFINE_LIFT_MARGIN``). The steps stop as soon as the landing
    error is at most ``tol`` (or after ``max_iterations``).

    Args:
      relative_landing: (..., 3) target relative to the release point (m).
      eta: (...,) drag parameter (1/m).
      velocity: (..., 3) initial release velocity, e.g. ``ThrowingMap.predict`` (m/s).
      max_iterations: static budget of Newton steps (each costs one rollout with 2 or 3
        tangents).
      tol: landing error (m) at which a target counts as converged.
      mode: static, ``"horizontal"`` or ``"least_norm"``.
      step, max_time: rollout settings of ``projectile.landing``.

    Returns:
      ``RefineResult`` with the broadcast batch shape.

    Raises:
      ValueError: in eager mode, wrong shapes, non-finite values, an unknown ``mode`` or a
        ``max_iterations`` below 0.
    """
    if mode not in ("horizontal", "least_norm"):
        raise ValueError(f"mode: expected 'horizontal' or 'least_norm', got {mode!r}")
    if not (isinstance(max_iterations, int | np.integer) and max_iterations >= 0):
        raise ValueError(f"max_iterations: expected an int >= 0, got {max_iterations!r}")
    check_array("relative_landing", relative_landing, last_dims=(3,))
    check_array("velocity", velocity, last_dims=(3,))
    check_array("eta", eta)
    x, v, e = (jnp.asarray(a) for a in (relative_landing, velocity, eta))
    dtype = jnp.result_type(x, v, e, jnp.float32)
    kernel = functools.partial(_refine_kernel, max_iterations=int(max_iterations),
                               n_free=2 if mode == "horizontal" else 3, step=step,
                               max_time=max_time)
    args = (x.astype(dtype), e.astype(dtype), v.astype(dtype), jnp.asarray(tol, dtype))
    return broadcast_apply(kernel, args, (1, 0, 1, 0), fills=(_PAD_POINT, 0.0, (2.5, 0.0, 2.5),
                                                              REFINE_TOL))


@highest_precision
def _landing_with_jacobian(x, eta, v, n_free, step, max_time):
    """One target x (3,), eta (), velocity v (3,) -> horizontal error (2,), its Jacobian with
    respect to the first ``n_free`` velocity components (2, n_free), reached ()."""

    def land(v_free):
        lnd = landing(jnp.zeros_like(x), v.at[:n_free].set(v_free), eta, x[2], step=step,
                      max_time=max_time, early_exit=True)
        return lnd.position[:2] - x[:2], lnd.reached

    err, jac, reached = _value_jac_aux(land, v[:n_free])
    return jnp.where(reached, err, 0.0), jnp.where(reached, jac, 0.0), reached


def _value_jac_aux(fn, x):
    """``(fn(x)[0], d fn(x)[0] / dx, fn(x)[1])`` by forward mode (one pass)."""
    def with_value(x):
        value, aux = fn(x)
        return value, (value, aux)

    jac, (value, aux) = jax.jacfwd(with_value, has_aux=True)(x)
    return value, jac, aux


@functools.partial(jax.jit, static_argnames=("max_iterations", "n_free", "step", "max_time"))
@highest_precision
def _refine_kernel(x, eta, v, tol, *, max_iterations, n_free, step, max_time):
    """One target: x (3,), eta (), v (3,), tol () -> ``RefineResult`` of one release."""
    err, jac, reached = _landing_with_jacobian(x, eta, v, n_free, step, max_time)
    dist = jnp.where(reached, jnp.linalg.norm(err), jnp.inf)
    eye2 = jnp.eye(2, dtype=v.dtype)

    def cond(carry):
        _, _, _, reached, dist, _, it = carry
        return (it < max_iterations) & ~(reached & (dist <= tol))

    def body(carry):
        v, err, jac, reached, dist, lam, it = carry
        if n_free == 2:  # J (2 x 2) d(v_x, v_y) = -e
            a = jac + _REFINE_REG * eye2 * jnp.max(jnp.abs(jac))
            dv = jnp.concatenate([-jnp.linalg.solve(a, err), jnp.zeros_like(err[:1])])
        else:  # least norm: dv = -J^T (J J^T)^-1 e
            jjt = jac @ jac.T
            jjt = jjt + _REFINE_REG * eye2 * jnp.trace(jjt)
            dv = -jac.T @ jnp.linalg.solve(jjt, err)
        dv = jnp.where(jnp.all(jnp.isfinite(dv)), dv, 0.0)
        # Below the plane: at least the drag-free vertical speed that reaches it, with margin.
        vz_min = _REFINE_LIFT_MARGIN * jnp.sqrt(2.0 * GRAVITY * jnp.maximum(x[2], 0.0))
        vz_lift = jnp.maximum(v[2] + _REFINE_LIFT * jnp.linalg.norm(v), vz_min)
        cand = jnp.where(reached, v + lam * dv, v.at[2].set(vz_lift))
        c_err, c_jac, c_reached = _landing_with_jacobian(x, eta, cand, n_free, step, max_time)
        c_dist = jnp.where(c_reached, jnp.linalg.norm(c_err), jnp.inf)
        take = c_reached & ((c_dist < dist) | ~reached)
        grow = (~reached) & (~c_reached)  # still below the plane: keep lifting

        def keep(a, b):
            return jnp.where(take, a, b)

        v_next = jnp.where(grow, cand, keep(cand, v))
        return (v_next, keep(c_err, err), keep(c_jac, jac), take | reached,
                keep(c_dist, dist), jnp.where(take | grow, 1.0, _REFINE_BACKTRACK * lam), it + 1)

    carry = (v, err, jac, reached, dist, jnp.ones((), v.dtype), jnp.zeros((), jnp.int32))
    v, _, _, reached, dist, _, _ = jax.lax.while_loop(cond, body, carry)
    return RefineResult(v, dist, reached & (dist <= tol))
