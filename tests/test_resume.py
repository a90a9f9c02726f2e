"""Checkpoint / resume: exact continuation, and no unreadable latest checkpoint."""

import shutil

import jax
import pytest

from egohmr_jax import train as train_mod
from egohmr_jax.nets.discriminator import Discriminator
from egohmr_jax.nets.egohmr import EgoHMR
from egohmr_jax.train import optim

pytestmark = pytest.mark.usefixtures("persistent_xla_cache")


def _restore(run, cfg):
    target = train_mod.create_train_state(cfg, EgoHMR(cfg.model), Discriminator(),
                                          jax.random.key(0))
    manager = train_mod.checkpoint_manager(run, cfg)
    try:
        return train_mod.restore_checkpoint(manager, target)
    finally:
        manager.close()


#: A schedule that moves with the step: the harder case for an exact resume (a constant rate
#: hides a step count restored wrong). lr_decay_steps is fixed, since by default the schedule
#: spans the run's num_steps, which differs between the k-step first half and the 2k-step whole.
SCHEDULE = {"lr_schedule": "cosine", "warmup_steps": 1, "lr_decay_steps": 4}


@pytest.mark.slow
def test_k_plus_resume_plus_k_equals_2k_straight(memory_data, tmp_path, tiny_cfg, trees_equal):
    k = 2
    straight = train_mod.train(tiny_cfg(num_steps=2 * k, async_checkpoint=True, **SCHEDULE),
                               tmp_path / "straight", progress=False)
    train_mod.train(tiny_cfg(num_steps=k, async_checkpoint=True, **SCHEDULE), tmp_path / "split",
                    progress=False)
    resumed = train_mod.train(tiny_cfg(num_steps=2 * k, async_checkpoint=True, **SCHEDULE),
                              tmp_path / "split", resume=True, progress=False)
    assert straight["steps"] == resumed["steps"] == 2 * k and resumed["start_step"] == k
    cfg = tiny_cfg(**SCHEDULE)
    a, data_a, step_a = _restore(tmp_path / "straight", cfg)
    b, data_b, step_b = _restore(tmp_path / "split", cfg)
    assert step_a == step_b == 2 * k
    assert trees_equal(a.params, b.params)
    assert trees_equal(a.disc_params, b.disc_params)
    assert trees_equal(a.opt_state, b.opt_state)
    assert trees_equal(a.batch_stats, b.batch_stats)
    assert data_a == data_b  # the data iterator is at the same position
    # The last logged losses agree too (same batches, same keys).
    last = lambda run: train_mod.read_metrics(run / "metrics.jsonl")[-1]["loss"]  # noqa: E731
    assert last(tmp_path / "straight") == last(tmp_path / "split")


@pytest.mark.slow
def test_a_checkpoint_of_the_other_optimizer_layout_resumes_converted(memory_data, tmp_path,
                                                                        tiny_cfg, trees_equal):
    """A run saved with the flat layout (the only one before train.optimizer_layout) resumes
    in the per-leaf one: its moments converted exactly, its steps continued."""
    run = tmp_path / "run"
    train_mod.train(tiny_cfg(num_steps=2, optimizer_layout="flat"), run, progress=False)
    flat, _, _ = _restore(run, tiny_cfg(optimizer_layout="flat"))
    per_leaf, _, step = _restore(run, tiny_cfg())
    assert step == 2 and optim.layout_of(per_leaf.opt_state, per_leaf.params) == "per_leaf"
    assert trees_equal(per_leaf.opt_state, optim.to_layout(flat.opt_state, flat.params, "per_leaf"))
    assert trees_equal(per_leaf.disc_opt_state,
                       optim.to_layout(flat.disc_opt_state, flat.disc_params, "per_leaf"))
    assert trees_equal(per_leaf.params, flat.params)
    out = train_mod.train(tiny_cfg(num_steps=3), run, resume=True, progress=False)
    assert out["start_step"] == 2 and out["steps"] == 3


def test_interrupted_or_damaged_latest_checkpoint_is_not_used(memory_data, tmp_path, tiny_cfg):
    run = tmp_path / "run"
    train_mod.train(tiny_cfg(num_steps=2, checkpoint_every=1), run, progress=False)
    ckpt = run / "checkpoints"
    assert sorted(int(p.name) for p in ckpt.iterdir() if p.name.isdigit()) == [1, 2]
    # A save killed midway leaves only orbax's temporary directory: never a step.
    shutil.copytree(ckpt / "2", ckpt / "7.orbax-checkpoint-tmp-1234")
    # A step directory damaged after the fact (its array data deleted) is skipped.
    shutil.copytree(ckpt / "2", ckpt / "5")
    for path in sorted((ckpt / "5" / "state").rglob("*"), reverse=True):
        if path.is_file() and "metadata" not in path.name:
            path.unlink()
    with pytest.warns(UserWarning, match="step 5 .* unreadable"):
        state, _, step = _restore(run, tiny_cfg())
    assert step == 2 and int(state.step) == 2
    # Resuming continues from the newest readable checkpoint.
    with pytest.warns(UserWarning, match="step 5 .* unreadable"):
        out = train_mod.train(tiny_cfg(num_steps=3), run, resume=True, progress=False)
    assert out["start_step"] == 2 and out["steps"] == 3
