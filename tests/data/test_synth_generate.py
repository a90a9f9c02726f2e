"""End to end: generate a tiny synthetic benchmark, check labels, determinism, splits, reader."""

import dataclasses
import importlib
import json
import math
import os
import shutil

import jax
import numpy as np
import pytest

from egohmr_jax import smpl
from egohmr_jax.camera import camera_from_dict
from egohmr_jax.config import from_dict, to_dict
from egohmr_jax.data.synthetic import ACTIONS, RenderConfig, SynthConfig, SyntheticDataError, SyntheticSource, generate
from egohmr_jax.data.synthetic import labels as synth_labels

gen = importlib.import_module("egohmr_jax.data.synthetic.generate")

TINY = SynthConfig(
    seed=7, subjects_train=2, subjects_val=1, subjects_test=2, frames_train=6, frames_val=2,
    frames_test=4, frame_size=64, seq_len=2, render=RenderConfig(supersample=1),
)  # fmt: skip


@pytest.fixture(scope="module")
def model():
    return synth_labels.default_model()


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, model):
    out = tmp_path_factory.mktemp("synth") / "a"
    generate(TINY, out, progress=False, workers=1, model=model)
    return out


def _labels(root, split):
    with np.load(os.path.join(root, split, "labels.npz")) as z:
        return {k: z[k] for k in z.files}


def test_layout_and_meta(tiny):
    meta = json.loads((tiny / "meta.json").read_text())
    assert meta["generator_version"] == gen.GENERATOR_VERSION and meta["seed"] == 7
    assert meta["actions"] == list(ACTIONS)
    assert meta["noise"] == {"rot_noise_deg": TINY.rot_noise_deg, "betas_noise": TINY.betas_noise, "outlier_fraction": TINY.outlier_fraction, "outlier_rot_deg": TINY.outlier_rot_deg}
    assert from_dict(SynthConfig, meta["config"]) == TINY
    cam = camera_from_dict(meta["camera"])
    assert (cam.width, cam.height) == (64, 64)
    for split, n in (("train", 6), ("val", 2), ("test", 4)):
        assert meta["splits"][split]["frames"] == n
        assert sorted(os.listdir(tiny / split / "images")) == [f"{i:06d}.jpg" for i in range(n)]
        lab = _labels(tiny, split)
        for key, (shape, dtype) in {**synth_labels.LABEL_KEYS, **synth_labels.VISIBILITY_KEYS}.items():
            assert lab[key].shape == (n,) + shape and lab[key].dtype == dtype, key
    assert (tiny / "contact_sheet.png").stat().st_size > 1000


def test_ground_truth_is_smpl_forward_in_the_camera_frame(tiny, model):
    cam = camera_from_dict(json.loads((tiny / "meta.json").read_text())["camera"])
    both = [_labels(tiny, split) for split in ("train", "test")]
    for lab in [{k: np.concatenate([b[k] for b in both]) for k in both[0]}]:  # one jit shape
        pose = lab["gt_pose"]
        np.testing.assert_allclose(pose @ np.swapaxes(pose, -1, -2), np.broadcast_to(np.eye(3), pose.shape), atol=1e-5)
        out = jax.jit(smpl.forward)(model, lab["gt_betas"], pose[:, 1:], pose[:, 0], lab["gt_transl"])
        np.testing.assert_allclose(np.asarray(out.joints), lab["gt_joints24"], atol=2e-4)
        np.testing.assert_allclose(np.asarray(smpl.smpl_to_mo2cap2(out.joints)), lab["gt_joints"], atol=2e-4)
        # Egocentric geometry: the head joint sits just behind the lens, the feet are far in
        # front of it, and the body projects inside the image circle.
        head = np.linalg.norm(lab["gt_joints24"][:, 15], axis=-1)
        assert (head > 0.05).all() and (head < 0.3).all()
        feet = lab["gt_joints24"][:, [10, 11]]
        assert (feet[..., 2] > 0.8).all()
        assert cam.in_image_circle(cam.project(lab["gt_joints"][:, 7:].astype(np.float64))).mean() > 0.9


