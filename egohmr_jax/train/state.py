"""The TrainState pytree and its initialisation (generator, discriminator, both optimisers).

mean_betas: the model's constants['mean_betas'] (the shape head adds it to its output) is set
to the mean of the training split's weak betas, replacing the licensed SMPL-era file the
authors used.
"""

from __future__ import annotations

from typing import Any

import flax
import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from egohmr_jax import weights
from egohmr_jax.config import Config, ModelConfig
from egohmr_jax.memo import memoize
from egohmr_jax.nets.egohmr import with_compute_dtype
from egohmr_jax.smpl import rotations
from egohmr_jax.train import optim

__all__ = ["TRAIN_KEYS", "TrainState", "config_key", "create_train_state", "disc_inputs",
           "load_pretrained_encoders", "zero_batch"]

# Batch keys the train step consumes; everything else (ids, gt) stays on the host.
TRAIN_KEYS = ("image", "zoom", "weak_pose", "weak_betas", "has_weak")


@flax.struct.dataclass
class TrainState:
    """Everything a train step reads and writes; a pytree of arrays (checkpointed as is).

    `key` holds raw key data (jax.random.key_data) because typed PRNG keys do not round-trip
    through every orbax version. `nonfinite_in_a_row` / `nonfinite_total` count skipped steps.
    """

    params: Any
    batch_stats: Any
    constants: Any
    opt_state: Any
    disc_params: Any
    disc_opt_state: Any
    step: jax.Array
    key: jax.Array
    nonfinite_in_a_row: jax.Array
    nonfinite_total: jax.Array

    def model_variables(self) -> dict:
        """The generator's variables as EgoHMR.apply expects them."""
        return {"params": self.params, "batch_stats": self.batch_stats,
                "constants": self.constants}


def config_key(cfg: Config) -> tuple:
    """The parts of the config the initialisation and the train step depend on."""
    return (cfg.model, cfg.loss, *optim.optimizer_key(cfg.train), cfg.train.use_discriminator,
            cfg.train.compute_dtype)


def zero_batch(cfg: Config, batch_size: int) -> dict:
    """Zero arrays with the train batch's shapes (to initialise without reading data)."""
    s, z = cfg.data.image_size, cfg.data.zoom_size
    eye = np.broadcast_to(np.eye(3, dtype=np.float32), (batch_size, 24, 3, 3)).copy()
    return {
        "image": np.zeros((batch_size, s, s, 3), np.float32),
        "zoom": np.zeros((batch_size, z, z, 3), np.float32),
        "weak_pose": eye,
        "weak_betas": np.zeros((batch_size, 10), np.float32),
        "has_weak": np.ones((batch_size,), bool),
    }


def disc_inputs(rotmat, betas):
    """What the discriminator judges: the 23 body joints (the global orientation is not a
    prior) and the shape."""
    return rotmat[:, 1:], betas


def create_train_state(cfg: Config, model, disc, key, *, mean_betas=None,
                       example_batch: dict | None = None) -> TrainState:
    """Initialise the generator, discriminator and both optimizers (two jitted calls: the
    networks' variables, then the optimiser states).

    Args:
      cfg: the whole Config.
      model: EgoHMR(cfg.model) (set to cfg.train.compute_dtype here; the variables are
        float32 in either precision). disc: Discriminator().
      key: a PRNG key (typed or raw key data); the base key of the run.
      mean_betas: (10,) mean training weak betas stored in constants['mean_betas'];
        None keeps the model's zeros.
      example_batch: arrays with the batch shapes; default zeros of cfg's image sizes.
    """
    key = jnp.asarray(key)
    key_data = key if not jnp.issubdtype(key.dtype, jax.dtypes.prng_key) else jax.random.key_data(key)
    batch = example_batch if example_batch is not None else zero_batch(cfg, 2)
    batch = {k: jnp.asarray(batch[k]) for k in TRAIN_KEYS if k in batch}
    state = _init_fn(cfg, with_compute_dtype(cfg, model), disc)(key_data, batch)
    if mean_betas is not None:
        current = state.constants.get("mean_betas")
        if current is None:
            raise ValueError("the model has no constants['mean_betas'] to set")
        mb = jnp.asarray(mean_betas, current.dtype)
        if mb.shape != current.shape:
            raise ValueError(f"mean_betas has shape {mb.shape}, the model expects {current.shape}")
        state = state.replace(constants={**state.constants, "mean_betas": mb})
    if cfg.train.pretrained_encoder:
        state = load_pretrained_encoders(state, cfg.train.pretrained_encoder, cfg.model)
    return state


def load_pretrained_encoders(state: TrainState, path, model_cfg: ModelConfig) -> TrainState:
    """Replace every ResNet encoder of the state by the converted weights in `path`.

    The optimizer state needs no change: Adam's moments start at zero whatever the params.
    """
    encoder = weights.load_converted(
        path, stage_sizes=model_cfg.encoder_stage_sizes, width=model_cfg.encoder_width)
    variables = {"params": state.params, "batch_stats": state.batch_stats}
    for where in weights.find_resnet_paths(state.params):
        variables = weights.graft_encoder(variables, encoder, where)
    return state.replace(params=variables["params"], batch_stats=variables["batch_stats"])


def _init_fn(cfg: Config, model, disc):
    variables_fn = _variables_fn(model, disc)
    optimizer_fn = _optimizer_init_fn(cfg)

    def init(key_data, batch):
        variables, disc_params = variables_fn(key_data, batch)
        params = variables["params"]
        opt_state, disc_opt_state = optimizer_fn(params, disc_params)
        return TrainState(
            params=params, batch_stats=variables.get("batch_stats", {}),
            constants=dict(variables.get("constants", {})),
            opt_state=opt_state, disc_params=disc_params, disc_opt_state=disc_opt_state,
            step=jnp.zeros((), jnp.int32), key=key_data,
            nonfinite_in_a_row=jnp.zeros((), jnp.int32),
            nonfinite_total=jnp.zeros((), jnp.int32))

    return init


def _variables_fn(model, disc):
    """The networks' variables, one program per (model, disc): it does not depend on the
    optimisers, so runs that differ only in their training settings share it."""

    def init(key_data, batch):
        key = jax.random.wrap_key_data(key_data)
        # Initialisation draws from a stream no train step uses (steps fold in 0, 1, 2, ...).
        k_params, k_dropout, k_noise, k_sample, k_disc = jax.random.split(
            jax.random.fold_in(key, 0x7FFFFFFF), 5)
        target = rotations.matrix_to_rot6d(batch["weak_pose"])
        variables = model.init(
            {"params": k_params, "dropout": k_dropout, "noise": k_noise, "sample": k_sample},
            batch["image"], batch["zoom"], train=False, target_pose6d=target)
        disc_params = disc.init(k_disc, *disc_inputs(batch["weak_pose"], batch["weak_betas"]))["params"]
        return flax.core.unfreeze(variables), flax.core.unfreeze(disc_params)

    return memoize(("init_variables", model, disc), lambda: jax.jit(init))


def _optimizer_init_fn(cfg: Config):
    def init(params, disc_params):
        gen_opt, disc_opt = optim.optimizers(cfg)
        return gen_opt.init(params), disc_opt.init(disc_params)

    return memoize(("init_optimizers", *optim.optimizer_key(cfg.train)), lambda: jax.jit(init))
