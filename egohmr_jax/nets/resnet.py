"""ResNet encoder (bottleneck, V1.5) laid out so torchvision ImageNet weights load exactly.

The module tree mirrors torchvision's parameter names so that `egohmr_jax.weights` can map a
state dict one-to-one:

    torchvision                 Flax path (in 'params' / 'batch_stats')
    conv1, bn1                  conv1, bn1
    layer{s}.{b}.conv{k}        layer{s}_{b}/conv{k}
    layer{s}.{b}.bn{k}          layer{s}_{b}/bn{k}
    layer{s}.{b}.downsample.0   layer{s}_{b}/downsample_conv
    layer{s}.{b}.downsample.1   layer{s}_{b}/downsample_bn

Padding is explicit and symmetric like torch's: Flax 'SAME' pads (0, 1) for a stride-2 3x3
convolution and the stem max-pool where torch pads (1, 1), which shifts every feature map
by one pixel and breaks parity with imported weights.

The input is expected to be normalised already (ImageNet mean/std for torchvision weights);
normalisation lives in the data transforms so the encoder stays a pure function of pixels.
"""

from __future__ import annotations

from functools import partial
from typing import Any, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from . import batch_norm, conv, pool
from .precision import is_mixed, mixed_matmul

# torchvision's BatchNorm2d defaults, written in Flax's convention (momentum is the weight of
# the old running average, i.e. 1 - torch's 0.1).
BN_MOMENTUM = 0.9
BN_EPSILON = 1e-5

# Output channels of a bottleneck are EXPANSION times its inner width.
EXPANSION = 4


CONV_IMPLS = ("auto", "xla", "matmul", "matmul1x1", "matmul_small", "matmul_wgrad")
# "matmul_small" computes a k x k convolution as a matmul when its output map has at most this
# many pixels: XLA:CPU runs a float32 convolution onto a 2x2 map outside its YNNPACK kernels,
# 27x slower than the im2col matmul (docs/benchmarks.md), and im2col on such a map costs next
# to no memory.
SMALL_MAP_PIXELS = 16
NORM_IMPLS = ("flax", "fused")


def resolve_conv_impl(impl: str, dtype: Any, platform: str | None = None) -> str:
    """The convolution form a ``conv_impl`` names; "auto" picks by precision and platform.

    "auto" is "matmul" for bfloat16 compute on CPU (XLA:CPU runs a bf16 convolution on its
    float32 path, while the im2col matmul reaches the AMX kernels: the paper-size bf16 train
    step 1.23-1.32x faster than with "matmul1x1", docs/benchmarks.md), "matmul_wgrad" for
    float32 on CPU (XLA's forward and input gradient are fast there, its weight gradients are
    not: the paper-size step 11.3 -> 7.0 s against "matmul_small" in a profile) and "matmul1x1" on
    accelerators, whose convolutions need no im2col. ``platform`` defaults to
    ``jax.default_backend()``.
    """
    if impl not in CONV_IMPLS:
        raise ValueError(f"ResNet: unknown conv_impl {impl!r}; expected one of {CONV_IMPLS}")
    if impl != "auto":
        return impl
    platform = platform or jax.default_backend()
    if platform != "cpu":
        return "matmul1x1"
    return "matmul" if is_mixed(dtype) else "matmul_wgrad"


def conv_as_matmul(impl: str, kernel: int, out_pixels: int) -> bool:
    """Whether a resolved ``conv_impl`` computes a ``kernel`` x ``kernel`` convolution whose
    output map has ``out_pixels`` pixels as a :class:`MatmulConv` (else a lax convolution)."""
    if impl == "matmul":
        return True
    if impl == "xla":
        return False
    return kernel == 1 or (impl in ("matmul_small", "matmul_wgrad") and out_pixels <= SMALL_MAP_PIXELS)


_HE_FAN_OUT = nn.initializers.variance_scaling(2.0, "fan_out", "normal")


