"""The whole EgoHMR network (paper Section III.C, Fig. 2) as one Flax Linen module.

    image (B, S, S, 3) -> E_e -> x_e -> D_e: reverse chain -> pose6d_full  (B, 24, 6)
    zoom  (B, Z, Z, 3) -> E_l -> x_l -> D_l: reverse chain -> pose6d_local (B, 9, 6)
                                 x_l -> R -> w (B, 9);      x_e -> S -> betas (B, 10)
    pose6d = pose6d_full with its 9 lower-body joints replaced by (1 - w) full + w local (Eq. 8)

Variables:
  'params', 'batch_stats' (the encoders' BatchNorm), and 'constants' with ``mean_betas``
  (num_betas,), zeros at init. The trainer must overwrite ``constants/mean_betas`` with the
  mean of the training weak betas (the authors used a licensed SMPL-era mean file).

RNG streams: 'dropout' (train=True only), 'noise' (t and eps of the noise loss, only when a
target is given), 'sample' (z_T and the per-step noise of the reverse chain).

The lower-body order of the zoom branch, of ``pose6d_local`` and of ``blend_weights`` is
LOWER_BODY_JOINTS = SMPL [0, 1, 4, 7, 10, 2, 5, 8, 11] (pelvis/global, L hip, knee, ankle,
foot, R hip, knee, ankle, foot), see docs/references.md. (The authors index their 9 weights in
SMPL order instead; the weights are learned, so only the documentation differs.)
"""

from __future__ import annotations

from functools import partial
from typing import Any, Callable, Optional

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct

from .. import diffusion
from ..config import Config, ConfigError, ModelConfig, precision_problem
from ..smpl.rotations import rot6d_to_matrix
from ..smpl.skeletons import NUM_SMPL_JOINTS
from . import stacked_grads
from .denoiser import Denoiser, serving_params
from .heads import RegressionHead, ReweightHead, ShapeHead
from .resnet import ResNet

NUM_JOINTS = NUM_SMPL_JOINTS
LOWER_BODY_JOINTS = (0, 1, 4, 7, 10, 2, 5, 8, 11)
NUM_LOWER = len(LOWER_BODY_JOINTS)

COMPUTE_DTYPES = {"float32": jnp.float32, "bfloat16": jnp.bfloat16, "float16": jnp.float16, "float64": jnp.float64}
#: the values of ``train.compute_dtype`` (float16 would need loss scaling; float64 is x64-only).
TRAIN_COMPUTE_DTYPES = ("float32", "bfloat16")


def resolve_compute_dtype(cfg: Config) -> str:
    """The network's compute dtype for a whole config: ``train.compute_dtype``.

    ``model.encoder_dtype`` predates it and is kept so older run configs load; it must be
    "float32" (its default) or equal to ``train.compute_dtype``, anything else is refused
    naming both keys.
    """
    compute = cfg.train.compute_dtype
    if compute not in TRAIN_COMPUTE_DTYPES:
        raise ConfigError(f"train.compute_dtype: expected one of {TRAIN_COMPUTE_DTYPES}, got {compute!r}")
    if (problem := precision_problem(cfg)) is not None:
        raise ConfigError(problem)
    return compute


def build_model(cfg: Config, **kwargs) -> "EgoHMR":
    """``EgoHMR(cfg.model)`` computing in the config's ``train.compute_dtype`` (the way every
    caller that holds a whole Config should build it: training, evaluation and predict then
    run in the precision the run was trained in)."""
    return EgoHMR(cfg.model, compute_dtype=resolve_compute_dtype(cfg), **kwargs)


def with_compute_dtype(cfg: Config, model: "EgoHMR") -> "EgoHMR":
    """``model`` set to compute in ``cfg``'s precision (a clone when it differs)."""
    dtype = resolve_compute_dtype(cfg)
    return model if getattr(model, "compute_dtype", dtype) == dtype else model.clone(compute_dtype=dtype)


def model_schedule(cfg: ModelConfig) -> diffusion.Schedule:
    """The noise schedule a model config asks for."""
    return diffusion.make_schedule(cfg.schedule, cfg.num_steps, variance=cfg.variance,
                                   final_noise=cfg.final_noise, beta_start=cfg.beta_start,
                                   beta_end=cfg.beta_end)


@struct.dataclass
class Features:
    """Encoder outputs: full (B, F) from the full image; local (B, F) from the zoom or None."""

    full: jax.Array
    local: Optional[jax.Array] = None


