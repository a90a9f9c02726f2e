"""The ``egohmr`` command.

    egohmr demo [--out DIR] [--fast]            synthetic set -> train -> evaluate -> mesh
    egohmr synth --config CONFIG [--out DIR]    generate a synthetic egocentric benchmark
    egohmr train --config CONFIG --workdir RUN  train (checkpoints, logs, --resume)
    egohmr evaluate RUN [--samples K]           K-sample PA-MPJPE report; --compare RUN...
    egohmr predict RUN_OR_BUNDLE INPUT... --out DIR   SMPL sequences + overlay video for footage
    egohmr export RUN BUNDLE                    a portable model (parameters, config, camera)
    egohmr reproduce {egopw,echp} --data ROOT ...   the paper's Table I / II recipe
    egohmr convert-weights IN OUT               torchvision ResNet -> Flax .npz
    egohmr convert-pare INPUT... OUT            PARE output -> weak-label .npz (ego frame)
    egohmr smpl-info PATH                       describe an SMPL model file
    egohmr config [CONFIG]                      print a resolved config (or --list them)

Every subcommand has ``--help``. Configs are names from configs/ or paths; ``--set a.b=v``
overrides any key. A user error (bad config, missing file, corrupt image, ...) prints one
line, ``egohmr COMMAND: error: ...``, and exits with status 2; set ``EGOHMR_DEBUG=1`` to see
the traceback instead. The work itself lives in the modules each ``cmd_*`` calls (the demo in
`egohmr_jax.demo`, prediction in `egohmr_jax.predict`). The parser and every ``cmd_*`` stay
one file: each subcommand is a thin argument-to-call layer, and one place lists them all
(with the shared error handling) while importing nothing heavy at module level.
"""

from __future__ import annotations

import argparse
import os
import sys
import textwrap
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from . import __version__, config, hugepages

__all__ = ["main", "build_parser", "synth_overrides_for_frames"]

# Commands import what they compute with inside their cmd_* function: most of it imports jax
# (seconds), which `egohmr config`, `--help` and the converters do not need.

#: Subcommands that compile XLA programs (the others never import jax).
_JAX_COMMANDS = ("demo", "train", "evaluate", "predict", "export", "reproduce")
#: `egohmr demo`'s default config (egohmr_jax.demo.DEMO_CONFIG; a test keeps them equal).
_DEMO_CONFIG_NAME = "synthetic_tiny"


class UsageError(ValueError):
    """A wrong combination of command-line arguments."""


def _user_errors() -> tuple[type[BaseException], ...]:
    errors: list[type[BaseException]] = [ValueError, OSError, KeyError, ImportError]
    # Only a command that imported the trainer can raise its error; do not import it here.
    trainer = sys.modules.get("egohmr_jax.train")
    if trainer is not None and hasattr(trainer, "NonFiniteLossError"):
        errors.append(trainer.NonFiniteLossError)
    return tuple(errors)


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    if isinstance(exc, KeyError) and text.startswith("'") and text.endswith("'"):
        text = f"missing key {text}"
    return text or type(exc).__name__


def _say(*parts: Any) -> None:
    print(*parts, flush=True)


# ------------------------------------------------------------------------------ config


def _load(args, *, extra: Sequence[str] = ()):
    return config.load_config(args.config, (*extra, *(args.set or ())))


# ------------------------------------------------------------------------------ synth


def synth_overrides_for_frames(cfg, frames: int) -> list[str]:
    """--frames N: N training frames; val/test keep their ratio to train (at least 1)."""
    synth = cfg.synth
    if frames < 1:
        raise UsageError(f"--frames must be at least 1, got {frames}")
    ratio = frames / max(1, synth.frames_train)
    out = [f"synth.frames_train={frames}"]
    for key in ("frames_val", "frames_test"):
        value = getattr(synth, key, None)
        if value:
            out.append(f"synth.{key}={max(1, round(value * ratio))}")
    return out


