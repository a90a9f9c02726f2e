"""BatchNorm with the ReLU and the residual sum that follow it fused into one hand-written VJP.

Same parameters, statistics and forward arithmetic as ``flax.linen.BatchNorm`` (reductions in
at least float32, ``var = E[x^2] - E[x]^2`` clipped at zero, ``(x - mean) * (rsqrt(var + eps) *
scale) + bias``, the result cast to ``dtype``), so checkpoints and imported weights are
interchangeable and the float32 forward is the same function. What differs is the backward:
instead of autodiff through the normalisation, the statistics, the sum and the ReLU, the VJP
here is the closed form, one reduction (the two per-channel sums) and one element-wise pass
over the saved input and output (bfloat16 in a bfloat16 step) and the incoming gradient. On a
CPU the ResNet-50 train step at 384 px ran 1.03-1.16x faster with it, the whole EgoHMR step
within the machine's noise (docs/benchmarks.md, "Mixed precision").
"""

from __future__ import annotations

from functools import partial
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

_AXES = (0, 1, 2)


def _stat_dtype(dtype: Any, input_dtype: Any) -> Any:
    """The statistics' and normalisation's dtype: at least float32 (float64 stays)."""
    return jnp.promote_types(jnp.promote_types(dtype, input_dtype), jnp.float32)


def _statistics(x: jnp.ndarray, stat_dtype: Any) -> tuple[jnp.ndarray, jnp.ndarray]:
    xs = x.astype(stat_dtype)
    mean = jnp.mean(xs, axis=_AXES)
    var = jnp.maximum(0.0, jnp.mean(xs * xs, axis=_AXES) - mean * mean)
    return mean, var


def _apply(x, mean, var, scale, bias, residual, relu, epsilon, dtype):
    mul = jax.lax.rsqrt(var + epsilon) * scale
    y = ((x - mean) * mul + bias).astype(dtype)
    if residual is not None:
        y = y + residual
    return jax.nn.relu(y) if relu else y


# ``residual`` is an array or None (an empty pytree, whose cotangent is None).
@partial(jax.custom_vjp, nondiff_argnums=(4, 5, 6, 7, 8))
def _normalise_batch(x, scale, bias, residual, relu, epsilon, dtype, stat_dtype, has_residual):
    return _normalise_batch_fwd(x, scale, bias, residual, relu, epsilon, dtype, stat_dtype, has_residual)[0]


def _normalise_batch_fwd(x, scale, bias, residual, relu, epsilon, dtype, stat_dtype, has_residual):
    mean, var = _statistics(x, stat_dtype)
    y = _apply(x.astype(stat_dtype), mean, var, scale.astype(stat_dtype), bias.astype(stat_dtype),
               residual, relu, epsilon, dtype)
    return (y, mean, var), (x, y, mean, var, scale)


def _normalise_batch_bwd(relu, epsilon, dtype, stat_dtype, has_residual, saved, cotangents):
    x, y, mean, var, scale = saved
    dy, dmean, dvar = cotangents
    g = jnp.where(y > 0, dy, jnp.zeros_like(dy)) if relu else dy
    count = x.size // x.shape[-1]
    rstd = jax.lax.rsqrt(var + epsilon)
    xhat = (x.astype(stat_dtype) - mean) * rstd
    gz = g.astype(stat_dtype)
    dbias = jnp.sum(gz, axis=_AXES)
    dscale = jnp.sum(gz * xhat, axis=_AXES)
    mul = rstd * scale.astype(stat_dtype)
    # The normalisation's own gradient, plus what reaches x through the returned statistics.
    dx = mul * (gz - dbias / count - xhat * (dscale / count))
    dx = dx + dmean / count + (2.0 / count) * dvar * (xhat / rstd)
    dresidual = g if has_residual else None
    return (dx.astype(x.dtype), dscale.astype(scale.dtype), dbias.astype(scale.dtype), dresidual)


_normalise_batch.defvjp(_normalise_batch_fwd, _normalise_batch_bwd)


def batch_norm_train(
    x: jnp.ndarray,
    scale: jnp.ndarray,
    bias: jnp.ndarray,
    residual: jnp.ndarray | None = None,
    *,
    relu: bool = False,
    epsilon: float = 1e-5,
    dtype: Any = None,
) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """``relu(batch_norm(x) + residual)`` on batch statistics, and those statistics.

    x: (B, H, W, C); scale, bias: (C,); residual: None or x's shape, in ``dtype``. Returns
    (y in ``dtype`` (default x's), mean, biased variance), the statistics in at least float32.
    """
    dtype = x.dtype if dtype is None else dtype
    stat_dtype = _stat_dtype(dtype, x.dtype)
    if residual is not None:
        residual = residual.astype(dtype)
    return _normalise_batch(x, scale, bias, residual, relu, epsilon, dtype, stat_dtype, residual is not None)


class BatchNorm(nn.Module):
    """``flax.linen.BatchNorm`` over the last axis of (B, H, W, C), with an optional residual
    sum and ReLU after it: ``relu(bn(x) + residual)``, trained through :func:`batch_norm_train`.

    Same variables ('params': scale, bias; 'batch_stats': mean, var in float32), momentum
    convention (the weight of the old running average) and initialisation-time behaviour (the
    running averages are not updated while initialising).
    """

    use_running_average: bool
    momentum: float = 0.9
    epsilon: float = 1e-5
    dtype: Any = jnp.float32
    param_dtype: Any = jnp.float32
    scale_init: Any = nn.initializers.ones
    relu: bool = False

    @nn.compact
    def __call__(self, x: jnp.ndarray, residual: jnp.ndarray | None = None) -> jnp.ndarray:
        features = (x.shape[-1],)
        ra_mean = self.variable("batch_stats", "mean", lambda s: jnp.zeros(s, jnp.float32), features)
        ra_var = self.variable("batch_stats", "var", lambda s: jnp.ones(s, jnp.float32), features)
        scale = self.param("scale", self.scale_init, features, self.param_dtype)
        bias = self.param("bias", nn.initializers.zeros, features, self.param_dtype)
        if self.use_running_average:
            stat_dtype = _stat_dtype(self.dtype, x.dtype)
            res = None if residual is None else residual.astype(self.dtype)
            return _apply(x.astype(stat_dtype), ra_mean.value, ra_var.value, scale.astype(stat_dtype),
                          bias.astype(stat_dtype), res, self.relu, self.epsilon, self.dtype)
        y, mean, var = batch_norm_train(
            x, scale, bias, residual, relu=self.relu, epsilon=self.epsilon, dtype=self.dtype
        )
        if not self.is_initializing():
            ra_mean.value = self.momentum * ra_mean.value + (1 - self.momentum) * mean
            ra_var.value = self.momentum * ra_var.value + (1 - self.momentum) * var
        return y
