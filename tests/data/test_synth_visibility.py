"""Visibility labels (region areas, per-joint occlusion), the cap-brim rig and per-sequence looks."""

import dataclasses
import importlib
import json
import os
import shutil

import numpy as np
import pytest

from egohmr_jax import raster
from egohmr_jax.camera import EquidistantCamera, camera_to_dict, egopw_camera
from egohmr_jax.data.synthetic import RenderConfig, SynthConfig, SyntheticDataError, SyntheticSource, generate
from egohmr_jax.data.synthetic import labels as synth_labels
from egohmr_jax.smpl.skeletons import MO2CAP2_JOINT_NAMES, SMPL_TO_MO2CAP2

gen = importlib.import_module("egohmr_jax.data.synthetic.generate")

SMALL = SynthConfig(
    seed=3, subjects_train=1, subjects_val=1, subjects_test=2, frames_train=4, frames_val=0,
    frames_test=12, frame_size=64, seq_len=3, render=RenderConfig(supersample=2),
)  # fmt: skip


@pytest.fixture(scope="module")
def model():
    return synth_labels.default_model()


@pytest.fixture(scope="module")
def small(tmp_path_factory, model):
    out = tmp_path_factory.mktemp("vis") / "set"
    generate(SMALL, out, progress=False, workers=1, model=model)
    return out


def _labels(root, split):
    with np.load(os.path.join(root, split, "labels.npz")) as z:
        return {k: z[k] for k in z.files}


# ---- a constructed scene: one knee behind a torso plate, one in plain view -------------------


def _quad(x0, x1, y0, y1, z):
    """Two triangles of an axis-aligned rectangle at depth z (both windings: no culling)."""
    v = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], np.float64)
    return v, np.array([[0, 1, 2], [0, 2, 3]])


def _scene(with_torso: bool):
    parts = [(_quad(-0.20, -0.10, -0.05, 0.05, 1.45), 5), (_quad(0.10, 0.20, -0.05, 0.05, 1.45), 4)]  # shins
    if with_torso:
        parts.append((_quad(-0.35, 0.0, -0.25, 0.25, 1.0), 3))  # spine1, in front of the right knee
    verts, faces, face_joint = [], [], []
    for (v, f), joint in parts:
        faces.append(f + sum(len(x) for x in verts))
        verts.append(v)
        face_joint += [joint] * len(f)
    return np.concatenate(verts), np.concatenate(faces), np.array(face_joint)


def _joints():
    joints = np.tile([0.0, 0.0, -1.0], (15, 1))  # behind the camera: outside the image circle
    joints[MO2CAP2_JOINT_NAMES.index("right_knee")] = [-0.15, 0.0, 1.5]
    joints[MO2CAP2_JOINT_NAMES.index("left_knee")] = [0.15, 0.0, 1.5]
    return joints


@pytest.mark.parametrize("with_torso", [True, False])
def test_a_joint_behind_another_body_part_is_hidden(with_torso):
    cam = EquidistantCamera(96, 96, 30.0, 47.5, 47.5, fov_deg=180.0)
    verts, faces, face_joint = _scene(with_torso)
    frag = raster.rasterize(cam, verts, faces, cull_backfaces=False)
    visible = synth_labels.joint_visibility(frag, cam, _joints(), face_joint)
    expect = np.zeros(15, bool)
    expect[MO2CAP2_JOINT_NAMES.index("left_knee")] = True  # in plain view, its own shin in front
    expect[MO2CAP2_JOINT_NAMES.index("right_knee")] = not with_torso  # behind the torso plate
    np.testing.assert_array_equal(visible, expect)