class MatmulConv(nn.Module):
    """A bias-free k x k convolution computed as one matmul over (k * k * C_in) patches.

    Same parameter ('kernel', (k, k, C_in, C_out)) and same padding as the ``nn.Conv`` of
    :func:`_conv`, so weights and checkpoints are interchangeable. XLA's CPU convolutions
    (forward and both gradients) run far below the machine's matmul speed, while a matmul
    reaches it; a 1x1 convolution is a matmul already, a k x k one becomes one on its k*k
    shifted views (im2col), which costs k*k times the activation memory. With a bfloat16
    ``dtype`` the matmul is :func:`nets.precision.mixed_matmul` (float32 accumulation, float32
    weight gradient), the only bf16 form XLA:CPU runs on its AMX kernels. With
    ``weight_gradient_matmul`` a float32 product takes its weight gradient from
    :func:`nets.conv.pointwise` ("matmul_wgrad").
    """

    features: int
    kernel_size: int
    stride: int = 1
    dtype: Any = jnp.float32
    param_dtype: Any = jnp.float32
    weight_gradient_matmul: bool = False

    @nn.compact
    def __call__(self, x: jnp.ndarray) -> jnp.ndarray:
        k, s = self.kernel_size, self.stride
        kernel = self.param("kernel", _HE_FAN_OUT, (k, k, x.shape[-1], self.features), self.param_dtype)
        x = x.astype(self.dtype)
        if k == 1:
            patches = x[:, ::s, ::s, :]
        else:
            # (kh, kw, C_in) order, as the kernel
            patches = jnp.concatenate(conv.strided_views(x, k, s), axis=-1)
        if is_mixed(self.dtype):
            # bf16 x bf16 -> float32 accumulation, the activation stored in bf16 (as autocast).
            return mixed_matmul(patches, kernel.reshape(-1, self.features), self.dtype, self.dtype)
        weights = kernel.reshape(-1, self.features).astype(self.dtype)
        if self.weight_gradient_matmul:
            return conv.pointwise(patches, weights)
        return jnp.einsum("bhwc,co->bhwo", patches, weights)


class MatmulGradConv(nn.Module):
    """A bias-free k x k convolution by :func:`nets.conv.conv`: XLA's convolution forward and
    input gradient, the weight gradient as matmuls. Same parameter and padding as
    :class:`MatmulConv` and the ``nn.Conv`` of :func:`_conv`."""

    features: int
    kernel_size: int
    stride: int = 1
    dtype: Any = jnp.float32
    param_dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x: jnp.ndarray) -> jnp.ndarray:
        k = self.kernel_size
        kernel = self.param("kernel", _HE_FAN_OUT, (k, k, x.shape[-1], self.features), self.param_dtype)
        return conv.conv(x.astype(self.dtype), kernel.astype(self.dtype), self.stride)


