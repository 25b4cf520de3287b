"""EM fitting of Gaussian mixtures (k-means++ initialisation) and BIC model selection.

How the GMM of the learned inverse throwing map is trained (Sec. 4.1.2: a GMM fitted by
expectation-maximisation, "initialized with k-means", the number of components chosen by BIC).
The mixture and its densities are ``jaxtoss.learning.gmm``; the regression it serves (Eq. 9,
43-51) is ``jaxtoss.learning.regression``.

Where this departs from the paper:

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

Conventions (``docs/conventions.md``): the EM functions take one data set. EM's settings are
one frozen dataclass, ``EMConfig`` (the one source of their defaults, served to Hydra as group
``mixture`` by ``jaxtoss.config``), passed as ``config=`` (static under jit). Randomness enters
through JAX PRNG keys.

The dtype (float32 or float64) follows the data; every EM pass traces its products at
``HIGHEST`` precision, as ``jaxtoss.learning.gmm`` says.

References:
  M. Bombile and A. Billard, "Bimanual dynamic grabbing and tossing of objects onto a moving
  target", Sec. 4.1.2 (the GMM behind the GMR of Eq. 9 and 43, fitted by EM).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.scipy.special import logsumexp

from jaxtoss._checks import check_array, is_traced
from jaxtoss._precision import highest_precision
from jaxtoss.learning.gmm import (
    GMM,
    CholeskyMixture,
    _check_gmm,
    _factorize,
    log_prob,
    n_parameters,
)

__all__ = [
    "EMPTY_COUNT_EPS",
    "BICResult",
    "EMConfig",
    "FitInfo",
    "bic",
    "fit",
    "fit_from",
    "initialize",
    "select_bic",
]

EMPTY_COUNT_EPS = 10
"""A component's count is floored at this many machine epsilons (scikit-learn's rule), so an
empty component keeps a tiny positive weight instead of dividing by zero."""

_MIN_LLOYD_COUNT = 1e-30
"""Floor of a Lloyd cluster's count in the division of its sum (empty clusters keep their
centre anyway)."""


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
