"""Tests for egohmr_jax/weights.py: torchvision state dict -> Flax ResNet variables.

The torch parity tests build a torchvision-layout ResNet in plain torch (torchvision itself
is not importable beside this torch), randomise it, save its state dict, convert it and
compare eval-mode pooled features.
"""

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from egohmr_jax import weights
from egohmr_jax.nets.resnet import ResNet

TINY = dict(stage_sizes=(1, 1, 1, 1), width=8)
RESNET50 = dict(stage_sizes=(3, 4, 6, 3), width=64)


def _images(seed, shape=(2, 64, 64, 3)):
    return np.random.default_rng(seed).normal(size=shape).astype(np.float32)


def _flax_features(variables, images, stage_sizes, width):
    model = ResNet(stage_sizes=stage_sizes, width=width)
    return np.asarray(jax.jit(lambda v, x: model.apply(v, x, train=False))(variables, images))


def _rel_err(a, b):
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


# The classifier width of the torch peer below (fc must match for a strict load).
NUM_CLASSES = 10


@pytest.fixture(scope="module")
def tiny_state(torchvision_resnet):
    return torchvision_resnet(**TINY, num_classes=NUM_CLASSES)


# ----------------------------------------------------------------------------- torch-free


def test_npz_and_safetensors_give_the_documented_layout(tmp_path, tiny_state):
    safetensors_numpy = pytest.importorskip("safetensors.numpy")
    npz_in = tmp_path / "resnet.npz"
    st_in = tmp_path / "resnet.safetensors"
    np.savez(npz_in, **tiny_state)
    safetensors_numpy.save_file(
        {k: np.ascontiguousarray(v) for k, v in tiny_state.items()}, str(st_in)
    )

    from_npz = weights.convert_weights(npz_in, tmp_path / "a.npz", **TINY)
    from_st = weights.convert_weights(st_in, tmp_path / "b.npz", **TINY)
    loaded = weights.load_converted(tmp_path / "a.npz", **TINY)

    leaves_npz = jax.tree_util.tree_leaves_with_path(from_npz)
    for (path, a), b, c in zip(
        leaves_npz, jax.tree_util.tree_leaves(from_st), jax.tree_util.tree_leaves(loaded)
    ):
        np.testing.assert_array_equal(a, b, err_msg=jax.tree_util.keystr(path))
        np.testing.assert_array_equal(a, c, err_msg=jax.tree_util.keystr(path))
        assert a.dtype == np.float32

    # Same tree as the module's own variables.
    model = ResNet(**TINY)
    abstract = jax.eval_shape(
        lambda: model.init(jax.random.key(0), jnp.zeros((1, 32, 32, 3)), train=False)
    )
    assert jax.tree_util.tree_structure(loaded) == jax.tree_util.tree_structure(
        {k: abstract[k] for k in ("params", "batch_stats")}
    )
    for got, want in zip(jax.tree_util.tree_leaves(loaded), jax.tree_util.tree_leaves(abstract)):
        assert got.shape == want.shape

    # Spot checks of the torchvision -> Flax rules.
    np.testing.assert_array_equal(
        loaded["params"]["layer2_0"]["conv2"]["kernel"],
        tiny_state["layer2.0.conv2.weight"].transpose(2, 3, 1, 0),
    )
    np.testing.assert_array_equal(
        loaded["params"]["layer3_0"]["downsample_bn"]["scale"],
        tiny_state["layer3.0.downsample.1.weight"],
    )
    np.testing.assert_array_equal(
        loaded["batch_stats"]["layer1_0"]["downsample_bn"]["var"],
        tiny_state["layer1.0.downsample.1.running_var"],
    )
    np.testing.assert_array_equal(
        loaded["batch_stats"]["bn1"]["mean"], tiny_state["bn1.running_mean"]
    )


