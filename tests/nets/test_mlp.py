import jax
import jax.numpy as jnp
import numpy as np
import pytest

from egohmr_jax.nets.mlp import Norm, OutInDense, ResidualBlock, ResidualMLP, dense, transpose_kernel


def _key(seed):
    # RBG keys compile much faster than threefry on CPU, which dominates these tiny tests.
    return jax.random.key(seed, impl="rbg")


def test_residual_block_is_identity_plus_branch_and_keeps_width():
    block = ResidualBlock(norm="group", num_groups=4, dropout=0.0)
    x = jax.random.normal(_key(0), (3, 16))
    v = block.init(_key(1), x, train=False)
    y = block.apply(v, x, train=False)
    assert y.shape == x.shape
    # Zeroing the second Dense and its norm's affine makes the branch vanish: y == x.
    zeroed = jax.tree_util.tree_map_with_path(
        lambda p, a: jnp.zeros_like(a) if any(getattr(k, "key", None) in ("dense2", "norm2") for k in p) else a,
        v,
    )
    np.testing.assert_allclose(block.apply(zeroed, x, train=False), x, atol=1e-6)
    assert float(jnp.max(jnp.abs(y - x))) > 1e-3


def test_group_norm_handles_leading_axes_per_example():
    norm = Norm("group", num_groups=2)
    x = jax.random.normal(_key(0), (2, 3, 8)) * 5 + 3
    v = norm.init(_key(1), x, train=False)
    y = norm.apply(v, x, train=False)
    # Each example and group has zero mean and unit variance on its own.
    groups = np.asarray(y).reshape(2, 3, 2, 4)
    np.testing.assert_allclose(groups.mean(-1), 0.0, atol=1e-5)
    np.testing.assert_allclose(groups.var(-1), 1.0, atol=1e-3)
    # Same result as normalising the examples one at a time.
    single = norm.apply(v, x[1, 2][None], train=False)[0]
    np.testing.assert_allclose(y[1, 2], single, rtol=1e-5, atol=1e-6)


def test_dropout_only_in_training_and_batchnorm_option():
    block = ResidualBlock(norm="batch", dropout=0.5)
    x = jax.random.normal(_key(0), (8, 16))
    v = block.init(_key(1), x, train=False)
    assert "batch_stats" in v
    eval_a = block.apply(v, x, train=False)
    eval_b = block.apply(v, x, train=False)
    np.testing.assert_array_equal(eval_a, eval_b)
    train_a, upd = block.apply(v, x, train=True, rngs={"dropout": _key(2)}, mutable=["batch_stats"])
    train_b, _ = block.apply(v, x, train=True, rngs={"dropout": _key(3)}, mutable=["batch_stats"])
    assert float(jnp.max(jnp.abs(train_a - train_b))) > 1e-3
    assert not np.allclose(upd["batch_stats"]["norm1"]["BatchNorm_0"]["mean"], 0.0)


def test_group_norm_width_error_and_residual_mlp_shape():
    with pytest.raises(ValueError, match="divisible"):
        ResidualBlock(num_groups=8).init(_key(0), jnp.zeros((1, 12)), train=False)
    mlp = ResidualMLP(out_dim=5, width=16, num_stages=2)
    v = mlp.init(_key(0), jnp.zeros((2, 7)), train=False)
    assert mlp.apply(v, jnp.ones((2, 7)), train=False).shape == (2, 5)


@pytest.mark.parametrize("dtype", [None, jnp.bfloat16])
def test_out_in_dense_is_the_dense_of_the_transposed_kernel(dtype):
    x = jax.random.normal(_key(0), (2, 5, 12))  # leading axes are kept
    trained = dense(7, dtype=dtype, name="d")
    v = trained.init(_key(1), x)
    kernel = v["params"]["kernel"]
    served = transpose_kernel(kernel)
    # A physical transpose: a new row-major (out, in) array, not a view the consumer re-folds.
    assert served.shape == (7, 12)
    np.testing.assert_array_equal(np.asarray(served), np.asarray(kernel).T)
    layer = OutInDense(7, dtype=dtype)
    got = layer.apply({"params": {"kernel": served, "bias": v["params"]["bias"] + 0.5}}, x)
    want = trained.apply({"params": {"kernel": kernel, "bias": v["params"]["bias"] + 0.5}}, x)
    assert got.shape == (2, 5, 7) and got.dtype == want.dtype
    np.testing.assert_allclose(np.asarray(got, np.float32), np.asarray(want, np.float32), rtol=1e-5, atol=1e-5)
    # Its own init draws the in_out initialiser's distribution (fan-in = the input width).
    wide = OutInDense(64).init(_key(2), jnp.zeros((1, 512)))["params"]["kernel"]
    assert wide.shape == (64, 512)
    np.testing.assert_allclose(np.asarray(wide).std(), np.sqrt(2 / 512), rtol=0.05)


def test_residual_block_refuses_an_unknown_kernel_layout():
    block = ResidualBlock(num_groups=4, kernel_layout="in-out")
    with pytest.raises(ValueError, match="kernel_layout 'in-out'"):
        block.init(_key(0), jnp.zeros((1, 8)), train=False)
