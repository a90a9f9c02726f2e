#!/usr/bin/env python
"""Benchmark the training input pipeline: 1280 x 1024 JPEG -> 384 px image + 56 px zoom + colour
jitter, frames/s per worker process, and refresh the "## Input pipeline" section of docs/benchmarks.md.

    python bin/bench_input.py                 # 32 generated frames, 1 and 2 workers
    python bin/bench_input.py --write         # also rewrite the docs section

Each frame goes through exactly what the loader's map step runs for a real-data reader
(`images.read_image` as `FrameTableSource` calls it, then `records.record_to_example` with the
training augmentation of configs/egopw.yaml's data section), once with the full decode and once
with `data.reduced_decode` (the JPEG decoded at half size, cv2.IMREAD_REDUCED_COLOR_2, when the
half-size central square is still >= image_size). The frames are generated here: a fisheye
disc of smooth shading, blobs, edges and sensor noise on black, JPEG quality 95.
Workers are separate processes (spawned, as grain starts them), each with OpenCV on one
thread, started together; frames/s per worker is each worker's own rate, the total is all
frames over the wall time from the first start to the last finish. The difference of the
384 / 56 px network inputs between the two decodes is measured on every frame without jitter.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _benchlib as bl  # noqa: E402

SECTION = "Input pipeline"
FRAME_W, FRAME_H = 1280, 1024


def make_frames(folder: Path, count: int, seed: int = 0, quality: int = 95) -> list[str]:
    """`count` synthetic 1280 x 1024 fisheye-like JPEGs (quality `quality`) in `folder`."""
    import cv2

    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:FRAME_H, 0:FRAME_W].astype(np.float32)
    cx, cy, radius = FRAME_W / 2, FRAME_H / 2, 0.98 * FRAME_H / 2
    disc = ((xx - cx) ** 2 + (yy - cy) ** 2) <= radius ** 2
    paths = []
    for i in range(count):
        gx, gy = rng.uniform(-1, 1, 2)
        base = 90 + 60 * (gx * (xx - cx) + gy * (yy - cy)) / radius
        image = np.repeat(base[..., None], 3, axis=2) * rng.uniform(0.7, 1.3, 3).astype(np.float32)
        for _ in range(12):  # blobs with hard edges (limbs, furniture)
            centre = (int(rng.uniform(200, 1080)), int(rng.uniform(100, 924)))
            axes = (int(rng.uniform(20, 220)), int(rng.uniform(20, 220)))
            colour = tuple(float(c) for c in rng.uniform(0, 255, 3))
            cv2.ellipse(image, centre, axes, float(rng.uniform(0, 180)), 0, 360, colour, -1)
        texture = cv2.GaussianBlur(rng.normal(0, 25, (FRAME_H, FRAME_W, 3)).astype(np.float32), (0, 0), 2.0)
        image = image + texture + rng.normal(0, 3, image.shape).astype(np.float32)
        image = np.where(disc[..., None], np.clip(image, 0, 255), 0).astype(np.uint8)
        path = folder / f"frame_{i:04d}.jpg"
        ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
        assert ok, path
        data.tofile(path)
        paths.append(str(path))
    return paths


def data_config():
    """configs/egopw.yaml's data section (384 / 56 px, minmax, the default colour jitter)."""
    from egohmr_jax.config import load_config

    return load_config("egopw", check=False).data


def process_frame(path: str, index: int, data_cfg, reduced: bool, augment: bool = True) -> dict:
    """The loader's map step for one frame of a real-data reader (decode + record_to_example)."""
    from egohmr_jax.data.records import placeholder_labels, record_to_example
    from egohmr_jax.images import read_image

    record = placeholder_labels(index)
    record["frame"] = read_image(path, min_short_side=data_cfg.image_size if reduced else None)
    rng = np.random.default_rng([data_cfg.seed, index]) if augment else None
    return record_to_example(record, data_cfg, rng=rng, augment=augment)


def _worker(paths, offset, frames, reduced, barrier, queue):
    import cv2

    cv2.setNumThreads(1)  # one core per worker process
    cfg = data_config()
    for i in range(3):  # warm-up: imports, OpenCV's first calls
        process_frame(paths[(offset + i) % len(paths)], i, cfg, reduced)
    barrier.wait()
    start, cpu = time.monotonic(), time.process_time()
    for i in range(frames):
        process_frame(paths[(offset + i) % len(paths)], i, cfg, reduced)
    queue.put((frames, start, time.monotonic(), time.process_time() - cpu))


