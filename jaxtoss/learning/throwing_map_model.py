"""The learned inverse throwing map (Sec. 4.1, Eq. 9-11, 43-51): the model and its queries.

``ThrowingMap`` predicts the minimum-speed release velocity ``v_r(x_bar, eta)`` (Eq. 9 / 43) for
a landing point ``x_bar`` relative to the release point, and its Jacobian ``dv_r / dx_bar``
(the ``J_vr`` of Eq. 11; Appendix 9.1). It is a Gaussian mixture regression (GMR,
``jaxtoss.learning.regression``) in the coordinates of ``jaxtoss.learning.throwing_features``,
over standardised inputs and outputs; this module holds the pytree, its file format
(``ThrowingMap.save`` / ``load``), the shipped default and the jitted query kernels. Training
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
import math
import os
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from jaxtoss._batching import batch_shape, broadcast_apply
from jaxtoss._checks import check_array, is_traced
from jaxtoss._precision import highest_precision
from jaxtoss.flight.projectile import GRAVITY
from jaxtoss.learning import gmr_products, mixture
from jaxtoss.learning.gmr_products import MIN_LOG_WEIGHT as _MIN_LOG_WEIGHT
from jaxtoss.learning.throwing_features import (
    _N_IN,
    _N_OUT,
    _PAD_POINT,
    _TINY,
    _as_arrays,
    _check_parameterisation,
    _decode_one,
    _features_one,
    _safe_sqrt,
)
from jaxtoss.resources import read_npz, write_npz

__all__ = ["DOMAIN_TOL", "PRODUCT_MIN_BATCH", "ThrowingMap"]

DOMAIN_TOL = 1e-6
"""Relative tolerance of the domain checks (eta, reach, cone)."""

PRODUCT_MIN_BATCH = 64
"""On an accelerator (any backend but the CPU), flat batches of at least this many queries go
through the matrix-product kernel (``jaxtoss.learning.gmr_products``); smaller ones, and every
batch on the CPU (where the vmapped single-point kernel measured as fast or faster, 1e3-1e6),
through the vmapped single-point kernel. Measurements: ``docs/throwing_map.md``."""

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
    softmax of Eq. 46 is folded into *one* weighted sum over the K components of
    ``[1, mu^k, g^k, mu^k (g^k)^T + S^k]``, a (K,) x (K, 9) product at HIGHEST precision
    (one XLA:CPU kernel where a reduction takes two; under a caller's vmap it becomes a
    batched product, several times faster there than the reduction on a CPU). Checked against
    ``mixture.regress_with_jacobian`` in the tests.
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
    sums = jnp.dot(w, jnp.concatenate(cols, axis=-1), precision=lax.Precision.HIGHEST)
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


def _gmr_input(tm: ThrowingMap, x, eta):
    """x: (3,), eta: () -> (D_in,) standardised GMR input."""
    if tm.parameterisation == "similarity":
        rho, _, alpha, _ = _polar_fused(x)
        f = jnp.stack([alpha, eta * rho])
    else:
        f = _features_one(tm.parameterisation, x, eta)
    return (f - tm.in_loc) / tm.in_scale


def _polar_fused(x):
    """``(rho, r, alpha, phi)`` of ``_polar``, the same values, from one square root and one
    arctangent of stacked operands: fewer XLA:CPU kernels than four scalar ops."""
    r2 = x[0] ** 2 + x[1] ** 2
    r, rho = _safe_sqrt(jnp.stack([r2, r2 + x[2] ** 2]))
    alpha, phi = jnp.arctan2(jnp.stack([x[2], x[1]]), jnp.stack([r, x[0]]))
    return rho, r, alpha, phi


def _decode(tm: ThrowingMap, x, y):
    """x: (3,), y: (D_out,) standardised GMR output -> (3,) release velocity."""
    return _decode_one(tm.parameterisation, x, y * tm.out_scale + tm.out_loc)


@highest_precision
def _predict_one(tm: ThrowingMap, x, eta):
    return _decode(tm, x, _gmr_sums(tm.gmr, _gmr_input(tm, x, eta), False))


@highest_precision
def _predict_jac_one(tm: ThrowingMap, x, eta):
    return _chain(tm, x, eta, *_gmr_value_jac(tm.gmr, _gmr_input(tm, x, eta)))


@highest_precision
def _chain(tm: ThrowingMap, x, eta, y, jy):
    """``(v (3,), dv/dx (3, 3))`` from the standardised GMR value y (D_out,) and Jacobian jy
    (D_out, D_in) at ``_gmr_input(tm, x, eta)``: the coordinate changes' chain rule."""
    p = tm.parameterisation
    if p == "similarity":
        return _chain_similarity(tm, x, eta, y, jy)
    jf = jax.jacfwd(lambda x: _features_one(p, x, eta))(x)
    y = y * tm.out_scale + tm.out_loc
    jy = jy * (tm.out_scale[:, None] / tm.in_scale[None, :])
    v, jdx = _value_and_jacfwd(lambda x: _decode_one(p, x, y), x)
    jdy = jax.jacfwd(lambda y: _decode_one(p, x, y))(y)
    return v, jdx + _matmul(jdy, _matmul(jy, jf))


