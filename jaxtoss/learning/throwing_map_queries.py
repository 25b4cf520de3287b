"""The throwing map's query kernels (Eq. 9-11, 43-51): value and Jacobian of ``v_r``.

``ThrowingMap``'s queries (``jaxtoss.learning.throwing_map_model``) run these kernels: the
single-point GMR sums ``_gmr_sums`` chained with the autodiff Jacobians of the coordinate
changes (``jaxtoss.learning.throwing_features``), the domain flag, and for
``PRODUCT_MIN_BATCH`` queries or more on an accelerator the sums of all queries as one matrix
product (``jaxtoss.learning.gmr_products``). The products are traced at ``HIGHEST``
precision (``jaxtoss._precision``). A kernel takes the model ``tm`` as its first argument.

References:
  M. Bombile, A. Billard, Sec. 4.1 (Eq. 9-11), Eq. 43, Appendix 9.1 (Eq. 44-51).
"""

from __future__ import annotations

import functools
import math
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
from jax import lax

from jaxtoss._batching import batch_shape, broadcast_apply
from jaxtoss._precision import highest_precision
from jaxtoss.flight.projectile import GRAVITY
from jaxtoss.learning import gmr_products, mixture
from jaxtoss.learning.gmr_products import MIN_LOG_WEIGHT as _MIN_LOG_WEIGHT
from jaxtoss.learning.throwing_features import (
    _PAD_POINT,
    _TINY,
    _decode_one,
    _features_one,
    _safe_sqrt,
)

if TYPE_CHECKING:  # annotations only: the model imports this module
    from jaxtoss.learning.throwing_map_model import ThrowingMap

__all__ = ["DOMAIN_TOL", "PRODUCT_MIN_BATCH"]

DOMAIN_TOL = 1e-6
"""Relative tolerance of the domain checks (eta, reach, cone)."""

PRODUCT_MIN_BATCH = 64
"""On an accelerator (any backend but the CPU), flat batches of at least this many queries go
through the matrix-product kernel (``jaxtoss.learning.gmr_products``); smaller ones, and every
batch on the CPU (where the vmapped single-point kernel measured as fast or faster, 1e3-1e6),
through the vmapped single-point kernel. Measurements: ``docs/throwing_map.md``."""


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
