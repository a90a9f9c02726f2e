"""bin/ablations.py: which runs it still starts, and the table it makes from their reports."""

import importlib.util
import json
import os
import sys
from pathlib import Path

import pytest

_SCRIPT = Path(__file__).resolve().parents[1] / "bin" / "ablations.py"
_spec = importlib.util.spec_from_file_location("ablations", _SCRIPT)
ablations = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ablations)


def _report(workdir: Path, a: float, b: float = 1.0, c: float = 0.5, lower: float | None = None):
    workdir.mkdir(parents=True, exist_ok=True)
    report = {
        "name": workdir.name, "split": "test", "step": 800, "seed": 0, "num_frames": 300,
        "num_samples": 10,
        "protocols": {"mean_of_samples": {"pa_mpjpe_mm": a}, "sample_mean": {"pa_mpjpe_mm": b},
                      "best_of_k": {"pa_mpjpe_mm": c}},
        "summary": {"pa_mpjpe_mm": a, "mpjpe_mm": 2 * a, "spread_mm": 3.0},
    }
    if lower is not None:
        report["body_parts"] = {"lower": {"pa_mpjpe_mm": lower}, "upper": {"pa_mpjpe_mm": 2 * a - lower}}
    (workdir / "eval_test.json").write_text(json.dumps(report))


def test_plan_renders_the_data_once_and_skips_finished_runs(tmp_path):
    runs, data = tmp_path / "runs", tmp_path / "data"
    configs = ["synthetic_tiny", "ablation_no_local"]
    fresh = ablations.plan(runs, data, configs, [0, 1], ["train.num_steps=5"], egohmr=("egohmr",))
    assert fresh[0] == ["egohmr", "synth", "--config", "synthetic_tiny", "--out", str(data)]
    trains = [c for c in fresh if c[1] == "train"]
    assert len(trains) == 4 and sum(c[1] == "evaluate" for c in fresh) == 4
    assert "train.seed=1" in trains[2] and f"data.root={data}" in trains[2]
    assert trains[2][-2:] == ["--set", "train.num_steps=5"]

    (data / "train").mkdir(parents=True)
    _report(ablations.run_dir(runs, 0, "synthetic_tiny"), 80.0)
    started = ablations.run_dir(runs, 1, "ablation_no_local")
    started.mkdir(parents=True)
    (started / "config.yaml").write_text("{}")
    later = ablations.plan(runs, data, configs, [0, 1], egohmr=("egohmr",))
    assert all(c[1] != "synth" for c in later)
    assert len([c for c in later if c[1] == "train"]) == 3
    assert ["egohmr", "train", "--workdir", str(started), "--resume"] in later


def test_table_gives_mean_sd_and_paired_differences(tmp_path):
    runs = tmp_path / "runs"
    for seed, (full, ablated) in enumerate([(80.0, 84.0), (82.0, 83.0)]):
        _report(ablations.run_dir(runs, seed, "synthetic_tiny"), full, lower=full - 10)
        _report(ablations.run_dir(runs, seed, "ablation_no_local"), ablated, lower=ablated - 10 + 3 * seed)
        _report(ablations.run_dir(runs, seed, "baseline_regression"), ablated)  # an older report
    configs = ["synthetic_tiny", "ablation_no_local", "baseline_regression"]
    summary = ablations.summarize(runs, configs, [0, 1])
    assert summary["ablation_no_local"]["a"] == [84.0, 83.0]
    assert summary["ablation_no_local"]["lower"] == [74.0, 76.0]
    text = ablations.table(summary)
    full_row, ablated_row, older_row = text.splitlines()[2:5]
    assert "| 81.0 ± 1.4 |" in full_row and "| 162.0 ± 2.8 |" in full_row and "| 71.0 ± 1.4 |" in full_row
    assert full_row.endswith("|  |  |")
    assert "| +2.5 (+4.0, +1.0) | +4.0 (+4.0, +4.0) |" in ablated_row
    # No lower-body figure in the report: a dash, not a made-up number.
    assert older_row.endswith("| +2.5 (+4.0, +1.0) | - |") and "| - |" in older_row


def test_missing_report_is_named(tmp_path, capsys):
    runs = tmp_path / "runs"
    _report(ablations.run_dir(runs, 0, "synthetic_tiny"), 80.0)
    with pytest.raises(FileNotFoundError, match="seed0/ablation_no_local not found"):
        ablations.summarize(runs, ["synthetic_tiny", "ablation_no_local"], [0])
    code = ablations.main(["--runs", str(runs), "--seeds", "0", "--table-only", "--no-write",
                           "--configs", "synthetic_tiny", "ablation_no_local"])
    assert code == 2 and "ablation_no_local" in capsys.readouterr().err


