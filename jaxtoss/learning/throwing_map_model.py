"""The learned inverse throwing map (Sec. 4.1, Eq. 9-11, 43-51): the model and its queries.

``ThrowingMap`` predicts the minimum-speed release velocity ``v_r(x_bar, eta)`` (Eq. 9 / 43) for
a landing point ``x_bar`` relative to the release point, and its Jacobian ``dv_r / dx_bar``
(the ``J_vr`` of Eq. 11; Appendix 9.1). It is a Gaussian mixture regression (GMR,
``jaxtoss.learning.regression``) in the coordinates of ``jaxtoss.learning.throwing_features``,
over standardised inputs and outputs; this module holds the pytree, its file format
(``ThrowingMap.save`` / ``load``) and the shipped default; the query kernels (single point,
vmapped, and the matrix-product GMR) are ``jaxtoss.learning.throwing_map_queries``. Training
and evaluation are ``jaxtoss.learning.throwing_map_training``; ``jaxtoss.learning.throwing_map``
gathers them.

The GMR Jacobian (closed form, Eq. 44-51) is chained with the autodiff Jacobians of the (exact)
coordinate changes. The query kernels trace their products at ``HIGHEST`` precision
(``jaxtoss._precision``), whatever the caller set.

Domain: ``in_domain`` holds where inputs are finite, eta lies in ``eta_range``, the reach in
``reach_range`` and the direction within ``cone_half_angle`` of +x (tolerance ``DOMAIN_TOL``
relative). Jitted code gets values everywhere plus the flag (``query``); the eager helpers
(``predict``, ``jacobian``, ``predict_and_jacobian`` called with concrete arrays) raise
``ValueError`` naming the offending argument. We do not add an input-likelihood test: in the
similarity variables the training data cover the whole rectangle
``alpha in [-cone, cone]`` x ``s in [0, eta_max rho_max]`` that the explicit checks admit.

Conventions (``docs/conventions.md``): the queries (``predict``, ``jacobian``,
``predict_and_jacobian``, ``query``, ``in_domain``) broadcast over leading batch dimensions
through ``jaxtoss._batching.broadcast_apply`` over single-point kernels. Where a query does not
exist (non-finite input to ``query``), the value is ``inf``, never NaN; the flag says so.

Two GMR kernels, one result (tests compare them with each other and with float64): the
single-point ``_gmr_sums`` (one query's latency; what a caller's ``vmap`` batches), and, for
``PRODUCT_MIN_BATCH`` queries or more on an accelerator, ``jaxtoss.learning.gmr_products``
(the sums of all queries as one matrix product; the coordinate changes vmapped). Out of the
domain both give the same extrapolations; ``query`` is single-point always.

References:
  M. Bombile, A. Billard, "Bimanual dynamic grabbing and tossing of objects onto a moving
  target", Sec. 4.1 (Eq. 9-11), Eq. 43 (eta-parameterised GMR), Appendix 9.1 (Eq. 44-51).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from jaxtoss._checks import check_array, is_traced
from jaxtoss.learning import mixture
from jaxtoss.learning.throwing_features import (
    _N_IN,
    _N_OUT,
    _as_arrays,
    _check_parameterisation,
)
from jaxtoss.learning.throwing_map_queries import (
    DOMAIN_TOL,
    PRODUCT_MIN_BATCH,
    _in_domain,
    _predict,
    _predict_jac,
    _query,
)
from jaxtoss.resources import read_npz, write_npz

__all__ = ["DOMAIN_TOL", "PRODUCT_MIN_BATCH", "ThrowingMap"]

_FORMAT = "jaxtoss.throwing_map"  # the file format's name (kept when the module moved)
_VERSION = 1
_ARRAY_KEYS = ("in_loc", "in_scale", "out_loc", "out_scale")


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
