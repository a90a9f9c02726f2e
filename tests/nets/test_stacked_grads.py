import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from egohmr_jax.nets.mlp import dense
from egohmr_jax.nets.stacked_grads import dense_kernels, probe_dense, with_dense_kernels, with_stacked_kernel_grads

T, B, W = 5, 3, 16


def _key(seed):
    return jax.random.key(seed, impl="rbg")


class Step(nn.Module):
    """Two dense layers and a norm, applied once per step of a scan (as the denoisers are)."""

    dtype: object = None

    @nn.compact
    def __call__(self, h, c):
        y = nn.relu(dense(W, dtype=self.dtype, name="hidden")(jnp.concatenate([h, c], -1)))
        y = nn.LayerNorm(name="norm")(y)
        return h + jnp.tanh(dense(W, dtype=self.dtype, name="out")(y))


def _chain(step, probed):
    """A T-step scan of ``step`` (per-step autodiff) or, with ``probed``, the form
    with_stacked_kernel_grads takes: kernels separate, probes in, inputs out."""

    def run(params, h0, c):
        def body(h, _):
            return step.apply({"params": params}, h, c), None

        return jax.lax.scan(body, h0, None, length=T)[0]

    def fn(kernels, primals, probes):
        rest, h0, c = primals
        params = with_dense_kernels(rest, kernels)

        def body(h, step_probes):
            recorded = {}
            with nn.intercept_methods(probe_dense(kernels, step_probes, recorded)):
                h = step.apply({"params": params}, h, c)
            return h, recorded

        return jax.lax.scan(body, h0, probes)

    if not probed:
        return run

    def stacked(params, h0, c):
        kernels, rest = dense_kernels(params)
        return with_stacked_kernel_grads(fn, kernels, (rest, h0, c), (T, B))

    return stacked


def _problem(dtype=None):
    step = Step(dtype)
    h0 = jax.random.normal(_key(0), (B, W))
    c = jax.random.normal(_key(1), (B, 4))
    params = step.init(_key(2), h0, c)["params"]
    return step, params, h0, c


def _grads(chain, params, h0, c):
    return jax.jit(jax.value_and_grad(lambda p, h, c: jnp.sum(jnp.sin(chain(p, h, c))), argnums=(0, 1, 2)))(params, h0, c)


@pytest.mark.parametrize("dtype", [None, jnp.bfloat16])
def test_stacked_kernel_gradients_equal_the_per_step_ones(dtype):
    step, params, h0, c = _problem(dtype)
    value, grads = _grads(_chain(step, False), params, h0, c)
    value_s, grads_s = _grads(_chain(step, True), params, h0, c)
    np.testing.assert_array_equal(value_s, value)
    # float32: the same sum in another order; bfloat16: both round the same operands to bf16
    # and accumulate in float32.
    for (path, a), b in zip(jax.tree_util.tree_leaves_with_path(grads), jax.tree.leaves(grads_s)):
        assert b.dtype == a.dtype, path
        np.testing.assert_allclose(b, a, rtol=2e-5, atol=2e-6 * float(jnp.max(jnp.abs(a))), err_msg=str(path))
    assert float(jnp.max(jnp.abs(grads_s[0]["hidden"]["kernel"]))) > 0


def _sub_jaxprs(value):
    if hasattr(value, "eqns"):
        yield value
    elif hasattr(value, "jaxpr") and hasattr(value.jaxpr, "eqns"):
        yield value.jaxpr
    elif isinstance(value, (tuple, list)):
        for v in value:
            yield from _sub_jaxprs(v)


def _scan_outputs(jaxpr):
    """Shapes of every scan output in a jaxpr, nested jaxprs included."""
    shapes = []
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "scan":
            shapes += [tuple(v.aval.shape) for v in eqn.outvars]
        for value in eqn.params.values():
            for sub in _sub_jaxprs(value):
                shapes += _scan_outputs(sub)
    return shapes


def test_no_scan_accumulates_a_kernel_gradient():
    # Per-step autodiff carries each kernel's gradient through the transposed scan and adds to
    # it every step; the stacked form must leave the kernels out of every scan.
    step, params, h0, c = _problem()
    kernel_shapes = {tuple(k.shape) for k in dense_kernels(params)[0].values()}

    def scans(chain):
        loss = lambda p: jnp.sum(chain(p, h0, c))  # noqa: E731
        return _scan_outputs(jax.make_jaxpr(jax.grad(loss))(params).jaxpr)

    assert kernel_shapes & set(scans(_chain(step, False)))
    assert not kernel_shapes & set(scans(_chain(step, True)))


def test_a_kernel_without_a_recorded_input_is_refused():
    step, params, h0, c = _problem()
    kernels, rest = dense_kernels(params)
    kernels["extra"] = jnp.zeros((W, W))

    def fn(kernels, primals, probes):
        h0, c = primals
        recorded = {}
        with nn.intercept_methods(probe_dense(kernels, jax.tree.map(lambda p: p[0], probes), recorded)):
            h = step.apply({"params": with_dense_kernels(rest, {k: v for k, v in kernels.items() if k != "extra"})}, h0, c)
        return h, jax.tree.map(lambda x: x[None], recorded)

    with pytest.raises(ValueError, match="extra"):
        jax.grad(lambda k: jnp.sum(with_stacked_kernel_grads(fn, k, (h0, c), (1, B))))(kernels)


def test_probe_dense_refuses_a_layer_called_twice():
    class Twice(nn.Module):
        @nn.compact
        def __call__(self, x):
            layer = nn.Dense(W, name="shared")
            return layer(layer(x))

    x = jnp.ones((B, W))
    params = Twice().init(_key(0), x)["params"]
    with pytest.raises(ValueError, match="shared"):
        with nn.intercept_methods(probe_dense(["shared"], {"shared": jnp.zeros((B, W))}, {})):
            Twice().apply({"params": params}, x)


def test_dense_kernels_split_and_rejoin_the_tree():
    _, params, _, _ = _problem()
    kernels, rest = dense_kernels(params)
    assert sorted(kernels) == ["hidden", "out"]
    assert "kernel" not in rest["hidden"] and "bias" in rest["hidden"] and "scale" in rest["norm"]
    rejoined = with_dense_kernels(rest, kernels)
    assert jax.tree.structure(rejoined) == jax.tree.structure(params)
    for a, b in zip(jax.tree.leaves(rejoined), jax.tree.leaves(params)):
        assert a is b
