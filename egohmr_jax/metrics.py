"""Joint-error metrics: MPJPE, PA-MPJPE (Umeyama similarity alignment), BA-MPJPE (bone
lengths aligned, then Procrustes), 3D PCK and its AUC, and aggregation (per group, per joint,
split by a per-joint mask, rank correlation, the most / least certain tenth).

The error functions take joint arrays of shape (..., J, 3) in any length unit and return
errors in the same unit (the evaluation converts metres to mm only when it writes a report).
Leading batch dimensions are arbitrary. They accept numpy or JAX arrays and are jittable.
The aggregation functions (`mean_by_group` and below) are numpy, on per-frame results.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import jax.numpy as jnp
import numpy as np


def _check_joints(pred, gt):
    pred = jnp.asarray(pred)
    gt = jnp.asarray(gt)
    if pred.shape != gt.shape:
        raise ValueError(f"pred and gt must have the same shape, got {pred.shape} and {gt.shape}")
    if pred.ndim < 2 or pred.shape[-1] != 3:
        raise ValueError(f"joint arrays must be (..., J, 3), got {pred.shape}")
    dtype = jnp.result_type(pred.dtype, gt.dtype, jnp.float32)
    return pred.astype(dtype), gt.astype(dtype)


def joint_errors(pred, gt):
    """Euclidean distance per joint. (..., J, 3), (..., J, 3) -> (..., J)."""
    pred, gt = _check_joints(pred, gt)
    return jnp.linalg.norm(pred - gt, axis=-1)


def mpjpe(pred, gt):
    """Mean per-joint position error without any alignment. (..., J, 3) -> (...,)."""
    return joint_errors(pred, gt).mean(axis=-1)


def similarity_align(pred, gt):
    """Align `pred` to `gt` by the least-squares similarity transform (Umeyama 1991).

    Finds scale s, rotation R (det R = +1, so a reflection is never used even when it would
    fit better) and translation t minimising sum_j |s R pred_j + t - gt_j|^2, per frame.

    Args:
      pred, gt: (..., J, 3).
    Returns:
      (..., J, 3) the aligned prediction.
    """
    pred, gt = _check_joints(pred, gt)
    mu_p = pred.mean(axis=-2, keepdims=True)
    mu_g = gt.mean(axis=-2, keepdims=True)
    p = pred - mu_p
    g = gt - mu_g
    # Cross-covariance sum_j g_j p_j^T; its SVD gives the optimal rotation.
    cov = jnp.einsum("...ji,...jk->...ik", g, p)
    u, sing, vt = jnp.linalg.svd(cov)
    det_sign = jnp.sign(jnp.linalg.det(u) * jnp.linalg.det(vt))
    # A zero determinant (degenerate, e.g. collinear joints) must not zero out the rotation.
    det_sign = jnp.where(det_sign == 0, 1.0, det_sign).astype(pred.dtype)
    correction = jnp.concatenate(
        [jnp.ones(det_sign.shape + (2,), pred.dtype), det_sign[..., None]], axis=-1)
    rot = jnp.einsum("...ij,...j,...jk->...ik", u, correction, vt)
    var_p = jnp.sum(p * p, axis=(-2, -1))
    tiny = jnp.finfo(pred.dtype).tiny
    scale = jnp.sum(sing * correction, axis=-1) / jnp.maximum(var_p, tiny)
    return scale[..., None, None] * jnp.einsum("...ik,...jk->...ji", rot, p) + mu_g


def pa_joint_errors(pred, gt):
    """Per-joint error after per-frame similarity alignment. (..., J, 3) -> (..., J)."""
    return joint_errors(similarity_align(pred, gt), gt)


def pa_mpjpe(pred, gt):
    """Procrustes-aligned MPJPE: Umeyama similarity (scale, rotation, translation) per frame.

    (..., J, 3), (..., J, 3) -> (...,) in the input's unit.
    """
    return pa_joint_errors(pred, gt).mean(axis=-1)


def bone_align(joints, reference, parents: Sequence[int]):
    """Give `joints` the bone lengths of `reference`, keeping their root and bone directions.

    Each joint j with parent p = parents[j] is placed at new[p] + |ref_j - ref_p| times the
    unit direction of joints_j - joints_p (parents before children; the root, parent -1,
    stays). `reference` is (..., J, 3) joints whose bones give the lengths (broadcast against
    `joints`, so one reference skeleton may serve every frame).
    """
    joints = jnp.asarray(joints)
    reference = jnp.broadcast_to(jnp.asarray(reference, joints.dtype), joints.shape)
    if len(parents) != joints.shape[-2]:
        raise ValueError(f"{len(parents)} parents for {joints.shape[-2]} joints")
    placed = [None] * len(parents)
    for j, p in enumerate(parents):
        if p < 0:
            placed[j] = joints[..., j, :]
            continue
        if not 0 <= p < j:
            raise ValueError(f"parents must list a parent before its child; joint {j} has {p}")
        bone = joints[..., j, :] - joints[..., p, :]
        norm = jnp.linalg.norm(bone, axis=-1, keepdims=True)
        length = jnp.linalg.norm(reference[..., j, :] - reference[..., p, :], axis=-1,
                                 keepdims=True)
        # A zero-length bone has no direction: it keeps zero length rather than NaN.
        placed[j] = placed[p] + bone * (length / jnp.maximum(norm, jnp.finfo(joints.dtype).tiny))
    return jnp.stack(placed, axis=-2)


def ba_joint_errors(pred, gt, parents: Sequence[int], reference=None):
    """Per-joint BA error: bone lengths aligned, then per-frame similarity (Procrustes).

    Both skeletons get the bone lengths of `reference` (GlobalEgoMocap's protocol rescales to
    a fixed mean skeleton); with `reference=None` the prediction gets the ground truth's own
    bone lengths and the ground truth is unchanged. (..., J, 3) -> (..., J).
    """
    pred, gt = _check_joints(pred, gt)
    if reference is None:
        return pa_joint_errors(bone_align(pred, gt, parents), gt)
    return pa_joint_errors(bone_align(pred, reference, parents), bone_align(gt, reference, parents))


def ba_mpjpe(pred, gt, parents: Sequence[int], reference=None):
    """Bone-length-aligned PA-MPJPE (see `ba_joint_errors`). (..., J, 3) -> (...,)."""
    return ba_joint_errors(pred, gt, parents, reference).mean(axis=-1)


def pck(errors, threshold):
    """3D PCK: the percentage of joint errors strictly below `threshold` (same unit).

    MPI-INF-3DHP's 3DPCK (Mehta et al. 2017) counts a joint as correct within 150 mm after
    alignment; strictly below, so a threshold of 0 gives 0 even for a perfect prediction.
    (..., J) errors -> (...,) percent (0-100). Jittable.
    """
    errors = jnp.asarray(errors)
    return 100.0 * jnp.mean((errors < threshold).astype(jnp.result_type(errors, jnp.float32)),
                            axis=-1)


def pck_auc(errors, thresholds):
    """Area under the PCK curve: the mean of `pck` over `thresholds` (1-D, same unit), percent.

    With thresholds 0, 5, ..., 150 mm this is MPI-INF-3DHP's AUC. (..., J) -> (...,). Jittable.
    """
    errors = jnp.asarray(errors)
    thresholds = jnp.asarray(thresholds, errors.dtype)
    below = errors[..., None] < thresholds                       # (..., J, T)
    return 100.0 * jnp.mean(below.astype(errors.dtype), axis=(-2, -1))


def root_align(joints, root_indices: Sequence[int]):
    """Subtract the mean of the `root_indices` joints (e.g. both hips). (..., J, 3) -> same."""
    joints = jnp.asarray(joints)
    root = joints[..., list(root_indices), :].mean(axis=-2, keepdims=True)
    return joints - root


def mean_by_group(values, groups, names: Sequence[str] | Mapping[int, str] | None = None) -> dict:
    """Mean and count of `values` per group id.

    Args:
      values: (N,) per-frame numbers.
      groups: (N,) integer group ids (e.g. action index); ids < 0 are "unknown".
      names: a sequence (id -> names[id]) or mapping naming the groups; otherwise the id
        itself (as a string) names the group.
    Returns:
      {name: {"mean": float, "count": int}} for each group present, in id order.
    """
    values = np.asarray(values, dtype=np.float64)
    groups = np.asarray(groups)
    if values.shape != groups.shape or values.ndim != 1:
        raise ValueError(f"values and groups must be equal-length 1-D arrays, got "
                         f"{values.shape} and {groups.shape}")
    out = {}
    for gid in np.unique(groups):
        gid = int(gid)
        if gid < 0:
            name = "unknown"
        elif isinstance(names, Mapping):
            name = names.get(gid, str(gid))
        elif names is not None and gid < len(names):
            name = names[gid]
        else:
            name = str(gid)
        mask = groups == gid
        out[name] = {"mean": float(values[mask].mean()), "count": int(mask.sum())}
    return out


def mean_per_joint(per_joint_values, joint_names: Sequence[str] | None = None) -> dict:
    """Mean over frames of a (N, J) array -> {joint name: float}."""
    per_joint_values = np.asarray(per_joint_values, dtype=np.float64)
    if per_joint_values.ndim != 2:
        raise ValueError(f"expected (N, J) per-joint values, got {per_joint_values.shape}")
    num_joints = per_joint_values.shape[1]
    if joint_names is None:
        joint_names = [str(j) for j in range(num_joints)]
    if len(joint_names) != num_joints:
        raise ValueError(f"{len(joint_names)} joint names for {num_joints} joints")
    means = per_joint_values.mean(axis=0)
    return {name: float(m) for name, m in zip(joint_names, means)}


def average_ranks(values) -> np.ndarray:
    """Ranks 1..N of a 1-D array, tied values sharing the mean of their ranks (as
    `scipy.stats.rankdata(method="average")`)."""
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 1:
        raise ValueError(f"average_ranks expects a 1-D array, got shape {values.shape}")
    order = np.argsort(values, kind="stable")
    sorted_values = values[order]
    # Start of each run of equal values, and the run each sorted position belongs to.
    starts = np.flatnonzero(np.r_[True, sorted_values[1:] != sorted_values[:-1]])
    ends = np.r_[starts[1:], len(values)]
    run_of = np.repeat(np.arange(len(starts)), ends - starts)
    mean_rank = (starts + ends + 1) / 2.0     # mean of the 1-based ranks starts+1 .. ends
    ranks = np.empty(len(values))
    ranks[order] = mean_rank[run_of]
    return ranks


def spearman(x, y) -> float | None:
    """Spearman rank correlation of two equal-length 1-D arrays (ties: average ranks).

    The Pearson correlation of the average ranks. None when it is undefined: fewer than two
    values, or either array constant (e.g. the spread of K = 1 samples, always zero).
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError(f"spearman expects two equal-length 1-D arrays, got {x.shape} and {y.shape}")
    if len(x) < 2:
        return None
    rx = average_ranks(x) - (len(x) + 1) / 2.0
    ry = average_ranks(y) - (len(y) + 1) / 2.0
    denom = np.sqrt(np.sum(rx * rx) * np.sum(ry * ry))
    if denom == 0:
        return None
    return float(np.clip(np.sum(rx * ry) / denom, -1.0, 1.0))


