import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from egohmr_jax.nets import pool


def _reference(x, window, stride):
    pad = window // 2
    return nn.max_pool(x, (window, window), strides=(stride, stride), padding=((pad, pad), (pad, pad)))


@pytest.mark.parametrize("shape,window,stride", [((2, 13, 10, 3), 3, 2), ((1, 8, 8, 2), 3, 1), ((2, 9, 11, 4), 5, 2)])
def test_value_and_gradient_match_flax_ties_included(shape, window, stride):
    rng = np.random.default_rng(sum(shape) + window)
    # After a ReLU half the inputs are exact zeros: windows tie, and the gradient must go where
    # select_and_scatter sends it (the first maximum in window order), not be split.
    x = jnp.maximum(jnp.asarray(rng.normal(size=shape), jnp.float32), 0.0)
    probe = jnp.asarray(rng.normal(size=_reference(x, window, stride).shape), jnp.float32)

    def value_and_grad(fn):
        return jax.jit(jax.value_and_grad(lambda x: jnp.sum(fn(x, window, stride) * probe)))(x)

    (want, grad_want), (got, grad_got) = value_and_grad(_reference), value_and_grad(pool.max_pool)
    np.testing.assert_array_equal(pool.max_pool(x, window, stride), _reference(x, window, stride))
    np.testing.assert_allclose(got, want, rtol=1e-6)
    # Equal up to the order in which overlapping windows add into one input (1 ulp); a
    # gradient sent to another tied input would be off by a whole probe value.
    np.testing.assert_allclose(grad_got, grad_want, rtol=1e-6, atol=1e-6)
    assert float(jnp.mean(x == 0)) > 0.3


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="max_pool: expects NHWC x and an odd window"):
        pool.max_pool(jnp.zeros((1, 8, 8, 3)), window=2)
    with pytest.raises(ValueError, match=r"got x \(8, 8, 3\)"):
        pool.max_pool(jnp.zeros((8, 8, 3)))
