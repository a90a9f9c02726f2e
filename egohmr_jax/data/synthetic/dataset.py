"""Random-access reader of a generated synthetic benchmark (records of docs/architecture.md).

    source = SyntheticSource("data/synth", "train")
    record = source[0]   # frame, weak_pose, weak_betas, has_weak, gt_joints, has_gt, action,
                         # subject, index, gt_pose, gt_betas
"""

from __future__ import annotations

import json
import os

import cv2
import numpy as np

from ...camera import CameraError, camera_from_dict
from ...config import DataConfig
from ..records import ACTIONS
from .generate import GENERATOR_VERSION
from .labels import LABEL_KEYS, SPLITS, VISIBILITY_KEYS

__all__ = ["SyntheticSource", "SyntheticDataError"]

_META_KEYS = ("generator_version", "seed", "frame_size", "camera", "actions", "splits")


class SyntheticDataError(ValueError):
    """A synthetic dataset on disk is missing or malformed; the message names file and key."""


class SyntheticSource:
    """The frames and labels of one split; ``len`` and ``__getitem__`` (grain-compatible).

    Validates meta.json and labels.npz when opened (keys, shapes, dtypes, finite values,
    action/subject ranges, the split's frame count); a missing or corrupt image is reported
    naming its file when the frame is read.
    """

    def __init__(self, root, split: str):
        root = os.fspath(root)
        if split not in SPLITS:
            raise SyntheticDataError(f"{root}: unknown split {split!r}; expected one of {SPLITS}")
        self.root, self.split = root, split
        meta_path = os.path.join(root, "meta.json")
        self.meta = _read_meta(meta_path)
        try:
            self.camera = camera_from_dict(self.meta["camera"], f"{meta_path}: camera")
        except CameraError as err:
            raise SyntheticDataError(str(err)) from None
        if list(self.meta["actions"]) != list(ACTIONS):
            raise SyntheticDataError(f"{meta_path}: key 'actions': {self.meta['actions']} differs from {list(ACTIONS)}")
        labels_path = os.path.join(root, split, "labels.npz")
        self.labels = _read_labels(labels_path)
        n = len(self.labels["action"])
        expected = self.meta["splits"].get(split, {}).get("frames") if isinstance(self.meta["splits"], dict) else None
        if expected is not None and expected != n:
            raise SyntheticDataError(f"{labels_path}: {n} frames, but {meta_path} says split '{split}' has {expected}")
        subjects = self.meta["splits"].get(split, {}).get("subjects")
        if subjects is not None and n and not np.isin(self.labels["subject"], subjects).all():
            raise SyntheticDataError(f"{labels_path}: key 'subject': ids outside the split's subjects {subjects}")
        self.image_dir = os.path.join(root, split, "images")
        self._n = n

    @classmethod
    def from_config(cls, data_cfg: DataConfig, split: str) -> "SyntheticSource":
        """The reader of `split` under `data_cfg.root`; a generated set has every weak label
        and every image, so `data.weak_labels` and `data.skip_bad_frames` do not apply."""
        return cls(data_cfg.root, split)

    def __len__(self) -> int:
        return self._n

    def image_path(self, index: int) -> str:
        return os.path.join(self.image_dir, f"{index:06d}.jpg")

    def __getitem__(self, index: int) -> dict:
        index = int(index)
        if not -self._n <= index < self._n:
            raise IndexError(f"{self.root}/{self.split}: index {index} out of range for {self._n} frames")
        index %= self._n
        path = self.image_path(index)
        if not os.path.exists(path):
            raise SyntheticDataError(f"{path}: image file is missing")
        bgr = cv2.imread(path, cv2.IMREAD_COLOR)
        if bgr is None:
            raise SyntheticDataError(f"{path}: image file is corrupt or not an image")
        size = int(self.meta["frame_size"])
        if bgr.shape[:2] != (size, size):
            raise SyntheticDataError(f"{path}: image is {bgr.shape[1]}x{bgr.shape[0]}, meta.json says {size}x{size}")
        lab = self.labels
        return {
            "frame": np.ascontiguousarray(bgr[..., ::-1]),
            "weak_pose": lab["weak_pose"][index],
            "weak_betas": lab["weak_betas"][index],
            "has_weak": np.bool_(True),
            "gt_joints": lab["gt_joints"][index],
            "has_gt": np.bool_(True),
            "action": np.int32(lab["action"][index]),
            "subject": np.int32(lab["subject"][index]),
            "index": np.int64(index),
            "gt_pose": lab["gt_pose"][index],
            "gt_betas": lab["gt_betas"][index],
            **({"visible": lab["visible"][index]} if "visible" in lab else {}),
        }