def run_workers(paths: list[str], workers: int, frames_per_worker: int, reduced: bool) -> dict:
    """Frames/s of `workers` spawned processes processing `frames_per_worker` frames each."""
    ctx = mp.get_context("spawn")
    barrier, queue = ctx.Barrier(workers), ctx.Queue()
    procs = [ctx.Process(target=_worker, args=(paths, w * 7, frames_per_worker, reduced, barrier, queue))
             for w in range(workers)]
    for p in procs:
        p.start()
    results = [queue.get(timeout=600) for _ in procs]
    for p in procs:
        p.join(timeout=60)
        if p.exitcode != 0:
            raise RuntimeError(f"bench_input worker exited with {p.exitcode}")
    per_worker = [n / (end - start) for n, start, end, _ in results]
    per_cpu_second = [n / cpu for n, _, _, cpu in results]
    wall = max(r[2] for r in results) - min(r[1] for r in results)
    return {"workers": workers, "per_worker": per_worker, "per_cpu_second": per_cpu_second,
            "total": sum(r[0] for r in results) / wall}


def decode_split(paths: list[str], data_cfg, repeats: int = 2) -> dict:
    """CPU ms per frame of the decode alone and of the whole map step, in this process, one
    thread (process CPU time: steadier than wall time on a shared machine)."""
    import cv2

    from egohmr_jax.images import read_image

    cv2.setNumThreads(1)
    out = {}
    for reduced in (False, True):
        side = data_cfg.image_size if reduced else None
        t = time.process_time()
        for _ in range(repeats):
            for path in paths:
                read_image(path, min_short_side=side)
        out[("decode", reduced)] = (time.process_time() - t) / (repeats * len(paths)) * 1e3
        t = time.process_time()
        for _ in range(repeats):
            for i, path in enumerate(paths):
                process_frame(path, i, data_cfg, reduced)
        out[("map step", reduced)] = (time.process_time() - t) / (repeats * len(paths)) * 1e3
    return out


def input_difference(paths: list[str], data_cfg) -> dict:
    """Largest and mean |full - reduced| of the normalised image and zoom (no jitter), in grey
    levels (x 255 of the [0, 1] min-max range), over all frames."""
    diffs = {"image": [], "zoom": []}
    for i, path in enumerate(paths):
        full = process_frame(path, i, data_cfg, reduced=False, augment=False)
        half = process_frame(path, i, data_cfg, reduced=True, augment=False)
        for key in diffs:
            diffs[key].append(np.abs(full[key] - half[key]) * 255.0)
    out = {}
    for key, values in diffs.items():
        stacked = np.stack(values)
        out[key] = {"max": float(stacked.max()), "mean": float(stacked.mean()),
                    "p99": float(np.percentile(stacked, 99))}
    return out


