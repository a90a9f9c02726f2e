"""Exported models ("bundles"): what prediction needs of a trained run, and nothing else.

    export_bundle("runs/egopw", "models/egopw")          # or: egohmr export RUN BUNDLE
    predictor = load_predictor("models/egopw", num_samples=10)   # a bundle or a run directory

A bundle is a folder:

    BUNDLE/bundle.json     format name and version, checkpoint step, the model's camera (an
                           egohmr camera dict), the neck anchor (metres, camera frame), the
                           mean betas, the SMPL file the run was trained with (its name only)
    BUNDLE/config.yaml     the run's resolved config with every machine-specific path cleared
                           (data.root, data.weak_labels, data.calibration,
                           train.pretrained_encoder, body.smpl_path)
    BUNDLE/variables.npz   params, batch_stats and constants, one array per leaf, keyed by
                           its path ("params/encoder_full/conv_init/kernel")

No optimiser state, no data-iterator state and no absolute path: the folder can be copied
to another machine and loads there. A licensed SMPL file is never copied in; a bundle of a
run trained with one asks for it (``smpl_path=`` / ``--smpl``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from . import runs
from .camera import camera_from_dict, camera_to_dict
from .config import load_config, override, save_config
from .nets.egohmr import build_model
from .predict import Predictor, model_camera, neck_anchor

__all__ = ["BUNDLE_FILE", "BUNDLE_FORMAT", "BUNDLE_VERSION", "export_bundle", "is_bundle",
           "load_bundle", "load_predictor"]

BUNDLE_FILE = "bundle.json"
VARIABLES_FILE = "variables.npz"
BUNDLE_FORMAT = "egohmr-bundle"
BUNDLE_VERSION = 1
#: Config keys that name files of the training machine; a bundle clears them.
MACHINE_PATHS = ("data.root=''", "data.weak_labels=null", "data.calibration=null",
                 "train.pretrained_encoder=null", "body.smpl_path=null")


def is_bundle(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a bundle folder (it holds bundle.json)."""
    return (Path(path) / BUNDLE_FILE).is_file()


def _flatten(tree: Any, prefix: str = "") -> dict[str, np.ndarray]:
    flat: dict[str, np.ndarray] = {}
    for key, value in tree.items():
        name = f"{prefix}/{key}" if prefix else str(key)
        if "/" in str(key):
            raise ValueError(f"bundle: variable name {name!r} contains '/'")
        if isinstance(value, dict) or hasattr(value, "items"):
            flat.update(_flatten(dict(value), name))
        else:
            flat[name] = np.asarray(jax.device_get(value))
    return flat


def _unflatten(flat: dict[str, np.ndarray]) -> dict[str, Any]:
    tree: dict[str, Any] = {}
    for name, value in flat.items():
        node = tree
        *parents, leaf = name.split("/")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = jnp.asarray(value)
    return tree


def export_bundle(run: str | os.PathLike, bundle: str | os.PathLike, *, step: int | None = None) -> Path:
    """Write the bundle of ``run``'s newest readable checkpoint (or ``step``) to ``bundle``."""
    run, bundle = Path(run), Path(bundle)
    if is_bundle(run):
        raise ValueError(f"{run} is already a bundle; export takes a training run directory")
    cfg = runs.read_config(run)
    variables, found_step = runs.restore_variables(run, cfg, step)
    camera = model_camera(cfg)
    anchor = neck_anchor(cfg)
    mean_betas = np.asarray(jax.device_get(variables["constants"]["mean_betas"]), np.float64)
    smpl_file = Path(cfg.body.smpl_path).name if cfg.body.smpl_path else None
    portable = override(cfg, MACHINE_PATHS, check=False)
    bundle.mkdir(parents=True, exist_ok=True)
    save_config(portable, bundle / runs.CONFIG_FILE)
    tmp = bundle / (VARIABLES_FILE + ".tmp.npz")
    np.savez(tmp, **_flatten(variables))
    os.replace(tmp, bundle / VARIABLES_FILE)
    meta = {
        "format": BUNDLE_FORMAT,
        "version": BUNDLE_VERSION,
        "step": int(found_step),
        "camera": camera_to_dict(camera),
        "neck_anchor": [float(v) for v in anchor],
        "mean_betas": [float(v) for v in mean_betas.reshape(-1)],
        "smpl_file": smpl_file,
        "gender": cfg.body.gender,
    }
    (bundle / BUNDLE_FILE).write_text(json.dumps(meta, indent=1) + "\n")
    return bundle


