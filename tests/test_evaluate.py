"""K-sample evaluation, the mean-pose baseline, reports and the comparison table."""

import dataclasses
import functools
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import egohmr_jax.data as data_pkg
from egohmr_jax import evaluate as ev
from egohmr_jax import metrics, runs
from egohmr_jax import train as train_mod

pytestmark = pytest.mark.usefixtures("persistent_xla_cache")


def test_frame_errors_reduce_to_the_three_protocols():
    rng = np.random.default_rng(0)
    k, b = 10, 3
    gt = rng.normal(size=(b, 15, 3))
    samples = gt + 0.1 * rng.normal(size=(k, b, 15, 3))
    out = jax.device_get(ev.frame_errors(jnp.asarray(samples), jnp.asarray(gt)))
    hips = list(ev.HIP_INDICES)
    centre = lambda x: x - x[..., hips, :].mean(-2, keepdims=True)  # noqa: E731
    s, g = centre(samples), centre(gt)
    per_sample_pa = np.stack([np.asarray(metrics.pa_mpjpe(s[i], g)) for i in range(k)])
    per_sample_mp = np.linalg.norm(s - g, axis=-1).mean(-1)
    np.testing.assert_allclose(out["pa/mean_of_samples"], per_sample_pa.mean(0), rtol=1e-5)
    np.testing.assert_allclose(out["pa/best_of_k"], per_sample_pa.min(0), rtol=1e-5)
    np.testing.assert_allclose(out["pa/sample_mean"], metrics.pa_mpjpe(s.mean(0), g), rtol=1e-5)
    np.testing.assert_allclose(out["mpjpe/mean_of_samples"], per_sample_mp.mean(0), rtol=1e-5)
    np.testing.assert_allclose(out["mpjpe/best_of_k"], per_sample_mp.min(0), rtol=1e-5)
    parents = ev.MO2CAP2_PARENTS
    per_sample_ba = np.stack([np.asarray(metrics.ba_mpjpe(s[i], g, parents)) for i in range(k)])
    np.testing.assert_allclose(out["ba/mean_of_samples"], per_sample_ba.mean(0), rtol=1e-5)
    np.testing.assert_allclose(out["ba/best_of_k"], per_sample_ba.min(0), rtol=1e-5)
    np.testing.assert_allclose(out["ba/sample_mean"], metrics.ba_mpjpe(s.mean(0), g, parents), rtol=1e-5)
    spread = np.sqrt(((s - s.mean(0)) ** 2).sum(-1).mean(0))
    np.testing.assert_allclose(out["spread_joint"], spread, rtol=1e-5)
    # Averaging the samples first never does worse than the mean error (triangle inequality).
    assert np.all(out["mpjpe/sample_mean"] <= out["mpjpe/mean_of_samples"] + 1e-9)
    assert np.all(out["pa/best_of_k"] <= out["pa/mean_of_samples"])


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory, persistent_xla_cache, tiny_cfg, memory_source):
    # A module-scoped run needs its own patch of make_source (memory_data is function-scoped).
    mp = pytest.MonkeyPatch()
    mp.setattr(data_pkg, "make_source", functools.partial(memory_source, other_frames=5))
    run = tmp_path_factory.mktemp("eval") / "run"
    # Validation with the K and batch size the tests below use: one compiled sampler.
    # A checkpoint at both steps, for the learning curve's --step.
    cfg = tiny_cfg(num_steps=2, val_every=2, val_num_samples=3, val_max_frames=4, checkpoint_every=1)
    cfg = dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, batch_size=2))
    summary = train_mod.train(cfg, run, progress=False)
    assert summary["val_pa_mpjpe_mm"] > 0
    rows = train_mod.read_metrics(run / "metrics.jsonl")
    assert [r["step"] for r in rows if "val/pa_mpjpe_mm" in r] == [2]
    yield cfg, run
    mp.undo()


