"""Import torchvision ResNet state dicts into `egohmr_jax.nets.resnet.ResNet` variables.

A torchvision bottleneck-ResNet checkpoint (ResNet-50, -101 or -152; `.pth`/`.pt`,
`.safetensors` or `.npz`, keys such as `layer1.0.conv1.weight`) becomes Flax variables
`{'params': ..., 'batch_stats': ...}` laid out for `ResNet(stage_sizes, width)`, the depth and
width read from the file (`resnet_layout`) unless given:

    conv weight (O, I, kH, kW)   -> params/<module>/kernel (kH, kW, I, O)
    bn weight / bias             -> params/<module>/scale / bias
    bn running_mean / var        -> batch_stats/<module>/mean / var
    bn num_batches_tracked       -> dropped (Flax keeps no step count)
    fc.*                         -> dropped (EgoHMR uses the pooled features, not the logits)

The expected layout is taken from the module itself (`jax.eval_shape` of its init), so the
converter cannot drift from the network definition.

Typical use:

    convert_weights("resnet50-11ad3fa6.pth", "resnet50.npz")      # once, `egohmr convert-weights`
    encoder = load_converted("resnet50.npz")
    variables = graft_encoder(variables, encoder, "encoder_full")  # into a full model

torch, an optional heavy dependency, is imported only inside the `.pth` reader, so `.safetensors`
and `.npz` conversion and loading never need it.
"""

from __future__ import annotations

import os
import re
from typing import Any, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax.core import unfreeze
from flax.traverse_util import flatten_dict, unflatten_dict
from safetensors.numpy import load_file as load_safetensors

from egohmr_jax.nets.resnet import ResNet

# Written into converted files so a file can say which network it was made for.
_META_STAGE_SIZES = "__meta__/stage_sizes"
_META_WIDTH = "__meta__/width"

_COLLECTIONS = ("params", "batch_stats")

RESNET50_STAGE_SIZES = (3, 4, 6, 3)
RESNET50_WIDTH = 64


class WeightConversionError(ValueError):
    """A state dict or converted file does not match the ResNet layout; lists every problem."""


# ----------------------------------------------------------------------------- reading


def load_state_dict(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read a torchvision-style state dict as {torch key: numpy array}.

    `.pth`/`.pt`/`.bin` need torch (loaded with weights_only=True, i.e. no arbitrary
    pickles); `.safetensors` and `.npz` do not.
    A checkpoint that wraps the weights in {'state_dict': ...} or {'model': ...}, or whose keys
    carry a DataParallel 'module.' prefix, is unwrapped.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"weights file not found: {path}")
    suffix = os.path.splitext(path)[1].lower()
    if suffix in (".pth", ".pt", ".bin"):
        state = _read_torch(path)
    elif suffix == ".safetensors":
        state = dict(load_safetensors(path))
    elif suffix == ".npz":
        with np.load(path, allow_pickle=False) as data:
            state = {key: np.asarray(data[key]) for key in data.files}
    else:
        raise ValueError(
            f"{path}: unknown weights format {suffix!r}; expected .pth, .pt, .safetensors or .npz"
        )
    return _strip_prefix(state, "module.")


def _read_torch(path: str) -> dict[str, np.ndarray]:
    # torch is an optional, heavy dependency: imported only when a .pth is actually read.
    try:
        import torch
    except ImportError as err:
        raise ImportError(
            f"reading {path} needs PyTorch; without it, convert the state dict to "
            ".safetensors or .npz elsewhere and pass that file instead"
        ) from err
    obj = torch.load(path, map_location="cpu", weights_only=True)
    for wrapper in ("state_dict", "model"):
        if isinstance(obj, Mapping) and wrapper in obj and isinstance(obj[wrapper], Mapping):
            obj = obj[wrapper]
    if not isinstance(obj, Mapping):
        raise WeightConversionError(
            f"{path}: expected a state dict (a mapping of names to tensors), "
            f"got {type(obj).__name__}"
        )
    state = {}
    for key, value in obj.items():
        if not isinstance(value, torch.Tensor):
            raise WeightConversionError(
                f"{path}: entry {key!r} is a {type(value).__name__}, not a tensor"
            )
        value = value.detach().cpu()
        if value.dtype == torch.bfloat16:  # numpy has no bfloat16
            value = value.float()
        state[key] = value.numpy()
    return state


def _strip_prefix(state: dict[str, np.ndarray], prefix: str) -> dict[str, np.ndarray]:
    if state and all(key.startswith(prefix) for key in state):
        return {key[len(prefix) :]: value for key, value in state.items()}
    return state


# ----------------------------------------------------------------------------- layout