@struct.dataclass
class ModelOutput:
    """All model outputs (B is any leading batch shape; sample_poses adds a leading K).

    pose6d_full (B, 24, 6): the full-image branch.  pose6d_local (B, 9, 6) or None: the zoom
    branch in LOWER_BODY_JOINTS order.  blend_weights (B, 9): w of Eq. 8 (0 without a zoom
    image).  pose6d (B, 24, 6): the blended pose.  rotmat (B, 24, 3, 3): pose6d by
    Gram-Schmidt, global orientation first.  betas (B, num_betas).
    eps_pred_full / eps_full (B, 144) and eps_pred_local / eps_local (B, 54): the
    denoising-loss pairs (the denoiser's output and its target: the noise, or the clean
    latent with ``prediction="x0"``) when a target was given, else None.
    """

    pose6d_full: jax.Array
    pose6d_local: Optional[jax.Array]
    blend_weights: jax.Array
    pose6d: jax.Array
    rotmat: jax.Array
    betas: jax.Array
    eps_pred_full: Optional[jax.Array] = None
    eps_full: Optional[jax.Array] = None
    eps_pred_local: Optional[jax.Array] = None
    eps_local: Optional[jax.Array] = None


def blend_lower_body(pose6d_full: jax.Array, pose6d_local: jax.Array, weights: jax.Array) -> jax.Array:
    """Eq. 8 on the lower body: (1 - w) full + w local on LOWER_BODY_JOINTS, full elsewhere.

    Args: pose6d_full (..., 24, 6); pose6d_local (..., 9, 6); weights (..., 9) in [0, 1].
    Returns: (..., 24, 6).
    """
    idx = jnp.asarray(LOWER_BODY_JOINTS)
    w = weights[..., None].astype(pose6d_full.dtype)
    lower = (1.0 - w) * pose6d_full[..., idx, :] + w * pose6d_local
    return pose6d_full.at[..., idx, :].set(lower)