def cmd_synth(args) -> int:
    # Imported here: generating imports JAX, which `egohmr config` must not need.
    from egohmr_jax.data.synthetic import generate, write_video
    from egohmr_jax.demo import synthetic_set_matches

    cfg = _load(args)
    if args.frames is not None:
        cfg = config.override(cfg, synth_overrides_for_frames(cfg, args.frames))
    out = Path(args.out or cfg.data.root or "")
    if not str(out) or str(out) == ".":
        raise UsageError("no output directory: pass --out DIR or set data.root in the config")
    if args.video is not None and Path(args.video).suffix.lower() != ".mp4":
        raise UsageError(f"--video {args.video}: the video is written as .mp4")
    if args.video is not None and synthetic_set_matches(out, cfg):
        _say(f"{out} already holds this config's synthetic set; not generating it again")
    else:
        start = time.time()
        generate(cfg.synth, out, progress=not args.quiet)
        _say(f"synthetic set written to {out} in {time.time() - start:.0f} s "
             f"({cfg.synth.frames_train} train / {cfg.synth.frames_val} val / {cfg.synth.frames_test} test frames)")
        _say(f"train on it: egohmr train --config {args.config} --set data.root={out} --workdir runs/NAME")
    if args.video is not None:
        video = write_video(out, args.video_split, args.video, fps=args.fps, progress=not args.quiet)
        _say(f"the {args.video_split} split as a video ({args.fps:g} fps): {video}")
    return 0


# ------------------------------------------------------------------------------ train


def cmd_train(args) -> int:
    from egohmr_jax.runs import read_config
    from egohmr_jax.train import train

    extra = ["train.distributed=true"] if args.distributed else []
    if args.resume and args.config is None:
        cfg = read_config(args.workdir, [*extra, *(args.set or ())])
    else:
        if args.config is None:
            raise UsageError("--config is required (unless --resume continues a run with its saved config)")
        cfg = _load(args, extra=extra)
    summary = train(cfg, args.workdir, resume=args.resume, progress=not args.quiet)
    _print_train_summary(summary)
    return 0


def _print_train_summary(summary: dict) -> None:
    metrics = summary.get("final_metrics") or {}
    parts = [f"trained {summary.get('steps')} steps in {summary.get('seconds', 0):.0f} s"]
    if "loss" in metrics:
        parts.append(f"final loss {metrics['loss']:.4g}")
    if summary.get("val_pa_mpjpe_mm") is not None:
        parts.append(f"val PA-MPJPE {summary['val_pa_mpjpe_mm']:.1f} mm")
    if summary.get("nonfinite_total"):
        parts.append(f"{summary['nonfinite_total']} non-finite steps skipped")
    _say("; ".join(parts))
    _say(f"run directory: {summary.get('workdir')} (checkpoints, metrics.jsonl, loss_curves.png)")


# ------------------------------------------------------------------------------ evaluate


def cmd_evaluate(args) -> int:
    from egohmr_jax import evaluate as ev
    from egohmr_jax.reports import report_markdown
    from egohmr_jax.runs import read_config, report_stem

    if args.compare:
        if args.run is not None:
            raise UsageError("give either RUN or --compare RUN..., not both")
        _say(ev.compare(args.compare, split=args.split))
        return 0
    if args.run is None:
        raise UsageError("give the run directory to evaluate (or --compare RUN...)")
    overrides = list(args.set or ())
    if args.pck_threshold is not None:
        overrides.append(f"eval.pck_threshold_mm={args.pck_threshold}")
    cfg = read_config(args.run, overrides)
    if args.step:
        if args.mean_pose:
            raise UsageError("--mean-pose scores no checkpoint: give it without --step")
        for step in args.step:  # one process: the sampler compiles once for every step
            report = ev.evaluate(cfg, args.run, split=args.split, num_samples=args.samples, seed=args.seed,
                                 progress=not args.quiet, step=step)
            figures = ", ".join(f"{name} {report['summary'][key]:.1f} mm"
                                for name, key in (("PA-MPJPE", "pa_mpjpe_mm"), ("MPJPE", "mpjpe_mm"))
                                if report["summary"].get(key) is not None)
            _say(f"step {report['step']}: {figures} -> {Path(args.run) / report_stem(args.split, step)}.md")
        return 0
    report = ev.evaluate(cfg, args.run, split=args.split, num_samples=args.samples, seed=args.seed,
                         progress=not args.quiet)
    _say(report_markdown(report))
    reports = [report]
    if args.mean_pose:
        baseline = ev.mean_pose_baseline(cfg, args.run, split=args.split)
        reports.append(baseline)
        _say(ev.compare(reports, split=args.split, names=[Path(args.run).name, "mean pose baseline"]))
    _say(f"report written to {Path(args.run) / report_stem(args.split)}.md (and .json)")
    return 0


