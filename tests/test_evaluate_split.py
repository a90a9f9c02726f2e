"""Evaluation by body part, by visibility, 3D PCK and whether the samples' spread predicts
the error: on constructed predictions whose errors are known by hand."""

import dataclasses
import json

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from egohmr_jax import evaluate as ev
from egohmr_jax import metrics
from egohmr_jax.camera import camera_to_dict
from egohmr_jax.config import SynthConfig
from egohmr_jax.data import InMemorySource
from egohmr_jax.data.records import ACTIONS
from egohmr_jax.data.synthetic import SyntheticSource
from egohmr_jax.data.synthetic import labels as synth_labels
from egohmr_jax.data.synthetic.generate import GENERATOR_VERSION
from egohmr_jax.nets.egohmr import LOWER_BODY_JOINTS
from egohmr_jax.reports import report_markdown
from egohmr_jax.smpl.skeletons import MO2CAP2_JOINT_NAMES, SMPL_TO_MO2CAP2

pytestmark = pytest.mark.usefixtures("persistent_xla_cache")

LOWER = list(ev.LOWER_BODY_INDICES)
UPPER = list(ev.UPPER_BODY_INDICES)
NAMES = list(MO2CAP2_JOINT_NAMES)


def _skeleton(seed=5):
    """A generic 15-joint skeleton, metres (full-rank, so its alignment is unique)."""
    return (0.3 * np.random.default_rng(seed).normal(size=(15, 3))).astype(np.float32)


def _collapse_legs(joints):
    """Every lower-body joint moved to the lower body's centroid. The whole-body similarity
    alignment of that prediction is the identity (its centroid is unchanged and its
    cross-covariance with the truth is the truth's minus the legs' scatter, symmetric
    positive definite, which also keeps the scale at 1), so the upper body's PA error stays
    exactly 0 and lower joint j's is |g_j - centroid|."""
    joints = jnp.asarray(joints)
    legs = joints[..., LOWER, :]
    return joints.at[..., LOWER, :].set(jnp.broadcast_to(legs.mean(-2, keepdims=True), legs.shape))


def _leg_distances(gt):
    """(..., 8): |g_j - lower centroid| for the lower joints: the collapsed legs' errors."""
    legs = np.asarray(gt, np.float64)[..., LOWER, :]
    return np.linalg.norm(legs - legs.mean(-2, keepdims=True), axis=-1)


def test_lower_body_is_the_mo2cap2_joints_of_the_blended_smpl_joints():
    assert [NAMES[i] for i in LOWER] == ["right_hip", "right_knee", "right_ankle", "right_foot",
                                         "left_hip", "left_knee", "left_ankle", "left_foot"]
    assert [NAMES[i] for i in UPPER] == ["neck", "right_shoulder", "right_elbow", "right_wrist",
                                         "left_shoulder", "left_elbow", "left_wrist"]
    assert all(SMPL_TO_MO2CAP2[i] in LOWER_BODY_JOINTS for i in LOWER)
    assert not any(SMPL_TO_MO2CAP2[i] in LOWER_BODY_JOINTS for i in UPPER)


