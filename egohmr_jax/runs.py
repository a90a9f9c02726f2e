"""A run directory on disk: the one module that reads or writes one.

    RUN/config.yaml          the fully resolved config (`write_config`, `read_config`)
    RUN/checkpoints/STEP/    orbax: item "state" (the TrainState) and item "data" (the
                             data-iterator state); `checkpoint_manager`, `latest_step`
    RUN/eval_<split>.json/.md  evaluation reports (`write_report`, `read_report`)

Nothing here stores an absolute path, so a run directory copied to another place or machine
still restores. `restore_for_inference` reads only the model's variables out of a checkpoint
(an orbax partial restore): no optimiser, schedule, pretrained-encoder file or dataset needed.
"""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import orbax.checkpoint as ocp

from egohmr_jax.config import Config, ConfigError, config_text, load_config, save_config
from egohmr_jax.nets.egohmr import EgoHMR, build_model
from egohmr_jax.reports import report_markdown
from egohmr_jax.smpl import rotations
from egohmr_jax.smpl.skeletons import NUM_SMPL_JOINTS

__all__ = [
    "CHECKPOINT_DIR", "CONFIG_FILE", "INFERENCE_COLLECTIONS",
    "checkpoint_manager", "latest_step", "read_config", "read_report", "restore_first_readable", "restore_for_inference", "restore_variables", "same_config",
    "write_config", "write_report",
]

CONFIG_FILE = "config.yaml"
CHECKPOINT_DIR = "checkpoints"
#: The variable collections EgoHMR.apply needs; a checkpoint's state holds them and more.
INFERENCE_COLLECTIONS = ("params", "batch_stats", "constants")


# ------------------------------------------------------------------------------ config


def read_config(workdir, overrides: Sequence[str] = ()) -> Config:
    """The resolved config a run saved (RUN/config.yaml), with `a.b=value` overrides on top."""
    path = Path(workdir) / CONFIG_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: is {workdir} a training run directory?")
    return load_config(path, overrides)


def write_config(workdir, cfg: Config) -> Path:
    """RUN/config.yaml: the fully resolved config (written atomically)."""
    return save_config(cfg, Path(workdir) / CONFIG_FILE)


def same_config(workdir, cfg: Config) -> bool | None:
    """None: no run there yet; True: a run of exactly this config; False: another config.

    Both sides are compared as the YAML `save_config` writes, the one serialisation of a
    config."""
    workdir = Path(workdir)
    path = workdir / CONFIG_FILE
    if not (workdir / CHECKPOINT_DIR).exists() and not path.exists():
        return None
    try:
        return config_text(load_config(path, check=False)) == config_text(cfg)
    except (ConfigError, OSError):
        return False


# ------------------------------------------------------------------------- checkpoints


def checkpoint_manager(workdir, *, max_to_keep: int | None = None,
                       async_save: bool = False, create: bool = True) -> ocp.CheckpointManager:
    """The orbax manager of RUN/checkpoints (saves are atomic: a temporary directory renamed
    when complete). Close it when done."""
    options = ocp.CheckpointManagerOptions(
        max_to_keep=max_to_keep, enable_async_checkpointing=async_save, create=create)
    return ocp.CheckpointManager(Path(workdir).absolute() / CHECKPOINT_DIR, options=options)


def latest_step(workdir) -> int | None:
    """The newest complete checkpoint step of a run; None when it has none."""
    if not (Path(workdir) / CHECKPOINT_DIR).is_dir():
        return None
    manager = checkpoint_manager(workdir, create=False)
    try:
        return manager.latest_step()
    finally:
        manager.close()


def restore_first_readable(manager: ocp.CheckpointManager, restore: Callable[[int], Any],
                           step: int | None = None):
    """(restore(s), s) for `step`, or for the newest step that reads; None when none does.

    Without `step`, a checkpoint that fails to read (e.g. damaged after the fact) is skipped
    with a warning and the next older one tried.
    """
    steps = sorted(manager.all_steps(), reverse=True)
    if step is not None:
        if step not in steps:
            raise FileNotFoundError(f"no checkpoint for step {step} in {manager.directory} "
                                    f"(have {sorted(steps)})")
        steps = [step]
    for s in steps:
        try:
            restored = restore(s)
        except Exception as err:  # noqa: BLE001 - any unreadable checkpoint is skipped
            if step is not None:
                raise
            warnings.warn(f"checkpoint step {s} in {manager.directory} is unreadable "
                          f"({type(err).__name__}: {err}); trying an older one")
            continue
        return restored, s
    return None


