"""The README's "Training on real data" block runs as written, on format-faithful stand-ins.

The block is parsed out of README.md; each command runs through `egohmr_jax.cli.main` in a
scratch folder (so its relative paths, `data/`, `runs/`, `out/`, are used as printed). Only
the licensed inputs are replaced by the stand-ins of `recipe_stand_ins` (tests/conftest.py),
and only size overrides are added (tiny denoisers, bottleneck-ResNet encoders of one block per
stage as deep as the ImageNet stand-in, 64 px frames, 2 steps, 2 samples).
"""

import json
import re
import shlex
from pathlib import Path

import numpy as np
import pytest
from conftest import RECIPE_ENCODER

from egohmr_jax import cli, weights
from egohmr_jax.config import DataConfig
from egohmr_jax.data import make_source
from egohmr_jax.data import weak_labels as wl

pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("persistent_xla_cache")]

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"

#: Sizes only: every other setting is the paper's (configs/egopw.yaml).
TRAIN_SIZES = (f"model.encoder_stage_sizes={list(RECIPE_ENCODER['stage_sizes'])}",
               f"model.encoder_width={RECIPE_ENCODER['width']}",
               "model.pose_proj=16", "model.feature_proj=32", "model.time_embed=16",
               "model.time_hidden=16", "model.time_proj=16", "model.denoiser_width=64",
               "model.num_stages=1", "model.head_hidden=32", "data.image_size=64",
               "data.zoom_size=16", "data.worker_count=0", "train.num_steps=2",
               "train.batch_size=2", "eval.batch_size=4")
EVAL_SIZES = ("eval.num_samples=2", "eval.max_frames=4")
PREDICT_SIZES = ("--samples", "2")


def recipe_commands(readme_text: str, heading: str = "## Training on real data") -> list[list[list[str]]]:
    """The `egohmr` commands of each bash block of the section `heading` (block -> commands),
    continuation lines joined, comments dropped, each split as a shell would."""
    section = readme_text[readme_text.index(heading):]
    section = section[: section.find("\n## ", 1)] if "\n## " in section[1:] else section
    blocks = []
    for block in re.findall(r"```bash\n(.*?)```", section, re.S):
        lines = [line for line in block.splitlines() if not line.lstrip().startswith("#")]
        commands = [shlex.split(c) for c in "\n".join(lines).replace("\\\n", " ").splitlines() if c.strip()]
        assert all(c[0] == "egohmr" for c in commands), commands
        blocks.append([c[1:] for c in commands])
    assert blocks, f"README: no bash block under {heading!r}"
    return blocks


def substitute(argv: list[str], paths: dict[str, str]) -> list[str]:
    """Each licensed path of the README (a whole argument, or the value of KEY=PATH) replaced."""
    out = []
    for arg in argv:
        key, eq, value = arg.rpartition("=")
        if eq and value in paths:
            arg = f"{key}={paths[value]}"
        out.append(paths.get(arg, arg))
    return out


def test_recipe_parser_reads_continuations_and_substitutes_values():
    text = ("## Training on real data\n```bash\n# c\negohmr train --x a \\\n    --set data.root=/d\n```\n"
            "text\n```bash\negohmr evaluate r\n```\n## Next\n```bash\negohmr demo\n```\n")
    [[argv], [evaluate]] = recipe_commands(text)
    assert evaluate == ["evaluate", "r"]
    assert substitute(argv, {"/d": "/tmp/d", "a": "b"}) == ["train", "--x", "b", "--set", "data.root=/tmp/d"]


def _run(argv, paths, capsys):
    """One README command with the stand-ins' paths and the size overrides -> its stdout."""
    argv = substitute(argv, paths)
    if argv[0] == "train":
        argv += [f"--set={s}" for s in TRAIN_SIZES] + ["--quiet"]
    elif argv[0] == "evaluate":
        argv += [f"--set={s}" for s in EVAL_SIZES] + ["--quiet"]
    elif argv[0] == "predict":
        argv += [*PREDICT_SIZES, "--quiet"]
    code = cli.main(argv)
    captured = capsys.readouterr()
    assert code == 0, f"egohmr {' '.join(argv)}\n{captured.err}"
    return captured.out


