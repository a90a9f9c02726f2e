"""Procedural motion for the synthetic egocentric benchmark (pure numpy).

Each of the ten ECHP actions is a randomised joint-angle trajectory: a periodic pattern of
anatomical angles (hip flexion, knee flexion, shoulder elevation, ...) with per-subject style
(amplitudes, speed, resting posture, handedness), per-sequence phase and frequency, and slow
per-joint wobble, clipped to human joint limits.

Angle conventions. SMPL's local joint frames are the T-pose world axes: x = the body's left,
y = up, z = forward. A joint's local rotation is R = R_y(a_y) @ R_z(a_z) @ R_x(a_x) (x applied
first). Limits and trajectories are written for the LEFT side; the right side is its mirror
image through the sagittal plane, which keeps a_x and negates a_y and a_z. With this:
hip/knee/ankle flexion are about x (hip flexion negative, knee flexion positive); the
shoulder's a_z raises the arm in the frontal plane (-90 = arm down) and a_y swings it forward
(negative); elbow flexion is a_y (negative); spine and neck flexion are a_x (positive =
forward).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..records import ACTIONS

NUM_JOINTS = 24
_LEFT_RIGHT = ((1, 2), (4, 5), (7, 8), (10, 11), (13, 14), (16, 17), (18, 19), (20, 21), (22, 23))
#: joint -> mirror joint (identity for the midline).
MIRROR = np.arange(NUM_JOINTS)
for _l, _r in _LEFT_RIGHT:
    MIRROR[_l], MIRROR[_r] = _r, _l
_RIGHT = {r for _, r in _LEFT_RIGHT}

# Joint limits in degrees, (min, max) for (a_x, a_y, a_z), left-side convention. Joint 0 is the
# global orientation (its yaw is free; pitch/roll are leans).
_LIMITS_DEG = {
    0: ((-30, 60), (-180, 180), (-25, 25)),
    1: ((-125, 30), (-40, 40), (-25, 50)),  # hip
    4: ((0, 150), (-5, 5), (-5, 5)),  # knee
    7: ((-30, 45), (-20, 20), (-20, 20)),  # ankle
    10: ((-20, 30), (-5, 5), (-5, 5)),  # foot
    3: ((-20, 45), (-30, 30), (-25, 25)),  # spine1
    6: ((-15, 40), (-30, 30), (-20, 20)),  # spine2
    9: ((-15, 40), (-30, 30), (-20, 20)),  # spine3
    12: ((-40, 50), (-50, 50), (-30, 30)),  # neck
    15: ((-30, 40), (-50, 50), (-30, 30)),  # head
    13: ((-15, 15), (-25, 15), (-15, 25)),  # collar
    16: ((-70, 70), (-110, 45), (-95, 150)),  # shoulder
    18: ((-80, 80), (-150, 0), (-10, 10)),  # elbow
    20: ((-60, 60), (-40, 40), (-60, 60)),  # wrist
    22: ((-15, 15), (-20, 20), (-25, 10)),  # hand
}
LIMITS = np.zeros((NUM_JOINTS, 3, 2))
for _j in range(NUM_JOINTS):
    _left = _j if _j not in _RIGHT else int(MIRROR[_j])
    LIMITS[_j] = np.radians(np.array(_LIMITS_DEG[_left], dtype=np.float64))
    if _j in _RIGHT:  # mirror: a_y, a_z change sign, so their intervals flip
        LIMITS[_j, 1:] = -LIMITS[_j, 1:, ::-1]


def euler_to_matrix(angles):
    """(..., 3) angles (a_x, a_y, a_z) in radians -> (..., 3, 3) = R_y @ R_z @ R_x."""
    angles = np.asarray(angles, dtype=np.float64)
    cx, cy, cz = np.cos(angles[..., 0]), np.cos(angles[..., 1]), np.cos(angles[..., 2])
    sx, sy, sz = np.sin(angles[..., 0]), np.sin(angles[..., 1]), np.sin(angles[..., 2])
    one, zero = np.ones_like(cx), np.zeros_like(cx)
    rx = np.stack([one, zero, zero, zero, cx, -sx, zero, sx, cx], -1).reshape(angles.shape[:-1] + (3, 3))
    ry = np.stack([cy, zero, sy, zero, one, zero, -sy, zero, cy], -1).reshape(angles.shape[:-1] + (3, 3))
    rz = np.stack([cz, -sz, zero, sz, cz, zero, zero, zero, one], -1).reshape(angles.shape[:-1] + (3, 3))
    return ry @ rz @ rx


def mirror_angles(angles):
    """Left-convention angles (..., 24, 3) written per joint -> the body's angles: the value a
    trajectory gives joint L is applied to the right joint mirrored (a_x, -a_y, -a_z)."""
    sign = np.array([1.0, -1.0, -1.0])
    out = np.array(angles, dtype=np.float64, copy=True)
    for j in _RIGHT:
        out[..., j, :] = out[..., j, :] * sign
    return out


@dataclasses.dataclass(frozen=True)
class SubjectStyle:
    """Per-subject motion style; drawn once per subject by :func:`sample_style`."""

    amplitude: float  # scales every action's excursions
    speed: float  # scales every action's frequency
    arm_hang_deg: float  # resting shoulder elevation (-90 = straight down)
    elbow_rest_deg: float  # resting elbow flexion (negative)
    knee_rest_deg: float
    lean_deg: float  # resting forward lean of the spine
    right_handed: bool
    wobble_deg: float  # amplitude of slow per-joint wobble


def sample_style(rng: np.random.Generator) -> SubjectStyle:
    return SubjectStyle(
        amplitude=float(rng.uniform(0.75, 1.2)),
        speed=float(rng.uniform(0.8, 1.25)),
        arm_hang_deg=float(rng.uniform(-82, -62)),
        elbow_rest_deg=float(rng.uniform(-35, -8)),
        knee_rest_deg=float(rng.uniform(2, 12)),
        lean_deg=float(rng.uniform(-3, 8)),
        right_handed=bool(rng.random() < 0.8),
        wobble_deg=float(rng.uniform(2, 5)),
    )


def sample_betas(rng: np.random.Generator, num_betas: int = 10) -> np.ndarray:
    """Per-subject shape: the leading components vary most, as in real populations."""
    scale = np.array([1.4, 1.2, 1.0, 0.8] + [0.5] * max(0, num_betas - 4))[:num_betas]
    return np.clip(rng.normal(0, 1, num_betas) * scale, -2.5, 2.5).astype(np.float32)


# ---- the ten actions: (t seconds (T,), style, params) -> left-convention degrees (T, 24, 3) ----


def _base(style: SubjectStyle, n: int) -> np.ndarray:
    a = np.zeros((n, NUM_JOINTS, 3))
    for side in (16, 17):
        a[:, side, 2] = style.arm_hang_deg
        a[:, side, 1] = -8  # arms slightly in front of the body
    for side in (18, 19):
        a[:, side, 1] = style.elbow_rest_deg
    for side in (4, 5):
        a[:, side, 0] = style.knee_rest_deg
    for side in (1, 2):
        a[:, side, 0] = -0.5 * style.knee_rest_deg
    a[:, 3, 0] = style.lean_deg
    return a


def _pulse(phase, sharpness=3.0):
    """Periodic bump in [0, 1], peaked once per cycle."""
    return ((1 + np.cos(phase)) / 2) ** sharpness


def _squatting(t, s, p, rng):
    a = _base(s, len(t))
    depth = p["depth"] * s.amplitude
    q = (1 - np.cos(2 * np.pi * p["freq"] * t + p["phase"])) / 2 * depth
    for hip, knee, ankle in ((1, 4, 7), (2, 5, 8)):
        a[:, hip, 0] += -105 * q
        a[:, knee, 0] += 125 * q
        a[:, ankle, 0] += -28 * q
    a[:, 3, 0] += 25 * q
    a[:, 6, 0] += 10 * q
    a[:, 0, 0] += 20 * q
    for sh, el in ((16, 18), (17, 19)):
        a[:, sh, 1] += -75 * q * p["arms_forward"]
        a[:, sh, 2] += 65 * q * p["arms_forward"]
        a[:, el, 1] += 10 * q
    return a


def _walking(t, s, p, rng):
    a = _base(s, len(t))
    ph = 2 * np.pi * p["freq"] * t + p["phase"]
    amp = s.amplitude * p["stride"]
    for side, off in ((0, 0.0), (1, np.pi)):
        hip, knee, ankle, sh, el = (1, 4, 7, 16, 18) if side == 0 else (2, 5, 8, 17, 19)
        sw = np.sin(ph + off)
        a[:, hip, 0] += -28 * amp * sw
        a[:, knee, 0] += 45 * amp * np.clip(np.sin(ph + off + 1.2), 0, None) ** 1.5
        a[:, ankle, 0] += 12 * amp * np.sin(ph + off - 0.8)
        a[:, sh, 1] += 22 * amp * sw  # arms swing against the legs
        a[:, el, 1] += -12 * amp * (1 + sw) / 2
    a[:, 3, 1] += 6 * amp * np.sin(ph)
    a[:, 0, 2] += 3 * amp * np.sin(ph)
    a[:, 0, 0] += 4
    return a


def _dancing(t, s, p, rng):
    a = _base(s, len(t))
    amp = s.amplitude
    f1, f2 = p["freq"], p["freq"] * p["ratio"]
    ph1 = 2 * np.pi * f1 * t + p["phase"]
    ph2 = 2 * np.pi * f2 * t + p["phase2"]
    bounce = (1 - np.cos(2 * ph1)) / 2
    for hip, knee, ankle in ((1, 4, 7), (2, 5, 8)):
        a[:, hip, 0] += -25 * bounce * amp
        a[:, knee, 0] += 40 * bounce * amp
        a[:, ankle, 0] += -10 * bounce * amp
    a[:, 0, 2] += 10 * amp * np.sin(ph1)  # hip sway
    a[:, 3, 2] += -8 * amp * np.sin(ph1)
    a[:, 6, 1] += 15 * amp * np.sin(ph2)
    for k, (sh, el) in enumerate(((16, 18), (17, 19))):
        off = 0 if k == 0 else p["arm_offset"]
        a[:, sh, 2] += p["arm_height"] + 50 * amp * np.sin(ph2 + off)
        a[:, sh, 1] += -30 + 35 * amp * np.cos(ph1 + off)
        a[:, el, 1] += -50 * amp * (1 + np.sin(ph2 + off + 0.7)) / 2
    a[:, 1, 2] += 10 * amp * np.clip(np.sin(ph1), 0, None)
    a[:, 2, 2] += 10 * amp * np.clip(-np.sin(ph1), 0, None)
    return a


def _stretching(t, s, p, rng):
    a = _base(s, len(t))
    ph = 2 * np.pi * p["freq"] * t + p["phase"]
    q = (1 - np.cos(ph)) / 2 * s.amplitude
    side = np.sin(ph / 2)
    kind = p["kind"]
    if kind == 0:  # arms overhead and lean sideways
        for sh, el in ((16, 18), (17, 19)):
            a[:, sh, 2] += (140 - s.arm_hang_deg) * q  # from hanging to overhead
            a[:, el, 1] += 20 * q
        a[:, 3, 2] += 18 * side * q
        a[:, 6, 2] += 12 * side * q
    elif kind == 1:  # arms out to the sides, twist the trunk
        for sh in (16, 17):
            a[:, sh, 2] += (0 - s.arm_hang_deg) * q
        for sp in (3, 6, 9):
            a[:, sp, 1] += 22 * side * q
    else:  # forward bend with arms reaching down
        for sp in (3, 6, 9):
            a[:, sp, 0] += 30 * q
        a[:, 0, 0] += 35 * q
        for sh in (16, 17):
            a[:, sh, 1] += -50 * q
        for hip in (1, 2):
            a[:, hip, 0] += -10 * q
    return a


def _waving(t, s, p, rng):
    a = _base(s, len(t))
    ph = 2 * np.pi * p["freq"] * t + p["phase"]
    sh, el, wr = (17, 19, 21) if p["right"] else (16, 18, 20)
    raise_q = np.clip(p["hold"] + 0.3 * np.sin(2 * np.pi * 0.2 * t), 0, 1)
    a[:, sh, 2] = s.arm_hang_deg + (p["height"] - s.arm_hang_deg) * raise_q
    a[:, sh, 1] = -25 + 12 * np.sin(ph) * s.amplitude
    a[:, el, 1] = -70 + 30 * np.sin(ph) * s.amplitude
    a[:, wr, 2] = 20 * np.sin(ph + 0.5)
    a[:, 9, 2] += 4 * np.sin(ph)
    return a


def _boxing(t, s, p, rng):
    a = _base(s, len(t))
    ph = 2 * np.pi * p["freq"] * t + p["phase"]
    for hip, knee in ((1, 4), (2, 5)):
        a[:, hip, 0] += -15
        a[:, knee, 0] += 25
    for k, (sh, el) in enumerate(((16, 18), (17, 19))):
        punch = _pulse(ph + k * np.pi, p["sharp"]) * s.amplitude
        a[:, sh, 1] = -75 + 10 * punch
        a[:, sh, 2] = -35 + 35 * punch
        a[:, el, 1] = -125 + 110 * punch
        a[:, el, 0] = 40
    a[:, 3, 1] += 15 * np.sin(ph) * s.amplitude
    a[:, 6, 1] += 10 * np.sin(ph) * s.amplitude
    a[:, 3, 0] += 10
    return a


def _kicking(t, s, p, rng):
    a = _base(s, len(t))
    ph = 2 * np.pi * p["freq"] * t + p["phase"]
    kick = _pulse(ph, 2.0) * s.amplitude * p["height"]
    hip, knee, ankle = (2, 5, 8) if p["right"] else (1, 4, 7)
    stance_hip, stance_knee = (1, 4) if p["right"] else (2, 5)
    chamber = _pulse(ph + 0.9, 2.0)
    a[:, hip, 0] += -85 * kick
    a[:, knee, 0] += 70 * chamber + 10 * kick
    a[:, ankle, 0] += 25 * kick
    a[:, stance_knee, 0] += 12 * kick
    a[:, stance_hip, 0] += -8 * kick
    a[:, 3, 0] += -8 * kick
    for sh in (16, 17):
        a[:, sh, 2] += 45 * kick
    return a


def _touching(t, s, p, rng):
    a = _base(s, len(t))
    ph = 2 * np.pi * p["freq"] * t + p["phase"]
    q = (1 - np.cos(ph)) / 2 * s.amplitude
    low = p["low"]  # 0 = touch ahead at chest height, 1 = bend to touch the knees/floor
    for sp in (3, 6, 9):
        a[:, sp, 0] += (8 + 25 * low) * q
    a[:, 0, 0] += 30 * low * q
    for hip, knee in ((1, 4), (2, 5)):
        a[:, hip, 0] += -25 * low * q
        a[:, knee, 0] += 35 * low * q
    arms = (16, 18), (17, 19)
    for k, (sh, el) in enumerate(arms):
        use = 1.0 if (p["both"] or (k == 1) == p["right"]) else 0.2
        a[:, sh, 1] += -70 * q * use
        a[:, sh, 2] += (60 * (1 - low) + 10) * q * use
        a[:, el, 1] += 10 * q * use
    return a


def _clamping(t, s, p, rng):
    a = _base(s, len(t))
    ph = 2 * np.pi * p["freq"] * t + p["phase"]
    close = (1 + np.cos(ph)) / 2 * s.amplitude  # hands come together in front
    for sh, el in ((16, 18), (17, 19)):
        a[:, sh, 2] = -60 + p["height"]
        a[:, sh, 1] = -45 - 40 * close
        a[:, el, 1] = -45 - 25 * (1 - close)
        a[:, el, 0] = 30
    a[:, 3, 0] += 6
    return a


def _knocking(t, s, p, rng):
    a = _base(s, len(t))
    ph = 2 * np.pi * p["freq"] * t + p["phase"]
    sh, el, wr = (17, 19, 21) if p["right"] else (16, 18, 20)
    a[:, sh, 1] = -75
    a[:, sh, 2] = -20 + p["height"]
    a[:, el, 1] = -95 + 28 * _pulse(ph, 2.5) * s.amplitude
    a[:, wr, 1] = 15 * np.sin(ph)
    a[:, 3, 0] += 5
    return a


def _params(action: str, rng: np.random.Generator) -> dict:
    u = rng.uniform
    common = {"phase": u(0, 2 * np.pi), "right": bool(rng.random() < 0.5)}
    table = {
        "squatting": {"freq": u(0.25, 0.45), "depth": u(0.55, 0.95), "arms_forward": u(0.0, 1.0)},
        "walking": {"freq": u(0.8, 1.0), "stride": u(0.7, 1.2)},
        "dancing": {
            "freq": u(0.5, 1.0), "ratio": u(1.3, 2.2), "phase2": u(0, 2 * np.pi),
            "arm_offset": u(0, 2 * np.pi), "arm_height": u(10, 80),
        },
        "stretching": {"freq": u(0.15, 0.3), "kind": int(rng.integers(0, 3))},
        "waving": {"freq": u(1.2, 2.2), "height": u(40, 120), "hold": u(0.7, 1.0)},
        "boxing": {"freq": u(0.8, 1.5), "sharp": u(2.0, 5.0)},
        "kicking": {"freq": u(0.35, 0.6), "height": u(0.6, 1.0)},
        "touching": {"freq": u(0.2, 0.4), "low": u(0, 1), "both": bool(rng.random() < 0.4)},
        "clamping": {"freq": u(1.2, 2.5), "height": u(-10, 40)},
        "knocking": {"freq": u(1.5, 3.0), "height": u(0, 40)},
    }  # fmt: skip
    return {**common, **table[action]}


_ACTION_FNS = {
    "squatting": _squatting, "walking": _walking, "dancing": _dancing,
    "stretching": _stretching, "waving": _waving, "boxing": _boxing, "kicking": _kicking,
    "touching": _touching, "clamping": _clamping, "knocking": _knocking,
}  # fmt: skip


def _wobble(t, rng, amp_deg):
    """Slow smooth per-joint-angle noise (sum of two random low-frequency sines)."""
    freq = rng.uniform(0.05, 0.6, (2, NUM_JOINTS, 3))
    phase = rng.uniform(0, 2 * np.pi, (2, NUM_JOINTS, 3))
    amp = rng.uniform(0.3, 1.0, (2, NUM_JOINTS, 3)) * amp_deg
    tt = t[:, None, None, None]
    return (amp * np.sin(2 * np.pi * freq * tt + phase)).sum(axis=1)


def action_angles(
    action: str, t: np.ndarray, style: SubjectStyle, rng: np.random.Generator,
    neck_flexion_deg: tuple[float, float] = (-5.0, 15.0),
) -> np.ndarray:
    """Joint angles (T, 24, 3) radians for the body (mirrored, clipped to :data:`LIMITS`).

    Args:
      action: one of :data:`ACTIONS`.
      t: (T,) times in seconds; the speed of the style scales them.
      style: the subject's :class:`SubjectStyle`.
      rng: source of the per-sequence randomness (phase, frequency, variant).
      neck_flexion_deg: (lo, hi) range of the sequence's forward bow of the neck (head
        posture: positive looks down).
    """
    if action not in _ACTION_FNS:
        raise ValueError(f"unknown action {action!r}; expected one of {ACTIONS}")
    t = np.asarray(t, dtype=np.float64) * style.speed
    params = _params(action, rng)
    deg = _ACTION_FNS[action](t, style, params, rng)
    deg = deg + _wobble(t, rng, style.wobble_deg)
    # Head and neck: a wearer mostly looks ahead and a little down, with slow glances.
    deg[:, 12, 0] += rng.uniform(*neck_flexion_deg)
    deg[:, 15, 1] += 12 * np.sin(2 * np.pi * rng.uniform(0.05, 0.2) * t + rng.uniform(0, 6.3))
    deg[:, 0, 1] += rng.uniform(-180, 180)  # heading in the room
    rad = mirror_angles(np.radians(deg))
    return np.clip(rad, LIMITS[..., 0], LIMITS[..., 1])


def angles_to_pose(angles: np.ndarray) -> np.ndarray:
    """(..., 24, 3) radians -> (..., 24, 3, 3) local rotation matrices, global first."""
    return euler_to_matrix(angles)


def global_rotations(pose: np.ndarray, parents) -> np.ndarray:
    """Local rotations (..., J, 3, 3) -> world rotation of every joint (..., J, 3, 3)."""
    out = np.empty_like(pose)
    for j, p in enumerate(parents):
        out[..., j, :, :] = pose[..., j, :, :] if p < 0 else out[..., p, :, :] @ pose[..., j, :, :]
    return out
