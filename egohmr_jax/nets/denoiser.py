"""The conditional noise network epsilon_theta(z_t, x, t) shared by both EgoHMR branches.

Layout of the authors' code (docs/references.md), all sizes configurable:

    z_t (D)  -> Swish -> Dense(pose_proj=512)                       \
    x   (F)  -> Swish -> Dense(feature_proj=1024)                    > concat -> width 2048
    t        -> sinusoid(time_embed=128) -> Dense(time_hidden=512)  /
                -> Swish -> Dense(time_hidden) -> Swish -> Dense(time_proj=512)
    -> num_stages=3 x ResidualBlock(GroupNorm(8), ReLU, Dropout(0.2)) -> Dense(D)

Every Dense is Kaiming-normal initialised (as the authors do); biases start at 0.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import flax.linen as nn
import jax
import jax.numpy as jnp

from .mlp import ResidualBlock, dense, kaiming_normal, transpose_kernel
from .precision import is_mixed


def timestep_embedding(t: jax.Array, dim: int, dtype: Any = jnp.float32) -> jax.Array:
    """Transformer sinusoid of the 0-based step index t - 1 (the authors index steps 0..T-1).

    Args: t: int array (...) of steps in 1..T.  dim: even embedding width.
    Returns: (..., dim) as [sin(pos * f_k) ..., cos(pos * f_k) ...], f_k = 10000^(-2k/dim).
    """
    if dim % 2:
        raise ValueError(f"time embedding width must be even; got {dim}")
    pos = (jnp.asarray(t) - 1).astype(dtype)
    freqs = jnp.exp(-jnp.arange(0, dim, 2, dtype=dtype) / dim * math.log(10000.0))
    angles = pos[..., None] * freqs
    return jnp.concatenate([jnp.sin(angles), jnp.cos(angles)], axis=-1)


class Denoiser(nn.Module):
    """epsilon_theta(z_t, cond, t).

    Attributes:
      out_dim: latent width D (144 for the full body, 54 for the lower body).
      num_steps: T; only used by the learned time table.
      learned_time_table: start from the sinusoid table but train it (the authors'
        ``nn.Embedding.from_pretrained(..., freeze=False)``); default False keeps it fixed.
      kernel_layout: "in_out" (trained) or "out_in", the serving form for sampling: the
        residual blocks' kernels stored transposed (:func:`serving_params` makes them).

    Call: ``(z_t (..., D), cond (..., F), t () or (...) int in 1..T, *, train) -> (..., D)``.
    """

    out_dim: int
    num_steps: int = 10
    pose_proj: int = 512
    feature_proj: int = 1024
    time_embed: int = 128
    time_hidden: int = 512
    time_proj: int = 512
    num_stages: int = 3
    norm: str = "group"
    num_groups: int = 8
    dropout: float = 0.2
    learned_time_table: bool = False
    dtype: Any = None  # None: the dtype of the inputs and parameters
    split_first_layer: bool = True  # eval only; see __call__
    kernel_layout: str = "in_out"

    @property
    def width(self) -> int:
        return self.pose_proj + self.feature_proj + self.time_proj

    @nn.compact
    def __call__(self, z_t: jax.Array, cond: jax.Array, t, *, train: bool) -> jax.Array:
        if train and self.kernel_layout != "in_out":
            raise ValueError(f"Denoiser: kernel_layout {self.kernel_layout!r} is a serving form, for train=False only")
        if z_t.shape[-1] != self.out_dim:
            raise ValueError(f"Denoiser: z_t has width {z_t.shape[-1]}, expected out_dim={self.out_dim}")
        batch_shape = jnp.broadcast_shapes(z_t.shape[:-1], cond.shape[:-1])
        t = jnp.broadcast_to(jnp.asarray(t, jnp.int32), batch_shape)

        def layer(features, name):
            return dense(features, kernel_init=kaiming_normal, dtype=self.dtype, name=name)

        if self.learned_time_table:
            table = self.param(
                "time_table",
                lambda _key: timestep_embedding(jnp.arange(1, self.num_steps + 1), self.time_embed),
            )
            temb = table[t - 1]
        else:
            temb = timestep_embedding(t, self.time_embed, jnp.promote_types(z_t.dtype, jnp.float32))
        temb = layer(self.time_hidden, "time_dense1")(temb)
        temb = layer(self.time_hidden, "time_dense2")(nn.swish(temb))
        t_in = layer(self.time_proj, "time_proj")(nn.swish(temb))
        z_in = layer(self.pose_proj, "pose_proj")(nn.swish(z_t))
        c_in = layer(self.feature_proj, "feature_proj")(nn.swish(cond))
        parts = (z_in, c_in, t_in.astype(z_in.dtype))
        y = jnp.concatenate([jnp.broadcast_to(a, batch_shape + a.shape[-1:]) for a in parts], axis=-1)
        for i in range(self.num_stages):
            # In eval the first layer multiplies each projection on its own (SplitDense): under
            # sample_poses' vmap over K the condition and time projections are the same for
            # all K samples, so their share of that layer (3/4 of it) is computed once per
            # image. Training keeps the one product over the concatenation (bit-identical).
            split = parts if i == 0 and not train and self.split_first_layer else None
            y = ResidualBlock(self.norm, self.num_groups, self.dropout, self.dtype, self.kernel_layout,
                              name=f"stage{i}")(y, train=train, parts=split)
        # The output layer stays float32 under mixed precision: its (2048 x D) product is ~2 %
        # of the denoiser's work, and the noise estimate feeds the float32 DDPM arithmetic.
        out_dtype = None if is_mixed(self.dtype) else self.dtype
        return nn.Dense(self.out_dim, kernel_init=kaiming_normal, dtype=out_dtype, name="output")(y)


def serving_params(denoiser: Denoiser, params: Mapping[str, Any]) -> dict:
    """``params`` of a trained ``denoiser`` (kernel_layout "in_out") as the same denoiser with
    ``kernel_layout="out_in"`` reads them: each residual-block kernel of a plain Dense stored
    transposed (the split first layer keeps its layout), in bfloat16 when the denoiser computes
    in it (:func:`~.mlp.transpose_kernel`); every other array is the same object.
    For sampling only (``train=False``).
    """
    if denoiser.kernel_layout != "in_out":
        raise ValueError("serving_params: expected the trained denoiser (kernel_layout 'in_out'), "
                         f"got kernel_layout={denoiser.kernel_layout!r}")
    out = dict(params)
    for i in range(denoiser.num_stages):
        block = dict(out[f"stage{i}"])
        for j in (1, 2):
            if i == 0 and j == 1 and denoiser.split_first_layer:
                continue
            layer = dict(block[f"dense{j}"])
            layer["kernel"] = transpose_kernel(layer["kernel"], denoiser.dtype)
            block[f"dense{j}"] = layer
        out[f"stage{i}"] = block
    return out