@highest_precision
def _chain_similarity(tm: ThrowingMap, x, eta, y, jy):
    """``_chain`` for "similarity" with the coordinate Jacobians written out.

    Same values as the generic path (autodiff of the coordinate changes; a test compares them),
    in fewer XLA kernels. With ``rho = |x|``, ``r = |(x, y)|``, ``alpha = atan2(z, r)``,
    ``phi = atan2(y, x)``, ``S = sqrt(g (rho + z)) exp(u / 2)``, ``theta = pi/4 + alpha/2 +
    delta`` and ``v = S d(theta, phi)``::

        dv = d dS + S d_theta dtheta + S d_phi dphi,
        dS = S ((e_rho + e_z) / (2 (rho + z)) + du / 2),  dtheta = dalpha / 2 + ddelta.
    """
    rho, r, alpha, phi = _polar_fused(x)
    z = x[2]
    u, delta = y * tm.out_scale + tm.out_loc
    jy = jy * (tm.out_scale[:, None] / tm.in_scale[None, :])  # d(u, delta) / d(alpha, s)
    rho2, r2 = rho * rho, r * r
    rz = jnp.maximum(rho + z, _TINY)
    # The reciprocals as one op on stacked operands (fewer XLA:CPU kernels than five
    # divisions; the same values to an ulp).
    inv = 1.0 / jnp.stack([rho, r * rho2, rho2, r2, rz])
    e_rho = x * inv[0]
    d_alpha = jnp.stack([-z * x[0] * inv[1], -z * x[1] * inv[1], r * inv[2]])
    d_phi = jnp.stack([-x[1] * inv[3], x[0] * inv[3], jnp.zeros_like(z)])
    d_s = eta * e_rho
    d_u = jy[0, 0] * d_alpha + jy[0, 1] * d_s
    d_delta = jy[1, 0] * d_alpha + jy[1, 1] * d_s
    speed = _safe_sqrt(GRAVITY * rz) * jnp.exp(0.5 * u)
    d_speed = speed * (0.5 * (e_rho + jnp.array([0.0, 0.0, 1.0], x.dtype)) * inv[4] + 0.5 * d_u)
    theta = 0.25 * math.pi + 0.5 * alpha + delta
    d_theta = 0.5 * d_alpha + d_delta
    # cos and sin of theta and phi from one cosine (sin a = cos(a - pi/2): the same to an ulp
    # of pi/2, absolute, in these unit vectors).
    ct, st, cp, sp = jnp.cos(jnp.stack([theta, theta - 0.5 * math.pi, phi, phi - 0.5 * math.pi]))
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
    if x.shape == (3,) and eta.shape == ():
        return kernel(tm, *args)  # one query: no vmap of one (fewer XLA:CPU kernels)
    return broadcast_apply(functools.partial(kernel, tm), args, (1, 0))


def _use_products(x, eta) -> bool:
    """Whether a batch takes the product kernel (``PRODUCT_MIN_BATCH``; not on the CPU)."""
    return (jax.default_backend() != "cpu"
            and math.prod(batch_shape((x, eta), (1, 0))) >= PRODUCT_MIN_BATCH)


def _over_queries_products(tm: ThrowingMap, x, eta, with_jacobian: bool):
    """The batched path: inputs per query (vmapped), the GMR sums of all queries as one matrix
    product (``gmr_products``), the chain rule per query (vmapped)."""
    tm = _cast(tm, jnp.result_type(tm.dtype, x.dtype))
    x, eta = x.astype(tm.dtype), eta.astype(tm.dtype)
    z = broadcast_apply(functools.partial(_gmr_input, tm), (x, eta), (1, 0))
    flat = z.reshape(-1, z.shape[-1])
    if not with_jacobian:
        y = gmr_products.value(tm.gmr, flat).reshape(z.shape[:-1] + (-1,))
        return broadcast_apply(functools.partial(_decode, tm), (x, y), (1, 1))
    y, jy = gmr_products.value_and_jacobian(tm.gmr, flat)
    y, jy = y.reshape(z.shape[:-1] + y.shape[1:]), jy.reshape(z.shape[:-1] + jy.shape[1:])
    return broadcast_apply(functools.partial(_chain, tm), (x, eta, y, jy), (1, 0, 1, 2))


@jax.jit
def _predict(tm, x, eta):
    if _use_products(x, eta):
        return _over_queries_products(tm, x, eta, False)
    return _over_queries(_predict_one, tm, x, eta)


@jax.jit
def _predict_jac(tm, x, eta):
    if _use_products(x, eta):
        return _over_queries_products(tm, x, eta, True)
    return _over_queries(_predict_jac_one, tm, x, eta)


@jax.jit
def _predict_jac_single(tm, x, eta):
    """``_predict_jac`` through the vmapped single-point kernel (tests, benchmarks)."""
    return _over_queries(_predict_jac_one, tm, x, eta)


@jax.jit
def _predict_jac_products(tm, x, eta):
    """``_predict_jac`` through the product kernel at any size and backend (tests, benchmarks)."""
    return _over_queries_products(tm, x, eta, True)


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
