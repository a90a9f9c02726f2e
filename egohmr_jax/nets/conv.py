"""A k x k convolution whose weight gradient is a matmul over the input's shifted views.

XLA:CPU (jax 0.10.2) runs a lax convolution's forward and input gradient in its YNNPACK
kernels, but its weight gradient on a generic path: on the Zen 3 CPU of 2026-12-22 the
ResNet-50 stem's at 7 GFLOP/s and a layer1 3x3's at 10-12, against 35-51 for the same sums as
matmuls and 83-123 for PyTorch's oneDNN (docs/benchmarks.md, "Where the remaining time goes"). So
:func:`conv` keeps XLA's convolution for the forward and the input gradient and writes the
weight gradient ``dW[i, j] = sum_p x_ij[p]^T g[p]`` as products over the k * k shifted views
``x_ij`` of the padded input: one product per view when the input has many channels (no
k * k-sized patch buffer), one product over the concatenated views when it has few (the
stem's 3: per-view products that thin run at half the speed).
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
from jax import lax

# Below this many input channels the views are concatenated into one patch matrix.
CONCAT_BELOW_CHANNELS = 16
_DIMENSIONS = ("NHWC", "HWIO", "NHWC")


def _forward(x, kernel, stride, pad):
    return lax.conv_general_dilated(x, kernel, (stride, stride), [(pad, pad)] * 2, dimension_numbers=_DIMENSIONS)


def strided_views(x, k: int, stride: int, fill=0.0) -> list:
    """The k * k views of NHWC ``x``, padded by k // 2 with ``fill``, that a k x k window with
    ``stride`` meets at each output pixel, in (kh, kw) order: view (i, j) holds the input under
    window offset (i, j) of every output (the im2col columns, one view per kernel tap)."""
    pad = k // 2
    x = jnp.pad(x, ((0, 0), (pad, pad), (pad, pad), (0, 0)), constant_values=fill)
    height = (x.shape[1] - k) // stride + 1
    width = (x.shape[2] - k) // stride + 1
    return [
        x[:, i : i + stride * (height - 1) + 1 : stride, j : j + stride * (width - 1) + 1 : stride, :]
        for i in range(k)
        for j in range(k)
    ]


def _contract_rows(a, b):
    """``a (..., A)^T b (..., B) -> (A, B)``, summed over all leading axes, in float32 or wider;
    laid out so that the operand with fewer channels (``b`` on a tie) is the one XLA:CPU
    transposes in memory for its matmul kernels."""
    a, b = a.reshape(-1, a.shape[-1]), b.reshape(-1, b.shape[-1])
    acc = jnp.promote_types(jnp.promote_types(a.dtype, b.dtype), jnp.float32)
    if a.shape[-1] < b.shape[-1]:
        return lax.dot_general(a, b, (((0,), (0,)), ((), ())), preferred_element_type=acc)
    return lax.dot_general(b, a, (((0,), (0,)), ((), ())), preferred_element_type=acc).T


def weight_gradient(x, g, k: int, stride: int):
    """d(sum(conv(x, W, stride) * g)) / dW for a k x k convolution (padding k // 2), shape
    (k, k, C_in, C_out).

    ``x`` and ``g`` are materialised first (an optimisation barrier): XLA then transposes a
    stored array (about 20 ms for a layer1 activation) instead of fusing the elementwise work
    that produces it into a transposing write (about 280 ms: strided reads of every input).
    """
    c_in, c_out = x.shape[-1], g.shape[-1]
    x, g = lax.optimization_barrier((x, g))
    if k == 1:
        return _contract_rows(x[:, ::stride, ::stride, :], g).reshape(1, 1, c_in, c_out)
    views = strided_views(x, k, stride)
    if c_in < CONCAT_BELOW_CHANNELS:
        grad = _contract_rows(jnp.concatenate(views, axis=-1), g)
    else:
        grad = jnp.stack([_contract_rows(v, g) for v in views])
    return grad.reshape(k, k, c_in, c_out)


@partial(jax.custom_vjp, nondiff_argnums=(2, 3))
def _conv(x, kernel, stride, pad):
    return _forward(x, kernel, stride, pad)


def _conv_fwd(x, kernel, stride, pad):
    return _forward(x, kernel, stride, pad), (x, kernel)


def _conv_bwd(stride, pad, residuals, g):
    x, kernel = residuals
    (dx,) = jax.linear_transpose(lambda x_: _forward(x_, kernel, stride, pad), x)(g)
    dw = weight_gradient(x, g, kernel.shape[0], stride)
    return dx, dw.astype(kernel.dtype)


_conv.defvjp(_conv_fwd, _conv_bwd)


@jax.custom_vjp
def pointwise(x: jax.Array, kernel: jax.Array) -> jax.Array:
    """A 1x1 convolution as a matmul, ``x (..., C_in) @ kernel (C_in, C_out)``, its weight
    gradient by :func:`weight_gradient` (the same function and gradients as the einsum)."""
    return jnp.einsum("...c,co->...o", x, kernel)


def _pointwise_fwd(x, kernel):
    return pointwise(x, kernel), (x, kernel)


def _pointwise_bwd(residuals, g):
    x, kernel = residuals
    dx = jnp.einsum("...o,co->...c", g, kernel)
    dw = _contract_rows(*lax.optimization_barrier((x, g)))
    return dx, dw.astype(kernel.dtype)


pointwise.defvjp(_pointwise_fwd, _pointwise_bwd)


def conv(x: jax.Array, kernel: jax.Array, stride: int = 1) -> jax.Array:
    """Bias-free NHWC convolution of ``x`` (B, H, W, C_in) with ``kernel`` (k, k, C_in, C_out),
    symmetric padding k // 2 (torch's), odd square k; the same function and gradients as
    ``lax.conv_general_dilated`` up to float rounding, the weight gradient computed as above."""
    k = kernel.shape[0]
    if kernel.ndim != 4 or kernel.shape[1] != k or k % 2 == 0 or x.ndim != 4 or x.shape[-1] != kernel.shape[2]:
        raise ValueError(f"conv: expects x (B, H, W, C) and an odd square kernel (k, k, C, O); got {x.shape}, {kernel.shape}")
    return _conv(x, kernel, int(stride), k // 2)