def test_every_bad_key_is_reported_at_once(tiny_state):
    state = dict(tiny_state)
    del state["layer2.0.bn1.running_var"]
    state["layer3.0.conv2.weight"] = state["layer3.0.conv2.weight"][:, :, :1, :1]
    state["layer5.0.conv1.weight"] = np.zeros((1, 1, 1, 1), np.float32)
    state["layer1.0.bn2.bias"] = np.full_like(state["layer1.0.bn2.bias"], np.nan)
    with pytest.raises(weights.WeightConversionError) as info:
        weights.convert_state_dict(state, source="my.pth", **TINY)
    message = str(info.value)
    assert "my.pth" in message
    assert "missing keys (1): layer2.0.bn1.running_var" in message
    assert "layer3.0.conv2.weight: got (32, 32, 1, 1), expected (32, 32, 3, 3)" in message
    assert "unexpected keys (1): layer5.0.conv1.weight" in message
    assert "NaN/inf (1): layer1.0.bn2.bias" in message
    # fc.* and num_batches_tracked are dropped silently.
    assert "fc." not in message and "num_batches_tracked" not in message


def test_wrong_architecture_is_named(tiny_state):
    with pytest.raises(weights.WeightConversionError, match=r"stage_sizes=\(3, 4, 6, 3\)"):
        weights.convert_state_dict(tiny_state, **RESNET50)


def test_dataparallel_prefix_is_stripped(tiny_state, tmp_path):
    path = tmp_path / "prefixed.npz"
    np.savez(path, **{f"module.{k}": v for k, v in tiny_state.items()})
    assert set(weights.load_state_dict(path)) == set(tiny_state)


def test_file_errors(tmp_path, tiny_state):
    with pytest.raises(FileNotFoundError, match="nope.pth"):
        weights.convert_weights(tmp_path / "nope.pth", tmp_path / "out.npz")
    (tmp_path / "w.h5").write_bytes(b"")
    with pytest.raises(ValueError, match="unknown weights format '.h5'"):
        weights.load_state_dict(tmp_path / "w.h5")
    np.savez(tmp_path / "in.npz", **tiny_state)
    with pytest.raises(ValueError, match=r"\.npz"):
        weights.convert_weights(tmp_path / "in.npz", tmp_path / "out.msgpack", **TINY)

    weights.convert_weights(tmp_path / "in.npz", tmp_path / "sub" / "tiny.npz", **TINY)
    with pytest.raises(weights.WeightConversionError, match=r"stage_sizes \(1, 1, 1, 1\)"):
        weights.load_converted(tmp_path / "sub" / "tiny.npz", stage_sizes=(3, 4, 6, 3))
    with pytest.raises(weights.WeightConversionError, match="width 8, expected 64"):
        weights.load_converted(tmp_path / "sub" / "tiny.npz", width=64)
    # A raw state dict is not a converted file.
    with pytest.raises(weights.WeightConversionError, match="not a converted-weights file"):
        weights.load_converted(tmp_path / "in.npz")
    assert not list((tmp_path / "sub").glob("*.partial.npz"))


def test_depth_and_width_are_read_from_the_state_dict(tmp_path):
    """ResNet-101 / -152 files convert without naming their depth; a gap in the blocks is named."""
    from conftest import torchvision_resnet_state_dict

    deeper = torchvision_resnet_state_dict(stage_sizes=(2, 1, 3, 1), width=8, num_classes=10)
    assert weights.resnet_layout(deeper) == ((2, 1, 3, 1), 8)
    np.savez(tmp_path / "deeper.npz", **deeper)
    variables = weights.convert_weights(tmp_path / "deeper.npz", tmp_path / "flax.npz")
    assert weights.converted_layout(tmp_path / "flax.npz") == ((2, 1, 3, 1), 8)
    assert sorted(k for k in variables["params"] if k.startswith("layer3_")) == ["layer3_0", "layer3_1", "layer3_2"]
    # Given sizes still win, and a file that does not match them is refused with its keys named.
    with pytest.raises(weights.WeightConversionError, match=r"missing keys .*layer3\.3\.conv1\.weight"):
        weights.convert_weights(tmp_path / "deeper.npz", tmp_path / "x.npz", stage_sizes=(2, 1, 4, 1))

    gap = {k: v for k, v in deeper.items() if not k.startswith("layer3.1.")}
    with pytest.raises(weights.WeightConversionError, match=r"layer3 has blocks \[0, 2\]"):
        weights.resnet_layout(gap, "gap.pth")
    with pytest.raises(weights.WeightConversionError, match="gap.pth: no 'conv1.weight'"):
        weights.resnet_layout({k: v for k, v in gap.items() if k != "conv1.weight"}, "gap.pth")


