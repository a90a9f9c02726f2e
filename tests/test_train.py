"""Train step and loop on the tiny model (see conftest.py)."""

import json

import jax
import jax.flatten_util
import numpy as np
import optax
import pytest

from egohmr_jax import runs
from egohmr_jax import train as train_mod
from egohmr_jax.config import Config, TrainConfig
from egohmr_jax.nets.discriminator import Discriminator
from egohmr_jax.nets.egohmr import EgoHMR
from egohmr_jax.train import loop, optim

pytestmark = pytest.mark.usefixtures("persistent_xla_cache")


def _setup(cfg):
    model, disc = EgoHMR(cfg.model), Discriminator()
    mesh = train_mod.make_mesh(1)
    state = train_mod.replicate(
        train_mod.create_train_state(cfg, model, disc, jax.random.key(0)), mesh)
    return model, disc, mesh, state, train_mod.make_train_step(cfg, model, disc, mesh=mesh)


@pytest.mark.slow
def test_loss_decreases_on_a_fixed_batch(tiny_cfg, random_batch):
    cfg = tiny_cfg()
    _, _, mesh, state, step = _setup(cfg)
    batch = train_mod.shard_batch(random_batch(), mesh)
    losses = []
    for _ in range(25):
        state, metrics = step(state, batch)
        losses.append(float(metrics["loss"]))
    assert np.all(np.isfinite(losses))
    assert np.mean(losses[-5:]) < 0.9 * np.mean(losses[:5])
    assert int(state.step) == 25 and int(state.nonfinite_total) == 0
    assert "disc_loss" in metrics and any(k.startswith("loss/") for k in metrics)


