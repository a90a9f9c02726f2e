"""Tests of egohmr_jax/data/transforms.py: the paper's crop/resize/zoom/normalise and jitter."""

import cv2
import numpy as np
import pytest

from egohmr_jax.config import load_config
from egohmr_jax.data import transforms as T
from egohmr_jax.data.records import record_to_example


def _frame(height=1024, width=1280, seed=0):
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, (height, width, 3), dtype=np.uint8)


def test_center_square_crop_is_columns_128_to_minus_128_for_egopw_frames():
    frame = _frame()
    crop = T.center_square_crop(frame)
    assert crop.shape == (1024, 1024, 3)
    np.testing.assert_array_equal(crop, frame[:, 128:-128])
    tall = _frame(300, 200)
    np.testing.assert_array_equal(T.center_square_crop(tall), tall[50:250])


def test_preprocess_frame_shapes_range_and_zoom_is_centre_of_resized_image():
    frame = _frame(256, 320)  # same 5:4 aspect as 1280 x 1024, smaller for speed
    image, zoom = T.preprocess_frame(frame, image_size=96, zoom_size=14, zoom_fraction=0.5)
    assert image.shape == (96, 96, 3) and image.dtype == np.float32
    assert zoom.shape == (14, 14, 3) and zoom.dtype == np.float32
    for x in (image, zoom):
        assert x.min() == pytest.approx(0.0) and x.max() == pytest.approx(1.0)
    resized = cv2.resize(frame[:, 32:-32], (96, 96), interpolation=cv2.INTER_AREA)
    expected_zoom = cv2.resize(resized[24:-24, 24:-24], (14, 14), interpolation=cv2.INTER_AREA)
    np.testing.assert_allclose(zoom, T.normalize_image(expected_zoom), atol=1e-6)
    np.testing.assert_allclose(image, T.normalize_image(resized), atol=1e-6)


def test_paper_sizes_384_and_56():
    image, zoom = T.preprocess_frame(_frame())
    assert image.shape == (384, 384, 3) and zoom.shape == (56, 56, 3)


def test_normalizations():
    x = np.array([[[10, 20, 30], [110, 120, 130]]], np.uint8)
    mm = T.normalize_image(x, "minmax")
    np.testing.assert_allclose(mm, (x.astype(np.float32) - 10) / 120, rtol=1e-6)
    np.testing.assert_array_equal(T.normalize_image(np.full((2, 2, 3), 7, np.uint8)), 0.0)
    inet = T.normalize_image(x, "imagenet")
    np.testing.assert_allclose(inet, (x / 255.0 - T.IMAGENET_MEAN) / T.IMAGENET_STD, rtol=1e-5)
    with pytest.raises(ValueError, match="unknown normalization"):
        T.normalize_image(x, "zscore")


def test_color_jitter_is_seeded_and_bounded():
    image = _frame(32, 32).astype(np.float32)
    kw = dict(brightness=0.4, contrast=0.4, saturation=0.4, hue=0.1)
    a = T.color_jitter(image, np.random.default_rng(1), **kw)
    b = T.color_jitter(image, np.random.default_rng(1), **kw)
    c = T.color_jitter(image, np.random.default_rng(2), **kw)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    assert a.min() >= 0.0 and a.max() <= 255.0 and a.dtype == np.float32
    np.testing.assert_array_equal(T.color_jitter(image, np.random.default_rng(1)), image)


def test_saturation_and_hue_leave_grey_images_grey():
    grey = np.repeat(np.linspace(0, 255, 64, dtype=np.float32).reshape(8, 8, 1), 3, axis=2)
    out = T.color_jitter(grey, np.random.default_rng(0), saturation=0.5, hue=0.3)
    np.testing.assert_allclose(out[..., 0], out[..., 1], atol=1e-3)
    np.testing.assert_allclose(out[..., 1], out[..., 2], atol=1e-3)


def test_jitter_rejects_bad_strengths():
    with pytest.raises(ValueError, match="brightness"):
        T.color_jitter(np.zeros((2, 2, 3), np.float32), np.random.default_rng(0), brightness=-1)
    with pytest.raises(ValueError, match="hue"):
        T.color_jitter(np.zeros((2, 2, 3), np.float32), np.random.default_rng(0), hue=0.7)


