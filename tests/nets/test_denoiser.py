import jax
import jax.numpy as jnp
import numpy as np
import pytest

from egohmr_jax.nets.denoiser import Denoiser, serving_params, timestep_embedding


def _key(seed):
    # RBG keys compile much faster than threefry on CPU, which dominates these tiny tests.
    return jax.random.key(seed, impl="rbg")


SMALL = dict(pose_proj=8, feature_proj=16, time_embed=8, time_hidden=8, time_proj=8, num_stages=2, dropout=0.0)


def test_timestep_embedding_matches_transformer_sinusoid():
    emb = np.asarray(timestep_embedding(jnp.array([1, 4]), 8))
    pos = np.array([0.0, 3.0])[:, None]
    freqs = np.exp(-np.arange(0, 8, 2) / 8 * np.log(10000.0))
    np.testing.assert_allclose(emb, np.concatenate([np.sin(pos * freqs), np.cos(pos * freqs)], -1), rtol=1e-6)


def test_denoiser_shapes_layout_and_time_dependence():
    den = Denoiser(out_dim=12, num_steps=10, **SMALL)
    z = jax.random.normal(_key(0), (3, 12))
    c = jax.random.normal(_key(1), (3, 20))
    v = jax.jit(lambda k: den.init(k, z, c, 1, train=False))(_key(2))
    p = v["params"]
    assert p["pose_proj"]["kernel"].shape == (12, 8)
    assert p["feature_proj"]["kernel"].shape == (20, 16)
    assert p["time_dense1"]["kernel"].shape == (8, 8)
    assert p["stage0"]["dense1"]["kernel"].shape == (32, 32)
    assert p["output"]["kernel"].shape == (32, 12)
    apply = jax.jit(lambda v, z, c, t: den.apply(v, z, c, t, train=False))
    out1 = apply(v, z, c, 1)
    out5 = apply(v, z, c, 5)
    assert out1.shape == (3, 12)
    assert float(jnp.max(jnp.abs(out1 - out5))) > 1e-4
    # Per-example steps equal the scalar step example by example.
    mixed = apply(v, z, c, jnp.array([1, 5, 1]))
    np.testing.assert_allclose(mixed[1], out5[1], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(mixed[0], out1[0], rtol=1e-5, atol=1e-6)
    # The condition matters.
    assert float(jnp.max(jnp.abs(apply(v, z, c + 1.0, 1) - out1))) > 1e-4


def test_kaiming_normal_init_scale():
    den = Denoiser(out_dim=6, pose_proj=256, feature_proj=512, time_embed=8, time_hidden=8, time_proj=256, num_stages=1)
    v = jax.jit(lambda k: den.init(k, jnp.zeros((1, 6)), jnp.zeros((1, 64)), 1, train=False))(_key(0))
    k = np.asarray(v["params"]["stage0"]["dense1"]["kernel"])  # fan_in 1024
    np.testing.assert_allclose(k.std(), np.sqrt(2 / 1024), rtol=0.05)
    # Untruncated normal, as torch's kaiming_normal_: values beyond 2 std occur.
    assert np.abs(k).max() > 2.5 * np.sqrt(2 / 1024)


def test_learned_time_table_option():
    den = Denoiser(out_dim=6, num_steps=4, learned_time_table=True, **SMALL)
    v = jax.jit(lambda k: den.init(k, jnp.zeros((2, 6)), jnp.zeros((2, 5)), 1, train=False))(_key(0))
    table = v["params"]["time_table"]
    np.testing.assert_allclose(table, timestep_embedding(jnp.arange(1, 5), 8), rtol=1e-6)
    loss = lambda p: jnp.sum(den.apply({"params": p}, jnp.ones((2, 6)), jnp.ones((2, 5)), 3, train=False))  # noqa: E731
    g = jax.jit(jax.grad(loss))(v["params"])
    assert float(jnp.abs(g["time_table"][2]).sum()) > 0 and float(jnp.abs(g["time_table"][0]).sum()) == 0


def test_split_first_layer_is_the_same_function_and_the_same_parameters():
    # The eval-time SplitDense of stage0/dense1 against the one product over the concatenation,
    # vmapped over K samples of z with one shared condition, as sample_poses runs it.
    kw = dict(out_dim=12, num_steps=10, **SMALL)
    split, joined = Denoiser(**kw), Denoiser(split_first_layer=False, **kw)
    z = jax.random.normal(_key(0), (5, 3, 12))  # K = 5 samples of a batch of 3
    c = 3.0 * jax.random.normal(_key(1), (3, 20))
    v = jax.jit(lambda k: joined.init(k, z[0], c, 1, train=False))(_key(2))
    v_split = jax.jit(lambda k: split.init(k, z[0], c, 1, train=False))(_key(2))
    assert jax.tree.map(jnp.shape, v) == jax.tree.map(jnp.shape, v_split)

    def run(module):
        return jax.jit(jax.vmap(lambda zk: module.apply(v, zk, c, 4, train=False)))(z)

    a, b = np.asarray(run(split)), np.asarray(run(joined))
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6 * np.abs(b).max())
    # Training never splits: the same program, bit for bit.
    train_kw = dict(train=True, rngs={"dropout": _key(3)})
    ta = split.apply(v, z[0], c, 4, **train_kw)
    tb = joined.apply(v, z[0], c, 4, **train_kw)
    np.testing.assert_array_equal(np.asarray(ta), np.asarray(tb))