def test_part_figures_are_the_means_of_the_pa_joint_columns():
    rng = np.random.default_rng(0)
    k, b = 4, 3
    gt = rng.normal(size=(b, 15, 3)).astype(np.float32)
    samples = (gt + 0.2 * rng.normal(size=(k, b, 15, 3))).astype(np.float32)
    out = jax.device_get(ev.frame_errors(jnp.asarray(samples), jnp.asarray(gt), 0.25))
    hips = list(ev.HIP_INDICES)
    centre = lambda x: x - x[..., hips, :].mean(-2, keepdims=True)  # noqa: E731
    s, g = centre(samples), centre(gt)
    per_sample = np.stack([np.asarray(metrics.pa_joint_errors(s[i], g)) for i in range(k)])
    of_mean = np.asarray(metrics.pa_joint_errors(s.mean(0), g))
    for part, idx in (("lower", LOWER), ("upper", UPPER)):
        np.testing.assert_allclose(out[f"pa_{part}/mean_of_samples"],
                                   out["pa_joint"][:, idx].mean(-1), rtol=1e-5)
        np.testing.assert_allclose(out[f"pa_{part}/sample_mean"], of_mean[:, idx].mean(-1),
                                   rtol=1e-5)
        np.testing.assert_allclose(out[f"pa_{part}/best_of_k"],
                                   per_sample[..., idx].mean(-1).min(0), rtol=1e-5)
    # 8 lower and 7 upper joints weight the whole-body mean.
    np.testing.assert_allclose(
        (8 * out["pa_lower/mean_of_samples"] + 7 * out["pa_upper/mean_of_samples"]) / 15,
        out["pa/mean_of_samples"], rtol=1e-5)
    # PCK: strictly below 0.25 after the same alignment, per sample, then averaged.
    np.testing.assert_allclose(out["pck/mean_of_samples"],
                               100 * (per_sample < 0.25).mean(axis=(0, 2)), rtol=1e-5)
    np.testing.assert_allclose(out["pck/best_of_k"], 100 * (per_sample < 0.25).mean(2).max(0),
                               rtol=1e-5)
    np.testing.assert_allclose(out["pck/sample_mean"], 100 * (of_mean < 0.25).mean(-1), rtol=1e-5)
    np.testing.assert_allclose(out["pck_joint"].mean(-1), out["pck/mean_of_samples"], rtol=1e-5)
    auc = np.mean([(per_sample < t).mean(axis=(0, 2)) for t in ev.AUC_THRESHOLDS_M], axis=0)
    np.testing.assert_allclose(out["pck_auc/mean_of_samples"], 100 * auc, rtol=1e-5)


def test_only_wrong_legs_move_only_the_lower_body_figure():
    gt = np.stack([_skeleton(seed) for seed in range(4)])
    right = jax.device_get(ev.frame_errors(jnp.asarray(gt)[None], jnp.asarray(gt)))
    legs = jax.device_get(ev.frame_errors(_collapse_legs(gt)[None], jnp.asarray(gt)))
    for key in ("pa_upper/mean_of_samples", "pa_upper/sample_mean", "pa_upper/best_of_k"):
        np.testing.assert_allclose(right[key], 0, atol=1e-5)
        np.testing.assert_allclose(legs[key], 0, atol=1e-5)
    np.testing.assert_allclose(legs["pa_joint"][:, UPPER], 0, atol=1e-5)
    expected = _leg_distances(gt).mean(-1)
    assert expected.min() > 0.05
    np.testing.assert_allclose(right["pa_lower/mean_of_samples"], 0, atol=1e-5)
    np.testing.assert_allclose(legs["pa_lower/mean_of_samples"], expected, rtol=1e-4)
    np.testing.assert_allclose(legs["pa/mean_of_samples"], expected * 8 / 15, rtol=1e-4)


# ------------------------------------------------------------------ through the loader

def _records(scales, visible=None):
    """Frames whose ground truth is the one skeleton scaled by scales[f] (metres)."""
    base = _skeleton()
    out = []
    for f, scale in enumerate(scales):
        record = {"frame": np.zeros((40, 48, 3), np.uint8),
                  "weak_pose": np.broadcast_to(np.eye(3, dtype=np.float32), (24, 3, 3)).copy(),
                  "weak_betas": np.zeros(10, np.float32), "has_weak": np.bool_(True),
                  "gt_joints": (scale * base).astype(np.float32), "has_gt": np.bool_(True),
                  "action": np.int32(f % 3), "subject": np.int32(0), "index": np.int64(f)}
        if visible is not None:
            record["visible"] = np.asarray(visible[f], bool)
        out.append(record)
    return out


def _legs_predictor(num_samples):
    def predict(batch, key):
        del key
        wrong = _collapse_legs(batch["gt_joints"])
        return jnp.broadcast_to(wrong, (num_samples,) + wrong.shape)
    return predict


def _score(cfg, source, predict, num_samples):
    return ev._score_source(cfg, source, predict, batch_size=4, num_samples=num_samples,
                            max_frames=None, seed=0, progress=False, desc="test")


