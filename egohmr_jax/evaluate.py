"""K-sample evaluation (the paper's protocol), the mean-pose baseline and report tables.

For every test image the encoders run once and K poses are sampled by `sample_poses`
(vmap over K keys). Each sample goes through SMPL to the 15 Mo2Cap2 joints and is scored
against the ground truth in three ways:

  (a) mean over samples: the error of each sample, averaged over the K samples (the paper);
  (b) sample mean: the error of the per-joint mean of the K samples;
  (c) best of K: the smallest per-frame error among the K samples.

PA-MPJPE aligns each frame by a similarity transform (Umeyama, with scale). BA-MPJPE first
gives the prediction the ground truth's bone lengths (`metrics.bone_align`; GlobalEgoMocap's
own protocol rescales both to a fixed mean skeleton instead, not shipped here), then aligns
the same way; it is in the report files, not in `compare`'s table. MPJPE is
root-relative: predicted and ground-truth joints are both centred on their hip midpoint
(the Mo2Cap2 skeleton has no pelvis), because the network predicts no camera translation.
The per-joint spread is the RMS distance of the K root-centred samples from their mean, an
uncertainty figure. Every number in a report is in mm, PCK in percent.

Added to the figures above (each from the same per-joint PA errors, so the existing numbers
do not change):

  * 3D PCK: the share of joints whose PA error (after the same whole-body alignment as
    PA-MPJPE) is below `eval.pck_threshold_mm` (default 150 mm, MPI-INF-3DHP's 3DPCK), and
    its AUC over 0-150 mm in 5 mm steps (protocol (a)).
  * Lower / upper body (`LOWER_BODY_INDICES`): PA-MPJPE over a joint subset is the per-joint
    error after the whole-body alignment, averaged over the subset; the subset is never
    aligned on its own.
  * Visibility: where the records carry `visible` (15,) bool, each joint's errors over the
    frames where it is visible and where it is hidden behind another body part.
  * Uncertainty: Spearman's rank correlation between the per-frame spread (mean over joints)
    and the per-frame PA-MPJPE (a), and per joint; the PA-MPJPE of the most and the least
    certain tenth of frames. Meaningless for K = 1 (no spread), and left out then.

The K sample keys of batch b are drawn from fold_in(key(seed), b), so a report is
reproducible for a given seed (and eval batch size).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from egohmr_jax import data, metrics, runs
from egohmr_jax.body import joints15, load_body
from egohmr_jax.data.label_stats import weak_label_arrays
from egohmr_jax.memo import memoize
from egohmr_jax.nets.egohmr import LOWER_BODY_JOINTS, build_model, sample_poses
from egohmr_jax.progress import bar as progress_bar
from egohmr_jax.reports import PROTOCOLS, compare_figures_table, format_mm
from egohmr_jax.smpl.rotations import project_to_rotation
from egohmr_jax.smpl.skeletons import MO2CAP2_JOINT_NAMES, MO2CAP2_PARENTS, SMPL_TO_MO2CAP2

MM = 1000.0
# MPJPE is hip-centred: the Mo2Cap2 skeleton has no pelvis.
HIP_INDICES = (MO2CAP2_JOINT_NAMES.index("left_hip"), MO2CAP2_JOINT_NAMES.index("right_hip"))

#: The lower body: the Mo2Cap2 joints whose SMPL joint is one of the 9 the reweight head
#: blends (`nets.egohmr.LOWER_BODY_JOINTS`: pelvis, both hips, knees, ankles and feet). The
#: pelvis has no Mo2Cap2 joint, so these are 8 of the 15: right_hip, right_knee,
#: right_ankle, right_foot, left_hip, left_knee, left_ankle, left_foot (indices 7-14). With
#: eval.feet = toes the foot slots are toe points on the feet's vertices, still lower body.
LOWER_BODY_INDICES = tuple(i for i, s in enumerate(SMPL_TO_MO2CAP2) if s in LOWER_BODY_JOINTS)
#: The upper body: the other 7 (neck, shoulders, elbows, wrists), set by the full-image
#: branch alone.
UPPER_BODY_INDICES = tuple(i for i in range(len(MO2CAP2_JOINT_NAMES)) if i not in LOWER_BODY_INDICES)
BODY_PARTS = {"lower": LOWER_BODY_INDICES, "upper": UPPER_BODY_INDICES}

#: 3D PCK's default threshold (MPI-INF-3DHP's 3DPCK: Mehta et al. 2017), metres.
DEFAULT_PCK_THRESHOLD_M = 0.150
#: The PCK curve's thresholds for its AUC: 0 to 150 mm in 5 mm steps (MPI-INF-3DHP), metres.
AUC_THRESHOLDS_M = tuple(t / MM for t in range(0, 151, 5))


def frame_errors(samples, gt, pck_threshold=DEFAULT_PCK_THRESHOLD_M) -> dict:
    """All per-frame error figures for K joint samples of B frames (jittable).

    Args:
      samples: (K, B, J, 3) predicted joints (metres). gt: (B, J, 3).
      pck_threshold: PCK's threshold in the joints' unit (metres: 0.15 = 150 mm).
    Returns:
      dict of arrays in the input unit: pa/{protocol}, ba/{protocol} and mpjpe/{protocol}
      (B,), pa_joint, ba_joint and mpjpe_joint (B, J) for protocol (a), spread_joint (B, J);
      pa_lower/{protocol} and pa_upper/{protocol} (B,): PA errors after the whole-body
      alignment averaged over BODY_PARTS; pck/{protocol} (B,) and pck_joint (B, J) (a) in
      percent (best of K: the sample with the highest PCK); pck_auc/mean_of_samples (B,) in
      percent over AUC_THRESHOLDS_M (metres, so for joints in metres only).
    """
    samples = metrics.root_align(samples, HIP_INDICES)
    gt = metrics.root_align(gt, HIP_INDICES)
    gt_k = jnp.broadcast_to(gt, samples.shape)
    pa_joint_k = metrics.pa_joint_errors(samples, gt_k)       # (K, B, J)
    ba_joint_k = metrics.ba_joint_errors(samples, gt_k, MO2CAP2_PARENTS)
    mp_joint_k = metrics.joint_errors(samples, gt_k)
    mean_sample = samples.mean(axis=0)
    spread = jnp.sqrt(jnp.mean(jnp.sum((samples - mean_sample) ** 2, axis=-1), axis=0))
    pa_joint_mean_sample = metrics.pa_joint_errors(mean_sample, gt)   # (B, J)
    parts = {}
    for part, idx in BODY_PARTS.items():
        idx = list(idx)
        part_k = pa_joint_k[..., idx].mean(axis=-1)                    # (K, B)
        parts[f"pa_{part}/mean_of_samples"] = part_k.mean(axis=0)
        parts[f"pa_{part}/sample_mean"] = pa_joint_mean_sample[..., idx].mean(axis=-1)
        parts[f"pa_{part}/best_of_k"] = part_k.min(axis=0)
    pck_k = metrics.pck(pa_joint_k, pck_threshold)                     # (K, B)
    below_k = (pa_joint_k < pck_threshold).astype(pa_joint_k.dtype)
    auc_k = metrics.pck_auc(pa_joint_k, jnp.asarray(AUC_THRESHOLDS_M, pa_joint_k.dtype))
    return {
        "pa/mean_of_samples": pa_joint_k.mean(axis=(0, 2)),
        "pa/sample_mean": metrics.pa_mpjpe(mean_sample, gt),
        "pa/best_of_k": pa_joint_k.mean(axis=2).min(axis=0),
        "ba/mean_of_samples": ba_joint_k.mean(axis=(0, 2)),
        "ba/sample_mean": metrics.ba_mpjpe(mean_sample, gt, MO2CAP2_PARENTS),
        "ba/best_of_k": ba_joint_k.mean(axis=2).min(axis=0),
        "mpjpe/mean_of_samples": mp_joint_k.mean(axis=(0, 2)),
        "mpjpe/sample_mean": metrics.mpjpe(mean_sample, gt),
        "mpjpe/best_of_k": mp_joint_k.mean(axis=2).min(axis=0),
        "pa_joint": pa_joint_k.mean(axis=0),
        "ba_joint": ba_joint_k.mean(axis=0),
        "mpjpe_joint": mp_joint_k.mean(axis=0),
        "spread_joint": spread,
        **parts,
        "pck/mean_of_samples": pck_k.mean(axis=0),
        "pck/sample_mean": metrics.pck(pa_joint_mean_sample, pck_threshold),
        "pck/best_of_k": pck_k.max(axis=0),
        "pck_joint": 100.0 * below_k.mean(axis=0),
        "pck_auc/mean_of_samples": auc_k.mean(axis=0),
    }


class _Subset:
    """The first `n` records of a source (picklable for grain workers)."""

    def __init__(self, source, n: int):
        self.source, self.n = source, min(int(n), len(source))

    def __len__(self):
        return self.n

    def __getitem__(self, i):
        if not 0 <= int(i) < self.n:
            raise IndexError(i)
        return self.source[int(i)]


def _eval_batches(cfg, source, batch_size: int):
    """(batch, valid count) over a source in order, the last batch padded to batch_size."""
    loader = data.make_loader(source, cfg.data, batch_size=batch_size, shuffle=False, seed=0,
                         num_epochs=1, augment=False, worker_count=cfg.data.worker_count,
                         shard_index=0, shard_count=1, drop_remainder=False)
    for batch in loader:
        n = len(batch["image"])
        if n < batch_size:
            # Padding keeps one compiled shape; padded rows are dropped after scoring.
            batch = {k: np.concatenate([v, np.repeat(v[-1:], batch_size - n, axis=0)])
                     for k, v in batch.items()}
        yield batch, n


#: Why a report leaves the unaligned MPJPE out (a source whose gt_in_camera_frame is False).
WORLD_FRAME_NOTE = ("the ground truth is not (known to be) in the camera frame (GlobalEgoMocap: the "
                    "studio's world frame; ECHP: unpublished), so unaligned MPJPE is not reported; "
                    "only aligned errors are meaningful")


#: What the report says instead of the visibility split when the records have no `visible`.
NO_VISIBILITY_NOTE = "visibility not recorded by this dataset"
#: Why the uncertainty section is empty for K = 1.
SINGLE_SAMPLE_NOTE = ("K = 1: one sample per frame has no spread, so whether the spread predicts "
                      "the error cannot be measured (evaluate with K >= 2)")
#: ... and when the K samples coincide (a deterministic model: the spread is rounding noise).
COINCIDING_SAMPLES_NOTE = "the K samples coincide (a deterministic model), so their spread ranks nothing"
#: Spread (metres) below which samples count as coinciding: float32 rounding of equal samples.
COINCIDING_SPREAD_M = 1e-6


def _accumulate(per_frame: dict, frame_info: dict, num_samples: int, feet: str, *,
                unaligned: bool = True, pck_threshold_mm: float = MM * DEFAULT_PCK_THRESHOLD_M
                ) -> dict:
    """Per-frame arrays (metres) -> the report dict (mm).

    ``unaligned=False`` (ground truth not in the camera frame) leaves every MPJPE figure None
    and says why under "note". `frame_info["visible"]` (N, J) bool, when present, gives the
    visibility split.
    """
    n = len(frame_info["action"])
    report = {"num_frames": int(n), "num_samples": int(num_samples), "feet": feet,
              "units": "mm"}
    if not unaligned:
        report["note"] = WORLD_FRAME_NOTE
    if n == 0:
        report["summary"] = {"pa_mpjpe_mm": None, "mpjpe_mm": None}
        return report
    if not unaligned:
        per_frame = {k: (np.full_like(v, np.nan) if k.startswith("mpjpe") else v)
                     for k, v in per_frame.items()}
    protocols = {p: {"pa_mpjpe_mm": MM * float(per_frame[f"pa/{p}"].mean()),
                     "mpjpe_mm": MM * float(per_frame[f"mpjpe/{p}"].mean()),
                     "ba_mpjpe_mm": MM * float(per_frame[f"ba/{p}"].mean())}
                 for p in PROTOCOLS}
    report["summary"] = {**protocols["mean_of_samples"],
                         "spread_mm": MM * float(per_frame["spread_joint"].mean())}
    report["protocols"] = protocols
    pa_act = metrics.mean_by_group(MM * per_frame["pa/mean_of_samples"], frame_info["action"],
                                   data.ACTIONS)
    mp_act = metrics.mean_by_group(MM * per_frame["mpjpe/mean_of_samples"],
                                   frame_info["action"], data.ACTIONS)
    report["per_action"] = {a: {"count": pa_act[a]["count"], "pa_mpjpe_mm": pa_act[a]["mean"],
                                "mpjpe_mm": mp_act[a]["mean"]} for a in pa_act}
    names = list(MO2CAP2_JOINT_NAMES)
    pa_j = metrics.mean_per_joint(MM * per_frame["pa_joint"], names)
    mp_j = metrics.mean_per_joint(MM * per_frame["mpjpe_joint"], names)
    sp_j = metrics.mean_per_joint(MM * per_frame["spread_joint"], names)
    ba_j = metrics.mean_per_joint(MM * per_frame["ba_joint"], names)
    report["per_joint"] = {j: {"pa_mpjpe_mm": pa_j[j], "mpjpe_mm": mp_j[j], "spread_mm": sp_j[j],
                               "ba_mpjpe_mm": ba_j[j]}
                           for j in names}
    _add_pck(report, per_frame, pck_threshold_mm)
    report["body_parts"] = _body_parts(per_frame)
    report["visibility"] = _visibility(per_frame, frame_info.get("visible"))
    report["uncertainty"] = _uncertainty(per_frame, num_samples)
    return _drop_nan(report) if not unaligned else report


def _add_pck(report: dict, per_frame: dict, threshold_mm: float) -> None:
    """3D PCK (percent) into each protocol, the summary and per joint; its AUC into the summary."""
    for p in PROTOCOLS:
        report["protocols"][p]["pck"] = float(per_frame[f"pck/{p}"].mean())
    report["summary"]["pck"] = report["protocols"]["mean_of_samples"]["pck"]
    report["summary"]["pck_auc"] = float(per_frame["pck_auc/mean_of_samples"].mean())
    report["summary"]["pck_threshold_mm"] = float(threshold_mm)
    pck_j = metrics.mean_per_joint(per_frame["pck_joint"], list(MO2CAP2_JOINT_NAMES))
    for j, v in pck_j.items():
        report["per_joint"][j]["pck"] = v


def _body_parts(per_frame: dict) -> dict:
    """Lower / upper body figures: whole-body-aligned per-joint errors averaged over the part."""
    out = {}
    for part, idx in BODY_PARTS.items():
        idx = list(idx)
        out[part] = {
            "joints": [MO2CAP2_JOINT_NAMES[i] for i in idx],
            "pa_mpjpe_mm": MM * float(per_frame[f"pa_{part}/mean_of_samples"].mean()),
            "protocols": {p: {"pa_mpjpe_mm": MM * float(per_frame[f"pa_{part}/{p}"].mean())}
                          for p in PROTOCOLS},
            "ba_mpjpe_mm": MM * float(per_frame["ba_joint"][:, idx].mean()),
            "mpjpe_mm": MM * float(per_frame["mpjpe_joint"][:, idx].mean()),
            "spread_mm": MM * float(per_frame["spread_joint"][:, idx].mean()),
            "pck": float(per_frame["pck_joint"][:, idx].mean()),
        }
    return out


def _visibility(per_frame: dict, visible) -> dict:
    """Each joint's errors (a) over the frames where it is visible and where it is hidden."""
    if visible is None:
        return {"recorded": False, "note": NO_VISIBILITY_NOTE}
    visible = np.asarray(visible, bool)
    names = list(MO2CAP2_JOINT_NAMES)
    figures = {"pa_mpjpe_mm": per_frame["pa_joint"], "ba_mpjpe_mm": per_frame["ba_joint"],
               "mpjpe_mm": per_frame["mpjpe_joint"], "spread_mm": per_frame["spread_joint"]}
    splits = {key: metrics.split_per_joint(MM * values, visible, names)
              for key, values in figures.items()}
    per_joint = {}
    for j in names:
        per_joint[j] = {}
        for label, flag in (("visible", "true"), ("hidden", "false")):
            entry = {"count": splits["pa_mpjpe_mm"][j][flag]["count"]}
            entry.update({key: split[j][flag]["mean"] for key, split in splits.items()})
            per_joint[j][label] = entry
    overall = {}
    for label, sel in (("visible", visible), ("hidden", ~visible)):
        n = int(sel.sum())
        overall[label] = {"count": n,
                          "pa_mpjpe_mm": MM * float(per_frame["pa_joint"][sel].mean()) if n else None}
    return {"recorded": True, "all_joints": overall, "per_joint": per_joint}