def test_table_only_writes_the_document(tmp_path):
    runs, out = tmp_path / "runs", tmp_path / "ablations.md"
    for seed, (full, ablated) in enumerate([(80.0, 250.0), (81.0, 260.0)]):
        _report(ablations.run_dir(runs, seed, "synthetic_tiny"), full)
        _report(ablations.run_dir(runs, seed, "ablation_no_param_loss"), ablated)
    code = ablations.main(["--runs", str(runs), "--seeds", "0", "1", "--table-only", "--out", str(out),
                           "--configs", "synthetic_tiny", "ablation_no_param_loss"])
    assert code == 0
    text = out.read_text()
    assert text.startswith("# Ablations") and "| EgoHMR (full) | `synthetic_tiny` | 80.5 ± 0.7 |" in text
    assert "](images/ablations.png)" in text
    assert (tmp_path / "images" / "ablations.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _curve_report(workdir: Path, step: int, a: float, lower: float):
    workdir.mkdir(parents=True, exist_ok=True)
    report = {"name": workdir.name, "split": "test", "step": step, "num_frames": 300, "num_samples": 10,
              "protocols": {"mean_of_samples": {"pa_mpjpe_mm": a}},
              "body_parts": {"lower": {"pa_mpjpe_mm": lower}}}
    (workdir / f"eval_test_step{step}.json").write_text(json.dumps(report))


def test_curve_plan_keeps_every_steps_checkpoint_and_evaluates_only_the_missing_ones(tmp_path):
    runs, data = tmp_path / "runs", tmp_path / "data"
    (data / "train").mkdir(parents=True)
    configs = ["synthetic_tiny", "paper_diffusion_tiny"]
    setup, chains = ablations.plan_runs(runs, data, configs, [0], ["train.lr=1"], egohmr=("egohmr",),
                                        curve=[1000, 500, 2000])
    assert setup == [] and [w for w, _ in chains] == [ablations.run_dir(runs, 0, c) for c in configs]
    train, evaluate = chains[1][1]
    assert train[:4] == ["egohmr", "train", "--config", "paper_diffusion_tiny"]
    for kv in ("train.num_steps=2000", "train.checkpoint_every=500", "train.keep_checkpoints=4", "train.lr=1"):
        assert kv in train
    assert evaluate == ["egohmr", "evaluate", str(chains[1][0]), "--split", "test", "--step", "500", "1000", "2000"]

    # One run evaluated at every step, the other started and evaluated at 500 only.
    for step in (500, 1000, 2000):
        _curve_report(ablations.run_dir(runs, 0, "synthetic_tiny"), step, 90.0, 70.0)
    started = ablations.run_dir(runs, 0, "paper_diffusion_tiny")
    _curve_report(started, 500, 99.0, 80.0)
    (started / "config.yaml").write_text("{}")
    _, chains = ablations.plan_runs(runs, data, configs, [0], egohmr=("egohmr",), curve=[500, 1000, 2000])
    assert chains == [(started, [["egohmr", "train", "--workdir", str(started), "--resume"],
                                 ["egohmr", "evaluate", str(started), "--split", "test", "--step", "1000", "2000"]])]


def test_curve_table_and_document_from_the_reports(tmp_path):
    runs, out = tmp_path / "runs", tmp_path / "learning_curves.md"
    for seed in (0, 1):
        for step, demo, paper in ((500, 100.0, 130.0), (1000, 95.0, 110.0 + seed)):
            _curve_report(ablations.run_dir(runs, seed, "synthetic_tiny"), step, demo + seed, demo - 20)
            _curve_report(ablations.run_dir(runs, seed, "paper_diffusion_tiny"), step, paper, paper - 30 - seed)
    code = ablations.main(["--runs", str(runs), "--seeds", "0", "1", "--curve", "500", "1000", "--table-only",
                           "--out", str(out)])
    assert code == 0
    text = out.read_text()
    assert text.startswith("# Learning curves")
    rows = [line for line in text.splitlines() if line.startswith("| 500 |") or line.startswith("| 1000 |")]
    assert rows[0] == "| 500 | 100.5 ± 0.7 | 80.0 ± 0.0 | 130.0 ± 0.0 | 99.5 ± 0.7 | +29.5 (+30.0, +29.0) | +19.5 (+20.0, +19.0) |"
    assert rows[1].startswith("| 1000 | 95.5 ± 0.7 | 75.0 ± 0.0 | 110.5 ± 0.7 |")
    assert "](images/learning_curves.png)" in text
    assert (tmp_path / "images" / "learning_curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # A curve step with no report is named.
    assert ablations.main(["--runs", str(runs), "--seeds", "0", "--curve", "500", "2000", "--table-only",
                           "--no-write"]) == 2


def test_parallel_chains_each_run_pinned_to_one_core(tmp_path, capsys):
    allowed = os.sched_getaffinity(0)
    write = "import os, sys; open(sys.argv[1], 'w').write(repr(sorted(os.sched_getaffinity(0))))"
    chains = [(tmp_path / f"run{i}", [[sys.executable, "-c", write, str(tmp_path / f"cpus{i}.txt")]]) for i in range(3)]
    assert ablations.run_chains(chains, jobs=2) == 0
    for i in range(3):
        cpus = eval((tmp_path / f"cpus{i}.txt").read_text())
        assert len(cpus) == 1 and set(cpus) <= allowed
        assert (tmp_path / f"run{i}" / "ablations.log").is_file()
    failing = [(tmp_path / "bad", [[sys.executable, "-c", "import sys; print('boom'); sys.exit(3)"]])]
    assert ablations.run_chains(failing, jobs=2) == 3
    assert "bad/ablations.log" in capsys.readouterr().err
    assert "boom" in (tmp_path / "bad" / "ablations.log").read_text()