def test_own_limbs_and_regions_cover_the_drawn_body(model):
    own = synth_labels.own_limb_table()
    knee = MO2CAP2_JOINT_NAMES.index("left_knee")
    assert set(np.flatnonzero(own[knee])) == {4, 1, 7}  # shin, thigh, foot
    assert own[np.arange(15), list(SMPL_TO_MO2CAP2)].all()
    table = synth_labels.joint_region_index()
    assert (table >= 0).sum() == 23 and table[15] == -1  # every bone but the head's
    assert [synth_labels.BODY_REGIONS[table[j]] for j in (0, 16, 1, 10)] == ["torso", "arms", "thighs", "shins_feet"]
    face_joint = synth_labels.face_joints(model, model.faces)
    assert face_joint.shape == (np.asarray(model.faces).shape[0],)


# ---- labels of a generated set ---------------------------------------------------------------


def test_region_areas_sum_to_the_body_coverage(small, model):
    lab = _labels(small, "test")
    area = lab["region_area"]
    assert area.shape == (12, len(synth_labels.BODY_REGIONS)) and area.dtype == np.float32
    assert (area >= 0).all() and (area <= 1).all() and (area.sum(1) > 0.02).all()
    # Independently: z-buffer the same meshes and count covered pixels in the image circle.
    _, jobs = synth_labels.build_split(SMALL, "test", model)
    big = synth_labels.frame_camera(SMALL).resize(SMALL.render.supersample)
    circle = raster.image_circle_mask(big)
    faces = np.asarray(model.faces)
    drawn = faces[~np.isin(synth_labels.vertex_regions(model)[faces], [15]).any(1)]
    for job in jobs[:4]:
        verts = (job["vertices_world"].astype(np.float64) - job["camera_position"]) @ job["world_from_camera"]
        frag = raster.rasterize(big, verts, drawn)
        coverage = (frag.mask & circle).sum() / circle.sum()
        np.testing.assert_allclose(area[job["index"]].sum(), coverage, atol=1e-6)
    # The no-pixels path of bin/rig_visibility.py gives the generator's labels.
    measured = gen.measure_visibility(SMALL, "test", model=model, progress=False)
    np.testing.assert_array_equal(measured["region_area"], area)
    np.testing.assert_array_equal(measured["visible"], lab["visible"])


def test_meta_json_summarises_the_labels(small):
    meta = json.loads((small / "meta.json").read_text())
    vis = meta["visibility"]
    assert list(vis["regions"]) == list(synth_labels.BODY_REGIONS)
    for split in ("train", "test"):
        lab = _labels(small, split)
        summary = vis["splits"][split]
        assert summary == json.loads(json.dumps(gen.visibility_summary(lab)))
        for j, name in enumerate(MO2CAP2_JOINT_NAMES):
            assert summary["all"]["joint_visible"][name] == pytest.approx(lab["visible"][:, j].mean())
        for r, name in enumerate(synth_labels.BODY_REGIONS):
            assert summary["all"]["region_area"][name] == pytest.approx(lab["region_area"][:, r].mean())
        for action, s in summary["actions"].items():
            rows = lab["action"] == synth_labels.ACTIONS.index(action)
            assert s["frames"] == rows.sum()
            assert s["legs_area"] == pytest.approx(lab["region_area"][rows][:, 2:].sum(1).mean())
    # Most joints of a body seen from its own head are in view; the neck always is.
    test = _labels(small, "test")["visible"]
    assert test[:, 0].all() and 0.3 < test.mean() < 1.0


def test_source_records_carry_visibility_and_reject_bad_areas(small, tmp_path):
    src = SyntheticSource(small, "test")
    np.testing.assert_array_equal(src[2]["visible"], _labels(small, "test")["visible"][2])
    root = tmp_path / "copy"
    shutil.copytree(small, root)
    lab = _labels(root, "test")
    lab["region_area"] = np.full_like(lab["region_area"], 0.5)
    np.savez(root / "test" / "labels.npz", **lab)
    with pytest.raises(SyntheticDataError, match="key 'region_area'"):
        SyntheticSource(root, "test")
    lab["region_area"] = _labels(small, "test")["region_area"]
    lab["visible"] = lab["visible"].astype(np.int32)
    np.savez(root / "test" / "labels.npz", **lab)
    with pytest.raises(SyntheticDataError, match="key 'visible': expected dtype bool"):
        SyntheticSource(root, "test")