def test_brightness_and_contrast_are_undone_by_minmax_unless_applied_after_it():
    frame = (96 + 0.25 * _frame(48, 48, seed=3)).astype(np.uint8)  # mid-range: no clipping
    plain = T.preprocess_frame(frame, image_size=32, zoom_size=8)
    kw = dict(image_size=32, zoom_size=8, jitter=dict(brightness=0.5, contrast=0.5))
    before = T.preprocess_frame(frame, rng=np.random.default_rng(4), **kw)
    # Before the normalisation they are affine, and min-max normalisation removes them (the
    # zoom differs by the rounding of resizing floats instead of uint8).
    np.testing.assert_allclose(before[0], plain[0], atol=1e-5)
    np.testing.assert_allclose(before[1], plain[1], atol=3e-2)
    after = T.preprocess_frame(frame, rng=np.random.default_rng(4),
                               brightness_contrast_after_minmax=True, **kw)
    assert not np.allclose(after[0], plain[0], atol=1e-2)
    assert all(x.min() >= 0.0 and x.max() <= 1.0 for x in after)
    # Exactly ColorJitter on the normalised image, with the factors and order drawn.
    rng = np.random.default_rng(4)
    factors, order = rng.uniform(-1.0, 1.0, size=4), rng.permutation(4)
    x = plain[0]
    for op in order:
        if op == 0:
            x = np.clip(x * (1 + 0.5 * factors[0]), 0, 1)
        elif op == 1:
            mean = (x @ np.array([0.299, 0.587, 0.114], np.float32)).mean()
            x = np.clip((x - mean) * (1 + 0.5 * factors[1]) + mean, 0, 1)
    np.testing.assert_allclose(after[0], x, atol=1e-5)
    assert not np.allclose(after[1], plain[1], atol=3e-2)  # the zoom is jittered too
    # Brightness alone: the normalised image scaled by the drawn factor.
    only = T.preprocess_frame(frame, rng=np.random.default_rng(5), image_size=32, zoom_size=8,
                              jitter=dict(brightness=0.3), brightness_contrast_after_minmax=True)
    factor = 1 + 0.3 * np.random.default_rng(5).uniform(-1.0, 1.0, size=4)[0]
    np.testing.assert_allclose(only[0], np.clip(plain[0] * factor, 0, 1), atol=1e-6)


def test_the_switch_reaches_the_examples_from_the_config(records):
    record = {**records(1)[0], "frame": (96 + 0.25 * _frame(48, 48, seed=3)).astype(np.uint8)}
    on = load_config("synthetic_tiny", ("data.augment.brightness_contrast_after_minmax=true",
                                        "data.augment.saturation=0", "data.augment.hue=0"))
    off = load_config("synthetic_tiny", ("data.augment.saturation=0", "data.augment.hue=0"))
    plain = record_to_example(record, off.data)["image"]
    jittered_off = record_to_example(record, off.data, rng=np.random.default_rng(0), augment=True)
    jittered_on = record_to_example(record, on.data, rng=np.random.default_rng(0), augment=True)
    np.testing.assert_allclose(jittered_off["image"], plain, atol=1e-5)
    assert not np.allclose(jittered_on["image"], plain, atol=1e-3)


def _plain_jitter(image, factors, order, *, brightness=0.0, contrast=0.0, saturation=0.0, hue=0.0, top):
    """The jitter as plain expressions (what transforms' in-place version must reproduce bit for bit)."""
    def gray(x):
        return x[..., 0] * 0.299 + x[..., 1] * 0.587 + x[..., 2] * 0.114

    x = np.asarray(image, dtype=np.float32)
    for op in order:
        if op == 0 and brightness > 0:
            x = x * np.float32(1.0 + brightness * factors[0])
        elif op == 1 and contrast > 0:
            mean = gray(x).mean()
            x = (x - mean) * np.float32(1.0 + contrast * factors[1]) + mean
        elif op == 2 and saturation > 0:
            g = gray(x)[..., None]
            x = (x - g) * np.float32(1.0 + saturation * factors[2]) + g
        elif op == 3 and hue > 0:
            y = np.clip(x, 0.0, top) * np.float32(255.0 / top)
            hsv = cv2.cvtColor(y * np.float32(1.0 / 255.0), cv2.COLOR_RGB2HSV)
            hsv[..., 0] = np.mod(hsv[..., 0] + 360.0 * float(hue * factors[3]), 360.0)
            x = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB) * np.float32(255.0) * np.float32(top / 255.0)
        x = np.clip(x, 0.0, top)
    return x


@pytest.mark.parametrize("top", [255.0, 1.0])
def test_in_place_jitter_is_bit_identical_to_the_plain_expressions(top):
    rng = np.random.default_rng(3)
    for trial in range(60):
        image = rng.uniform(-0.1 * top, 1.1 * top, (17, 19, 3)).astype(np.float32)  # also out of range
        strengths = {k: float(rng.choice([0.0, rng.uniform(0, 0.5)])) for k in ("brightness", "contrast",
                                                                                 "saturation", "hue")}
        factors, order = rng.uniform(-1, 1, 4), rng.permutation(4)
        before = image.copy()
        got = T._apply_jitter(image, factors, order, **strengths, top=top)
        want = _plain_jitter(image, factors, order, **strengths, top=top)
        assert got.dtype == np.float32 and np.array_equal(got, want), (trial, strengths)
        np.testing.assert_array_equal(image, before)  # the input is not modified
