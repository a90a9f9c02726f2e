"""Typed configuration: one frozen dataclass schema, loaded from YAML, strictly validated.

A configuration is a `Config` whose sections are the dataclasses each module defines
(`ModelConfig`, `LossConfig`, `DataConfig`, `TrainConfig`, `EvalConfig`, `SynthConfig`) plus
`BodyConfig` (which body model turns poses into meshes). YAML files in ``configs/`` fill it:

```python
cfg = load_config("synthetic_tiny", overrides=("train.steps=200", "model.reweight=fixed"))
save_config(cfg, "run/config.yaml")
assert load_config("run/config.yaml") == cfg
```

* A bare name (no ``/`` and no ``.yaml``) resolves to ``configs/NAME.yaml`` of the checkout.
* A file may say ``base: other`` (a name or a path relative to the file) to inherit; its keys
  are deep-merged over the base's.
* ``--set a.b=value`` overrides are parsed as YAML (``1e-4`` is a float, ``[3, 4]`` a list,
  ``null`` is None) and applied after the files.
* Validation is strict. An unknown key is an error naming the full dotted key and the closest
  valid name; a wrong type names the key, the expected and the given type; impossible
  combinations across sections (`validate`) are errors too. All raise `ConfigError`, a
  `ValueError` whose message is one line.

The generic machinery (`from_dict`, `to_dict`, `apply_overrides`) works on any dataclass and
is reused by tests with toy schemas.
"""

from __future__ import annotations

import dataclasses
import difflib
import enum
import os
import re
import types
import typing
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import yaml

__all__ = [
    "BodyConfig",
    "CONFIG_DIR",
    "Config",
    "ConfigError",
    "apply_overrides",
    "available_configs",
    "from_dict",
    "load_body_model",
    "load_config",
    "load_yaml",
    "override",
    "parse_override",
    "read_config_file",
    "resolve_config_path",
    "save_config",
    "to_dict",
    "validate",
]

#: configs/ of the checkout (the package is installed editable; see README).
CONFIG_DIR = Path(os.environ.get("EGOHMR_CONFIG_DIR", Path(__file__).resolve().parent.parent / "configs"))


class ConfigError(ValueError):
    """A configuration problem. The message is one line naming the file and/or dotted key."""


# --------------------------------------------------------------------------------------
# YAML: PyYAML follows YAML 1.1, where "1e-4" is a string; configs are full of such
# learning rates, so floats are resolved the YAML 1.2 way.

_FLOAT_PATTERN = re.compile(
    r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
    |[-+]?\.[0-9_]+(?:[eE][-+]?[0-9]+)?
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$""",
    re.X,
)


class _Loader(yaml.SafeLoader):
    """SafeLoader with YAML 1.2 floats (``1e-4``) and duplicate keys rejected."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {key!r}", key_node.start_mark
                )
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


_Loader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT_PATTERN, list("-+0123456789."))


class _Dumper(yaml.SafeDumper):
    """SafeDumper that writes tuples and Paths as plain YAML."""


_Dumper.add_representer(tuple, lambda dumper, value: dumper.represent_list(list(value)))
_Dumper.add_multi_representer(Path, lambda dumper, value: dumper.represent_str(str(value)))
_Dumper.add_multi_representer(
    enum.Enum, lambda dumper, value: dumper.represent_data(value.value)
)


def _yaml_scalar(text: str, where: str) -> Any:
    try:
        return yaml.load(text, Loader=_Loader)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{where}: value {text!r} is not valid YAML ({_one_line(exc)})") from None


