"""Config files: shipped names, ``base:`` chains, ``--set`` overrides, saving, validation.

```python
cfg = load_config("synthetic_tiny", overrides=("train.num_steps=200", "model.reweight=fixed"))
save_config(cfg, "run/config.yaml")
assert load_config("run/config.yaml") == cfg
```

* A bare name (no ``/`` and no ``.yaml``) resolves to ``NAME.yaml`` of the shipped configs:
  package data in an installed wheel, ``configs/`` of the checkout in an editable install,
  or ``$EGOHMR_CONFIG_DIR`` when set.
* A file may say ``base: other`` (a name or a path relative to the file) to inherit; its keys
  are deep-merged over the base's.
* ``--set a.b=value`` overrides are parsed as YAML (``1e-4`` is a float, ``[3, 4]`` a list,
  ``null`` is None) and applied after the files.
* Impossible combinations across sections are refused by `validate`.
"""

from __future__ import annotations

import importlib.resources
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .schema import ConfigError, apply_overrides, closest, deep_merge, describe, from_dict, one_line, to_dict
from .sections import PAPER_DATASETS, Config
from .yaml_io import YAMLError, dump_yaml, read_yaml_file

__all__ = [
    "available_configs",
    "config_dir",
    "config_text",
    "load_config",
    "load_yaml",
    "override",
    "precision_problem",
    "read_config_file",
    "resolve_config_path",
    "save_config",
    "validate",
]


def config_dir() -> Path:
    """Where bare config names are looked up.

    ``$EGOHMR_CONFIG_DIR`` if set; else the configs shipped inside the installed package
    (wheels carry them as ``egohmr_jax/configs``); else ``configs/`` beside the package, as
    in a checkout installed with ``pip install -e``.
    """
    env = os.environ.get("EGOHMR_CONFIG_DIR")
    if env:
        return Path(env)
    shipped = importlib.resources.files("egohmr_jax") / "configs"
    if shipped.is_dir():
        return Path(str(shipped))
    return Path(__file__).resolve().parents[2] / "configs"


def load_yaml(path: str | os.PathLike) -> dict[str, Any]:
    """Read one YAML file as a mapping (an empty file is ``{}``); errors name the file."""
    path = Path(path)
    try:
        data = read_yaml_file(path)
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read config file ({exc.strerror or exc})") from None
    except YAMLError as exc:
        raise ConfigError(f"{path}: invalid YAML: {one_line(exc)}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: the top level must be a mapping of sections, got {describe(data)}")
    return data


def available_configs() -> list[str]:
    """Names of the configs shipped in configs/ (usable as bare names)."""
    return sorted(p.stem for p in config_dir().glob("*.yaml"))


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
    search = ([relative_to] if relative_to is not None else []) + [config_dir()]
    for directory in search:
        for suffix in (".yaml", ".yml"):
            path = directory / f"{text}{suffix}"
            if path.exists():
                return path
    names = available_configs()
    guess = closest(text, names)
    hint = f" (did you mean '{guess}'?)" if guess else f"; shipped configs: {', '.join(names) or 'none'}"
    raise ConfigError(f"unknown config '{text}': no {config_dir() / (text + '.yaml')}{hint}")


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
        raise ConfigError(f"{path}: 'base' must be a config name or path, got {describe(base)}")
    try:
        base_path = resolve_config_path(base, relative_to=path.parent)
    except ConfigError as exc:
        raise ConfigError(f"{path}: base: {exc}") from None
    return deep_merge(_read_with_bases(base_path, (*chain, resolved)), data)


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
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("# egohmr resolved config: every key spelled out (egohmr ... --config THIS_FILE)\n"
                   + config_text(cfg))
    os.replace(tmp, path)  # never leave a half-written config beside a checkpoint
    return path


def config_text(cfg: Config) -> str:
    """The resolved config as YAML, every key spelled out (what `save_config` writes)."""
    return dump_yaml(to_dict(cfg))


def precision_problem(cfg: Config) -> str | None:
    """Why ``model.encoder_dtype`` and ``train.compute_dtype`` disagree, or None.

    ``train.compute_dtype`` is the one precision knob; ``model.encoder_dtype`` predates it and is
    kept so older run configs load, so it must be float32 (its default) or equal to it.
    """
    compute, encoder = cfg.train.compute_dtype, cfg.model.encoder_dtype
    if encoder in ("float32", compute):
        return None
    return (f"model.encoder_dtype={encoder} disagrees with train.compute_dtype={compute}: set only "
            "train.compute_dtype (model.encoder_dtype must be float32 or equal to it)")


def validate(cfg: Config) -> Config:
    """Reject impossible combinations across sections; returns ``cfg`` unchanged.

    All problems are reported at once, in one line separated by '; '.
    """
    problems: list[str] = []
    model, data, train = cfg.model, cfg.data, cfg.train
    if not model.use_local_branch and model.reweight == "fixed":
        problems.append(
            "model.reweight='fixed' blends with the local branch but model.use_local_branch is false "
            "(w/o D_l has no weights to fix; set model.reweight=learned)"
        )
    if data.zoom_size > data.image_size:
        problems.append(f"data.zoom_size={data.zoom_size} is larger than data.image_size={data.image_size}")
    if not data.root and data.dataset in PAPER_DATASETS:
        problems.append(
            f"data.root is required for dataset '{data.dataset}' (the directory of your copy; "
            f"--set data.root=/path/to/{data.dataset})"
        )
    if data.dataset in PAPER_DATASETS and not cfg.body.smpl_path:
        # The procedural body is a stand-in for synthetic data only: real labels are SMPL
        # rotations and joints, so scoring them through another body gives wrong numbers.
        problems.append(
            f"body.smpl_path is required for dataset '{data.dataset}' (the procedural body only "
            f"fits synthetic data; --set body.smpl_path=/path/to/SMPL_NEUTRAL.pkl)"
        )
    if (problem := precision_problem(cfg)) is not None:
        problems.append(problem)
    if model.num_betas != cfg.body.num_betas:
        problems.append(f"model.num_betas={model.num_betas} differs from body.num_betas={cfg.body.num_betas}")
    if train.lr_schedule == "cosine":
        decay = train.lr_decay_steps if train.lr_decay_steps is not None else train.num_steps
        if decay is not None and decay <= train.warmup_steps:
            problems.append(f"train.warmup_steps={train.warmup_steps} must be below the cosine decay's "
                            f"{decay} steps (train.lr_decay_steps, else train.num_steps)")
    if problems:
        raise ConfigError("; ".join(problems))
    return cfg