def _uncertainty(per_frame: dict, num_samples: int) -> dict:
    """Does the spread of the K samples rank the frames (and joints) by their PA error?"""
    names = list(MO2CAP2_JOINT_NAMES)
    spread_frame = per_frame["spread_joint"].mean(axis=-1)
    if num_samples < 2 or float(np.max(spread_frame, initial=0.0)) < COINCIDING_SPREAD_M:
        return {"num_samples": int(num_samples),
                "note": SINGLE_SAMPLE_NOTE if num_samples < 2 else COINCIDING_SAMPLES_NOTE,
                "spearman_frame": None, "spearman_per_joint": {j: None for j in names},
                "tenths": None}
    pa_frame = per_frame["pa/mean_of_samples"]
    tenths = metrics.certainty_tenths(spread_frame, MM * pa_frame)
    return {
        "num_samples": int(num_samples),
        "spearman_frame": metrics.spearman(spread_frame, pa_frame),
        "spearman_per_joint": {j: metrics.spearman(per_frame["spread_joint"][:, i],
                                                   per_frame["pa_joint"][:, i])
                               for i, j in enumerate(names)},
        "tenths": {"count": tenths["count"], "certain_pa_mpjpe_mm": tenths["certain"],
                   "uncertain_pa_mpjpe_mm": tenths["uncertain"]},
    }