def load_yaml(path: str | os.PathLike) -> dict[str, Any]:
    """Read one YAML file as a mapping (an empty file is ``{}``); errors name the file."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read config file ({exc.strerror or exc})") from None
    try:
        data = yaml.load(text, Loader=_Loader)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: invalid YAML: {_one_line(exc)}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: the top level must be a mapping of sections, got {_describe(data)}")
    return data


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


# --------------------------------------------------------------------------------------
# Generic dataclass <-> dict machinery.


def _describe(value: Any) -> str:
    if value is None:
        return "null"
    text = repr(value)
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{type(value).__name__} {text}"


def _type_name(tp: Any) -> str:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is type(None):
        return "null"
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in args)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in args)
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_type_name(args[0])}"
        return f"a list of {len(args)} items ({', '.join(_type_name(a) for a in args)})"
    if origin in (list, Sequence, typing.Sequence):
        return f"a list of {_type_name(args[0])}" if args else "a list"
    if origin in (dict, Mapping, typing.Mapping):
        return "a mapping"
    if dataclasses.is_dataclass(tp):
        return f"a mapping ({tp.__name__})"
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return "one of " + ", ".join(repr(m.value) for m in tp)
    return getattr(tp, "__name__", str(tp))


def _closest(word: str, candidates: Iterable[str]) -> str | None:
    matches = difflib.get_close_matches(str(word), list(candidates), n=1, cutoff=0.6)
    return matches[0] if matches else None


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


def _leaf_paths(cls: type, prefix: str = "") -> dict[str, str]:
    """Every dotted key of a dataclass schema, keyed by its last component (first wins)."""
    out: dict[str, str] = {}
    hints = _hints(cls)
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        dotted = _join(prefix, f.name)
        out.setdefault(f.name, dotted)
        sub = _dataclass_in(hints[f.name])
        if sub is not None:
            for leaf, path in _leaf_paths(sub, dotted).items():
                out.setdefault(leaf, path)
    return out


def _unknown_key_message(prefix: str, key: Any, cls: type, root: type | None) -> str:
    names = [f.name for f in dataclasses.fields(cls) if f.init]
    dotted = _join(prefix, str(key))
    guess = _closest(str(key), names)
    if guess is not None:
        return f"unknown key '{dotted}' (did you mean '{_join(prefix, guess)}'?)"
    if root is not None:
        elsewhere = _leaf_paths(root).get(str(key))
        if elsewhere is not None and elsewhere != dotted:
            return f"unknown key '{dotted}' (did you mean '{elsewhere}'?)"
    where = f"'{prefix}'" if prefix else "the top level"
    return f"unknown key '{dotted}'; valid keys of {where}: {', '.join(names)}"


_HINT_CACHE: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    if cls not in _HINT_CACHE:
        try:
            _HINT_CACHE[cls] = typing.get_type_hints(cls)
        except Exception as exc:  # an unresolvable annotation is a bug in the schema itself
            raise TypeError(f"cannot resolve the type annotations of {cls.__qualname__}: {exc}") from exc
    return _HINT_CACHE[cls]


def _dataclass_in(tp: Any) -> type | None:
    """The dataclass a field holds (directly or as Optional[...]), else None."""
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return tp
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        inner = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(inner) == 1 and dataclasses.is_dataclass(inner[0]):
            return inner[0]
    return None


def _coerce(value: Any, tp: Any, key: str, root: type | None) -> Any:
    """Check ``value`` against the annotation ``tp`` and convert YAML types (list -> tuple)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)

    def wrong() -> ConfigError:
        return ConfigError(f"{key}: expected {_type_name(tp)}, got {_describe(value)}")

    if tp is Any or tp is object:
        return value
    if tp is type(None):
        if value is None:
            return None
        raise wrong()
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            raise wrong()
        return _build(tp, value, key, root)
    if origin in (typing.Union, types.UnionType):
        if value is None:
            if type(None) in args:
                return None
            raise wrong()
        candidates = [a for a in args if a is not type(None)]
        last_error = None
        for candidate in candidates:
            try:
                return _coerce(value, candidate, key, root)
            except ConfigError as exc:
                last_error = exc
        if len(candidates) == 1 and last_error is not None:
            raise last_error
        raise wrong()
    if origin is Literal:
        for choice in args:
            if value == choice and type(value) is type(choice):
                return choice
        message = f"{key}: expected one of {', '.join(repr(a) for a in args)}, got {_describe(value)}"
        guess = _closest(str(value), [str(a) for a in args]) if isinstance(value, str) else None
        if guess is not None:
            message += f" (did you mean '{guess}'?)"
        raise ConfigError(message)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        for member in tp:
            if value == member.value or value == member.name or value is member:
                return member
        raise wrong()
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise wrong()
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise wrong()
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        raise wrong()
    if tp is str:
        if isinstance(value, str):
            return value
        raise wrong()
    if tp in (Path, os.PathLike):
        if isinstance(value, (str, os.PathLike)):
            return Path(value)
        raise wrong()
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise wrong()
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{key}[{i}]", root) for i, v in enumerate(value))
        if not args:
            return tuple(value)
        if len(value) != len(args):
            raise ConfigError(f"{key}: expected a list of {len(args)} items, got {len(value)} ({_describe(value)})")
        return tuple(_coerce(v, a, f"{key}[{i}]", root) for i, (v, a) in enumerate(zip(value, args)))
    if origin in (list, Sequence, typing.Sequence) or tp in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise wrong()
        item = args[0] if args else Any
        items = [_coerce(v, item, f"{key}[{i}]", root) for i, v in enumerate(value)]
        return tuple(items) if origin is not list and tp is not list else items
    if origin in (dict, Mapping, typing.Mapping) or tp in (dict,):
        if not isinstance(value, Mapping):
            raise wrong()
        key_tp, val_tp = args if args else (Any, Any)
        return {
            _coerce(k, key_tp, f"{key} (key {k!r})", root): _coerce(v, val_tp, f"{key}.{k}", root)
            for k, v in value.items()
        }
    if isinstance(tp, type):
        if isinstance(value, tp):
            return value
        raise wrong()
    raise TypeError(f"{key}: unsupported annotation {tp!r} in the config schema")


