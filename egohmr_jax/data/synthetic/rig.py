"""The head-mounted camera rig and the change to camera-frame ground truth (pure numpy).

World frame: SMPL's, y up, metres. Head frame: the head joint's global rotation (at rest:
x = the body's left, y = up, z = forward). Camera frame: OpenCV (x right, y down, z along the
optical axis). The camera hangs rigidly in front of the head, pitched down so that it sees
the wearer's body, as the EgoPW / Mo2Cap2 / ECHP rigs do.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .motion import euler_to_matrix

# A camera looking straight ahead from the head: its x is the head's -x (the body's right),
# its y the head's -y (down), its z the head's z (forward).
_HEAD_FROM_LEVEL_CAMERA = np.array([[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]])


@dataclasses.dataclass(frozen=True)
class Rig:
    """One subject's mount: ``offset`` (3,) metres in the head frame, angles in degrees.

    pitch_deg > 0 tilts the optical axis down from the head's forward direction (90 = straight
    down for an upright head; more looks back at the body); yaw_deg is a small mounting
    error; roll_deg turns the camera about its optical axis: 0 keeps the image's top edge
    towards the sky when level (so, looking down, the wearer appears at the bottom), 180 puts
    the wearer's shoulders at the top of the image with the legs running down it, the layout
    of Mo2Cap2 / EgoPW footage.
    """

    offset: tuple[float, float, float]
    pitch_deg: float
    yaw_deg: float = 0.0
    roll_deg: float = 0.0

    def head_from_camera(self) -> np.ndarray:
        """(3, 3) rotation whose columns are the camera axes in the head frame."""
        tilt = euler_to_matrix(np.radians([self.pitch_deg, self.yaw_deg, 0.0]))
        spin = euler_to_matrix(np.radians([0.0, 0.0, self.roll_deg]))  # about the camera's z
        return tilt @ _HEAD_FROM_LEVEL_CAMERA @ spin


def sample_rig(rng: np.random.Generator, offset, pitch_deg_range, jitter_m: float, jitter_deg: float, roll_deg: float = 180.0) -> Rig:
    """Per-subject mount: the nominal offset, a pitch from the range and the roll, plus jitter."""
    off = np.asarray(offset, dtype=np.float64) + rng.normal(0, jitter_m, 3)
    return Rig(
        offset=tuple(float(v) for v in off),
        pitch_deg=float(rng.uniform(*pitch_deg_range)),
        yaw_deg=float(rng.normal(0, jitter_deg)),
        roll_deg=float(roll_deg + rng.normal(0, jitter_deg)),
    )


def camera_in_world(head_position, head_rotation, rig: Rig):
    """World pose of the camera.

    Args:
      head_position: (..., 3) world position of the head joint.
      head_rotation: (..., 3, 3) global rotation of the head joint.
    Returns (world_from_camera (..., 3, 3), camera_position (..., 3)).
    """
    world_from_camera = head_rotation @ rig.head_from_camera()
    position = head_position + np.einsum("...ij,j->...i", head_rotation, np.asarray(rig.offset))
    return world_from_camera, position


def world_to_camera(points, world_from_camera, camera_position):
    """World points (..., N, 3) -> camera-frame points, for per-frame poses (..., 3, 3)/(..., 3)."""
    return np.einsum("...ji,...nj->...ni", world_from_camera, points - camera_position[..., None, :])


def params_to_camera_frame(global_orient, transl, root_joint, world_from_camera, camera_position):
    """Re-express SMPL's global parameters in the camera frame.

    SMPL places vertices as R_g (v - j0) + j0 + transl, with j0 the rest pelvis joint (which
    depends on the betas). With camera-from-world C and camera position p the camera-frame
    body is C R_g (v - j0) + C (j0 + transl - p), so the new orientation is C R_g and the new
    translation C (j0 + transl - p) - j0.

    Args:
      global_orient: (..., 3, 3) world root rotation; transl: (..., 3) world translation;
      root_joint: (..., 3) j0; world_from_camera (..., 3, 3); camera_position (..., 3).
    Returns (global_orient_cam (..., 3, 3), transl_cam (..., 3)).
    """
    cam_from_world = np.swapaxes(world_from_camera, -1, -2)
    orient = cam_from_world @ global_orient
    moved = np.einsum("...ij,...j->...i", cam_from_world, root_joint + transl - camera_position)
    return orient, moved - root_joint
