"""Run directories: config, checkpoints and reports; a copied run still restores."""

import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from egohmr_jax import runs
from egohmr_jax import train as train_mod
from egohmr_jax.nets.egohmr import sample_poses

pytestmark = pytest.mark.usefixtures("persistent_xla_cache")


@pytest.mark.slow
def test_a_copied_run_restores_and_predicts(memory_data, tmp_path, tiny_cfg, trees_equal):
    cfg = tiny_cfg(num_steps=1)
    original = tmp_path / "original"
    assert runs.same_config(original, cfg) is None and runs.latest_step(original) is None
    train_mod.train(cfg, original, progress=False)
    assert runs.same_config(original, cfg) is True
    assert runs.same_config(original, tiny_cfg(num_steps=2)) is False
    _, _, before = runs.restore_for_inference(original)

    copy = tmp_path / "elsewhere" / "copy"
    shutil.copytree(original, copy)
    shutil.rmtree(original)
    assert runs.latest_step(copy) == 1 and runs.read_config(copy) == cfg
    cfg2, model, variables = runs.restore_for_inference(copy)
    assert cfg2 == cfg
    assert set(variables) == set(runs.INFERENCE_COLLECTIONS)
    assert trees_equal(before, variables)

    image = jnp.zeros((1, cfg.data.image_size, cfg.data.image_size, 3), jnp.float32)
    zoom = jnp.zeros((1, cfg.data.zoom_size, cfg.data.zoom_size, 3), jnp.float32)
    out = jax.jit(lambda v: sample_poses(model, v, image, zoom, jax.random.key(0), 2))(variables)
    assert np.all(np.isfinite(np.asarray(out.rotmat)))
    assert runs.read_config(copy, ["train.num_steps=5"]).train.num_steps == 5


def test_missing_pieces_say_what_is_missing(tmp_path, tiny_cfg):
    with pytest.raises(FileNotFoundError, match="training run directory"):
        runs.read_config(tmp_path)
    runs.write_config(tmp_path, tiny_cfg())
    assert runs.read_config(tmp_path) == tiny_cfg()
    with pytest.raises(FileNotFoundError, match="no readable checkpoint"):
        runs.restore_for_inference(tmp_path)
    with pytest.raises(FileNotFoundError, match="egohmr evaluate"):
        runs.read_report(tmp_path)


def test_reports_round_trip(tmp_path):
    report = {"name": "r", "split": "test", "num_frames": 0, "num_samples": 2,
              "summary": {"pa_mpjpe_mm": None, "mpjpe_mm": None}}
    json_path, md_path = runs.write_report(tmp_path, report, "eval_test")
    assert runs.read_report(tmp_path) == report == runs.read_report(json_path)
    assert "No frames with ground truth" in md_path.read_text()