def report(args, split, diff, runs, load_start, load_end) -> str:
    def rate(reduced, workers):
        return runs[(reduced, workers)]

    rows = []
    for reduced in (False, True):
        one, two = rate(reduced, 1), rate(reduced, 2)
        rows.append([
            "reduced (`data.reduced_decode: true`)" if reduced else "full (default)",
            f"{split[('decode', reduced)]:.1f}", f"{split[('map step', reduced)]:.1f}",
            f"{one['per_cpu_second'][0]:.1f}", f"{one['per_worker'][0]:.1f}",
            " / ".join(f"{x:.1f}" for x in two["per_worker"]),
            f"{two['total']:.1f}", f"**{two['total'] / one['total']:.2f}x**",
            f"**{sum(two['per_cpu_second']) / one['per_cpu_second'][0]:.2f}x**",
        ])
    # Per worker on a core of its own: frames per CPU second of the 1-worker run.
    best = max(rate(True, 1)["per_cpu_second"][0], 1e-9)
    full_one = max(rate(False, 1)["per_cpu_second"][0], 1e-9)
    need = [f"{t:g} img/s: {math.ceil(t / best)} workers with the reduced decode "
            f"({math.ceil(t / full_one)} with the full one)" for t in args.gpu_img_s]
    lines = [
        "`bin/bench_input.py`: what the loader's map step runs per training frame of a real-data",
        "reader (`images.read_image`, then `records.record_to_example` with the colour jitter of",
        "configs/egopw.yaml: 1280 x 1024 JPEG -> central 1024 px square -> 384 px image + 56 px zoom,",
        f"min-max normalised), on {len(args.paths)} generated fisheye-like frames (JPEG quality 95).",
        "Worker processes are spawned as grain's are, OpenCV on one thread each, started together;",
        f"{args.frames_per_worker} frames per worker after 3 warm-up frames.",
        "",
        bl.machine_line(load_start, load_end, with_torch=False),
        "",
        *bl.table(["decode", "decode CPU ms/frame", "map step CPU ms/frame", "1 worker: frames per CPU s",
                   "1 worker: frames/s", "2 workers: frames/s each", "2 workers: frames/s total",
                   "2 workers / 1 (wall)", "2 workers / 1 (per CPU s, summed)"], rows),
        "",
        "Frames per CPU second: the worker's frames over its own process CPU time, what one worker",
        "delivers on a core of its own; frames/s: over wall time, which on this shared machine also",
        "counts the time other jobs held the cores. \"2 workers / 1 (per CPU s, summed)\": the two",
        "workers' frames per CPU second added, over one worker's: the scaling two free cores give",
        "when the workers do not slow each other down (shared caches, memory bandwidth); the wall",
        "ratio reaches it only on a machine whose other jobs leave both cores free.",
        "",
        "The reduced decode lets libjpeg scale the DCT by 1/2 (640 x 512 out), so the 512 px central",
        "square is shrunk to 384 px instead of the 1024 px one. What the network sees changes little",
        "(no jitter, all frames; grey levels of the [0, 1] range x 255):",
        f"image max {diff['image']['max']:.1f} / 99th percentile {diff['image']['p99']:.2f} / mean "
        f"{diff['image']['mean']:.2f}; zoom max {diff['zoom']['max']:.1f} / 99th percentile "
        f"{diff['zoom']['p99']:.2f} / mean {diff['zoom']['mean']:.2f}.",
        "`data.reduced_decode` is off by default (every decode exact; the synthetic demo's frames are",
        "not read through it at all), and only applies where the half-size square still covers",
        "`data.image_size`.",
        "",
        "Workers one H100-class GPU needs at the paper size, at the reduced decode's frames per CPU",
        "second above (the GPU rates are ESTIMATES from the train step's FLOP count: float32 and",
        "bf16, docs/reproduce.md, \"Duration and memory\", until bin/device_check.sh measures them):",
        "",
        *[f"- {line}" for line in need],
        "",
        "2 workers on this 2-core machine share it with the other jobs running here (load average",
        "above): their ratio is a lower bound of what two free cores give.",
        "",
        f"Command: `{bl.command_line()}`",
    ]
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=32, help="distinct generated frames (default 32)")
    parser.add_argument("--frames-per-worker", type=int, default=120)
    parser.add_argument("--gpu-img-s", type=float, nargs="+", default=[650.0, 1300.0],
                        help="GPU training rates (img/s) to size the workers for (default: the estimates "
                             "of docs/reproduce.md)")
    parser.add_argument("--write", action="store_true", help="rewrite the docs/benchmarks.md section")
    args = parser.parse_args(argv)
    load_start = bl.load_average()
    cfg = data_config()
    with tempfile.TemporaryDirectory(prefix="bench_input_") as folder:
        args.paths = make_frames(Path(folder), args.frames)
        sizes = sorted(os.path.getsize(p) for p in args.paths)
        print(f"{len(args.paths)} frames, JPEG {sizes[len(sizes) // 2] / 1e3:.0f} kB median", flush=True)
        diff = input_difference(args.paths, cfg)
        print(f"full vs reduced decode: image max {diff['image']['max']:.1f}, zoom max {diff['zoom']['max']:.1f} "
              "grey levels", flush=True)
        split = decode_split(args.paths, cfg)
        runs = {}
        for reduced in (False, True):
            for workers in (1, 2):
                runs[(reduced, workers)] = run_workers(args.paths, workers, args.frames_per_worker, reduced)
                r = runs[(reduced, workers)]
                print(f"{'reduced' if reduced else 'full':7s} {workers} worker(s): "
                      f"{' / '.join(f'{x:.1f}' for x in r['per_worker'])} frames/s each, {r['total']:.1f} total, "
                      f"{' / '.join(f'{x:.1f}' for x in r['per_cpu_second'])} frames per CPU s", flush=True)
    text = report(args, split, diff, runs, load_start, bl.load_average())
    bl.publish(SECTION, text, write=args.write)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
