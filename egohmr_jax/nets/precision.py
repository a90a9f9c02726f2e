"""Mixed-precision matmuls: bfloat16 operands, float32 accumulation, float32 gradients.

``train.compute_dtype: bfloat16`` routes every matmul of the encoders' matmul convolutions and
of the denoisers through :func:`mixed_matmul`. Two things about XLA:CPU (jax 0.10.2) decide its
shape, both measured by ``bin/bench_ops.py`` (docs/benchmarks.md, "Per-op kernels"):

* a bf16 x bf16 dot whose result is bf16 runs on the float32 path (slower than float32), while
  the same dot with ``preferred_element_type=float32`` reaches the AMX-BF16 kernels (several
  times the float32 matmul peak). So the product always accumulates and returns float32.
* JAX's own transpose of such a dot multiplies the float32 cotangent with a bf16 operand: a
  mixed-dtype dot that falls back to float32, and the weight gradient is rounded to bf16 on the
  way back to its float32 parameter. The custom VJP here rounds the cotangent to bf16 instead
  and runs both gradient products as bf16 x bf16 -> float32, so the weight gradient reaches the
  optimiser in float32, unrounded.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
from jax import lax

#: compute dtypes that take the mixed path (float32 and float64 use the plain ops unchanged).
MIXED_DTYPES = (jnp.bfloat16,)


def is_mixed(dtype: Any) -> bool:
    """Whether ``dtype`` (a name, numpy/jnp dtype or None) is a mixed-precision compute dtype."""
    return dtype is not None and jnp.dtype(dtype) in [jnp.dtype(d) for d in MIXED_DTYPES]


@partial(jax.custom_vjp, nondiff_argnums=(2, 3))
def _mixed_matmul(x, w, compute_dtype, out_dtype):
    y = lax.dot_general(x.astype(compute_dtype), w.astype(compute_dtype), (((x.ndim - 1,), (0,)), ((), ())),
                        preferred_element_type=jnp.float32)
    return y.astype(out_dtype)


def _mixed_matmul_fwd(x, w, compute_dtype, out_dtype):
    xc, wc = x.astype(compute_dtype), w.astype(compute_dtype)
    y = lax.dot_general(xc, wc, (((x.ndim - 1,), (0,)), ((), ())), preferred_element_type=jnp.float32)
    # Residuals are the bf16 operands (half the memory); zero-size arrays carry the dtypes
    # the cotangents must have.
    return y.astype(out_dtype), (xc, wc, jnp.zeros((0,), x.dtype), jnp.zeros((0,), w.dtype))


def _mixed_matmul_bwd(compute_dtype, out_dtype, residuals, ct):
    xc, wc, x_like, w_like = residuals
    g = ct.astype(compute_dtype)
    dx = lax.dot_general(g, wc, (((g.ndim - 1,), (1,)), ((), ())), preferred_element_type=jnp.float32)
    lead = tuple(range(xc.ndim - 1))
    dw = lax.dot_general(xc, g, ((lead, lead), ((), ())), preferred_element_type=jnp.float32)
    return dx.astype(x_like.dtype), dw.astype(w_like.dtype)


_mixed_matmul.defvjp(_mixed_matmul_fwd, _mixed_matmul_bwd)


def mixed_matmul(x: jax.Array, w: jax.Array, compute_dtype: Any = jnp.bfloat16, out_dtype: Any = jnp.float32) -> jax.Array:
    """``x (..., K) @ w (K, N) -> (..., N)`` with operands rounded to ``compute_dtype``,
    float32 accumulation, the result in ``out_dtype``; gradients as described above, each in
    the dtype of its input."""
    if w.ndim != 2 or x.shape[-1] != w.shape[0]:
        raise ValueError(f"mixed_matmul: cannot contract x {x.shape} with w {w.shape}")
    return _mixed_matmul(x, w, jnp.dtype(compute_dtype), jnp.dtype(out_dtype))


def mixed_dot_general(compute_dtype: Any = jnp.bfloat16):
    """A ``dot_general`` for ``flax.linen.Dense(dot_general=...)``: its one contraction (last
    axis of the input with the kernel's first) as :func:`mixed_matmul`, float32 out."""

    def dot_general(lhs, rhs, dimension_numbers, precision=None, preferred_element_type=None, **_):
        (contract_l, contract_r), (batch_l, batch_r) = dimension_numbers
        if tuple(contract_l) != (lhs.ndim - 1,) or tuple(contract_r) != (0,) or batch_l or batch_r or rhs.ndim != 2:
            raise ValueError(f"mixed_dot_general: only x @ kernel is supported, got {dimension_numbers}")
        return mixed_matmul(lhs, rhs, compute_dtype, jnp.float32)

    # Read by nets.stacked_grads.probe_dense: the dtype the product rounds its input to.
    dot_general.compute_dtype = jnp.dtype(compute_dtype)
    return dot_general