class _TwoEncoders(nn.Module):
    """Stand-in for a full model that holds two encoders next to other layers."""

    @nn.compact
    def __call__(self, image, zoom, train):
        full = ResNet(**TINY, name="encoder_full")(image, train)
        local = ResNet(**TINY, name="encoder_local")(zoom, train)
        self.variable("constants", "mean_betas", jnp.zeros, (10,))
        return nn.Dense(3, name="head")(jnp.concatenate([full, local], -1))


def test_graft_encoder_replaces_only_the_named_submodule(tiny_state, torchvision_resnet):
    model = _TwoEncoders()
    abstract = jax.eval_shape(
        lambda: model.init(
            jax.random.key(0), jnp.zeros((1, 32, 32, 3)), jnp.zeros((1, 32, 32, 3)), False
        )
    )
    variables = jax.tree_util.tree_map(lambda s: np.zeros(s.shape, s.dtype), abstract)
    assert weights.find_resnet_paths(variables["params"]) == ["encoder_full", "encoder_local"]

    encoder = weights.convert_state_dict(tiny_state, **TINY)
    grafted = weights.graft_encoder(variables, encoder, "encoder_local")

    for collection in ("params", "batch_stats"):
        for got, want in zip(
            jax.tree_util.tree_leaves(grafted[collection]["encoder_local"]),
            jax.tree_util.tree_leaves(encoder[collection]),
        ):
            np.testing.assert_array_equal(got, want)
        assert not any(
            np.any(leaf) for leaf in jax.tree_util.tree_leaves(grafted[collection]["encoder_full"])
        )
    assert not np.any(grafted["params"]["head"]["kernel"])
    assert "constants" in grafted
    # The input is left untouched.
    assert not np.any(variables["params"]["encoder_local"]["conv1"]["kernel"])

    with pytest.raises(weights.WeightConversionError, match="available here: .*encoder_full"):
        weights.graft_encoder(variables, encoder, "backbone")
    wrong_width = weights.convert_state_dict(
        torchvision_resnet((1, 1, 1, 1), 4, num_classes=NUM_CLASSES), stage_sizes=(1, 1, 1, 1), width=4
    )
    mismatch = r"conv1/kernel: encoder \(7, 7, 3, 4\), model \(7, 7, 3, 8\)"
    with pytest.raises(weights.WeightConversionError, match=mismatch):
        weights.graft_encoder(variables, wrong_width, ("encoder_full",))


# ----------------------------------------------------------------------------- torch parity