# ------------------------------------------------------------------------------ predict


def cmd_predict(args) -> int:
    from egohmr_jax.bundle import load_predictor
    from egohmr_jax.frames import collect_sequences
    from egohmr_jax.predict import model_camera, parse_formats, predict_sequence
    from egohmr_jax.remap import FrameRemap
    from egohmr_jax.smoothing import OneEuroParams

    formats = parse_formats(args.formats)
    if args.samples < 1:
        raise UsageError(f"--samples must be at least 1, got {args.samples}")
    if args.batch_size < 1:
        raise UsageError(f"--batch-size must be at least 1, got {args.batch_size}")
    sequences, problems = collect_sequences(args.inputs, every=args.every, start=args.start, end=args.end)
    if not sequences:  # every input bad: the one error line names them all
        raise FileNotFoundError("nothing to predict: " + "; ".join(problems))
    for problem in problems:
        print(f"egohmr predict: skipping {problem}", file=sys.stderr, flush=True)
    predictor = load_predictor(args.source, num_samples=args.samples, seed=args.seed, smpl_path=args.smpl,
                               overrides=list(args.set or ()))
    smooth = OneEuroParams() if args.smooth else None
    frames = skipped = 0
    for sequence in sequences:
        frame_filter = None
        if args.camera:
            frame_filter = _remap_filter(FrameRemap, args.camera, predictor.camera or model_camera(predictor.cfg))
        try:
            result = predict_sequence(predictor, sequence, args.out, formats=formats, batch_size=args.batch_size,
                                      smooth=smooth, frame_filter=frame_filter, progress=not args.quiet)
        except (OSError, ValueError) as err:  # one unreadable input does not stop the others
            print(f"egohmr predict: skipping {_one_line(err)}", file=sys.stderr, flush=True)
            problems.append(str(err))
            skipped += len(sequence.skipped)
            continue
        frames += result["frames"]
        skipped += len(result["skipped"])
        for name, reason in result["skipped"]:
            print(f"egohmr predict: skipped frame {name}: {reason}", file=sys.stderr, flush=True)
        _say(f"{sequence.source}: {result['frames']} frame(s) -> "
             + ", ".join(str(p) for p in result["paths"].values()))
    if not frames:
        raise ValueError("no frame could be read: " + "; ".join(problems))
    _say(f"{frames} frame(s) of {len(sequences)} sequence(s) written to {Path(args.out)}; "
         f"{skipped} frame(s) skipped" + (f", {len(problems)} input(s) skipped" if problems else ""))
    return 0


def _remap_filter(remap_class, calibration: str, camera):
    """frame -> the frame seen through the model's camera; the remap is built on the first
    frame (its size) and its warning, if any, printed once."""
    built: dict[str, Any] = {}

    def apply(frame):
        if "remap" not in built:
            built["remap"] = remap_class.from_files(calibration, camera, frame.shape)
            if built["remap"].warning:
                print(f"egohmr predict: warning: {built['remap'].warning}", file=sys.stderr, flush=True)
        return built["remap"].apply(frame)

    return apply


