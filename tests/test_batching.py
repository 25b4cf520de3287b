"""The one broadcasting helper (jaxtoss._batching) against explicit loops."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtoss._batching import batch_shape, broadcast_apply


def _kernel(x, s):
    """One instance: a (3,) vector and a scalar -> a pytree."""
    return {"sum": jnp.sum(x) * s, "scaled": x * s}


def test_broadcast_apply_equals_a_loop():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((4, 1, 3)).astype(np.float32)
    s = rng.standard_normal((5,)).astype(np.float32)
    out = broadcast_apply(_kernel, (x, s), (1, 0))
    assert out["sum"].shape == (4, 5) and out["scaled"].shape == (4, 5, 3)
    for i in range(4):
        for j in range(5):
            ref = _kernel(jnp.asarray(x[i, 0]), s[j])
            np.testing.assert_allclose(out["sum"][i, j], ref["sum"], rtol=1e-6)
            np.testing.assert_allclose(out["scaled"][i, j], ref["scaled"], rtol=1e-6)


def test_scalar_and_empty_batches_and_jit():
    one = broadcast_apply(_kernel, (np.ones(3), 2.0), (1, 0))
    assert one["sum"].shape == () and float(one["sum"]) == 6.0
    empty = broadcast_apply(_kernel, (np.ones((0, 3)), 2.0), (1, 0))
    assert empty["scaled"].shape == (0, 3)
    x = np.arange(30.0).reshape(10, 3)
    jitted = jax.jit(lambda a: broadcast_apply(_kernel, (a, 1.5), (1, 0)))(x)
    np.testing.assert_allclose(jitted["sum"], broadcast_apply(_kernel, (x, 1.5), (1, 0))["sum"])


def test_padding_never_reaches_the_output():
    def kernel(x):
        return jnp.where(x > 0, x, jnp.nan)  # a NaN for the zero padding rows only

    out = broadcast_apply(kernel, (np.arange(1.0, 6.0),), (0,))  # 5 rows, padded to 8
    assert out.shape == (5,) and np.all(np.isfinite(out))


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match="broadcast"):
        batch_shape((np.zeros((2, 3)), np.zeros((3,))), (1, 0))
    with pytest.raises(ValueError, match="at least 1"):
        batch_shape((np.zeros(()),), (1,))