def test_frames_without_a_weak_label_change_no_loss_term_and_no_update(tiny_cfg, random_batch):
    # Frames 2 and 3 have no weak label: whatever their placeholder label holds, every loss
    # term, the generator's update and the discriminator's update are the same.
    cfg = tiny_cfg()
    _, _, mesh, state, step = _setup(cfg)
    start = jax.device_get(state)
    batch = random_batch(seed=3)
    batch["has_weak"] = np.array([True, True, False, False])
    other = {k: v.copy() for k, v in batch.items()}
    other["weak_pose"][2:] = random_batch(seed=4)["weak_pose"][2:]
    other["weak_betas"][2:] = 5.0
    placeholders = {k: v.copy() for k, v in batch.items()}
    placeholders["weak_pose"][2:] = np.eye(3, dtype=np.float32)  # what the readers put there
    placeholders["weak_betas"][2:] = 0.0
    results = []
    for b in (batch, other, placeholders):
        fresh = train_mod.replicate(start, mesh)
        new_state, metrics = step(fresh, train_mod.shard_batch(b, mesh))
        results.append((jax.device_get(new_state), jax.device_get(metrics)))
    (ref_state, ref_metrics), *rest = results
    for new_state, metrics in rest:
        for key, value in ref_metrics.items():
            np.testing.assert_allclose(metrics[key], value, rtol=1e-5, atol=1e-7, err_msg=key)
        np.testing.assert_allclose(
            jax.flatten_util.ravel_pytree(new_state.params)[0],
            jax.flatten_util.ravel_pytree(ref_state.params)[0], rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(
            jax.flatten_util.ravel_pytree(new_state.disc_params)[0],
            jax.flatten_util.ravel_pytree(ref_state.disc_params)[0], rtol=1e-5, atol=1e-7)
    # The labelled frames do drive the update: changing one of their labels changes it.
    labelled = {k: v.copy() for k, v in batch.items()}
    labelled["weak_betas"][0] += 1.0
    _, changed = step(train_mod.replicate(start, mesh), train_mod.shard_batch(labelled, mesh))
    assert not np.isclose(float(changed["loss/betas"]), float(ref_metrics["loss/betas"]))
    assert not np.isclose(float(changed["disc/disc_real"]), float(ref_metrics["disc/disc_real"]))


def test_nonfinite_batch_is_skipped_and_counted(tiny_cfg, random_batch, trees_equal):
    cfg = tiny_cfg()
    _, _, mesh, state, step = _setup(cfg)
    before = jax.device_get(state)
    bad = random_batch()
    bad["image"][0, 0, 0, 0] = np.nan
    state, metrics = step(state, train_mod.shard_batch(bad, mesh))
    assert not bool(metrics["finite"])
    after = jax.device_get(state)
    assert trees_equal(before.params, after.params)
    assert trees_equal(before.disc_params, after.disc_params)
    assert trees_equal(before.opt_state, after.opt_state)
    assert int(after.nonfinite_total) == 1 and int(after.nonfinite_in_a_row) == 1
    assert int(after.step) == 1  # the step key still advances
    state, metrics = step(state, train_mod.shard_batch(random_batch(), mesh))
    assert bool(metrics["finite"])
    assert int(state.nonfinite_in_a_row) == 0 and int(state.nonfinite_total) == 1
    assert not trees_equal(before.params, jax.device_get(state.params))


def test_training_stops_after_max_nonfinite_in_a_row(memory_data, monkeypatch, tmp_path, tiny_cfg):
    real_shard = train_mod.shard_batch

    def poisoned(batch, mesh, keys=train_mod.TRAIN_KEYS):
        batch = dict(batch)
        batch["image"] = np.full_like(batch["image"], np.nan)
        return real_shard(batch, mesh, keys)

    monkeypatch.setattr(loop, "shard_batch", poisoned)
    with pytest.raises(train_mod.NonFiniteLossError, match="3 train steps in a row"):
        train_mod.train(tiny_cfg(num_steps=10), tmp_path / "run", progress=False)
    rows = [json.loads(line) for line in open(tmp_path / "run" / "metrics.jsonl")]
    assert [r["nonfinite_in_a_row"] for r in rows] == [1.0, 2.0]


def test_train_loop_writes_run_files(memory_data, tmp_path, tiny_cfg, records):
    cfg = tiny_cfg(num_steps=3, checkpoint_every=2)
    out = train_mod.train(cfg, tmp_path / "run", progress=False)
    run = tmp_path / "run"
    assert out["steps"] == 3 and out["nonfinite_total"] == 0
    rows = train_mod.read_metrics(run / "metrics.jsonl")
    assert [r["step"] for r in rows] == [1, 2, 3]
    assert all(np.isfinite(r["loss"]) for r in rows)
    assert (run / "loss_curves.png").stat().st_size > 1000
    assert (run / "config.yaml").is_file()
    from egohmr_jax.config import load_config
    assert load_config(run / "config.yaml") == cfg
    manager = train_mod.checkpoint_manager(run, cfg)
    assert sorted(manager.all_steps()) == [2, 3]
    manager.close()
    assert runs.latest_step(run) == 3 and runs.same_config(run, cfg) is True
    # mean_betas came from the training weak labels, not the model's zeros.
    model, disc = EgoHMR(cfg.model), Discriminator()
    target = train_mod.create_train_state(cfg, model, disc, jax.random.key(0))
    manager = train_mod.checkpoint_manager(run, cfg)
    state, _, step = train_mod.restore_checkpoint(manager, target)
    manager.close()
    expected = np.mean([r["weak_betas"] for r in records(8)], axis=0)
    np.testing.assert_allclose(np.asarray(state.constants["mean_betas"]), expected, rtol=1e-5)
    assert step == 3
    with pytest.raises(FileExistsError, match="resume"):
        train_mod.train(cfg, run, progress=False)
    assert any((run / "tensorboard").iterdir())


def test_bad_settings_are_rejected():
    with pytest.raises(ValueError, match="adam"):
        train_mod.make_optimizer("sgd", 1e-4, 0.0, None)
    with pytest.raises(ValueError, match="num_devices"):
        train_mod.make_mesh(len(jax.devices()) + 1)


def test_cosine_schedule_warms_up_decays_to_zero_and_drives_both_optimizers():
    rate = train_mod.learning_rate_schedule(1e-3, "cosine", warmup_steps=10, decay_steps=110)
    assert float(rate(0)) == 0.0 and float(rate(10)) == pytest.approx(1e-3)
    assert float(rate(60)) == pytest.approx(0.5e-3, rel=1e-4) and float(rate(110)) == pytest.approx(0.0, abs=1e-12)
    assert train_mod.learning_rate_schedule(1e-3) == 1e-3
    with pytest.raises(ValueError, match="lr_decay_steps"):
        train_mod.learning_rate_schedule(1e-3, "cosine", warmup_steps=10, decay_steps=None)
    # The optimizers follow the schedule: the first update of a warm-up from 0 is zero.
    cfg = Config(train=TrainConfig(lr_schedule="cosine", warmup_steps=5, num_steps=50, grad_clip=None))
    gen, disc = optim.optimizers(cfg)
    params = {"w": jax.numpy.ones(3)}
    for opt in (gen, disc):
        updates, _ = opt.update({"w": jax.numpy.ones(3)}, opt.init(params), params)
        assert float(jax.numpy.max(jax.numpy.abs(updates["w"]))) == 0.0
    with pytest.raises(ValueError, match="lr_schedule"):
        train_mod.learning_rate_schedule(1e-3, "step")


def test_both_optimizer_layouts_make_the_same_updates_and_convert_exactly():
    rng = np.random.default_rng(0)
    params = {"a": {"kernel": rng.normal(size=(3, 4)).astype(np.float32)},
              "b": rng.normal(size=(5,)).astype(np.float32)}
    per_leaf = optim.make_optimizer("adamw", 1e-2, 1e-4, 1.0, "per_leaf")
    flat = optim.make_optimizer("adamw", 1e-2, 1e-4, 1.0, "flat")
    p1, s1 = params, per_leaf.init(params)
    p2, s2 = params, flat.init(params)
    assert optim.layout_of(s1, params) == "per_leaf" and optim.layout_of(s2, params) == "flat"
    for _ in range(3):
        grads = jax.tree.map(lambda x: rng.normal(size=x.shape).astype(np.float32), params)
        u1, s1 = per_leaf.update(grads, s1, p1)
        u2, s2 = flat.update(grads, s2, p2)
        p1, p2 = optax.apply_updates(p1, u1), optax.apply_updates(p2, u2)
    for x, y in zip(jax.tree.leaves(p1), jax.tree.leaves(p2)):
        np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-7)
    converted = optim.to_layout(s2, params, "per_leaf")
    assert jax.tree.structure(converted) == jax.tree.structure(s1)
    for x, y in zip(jax.tree.leaves(converted), jax.tree.leaves(s1)):
        np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-7)
    # Exact both ways, and a no-op in the state's own layout.
    back = optim.to_layout(converted, params, "flat")
    assert all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(back), jax.tree.leaves(s2)))
    assert jax.tree.structure(optim.to_layout(s1, params, "per_leaf")) == jax.tree.structure(s1)
    abstract = jax.eval_shape(lambda s: optim.to_layout(s, params, "flat"), s1)
    assert jax.tree.structure(abstract) == jax.tree.structure(s2)
    with pytest.raises(ValueError, match="optimizer_layout"):
        optim.make_optimizer("adam", 1e-4, 0.0, None, "packed")


def test_an_epoch_based_cosine_run_decays_over_its_whole_length(tiny_cfg):
    cfg = tiny_cfg(num_steps=None, epochs=3, lr_schedule="cosine", warmup_steps=1)
    steps = optim.total_steps(cfg, num_train_frames=8)
    assert steps == 6  # ceil(3 * 8 / 4)
    assert optim.decay_steps(optim.with_run_length(cfg, steps).train) == steps
    fixed = tiny_cfg(lr_schedule="cosine", warmup_steps=1, lr_decay_steps=3)
    assert optim.with_run_length(fixed, steps) is fixed
