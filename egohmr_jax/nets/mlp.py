"""Residual MLP block of Martinez et al. (2017), in EgoHMR's variant.

[Dense, norm, ReLU, Dropout] twice plus the identity skip. EgoHMR's code uses GroupNorm with
8 groups and dropout 0.2 (BatchNorm is commented out there); both norms are offered.
"""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax

NORM_KINDS = ("group", "batch", "none")

# torch.nn.init.kaiming_normal_ (fan_in, gain sqrt(2), untruncated), which the authors apply to
# every Linear of the denoiser; Flax's kaiming_normal is truncated.
kaiming_normal = nn.initializers.variance_scaling(2.0, "fan_in", "normal")


def xavier_uniform(gain: float = 1.0):
    """torch.nn.init.xavier_uniform_ with a gain (variance scales with gain**2)."""
    return nn.initializers.variance_scaling(gain * gain, "fan_avg", "uniform")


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


class ResidualBlock(nn.Module):
    """x + [Dense, Norm, ReLU, Dropout] x 2 (x), width preserved.

    Input/output (..., width). Dropout draws from the 'dropout' rng when train=True.
    """

    norm: str = "group"
    num_groups: int = 8
    dropout: float = 0.2
    dtype: Any = None  # None: the dtype of the inputs and parameters

    @nn.compact
    def __call__(self, x: jax.Array, *, train: bool) -> jax.Array:
        width = x.shape[-1]
        y = x
        for i in range(2):
            y = nn.Dense(width, kernel_init=kaiming_normal, dtype=self.dtype, name=f"dense{i + 1}")(y)
            y = Norm(self.norm, self.num_groups, self.dtype, name=f"norm{i + 1}")(y, train=train)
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