def resnet_layout(state_dict: Mapping[str, Any], source: str = "state dict") -> tuple[tuple[int, ...], int]:
    """(stage_sizes, width) of a torchvision bottleneck ResNet, read from its keys and the stem.

    ResNet-50 gives ((3, 4, 6, 3), 64), ResNet-101 ((3, 4, 23, 3), 64), ResNet-152
    ((3, 8, 36, 3), 64). Only the block counts and the stem's width are read here; every
    shape is checked against the network by `convert_state_dict`.
    """
    stem = state_dict.get("conv1.weight")
    if stem is None:
        raise WeightConversionError(f"{source}: no 'conv1.weight', so it is not a torchvision ResNet state dict")
    blocks: dict[int, set[int]] = {}
    for key in state_dict:
        match = re.fullmatch(r"layer(\d+)\.(\d+)\..+", key)
        if match:
            blocks.setdefault(int(match.group(1)), set()).add(int(match.group(2)))
    stages = sorted(blocks)
    if not stages or stages != list(range(1, len(stages) + 1)):
        raise WeightConversionError(
            f"{source}: its stages are layer{stages} (keys 'layerS.B.*'), expected layer1 to layerN")
    for stage in stages:
        if sorted(blocks[stage]) != list(range(len(blocks[stage]))):
            raise WeightConversionError(
                f"{source}: layer{stage} has blocks {sorted(blocks[stage])}, not 0 to n-1")
    return tuple(len(blocks[s]) for s in stages), int(np.shape(stem)[0])


def _layout_or_given(state, stage_sizes, width, source):
    if stage_sizes is not None and width is not None:
        return tuple(stage_sizes), width
    found_stages, found_width = resnet_layout(state, source)
    return (found_stages if stage_sizes is None else tuple(stage_sizes),
            found_width if width is None else width)


def expected_variable_shapes(
    stage_sizes: Sequence[int] = RESNET50_STAGE_SIZES, width: int = RESNET50_WIDTH
) -> dict[str, tuple[int, ...]]:
    """Flat {'params/conv1/kernel': shape, ...} of `ResNet(stage_sizes, width)`, from eval_shape."""
    module = ResNet(stage_sizes=tuple(stage_sizes), width=width)
    # Shapes do not depend on the image size; 32 px keeps tracing cheap and every stage > 0 px.
    abstract = jax.eval_shape(
        lambda: module.init(jax.random.key(0), jnp.zeros((1, 32, 32, 3)), train=False)
    )
    return {
        key: tuple(leaf.shape)
        for key, leaf in flatten_dict({c: abstract[c] for c in _COLLECTIONS}, sep="/").items()
    }


_FLAX_TO_TORCH_LEAF = {
    ("params", "kernel"): "weight",
    ("params", "scale"): "weight",
    ("params", "bias"): "bias",
    ("batch_stats", "mean"): "running_mean",
    ("batch_stats", "var"): "running_var",
}


def _torch_module_name(flax_module: Sequence[str]) -> str:
    """('layer1_0', 'downsample_conv') -> 'layer1.0.downsample.0'."""
    parts = []
    for name in flax_module:
        block = re.fullmatch(r"layer(\d+)_(\d+)", name)
        if block:
            parts += [f"layer{block.group(1)}", block.group(2)]
        elif name == "downsample_conv":
            parts += ["downsample", "0"]
        elif name == "downsample_bn":
            parts += ["downsample", "1"]
        else:
            parts.append(name)
    return ".".join(parts)


def torch_key_for(flax_key: str) -> str:
    """The torchvision state-dict key that feeds a flat Flax key such as 'params/bn1/scale'."""
    collection, *module, leaf = flax_key.split("/")
    return f"{_torch_module_name(module)}.{_FLAX_TO_TORCH_LEAF[(collection, leaf)]}"


def _is_ignorable(torch_key: str) -> bool:
    return torch_key.startswith("fc.") or torch_key.endswith(".num_batches_tracked")


# ----------------------------------------------------------------------------- converting