def _conv(
    x: jnp.ndarray, features: int, kernel: int, stride: int, name: str, dtype: Any, param_dtype: Any, impl: str
) -> jnp.ndarray:
    pad = kernel // 2
    out_pixels = ((x.shape[-3] + 2 * pad - kernel) // stride + 1) * ((x.shape[-2] + 2 * pad - kernel) // stride + 1)
    if conv_as_matmul(impl, kernel, out_pixels):
        return MatmulConv(features, kernel, stride, dtype=dtype, param_dtype=param_dtype,
                          weight_gradient_matmul=impl == "matmul_wgrad", name=name)(x)
    if impl == "matmul_wgrad":
        return MatmulGradConv(features, kernel, stride, dtype=dtype, param_dtype=param_dtype, name=name)(x)
    return nn.Conv(
        features,
        (kernel, kernel),
        strides=(stride, stride),
        padding=((pad, pad), (pad, pad)),
        use_bias=False,
        dtype=dtype,
        param_dtype=param_dtype,
        # He-normal fan-out, as torchvision initialises its convolutions.
        kernel_init=_HE_FAN_OUT,
        name=name,
    )(x)


def _normalise(
    x: jnp.ndarray,
    train: bool,
    name: str,
    dtype: Any,
    param_dtype: Any,
    impl: str,
    relu: bool,
    residual: jnp.ndarray | None = None,
    zero_scale: bool = False,
) -> jnp.ndarray:
    """``relu(bn(x) + residual)`` (each part optional) with BatchNorm variables under ``name``.

    impl "flax" is ``nn.BatchNorm`` followed by the sum and ReLU as separate ops; "fused" is
    :class:`nets.batch_norm.BatchNorm`, the same forward with one hand-written VJP for all three.
    """
    options = dict(
        use_running_average=not train,
        momentum=BN_MOMENTUM,
        epsilon=BN_EPSILON,
        dtype=dtype,
        param_dtype=param_dtype,
        scale_init=nn.initializers.zeros if zero_scale else nn.initializers.ones,
        name=name,
    )
    if impl == "fused":
        return batch_norm.BatchNorm(relu=relu, **options)(x, residual)
    y = nn.BatchNorm(**options)(x)
    if residual is not None:
        y = residual + y
    return nn.relu(y) if relu else y


class Bottleneck(nn.Module):
    """1x1 -> 3x3 (carries the stride, V1.5) -> 1x1 bottleneck with a projection shortcut.

    Input (B, H, W, C); output (B, H / stride, W / stride, EXPANSION * width).
    """

    width: int
    stride: int = 1
    dtype: Any = jnp.float32
    param_dtype: Any = jnp.float32
    conv_impl: str = "xla"
    norm_impl: str = "flax"

    @nn.compact
    def __call__(self, x: jnp.ndarray, train: bool) -> jnp.ndarray:
        out_features = EXPANSION * self.width
        impl = resolve_conv_impl(self.conv_impl, self.dtype)
        conv = partial(_conv, dtype=self.dtype, param_dtype=self.param_dtype, impl=impl)
        norm = partial(_normalise, train=train, dtype=self.dtype, param_dtype=self.param_dtype,
                       impl=self.norm_impl)
        y = norm(conv(x, self.width, 1, 1, "conv1"), name="bn1", relu=True)
        y = norm(conv(y, self.width, 3, self.stride, "conv2"), name="bn2", relu=True)
        y = conv(y, out_features, 1, 1, "conv3")
        shortcut = x
        if x.shape[-1] != out_features or self.stride != 1:
            shortcut = conv(x, out_features, 1, self.stride, "downsample_conv")
            shortcut = norm(shortcut, name="downsample_bn", relu=False)
        # Zero scale makes every residual block start as the identity (Goyal et al. 2017),
        # which keeps a freshly initialised deep encoder's activations bounded.
        return norm(y, name="bn3", relu=True, residual=shortcut, zero_scale=True)


class ResNet(nn.Module):
    """Bottleneck ResNet encoder returning globally average-pooled features.

    Attributes:
      stage_sizes: blocks per stage; (3, 4, 6, 3) is ResNet-50.
      width: inner width of the first stage (64 for ResNet-50); stage i uses width * 2**i.
      dtype: compute dtype; bfloat16 with float32 params gives mixed-precision compute
        (BatchNorm statistics are reduced and kept in float32 either way; matmul convolutions
        accumulate in float32 through nets.precision.mixed_matmul, lax convolutions are
        XLA's bf16 convolutions).
      param_dtype: dtype of params and batch_stats (float32; float64 needs jax x64 mode).
      conv_impl: "xla" (lax convolutions), "matmul1x1" (1x1 convolutions as matmuls),
        "matmul_small" (those and every convolution onto a map of at most SMALL_MAP_PIXELS
        pixels), "matmul_wgrad" (matmul_small with every weight gradient as matmuls, see
        :mod:`nets.conv`, and the stem's max-pool by :mod:`nets.pool`), "matmul" (every convolution as a matmul over its patches, see
        :class:`MatmulConv`) or "auto" (one of those by precision and platform, see
        :func:`resolve_conv_impl`).
        Same parameters and the same function up to float rounding; only speed and memory
        differ (docs/benchmarks.md).
      norm_impl: "flax" (``nn.BatchNorm``, then the residual sum and ReLU) or "fused"
        (:class:`nets.batch_norm.BatchNorm`: the same variables and float32 forward, with one
        hand-written VJP for the normalisation, sum and ReLU).

    Call: `__call__(x, train)` with x of shape (..., H, W, 3), float, already normalised.
    `train=True` uses batch statistics and updates 'batch_stats' (apply with
    `mutable=['batch_stats']`); `train=False` uses the running averages.
    Returns (..., EXPANSION * width * 2**(len(stage_sizes) - 1)) features, 2048 for ResNet-50
    (32 * width for four stages), in float32 or wider (float64 when dtype is float64).
    """

    stage_sizes: Sequence[int] = (3, 4, 6, 3)
    width: int = 64
    dtype: Any = jnp.float32
    param_dtype: Any = jnp.float32
    conv_impl: str = "xla"
    norm_impl: str = "flax"

    @property
    def num_features(self) -> int:
        return EXPANSION * self.width * 2 ** (len(self.stage_sizes) - 1)

    @nn.compact
    def __call__(self, x: jnp.ndarray, train: bool) -> jnp.ndarray:
        if x.ndim < 4 or x.shape[-1] != 3:
            raise ValueError(f"ResNet expects images of shape (..., H, W, 3); got {x.shape}")
        if not jnp.issubdtype(x.dtype, jnp.floating):
            raise ValueError(
                f"ResNet expects normalised float images; got dtype {x.dtype} "
                "(convert and normalise in the data transforms)"
            )
        conv_impl = resolve_conv_impl(self.conv_impl, self.dtype)
        if self.norm_impl not in NORM_IMPLS:
            raise ValueError(f"ResNet: unknown norm_impl {self.norm_impl!r}; expected one of {NORM_IMPLS}")
        batch_shape = x.shape[:-3]
        x = x.reshape((-1,) + x.shape[-3:]).astype(self.dtype)

        x = _conv(x, self.width, 7, 2, "conv1", self.dtype, self.param_dtype, conv_impl)
        x = _normalise(x, train, "bn1", self.dtype, self.param_dtype, self.norm_impl, relu=True)
        # Padding with -inf (Flax's max_pool default) matches torch's implicit padding.
        if conv_impl == "matmul_wgrad":
            x = pool.max_pool(x, 3, 2)  # the same function and gradient, faster on XLA:CPU
        else:
            x = nn.max_pool(x, (3, 3), strides=(2, 2), padding=((1, 1), (1, 1)))

        for stage, num_blocks in enumerate(self.stage_sizes):
            for block in range(num_blocks):
                x = Bottleneck(
                    width=self.width * 2**stage,
                    stride=2 if stage > 0 and block == 0 else 1,
                    dtype=self.dtype,
                    param_dtype=self.param_dtype,
                    conv_impl=conv_impl,
                    norm_impl=self.norm_impl,
                    name=f"layer{stage + 1}_{block}",
                )(x, train)

        # Pool in at least float32 so bfloat16 compute does not cost the heads precision.
        pool_dtype = jnp.promote_types(jnp.promote_types(self.dtype, self.param_dtype), jnp.float32)
        features = jnp.mean(x.astype(pool_dtype), axis=(1, 2))
        return features.reshape(batch_shape + features.shape[-1:])


ResNet50 = partial(ResNet, stage_sizes=(3, 4, 6, 3), width=64)
ResNetTiny = partial(ResNet, stage_sizes=(1, 1, 1, 1), width=8)