def _drop_nan(tree):
    """NaN figures (left out on purpose) -> None, as JSON and the tables expect."""
    if isinstance(tree, dict):
        return {k: _drop_nan(v) for k, v in tree.items()}
    if isinstance(tree, float) and np.isnan(tree):
        return None
    return tree


def _score_source(cfg, source, predict, *, batch_size, num_samples, max_frames, seed, progress,
                  desc):
    """Run `predict(batch, key) -> (K, B, 15, 3)` over a source and build the report."""
    unaligned = bool(getattr(source, "gt_in_camera_frame", True))
    if max_frames is not None:
        source = _Subset(source, max_frames)
    score = memoize(("frame_errors",), lambda: jax.jit(frame_errors))
    # A traced argument: another threshold does not compile again.
    pck_threshold = jnp.float32(cfg.eval.pck_threshold_mm / MM)
    base = jax.random.key(seed)
    chunks, info = [], {"action": [], "subject": [], "index": [], "visible": []}
    total = -(-len(source) // batch_size)
    for b, (batch, n) in enumerate(progress_bar(_eval_batches(cfg, source, batch_size), total=total,
                                                disable=not progress, desc=desc)):
        has_gt = np.asarray(batch["has_gt"][:n], bool)
        if not has_gt.any():
            continue
        samples = predict(batch, jax.random.fold_in(base, b))
        errs = jax.device_get(score(samples, jnp.asarray(batch["gt_joints"]), pck_threshold))
        chunks.append({k: np.asarray(v)[:n][has_gt] for k, v in errs.items()})
        for k in info:
            if k in batch:  # `visible` only where the source records it
                info[k].append(np.asarray(batch[k])[:n][has_gt])
    per_frame = {k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]} if chunks else {}
    visible = info.pop("visible")
    info = {k: (np.concatenate(v) if v else np.zeros(0, np.int64)) for k, v in info.items()}
    if visible:
        info["visible"] = np.concatenate(visible)
    return _accumulate(per_frame, info, num_samples, cfg.eval.feet, unaligned=unaligned,
                       pck_threshold_mm=cfg.eval.pck_threshold_mm)


