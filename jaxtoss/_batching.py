"""The one broadcasting helper: a single-instance kernel applied over leading batch dimensions.

The numerics of jaxtoss are single-instance kernels (``docs/conventions.md``). Public eager
functions that take batches do the same four things, here once: broadcast the arguments'
leading (batch) dimensions together, flatten them, pad the flat batch to a bucket size (few
distinct sizes, so few compilations; only when not traced, since a caller's jit or vmap
compiles for its shape anyway), ``jax.vmap`` the kernel, and cut and reshape the result.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp

from jaxtoss._checks import bucket_size, is_traced, pad_rows

__all__ = ["Vmapped", "batch_shape", "broadcast_apply"]


def _kernel_key(kernel):
    """A hashable identity of a kernel (a function, or a ``functools.partial`` of one with
    hashable arguments, such as frozen settings), or None."""
    if isinstance(kernel, functools.partial):
        inner = _kernel_key(kernel.func)
        key = (inner, kernel.args, tuple(sorted(kernel.keywords.items())))
    else:
        key = kernel
    try:
        hash(key)
    except TypeError:
        return None
    return key


class Vmapped:
    """``jax.vmap(kernel)`` as a callable that compares equal for equal kernels (the same
    function with equal hashable partial arguments), so that compiled sharded programs are
    cached across calls (``jaxtoss.parallel.shard_apply``)."""

    def __init__(self, kernel: Callable):
        self.kernel = kernel
        self._key = _kernel_key(kernel)

    def __call__(self, *args):
        return jax.vmap(self.kernel)(*args)

    def __hash__(self):
        return hash(self._key) if self._key is not None else id(self)

    def __eq__(self, other):
        if not isinstance(other, Vmapped):
            return NotImplemented
        return self is other or (self._key is not None and self._key == other._key)


def batch_shape(args: Sequence, core_ndims: Sequence[int]) -> tuple[int, ...]:
    """The broadcast leading shape of ``args``, each with ``core_ndims[i]`` trailing core dims.

    Raises:
      ValueError: an argument has fewer dimensions than its core, or the batch shapes do not
        broadcast.
    """
    shapes = []
    for i, (a, c) in enumerate(zip(args, core_ndims, strict=True)):
        shape = jnp.shape(a)
        if len(shape) < c:
            raise ValueError(f"argument {i}: expected at least {c} dimension(s), got {shape}")
        shapes.append(tuple(shape[:len(shape) - c]))
    try:
        return tuple(jnp.broadcast_shapes(*shapes))
    except ValueError:
        raise ValueError(f"batch shapes {shapes} do not broadcast") from None


def broadcast_apply(kernel: Callable, args: Sequence, core_ndims: Sequence[int],
                    fills: Sequence | None = None, *, pad: bool = True, devices=None):
    """``kernel`` over the broadcast leading dimensions of ``args``.

    Args:
      kernel: a single-instance function of one element of each argument (returns a pytree).
      args: the arrays (already cast to their dtype).
      core_ndims: trailing dimensions of each argument that belong to one instance (0 for a
        scalar per instance, 1 for a vector, ...).
      fills: one value per argument for the padding rows (any value the kernel takes without
        trouble); None: zeros.
      pad: pad the flat batch to ``bucket_size`` when not traced.
      devices: None (the default device), or the devices to split the flat batch over
        (``jaxtoss.parallel.device_list``: an int, a list; ignored under a caller's trace);
        the rows equal the single-device ones.

    Returns:
      The kernel's output with the batch shape in front of each leaf.
    """
    args = [jnp.asarray(a) for a in args]
    shape = batch_shape(args, core_ndims)
    n = math.prod(shape)
    flat = []
    for a, c in zip(args, core_ndims, strict=True):
        core = a.shape[a.ndim - c:]
        flat.append(jnp.broadcast_to(a, shape + core).reshape((n,) + core))
    fills = [0.0] * len(flat) if fills is None else list(fills)
    n_pad = bucket_size(n) if pad and n and not is_traced(*args) else n
    flat = pad_rows(n_pad, *zip(flat, fills, strict=True))
    if devices is None or is_traced(*args):
        out = jax.vmap(kernel)(*flat)
    else:
        from jaxtoss import parallel  # noqa: PLC0415 (only batch entry points need it)

        out = parallel.shard_apply(Vmapped(kernel), flat, devices=devices)
    return jax.tree.map(lambda o: o[:n].reshape(shape + o.shape[1:]), out)
