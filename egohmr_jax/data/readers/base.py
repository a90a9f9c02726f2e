"""What the real-dataset readers share: the frame-table base class and label-file helpers.

A reader subclasses FrameTableSource, fills its tables in `__init__` (image paths, frame
names, labels) and calls `_finish()`; weak labels are attached with `attach_weak_labels`
(one file for the whole split) or `sequence_weak_labels` (per-sequence files).
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
import warnings
from pathlib import Path
from typing import Sequence

import numpy as np

from egohmr_jax.config import DataConfig
from egohmr_jax.data import weak_labels as wl
from egohmr_jax.data.records import NUM_BETAS, NUM_MO2CAP2_JOINTS, identity_poses
from egohmr_jax.images import BadImageError, list_images, natural_key, read_image

__all__ = [
    "FrameTableSource",
    "check_joints",
    "image_files",
    "select_splits",
    "sequence_weak_labels",
    "to_metres",
]


class _MappedTable:
    """Pickled stand-in for a label table stored in a .npy file (see FrameTableSource)."""

    def __init__(self, path: str):
        self.path = path


class FrameTableSource:
    """Base of the real-dataset readers: one image path + label row per frame.

    Subclasses fill the tables in `__init__` and call `_finish()`. Records are built lazily;
    the image is decoded in `__getitem__`. Picklable, so grain workers can use it.

    Tables (N frames): image_paths list[str]; names list[str] (stable frame keys, e.g.
    "identity/seq/000123"); weak_pose (N, 24, 3, 3) f32 or None; weak_betas (N, 10) or None;
    has_weak (N,) bool; gt_joints (N, 15, 3) metres or None; action (N,) int32;
    subject (N,) int32.
    """

    description = "frames"
    _TABLE_ATTRS = ("weak_pose", "weak_betas", "has_weak", "gt_joints", "action", "subject")
    shared_table_min_bytes = 8 << 20  # smaller tables are simply pickled
    decode_min_side: int | None = None  # images.read_image(min_short_side=); set by from_config

    def __init__(self, skip_bad_frames: bool = False):
        self.skip_bad_frames = bool(skip_bad_frames)
        self.image_paths: list[str] = []
        self.names: list[str] = []
        self.weak_pose: np.ndarray | None = None
        self.weak_betas: np.ndarray | None = None
        self.has_weak: np.ndarray | None = None
        self.gt_joints: np.ndarray | None = None
        self.action: np.ndarray | None = None
        self.subject: np.ndarray | None = None
        self.subject_names: list[str] = []
        self.skipped: list[tuple[str, str]] = []  # (path, reason) dropped at construction

    @classmethod
    def from_config(cls, data_cfg: DataConfig, split: str, *, weak_labels: bool = True):
        """The reader of `split` under `data_cfg.root` (used by `readers.make_source`).

        ``weak_labels=False`` reads no weak label at all (neither `data_cfg.weak_labels` nor
        a sequence's own files): evaluation needs none, and a run's saved config may name
        another dataset's weak labels.
        """
        source = cls(data_cfg.root, split, **cls.config_kwargs(data_cfg, weak_labels))
        source.decode_min_side = data_cfg.image_size if data_cfg.reduced_decode else None
        return source

    @classmethod
    def config_kwargs(cls, data_cfg: DataConfig, weak_labels: bool) -> dict:
        """The constructor's keyword arguments taken from the config (readers add theirs)."""
        return dict(weak_labels=data_cfg.weak_labels if weak_labels else None,
                    read_weak_labels=weak_labels, skip_bad_frames=data_cfg.skip_bad_frames)

    def attach_weak_labels(self, path, where: str) -> None:
        """Weak labels of every frame from one file or folder (matched to `self.names` by
        path suffix; the authors' frame-id .mat files through `sequence_images`)."""
        labels = wl.resolve_frame_ids(wl.load_weak_labels(path), self.sequence_images)
        self.weak_pose, self.weak_betas, self.has_weak = wl.match_weak_labels(
            labels, self.names, where=where)

    def sequence_images(self, sequence: str) -> list[str] | None:
        """The unfiltered, lexicographically sorted listing of a sequence's imgs/ folder, as
        the authors index frame ids into it (None when the dataset has no such sequence).
        A sequence is a path under `sequence_root` (the reader's root unless it says)."""
        folder = os.path.join(getattr(self, "sequence_root", self.root), sequence, "imgs")
        return _listing(folder)

    def _finish(self):
        n = len(self.image_paths)
        if len(self.names) != n:
            raise AssertionError("names and image_paths differ in length")
        if self.has_weak is None:
            self.has_weak = np.zeros(n, bool) if self.weak_pose is None else np.ones(n, bool)
        self.action = np.full(n, -1, np.int32) if self.action is None else self.action
        self.subject = np.full(n, -1, np.int32) if self.subject is None else self.subject
        missing = [i for i, p in enumerate(self.image_paths) if not os.path.isfile(p)]
        if missing:
            shown = ", ".join(repr(self.image_paths[i]) for i in missing[:5])
            if not self.skip_bad_frames:
                raise BadImageError(
                    self.image_paths[missing[0]],
                    f"{len(missing)} of {n} image files of {self.description} are missing "
                    f"(first: {shown}); set data.skip_bad_frames=true to skip them")
            self.skipped.extend((self.image_paths[i], "file not found") for i in missing)
            warnings.warn(f"{self.description}: skipping {len(missing)} of {n} frames whose "
                          f"image is missing (first: {shown})", stacklevel=3)
            self._keep(np.setdiff1d(np.arange(n), missing))
        if len(self.image_paths) == 0:
            raise ValueError(f"{self.description}: no frames found")
        unlabelled = int((~self.has_weak).sum())
        if 0 < unlabelled < len(self.has_weak):
            first = self.names[int(np.argmin(self.has_weak))]
            warnings.warn(f"{self.description}: {unlabelled} of {len(self.has_weak)} frames have "
                          f"no weak label (first: {first!r}); their records have has_weak = False",
                          stacklevel=3)

    def _keep(self, keep: np.ndarray):
        self.image_paths = [self.image_paths[i] for i in keep]
        self.names = [self.names[i] for i in keep]
        for attr in self._TABLE_ATTRS:
            value = getattr(self, attr)
            if value is not None:
                setattr(self, attr, value[keep])

    def __getstate__(self):
        # Grain pickles the source into every worker. Label tables of big datasets (EgoPW's
        # 318K weak poses are ~275 MB) go through a temporary .npy file that each worker
        # memory-maps, so the pages are shared instead of copied per worker.
        state = dict(self.__dict__)
        state.pop("_table_dir", None)
        for attr in self._TABLE_ATTRS:
            value = state.get(attr)
            if (isinstance(value, np.ndarray) and not isinstance(value, np.memmap)
                    and value.nbytes >= self.shared_table_min_bytes):
                state[attr] = _MappedTable(self._table_file(attr, value))
        return state

    def __setstate__(self, state):
        for key, value in state.items():
            if isinstance(value, _MappedTable):
                state[key] = np.load(value.path, mmap_mode="r")
        self.__dict__.update(state)

    def _table_file(self, attr: str, value: np.ndarray) -> str:
        if "_table_dir" not in self.__dict__:
            # Removed when the source is garbage-collected or at exit; workers that already
            # mapped a file keep reading it.
            self._table_dir = tempfile.TemporaryDirectory(prefix="egohmr_tables_")
        path = os.path.join(self._table_dir.name, f"{attr}.npy")
        if not os.path.exists(path):
            np.save(path, value)
        return path

    def __len__(self) -> int:
        return len(self.image_paths)

    def describe(self, index: int) -> str:
        return f"{self.description} frame {self.names[index]!r} ({self.image_paths[index]})"

    def __getitem__(self, index: int) -> dict:
        index = int(index)
        if not 0 <= index < len(self):
            raise IndexError(f"{self.description}: index {index} out of range [0, {len(self)})")
        try:
            frame = read_image(self.image_paths[index], min_short_side=self.decode_min_side)
        except BadImageError as err:
            if not self.skip_bad_frames:
                raise
            # Dropped later by the loader's BadFrameFilter, which reports it.
            return {"frame": None, "bad_frame": f"{err.path}: {err.reason}",
                    "index": np.int64(index)}
        has_weak = bool(self.has_weak[index])
        record = {
            "frame": frame,
            "weak_pose": (self.weak_pose[index] if has_weak else identity_poses()).astype(np.float32),
            "weak_betas": (self.weak_betas[index] if has_weak
                           else np.zeros(NUM_BETAS, np.float32)).astype(np.float32),
            "has_weak": np.bool_(has_weak),
            "gt_joints": (self.gt_joints[index].astype(np.float32) if self.gt_joints is not None
                          else np.zeros((NUM_MO2CAP2_JOINTS, 3), np.float32)),
            "has_gt": np.bool_(self.gt_joints is not None),
            "action": np.int32(self.action[index]),
            "subject": np.int32(self.subject[index]),
            "index": np.int64(index),
        }
        return record


def sequence_weak_labels(seq_dir, frame_names: Sequence[str], where: str):
    """Weak labels of one sequence's frames from <seq_dir>/weak_labels.npz or a weak_labels/
    folder of .mat files: pose (n, 24, 3, 3), betas (n, 10), has_weak (n,); identity poses,
    zero betas and has_weak False when the sequence has neither."""
    seq_dir = Path(seq_dir)
    if (seq_dir / "weak_labels.npz").is_file():
        labels = wl.load_weak_labels(str(seq_dir / "weak_labels.npz"))
    elif (seq_dir / "weak_labels").is_dir():
        labels = wl.load_weak_labels(str(seq_dir / "weak_labels"))
        if labels.by_frame_id:
            # Files in a sequence's own folder index its images, whatever sequence they name.
            listing = _listing(seq_dir / "imgs")
            labels = wl.resolve_frame_ids(labels, lambda _sequence: listing)
            labels = dataclasses.replace(labels, names=np.asarray(
                [n.rsplit("/", 1)[-1] for n in labels.names.tolist()], dtype=str))
    else:
        n = len(frame_names)
        return identity_poses(n), np.zeros((n, NUM_BETAS), np.float32), np.zeros(n, bool)
    return wl.match_weak_labels(labels, frame_names, where=where)


def _listing(folder) -> list[str] | None:
    return sorted(os.listdir(folder)) if os.path.isdir(folder) else None


def image_files(folder) -> list[str]:
    """`images.list_images(folder)` as strings (the reader tables hold str paths)."""
    return [os.fspath(p) for p in list_images(folder)]


def check_joints(joints, where: str, *, count: int | None = None,
                 allow_nan: bool = False) -> np.ndarray:
    """Validate 3D joints (N, 15, 3) (finite unless `allow_nan`, right shape); returns float32."""
    try:
        joints = np.asarray(joints, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{where}: joints are not a numeric array ({err})") from None
    if joints.ndim != 3 or joints.shape[1:] != (NUM_MO2CAP2_JOINTS, 3):
        raise ValueError(f"{where}: joints have shape {joints.shape}, expected (N, 15, 3)")
    if count is not None and len(joints) != count:
        raise ValueError(f"{where}: {len(joints)} joint frames for {count} images")
    bad = ~np.isfinite(joints).reshape(len(joints), -1).all(axis=1)
    if bad.any() and not allow_nan:
        raise ValueError(f"{where}: joints have NaN or inf in {int(bad.sum())} frame(s) "
                         f"(first: frame {int(np.argmax(bad))})")
    return joints.astype(np.float32)


def to_metres(joints: np.ndarray, unit: str, where: str) -> np.ndarray:
    """Convert joints to metres; unit "m", "mm" or "auto" (mm if any |coordinate| > 20)."""
    if unit == "auto":
        unit = "mm" if np.abs(joints).max(initial=0.0) > 20.0 else "m"
    if unit == "mm":
        return (joints * 1e-3).astype(np.float32)
    if unit == "m":
        return joints.astype(np.float32)
    raise ValueError(f"{where}: unknown joint unit {unit!r}; expected 'm', 'mm' or 'auto'")


def select_splits(available: Sequence[str], split: str, what: str, root: str) -> list[str]:
    """Pick entries (sequences, identities) for a split.

    Order of precedence: a split file root/<split>.txt (one name per line); the role names
    "all"/"train"/"val"/"test" (everything found); else a comma-separated list of names. An
    unknown name is an error listing the valid ones.
    """
    available = sorted(available, key=natural_key)
    if not available:
        raise FileNotFoundError(f"{root}: no {what} found")
    split_file = os.path.join(root, f"{split}.txt") if split else ""
    if split_file and os.path.isfile(split_file):
        with open(split_file) as f:
            wanted = [line.strip() for line in f if line.strip() and not line.startswith("#")]
        where = split_file
    elif split in ("all", "train", "test", "val", ""):
        return available
    else:
        wanted = [s.strip() for s in split.split(",") if s.strip()]
        where = root
    unknown = [w for w in wanted if w not in available]
    if unknown:
        raise ValueError(f"{where}: unknown {what} {unknown}; available: {available}")
    return wanted
