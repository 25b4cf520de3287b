"""A pytree of arrays as one flat buffer per dtype: cheap dispatch of per-tick jitted calls.

A jitted call from Python pays per argument leaf and, more, per output leaf (on the dev CPU
~0.4 us an input leaf and ~5 us an output leaf, against tens of microseconds of work for a
control tick). The per-tick programs of a control loop (``jaxtoss.motion.tick``, the MuJoCo C
plant of ``jaxtoss.sim``) therefore keep their state as a few flat buffers, packed and
unpacked inside jit (slices and reshapes: no work for XLA), and donate them to the next call.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["Packing"]


class Packing:
    """The layout of a pytree of arrays as one flat buffer per dtype.

    Hashable (a static argument under jit); two layouts are equal when their tree structure,
    shapes and dtypes are. ``pack`` and ``unpack`` run inside jit.

    Args:
      example: a pytree of arrays or ``jax.ShapeDtypeStruct`` (only shapes and dtypes used).
    """

    def __init__(self, example):
        leaves, self.treedef = jax.tree.flatten(example)
        self.shapes = tuple(tuple(leaf.shape) for leaf in leaves)
        self.dtypes = tuple(jnp.dtype(leaf.dtype) for leaf in leaves)
        self.groups = tuple(sorted({d.name for d in self.dtypes}))
        self._key = (self.treedef, self.shapes, self.dtypes)

    def __hash__(self):
        return hash(self._key)

    def __eq__(self, other):
        return isinstance(other, Packing) and self._key == other._key

    def pack(self, tree) -> tuple:
        """``tree`` (of this layout) as a tuple of 1-D buffers, one per dtype of ``groups``."""
        leaves = self.treedef.flatten_up_to(tree)
        return tuple(jnp.concatenate([jnp.ravel(leaf).astype(g) for leaf, d in
                                      zip(leaves, self.dtypes, strict=True) if d.name == g])
                     for g in self.groups)

    def unpack(self, buffers):
        """The tree ``pack`` made ``buffers`` from."""
        offsets = dict.fromkeys(self.groups, 0)
        leaves = []
        for shape, d in zip(self.shapes, self.dtypes, strict=True):
            n, i = int(np.prod(shape, dtype=int)), offsets[d.name]
            buf = buffers[self.groups.index(d.name)]
            leaves.append(buf[i:i + n].reshape(shape))
            offsets[d.name] = i + n
        return self.treedef.unflatten(leaves)
