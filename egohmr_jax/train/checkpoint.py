"""Save and restore a TrainState with the data-iterator state, through `egohmr_jax.runs`."""

from __future__ import annotations

import json

import jax
import orbax.checkpoint as ocp

from egohmr_jax import runs
from egohmr_jax.config import Config
from egohmr_jax.train import optim
from egohmr_jax.train.state import TrainState

__all__ = ["checkpoint_manager", "restore_checkpoint", "save_checkpoint"]


def checkpoint_manager(workdir, cfg: Config) -> ocp.CheckpointManager:
    """The run's checkpoint manager with cfg.train's retention and async settings."""
    return runs.checkpoint_manager(workdir, max_to_keep=cfg.train.keep_checkpoints,
                                   async_save=cfg.train.async_checkpoint)


def _iter_state_to_json(state) -> dict:
    if state is None:
        return {"kind": "none"}
    if isinstance(state, bytes):
        return {"kind": "bytes", "value": state.decode("utf-8")}
    return {"kind": "json", "value": json.loads(json.dumps(state))}


def _iter_state_from_json(d: dict):
    if d["kind"] == "none":
        return None
    if d["kind"] == "bytes":
        return d["value"].encode("utf-8")
    return d["value"]


def save_checkpoint(manager, state: TrainState, data_state=None, *, force: bool = False) -> None:
    """Save TrainState + data-iterator state under the state's step (async when enabled).

    orbax writes into a temporary directory and renames it when complete, so a killed save
    leaves no half-written step that `latest_step` would pick.
    """
    step = int(jax.device_get(state.step))
    manager.save(step, args=ocp.args.Composite(
        state=ocp.args.StandardSave(state),
        data=ocp.args.JsonSave(_iter_state_to_json(data_state))), force=force)


def _abstract(tree):
    return jax.tree.map(
        lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=getattr(x, "sharding", None)),
        tree)


def _optimizer_states_in(state: TrainState, layout: str) -> TrainState:
    return state.replace(opt_state=optim.to_layout(state.opt_state, state.params, layout),
                         disc_opt_state=optim.to_layout(state.disc_opt_state, state.disc_params,
                                                        layout))


def _in_other_layout(abstract: TrainState) -> TrainState | None:
    """`abstract` with its optimiser states in the layout it does not use (None: both agree)."""
    layout = optim.layout_of(abstract.opt_state, abstract.params)
    other = _optimizer_states_in(abstract, next(x for x in optim.LAYOUTS if x != layout))
    if jax.tree.structure(other) == jax.tree.structure(abstract):
        return None
    sharding = abstract.step.sharding  # the new moment vectors are placed like the state
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding or sharding),
                        other)


def restore_checkpoint(manager, target: TrainState, step: int | None = None):
    """Restore (state, data_state, step) from `step` or from the latest readable checkpoint.

    Checkpoints that fail to read (e.g. a directory damaged after the fact) are skipped with a
    warning, newest first. Returns None when there is no readable checkpoint. A checkpoint
    whose optimiser states are in the other train.optimizer_layout is converted to the
    target's (exactly: see optim.to_layout).
    """
    abstract = _abstract(target)
    layout = optim.layout_of(target.opt_state, target.params)

    def read(s, like):
        return manager.restore(s, args=ocp.args.Composite(
            state=ocp.args.StandardRestore(like), data=ocp.args.JsonRestore()))

    def restore(s):
        try:
            return read(s, abstract)
        except Exception as err:  # noqa: BLE001 - retried in the other layout, else re-raised
            other = _in_other_layout(abstract)
            if other is None:
                raise
            try:
                restored = read(s, other)
            except Exception:  # noqa: BLE001
                raise err from None
        state = jax.jit(_optimizer_states_in, static_argnums=1)(restored["state"], layout)
        return {**restored, "state": state}

    found = runs.restore_first_readable(manager, restore, step)
    if found is None:
        return None
    restored, s = found
    return restored["state"], _iter_state_from_json(restored["data"]), s
