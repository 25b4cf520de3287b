"""The passes of EM over chunked data, on one device or on one device's shard.

The kernels behind ``jaxtoss.learning.em`` (the GMM of Sec. 4.1.2, fitted by EM "initialized
with k-means"): the standardised, chunked data layout (``_Data``), the E-step's sufficient
statistics (``_stats_pass``), the M-step (``_m_step``), greedy k-means++ seeding and Lloyd
iterations (``_kmeans_pp``, ``_lloyd``, ``_initialize``) and the EM loop (``_em``).

Every pass takes ``axis``: None on one device; inside ``jax.shard_map`` the name of the mesh
axis the chunks are split over, and the per-device sums are then summed over it
(``lax.psum``), so every device holds the whole statistics and takes the same M-step and the
same stopping decision. k-means++ draws rows by a Gumbel arg-max whose noise is indexed by
the global row (``_draw``), so its seeding does not depend on the chunking or the device
count. Every product is traced at ``HIGHEST`` precision.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax
from jax.scipy.special import logsumexp

from jaxtoss._precision import highest_precision
from jaxtoss.learning.gmm import GMM, CholeskyMixture, _factorize

EMPTY_COUNT_EPS = 10
"""A component's count is floored at this many machine epsilons (scikit-learn's rule), so an
empty component keeps a tiny positive weight instead of dividing by zero."""

_MIN_LLOYD_COUNT = 1e-30
"""Floor of a Lloyd cluster's count in the division of its sum (empty clusters keep their
centre anyway)."""


class _Data(NamedTuple):
    """Standardised, padded and chunked data (on one device, or one device's shard)."""

    x: jax.Array  # (n_chunks, C, D) standardised points (padding rows are zero)
    w: jax.Array  # (n_chunks, C) sample weights, mean 1 over real rows, 0 on padding
    loc: jax.Array  # (D,) the data mean that was subtracted
    scale: jax.Array  # (D,) the scale that was divided out
    n: jax.Array  # () total weight (= N)


def _total(tree, axis):
    """Sum a pytree of per-device partial sums over the mesh axis (nothing on one device)."""
    return tree if axis is None else jax.tree.map(lambda a: lax.psum(a, axis), tree)


@highest_precision
def _prepare(x, sample_weight, chunk_size: int, n_shards: int = 1) -> _Data:
    """Standardise, pad and chunk; the chunk count is a multiple of ``n_shards`` (empty chunks
    of zero weight at the end)."""
    n, d = x.shape
    w = jnp.ones((n,), x.dtype) if sample_weight is None else sample_weight.astype(x.dtype)
    w = w * (n / jnp.sum(w))
    loc = jnp.sum(w[:, None] * x, axis=0) / n
    var = jnp.sum(w[:, None] * (x - loc) ** 2, axis=0) / n
    scale = jnp.where(var > 0, jnp.sqrt(var), 1.0).astype(x.dtype)
    xs = (x - loc) / scale
    c = min(chunk_size, -(-n // n_shards))
    n_chunks = -(-n // (c * n_shards)) * n_shards
    pad = n_chunks * c - n
    xs = jnp.pad(xs, ((0, pad), (0, 0))).reshape(n_chunks, c, d)
    w = jnp.pad(w, (0, pad)).reshape(n_chunks, c)
    return _Data(xs, w, loc, scale, jnp.asarray(n, x.dtype))


@highest_precision
def _stats_pass(data: _Data, shift, resp_fn, axis=None):
    """One chunked pass: weighted sufficient statistics about ``shift`` (K, D), summed over
    the devices of ``axis``.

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
    return _total(acc, axis)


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


class _Rows(NamedTuple):
    """The flat rows one device holds: ``x`` (R, D), ``w`` (R,), and where they start in the
    whole (padded) data; ``n_rows`` real rows in all (static)."""

    x: jax.Array
    w: jax.Array
    start: jax.Array
    n_rows: int
    axis: str | None


def _rows(data: _Data, n_rows: int, axis) -> _Rows:
    x = data.x.reshape(-1, data.x.shape[-1])
    start = 0 if axis is None else lax.axis_index(axis) * x.shape[0]
    return _Rows(x, data.w.reshape(-1), jnp.asarray(start), n_rows, axis)


def _draw(key, rows: _Rows, logits, shape=()):
    """Global row indices drawn from ``softmax(logits)`` over all devices' rows (``shape``).

    Gumbel arg-max, as ``jax.random.categorical``, with the noise drawn for the ``n_rows`` real
    rows by their global index: the draw does not depend on the chunking or the device count.
    """
    local = logits.shape[-1]
    total = local if rows.axis is None else local * lax.axis_size(rows.axis)
    g = jax.random.gumbel(key, shape + (rows.n_rows,), logits.dtype)
    g = jnp.pad(g, [(0, 0)] * len(shape) + [(0, total - rows.n_rows)],
                constant_values=-jnp.inf)
    if rows.axis is not None:
        g = lax.dynamic_slice_in_dim(g, rows.start, local, axis=-1)
    score = logits + g
    index, best = jnp.argmax(score, axis=-1) + rows.start, jnp.max(score, axis=-1)
    if rows.axis is None:
        return index
    bests = lax.all_gather(best, rows.axis)  # (n_devices, *shape): first maximum wins
    indices = lax.all_gather(index, rows.axis)
    return jnp.take_along_axis(indices, jnp.argmax(bests, axis=0)[None], axis=0)[0]


def _take(rows: _Rows, index):
    """The points at global row ``index`` (any shape), from whichever device holds them."""
    i = index - rows.start
    mine = (i >= 0) & (i < rows.x.shape[0])
    x = jnp.where(mine[..., None], rows.x[jnp.clip(i, 0, rows.x.shape[0] - 1)], 0.0)
    return _total(x, rows.axis)


@highest_precision
def _kmeans_pp(key, data: _Data, k: int, n_rows: int, axis=None):
    """Greedy k-means++ seeding (weighted D^2 sampling, 2 + log K trials per centre)."""
    rows = _rows(data, n_rows, axis)
    x, w = rows.x, rows.w
    n_trials = 2 + int(math.log(k))
    key, sub = jax.random.split(key)
    first = _take(rows, _draw(sub, rows, jnp.log(w)))
    d2 = jnp.sum((x - first) ** 2, axis=-1)
    centers = jnp.zeros((k, x.shape[-1]), x.dtype).at[0].set(first)

    def body(j, carry):
        centers, d2, key = carry
        key, sub = jax.random.split(key)
        pot = w * d2
        logits = jnp.where(_total(jnp.sum(pot), axis) > 0, jnp.log(pot), jnp.log(w))
        cand = _take(rows, _draw(sub, rows, logits, (n_trials,)))  # (n_trials, D)
        dc = jnp.sum((x[:, None, :] - cand) ** 2, axis=-1)  # (R, n_trials)
        dc = jnp.minimum(d2[:, None], dc)
        best = jnp.argmin(_total(jnp.sum(w[:, None] * dc, axis=0), axis))
        return centers.at[j].set(cand[best]), dc[:, best], key

    centers, _, _ = lax.fori_loop(1, k, body, (centers, d2, key))
    return centers


@highest_precision
def _lloyd(data: _Data, centers, axis=None):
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
    nk, s = _total((nk, s), axis)
    return jnp.where((nk > 0)[:, None], s / jnp.maximum(nk, _MIN_LLOYD_COUNT)[:, None], centers)


@highest_precision
def _initialize(key, data: _Data, k: int, kmeans_iterations: int, reg, n_rows: int, axis=None):
    """k-means++ and Lloyd in standardised space; a GMM from the final hard assignment."""
    centers = lax.fori_loop(0, kmeans_iterations, lambda _, c: _lloyd(data, c, axis),
                            _kmeans_pp(key, data, k, n_rows, axis))
    eye = jnp.broadcast_to(jnp.eye(centers.shape[-1], dtype=centers.dtype), (k,) + reg.shape * 2)
    return _m_step(_stats_pass(data, centers, _hard_resp, axis), centers, eye, reg)


@highest_precision
def _em(data: _Data, init: GMM, max_iterations: int, tol, reg, axis=None):
    """EM in standardised space from ``init``; returns (GMM, mean ll, n_iter, converged)."""
    dt = data.x.dtype

    def e_m(gmm):
        stats = _stats_pass(data, gmm.means, _soft_resp(_factorize(*gmm)), axis)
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
    final_ll = _stats_pass(data, gmm.means, _soft_resp(_factorize(*gmm)), axis)[3] / data.n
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