@pytest.mark.slow
def test_evaluate_is_deterministic_and_writes_reports(trained_run):
    cfg, run = trained_run
    a = ev.evaluate(cfg, run, split="test", num_samples=3, seed=0, progress=False)
    b = ev.evaluate(cfg, run, split="test", num_samples=3, seed=0, progress=False)
    c = ev.evaluate(cfg, run, split="test", num_samples=3, seed=1, progress=False)
    assert a == b
    assert a["protocols"] != c["protocols"]
    assert a["num_frames"] == 5 and a["num_samples"] == 3 and a["step"] == 2
    s = a["protocols"]
    assert s["best_of_k"]["pa_mpjpe_mm"] <= s["mean_of_samples"]["pa_mpjpe_mm"]
    assert s["best_of_k"]["ba_mpjpe_mm"] <= s["mean_of_samples"]["ba_mpjpe_mm"]
    assert a["summary"]["ba_mpjpe_mm"] == s["mean_of_samples"]["ba_mpjpe_mm"] > 0
    assert a["summary"]["pa_mpjpe_mm"] == s["mean_of_samples"]["pa_mpjpe_mm"] > 0
    assert a["summary"]["spread_mm"] > 0
    # Actions 0, 1, 2 of the records, weighted by their frame counts.
    assert {n: v["count"] for n, v in a["per_action"].items()} == {
        "squatting": 2, "walking": 2, "dancing": 1}
    counts = np.array([v["count"] for v in a["per_action"].values()])
    means = np.array([v["pa_mpjpe_mm"] for v in a["per_action"].values()])
    assert np.isclose((counts * means).sum() / counts.sum(), a["summary"]["pa_mpjpe_mm"])
    assert len(a["per_joint"]) == 15
    saved = json.loads((run / "eval_test.json").read_text())
    assert saved["protocols"] == c["protocols"]  # the last call wrote the files
    md = (run / "eval_test.md").read_text()
    assert "PA-MPJPE" in md and "squatting" in md and "left_knee" in md
    assert "| protocol | PA-MPJPE | BA-MPJPE | MPJPE |" in md
    # compare's table (the demo prints it) keeps its columns.
    assert ev.compare([a]).splitlines()[0] == ("| run | PA-MPJPE (a) | PA-MPJPE (b) | PA-MPJPE (c) "
                                              "| MPJPE (a) | spread | PA squatting | PA walking "
                                              "| PA dancing |")


