"""Subjects, sequences and the labels of a split: everything of the benchmark but the pixels.

    labels, jobs = build_split(cfg, "train", model)   # LABEL_KEYS arrays, per-frame render jobs

Each subject (body shape, motion style, rig) and each sequence (action, phase, walk, and the
appearance: clothing, skin, and in render.sample_scene the room and its lighting) is drawn
from a generator seeded by ``cfg.seed`` and its own indices, so a split does not depend on the
others or on how many processes render it. Appearance is per sequence, not per subject, so
that a network cannot recognise a wearer by their clothes.

Visibility labels come from the renderer's z-buffer (:func:`region_areas`,
:func:`joint_visibility`): each face of the mesh belongs to the SMPL joint with the largest
summed skinning weight over its vertices (the bone it follows: joint 1, the left hip, is the
left thigh), and each joint to one of ``BODY_REGIONS`` (``REGION_JOINTS``).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from ... import smpl
from ...camera import camera_from_dict, egopw_camera
from ...config import SynthConfig
from ...smpl.skeletons import SMPL_PARENTS, SMPL_TO_MO2CAP2
from ..records import ACTIONS
from . import motion, render, rig

SPLITS = ("train", "val", "test")
#: Split -> the code that seeds its generators.
SPLIT_CODE = {"train": 1, "val": 2, "test": 3}

#: The regions of ``region_area``, in its column order.
BODY_REGIONS = ("torso", "arms", "thighs", "shins_feet")
#: Region -> the SMPL skinning joints (bones) it is made of. The head (joint 15) is not drawn:
#: it is behind and around the lens, which a real rig does not see.
REGION_JOINTS = {
    "torso": (0, 3, 6, 9, 12, 13, 14),  # pelvis, the three spine bones, neck, collar bones
    "arms": (16, 17, 18, 19, 20, 21, 22, 23),  # upper arms, forearms, hands, fingers
    "thighs": (1, 2),  # the bones from the hips to the knees
    "shins_feet": (4, 5, 7, 8, 10, 11),  # knees to ankles, feet, toes
}
#: Regions of the legs from the hips down.
LEG_REGIONS = ("thighs", "shins_feet")
#: Actions whose frames count as standing in the rig figures (every action but squatting).
STANDING_ACTIONS = tuple(a for a in ACTIONS if a != "squatting")

#: key -> (per-frame shape, dtype) of labels.npz.
LABEL_KEYS = {
    "gt_pose": ((24, 3, 3), np.float32),
    "gt_betas": ((10,), np.float32),
    "gt_transl": ((3,), np.float32),
    "gt_joints24": ((24, 3), np.float32),
    "gt_joints": ((15, 3), np.float32),
    "weak_pose": ((24, 3, 3), np.float32),
    "weak_betas": ((10,), np.float32),
    "weak_outlier": ((), np.bool_),
    "action": ((), np.int32),
    "subject": ((), np.int32),
    "sequence": ((), np.int32),
    "camera_pitch_deg": ((), np.float32),
}
#: key -> (per-frame shape, dtype) of the visibility labels, which the generator writes since
#: version 2.0 (from the renderer's z-buffer); a reader validates them where present.
VISIBILITY_KEYS = {
    # share of the image circle's pixels covered by each of BODY_REGIONS
    "region_area": ((len(BODY_REGIONS),), np.float32),
    # per Mo2Cap2 joint: inside the image circle and not hidden behind another body part
    "visible": ((len(SMPL_TO_MO2CAP2),), np.bool_),
}


def full_camera(cfg: SynthConfig):
    """The full sensor of the synthetic rig: ``cfg.camera``, else the real EgoPW calibration."""
    if cfg.camera is None:
        return egopw_camera()
    return camera_from_dict(cfg.camera, "synth.camera")


def frame_camera(cfg: SynthConfig):
    """The camera of the written frames: central square crop, resized to frame_size."""
    cam = full_camera(cfg)
    side = min(cam.width, cam.height)
    cropped = cam.crop((cam.width - side) / 2, (cam.height - side) / 2, side, side)
    return cropped.resize(cfg.frame_size / side)


# --------------------------------------------------------------------------------------------
# subjects, sequences and labels
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Subject:
    """A wearer: what stays the same over all their sequences."""

    index: int
    betas: np.ndarray
    style: motion.SubjectStyle
    rig: rig.Rig


@dataclasses.dataclass(frozen=True)
class Appearance:
    """What the wearer looks like in one sequence (drawn per sequence, see the module doc)."""

    palette: dict  # "skin" / "shirt" / "trousers" / "shoes" -> RGB in [0, 1]
    long_sleeves: bool
    long_trousers: bool


_SKIN_TONES = np.array([[0.96, 0.80, 0.69], [0.90, 0.70, 0.56], [0.78, 0.57, 0.44], [0.62, 0.43, 0.30], [0.45, 0.30, 0.20], [0.33, 0.22, 0.15]])


def make_subject(cfg: SynthConfig, index: int) -> Subject:
    rng = np.random.default_rng([cfg.seed, 0, index])
    return Subject(
        index=index,
        betas=motion.sample_betas(rng),
        style=motion.sample_style(rng),
        rig=rig.sample_rig(rng, cfg.rig_offset_m, cfg.rig_pitch_deg, cfg.rig_jitter_m, cfg.rig_jitter_deg, cfg.rig_roll_deg),
    )


def sequence_appearance(cfg: SynthConfig, split: str, sequence: int) -> Appearance:
    """Clothing and skin of one sequence of a split (seeded by the split and the sequence id)."""
    rng = np.random.default_rng([cfg.seed, SPLIT_CODE[split], 5, sequence])
    tone = rng.uniform(0, len(_SKIN_TONES) - 1)
    lo = int(tone)
    skin = _SKIN_TONES[lo] * (1 - (tone - lo)) + _SKIN_TONES[min(lo + 1, len(_SKIN_TONES) - 1)] * (tone - lo)
    trousers = [render.hsv(0.6, 0.5, 0.45), render.hsv(0, 0, 0.15), render.hsv(0.1, 0.35, 0.6), render.hsv(0, 0, 0.45), render.hsv(rng.uniform(0, 1), 0.5, 0.4)]
    shoes = [render.hsv(0, 0, 0.92), render.hsv(0, 0, 0.1), render.hsv(0.07, 0.6, 0.35), render.hsv(rng.uniform(0, 1), 0.6, 0.6)]
    palette = {
        "skin": skin,
        "shirt": render.hsv(rng.uniform(0, 1), rng.uniform(0.05, 0.85), rng.uniform(0.25, 0.95)),
        "trousers": trousers[int(rng.integers(len(trousers)))] * rng.uniform(0.85, 1.15),
        "shoes": shoes[int(rng.integers(len(shoes)))],
    }
    return Appearance(
        palette={k: np.clip(np.asarray(v, np.float32), 0, 1) for k, v in palette.items()},
        long_sleeves=bool(rng.random() < 0.5),
        long_trousers=bool(rng.random() < 0.75),
    )


def sequence_scene(cfg: SynthConfig, split: str, sequence: int) -> render.Scene:
    """The room and lighting of one sequence of a split (``render.sample_scene``)."""
    rng = np.random.default_rng([cfg.seed, SPLIT_CODE[split], 3, sequence])
    return render.sample_scene(rng, cfg.render.ambient, cfg.render.exposure)


def vertex_regions(model) -> np.ndarray:
    """Body part of each vertex: the joint whose bone it follows (argmax skinning weight)."""
    return np.asarray(model.weights).argmax(axis=1)


def face_joints(model, faces) -> np.ndarray:
    """(F,) the SMPL joint each face follows: the largest skinning weight summed over its vertices."""
    return np.asarray(model.weights)[np.asarray(faces)].sum(axis=1).argmax(axis=1)


def joint_region_index() -> np.ndarray:
    """(24,) SMPL joint -> index into BODY_REGIONS (-1 for the head, which is not drawn)."""
    table = np.full(len(SMPL_PARENTS), -1, np.int64)
    for r, name in enumerate(BODY_REGIONS):
        table[list(REGION_JOINTS[name])] = r
    return table


def own_limb_table() -> np.ndarray:
    """(15, 24) bool: for each Mo2Cap2 joint, the SMPL bones whose surface counts as its own:
    the bone it starts, its parent's bone (it is their junction) and its children's bones.
    The left knee's own surface is the left thigh and the left shin."""
    table = np.zeros((len(SMPL_TO_MO2CAP2), len(SMPL_PARENTS)), bool)
    for i, j in enumerate(SMPL_TO_MO2CAP2):
        table[i, j] = True
        if SMPL_PARENTS[j] >= 0:
            table[i, SMPL_PARENTS[j]] = True
        table[i, [c for c, parent in enumerate(SMPL_PARENTS) if parent == j]] = True
    return table


