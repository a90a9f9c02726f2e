"""Train step and loop on the tiny model (ResNet (1,1,1,1) width 8, 32 px, T = 10)."""

import json
import os
import tempfile

import jax
import numpy as np
import pytest

from egohmr_jax import train as train_mod
from egohmr_jax.config import Config
from egohmr_jax.data import pipeline
from egohmr_jax.data.pipeline import DataConfig, InMemorySource
from egohmr_jax.nets.discriminator import Discriminator
from egohmr_jax.nets.egohmr import EgoHMR, ModelConfig
from egohmr_jax.smpl.rotations import axis_angle_to_matrix
from egohmr_jax.train import TrainConfig


XLA_CACHE_DIR = os.environ.get("EGOHMR_TEST_XLA_CACHE",
                               os.path.join(tempfile.gettempdir(), "egohmr_jax_test_xla_cache"))


@pytest.fixture(autouse=True, scope="module")
def persistent_xla_cache():
    """Compiling the tiny train step takes minutes on a loaded 2-core CPU, so compiled
    programs are kept on disk and reused by later test files, subprocesses and runs."""
    names = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs",
             "jax_persistent_cache_min_entry_size_bytes")
    old = {n: getattr(jax.config, n) for n in names}
    jax.config.update("jax_compilation_cache_dir", XLA_CACHE_DIR)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    yield
    for n, v in old.items():
        jax.config.update(n, v)


def tiny_cfg(**train_overrides) -> Config:
    train = dict(batch_size=4, num_steps=4, log_every=1, val_every=0, checkpoint_every=100,
                 max_nonfinite=3, async_checkpoint=False)
    train.update(train_overrides)
    return Config(model=ModelConfig.tiny(),
                  data=DataConfig(root="in-memory", image_size=32, zoom_size=8),
                  train=TrainConfig(**train))


def random_batch(seed=0, batch_size=4):
    rng = np.random.default_rng(seed)
    pose = axis_angle_to_matrix(0.3 * rng.normal(size=(batch_size, 24, 3)).astype(np.float32))
    return {"image": rng.random((batch_size, 32, 32, 3), dtype=np.float32),
            "zoom": rng.random((batch_size, 8, 8, 3), dtype=np.float32),
            "weak_pose": np.asarray(pose, np.float32),
            "weak_betas": rng.normal(size=(batch_size, 10)).astype(np.float32),
            "has_weak": np.ones(batch_size, bool)}


def records(n=8, seed=0):
    rng = np.random.default_rng(seed)
    pose = np.asarray(axis_angle_to_matrix(0.3 * rng.normal(size=(n, 24, 3)).astype(np.float32)))
    return [{"frame": rng.integers(0, 255, size=(40, 48, 3), dtype=np.uint8),
             "weak_pose": pose[i].astype(np.float32),
             "weak_betas": rng.normal(size=10).astype(np.float32), "has_weak": np.bool_(True),
             "gt_joints": rng.normal(size=(15, 3)).astype(np.float32), "has_gt": np.bool_(True),
             "action": np.int32(i % 3), "subject": np.int32(0), "index": np.int64(i)}
            for i in range(n)]


@pytest.fixture
def memory_data(monkeypatch):
    """make_source returns in-memory records (train split 8 frames, others 4)."""
    def make_source(data_cfg, split):
        return InMemorySource(records(8 if split in ("train", data_cfg.train_split) else 4,
                                      seed=0 if split == "train" else 1))
    monkeypatch.setattr(pipeline, "make_source", make_source)
    return make_source


def _setup(cfg):
    model, disc = EgoHMR(cfg.model), Discriminator()
    mesh = train_mod.make_mesh(1)
    state = train_mod.replicate(
        train_mod.create_train_state(cfg, model, disc, jax.random.key(0)), mesh)
    return model, disc, mesh, state, train_mod.make_train_step(cfg, model, disc, mesh=mesh)


def _params_equal(a, b):
    return all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def test_loss_decreases_on_a_fixed_batch():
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


def test_nonfinite_batch_is_skipped_and_counted():
    cfg = tiny_cfg()
    _, _, mesh, state, step = _setup(cfg)
    before = jax.device_get(state)
    bad = random_batch()
    bad["image"][0, 0, 0, 0] = np.nan
    state, metrics = step(state, train_mod.shard_batch(bad, mesh))
    assert not bool(metrics["finite"])
    after = jax.device_get(state)
    assert _params_equal(before.params, after.params)
    assert _params_equal(before.disc_params, after.disc_params)
    assert _params_equal(before.opt_state, after.opt_state)
    assert int(after.nonfinite_total) == 1 and int(after.nonfinite_in_a_row) == 1
    assert int(after.step) == 1  # the step key still advances
    state, metrics = step(state, train_mod.shard_batch(random_batch(), mesh))
    assert bool(metrics["finite"])
    assert int(state.nonfinite_in_a_row) == 0 and int(state.nonfinite_total) == 1
    assert not _params_equal(before.params, jax.device_get(state.params))


def test_training_stops_after_max_nonfinite_in_a_row(memory_data, monkeypatch, tmp_path):
    real_shard = train_mod.shard_batch

    def poisoned(batch, mesh, keys=train_mod.TRAIN_KEYS):
        batch = dict(batch)
        batch["image"] = np.full_like(batch["image"], np.nan)
        return real_shard(batch, mesh, keys)

    monkeypatch.setattr(train_mod, "shard_batch", poisoned)
    with pytest.raises(train_mod.NonFiniteLossError, match="3 train steps in a row"):
        train_mod.train(tiny_cfg(num_steps=10), tmp_path / "run", progress=False)
    rows = [json.loads(line) for line in open(tmp_path / "run" / "metrics.jsonl")]
    assert [r["nonfinite_in_a_row"] for r in rows] == [1.0, 2.0]


def test_train_loop_writes_run_files(memory_data, tmp_path):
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
    try:
        import tensorboardX  # noqa: F401
        assert any((run / "tensorboard").iterdir())
    except ImportError:
        pass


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
    gen, disc = train_mod._optimizers(cfg)
    params = {"w": jax.numpy.ones(3)}
    for opt in (gen, disc):
        updates, _ = opt.update({"w": jax.numpy.ones(3)}, opt.init(params), params)
        assert float(jax.numpy.max(jax.numpy.abs(updates["w"]))) == 0.0
    with pytest.raises(ValueError, match="lr_schedule"):
        train_mod.learning_rate_schedule(1e-3, "step")
