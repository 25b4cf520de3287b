"""Gaussian mixture regression (GMR, Eq. 9 and 43) and its closed-form Jacobian (Eq. 44-51).

The regression of the learned inverse throwing map (Sec. 4.1.2): ``condition(gmm, in_dims)``
precomputes, once, what a query needs (``GMRModel``: input-marginal Cholesky whitening factors,
log normalisers, regression gains ``S^k`` and offsets ``c^k`` of Eq. 44); a query is then two
stacked mat-vecs and a log-sum-exp. The mixture itself is ``jaxtoss.learning.gmm``.

Where this departs from the paper:

* Any split of the dimensions: ``in_dims`` is a sequence of input indices, the output is the
  rest in order. The paper's input ``(x_bar, eta)`` is ``in_dims`` of length 4; its ``S^k``
  (Eq. 44) is ``Sigma_oi Sigma_ii^-1`` restricted to the ``x_bar`` columns and its ``c^k`` folds
  the eta term ``zeta^k`` in. We return the Jacobian with respect to *all* inputs, shape
  ``(..., D_out, D_in)``; the paper's ``J_vr`` is its first three columns.
* Eq. 46-51 write ``h^k`` and its derivative with raw densities ``N / D``; these underflow in
  float32 a few standard deviations from the data. We compute ``log(alpha^k N^k)`` from
  Cholesky whitening factors (no explicit inverse or determinant of ``Sigma``), ``h^k`` by a
  log-sum-exp, and ``dh^k/dx = h^k (g^k - sum_j h^j g^j)`` with ``g^k = -Sigma^-1 (x - mu^k)``,
  which is Eq. 47 divided through by ``D``.

Cost of a regression query: the public wrappers validate their arguments eagerly (a host
sync); inside a caller's ``jax.jit`` the checks are skipped, so latency-critical code (the
throwing map) should call ``regress_with_jacobian`` from its own jitted function.

Conventions (``docs/conventions.md``): the regressions broadcast over leading batch dimensions
(``regress`` and friends through ``jaxtoss._batching.broadcast_apply`` over single-point
kernels).

The dtype (float32 or float64) follows the data; every regression kernel traces its products at
``HIGHEST`` precision, as ``jaxtoss.learning.gmm`` says.

References:
  M. Bombile and A. Billard, "Bimanual dynamic grabbing and tossing of objects onto a moving
  target", Eq. 9 (GMR), 43 (eta-parameterised GMR), 44-51 (its Jacobian).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import logsumexp

from jaxtoss._batching import broadcast_apply
from jaxtoss._checks import check_array
from jaxtoss._precision import highest_precision
from jaxtoss.learning.gmm import (
    GMM,
    CholeskyMixture,
    _check_dims,
    _check_gmm,
    _component_log_prob,
    _factorize,
)

__all__ = [
    "GMRModel",
    "condition",
    "input_log_prob",
    "input_responsibilities",
    "regress",
    "regress_jacobian",
    "regress_jacobian_closed_form",
    "regress_with_jacobian",
]


class GMRModel(NamedTuple):
    """Precomputed Gaussian mixture regression ``E[x_out | x_in]`` (from ``condition``).

    Queries are evaluated relative to ``center`` (the mean of the input means), which keeps
    float32 round-off small when the inputs sit far from the origin.

    Attributes:
      inputs: the input marginal as a ``CholeskyMixture`` over ``D_in`` dimensions.
      center: (D_in,) reference point subtracted from every query.
      whitened_mean: (K, D_in) ``whiten^k (mu_i^k - center)``.
      gain: (K, D_out, D_in) ``S^k = Sigma_oi^k (Sigma_ii^k)^-1`` (Eq. 44, all input columns).
      offset: (K, D_out) ``c^k = mu_o^k - S^k mu_i^k`` (Eq. 44), so that
        ``mu_tilde^k(x) = c^k + S^k x`` (Eq. 9).
      offset_at_center: (K, D_out) ``c^k + S^k center``.
      cond_cov: (K, D_out, D_out) conditional covariances ``Sigma_oo - S^k Sigma_io``.
    """

    inputs: CholeskyMixture
    center: jax.Array
    whitened_mean: jax.Array
    gain: jax.Array
    offset: jax.Array
    offset_at_center: jax.Array
    cond_cov: jax.Array



def _check_in_dims(in_dims, d: int) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """Validate ``in_dims`` against dimension ``d``; return (in_dims, out_dims) as tuples."""
    dims = _check_dims("in_dims", in_dims, d)
    if len(dims) == d:
        raise ValueError(f"in_dims: {dims} leaves no output dimension (D = {d})")
    return dims, tuple(i for i in range(d) if i not in dims)



# ----------------------------------------------------------------------------------------------
# Gaussian mixture regression (Eq. 9, 43-51)
# ----------------------------------------------------------------------------------------------


def condition(gmm: GMM, in_dims: Sequence[int]) -> GMRModel:
    """Precompute the regression of the remaining dimensions on ``in_dims``.

    Single instance (one GMM); batch with ``jax.vmap``.

    Jitted with ``in_dims`` static; callable inside jit when ``in_dims`` is a Python sequence.

    Args:
      gmm: a GMM with K components in D dimensions.
      in_dims: (D_in,) indices of the input dimensions, in the order the query ``x_in`` lists
        them. The outputs are the other ``D_out = D - D_in`` dimensions, in increasing order.

    Returns:
      ``GMRModel``; see ``regress``.
    """
    _check_gmm("gmm", gmm)
    dims = _check_in_dims(in_dims, gmm.means.shape[-1])
    return _condition(gmm, dims)


@functools.partial(jax.jit, static_argnames=("dims",))
@highest_precision
def _condition(gmm: GMM, dims) -> GMRModel:
    i_in, i_out = (np.asarray(a) for a in dims)
    cov = gmm.covariances
    s_ii = cov[:, i_in[:, None], i_in[None, :]]
    s_io = cov[:, i_in[:, None], i_out[None, :]]
    s_oo = cov[:, i_out[:, None], i_out[None, :]]
    mu_i, mu_o = gmm.means[:, i_in], gmm.means[:, i_out]
    inputs = _factorize(gmm.weights, mu_i, s_ii)
    # Sigma_ii^-1 Sigma_io = W^T W Sigma_io (two triangular products, no inverse of Sigma_ii).
    half = jnp.einsum("kij,kjo->kio", inputs.whiten, s_io)
    gain = jnp.swapaxes(jnp.einsum("kji,kjo->kio", inputs.whiten, half), -1, -2)
    offset = mu_o - jnp.einsum("koi,ki->ko", gain, mu_i)
    cond_cov = s_oo - jnp.einsum("kio,kip->kop", half, half)
    center = jnp.mean(mu_i, axis=0)
    whitened_mean = jnp.einsum("kij,kj->ki", inputs.whiten, mu_i - center)
    offset_at_center = offset + jnp.einsum("koi,i->ko", gain, center)
    return GMRModel(inputs, center, whitened_mean, gain, offset, offset_at_center, cond_cov)


@highest_precision
def _gmr_terms(model: GMRModel, x):
    """x: (D_in,) -> whitened residuals z (K, D_in), h^k (K,), mu_tilde^k (K, D_out).

    Two stacked mat-vecs (they become GEMMs under vmap) instead of K small ones.
    """
    k, d_out, d_in = model.gain.shape
    xc = x - model.center
    z = jnp.dot(model.inputs.whiten.reshape(k * d_in, d_in), xc)
    z = z.reshape(k, d_in) - model.whitened_mean
    h = jax.nn.softmax(model.inputs.log_norm - 0.5 * jnp.sum(z * z, axis=-1))  # Eq. 46
    mu = jnp.dot(model.gain.reshape(k * d_out, d_in), xc)
    return z, h, mu.reshape(k, d_out) + model.offset_at_center  # c^k + S^k x


@highest_precision
def _regress_one(model: GMRModel, x):
    """x: (D_in,) -> (D_out,) Eq. 9."""
    _, h, mu = _gmr_terms(model, x)
    return jnp.dot(h, mu)


@highest_precision
def _regress_jac_closed_one(model: GMRModel, x):
    """x: (D_in,) -> ((D_out,), (D_out, D_in)) Eq. 9 and Eq. 44-51, log domain."""
    z, h, mu = _gmr_terms(model, x)
    k, d_out, d_in = model.gain.shape
    g = -jnp.sum(model.inputs.whiten * z[:, :, None], axis=1)  # dlog N^k/dx = -Sigma^-1 (x-mu)
    value = jnp.dot(h, mu)
    h_g = jnp.dot(h, g)
    h_gain = jnp.dot(h, model.gain.reshape(k, d_out * d_in))
    # Eq. 44 with dh^k/dx = h^k (g^k - sum_j h^j g^j) (Eq. 47 divided through by D):
    # sum_k mu^k (dh^k)^T = sum_k h^k mu^k (g^k)^T - value (h_g)^T.
    jac = jnp.dot((h[:, None] * mu).T, g) - jnp.outer(value, h_g)
    return value, jac + h_gain.reshape(d_out, d_in)


@highest_precision
def _regress_jac_auto_one(model: GMRModel, x):
    f = functools.partial(_regress_one, model)
    return f(x), jax.jacfwd(f)(x)


def _over_leading(fn, model, x):
    """A single-point function of (model, x (D_in,)) over the leading dimensions of x."""
    return broadcast_apply(functools.partial(fn, model), (x,), (1,))


@jax.jit
def _regress(model: GMRModel, x):
    return _over_leading(_regress_one, model, x)


@jax.jit
def _regress_jac_auto(model: GMRModel, x):
    return _over_leading(_regress_jac_auto_one, model, x)


@jax.jit
def _regress_jac_closed(model: GMRModel, x):
    return _over_leading(_regress_jac_closed_one, model, x)


@jax.jit
def _input_log_prob(model: GMRModel, x):
    return logsumexp(_component_log_prob(model.inputs, x), axis=-1)


@jax.jit
def _input_responsibilities(model: GMRModel, x):
    return jax.nn.softmax(_component_log_prob(model.inputs, x), axis=-1)


def _as_model(model_or_gmm, in_dims) -> GMRModel:
    if isinstance(model_or_gmm, GMRModel):
        if in_dims is not None:
            raise ValueError("in_dims: must be None when a GMRModel is given (it is built in)")
        return model_or_gmm
    if isinstance(model_or_gmm, GMM):
        if in_dims is None:
            raise ValueError("in_dims: required when a GMM is given")
        return condition(model_or_gmm, in_dims)
    raise ValueError(f"model: expected a GMRModel or a GMM, got {type(model_or_gmm).__name__}")


def _query(model_or_gmm, x_in, in_dims):
    model = _as_model(model_or_gmm, in_dims)
    check_array("x_in", x_in, last_dims=(model.gain.shape[-1],))
    return model, jnp.asarray(x_in)


def regress(model: GMRModel | GMM, x_in, in_dims: Sequence[int] | None = None) -> jax.Array:
    """Gaussian mixture regression ``E[x_out | x_in]`` (Eq. 9).

    Broadcasts over leading batch dimensions (of ``x_in``).

    Args:
      model: a ``GMRModel`` from ``condition`` (fast path), or a ``GMM`` together with
        ``in_dims`` (conditioned on every call).
      x_in: (..., D_in) inputs, columns in the order of ``in_dims``.
      in_dims: (D_in,) input indices when ``model`` is a GMM; None for a GMRModel.

    Returns:
      (..., D_out) ``sum_k h^k(x_in) (c^k + S^k x_in)``.
    """
    model, x = _query(model, x_in, in_dims)
    return _regress(model, x)


def regress_jacobian(
    model: GMRModel | GMM, x_in, in_dims: Sequence[int] | None = None
) -> jax.Array:
    """Jacobian of ``regress`` with respect to ``x_in``, by forward-mode autodiff.

    Broadcasts over leading batch dimensions (of ``x_in``).

    Args:
      model: as in ``regress``.
      x_in: (..., D_in) inputs.
      in_dims: as in ``regress``.

    Returns:
      (..., D_out, D_in) ``d E[x_out | x_in] / d x_in``.
    """
    model, x = _query(model, x_in, in_dims)
    return _regress_jac_auto(model, x)[1]


def regress_jacobian_closed_form(
    model: GMRModel | GMM, x_in, in_dims: Sequence[int] | None = None
) -> jax.Array:
    """Jacobian of ``regress`` in closed form (Eq. 44-51, log domain, any input split).

    Broadcasts over leading batch dimensions (of ``x_in``).

    ``J = sum_k (c^k + S^k x) (dh^k/dx)^T + h^k S^k`` with
    ``dh^k/dx = h^k (g^k - sum_j h^j g^j)``, ``g^k = -(Sigma_ii^k)^-1 (x - mu_i^k)``.

    Args:
      model: as in ``regress``.
      x_in: (..., D_in) inputs.
      in_dims: as in ``regress``.

    Returns:
      (..., D_out, D_in) Jacobian.
    """
    model, x = _query(model, x_in, in_dims)
    return _regress_jac_closed(model, x)[1]


def regress_with_jacobian(
    model: GMRModel | GMM, x_in, in_dims: Sequence[int] | None = None
) -> tuple[jax.Array, jax.Array]:
    """Regression and its closed-form Jacobian in one pass (what an optimiser wants).

    Broadcasts over leading batch dimensions (of ``x_in``).

    Args:
      model: as in ``regress``.
      x_in: (..., D_in) inputs.
      in_dims: as in ``regress``.

    Returns:
      ((..., D_out) regression, (..., D_out, D_in) Jacobian).
    """
    model, x = _query(model, x_in, in_dims)
    return _regress_jac_closed(model, x)


def input_log_prob(model: GMRModel, x_in) -> jax.Array:
    """Log-density of the input marginal ``log sum_k pi^k N(x_in | mu_i^k, Sigma_ii^k)``.

    Broadcasts over leading batch dimensions (of ``x_in``).

    Args:
      model: a ``GMRModel``.
      x_in: (..., D_in) inputs.

    Returns:
      (...,) log-density (for in-domain tests of a query).
    """
    model, x = _query(model, x_in, None)
    return _input_log_prob(model, x)


def input_responsibilities(model: GMRModel, x_in) -> jax.Array:
    """Responsibilities ``h^k(x_in)`` of Eq. 46.

    Broadcasts over leading batch dimensions (of ``x_in``).

    Args:
      model: a ``GMRModel``.
      x_in: (..., D_in) inputs.

    Returns:
      (..., K) responsibilities, summing to 1 over the last axis.
    """
    model, x = _query(model, x_in, None)
    return _input_responsibilities(model, x)
