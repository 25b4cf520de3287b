"""Gaussian mixture models in JAX: EM fitting, BIC selection and Gaussian mixture regression.

This module implements the learned inverse throwing map of the paper: a GMM over throwing
situations fitted by expectation-maximisation (Sec. 4.1.2), Gaussian mixture regression (GMR,
Eq. 9 and its eta-parameterised form Eq. 43) and the closed-form Jacobian of the regression
(Appendix 9.1, Eq. 44-51).

Everything is a pure function over small ``NamedTuple`` pytrees:

* ``GMM(weights, means, covariances)``: the mixture, any dimension ``D``.
* ``GMRModel``: what a regression query needs, precomputed once by ``condition(gmm, in_dims)``
  (input-marginal Cholesky whitening factors, log normalisers, regression gains ``S^k`` and
  offsets ``c^k`` of Eq. 44). A query is then two stacked mat-vecs and a log-sum-exp.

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
* EM (the paper: "initialized with k-means") uses greedy k-means++ seeding
  (``2 + log K`` candidates per centre, as scikit-learn) followed by ``kmeans_iterations``
  Lloyd iterations, all in JAX. The data are standardised internally (per-dimension mean and
  scale; ``reg_covar`` is applied in raw units, as in scikit-learn) and every pass over the
  data is chunked, so memory is ``O(chunk_size * K * D)`` besides the data: 1.3e6 x 7 points
  with K = 80 need no ``N x K`` array. Sufficient statistics are accumulated about the
  previous means (shifted sums), which keeps float32 covariances accurate.
* Convergence is scikit-learn's: stop when the change of the mean log-likelihood per sample
  is below ``tol``. ``FitInfo.log_likelihood`` is that of the returned parameters (one extra
  E-step, as scikit-learn's final E-step).
* An empty component keeps its previous mean and covariance and a tiny positive weight
  (its count floored at ``EMPTY_COUNT_EPS`` machine epsilons, as scikit-learn); a covariance
  whose Cholesky factorisation fails keeps its previous value.

Cost of a regression query: the public wrappers validate their arguments eagerly (a host
sync); inside a caller's ``jax.jit`` the checks are skipped, so latency-critical code (the
throwing map) should call ``regress_with_jacobian`` from its own jitted function.

Conventions (``docs/conventions.md``): the densities and regressions broadcast over leading
batch dimensions (``regress`` and friends through ``jaxtoss._batching.broadcast_apply`` over
single-point kernels); the EM functions take one data set. EM's settings are one frozen
dataclass, ``EMConfig`` (the one source of their defaults, served to Hydra as group
``mixture`` by ``jaxtoss.config``), passed as ``config=`` (static under jit). Randomness enters
through JAX PRNG keys. Files are written by ``jaxtoss.resources.write_npz`` and read by
``jaxtoss.resources.read_npz``.

Float32 and float64 both work; the dtype follows the data. Every kernel traces its matrix
products at ``HIGHEST`` precision (``jaxtoss._precision.highest_precision``), so that float32
on GPUs does not silently drop to TF32, whatever matmul precision the caller has set.

References:
  M. Bombile and A. Billard, "Bimanual dynamic grabbing and tossing of objects onto a moving
  target", Eq. 9 (GMR), 43 (eta-parameterised GMR), 44-51 (its Jacobian).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import pathlib
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.scipy.linalg import solve_triangular
from jax.scipy.special import logsumexp

from jaxtoss._batching import broadcast_apply
from jaxtoss._checks import check_array, is_traced
from jaxtoss._precision import highest_precision
from jaxtoss.resources import read_npz, write_npz

__all__ = [
    "EMPTY_COUNT_EPS",
    "GMM",
    "BICResult",
    "CholeskyMixture",
    "EMConfig",
    "FitInfo",
    "GMRModel",
    "bic",
    "condition",
    "factorize",
    "fit",
    "fit_from",
    "initialize",
    "input_log_prob",
    "input_responsibilities",
    "load",
    "log_prob",
    "marginal",
    "n_parameters",
    "regress",
    "regress_jacobian",
    "regress_jacobian_closed_form",
    "regress_with_jacobian",
    "responsibilities",
    "sample",
    "save",
    "select_bic",
]

_LOG_2PI = math.log(2.0 * math.pi)

EMPTY_COUNT_EPS = 10
"""A component's count is floored at this many machine epsilons (scikit-learn's rule), so an
empty component keeps a tiny positive weight instead of dividing by zero."""

_MIN_LLOYD_COUNT = 1e-30
"""Floor of a Lloyd cluster's count in the division of its sum (empty clusters keep their
centre anyway)."""

_LOAD_WEIGHT_SUM_TOL = 1e-5
"""``load`` accepts weights summing to 1 within this (float32 files)."""

_LOAD_SYMMETRY_TOL = 1e-6
"""``load`` accepts covariances symmetric within this, relative to their largest entry."""


@dataclasses.dataclass(frozen=True)
class EMConfig:
    """EM settings of ``fit``, ``fit_from``, ``initialize`` and ``select_bic`` (hashable: static
    under jit; the one source of their defaults, served to Hydra as group ``mixture`` by
    ``jaxtoss.config``). Each function reads the fields it needs.

    Attributes:
      max_iterations: EM iteration budget per restart.
      tol: stop when the mean log-likelihood per sample changes by less than this
        (scikit-learn's criterion).
      reg_covar: added to every covariance diagonal (raw data units, as scikit-learn).
      n_init: k-means++ restarts; the one with the highest final log-likelihood is kept.
      kmeans_iterations: Lloyd iterations after the k-means++ seeding (a fixed count).
      chunk_size: points per chunk of every pass over the data (memory ~ chunk K D floats).

    Raises:
      ValueError: a value out of range, naming the field.
    """

    max_iterations: int = 200
    tol: float = 1e-3
    reg_covar: float = 1e-6
    n_init: int = 1
    kmeans_iterations: int = 10
    chunk_size: int = 65536

    def __post_init__(self):
        for name, low in (("max_iterations", 1), ("n_init", 1), ("kmeans_iterations", 0),
                          ("chunk_size", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not (isinstance(value, int | np.integer)
                                               and value >= low):
                raise ValueError(f"{name}: need an int >= {low}, got {value!r}")
            object.__setattr__(self, name, int(value))
        for name in ("tol", "reg_covar"):
            value = getattr(self, name)
            try:
                number = float(value)
            except (TypeError, ValueError):
                number = math.nan
            if isinstance(value, bool) or not (math.isfinite(number) and number >= 0):
                raise ValueError(f"{name}: need a finite value >= 0, got {value!r}")
            object.__setattr__(self, name, number)


# ----------------------------------------------------------------------------------------------
# Pytrees
# ----------------------------------------------------------------------------------------------


class GMM(NamedTuple):
    """A Gaussian mixture with full covariances.

    Attributes:
      weights: (K,) mixing weights (priors pi^k / alpha^k), non-negative, summing to 1.
      means: (K, D) component means mu^k.
      covariances: (K, D, D) symmetric positive-definite covariances Sigma^k.
    """

    weights: jax.Array
    means: jax.Array
    covariances: jax.Array


class CholeskyMixture(NamedTuple):
    """A mixture in the form the log-densities need (from ``factorize``).

    ``log(pi^k N(x | mu^k, Sigma^k)) = log_norm[k] - |whiten[k] (x - mean[k])|^2 / 2``.

    Attributes:
      log_norm: (K,) ``log pi^k - D/2 log(2 pi) - sum(log diag L^k)``.
      mean: (K, D) component means.
      whiten: (K, D, D) ``(L^k)^-1`` with ``L^k`` the lower Cholesky factor of ``Sigma^k``.
    """

    log_norm: jax.Array
    mean: jax.Array
    whiten: jax.Array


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


class FitInfo(NamedTuple):
    """Diagnostics of one EM fit (the best of the ``n_init`` restarts).

    Attributes:
      log_likelihood: () mean log-likelihood per sample of the returned GMM (weighted mean
        when ``sample_weight`` is given).
      n_iter: () EM iterations run.
      converged: () whether the change of the mean log-likelihood fell below ``tol``.
      all_log_likelihoods: (n_init,) final mean log-likelihood of every restart.
    """

    log_likelihood: jax.Array
    n_iter: jax.Array
    converged: jax.Array
    all_log_likelihoods: jax.Array


class BICResult(NamedTuple):
    """Result of ``select_bic``.

    Attributes:
      n_components: the candidate K, in the order given.
      bic: (n_candidates,) BIC of every candidate (lower is better).
      log_likelihood: (n_candidates,) mean log-likelihood per sample of every candidate.
      best_index: index of the lowest BIC in ``n_components``.
      gmms: the fitted GMM of every candidate.
      infos: the ``FitInfo`` of every candidate.
    """

    n_components: tuple[int, ...]
    bic: np.ndarray
    log_likelihood: np.ndarray
    best_index: int
    gmms: tuple[GMM, ...]
    infos: tuple[FitInfo, ...]


# ----------------------------------------------------------------------------------------------
# Validation (eager; no-ops on tracers)
# ----------------------------------------------------------------------------------------------


def _check_gmm(name: str, gmm: GMM) -> None:
    """Shape checks of a GMM passed to a public entry point."""
    if not isinstance(gmm, GMM):
        raise TypeError(f"{name}: expected a jaxtoss.learning.mixture.GMM, got "
                        f"{type(gmm).__name__}")
    if is_traced(*gmm):
        return
    w, m, c = (np.shape(a) for a in gmm)
    if len(w) != 1 or len(m) != 2 or len(c) != 3 or m[0] != w[0] or c != (m[0], m[1], m[1]):
        raise ValueError(
            f"{name}: expected weights (K,), means (K, D), covariances (K, D, D), "
            f"got {w}, {m}, {c}"
        )


def _check_dims(name: str, dims, d: int) -> tuple[int, ...]:
    """Validate a sequence of distinct dimension indices in [0, d)."""
    try:
        out = tuple(int(i) for i in dims)
    except TypeError as err:
        raise ValueError(f"{name}: expected a sequence of ints, got {dims!r}") from err
    if not out or len(set(out)) != len(out) or any(i < 0 or i >= d for i in out):
        raise ValueError(f"{name}: need distinct indices in [0, {d}), got {out}")
    return out


def _check_in_dims(in_dims, d: int) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """Validate ``in_dims`` against dimension ``d``; return (in_dims, out_dims) as tuples."""
    dims = _check_dims("in_dims", in_dims, d)
    if len(dims) == d:
        raise ValueError(f"in_dims: {dims} leaves no output dimension (D = {d})")
    return dims, tuple(i for i in range(d) if i not in dims)


def _check_data(data, sample_weight, n_components: int):
    """Validate ``fit`` inputs eagerly; return the data as a float array."""
    if not is_traced(data):
        check_array("data", data)
        if np.ndim(data) != 2:
            raise ValueError(f"data: expected shape (N, D), got {np.shape(data)}")
    x = jnp.asarray(data)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.result_type(float))
    n = x.shape[0]
    if not (isinstance(n_components, int | np.integer) and 1 <= n_components <= n):
        raise ValueError(f"n_components: need an int in [1, N = {n}], got {n_components!r}")
    if sample_weight is not None:
        if not is_traced(sample_weight):
            check_array("sample_weight", sample_weight)
            sw = np.asarray(sample_weight, dtype=float)
            if sw.shape != (n,) or np.any(sw < 0) or not np.any(sw > 0):
                raise ValueError(
                    f"sample_weight: need shape ({n},), non-negative, not all zero; "
                    f"got shape {sw.shape}"
                )
        sample_weight = jnp.asarray(sample_weight, x.dtype)
    return x, sample_weight


# ----------------------------------------------------------------------------------------------
# Densities
# ----------------------------------------------------------------------------------------------


@highest_precision
def _factorize(weights, means, covariances) -> CholeskyMixture:
    d = means.shape[-1]
    chol = jnp.linalg.cholesky(covariances)
    eye = jnp.broadcast_to(jnp.eye(d, dtype=means.dtype), chol.shape)
    whiten = solve_triangular(chol, eye, lower=True)
    half_logdet = jnp.sum(jnp.log(jnp.diagonal(chol, axis1=-2, axis2=-1)), axis=-1)
    log_norm = jnp.log(weights) - 0.5 * d * _LOG_2PI - half_logdet
    return CholeskyMixture(log_norm, means, whiten)


@highest_precision
def _component_log_prob(mix: CholeskyMixture, x):
    """x: (..., D) -> (..., K) log(pi^k N(x | mu^k, Sigma^k))."""
    z = jnp.einsum("kij,...kj->...ki", mix.whiten, x[..., None, :] - mix.mean)
    return mix.log_norm - 0.5 * jnp.sum(z * z, axis=-1)


@jax.jit
def factorize(gmm: GMM) -> CholeskyMixture:
    """Cholesky whitening factors and log normalisers of every component.

    Single instance (one GMM); batch with ``jax.vmap``.

    Args:
      gmm: a GMM with K components in D dimensions.

    Returns:
      ``CholeskyMixture`` with log_norm (K,), mean (K, D), whiten (K, D, D).
    """
    return _factorize(*gmm)


@jax.jit
def _log_prob(gmm: GMM, x):
    return logsumexp(_component_log_prob(_factorize(*gmm), x), axis=-1)


@jax.jit
def _responsibilities(gmm: GMM, x):
    return jax.nn.softmax(_component_log_prob(_factorize(*gmm), x), axis=-1)


def log_prob(gmm: GMM, x) -> jax.Array:
    """Log-density of the mixture.

    Broadcasts over leading batch dimensions (of ``x``).

    Args:
      gmm: a GMM with K components in D dimensions.
      x: (..., D) points.

    Returns:
      (...,) ``log sum_k pi^k N(x | mu^k, Sigma^k)``.
    """
    _check_gmm("gmm", gmm)
    check_array("x", x, last_dims=(gmm.means.shape[-1],))
    return _log_prob(gmm, jnp.asarray(x))


def responsibilities(gmm: GMM, x) -> jax.Array:
    """Posterior probability of each component (Eq. 46 on all dimensions).

    Broadcasts over leading batch dimensions (of ``x``).

    Args:
      gmm: a GMM with K components in D dimensions.
      x: (..., D) points.

    Returns:
      (..., K) responsibilities, summing to 1 over the last axis.
    """
    _check_gmm("gmm", gmm)
    check_array("x", x, last_dims=(gmm.means.shape[-1],))
    return _responsibilities(gmm, jnp.asarray(x))


@functools.partial(jax.jit, static_argnames=("n",))
@highest_precision
def _sample(gmm: GMM, key, n: int):
    k_comp, k_norm = jax.random.split(key)
    comp = jax.random.categorical(k_comp, jnp.log(gmm.weights), shape=(n,))
    chol = jnp.linalg.cholesky(gmm.covariances)
    eps = jax.random.normal(k_norm, (n, gmm.means.shape[-1]), gmm.means.dtype)
    return gmm.means[comp] + jnp.einsum("nij,nj->ni", chol[comp], eps)


def sample(gmm: GMM, key: jax.Array, n: int) -> jax.Array:
    """Draw samples from the mixture.

    Single instance (one GMM, ``n`` draws).

    Args:
      gmm: a GMM with K components in D dimensions.
      key: a PRNG key.
      n: number of samples.

    Returns:
      (n, D) samples, dtype of ``gmm.means``.
    """
    _check_gmm("gmm", gmm)
    if not (isinstance(n, int | np.integer) and n >= 0):
        raise ValueError(f"n: need an int >= 0, got {n!r}")
    return _sample(gmm, key, int(n))


def n_parameters(n_components: int, dim: int) -> int:
    """Free parameters of a full-covariance GMM: ``(K - 1) + K D + K D (D + 1) / 2``."""
    return (n_components - 1) + n_components * dim + n_components * dim * (dim + 1) // 2


# ----------------------------------------------------------------------------------------------
# Gaussian mixture regression (Eq. 9, 43-51)
# ----------------------------------------------------------------------------------------------


def marginal(gmm: GMM, dims: Sequence[int]) -> GMM:
    """Marginal of the mixture over ``dims`` (in that order).

    Single instance (one GMM).

    Args:
      gmm: a GMM with K components in D dimensions.
      dims: (D_m,) indices of the kept dimensions.

    Returns:
      GMM with weights (K,), means (K, D_m), covariances (K, D_m, D_m).
    """
    _check_gmm("gmm", gmm)
    idx = np.asarray(_check_dims("dims", dims, gmm.means.shape[-1]))
    return GMM(gmm.weights, gmm.means[:, idx], gmm.covariances[:, idx[:, None], idx[None, :]])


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


# ----------------------------------------------------------------------------------------------
# EM
# ----------------------------------------------------------------------------------------------


class _Data(NamedTuple):
    """Standardised, padded and chunked data."""

    x: jax.Array  # (n_chunks, C, D) standardised points (padding rows are zero)
    w: jax.Array  # (n_chunks, C) sample weights, mean 1 over real rows, 0 on padding
    loc: jax.Array  # (D,) the data mean that was subtracted
    scale: jax.Array  # (D,) the scale that was divided out
    n: jax.Array  # () total weight (= N)


@highest_precision
def _prepare(x, sample_weight, chunk_size: int) -> _Data:
    n, d = x.shape
    w = jnp.ones((n,), x.dtype) if sample_weight is None else sample_weight.astype(x.dtype)
    w = w * (n / jnp.sum(w))
    loc = jnp.sum(w[:, None] * x, axis=0) / n
    var = jnp.sum(w[:, None] * (x - loc) ** 2, axis=0) / n
    scale = jnp.where(var > 0, jnp.sqrt(var), 1.0).astype(x.dtype)
    xs = (x - loc) / scale
    c = min(chunk_size, n)
    n_chunks = -(-n // c)
    pad = n_chunks * c - n
    xs = jnp.pad(xs, ((0, pad), (0, 0))).reshape(n_chunks, c, d)
    w = jnp.pad(w, (0, pad)).reshape(n_chunks, c)
    return _Data(xs, w, loc, scale, jnp.asarray(n, x.dtype))


@highest_precision
def _stats_pass(data: _Data, shift, resp_fn):
    """One chunked pass: weighted sufficient statistics about ``shift`` (K, D).

    Returns (nk (K,), s1 (K, D), s2 (K, D, D), total log-likelihood ()).
    """
    k, d = shift.shape
    dt = data.x.dtype

    def step(acc, chunk):
        x, w = chunk
        diff = x[:, None, :] - shift  # (C, K, D)
        r, ll = resp_fn(diff)
        rw = r * w[:, None]
        nk, s1, s2, tot = acc
        return (
            nk + jnp.sum(rw, axis=0),
            s1 + jnp.einsum("ck,ckd->kd", rw, diff),
            s2 + jnp.einsum("ck,ckd,cke->kde", rw, diff, diff),
            tot + jnp.sum(w * ll),
        ), None

    zero = (jnp.zeros((k,), dt), jnp.zeros((k, d), dt), jnp.zeros((k, d, d), dt), jnp.zeros((), dt))
    acc, _ = lax.scan(step, zero, (data.x, data.w))
    return acc


def _hard_resp(diff):
    d2 = jnp.sum(diff * diff, axis=-1)
    return jax.nn.one_hot(jnp.argmin(d2, axis=-1), diff.shape[1], dtype=diff.dtype), jnp.zeros(
        diff.shape[:1], diff.dtype
    )


def _soft_resp(mix: CholeskyMixture):
    @highest_precision
    def fn(diff):
        z = jnp.einsum("kij,ckj->cki", mix.whiten, diff)
        logp = mix.log_norm - 0.5 * jnp.sum(z * z, axis=-1)
        ll = logsumexp(logp, axis=-1)
        return jnp.exp(logp - ll[:, None]), ll

    return fn


@highest_precision
def _m_step(stats, shift, prev_cov, reg):
    """Weights, means, covariances from shifted sums; empty components keep the previous ones."""
    nk, s1, s2, _ = stats
    dt = nk.dtype
    tiny = EMPTY_COUNT_EPS * jnp.finfo(dt).eps
    empty = nk < tiny
    nk = nk + tiny
    delta = s1 / nk[:, None]
    means = jnp.where(empty[:, None], shift, shift + delta)
    cov = s2 / nk[:, None, None] - delta[:, :, None] * delta[:, None, :]
    cov = 0.5 * (cov + jnp.swapaxes(cov, -1, -2)) + jnp.diag(reg)
    cov = jnp.where(empty[:, None, None], prev_cov, cov)
    ok = jnp.all(jnp.isfinite(jnp.linalg.cholesky(cov)), axis=(-1, -2))
    cov = jnp.where(ok[:, None, None], cov, prev_cov)
    return GMM(nk / jnp.sum(nk), means, cov)


@highest_precision
def _kmeans_pp(key, data: _Data, k: int):
    """Greedy k-means++ seeding (weighted D^2 sampling, 2 + log K trials per centre)."""
    x = data.x.reshape(-1, data.x.shape[-1])
    w = data.w.reshape(-1)
    n_trials = 2 + int(math.log(k))
    key, sub = jax.random.split(key)
    first = jax.random.categorical(sub, jnp.log(w))
    d2 = jnp.sum((x - x[first]) ** 2, axis=-1)
    centers = jnp.zeros((k, x.shape[-1]), x.dtype).at[0].set(x[first])

    def body(j, carry):
        centers, d2, key = carry
        key, sub = jax.random.split(key)
        pot = w * d2
        logits = jnp.where(jnp.sum(pot) > 0, jnp.log(pot), jnp.log(w))
        cand = jax.random.categorical(sub, logits, shape=(n_trials,))
        dc = jnp.sum((x[:, None, :] - x[cand]) ** 2, axis=-1)  # (N, n_trials)
        dc = jnp.minimum(d2[:, None], dc)
        best = jnp.argmin(jnp.sum(w[:, None] * dc, axis=0))
        return centers.at[j].set(x[cand[best]]), dc[:, best], key

    centers, _, _ = lax.fori_loop(1, k, body, (centers, d2, key))
    return centers


@highest_precision
def _lloyd(data: _Data, centers):
    """One Lloyd iteration (chunked); an empty cluster keeps its centre.

    Squared distances by the expansion ``|x|^2 - 2 x.c + |c|^2`` (one GEMM per chunk): the data
    are standardised, and only the arg-min is used.
    """
    k, d = centers.shape
    c2 = jnp.sum(centers**2, axis=-1)

    def step(acc, chunk):
        x, w = chunk
        d2 = c2 - 2.0 * jnp.dot(x, centers.T)  # |x|^2 does not change argmin
        onehot = jax.nn.one_hot(jnp.argmin(d2, axis=-1), k, dtype=x.dtype) * w[:, None]
        return (acc[0] + jnp.sum(onehot, axis=0), acc[1] + jnp.dot(onehot.T, x)), None

    zero = (jnp.zeros((k,), centers.dtype), jnp.zeros((k, d), centers.dtype))
    (nk, s), _ = lax.scan(step, zero, (data.x, data.w))
    return jnp.where((nk > 0)[:, None], s / jnp.maximum(nk, _MIN_LLOYD_COUNT)[:, None], centers)


@highest_precision
def _initialize(key, data: _Data, k: int, kmeans_iterations: int, reg):
    """k-means++ and Lloyd in standardised space; a GMM from the final hard assignment."""
    centers = lax.fori_loop(0, kmeans_iterations, lambda _, c: _lloyd(data, c),
                            _kmeans_pp(key, data, k))
    eye = jnp.broadcast_to(jnp.eye(centers.shape[-1], dtype=centers.dtype), (k,) + reg.shape * 2)
    return _m_step(_stats_pass(data, centers, _hard_resp), centers, eye, reg)


@highest_precision
def _em(data: _Data, init: GMM, max_iterations: int, tol, reg):
    """EM in standardised space from ``init``; returns (GMM, mean ll, n_iter, converged)."""
    dt = data.x.dtype

    def e_m(gmm):
        stats = _stats_pass(data, gmm.means, _soft_resp(_factorize(*gmm)))
        return _m_step(stats, gmm.means, gmm.covariances, reg), stats[3] / data.n

    def cond(state):
        _, _, it, conv = state
        return (it < max_iterations) & ~conv

    def body(state):
        gmm, prev, it, _ = state
        new, ll = e_m(gmm)
        return new, ll, it + 1, jnp.abs(ll - prev) < tol

    state = (init, jnp.asarray(-jnp.inf, dt), jnp.asarray(0, jnp.int32), jnp.asarray(False))
    gmm, _, n_iter, converged = lax.while_loop(cond, body, state)
    final_ll = _stats_pass(data, gmm.means, _soft_resp(_factorize(*gmm)))[3] / data.n
    return gmm, final_ll, n_iter, converged


def _to_raw(gmm: GMM, data: _Data) -> GMM:
    s = data.scale
    return GMM(
        gmm.weights, data.loc + s * gmm.means, gmm.covariances * s[:, None] * s[None, :]
    )


def _to_std(gmm: GMM, data: _Data) -> GMM:
    s = data.scale
    return GMM(
        gmm.weights, (gmm.means - data.loc) / s, gmm.covariances / (s[:, None] * s[None, :])
    )


def _raw_ll(ll_std, data: _Data):
    return ll_std - jnp.sum(jnp.log(data.scale))


@functools.partial(jax.jit, static_argnames=("n_components", "config"))
def _initialize_jit(x, sample_weight, key, n_components: int, config: EMConfig):
    data = _prepare(x, sample_weight, config.chunk_size)
    reg = config.reg_covar / data.scale**2
    return _to_raw(_initialize(key, data, n_components, config.kmeans_iterations, reg), data)


@functools.partial(jax.jit, static_argnames=("n_components", "config"))
def _fit_jit(x, sample_weight, key, n_components: int, config: EMConfig):
    data = _prepare(x, sample_weight, config.chunk_size)
    reg = config.reg_covar / data.scale**2

    def one(key):
        init = _initialize(key, data, n_components, config.kmeans_iterations, reg)
        return _em(data, init, config.max_iterations, config.tol, reg)

    gmms, lls, iters, convs = lax.map(one, jax.random.split(key, config.n_init))
    best = jnp.argmax(jnp.where(jnp.isfinite(lls), lls, -jnp.inf))
    gmm = jax.tree.map(lambda a: a[best], gmms)
    raw_lls = _raw_ll(lls, data)
    return _to_raw(gmm, data), FitInfo(raw_lls[best], iters[best], convs[best], raw_lls)


@functools.partial(jax.jit, static_argnames=("config",))
def _fit_from_jit(x, sample_weight, init, config: EMConfig):
    data = _prepare(x, sample_weight, config.chunk_size)
    reg = config.reg_covar / data.scale**2
    gmm, ll, it, conv = _em(data, _to_std(init, data), config.max_iterations, config.tol, reg)
    ll = _raw_ll(ll, data)
    return _to_raw(gmm, data), FitInfo(ll, it, conv, ll[None])


def _em_config(config) -> EMConfig:
    if config is None:
        return EMConfig()
    if not isinstance(config, EMConfig):
        raise TypeError(f"config: expected a jaxtoss.learning.mixture.EMConfig, got "
                        f"{type(config).__name__}")
    return config


def initialize(data, n_components: int, key: jax.Array, *, config: EMConfig | None = None,
               sample_weight=None) -> GMM:
    """The EM initialisation used by ``fit``: k-means++ seeding, Lloyd, hard-assignment GMM.

    One data set (not batched).

    Args:
      data: (N, D) training points.
      n_components: K.
      key: a PRNG key.
      config: ``EMConfig`` (uses ``kmeans_iterations``, ``reg_covar``, ``chunk_size``);
        None: the defaults.
      sample_weight: (N,) optional non-negative weights.

    Returns:
      GMM with weights (K,), means (K, D), covariances (K, D, D).
    """
    config = _em_config(config)
    x, sw = _check_data(data, sample_weight, n_components)
    return _initialize_jit(x, sw, key, int(n_components), config)


def fit(data, n_components: int, key: jax.Array, *, config: EMConfig | None = None,
        sample_weight=None) -> tuple[GMM, FitInfo]:
    """Fit a full-covariance GMM by EM (jitted; one compiled program per K and config).

    One data set (not batched). Memory besides the data: ``O(chunk_size * n_components * D)``
    floats per pass.

    Args:
      data: (N, D) training points, float32 or float64 (the result has the same dtype).
      n_components: K.
      key: a PRNG key; restart ``i`` seeds k-means++ with ``jax.random.split(key, n_init)[i]``.
      config: ``EMConfig`` (all fields); None: the defaults.
      sample_weight: (N,) optional non-negative weights (log-likelihoods become weighted
        means).

    Returns:
      (GMM with weights (K,), means (K, D), covariances (K, D, D); ``FitInfo``).

    Raises:
      ValueError: non-finite or non-2-D data, n_components not in [1, N].
      TypeError: a config that is not an ``EMConfig``.
    """
    config = _em_config(config)
    x, sw = _check_data(data, sample_weight, n_components)
    return _fit_jit(x, sw, key, int(n_components), config)


def fit_from(data, init: GMM, *, config: EMConfig | None = None,
             sample_weight=None) -> tuple[GMM, FitInfo]:
    """Run EM from given parameters (same algorithm and criterion as ``fit``).

    One data set (not batched).

    Args:
      data: (N, D) training points.
      init: starting GMM with K components in D dimensions.
      config: ``EMConfig`` (uses ``max_iterations``, ``tol``, ``reg_covar``, ``chunk_size``);
        None: the defaults.
      sample_weight: (N,) optional non-negative weights.

    Returns:
      (fitted GMM, ``FitInfo``).
    """
    config = _em_config(config)
    _check_gmm("init", init)
    x, sw = _check_data(data, sample_weight, 1)
    if x.shape[1] != init.means.shape[1]:
        raise ValueError(f"data: D = {x.shape[1]} but init has D = {init.means.shape[1]}")
    init = GMM(*(jnp.asarray(a, x.dtype) for a in init))
    return _fit_from_jit(x, sw, init, config)


def bic(gmm: GMM, data, sample_weight=None) -> jax.Array:
    """Bayesian information criterion ``-2 sum_n w_n log p(x_n) + n_params log N``.

    One data set (not batched).

    Args:
      gmm: a GMM with K components in D dimensions.
      data: (N, D) points.
      sample_weight: (N,) optional weights, rescaled to sum to N.

    Returns:
      () BIC (lower is better).
    """
    x, sw = _check_data(data, sample_weight, 1)
    lp = log_prob(gmm, x)
    n = x.shape[0]
    total = jnp.sum(lp) if sw is None else jnp.sum(sw * lp) * (n / jnp.sum(sw))
    k, d = gmm.means.shape
    return -2.0 * total + n_parameters(k, d) * math.log(n)


def select_bic(
    data,
    candidates: Sequence[int],
    key: jax.Array,
    *,
    config: EMConfig | None = None,
    sample_weight=None,
) -> tuple[GMM, BICResult]:
    """Fit one GMM per candidate K and keep the one of lowest BIC.

    One data set (not batched).

    Args:
      data: (N, D) training points.
      candidates: the K to try.
      key: a PRNG key (split over the candidates).
      config: ``EMConfig`` of every ``fit``; None: the defaults.
      sample_weight: (N,) optional non-negative weights, rescaled to sum to N; the BIC is then
        ``-2 N (weighted mean log-likelihood) + n_params log N``.

    Returns:
      (best GMM, ``BICResult``).
    """
    cands = tuple(int(k) for k in candidates)
    if not cands:
        raise ValueError("candidates: need at least one K")
    x, sw = _check_data(data, sample_weight, max(cands))
    n, d = x.shape
    gmms, infos, bics = [], [], []
    for k, sub in zip(cands, jax.random.split(key, len(cands)), strict=True):
        gmm, info = fit(x, k, sub, config=config, sample_weight=sw)
        gmms.append(gmm)
        infos.append(info)
        bics.append(-2.0 * n * float(info.log_likelihood) + n_parameters(k, d) * math.log(n))
    bics = np.asarray(bics)
    best = int(np.argmin(bics))
    lls = np.asarray([float(i.log_likelihood) for i in infos])
    return gmms[best], BICResult(cands, bics, lls, best, tuple(gmms), tuple(infos))


# ----------------------------------------------------------------------------------------------
# Files
# ----------------------------------------------------------------------------------------------

_KEYS = ("weights", "means", "covariances")


def save(path: str | os.PathLike, gmm: GMM) -> pathlib.Path:
    """Write a GMM to ``.npz`` (keys weights, means, covariances; atomically, through
    ``jaxtoss.resources.write_npz``).

    Args:
      path: destination file; ``.npz`` is appended by numpy when missing.
      gmm: the GMM.

    Returns:
      The path written.
    """
    _check_gmm("gmm", gmm)
    return write_npz(path, dict(zip(_KEYS, gmm, strict=True)))


def load(path: str | os.PathLike) -> GMM:
    """Read and validate a GMM written by ``save``.

    Args:
      path: the ``.npz`` file.

    Returns:
      GMM with the stored dtype (float32 when x64 is off).

    Raises:
      FileNotFoundError: the file does not exist (the message names it).
      ValueError: the file is not a readable ``.npz``, or a key is missing, or the shapes
        disagree, or values are non-finite, or the weights are negative or do not sum to 1, or
        a covariance is not symmetric positive-definite; the message names the file.
    """
    path = pathlib.Path(path)
    raw = read_npz(path, _KEYS, "GMM")
    w, m, c = (raw[k] for k in _KEYS)
    _validate_arrays(str(path), w, m, c)
    return GMM(jnp.asarray(w), jnp.asarray(m), jnp.asarray(c))


def _validate_arrays(name: str, w, m, c) -> None:
    def bad(what):
        raise ValueError(f"GMM file {name!r}: {what}")

    if w.ndim != 1 or m.ndim != 2 or c.ndim != 3:
        bad(f"bad shapes: weights {w.shape}, means {m.shape}, covariances {c.shape}")
    k, d = m.shape
    if w.shape != (k,) or c.shape != (k, d, d) or k < 1 or d < 1:
        bad(f"bad shapes: weights {w.shape}, means {m.shape}, covariances {c.shape}")
    for key, a in zip(_KEYS, (w, m, c), strict=True):
        if not np.issubdtype(a.dtype, np.floating):
            bad(f"{key} has dtype {a.dtype}, expected floating point")
        if not np.all(np.isfinite(a)):
            bad(f"{key} has non-finite values")
    if np.any(w < 0) or abs(float(np.sum(w, dtype=np.float64)) - 1.0) > _LOAD_WEIGHT_SUM_TOL:
        bad(f"weights must be non-negative and sum to 1 (sum {float(np.sum(w)):.8g})")
    c64 = c.astype(np.float64)
    asym = np.max(np.abs(c64 - np.swapaxes(c64, -1, -2)), axis=(-1, -2))
    scale = np.max(np.abs(c64), axis=(-1, -2))
    for i in range(k):
        if asym[i] > _LOAD_SYMMETRY_TOL * scale[i]:
            bad(f"covariance {i} is not symmetric")
        try:
            np.linalg.cholesky(c64[i])
        except np.linalg.LinAlgError:
            bad(f"covariance {i} is not positive-definite")
