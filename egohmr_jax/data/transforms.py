"""Image preprocessing of the paper and colour-jitter augmentation (pure numpy + OpenCV).

The paper's recipe (docs/references.md):
  1280 x 1024 fisheye frame -> central 1024 x 1024 square (columns 128:-128) -> resize to
  `image_size` (384) -> the zoom image is the centre `zoom_fraction` (0.5, i.e. [96:-96]) of the
  resized image, resized to `zoom_size` (56) -> each image min-max normalised to [0, 1].
Colour jitter's brightness and contrast are affine, so the min-max normalisation undoes them
(they only clip); `preprocess_frame(brightness_contrast_after_minmax=True)` applies them after
it (``data.augment.brightness_contrast_after_minmax``, off by default).
ImageNet normalisation ((x/255 - mean) / std) is the option to use with pretrained weights.

All functions take and return HWC RGB arrays; nothing here holds global random state: jitter
takes an explicit `numpy.random.Generator`. Decoding files is `egohmr_jax.images.read_image`.
"""

from __future__ import annotations

import cv2
import numpy as np

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)
NORMALIZATIONS = ("minmax", "imagenet")


def center_square_crop(frame: np.ndarray) -> np.ndarray:
    """Central square of an (H, W, C) frame; for 1280 x 1024 this is columns 128:-128.

    Returns a view (no copy). Square frames are returned unchanged.
    """
    if frame.ndim != 3:
        raise ValueError(f"frame must be (H, W, C), got shape {frame.shape}")
    height, width = frame.shape[:2]
    side = min(height, width)
    top = (height - side) // 2
    left = (width - side) // 2
    return frame[top:top + side, left:left + side]


def _resize(image: np.ndarray, size: int) -> np.ndarray:
    if image.shape[0] == size and image.shape[1] == size:
        return image
    # INTER_AREA averages when shrinking (1024 -> 384 -> 56), avoiding the aliasing of the
    # fisheye frame's fine texture that INTER_LINEAR would introduce.
    shrinking = image.shape[0] > size
    interp = cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR
    return cv2.resize(image, (size, size), interpolation=interp)


def center_zoom(image: np.ndarray, zoom_fraction: float, zoom_size: int) -> np.ndarray:
    """Centre `zoom_fraction` of a square (S, S, C) image, resized to (zoom_size, zoom_size, C).

    With S = 384 and zoom_fraction = 0.5 this is image[96:-96, 96:-96] (192 x 192).
    """
    if not 0.0 < zoom_fraction <= 1.0:
        raise ValueError(f"zoom_fraction must be in (0, 1], got {zoom_fraction}")
    side = image.shape[0]
    crop = int(round(side * zoom_fraction))
    start = (side - crop) // 2
    return _resize(image[start:start + crop, start:start + crop], zoom_size)


def normalize_image(image: np.ndarray, method: str = "minmax") -> np.ndarray:
    """Normalise an (H, W, 3) image with values in [0, 255] (any dtype) to float32.

    "minmax": (x - min) / (max - min) over the whole image, to [0, 1]; a constant image maps to
    zeros rather than dividing by zero. "imagenet": (x / 255 - mean) / std per channel.
    """
    x = np.asarray(image, dtype=np.float32)
    if method == "minmax":
        lo = float(x.min())
        span = float(x.max()) - lo
        if span <= 0.0:
            return np.zeros_like(x)
        return (x - lo) * np.float32(1.0 / span)
    if method == "imagenet":
        return (x * np.float32(1.0 / 255.0) - IMAGENET_MEAN) / IMAGENET_STD
    raise ValueError(f"unknown normalization {method!r}; expected one of {NORMALIZATIONS}")


def color_jitter(
    image: np.ndarray,
    rng: np.random.Generator,
    *,
    brightness: float = 0.0,
    contrast: float = 0.0,
    saturation: float = 0.0,
    hue: float = 0.0,
) -> np.ndarray:
    """Random colour jitter of an (H, W, 3) float32 RGB image in [0, 255]; returns float32.

    Factors are drawn from `rng` like torchvision's ColorJitter: brightness, contrast and
    saturation factors uniform in [1 - s, 1 + s]; hue shift uniform in [-hue, hue] of a full
    turn (hue <= 0.5). The four operations are applied in an order drawn from `rng` too. The
    result is clipped to [0, 255]. The same rng state gives the same output.
    """
    _check_jitter(brightness=brightness, contrast=contrast, saturation=saturation, hue=hue)
    return _apply_jitter(image, *_draw_jitter(rng), brightness=brightness, contrast=contrast,
                         saturation=saturation, hue=hue, top=255.0)


def _check_jitter(**strengths) -> None:
    for name, value in strengths.items():
        if value < 0:
            raise ValueError(f"colour jitter {name} must be >= 0, got {value}")
    if strengths.get("hue", 0.0) > 0.5:
        raise ValueError(f"colour jitter hue must be <= 0.5, got {strengths['hue']}")