class EgoHMR(nn.Module):
    """EgoHMR. ``encoder_cls`` (default ``nets.resnet.ResNet``, built with
    ``conv_impl=cfg.encoder_conv`` and ``norm_impl=cfg.encoder_norm``) must accept
    ``(stage_sizes=, width=, dtype=)`` and map (B, H, W, 3) to (B, cfg.feature_dim).

    ``compute_dtype`` ("float32" or "bfloat16", from ``train.compute_dtype``, see
    :func:`build_model`): with "bfloat16" the encoders compute in bf16 (activations stored in
    bf16; matmul convolutions through nets.precision.mixed_matmul; BatchNorm statistics reduced
    and kept in float32) and the denoisers' matmuls take bf16 operands with float32
    accumulation, their activations, norms and output layer staying float32. Float32 stays:
    every parameter, the pooled features, the reweight and shape heads, the regression head
    and the discriminator (under 1 % of the step's FLOPs, and their outputs feed the SMPL
    forward), the noise, the schedule arithmetic of the chains and the losses. The parameters
    are the same in both modes, so a checkpoint loads into either. "float32" with
    ``cfg.encoder_dtype`` other than float32 keeps the older encoder-only setting.
    """

    cfg: ModelConfig
    encoder_cls: Optional[Callable[..., nn.Module]] = None
    compute_dtype: str = "float32"
    #: the denoisers' kernel_layout: "out_in" is the serving form (sampling only), see for_sampling.
    denoiser_layout: str = "in_out"

    def setup(self):
        cfg = self.cfg
        mixed = self.compute_dtype != "float32"
        encoder_dtype = self.compute_dtype if mixed else cfg.encoder_dtype
        enc_kwargs = dict(stage_sizes=cfg.encoder_stage_sizes, width=cfg.encoder_width, dtype=COMPUTE_DTYPES[encoder_dtype])
        if self.encoder_cls is None:
            encoder = partial(ResNet, conv_impl=cfg.encoder_conv, norm_impl=cfg.encoder_norm)
        else:
            encoder = self.encoder_cls
        self.encoder_full = encoder(**enc_kwargs)
        if cfg.use_local_branch:
            self.encoder_local = encoder(**enc_kwargs)
        if cfg.head == "diffusion":
            den = dict(
                num_steps=cfg.num_steps,
                pose_proj=cfg.pose_proj,
                feature_proj=cfg.feature_proj,
                time_embed=cfg.time_embed,
                time_hidden=cfg.time_hidden,
                time_proj=cfg.time_proj,
                num_stages=cfg.num_stages,
                norm=cfg.norm,
                num_groups=cfg.num_groups,
                dropout=cfg.dropout,
                learned_time_table=cfg.learned_time_table,
                dtype=COMPUTE_DTYPES[self.compute_dtype] if mixed else None,
                kernel_layout=self.denoiser_layout,
            )
            self.denoiser_full = Denoiser(out_dim=6 * NUM_JOINTS, **den)
            if cfg.use_local_branch:
                self.denoiser_local = Denoiser(out_dim=6 * NUM_LOWER, **den)
        else:
            reg = dict(
                width=cfg.regression_width,
                num_stages=cfg.regression_stages,
                norm=cfg.norm,
                num_groups=cfg.num_groups,
                dropout=cfg.dropout,
            )
            self.regressor_full = RegressionHead(num_joints=NUM_JOINTS, **reg)
            if cfg.use_local_branch:
                self.regressor_local = RegressionHead(num_joints=NUM_LOWER, **reg)
        if cfg.use_local_branch and cfg.reweight == "learned":
            self.reweight_head = ReweightHead(num_weights=NUM_LOWER, hidden=cfg.head_hidden)
        self.shape_head = ShapeHead(num_betas=cfg.num_betas, hidden=cfg.head_hidden)
        self.mean_betas = self.variable("constants", "mean_betas", jnp.zeros, (cfg.num_betas,), jnp.float32)

    # ----------------------------------------------------------------------------- encode
    def encode(self, image: jax.Array, zoom: Optional[jax.Array] = None, *, train: bool = False) -> Features:
        """Run the encoders. image (B, S, S, 3), zoom (B, Z, Z, 3) or None -> Features.

        With train=True apply with ``mutable=['batch_stats']``.
        """
        _check_image(image, "image")
        full = self.encoder_full(image, train=train)
        local = None
        if zoom is not None and self.cfg.use_local_branch:
            _check_image(zoom, "zoom")
            if zoom.shape[:-3] != image.shape[:-3]:
                raise ValueError(f"EgoHMR: zoom batch shape {zoom.shape[:-3]} differs from image {image.shape[:-3]}")
            local = self.encoder_local(zoom, train=train)
        return Features(full=full, local=local)

    # ----------------------------------------------------------------------------- decode
    def _eps_fn(self, name: str, train: bool):
        """A pure eps_fn(z_t, cond, t, params=None) closing over the current variables of
        denoiser ``name`` (``params`` given: those in place of its parameters).

        Linen submodules cannot be called inside jax.lax.scan, so the chain applies the
        unbound denoiser to its (traced) variables: gradients reach the parameters exactly as
        with a direct call. Dropout inside the chain uses a fresh key per step; BatchNorm
        (norm="batch") uses batch statistics in training and its updates inside the chain
        are dropped (the noise-loss call updates them).
        """
        module = getattr(self, name)
        if self.is_initializing() and not self.has_variable("params", name):
            # Create the parameters before they are read below.
            dummy_z = jnp.zeros((1, module.out_dim), jnp.float32)
            dummy_c = jnp.zeros((1, self.cfg.feature_dim), jnp.float32)
            module(dummy_z, dummy_c, 1, train=False)
        variables = {col: tree[name] for col, tree in self.variables.items() if name in tree and col in ("params", "batch_stats")}
        unbound = module.clone(parent=None, name=None)
        dropout_key = self.make_rng("dropout") if train and self.cfg.dropout > 0 else None
        mutable = ["batch_stats"] if train and "batch_stats" in variables else False

        schedule = model_schedule(self.cfg)

        def eps_fn(z_t, cond, t, params=None):
            rngs = {"dropout": jax.random.fold_in(dropout_key, t)} if dropout_key is not None else None
            used = variables if params is None else {**variables, "params": params}
            result = unbound.apply(used, z_t, cond, t, train=train, rngs=rngs, mutable=mutable)
            out = result[0] if mutable else result
            return self._as_eps(schedule, z_t, t, out)

        return eps_fn

    def _as_eps(self, schedule: diffusion.Schedule, z_t: jax.Array, t, out: jax.Array) -> jax.Array:
        """The noise a denoiser output stands for: itself, or (prediction "x0") the noise
        that takes the predicted clean latent to z_t under q(z_t | z_0)."""
        if self.cfg.prediction == "eps":
            return out
        return diffusion.eps_from_x0(schedule, z_t, t, out)

    def _run_chain(self, name: str, cond: jax.Array, key: jax.Array, num_joints: int, train: bool) -> jax.Array:
        shape = cond.shape[:-1] + (num_joints, 6)
        if self.is_initializing():
            # init only needs the parameters (created by _eps_fn); skipping the scan keeps the
            # compiled init small. The placeholder is the identity rotation.
            self._eps_fn(name, train=False)
            return jnp.broadcast_to(jnp.asarray((1.0, 0.0, 0.0, 0.0, 1.0, 0.0), cond.dtype), shape)
        schedule = model_schedule(self.cfg)
        eps_fn = self._eps_fn(name, train)
        sample = partial(diffusion.sample, schedule, key=key, shape=cond.shape[:-1] + (6 * num_joints,),
                         clip_denoised=self.cfg.clip_denoised or None)
        if not train or self.cfg.denoiser_weight_grads == "per_step":
            return sample(eps_fn, cond).reshape(shape)

        # "stacked": each dense kernel's gradient as one product over the T steps
        # (nets.stacked_grads), not T products added up by the scan's transpose.
        kernels, rest = stacked_grads.dense_kernels(self.variables["params"][name])

        def chain(kernels, primals, probes):
            rest, cond = primals
            params = stacked_grads.with_dense_kernels(rest, kernels)

            def probed_eps_fn(z_t, cond, t, step_probes):
                recorded = {}
                with nn.intercept_methods(stacked_grads.probe_dense(kernels, step_probes, recorded)):
                    eps = eps_fn(z_t, cond, t, params)
                return eps, recorded

            return sample(probed_eps_fn, cond, step_args=probes)

        probe_shape = (schedule.num_steps,) + cond.shape[:-1]
        z0 = stacked_grads.with_stacked_kernel_grads(chain, kernels, (rest, cond), probe_shape)
        return z0.reshape(shape)

    def decode(self, features: Features, *, train: bool = False) -> ModelOutput:
        """One pose sample (and the deterministic heads) from the features.

        Draws z_T and the per-step noise from rng 'sample' (diffusion head only).
        """
        cfg = self.cfg
        has_local = features.local is not None and cfg.use_local_branch
        if cfg.head == "diffusion":
            key_full, key_local = jax.random.split(self.make_rng("sample"))
            pose_full = self._run_chain("denoiser_full", features.full, key_full, NUM_JOINTS, train)
            pose_local = (
                self._run_chain("denoiser_local", features.local, key_local, NUM_LOWER, train) if has_local else None
            )
        else:
            pose_full = self.regressor_full(features.full, train=train)
            pose_local = self.regressor_local(features.local, train=train) if has_local else None

        batch_shape = features.full.shape[:-1]
        if not has_local:
            weights = jnp.zeros(batch_shape + (NUM_LOWER,), pose_full.dtype)
            pose = pose_full
        else:
            if cfg.reweight == "learned":
                weights = self.reweight_head(features.local).astype(pose_full.dtype)
            else:
                weights = jnp.full(batch_shape + (NUM_LOWER,), cfg.fixed_weight, pose_full.dtype)
            pose = blend_lower_body(pose_full, pose_local, weights)

        betas = self.shape_head(features.full, self.mean_betas.value)
        return ModelOutput(
            pose6d_full=pose_full,
            pose6d_local=pose_local,
            blend_weights=weights,
            pose6d=pose,
            rotmat=rot6d_to_matrix(pose),
            betas=betas,
        )

    # ----------------------------------------------------------------------------- train
    def __call__(
        self,
        image: jax.Array,
        zoom: Optional[jax.Array] = None,
        *,
        train: bool,
        target_pose6d: Optional[jax.Array] = None,
    ) -> ModelOutput:
        """Training forward: encoders, noise-loss terms (when a target is given), the full
        T-step reverse chain (differentiable), reweight + blend, shape head.

        Args:
          image (B, S, S, 3), zoom (B, Z, Z, 3) or None, normalised floats.
          target_pose6d: (B, 24, 6) 6D diffusion target (weak labels, with the target noise
            already added, see losses.diffusion_target); the local target is its
            LOWER_BODY_JOINTS rows.
        """
        features = self.encode(image, zoom, train=train)
        out = self.decode(features, train=train)
        if target_pose6d is None or self.cfg.head != "diffusion":
            return out
        batch_shape = features.full.shape[:-1]
        if target_pose6d.shape != batch_shape + (NUM_JOINTS, 6):
            raise ValueError(
                f"EgoHMR: target_pose6d must have shape {batch_shape + (NUM_JOINTS, 6)}; got {target_pose6d.shape}"
            )
        schedule = model_schedule(self.cfg)
        key_full, key_local = jax.random.split(self.make_rng("noise"))
        # One t per example shared by both branches, as in the authors' code.
        z0_full = target_pose6d.reshape(batch_shape + (6 * NUM_JOINTS,)).astype(schedule.betas.dtype)
        z_t, t, eps_full = diffusion.diffuse(schedule, z0_full, key_full)
        eps_pred_full = self.denoiser_full(z_t, features.full, t, train=train)
        if self.cfg.prediction == "x0":
            eps_full = z0_full
        eps_pred_local = eps_local = None
        if features.local is not None and self.cfg.use_local_branch:
            z0_local = target_pose6d[..., jnp.asarray(LOWER_BODY_JOINTS), :].reshape(batch_shape + (6 * NUM_LOWER,))
            z0_local = z0_local.astype(schedule.betas.dtype)
            eps_local = jax.random.normal(key_local, z0_local.shape, z0_local.dtype)
            z_t_local = diffusion.q_sample(schedule, z0_local, t, eps_local)
            eps_pred_local = self.denoiser_local(z_t_local, features.local, t, train=train)
            if self.cfg.prediction == "x0":
                eps_local = z0_local
        return out.replace(
            eps_pred_full=eps_pred_full, eps_full=eps_full, eps_pred_local=eps_pred_local, eps_local=eps_local
        )