def cmd_export(args) -> int:
    from egohmr_jax.bundle import export_bundle

    bundle = export_bundle(args.run, args.bundle, step=args.step)
    _say(f"bundle written to {bundle} (parameters, config, camera, neck anchor; no optimiser state)")
    _say(f"predict with it: egohmr predict {bundle} VIDEO_OR_IMAGES --out DIR")
    return 0


# ------------------------------------------------------------------------------ reproduce


def cmd_reproduce(args) -> int:
    from egohmr_jax.reproduce import reproduce

    result = reproduce(args.table, data_root=args.data, smpl_path=args.smpl, imagenet=args.imagenet,
                       workdir=args.workdir, overrides=list(args.set or ()), image_only=args.image_only,
                       progress=not args.quiet)
    _say(result["markdown"])
    _say(f"table written to {result['paths']['table']} (and table.json)")
    return 0


# ------------------------------------------------------------------------------ tools


def cmd_convert_weights(args) -> int:
    import jax

    from egohmr_jax.weights import convert_weights, converted_layout

    variables = convert_weights(args.input, args.output)
    count = sum(getattr(leaf, "size", 0) for leaf in jax.tree.leaves(variables))
    stage_sizes, width = converted_layout(args.output)
    _say(f"wrote {args.output}: ResNet stage_sizes {list(stage_sizes)}, width {width}; "
         f"{count:,} numbers ({', '.join(sorted(variables))})")
    return 0


def _rotation_arg(text: str, option: str) -> np.ndarray:
    values = [float(v) for v in text.replace(",", " ").split()]
    if len(values) != 9:
        raise UsageError(f"{option} needs 9 numbers (a row-major 3x3 rotation), got {len(values)}")
    return np.asarray(values, dtype=np.float64).reshape(3, 3)


def cmd_convert_pare(args) -> int:
    from egohmr_jax.data.pare import PareView, convert_pare

    kwargs = {}
    if args.exo_to_ego is not None and args.ego_poses is not None:
        raise UsageError("give --exo-to-ego or --ego-poses, not both")
    if args.exo_to_ego is not None:
        kwargs["exo_to_ego"] = _rotation_arg(args.exo_to_ego, "--exo-to-ego")
    if args.ego_poses is not None:
        kwargs["ego_poses"] = args.ego_poses
    if args.track is not None:
        kwargs["track"] = int(args.track) if args.track.lstrip("-").isdigit() else args.track
    second_options = (args.second_exo_to_ego, args.second_ego_poses, args.second_frame_offset)
    if args.second_view is None and any(o is not None for o in second_options):
        raise UsageError("--second-exo-to-ego / --second-ego-poses / --second-frame-offset need "
                         "--second-view")
    if args.second_view is not None:
        if args.second_exo_to_ego is not None and args.second_ego_poses is not None:
            raise UsageError("give --second-exo-to-ego or --second-ego-poses, not both")
        kwargs["second_view"] = PareView(
            list(args.second_view),
            exo_to_ego=(None if args.second_exo_to_ego is None
                        else _rotation_arg(args.second_exo_to_ego, "--second-exo-to-ego")),
            ego_poses=args.second_ego_poses,
            frame_offset=(args.frame_offset if args.second_frame_offset is None
                          else args.second_frame_offset))
    inputs = args.input[0] if len(args.input) == 1 else list(args.input)
    result = convert_pare(inputs, args.output, frame_name_format=args.frame_name_format,
                          name_prefix=args.name_prefix, frame_offset=args.frame_offset, **kwargs)
    views = " (two exocentric views fused)" if args.second_view is not None else ""
    _say(f"wrote {args.output}: {len(result)} frames{views}")
    return 0


def cmd_smpl_info(args) -> int:
    from egohmr_jax.smpl.io import smpl_info

    _say(smpl_info(args.path))
    return 0