def _draw_jitter(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    # Draw every factor up front so that the number of draws (hence later draws) does not
    # depend on which operations are enabled.
    factors = rng.uniform(-1.0, 1.0, size=4)
    order = rng.permutation(4)
    return factors, order


def _apply_jitter(image, factors, order, *, brightness=0.0, contrast=0.0, saturation=0.0,
                  hue=0.0, top: float) -> np.ndarray:
    """The jitter of `color_jitter` with drawn `factors` and `order`, values in [0, top].

    In-place float32 operations on one working copy: the same roundings, so the same bits,
    as the plain expressions in the comments, without a temporary image per operation.
    """
    x = np.array(image, dtype=np.float32)  # a copy: the caller's image is not modified
    clipped = False
    for op in order:
        if op == 0 and brightness > 0:
            x *= np.float32(1.0 + brightness * factors[0])  # x * f
        elif op == 1 and contrast > 0:
            mean = _gray(x).mean()
            x -= mean  # (x - mean) * f + mean
            x *= np.float32(1.0 + contrast * factors[1])
            x += mean
        elif op == 2 and saturation > 0:
            gray = _gray(x)[..., None]
            x -= gray  # (x - gray) * f + gray
            x *= np.float32(1.0 + saturation * factors[2])
            x += gray
        elif op == 3 and hue > 0:
            np.clip(x, 0.0, top, out=x)
            if top != 255.0:  # scaling by 255 / 255 is exact: skip it
                x *= np.float32(255.0 / top)
            x = _shift_hue(x, float(hue * factors[3]))
            if top != 255.0:
                x *= np.float32(top / 255.0)
        elif clipped:
            continue  # a disabled operation: clipping again would change nothing
        np.clip(x, 0.0, top, out=x)
        clipped = True
    return x


def _gray(x: np.ndarray) -> np.ndarray:
    return x[..., 0] * 0.299 + x[..., 1] * 0.587 + x[..., 2] * 0.114


def _shift_hue(x: np.ndarray, turns: float) -> np.ndarray:
    hsv = cv2.cvtColor(x * np.float32(1.0 / 255.0), cv2.COLOR_RGB2HSV)  # H in [0, 360)
    hsv[..., 0] = np.mod(hsv[..., 0] + 360.0 * turns, 360.0)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB) * np.float32(255.0)


def preprocess_frame(
    frame: np.ndarray,
    *,
    image_size: int = 384,
    zoom_size: int = 56,
    zoom_fraction: float = 0.5,
    normalize: str = "minmax",
    rng: np.random.Generator | None = None,
    jitter: dict | None = None,
    brightness_contrast_after_minmax: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """The paper's preprocessing of one raw frame.

    Args:
      frame: (H, W, 3) uint8 RGB fisheye frame (any size; the central square is used).
      image_size, zoom_size, zoom_fraction, normalize: see the module docstring.
      rng, jitter: when both are given, `color_jitter(**jitter)` is applied to the resized
        image before the zoom is cut, so image and zoom share the same colours.
      brightness_contrast_after_minmax: with "minmax", apply the jitter's brightness and
        contrast to the two normalised images (same factors for both, values clipped to
        [0, 1]) instead of before the normalisation, which would undo them; saturation and
        hue stay where they are. The same rng draws as without it.

    Returns:
      image (image_size, image_size, 3) float32 and zoom (zoom_size, zoom_size, 3) float32,
      each normalised on its own ("each image is min-max normalised").
    """
    frame = np.asarray(frame)
    if frame.ndim != 3 or frame.shape[2] != 3:
        raise ValueError(f"frame must be (H, W, 3) RGB, got shape {frame.shape}")
    resized = _resize(np.ascontiguousarray(center_square_crop(frame)), image_size)
    after = bool(rng is not None and jitter and brightness_contrast_after_minmax
                 and normalize == "minmax")
    if rng is not None and jitter and not after:
        resized = color_jitter(resized.astype(np.float32), rng, **jitter)
    if after:
        _check_jitter(**jitter)
        factors, order = _draw_jitter(rng)
        colour = {k: jitter.get(k, 0.0) for k in ("saturation", "hue")}
        light = {k: jitter.get(k, 0.0) for k in ("brightness", "contrast")}
        resized = _apply_jitter(resized, factors, order, **colour, top=255.0)
    zoom = center_zoom(resized, zoom_fraction, zoom_size)
    image, zoom = normalize_image(resized, normalize), normalize_image(zoom, normalize)
    if after:
        image = _apply_jitter(image, factors, order, **light, top=1.0)
        zoom = _apply_jitter(zoom, factors, order, **light, top=1.0)
    return image, zoom