def evaluate_variables(cfg, model, variables, source, *, num_samples: int, seed: int,
                       max_frames: int | None = None, batch_size: int | None = None,
                       body=None, progress: bool = False) -> dict:
    """Evaluate model variables on a source (no checkpoint or files involved).

    Returns the report dict (see `evaluate`), without run metadata.
    """
    body = body if body is not None else load_body(cfg.body)
    feet = cfg.eval.feet
    batch_size = batch_size or cfg.eval.batch_size

    def build():
        def predict_fn(variables, image, zoom, key):
            out = sample_poses(model, variables, image, zoom, key, num_samples)
            return joints15(body, out.rotmat, out.betas, feet)
        return jax.jit(predict_fn)

    predict_fn = memoize(("predict", model, num_samples, feet, id(body)), build)

    def predict(batch, key):
        return predict_fn(variables, jnp.asarray(batch["image"]), jnp.asarray(batch["zoom"]), key)

    return _score_source(cfg, source, predict, batch_size=batch_size, num_samples=num_samples,
                         max_frames=max_frames, seed=seed, progress=progress, desc="evaluate")


def evaluate(cfg, workdir, *, split: str = "test", num_samples: int | None = None,
             seed: int | None = None, progress: bool = True, step: int | None = None) -> dict:
    """Evaluate a run's latest readable checkpoint (or cfg.eval.checkpoint_step) on a split.

    K = num_samples or cfg.eval.num_samples samples per image; keys from `seed` or
    cfg.eval.seed. Writes workdir/eval_<split>.md and .json and returns the report; with
    `step`, evaluates that checkpoint and writes eval_<split>_step<step>.md / .json instead (a
    learning curve's points, beside the run's own report). The report:
      summary {pa_mpjpe_mm, mpjpe_mm, ba_mpjpe_mm, spread_mm, pck, pck_auc, pck_threshold_mm}
        (protocol (a), the paper's; PCK and its AUC in percent)
      protocols {mean_of_samples | sample_mean | best_of_k: {pa_mpjpe_mm, mpjpe_mm, ba_mpjpe_mm,
        pck}}
      per_action {name: {count, pa_mpjpe_mm, mpjpe_mm}}
      per_joint {name: {pa_mpjpe_mm, mpjpe_mm, spread_mm, ba_mpjpe_mm, pck}}
      body_parts {lower | upper: {joints, pa_mpjpe_mm, protocols {p: {pa_mpjpe_mm}},
        ba_mpjpe_mm, mpjpe_mm, spread_mm, pck}}  (whole-body alignment, part average)
      visibility {recorded: False, note} or {recorded: True, all_joints {visible | hidden:
        {count, pa_mpjpe_mm}}, per_joint {name: {visible | hidden: {count, pa_mpjpe_mm,
        ba_mpjpe_mm, mpjpe_mm, spread_mm}}}}  (counts are frames; all_joints' joint-frames)
      uncertainty {num_samples, spearman_frame, spearman_per_joint {name: rho}, tenths
        {count, certain_pa_mpjpe_mm, uncertain_pa_mpjpe_mm}, note (K = 1 only)}
      note: why MPJPE figures are None, for ground truth outside the camera frame.
      and name, split, step, seed, num_frames, num_samples, feet.
    A figure that cannot be computed (no frame in a group, a constant spread) is None.
    """
    num_samples = int(num_samples or cfg.eval.num_samples)
    seed = cfg.eval.seed if seed is None else int(seed)
    stem = runs.report_stem(split, step)
    variables, step = runs.restore_variables(workdir, cfg, cfg.eval.checkpoint_step if step is None else step)
    # No weak label is read: a run's saved config may name another dataset's file.
    source = data.make_source(cfg.data, split, weak_labels=False)
    report = evaluate_variables(cfg, build_model(cfg), variables, source,
                                num_samples=num_samples, seed=seed,
                                max_frames=cfg.eval.max_frames, progress=progress)
    report = {"name": Path(workdir).name, "split": split, "step": int(step), "seed": seed,
              **report}
    if jax.process_index() == 0:
        runs.write_report(workdir, report, stem)
    return report


