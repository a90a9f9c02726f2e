"""Configuration as data: the bottom layer of egohmr_jax.

It imports nothing of the package and not JAX (``egohmr config`` runs without either).
`sections` is the schema (one frozen dataclass per section), `schema` the strict
dataclass <-> mapping engine, `files` the shipped configs, ``base:`` chains, overrides,
saving and cross-section validation, `yaml_io` the project's one YAML reader and writer.
"""

from .files import (
                    available_configs,
                    config_dir,
                    config_text,
                    load_config,
                    load_yaml,
                    override,
                    precision_problem,
                    read_config_file,
                    resolve_config_path,
                    save_config,
                    validate,
)
from .schema import ConfigError, Range, apply_overrides, from_dict, parse_override, to_dict
from .sections import (
                    PAPER_DATASETS,
                    AugmentConfig,
                    BodyConfig,
                    Config,
                    DataConfig,
                    EvalConfig,
                    LossConfig,
                    ModelConfig,
                    RenderConfig,
                    SynthConfig,
                    TrainConfig,
)
from .yaml_io import dump_yaml, parse_yaml

__all__ = [
    "PAPER_DATASETS",
    "AugmentConfig",
    "BodyConfig",
    "Config",
    "ConfigError",
    "DataConfig",
    "EvalConfig",
    "LossConfig",
    "ModelConfig",
    "Range",
    "RenderConfig",
    "SynthConfig",
    "TrainConfig",
    "apply_overrides",
    "available_configs",
    "config_dir",
    "config_text",
    "dump_yaml",
    "from_dict",
    "load_config",
    "load_yaml",
    "override",
    "precision_problem",
    "parse_override",
    "parse_yaml",
    "read_config_file",
    "resolve_config_path",
    "save_config",
    "to_dict",
    "validate",
]
