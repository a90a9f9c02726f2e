"""The training loop: `train(cfg, workdir)`."""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import jax

from egohmr_jax import data, runs
from egohmr_jax.body import load_body
from egohmr_jax.config import Config
from egohmr_jax.data.label_stats import weak_label_arrays
from egohmr_jax.evaluate import evaluate_variables
from egohmr_jax.nets.discriminator import Discriminator
from egohmr_jax.nets.egohmr import build_model
from egohmr_jax.progress import bar as progress_bar
from egohmr_jax.train import optim
from egohmr_jax.train.checkpoint import checkpoint_manager, restore_checkpoint, save_checkpoint
from egohmr_jax.train.logs import MetricsLogger, plot_loss_curves
from egohmr_jax.train.state import create_train_state
from egohmr_jax.train.step import make_mesh, make_train_step, maybe_init_distributed, replicate, shard_batch

__all__ = ["NonFiniteLossError", "train"]


class NonFiniteLossError(RuntimeError):
    """Raised when too many train steps in a row produced a non-finite loss or gradient."""


def body_for_loss(cfg: Config):
    """The SMPL body the joint loss needs, or None when that loss is off."""
    if getattr(cfg.loss, "joints", 0.0) in (0, 0.0, None):
        return None
    return load_body(cfg.body)


def _make_train_loader(cfg, source):
    nproc = jax.process_count()
    if cfg.train.batch_size % nproc:
        raise ValueError(f"train.batch_size={cfg.train.batch_size} is not divisible by the "
                         f"{nproc} processes")
    return data.make_loader(
        source, cfg.data, batch_size=cfg.train.batch_size // nproc, shuffle=True,
        seed=cfg.train.seed, num_epochs=None, augment=True,
        worker_count=cfg.data.worker_count, shard_index=jax.process_index(),
        shard_count=nproc, drop_remainder=True)


def _iterator_state(it):
    return it.get_state() if hasattr(it, "get_state") else None


def train(cfg: Config, workdir, *, resume: bool = False, progress: bool = True) -> dict:
    """Train EgoHMR per `cfg` in `workdir`; returns a summary dict.

    Writes workdir/config.yaml, metrics.jsonl, tensorboard/,
    checkpoints/ (orbax; TrainState + data-iterator state), loss_curves.png.
    With resume=True training continues exactly from the latest readable checkpoint
    (same parameters as an uninterrupted run); without it a workdir that already holds
    checkpoints is refused so that no run is overwritten by accident.
    Raises NonFiniteLossError after cfg.train.max_nonfinite non-finite steps in a row.
    """
    maybe_init_distributed(cfg.train.distributed)
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    is_main = jax.process_index() == 0
    t_start = time.time()

    mesh = make_mesh(cfg.train.num_devices)
    if cfg.train.batch_size % mesh.size:
        raise ValueError(f"train.batch_size={cfg.train.batch_size} is not divisible by the "
                         f"{mesh.size} devices of the mesh")
    train_source = data.make_source(cfg.data, cfg.data.train_split)
    num_steps = optim.total_steps(cfg, len(train_source))
    opt_cfg = optim.with_run_length(cfg, num_steps)
    model = build_model(cfg)
    disc = Discriminator()
    body_model = body_for_loss(cfg)

    manager = checkpoint_manager(workdir, cfg)
    existing = manager.all_steps()
    if existing and not resume:
        raise FileExistsError(f"{workdir} already holds checkpoints (steps {sorted(existing)}); "
                              f"resume it (--resume) or choose another run directory")
    if is_main:
        runs.write_config(workdir, cfg)

    base_key = jax.random.key(cfg.train.seed)
    _, mean_betas_train = weak_label_arrays(train_source, max_records=20000)
    state = create_train_state(opt_cfg, model, disc, base_key, mean_betas=mean_betas_train.mean(0))
    state = replicate(state, mesh)
    loader = _make_train_loader(cfg, train_source)
    it = iter(loader)
    start_step = 0
    if resume:
        restored = restore_checkpoint(manager, state)
        if restored is not None:
            state, data_state, start_step = restored
            state = replicate(state, mesh)
            if data_state is not None:
                it.set_state(data_state)
    step_fn = make_train_step(opt_cfg, model, disc, mesh=mesh, body_model=body_model)

    val_source = None
    if cfg.train.val_every and cfg.data.val_split:
        try:
            val_source = data.make_source(cfg.data, cfg.data.val_split, weak_labels=False)
        except (FileNotFoundError, KeyError, ValueError) as err:
            warnings.warn(f"no validation split {cfg.data.val_split!r}: {err}")

    logger = MetricsLogger(workdir, enabled=is_main)
    bar = progress_bar(total=num_steps, initial=start_step, disable=not (progress and is_main),
                       desc="train", dynamic_ncols=True)
    last, last_val = {}, None
    t_last, steps_since = time.time(), 0
    step = start_step
    try:
        while step < num_steps:
            batch = next(it)
            state, metrics = step_fn(state, shard_batch(batch, mesh))
            step += 1
            steps_since += 1
            in_a_row = int(metrics["nonfinite_in_a_row"])
            if in_a_row >= cfg.train.max_nonfinite:
                raise NonFiniteLossError(
                    f"{in_a_row} train steps in a row (up to step {step}) had a non-finite "
                    f"loss or gradient (train.max_nonfinite={cfg.train.max_nonfinite}); their "
                    f"updates were skipped. Check the labels and images for NaN/inf, or lower "
                    f"train.learning_rate. Last checkpoint: {manager.latest_step()}")
            if step % cfg.train.log_every == 0 or step == num_steps:
                now = time.time()
                last = {k: float(v) for k, v in jax.device_get(metrics).items()}
                last["steps_per_sec"] = steps_since / max(now - t_last, 1e-9)
                t_last, steps_since = now, 0
                logger.log(step, last)
                bar.set_postfix({k.split("/")[-1]: f"{v:.3g}" for k, v in last.items()
                                 if k == "loss" or k.startswith("loss/") or k == "disc_loss"
                                 or k == "steps_per_sec"}, refresh=False)
            if val_source is not None and (step % cfg.train.val_every == 0 or step == num_steps):
                summary = evaluate_variables(
                    cfg, model, jax.device_get(state.model_variables()), val_source,
                    num_samples=cfg.train.val_num_samples, max_frames=cfg.train.val_max_frames,
                    seed=cfg.eval.seed, progress=False)["summary"]
                if summary.get("pa_mpjpe_mm") is not None:
                    last_val = summary["pa_mpjpe_mm"]
                    row = {"val/pa_mpjpe_mm": last_val}
                    if summary.get("mpjpe_mm") is not None:  # None where GT is not in the camera frame
                        row["val/mpjpe_mm"] = summary["mpjpe_mm"]
                    logger.log(step, row)
            if step % cfg.train.checkpoint_every == 0 or step == num_steps:
                save_checkpoint(manager, state, _iterator_state(it))
            bar.update(1)
    finally:
        bar.close()
        manager.wait_until_finished()
        manager.close()
        logger.close()
    if is_main and logger.path.exists():
        plot_loss_curves(logger.path, workdir / "loss_curves.png")
    return {
        "workdir": str(workdir), "steps": step, "start_step": start_step,
        "final_metrics": last, "val_pa_mpjpe_mm": last_val,
        "nonfinite_total": int(jax.device_get(state.nonfinite_total)),
        "seconds": time.time() - t_start,
        "checkpoint_dir": str(workdir / "checkpoints"),
    }
