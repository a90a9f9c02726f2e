import jax
import jax.numpy as jnp
import numpy as np
import pytest

from egohmr_jax.nets.discriminator import Discriminator


def _key(seed):
    # RBG keys compile much faster than threefry on CPU, which dominates these tiny tests.
    return jax.random.key(seed, impl="rbg")


def _init():
    d = Discriminator()
    v = jax.jit(d.init)(_key(0), jnp.zeros((1, 23, 3, 3)), jnp.zeros((1, 10)))
    return d, jax.jit(d.apply), v


def test_layout_and_output_shape():
    _, apply, v = _init()
    p = v["params"]
    assert p["joint_conv1"]["kernel"].shape == (9, 32)
    assert p["joint_heads_kernel"].shape == (23, 32)
    assert p["full_pose1"]["kernel"].shape == (736, 1024)
    assert p["shape1"]["kernel"].shape == (10, 10) and p["shape2"]["kernel"].shape == (10, 5)
    assert all(float(jnp.abs(b).max()) == 0 for b in jax.tree.leaves(p) if b.ndim == 1)
    rot = jax.random.normal(_key(1), (4, 23, 3, 3))
    out = apply(v, rot, jax.random.normal(_key(2), (4, 10)))
    assert out.shape == (4, 25)


def test_logits_depend_on_the_right_inputs():
    _, apply, v = _init()
    # Non-zero biases so the sensitivity test is not trivially zero through dead ReLUs.
    v = jax.tree.map(lambda a: a + 0.1 if a.ndim == 1 else a, v)
    rot = jax.random.normal(_key(1), (2, 23, 3, 3))
    betas = jax.random.normal(_key(2), (2, 10))
    base = apply(v, rot, betas)
    moved_joint = apply(v, rot.at[:, 5].add(1.0), betas)
    diff = np.abs(np.asarray(moved_joint - base))
    assert diff[:, 5].max() > 0 and diff[:, [0, 4, 6, 22]].max() == 0  # per-joint logits separate
    assert diff[:, 23].max() > 0 and diff[:, 24].max() == 0  # full pose yes, shape no
    moved_shape = np.abs(np.asarray(apply(v, rot, betas + 1.0) - base))
    assert moved_shape[:, 24].max() > 0 and moved_shape[:, :24].max() == 0


def test_bad_shape_error():
    d, _, v = _init()
    with pytest.raises(ValueError, match="23, 3, 3"):
        d.apply(v, jnp.zeros((2, 24, 3, 3)), jnp.zeros((2, 10)))
