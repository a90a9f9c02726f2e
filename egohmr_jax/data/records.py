"""The record contract every dataset reader meets, and records -> examples -> batches.

A record is a dict of one frame (docs/architecture.md, "Data"): `frame` (H, W, 3) uint8 RGB
plus the labels of RECORD_SPEC (and OPTIONAL_SPEC where a source has them: synthetic sets). `record_to_example`
turns the frame into the network's `image` and `zoom`; `records_to_batch` collates records
outside the grain loader (predict time, tests). `ACTIONS` is the one list of action names.
"""

from __future__ import annotations

from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from egohmr_jax.config import DataConfig
from egohmr_jax.data import transforms
from egohmr_jax.smpl.skeletons import MO2CAP2_JOINT_NAMES, NUM_SMPL_JOINTS

__all__ = [
    "ACTIONS",
    "NUM_BETAS",
    "NUM_MO2CAP2_JOINTS",
    "NUM_SMPL_JOINTS",
    "OPTIONAL_SPEC",
    "RECORD_SPEC",
    "InMemorySource",
    "action_index",
    "identity_poses",
    "placeholder_labels",
    "record_to_example",
    "records_to_batch",
    "validate_record",
]

#: The ten ECHP actions; `action` in records indexes this tuple (-1 when unknown).
ACTIONS: tuple[str, ...] = (
    "squatting",
    "walking",
    "dancing",
    "stretching",
    "waving",
    "boxing",
    "kicking",
    "touching",
    "clamping",
    "knocking",
)

#: Shape coefficients in a record (the paper's SMPL shape space).
NUM_BETAS = 10
#: Ground-truth joints in a record (Mo2Cap2 order).
NUM_MO2CAP2_JOINTS = len(MO2CAP2_JOINT_NAMES)

# Shapes and dtypes of the non-image record keys; `frame` is checked separately.
RECORD_SPEC: dict[str, tuple[tuple[int, ...], Any]] = {
    "weak_pose": ((NUM_SMPL_JOINTS, 3, 3), np.float32),
    "weak_betas": ((NUM_BETAS,), np.float32),
    "has_weak": ((), np.bool_),
    "gt_joints": ((NUM_MO2CAP2_JOINTS, 3), np.float32),
    "has_gt": ((), np.bool_),
    "action": ((), np.int32),
    "subject": ((), np.int32),
    "index": ((), np.int64),
}
# Synthetic sets also carry the ground-truth body, and may carry per-joint visibility
# (`visible`: True where the joint is not hidden behind another body part in the frame; the
# evaluation splits each joint's error by it). Records of one source have all of these or
# none: a batch stacks every key of its records.
OPTIONAL_SPEC: dict[str, tuple[tuple[int, ...], Any]] = {
    "gt_pose": ((NUM_SMPL_JOINTS, 3, 3), np.float32),
    "gt_betas": ((NUM_BETAS,), np.float32),
    "visible": ((NUM_MO2CAP2_JOINTS,), np.bool_),
}


def action_index(name: str | None) -> int:
    """Index of an action name in ACTIONS (case-insensitive); -1 for None/"" or unknown."""
    if not name:
        return -1
    key = str(name).strip().lower()
    return ACTIONS.index(key) if key in ACTIONS else -1


def identity_poses(n: int | None = None) -> np.ndarray:
    """(24, 3, 3) or (n, 24, 3, 3) float32 identity rotations: the placeholder weak pose."""
    eye = np.broadcast_to(np.eye(3, dtype=np.float32), (NUM_SMPL_JOINTS, 3, 3))
    return np.array(eye if n is None else np.broadcast_to(eye, (n, NUM_SMPL_JOINTS, 3, 3)))


def placeholder_labels(index: int) -> dict:
    """The labels of a frame that has none: has_weak and has_gt False, identity pose, zero
    betas and joints, action and subject -1."""
    return {
        "weak_pose": identity_poses(),
        "weak_betas": np.zeros(NUM_BETAS, np.float32),
        "has_weak": np.bool_(False),
        "gt_joints": np.zeros((NUM_MO2CAP2_JOINTS, 3), np.float32),
        "has_gt": np.bool_(False),
        "action": np.int32(-1),
        "subject": np.int32(-1),
        "index": np.int64(index),
    }


