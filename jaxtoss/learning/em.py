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
* Several devices (``devices=``): the chunks are split over a one-axis mesh (the last shard
  padded with empty chunks) and every pass runs inside ``jax.shard_map``: each device scans its
  own chunks and the sufficient statistics are summed over the devices (``lax.psum``), so every
  device takes the same M-step and the same stopping decision. k-means++ draws its points with
  Gumbel noise indexed by the global row, so the seeding is the single-device one; the results
  equal the single-device fit to summation-order rounding.
* An empty component keeps its previous mean and covariance and a tiny positive weight
  (its count floored at ``EMPTY_COUNT_EPS`` machine epsilons, as scikit-learn); a covariance
  whose Cholesky factorisation fails keeps its previous value.

Conventions (``docs/conventions.md``): the EM functions take one data set. EM's settings are
one frozen dataclass, ``EMConfig`` (the one source of their defaults, served to Hydra as group
``mixture`` by ``jaxtoss.config``), passed as ``config=`` (static under jit). Randomness enters
through JAX PRNG keys.

The dtype (float32 or float64) follows the data; every EM pass traces its products at
``HIGHEST`` precision, as ``jaxtoss.learning.gmm`` says. The passes themselves (E-step
statistics, M-step, k-means++, Lloyd, the EM loop) are ``jaxtoss.learning.em_passes``; this
module holds the settings, the checks, the compiled programs (one device or sharded) and the
public functions.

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
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