SCALES = 1.0 + 0.1 * np.arange(10)


def _visibility_pattern():
    visible = np.random.default_rng(1).random((len(SCALES), 15)) < 0.6
    visible[:, NAMES.index("neck")] = True             # never hidden: an empty "hidden"
    visible[:, NAMES.index("left_foot")] = False       # never visible: an empty "visible"
    visible[:3, NAMES.index("right_knee")] = True
    visible[3:, NAMES.index("right_knee")] = False
    return visible


def test_visibility_split_means_and_counts(tiny_cfg):
    cfg = tiny_cfg()
    visible = _visibility_pattern()
    report = _score(cfg, InMemorySource(_records(SCALES, visible)), _legs_predictor(2), 2)
    vis = report["visibility"]
    assert vis["recorded"] is True
    radius = 1000 * _leg_distances(_skeleton())       # mm, lower joint errors at scale 1
    for j, name in enumerate(NAMES):
        row = vis["per_joint"][name]
        assert row["visible"]["count"] == int(visible[:, j].sum())
        assert row["hidden"]["count"] == int((~visible[:, j]).sum())
        per_frame = radius[LOWER.index(j)] * SCALES if j in LOWER else np.zeros(len(SCALES))
        for label, sel in (("visible", visible[:, j]), ("hidden", ~visible[:, j])):
            if sel.any():
                assert row[label]["pa_mpjpe_mm"] == pytest.approx(per_frame[sel].mean(), abs=1e-2)
            else:
                assert row[label]["pa_mpjpe_mm"] is None
    knee = vis["per_joint"]["right_knee"]
    r_knee = radius[LOWER.index(NAMES.index("right_knee"))]
    assert knee["visible"]["pa_mpjpe_mm"] == pytest.approx(r_knee * SCALES[:3].mean(), abs=1e-2)
    assert knee["hidden"]["pa_mpjpe_mm"] == pytest.approx(r_knee * SCALES[3:].mean(), abs=1e-2)
    errors = np.zeros((len(SCALES), 15))
    errors[:, LOWER] = radius[None] * SCALES[:, None]
    assert vis["all_joints"]["visible"]["count"] == int(visible.sum())
    assert vis["all_joints"]["visible"]["pa_mpjpe_mm"] == pytest.approx(errors[visible].mean(), abs=1e-2)
    assert vis["all_joints"]["hidden"]["pa_mpjpe_mm"] == pytest.approx(errors[~visible].mean(), abs=1e-2)
    # The lower / upper figures of the same report.
    assert report["body_parts"]["upper"]["pa_mpjpe_mm"] == pytest.approx(0, abs=1e-2)
    assert report["body_parts"]["lower"]["pa_mpjpe_mm"] == pytest.approx(errors[:, LOWER].mean(), abs=1e-2)
    assert report["body_parts"]["lower"]["joints"] == [NAMES[i] for i in LOWER]
    md = report_markdown({"name": "t", "split": "test", **report})
    assert "## Per joint by visibility" in md and "## Lower and upper body" in md
    assert f"| right_knee | 3 | {knee['visible']['pa_mpjpe_mm']:.1f} |" in md
    json.dumps(report)  # the report file is JSON


def test_a_source_without_visibility_says_so(tiny_cfg):
    report = _score(tiny_cfg(), InMemorySource(_records(SCALES[:5])), _legs_predictor(1), 1)
    assert report["visibility"] == {"recorded": False, "note": ev.NO_VISIBILITY_NOTE}
    assert ev.NO_VISIBILITY_NOTE == "visibility not recorded by this dataset"
    md = report_markdown({"name": "t", "split": "test", **report})
    assert "visibility not recorded by this dataset" in md
    # K = 1: no spread, so the uncertainty section says why it is empty.
    unc = report["uncertainty"]
    assert unc["spearman_frame"] is None and unc["tenths"] is None and "K = 1" in unc["note"]
    assert "K = 1" in md


