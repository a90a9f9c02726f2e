#!/usr/bin/env python
"""Per-op profile of a compiled train step on this machine: where its time goes, by fusion.

Traces a few steps with ``jax.profiler``, reads the trace back (``ProfileData``), and maps each
event to its fusion in ``compiled.as_text()`` (output shape and ``op_name`` metadata). Prints
op milliseconds per step summed over the CPU's threads: by fusion kind (the fusion's name
without its number: ``ynn_fusion`` are the matmuls, ``convert_*`` the dtype converts, ...),
then the slowest fusions with their shapes and the layer they come from. The figures in
docs/benchmarks.md ("Mixed precision") that quote a profile come from this script.

    python bin/profile_step.py --what encoder --precision bfloat16        # ResNet-50 at 384 px
    python bin/profile_step.py --what train --precision bfloat16          # the paper train step
    python bin/profile_step.py --what encoder --encoder-norm flax --top 40
    python bin/profile_step.py --what train --precision float32 --kind dot --kind wrapped_add
    python bin/profile_step.py --what train --precision float32 --under _run_chain   # the chains' fusions
    python bin/profile_step.py --what eval --precision float32 --samples 10   # evaluation

``encoder``: ResNet-50 train step alone (batch statistics, mean square of the features,
gradients), as ``bench_resnet.py``'s; ``train``: the full EgoHMR step of ``bench_train.py
--size paper``; ``eval``: ``sample_poses`` with K = ``--samples`` and the SMPL joints of every
sample, as ``bench_eval.py`` times it (its reverse chains' share printed apart). Runs with glibc huge pages for XLA's buffers, as the ``egohmr`` commands do
(``EGOHMR_HUGEPAGES=0`` to compare without).
"""

from __future__ import annotations

import argparse
import dataclasses
import glob
import re
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _benchlib as bl  # noqa: E402  (also puts the repository on sys.path)

# Host-side events of the runtime, not ops of the program.
HOST_EVENTS = ("ThunkExecutor", "Await", "PjitFunction", "Execute", "stop_trace", "start_trace", "Handle",
               "Allocate", "ParseArguments", "CreateOutputs", "Wait for", "Threadpool", "$", "end: ")


def encoder_step(args):
    import jax
    import jax.numpy as jnp

    from egohmr_jax.nets.egohmr import COMPUTE_DTYPES
    from egohmr_jax.nets.resnet import ResNet50

    model = ResNet50(dtype=COMPUTE_DTYPES[args.precision], conv_impl=args.encoder_conv, norm_impl=args.encoder_norm)
    x = jax.random.normal(jax.random.key(1), (args.batch, 384, 384, 3))
    variables = jax.jit(lambda x: model.init(jax.random.key(0), x, train=True))(x[:1])

    def step(params, batch_stats, x):
        def loss(p):
            f, updated = model.apply({"params": p, "batch_stats": batch_stats}, x, train=True, mutable=["batch_stats"])
            return jnp.mean(f**2), updated
        (value, updated), grads = jax.value_and_grad(loss, has_aux=True)(params)
        return value, grads, updated

    compiled = jax.jit(step).lower(variables["params"], variables["batch_stats"], x).compile()
    return compiled, lambda: compiled(variables["params"], variables["batch_stats"], x)


def train_step(args):
    import jax
    import jax.numpy as jnp
    from bench_train import load_cfg, random_batch

    from egohmr_jax.nets.discriminator import Discriminator
    from egohmr_jax.nets.egohmr import EgoHMR
    from egohmr_jax.train import create_train_state, make_train_step

    cfg = load_cfg("paper")
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, compute_dtype=args.precision),
                              model=dataclasses.replace(cfg.model, encoder_norm=args.encoder_norm,
                                                        encoder_conv=args.encoder_conv,
                                                        denoiser_weight_grads=args.denoiser_weight_grads))
    batch_np = random_batch(cfg, args.batch)
    model, disc = EgoHMR(cfg.model), Discriminator()
    holder = [create_train_state(cfg, model, disc, jax.random.key(0), example_batch=batch_np)]
    batch = {k: jnp.asarray(v) for k, v in batch_np.items()}
    compiled = make_train_step(cfg, model, disc, donate=True).lower(holder[0], batch).compile()

    def run():
        holder[0], metrics = compiled(holder[0], batch)
        return metrics

    return compiled, run


def eval_step(args):
    import jax
    import jax.numpy as jnp
    from bench_train import load_cfg, random_batch

    from egohmr_jax.body import joints15, load_body
    from egohmr_jax.nets.egohmr import build_model, init_variables, sample_poses

    cfg = load_cfg("paper")
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, compute_dtype=args.precision),
                              model=dataclasses.replace(cfg.model, encoder_norm=args.encoder_norm,
                                                        encoder_conv=args.encoder_conv))
    model = build_model(cfg)
    variables = init_variables(model, jax.random.key(0), cfg.data.image_size, cfg.data.zoom_size)
    body = load_body(cfg.body)
    batch = random_batch(cfg, args.batch)
    image, zoom, key = jnp.asarray(batch["image"]), jnp.asarray(batch["zoom"]), jax.random.key(1)

    def evaluate(variables, image, zoom, key):
        samples = sample_poses(model, variables, image, zoom, key, args.samples)
        return joints15(body, samples.rotmat, samples.betas)

    compiled = jax.jit(evaluate).lower(variables, image, zoom, key).compile()
    return compiled, lambda: compiled(variables, image, zoom, key)


