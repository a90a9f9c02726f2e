"""bin/device_check.sh and bin/device_report.py on this CPU machine: the script refuses to run
without an accelerator, its orchestration skips what does not fit its budget, and the report is
assembled from fixture part outputs."""

import importlib.util
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "bin" / "device_check.sh"


def _report_module():
    spec = importlib.util.spec_from_file_location("device_report", ROOT / "bin" / "device_report.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


report = _report_module()


def _env(**extra):
    env = {k: v for k, v in os.environ.items() if not k.startswith("DEVICE_CHECK_")}
    env.pop("JAX_PLATFORMS", None)
    env["PYTHON"] = sys.executable
    env.update(extra)
    return env


def test_script_parses():
    subprocess.run(["bash", "-n", str(SCRIPT)], check=True)


def test_without_an_accelerator_it_fails_loudly_within_seconds(tmp_path):
    out = tmp_path / "gpu.md"
    t0 = time.perf_counter()
    proc = subprocess.run(["bash", str(SCRIPT)], env=_env(DEVICE_CHECK_OUT=str(out)), capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 3, proc.stderr
    assert "no accelerator" in proc.stderr
    assert time.perf_counter() - t0 < 60
    assert not out.exists()  # nothing measured, nothing written


def test_a_bad_install_mode_is_refused(tmp_path):
    proc = subprocess.run(["bash", str(SCRIPT)], env=_env(DEVICE_CHECK_INSTALL="offline"), capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2 and "DEVICE_CHECK_INSTALL" in proc.stderr


def test_parts_that_do_not_fit_the_budget_are_skipped_and_reported(tmp_path):
    out, work = tmp_path / "gpu.md", tmp_path / "work"
    proc = subprocess.run(["bash", str(SCRIPT)], capture_output=True, text=True, timeout=120,
                          env=_env(DEVICE_CHECK_ALLOW_CPU="1", DEVICE_CHECK_BUDGET_S="20",
                                   DEVICE_CHECK_OUT=str(out), DEVICE_CHECK_WORK=str(work)))
    assert proc.returncode == 0, proc.stderr
    text = out.read_text()
    for part in ("pytest_smpl", "pytest_train", "smpl", "train_float32", "train_bf16", "eval", "synth"):
        assert f"| {part} | skipped | not started" in text, part
        assert json.loads((work / "parts" / f"{part}.json").read_text())["status"] == "skipped"
    assert "SKIP train_float32" in proc.stderr


FAKE_BENCH = '''
import sys
def main(argv):
    print("progress line")
    print("RESULT " + '{"median": 0.5, "first": 2.5, "compile_s": 1.25, "flops": 2e12, "argv": %s}' % len(argv))
    return 0
'''


def test_bench_runs_a_worker_in_process_and_keeps_its_result(tmp_path):
    script = tmp_path / "bench_fake.py"
    script.write_text(FAKE_BENCH)
    out = tmp_path / "parts" / "train_float32.json"
    assert report.main(["bench", "--part", "train_float32", "--out", str(out), str(script), "--",
                        "--worker", "jax", "--batch", "64"]) == 0
    part = json.loads(out.read_text())
    assert part["status"] == "ok" and part["argv"] == ["--worker", "jax", "--batch", "64"]
    assert part["result"] == {"median": 0.5, "first": 2.5, "compile_s": 1.25, "flops": 2e12, "argv": 4}
    assert part["wall_s"] >= 0 and "peak_device_gib" in part


def test_result_line_is_required():
    with pytest.raises(RuntimeError, match="RESULT"):
        report.result_line("no result here\n")
    assert report.result_line("RESULT {\"a\": 1}\nRESULT {\"a\": 2}\n") == {"a": 2}


def test_train_run_reads_the_last_logged_throughput(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    rows = [{"step": 50, "steps_per_sec": 0.5}, {"step": 100, "loss": 1.0}, {"step": 300, "steps_per_sec": 4.0}]
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (run / "config.yaml").write_text("train:\n  batch_size: 64\n")
    got = report.read_train_run(run)
    assert got == {"steps": 300, "steps_per_sec": 4.0, "batch": 64, "first_interval_steps_per_sec": 0.5,
                   "images_per_sec": 256.0}
    with pytest.raises(FileNotFoundError, match="metrics.jsonl"):
        report.read_train_run(tmp_path / "missing")


def test_pytest_summary_line():
    log = "....\n=== 12 passed, 1 skipped in 30.1s ===\n"
    assert report.pytest_summary(log) == "12 passed, 1 skipped in 30.1s"
    assert "no pytest summary" in report.pytest_summary("Traceback\n")


def _write(folder, name, data):
    path = folder / f"{name}.json"
    path.write_text(json.dumps(data))
    time.sleep(0.01)  # parts are listed in the order they were written
    return path


def test_assemble_writes_every_part_from_fixture_outputs(tmp_path):
    parts = tmp_path / "parts"
    parts.mkdir()
    _write(parts, "device", {"part": "device", "status": "ok", "backend": "gpu", "device_count": 1,
                             "device_kind": "NVIDIA H100 80GB HBM3", "memory_limit_gib": 79.1, "jax": "0.10.2",
                             "jaxlib": "0.10.2", "python": "3.11.7", "date": "2026-12-16 12:00 UTC"})
    _write(parts, "pytest_smpl", {"part": "pytest_smpl", "status": "ok", "summary": "40 passed in 20.0s",
                                  "command": "pytest tests/smpl", "wall_s": 21})
    _write(parts, "smpl", {"part": "smpl", "status": "ok", "wall_s": 30, "peak_device_gib": 0.5,
                           "result": {"full": {"1": [2e-4, 1e-4, 3e-4], "64": [1e-3]}, "joints": {"1": [5e-5]}}})
    _write(parts, "train_float32", {"part": "train_float32", "status": "ok", "wall_s": 60,
                                    "argv": ["--worker", "jax", "--size", "paper", "--batch", "64"],
                                    "peak_device_gib": 31.25,
                                    "result": {"median": 0.25, "first": 40.0, "compile_s": 35.5, "flops": 5e12}})
    _write(parts, "train_bf16", {"part": "train_bf16", "status": "skipped", "reason": "stopped after its 75 s budget"})
    _write(parts, "eval", {"part": "eval", "status": "ok", "peak_device_gib": 4.0, "argv": ["--batch", "8"],
                           "result": {"eval_k1": {"median": 0.04, "first": 20.04}, "predict": {"median": 0.1, "first": 0.2}}})
    _write(parts, "synthetic_paper", {"part": "synthetic_paper", "status": "ok", "steps": 300, "batch": 64,
                                      "steps_per_sec": 4.0, "images_per_sec": 256.0,
                                      "first_interval_steps_per_sec": 0.5, "wall_s": 90, "peak_device_gib": 30.0})
    out = tmp_path / "benchmarks_gpu.md"
    assert report.main(["assemble", str(parts), "--out", str(out)]) == 0
    text = out.read_text()
    assert "1 x NVIDIA H100 80GB HBM3 (backend gpu, 79.1 GiB usable)" in text
    names = [line.split("|")[1].strip() for line in text.split("## Parts")[1].split("\n\n")[1].splitlines()[2:]]
    assert names == ["device", "pytest_smpl", "smpl", "train_float32", "train_bf16", "eval", "synthetic_paper"]
    assert "| train_bf16 | skipped | stopped after its 75 s budget |" in text
    # batch 64 / 0.25 s = 256 img/s, 250 ms, 5e12 / 0.25 = 20 TFLOP/s, compile 35.5 s, 31.25 GiB
    assert "| train_float32 | 64 | 256.0 | 250.0 | 20.00 | 35.5 | 31.25 |" in text
    assert "| full | 1 | 200.0 | 5000 |" in text  # median of the blocks
    assert "| eval_k1 | 8 | 40.0 | 200.0 | 20.0 |" in text
    assert "4.00 steps/s (256.0 img/s)" in text and "peak device memory 30.00 GiB" in text
    assert "`pytest tests/smpl`: 40 passed in 20.0s" in text


def test_assemble_fails_when_a_part_failed(tmp_path):
    parts = tmp_path / "parts"
    parts.mkdir()
    _write(parts, "eval", {"part": "eval", "status": "failed", "reason": "exit status 1"})
    (parts / "broken.json").write_text("{not json")
    out = tmp_path / "gpu.md"
    assert report.main(["assemble", str(parts), "--out", str(out)]) == 1
    text = out.read_text()
    assert "| eval | failed | exit status 1 |" in text and "broken.json is not JSON" in text