from jaxtoss import parallel
from jaxtoss._checks import check_array, is_traced
from jaxtoss.learning.em_passes import (
    EMPTY_COUNT_EPS,
    _Data,
    _em,
    _initialize,
    _prepare,
    _raw_ll,
    _to_raw,
    _to_std,
)
from jaxtoss.learning.gmm import (
    GMM,
    _check_gmm,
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


# The three EM programs, each ``core(data, *args, n_components, config, n_rows, axis)``: one
# device (``axis`` None) or, inside ``shard_map``, one device's shard of the chunks.


def _initialize_core(data: _Data, key, *, n_components, config, n_rows, axis=None):
    reg = config.reg_covar / data.scale**2
    return _to_raw(_initialize(key, data, n_components, config.kmeans_iterations, reg, n_rows,
                               axis), data)


def _fit_core(data: _Data, key, *, n_components, config, n_rows, axis=None):
    reg = config.reg_covar / data.scale**2

    def one(key):
        init = _initialize(key, data, n_components, config.kmeans_iterations, reg, n_rows, axis)
        return _em(data, init, config.max_iterations, config.tol, reg, axis)

    gmms, lls, iters, convs = lax.map(one, jax.random.split(key, config.n_init))
    best = jnp.argmax(jnp.where(jnp.isfinite(lls), lls, -jnp.inf))
    gmm = jax.tree.map(lambda a: a[best], gmms)
    raw_lls = _raw_ll(lls, data)
    return _to_raw(gmm, data), FitInfo(raw_lls[best], iters[best], convs[best], raw_lls)


def _fit_from_core(data: _Data, init, *, n_components, config, n_rows, axis=None):
    del n_components, n_rows
    reg = config.reg_covar / data.scale**2
    gmm, ll, it, conv = _em(data, _to_std(init, data), config.max_iterations, config.tol, reg,
                            axis)
    ll = _raw_ll(ll, data)
    return _to_raw(gmm, data), FitInfo(ll, it, conv, ll[None])


@functools.partial(jax.jit, static_argnames=("core", "n_components", "config", "n_shards"))
def _prepare_and_run(x, sample_weight, arg, *, core, n_components, config, n_shards=1):
    """One device: prepare and run ``core``; several (``n_shards`` > 1): only prepare."""
    data = _prepare(x, sample_weight, config.chunk_size, n_shards)
    if n_shards > 1:
        return data
    return core(data, arg, n_components=n_components, config=config, n_rows=x.shape[0])


@functools.lru_cache(maxsize=32)
def _sharded_program(core, mesh, n_components: int, config: EMConfig, n_rows: int):
    def run(x, w, loc, scale, n, arg):
        return core(_Data(x, w, loc, scale, n), arg, n_components=n_components, config=config,
                    n_rows=n_rows, axis=parallel.AXIS)

    rows = P(parallel.AXIS)
    return jax.jit(jax.shard_map(run, mesh=mesh, in_specs=(rows, rows, P(), P(), P(), P()),
                                 out_specs=P(), check_vma=False))


def _fit_jit(x, sample_weight, key, n_components: int, config: EMConfig):
    """The one-device fit (traced by the precision tests)."""
    return _prepare_and_run(x, sample_weight, key, core=_fit_core, n_components=n_components,
                            config=config)


def _fit_from_jit(x, sample_weight, init, config: EMConfig):
    """The one-device ``fit_from`` (traced by the precision tests)."""
    return _prepare_and_run(x, sample_weight, init, core=_fit_from_core,
                            n_components=init.means.shape[0], config=config)


def _run(core, x, sample_weight, arg, n_components: int, config: EMConfig, devices):
    """``core`` on one device, or with the chunks split over ``devices``."""
    devs = None if devices is None else parallel.device_list(devices)
    if devs is None or len(devs) == 1:
        with jax.default_device(None if devs is None else devs[0]):
            return _prepare_and_run(x, sample_weight, arg, core=core, n_components=n_components,
                                    config=config)
    mesh = parallel.batch_mesh(devs)
    data = _prepare_and_run(x, sample_weight, None, core=core, n_components=n_components,
                            config=config, n_shards=len(devs))
    rows, whole = NamedSharding(mesh, P(parallel.AXIS)), NamedSharding(mesh, P())
    args = [jax.device_put(a, rows) for a in (data.x, data.w)]
    args += [jax.device_put(a, whole) for a in (data.loc, data.scale, data.n)]
    args.append(jax.tree.map(lambda a: jax.device_put(a, whole), arg))
    program = _sharded_program(core, mesh, n_components, config, int(x.shape[0]))
    return program(*args)


def _em_config(config) -> EMConfig:
    if config is None:
        return EMConfig()
    if not isinstance(config, EMConfig):
        raise TypeError(f"config: expected a jaxtoss.learning.mixture.EMConfig, got "
                        f"{type(config).__name__}")
    return config


def initialize(data, n_components: int, key: jax.Array, *, config: EMConfig | None = None,
               sample_weight=None, devices=None) -> GMM:
    """The EM initialisation used by ``fit``: k-means++ seeding, Lloyd, hard-assignment GMM.

    One data set (not batched).

    Args:
      data: (N, D) training points.
      n_components: K.
      key: a PRNG key.
      config: ``EMConfig`` (uses ``kmeans_iterations``, ``reg_covar``, ``chunk_size``);
        None: the defaults.
      sample_weight: (N,) optional non-negative weights.
      devices: None (the default device), an int (the first that many local devices) or a
        list: the data's chunks are split over them and the statistics summed
        (``jaxtoss.parallel``); equal to the one-device result to summation-order rounding.

    Returns:
      GMM with weights (K,), means (K, D), covariances (K, D, D).
    """
    config = _em_config(config)
    x, sw = _check_data(data, sample_weight, n_components)
    return _run(_initialize_core, x, sw, key, int(n_components), config, devices)


def fit(data, n_components: int, key: jax.Array, *, config: EMConfig | None = None,
        sample_weight=None, devices=None) -> tuple[GMM, FitInfo]:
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
      devices: None (the default device), an int (the first that many local devices) or a
        list: the data's chunks are split over them and the statistics summed
        (``jaxtoss.parallel``); equal to the one-device result to summation-order rounding.

    Returns:
      (GMM with weights (K,), means (K, D), covariances (K, D, D); ``FitInfo``).

    Raises:
      ValueError: non-finite or non-2-D data, n_components not in [1, N].
      TypeError: a config that is not an ``EMConfig``.
    """
    config = _em_config(config)
    x, sw = _check_data(data, sample_weight, n_components)
    return _run(_fit_core, x, sw, key, int(n_components), config, devices)


def fit_from(data, init: GMM, *, config: EMConfig | None = None,
             sample_weight=None, devices=None) -> tuple[GMM, FitInfo]:
    """Run EM from given parameters (same algorithm and criterion as ``fit``).

    One data set (not batched).

    Args:
      data: (N, D) training points.
      init: starting GMM with K components in D dimensions.
      config: ``EMConfig`` (uses ``max_iterations``, ``tol``, ``reg_covar``, ``chunk_size``);
        None: the defaults.
      sample_weight: (N,) optional non-negative weights.
      devices: None (the default device), an int (the first that many local devices) or a
        list: the data's chunks are split over them and the statistics summed
        (``jaxtoss.parallel``); equal to the one-device result to summation-order rounding.

    Returns:
      (fitted GMM, ``FitInfo``).
    """
    config = _em_config(config)
    _check_gmm("init", init)
    x, sw = _check_data(data, sample_weight, 1)
    if x.shape[1] != init.means.shape[1]:
        raise ValueError(f"data: D = {x.shape[1]} but init has D = {init.means.shape[1]}")
    init = GMM(*(jnp.asarray(a, x.dtype) for a in init))
    return _run(_fit_from_core, x, sw, init, init.means.shape[0], config, devices)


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
    devices=None,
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
      devices: as ``fit`` (every candidate's fit is split over them).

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
        gmm, info = fit(x, k, sub, config=config, sample_weight=sw, devices=devices)
        gmms.append(gmm)
        infos.append(info)
        bics.append(-2.0 * n * float(info.log_likelihood) + n_parameters(k, d) * math.log(n))
    bics = np.asarray(bics)
    best = int(np.argmin(bics))
    lls = np.asarray([float(i.log_likelihood) for i in infos])
    return gmms[best], BICResult(cands, bics, lls, best, tuple(gmms), tuple(infos))
