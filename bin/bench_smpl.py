#!/usr/bin/env python
"""Benchmark the SMPL kernel against smplx (PyTorch) on the same random SMPL-shaped model.

Measures bodies/s of ``smpl.forward`` (vertices + joints) and ``smpl.forward_joints`` at
batch 1, 64 and 1024 on CPU in float32, and smplx's SMPL forward in the same run, timed
interleaved (ours, theirs, ours, ...) so that load from other processes hits both alike.
Prints a table and replaces the "## SMPL" section of docs/benchmarks.md.

    python bin/bench_smpl.py                 # ~2-3 minutes on 2 cores
    python bin/bench_smpl.py --no-write      # print only
"""

from __future__ import annotations

import argparse
import os
import pickle
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from egohmr_jax import smpl  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _benchlib import cpu_name  # noqa: E402

FLOP_PER_BODY = 15.5e6  # dense LBS: pose blend + skinning (FACTS.md)
BATCHES = (1, 64, 1024)
REPEATS = {1: 60, 64: 15, 1024: 4}


def _time_once(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def _interleaved(fns: dict, repeats: int) -> dict:
    for fn in fns.values():
        fn()  # compile / warm up
    times = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            times[name].append(_time_once(fn))
    return {name: float(np.median(t)) for name, t in times.items()}


def _matmul_peak() -> float:
    """float32 GFLOP/s of a large jitted matmul: the practical FLOP ceiling."""
    a = jnp.ones((1024, 1024), jnp.float32)
    f = jax.jit(lambda x: x @ x)
    jax.block_until_ready(f(a))
    t = min(_time_once(lambda: jax.block_until_ready(f(a))) for _ in range(10))
    return 2 * 1024**3 / t / 1e9


def run(repeat_scale: float = 1.0) -> tuple[str, dict]:
    import torch
    import smplx

    torch.set_num_threads(os.cpu_count() or 1)
    tmp = Path(tempfile.mkdtemp(prefix="bench_smpl_"))
    arrays = smpl.random_model_arrays(num_vertices=6890, num_betas=10, max_influences=4, seed=0)
    path = tmp / "SMPL_NEUTRAL.pkl"
    with open(path, "wb") as fh:
        pickle.dump(arrays, fh, protocol=2)
    model = smpl.load(path)
    reference = smplx.SMPL(model_path=str(path), num_betas=10)

    full = jax.jit(lambda m, b, p, g: smpl.forward(m, b, p, g))
    joints_only = jax.jit(lambda m, b, p, g: smpl.forward_joints(m, b, p, g))
    results = {}
    for batch in BATCHES:
        rng = np.random.default_rng(batch)
        mats = np.asarray(jax.jit(smpl.rotations.axis_angle_to_matrix)(rng.normal(0, 0.5, (batch, 24, 3)).astype(np.float32)))
        betas = rng.normal(0, 1, (batch, 10)).astype(np.float32)
        args = (jnp.asarray(betas), jnp.asarray(mats[:, 1:]), jnp.asarray(mats[:, 0]))
        t_betas, t_mats = torch.from_numpy(betas.copy()), torch.from_numpy(mats.copy())

        def theirs():
            with torch.no_grad():
                reference(betas=t_betas, body_pose=t_mats[:, 1:], global_orient=t_mats[:, :1], pose2rot=False)

        fns = {
            "full": lambda: jax.block_until_ready(full(model, *args)),
            "joints": lambda: jax.block_until_ready(joints_only(model, *args)),
            "smplx": theirs,
        }
        repeats = max(3, int(REPEATS[batch] * repeat_scale))
        results[batch] = _interleaved(fns, repeats)
        print(f"batch {batch}: " + ", ".join(f"{k} {batch / v:,.0f}/s" for k, v in results[batch].items()), flush=True)
    peak = _matmul_peak()
    return _table(results, peak), results


def _table(results: dict, peak: float) -> str:
    import torch

    from importlib.metadata import version

    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    lines = [
        "## SMPL",
        "",
        "`bin/bench_smpl.py`: bodies/s (median of interleaved runs: ours, smplx, ours, ...),",
        "float32, CPU, one random SMPL-shaped model (6890 vertices, 10 betas, 207 pose blends,",
        "24 joints) loaded by both. smplx runs with `pose2rot=False` (rotation matrices in, as ours).",
        "",
        f"Machine: {cpu_name()}, {os.cpu_count()} cores, load average {load[0]:.1f} at the end."
        f" jax {jax.__version__}, torch {torch.__version__}, smplx {version('smplx')},"
        f" numpy {np.__version__}. Measured jitted float32 matmul peak: {peak:.0f} GFLOP/s.",
        "",
        "| batch | ours full | ours joints-only | smplx full | ours full / smplx | joints-only / full | full: % of FLOP bound |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for batch, r in results.items():
        rate = {k: batch / v for k, v in r.items()}
        flop_bound = peak * 1e9 / FLOP_PER_BODY
        lines.append(
            f"| {batch} | {rate['full']:,.0f} | {rate['joints']:,.0f} | {rate['smplx']:,.0f} |"
            f" {r['smplx'] / r['full']:.1f}x | {r['full'] / r['joints']:.0f}x | {100 * rate['full'] / flop_bound:.0f}% |"
        )
    lines += [
        "",
        f"Latency at batch 1: ours {1e3 * results[1]['full']:.2f} ms, joints-only {1e3 * results[1]['joints']:.3f} ms,"
        f" smplx {1e3 * results[1]['smplx']:.2f} ms.",
        f"FLOP bound: {FLOP_PER_BODY / 1e6:.1f} MFLOP per body at the measured matmul peak ="
        f" {peak * 1e9 / FLOP_PER_BODY:,.0f} bodies/s. At batch 1 the pose blend is a matrix-vector"
        " product that reads all of posedirs (17 MB): memory-bound, not FLOP-bound.",
        "The machine is shared: absolute numbers move with its load; the ratios, timed interleaved, are steadier.",
        "",
    ]
    return "\n".join(lines)


def write_section(section: str, path: Path = ROOT / "docs" / "benchmarks.md") -> None:
    """Replace the '## SMPL' section of ``path`` (up to the next '## ' heading), keep the rest."""
    text = path.read_text() if path.exists() else "# Benchmarks\n\n"
    lines = text.splitlines()
    start = next((i for i, line in enumerate(lines) if line.strip() == "## SMPL"), None)
    if start is None:
        new = text.rstrip("\n") + "\n\n" + section
    else:
        end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("## ")), len(lines))
        new = "\n".join(lines[:start] + section.rstrip("\n").splitlines() + [""] + lines[end:])
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(new.rstrip("\n") + "\n")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-write", action="store_true", help="print the table only")
    parser.add_argument("--repeat-scale", type=float, default=1.0, help="scale the number of timed repeats")
    args = parser.parse_args(argv)
    table, _ = run(args.repeat_scale)
    print()
    print(table)
    if not args.no_write:
        write_section(table)
        print(f"wrote the SMPL section of {ROOT / 'docs' / 'benchmarks.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