def cmd_config(args) -> int:
    if args.list:
        for name in config.available_configs():
            first = _config_summary(config.config_dir() / f"{name}.yaml")
            _say(f"{name:30s} {first}")
        return 0
    cfg = config.load_config(args.name, args.set or (), check=not args.no_check)
    _say(config.config_text(cfg).rstrip())
    return 0


def _config_summary(path: Path) -> str:
    """The first comment line of a config file: its one-line description."""
    try:
        for line in path.read_text().splitlines():
            if line.startswith("#"):
                return line.lstrip("# ").strip()
    except OSError:
        pass
    return ""


# ------------------------------------------------------------------------------ demo


def cmd_demo(args) -> int:
    from egohmr_jax.demo import run_demo

    run_demo(args.out, config=args.config, overrides=args.set or (), fast=args.fast,
             progress=not args.quiet, say=_say)
    return 0


# ------------------------------------------------------------------------------ parser


class _Formatter(argparse.RawDescriptionHelpFormatter):
    def __init__(self, prog):
        super().__init__(prog, max_help_position=32)


def _add_config_args(parser, *, required: bool = False, help_config: str | None = None) -> None:
    parser.add_argument(
        "--config", "-c", required=required, metavar="CONFIG",
        help=help_config or "config name in configs/ (e.g. synthetic_tiny) or a YAML path")
    parser.add_argument(
        "--set", "-s", action="append", default=[], metavar="KEY=VALUE",
        help="override a config key, YAML-typed (repeatable), e.g. --set train.num_steps=500")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="egohmr", formatter_class=_Formatter,
        description="EgoHMR in JAX: egocentric human mesh recovery from one fisheye frame.",
        epilog=textwrap.dedent("""\
            Start with `egohmr demo`: synthetic data, training, evaluation and a mesh.
            Errors print one line and exit 2; EGOHMR_DEBUG=1 shows the traceback.
            On Linux the commands that run JAX restart once with transparent huge pages
            for XLA's buffers (egohmr_jax.hugepages); EGOHMR_HUGEPAGES=0 turns that off."""))
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("demo", formatter_class=_Formatter, help="the whole pipeline on synthetic data",
                       description=textwrap.dedent("""\
        Generate a small synthetic egocentric set, train EgoHMR (synthetic_tiny) and a direct-
        regression baseline with the same budget, evaluate both with K = 10 samples per frame
        beside the mean-pose baseline, print the PA-MPJPE table and write a mesh and an
        overlay for a test frame. Rerunning with the same --out reuses what is done."""))
    p.add_argument("--out", "-o", default="runs/demo", metavar="DIR", help="output folder (default: runs/demo)")
    p.add_argument("--fast", action="store_true",
                   help="tiny frames and 3 steps: a smoke test of every stage (numbers meaningless)")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bars")
    _add_config_args(p, help_config=f"config to train (default: {_DEMO_CONFIG_NAME})")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("synth", formatter_class=_Formatter, help="generate a synthetic egocentric benchmark",
                       description="Render a synthetic egocentric fisheye set (frames, ground truth, noisy weak labels).")
    _add_config_args(p, required=True)
    p.add_argument("--out", "-o", metavar="DIR", help="output folder (default: the config's data.root)")
    p.add_argument("--frames", type=int, metavar="N", help="training frames (val/test scale along)")
    p.add_argument("--video", metavar="OUT.mp4",
                   help="also write a split's frames as a video (the set is generated only if needed)")
    p.add_argument("--video-split", default="test", choices=("train", "val", "test"),
                   help="the split --video writes (default: test)")
    p.add_argument("--fps", type=float, default=10.0, help="frames per second of --video (default: 10)")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_synth)

    p = sub.add_parser("train", formatter_class=_Formatter, help="train a model",
                       description=textwrap.dedent("""\
        Train EgoHMR (or an ablation / baseline) per CONFIG in the run directory RUN: checkpoints
        (orbax, keep N), metrics.jsonl, TensorBoard events, loss_curves.png, config.yaml."""))
    _add_config_args(p)
    p.add_argument("--workdir", "-w", required=True, metavar="RUN", help="run directory")
    p.add_argument("--resume", action="store_true",
                   help="continue exactly from the latest checkpoint (uses RUN/config.yaml without --config)")
    p.add_argument("--distributed", action="store_true",
                   help="multi-host: call jax.distributed.initialize() first")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("evaluate", formatter_class=_Formatter, help="K-sample PA-MPJPE evaluation",
                       description=textwrap.dedent("""\
        Evaluate a run's latest checkpoint as the paper does: K samples per frame, PA-MPJPE and
        MPJPE in mm (mean over samples, error of the sample mean, best of K), 3D PCK, per action,
        per joint, lower and upper body, per joint by visibility (where the dataset records it)
        and whether the samples' spread predicts the error. Writes RUN/eval_SPLIT.md and .json.
        --compare prints several evaluated runs side by side (the ablation table)."""))
    p.add_argument("run", nargs="?", metavar="RUN", help="run directory to evaluate")
    p.add_argument("--compare", nargs="+", metavar="RUN", help="print evaluated runs side by side")
    p.add_argument("--split", default="test", help="split role or name (default: test)")
    p.add_argument("--samples", "-k", type=int, metavar="K", help="samples per frame (default: eval.num_samples)")
    p.add_argument("--seed", type=int, help="seed of the sample keys (default: eval.seed)")
    p.add_argument("--step", type=int, nargs="+", metavar="STEP",
                   help="evaluate these checkpoints instead of the newest, each to RUN/eval_SPLIT_stepSTEP.md")
    p.add_argument("--mean-pose", action="store_true", help="also score the mean-pose baseline")
    p.add_argument("--pck-threshold", type=float, metavar="MM",
                   help="3D PCK threshold in mm after PA alignment (default: eval.pck_threshold_mm, 150)")
    p.add_argument("--set", "-s", action="append", default=[], metavar="KEY=VALUE",
                   help="override a key of the run's config (e.g. eval.feet=toes)")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("predict", formatter_class=_Formatter, help="SMPL sequences and overlays for your footage",
                       description=textwrap.dedent("""\
        Run a trained model (a run directory or a bundle from `egohmr export`) on videos, image
        folders, globs and image files. Each video, folder or glob is one sequence (loose image
        files form one more), written to OUT/NAME/: predictions.npz (rotations, axis-angle,
        betas, joints in the camera frame, the K samples' joints and spread), amass.npz (the
        AMASS layout SMPL's Blender add-on imports) and overlay.mp4; --formats adds per-frame
        meshes (obj, ply, glb), joints JSON and overlay PNGs. docs/outputs.md lists every key.
        An unreadable input is skipped with one line naming it; the others still run."""))
    p.add_argument("source", metavar="RUN_OR_BUNDLE", help="a training run directory or an exported bundle")
    p.add_argument("inputs", nargs="+", metavar="INPUT",
                   help="videos (.mp4 .avi .mov ...), folders of images, globs ('shots/*.png') or image files")
    p.add_argument("--out", "-o", required=True, metavar="DIR", help="output folder (one subfolder per sequence)")
    p.add_argument("--formats", default="npz,amass,mp4", metavar="LIST",
                   help="comma-separated, of npz,amass,mp4,png,obj,ply,glb,json (default npz,amass,mp4)")
    p.add_argument("--batch-size", "-b", type=int, default=8, metavar="B", help="frames per network call (default 8)")
    p.add_argument("--every", type=int, default=1, metavar="N", help="use every N-th frame (default 1)")
    p.add_argument("--start", type=int, default=0, metavar="I", help="first frame of each sequence, 0-based")
    p.add_argument("--end", type=int, metavar="I", help="stop before this frame of each sequence")
    p.add_argument("--samples", "-k", type=int, default=1, metavar="K", help="pose samples per frame (default 1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sample keys")
    p.add_argument("--smooth", action="store_true",
                   help="one-euro filter the joints and poses over time (off by default)")
    p.add_argument("--smpl", metavar="PATH", help="your SMPL model file for the meshes (default: the model's body)")
    p.add_argument("--camera", metavar="JSON",
                   help="your footage's fisheye calibration: frames are remapped into the model's camera")
    p.add_argument("--set", "-s", action="append", default=[], metavar="KEY=VALUE",
                   help="override a key of the model's config")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_predict)

    p = sub.add_parser("export", formatter_class=_Formatter, help="a trained run -> a portable model bundle",
                       description=textwrap.dedent("""\
        Write the parameters of RUN's newest checkpoint (or --step), its config without machine
        paths, the model's camera, the mean betas and the neck anchor into the folder BUNDLE:
        no optimiser state, no absolute paths. `egohmr predict BUNDLE ...` and
        egohmr_jax.load_predictor(BUNDLE) load it on any machine."""))
    p.add_argument("run", metavar="RUN", help="a training run directory")
    p.add_argument("bundle", metavar="BUNDLE", help="output folder")
    p.add_argument("--step", type=int, help="checkpoint step (default: the newest readable one)")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("reproduce", formatter_class=_Formatter, help="the paper's Table I or II recipe",
                       description=textwrap.dedent("""\
        The whole recipe of the paper's Table I (egopw) or Table II (echp): PARE weak labels
        (ROOT/PARE/EgoPW or ROOT/PARE/ECHP, if present), ImageNet weights, training with the
        paper's config, K-sample evaluation per action on the table's test sets, and the table
        in the paper's layout beside the paper's numbers (RUN/table.md, .json). ROOT holds
        EgoPW/, GlobalEgoMocap/ and optionally Mo2Cap2/TestSet/ (egopw), or ECHP/ (echp).
        A rerun resumes. An accelerator job: docs/reproduce.md gives its duration and memory."""))
    p.add_argument("table", choices=("egopw", "echp"), help="egopw: Table I; echp: Table II")
    p.add_argument("--data", required=True, metavar="ROOT", help="folder holding the datasets")
    p.add_argument("--smpl", required=True, metavar="PKL", help="SMPL model file (SMPL_NEUTRAL.pkl)")
    p.add_argument("--imagenet", required=True, metavar="WEIGHTS",
                   help="torchvision ResNet-50 state dict (.pth, .safetensors, .npz) or a converted .npz")
    p.add_argument("--workdir", "-w", required=True, metavar="RUN", help="output folder")
    p.add_argument("--image-only", action="store_true",
                   help="also score the image-only model (the paper's w = 0: no zoom branch)")
    p.add_argument("--set", "-s", action="append", default=[], metavar="KEY=VALUE",
                   help="override a key of the paper's config (e.g. train.num_steps=100 for a smoke run)")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser("convert-weights", formatter_class=_Formatter,
                       help="torchvision ResNet weights -> Flax .npz",
                       description="Convert a torchvision ResNet state dict (.pth, .safetensors or .npz; "
                                   "ResNet-50, or -101 / -152 with model.encoder_stage_sizes to match, "
                                   "the depth read from the file) into the .npz of Flax variables the "
                                   "encoders load.")
    p.add_argument("input", metavar="IN", help="torchvision state dict file")
    p.add_argument("output", metavar="OUT", help="output .npz")
    p.set_defaults(func=cmd_convert_weights)

    p = sub.add_parser("convert-pare", formatter_class=_Formatter, help="PARE output -> weak-label .npz",
                       description="Convert PARE predictions (a video-mode pickle or a folder of image-mode "
                                   "pickles) into egohmr's weak-label .npz (pose 24x3x3, betas 10), with the "
                                   "global orientation moved from the exocentric camera's frame to the "
                                   "egocentric one (a fixed rotation or per-frame ego-camera poses), the two "
                                   "cameras' frame numbers aligned, and optionally a second exocentric view "
                                   "fused in (egohmr_jax/data/pare.py).")
    p.add_argument("input", nargs="+", metavar="INPUT",
                   help="PARE output pickle(s) or folder(s) of per-image pickles (concatenated)")
    p.add_argument("output", metavar="OUT", help="output .npz")
    p.add_argument("--exo-to-ego", metavar="R",
                   help="fixed 3x3 rotation (9 numbers, row-major): R_ego = R @ R_exo")
    p.add_argument("--ego-poses", metavar="FILE",
                   help="per-frame ego-camera orientation in the exocentric camera's frame: .npz with "
                        "rotation (N, 3, 3) and optional frame_names (N,) (else row i = ego frame i); "
                        "R_ego = rotation^T @ R_exo")
    p.add_argument("--frame-offset", type=int, default=0, metavar="N",
                   help="ego frame number = exo frame number + N (video mode: PARE frame_ids; image "
                        "mode: the number an image name ends with)")
    p.add_argument("--second-view", nargs="+", metavar="INPUT",
                   help="a second exocentric camera's PARE output, fused with the first per frame "
                        "(rotations averaged on SO(3), betas averaged)")
    p.add_argument("--second-exo-to-ego", metavar="R", help="--exo-to-ego of the second view")
    p.add_argument("--second-ego-poses", metavar="FILE", help="--ego-poses of the second view")
    p.add_argument("--second-frame-offset", type=int, metavar="N",
                   help="--frame-offset of the second view (default: --frame-offset)")
    p.add_argument("--frame-name-format", default="{:06d}",
                   help="video mode: frame id -> frame name (default {:06d})")
    p.add_argument("--name-prefix", default="", help="folder prepended to every frame name (identity/seq)")
    p.add_argument("--track", help="video mode: the track id to use (default: the longest track)")
    p.set_defaults(func=cmd_convert_pare)

    p = sub.add_parser("smpl-info", formatter_class=_Formatter, help="describe an SMPL model file",
                       description="Load an SMPL model file (.pkl or .npz) and print what it holds.")
    p.add_argument("path", metavar="PATH", help="SMPL model file")
    p.set_defaults(func=cmd_smpl_info)

    p = sub.add_parser("config", formatter_class=_Formatter, help="print a resolved config",
                       description="Print CONFIG with its bases and --set overrides resolved, or --list the shipped ones.")
    p.add_argument("name", nargs="?", metavar="CONFIG", help="config name or path (default: the schema defaults)")
    p.add_argument("--list", action="store_true", help="list the configs in configs/")
    p.add_argument("--no-check", action="store_true", help="skip the cross-section checks (paths may be unset)")
    p.add_argument("--set", "-s", action="append", default=[], metavar="KEY=VALUE", help="override a key")
    p.set_defaults(func=cmd_config)
    return parser


def _enable_compilation_cache() -> None:
    """Keep compiled XLA programs on disk so that a rerun skips the compile (minutes on a
    small CPU). EGOHMR_COMPILATION_CACHE=DIR picks the folder, =off disables it."""
    setting = os.environ.get("EGOHMR_COMPILATION_CACHE", "")
    if setting.lower() in ("off", "0", "false", "no"):
        return
    folder = Path(setting).expanduser() if setting else Path.home() / ".cache" / "egohmr-jax" / "xla"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        import jax  # here: only the commands that compute import jax

        jax.config.update("jax_compilation_cache_dir", str(folder))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 2.0)
    except (OSError, AttributeError, ValueError):
        pass  # a read-only home or an older jax: compile as usual


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``egohmr`` command; returns the exit status (0 ok, 2 user error)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    debug = os.environ.get("EGOHMR_DEBUG", "") not in ("", "0")
    if args.command in _JAX_COMMANDS:
        if argv is None:  # the process's own command line: restart it with huge pages
            hugepages.restart_with_hugepages()
        _enable_compilation_cache()
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        if debug:
            raise
        print("egohmr: interrupted", file=sys.stderr)
        return 130
    except _user_errors() as exc:
        if debug:
            raise
        print(f"egohmr {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