def mean_weak_pose(cfg):
    """(rotmat (24, 3, 3), betas (10,)): the training weak labels' mean pose and shape.

    Each joint's rotation is the arithmetic mean of its rotation matrices projected back to
    SO(3) (the chordal L2 mean).
    """
    pose, betas = weak_label_arrays(data.make_source(cfg.data, "train"), max_records=20000)
    rot = np.asarray(project_to_rotation(jnp.asarray(pose.mean(axis=0))), np.float32)
    return rot, betas.mean(axis=0).astype(np.float32)


def mean_pose_baseline(cfg, workdir=None, *, split: str = "test", progress: bool = False) -> dict:
    """The mean training weak-label pose and betas, predicted for every frame, scored as
    `evaluate` scores a model (K = 1, so the three protocols coincide).

    Writes workdir/eval_<split>_mean_pose.md/.json when `workdir` is given.
    """
    rot, betas = mean_weak_pose(cfg)
    body = load_body(cfg.body)
    joints = joints15(body, jnp.asarray(rot)[None], jnp.asarray(betas)[None],
                           cfg.eval.feet)[0]

    def predict(batch, key):
        del key
        return jnp.broadcast_to(joints, (1, len(batch["image"])) + joints.shape)

    report = _score_source(cfg, data.make_source(cfg.data, split, weak_labels=False), predict,
                           batch_size=cfg.eval.batch_size, num_samples=1,
                           max_frames=cfg.eval.max_frames, seed=0, progress=progress,
                           desc="mean pose")
    report = {"name": "mean pose baseline", "split": split, "step": None, "seed": None,
              **report}
    if workdir is not None and jax.process_index() == 0:
        runs.write_report(workdir, report, f"eval_{split}_mean_pose")
    return report