def _variable_shapes(cfg: Config, model: EgoHMR) -> dict:
    """Shapes of the model's inference variables, on the first local device."""
    s, z = cfg.data.image_size, cfg.data.zoom_size
    image = jax.ShapeDtypeStruct((1, s, s, 3), jnp.float32)
    zoom = jax.ShapeDtypeStruct((1, z, z, 3), jnp.float32)
    pose = jax.ShapeDtypeStruct((1, NUM_SMPL_JOINTS, 3, 3), jnp.float32)

    def init(key, image, zoom, pose):
        keys = dict(zip(("params", "dropout", "noise", "sample"), jax.random.split(key, 4)))
        return model.init(keys, image, zoom, train=False,
                          target_pose6d=rotations.matrix_to_rot6d(pose))

    shapes = jax.eval_shape(init, jax.random.key(0), image, zoom, pose)
    device = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    return {name: jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=device),
                               dict(shapes.get(name, {})))
            for name in INFERENCE_COLLECTIONS}


def restore_variables(workdir, cfg: Config, step: int | None = None) -> tuple[dict, int]:
    """(variables, step): the params, batch_stats and constants of build_model(cfg) in the
    run's checkpoint `step` (default the newest readable one)."""
    if not (Path(workdir) / CHECKPOINT_DIR).is_dir():
        raise FileNotFoundError(f"no readable checkpoint in {Path(workdir) / CHECKPOINT_DIR}")
    target = _variable_shapes(cfg, build_model(cfg))
    restore_args = ocp.checkpoint_utils.construct_restore_args(target)
    manager = checkpoint_manager(workdir, create=False)

    def restore(s):
        restored = manager.restore(s, args=ocp.args.Composite(state=ocp.args.PyTreeRestore(
            item=target, restore_args=restore_args, partial_restore=True)))
        return {name: restored["state"][name] for name in INFERENCE_COLLECTIONS}

    try:
        found = restore_first_readable(manager, restore, step)
    finally:
        manager.close()
    if found is None:
        raise FileNotFoundError(f"no readable checkpoint in {Path(workdir) / CHECKPOINT_DIR}")
    return found


def restore_for_inference(workdir, step: int | None = None) -> tuple[Config, EgoHMR, dict]:
    """(cfg, model, variables) of a trained run, for prediction.

    `variables` holds params, batch_stats and constants (mean_betas) of the newest readable
    checkpoint (or `step`), as EgoHMR.apply / sample_poses expect them.
    """
    cfg = read_config(workdir)
    variables, _ = restore_variables(workdir, cfg, step)
    return cfg, build_model(cfg), variables


# ----------------------------------------------------------------------------- reports


def report_stem(split: str, step: int | None = None) -> str:
    """File stem of `egohmr evaluate`'s report: eval_<split>, or eval_<split>_step<step> for
    one checkpoint's (`--step`)."""
    return f"eval_{split}" if step is None else f"eval_{split}_step{int(step)}"


def write_report(workdir, report: dict, stem: str) -> tuple[Path, Path]:
    """RUN/STEM.json and RUN/STEM.md (each written to a temporary name, then renamed)."""
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    paths = (workdir / f"{stem}.json", workdir / f"{stem}.md")
    for path, text in zip(paths, (json.dumps(report, indent=2), report_markdown(report))):
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(text)
        os.replace(tmp, path)
    return paths


def read_report(path_or_dir, split: str = "test") -> dict:
    """The report `egohmr evaluate` wrote: a run directory's eval_<split>.json, or a .json path."""
    path = Path(path_or_dir)
    if path.is_dir():
        path = path / f"{report_stem(split)}.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: run `egohmr evaluate` on that run first")
    report = json.loads(path.read_text())
    report.setdefault("name", path.parent.name)
    return report
