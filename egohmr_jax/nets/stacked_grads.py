"""Weight gradients of dense layers that a scanned computation applies at every step, formed as
one product over the steps.

A reverse chain applies the same denoiser at each of its T steps. Differentiated as written,
every step forms its own (in, out) kernel gradient ``x_t^T g_t`` and ``lax.scan``'s transpose
adds it to a running sum: for a 2048 x 2048 kernel, T products that each write 16 MB and T
adds of 16 MB arrays (docs/benchmarks.md, "Where the remaining time goes", the reverse
chains). The sum is one product of the steps'
inputs and output cotangents stacked along the rows, ``X^T G``, which is what
:func:`with_stacked_kernel_grads` computes.

How: each layer adds a zero "probe" to its output, so the probe's cotangent is the output's,
and records its input; the computation is differentiated with the kernels held constant, and
each kernel's gradient is then a single matmul. For Flax layers :func:`probe_dense` is the
method interceptor that does the adding and recording (``flax.linen.intercept_methods``).
"""

from __future__ import annotations

from functools import partial
from typing import Any, Callable, Collection, Mapping

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import traverse_util
from jax import lax


def dense_kernels(params: Mapping[str, Any]) -> tuple[dict[str, jax.Array], dict]:
    """Split a parameter tree into its dense kernels and the rest.

    A dense kernel is a 2-D leaf named "kernel" (what ``nn.Dense`` stores). Returns
    ``(kernels, rest)``: kernels keyed by the layer's "/"-joined path (e.g. "stage0/dense1"), and
    the tree without them; :func:`with_dense_kernels` puts them back.
    """
    flat = traverse_util.flatten_dict(params)
    kernels, rest = {}, {}
    for path, leaf in flat.items():
        if path[-1] == "kernel" and jnp.ndim(leaf) == 2:
            kernels["/".join(path[:-1])] = leaf
        else:
            rest[path] = leaf
    return kernels, traverse_util.unflatten_dict(rest)


def with_dense_kernels(rest: Mapping[str, Any], kernels: Mapping[str, jax.Array]) -> dict:
    """The parameter tree that :func:`dense_kernels` split into ``kernels`` and ``rest``."""
    flat = traverse_util.flatten_dict(rest)
    for name, kernel in kernels.items():
        flat[tuple(name.split("/")) + ("kernel",)] = kernel
    return traverse_util.unflatten_dict(flat)


def probe_dense(names: Collection[str], probes: Mapping[str, jax.Array], recorded: dict):
    """A method interceptor (``with flax.linen.intercept_methods(probe_dense(...)):``) under which
    each ``nn.Dense`` whose "/"-joined module path is in ``names`` adds ``probes[path]`` to its
    output and stores its input in ``recorded[path]``, in the dtype its product rounds it to
    (a mixed layer's compute dtype, see :func:`~.precision.mixed_dot_general`). A layer called
    twice is refused: its two inputs would need two probes."""

    def interceptor(next_fun, args, kwargs, context):
        module = context.module
        if context.method_name != "__call__" or not isinstance(module, nn.Dense):
            return next_fun(*args, **kwargs)
        name = "/".join(module.path)
        if name not in names:
            return next_fun(*args, **kwargs)
        if name in recorded:
            raise ValueError(f"probe_dense: layer {name!r} was called twice; give each call its own layer")
        operand_dtype = getattr(module.dot_general, "compute_dtype", None) or module.dtype
        x = args[0]
        recorded[name] = x if operand_dtype is None else x.astype(operand_dtype)
        return next_fun(*args, **kwargs) + probes[name]

    return interceptor


def with_stacked_kernel_grads(
    fn: Callable, kernels: Mapping[str, jax.Array], primals: Any, probe_shape: tuple[int, ...]
) -> Any:
    """``fn(kernels, primals, zero probes)[0]``, whose gradient with respect to each kernel is
    formed as one product.

    Args:
      fn: ``fn(kernels, primals, probes) -> (out, inputs)``. It may use ``kernels[name]`` only as
        the right operand of one product per step whose result it adds ``probes[name]`` to, and
        returns the left operands as ``inputs[name]``, stacked over the steps, in the dtype the
        product multiplies them in (bfloat16 for a mixed product: the kernel gradient then
        rounds the cotangent to it too and accumulates in float32, as
        :func:`~.precision.mixed_matmul`'s does per step). Every probe and
        input has the leading shape ``probe_shape`` (e.g. (T, B) for T steps of a batch B).
        fn may close over values it is not differentiated with respect to (keys, noise): a
        gradient with respect to a closed-over traced value is refused by JAX.
      kernels: name -> (in, out) array.
      primals: the other differentiable inputs (any pytree).
      probe_shape: the probes' leading shape; each probe is ``probe_shape + (out,)``.

    Gradients: with respect to ``primals`` as fn's own; with respect to ``kernels[name]``,
    ``inputs[name]^T @ cotangent(probes[name])`` over all leading axes, the same sum that
    per-step products would add (up to float rounding, in another order).
    """
    if not kernels:
        return fn(kernels, primals, {})[0]
    return _stacked(fn, tuple(probe_shape), dict(kernels), primals)


def _zero_probes(kernels, probe_shape):
    return {name: jnp.zeros(probe_shape + (k.shape[-1],), k.dtype) for name, k in kernels.items()}


@partial(jax.custom_vjp, nondiff_argnums=(0, 1))
def _stacked(fn, probe_shape, kernels, primals):
    return fn(kernels, primals, _zero_probes(kernels, probe_shape))[0]


def _stacked_fwd(fn, probe_shape, kernels, primals):
    out, vjp, inputs = jax.vjp(lambda p, probes: fn(kernels, p, probes), primals,
                               _zero_probes(kernels, probe_shape), has_aux=True)
    if set(inputs) != set(kernels):
        raise ValueError(f"with_stacked_kernel_grads: fn recorded inputs for {sorted(inputs)}, "
                         f"expected one for every kernel {sorted(kernels)}")
    for name, x in inputs.items():
        if x.shape[:-1] != probe_shape or x.shape[-1] != kernels[name].shape[0]:
            raise ValueError(f"with_stacked_kernel_grads: input of {name!r} has shape {x.shape}; expected "
                             f"{probe_shape + (kernels[name].shape[0],)} (probe_shape + the kernel's input width)")
    # Zero-size arrays carry the dtypes the kernel cotangents must have.
    kernel_like = {name: jnp.zeros((0,), k.dtype) for name, k in kernels.items()}
    return out, (vjp, inputs, kernel_like)


def _stacked_bwd(fn, probe_shape, residuals, ct):
    vjp, inputs, kernel_like = residuals
    d_primals, d_probes = vjp(ct)
    d_kernels = {name: _rows_product(inputs[name], d_probes[name]).astype(kernel_like[name].dtype)
                 for name in kernel_like}
    return d_kernels, d_primals


def _rows_product(x: jax.Array, g: jax.Array) -> jax.Array:
    """``x^T g`` over every leading axis, (..., in) and (..., out) -> (in, out): both operands
    in x's dtype, accumulated in at least float32."""
    x = x.reshape((-1, x.shape[-1]))
    g = g.reshape((-1, g.shape[-1])).astype(x.dtype)
    return lax.dot_general(x, g, (((0,), (0,)), ((), ())), preferred_element_type=jnp.promote_types(x.dtype, jnp.float32))


_stacked.defvjp(_stacked_fwd, _stacked_bwd)