def test_contact_sheet_draws_hidden_joints_hollow():
    cam = EquidistantCamera(64, 64, 20.0, 31.5, 31.5, fov_deg=180.0)
    joints = np.tile([0.0, 0.0, 1.0], (15, 1))
    dark = np.zeros((64, 64, 3), np.uint8)
    filled = gen.draw_skeleton(dark, cam, joints, visible=np.ones(15, bool))
    hollow = gen.draw_skeleton(dark, cam, joints, visible=np.zeros(15, bool))
    assert tuple(filled[32, 32]) != tuple(hollow[32, 32])
    assert hollow[32, 32].max() < 60 and filled[32, 32, 0] > 200  # a ring leaves its centre dark


# ---- the rig -------------------------------------------------------------------------------


def test_the_default_sensor_is_the_packaged_egopw_calibration():
    cam = synth_labels.full_camera(SynthConfig())
    assert camera_to_dict(cam) == camera_to_dict(egopw_camera())
    docs = os.path.join(os.path.dirname(__file__), "..", "..", "docs", "calibrations", "ocam_egopw.json")
    with open(docs) as f:
        assert camera_to_dict(egopw_camera()) == camera_to_dict(type(cam).from_egopw_dict(json.load(f)))


OLD_RIG = {"rig_offset_m": (0.0, 0.10, 0.19), "rig_pitch_deg": (75.0, 100.0), "neck_flexion_deg": (-5.0, 15.0)}


def test_the_cap_brim_rig_sees_more_legs_than_the_old_one(model):
    """Paired on the same subjects and motions: the defaults (a bowed head, the lens on a cap
    brim) show more of the legs than the rig of generator 1.x, with the torso at the top."""
    cfg = dataclasses.replace(SMALL, frames_train=0, frames_test=40, seq_len=5, subjects_test=4)
    new = gen.measure_visibility(cfg, "test", model=model, progress=False)
    old = gen.measure_visibility(dataclasses.replace(cfg, **OLD_RIG), "test", model=model, progress=False)
    legs = {name: lab["region_area"][:, 2:].sum(1).mean() for name, lab in (("new", new), ("old", old))}
    assert legs["new"] > 1.05 * legs["old"], legs
    cam = synth_labels.frame_camera(cfg)
    neck = cam.project(new["gt_joints"][:, 0].astype(np.float64))
    assert np.median((cam.cy - neck[:, 1]) / cam.image_circle_radius) > 0.4  # torso in the upper part


# ---- appearance per sequence ------------------------------------------------------------------


def test_two_sequences_of_one_subject_look_different():
    plan = synth_labels.sequence_plan(SMALL, "test")
    by_subject = {}
    for seq, subject, _, _ in plan:
        by_subject.setdefault(subject, []).append(seq)
    subject, seqs = next((s, q) for s, q in by_subject.items() if len(q) >= 2)
    a, b = (synth_labels.sequence_appearance(SMALL, "test", q) for q in seqs[:2])
    assert not np.allclose(a.palette["shirt"], b.palette["shirt"])
    assert not np.allclose(a.palette["skin"], b.palette["skin"])
    la, lb = (synth_labels.sequence_scene(SMALL, "test", q) for q in seqs[:2])
    assert not np.allclose(la.light_dir_world, lb.light_dir_world) and la.ambient != lb.ambient
    # Deterministic: the same sequence looks the same every time.
    again = synth_labels.sequence_appearance(SMALL, "test", seqs[0])
    np.testing.assert_array_equal(again.palette["shirt"], a.palette["shirt"])
    # The body shape and the rig stay the subject's own.
    first, second = synth_labels.make_subject(SMALL, subject), synth_labels.make_subject(SMALL, subject)
    assert first.rig == second.rig and np.array_equal(first.betas, second.betas)