def load_bundle(bundle: str | os.PathLike, *, smpl_path: str | os.PathLike | None = None,
                overrides=()) -> dict[str, Any]:
    """{"cfg", "model", "variables", "camera", "anchor", "meta"} of a bundle folder.

    ``smpl_path``: the SMPL file for a bundle trained with one (bundles never carry it)."""
    bundle = Path(bundle)
    meta_path = bundle / BUNDLE_FILE
    if not meta_path.is_file():
        raise FileNotFoundError(f"{meta_path} not found: is {bundle} a bundle (egohmr export RUN BUNDLE)?")
    try:
        meta = json.loads(meta_path.read_text())
    except ValueError as exc:
        raise ValueError(f"{meta_path}: not valid JSON ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != BUNDLE_FORMAT:
        raise ValueError(f"{meta_path}: not an egohmr bundle (format {meta.get('format') if isinstance(meta, dict) else None!r})")
    if meta.get("version") != BUNDLE_VERSION:
        raise ValueError(f"{meta_path}: bundle format version {meta.get('version')!r}; this egohmr reads "
                         f"version {BUNDLE_VERSION} (export the run again)")
    for key in ("camera", "neck_anchor"):
        if key not in meta:
            raise KeyError(f"{meta_path}: missing key '{key}'")
    extra = list(overrides)
    if smpl_path is not None:
        extra.append(f"body.smpl_path={os.fspath(smpl_path)}")
    elif meta.get("smpl_file"):
        raise ValueError(f"{bundle} was trained with the SMPL body {meta['smpl_file']!r}, which a bundle does "
                         f"not carry: pass its path (--smpl PATH, or load_predictor(..., smpl_path=PATH))")
    cfg = load_config(bundle / runs.CONFIG_FILE, extra, check=False)
    variables_path = bundle / VARIABLES_FILE
    if not variables_path.is_file():
        raise FileNotFoundError(f"{variables_path} not found: the bundle is incomplete")
    with np.load(variables_path, allow_pickle=False) as arrays:
        variables = _unflatten({name: arrays[name] for name in arrays.files})
    missing = [name for name in runs.INFERENCE_COLLECTIONS if name not in variables]
    if missing:
        raise KeyError(f"{variables_path}: missing variable collection(s) {', '.join(missing)}")
    camera = camera_from_dict(meta["camera"], source=f"{meta_path}: camera")
    anchor = np.asarray(meta["neck_anchor"], np.float64)
    if anchor.shape != (3,):
        raise ValueError(f"{meta_path}: neck_anchor must be 3 numbers, got {meta['neck_anchor']!r}")
    return {"cfg": cfg, "model": build_model(cfg), "variables": variables, "camera": camera,
            "anchor": anchor, "meta": meta}


def load_predictor(source: str | os.PathLike, *, num_samples: int = 1, seed: int = 0,
                   smpl_path: str | os.PathLike | None = None, overrides=(), step: int | None = None,
                   **kwargs) -> Predictor:
    """A `predict.Predictor` from a bundle folder or a training run directory.

    ``predictor.predict(frames)`` returns the arrays of predictions.npz (docs/outputs.md).
    ``smpl_path`` replaces the body model (required for bundles trained with SMPL);
    ``overrides`` (``a.b=value``) change the config for prediction; ``step`` picks a run's
    checkpoint (runs only); ``kwargs`` go to `Predictor`."""
    source = Path(source)
    if is_bundle(source):
        if step is not None:
            raise ValueError(f"{source} is a bundle (one checkpoint); step applies to run directories only")
        loaded = load_bundle(source, smpl_path=smpl_path, overrides=overrides)
        return Predictor(loaded["cfg"], loaded["model"], loaded["variables"], num_samples=num_samples,
                         seed=seed, anchor=loaded["anchor"], camera=loaded["camera"], **kwargs)
    if (source / runs.CONFIG_FILE).is_file():
        extra = [*overrides, *([f"body.smpl_path={os.fspath(smpl_path)}"] if smpl_path is not None else [])]
        return Predictor.from_run(source, overrides=extra, step=step, num_samples=num_samples, seed=seed, **kwargs)
    what = "no such folder" if not source.exists() else "neither a bundle nor a training run"
    raise FileNotFoundError(f"{source}: {what} ({BUNDLE_FILE} and {runs.CONFIG_FILE} not found)")