def _build(cls: type, mapping: Mapping[str, Any], prefix: str, root: type | None) -> Any:
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    hints = _hints(cls)
    for key in mapping:
        if key not in fields:
            raise ConfigError(_unknown_key_message(prefix, key, cls, root))
    kwargs = {}
    for name, f in fields.items():
        dotted = _join(prefix, name)
        if name in mapping:
            kwargs[name] = _coerce(mapping[name], hints[name], dotted, root)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"{dotted}: required key is missing")
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (ValueError, TypeError) as exc:
        # A section's own __post_init__ checks; name the section unless the message does.
        message = _one_line(exc)
        where = prefix or cls.__name__
        if prefix and message.startswith(f"{prefix}."):
            raise ConfigError(message) from exc
        raise ConfigError(f"{where}: {message}") from exc


def from_dict(cls: type, data: Mapping[str, Any], *, prefix: str = "") -> Any:
    """Build dataclass ``cls`` from a (YAML) mapping, strictly; missing keys take defaults.

    Raises `ConfigError` for unknown keys (with the closest valid name), wrong types (naming
    the dotted key, the expected and the given type) and a section's own validation errors.
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"from_dict needs a dataclass type, got {cls!r}")
    if not isinstance(data, Mapping):
        raise ConfigError(f"{prefix or 'config'}: expected a mapping, got {_describe(data)}")
    return _build(cls, data, prefix, cls)


def to_dict(obj: Any) -> Any:
    """A dataclass tree as plain YAML-safe Python (dicts, lists, str, numbers, None)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.init}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, Mapping):
        return {k: to_dict(v) for k, v in obj.items()}
    if isinstance(obj, enum.Enum):
        return obj.value
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "item") and hasattr(obj, "dtype"):  # numpy scalars from user code
        return obj.item()
    return obj


def _deep_merge(base: Mapping[str, Any], top: Mapping[str, Any]) -> dict[str, Any]:
    merged = dict(base)
    for key, value in top.items():
        if isinstance(value, Mapping) and isinstance(merged.get(key), Mapping):
            merged[key] = _deep_merge(merged[key], value)
        else:
            merged[key] = value
    return merged


