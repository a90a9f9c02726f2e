"""Tests of egohmr_jax/images.py: suffixes, natural order, folder listing and read_image."""

import cv2
import numpy as np
import pytest

from egohmr_jax import images


def test_extensions_are_lower_case_and_cover_the_common_formats():
    assert set(images.IMAGE_EXTENSIONS) == {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp"}
    assert all(ext == ext.lower() and ext.startswith(".") for ext in images.IMAGE_EXTENSIONS)


def test_natural_key_orders_numbers_by_value():
    names = ["img_10.jpg", "img_2.jpg", "IMG_1.jpg", "img_2b.jpg", "a.png"]
    assert sorted(names, key=images.natural_key) == ["a.png", "IMG_1.jpg", "img_2.jpg", "img_2b.jpg",
                                                     "img_10.jpg"]


def test_list_images_natural_order_case_insensitive_suffixes(tmp_path):
    for name in ("img_10.JPG", "img_2.png", "img_1.Jpeg", "img_3.tiff", "img_4.WebP", "notes.txt",
                 "img_5.jpg.bak"):
        (tmp_path / name).write_bytes(b"")
    found = images.list_images(tmp_path)
    assert [p.name for p in found] == ["img_1.Jpeg", "img_2.png", "img_3.tiff", "img_4.WebP",
                                       "img_10.JPG"]
    assert all(p.parent == tmp_path for p in found)
    with pytest.raises(FileNotFoundError, match="missing_dir"):
        images.list_images(tmp_path / "missing_dir")


def test_strip_image_suffix():
    assert images.strip_image_suffix("seq/img_0001.JPG") == "seq/img_0001"
    assert images.strip_image_suffix("seq/img_0001") == "seq/img_0001"


def test_read_image_rgb_order_grey_and_errors(tmp_path):
    rgb = np.zeros((4, 5, 3), np.uint8)
    rgb[..., 0] = 200  # red
    cv2.imwrite(str(tmp_path / "red.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    np.testing.assert_array_equal(images.read_image(tmp_path / "red.png"), rgb)
    cv2.imwrite(str(tmp_path / "grey.png"), np.full((3, 3), 9, np.uint8))
    assert images.read_image(tmp_path / "grey.png").shape == (3, 3, 3)
    with pytest.raises(images.BadImageError, match="nope.jpg.*not found"):
        images.read_image(tmp_path / "nope.jpg")
    with pytest.raises(FileNotFoundError, match="nope.jpg"):
        images.read_image(tmp_path / "nope.jpg")
    (tmp_path / "empty.jpg").write_bytes(b"")
    with pytest.raises(images.BadImageError, match="empty"):
        images.read_image(tmp_path / "empty.jpg")
    (tmp_path / "junk.jpg").write_bytes(b"not a jpeg at all")
    with pytest.raises(images.BadImageError, match="junk.jpg.*cannot be decoded") as err:
        images.read_image(tmp_path / "junk.jpg")
    assert isinstance(err.value, ValueError) and err.value.path.endswith("junk.jpg")


def _gradient_jpeg(path, height, width):
    yy, xx = np.mgrid[0:height, 0:width]
    image = np.stack([xx * 255 // width, yy * 255 // height, (xx + yy) % 256], axis=-1).astype(np.uint8)
    cv2.imwrite(str(path), image, [cv2.IMWRITE_JPEG_QUALITY, 95])
    return image[..., ::-1]  # RGB


def test_reduced_decode_halves_the_frame_only_where_the_short_side_allows(tmp_path):
    path = tmp_path / "frame.jpg"
    rgb = _gradient_jpeg(path, 1024, 1280)
    full = images.read_image(path)
    assert full.shape == (1024, 1280, 3)
    half = images.read_image(path, min_short_side=384)
    assert half.shape == (512, 640, 3) and half.dtype == np.uint8
    # The same picture at half size: RGB order kept, close to a 2x2 box average of the original.
    box = rgb.reshape(512, 2, 640, 2, 3).mean(axis=(1, 3))
    assert np.abs(half.astype(float) - box).mean() < 3.0
    # A short side that the half-size frame would not cover: decoded at full size.
    np.testing.assert_array_equal(images.read_image(path, min_short_side=513), full)
    np.testing.assert_array_equal(images.read_image(path, min_short_side=None), full)
    with pytest.raises(ValueError, match="min_short_side"):
        images.read_image(path, min_short_side=0)


def test_reduced_decode_reaches_the_readers_only_when_configured(tmp_path):
    import pickle

    from egohmr_jax.config import DataConfig
    from egohmr_jax.data import make_source

    seq = tmp_path / "egopw" / "jian" / "seq0"
    (seq / "imgs").mkdir(parents=True)
    _gradient_jpeg(seq / "imgs" / "img_00000.jpg", 64, 80)
    entry = {"image_name": "img_00000.jpg", "optimized_local_pose": np.zeros((15, 3)),
             "global_pose": np.eye(4), "joints_2d": np.zeros((15, 2)), "depth": np.ones(15)}
    with open(seq / "pseudo_gt.pkl", "wb") as f:
        pickle.dump([entry], f)
    shapes = {}
    for reduced, size in ((False, 32), (True, 32), (True, 48)):
        cfg = DataConfig(dataset="egopw", root=str(tmp_path / "egopw"), image_size=size, reduced_decode=reduced)
        src = make_source(cfg, "train")
        shapes[(reduced, size)] = src[0]["frame"].shape
    assert shapes == {(False, 32): (64, 80, 3), (True, 32): (32, 40, 3), (True, 48): (64, 80, 3)}
    assert DataConfig().reduced_decode is False  # the default keeps every decode exact
