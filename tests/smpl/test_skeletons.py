"""Tests for egohmr_jax/smpl/skeletons.py."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from egohmr_jax.smpl import skeletons as sk


def test_smpl_tables_are_consistent():
    assert len(sk.SMPL_JOINT_NAMES) == len(sk.SMPL_PARENTS) == 24
    levels = sk.depth_levels(sk.SMPL_PARENTS)
    assert len(levels) == 9  # 8 batched FK steps after the root
    assert sorted(j for level in levels for j in level) == list(range(24))
    assert sk.LOWER_BODY_JOINTS == (0, 1, 4, 7, 10, 2, 5, 8, 11)
    assert sk.LOWER_BODY_JOINT_NAMES[1:5] == ("left_hip", "left_knee", "left_ankle", "left_foot")
    assert set(sk.UPPER_BODY_JOINTS) | set(sk.LOWER_BODY_JOINTS) == set(range(24))


def test_mo2cap2_mapping_matches_by_name():
    assert len(sk.MO2CAP2_JOINT_NAMES) == len(sk.MO2CAP2_PARENTS) == len(sk.SMPL_TO_MO2CAP2) == 15
    for name, smpl_index in zip(sk.MO2CAP2_JOINT_NAMES, sk.SMPL_TO_MO2CAP2):
        assert sk.SMPL_JOINT_NAMES[smpl_index] == name
    assert sk.depth_levels(sk.MO2CAP2_PARENTS)[0] == (0,)
    assert sk.MO2CAP2_JOINT_NAMES[sk.MO2CAP2_FOOT_SLOTS[0]] == "left_foot"
    assert sk.MO2CAP2_JOINT_NAMES[sk.MO2CAP2_FOOT_SLOTS[1]] == "right_foot"


def test_depth_levels_rejects_bad_trees():
    with pytest.raises(ValueError, match="second root"):
        sk.depth_levels([-1, 0, -1])
    with pytest.raises(ValueError, match="does not precede"):
        sk.depth_levels([-1, 2, 0])


def test_smpl_to_mo2cap2_joint_and_toe_options_under_jit_with_batch_dims():
    rng = np.random.default_rng(0)
    joints = rng.normal(size=(2, 3, 24, 3)).astype(np.float32)
    vertices = rng.normal(size=(2, 3, 30, 3)).astype(np.float32)
    toes = np.array([[1, 2, 3], [10, 11, 12]])
    by_joint = jax.jit(lambda j: sk.smpl_to_mo2cap2(j))(joints)
    assert by_joint.shape == (2, 3, 15, 3)
    np.testing.assert_array_equal(np.asarray(by_joint), joints[..., list(sk.SMPL_TO_MO2CAP2), :])
    by_toe = jax.jit(lambda j, v: sk.smpl_to_mo2cap2(j, v, toes, feet="toes"))(joints, vertices)
    left, right = sk.MO2CAP2_FOOT_SLOTS
    np.testing.assert_allclose(np.asarray(by_toe[..., left, :]), vertices[..., [1, 2, 3], :].mean(-2), atol=1e-6)
    np.testing.assert_allclose(np.asarray(by_toe[..., right, :]), vertices[..., [10, 11, 12], :].mean(-2), atol=1e-6)
    others = [i for i in range(15) if i not in (left, right)]
    np.testing.assert_array_equal(np.asarray(by_toe[..., others, :]), np.asarray(by_joint[..., others, :]))


def test_smpl_to_mo2cap2_errors():
    joints = jnp.zeros((24, 3))
    with pytest.raises(ValueError, match="feet"):
        sk.smpl_to_mo2cap2(joints, feet="heels")
    with pytest.raises(ValueError, match="needs both"):
        sk.smpl_to_mo2cap2(joints, feet="toes")
    with pytest.raises(ValueError, match=r"\(\.\.\., 24, 3\)"):
        sk.smpl_to_mo2cap2(jnp.zeros((15, 3)))
