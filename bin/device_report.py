#!/usr/bin/env python
"""The python parts of bin/device_check.sh: device preflight, bench workers run in-process
with the device's peak memory, the training run's throughput, and docs/benchmarks_gpu.md.

    python bin/device_report.py preflight --out parts/device.json     # exit 3 without an accelerator
    python bin/device_report.py bench --out parts/train_f32.json bin/bench_train.py -- \\
        --worker jax --size paper --batch 64 --steps 5
    python bin/device_report.py train-run runs/probe --out parts/synthetic_paper.json
    python bin/device_report.py assemble parts --out docs/benchmarks_gpu.md

`bench` runs a bench script's own worker (``SCRIPT --worker NAME ...``, the code that measures
the JAX side of bin/bench_*.py) inside this process, so that after it returns
``jax.devices()[0].memory_stats()["peak_bytes_in_use"]`` is that worker's peak device memory;
its ``RESULT {json}`` line and the peak go into the part's JSON. Every part writes one JSON
file; device_check.sh writes ``{"part": ..., "status": "skipped" | "failed", "reason": ...}``
for the parts it could not run, and `assemble` turns the folder into the markdown report.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import io
import json
import os
import platform
import runpy
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GIB = float(1 << 30)
NO_ACCELERATOR = "no accelerator"


# ----------------------------------------------------------------------------- device


def device_info() -> dict:
    """Backend, devices and versions of this process's JAX (initialises the backend)."""
    import jax

    devices = jax.devices()
    backend = jax.default_backend()
    version = str(getattr(devices[0].client, "platform_version", "")).lower()
    # JAX_PLATFORMS names the plugin ("cuda" / "rocm"), jax.default_backend() says "gpu".
    platform_name = next((name for name in ("cuda", "rocm") if name in version), backend) if backend == "gpu" else backend
    info = {
        "backend": backend,
        "jax_platforms": platform_name,
        "platform_version": version,
        "devices": [str(d) for d in devices],
        "device_kind": getattr(devices[0], "device_kind", "unknown"),
        "device_count": len(devices),
        "jax": jax.__version__,
        "python": platform.python_version(),
        "date": dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
    }
    try:
        import jaxlib

        info["jaxlib"] = jaxlib.__version__
    except ImportError:
        pass
    stats = _memory_stats()
    if stats and "bytes_limit" in stats:
        info["memory_limit_gib"] = stats["bytes_limit"] / GIB
    return info


def _memory_stats() -> dict | None:
    import jax

    try:
        return jax.devices()[0].memory_stats()
    except Exception:  # CPU devices and some plugins have none
        return None


def peak_device_gib() -> float | None:
    """peak_bytes_in_use of device 0 so far in this process, GiB (None where not reported)."""
    stats = _memory_stats()
    if not stats or "peak_bytes_in_use" not in stats:
        return None
    return stats["peak_bytes_in_use"] / GIB


def cmd_preflight(args) -> int:
    info = device_info()
    if info["backend"] == "cpu" and not args.allow_cpu:
        print(f"device_check: {NO_ACCELERATOR}: jax.default_backend() is 'cpu' (devices: "
              f"{', '.join(info['devices'])}). Install a CUDA build of jax (see the header of "
              "bin/device_check.sh) on a machine with a GPU.", file=sys.stderr)
        return 3
    print(f"device_check: backend {info['backend']}, {info['device_count']} x {info['device_kind']} "
          f"({', '.join(info['devices'])}); jax {info['jax']}", flush=True)
    _write(args.out, {"part": "device", "status": "ok", **info})
    return 0


# ----------------------------------------------------------------------------- parts


class _Tee(io.TextIOBase):
    """Copies writes to the real stream and keeps them (the worker's RESULT line)."""

    def __init__(self, stream):
        self.stream, self.parts = stream, []

    def write(self, text):
        self.parts.append(text)
        return self.stream.write(text)

    def flush(self):
        self.stream.flush()


def result_line(text: str) -> dict:
    """The JSON of the last 'RESULT {json}' line of a bench worker's stdout."""
    lines = [line for line in text.splitlines() if line.startswith("RESULT ")]
    if not lines:
        raise RuntimeError("the bench worker printed no 'RESULT {json}' line")
    return json.loads(lines[-1][len("RESULT "):])


