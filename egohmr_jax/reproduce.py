"""`egohmr reproduce`: the paper's Table I (EgoPW) or Table II (ECHP) recipe in one job.

    reproduce("egopw", data_root="/data", smpl_path="SMPL_NEUTRAL.pkl",
              imagenet="resnet50-0676ba61.pth", workdir="runs/table1")

runs, each step skipped when its output is already there (a rerun resumes):

1. weak labels: ROOT/PARE/<set>/ (PARE's image-mode output, `data.pare.convert_pare`) becomes
   RUN/weak_labels.npz; ROOT/PARE/<set>.npz (an `egohmr convert-pare` output) is used as it
   is; without either the training set's own weak labels are read (EgoPW's per-sequence
   files, ECHP's shape_info/).
2. ImageNet weights: the torchvision ResNet-50 state dict becomes RUN/resnet50.npz (a file
   `egohmr convert-weights` wrote is used as it is).
3. train with the paper's config (`configs/egopw.yaml` / `echp.yaml`) in RUN/train.
4. evaluate the last checkpoint with K = eval.num_samples samples per frame on each test
   set of the table (`TEST_SETS`), per action, writing RUN/train/eval_<test set>.md/.json;
   with `image_only` also as the paper's image-only model (w = 0: the zoom branch off).
5. write RUN/table.md and RUN/table.json: the table in the paper's layout, the paper's rows
   beside this run's.

The data folder ROOT holds the datasets under their names (`DATASET_FOLDERS`), as released.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Sequence

from egohmr_jax import config, data, runs, weights
from egohmr_jax import evaluate as ev
from egohmr_jax.data.pare import convert_pare
from egohmr_jax.data.records import ACTIONS
from egohmr_jax.nets.egohmr import build_model
from egohmr_jax.reports import format_mm
from egohmr_jax.train import train

__all__ = ["DATASET_FOLDERS", "PAPER_TABLES", "TABLES", "TEST_SETS", "reproduce", "table_markdown"]

TABLES = ("egopw", "echp")
#: Dataset name -> its folder under ROOT.
DATASET_FOLDERS = {"egopw": "EgoPW", "globalegomocap": "GlobalEgoMocap",
                   "mo2cap2": "Mo2Cap2/TestSet", "echp": "ECHP"}
#: Table -> the test sets it scores: (row label, dataset, required). The paper's "EgoPW" test
#: set is GlobalEgoMocap; Mo2Cap2 is scored beside it when present (not in the paper's table).
TEST_SETS = {"egopw": (("EgoPW test (GlobalEgoMocap)", "globalegomocap", True),
                       ("Mo2Cap2 test", "mo2cap2", False)),
             "echp": (("ECHP test", "echp", True),)}
#: Where PARE's output for a training set is looked for, under ROOT.
PARE_FOLDER = "PARE"

_TABLE_II_COLUMNS = ("All", *(a.capitalize() for a in ACTIONS))
#: PA-MPJPE in mm, EgoHMR paper (Liu et al.), Table I (EgoPW) and Table II (ECHP; columns
#: All then the ten actions in `data.ACTIONS` order).
PAPER_TABLES: dict[str, dict[str, dict[str, float]]] = {
    "egopw": {name: {"All": value} for name, value in (
        ("Tome [12]", 112.0), ("Xu [13]", 102.3), ("Kolotouros [35]", 88.6),
        ("Wang [20] (more training data)", 84.2), ("w/o D_l", 88.0), ("w/o R", 90.2),
        ("w/o L_l^diff", 89.2), ("w/o L^pm", 120.4), ("Ours (paper)", 85.8))},
    "echp": {name: dict(zip(_TABLE_II_COLUMNS, values)) for name, values in (
        ("Tome [12]", (73.9, 78.4, 72.6, 79.8, 78.2, 63.9, 71.9, 73.1, 67.7, 81.1, 72.0)),
        ("Xu [13]", (71.2, 70.7, 76.8, 70.1, 69.5, 65.5, 68.1, 72.0, 65.8, 85.9, 66.0)),
        ("Kolotouros [35]", (66.8, 77.6, 75.8, 79.4, 67.8, 52.9, 63.3, 69.5, 57.3, 53.8, 58.8)),
        ("w/o D_l", (69.7, 69.3, 84.9, 79.8, 72.3, 54.6, 68.3, 70.7, 61.2, 55.3, 64.3)),
        ("w/o R", (67.5, 71.6, 81.6, 76.3, 68.5, 49.9, 68.0, 69.9, 54.9, 56.0, 61.2)),
        ("w/o L_l^diff", (68.9, 75.6, 79.8, 77.2, 68.3, 51.6, 68.2, 71.8, 56.3, 64.0, 62.2)),
        ("w/o L^pm", (149.5, 138.2, 148.0, 147.6, 156.0, 147.2, 155.4, 141.2, 149.9, 157.7, 155.3)),
        ("Ours (paper)", (66.3, 71.2, 77.7, 73.5, 70.0, 50.3, 65.0, 68.1, 56.7, 56.5, 60.4)))},
}


def _columns(table: str) -> tuple[str, ...]:
    return ("All",) if table == "egopw" else _TABLE_II_COLUMNS


def _row(report: dict, table: str) -> dict[str, float | None]:
    """One table row from an evaluation report: All and, for Table II, each action."""
    row: dict[str, float | None] = {"All": report["summary"]["pa_mpjpe_mm"]}
    for action, column in zip(ACTIONS, _TABLE_II_COLUMNS[1:]):
        if table == "echp":
            row[column] = (report.get("per_action") or {}).get(action, {}).get("pa_mpjpe_mm")
    return row


def table_markdown(table: str, rows: dict[str, dict[str, float | None]], *, notes: Sequence[str] = ()) -> str:
    """The table in the paper's layout: the paper's rows, then `rows` (label -> column -> mm)."""
    title = ("Table I: PA-MPJPE (mm) on the EgoPW test set" if table == "egopw"
             else "Table II: PA-MPJPE (mm) on ECHP, per action")
    columns = _columns(table)
    lines = [f"## {title}", "", "| Approaches | " + " | ".join(columns) + " |",
             "|---|" + "---:|" * len(columns)]
    for name, values in {**PAPER_TABLES[table], **rows}.items():
        lines.append(f"| {name} | " + " | ".join(format_mm(values.get(c)) for c in columns) + " |")
    source = "Table I" if table == "egopw" else "Table II"
    lines += ["", f"The first {len(PAPER_TABLES[table])} rows are the paper's (EgoHMR, {source}); "
              "the rows after them are this run's.", *notes]
    return "\n".join(lines) + "\n"


def _dataset_root(data_root: Path, name: str) -> Path:
    return data_root / DATASET_FOLDERS[name]


def _weak_labels(table: str, data_root: Path, workdir: Path) -> str | None:
    """ROOT/PARE/<set>.npz as it is (a `convert-pare` output made with its options, e.g. video
    mode's per-sequence names), else ROOT/PARE/<set>/ converted, else None."""
    pare = data_root / PARE_FOLDER / DATASET_FOLDERS[table]
    if pare.with_suffix(".npz").is_file():
        return os.fspath(pare.with_suffix(".npz"))
    if not pare.is_dir():
        return None
    out = workdir / "weak_labels.npz"
    if not out.is_file():
        convert_pare(os.fspath(pare), os.fspath(out))
    return os.fspath(out)


def _encoder_weights(imagenet: str | os.PathLike, workdir: Path, model_cfg) -> str:
    """A converted-weights .npz for the config's encoders: `imagenet` itself when it is one."""
    if os.fspath(imagenet).endswith(".npz"):
        try:
            weights.load_converted(imagenet, stage_sizes=model_cfg.encoder_stage_sizes,
                                   width=model_cfg.encoder_width)
            return os.fspath(imagenet)
        except weights.WeightConversionError:
            pass  # a torchvision state dict saved as .npz: converted below
    out = workdir / "resnet50.npz"
    if not out.is_file():
        weights.convert_weights(imagenet, out, stage_sizes=model_cfg.encoder_stage_sizes,
                                width=model_cfg.encoder_width)
    return os.fspath(out)


def reproduce(table: str, *, data_root, smpl_path, imagenet, workdir, overrides: Sequence[str] = (),
              image_only: bool = False, progress: bool = True) -> dict:
    """Run the recipe of the module docstring; returns {"rows", "markdown", "paths"}.

    `overrides` are `--set` strings applied to the paper's config after the paths (size
    overrides for a smoke run). Raises FileNotFoundError naming a missing input.
    """
    if table not in TABLES:
        raise ValueError(f"reproduce: unknown table {table!r}; expected one of {TABLES}")
    data_root, workdir = Path(data_root), Path(workdir)
    for what, path in (("--data", data_root), ("--smpl", Path(smpl_path)), ("--imagenet", Path(imagenet))):
        if not path.exists():
            raise FileNotFoundError(f"reproduce {table}: {what} {os.fspath(path)!r} does not exist")
    train_root = _dataset_root(data_root, table)
    if not train_root.is_dir():
        raise FileNotFoundError(f"reproduce {table}: no {DATASET_FOLDERS[table]}/ in --data "
                                f"{os.fspath(data_root)!r} (expected the training set there)")
    for label, dataset, required in TEST_SETS[table]:
        if required and not _dataset_root(data_root, dataset).is_dir():
            raise FileNotFoundError(f"reproduce {table}: no {DATASET_FOLDERS[dataset]}/ in --data "
                                    f"{os.fspath(data_root)!r} (the {label} set)")
    workdir.mkdir(parents=True, exist_ok=True)
    base = [f"data.root={train_root}", f"body.smpl_path={Path(smpl_path).resolve()}", *overrides]
    model_cfg = config.load_config(table, base).model
    weak = _weak_labels(table, data_root, workdir)
    encoder = _encoder_weights(imagenet, workdir, model_cfg)
    cfg = config.load_config(table, [*base, f"train.pretrained_encoder={Path(encoder).resolve()}",
                                     *([f"data.weak_labels={Path(weak).resolve()}"] if weak else [])])
    run_dir = workdir / "train"
    if runs.same_config(run_dir, cfg) is False:  # resuming would mix two recipes
        raise ValueError(f"reproduce {table}: {run_dir} holds a run with another config (other "
                         "--data, --smpl or --set); give another --workdir")
    train(cfg, run_dir, resume=runs.latest_step(run_dir) is not None, progress=progress)

    variables, step = runs.restore_variables(run_dir, cfg, cfg.eval.checkpoint_step)
    models = {"Ours (this run)": build_model(cfg)}
    if image_only:
        # The paper's image-only model: the zoom branch off, so w = 0 for every joint.
        models["Ours, image only (w = 0, no zoom)"] = build_model(
            dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, use_local_branch=False)))
    rows, notes, paths = {}, [], {"train": run_dir}
    for label, dataset, required in TEST_SETS[table]:
        root = _dataset_root(data_root, dataset)
        if not root.is_dir():  # only an optional one: the required ones were checked first
            notes.append(f"{label}: not scored ({DATASET_FOLDERS[dataset]}/ is not in the data folder).")
            continue
        test_cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, dataset=dataset, root=os.fspath(root)))
        source = data.make_source(test_cfg.data, "test", weak_labels=False)
        for name, model in models.items():
            report = ev.evaluate_variables(test_cfg, model, variables, source,
                                           num_samples=cfg.eval.num_samples, seed=cfg.eval.seed,
                                           max_frames=cfg.eval.max_frames, progress=progress)
            stem = f"eval_{dataset}" + ("_image_only" if model is not models["Ours (this run)"] else "")
            report = {"name": name, "split": "test", "step": int(step), "seed": cfg.eval.seed, **report}
            paths[stem] = runs.write_report(run_dir, report, stem)[0]
            rows[f"{name}: {label}" if len(TEST_SETS[table]) > 1 else name] = _row(report, table)
    notes.append(f"This run: step {step}, K = {cfg.eval.num_samples} samples per frame, "
                 f"reports in {run_dir.name}/eval_*.md.")
    markdown = table_markdown(table, rows, notes=notes)
    (workdir / "table.md").write_text(markdown)
    (workdir / "table.json").write_text(json.dumps(
        {"table": table, "paper": PAPER_TABLES[table], "this_run": rows, "step": int(step),
         "num_samples": cfg.eval.num_samples}, indent=2) + "\n")
    paths["table"] = workdir / "table.md"
    return {"rows": rows, "markdown": markdown, "paths": paths}