def fusion_table(hlo_text: str) -> dict:
    """{fusion or instruction name: (output shape, op_name)} of a compiled program's text."""
    table = {}
    for line in hlo_text.splitlines():
        match = re.match(r"\s*(?:ROOT )?%(\S+) = (\S+) ", line)
        if match:
            op_name = re.search(r'op_name="([^"]*)"', line)
            table[match.group(1)] = (match.group(2), op_name.group(1) if op_name else "")
    return table


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--what", choices=("encoder", "train", "eval"), default="encoder")
    parser.add_argument("--precision", choices=("float32", "bfloat16"), default="bfloat16")
    parser.add_argument("--encoder-norm", choices=bl.ENCODER_NORMS, default="fused")
    parser.add_argument("--encoder-conv", choices=bl.ENCODER_CONVS,
                        default="auto")
    parser.add_argument("--denoiser-weight-grads", choices=bl.DENOISER_WEIGHT_GRADS, default="stacked",
                        help="model.denoiser_weight_grads of --what train")
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--samples", type=int, default=10, help="K of --what eval")
    parser.add_argument("--steps", type=int, default=2, help="traced steps (after one warm-up)")
    parser.add_argument("--top", type=int, default=25, help="slowest fusions to list")
    parser.add_argument("--kind", action="append", default=[],
                        help="list only the slowest fusions of this kind (e.g. wrapped_add; repeatable)")
    parser.add_argument("--under", default="",
                        help="list and count only the fusions whose op_name contains this (e.g. _run_chain)")
    args = parser.parse_args(argv)

    from egohmr_jax.hugepages import restart_with_hugepages

    restart_with_hugepages()
    import jax
    from jax.profiler import ProfileData

    compiled, run = {"encoder": encoder_step, "train": train_step, "eval": eval_step}[args.what](args)
    table = fusion_table(compiled.as_text())
    jax.block_until_ready(run())
    start = time.perf_counter()
    jax.block_until_ready(run())
    warm = time.perf_counter() - start

    with tempfile.TemporaryDirectory() as trace_dir:
        jax.profiler.start_trace(trace_dir)
        for _ in range(args.steps):
            jax.block_until_ready(run())
        jax.profiler.stop_trace()
        profile = ProfileData.from_file(sorted(glob.glob(f"{trace_dir}/**/*.xplane.pb", recursive=True))[-1])
        per_event = defaultdict(float)
        for plane in profile.planes:
            for line in plane.lines:
                for event in line.events:
                    if not any(event.name.startswith(h) or h in event.name for h in HOST_EVENTS):
                        per_event[event.name] += event.duration_ns / args.steps / 1e6

    kinds = defaultdict(lambda: [0.0, 0])
    for name, ms in per_event.items():
        kind = kinds[re.sub(r"\.\d+$", "", name)]
        kind[0] += ms
        kind[1] += 1
    total = sum(per_event.values())
    print(f"{args.what} step, {args.precision}, batch {args.batch}, encoder_norm={args.encoder_norm}, "
          f"encoder_conv={args.encoder_conv}"
          + (f", denoiser_weight_grads={args.denoiser_weight_grads}" if args.what == "train" else "") + ": "
          f"warm step {warm:.2f} s, {total:.0f} ms of op time per step (summed over threads)")
    chain = sum(ms for name, ms in per_event.items() if "_run_chain" in table.get(name, ("", ""))[1])
    if chain:
        print(f"of which in the reverse chains (op_name under EgoHMR._run_chain): {chain:.0f} ms")
    print("\nby fusion kind (ms per step, count, share):")
    for kind, (ms, count) in sorted(kinds.items(), key=lambda item: -item[1][0])[: args.top]:
        print(f"  {ms:8.1f} {count:5d} {100 * ms / total:5.1f} %  {kind}")
    listed = {n: ms for n, ms in per_event.items() if not args.kind or re.sub(r"\.\d+$", "", n) in args.kind}
    if args.under:
        listed = {n: ms for n, ms in listed.items() if args.under in table.get(n, ("", ""))[1]}
        print(f"\n{sum(listed.values()):.0f} ms in {len(listed)} fusions under {args.under!r}")
    print(f"\nslowest {args.top} fusions" + (f" of kind {', '.join(args.kind)}:" if args.kind else ":"))
    for name, ms in sorted(listed.items(), key=lambda item: -item[1])[: args.top]:
        shape, op_name = table.get(name, ("", ""))
        print(f"  {ms:7.1f}  {name:32s} {shape[:34]:34s} {op_name.split('/', 1)[-1][-70:]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
