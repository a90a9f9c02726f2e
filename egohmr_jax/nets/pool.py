"""Max pooling as elementwise maxima of strided views, with its gradient written out.

``lax.reduce_window`` max pooling differentiates through ``select_and_scatter``, which XLA:CPU
(jax 0.10.2) runs as a generic loop: the ResNet stem's 3x3 / 2 pool on (8, 192, 192, 64) took
129 ms for the gradient and 52 ms forward in the float32 paper step on the Zen 3 CPU of
2026-12-22 (docs/benchmarks.md). Here the forward is the maximum of the k * k strided views
and the gradient goes, for every output, to the first view in window order that holds the
maximum, as ``select_and_scatter`` with ``>=`` picks it: the same gradient, ties included
(common after a ReLU), as ``flax.linen.max_pool``.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
from jax import lax

from .conv import strided_views


@partial(jax.custom_vjp, nondiff_argnums=(1, 2))
def _max_pool(x, k, stride):
    views = strided_views(x, k, stride, fill=-jnp.inf)
    out = views[0]
    for v in views[1:]:
        out = jnp.maximum(out, v)
    return out


def _max_pool_fwd(x, k, stride):
    out = _max_pool(x, k, stride)
    return out, (x, out)


def _max_pool_bwd(k, stride, residuals, g):
    x, out = residuals
    views = strided_views(x, k, stride, fill=-jnp.inf)
    pad = k // 2
    padded_shape = (x.shape[0], x.shape[1] + 2 * pad, x.shape[2] + 2 * pad, x.shape[3])
    free = jnp.ones(out.shape, bool)
    grad = jnp.zeros(padded_shape, g.dtype)
    zero = jnp.zeros((), g.dtype)
    for index, view in enumerate(views):
        i, j = divmod(index, k)
        hit = free & (view == out)
        free = free & ~hit
        # Back to the padded input's grid: offset (i, j), stride - 1 zeros between outputs.
        rows = (i, padded_shape[1] - i - (stride * (out.shape[1] - 1) + 1), stride - 1)
        cols = (j, padded_shape[2] - j - (stride * (out.shape[2] - 1) + 1), stride - 1)
        grad = grad + lax.pad(jnp.where(hit, g, zero), zero, ((0, 0, 0), rows, cols, (0, 0, 0)))
    return (grad[:, pad : pad + x.shape[1], pad : pad + x.shape[2], :],)


_max_pool.defvjp(_max_pool_fwd, _max_pool_bwd)


def max_pool(x: jax.Array, window: int = 3, stride: int = 2) -> jax.Array:
    """Max pooling of NHWC ``x`` over ``window`` x ``window`` (odd) with ``stride``, padded
    by window // 2 with -inf on each side (torch's ``MaxPool2d(window, stride, window // 2)``)."""
    if x.ndim != 4 or window % 2 == 0 or window < 1 or stride < 1:
        raise ValueError(f"max_pool: expects NHWC x and an odd window; got x {x.shape}, window {window}, stride {stride}")
    return _max_pool(x, int(window), int(stride))
