"""Parity of egohmr_jax.smpl with the reference smplx (PyTorch) on a random SMPL-shaped model.

Skipped where torch or smplx is not importable; CI installs both.
"""

import pickle

import jax
import numpy as np
import pytest
import scipy.sparse

torch = pytest.importorskip("torch")
smplx = pytest.importorskip("smplx")

from egohmr_jax import smpl  # noqa: E402

forward = jax.jit(smpl.forward, static_argnames=("rotation",))


@pytest.fixture(scope="module", params=[4, None], ids=["sparse_weights", "dense_weights"])
def model_file(request, tmp_path_factory):
    """A random model in the official pickle layout (6890 vertices, sparse J_regressor)."""
    arrays = smpl.random_model_arrays(num_vertices=6890, num_betas=10, max_influences=request.param, seed=3)
    arrays["J_regressor"] = scipy.sparse.csc_matrix(arrays["J_regressor"])
    path = tmp_path_factory.mktemp("parity") / "SMPL_NEUTRAL.pkl"
    with open(path, "wb") as fh:
        pickle.dump(arrays, fh, protocol=2)
    return path


@pytest.mark.slow
@pytest.mark.parametrize("batch", [1, 64])
def test_vertices_and_joints_match_smplx(model_file, batch):
    reference = smplx.SMPL(model_path=str(model_file), num_betas=10)
    ours = smpl.load(model_file, num_betas=10)
    rng = np.random.default_rng(batch)
    pose = rng.normal(0.0, 0.5, size=(batch, 24, 3)).astype(np.float32)
    betas = rng.normal(0.0, 1.0, size=(batch, 10)).astype(np.float32)
    transl = rng.normal(0.0, 0.5, size=(batch, 3)).astype(np.float32)
    with torch.no_grad():
        ref = reference(
            betas=torch.from_numpy(betas),
            body_pose=torch.from_numpy(pose[:, 1:].reshape(batch, -1).copy()),
            global_orient=torch.from_numpy(pose[:, 0].copy()),
            transl=torch.from_numpy(transl),
        )
    ref_vertices = ref.vertices.numpy()
    ref_joints = ref.joints[:, :24].numpy()  # smplx appends 21 vertex landmarks

    out = forward(ours, betas, pose[:, 1:], pose[:, 0], transl, rotation="axis_angle")
    assert out.vertices.dtype == np.float32
    np.testing.assert_allclose(np.asarray(out.vertices), ref_vertices, atol=1e-5, rtol=0)
    np.testing.assert_allclose(np.asarray(out.joints), ref_joints, atol=1e-5, rtol=0)

    # The rotation-matrix interface against smplx's pose2rot=False.
    mats = np.array(jax.jit(smpl.rotations.axis_angle_to_matrix)(pose))
    with torch.no_grad():
        ref_m = reference(
            betas=torch.from_numpy(betas),
            body_pose=torch.from_numpy(mats[:, 1:].copy()),
            global_orient=torch.from_numpy(mats[:, :1].copy()),
            transl=torch.from_numpy(transl),
            pose2rot=False,
        )
    out_m = forward(ours, betas, mats[:, 1:], mats[:, 0], transl)
    np.testing.assert_allclose(np.asarray(out_m.vertices), ref_m.vertices.numpy(), atol=1e-5, rtol=0)
    joints_only = jax.jit(smpl.forward_joints)(ours, betas, mats[:, 1:], mats[:, 0], transl)
    np.testing.assert_allclose(np.asarray(joints_only), ref_m.joints[:, :24].numpy(), atol=1e-5, rtol=0)