def cmd_bench(args) -> int:
    script = Path(args.script).resolve()
    if not script.is_file():
        raise SystemExit(f"device_report bench: no script {args.script!r}")
    argv = args.argv[1:] if args.argv[:1] == ["--"] else list(args.argv)
    sys.path.insert(0, str(script.parent))
    t0 = time.perf_counter()
    namespace = runpy.run_path(str(script), run_name=f"device_check_{script.stem}")
    tee = _Tee(sys.stdout)
    with contextlib.redirect_stdout(tee):
        code = namespace["main"](argv)
    wall = time.perf_counter() - t0
    if code not in (0, None):
        raise SystemExit(f"device_report bench: {script.name} {' '.join(argv)} exited with {code}")
    result = result_line("".join(tee.parts))
    _write(args.out, {"part": args.part or script.stem, "status": "ok", "script": script.name, "argv": argv,
                      "wall_s": wall, "peak_device_gib": peak_device_gib(), "result": result})
    return 0


def read_train_run(workdir: str | Path) -> dict:
    """Throughput of a finished `egohmr train` run from its metrics.jsonl: the last logged
    steps_per_sec (the first interval includes compilation), the step count and the batch."""
    workdir = Path(workdir)
    path = workdir / "metrics.jsonl"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no metrics.jsonl (did `egohmr train` run?)")
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    rates = [r for r in rows if "steps_per_sec" in r]
    if not rates:
        raise ValueError(f"{path}: no row with steps_per_sec")
    batch = None
    cfg_path = workdir / "config.yaml"
    if cfg_path.is_file():
        import yaml

        batch = ((yaml.safe_load(cfg_path.read_text()) or {}).get("train") or {}).get("batch_size")
    last = rates[-1]
    out = {"steps": last.get("step"), "steps_per_sec": last["steps_per_sec"], "batch": batch,
           "first_interval_steps_per_sec": rates[0]["steps_per_sec"]}
    if batch:
        out["images_per_sec"] = batch * last["steps_per_sec"]
    return out


def cmd_train_run(args) -> int:
    data = {"part": args.part, "status": "ok", **read_train_run(args.workdir)}
    if args.cli_json:
        cli_part = json.loads(Path(args.cli_json).read_text())
        data.update({k: cli_part[k] for k in ("wall_s", "peak_device_gib") if k in cli_part})
    _write(args.out, data)
    return 0


def cmd_record(args) -> int:
    """A part's JSON written by the shell script: skipped / failed parts and the pytest runs."""
    data = {"part": args.part, "status": args.status}
    if args.reason:
        data["reason"] = args.reason
    if args.wall_s is not None:
        data["wall_s"] = args.wall_s
    if args.command_line:
        data["command"] = args.command_line
    if args.summary_from:
        data["summary"] = pytest_summary(Path(args.summary_from).read_text(errors="replace"))
    _write(args.out, data)
    return 0


def pytest_summary(log: str) -> str:
    """The last summary line of a pytest log ("12 passed, 1 skipped in 30.1s"), or a note."""
    for line in reversed(log.splitlines()):
        text = line.strip().strip("=").strip()
        if any(word in text for word in (" passed", " failed", " error", " skipped", "no tests ran")):
            return text
    return "no pytest summary line in the log"


def cmd_cli(args) -> int:
    """`egohmr ARGS` in this process, then its peak device memory (for the training run)."""
    from egohmr_jax import cli

    argv = args.argv[1:] if args.argv[:1] == ["--"] else list(args.argv)
    t0 = time.perf_counter()
    code = cli.main(argv)
    _write(args.out, {"part": args.part, "status": "ok" if code in (0, None) else "failed", "argv": argv,
                      "wall_s": time.perf_counter() - t0, "peak_device_gib": peak_device_gib()})
    return 0 if code in (0, None) else int(code)


# ----------------------------------------------------------------------------- report


def _write(path, data: dict) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=1, default=str) + "\n")


def load_parts(folder: str | Path) -> dict[str, dict]:
    """{part name: its JSON} of every *.json in `folder`, in the order they were written; a
    file that is not JSON is reported as a failed part naming the file."""
    parts = {}
    for path in sorted(Path(folder).glob("*.json"), key=lambda p: (p.stat().st_mtime_ns, p.name)):
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as err:
            data = {"part": path.stem, "status": "failed", "reason": f"{path.name} is not JSON: {err}"}
        parts[data.get("part", path.stem)] = data
    return parts


def _fmt(x, digits: int = 2) -> str:
    if x is None or (isinstance(x, float) and x != x):
        return "n/a"
    return f"{x:.{digits}f}"


def _compile_s(timing: dict) -> float | None:
    """First call minus the median: the compile time of a bench_lib.time_calls timing."""
    if not isinstance(timing, dict) or "first" not in timing or "median" not in timing:
        return None
    return max(timing["first"] - timing["median"], 0.0)


