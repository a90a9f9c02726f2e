"""Residual MLP block of Martinez et al. (2017), in EgoHMR's variant.

[Dense, norm, ReLU, Dropout] twice plus the identity skip. EgoHMR's code uses GroupNorm with
8 groups and dropout 0.2 (BatchNorm is commented out there); both norms are offered.
"""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from .precision import is_mixed, mixed_dot_general, mixed_matmul

NORM_KINDS = ("group", "batch", "none")

# torch.nn.init.kaiming_normal_ (fan_in, gain sqrt(2), untruncated), which the authors apply to
# every Linear of the denoiser; Flax's kaiming_normal is truncated.
kaiming_normal = nn.initializers.variance_scaling(2.0, "fan_in", "normal")


def xavier_uniform(gain: float = 1.0):
    """torch.nn.init.xavier_uniform_ with a gain (variance scales with gain**2)."""
    return nn.initializers.variance_scaling(gain * gain, "fan_avg", "uniform")


def dense(features: int, *, dtype: Any = None, name: str, **kwargs) -> nn.Dense:
    """``nn.Dense`` in compute ``dtype``; a mixed dtype (bfloat16) keeps the layer's input,
    kernel, bias and output in float32 and runs only the product in bf16 with float32
    accumulation (:func:`nets.precision.mixed_dot_general`). Same parameters either way."""
    if is_mixed(dtype):
        return nn.Dense(features, dtype=None, dot_general=mixed_dot_general(dtype), name=name, **kwargs)
    return nn.Dense(features, dtype=dtype, name=name, **kwargs)


def norm_dtype(dtype: Any) -> Any:
    """The dtype a norm layer computes in under compute ``dtype``: the float32 activations of
    the mixed path stay float32 (the norms are a negligible share of the work)."""
    return None if is_mixed(dtype) else dtype


class Norm(nn.Module):
    """Feature normalisation over the last axis of (..., C); kind in NORM_KINDS.

    GroupNorm normalises each example on its own, so arbitrary leading axes are flattened
    into one batch axis first; BatchNorm keeps its running averages in 'batch_stats'.
    """

    kind: str = "group"
    num_groups: int = 8
    dtype: Any = None  # None: the dtype of the inputs and parameters

    @nn.compact
    def __call__(self, x: jax.Array, *, train: bool) -> jax.Array:
        if self.kind == "none":
            return x
        if self.kind == "group":
            if x.shape[-1] % self.num_groups:
                raise ValueError(
                    f"GroupNorm: width {x.shape[-1]} is not divisible by num_groups={self.num_groups}"
                )
            flat = x.reshape((-1, x.shape[-1]))
            # torch.nn.GroupNorm's epsilon.
            y = nn.GroupNorm(num_groups=self.num_groups, epsilon=1e-5, dtype=self.dtype)(flat)
            return y.reshape(x.shape)
        if self.kind == "batch":
            return nn.BatchNorm(use_running_average=not train, momentum=0.9, epsilon=1e-5, dtype=self.dtype)(x)
        raise ValueError(f"unknown norm {self.kind!r}; expected one of {NORM_KINDS}")


class SplitDense(nn.Module):
    """``nn.Dense`` (same 'kernel' / 'bias') applied to the concatenation of ``parts``
    without forming it: ``sum_i part_i @ kernel[rows of part i] + bias``.

    Each part is multiplied at its own size and the products broadcast when added, so a part
    shared by many rows (the denoiser's condition and time projections, the same for every one
    of K samples under a vmap) is multiplied once; ``parts[1:]`` are summed (with the bias)
    before ``parts[0]`` is added. Equal to the Dense up to
    float rounding (the order of the sum differs: ~1e-7 relative in float32).
    """

    features: int
    kernel_init: Any = kaiming_normal
    dtype: Any = None

    @nn.compact
    def __call__(self, parts) -> jax.Array:
        widths = [p.shape[-1] for p in parts]
        kernel = self.param("kernel", self.kernel_init, (sum(widths), self.features))
        bias = self.param("bias", nn.initializers.zeros_init(), (self.features,))
        starts = [sum(widths[:i]) for i in range(len(widths))]

        def product(part, start):
            rows = kernel[start:start + part.shape[-1]]
            if is_mixed(self.dtype):
                return mixed_matmul(part, rows, self.dtype, jnp.float32)
            part, rows = nn.dtypes.promote_dtype(part, rows, dtype=self.dtype)
            return part @ rows

        # parts[1:] (the shared ones, in the denoiser) add up with the bias at their own size
        # before meeting parts[0].
        shared = bias
        for part, start in zip(parts[1:], starts[1:]):
            shared = product(part, start) + shared
        return product(parts[0], starts[0]) + shared


class ResidualBlock(nn.Module):
    """x + [Dense, Norm, ReLU, Dropout] x 2 (x), width preserved.

    Input/output (..., width). Dropout draws from the 'dropout' rng when train=True.
    ``parts`` (eval only): pieces whose concatenation is ``x``; the first Dense then runs as
    :class:`SplitDense` (same parameters), so pieces shared across samples are multiplied once.
    """

    norm: str = "group"
    num_groups: int = 8
    dropout: float = 0.2
    dtype: Any = None  # None: the dtype of the inputs and parameters

    @nn.compact
    def __call__(self, x: jax.Array, *, train: bool, parts=None) -> jax.Array:
        width = x.shape[-1]
        y = x
        for i in range(2):
            if i == 0 and parts is not None:
                y = SplitDense(width, kaiming_normal, self.dtype, name="dense1")(parts)
            else:
                y = dense(width, kernel_init=kaiming_normal, dtype=self.dtype, name=f"dense{i + 1}")(y)
            y = Norm(self.norm, self.num_groups, norm_dtype(self.dtype), name=f"norm{i + 1}")(y, train=train)
            y = nn.relu(y)
            y = nn.Dropout(self.dropout, deterministic=not train)(y)
        return x + y


class ResidualMLP(nn.Module):
    """Dense to ``width``, then ``num_stages`` residual blocks, then Dense to ``out_dim``.

    Used by the direct-regression baseline head. Input (..., F) -> (..., out_dim).
    ``out_init_gain`` scales the Xavier init of the output layer (small: start near the
    offset the caller adds).
    """

    out_dim: int
    width: int = 1024
    num_stages: int = 2
    norm: str = "group"
    num_groups: int = 8
    dropout: float = 0.2
    out_init_gain: float = 0.01
    dtype: Any = None  # None: the dtype of the inputs and parameters

    @nn.compact
    def __call__(self, x: jax.Array, *, train: bool) -> jax.Array:
        y = nn.Dense(self.width, kernel_init=kaiming_normal, dtype=self.dtype, name="input")(x)
        for i in range(self.num_stages):
            y = ResidualBlock(self.norm, self.num_groups, self.dropout, self.dtype, name=f"stage{i}")(
                y, train=train
            )
        return nn.Dense(
            self.out_dim, kernel_init=xavier_uniform(self.out_init_gain), dtype=self.dtype, name="output"
        )(y)
