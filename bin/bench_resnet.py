#!/usr/bin/env python
"""Benchmark the ResNet-50 encoder at 384 px (``--size zoom``: the 56 px lower-body one), forward and train step, JAX variants vs PyTorch.

Each variant runs in its own worker process (XLA flags are read once per process):

- ``xla``: ``ResNet(conv_impl="xla")``, lax convolutions, no XLA flags;
- ``xnnpack``: the same with XLA_FLAGS=--xla_cpu_use_xnnpack=true;
- ``matmul1x1`` / ``matmul_small`` / ``matmul``: ``ResNet(conv_impl=...)``: the 1x1
  convolutions (and those onto maps of at most 16 pixels), or every convolution (im2col),
  computed as plain matmuls; same parameters and function; ``matmul_wgrad``: matmul_small
  with every weight gradient as matmuls (``nets.conv``, float32's default on a CPU);
- ``bf16``: bfloat16 compute with float32 parameters, lax convolutions; ``bf16_matmul1x1`` /
  ``bf16_matmul``: the same with the 1x1 / every convolution as ``nets.precision.mixed_matmul``
  (bf16 x bf16 -> float32, what ``train.compute_dtype: bfloat16`` runs); compare with ``torch_bf16``;
- ``torch``: the peer of bench_train.py (plain torch modules, NCHW); ``torch_cl``: channels_last;
  ``torch_bf16``: autocast bfloat16.

Train step = BatchNorm in training mode, loss mean(features^2), gradients, SGD update (the
optimiser is not the point here). Forward = eval mode.

    python bin/bench_resnet.py                                  # xla matmul1x1 matmul torch
    python bin/bench_resnet.py --variants xla bf16 torch torch_bf16
    python bin/bench_resnet.py --size tiny --steps 1 --no-write
    python bin/bench_resnet.py --size zoom --variants matmul1x1 matmul_small torch --no-write
    python bin/bench_resnet.py --variants bf16_matmul --encoder-norm flax --no-write  # lever check

Writes the "## ResNet-50 encoder" section of docs/benchmarks.md (``--no-write``: print only).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _benchlib as bl  # noqa: E402

SECTION = "ResNet-50 encoder"
JAX_VARIANTS = ("xla", "xnnpack", "matmul1x1", "matmul_small", "matmul_wgrad", "matmul", "bf16", "bf16_matmul1x1", "bf16_matmul")
TORCH_VARIANTS = ("torch", "torch_cl", "torch_bf16")
# tiny = synthetic_tiny's full-image encoder; zoom = the paper's lower-body encoder.
SIZES = {"paper": ((3, 4, 6, 3), 64, 384), "zoom": ((3, 4, 6, 3), 64, 56), "tiny": ((1, 1, 1, 1), 16, 64)}


def worker_jax(args) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from egohmr_jax.nets.resnet import ResNet

    stages, width, size = SIZES[args.size]
    dtype = jnp.bfloat16 if args.variant.startswith("bf16") else jnp.float32
    impl = args.variant.removeprefix("bf16_")
    conv_impl = impl if impl in ("matmul1x1", "matmul_small", "matmul_wgrad", "matmul") else "xla"
    model = ResNet(stage_sizes=stages, width=width, dtype=dtype, conv_impl=conv_impl, norm_impl=args.encoder_norm)
    x = jnp.asarray(np.random.default_rng(0).uniform(-1, 1, (args.batch, size, size, 3)), jnp.float32)
    variables = jax.jit(lambda x: model.init(jax.random.key(0), x, train=False))(x)
    bl.reset_peak_rss()
    forward = jax.jit(lambda v, x: model.apply(v, x, train=False))

    def train_step(v, x):
        def loss(params):
            f, upd = model.apply({"params": params, "batch_stats": v["batch_stats"]}, x, train=True,
                                 mutable=["batch_stats"])
            return jnp.mean(jnp.square(f)), upd
        (_, upd), g = jax.value_and_grad(loss, has_aux=True)(v["params"])
        params = jax.tree.map(lambda p, d: p - 1e-3 * d, v["params"], g)
        return {"params": params, "batch_stats": upd["batch_stats"]}

    out = {"forward": bl.time_calls(lambda: jax.block_until_ready(forward(variables, x)), args.steps, args.warmup)}
    step = jax.jit(train_step, donate_argnums=(0,))
    compiled = step.lower(variables, x).compile()
    holder = [variables]

    def one():
        holder[0] = jax.block_until_ready(compiled(holder[0], x))

    out["train"] = bl.time_calls(one, args.steps, args.warmup)
    out["train"]["flops"] = bl.jax_flops(compiled)
    out["peak_rss_gb"] = bl.peak_rss_gb()
    return out


def worker_torch(args) -> dict:
    import contextlib

    import numpy as np
    import torch
    from bench_train import load_cfg, torch_peer

    stages, width, size = SIZES[args.size]
    torch.manual_seed(0)
    peer = torch_peer(load_cfg("paper" if args.size == "zoom" else args.size))[0]
    model = peer.encoder_local if args.size == "zoom" else peer.encoder_full
    x = torch.from_numpy(np.random.default_rng(0).uniform(-1, 1, (args.batch, 3, size, size)).astype(np.float32))
    if args.variant == "torch_cl":
        model, x = model.to(memory_format=torch.channels_last), x.contiguous(memory_format=torch.channels_last)
    autocast = (lambda: torch.autocast("cpu", dtype=torch.bfloat16)) if args.variant == "torch_bf16" else contextlib.nullcontext
    bl.reset_peak_rss()
    opt = torch.optim.SGD(model.parameters(), lr=1e-3)

    def forward():
        with torch.no_grad(), autocast():
            model(x)

    def train():
        opt.zero_grad(set_to_none=True)
        with autocast():
            loss = model(x).float().square().mean()
        loss.backward()
        opt.step()

    model.eval()
    out = {"forward": bl.time_calls(forward, args.steps, args.warmup)}
    model.train()
    out["train"] = bl.time_calls(train, args.steps, args.warmup)
    out["train"]["flops"] = bl.torch_flops(train)
    out["peak_rss_gb"] = bl.peak_rss_gb()
    return out


def report(res: dict, args, peak: dict, load_start: float, load_end: float) -> str:
    stages, width, size = SIZES[args.size]
    B = args.batch
    ref_name = "torch" if "torch" in res else next((v for v in res if v.startswith("torch")), None)
    ref = res[ref_name] if ref_name else None
    flops = next((r["train"]["flops"] for v, r in res.items() if v.startswith("torch") and r["train"].get("flops")), None)
    rows = []
    for name, r in res.items():
        fwd, trn = B / r["forward"]["median"], B / r["train"]["median"]
        gflops = flops / r["train"]["median"] / 1e9 if flops else None
        rows.append([
            name, bl.fmt(fwd), bl.fmt(trn), bl.fmt(r["train"]["cpu_median"]),
            f"{ref['forward']['median'] / r['forward']['median']:.2f}x" if ref else "",
            f"**{ref['train']['median'] / r['train']['median']:.2f}x**" if ref else "",
            bl.fmt(gflops, 0), f"{r['peak_rss_gb']:.2f}",
        ])
    lines = [
        f"`bin/bench_resnet.py`: ResNet (stages {list(stages)}, width {width}) at {size} px, batch {B}; forward in eval",
        "mode, train step = BatchNorm in training mode + mean(features^2) + gradients + SGD. Each variant in",
        f"its own process; median of {args.steps} runs after {args.warmup} warm-up. Ratios are against the `{ref_name}` row.",
        "",
        bl.machine_line(load_start, load_end),
        f"Measured float32 matmul peak (2048^2): jax {peak['jax']:.0f} GFLOP/s, torch {peak.get('torch', float('nan')):.0f} GFLOP/s."
        + (f" Train-step FLOPs (torch FlopCounterMode): {flops / 1e9:.2f} GFLOP." if flops else ""),
        "",
        *bl.table(["variant", "forward img/s", "train img/s", "train CPU s/step", "forward vs torch", "train vs torch",
                   "train GFLOP/s", "peak RSS GiB"], rows),
        "",
        "Variants: xla = `conv_impl=\"xla\"` (lax convolutions); xnnpack = the same with",
        "XLA_FLAGS=--xla_cpu_use_xnnpack=true; matmul1x1 / matmul_small / matmul = `ResNet(conv_impl=...)`: the 1x1",
        "convolutions / those and the ones onto maps of at most 16 pixels / every convolution (im2col) as einsum matmuls;",
        "matmul_wgrad = matmul_small with every weight gradient as matmuls (`nets.conv`); bf16 = bfloat16 compute, float32 params, lax",
        "convolutions; bf16_matmul1x1 / bf16_matmul = bf16 with those convolutions as mixed_matmul;",
        "torch_cl = channels_last; torch_bf16 = autocast bfloat16. JAX BatchNorm: "
        f"`norm_impl=\"{args.encoder_norm}\"` (`model.encoder_norm`).",
        "",
        f"Command: `{bl.command_line()}`",
    ]
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", choices=tuple(SIZES), default="paper")
    parser.add_argument("--steps", type=int, default=2)
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--variants", nargs="+", choices=JAX_VARIANTS + TORCH_VARIANTS,
                        default=["xla", "matmul1x1", "matmul", "torch"])
    parser.add_argument("--encoder-norm", choices=bl.ENCODER_NORMS, default="fused",
                        help="the JAX variants' ResNet norm_impl (model.encoder_norm; default fused)")
    parser.add_argument("--section", default=SECTION)
    parser.add_argument("--no-write", action="store_true")
    parser.add_argument("--worker", choices=("jax", "torch"), help=argparse.SUPPRESS)
    parser.add_argument("--variant", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        if args.variant == "xnnpack":
            bl.set_xla_flags(bl.XNNPACK_FLAG)
        bl.emit_result((worker_jax if args.worker == "jax" else worker_torch)(args))
        return 0

    load_start = bl.load_average()
    common = ["--size", args.size, "--steps", str(args.steps), "--warmup", str(args.warmup), "--batch", str(args.batch),
              "--encoder-norm", args.encoder_norm]
    res = {}
    for variant in args.variants:
        worker = "torch" if variant in TORCH_VARIANTS else "jax"
        res[variant] = bl.run_worker(__file__, worker, common + ["--variant", variant])
        r = res[variant]
        print(f"{variant:10s} forward {args.batch / r['forward']['median']:.2f} img/s, "
              f"train {args.batch / r['train']['median']:.2f} img/s, peak RSS {r['peak_rss_gb']:.2f} GiB", flush=True)
    peak = bl.matmul_peak_gflops()
    text = report(res, args, peak, load_start, bl.load_average())
    bl.publish(args.section, text, write=not args.no_write)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