def test_subject_splits_are_disjoint(tiny):
    seen = {s: set(_labels(tiny, s)["subject"].tolist()) for s in ("train", "val", "test")}
    assert seen["train"] and seen["val"] and seen["test"]
    assert not (seen["train"] & seen["test"]) and not (seen["train"] & seen["val"]) and not (seen["val"] & seen["test"])
    for s in seen:
        assert seen[s] <= set(TINY.subjects(s))
    big = SynthConfig(subjects_train=8, subjects_val=1, subjects_test=2)
    ids = [set(big.subjects(s)) for s in ("train", "val", "test")]
    assert sum(map(len, ids)) == len(set().union(*ids)) == 11


def test_same_seed_same_dataset(tiny, tmp_path, model):
    again = tmp_path / "b"
    generate(TINY, again, progress=False, workers=1, model=model, contact_sheet=False)
    for split in ("train", "val", "test"):
        a, b = _labels(tiny, split), _labels(again, split)
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
        for name in os.listdir(tiny / split / "images"):
            assert (tiny / split / "images" / name).read_bytes() == (again / split / "images" / name).read_bytes()
    other = tmp_path / "c"
    generate(dataclasses.replace(TINY, seed=8, frames_val=0, frames_test=0), other, progress=False, workers=1, model=model, contact_sheet=False)
    assert np.abs(_labels(other, "train")["gt_joints"] - _labels(tiny, "train")["gt_joints"]).max() > 0.01


@pytest.mark.slow
def test_two_worker_processes_give_identical_frames(tiny, tmp_path, model):
    cfg = dataclasses.replace(TINY, frames_val=0, frames_test=0)
    out = tmp_path / "mp"
    generate(cfg, out, progress=False, workers=2, model=model, contact_sheet=False, min_frames_per_worker=0)
    for name in os.listdir(out / "train" / "images"):
        assert (out / "train" / "images" / name).read_bytes() == (tiny / "train" / "images" / name).read_bytes()


def test_weak_label_noise_matches_the_config():
    cfg = SynthConfig(rot_noise_deg=5.0, betas_noise=0.2, outlier_fraction=0.1, outlier_rot_deg=40.0)
    rng = np.random.default_rng(0)
    n = 3000
    gt = synth_labels._axis_angle(rng.normal(0, 0.5, (n, 24, 3)))
    betas = rng.normal(0, 1, (n, 10)).astype(np.float32)
    weak, weak_betas, outlier = synth_labels.weak_labels(cfg, gt, betas, np.random.default_rng(1))
    rel = np.swapaxes(gt, -1, -2) @ weak
    angle = np.degrees(np.arccos(np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1) / 2, -1, 1)))
    clean_rms = np.sqrt((angle[~outlier] ** 2).mean())
    assert abs(clean_rms - math.sqrt(3) * 5.0) < 0.03 * math.sqrt(3) * 5.0
    assert abs(outlier.mean() - 0.1) < 4 * math.sqrt(0.1 * 0.9 / n)
    assert np.median(angle[outlier]) > 20 and angle[outlier].max() < 40 + 6 * 5.0
    assert abs((weak_betas - betas).std() - 0.2) < 0.01
    none = dataclasses.replace(cfg, rot_noise_deg=0.0, betas_noise=0.0, outlier_fraction=0.0)
    w0, b0, o0 = synth_labels.weak_labels(none, gt, betas, np.random.default_rng(1))
    np.testing.assert_allclose(w0, gt, atol=1e-6)
    assert not o0.any() and np.array_equal(b0, betas)


def test_weak_labels_in_the_dataset_are_noisy_ground_truth(tiny):
    lab = _labels(tiny, "train")
    rel = np.swapaxes(lab["gt_pose"], -1, -2) @ lab["weak_pose"]
    angle = np.degrees(np.arccos(np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1) / 2, -1, 1)))
    clean = angle[~lab["weak_outlier"]]
    assert 0.2 * TINY.rot_noise_deg < clean.mean() < 3 * TINY.rot_noise_deg


def test_source_records_follow_the_contract(tiny):
    src = SyntheticSource(tiny, "train")
    assert len(src) == 6
    rec = src[3]
    expect = {
        "frame": ((64, 64, 3), np.uint8), "weak_pose": ((24, 3, 3), np.float32), "weak_betas": ((10,), np.float32),
        "has_weak": ((), np.bool_), "gt_joints": ((15, 3), np.float32), "has_gt": ((), np.bool_),
        "action": ((), np.int32), "subject": ((), np.int32), "index": ((), np.int64),
        "gt_pose": ((24, 3, 3), np.float32), "gt_betas": ((10,), np.float32), "visible": ((15,), np.bool_),
    }  # fmt: skip
    assert set(rec) == set(expect)
    for key, (shape, dtype) in expect.items():
        assert np.shape(rec[key]) == shape and np.asarray(rec[key]).dtype == dtype, key
    lab = _labels(tiny, "train")
    np.testing.assert_array_equal(rec["gt_joints"], lab["gt_joints"][3])
    assert rec["index"] == 3 and rec["has_gt"] and rec["has_weak"] and 0 <= rec["action"] < 10
    # A synthetic frame is an egocentric fisheye picture: black corners, content inside.
    assert rec["frame"][0, 0].max() < 10 and rec["frame"][28:36, 28:36].mean() > 20
    with pytest.raises(IndexError):
        src[6]


