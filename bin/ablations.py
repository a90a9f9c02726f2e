#!/usr/bin/env python
"""The paper's ablation study (Tables I-II, lower part) on the synthetic benchmark, over seeds.

Trains and evaluates every ablation config with each training seed through the ``egohmr``
command, then writes the table of mean and standard deviation over seeds to docs/ablations.md.
One seed cannot tell a 2 mm ablation effect from the seed's own noise; the table shows both.

    python bin/ablations.py                          # 6 configs x 3 seeds, ~45 minutes on 2 cores
    python bin/ablations.py --seeds 0 --no-write     # one seed, print only
    python bin/ablations.py --table-only             # re-make the table from finished runs
    python bin/ablations.py --jobs 2                 # two runs at a time, each on its own core

Learning curves (``--curve STEP ...``): each config trained once per seed to the largest STEP,
with a checkpoint kept at every STEP, and each of those checkpoints evaluated; the table and
picture go to docs/learning_curves.md:

    python bin/ablations.py --curve 500 1000 2000 3000 4000 5000 \
        --configs synthetic_tiny paper_diffusion_tiny --jobs 2

Runs go to ``RUNS/seed<S>/<config>`` (default runs/ablations, runs/curves with --curve); a run
whose evaluation reports exist is not repeated, an interrupted one resumes. With ``--jobs N``
the runs go N at a time, each pinned to one core and logging to RUN/ablations.log (on 2 cores,
two pinned tiny trainings ran at 3.6 steps/s each against 3.75 for one using both). The
synthetic set is rendered once into ``--data`` (default data/synthetic_tiny) unless it is
there already.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import math
import os
import queue
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from egohmr_jax.runs import read_report, report_stem  # noqa: E402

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
    "paper_diffusion_tiny": "paper's diffusion (eps, paper schedule)",
}
CURVE_LABELS = {
    "synthetic_tiny": "demo's diffusion (x0, linear to 0.5)",
}
SEEDS = (0, 1, 2)
SPLIT = "test"


def run_dir(runs: Path, seed: int, config: str) -> Path:
    return runs / f"seed{seed}" / config


#: The egohmr command of this checkout, run by the same interpreter.
EGOHMR = (sys.executable, str(ROOT / "bin" / "egohmr"))


def plan_runs(runs: Path, data: Path, configs, seeds, overrides=(), egohmr=EGOHMR,
              curve=()) -> tuple[list[list[str]], list[tuple[Path, list[list[str]]]]]:
    """(setup, chains): the command that renders the synthetic set if it is missing, and per
    unfinished seed and config its run directory and the commands to run in order: a training
    (a resume where one was started), then the evaluation (with `curve`, of every curve step's
    checkpoint not yet evaluated). ``overrides`` (KEY=VALUE) go to every new training."""
    setup = []
    if not (data / "train").is_dir():
        setup.append([*egohmr, "synth", "--config", CONFIGS[0], "--out", str(data)])
    curve = sorted(set(curve))
    if curve:
        every = math.gcd(*curve)
        # The schedules run to the last step; every curve step keeps its checkpoint.
        overrides = (f"train.num_steps={curve[-1]}", f"train.checkpoint_every={every}",
                     f"train.keep_checkpoints={curve[-1] // every}", *overrides)
    chains = []
    for seed in seeds:
        for config in configs:
            workdir = run_dir(runs, seed, config)
            missing = [s for s in curve if not (workdir / f"{report_stem(SPLIT, s)}.json").is_file()]
            if (missing == []) if curve else (workdir / f"{report_stem(SPLIT)}.json").is_file():
                continue
            if (workdir / "config.yaml").is_file():
                chain = [[*egohmr, "train", "--workdir", str(workdir), "--resume"]]
            else:
                chain = [[*egohmr, "train", "--config", config, "--workdir", str(workdir),
                          "--set", f"train.seed={seed}", "--set", f"data.root={data}",
                          *(arg for kv in overrides for arg in ("--set", kv))]]
            evaluate = [*egohmr, "evaluate", str(workdir), "--split", SPLIT]
            chain.append([*evaluate, "--step", *map(str, missing)] if curve else evaluate)
            chains.append((workdir, chain))
    return setup, chains


def plan(runs: Path, data: Path, configs, seeds, overrides=(), egohmr=EGOHMR, curve=()) -> list[list[str]]:
    """Every command still to run, in the order one job runs them (see `plan_runs`)."""
    setup, chains = plan_runs(runs, data, configs, seeds, overrides, egohmr, curve)
    return setup + [command for _, chain in chains for command in chain]


def _pinned_to(cpu: int):
    return lambda: os.sched_setaffinity(0, {cpu})


def run_chains(chains, jobs: int) -> int:
    """Run the (workdir, commands) chains, `jobs` at a time, each on its own core when jobs > 1
    (its output to RUN/ablations.log); the first non-zero exit status, after the running chains
    end (no chain starts after one failed)."""
    if jobs <= 1:
        commands = [command for _, chain in chains for command in chain]
        for i, command in enumerate(commands, 1):
            print(f"[{i}/{len(commands)}] {' '.join(command)}", flush=True)
            code = subprocess.run(command).returncode
            if code:
                print(f"ablations: exit status {code} from: {' '.join(command)}", file=sys.stderr)
                return code
        return 0
    cpus = queue.Queue()
    for cpu in sorted(os.sched_getaffinity(0))[:jobs]:
        cpus.put(cpu)
    failed = []

    def run(workdir_and_chain) -> None:
        workdir, chain = workdir_and_chain
        cpu = cpus.get()
        try:
            if failed:
                return
            workdir.mkdir(parents=True, exist_ok=True)
            with open(workdir / "ablations.log", "a") as log:
                for command in chain:
                    print(f"[cpu {cpu}] {' '.join(command)}", flush=True)
                    code = subprocess.run(command, stdout=log, stderr=subprocess.STDOUT,
                                          preexec_fn=_pinned_to(cpu)).returncode
                    if code:
                        print(f"ablations: exit status {code} from: {' '.join(command)} "
                              f"(see {workdir / 'ablations.log'})", file=sys.stderr)
                        failed.append(code)
                        return
            print(f"[cpu {cpu}] done: {workdir}", flush=True)
        finally:
            cpus.put(cpu)

    with concurrent.futures.ThreadPoolExecutor(max_workers=jobs) as pool:
        list(pool.map(run, chains))
    return failed[0] if failed else 0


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
    _save_figure(fig, path)


def _save_figure(fig, path: Path) -> None:
    import matplotlib.pyplot as plt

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


def summarize_curve(runs: Path, configs, seeds, steps) -> dict:
    """{config: {step: {"a" | "lower": [value per seed]}}} from the curve's reports.

    Raises FileNotFoundError naming the first report that is missing.
    """
    out = {}
    for config in configs:
        out[config] = {}
        for step in sorted(steps):
            per = {"a": [], "lower": []}
            for seed in seeds:
                report = read_report(run_dir(runs, seed, config) / f"{report_stem(SPLIT, step)}.json")
                per["a"].append(report["protocols"]["mean_of_samples"]["pa_mpjpe_mm"])
                per["lower"].append(report["body_parts"]["lower"]["pa_mpjpe_mm"])
            out[config][step] = per
    return out


def curve_table(curve: dict) -> str:
    """Markdown: per step, each config's PA-MPJPE (a) whole and lower body (mean ± sd over
    seeds), and each later config minus the first, paired by seed."""
    configs = list(curve)
    base = curve[configs[0]]
    head = ["step"]
    for config in configs:
        head += [f"`{config}` PA (a)", "lower"]
    for config in configs[1:]:
        head += [f"`{config}` - `{configs[0]}`, per seed", "lower, per seed"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---:|" * (1 + 2 * len(configs)) + "---|---|" * (len(configs) - 1)]
    for step in base:
        row = [str(step)]
        for config in configs:
            row += [_cell(curve[config][step]["a"]), _cell(curve[config][step]["lower"])]
        for config in configs[1:]:
            row += [_paired(curve[config][step]["a"], base[step]["a"]),
                    _paired(curve[config][step]["lower"], base[step]["lower"])]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def plot_curve(curve: dict, path: Path) -> None:
    """PA-MPJPE (a) against training steps, whole body and lower body: mean ± sd over seeds
    per config, one dot per seed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), dpi=120)
    colours = ("#468", "#b52", "#393", "#747")
    for ax, measure, title in zip(axes, ("a", "lower"), ("whole body", "lower body (8 joints)")):
        for colour, (config, points) in zip(colours, curve.items()):
            steps = list(points)
            means = [statistics.fmean(points[s][measure]) for s in steps]
            sds = [statistics.stdev(points[s][measure]) if len(points[s][measure]) > 1 else 0.0 for s in steps]
            ax.plot(steps, means, "-s", color=colour, markersize=4,
                    label=CURVE_LABELS.get(config, LABELS.get(config, config)))
            ax.fill_between(steps, [m - d for m, d in zip(means, sds)], [m + d for m, d in zip(means, sds)],
                            color=colour, alpha=0.15, linewidth=0)
            for step in steps:
                values = points[step][measure]
                ax.plot([step] * len(values), values, "o", color=colour, markersize=2.5, alpha=0.6)
        ax.set_title(title)
        ax.set_xlabel("training steps")
        ax.set_ylabel("PA-MPJPE (a), mm")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    _save_figure(fig, path)


