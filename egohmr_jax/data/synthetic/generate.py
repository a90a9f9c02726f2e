"""Generate the synthetic egocentric benchmark: rendered fisheye frames + labels on disk.

    from egohmr_jax.data.synthetic import SynthConfig, generate
    generate(SynthConfig(frames_train=2000), "data/synth", workers=2)

Layout written (see docs/architecture.md for the records a reader makes of it):

    out_dir/meta.json                  generator version, seed, camera, noise levels, actions,
                                       the full config, per-split sizes and subjects
    out_dir/<split>/images/%06d.jpg    frames (frame_size x frame_size RGB)
    out_dir/<split>/labels.npz         labels, one row per frame (keys in labels.LABEL_KEYS)
    out_dir/contact_sheet.png          sample frames with the projected ground-truth skeleton

Splits are by subject: train, val and test subjects are disjoint (val is a separate subject,
so that model selection also measures generalisation to a new wearer). Everything is a
function of ``cfg.seed``: the same config gives identical labels and images.

The ground truth is expressed in the camera frame (OpenCV axes: x right, y down, z forward),
as the real datasets do: ``smpl.forward(model, gt_betas, gt_pose[1:], gt_pose[0], gt_transl)``
reproduces ``gt_joints24`` with the procedural default body (``smpl.load_default()``).
Weak labels imitate an exocentric HMR method's output: per-joint rotation noise, shape noise
and a fraction of gross-outlier frames; training should use only them.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import time
from typing import Any

import cv2
import numpy as np

from ...camera import camera_from_dict, camera_to_dict
from ...config import SynthConfig, from_dict, to_dict
from ...progress import bar as progress_bar
from ...smpl.skeletons import MO2CAP2_BONES, MO2CAP2_JOINT_NAMES, SMPL_TO_MO2CAP2
from ..records import ACTIONS
from . import render
from .labels import (
    BODY_REGIONS,
    LEG_REGIONS,
    REGION_JOINTS,
    SPLIT_CODE,
    SPLITS,
    STANDING_ACTIONS,
    build_split,
    default_model,
    face_joints,
    frame_camera,
    full_camera,
    joint_region_index,
    joint_visibility,
    own_limb_table,
    region_areas,
    sequence_appearance,
    sequence_scene,
    vertex_colors,
    vertex_regions,
)

#: 2.0: labels carry region_area and visible; the EgoPW calibration and a cap-brim rig by
#: default; clothing and skin per sequence. A 1.x set is refused with "regenerate".
GENERATOR_VERSION = "2.0"
#: A frame's shins and feet count as seen when they cover this share of the image circle.
SHINS_FEET_SEEN = 0.005
# --------------------------------------------------------------------------------------------
# rendering (worker processes: numpy + OpenCV only)
# --------------------------------------------------------------------------------------------

_W: dict[str, Any] = {}


def _worker_init(cfg_dict, faces, regions, face_joint, out_dir, single_threaded=False):
    if single_threaded:
        cv2.setNumThreads(1)  # one process per core: library thread pools only oversubscribe
    cfg = from_dict(SynthConfig, cfg_dict)
    cam = frame_camera(cfg)
    ss = max(1, int(cfg.render.supersample))
    big = cam.resize(ss) if ss > 1 else cam
    u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    faces = np.asarray(faces)
    # The head is behind / around the camera: a real rig does not see it.
    drawn = ~np.isin(regions[faces], [15]).any(axis=1)
    face_joint = np.asarray(face_joint)[drawn]
    _W.update(
        cfg=cfg, cam=cam, big=big, ss=ss, out=out_dir, scenes={}, colors={},
        rays=render.pixel_rays(big), rays_small=render.pixel_rays(cam), circle=render.image_circle_mask(cam),
        circle_big=render.image_circle_mask(big),
        radius=np.hypot(u - cam.cx, v - cam.cy) / cam.image_circle_radius,
        normals=render.VertexNormals(faces, len(regions)), regions=regions,
        visible_faces=faces[drawn], face_joint=face_joint, face_region=joint_region_index()[face_joint],
        own=own_limb_table(),
    )  # fmt: skip


def _scene(split, seq):
    if (split, seq) not in _W["scenes"]:
        if len(_W["scenes"]) >= 8:  # bounded cache; jobs arrive roughly in sequence order
            _W["scenes"].pop(next(iter(_W["scenes"])))
        _W["scenes"][split, seq] = sequence_scene(_W["cfg"], split, seq)
    return _W["scenes"][split, seq]


def _colors(split, seq):
    """The vertex colours of one sequence (clothing and skin are drawn per sequence)."""
    if (split, seq) not in _W["colors"]:
        cfg = _W["cfg"]
        rng = np.random.default_rng([cfg.seed, SPLIT_CODE[split], 6, seq])
        if len(_W["colors"]) >= 8:
            _W["colors"].pop(next(iter(_W["colors"])))
        _W["colors"][split, seq] = vertex_colors(sequence_appearance(cfg, split, seq), _W["regions"], rng)
    return _W["colors"][split, seq]


def _camera_frame_vertices(job):
    R, p = job["world_from_camera"], job["camera_position"]
    return (job["vertices_world"].astype(np.float64) - p) @ R


def _visibility(frag, job):
    """(region_area (R,), visible (15,)) of a frame from its z-buffer at the render size."""
    area = region_areas(frag.face, _W["face_region"], _W["circle_big"])
    visible = joint_visibility(frag, _W["big"], job["joints15_cam"], _W["face_joint"], _W["own"])
    return area, visible


def visibility_job(job):
    """(region_area, visible) of one job without shading it (in a worker, or in this process
    after :func:`measure_visibility` set it up): the z-buffer and labels of :func:`render_job`."""
    frag = render.rasterize(_W["big"], _camera_frame_vertices(job), _W["visible_faces"])
    return _visibility(frag, job)


def render_job(job):
    """Render one frame of :func:`build_split`'s jobs (in a worker).

    Returns (uint8 RGB image, region_area (R,) float32, visible (15,) bool).
    """
    cfg, cam, big = _W["cfg"], _W["cam"], _W["big"]
    rng = np.random.default_rng([cfg.seed, SPLIT_CODE[job["split"]], 4, job["index"]])
    scene = _scene(job["split"], job["sequence"])
    R, p = job["world_from_camera"], job["camera_position"]
    verts = _camera_frame_vertices(job)
    faces = _W["visible_faces"]
    frag = render.rasterize(big, verts, faces)
    area, visible = _visibility(frag, job)
    ldir = R.T @ scene.light_dir_world
    light = render.Light(tuple(ldir), tuple(scene.light_color), ambient=scene.ambient, specular=float(rng.uniform(0.05, 0.25)))
    normals = _W["normals"](verts)
    body = render.shade(frag, verts, faces, _colors(job["split"], job["sequence"]), normals, light, np.zeros(frag.face.shape + (3,), np.float32), _W["rays"])
    alpha = frag.mask.astype(np.float32)
    if _W["ss"] > 1:  # the body is supersampled; the smooth background is not
        body = cv2.resize(body.astype(np.float32), (cam.width, cam.height), interpolation=cv2.INTER_AREA)
        alpha = cv2.resize(alpha, (cam.width, cam.height), interpolation=cv2.INTER_AREA)
    background = render.render_background(scene, _W["rays_small"], R, p, job["shadow_center"], mask=_W["circle"])
    img = body + (1 - alpha[..., None]) * background
    k = cam.width / 256.0
    rc = cfg.render
    image = render.finish_image(
        img, _W["circle"], rng,
        exposure=scene.exposure * float(rng.uniform(0.95, 1.05)),
        blur_sigma=float(rng.uniform(*rc.blur_sigma_px)) * k,
        noise_std=float(rng.uniform(*rc.noise_std)),
        vignetting=rc.vignetting,
        radius_map=_W["radius"],
    )  # fmt: skip
    return image, area, visible


def _render_and_write(job):
    img, area, visible = render_job(job)
    path = os.path.join(_W["out"], job["split"], "images", f"{job['index']:06d}.jpg")
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, _W["cfg"].render.jpeg_quality])
    if not ok:
        raise RuntimeError(f"could not encode {path}")
    with open(path, "wb") as f:
        f.write(buf.tobytes())
    return job["index"], area, visible


# --------------------------------------------------------------------------------------------
# the driver
# --------------------------------------------------------------------------------------------


_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")


def _start_pool(workers, initargs):
    """Spawned (the parent runs jax: never fork it) single-threaded render workers."""
    saved = {k: os.environ.get(k) for k in _THREAD_VARS}
    os.environ.update({k: "1" for k in _THREAD_VARS})  # read by the children's BLAS at start
    try:
        return multiprocessing.get_context("spawn").Pool(workers, initializer=_worker_init, initargs=initargs)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def generate(
    cfg: SynthConfig,
    out_dir,
    progress: bool = True,
    workers: int = 2,
    model=None,
    contact_sheet: bool = True,
    min_frames_per_worker: int = 24,
) -> dict:
    """Write the benchmark to ``out_dir`` (see the module docstring); returns meta.json's dict.

    Args:
      cfg: the configuration.
      workers: render processes (0 or 1 renders in this process). The output does not depend
        on it.
      model: the SMPL model to pose (default ``smpl.load_default()``, the procedural body).
      contact_sheet: also write out_dir/contact_sheet.png.
      min_frames_per_worker: sets with fewer frames than this per worker render in this
        process, since starting worker processes would cost more than they save.
    """
    if model is None:
        model = default_model()
    os.makedirs(out_dir, exist_ok=True)
    faces = np.asarray(model.faces)
    regions = vertex_regions(model)
    face_joint = face_joints(model, faces)
    timings, sizes, summaries = {}, {}, {}
    pool = None
    total = sum(cfg.frames(split) for split in SPLITS)
    if total < min_frames_per_worker * workers:
        workers = 1
    try:
        for split in SPLITS:
            if cfg.frames(split) == 0:
                continue
            t0 = time.perf_counter()
            labels, jobs = build_split(cfg, split, model)
            t1 = time.perf_counter()
            os.makedirs(os.path.join(out_dir, split, "images"), exist_ok=True)
            init = (to_dict(cfg), faces, regions, face_joint, os.fspath(out_dir))
            bar = progress_bar(total=len(jobs), desc=f"synth {split}", unit="frame", disable=not progress)
            area = np.zeros((len(jobs), len(BODY_REGIONS)), np.float32)
            visible = np.zeros((len(jobs), len(MO2CAP2_JOINT_NAMES)), bool)
            if workers <= 1:
                _worker_init(*init)
                results = map(_render_and_write, jobs)
            else:
                if pool is None:  # one pool for every split: worker start-up is not cheap
                    pool = _start_pool(workers, init + (True,))
                results = pool.imap_unordered(_render_and_write, jobs, chunksize=max(1, cfg.seq_len // 2))
            for index, frame_area, frame_visible in results:
                area[index], visible[index] = frame_area, frame_visible
                bar.update(1)
            bar.close()
            labels.update(region_area=area, visible=visible)
            summaries[split] = visibility_summary(labels)
            np.savez(os.path.join(out_dir, split, "labels.npz"), **labels)
            timings[split] = {"labels_s": t1 - t0, "render_s": time.perf_counter() - t1, "frames": len(jobs)}
            sizes[split] = len(jobs)
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    meta = {
        "generator": "egohmr_jax.data.synthetic",
        "generator_version": GENERATOR_VERSION,
        "seed": cfg.seed,
        "frame_size": cfg.frame_size,
        "camera": camera_to_dict(frame_camera(cfg)),
        "sensor_camera": camera_to_dict(full_camera(cfg)),
        "camera_frame": "opencv: x right, y down, z forward; metres",
        "noise": {
            "rot_noise_deg": cfg.rot_noise_deg,
            "betas_noise": cfg.betas_noise,
            "outlier_fraction": cfg.outlier_fraction,
            "outlier_rot_deg": cfg.outlier_rot_deg,
        },
        "actions": list(ACTIONS),
        "splits": {s: {"frames": sizes.get(s, 0), "subjects": list(cfg.subjects(s))} for s in SPLITS},
        "joints15": "mo2cap2 order; SMPL joints " + str(list(SMPL_TO_MO2CAP2)),
        "body_model": str(getattr(model, "source", "procedural default body")),
        "visibility": {
            "regions": {name: list(REGION_JOINTS[name]) for name in BODY_REGIONS},
            "region_area": "share of the image circle's pixels covered by each region (SMPL skinning bones)",
            "visible": "joint inside the image circle and not hidden behind another body part",
            "standing_actions": list(STANDING_ACTIONS),
            "splits": summaries,
        },
        "config": to_dict(cfg),
    }
    with open(os.path.join(out_dir, "meta.json"), "w") as f:
        json.dump(meta, f, indent=2)
    if contact_sheet:
        write_contact_sheet(out_dir, os.path.join(out_dir, "contact_sheet.png"))
    meta["_timings"] = timings
    return meta


def _summary_of(area, visible) -> dict:
    legs = area[:, [BODY_REGIONS.index(r) for r in LEG_REGIONS]].sum(1)
    shins_feet = area[:, BODY_REGIONS.index("shins_feet")]
    return {
        "frames": int(len(area)),
        "body_area": float(area.sum(1).mean()) if len(area) else 0.0,
        "legs_area": float(legs.mean()) if len(area) else 0.0,
        "shins_feet_seen_fraction": float((shins_feet >= SHINS_FEET_SEEN).mean()) if len(area) else 0.0,
        "region_area": {name: float(area[:, r].mean()) if len(area) else 0.0 for r, name in enumerate(BODY_REGIONS)},
        "joint_visible": {name: float(visible[:, j].mean()) if len(area) else 0.0 for j, name in enumerate(MO2CAP2_JOINT_NAMES)},
    }


def visibility_summary(labels: dict) -> dict:
    """meta.json's visibility figures of one split's labels: overall, standing frames
    (``STANDING_ACTIONS``) and per action. Areas are means of ``region_area`` (shares of the
    image circle); ``legs_area`` sums the regions of ``LEG_REGIONS``;
    ``shins_feet_seen_fraction`` is the share of frames whose shins and feet cover at least
    ``SHINS_FEET_SEEN`` of the circle; ``joint_visible`` the share of frames with the joint
    visible."""
    area, visible, action = labels["region_area"], labels["visible"], labels["action"]
    standing = np.isin(action, [ACTIONS.index(a) for a in STANDING_ACTIONS])
    return {
        "all": _summary_of(area, visible),
        "standing": _summary_of(area[standing], visible[standing]),
        "actions": {name: _summary_of(area[action == a], visible[action == a]) for a, name in enumerate(ACTIONS) if (action == a).any()},
    }


def measure_visibility(cfg: SynthConfig, split: str, model=None, progress: bool = True) -> dict:
    """The labels of a split with ``region_area`` and ``visible``, without drawing a pixel:
    the same z-buffer as :func:`generate` (the rig figures of bin/rig_visibility.py)."""
    if model is None:
        model = default_model()
    faces = np.asarray(model.faces)
    labels, jobs = build_split(cfg, split, model)
    _worker_init(to_dict(cfg), faces, vertex_regions(model), face_joints(model, faces), "")
    area = np.zeros((len(jobs), len(BODY_REGIONS)), np.float32)
    visible = np.zeros((len(jobs), len(MO2CAP2_JOINT_NAMES)), bool)
    for job in progress_bar(jobs, desc=f"visibility {split}", unit="frame", disable=not progress):
        area[job["index"]], visible[job["index"]] = visibility_job(job)
    labels.update(region_area=area, visible=visible)
    return labels


def draw_skeleton(img: np.ndarray, camera, joints15: np.ndarray, color=(255, 220, 0), visible=None) -> np.ndarray:
    """Draw the 15 Mo2Cap2 joints (camera frame, metres) projected into a uint8 RGB frame.

    visible: optional (15,) bool; a hidden joint is drawn as a hollow ring, a visible one filled.
    """
    out = img.copy()
    uv = camera.project(np.asarray(joints15, np.float64))
    scale = max(1, img.shape[0] // 128)
    for a, b in MO2CAP2_BONES:
        side = (0, 230, 255) if a in (1, 2, 3, 7, 8, 9, 10) or b in (2, 3, 8, 9, 10) else color
        cv2.line(out, tuple(int(round(x)) for x in uv[a]), tuple(int(round(x)) for x in uv[b]), side, scale, cv2.LINE_AA)
    seen = np.ones(len(uv), bool) if visible is None else np.asarray(visible, bool)
    for p, filled in zip(uv, seen):
        centre = (int(round(p[0])), int(round(p[1])))
        if filled:
            cv2.circle(out, centre, scale + 1, (255, 60, 60), -1, cv2.LINE_AA)
        else:
            cv2.circle(out, centre, scale + 2, (255, 255, 255), max(1, scale // 2), cv2.LINE_AA)
    return out


def write_contact_sheet(root, path, per_split: int = 8, tile: int = 256) -> str:
    """Sample frames of each split with the projected GT skeleton, one row per split; hidden
    joints (label ``visible``) are hollow white rings, visible ones filled red dots."""
    with open(os.path.join(root, "meta.json")) as f:
        meta = json.load(f)
    cam = camera_from_dict(meta["camera"], os.path.join(root, "meta.json"))
    rows = []
    for split in SPLITS:
        lp = os.path.join(root, split, "labels.npz")
        if not os.path.exists(lp):
            continue
        lab = np.load(lp)
        n = len(lab["action"])
        # One frame from each of evenly spaced sequences: the sheet shows variety, not one clip.
        seq = lab["sequence"]
        starts = np.flatnonzero(np.r_[True, seq[1:] != seq[:-1]])
        ends = np.r_[starts[1:], n]
        chosen = np.linspace(0, len(starts) - 1, min(per_split, len(starts))).round().astype(int)
        pick = [(starts[c] + ends[c] - 1) // 2 for c in chosen]
        if len(pick) < per_split:  # fewer sequences than tiles: fill with other frames
            rest = [i for i in np.linspace(0, n - 1, per_split).round().astype(int) if i not in pick]
            pick = sorted(pick + rest[: per_split - len(pick)])
        tiles = []
        for i in pick:
            img = cv2.cvtColor(cv2.imread(os.path.join(root, split, "images", f"{i:06d}.jpg")), cv2.COLOR_BGR2RGB)
            img = draw_skeleton(img, cam, lab["gt_joints"][i], visible=lab["visible"][i] if "visible" in lab else None)
            img = cv2.resize(img, (tile, tile), interpolation=cv2.INTER_AREA)
            text = f"{split} s{int(lab['subject'][i])} {ACTIONS[int(lab['action'][i])]}"
            cv2.putText(img, text, (4, tile - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
            tiles.append(img)
        tiles += [np.zeros_like(tiles[0])] * (per_split - len(tiles))
        rows.append(np.concatenate(tiles, axis=1))
    sheet = np.concatenate(rows, axis=0)
    cv2.imwrite(path, cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    return path