def parse_override(text: str) -> tuple[str, Any]:
    """``"a.b=value"`` -> ``("a.b", value)`` with the value parsed as YAML."""
    if not isinstance(text, str) or "=" not in text:
        raise ConfigError(f"--set {text!r}: expected KEY=VALUE, e.g. train.steps=200")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise ConfigError(f"--set {text!r}: the key must be a dotted name such as model.reweight")
    return key, _yaml_scalar(raw, f"--set {key}")


def apply_overrides(
    data: Mapping[str, Any], overrides: Iterable[str], schema: type | None = None
) -> dict[str, Any]:
    """Apply ``a.b=value`` overrides to a raw config mapping (returns a new mapping).

    With ``schema`` (the dataclass the mapping describes) every key is checked first, so a
    misspelt override fails naming the override and the closest valid key.
    """
    if isinstance(overrides, str):
        raise TypeError("overrides must be a sequence of 'a.b=value' strings, not one string")
    result = _deep_merge({}, data)
    for text in overrides:
        key, value = parse_override(text)
        parts = key.split(".")
        if schema is not None:
            cls = schema
            for depth, part in enumerate(parts):
                if cls is None:
                    parent = ".".join(parts[:depth])
                    raise ConfigError(f"--set {key}: '{parent}' is a value, not a section")
                names = {f.name for f in dataclasses.fields(cls) if f.init}
                if part not in names:
                    prefix = ".".join(parts[:depth])
                    raise ConfigError(f"--set {key}: " + _unknown_key_message(prefix, part, cls, schema))
                cls = _dataclass_in(_hints(cls)[part])
        node = result
        for depth, part in enumerate(parts[:-1]):
            child = node.get(part)
            if child is None:
                child = {}
            elif isinstance(child, Mapping):
                child = dict(child)
            else:
                raise ConfigError(f"--set {key}: '{'.'.join(parts[: depth + 1])}' is a value, not a section")
            node[part] = child
            node = child
        node[parts[-1]] = value
    return result


# --------------------------------------------------------------------------------------
# The project's schema.


@dataclasses.dataclass(frozen=True)
class BodyConfig:
    """Which body model turns pose + shape into a mesh.

    smpl_path: a user-supplied SMPL model file (.pkl official layout, or .npz from
        `smpl.save_npz`) or a folder of them; None uses the embedded, licence-free
        procedural body.
    num_betas: shape coefficients used (10 in the paper).
    gender: which model of a folder to use; a single file decides the body itself.
    """

    smpl_path: str | None = None
    num_betas: int = 10
    gender: Literal["neutral", "female", "male"] = "neutral"

    def __post_init__(self):
        if self.num_betas < 1 or self.num_betas > 300:
            raise ValueError(f"num_betas must be in 1..300, got {self.num_betas}")


def _section_types() -> dict[str, type]:
    from egohmr_jax.data.pipeline import DataConfig
    from egohmr_jax.data.synthetic.generate import SynthConfig
    from egohmr_jax.evaluate import EvalConfig
    from egohmr_jax.losses import LossConfig
    from egohmr_jax.nets.egohmr import ModelConfig
    from egohmr_jax.train import TrainConfig

    return {
        "model": ModelConfig,
        "loss": LossConfig,
        "data": DataConfig,
        "train": TrainConfig,
        "eval": EvalConfig,
        "synth": SynthConfig,
    }


_SECTIONS = _section_types()
ModelConfig = _SECTIONS["model"]
LossConfig = _SECTIONS["loss"]
DataConfig = _SECTIONS["data"]
TrainConfig = _SECTIONS["train"]
EvalConfig = _SECTIONS["eval"]
SynthConfig = _SECTIONS["synth"]