def test_readme_real_data_recipe_runs_as_written(recipe_stand_ins, echp_vicon_tree, tmp_path,
                                                 monkeypatch, capsys):
    stand_ins = recipe_stand_ins
    paths = {"pare_output/": str(stand_ins["pare"]),
             "resnet50-0676ba61.pth": str(stand_ins["imagenet"]),
             "/data/EgoPW": str(stand_ins["egopw"]),
             "/data/GlobalEgoMocap": str(stand_ins["globalegomocap"]),
             "/data/Mo2Cap2/TestSet": str(stand_ins["mo2cap2"]),
             "/data/ECHP": str(echp_vicon_tree),
             "SMPL_NEUTRAL.pkl": str(stand_ins["smpl"]),
             "frames/": str(stand_ins["frames"]),
             "fisheye.calibration.json": str(REPO / "docs" / "calibrations" / "ocam_egopw.json")}
    egopw, echp = recipe_commands(README.read_text())
    assert [c[0] for c in egopw] == ["convert-pare", "convert-weights", "train", "evaluate",
                                     "evaluate", "predict"]
    assert [c[0] for c in echp] == ["train", "evaluate"]
    named = {p for c in egopw + echp for p in paths if any(p in a for a in c)}
    assert named == set(paths), f"README no longer names {set(paths) - named}; update this test"
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("EGOHMR_COMPILATION_CACHE", "off")  # the test's own XLA cache is on
    evaluated = {}
    for argv in egopw:
        out = _run(argv, paths, capsys)
        if argv[0] == "evaluate":
            dataset = next(a.split("=", 1)[1] for a in argv if a.startswith("data.dataset="))
            evaluated[dataset] = json.loads((tmp_path / "runs/egopw/eval_test.json").read_text())
            assert "PA-MPJPE" in out

    with np.load(tmp_path / "data/egopw_weak.npz") as weak:  # step 1: one label per frame
        assert weak["pose"].shape == (12, 24, 3, 3)
    # Step 2: a Flax ResNet of the state dict's depth (step 3 grafts it into both encoders).
    assert weights.converted_layout(tmp_path / "data/resnet50.npz") == tuple(RECIPE_ENCODER.values())
    assert (tmp_path / "runs/egopw/config.yaml").is_file()  # step 3
    # Step 4: GlobalEgoMocap's studio-frame poses give no MPJPE; Mo2Cap2's camera-frame ones do.
    assert evaluated["globalegomocap"]["num_frames"] == 4
    assert evaluated["globalegomocap"]["summary"]["mpjpe_mm"] is None
    assert evaluated["globalegomocap"]["summary"]["pa_mpjpe_mm"] > 0
    assert evaluated["mo2cap2"]["num_frames"] == 4 and evaluated["mo2cap2"]["summary"]["mpjpe_mm"] > 0
    with np.load(tmp_path / "out/frames/predictions.npz") as predictions:  # step 5
        assert predictions["joints"].shape == (3, 15, 3)

    # ECHP: its own config and shape_info weak labels, the ImageNet weights of step 2.
    for argv in echp:
        _run(argv, paths, capsys)
    report = json.loads((tmp_path / "runs/echp/eval_test.json").read_text())
    assert report["num_frames"] == 4
    # The stand-in's test envs are a walking and a boxing one: the per-action rows say so.
    assert {a for a, row in report["per_action"].items() if row["count"]} == {"walking", "boxing"}


def test_pare_video_mode_stand_in_labels_every_egopw_frame(recipe_stand_ins, tmp_path, capsys):
    """PARE's other mode: one video-mode pickle per sequence, the wearer the longest track."""
    stand_ins = recipe_stand_ins
    outputs = []
    for identity, seq in (("jian", "jian_walking"), ("lingjie", "lingjie_dancing")):
        out = tmp_path / f"{seq}.npz"
        with pytest.warns(UserWarning, match="using the longest"):
            code = cli.main(["convert-pare", str(stand_ins["pare_video"] / f"{seq}.pkl"), str(out),
                             "--name-prefix", f"{identity}/{seq}", "--frame-name-format", "img_{:05d}"])
        assert code == 0, capsys.readouterr().err
        outputs.append(out)
    names, pose, betas = [], [], []
    for out in outputs:
        with np.load(out) as part:
            names += part["names"].tolist()
            pose.append(part["pose"])
            betas.append(part["betas"])
    merged = wl.save_weak_labels(tmp_path / "egopw_weak.npz", names, np.concatenate(pose), np.concatenate(betas))
    source = make_source(DataConfig(dataset="egopw", root=str(stand_ins["egopw"]), weak_labels=merged), "train")
    assert len(source) == 12 and source.has_weak.all()
    # Image mode and video mode of the same labels agree frame for frame.
    cli.main(["convert-pare", str(stand_ins["pare"]), str(tmp_path / "image_mode.npz")])
    image_mode = make_source(DataConfig(dataset="egopw", root=str(stand_ins["egopw"]),
                                        weak_labels=str(tmp_path / "image_mode.npz")), "train")
    np.testing.assert_allclose(source.weak_pose, image_mode.weak_pose, atol=1e-5)
