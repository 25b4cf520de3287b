"""The Gaussian mixture model: its pytrees, densities, sampling, marginals and files.

A GMM over throwing situations is the model behind the learned inverse throwing map (Sec.
4.1.2); this module holds the mixture itself and its queries on all dimensions: the mixture
density ``sum_k pi^k N(x | mu^k, Sigma^k)`` (the denominator of Eq. 46), the responsibilities
(Eq. 46 on all dimensions), sampling and marginals. Regression on a split of the dimensions
(Eq. 9, 43-51) is ``jaxtoss.learning.regression``; EM fitting and BIC selection are
``jaxtoss.learning.em``; ``jaxtoss.learning.mixture`` gathers all three.

* ``GMM(weights, means, covariances)``: the mixture, any dimension ``D``.
* ``CholeskyMixture``: the Cholesky whitening factors and log normalisers the log-densities
  need (``factorize``); no explicit inverse or determinant of ``Sigma`` is formed.

Conventions (``docs/conventions.md``): the densities broadcast over leading batch dimensions.
Files are written by ``jaxtoss.resources.write_npz`` and read by
``jaxtoss.resources.read_npz``.

Float32 and float64 both work; the dtype follows the data. Every kernel traces its matrix
products at ``HIGHEST`` precision (``jaxtoss._precision.highest_precision``), so that float32
on GPUs does not silently drop to TF32, whatever matmul precision the caller has set.

References:
  M. Bombile and A. Billard, "Bimanual dynamic grabbing and tossing of objects onto a moving
  target", Eq. 9 (GMR), 43 (eta-parameterised GMR), 44-51 (its Jacobian).
"""

from __future__ import annotations

import functools
import math
import os
import pathlib
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import solve_triangular
from jax.scipy.special import logsumexp

from jaxtoss._checks import check_array, is_traced
from jaxtoss._precision import highest_precision
from jaxtoss.resources import read_npz, write_npz

__all__ = [
    "GMM",
    "CholeskyMixture",
    "factorize",
    "load",
    "log_prob",
    "marginal",
    "n_parameters",
    "responsibilities",
    "sample",
    "save",
]

_LOG_2PI = math.log(2.0 * math.pi)

_LOAD_WEIGHT_SUM_TOL = 1e-5
"""``load`` accepts weights summing to 1 within this (float32 files)."""

_LOAD_SYMMETRY_TOL = 1e-6
"""``load`` accepts covariances symmetric within this, relative to their largest entry."""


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
# Marginals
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