def convert_state_dict(
    state_dict: Mapping[str, Any],
    *,
    stage_sizes: Sequence[int] | None = None,
    width: int | None = None,
    source: str = "state dict",
) -> dict[str, dict]:
    """torchvision ResNet state dict -> {'params': ..., 'batch_stats': ...} (nested, float32 numpy).

    stage_sizes / width: the network expected; each one left None is read from the state dict
    (`resnet_layout`). Every expected key must be present with the right shape, and every other key must be
    ignorable (fc.*, num_batches_tracked); otherwise WeightConversionError lists all missing,
    mis-shaped, non-finite and unexpected keys at once, naming `source`.
    """
    state = {key: np.asarray(value) for key, value in state_dict.items()}
    stage_sizes, width = _layout_or_given(state, stage_sizes, width, source)
    expected = expected_variable_shapes(stage_sizes, width)

    flat: dict[str, np.ndarray] = {}
    missing, misshaped, nonfinite = [], [], []
    used = set()
    for flax_key, flax_shape in expected.items():
        torch_key = torch_key_for(flax_key)
        want = _torch_shape(flax_key, flax_shape)
        if torch_key not in state:
            missing.append(f"{torch_key} (for {flax_key}, shape {want})")
            continue
        used.add(torch_key)
        value = state[torch_key]
        if tuple(value.shape) != want:
            misshaped.append(f"{torch_key}: got {tuple(value.shape)}, expected {want}")
            continue
        if not np.issubdtype(value.dtype, np.floating):
            misshaped.append(f"{torch_key}: dtype {value.dtype} is not floating point")
            continue
        if not np.all(np.isfinite(value)):
            nonfinite.append(torch_key)
            continue
        if flax_key.endswith("/kernel"):
            value = value.transpose(2, 3, 1, 0)
        flat[flax_key] = np.ascontiguousarray(value, dtype=np.float32)

    unexpected = sorted(k for k in state if k not in used and not _is_ignorable(k))
    problems = []
    if missing:
        problems.append(f"missing keys ({len(missing)}): " + "; ".join(missing))
    if misshaped:
        problems.append(f"mis-shaped keys ({len(misshaped)}): " + "; ".join(misshaped))
    if nonfinite:
        problems.append(f"keys with NaN/inf ({len(nonfinite)}): " + ", ".join(nonfinite))
    if unexpected:
        problems.append(f"unexpected keys ({len(unexpected)}): " + ", ".join(unexpected))
    if problems:
        raise WeightConversionError(
            f"{source} does not match ResNet(stage_sizes={tuple(stage_sizes)}, width={width}):\n  "
            + "\n  ".join(problems)
        )
    return unflatten_dict(flat, sep="/")


def _torch_shape(flax_key: str, flax_shape: tuple[int, ...]) -> tuple[int, ...]:
    if flax_key.endswith("/kernel"):
        kh, kw, cin, cout = flax_shape
        return (cout, cin, kh, kw)
    return flax_shape


def convert_weights(
    in_path: str | os.PathLike,
    out_path: str | os.PathLike,
    *,
    stage_sizes: Sequence[int] | None = None,
    width: int | None = None,
) -> dict[str, dict]:
    """Convert a torchvision ResNet checkpoint file into an `.npz` of Flax variables.

    Keys in the output are flat 'params/layer1_0/conv1/kernel' paths plus the network's
    stage_sizes and width under '__meta__/' (each one left None: read from the file, see
    `resnet_layout`). Returns the converted variables. Raises
    WeightConversionError (mismatched keys), FileNotFoundError or ImportError (a reader's
    package is absent).
    """
    state = load_state_dict(in_path)
    stage_sizes, width = _layout_or_given(state, stage_sizes, width, os.fspath(in_path))
    variables = convert_state_dict(state, stage_sizes=stage_sizes, width=width, source=os.fspath(in_path))
    save_converted(variables, out_path, stage_sizes=stage_sizes, width=width)
    return variables


def save_converted(
    variables: Mapping[str, Any],
    out_path: str | os.PathLike,
    *,
    stage_sizes: Sequence[int],
    width: int,
) -> None:
    """Write encoder variables {'params', 'batch_stats'} in the format `load_converted` reads."""
    out_path = os.fspath(out_path)
    if not out_path.endswith(".npz"):
        raise ValueError(f"converted weights are written as .npz; got output path {out_path}")
    arrays = flatten_dict(unfreeze(variables), sep="/")
    arrays[_META_STAGE_SIZES] = np.asarray(tuple(stage_sizes), dtype=np.int64)
    arrays[_META_WIDTH] = np.asarray(width, dtype=np.int64)
    out_dir = os.path.dirname(out_path)
    if out_dir:
        os.makedirs(out_dir, exist_ok=True)
    # Write then rename, so an interrupted conversion never leaves a truncated file behind.
    tmp_path = out_path[: -len(".npz")] + ".partial.npz"
    np.savez(tmp_path, **{k: np.asarray(v) for k, v in arrays.items()})
    os.replace(tmp_path, out_path)


def converted_layout(path: str | os.PathLike) -> tuple[tuple[int, ...], int]:
    """(stage_sizes, width) of the network a `convert_weights` file was made for."""
    path = os.fspath(path)
    with np.load(path, allow_pickle=False) as data:
        if _META_STAGE_SIZES not in data.files or _META_WIDTH not in data.files:
            raise WeightConversionError(
                f"{path} is not a converted-weights file (no {_META_STAGE_SIZES} / {_META_WIDTH}); "
                "make one with `egohmr convert-weights IN OUT`")
        return tuple(int(s) for s in data[_META_STAGE_SIZES]), int(data[_META_WIDTH])


