#!/usr/bin/env python
"""Per-op kernels of the ResNet-50 train step, float32 vs bfloat16, JAX (XLA:CPU) vs PyTorch.

For each op kind at ResNet-50 shapes (batch 8 at 384 px): the 3x3 convolution's forward, input
gradient and weight gradient, a 1x1 convolution as a matmul (forward and weight gradient), and
the 2048^2 GEMM peak. Each is timed alone (min of --repeats calls after a warm-up) and printed
as GFLOP/s. JAX variants:

- ``f32``: lax convolution / matmul in float32 (what ``train.compute_dtype: float32`` runs);
- ``bf16``: bf16 operands and a bf16 result (flax ``dtype=bfloat16``, the old path);
- ``bf16acc``: bf16 operands, ``preferred_element_type=float32`` (float32 result);
- ``mixed``: ``nets.precision.mixed_matmul`` (what ``train.compute_dtype: bfloat16`` runs for
  matmul convolutions): the 3x3 convolution as im2col + one bf16 matmul, its gradients from
  the custom VJP (bf16 x bf16 -> float32).

PyTorch: ``torch_f32`` and ``torch_bf16`` (bf16 tensors, oneDNN; what autocast calls).

    python bin/bench_ops.py                 # writes the "## Per-op kernels" section
    python bin/bench_ops.py --batch 2 --no-write
    python bin/bench_ops.py --xla-flags=--xla_cpu_use_onednn=true --no-write   # an XLA:CPU lever

Each framework runs in its own worker process.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _benchlib as bl  # noqa: E402

SECTION = "Per-op kernels"
# (name, spatial size, C_in, C_out, kernel, stride) at 384 px input.
SHAPES = (
    ("layer1 3x3", 96, 64, 64, 3),
    ("layer3 3x3", 24, 256, 256, 3),
    ("layer1 1x1", 96, 256, 64, 1),
    ("layer3 1x1", 24, 1024, 256, 1),
)
OPS = ("forward", "input grad", "weight grad")
JAX_VARIANTS = ("f32", "bf16", "bf16acc", "mixed")
TORCH_VARIANTS = ("torch_f32", "torch_bf16")


def _best(fn, repeats: int) -> float:
    fn()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def conv_flops(batch, size, cin, cout, k) -> float:
    return 2.0 * batch * size * size * cin * cout * k * k


def worker_jax(args) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np
    from jax import lax

    from egohmr_jax.nets.precision import mixed_matmul

    rng = np.random.default_rng(0)
    out = {}

    def conv(x, w, variant):
        pad = w.shape[0] // 2
        dn = ("NHWC", "HWIO", "NHWC")
        if variant == "mixed":
            if w.shape[0] == 1:
                return mixed_matmul(x, w.reshape(w.shape[2], w.shape[3]))
            xp = jnp.pad(x, ((0, 0), (pad, pad), (pad, pad), (0, 0)))
            h, wd = x.shape[1], x.shape[2]
            views = [xp[:, i:i + h, j:j + wd, :] for i in range(3) for j in range(3)]
            return mixed_matmul(jnp.concatenate(views, -1), w.reshape(-1, w.shape[3]))
        if variant == "f32":
            return lax.conv_general_dilated(x, w, (1, 1), [(pad, pad)] * 2, dimension_numbers=dn)
        xb, wb = x.astype(jnp.bfloat16), w.astype(jnp.bfloat16)
        pe = jnp.float32 if variant == "bf16acc" else None
        return lax.conv_general_dilated(xb, wb, (1, 1), [(pad, pad)] * 2, dimension_numbers=dn,
                                        preferred_element_type=pe)

    for name, size, cin, cout, k in SHAPES:
        x = jnp.asarray(rng.standard_normal((args.batch, size, size, cin)), jnp.float32)
        w = jnp.asarray(rng.standard_normal((k, k, cin, cout)) * 0.05, jnp.float32)
        g = jnp.asarray(rng.standard_normal((args.batch, size, size, cout)), jnp.float32)
        flops = conv_flops(args.batch, size, cin, cout, k)
        for variant in JAX_VARIANTS:
            def cast(t, variant=variant):
                return t if variant in ("f32", "mixed") else t.astype(jnp.bfloat16)
            fwd = jax.jit(lambda x, w, v=variant: conv(x, w, v))
            dgrad = jax.jit(lambda x, w, g, v=variant: jax.vjp(lambda x: conv(x, w, v), x)[1](cast(g).astype(
                conv(x, w, v).dtype))[0])
            wgrad = jax.jit(lambda x, w, g, v=variant: jax.vjp(lambda w: conv(x, w, v), w)[1](cast(g).astype(
                conv(x, w, v).dtype))[0])
            for op, fn in (("forward", lambda: fwd(x, w).block_until_ready()),
                           ("input grad", lambda: dgrad(x, w, g).block_until_ready()),
                           ("weight grad", lambda: wgrad(x, w, g).block_until_ready())):
                out[f"{name}|{op}|{variant}"] = flops / _best(fn, args.repeats) / 1e9
            print(f"jax {name} {variant}: " + ", ".join(
                f"{op} {out[f'{name}|{op}|{variant}']:.0f}" for op in OPS), flush=True)
    n = 2048
    a = jnp.asarray(rng.standard_normal((n, n)), jnp.float32)
    for variant, (dt, pe) in {"f32": (jnp.float32, None), "bf16": (jnp.bfloat16, None),
                              "bf16acc": (jnp.bfloat16, jnp.float32), "mixed": (jnp.bfloat16, jnp.float32)}.items():
        ab = a.astype(dt)
        mm = jax.jit(lambda p, q, pe=pe: jnp.matmul(p, q, preferred_element_type=pe))
        out[f"GEMM 2048^2|forward|{variant}"] = 2 * n**3 / _best(lambda: mm(ab, ab).block_until_ready(),
                                                                 args.repeats) / 1e9
    return out


def worker_torch(args) -> dict:
    import torch
    import torch.nn.functional as F

    torch.manual_seed(0)
    out = {}
    for name, size, cin, cout, k in SHAPES:
        flops = conv_flops(args.batch, size, cin, cout, k)
        for variant, dt in (("torch_f32", torch.float32), ("torch_bf16", torch.bfloat16)):
            x = torch.randn(args.batch, cin, size, size, dtype=dt)
            w = (torch.randn(cout, cin, k, k) * 0.05).to(dt)
            g = torch.randn(args.batch, cout, size, size, dtype=dt)
            pad = k // 2
            with torch.no_grad():
                calls = {
                    "forward": lambda: F.conv2d(x, w, padding=pad),
                    "input grad": lambda: torch.nn.grad.conv2d_input(x.shape, w, g, padding=pad),
                    "weight grad": lambda: torch.nn.grad.conv2d_weight(x, w.shape, g, padding=pad),
                }
                for op, fn in calls.items():
                    out[f"{name}|{op}|{variant}"] = flops / _best(fn, args.repeats) / 1e9
            print(f"torch {name} {variant}: " + ", ".join(
                f"{op} {out[f'{name}|{op}|{variant}']:.0f}" for op in OPS), flush=True)
    n = 2048
    for variant, dt in (("torch_f32", torch.float32), ("torch_bf16", torch.bfloat16)):
        a = torch.randn(n, n, dtype=dt)
        out[f"GEMM 2048^2|forward|{variant}"] = 2 * n**3 / _best(lambda: a @ a, args.repeats) / 1e9
    return out


def report(results: dict, args, load_start: float, load_end: float) -> str:
    variants = JAX_VARIANTS + TORCH_VARIANTS
    rows = []
    for name, *_ in SHAPES + (("GEMM 2048^2",),):
        for op in OPS:
            key = f"{name}|{op}"
            if f"{key}|f32" not in results:
                continue
            rows.append([name, op, *(bl.fmt(results.get(f"{key}|{v}"), 0) for v in variants)])
    best_jax = {k: max(results.get(f"{k}|{v}", 0) for v in ("bf16", "bf16acc", "mixed"))
                for k in (f"{s[0]}|{op}" for s in SHAPES for op in OPS)}
    def gemm(variant):
        return results[f"GEMM 2048^2|forward|{variant}"]

    lines = [
        "`bin/bench_ops.py`: each op kind of the ResNet-50 train step alone, at ResNet-50 shapes",
        f"(batch {args.batch} at 384 px, NHWC for JAX, NCHW for torch), best of {args.repeats} calls after a",
        "warm-up, in GFLOP/s (2 x MACs of the convolution, the same count for all three ops).",
        "",
        bl.machine_line(load_start, load_end) + (f" JAX worker XLA_FLAGS: `{args.xla_flags}`." if args.xla_flags else ""),
        "",
        *bl.table(["shape", "op", *variants], rows),
        "",
        "JAX variants: f32 = lax convolution in float32; bf16 = bf16 operands and result (flax",
        "`dtype=bfloat16`); bf16acc = bf16 operands, `preferred_element_type=float32` (gradients by",
        "JAX's own transpose rules); mixed = `nets.precision.mixed_matmul`, the path of",
        "`train.compute_dtype: bfloat16`: convolutions as im2col + one bf16 x bf16 -> float32 matmul",
        "(the im2col copy is included), gradients from its custom VJP. torch_bf16 = bf16 tensors",
        "through oneDNN (what autocast calls).",
        "",
        "GEMM 2048^2: JAX bf16 operands with a float32 result "
        f"{gemm('bf16acc') / gemm('f32'):.1f}x JAX float32, with a bf16 result {gemm('bf16') / gemm('f32'):.1f}x; "
        f"PyTorch bf16 {gemm('torch_bf16') / gemm('torch_f32'):.1f}x PyTorch float32 and "
        f"{gemm('torch_bf16') / gemm('bf16acc'):.1f}x JAX's fastest bf16 GEMM.",
        "",
        "Fastest JAX bf16 variant over torch_bf16 per op: " + ", ".join(
            f"{k.replace('|', ' ')} {best_jax[k] / results[k + '|torch_bf16']:.2f}x"
            for k in best_jax if results.get(k + "|torch_bf16")) + ".",
        "",
        f"Command: `{bl.command_line()}`",
    ]
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--xla-flags", default="", help="XLA_FLAGS of the JAX worker (lever checks)")
    parser.add_argument("--section", default=SECTION)
    parser.add_argument("--no-write", action="store_true", help="print only")
    parser.add_argument("--worker", choices=("jax", "torch"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        bl.emit_result((worker_jax if args.worker == "jax" else worker_torch)(args))
        return 0
    load_start = bl.load_average()
    common = ["--batch", str(args.batch), "--repeats", str(args.repeats)]
    results = {}
    for name in ("jax", "torch"):
        env = {"XLA_FLAGS": args.xla_flags} if name == "jax" and args.xla_flags else None
        results.update(bl.run_worker(__file__, name, common, env=env))
    bl.publish(args.section, report(results, args, load_start, bl.load_average()), write=not args.no_write)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