def test_serving_form_is_the_same_function():
    # kernel_layout "out_in" with serving_params' kernels: the trained denoiser's output,
    # vmapped over K as sample_poses runs it, with and without the split first layer.
    z = jax.random.normal(_key(0), (4, 3, 12))
    c = 3.0 * jax.random.normal(_key(1), (3, 20))
    for split in (True, False):
        trained = Denoiser(out_dim=12, num_steps=10, split_first_layer=split, **SMALL)
        v = jax.jit(lambda k: trained.init(k, z[0], c, 1, train=False))(_key(2))
        p = serving_params(trained, v["params"])
        for i in range(SMALL["num_stages"]):
            for j in (1, 2):
                before = np.asarray(v["params"][f"stage{i}"][f"dense{j}"]["kernel"])
                after = np.asarray(p[f"stage{i}"][f"dense{j}"]["kernel"])
                np.testing.assert_array_equal(after, before if (split and i == 0 and j == 1) else before.T)
        assert p["output"] is v["params"]["output"]  # untouched arrays are shared, not copied
        served = trained.clone(kernel_layout="out_in")

        def run(module, variables):
            return jax.jit(jax.vmap(lambda zk: module.apply(variables, zk, c, 4, train=False)))(z)

        want = np.asarray(run(trained, v))
        got = np.asarray(run(served, {"params": p}))
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5 * np.abs(want).max())
    with pytest.raises(ValueError, match="serving form, for train=False only"):
        served.apply({"params": p}, z[0], c, 4, train=True, rngs={"dropout": _key(3)})
    with pytest.raises(ValueError, match="expected the trained denoiser"):
        serving_params(served, p)


def test_a_mixed_precision_serving_form_stores_its_kernels_in_bf16_with_the_same_result():
    trained = Denoiser(out_dim=12, num_steps=10, dtype=jnp.bfloat16, **SMALL)
    z = jax.random.normal(_key(0), (4, 3, 12))
    c = jax.random.normal(_key(1), (3, 20))
    v = jax.jit(lambda k: trained.init(k, z[0], c, 1, train=False))(_key(2))
    p = serving_params(trained, v["params"])
    assert p["stage1"]["dense1"]["kernel"].dtype == jnp.bfloat16
    assert p["stage0"]["dense1"]["kernel"].dtype == jnp.float32  # the split layer: untouched
    assert p["output"]["kernel"].dtype == jnp.float32

    def run(module, variables):
        return jax.jit(jax.vmap(lambda zk: module.apply(variables, zk, c, 4, train=False)))(z)

    want = np.asarray(run(trained, v))
    got = np.asarray(run(trained.clone(kernel_layout="out_in"), {"params": p}))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5 * np.abs(want).max())