def test_evaluate_step_scores_that_checkpoint_beside_the_runs_report(trained_run, capsys):
    from egohmr_jax import cli

    cfg, run = trained_run
    latest = ev.evaluate(cfg, run, num_samples=3, seed=0, progress=False)
    assert cli.main(["evaluate", str(run), "--step", "2", "1", "-k", "3", "--seed", "0", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "step 1: PA-MPJPE" in out and "eval_test_step2.md" in out
    first, last = (runs.read_report(run / f"eval_test_step{s}.json") for s in (1, 2))
    assert first["step"] == 1 and last["step"] == 2
    assert last["protocols"] == latest["protocols"]  # the newest checkpoint is step 2
    assert first["protocols"] != last["protocols"]
    assert runs.read_report(run)["step"] == 2  # step 1, evaluated last, left the run's report alone
    with pytest.raises(FileNotFoundError, match=r"no checkpoint for step 7 .*have \[1, 2\]"):
        ev.evaluate(cfg, run, num_samples=3, progress=False, step=7)


def test_mean_pose_baseline_compare_and_inference_loading(trained_run, records):
    cfg, run = trained_run
    base = ev.mean_pose_baseline(cfg, run, split="test")
    assert base["num_samples"] == 1 and base["num_frames"] == 5
    p = base["protocols"]
    assert p["mean_of_samples"] == p["sample_mean"] == p["best_of_k"]
    assert (run / "eval_test_mean_pose.json").is_file()
    # The mean rotation is a proper rotation.
    rot, betas = ev.mean_weak_pose(cfg)
    np.testing.assert_allclose(np.einsum("jab,jcb->jac", rot, rot),
                               np.broadcast_to(np.eye(3), rot.shape), atol=1e-4)
    np.testing.assert_allclose(betas, np.mean([r["weak_betas"] for r in records(8)], 0),
                               rtol=1e-5)
    if not (run / "eval_test.json").is_file():
        ev.evaluate(cfg, run, num_samples=2, progress=False)
    table = ev.compare([run, run / "eval_test_mean_pose.json"], names=["egohmr", "mean pose"])
    lines = table.splitlines()
    assert lines[0].startswith("| run | PA-MPJPE (a)")
    assert lines[2].startswith("| egohmr |") and lines[3].startswith("| mean pose |")
    assert f"{base['summary']['pa_mpjpe_mm']:.1f}" in lines[3]
    with pytest.raises(FileNotFoundError, match="egohmr evaluate"):
        ev.compare([run.parent])
    cfg2, model, variables = runs.restore_for_inference(run)
    assert cfg2 == cfg
    assert set(variables) == {"params", "batch_stats", "constants"}
    np.testing.assert_allclose(variables["constants"]["mean_betas"], betas, rtol=1e-5)


def test_evaluate_on_globalegomocap_reads_no_weak_labels_and_reports_aligned_errors_only(
        trained_run, tmp_path, monkeypatch, globalegomocap_release):
    # `egohmr evaluate RUN --set data.dataset=globalegomocap ...` on a run whose saved config
    # names its training weak labels, a file the test set neither has nor needs.
    from egohmr_jax.data.readers import make_source
    from egohmr_jax.data.readers.globalegomocap import RELEASE_SEQUENCES
    cfg, run = trained_run
    monkeypatch.setattr(data_pkg, "make_source", make_source)
    root = globalegomocap_release(tmp_path / "gem", {"jian3": RELEASE_SEQUENCES["jian3"]})
    data_cfg = dataclasses.replace(cfg.data, dataset="globalegomocap", root=str(root),
                                   weak_labels=str(tmp_path / "egopw_weak.npz"))
    gem_cfg = dataclasses.replace(cfg, data=data_cfg,
                                  eval=dataclasses.replace(cfg.eval, max_frames=4))
    report = ev.evaluate(gem_cfg, run, split="test", num_samples=3, seed=0, progress=False)
    assert report["num_frames"] == 4 and report["summary"]["pa_mpjpe_mm"] > 0
    assert report["summary"]["mpjpe_mm"] is None and "world frame" in report["note"]
    assert report["summary"]["ba_mpjpe_mm"] > 0
    assert all(v["mpjpe_mm"] is None for v in report["per_joint"].values())
    md = (run / "eval_test.md").read_text()
    assert "unaligned MPJPE is not reported" in md
    # Issue 12: PA, BA and PCK on GlobalEgoMocap, side by side in the protocol table.
    assert 0 <= report["summary"]["pck"] <= 100 and report["summary"]["pck_auc"] is not None
    assert "| protocol | PA-MPJPE | BA-MPJPE | MPJPE | 3DPCK@150 mm (%) |" in md
    assert report["body_parts"]["lower"]["mpjpe_mm"] is None
    assert report["body_parts"]["lower"]["pa_mpjpe_mm"] > 0


def test_cli_pck_threshold_and_the_new_sections(trained_run, capsys):
    from egohmr_jax import cli
    cfg, run = trained_run
    assert cli.main(["evaluate", str(run), "-k", "3", "--seed", "0", "--pck-threshold", "1", "-q"]) == 0
    tight = json.loads((run / "eval_test.json").read_text())
    assert cli.main(["evaluate", str(run), "-k", "3", "--seed", "0", "-q"]) == 0
    default = json.loads((run / "eval_test.json").read_text())
    out = capsys.readouterr().out
    assert tight["summary"]["pck_threshold_mm"] == 1.0
    assert default["summary"]["pck_threshold_mm"] == cfg.eval.pck_threshold_mm == 150.0
    # The threshold changes PCK only; PCK never falls as the threshold grows.
    assert tight["protocols"] == {p: {**v, "pck": tight["protocols"][p]["pck"]}
                                  for p, v in default["protocols"].items()}
    assert tight["summary"]["pck"] <= default["summary"]["pck"]
    assert set(default["body_parts"]) == {"lower", "upper"}
    assert default["visibility"]["note"] == "visibility not recorded by this dataset"
    assert default["uncertainty"]["num_samples"] == 3
    assert "3DPCK@150 mm (%)" in out and "## Lower and upper body" in out
