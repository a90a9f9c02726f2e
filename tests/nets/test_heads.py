import jax
import jax.numpy as jnp
import numpy as np

from egohmr_jax.nets.heads import RegressionHead, ReweightHead, ShapeHead
from egohmr_jax.smpl.rotations import rot6d_to_matrix


def _key(seed):
    # RBG keys compile much faster than threefry on CPU, which dominates these tiny tests.
    return jax.random.key(seed, impl="rbg")


def test_reweight_head_starts_near_half_and_stays_in_unit_interval():
    head = ReweightHead(num_weights=9, hidden=32)
    x = 3 * jax.random.normal(_key(0), (4, 64))
    v = jax.jit(head.init)(_key(1), x)
    w = jax.jit(head.apply)(v, x)
    assert w.shape == (4, 9)
    np.testing.assert_allclose(w, 0.5, atol=0.05)
    big = jax.tree.map(lambda a: 100 * a, v)
    w_big = jax.jit(head.apply)(big, x)
    assert float(w_big.min()) >= 0 and float(w_big.max()) <= 1
    assert float(jnp.abs(w_big - 0.5).max()) > 0.4


def test_shape_head_adds_the_mean_betas():
    head = ShapeHead(num_betas=10, hidden=16)
    x = jax.random.normal(_key(0), (2, 8))
    mean = jnp.arange(10.0)
    v = jax.jit(head.init)(_key(1), x, mean)
    b0 = jax.jit(head.apply)(v, x, jnp.zeros(10))
    b1 = jax.jit(head.apply)(v, x, mean)
    assert b1.shape == (2, 10)
    np.testing.assert_allclose(b1 - b0, jnp.broadcast_to(mean, (2, 10)), rtol=1e-6)
    assert float(jnp.abs(b0).max()) < 0.5  # near-zero last-layer init


def test_regression_head_starts_near_identity_rotations():
    head = RegressionHead(num_joints=24, width=32, num_stages=1)
    x = jax.random.normal(_key(0), (3, 16))
    v = head.init(_key(1), x, train=False)
    pose = head.apply(v, x, train=False)
    assert pose.shape == (3, 24, 6)
    np.testing.assert_allclose(rot6d_to_matrix(pose), jnp.broadcast_to(jnp.eye(3), (3, 24, 3, 3)), atol=0.2)