def curve_document(curve: dict, seeds, data: Path, minutes: float | None, overrides=(),
                   image: str | None = None) -> str:
    configs = list(curve)
    steps = list(curve[configs[0]])
    took = f", {minutes:.0f} minutes of training and evaluation" if minutes else ""
    return "\n".join([
        "# Learning curves on the synthetic benchmark",
        "",
        f"`python bin/ablations.py --curve {' '.join(map(str, steps))} --configs {' '.join(configs)}`:"
        f" each config trained with seeds {', '.join(map(str, seeds))} (`train.seed`) for {steps[-1]} steps"
        f" on `{data}` (learning-rate schedule over the whole {steps[-1]} steps), its checkpoints at"
        f" steps {', '.join(map(str, steps))} evaluated with K = 10 samples per frame on the test split"
        " (subjects unseen in training; sampling seed fixed). PA-MPJPE (a) in mm on the 15 Mo2Cap2"
        " joints and on the 8 lower-body ones; mean ± standard deviation over the training seeds.",
        "",
        *([f"Overrides in every training: {', '.join(f'`{kv}`' for kv in overrides)}.", ""] if overrides else []),
        f"Machine: {cpu_name()}, {os.cpu_count()} cores{took}; {time.strftime('%Y-%m-%d', time.gmtime())}.",
        "",
        *(f"- `{c}`: {CURVE_LABELS.get(c, LABELS.get(c, c))}" for c in configs),
        "",
        curve_table(curve),
        *([f"![PA-MPJPE against training steps]({image})", ""] if image else []),
        "A point before the last step is that run's checkpoint part-way through its schedule, not"
        " the end of a shorter training. Last columns: the row's config minus the first, trained"
        " with the same seed (same initialisation and data order); negative = better than the first.",
        "",
    ])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, help="run root (default runs/ablations, runs/curves with --curve)")
    parser.add_argument("--data", type=Path, default=Path("data/synthetic_tiny"))
    parser.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS))
    parser.add_argument("--configs", nargs="+", help="the first is the reference row (default: the ablation"
                        " study; with --curve: synthetic_tiny paper_diffusion_tiny)")
    parser.add_argument("--curve", type=int, nargs="+", metavar="STEP",
                        help="learning curves: train to the largest STEP, evaluate the checkpoint at each")
    parser.add_argument("--jobs", type=int, default=1, help="runs at a time, each pinned to one core")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config key in every training (repeatable)")
    parser.add_argument("--table-only", action="store_true", help="only make the table from finished runs")
    parser.add_argument("--dry-run", action="store_true", help="print the commands still to run")
    parser.add_argument("--no-write", action="store_true", help="print the table only")
    parser.add_argument("--out", type=Path, help="document (default docs/ablations.md, docs/learning_curves.md)")
    args = parser.parse_args(argv)
    if args.curve and min(args.curve) < 1:
        parser.error(f"--curve steps must be positive, got {args.curve}")
    curve = sorted(set(args.curve or ()))
    runs = args.runs or Path("runs/curves" if curve else "runs/ablations")
    configs = args.configs or (["synthetic_tiny", "paper_diffusion_tiny"] if curve else list(CONFIGS))
    out = args.out or ROOT / "docs" / ("learning_curves.md" if curve else "ablations.md")

    setup, chains = ([], []) if args.table_only else plan_runs(runs, args.data, configs, args.seeds, args.set,
                                                              curve=curve)
    if args.dry_run:
        for command in setup + [command for _, chain in chains for command in chain]:
            print(" ".join(command))
        if not setup and not chains:
            print("nothing to run: every report is there")
        return 0
    start = time.perf_counter()
    code = run_chains([(args.data, setup)], 1) or run_chains(chains, args.jobs)
    if code:
        return code
    minutes = (time.perf_counter() - start) / 60 if setup or chains else None
    try:
        summary = summarize_curve(runs, configs, args.seeds, curve) if curve else summarize(runs, configs, args.seeds)
    except FileNotFoundError as err:
        print(f"ablations: {err}", file=sys.stderr)
        return 2
    make, draw = (curve_document, plot_curve) if curve else (document, plot)
    if args.no_write:
        print(make(summary, args.seeds, args.data, minutes, args.set))
        return 0
    image = out.parent / "images" / f"{out.stem}.png"
    draw(summary, image)
    text = make(summary, args.seeds, args.data, minutes, args.set, image=f"images/{image.name}")
    print(text)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(f"wrote {out} and {image}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