def compare(workdirs: Sequence, *, split: str = "test", names: Sequence[str] | None = None) -> str:
    """A markdown table of several runs side by side (how the ablation tables are made).

    Each entry is a run directory (its eval_<split>.json is read), a report .json file, or an
    already loaded report dict. Columns: PA-MPJPE under the three protocols, MPJPE (a), the
    sample spread, then PA-MPJPE per action when the reports have actions. When any report
    has them, a second table follows (`reports.compare_figures_table`): PA-MPJPE (a) of the lower and upper
    body, 3D PCK and its AUC, PA-MPJPE over visible and hidden joints, the spread-error rank
    correlation and the PA-MPJPE of the most / least certain tenth of frames.
    """
    reports = [w if isinstance(w, dict) else runs.read_report(w, split) for w in workdirs]
    if names is not None:
        if len(names) != len(reports):
            raise ValueError(f"{len(names)} names for {len(reports)} runs")
        reports = [{**r, "name": n} for r, n in zip(reports, names)]
    actions = []
    for r in reports:
        for a in r.get("per_action", {}):
            if a != "unknown" and a not in actions:
                actions.append(a)
    head = (["run", "PA-MPJPE (a)", "PA-MPJPE (b)", "PA-MPJPE (c)", "MPJPE (a)", "spread"]
            + [f"PA {a}" for a in actions])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in reports:
        prot = r.get("protocols", {})
        row = [str(r.get("name", "?"))]
        row += [format_mm(prot.get(p, {}).get("pa_mpjpe_mm")) for p in PROTOCOLS]
        row += [format_mm(r.get("summary", {}).get("mpjpe_mm")),
                format_mm(r.get("summary", {}).get("spread_mm"))]
        row += [format_mm(r.get("per_action", {}).get(a, {}).get("pa_mpjpe_mm")) for a in actions]
        lines.append("| " + " | ".join(row) + " |")
    note = ("\n(a) mean over K samples (paper), (b) per-joint mean of the samples, (c) best of K; "
            "mm.\n")
    return "\n".join(lines) + "\n" + note + compare_figures_table(reports)

