import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax

from egohmr_jax.nets import conv as conv_lib


def _lax_conv(x, kernel, stride):
    pad = kernel.shape[0] // 2
    return lax.conv_general_dilated(x, kernel, (stride, stride), [(pad, pad)] * 2,
                                    dimension_numbers=("NHWC", "HWIO", "NHWC"))


# (input size, kernel, stride, C_in): odd sizes meet the bounds of strided views; C_in 3 takes
# the concatenated-patch product (the stem's), 16 and 20 the per-view products.
CASES = [(13, 3, 1, 16), (13, 3, 2, 20), (15, 7, 2, 3), (9, 1, 1, 16), (10, 5, 2, 3)]


@pytest.mark.parametrize("size,k,stride,c_in", CASES)
def test_value_and_both_gradients_match_the_lax_convolution(size, k, stride, c_in):
    with jax.enable_x64(True):
        rng = np.random.default_rng(size + k + stride + c_in)
        x = jnp.asarray(rng.normal(size=(2, size, size + 2, c_in)))
        kernel = jnp.asarray(rng.normal(size=(k, k, c_in, 6)))
        probe = jnp.asarray(rng.normal(size=_lax_conv(x, kernel, stride).shape))

        def loss(fn):
            return jax.jit(jax.value_and_grad(lambda x, w: jnp.sum(jnp.sin(fn(x, w, stride)) * probe), argnums=(0, 1)))

        (want, (dx_want, dw_want)), (got, (dx_got, dw_got)) = loss(_lax_conv)(x, kernel), loss(conv_lib.conv)(x, kernel)
        np.testing.assert_allclose(got, want, rtol=1e-12)
        np.testing.assert_allclose(dx_got, dx_want, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(dw_got, dw_want, rtol=1e-10, atol=1e-12)
        assert dw_got.dtype == kernel.dtype == jnp.float64


def test_the_weight_gradient_is_no_convolution():
    # XLA's convolution stays for the forward and the input gradient only.
    x, kernel = jnp.zeros((1, 12, 12, 16)), jnp.zeros((3, 3, 16, 8))
    grads = jax.make_jaxpr(jax.grad(lambda x, w: jnp.sum(conv_lib.conv(x, w)), argnums=(0, 1)))(x, kernel)
    plain = jax.make_jaxpr(jax.grad(lambda x, w: jnp.sum(_lax_conv(x, w, 1)), argnums=(0, 1)))(x, kernel)
    assert str(plain).count("conv_general_dilated[") == 3
    assert str(grads).count("conv_general_dilated[") == 2
    assert str(grads).count("dot_general[") == 9


def test_a_float32_weight_gradient_of_bfloat16_operands_is_returned_in_the_kernel_dtype():
    x = jnp.ones((1, 8, 8, 16), jnp.bfloat16)
    kernel = jnp.ones((3, 3, 16, 4), jnp.bfloat16)
    dw = jax.grad(lambda w: jnp.sum(conv_lib.conv(x, w).astype(jnp.float32)))(kernel)
    assert dw.dtype == jnp.bfloat16
    # The centre tap meets all 64 pixels, a corner tap 7 x 7 of them.
    assert float(dw[1, 1, 0, 0]) == 64 and float(dw[0, 0, 0, 0]) == 49


@pytest.mark.parametrize("x_shape,k_shape", [((1, 8, 8, 3), (2, 2, 3, 4)), ((1, 8, 8, 3), (3, 3, 4, 4)), ((8, 8, 3), (3, 3, 3, 4))])
def test_bad_shapes_are_refused_naming_both(x_shape, k_shape):
    with pytest.raises(ValueError, match=r"conv: expects .*" + str(k_shape).replace("(", r"\(").replace(")", r"\)")):
        conv_lib.conv(jnp.zeros(x_shape), jnp.zeros(k_shape))