@dataclasses.dataclass(frozen=True)
class Config:
    """The whole configuration of a run: one section per module."""

    model: ModelConfig = dataclasses.field(default_factory=ModelConfig)
    loss: LossConfig = dataclasses.field(default_factory=LossConfig)
    data: DataConfig = dataclasses.field(default_factory=DataConfig)
    train: TrainConfig = dataclasses.field(default_factory=TrainConfig)
    eval: EvalConfig = dataclasses.field(default_factory=EvalConfig)
    synth: SynthConfig = dataclasses.field(default_factory=SynthConfig)
    body: BodyConfig = dataclasses.field(default_factory=BodyConfig)


# --------------------------------------------------------------------------------------
# Files, overrides and cross-section validation.


def available_configs() -> list[str]:
    """Names of the configs shipped in configs/ (usable as bare names)."""
    return sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))


def resolve_config_path(name_or_path: str | os.PathLike, relative_to: Path | None = None) -> Path:
    """A bare name -> configs/NAME.yaml; anything with a '/' or a suffix is a path.

    ``relative_to`` (the directory of the file that names a ``base:``) is searched before
    configs/ for bare names and is the anchor of relative paths.
    """
    text = os.fspath(name_or_path)
    candidate = Path(text).expanduser()
    is_path = "/" in text or os.sep in text or candidate.suffix in (".yaml", ".yml")
    if is_path:
        if not candidate.is_absolute() and relative_to is not None:
            anchored = relative_to / candidate
            if anchored.exists() or not candidate.exists():
                candidate = anchored
        if not candidate.exists():
            raise ConfigError(f"{candidate}: config file not found")
        return candidate
    search = ([relative_to] if relative_to is not None else []) + [CONFIG_DIR]
    for directory in search:
        for suffix in (".yaml", ".yml"):
            path = directory / f"{text}{suffix}"
            if path.exists():
                return path
    names = available_configs()
    guess = _closest(text, names)
    hint = f" (did you mean '{guess}'?)" if guess else f"; shipped configs: {', '.join(names) or 'none'}"
    raise ConfigError(f"unknown config '{text}': no {CONFIG_DIR / (text + '.yaml')}{hint}")


def read_config_file(path: str | os.PathLike) -> dict[str, Any]:
    """The raw mapping of one config file with its ``base:`` chain merged in."""
    return _read_with_bases(Path(path))


def _read_with_bases(path: Path, chain: tuple[Path, ...] = ()) -> dict[str, Any]:
    resolved = path.resolve()
    if resolved in chain:
        cycle = " -> ".join(str(p) for p in (*chain, resolved))
        raise ConfigError(f"{path}: 'base' chain loops: {cycle}")
    data = load_yaml(path)
    base = data.pop("base", None)
    if base is None:
        return data
    if not isinstance(base, str) or not base:
        raise ConfigError(f"{path}: 'base' must be a config name or path, got {_describe(base)}")
    try:
        base_path = resolve_config_path(base, relative_to=path.parent)
    except ConfigError as exc:
        raise ConfigError(f"{path}: base: {exc}") from None
    return _deep_merge(_read_with_bases(base_path, (*chain, resolved)), data)


def load_config(
    name_or_path: str | os.PathLike | None = None,
    overrides: Sequence[str] = (),
    *,
    check: bool = True,
) -> Config:
    """Load a config by name (configs/NAME.yaml) or path, apply overrides, validate.

    ``name_or_path=None`` starts from the schema defaults (the paper's model and losses).
    ``check=False`` skips the cross-section `validate` (type checks always run); tools that
    only inspect a config use it.
    """
    if name_or_path is None:
        source, data = "defaults", {}
    else:
        path = resolve_config_path(name_or_path)
        source, data = str(path), _read_with_bases(path)
    data = apply_overrides(data, overrides, Config)
    try:
        cfg = from_dict(Config, data)
        if check:
            validate(cfg)
    except ConfigError as exc:
        where = source if source != "defaults" else ""
        if overrides:
            where = f"{where} with --set" if where else "--set"
        if where and not str(exc).startswith(where):
            raise ConfigError(f"{where}: {exc}") from None
        raise
    return cfg


