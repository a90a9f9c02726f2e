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
#: how a residual block stores its plain Dense kernels: "in_out" (Flax's Dense, the trained
#: layout) or "out_in" (torch's Linear layout), the serving form made by :func:`transpose_kernel`.
KERNEL_LAYOUTS = ("in_out", "out_in")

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


def transpose_kernel(kernel: jax.Array, dtype: Any = None) -> jax.Array:
    """An "in_out" kernel (in, out) as the (out, in) array an "out_in" layer reads; with a
    mixed ``dtype`` (bfloat16) stored in it, since that layer's product rounds its kernel to
    it anyway: the same result to the bit from half the bytes.

    Jitted, so the result is a new row-major array: the transposition must be physical (a
    transpose inside the consumer's jit is folded back into the product's dimension numbers).
    """
    return _transposed(kernel, jnp.dtype(dtype) if is_mixed(dtype) else kernel.dtype)


_transposed = jax.jit(lambda kernel, dtype: kernel.T.astype(dtype), static_argnums=1)


def out_in_matmul(x: jax.Array, kernel: jax.Array, dtype: Any = None) -> jax.Array:
    """``x (..., in) @ kernel.T`` for a kernel stored (out, in), as ``(kernel @ x^T)^T``.

    Why: XLA:CPU (its YNNPACK dot, jax 0.10.2) multiplies a few rows by a large kernel
    1.4-1.8x faster with the kernel as the product's left operand than as its right one
    (docs/benchmarks.md, "Predict latency"); the sampling chain meets every 2048 x 2048
    kernel of the denoisers 10 times with K rows per image. ``dtype`` as in :func:`dense` (a
    mixed dtype: bf16 operands, float32 result).
    """
    rows = x.reshape((-1, x.shape[-1])).T
    if is_mixed(dtype):
        y = mixed_matmul(kernel, rows, dtype, jnp.float32)
    else:
        kernel, rows = nn.dtypes.promote_dtype(kernel, rows, dtype=dtype)
        y = kernel @ rows
    return y.T.reshape(x.shape[:-1] + (kernel.shape[0],))


def _out_in_init(init):
    # The in_out initialiser on the transposed shape, then transposed: the same distribution
    # (a fan-in initialiser would read the wrong axis of an (out, in) shape).
    return lambda key, shape, dtype=jnp.float32: init(key, shape[::-1], dtype).T


class OutInDense(nn.Module):
    """``nn.Dense`` with its kernel stored (out, in) (torch's Linear layout), through
    :func:`out_in_matmul`: the same function as the Dense whose kernel is the transpose."""

    features: int
    kernel_init: Any = kaiming_normal
    dtype: Any = None

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        kernel = self.param("kernel", _out_in_init(self.kernel_init), (self.features, x.shape[-1]))
        bias = self.param("bias", nn.initializers.zeros_init(), (self.features,))
        return out_in_matmul(x, kernel, self.dtype) + bias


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
    ``kernel_layout`` "out_in" (eval only, the serving form): every Dense but a SplitDense is
    an :class:`OutInDense`, reading its kernel transposed (:func:`transpose_kernel`).
    """

    norm: str = "group"
    num_groups: int = 8
    dropout: float = 0.2
    dtype: Any = None  # None: the dtype of the inputs and parameters
    kernel_layout: str = "in_out"

    @nn.compact
    def __call__(self, x: jax.Array, *, train: bool, parts=None) -> jax.Array:
        if self.kernel_layout not in KERNEL_LAYOUTS:
            raise ValueError(f"ResidualBlock: kernel_layout {self.kernel_layout!r}; expected one of {KERNEL_LAYOUTS}")
        width = x.shape[-1]
        y = x
        for i in range(2):
            name = f"dense{i + 1}"
            if i == 0 and parts is not None:
                y = SplitDense(width, kaiming_normal, self.dtype, name=name)(parts)
            elif self.kernel_layout == "out_in":
                y = OutInDense(width, kaiming_normal, self.dtype, name=name)(y)
            else:
                y = dense(width, kernel_init=kaiming_normal, dtype=self.dtype, name=name)(y)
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