def _torch_resnet(stage_sizes, width):
    """A torchvision-compatible bottleneck ResNet (same parameter names), without torchvision."""
    import torch
    from torch import nn as tnn

    class Bottleneck(tnn.Module):
        def __init__(self, in_ch, inner, stride):
            super().__init__()
            self.conv1 = tnn.Conv2d(in_ch, inner, 1, bias=False)
            self.bn1 = tnn.BatchNorm2d(inner)
            self.conv2 = tnn.Conv2d(inner, inner, 3, stride, 1, bias=False)
            self.bn2 = tnn.BatchNorm2d(inner)
            self.conv3 = tnn.Conv2d(inner, 4 * inner, 1, bias=False)
            self.bn3 = tnn.BatchNorm2d(4 * inner)
            self.relu = tnn.ReLU()
            self.downsample = None
            if stride != 1 or in_ch != 4 * inner:
                self.downsample = tnn.Sequential(
                    tnn.Conv2d(in_ch, 4 * inner, 1, stride, bias=False), tnn.BatchNorm2d(4 * inner)
                )

        def forward(self, x):
            y = self.relu(self.bn1(self.conv1(x)))
            y = self.relu(self.bn2(self.conv2(y)))
            y = self.bn3(self.conv3(y))
            shortcut = x if self.downsample is None else self.downsample(x)
            return self.relu(y + shortcut)

    class TorchResNet(tnn.Module):
        def __init__(self):
            super().__init__()
            self.conv1 = tnn.Conv2d(3, width, 7, 2, 3, bias=False)
            self.bn1 = tnn.BatchNorm2d(width)
            self.relu = tnn.ReLU()
            self.maxpool = tnn.MaxPool2d(3, 2, 1)
            in_ch = width
            for stage, blocks in enumerate(stage_sizes):
                layers = []
                for block in range(blocks):
                    stride = 2 if stage > 0 and block == 0 else 1
                    layers.append(Bottleneck(in_ch, width * 2**stage, stride))
                    in_ch = 4 * width * 2**stage
                setattr(self, f"layer{stage + 1}", tnn.Sequential(*layers))
            self.avgpool = tnn.AdaptiveAvgPool2d(1)
            self.fc = tnn.Linear(in_ch, 10)
            self.num_stages = len(stage_sizes)

        def features(self, x):
            x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
            for stage in range(self.num_stages):
                x = getattr(self, f"layer{stage + 1}")(x)
            return torch.flatten(self.avgpool(x), 1)

    return TorchResNet()


def _torch_parity(tmp_path, state_dict, stage_sizes, width, image_size):
    torch = pytest.importorskip("torch")
    state = state_dict(stage_sizes, width, seed=1, num_classes=NUM_CLASSES)
    net = _torch_resnet(stage_sizes, width)
    net.load_state_dict({k: torch.from_numpy(v) for k, v in state.items()}, strict=True)
    net.eval()
    pth = tmp_path / "resnet.pth"
    torch.save(net.state_dict(), pth)

    images = _images(2, (2, image_size, image_size, 3))
    with torch.no_grad():
        want = net.features(torch.from_numpy(images).permute(0, 3, 1, 2)).numpy()
    variables = weights.convert_weights(
        pth, tmp_path / "flax.npz", stage_sizes=stage_sizes, width=width
    )
    got = _flax_features(variables, images, stage_sizes, width)
    assert got.shape == want.shape == (2, 32 * width)
    assert np.std(want) > 1e-3  # features are informative, not all zero
    rel_err = _rel_err(got, want)
    print(f"ResNet{stage_sizes} width {width}: relative feature error {rel_err:.2e}")
    assert rel_err < 1e-4


def test_torch_parity_tiny(tmp_path, torchvision_resnet):
    _torch_parity(tmp_path, torchvision_resnet, **TINY, image_size=64)


@pytest.mark.slow
def test_torch_parity_resnet50(tmp_path, torchvision_resnet):
    _torch_parity(tmp_path, torchvision_resnet, **RESNET50, image_size=64)


def test_pth_checkpoint_wrapped_in_state_dict(tmp_path, tiny_state):
    torch = pytest.importorskip("torch")
    path = tmp_path / "ckpt.pth"
    tensors = {k: torch.from_numpy(v) for k, v in tiny_state.items()}
    torch.save({"state_dict": tensors, "epoch": 3}, path)
    loaded = weights.load_state_dict(path)
    assert set(loaded) == set(tiny_state)
    np.testing.assert_array_equal(loaded["conv1.weight"], tiny_state["conv1.weight"])
