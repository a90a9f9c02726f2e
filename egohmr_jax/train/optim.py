"""The optimisers and their learning-rate schedules: the one place that knows the schedule
kinds and how long a run and its decay are."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import optax

from egohmr_jax.config import Config, TrainConfig

__all__ = ["LAYOUTS", "LR_SCHEDULES", "decay_steps", "learning_rate_schedule", "make_optimizer",
           "layout_of", "optimizer_key", "optimizers", "to_layout", "total_steps", "with_run_length"]

LR_SCHEDULES = ("constant", "cosine")
LAYOUTS = ("per_leaf", "flat")


def learning_rate_schedule(peak: float, kind: str = "constant", warmup_steps: int = 0,
                           decay_steps: int | None = None):
    """The learning rate of each step: a constant, or linear warm-up then cosine decay to 0."""
    if kind == "constant":
        return peak
    if kind != "cosine":
        raise ValueError(f"train.lr_schedule must be one of {LR_SCHEDULES}, got {kind!r}")
    if not decay_steps or decay_steps <= warmup_steps:
        raise ValueError(f"the cosine schedule needs train.lr_decay_steps (or train.num_steps) > "
                         f"train.warmup_steps={warmup_steps}; got {decay_steps}")
    return optax.warmup_cosine_decay_schedule(0.0, peak, warmup_steps, decay_steps, end_value=0.0)


def make_optimizer(name: str, learning_rate, weight_decay: float, grad_clip: float | None,
                   layout: str = "per_leaf") -> optax.GradientTransformation:
    """Adam or AdamW with optional global-norm gradient clipping (applied first).

    learning_rate: a float or an optax schedule (see learning_rate_schedule).
    layout: "per_leaf" (moments shaped as the parameters) or "flat" (optax.flatten: the
    same update on one vector of every parameter; see `to_layout`)."""
    if layout not in LAYOUTS:
        raise ValueError(f"train.optimizer_layout must be one of {LAYOUTS}, got {layout!r}")
    if name == "adamw":
        opt = optax.adamw(learning_rate, weight_decay=weight_decay)
    elif name == "adam":
        opt = optax.adam(learning_rate)
    else:
        raise ValueError(f"train.optimizer must be 'adam' or 'adamw', got {name!r}")
    if grad_clip is not None and grad_clip > 0:
        opt = optax.chain(optax.clip_by_global_norm(grad_clip), opt)
    # "flat": far fewer HLO ops (a faster compile), but each step concatenates the gradients
    # and parameters and slices the update apart: three more passes over every parameter,
    # which made the paper-size bf16 step 1.16-1.36x slower on a CPU (docs/benchmarks.md).
    return optax.flatten(opt) if layout == "flat" else opt


def to_layout(opt_state, params, layout: str):
    """An optimiser state of either layout (of `make_optimizer` over `params`) in `layout`.

    The flat layout is the per-leaf one with every parameter-shaped subtree raveled in
    jax.tree.leaves order (what optax.flatten does), so the conversion is exact either way.
    Works on arrays and on jax.ShapeDtypeStruct trees alike.
    """
    if layout not in LAYOUTS:
        raise ValueError(f"optimizer layout must be one of {LAYOUTS}, got {layout!r}")
    leaves, treedef = jax.tree.flatten(params)
    sizes = [int(np.prod(leaf.shape)) for leaf in leaves]
    total = sum(sizes)
    if layout == "flat":
        def is_moment(node):
            return jax.tree.structure(node) == treedef

        def ravel(node):
            if not is_moment(node):
                return node
            parts = jax.tree.leaves(node)
            if isinstance(parts[0], jax.ShapeDtypeStruct):
                return jax.ShapeDtypeStruct((total,), parts[0].dtype)
            return jnp.concatenate([jnp.ravel(x) for x in parts])

        return jax.tree.map(ravel, opt_state, is_leaf=is_moment)

    offsets = np.cumsum([0, *sizes])

    def unravel(leaf):
        if getattr(leaf, "shape", None) != (total,):
            return leaf
        if isinstance(leaf, jax.ShapeDtypeStruct):
            parts = [jax.ShapeDtypeStruct(p.shape, leaf.dtype) for p in leaves]
        else:
            parts = [leaf[offsets[i]:offsets[i + 1]].reshape(p.shape) for i, p in enumerate(leaves)]
        return jax.tree.unflatten(treedef, parts)

    return jax.tree.map(unravel, opt_state)


def layout_of(opt_state, params) -> str:
    """The layout of an optimiser state over `params` (the first of LAYOUTS when both fit)."""
    structure = jax.tree.structure(opt_state)
    for layout in LAYOUTS:
        if jax.tree.structure(to_layout(opt_state, params, layout)) == structure:
            return layout
    raise ValueError("the optimiser state is in neither layout of these parameters")


def decay_steps(t: TrainConfig) -> int | None:
    """Steps the cosine schedule decays over: lr_decay_steps, else num_steps (None for an
    epoch-based run, whose length train() learns from the dataset)."""
    return t.lr_decay_steps if t.lr_decay_steps is not None else t.num_steps


def total_steps(cfg: Config, num_train_frames: int) -> int:
    """The run's length in steps: train.num_steps, else train.epochs over the training frames."""
    if cfg.train.num_steps is not None:
        return int(cfg.train.num_steps)
    return max(1, math.ceil(cfg.train.epochs * num_train_frames / cfg.train.batch_size))


def with_run_length(cfg: Config, num_steps: int) -> Config:
    """The config the optimisers of a `num_steps` run are built from: a decaying schedule
    without train.lr_decay_steps decays over the whole run (an epoch-based run learns its
    length only from the dataset). config.yaml keeps what the user wrote."""
    t = cfg.train
    if t.lr_schedule == "constant" or t.lr_decay_steps is not None:
        return cfg
    return dataclasses.replace(cfg, train=dataclasses.replace(t, lr_decay_steps=num_steps))


def optimizers(cfg: Config) -> tuple[optax.GradientTransformation, optax.GradientTransformation]:
    """(generator, discriminator) optimisers of cfg.train."""
    t = cfg.train

    def rate(peak):
        return learning_rate_schedule(peak, t.lr_schedule, t.warmup_steps, decay_steps(t))

    gen = make_optimizer(t.optimizer, rate(t.learning_rate), t.weight_decay, t.grad_clip,
                         t.optimizer_layout)
    disc = make_optimizer(t.optimizer, rate(t.disc_learning_rate), t.disc_weight_decay,
                          t.disc_grad_clip, t.optimizer_layout)
    return gen, disc


def optimizer_key(t: TrainConfig) -> tuple:
    """The settings the optimisers depend on (a key for memoised train steps)."""
    # The run length matters only to a decaying schedule; keying on it otherwise would compile
    # a new step for every num_steps.
    schedule = (t.lr_schedule,) if t.lr_schedule == "constant" else (t.lr_schedule, t.warmup_steps, decay_steps(t))
    return (t.optimizer, t.learning_rate, schedule, t.weight_decay, t.grad_clip,
            t.disc_learning_rate, t.disc_weight_decay, t.disc_grad_clip, t.optimizer_layout)
