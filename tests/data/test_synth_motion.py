"""Procedural motion and the camera rig of the synthetic benchmark (pure numpy)."""

import numpy as np
import pytest

from egohmr_jax.data import synthetic
from egohmr_jax.data.synthetic import motion, rig
from egohmr_jax.smpl.skeletons import SMPL_PARENTS

T = np.arange(60) / 15.0


def _angles(action, seed=0, style_seed=0):
    style = motion.sample_style(np.random.default_rng(style_seed))
    return motion.action_angles(action, T, style, np.random.default_rng(seed))


def test_actions_are_echp_actions_and_match_data_package():
    assert synthetic.ACTIONS == ("squatting", "walking", "dancing", "stretching", "waving", "boxing", "kicking", "touching", "clamping", "knocking")
    from egohmr_jax import data

    assert tuple(data.ACTIONS) == synthetic.ACTIONS


@pytest.mark.parametrize("action", motion.ACTIONS)
def test_every_action_moves_within_joint_limits(action):
    ang = _angles(action)
    assert ang.shape == (len(T), 24, 3) and np.isfinite(ang).all()
    assert (ang >= motion.LIMITS[..., 0] - 1e-12).all() and (ang <= motion.LIMITS[..., 1] + 1e-12).all()
    # The body (not just the heading) moves: some limb angle changes by > 15 degrees.
    limbs = np.degrees(ang[:, 1:])
    assert (limbs.max(0) - limbs.min(0)).max() > 15
    pose = motion.angles_to_pose(ang)
    np.testing.assert_allclose(pose @ np.swapaxes(pose, -1, -2), np.broadcast_to(np.eye(3), pose.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(pose), 1.0, atol=1e-12)


def test_limits_are_mirror_images():
    for left, right in ((1, 2), (16, 17), (18, 19), (4, 5)):
        np.testing.assert_allclose(motion.LIMITS[right, 0], motion.LIMITS[left, 0])
        np.testing.assert_allclose(motion.LIMITS[right, 1:], -motion.LIMITS[left, 1:, ::-1])


def test_angle_conventions():
    """Hip flexion (negative a_x) swings the leg forward (+z); knee flexion (positive) back;
    elbow flexion (negative a_y on the left) brings the forearm forward."""
    down = np.array([0.0, -1.0, 0.0])
    assert (motion.euler_to_matrix([np.radians(-60), 0, 0]) @ down)[2] > 0.8
    assert (motion.euler_to_matrix([np.radians(60), 0, 0]) @ down)[2] < -0.8
    assert (motion.euler_to_matrix([0, np.radians(-60), 0]) @ np.array([1.0, 0, 0]))[2] > 0.8
    # The right side mirrors the left: -a_y on the right also brings the right forearm forward.
    mirrored = motion.mirror_angles(np.tile(np.radians([0.0, -60.0, 0.0]), (24, 1)))
    assert (motion.euler_to_matrix(mirrored[19]) @ np.array([-1.0, 0, 0]))[2] > 0.8


def test_action_signatures():
    walk = np.degrees(_angles("walking"))
    assert np.corrcoef(walk[:, 1, 0], walk[:, 2, 0])[0, 1] < -0.5  # legs in anti-phase
    squat = np.degrees(_angles("squatting"))
    assert squat[:, 4, 0].max() > 50 and squat[:, 1, 0].min() < -40
    kick = np.degrees(_angles("kicking"))
    assert min(kick[:, 1, 0].min(), kick[:, 2, 0].min()) < -35


def test_motion_is_deterministic_and_varies_with_seed_and_style():
    np.testing.assert_array_equal(_angles("dancing", 3), _angles("dancing", 3))
    assert np.abs(_angles("dancing", 3) - _angles("dancing", 4)).max() > 0.1
    assert np.abs(_angles("boxing", 3, 0) - _angles("boxing", 3, 1)).max() > 0.05


def test_unknown_action():
    with pytest.raises(ValueError, match="unknown action 'jumping'"):
        motion.action_angles("jumping", T, motion.sample_style(np.random.default_rng(0)), np.random.default_rng(0))


def test_global_rotations_chain_the_parents():
    pose = motion.angles_to_pose(_angles("waving"))[:2]
    g = motion.global_rotations(pose, SMPL_PARENTS)
    head = pose[:, 0] @ pose[:, 3] @ pose[:, 6] @ pose[:, 9] @ pose[:, 12] @ pose[:, 15]
    np.testing.assert_allclose(g[:, 15], head, atol=1e-12)


def test_betas_and_styles_vary_per_subject():
    b = np.stack([motion.sample_betas(np.random.default_rng(i)) for i in range(50)])
    assert b.shape == (50, 10) and np.abs(b).max() <= 2.5 and b[:, 0].std() > 0.7


def test_rig_looks_down_at_the_body():
    """Upright head: the optical axis points down, image-up points at the wearer (roll 180)."""
    r = rig.Rig(offset=(0.0, 0.08, 0.13), pitch_deg=90.0, roll_deg=180.0)
    R, p = rig.camera_in_world(np.array([0.0, 1.5, 0.0]), np.eye(3), r)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) > 0
    np.testing.assert_allclose(R[:, 2], [0, -1, 0], atol=1e-12)  # z_cam = down
    np.testing.assert_allclose(R[:, 1], [0, 0, 1], atol=1e-12)  # image down = forward
    np.testing.assert_allclose(p, [0.0, 1.58, 0.13])
    pelvis = rig.world_to_camera(np.array([[0.0, 0.9, 0.0]]), R, p)[0]
    assert pelvis[2] > 0.6 and pelvis[1] < 0  # in front of the lens, towards the image top


def test_params_to_camera_frame_moves_the_body_rigidly():
    rng = np.random.default_rng(0)
    R_g = motion.euler_to_matrix(rng.uniform(-1, 1, 3))
    transl, j0 = rng.normal(0, 1, 3), rng.normal(0, 0.1, 3)
    C = motion.euler_to_matrix(rng.uniform(-1, 1, 3))  # world_from_camera
    p = rng.normal(0, 1, 3)
    v = rng.normal(0, 0.5, (5, 3))
    world = (v - j0) @ R_g.T + j0 + transl
    orient, tr = rig.params_to_camera_frame(R_g, transl, j0, C, p)
    cam = (v - j0) @ orient.T + j0 + tr
    np.testing.assert_allclose(cam, rig.world_to_camera(world, C, p), atol=1e-12)
