"""Joint sets: the 24 SMPL joints, EgoHMR's 9 lower-body joints, the 15 Mo2Cap2/EgoPW joints.

All index constants are plain tuples (static under ``jit``). The mapping functions are pure
``jax.numpy`` and accept arbitrary leading batch dimensions.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

__all__ = [
    "SMPL_JOINT_NAMES",
    "SMPL_PARENTS",
    "NUM_SMPL_JOINTS",
    "LOWER_BODY_JOINTS",
    "LOWER_BODY_JOINT_NAMES",
    "UPPER_BODY_JOINTS",
    "MO2CAP2_JOINT_NAMES",
    "MO2CAP2_PARENTS",
    "MO2CAP2_BONES",
    "SMPL_TO_MO2CAP2",
    "MO2CAP2_FOOT_SLOTS",
    "SMPL_TOE_VERTICES",
    "FEET_OPTIONS",
    "depth_levels",
    "toe_points",
    "smpl_to_mo2cap2",
]

SMPL_JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck",
    "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hand", "right_hand",
)  # fmt: skip
NUM_SMPL_JOINTS = 24

#: Parent of each SMPL joint; -1 for the root (stored as 4294967295 in official files).
SMPL_PARENTS: tuple[int, ...] = (
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21,
)  # fmt: skip

#: EgoHMR's zoom-in (lower-body) branch joints, in its order: pelvis/global, L hip, L knee,
#: L ankle, L foot, R hip, R knee, R ankle, R foot.
LOWER_BODY_JOINTS: tuple[int, ...] = (0, 1, 4, 7, 10, 2, 5, 8, 11)
LOWER_BODY_JOINT_NAMES: tuple[str, ...] = tuple(SMPL_JOINT_NAMES[j] for j in LOWER_BODY_JOINTS)
#: The complement: joints predicted only by the full-image branch.
UPPER_BODY_JOINTS: tuple[int, ...] = tuple(j for j in range(24) if j not in LOWER_BODY_JOINTS)

MO2CAP2_JOINT_NAMES: tuple[str, ...] = (
    "neck", "right_shoulder", "right_elbow", "right_wrist", "left_shoulder", "left_elbow",
    "left_wrist", "right_hip", "right_knee", "right_ankle", "right_foot", "left_hip",
    "left_knee", "left_ankle", "left_foot",
)  # fmt: skip

#: A tree over the 15 joints (for drawing and bone lengths). The skeleton has no pelvis or
#: spine, so each hip hangs from the shoulder on its side.
MO2CAP2_PARENTS: tuple[int, ...] = (-1, 0, 1, 2, 0, 4, 5, 1, 7, 8, 9, 4, 11, 12, 13)

#: Bones to draw: the tree edges plus the hip-to-hip segment.
MO2CAP2_BONES: tuple[tuple[int, int], ...] = tuple(
    (p, c) for c, p in enumerate(MO2CAP2_PARENTS) if p >= 0
) + ((7, 11),)

#: SMPL joint for each Mo2Cap2 joint, matched by name (feet are SMPL's foot joints 11 / 10).
SMPL_TO_MO2CAP2: tuple[int, ...] = (12, 17, 19, 21, 16, 18, 20, 2, 5, 8, 11, 1, 4, 7, 10)

#: Mo2Cap2 slots of (left foot, right foot): the ones the toe option replaces.
MO2CAP2_FOOT_SLOTS: tuple[int, int] = (14, 10)

#: Default toe vertices for SMPL's 6890-vertex topology: (left, right) x (big toe, small toe),
#: the toe-tip vertices used as toe keypoints by the common SMPL landmark sets (OpenPose
#: BODY_25 big/small toes). A toe point is the mean of its side's vertices. EgoHMR's code
#: uses means of foot vertices; its exact vertex set is not published, so this is our choice.
SMPL_TOE_VERTICES: tuple[tuple[int, ...], tuple[int, ...]] = ((3216, 3226), (6617, 6624))

#: ``"joints"``: SMPL's foot joints; ``"toes"``: toe points from vertices.
FEET_OPTIONS = ("joints", "toes")


def depth_levels(parents) -> tuple[tuple[int, ...], ...]:
    """Group joints by depth in the kinematic tree.

    Args:
      parents: sequence of parent indices, -1 for the root; every parent must come before
        its child.
    Returns:
      Tuple of levels; level 0 is ``(root,)``, level ``d`` holds the joints at depth ``d`` in
      increasing index order. SMPL has 9 levels.
    Raises:
      ValueError: if there is not exactly one root or a parent does not precede its child.
    """
    parents = [int(p) for p in parents]
    depth = []
    for j, p in enumerate(parents):
        if p < 0:
            if j != 0:
                raise ValueError(f"kinematic tree: joint {j} is a second root (only joint 0 may be the root)")
            depth.append(0)
        elif p >= j:
            raise ValueError(f"kinematic tree: parent {p} of joint {j} does not precede it")
        else:
            depth.append(depth[p] + 1)
    if not parents or parents[0] >= 0:
        raise ValueError("kinematic tree: joint 0 must be the root (parent -1)")
    return tuple(tuple(j for j, d in enumerate(depth) if d == level) for level in range(max(depth) + 1))


def toe_points(vertices, toe_vertices):
    """Toe points as means of vertex sets.

    Args:
      vertices: (..., V, 3).
      toe_vertices: (2, K) integer vertex indices, row 0 left, row 1 right.
    Returns:
      (..., 2, 3): (left toe, right toe).
    """
    idx = jnp.asarray(toe_vertices)
    if idx.ndim != 2 or idx.shape[0] != 2:
        raise ValueError(f"toe_vertices: expected shape (2, K), got {tuple(idx.shape)}")
    picked = jnp.take(vertices, idx.reshape(-1), axis=-2)  # (..., 2K, 3)
    picked = picked.reshape(picked.shape[:-2] + idx.shape + (3,))
    return jnp.mean(picked, axis=-2)


def smpl_to_mo2cap2(joints, vertices=None, toe_vertices=None, feet: str = "joints"):
    """Map SMPL joints to the 15 Mo2Cap2/EgoPW joints.

    Args:
      joints: (..., 24, 3) SMPL joints.
      vertices: (..., V, 3); needed only for ``feet="toes"``.
      toe_vertices: (2, K) left/right toe vertex indices (``model.toe_vertices``); needed
        only for ``feet="toes"``.
      feet: ``"joints"`` uses SMPL's foot joints; ``"toes"`` replaces the two feet by the
        toe points (means of ``toe_vertices``), as EgoHMR's evaluation does.
    Returns:
      (..., 15, 3) in ``MO2CAP2_JOINT_NAMES`` order.
    """
    if feet not in FEET_OPTIONS:
        raise ValueError(f"feet: expected one of {FEET_OPTIONS}, got {feet!r}")
    if jnp.shape(joints)[-2:] != (24, 3):
        raise ValueError(f"joints: expected shape (..., 24, 3), got {tuple(jnp.shape(joints))}")
    out = jnp.take(joints, np.asarray(SMPL_TO_MO2CAP2), axis=-2)
    if feet == "toes":
        if vertices is None or toe_vertices is None:
            raise ValueError('feet="toes" needs both vertices and toe_vertices')
        toes = toe_points(vertices, toe_vertices)
        toes = jnp.broadcast_to(toes, out.shape[:-2] + (2, 3))
        left, right = MO2CAP2_FOOT_SLOTS
        out = out.at[..., left, :].set(toes[..., 0, :]).at[..., right, :].set(toes[..., 1, :])
    return out