def _check_image(x: jax.Array, name: str) -> None:
    if x.ndim < 4 or x.shape[-1] != 3:
        raise ValueError(f"EgoHMR: {name} must have shape (B, H, W, 3); got {x.shape}")


def sample_poses(
    model: EgoHMR,
    variables: Any,
    image: jax.Array,
    zoom: Optional[jax.Array],
    key: jax.Array,
    num_samples: int,
) -> ModelOutput:
    """K = num_samples pose hypotheses per image: encoders once, jax.vmap(decode) over K keys.

    Eval mode (train=False). Returns a ModelOutput whose arrays have a leading K axis,
    e.g. rotmat (K, B, 24, 3, 3); blend_weights and betas are the same for every sample.
    With threefry keys (JAX's default) sample k equals ``decode`` with rng 'sample' =
    ``jax.random.split(key, num_samples)[k]``; RBG keys do not promise that under vmap.
    """
    features = model.apply(variables, image, zoom, train=False, method=EgoHMR.encode)
    keys = jax.random.split(key, num_samples)

    def one(sample_key):
        return model.apply(variables, features, train=False, method=EgoHMR.decode, rngs={"sample": sample_key})

    return jax.vmap(one)(keys)


def for_sampling(model: EgoHMR, variables: Any) -> tuple[EgoHMR, Any]:
    """``(model, variables)`` in the serving form, for :func:`sample_poses` only: the same
    function, with the denoisers' residual kernels stored transposed (``denoiser_layout``
    "out_in", :func:`nets.denoiser.serving_params`), which XLA:CPU multiplies by the chain's
    few rows per image up to 1.8x faster. Call it once per set of variables, outside jit (the
    transposition must be physical); a model already in that form, or without denoisers,
    comes back as it is.
    """
    if model.cfg.head != "diffusion" or model.denoiser_layout == "out_in":
        return model, variables
    bound = model.bind(variables)
    params = dict(variables["params"])
    for name in ("denoiser_full", "denoiser_local"):
        if name in params:
            params[name] = serving_params(getattr(bound, name), params[name])
    return model.clone(denoiser_layout="out_in"), {**variables, "params": params}


def init_variables(model: EgoHMR, key: jax.Array, image_size: int = 384, zoom_size: int = 56, batch: int = 1):
    """model.init on zero images of the given sizes, with every rng stream derived from key.

    Jitted: run eagerly, flax's init dispatches (and XLA compiles) each of its several hundred
    ops apart, 4x slower than one program for the tiny model (31 vs 7.7 s on 2 cores)."""

    @jax.jit
    def init(key):
        keys = dict(zip(("params", "dropout", "noise", "sample"), jax.random.split(key, 4)))
        image = jnp.zeros((batch, image_size, image_size, 3), jnp.float32)
        zoom = jnp.zeros((batch, zoom_size, zoom_size, 3), jnp.float32)
        return model.init(keys, image, zoom, train=False)

    return init(key)
