"""Tests for egohmr_jax/predict.py and `egohmr predict` / `egohmr export`: where bodies are
placed, the frame's camera, the files written per sequence (on the tiny untrained run of
tests/test_bundle.py) and the errors for bad inputs. The trained model runs in the demo test
(tests/test_cli.py)."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import trimesh
from test_bundle import FRAME, make_tiny_run

import egohmr_jax
from egohmr_jax import cli, export, predict
from egohmr_jax.camera import EquidistantCamera, OcamCamera, camera_to_dict, default_egocentric_ocam
from egohmr_jax.config import DataConfig
from egohmr_jax.frames import read_video
from egohmr_jax.video import VideoWriter
from egohmr_jax.video import read_video as read_video_frames

SIZE = 96


@pytest.fixture
def camera():
    return EquidistantCamera(SIZE, SIZE, f=SIZE / np.radians(190.0), cx=(SIZE - 1) / 2, cy=(SIZE - 1) / 2)


def _cfg(tmp_path, **data):
    return SimpleNamespace(data=DataConfig(**{"dataset": "synthetic", "root": str(tmp_path), **data}))


def test_neck_anchor_from_synthetic_labels(tmp_path):
    (tmp_path / "train").mkdir()
    joints = np.zeros((5, 15, 3), np.float32)
    joints[:, 0] = [[0.01 * i, -0.15, 0.2] for i in range(5)]
    np.savez(tmp_path / "train" / "labels.npz", gt_joints=joints)
    np.testing.assert_allclose(predict.neck_anchor(_cfg(tmp_path)), [0.02, -0.15, 0.2], atol=1e-6)
    # Nothing to measure: the documented default.
    empty = tmp_path / "empty"
    empty.mkdir()
    np.testing.assert_allclose(predict.neck_anchor(_cfg(empty, dataset="egopw")), predict.DEFAULT_NECK_IN_CAMERA)


def test_camera_for_reads_meta_calibration_and_fits_the_frame(tmp_path, camera):
    (tmp_path / "meta.json").write_text(json.dumps({"camera": camera_to_dict(camera)}))
    cfg = _cfg(tmp_path)
    assert predict.camera_for(cfg, (SIZE, SIZE, 3)) == camera
    doubled = predict.camera_for(cfg, (2 * SIZE, 2 * SIZE, 3))  # same lens, larger frame
    point = np.array([0.1, -0.05, 0.5])
    np.testing.assert_allclose(doubled.project(point), 2 * camera.project(point) + 0.5, atol=1e-6)
    # An EgoPW calibration file wins over the meta; a full 1280x1024 lens fits its centre square.
    calibration = tmp_path / "calib.json"
    default_egocentric_ocam().to_json(calibration)
    ocam = predict.camera_for(_cfg(tmp_path, calibration=str(calibration)), (1024, 1024, 3))
    assert isinstance(ocam, OcamCamera) and (ocam.width, ocam.height) == (1024, 1024)
    with pytest.raises(ValueError, match="pass the frame's own calibration"):
        predict.camera_for(_cfg(tmp_path, calibration=str(calibration)), (300, 200, 3))
    broken = tmp_path / "broken.json"
    broken.write_text("{not json")
    with pytest.raises(ValueError, match="broken.json"):
        predict.camera_for(cfg, (SIZE, SIZE, 3), broken)


def _frames(folder: Path, names) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for i, name in enumerate(names):
        export.write_png(folder / name, np.full((32, 32, 3), i, np.uint8))


def test_expand_images_natural_order_and_errors(tmp_path):
    _frames(tmp_path / "seq", ["img_10.png", "img_2.jpg", "img_1.PNG"])
    (tmp_path / "seq" / "notes.txt").write_text("not an image")
    single = tmp_path / "single.png"
    export.write_png(single, np.zeros((4, 4, 3), np.uint8))
    found = predict.expand_images([tmp_path / "seq", single])
    assert [p.name for p in found] == ["img_1.PNG", "img_2.jpg", "img_10.png", "single.png"]
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="no images"):
        predict.expand_images([tmp_path / "empty"])
    with pytest.raises(FileNotFoundError, match="nope.jpg"):
        predict.expand_images([tmp_path / "nope.jpg"])


def test_output_stems_are_unique():
    assert predict.output_stems([Path("a/x.png"), Path("a/y.png")]) == ["x", "y"]
    assert predict.output_stems([Path("a/x.png"), Path("b/x.png")]) == ["000000_x", "000001_x"]


def _clip(path: Path, count: int, fps: float = 10.0) -> Path:
    with VideoWriter(path, fps=fps) as video:
        for i in range(count):
            video.write(np.random.default_rng(i).integers(0, 256, (FRAME, FRAME, 3), dtype=np.uint8))
    return path


@pytest.mark.slow
def test_predict_command_writes_every_format_and_names_bad_inputs(tmp_path, capsys):
    run = make_tiny_run(tmp_path / "model")
    clip = _clip(tmp_path / "walk.mp4", 9)
    folder = tmp_path / "stills"
    folder.mkdir()
    for name in ("s_1.png", "s_3.png", "s_2.png"):
        export.write_png(folder / name, np.random.default_rng(len(name)).integers(0, 256, (FRAME, FRAME, 3), np.uint8))
    (folder / "s_3.png").write_bytes(b"broken")
    out = tmp_path / "out"
    code = cli.main(["predict", str(run), str(clip), str(folder), str(tmp_path / "gone.mp4"), "--out", str(out),
                     "--every", "2", "--samples", "2", "--batch-size", "3", "--quiet",
                     "--formats", "npz,amass,mp4,png,obj,ply,glb,json"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "gone.mp4" in captured.err and "s_3.png" in captured.err
    assert "1 frame(s) skipped" in captured.out and "1 input(s) skipped" in captured.out

    arrays = np.load(out / "walk" / "predictions.npz")
    assert list(arrays["frame_indices"]) == [0, 2, 4, 6, 8]
    assert list(arrays["frame_names"]) == ["000000", "000002", "000004", "000006", "000008"]
    np.testing.assert_allclose(arrays["timestamps"], [0.0, 0.2, 0.4, 0.6, 0.8])
    assert float(arrays["fps"]) == pytest.approx(5.0) and not bool(arrays["smoothed"])
    assert arrays["sample_joints"].shape == (5, 2, 15, 3) and arrays["rotmat"].shape == (5, 24, 3, 3)
    # The file holds what load_predictor(...).predict returns for the same frames.
    decoded = [rgb for index, rgb in read_video(clip, every=2)]
    expected = egohmr_jax.load_predictor(run, num_samples=2).predict(decoded, frame_indices=[0, 2, 4, 6, 8])
    for key in predict.ARRAY_KEYS:
        np.testing.assert_allclose(arrays[key], expected[key], atol=1e-5, err_msg=key)

    amass = np.load(out / "walk" / "amass.npz")
    assert amass["poses"].shape == (5, 72) and amass["trans"].shape == (5, 3) and amass["betas"].shape == (10,)
    assert str(amass["gender"]) == "neutral" and float(amass["mocap_framerate"]) == pytest.approx(5.0)
    np.testing.assert_allclose(amass["poses"], expected["axis_angle"].reshape(5, 72), atol=1e-5)
    np.testing.assert_allclose(amass["trans"], expected["transl"], atol=1e-5)

    assert len(read_video_frames(out / "walk" / "overlay.mp4")) == 5
    for kind in ("obj", "ply", "glb"):
        assert len(list((out / "walk" / "meshes").glob(f"*.{kind}"))) == 5
    mesh = trimesh.load(out / "walk" / "meshes" / "000004.glb", force="mesh", process=False)
    predictor = egohmr_jax.load_predictor(run)
    assert len(mesh.faces) == len(predictor.faces)
    # --every 2 of s_1, s_2, s_3 picks s_1 and s_3, and s_3 does not decode.
    assert sorted(p.name for p in (out / "stills" / "overlays").iterdir()) == ["s_1.png"]
    record = json.loads((out / "stills" / "joints" / "s_1.json").read_text())
    assert len(record["joints"]) == 15 and record["samples"]["num_samples"] == 2


def test_predict_smooth_and_export_then_predict_from_the_bundle(tmp_path, capsys):
    run = make_tiny_run(tmp_path / "model")
    clip = _clip(tmp_path / "walk.mp4", 6)
    bundle_dir = tmp_path / "bundle"
    assert cli.main(["export", str(run), str(bundle_dir)]) == 0
    assert "bundle written" in capsys.readouterr().out
    for name, extra in (("plain", []), ("smooth", ["--smooth"])):
        code = cli.main(["predict", str(bundle_dir), str(clip), "--out", str(tmp_path / name), "--quiet",
                         "--formats", "npz", *extra])
        assert code == 0, capsys.readouterr().err
    plain = np.load(tmp_path / "plain" / "walk" / "predictions.npz")
    smooth = np.load(tmp_path / "smooth" / "walk" / "predictions.npz")
    assert bool(smooth["smoothed"]) and not bool(plain["smoothed"])
    np.testing.assert_allclose(smooth["rotmat"][0], plain["rotmat"][0], atol=1e-5)  # frame 0 kept
    assert not np.allclose(smooth["rotmat"][1:], plain["rotmat"][1:], atol=1e-4)
    rotmat = smooth["rotmat"].astype(np.float64)
    np.testing.assert_allclose(np.swapaxes(rotmat, -1, -2) @ rotmat, np.broadcast_to(np.eye(3), rotmat.shape), atol=1e-5)
    # Errors: every input unreadable, unknown format.
    code = cli.main(["predict", str(bundle_dir), str(tmp_path / "nope.mp4"), "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert code == 2 and "nope.mp4" in err.splitlines()[-1]
    code = cli.main(["predict", str(bundle_dir), str(clip), "--out", str(tmp_path / "x"), "--formats", "npz,gif"])
    assert code == 2 and "gif" in capsys.readouterr().err


pytestmark = pytest.mark.usefixtures("persistent_xla_cache")


def test_predict_camera_remaps_footage_into_the_model_lens(tmp_path, capsys):
    run = make_tiny_run(tmp_path / "model")
    clip = _clip(tmp_path / "walk.mp4", 2)
    # A narrower lens than the model's 190 degrees: the frames are remapped, with a warning.
    narrow = EquidistantCamera(FRAME, FRAME, f=FRAME / np.radians(120.0), cx=(FRAME - 1) / 2, cy=(FRAME - 1) / 2,
                               fov_deg=120.0)
    calibration = tmp_path / "narrow.json"
    calibration.write_text(json.dumps(camera_to_dict(narrow)))
    code = cli.main(["predict", str(run), str(clip), "--out", str(tmp_path / "out"), "--quiet",
                     "--camera", str(calibration), "--formats", "npz,png"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    warnings = [line for line in captured.err.splitlines() if "warning" in line]
    assert len(warnings) == 1 and "narrow.json" in warnings[0] and "deg" in warnings[0]
    assert np.load(tmp_path / "out" / "walk" / "predictions.npz")["joints"].shape == (2, 15, 3)