def region_areas(face_image: np.ndarray, face_region: np.ndarray, circle: np.ndarray) -> np.ndarray:
    """(R,) float32 share of the image circle covered by each of BODY_REGIONS.

    face_image: (H, W) visible face per pixel, -1 for background (``Fragments.face``);
    face_region: (F,) region index per face (-1: counted in none); circle: (H, W) bool.
    """
    region = np.where(face_image >= 0, face_region[np.maximum(face_image, 0)], -1)[circle]
    counts = np.bincount(region[region >= 0], minlength=len(BODY_REGIONS))[: len(BODY_REGIONS)]
    return (counts / max(int(circle.sum()), 1)).astype(np.float32)


def joint_visibility(frag, camera, joints_cam: np.ndarray, face_joint: np.ndarray, own=None) -> np.ndarray:
    """(15,) bool: each Mo2Cap2 joint is inside the image circle and the first surface on the
    ray to it is its own limb (``own_limb_table``), no surface, or a surface behind it.

    frag: the z-buffer (``raster.Fragments``) through ``camera``; joints_cam: (15, 3) metres,
    camera frame; face_joint: (F,) the joint each face follows (``face_joints``).
    """
    own = own_limb_table() if own is None else own
    joints_cam = np.asarray(joints_cam, np.float64)
    dist = np.linalg.norm(joints_cam, axis=-1)
    uv = camera.project(joints_cam)
    # The angle test too: a point straight behind the lens projects onto the image centre.
    in_field = joints_cam[:, 2] >= np.cos(camera.max_angle) * dist
    inside = np.asarray(camera.in_image_circle(uv)) & np.isfinite(uv).all(-1) & in_field
    px = np.clip(np.round(np.nan_to_num(uv[:, 0])).astype(np.int64), 0, camera.width - 1)
    py = np.clip(np.round(np.nan_to_num(uv[:, 1])).astype(np.int64), 0, camera.height - 1)
    face = frag.face[py, px]
    surface_joint = face_joint[np.maximum(face, 0)]
    own_surface = own[np.arange(len(own)), surface_joint]
    behind = frag.depth[py, px] >= dist
    return inside & ((face < 0) | own_surface | behind)