def test_pck_in_the_report_at_a_hand_checked_threshold(tiny_cfg):
    cfg = tiny_cfg()
    radius = 1000 * _leg_distances(_skeleton())
    lower_errors = radius[None] * SCALES[:, None]                     # (10, 8) mm
    threshold = float(np.median(lower_errors))
    cfg = dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, pck_threshold_mm=threshold))
    report = _score(cfg, InMemorySource(_records(SCALES)), _legs_predictor(2), 2)
    within = np.ones((len(SCALES), 15), bool)                         # upper errors are 0
    within[:, LOWER] = lower_errors < threshold
    assert report["summary"]["pck_threshold_mm"] == threshold
    assert report["summary"]["pck"] == pytest.approx(100 * within.mean(), abs=1e-3)
    assert report["protocols"]["best_of_k"]["pck"] == pytest.approx(100 * within.mean(), abs=1e-3)
    for j, name in enumerate(NAMES):
        assert report["per_joint"][name]["pck"] == pytest.approx(100 * within[:, j].mean(), abs=1e-3)
    assert report["body_parts"]["upper"]["pck"] == pytest.approx(100.0)
    assert report["body_parts"]["lower"]["pck"] == pytest.approx(100 * within[:, LOWER].mean(), abs=1e-3)
    errors = np.zeros((len(SCALES), 15))
    errors[:, LOWER] = lower_errors
    expected_auc = np.mean([100 * (errors < 1000 * t).mean() for t in ev.AUC_THRESHOLDS_M])
    assert report["summary"]["pck_auc"] == pytest.approx(expected_auc, abs=1e-3)
    md = report_markdown({"name": "t", "split": "test", **report})
    assert f"3DPCK@{threshold:g} mm (%)" in md


def test_spread_ranks_the_error_and_the_certain_tenth(tiny_cfg):
    # Two samples per frame, gt +- a_f * noise: the spread is proportional to a_f and the PA
    # error grows with a_f (every frame has the same skeleton), so the ranks agree.
    amplitude = np.random.default_rng(2).permutation(np.linspace(0.002, 0.02, 20))
    noise = np.random.default_rng(4).normal(size=(15, 3))
    records = _records(np.ones(20))

    def predict(batch, key):
        del key
        gt = jnp.asarray(batch["gt_joints"])
        offset = jnp.asarray(amplitude)[jnp.asarray(batch["index"])][:, None, None] * noise
        return jnp.stack([gt + offset, gt - offset]).astype(gt.dtype)

    report = _score(tiny_cfg(), InMemorySource(records), predict, 2)
    unc = report["uncertainty"]
    assert unc["spearman_frame"] == pytest.approx(1.0)
    gt = np.stack([r["gt_joints"] for r in records])
    offset = amplitude[:, None, None] * noise
    samples = np.stack([gt + offset, gt - offset]).astype(np.float32)
    direct = jax.device_get(jax.jit(ev.frame_errors)(jnp.asarray(samples), jnp.asarray(gt)))
    order = np.argsort(amplitude)
    assert unc["tenths"]["count"] == 2
    assert unc["tenths"]["certain_pa_mpjpe_mm"] == pytest.approx(
        1000 * direct["pa/mean_of_samples"][order[:2]].mean(), rel=1e-4)
    assert unc["tenths"]["uncertain_pa_mpjpe_mm"] == pytest.approx(
        1000 * direct["pa/mean_of_samples"][order[-2:]].mean(), rel=1e-4)
    assert unc["tenths"]["certain_pa_mpjpe_mm"] < unc["tenths"]["uncertain_pa_mpjpe_mm"]
    for j, name in enumerate(NAMES):
        assert unc["spearman_per_joint"][name] == pytest.approx(
            metrics.spearman(direct["spread_joint"][:, j], direct["pa_joint"][:, j]), abs=1e-6)
    md = report_markdown({"name": "t", "split": "test", **report})
    assert "Spearman rank correlation" in md and "+1.00" in md


