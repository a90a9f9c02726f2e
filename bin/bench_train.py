#!/usr/bin/env python
"""Benchmark the full EgoHMR train step against a PyTorch peer of the same network and losses.

One step = both encoders, both noise losses, both differentiable reverse chains (T steps),
reweight + blend, shape head, every generator loss incl. the adversarial one, the generator
AdamW update with clipping, and the discriminator's least-squares update. JAX runs
``egohmr_jax.train.make_train_step``; the PyTorch peer below (this file only, for this
benchmark) implements the same architecture, sizes, losses and optimisers with plain torch
modules (no torchvision). Same batch, same precision, same machine, same invocation; each
framework runs in its own worker process so that peak resident memory is its own.

    python bin/bench_train.py                       # paper + tiny, float32 and bfloat16, batch 8
    python bin/bench_train.py --size tiny --steps 2 --no-write
    python bin/bench_train.py --xla-xnnpack         # XLA_FLAGS=--xla_cpu_use_xnnpack=true
    python bin/bench_train.py --precisions bfloat16 # train.compute_dtype=bfloat16 vs torch autocast bf16
    python bin/bench_train.py --encoder-conv xla    # another model.encoder_conv (lever check)
    python bin/bench_train.py --optimizer-layout flat  # another train.optimizer_layout (lever check)
    python bin/bench_train.py --encoder-norm flax      # another model.encoder_norm (lever check)
    python bin/bench_train.py --denoiser-weight-grads per_step  # another model.denoiser_weight_grads

Each precision is a value of ``train.compute_dtype`` for JAX (bfloat16: mixed precision, see
egohmr_jax.nets.precision) and, for the peer, float32 or ``torch.autocast("cpu", bfloat16)``.

Writes the "## Train step" section of docs/benchmarks.md (``--no-write``: print only).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _benchlib as bl  # noqa: E402

SECTION = "Train step"
PRECISIONS = ("float32", "bfloat16")
LOWER_BODY_JOINTS = (0, 1, 4, 7, 10, 2, 5, 8, 11)


# ============================================================================ configs


def load_cfg(size: str):
    """The project config of a benchmark size: 'paper' (schema defaults, 384/56) or 'tiny'."""
    from egohmr_jax.config import load_config

    if size == "paper":
        return load_config(None, ["data.image_size=384", "data.zoom_size=56"], check=False)
    if size == "tiny":
        return load_config("synthetic_tiny", check=False)
    raise ValueError(f"unknown size {size!r}; expected 'paper' or 'tiny'")


def random_batch(cfg, batch: int, seed: int = 0) -> dict:
    """A train batch of random images and random weak-label rotations (numpy, NHWC)."""
    import numpy as np
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    s, z = cfg.data.image_size, cfg.data.zoom_size
    rot = Rotation.random(batch * 24, random_state=seed).as_matrix().reshape(batch, 24, 3, 3)
    return {
        "image": rng.uniform(-1, 1, (batch, s, s, 3)).astype(np.float32),
        "zoom": rng.uniform(-1, 1, (batch, z, z, 3)).astype(np.float32),
        "weak_pose": rot.astype(np.float32),
        "weak_betas": rng.normal(0, 1, (batch, 10)).astype(np.float32),
        "has_weak": np.ones((batch,), bool),
    }


# ============================================================================ PyTorch peer


def torch_peer(cfg):
    """Build the PyTorch peer of EgoHMR + discriminator + both optimisers for ``cfg``.

    Returns (model, disc, gen_opt, disc_opt, schedule dict of torch tensors).
    """
    import torch
    import torch.nn.functional as F
    from torch import nn

    m = cfg.model

    class Bottleneck(nn.Module):
        def __init__(self, cin, width, stride):
            super().__init__()
            cout = 4 * width
            self.conv1 = nn.Conv2d(cin, width, 1, bias=False)
            self.bn1 = nn.BatchNorm2d(width)
            self.conv2 = nn.Conv2d(width, width, 3, stride, 1, bias=False)
            self.bn2 = nn.BatchNorm2d(width)
            self.conv3 = nn.Conv2d(width, cout, 1, bias=False)
            self.bn3 = nn.BatchNorm2d(cout)
            nn.init.zeros_(self.bn3.weight)
            self.down = None
            if cin != cout or stride != 1:
                self.down = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

        def forward(self, x):
            y = F.relu(self.bn1(self.conv1(x)))
            y = F.relu(self.bn2(self.conv2(y)))
            y = self.bn3(self.conv3(y))
            return F.relu((x if self.down is None else self.down(x)) + y)

    class ResNet(nn.Module):
        def __init__(self, stage_sizes, width):
            super().__init__()
            self.conv1 = nn.Conv2d(3, width, 7, 2, 3, bias=False)
            self.bn1 = nn.BatchNorm2d(width)
            blocks, cin = [], width
            for stage, n in enumerate(stage_sizes):
                for b in range(n):
                    w = width * 2**stage
                    blocks.append(Bottleneck(cin, w, 2 if stage > 0 and b == 0 else 1))
                    cin = 4 * w
            self.blocks = nn.Sequential(*blocks)
            for mod in self.modules():
                if isinstance(mod, nn.Conv2d):
                    nn.init.kaiming_normal_(mod.weight, mode="fan_out", nonlinearity="relu")

        def forward(self, x):
            x = F.max_pool2d(F.relu(self.bn1(self.conv1(x))), 3, 2, 1)
            return self.blocks(x).mean(dim=(2, 3))

    def linear(i, o):
        layer = nn.Linear(i, o)
        nn.init.kaiming_normal_(layer.weight)
        nn.init.zeros_(layer.bias)
        return layer

    class ResidualBlock(nn.Module):
        def __init__(self, width):
            super().__init__()
            self.layers = nn.Sequential(
                linear(width, width), nn.GroupNorm(m.num_groups, width), nn.ReLU(), nn.Dropout(m.dropout),
                linear(width, width), nn.GroupNorm(m.num_groups, width), nn.ReLU(), nn.Dropout(m.dropout),
            )

        def forward(self, x):
            return x + self.layers(x)

    class Denoiser(nn.Module):
        def __init__(self, out_dim, feature_dim):
            super().__init__()
            self.time_dense1 = linear(m.time_embed, m.time_hidden)
            self.time_dense2 = linear(m.time_hidden, m.time_hidden)
            self.time_proj = linear(m.time_hidden, m.time_proj)
            self.pose_proj = linear(out_dim, m.pose_proj)
            self.feature_proj = linear(feature_dim, m.feature_proj)
            self.stages = nn.Sequential(*[ResidualBlock(m.denoiser_width) for _ in range(m.num_stages)])
            self.output = linear(m.denoiser_width, out_dim)
            half = m.time_embed // 2
            self.register_buffer("freqs", torch.exp(-torch.arange(0, m.time_embed, 2).float() / m.time_embed * math.log(1e4))[:half])

        def forward(self, z_t, cond, t):
            angles = (t.float() - 1)[:, None] * self.freqs
            temb = torch.cat([angles.sin(), angles.cos()], dim=-1)
            temb = self.time_dense2(F.silu(self.time_dense1(temb)))
            y = torch.cat([self.pose_proj(F.silu(z_t)), self.feature_proj(F.silu(cond)), self.time_proj(F.silu(temb))], -1)
            return self.output(self.stages(y))

    class Head(nn.Module):
        def __init__(self, feature_dim, out):
            super().__init__()
            self.hidden = nn.Linear(feature_dim, m.head_hidden)
            self.output = nn.Linear(m.head_hidden, out)
            nn.init.xavier_uniform_(self.output.weight, gain=0.02)
            nn.init.zeros_(self.output.bias)

        def forward(self, x):
            return self.output(F.relu(self.hidden(x)))

    from egohmr_jax.nets.egohmr import model_schedule  # the peer copies our schedule exactly

    sched = model_schedule(m)
    schedule = {k: torch.tensor([float(v) for v in getattr(sched, k)]) for k in ("betas", "alphas", "alpha_bars", "sigmas")}
    T = m.num_steps
    lower = torch.tensor(LOWER_BODY_JOINTS)

    def gram_schmidt(x):
        a1, a2 = x[..., 0:3], x[..., 3:6]
        b1 = F.normalize(a1, dim=-1, eps=1e-8)
        b2 = F.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1, eps=1e-8)
        return torch.stack([b1, b2, torch.cross(b1, b2, dim=-1)], dim=-1)

    class EgoHMR(nn.Module):
        def __init__(self):
            super().__init__()
            fd = m.feature_dim
            self.encoder_full = ResNet(m.encoder_stage_sizes, m.encoder_width)
            self.encoder_local = ResNet(m.encoder_stage_sizes, m.encoder_width)
            self.denoiser_full = Denoiser(6 * 24, fd)
            self.denoiser_local = Denoiser(6 * 9, fd)
            self.reweight = Head(fd, 9)
            self.shape = Head(fd, m.num_betas)
            self.register_buffer("mean_betas", torch.zeros(m.num_betas))

        def chain(self, den, cond, dim):
            z = torch.randn(cond.shape[0], dim)
            for t in range(T, 0, -1):
                eps = den(z, cond, torch.full((cond.shape[0],), t))
                i = t - 1
                beta, alpha, ab, sigma = (schedule[k][i] for k in ("betas", "alphas", "alpha_bars", "sigmas"))
                z = (z - beta / torch.sqrt(1 - ab) * eps) / torch.sqrt(alpha) + sigma * torch.randn_like(z)
            return z

        def forward(self, image, zoom, target6d):
            B = image.shape[0]
            full, local = self.encoder_full(image), self.encoder_local(zoom)
            full, local = full.float(), local.float()
            pose_full = self.chain(self.denoiser_full, full, 144).reshape(B, 24, 6)
            pose_local = self.chain(self.denoiser_local, local, 54).reshape(B, 9, 6)
            w = torch.sigmoid(self.reweight(local)).float()[..., None]
            pose = pose_full.clone()
            pose[:, lower] = (1 - w) * pose_full[:, lower] + w * pose_local
            betas = self.shape(full).float() + self.mean_betas
            # Noise losses: one t per example shared by both branches.
            t = torch.randint(1, T + 1, (B,))
            ab = schedule["alpha_bars"][t - 1][:, None]
            z0f, z0l = target6d.reshape(B, 144), target6d[:, lower].reshape(B, 54)
            eps_f, eps_l = torch.randn_like(z0f), torch.randn_like(z0l)
            pred_f = self.denoiser_full(ab.sqrt() * z0f + (1 - ab).sqrt() * eps_f, full, t)
            pred_l = self.denoiser_local(ab.sqrt() * z0l + (1 - ab).sqrt() * eps_l, local, t)
            return dict(pose_full=pose_full, pose_local=pose_local, rotmat=gram_schmidt(pose), betas=betas,
                        noise=(pred_f.float(), eps_f, pred_l.float(), eps_l))

    class Discriminator(nn.Module):
        def __init__(self):
            super().__init__()
            self.joint1, self.joint2 = nn.Linear(9, 32), nn.Linear(32, 32)
            self.heads_w = nn.Parameter(torch.empty(23, 32).uniform_(-(6 / 33) ** 0.5, (6 / 33) ** 0.5))
            self.heads_b = nn.Parameter(torch.zeros(23))
            self.full1, self.full2, self.full3 = nn.Linear(736, 1024), nn.Linear(1024, 1024), nn.Linear(1024, 1)
            self.s1, self.s2, self.s3 = nn.Linear(10, 10), nn.Linear(10, 5), nn.Linear(5, 1)

        def forward(self, rot, betas):
            x = F.relu(self.joint2(F.relu(self.joint1(rot.reshape(rot.shape[0], 23, 9)))))
            joint = (x * self.heads_w).sum(-1) + self.heads_b
            full = self.full3(F.relu(self.full2(F.relu(self.full1(x.reshape(x.shape[0], -1))))))
            shape = self.s3(F.relu(self.s2(F.relu(self.s1(betas)))))
            return torch.cat([joint, full, shape], -1)

    model, disc = EgoHMR(), Discriminator()
    t = cfg.train
    gen_opt = torch.optim.AdamW(model.parameters(), lr=t.learning_rate, weight_decay=t.weight_decay)
    disc_opt = torch.optim.AdamW(disc.parameters(), lr=t.disc_learning_rate, weight_decay=t.disc_weight_decay)
    return model, disc, gen_opt, disc_opt


def torch_train_step(cfg, model, disc, gen_opt, disc_opt, batch, bf16: bool = False):
    """One training step of the peer, the same terms and weights as egohmr_jax.losses."""
    import contextlib

    import torch

    L = cfg.loss
    image, zoom, weak_pose, weak_betas = batch
    target = torch.cat([weak_pose[..., :, 0], weak_pose[..., :, 1]], -1)
    target = target + L.target_noise_std * torch.randn_like(target)
    autocast = torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()
    with autocast:
        out = model(image, zoom, target)
        fake = disc(out["rotmat"][:, 1:], out["betas"]).float()

    def ortho(p):
        a = torch.stack([p[..., 0:3], p[..., 3:6]], -1)
        return (a.transpose(-1, -2) @ a - torch.eye(2)).square().mean()

    pred_f, eps_f, pred_l, eps_l = out["noise"]
    rot = out["rotmat"]
    loss = (
        L.noise_full * (pred_f - eps_f).square().mean()
        + L.noise_local * (pred_l - eps_l).square().mean()
        + L.orthonormal_full * ortho(out["pose_full"])
        + L.orthonormal_local * ortho(out["pose_local"])
        + L.global_orient * (rot[:, :1] - weak_pose[:, :1]).square().flatten(1).sum(-1).mean()
        + L.body_pose * (rot[:, 1:] - weak_pose[:, 1:]).square().flatten(1).sum(-1).mean()
        + L.betas * (out["betas"] - weak_betas).square().sum(-1).mean()
        + L.adversarial * (fake - 1).square().sum(-1).mean()
    )
    gen_opt.zero_grad(set_to_none=True)
    loss.backward()
    norm = torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.train.grad_clip or float("inf"))
    finite = bool(torch.isfinite(loss) & torch.isfinite(norm))
    if finite:  # like the JAX step, a non-finite step leaves the parameters untouched
        gen_opt.step()

    disc_opt.zero_grad(set_to_none=True)
    with autocast:
        real = disc(weak_pose[:, 1:], weak_betas).float()
        fake = disc(rot[:, 1:].detach(), out["betas"].detach()).float()
    d_loss = L.adversarial * ((real - 1).square().sum(-1).mean() + fake.square().sum(-1).mean())
    d_loss.backward()
    disc_opt.step()
    return float(loss.detach())


# ============================================================================ workers


def worker_jax(args) -> dict:
    import dataclasses

    import jax
    import jax.numpy as jnp

    from egohmr_jax.nets.discriminator import Discriminator
    from egohmr_jax.nets.egohmr import EgoHMR
    from egohmr_jax.train import create_train_state, make_train_step

    cfg = load_cfg(args.size)
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, compute_dtype=args.precision))
    if args.encoder_conv:
        cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, encoder_conv=args.encoder_conv))
    if args.optimizer_layout:
        cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, optimizer_layout=args.optimizer_layout))
    if args.encoder_norm:
        cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, encoder_norm=args.encoder_norm))
    if args.denoiser_weight_grads:
        cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, denoiser_weight_grads=args.denoiser_weight_grads))
    bl.reset_peak_rss()
    batch_np = random_batch(cfg, args.batch)
    model, disc = EgoHMR(cfg.model), Discriminator()
    t0 = time.perf_counter()
    state = create_train_state(cfg, model, disc, jax.random.key(0), example_batch=batch_np)
    init_s = time.perf_counter() - t0
    batch = {k: jnp.asarray(v) for k, v in batch_np.items()}
    step = make_train_step(cfg, model, disc, donate=not args.no_donate)
    t0 = time.perf_counter()
    compiled = step.lower(state, batch).compile()
    compile_s = time.perf_counter() - t0
    flops = bl.jax_flops(compiled)
    compile_peak = bl.peak_rss_gb()
    bl.reset_peak_rss()  # from here on: the memory of training itself, without the compiler's
    holder = [state]

    def one():
        new_state, metrics = compiled(holder[0], batch)
        jax.block_until_ready((new_state, metrics))
        holder[0] = new_state

    timing = bl.time_calls(one, args.steps, warmup=args.warmup)
    params = sum(x.size for x in jax.tree.leaves(holder[0].params))
    return dict(timing, init_s=init_s, compile_s=compile_s, flops=flops, peak_rss_gb=bl.peak_rss_gb(),
                compile_peak_rss_gb=compile_peak,
                params=int(params), devices=str(jax.devices()[0].platform))


def worker_torch(args) -> dict:
    import torch

    cfg = load_cfg(args.size)
    bl.reset_peak_rss()
    torch.manual_seed(0)
    b = random_batch(cfg, args.batch)
    batch = (
        torch.from_numpy(b["image"]).permute(0, 3, 1, 2).contiguous(),
        torch.from_numpy(b["zoom"]).permute(0, 3, 1, 2).contiguous(),
        torch.from_numpy(b["weak_pose"]),
        torch.from_numpy(b["weak_betas"]),
    )
    if args.channels_last:
        batch = (batch[0].contiguous(memory_format=torch.channels_last),
                 batch[1].contiguous(memory_format=torch.channels_last)) + batch[2:]
    model, disc, gen_opt, disc_opt = torch_peer(cfg)
    if args.channels_last:
        model = model.to(memory_format=torch.channels_last)
    model.train()

    def one():
        torch_train_step(cfg, model, disc, gen_opt, disc_opt, batch, bf16=args.precision == "bfloat16")

    timing = bl.time_calls(one, args.steps, warmup=args.warmup)
    peak = bl.peak_rss_gb()
    flops = bl.torch_flops(one)
    params = sum(p.numel() for p in model.parameters())
    return dict(timing, flops=flops, peak_rss_gb=peak, params=int(params), threads=torch.get_num_threads())


# ============================================================================ report


def describe(res: dict, batch: int) -> str:
    return (f"{batch / res['median']:.3f} img/s (median {res['median']:.2f} s/step, cpu {res['cpu_median']:.2f} s, "
            f"first {res['first']:.1f} s), peak RSS {res['peak_rss_gb']:.2f} GiB")


def report(results: dict, args, peak: dict, load_start: float, load_end: float) -> str:
    rows = []
    for (size, precision), r in results.items():
        j, t = r["jax"], r.get("torch")
        ij = args.batch / j["median"]
        it = args.batch / t["median"] if t else None
        flops = (t["flops"] if t else None) or j["flops"]
        gj = flops / j["median"] / 1e9 if flops else None
        gt = flops / t["median"] / 1e9 if flops and t else None
        rows.append([
            size, precision, bl.fmt(ij, 3), bl.fmt(it, 3), f"**{ij / it:.2f}x**" if it else "-",
            f"{j['median']:.2f} / {t['median']:.2f}" if t else f"{j['median']:.2f} / -",
            f"{j['cpu_median']:.2f} / {t['cpu_median']:.2f}" if t else f"{j['cpu_median']:.2f} / -",
            f"{j['peak_rss_gb']:.2f} ({j.get('compile_peak_rss_gb', float('nan')):.2f}) / "
            + (f"{t['peak_rss_gb']:.2f}" if t else "-"),
            f"{bl.fmt(flops / 1e9 if flops else None, 1)} ({bl.fmt(j['flops'] / 1e9 if j['flops'] else None, 1)})",
            f"{bl.fmt(gj, 1)} / {bl.fmt(gt, 1)} ({bl.fmt(100 * gj / peak['jax'] if gj else None, 0)}% / "
            f"{bl.fmt(100 * gt / peak.get('torch', peak['jax']) if gt else None, 0)}%)",
            f"{j['compile_s']:.0f}",
        ])
    fastest = []
    for size in dict.fromkeys(size for size, _ in results):
        mine = {p: args.batch / r["jax"]["median"] for (s_, p), r in results.items() if s_ == size}
        peer = {p: args.batch / r["torch"]["median"] for (s_, p), r in results.items() if s_ == size and r.get("torch")}
        if mine and peer:
            pj, pt = max(mine, key=mine.get), max(peer, key=peer.get)
            fastest.append(f"{size}: JAX {pj} {mine[pj]:.3f} img/s vs PyTorch {pt} {peer[pt]:.3f} img/s = "
                           f"**{mine[pj] / peer[pt]:.2f}x**")
    from egohmr_jax.nets.resnet import resolve_conv_impl

    conv = args.encoder_conv or load_cfg("paper").model.encoder_conv
    layout = args.optimizer_layout or load_cfg("paper").train.optimizer_layout
    norm = args.encoder_norm or load_cfg("paper").model.encoder_norm
    weight_grads = args.denoiser_weight_grads or load_cfg("paper").model.denoiser_weight_grads
    # Without jax initialised in this (parent) process: the workers run on the CPU.
    resolved = ", ".join(f"{p}: {resolve_conv_impl(conv, p, 'cpu')}" for p in dict.fromkeys(p for _, p in results))
    lines = [
        "`bin/bench_train.py`: the full EgoHMR train step (both encoders, both noise losses, both",
        "differentiable reverse chains of T = 10, blend, shape head, all generator losses, AdamW with",
        "clipping, the discriminator update) against a PyTorch peer of the same network, losses and",
        "optimisers written in the script (plain torch modules, NCHW). Median of the timed steps after",
        f"warm-up; each framework in its own worker process (peak RSS is its own). Batch {args.batch};",
        "precision = `train.compute_dtype` for JAX (bfloat16: bf16 operands with float32 accumulation,",
        "float32 params, optimiser state, BatchNorm statistics, heads and losses) and float32 or",
        "`torch.autocast(\"cpu\", bfloat16)` for the peer;",
        f"{args.steps} timed steps after {args.warmup} warm-up; JAX encoder convolutions: "
        f"`model.encoder_conv={conv}`" + (f" ({resolved})" if conv == "auto" else "")
        + f"; BatchNorm: `model.encoder_norm={norm}`; optimiser moments: `train.optimizer_layout={layout}`;"
        f" denoiser kernel gradients through the chains: `model.denoiser_weight_grads={weight_grads}`.",
        "",
        bl.machine_line(load_start, load_end),
        f"Measured float32 matmul peak (2048^2): jax {peak['jax']:.0f} GFLOP/s, torch {peak.get('torch', float('nan')):.0f} GFLOP/s.",
        "",
        *bl.table(
            ["size", "precision", "JAX img/s", "PyTorch img/s", "JAX / PyTorch", "s/step JAX / torch", "CPU s/step JAX / torch", "peak RSS GiB JAX (incl. compile) / torch",
             "GFLOP/step torch count (XLA count)", "GFLOP/s JAX / torch (% of own float32 matmul peak)", "JAX compile s"],
            rows,
        ),
        "",
        *(["Fastest precision of each: " + "; ".join(fastest) + ".", ""] if fastest else []),
        "CPU s/step: process CPU seconds per step (both cores count), steadier than wall time when",
        "other jobs share the machine.",
        "Peak RSS: the worker process's resident high-water mark while stepping (JAX: reset after",
        "compilation; in brackets the peak while initialising and compiling, which XLA dominates).",
        "FLOPs: torch's FlopCounterMode count of one peer step (convolutions and matmuls, forward and",
        "backward), used for both GFLOP/s columns; XLA's cost analysis in brackets also counts",
        "element-wise work but a lax.scan body only once. Sizes: paper = ResNet-50 encoders at 384 / 56 px, denoiser width 2048;",
        "tiny = configs/synthetic_tiny.yaml (64 / 32 px, width-16 ResNets, width-256 denoisers).",
        "",
        f"Command: `{bl.command_line()}`",
    ]
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", choices=("paper", "tiny", "both"), default="both")
    parser.add_argument("--steps", type=int, default=3, help="timed steps per framework (default 3)")
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--xla-xnnpack", action="store_true", help="run JAX with " + bl.XNNPACK_FLAG)
    parser.add_argument("--precisions", nargs="+", choices=PRECISIONS, default=list(PRECISIONS),
                        help="train.compute_dtype values to run (torch: float32 / autocast bf16)")
    parser.add_argument("--bf16", action="store_true", help="same as --precisions bfloat16")
    parser.add_argument("--jax-only", action="store_true", help="skip the PyTorch peer (lever checks)")
    parser.add_argument("--precision", choices=PRECISIONS, default="float32", help=argparse.SUPPRESS)
    parser.add_argument("--encoder-conv", choices=bl.ENCODER_CONVS,
                        help="model.encoder_conv of the JAX run (default: the config's)")
    parser.add_argument("--optimizer-layout", choices=("per_leaf", "flat"),
                        help="train.optimizer_layout of the JAX run (default: the config's)")
    parser.add_argument("--encoder-norm", choices=bl.ENCODER_NORMS,
                        help="model.encoder_norm of the JAX run (default: the config's)")
    parser.add_argument("--denoiser-weight-grads", choices=bl.DENOISER_WEIGHT_GRADS,
                        help="model.denoiser_weight_grads of the JAX run (default: the config's)")
    parser.add_argument("--no-donate", action="store_true", help="do not donate the train state (lever check)")
    parser.add_argument("--channels-last", action="store_true", help="torch peer in channels_last layout")
    parser.add_argument("--section", default=SECTION, help="docs/benchmarks.md section to replace")
    parser.add_argument("--no-write", action="store_true", help="print only")
    parser.add_argument("--out", type=Path, default=None,
                        help="markdown file to write the section into instead of docs/benchmarks.md")
    parser.add_argument("--worker", choices=("jax", "torch"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)

    if args.worker:
        if args.worker == "jax" and args.xla_xnnpack:
            bl.set_xla_flags(bl.XNNPACK_FLAG)
        result = (worker_jax if args.worker == "jax" else worker_torch)(args)
        bl.emit_result(result)
        return 0

    load_start = bl.load_average()
    precisions = ["bfloat16"] if args.bf16 else args.precisions
    common = ["--steps", str(args.steps), "--warmup", str(args.warmup), "--batch", str(args.batch)]
    jax_extra = (["--xla-xnnpack"] if args.xla_xnnpack else []) + (["--no-donate"] if args.no_donate else [])
    jax_extra += ["--encoder-conv", args.encoder_conv] if args.encoder_conv else []
    jax_extra += ["--optimizer-layout", args.optimizer_layout] if args.optimizer_layout else []
    jax_extra += ["--encoder-norm", args.encoder_norm] if args.encoder_norm else []
    jax_extra += ["--denoiser-weight-grads", args.denoiser_weight_grads] if args.denoiser_weight_grads else []
    torch_extra = ["--channels-last"] if args.channels_last else []
    sizes = ("paper", "tiny") if args.size == "both" else (args.size,)
    results = {}
    frameworks = (("jax", jax_extra),) + (() if args.jax_only else (("torch", torch_extra),))
    for size in sizes:
        for precision in precisions:
            row = results[(size, precision)] = {}
            for name, extra in frameworks:
                res = bl.run_worker(__file__, name, ["--size", size, "--precision", precision, *common, *extra])
                row[name] = res
                print(f"{size:5s} {precision:8s} {name:5s} {describe(res, args.batch)}", flush=True)
            if "torch" in row:
                print(f"{size:5s} {precision:8s} JAX/PyTorch images/s: {row['torch']['median'] / row['jax']['median']:.2f}x",
                      flush=True)
    if args.xla_xnnpack:
        bl.set_xla_flags(bl.XNNPACK_FLAG)
    peak = bl.matmul_peak_gflops()
    text = report(results, args, peak, load_start, bl.load_average())
    bl.publish(args.section, text, write=not args.no_write and args.out is None)
    if args.out is not None and not args.no_write:
        print(f"wrote the '{args.section}' section of {bl.write_section(args.section, text, args.out)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
