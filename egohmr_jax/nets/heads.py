"""Small heads on the encoder features: reweight R, shape S, and the direct-regression pose head.

R and S follow the authors' code: Dense(2048 -> 1024), ReLU, Dense(1024 -> out) whose kernel
starts near zero (Xavier-uniform, gain 0.02), biases 0. The paper describes them as "one basic
MLP layer" (Martinez block); the code's plain two-layer MLP is what we implement.
"""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from .mlp import ResidualMLP, xavier_uniform

# 6D of the identity rotation in the [column 0 | column 1] layout.
IDENTITY_6D = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)


class ReweightHead(nn.Module):
    """w = sigmoid(MLP(x_l)) in [0, 1]: the per-joint blend weight of Eq. 8.

    Call: (features (..., F)) -> (..., num_weights). Starts near 0.5 because the last layer
    is initialised near zero.
    """

    num_weights: int = 9
    hidden: int = 1024
    init_gain: float = 0.02
    dtype: Any = None  # None: the dtype of the inputs and parameters

    @nn.compact
    def __call__(self, features: jax.Array) -> jax.Array:
        y = nn.relu(nn.Dense(self.hidden, dtype=self.dtype, name="hidden")(features))
        logits = nn.Dense(
            self.num_weights, kernel_init=xavier_uniform(self.init_gain), dtype=self.dtype, name="output"
        )(y)
        return nn.sigmoid(logits)


class ShapeHead(nn.Module):
    """betas = MLP(x_e) + mean_betas.

    Call: (features (..., F), mean_betas (num_betas,)) -> (..., num_betas). The mean betas
    are an input, not a parameter: EgoHMR keeps them in the 'constants' collection and the
    trainer sets them to the mean of the training weak labels.
    """

    num_betas: int = 10
    hidden: int = 1024
    init_gain: float = 0.02
    dtype: Any = None  # None: the dtype of the inputs and parameters

    @nn.compact
    def __call__(self, features: jax.Array, mean_betas: jax.Array) -> jax.Array:
        if mean_betas.shape[-1] != self.num_betas:
            raise ValueError(f"ShapeHead: mean_betas has {mean_betas.shape[-1]} entries, expected {self.num_betas}")
        y = nn.relu(nn.Dense(self.hidden, dtype=self.dtype, name="hidden")(features))
        offset = nn.Dense(
            self.num_betas, kernel_init=xavier_uniform(self.init_gain), dtype=self.dtype, name="output"
        )(y)
        return offset + mean_betas.astype(offset.dtype)


class RegressionHead(nn.Module):
    """Direct-regression baseline: features -> residual MLP -> num_joints x 6D, no diffusion.

    The output is an offset from the identity rotation (small output init), so the untrained
    head already predicts a valid pose. Call: (features (..., F), *, train) -> (..., J, 6).
    """

    num_joints: int
    width: int = 1024
    num_stages: int = 2
    norm: str = "group"
    num_groups: int = 8
    dropout: float = 0.2
    dtype: Any = None  # None: the dtype of the inputs and parameters

    @nn.compact
    def __call__(self, features: jax.Array, *, train: bool) -> jax.Array:
        flat = ResidualMLP(
            out_dim=6 * self.num_joints,
            width=self.width,
            num_stages=self.num_stages,
            norm=self.norm,
            num_groups=self.num_groups,
            dropout=self.dropout,
            dtype=self.dtype,
            name="mlp",
        )(features, train=train)
        pose = flat.reshape(flat.shape[:-1] + (self.num_joints, 6))
        return pose + jnp.asarray(IDENTITY_6D, pose.dtype)
