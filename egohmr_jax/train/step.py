"""The jitted data-parallel train step and the mesh it runs on.

Data parallelism is jax.jit over a 1-D Mesh with axis 'data': the batch is sharded on its
leading axis, the state replicated (NamedSharding). The same code runs on one device, N
devices and several hosts (after `maybe_init_distributed`). Randomness is explicit: the run's
base key is `jax.random.key(cfg.train.seed)`, the step key `fold_in(base, step)`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from egohmr_jax.config import Config
from egohmr_jax.losses import diffusion_target, discriminator_loss, generator_loss
from egohmr_jax.memo import memoize
from egohmr_jax.nets.egohmr import with_compute_dtype
from egohmr_jax.train import optim
from egohmr_jax.train.state import TRAIN_KEYS, TrainState, config_key, disc_inputs

__all__ = ["batch_sharding", "make_mesh", "make_train_step", "maybe_init_distributed",
           "replicate", "shard_batch", "train_step_fn"]


def maybe_init_distributed(enabled: bool = True, **kwargs) -> None:
    """Call jax.distributed.initialize() once (multi-host), before any device is touched.

    On a cluster (SLURM, TPU pods, Kubernetes with JAX's env vars) the coordinator is found
    automatically; pass coordinator_address / num_processes / process_id otherwise.
    """
    if not enabled:
        return
    try:
        if jax.distributed.is_initialized():
            return
    except AttributeError:  # older JAX without is_initialized
        pass
    jax.distributed.initialize(**kwargs)


def make_mesh(num_devices: int | None = None) -> Mesh:
    """A 1-D mesh with axis 'data' over the first `num_devices` (default all) global devices."""
    devices = jax.devices()
    if num_devices is not None:
        if not 1 <= num_devices <= len(devices):
            raise ValueError(f"train.num_devices={num_devices} but {len(devices)} devices "
                             f"are visible")
        devices = devices[:num_devices]
    return Mesh(np.asarray(devices), ("data",))


def _all_finite(tree) -> jax.Array:
    # Leaf by leaf: raveling first would copy every gradient into one vector (430 MB a step at
    # the paper size) only to reduce it.
    return jnp.all(jnp.stack([jnp.bool_(True)] + [jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(tree)]))


def _select(pred, new, old):
    return jax.tree.map(lambda n, o: jnp.where(pred, n, o), new, old)


def train_step_fn(cfg: Config, model, disc, *, body_model=None) -> Callable:
    """The un-jitted train step (state, batch) -> (state, metrics); see make_train_step."""
    model = with_compute_dtype(cfg, model)
    gen_opt, disc_opt = optim.optimizers(cfg)
    use_disc = bool(cfg.train.use_discriminator)

    def step(state: TrainState, batch: dict):
        base = jax.random.wrap_key_data(state.key)
        step_key = jax.random.fold_in(base, state.step)
        k_dropout, k_noise, k_sample, k_target = jax.random.split(step_key, 4)
        weak_pose = batch["weak_pose"]
        weak_betas = batch["weak_betas"]
        # Target noise (std cfg.loss.target_noise_std) is added here, from its own key.
        target = diffusion_target(weak_pose, k_target, cfg.loss.target_noise_std)
        mask = batch["has_weak"].astype(weak_betas.dtype)

        def gen_loss(params):
            out, mutated = model.apply(
                {"params": params, "batch_stats": state.batch_stats,
                 "constants": state.constants},
                batch["image"], batch.get("zoom"), train=True, target_pose6d=target,
                rngs={"dropout": k_dropout, "noise": k_noise, "sample": k_sample},
                mutable=["batch_stats"])
            if use_disc:
                fake_logits = disc.apply({"params": state.disc_params},
                                         *disc_inputs(out.rotmat, out.betas))
            else:
                fake_logits = None
            total, terms = generator_loss(out, weak_pose, weak_betas, fake_logits, cfg.loss,
                                          body_model=body_model, mask=mask)
            return total, (terms, mutated.get("batch_stats", state.batch_stats), out)

        (g_loss, (terms, new_bs, out)), g_grads = jax.value_and_grad(
            gen_loss, has_aux=True)(state.params)
        g_updates, new_opt = gen_opt.update(g_grads, state.opt_state, state.params)
        new_params = optax.apply_updates(state.params, g_updates)
        finite = jnp.isfinite(g_loss) & _all_finite(g_grads)
        metrics = {"loss": g_loss, "grad_norm": optax.tree.norm(g_grads)}
        metrics.update({f"loss/{k}": v for k, v in terms.items()})

        if use_disc:
            fake_rot = jax.lax.stop_gradient(out.rotmat)
            fake_betas = jax.lax.stop_gradient(out.betas)

            def d_loss(dparams):
                real = disc.apply({"params": dparams}, *disc_inputs(weak_pose, weak_betas))
                fake = disc.apply({"params": dparams}, *disc_inputs(fake_rot, fake_betas))
                # Only frames with a weak label are "real" bodies (mask = has_weak).
                loss, d_terms = discriminator_loss(real, fake, real_mask=mask)
                # Weighted like the generator's adversarial term, as the authors do.
                return cfg.loss.adversarial * loss, d_terms

            (dl, d_terms), d_grads = jax.value_and_grad(d_loss, has_aux=True)(
                state.disc_params)
            d_updates, new_dopt = disc_opt.update(d_grads, state.disc_opt_state,
                                                  state.disc_params)
            new_dparams = optax.apply_updates(state.disc_params, d_updates)
            finite = finite & jnp.isfinite(dl) & _all_finite(d_grads)
            metrics["disc_loss"] = dl
            metrics.update({f"disc/{k}": v for k, v in d_terms.items()})
        else:
            new_dparams, new_dopt = state.disc_params, state.disc_opt_state

        # A non-finite step leaves every parameter, statistic and moment untouched.
        in_a_row = jnp.where(finite, 0, state.nonfinite_in_a_row + 1)
        new_state = state.replace(
            params=_select(finite, new_params, state.params),
            batch_stats=_select(finite, new_bs, state.batch_stats),
            opt_state=_select(finite, new_opt, state.opt_state),
            disc_params=_select(finite, new_dparams, state.disc_params),
            disc_opt_state=_select(finite, new_dopt, state.disc_opt_state),
            step=state.step + 1,
            nonfinite_in_a_row=in_a_row.astype(jnp.int32),
            nonfinite_total=(state.nonfinite_total + (~finite).astype(jnp.int32)),
        )
        metrics["finite"] = finite
        metrics["nonfinite_in_a_row"] = new_state.nonfinite_in_a_row
        metrics["nonfinite_total"] = new_state.nonfinite_total
        return new_state, metrics

    return step


def make_train_step(cfg: Config, model, disc, *, mesh: Mesh | None = None, body_model=None,
                    donate: bool = True) -> Callable:
    """A jitted, data-parallel train step (state, batch) -> (state, metrics).

    Updates the generator (all of cfg.loss's terms, the adversarial one against `disc`) and the
    least-squares discriminator (real = the batch's weak labels, fake = the predictions).
    Frames with has_weak False change no term: every label-based term and the
    discriminator's real term are means over the frames that have a weak label. The
    step key is fold_in(base_key, step), split into 'dropout', 'noise', 'sample' and the
    target noise. The state is donated. Over `mesh` (axis 'data') the batch is sharded on its
    leading axis and the state replicated; BatchNorm statistics cover the global batch.

    The generator computes in cfg.train.compute_dtype (bfloat16: mixed precision, see
    nets.egohmr.EgoHMR; parameters, optimiser moments and gradients stay float32, no loss
    scaling) whatever precision `model` was built with.

    Args:
      cfg: the whole Config. model: EgoHMR. disc: Discriminator.
      mesh: default make_mesh(cfg.train.num_devices).
      body_model: the SMPL body for the optional joint loss.
    Batch: image (B,S,S,3), zoom (B,Z,Z,3), weak_pose (B,24,3,3), weak_betas (B,10), as global
      jax.Arrays sharded like `batch_sharding(mesh)` (see `shard_batch`).
    """
    mesh = mesh if mesh is not None else make_mesh(cfg.train.num_devices)
    replicated = NamedSharding(mesh, P())

    def build():
        fn = train_step_fn(cfg, model, disc, body_model=body_model)
        return jax.jit(fn, in_shardings=(replicated, batch_sharding(mesh)),
                       out_shardings=(replicated, replicated),
                       donate_argnums=(0,) if donate else ())

    return memoize(("step", config_key(cfg), model, disc, mesh, id(body_model), donate), build)


def batch_sharding(mesh: Mesh) -> NamedSharding:
    """The batch's sharding: split on its leading axis over 'data'."""
    return NamedSharding(mesh, P("data"))


def shard_batch(batch: Mapping[str, np.ndarray], mesh: Mesh, keys=TRAIN_KEYS) -> dict:
    """Host-local numpy batch -> global jax.Arrays sharded over 'data'.

    On several hosts each process passes its own share; the global batch is their
    concatenation in process order.
    """
    sharding = batch_sharding(mesh)
    out = {}
    for k in keys:
        if k == "has_weak" and k not in batch:
            batch = {**batch, k: np.ones(len(batch["image"]), bool)}
        if k not in batch:
            raise KeyError(f"the batch has no {k!r} (keys: {sorted(batch)})")
        arr = np.asarray(batch[k])
        if arr.dtype == np.float64:
            arr = arr.astype(np.float32)
        out[k] = jax.make_array_from_process_local_data(sharding, arr)
    return out


def replicate(tree, mesh: Mesh):
    """`tree` put on every device of the mesh."""
    return jax.device_put(tree, NamedSharding(mesh, P()))