class InMemorySource:
    """A source over a list of records held in memory (tests, predict-time frames, demos)."""

    description = "in-memory records"

    def __init__(self, records: Sequence[Mapping]):
        self.records = list(records)

    def __len__(self) -> int:
        return len(self.records)

    def __getitem__(self, index: int) -> dict:
        return dict(self.records[int(index)])


def validate_record(record: Mapping, where: str = "record") -> None:
    """Check a record against docs/architecture.md; raise ValueError naming `where` and the key.

    Checks presence, shape, that the dtype kind matches (float/bool/int) and that float
    labels are finite. The frame must be (H, W, 3) uint8.
    """
    if not isinstance(record, Mapping):
        raise ValueError(f"{where}: a record must be a dict, got {type(record).__name__}")
    frame = record.get("frame")
    if frame is None:
        raise ValueError(f"{where}: key 'frame' is missing")
    frame = np.asarray(frame)
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise ValueError(f"{where}: key 'frame' must be (H, W, 3) uint8 RGB, "
                         f"got shape {frame.shape} dtype {frame.dtype}")
    for key, (shape, dtype) in _specs(record).items():
        if key not in record:
            raise ValueError(f"{where}: key {key!r} is missing (expected shape {shape})")
        value = np.asarray(record[key])
        if value.shape != shape:
            raise ValueError(f"{where}: key {key!r} has shape {value.shape}, expected {shape}")
        kind = np.dtype(dtype).kind
        ok = (value.dtype.kind == kind or (kind == "f" and value.dtype.kind in "iu")
              or (kind == "i" and value.dtype.kind == "u"))
        if not ok:
            raise ValueError(f"{where}: key {key!r} has dtype {value.dtype}, expected {np.dtype(dtype)}")
        if kind == "f" and not np.all(np.isfinite(value)):
            raise ValueError(f"{where}: key {key!r} contains NaN or inf")


def _specs(record: Mapping) -> dict:
    specs = dict(RECORD_SPEC)
    specs.update({k: v for k, v in OPTIONAL_SPEC.items() if k in record})
    return specs


def record_to_example(
    record: Mapping,
    data_cfg: DataConfig,
    *,
    rng: np.random.Generator | None = None,
    augment: bool = False,
    where: str = "record",
) -> dict:
    """One validated record -> one example: `frame` becomes `image` and `zoom` (float32).

    Colour jitter is applied only when `augment` and `data_cfg.augment.color_jitter` are set
    and an `rng` is given. Other keys are cast to their documented dtypes.
    """
    validate_record(record, where)
    jitter = data_cfg.augment.jitter_kwargs() if augment else None
    image, zoom = transforms.preprocess_frame(
        np.asarray(record["frame"]),
        image_size=data_cfg.image_size,
        zoom_size=data_cfg.zoom_size,
        zoom_fraction=data_cfg.zoom_fraction,
        normalize=data_cfg.normalize,
        rng=rng if jitter else None,
        jitter=jitter,
        brightness_contrast_after_minmax=data_cfg.augment.brightness_contrast_after_minmax,
    )
    example = {"image": image, "zoom": zoom}
    for key, (_, dtype) in _specs(record).items():
        example[key] = np.asarray(record[key], dtype=dtype)
    return example


def records_to_batch(
    records: Sequence[Mapping] | Iterable[Mapping],
    data_cfg: DataConfig | None = None,
    *,
    augment: bool = False,
    seed: int = 0,
) -> dict[str, np.ndarray]:
    """Collate records (e.g. single frames at predict time) into one batch dict of numpy arrays.

    Records may omit label keys: a bare {"frame": ...} gets `placeholder_labels` (index =
    its position).
    """
    data_cfg = data_cfg or DataConfig()
    examples = []
    for position, record in enumerate(records):
        full = placeholder_labels(position)
        full.update(record)
        rng = np.random.default_rng([seed, position]) if augment else None
        examples.append(record_to_example(full, data_cfg, rng=rng, augment=augment,
                                          where=f"record {position}"))
    if not examples:
        raise ValueError("records_to_batch: no records given")
    keys = examples[0].keys()
    for position, example in enumerate(examples):
        if example.keys() != keys:
            raise ValueError(f"records_to_batch: record {position} has keys {sorted(example)}, "
                             f"record 0 has {sorted(keys)}")
    return {key: np.stack([e[key] for e in examples]) for key in keys}
