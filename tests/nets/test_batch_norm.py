"""Tests for egohmr_jax/nets/batch_norm.py: the fused BatchNorm(+residual)(+ReLU) against
flax.linen.BatchNorm followed by the same ops under autodiff."""

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from egohmr_jax.nets.batch_norm import BatchNorm, batch_norm_train

SHAPE = (3, 5, 4, 6)


def _inputs(dtype, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.normal(0.7, 2.0, SHAPE)
    residual = rng.normal(size=SHAPE)
    scale, bias = rng.uniform(0.5, 1.5, SHAPE[-1]), rng.normal(size=SHAPE[-1])
    weights = rng.normal(size=SHAPE)  # a loss that weighs every output differently
    return [jnp.asarray(a, dtype) for a in (x, scale, bias, residual, weights)]


def _reference(x, scale, bias, residual, relu, dtype):
    """flax's BatchNorm in train mode, then the sum and ReLU as separate ops."""
    bn = nn.BatchNorm(use_running_average=False, momentum=0.9, epsilon=1e-5, dtype=dtype, param_dtype=scale.dtype)
    stats = {"mean": jnp.zeros(SHAPE[-1]), "var": jnp.ones(SHAPE[-1])}
    y, updated = bn.apply({"params": {"scale": scale, "bias": bias}, "batch_stats": stats}, x, mutable=["batch_stats"])
    if residual is not None:
        y = residual + y
    return (nn.relu(y) if relu else y), updated["batch_stats"]


@pytest.mark.parametrize("relu", [False, True])
@pytest.mark.parametrize("with_residual", [False, True])
def test_values_and_gradients_match_flax_batchnorm_under_autodiff(relu, with_residual):
    with jax.enable_x64(True):
        x, scale, bias, residual, weights = _inputs(jnp.float64)
        residual = residual if with_residual else None

        def fused(x, scale, bias, residual):
            return jnp.sum(weights * jnp.sin(batch_norm_train(x, scale, bias, residual, relu=relu)[0]))

        def reference(x, scale, bias, residual):
            return jnp.sum(weights * jnp.sin(_reference(x, scale, bias, residual, relu, jnp.float64)[0]))

        y, mean, var = batch_norm_train(x, scale, bias, residual, relu=relu)
        want, stats = _reference(x, scale, bias, residual, relu, jnp.float64)
        np.testing.assert_allclose(y, want, rtol=1e-12, atol=1e-12)
        # flax's running averages after one step (momentum 0.9 from 0 and 1) give its statistics.
        np.testing.assert_allclose(0.1 * mean, stats["mean"], rtol=1e-12)
        np.testing.assert_allclose(0.9 + 0.1 * var, stats["var"], rtol=1e-12)
        if relu:
            assert float(jnp.mean(y == 0)) > 0.2  # the mask is exercised
        got = jax.grad(fused, argnums=(0, 1, 2, 3))(x, scale, bias, residual)
        expected = jax.grad(reference, argnums=(0, 1, 2, 3))(x, scale, bias, residual)
        assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(expected)
        for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(expected)):
            np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12)


def test_gradients_through_the_returned_statistics_are_exact():
    # The running-average update does not differentiate them, but the VJP must still be right.
    with jax.enable_x64(True):
        x, scale, bias, _, weights = _inputs(jnp.float64, seed=1)
        c = jnp.linspace(-1.0, 2.0, SHAPE[-1])

        def fused(x):
            y, mean, var = batch_norm_train(x, scale, bias, relu=True)
            return jnp.sum(weights * y) + jnp.sum(c * mean) + jnp.sum(c**2 * var)

        def reference(x):
            mean = jnp.mean(x, axis=(0, 1, 2))
            var = jnp.mean(x * x, axis=(0, 1, 2)) - mean**2
            y = nn.relu((x - mean) * (jax.lax.rsqrt(var + 1e-5) * scale) + bias)
            return jnp.sum(weights * y) + jnp.sum(c * mean) + jnp.sum(c**2 * var)

        np.testing.assert_allclose(jax.grad(fused)(x), jax.grad(reference)(x), rtol=1e-10, atol=1e-12)