def default_model():
    """The procedural default body (``smpl.load_default()``)."""
    return smpl.load_default()


def vertex_colors(appearance: Appearance, regions: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(V, 3) colours: skin / shirt / trousers / shoes by skinning region, with fabric noise."""
    p = appearance.palette
    part = np.full(len(regions), "skin", dtype=object)
    shirt = [3, 6, 9, 13, 14, 16, 17] + ([18, 19] if appearance.long_sleeves else [])
    trousers = [0, 1, 2] + ([4, 5] if appearance.long_trousers else [])
    part[np.isin(regions, shirt)] = "shirt"
    part[np.isin(regions, trousers)] = "trousers"
    part[np.isin(regions, [7, 8, 10, 11])] = "shoes"
    colors = np.stack([p[k] for k in part]).astype(np.float32)
    return np.clip(colors * (1 + 0.04 * rng.normal(0, 1, (len(regions), 1))), 0, 1).astype(np.float32)


def sequence_plan(cfg: SynthConfig, split: str):
    """[(sequence id, subject index, action index, n frames)] covering the split."""
    n = cfg.frames(split)
    subjects = cfg.subjects(split)
    if n == 0:
        return []
    rng = np.random.default_rng([cfg.seed, SPLIT_CODE[split], 0])
    pairs = [(s, a) for s in subjects for a in range(len(ACTIONS))]
    order = rng.permutation(len(pairs))
    plan, k, done = [], 0, 0
    while done < n:
        s, a = pairs[order[k % len(pairs)]]
        m = min(cfg.seq_len, n - done)
        plan.append((k, s, a, m))
        k, done = k + 1, done + m
    return plan


def _random_rotations(rng, n, angle):
    """(n, 3, 3) rotations about uniform random axes by the given angles (n,) radians."""
    axis = rng.normal(0, 1, (n, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    return _axis_angle(axis * angle[:, None])


def _axis_angle(v):
    # Not smpl.rotations.axis_angle_to_matrix_np: that one rounds differently (up to 7e-16),
    # and every synthetic set ever generated, with the demo's numbers, depends on this one.
    theta = np.linalg.norm(v, axis=-1, keepdims=True)
    k = v / np.maximum(theta, 1e-12)
    K = np.zeros(v.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    K = K - np.swapaxes(K, -1, -2)
    s, c = np.sin(theta)[..., None], np.cos(theta)[..., None]
    return np.eye(3) + s * K + (1 - c) * (K @ K)


def weak_labels(cfg: SynthConfig, gt_pose, gt_betas, rng):
    """Corrupt ground truth like an exocentric HMR method (see SynthConfig).

    Returns (weak_pose (N, 24, 3, 3), weak_betas (N, 10), outlier (N,) bool).
    """
    n = len(gt_pose)
    noise = _axis_angle(rng.normal(0, math.radians(cfg.rot_noise_deg), (n, 24, 3)))
    weak = gt_pose @ noise
    outlier = rng.random(n) < cfg.outlier_fraction
    k = int(outlier.sum())
    if k:
        angles = rng.uniform(0.5, 1.0, k * 24) * math.radians(cfg.outlier_rot_deg)
        weak[outlier] = weak[outlier] @ _random_rotations(rng, k * 24, angles).reshape(k, 24, 3, 3)
    betas = gt_betas + rng.normal(0, cfg.betas_noise, gt_betas.shape)
    return weak.astype(np.float32), betas.astype(np.float32), outlier


_JIT_FORWARD = []


def _body_forward(model, betas, pose):
    """Vertices (N, V, 3), joints (N, 24, 3) of the SMPL kernel, world frame, no translation."""
    if not _JIT_FORWARD:
        _JIT_FORWARD.append(jax.jit(smpl.forward))
    out = _JIT_FORWARD[0](model, jnp.asarray(betas, jnp.float32), jnp.asarray(pose[:, 1:], jnp.float32), jnp.asarray(pose[:, 0], jnp.float32))
    return np.asarray(out.vertices, np.float64), np.asarray(out.joints, np.float64)


def build_split(cfg: SynthConfig, split: str, model, chunk: int = 256):
    """Motion, rig and labels of one split (no rendering).

    Returns (labels dict of LABEL_KEYS arrays, frames list of per-frame render jobs).
    """
    subjects = {s: make_subject(cfg, s) for s in cfg.subjects(split)}
    plan = sequence_plan(cfg, split)
    poses, betas, trans, meta = [], [], [], []
    for seq, s, a, m in plan:
        rng = np.random.default_rng([cfg.seed, SPLIT_CODE[split], 1, seq])
        t0 = rng.uniform(0, 10)
        t = t0 + np.arange(m) / cfg.fps
        ang = motion.action_angles(ACTIONS[a], t, subjects[s].style, rng, cfg.neck_flexion_deg)
        pose = motion.angles_to_pose(ang)
        poses.append(pose)
        betas.append(np.repeat(subjects[s].betas[None], m, 0))
        heading = ang[:, 0, 1]
        speed = rng.uniform(0.6, 1.3) if ACTIONS[a] == "walking" else 0.0
        dist = speed * (t - t0)
        trans.append(np.stack([np.sin(heading) * dist, np.zeros(m), np.cos(heading) * dist], -1))
        meta += [(seq, s, a, i) for i in range(m)]
    if not poses:
        return empty_labels(), []
    pose = np.concatenate(poses)
    beta = np.concatenate(betas).astype(np.float32)
    walk = np.concatenate(trans)
    n = len(pose)

    # One padded batch shape per chunk keeps jit compiles to a few shapes (8, 16, ..., chunk).
    chunk = int(min(chunk, max(8, 2 ** math.ceil(math.log2(n)))))
    verts = np.empty((n, model_num_vertices(model), 3))
    joints = np.empty((n, 24, 3))
    for i in range(0, n, chunk):
        j = slice(i, min(n, i + chunk))
        pad = chunk - (j.stop - j.start)  # one jit shape for every chunk
        p = np.concatenate([pose[j], np.repeat(pose[j][-1:], pad, 0)]) if pad else pose[j]
        b = np.concatenate([beta[j], np.repeat(beta[j][-1:], pad, 0)]) if pad else beta[j]
        v, jt = _body_forward(model, b, p)
        verts[j], joints[j] = v[: j.stop - j.start], jt[: j.stop - j.start]

    # Stand on the floor (y = 0) and walk.
    transl = walk.copy()
    transl[:, 1] = -verts[..., 1].min(axis=1)
    verts_w = verts + transl[:, None]
    joints_w = joints + transl[:, None]
    head_rot = motion.global_rotations(pose, SMPL_PARENTS)[:, 15]
    subj_idx = np.array([m[1] for m in meta])
    cam_R = np.empty((n, 3, 3))
    cam_p = np.empty((n, 3))
    pitch = np.empty(n, np.float32)
    for s, subj in subjects.items():
        sel = subj_idx == s
        cam_R[sel], cam_p[sel] = rig.camera_in_world(joints_w[sel, 15], head_rot[sel], subj.rig)
        pitch[sel] = subj.rig.pitch_deg
    joints_c = rig.world_to_camera(joints_w, cam_R, cam_p)
    orient_c, transl_c = rig.params_to_camera_frame(pose[:, 0], transl, joints[:, 0], cam_R, cam_p)
    gt_pose = pose.copy()
    gt_pose[:, 0] = orient_c
    wrng = np.random.default_rng([cfg.seed, SPLIT_CODE[split], 2])
    weak_pose, weak_betas, outlier = weak_labels(cfg, gt_pose, beta, wrng)
    labels = {
        "gt_pose": gt_pose.astype(np.float32),
        "gt_betas": beta,
        "gt_transl": transl_c.astype(np.float32),
        "gt_joints24": joints_c.astype(np.float32),
        "gt_joints": joints_c[:, list(SMPL_TO_MO2CAP2)].astype(np.float32),
        "weak_pose": weak_pose,
        "weak_betas": weak_betas,
        "weak_outlier": outlier,
        "action": np.array([m[2] for m in meta], np.int32),
        "subject": subj_idx.astype(np.int32),
        "sequence": np.array([m[0] for m in meta], np.int32),
        "camera_pitch_deg": pitch,
    }
    jobs = [
        {
            "split": split,
            "index": i,
            "sequence": meta[i][0],
            "subject": meta[i][1],
            "world_from_camera": cam_R[i],
            "camera_position": cam_p[i],
            "vertices_world": verts_w[i].astype(np.float32),
            "joints15_cam": joints_c[i, list(SMPL_TO_MO2CAP2)],
            "shadow_center": joints_w[i, 0, [0, 2]],
        }
        for i in range(n)
    ]
    return labels, jobs


def model_num_vertices(model) -> int:
    return int(np.asarray(model.v_template).shape[0])


def empty_labels():
    return {k: np.zeros((0,) + shape, dtype) for k, (shape, dtype) in {**LABEL_KEYS, **VISIBILITY_KEYS}.items()}