def override(cfg: Config, overrides: Sequence[str], *, check: bool = True) -> Config:
    """A copy of ``cfg`` with ``a.b=value`` overrides applied and validated."""
    cfg = from_dict(Config, apply_overrides(to_dict(cfg), overrides, Config))
    if check:
        validate(cfg)
    return cfg


def save_config(cfg: Config, path: str | os.PathLike) -> Path:
    """Write the fully resolved config as YAML; `load_config(path)` gives it back equal."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = yaml.dump(to_dict(cfg), Dumper=_Dumper, sort_keys=False, default_flow_style=None)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("# egohmr resolved config: every key spelled out (egohmr ... --config THIS_FILE)\n" + text)
    os.replace(tmp, path)  # never leave a half-written config beside a checkpoint
    return path


_PAPER_DATASETS = ("egopw", "echp", "globalegomocap", "mo2cap2")


def validate(cfg: Config) -> Config:
    """Reject impossible combinations across sections; returns ``cfg`` unchanged.

    All problems are reported at once, in one line separated by '; '.
    """
    problems: list[str] = []
    model, data, loss = cfg.model, cfg.data, cfg.loss

    use_local = getattr(model, "use_local_branch", True)
    if not use_local and getattr(model, "reweight", "learned") == "fixed":
        problems.append(
            "model.reweight='fixed' blends with the local branch but model.use_local_branch is false "
            "(w/o D_l has no weights to fix; set model.reweight=learned)"
        )
    image_size, zoom_size = getattr(data, "image_size", None), getattr(data, "zoom_size", None)
    if image_size is not None and zoom_size is not None and zoom_size > image_size:
        problems.append(f"data.zoom_size={zoom_size} is larger than data.image_size={image_size}")
    dataset = getattr(data, "dataset", "synthetic")
    if getattr(data, "root", None) in (None, ""):
        if dataset in _PAPER_DATASETS:
            problems.append(
                f"data.root is required for dataset '{dataset}' (the directory of your copy; "
                f"--set data.root=/path/to/{dataset})"
            )
    model_betas = getattr(model, "num_betas", None)
    if model_betas is not None and model_betas != cfg.body.num_betas:
        problems.append(f"model.num_betas={model_betas} differs from body.num_betas={cfg.body.num_betas}")
    train = cfg.train
    schedule = getattr(train, "lr_schedule", "constant")
    if schedule not in ("constant", "cosine"):
        problems.append(f"train.lr_schedule must be 'constant' or 'cosine', got {schedule!r}")
    elif schedule == "cosine":
        decay = train.decay_steps
        if decay is not None and decay <= train.warmup_steps:
            problems.append(f"train.warmup_steps={train.warmup_steps} must be below the cosine decay's "
                            f"{decay} steps (train.lr_decay_steps, else train.num_steps)")
    num_samples = getattr(cfg.eval, "num_samples", 1)
    if num_samples is not None and num_samples < 1:
        problems.append(f"eval.num_samples must be at least 1, got {num_samples}")
    if problems:
        raise ConfigError("; ".join(problems))
    return cfg


def load_body_model(body: BodyConfig, dtype=None):
    """The `SMPLModel` a config asks for: the user's SMPL file or the procedural default."""
    import numpy as np

    from egohmr_jax import smpl

    dtype = np.float32 if dtype is None else dtype
    if body.smpl_path is None:
        return smpl.load_default(num_betas=body.num_betas, dtype=dtype)
    path = Path(body.smpl_path).expanduser()
    if not path.exists():
        raise ConfigError(f"body.smpl_path: SMPL model file {path} not found")
    # A folder holds one file per gender; a single file decides the body itself.
    gender = body.gender if path.is_dir() else None
    return smpl.load(path, num_betas=body.num_betas, gender=gender, dtype=dtype)