def certainty_tenths(spread, error) -> dict:
    """Mean error of the most certain and the least certain tenth of frames.

    Frames are ordered by `spread` (N,) (ties keep frame order); the most certain tenth is the
    max(1, N // 10) frames of smallest spread, the least certain the same number of largest.
    Returns {"count": n per tenth, "certain": mean error, "uncertain": mean error}; the means
    are None when N = 0.
    """
    spread = np.asarray(spread, dtype=np.float64)
    error = np.asarray(error, dtype=np.float64)
    if spread.shape != error.shape or spread.ndim != 1:
        raise ValueError(f"certainty_tenths expects two equal-length 1-D arrays, got "
                         f"{spread.shape} and {error.shape}")
    if len(spread) == 0:
        return {"count": 0, "certain": None, "uncertain": None}
    count = max(1, len(spread) // 10)
    order = np.argsort(spread, kind="stable")
    return {"count": int(count), "certain": float(error[order[:count]].mean()),
            "uncertain": float(error[order[-count:]].mean())}


def split_per_joint(per_joint_values, mask, joint_names: Sequence[str] | None = None) -> dict:
    """Per-joint means of (N, J) values over the frames where `mask` (N, J) is True and where
    it is False: {joint: {"true": {"count", "mean"}, "false": {"count", "mean"}}}, a mean
    None when its count is 0."""
    values = np.asarray(per_joint_values, dtype=np.float64)
    mask = np.asarray(mask, dtype=bool)
    if values.ndim != 2 or mask.shape != values.shape:
        raise ValueError(f"expected (N, J) values and an (N, J) mask, got {values.shape} and "
                         f"{mask.shape}")
    names = list(joint_names) if joint_names is not None else [str(j) for j in range(values.shape[1])]
    if len(names) != values.shape[1]:
        raise ValueError(f"{len(names)} joint names for {values.shape[1]} joints")
    out = {}
    for j, name in enumerate(names):
        out[name] = {}
        for label, sel in (("true", mask[:, j]), ("false", ~mask[:, j])):
            n = int(sel.sum())
            out[name][label] = {"count": n, "mean": float(values[sel, j].mean()) if n else None}
    return out