def test_coinciding_samples_rank_nothing(tiny_cfg):
    # A deterministic model's K samples are equal up to float32 rounding: no rank correlation
    # of that noise, no tenths, and the note says why.
    records = _records(SCALES)

    def predict(batch, key):
        gt = jnp.asarray(batch["gt_joints"])
        jitter = 1e-8 * jax.random.normal(key, (3,) + gt.shape, gt.dtype)
        return gt[None] + 0.01 + jitter

    unc = _score(tiny_cfg(), InMemorySource(records), predict, 3)["uncertainty"]
    assert unc["spearman_frame"] is None and unc["tenths"] is None
    assert unc["note"] == ev.COINCIDING_SAMPLES_NOTE


def test_compare_adds_a_second_table_and_keeps_the_first(tiny_cfg):
    visible = _visibility_pattern()
    report = {"name": "legs", **_score(tiny_cfg(), InMemorySource(_records(SCALES, visible)),
                                       _legs_predictor(2), 2)}
    old = {k: v for k, v in report.items()
           if k not in ("body_parts", "visibility", "uncertainty")}
    first = ev.compare([old])
    assert "PA lower (a)" not in first      # a report written before: the table as it was
    lines = ev.compare([report]).splitlines()
    assert lines[0] == ("| run | PA-MPJPE (a) | PA-MPJPE (b) | PA-MPJPE (c) | MPJPE (a) | spread "
                        "| PA squatting | PA walking | PA dancing |")
    assert ev.compare([report]).startswith(first)
    head = lines.index("| run | PA lower (a) | PA upper (a) | PCK (a) | PCK AUC | PA visible "
                       "| PA hidden | rho(spread, PA) | PA certain 10% | PA uncertain 10% |")
    row = lines[head + 2].split(" | ")
    assert row[1] == f"{report['body_parts']['lower']['pa_mpjpe_mm']:.1f}" and row[2] == "0.0"
    assert row[5] == f"{report['visibility']['all_joints']['visible']['pa_mpjpe_mm']:.1f}"
    assert row[7] == "-"                    # identical samples: no spread to rank by


# ------------------------------------------------------------------ synthetic sets on disk

def _write_synthetic_test_split(root, n, visible=None):
    """A generated set's files (meta.json, test/labels.npz, test/images/), labels zero but
    for the ground-truth joints, plus `visible` when given."""
    cfg = SynthConfig(frame_size=32)
    meta = {"generator_version": GENERATOR_VERSION, "seed": 0, "frame_size": 32,
            "camera": camera_to_dict(synth_labels.frame_camera(cfg)), "actions": list(ACTIONS),
            "splits": {"test": {"frames": n, "subjects": [0]}}}
    (root / "test" / "images").mkdir(parents=True)
    (root / "meta.json").write_text(json.dumps(meta))
    labels = {key: np.zeros((n,) + shape, dtype) for key, (shape, dtype) in synth_labels.LABEL_KEYS.items()}
    labels["gt_joints"] = np.stack([_skeleton()] * n).astype(labels["gt_joints"].dtype)
    if visible is not None:
        labels["visible"] = np.asarray(visible, bool)
    else:
        labels.pop("visible", None)
    np.savez(root / "test" / "labels.npz", **labels)
    for i in range(n):
        cv2.imwrite(str(root / "test" / "images" / f"{i:06d}.jpg"), np.zeros((32, 32, 3), np.uint8))
    return root


def test_synthetic_records_carry_visible_when_the_labels_have_it(tmp_path, tiny_cfg):
    visible = _visibility_pattern()[:6]
    with_key = SyntheticSource(_write_synthetic_test_split(tmp_path / "a", 6, visible), "test")
    np.testing.assert_array_equal(with_key[2]["visible"], visible[2])
    report = _score(tiny_cfg(), with_key, _legs_predictor(2), 2)
    assert report["visibility"]["per_joint"]["right_knee"]["visible"]["count"] == 3
    if "visible" in synth_labels.LABEL_KEYS:
        return  # the generator writes it: every synthetic set has it
    without = SyntheticSource(_write_synthetic_test_split(tmp_path / "b", 4), "test")
    assert "visible" not in without[0]
    report = _score(tiny_cfg(), without, _legs_predictor(2), 2)
    assert report["visibility"]["note"] == ev.NO_VISIBILITY_NOTE
