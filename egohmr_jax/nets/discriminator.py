"""Pose/shape discriminator of HMR (Kanazawa et al. 2018) as used by ProHMR and EgoHMR.

- Per-joint branch: each of the 23 body-joint rotation matrices, flattened to 9, goes through
  a shared 1x1 "convolution" (a Dense applied per joint) 9 -> 32, ReLU, 32 -> 32, ReLU, then
  23 separate Dense(32 -> 1) heads (one logit per joint).
- Full-pose branch: the 23 x 32 joint features, flattened to 736 -> 1024, ReLU, 1024, ReLU, 1.
- Shape branch: betas 10 -> 10, ReLU, 5, ReLU, 1.

Output: 25 logits ordered [23 per-joint, full pose, shape]. Xavier-uniform weights, zero biases.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

NUM_BODY_JOINTS = 23
NUM_LOGITS = NUM_BODY_JOINTS + 2

_xavier = nn.initializers.xavier_uniform()


def _dense(features: int, name: str) -> nn.Dense:
    return nn.Dense(features, kernel_init=_xavier, bias_init=nn.initializers.zeros, name=name)


class Discriminator(nn.Module):
    """Call: (body_rotmat (..., 23, 3, 3), betas (..., num_betas)) -> (..., 25) logits."""

    joint_features: int = 32
    full_pose_hidden: int = 1024

    @staticmethod
    def _joint_heads_init(key, shape, dtype=jnp.float32):
        # Xavier-uniform of each separate Dense(C -> 1): fan_in C, fan_out 1.
        bound = (6.0 / (shape[-1] + 1)) ** 0.5
        return jax.random.uniform(key, shape, dtype, -bound, bound)

    @nn.compact
    def __call__(self, body_rotmat: jax.Array, betas: jax.Array) -> jax.Array:
        if body_rotmat.shape[-3:] != (NUM_BODY_JOINTS, 3, 3):
            raise ValueError(
                f"Discriminator: body_rotmat must be (..., {NUM_BODY_JOINTS}, 3, 3); got {body_rotmat.shape}"
            )
        x = body_rotmat.reshape(body_rotmat.shape[:-2] + (9,))
        x = nn.relu(_dense(self.joint_features, "joint_conv1")(x))
        joint_feats = nn.relu(_dense(self.joint_features, "joint_conv2")(x))  # (..., 23, 32)

        # 23 separate Dense(32 -> 1): one kernel row and one bias per joint.
        head_kernel = self.param("joint_heads_kernel", self._joint_heads_init, (NUM_BODY_JOINTS, self.joint_features))
        head_bias = self.param("joint_heads_bias", nn.initializers.zeros, (NUM_BODY_JOINTS,))
        joint_logits = jnp.einsum("...jc,jc->...j", joint_feats, head_kernel) + head_bias

        flat = joint_feats.reshape(joint_feats.shape[:-2] + (NUM_BODY_JOINTS * self.joint_features,))
        y = nn.relu(_dense(self.full_pose_hidden, "full_pose1")(flat))
        y = nn.relu(_dense(self.full_pose_hidden, "full_pose2")(y))
        full_logit = _dense(1, "full_pose_out")(y)

        s = nn.relu(_dense(10, "shape1")(betas))
        s = nn.relu(_dense(5, "shape2")(s))
        shape_logit = _dense(1, "shape_out")(s)

        batch_shape = jnp.broadcast_shapes(joint_logits.shape[:-1], shape_logit.shape[:-1])
        parts = [jnp.broadcast_to(p, batch_shape + p.shape[-1:]) for p in (joint_logits, full_logit, shape_logit)]
        return jnp.concatenate(parts, axis=-1)