def load_converted(
    path: str | os.PathLike,
    *,
    stage_sizes: Sequence[int] | None = None,
    width: int | None = None,
) -> dict[str, dict]:
    """Read an `.npz` written by `convert_weights` -> {'params': ..., 'batch_stats': ...}.

    With stage_sizes/width given, the file must have been made for that network.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"converted weights not found: {path}")
    file_stages, file_width = converted_layout(path)
    with np.load(path, allow_pickle=False) as data:
        arrays = {key: np.asarray(data[key]) for key in data.files if key not in (_META_STAGE_SIZES, _META_WIDTH)}
    if stage_sizes is not None and tuple(stage_sizes) != file_stages:
        raise WeightConversionError(
            f"{path} holds a ResNet with stage_sizes {file_stages}, expected {tuple(stage_sizes)}"
        )
    if width is not None and width != file_width:
        raise WeightConversionError(
            f"{path} holds a ResNet of width {file_width}, expected {width}"
        )
    bad = sorted(k for k in arrays if k.split("/", 1)[0] not in _COLLECTIONS)
    if bad:
        raise WeightConversionError(f"{path}: unexpected entries {', '.join(bad)}")
    return unflatten_dict(arrays, sep="/")


# ----------------------------------------------------------------------------- grafting


def graft_encoder(
    variables: Mapping[str, Any],
    encoder_variables: Mapping[str, Any],
    path: str | Sequence[str],
) -> dict[str, Any]:
    """A copy of a model's `variables` with the ResNet at `path` replaced by `encoder_variables`.

    `path` is the encoder's submodule path inside each collection, e.g. "encoder_full" or
    "backbone/resnet" (or a tuple of names). The replaced subtree must have exactly the
    encoder's keys and shapes in both 'params' and 'batch_stats'; arrays take the dtype of the
    leaves they replace. Other collections and all other submodules are left as they are.
    The inputs are not modified; works with dicts and FrozenDicts.
    """

    names = tuple(path.split("/")) if isinstance(path, str) else tuple(path)
    if not names or any(not n for n in names):
        raise ValueError(f"invalid submodule path {path!r}")
    out = {collection: unfreeze(tree) for collection, tree in variables.items()}
    where = "/".join(names)
    for collection in _COLLECTIONS:
        if collection not in encoder_variables:
            raise WeightConversionError(f"encoder variables have no {collection!r} collection")
        if collection not in out:
            raise WeightConversionError(f"model variables have no {collection!r} collection")
        parent = out[collection]
        for depth, name in enumerate(names):
            if not isinstance(parent, dict) or name not in parent:
                have = sorted(parent) if isinstance(parent, dict) else []
                raise WeightConversionError(
                    f"model {collection} has no submodule {'/'.join(names[: depth + 1])!r}; "
                    f"available here: {', '.join(have) or '(none)'}"
                )
            if depth < len(names) - 1:
                parent = parent[name]
        target = flatten_dict(parent[names[-1]], sep="/")
        source = flatten_dict(unfreeze(encoder_variables[collection]), sep="/")
        missing = sorted(set(target) - set(source))
        extra = sorted(set(source) - set(target))
        misshaped = [
            f"{k}: encoder {tuple(np.shape(source[k]))}, model {tuple(np.shape(target[k]))}"
            for k in sorted(set(source) & set(target))
            if tuple(np.shape(source[k])) != tuple(np.shape(target[k]))
        ]
        if missing or extra or misshaped:
            lines = []
            if missing:
                lines.append("not in the encoder weights: " + ", ".join(missing))
            if extra:
                lines.append("not in the model: " + ", ".join(extra))
            if misshaped:
                lines.append("shape mismatch: " + "; ".join(misshaped))
            raise WeightConversionError(
                f"cannot graft into {collection}/{where}:\n  " + "\n  ".join(lines)
            )
        parent[names[-1]] = unflatten_dict(
            {k: jnp.asarray(source[k], dtype=target[k].dtype) for k in target}, sep="/"
        )
    return out


def find_resnet_paths(params: Mapping[str, Any]) -> list[str]:
    """Submodule paths (e.g. ['encoder_full', 'encoder_local']) of every ResNet in a params tree.

    A ResNet is recognised by its stem ('conv1' and 'bn1') next to a 'layer1_0' block, so the
    result can be passed straight to `graft_encoder`. A bare ResNet's own params (the stem at
    the top level) give no path: there is nothing to graft into.
    """
    found = []

    def visit(tree: Mapping[str, Any], prefix: tuple[str, ...]) -> None:
        if {"conv1", "bn1", "layer1_0"} <= set(tree):
            found.append("/".join(prefix))
            return
        for name, child in tree.items():
            if isinstance(child, Mapping):
                visit(child, prefix + (name,))

    visit(unfreeze(params), ())
    return [p for p in found if p]