def test_float32_forward_is_flax_bit_for_bit():
    x, scale, bias, residual, _ = _inputs(jnp.float32)
    for res in (None, residual):
        y = jax.jit(lambda x, r: batch_norm_train(x, scale, bias, r, relu=True)[0])(x, res)
        want = jax.jit(lambda x, r: _reference(x, scale, bias, r, True, jnp.float32)[0])(x, res)
        np.testing.assert_array_equal(y, want)


def test_bfloat16_keeps_dtypes_and_tracks_float32():
    x, scale, bias, residual, weights = _inputs(jnp.float32, seed=2)
    xb, rb = x.astype(jnp.bfloat16), residual.astype(jnp.bfloat16)

    def loss(x, scale, bias, residual, dtype):
        y = batch_norm_train(x, scale, bias, residual, relu=True, dtype=dtype)[0]
        return jnp.sum(weights * y.astype(jnp.float32)), y

    (_, y), grads = jax.value_and_grad(loss, argnums=(0, 1, 2, 3), has_aux=True)(xb, scale, bias, rb, jnp.bfloat16)
    (_, y32), grads32 = jax.value_and_grad(loss, argnums=(0, 1, 2, 3), has_aux=True)(
        xb.astype(jnp.float32), scale, bias, rb.astype(jnp.float32), jnp.float32)
    assert y.dtype == jnp.bfloat16
    assert [g.dtype for g in grads] == [jnp.bfloat16, jnp.float32, jnp.float32, jnp.bfloat16]
    np.testing.assert_allclose(y.astype(jnp.float32), y32, rtol=2e-2, atol=2e-2)
    for g, g32 in zip(grads, grads32):
        np.testing.assert_allclose(g.astype(jnp.float32), g32, rtol=3e-2, atol=3e-2 * float(jnp.max(jnp.abs(g32))))


@pytest.mark.parametrize("zero_scale", [False, True])
def test_module_has_flax_batchnorms_variables_and_running_averages(zero_scale):
    x, _, _, residual, _ = _inputs(jnp.float32, seed=3)
    kw = dict(momentum=0.9, epsilon=1e-5, scale_init=nn.initializers.zeros if zero_scale else nn.initializers.ones)
    ours, theirs = BatchNorm(use_running_average=False, relu=True, **kw), nn.BatchNorm(use_running_average=False, **kw)
    variables = ours.init(jax.random.key(0), x, residual)
    reference = theirs.init(jax.random.key(0), x)
    assert jax.tree_util.tree_map(lambda a: (a.shape, a.dtype), variables) == jax.tree_util.tree_map(
        lambda a: (a.shape, a.dtype), reference)
    np.testing.assert_array_equal(variables["params"]["scale"], reference["params"]["scale"])
    # Initialising does not move the running averages (flax's behaviour).
    np.testing.assert_array_equal(variables["batch_stats"]["mean"], np.zeros(SHAPE[-1]))

    variables = {"params": {"scale": jnp.linspace(0.5, 1.5, SHAPE[-1]), "bias": jnp.linspace(-1, 1, SHAPE[-1])},
                 "batch_stats": {"mean": jnp.full(SHAPE[-1], 0.3), "var": jnp.full(SHAPE[-1], 2.0)}}
    y, updated = ours.apply(variables, x, residual, mutable=["batch_stats"])
    want, want_updated = theirs.apply(variables, x, mutable=["batch_stats"])
    np.testing.assert_array_equal(y, nn.relu(residual + want))
    for key in ("mean", "var"):
        np.testing.assert_allclose(updated["batch_stats"][key], want_updated["batch_stats"][key], rtol=1e-6)

    evaluation = BatchNorm(use_running_average=True, relu=False, **kw)
    want_eval = nn.BatchNorm(use_running_average=True, **kw).apply(variables, x)
    np.testing.assert_array_equal(evaluation.apply(variables, x), want_eval)
