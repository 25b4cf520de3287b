"""Gaussian mixture regression over a batch of queries as matrix products (Eq. 9, 44-51).

The batched kernel of the inverse throwing map (``jaxtoss.learning.throwing_map_model``). The
single-point kernel there (``_gmr_sums``) forms, per component k, the vector
``[1, mu^k, g^k, mu^k (g^k)^T + S^k]`` (``mu^k = c^k + S^k x`` of Eq. 44, ``g^k = -Sigma^-1 (x -
mu_i^k)`` the gradient of ``log N^k``) and reduces it with the weights ``w^k = alpha^k N^k``
(Eq. 46, shifted in the log domain). Vmapped over a batch of B queries that is a weighted
reduction over a ``(B, K, P)`` intermediate, which XLA writes to memory and reduces along a
middle axis: slow on a GPU (memory traffic, reduction layout) and on a CPU alike.

Here every per-component quantity is written as a polynomial of degree <= 2 in the component's
own whitened offset ``z^k = W^k (x - mu_i^k)`` (``W^k = (L^k)^-1``, ``Sigma_ii^k = L^k (L^k)^T``),
with per-component coefficients computed once from the model::

    mu^k  = a^k + A^k z^k,                A^k = S^k L^k,   a^k = mu_o^k
    g^k   = G^k z^k,                      G^k = -(W^k)^T
    mu^k (g^k)^T + S^k = S^k + a^k (G^k z^k)^T + (A^k z^k)(G^k z^k)^T

so that the weighted sums over the components are *one* matrix product per batch::

    sums (B, P) = [w, w z_1, .., w z_D, w z_j z_l (j <= l)] (B, M K) @ C (M K, P)

with ``M = 1 + D + D (D + 1) / 2`` monomials (6 for the throwing map's D_in = 2; 1 + D for the
value alone). The offsets ``z^k`` are O(1) wherever a component's weight matters, so no term
cancels against another (an expansion in raw monomials of x would: ``Sigma^-1 x`` against
``Sigma^-1 mu`` loses a digit per decade of precision of the narrow components); float32
accuracy equals that of the single-point kernel (``tests/test_throwing_map.py`` compares both
with float64). Far from every component (out of domain) the weights sit on the same floor
``exp(-80)`` as in the single-point kernel, so the results are the same finite
extrapolations.

The products run at ``HIGHEST`` precision (``jaxtoss._precision``): TF32 would keep 3 digits
of the sums. Batched kernels: ``x`` is ``(B, D_in)``; ``throwing_map_model`` flattens the
queries' leading dimensions into B. The eager-free kernels here assume a valid ``GMRModel``.

References:
  M. Bombile, A. Billard, "Bimanual dynamic grabbing and tossing of objects onto a moving
  target", Eq. 9 (GMR), 44-51 (its Jacobian).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax
from jax.scipy.linalg import solve_triangular

from jaxtoss._precision import highest_precision
from jaxtoss.learning.regression import GMRModel

__all__ = ["MIN_LOG_WEIGHT", "coefficients", "value", "value_and_jacobian"]

MIN_LOG_WEIGHT = -80.0
"""Floor of a component's log-weight relative to the largest log-normaliser: a query far from
every component (out of domain) stays finite instead of 0 / 0 (the single-point kernel of
``throwing_map_model`` uses the same floor)."""


def _pairs(d: int):
    return [(j, m) for j in range(d) for m in range(j, d)]


@highest_precision
def coefficients(g: GMRModel, with_jacobian: bool) -> jax.Array:
    """The coefficient matrix C of the sums (module docstring).

    Args:
      g: the regression (K components, D_in inputs, D_out outputs).
      with_jacobian: also the Jacobian columns.

    Returns:
      (M K, P): rows are monomial-major (``[1, z_1, .., z_D, z_j z_l]``, each a block of K
      components), columns ``[1, mu (D_out)]`` and, with the Jacobian, ``[g (D_in),
      mu g^T + S (D_out D_in, row-major)]``: ``P = 1 + D_out`` or ``1 + D_out + D_in +
      D_out D_in``.
    """
    k, d_out, d_in = g.gain.shape
    w = g.inputs.whiten
    dtype = w.dtype
    chol = solve_triangular(w, jnp.broadcast_to(jnp.eye(d_in, dtype=dtype), w.shape), lower=True)
    big_a = jnp.einsum("koi,kij->koj", g.gain, chol)  # A^k = S^k L^k
    a = jnp.einsum("koj,kj->ko", big_a, g.whitened_mean) + g.offset_at_center  # mu_o^k
    big_g = -jnp.swapaxes(w, -1, -2)  # g^k = G^k z^k
    zero, one = jnp.zeros((k,), dtype), jnp.ones((k,), dtype)
    outer = [(o, i) for o in range(d_out) for i in range(d_in)]

    def block(c1, mu, grad, jac):
        return jnp.stack([c1, *mu] + ([*grad, *jac] if with_jacobian else []), axis=-1)

    blocks = [block(one, [a[:, o] for o in range(d_out)], [zero] * d_in,
                    [g.gain[:, o, i] for o, i in outer])]
    for j in range(d_in):
        blocks.append(block(zero, [big_a[:, o, j] for o in range(d_out)],
                            [big_g[:, i, j] for i in range(d_in)],
                            [a[:, o] * big_g[:, i, j] for o, i in outer]))
    if with_jacobian:
        for j, m in _pairs(d_in):
            jac = [big_a[:, o, j] * big_g[:, i, m]
                   + (big_a[:, o, m] * big_g[:, i, j] if m != j else 0.0) for o, i in outer]
            blocks.append(block(zero, [zero] * d_out, [zero] * d_in, jac))
    return jnp.concatenate(blocks, axis=0)


@highest_precision
def _sums(g: GMRModel, x, with_jacobian: bool):
    """x: (B, D_in) -> (B, P - 1) normalised sums (``sum_k h^k [...]``, Eq. 46)."""
    d_in = g.gain.shape[-1]
    xc = x - g.center
    w_ = g.inputs.whiten
    # z^k_i = sum_j W^k_ij xc_j - (W^k (mu_i^k - center))_i, each (B, K), elementwise.
    z = [sum(xc[:, j, None] * w_[:, i, j] for j in range(d_in)) - g.whitened_mean[:, i]
         for i in range(d_in)]
    logit = g.inputs.log_norm - 0.5 * sum(zi * zi for zi in z)  # log(alpha^k N^k)
    w = jnp.exp(jnp.maximum(logit - jnp.max(g.inputs.log_norm), MIN_LOG_WEIGHT))
    wz = [w * zi for zi in z]
    mono = [w, *wz]
    if with_jacobian:
        mono += [wz[j] * z[m] for j, m in _pairs(d_in)]
    s = jnp.dot(jnp.concatenate(mono, axis=-1), coefficients(g, with_jacobian),
                precision=lax.Precision.HIGHEST)
    return s[:, 1:] / s[:, :1]


@highest_precision
def value(g: GMRModel, x) -> jax.Array:
    """Eq. 9 over a batch.

    Args:
      g: the regression.
      x: (B, D_in) inputs.

    Returns:
      (B, D_out) ``sum_k h^k(x) (c^k + S^k x)``.
    """
    return _sums(g, x, False)


@highest_precision
def value_and_jacobian(g: GMRModel, x) -> tuple[jax.Array, jax.Array]:
    """Eq. 9 and its closed-form Jacobian (Eq. 44-51, log domain) over a batch.

    Args:
      g: the regression.
      x: (B, D_in) inputs.

    Returns:
      ((B, D_out) value, (B, D_out, D_in) Jacobian), with ``dh^k/dx = h^k (g^k - sum_j h^j
      g^j)`` (Eq. 47 divided through by D) as in the single-point kernel.
    """
    d_out, d_in = g.gain.shape[-2:]
    s = _sums(g, x, True)
    val, h_grad = s[:, :d_out], s[:, d_out:d_out + d_in]
    jac = s[:, d_out + d_in:].reshape(-1, d_out, d_in) - val[:, :, None] * h_grad[:, None, :]
    return val, jac