def _copy(tiny, tmp_path):
    dst = tmp_path / "copy"
    shutil.copytree(tiny, dst)
    return dst


def _rewrite_labels(root, split, **changes):
    path = root / split / "labels.npz"
    lab = _labels(root, split)
    for k, v in changes.items():
        if v is None:
            lab.pop(k)
        else:
            lab[k] = v
    np.savez(path, **lab)
    return path


@pytest.mark.parametrize(
    "break_it, match",
    [
        (lambda r: (r / "meta.json").unlink(), "meta.json is missing"),
        (lambda r: (r / "meta.json").write_text("{oops"), "not valid JSON"),
        (lambda r: (r / "meta.json").write_text(json.dumps({"seed": 1})), "missing key 'generator_version'"),
        (lambda r: (r / "train" / "labels.npz").unlink(), "labels file is missing"),
        (lambda r: (r / "train" / "labels.npz").write_bytes(b"not a zip"), "cannot read labels"),
        (lambda r: _rewrite_labels(r, "train", gt_joints=None), "missing key 'gt_joints'"),
        (lambda r: _rewrite_labels(r, "train", gt_joints=np.zeros((6, 14, 3), np.float32)), r"key 'gt_joints': expected shape \(N, 15, 3\)"),
        (lambda r: _rewrite_labels(r, "train", weak_betas=np.zeros((6, 10), np.float64)), "key 'weak_betas': expected dtype float32"),
        (lambda r: _rewrite_labels(r, "train", weak_pose=np.full((6, 24, 3, 3), np.nan, np.float32)), "key 'weak_pose': non-finite"),
        (lambda r: _rewrite_labels(r, "train", action=np.full(6, 12, np.int32)), "key 'action'"),
        (lambda r: _rewrite_labels(r, "train", subject=np.full(6, 9, np.int32)), "key 'subject'"),
    ],
)
def test_source_bad_inputs_name_file_and_key(tiny, tmp_path, break_it, match):
    root = _copy(tiny, tmp_path)
    break_it(root)
    with pytest.raises(SyntheticDataError, match=match) as err:
        SyntheticSource(root, "train")
    assert str(root) in str(err.value)


def test_source_bad_version_split_and_images(tiny, tmp_path):
    root = _copy(tiny, tmp_path)
    meta = json.loads((root / "meta.json").read_text())
    with pytest.raises(SyntheticDataError, match="unknown split 'dev'"):
        SyntheticSource(root, "dev")
    (root / "meta.json").write_text(json.dumps({**meta, "generator_version": "0.3"}))
    with pytest.raises(SyntheticDataError, match="generator_version"):
        SyntheticSource(root, "train")
    (root / "meta.json").write_text(json.dumps(meta))
    src = SyntheticSource(root, "train")
    os.remove(src.image_path(1))
    with pytest.raises(SyntheticDataError, match="000001.jpg: image file is missing"):
        src[1]
    with open(src.image_path(2), "wb") as f:
        f.write(b"\x00garbage")
    with pytest.raises(SyntheticDataError, match="000002.jpg: image file is corrupt"):
        src[2]


def test_config_validation():
    with pytest.raises(ValueError, match="unknown key 'frames'"):
        from_dict(SynthConfig, {"frames": 3})
    with pytest.raises(ValueError, match="unknown key 'render.blurr'"):
        from_dict(SynthConfig, {"render": {"blurr": 1}})
    with pytest.raises(ValueError, match="outlier_fraction"):
        SynthConfig(outlier_fraction=1.5)
    with pytest.raises(ValueError, match="subjects_test"):
        SynthConfig(subjects_test=0)
    assert from_dict(SynthConfig, to_dict(SynthConfig())) == SynthConfig()
