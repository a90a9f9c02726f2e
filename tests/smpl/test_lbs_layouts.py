"""The two layouts of the SMPL forward pass (egohmr_jax/smpl/lbs.py): the stacked blend
directions that ``model_from_arrays`` precomputes, and the official layouts a hand-built model
without them falls back to. Both must give the same bodies, for any number of skinning
influences per vertex."""

import dataclasses
import pickle

import jax
import numpy as np
import pytest

from egohmr_jax import smpl
from egohmr_jax.smpl.model import model_from_arrays, stack_blend_directions

forward = jax.jit(smpl.forward, static_argnames=("rotation",))


def _arrays(max_influences, num_vertices=40, seed=0):
    return smpl.random_model_arrays(num_vertices=num_vertices, num_betas=10, max_influences=max_influences, seed=seed)


def _official(model):
    """The same model as a hand-built one without the stacked directions."""
    return dataclasses.replace(model, blend_directions=None)


def _inputs(batch, num_betas=10, seed=1):
    rng = np.random.default_rng(seed)
    pose = rng.normal(0.0, 0.5, size=(batch, 24, 3)).astype(np.float32)
    betas = rng.normal(0.0, 1.0, size=(batch, num_betas)).astype(np.float32)
    transl = rng.normal(0.0, 0.5, size=(batch, 3)).astype(np.float32)
    return betas, pose[:, 1:], pose[:, 0], transl


def test_blend_directions_hold_shapedirs_posedirs_then_the_template_coordinate_major():
    arrays = _arrays(4)
    model = model_from_arrays(arrays, num_betas=6)
    stacked = np.asarray(model.blend_directions)
    num_vertices = arrays["v_template"].shape[0]
    assert stacked.shape == (6 + 207 + 1, 3 * num_vertices) and stacked.dtype == np.float32
    rng = np.random.default_rng(0)
    for _ in range(20):
        v, c = int(rng.integers(num_vertices)), int(rng.integers(3))
        s, p = int(rng.integers(6)), int(rng.integers(207))
        assert stacked[s, c * num_vertices + v] == np.float32(arrays["shapedirs"][v, c, s])
        assert stacked[6 + p, c * num_vertices + v] == np.float32(arrays["posedirs"][v, c, p])
        assert stacked[-1, c * num_vertices + v] == np.float32(arrays["v_template"][v, c])
    official = [np.asarray(a) for a in (model.shapedirs, model.posedirs, model.v_template)]
    np.testing.assert_array_equal(stack_blend_directions(*official), stacked)
    np.testing.assert_array_equal(np.asarray(model.weights_by_joint), np.asarray(model.weights).T)


def test_astype_casts_the_blend_directions():
    model = model_from_arrays(_arrays(4))
    with jax.enable_x64(True):
        assert model.astype(np.float64).blend_directions.dtype == np.float64
        assert model.astype(np.float64).weights_by_joint.dtype == np.float64
    assert _official(model).astype(np.float32).blend_directions is None


@pytest.mark.parametrize("max_influences", [4, None], ids=["4_influences", "24_influences"])
@pytest.mark.parametrize("batch, num_betas", [(1, 10), (1, 3), (9, 10), (9, 4)])
def test_stacked_and_official_layouts_agree(max_influences, batch, num_betas):
    # 24 influences: every vertex bound to every joint (no path may assume sparse weights).
    arrays = _arrays(max_influences)
    if max_influences is None:
        assert (arrays["weights"] > 0).sum(axis=1).min() == 24
    model = model_from_arrays(arrays)
    args = _inputs(batch, num_betas)
    official = forward(_official(model), *args, rotation="axis_angle")
    # Without weights_by_joint the stacked layout skins with the official weights, transposed.
    for variant in (model, dataclasses.replace(model, weights_by_joint=None)):
        stacked = forward(variant, *args, rotation="axis_angle")
        for a, b in zip(stacked, official):
            assert a.shape == b.shape and a.dtype == b.dtype
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=2e-6, rtol=0)


def test_stacked_layout_gradients_equal_official_ones():
    model = model_from_arrays(_arrays(None))
    betas, body, root, transl = _inputs(2)

    def loss(m, b, p):
        return (smpl.forward(m, b, p, root, transl, rotation="axis_angle").vertices ** 2).sum()

    grad = jax.jit(jax.grad(loss, argnums=(1, 2)))
    for a, b in zip(grad(model, betas, body), grad(_official(model), betas, body)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-4)


def test_stacked_layout_forward_mode_and_weight_gradients_equal_official_ones():
    # The stacked layout's skinning has its own derivative rule (smpl.lbs._blend_and_apply):
    # forward mode, and the gradient with respect to the model's weights, must agree too.
    model = model_from_arrays(_arrays(4))
    betas, body, root, transl = _inputs(2)

    def vertices(m, b):
        return smpl.forward(m, b, body, root, transl, rotation="axis_angle").vertices

    jac = jax.jit(jax.jacfwd(vertices, argnums=1))
    np.testing.assert_allclose(np.asarray(jac(model, betas)), np.asarray(jac(_official(model), betas)), rtol=1e-4, atol=1e-5)

    target = np.asarray(vertices(model, betas)) + 0.01

    def loss(m, field, w):
        return ((vertices(dataclasses.replace(m, **{field: w}), betas) - target) ** 2).sum()

    grad = jax.jit(jax.grad(loss, argnums=2), static_argnums=1)
    stacked = grad(model, "weights_by_joint", model.weights_by_joint)
    official = grad(_official(model), "weights", model.weights)
    np.testing.assert_allclose(np.asarray(stacked), np.asarray(official).T, rtol=1e-4, atol=1e-6)
    assert np.abs(np.asarray(official)).max() > 1e-3  # the weights do move the loss


@pytest.mark.slow
@pytest.mark.parametrize("max_influences", [4, None], ids=["4_influences", "24_influences"])
def test_both_layouts_match_smplx_on_an_smpl_sized_model(tmp_path, max_influences):
    torch = pytest.importorskip("torch")
    smplx = pytest.importorskip("smplx")
    arrays = _arrays(max_influences, num_vertices=6890, seed=4)
    path = tmp_path / "SMPL_NEUTRAL.pkl"
    with open(path, "wb") as fh:
        pickle.dump(arrays, fh, protocol=2)
    reference = smplx.SMPL(model_path=str(path), num_betas=10)
    model = smpl.load(path)
    for batch in (1, 70):  # a vector-matrix and a matrix blend product
        betas, body, root, transl = _inputs(batch, seed=batch)
        with torch.no_grad():
            ref = reference(betas=torch.from_numpy(betas), body_pose=torch.from_numpy(body.reshape(batch, -1).copy()),
                            global_orient=torch.from_numpy(root.copy()), transl=torch.from_numpy(transl))
        for m in (model, _official(model)):
            out = forward(m, betas, body, root, transl, rotation="axis_angle")
            np.testing.assert_allclose(np.asarray(out.vertices), ref.vertices.numpy(), atol=1e-5, rtol=0)
            np.testing.assert_allclose(np.asarray(out.joints), ref.joints[:, :24].numpy(), atol=1e-5, rtol=0)
