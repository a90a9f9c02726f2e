#!/usr/bin/env python
"""How much of the wearer a synthetic rig sees: image-circle shares per body region and joint
visibility, per action (issue 15's rig targets).

    python bin/rig_visibility.py                                   # synthetic_tiny's test split
    python bin/rig_visibility.py --set synth.rig_pitch_deg=[60,80] # try a rig (no pixels drawn)
    python bin/rig_visibility.py --root data/synthetic_tiny        # read a generated set

Without --root the split's labels are built and its meshes z-buffered exactly as
`egohmr synth` does (`generate.measure_visibility`), without shading or writing a frame. With
--root the figures are read from the set's labels.npz (`region_area`, `visible`). Targets
(docs/cameras.md): the legs from the hips down cover >= 2 % of the image circle on average,
and shins and feet cover >= 0.5 % of it in >= 70 % of standing frames (every action but
squatting). Exit status 1 when a target is missed and --check is given.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from egohmr_jax.config import load_config  # noqa: E402
from egohmr_jax.data.synthetic import labels as synth_labels  # noqa: E402
from egohmr_jax.smpl.skeletons import MO2CAP2_JOINT_NAMES  # noqa: E402

generate = importlib.import_module("egohmr_jax.data.synthetic.generate")

LEGS_TARGET = 0.02
SEEN_TARGET = 0.70


def split_labels(args) -> dict:
    if args.root:
        path = os.path.join(args.root, args.split, "labels.npz")
        with np.load(path) as npz:
            missing = [k for k in ("region_area", "visible", "action") if k not in npz.files]
            if missing:
                raise SystemExit(f"{path}: missing key(s) {missing}: generated before visibility labels; regenerate")
            return {k: npz[k] for k in npz.files}
    cfg = load_config(args.config, args.set or ())
    synth = cfg.synth
    if args.frames is not None:
        synth = dataclasses.replace(synth, **{f"frames_{args.split}": args.frames})
    return generate.measure_visibility(synth, args.split, progress=not args.quiet)


def report(summary: dict) -> str:
    head = f"{'frames':>22} {'body %':>7} {'torso %':>8} {'arms %':>7} {'legs %':>7} {'shins+feet %':>13} {'seen':>6}"
    lines = [head]

    def row(name, s):
        r = s["region_area"]
        lines.append(
            f"{name:<14}{s['frames']:>8} {100 * s['body_area']:7.2f} {100 * r['torso']:8.2f} {100 * r['arms']:7.2f}"
            f" {100 * s['legs_area']:7.2f} {100 * r['shins_feet']:13.2f} {100 * s['shins_feet_seen_fraction']:5.0f}%"
        )

    row("all", summary["all"])
    row("standing", summary["standing"])
    for name, s in summary["actions"].items():
        row(name, s)
    lines.append("seen: frames whose shins and feet cover >= 0.5 % of the image circle")
    lines.append("")
    lines.append("joint visible (all frames): " + ", ".join(
        f"{name} {100 * summary['all']['joint_visible'][name]:.0f}%" for name in MO2CAP2_JOINT_NAMES))
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", default="synthetic_tiny")
    parser.add_argument("--set", action="append", help="config override KEY=VALUE (repeatable)")
    parser.add_argument("--split", default="test", choices=synth_labels.SPLITS)
    parser.add_argument("--frames", type=int, default=None, help="frames of the split (default: the config's)")
    parser.add_argument("--root", default=None, help="read this generated set instead of building the split")
    parser.add_argument("--check", action="store_true", help="exit 1 when a target is missed")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    summary = generate.visibility_summary(split_labels(args))
    print(report(summary))
    legs = summary["all"]["legs_area"]
    seen = summary["standing"]["shins_feet_seen_fraction"]
    ok = legs >= LEGS_TARGET and seen >= SEEN_TARGET
    print(f"\ntargets: legs {100 * legs:.2f} % of the circle (>= {100 * LEGS_TARGET:.0f} %), shins+feet seen in "
          f"{100 * seen:.0f} % of standing frames (>= {100 * SEEN_TARGET:.0f} %): {'met' if ok else 'MISSED'}")
    return 1 if args.check and not ok else 0


if __name__ == "__main__":
    sys.exit(main())
