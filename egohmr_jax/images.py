"""Image files: the suffixes we read, natural ordering, folder listing and decoding to RGB.

    paths = list_images("seq/imgs")       # img_2.jpg before img_10.jpg
    frame = read_image(paths[0])          # (H, W, 3) uint8 RGB
    half = read_image(paths[0], min_short_side=384)  # decoded at half size if still >= 384 px

Every reader and command goes through here, so that a folder means the same frames everywhere.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import cv2
import numpy as np

__all__ = [
    "IMAGE_EXTENSIONS",
    "BadImageError",
    "ImageNotFoundError",
    "natural_key",
    "has_image_suffix",
    "strip_image_suffix",
    "list_images",
    "read_image",
]

#: Lower-case suffixes of the image files we read (OpenCV decodes all of them).
IMAGE_EXTENSIONS: tuple[str, ...] = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")

_DIGITS = re.compile(r"(\d+)")


class BadImageError(ValueError):
    """An image file is missing, unreadable or not a colour image; names the file."""

    def __init__(self, path: str | os.PathLike, reason: str):
        super().__init__(f"bad image {os.fspath(path)!r}: {reason}")
        self.path = os.fspath(path)
        self.reason = reason


class ImageNotFoundError(BadImageError, FileNotFoundError):
    """The image file does not exist (also a FileNotFoundError)."""


def natural_key(name: str | os.PathLike) -> list:
    """Sort key that orders "img_2" before "img_10" (digit runs compare as numbers)."""
    return [int(t) if t.isdigit() else t.lower() for t in _DIGITS.split(os.fspath(name))]


def has_image_suffix(name: str | os.PathLike) -> bool:
    """Whether a file name ends in one of IMAGE_EXTENSIONS, in any case."""
    return os.fspath(name).lower().endswith(IMAGE_EXTENSIONS)


def strip_image_suffix(name: str) -> str:
    """`name` without a trailing image suffix ("a/img_1.jpg" -> "a/img_1"); others unchanged."""
    for ext in IMAGE_EXTENSIONS:
        if name.lower().endswith(ext):
            return name[: -len(ext)]
    return name


def list_images(folder: str | os.PathLike) -> list[Path]:
    """Image files directly in `folder`, naturally sorted; a missing folder is an error."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"image folder {os.fspath(folder)!r} does not exist")
    names = [n for n in os.listdir(folder) if has_image_suffix(n)]
    return [folder / n for n in sorted(names, key=natural_key)]


def read_image(path: str | os.PathLike, *, min_short_side: int | None = None) -> np.ndarray:
    """Decode an image file to (H, W, 3) uint8 RGB.

    ``min_short_side=S`` decodes at half resolution (``cv2.IMREAD_REDUCED_COLOR_2``: a JPEG
    is decoded by libjpeg's DCT scaling, about 3x cheaper for a 1280 x 1024 frame) when the
    half-size frame's short side is still >= S, and at full resolution otherwise (the file is
    then decoded twice; a frame that small is cheap). Callers that shrink the central square to
    S px anyway (the training transform: 1024 -> 384) lose almost nothing (bin/bench_input.py
    measures it). None (default) always decodes at full resolution.

    Raises BadImageError naming the file when it is missing (ImageNotFoundError), empty or
    cannot be decoded. Grey images are expanded to 3 channels and alpha is dropped, so every
    caller gets RGB.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ImageNotFoundError(path, "file not found")
    data = np.fromfile(path, dtype=np.uint8)
    if data.size == 0:
        raise BadImageError(path, "file is empty")
    if min_short_side is not None:
        if int(min_short_side) < 1:
            raise ValueError(f"read_image: min_short_side must be a positive int, got {min_short_side!r}")
        half = cv2.imdecode(data, cv2.IMREAD_REDUCED_COLOR_2)  # BGR, 8 bit
        if half is not None and min(half.shape[:2]) >= int(min_short_side):
            return cv2.cvtColor(half, cv2.COLOR_BGR2RGB)
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if image is None:
        raise BadImageError(path, "cannot be decoded (corrupt or not an image)")
    if image.dtype != np.uint8:
        # 16-bit PNGs: keep the 8 most significant bits, the range the network expects.
        if image.dtype == np.uint16:
            image = (image >> 8).astype(np.uint8)
        else:
            raise BadImageError(path, f"unsupported pixel type {image.dtype}")
    if image.ndim == 2:
        return np.repeat(image[:, :, None], 3, axis=2)
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise BadImageError(path, f"unsupported image shape {image.shape}")
    code = cv2.COLOR_BGRA2RGB if image.shape[2] == 4 else cv2.COLOR_BGR2RGB
    return cv2.cvtColor(image, code)
