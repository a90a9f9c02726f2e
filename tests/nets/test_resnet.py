"""Tests for egohmr_jax/nets/resnet.py: shapes, BatchNorm state, torch-style padding, dtypes.

Numerical parity with a torch ResNet lives in tests/test_weights.py.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from egohmr_jax.nets.resnet import SMALL_MAP_PIXELS, ResNet, ResNet50, ResNetTiny, resolve_conv_impl

# torchvision's resnet50 has 25,557,032 parameters; its fc layer holds 2048 * 1000 + 1000.
TORCHVISION_RESNET50_PARAMS_WITHOUT_FC = 25_557_032 - (2048 * 1000 + 1000)


def _images(seed, shape=(2, 32, 32, 3)):
    return jnp.asarray(np.random.default_rng(seed).normal(size=shape), jnp.float32)


def _init(model, x):
    # The 'rbg' PRNG compiles several times faster than threefry on CPU; the values do not matter.
    return jax.jit(lambda x: model.init(jax.random.key(0, impl="rbg"), x, train=False))(x)


def _randomise(variables, seed):
    """Random BatchNorm params and running stats (near 1 / 0, so activations stay O(1)), so that
    zero-initialised scales and unit variances cannot hide errors. Kernels keep their init."""
    rng = np.random.default_rng(seed)

    def fill(path, leaf):
        name = jax.tree_util.keystr(path)
        if name.endswith("['kernel']"):
            return leaf
        if name.endswith("['var']") or name.endswith("['scale']"):
            return jnp.asarray(rng.uniform(0.5, 1.5, leaf.shape), leaf.dtype)
        return jnp.asarray(rng.normal(0.0, 0.1, leaf.shape), leaf.dtype)

    return jax.tree_util.tree_map_with_path(fill, variables)


@pytest.fixture(scope="module")
def tiny():
    model = ResNetTiny()
    x = _images(1)
    initial = _init(model, x)
    apply_eval = jax.jit(lambda v, x: model.apply(v, x, train=False))
    return model, initial, _randomise(initial, 2), x, apply_eval


def test_tiny_features_shape_and_variables(tiny):
    model, initial, variables, x, apply_eval = tiny
    assert set(initial) == {"params", "batch_stats"}
    features = apply_eval(variables, x)
    assert features.shape == (2, 32 * 8) == (2, model.num_features)
    assert features.dtype == jnp.float32
    assert bool(jnp.all(jnp.isfinite(features))) and float(jnp.std(features)) > 0
    # Every block in torchvision order, with a projection shortcut where channels change.
    params = initial["params"]
    assert set(params) == {"conv1", "bn1", "layer1_0", "layer2_0", "layer3_0", "layer4_0"}
    assert params["layer1_0"]["downsample_conv"]["kernel"].shape == (1, 1, 8, 32)
    assert params["layer2_0"]["conv2"]["kernel"].shape == (3, 3, 16, 16)


def test_leading_batch_dims_are_kept(tiny):
    model, _, variables, _, _ = tiny
    x = jax.ShapeDtypeStruct((4, 3, 32, 32, 3), jnp.float32)
    out = jax.eval_shape(lambda v, x: model.apply(v, x, train=False), variables, x)
    assert out.shape == (4, 3, 256)


def test_last_batchnorm_of_every_block_starts_at_zero_scale(tiny):
    _, initial, _, _, _ = tiny
    params = initial["params"]
    for name in ("layer1_0", "layer2_0", "layer3_0", "layer4_0"):
        assert not np.any(params[name]["bn3"]["scale"]), name
        assert np.all(params[name]["bn1"]["scale"] == 1.0), name
        assert np.all(params[name]["downsample_bn"]["scale"] == 1.0), name


def test_train_mode_uses_batch_stats_and_updates_them_with_momentum_0_9(tiny):
    model, _, variables, x, apply_eval = tiny
    x = 3.0 + 2.0 * x  # far from any running mean, so batch and running stats differ
    train = jax.jit(lambda v, x: model.apply(v, x, train=True, mutable=["batch_stats"]))
    features_train, updated = train(variables, x)
    old = variables["batch_stats"]["bn1"]
    new = updated["batch_stats"]["bn1"]
    # The stem convolution recomputed independently (torch's symmetric padding 3): new running
    # mean = 0.9 old + 0.1 batch mean; the running var uses the biased batch variance (Flax).
    stem = jax.lax.conv_general_dilated(
        x,
        variables["params"]["conv1"]["kernel"],
        (2, 2),
        ((3, 3), (3, 3)),
        dimension_numbers=("NHWC", "HWIO", "NHWC"),
    )
    batch_mean = stem.mean(axis=(0, 1, 2))
    batch_var = stem.var(axis=(0, 1, 2))
    np.testing.assert_allclose(
        new["mean"], 0.9 * old["mean"] + 0.1 * batch_mean, rtol=1e-4, atol=1e-4
    )
    np.testing.assert_allclose(new["var"], 0.9 * old["var"] + 0.1 * batch_var, rtol=1e-4, atol=1e-4)

    assert not np.allclose(features_train, apply_eval(variables, x), rtol=1e-3)
    assert not np.allclose(
        apply_eval(variables, x), apply_eval({"params": variables["params"], **updated}, x)
    )


@pytest.mark.slow
def test_gradients_reach_the_stem_shortcuts_and_closed_residual_branches(tiny):
    model, initial, _, x, _ = tiny

    @jax.jit
    def grad(params):
        def loss(params):
            features, _ = model.apply(
                {"params": params, "batch_stats": initial["batch_stats"]},
                x,
                train=True,
                mutable=["batch_stats"],
            )
            return jnp.sum(features**2)

        return jax.grad(loss)(params)

    # At init (bn3 scales zero) the residual branches are closed: conv1..conv3 of each block get
    # no gradient on this step, but the stem, every shortcut and every bn3 itself must.
    grads = grad(initial["params"])
    assert float(jnp.abs(grads["conv1"]["kernel"]).sum()) > 0
    for name in ("layer1_0", "layer2_0", "layer3_0", "layer4_0"):
        assert float(jnp.abs(grads[name]["bn3"]["scale"]).sum()) > 0, name
        assert float(jnp.abs(grads[name]["downsample_conv"]["kernel"]).sum()) > 0, name
        assert not np.any(grads[name]["conv1"]["kernel"]), name


def test_strided_layers_pad_like_torch_on_even_sizes(tiny):
    """The stride-2 3x3 conv and the stem max-pool pad one pixel on BOTH sides.

    Flax 'SAME' pads (0, 1) there on even sizes; that shifts the maps by a pixel and breaks
    torchvision weights. Each layer is recomputed from its captured input with explicit padding.
    """
    model, _, variables, x, _ = tiny
    _, state = jax.jit(
        lambda v, x: model.apply(v, x, train=False, capture_intermediates=True)
    )(variables, x)
    inter = state["intermediates"]
    dims = ("NHWC", "HWIO", "NHWC")

    block = variables["params"]["layer2_0"]
    conv2_in = jax.nn.relu(inter["layer2_0"]["bn1"]["__call__"][0])
    assert conv2_in.shape[1] % 2 == 0
    conv2_ref = jax.lax.conv_general_dilated(
        conv2_in, block["conv2"]["kernel"], (2, 2), ((1, 1), (1, 1)), dimension_numbers=dims
    )
    np.testing.assert_allclose(
        inter["layer2_0"]["conv2"]["__call__"][0], conv2_ref, rtol=1e-4, atol=1e-5
    )

    stem = jax.nn.relu(inter["bn1"]["__call__"][0])
    assert stem.shape[1] % 2 == 0
    pooled = jax.lax.reduce_window(
        stem, -jnp.inf, jax.lax.max, (1, 3, 3, 1), (1, 2, 2, 1), ((0, 0), (1, 1), (1, 1), (0, 0))
    )
    shortcut_ref = jnp.einsum(
        "bhwc,cd->bhwd", pooled, variables["params"]["layer1_0"]["downsample_conv"]["kernel"][0, 0]
    )
    np.testing.assert_allclose(
        inter["layer1_0"]["downsample_conv"]["__call__"][0], shortcut_ref, rtol=1e-4, atol=1e-5
    )


def test_bfloat16_compute_keeps_float32_params_and_tracks_float32(tiny):
    _, _, variables, x, apply_eval = tiny
    model16 = ResNetTiny(dtype=jnp.bfloat16)
    shapes16 = jax.eval_shape(lambda x: model16.init(jax.random.key(0), x, train=False), x)
    assert all(leaf.dtype == jnp.float32 for leaf in jax.tree_util.tree_leaves(shapes16))
    f32 = apply_eval(variables, x)
    f16 = jax.jit(lambda v, x: model16.apply(v, x, train=False))(variables, x)
    assert f16.dtype == jnp.float32
    rel = jnp.linalg.norm(f16 - f32) / jnp.linalg.norm(f32)
    assert 0 < float(rel) < 0.05


@pytest.mark.slow
def test_float64_works_in_x64_mode(tiny):
    _, _, variables, x, apply_eval = tiny
    out32 = apply_eval(variables, x)
    with jax.enable_x64(True):
        model = ResNetTiny(dtype=jnp.float64, param_dtype=jnp.float64)
        v64 = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), variables)
        out = jax.jit(lambda v, x: model.apply(v, x, train=False))(v64, jnp.asarray(x, jnp.float64))
        assert out.dtype == jnp.float64
        np.testing.assert_allclose(out, out32, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("shape", [(2, 32, 32), (2, 32, 32, 1)])
def test_bad_input_shape_is_rejected(tiny, shape):
    model, initial, _, _, _ = tiny
    with pytest.raises(ValueError, match=r"\(\.\.\., H, W, 3\)"):
        model.apply(initial, jnp.zeros(shape), train=False)


def test_integer_images_are_rejected(tiny):
    model, initial, _, _, _ = tiny
    with pytest.raises(ValueError, match="normalised float"):
        model.apply(initial, jnp.zeros((1, 32, 32, 3), jnp.uint8), train=False)


def test_resnet50_paper_size_shapes_and_parameter_count():
    model = ResNet50()
    x = jax.ShapeDtypeStruct((2, 384, 384, 3), jnp.float32)
    variables = jax.eval_shape(lambda x: model.init(jax.random.key(0), x, train=False), x)
    count = sum(int(np.prod(leaf.shape)) for leaf in jax.tree_util.tree_leaves(variables["params"]))
    assert count == TORCHVISION_RESNET50_PARAMS_WITHOUT_FC
    out = jax.eval_shape(lambda v, x: model.apply(v, x, train=False), variables, x)
    assert out.shape == (2, 2048) and out.dtype == jnp.float32
    assert [k for k in variables["params"] if k.startswith("layer")] == [
        f"layer{s}_{b}" for s, n in zip(range(1, 5), (3, 4, 6, 3)) for b in range(n)
    ]


def test_width_and_depth_knobs_set_the_feature_size():
    model = ResNet(stage_sizes=(1, 2), width=4)
    out, variables = jax.eval_shape(
        lambda: model.init_with_output(jax.random.key(0), jnp.zeros((1, 16, 16, 3)), train=False)
    )
    assert out.shape == (1, 4 * 4 * 2) == (1, model.num_features)
    assert {"layer2_0", "layer2_1"} <= set(variables["params"])
    assert "downsample_conv" not in variables["params"]["layer2_1"]


# matmul_small's convolutions are matmul's MatmulConv or lax ones, so one odd size checks its
# wiring (at 29 px: lax 3x3 convolutions onto 15x15 and 8x8 maps, matmuls onto 4x4 and smaller).
@pytest.mark.parametrize(
    "impl,size,norm",
    [("matmul", 32, "flax"), ("matmul", 29, "flax"), ("matmul_small", 29, "flax"), ("matmul_wgrad", 29, "fused"),
     ("xla", 29, "fused")],
)
def test_conv_and_norm_impls_compute_the_same_function_and_gradients(tiny, impl, size, norm):
    # float64, because train-mode BatchNorm over a batch of two amplifies float32 rounding
    # (1e-3 apart in float32); odd sizes exercise the bounds of strided 3x3 / 7x7 patches.
    _, _, variables, _, _ = tiny
    with jax.enable_x64(True):
        kw = dict(dtype=jnp.float64, param_dtype=jnp.float64)
        reference, other = ResNetTiny(**kw), ResNetTiny(conv_impl=impl, norm_impl=norm, **kw)
        v64 = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), variables)
        x = jnp.asarray(_images(3, (2, size, size, 3)), jnp.float64)
        abstract = jax.eval_shape(lambda x: other.init(jax.random.key(0), x, train=False), x)
        assert jax.tree_util.tree_structure(abstract) == jax.tree_util.tree_structure(v64)

        def loss(model, params):
            y, _ = model.apply({**v64, "params": params}, x, train=True, mutable=["batch_stats"])
            return jnp.sum(jnp.sin(y))

        # Jitted: run eagerly, each apply compiles its ops one by one (hundreds of programs).
        for train in (False, True):
            mutable = ["batch_stats"] if train else False
            features = jax.jit(lambda model, v: jax.tree_util.tree_leaves(model.apply(v, x, train=train, mutable=mutable))[0],
                               static_argnums=0)
            np.testing.assert_allclose(features(other, v64), features(reference, v64), rtol=1e-9, atol=1e-9)
        grad_want = dict(jax.tree_util.tree_leaves_with_path(jax.jit(jax.grad(lambda p: loss(reference, p)))(v64["params"])))
        grad_got = dict(jax.tree_util.tree_leaves_with_path(jax.jit(jax.grad(lambda p: loss(other, p)))(v64["params"])))
        assert grad_got.keys() == grad_want.keys()
        for path, want in grad_want.items():
            # Relative to each gradient's scale: BatchNorm over two examples is ill-conditioned.
            atol = 1e-7 * float(jnp.max(jnp.abs(want)))
            np.testing.assert_allclose(grad_got[path], want, rtol=1e-6, atol=atol, err_msg=jax.tree_util.keystr(path))


def test_unknown_conv_impl_is_rejected():
    with pytest.raises(ValueError, match="conv_impl 'winograd'"):
        _init(ResNetTiny(conv_impl="winograd"), _images(0))


def test_unknown_norm_impl_is_rejected():
    with pytest.raises(ValueError, match="norm_impl 'group'"):
        _init(ResNetTiny(norm_impl="group"), _images(0))


def test_auto_conv_impl_is_matmul_for_bfloat16_on_cpu_matmul_wgrad_for_float32_and_matmul1x1_elsewhere():
    assert resolve_conv_impl("auto", jnp.bfloat16, "cpu") == "matmul"
    assert resolve_conv_impl("auto", jnp.float32, "cpu") == "matmul_wgrad"
    assert resolve_conv_impl("auto", jnp.bfloat16, "gpu") == "matmul1x1"
    assert resolve_conv_impl("auto", jnp.float32, "tpu") == "matmul1x1"
    for impl in ("xla", "matmul", "matmul1x1", "matmul_small", "matmul_wgrad"):
        assert resolve_conv_impl(impl, jnp.bfloat16, "cpu") == impl
    with pytest.raises(ValueError, match="conv_impl 'im2col'"):
        resolve_conv_impl("im2col", jnp.float32, "cpu")


@pytest.mark.parametrize("impl", ["matmul_small", "matmul_wgrad"])
@pytest.mark.parametrize("size,lax_convs", [(32, 2), (64, 3)])
def test_matmul_small_computes_only_the_convolutions_onto_small_maps_as_matmuls(impl, size, lax_convs):
    # ResNetTiny's 3x3 / 7x7 convolutions at 32 px map onto 16, 8, 4, 2 and 1 pixels a side; at
    # 64 px onto 32, 16, 8, 4 and 2. Those onto more than SMALL_MAP_PIXELS stay lax convolutions
    # (matmul_wgrad's differ in their gradients only).
    assert SMALL_MAP_PIXELS == 16
    x = jnp.zeros((1, size, size, 3))
    model = ResNetTiny(conv_impl=impl)
    variables = jax.eval_shape(lambda: model.init(jax.random.key(0), x, train=False))
    jaxpr = str(jax.make_jaxpr(lambda v: model.apply(v, x, train=False))(variables))
    assert jaxpr.count("conv_general_dilated[") == lax_convs
    reference = ResNetTiny(conv_impl="matmul1x1")
    assert jax.tree_util.tree_structure(variables) == jax.tree_util.tree_structure(
        jax.eval_shape(lambda: reference.init(jax.random.key(0), x, train=False)))


@pytest.mark.parametrize("dtype,lax_convs", [(jnp.bfloat16, False), (jnp.float32, True)])
def test_auto_conv_impl_builds_the_resolved_network(dtype, lax_convs):
    # "matmul" leaves no lax convolution in the program (the stem's 7x7 included);
    # "matmul_wgrad" keeps them for the 3x3 and 7x7 convolutions onto large maps. The default
    # backend here is the CPU.
    assert jax.default_backend() == "cpu"
    x = jnp.asarray(_images(0))
    model = ResNetTiny(conv_impl="auto", dtype=dtype)
    variables = jax.eval_shape(lambda: model.init(jax.random.key(0), x, train=False))
    jaxpr = str(jax.make_jaxpr(lambda v: model.apply(v, x, train=False))(variables))
    assert ("conv_general_dilated" in jaxpr) == lax_convs
    explicit = ResNetTiny(conv_impl=resolve_conv_impl("auto", dtype), dtype=dtype)
    assert jaxpr == str(jax.make_jaxpr(lambda v: explicit.apply(v, x, train=False))(variables))