def _train_row(name: str, part: dict) -> list[str]:
    r = part.get("result", {})
    batch = _arg(part.get("argv", []), "--batch")
    median = r.get("median")
    ips = batch / median if (batch and median) else None
    flops = r.get("flops")
    tflops = flops / median / 1e12 if (flops and median) else None
    return [name, str(batch or "n/a"), _fmt(ips, 1), _fmt(median * 1e3 if median else None, 1),
            _fmt(tflops, 2), _fmt(r.get("compile_s"), 1), _fmt(part.get("peak_device_gib"), 2)]


def _arg(argv: list, flag: str):
    if flag in argv and argv.index(flag) + 1 < len(argv):
        value = argv[argv.index(flag) + 1]
        return int(value) if value.isdigit() else value
    return None


def _smpl_rows(part: dict) -> list[list[str]]:
    rows = []
    for fn, per_batch in sorted(part.get("result", {}).items()):
        if not isinstance(per_batch, dict):
            continue
        for batch, blocks in sorted(per_batch.items(), key=lambda kv: int(kv[0])):
            seconds = sorted(blocks)[len(blocks) // 2] if isinstance(blocks, list) and blocks else blocks
            if not isinstance(seconds, (int, float)) or seconds <= 0:
                continue
            rows.append([fn, str(batch), _fmt(seconds * 1e6, 1), _fmt(int(batch) / seconds, 0)])
    return rows


def _eval_rows(part: dict) -> list[list[str]]:
    batch = _arg(part.get("argv", []), "--batch") or 8
    rows = []
    for name, timing in part.get("result", {}).items():
        if not isinstance(timing, dict) or "median" not in timing:
            continue
        per = batch if name.startswith(("encode", "eval_")) else 1
        rows.append([name, str(per), _fmt(timing["median"] * 1e3, 1), _fmt(per / timing["median"], 1),
                     _fmt(_compile_s(timing), 1)])
    return rows


def _table(header: list[str], rows: list[list[str]], text_columns: int = 1) -> list[str]:
    """A markdown table: the first `text_columns` left-aligned, the others right-aligned."""
    align = "|" + "---|" * text_columns + "---:|" * (len(header) - text_columns)
    return (["| " + " | ".join(header) + " |", align]
            + ["| " + " | ".join(row) + " |" for row in rows])


def render_report(parts: dict[str, dict], command: str = "bash bin/device_check.sh") -> str:
    """docs/benchmarks_gpu.md from the parts' JSON (see the module docstring)."""
    device = parts.get("device", {})
    lines = ["# Benchmarks on an accelerator", "",
             f"Written by `{command}` (bin/device_report.py assembles it from each part's JSON); "
             "rerun it to re-measure.", ""]
    if device.get("status") == "ok":
        lines += [f"Device: {device.get('device_count')} x {device.get('device_kind')} "
                  f"(backend {device.get('backend')}, {_fmt(device.get('memory_limit_gib'), 1)} GiB usable); "
                  f"jax {device.get('jax')}, jaxlib {device.get('jaxlib', 'n/a')}, python {device.get('python')}; "
                  f"{device.get('date')}.", ""]
    lines += ["## Parts", ""]
    rows = []
    for name, part in parts.items():
        status = part.get("status", "unknown")
        note = part.get("reason") or part.get("summary") or ""
        rows.append([name, status, str(note).replace("|", "/"), _fmt(part.get("wall_s"), 0)])
    lines += _table(["part", "status", "note", "wall s"], rows, text_columns=3) + [""]

    train = [(n, p) for n, p in parts.items() if n.startswith("train_") and p.get("status") == "ok"]
    if train:
        lines += ["## Train step (bin/bench_train.py's JAX worker)", "",
                  *_table(["run", "batch", "img/s", "ms/step", "TFLOP/s (XLA count)", "compile s",
                           "peak device GiB"], [_train_row(n, p) for n, p in train]), "",
                  "TFLOP/s: XLA's cost analysis of the compiled step (a lax.scan body counted once) over "
                  "the median step time. Peak device GiB: `memory_stats()['peak_bytes_in_use']` of the worker "
                  "process (initialisation, compilation and the timed steps).", ""]
    smpl_part = parts.get("smpl")
    if smpl_part and smpl_part.get("status") == "ok":
        lines += ["## SMPL kernel (bin/bench_smpl.py's `ours` worker)", "",
                  *_table(["function", "batch", "us/call", "bodies/s"], _smpl_rows(smpl_part)), "",
                  f"Peak device memory {_fmt(smpl_part.get('peak_device_gib'))} GiB; the worker's wall time "
                  f"{_fmt(smpl_part.get('wall_s'), 0)} s includes every compile.", ""]
    eval_part = parts.get("eval")
    if eval_part and eval_part.get("status") == "ok":
        lines += ["## Evaluation (bin/bench_eval.py's JAX worker)", "",
                  *_table(["measure", "images per call", "ms/call", "img/s", "compile s (first - median)"],
                          _eval_rows(eval_part)), "",
                  f"Peak device memory {_fmt(eval_part.get('peak_device_gib'))} GiB.", ""]
    run = parts.get("synthetic_paper")
    if run and run.get("status") == "ok":
        lines += ["## Training run: synthetic_paper", "",
                  f"`egohmr synth` + `egohmr train --config synthetic_paper` for {run.get('steps')} steps at batch "
                  f"{run.get('batch')}: {_fmt(run.get('steps_per_sec'), 2)} steps/s "
                  f"({_fmt(run.get('images_per_sec'), 1)} img/s) in the last logged interval "
                  f"(the first, with compilation: {_fmt(run.get('first_interval_steps_per_sec'), 2)} steps/s); "
                  f"wall {_fmt(run.get('wall_s'), 0)} s; peak device memory {_fmt(run.get('peak_device_gib'))} GiB. "
                  "This includes the input pipeline (data.worker_count workers).", ""]
    tests = [(n, p) for n, p in parts.items() if n.startswith("pytest") and "summary" in p]
    if tests:
        lines += ["## Tests on the device", ""]
        lines += [f"- `{p.get('command', n)}`: {p['summary']}" for n, p in tests] + [""]
    return "\n".join(lines).rstrip() + "\n"


def cmd_assemble(args) -> int:
    parts = load_parts(args.parts)
    if not parts:
        raise SystemExit(f"device_report assemble: no part JSON in {args.parts!r}")
    Path(args.out).write_text(render_report(parts))
    print(f"wrote {args.out}")
    failed = [n for n, p in parts.items() if p.get("status") == "failed"]
    if failed:
        print(f"device_check: failed parts: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("preflight", help="print the device; exit 3 when JAX has only the CPU")
    p.add_argument("--out", required=True)
    p.add_argument("--allow-cpu", action="store_true", help="tests of device_check.sh only: accept the CPU")
    p = sub.add_parser("bench", help="run SCRIPT --worker ... in this process, record RESULT + peak memory "
                       "(options before SCRIPT; everything after it goes to the script)")
    p.add_argument("--out", required=True)
    p.add_argument("--part", default=None, help="part name (default: the script's stem)")
    p.add_argument("script")
    p.add_argument("argv", nargs=argparse.REMAINDER)
    p = sub.add_parser("cli", help="run `egohmr ARGS` in this process, record wall time + peak memory")
    p.add_argument("--out", required=True)
    p.add_argument("--part", required=True)
    p.add_argument("argv", nargs=argparse.REMAINDER)
    p = sub.add_parser("train-run", help="throughput of a finished `egohmr train` run")
    p.add_argument("workdir")
    p.add_argument("--out", required=True)
    p.add_argument("--part", default="synthetic_paper")
    p.add_argument("--cli-json", default=None, help="the `cli` part of the run: wall time and peak memory")
    p = sub.add_parser("record", help="write a part's JSON (skipped / failed parts, pytest runs)")
    p.add_argument("--out", required=True)
    p.add_argument("--part", required=True)
    p.add_argument("--status", choices=("ok", "failed", "skipped"), required=True)
    p.add_argument("--reason", default=None)
    p.add_argument("--wall-s", type=float, default=None)
    p.add_argument("--command-line", default=None, help="the command the part ran (shown in the report)")
    p.add_argument("--summary-from", default=None, help="a pytest log: its summary line")
    p = sub.add_parser("assemble", help="write the markdown report from a folder of part JSON files")
    p.add_argument("parts")
    p.add_argument("--out", default=str(ROOT / "docs" / "benchmarks_gpu.md"))
    args = parser.parse_args(argv)
    handlers = {"preflight": cmd_preflight, "bench": cmd_bench, "cli": cmd_cli, "train-run": cmd_train_run,
                "record": cmd_record, "assemble": cmd_assemble}
    return handlers[args.command](args)


if __name__ == "__main__":
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "1")
    raise SystemExit(main())
