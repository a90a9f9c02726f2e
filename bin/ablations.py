#!/usr/bin/env python
"""The paper's ablation study (Tables I-II, lower part) on the synthetic benchmark, over seeds.

Trains and evaluates every ablation config with each training seed through the ``egohmr``
command, then writes the table of mean and standard deviation over seeds to docs/ablations.md.
One seed cannot tell a 2 mm ablation effect from the seed's own noise; the table shows both.

    python bin/ablations.py                          # 6 configs x 3 seeds, ~45 minutes on 2 cores
    python bin/ablations.py --seeds 0 --no-write     # one seed, print only
    python bin/ablations.py --table-only             # re-make the table from finished runs

Runs go to ``RUNS/seed<S>/<config>`` (default runs/ablations); a run whose evaluation report
exists is not repeated, an interrupted one resumes. The synthetic set is rendered once into
``--data`` (default data/synthetic_tiny) unless it is there already.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from egohmr_jax.runs import read_report  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _benchlib import cpu_name  # noqa: E402

#: The full model first: every other row is compared with it.
CONFIGS = (
    "synthetic_tiny",
    "ablation_no_local",
    "ablation_no_reweight",
    "ablation_no_local_diffusion",
    "ablation_no_param_loss",
    "baseline_regression",
)
LABELS = {
    "synthetic_tiny": "EgoHMR (full)",
    "ablation_no_local": "w/o D_l (no zoom branch)",
    "ablation_no_reweight": "w/o R (fixed w = 0.5)",
    "ablation_no_local_diffusion": "w/o L_l^diff",
    "ablation_no_param_loss": "w/o L^pm",
    "baseline_regression": "direct regression",
}
SEEDS = (0, 1, 2)
SPLIT = "test"


def run_dir(runs: Path, seed: int, config: str) -> Path:
    return runs / f"seed{seed}" / config


#: The egohmr command of this checkout, run by the same interpreter.
EGOHMR = (sys.executable, str(ROOT / "bin" / "egohmr"))


def plan(runs: Path, data: Path, configs, seeds, overrides=(), egohmr=EGOHMR) -> list[list[str]]:
    """The commands still to run, in order: the synthetic set if missing, then per seed and
    config a training (a resume where one was started) and an evaluation. ``overrides``
    (KEY=VALUE) go to every new training."""
    commands = []
    if not (data / "train").is_dir():
        commands.append([*egohmr, "synth", "--config", CONFIGS[0], "--out", str(data)])
    for seed in seeds:
        for config in configs:
            workdir = run_dir(runs, seed, config)
            if (workdir / f"eval_{SPLIT}.json").is_file():
                continue
            if (workdir / "config.yaml").is_file():
                commands.append([*egohmr, "train", "--workdir", str(workdir), "--resume"])
            else:
                commands.append([*egohmr, "train", "--config", config, "--workdir", str(workdir),
                                 "--set", f"train.seed={seed}", "--set", f"data.root={data}",
                                 *(arg for kv in overrides for arg in ("--set", kv))])
            commands.append([*egohmr, "evaluate", str(workdir), "--split", SPLIT])
    return commands


def _cell(values: list) -> str:
    """'mean ± sample standard deviation', the value alone for one seed, '-' if any is missing."""
    if any(v is None for v in values):
        return "-"
    mean = statistics.fmean(values)
    return f"{mean:.1f} ± {statistics.stdev(values):.1f}" if len(values) > 1 else f"{mean:.1f}"


def summarize(runs: Path, configs, seeds) -> dict:
    """{config: {measure: [value per seed]}} from the runs' evaluation reports.

    Raises FileNotFoundError naming the first report that is missing.
    """
    out = {}
    for config in configs:
        per = {"a": [], "b": [], "c": [], "lower": [], "mpjpe": [], "spread": [], "step": [], "samples": []}
        for seed in seeds:
            report = read_report(run_dir(runs, seed, config), SPLIT)
            prot = report["protocols"]
            per["a"].append(prot["mean_of_samples"]["pa_mpjpe_mm"])
            per["b"].append(prot["sample_mean"]["pa_mpjpe_mm"])
            per["c"].append(prot["best_of_k"]["pa_mpjpe_mm"])
            # Reports made before evaluation split the body have no lower-body figure.
            per["lower"].append(report.get("body_parts", {}).get("lower", {}).get("pa_mpjpe_mm"))
            per["mpjpe"].append(report["summary"]["mpjpe_mm"])
            per["spread"].append(report["summary"]["spread_mm"])
            per["step"].append(report["step"])
            per["samples"].append(report["num_samples"])
            per["frames"] = report["num_frames"]
        out[config] = per
    return out


def _paired(values: list, reference: list) -> str:
    """Mean and per-seed differences from the reference row (the seeds pair the runs)."""
    if any(v is None for v in values + reference):
        return "-"
    diffs = [x - y for x, y in zip(values, reference)]
    return f"{statistics.fmean(diffs):+.1f} ({', '.join(f'{d:+.1f}' for d in diffs)})"


def table(summary: dict) -> str:
    """Markdown: mean ± standard deviation over seeds, and each row's change of PA-MPJPE (a)
    from the full model with the per-seed differences (the seeds pair the runs' data order)."""
    configs = list(summary)
    base = summary[configs[0]]
    lines = [
        "| run | config | PA-MPJPE (a) | (b) | (c) | PA lower body (a) | MPJPE (a) | spread"
        " | (a) - full, per seed | lower (a) - full, per seed |",
        "|---|---|---:|---:|---:|---:|---:|---:|---|---|",
    ]
    for config in configs:
        s = summary[config]
        first = config == configs[0]
        lines.append(
            f"| {LABELS.get(config, config)} | `{config}` | {_cell(s['a'])} | {_cell(s['b'])} |"
            f" {_cell(s['c'])} | {_cell(s['lower'])} | {_cell(s['mpjpe'])} | {_cell(s['spread'])} |"
            f" {'' if first else _paired(s['a'], base['a'])} | {'' if first else _paired(s['lower'], base['lower'])} |"
        )
    return "\n".join(lines) + "\n"


def plot(summary: dict, path: Path) -> None:
    """PA-MPJPE (a) per config: each seed as a dot, the mean ± sd as a bar. Rows far above the
    full model (over 1.5x) are drawn at the right edge with their mean written, so that the
    few-mm differences of the others stay readable."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    configs = list(summary)
    full = statistics.fmean(summary[configs[0]]["a"])
    near = [v for c in configs for v in summary[c]["a"] if v <= 1.5 * full]
    low, high = min(near), max(near)
    pad = max(1.0, 0.15 * (high - low))
    left, right = low - pad, high + 3 * pad
    fig, ax = plt.subplots(figsize=(7, 0.45 * len(configs) + 1.2), dpi=120)
    ax.axvline(full, color="#468", linewidth=0.8, linestyle="--")
    for row, config in enumerate(configs):
        values = summary[config]["a"]
        mean = statistics.fmean(values)
        sd = statistics.stdev(values) if len(values) > 1 else 0.0
        if mean > right:
            ax.annotate(f"{mean:.0f} ± {sd:.0f} →", (right - 0.2 * pad, row), ha="right", va="center", color="#a33")
            continue
        ax.errorbar(mean, row, xerr=sd, fmt="s", color="#468", capsize=4, markersize=6)
        ax.plot(values, [row] * len(values), "o", color="black", markersize=3, alpha=0.6)
    ax.set_xlim(left, right)
    ax.set_yticks(range(len(configs)), [LABELS.get(c, c) for c in configs])
    ax.invert_yaxis()
    ax.set_xlabel("PA-MPJPE (a), mm: mean ± sd over seeds; dots: one per seed")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def document(summary: dict, seeds, data: Path, minutes: float | None, overrides=(),
             image: str | None = None) -> str:
    first = next(iter(summary.values()))
    steps = sorted(set(first["step"]))
    took = f", {minutes:.0f} minutes of training and evaluation" if minutes else ""
    return "\n".join([
        "# Ablations on the synthetic benchmark",
        "",
        f"`python bin/ablations.py`: each config of the paper's ablation study trained with seeds"
        f" {', '.join(map(str, seeds))} (`train.seed`: initialisation and data order) on the synthetic set"
        f" `{data}` (`egohmr synth --config synthetic_tiny`), {steps[0] if len(steps) == 1 else steps} steps each, then"
        f" evaluated with K = {first['samples'][0]} samples per frame on its {first['frames']} test frames"
        f" (subjects unseen in training; sampling seed fixed). PA-MPJPE and MPJPE in mm on the 15 Mo2Cap2 joints;"
        f" mean ± standard deviation over the training seeds.",
        "",
        *([f"Overrides in every training: {', '.join(f'`{kv}`' for kv in overrides)}.", ""] if overrides else []),
        f"Machine: {cpu_name()}, {os.cpu_count()} cores{took}; {time.strftime('%Y-%m-%d', time.gmtime())}.",
        "",
        table(summary),
        *([f"![PA-MPJPE per ablation]({image})", ""] if image else []),
        "(a) mean over the K samples (the paper's protocol), (b) the per-joint mean of the samples,"
        " (c) best of K. PA lower body: the 8 Mo2Cap2 joints of the blended lower body (hips, knees,"
        " ankles, feet) after the whole-body alignment. Last columns: PA-MPJPE (a), whole body and lower"
        " body, of the row minus that of the full model trained with the same seed, mean and per seed;"
        " positive = worse than the full model.",
        "",
        "These are CPU-budget runs of the small demo model (`synthetic_tiny`, x0 prediction), not"
        " the paper's setting: read a difference as real only where it exceeds the seed-to-seed"
        " spread of the rows it compares. The paper's own ablations (Table I, EgoPW) are on real"
        " data with the paper-size model.",
        "",
    ])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, default=Path("runs/ablations"))
    parser.add_argument("--data", type=Path, default=Path("data/synthetic_tiny"))
    parser.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS))
    parser.add_argument("--configs", nargs="+", default=list(CONFIGS),
                        help="the first is the reference row")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config key in every training (repeatable)")
    parser.add_argument("--table-only", action="store_true", help="only make the table from finished runs")
    parser.add_argument("--dry-run", action="store_true", help="print the commands still to run")
    parser.add_argument("--no-write", action="store_true", help="print the table only")
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "ablations.md")
    args = parser.parse_args(argv)

    commands = [] if args.table_only else plan(args.runs, args.data, args.configs, args.seeds, args.set)
    if args.dry_run:
        for command in commands:
            print(" ".join(command))
        if not commands:
            print("nothing to run: every report is there")
        return 0
    start = time.perf_counter()
    for i, command in enumerate(commands, 1):
        print(f"[{i}/{len(commands)}] {' '.join(command)}", flush=True)
        code = subprocess.run(command).returncode
        if code:
            print(f"ablations: exit status {code} from: {' '.join(command)}", file=sys.stderr)
            return code
    minutes = (time.perf_counter() - start) / 60 if commands else None
    try:
        summary = summarize(args.runs, args.configs, args.seeds)
    except FileNotFoundError as err:
        print(f"ablations: {err}", file=sys.stderr)
        return 2
    if args.no_write:
        print(document(summary, args.seeds, args.data, minutes, args.set))
        return 0
    image = args.out.parent / "images" / f"{args.out.stem}.png"
    plot(summary, image)
    text = document(summary, args.seeds, args.data, minutes, args.set, image=f"images/{image.name}")
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(f"wrote {args.out} and {image}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