def _read_meta(path: str) -> dict:
    if not os.path.exists(path):
        raise SyntheticDataError(f"{path}: meta.json is missing (is this a generated synthetic dataset?)")
    try:
        with open(path, encoding="utf-8") as f:
            meta = json.load(f)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise SyntheticDataError(f"{path}: not valid JSON ({err})") from None
    if not isinstance(meta, dict):
        raise SyntheticDataError(f"{path}: expected a JSON object")
    for key in _META_KEYS:
        if key not in meta:
            raise SyntheticDataError(f"{path}: missing key '{key}'")
    major = str(meta["generator_version"]).split(".")[0]
    if major != GENERATOR_VERSION.split(".")[0]:
        raise SyntheticDataError(
            f"{path}: key 'generator_version': {meta['generator_version']} is not readable by this"
            f" version ({GENERATOR_VERSION}); regenerate the dataset"
        )
    if not isinstance(meta["frame_size"], int) or meta["frame_size"] <= 0:
        raise SyntheticDataError(f"{path}: key 'frame_size': expected a positive integer, got {meta['frame_size']!r}")
    if not isinstance(meta["splits"], dict):
        raise SyntheticDataError(f"{path}: key 'splits': expected an object of split -> {{frames, subjects}}")
    return meta


def _read_labels(path: str) -> dict:
    if not os.path.exists(path):
        raise SyntheticDataError(f"{path}: labels file is missing")
    try:
        with np.load(path, allow_pickle=False) as npz:
            data = {k: npz[k] for k in npz.files}
    except Exception as err:  # zip / format errors come in many types
        raise SyntheticDataError(f"{path}: cannot read labels ({type(err).__name__}: {err})") from None
    n = None
    for key, (shape, dtype) in {**LABEL_KEYS, **VISIBILITY_KEYS}.items():
        if key not in data:
            if key in VISIBILITY_KEYS:  # validated where present (generator 2.0 writes them)
                continue
            raise SyntheticDataError(f"{path}: missing key '{key}'")
        arr = data[key]
        if arr.shape[1:] != shape:
            raise SyntheticDataError(f"{path}: key '{key}': expected shape (N, {', '.join(map(str, shape))}) got {arr.shape}".replace("(N, )", "(N,)"))
        if arr.dtype != np.dtype(dtype):
            raise SyntheticDataError(f"{path}: key '{key}': expected dtype {np.dtype(dtype)}, got {arr.dtype}")
        if n is None:
            n = len(arr)
        elif len(arr) != n:
            raise SyntheticDataError(f"{path}: key '{key}': {len(arr)} rows, but '{next(iter(LABEL_KEYS))}' has {n}")
        if arr.dtype.kind == "f" and not np.isfinite(arr).all():
            bad = int(np.nonzero(~np.isfinite(arr.reshape(len(arr), -1)).all(1))[0][0])
            raise SyntheticDataError(f"{path}: key '{key}': non-finite values (first at frame {bad})")
    area = data.get("region_area", np.zeros((0, 1), np.float32))
    if len(area) and (area.min() < 0 or area.sum(axis=1).max() > 1 + 1e-5):
        raise SyntheticDataError(f"{path}: key 'region_area': shares of the image circle must be >= 0 and sum to at most 1")
    act = data["action"]
    if len(act) and (act.min() < 0 or act.max() >= len(ACTIONS)):
        raise SyntheticDataError(f"{path}: key 'action': values must index ACTIONS (0..{len(ACTIONS) - 1})")
    return data
